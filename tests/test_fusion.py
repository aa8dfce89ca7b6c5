"""Decoupler, MPC-PID cascade and output fusion (Eq. 20-22): composition rules and limits."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.cascade import Cascade, CascadeSettings
from controllers.decoupler import StaticDecoupler
from controllers.exceptions import ControllerSettingsError
from controllers.factory import ControllerConfig, build_controller
from controllers.fusion import Fusion, FusionSettings
from controllers.mpc import MPC
from controllers.pid import PID, PIDSettings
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


def test_cascade_feeds_the_mpc_plan_to_the_pid(well, lin):
    casc = build_controller("cascade", lin)
    model = WellDynamics(well)
    y = model.outputs["q"]
    casc.reset(model.outputs["beta_act"], y)
    for k in range(30):
        u = casc.step(float(k), y, _setpoints(50))
        plan_end = casc.mpc.planned_outputs[:, -1]
        info = casc.info
        assert [info[f"r_c[{i}]"] for i in (1, 2, 3)] == pytest.approx(plan_end, abs=0)
        assert [info[f"u_c[{i}]"] for i in (1, 2, 3)] == pytest.approx(u, abs=0)
        # the MPC's model was told the cascade's input, not its own proposal
        assert np.array_equal(casc.mpc._u_applied, u)
        y = model.step(float(k), 1.0, u)["q"]


def test_fusion_with_w0_is_the_mpc_alone(well, lin):
    u_f, y_f = _closed_loop(well, Fusion(build_controller("cascade", lin), FusionSettings(0.0)), start=[0.1] * 3)
    u_m, y_m = _closed_loop(well, MPC.from_linear_model(lin), start=[0.1] * 3)
    assert np.max(np.abs(u_f - u_m)) <= 1e-12 and np.max(np.abs(y_f - y_m)) <= 1e-12


def test_fusion_with_w1_is_the_cascade_alone(well, lin):
    u_f, y_f = _closed_loop(well, Fusion(build_controller("cascade", lin), FusionSettings(1.0)), start=[0.1] * 3)
    u_c, y_c = _closed_loop(well, build_controller("cascade", lin), start=[0.1] * 3)
    assert np.max(np.abs(u_f - u_c)) <= 1e-12 and np.max(np.abs(y_f - y_c)) <= 1e-12


def test_fusion_blends_per_loop_and_corrects_the_mpc_with_the_fused_input(well, lin):
    w = np.array([0.2, 0.5, 0.9])
    fus = build_controller("fusion", lin, ControllerConfig(fusion=FusionSettings(tuple(w))))
    model = WellDynamics(well, beta_act0=[0.1] * 3)
    y = model.outputs["q"]
    fus.reset(model.outputs["beta_act"], y)
    for k in range(60):
        u = fus.step(float(k), y, _setpoints(k))
        info = fus.info
        u_c = np.array([info[f"u_c[{i}]"] for i in (1, 2, 3)])
        u_m = np.array([info[f"u_m[{i}]"] for i in (1, 2, 3)])
        assert np.allclose(u, np.clip(w * u_c + (1 - w) * u_m, 0, 1), atol=1e-15)
        assert np.array_equal(fus.mpc._u_applied, u)
        y = model.step(float(k), 1.0, u)["q"]
    # intermediate weights really differ from both branches
    u_m_alone, _ = _closed_loop(well, MPC.from_linear_model(lin), start=[0.1] * 3, n=60)
    u_f, _ = _closed_loop(
        well, build_controller("fusion", lin, ControllerConfig(fusion=FusionSettings(tuple(w)))), start=[0.1] * 3, n=60
    )
    assert np.max(np.abs(u_f - u_m_alone)) > 1e-3


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: FusionSettings(weights=(0.5, 1.2, 0.1)), r"weights must be in \[0, 1\]"),
        (lambda: FusionSettings(weights=-0.1), r"weights must be in \[0, 1\]"),
        (lambda: CascadeSettings(inner_reference="later"), r"inner_reference must be 'end', 'next' or an integer >= 1"),
        (lambda: CascadeSettings(decoupler="dynamic"), r"decoupler must be 'static' or 'none', got 'dynamic'"),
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


def test_bad_composition(lin):
    with pytest.raises(
        ControllerSettingsError, match=r"controller must be one of \['pid', 'mpc', 'cascade', 'fusion'\]"
    ):
        build_controller("lqr", lin)
    with pytest.raises(ControllerSettingsError, match=r"weights must have 3 values \(one per loop\), got 2"):
        build_controller("fusion", lin, ControllerConfig(fusion=FusionSettings((0.5, 0.5))))
    with pytest.raises(ControllerSettingsError, match=r"inner_reference must be <= the prediction horizon 25"):
        Cascade(MPC.from_linear_model(lin), PID(PIDSettings(), 3, 1.0), None, CascadeSettings(inner_reference=30))
    with pytest.raises(ControllerSettingsError, match="differ"):
        Cascade(MPC.from_linear_model(lin), PID(PIDSettings(), 3, 2.0), None)
