"""The FMI slave class called directly (fast tier): variable mapping, bad input, state."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from pythonfmu.enums import Fmi2Status

from fmu_plant import hydraulics as hy
from fmu_plant.slave import LayeredInjectionWell
from fmu_plant.variables import variable_table


def _slave():
    s = LayeredInjectionWell(instance_name="test")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def _vr(s, name):
    return next(vr for vr, v in s.vars.items() if v.name == name)


def _get(s, *names):
    return s.get_real([_vr(s, n) for n in names])


def _messages(s, status=None):
    msgs = [m.msg for m in s.log_queue if status is None or m.status == status]
    s.log_queue.clear()
    return msgs


def test_variable_names_and_units():
    specs = variable_table(3)
    names = [s.name for s in specs]
    for expected in (
        "beta[1]",
        "beta[3]",
        "beta0",
        "q[2]",
        "Q",
        "P",
        "P0",
        "H",
        "eta",
        "C[1]",
        "C0",
        "p_layer[3]",
        "beta_act[2]",
        "k[1]",
        "b[3]",
        "pump_H0",
        "tau_c[2]",
        "micro_step",
    ):
        assert expected in names
    assert len(names) == len(set(names))
    assert all(s.unit for s in specs)
    tunable = {s.name for s in specs if s.tunable}
    assert {"k[1]", "b[2]", "pump_H0", "pump_a"} <= tunable
    assert "m[1]" not in tunable and "rho" not in tunable


def test_outputs_at_initialisation_are_the_operating_point(well):
    s = _slave()
    op = hy.operating_point(well)
    assert np.allclose(_get(s, "q[1]", "q[2]", "q[3]"), op.q, rtol=1e-12)
    assert _get(s, "P", "Q", "H")[0] == pytest.approx(float(op.P), rel=1e-12)


def test_steps_and_mass_balance():
    s = _slave()
    s.set_real([_vr(s, "beta[1]")], [0.2])
    for k in range(150):
        assert s.do_step(float(k), 1.0) is True
    q = _get(s, "q[1]", "q[2]", "q[3]")
    assert _get(s, "Q")[0] == pytest.approx(sum(q), rel=1e-14)
    assert _get(s, "beta_act[1]")[0] == pytest.approx(0.2, abs=1e-3)


@pytest.mark.parametrize(
    ("name", "value", "match"),
    [
        ("beta[2]", math.nan, r"beta\[2\]: expected a finite value, got nan"),
        ("beta[1]", 1.5, r"beta\[1\]: opening must be in \[0, 1\], got 1.5"),
        ("beta0", -0.2, r"beta0: opening must be in \[0, 1\], got -0.2"),
        ("b[2]", -1.0, r"b\[2\]: layer 2: opening pressure b must be >= 0 MPa, got -1.0"),
        ("k[1]", math.inf, r"k\[1\]: expected a finite value, got inf"),
        (
            "b[2]",
            7.0,
            r"b\[2\]: Pm_MPa \(safety pressure\) must be above every layer opening pressure \(max b = 7 MPa\)",
        ),
        ("rho", 900.0, r"rho: fixed parameter cannot change after initialisation \(is 1000.0, got 900.0\)"),
    ],
)
def test_bad_values_are_logged_and_discard_the_step(name, value, match):
    s = _slave()
    assert s.do_step(0.0, 1.0)
    before = _get(s, "q[1]", "q[2]", "q[3]", "P")
    old = _get(s, name)[0]
    _messages(s)
    s.set_real([_vr(s, name)], [value])
    errors = _messages(s, Fmi2Status.error)
    assert len(errors) == 1 and re.search(match, errors[0]), errors
    assert _get(s, name)[0] == old  # not applied
    assert s.do_step(1.0, 1.0) is False  # fmi2Discard
    assert any(re.search(match, m) for m in _messages(s, Fmi2Status.discard))
    assert _get(s, "q[1]", "q[2]", "q[3]", "P") == before
    s.set_real([_vr(s, name)], [old])  # a valid value clears the error
    assert s.do_step(1.0, 1.0) is True


@pytest.mark.parametrize(
    ("t", "h", "match"),
    [
        (0.0, 0.0, "step size must be a finite number > 0 s, got 0.0"),
        (0.0, -2.0, "step size must be a finite number > 0 s, got -2.0"),
        (0.0, math.nan, "step size must be a finite number > 0 s, got nan"),
        (7.0, 1.0, "communication point t = 7.0 s does not continue the previous step"),
    ],
)
def test_bad_steps_discard(t, h, match):
    s = _slave()
    assert s.do_step(t, h) is False
    assert any(match in m for m in _messages(s, Fmi2Status.discard))
    assert s.do_step(0.0, 1.0) is True


def test_tunable_disturbance_changes_flows(well):
    s = _slave()
    s.do_step(0.0, 1.0)
    s.set_real([_vr(s, "pump_H0")], [600.0])
    s.do_step(1.0, 1.0)
    op = hy.operating_point(well.replace(pump_H0_m=600.0))
    assert np.allclose(_get(s, "q[1]", "q[2]", "q[3]"), op.q, rtol=1e-12)


def test_fmu_state_roundtrip_bit_identical():
    s = _slave()
    s.set_real([_vr(s, "beta[3]")], [0.8])
    for k in range(5):
        s.do_step(float(k), 1.0)
    state = s._get_fmu_state()
    wire = LayeredInjectionWell._fmu_state_from_bytes(LayeredInjectionWell._fmu_state_to_bytes(state))
    names = ("q[1]", "q[2]", "q[3]", "P", "H", "beta_act[3]")
    ref = []
    for k in range(5, 15):
        s.set_real([_vr(s, "beta[1]")], [0.1 + 0.02 * k])
        s.do_step(float(k), 1.0)
        ref.append(_get(s, *names))
    for st in (state, wire):
        s._set_fmu_state(st)
        got = []
        for k in range(5, 15):
            s.set_real([_vr(s, "beta[1]")], [0.1 + 0.02 * k])
            s.do_step(float(k), 1.0)
            got.append(_get(s, *names))
        assert got == ref


def test_bad_state_is_refused_not_fatal():
    s = _slave()
    s._set_fmu_state({"values": {"nonsense": 1.0}})
    assert any("setFMUstate: invalid state" in m for m in _messages(s, Fmi2Status.error))
    assert s.do_step(0.0, 1.0) is False


def test_parameters_before_initialisation():
    s = LayeredInjectionWell(instance_name="pre")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.set_real([_vr(s, "Pm")], [1.0])
    assert any("Pm_MPa (safety pressure) must be above" in m for m in _messages(s, Fmi2Status.error))
    s.set_real([_vr(s, "Pm")], [6.5])
    s.set_real([_vr(s, "beta_act0[1]")], [0.1])
    s.set_real([_vr(s, "micro_step")], [0.05])
    s.exit_initialization_mode()
    assert _get(s, "Pm", "beta_act[1]") == [6.5, 0.1]
    assert s.do_step(0.0, 1.0) is True
