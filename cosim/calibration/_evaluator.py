"""The closed-loop runs of a calibration: :class:`_Evaluator` runs the PID row for parameter vectors, with a
cache, an evaluation count and (with several workers) a process pool that runs ahead what the search will ask
for next. See :mod:`cosim.calibration`.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing.context import BaseContext
from typing import Any

from fmu_plant.linear import LinearModel

from ..design import design_model
from ..exceptions import CosimError
from ..master import metrics_spec, run_scenario
from ..metrics import run_metrics
from ..scenario import Scenario
from ..workers import pool_initializer
from ._parameters import PARAM_NAMES, apply_parameters
from ._row import _PENALTY, _RUN_ERRORS, pid_row, residuals

__all__ = ["WORKERS_ENV", "default_workers"]


def _row_key(theta: Mapping[str, float], stage: str) -> tuple:
    return (stage, *(round(float(theta[k]), 9) for k in PARAM_NAMES if k in theta))


# the worker processes' scenario and design model (set once per worker by the pool's initializer)
_WORKER: dict[str, Any] = {}


def _init_worker(scenario: Scenario, model: LinearModel) -> None:
    _WORKER["scenario"], _WORKER["model"] = scenario, model


def _row_task(theta: dict[str, float], stage: str) -> tuple[str, object]:
    """One evaluation in a worker: ("ok", row) or ("failed", message) for a run that failed."""
    try:
        return "ok", pid_row(_WORKER["scenario"], theta, stage, _WORKER["model"])
    except _RUN_ERRORS as exc:
        return "failed", str(exc)


def _sum_lu_task(theta: dict[str, float]) -> float:
    """sum L_u of the PID over the whole scenario with the parameters ``theta`` (in a worker or here)."""
    scenario = _WORKER["scenario"]
    full = run_scenario(apply_parameters(scenario, theta), ["pid"], fmu=None)[0].table
    return run_metrics(full, metrics_spec(scenario))["sum_Lu"]


def _mp_context() -> BaseContext:
    """Worker processes forked where the platform can (they start in milliseconds instead of importing the
    package again: a run takes a tenth of a second), else spawned."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else "spawn")


class WorkersSettingError(CosimError, ValueError):
    """:data:`WORKERS_ENV` is not a whole number >= 1 (a user error: the command line exits with status 2)."""


WORKERS_ENV = "WATERFLOOD_CALIBRATION_WORKERS"
"""Environment variable: the worker processes of :func:`~cosim.calibration.calibrate` when it is not given
``workers`` (e.g. 1 on a machine whose cores other jobs use: the runs are short, and speculative runs only pay with
a free core)."""


def default_workers() -> int:
    """Worker processes of :func:`~cosim.calibration.calibrate` by default: :data:`WORKERS_ENV` if set, else the
    cores this process may use."""
    v = os.environ.get(WORKERS_ENV, "").strip()
    if v:
        try:
            n = int(v)
        except ValueError:
            raise WorkersSettingError(
                f"environment variable {WORKERS_ENV} must be an integer >= 1, got {v!r}"
            ) from None
        if n < 1:
            raise WorkersSettingError(f"environment variable {WORKERS_ENV} must be an integer >= 1, got {v!r}")
        return n
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


class _Evaluator:
    """Runs the PID row for parameter vectors, with a cache and an evaluation count; with ``workers > 1`` on a
    process pool, to which :meth:`prefetch` hands the runs the search will ask for next.

    Every run is a pure function of its parameters, so the results (and the search, which asks for them in the
    same order) do not depend on the number of workers; with more than one worker, ``count`` also counts the
    speculative runs whose results the search did not need."""

    def __init__(self, scenario: Scenario, log: Callable[[str], None], workers: int = 1) -> None:
        self.scenario = scenario
        self.cache: dict[tuple, dict[str, float] | None] = {}
        self.count = 0
        self.model = design_model(scenario)
        self.workers = int(workers)
        self._log = log
        self._pool: ProcessPoolExecutor | None = None
        self._pending: dict[tuple, Future] = {}
        self._lock = threading.Lock()
        self._local = threading.local()
        #: ("submit" | "wait", key) in the order this process did them (benchmarks/bench_calibrate.py)
        self.trace: list[tuple[str, tuple]] = []

    # the pool ------------------------------------------------------------------------------------
    def _submit(self, fn: Callable, *args: Any) -> Future:
        if self._pool is None:
            initializer, initargs = pool_initializer(_init_worker, self.scenario, self.model)
            self._pool = ProcessPoolExecutor(  # workers that end with this process (cosim.workers)
                max_workers=self.workers,
                mp_context=_mp_context(),
                initializer=initializer,
                initargs=initargs,
            )
        return self._pool.submit(fn, *args)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def sum_lu(self, theta: dict[str, float]) -> Callable[[], float]:
        """Start the whole-scenario run of :func:`_sum_lu_task` (on the pool if there is one); returns a
        function that waits for its result."""
        self.count += 1
        self.trace += [("submit", ("sum_Lu",)), ("wait", ("sum_Lu",))]
        if self.workers > 1:
            fut = self._submit(_sum_lu_task, dict(theta))
            return lambda: (lambda v: math.nan if v != v else v)(fut.result())
        _init_worker(self.scenario, self.model)
        return lambda: _sum_lu_task(dict(theta))

    # logging: a thread can collect its lines, written later in a fixed order ----------------------
    def log(self, line: str) -> None:
        buf = getattr(self._local, "buffer", None)
        if buf is None:
            self._log(line)
        else:
            buf.append(line)

    def buffered(self, fn: Callable[[], Any]) -> tuple[Any, list[str]]:
        """Run ``fn`` with this thread's log lines collected; returns (its result, the lines)."""
        self._local.buffer = []
        try:
            return fn(), self._local.buffer
        finally:
            self._local.buffer = None

    # the runs -----------------------------------------------------------------------------------
    def prefetch(self, requests: Iterable[tuple[Mapping[str, float], str]]) -> None:
        """Start the runs of ``(theta, stage)`` not done or under way (only with more than one worker)."""
        if self.workers <= 1:
            return
        with self._lock:
            for theta, stage in requests:
                key = _row_key(theta, stage)
                if key not in self.cache and key not in self._pending:
                    self.count += 1
                    self.trace.append(("submit", key))
                    self._pending[key] = self._submit(_row_task, dict(theta), stage)

    def row(self, theta: Mapping[str, float], stage: str) -> dict[str, float] | None:
        key = _row_key(theta, stage)
        with self._lock:
            if key in self.cache:
                return self.cache[key]
            fut = self._pending.get(key)
            if fut is None:
                self.count += 1
                self.trace.append(("submit", key))
                if self.workers > 1:
                    fut = self._pending[key] = self._submit(_row_task, dict(theta), stage)
            self.trace.append(("wait", key))
        if fut is None:
            try:
                row = pid_row(self.scenario, theta, stage, self.model)
            except _RUN_ERRORS as exc:  # an unstable or invalid parameter set must not stop the search
                self.log(f"  run failed for {dict(theta)}: {exc}")
                row = None
        else:
            status, value = fut.result()
            if status == "failed":
                self.log(f"  run failed for {dict(theta)}: {value}")
            # a NaN comes back from a worker as a new float: the metrics' own math.nan again, as in-process
            row = {k: math.nan if v != v else v for k, v in value.items()} if status == "ok" else None
        with self._lock:
            self.cache[key] = row
            self._pending.pop(key, None)
        return row

    def cost(self, theta: Mapping[str, float], stage: str, keys: Sequence[str]) -> float:
        row = self.row(theta, stage)
        res = residuals(row, keys) if row is not None else dict.fromkeys(keys, _PENALTY)
        c = float(sum(v * v for v in res.values()))
        shown = " ".join(f"{k}={float(theta[k]):.4g}" for k in PARAM_NAMES if k in theta)
        self.log(f"  [{self.count:3d}] {stage:<8} {shown}  cost={c:.4g}")
        return c
