"""Running a sweep (:mod:`cosim.sweep_config`): many runs of one scenario on a process pool or a Dask cluster.

::

    client                                         worker (a process of the pool, or a Dask worker)
    build and check every run's scenario
    skip the runs whose file is complete
    submit RunTask(index, scenario, ...)  ----->   run every controller (in-process plant, or the FMU:
                                                   unpacked once per worker, one instance per thread,
                                                   reused with fmi2Reset), Table 3 metrics, the run's
    write runs/run_<i>.parquet whole  <-------     table as Parquet bytes
    ...
    summary.csv, summary.parquet, plots (all files of the summary replaced together)

Nothing assumes a shared file system: the scenario travels in the task, the FMU's bytes once per worker (the
pool's initializer, or one ``scatter`` to the Dask workers), the results come back as bytes and only the
client writes files. A run's results depend only on its task (the scenario's seed comes from the sweep's seed
and the run's index), so the summary is the same whatever the executor, the number of workers or the order in
which the runs finish.

A run's file is written under a temporary name and renamed (:func:`cosim.fileio.atomic_path`): it exists only
when it is complete. Its Parquet key-value metadata (``waterflood.sweep``) holds the run's index, fingerprint
(:attr:`cosim.sweep_config.SweepRun.fingerprint`), varied values and Table 3 metrics, so a restart skips the
runs whose file is there with the same fingerprint and builds the summary from the files alone. A run file of
another sweep (another fingerprint) is refused rather than mixed in.

SIGINT (Ctrl-C) is acted on between two results (:mod:`cosim.interrupts`): the runs in flight are abandoned
(the pool's processes ignore SIGINT and are stopped), every finished run's file is complete and no summary is
written; the same command continues from there.
"""

from __future__ import annotations

import atexit
import concurrent.futures as cf
import contextlib
import dataclasses
import hashlib
import io
import json
import multiprocessing
import os
import pickle
import shutil
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers.exceptions import ControllerError
from fmu_plant.exceptions import PlantError

from .exceptions import CosimError, MasterError
from .fileio import OutputStage, atomic_path, remove_stale_temporaries
from .interrupts import deferred_interrupts, interrupt_point
from .metrics import Table3Spec
from .plant import FmuPlant
from .scenario import Scenario
from .sweep_config import Sweep, SweepError
from .unpack import new_unpack_folder
from .workers import pool_initializer

__all__ = [
    "META_KEY",
    "RunOutput",
    "RunTask",
    "SweepProgress",
    "execute_run",
    "read_run_meta",
    "run_file",
    "run_sweep",
    "spread_table",
    "summary_table",
]

#: Parquet key-value metadata key of a run file
META_KEY = b"waterflood.sweep"
RUNS_DIR = "runs"
_POLL_S = 0.2


@dataclass(frozen=True)
class RunTask:
    """What a worker needs for one run (picklable; no file of the client's machine is read)."""

    index: int
    """The run's index i (0-based)."""
    scenario: Scenario
    """The run's scenario, with its values in place."""
    controllers: tuple[str, ...]
    """The controller kinds to run."""
    spec: Table3Spec
    """The Table 3 windows of the metrics."""
    values: dict[str, Any]
    """The run's values, by key (``"mismatch.gain[2]": 1.13``)."""
    fingerprint: str
    """The sweep's fingerprint (a run file of another sweep is refused)."""
    fmu_digest: str | None = None
    """sha256 of the plant FMU's bytes (the worker has them), None: the in-process plant."""


@dataclass(frozen=True)
class RunOutput:
    """What a worker sends back: the run's table as Parquet bytes (with its metadata) and a little about it."""

    index: int
    """The run's index."""
    parquet: bytes
    """The run's table in the format of ``results.parquet``, its sweep metadata in the schema."""
    meta: dict[str, Any]
    """The run's sweep metadata: index, values, scenario seed, Table 3 metrics per controller."""
    wall_s: float
    """Wall time of the whole run in the worker (controllers, metrics, serialisation), s."""
    worker: str
    """The worker that ran it (host and process)."""
    rss_bytes: int
    """Resident memory of the worker process after the run, bytes (0 where unknown)."""


@dataclass
class SweepProgress:
    """How far a sweep got (read by the command line when it is interrupted)."""

    out: Path
    """The sweep's output folder."""
    total: int
    """Runs of the sweep."""
    done: int = 0
    """Runs finished (this time or before)."""
    skipped: int = 0
    """Runs found finished in ``out`` and not run again."""
    new: int = 0
    """Runs finished this time."""
    finished: bool = False
    """True once every run is done and the summary files are written."""
    outputs: list[Path] = dataclasses.field(default_factory=list)
    """The files written at the end (summary, spread, metadata, plots)."""
    walls: list[float] = dataclasses.field(default_factory=list)
    """Wall time of each new run in its worker, s."""
    rss: dict[str, list[tuple[int, int]]] = dataclasses.field(default_factory=dict)
    """worker -> [(run index, RSS bytes after it)], in the order the results came back."""
    spread: pd.DataFrame | None = None
    """:func:`spread_table` of the summary, once it is written."""


def run_file(out: Path, index: int) -> Path:
    """Where run ``index``'s file is.

    Parameters
    ----------
    out : Path
        The sweep's output folder.
    index : int
        The run's index (0-based).
    """
    return Path(out) / RUNS_DIR / f"run_{index:05d}.parquet"


# ---------------------------------------------------------------------------------------------------
# the worker side
# ---------------------------------------------------------------------------------------------------
class _ReusedFmuPlant(FmuPlant):
    """The plant FMU of one worker thread, instantiated once and reset with fmi2Reset for every run.

    pythonfmu leaks memory with every instantiated instance, so a sweep keeps one instance per worker thread:
    :meth:`start` resets it (fmi2Reset), sets the run's start values and initialises it again; :meth:`close`
    keeps it for the next run; :meth:`dispose` frees it and its unpacked files.
    """

    def start(self, t0, parameters, inputs) -> None:
        if self._fmu is None:
            super().start(t0, parameters, inputs)
            return
        unknown = sorted((set(parameters) | set(inputs)) - set(self.vr))
        if unknown:
            raise MasterError(f"the FMU {self.path.name} has no variable(s) {unknown}")
        self.log.clear()
        self._fmu.reset()
        self._initialise(t0, parameters, inputs)

    def close(self) -> None:
        """Kept for the next run (see :meth:`dispose`)."""

    def dispose(self) -> None:
        super().close()


class _WorkerState:
    """Per worker process: the FMU's bytes (from the pool's initializer), its plants and the fusion weights."""

    def __init__(self) -> None:
        self.blob: bytes | None = None
        self.plants: dict[tuple[str, int], _ReusedFmuPlant] = {}
        self.files: dict[str, Path] = {}
        self.weights: dict[Any, Any] = {}
        self.lock = threading.Lock()
        atexit.register(self.dispose)

    def plant(self, digest: str, blob: bytes | None) -> _ReusedFmuPlant:
        key = (digest, threading.get_ident())
        with self.lock:
            plant = self.plants.get(key)
            if plant is not None:
                return plant
            blob = blob if blob is not None else self.blob
            if blob is None or hashlib.sha256(blob).hexdigest() != digest:
                raise MasterError(f"this worker was not given the plant FMU {digest[:12]} of the task")
            d = Path(new_unpack_folder())  # removed after a kill too, by the next unpack (cosim.unpack)
            path = d / "plant.fmu"
            path.write_bytes(blob)
            plant = _ReusedFmuPlant(path, instance_name=f"sweep-well-{os.getpid()}-{threading.get_ident()}")
            path.unlink()  # unpacked now: the archive is not needed any more
            self.files[f"{digest}-{threading.get_ident()}"] = d
            self.plants[key] = plant
            return plant

    def fusion_weights(self, sc: Scenario, model):
        """The fusion weights of ``sc`` (the optimal ones are computed once per design: they depend only on it)."""
        from .design import fusion_weights

        key: tuple[Any, ...] | bytes = (
            sc.well,
            sc.ground_valve,
            sc.te_s,
            sc.controller_config,
            sc.total_flow_min_at,
            sc.fusion_weights,
        )
        try:
            hash(key)
        except TypeError:
            key = pickle.dumps(key)
        with self.lock:
            if key not in self.weights:
                self.weights[key] = fusion_weights(sc, None, model)
            return self.weights[key]

    def dispose(self) -> None:
        for plant in self.plants.values():
            with contextlib.suppress(Exception):
                plant.dispose()
        self.plants.clear()
        for d in self.files.values():
            shutil.rmtree(d, ignore_errors=True)
        self.files.clear()


_STATE = _WorkerState()


def _init_pool_worker(blob: bytes | None) -> None:
    """The pool's initializer (through :func:`cosim.workers.pool_initializer`: SIGINT left to the client, which
    stops the pool, and a killed client leaves no worker running): the FMU's bytes."""
    _STATE.blob = blob


def _rss_bytes() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _metrics_record(t3: pd.DataFrame) -> dict[str, dict[str, float]]:
    return {str(kind): {str(c): float(v) for c, v in row.items()} for kind, row in t3.iterrows()}


def execute_run(task: RunTask, fmu_blob: bytes | None = None) -> RunOutput:
    """Run every controller of ``task`` (in a worker): the run's table as Parquet bytes and its metrics.

    Parameters
    ----------
    task : RunTask
        The run.
    fmu_blob : bytes, optional
        The plant FMU's bytes (a Dask worker gets them with the task, as a scattered value; a pool worker from
        its initializer); they are unpacked once per worker. None: the in-process plant.
    """
    import pyarrow.parquet as pq

    from .master import design_model, make_plant, run_controller
    from .metrics import table3
    from .results import _arrow_table, combine, run_metadata

    t0 = time.perf_counter()
    sc = task.scenario
    model = design_model(sc)
    fw = _STATE.fusion_weights(sc, model) if "fusion" in task.controllers else None
    results = []
    for kind in task.controllers:
        if task.fmu_digest is None:
            plant = make_plant(sc, None)
        else:
            plant = _STATE.plant(task.fmu_digest, fmu_blob)
            if plant.n_layers != sc.n_layers:
                raise MasterError(
                    f"the plant FMU has {plant.n_layers} layers but run {task.index}'s well has {sc.n_layers}"
                )
        try:
            results.append(run_controller(sc, kind, plant, model, fw if kind == "fusion" else None))
        finally:
            plant.close()
    t3 = table3({r.controller: r.table for r in results}, task.spec)
    meta = {
        "index": task.index,
        "fingerprint": task.fingerprint,
        "scenario_seed": sc.seed,
        "values": task.values,
        "controllers": list(task.controllers),
        "metrics": _metrics_record(t3),
        "weights": None if fw is None else list(fw.weights),
        "plant": "in-process" if task.fmu_digest is None else f"fmu:{task.fmu_digest}",
    }
    # the format of `waterflood run`'s results.parquet (a unit and a description on every field, the run's
    # metadata under "waterflood", no wall-clock column), with the sweep's metadata under META_KEY: a run's
    # file is the same bytes whichever worker wrote it
    table = _arrow_table(combine(results), json.dumps(run_metadata(sc, results), default=str, sort_keys=True))
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), META_KEY: json.dumps(meta).encode()})
    buf = io.BytesIO()
    pq.write_table(table, buf)
    return RunOutput(
        index=task.index,
        parquet=buf.getvalue(),
        meta=meta,
        wall_s=time.perf_counter() - t0,
        worker=f"{socket.gethostname()}:{os.getpid()}",
        rss_bytes=_rss_bytes(),
    )


# ---------------------------------------------------------------------------------------------------
# the client side
# ---------------------------------------------------------------------------------------------------
def read_run_meta(path: Path) -> dict[str, Any] | None:
    """The sweep metadata of a run file, or None if the file is missing, unreadable or not a run file.

    Parameters
    ----------
    path : Path
        A run file (:func:`run_file`).
    """
    import pyarrow.parquet as pq

    try:
        md = pq.read_schema(path).metadata or {}
        meta = json.loads(md[META_KEY].decode("utf-8"))
    except (OSError, KeyError, ValueError, UnicodeDecodeError, TypeError):
        return None
    except Exception:  # pyarrow's own errors (ArrowInvalid: a truncated file) are ValueErrors or OSErrors
        return None
    return meta if isinstance(meta, dict) and "metrics" in meta and "fingerprint" in meta else None


class _PoolExecutor:
    """A local process pool (spawned processes; each gets the FMU's bytes once, in its initializer)."""

    def __init__(self, workers: int, blob: bytes | None) -> None:
        self.workers = workers
        initializer, initargs = pool_initializer(_init_pool_worker, blob, ignore_sigint=True)
        self.pool = cf.ProcessPoolExecutor(
            max_workers=workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=initializer,
            initargs=initargs,
        )

    def submit(self, task: RunTask):
        return self.pool.submit(execute_run, task)

    def wait(self, pending, timeout: float):
        done, _ = cf.wait(pending, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return done

    def close(self, abort: bool) -> None:
        if abort:
            procs = list(getattr(self.pool, "_processes", {}).values())  # stop the runs in flight at once
            self.pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                with contextlib.suppress(Exception):
                    p.terminate()
            for p in procs:
                with contextlib.suppress(Exception):
                    p.join(5)
        else:
            self.pool.shutdown(wait=True)


#: how long :func:`probe_dask_scheduler` waits for the first bytes of the scheduler's handshake, s
DASK_PROBE_TIMEOUT_S = 5.0
# the largest first message (its length comes first) that a Dask handshake can be: a few hundred bytes in fact
_DASK_HANDSHAKE_MAX = 1 << 20


def probe_dask_scheduler(address: str, timeout_s: float | None = None) -> None:
    """Check that a ``tcp://HOST:PORT`` peer speaks Dask's protocol before Dask reads from it.

    A Dask scheduler writes its handshake as soon as a connection is made: an 8-byte little-endian length, then
    that many bytes. Dask's client trusts that length and allocates it, so another kind of server (its first
    bytes read as a length of exabytes) made it fail with a MemoryError. Here the first 8 bytes are read (with
    a timeout) and must give a plausible length; otherwise :class:`SweepError` says what the peer sent.
    Addresses of other schemes (tls://, ucx://, ...) are left to Dask.
    """
    import struct

    scheme, sep, rest = address.partition("://")
    if sep and scheme != "tcp":
        return
    hostport = rest if sep else address
    host, _, port_text = hostport.rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise SweepError(f"--dask {address}: expected 'local' or tcp://HOST:PORT") from None
    wait = DASK_PROBE_TIMEOUT_S if timeout_s is None else timeout_s
    try:
        with socket.create_connection((host or "127.0.0.1", port), timeout=wait) as sock:
            head = b""
            while len(head) < 8:
                chunk = sock.recv(8 - len(head))
                if not chunk:
                    break
                head += chunk
    except TimeoutError:
        raise SweepError(f"--dask {address}: not a Dask scheduler: it sent no handshake within {wait:g} s") from None
    except OSError as exc:
        raise SweepError(f"--dask {address}: cannot reach the scheduler: {exc.strerror or exc}") from None
    if len(head) < 8:
        raise SweepError(f"--dask {address}: not a Dask scheduler: it closed the connection after {head!r}")
    (length,) = struct.unpack("<Q", head)
    if not 0 < length <= _DASK_HANDSHAKE_MAX:
        raise SweepError(
            f"--dask {address}: not a Dask scheduler: its first bytes {head!r} are no Dask handshake "
            f"(they announce {length} bytes)"
        )


class _DaskExecutor:
    """Dask distributed: a LocalCluster of ``workers`` single-threaded processes, or a running scheduler."""

    def __init__(self, address: str, workers: int, blob: bytes | None) -> None:
        try:
            import logging

            from distributed import Client, LocalCluster
        except ImportError:
            raise SweepError("--dask needs dask.distributed: pip install 'waterflood-cosim[dask]'") from None
        self.cluster = None
        if address == "local":
            self.cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",  # a free port (None means the default 8787, taken by a second cluster)
                silence_logs=logging.ERROR,
            )
            self.client = Client(self.cluster)
        else:
            probe_dask_scheduler(address)
            try:
                self.client = Client(address, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise SweepError(f"--dask {address}: cannot reach the scheduler: {exc}") from None
            except Exception as exc:  # a peer that is no Dask scheduler after all (the probe read its first bytes)
                raise SweepError(
                    f"--dask {address}: the peer does not speak Dask's protocol ({type(exc).__name__}: {exc})"
                ) from None
        threads = sum(self.client.nthreads().values())
        if threads < 1:
            self.close(abort=True)
            raise SweepError(f"--dask {address}: the scheduler has no workers")
        self.workers = threads
        self.blob = self.client.scatter(blob, broadcast=True, hash=False) if blob is not None else None

    def submit(self, task: RunTask):
        return self.client.submit(
            execute_run, task, self.blob, pure=False, key=f"waterflood-run-{task.index}-{os.urandom(4).hex()}"
        )

    def wait(self, pending, timeout: float):
        from distributed import wait

        try:
            done, _ = wait(list(pending), timeout=timeout, return_when="FIRST_COMPLETED")
        except TimeoutError:
            return set()
        return done

    def close(self, abort: bool) -> None:  # noqa: ARG002 - the executors' interface (the pool's uses it)
        with contextlib.suppress(Exception):
            self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()


def _plant_digest(fmu: Path | None) -> tuple[str | None, bytes | None]:
    if fmu is None:
        return None, None
    try:
        blob = Path(fmu).read_bytes()
    except OSError as exc:
        raise SweepError(f"cannot read the plant FMU {fmu}: {exc.strerror or exc}") from None
    return hashlib.sha256(blob).hexdigest(), blob


def _fingerprint(run_fp: str, digest: str | None) -> str:
    return hashlib.sha256(f"{run_fp}/{digest or 'in-process'}".encode()).hexdigest()[:16]


def summary_table(sweep: Sweep, metas: list[dict[str, Any]]) -> pd.DataFrame:
    """One row per run: ``run``, ``scenario_seed``, the varied values (lists as JSON), then every Table 3 metric
    of every controller as ``<controller>.<metric>``.

    Parameters
    ----------
    sweep : Sweep
        The sweep (its varied keys and controllers give the columns).
    metas : list of dict
        The sweep metadata of each finished run (:attr:`RunOutput.meta`), any order.
    """
    rows = []
    for meta in sorted(metas, key=lambda m: m["index"]):
        row: dict[str, Any] = {"run": int(meta["index"]), "scenario_seed": int(meta["scenario_seed"])}
        for p in sweep.parameters:
            v = meta["values"][p.key]
            row[p.key] = json.dumps(v) if isinstance(v, list | dict) else v
        for kind in sweep.controllers:
            for name, value in meta["metrics"][kind].items():
                row[f"{kind}.{name}"] = float(value)
        rows.append(row)
    return pd.DataFrame.from_records(rows)


def spread_table(summary: pd.DataFrame, controllers) -> pd.DataFrame:
    """Median and spread of every Table 3 metric per controller over the runs of a summary: one row per
    (controller, metric) with ``median``, ``p10``, ``p90``, ``min``, ``max`` (over the finite values) and
    ``n_nan`` (runs where the metric is undefined, e.g. no step settled).

    Parameters
    ----------
    summary : pandas.DataFrame
        :func:`summary_table`.
    controllers : sequence of str
        The controllers, in the order of the rows.
    """
    from .metrics import SUMMARY_COLUMNS

    rows = []
    for kind in controllers:
        for m in SUMMARY_COLUMNS:
            col = f"{kind}.{m}"
            if col not in summary:
                continue
            v = summary[col].to_numpy(dtype=float)
            f = v[np.isfinite(v)]
            q = np.percentile(f, [10, 50, 90]) if len(f) else [np.nan] * 3
            rows.append(
                {
                    "controller": kind,
                    "metric": m,
                    "median": float(q[1]),
                    "p10": float(q[0]),
                    "p90": float(q[2]),
                    "min": float(f.min()) if len(f) else np.nan,
                    "max": float(f.max()) if len(f) else np.nan,
                    "n_nan": int(len(v) - len(f)),
                }
            )
    return pd.DataFrame.from_records(rows)


def run_sweep(
    sweep: Sweep,
    out: str | os.PathLike,
    runs: int | None = None,
    workers: int | None = None,
    dask: str | None = None,
    fmu: str | os.PathLike | None = None,
    progress: Callable[[int, int], None] | None = None,
    state: SweepProgress | None = None,
    plots: bool = True,
) -> SweepProgress:
    """Run (or continue) ``sweep`` into the folder ``out``.

    Parameters
    ----------
    sweep : Sweep
    out : path
        Output folder: ``runs/run_<i>.parquet`` per run, then ``summary.csv``, ``summary.parquet``,
        ``sweep.json`` and the box plots (:mod:`cosim.sweep_plots`).
    runs : int, optional
        Number of runs (default: the sweep's ``runs``).
    workers : int, optional
        Processes of the local pool, or of the LocalCluster (default: every core).
    dask : str, optional
        "local" (a LocalCluster) or a scheduler address ("tcp://host:port"); default: the local pool.
    fmu : path, optional
        The plant FMU (default: the in-process plant).
    progress : callable, optional
        Called with (runs done, runs) when a run is done (also once at the start).
    state : SweepProgress, optional
        Filled as the sweep goes (for a caller that reports an interrupt).
    plots : bool
        Write the box plots (``metrics_boxplot.png``).

    Returns
    -------
    SweepProgress
        With ``finished`` True and the summary files in ``outputs``.

    Raises
    ------
    SweepError
        A run's scenario is invalid, or ``out`` holds a run file of another sweep.
    MasterError, CosimError
        A run failed (its index in the message); finished runs are kept.
    KeyboardInterrupt
        SIGINT: the finished runs are kept, no summary is written.
    """
    out = Path(out)
    n_runs = sweep.runs if runs is None else runs
    if isinstance(n_runs, bool) or not isinstance(n_runs, int) or n_runs < 1:
        raise SweepError(f"runs must be an integer >= 1, got {n_runs!r}")
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise SweepError(f"workers must be an integer >= 1, got {n_workers!r}")
    digest, blob = _plant_digest(None if fmu is None else Path(fmu))
    state = state or SweepProgress(out=out, total=n_runs)
    state.out, state.total = out, n_runs

    tasks = _tasks(sweep, n_runs, digest)  # every run's scenario is built and checked before any work
    metas, todo = _finished_runs(tasks, out)
    state.skipped = state.done = len(metas)
    if progress is not None:
        progress(state.done, n_runs)

    if todo:
        with deferred_interrupts():  # a Ctrl-C is acted on between two results, never inside a file's write
            executor = (
                _PoolExecutor(min(n_workers, len(todo)), blob) if dask is None else _DaskExecutor(dask, n_workers, blob)
            )
            ok = False
            try:
                _drive(executor, todo, out, metas, state, progress)
                ok = True
            finally:
                executor.close(abort=not ok)
    _write_summary(sweep, [metas[i] for i in range(n_runs)], out, state, digest, plots)
    state.finished = True
    return state


def _tasks(sweep: Sweep, n_runs: int, digest: str | None) -> list[RunTask]:
    """The task of every run: its scenario (built and checked here), metrics and fingerprint."""
    tasks = []
    for i in range(n_runs):
        r = sweep.run(i)
        tasks.append(
            RunTask(
                index=i,
                scenario=r.scenario,
                controllers=sweep.controllers,
                spec=sweep.metrics_spec(r.scenario),
                values=r.values,
                fingerprint=_fingerprint(r.fingerprint, digest),
                fmu_digest=digest,
            )
        )
    return tasks


def _finished_runs(tasks: list[RunTask], out: Path) -> tuple[dict[int, dict[str, Any]], list[RunTask]]:
    """(metadata of the runs already in ``out``, the tasks still to run); stale temporaries are removed.

    Raises
    ------
    SweepError
        A run file in ``out`` belongs to another sweep.
    """
    runs_dir = out / RUNS_DIR
    runs_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(runs_dir, {run_file(out, t.index).name for t in tasks})
    metas: dict[int, dict[str, Any]] = {}
    todo = []
    for t in tasks:
        path = run_file(out, t.index)
        meta = read_run_meta(path) if path.is_file() else None
        if meta is None:
            todo.append(t)
            continue
        if meta.get("fingerprint") != t.fingerprint or meta.get("index") != t.index:
            raise SweepError(
                f"{path} is run {meta.get('index')} of another sweep (fingerprint {meta.get('fingerprint')}, this "
                f"sweep's run {t.index} has {t.fingerprint}): give another --out, or remove {runs_dir}"
            )
        metas[t.index] = meta
    return metas, todo


def _write_summary(
    sweep: Sweep, metas: list[dict[str, Any]], out: Path, state: SweepProgress, digest: str | None, plots: bool
) -> None:
    """``summary.csv``, ``summary.parquet``, ``spread.csv``, the box plots and ``sweep.json``, replaced together."""
    n_runs = len(metas)
    summary = summary_table(sweep, metas)
    with OutputStage(out, manifest="sweep.json") as stage:
        summary.to_csv(stage.path("summary.csv"), index=False)
        summary.to_parquet(stage.path("summary.parquet"), index=False)
        state.spread = spread_table(summary, sweep.controllers)
        state.spread.to_csv(stage.path("spread.csv"), index=False)
        if plots:
            from .sweep_plots import plot_metric_boxes

            plot_metric_boxes(
                summary, sweep.controllers, stage.path("metrics_boxplot.png"), f"{sweep.name}: {n_runs} runs"
            )
        manifest = {
            "sweep": sweep.name,
            "source": sweep.source,
            "scenario": sweep.scenario_file,
            "seed": sweep.seed,
            "runs": n_runs,
            "controllers": list(sweep.controllers),
            "parameters": [p.key for p in sweep.parameters],
            "plant": "in-process" if digest is None else f"fmu:{digest}",
            "files": sorted([*stage.names, "sweep.json"]),
        }
        Path(stage.path("sweep.json")).write_text(json.dumps(manifest, indent=2), encoding="utf-8")
        state.outputs = stage.commit()


def _drive(executor, todo: list[RunTask], out: Path, metas: dict, state: SweepProgress, progress) -> None:
    """Keep at most two runs per worker in flight; write each result as it comes back."""
    queue = list(reversed(todo))
    pending: dict[Any, RunTask] = {}
    limit = 2 * executor.workers
    while queue or pending:
        while queue and len(pending) < limit:
            task = queue.pop()
            pending[executor.submit(task)] = task
        for fut in executor.wait(set(pending), _POLL_S):
            task = pending.pop(fut)
            try:
                result: RunOutput = fut.result()
            except cf.process.BrokenProcessPool as exc:
                raise MasterError(
                    f"a worker process died during run {task.index} ({exc}); the finished runs are kept, "
                    "run the same command again to continue"
                ) from None
            except (CosimError, ControllerError, PlantError) as exc:  # a run that failed: say which
                raise MasterError(f"run {task.index} ({task.scenario.source}): {exc}") from None
            with atomic_path(run_file(out, result.index)) as tmp:
                tmp.write_bytes(result.parquet)
            metas[result.index] = result.meta
            state.done += 1
            state.new += 1
            state.walls.append(result.wall_s)
            state.rss.setdefault(result.worker, []).append((result.index, result.rss_bytes))
            if progress is not None:
                progress(state.done, state.total)
            interrupt_point()
        interrupt_point()
