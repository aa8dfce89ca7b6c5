"""The native set-point source of ``waterflood export --native`` (cosim/engines/native_source): a C FMU, FMI 2.0.

Checked: on every shipped scenario the outputs at every sampling instant and between instants equal the
scenario's set-points and ground valve opening there (:meth:`cosim.scenario.Scenario.setpoints_at`, what our
master hands the controller and the plant; the reference the pythonfmu source is built from); the variables are
the pythonfmu source's and fmpy validates both; the FMU state repeats a run, also serialised into another
instance, and refuses changed bytes; every entry point abused from the C host and mutated states restored there
(child processes, sanitized under ``make test-native-sanitize``); bad signal records are refused naming the field.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import FmuRun

pytestmark = pytest.mark.fmu


def _build(scenario, folder: Path, sanitize: bool = False) -> Path:
    from cosim.engines.native_source import build_native_source_fmu, scenario_signals

    return build_native_source_fmu(
        scenario_signals(scenario),
        scenario.te_s,
        folder / "WaterfloodSetpoints.fmu",
        stop_time=scenario.duration_s,
        sanitize=sanitize,
    )


class _Source(FmuRun):
    """The source FMU through fmpy's FMU2Slave (:class:`tests.conftest.FmuRun`); ``get()`` reads every output."""

    def __init__(self, path: Path, name: str = "src", start: float = 0.0) -> None:
        super().__init__(path, name=name, start=start)
        self.names = [v.name for v in self.md.modelVariables]

    def get(self, *names: str) -> list[float]:
        return super().get(*(names or self.names))


def _expected(scenario, names: list[str], t: float, signals) -> list[float]:
    """r[i] and beta0 from the scenario at the last instant at or before t; d_<parameter> from its record."""
    k = max(math.floor(t / scenario.te_s + 1e-9), 0)
    tk = min(k, scenario.n_steps - 1) * scenario.te_s  # held after the last sample
    r = [float(x) for x in scenario.setpoints_at(tk)]
    out = []
    for n in names:
        if n == "beta0":
            out.append(float(scenario.ground_valve_at(tk)))
        elif n.startswith("r["):
            out.append(r[int(n[2:-1]) - 1])
        else:
            sig = signals[n]
            out.append(sig.values[max(j for j, c in enumerate(sig.change_samples) if c <= k)])
    return out


@pytest.mark.slow
def test_equals_the_scenario_at_and_between_the_instants_on_every_shipped_scenario(tmp_path):
    from cosim.engines.native_source import scenario_signals
    from cosim.scenario import load_scenario, shipped_scenarios

    names = sorted(shipped_scenarios())
    assert len(names) >= 6
    for name in names:
        sc = load_scenario(name)
        sc = sc.replace(anomalies=type(sc.anomalies)())  # the source's signals on the instants k te
        signals = {s.name: s for s in scenario_signals(sc)}
        src = _Source(_build(sc, tmp_path / name))
        disturbed = sorted(f"d_{p}" for p in {d.parameter for d in sc.disturbances})
        assert src.names == [f"r[{i + 1}]" for i in range(sc.n_layers)] + ["beta0", *disturbed]
        te = sc.te_s
        got, want = [src.get()], [_expected(sc, src.names, 0.0, signals)]
        t = 0.0
        # whole samples, then a stretch of half and third steps (held between instants), past the end
        steps = [te] * sc.n_steps + [te / 2.0, te / 3.0, te / 3.0, te / 3.0, te / 2.0, 5 * te]
        for h in steps:
            src.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            t += h
            got.append(src.get())
            want.append(_expected(sc, src.names, t, signals))
        src.close()
        assert np.array_equal(np.array(got), np.array(want)), name
        if sc.ground_valve_changes:  # a wave-code download: beta0 changes in the run
            assert len({row[sc.n_layers] for row in got}) > 1, name
        for j, d in enumerate(disturbed):  # a disturbance: its offset changes in the run
            assert len({row[sc.n_layers + 1 + j] for row in got}) > 1, (name, d)


def test_variables_are_the_pythonfmu_sources_and_both_validate(tmp_path):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    from cosim.engines.source_fmu import build_setpoint_fmu
    from cosim.scenario import load_scenario

    sc = load_scenario("paper_flow_control")  # with disturbances: the offsets d_<parameter> too
    native = _build(sc, tmp_path / "native")
    python = build_setpoint_fmu(sc, tmp_path / "python")
    assert validate_fmu(str(native)) == [] and validate_fmu(str(python)) == []

    def table(path):
        md = read_model_description(str(path))
        return md.coSimulation.modelIdentifier, [
            (v.name, v.causality, v.variability, v.type, v.unit or (v.declaredType and v.declaredType.unit))
            for v in md.modelVariables
        ]

    assert table(native) == table(python)
    with zipfile.ZipFile(native) as z:
        names = z.namelist()
    assert not [n for n in names if n.endswith((".py", ".pyc"))]
    assert "binaries/linux64/WaterfloodSetpoints.so" in names and "sources/source_fmu.c" in names


def test_state_repeats_the_run_and_refuses_changed_bytes(tmp_path):
    from fmpy.fmi1 import FMICallException

    from cosim.scenario import load_scenario

    sc = load_scenario("paper_wavecode")
    path = _build(sc, tmp_path)
    src = _Source(path)
    t = 0.0
    for _ in range(100):
        src.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=sc.te_s)
        t += sc.te_s
    state = src.fmu.getFMUstate()
    blob = src.fmu.serializeFMUstate(state)
    t0 = t

    def run(inst, t):
        out = []
        for _ in range(300):
            inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=sc.te_s)
            t += sc.te_s
            out.append(inst.get())
        return out

    first = run(src, t0)
    src.fmu.setFMUstate(state)
    again = run(src, t0)
    other = _Source(path, name="other")  # another instance
    restored = other.fmu.deSerializeFMUstate(blob)
    other.fmu.setFMUstate(restored)
    copied = run(other, t0)
    assert first == again == copied
    assert len({row[-1] for row in first}) > 1  # the ground valve changes in this stretch
    bad = bytearray(blob)
    bad[len(bad) // 2] ^= 0x20
    with pytest.raises(FMICallException):
        other.fmu.deSerializeFMUstate(bytes(bad))
    with pytest.raises(FMICallException):
        other.fmu.deSerializeFMUstate(blob[:-1])
    with pytest.raises(FMICallException):  # an output cannot be set
        other.fmu.setReal([0], [1.0])
    said = " | ".join(m for _, m in other.logs)
    assert "the state is corrupted (checksum)" in said and "a state of this FMU has" in said
    assert "r[1] is an output and cannot be set; value not applied" in said
    src.fmu.freeFMUstate(state)
    src.close()
    other.close()


#: fmi_c_host --abuse on the source (no inputs: its "input" is the output r[1], so setting it is refused)
EXPECTED_ABUSE = {
    "null-component-get": 3,
    "null-component-step": 3,
    "null-vr-array": 3,
    "null-value-array": 3,
    "zero-values": 0,
    "unknown-vr": 3,
    "unknown-vr-in-list": 3,
    "nan": 3,
    "inf": 3,
    "range": 3,
    "set-output": 3,
    "step-discarded": 0,
    "fix-input": 3,
    "step-nan": 2,
    "step-negative": 2,
    "step-gap": 2,
    "exit-again": 3,
    "step-after-refused-call": 0,
    "unknown-log-category": 3,
    "null-log-categories": 3,
    "get-state-null": 3,
    "get-state": 0,
    "state-size-null": 3,
    "serialize-short": 3,
    "serialize-null": 3,
    "serialize": 0,
    "deserialize-null": 3,
    "deserialize-empty": 3,
    "deserialize-short": 3,
    "deserialize-flipped": 3,
    "deserialize-padded": 3,
    "deserialize-no-out": 3,
    "set-state-null": 3,
    "deserialize": 0,
    "set-state": 0,
    "free-state": 0,
    "free-state-null": 3,
    "terminate": 0,
    "step-after-terminate": 3,
    "set-after-terminate": 3,
    "terminate-again": 3,
    "reset": 0,
    "alive": 0,
}


def test_every_entry_point_abused_from_c(tmp_path):
    """In the C host (a child process; under ``make test-native-sanitize`` the FMU built with AddressSanitizer and
    UBSan)."""
    from native_support import SANITIZE, sanitizer_env

    from cosim.scenario import load_scenario

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    host = tmp_path / "fmi_c_host"
    src_c = Path(__file__).with_name("fmi_c_host.c")
    subprocess.run([cc, "-std=c99", "-O2", "-o", str(host), str(src_c), "-ldl", "-lm"], check=True)
    fmu = _build(load_scenario("paper_flow_control"), tmp_path, sanitize=SANITIZE)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(tmp_path / "unz")
        guid = re.search(r'guid="([^"]+)"', z.read("modelDescription.xml").decode()).group(1)
    lib = tmp_path / "unz" / "binaries" / "linux64" / "WaterfloodSetpoints.so"
    proc = subprocess.run(
        [str(host), "--abuse", "2", str(lib), guid, "0", "1"],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", **sanitizer_env()},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    got = dict(re.findall(r"^([a-z0-9-]+) (-?\d+)$", proc.stdout, re.M))
    assert {k: int(got.get(k, -99)) for k in EXPECTED_ABUSE} == EXPECTED_ABUSE
    assert "r[1] is an output and cannot be set; value not applied" in proc.stdout
    assert "does not continue the previous step" in proc.stdout


@pytest.mark.parametrize(
    ("signals", "message"),
    [
        ([], "at least one signal"),
        (7, "must be a sequence"),
        ([("r[1]", "m3/h", "x", [0])], r"signals\[0\] must be \(name, unit"),
        ([("r 1", "m3/h", "x", [0], [1.0])], r"signals\[0\]\.name must be a variable name"),
        ([("a", "1", "x", [0], [1.0]), ("a", "1", "x", [0], [2.0])], "given twice"),
        ([("a", "<b>", "x", [0], [1.0])], "signal a: unit must be"),
        ([("a", "1", "x", [1, 2], [1.0, 2.0])], "signal a: change_samples must start at 0"),
        ([("a", "1", "x", [0, 5, 5], [1.0, 2.0, 3.0])], "signal a: change_samples must rise, got 5 then 5"),
        ([("a", "1", "x", [0, 1.5], [1.0, 2.0])], "signal a: change_samples must be integers"),
        ([("a", "1", "x", [0, 3], [1.0])], "signal a: one value per change sample: 2 change samples, 1 values"),
        ([("a", "1", "x", [0], [math.nan])], "signal a: values must be finite, got nan"),
        ([("a", "1", "x", [0], ["high"])], "signal a: change_samples must be integers >= 0 and values numbers"),
    ],
)
def test_bad_signals_are_refused_naming_the_field(signals, message):
    from cosim.engines.native_source import check_signals

    with pytest.raises(ValueError, match=message):
        check_signals(signals)


def test_bad_build_arguments(tmp_path):
    from cosim.engines.native_source import build_native_source_fmu

    sig = [("a", "1", "x", [0], [1.0])]
    with pytest.raises(ValueError, match=r"te must be a finite number > 0 s, got 0\.0"):
        build_native_source_fmu(sig, 0.0, tmp_path / "a.fmu", stop_time=10.0)
    with pytest.raises(ValueError, match="stop_time must be a finite number > 0 s"):
        build_native_source_fmu(sig, 1.0, tmp_path / "a.fmu", stop_time=math.inf)
    with pytest.raises(ValueError, match="platforms must be among"):
        build_native_source_fmu(sig, 1.0, tmp_path / "a.fmu", stop_time=10.0, platforms=("amiga",))
    assert not list(tmp_path.iterdir())  # nothing written


def test_mutated_states_never_crash(tmp_path):
    """The saved state (32-byte header: magic, GUID hash, size, FNV-1a checksum of the payload; the payload: phase,
    flag, start time and time) with every payload byte set to 0x00, 0xFF, 0x7F, 0x80 and its low bit flipped, the
    checksum recomputed, every header byte flipped, cut short and padded: each deserialised, set and stepped in the
    C host (a child process; sanitized under ``make test-native-sanitize``), OK or Error, never a crash."""
    from native_support import SANITIZE, sanitizer_env

    from cosim.scenario import load_scenario

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    host = tmp_path / "fmi_c_host"
    subprocess.run(
        [cc, "-std=c99", "-O2", "-o", str(host), str(Path(__file__).with_name("fmi_c_host.c")), "-ldl", "-lm"],
        check=True,
    )
    fmu = _build(load_scenario("paper_wavecode"), tmp_path, sanitize=SANITIZE)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(tmp_path / "unz")
        guid = re.search(r'guid="([^"]+)"', z.read("modelDescription.xml").decode()).group(1)
    lib = tmp_path / "unz" / "binaries" / "linux64" / "WaterfloodSetpoints.so"
    env = {"PATH": "/usr/bin:/bin", **sanitizer_env()}
    good = tmp_path / "good.state"
    args = ["2", str(lib), guid, "0"]  # the host's "input" is r[1]: setting it is refused, the steps run
    proc = subprocess.run([str(host), "--save-state", *args, str(good)], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    blob = good.read_bytes()
    head, body = blob[:32], blob[32:]

    def fnv1a(data: bytes) -> int:
        h = 0xCBF29CE484222325
        for b in data:
            h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
        return h

    assert fnv1a(body) == int.from_bytes(head[24:32], "little")
    states = [blob]
    for at in range(len(body)):
        for cls in (0x00, 0xFF, 0x7F, 0x80, body[at] ^ 1):
            p = bytearray(body)
            p[at] = cls
            states.append(head[:24] + fnv1a(bytes(p)).to_bytes(8, "little") + bytes(p))
    for at in range(32):
        b = bytearray(blob)
        b[at] ^= 0x10
        states.append(bytes(b))
    states += [blob[:40], blob[:32], blob + b"\0" * 8, blob]
    table = tmp_path / "states.bin"
    table.write_bytes(b"".join(len(s).to_bytes(4, "little") + s for s in states))
    proc = subprocess.run([str(host), "--load-states", *args, str(table)], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, f"the host died ({proc.returncode}): {proc.stdout[-2000:]} {proc.stderr[-3000:]}"
    rows = [ln.split() for ln in proc.stdout.splitlines() if ln.startswith("state ")]
    assert len(rows) == len(states)
    for good_row in (rows[0], rows[-1]):
        assert good_row[3] == "0" and good_row[5] == "0" and good_row[7] == "0", good_row
    for r in rows:
        assert r[3] in ("0", "3") and r[5] in ("-1", "0") and r[7] in ("-1", "0", "2", "3"), r
    # refused: the header, the lengths, a phase out of range, a flag not 0 or 1, a time not finite (measured: 65)
    assert sum(r[3] == "3" for r in rows) >= 32 + 3 + 20
    assert "alive 0" in proc.stdout.splitlines()
