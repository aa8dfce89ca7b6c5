"""FMUs unpacked by our tools under any temporary folder (issue 20, rows 1 and 18).

pythonfmu's FMUs crash in fmi2Instantiate when they are unpacked under a path that a file URI percent-encodes
("ü", "#", "%", a space): our tools choose a plain folder (:mod:`cosim.unpack`). Every case runs the command
line in a child process (a crash is a failed test, not a dead run), with such a ``TMPDIR``. The folders of an
unpacked FMU that a killed run leaves are removed by the next run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from cosim.exceptions import CosimError
from cosim.unpack import UNPACK_PREFIX, is_plain_path, plain_tempdir, remove_stale_unpacked, unpack_root

RUN = ["run", "paper_flow_control", "--controller", "pid", "--duration", "5", "--no-plots", "--no-progress"]


def _cli(args, env_tmp: Path, cwd: Path, hook: str = "") -> subprocess.CompletedProcess:
    env = dict(os.environ, TMPDIR=str(env_tmp))
    root = str(Path(__file__).resolve().parents[1])  # this checkout, whatever the working folder
    env["PYTHONPATH"] = os.pathsep.join([root, *[p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]])
    code = f"import os, signal, sys\n{hook}\nfrom cosim.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=600, env=env, cwd=cwd
    )


@pytest.mark.parametrize("name", ["t#1", "tü", "t%41", "t 1"])
def test_plain_path_detects_what_a_uri_encodes(tmp_path, name):
    assert is_plain_path(tmp_path / "plain_name-1.x")
    assert not is_plain_path(tmp_path / name)


def test_unpack_root_avoids_a_temp_folder_that_a_uri_encodes(tmp_path, monkeypatch):
    bad = tmp_path / "t#1ü%"
    bad.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(bad))
    root = unpack_root()
    assert is_plain_path(root) and root != str(bad)
    with plain_tempdir() as folder:
        assert Path(folder).parent == Path(root) and Path(folder).name.startswith(UNPACK_PREFIX)
        assert tempfile.gettempdir() == folder and os.environ["TMPDIR"] == folder
    assert not Path(folder).exists() and tempfile.tempdir == str(bad)


def test_unpack_root_error_names_tmpdir(monkeypatch, tmp_path):
    monkeypatch.setattr("cosim.unpack._usable", lambda folder: False)
    with pytest.raises(CosimError, match="set TMPDIR to a writable folder"):
        unpack_root()


def test_stale_unpacked_folders_of_dead_processes_are_removed(tmp_path):
    dead = tmp_path / f"{UNPACK_PREFIX}999999999-1-abcd"  # no such process
    mine = tmp_path / f"{UNPACK_PREFIX}{os.getpid()}-0-abcd"
    other = tmp_path / "somebody-else"
    for d in (dead, mine, other):
        d.mkdir()
    assert remove_stale_unpacked(tmp_path) == [dead]
    assert mine.is_dir() and other.is_dir() and not dead.exists()


@pytest.mark.fmu
@pytest.mark.slow
def test_run_with_the_fmu_under_a_temp_folder_with_hash_umlaut_percent(built_fmu, tmp_path):
    bad = tmp_path / "t#1 ü%41"
    bad.mkdir()
    out = tmp_path / "out"
    proc = _cli([*RUN, "--fmu", str(built_fmu), "--out", str(out)], bad, tmp_path)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-3000:]}"
    assert (out / "steps.csv").is_file() or any(out.iterdir())
    assert not list(bad.glob(f"{UNPACK_PREFIX}*"))  # nothing unpacked in the unusable folder


@pytest.mark.fmu
@pytest.mark.slow
def test_unpacked_fmu_of_a_killed_run_is_removed_by_the_next_run(built_fmu, tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    hook = (
        "import cosim.plant as plant\n"
        "_start = plant.FmuPlant.start\n"
        "def start(self, *a, **k):\n"
        "    _start(self, *a, **k)\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
        "plant.FmuPlant.start = start\n"
    )
    killed = _cli([*RUN, "--fmu", str(built_fmu), "--out", str(tmp_path / "a")], tmp, tmp_path, hook)
    assert killed.returncode == -9, killed.stderr[-2000:]
    left = list(tmp.glob(f"{UNPACK_PREFIX}*"))
    assert left, "the killed run left no unpacked FMU: the case tests nothing"
    again = _cli([*RUN, "--fmu", str(built_fmu), "--out", str(tmp_path / "b")], tmp, tmp_path)
    assert again.returncode == 0, again.stderr[-2000:]
    assert not [p for p in left if p.exists()]
    assert not list(tmp.glob(f"{UNPACK_PREFIX}*"))  # and the second run removed its own


@pytest.mark.fmu
@pytest.mark.slow
def test_unpacked_fmus_of_a_killed_sweep_are_removed_by_the_next_run(built_fmu, tmp_path):
    import signal
    import time

    from cosim.unpack import _running, _start_time

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([root, *[p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]])
    args = ["sweep", "sampling_robustness", "--runs", "4", "--workers", "1", "--fmu", str(built_fmu), "--no-plots",
            "--no-progress", "--out", str(tmp_path / "sweep")]  # fmt: skip
    code = "import sys\nfrom cosim.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    with (tmp_path / "stderr.txt").open("wb") as err:
        proc = subprocess.Popen([sys.executable, "-c", code, *args], env=env, stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.monotonic() + 300
        while not list(tmp.glob(f"{UNPACK_PREFIX}*/modelDescription.xml")):  # a worker has unpacked the FMU
            assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()
            assert time.monotonic() < deadline, "no FMU was unpacked"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    left = list(tmp.glob(f"{UNPACK_PREFIX}*"))
    owners = {int(p.name.split("-")[2]) for p in left}
    deadline = time.monotonic() + 60
    while any(_running(pid, _start_time(pid)) for pid in owners) and time.monotonic() < deadline:
        time.sleep(0.05)  # the workers end with their parent (cosim.workers)
    again = _cli([*RUN, "--fmu", str(built_fmu), "--out", str(tmp_path / "b")], tmp, tmp_path)
    assert again.returncode == 0, again.stderr[-2000:]
    assert not [p for p in left if p.exists()]
