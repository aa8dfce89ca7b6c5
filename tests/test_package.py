"""The package as a user installs it: a wheel (not editable) that carries its wells and scenarios, a
`waterflood` that runs a shipped scenario by name from an empty folder, and `build_fmu.py` from anywhere.

The wheel is built from a copy of the sources and installed with ``pip install --no-deps --target`` (its
dependencies are this environment's); `.ci/run` does the same into a fresh virtual environment with the
dependencies from the index.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmu_plant._version import __version__

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.slow, pytest.mark.fmu]


def _copy_sources(dst: Path) -> None:
    ignore = shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "results", "*.egg-info", "__pycache__", ".pytest_cache", ".ruff_cache"
    )
    shutil.copytree(ROOT, dst, ignore=ignore)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site folder with the installed wheel, environment that imports from it, the wheel)."""
    tmp = tmp_path_factory.mktemp("package")
    _copy_sources(tmp / "src")
    pip = [sys.executable, "-m", "pip", "--no-input"]
    # the copy has no git metadata: the version the checkout was installed with (from its git tag, setuptools-scm)
    build_env = {**os.environ, "SETUPTOOLS_SCM_PRETEND_VERSION": __version__}
    subprocess.run(
        [*pip, "wheel", "--quiet", "--no-deps", "--wheel-dir", str(tmp / "dist"), str(tmp / "src")],
        check=True,
        env=build_env,
    )
    (wheel,) = (tmp / "dist").glob("waterflood_cosim-*.whl")
    site = tmp / "site"
    subprocess.run([*pip, "install", "--quiet", "--no-deps", "--target", str(site), str(wheel)], check=True)
    env = {**os.environ, "PYTHONPATH": str(site)}
    return site, env, wheel


def _run(cmd, cwd, env):
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"{cmd}: {proc.stdout}\n{proc.stderr}"
    return proc


def test_the_wheel_carries_the_data_and_the_version(installed):
    _, _, wheel = installed
    assert wheel.name == f"waterflood_cosim-{__version__}-py3-none-any.whl"
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"fmu_plant/wells/paper_3layer.toml", "cosim/scenarios/paper_flow_control.toml"} <= names
    assert {"cosim/scenarios/paper_poor_sampling.toml", "cosim/scenarios/paper_model_mismatch.toml"} <= names


def test_a_shipped_scenario_runs_from_an_empty_folder(installed, tmp_path):
    site, env, _ = installed
    waterflood = str(site / "bin" / "waterflood")
    probe = _run(
        [sys.executable, "-c", "import cosim, fmu_plant; print(cosim.__file__, fmu_plant.__file__)"], tmp_path, env
    )
    assert all(Path(p).is_relative_to(site) for p in probe.stdout.split())  # the installed copy, not the checkout
    assert _run([waterflood, "--version"], tmp_path, env).stdout == f"waterflood {__version__}\n"
    assert "paper_flow_control" in _run([waterflood, "scenarios"], tmp_path, env).stdout
    proc = _run([waterflood, "run", "paper_flow_control", "--controller", "pid", "--duration", "10"], tmp_path, env)
    assert "building the plant FMU into build/LayeredInjectionWell.fmu (first run)" in proc.stderr
    out = tmp_path / "results" / "paper_flow_control"
    plots = ["fig11_12_layer_flows.png", "fig13_equipment.png"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [*plots, "results.csv", "results.json", "results.parquet", "steps.csv", "table3.csv"]
    )
    assert (tmp_path / "build" / "LayeredInjectionWell.fmu").is_file()


def test_build_fmu_script_works_with_the_installed_package(installed, tmp_path):
    _, env, _ = installed
    # the checkout's script, run from another folder
    _run([sys.executable, str(ROOT / "build_fmu.py"), "--out", "a"], tmp_path, env)
    # a copy of the script beside no sources at all: it can only use the installed package
    shutil.copy2(ROOT / "build_fmu.py", tmp_path / "build_fmu.py")
    proc = _run([sys.executable, "build_fmu.py", "--layers", "2", "--out", "b"], tmp_path, env)
    assert "2 layers" in proc.stdout
    for d in ("a", "b"):
        assert zipfile.is_zipfile(tmp_path / d / "LayeredInjectionWell.fmu")


def test_an_anomaly_scenario_exports_and_runs_in_libcosim_from_the_installed_package(installed, tmp_path):
    """The sampling channel FMU built by the installed package (its private package derived from the installed
    modules) runs in libcosim; the results read with plain pandas carry the channel's anomaly columns."""
    pytest.importorskip("libcosimpy")
    import pandas as pd

    site, env, _ = installed
    waterflood = str(site / "bin" / "waterflood")
    common = ["paper_poor_sampling", "--controller", "pid", "--duration", "30"]
    _run([waterflood, "export", *common, "--out", "sys"], tmp_path, env)
    assert zipfile.is_zipfile(tmp_path / "sys" / "WaterfloodChannel.fmu")
    _run(
        [waterflood, "run", *common, "--engine", "libcosim", "--no-plots", "--no-progress", "--out", "r"], tmp_path, env
    )
    table = pd.read_csv(tmp_path / "r" / "results.csv")
    assert len(table) == 30 and table["anom.jitter_s"].abs().max() > 0
    assert {"anom.held", "anom.noise[1]", "y_meas[1]"} <= set(table.columns)
