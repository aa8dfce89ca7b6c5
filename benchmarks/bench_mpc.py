"""Benchmark: the OSQP-based MIMO MPC (DMC) with active bounds, against python-control's ``control.optimal``.

    python benchmarks/bench_mpc.py [--samples 2000] [--ocp-samples 10] [--ocp-budget 240] [--seed 7]

What it measures (no assertions, no wall-clock limits; it only prints figures):

1. **OSQP timing.** The 3-layer default well, linearised at its initial openings (te = 1 s), is run in closed
   loop with :class:`controllers.mpc.MPC` (P = 25, M = 1 and M = 5, Table 2 weights, opening-rate bound
   ``du_max = 0.01`` per sample, openings in [0, 1]). The plant is the linear model itself,
   ``x[k+1] = A x[k] + B (u[k] - beta_bar)``, ``y[k] = q_bar + C x[k]``, so the MPC model is exact. Set-points
   jump every 50 samples, mostly far away (often out of reach, so openings sit at 0 or 1), which keeps the
   rate bound binding in most samples. Per M it reports the median and p99 of OSQP's own solve time
   (``info["qp_solve_us"]``) and of the whole ``mpc.step`` call (``time.perf_counter`` around it), the
   fraction of samples with an active bound (``info["qp_active"]``), of samples with an opening at 0 or 1, and
   the number of solves that did not end ``solved``. Target: median solve time under 100 us.

2. **The same problem with control.optimal.** For ``--ocp-samples`` snapshots of that run, the identical
   finite-horizon problem is posed for :func:`control.optimal.solve_ocp` (an augmented discrete-time
   ``NonlinearIOSystem``, see :func:`make_ocp_system`) and solved by shooting with SciPy's SLSQP. It reports
   the median wall time of ``solve_ocp``, the speed-up of the MPC over it, the largest difference of the first
   move, and whether ``solve_ocp`` reported success. If ``solve_ocp`` is too slow to do all the snapshots
   within ``--ocp-budget`` seconds, fewer are done and the output says so.

3. For reference: the largest difference between the OSQP move and the closed form of Eq. 16b
   (``mpc.closed_form_move``) over the samples where no bound is active.

Why the two problems are the same
---------------------------------
At sample k the DMC minimises, over the moves du(k .. k+M-1),

    J = sum_{p=1..P} (y(k+p) - r)^T Q (y(k+p) - r) + sum_{m=0..M-1} du(k+m)^T R du(k+m),
    y(k+1 .. k+P) = y_free + A_dyn du,
    -du_max <= du <= du_max,   u_min <= u(k-1) + cumsum(du) <= u_max.

Everything it needs is the free response ``y_free`` (outputs if the openings stay at u(k-1)), r, u(k-1) and
the bounds. With a model horizon (400 samples) longer than the plant's settling time (< 200 samples) and an
exact model, the DMC's free response equals the state-space free response from the plant state x(k); the
script checks this for every snapshot and prints the largest difference. The augmented system

    z = [x; u_cur],   input v,
    u_new = u_cur + (v if t < M te else 0),   x_new = A x + B (u_new - beta_bar),   y = q_bar + C x,

started at z(0) = [x(k); u(k-1)], has z(t) = [x(k+t); u(k+t-1)], so its output at t is y(k+t) and its
free response (v = 0) is the DMC's. python-control's discrete cost is ``sum_{t=0..N-1} L(z_t, v_t) +
V(z_N, v_N)`` over the time points 0..N; with N = P, ``L = (y-r)^T Q (y-r) + v^T R v`` and a terminal cost
``V = (y-r)^T Q (y-r)`` it penalises y(k .. k+P) and v(k .. k+P-1). The y(k) term is a constant (it does
not depend on v) and the moves v(t >= M) affect nothing but their own R-cost, so they are zero at the
optimum: the argmin is the DMC's. The rate bound is an input range constraint on v; the opening bound is a
linear constraint on the u_cur part of the state (at the time points 1..M it is u(k .. k+M-1); at 0 it is
u(k-1), already feasible, and after M it no longer changes).
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import sys
import time
import warnings

import numpy as np

P_HORIZON = 25
MODEL_HORIZON = 400  # long enough that step-response truncation is nil (the responses settle in < 200 samples)
DU_MAX = 0.01
SEGMENT = 50  # set-point hold, samples
TARGET_US = 100.0


# ---------------------------------------------------------------------------------------------------------
# plant and set-points
# ---------------------------------------------------------------------------------------------------------
def load_plant(te: float = 1.0):
    """The default well's linear model and its (A, B, C) matrices as plain arrays."""
    from fmu_plant import load_well
    from fmu_plant.linear import linearize

    model = linearize(load_well(), te=te)
    A, B, C = (np.asarray(M, dtype=float) for M in (model.ss.A, model.ss.B, model.ss.C))
    return model, A, B, C


def setpoint_schedule(model, n_samples: int, seed: int) -> np.ndarray:
    """Set-points (n_samples, N) held for SEGMENT samples each.

    Three segments out of four are "far": the steady flows of random openings drawn in [-0.4, 1.4], i.e.
    often out of reach (an opening then ends on 0 or 1) and always many rate-bound moves away. The fourth is a
    small change (+-0.05 m^3/h) around the operating flows, where the bounds are mostly inactive.
    """
    rng = np.random.default_rng(seed)
    n = model.n_layers
    out = np.empty((n_samples, n))
    for s, k0 in enumerate(range(0, n_samples, SEGMENT)):
        if s % 4 == 3:
            r = model.q_bar + rng.uniform(-0.05, 0.05, n)
        else:
            beta = rng.uniform(-0.4, 1.4, n)
            r = model.q_bar + model.gain @ (beta - model.beta_bar)
        out[k0 : k0 + SEGMENT] = r
    return out


# ---------------------------------------------------------------------------------------------------------
# 1. closed loop with the OSQP MPC
# ---------------------------------------------------------------------------------------------------------
def run_closed_loop(model, A, B, C, M: int, r_seq: np.ndarray):
    """Closed loop on the linear model; returns the MPC, per-sample statistics and a snapshot of every sample
    (taken outside the timed call)."""
    import osqp

    from controllers.mpc import MPC, MPCSettings

    settings = MPCSettings(prediction_horizon=P_HORIZON, control_horizon=M, model_horizon=MODEL_HORIZON, du_max=DU_MAX)
    mpc = MPC.from_linear_model(model, settings)
    bb, qb = model.beta_bar, model.q_bar
    x = np.zeros(A.shape[0])  # steady state at the operating point: u = beta_bar, y = q_bar
    mpc.reset(bb, qb)
    solved = int(osqp.SolverStatus.OSQP_SOLVED)
    n = len(r_seq)
    solve_us, step_us = np.empty(n), np.empty(n)
    active, status, at_bound = np.empty(n), np.empty(n), np.empty(n, dtype=bool)
    cf_diff = []  # |OSQP move - closed form| where no bound is active
    failures = []  # (k, OSQP status text, iterations, solve time us, fallback used) of solves not "solved"
    snaps = []
    for k in range(n):
        y = qb + C @ x
        r = r_seq[k]
        u_prev = mpc._u_applied.copy()  # u(k-1): the opening the DMC's free response assumes
        t0 = time.perf_counter()
        u = mpc.step(k * model.te, y, r)
        step_us[k] = (time.perf_counter() - t0) * 1e6
        info = mpc.info
        solve_us[k] = info["qp_solve_us"]
        active[k] = info["qp_active"]
        status[k] = info["qp_status"]
        if info["qp_status"] != solved:
            failures.append((k, mpc.qp_status, int(info["qp_iter"]), info["qp_solve_us"], info["qp_fallback"] > 0))
        at_bound[k] = bool(np.any(u <= mpc.u_min + 1e-9) or np.any(u >= mpc.u_max - 1e-9))
        if info["qp_active"] == 0.0:
            free_P = mpc.free_response[:, :P_HORIZON].reshape(-1)
            cf_diff.append(float(np.max(np.abs((u - u_prev) - mpc.closed_form_move(free_P, r)))))
        snaps.append(
            {
                "k": k,
                "x": x.copy(),
                "u_prev": u_prev,
                "r": r.copy(),
                "du": u - u_prev,
                "free": mpc.free_response,
                "planned": mpc.planned_outputs,
                "active": bool(info["qp_active"]),
                "at_bound": bool(at_bound[k]),
                "rate_bound": bool(np.any(np.abs(u - u_prev) >= DU_MAX - 1e-7)),
            }
        )
        x = A @ x + B @ (u - bb)
    return (
        mpc,
        {
            "solve_us": solve_us,
            "step_us": step_us,
            "active": active,
            "at_bound": at_bound,
            "not_solved": int(np.sum(status != solved)),
            "failures": failures,
            "cf_diff": cf_diff,
        },
        snaps,
    )


def snapshot_kind(snap) -> str:
    """Which bound shapes the first move: "0/1" (an opening ends on a bound), "rate" (a move at +-du_max),
    "later" (active, but only for later moves or inside the QP), "none" (unconstrained)."""
    if snap["at_bound"]:
        return "0/1"
    if snap["rate_bound"]:
        return "rate"
    return "later" if snap["active"] else "none"


def select_snapshots(snaps: list[dict], n: int) -> list[dict]:
    """n snapshots, taken in turn from each kind of sample (evenly spread over the run within a kind), so the
    comparison covers opening bounds, rate bounds and unconstrained samples, not only the commonest kind."""
    by_kind: dict[str, list[dict]] = {}
    for s in snaps[1:]:  # skip k = 0 (nothing special, but it is the warm-up of the solver)
        by_kind.setdefault(snapshot_kind(s), []).append(s)
    kinds = [k for k in ("0/1", "rate", "later", "none") if k in by_kind]
    want = dict.fromkeys(kinds, 0)
    i = 0
    while sum(want.values()) < min(n, sum(len(v) for v in by_kind.values())):
        k = kinds[i % len(kinds)]
        if want[k] < len(by_kind[k]):
            want[k] += 1
        i += 1
    picked = []
    for k in kinds:
        pool = by_kind[k]
        idx = np.linspace(0, len(pool) - 1, want[k] + 2)[1:-1].round().astype(int) if want[k] else []
        picked.append([pool[j] for j in idx])
    # interleaved by kind, so that a run cut short by the time budget still covers every kind
    return [s for group in itertools.zip_longest(*picked) for s in group if s is not None]


# ---------------------------------------------------------------------------------------------------------
# 2. the same problem for control.optimal
# ---------------------------------------------------------------------------------------------------------
def make_ocp_system(model, A, B, C, M: int):
    """Augmented discrete system z = [x; u_cur], input v = du, whose free response is the DMC's.

    The move v(t) changes the opening only for t < M te (the DMC's control horizon); it enters the plant in
    the same sample, as du(k) enters u(k), which acts on x(k+1). The output is the measured flow y(t).
    """
    import control

    nx, n = A.shape[0], B.shape[1]
    bb, qb, te = model.beta_bar, model.q_bar, model.te
    t_last = (M - 0.5) * te  # t = 0, te, ..., (M-1) te are "moves"; half a sample of slack for rounding

    def update(t, z, v, _params):  # python-control calls update(t, x, u, params)
        u_new = z[nx:] + (v if t < t_last else 0.0)
        return np.concatenate([A @ z[:nx] + B @ (u_new - bb), u_new])

    def output(_t, z, _v, _params):
        return qb + C @ z[:nx]

    return control.NonlinearIOSystem(update, output, dt=te, inputs=n, outputs=n, states=nx + n, name=f"dmc_M{M}")


def state_space_free_response(A, B, C, model, x, u_prev, horizon: int) -> np.ndarray:
    """y(k+1 .. k+horizon) with the openings held at u_prev, from the plant state x(k): (N, horizon)."""
    out = np.empty((C.shape[0], horizon))
    d = B @ (u_prev - model.beta_bar)
    for p in range(horizon):
        x = A @ x + d
        out[:, p] = model.q_bar + C @ x
    return out


def dmc_cost(mpc, free_P, r, du) -> float:
    """The DMC objective ||R_w - y_free - A du||_Q^2 + ||du||_R^2 for moves du (N*M, input by input)."""
    e = np.repeat(r, mpc.P) - free_P - mpc.A @ du
    return float(e @ (np.repeat(mpc.q, mpc.P) * e) + du @ (np.repeat(mpc.r, mpc.M) * du))


def solve_with_control_optimal(sysd, model, C, mpc, snap, ftol: float):
    """Pose and solve the DMC problem of ``snap`` with control.optimal.solve_ocp; returns (moves (N, P+1), res)."""
    import control.optimal as obc
    from scipy.optimize import LinearConstraint

    n, P = mpc.n_loops, mpc.P
    nz = sysd.nstates
    Q, R, r = mpc.q, mpc.r, snap["r"]
    timepts = np.arange(P + 1) * mpc.te  # N = P intervals: states z_0 .. z_P, moves v_0 .. v_P

    nx, qr = nz - n, model.q_bar - r

    def out_err(z):  # y - r = q_bar + C x - r
        return C @ z[:nx] + qr

    def integral_cost(z, v):  # L(z_t, v_t), t = 0 .. P-1: y(k .. k+P-1) and v(k .. k+P-1)
        e = out_err(z)
        return float(e @ (Q * e) + v @ (R * v))

    def terminal_cost(z, v):  # V(z_P): y(k+P); v_P acts on nothing, its R-cost just pins it to 0
        e = out_err(z)
        return float(e @ (Q * e) + v @ (R * v))

    # opening bounds on the u_cur part of the state, rate bounds on the input
    sel = np.hstack([np.zeros((n, nz - n)), np.eye(n), np.zeros((n, n))])
    constraints = [
        (LinearConstraint, sel, mpc.u_min, mpc.u_max),
        obc.input_range_constraint(sysd, -mpc.du_max, mpc.du_max),
    ]
    z0 = np.concatenate([snap["x"], snap["u_prev"]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # failure is reported through res.success
        res = obc.solve_ocp(
            sysd,
            timepts,
            z0,
            integral_cost,
            trajectory_constraints=constraints,
            terminal_cost=terminal_cost,
            initial_guess=np.zeros(n),
            minimize_method="SLSQP",
            minimize_options={"ftol": ftol, "maxiter": 500},
            print_summary=False,
        )
    return np.asarray(res.inputs).reshape(n, P + 1), res


# ---------------------------------------------------------------------------------------------------------
def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a), q))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000, help="MPC steps per control horizon")
    ap.add_argument("--ocp-samples", type=int, default=10, help="snapshots solved again with control.optimal")
    ap.add_argument("--ocp-budget", type=float, default=240.0, help="total wall-time budget for solve_ocp, s")
    ap.add_argument(
        "--ocp-ftol",
        type=float,
        default=1e-8,
        help="SLSQP ftol (absolute change of the cost) given to solve_ocp; much tighter values end in SLSQP's "
        "'Positive directional derivative for linesearch' (no progress possible with finite differences)",
    )
    ap.add_argument("--seed", type=int, default=7, help="seed of the set-point schedule")
    args = ap.parse_args(argv)

    import control
    import osqp

    model, A, B, C = load_plant()
    r_seq = setpoint_schedule(model, args.samples, args.seed)
    n_ocp = max(0, args.ocp_samples)

    print(
        f"MPC benchmark: N = {model.n_layers}, P = {P_HORIZON}, model horizon {MODEL_HORIZON}, du_max = {DU_MAX}, "
        f"openings in [0, 1], {args.samples} samples per M (python-control {control.__version__}, "
        f"osqp {osqp.__version__})"
    )
    results = {}
    for M in (1, 5):
        mpc, st, snaps = run_closed_loop(model, A, B, C, M, r_seq)
        results[M] = (mpc, st, select_snapshots(snaps, n_ocp))
        del snaps

    # ---- 1. OSQP timing table -------------------------------------------------------------------------
    print("\n1. OSQP MPC, closed loop on the linear model (times in us)")
    hdr = (
        f"{'M':>2} {'solve med':>10} {'solve p99':>10} {'step med':>9} {'step p99':>9} "
        f"{'active':>7} {'u at 0/1':>9} {'not solved':>10}  target (median solve < {TARGET_US:.0f} us)"
    )
    print(hdr)
    for M, (_mpc, st, _) in results.items():
        med = statistics.median(st["solve_us"])
        print(
            f"{M:>2} {med:>10.1f} {pct(st['solve_us'], 99):>10.1f} {statistics.median(st['step_us']):>9.1f} "
            f"{pct(st['step_us'], 99):>9.1f} {st['active'].mean():>7.1%} {st['at_bound'].mean():>9.1%} "
            f"{st['not_solved']:>10d}  {'met' if med < TARGET_US else 'MISSED'}"
        )
    for M, (_mpc, st, _) in results.items():
        for k, text, iters, us, fb in st["failures"][:5]:
            print(
                f"   M = {M}, k = {k}: OSQP status '{text}' after {iters} iterations, {us:.0f} us"
                f"{'; the safe fallback move was applied' if fb else ''}"
            )
        if len(st["failures"]) > 5:
            print(f"   M = {M}: ... and {len(st['failures']) - 5} more")
    print(
        "   active: the unconstrained optimum violates a bound (the QP is then solved with polishing); "
        "u at 0/1: an opening ends on a bound."
    )

    # ---- 2. control.optimal on the same problems ----------------------------------------------------------
    print(
        f"\n2. Same problems with control.optimal.solve_ocp (shooting, SLSQP, ftol {args.ocp_ftol:g}, "
        f"finite-difference gradients), {n_ocp} snapshots per M requested"
    )
    budget_per_M = args.ocp_budget / 2.0
    summary = []
    for M, (mpc, st, snaps) in results.items():
        sysd = make_ocp_system(model, A, B, C, M)
        times, dmove, dfree, dsys, dcost, ok = [], [], [], [], [], []
        lines = []
        t_start = time.perf_counter()
        for snap in snaps:
            elapsed = time.perf_counter() - t_start
            if times and elapsed + statistics.median(times) > budget_per_M:
                break
            # (a) the DMC's free response is the state-space one (no truncation, no model error)
            ss_free = state_space_free_response(A, B, C, model, snap["x"], snap["u_prev"], mpc.Nm)
            dfree.append(float(np.max(np.abs(ss_free - snap["free"]))))
            # (b) the augmented system reproduces the DMC's predictions: free response with v = 0, and the
            #     planned outputs with the OSQP moves (recovered from planned = free + A du)
            free_P = snap["free"][:, :P_HORIZON].reshape(-1)
            du_osqp = np.linalg.lstsq(mpc.A, snap["planned"].reshape(-1) - free_P, rcond=None)[0]
            v = np.zeros((mpc.n_loops, P_HORIZON + 1))
            v[:, :M] = du_osqp.reshape(mpc.n_loops, M)
            z0 = np.concatenate([snap["x"], snap["u_prev"]])
            tp = np.arange(P_HORIZON + 1) * model.te
            y0 = control.input_output_response(sysd, tp, np.zeros_like(v), z0).outputs
            y1 = control.input_output_response(sysd, tp, v, z0).outputs
            dsys.append(
                max(
                    float(np.max(np.abs(y0[:, 1:] - snap["free"][:, :P_HORIZON]))),
                    float(np.max(np.abs(y1[:, 1:] - snap["planned"]))),
                )
            )
            # (c) solve it
            t0 = time.perf_counter()
            moves, res = solve_with_control_optimal(sysd, model, C, mpc, snap, args.ocp_ftol)
            times.append(time.perf_counter() - t0)
            ok.append(bool(res.success))
            d = float(np.max(np.abs(moves[:, 0] - snap["du"])))
            dmove.append(d)
            # optimal costs: DMC objective of OSQP's moves vs of control.optimal's moves (positive: OSQP lower)
            j_osqp = dmc_cost(mpc, free_P, snap["r"], du_osqp)
            j_ocp = dmc_cost(mpc, free_P, snap["r"], moves[:, :M].reshape(-1))
            dcost.append((j_ocp - j_osqp) / max(abs(j_osqp), 1e-12))
            kind = snapshot_kind(snap)
            lines.append(
                f"   k={snap['k']:>5}  bound {kind:<5} |du_osqp - du_ocp|max {d:9.2e}  "
                f"cost rel diff {dcost[-1]:+9.1e}  {times[-1]:6.2f} s  "
                f"{'success' if res.success else 'FAILED: ' + str(res.message)}  nit {res.nit}"
            )
        # SLSQP stops once the cost changes by less than ftol; J - J* = e^T H e near the optimum
        # (H = A^T Q A + R, the DMC Hessian), so a move error up to ~sqrt(ftol / lambda_min(H)) is expected
        tol_move = math.sqrt(args.ocp_ftol / float(np.linalg.eigvalsh(mpc._Hess)[0]))
        mpc_step = statistics.median(st["step_us"]) * 1e-6
        mpc_solve = statistics.median(st["solve_us"]) * 1e-6
        summary.append((M, len(times), len(snaps), times, dmove, dfree, dsys, dcost, ok, mpc_step, mpc_solve, tol_move))
        print(f" M = {M}:")
        print("\n".join(lines))

    print(
        f"\n{'M':>2} {'solved':>7} {'solve_ocp med':>14} {'x step':>9} {'x solve':>9} {'max|d move|':>12} "
        f"{'(expected)':>10} {'rel cost min, max':>18} {'success':>8} {'free vs ss':>10} {'aug. sys':>9}"
    )
    for M, n_done, n_req, times, dmove, dfree, dsys, dcost, ok, mpc_step, mpc_solve, tol_move in summary:
        if not times:
            print(f"{M:>2}  no snapshot solved")
            continue
        med = statistics.median(times)
        print(
            f"{M:>2} {n_done:>3}/{n_req:<3} {med:>12.3f} s {med / mpc_step:>9.0f} {med / mpc_solve:>9.0f} "
            f"{max(dmove):>12.2e} {tol_move:>10.1e} {min(dcost):>+9.1e},{max(dcost):>+8.1e} "
            f"{sum(ok):>4}/{len(ok):<3} {max(dfree):>10.1e} {max(dsys):>9.1e}"
        )
        if n_done < n_req:
            print(
                f"   note: solve_ocp too slow for {n_req} problems within {budget_per_M:.0f} s; "
                f"only {n_done} solved (raise --ocp-budget for more)"
            )
    print(
        "   x step / x solve: speed-up of the MPC, median solve_ocp time over the median mpc.step time / over the "
        "median OSQP solve time.\n   (expected): move error SLSQP's ftol allows, sqrt(ftol / lambda_min(A^T Q A "
        "+ R)).\n   rel cost: (J(ocp moves) - J(osqp moves)) / J(osqp moves) of the DMC objective (> 0: OSQP's "
        "moves are better; < 0 happens where OSQP's active-bound tolerance eps_active leaves a bound exceeded by "
        "~1e-7).\n   free vs ss: max |DMC free response - state-space "
        "free response| (m^3/h); aug. sys: max |augmented system's outputs - DMC's free/planned outputs|."
    )

    # ---- 3. closed form ---------------------------------------------------------------------------------
    print("\n3. OSQP move vs closed form (Eq. 16b, mpc.closed_form_move) where no bound is active")
    for M, (_mpc, st, _) in results.items():
        cf = st["cf_diff"]
        if cf:
            print(f" M = {M}: {len(cf)} samples, max |du_osqp - du_closed_form| = {max(cf):.2e}")
        else:
            print(f" M = {M}: no sample without an active bound")
    return 0


if __name__ == "__main__":
    sys.exit(main())
