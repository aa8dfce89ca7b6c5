"""Fault injection on the built controller FMUs: each case in a fresh child process, through fmpy and libcosim.

For each of the four controller FMUs the table is :func:`fault_harness.generic_cases` (state bytes and crafted
states, call order, bad steps, exit without fmi2FreeInstance, libcosim) plus the controllers' own cases: bad
inputs (NaN, a flow beyond ±10000 m3/h, infinity), bad parameters (a weight outside [0, 1], a horizon of 0, a control
horizon above the prediction horizon, a real set on an Integer variable, a fixed parameter after initialisation,
the calculated te), a design that cannot be built at initialisation, an OSQP failure (survived with the safe
move and logged), a step that would run too many samples, and a SIGINT inside a sample (the step is atomic).
pythonfmu 0.7 can answer only fmi2OK, fmi2Discard (doStep) or fmi2Fatal; every case requires that nothing is
fatal or a crash, that a refusal is logged at fmi2Error naming the variable (and range), that it shows up as
fmi2Discard at the next doStep, and that the instance goes on.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fault_harness import (
    COSIM_FAILED,
    DISCARD,
    ERROR,
    OK,
    PACKAGE,
    WARNING,
    Case,
    Expect,
    FmuProfile,
    Step,
    check_case,
    generic_cases,
    run_case,
)

from controllers.fmu_variables import FMU_KINDS, variable_table
from controllers.paper import PAPER_MPC, PAPER_PID

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

U = ("u[1]", "u[2]", "u[3]", "samples")
#: a number inside each FMU's saved controller state (for the crafted-state cases)
NAN_PATH = {
    "pid": ("controller", "d", 0),
    "mpc": ("controller", "pred", 0),
    "cascade": ("controller", "pid", "y_prev", 1),
    "fusion": ("controller", "mpc", "qp", "x", 0),
}


def _profile(kind: str, path: Path) -> FmuProfile:
    outputs = U + (("mpc.qp_iter",) if kind != "pid" else ()) + (("pid.v[1]",) if kind != "mpc" else ())
    return FmuProfile(
        path=path,
        step=1.0,
        input="y[1]",
        input_value=1.5,
        outputs=outputs,
        codec="controllers.fmu_slave:encode_state,decode_state",
        exit_probe=f"{PACKAGE}.fmi:EXIT_GUARDED",
        types=("Real", "Integer"),
        state_key="controller",
        state_key_message="saved controller state",
        nan_path=NAN_PATH[kind],
        nan_message=r"\[\d\] is nan, expected a finite number",
    )


def _start() -> list[Step]:
    return [Step("instantiate"), Step("setup", (0.0,)), Step("enter")]


def _refused(name: str, pattern: str) -> Expect:
    """Logged at fmi2Error, naming the variable first."""
    return Expect(OK, ((ERROR, rf"^{name}: (.*: )?{pattern}.*value not applied"),))


def controller_cases(kind: str) -> list[Case]:
    has_mpc, has_pid = kind != "pid", kind != "mpc"
    cases: list[Case] = []
    # --- inputs during a run: refused, the next step discarded, the outputs kept, then going on ---------------
    steps = [*_start(), Step("exit"), Step("step", (0.0, 1.0)), Step("get", U)]
    ref = len(steps) - 1
    for name, value, pattern in (
        ("y[1]", float("nan"), "expected a finite value, got nan"),
        ("y[2]", -2e4, r"must be in \[-10000, 10000\] m3/h, got -20000"),
        ("r[3]", float("inf"), "expected a finite value, got inf"),
        ("r[1]", 1e300, r"must be in \[0, 10000\] m3/h, got 1e\+300"),
    ):
        steps += [
            Step("set", (name, value), _refused(name.replace("[", r"\[").replace("]", r"\]"), pattern)),
            Step("step", (1.0, 1.0), Expect(DISCARD, ((DISCARD, pattern),))),
            Step("get", U, Expect(same_values_as=ref, finite=True)),
            Step("set", (name, 1.5)),  # a valid value clears the refusal
        ]
    steps += [Step("step", (1.0, 1.0)), Step("get", U, Expect(finite=True))]
    cases.append(Case("bad-inputs", "fmpy", tuple(steps), row="NaN, a flow beyond ±10000 m3/h, infinity as input"))
    # --- parameters at initialisation ------------------------------------------------------------------------
    params: list[tuple[str, str, object, str]] = [
        ("set", "u_start[2]", 1.5, r"must be in \[0, 1\], got 1.5"),
        ("set", "sample_tolerance", 0.9, r"must be in \[0, 0.5\], got 0.9"),
        ("set", "te", 2.0, ""),  # calculated: refused as a call
    ]
    if has_pid:
        params += [
            ("set", "pid.kp_pct[1]", 0.0, r"must be in \(0, 10000\] %/\(m3/h\), got 0.0"),
            ("set", "pid.kp_pct[2]", float("inf"), "expected a finite value, got inf"),
            ("set", "pid.u_max[1]", 0.0, "u_min must be < u_max for every loop"),
            ("set_int", "pid.anti_windup", 7, r"must be in \[0, 2\], got 7"),
        ]
    if has_mpc:
        params += [
            ("set_int", "mpc.prediction_horizon", 0, r"must be in \[1, 2000\], got 0"),
            ("set_int", "mpc.control_horizon", 30, r"control_horizon must be <= prediction_horizon \(25\), got 30"),
            ("set", "mpc.q_weight[1]", -1.0, r"must be in \[0, 1e\+12\]"),
            ("set", "mpc.correction[2]", 2.0, r"must be in \[0, 1\], got 2.0"),
            ("set", "mpc.prediction_horizon", 10.0, ""),  # a real on an Integer variable: refused as a call
        ]
    if kind == "fusion":
        params += [
            ("set", "fusion.weights[1]", 1.5, r"must be in \[0, 1\], got 1.5"),
            ("set", "fusion.weights[3]", -0.1, r"must be in \[0, 1\], got -0.1"),
            ("set_int", "fusion.structure", 3, r"must be in \[0, 2\], got 3"),
        ]
    steps = _start()
    for op, name, value, pattern in params:
        esc = name.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")
        if pattern:
            steps.append(Step(op, (name, value), _refused(esc, pattern)))
        elif name == "te":
            steps.append(Step(op, (name, value), Expect(OK, ((ERROR, "te is calculated from the design model"),))))
        else:
            steps.append(Step(op, (name, value), Expect(OK, ((ERROR, "is an Integer variable, not a Real"),))))
    steps += [
        Step("exit"),
        Step("step", (0.0, 1.0), Expect(DISCARD)),  # the refused calls are reported once, the values every time
        Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, r"must be in \[0, 1\], got 1.5"),))),
    ]
    cases.append(Case("bad-parameters-at-initialisation", "fmpy", tuple(steps), row="weight, horizon, gains"))
    # a refused value is not applied: setting the value it has (the scenario's) again clears the refusal
    name, value = (
        ("pid.kp_pct[1]", PAPER_PID["kp_pct"][0]) if has_pid else ("mpc.q_weight[1]", PAPER_MPC["q_weight"][0])
    )
    cases.append(
        Case(
            "refused-parameter-cleared",
            "fmpy",
            (
                *_start(),
                Step("set", (name, -5.0), Expect(OK, ((ERROR, "value not applied"),))),
                Step("exit"),
                Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, "value not applied"),))),
                Step("get", (name,), Expect(finite=True)),
                Step("set", (name, value)),  # unchanged, so allowed after initialisation: clears the refusal
                Step("step", (0.0, 1.0)),
            ),
            row="weight, horizon, gains",
        )
    )
    # --- fixed after initialisation ----------------------------------------------------------------------------
    name = "fusion.weights[2]" if kind == "fusion" else "pid.td_s[1]" if has_pid else "mpc.r_weight[1]"
    cases.append(
        Case(
            "fixed-parameter-after-initialisation",
            "fmpy",
            (
                *_start(),
                Step("exit"),
                Step("step", (0.0, 1.0)),
                Step(
                    "set", (name, 0.123), Expect(OK, ((ERROR, "fixed parameter cannot change after initialisation"),))
                ),
                Step("step", (1.0, 1.0), Expect(DISCARD, ((DISCARD, "fixed parameter cannot change"),))),
            ),
            row="a fixed parameter after initialisation",
        )
    )
    # --- a design that cannot be built at initialisation ---------------------------------------------------------
    if kind in ("cascade", "fusion"):
        design = (
            [Step("set_int", ("cascade.structure", 1)), Step("set_int", ("cascade.inner_reference", 100))]
            if kind == "cascade"
            else [Step("set_int", ("fusion.structure", 1)), Step("set_int", ("cascade.inner_reference", 100))]
        )
        cases.append(
            Case(
                "design-fails-at-initialisation",
                "fmpy",
                (
                    *_start(),
                    *design,
                    Step(
                        "exit", (), Expect(OK, ((ERROR, "cannot be built: inner_reference must be <= the prediction"),))
                    ),
                    Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, "cannot be built"),))),
                    Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, "cannot be built"),))),
                    Step("get", U, Expect(finite=True)),
                    Step("reset"),
                    *_start()[1:],
                    Step("exit"),
                    Step("step", (0.0, 1.0)),  # a fresh instance with the start values runs
                ),
                row="a design that cannot be built",
            )
        )
    # --- OSQP failure: logged, survived with the safe move ------------------------------------------------------
    if has_mpc:
        cases.append(
            Case(
                "osqp-failure-survived",
                "fmpy",
                (
                    *_start(),
                    Step("set_int", ("mpc.max_iter", 1)),  # never converged: OSQP_MAX_ITER_REACHED every sample
                    # a rate bound the unconstrained move breaks, so that OSQP is called (without an active bound
                    # the MPC applies its closed form and never calls it)
                    Step("set", ("mpc.du_max[1]", 1e-3)),
                    Step("set", ("r[1]", 3.5)),
                    Step("exit"),
                    Step("step", (0.0, 1.0), Expect(OK, ((WARNING, r"QP was not solved .*safe move"),))),
                    Step("get", ("mpc.qp_fallback", "mpc.qp_status"), Expect(finite=True)),
                    Step("step", (1.0, 5.0), Expect(OK, ((WARNING, "safe move"),))),
                    Step("get", U, Expect(finite=True)),
                ),
                row="an OSQP failure inside the FMU",
            )
        )
    # --- a step that would run too many samples ---------------------------------------------------------------
    cases.append(
        Case(
            "too-many-samples",
            "fmpy",
            (
                *_start(),
                Step("exit"),
                Step("step", (0.0, 1e6), Expect(DISCARD, ((DISCARD, "more than 10000 control samples"),))),
                Step("step", (0.0, 10000.5), Expect(DISCARD)),
                Step("step", (0.0, 1.0)),
                Step("step", (1.0, 0.25)),  # no instant: holds
                Step("get", ("samples",)),
            ),
            row="doStep of 1e6 s",
        )
    )
    # --- SIGINT inside a sample: the step is atomic --------------------------------------------------------------
    # a function every sample calls (the MPC's QP is skipped where its closed form meets every bound)
    hook = f"{PACKAGE}.mpc:MPC._step" if has_mpc else f"{PACKAGE}.pid:PID.step"
    steps = [*_start(), Step("set", ("r[1]", 3.0)), Step("exit"), Step("step", (0.0, 1.0)), Step("get", U)]
    steps += [Step("get_state", ("before",)), Step("step", (1.0, 3.0)), Step("get", U)]
    after = len(steps) - 1  # three samples later
    steps += [
        Step("set_state", ("before",)),
        Step(
            "interrupted_step",
            (1.0, 3.0, hook, 2),
            Expect(OK, ((WARNING, r"doStep: SIGINT arrived during the call; the call was completed"),), values=(1.0,)),
        ),
        Step("get", U, Expect(same_values_as=after)),  # the step completed, as it did uninterrupted
        Step("step", (4.0, 1.0)),  # and the instance goes on
    ]
    cases.append(Case("interrupt-inside-sample", "fmpy", tuple(steps), row="SIGINT during an FMU doStep (FMU side)"))
    # --- libcosim: initial values and overrides through its API -------------------------------------------------
    cases.append(
        Case(
            "cosim-negative-flow",
            "libcosim",
            (
                Step("step", (3,)),
                Step("override", ("y[2]", -2e4)),
                Step(
                    "step", (1,), Expect(COSIM_FAILED, ((0, r"y\[2\]: must be in \[-10000, 10000\] m3/h, got -20000"),))
                ),
            ),
            row="NaN, a flow beyond ±10000 m3/h, infinity as input",
        )
    )
    if has_mpc:
        cases.append(
            Case(
                "cosim-horizon-zero",
                "libcosim",
                (
                    Step("initial_int", ("mpc.prediction_horizon", 0)),
                    Step("step", (1,), Expect(COSIM_FAILED, ((0, r"mpc.prediction_horizon: must be in \[1, 2000\]"),))),
                ),
                row="weight, horizon, gains",
            )
        )
    if kind == "fusion":
        cases.append(
            Case(
                "cosim-weight-outside",
                "libcosim",
                (
                    Step("initial", ("fusion.weights[1]", 1.5)),
                    Step("step", (1,), Expect(COSIM_FAILED, ((0, r"fusion.weights\[1\]: must be in \[0, 1\]"),))),
                ),
                row="weight, horizon, gains",
            )
        )
    return cases


def _cases() -> list[tuple[str, Case]]:
    out = []
    for kind in FMU_KINDS:
        dummy = _profile(kind, Path("unused.fmu"))
        out += [(kind, c) for c in generic_cases(dummy) + controller_cases(kind)]
    return out


@pytest.fixture(scope="module")
def controller_fmus(controller_fmus_of):
    return controller_fmus_of("paper_flow_control")


@pytest.mark.parametrize(("kind", "case"), _cases(), ids=lambda x: x if isinstance(x, str) else f"{x.importer}-{x.id}")
def test_fault_case(controller_fmus, kind, case, tmp_path):
    res = run_case(_profile(kind, controller_fmus[kind]), case, tmp_path)
    check_case(res)
    if case.exit == "leak" and case.importer == "fmpy":
        assert res.exit_probe, f"case {case.id!r}: the exit work-around was not registered ({res.output[-2000:]})"


def test_every_parameter_range_is_enforced():
    """Every parameter and input has a range (infinite ends only where infinity is a value, e.g. ti_s = INF)."""
    for kind in FMU_KINDS:
        for s in variable_table(kind, 3):
            if s.kind in ("input", "parameter"):
                assert s.range is not None, (kind, s.name)


@pytest.mark.parametrize("kind", ["mpc", "fusion"])
@pytest.mark.parametrize("exit_mode", ["free", "leak"])
def test_c_host_exits_cleanly(controller_fmus, tmp_path, kind, exit_mode):
    """In a C host pythonfmu starts the interpreter itself (the FMU imports numpy, scipy and osqp there)."""
    import subprocess
    import zipfile
    from xml.etree import ElementTree as ET

    from test_fmu_faults import _c_host_env

    env, reason = _c_host_env()
    if env is None:
        pytest.skip(reason)
    cc, libpython, site = env
    host = tmp_path / "host"
    subprocess.run([cc, "-o", str(host), str(Path(__file__).with_name("fmi_c_host.c")), "-ldl"], check=True)
    unzip = tmp_path / "fmu"
    with zipfile.ZipFile(controller_fmus[kind]) as z:
        z.extractall(unzip)
        root = ET.fromstring(z.read("modelDescription.xml"))
    ident = root.find("CoSimulation").get("modelIdentifier")
    proc = subprocess.run(
        [str(host), str(unzip / f"binaries/linux64/{ident}.so"), (unzip / "resources").as_uri(), root.get("guid"),
         exit_mode],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(site), "LD_PRELOAD": str(libpython), "PATH": ""},
    )  # fmt: skip
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stdout[-2000:]} {proc.stderr[-2000:]}"
    statuses = [line for line in proc.stdout.splitlines() if not line.startswith("log ")]
    assert statuses[:6] == ["setupExperiment 0", "enterInitializationMode 0", "exitInitializationMode 0",
                            "doStep 0", "doStep 0", "doStep 0"]  # fmt: skip
    assert statuses[6:8] == ["deSerializeFMUstate 0", "setFMUstate 0"]
    assert statuses[8] == "doStep 2" and statuses[-1] == "exit"
