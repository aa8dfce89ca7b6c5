"""How :class:`cosim.fileio.OutputStage` replaces a folder's files (issue 20, row 4): the folder exchange where
it can be done, file by file where not (the kill points are tested in tests/test_interrupts.py)."""

from __future__ import annotations

import json
import os
import sys

import pytest

from cosim.fileio import STAGE_PREFIX, OutputStage

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the folder exchange is Linux's")


def _run(out, files, manifest="m.json"):
    with OutputStage(out, manifest=manifest) as stage:
        for name, text in files.items():
            stage.path(name).write_text(text)
        stage.path(manifest).write_text(json.dumps({"files": [*files, manifest]}))
        stage.commit()
    return stage


def test_the_folder_exchange_keeps_the_users_entries_and_drops_the_previous_runs(tmp_path):
    out = tmp_path / "out"
    first = _run(out, {"a.csv": "1", "old_only.csv": "x"})
    assert first.exchange
    (out / "notes.txt").write_text("mine")
    (out / "sub").mkdir()
    (out / "sub" / "f.txt").write_text("deep")
    inode = (out / "sub" / "f.txt").stat().st_ino
    second = _run(out, {"a.csv": "2"})
    assert second.exchange
    assert sorted(p.name for p in out.iterdir()) == ["a.csv", "m.json", "notes.txt", "sub"]
    assert (out / "a.csv").read_text() == "2" and (out / "sub" / "f.txt").read_text() == "deep"
    assert (out / "sub" / "f.txt").stat().st_ino == inode  # linked, not copied
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(STAGE_PREFIX)]  # the old folder is gone


def test_file_by_file_inside_the_working_folder(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.chdir(out)
    stage = _run(out, {"a.csv": "1"})
    assert not stage.exchange
    assert sorted(p.name for p in out.iterdir()) == ["a.csv", "m.json"]


def test_file_by_file_while_another_command_writes_into_the_folder(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    live = out / f"{STAGE_PREFIX}{os.getpid()}-other"  # a stage of a process that runs (this one)
    live.mkdir()
    stage = _run(out, {"a.csv": "1"})
    assert (out / "a.csv").read_text() == "1" and live.is_dir()  # its stage stays where it is
    assert stage.committed
