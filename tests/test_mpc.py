"""MIMO MPC (DMC on OSQP) against the closed form of Eq. 16b, an independent bounded least-squares solver
and a perfect-model prediction check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from controllers.exceptions import ControllerInputError, ControllerSettingsError
from controllers.mpc import MPC, MPCSettings, dynamic_matrix
from fmu_plant.linear import linearize


@pytest.fixture(scope="module")
def lin(well):
    return linearize(well, te=1.0)


def _free_and_r(mpc, rng, scale=0.05):
    """A plausible free response (N*P) around the operating flows and nearby set-points."""
    base = np.array([2.0, 1.5, 3.0])
    free = np.repeat(base, mpc.P) + scale * rng.standard_normal(3 * mpc.P).cumsum() / mpc.P
    r = base + scale * rng.standard_normal(3)
    return free, r


def _solve_with(mpc, free_P, r, u_prev):
    """Run one MPC step whose shifted free response is exactly free_P (seeded prediction)."""
    n, Nm, P = mpc.n_loops, mpc.Nm, mpc.P
    pred = np.empty((n, Nm))
    f = free_P.reshape(n, P)
    # prediction made "at k-1" for y(k .. k+Nm-1): y(k) = f[:, 0] (no error), then the free response
    pred[:, 0] = f[:, 0]
    pred[:, 1 : P + 1] = f
    pred[:, P + 1 :] = f[:, -1:]
    mpc.reset(u_prev, f[:, 0])
    mpc.seed_prediction(pred)
    return mpc.step(0.0, f[:, 0], r)


def test_dynamic_matrix_structure(lin):
    a = lin.step_coefficients(30)
    A = dynamic_matrix(a, 25, 3)
    assert A.shape == (75, 9)
    # block (1, 2), column m = 1 is a_12 shifted down by one sample, upper part zero
    assert np.array_equal(A[0:25, 3 + 1][1:], a[0, 1, :24])
    assert A[0, 3 + 1] == 0.0


@pytest.mark.parametrize(("n", "P", "M"), [(1, 1, 1), (3, 25, 1), (3, 10, 3), (2, 5, 5), (4, 7, 2)])
def test_dynamic_matrix_is_eq16a_entry_by_entry(n, P, M):
    """Every entry of the dynamic matrix from Eq. 16a's definition: A[i P + p, j M + m] = a_ij(p - m + 1) for
    p >= m, 0 above (a[i, j, p - m] 0-based), against a loop over the entries."""
    a = np.random.default_rng(P * M + n).standard_normal((n, n, P + 2))
    ref = np.zeros((n * P, n * M))
    for i in range(n):
        for j in range(n):
            for p in range(P):
                for m in range(min(p + 1, M)):
                    ref[i * P + p, j * M + m] = a[i, j, p - m]
    np.testing.assert_array_equal(dynamic_matrix(a, P, M), ref)


@pytest.mark.parametrize("qp_always", [False, True], ids=["shortcut", "osqp"])
@pytest.mark.parametrize("M", [1, 5])
def test_unconstrained_move_equals_closed_form_eq16b(lin, M, qp_always):
    """With no active constraint the move equals Eq. 16b: exactly (OSQP not called), or to 1e-6 through OSQP."""
    mpc = MPC.from_linear_model(lin, MPCSettings(control_horizon=M, model_horizon=100))
    mpc._closed_form_when_inactive = not qp_always
    rng = np.random.default_rng(M)
    worst = 0.0
    for _ in range(40):
        free, r = _free_and_r(mpc, rng)
        u = _solve_with(mpc, free, r, np.array([0.35, 0.5, 0.5]))
        du_qp = u - np.array([0.35, 0.5, 0.5])
        du_cf = mpc.closed_form_move(free, r)
        # independent closed form, written out: L^T (A^T Q A + R)^-1 A^T Q (R_w - y_P0)
        Q = np.diag(np.repeat(mpc.q, mpc.P))
        R = np.diag(np.repeat(mpc.r, M))
        full = np.linalg.solve(mpc.A.T @ Q @ mpc.A + R, mpc.A.T @ Q @ (np.repeat(r, mpc.P) - free))
        assert np.allclose(du_cf, full.reshape(3, M)[:, 0], rtol=1e-12, atol=1e-14)
        assert mpc.info["qp_fallback"] == 0.0
        assert (mpc.info["qp_iter"] > 0) == qp_always and mpc.info["qp_active"] == 0.0
        worst = max(worst, float(np.max(np.abs(du_qp - du_cf))))
    assert worst <= (1e-6 if qp_always else 1e-15), worst


def test_closed_form_only_when_every_bound_holds_exactly(lin):
    """An opening bound one rounding step below the closed-form move sends the sample to OSQP; one that the move
    just meets does not (no tolerance either way)."""
    u_prev = np.array([0.35, 0.5, 0.5])
    free, r = _free_and_r(MPC.from_linear_model(lin, MPCSettings(model_horizon=100)), np.random.default_rng(3))
    probe = MPC.from_linear_model(lin, MPCSettings(model_horizon=100))
    du_cf = probe.closed_form_move(free, r)
    i = int(np.argmax(du_cf))
    assert du_cf[i] > 0
    hi = u_prev[i] + du_cf[i]
    while hi - u_prev[i] < du_cf[i]:  # the largest u_max the move still meets, as the QP's bound computes it
        hi = np.nextafter(hi, 2.0)
    while np.nextafter(hi, 0.0) - u_prev[i] >= du_cf[i]:
        hi = np.nextafter(hi, 0.0)
    lo = np.nextafter(hi, 0.0)  # one step lower: (lo - u_prev) < du_cf, by far less than 1e-12
    assert lo - u_prev[i] < du_cf[i] < lo - u_prev[i] + 1e-12
    for u_max, called in ((hi, False), (lo, True)):
        bounds = tuple(u_max if j == i else 1.0 for j in range(3))
        mpc = MPC.from_linear_model(lin, MPCSettings(model_horizon=100, u_max=bounds))
        _solve_with(mpc, free, r, u_prev)
        assert (mpc.info["qp_iter"] > 0) == called, (u_max, mpc.info["qp_iter"])
        assert mpc.info["qp_fallback"] == 0.0 and mpc.info["qp_status"] == 1.0


def test_closed_form_shortcut_matches_osqp_sample_by_sample(lin):
    """The MPC with the shortcut and one that calls OSQP in every sample, fed the same flows, set-points and
    applied openings (so their predictions stay identical), give the same moves: to 1e-7 where no bound is
    active (OSQP's tolerance 1e-8 through the Hessian), to 1e-5 where one is (eps_active; both solve)."""
    s = MPCSettings(model_horizon=120, du_max=0.01, y_max=(2.6, 2.6, 3.6))
    on, off = MPC.from_linear_model(lin, s), MPC.from_linear_model(lin, s)
    off._closed_form_when_inactive = False
    A, B, C = lin.A, lin.B, lin.C
    rng = np.random.default_rng(11)
    x = np.zeros(A.shape[0])
    y = lin.q_bar.copy()
    for m in (on, off):
        m.reset(lin.beta_bar, y)
    r = lin.q_bar.copy()
    shortcut = both = 0
    worst_cf = worst_qp = 0.0
    for k in range(400):
        if k % 50 == 0:
            r = lin.q_bar + rng.uniform(-0.4, 0.4, 3)
        u_on, u_off = on.step(0.0, y, r), off.step(0.0, y, r)
        diff = float(np.max(np.abs(u_on - u_off)))
        if on.info["qp_iter"] == 0:
            shortcut += 1
            assert off.info["qp_active"] == 0.0
            worst_cf = max(worst_cf, diff)
        else:
            both += 1
            worst_qp = max(worst_qp, diff)
        for m in (on, off):
            m.observe_applied(u_on)
        x = A @ x + B @ (u_on - lin.beta_bar)
        y = lin.q_bar + C @ x
    assert shortcut > 100 and both > 20, (shortcut, both)
    assert worst_cf <= 1e-7 and worst_qp <= 1e-5, (worst_cf, worst_qp)


@pytest.mark.parametrize(
    "settings",
    [
        MPCSettings(model_horizon=120, du_max=0.01),  # bounds active in some samples, shortcut in others
        MPCSettings(model_horizon=60, prediction_horizon=1, u_max=0.62),  # P = 1, an opening bound
        MPCSettings(model_horizon=120, du_max=(0.02, math.inf, 0.005), u_min=(0.3, 0.0, 0.0)),
    ],
    ids=["rate-bound", "P1-opening-bound", "mixed-bounds"],
)
@pytest.mark.parametrize("qp_always", [False, True])
def test_scalar_rows_equal_the_array_code(lin, settings, qp_always):
    """With one move per input and no soft limit the MPC computes the bounds, the check and the opening on Python
    floats; an MPC made to take the array code for the same rows gives the same numbers, bit for bit: openings,
    every info entry but the wall-clock solve time, prediction, planned outputs and the solver's warm start.
    The loop applies the MPC's openings with a disturbance now and then (observe_applied), and now and then
    once openings outside the limits (further than a rate bound allows back in one move)."""
    fast, ref = MPC.from_linear_model(lin, settings), MPC.from_linear_model(lin, settings)
    assert fast._scalar_rows
    ref._scalar_rows = False
    for m in (fast, ref):
        m._closed_form_when_inactive = not qp_always
    A, B, C = lin.A, lin.B, lin.C
    rng = np.random.default_rng(5)
    x = np.zeros(A.shape[0])
    y = lin.q_bar.copy()
    u0 = np.array([0.2, 0.7, 0.95])
    for m in (fast, ref):
        m.reset(u0, y)
    r = lin.q_bar.copy()
    solved = shortcut = 0
    for k in range(240):
        if k % 40 == 0:
            r = lin.q_bar + rng.uniform(-0.5, 0.5, 3)
        u_f, u_r = fast.step(0.0, y, r), ref.step(0.0, y, r)
        np.testing.assert_array_equal(u_f, u_r)
        i_f, i_r = fast.info, ref.info
        assert list(i_f) == list(i_r)
        i_f.pop("qp_solve_us"), i_r.pop("qp_solve_us")
        assert i_f == i_r, k
        np.testing.assert_array_equal(fast.prediction, ref.prediction)
        np.testing.assert_array_equal(fast.planned_outputs, ref.planned_outputs)
        np.testing.assert_array_equal(fast._ws_x, ref._ws_x)
        np.testing.assert_array_equal(fast._ws_y, ref._ws_y)
        assert fast._rho == ref._rho and fast.qp_status == ref.qp_status
        solved += i_f["qp_iter"] > 0
        shortcut += i_f["qp_iter"] == 0
        u = u_f + (rng.uniform(-0.02, 0.02, 3) if k % 7 == 3 else 0.0)
        if k == 200:  # an opening applied outside the limits: the next moves go back as far as allowed
            u = np.array([0.1, u[1], 0.99])
        for m in (fast, ref):
            m.observe_applied(u)
        x = A @ x + B @ (u - lin.beta_bar)
        y = lin.q_bar + C @ x
    assert solved > 10 and (shortcut > 10) != qp_always, (solved, shortcut)


@pytest.mark.parametrize("M", [1, 3])
def test_bounded_move_matches_independent_solver(lin, M):
    """Opening and rate bounds active: the QP equals scipy's bounded least squares (M = 1) / is feasible."""
    s = MPCSettings(control_horizon=M, du_max=0.02, model_horizon=100)
    mpc = MPC.from_linear_model(lin, s)
    rng = np.random.default_rng(10 + M)
    for _ in range(20):
        free, r = _free_and_r(mpc, rng, scale=0.8)  # big errors: the rate bound binds
        u_prev = np.array([0.35, 0.99, 0.5])  # close to the upper opening bound
        u = _solve_with(mpc, free, r, u_prev)
        du = u - u_prev
        assert np.all(np.abs(du) <= 0.02 + 1e-7) and np.all(u <= 1.0 + 1e-9) and np.all(u >= 0.0)
        if M == 1:
            Wq = np.sqrt(np.repeat(mpc.q, mpc.P))
            Wr = np.sqrt(mpc.r)
            Astack = np.vstack([Wq[:, None] * mpc.A, np.diag(Wr)])
            b = np.concatenate([Wq * (np.repeat(r, mpc.P) - free), np.zeros(3)])
            lo = np.maximum(-0.02, 0.0 - u_prev)
            hi = np.minimum(0.02, 1.0 - u_prev)
            ref = lsq_linear(Astack, b, bounds=(lo, hi), tol=1e-14).x
            assert np.allclose(du, ref, atol=1e-6), np.abs(du - ref).max()


def _simulate_linear(lin, mpc, r_of_k, n_steps, gain=1.0, applied=None):
    """Closed loop of the MPC with the linear plant model itself (perfect model when gain == 1)."""
    A, B, C = (np.asarray(M) for M in (lin.ss.A, lin.ss.B, lin.ss.C))
    x = np.zeros(A.shape[0])
    u_bar, y_bar = lin.beta_bar, lin.q_bar
    y = y_bar.copy()
    mpc.reset(u_bar, y)
    errs, ys = [], []
    for k in range(n_steps):
        u = mpc.step(float(k), y, r_of_k(k))
        errs.append([mpc.info[f"err[{i}]"] for i in (1, 2, 3)])
        if applied is not None:
            u = applied(k, u)
            mpc.observe_applied(u)
        x = A @ x + B @ (u - u_bar)
        y = y_bar + gain * (C @ x)
        ys.append(y)
    return np.array(errs), np.array(ys)


def test_perfect_model_has_no_prediction_error(lin):
    """Eq. 18/19 bookkeeping: on its own model the DMC predicts every sample exactly."""
    mpc = MPC.from_linear_model(lin, MPCSettings(control_horizon=3, model_horizon=400))  # no truncation
    errs, ys = _simulate_linear(lin, mpc, lambda k: lin.q_bar + (0.1 if k >= 5 else 0.0), 200)
    assert np.max(np.abs(errs)) <= 1e-9, np.max(np.abs(errs))
    assert np.allclose(ys[-1], lin.q_bar + 0.1, atol=1e-4)


def test_prediction_uses_the_applied_input(lin):
    """When another input is applied (fusion), observe_applied keeps the prediction exact."""
    mpc = MPC.from_linear_model(lin, MPCSettings(model_horizon=400))
    rng = np.random.default_rng(3)
    perturb = rng.uniform(-0.01, 0.01, (150, 3))
    errs, _ = _simulate_linear(lin, mpc, lambda k: lin.q_bar + 0.1, 150, applied=lambda k, u: u + perturb[k])
    assert np.max(np.abs(errs)) <= 1e-9
    # without observe_applied the MPC would predict with its own move and be wrong
    mpc2 = MPC.from_linear_model(lin)
    A, B, C = (np.asarray(M) for M in (lin.ss.A, lin.ss.B, lin.ss.C))
    x = np.zeros(A.shape[0])
    y = lin.q_bar.copy()
    mpc2.reset(lin.beta_bar, y)
    worst = 0.0
    for k in range(150):
        u = mpc2.step(float(k), y, lin.q_bar + 0.1) + perturb[k]
        worst = max(worst, max(abs(mpc2.info[f"err[{i}]"]) for i in (1, 2, 3)))
        x = A @ x + B @ (u - lin.beta_bar)
        y = lin.q_bar + C @ x
    assert worst > 1e-4


def test_offset_free_under_gain_mismatch(lin):
    """The error feedback (h > 0) removes the offset when the plant gain is 40 % off."""
    mpc = MPC.from_linear_model(lin)
    _, ys = _simulate_linear(lin, mpc, lambda k: lin.q_bar + 0.2, 600, gain=1.4)
    assert np.allclose(ys[-1], lin.q_bar + 0.2, atol=1e-4), ys[-1] - lin.q_bar - 0.2


def test_soft_limits_hold(lin):
    # flow ceiling below the set-point of loop 1: the plan stays at the ceiling instead of the set-point
    s = MPCSettings(y_max=(2.05, 10.0, 10.0), control_horizon=2)
    mpc = MPC.from_linear_model(lin, s)
    _, ys = _simulate_linear(lin, mpc, lambda k: np.array([2.5, 1.5, 3.0]), 300)
    assert ys[-50:, 0].mean() == pytest.approx(2.05, abs=0.005) and ys[100:, 0].max() <= 2.06
    # whole-well flow floor (the safety pressure, through the wellhead curve)
    s = MPCSettings(total_flow_min=6.4)
    mpc = MPC.from_linear_model(lin, s)
    _, ys = _simulate_linear(lin, mpc, lambda k: np.array([1.5, 1.5, 3.0]), 300)
    assert ys[-1].sum() == pytest.approx(6.4, abs=0.01)
    assert ys[-1, 0] > 1.6  # gave up part of loop 1's set-point to keep the floor


def test_failed_solve_falls_back_safely(lin):
    mpc = MPC.from_linear_model(lin, MPCSettings(max_iter=1, eps_abs=1e-12, eps_rel=1e-12, du_max=0.01))
    mpc.reset(lin.beta_bar, lin.q_bar)
    u = mpc.step(0.0, lin.q_bar, lin.q_bar + 1.0)
    assert mpc.info["qp_fallback"] == 1.0 and mpc.qp_status != "solved"
    assert np.all(np.abs(u - lin.beta_bar) <= 0.01 + 1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"prediction_horizon": 0}, r"prediction_horizon must be an integer >= 1, got 0"),
        ({"control_horizon": 0}, r"control_horizon must be an integer >= 1, got 0"),
        ({"control_horizon": 30}, r"control_horizon must be <= prediction_horizon \(25\), got 30"),
        ({"q_weight": (0.2, -0.15, 0.5)}, r"q_weight must be >= 0, got \(0.2, -0.15, 0.5\)"),
        ({"q_weight": 0.0}, r"q_weight must not be all zero"),
        ({"r_weight": -1.0}, r"r_weight must be >= 0, got -1.0"),
        ({"correction": (0.35, 1.5, 0.15)}, r"correction must be in \[0, 1\]"),
        ({"du_max": 0.0}, r"du_max must be > 0 \(or inf\), got 0.0"),
        ({"du_max": math.nan}, r"du_max must be > 0 \(or inf\), got nan"),
        ({"model_horizon": 10}, r"model_horizon must be None or an integer >= prediction_horizon \(25\), got 10"),
        ({"q_weight": "high"}, r"q_weight must be a number or a sequence of numbers, got 'high'"),
    ],
)
def test_bad_settings(kwargs, match):
    with pytest.raises(ControllerSettingsError, match=match):
        MPCSettings(**kwargs)


def test_bad_settings_against_the_model(lin):
    with pytest.raises(ControllerSettingsError, match=r"q_weight must have 3 values \(one per loop\), got 2"):
        MPC.from_linear_model(lin, MPCSettings(q_weight=(0.2, 0.1)))
    with pytest.raises(ControllerSettingsError, match=r"u_min must be < u_max"):
        MPC.from_linear_model(lin, MPCSettings(u_min=0.5, u_max=0.5))
    with pytest.raises(ControllerSettingsError, match=r"unknown setting\(s\) \['horizon'\]"):
        MPCSettings.from_dict({"horizon": 3})


def test_bad_inputs(lin):
    mpc = MPC.from_linear_model(lin)
    with pytest.raises(ControllerInputError, match="before reset"):
        mpc.step(0.0, lin.q_bar, lin.q_bar)
    mpc.reset(lin.beta_bar, lin.q_bar)
    with pytest.raises(ControllerInputError, match=r"y must be finite"):
        mpc.step(0.0, [2.0, math.nan, 3.0], lin.q_bar)
    with pytest.raises(ControllerInputError, match=r"r must have 3 values \(one per loop\), got 2"):
        mpc.step(0.0, lin.q_bar, [1.0, 2.0])
    with pytest.raises(ControllerInputError, match=rf"prediction must have shape \(3, {mpc.Nm}\), got \(3, 24\)"):
        mpc.seed_prediction(np.zeros((3, 24)))
    with pytest.raises(ControllerInputError, match="prediction must be finite"):
        mpc.seed_prediction(np.full((3, mpc.Nm), math.nan))
    with pytest.raises(ControllerInputError, match="before reset"):
        MPC.from_linear_model(lin).seed_prediction(np.zeros((3, 25)))


def test_seeded_prediction_is_what_the_next_step_corrects(lin):
    """seed_prediction replaces y~_N1; the next step's error feedback (Eq. 18) starts from it."""
    mpc = MPC.from_linear_model(lin)
    mpc.reset(lin.beta_bar, lin.q_bar)
    assert np.array_equal(mpc.prediction, np.repeat(lin.q_bar[:, None], mpc.Nm, axis=1))
    pred = np.repeat(lin.q_bar[:, None], mpc.Nm, axis=1) + 0.01 * np.arange(mpc.Nm)
    mpc.seed_prediction(pred)
    assert np.array_equal(mpc.prediction, pred)
    mpc.step(0.0, lin.q_bar + 0.02, lin.q_bar)
    assert [mpc.info[f"err[{i}]"] for i in (1, 2, 3)] == pytest.approx([0.02] * 3, abs=1e-15)
    assert np.array_equal(mpc.applied_input, mpc.proposed_input)


def test_pressure_limit_from_a_scenario(tmp_path):
    """`total_flow_min = "Pm"` in a scenario becomes the whole-well flow at the safety pressure."""
    import tomllib

    from cosim.design import controller_config
    from cosim.scenario import find_scenario, scenario_from_dict
    from fmu_plant.hydraulics import flow_at_pressure

    path = find_scenario("paper_flow_control")
    data = tomllib.loads(path.read_text())
    data["controllers"]["mpc"]["total_flow_min"] = "Pm"
    sc = scenario_from_dict(data, "s.toml", base_dir=path.parent)
    expected = flow_at_pressure(sc.well, sc.well.Pm_MPa, 1.0)
    assert controller_config(sc).mpc.total_flow_min == pytest.approx(expected)
    assert 4.0 < expected < 5.0  # m^3/h: the downhole pressure reaches Pm = 6.2 MPa below 4.55 m^3/h
