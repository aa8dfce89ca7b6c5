"""The native (C) plant FMUs against the pythonfmu plant: the same interface, the same outputs to 1e-9.

* the FMI 2.0 model description has the pythonfmu plant's variables (names, value references, causality,
  variability, units, ranges, start values); the FMI 3.0 one the same quantities as arrays; fmpy validates both;
* random opening sequences (a fixed seed; other seeds with ``WATERFLOOD_NATIVE_SEED``) with jittered, tiny and
  long steps, ground valve moves and tunable disturbances: every output of both native FMUs equals the pythonfmu
  plant's to 1e-9 (relative to max(1, |value|));
* every shipped scenario (shortened) with every controller kind: the master's table with the native FMU equals
  the in-process plant's;
* saving and restoring the FMU state (through the serialised bytes) continues bit for bit;
* the generated C follows the variable table (ranges read at generation time, N <= 64).
"""

from __future__ import annotations

import os
import random
import re
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from native_support import Fmu3Run, native_fmus

from fmu_plant.variables import variable_table

__all__ = ["native_fmus"]  # the fixture, imported for pytest

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

SEED = int(os.environ.get("WATERFLOOD_NATIVE_SEED", "20261221"))
TOL = 1e-9


def _md(path) -> ET.Element:
    with zipfile.ZipFile(path) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def test_fmi2_variables_equal_the_pythonfmu_plant(built_fmu, native_fmus):
    ref = {sv.get("name"): sv for sv in _md(built_fmu).iter("ScalarVariable")}
    got = {sv.get("name"): sv for sv in _md(native_fmus["2"]).iter("ScalarVariable")}
    assert list(got) == list(ref)
    for name, sv in ref.items():
        nv = got[name]
        for attr in ("valueReference", "causality", "variability", "initial"):
            assert nv.get(attr) == sv.get(attr), (name, attr)
        r, n = sv.find("Real"), nv.find("Real")
        for attr in ("unit", "min", "max"):
            assert n.get(attr) == r.get(attr), (name, attr)
        if r.get("start") is not None:
            assert float(n.get("start")) == float(r.get("start")), name
    md = _md(native_fmus["2"])
    files = [f.get("name") for f in md.iter("File")]
    assert files == ["plant_model.c", "plant_core.c", "fmi2_wrapper.c"]
    with zipfile.ZipFile(native_fmus["2"]) as z:
        assert {f"sources/{f}" for f in files} <= set(z.namelist())


def test_fmi3_arrays_and_build_description(native_fmus):
    md = _md(native_fmus["3"])
    assert md.get("fmiVersion") == "3.0"
    specs = variable_table(3)
    by_name = {v.get("name"): v for v in md.find("ModelVariables")}
    beta = by_name["beta"]
    assert beta.get("valueReference") == "0" and beta.find("Dimension").get("start") == "3"
    from fmu_plant.params import load_well

    assert [float(x) for x in beta.get("start").split()] == list(load_well().beta_init)
    assert by_name["time"].get("causality") == "independent"
    for vr, s in enumerate(specs):  # scalars and first elements keep their FMI 2.0 value references
        base = s.name.split("[")[0]
        if s.index in (None, 0):
            assert by_name[base].get("valueReference") == str(vr), s.name
    with zipfile.ZipFile(native_fmus["3"]) as z:
        bd = ET.fromstring(z.read("sources/buildDescription.xml"))
        names = set(z.namelist())
    sources = [f.get("name") for f in bd.iter("SourceFile")]
    assert sources == ["plant_model.c", "plant_core.c", "fmi3_wrapper.c"]
    assert {f"sources/{f}" for f in sources} <= names


@pytest.mark.parametrize("version", ["2", "3"])
def test_fmpy_validates(native_fmus, version):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(native_fmus[version])) == []


def _sequence(n_steps: int, seed: int) -> list[dict]:
    """Random steps: openings changed at random, step lengths on and off the 0.1 s grid, disturbances."""
    rng = random.Random(seed)
    out = []
    beta = [0.35, 0.25, 0.5]
    for k in range(n_steps):
        for i in range(3):
            if rng.random() < 0.4:
                beta[i] = rng.choice([0.0, 1.0, round(rng.random(), 3), rng.random()])
        kind = rng.random()
        h = 1.0 if kind < 0.5 else rng.uniform(0.7, 1.3) if kind < 0.8 else rng.choice([0.05, 0.1, 0.013, 7.3, 40.0])
        step: dict = {"beta": list(beta), "h": h}
        if rng.random() < 0.05:
            step["beta0"] = rng.uniform(0.4, 1.0)
        if rng.random() < 0.05:
            step["pump_H0"] = 700.0 * rng.uniform(0.9, 1.05)
        if rng.random() < 0.03:
            step["k[2]"] = rng.uniform(0.3, 0.6)
        if k == n_steps // 2:
            step["beta0"] = 0.0  # the ground valve closed for a step: no flow
        if k == n_steps // 2 + 1:
            step["beta0"] = 0.8
        out.append(step)
    return out


OUT3 = ("q", "Q", "P", "P0", "H", "eta", "C", "C0", "p_layer", "beta_act")


def test_random_openings_equal_the_pythonfmu_plant(fmu_run, native_fmus):
    """Both native FMUs step like the pythonfmu plant: every output to 1e-9 at every communication point."""
    outputs = [s.name for s in variable_table(3) if s.kind == "output"]
    ref = fmu_run()
    nat2 = fmu_run(native_fmus["2"])
    nat3 = Fmu3Run(native_fmus["3"])
    t = 0.0
    worst = 0.0
    try:
        for k, step in enumerate(_sequence(400, SEED)):
            for run in (ref, nat2):
                run.set_inputs(step["beta"])
                for name in ("beta0", "pump_H0", "k[2]"):
                    if name in step:
                        run.set(**{name: step[name]})
            nat3.set("beta", step["beta"])
            for name in ("beta0", "pump_H0"):
                if name in step:
                    nat3.set(name, step[name])
            if "k[2]" in step:
                k_all = nat3.get("k")
                k_all[1] = step["k[2]"]
                nat3.set("k", k_all)
            assert ref.step(t, step["h"]) == 0, ref.logs[-3:]
            assert nat2.step(t, step["h"]) == 0, nat2.logs[-3:]
            assert nat3.step(t, step["h"]) == 0, nat3.logs[-3:]
            t += step["h"]
            a = np.array(ref.get(*outputs))
            b = np.array(nat2.get(*outputs))
            c = np.concatenate([nat3.get(name) for name in OUT3])
            scale = np.maximum(1.0, np.abs(a))
            err = max(np.max(np.abs(a - b) / scale), np.max(np.abs(a - c) / scale))
            worst = max(worst, float(err))
            assert err <= TOL, (k, t, step, dict(zip(outputs, np.abs(a - b), strict=True)))
    finally:
        nat3.close()
    print(f"largest relative difference over {k + 1} steps: {worst:.3g}")  # shown with pytest -s


def test_shipped_scenarios_equal_the_in_process_plant(native_fmus):
    """Every shipped scenario (first 40 s) with every controller kind: the native FMU's run equals the
    in-process plant's (every float column of the master's table, timing columns aside)."""
    from controllers.registry import CONTROLLER_KINDS
    from cosim.master import run_scenario
    from cosim.scenario import load_scenario, shipped_scenarios

    kinds = list(CONTROLLER_KINDS)
    for name in shipped_scenarios():
        sc = load_scenario(name).replace(duration_s=40.0)
        weights = [0.625, 0.57, 0.25]  # the paper's fixed fusion weights: no weight search (not what is tested)
        a = run_scenario(sc, kinds, fmu=None, weights=weights)
        b = run_scenario(sc, kinds, fmu=native_fmus["2"], weights=weights)
        for ra, rb in zip(a, b, strict=True):
            da, db = ra.table, rb.table
            assert list(da.columns) == list(db.columns)
            for col in da.columns:
                if da[col].dtype.kind != "f" or col.endswith("_us"):
                    continue
                x, y = da[col].to_numpy(), db[col].to_numpy()
                assert np.array_equal(np.isnan(x), np.isnan(y)), (name, ra.controller, col)
                ok = ~np.isnan(x)
                err = np.abs(x[ok] - y[ok]) / np.maximum(1.0, np.abs(x[ok]))
                assert err.size == 0 or err.max() <= TOL, (name, ra.controller, col, err.max())


def _fmi2_state_round_trip(fmu_run, path):
    from ctypes import POINTER, byref, c_char, c_size_t, c_void_p, cast

    run = fmu_run(path)
    outputs = [s.name for s in variable_table(3) if s.kind == "output"]
    seq = _sequence(80, SEED + 1)
    t = 0.0
    for step in seq[:40]:
        run.set_inputs(step["beta"])
        assert run.step(t, step["h"]) == 0
        t += step["h"]
    run.set(**{"d_pump_H0": -20.0, "d_b[2]": 0.1})  # pending offsets are part of the state
    dll, c = run.fmu.dll, run.fmu.component
    state = c_void_p()
    assert dll.fmi2GetFMUstate(c, byref(state)) == 0
    size = c_size_t()
    assert dll.fmi2SerializedFMUstateSize(c, state, byref(size)) == 0
    buf = (c_char * size.value)()
    assert dll.fmi2SerializeFMUstate(c, state, buf, size) == 0
    blob = bytes(buf.raw)

    def rest(t0):
        rows, t1 = [], t0
        for step in seq[40:]:
            run.set_inputs(step["beta"])
            assert run.step(t1, step["h"]) == 0
            t1 += step["h"]
            rows.append(run.get(*outputs))
        return np.array(rows)

    first = rest(t)
    run.set(**{"d_pump_H0": 0.0, "d_b[2]": 0.0})
    restored = c_void_p()
    data = (c_char * len(blob)).from_buffer_copy(blob)
    assert dll.fmi2DeSerializeFMUstate(c, cast(data, POINTER(c_char)), len(blob), byref(restored)) == 0
    assert dll.fmi2SetFMUstate(c, restored) == 0
    again = rest(t)
    assert np.array_equal(first.view(np.uint64), again.view(np.uint64))  # bit for bit
    # the restored instance hands out the same bytes
    state2 = c_void_p()
    assert dll.fmi2SetFMUstate(c, restored) == 0
    assert dll.fmi2GetFMUstate(c, byref(state2)) == 0
    buf2 = (c_char * size.value)()
    assert dll.fmi2SerializeFMUstate(c, state2, buf2, size) == 0
    assert bytes(buf2.raw) == blob
    for s in (state, restored, state2):
        assert dll.fmi2FreeFMUstate(c, byref(s)) == 0


def test_state_save_restore_bit_identical_fmi2(fmu_run, native_fmus):
    _fmi2_state_round_trip(fmu_run, native_fmus["2"])


def test_state_save_restore_bit_identical_fmi3(native_fmus):
    run = Fmu3Run(native_fmus["3"])
    try:
        seq = _sequence(60, SEED + 2)
        t = 0.0
        for step in seq[:30]:
            run.set("beta", step["beta"])
            assert run.step(t, step["h"]) == 0
            t += step["h"]
        run.set("d_pump_H0", -20.0)  # a pending offset is part of the state
        state = run.fmu.getFMUState()
        blob = run.fmu.serializeFMUState(state)

        def rest():
            rows, t1 = [], t
            for step in seq[30:]:
                run.set("beta", step["beta"])
                assert run.step(t1, step["h"]) == 0
                t1 += step["h"]
                rows.append(np.concatenate([run.get(n) for n in OUT3]))
            return np.array(rows)

        first = rest()
        run.set("d_pump_H0", 0.0)
        run.fmu.setFMUState(run.fmu.deserializeFMUState(blob))
        assert run.get("d_pump_H0") == [-20.0]
        assert np.array_equal(first.view(np.uint64), rest().view(np.uint64))
    finally:
        run.close()


def test_offset_inputs_equal_parameter_changes_and_the_pythonfmu_plant(fmu_run, native_fmus):
    """The offsets d_<parameter> of both native FMUs: d = v - P acts as the parameter set to v (bit for bit,
    Sterbenz), from the step after it is set; the pythonfmu plant's offsets agree to 1e-9; a zero offset and
    one set in initialisation act as the Python plant's (tests/test_plant_offsets.py)."""
    outputs = [s.name for s in variable_table(3) if s.kind == "output"]
    h0, b2, k1 = 700.0, None, None
    ref = fmu_run()
    h0, b2, k1 = ref.get("pump_H0", "b[2]", "k[1]")
    ramp = {k: h0 * (1.0 - 0.0715 * min(1.0, (k - 5) / 6.0)) for k in range(5, 14)}
    changes = {k: {"pump_H0": v} for k, v in ramp.items()} | {16: {"b[2]": b2 + 0.18}, 20: {"k[1]": k1 * 1.2}}

    def drive(run, offsets):
        rows = [list(run.get(*outputs))]
        run.set_inputs([0.4, 0.3, 0.6])
        for k in range(26):
            for name, v in changes.get(k, {}).items():
                p0 = {"pump_H0": h0, "b[2]": b2, "k[1]": k1}[name]
                run.set(**({f"d_{name}": v - p0} if offsets else {name: v}))
            assert run.step(float(k), 1.0) == 0, run.logs[-3:]
            rows.append(list(run.get(*outputs)))
        return np.array(rows)

    python = drive(ref, True)
    by_parameter = drive(fmu_run(native_fmus["2"], name="par"), False)
    by_offset = drive(fmu_run(native_fmus["2"], name="off"), True)
    assert np.array_equal(by_offset.view(np.uint64), by_parameter.view(np.uint64))
    assert np.max(np.abs(by_offset - python) / np.maximum(1.0, np.abs(python))) <= TOL
    assert not np.array_equal(by_offset[7], drive(fmu_run(native_fmus["2"], name="plain"), True)[6])
    # FMI 3.0: the offsets of a per-layer parameter are one array
    nat3 = Fmu3Run(native_fmus["3"])
    try:
        assert nat3.size("d_b") == 3 and nat3.get("d_b") == [0.0, 0.0, 0.0]
        nat3.set("beta", [0.4, 0.3, 0.6])
        rows3 = [np.concatenate([nat3.get(n) for n in OUT3])]
        for k in range(26):
            for name, v in changes.get(k, {}).items():
                if name == "pump_H0":
                    nat3.set("d_pump_H0", v - h0)
                else:
                    base, i = name[0], int(name[2]) - 1
                    d = nat3.get(f"d_{base}")
                    d[i] = v - {"b": b2, "k": k1}[base]
                    nat3.set(f"d_{base}", d)
            assert nat3.step(float(k), 1.0) == 0, nat3.logs[-3:]
            rows3.append(np.concatenate([nat3.get(n) for n in OUT3]))
        got3 = np.array(rows3)
    finally:
        nat3.close()
    assert np.array_equal(got3.view(np.uint64), by_parameter.view(np.uint64))  # the same outputs, in order


@pytest.mark.parametrize("version", ["2", "3"])
def test_invalid_offsets_are_refused_by_the_inputs_name(native_fmus, version):
    from conftest import FmuRun
    from fmpy.fmi1 import FMICallException

    run = FmuRun(native_fmus["2"]) if version == "2" else Fmu3Run(native_fmus["3"])
    try:

        def get(name):
            return run.get(name)[0]

        def put(name, value):
            try:
                if version == "2":
                    run.set(**{name: value})
                else:
                    run.set(name, value)
            except FMICallException as exc:  # a refused value: fmi2Error / fmi3Error
                assert exc.status == 3

        h0 = get("pump_H0")
        put("d_pump_H0", -h0)  # effective 0 m, below [1, 6000]
        msgs = [m for st, m in run.logs if st >= 3]
        assert len(msgs) == 1 and msgs[0].startswith("d_pump_H0: effective pump_H0 + d_pump_H0 must be"), msgs
        assert "[1, 6000]" in msgs[0] and "value not applied" in msgs[0]
        assert get("d_pump_H0") == 0.0
        assert run.step(0.0, 1.0) != 0  # the refusal discards the next step
        run.logs.clear()
        pm = get("Pm")
        if version == "2":
            put("d_b[2]", pm - get("b[2]") + 0.5)  # in its own range, above Pm together
        else:
            put("d_b", [0.0, pm - run.get("b")[1] + 0.5, 0.0])
        msgs = [m for st, m in run.logs if st >= 3]
        assert len(msgs) == 1 and msgs[0].startswith("d_b[2]: ") and "Pm_MPa" in msgs[0], msgs
        assert run.step(0.0, 1.0) != 0
        put("d_pump_H0", 0.0)  # valid values clear the refusals
        put("d_b[2]", 0.0) if version == "2" else put("d_b", [0.0, 0.0, 0.0])
        assert run.step(0.0, 1.0) == 0, run.logs[-3:]
    finally:
        run.close()


def test_generated_c_follows_the_variable_table():
    """Ranges, labels and start values come from the variable table; more than 64 layers is refused."""
    from fmu_plant.native.generate import generate
    from fmu_plant.params import load_well, resize_well

    well = load_well()
    g = generate(well, 0.1)
    for s in variable_table(3):
        if s.bound is not None:
            assert f"{s.bound.lo!r}" in g.model_c or f"{s.bound.lo!r}.0" in g.model_c or "e" in repr(s.bound.lo)
        assert f'"{s.name}"' in g.model_c
    assert "#define WF_N 3" in g.model_h
    assert '"k[1]: layer 1: flow resistance k"' in g.model_c
    from fmu_plant.native.build import source_dir
    from fmu_plant.params import MAX_LAYERS

    assert MAX_LAYERS == 64 and "#if WF_N < 1 || WF_N > 64" in (source_dir() / "plant_core.c").read_text()
    g64 = generate(resize_well(well, 64), 0.1)
    assert "#define WF_N 64" in g64.model_h and "#define WF_BETA0_MIN 1e-06" in g64.model_h


def _crafted(blob: bytes, offset: int, fmt: str, value) -> bytes:
    """``blob`` with the payload field at ``offset`` (from the payload's start) replaced, header and checksum
    made valid again: a well-formed state whose content the FMU must check."""
    import hashlib
    import struct

    payload = bytearray(blob[46:])
    struct.pack_into(fmt, payload, offset, value)
    head = bytearray(blob[:46])
    head[14:46] = hashlib.sha256(bytes(payload)).digest()
    return bytes(head) + bytes(payload)


def test_crafted_states_are_refused(fmu_run, native_fmus):
    """States with a valid checksum but an impossible content: refused with the reason, the instance unchanged."""
    from ctypes import POINTER, byref, c_char, c_size_t, c_void_p, cast

    n, nvars = 3, len(variable_table(3))
    run = fmu_run(native_fmus["2"])
    run.set_inputs([0.6, 0.3, 0.5])
    assert run.step(0.0, 1.0) == 0
    dll, c = run.fmu.dll, run.fmu.component
    state, size = c_void_p(), c_size_t()
    assert dll.fmi2GetFMUstate(c, byref(state)) == 0
    assert dll.fmi2SerializedFMUstateSize(c, state, byref(size)) == 0
    buf = (c_char * size.value)()
    assert dll.fmi2SerializeFMUstate(c, state, buf, size) == 0
    blob = bytes(buf.raw)
    values_at = 4 + 4 + 8 + 4 + 8  # layers, variables, table hash, four flags, t_start
    x_at = values_at + 8 * nvars + 4 + 8 * (2 * n + 6) + 8 + 8  # no pending message; tunables, t_now, n
    vr = {s.name: k for k, s in enumerate(variable_table(3))}
    cases = {
        "another FMU": (_crafted(blob, 0, "<I", 7), "belongs to another FMU"),
        "phase": (_crafted(blob, 16, "<B", 9), "unknown phase 9"),
        "NaN value": (_crafted(blob, values_at + 8 * vr["beta[1]"], "<d", float("nan")), r"beta\[1\] is not a finite"),
        "range": (_crafted(blob, values_at + 8 * vr["rho"], "<d", 5000.0), r"rho must be in \[800, 1300\]"),
        "NaN state": (_crafted(blob, x_at, "<d", float("nan")), r"x\[0\]\[0\]\[0\] is nan"),
        "huge state": (_crafted(blob, x_at + 8, "<d", 1e300), r"x\[0\]\[0\]\[1\] is 1e\+300"),
        "extra bytes": (blob[:46] + blob[46:] + b"\0", "truncated or padded"),
    }
    before = run.get("Q", "q[1]")
    for name, (bad, pattern) in cases.items():
        run.logs.clear()
        out = c_void_p()
        data = (c_char * len(bad)).from_buffer_copy(bad)
        assert dll.fmi2DeSerializeFMUstate(c, cast(data, POINTER(c_char)), len(bad), byref(out)) == 3, name
        assert not out.value, name
        assert any(re.search(pattern, m) for _, m in run.logs), (name, run.logs)
        assert run.get("Q", "q[1]") == before, name
    assert run.step(1.0, 1.0) == 0  # the refusals were deserialisation errors only: the instance goes on
    assert dll.fmi2FreeFMUstate(c, byref(state)) == 0
