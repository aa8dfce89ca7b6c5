"""Running sweeps: the same summary on every executor and worker count, restarts, interrupts, the FMU plant."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pandas as pd
import pytest
from test_sweep_config import TINY_SCENARIO

from cosim.cli import main
from cosim.design import fusion_weights
from cosim.master import run_scenario
from cosim.metrics import table3
from cosim.sweep import (
    RunTask,
    _ReusedFmuPlant,
    execute_run,
    read_run_meta,
    run_file,
    run_sweep,
    spread_table,
    summary_table,
)
from cosim.sweep_config import SweepError, load_sweep

SWEEP = """
    scenario = "tiny.toml"
    seed = 11
    runs = 5
    controllers = ["pid", "mpc", "fusion"]

    [[vary]]
    key = "mismatch.gain[2]"
    distribution = "uniform"
    low = 0.8
    high = 1.25

    [[vary]]
    key = "anomalies.jitter_s"
    grid = [0.0, 0.2]

    [[vary]]
    key = "controllers.fusion.weights[1]"
    distribution = "choice"
    values = [0.3, 0.6, 0.9]
"""


def _write(folder, body=SWEEP, scenario=TINY_SCENARIO):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tiny.toml").write_text(scenario, encoding="utf-8")
    (folder / "s.toml").write_text(textwrap.dedent(body), encoding="utf-8")
    return folder / "s.toml"


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("sweep"))


@pytest.fixture(scope="module")
def reference(sweep_file, tmp_path_factory):
    """The sweep on a local pool of 1 worker: (output folder, summary CSV bytes)."""
    out = tmp_path_factory.mktemp("ref")
    state = run_sweep(load_sweep(sweep_file), out, workers=1, plots=False)
    assert state.finished and state.new == 5
    return out, (out / "summary.csv").read_bytes()


def _not_timed(df):
    """The columns of a results table that are not wall-clock figures (the MPC's solve time, µs)."""
    return [c for c in df.columns if not str(c).endswith("_us")]


def _task(sw, i, fmu_digest=None):
    r = sw.run(i)
    return RunTask(i, r.scenario, sw.controllers, sw.metrics_spec(r.scenario), r.values, r.fingerprint, fmu_digest)


def test_a_run_in_a_worker_is_the_master_s_run(sweep_file):
    """execute_run against the plain master (run_scenario, fresh plants) and Table 3 of its tables."""
    sw = load_sweep(sweep_file)
    for i in (0, 3):
        out = execute_run(_task(sw, i))
        sc = sw.run(i).scenario
        results = run_scenario(sc, list(sw.controllers))
        expected = table3({r.controller: r.table for r in results}, sw.metrics_spec(sc))
        for kind in sw.controllers:
            got = out.meta["metrics"][kind]
            want = expected.loc[kind].to_dict()
            assert got.keys() == want.keys()
            assert all(got[k] == want[k] or (np.isnan(got[k]) and np.isnan(want[k])) for k in got), kind
        table = pd.read_parquet(__import__("io").BytesIO(out.parquet))
        assert list(table["controller"].unique()) == list(sw.controllers)
        assert not [c for c in table.columns if str(c).endswith("_us")]  # no wall-clock column
        for r in results:
            mine = table[table["controller"] == r.controller].drop(columns="controller").reset_index(drop=True)
            cols = _not_timed(r.table)
            pd.testing.assert_frame_equal(mine[cols], r.table[cols], check_exact=True)
        assert out.meta["weights"] == [sw.values(i)["controllers.fusion.weights[1]"], 0.6, 0.3]


def test_summary_rows_are_the_run_files_and_the_spread_their_percentiles(reference, sweep_file):
    out, _ = reference
    sw = load_sweep(sweep_file)
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary["run"]) == list(range(5))
    assert summary.columns[:5].tolist() == ["run", "scenario_seed", *[p.key for p in sw.parameters]]
    for i in range(5):
        meta = read_run_meta(run_file(out, i))
        assert meta["index"] == i and meta["values"] == sw.values(i)
        assert summary.loc[i, "fusion.IAE"] == meta["metrics"]["fusion"]["IAE"]
        assert summary.loc[i, "anomalies.jitter_s"] == [0.0, 0.2][i % 2]
    pd.testing.assert_frame_equal(pd.read_parquet(out / "summary.parquet"), summary, check_dtype=False)
    sp = spread_table(summary, sw.controllers)
    row = sp[(sp["controller"] == "pid") & (sp["metric"] == "IAE")].iloc[0]
    v = np.sort(summary["pid.IAE"].to_numpy())
    assert row["median"] == v[2] and row["min"] == v[0] and row["max"] == v[4]
    assert row["p10"] == pytest.approx(v[0] + 0.4 * (v[1] - v[0]), rel=1e-12)  # linear interpolation, 5 values


@pytest.mark.slow
def test_two_workers_and_a_local_cluster_give_the_same_summary(reference, sweep_file, tmp_path):
    pytest.importorskip("distributed")
    _, ref = reference
    sw = load_sweep(sweep_file)
    run_sweep(sw, tmp_path / "pool2", workers=2, plots=False)
    assert (tmp_path / "pool2" / "summary.csv").read_bytes() == ref
    run_sweep(sw, tmp_path / "dask", workers=2, dask="local", plots=False)
    assert (tmp_path / "dask" / "summary.csv").read_bytes() == ref
    for i in range(5):  # and every run's file, whichever worker wrote it
        assert run_file(tmp_path / "dask", i).read_bytes() == run_file(reference[0], i).read_bytes()
        assert run_file(tmp_path / "pool2", i).read_bytes() == run_file(reference[0], i).read_bytes()
    a = pd.read_parquet(tmp_path / "dask" / "summary.parquet")
    b = pd.read_parquet(tmp_path / "pool2" / "summary.parquet")
    pd.testing.assert_frame_equal(a, b, check_exact=True)


@pytest.mark.slow
def test_a_running_scheduler_with_two_threads_per_worker_gives_the_same_summary(reference, sweep_file, tmp_path):
    """--dask tcp://HOST:PORT: a scheduler started elsewhere (here: a LocalCluster of one process, two threads)."""
    distributed = pytest.importorskip("distributed")
    _, ref = reference
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=":0") as c:
        assert c.scheduler_address.startswith("tcp://")
        run_sweep(load_sweep(sweep_file), tmp_path / "tcp", dask=c.scheduler_address, plots=False)
    assert (tmp_path / "tcp" / "summary.csv").read_bytes() == ref


@pytest.mark.slow
def test_a_restart_skips_finished_runs_and_redoes_broken_ones(reference, sweep_file, tmp_path):
    out_ref, ref = reference
    sw = load_sweep(sweep_file)
    out = tmp_path / "out"
    first = run_sweep(sw, out, runs=3, workers=1, plots=False)  # stopped after 3 runs
    assert first.new == 3
    stamps = {i: run_file(out, i).stat().st_mtime_ns for i in range(3)}
    # what a killed writer leaves: a temporary of run 3, and (a file written by something else) a broken run 1
    stale = run_file(out, 3).parent / ".run_00003.parquet.abcd1234.tmp"
    stale.write_bytes(b"partial")
    run_file(out, 1).write_bytes(b"PAR1 truncated")
    second = run_sweep(sw, out, workers=2, plots=False)
    assert (second.skipped, second.new) == (2, 3)  # runs 0 and 2 kept; 1 (broken), 3 and 4 run
    assert run_file(out, 0).stat().st_mtime_ns == stamps[0] and run_file(out, 2).stat().st_mtime_ns == stamps[2]
    assert not stale.exists()
    assert (out / "summary.csv").read_bytes() == ref
    # the summary is rebuilt from the run files alone
    third = run_sweep(sw, out, workers=1, plots=False)
    assert (third.skipped, third.new) == (5, 0) and (out / "summary.csv").read_bytes() == ref
    assert read_run_meta(run_file(out_ref, 4))["fingerprint"] == read_run_meta(run_file(out, 4))["fingerprint"]


def test_a_folder_of_another_sweep_is_refused(reference, sweep_file, tmp_path):
    out, _ = reference
    other = _write(tmp_path / "other", SWEEP.replace("seed = 11", "seed = 12"))
    with pytest.raises(SweepError, match=r"run_00000\.parquet is run 0 of another sweep .*give another --out"):
        run_sweep(load_sweep(other), out, workers=1, plots=False)


def test_optimal_weights_are_computed_once_per_design_and_match_the_master(tmp_path):
    scenario = TINY_SCENARIO.replace("weights = [0.6, 0.6, 0.3]", 'weights = "optimal"')
    sw = load_sweep(
        _write(
            tmp_path,
            SWEEP.replace('    key = "controllers.fusion.weights[1]"', '    key = "te_s"').replace(
                "values = [0.3, 0.6, 0.9]", "values = [1.0]"
            ),
            scenario,
        )
    )
    expected = fusion_weights(sw.run(0).scenario).weights
    for i in (0, 1):  # the plant differs (mismatch), the design does not: the same weights
        assert execute_run(_task(sw, i)).meta["weights"] == list(expected)


@pytest.mark.slow
def test_cli_sweep_runs_and_continues(reference, sweep_file, tmp_path, capsys):
    _, ref = reference
    out = tmp_path / "cli"
    assert main(["sweep", str(sweep_file), "--runs", "2", "--workers", "1", "--out", str(out), "--no-progress"]) == 0
    assert main(["sweep", str(sweep_file), "--workers", "2", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "2 run(s) were already done" in text and "median [10th, 90th percentile]" in text
    assert (out / "summary.csv").read_bytes() == ref
    assert (out / "metrics_boxplot.png").stat().st_size > 10_000
    assert set(json.loads((out / "sweep.json").read_text())["files"]) == {
        "summary.csv",
        "summary.parquet",
        "spread.csv",
        "metrics_boxplot.png",
        "sweep.json",
    }


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--runs", "0"], r"--runs must be an integer >= 1, got 0"),
        (["--workers", "0"], r"--workers must be an integer >= 1, got 0"),
        (["--dask", "somewhere"], r"--dask must be 'local' or a scheduler address such as tcp://HOST:8786"),
        (["--dask", "tcp://localhost:8786", "--workers", "2"], r"--workers sets the processes of the local pool"),
        (["--fmu", "missing.fmu"], r"--fmu: plant FMU missing\.fmu not found"),
    ],
)
def test_cli_bad_options_are_one_line_errors(sweep_file, tmp_path, capsys, extra, match):
    out = tmp_path / "never"
    assert main(["sweep", str(sweep_file), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("waterflood: error: ") and len(err.splitlines()) == 1
    assert __import__("re").search(match, err), err
    assert not out.exists()


def test_cli_bad_sweep_files_and_out_folders(tmp_path, capsys):
    bad = _write(tmp_path / "bad", "scenario = 'tiny.toml'\n[[vary]]\nkey = 'anomalies.jitter_s'\ngrid = [0.0, 0.7]\n")
    assert main(["sweep", str(bad), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "run 1 (anomalies.jitter_s = 0.7)" in err and "jitter_s" in err
    assert not (tmp_path / "o" / "runs").exists()  # refused before any run
    (tmp_path / "file").write_text("x")
    assert main(["sweep", "mismatch_robustness", "--out", str(tmp_path / "file")]) == 2
    assert "is an existing file, not a folder" in capsys.readouterr().err
    assert main(["sweep", "no_such_sweep", "--out", str(tmp_path / "o")]) == 2
    assert "is not a shipped sweep" in capsys.readouterr().err


@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_runs_and_the_next_call_continues(tmp_path):
    """A real SIGINT to `waterflood sweep` while runs are in flight: exit 130, one line, complete files only."""
    slow = TINY_SCENARIO.replace("duration_s = 60.0", "duration_s = 150.0")
    body = SWEEP.replace("runs = 5", "runs = 6").replace('["pid", "mpc", "fusion"]', '["pid", "mpc"]')
    sweep = _write(tmp_path / "in", body, slow)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cosim.cli", "sweep", str(sweep), "--workers", "1", "--out", str(out), "--no-plots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    runs = out / "runs"
    deadline = time.monotonic() + 300  # a guard against a hang, not a timing check
    while time.monotonic() < deadline and len(list(runs.glob("run_*.parquet")) if runs.is_dir() else []) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("waterflood: interrupted: ") and "of 6 runs done" in lines[0]
    done = int(lines[0].split("interrupted: ")[1].split()[0])
    files = sorted(p.name for p in runs.iterdir())
    assert all(n.startswith("run_") and n.endswith(".parquet") for n in files), files  # no partial file
    assert len(files) == done >= 2 and all(read_run_meta(runs / n) is not None for n in files)
    assert not (out / "summary.csv").exists()
    # the same command again: the finished runs are skipped, the summary is that of an uninterrupted sweep
    again = subprocess.run([*cmd, "--no-progress"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert f"{done} run(s) were already done" in again.stdout
    # against the runs done here, one after the other, and their summary written as the sweep writes it
    sw = load_sweep(sweep)
    summary = summary_table(sw, [execute_run(_task(sw, i)).meta for i in range(6)])
    summary.to_csv(tmp_path / "expected.csv", index=False)
    assert (out / "summary.csv").read_bytes() == (tmp_path / "expected.csv").read_bytes()


@pytest.mark.fmu
def test_the_fmu_plant_is_reused_with_reset_and_gives_the_in_process_results(
    reference, sweep_file, built_fmu, tmp_path
):
    _, ref = reference
    sw = load_sweep(sweep_file)
    state = run_sweep(sw, tmp_path / "fmu", workers=1, fmu=built_fmu, plots=False)
    assert state.new == 5
    # the FMU and the in-process plant run the same model: the same summary, bit for bit
    assert (tmp_path / "fmu" / "summary.csv").read_bytes() == ref
    assert read_run_meta(run_file(tmp_path / "fmu", 0))["plant"].startswith("fmu:")
    # one instance, reset between runs, against a fresh instance per run (the master's FmuPlant)
    from cosim.master import run_controller

    sc = sw.run(1).scenario
    plant = _ReusedFmuPlant(built_fmu)
    try:
        first = run_controller(sc, "pid", plant)
        plant.close()  # kept
        assert plant._fmu is not None
        second = run_controller(dataclasses.replace(sc), "pid", plant)
    finally:
        plant.dispose()
    fresh = run_scenario(sc, ["pid"], fmu=built_fmu)[0].table
    cols = _not_timed(fresh)
    pd.testing.assert_frame_equal(first.table[cols], fresh[cols], check_exact=True)
    pd.testing.assert_frame_equal(second.table[cols], fresh[cols], check_exact=True)


def test_summary_table_of_no_runs_is_empty(sweep_file):
    assert summary_table(load_sweep(sweep_file), []).empty
    assert os.path.basename(run_file("x", 7)) == "run_00007.parquet"
