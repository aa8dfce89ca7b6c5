"""Writing result files whole or not at all.

* :func:`atomic_path` / :func:`atomic_write`: one file, written to a temporary name in its folder and renamed.
* :class:`OutputStage`: the files of one command (results, tables, sidecar, plots), written into a hidden
  stage folder and put in place together by :meth:`OutputStage.commit`. Until the commit the output folder is
  untouched; SIGINT during the commit is held until every file is in place (:mod:`cosim.interrupts`).

How the commit replaces the files (the output folder holds the old complete set or the new complete set):

* **Folder exchange** (Linux, where the output folder's parent is writable and on the same file system): the
  stage is a hidden folder *beside* the output folder (``.waterflood-tmp-<pid>-...``). At the commit it
  receives a hard link of every other entry of the output folder (files and sub-folders a user or an earlier
  sweep put there; a previous run's files that this run does not write are left out), and then the two
  folders are swapped in one system call (``renameat2(RENAME_EXCHANGE)``). At every instant, also under
  SIGKILL or a power loss, a reader of the output folder sees the old complete set or the new complete set;
  the old folder (now the stage's name) is removed after the swap.
* **File by file** where that cannot be done (another system, a read-only parent such as ``--out .`` in a
  read-only folder, the output folder being this process's working folder or a mount point, hard links
  refused): the stage lives inside the output folder and its files are renamed into place one by one, the
  manifest last. Each file is whole, but SIGKILL in the middle of the renames leaves a mix of new and old
  files (the manifest then still lists the old run).

A stage left behind by a killed process is removed by the next commit into the same folder (and, beside it, by
the next commit into any folder of the same parent), as are the temporaries of :func:`atomic_path` of the
files it writes.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import json
import os
import re
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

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

    Parameters
    ----------
    target : str or path
        The file to write.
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
    """Call ``writer(tmp_path)`` and move the result to ``target`` only if it succeeds.

    Parameters
    ----------
    target : str or path
        The file to write.
    writer : callable
        Writes the file at the path it is given.
    """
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

    Parameters
    ----------
    folder : str or path
        The output folder.
    names : set of str
        The file names whose temporaries are removed.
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


_RENAME_EXCHANGE = 2  # linux/fs.h
_AT_FDCWD = -100
_renameat2: Any = None


def _exchange(a: Path, b: Path) -> None:
    """Swap the folders ``a`` and ``b`` atomically (Linux ``renameat2(RENAME_EXCHANGE)``); OSError if not."""
    global _renameat2
    if _renameat2 is None:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fn = getattr(libc, "renameat2", None)
        if fn is None:
            raise OSError(38, "renameat2 is not available")  # ENOSYS
        fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
        fn.restype = ctypes.c_int
        _renameat2 = fn
    if _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err), str(a), None, str(b))


def _can_exchange(out: Path) -> bool:
    """Whether the folder exchange can be used for ``out`` (see the module docstring)."""
    if not sys.platform.startswith("linux") or out.is_symlink() or not out.is_dir():
        return False
    parent = out.resolve().parent
    try:
        cwd = Path.cwd().resolve()
    except OSError:
        return False
    real = out.resolve()
    if cwd == real or real in cwd.parents:  # this process works inside it: the swap would move it away
        return False
    try:
        return os.access(parent, os.W_OK | os.X_OK) and os.stat(parent).st_dev == os.stat(real).st_dev
    except OSError:
        return False


def _link_tree(src: Path, dst: Path) -> None:
    """``dst`` as a copy of the entry ``src`` made of hard links (folders recreated, files linked)."""
    if src.is_symlink() or not src.is_dir():
        os.link(src, dst, follow_symlinks=False)
        return
    dst.mkdir()
    shutil.copystat(src, dst)
    for child in src.iterdir():
        _link_tree(child, dst / child.name)


class OutputStage:
    """The files of one command, written into a hidden stage folder and put into ``out`` together.

    Parameters
    ----------
    out : path
        The output folder (created when the stage is entered).
    manifest : str, optional
        Name of a JSON file of this command that lists, under ``"files"``, every file it writes (the
        results sidecar). At the commit, files that the *previous* manifest in ``out`` listed and this
        command did not write are removed, so the folder never mixes the files of two runs.

    Notes
    -----
    Use::

        with OutputStage(out, manifest="results.json") as stage:
            df.to_csv(stage.path("results.csv"))
            ...
            written = stage.commit()

    Leaving the block without :meth:`commit` (an error, Ctrl-C) removes the stage and leaves ``out`` as it was.
    :attr:`exchange` tells how the commit replaces the files (the module docstring).
    """

    def __init__(self, out: str | os.PathLike, manifest: str | None = None) -> None:
        self.out = Path(out)
        self.manifest = manifest
        self.names: list[str] = []
        self.dir: Path | None = None
        self.committed = False
        self.exchange = False

    def __enter__(self) -> OutputStage:
        self.out.mkdir(parents=True, exist_ok=True)
        self.exchange = _can_exchange(self.out)
        where = self.out.resolve().parent if self.exchange else self.out
        self.dir = Path(tempfile.mkdtemp(prefix=f"{STAGE_PREFIX}{os.getpid()}-", dir=where))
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
        """Put every registered file into ``out`` (see the module docstring) and remove the stage.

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
            if not (self.exchange and self._commit_by_exchange(names, previous)):
                self._commit_file_by_file(names, previous)
            self.committed = True
            remove_stale_temporaries(self.out, set(names) | previous)
            remove_stale_temporaries(self.out.resolve().parent)  # stages beside it (by name only)
        return self.targets()

    def _commit_by_exchange(self, names: list[str], previous: set[str]) -> bool:
        """The folder exchange; False (nothing changed in ``out``) where it cannot be done here."""
        stage = self.dir
        assert stage is not None
        own = set(names)
        try:
            entries = list(self.out.iterdir())
            for entry in entries:
                m = _STAGE_RE.match(entry.name)
                if m and _process_alive(int(m.group(1))):
                    return False  # another command is writing into out: leave its stage where it is
            for entry in entries:
                n = entry.name
                tmp = _ATOMIC_TMP_RE.match(n)
                if n in own or n in previous or _STAGE_RE.match(n) or (tmp and tmp.group("name") in own | previous):
                    continue  # replaced, no longer written (the previous run's), or an interrupted writer's
                _link_tree(entry, stage / n)
            shutil.copystat(self.out, stage)
            _exchange(stage, self.out)
        except OSError:
            for entry in stage.iterdir():  # back to the stage as it was: the command's files only
                if entry.name not in own:
                    if entry.is_dir() and not entry.is_symlink():
                        shutil.rmtree(entry, ignore_errors=True)
                    else:
                        entry.unlink(missing_ok=True)
            return False
        shutil.rmtree(stage, ignore_errors=True)  # the old folder, now under the stage's name
        self.dir = None
        return True

    def _commit_file_by_file(self, names: list[str], previous: set[str]) -> None:
        stage = self.dir
        assert stage is not None
        if stage.parent.resolve() != self.out.resolve():  # a stage beside out: first into out, then renamed
            inside = Path(tempfile.mkdtemp(prefix=f"{STAGE_PREFIX}{os.getpid()}-", dir=self.out))
            for n in names:
                shutil.move(stage / n, inside / n)
            shutil.rmtree(stage, ignore_errors=True)
            stage = self.dir = inside
        for n in names:
            os.replace(stage / n, self.out / n)
        for n in sorted(previous - set(names)):
            with contextlib.suppress(OSError):
                (self.out / n).unlink()
        shutil.rmtree(stage, ignore_errors=True)
        self.dir = None
