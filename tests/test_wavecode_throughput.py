"""The throughput search: one trial is a plain function of (scenario, controller, Ts, seed); a search on a
coarse ladder gives the same trials whatever the worker count; the figures follow from the trials."""

from __future__ import annotations

import tomllib

import numpy as np
import pandas as pd
import pytest

from cosim.scenario import find_scenario, scenario_from_dict
from cosim.wavecode import WavecodeError, command_frame
from cosim.wavecode.limits import steady_openings
from cosim.wavecode.throughput import (
    ThroughputResult,
    TrialResult,
    ladder_table,
    run_trial,
    search,
    summary_table,
    trial_code,
    trial_scenario,
)

SCENARIO_DIR = find_scenario("paper_flow_control").parent

COARSE = """
name = "coarse"
well = "paper_3layer"
te_s = 1.0
duration_s = 100.0
seed = 40

[[setpoints]]
initial = 1.0
[[setpoints]]
initial = 1.5
[[setpoints]]
initial = 3.0

[wellhead]
noise_std = { Q = 0.03, P0 = 0.005 }

[throughput]
layer = 3
low = 3.0
high = 3.7
code = "nrz"
preamble = "barker7"
payload_bytes = 1
Ts_s = [5.0, 14.0]
frames = 2
t_s = 10.0
amplitude_Ts_s = 14.0
swings = [0.7, 0.05]
worst_case = false

[controllers]
run = ["pid"]
"""


@pytest.fixture(scope="module")
def coarse():
    return scenario_from_dict(tomllib.loads(COARSE), "coarse.toml", base_dir=SCENARIO_DIR)


def test_a_trial_scenario_holds_everything_but_its_frame(coarse, well):
    sc = trial_scenario(coarse, 14.0, 41)
    [site] = sc.wave_codes
    assert site.layer == 3 and site.code.Ts_s == 14.0 and site.code.levels(3.0) == (3.0, 3.7)
    assert site.code.frame.n_bits == 7 + 8 + 8 + 8
    assert sc.seed == 41 and sc.disturbances == () and sc.ground_valve_changes == ()
    assert sc.duration_s == 10.0 + 31 * 14.0 + 30.0  # the slot guard: max(2 Ts, 30 s) after the last chip
    # the plant starts at rest at the openings that give the set-points
    st = steady_openings(well, [1.0, 1.5, 3.0], 1.0)
    assert np.allclose(sc.initial_openings, st.beta)
    # the message comes from the seed: the same seed, the same frame, for every bit period and controller
    assert trial_code(coarse, 5.0, 41).frame == trial_code(coarse, 14.0, 41).frame
    assert trial_code(coarse, 14.0, 41).frame != trial_code(coarse, 14.0, 42).frame
    # a swing moves the high level only
    assert trial_code(coarse, 14.0, 41, swing=0.2).levels(3.0) == pytest.approx((3.0, 3.2))


def test_commands_when_no_payload_size_is_given(coarse):
    import dataclasses

    cmd = coarse.replace(throughput=dataclasses.replace(coarse.throughput, payload_bytes=0, preamble="barker13"))
    code = trial_code(cmd, 10.0, 3)
    a, v = code.frame.payload[0], int.from_bytes(code.frame.payload[1:], "big")
    assert code.frame == command_frame(a, v)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0.0, 1), r"Ts_s must be a finite number > 0 s, got 0\.0"),
        ((10.0, -1), r"seed must be an integer >= 0, got -1"),
        ((10.0, 1, 0.0), r"swing must be a finite number > 0 m3/h or None, got 0\.0"),
    ],
)
def test_bad_trial_arguments(coarse, args, match):
    with pytest.raises(WavecodeError, match=match):
        trial_code(coarse, *args)


def test_a_scenario_without_a_throughput_table_is_refused(coarse):
    with pytest.raises(WavecodeError, match=r"coarse\.toml: the scenario has no \[throughput\] table"):
        search(coarse.replace(throughput=None))
    with pytest.raises(WavecodeError, match=r"workers must be an integer >= 1, got 0"):
        search(coarse, workers=0)


@pytest.fixture(scope="module")
def searched(coarse):
    return search(coarse, ["pid"], workers=1)


def test_the_search_is_deterministic_whatever_the_worker_count(coarse, searched):
    parallel = search(coarse, ["pid"], workers=2)
    pd.testing.assert_frame_equal(searched.trials_frame(), parallel.trials_frame())
    # and one trial is the plain function of (scenario, controller, Ts, seed) the search ran
    t = run_trial(coarse, "pid", 14.0, 41)
    assert t in searched.trials


def test_the_coarse_ladder(searched):
    """At 14 s bits PID frames decode; at 5 s (less than the 7 s stem lag) they do not; a 0.05 m3/h swing is
    too small against 0.03 m3/h of flowmeter noise."""
    df = searched.trials_frame()
    assert list(df["seed"]) == [40, 41] * 4  # 2 bit periods and 2 swings
    by = ladder_table(searched).set_index("Ts_s")
    assert by.loc[14.0, "frames_ok"] == 2 and by.loc[14.0, "ser"] == 0.0
    assert by.loc[5.0, "frames_ok"] == 0 and by.loc[5.0, "ser"] > 0.05
    row = summary_table(searched).iloc[0]
    assert row["Ts_min_s"] == 14.0 and row["line_rate_bits_per_min"] == pytest.approx(60 / 14)
    # payload bits per minute: 8 bits over the transmission time of each decoded frame
    ok = df[(df["search"] == "Ts") & (df["Ts_s"] == 14.0)]
    assert row["bits_per_min"] == pytest.approx((8 * 60 / ok["transmission_time_s"]).mean())
    assert row["swing_min_m3h"] == 0.7


def _result(pattern: dict[float, list[bool]]) -> ThroughputResult:
    trials = tuple(
        TrialResult("pid", ts, 0.7, k, "ok" if ok else "crc_mismatch", ok, 0 if ok else 1, 20, 0.0 if ok else 0.05,
                    20.0, 100.0, 4.8 if ok else 0.0, 0.1, 0.3, 1.0)
        for ts, oks in pattern.items()
        for k, ok in enumerate(oks)
    )  # fmt: skip
    return ThroughputResult("hand", ("pid",), trials, (), 2, None)


def test_the_shortest_reliable_bit_period_needs_every_longer_one_to_decode():
    # 12 s decodes all, 10 s loses one, 8 s decodes all again: 12 s is the shortest a user can rely on
    res = _result({20.0: [True, True], 12.0: [True, True], 10.0: [True, False], 8.0: [True, True]})
    row = summary_table(res).iloc[0]
    assert row["Ts_min_s"] == 12.0 and row["frames_ok"] == 7 and row["frames"] == 8
    # the symbol error rate of a rung counts the bits of all its frames
    assert ladder_table(res).set_index("Ts_s").loc[10.0, "ser"] == pytest.approx(1 / 40)
    none = summary_table(_result({20.0: [False, True]})).iloc[0]
    assert np.isnan(none["Ts_min_s"]) and none["bits_per_min"] == 0.0


@pytest.mark.slow
def test_the_waterfall_falls_with_the_bit_period(coarse):
    """Longer bits are easier for the closed loop: on a ladder from below the stem's 7 s lag to twice it, the
    bit error rate and the frame error rate do not rise with the bit period (PID, 2 random and 6 worst-case
    payloads per rung)."""
    import dataclasses

    tp = dataclasses.replace(coarse.throughput, Ts_s=(14.0, 9.0, 5.0), worst_case=True, amplitude_Ts_s=None, swings=())
    res = search(coarse.replace(throughput=tp), ["pid"], amplitude=False)
    lad = ladder_table(res).sort_values("Ts_s")
    assert list(lad["frames"]) == [8, 8, 8]
    assert lad["ber"].is_monotonic_decreasing and lad["fer"].is_monotonic_decreasing, lad
    assert lad["ber"].iloc[0] > lad["ber"].iloc[-1] == 0.0
