"""Every script of examples/ runs as a user runs it and writes what its docstring says.

Each example runs in a child process with ``--quick`` (shorter runs), from a temporary working folder, its
output into a folder given on the command line; the CSVs it writes are read with plain ``pandas.read_csv`` and
their values checked against what the run must give (flows near the set-points, a message decoded, libcosim
equal to our master). They take 2-10 s each (the Dask sweep more: it starts a cluster), so they are marked
``slow``; the two that build FMUs (the plant FMU in fmpy, the libcosim export) ``fmu`` as well.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = sorted(p.name for p in EXAMPLES.glob("*.py"))
# every example and its tests here, so that a new script without a test fails this file
TESTED = {
    "paper_scenario.py",
    "own_controller_fmu.py",
    "mpc_tunings.py",
    "export_libcosim.py",
    "dask_sweep.py",
    "wavecode_message.py",
}


def test_every_example_is_tested():
    assert set(SCRIPTS) == TESTED, (
        f"examples without a test here: {set(SCRIPTS) - TESTED}; gone: {TESTED - set(SCRIPTS)}"
    )


def _run(script: str, tmp_path: Path, *extra: str) -> tuple[Path, str]:
    """Run ``script`` with ``--quick`` from an empty folder; its output folder, its standard output."""
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    out = tmp_path / "out"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / script), str(out), "--quick", *extra],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"{script} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    assert list(cwd.iterdir()) == [], f"{script} wrote into its working folder: {list(cwd.iterdir())}"
    return out, proc.stdout


def _png(path: Path) -> None:
    assert path.is_file() and path.stat().st_size > 10_000, f"{path} missing or empty"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"


@pytest.mark.slow
@pytest.mark.extended
def test_paper_scenario(tmp_path):
    out, _ = _run("paper_scenario.py", tmp_path)
    _png(out / "layer3_flow.png")
    layer = pd.read_csv(out / "layer3.csv")
    assert layer["time"].iloc[-1] == 299.0 and len(layer) == 300
    for kind in ("pid", "mpc", "cascade", "fusion"):
        # layer 3's set-point steps to 3.7 m3/h at 300 s; before it every controller holds 3.0 within 1 %
        late = layer[(layer["time"] > 200) & (layer["time"] < 300)]
        err = np.max(np.abs(late[f"{kind}.q[3]"] - late["r[3]"]))
        assert err < 0.03, f"{kind}: layer 3 off its set-point by {err:.3g} m3/h"
    t3 = pd.read_csv(out / "table3.csv", index_col=0)
    assert list(t3.index) == ["pid", "mpc", "cascade", "fusion"]
    # the PID overshoots (about 16 % in the paper and here), the MPC does not
    assert t3.loc["pid", "sigma_p_q"] > 10 and t3.loc["mpc", "sigma_p_q"] < 1


@pytest.mark.slow
@pytest.mark.extended
@pytest.mark.fmu
def test_own_controller_fmu(tmp_path):
    out, _ = _run("own_controller_fmu.py", tmp_path)
    _png(out / "own_controller.png")
    assert (out / "fmu" / "LayeredInjectionWell.fmu").is_file()
    flows = pd.read_csv(out / "flows.csv")
    assert len(flows) == 120 and list(flows.columns[:4]) == ["time", "r[1]", "r[2]", "r[3]"]
    last = flows.iloc[-1]
    for i in (1, 2, 3):  # the integral law reaches its set-points 90 s after their step
        assert abs(last[f"q[{i}]"] - last[f"r[{i}]"]) < 0.02, last.to_dict()
        assert 0 <= flows[f"beta[{i}]"].min() and flows[f"beta[{i}]"].max() <= 1


@pytest.mark.slow
@pytest.mark.extended
def test_mpc_tunings(tmp_path):
    out, _ = _run("mpc_tunings.py", tmp_path)
    _png(out / "mpc_tunings.png")
    t = pd.read_csv(out / "mpc_tunings.csv", index_col=0)
    assert list(t.index) == ["paper", "calm"]
    # ten times the move weight: the valves travel less, the flows settle later
    assert t.loc["calm", "sum_Lu"] < t.loc["paper", "sum_Lu"]
    assert t.loc["calm", "t_s"] > t.loc["paper", "t_s"]


@pytest.mark.slow
@pytest.mark.extended
@pytest.mark.fmu
def test_export_libcosim(tmp_path):
    pytest.importorskip("libcosimpy")
    out, stdout = _run("export_libcosim.py", tmp_path)
    _png(out / "libcosim.png")
    for f in ("LayeredInjectionWell.fmu", "FusionController.fmu", "OspSystemStructure.xml"):
        assert (out / "system" / f).is_file(), f
    t = pd.read_csv(out / "libcosim.csv")
    assert len(t) == 200
    for i in (1, 2, 3):  # libcosim and our master at io_delay_samples = 1 agree to the bit (docs/FMI.md)
        np.testing.assert_array_equal(t[f"libcosim.q[{i}]"], t[f"ours.q[{i}]"])
    assert "against our master: 0 m" in stdout


@pytest.mark.slow
@pytest.mark.extended
def test_dask_sweep(tmp_path):
    pytest.importorskip("distributed")
    out, _ = _run("dask_sweep.py", tmp_path)
    _png(out / "iae.png")
    summary = pd.read_csv(out / "sweep" / "summary.csv")
    # --quick: 4 runs of the MPC alone (make docs runs the 20 of both controllers)
    assert len(summary) == 4 and list(summary["run"]) == list(range(4))
    assert len(list((out / "sweep" / "runs").glob("run_*.parquet"))) == 4
    gains = summary[["mismatch.gain[1]", "mismatch.gain[2]", "mismatch.gain[3]"]].to_numpy()
    assert np.all(gains > 0) and len(np.unique(gains)) == 12  # a lognormal draw per run and layer
    iae = summary["mpc.IAE"].to_numpy()
    assert np.all(np.isfinite(iae) & (iae > 0)) and "fusion.IAE" not in summary
    spread = pd.read_csv(out / "sweep" / "spread.csv")
    assert set(spread["controller"]) == {"mpc"}


@pytest.mark.slow
@pytest.mark.extended
def test_wavecode_message(tmp_path):
    out, _ = _run("wavecode_message.py", tmp_path)
    _png(out / "message.png")
    t = pd.read_csv(out / "message.csv", keep_default_na=False).set_index("controller")
    assert list(t.index) == ["pid", "mpc"]
    # the MPC delivers "Hi!" (one frame); the PID's slower flow loses it (README, wave-code communication)
    assert t.loc["mpc", "decoded"] == "Hi!" and t.loc["mpc", "ok"]
    assert int(t.loc["mpc", "symbol_errors"]) == 0 and float(t.loc["mpc", "delivery_s"]) > 0
    assert not t.loc["pid", "ok"] and int(t.loc["pid", "frames"]) == 1
