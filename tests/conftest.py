"""Shared fixtures: the paper's well and the built FMU (built once per test session into a temp folder)."""

from __future__ import annotations

import fcntl
import os
import pickle
import shutil
import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from fmu_plant.params import DEFAULT_WELL_FILE, load_well


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    """Python's own SIGINT handler in the test process, also when the suite starts with SIGINT ignored.

    A background job of a shell (``make test &``) or ``nohup`` starts with SIGINT ignored, and an ignored signal
    stays ignored in every child process; the interrupt tests send SIGINT to this process, to FMUs stepped in
    it and to the command-line runs and sweep workers they start, and check what each does with it. Restoring the
    default handler here (it is Ctrl-C's KeyboardInterrupt) makes them test what a user at a terminal gets.
    """
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    """Keep hypothesis' cache in pytest's temporary folder, not in the working directory."""
    from hypothesis.configuration import set_hypothesis_home_dir

    set_hypothesis_home_dir(config._tmp_path_factory.getbasetemp() / "hypothesis")
    # the weight cache of controllers.weights (also of the command-line runs the tests start) stays in here too
    os.environ["WATERFLOOD_CACHE_DIR"] = str(config._tmp_path_factory.getbasetemp() / "cache")


@pytest.fixture(scope="session")
def well():
    """The paper's 3-layer well (fmu_plant/wells/paper_3layer.toml)."""
    return load_well(DEFAULT_WELL_FILE)


@pytest.fixture(scope="session")
def shared_build(tmp_path_factory) -> Callable[[str, Callable[[Path], Any]], Any]:
    """``build(key, make)``: ``make(folder)`` run once per test run for each key, its result shared.

    FMU builds are the costly fixtures of the suite; with pytest-xdist every worker process would build each
    one again. The folder lies in the run's temporary folder, shared by its workers (a lock file makes the
    others wait for the first builder); in a run without workers it is the session's own temporary folder. A
    build that fails leaves no result, and the next caller builds again.
    """
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the run's folder: each worker's basetemp is a folder inside it
    root = root / "shared-builds"
    root.mkdir(exist_ok=True)

    def build(key: str, make: Callable[[Path], Any]) -> Any:
        folder, result = root / key, root / f"{key}.result.pickle"
        with open(root / f"{key}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file is closed
            if not result.exists():
                shutil.rmtree(folder, ignore_errors=True)
                folder.mkdir()
                tmp = result.with_suffix(".tmp")
                tmp.write_bytes(pickle.dumps(make(folder)))
                tmp.replace(result)
            return pickle.loads(result.read_bytes())

    return build


@pytest.fixture(scope="session")
def built_fmu(shared_build):
    """Path of a freshly built LayeredInjectionWell.fmu (3 layers), built once per test run."""
    from fmu_plant.build import build_fmu

    return shared_build("plant-fmu", build_fmu)


@pytest.fixture(scope="session")
def controller_fmus_of(shared_build):
    """``fmus(name)``: ``{kind: path}`` of the four controller FMUs of the shipped scenario ``name``, built once
    per test run (:func:`cosim.controller_fmus.build_scenario_fmus` with the scenario's own settings)."""

    def fmus(name: str) -> dict[str, Path]:
        from cosim.controller_fmus import build_scenario_fmus
        from cosim.scenario import load_scenario

        return shared_build(f"controller-fmus-{name}", lambda folder: build_scenario_fmus(load_scenario(name), folder))

    return fmus


class FmuRun:
    """A built FMU instantiated through fmpy's FMU2Slave, with the log messages collected.

    ``step`` returns the fmi2Status of fmi2DoStep (0 ok, 2 discard, 3 error) instead of raising.
    """

    def __init__(self, path, unzip_dir=None, name="inst", start=0.0, parameters=None):
        from ctypes import byref

        from fmpy import calloc, extract, free, read_model_description
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )
        from fmpy.logging import addLoggerProxy

        self.md = read_model_description(str(path))
        self.dir = unzip_dir or extract(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.logs: list[tuple[int, str]] = []

        def _log(component, instance, status, category, message):
            self.logs.append((int(status), message.decode("utf-8")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        self._cb, self._log_fn = cb, _log
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.fmu.setupExperiment(startTime=start)
        self.fmu.enterInitializationMode()
        for k, v in (parameters or {}).items():
            self.set(**{k: v})
        self.fmu.exitInitializationMode()

    def set(self, **values):
        names = list(values)
        self.fmu.setReal([self.vr[n] for n in names], [float(values[n]) for n in names])

    def set_inputs(self, beta):
        self.fmu.setReal([self.vr[f"beta[{i + 1}]"] for i in range(len(beta))], [float(b) for b in beta])

    def get(self, *names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def step(self, t, h):
        from fmpy.fmi1 import FMICallException

        try:
            self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except FMICallException as exc:
            return exc.status
        return 0

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.fixture
def fmu_run(built_fmu):
    """Factory of FmuRun instances of the built FMU, all closed at the end of the test."""
    from fmpy import extract

    unzip = extract(str(built_fmu))
    runs = []

    def make(path=None, **kwargs):
        """An instance of the session's FMU, or of the FMU at ``path``."""
        run = FmuRun(built_fmu, unzip_dir=unzip, **kwargs) if path is None else FmuRun(path, **kwargs)
        runs.append(run)
        return run

    yield make
    for r in runs:
        r.close()
