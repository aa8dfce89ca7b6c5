"""Fault injection on the built plant FMU: each case in a fresh child process, through fmpy and libcosim.

The table is :func:`fault_harness.generic_cases` (state bytes, call order, exit) for this FMU plus the plant's
own cases (parameter and input ranges, micro-step bounds, the longest step, an interrupt inside a step). A
crash of the child (a signal) fails the case with its name. pythonfmu 0.7 can answer only fmi2OK, fmi2Discard
(doStep) or fmi2Fatal; the cases require that nothing is fatal, that a refusal is logged at fmi2Error naming the
call or variable (and range), that it shows up as fmi2Discard at the next doStep, and that the instance goes on.
"""

from __future__ import annotations

import math
import re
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

from fmu_plant.variables import MAX_STEP_MICRO_STEPS, variable_table

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

OUTPUTS = ("q[1]", "q[2]", "q[3]", "Q", "P", "P0", "H", "beta_act[1]")


def _profile(path: Path) -> FmuProfile:
    return FmuProfile(
        path=path,
        step=1.0,
        input="beta[1]",
        input_value=0.4,
        outputs=OUTPUTS,
        codec="fmu_plant.slave:encode_state,decode_state",
        exit_probe=f"{PACKAGE}.fmi:EXIT_GUARDED",
    )


def _outside(bound) -> list[float]:
    """Values just outside a range: the open end itself, else a little beyond; and far beyond (1e300)."""
    lo = bound.lo if bound.lo_open else bound.lo - max(1e-3, abs(bound.lo) * 0.01)
    hi = bound.hi if bound.hi_open else bound.hi + max(1e-3, abs(bound.hi) * 0.01)
    return [lo, hi, 1e300, -1e300]


def _range_pattern(name: str) -> str:
    """A message naming the variable and giving its range (in interval notation)."""
    return rf"^{re.escape(name)}: .*(range [\[(]|must be in [\[(]).*value not applied"


def _start() -> list[Step]:
    return [Step("instantiate"), Step("setup", (0.0,)), Step("enter")]


def plant_cases(p: FmuProfile) -> list[Case]:
    from fmu_plant.params import load_well
    from fmu_plant.variables import input_start_values, parameter_values

    well = load_well()
    start_values = parameter_values(well, well.beta_init, 0.1)
    start_values.update(input_start_values(well))  # the openings and the offsets d_<parameter> (0)
    specs = [s for s in variable_table(3) if s.kind != "output"]
    cases: list[Case] = []
    # every input and parameter, outside its range during initialisation (every parameter may be set there)
    steps = _start()
    for s in specs:
        for v in _outside(s.bound):
            steps.append(Step("set", (s.name, v), Expect(logs=((ERROR, _range_pattern(s.name)),))))
        steps.append(Step("set", (s.name, start_values[s.name])))  # the valid value clears the refusal
    steps += [Step("exit"), Step("step", (0.0, 1.0)), Step("get", OUTPUTS, Expect(finite=True))]
    cases.append(Case("ranges-at-initialisation", "fmpy", tuple(steps), row="parameter and input ranges"))
    # one of them left outside: the first step is discarded, naming the variable and its range
    cases.append(
        Case(
            "range-left-at-initialisation",
            "fmpy",
            (
                *_start(),
                Step("set", ("rho", 5000.0), Expect(logs=((ERROR, r"rho: rho_kg_m3 must be in \[800, 1300\]"),))),
                Step("exit"),
                Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, r"rho_kg_m3 must be in \[800, 1300\]"),))),
                Step("set", ("rho", 1000.0)),  # the valid (unchanged) value clears it
                Step("step", (0.0, 1.0)),
            ),
            row="parameter and input ranges",
        )
    )
    # the tunables during a run: 1e300 is refused, P0 stays finite and unchanged, the next step discarded
    steps = [*_start(), Step("exit"), Step("step", (0.0, 1.0)), Step("get", OUTPUTS)]
    ref = len(steps) - 1
    for name in ("pump_a", "pump_H0", "k[1]", "C0_max", "b[2]", "p_supply", "pump_Q_bep", "pump_eta_max"):
        steps += [
            Step("set", (name, 1e300), Expect(logs=((ERROR, _range_pattern(name)),))),
            Step("step", (1.0, 1.0), Expect(DISCARD, ((DISCARD, rf"{re.escape(name)}: .*1e\+300"),))),
            Step("get", OUTPUTS, Expect(same_values_as=ref, finite=True)),
            Step("set", (name, start_values[name])),  # the valid value clears the refusal
        ]
    steps.append(Step("step", (1.0, 1.0)))
    cases.append(Case("tunables-1e300", "fmpy", tuple(steps), row="tunables set to 1e300"))
    # micro_step bounds, refused at initialisation: the first step returns at once with fmi2Discard
    for v in (1e-9, 10.0):
        cases.append(
            Case(
                f"micro-step-{v:g}",
                "fmpy",
                (
                    *_start(),
                    Step(
                        "set",
                        ("micro_step", v),
                        Expect(logs=((ERROR, r"^micro_step: internal step must be .*\[0\.001, 1\] s"),)),
                    ),
                    Step("exit"),
                    Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, "micro_step"),))),
                ),
                row="micro_step = 1e-9 s at initialisation",
            )
        )
    # the longest communication step: refused above, accepted at the limit
    limit = MAX_STEP_MICRO_STEPS * 0.1
    cases.append(
        Case(
            "long-step",
            "fmpy",
            (
                *_start(),
                Step("exit"),
                Step("step", (0.0, 1e6), Expect(DISCARD, ((DISCARD, rf"largest communication step is {limit:g} s"),))),
                Step("step", (0.0, limit * (1 + 1e-12)), Expect(DISCARD)),
                Step("step", (0.0, 1.0)),
                Step("step", (1.0, limit)),
                Step("get", OUTPUTS, Expect(finite=True)),
            ),
            row="doStep of 1e6 s",
        )
    )
    # a SIGINT that arrives inside the plant step: the step completes (fmi2OK, a warning naming the call), and the
    # host gets its KeyboardInterrupt after the call; the step is the one an uninterrupted instance makes
    hook = f"{PACKAGE}.dynamics:WellDynamics._advance_one"
    cases.append(
        Case(
            "interrupt-inside-step",
            "fmpy",
            (
                *_start(),
                Step("exit"),
                Step("step", (0.0, 1.0)),
                Step("get_state", ("before",)),
                Step(
                    "interrupted_step",
                    (1.0, 1.0, hook, 1),
                    Expect(
                        OK,
                        ((WARNING, r"doStep: SIGINT arrived during the call; the call was completed"),),
                        values=(1.0,),
                    ),
                ),
                Step("get", OUTPUTS),
                Step("set_state", ("before",)),
                Step("step", (1.0, 1.0)),
                Step("get", OUTPUTS, Expect(same_values_as=7)),  # the interrupted step is the normal step
                Step("step", (2.0, 1.0)),
            ),
            row="SIGINT during an FMU doStep (FMU side)",
        )
    )
    # issue 20: the ground valve below its physical minimum is refused by name; closed (0) is exact
    cases.append(
        Case(
            "beta0-below-its-minimum",
            "fmpy",
            (
                *_start(),
                Step("exit"),
                Step("step", (0.0, 1.0)),
                Step(
                    "set", ("beta0", 1e-200), Expect(OK, ((ERROR, r"beta0: opening must be 0 \(closed\) or >= 1e-06"),))
                ),
                Step("step", (1.0, 1.0), Expect(DISCARD)),
                Step("set", ("beta0", 0.0)),
                Step("step", (1.0, 1.0)),
                Step("get", ("Q",), Expect(values=(0.0,))),
            ),
            row="beta0 <= 1e-200",
        )
    )
    # issue 20: cross-parameter checks at the end of initialisation, whatever the order of the start values
    for order in (("Pm", "b[1]"), ("b[1]", "Pm")):
        cases.append(
            Case(
                f"start-values-{'-then-'.join(order)}",
                "fmpy",
                (
                    *_start(),
                    *(Step("set", (name, {"Pm": 100.0, "b[1]": 10.0}[name])) for name in order),
                    Step("exit"),
                    Step("step", (0.0, 1.0)),
                    Step("get", ("Pm", "b[1]"), Expect(values=(100.0, 10.0))),
                ),
                row="start values Pm = 100, b[1] = 10",
            )
        )
    # --- libcosim: initial values and overrides through its API ---------------------------------------
    cases += [
        Case(
            "cosim-range-at-initialisation",
            "libcosim",
            (
                Step("initial", ("k[1]", 1e300)),
                Step("step", (1,), Expect(COSIM_FAILED, ((0, r"k\[1\]: .*must be in \[0\.001, 1000\]"),))),
            ),
            row="parameter and input ranges",
        ),
        Case(
            "cosim-tunable-1e300",
            "libcosim",
            (
                Step("step", (3,)),
                Step("override", ("pump_a", 1e300)),
                Step("step", (1,), Expect(COSIM_FAILED, ((0, r"pump_a: .*must be in \[0, 10000\]"),))),
            ),
            row="tunables set to 1e300",
        ),
        Case(
            "cosim-micro-step-1e-9",
            "libcosim",
            (Step("initial", ("micro_step", 1e-9)), Step("step", (1,), Expect(COSIM_FAILED, ((0, "micro_step"),)))),
            row="micro_step = 1e-9 s at initialisation",
        ),
        Case(
            "cosim-long-step",
            "libcosim",
            (Step("step", (1,), Expect(COSIM_FAILED, ((0, "largest communication step"),))),),
            step_size=1e6,
            row="doStep of 1e6 s",
        ),
    ]
    return cases


def _cases() -> list[Case]:
    dummy = _profile(Path("unused.fmu"))
    return generic_cases(dummy) + plant_cases(dummy)


@pytest.fixture(scope="module")
def profile(built_fmu) -> FmuProfile:
    return _profile(built_fmu)


@pytest.mark.parametrize("case", _cases(), ids=lambda c: f"{c.importer}-{c.id}")
def test_fault_case(profile, case, tmp_path):
    res = run_case(profile, case, tmp_path)
    check_case(res)
    if case.exit == "leak" and case.importer == "fmpy":
        assert res.exit_probe, f"case {case.id!r}: the exit work-around was not registered ({res.output[-2000:]})"


def test_bounds_table_covers_every_input_and_parameter():
    """Every input and parameter has a finite range, and the defaults lie inside it."""
    from fmu_plant.params import load_well
    from fmu_plant.variables import parameter_values

    well = load_well()
    values = parameter_values(well, well.beta_init, 0.1)
    for s in variable_table(3):
        if s.kind == "output":
            continue
        assert s.bound is not None and math.isfinite(s.bound.lo) and math.isfinite(s.bound.hi), s.name
        if s.name in values:
            assert s.bound.contains(values[s.name]), (s.name, values[s.name], s.bound.interval)


def _c_host_env():
    """Compiler, shared libpython and package folder needed to load the FMU from a C program, or a skip reason."""
    import shutil
    import sysconfig

    import numpy

    cc = shutil.which("cc") or shutil.which("gcc")
    libpython = Path(sysconfig.get_config_var("LIBDIR") or "", sysconfig.get_config_var("LDLIBRARY") or "")
    if cc is None or not libpython.name.endswith(".so") or not libpython.is_file():
        return None, "needs a C compiler and a shared libpython"
    return (cc, libpython, Path(numpy.__file__).resolve().parents[1]), ""


@pytest.mark.parametrize("exit_mode", ["free", "leak"])
def test_c_host_exits_cleanly(built_fmu, tmp_path, exit_mode):
    """In a C host pythonfmu starts the interpreter itself; every exit used to abort (heap corruption)."""
    import subprocess
    import zipfile
    from xml.etree import ElementTree as ET

    env, reason = _c_host_env()
    if env is None:
        pytest.skip(reason)
    cc, libpython, site = env
    host = tmp_path / "host"
    subprocess.run([cc, "-o", str(host), str(Path(__file__).with_name("fmi_c_host.c")), "-ldl"], check=True)
    unzip = tmp_path / "fmu"
    with zipfile.ZipFile(built_fmu) as z:
        z.extractall(unzip)
        guid = ET.fromstring(z.read("modelDescription.xml")).get("guid")
    proc = subprocess.run(
        [str(host), str(unzip / "binaries/linux64/LayeredInjectionWell.so"), (unzip / "resources").as_uri(), guid,
         exit_mode],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(site), "LD_PRELOAD": str(libpython), "PATH": ""},
    )  # fmt: skip
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stdout[-2000:]} {proc.stderr[-2000:]}"
    lines = proc.stdout.splitlines()
    statuses = [line for line in lines if not line.startswith("log ")]
    assert statuses[:8] == [
        "setupExperiment 0",
        "enterInitializationMode 0",
        "exitInitializationMode 0",
        "doStep 0",
        "doStep 0",
        "doStep 0",
        "deSerializeFMUstate 0",
        "setFMUstate 0",
    ]
    assert statuses[8] == "doStep 2" and statuses[-1] == "exit"
    assert any(line.startswith("log 3: setFMUstate: state refused") for line in lines)
