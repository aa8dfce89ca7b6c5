"""`waterflood steady`, `build-fmu`, `well`, `scenarios`, `--version` (and the top-level build_fmu.py)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from cosim.cli import main
from fmu_plant._version import __version__
from fmu_plant.params import DEFAULT_WELL_FILE, load_well
from fmu_plant.scaling import well_for_layers

ROOT = Path(__file__).resolve().parent.parent
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_steady_prints_table_and_writes_plots(tmp_path, capsys):
    assert main(["steady", "paper_3layer", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for text in (
        "post-valve pressure P",
        "Eq. 3",
        "Eq. 5",
        "Eq. 8",
        "all limits satisfied",
        "wave-code limit amplitude, nozzle 2 50% -> 75%",
    ):
        assert text in out
    # the layer table carries the paper's initial set-points
    rows = [line.split() for line in out.splitlines() if line.strip()[:1] in "123" and len(line.split()) == 7]
    assert [float(r[3]) for r in rows] == pytest.approx([2.0, 1.5, 3.0], abs=1e-3)
    for name in ("fig4_pressure_flow.png", "fig5_wave_amplitude.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 20_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig4_pressure_flow.png", "fig5_wave_amplitude.png"]


def test_steady_reports_violations_and_takes_negative_looking_values(tmp_path, capsys):
    assert main(["steady", str(DEFAULT_WELL_FILE), "--beta", "0,0,0", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "VIOLATED" in out and "safety-pressure (Eq. 8)" in out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["steady", "missing.toml"], "cannot read well file"),
        (["steady", "paper_3layer", "--beta", "0.1,0.2"], "--beta needs 3 values (one per layer), got 2"),
        (["steady", "paper_3layer", "--beta", "0.1,2,0.2"], "--beta values must be in [0, 1], got 0.1, 2, 0.2"),
        # argparse alone would read "-0.1,0.5,0.5" as an unknown option ("expected one argument")
        (["steady", "paper_3layer", "--beta", "-0.1,0.5,0.5"], "--beta values must be in [0, 1], got -0.1, 0.5, 0.5"),
        (["steady", "paper_3layer", "--beta", "nan,0.5,0.5"], "--beta values must be in [0, 1], got nan, 0.5, 0.5"),
        (["steady", "paper_3layer", "--beta0", "-1e-3"], "--beta0 must be in [0, 1], got -0.001"),
        (["steady", "paper_3layer", "--wave-layer", "7"], "--wave-layer must be in 1..3, got 7"),
        (["steady", "paper_3layer", "--wave-layer", "-1"], "--wave-layer must be in 1..3, got -1"),
        (["steady", "paper_3layer", "--wave-range", "-0.5", "0.5"], "--wave-range values must be in [0, 1]"),
        (["steady", "paper_3layer", "--wave-range", "0.5", "0.5"], "--wave-range needs two different openings"),
        (["build-fmu", "--layers", "0"], "--layers must be an integer in 1..64, got 0"),
        (["build-fmu", "--layers", "65"], "--layers must be an integer in 1..64, got 65"),
        (["build-fmu", "--layers", "2.5"], "argument --layers: invalid int value: '2.5'"),
        (["build-fmu", "--micro-step", "0"], "--micro-step must be a finite number of seconds > 0, got 0.0"),
        (["build-fmu", "--micro-step", "inf"], "--micro-step must be a finite number of seconds > 0, got inf"),
        (["build-fmu", "--well", "nowhere"], "'nowhere' is not a shipped well"),
        (["well", "--layers", "0", "--out", "w.toml"], "--layers must be an integer in 1..64, got 0"),
        (["well", "--layers", "4"], "the following arguments are required: --out"),
        (["well", "--layers", "4", "--base", "nowhere", "--out", "w.toml"], "'nowhere' is not a shipped well"),
    ],
)
def test_user_errors_are_one_line(args, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written anywhere: the folder stays empty
    if args[0] in ("steady", "build-fmu"):
        args = [*args, "--out", str(tmp_path / "out")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("waterflood: error: ") and message in err and err.count("\n") == 1, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["build-fmu", "steady"])
def test_an_existing_file_as_out_folder_is_refused(command, tmp_path, capsys):
    f = tmp_path / "results"
    f.write_text("mine")
    args = ["build-fmu"] if command == "build-fmu" else ["steady", "paper_3layer"]
    assert main([*args, "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert err == f"waterflood: error: --out {f} is an existing file, not a folder\n"
    assert f.read_text() == "mine"


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"waterflood {__version__}\n"


def test_scenarios_lists_every_shipped_scenario(capsys):
    from cosim.scenario import shipped_scenarios

    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    shipped = shipped_scenarios()
    assert set(shipped) >= {"paper_flow_control", "paper_poor_sampling", "paper_model_mismatch"}
    for name, path in shipped.items():
        desc = tomllib.loads(path.read_text())["description"]
        assert any(line.split(None, 1) == [name, desc] for line in out.splitlines()), name


@pytest.mark.parametrize("n", [1, 5])
def test_well_writes_a_valid_n_layer_well(n, tmp_path, capsys):
    target = tmp_path / "sub" / f"well{n}.toml"
    assert main(["well", "--layers", str(n), "--out", str(target)]) == 0
    assert f"wrote {target}" in capsys.readouterr().out
    w = load_well(target)
    assert w.n_layers == n
    assert w == well_for_layers(n, load_well("paper_3layer"))  # the documented construction, read back equal
    assert [p.name for p in target.parent.iterdir()] == [target.name]  # no temporary left


def test_well_refuses_an_existing_file_unless_forced(tmp_path, capsys):
    target = tmp_path / "w.toml"
    target.write_text("mine")
    assert main(["well", "--layers", "2", "--out", str(target)]) == 2
    assert f"--out {target} exists; add --force to replace it" in capsys.readouterr().err
    assert target.read_text() == "mine"
    assert main(["well", "--layers", "2", "--out", str(tmp_path)]) == 2
    assert "is a folder; give a file name" in capsys.readouterr().err
    assert main(["well", "--layers", "2", "--base", str(target.with_name("w2.toml")), "--out", str(target)]) == 2
    capsys.readouterr()
    assert main(["well", "--layers", "2", "--out", str(target), "--force"]) == 0
    assert load_well(target).n_layers == 2


def test_well_from_another_base(tmp_path, capsys):
    two = tmp_path / "two.toml"
    assert main(["well", "--layers", "2", "--out", str(two)]) == 0
    four = tmp_path / "four.toml"
    assert main(["well", "--layers", "4", "--base", str(two), "--out", str(four)]) == 0
    w2, w4 = load_well(two), load_well(four)
    assert w4.n_layers == 4 and w4.b_MPa == (w2.b_MPa * 2)  # layers of the base repeated in turn


@pytest.mark.fmu
def test_build_fmu_script(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "build_fmu.py"), "--layers", "2", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "LayeredInjectionWell.fmu").stat().st_size > 100_000
    assert "2 layers" in proc.stdout
