"""Decoupler and output fusion (Eq. 20-28): the paper structure and the blend, their laws and their limits."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.cascade import CascadeSettings
from controllers.decoupler import StaticDecoupler
from controllers.exceptions import ControllerSettingsError
from controllers.factory import ControllerConfig, build_controller
from controllers.fusion import BlendFusion, FusionSettings, PaperFusion
from controllers.mpc import MPC
from controllers.pid import PID, PIDSettings
from controllers.structures import generalized_model
from fmu_plant.dynamics import WellDynamics
from fmu_plant.linear import linearize


@pytest.fixture(scope="module")
def lin(well):
    return linearize(well, te=1.0)


def _setpoints(k):
    return np.array([2.0 if k < 40 else 1.6, 1.5 if k < 70 else 1.9, 3.0 if k < 70 else 3.3])


def _closed_loop(well, ctrl, n=150, start=None):
    """Controller against the nonlinear plant model; returns the openings and flows of every sample."""
    model = WellDynamics(well, beta_act0=start)
    y = model.outputs["q"]
    ctrl.reset(model.outputs["beta_act"], y)
    us, ys = [], []
    for k in range(n):
        u = ctrl.step(float(k), y, _setpoints(k))
        ctrl.observe_applied(u)
        y = model.step(float(k), 1.0, u)["q"]
        us.append(u)
        ys.append(y)
    return np.array(us), np.array(ys)


def test_static_decoupler_diagonalises_the_gain(lin):
    dec = StaticDecoupler.from_linear_model(lin)
    GD = lin.gain @ dec.D
    assert np.allclose(GD, np.diag(np.diag(lin.gain)), atol=1e-12)
    v = lin.beta_bar + np.array([0.01, -0.02, 0.03])
    assert np.allclose(dec.inverse(dec.apply(v)), v, atol=1e-14)
    with pytest.raises(ControllerSettingsError, match="singular"):
        StaticDecoupler(np.ones((3, 3)), lin.beta_bar)


@pytest.mark.parametrize("loop", [0, 1, 2])
def test_decoupler_cuts_interaction(well, lin, loop):
    """With the decoupler a set-point step in one loop moves the others by at most 30 % of what it does
    without (PID loops of Table 3 on the nonlinear plant)."""
    dec = StaticDecoupler.from_linear_model(lin)
    others = [j for j in range(3) if j != loop]
    dev = {}
    for use in (False, True):
        pid = PID(PIDSettings(), 3, 1.0)
        model = WellDynamics(well)
        y = model.outputs["q"]
        u0 = np.array(well.beta_init)
        pid.reset(dec.inverse(u0) if use else u0, y)
        r = lin.q_bar.copy()
        r[loop] += 0.1
        worst = np.zeros(2)
        for k in range(200):
            v = pid.step(float(k), y, r)
            y = model.step(float(k), 1.0, np.clip(dec.apply(v) if use else v, 0, 1))["q"]
            worst = np.maximum(worst, np.abs(y[others] - lin.q_bar[others]))
        dev[use] = worst
    ratio = dev[True] / dev[False]
    assert np.all(dev[False] > 1e-3)  # there is interaction to remove
    assert np.all(ratio <= 0.3), ratio


BLEND = ControllerConfig(cascade=CascadeSettings(structure="planned_output"), fusion=FusionSettings(structure="blend"))


def _config(structure, w, model_horizon=None, **fusion):
    base = ControllerConfig() if structure == "paper" else BLEND
    return dataclasses.replace(
        base,
        mpc=dataclasses.replace(base.mpc, model_horizon=model_horizon),
        fusion=dataclasses.replace(base.fusion, weights=w, **fusion),
    )


def test_default_structure_is_the_papers(lin):
    assert FusionSettings().structure == "paper"
    assert isinstance(build_controller("fusion", lin), PaperFusion)
    assert isinstance(build_controller("fusion", lin, BLEND), BlendFusion)


@pytest.mark.parametrize("structure", ["paper", "blend"])
def test_fusion_with_w0_is_the_mpc_alone(well, lin, structure):
    u_f, y_f = _closed_loop(well, build_controller("fusion", lin, _config(structure, 0.0)), start=[0.1] * 3)
    u_m, y_m = _closed_loop(well, MPC.from_linear_model(lin), start=[0.1] * 3)
    assert np.max(np.abs(y_f - y_m)) <= 1e-9 and np.max(np.abs(u_f - u_m)) <= 1e-9, np.max(np.abs(y_f - y_m))


@pytest.mark.parametrize(("structure", "cascade"), [("paper", "paper"), ("blend", "planned_output")])
def test_fusion_with_w1_is_the_cascade_alone(well, lin, structure, cascade):
    u_f, y_f = _closed_loop(well, build_controller("fusion", lin, _config(structure, 1.0)), start=[0.1] * 3)
    casc = build_controller("cascade", lin, ControllerConfig(cascade=CascadeSettings(structure=cascade)))
    u_c, y_c = _closed_loop(well, casc, start=[0.1] * 3)
    assert np.max(np.abs(y_f - y_c)) <= 1e-9 and np.max(np.abs(u_f - u_c)) <= 1e-9, np.max(np.abs(y_f - y_c))


def test_paper_fusion_law(well, lin):
    """u = clip((1 - w) u_M + w clip(beta_bar + D (v - beta_bar))) with v = PID(r_c = q_bar + G du_M, y); the MPC
    is designed on the generalized system for w and keeps its own u_M as its input."""
    w = np.array([0.2, 0.5, 0.9])
    fus = build_controller("fusion", lin, _config("paper", tuple(w)))
    gm = generalized_model(lin, PID(PIDSettings(), 3, 1.0), StaticDecoupler.from_linear_model(lin), w)
    assert np.max(np.abs(fus.mpc.a - gm.step_coefficients(fus.mpc.Nm))) <= 1e-12
    model = WellDynamics(well, beta_act0=[0.1] * 3)
    y = model.outputs["q"]
    fus.reset(model.outputs["beta_act"], y)
    for k in range(150):
        u = fus.step(float(k), y, _setpoints(k))
        info = fus.info
        u_m, u_c, r_c = (np.array([info[f"{name}[{i}]"] for i in (1, 2, 3)]) for name in ("u_m", "u_c", "r_c"))
        assert np.allclose(r_c, lin.q_bar + lin.gain @ (u_m - lin.beta_bar), atol=1e-12)
        assert np.allclose(u, np.clip((1 - w) * u_m + w * u_c, 0, 1), atol=1e-15)
        assert [info[f"w[{i}]"] for i in (1, 2, 3)] == w.tolist()
        fus.observe_applied(u)
        assert np.array_equal(fus.mpc.applied_input, u_m)  # the prediction is updated with u_M (Eq. 19/28)
        y = model.step(float(k), 1.0, u)["q"]
    assert np.allclose(y, _setpoints(149), rtol=0.01)


@pytest.mark.parametrize("w", [(0.3, 0.3, 0.3), (0.05, 0.6, 0.95)])
def test_paper_fusion_predicts_the_loop_exactly(lin, w):
    """On the linear plant (no limit active) the MPC's prediction error is zero: the generalized system is the
    closed loop of both branches that runs (Eq. 28's correction then has nothing to correct)."""
    fus = build_controller("fusion", lin, _config("paper", w, model_horizon=2000))
    A, B, C = (np.asarray(M) for M in (lin.ss.A, lin.ss.B, lin.ss.C))
    x = np.zeros(A.shape[0])
    y = lin.q_bar.copy()
    fus.reset(lin.beta_bar, y)
    worst = 0.0
    for k in range(200):
        r = lin.q_bar + np.array([0.1 if k >= 5 else 0.0, 0.0, -0.08 if k >= 80 else 0.0])
        u = fus.step(float(k), y, r)
        worst = max(worst, *(abs(fus.info[f"mpc.err[{i}]"]) for i in (1, 2, 3)))
        x = A @ x + B @ (u - lin.beta_bar)
        y = lin.q_bar + C @ x
    assert worst <= 1e-9, worst


def test_superposition_design_model_runs_and_differs(well, lin):
    w = (0.3, 0.5, 0.7)
    sup = build_controller("fusion", lin, _config("paper", w, generalized_model="superposition"))
    assert sup.design.form == "superposition"
    _, y_s = _closed_loop(well, sup, start=[0.1] * 3)
    _, y_c = _closed_loop(well, build_controller("fusion", lin, _config("paper", w)), start=[0.1] * 3)
    assert np.allclose(y_s[-1], _setpoints(149), rtol=0.01)
    assert np.max(np.abs(y_s - y_c)) > 1e-3


def test_set_weights_redesigns_the_paper_mpc(lin):
    fus = build_controller("fusion", lin, _config("paper", 0.5))
    a_half = fus.mpc.a.copy()
    fus.set_weights([0.1, 0.9, 0.4])
    assert fus.w.tolist() == [0.1, 0.9, 0.4] and np.array_equal(fus.design.weights, fus.w)
    ref = build_controller("fusion", lin, _config("paper", (0.1, 0.9, 0.4)))
    assert np.array_equal(fus.mpc.a, ref.mpc.a) and not np.array_equal(fus.mpc.a[:, :, :25], a_half[:, :, :25])
    with pytest.raises(ControllerSettingsError, match=r"weights must be in \[0, 1\]"):
        fus.set_weights([0.1, 1.1, 0.4])


def test_blend_fusion_blends_per_loop_and_corrects_the_mpc_with_the_fused_input(well, lin):
    w = np.array([0.2, 0.5, 0.9])
    fus = build_controller("fusion", lin, _config("blend", tuple(w)))
    model = WellDynamics(well, beta_act0=[0.1] * 3)
    y = model.outputs["q"]
    fus.reset(model.outputs["beta_act"], y)
    for k in range(60):
        u = fus.step(float(k), y, _setpoints(k))
        info = fus.info
        u_c = np.array([info[f"u_c[{i}]"] for i in (1, 2, 3)])
        u_m = np.array([info[f"u_m[{i}]"] for i in (1, 2, 3)])
        assert np.allclose(u, np.clip(w * u_c + (1 - w) * u_m, 0, 1), atol=1e-15)
        assert np.array_equal(fus.mpc.applied_input, u)
        y = model.step(float(k), 1.0, u)["q"]
    # intermediate weights really differ from both branches
    u_m_alone, _ = _closed_loop(well, MPC.from_linear_model(lin), start=[0.1] * 3, n=60)
    u_f, _ = _closed_loop(well, build_controller("fusion", lin, _config("blend", tuple(w))), start=[0.1] * 3, n=60)
    assert np.max(np.abs(u_f - u_m_alone)) > 1e-3


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: FusionSettings(weights=(0.5, 1.2, 0.1)), r"weights must be in \[0, 1\]"),
        (lambda: FusionSettings(weights=-0.1), r"weights must be in \[0, 1\]"),
        (
            lambda: FusionSettings(structure="sum"),
            r"structure must be one of \['paper', 'blend', 'literal'\], got 'sum'",
        ),
        (
            lambda: FusionSettings(generalized_model="two"),
            r"generalized_model must be one of \['closed-loop', 'superposition'\], got 'two'",
        ),
        (
            lambda: ControllerConfig.from_dict({"fusion": {"structure": "mean"}}),
            r"controllers.fusion: structure must be one of \['paper', 'blend', 'literal'\], got 'mean'",
        ),
        (lambda: ControllerConfig.from_dict({"lqr": {}}), r"unknown table\(s\) \['lqr'\]"),
        (lambda: ControllerConfig.from_dict({"pid": {"kp": 1.0}}), r"controllers.pid: unknown setting\(s\) \['kp'\]"),
        (
            lambda: ControllerConfig.from_dict({"mpc": {"prediction_horizon": 0}}),
            r"controllers.mpc: prediction_horizon must be an integer >= 1, got 0",
        ),
    ],
)
def test_bad_settings(make, match):
    with pytest.raises(ControllerSettingsError, match=match):
        make()


@pytest.mark.parametrize("structure", ["paper", "blend"])
def test_bad_composition(lin, structure):
    with pytest.raises(
        ControllerSettingsError, match=r"controller must be one of \['pid', 'mpc', 'cascade', 'fusion'\]"
    ):
        build_controller("lqr", lin)
    with pytest.raises(ControllerSettingsError, match=r"weights must have 3 values \(one per loop\), got 2"):
        build_controller("fusion", lin, _config(structure, (0.5, 0.5)))
