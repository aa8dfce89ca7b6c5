"""The paper's own readings of its controller equations, each against an independent calculation: Eq. 20's
state-feedback decoupling (hand-derived 1-layer law, python-control on a coupled 2-layer plant with dead time),
Eq. 23b as printed (a sample-by-sample simulation of its two plant copies), the closed form of Eq. 35-38a
(Tustin and the order-2 reduction of an exactly second-order system, the analytic first peak against a fine
time grid), the w = 0 -> MPC and w = 1 -> cascade limits of every new structure, and the overshoot
tolerance's boundary (``sigma <= tol`` is overshoot-free)."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest

from controllers.cascade import CascadeSettings, PaperCascade
from controllers.decoupler import StateFeedbackDecoupler, StaticDecoupler, dominant_poles, relative_degrees
from controllers.exceptions import ControllerSettingsError
from controllers.factory import ControllerConfig, build_controller
from controllers.fusion import FusionSettings, LiteralFusion, PaperFusion
from controllers.mpc import MPC, MPCSettings
from controllers.pid import PID, PIDSettings
from controllers.structures import generalized_model, inner_loop_model
from controllers.weights import _Responses, optimal_weights, overshoot_curve, tolerance_curve
from controllers.weights_closed_form import (
    SecondOrder,
    closed_form_weights,
    pade_second_order,
    reduce_response,
    tustin_taylor,
)
from fmu_plant.linear import linearize
from fmu_plant.scaling import well_for_layers


def _model(A, B, C, te=1.0, beta_bar=None):
    A, B, C = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C))
    n = B.shape[1]
    G = C @ np.linalg.solve(np.eye(A.shape[0]) - A, B)
    bb = np.full(n, 0.5) if beta_bar is None else np.asarray(beta_bar, dtype=float)
    return SimpleNamespace(A=A, B=B, C=C, te=te, gain=G, beta_bar=bb, q_bar=np.ones(n), n_layers=n)


@pytest.fixture(scope="module")
def lin(well):
    return linearize(well, te=1.0)


@pytest.fixture(scope="module")
def lin1():
    return linearize(well_for_layers(1), te=1.0)


CFG1 = ControllerConfig.from_dict({}, n_loops=1)  # the paper's settings of loop 1, one loop


# ---------------------------------------------------------------------------------------------------
# Eq. 20: state-feedback decoupling with placed poles
# ---------------------------------------------------------------------------------------------------
def test_state_feedback_one_layer_is_the_hand_law():
    # x+ = a x + b u, y = c x: relative degree 1, K = (c a - p c) / (c b), M = (1 - p) g / (c b)
    a, b, c, p = 0.8, 0.5, 2.0, 0.3
    g = c * b / (1 - a)
    m = _model([[a]], [[b]], [[c]])
    dec = StateFeedbackDecoupler(m, poles=p)
    assert dec.relative_degrees.tolist() == [1]
    assert dec.K[0, 0] == pytest.approx((c * a - p * c) / (c * b), rel=1e-12)
    assert dec.D[0, 0] == pytest.approx((1 - p) * g / (c * b), rel=1e-12)
    assert dec.closed_loop_poles[0] == pytest.approx(p, abs=1e-12)
    # the loop is y[k+1] = p y[k] + (1 - p) g (v - u_bar)
    dec.reset(m.beta_bar)
    x, y = 0.0, 0.0
    for _ in range(5):
        u = dec.apply(m.beta_bar + 1.0)
        dec.advance(u)
        x = a * x + b * (u[0] - m.beta_bar[0])
        y_next = c * x
        assert y_next == pytest.approx(p * y + (1 - p) * g, abs=1e-12)
        y = y_next


@pytest.mark.slow  # python-control's import
def test_state_feedback_decouples_a_coupled_plant_with_dead_time():
    """2 layers, a coupled static gain, first-order nozzles, layer 2's flow measured one sample late: python-control's
    frequency response of (A - B K, B M, C) is diag(g_i (1 - p_i) z^-(d_i - 1) / (z - p_i))."""
    control = pytest.importorskip("control")
    a1, a2 = 0.85, 0.7
    # states: nozzle 1, nozzle 2, a one-sample register holding layer 2's flow
    A = np.array([[a1, 0, 0], [0, a2, 0], [-0.6, 1.5, 0]])
    B = np.array([[1 - a1, 0], [0, 1 - a2], [0, 0]])
    C = np.array([[2.0, -0.4, 0.0], [0.0, 0.0, 1.0]])
    m = _model(A, B, C)
    p = np.array([0.5, 0.6])
    dec = StateFeedbackDecoupler(m, poles=p)
    assert dec.relative_degrees.tolist() == [1, 2]
    sys = control.ss(A - B @ dec.K, B @ dec.D, C, np.zeros((2, 2)), 1.0)
    g = np.diag(m.gain)
    for om in (0.05, 0.4, 1.3, 2.9):
        z = np.exp(1j * om)
        H = sys(z)
        want = np.diag([g[0] * (1 - p[0]) / (z - p[0]), g[1] * (1 - p[1]) / (z * (z - p[1]))])
        np.testing.assert_allclose(H, want, atol=1e-12)
    # at steady state it is the static decoupler
    st = StaticDecoupler(m.gain, m.beta_bar)
    u = np.array([0.61, 0.37])
    np.testing.assert_allclose(dec.inverse(u), st.inverse(u), atol=1e-12)
    assert np.max(np.abs(dec.closed_loop_poles)) < 1


def test_state_feedback_on_the_paper_plant(well, lin):
    dec = StateFeedbackDecoupler(lin)
    assert dec.relative_degrees.tolist() == [1, 1, 1]  # the 0.176 s dead time is a fraction of te = 1 s
    # default poles: each nozzle's slow actuator pole, exp(te s1), s1 the slow root of m s^2 + mu s + eps (Eq. 10)
    for i in range(3):
        s1 = max(np.roots([well.act_m_s2[i], well.act_mu_s[i], well.act_eps[i]]).real)
        assert dec.poles[i] == pytest.approx(math.exp(s1 * lin.te), rel=1e-9)
    np.testing.assert_allclose(dominant_poles(lin.A, lin.B, lin.C), dec.poles)
    assert np.max(np.abs(dec.closed_loop_poles)) < 1
    gm = inner_loop_model(lin, PID(PIDSettings(), 3, 1.0), dec)
    np.testing.assert_allclose(gm.gain, lin.gain, atol=1e-9)  # full set-point map: the plant's gain


def test_state_feedback_refuses_what_it_cannot_do():
    with pytest.raises(ControllerSettingsError, match=r"poles must be in \[0, 1\)"):
        StateFeedbackDecoupler(_model([[0.5]], [[1.0]], [[1.0]]), poles=1.0)
    # a non-minimum-phase zero outside the unit circle would be cancelled: refused
    A = np.array([[0.5, 0.0], [0.0, 0.2]])
    B = np.array([[1.0], [1.0]])
    C = np.array([[1.0, -1.5]])  # (z - 0.2) - 1.5 (z - 0.5) = -0.5 z + 0.55: zero at 1.1
    with pytest.raises(ControllerSettingsError, match="invariant"):
        StateFeedbackDecoupler(_model(A, B, C), poles=0.3)
    with pytest.raises(ControllerSettingsError, match="no input reaches output 1"):
        relative_degrees(np.eye(2) * 0.5, np.array([[1.0], [0.0]]), np.array([[0.0, 1.0]]))
    with pytest.raises(ControllerSettingsError, match="needs a paper structure"):
        build_controller(
            "cascade",
            linearize(well_for_layers(1), te=1.0),
            dataclasses.replace(CFG1, cascade=CascadeSettings(structure="planned_output", decoupler="state_feedback")),
        )


# ---------------------------------------------------------------------------------------------------
# Eq. 23b as printed
# ---------------------------------------------------------------------------------------------------
def test_literal_model_is_eq23b_signal_flow(lin):
    """The literal design model against a sample-by-sample simulation of Eq. 23b's signal flow."""
    pid = PID(PIDSettings(), 3, 1.0)
    dec = StaticDecoupler.from_linear_model(lin)
    w = np.array([0.3, 0.7, 0.5])
    gm = generalized_model(lin, pid, dec, w, form="literal")
    Ap, Bp, Cp, Dp = (np.asarray(M) for M in pid.state_matrices())
    S, G = lin.gain, lin.gain
    n, T = 3, 40
    a = np.zeros((n, n, T))
    for j in range(n):
        s = np.zeros(Ap.shape[0])
        xm = np.zeros(lin.A.shape[0])
        xc = np.zeros(lin.A.shape[0])
        u = np.zeros(n)
        u[j] = 1.0
        for k in range(T):
            y_mo = lin.C @ xm
            pid_in = np.concatenate([S @ u, w * y_mo])  # the PID's inputs [r, y]: r = S u, y = w C x_mo
            v = Cp @ s + Dp @ pid_in
            s = Ap @ s + Bp @ pid_in
            e_open = u - np.linalg.solve(G, w * y_mo)  # the direct copy's u - w C x_mo, in openings
            xm = lin.A @ xm + lin.B @ (dec.D @ v)
            xc = lin.A @ xc + lin.B @ e_open
            a[:, j, k] = w * (lin.C @ xm) + (1 - w) * (lin.C @ xc)
    np.testing.assert_allclose(gm.step_coefficients(T), a, atol=1e-12)


def test_literal_model_limits(lin):
    pid = PID(PIDSettings(), 3, 1.0)
    dec = StaticDecoupler.from_linear_model(lin)
    T = 60
    np.testing.assert_allclose(
        generalized_model(lin, pid, dec, 0.0, form="literal").step_coefficients(T), lin.step_coefficients(T), atol=1e-12
    )
    np.testing.assert_allclose(
        generalized_model(lin, pid, dec, 1.0, form="literal").step_coefficients(T),
        inner_loop_model(lin, pid, dec).step_coefficients(T),
        atol=1e-12,
    )


# ---------------------------------------------------------------------------------------------------
# w = 0 -> MPC, w = 1 -> cascade, for every new structure
# ---------------------------------------------------------------------------------------------------
def _run(ctrl, model, n=40):
    """Closed loop on the linear model, a set-point step in every loop: the openings applied."""
    x = np.zeros(model.A.shape[0])
    y = model.q_bar.copy()
    r = model.q_bar + np.array([0.1, -0.05, 0.08])[: model.n_layers]
    ctrl.reset(model.beta_bar, y)
    out = []
    for k in range(n):
        u = ctrl.step(k * model.te, y, r)
        ctrl.observe_applied(u)
        x = model.A @ x + model.B @ (u - model.beta_bar)
        y = model.q_bar + model.C @ x
        out.append(u)
    return np.array(out)


@pytest.mark.parametrize(
    "structure,decoupler", [("paper", "state_feedback"), ("literal", "static"), ("literal", "state_feedback")]
)
def test_limits_of_the_new_structures(lin, structure, decoupler):
    ms = MPCSettings(solver="closed-form")
    cs = CascadeSettings(decoupler=decoupler)
    cfg = ControllerConfig(mpc=ms, cascade=cs, fusion=FusionSettings(structure=structure, weights=0.0))
    cls = LiteralFusion if structure == "literal" else PaperFusion
    fus0 = build_controller("fusion", lin, cfg)
    assert type(fus0) is cls
    mpc = MPC.from_linear_model(lin, ms)
    np.testing.assert_allclose(_run(fus0, lin), _run(mpc, lin), atol=1e-9)
    fus1 = build_controller(
        "fusion", lin, dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, weights=1.0))
    )
    casc = build_controller("cascade", lin, cfg)
    assert isinstance(casc, PaperCascade)
    np.testing.assert_allclose(_run(fus1, lin), _run(casc, lin), atol=1e-9)


def test_state_feedback_cascade_state_round_trip(lin):
    cfg = ControllerConfig(mpc=MPCSettings(solver="closed-form"), cascade=CascadeSettings(decoupler="state_feedback"))
    c = build_controller("fusion", lin, dataclasses.replace(cfg, fusion=FusionSettings(weights=0.4)))
    _run(c, lin, 10)
    st = c.get_state()
    assert len(st["decoupler"]) == lin.A.shape[0]
    y, r = lin.q_bar + 0.01, lin.q_bar + 0.1
    u1 = c.step(10.0, y, r)
    c.set_state(st)
    np.testing.assert_array_equal(c.step(10.0, y, r), u1)


def test_weight_search_runs_the_controller_for_state_feedback(lin):
    """The search's responses of a state-feedback fusion are the controller's own closed loop."""
    cfg = ControllerConfig(cascade=CascadeSettings(decoupler="state_feedback"))
    ev = _Responses(lin, cfg, 0.1, 30)
    w = np.array([0.3, 0.6, 0.2])
    y = ev.response(1, w)
    ctrl = build_controller(
        "fusion", lin, dataclasses.replace(cfg, mpc=MPCSettings(solver="closed-form"), fusion=FusionSettings(weights=w))
    )
    x, yk = np.zeros(lin.A.shape[0]), lin.q_bar.copy()
    r = lin.q_bar.copy()
    r[1] += 0.1
    ctrl.reset(lin.beta_bar, yk)
    for k in range(30):
        u = ctrl.step(float(k), yk, r)
        x = lin.A @ x + lin.B @ (u - lin.beta_bar)
        yk = lin.q_bar + lin.C @ x
        np.testing.assert_allclose(y[k + 1], yk, atol=1e-12)


# ---------------------------------------------------------------------------------------------------
# Eq. 35-38a: the closed form
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("te", [1.0, 0.25])
def test_tustin_and_reduction_recover_a_second_order_system(te):
    a1, a2, b1, b2 = 0.6, 0.5, 0.2, 0.5
    # Tustin by hand: s = c (z - 1)/(z + 1), numerator and denominator times (z + 1)^2
    c = 2.0 / te
    zm, zp = np.array([1.0, -1.0]), np.array([1.0, 1.0])
    num = b1 * c * np.polymul(zm, zp) + b2 * np.polymul(zp, zp)
    den = c * c * np.polymul(zm, zm) + a1 * c * np.polymul(zm, zp) + a2 * np.polymul(zp, zp)
    num, den = num / den[0], den / den[0]
    h = np.zeros(int(300 / te))  # impulse response of num(z)/den(z) (z^-1 form: a difference equation)
    for k in range(h.size):
        h[k] = (num[k] if k < 3 else 0.0) - sum(den[j] * h[k - j] for j in (1, 2) if k - j >= 0)
    so = pade_second_order(tustin_taylor(h, te))
    np.testing.assert_allclose([so.alpha1, so.alpha2, so.beta1, so.beta2], [a1, a2, b1, b2], rtol=1e-9)
    # through a step response (reduce_response: Markov parameters = differences, no feed-through)
    z = np.concatenate([[0.0], np.cumsum(h)[:-1]])  # the same system delayed one sample
    so2 = reduce_response(z, te)
    assert so2.gain == pytest.approx(b2 / a2, rel=1e-9)


@pytest.mark.parametrize(
    "so",
    [SecondOrder(0.6, 0.5, 0.2, 0.5), SecondOrder(3.0, 1.0, 5.0, 1.0), SecondOrder(2.0, 1.0, 3.0, 1.0)],
    ids=["underdamped", "real poles, fast zero", "double pole"],
)
def test_analytic_first_peak_against_a_fine_grid(so):
    t = np.arange(0.0, 60.0, 1e-4)
    y = so.step(t)
    k = int(np.argmax(y))
    assert so.peak_time() == pytest.approx(t[k], abs=2e-4)
    assert so.overshoot() == pytest.approx(y[k] / so.gain - 1, abs=1e-9)


def test_eq38_terms_by_hand():
    so = SecondOrder(0.6, 0.5, 0.2, 0.5)
    b = 0.2 / 0.5
    assert so.delta == pytest.approx(math.sqrt(0.5 - 0.09))
    assert so.sigma == pytest.approx(math.sqrt(1 - 0.6 * b + 0.5 * b * b))
    d = so.delta
    theta = math.atan2(2 * 0.2 * d, 2 * 0.5 - 0.6 * 0.2)
    assert so.peak_time() == pytest.approx((math.pi - theta) / d)
    ts = (8 + 2 * math.log(so.sigma)) / 0.6
    assert so.objective(True) == pytest.approx(abs(math.pi - theta - d * ts))
    assert so.objective(False) == pytest.approx(abs(math.pi - theta - d * 8 / 0.6))
    assert math.isnan(SecondOrder(3.0, 1.0, 5.0, 1.0).objective(True))  # real poles: Eq. 38 does not apply


def test_closed_form_matches_the_exact_overshoot_where_the_loop_is_second_order(lin1):
    """One loop: the cascade (w = 1) is a PI-controlled first-order nozzle, close to second order; the reduced
    model's first peak is the exact one there (within 0.1 % of the step)."""
    cfg = dataclasses.replace(CFG1, pid=PIDSettings(kp_pct=3.0, ti_s=1.0, td_s=0.0))
    cf = closed_form_weights(lin1, cfg, points=11)
    assert cf.model_overshoot[0, -1] == pytest.approx(cf.exact_overshoot[0, -1], abs=1e-3)
    assert cf.exact_overshoot[0, -1] > 0.02  # a case with a real first peak
    assert 0.0 <= cf.weights[0] <= 1.0 and cf.cascade_overshoots == (True,)


def test_closed_form_cache_round_trip(lin1, tmp_path, monkeypatch):
    import controllers.weights_closed_form as wcf

    monkeypatch.setenv("WATERFLOOD_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(wcf, "_CF_MEMO", {})
    first = closed_form_weights(lin1, CFG1, points=6)
    files = list((tmp_path / "weights").glob("closed-form-*.json"))
    assert len(files) == 1
    monkeypatch.setattr(wcf, "_CF_MEMO", {})
    again = closed_form_weights(lin1, CFG1, points=6)  # from the file
    np.testing.assert_array_equal(again.weights, first.weights)
    np.testing.assert_array_equal(np.isnan(again.objective), np.isnan(first.objective))
    np.testing.assert_allclose(
        again.objective[np.isfinite(first.objective)], first.objective[np.isfinite(first.objective)]
    )
    assert again.reduced == first.reduced and again.rule == first.rule
    data = json.loads(files[0].read_text(encoding="utf-8"))
    data["weights"] = [0.5]  # a plausible hand edit fails the checksum of key and content, as the optimal ones
    files[0].write_text(json.dumps(data), encoding="utf-8")
    assert wcf._read_cf(files[0], 1) is None
    files[0].write_text("{ not json", encoding="utf-8")  # a corrupt file is recomputed
    monkeypatch.setattr(wcf, "_CF_MEMO", {})
    np.testing.assert_array_equal(closed_form_weights(lin1, CFG1, points=6).weights, first.weights)


def test_closed_form_bad_arguments(lin1):
    with pytest.raises(ControllerSettingsError, match="n_steps >= 50"):
        closed_form_weights(lin1, CFG1, n_steps=20)
    with pytest.raises(ControllerSettingsError, match="degenerate"):
        pade_second_order([1.0, 0.0, 0.0, 0.0])


# ---------------------------------------------------------------------------------------------------
# the overshoot tolerance
# ---------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_tolerance_boundary_is_inclusive(lin1):
    """A weight whose sigma equals the tolerance is overshoot-free (``sigma <= tol``); one ulp below, not."""
    cfg = CFG1
    grid = np.linspace(0.0, 1.0, 5)
    sig = overshoot_curve(lin1, cfg, 0, grid, [1.0], 0.1, 150)
    assert np.all(np.diff(sig) > 0) and sig[2] > 0  # sigma rises with w: W* = [0, w*]
    at = optimal_weights(lin1, cfg, tol=float(sig[2]), coarse=5)
    below = optimal_weights(lin1, cfg, tol=float(np.nextafter(sig[2], 0.0)), coarse=5)
    assert at.weights[0] >= 0.5
    assert below.weights[0] < 0.5


@pytest.mark.slow
def test_tolerance_comes_from_the_settings(lin1):
    cfg = dataclasses.replace(CFG1, fusion=dataclasses.replace(CFG1.fusion, overshoot_tolerance=0.01))
    assert optimal_weights(lin1, cfg, coarse=5).tol == 0.01
    assert optimal_weights(lin1, CFG1, coarse=5).tol == 1e-3
    tols, w = tolerance_curve(lin1, CFG1, [0.02, 0.0, 0.005], coarse=5)
    assert tols.tolist() == [0.0, 0.005, 0.02]
    assert np.all(np.diff(w[:, 0]) >= 0)  # a looser tolerance allows more PID
    with pytest.raises(ControllerSettingsError, match="overshoot_tolerance"):
        FusionSettings(overshoot_tolerance=-0.1)
    with pytest.raises(ControllerSettingsError, match="tolerances"):
        tolerance_curve(lin1, CFG1, [-1.0])


@pytest.mark.parametrize(
    "argv,match",
    [
        (["--tolerance", "-0.1"], r"--tolerance must be in \[0, 1\)"),
        (["--tolerances", "0.01,2"], r"--tolerances must be fractions in \[0, 1\)"),
    ],
)
def test_weights_command_refuses_bad_tolerances(argv, match, tmp_path, capsys):
    from cosim.cli import main

    assert main(["weights", "paper_flow_control", "--out", str(tmp_path / "w"), *argv]) != 0
    assert re.search(match, capsys.readouterr().err)
    assert not (tmp_path / "w").exists()


def test_new_settings_survive_the_controller_fmu_parameters():
    """decoupler "state_feedback", structure "literal" and the tolerance as FMU parameter values and back."""
    from controllers.fmu_variables import config_from_values, setting_values

    cfg = ControllerConfig(
        cascade=CascadeSettings(decoupler="state_feedback"),
        fusion=FusionSettings(structure="literal", overshoot_tolerance=0.02, weights=(0.1, 0.2, 0.3)),
    )
    values = setting_values("fusion", cfg, 3)
    assert values["cascade.decoupler"] == 2 and values["fusion.structure"] == 2
    assert values["fusion.overshoot_tolerance"] == 0.02
    back = config_from_values("fusion", values, 3)
    assert back.cascade == cfg.cascade and back.fusion == cfg.fusion
    # the earlier encodings are unchanged: 0 static, 1 none; 0 paper, 1 blend
    none = dataclasses.replace(cfg, cascade=CascadeSettings(decoupler="none"), fusion=FusionSettings(structure="blend"))
    v = setting_values("fusion", none, 3)
    assert v["cascade.decoupler"] == 1 and v["fusion.structure"] == 1


@pytest.mark.slow
def test_weights_command_prints_both_rules_and_the_tolerance_curve(tmp_path, capsys):
    from cosim.cli import main

    assert main(["weights", "paper_flow_control", "--out", str(tmp_path), "--tolerances", "0.001,0.01"]) == 0
    out = capsys.readouterr().out
    assert "closed form (Eq. 35-38a" in out and "difference" in out and "w*(overshoot tolerance)" in out
    rows = [line.split() for line in out.split("closed form (Eq. 35-38a")[1].splitlines()[2:5]]
    for r in rows:  # loop, exact w*, closed-form w*, their difference
        assert float(r[3]) == pytest.approx(float(r[2]) - float(r[1]), abs=1.5e-3)
    for name in ("fig18_weights.png", "weights_tolerance.png", "weights_closed_form.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
