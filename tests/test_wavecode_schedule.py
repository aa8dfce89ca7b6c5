"""WaveCode as a set-point change: its values by hand, its use in a SetpointSchedule, and the scenario entries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.exceptions import ScenarioError
from cosim.scenario import SetpointSchedule, Square, Step
from cosim.wavecode import (
    WAVECODE_CHANGE_KEYS,
    WaveCode,
    WavecodeError,
    WavecodeSpecError,
    build_frame,
    check_swing,
    command_frame,
    line_encode,
    wavecode_from_dict,
    wavecode_tables_from_data,
)


def _code(**kw):
    args = {"code": "manchester", "low": 3.0, "high": 3.7} | kw
    return WaveCode.from_message("A", 400.0, 20.0, **args)


def test_values_by_hand():
    wc = _code()
    chips = line_encode(build_frame("A").bits, "manchester")
    assert wc.chips == tuple(chips)
    assert wc.chip_s == 10.0
    assert wc.end_s == 400.0 + 45 * 20.0
    # Barker-13 starts with 1: low then high; the first five bits are 1
    assert wc.value_at(400.0, 2.0) == 3.0
    assert wc.value_at(409.999, 2.0) == 3.0
    assert wc.value_at(410.0, 2.0) == 3.7
    assert wc.value_at(415.0, 2.0) == 3.7
    # bit 6 of Barker-13 is 0: high then low, from 400 + 5 * 20 s
    assert wc.value_at(500.0, 2.0) == 3.7
    assert wc.value_at(510.0, 2.0) == 3.0
    # after the frame: the value before it
    assert wc.value_at(wc.end_s, 2.0) == 2.0
    assert wc.value_at(wc.end_s + 100, 2.5) == 2.5
    for k, c in enumerate(chips):
        assert wc.value_at(400.0 + 10.0 * k + 5.0, 2.0) == (3.7 if c else 3.0)


def test_chip_boundaries_at_sampled_times():
    """t = k * te with te = 0.1 s lands on the intended chip despite rounding (0.1 * 4100 != 410 exactly)."""
    wc = _code()
    te = 0.1
    for k in range(4000, 4400):
        t = k * te
        expected = wc.chips[math.floor(round((t - 400.0) / 10.0, 6))] if t >= 400 else None
        if expected is not None:
            assert wc.value_at(t, 2.0) == (3.7 if expected else 3.0), t


def test_ideal_is_vectorised_value_at():
    wc = _code(code="nrz", invert=True)
    t = np.arange(300.0, wc.end_s + 50, 0.7)
    assert np.array_equal(wc.ideal(t, 2.0), [wc.value_at(x, 2.0) if x >= wc.t_s else 2.0 for x in t])


def test_invert_and_amplitude():
    wc = _code(code="nrz", invert=True, low=None, high=None, amplitude=0.6)
    assert wc.levels(2.0) == (1.7, 2.3)
    assert wc.swing(2.0) == pytest.approx(0.6)
    assert wc.value_at(400.0, 2.0) == 1.7  # first bit 1 sent low
    assert wc.value_at(500.0, 2.0) == 2.3  # bit 6 = 0 sent high


def test_transitions():
    wc = _code(code="nrz")
    # Barker-13 NRZ: 11111 00 11 0 1 0 1 -> changes after chips 5, 7, 9, 10, 11, 12
    assert wc.transitions()[:6].tolist() == [400.0 + 20.0 * k for k in (5, 7, 9, 10, 11, 12)]


def test_in_a_setpoint_schedule_like_a_square_wave():
    """The schedule hands the value under the code as ``before``; after the frame it is back, and a later step
    still applies."""
    wc = _code()
    sched = SetpointSchedule(initial=3.0, changes=(Step(100.0, 3.2), wc, Step(wc.end_s + 100.0, 3.4)))
    assert sched.value(50.0) == 3.0
    assert sched.value(200.0) == 3.2
    assert sched.value(405.0) == 3.0
    assert sched.value(415.0) == 3.7
    assert sched.value(wc.end_s + 1.0) == 3.2
    assert sched.value(wc.end_s + 200.0) == 3.4
    # same interface as Square: (t, before)
    sq = Square(400.0, 500.0, 20.0, 3.0, 3.7)
    for ch in (sq, wc):
        assert isinstance(ch.value_at(405.0, 3.2), float)


def test_command_code():
    wc = WaveCode.from_command(3, 1500, 0.0, 10.0, code="nrz", low=1.0, high=2.0)
    assert wc.frame == command_frame(3, 1500)
    assert wc.duration_s == 45 * 10.0


def test_check_swing():
    wc = _code()
    check_swing(wc, 3.3, 0.7)
    with pytest.raises(
        WavecodeError, match=r"layer 3: the code swings 0.7 .* limit amplitude at the operating point is 0.5"
    ):
        check_swing(wc, 3.3, 0.5, "layer 3")


# ---------------------------------------------------------------------------------------------------
# scenario entries
# ---------------------------------------------------------------------------------------------------
GOOD = {"type": "wavecode", "t_s": 400.0, "Ts_s": 20.0, "message": "P=12.3", "low": 3.0, "high": 3.7}


def test_change_from_dict():
    wc = wavecode_from_dict(dict(GOOD, code="nrz", crc="crc8", preamble="barker11", invert=True), "s.toml: x")
    assert wc.protocol.code == "nrz"
    assert wc.frame.payload == b"P=12.3"
    assert wc.frame.format.crc_spec.name == "CRC-8/AUTOSAR"
    assert wc.frame.format.preamble == "barker11"
    assert wc.invert
    # defaults: Manchester, CRC-16, Barker-13
    wc = wavecode_from_dict(GOOD)
    assert (wc.protocol.code, wc.frame.format.crc, wc.frame.format.preamble) == ("manchester", "crc16", "barker13")


def test_command_entry():
    d = {"type": "wavecode", "t_s": 0.0, "Ts_s": 10.0, "command": {"address": 3, "value": 1500}, "amplitude": 0.5}
    wc = wavecode_from_dict(d)
    assert wc.frame == command_frame(3, 1500)
    assert wc.amplitude == 0.5


def test_the_documented_scenario_forms_parse():
    """The TOML of the schedule module's docstring is valid and gives the codes it describes."""
    import textwrap
    import tomllib

    from cosim.wavecode import schedule

    doc = schedule.__doc__
    block = doc[doc.index("::\n") + 3 : doc.index("\nKeys:")]
    data = tomllib.loads(textwrap.dedent(block))
    change = wavecode_from_dict(data["setpoints"][0]["changes"][0])
    assert (change.t_s, change.Ts_s, change.frame.payload, change.levels(3.0)) == (400.0, 20.0, b"P=12.3", (3.0, 3.7))
    [(layer, cmd)] = wavecode_tables_from_data(data["wavecode"], 3)
    assert layer == 3 and cmd.frame == command_frame(3, 1500) and cmd.protocol.code == "nrz"


def test_tables():
    one = {"layer": 3, "t_s": 400.0, "Ts_s": 20.0, "message": "hi", "amplitude": 0.7}
    [(layer, wc)] = wavecode_tables_from_data(one, 3)
    assert layer == 3 and wc.amplitude == 0.7
    two = wavecode_tables_from_data([one, dict(one, layer=1)], 3)
    assert [x[0] for x in two] == [3, 1]


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"Ts": 20.0}, r"x: unknown key\(s\) \['Ts'\]; expected \["),
        ({"Ts_s": None}, r"x: missing key\(s\) \['Ts_s'\]"),
        ({"Ts_s": 0.0}, r"x.Ts_s must be > 0, got 0.0"),
        ({"Ts_s": "20"}, r"x.Ts_s must be a number, got '20'"),
        ({"t_s": -1.0}, r"x.t_s must be >= 0, got -1.0"),
        ({"t_s": float("inf")}, r"x.t_s must be finite"),
        ({"code": "ami"}, r"x.code must be one of \['manchester', 'nrz'\], got 'ami'"),
        ({"crc": "crc32"}, r"x.crc must be one of .*got 'crc32'"),
        ({"preamble": "m15"}, r"x.preamble must be one of \['barker11', 'barker13', 'barker7'\], got 'm15'"),
        ({"invert": 1}, r"x.invert must be true or false, got 1"),
        ({"message": 5}, r"x.message must be a text string, got 5"),
        ({"message": "x" * 65}, r"x.message must be at most 64 bytes in UTF-8, got 65"),
        ({"command": {"address": 1, "value": 2}}, r"give exactly one of 'message' \(text\) and 'command'"),
        ({"message": None}, r"give exactly one of 'message'"),
        ({"amplitude": 0.5}, r"give either 'low' and 'high' or 'amplitude', not both"),
        ({"high": None}, r"give both 'low' and 'high' \(absolute levels\) or 'amplitude'"),
        ({"low": 3.7, "high": 3.0}, r"x: low must be below high, got low = 3.7, high = 3.0"),
        ({"low": -1.0}, r"x.low must be >= 0, got -1.0"),
        ({"type": "square"}, r"x.type must be 'wavecode', got 'square'"),
    ],
)
def test_bad_change(change, match):
    d = {k: v for k, v in (GOOD | change).items() if v is not None}
    with pytest.raises(WavecodeSpecError, match=match):
        wavecode_from_dict(d, "x")


@pytest.mark.parametrize(
    ("d", "match"),
    [
        ({"command": {"address": 256, "value": 1}}, r"x.command.address must be an integer in 0..255, got 256"),
        ({"command": {"address": 1}}, r"x.command must be a table \{address, value\}"),
        ({"command": {"address": 1, "value": 2}, "crc": "crc16"}, r"x.crc: a command always carries CRC-8"),
    ],
)
def test_bad_command(d, match):
    base = {"type": "wavecode", "t_s": 0.0, "Ts_s": 10.0, "low": 1.0, "high": 2.0}
    with pytest.raises(WavecodeSpecError, match=match):
        wavecode_from_dict(base | d, "x")


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"t_s": 0.0, "Ts_s": 10.0, "message": "a", "amplitude": 1.0}, r"w: missing key\(s\) \['layer'\]"),
        (
            {"layer": 4, "t_s": 0.0, "Ts_s": 10.0, "message": "a", "amplitude": 1.0},
            r"w.layer must be an integer in 1..3, got 4",
        ),
        (
            [{"layer": 1, "t_s": 0.0, "Ts_s": 10.0, "message": "a", "amplitude": -1.0}],
            r"w\[1\].amplitude must be > 0, got -1.0",
        ),
        (
            {"layer": 1, "type": "wavecode", "t_s": 0.0, "Ts_s": 10.0, "message": "a", "amplitude": 1.0},
            r"unknown key\(s\) \['type'\]",
        ),
        ([3], r"w\[1\] must be a table, got 3"),
    ],
)
def test_bad_table(data, match):
    with pytest.raises(WavecodeSpecError, match=match):
        wavecode_tables_from_data(data, 3, "w")


def test_spec_errors_are_scenario_errors():
    """The scenario loader and the CLI catch ScenarioError; a bad wavecode entry is one."""
    with pytest.raises(ScenarioError):
        wavecode_from_dict({"type": "wavecode"}, "x")
    assert "type" in WAVECODE_CHANGE_KEYS


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"low": None, "high": None}, "give either low and high or amplitude"),
        ({"amplitude": 0.5}, "give either low and high or amplitude, not both"),
        ({"low": 3.7, "high": 3.0}, "low must be below high"),
        ({"low": None, "high": None, "amplitude": 0.0}, "amplitude must be a finite number > 0, got 0.0"),
        ({"invert": "yes"}, "invert must be true or false"),
    ],
)
def test_bad_wavecode(kw, match):
    with pytest.raises(WavecodeError, match=match):
        _code(**kw)
