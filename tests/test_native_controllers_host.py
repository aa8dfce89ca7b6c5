"""The native controller FMUs in the project's C host (tests/fmi_c_host.c): no Python in the process.

Checked, each in a child process: every entry point abused from C through FMI 2.0 and FMI 3.0 (NULL pointers,
unknown value references, NaN and infinity, wrong array lengths, out-of-order calls, bad state bytes: a table of
expected statuses, and the instance steps again afterwards), FMU states with their bytes changed at every
position of the fixed fields and at the value slots (checksum recomputed, so the content checks are what answers),
each restored and stepped (refused or run, never a crash); under ``make test-native-sanitize`` with
AddressSanitizer and UBSan; and a run of recorded inputs whose outputs equal those of the same FMU in fmpy bit for
bit, with no Python in the host.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from native_controller_support import native_controller_fmus, native_form_fmus  # noqa: F401 - the fixtures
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


def _unpack(fmu: Path, folder: Path, version: str = "2") -> tuple[Path, str, dict[str, int]]:
    from fmpy import read_model_description

    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
    md = read_model_description(str(fmu))
    platform = "linux64" if version == "2" else "x86_64-linux"
    lib = folder / "binaries" / platform / f"{md.coSimulation.modelIdentifier}.so"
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


#: the state-feedback fusion (its FMU state holds the decoupler's model state) and the blend (its MPC's prediction
#: corrected with the blended opening): the other forms' FMUs (tests/native_controller_support.py, FORMS)
FORMS = ("fusion-state_feedback", "fusion-blend")


@pytest.mark.parametrize("kind", [*KINDS, *FORMS])
def test_every_entry_point_abused_from_c(host, native_controller_fmus, native_form_fmus, kind, tmp_path):  # noqa: F811
    built = native_form_fmus if kind in FORMS else native_controller_fmus
    lib, guid, vr = _unpack(built[(kind, "2")], tmp_path)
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


#: the FMI 3.0 abuse table: the FMI 2.0 one, and nValues that do not match the value references
EXPECTED_FMI3 = {**EXPECTED, "wrong-nvalues": 3, "wrong-nvalues-set": 3}


@pytest.mark.parametrize("kind", ["pid", "fusion"])
def test_every_entry_point_abused_from_c_fmi3(host, native_controller_fmus, kind, tmp_path):  # noqa: F811
    lib, guid, vr = _unpack(native_controller_fmus[(kind, "3")], tmp_path, "3")
    proc = subprocess.run(
        [str(host), "--abuse", "3", str(lib), guid, str(vr["y[1]"]), str(vr["u[1]"])],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", "WF_TIME_VR": str(vr["time"]), **sanitizer_env()},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    got = dict(re.findall(r"^([a-z0-9-]+) (-?\d+)$", proc.stdout, re.M))
    assert {k: int(got.get(k, -99)) for k in EXPECTED_FMI3} == EXPECTED_FMI3
    assert all(0 <= int(v) <= 4 for v in got.values())
    assert "y[1]: expected a finite value, got nan; value not applied" in proc.stdout
    assert proc.stdout.rstrip().endswith("exit")


_HEADER = 32  # magic, hash of the variable table, size, FNV-1a checksum of the payload: four 64-bit words


def _fnv1a(rows: np.ndarray) -> np.ndarray:
    """FNV-1a 64 of every row of a uint8 matrix (the checksum of the native controller's state payload)."""
    h = np.full(rows.shape[0], 0xCBF29CE484222325, dtype=np.uint64)
    prime = np.uint64(0x100000001B3)
    with np.errstate(over="ignore"):
        for col in rows.T:
            h = (h ^ col.astype(np.uint64)) * prime
    return h


def _mutated_states(blob: bytes) -> list[bytes]:
    """The saved state with its payload changed, checksum recomputed: every byte of the fixed fields (phase,
    flags, times, sample counts: the first 64 bytes) to each of 0x00, 0xFF, 0x7F, 0x80 and its bit 0 flipped;
    every 8-byte value slot of the first 2 kB (the variables, the PID's state) and the last 1 kB (the MPC's
    prediction index, last inputs, the cascade's branches, the state-feedback decoupler's model state) and 200
    slots spread over the rest (the prediction) to NaN, +inf, -inf, 1e308, -1 and 2^62 as integers, one class per
    slot in turn; every header byte flipped (unsealed); the state cut short and padded."""
    head, body = blob[:_HEADER], np.frombuffer(blob[_HEADER:], dtype=np.uint8)
    n = body.size
    rows = []
    for at in range(min(64, n)):
        for cls in (0x00, 0xFF, 0x7F, 0x80, body[at] ^ 1):
            r = body.copy()
            r[at] = cls
            rows.append(r)
    words = [
        np.array([np.nan]).view(np.uint8),
        np.array([np.inf]).view(np.uint8),
        np.array([-np.inf]).view(np.uint8),
        np.array([1e308]).view(np.uint8),
        np.array([-1], dtype=np.int64).view(np.uint8),
        np.array([1 << 62], dtype=np.int64).view(np.uint8),
    ]
    slots = range(16, n - 7, 8)  # every slot of the first 2 kB and the last 1 kB, 200 spread over the middle
    middle = [a for a in slots if 2048 <= a < n - 1024]
    picked = [a for a in slots if a < 2048 or a >= n - 1024] + middle[:: max(1, len(middle) // 200)]
    for k, at in enumerate(picked):
        r = body.copy()
        r[at : at + 8] = words[k % len(words)]
        rows.append(r)
    mat = np.stack(rows)
    sums = _fnv1a(mat)
    out = []
    for r, h in zip(mat, sums, strict=True):
        out.append(head[:24] + int(h).to_bytes(8, "little") + r.tobytes())
    for at in range(_HEADER):
        b = bytearray(blob)
        b[at] ^= 0x10
        out.append(bytes(b))
    out += [blob[: _HEADER + n // 2], blob[:_HEADER], blob + b"\0" * 8]
    return out


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "version"),
    [("pid", "2"), ("mpc", "2"), ("fusion", "2"), ("fusion", "3"), ("fusion-state_feedback", "2"),
     ("fusion-state_feedback", "3")],
)  # fmt: skip
def test_mutated_states_never_crash(host, native_controller_fmus, native_form_fmus, kind, version, tmp_path):  # noqa: F811
    """Each mutated state through deserialise, set and step: answered with a status (OK or Error; a refused
    state changes nothing), never a crash (nor, under ``make test-native-sanitize``, a read out of bounds or an
    undefined conversion); the saved state itself restores, and the instance steps on after them all."""
    built = native_form_fmus if kind in FORMS else native_controller_fmus
    lib, guid, vr = _unpack(built[(kind, version)], tmp_path / "fmu", version)
    env = {"PATH": "/usr/bin:/bin", **({"WF_TIME_VR": str(vr["time"])} if version == "3" else {}), **sanitizer_env()}
    good = tmp_path / "good.state"
    args = [version, str(lib), guid, str(vr["y[1]"])]
    proc = subprocess.run([str(host), "--save-state", *args, str(good)], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    blob = good.read_bytes()
    assert _fnv1a(np.frombuffer(blob[_HEADER:], dtype=np.uint8)[None, :])[0] == int.from_bytes(blob[24:32], "little")
    states = [blob, *_mutated_states(blob), blob]
    table = tmp_path / "states.bin"
    table.write_bytes(b"".join(len(s).to_bytes(4, "little") + s for s in states))
    proc = subprocess.run([str(host), "--load-states", *args, str(table)], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, f"the host died ({proc.returncode}): {proc.stdout[-2000:]} {proc.stderr[-3000:]}"
    rows = [ln.split() for ln in proc.stdout.splitlines() if ln.startswith("state ")]
    assert len(rows) == len(states)
    for good_row in (rows[0], rows[-1]):
        assert good_row[3] == "0" and good_row[5] == "0" and good_row[7] == "0", good_row
    for r in rows:
        assert r[3] in ("0", "3"), r  # deserialise: OK or Error, never a crash or Fatal
        assert r[5] in ("-1", "0") and r[7] in ("-1", "0", "1", "2", "3"), r  # an accepted state sets and steps
    refused = sum(r[3] == "3" for r in rows)
    assert refused >= 5 * 16 + _HEADER + 3, refused  # at least the phase, the flags, the header and the lengths
    assert "alive 0" in proc.stdout.splitlines()
