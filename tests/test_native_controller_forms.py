"""The native cascade and fusion in their other forms: the fusion with the state-feedback decoupler (Eq. 20), the
literal fusion (Eq. 23b as printed), the planned-output cascade and the blend fusion.

Checked, each against the in-process controller: our master with ``--controller-fmu`` on paper_flow_control,
whole, and on paper_model_mismatch's first wave-code steps (the openings to 1e-6 everywhere and to 1e-9 where no
limit is active and the in-process MPC applies its closed form); every internal output against the in-process
controller's ``info`` on a run of recorded inputs; the FMU state (with the decoupler's model state, the MPC's
prediction corrected with the applied input) save -> run -> restore -> run bit-identical, serialised into another
instance too, in FMI 2.0 and FMI 3.0; the FMI 3.0 co-simulation FMU equal to the FMI 2.0 one bit for bit; a
combination without a design refused by name before anything is written.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from native_controller_support import FORMS, SCENARIO, form_config, native_form_fmus  # noqa: F401 - the fixture
from native_controller_support import scenario_spec as _spec
from native_support import SANITIZE
from test_native_controllers import Ctrl

from controllers.exceptions import ControllerSettingsError
from controllers.factory import build_controller

pytestmark = [pytest.mark.fmu, pytest.mark.extended]  # make test-extended: about 35 s of builds

N = 3
#: the disturbed scenario and how much of it runs (its first wave-code steps on layers 1 and 3 start at 400 s)
MISMATCH, MISMATCH_S = "paper_model_mismatch", 470.0
#: the QP solver's own counts (DAQP's in C, OSQP's in Python): not compared
SOLVER_OWN = ("mpc.qp_iter", "mpc.qp_status")


@pytest.fixture(scope="module")
def fmus(native_form_fmus):  # noqa: F811 - the fixture
    if SANITIZE:
        pytest.skip("these tests load the FMUs into this process (not with the sanitizers)")
    return native_form_fmus


def _master(name: str, form: str, fmu=None, duration: float | None = None):
    from cosim.master import make_plant, run_controller
    from cosim.scenario import load_scenario

    kind = FORMS[form][0]
    sc = load_scenario(name)
    spec = _spec()  # paper_flow_control's design and weights: the FMUs' (a test below checks the scenario's)
    sc = sc.replace(controller_config=form_config(sc.controller_config, form))
    if duration is not None:
        sc = sc.replace(duration_s=duration)
    plant = make_plant(sc, None)
    try:
        return run_controller(sc, kind, plant, spec.model, spec.weights, controller_fmu=fmu).table
    finally:
        plant.close()


def _check_equal(ref, nat, what) -> None:
    cols = [f"u[{i + 1}]" for i in range(N)]
    assert len(ref) == len(nat)
    diff = np.abs(ref[cols].to_numpy() - nat[cols].to_numpy())
    assert diff.max() <= 1e-6, (what, diff.max())
    both = (ref["ctrl.mpc.qp_active"].to_numpy() == 0) & (ref["ctrl.mpc.qp_iter"].to_numpy() == 0)
    assert both.sum() > 0.4 * len(ref), (what, int(both.sum()))  # the literal fusion: 48 % on paper_flow_control
    assert diff[both].max() <= 1e-9, (what, diff[both].max())
    assert (nat["ctrl.mpc.qp_fallback"] == 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("form", FORMS)
def test_master_run_equals_in_process(fmus, form):
    ref, nat = _master(SCENARIO, form), _master(SCENARIO, form, fmus[(form, "2")])
    assert len(ref) == 1200
    _check_equal(ref, nat, form)


@pytest.mark.slow
@pytest.mark.parametrize("form", FORMS)
def test_mismatch_run_equals_in_process(fmus, form):
    """The mismatched plant (its design model is paper_flow_control's: the same FMU) through the first wave-code
    steps: the native form equals the in-process one."""
    from cosim.controller_fmus import scenario_fmu_spec
    from cosim.scenario import load_scenario

    kind = FORMS[form][0]
    ours, flow = scenario_fmu_spec(load_scenario(MISMATCH), [kind]), _spec()
    assert np.array_equal(ours.model.A, flow.model.A) and np.array_equal(ours.model.gain, flow.model.gain)
    ref = _master(MISMATCH, form, duration=MISMATCH_S)
    nat = _master(MISMATCH, form, fmus[(form, "2")], duration=MISMATCH_S)
    _check_equal(ref, nat, form)


def _inputs(steps: int, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = np.clip(np.cumsum(rng.normal(0.0, 0.02, (steps, N)), axis=0) + np.array([1.0, 1.2, 2.5]), 0.0, None)
    r = np.tile([2.0, 1.5, 3.0], (steps, 1))
    r[steps // 2 :] = [2.4, 1.1, 3.3]
    return y, r


@pytest.mark.parametrize("form", FORMS)
def test_every_output_equals_the_in_process_info(fmus, form):
    """Recorded inputs, 80 samples with a set-point step: the openings and every internal output (the MPC's, the
    PID's, u_m, r_c, u_c; not the solvers' own iteration counts) equal the in-process controller's ``info`` to
    1e-9, to 1e-6 in the samples where a limit is active (the QP's tolerance)."""
    kind = FORMS[form][0]
    spec = _spec()
    ref = build_controller(kind, spec.model, form_config(spec.config, form))
    ref.reset(spec.u_start, spec.y_start)
    c = Ctrl(fmus[(form, "2")])
    y, r = _inputs(80)
    worst, checked = 0.0, set()
    for k in range(80):
        u = ref.step(float(k), y[k], r[k])
        ref.observe_applied(u)
        c.set_loops("y", y[k])
        c.set_loops("r", r[k])
        assert c.step(float(k), 1.0) == 0, c.logs[-3:]
        got = dict(zip(c.vars, c.get(*c.vars), strict=True))
        tol = 1e-9 if ref.info["mpc.qp_active"] == 0 else 1e-6
        worst = max(worst, float(np.abs(np.array([got[f"u[{i + 1}]"] for i in range(N)]) - u).max()) / tol)
        for name, value in ref.info.items():
            if name in got and c.vars[name].causality == "output" and name not in SOLVER_OWN:
                assert abs(got[name] - value) <= tol * max(1.0, abs(value)), (form, k, name, got[name], value)
                checked.add(name)
    c.close()
    assert worst <= 1.0, worst
    assert {"r_c[1]", "u_c[3]", "mpc.y_end[2]", "pid.i[1]"} <= checked, sorted(checked)


def _restore_repeats(make, sample) -> None:
    """save -> 30 samples -> restore -> the same 30 samples bit-identical; the serialised state into another
    instance: the same again."""
    y, r = _inputs(60, seed=9)
    c = make("one")
    for k in range(30):
        sample(c, k, y[k], r[k])
    state = c.get_state()
    first = [sample(c, k, y[k], r[k]) for k in range(30, 60)]
    c.set_state(state)
    assert [sample(c, k, y[k], r[k]) for k in range(30, 60)] == first
    other = make("other")
    other.set_state(other.deserialize(c.serialize(state)))
    assert [sample(other, k, y[k], r[k]) for k in range(30, 60)] == first
    c.close()
    other.close()


class _State2:
    """FMI 2.0 state calls of :class:`Ctrl` under one name."""

    def __init__(self, path, name):
        self.c = Ctrl(path, name=name)
        self.outs = [n for n, v in self.c.vars.items() if v.causality == "output"]

    def get_state(self):
        return self.c.fmu.getFMUstate()

    def set_state(self, s):
        self.c.fmu.setFMUstate(s)

    def serialize(self, s):
        return self.c.fmu.serializeFMUstate(s)

    def deserialize(self, b):
        return self.c.fmu.deSerializeFMUstate(b)

    def close(self):
        self.c.close()


def _sample2(w: _State2, k, y, r):
    w.c.set_loops("y", y)
    w.c.set_loops("r", r)
    assert w.c.step(float(k), 1.0) == 0
    return w.c.get(*w.outs)


@pytest.mark.parametrize("form", FORMS)
def test_state_restore_repeats_the_run_bit_for_bit(fmus, form):
    _restore_repeats(lambda name: _State2(fmus[(form, "2")], name), _sample2)


def test_fmi3_equals_fmi2_and_restores_bit_for_bit(fmus):
    """The state-feedback fusion in FMI 3.0 co-simulation: the FMI 2.0 FMU's outputs bit for bit, and its FMU state
    (with the decoupler's model state) repeats a run bit for bit."""
    from test_native_controllers_fmi3 import Fmu3, _run2

    form = "fusion-state_feedback"
    y, r = _inputs(60, seed=9)
    rows = np.column_stack([y, r])
    f3 = Fmu3(fmus[(form, "3")], scheduled=False)
    got3 = np.array([f3.sample(k, rows[k]) for k in range(60)])
    f3.close()
    assert np.array_equal(got3, _run2(fmus[(form, "2")], rows))

    class S3:
        def __init__(self, name):  # noqa: ARG002 - the FMI 2.0 wrapper's signature
            self.f = Fmu3(fmus[(form, "3")], scheduled=False)

        def get_state(self):
            return self.f.f.getFMUState()

        def set_state(self, s):
            self.f.f.setFMUState(s)

        def serialize(self, s):
            return self.f.f.serializeFMUState(s)

        def deserialize(self, b):
            return self.f.f.deserializeFMUState(b)

        def close(self):
            self.f.close()

    _restore_repeats(S3, lambda w, k, yk, rk: w.f.sample(k, np.concatenate([yk, rk])))


def test_a_form_without_a_design_is_refused_before_anything_is_written(tmp_path):
    """The state-feedback decoupler has no meaning in the planned-output cascade (its MPC is designed on the
    plant): the design refuses it by name and no file is written."""
    from controllers.native import build_native_controller_fmu

    spec = _spec()
    cfg = form_config(spec.config, "cascade-planned_output")
    cfg = dataclasses.replace(cfg, cascade=dataclasses.replace(cfg.cascade, decoupler="state_feedback"))
    with pytest.raises(ControllerSettingsError, match="decoupler 'state_feedback' needs a paper structure"):
        build_native_controller_fmu("cascade", spec.model, cfg, tmp_path)
    assert list(tmp_path.iterdir()) == []
