"""The native controller FMUs in FMI 3.0: co-simulation and the clocked Scheduled Execution variant, through fmpy.

Checked: fmpy validates both; the same inputs through the FMI 2.0 FMU (fmi2DoStep of te), the FMI 3.0
co-simulation FMU (fmi3DoStep of te) and the clocked FMU (fmi3ActivateModelPartition of the input clock
``sample`` at k te) give the same openings and internals bit for bit; the clocked FMU refuses fmi3DoStep, an
unknown clock and an activation time that goes back; its FMU state repeats a run bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from native_controller_support import FMI3_KINDS, native_controller_fmus  # noqa: F401 - the fixture
from native_support import SANITIZE

pytestmark = pytest.mark.fmu

N = 3
KINDS = FMI3_KINDS


@pytest.fixture(scope="module")
def fmus(native_controller_fmus) -> dict[tuple[str, str], Path]:  # noqa: F811 - the fixture
    if SANITIZE:
        pytest.skip("the FMI 3.0 tests load the FMUs into this process (not with the sanitizers)")
    return native_controller_fmus


def _inputs(steps: int = 120) -> np.ndarray:
    rng = np.random.default_rng(11)
    y = np.clip(np.cumsum(rng.normal(0.0, 0.02, (steps, N)), axis=0) + np.array([1.0, 1.2, 2.5]), 0.0, None)
    return np.column_stack([y, np.tile([2.0, 1.5, 3.0], (steps, 1))])


def _outputs(md) -> list[str]:
    return [v.name for v in md.modelVariables if v.causality == "output"]


def _run2(path: Path, rows: np.ndarray) -> np.ndarray:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier)
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    ins = [vr[f"{b}[{i + 1}]"] for b in ("y", "r") for i in range(N)]
    outs = [vr[n] for n in _outputs(md)]
    got = []
    for k, row in enumerate(rows):
        f.setReal(ins, row.tolist())
        f.doStep(currentCommunicationPoint=float(k), communicationStepSize=1.0)
        got.append(f.getReal(outs))
    f.terminate()
    f.freeInstance()
    return np.array(got)


class Fmu3:
    """A native FMI 3.0 controller FMU through fmpy (FMU3Slave or FMU3ScheduledExecution), log collected."""

    def __init__(self, path: Path, scheduled: bool) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3ScheduledExecution, FMU3Slave

        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.logs: list[str] = []
        self.scheduled = scheduled
        iface = self.md.scheduledExecution if scheduled else self.md.coSimulation
        cls = FMU3ScheduledExecution if scheduled else FMU3Slave
        self.f = cls(guid=self.md.guid, unzipDirectory=extract(str(path)), modelIdentifier=iface.modelIdentifier)
        self.f.instantiate(loggingOn=True, logMessage=self._log)
        self.f.enterInitializationMode(startTime=0.0)
        self.f.exitInitializationMode()
        self.ins = [self.vr[f"{b}[{i + 1}]"] for b in ("y", "r") for i in range(N)]
        self.outs = [self.vr[n] for n in _outputs(self.md)]

    def _log(self, env, status, category, message):  # noqa: ARG002 - fmpy's callback signature
        self.logs.append(message.decode())

    def sample(self, k: int, row: np.ndarray) -> list[float]:
        self.f.setFloat64(self.ins, row.tolist())
        if self.scheduled:
            self.f.activateModelPartition(self.vr["sample"], float(k))
        else:
            self.f.doStep(currentCommunicationPoint=float(k), communicationStepSize=1.0)
        return self.f.getFloat64(self.outs)

    def close(self) -> None:
        self.f.terminate()
        self.f.freeInstance()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("variant", ["3", "3-clocked"])
def test_validates(fmus, kind, variant):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmus[(kind, variant)])) == []


@pytest.mark.parametrize("kind", KINDS)
def test_fmi3_and_clocked_equal_fmi2_bit_for_bit(fmus, kind):
    rows = _inputs()
    ref = _run2(fmus[(kind, "2")], rows)
    for variant, scheduled in (("3", False), ("3-clocked", True)):
        c = Fmu3(fmus[(kind, variant)], scheduled)
        got = np.array([c.sample(k, row) for k, row in enumerate(rows)])
        c.close()
        assert np.array_equal(got, ref), variant


def test_clocked_refusals_and_state(fmus):
    from fmpy.fmi1 import FMICallException

    rows = _inputs(40)
    c = Fmu3(fmus[("fusion", "3-clocked")], scheduled=True)
    for k in range(10):
        c.sample(k, rows[k])
    with pytest.raises(FMICallException):
        c.f.activateModelPartition(c.vr["sample"] + 7, 10.0)
    assert "no clock has value reference" in c.logs[-1]
    with pytest.raises(FMICallException):
        c.f.activateModelPartition(c.vr["sample"], 3.0)
    assert "does not follow the last one" in c.logs[-1]
    import ctypes

    do_step = c.f.dll.fmi3DoStep  # fmpy's Scheduled Execution class has no doStep: the library's entry point
    do_step.restype = ctypes.c_int
    do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_bool, *[ctypes.c_void_p] * 4]
    flags = [ctypes.c_bool() for _ in range(3)]
    last = ctypes.c_double()
    refs = [ctypes.cast(ctypes.byref(x), ctypes.c_void_p) for x in (*flags, last)]
    assert do_step(c.f.component, 10.0, 1.0, False, *refs) == 3
    assert "Scheduled Execution instance" in c.logs[-1]
    state = c.f.getFMUState()
    first = [c.sample(k, rows[k]) for k in range(10, 25)]
    c.f.setFMUState(state)
    assert [c.sample(k, rows[k]) for k in range(10, 25)] == first
    c.f.freeFMUState(state)
    c.close()


@pytest.mark.parametrize("kind", KINDS)
def test_clocked_fmu_runs_without_python_equal_to_fmi2(fmus, kind, tmp_path):
    """The clocked FMU driven by a C host (benchmarks/native_controller_host.c: fmi3ActivateModelPartition per
    tick, no Python in the process): the openings equal the FMI 2.0 FMU's in fmpy bit for bit."""
    import shutil
    import subprocess
    import zipfile

    from fmpy import read_model_description

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    src = Path(__file__).resolve().parent.parent / "benchmarks" / "native_controller_host.c"
    host = tmp_path / "host"
    subprocess.run(
        [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(host), str(src), "-ldl"], check=True
    )
    path = fmus[(kind, "3-clocked")]
    with zipfile.ZipFile(path) as z:
        z.extractall(tmp_path / "fmu")
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    assert [vr[f"{b}[{i + 1}]"] for b in ("y", "r", "u") for i in range(N)] == list(range(3 * N))
    rows = _inputs()
    table = tmp_path / "inputs.txt"
    np.savetxt(table, rows, fmt="%.17g")
    lib = tmp_path / "fmu" / "binaries" / "x86_64-linux" / f"{md.scheduledExecution.modelIdentifier}.so"
    args = ["fmi3se", str(lib), md.guid, str(2 * N), str(len(rows)), str(table), "-1", "1", str(vr["sample"]), "print"]
    proc = subprocess.run([str(host), *args], capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert "python-in-process no" in lines
    got = np.array([[float(x) for x in ln.split()[2:]] for ln in lines if ln.startswith("out ")])
    names = _outputs(read_model_description(str(fmus[(kind, "2")])))
    ref = _run2(fmus[(kind, "2")], rows)[:, [names.index(f"u[{i + 1}]") for i in range(N)]]
    assert np.array_equal(got, ref)
