"""Writing result files whole or not at all.

* :func:`atomic_path` / :func:`atomic_write`: one file, written to a temporary name in its folder and renamed.
* :class:`OutputStage`: the files of one command (results, tables, sidecar, plots), written into a hidden
  folder inside the output folder and moved into place together by :meth:`OutputStage.commit`. Until the
  commit the output folder is untouched; SIGINT during the commit is held until every file is in place
  (:mod:`cosim.interrupts`). A stage left behind by a killed process (SIGKILL, power loss) is removed by the
  next commit into the same folder, as are the temporaries of :func:`atomic_path` of the files it writes.

The stage lives *inside* the output folder, not beside it, so that every move is a rename within one folder
(one file system) and only the output folder itself has to be writable (``--out .`` works in a folder whose
parent is read-only).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from .interrupts import deferred_interrupts

__all__ = ["STAGE_PREFIX", "OutputStage", "atomic_path", "atomic_write", "remove_stale_temporaries"]

#: name prefix of the hidden stage folders (followed by the writing process's id)
STAGE_PREFIX = ".waterflood-tmp-"
_STAGE_RE = re.compile(re.escape(STAGE_PREFIX) + r"(\d+)-")
# temporaries of atomic_path: ".<name>.<8 random characters of mkstemp>.tmp"
_ATOMIC_TMP_RE = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp$")


def _default_mode() -> int:
    """Permissions of a new file under the current umask (mkstemp would leave 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``target``; on success rename it to ``target``, on error delete it.

    >>> with atomic_path("out.csv") as tmp:   # doctest: +SKIP
    ...     df.to_csv(tmp)
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, _default_mode())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write(target: str | os.PathLike, writer: Callable[[Path], object]) -> Path:
    """Call ``writer(tmp_path)`` and move the result to ``target`` only if it succeeds."""
    with atomic_path(target) as tmp:
        writer(tmp)
    return Path(target)


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def remove_stale_temporaries(folder: str | os.PathLike, names: set[str] | frozenset[str] = frozenset()) -> list[Path]:
    """Remove what interrupted writers left in ``folder``; returns what was removed.

    That is every stage folder (:data:`STAGE_PREFIX`) whose process no longer runs, and every temporary of
    :func:`atomic_path` for one of the file ``names``. Files of other names and stages of running processes
    are left alone.
    """
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _STAGE_RE.match(p.name)
        if m and p.is_dir() and not p.is_symlink() and not _process_alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
            continue
        m = _ATOMIC_TMP_RE.match(p.name)
        if m and m.group("name") in names and p.is_file():
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(p)
    return removed


class OutputStage:
    """The files of one command, written into a hidden folder inside ``out`` and moved there together.

    Parameters
    ----------
    out : path
        The output folder (created when the stage is entered).
    manifest : str, optional
        Name of a JSON file of this command that lists, under ``"files"``, every file it writes (the
        results sidecar). At the commit, files that the *previous* manifest in ``out`` listed and this
        command did not write are removed, so the folder never mixes the files of two runs.

    Use::

        with OutputStage(out, manifest="results.json") as stage:
            df.to_csv(stage.path("results.csv"))
            ...
            written = stage.commit()

    Leaving the block without :meth:`commit` (an error, Ctrl-C) removes the stage and leaves ``out`` as it was.
    """

    def __init__(self, out: str | os.PathLike, manifest: str | None = None) -> None:
        self.out = Path(out)
        self.manifest = manifest
        self.names: list[str] = []
        self.dir: Path | None = None
        self.committed = False

    def __enter__(self) -> OutputStage:
        self.out.mkdir(parents=True, exist_ok=True)
        self.dir = Path(tempfile.mkdtemp(prefix=f"{STAGE_PREFIX}{os.getpid()}-", dir=self.out))
        return self

    def __exit__(self, *exc) -> None:
        if self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
            self.dir = None

    def path(self, name: str) -> Path:
        """Where to write the file ``name`` (a plain file name) of this command."""
        if self.dir is None:
            raise RuntimeError("OutputStage.path called outside its with-block")
        if not name or name != Path(name).name or name.startswith("."):
            raise ValueError(f"a staged file needs a plain file name, got {name!r}")
        if name not in self.names:
            self.names.append(name)
        return self.dir / name

    def targets(self) -> list[Path]:
        """Final paths of the files registered so far (they exist after :meth:`commit`)."""
        return [self.out / n for n in self.names]

    def _previous_files(self) -> set[str]:
        if self.manifest is None:
            return set()
        try:
            files = json.loads((self.out / self.manifest).read_text(encoding="utf-8")).get("files", [])
        except (OSError, ValueError, AttributeError):
            return set()
        if not isinstance(files, list):
            return set()
        return {f for f in files if isinstance(f, str) and f and f == Path(f).name and not f.startswith(".")}

    def commit(self) -> list[Path]:
        """Move every registered file into ``out`` (the manifest last) and remove the stage.

        Raises
        ------
        FileNotFoundError
            A registered file was not written (nothing is moved then).
        IsADirectoryError
            A target name is a folder in ``out`` (nothing is moved then).
        """
        if self.dir is None:
            raise RuntimeError("OutputStage.commit called outside its with-block")
        names = [n for n in self.names if n != self.manifest] + [n for n in self.names if n == self.manifest]
        for n in names:
            if not (self.dir / n).is_file():
                raise FileNotFoundError(f"{n} was registered but not written")
            if (self.out / n).is_dir():
                raise IsADirectoryError(f"cannot replace {self.out / n}: it is a folder")
        with deferred_interrupts():  # a Ctrl-C now is raised once every file is in place
            previous = self._previous_files()
            for n in names:
                os.replace(self.dir / n, self.out / n)
            self.committed = True
            for n in sorted(previous - set(names)):
                with contextlib.suppress(OSError):
                    (self.out / n).unlink()
            shutil.rmtree(self.dir, ignore_errors=True)
            self.dir = None
            remove_stale_temporaries(self.out, set(names) | previous)
        return self.targets()
