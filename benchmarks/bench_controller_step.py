"""Benchmark: the cost of one controller step (PID, MPC, cascade, fusion) against the MPC's own OSQP solve.

    python benchmarks/bench_controller_step.py [--samples 1200] [--repeat 5] [--profile KIND]

Every controller of the paper's flow-control scenario (``cosim/scenarios/paper_flow_control.toml``, its
controller settings, the paper's fusion weights) runs in closed loop against its linear design model as the
plant (in deviations from the operating point), set-points jumping every 100 samples, so that the MPC's
bounds are active in part of the samples. Per kind it reports the median wall time of

* ``step``: ``ctrl.step(t, y, r)`` alone;
* ``sample``: what the master pays per sample: ``step``, ``observe_applied`` and reading ``info``;

and, in the same run, the median OSQP solve time of the MPC (``info["qp_solve_us"]``, the solver's ``solve()``
alone): the floor of an MPC step. The MPC calls OSQP's compiled extension directly; ``mpc-py`` is the same
MPC made to go through OSQP's Python interface (``osqp.OSQP.update`` / ``solve``, as before), whose
``solve()`` wraps the same compiled solve in Python bookkeeping of its own: its solve time is the floor the
MPC step was compared with before. Printed ratios: MPC step / MPC solve (goal <= 2), fusion step / MPC solve
(goal <= 2.5), each against both floors. The machine may be shared: each figure is the range (min - max) of
the medians over ``--repeat`` closed loops. No assertion; it only prints figures. ``--profile KIND`` prints
where the time of that kind's loop goes (cProfile, top functions by own time).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import statistics
import time
from pathlib import Path

import numpy as np

from controllers.factory import build_controller
from controllers.paper import PAPER_WEIGHTS
from cosim.design import controller_config, design_model
from cosim.scenario import load_scenario

KINDS = ("pid", "mpc", "mpc-py", "cascade", "fusion")
SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper_flow_control.toml"


def setpoints(model, n: int, seed: int = 3) -> np.ndarray:
    """Set-points around the operating point, a new one every 100 samples (some out of reach)."""
    rng = np.random.default_rng(seed)
    q = np.asarray(model.q_bar, dtype=float)
    levels = q[None, :] * rng.uniform(0.5, 1.6, size=(n // 100 + 1, q.size))
    return np.repeat(levels, 100, axis=0)[:n]


def closed_loop(ctrl, model, r_seq: np.ndarray) -> tuple[list[float], list[float], list[float]]:
    """Step times, per-sample times (us) and the MPC's OSQP solve times (us) of one closed loop."""
    A, B, C = (np.asarray(M, dtype=float) for M in (model.A, model.B, model.C))
    beta_bar, q_bar = np.asarray(model.beta_bar, float), np.asarray(model.q_bar, float)
    x = np.zeros(A.shape[0])
    y = q_bar.copy()
    ctrl.reset(beta_bar, y)
    step_us, sample_us, solve_us = [], [], []
    clock = time.perf_counter
    for k in range(r_seq.shape[0]):
        r = r_seq[k]
        t0 = clock()
        u = ctrl.step(float(k), y, r)
        t1 = clock()
        ctrl.observe_applied(u)
        info = ctrl.info
        t2 = clock()
        step_us.append((t1 - t0) * 1e6)
        sample_us.append((t2 - t0) * 1e6)
        s = info.get("qp_solve_us", info.get("mpc.qp_solve_us"))
        if s is not None:
            solve_us.append(s)
        x = A @ x + B @ (u - beta_bar)
        y = q_bar + C @ x
    return step_us, sample_us, solve_us


def span(values: list[float]) -> str:
    return f"{min(values):7.1f} - {max(values):7.1f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1200, help="samples per closed loop")
    ap.add_argument("--repeat", type=int, default=5, help="closed loops per kind (figures are ranges of medians)")
    ap.add_argument("--profile", choices=KINDS, default=None, help="profile one kind's closed loop")
    args = ap.parse_args(argv)
    if args.samples < 100 or args.repeat < 1:
        ap.error(f"--samples must be >= 100 and --repeat >= 1, got {args.samples} and {args.repeat}")
    sc = load_scenario(SCENARIO)
    model = design_model(sc)
    cfg = controller_config(sc, PAPER_WEIGHTS)
    r_seq = setpoints(model, args.samples)
    ctrls = {kind: build_controller(kind.removesuffix("-py"), model, cfg) for kind in KINDS}
    ctrls["mpc-py"]._osqp_solver = None  # through osqp.OSQP's Python methods
    med: dict[str, dict[str, list[float]]] = {k: {"step": [], "sample": [], "solve": []} for k in KINDS}
    ratios: dict[str, list[float]] = {"mpc": [], "fusion": [], "mpc/py": [], "fusion/py": []}
    for _ in range(args.repeat):
        for kind in KINDS:  # interleaved, so that a busy moment of the machine hits every kind alike
            st, sa, so = closed_loop(ctrls[kind], model, r_seq)
            med[kind]["step"].append(statistics.median(st))
            med[kind]["sample"].append(statistics.median(sa))
            if so:
                med[kind]["solve"].append(statistics.median(so))
        solve, solve_py = med["mpc"]["solve"][-1], med["mpc-py"]["solve"][-1]
        ratios["mpc"].append(med["mpc"]["step"][-1] / solve)
        ratios["fusion"].append(med["fusion"]["step"][-1] / solve)
        ratios["mpc/py"].append(med["mpc"]["step"][-1] / solve_py)
        ratios["fusion/py"].append(med["fusion"]["step"][-1] / solve_py)
    print(f"controller step, {sc.name}, N = {sc.n_layers}, {args.samples} samples x {args.repeat} loops")
    print("range of the medians over the loops, us:")
    print(f"{'kind':<8} {'step':>17} {'step+observe+info':>19} {'its OSQP solve':>17}")
    for kind in KINDS:
        m = med[kind]
        solve = span(m["solve"]) if m["solve"] else f"{'-':>17}"
        print(f"{kind:<8} {span(m['step'])} {span(m['sample']):>19} {solve:>17}")
    for label, key, goal in (
        ("MPC step / its compiled solve", "mpc", 2),
        ("fusion step / MPC compiled solve", "fusion", 2.5),
        ("MPC step / osqp Python solve()", "mpc/py", 2),
        ("fusion step / osqp Python solve()", "fusion/py", 2.5),
    ):
        r = ratios[key]
        print(f"{label + ' (same run):':<44} {min(r):5.2f} - {max(r):5.2f}  (goal <= {goal})")
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        closed_loop(ctrls[args.profile], model, r_seq)
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(18)
        print(f"\nprofile of one {args.profile} closed loop (by own time):")
        print("\n".join(line for line in out.getvalue().splitlines() if line.strip())[:4000])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
