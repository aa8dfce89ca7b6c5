"""Result files any tool reads: plain CSV, documented columns (Parquet field metadata, docs/RESULTS.md), the
sidecar, byte-identical data for identical runs, and the output stage that replaces one run's files together."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from cosim.fileio import STAGE_PREFIX, OutputStage
from cosim.master import run_scenario
from cosim.results import (
    COLUMNS,
    column_table_markdown,
    describe_column,
    estimated_columns,
    read_results,
    write_results,
)
from cosim.scenario import find_scenario, load_scenario, scenario_from_dict
from fmu_plant.params import load_well, well_to_toml
from fmu_plant.scaling import well_for_layers

ROOT = Path(__file__).resolve().parent.parent
KINDS = ["pid", "mpc", "cascade", "fusion"]


def _cycle(values, n):
    return [values[j % len(values)] for j in range(n)]


def _scenario_for_layers(n, folder, duration=6.0):
    """The flow-control scenario on an N-layer well (layers, set-points and loop settings repeated in turn)."""
    well = folder / f"well{n}.toml"
    well.write_text(well_to_toml(well_for_layers(n, load_well("paper_3layer"))))
    data = tomllib.loads(find_scenario("paper_flow_control").read_text())
    data["well"] = str(well)
    data["initial"]["openings"] = [0.0] * n
    data["setpoints"] = _cycle(data["setpoints"], n)
    for sec, keys in (("pid", ("kp_pct", "ti_s", "td_s")), ("mpc", ("q_weight", "r_weight", "correction"))):
        for k in keys:
            data["controllers"][sec][k] = _cycle(data["controllers"][sec][k], n)
    data["controllers"]["fusion"]["weights"] = [0.5] * n
    if n < 2:
        data["disturbances"] = [d for d in data["disturbances"] if d["parameter"] != "b[2]"]
    return scenario_from_dict(data, f"layers{n}.toml", base_dir=folder).replace(duration_s=duration)


@pytest.fixture(scope="module")
def flow():
    return load_scenario("paper_flow_control").replace(duration_s=12.0)


@pytest.fixture(scope="module")
def written(flow, tmp_path_factory):
    out = tmp_path_factory.mktemp("written")
    results = run_scenario(flow, KINDS, weights=[0.4, 0.5, 0.6])
    write_results(out, flow, results)
    return out, results


# ---------------------------------------------------------------------------------------------------
# the columns
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 3, 5])
def test_every_written_column_is_documented(n, tmp_path):
    sc = _scenario_for_layers(n, tmp_path)
    results = run_scenario(sc, KINDS)
    out = tmp_path / "out"
    write_results(out, sc, results)
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    undocumented = [c for c in header if describe_column(c) is None]
    assert undocumented == []
    assert not any(describe_column(c).wall_clock for c in header)
    schema = pq.read_schema(out / "results.parquet")
    assert schema.names == header
    side = json.loads((out / "results.json").read_text())
    for f in schema:
        unit, desc = f.metadata[b"unit"].decode(), f.metadata[b"description"].decode()
        assert unit and desc and desc != "(undocumented)", f.name
        assert side["columns"][f.name] == {"unit": unit, "description": desc}
    # the memory estimate of the CLI counts at least the widest controller's columns
    n_dist = len({d.parameter for d in sc.disturbances})
    widest = max(r.table.shape[1] for r in results)
    assert widest <= estimated_columns(n, n_dist) <= widest + 2


def test_a_family_column_is_described_with_its_index():
    q2 = describe_column("q[2]")
    assert (q2.name, q2.unit, q2.source) == ("q[2]", "m3/h", "plant") and q2.description.endswith("layer 2")
    assert describe_column("ctrl.mpc.err[3]").description.endswith("of loop 3 (Eq. 18)")
    assert describe_column("par.pump_H0").unit == "m"
    assert describe_column("ctrl.qp_solve_us").wall_clock and describe_column("ctrl.mpc.qp_solve_us").wall_clock
    assert describe_column("no.such") is None and describe_column("q[x]") is None and describe_column("zz[1]") is None
    names = [c.name for c in COLUMNS]
    assert len(names) == len(set(names))
    assert all(c.unit and c.description for c in COLUMNS)


def test_docs_results_md_is_generated_from_the_code():
    assert (ROOT / "docs" / "RESULTS.md").read_text(encoding="utf-8") == column_table_markdown(), (
        "docs/RESULTS.md is stale: python -m cosim.results > docs/RESULTS.md"
    )


# ---------------------------------------------------------------------------------------------------
# the files
# ---------------------------------------------------------------------------------------------------
def test_a_plain_read_csv_gives_the_table(written):
    out, results = written
    df = pd.read_csv(out / "results.csv")  # no options: one header row, nothing else
    assert list(df.columns[:3]) == ["controller", "time", "r[1]"]
    assert df["controller"].tolist() == [k for k in KINDS for _ in range(12)]
    assert df["time"].dtype == np.float64 and df["q[1]"].dtype == np.float64
    fusion = df[df["controller"] == "fusion"].reset_index(drop=True)
    for c in ("q[1]", "u[3]", "ctrl.w[2]", "anom.held"):
        assert np.array_equal(fusion[c].to_numpy(), results[3].table[c].to_numpy()), c  # exact round trip
    assert df.loc[df["controller"] == "pid", "ctrl.w[1]"].isna().all()  # a column the PID does not have


def test_parquet_carries_units_and_the_metadata_without_wall_clock(written):
    out, _ = written
    table = pq.read_table(out / "results.parquet")
    meta = json.loads(table.schema.metadata[b"waterflood"])
    assert meta["format"] == "waterflood-cosim results 2" and meta["fusion_weights"] == [0.4, 0.5, 0.6]
    assert "wall_clock" not in meta and "wall_s" not in json.dumps(meta)
    assert table.schema.field("P").metadata[b"unit"] == b"MPa"
    df, meta2 = read_results(out)  # the folder: its Parquet file
    assert meta2 == meta and len(df) == 48


def test_the_sidecar_lists_the_files_and_the_wall_clock(written):
    out, _ = written
    side = json.loads((out / "results.json").read_text())
    assert side["files"] == ["results.csv", "results.parquet", "results.json"]
    assert sorted(side["wall_clock"]["loop_s"]) == sorted(KINDS)
    assert set(side["wall_clock"]["columns"]) == {"ctrl.qp_solve_us", "ctrl.mpc.qp_solve_us"}
    assert set(side["wall_clock"]["columns"]["ctrl.mpc.qp_solve_us"]) == {"cascade", "fusion"}
    _, meta = read_results(out / "results.csv")
    assert meta == side


def test_two_identical_runs_write_identical_data_files(flow, tmp_path):
    files = {}
    for run in ("a", "b"):
        results = run_scenario(flow, KINDS, weights=[0.4, 0.5, 0.6])
        assert results[1].table["ctrl.qp_solve_us"].gt(0).all()  # the wall clock is measured, and differs
        write_results(tmp_path / run, flow, results)
        files[run] = {p.name: p.read_bytes() for p in (tmp_path / run).iterdir()}
    for name in ("results.csv", "results.parquet"):
        assert files["a"][name] == files["b"][name], name
    a, b = (json.loads(files[r]["results.json"]) for r in ("a", "b"))
    assert a["wall_clock"] != b["wall_clock"]
    a.pop("wall_clock"), b.pop("wall_clock")
    assert a == b


@pytest.mark.fmu
def test_two_identical_cli_runs_through_the_fmu_write_identical_data(tmp_path, built_fmu):
    from cosim.cli import main

    for run in ("a", "b"):
        args = ["run", "paper_flow_control", "--controller", "mpc", "--fmu", str(built_fmu), "--duration", "15"]
        assert main([*args, "--no-plots", "--no-progress", "--out", str(tmp_path / run)]) == 0
    for name in ("results.csv", "results.parquet", "table3.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


# ---------------------------------------------------------------------------------------------------
# the output stage
# ---------------------------------------------------------------------------------------------------
def test_nothing_of_a_failed_stage_reaches_the_folder(tmp_path):
    (tmp_path / "a.txt").write_text("old a")
    with pytest.raises(RuntimeError, match="plot failed"), OutputStage(tmp_path) as stage:
        stage.path("a.txt").write_text("new a")
        stage.path("b.txt").write_text("new b")
        raise RuntimeError("plot failed")
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {"a.txt": "old a"}


def test_a_commit_replaces_the_previous_run_s_files(tmp_path):
    (tmp_path / "keep.txt").write_text("not a file of a run")
    with OutputStage(tmp_path, manifest="m.json") as stage:
        stage.path("x.png").write_text("1")
        stage.path("m.json").write_text(json.dumps({"files": ["x.png", "m.json"]}))
        assert not (tmp_path / "x.png").exists()  # nothing before the commit
        assert stage.commit() == [tmp_path / "x.png", tmp_path / "m.json"]
    with OutputStage(tmp_path, manifest="m.json") as stage:
        stage.path("y.csv").write_text("2")
        stage.path("m.json").write_text(json.dumps({"files": ["y.csv", "m.json"]}))
        stage.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt", "m.json", "y.csv"]


def test_a_commit_checks_before_it_moves(tmp_path):
    (tmp_path / "b.txt").mkdir()
    with OutputStage(tmp_path) as stage:
        stage.path("a.txt").write_text("a")
        stage.path("b.txt").write_text("b")
        with pytest.raises(IsADirectoryError, match=r"b\.txt: it is a folder"):
            stage.commit()
        stage.path("c.txt")  # registered, never written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.txt"]
    with pytest.raises(ValueError, match="plain file name"), OutputStage(tmp_path) as stage:
        stage.path("../escape.txt")


def test_a_commit_removes_what_killed_writers_left(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)  # that process has exited
    stale = tmp_path / f"{STAGE_PREFIX}{dead_pid}-abc"
    stale.mkdir()
    (stale / "results.csv").write_text("half")
    live = tmp_path / f"{STAGE_PREFIX}{os.getpid()}-def"  # a stage of a process that still runs
    live.mkdir()
    (tmp_path / ".fig13_equipment.png.abcd_123.tmp").write_text("old writer")
    (tmp_path / ".other.png.abcd_123.tmp").write_text("not ours")
    with OutputStage(tmp_path) as stage:
        stage.path("fig13_equipment.png").write_text("png")
        stage.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [live.name, ".other.png.abcd_123.tmp", "fig13_equipment.png"]
    )
