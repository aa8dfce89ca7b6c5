"""The native (C) controller FMUs: PID and MPC, FMI 2.0, against the in-process controllers.

Checked: fmpy validation and the variables of the pythonfmu controller FMUs; our master with ``--controller-fmu``
against the in-process controller on paper_flow_control (the PID bit for bit, the MPC's openings to the QP's
tolerance); an MPC with binding rate and soft flow limits replayed on recorded inputs (the QP path: DAQP against
OSQP with polishing); FMU state save -> run -> restore -> run bit-identical, also serialised into another
instance; bad values refused with a message naming the variable; build-fixed MPC parameters refused; two
instances independent; the FMU builds from its shipped sources alone.
"""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from native_controller_support import KINDS, SCENARIO, native_controller_fmus  # noqa: F401 - the fixture
from native_controller_support import constrained as _constrained
from native_controller_support import scenario_spec as _spec

from controllers.factory import build_controller
from controllers.fmu_variables import config_from_values, variable_table

pytestmark = pytest.mark.fmu

N = 3
IDENT = {"pid": "PIDController", "mpc": "MPCController", "cascade": "CascadeController", "fusion": "FusionController"}


@pytest.fixture(scope="module")
def fmus(native_controller_fmus) -> dict[str, Path]:  # noqa: F811 - the fixture
    return {k: native_controller_fmus[(k, "2")] for k in (*KINDS, "mpc-limits")}


class Ctrl:
    """A native controller FMU through fmpy's FMU2Slave, variables by name, log collected."""

    def __init__(
        self, path: Path, name: str = "ctrl", parameters: dict | None = None, unzip: str | None = None
    ) -> None:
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
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=unzip or extract(str(path)),
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self._log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        self._cb = cb
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.status = [self.set(k, v) for k, v in (parameters or {}).items()]
        self.fmu.exitInitializationMode()

    def _log(self, component, instance, status, category, message):  # noqa: ARG002 - fmpy's logger signature
        self.logs.append((int(status), message.decode()))

    def set(self, name: str, v) -> int:
        from fmpy.fmi1 import FMICallException

        var = self.vars[name]
        try:
            if var.type == "Integer":
                self.fmu.setInteger([var.valueReference], [int(v)])
            else:
                self.fmu.setReal([var.valueReference], [float(v)])
        except FMICallException as exc:
            return int(exc.status)
        return 0

    def set_loops(self, base: str, values) -> None:
        self.fmu.setReal([self.vars[f"{base}[{i + 1}]"].valueReference for i in range(N)], [float(x) for x in values])

    def get(self, *names: str) -> list[float]:
        return [
            (self.fmu.getInteger if self.vars[n].type == "Integer" else self.fmu.getReal)(
                [self.vars[n].valueReference]
            )[0]
            for n in names
        ]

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


@pytest.mark.parametrize("kind", KINDS)
def test_validates_and_has_the_pythonfmu_variables(fmus, kind):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmus[kind])) == []
    md = read_model_description(str(fmus[kind]))
    got = [(v.name, v.causality, v.type, v.unit or "") for v in md.modelVariables]
    want = [(s.name, s.kind, s.type, s.unit if s.type == "Real" else "") for s in variable_table(kind, N)]
    assert got == want
    assert md.coSimulation.modelIdentifier == IDENT[kind]
    with zipfile.ZipFile(fmus[kind]) as z:  # no Python inside: a shared library and C sources
        names = z.namelist()
    assert not any(n.endswith(".py") for n in names), names
    assert f"binaries/linux64/{md.coSimulation.modelIdentifier}.so" in names


def _master(fmu: Path | None, kind: str):
    from cosim.master import make_plant, run_controller
    from cosim.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    spec = _spec()
    plant = make_plant(sc, None)
    try:
        return run_controller(sc, kind, plant, spec.model, spec.weights, controller_fmu=fmu).table
    finally:
        plant.close()


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_master_run_equals_in_process(fmus, kind):
    """``waterflood run paper_flow_control --controller-fmu`` with the native FMU: the PID's openings and internals
    bit for bit; the MPC's, the cascade's and the fusion's openings to 1e-6 everywhere and, where no limit is
    active, to the tolerance of the Python path's unconstrained solve (1e-9 when it applies the closed form,
    OSQP's eps_abs 1e-8 otherwise)."""
    ref, nat = _master(None, kind), _master(fmus[kind], kind)
    cols = [f"u[{i + 1}]" for i in range(N)]
    diff = np.abs(ref[cols].to_numpy() - nat[cols].to_numpy())
    if kind == "pid":
        internals = [c for c in ref.columns if c.startswith("ctrl.")]
        assert diff.max() == 0.0
        assert (ref[internals].to_numpy() == nat[internals].to_numpy()).all()
        return
    qp = "ctrl.qp_" if kind == "mpc" else "ctrl.mpc.qp_"
    assert diff.max() <= 1e-6
    inactive = ref[qp + "active"].to_numpy() == 0
    closed_form = bool((ref[qp + "iter"].to_numpy()[inactive] == 0).all())
    assert diff[inactive].max() <= (1e-9 if closed_form else 1e-8), diff[inactive].max()
    assert (nat[qp + "fallback"] == 0).all()


@pytest.mark.slow
def test_constrained_mpc_equals_in_process_on_recorded_inputs(fmus):
    """With a rate bound of 0.02 per sample and soft upper flow limits, a limit is active in about 40 % of the
    samples, where the QP is solved (DAQP): the openings equal the in-process MPC's (OSQP, polished) to 1e-6, with
    the same samples active. (Tighter soft limits make OSQP stop at its iteration limit and apply its safe move,
    while DAQP solves them in about 30 iterations; that comparison would measure OSQP's failure.)"""
    spec = _spec()
    ref_tab = _master(None, "mpc")
    y = ref_tab[[f"y_meas[{i + 1}]" for i in range(N)]].to_numpy()
    r = ref_tab[[f"r[{i + 1}]" for i in range(N)]].to_numpy()
    cfg = _constrained(spec.config)
    mpc = build_controller("mpc", spec.model, cfg)
    mpc.reset(spec.u_start, spec.y_start)
    c = Ctrl(fmus["mpc-limits"])
    worst, active, n_active = 0.0, 0, 0
    for k in range(400):
        u_ref = mpc.step(float(k), y[k], r[k])
        mpc.observe_applied(u_ref)
        assert mpc.info["qp_fallback"] == 0
        c.set_loops("y", y[k])
        c.set_loops("r", r[k])
        assert c.step(float(k), 1.0) == 0, c.logs[-3:]
        u = np.array(c.get(*(f"u[{i + 1}]" for i in range(N))))
        worst = max(worst, float(np.abs(u - u_ref).max()))
        got_active = c.get("mpc.qp_active")[0]
        active += got_active == mpc.info["qp_active"]
        n_active += int(got_active)
    c.close()
    assert worst <= 1e-6, worst
    assert n_active > 100 and active == 400
    assert config_from_values("mpc", {**_start(fmus["mpc-limits"])}, N).mpc.du_max == (0.02,) * N


def _start(path: Path) -> dict:
    from fmpy import read_model_description

    md = read_model_description(str(path))
    return {
        v.name: (int(v.start) if v.type == "Integer" else float(v.start))
        for v in md.modelVariables
        if v.causality in ("input", "parameter")
    }


@pytest.mark.parametrize("kind", ["pid", "mpc-limits", "fusion"])
def test_state_restore_repeats_the_run_bit_for_bit(fmus, kind):
    """save -> 30 samples -> restore -> the same 30 samples, bit-identical; the serialised state into another
    instance gives the same again."""
    rng = np.random.default_rng(3)
    ys = 2.0 + rng.random((60, N))
    rs = np.tile([2.0, 1.5, 3.0], (60, 1))
    c = Ctrl(fmus[kind])
    outs = [n for n, v in c.vars.items() if v.causality == "output"]

    def run(ctrl, k0):
        got = []
        for k in range(k0, k0 + 30):
            ctrl.set_loops("y", ys[k])
            ctrl.set_loops("r", rs[k])
            assert ctrl.step(float(k), 1.0) == 0
            got.append(ctrl.get(*outs))
        return got

    run(c, 0)
    state = c.fmu.getFMUstate()
    first = run(c, 30)
    c.fmu.setFMUstate(state)
    assert run(c, 30) == first
    blob = c.fmu.serializeFMUstate(state)
    other = Ctrl(fmus[kind], name="other")
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    assert run(other, 30) == first
    c.fmu.freeFMUstate(state)
    other.close()
    c.close()


def test_bad_values_are_refused_naming_the_variable(fmus):
    c = Ctrl(fmus["mpc"], parameters={"mpc.q_weight[1]": 0.3, "u_start[2]": 0.25})
    msgs = " | ".join(m for s, m in c.logs if s >= 3)
    assert c.status == [3, 0]
    assert "mpc.q_weight[1]: fixed at build time of this native FMU" in msgs and "got 0.3" in msgs
    assert c.set("y[1]", float("nan")) == 3 and "y[1]: expected a finite value, got nan" in c.logs[-1][1]
    assert c.set("r[2]", -1.0) == 3 and "r[2]: must be in [0, 10000] m3/h, got -1.0" in c.logs[-1][1]
    assert c.set("u_start[1]", 0.5) == 3 and "cannot change after initialisation" in c.logs[-1][1]
    assert c.set("u[1]", 0.5) == 3 and "an output" in c.logs[-1][1]
    assert c.step(0.0, 1.0) == 0
    assert c.step(5.0, 1.0) == 2 and "does not continue the previous step" in c.logs[-1][1]
    assert c.step(1.0, float("inf")) == 2
    assert c.get("te") == [1.0] and c.get("samples") == [1.0]
    c.close()


def test_pid_parameters_are_tunable_before_initialisation_and_instances_independent(fmus):
    """The PID's coefficients are computed in C from the parameters: a new Kp in one instance changes its
    output as the in-process PID with that Kp, and leaves a second instance alone."""
    spec = _spec()
    a = Ctrl(fmus["pid"], name="a", parameters={"pid.kp_pct[1]": 5.0, "pid.anti_windup": 1})
    b = Ctrl(fmus["pid"], name="b")
    values = {**_start(fmus["pid"]), "pid.kp_pct[1]": 5.0, "pid.anti_windup": 1}
    ref = build_controller("pid", spec.model, config_from_values("pid", values, N))
    ref.reset(spec.u_start, spec.y_start)
    ref_b = build_controller("pid", spec.model, spec.config)
    ref_b.reset(spec.u_start, spec.y_start)
    for k in range(20):
        y, r = [1.0 + 0.01 * k, 1.4, 2.9], [2.0, 1.5, 3.0]
        for c in (a, b):
            c.set_loops("y", y)
            c.set_loops("r", r)
            assert c.step(float(k), 1.0) == 0
        assert a.get("u[1]", "u[2]", "u[3]") == ref.step(float(k), y, r).tolist()
        assert b.get("u[1]", "u[2]", "u[3]") == ref_b.step(float(k), y, r).tolist()
    a.close()
    b.close()


def test_builds_from_its_shipped_sources(fmus, tmp_path):
    """The sources/ folder alone compiles into the FMU's library (any C99 compiler: here the system cc)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    with zipfile.ZipFile(fmus["mpc"]) as z:
        z.extractall(tmp_path)
    src = tmp_path / "sources"
    files = sorted(p.name for p in src.glob("*.c"))
    proc = subprocess.run(
        [cc, "-std=c99", "-shared", "-fPIC", "-O2", "-o", str(tmp_path / "lib.so"), *files, "-lm"],
        cwd=src,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr


def test_instances_independent_in_an_odd_unpack_path(fmus, tmp_path):
    """Two fusion instances from one unpack folder whose path has a space, an umlaut, '#' and '%', stepped
    interleaved with different inputs: each equals its own in-process controller (no shared state)."""
    from fmpy import extract

    unzip = extract(str(fmus["fusion"]), str(tmp_path / "a b ü#%"))
    spec = _spec()
    pairs = []
    for j, name in enumerate(("one", "two")):
        ref = build_controller("fusion", spec.model, spec.config)
        ref.reset(spec.u_start, spec.y_start)
        pairs.append((Ctrl(fmus["fusion"], name=name, unzip=unzip), ref, 0.3 * j))
    worst = 0.0
    for k in range(40):
        for c, ref, off in pairs:
            y = np.array(spec.y_start) + off + 0.01 * k
            r = [2.0, 1.5 + off, 3.0]
            u = ref.step(float(k), y, r)
            ref.observe_applied(u)
            c.set_loops("y", y)
            c.set_loops("r", r)
            assert c.step(float(k), 1.0) == 0
            worst = max(worst, float(np.abs(np.array(c.get(*(f"u[{i + 1}]" for i in range(N)))) - u).max()))
    assert worst <= 1e-8, worst
    for c, _, _ in pairs:
        c.close()
