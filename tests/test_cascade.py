"""MPC-PID cascade (Sec. 3.2, Fig. 6): the paper's structure (MPC on the closed inner loop, its output the inner
set-point) and the planned-output structure."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.cascade import CascadeSettings, PaperCascade, PlannedOutputCascade
from controllers.decoupler import StaticDecoupler
from controllers.exceptions import ControllerSettingsError
from controllers.factory import ControllerConfig, build_controller
from controllers.mpc import MPC, MPCSettings
from controllers.pid import PID, PIDSettings
from controllers.structures import inner_loop_model
from fmu_plant.dynamics import WellDynamics
from fmu_plant.linear import linearize


@pytest.fixture(scope="module")
def lin(well):
    return linearize(well, te=1.0)


def _setpoints(k):
    """Steps 100 s apart: the calibrated stem is a 7 s lag, so each level needs a few tens of seconds."""
    return np.array([2.0 if k < 100 else 1.6, 1.5 if k < 200 else 1.9, 3.0 if k < 200 else 3.3])


def test_default_structure_is_the_papers(lin):
    assert CascadeSettings().structure == "paper"
    assert isinstance(build_controller("cascade", lin), PaperCascade)
    cfg = ControllerConfig(cascade=CascadeSettings(structure="planned_output"))
    assert isinstance(build_controller("cascade", lin, cfg), PlannedOutputCascade)


def test_paper_cascade_mpc_is_designed_on_the_inner_loop(lin):
    casc = build_controller("cascade", lin)
    ref = inner_loop_model(lin, PID(PIDSettings(), 3, 1.0), StaticDecoupler.from_linear_model(lin))
    a = ref.step_coefficients(casc.mpc.Nm)
    assert np.max(np.abs(casc.mpc.a - a)) <= 1e-12
    # the plain MPC is designed on the plant: a different model
    assert np.max(np.abs(MPC.from_linear_model(lin).a[:, :, :20] - a[:, :, :20])) > 0.1


def test_paper_cascade_predicts_its_inner_loop_exactly(lin):
    """On the linear plant (no saturation) the outer MPC's prediction error is zero: its model is the loop that
    runs. A set-point step, then a second one in another loop."""
    casc = PaperCascade(
        lin,
        PID(PIDSettings(), 3, 1.0),
        StaticDecoupler.from_linear_model(lin),
        MPCSettings(model_horizon=600),  # no truncation of the step response
    )
    A, B, C = (np.asarray(M) for M in (lin.ss.A, lin.ss.B, lin.ss.C))
    x = np.zeros(A.shape[0])
    y = lin.q_bar.copy()
    casc.reset(lin.beta_bar, y)
    worst = 0.0
    for k in range(200):
        r = lin.q_bar + np.array([0.1 if k >= 5 else 0.0, 0.0, -0.08 if k >= 80 else 0.0])
        u = casc.step(float(k), y, r)
        info = casc.info
        worst = max(worst, *(abs(info[f"mpc.err[{i}]"]) for i in (1, 2, 3)))
        u_m = np.array([info[f"u_m[{i}]"] for i in (1, 2, 3)])
        r_c = np.array([info[f"r_c[{i}]"] for i in (1, 2, 3)])
        assert np.allclose(r_c, lin.q_bar + lin.gain @ (u_m - lin.beta_bar), atol=1e-12)  # r_c = q + G du_M
        casc.observe_applied(u)  # a no-op: the MPC's input is its own u_M
        assert np.array_equal(casc.mpc.applied_input, u_m)
        x = A @ x + B @ (u - lin.beta_bar)
        y = lin.q_bar + C @ x
    assert worst <= 1e-9, worst
    assert np.allclose(y, r, atol=1e-4)  # offset-free


@pytest.mark.parametrize("setpoint_map", ["full", "diagonal"])
def test_paper_cascade_on_the_plant(well, lin, setpoint_map):
    """Against the nonlinear plant model: reaches every set-point, openings inside [0, 1]."""
    cfg = ControllerConfig(cascade=CascadeSettings(setpoint_map=setpoint_map))
    casc = build_controller("cascade", lin, cfg)
    model = WellDynamics(well, beta_act0=[0.1] * 3)
    y = model.outputs["q"]
    casc.reset(model.outputs["beta_act"], y)
    for k in range(300):
        u = casc.step(float(k), y, _setpoints(k))
        assert np.all((u >= 0) & (u <= 1))
        y = model.step(float(k), 1.0, u)["q"]
        if k in (99, 199, 299):
            assert np.allclose(y, _setpoints(k), rtol=0.01), (k, y)


def test_paper_cascade_starts_bumpless(lin):
    """From rest at the operating point the first output is the applied opening."""
    casc = build_controller("cascade", lin)
    casc.reset(lin.beta_bar, lin.q_bar)
    assert np.allclose(casc.step(0.0, lin.q_bar, lin.q_bar), lin.beta_bar, atol=1e-12)
    assert np.allclose(casc.virtual_opening(casc.setpoint([0.2, 0.3, 0.4])), [0.2, 0.3, 0.4], atol=1e-12)


def test_planned_output_cascade_feeds_the_mpc_plan_to_the_pid(well, lin):
    cfg = ControllerConfig(cascade=CascadeSettings(structure="planned_output"))
    casc = build_controller("cascade", lin, cfg)
    model = WellDynamics(well)
    y = model.outputs["q"]
    casc.reset(model.outputs["beta_act"], y)
    for k in range(30):
        u = casc.step(float(k), y, _setpoints(150))
        plan_end = casc.mpc.planned_outputs[:, -1]
        info = casc.info
        assert [info[f"r_c[{i}]"] for i in (1, 2, 3)] == pytest.approx(plan_end, abs=0)
        assert [info[f"u_c[{i}]"] for i in (1, 2, 3)] == pytest.approx(u, abs=0)
        # the MPC's model was told the cascade's input, not its own proposal
        assert np.array_equal(casc.mpc.applied_input, u)
        y = model.step(float(k), 1.0, u)["q"]


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (
            lambda: CascadeSettings(structure="parallel"),
            r"structure must be one of \['paper', 'planned_output'\], got 'parallel'",
        ),
        (
            lambda: CascadeSettings(setpoint_map="inverse"),
            r"setpoint_map must be one of \['full', 'diagonal'\], got 'inverse'",
        ),
        (lambda: CascadeSettings(inner_reference="later"), r"inner_reference must be 'end', 'next' or an integer >= 1"),
        (
            lambda: CascadeSettings(decoupler="dynamic"),
            r"decoupler must be one of \['static', 'none', 'state_feedback'\], got 'dynamic'",
        ),
        (
            lambda: ControllerConfig.from_dict({"cascade": {"structure": "mine"}}),
            r"controllers.cascade: structure must be one of \['paper', 'planned_output'\], got 'mine'",
        ),
    ],
)
def test_bad_settings(make, match):
    with pytest.raises(ControllerSettingsError, match=match):
        make()


def test_bad_composition(lin):
    with pytest.raises(ControllerSettingsError, match=r"inner_reference must be <= the prediction horizon 25"):
        PlannedOutputCascade(
            MPC.from_linear_model(lin), PID(PIDSettings(), 3, 1.0), None, CascadeSettings(inner_reference=30)
        )
    with pytest.raises(ControllerSettingsError, match="differ"):
        PlannedOutputCascade(MPC.from_linear_model(lin), PID(PIDSettings(), 3, 2.0), None)
    with pytest.raises(ControllerSettingsError, match="differ"):
        PaperCascade(lin, PID(PIDSettings(), 3, 2.0), None)
    with pytest.raises(ControllerSettingsError, match=r"cascade: the design model .* is unstable"):
        PaperCascade(lin, PID(PIDSettings(kp_pct=150.0), 3, 1.0), StaticDecoupler.from_linear_model(lin))
