"""Fault injection for FMUs: every case runs in a fresh child process, against fmpy or libcosim.

A case is data: a list of :class:`Step` (an FMI operation and its arguments) with, per step, the
:class:`Expect`-ed FMI status and log messages. The child process (this file run as a script) performs the
steps on a fresh instance and prints one JSON record per step; the parent (:func:`run_case`) fails the case
if the child died from a signal (a crash: the case is named), did not finish, or answered differently.

The generic cases (:func:`generic_cases`: state bytes, call order, exit without fmi2FreeInstance) need only
an :class:`FmuProfile`; an FMU adds its own cases (for the plant, its parameter ranges) and runs the one table
through :func:`run_case`. fmpy cases call the FMI functions through fmpy's loaded library and see the raw
status of every call; libcosim cases can only use what libcosim offers (initial values, overrides, steps), so
they see whether ``step`` succeeded and what libcosim printed.

Command line (also used by the parent)::

    python tests/fault_harness.py CASE_JSON            # run one case, print records
    python tests/fault_harness.py --repeat N --exit leak --fmu PATH   # N child runs that exit without free
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
#: Placeholder for the FMU's private package in hooks and exit probes (its name is unique to the FMU's content,
#: see fmu_plant.fmi.build); the child replaces it with the package of the FMU under test.
PACKAGE = "{package}"
STATUS_NAMES = {OK: "fmi2OK", WARNING: "fmi2Warning", DISCARD: "fmi2Discard", ERROR: "fmi2Error", FATAL: "fmi2Fatal"}
#: libcosim step outcomes recorded as statuses
COSIM_OK, COSIM_FAILED = 0, -1


@dataclass(frozen=True)
class Expect:
    """What a step must answer."""

    status: int | None = OK
    """FMI status (fmpy) or COSIM_OK / COSIM_FAILED (libcosim); None: not checked."""
    logs: tuple[tuple[int, str], ...] = ()
    """(status, regex): a message of this status matching the regex is logged during the step (fmpy), or the
    regex appears in the child's output (libcosim, status ignored)."""
    same_values_as: int | None = None
    """Index of an earlier ``get`` step whose values this ``get`` must repeat exactly."""
    finite: bool = False
    """Every value returned by this ``get`` is finite."""
    values: tuple | None = None
    """The values this step must return exactly (e.g. ``(1.0,)``: the host received the interrupt)."""


@dataclass(frozen=True)
class Step:
    op: str
    args: tuple = ()
    expect: Expect = Expect()


@dataclass(frozen=True)
class Case:
    """One row of the fault table: steps on one fresh instance in one fresh child process."""

    id: str
    importer: str  # "fmpy" or "libcosim"
    steps: tuple[Step, ...]
    exit: str = "free"  # "free": terminate + free the instance; "leak": exit without fmi2FreeInstance
    step_size: float = 1.0  # libcosim: the execution's step, s
    row: str = ""  # the table row this case belongs to (for the report)
    env: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class FmuProfile:
    """What the generic cases need to know about the FMU under test."""

    path: Path
    step: float
    """A valid communication step, s."""
    input: str
    """An input variable and a valid value for it."""
    input_value: float
    outputs: tuple[str, ...]
    """Outputs read to compare states."""
    codec: str = ""
    """``module:encode,decode`` functions of the FMU's state payload (for well-formed crafted states); '' if none."""
    exit_probe: str = ""
    """``module:attribute`` holding a list that the FMU fills when its exit work-around ran ('' if none); the
    module may start with :data:`PACKAGE`."""
    types: tuple[str, ...] = ("Real",)
    """The FMI types the FMU has variables of (what a wrong-type call is told)."""
    state_key: str = "model"
    """Key of the FMU's own part of a state payload (crafted states replace it), and the message that refuses
    a value there that is not a state."""
    state_key_message: str = "saved model state"
    nan_path: tuple = ("model", "x", 0, 0, 0)
    """Path of a number inside the FMU's own part of a state, and the message that refuses NaN there."""
    nan_message: str = r"x\[0\]\[0\]\[0\] is nan"


# ---------------------------------------------------------------------------------------------------
# parent side
# ---------------------------------------------------------------------------------------------------
@dataclass
class CaseResult:
    case: Case
    returncode: int | None
    records: list[dict[str, Any]] = field(default_factory=list)
    output: str = ""
    exit_probe: list[str] | None = None

    def statuses(self) -> list[int | None]:
        return [r.get("status") for r in self.records]


def run_case(
    profile: FmuProfile, case: Case, tmpdir: str | os.PathLike | None = None, timeout: float | None = None
) -> CaseResult:
    """Run ``case`` in a fresh child process and return what it answered (no checks).

    The child unpacks the FMU (fmpy and libcosim both use the temporary folder) into ``tmpdir`` if given, else
    into a temporary folder that is removed afterwards. ``timeout`` (s) is for scripts that survey FMUs which
    may hang; a child that is killed for it has returncode ``None``. Tests pass none.
    """
    if tmpdir is None:
        with tempfile.TemporaryDirectory(prefix="fault_case_") as tmp:
            return run_case(profile, case, tmp, timeout)
    spec = {"profile": {**asdict(profile), "path": str(profile.path)}, "case": asdict(case)}
    env = {**os.environ, **dict(case.env), "TMPDIR": str(tmpdir)}
    try:
        proc = subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), json.dumps(spec)],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
        )
    except subprocess.TimeoutExpired as exc:
        out = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        res = CaseResult(case, None, output=out + f"\n(killed after {timeout} s)")
        res.records = [json.loads(line[7:]) for line in out.splitlines() if line.startswith("RECORD ")]
        return res
    res = CaseResult(case, proc.returncode, output=proc.stdout + proc.stderr)
    for line in proc.stdout.splitlines():
        if line.startswith("RECORD "):
            res.records.append(json.loads(line[7:]))
        elif line.startswith("EXIT_PROBE "):
            res.exit_probe = json.loads(line[11:])
    return res


def check_case(res: CaseResult) -> None:
    """Fail with a message naming the case if the child crashed or answered other than expected."""
    case = res.case
    name = f"case {case.id!r} ({case.importer})"
    if res.returncode is None:
        raise AssertionError(f"{name} did not finish\n{res.output[-3000:]}")
    if res.returncode < 0:
        raise AssertionError(f"{name} crashed: signal {-res.returncode}\n{res.output[-3000:]}")
    if res.returncode != 0:
        raise AssertionError(f"{name}: the child process exited with {res.returncode}\n{res.output[-3000:]}")
    if len(res.records) != len(case.steps):
        raise AssertionError(f"{name}: {len(res.records)} of {len(case.steps)} steps ran\n{res.output[-3000:]}")
    for k, (step, rec) in enumerate(zip(case.steps, res.records, strict=True)):
        where = f"{name}, step {k} {step.op}{tuple(step.args)!r}"
        exp = step.expect
        if exp.status is not None and rec["status"] != exp.status:
            raise AssertionError(f"{where}: status {rec['status']}, expected {exp.status}; log {rec['logs']}")
        for status, pattern in exp.logs:
            if case.importer == "libcosim":
                if not re.search(pattern, res.output):
                    raise AssertionError(f"{where}: {pattern!r} not in the output\n{res.output[-3000:]}")
            elif not any(s == status and re.search(pattern, m) for s, m in rec["logs"]):
                raise AssertionError(f"{where}: no status-{status} message matching {pattern!r}; log {rec['logs']}")
        if exp.same_values_as is not None:
            ref = res.records[exp.same_values_as]["values"]
            if rec["values"] != ref:
                raise AssertionError(f"{where}: values {rec['values']} differ from step {exp.same_values_as}: {ref}")
        if exp.values is not None and tuple(rec["values"]) != tuple(exp.values):
            raise AssertionError(f"{where}: values {rec['values']}, expected {list(exp.values)}")
        if exp.finite and not all(isinstance(v, float) and abs(v) < float("inf") for v in rec["values"]):
            raise AssertionError(f"{where}: non-finite values {rec['values']}")


# ---------------------------------------------------------------------------------------------------
# generic cases (any FMU)
# ---------------------------------------------------------------------------------------------------
def _start(p: FmuProfile, t0: float = 0.0) -> list[Step]:
    return [Step("instantiate"), Step("setup", (t0,)), Step("enter"), Step("exit")]


def _refused_state(pattern: str) -> Expect:
    return Expect(OK, ((ERROR, r"setFMUstate: state refused.*" + pattern),))


def generic_cases(p: FmuProfile) -> list[Case]:
    """Cases that hold for every FMU built like the plant (pythonfmu slave with the same guard rules)."""
    h = p.step
    run = [*_start(p), Step("set", (p.input, p.input_value)), Step("step", (0.0, h)), Step("step", (h, h))]
    saved = [Step("get_state", ("good",)), Step("serialize", ("good", "good")), Step("get", p.outputs)]
    i_ref = len(run) + 2  # index of the reference 'get'
    after = 2 * h

    def bad_blob(case_id: str, blob: tuple, pattern: str, repeat: int = 1) -> Case:
        steps = [*run, *saved]
        for _ in range(repeat):
            steps += [
                Step("deserialize", (blob, "bad")),  # pythonfmu can only answer fmi2OK (or fmi2Fatal)
                Step("set_state", ("bad",), _refused_state(pattern)),
                Step("get", p.outputs, Expect(same_values_as=i_ref)),  # the old state is kept
                Step("step", (after, h), Expect(DISCARD, ((DISCARD, "setFMUstate: state refused"),))),
                Step("free_state", ("bad",)),
            ]
        steps += [
            Step("deserialize", (("blob", "good"), "again")),
            Step("set_state", ("again",)),
            Step("step", (after, h)),  # usable again
        ]
        return Case(case_id, "fmpy", tuple(steps), row="fmi2DeSerializeFMUstate with bad bytes")

    cases = [
        bad_blob("state-empty-bytes", ("empty",), "shorter than the .*header", repeat=5),
        bad_blob("state-truncated", ("truncate", "good", 0.5), "truncated", repeat=3),
        bad_blob("state-random-bytes", ("random", 300, 7), "do not start with", repeat=3),
        bad_blob("state-random-same-length", ("random_like", "good", 11), "do not start with"),
        bad_blob("state-bit-flip", ("flip", "good", -20), "checksum mismatch", repeat=3),
        bad_blob("state-future-version", ("version", "good", 99), "unsupported state format version 99"),
    ]
    if p.codec:
        cases += [
            bad_blob("state-nan-number", ("craft", "good", list(p.nan_path), "nan"), p.nan_message),
            bad_blob("state-inf-value", ("craft", "good", ["values", p.input], "inf"), "is inf"),
            bad_blob("state-not-a-mapping", ("craft", "good", [p.state_key], [1, 2]), p.state_key_message),
            bad_blob("state-other-fmu", ("craft", "good", ["fmu", "n_layers"], 7), "belongs to another FMU"),
        ]
    cases.append(
        Case(
            "state-round-trip",
            "fmpy",
            (
                *run,
                *saved,
                Step("step", (after, h)),
                Step("deserialize", (("blob", "good"), "copy")),
                Step("set_state", ("copy",)),
                Step("get", p.outputs, Expect(same_values_as=i_ref)),
                Step("step", (after, h)),
                Step("set_state", ("good",)),
                Step("step", (after, h)),
            ),
            row="(control) a valid state restores",
        )
    )
    # --- call order -------------------------------------------------------------------------------
    order = "out-of-order calls"
    # value reference 0 is a Real variable: an FMU without Integer variables says so, one with them says the type
    no_integer = "is a Real variable, not an Integer variable" if "Integer" in p.types else "no Integer variables"
    cases += [
        Case(
            "after-terminate",
            "fmpy",
            (
                *run,
                Step("terminate"),
                Step("step", (after, h), Expect(DISCARD, ((ERROR, r"doStep.*not allowed after fmi2Terminate"),))),
                Step(
                    "set", (p.input, p.input_value), Expect(OK, ((ERROR, r"setReal.*not allowed after fmi2Terminate"),))
                ),
                Step("get", p.outputs, Expect(finite=True)),
                Step("terminate", (), Expect(OK, ((WARNING, "already terminated"),))),
                Step("reset"),
                *[s for s in _start(p)[1:]],
                Step("step", (0.0, h)),
            ),
            row="doStep, setReal after fmi2Terminate",
        ),
        Case(
            "step-before-initialisation",
            "fmpy",
            (
                Step("instantiate"),
                Step("step", (0.0, h), Expect(DISCARD, ((ERROR, "before fmi2ExitInitializationMode"),))),
                Step("setup", (0.0,)),
                Step("enter"),
                Step("step", (0.0, h), Expect(DISCARD, ((ERROR, "before fmi2ExitInitializationMode"),))),
                Step("exit"),
                Step("step", (0.0, h)),
            ),
            row=order,
        ),
        Case(
            "get-before-initialisation",
            "fmpy",
            (Step("instantiate"), Step("get", p.outputs, Expect(finite=True)), *_start(p)[1:], Step("step", (0.0, h))),
            row=order,
        ),
        Case(
            "setup-twice",
            "fmpy",
            (
                Step("instantiate"),
                Step("setup", (0.0,)),
                Step("setup", (5.0,), Expect(OK, ((WARNING, "setupExperiment called again"),))),
                Step("enter"),
                Step("exit"),
                Step("step", (5.0, h)),  # the last start time holds
            ),
            row=order,
        ),
        Case(
            "setup-after-initialisation",
            "fmpy",
            (
                *_start(p),
                Step("setup", (3.0,), Expect(OK, ((ERROR, "setupExperiment: not allowed in phase 'stepping'"),))),
                Step("step", (0.0, h), Expect(DISCARD, ((DISCARD, "an earlier call was refused: setupExperiment"),))),
                Step("step", (0.0, h)),  # reported once; the start time did not change
            ),
            row=order,
        ),
        Case(
            "enter-exit-twice",
            "fmpy",
            (
                Step("instantiate"),
                Step("exit", (), Expect(OK, ((ERROR, "exitInitializationMode: not allowed in phase 'instantiated'"),))),
                Step("setup", (0.0,)),
                Step("enter"),
                Step("enter", (), Expect(OK, ((ERROR, "enterInitializationMode: not allowed"),))),
                Step("exit"),
                Step("exit", (), Expect(OK, ((ERROR, "exitInitializationMode: not allowed in phase 'stepping'"),))),
                Step("step", (0.0, h), Expect(DISCARD)),
                Step("step", (0.0, h)),
            ),
            row=order,
        ),
        Case(
            "reset-mid-run",
            "fmpy",
            (*run, Step("reset"), *_start(p)[1:], Step("step", (0.0, h)), Step("step", (h, h))),
            row=order,
        ),
        Case(
            "bad-steps",
            "fmpy",
            (
                *_start(p),
                Step("step", (0.0, 0.0), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (0.0, -h), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (0.0, float("nan")), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (float("nan"), h), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (0.0, float("inf")), Expect(DISCARD, ((DISCARD, "doStep"),))),
                Step("step", (7.0 * h, h), Expect(DISCARD, ((DISCARD, "does not continue"),))),
                Step("step", (0.0, h)),
            ),
            row=order,
        ),
        Case(
            "unknown-references-and-types",
            "fmpy",
            (
                *_start(p),
                Step("set_vr", (999_999, 1.0), Expect(OK, ((ERROR, "no variable has value reference 999999"),))),
                Step("get_vr", (999_999,), Expect(OK, ((ERROR, "no variable has value reference 999999"),))),
                Step("set_integer", (0, 3), Expect(OK, ((ERROR, no_integer),))),
                Step("set_boolean", (0, 1), Expect(OK, ((ERROR, "no Boolean variables"),))),
                Step("get_integer", (0,), Expect(OK, ((ERROR, no_integer),))),
                Step("get_boolean", (0,), Expect(OK, ((ERROR, "no Boolean variables"),))),
                Step("get_string", (0,), Expect(OK, ((ERROR, "no String variables"),))),
                Step("set_string", (0, "abc"), Expect(OK, ((ERROR, "no String variables"),))),
                Step("set", (p.outputs[0], 1.0), Expect(OK, ((ERROR, "is an output and cannot be set"),))),
                Step("step", (0.0, h), Expect(DISCARD, ((DISCARD, "an earlier call was refused"),))),
                Step("step", (0.0, h)),
            ),
            row=order,
        ),
        Case("exit-without-free", "fmpy", tuple(run), exit="leak", row="exit without fmi2FreeInstance"),
        Case(
            "exit-without-free-after-errors",
            "fmpy",
            (
                *run,
                Step("set", (p.input, float("nan")), Expect(OK, ((ERROR, "expected a finite value"),))),
                Step("step", (after, h), Expect(DISCARD)),
            ),
            exit="leak",
            row="exit without fmi2FreeInstance",
        ),
        Case("exit-after-free", "fmpy", tuple(run), exit="free", row="exit without fmi2FreeInstance"),
        # --- libcosim ---------------------------------------------------------------------------
        Case("cosim-run", "libcosim", (Step("step", (20,)),), step_size=h, row="(control) a normal run"),
        Case(
            "cosim-nan-input",
            "libcosim",
            (
                Step("step", (2,)),
                Step("override", (p.input, float("nan"))),
                Step("step", (1,), Expect(COSIM_FAILED, ((0, "expected a finite value"),))),
            ),
            step_size=h,
            row="(control) bad input",
        ),
        Case(
            "cosim-exit-without-free",
            "libcosim",
            (Step("step", (5,)),),
            exit="leak",
            step_size=h,
            row="exit without fmi2FreeInstance",
        ),
    ]
    return cases


# ---------------------------------------------------------------------------------------------------
# child side
# ---------------------------------------------------------------------------------------------------
def _emit(tag: str, obj: Any) -> None:
    sys.stdout.write(f"{tag} {json.dumps(obj, allow_nan=True)}\n")
    sys.stdout.flush()


def _blob(spec: list, blobs: dict[str, bytes], codec) -> bytes:
    kind = spec[0]
    if kind == "blob":
        return blobs[spec[1]]
    if kind == "empty":
        return b""
    if kind == "random":
        import random

        return random.Random(spec[2]).randbytes(spec[1])
    if kind == "random_like":
        import random

        return random.Random(spec[2]).randbytes(len(blobs[spec[1]]))
    if kind == "truncate":
        b = blobs[spec[1]]
        return b[: int(len(b) * spec[2])]
    if kind == "flip":
        b = bytearray(blobs[spec[1]])
        b[spec[2]] ^= 0x5A
        return bytes(b)
    if kind == "version":
        b = bytearray(blobs[spec[1]])
        b[8:10] = int(spec[2]).to_bytes(2, "little")
        return bytes(b)
    if kind == "craft":  # a well-formed state with one entry replaced (valid header and checksum)
        encode, decode = codec
        payload = decode(blobs[spec[1]])
        node = payload
        path = spec[2]
        for key in path[:-1]:
            node = node[key]
        value = spec[3]
        node[path[-1]] = float(value) if value in ("nan", "inf", "-inf") else value
        return encode(payload)
    raise ValueError(f"unknown blob spec {spec!r}")


def _load_attr(ref: str):
    import importlib

    mod, _, attr = ref.partition(":")
    return getattr(importlib.import_module(mod), attr)


def _child_fmpy(profile: dict, case: dict) -> None:
    from ctypes import POINTER, byref, c_char, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p, cast

    from fmpy import calloc, extract, free, read_model_description
    from fmpy.fmi2 import (
        FMU2Slave,
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    from fmpy.logging import addLoggerProxy

    path = profile["path"]
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    logs: list[list] = []

    def logger(component, instance, status, category, message):
        logs.append([int(status), message.decode("utf-8", "replace")])

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(cb))
    fmu = FMU2Slave(
        guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x"
    )
    dll = fmu.dll
    codec = None
    if profile["codec"]:
        mod, _, names = profile["codec"].partition(":")
        enc, dec = names.split(",")
        codec = (_load_attr(f"{mod}:{enc}"), _load_attr(f"{mod}:{dec}"))
    states: dict[str, c_void_p] = {}
    blobs: dict[str, bytes] = {}

    def reals(names):
        refs = (c_uint * len(names))(*[vr[n] if isinstance(n, str) else n for n in names])
        return refs, len(names)

    for step in case["steps"]:
        op, args = step["op"], step["args"]
        n_logs = len(logs)
        status, values = None, []
        c = fmu.component
        if op == "instantiate":
            fmu.instantiate(callbacks=cb, loggingOn=True)
            status = OK if fmu.component else FATAL
        elif op == "setup":
            stop = args[1] if len(args) > 1 else None
            status = dll.fmi2SetupExperiment(c, 0, 0.0, args[0], int(stop is not None), stop or 0.0)
        elif op == "enter":
            status = dll.fmi2EnterInitializationMode(c)
        elif op == "exit":
            status = dll.fmi2ExitInitializationMode(c)
        elif op == "terminate":
            status = dll.fmi2Terminate(c)
        elif op == "reset":
            status = dll.fmi2Reset(c)
        elif op in ("set", "set_vr"):
            refs, n = reals([args[0]])
            status = dll.fmi2SetReal(c, refs, n, (c_double * 1)(args[1]))
        elif op in ("get", "get_vr"):
            refs, n = reals(list(args))
            out = (c_double * n)()
            status = dll.fmi2GetReal(c, refs, n, out)
            values = list(out)
        elif op == "set_int":  # an Integer variable by name
            status = dll.fmi2SetInteger(c, (c_uint * 1)(vr[args[0]]), 1, (c_int * 1)(args[1]))
        elif op == "get_int":
            out = (c_int * 1)()
            status = dll.fmi2GetInteger(c, (c_uint * 1)(vr[args[0]]), 1, out)
            values = list(out)
        elif op in ("set_integer", "set_boolean"):
            fn = dll.fmi2SetInteger if op == "set_integer" else dll.fmi2SetBoolean
            status = fn(c, (c_uint * 1)(args[0]), 1, (c_int * 1)(args[1]))
        elif op in ("get_integer", "get_boolean"):
            fn = dll.fmi2GetInteger if op == "get_integer" else dll.fmi2GetBoolean
            out = (c_int * 1)()
            status = fn(c, (c_uint * 1)(args[0]), 1, out)
            values = list(out)
        elif op == "set_string":
            status = dll.fmi2SetString(c, (c_uint * 1)(args[0]), 1, (c_char_p * 1)(args[1].encode("latin-1")))
        elif op == "get_string":
            out = (c_char_p * 1)()
            status = dll.fmi2GetString(c, (c_uint * 1)(args[0]), 1, out)
            values = [v.decode("utf-8", "replace") if v is not None else None for v in out]
        elif op == "step":
            status = dll.fmi2DoStep(c, args[0], args[1], 1)
        elif op == "interrupted_step":  # a SIGINT that arrives during the plant step (from a hook inside it)
            status, values = _interrupted_step(dll, c, args[0], args[1], _resolve(args[2], path), *args[3:])
            if any(s == FATAL for s, _ in logs[n_logs:]):
                status = FATAL
        elif op == "get_state":
            states[args[0]] = c_void_p()
            status = dll.fmi2GetFMUstate(c, byref(states[args[0]]))
        elif op == "set_state":
            status = dll.fmi2SetFMUstate(c, states[args[0]])
        elif op == "free_state":
            status = dll.fmi2FreeFMUstate(c, byref(states.pop(args[0])))
        elif op == "serialize":
            size = c_size_t()
            status = dll.fmi2SerializedFMUstateSize(c, states[args[0]], byref(size))
            if status == OK:
                buf = (c_char * size.value)()
                status = dll.fmi2SerializeFMUstate(c, states[args[0]], buf, size)
                blobs[args[1]] = bytes(buf.raw)
        elif op == "deserialize":
            data = _blob(args[0], blobs, codec)
            states[args[1]] = c_void_p()
            buf = (c_char * max(len(data), 1)).from_buffer_copy(data or b"\0")
            status = dll.fmi2DeSerializeFMUstate(c, cast(buf, POINTER(c_char)), len(data), byref(states[args[1]]))
        else:
            raise ValueError(f"unknown fmpy operation {op!r}")
        _emit("RECORD", {"op": op, "status": int(status), "values": values, "logs": logs[n_logs:]})
    if case["exit"] == "free":
        dll.fmi2Terminate(fmu.component)
        fmu.freeInstance()


def _interrupted_step(dll, c, t: float, h: float, hook: str, after: int) -> tuple[int, list]:
    """fmi2DoStep with ``hook`` (``module:Class.method`` of the FMU's code) raising SIGINT on its ``after``-th call.

    Returns the status and ``[1.0]`` if the host then received the KeyboardInterrupt, ``[0.0]`` if not.
    """
    import _thread
    import importlib

    mod, _, qual = hook.partition(":")
    cls_name, meth = qual.split(".")
    cls = getattr(importlib.import_module(mod), cls_name)
    original = getattr(cls, meth)
    calls = [0]

    def hooked(self, *a, **kw):
        calls[0] += 1
        if calls[0] == after:
            _thread.interrupt_main()
        return original(self, *a, **kw)

    setattr(cls, meth, hooked)
    got, status = 0.0, None
    try:
        try:
            status = dll.fmi2DoStep(c, t, h, 1)
            import time

            for _ in range(6000):  # the FMU passes the interrupt on after the call (its guard's helper thread)
                time.sleep(0.01)
        except KeyboardInterrupt:
            got = 1.0
    finally:
        setattr(cls, meth, original)
    if status is None:  # the interrupt came before the status was stored: ask the FMU how the step ended
        from ctypes import byref, c_double

        last = c_double()
        dll.fmi2GetRealStatus(c, 2, byref(last))  # fmi2LastSuccessfulTime: t + h after fmi2OK, t otherwise
        status = OK if last.value == t + h else DISCARD
    return status, [got]


def _child_libcosim(profile: dict, case: dict) -> None:
    from libcosimpy._internal import get_last_error_message
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.DEBUG)  # libcosim prints fmi2Discard messages at debug level
    ex = CosimExecution.from_step_size(step_size=round(case["step_size"] * 1e9))
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=profile["path"], instance_name="x"))
    vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    manipulator = CosimManipulator.create_override()
    ex.add_manipulator(manipulator)
    for step in case["steps"]:
        op, args = step["op"], step["args"]
        status, values = None, []
        if op == "initial":
            status = COSIM_OK if ex.real_initial_value(idx, vr[args[0]], float(args[1])) else COSIM_FAILED
        elif op == "initial_int":
            status = COSIM_OK if ex.integer_initial_value(idx, vr[args[0]], int(args[1])) else COSIM_FAILED
        elif op == "override":
            status = COSIM_OK if manipulator.slave_real_values(idx, [vr[args[0]]], [float(args[1])]) else COSIM_FAILED
        elif op == "step":
            ok = ex.step(int(args[0]))
            status = COSIM_OK if ok else COSIM_FAILED
            if not ok:
                print(f"libcosim error: {get_last_error_message()}", file=sys.stderr, flush=True)
        elif op == "get":
            values = list(observer.last_real_values(idx, [vr[n] for n in args]))
            status = COSIM_OK
        else:
            raise ValueError(f"unknown libcosim operation {op!r}")
        _emit("RECORD", {"op": op, "status": status, "values": values, "logs": []})
    if case["exit"] == "leak":  # keep libcosimpy from destroying the execution (and freeing the instance)
        ex._CosimExecution__ptr = None
    else:
        ex.stop()


def _resolve(ref: str, fmu_path: str) -> str:
    """``ref`` with :data:`PACKAGE` replaced by the private package of the FMU at ``fmu_path``."""
    if PACKAGE not in ref:
        return ref
    import zipfile

    with zipfile.ZipFile(fmu_path) as z:
        slave = z.read("resources/slavemodule.txt").decode("utf-8").strip()
    return ref.replace(PACKAGE, "_" + slave)  # the package is the slave module's name with a leading underscore


def _child(spec: dict) -> None:
    import atexit
    import signal

    # Python's SIGINT handler, as a host at a terminal has it, also when the tests were started with SIGINT
    # ignored (nohup, a background job): the interrupt cases raise SIGINT inside the FMU
    signal.signal(signal.SIGINT, signal.default_int_handler)

    profile, case = spec["profile"], spec["case"]
    if profile["exit_probe"]:  # registered first, so it runs after the FMU's own exit hooks
        mod, _, attr = _resolve(profile["exit_probe"], profile["path"]).partition(":")

        def probe() -> None:
            m = sys.modules.get(mod)
            _emit("EXIT_PROBE", list(getattr(m, attr, [])) if m else [])

        atexit.register(probe)
    if case["importer"] == "fmpy":
        _child_fmpy(profile, case)
    else:
        _child_libcosim(profile, case)


def _repeat(args: argparse.Namespace) -> int:
    """N child runs of one fmpy instance that steps, is given a NaN (refused, one discarded step) and exits."""
    profile = FmuProfile(Path(args.fmu), 1.0, args.input, args.input_value, ())
    steps = [*_start(profile), Step("set", (args.input, args.input_value))]
    steps += [Step("step", (float(k), 1.0)) for k in range(5)]
    steps += [Step("set", (args.input, float("nan"))), Step("step", (5.0, 1.0), Expect(status=None))]
    case = Case("repeat", "fmpy", tuple(steps), exit=args.exit)
    failures: dict[int, int] = {}
    for _ in range(args.repeat):
        res = run_case(profile, case, timeout=600.0)
        if res.returncode != 0:
            failures[res.returncode] = failures.get(res.returncode, 0) + 1
    print(f"{args.repeat} runs, exit={args.exit}: {sum(failures.values())} failed {failures or ''}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("spec", nargs="?", help="JSON case specification (child mode)")
    parser.add_argument("--repeat", type=int, help="run N children that step an FMU and exit")
    parser.add_argument("--exit", choices=("leak", "free"), default="leak")
    parser.add_argument("--fmu", help="FMU for --repeat")
    parser.add_argument("--input", default="beta[1]")
    parser.add_argument("--input-value", type=float, default=0.4)
    args = parser.parse_args(argv)
    if args.repeat:
        return _repeat(args)
    _child(json.loads(args.spec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
