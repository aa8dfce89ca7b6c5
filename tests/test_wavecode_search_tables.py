"""What the throughput search sends and how it counts, without running a plant: the configurations of a
scenario's frames, the worst-case payloads, the Clopper-Pearson bounds against their closed forms, the ladder and
summary tables of hand-made trials (monotone where they must be), the time of a group of layer data, and the
frame table's demonstration rows."""

from __future__ import annotations

import itertools
import math

import pandas as pd
import pytest

from cosim.scenario import load_scenario
from cosim.wavecode import WavecodeError
from cosim.wavecode.protocol import COMMAND_FORMAT, bytes_to_bits
from cosim.wavecode.report import format_frames, format_search
from cosim.wavecode.throughput import (
    WORST_CASE,
    ThroughputResult,
    TrialResult,
    clopper_pearson,
    configurations,
    group_delivery_time_s,
    ladder_table,
    summary_table,
    trial_codes,
    trial_scenario,
)


@pytest.fixture(scope="module")
def shipped():
    return load_scenario("paper_wavecode")


def test_the_search_covers_the_table_and_every_upload_frame_meant_to_be_decoded(shipped):
    table, down, frame = configurations(shipped)  # the 900 s frame (layers against each other) is not searched
    assert table.name == "[throughput] layer 3" and table.frame_Ts_s is None
    assert down.name == "ground valve at 180 s" and down.code == "manchester" and down.frame_Ts_s == 4.0
    assert [(s.layer, s.low, s.high) for s in down.senders] == [(None, 0.8, 1.0)] and down.Ts_s[-1] == 4.0
    assert [(s.layer, s.low, s.high, s.invert) for s in table.senders] == [(3, 3.0, 3.7, False)]
    assert frame.name == "layers 1+3 at 400 s" and frame.frame_Ts_s == 10.0
    assert [(s.layer, s.low, s.high, s.invert) for s in frame.senders] == [(1, 1.0, 2.0, False), (3, 3.0, 3.7, False)]
    assert frame.code == "nrz" and frame.payload_bytes == 0 and frame.setpoints == (1.0, 1.5, 3.0)
    assert 10.0 in frame.Ts_s and frame.Ts_s == tuple(sorted(frame.Ts_s, reverse=True))
    off = shipped.replace(
        throughput=shipped.throughput.__class__(**{**shipped.throughput.__dict__, "scenario_frames": False})
    )
    assert [c.name for c in configurations(off)] == ["[throughput] layer 3"]


def test_a_trial_of_a_frame_sends_the_same_payload_from_every_layer_of_it(shipped):
    down, frame = configurations(shipped)[1:]
    codes = trial_codes(shipped, 10.0, 5, config=frame)
    assert sorted(codes) == [1, 3] and codes[1].frame == codes[3].frame
    assert codes[1].frame.format == COMMAND_FORMAT and codes[1].levels(0) == (1.0, 2.0)
    sc = trial_scenario(shipped, 10.0, 5, config=frame, pattern="zeros")
    assert [len(s.changes) for s in sc.setpoints] == [1, 0, 1]
    assert sc.setpoints[0].changes[0].frame.payload == b"\0\0\0" and sc.ground_valve_changes == ()
    # a download's trial pulses the ground valve and holds every layer
    sc = trial_scenario(shipped, 4.0, 5, config=down, pattern="ones")
    [gv] = sc.ground_valve_changes
    assert gv.frame.payload == b"\xff\xff\xff" and gv.levels(1.0) == (0.8, 1.0) and gv.protocol.code == "manchester"
    assert all(s.changes == () for s in sc.setpoints)


@pytest.mark.parametrize(
    ("pattern", "payload"),
    [
        ("zeros", b"\x00\x00\x00"),
        ("ones", b"\xff\xff\xff"),
        ("alternating", b"\xaa\xaa\xaa"),
        ("alternating_inverse", b"\x55\x55\x55"),
        ("run_zeros_ones", b"\x00\x0f\xff"),
        ("run_ones_zeros", b"\xff\xf0\x00"),
    ],
)
def test_the_worst_case_payloads(shipped, pattern, payload):
    code = trial_codes(shipped, 8.0, 1, pattern=pattern)[3]
    assert code.frame.payload == payload
    assert len(bytes_to_bits(payload)) == 24


def test_a_bad_pattern_is_refused(shipped):
    with pytest.raises(WavecodeError, match=r"pattern must be None \(a random payload\) or one of .*got 'stripes'"):
        trial_codes(shipped, 8.0, 1, pattern="stripes")
    assert set(WORST_CASE) == {
        "zeros",
        "ones",
        "alternating",
        "alternating_inverse",
        "run_zeros_ones",
        "run_ones_zeros",
    }


@pytest.mark.slow
def test_clopper_pearson_against_scipy_s_binomial_test():
    from scipy.stats import binomtest

    for n in (1, 4, 16, 50):
        for k in range(n + 1):
            ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
            assert clopper_pearson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9), (k, n)


def test_clopper_pearson_against_its_closed_forms():
    # no event in n: [0, 1 - (alpha/2)^(1/n)]; n events in n: [(alpha/2)^(1/n), 1]
    for n in (1, 10, 16, 100):
        lo, hi = clopper_pearson(0, n)
        assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / n), rel=1e-9)
        lo, hi = clopper_pearson(n, n)
        assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / n), rel=1e-9)
    # monotone: more failures in the same frames raise both bounds; more frames with none lower the upper one
    his = [clopper_pearson(k, 16)[1] for k in range(17)]
    assert all(a < b for a, b in itertools.pairwise(his) if b < 1.0)
    assert clopper_pearson(0, 16)[1] < clopper_pearson(0, 10)[1]
    with pytest.raises(WavecodeError, match=r"need 0 <= k <= n and n >= 1, got k = 3, n = 2"):
        clopper_pearson(3, 2)


def _trial(ts: float, seed: int, ok: bool, errors: int, payload: str = "random", config: str = "f") -> TrialResult:
    return TrialResult(
        "mpc", ts, 1.7, seed, "ok" if ok else "crc_mismatch", ok, errors, 32, errors / 32, 20.0,
        45 * ts + 5.0, 24 * 60 / (45 * ts + 5.0) if ok else 0.0, 0.2, 0.3, 1.0, config, payload,
    )  # fmt: skip


def _ladder_result() -> ThroughputResult:
    # 3 random and 1 worst-case frame per rung; failures grow as the bits shorten
    pattern = {20.0: [0, 0, 0, 0], 12.0: [0, 0, 0, 0], 10.0: [0, 1, 0, 0], 8.0: [2, 1, 0, 3]}
    trials = tuple(
        _trial(ts, k, e == 0, e, "zeros" if k == 3 else "random")
        for ts, errs in pattern.items()
        for k, e in enumerate(errs)
    )
    return ThroughputResult("hand", ("mpc",), trials, (), 3, None, ())


def test_the_ladder_counts_frames_bits_and_bounds():
    lad = ladder_table(_ladder_result()).set_index("Ts_s")
    assert list(lad["frames"]) == [4] * 4 and list(lad["frames_ok"]) == [4, 4, 3, 1]
    assert lad.loc[8.0, "worst_case"] == 1 and lad.loc[8.0, "worst_case_ok"] == 0
    assert lad.loc[8.0, "ber"] == pytest.approx(6 / 128) and lad.loc[20.0, "ber"] == 0.0
    assert lad.loc[10.0, "fer"] == 0.25
    assert list(lad["fer_low95"]) == pytest.approx([clopper_pearson(k, 4)[0] for k in (0, 0, 1, 3)])
    assert list(lad["fer_high95"]) == pytest.approx([clopper_pearson(k, 4)[1] for k in (0, 0, 1, 3)])
    # the waterfall goes the way it must on this ladder: shorter bits, no fewer errors
    by = lad.sort_index()
    assert by["ber"].is_monotonic_decreasing and by["fer"].is_monotonic_decreasing
    assert by["fer_high95"].is_monotonic_decreasing


def test_the_summary_and_the_time_of_a_group_of_layer_data():
    res = _ladder_result()
    res = ThroughputResult(res.scenario, res.controllers, res.trials, (), 3, None, ())
    row = summary_table(res).iloc[0]
    assert row["Ts_min_s"] == 12.0 and row["frames_at_Ts_min"] == 4
    assert row["fer_high95_at_Ts_min"] == pytest.approx(1 - 0.025 ** (1 / 4))
    assert not row["vouched"] and math.isnan(row["frame_Ts_s"])  # not a scenario's frame
    # 12 bytes in 4 frames of 45 bits: 3 (45 Ts + max(2 Ts, 30)) + the last frame's measured time
    assert row["group_time_h"] == pytest.approx((3 * (45 * 12 + 30) + 45 * 12 + 5.0) / 3600)
    assert group_delivery_time_s(8.0, 361.0) == pytest.approx(3 * 390 + 361)
    assert group_delivery_time_s(20.0, 905.0) == pytest.approx(3 * (900 + 40) + 905)
    assert math.isnan(group_delivery_time_s(math.nan, 1.0))
    text = format_search(summary_table(res), 3, 1, None)
    assert "mpc" in text and "12" in text and "2.5 h" in text


def _frame_row(purpose: str, ok: bool) -> dict:
    return {
        "controller": "mpc", "frame": "layers 1+3 at 900 s", "signal": "Q", "decoded": "x", "ser": 0.2,
        "purpose": purpose, "frame_ok": ok, "verdict": "weak_signal", "bits_per_min": 0.0,
        "transmission_time_s": 358.0, "valve_travel_per_bit": 0.1, "link": "uplink", "nrmse": 0.4,
        "nrmse_signal": 0.3, "Q_range": 0.22,
    }  # fmt: skip


def test_a_demonstration_frame_is_no_decoding_failure_in_the_table():
    text = format_frames(pd.DataFrame([_frame_row("demonstration", False), _frame_row("message", False)]))
    demo, failed = text.splitlines()[2:]
    assert "demo (not read)" in demo and "no:" not in demo and demo.rstrip().endswith("0.220")
    assert "no: weak_signal" in failed


@pytest.mark.slow
def test_the_waterfall_plot_of_two_searches(tmp_path):
    from cosim.wavecode.plots import plot_waterfall

    lad = ladder_table(_ladder_result())
    path = plot_waterfall({"nominal": lad, "mismatch": lad.assign(ber=lad["ber"] * 2)}, tmp_path / "w.png", "f")
    assert path.stat().st_size > 10_000 and path.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(WavecodeError, match=r"ladders\['nominal'\] has no configuration 'other'"):
        plot_waterfall({"nominal": lad}, tmp_path / "x.png", "other")
    with pytest.raises(WavecodeError, match=r"ladders\['bad'\] has no column 'fer'"):
        plot_waterfall({"bad": lad.drop(columns="fer")}, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()
