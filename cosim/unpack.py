"""Where this project's tools unpack FMUs: a folder whose path any FMU can be given, cleaned after a kill.

pythonfmu 0.7's export library (the C++ inside every pythonfmu FMU) takes the resource location that the host
passes to fmi2Instantiate (``file:///tmp/t%231/...`` for an FMU unpacked under ``/tmp/t#1``: hosts
percent-encode the path) and strips the ``file://`` prefix without decoding it, so an FMU unpacked under a
path holding a character that a URI encodes ("ü", "#", "%", a space) looks for its resources in a folder that
does not exist and crashes in fmi2Instantiate (a segfault, no message). Its C++ source is not in the pythonfmu
package (only the prebuilt library), so it cannot be fixed here; docs/FMI.md says what other hosts must do.

Our tools therefore choose where FMUs are unpacked (:func:`unpack_root`): the system's temporary folder if its
path is plain (letters, digits and ``_ . - ~ /``), else the first plain one of ``/tmp``, ``/var/tmp`` and
``~/.cache``; with none, a clear error says to set ``TMPDIR``. Inside it, every unpacked FMU is a folder
``waterflood-fmu-<pid>-<start>-<random>`` (:func:`unpack_fmu`); the folders of processes that no longer run
(SIGKILL, power loss) are removed by the next unpack (:func:`remove_stale_unpacked`), as the result stages are
(:mod:`cosim.fileio`). :func:`plain_tempdir` points ``TMPDIR`` (and :mod:`tempfile`) at such a folder for the
duration of a block, for the engines that unpack FMUs themselves (libcosim, fmpy's SSP runner).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .exceptions import CosimError

__all__ = [
    "UNPACK_PREFIX",
    "is_plain_path",
    "new_unpack_folder",
    "plain_tempdir",
    "remove_stale_unpacked",
    "unpack_fmu",
    "unpack_root",
]

#: name prefix of the folders of unpacked FMUs (then the process id, its start time and random characters)
UNPACK_PREFIX = "waterflood-fmu-"
_UNPACK_RE = re.compile(re.escape(UNPACK_PREFIX) + r"(\d+)-(\d+)-")
_PLAIN = re.compile(r"[A-Za-z0-9_.~/-]+")


def is_plain_path(path: str | os.PathLike) -> bool:
    """Whether a file URI of ``path`` needs no percent-encoding (pythonfmu FMUs can be unpacked there).

    Parameters
    ----------
    path : str or path
        A folder or file.
    """
    return bool(_PLAIN.fullmatch(os.path.abspath(os.fspath(path))))


def _usable(folder: str) -> bool:
    return is_plain_path(folder) and os.path.isdir(folder) and os.access(folder, os.W_OK | os.X_OK)


def unpack_root() -> str:
    """The folder FMUs are unpacked in (see the module docstring); :class:`CosimError` if there is none."""
    system = tempfile.gettempdir()
    candidates = [system, "/tmp", "/var/tmp", os.path.join(os.path.expanduser("~"), ".cache")]
    for c in candidates:
        if _usable(c):
            return os.path.abspath(c)
    raise CosimError(
        f"no folder to unpack FMUs in: the temporary folder {system!r} holds characters that a file URI "
        "percent-encodes (pythonfmu's FMUs then crash in fmi2Instantiate), and /tmp, /var/tmp and ~/.cache are "
        "not usable; set TMPDIR to a writable folder whose path has only letters, digits and _ . - ~ /"
    )


def _start_time(pid: int) -> int:
    """The start time of process ``pid`` in clock ticks since boot (0 where /proc cannot tell)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            return int(f.read().rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return 0


def _running(pid: int, start: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return start == 0 or _start_time(pid) in (0, start)  # a new process under a reused id is another one


def remove_stale_unpacked(root: str | os.PathLike | None = None) -> list[Path]:
    """Remove the unpacked FMUs (:data:`UNPACK_PREFIX`) in ``root`` whose process no longer runs.

    Parameters
    ----------
    root : str or path, optional
        The folder (default: :func:`unpack_root`).
    """
    folder = Path(root if root is not None else unpack_root())
    removed: list[Path] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _UNPACK_RE.match(p.name)
        if m and p.is_dir() and not p.is_symlink() and not _running(int(m.group(1)), int(m.group(2))):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def unpack_fmu(fmu: str | os.PathLike) -> str:
    """Unpack ``fmu`` into a new folder under :func:`unpack_root`; the folder's path (the caller removes it).

    Parameters
    ----------
    fmu : str or path
        The FMU file.
    """
    from fmpy import extract

    folder = _new_folder(unpack_root())
    try:
        return str(extract(str(fmu), unzipdir=folder))
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


def new_unpack_folder() -> str:
    """A new, empty folder of this process under :func:`unpack_root` (the caller removes it; after a kill, the
    next unpack does)."""
    return _new_folder(unpack_root())


def _new_folder(root: str) -> str:
    remove_stale_unpacked(root)
    pid = os.getpid()
    return tempfile.mkdtemp(prefix=f"{UNPACK_PREFIX}{pid}-{_start_time(pid)}-", dir=root)


@contextlib.contextmanager
def plain_tempdir() -> Iterator[str]:
    """A block in which ``TMPDIR`` and :mod:`tempfile` point at a new folder of this process under
    :func:`unpack_root` (so what an engine unpacks there is removed after a kill, too); removed at the end."""
    folder = _new_folder(unpack_root())
    old_env, old_tempdir = os.environ.get("TMPDIR"), tempfile.tempdir
    os.environ["TMPDIR"], tempfile.tempdir = folder, folder
    try:
        yield folder
    finally:
        tempfile.tempdir = old_tempdir
        if old_env is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = old_env
        shutil.rmtree(folder, ignore_errors=True)
