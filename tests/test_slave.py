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
        ("beta0", -0.2, r"beta0: opening must be >= 0, got -0.2 \(range \[0, 1\]\)"),
        ("b[2]", -1.0, r"b\[2\]: layer 2: opening pressure b must be >= 0 MPa, got -1.0"),
        ("k[1]", 1e300, r"k\[1\]: layer 1: flow resistance k must be in \[0.001, 1000\] MPa/\(m\^3/h\), got 1e\+300"),
        ("C0_max", 0.0, r"C0_max: C0_max must be >= 0.01 \(m\^3/h\)/sqrt\(MPa\), got 0.0 \(range \[0.01, 10000\]"),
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
    assert any(
        "setFMUstate: state refused" in m and "not a state of this FMU" in m for m in _messages(s, Fmi2Status.error)
    )
    assert s.do_step(0.0, 1.0) is False


def test_parameters_before_initialisation():
    s = LayeredInjectionWell(instance_name="pre")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.set_real([_vr(s, "Pm")], [1.0])  # below b[3]: checked with the others at the end of initialisation
    assert not _messages(s, Fmi2Status.error)
    s.set_real([_vr(s, "Pm")], [6.5])
    s.set_real([_vr(s, "beta_act0[1]")], [0.1])
    s.set_real([_vr(s, "micro_step")], [0.05])
    s.exit_initialization_mode()
    assert _get(s, "Pm", "beta_act[1]") == [6.5, 0.1]
    assert s.do_step(0.0, 1.0) is True


@pytest.mark.parametrize("order", [("Pm", "b[1]"), ("b[1]", "Pm")], ids=["Pm-first", "b-first"])
def test_cross_parameter_checks_at_the_end_of_initialisation_in_any_order(order):
    """Pm = 100 and b[1] = 10 are valid together; the order a tool sets them in does not matter (issue 20)."""
    s = LayeredInjectionWell(instance_name="order")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    for name in order:
        s.set_real([_vr(s, name)], [{"Pm": 100.0, "b[1]": 10.0}[name]])
    s.exit_initialization_mode()
    assert not _messages(s, Fmi2Status.error)
    assert _get(s, "Pm", "b[1]") == [100.0, 10.0]
    assert s.do_step(0.0, 1.0) is True


def test_an_invalid_combination_at_the_end_of_initialisation_is_refused_by_name():
    s = LayeredInjectionWell(instance_name="combo")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.set_real([_vr(s, "b[1]")], [10.0])  # above the safety pressure Pm, which stays at its start value
    s.exit_initialization_mode()
    errors = _messages(s, Fmi2Status.error)
    assert any("exitInitializationMode" in m and "Pm_MPa (safety pressure) must be above" in m for m in errors)
    assert s.do_step(0.0, 1.0) is False  # every step refused with the reason


@pytest.mark.parametrize("value", [1e-200, 1e-7, 5e-7])
def test_ground_valve_below_its_physical_minimum_is_refused(value):
    s = LayeredInjectionWell(instance_name="beta0")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    q_before = _get(s, "Q")
    s.set_real([_vr(s, "beta0")], [value])
    assert any("beta0: opening must be 0 (closed) or >= 1e-06" in m for m in _messages(s, Fmi2Status.error))
    assert s.do_step(0.0, 1.0) is False
    assert _get(s, "Q") == q_before  # not applied


def test_closed_ground_valve_is_exact():
    s = LayeredInjectionWell(instance_name="closed")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    s.set_real([_vr(s, "beta0")], [0.0])
    for k in range(5):
        assert s.do_step(float(k), 1.0) is True
    assert _get(s, "Q") == [0.0]  # nothing flows through a closed wellhead valve
    s.set_real([_vr(s, "beta0")], [1e-6])  # the smallest opening: flow proportional to it
    assert s.do_step(5.0, 1.0) is True
    assert 0.0 < _get(s, "Q")[0] < 1e-3


# ---------------------------------------------------------------------------------------------------
# hardening: states, call order, ranges, limits, internal errors
# ---------------------------------------------------------------------------------------------------
from fmu_plant.slave import StateFormatError, decode_state, encode_state  # noqa: E402
from fmu_plant.variables import MAX_STEP_MICRO_STEPS, markdown_table  # noqa: E402

NAMES = ("q[1]", "q[2]", "q[3]", "P", "H", "beta_act[1]", "beta_act[3]")


def _stepped(n=5):
    s = _slave()
    s.set_real([_vr(s, "beta[3]")], [0.8])
    for k in range(n):
        assert s.do_step(float(k), 1.0)
    _messages(s)
    return s


def _blob(s):
    return LayeredInjectionWell._fmu_state_to_bytes(s._get_fmu_state())


def _restore_refused(s, state, match):
    before = (_get(s, *NAMES), dict(s._values))
    s._set_fmu_state(state)
    errors = _messages(s, Fmi2Status.error)
    assert any(re.search(match, m) for m in errors), errors
    assert (_get(s, *NAMES), dict(s._values)) == before  # the old state is kept
    assert s.do_step(5.0, 1.0) is False  # and every step is discarded until a valid state is set
    assert any("setFMUstate: state refused" in m for m in _messages(s, Fmi2Status.discard))


def test_state_format_header_and_checksum():
    payload = {"kind": "state", "x": [1.5, 2.0]}
    blob = encode_state(payload)
    assert blob[:8] == b"WFPLANT\x00" and int.from_bytes(blob[8:10], "little") == 1
    assert int.from_bytes(blob[10:14], "little") == len(blob) - 46  # header: 8 + 2 + 4 + 32 bytes
    assert decode_state(blob) == payload
    cases = [
        (b"", "shorter than the 46-byte header"),
        (blob[:30], "shorter than the 46-byte header"),
        (blob[:-1], "header announces"),
        (blob + b"x", "header announces"),
        (b"XX" + blob[2:], "do not start with"),
        (blob[:8] + (2).to_bytes(2, "little") + blob[10:], "unsupported state format version 2"),
        (blob[:-3] + bytes([blob[-3] ^ 1]) + blob[-2:], "checksum mismatch"),
    ]
    for bad, match in cases:
        with pytest.raises(StateFormatError, match=match):
            decode_state(bad)


def test_deserialisation_never_raises_and_setting_garbage_is_refused():
    s = _stepped()
    good = _blob(s)
    rng = np.random.default_rng(3)
    blobs = [b"", good[:20], good[:-5], good[::-1], b"\x00" * 100]
    blobs += [rng.bytes(int(n)) for n in rng.integers(0, 2 * len(good), 40)]
    blobs += [good[:8] + rng.bytes(len(good) - 8) for _ in range(5)]
    for blob in blobs:
        state = LayeredInjectionWell._fmu_state_from_bytes(blob)  # never raises
        again = LayeredInjectionWell._fmu_state_from_bytes(LayeredInjectionWell._fmu_state_to_bytes(state))
        _restore_refused(s, again, "deSerializeFMUstate could not read the bytes")
    for odd in (None, 3, "text", object(), {"kind": "state"}):
        assert isinstance(LayeredInjectionWell._fmu_state_to_bytes(odd), bytes)
        assert isinstance(LayeredInjectionWell._fmu_state_from_bytes(odd), object)
    s._set_fmu_state(LayeredInjectionWell._fmu_state_from_bytes(good))  # a valid state makes it usable again
    assert _messages(s, Fmi2Status.error) == []
    assert s.do_step(5.0, 1.0) is True


def _crafted(s, path, value):
    payload = decode_state(_blob(s))
    node = payload
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return LayeredInjectionWell._fmu_state_from_bytes(encode_state(payload))


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        (("model", "x", 0, 1, 2), math.nan, r"x\[0\]\[1\]\[2\] is nan"),
        (("model", "x", 2, 2, 0), 1e300, r"x\[2\]\[2\]\[0\] = 1e\+300 is outside"),
        (("model", "U", 0, 0), 1.5, r"U\[0\]\[0\] = 1.5 is outside \[0, 1\]"),
        (("model", "cmd", 1), -0.1, r"cmd\[1\] = -0.1 is outside"),
        (("model", "beta0"), math.inf, "beta0 is inf"),
        (("model", "t_now"), math.nan, "t_now is nan"),
        (("model", "n"), 2.5, "n = 2.5 must be a whole number"),
        (("model", "n"), 999, "does not match t_now"),
        (("model", "h"), 0.2, "micro-step 0.2 differs from micro_step"),
        (("model", "version"), 2, "unsupported state version 2"),
        (("model", "events"), [[[[5.0, 0.0, 0.5]]]], "events must be a 3 x 3 table"),
        (("model", "params", "rho_kg_m3"), 5000.0, r"rho_kg_m3 must be in \[800, 1300\]"),
        (("values", "k[2]"), 1e300, r"k\[2\] must be in \[0.001, 1000\]"),
        (("values", "beta[1]"), math.nan, r"values\['beta\[1\]'\] is nan"),
        (("values", "rho"), 1010.0, r"the state was made with rho = 1010\.0, this plant has 1000\.0"),
        (("values", "Pm"), 1.5, r"the state was made with Pm = 1\.5, this plant has .* a state of another plant"),
        # issue 20: a well-formed state with a stem far outside what the actuator reaches (Eq. 10)
        (("model", "x", 0, 0, 0), 1e6, r"x\[0\]\[0\]\[0\] \(stem position of nozzle 1\) = 1000000\.0 is outside"),
        (("model", "x", 1, 0, 2), -3.0, r"x\[1\]\[0\]\[2\] \(wave-lag state of nozzle 2\) = -3\.0 is outside"),
        (("model", "x", 2, 2, 1), 1e5, r"x\[2\]\[2\]\[1\] \(stem speed of nozzle 3\) = 100000\.0 /s is beyond"),
        (("fmu", "n_layers"), 4, "belongs to another FMU"),
        (("phase",), "running", "unknown phase 'running'"),
        (("t_start",), "0", "t_start must be a number, got str"),
        (("changed",), ["rho_kg_m3"], "changed must list tunable fields"),
        (("model",), [1, 2], "model must be a saved model state"),
    ],
)
def test_well_formed_state_with_bad_numbers_is_refused(path, value, match):
    s = _stepped()
    _restore_refused(s, _crafted(s, path, value), match)


def test_event_table_is_checked():
    s = _stepped(1)
    s.set_real([_vr(s, "beta[1]")], [0.9])  # a command whose delayed events are still pending
    assert s.do_step(1.0, 0.05)
    payload = decode_state(_blob(s))
    events = payload["model"]["events"]
    assert events[0][0], "expected pending events"
    n = payload["model"]["n"]
    for entry, match in (
        ([n - 1, 0.0, 0.9], "grid index"),
        ([n + 10**6, 0.0, 0.9], "grid index"),
        ([n + 1, 1.0, 0.9], r"fraction 1.0 must be in \[0, 1\)"),
        ([n + 1, 0.5, 2.0], r"command 2.0 must be in \[0, 1\]"),
        ([n + 1, 0.5], "must be \\[grid index, fraction, command\\]"),
    ):
        bad = decode_state(_blob(s))
        bad["model"]["events"][0][0] = [entry]
        _restore_refused(s, LayeredInjectionWell._fmu_state_from_bytes(encode_state(bad)), match)
    bad = decode_state(_blob(s))
    ev = bad["model"]["events"][0][1]
    bad["model"]["events"][0][1] = [[n + 2, 0.0, 0.5], [n + 1, 0.0, 0.5]]
    assert ev is not None
    _restore_refused(s, LayeredInjectionWell._fmu_state_from_bytes(encode_state(bad)), "earlier than the event before")


def test_state_restores_phase_and_pending_values():
    s = _stepped()
    s.set_real([_vr(s, "pump_H0")], [650.0])  # a tunable not yet seen by the model
    state = s._get_fmu_state()
    s.terminate()
    s._set_fmu_state(state)  # back to 'stepping', with the pending tunable
    assert _messages(s, Fmi2Status.error) == []
    assert s.do_step(5.0, 1.0) is True
    ref = _stepped()
    ref.set_real([_vr(ref, "pump_H0")], [650.0])
    assert ref.do_step(5.0, 1.0) is True
    assert _get(s, *NAMES) == _get(ref, *NAMES)


@pytest.mark.parametrize(
    ("calls", "match"),
    [
        (lambda s: s.setup_experiment(3.0), "setupExperiment: not allowed in phase 'stepping'"),
        (lambda s: s.enter_initialization_mode(), "enterInitializationMode: not allowed in phase 'stepping'"),
        (lambda s: s.exit_initialization_mode(), "exitInitializationMode: not allowed in phase 'stepping'"),
        (lambda s: s.set_real([10_000], [1.0]), "setReal: no variable has value reference 10000"),
        (lambda s: s.get_real([-1]), "getReal: no variable has value reference -1"),
        (lambda s: s.set_real([_vr(s, "Q")], [1.0]), r"setReal\(Q\): Q is an output and cannot be set"),
        (lambda s: s.set_integer([0], [1]), r"setInteger: this FMU has no Integer variables; beta\[1\]"),
        (lambda s: s.get_boolean([0]), "getBoolean: this FMU has no Boolean variables"),
        (lambda s: s.set_string([3], ["x"]), "setString: this FMU has no String variables"),
    ],
)
def test_refused_calls_discard_the_next_step_once(calls, match):
    s = _slave()
    assert s.do_step(0.0, 1.0)
    before = _get(s, *NAMES)
    _messages(s)
    calls(s)
    assert any(re.search(match, m) for m in _messages(s, Fmi2Status.error))
    assert _get(s, *NAMES) == before
    assert s.do_step(1.0, 1.0) is False
    assert any(re.search(match, m) for m in _messages(s, Fmi2Status.discard))
    assert s.do_step(1.0, 1.0) is True


def test_answers_of_refused_reads():
    s = _slave()
    assert math.isnan(s.get_real([999])[0])
    assert s.get_integer([0, 1]) == [0, 0] and s.get_boolean([0]) == [False] and s.get_string([0, 5]) == ["", ""]


def test_life_cycle_order():
    s = LayeredInjectionWell(instance_name="order")
    assert s.do_step(0.0, 1.0) is False
    assert any("not allowed before fmi2ExitInitializationMode" in m for m in _messages(s, Fmi2Status.error))
    q = _get(s, "q[1]")[0]  # readable before initialisation: the operating point of the start values
    assert math.isfinite(q)
    s.setup_experiment(0.0)
    s.setup_experiment(10.0)
    assert any("setupExperiment called again" in m for m in _messages(s, Fmi2Status.warning))
    s.enter_initialization_mode()
    assert s.do_step(10.0, 1.0) is False
    s.exit_initialization_mode()
    assert s.do_step(10.0, 1.0) is True  # the last start time holds
    s.terminate()
    _messages(s)
    s.set_real([_vr(s, "beta[1]")], [0.9])
    assert any("setReal(beta[1]): not allowed after fmi2Terminate" in m for m in _messages(s, Fmi2Status.error))
    assert _get(s, "beta[1]")[0] == 0.35  # not applied
    assert s.do_step(11.0, 1.0) is False
    assert any("doStep(t=11.0, h=1.0): not allowed after fmi2Terminate" in m for m in _messages(s, Fmi2Status.error))
    s.terminate()
    assert any("already terminated" in m for m in _messages(s, Fmi2Status.warning))
    assert math.isfinite(_get(s, "q[1]")[0])  # outputs stay readable


def test_setup_experiment_values():
    for start, stop, match in ((math.nan, None, "start time must be finite"), (5.0, 1.0, "stop time must be")):
        s = LayeredInjectionWell(instance_name="setup")
        s.setup_experiment(start, stop, None)
        assert any(match in m for m in _messages(s, Fmi2Status.error))
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        assert s.do_step(0.0, 1.0) is False  # reported once
        assert s.do_step(0.0, 1.0) is True  # the start time stayed 0


@pytest.mark.parametrize("value", [1e-9, 0.0, -0.1, 1.5, math.inf])
def test_micro_step_bounds_at_initialisation(value):
    s = LayeredInjectionWell(instance_name="micro")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.set_real([_vr(s, "micro_step")], [value])
    errors = _messages(s, Fmi2Status.error)
    assert len(errors) == 1 and errors[0].startswith("micro_step: "), errors
    assert "[0.001, 1] s" in errors[0] or "finite" in errors[0]
    s.exit_initialization_mode()
    assert s.do_step(0.0, 1.0) is False  # at once: the value was not applied
    assert _get(s, "micro_step")[0] == 0.1


def test_largest_communication_step():
    s = _slave()
    limit = MAX_STEP_MICRO_STEPS * 0.1
    assert s.do_step(0.0, 1e6) is False
    assert any(f"largest communication step is {limit:g} s" in m for m in _messages(s, Fmi2Status.discard))
    assert s.do_step(0.0, limit * (1 + 1e-12)) is False
    assert s.do_step(0.0, 1.0) is True
    assert s.do_step(1.0, limit) is True  # exactly the limit is accepted


def test_an_unexpected_error_is_logged_not_raised(monkeypatch):
    s = _slave()
    assert s.do_step(0.0, 1.0)
    before = _get(s, *NAMES)

    def boom(*_a, **_k):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(s, "_vector", boom)
    assert s.do_step(1.0, 1.0) is False
    assert any("doStep: internal error RuntimeError('disk on fire')" in m for m in _messages(s, Fmi2Status.error))
    monkeypatch.setattr(s, "_output_floats", boom)  # every read of an output goes through it
    assert all(math.isnan(v) for v in s.get_real([_vr(s, n) for n in NAMES]))
    assert any("getReal: internal error" in m for m in _messages(s, Fmi2Status.error))
    monkeypatch.undo()
    assert _get(s, *NAMES) == before
    assert s.do_step(1.0, 1.0) is True


def test_interrupt_inside_a_step_leaves_the_state_unchanged(monkeypatch):
    s, ref = _slave(), _slave()
    for x in (s, ref):
        assert x.do_step(0.0, 1.0)
        x.set_real([_vr(x, "beta[1]")], [0.9])
    from fmu_plant.dynamics import WellDynamics

    original, calls = WellDynamics._advance_one, [0]

    def interrupted(self, *a, **k):
        calls[0] += 1
        if calls[0] == 1:  # the step propagates in one call
            raise KeyboardInterrupt
        return original(self, *a, **k)

    monkeypatch.setattr(WellDynamics, "_advance_one", interrupted)
    assert s.do_step(1.0, 1.0) is False
    assert any("doStep: interrupted by SIGINT" in m for m in _messages(s, Fmi2Status.error))
    monkeypatch.undo()
    for k in range(1, 20):
        assert s.do_step(float(k), 1.0) and ref.do_step(float(k), 1.0)
    assert _get(s, *NAMES) == _get(ref, *NAMES)  # bit-identical to a run that was never interrupted


def test_every_parameter_range_is_enforced():
    s = LayeredInjectionWell(instance_name="ranges")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    for spec in variable_table(3):
        if spec.kind == "output":
            continue
        b = spec.bound
        for v in (b.lo if b.lo_open else b.lo - max(1e-3, abs(b.lo) * 0.01), b.hi if b.hi_open else b.hi * 1.01 + 1e-3):
            old = _get(s, spec.name)[0]
            s.set_real([_vr(s, spec.name)], [v])
            errors = _messages(s, Fmi2Status.error)
            assert len(errors) == 1 and errors[0].startswith(f"{spec.name}: "), (spec.name, v, errors)
            assert b.interval in errors[0], (spec.name, errors[0])
            assert _get(s, spec.name)[0] == old
            s.set_real([_vr(s, spec.name)], [old])  # the valid value clears the refusal
            assert _messages(s, Fmi2Status.error) == []
    s.exit_initialization_mode()
    assert s.do_step(0.0, 1.0) is True  # nothing was applied


def test_readme_variable_table_is_generated():
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    begin, end = "<!-- variable table: python -m fmu_plant.variables -->\n", "<!-- end of variable table -->"
    assert begin in readme and end in readme
    assert readme.split(begin, 1)[1].split(end, 1)[0] == markdown_table()


def test_invalid_defaults_fail_instantiation(tmp_path):
    """A broken well_defaults.json fails fmi2Instantiate (pythonfmu returns NULL), not a later call."""
    import json

    from fmu_plant.params import load_well

    (tmp_path / "well_defaults.json").write_text(json.dumps({"params": load_well().to_dict(), "micro_step": 1e-9}))
    with pytest.raises(ValueError, match=r"well_defaults.json: micro_step must be >= 0.001 s, got 1e-09"):
        LayeredInjectionWell(instance_name="bad", resources=str(tmp_path))
    good = tmp_path / "good"
    good.mkdir()
    (good / "well_defaults.json").write_text(json.dumps({"params": load_well().to_dict(), "micro_step": 0.2}))
    s = LayeredInjectionWell(instance_name="good", resources=str(good))
    (good / "well_defaults.json").write_text("{")  # unreadable later: a reset uses the values read first
    again = LayeredInjectionWell(instance_name="reset", resources=str(good))
    assert _get(again, "micro_step") == _get(s, "micro_step") == [0.2]


def test_state_of_another_scenarios_plant_is_refused():
    """A state of a plant with other fixed parameters (another scenario's well, same layer count; issue 20)."""
    s = _stepped()
    other = LayeredInjectionWell(instance_name="other")
    other.setup_experiment(0.0)
    other.enter_initialization_mode()
    other.set_real([_vr(other, "rho")], [1010.0])  # another well: other water (a fixed parameter)
    other.exit_initialization_mode()
    assert other.do_step(0.0, 1.0)
    state = other._get_fmu_state()
    _restore_refused(s, state, r"the state was made with rho = 1010\.0, this plant has .* a state of another plant")
    fresh = LayeredInjectionWell(instance_name="fresh")  # before initialisation a state sets every parameter
    fresh._set_fmu_state(state)
    assert _messages(fresh, Fmi2Status.error) == [] and _get(fresh, "rho") == [1010.0]


def test_reachable_stem_range_matches_a_bang_bang_simulation(well):
    """The envelope of reachable_stem_range against a brute-force simulation of Eq. 10 with bang-bang commands
    switched at the stem's turning points (the worst case), for a lightly damped actuator."""
    import dataclasses

    from fmu_plant.dynamics import reachable_stem_range

    p = dataclasses.replace(well, act_mu_s=(0.2,) * 3)  # zeta = 0.1 with the well's m and eps
    lo, hi, v_max = reachable_stem_range(p, 0)
    m, mu, eps = p.act_m_s2[0], p.act_mu_s[0], p.act_eps[0]
    x, v, u, dt, top, bottom, vtop = 0.0, 0.0, 1.0, 1e-3 * math.sqrt(m / eps), 0.0, 0.0, 0.0
    for _ in range(60_000):
        a = (eps * (u - x) - mu * v) / m
        v_new = v + a * dt
        if v > 0 >= v_new:
            u = 0.0  # at a top: command closed
        elif v < 0 <= v_new:
            u = 1.0  # at a bottom: command open
        v = v_new
        x += v * dt
        top, bottom, vtop = max(top, x), min(bottom, x), max(vtop, abs(v))
    assert top <= hi * (1 + 1e-3) and top > hi * 0.97  # the bound is reached, not exceeded
    assert bottom >= lo * (1 + 1e-3) - 1e-9 and bottom < lo * 0.97
    assert vtop <= v_max


def test_refusals_between_two_steps_are_logged_a_bounded_number_of_times():
    s = _stepped()
    _messages(s, Fmi2Status.error)
    for _ in range(20_000):
        s.set_real([10_000], [1.0])  # no such variable: a refused call
    logged = [m for m in s.log_queue if "no variable has value reference 10000" in m.msg]
    assert len(logged) == s.MAX_LOGGED_REFUSALS
    assert any("the rest are counted, not logged" in m.msg for m in s.log_queue)
    s.log_queue.clear()
    t = float(decode_state(_blob(s))["model"]["t_now"])
    assert s.do_step(t, 1.0) is False
    msgs = [m.msg for m in s.log_queue]
    assert len(msgs) <= s.MAX_CALL_MESSAGES + 2
    assert any("19000 refused calls or values since the last doStep were not logged" in m for m in msgs)
    assert any("and 19980 more refused calls" in m for m in msgs)
    s.log_queue.clear()
    assert s.do_step(t, 1.0) is True  # and the instance goes on
