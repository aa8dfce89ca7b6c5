"""Worker processes that end with their parent: the one mechanism of every process pool of the project.

A process pool's workers (``concurrent.futures.ProcessPoolExecutor``) are not told when the parent is killed
(SIGKILL, or SIGTERM with Python's default disposition): they wait for work forever. Each worker started through
:func:`pool_initializer` watches the read end of the pipe that only its parent holds open
(``multiprocessing.parent_process().sentinel``): it becomes readable when the parent has ended, whatever ended
it, and the worker then ends at once (``os._exit``; the runs queued for it would be lost anyway).

Used by the sweep's local pool (:mod:`cosim.sweep`), the calibration's pool (:mod:`cosim.calibration`) and the
wave-code throughput pool (:mod:`cosim.wavecode.throughput`).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from collections.abc import Callable
from typing import Any

__all__ = ["pool_initializer", "watch_parent"]


def _wait_for_parent(sentinel: Any) -> None:
    from multiprocessing.connection import wait

    wait([sentinel])  # readable once the parent process has ended
    os._exit(1)


def watch_parent() -> bool:
    """In a worker process: end this process when its parent has ended. False where there is no parent to
    watch (not a multiprocessing child)."""
    parent = multiprocessing.parent_process()
    if parent is None or parent.sentinel is None:
        return False
    threading.Thread(target=_wait_for_parent, args=(parent.sentinel,), daemon=True, name="watch-parent").start()
    return True


def _initialize(ignore_sigint: bool, init: Callable[..., Any] | None, *args: Any) -> None:
    if ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    watch_parent()
    if init is not None:
        init(*args)


def pool_initializer(
    init: Callable[..., Any] | None = None, *args: Any, ignore_sigint: bool = False
) -> tuple[Callable[..., None], tuple[Any, ...]]:
    """``(initializer, initargs)`` for a process pool whose workers end with their parent and then run
    ``init(*args)`` (a module-level function, picklable); ``ignore_sigint`` leaves Ctrl-C to the parent (which
    stops the pool).

    Parameters
    ----------
    init : callable, optional
        Run in each worker after its set-up (a module-level function, picklable).
    *args
        Its arguments.
    ignore_sigint : bool
        The workers ignore SIGINT (the parent stops the pool).
    """
    return _initialize, (ignore_sigint, init, *args)
