"""The plant slave's get path: every output read in one call from the model's floats
(:meth:`fmu_plant.dynamics.WellDynamics.output_floats`) is the value of ``output_value``, bit for bit, and
follows every change of the model's outputs (steps, restored states, parameter changes)."""

from __future__ import annotations

import math

import numpy as np

from fmu_plant.dynamics import WellDynamics
from fmu_plant.params import DEFAULT_WELL_FILE, load_well
from fmu_plant.slave import LayeredInjectionWell


def _slave():
    s = LayeredInjectionWell(instance_name="test")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def _outputs(s):
    """(value references, specs) of every output, in the order of the variable table."""
    specs = [(vr, v) for vr, v in sorted(s.vars.items()) if s._by_vr[vr].kind == "output"]
    return [vr for vr, _ in specs], [s._by_vr[vr] for vr, _ in specs]


def _one_by_one(s, specs):
    """The outputs as the code before read them: the model's ``output_value`` per variable."""
    model = s._ensure_model()
    return [float(model.output_value(spec.key, spec.index)) for spec in specs]


def _bits(xs):
    return [float(x).hex() for x in xs]


def test_every_output_read_at_once_is_output_value_bit_for_bit():
    s = _slave()
    vrs, specs = _outputs(s)
    assert len(vrs) >= 10
    assert _bits(s.get_real(vrs)) == _bits(_one_by_one(s, specs))  # at rest
    rng = np.random.default_rng(3)
    beta = [vr for vr, v in s.vars.items() if v.name.startswith("beta[")]
    for k in range(25):  # commands that change every sample: delayed switches inside the steps
        s.set_real(beta, rng.uniform(0.2, 0.9, len(beta)).tolist())
        assert s.do_step(float(k), 1.0)
        got = s.get_real(vrs)
        assert _bits(got) == _bits(_one_by_one(s, specs)), k
        assert _bits(s.get_real(vrs[::-1])) == _bits(got[::-1])  # any order, any subset
        assert _bits(s.get_real(vrs[2:5])) == _bits(got[2:5])


def test_reads_follow_a_restored_state_and_a_parameter_change():
    s = _slave()
    vrs, specs = _outputs(s)
    beta1 = next(vr for vr, v in s.vars.items() if v.name == "beta[1]")
    for k in range(3):
        assert s.do_step(float(k), 1.0)
    saved, at_3 = s._get_fmu_state(), s.get_real(vrs)
    s.set_real([beta1], [0.95])
    for k in range(3, 8):
        assert s.do_step(float(k), 1.0)
    at_8 = s.get_real(vrs)
    assert at_8 != at_3
    s._set_fmu_state(saved)
    assert _bits(s.get_real(vrs)) == _bits(at_3) == _bits(_one_by_one(s, specs))
    h0 = next(vr for vr, v in s.vars.items() if v.name == "pump_H0")
    (value,) = s.get_real([h0])
    s.set_real([h0], [value * 1.05])  # a tunable parameter: acts from the next step on
    assert s.do_step(3.0, 1.0)
    assert _bits(s.get_real(vrs)) == _bits(_one_by_one(s, specs))
    assert s.get_real([h0]) == [value * 1.05]


def test_parameters_and_inputs_read_without_building_a_model():
    s = LayeredInjectionWell(instance_name="test")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    names = ["beta[1]", "beta0", "micro_step", "pump_H0"]
    vrs = [next(vr for vr, v in s.vars.items() if v.name == n) for n in names]
    assert all(math.isfinite(x) for x in s.get_real(vrs))
    assert s._model is None  # reading parameters and inputs builds no model, as before


def test_output_floats_is_formed_once_per_state_of_the_outputs():
    m = WellDynamics(load_well(DEFAULT_WELL_FILE), micro_step_s=0.1)
    a = m.output_floats()
    assert m.output_floats() is a
    assert a["q"] == m.outputs["q"].tolist() and a["Q"] == m.output_value("Q")
    m.advance(0.0, 1.0, [0.9, 0.2, 0.5])
    b = m.output_floats()
    assert b is not a and b["q"] == m.outputs["q"].tolist()
    assert all(type(v) is float for v in b["q"]) and type(b["P"]) is float
