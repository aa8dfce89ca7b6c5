"""The native controller FMUs in the project's C host (tests/fmi_c_host.c): no Python in the process.

Checked, each in a child process: every entry point abused from C (NULL pointers, unknown value references, NaN
and infinity, out-of-order calls, bad state bytes: a table of expected statuses, and the instance steps again
afterwards; under ``make test-native-sanitize`` with AddressSanitizer and UBSan), and a run of recorded inputs
whose outputs equal those of the same FMU in fmpy bit for bit, with no Python in the host.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from native_controller_support import native_controller_fmus  # noqa: F401 - the fixture
from native_support import SANITIZE, sanitizer_env

pytestmark = pytest.mark.fmu

N = 3
KINDS = ("pid", "mpc", "fusion")


@pytest.fixture(scope="module")
def fmus(native_controller_fmus) -> dict[str, Path]:  # noqa: F811 - the fixture
    return {k: native_controller_fmus[(k, "2")] for k in KINDS}


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    out = tmp_path_factory.mktemp("host") / "fmi_c_host"
    src = Path(__file__).with_name("fmi_c_host.c")
    subprocess.run(
        [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(out), str(src), "-ldl", "-lm"], check=True
    )
    return out


def _unpack(fmu: Path, folder: Path) -> tuple[Path, str, dict[str, int]]:
    from fmpy import read_model_description

    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
    md = read_model_description(str(fmu))
    lib = folder / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    return lib, md.guid, {v.name: v.valueReference for v in md.modelVariables}


#: what each abuse of fmi_c_host --abuse must answer (0 OK, 2 Discard, 3 Error); the input is y[1], the output u[1]
EXPECTED = {
    "null-component-get": 3,
    "null-component-step": 3,
    "null-vr-array": 3,
    "null-value-array": 3,
    "zero-values": 0,
    "unknown-vr": 3,
    "unknown-vr-in-list": 3,
    "nan": 3,
    "inf": 3,
    "range": 0,  # 1.5 m3/h is a valid flow
    "set-output": 3,
    "step-discarded": 0,  # refused values were not applied: the step runs with the last valid ones
    "step-nan": 2,
    "step-negative": 2,
    "step-gap": 2,
    "step-huge": 2,  # more than 10000 samples in one step
    "exit-again": 3,
    "unknown-log-category": 3,
    "get-state-null": 3,
    "state-size-null": 3,
    "serialize-short": 3,
    "serialize-null": 3,
    "deserialize-null": 3,
    "deserialize-empty": 3,
    "deserialize-short": 3,
    "deserialize-flipped": 3,
    "deserialize-padded": 3,
    "set-state-null": 3,
    "get-state": 0,
    "serialize": 0,
    "deserialize": 0,
    "set-state": 0,
    "step-after-terminate": 3,
    "set-after-terminate": 3,
    "terminate-again": 3,
    "reset": 0,
    "alive": 0,
}


@pytest.mark.parametrize("kind", KINDS)
def test_every_entry_point_abused_from_c(host, fmus, kind, tmp_path):
    lib, guid, vr = _unpack(fmus[kind], tmp_path)
    proc = subprocess.run(
        [str(host), "--abuse", "2", str(lib), guid, str(vr["y[1]"]), str(vr["u[1]"])],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", **sanitizer_env()},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    got = dict(re.findall(r"^([a-z0-9-]+) (-?\d+)$", proc.stdout, re.M))
    assert {k: int(got.get(k, -99)) for k in EXPECTED} == EXPECTED
    assert all(0 <= int(v) <= 4 for v in got.values())
    assert "stepping" in proc.stdout or "not allowed" in proc.stdout  # the refused calls say why


@pytest.mark.parametrize("kind", KINDS)
def test_c_host_run_equals_fmpy_without_python(host, fmus, kind, tmp_path):
    """The same inputs through the C host and through fmpy: every output bit for bit; no Python in the host."""
    lib, guid, vr = _unpack(fmus[kind], tmp_path)
    rng = np.random.default_rng(7)
    steps = 200
    y = np.clip(np.cumsum(rng.normal(0.0, 0.02, (steps, N)), axis=0) + np.array([1.0, 1.2, 2.5]), 0.0, None)
    r = np.tile([2.0, 1.5, 3.0], (steps, 1))
    rows = np.column_stack([np.arange(steps), np.ones(steps), y, r])
    table = tmp_path / "inputs.txt"
    np.savetxt(table, rows, fmt="%.17g")
    ins = ",".join(str(vr[f"{b}[{i + 1}]"]) for b in ("y", "r") for i in range(N))
    out_names = [f"u[{i + 1}]" for i in range(N)] + {
        "pid": ["pid.i[2]"],
        "mpc": ["mpc.qp_iter", "mpc.y_end[3]"],
        "fusion": ["r_c[1]", "mpc.u_m[2]", "pid.i[3]"],
    }[kind]
    outs = ",".join(str(vr[n]) for n in out_names)
    proc = subprocess.run(
        [str(host), "--run", "2", str(lib), guid, ins, outs, str(len(out_names)), str(table)],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", **sanitizer_env()},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert "python-in-process no" in lines
    host_out = np.array([[float(x) for x in ln.split()[2:]] for ln in lines if ln.startswith("out ")])
    if SANITIZE:  # a sanitized library loads only where the sanitizer runtime came first
        return
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmus[kind]))
    fmu = FMU2Slave(guid=guid, unzipDirectory=extract(str(fmus[kind])), modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    in_refs = [int(x) for x in ins.split(",")]
    out_refs = [vr[n] for n in out_names]
    ref = []
    for k in range(steps):
        fmu.setReal(in_refs, rows[k, 2:].tolist())
        fmu.doStep(currentCommunicationPoint=float(k), communicationStepSize=1.0)
        ref.append(fmu.getReal(out_refs))
    fmu.terminate()
    fmu.freeInstance()
    ref = np.array(ref)
    assert host_out.shape == ref.shape
    assert np.array_equal(host_out, ref)
