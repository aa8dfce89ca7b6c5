"""PID loops against hand calculations, python-control closed loops and analytic steady states."""

from __future__ import annotations

import math
import re

import control
import numpy as np
import pytest

from controllers.exceptions import ControllerInputError, ControllerSettingsError
from controllers.pid import PID, PIDSettings


class Fopdt:
    """N first-order-plus-dead-time plants K e^{-d te s}/(tau s + 1), exact ZOH discretisation.

    y[k+1] = a y[k] + K (1 - a) u[k - d], a = exp(-te/tau); y[k] is measured before u[k] is applied.
    """

    def __init__(self, gains, taus, delays, te, u0):
        self.k, self.d, self.te = np.array(gains, float), list(delays), te
        self.a = np.exp(-te / np.array(taus, float))
        self.y = self.k * np.asarray(u0, float)  # steady state
        self.u_hist = [np.asarray(u0, float).copy() for _ in range(max(self.d) + 1)]

    def apply(self, u):
        self.u_hist.append(np.asarray(u, float).copy())
        delayed = np.array([self.u_hist[-(d + 1)][j] for j, d in enumerate(self.d)])
        self.y = self.a * self.y + self.k * (1 - self.a) * delayed

    def tf(self, j):
        """Loop j as a python-control TF, from the continuous plant (c2d ZOH) and z^-d, not from the recursion."""
        g = control.sample_system(control.tf([self.k[j]], [-self.te / math.log(self.a[j]), 1.0]), self.te, "zoh")
        return g * control.tf([1.0], [1.0] + [0.0] * self.d[j], self.te)


def simulate(ctrl, plant, refs):
    """Closed loop: refs has one row of set-points per sample. Returns measured y, applied u, info dicts."""
    ys, us, infos = [], [], []
    for k, r in enumerate(refs):
        y = plant.y.copy()
        u = ctrl.step(k * plant.te, y, r)
        ys.append(y)
        us.append(u)
        infos.append(ctrl.info)
        plant.apply(u)
    return np.array(ys), np.array(us), infos


# 1. open-loop hand calculations -------------------------------------------------------------------------
def test_constant_error_proportional_and_integral_by_hand():
    s = PIDSettings(kp_pct=(2.0, 4.0), ti_s=(2.0, math.inf), td_s=0.0, setpoint_weight=(1.0, 0.5))
    c = PID(s, 2, te=0.5)
    c.reset([0.3, 0.6], [10.0, 20.0])
    # loop 1: Kp = 0.02, b = 1 -> I0 = 0.3, P = 0.02 (12 - 10) = 0.04, integral step Kp te/Ti e = 0.02*0.5/2*2 = 0.01
    # loop 2: Kp = 0.04, b = 0.5 -> I0 = 0.6 - 0.04 (0.5 - 1) 20 = 1.0, P = 0.04 (0.5*21 - 20) = -0.38, Ti = inf
    for k in range(5):
        u = c.step(k * 0.5, [10.0, 20.0], [12.0, 21.0])
        info = c.info
        expected = {"p[1]": 0.04, "i[1]": 0.30 + 0.01 * k, "d[1]": 0.0, "v[1]": 0.34 + 0.01 * k, "sat[1]": 0.0}
        expected |= {"p[2]": -0.38, "i[2]": 1.0, "d[2]": 0.0, "v[2]": 0.62, "sat[2]": 0.0}
        assert info.keys() == expected.keys()
        diff = max(abs(info[key] - val) for key, val in expected.items())
        assert diff < 1e-12, f"sample {k}: max |info - hand| = {diff:.3g}"
        assert np.allclose(u, [0.34 + 0.01 * k, 0.62], rtol=0, atol=1e-12), (k, u)


def test_derivative_of_a_measurement_ramp_follows_the_filter_recursion():
    kp, td, n_f, te, c_ramp = 0.03, 2.0, 5.0, 0.5, 0.1  # c_ramp: m^3/h per sample
    s = PIDSettings(kp_pct=100 * kp, ti_s=math.inf, td_s=td, derivative_filter=n_f)
    c = PID(s, 1, te)
    c.reset([0.5], [10.0])
    ad, bd = td / (td + n_f * te), kp * td * n_f / (td + n_f * te)
    d = []
    for k in range(60):
        c.step(k * te, [10.0 + c_ramp * k], [10.0])
        d.append(c.info["d[1]"])
    k = np.arange(60)
    closed_form = -bd * c_ramp * (1 - ad**k) / (1 - ad)  # solution of D_k = ad D_{k-1} - bd c, D_0 = 0
    err = np.max(np.abs(np.array(d) - closed_form))
    assert err < 1e-14, f"max |D - closed form| = {err:.3g}"
    limit = -kp * td * c_ramp / te  # the filtered derivative of a ramp tends to -Kp Td dy/dt
    assert abs(d[-1] - limit) < 1e-14, f"|D_59 - (-Kp Td c/te)| = {abs(d[-1] - limit):.3g}"
    assert abs(d[1] - limit) > 0.1 * abs(limit)  # and the filter really lags (the test would see a missing filter)


def test_default_tracking_time_rule():
    c = PID(PIDSettings(), 3, te=1.0)
    # sqrt(Ti Td) = 0.819, 0.534, 1.631 s, never below te = 1 s
    assert np.allclose(c.tt, [1.0, 1.0, math.sqrt(2.0 * 1.33)], rtol=1e-12)
    c = PID(PIDSettings(td_s=0.0, ti_s=(3.0, 4.0, 5.0)), 3, te=1.0)
    assert np.allclose(c.tt, [3.0, 4.0, 5.0], rtol=1e-12)  # Td = 0: Tt = Ti
    assert np.allclose(c.kp, [0.0275, 0.03, 0.0767], rtol=1e-12)  # kp_pct read in percent


# 2. closed loop against python-control and analytic steady states --------------------------------------
PLANTS = {"gains": (8.0, 5.0, 10.0), "taus": (2.0, 2.0, 5.0), "delays": (2, 1, 0)}  # m^3/h per unit, s, samples


def test_closed_loop_matches_python_control():
    te, n = 1.0, 200
    c = PID(PIDSettings(), 3, te)  # the paper's gains
    u0 = np.array([0.5, 0.4, 0.6])
    plant = Fopdt(**PLANTS, te=te, u0=u0)
    y0 = plant.y.copy()
    dr = np.array([0.5, -0.3, 0.2])  # small set-point steps at sample 5
    steps = (np.arange(n) >= 5)[:, None] * dr
    c.reset(u0, y0)
    ys, _, infos = simulate(c, plant, y0 + steps)
    assert not any(info[f"sat[{j}]"] for info in infos for j in (1, 2, 3)), "the comparison needs a linear loop"
    for j in range(3):
        c_r, c_y = c.transfer_functions(j)
        closed = control.minreal(control.feedback(plant.tf(j), c_y) * c_r, tol=1e-9, verbose=False)  # G C_r/(1+G C_y)
        assert np.max(np.abs(control.poles(closed))) < 0.95
        ref = control.forced_response(closed, np.arange(n) * te, steps[:, j]).outputs
        err = np.max(np.abs((ys[:, j] - y0[j]) - ref))
        assert err < 1e-9, f"loop {j + 1}: max |y - python-control| = {err:.3g} m^3/h"
        # PI(D): zero steady-state error
        assert abs(ys[-1, j] - y0[j] - dr[j]) < 1e-9, (
            f"loop {j + 1}: steady-state error {ys[-1, j] - y0[j] - dr[j]:.3g}"
        )


def test_proportional_only_steady_state_error():
    te, n = 1.0, 400
    kp_pct = np.array([5.0, 8.0, 4.0])
    c = PID(PIDSettings(kp_pct=tuple(kp_pct), ti_s=math.inf, td_s=0.0), 3, te)
    u0 = np.array([0.5, 0.5, 0.5])
    plant = Fopdt(**PLANTS, te=te, u0=u0)
    y0 = plant.y.copy()
    dr = np.array([1.0, -2.0, 0.5])
    c.reset(u0, y0)
    ys, _, _ = simulate(c, plant, np.tile(y0 + dr, (n, 1)))
    loop_gain = np.array(PLANTS["gains"]) * kp_pct / 100
    expected = dr / (1 + loop_gain)  # steady-state error of P control, r/(1 + K Kp)
    err = np.max(np.abs((y0 + dr - ys[-1]) - expected))
    assert err < 1e-9, f"max |e_ss - r/(1 + K Kp)| = {err:.3g} m^3/h"
    assert np.all(np.abs(expected) > 0.1)  # a real offset, that an integrator would remove


def test_transfer_functions_of_a_pi_and_a_p_loop():
    c = PID(PIDSettings(kp_pct=(2.0, 3.0), ti_s=(4.0, math.inf), td_s=0.0, setpoint_weight=(0.5, 1.0)), 2, te=0.5)
    c_r, c_y = c.transfer_functions(0)
    # C_r = Kp b + Kp te/Ti /(z - 1) = 0.01 + 0.0025/(z - 1);  C_y = 0.02 + 0.0025/(z - 1)
    assert np.allclose(c_r.num[0][0], [0.01, -0.0075]) and np.allclose(c_r.den[0][0], [1, -1])
    assert np.allclose(c_y.num[0][0], [0.02, -0.0175]) and np.allclose(c_y.den[0][0], [1, -1])
    assert c_r.dt == 0.5
    c_r, c_y = c.transfer_functions(1)
    assert np.allclose(control.dcgain(c_r), 0.03) and np.allclose(control.dcgain(c_y), 0.03)
    with pytest.raises(ControllerInputError, match=r"loop must be an integer in \[0, 1\]"):
        c.transfer_functions(2)


# 3. anti-windup --------------------------------------------------------------------------------------
def _windup_run(mode, n_high=150, n_back=150):
    """One loop at u0 = 0.2; set-point 1.2 K (unreachable, u = 1 gives K) for n_high samples, then 0.8 K."""
    te, gain = 1.0, 20.0
    c = PID(PIDSettings(kp_pct=2.75, ti_s=5.0, td_s=0.0, anti_windup=mode), 1, te)
    plant = Fopdt((gain,), (5.0,), (2,), te, [0.2])
    c.reset([0.2], plant.y)
    refs = np.r_[np.full(n_high, 1.2 * gain), np.full(n_back, 0.8 * gain)][:, None]
    ys, us, infos = simulate(c, plant, refs)
    after = us[n_high:, 0]
    stuck = int(np.argmax(after < 1.0)) if np.any(after < 1.0) else len(after)  # samples at u_max after reversal
    iae = float(np.sum(np.abs(refs[n_high:, 0] - ys[n_high:, 0])))  # m^3/h * samples
    return stuck, iae, infos[n_high - 1], us


def test_back_calculation_and_conditional_recover_from_saturation():
    stuck_bc, iae_bc, last_bc, us_bc = _windup_run("back-calculation")
    stuck_ci, iae_ci, _, us_ci = _windup_run("conditional")
    stuck_no, iae_no, last_no, _ = _windup_run("none")
    assert np.sum(us_bc[:150] >= 1.0) > 100 and np.sum(us_ci[:150] >= 1.0) > 100  # really saturated
    # measured: back-calculation 0, conditional 0, none 141 samples at the limit after the error changes sign
    assert stuck_bc <= 3, f"back-calculation stuck {stuck_bc} samples at u_max"
    assert stuck_ci <= 3, f"conditional stuck {stuck_ci} samples at u_max"
    assert stuck_no >= 10, f"no anti-windup stuck only {stuck_no} samples (the scenario does not show windup)"
    # measured IAE over the 150 samples after the reversal: 37 / 28 vs 597 m^3/h*samples
    assert iae_no > 4 * iae_bc, (iae_bc, iae_no)
    assert iae_no > 4 * iae_ci, (iae_ci, iae_no)
    # back-calculation steady state in saturation: Kp te/Ti e + te/Tt (u_max - v) = 0 -> v - u_max = Kp Tt/Ti e,
    # with Tt = Ti (Td = 0) and e = 1.2 K - K = 4 m^3/h: v - 1 = 0.0275 * 4 = 0.11
    assert abs(last_bc["v[1]"] - 1.11) < 1e-9, last_bc
    # without anti-windup, by hand: y stays at K = 20 while u = 1, so after the reversal e = -4 m^3/h, P drops by
    # Kp 8 = 0.22 and the integral falls by Kp te/Ti 4 = 0.022 per sample; v - 1 must be unwound from the last v
    kp, ki_e = 0.0275, 0.0275 * 1.0 / 5.0 * 4.0
    hand = (last_no["v[1]"] - 1.0 - 2 * kp * 4.0 + ki_e) / ki_e
    assert last_no["v[1]"] > 3.0, last_no  # the integral ran away
    assert abs(stuck_no - hand) <= 1.0, f"stuck {stuck_no} samples, hand estimate {hand:.2f}"


# 4. bumpless start and set-point kicks -------------------------------------------------------------------
def test_bumpless_reset():
    rng = np.random.default_rng(1)
    for _ in range(20):
        u0, y0 = rng.uniform(0.05, 0.95, 3), rng.uniform(0.0, 60.0, 3)
        c = PID(PIDSettings(), 3, 1.0)
        c.reset(u0, y0)
        np.testing.assert_array_equal(c.step(0.0, y0, y0), u0)  # b = 1: exact
        c = PID(PIDSettings(setpoint_weight=(0.0, 0.5, 0.8)), 3, 1.0)
        c.reset(u0, y0)
        err = np.max(np.abs(c.step(0.0, y0, y0) - u0))
        assert err <= 1e-15, f"b < 1: max |u - u0| = {err:.3g}"  # I + P with I = u0 - P rounds to 1 ulp


def test_no_proportional_kick_with_zero_setpoint_weight():
    s = PIDSettings(setpoint_weight=0.0)
    c = PID(s, 3, 1.0)
    u0, y0, dr = np.array([0.4, 0.5, 0.6]), np.array([10.0, 20.0, 30.0]), np.array([1.0, -2.0, 0.5])
    c.reset(u0, y0)
    c.step(0.0, y0, y0)
    u1 = c.step(1.0, y0, y0 + dr)  # set-point step, measurement unchanged
    assert np.max(np.abs(u1 - u0)) <= 1e-15, f"first move {u1 - u0} (P and D must not see r)"
    u2 = c.step(2.0, y0, y0 + dr)
    ki = c.kp * 1.0 / np.array(s.ti_s)
    err = np.max(np.abs((u2 - u1) - ki * dr))
    assert err < 1e-15, f"second move must be the integral increment Kp te/Ti e only, max diff {err:.3g}"


def test_no_derivative_kick_on_setpoint_step():
    c = PID(PIDSettings(), 3, 1.0)  # b = 1, Td > 0
    u0, y0, dr = np.array([0.4, 0.5, 0.6]), np.array([10.0, 20.0, 30.0]), np.array([1.0, -2.0, 0.5])
    c.reset(u0, y0)
    c.step(0.0, y0, y0)
    u1 = c.step(1.0, y0, y0 + dr)
    assert all(c.info[f"d[{j}]"] == 0.0 for j in (1, 2, 3)), c.info
    err = np.max(np.abs((u1 - u0) - c.kp * dr))  # only the proportional jump Kp b dr
    assert err < 1e-15, f"max |du - Kp dr| = {err:.3g}"


def test_observe_applied_is_ignored():
    a, b = PID(PIDSettings(), 3, 1.0), PID(PIDSettings(), 3, 1.0)
    for c in (a, b):
        c.reset([0.5] * 3, [10.0] * 3)
    for k in range(5):
        ua = a.step(k, [10.0 - k] * 3, [12.0] * 3)
        a.observe_applied([0.0, 0.0, 0.0])
        ub = b.step(k, [10.0 - k] * 3, [12.0] * 3)
        np.testing.assert_array_equal(ua, ub)


# 5. output limits ------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["back-calculation", "conditional", "none"])
def test_output_always_inside_limits(mode):
    rng = np.random.default_rng(7)
    lo, hi = np.array([0.1, 0.0, 0.3]), np.array([0.9, 0.5, 1.0])
    s = PIDSettings(kp_pct=(50.0, 3.0, 100.0), td_s=(0.0, 1.0, 5.0), anti_windup=mode, u_min=lo, u_max=hi)
    c = PID(s, 3, 0.5)
    c.reset([0.5, 0.2, 0.7], [10.0, 10.0, 10.0])
    n_clipped = 0
    for k in range(1000):
        y, r = rng.normal(10.0, 20.0, 3), rng.normal(10.0, 20.0, 3)
        u = c.step(k * 0.5, y, r)
        assert np.all(u >= lo) and np.all(u <= hi), (k, u)
        v = np.array([c.info[f"v[{j}]"] for j in (1, 2, 3)])
        sat = np.array([c.info[f"sat[{j}]"] for j in (1, 2, 3)])
        np.testing.assert_array_equal(u, np.clip(v, lo, hi))
        np.testing.assert_array_equal(sat, ((v < lo) | (v > hi)).astype(float))
        n_clipped += int(sat.sum())
    assert n_clipped > 300  # the limits were really exercised


# 6. bad settings ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "n_loops", "te", "message"),
    [
        ({"kp_pct": (1.0, 2.0)}, 3, 1.0, "kp_pct must have 3 values (one per loop), got 2"),
        ({"td_s": (0.1, 0.2, 0.3, 0.4)}, 3, 1.0, "td_s must have 3 values (one per loop), got 4"),
        ({"ti_s": (1.0, math.inf)}, 3, 1.0, "ti_s must have 3 values (one per loop), got 2"),
        ({"u_max": (0.9, 0.8)}, 3, 1.0, "u_max must have 3 values (one per loop), got 2"),
        ({"kp_pct": 0.0}, 3, 1.0, "kp_pct must be > 0, got 0.0"),
        ({"kp_pct": (1.0, -2.0, 3.0)}, 3, 1.0, "kp_pct must be > 0, got (1.0, -2.0, 3.0)"),
        ({"ti_s": (1.0, -0.77, 2.0)}, 3, 1.0, "ti_s must be > 0, got (1.0, -0.77, 2.0)"),
        ({"ti_s": 0.0}, 3, 1.0, "ti_s must be > 0, got 0.0"),
        ({"ti_s": math.nan}, 3, 1.0, "ti_s must be a finite number"),
        ({"td_s": -0.1}, 3, 1.0, "td_s must be >= 0, got -0.1"),
        ({"derivative_filter": 0.0}, 3, 1.0, "derivative_filter must be > 0, got 0.0"),
        ({"setpoint_weight": 1.5}, 3, 1.0, "setpoint_weight must be in [0, 1], got 1.5"),
        ({"setpoint_weight": (0.5, -0.1, 1.0)}, 3, 1.0, "setpoint_weight must be in [0, 1], got (0.5, -0.1, 1.0)"),
        (
            {"anti_windup": "clamp"},
            3,
            1.0,
            "anti_windup must be one of ['back-calculation', 'conditional', 'none'], got 'clamp'",
        ),
        ({"tracking_time_s": 0.0}, 3, 1.0, "tracking_time_s must be > 0, got 0.0"),
        ({"u_min": 0.5, "u_max": 0.5}, 3, 1.0, "u_min must be < u_max for every loop, got u_min=0.5, u_max=0.5"),
        ({"u_min": (0.1, 0.6, 0.0), "u_max": 0.5}, 3, 1.0, "u_min must be < u_max for every loop"),
        ({"u_max": 1.2}, 3, 1.0, "u_max must be in [0, 1], got 1.2"),
        ({"u_min": -0.1}, 3, 1.0, "u_min must be in [0, 1], got -0.1"),
        ({"kp_pct": "3"}, 3, 1.0, "kp_pct must be a number or a sequence of numbers, got '3'"),
        ({}, 3, 0.0, "te must be a finite number > 0 s, got 0.0"),
        ({}, 3, -1.0, "te must be a finite number > 0 s, got -1.0"),
        ({}, 0, 1.0, "n_loops must be an integer >= 1, got 0"),
    ],
)
def test_bad_settings(kwargs, n_loops, te, message):
    with pytest.raises(ControllerSettingsError, match=re.escape(message)):
        PID(PIDSettings(**kwargs), n_loops, te)


def test_from_dict():
    s = PIDSettings.from_dict({"kp_pct": [1.0, 2.0, 3.0], "ti_s": [1.0, math.inf, 2.0], "anti_windup": "none"})
    assert s.kp_pct == (1.0, 2.0, 3.0) and s.ti_s == (1.0, math.inf, 2.0)
    assert hash(s) == hash(
        PIDSettings.from_dict({"kp_pct": (1, 2, 3), "ti_s": (1, math.inf, 2), "anti_windup": "none"})
    )
    assert PID(s, 3, 1.0).ki[1] == 0.0  # Ti = inf: no integral action
    with pytest.raises(
        ControllerSettingsError, match=re.escape("pid: unknown setting(s) ['kd', 'ti']; valid settings: [")
    ):
        PIDSettings.from_dict({"kp_pct": 1.0, "ti": 2.0, "kd": 0.1})
    with pytest.raises(ControllerSettingsError, match=re.escape("loop2: td_s must be >= 0, got -1.0")):
        PIDSettings.from_dict({"td_s": -1.0}, where="loop2")
    with pytest.raises(ControllerSettingsError, match="settings must be a PIDSettings"):
        PID({"kp_pct": 1.0}, 3, 1.0)


# 7. bad inputs -----------------------------------------------------------------------------------------
def test_bad_inputs():
    c = PID(PIDSettings(), 3, 1.0)
    with pytest.raises(ControllerInputError, match=re.escape("PID.step called before reset(u0, y0)")):
        c.step(0.0, [1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    with pytest.raises(ControllerInputError, match="u0 must have 3 values"):
        c.reset([0.5, 0.5], [1.0, 2.0, 3.0])
    c.reset([0.5] * 3, [1.0, 2.0, 3.0])
    with pytest.raises(ControllerInputError, match=re.escape("y must be finite, got [1.0, nan, 3.0]")):
        c.step(0.0, [1.0, math.nan, 3.0], [1.0, 2.0, 3.0])
    with pytest.raises(ControllerInputError, match=re.escape("r must have 3 values (one per loop), got 2")):
        c.step(0.0, [1.0, 2.0, 3.0], [1.0, 2.0])
    with pytest.raises(ControllerInputError, match="y must be 3 numbers"):
        c.step(0.0, ["a", 2.0, 3.0], [1.0, 2.0, 3.0])
    # a rejected sample leaves the state untouched
    np.testing.assert_array_equal(c.step(0.0, [1.0, 2.0, 3.0], [1.0, 2.0, 3.0]), [0.5] * 3)
