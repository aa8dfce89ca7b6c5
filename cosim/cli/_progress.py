"""Progress bars on stderr (tqdm, imported when a bar is made): one per controller of a run, the trials of a
throughput search, the runs of a sweep."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

__all__ = ["run_progress", "search_progress", "sweep_progress"]


def run_progress(_kinds: list[str], n_steps: int, enabled: bool) -> Callable[[str, int], None]:
    """The progress callback of a run: ``update(kind, k)``, one bar per controller kind, made at its first step.

    Parameters
    ----------
    _kinds : list of str
        The run's controller kinds (the bars are made as the kinds start; a replacement of this function may use
        them).
    n_steps : int
        Samples of each controller's run.
    enabled : bool
        False: the callback does nothing.
    """
    from tqdm import tqdm

    bars: dict[str, Any] = {}

    def update(kind: str, k: int) -> None:
        if not enabled:
            return
        bar = bars.get(kind)
        if bar is None:
            bar = bars[kind] = tqdm(total=n_steps, desc=f"{kind:>8}", unit="step", leave=True, file=sys.stderr)
        bar.update(k - bar.n)
        if k >= n_steps:
            bar.close()

    return update


def search_progress(n: int, enabled: bool) -> Callable[[int, int], None] | None:
    """A progress bar of the throughput search's ``n`` trials on stderr (None when not wanted)."""
    if not enabled:
        return None
    from tqdm import tqdm

    bar = tqdm(total=n, desc="  trials", unit="trial", file=sys.stderr)

    def update(done: int, total: int) -> None:
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return update


def sweep_progress(enabled: bool, name: str) -> Callable[[int, int], None]:
    """The progress callback of a sweep: ``update(done, total)``, one bar (named ``name``) made at the first call,
    so that a continued sweep starts at the runs already done."""
    from tqdm import tqdm

    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if not enabled:
            return
        if bar is None:
            bar = tqdm(total=total, initial=done, desc=name, unit="run", leave=True, file=sys.stderr)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return update
