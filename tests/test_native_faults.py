"""The plant fault tables against the native FMI 2.0 plant, each case in a fresh child process (fmpy, libcosim).

The table of :mod:`test_fmu_faults` (state bytes, call order, exit, parameter and input ranges, micro-step
bounds, the longest step, libcosim's initial values and overrides), with the statuses the FMI standard asks
for: a refused value or call answers fmi2Error at once (pythonfmu could only log it), a refused step
fmi2Discard, a second fmi2Terminate fmi2Warning; the message names the call or the variable and its range, and
the instance stays usable (the next valid call works). Cross-parameter checks are made when initialisation
ends, so the order in which start values are set does not matter. With ``make test-native-sanitize`` the FMU's
binary is built with AddressSanitizer and UBSan and every child runs with their runtimes.

libcosim's cases with a refused initial value are left out: libcosim (libcosimpy 0.0.6) ends the process (``std::terminate``
from its worker thread) when fmi2SetReal answers fmi2Error during its initialisation, which is what the standard
asks the FMU to answer; its long-step case (fmi2Discard) is kept.

Entry points that Python cannot reach (NULL pointers, FMI 3.0 array lengths) are abused from C in
:mod:`test_native_host`.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from fault_harness import (
    COSIM_FAILED,
    DISCARD,
    ERROR,
    OK,
    WARNING,
    Case,
    Expect,
    FmuProfile,
    Step,
    check_case,
    run_case,
)
from native_support import native_fmus, sanitizer_env

from fmu_plant.variables import MAX_STEP_MICRO_STEPS, variable_table

__all__ = ["native_fmus"]

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

OUTPUTS = ("q[1]", "q[2]", "q[3]", "Q", "P", "P0", "H", "beta_act[1]")
H = 1.0
INPUT = "beta[1]"


def _start() -> list[Step]:
    return [Step("instantiate"), Step("setup", (0.0,)), Step("enter"), Step("exit")]


def _refused_state(pattern: str) -> Expect:
    return Expect(ERROR, ((ERROR, r"setFMUstate: state refused.*" + pattern),))


def _outside(bound) -> list[float]:
    lo = bound.lo if bound.lo_open else bound.lo - max(1e-3, abs(bound.lo) * 0.01)
    hi = bound.hi if bound.hi_open else bound.hi + max(1e-3, abs(bound.hi) * 0.01)
    return [lo, hi, 1e300, -1e300]


def _range_pattern(name: str) -> str:
    return rf"^{re.escape(name)}: .*(range [\[(]|must be in [\[(]).*value not applied"


def generic_cases() -> list[Case]:
    run = [*_start(), Step("set", (INPUT, 0.4)), Step("step", (0.0, H)), Step("step", (H, H))]
    saved = [Step("get_state", ("good",)), Step("serialize", ("good", "good")), Step("get", OUTPUTS)]
    i_ref = len(run) + 2
    after = 2 * H

    def bad_blob(case_id: str, blob: tuple, pattern: str, repeat: int = 1) -> Case:
        steps = [*run, *saved]
        for _ in range(repeat):
            steps += [
                Step("deserialize", (blob, "bad"), Expect(ERROR, ((ERROR, "deSerializeFMUstate: .*" + pattern),))),
                Step("set_state", ("bad",), _refused_state("NULL state")),
                Step("get", OUTPUTS, Expect(same_values_as=i_ref)),
                Step("step", (after, H), Expect(DISCARD, ((DISCARD, "setFMUstate: state refused"),))),
                Step("free_state", ("bad",)),
            ]
        steps += [
            Step("deserialize", (("blob", "good"), "again")),
            Step("set_state", ("again",)),
            Step("step", (after, H)),
        ]
        return Case(case_id, "fmpy", tuple(steps), row="fmi2DeSerializeFMUstate with bad bytes")

    order = "out-of-order calls"
    return [
        bad_blob("state-empty-bytes", ("empty",), "shorter than the 46-byte header", repeat=3),
        bad_blob("state-truncated", ("truncate", "good", 0.5), "truncated"),
        bad_blob("state-random-bytes", ("random", 300, 7), "do not start with", repeat=2),
        bad_blob("state-random-same-length", ("random_like", "good", 11), "do not start with"),
        bad_blob("state-bit-flip", ("flip", "good", -20), "checksum mismatch", repeat=2),
        bad_blob("state-future-version", ("version", "good", 99), "unsupported state format version 99"),
        Case(
            "state-round-trip",
            "fmpy",
            (
                *run,
                *saved,
                Step("step", (after, H)),
                Step("deserialize", (("blob", "good"), "copy")),
                Step("set_state", ("copy",)),
                Step("get", OUTPUTS, Expect(same_values_as=i_ref)),
                Step("step", (after, H)),
                Step("set_state", ("good",)),
                Step("step", (after, H)),
            ),
            row="(control) a valid state restores",
        ),
        Case(
            "after-terminate",
            "fmpy",
            (
                *run,
                Step("terminate"),
                Step("step", (after, H), Expect(ERROR, ((ERROR, r"doStep.*not allowed after fmi2Terminate"),))),
                Step("set", (INPUT, 0.4), Expect(ERROR, ((ERROR, r"setReal.*not allowed after fmi2Terminate"),))),
                Step("get", OUTPUTS, Expect(finite=True)),
                Step("terminate", (), Expect(WARNING, ((WARNING, "already terminated"),))),
                Step("reset"),
                *_start()[1:],
                Step("step", (0.0, H)),
            ),
            row="doStep, setReal after fmi2Terminate",
        ),
        Case(
            "step-before-initialisation",
            "fmpy",
            (
                Step("instantiate"),
                Step("step", (0.0, H), Expect(ERROR, ((ERROR, "before fmi2ExitInitializationMode"),))),
                Step("setup", (0.0,)),
                Step("enter"),
                Step("step", (0.0, H), Expect(ERROR, ((ERROR, "before fmi2ExitInitializationMode"),))),
                Step("exit"),
                Step("step", (0.0, H)),
            ),
            row=order,
        ),
        Case(
            "get-before-initialisation",
            "fmpy",
            (Step("instantiate"), Step("get", OUTPUTS, Expect(finite=True)), *_start()[1:], Step("step", (0.0, H))),
            row=order,
        ),
        Case(
            "setup-twice",
            "fmpy",
            (
                Step("instantiate"),
                Step("setup", (0.0,)),
                Step("setup", (5.0,), Expect(WARNING, ((WARNING, "setupExperiment called again"),))),
                Step("enter"),
                Step("exit"),
                Step("step", (5.0, H)),
            ),
            row=order,
        ),
        Case(
            "setup-after-initialisation",
            "fmpy",
            (
                *_start(),
                Step("setup", (3.0,), Expect(ERROR, ((ERROR, "setupExperiment: not allowed in phase 'stepping'"),))),
                Step("step", (0.0, H), Expect(DISCARD, ((DISCARD, "an earlier call was refused: setupExperiment"),))),
                Step("step", (0.0, H)),
            ),
            row=order,
        ),
        Case(
            "enter-exit-twice",
            "fmpy",
            (
                Step("instantiate"),
                Step(
                    "exit", (), Expect(ERROR, ((ERROR, "exitInitializationMode: not allowed in phase 'instantiated'"),))
                ),
                Step("setup", (0.0,)),
                Step("enter"),
                Step("enter", (), Expect(ERROR, ((ERROR, "enterInitializationMode: not allowed"),))),
                Step("exit"),
                Step("exit", (), Expect(ERROR, ((ERROR, "exitInitializationMode: not allowed in phase 'stepping'"),))),
                Step("step", (0.0, H), Expect(DISCARD)),
                Step("step", (0.0, H)),
            ),
            row=order,
        ),
        Case("reset-mid-run", "fmpy", (*run, Step("reset"), *_start()[1:], Step("step", (0.0, H))), row=order),
        Case(
            "bad-steps",
            "fmpy",
            (
                *_start(),
                Step("step", (0.0, 0.0), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (0.0, -H), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (0.0, float("nan")), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (float("nan"), H), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (0.0, float("inf")), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (7.0 * H, H), Expect(DISCARD, ((DISCARD, "does not continue"),))),
                Step("step", (0.0, H)),
            ),
            row=order,
        ),
        Case(
            "unknown-references-and-types",
            "fmpy",
            (
                *_start(),
                Step("set_vr", (999_999, 1.0), Expect(ERROR, ((ERROR, "no variable has value reference 999999"),))),
                Step("get_vr", (999_999,), Expect(ERROR, ((ERROR, "no variable has value reference 999999"),))),
                Step("set_integer", (0, 3), Expect(ERROR, ((ERROR, "no Integer variables"),))),
                Step("set_boolean", (0, 1), Expect(ERROR, ((ERROR, "no Boolean variables"),))),
                Step("get_integer", (0,), Expect(ERROR, ((ERROR, "no Integer variables"),))),
                Step("get_boolean", (0,), Expect(ERROR, ((ERROR, "no Boolean variables"),))),
                Step("get_string", (0,), Expect(ERROR, ((ERROR, "no String variables"),))),
                Step("set_string", (0, "abc"), Expect(ERROR, ((ERROR, "no String variables"),))),
                Step("set", (OUTPUTS[0], 1.0), Expect(ERROR, ((ERROR, "is an output and cannot be set"),))),
                Step("step", (0.0, H), Expect(DISCARD, ((DISCARD, "an earlier call was refused"),))),
                Step("step", (0.0, H)),
            ),
            row=order,
        ),
        Case("exit-without-free", "fmpy", tuple(run), exit="leak", row="exit without fmi2FreeInstance"),
        Case(
            "exit-without-free-after-errors",
            "fmpy",
            (
                *run,
                Step("set", (INPUT, float("nan")), Expect(ERROR, ((ERROR, "expected a finite value"),))),
                Step("step", (after, H), Expect(DISCARD)),
            ),
            exit="leak",
            row="exit without fmi2FreeInstance",
        ),
        Case("exit-after-free", "fmpy", tuple(run), exit="free", row="exit without fmi2FreeInstance"),
        Case("cosim-run", "libcosim", (Step("step", (20,)),), step_size=H, row="(control) a normal run"),
        Case(
            "cosim-exit-without-free",
            "libcosim",
            (Step("step", (5,)),),
            exit="leak",
            step_size=H,
            row="exit without fmi2FreeInstance",
        ),
    ]


def plant_cases() -> list[Case]:
    from fmu_plant.params import load_well
    from fmu_plant.variables import input_start_values, parameter_values

    well = load_well()
    start_values = parameter_values(well, well.beta_init, 0.1)
    start_values.update(input_start_values(well))  # the openings and the offsets d_<parameter> (0)
    specs = [s for s in variable_table(3) if s.kind != "output"]
    init = [Step("instantiate"), Step("setup", (0.0,)), Step("enter")]
    cases: list[Case] = []
    steps = list(init)
    for s in specs:
        for v in _outside(s.bound):
            steps.append(Step("set", (s.name, v), Expect(ERROR, ((ERROR, _range_pattern(s.name)),))))
        steps.append(Step("set", (s.name, start_values[s.name])))
    steps += [Step("exit"), Step("step", (0.0, 1.0)), Step("get", OUTPUTS, Expect(finite=True))]
    cases.append(Case("ranges-at-initialisation", "fmpy", tuple(steps), row="parameter and input ranges"))
    cases.append(
        Case(
            "range-left-at-initialisation",
            "fmpy",
            (
                *init,
                Step("set", ("rho", 5000.0), Expect(ERROR, ((ERROR, r"rho: rho_kg_m3 must be in \[800, 1300\]"),))),
                Step("exit"),
                Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, r"rho_kg_m3 must be in \[800, 1300\]"),))),
                Step("set", ("rho", 1000.0)),
                Step("step", (0.0, 1.0)),
            ),
            row="parameter and input ranges",
        )
    )
    steps = [*_start(), Step("step", (0.0, 1.0)), Step("get", OUTPUTS)]
    ref = len(steps) - 1
    for name in ("pump_a", "pump_H0", "k[1]", "C0_max", "b[2]", "p_supply", "pump_Q_bep", "pump_eta_max"):
        steps += [
            Step("set", (name, 1e300), Expect(ERROR, ((ERROR, _range_pattern(name)),))),
            Step("step", (1.0, 1.0), Expect(DISCARD, ((DISCARD, rf"{re.escape(name)}: .*1e\+300"),))),
            Step("get", OUTPUTS, Expect(same_values_as=ref, finite=True)),
            Step("set", (name, start_values[name])),
        ]
    steps.append(Step("step", (1.0, 1.0)))
    cases.append(Case("tunables-1e300", "fmpy", tuple(steps), row="tunables set to 1e300"))
    cases.append(
        Case(
            "fixed-parameter-while-stepping",
            "fmpy",
            (
                *_start(),
                Step("set", ("rho", 1100.0), Expect(ERROR, ((ERROR, "rho: fixed parameter cannot change after"),))),
                Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, "fixed parameter"),))),
                Step("set", ("rho", start_values["rho"])),
                Step("step", (0.0, 1.0)),
            ),
            row="parameter and input ranges",
        )
    )
    for v in (1e-9, 10.0):
        cases.append(
            Case(
                f"micro-step-{v:g}",
                "fmpy",
                (
                    *init,
                    Step(
                        "set",
                        ("micro_step", v),
                        Expect(ERROR, ((ERROR, r"^micro_step: internal step must be .*\[0\.001, 1\] s"),)),
                    ),
                    Step("exit"),
                    Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, "micro_step"),))),
                ),
                row="micro_step = 1e-9 s at initialisation",
            )
        )
    limit = MAX_STEP_MICRO_STEPS * 0.1
    cases.append(
        Case(
            "long-step",
            "fmpy",
            (
                *_start(),
                Step("step", (0.0, 1e6), Expect(DISCARD, ((DISCARD, rf"largest communication step is {limit:g} s"),))),
                Step("step", (0.0, limit * (1 + 1e-12)), Expect(DISCARD)),
                Step("step", (0.0, 1.0)),
                Step("step", (1.0, limit)),
                Step("get", OUTPUTS, Expect(finite=True)),
            ),
            row="doStep of 1e6 s",
        )
    )
    # cross-parameter checks when initialisation ends: the order of the start values does not matter
    cases += [
        Case(
            "cross-check-any-order",
            "fmpy",
            (
                *init,
                Step("set", ("Pm", 1.9)),  # below b[2] = 2.07 for now: accepted during initialisation
                Step("set", ("b[2]", 1.8)),
                Step("exit"),
                Step("step", (0.0, 1.0)),
                Step("get", OUTPUTS, Expect(finite=True)),
            ),
            row="cross-parameter checks at exitInitializationMode",
        ),
        Case(
            "cross-check-fails-at-exit",
            "fmpy",
            (
                *init,
                Step("set", ("Pm", 1.9)),
                Step(
                    "exit", (), Expect(ERROR, ((ERROR, r"cannot be built: Pm_MPa \(safety pressure\) must be above"),))
                ),
                Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, "Pm_MPa"),))),
                Step("set", ("b[2]", 1.8)),  # a tunable fixes it while stepping
                Step("step", (0.0, 1.0)),
                Step("set", ("b[2]", 1.95), Expect(ERROR, ((ERROR, r"b\[2\]: Pm_MPa .*must be above"),))),
                Step("step", (1.0, 1.0), Expect(DISCARD)),
                Step("set", ("b[2]", 1.8)),
                Step("step", (1.0, 1.0)),
            ),
            row="cross-parameter checks at exitInitializationMode",
        ),
        Case(
            "beta0-below-its-minimum",
            "fmpy",
            (
                *_start(),
                Step("step", (0.0, 1.0)),
                Step(
                    "set",
                    ("beta0", 1e-200),
                    Expect(ERROR, ((ERROR, r"beta0: opening must be 0 \(closed\) or >= 1e-06"),)),
                ),
                Step("step", (1.0, 1.0), Expect(DISCARD)),
                Step("set", ("beta0", 0.0)),  # closed is exact: no flow
                Step("step", (1.0, 1.0)),
                Step("get", ("Q",), Expect(values=(0.0,))),
            ),
            row="beta0 <= 1e-200",
        ),
        *(
            Case(
                f"start-values-{'-then-'.join(order)}",
                "fmpy",
                (
                    *init,
                    *(Step("set", (name, {"Pm": 100.0, "b[1]": 10.0}[name])) for name in order),
                    Step("exit"),
                    Step("step", (0.0, 1.0)),
                    Step("get", ("Pm", "b[1]"), Expect(values=(100.0, 10.0))),
                ),
                row="start values Pm = 100, b[1] = 10",
            )
            for order in (("Pm", "b[1]"), ("b[1]", "Pm"))
        ),
        Case(
            "wave-lag-too-short",
            "fmpy",
            (
                *init,
                Step("set", ("l_e", 1e-300)),  # inside its range [0, 100] m, but 1 / tau_w overflows the integration
                Step("exit", (), Expect(ERROR, ((ERROR, r"unit_tube_length_m \(l_e\) = 1e-300 m .*too short"),))),
                Step("step", (0.0, 1.0), Expect(DISCARD, ((DISCARD, "unit_tube_length_m"),))),
            ),
            row="cross-parameter checks at exitInitializationMode",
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
    env = tuple(sanitizer_env().items())
    out = []
    for c in generic_cases() + plant_cases():
        out.append(Case(c.id, c.importer, c.steps, c.exit, c.step_size, c.row, env))
    return out


@pytest.fixture(scope="module")
def profile(native_fmus) -> FmuProfile:
    return FmuProfile(path=Path(native_fmus["2"]), step=H, input=INPUT, input_value=0.4, outputs=OUTPUTS)


@pytest.mark.parametrize("case", _cases(), ids=lambda c: f"{c.importer}-{c.id}")
def test_native_fault_case(profile, case, tmp_path):
    res = run_case(profile, case, tmp_path)
    check_case(res)
    assert "ERROR: AddressSanitizer" not in res.output and "runtime error:" not in res.output, res.output[-3000:]


def test_every_status_is_a_standard_one():
    """The table asks for OK, Warning, Discard or Error only: the plant never answers fmi2Fatal."""
    for c in _cases():
        for s in c.steps:
            assert s.expect.status in (None, OK, WARNING, DISCARD, ERROR, COSIM_FAILED, 0), (c.id, s)
