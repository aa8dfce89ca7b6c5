"""`waterflood steady` and `waterflood build-fmu` (and the top-level build_fmu.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import main
from fmu_plant.params import DEFAULT_WELL_FILE

ROOT = Path(__file__).resolve().parent.parent
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_steady_prints_table_and_writes_plots(tmp_path, capsys):
    assert main(["steady", str(DEFAULT_WELL_FILE), "--out", str(tmp_path)]) == 0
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
    assert not list(tmp_path.glob(".*tmp"))  # no temporary files left


def test_steady_reports_violations(tmp_path, capsys):
    assert main(["steady", str(DEFAULT_WELL_FILE), "--beta", "0,0,0", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "VIOLATED" in out and "safety-pressure (Eq. 8)" in out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["steady", "missing.toml"], "cannot read well file missing.toml"),
        (
            ["steady", str(DEFAULT_WELL_FILE), "--beta", "0.1,0.2"],
            "--beta needs 3 values (one per layer), got 2",
        ),
        (["steady", str(DEFAULT_WELL_FILE), "--beta", "0.1,2,0.2"], "beta must be in [0, 1]"),
        (["steady", str(DEFAULT_WELL_FILE), "--wave-layer", "7"], "--wave-layer must be in 1..3, got 7"),
        (["build-fmu", "--layers", "0"], "n_layers must be an integer in 1..64, got 0"),
    ],
)
def test_user_errors_are_one_line(args, message, capsys, tmp_path):
    if args[0] == "steady":
        args = [*args, "--out", str(tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("waterflood: error: ") and message in err and err.count("\n") == 1


def test_build_fmu_script(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "build_fmu.py"), "--layers", "2", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "LayeredInjectionWell.fmu").stat().st_size > 100_000
    assert "2 layers" in proc.stdout
