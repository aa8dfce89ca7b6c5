"""Integration tier of the controller FMUs: the real PID/MPC/Cascade/FusionController.fmu through fmpy.

Built once per session from the shipped scenarios (cosim.controller_fmus). Checked here: fmpy validation and the
completed modelDescription; a closed loop with the plant FMU; equality with the same controller in-process on the
recorded inputs of a closed-loop run of every shipped scenario (bit for bit); the sampled-data semantics (longer,
shorter, jittered steps); FMU states through fmpy (also serialised, also into another instance); independent
instances; parameters (a new fusion weight redesigns the MPC); self-containment (numpy, scipy, osqp only); and
several different FMUs in one process (pythonfmu issue #228).
"""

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

from controllers.factory import build_controller
from controllers.fmu_build import fmu_name, start_values
from controllers.fmu_variables import FMU_KINDS, MODEL_IDENTIFIERS, config_from_values, variable_table

pytestmark = pytest.mark.fmu


def _shipped() -> tuple[str, ...]:
    from cosim.scenario import shipped_scenarios

    return tuple(sorted(shipped_scenarios()))


SCENARIOS = _shipped()  # every shipped scenario (paper_flow_control, paper_model_mismatch, ... are used by name)
#: the scenarios of the recorded-inputs test in make test (disturbances; every anomaly with jitter); the others in
#: make test-extended
CORE_SCENARIOS = ("paper_flow_control", "paper_poor_sampling")


class _Lazy(dict):
    """A dict whose missing entries are made by ``make(key)`` when first read."""

    def __init__(self, make):
        super().__init__()
        self._make = make

    def __missing__(self, key):
        value = self[key] = self._make(key)
        return value


N = 3


class Ctrl:
    """A controller FMU instantiated through fmpy's FMU2Slave; Real and Integer variables by name."""

    def __init__(self, path, name="ctrl", start=0.0, parameters=None, unzip=None):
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
        self.vars = {v.name: v for v in self.md.modelVariables}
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
            unzipDirectory=unzip or extract(str(path)),
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.fmu.setupExperiment(startTime=start)
        self.fmu.enterInitializationMode()
        self.set(**(parameters or {}))
        self.fmu.exitInitializationMode()

    def set(self, **values):
        for name, v in values.items():
            var = self.vars[name]
            if var.type == "Integer":
                self.fmu.setInteger([var.valueReference], [int(v)])
            else:
                self.fmu.setReal([var.valueReference], [float(v)])

    def set_loops(self, base, values):
        self.fmu.setReal([self.vars[f"{base}[{i + 1}]"].valueReference for i in range(len(values))], list(values))

    def get(self, *names):
        return [
            (self.fmu.getInteger if self.vars[n].type == "Integer" else self.fmu.getReal)(
                [self.vars[n].valueReference]
            )[0]
            for n in names
        ]

    def outputs(self):
        return [n for n, v in self.vars.items() if v.causality == "output"]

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


@pytest.fixture(scope="session")
def scenario_fmus(controller_fmus_of):
    """{scenario name: {kind: FMU path}}: the four controller FMUs of every shipped scenario, each scenario's
    built when it is first asked for (a run that tests one scenario builds one set)."""
    return _Lazy(controller_fmus_of)


@pytest.fixture(scope="session")
def fmus(scenario_fmus):
    return scenario_fmus["paper_flow_control"]


@pytest.fixture
def ctrl(fmus):
    made = []

    def make(kind, **kw):
        c = Ctrl(fmus[kind], **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def _spec(name):
    from cosim.controller_fmus import scenario_fmu_spec
    from cosim.scenario import load_scenario

    return scenario_fmu_spec(load_scenario(name))


# ---------------------------------------------------------------------------------------------------
# the artefact
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", FMU_KINDS)
def test_model_description_is_valid_and_complete(fmus, kind):
    from fmpy.validation import validate_fmu

    path = fmus[kind]
    assert path.name == fmu_name(kind) == f"{MODEL_IDENTIFIERS[kind]}.fmu"
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
        resource = json.loads(z.read("resources/controller.json"))
    cs = root.find("CoSimulation").attrib
    assert cs["modelIdentifier"] == MODEL_IDENTIFIERS[kind]
    for flag in ("canHandleVariableCommunicationStepSize", "canGetAndSetFMUstate", "canSerializeFMUstate"):
        assert cs[flag] == "true", flag
    desc = root.get("description")
    assert "Design model (fixed at build time" in desc and "3 loops, te = 1 s" in desc and "static gain" in desc
    if kind == "fusion":
        assert "the optimal weights of Sec. 3.3" in desc  # paper_flow_control asks for weights = "optimal"
    assert root.find("DefaultExperiment").attrib == {"startTime": "0.0", "stopTime": "1200.0", "stepSize": "1.0"}
    units = {u.get("name") for u in root.find("UnitDefinitions")}
    specs = {s.name: s for s in variable_table(kind, N)}
    svs = root.find("ModelVariables").findall("ScalarVariable")
    assert [sv.get("name") for sv in svs] == list(specs)  # the table is the interface, in value-reference order
    for sv in svs:
        s = specs[sv.get("name")]
        el = sv.find(s.type)
        assert el is not None and sv.get("description"), s.name
        if s.type == "Real":
            assert el.get("unit") in units, s.name
        if s.range is not None and math.isfinite(s.range.lo):
            assert float(el.get("min")) == s.range.lo, s.name
        if s.kind in ("input", "parameter"):
            assert el.get("start") is not None and sv.get("variability") in ("fixed", "continuous"), s.name
            assert float(el.get("start")) == resource["start"][s.name], s.name
            if s.range is not None:
                assert s.range.violation(s.name, float(el.get("start"))) == "", s.name
    n_out = sum(sv.get("causality") == "output" for sv in svs)
    ms = root.find("ModelStructure")
    assert len(ms.find("Outputs")) == n_out
    assert all(u.get("dependencies") == "" for u in ms.find("Outputs"))  # no direct feed-through (sampled data)
    assert len(ms.find("InitialUnknowns")) == n_out + 1  # the outputs and the calculated parameter te
    # every parameter a user tunes is there, with the scenario's value
    if kind == "fusion":
        w = start_values(path)
        assert [w[f"fusion.weights[{i}]"] for i in (1, 2, 3)] == list(_spec("paper_flow_control").config.fusion.weights)
        assert w["mpc.prediction_horizon"] == 25 and w["pid.kp_pct[3]"] == 7.67 and w["cascade.structure"] == 0


def test_the_variable_table_covers_every_setting():
    from controllers.fmu_variables import check_table_covers_settings

    assert check_table_covers_settings() == []


@pytest.mark.parametrize("kind", FMU_KINDS)
def test_parameters_stand_for_the_scenario_settings(fmus, kind):
    """The FMU's start values decode to the settings of the scenario run (the controllers built from both agree)."""
    spec = _spec("paper_flow_control")
    cfg = config_from_values(kind, start_values(fmus[kind]), N)
    a, b = build_controller(kind, spec.model, spec.config), build_controller(kind, spec.model, cfg)
    for c in (a, b):
        c.reset(spec.u_start, spec.y_start)
    for k in range(30):
        r = np.array(spec.r_start) + 0.5 * (k > 5)
        assert np.array_equal(a.step(float(k), spec.y_start, r), b.step(float(k), spec.y_start, r))


# ---------------------------------------------------------------------------------------------------
# closed loop, equality with in-process
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", FMU_KINDS)
def test_closed_loop_with_the_plant_fmu(fmus, built_fmu, fmu_run, kind):
    """Plant FMU and controller FMU in fmpy, Gauss-Seidel (y(t_k) -> controller -> u(t_k) -> plant): the flows
    reach the set-points, and every u equals the in-process controller's on the same measurements."""
    from cosim.plant import plant_parameters
    from cosim.scenario import load_scenario

    sc = load_scenario("paper_flow_control")
    spec = _spec(sc.name)
    params = plant_parameters(sc.plant, sc.initial_openings, 0.1)
    inputs = {f"beta[{i + 1}]": sc.initial_openings[i] for i in range(N)} | {"beta0": sc.ground_valve}
    plant = fmu_run(parameters={**params, **inputs})
    q = [f"q[{i + 1}]" for i in range(N)]
    y0 = plant.get(*q)
    c = Ctrl(fmus[kind], parameters={f"y[{i + 1}]": y0[i] for i in range(N)})
    ref = build_controller(kind, spec.model, spec.config)
    ref.reset(sc.initial_openings, y0)
    for k in range(280):
        t = float(k)
        y, r = plant.get(*q), sc.setpoints_at(t)
        c.set_loops("y", y)
        c.set_loops("r", r)
        assert c.step(t, 1.0) == 0, c.logs[-3:]
        u = c.get(*(f"u[{i + 1}]" for i in range(N)))
        u_ref = ref.step(t, y, r)
        ref.observe_applied(u_ref)
        assert u == u_ref.tolist(), (k, u, u_ref)
        plant.set_inputs(u)
        assert plant.step(t, 1.0) == 0
    # set-points of 150 s..280 s: layer 1 at 1.0, layers 2 and 3 at 1.5 and 3.0 (the step at 300 s not yet)
    assert np.allclose(plant.get(*q), [1.0, 1.5, 3.0], atol=0.03), plant.get(*q)
    assert c.get("samples") == [280.0]
    c.close()


@pytest.fixture(scope="session")
def recorded(tmp_path_factory):
    """{(scenario, kind): master results table} of in-process closed-loop runs of the shipped scenarios (each
    run when it is first asked for)."""
    from cosim.master import make_plant, run_controller
    from cosim.scenario import load_scenario

    def run(key):
        name, kind = key
        spec = _spec(name)
        plant = make_plant(load_scenario(name), None)
        try:
            return run_controller(load_scenario(name), kind, plant, spec.model, spec.weights).table
        finally:
            plant.close()

    return _Lazy(run)


@pytest.mark.slow
@pytest.mark.parametrize(
    "scenario",
    [name if name in CORE_SCENARIOS else pytest.param(name, marks=pytest.mark.extended) for name in SCENARIOS],
)
@pytest.mark.parametrize("kind", FMU_KINDS)
def test_fmu_equals_in_process_on_recorded_inputs(scenario_fmus, recorded, scenario, kind):
    """Driven with the measurements and set-points the in-process controller got in a closed-loop run of the
    scenario (1200 s, every anomaly: noise, lost samples, jittered instants), the FMU gives the same openings
    and internals, bit for bit."""
    tab = recorded[(scenario, kind)]
    path = scenario_fmus[scenario][kind]
    times = tab["time"].to_numpy()
    y_meas = tab[[f"y_meas[{i + 1}]" for i in range(N)]].to_numpy()
    r = tab[[f"r[{i + 1}]" for i in range(N)]].to_numpy()
    y0 = tab[[f"q[{i + 1}]" for i in range(N)]].to_numpy()[0]  # the master resets with the true flows at t0
    c = Ctrl(path, parameters={f"y[{i + 1}]": y0[i] for i in range(N)})
    specs = [s for s in variable_table(kind, N) if s.kind == "output" and s.key]
    names_u = [f"u[{i + 1}]" for i in range(N)]
    te = 1.0
    worst = {}
    for k in range(len(tab)):
        c.set_loops("y", y_meas[k])
        c.set_loops("r", r[k])
        t_next = times[k + 1] if k + 1 < len(tab) else (k + 1) * te
        assert c.step(float(times[k]), float(t_next - times[k])) == 0, c.logs[-3:]
        got = c.get(*names_u, *(s.name for s in specs))
        want = [*tab[names_u].iloc[k], *(tab[f"ctrl.{s.key}"].iloc[k] for s in specs)]
        for name, g, w in zip([*names_u, *(s.name for s in specs)], got, want, strict=True):
            if g != w:
                worst[name] = max(worst.get(name, 0.0), abs(g - w))
    c.close()
    assert worst == {}, f"{scenario} {kind}: outputs differ from in-process (largest differences {worst})"


# ---------------------------------------------------------------------------------------------------
# sampled-data semantics
# ---------------------------------------------------------------------------------------------------
def _in_process(kind, n_samples, y, r):
    spec = _spec("paper_flow_control")
    ref = build_controller(kind, spec.model, spec.config)
    ref.reset(spec.u_start, spec.y_start)
    out = []
    for k in range(n_samples):
        u = ref.step(float(k), y[k], r[k])
        ref.observe_applied(u)
        out.append(u.tolist())
    return out


def test_long_steps_run_several_samples_with_held_inputs(ctrl):
    """doStep(t, 3 te) runs the three samples t, t + te, t + 2 te with the inputs held at their values at t."""
    spec = _spec("paper_flow_control")
    c = ctrl("mpc")
    ys = [spec.y_start] * 12
    rs = [np.array(spec.r_start) + (0.0 if k < 3 else 0.4) for k in range(12)]
    held_y = [ys[3 * (k // 3)] for k in range(12)]
    held_r = [rs[3 * (k // 3)] for k in range(12)]
    ref = _in_process("mpc", 12, held_y, held_r)
    for j in range(4):
        c.set_loops("y", ys[3 * j])
        c.set_loops("r", rs[3 * j])
        assert c.step(3.0 * j, 3.0) == 0
        assert c.get("u[1]", "u[2]", "u[3]") == ref[3 * j + 2]  # the outputs of the last sample of the step
        assert c.get("samples") == [3.0 * (j + 1)]


def test_short_steps_hold_u_until_the_next_instant(ctrl):
    """Steps of te/4: the sample is taken by the step that starts at the instant, the others hold u."""
    spec = _spec("paper_flow_control")
    c = ctrl("pid")
    rs = [np.array(spec.r_start) + 0.3 * k for k in range(5)]
    ref = _in_process("pid", 5, [spec.y_start] * 5, rs)
    for k in range(5):
        for j in range(4):
            c.set_loops("y", spec.y_start)
            c.set_loops("r", rs[k] + (0.0 if j == 0 else 9.0))  # set-points set between instants are not sampled
            assert c.step(k + 0.25 * j, 0.25) == 0
            assert c.get("u[1]", "u[2]", "u[3]") == ref[k], (k, j)
            assert c.get("samples") == [k + 1.0]


def test_before_the_first_sample_u_is_u_start(ctrl):
    c = ctrl("fusion", parameters={"u_start[1]": 0.2, "u_start[2]": 0.3, "u_start[3]": 0.4})
    assert c.get("u[1]", "u[2]", "u[3]", "samples", "mpc.qp_iter", "te") == [0.2, 0.3, 0.4, 0.0, 0.0, 1.0]


def test_jittered_steps_take_one_sample_each_with_the_tolerance(fmus):
    """sample_tolerance = 0.5: communication points t_k + d_k (|d_k| < te/2) take exactly one sample per step;
    with 0 some steps take none and others two."""
    rng = np.random.default_rng(5)
    d = np.r_[0.0, rng.uniform(-0.45, 0.45, 39), 0.0]
    t = np.arange(41) + d
    counts = {}
    for tol in (0.5, 0.0):
        c = Ctrl(fmus["pid"], parameters={"sample_tolerance": tol})
        per_step = []
        for k in range(40):
            before = c.get("samples")[0]
            assert c.step(float(t[k]), float(t[k + 1] - t[k])) == 0
            per_step.append(c.get("samples")[0] - before)
        counts[tol] = per_step
        c.close()
    assert counts[0.5] == [1.0] * 40
    assert set(counts[0.0]) == {0.0, 1.0, 2.0} and sum(counts[0.0]) == 40.0


# ---------------------------------------------------------------------------------------------------
# FMU state, instances, parameters
# ---------------------------------------------------------------------------------------------------
def _drive(c, k0, n, y0, r0):
    out = []
    for k in range(k0, k0 + n):
        c.set_loops("y", np.array(y0) + 0.01 * math.sin(k))
        c.set_loops("r", np.array(r0) + (0.6 if (k // 15) % 2 else -0.3))
        assert c.step(float(k), 1.0) == 0, c.logs[-3:]
        out.append(c.get(*c.outputs()))
    return out


@pytest.mark.parametrize("kind", FMU_KINDS)
def test_state_save_restore_and_serialisation(ctrl, kind):
    spec = _spec("paper_flow_control")
    c = ctrl(kind)
    _drive(c, 0, 25, spec.y_start, spec.r_start)
    state = c.fmu.getFMUstate()
    ref = _drive(c, 25, 30, spec.y_start, spec.r_start)
    c.fmu.setFMUstate(state)
    assert _drive(c, 25, 30, spec.y_start, spec.r_start) == ref
    blob = c.fmu.serializeFMUstate(state)
    restored = c.fmu.deSerializeFMUstate(blob)
    c.fmu.setFMUstate(restored)
    assert _drive(c, 25, 30, spec.y_start, spec.r_start) == ref
    other = ctrl(kind, name="other")  # a serialised state restores into another instance too
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    assert _drive(other, 25, 30, spec.y_start, spec.r_start) == ref
    c.fmu.freeFMUstate(state)
    c.fmu.freeFMUstate(restored)


def test_instances_are_independent(ctrl):
    spec = _spec("paper_flow_control")
    a, b = ctrl("fusion", name="a"), ctrl("fusion", name="b", parameters={"fusion.weights[1]": 0.9})
    ref = ctrl("fusion", name="ref")
    out_a = _drive(a, 0, 20, spec.y_start, spec.r_start)
    _drive(b, 0, 20, spec.y_start, np.array(spec.r_start) + 1.0)
    assert _drive(ref, 0, 20, spec.y_start, spec.r_start) == out_a


def test_a_new_weight_redesigns_the_fusion(ctrl):
    """fusion.weights set before initialisation: the FMU builds the MPC for the generalized system of those
    weights, exactly like the in-process fusion with them."""
    import dataclasses

    spec = _spec("paper_flow_control")
    w = (0.1, 0.9, 0.5)
    c = ctrl("fusion", parameters={f"fusion.weights[{i + 1}]": w[i] for i in range(N)})
    cfg = dataclasses.replace(spec.config, fusion=dataclasses.replace(spec.config.fusion, weights=w))
    ref = build_controller("fusion", spec.model, cfg)
    ref.reset(spec.u_start, spec.y_start)
    for k in range(20):
        r = np.array(spec.r_start) + 0.5
        c.set_loops("y", spec.y_start)
        c.set_loops("r", r)
        assert c.step(float(k), 1.0) == 0
        u = ref.step(float(k), spec.y_start, r)
        assert c.get("u[1]", "u[2]", "u[3]") == u.tolist()


def test_integer_parameters_choose_structures(ctrl):
    """cascade.structure = 1 is the planned-output cascade, as in-process."""
    import dataclasses

    from controllers.cascade import PlannedOutputCascade

    spec = _spec("paper_flow_control")
    c = ctrl("cascade", parameters={"cascade.structure": 1, "cascade.inner_reference": 5})
    cfg = dataclasses.replace(
        spec.config, cascade=dataclasses.replace(spec.config.cascade, structure="planned_output", inner_reference=5)
    )
    ref = build_controller("cascade", spec.model, cfg)
    assert isinstance(ref, PlannedOutputCascade)
    ref.reset(spec.u_start, spec.y_start)
    for k in range(15):
        r = np.array(spec.r_start) + 0.5
        c.set_loops("y", spec.y_start)
        c.set_loops("r", r)
        assert c.step(float(k), 1.0) == 0
        u = ref.step(float(k), spec.y_start, r)
        ref.observe_applied(u)
        assert c.get("u[1]", "u[2]", "u[3]") == u.tolist()


# ---------------------------------------------------------------------------------------------------
# where the FMU runs, and with what
# ---------------------------------------------------------------------------------------------------
def _bare_python_path(tmp_path: Path) -> Path:
    """A folder exposing only numpy, scipy, osqp and fmpy (and their dependencies) to a ``python -S``."""
    lib = tmp_path / "lib"
    lib.mkdir()
    for mod in ("numpy", "scipy", "osqp", "fmpy", "lxml", "attr", "attrs", "msgpack", "jinja2", "markupsafe"):
        spec = find_spec(mod)
        if spec is None:
            continue
        src = Path(spec.origin).parent
        (lib / src.name).symlink_to(src)
        libs = src.parent / f"{src.name}.libs"  # vendored shared libraries of manylinux wheels
        if libs.exists():
            (lib / libs.name).symlink_to(libs)
    return lib


HOST = textwrap.dedent("""
    import json, sys
    from importlib.util import find_spec
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    for mod in ("fmu_plant", "controllers", "cosim", "pythonfmu", "control", "pandas"):
        assert find_spec(mod) is None, mod
    out = {}
    for path in sys.argv[1:]:
        md = read_model_description(path)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="iso")
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        u = []
        for k in range(30):
            f.setReal([vr["r[1]"], vr["r[2]"], vr["r[3]"]], [1.0, 2.0, 3.5])
            f.doStep(float(k), 1.0)  # fmpy raises FMICallException for any status above fmi2Warning
            u.append(f.getReal([vr["u[1]"], vr["u[2]"], vr["u[3]"]]))
        mods = sorted({m.split(".")[0] for m in sys.modules if m.startswith(("wf_", "_wf_"))})
        out[md.coSimulation.modelIdentifier] = {"u": u, "modules": mods}
    print(json.dumps({"runs": out, "files": {m: sys.modules[m].__file__ for m in sys.modules
                                             if m.startswith("_wf_") and m.endswith(".mpc")}}))
""")


def test_fmus_are_self_contained(fmus, tmp_path):
    """The four FMUs run in one fresh process where only numpy, scipy, osqp (and fmpy) can be imported: not this
    project, not pythonfmu, not python-control; each from its own private package."""
    script = tmp_path / "host.py"
    script.write_text(HOST)
    env = {"PYTHONPATH": str(_bare_python_path(tmp_path)), "PATH": os.environ.get("PATH", "")}
    proc = subprocess.run(
        [sys.executable, "-S", str(script), *(str(fmus[k]) for k in FMU_KINDS)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    for path in res["files"].values():
        assert "resources" in path  # loaded from the unpacked FMUs
    assert len(res["files"]) == 4  # each FMU loaded its own copy of the controllers (the MPC module here)
    spec = _spec("paper_flow_control")
    for kind in FMU_KINDS:
        run = res["runs"][MODEL_IDENTIFIERS[kind]]
        ref = _in_process(kind, 30, [spec.y_start] * 30, [np.array([1.0, 2.0, 3.5])] * 30)
        assert run["u"] == ref, kind


def test_different_fmus_in_one_process_do_not_clash(scenario_fmus, built_fmu, tmp_path):
    """The plant FMU, a fusion FMU of one scenario and an MPC FMU of another (and two MPC FMUs of different
    scenarios) in one process: every FMU has its own slave module and package and reads its own resources
    (pythonfmu issue #228: resources folders on sys.path share same-named modules)."""
    from fmu_plant.fmi import fmu_module_names

    fusion_a = scenario_fmus["paper_flow_control"]["fusion"]
    mpc_b = scenario_fmus["paper_model_mismatch"]["mpc"]
    mpc_a = scenario_fmus["paper_flow_control"]["mpc"]
    names = {p: fmu_module_names(p) for p in (built_fmu, fusion_a, mpc_b, mpc_a)}
    assert len({n[0] for n in names.values()}) == 4 and len({n[1] for n in names.values()}) == 4
    # the model-mismatch MPC starts from other openings: a resource of its own
    assert start_values(mpc_b)["u_start[1]"] != start_values(mpc_a)["u_start[1]"]
    script = tmp_path / "host.py"
    script.write_text(
        textwrap.dedent("""
        import json, sys
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        out = []
        fmus = []
        for path in sys.argv[1:]:   # all instantiated before any runs
            md = read_model_description(path)
            vr = {v.name: v.valueReference for v in md.modelVariables}
            f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
            f.instantiate()
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
            fmus.append((f, vr, md))
        for f, vr, md in fmus:
            names = [n for n in ("u[1]", "u[2]", "u[3]", "q[1]", "q[2]", "q[3]") if n in vr]
            first = f.getReal([vr[n] for n in names])
            for k in range(10):
                f.doStep(float(k), 1.0)
            out.append({"id": md.coSimulation.modelIdentifier, "first": first,
                        "last": f.getReal([vr[n] for n in names])})
        print(json.dumps(out))
    """)
    )
    paths = [built_fmu, fusion_a, mpc_b, mpc_a]
    proc = subprocess.run(
        [sys.executable, str(script), *map(str, paths)], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [g["id"] for g in got] == ["LayeredInjectionWell", "FusionController", "MPCController", "MPCController"]
    # each controller starts from its own scenario's u_start, and runs as that scenario's controller alone would
    for g, path, name in ((got[1], fusion_a, "paper_flow_control"), (got[2], mpc_b, "paper_model_mismatch"),
                          (got[3], mpc_a, "paper_flow_control")):  # fmt: skip
        sv = start_values(path)
        assert g["first"] == [sv[f"u_start[{i + 1}]"] for i in range(N)]
        kind = "fusion" if "Fusion" in g["id"] else "mpc"
        spec = _spec(name)
        ref = build_controller(kind, spec.model, spec.config)
        ref.reset(spec.u_start, spec.y_start)
        for k in range(10):
            u = ref.step(float(k), spec.y_start, spec.r_start)
            ref.observe_applied(u)
        assert g["last"] == u.tolist(), (g["id"], name)


# ---------------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------------
def test_build_fmu_controllers_command(tmp_path, capsys):
    """``waterflood build-fmu --controllers --scenario S`` writes the plant FMU and the four controller FMUs of S."""
    from cosim.cli import main

    assert main(["build-fmu", "--controllers", "--scenario", "paper_model_mismatch", "--out", str(tmp_path)]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(["LayeredInjectionWell.fmu", *(fmu_name(k) for k in FMU_KINDS)])
    out = capsys.readouterr().out
    assert "fusion controller of scenario paper_model_mismatch: 3 loops, te = 1 s" in out
    sv = start_values(tmp_path / "MPCController.fmu")
    assert [sv[f"u_start[{i + 1}]"] for i in range(N)] == [0.35, 0.5, 0.5]  # the scenario's openings ("well")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scenario", "paper_flow_control"], "--scenario chooses the controller FMUs' settings: add --controllers"),
        (["--controllers", "--layers", "5"], "--layers 5 differs from the 3 layers of scenario paper_flow_control"),
        (["--controllers", "--weights", "0.5,2,0.1"], "--weights"),
        (["--controllers", "--sample-tolerance", "0.7"], r"--sample-tolerance must be in \[0, 0.5\]"),
        (["--controllers", "--scenario", "no_such_scenario"], "not a shipped scenario"),
    ],
)
def test_build_fmu_controllers_bad_options(tmp_path, capsys, argv, message):
    import re

    from cosim.cli import main

    assert main(["build-fmu", *argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()
