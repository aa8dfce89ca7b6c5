"""Integration tier: the real LayeredInjectionWell.fmu through FMI importers (fmpy and libcosim)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import zipfile
from importlib.util import find_spec
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from fmu_plant import hydraulics as hy

pytestmark = pytest.mark.fmu

Q_NAMES = ("q[1]", "q[2]", "q[3]")
OUT_NAMES = (*Q_NAMES, "Q", "P", "P0", "H", "eta", "C[1]", "C0", "p_layer[2]", "beta_act[1]", "beta_act[3]")


def _schedule(k):
    """A piecewise-constant opening schedule (changes every 10 s)."""
    j = k // 10
    return [0.35 + 0.25 * math.sin(0.7 * j), 0.5 + 0.3 * math.cos(0.4 * j), 0.5 + 0.2 * math.sin(1.3 * j + 1)]


def test_model_description_is_valid_and_complete(built_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(built_fmu)) == []
    with zipfile.ZipFile(built_fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    cs = root.find("CoSimulation").attrib
    for flag in ("canHandleVariableCommunicationStepSize", "canGetAndSetFMUstate", "canSerializeFMUstate"):
        assert cs[flag] == "true", flag
    units = {u.get("name") for u in root.find("UnitDefinitions")}
    svs = root.find("ModelVariables").findall("ScalarVariable")
    for sv in svs:
        assert sv.find("Real").get("unit") in units, sv.get("name")
        assert sv.get("description"), sv.get("name")
    n_out = sum(sv.get("causality") == "output" for sv in svs)
    ms = root.find("ModelStructure")
    assert len(ms.find("Outputs")) == n_out == len(ms.find("InitialUnknowns"))
    # openings carry their range
    beta1 = next(sv for sv in svs if sv.get("name") == "beta[1]").find("Real")
    assert (beta1.get("min"), beta1.get("max"), beta1.get("unit")) == ("0.0", "1.0", "1")
    # every input and parameter carries the range the slave enforces, and starts inside it
    from fmu_plant.variables import variable_table

    specs = {s.name: s for s in variable_table(3)}
    for sv in svs:
        spec, real = specs[sv.get("name")], sv.find("Real")
        if spec.kind != "output":
            assert (float(real.get("min")), float(real.get("max"))) == (spec.bound.lo, spec.bound.hi), spec.name
            assert spec.bound.lo <= float(real.get("start")) <= spec.bound.hi, spec.name
    k1 = next(sv for sv in svs if sv.get("name") == "k[1]").find("Real")
    assert (k1.get("min"), k1.get("max")) == ("0.001", "1000.0")


def test_runs_and_converges_to_the_operating_point(fmu_run, well):
    run = fmu_run()
    beta = [0.2, 0.7, 0.6]
    run.set_inputs(beta)
    for k in range(900):
        assert run.step(float(k), 1.0) == 0
    op = hy.operating_point(well, beta)
    q = run.get(*Q_NAMES)
    assert np.allclose(q, op.q, rtol=1e-6)
    assert run.get("Q")[0] == pytest.approx(sum(q), rel=1e-14)
    assert run.get("P", "H", "eta") == pytest.approx([float(op.P), float(op.H), float(op.eta)], rel=1e-6)


def test_step_slicing_invariance_through_fmu(fmu_run):
    a, b = fmu_run(name="a"), fmu_run(name="b")
    for k in range(0, 60, 2):
        beta = _schedule(k)
        a.set_inputs(beta)
        b.set_inputs(beta)
        assert a.step(float(k), 2.0) == 0
        assert b.step(float(k), 1.0) == 0 and b.step(float(k + 1), 1.0) == 0
        assert np.max(np.abs(np.subtract(a.get(*OUT_NAMES), b.get(*OUT_NAMES)))) <= 1e-9


def test_jittered_communication_points(fmu_run):
    """Variable step sizes (canHandleVariableCommunicationStepSize): same result as regular steps."""
    rng = np.random.default_rng(2)
    a, b = fmu_run(name="a"), fmu_run(name="b")
    t = 0.0
    for k in range(40):
        beta = _schedule(10 * k)
        a.set_inputs(beta)
        b.set_inputs(beta)
        assert a.step(t, 1.0) == 0
        cut = float(rng.uniform(0.05, 0.95))
        assert b.step(t, cut) == 0
        assert b.step(t + cut, 1.0 - cut) == 0
        t = t + 1.0
        ya, yb = np.array(a.get(*OUT_NAMES)), np.array(b.get(*OUT_NAMES))
        assert np.max(np.abs(ya - yb) / np.abs(ya)) <= 1e-12


def test_state_save_restore_and_serialisation(fmu_run):
    run = fmu_run()
    for k in range(20):
        run.set_inputs(_schedule(k))
        assert run.step(float(k), 1.0) == 0
    state = run.fmu.getFMUstate()

    def segment():
        ys = []
        for k in range(20, 50):
            run.set_inputs(_schedule(k + 7))
            assert run.step(float(k), 1.0) == 0
            ys.append(run.get(*OUT_NAMES))
        return ys

    ref = segment()
    run.fmu.setFMUstate(state)
    assert segment() == ref
    blob = run.fmu.serializeFMUstate(state)
    restored = run.fmu.deSerializeFMUstate(blob)
    run.fmu.setFMUstate(restored)
    assert segment() == ref
    # a serialised state restores into another instance too
    other = fmu_run(name="other")
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    ys = []
    for k in range(20, 50):
        other.set_inputs(_schedule(k + 7))
        assert other.step(float(k), 1.0) == 0
        ys.append(other.get(*OUT_NAMES))
    assert ys == ref
    run.fmu.freeFMUstate(state)
    run.fmu.freeFMUstate(restored)


def test_instances_are_independent(fmu_run, well):
    a, b = fmu_run(name="a"), fmu_run(name="b")
    a.set_inputs([0.9, 0.9, 0.9])
    for k in range(50):
        assert a.step(float(k), 1.0) == 0
        assert b.step(float(k), 1.0) == 0
    assert np.allclose(b.get(*Q_NAMES), hy.operating_point(well).q, rtol=1e-12)
    assert not np.allclose(a.get(*Q_NAMES), b.get(*Q_NAMES))


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("beta[2]", math.nan, "beta[2]: expected a finite value, got nan"),
        ("beta[1]", 1.2, "beta[1]: opening must be in [0, 1], got 1.2"),
        ("beta0", -1.0, "beta0: opening must be >= 0, got -1.0 (range [0, 1])"),
        ("k[3]", -0.5, "k[3]: layer 3: flow resistance k must be >= 0.001 MPa/(m^3/h), got -0.5 (range [0.001, 1000]"),
        ("pump_a", 1e300, "pump_a: pump_a_m_per_m3h2 must be in [0, 10000] m/(m^3/h)^2, got 1e+300"),
        ("m[1]", 5.0, "m[1]: fixed parameter cannot change after initialisation"),
    ],
)
def test_bad_input_gives_discard_with_logged_name(fmu_run, name, value, message):
    run = fmu_run()
    assert run.step(0.0, 1.0) == 0
    before = run.get(*OUT_NAMES)
    original = run.get(name)[0]
    run.set(**{name: value})
    assert any(status == 3 and message in msg for status, msg in run.logs), run.logs
    assert run.step(1.0, 1.0) == 2  # fmi2Discard, never fatal
    assert run.get(*OUT_NAMES) == before
    # the instance is still usable: restore the value and go on
    run.set(**{name: original})
    assert run.step(1.0, 1.0) == 0


@pytest.mark.parametrize(("t", "h"), [(0.0, 0.0), (0.0, -1.0), (0.0, math.inf), (3.0, 1.0)])
def test_bad_steps_give_discard(fmu_run, t, h):
    run = fmu_run()
    assert run.step(t, h) == 2
    assert any(status == 2 and "doStep" in msg for status, msg in run.logs)
    assert run.step(0.0, 1.0) == 0


def _bare_python_path(tmp_path: Path) -> Path:
    """A folder exposing only numpy, scipy and fmpy (and fmpy's own dependencies) to a ``python -S``."""
    lib = tmp_path / "lib"
    lib.mkdir()
    for mod in ("numpy", "scipy", "fmpy", "lxml", "attr", "attrs", "msgpack"):
        spec = find_spec(mod)
        if spec is None:
            continue
        src = Path(spec.origin).parent
        (lib / src.name).symlink_to(src)
        libs = src.parent / f"{src.name}.libs"  # vendored shared libraries of manylinux wheels
        if libs.exists():
            (lib / libs.name).symlink_to(libs)
    return lib


def test_fmu_is_self_contained(built_fmu, tmp_path, fmu_run):
    """The FMU runs in a fresh process where this project (and pythonfmu) cannot be imported."""
    script = tmp_path / "host.py"
    script.write_text(
        textwrap.dedent("""
        import json, sys
        from importlib.util import find_spec
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        for mod in ("fmu_plant", "controllers", "cosim", "pythonfmu"):
            assert find_spec(mod) is None, mod
        md = read_model_description(sys.argv[1])
        vr = {v.name: v.valueReference for v in md.modelVariables}
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="iso")
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        f.setReal([vr["beta[1]"], vr["beta[2]"]], [0.2, 0.8])
        for k in range(30):
            f.doStep(float(k), 1.0)  # fmpy raises FMICallException for any status above fmi2Warning
        out = f.getReal([vr[n] for n in ("q[1]", "q[2]", "q[3]", "P")])
        mods = {m: sys.modules[m].__file__ for m in (sys.argv[2], sys.argv[3] + ".dynamics")}
        print(json.dumps({"out": out, "modules": mods}))
    """)
    )
    from fmu_plant.fmi import fmu_module_names

    env = {"PYTHONPATH": str(_bare_python_path(tmp_path)), "PATH": os.environ.get("PATH", "")}
    proc = subprocess.run(
        [sys.executable, "-S", str(script), str(built_fmu), *fmu_module_names(built_fmu)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    for path in res["modules"].values():
        assert "resources" in path  # loaded from the unpacked FMU
    run = fmu_run()
    run.set(**{"beta[1]": 0.2, "beta[2]": 0.8})
    for k in range(30):
        assert run.step(float(k), 1.0) == 0
    assert res["out"] == run.get("q[1]", "q[2]", "q[3]", "P")


def test_second_importer_libcosim_matches_fmpy(built_fmu, fmu_run):
    """libcosim (Open Simulation Platform) loads the FMU and gives fmpy's outputs (to 1e-9)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(step_size=int(1e9))  # 1 s in ns
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=str(built_fmu), instance_name="well"))
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    manipulator = CosimManipulator.create_override()
    ex.add_manipulator(manipulator)
    run = fmu_run()
    vr = run.vr
    in_refs = [vr[f"beta[{i}]"] for i in (1, 2, 3)]
    out_refs = [vr[n] for n in OUT_NAMES]
    worst = 0.0
    for k in range(60):
        beta = _schedule(k)
        assert manipulator.slave_real_values(idx, in_refs, beta)
        run.set_inputs(beta)
        assert ex.step(1)
        assert run.step(float(k), 1.0) == 0
        got = np.array(observer.last_real_values(idx, out_refs))
        ref = np.array(run.get(*OUT_NAMES))
        worst = max(worst, float(np.max(np.abs(got - ref))))
    assert worst <= 1e-9, worst
    ex.stop()


def test_other_layer_counts(tmp_path, fmu_run):
    """`--layers N`: a 1-layer and a 5-layer FMU build, validate and run."""
    from fmpy.validation import validate_fmu

    from fmu_plant.build import build_fmu

    for n in (1, 5):
        path = build_fmu(tmp_path / f"n{n}", n_layers=n)
        assert validate_fmu(str(path)) == []
        run = fmu_run(path=path)
        run.set_inputs([0.6] * n)
        for k in range(10):
            assert run.step(float(k), 1.0) == 0
        q = run.get(*(f"q[{i + 1}]" for i in range(n)))
        assert run.get("Q")[0] == pytest.approx(sum(q), rel=1e-14)


def test_fmu_ships_checked_bytecode_of_its_modules(built_fmu, tmp_path):
    """Every Python module of the FMU's resources has its checked hash-based .pyc (PEP 552) for this interpreter,
    and importing the unpacked package compiles none of them; a source edited after the build is compiled
    again (the stale .pyc is not used)."""
    import importlib.util
    import marshal

    tag = sys.implementation.cache_tag
    with zipfile.ZipFile(built_fmu) as z:
        names = set(z.namelist())
        sources = [n for n in names if n.startswith("resources/") and n.endswith(".py")]
        assert sources
        for name in sources:
            folder, _, file = name.rpartition("/")
            pyc = z.read(f"{folder}/__pycache__/{file[:-3]}.{tag}.pyc")
            source = z.read(name)
            assert pyc[:4] == importlib.util.MAGIC_NUMBER, name
            assert int.from_bytes(pyc[4:8], "little") == 0b11, name  # hash-based, checked
            assert pyc[8:16] == importlib.util.source_hash(source), name
            assert marshal.loads(pyc[16:]).co_filename == name
        z.extractall(tmp_path / "fmu")
    from fmu_plant.fmi import fmu_module_names

    _, package = fmu_module_names(built_fmu)
    resources = tmp_path / "fmu" / "resources"
    (resources / package / "dynamics.py").write_bytes((resources / package / "dynamics.py").read_bytes() + b"\n")
    script = textwrap.dedent(f"""
        import builtins, importlib, json, sys
        sys.dont_write_bytecode = True
        sys.path.insert(0, {str(resources)!r})
        compiled = []
        real = builtins.compile
        def counting(source, filename, *args, **kwargs):
            compiled.append(str(filename))
            return real(source, filename, *args, **kwargs)
        builtins.compile = counting
        mod = importlib.import_module({package!r} + ".slave")
        ours = sorted({{f.rsplit("/", 1)[-1] for f in compiled if {package!r} in f}})
        print(json.dumps({{"compiled": ours, "file": mod.__file__}}))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["file"].startswith(str(resources))
    assert res["compiled"] == ["dynamics.py"]  # the edited source only
