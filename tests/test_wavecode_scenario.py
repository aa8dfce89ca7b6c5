"""Wave codes in a scenario: the keys, where the codes go, the limits of Fig. 5, the overlap rules, the
bad-input table, and a message put into a scenario's first frame."""

from __future__ import annotations

import copy
import textwrap
import tomllib

import numpy as np
import pytest

from cosim.exceptions import ScenarioError
from cosim.scenario import Ramp, SetpointSchedule, Square, Step, find_scenario, scenario_from_dict
from cosim.wavecode import WaveCode, WavecodeError, command_frame
from cosim.wavecode.config import DecoderConfig, DownholeSensor, ThroughputSpec, WellheadSensors
from cosim.wavecode.link import send_message, transmissions, with_message
from cosim.wavecode.protocol import COMMAND_FORMAT
from fmu_plant.hydraulics import operating_point, wave_code_amplitude

SCENARIO_DIR = find_scenario("paper_flow_control").parent

BASE = """
name = "t"
well = "paper_3layer"
te_s = 1.0
duration_s = 1200.0
seed = 5

[initial]
openings = "well"

[[setpoints]]
initial = 1.0
changes = [
  { type = "wavecode", t_s = 400.0, Ts_s = 8.0, command = { address = 3, value = 3000 }, low = 1.0, high = 2.0, code = "nrz" },
  { type = "step", t_s = 760.0, value = 2.0 },
]
[[setpoints]]
initial = 1.5
[[setpoints]]
initial = 3.0
changes = [
  { type = "wavecode", t_s = 400.0, Ts_s = 8.0, command = { address = 3, value = 3000 }, low = 3.0, high = 3.7, code = "nrz" },
]

[[wavecode]]
layer = 1
t_s = 800.0
Ts_s = 8.0
message = "ok"
low = 2.0
high = 2.5
code = "nrz"
crc = "crc8"

[[wavecode]]
layer = 3
t_s = 800.0
Ts_s = 8.0
message = "ok"
low = 3.0
high = 3.7
code = "nrz"
crc = "crc8"
invert = true

[ground_valve]
changes = [
  { type = "wavecode", t_s = 180.0, Ts_s = 4.0, command = { address = 2, value = 1500 }, low = 0.8, high = 1.0, code = "nrz" },
]

[wellhead]
noise_std = { Q = 0.03, P0 = 0.005 }
quantization = { Q = 0.01 }

[decoder]
method = "matched"

[throughput]
layer = 3
low = 3.0
high = 3.7
code = "nrz"
Ts_s = [12.0, 30.0, 20.0]
frames = 3
amplitude_Ts_s = 20.0
swings = [0.2, 0.5]
"""


def _raw() -> dict:
    return tomllib.loads(BASE)


def _build(data: dict):
    return scenario_from_dict(data, "s.toml", base_dir=SCENARIO_DIR)


@pytest.fixture(scope="module")
def sc():
    return _build(_raw())


# ---------------------------------------------------------------------------------------------------
# what the keys give
# ---------------------------------------------------------------------------------------------------
def test_wavecode_changes_and_tables_go_into_their_layers_in_time_order(sc):
    ch1 = sc.setpoints[0].changes
    assert [type(c).__name__ for c in ch1] == ["WaveCode", "Step", "WaveCode"]
    assert ch1[0].frame == command_frame(3, 3000) and ch1[2].frame.payload == b"ok"
    assert [c.t_s for c in sc.setpoints[2].changes] == [400.0, 800.0]
    assert sc.setpoints[2].changes[1].invert
    # the schedule: the code's chips, then the value under it (the step at 760 s holds layer 1 at 2.0)
    code = ch1[0]
    assert sc.setpoints[0].value(400.0) == (2.0 if code.chips[0] else 1.0)
    assert sc.setpoints[0].value(code.end_s + 1.0) == 2.0
    assert sc.setpoints[0].value(1199.0) == 2.0


def test_ground_valve_schedule_and_sites(sc):
    code = sc.ground_valve_changes[0]
    assert isinstance(code, WaveCode) and code.levels(1.0) == (0.8, 1.0)
    t = np.arange(0.0, 400.0, 1.0)
    assert np.array_equal([sc.ground_valve_at(x) for x in t], code.ideal(t, 1.0))
    sites = sc.wave_codes
    assert [(s.link, s.layer, s.code.t_s) for s in sites] == [
        ("downlink", None, 180.0),
        ("uplink", 1, 400.0),
        ("uplink", 3, 400.0),
        ("uplink", 1, 800.0),
        ("uplink", 3, 800.0),
    ]


def test_steps_ramps_and_squares_on_the_ground_valve():
    data = _raw()
    data["ground_valve"]["changes"] = [
        {"type": "step", "t_s": 50.0, "value": 0.9},
        {"type": "ramp", "t_s": 100.0, "duration_s": 50.0, "value": 0.7},
        {"type": "square", "t_s": 200.0, "end_s": 300.0, "period_s": 20.0, "low": 0.6, "high": 0.8},
    ]
    s = _build(data)
    assert s.ground_valve_changes == (
        Step(50.0, 0.9),
        Ramp(100.0, 50.0, 0.7),
        Square(200.0, 300.0, 20.0, 0.6, 0.8),
    )
    assert [s.ground_valve_at(t) for t in (0.0, 50.0, 125.0, 150.0, 200.0, 215.0, 300.0)] == pytest.approx(
        [1.0, 0.9, 0.8, 0.7, 0.8, 0.6, 0.7]
    )
    assert not [c for c in s.wave_codes if c.link == "downlink"]


def test_sensor_and_decoder_tables(sc):
    assert sc.wellhead == WellheadSensors(noise_std_Q=0.03, noise_std_P0=0.005, quantization_Q=0.01)
    assert sc.downhole == DownholeSensor()  # ideal: the scenario has a download and no [downhole] table
    assert sc.decoder == DecoderConfig(method="matched")
    assert sc.throughput == ThroughputSpec(
        layer=3, low=3.0, high=3.7, code="nrz", Ts_s=(30.0, 20.0, 12.0), frames=3, amplitude_Ts_s=20.0,
        swings=(0.5, 0.2),
    )  # fmt: skip


def test_no_codes_no_sensors():
    s = scenario_from_dict(
        tomllib.loads((SCENARIO_DIR / "paper_flow_control.toml").read_text()), "f.toml", SCENARIO_DIR
    )
    assert s.wellhead is None and s.downhole is None and s.wave_codes == () and s.ground_valve_changes == ()
    assert s.ground_valve_at(123.0) == s.ground_valve


def test_the_documented_tables_parse():
    """The TOML of cosim.wavecode.config's docstring gives the tables it describes."""
    from cosim.wavecode import config

    doc = config.__doc__
    block = textwrap.dedent(doc[doc.index("::\n") + 3 : doc.index("\nEvery value is checked")])
    data = tomllib.loads(block)
    assert config.wellhead_from_data(data["wellhead"]) == WellheadSensors(1.0, 0.03, 0.005, 0.01, 0.001, True)
    assert config.downhole_from_data(data["downhole"]) == DownholeSensor(1.0, 0.005, 0.001, True)
    assert config.decoder_from_data(data["decoder"]) == DecoderConfig()
    tp = config.throughput_from_data(data["throughput"])
    assert tp.Ts_s == (30.0, 24.0, 20.0, 16.0, 12.0, 10.0, 8.0, 6.0) and tp.swings[0] == 0.7


def test_transmissions_group_one_frame_sent_by_two_layers(sc):
    trs = transmissions(sc)
    assert [t.name for t in trs] == ["ground valve at 180 s", "layers 1+3 at 400 s", "layers 1+3 at 800 s"]
    # the same direction adds the swings in Q; the opposite direction leaves their difference (layer 3 wins)
    assert trs[1].net_swing == pytest.approx(1.0 + 0.7)
    assert trs[2].net_swing == pytest.approx(0.5 - 0.7)
    assert trs[0].net_swing == pytest.approx(0.2)
    # slots: from one chip before the frame to its end plus the guard (or the next frame)
    assert (trs[1].t_start, trs[1].t_end) == (392.0, 790.0)
    assert trs[0].t_end == trs[0].code.end_s + 30.0


# ---------------------------------------------------------------------------------------------------
# the limit amplitude of Fig. 5 at the operating point
# ---------------------------------------------------------------------------------------------------
def test_a_code_beyond_the_limit_amplitude_is_refused_naming_it(well):
    """The limit is the Fig. 5 swing of layer 3's whole stroke at the openings of the set-points; checked here
    against the forward steady state (operating_point) at those openings."""
    from cosim.wavecode.limits import steady_openings

    st = steady_openings(well, [1.0, 1.5, 3.0], 1.0)
    op = operating_point(well, st.beta, 1.0)
    assert np.allclose(op.q, [1.0, 1.5, 3.0], rtol=1e-9)  # the inverse of the steady state
    limit = abs(wave_code_amplitude(well, 3, 0.0, 1.0, st.beta, 1.0).dq[2])
    data = _raw()
    data["setpoints"][2]["changes"][0]["high"] = 3.0 + limit + 0.01
    data["setpoints"][0]["changes"][0]["high"] = 1.0 + 0.1  # keep layer 1's level reachable
    with pytest.raises(ScenarioError, match=rf"layer 3, wave code at 400 s .*limit amplitude .* is {limit:.6g}$"):
        _build(data)


def test_steady_openings_against_the_forward_solver(well):
    from cosim.wavecode.limits import steady_openings

    rng = np.random.default_rng(3)
    for _ in range(20):
        beta = rng.uniform(0.05, 0.95, 3)
        beta0 = rng.uniform(0.5, 1.0)
        op = operating_point(well, beta, beta0)
        st = steady_openings(well, op.q, beta0)
        assert np.allclose(st.beta, beta, atol=1e-9), (st.beta, beta)
        assert st.P == pytest.approx(float(op.P), abs=1e-12) and st.reachable


def test_ground_valve_limit_by_brute_force(well):
    from cosim.wavecode.limits import ground_valve_limit, steady_openings

    q = [1.0, 1.5, 3.0]
    b_min = ground_valve_limit(well, q, 1.0)
    grid = np.linspace(0.2, 1.0, 801)
    ok = [steady_openings(well, q, b).reachable for b in grid]
    assert grid[np.argmax(ok)] == pytest.approx(b_min, abs=1e-3)  # the first reachable opening of the grid
    assert all(ok[int(np.argmax(ok)) :])


# ---------------------------------------------------------------------------------------------------
# the bad-input table
# ---------------------------------------------------------------------------------------------------
def _set(path, value):
    def mutate(d):
        for k in path[:-1]:
            d = d.setdefault(k, {}) if isinstance(k, str) else d[k]
        d[path[-1]] = value

    return mutate


def _del(path):
    def mutate(d):
        for k in path[:-1]:
            d = d[k]
        del d[path[-1]]

    return mutate


L1 = ("setpoints", 0, "changes", 0)
L3 = ("setpoints", 2, "changes", 0)
GV = ("ground_valve", "changes", 0)
BAD = [
    ("change-key", _set((*L1, "period_s"), 2.0), r"setpoints\[1\]\.changes\[1\]: unknown key\(s\) \['period_s'\]"),
    ("change-Ts", _set((*L1, "Ts_s"), 0.0), r"setpoints\[1\]\.changes\[1\]\.Ts_s must be > 0, got 0\.0"),
    ("table-layer", _set(("wavecode", 0, "layer"), 4), r"s\.toml: wavecode\[1\]\.layer must be an integer in 1\.\.3"),
    ("table-key", _set(("wavecode", 1, "colour"), 1), r"wavecode\[2\]: unknown key\(s\) \['colour'\]"),
    ("gv-key", _set(("ground_valve", "initial"), 1.0), r"s\.toml: ground_valve: unknown key\(s\) \['initial'\]"),
    ("gv-list", _set(("ground_valve", "changes"), 3), r"s\.toml: ground_valve\.changes must be a list of tables"),
    (
        "gv-range",
        _set(("ground_valve", "changes"), [{"type": "step", "t_s": 10.0, "value": 1.5}]),
        r"s\.toml: ground_valve\.changes\[1\]\.value must be a valve opening in \[0, 1\], got 1\.5",
    ),
    (
        "gv-code-range",
        _set((*GV, "high"), 1.2),
        r"ground_valve\.changes\[1\]\.high must be a valve opening in \[0, 1\]",
    ),
    (
        "gv-code-deep",
        _set((*GV, "low"), 0.2),
        r"ground valve, wave code at 180 s \(ground valve opening\): the code swings 0\.8 .* limit amplitude",
    ),
    ("wh-key", _set(("wellhead", "rate"), 1.0), r"s\.toml: wellhead: unknown key\(s\) \['rate'\]"),
    ("wh-te", _set(("wellhead", "te_s"), 1.5), r"wellhead\.te_s must be a whole number \(>= 1\) of .* got 1\.5"),
    ("wh-te-short", _set(("wellhead", "te_s"), 0.5), r"wellhead\.te_s must be a whole number .* got 0\.5"),
    ("wh-te-zero", _set(("wellhead", "te_s"), 0.0), r"s\.toml: wellhead\.te_s must be > 0, got 0\.0"),
    ("wh-noise", _set(("wellhead", "noise_std", "Q"), -1.0), r"wellhead\.noise_std\.Q must be >= 0, got -1\.0"),
    ("wh-signal", _set(("wellhead", "noise_std", "P"), 0.1), r"wellhead\.noise_std: unknown signal\(s\) \['P'\]"),
    ("wh-table", _set(("wellhead", "quantization"), 0.1), r"wellhead\.quantization must be a table \{Q, P0\}"),
    ("wh-flag", _set(("wellhead", "anomalies"), "yes"), r"wellhead\.anomalies must be true or false, got 'yes'"),
    ("dh-signal", _set(("downhole", "noise_std"), {"Q": 0.1}), r"downhole\.noise_std: unknown signal\(s\) \['Q'\]"),
    ("dec-method", _set(("decoder", "method"), "fft"), r"decoder\.method must be one of \['matched', 'threshold'\]"),
    ("dec-signal", _set(("decoder", "uplink_signal"), "P"), r"decoder\.uplink_signal must be one of \['P0', 'Q'\]"),
    (
        "dec-sep",
        _set(("decoder", "separation"), "tdma"),
        r"decoder\.separation must be one of \['cancellation', 'slots'\]",
    ),
    ("dec-snr", _set(("decoder", "min_snr_db"), "6"), r"decoder\.min_snr_db must be a number, got '6'"),
    ("tp-missing", _del(("throughput", "low")), r"s\.toml: throughput: missing key\(s\) \['low'\]"),
    ("tp-levels", _set(("throughput", "high"), 2.0), r"throughput\.high must be above low \(3\), got 2"),
    ("tp-ladder", _set(("throughput", "Ts_s"), []), r"throughput\.Ts_s must be a non-empty list of numbers"),
    ("tp-repeat", _set(("throughput", "Ts_s"), [10.0, 10.0]), r"throughput\.Ts_s must not repeat a value"),
    ("tp-rung", _set(("throughput", "Ts_s"), [10.0, -1.0]), r"throughput\.Ts_s\[2\] must be > 0, got -1\.0"),
    ("tp-frames", _set(("throughput", "frames"), 0), r"throughput\.frames must be an integer in 1\.\.1000, got 0"),
    ("tp-swings", _del(("throughput", "swings")), r"throughput\.swings and amplitude_Ts_s go together"),
    ("tp-crc", _set(("throughput", "crc"), "crc16"), r"throughput\.crc a command always carries CRC-8"),
    (
        "tp-layer",
        _set(("throughput", "layer"), 4),
        r"s\.toml: throughput\.layer must be a layer of the well \(1\.\.3\)",
    ),
    (
        "tp-reach",
        _set(("throughput", "swings"), [5.0]),
        r"throughput\.high: the flows \[1\.0, 1\.5, 8\.0\] m3/h need .* not reachable",
    ),
    (
        "code-past-end",
        _set(("duration_s",), 1100.0),
        r"s\.toml: layer 1, wave code at 800 s lasts until 1160 s \(45 bits of 8 s\): it must end inside the run",
    ),
    (
        "code-then-change",
        _set((*L1[:-1], 1, "t_s"), 700.0),
        r"setpoints\[1\]\.changes\[2\]\.t_s must not be before the end of the wave code changes\[1\] \(400 to 760 s\)",
    ),
    (
        "slots-different",
        _set((*L3, "Ts_s"), 7.0),
        r"layer 1, wave code at 400 s \(to 760 s\) overlaps layer 3, wave code at 400 s \(to 715 s\): with "
        r"decoder\.separation = \"slots\"",
    ),
    (
        "cancellation-same",
        lambda d: (_set(("decoder", "separation"), "cancellation")(d), _set((*L3, "t_s"), 410.0)(d)),
        r"layer 1, wave code at 400 s overlaps layer 3, wave code at 410 s .* cannot tell them apart",
    ),
    (
        "half-duplex",
        _set((*GV, "t_s"), 300.0),
        r"ground valve, wave code at 300 s \(to 480 s\) overlaps .* half duplex",
    ),
    (
        "cancel-out",
        lambda d: _set(("wavecode", 0, "high"), 2.7)(d),
        r"layers 1\+3, wave code at 800 s: the codes of layers \[1, 3\] cancel in the whole-well flow",
    ),
    (
        "swing-limit",
        _set((*L3, "high"), 7.5),
        r"layer 3, wave code at 400 s \(layer flow, m3/h\): the code swings 4\.5 \(low 3, high 7\.5\) but the "
        r"wave-code limit amplitude at the operating point is 4\.19",
    ),
    (
        "level-unreachable",
        _set((*L3, "high"), 5.5),
        r"layers 1\+3, wave code at 400 s \(high chip\): the flows \[2\.0, 1\.5, 5\.5\] m3/h need a post-valve "
        r"pressure above layer 3's pressure",
    ),
    ("top-key", _set(("wavecodes",), {}), r"s\.toml: unknown key\(s\) \['wavecodes'\]"),
]


@pytest.mark.parametrize(("mutate", "match"), [pytest.param(m, r, id=i) for i, m, r in BAD])
def test_bad_scenario(mutate, match):
    data = _raw()
    mutate(data)
    with pytest.raises(ScenarioError, match=match):
        _build(data)


def test_the_bad_table_has_distinct_cases():
    assert len({i for i, _, _ in BAD}) == len(BAD)
    assert len({r for _, _, r in BAD}) == len(BAD)


def test_a_replace_is_checked_like_the_file(sc):
    too_deep = WaveCode.from_command(2, 1500, 180.0, 4.0, code="nrz", low=0.1, high=1.0)
    with pytest.raises(ScenarioError, match=r"s\.toml: ground valve, wave code at 180 s .* limit amplitude"):
        sc.replace(ground_valve_changes=(too_deep,))
    with pytest.raises(ScenarioError, match=r"s\.toml: wellhead must be a WellheadSensors"):
        sc.replace(wellhead={"te_s": 1.0})


# ---------------------------------------------------------------------------------------------------
# --message: the first frame's payload, and everything after it moved
# ---------------------------------------------------------------------------------------------------
def test_a_message_rides_the_first_upload_in_frames_of_three_bytes_and_moves_what_follows(sc):
    plan = send_message(sc, "Hello, well 7!")  # 14 bytes: 5 frames, the last padded with one NUL
    new = plan.scenario
    assert plan.chunks == (b"Hel", b"lo,", b" we", b"ll ", b"7!\0")
    for layer, (lo, hi) in ((1, (1.0, 2.0)), (3, (3.0, 3.7))):
        codes = [c for c in new.setpoints[layer - 1].changes if isinstance(c, WaveCode)][:5]
        assert [c.frame.payload for c in codes] == list(plan.chunks)
        assert all(c.frame.format == COMMAND_FORMAT and c.Ts_s == 8.0 and c.levels(0.0) == (lo, hi) for c in codes)
        # one after another, a slot guard (max(2 Ts, 30 s) = 30 s) apart, from the old frame's start
        assert [c.t_s for c in codes] == [400.0 + k * (45 * 8.0 + 30.0) for k in range(5)]
    assert plan.starts == tuple(400.0 + k * 390.0 for k in range(5))
    # the download is left as it was; what came after the old frame (760 s) moves by the difference
    assert new.ground_valve_changes == sc.ground_valve_changes
    delta = (400.0 + 4 * 390.0 + 360.0) - 760.0
    assert [c.t_s for c in new.setpoints[0].changes][5:] == [760.0 + delta, 800.0 + delta]
    assert new.duration_s == 1200.0 + delta
    # the demonstration frame (layers in opposite directions) keeps its payload and is not a message frame
    trs = transmissions(new)
    assert [tr.demonstration for tr in trs] == [False] * 6 + [True]
    assert trs[-1].code.frame.payload == b"ok"


def test_a_message_s_bytes_go_in_frames_whole_even_across_a_character():
    from cosim.wavecode.link import message_chunks

    chunks = message_chunks("Grüße")  # 7 bytes of UTF-8: a two-byte character split across the first frames
    assert chunks == (b"Gr\xc3", b"\xbc\xc3\x9f", b"e\0\0")
    assert b"".join(chunks).rstrip(b"\0").decode("utf-8") == "Grüße"


def test_a_message_down_rides_the_ground_valve(sc):
    plan = send_message(sc, "A", direction="down")
    [code] = [c for c in plan.scenario.ground_valve_changes if isinstance(c, WaveCode)]
    assert code.frame.payload == b"A\0\0" and (code.t_s, code.Ts_s, code.levels(1.0)) == (180.0, 4.0, (0.8, 1.0))
    assert plan.scenario.setpoints == sc.setpoints and plan.scenario.duration_s == sc.duration_s  # no longer


@pytest.mark.parametrize(
    ("message", "direction", "match"),
    [
        ("", "up", r"message must be a non-empty text, got ''"),
        ("a\0b", "up", r"message must not hold a NUL character"),
        ("\ud800", "up", r"message must be text that can be sent as UTF-8"),
        ("a", "sideways", r"direction must be one of \['up', 'down'\], got 'sideways'"),
    ],
)
def test_bad_messages(sc, message, direction, match):
    with pytest.raises(WavecodeError, match=match):
        send_message(sc, message, direction)


def test_a_message_needs_a_frame_to_ride(sc):
    only_demo = sc.replace(setpoints=(sc.setpoints[0].__class__(1.0, ()), *sc.setpoints[1:]))
    only_demo = only_demo.replace(setpoints=tuple(s.__class__(s.initial, ()) for s in sc.setpoints))
    with pytest.raises(WavecodeError, match=r"has no upload frame meant to be decoded"):
        send_message(only_demo.replace(ground_valve_changes=()), "x")
    with pytest.raises(WavecodeError, match=r"has no download \(a ground-valve code\)"):
        send_message(sc.replace(ground_valve_changes=()), "x", direction="down")


def test_with_message_refuses_to_cut_a_square_wave(sc):
    data = copy.deepcopy(_raw())
    data["setpoints"][1]["changes"] = [
        {"type": "square", "t_s": 300.0, "end_s": 790.0, "period_s": 20.0, "low": 1.4, "high": 1.6}
    ]
    s = _build(data)
    with pytest.raises(WavecodeError, match=r"the square wave of layer 2 from 300 to 790 s runs across the end"):
        with_message(s, "a much longer message")


def test_a_schedule_with_a_code_is_still_a_schedule():
    code = WaveCode.from_message("A", 10.0, 5.0, low=1.0, high=2.0)
    s = SetpointSchedule(1.5, (code,))
    assert s.value(9.0) == 1.5 and s.value(code.end_s) == 1.5


def test_the_scenario_docstring_s_wave_code_tables_parse():
    """The wave-code part of cosim.scenario's docstring is a valid scenario part giving what it says."""
    from cosim import scenario

    doc = scenario.__doc__
    block = textwrap.dedent(doc[doc.index("    [[wavecode]]") : doc.index("    [[disturbances]]")])
    head = 'well = "paper_3layer"\nte_s = 1.0\nduration_s = 900.0\n' + "[[setpoints]]\ninitial = 2.0\n" * 3
    s = _build(tomllib.loads(head + block))
    assert [(c.link, c.layer, c.code.t_s, c.code.Ts_s) for c in s.wave_codes] == [
        ("downlink", None, 100.0, 4.0),
        ("uplink", 3, 400.0, 10.0),
    ]
    assert s.wellhead.noise_std_P0 == 0.005 and s.downhole.noise_std_P == 0.005
    assert s.throughput.Ts_s == (30.0, 20.0, 12.0, 8.0) and s.decoder == DecoderConfig()
