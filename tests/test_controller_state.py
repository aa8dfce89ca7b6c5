"""Controller states: save -> run -> restore -> run repeats the run bit for bit, for every controller and structure.

Each case runs a controller in closed loop with the nonlinear well model (set-point steps large enough to hit
the opening and rate limits, so that the MPC's QP has active limits, OSQP polishes and adapts rho), saves the
controller state (through a JSON round trip) and the plant state, runs on, then restores both, into the same
controller and into a freshly built one, and runs the same samples again: openings and every internal must be
equal bit for bit. Also: the design-model protocol (a plain-numpy model gives the same controllers as the
python-control one), the controllers run without python-control, and invalid states are refused without change.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from controllers.base import Controller
from controllers.cascade import CascadeSettings
from controllers.exceptions import ControllerStateError
from controllers.factory import ControllerConfig, build_controller
from controllers.fusion import FusionSettings
from controllers.model import DesignModel, MatrixModel, matrix_model, step_response
from controllers.mpc import MPCSettings
from controllers.pid import PIDSettings
from fmu_plant.dynamics import WellDynamics
from fmu_plant.linear import linearize

SAVE_AT, RUN_ON = 30, 50

#: (id, kind, config): every controller and structure, the MPC with its limits in use
CASES = [
    ("pid", "pid", ControllerConfig()),
    ("pid-conditional", "pid", ControllerConfig(pid=PIDSettings(anti_windup="conditional", td_s=0.0))),
    ("mpc", "mpc", ControllerConfig(mpc=MPCSettings(du_max=0.03))),
    (
        "mpc-soft-limits",
        "mpc",
        ControllerConfig(
            mpc=MPCSettings(control_horizon=3, du_max=0.05, y_min=0.5, y_max=3.4, total_flow_min=5.0, model_horizon=80)
        ),
    ),
    ("mpc-closed-form", "mpc", ControllerConfig(mpc=MPCSettings(solver="closed-form"))),
    ("cascade-paper", "cascade", ControllerConfig(mpc=MPCSettings(du_max=0.03))),
    ("cascade-planned", "cascade", ControllerConfig(cascade=CascadeSettings(structure="planned_output"))),
    ("fusion-paper", "fusion", ControllerConfig(mpc=MPCSettings(du_max=0.03))),
    (
        "fusion-superposition",
        "fusion",
        ControllerConfig(fusion=FusionSettings(weights=(0.2, 0.8, 0.5), generalized_model="superposition")),
    ),
    ("fusion-blend", "fusion", ControllerConfig(fusion=FusionSettings(structure="blend"))),
]


@pytest.fixture(scope="module")
def lin(well):
    return linearize(well, te=1.0)


def _setpoint(k: int) -> np.ndarray:
    """Large steps (the openings saturate and the MPC's limits become active) every 20 samples."""
    levels = [(2.0, 1.5, 3.0), (0.8, 2.6, 3.9), (2.6, 0.9, 2.2), (1.4, 2.0, 3.5)]
    return np.array(levels[(k // 20) % len(levels)])


def _info(ctrl: Controller) -> dict[str, float]:
    return {k: v for k, v in ctrl.info.items() if not k.endswith("solve_us")}  # wall time: not reproducible


def _run(ctrl: Controller, plant: WellDynamics, k0: int, n: int) -> list:
    rows = []
    y = plant.outputs["q"]
    for k in range(k0, k0 + n):
        u = ctrl.step(float(k), y, _setpoint(k))
        ctrl.observe_applied(u)
        y = plant.step(float(k), 1.0, u)["q"]
        rows.append((u.tolist(), _info(ctrl)))
    return rows


def _start(lin, well, kind, cfg):
    ctrl = build_controller(kind, lin, cfg)
    plant = WellDynamics(well)
    ctrl.reset(well.beta_init, plant.outputs["q"])
    return ctrl, plant


@pytest.mark.parametrize(("case", "kind", "cfg"), CASES, ids=[c[0] for c in CASES])
def test_save_run_restore_run_is_bit_identical(lin, well, case, kind, cfg):
    ctrl, plant = _start(lin, well, kind, cfg)
    _run(ctrl, plant, 0, SAVE_AT)
    saved = json.loads(json.dumps(ctrl.get_state()))  # plain JSON data, exact through text
    plant_saved = plant.get_state()
    info_saved = ctrl.info
    ref = _run(ctrl, plant, SAVE_AT, RUN_ON)
    # the same controller, back in time
    ctrl.set_state(saved)
    assert ctrl.info == info_saved
    plant.set_state(plant_saved)
    assert _run(ctrl, plant, SAVE_AT, RUN_ON) == ref
    # a fresh controller of the same settings (never reset, its solver never used)
    fresh = build_controller(kind, lin, cfg)
    fresh.set_state(saved)
    plant.set_state(plant_saved)
    assert _run(fresh, plant, SAVE_AT, RUN_ON) == ref
    # the state round-trips unchanged
    fresh.set_state(saved)
    assert json.loads(json.dumps(fresh.get_state())) == saved


def test_the_qp_cases_exercise_the_solver_state(lin, well):
    """The MPC cases above really depend on the solver's state: polishing switches and rho adapts in them."""
    ctrl, plant = _start(lin, well, "mpc", CASES[3][2])
    polishing, rhos = set(), set()
    y = plant.outputs["q"]
    for k in range(SAVE_AT + RUN_ON):
        u = ctrl.step(float(k), y, _setpoint(k))
        y = plant.step(float(k), 1.0, u)["q"]
        qp = ctrl.get_state()["qp"]
        polishing.add(qp["polishing"])
        rhos.add(qp["rho"])
    assert polishing == {True, False}
    assert len(rhos) > 1, rhos


def test_restored_solver_state_matters(lin, well):
    """Control: restoring everything but the solver's warm start and rho changes the following QP iterations,
    so the equality above is not trivial."""
    ctrl, plant = _start(lin, well, "mpc", CASES[3][2])
    _run(ctrl, plant, 0, SAVE_AT)
    saved = ctrl.get_state()
    plant_saved = plant.get_state()
    ref = _run(ctrl, plant, SAVE_AT, 10)
    cold = json.loads(json.dumps(saved))
    cold["qp"]["x"] = [0.0] * len(cold["qp"]["x"])
    cold["qp"]["y"] = [0.0] * len(cold["qp"]["y"])
    cold["qp"]["rho"] = 0.1
    ctrl.set_state(cold)
    plant.set_state(plant_saved)
    other = _run(ctrl, plant, SAVE_AT, 10)
    assert [i["qp_iter"] for _, i in other] != [i["qp_iter"] for _, i in ref]


def test_fusion_state_with_other_weights_redesigns(lin, well):
    """A paper-fusion state saved with other weights restores into a fusion built for the paper's weights: the
    MPC is redesigned for the state's weights and the run repeats."""
    cfg_a = ControllerConfig(fusion=FusionSettings(weights=(0.3, 0.6, 0.9)))
    ctrl, plant = _start(lin, well, "fusion", cfg_a)
    _run(ctrl, plant, 0, SAVE_AT)
    saved, plant_saved = ctrl.get_state(), plant.get_state()
    ref = _run(ctrl, plant, SAVE_AT, 20)
    other = build_controller("fusion", lin, ControllerConfig())
    other.set_state(saved)
    assert other.w.tolist() == [0.3, 0.6, 0.9]
    plant.set_state(plant_saved)
    assert _run(other, plant, SAVE_AT, 20) == ref


def _mutated(state: dict, path: tuple, value) -> dict:
    s = json.loads(json.dumps(state))
    node = s
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return s


BAD = [
    ("pid", ("kind",), "mpc", "is a state of 'mpc', this controller is 'pid'"),
    ("pid", ("i",), [0.1, 0.2], r"PID state i must be a list of 3 values, got 2 values"),
    ("pid", ("d", 1), math.nan, r"PID state d\[1\] is nan, expected a finite number"),
    ("pid", ("y_prev",), KeyError, r"missing key\(s\) \['y_prev'\]"),
    ("pid", ("extra",), 1, r"unknown key\(s\) \['extra'\]"),
    ("mpc", ("pred", 0), "x", r"MPC state pred\[0\] must be a number, got str"),
    ("mpc", ("qp", "rho"), -1.0, "qp.rho must be > 0"),
    ("mpc", ("qp", "x"), [0.0], r"MPC state qp.x must be a list of"),
    ("mpc", ("planned", 2), [1.0], r"MPC state planned\[2\] must be a list of 25 values"),
    ("mpc", ("ready",), 1, "ready must be true or false"),
    ("cascade", ("w", 0), 0.5, r"cascade state w must be all 1"),
    ("cascade", ("mpc", "u_m"), [1.0], r"MPC state u_m must be a list of 3 values"),
    ("fusion", ("w", 2), 1.5, r"fusion state w must be in \[0, 1\]"),
    ("fusion", ("pid", "i", 0), math.inf, r"PID state i\[0\] is inf"),
]


@pytest.mark.parametrize(
    ("kind", "path", "value", "match"), BAD, ids=[f"{b[0]}-{'.'.join(map(str, b[1]))}" for b in BAD]
)
def test_invalid_states_are_refused_without_change(lin, well, kind, path, value, match):
    ctrl, plant = _start(lin, well, kind, ControllerConfig())
    _run(ctrl, plant, 0, 5)
    before = json.dumps(ctrl.get_state())
    with pytest.raises(ControllerStateError, match=match):
        ctrl.set_state(_mutated(ctrl.get_state(), path, value))
    assert json.dumps(ctrl.get_state()) == before


def test_fusion_with_a_bad_part_keeps_the_other_part(lin, well):
    """A fusion state whose PID part is bad leaves the (valid, already restored) MPC part as it was."""
    ctrl, plant = _start(lin, well, "fusion", ControllerConfig())
    _run(ctrl, plant, 0, 5)
    early = ctrl.get_state()
    _run(ctrl, plant, 5, 5)
    before = json.dumps(ctrl.get_state())
    bad = _mutated(early, ("pid", "d"), [1.0])
    with pytest.raises(ControllerStateError):
        ctrl.set_state(bad)
    assert json.dumps(ctrl.get_state()) == before


# ---------------------------------------------------------------------------------------------------
# the design-model protocol
# ---------------------------------------------------------------------------------------------------
def test_linear_model_and_matrix_model_are_design_models(lin):
    mm = matrix_model(lin)
    assert isinstance(lin, DesignModel) and isinstance(mm, DesignModel)
    back = MatrixModel.from_dict(json.loads(json.dumps(mm.to_dict())))
    for name in ("beta_bar", "q_bar", "gain", "A", "B", "C"):
        assert np.array_equal(getattr(back, name), getattr(lin, name)), name
    # the one step-response implementation: both give the same numbers, bit for bit, and python-control agrees
    a = back.step_coefficients(300)
    assert np.array_equal(a, lin.step_coefficients(300))
    assert np.array_equal(a, step_response(lin.ss.A, lin.ss.B, lin.ss.C, 300))


@pytest.mark.parametrize(("case", "kind", "cfg"), CASES, ids=[c[0] for c in CASES])
def test_controllers_on_a_matrix_model_are_the_same(lin, well, case, kind, cfg):
    """A controller designed on the plain-numpy model (read back from JSON) runs exactly as on the LinearModel."""
    mm = MatrixModel.from_dict(json.loads(json.dumps(matrix_model(lin).to_dict())))
    a, plant_a = _start(lin, well, kind, cfg)
    b, plant_b = _start(mm, well, kind, cfg)
    assert _run(a, plant_a, 0, 40) == _run(b, plant_b, 0, 40)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"te": 0.0}, "te must be a finite number > 0 s"),
        ({"A": [[1.0, 2.0]]}, "A must be square"),
        ({"B": [[1.0]]}, r"B must have shape \(27 x 3\)"),
        ({"gain": [[math.nan] * 3] * 3}, "gain must be finite"),
        ({"format": "other/9"}, "format 'other/9'"),
        ({"extra": 1}, r"unknown key\(s\) \['extra'\]"),
    ],
)
def test_matrix_model_checks_its_data(lin, change, match):
    from controllers.exceptions import ControllerSettingsError

    data = {**matrix_model(lin).to_dict(), **change}
    with pytest.raises(ControllerSettingsError, match=match):
        MatrixModel.from_dict(data)


def test_controllers_run_without_python_control(lin, tmp_path):
    """Every controller is built and run on a MatrixModel in a process where python-control cannot be imported."""
    model_file = tmp_path / "model.json"
    model_file.write_text(json.dumps(matrix_model(lin).to_dict()))
    script = textwrap.dedent(f"""
        import json, sys
        sys.modules["control"] = None            # any import of python-control fails
        from controllers.factory import build_controller, ControllerConfig
        from controllers.model import MatrixModel
        m = MatrixModel.from_dict(json.load(open({str(model_file)!r})))
        out = {{}}
        for kind in ("pid", "mpc", "cascade", "fusion"):
            c = build_controller(kind, m, ControllerConfig())
            c.reset(m.beta_bar, m.q_bar)
            for k in range(5):
                u = c.step(float(k), m.q_bar, m.q_bar + 0.3)
            out[kind] = u.tolist()
        print(json.dumps(out))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    for kind in ("pid", "mpc", "cascade", "fusion"):
        c = build_controller(kind, lin, ControllerConfig())
        c.reset(lin.beta_bar, lin.q_bar)
        for k in range(5):
            u = c.step(float(k), lin.q_bar, lin.q_bar + 0.3)
        assert got[kind] == u.tolist(), kind
