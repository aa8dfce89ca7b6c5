"""The plant's offset inputs ``d_<parameter>`` (the slave called directly, fast tier).

The effective tunable parameter is P + d_P; an offset acts from the step that starts after it is set, on the
same code path as a change of the parameter itself (``WellDynamics.set_parameters``). So a plant whose offset is
set to v - P must equal, bit for bit, a plant whose parameter is set to v at the same instant.
"""

from __future__ import annotations

import math

import pytest
from pythonfmu.enums import Fmi2Status

from fmu_plant.slave import LayeredInjectionWell
from fmu_plant.variables import offset_field, offset_name, variable_table

OUT = ("q[1]", "q[2]", "q[3]", "Q", "P", "P0", "H", "eta", "C0", "p_layer[2]", "beta_act[1]")
TUNABLE = [s.name for s in variable_table(3) if s.tunable]


def _new():
    s = LayeredInjectionWell(instance_name="offsets")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    return s


def _vr(s, name):
    return next(vr for vr, v in s.vars.items() if v.name == name)


def _get(s, *names):
    return s.get_real([_vr(s, n) for n in names])


def _set(s, name, value):
    s.set_real([_vr(s, name)], [value])


def _errors(s):
    msgs = [m.msg for m in s.log_queue if m.status == Fmi2Status.error]
    s.log_queue.clear()
    return msgs


def _run(changes, n_steps=12, before_init=()):
    """Outputs after every step; ``changes``: {k: [(name, value)]} set before the step from k."""
    s = _new()
    for name, value in before_init:
        _set(s, name, value)
    s.exit_initialization_mode()
    rows = [_get(s, *OUT)]
    _set(s, "beta[1]", 0.4)
    for k in range(n_steps):
        for name, value in changes.get(k, ()):
            _set(s, name, value)
        assert s.do_step(float(k), 1.0) is True, _errors(s)
        rows.append(_get(s, *OUT))
    return rows


def test_offset_inputs_in_the_table():
    specs = {s.name: s for s in variable_table(3)}
    names = [s.name for s in variable_table(3)]
    offsets = [s for s in variable_table(3) if offset_field(s.key) is not None]
    assert [s.name for s in offsets] == [offset_name(p) for p in TUNABLE]
    assert names[-len(offsets) :] == [s.name for s in offsets]  # last: every other value reference unchanged
    for s in offsets:
        p = specs[s.name.removeprefix("d_")]
        assert s.kind == "input" and s.unit == p.unit and not s.tunable
        assert s.bound.lo == p.bound.lo - p.bound.hi and s.bound.hi == p.bound.hi - p.bound.lo


@pytest.mark.parametrize("name", TUNABLE)
def test_an_offset_equals_the_parameter_change_bit_for_bit(name):
    p0 = _get(_new(), name)[0]
    v = p0 * 0.9 if name != "pump_eta_max" else p0 * 0.95
    if p0 == 0.0:  # p_supply of the default well: 0 + (v - 0) == v exactly
        v = 0.1
    else:
        assert 0.5 <= v / p0 <= 2.0  # Sterbenz: v - p0 is exact, so p0 + (v - p0) == v
    assert p0 + (v - p0) == v
    by_parameter = _run({4: [(name, v)]})
    by_offset = _run({4: [(offset_name(name), v - p0)]})
    assert by_offset == by_parameter
    undisturbed = _run({})
    assert by_offset[:5] == undisturbed[:5] and by_offset[5] != undisturbed[5]  # from the step after it is set


def test_a_ramp_through_the_offset_equals_the_ramp_of_the_parameter():
    p0 = _get(_new(), "pump_H0")[0]
    ramp = {k: p0 * (1.0 - 0.0715 * min(1.0, (k - 3) / 5.0)) for k in range(3, 10)}
    by_parameter = _run({k: [("pump_H0", v)] for k, v in ramp.items()})
    by_offset = _run({k: [("d_pump_H0", v - p0)] for k, v in ramp.items()})
    assert by_offset == by_parameter
    back = _run({**{k: [("d_pump_H0", v - p0)] for k, v in ramp.items()}, 10: [("d_pump_H0", 0.0)]})
    assert back[:11] == by_offset[:11] and back[11] != by_offset[11]  # acts from the step after it is set


def test_a_zero_offset_changes_nothing():
    plain = _run({})
    zeros = [(offset_name(p), 0.0) for p in TUNABLE]
    assert _run({0: zeros, 5: [(n, -0.0) for n, _ in zeros]}, before_init=zeros) == plain


def test_an_offset_set_in_initialisation_acts_from_the_first_step():
    p0 = _get(_new(), "b[2]")[0]
    by_offset = _run({}, before_init=[("d_b[2]", 0.18)])
    by_parameter = _run({0: [("b[2]", p0 + 0.18)]})
    assert by_offset == by_parameter
    assert by_offset[0] == _run({})[0]  # the initial outputs do not depend on the offsets
    assert by_offset[1] != _run({})[1]


def test_an_offset_adds_to_a_changed_parameter():
    p0 = _get(_new(), "pump_H0")[0]
    both = _run({2: [("d_pump_H0", -20.0)], 6: [("pump_H0", p0 - 10.0)]})
    alone = _run({2: [("pump_H0", p0 - 20.0)], 6: [("pump_H0", p0 - 30.0)]})
    assert both == alone


def test_rounding_outside_sterbenz_range():
    # v / P outside [1/2, 2]: d = fl(v - P) is rounded, and P + d is rounded once more; the plant then works with
    # fl(P + fl(v - P)), within one ulp of max(|P|, |v|) of v, and exactly as a plant set to that value
    p0 = _get(_new(), "b[2]")[0]
    v = 0.3
    d = v - p0
    effective = p0 + d
    assert effective != v and abs(effective - v) <= math.ulp(max(abs(p0), abs(v)))
    assert _run({3: [("d_b[2]", d)]}) == _run({3: [("b[2]", effective)]})
    for ratio in (0.5, 0.75, 1.0, 1.5, 2.0):  # inside it: exact
        w = p0 * ratio
        assert p0 + (w - p0) == w


def test_an_invalid_effective_value_is_refused_by_the_inputs_name():
    s = _new()
    p0 = _get(s, "pump_H0")[0]
    _set(s, "d_pump_H0", -p0)  # effective 0 m, below the range [1, 6000]
    (msg,) = _errors(s)
    assert msg.startswith("d_pump_H0: effective pump_H0 + d_pump_H0") and "[1, 6000]" in msg and "got 0.0" in msg
    assert _get(s, "d_pump_H0") == [0.0]
    _set(s, "d_pump_H0", 0.0)
    s.exit_initialization_mode()
    assert s.do_step(0.0, 1.0) is True
    b = _get(s, "b[2]", "Pm")
    _set(s, "d_b[2]", b[1] - b[0] + 1.0)  # stepping: every check, here the safety pressure above b
    (msg,) = _errors(s)
    assert msg.startswith("d_b[2]: effective b[2] + d_b[2] = ") and "value not applied" in msg
    assert _get(s, "d_b[2]") == [0.0]
    assert s.do_step(1.0, 1.0) is False  # the refusal discards the next step, as for a parameter
    _set(s, "d_pump_eta_max", 1.5)  # an offset out of its own range
    (msg,) = _errors(s)
    assert msg.startswith("d_pump_eta_max: offset must be in [-1, 1]")


def test_a_parameter_that_would_make_the_effective_value_invalid_is_refused():
    s = _new()
    s.exit_initialization_mode()
    _set(s, "d_pump_H0", -100.0)
    assert _errors(s) == [] and s.do_step(0.0, 1.0) is True
    _set(s, "pump_H0", 50.0)  # 50 - 100 m
    (msg,) = _errors(s)
    assert msg.startswith("pump_H0: ") and "value not applied" in msg


def test_an_invalid_combination_at_the_end_of_initialisation_discards_every_step():
    s = _new()
    _set(s, "Pm", 10.0)
    b2 = _get(s, "b[2]")[0]
    _set(s, "d_b[2]", 10.0 - b2 + 0.5)  # in range alone, above Pm together
    assert _errors(s) == []
    s.exit_initialization_mode()
    (msg,) = _errors(s)
    assert "offset inputs" in msg
    assert s.do_step(0.0, 1.0) is False and s.do_step(0.0, 1.0) is False


def test_the_fmu_state_holds_the_offsets():
    s = _new()
    s.exit_initialization_mode()
    _set(s, "d_pump_H0", -30.0)
    state = LayeredInjectionWell._fmu_state_from_bytes(LayeredInjectionWell._fmu_state_to_bytes(s._get_fmu_state()))
    ref = []
    for k in range(4):
        s.do_step(float(k), 1.0)
        ref.append(_get(s, *OUT))
    _set(s, "d_pump_H0", 0.0)
    s._set_fmu_state(state)
    assert _get(s, "d_pump_H0") == [-30.0]
    got = []
    for k in range(4):
        s.do_step(float(k), 1.0)
        got.append(_get(s, *OUT))
    assert got == ref
