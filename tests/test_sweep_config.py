"""Sweep files: values of each run from the seed and its index, changes applied to the scenario, bad files."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from cosim.scenario import load_scenario
from cosim.sweep_config import SweepError, find_sweep, load_sweep, shipped_sweeps

TINY_SCENARIO = """
name = "tiny"
well = "paper_3layer"
te_s = 1.0
duration_s = 60.0
seed = 3

[initial]
openings = [0.0, 0.0, 0.0]

[[setpoints]]
initial = 2.0
changes = [{ type = "step", t_s = 30.0, value = 1.0 }]

[[setpoints]]
initial = 1.5

[[setpoints]]
initial = 3.0

[anomalies]
noise_std = 0.02

[controllers.fusion]
weights = [0.6, 0.6, 0.3]
"""


def write_sweep(tmp_path, body: str, name: str = "s.toml"):
    (tmp_path / "tiny.toml").write_text(TINY_SCENARIO, encoding="utf-8")
    path = tmp_path / name
    path.write_text(textwrap.dedent(body), encoding="utf-8")
    return path


MIXED = """
    scenario = "tiny.toml"
    seed = 11
    controllers = ["pid", "fusion"]

    [[vary]]
    key = "mismatch.gain[2]"
    distribution = "lognormal"
    median = 1.1
    sigma = 0.2

    [[vary]]
    key = "anomalies.jitter_s"
    grid = [0.0, 0.2]

    [[vary]]
    key = "setpoints[3].initial"
    distribution = "uniform"
    low = 2.5
    high = 3.5

    [[vary]]
    key = "anomalies.noise_std"
    grid = [0.0, 0.01, 0.03]
"""


def test_values_are_the_draws_of_the_run_s_own_seed_sequence_and_its_grid_point(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, MIXED))
    assert sw.grid_size == 6 and sw.runs == 6  # runs default: the grid
    jitters, noises = [0.0, 0.2], [0.0, 0.01, 0.03]
    for i in (0, 1, 5, 6, 13, 1000):
        # by hand: one generator per run from (seed, (i, 0)), draws in the file's order
        rng = np.random.default_rng(np.random.SeedSequence(11, spawn_key=(i, 0)))
        gain = 1.1 * math.exp(0.2 * rng.standard_normal())
        sp = rng.uniform(2.5, 3.5)
        j, k = divmod(i % 6, 3)  # the first grid varies slowest (repeat = 1)
        assert sw.values(i) == {
            "mismatch.gain[2]": gain,
            "anomalies.jitter_s": jitters[j],
            "setpoints[3].initial": sp,
            "anomalies.noise_std": noises[k],
        }
        seed = int(np.random.SeedSequence(11, spawn_key=(i, 1)).generate_state(1, np.uint32)[0])
        assert sw.scenario_seed_of(i) == seed


def test_repeat_runs_each_grid_point_several_times_in_a_row(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, MIXED.replace("seed = 11", "seed = 11\n    repeat = 3")))
    assert sw.runs == 18
    noises = [0.0, 0.01, 0.03]
    for i in range(40):
        j, k = divmod((i // 3) % 6, 3)
        v = sw.values(i)
        assert (v["anomalies.jitter_s"], v["anomalies.noise_std"]) == ([0.0, 0.2][j], noises[k])
    assert len({sw.scenario_seed_of(i) for i in range(18)}) == 18


def test_a_run_s_scenario_is_the_base_with_its_values(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, MIXED))
    base = load_scenario(tmp_path / "tiny.toml")
    run = sw.run(4)
    v = run.values
    sc = run.scenario
    assert sc.mismatch.gain == (1.0, v["mismatch.gain[2]"], 1.0)  # the default 1 spread over the layers
    assert sc.anomalies.jitter_s == v["anomalies.jitter_s"]
    assert sc.anomalies.noise_std == (v["anomalies.noise_std"],) * 3  # one number: every layer
    assert sc.setpoints[2].initial == v["setpoints[3].initial"]
    assert sc.setpoints[0] == base.setpoints[0] and sc.duration_s == base.duration_s
    assert sc.seed == sw.scenario_seed_of(4) != base.seed
    # the same run of the same file: the same fingerprint; another run: another one
    assert load_sweep(tmp_path / "s.toml").run(4).fingerprint == run.fingerprint != sw.run(5).fingerprint


def test_fixed_changes_well_parameters_and_the_scenario_s_own_seed(tmp_path):
    sw = load_sweep(
        write_sweep(
            tmp_path,
            """
            scenario = "tiny.toml"
            scenario_seed = "scenario"
            runs = 3
            [set]
            duration_s = 40.0
            "controllers.fusion.weights" = [0.5, 0.5, 0.5]
            [metrics]
            settling_band = 0.05
            [[vary]]
            key = "well.b_MPa[2]"
            grid = [1.9, 2.0, 2.1]
            [[vary]]
            key = "wavecode_free_key_is_checked_by_the_scenario"
            grid = [1]
            """,
        )
    )
    with pytest.raises(SweepError, match=r"run 0.*unknown key\(s\) \['wavecode_free_key_is_checked_by_the_scenario'\]"):
        sw.run(0)
    sw = load_sweep(
        write_sweep(
            tmp_path,
            """
            scenario = "tiny.toml"
            scenario_seed = "scenario"
            runs = 3
            [set]
            duration_s = 40.0
            "controllers.fusion.weights" = [0.5, 0.5, 0.5]
            [metrics]
            settling_band = 0.05
            [[vary]]
            key = "well.b_MPa[2]"
            grid = [1.9, 2.0, 2.1]
            """,
        )
    )
    base = load_scenario(tmp_path / "tiny.toml")
    for i, b in enumerate([1.9, 2.0, 2.1]):
        sc = sw.run(i).scenario
        assert sc.seed == base.seed == 3
        assert sc.duration_s == 40.0
        assert sc.controller_config.fusion.weights == (0.5, 0.5, 0.5)
        assert sc.well.b_MPa == (base.well.b_MPa[0], b, base.well.b_MPa[2])
        assert sc.plant.b_MPa[1] == b  # the plant follows the well
        assert sw.metrics_spec(sc).settling_band == 0.05


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ("scenario = 'tiny.toml'\nbogus = 1\nother = 2", r"s\.toml: unknown key\(s\) \['bogus', 'other'\]"),
        ("seed = 1", r"s\.toml: missing key\(s\) \['scenario'\]"),
        ("scenario = 'nope'", r"s\.toml: scenario: .*'nope' is not a shipped scenario"),
        ("scenario = 'tiny.toml'\nseed = -1", r"s\.toml: seed must be an integer >= 0, got -1"),
        ("scenario = 'tiny.toml'\nruns = 0", r"s\.toml: runs must be an integer >= 1, got 0"),
        ("scenario = 'tiny.toml'\nrepeat = 0", r"s\.toml: repeat must be an integer >= 1, got 0"),
        ("scenario = 'tiny.toml'\nscenario_seed = 'x'", r"scenario_seed must be one of \['per-run', 'scenario'\]"),
        ("scenario = 'tiny.toml'\ncontrollers = ['pid', 'lqr']", r"controllers must be a non-empty list .*'lqr'"),
        ("scenario = 'tiny.toml'\n[metrics]\nband = 1", r"metrics: unknown key\(s\) \['band'\]"),
        ("scenario = 'tiny.toml'\n[metrics]\nsettling_band = -1", r"metrics: .*settling_band must be a positive"),
        ("scenario = 'tiny.toml'\n[set]\nduration_s = 10.5", r"with \[set\]: duration_s .*whole number"),
        ("scenario = 'tiny.toml'\n[[vary]]\ngrid = [1]", r"vary\[1\]: missing key\(s\) \['key'\]"),
        (
            "scenario = 'tiny.toml'\n[[vary]]\nkey = 'te_s'\ndistribution = 'uniform'\nlow = 1\nhigh = 2\nmean = 3",
            r"vary\[1\]: unknown key\(s\) \['mean'\]; expected \['distribution', 'grid', 'high', 'key', 'low'\]",
        ),
        (
            "scenario = 'tiny.toml'\n[[vary]]\nkey = 'te_s'\ndistribution = 'beta'",
            r"vary\[1\]\.distribution must be one of",
        ),
        (
            "scenario = 'tiny.toml'\n[[vary]]\nkey = 'te_s'\ndistribution = 'uniform'\nlow = 2\nhigh = 1",
            r"vary\[1\]: uniform needs low < high, got low = 2, high = 1",
        ),
        (
            "scenario = 'tiny.toml'\n[[vary]]\nkey = 'te_s'\ndistribution = 'normal'\nmean = 1\nstd = 0",
            r"vary\[1\]\.std must be > 0, got 0",
        ),
        (
            "scenario = 'tiny.toml'\n[[vary]]\nkey = 'te_s'\ndistribution = 'lognormal'\nmedian = 1",
            r"vary\[1\]: a lognormal distribution needs \['median', 'sigma'\]; missing \['sigma'\]",
        ),
        ("scenario = 'tiny.toml'\n[[vary]]\nkey = 'te_s'\ngrid = []", r"vary\[1\]\.grid must be a non-empty list"),
        ("scenario = 'tiny.toml'\n[[vary]]\nkey = 'te_s'", r"vary\[1\] \(te_s\): give exactly one of"),
        (
            "scenario = 'tiny.toml'\n[[vary]]\nkey = 'mismatch.gain[0]'\ngrid = [1]",
            r"vary\[1\]\.key .*name\[i\] \(i >= 1\)",
        ),
        (
            "scenario = 'tiny.toml'\n[[vary]]\nkey = 'seed'\ngrid = [1]",
            r"vary\[1\]\.key 'seed': the scenario seed is set",
        ),
        (
            "scenario = 'tiny.toml'\n[[vary]]\nkey = 'te_s'\ngrid = [1.0]\n[[vary]]\nkey = 'te_s'\ngrid = [2.0]",
            r"vary: key\(s\) \['te_s'\] varied more than once",
        ),
    ],
)
def test_bad_sweep_files_name_the_file_and_the_field(tmp_path, body, match):
    with pytest.raises(SweepError, match=match):
        load_sweep(write_sweep(tmp_path, body))


@pytest.mark.parametrize(
    ("vary", "match"),
    [
        (
            "key = 'anomalies.jitter_s'\ngrid = [0.6]",
            r"s\.toml: run 0 \(anomalies\.jitter_s = 0\.6\).*jitter_s must be",
        ),
        (
            "key = 'mismatch.gain[4]'\ngrid = [1.0]",
            r"run 0: mismatch\.gain\[4\]: gain has 3 element\(s\), no element 4",
        ),
        ("key = 'mismatch.gain[1]'\ngrid = [-1.0]", r"run 0 .*mismatch\.gain\[1\] must be > 0, got -1"),
        ("key = 'well.nope'\ngrid = [1.0]", r"run 0 .*well\.nope: the well has no parameter 'nope'"),
        ("key = 'well.b_MPa[2]'\ngrid = [-5.0]", r"run 0 .*well\.b_MPa\[2\]: .*b"),
        ("key = 'setpoints[7].initial'\ngrid = [1.0]", r"run 0: setpoints\[7\]\.initial: setpoints has 3 element"),
    ],
)
def test_a_run_with_an_invalid_value_is_refused_with_its_index_and_field(tmp_path, vary, match):
    sw = load_sweep(write_sweep(tmp_path, f"scenario = 'tiny.toml'\n[[vary]]\n{vary}\n"))
    with pytest.raises(SweepError, match=match):
        sw.run(0)


def test_missing_and_unreadable_sweep_files(tmp_path):
    with pytest.raises(SweepError, match=r"not a shipped sweep \(shipped: mismatch_robustness, sampling_robustness\)"):
        find_sweep(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("scenario = [", encoding="utf-8")
    with pytest.raises(SweepError, match=r"bad\.toml: not valid TOML"):
        load_sweep(bad)
    with pytest.raises(SweepError, match="it is a folder"):
        load_sweep(tmp_path)


def test_the_shipped_sweeps_parse_and_every_run_is_valid():
    assert set(shipped_sweeps()) == {"mismatch_robustness", "sampling_robustness"}
    mm = load_sweep("mismatch_robustness")
    assert mm.runs == 200 and mm.controllers == ("pid", "mpc", "cascade", "fusion")
    gains = np.array([[mm.run(i).scenario.mismatch.gain[j] for j in range(3)] for i in range(mm.runs)])
    assert np.all(gains > 0)
    # lognormal(0, 0.3) per layer: the median of log(gain) near 0 and its spread near 0.3 (200 draws)
    assert abs(np.median(np.log(gains))) < 0.08
    assert 0.25 < np.std(np.log(gains)) < 0.35
    sp = load_sweep("sampling_robustness")
    assert sp.grid_size == 36 and sp.runs == 72
    points = {
        (r.anomalies.jitter_s, r.anomalies.drop_probability, r.anomalies.noise_std)
        for r in (sp.run(i).scenario for i in range(sp.runs))
    }
    assert len(points) == 36
    assert sp.values(4) == sp.values(5) != sp.values(6)  # runs 2k and 2k + 1 share a grid point ...
    assert sp.scenario_seed_of(4) != sp.scenario_seed_of(5)  # ... not an anomaly seed
    assert {sp.values(i)["anomalies.jitter_s"] for i in range(18)} == {0.0}  # the jitter varies slowest
