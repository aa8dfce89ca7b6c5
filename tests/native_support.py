"""Shared pieces of the native plant tests: the FMUs (built once per test run), an FMI 3.0 runner through fmpy.

Import the fixtures into a test module (``from native_support import native_fmus``) to use them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

#: Set to 1 to build the native FMUs' linux64 binaries with -fsanitize=address,undefined (make test-native-sanitize);
#: the child processes that load them then get the sanitizer runtimes preloaded (:func:`sanitizer_env`).
SANITIZE = os.environ.get("WATERFLOOD_NATIVE_SANITIZE") == "1"


def _build(folder: Path) -> dict[str, Path]:
    from fmu_plant.native import build_native_fmu
    from fmu_plant.params import load_well

    well = load_well()
    return {v: build_native_fmu(folder, well, v, ("linux64",), sanitize=SANITIZE) for v in ("2", "3")}


@pytest.fixture(scope="session")
def native_fmus(shared_build) -> dict[str, Path]:
    """``{"2": path, "3": path}``: the native plant FMUs of the paper's well for linux64, built once per run."""
    return shared_build("native-fmus-asan" if SANITIZE else "native-fmus", _build)


def sanitizer_env() -> dict[str, str]:
    """Environment for a process that loads a sanitized native FMU: the runtimes preloaded, leaks not checked
    (the interpreter's own allocations are not ours), every report fatal."""
    if not SANITIZE:
        return {}
    import subprocess

    libs = []
    for name in ("libasan.so", "libubsan.so"):
        out = subprocess.run(["cc", f"-print-file-name={name}"], capture_output=True, text=True).stdout.strip()
        if out and os.path.isabs(out):
            libs.append(os.path.realpath(out))
    return {
        "LD_PRELOAD": " ".join(libs),
        "ASAN_OPTIONS": "detect_leaks=0:abort_on_error=1:halt_on_error=1",
        "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1",
    }


class Fmu3Run:
    """A native FMI 3.0 FMU through fmpy's FMU3Slave, with the log collected; arrays by their base name."""

    def __init__(self, path: Path, unzip_dir: str | None = None, start: float = 0.0) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave

        self.md = read_model_description(str(path))
        self.dir = unzip_dir or extract(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.logs: list[tuple[int, str]] = []
        self.fmu = FMU3Slave(
            guid=self.md.guid, unzipDirectory=self.dir, modelIdentifier=self.md.coSimulation.modelIdentifier
        )

        def log(env: Any, status: int, category: bytes, message: bytes) -> None:
            self.logs.append((int(status), message.decode("utf-8")))

        self._log = log
        self.fmu.instantiate(loggingOn=True, logMessage=log)
        self.fmu.enterInitializationMode(startTime=start)
        self.fmu.exitInitializationMode()

    def size(self, name: str) -> int:
        v = self.vars[name]
        return int(v.dimensions[0].start) if v.dimensions else 1

    def set(self, name: str, values) -> None:
        vals = [float(x) for x in (values if isinstance(values, list | tuple) else [values])]
        self.fmu.setFloat64([self.vars[name].valueReference], vals)

    def get(self, name: str) -> list[float]:
        return list(self.fmu.getFloat64([self.vars[name].valueReference], nValues=self.size(name)))

    def step(self, t: float, h: float) -> int:
        from fmpy.fmi1 import FMICallException

        try:
            self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except FMICallException as exc:
            return int(exc.status)
        return 0

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()
