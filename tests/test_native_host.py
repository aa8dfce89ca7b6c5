"""The native plant FMUs in the project's C host (tests/fmi_c_host.c): no Python in the process.

* the 1200 s paper scenario's openings (the fusion controller's commands, with the scenario's pump and layer
  disturbances) through both native FMUs in the C host, whose memory maps hold no libpython: every output equals
  the pythonfmu plant's, stepped through fmpy with the same inputs, to 1e-9;
* every entry point abused from C (NULL pointers, unknown value references, wrong array lengths, NaN and
  infinity, calls out of order, bad state bytes): the FMI status the standard asks for, no crash, and the
  instance steps again afterwards (under ``make test-native-sanitize`` with AddressSanitizer and UBSan);
* unpack paths with a space, "ü", "#" and "%": the FMUs load and step through fmpy and the C host.
"""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from native_support import SANITIZE, Fmu3Run, native_fmus, sanitizer_env

from fmu_plant.variables import variable_table

__all__ = ["native_fmus"]

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

N = 3
OUTPUTS = [s.name for s in variable_table(N) if s.kind == "output"]
INPUT_NAMES = ["beta[1]", "beta[2]", "beta[3]", "beta0", "pump_H0", "b[1]", "b[2]", "b[3]"]
ERROR, DISCARD, OK, WARNING = 3, 2, 0, 1


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    out = tmp_path_factory.mktemp("host") / "fmi_c_host"
    src = Path(__file__).with_name("fmi_c_host.c")
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2"]
    subprocess.run([cc, *flags, "-o", str(out), str(src), "-ldl", "-lm"], check=True)
    return out


def _unpack(fmu: Path, folder: Path) -> tuple[Path, str]:
    """The FMU unpacked into ``folder``: its binary for this machine and its GUID / instantiation token."""
    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
        md = ET.fromstring(z.read("modelDescription.xml"))
    v3 = md.get("fmiVersion") == "3.0"
    lib = folder / "binaries" / ("x86_64-linux" if v3 else "linux64") / "LayeredInjectionWell.so"
    return lib, md.get("instantiationToken" if v3 else "guid")


def _vrs(version: str) -> tuple[str, str, int]:
    """INPUT_VRS, OUTPUT_VRS and the number of output values for the C host."""
    specs = variable_table(N)
    vr = {s.name: k for k, s in enumerate(specs)}
    if version == "2":
        return ",".join(str(vr[n]) for n in INPUT_NAMES), ",".join(str(vr[n]) for n in OUTPUTS), len(OUTPUTS)
    ins = [vr["beta[1]"], vr["beta0"], vr["pump_H0"], vr["b[1]"]]
    outs = sorted({vr[f"{n.split('[')[0]}[1]"] if "[" in n else vr[n] for n in OUTPUTS})
    return ",".join(map(str, ins)), ",".join(map(str, outs)), len(OUTPUTS)


@pytest.fixture(scope="module")
def paper_openings(shared_build) -> np.ndarray:
    """Rows ``t h beta[1..3] beta0 pump_H0 b[1..3]`` of the 1200 s paper scenario (fusion control): the commands
    the controller gave and the scenario's disturbances."""

    def make(folder: Path) -> np.ndarray:
        from cosim.master import run_scenario
        from cosim.scenario import load_scenario

        sc = load_scenario("paper_flow_control")
        df = run_scenario(sc, ["fusion"], fmu=None)[0].table
        well = sc.plant
        rows = []
        for _, r in df.iterrows():
            b = list(well.b_MPa)
            b[1] = r["par.b[2]"]
            rows.append([r["time"], sc.te_s, r["u[1]"], r["u[2]"], r["u[3]"], well.beta0_init, r["par.pump_H0"], *b])
        return np.array(rows)

    return shared_build("native-paper-openings", make)


def _reference(fmu_run, rows: np.ndarray) -> np.ndarray:
    run = fmu_run()
    out = []
    for row in rows:
        run.set(**dict(zip(INPUT_NAMES, row[2:], strict=True)))
        assert run.step(row[0], row[1]) == 0
        out.append(run.get(*OUTPUTS))
    return np.array(out)


def _host_run(host, lib, token, version, rows, tmp_path, repeat=1):
    table = tmp_path / f"openings-{version}.txt"
    np.savetxt(table, rows, fmt="%.17g")
    ins, outs, nv = _vrs(version)
    proc = subprocess.run(
        [str(host), "--run", version, str(lib), token, ins, outs, str(nv), str(table), str(repeat)],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", **sanitizer_env()},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout.splitlines()


@pytest.mark.parametrize("version", ["2", "3"])
def test_c_host_runs_the_paper_openings_without_python(fmu_run, host, native_fmus, paper_openings, version, tmp_path):
    lib, token = _unpack(native_fmus[version], tmp_path / "fmu")
    lines = _host_run(host, lib, token, version, paper_openings, tmp_path)
    assert "python-in-process no" in lines, lines[-5:]
    assert "bad-steps 0" in lines
    got = np.array([[float(x) for x in ln.split()[2:]] for ln in lines if ln.startswith("out ")])
    ref = _reference(fmu_run, paper_openings)
    assert got.shape == ref.shape == (1200, len(OUTPUTS))
    err = np.abs(got - ref) / np.maximum(1.0, np.abs(ref))
    assert err.max() <= 1e-9, (err.max(), OUTPUTS[int(np.argmax(err.max(axis=0)))])
    # the disturbances happened (the run is not a flat line)
    assert np.ptp(ref[:, OUTPUTS.index("H")]) > 10.0


EXPECTED_ABUSE = {
    "null-component-get": ERROR,
    "null-component-step": ERROR,
    "null-vr-array": ERROR,
    "null-value-array": ERROR,
    "zero-values": OK,
    "unknown-vr": ERROR,
    "unknown-vr-in-list": ERROR,
    "nan": ERROR,
    "inf": ERROR,
    "range": ERROR,
    "set-output": ERROR,
    "step-discarded": DISCARD,
    "fix-input": OK,
    "step-nan": DISCARD,
    "step-negative": DISCARD,
    "step-gap": DISCARD,
    "step-huge": DISCARD,
    "step-ok": OK,
    "exit-again": ERROR,
    "step-after-refused-call": DISCARD,
    "unknown-log-category": ERROR,
    "null-log-categories": ERROR,
    "get-state-null": ERROR,
    "get-state": OK,
    "state-size": OK,
    "state-size-null": ERROR,
    "serialize-short": ERROR,
    "serialize-null": ERROR,
    "serialize": OK,
    "deserialize-null": ERROR,
    "deserialize-empty": ERROR,
    "deserialize-short": ERROR,
    "deserialize-flipped": ERROR,
    "deserialize-padded": ERROR,
    "deserialize-no-out": ERROR,
    "set-state-null": ERROR,
    "step-after-refused-state": DISCARD,
    "deserialize": OK,
    "set-state": OK,
    "step-after-state": OK,
    "free-state": OK,
    "free-state-again": OK,
    "free-state-null": ERROR,
    "free-state-first": OK,
    "terminate": OK,
    "step-after-terminate": ERROR,
    "set-after-terminate": ERROR,
    "terminate-again": WARNING,
    "reset": OK,
    "alive": OK,
}


@pytest.mark.parametrize("version", ["2", "3"])
def test_every_entry_point_abused_from_c(host, native_fmus, version, tmp_path):
    lib, token = _unpack(native_fmus[version], tmp_path / "fmu")
    vr = {s.name: k for k, s in enumerate(variable_table(N))}
    proc = subprocess.run(
        [str(host), "--abuse", version, str(lib), token, str(vr["beta0"]), str(vr["Q"])],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", **sanitizer_env()},
    )
    assert proc.returncode == 0, f"the host died ({proc.returncode}): {proc.stdout[-3000:]} {proc.stderr[-3000:]}"
    lines = [ln for ln in proc.stdout.splitlines() if not ln.startswith("log ")]
    got = dict(ln.rsplit(" ", 1) for ln in lines if ln != "exit" and " " in ln)
    expected = dict(EXPECTED_ABUSE)
    if version == "3":
        expected.update({"wrong-nvalues": ERROR, "wrong-nvalues-set": ERROR})
    for case, status in expected.items():
        assert int(got[case]) == status, (case, got[case], proc.stdout[-4000:])
    assert lines[-1] == "exit"
    logs = proc.stdout
    assert "beta0: expected a finite value, got nan; value not applied" in logs
    assert "beta0: opening must be in [0, 1], got 1.5; value not applied" in logs
    assert "checksum mismatch" in logs and "shorter than the 46-byte header" in logs
    if version == "3":
        assert "nValues is 7, but the 1 value references hold 1 values" in logs


@pytest.mark.parametrize("version", ["2", "3"])
def test_unpack_paths_with_space_umlaut_hash_percent(host, native_fmus, version, tmp_path, fmu_run):
    folder = tmp_path / "a dir ü#%20 100%"
    lib, token = _unpack(native_fmus[version], folder)
    rows = np.array([[float(k), 1.0, 0.6, 0.3, 0.5, 0.8, 700.0, 2.0, 3.0, 4.0] for k in range(5)])
    from fmu_plant.params import load_well

    b = list(load_well().b_MPa)
    rows[:, 7:] = b
    lines = _host_run(host, lib, token, version, rows, tmp_path)
    assert "bad-steps 0" in lines
    if SANITIZE:  # a sanitized library loads only where the sanitizer runtime came first (the C host above)
        return
    if version == "2":
        run = fmu_run(native_fmus["2"], unzip_dir=str(folder))  # fmpy builds the resource URI from this folder
        run.set_inputs([0.6, 0.3, 0.5])
        assert run.step(0.0, 1.0) == 0
    else:
        run3 = Fmu3Run(native_fmus["3"], unzip_dir=str(folder))
        run3.set("beta", [0.6, 0.3, 0.5])
        assert run3.step(0.0, 1.0) == 0
        run3.close()


def _mutations(blob: bytes, count: int, seed: int) -> list[bytes]:
    """Well-formed states (valid header, length and checksum) with random payload bytes changed, or cut short:
    what a corrupted or hostile state file looks like once it passes the checksum."""
    import hashlib
    import random

    rng = random.Random(seed)
    out = []
    body = blob[46:]
    for k in range(count):
        p = bytearray(body)
        if k % 5 == 4:  # cut at a random point (the length in the header follows)
            p = p[: rng.randrange(len(p))]
        else:
            for _ in range(rng.choice((1, 1, 2, 4, 16))):
                at = rng.randrange(len(p))
                p[at] = rng.choice((0, 0xFF, 0x7F, 0x80, rng.randrange(256)))
        head = bytearray(blob[:46])
        head[10:14] = len(p).to_bytes(4, "little")
        head[14:46] = hashlib.sha256(bytes(p)).digest()
        out.append(bytes(head) + bytes(p))
    return out


@pytest.mark.parametrize("version", ["2", "3"])
def test_mutated_states_never_crash(host, native_fmus, version, tmp_path):
    """300 mutated states through deserialise, set and step: each answered with a status (no crash, no read out
    of bounds under ``make test-native-sanitize``), and the instance steps on afterwards."""
    lib, token = _unpack(native_fmus[version], tmp_path / "fmu")
    vr = {s.name: k for k, s in enumerate(variable_table(N))}
    env = {"PATH": "/usr/bin:/bin", "WF_TIME_VR": str(len(vr)), **sanitizer_env()}
    good = tmp_path / "good.state"
    args = [version, str(lib), token, str(vr["beta[1]"] if version == "2" else vr["beta0"])]
    proc = subprocess.run([str(host), "--save-state", *args, str(good)], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    blob = good.read_bytes()
    states = [blob, *_mutations(blob, 300, 11 + int(version)), blob]  # the good state last: the instance goes on
    table = tmp_path / "states.bin"
    table.write_bytes(b"".join(len(s).to_bytes(4, "little") + s for s in states))
    proc = subprocess.run([str(host), "--load-states", *args, str(table)], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, f"the host died ({proc.returncode}): {proc.stdout[-2000:]} {proc.stderr[-3000:]}"
    rows = [ln.split() for ln in proc.stdout.splitlines() if ln.startswith("state ")]
    assert len(rows) == len(states)
    for good_row in (rows[0], rows[-1]):  # the good state restores and steps, also after all the others
        assert good_row[3] == "0" and good_row[5] == "0" and good_row[7] == "0", good_row
    for r in rows:
        assert r[3] in ("0", "3"), r  # OK or Error, never a crash or Fatal
        assert r[5] in ("-1", "0", "3") and r[7] in ("-1", "0", "1", "2", "3"), r
    assert sum(r[3] == "3" for r in rows) > 100  # most mutations are refused by the content checks
    assert "alive 0" in proc.stdout.splitlines()  # the instance steps on after them all
