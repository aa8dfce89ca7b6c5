"""FMI 2.0 co-simulation slave of the layered injection well: a thin mapping onto :class:`WellDynamics`.

Inside the built FMU this file is the pythonfmu slave module and the plain-Python physics ships next to it
as the private package ``_waterflood_plant`` (numpy and scipy are the only requirements at run time).

What pythonfmu 0.7 makes of our answers
---------------------------------------
Its C++ wrapper (``PySlaveInstance.cpp``, ``fmi2.cpp``) calls one Python method per FMI call and answers

* fmi2OK when the method returns, for every call; fmi2Discard when ``do_step`` returns False. No other status
  can come from Python: fmi2Warning and fmi2Error are unreachable (fmi2Error only comes from C++ exceptions
  that the Python side cannot raise), and fmi2SetReal, fmi2SetFMUstate, fmi2DeSerializeFMUstate are always
  fmi2OK unless they fail fatally;
* fmi2Fatal when an exception escapes the method. Its handler then releases the wrapper's references to our
  class, our instance and its log queue without forgetting them (``cleanPyObject`` in
  ``handle_py_exception``), and every further fatal answer releases them again, so within two or three calls
  (fmi2DeSerializeFMUstate with bad bytes: ``_fmu_state_from_bytes`` is called on the class) they are freed
  while in use and the host segfaults. This is pythonfmu's bug; the work-around is that no method here ever
  lets an exception escape.

So every FMI entry point of this class is total:

* an exception (a ``KeyboardInterrupt`` too) is caught at the entry point and logged at fmi2Error level naming
  the call; the plant step is atomic, so an interrupted or failed step leaves the state as it was;
* an invalid value (NaN, outside the variable's range, a fixed parameter changed after initialisation, an invalid
  parameter combination) is logged at fmi2Error level with the variable's name and range, is *not* applied,
  and every following ``fmi2DoStep`` returns fmi2Discard (logging the reason again) until a valid value is set;
* a call that is not allowed where the instance is (see the life cycle below), an unknown value reference,
  setting an output or a variable of another type is logged at fmi2Error level naming the call, changes
  nothing, and makes the *next* ``fmi2DoStep`` return fmi2Discard with the same message;
* a state that cannot be restored (bytes that are not a state of this FMU, a wrong checksum, NaN, a value out of
  range) is refused by fmi2SetFMUstate with an fmi2Error message giving the reason; the instance keeps its state
  and every ``fmi2DoStep`` returns fmi2Discard until a valid state is set or the instance is reset;
* a bad step (non-positive or non-finite step, a communication point that does not continue the previous step,
  a step longer than :func:`max_step_s`) returns fmi2Discard and leaves the state untouched.

Life cycle: ``instantiated`` -> (setupExperiment, may be repeated: the last start time wins) ->
enterInitializationMode -> ``initialization`` -> exitInitializationMode -> ``stepping`` -> terminate ->
``terminated``; fmi2Reset (done by pythonfmu: a fresh Python instance) starts again. fmi2DoStep is accepted
only in ``stepping``; values can be set in every phase but ``terminated``; getReal and the FMU-state calls work
in every phase; fmi2Terminate twice is a no-op with a warning.

The FMU state is a versioned, checksummed byte format (:func:`encode_state`, :func:`decode_state`), validated
completely before anything changes. pythonfmu's exit-time heap corruption is worked around in :func:`_guard_exit`.
"""

from __future__ import annotations

import copy
import ctypes
import functools
import hashlib
import json
import math
import os
import struct
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

try:  # inside the FMU: the private copy of the physics shipped in resources/
    from _waterflood_plant._version import __version__
    from _waterflood_plant.dynamics import TUNABLE_FIELDS, WellDynamics
    from _waterflood_plant.exceptions import PlantError
    from _waterflood_plant.params import WellParams
    from _waterflood_plant.variables import (
        MAX_STEP_MICRO_STEPS,
        MICRO_STEP,
        VarSpec,
        max_step_s,
        parameter_values,
        variable_table,
    )
except ImportError:  # in the project
    from fmu_plant._version import __version__
    from fmu_plant.dynamics import TUNABLE_FIELDS, WellDynamics
    from fmu_plant.exceptions import PlantError
    from fmu_plant.params import WellParams
    from fmu_plant.variables import (
        MAX_STEP_MICRO_STEPS,
        MICRO_STEP,
        VarSpec,
        max_step_s,
        parameter_values,
        variable_table,
    )

__all__ = [
    "DEFAULTS_FILE",
    "STATE_FORMAT_VERSION",
    "STATE_MAGIC",
    "LayeredInjectionWell",
    "StateFormatError",
    "decode_state",
    "encode_state",
]

#: Name of the JSON file in the FMU resources holding the default well and settings.
DEFAULTS_FILE = "well_defaults.json"

INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED = "instantiated", "initialization", "stepping", "terminated"
_PHASES = (INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED)


# ---------------------------------------------------------------------------------------------------
# serialised FMU state: magic, format version, payload length, SHA-256 of the payload, payload (JSON)
# ---------------------------------------------------------------------------------------------------
#: First bytes of every serialised state of this FMU.
STATE_MAGIC = b"WFPLANT\x00"
#: Version of the serialised state format (the header and the payload schema).
STATE_FORMAT_VERSION = 1
_HEADER = struct.Struct("<8sHI32s")  # magic, version, payload length, sha256(payload)


class StateFormatError(ValueError):
    """Serialised bytes that are not a state of this FMU (the message says why)."""


def encode_state(payload: dict[str, Any]) -> bytes:
    """The serialised form of a state payload (plain JSON data): header with length and checksum, then JSON."""
    body = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode("utf-8")
    return _HEADER.pack(STATE_MAGIC, STATE_FORMAT_VERSION, len(body), hashlib.sha256(body).digest()) + body


def decode_state(blob: bytes) -> dict[str, Any]:
    """The payload of serialised state bytes; :class:`StateFormatError` if the bytes are not a whole state.

    Checked in this order: length of the header, magic, format version, payload length, checksum, JSON object.
    """
    if not isinstance(blob, bytes | bytearray):
        raise StateFormatError(f"expected bytes, got {type(blob).__name__}")
    blob = bytes(blob)
    if len(blob) < _HEADER.size:
        raise StateFormatError(f"{len(blob)} bytes is shorter than the {_HEADER.size}-byte header of a state")
    magic, version, length, digest = _HEADER.unpack_from(blob)
    if magic != STATE_MAGIC:
        raise StateFormatError(f"the bytes do not start with {STATE_MAGIC!r}: not a state of this FMU")
    if version != STATE_FORMAT_VERSION:
        raise StateFormatError(f"unsupported state format version {version}, this FMU reads {STATE_FORMAT_VERSION}")
    body = blob[_HEADER.size :]
    if len(body) != length:
        raise StateFormatError(f"truncated or padded: the header announces {length} payload bytes, got {len(body)}")
    if hashlib.sha256(body).digest() != digest:
        raise StateFormatError("checksum mismatch: the state bytes are corrupted")
    try:
        payload = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise StateFormatError(f"the payload is not valid JSON: {exc}") from None
    if not isinstance(payload, dict):
        raise StateFormatError(f"the payload must be a JSON object, got {type(payload).__name__}")
    return payload


class _PlantState:
    """An FMU state handed to the host by fmi2GetFMUstate / fmi2DeSerializeFMUstate (plain JSON data)."""

    __slots__ = ("payload",)

    def __init__(self, payload: dict[str, Any]) -> None:
        self.payload = payload


class _RefusedState:
    """What fmi2DeSerializeFMUstate hands out for bytes that are not a state: restoring it is refused."""

    __slots__ = ("reason",)

    def __init__(self, reason: str) -> None:
        self.reason = reason


# ---------------------------------------------------------------------------------------------------
# work-around for pythonfmu's exit-time use-after-free
# ---------------------------------------------------------------------------------------------------
# pythonfmu's library keeps its interpreter guard in a static std::shared_ptr (``pyState``) and resets it from
# an ELF destructor (onLibraryUnload -> finalizePythonInterpreter). The library is never unloaded (its
# GNU_UNIQUE symbols make glibc mark it NODELETE, so fmi2FreeInstance + dlclose do not help), so at exit() the
# C++ static destructor of ``pyState`` runs first (an exit handler) and frees the guard, and the ELF destructor
# then writes into the freed block: heap corruption ("corrupted double-linked list", "free(): corrupted unsorted
# chunks") in some exits of a Python host and in every exit of a C host, where pythonfmu started the
# interpreter. The work-around registers finalizePythonInterpreter itself (a ``void (void)`` C function) as an
# exit handler: registered after the library's statics, it runs before them and empties ``pyState`` while it is
# alive (in a C host this is also where pythonfmu finalises the interpreter, as it would have); the later
# destructor and ELF destructor then find it empty. The library is pinned (RTLD_NODELETE) so that the handler
# can never outlive it.
_EXIT_GUARDED: list[str] = []  # libraries whose guard release is registered (read by tests)


def _guard_exit(resources: str | None, model_identifier: str) -> None:
    """Register pythonfmu's ``finalizePythonInterpreter`` as a C exit handler, once per FMU library."""
    if sys.platform != "linux" or not resources:
        return
    lib_path = str(Path(resources).parent / "binaries" / "linux64" / f"{model_identifier}.so")
    if lib_path in _EXIT_GUARDED or not os.path.isfile(lib_path):
        return
    try:  # only the library already loaded by the host; pinned so that it is never unmapped before exit
        lib = ctypes.CDLL(lib_path, mode=os.RTLD_NOW | os.RTLD_NOLOAD | os.RTLD_NODELETE)
        release = ctypes.cast(lib.finalizePythonInterpreter, ctypes.c_void_p)
        register = ctypes.CDLL(None)["__cxa_atexit"]
    except (OSError, AttributeError):
        return
    register.argtypes, register.restype = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p], ctypes.c_int
    # __cxa_atexit(f, arg, dso): f(arg) at exit. f takes no argument; the x86-64 and AArch64 calling conventions
    # let a function ignore an argument passed in a register. dso NULL: run at exit, not at a dlclose.
    if register(release, None, None) == 0:
        _EXIT_GUARDED.append(lib_path)


# ---------------------------------------------------------------------------------------------------
# defaults
# ---------------------------------------------------------------------------------------------------
_DEFAULTS_CACHE: dict[str | None, dict[str, Any]] = {}


def _read_defaults(resources: str | None) -> dict[str, Any]:
    """The default well and micro-step: from the FMU resources, or the shipped default well in the project.

    fmi2Reset builds a fresh instance, and pythonfmu turns a failure there into fmi2Fatal with freed objects:
    if the file cannot be read again, the values read by the first instance of this FMU are used. A failure of
    the first instance fails fmi2Instantiate (which then returns NULL), as FMI expects.
    """
    try:
        path = os.path.join(resources, DEFAULTS_FILE) if resources else None
        if path and os.path.isfile(path):
            with open(path, encoding="utf-8") as f:
                defaults = json.load(f)
        else:  # in the project (slave used directly, e.g. by tests): the shipped default well
            from fmu_plant.params import load_well

            defaults = {"params": load_well().to_dict(), "micro_step": 0.1}
        WellParams(**defaults["params"])
        msg = MICRO_STEP.violation("micro_step", float(defaults.get("micro_step", 0.1)))
        if msg:
            raise ValueError(f"{DEFAULTS_FILE}: {msg}")
    except (OSError, ValueError, KeyError, TypeError):
        cached = _DEFAULTS_CACHE.get(resources)
        if cached is None:
            raise
        return cached
    _DEFAULTS_CACHE[resources] = defaults
    return defaults


# ---------------------------------------------------------------------------------------------------
# entry-point guard
# ---------------------------------------------------------------------------------------------------
def _entry(call: str, default: Callable[..., Any]) -> Callable:
    """Make an FMI entry point total: nothing escapes to pythonfmu (which would answer fmi2Fatal).

    ``default(*args)`` is the answer after an unexpected exception, logged at fmi2Error level naming ``call``.
    A ``KeyboardInterrupt`` raised inside the call (SIGINT while the FMU's Python code runs, the host using
    Python's default handler) is answered the same way; it cannot be passed on to the host, because the
    interpreter would deliver a re-raised interrupt inside this call again. A host that wants to stop on SIGINT
    should install a handler that only sets a flag and check it between FMI calls.
    """

    def wrap(method: Callable) -> Callable:
        @functools.wraps(method)
        def entry(self, *args):
            try:
                return method(self, *args)
            except BaseException as exc:  # pythonfmu would answer fmi2Fatal and then use freed objects
                try:
                    if isinstance(exc, KeyboardInterrupt):
                        self.log(f"{call}: interrupted by SIGINT (KeyboardInterrupt); not done", Fmi2Status.error)
                    else:
                        self.log(f"{call}: internal error {exc!r}", Fmi2Status.error)
                    return default(*args)
                except BaseException:  # even logging failed (a second interrupt): answer without a message
                    return default(*args)

        return entry

    return wrap


def _none(*_args):
    return None


def _false(*_args):
    return False


class LayeredInjectionWell(Fmi2Slave):
    """Layered water-injection well: nozzle and ground-valve openings in, flows, pressures and pump state out."""

    author = "waterflood-cosim"
    description = (
        "Layered (zonal) water injection well: steady hydraulics (Eq. 1-9) with delayed nozzle dynamics (Eq. 10-14)"
    )
    version = __version__
    license = "MIT"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        defaults = _read_defaults(self.resources)
        params = WellParams(**defaults["params"])
        self._n = params.n_layers
        self._specs = variable_table(self._n)
        self._by_vr: dict[int, VarSpec] = {}
        # current values of inputs and parameters, by FMI name
        self._values = parameter_values(params, params.beta_init, defaults.get("micro_step", 0.1))
        for s in self._specs:
            if s.kind == "input":
                self._values[s.name] = float(params.beta_init[s.index] if s.key == "beta" else params.beta0_init)
        self._base = params.to_dict()  # name / description / beta_init for rebuilding WellParams
        self._pending: dict[str, str] = {}  # variable name -> why its last value was rejected (persistent)
        self._call_errors: list[str] = []  # refused calls, reported by the next doStep (once)
        self._model: WellDynamics | None = None
        self._phase = INSTANTIATED
        self._t_start = 0.0
        self._setup_done = False
        self._changed: set[str] = set()  # tunable fields set since the model last saw them
        for s in self._specs:
            self._register(s)
        names = "\n".join(s.name for s in self._specs).encode("utf-8")
        self._signature = {
            "model": type(self).__name__,
            "n_layers": self._n,
            "variables": hashlib.sha256(names).hexdigest()[:16],
        }
        _guard_exit(self.resources, type(self).__name__)

    # ------------------------------------------------------------------------------------------------
    # logging
    # ------------------------------------------------------------------------------------------------
    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None, debug=None) -> None:
        """Queue a message for the host; always valid UTF-8 (pythonfmu's C++ side needs it)."""
        text = str(msg).encode("utf-8", "backslashreplace").decode("utf-8")
        super().log(text, status, category)

    def _refuse_call(self, msg: str) -> None:
        """A call that cannot be honoured: logged now, and the next doStep is discarded with the message."""
        self._call_errors.append(msg)
        self.log(msg, Fmi2Status.error)

    def _reject(self, name: str, msg: str) -> None:
        """A value or state that is not applied: logged now, and every doStep is discarded until it is fixed."""
        self._pending[name] = msg
        self.log(msg, Fmi2Status.error)

    # ------------------------------------------------------------------------------------------------
    # variables
    # ------------------------------------------------------------------------------------------------
    def _register(self, s: VarSpec) -> None:
        if s.kind == "output":
            var = Real(
                s.name,
                causality=Fmi2Causality.output,
                variability=Fmi2Variability.continuous,
                initial=Fmi2Initial.calculated,
                description=s.description,
                getter=lambda s=s: self._get_output(s),
            )
        elif s.kind == "input":
            var = Real(
                s.name,
                causality=Fmi2Causality.input,
                variability=Fmi2Variability.continuous,
                description=s.description,
                getter=lambda s=s: self._values[s.name],
                setter=lambda v, s=s: self._set_value(s, v),
            )
        else:
            var = Real(
                s.name,
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.tunable if s.tunable else Fmi2Variability.fixed,
                initial=Fmi2Initial.exact,
                description=s.description,
                getter=lambda s=s: self._values[s.name],
                setter=lambda v, s=s: self._set_value(s, v),
            )
        self.register_variable(var, nested=False)
        self._by_vr[var.value_reference] = s

    def _get_output(self, s: VarSpec) -> float:
        try:
            model = self._ensure_model()
        except PlantError:
            return math.nan
        return model.output_value(s.key, s.index)

    def _set_value(self, s: VarSpec, value: Any) -> None:
        try:
            v = float(value)
        except (TypeError, ValueError):
            self._reject(s.name, f"{s.name}: expected a real number, got {value!r}; value not applied")
            return
        if not math.isfinite(v):
            self._reject(s.name, f"{s.name}: expected a finite value, got {v!r}; value not applied")
            return
        if s.kind == "input" or s.key == "beta_act0":
            msg = s.bound.violation(f"{s.name}: opening", v)
            if msg:
                self._reject(s.name, f"{msg}; value not applied")
                return
        if s.kind == "parameter" and self._phase == STEPPING and not s.tunable and v != self._values[s.name]:
            self._reject(
                s.name,
                f"{s.name}: fixed parameter cannot change after initialisation "
                f"(is {self._values[s.name]!r}, got {v!r}); value not applied",
            )
            return
        if s.key == "micro_step":
            msg = s.bound.violation(f"{s.name}: internal step", v)
            if msg:
                self._reject(s.name, f"{msg}; value not applied")
                return
        elif s.kind == "parameter" and s.key != "beta_act0":
            msg = self._check_parameter(s, v)
            if msg:
                self._reject(s.name, msg)
                return
        changed = v != self._values[s.name]
        self._values[s.name] = v
        self._pending.pop(s.name, None)
        if s.kind == "parameter" and self._phase != STEPPING:
            self._model = None  # rebuilt from the new values when next needed
        elif s.tunable and changed:
            self._changed.add(s.key)  # handed to the model at the next doStep

    def _check_parameter(self, s: VarSpec, v: float) -> str:
        """Validate one parameter value (its range, then all current values together); '' if fine."""
        values = dict(self._values)
        values[s.name] = v
        try:
            self._params_from(values)
        except ValueError as exc:
            return f"{s.name}: {exc}; value not applied"
        return ""

    def _params_from(self, values: dict[str, float]) -> WellParams:
        d = dict(self._base)
        for s in self._specs:
            if s.kind != "parameter" or s.key in ("beta_act0", "micro_step"):
                continue
            if s.index is None:
                d[s.key] = values[s.name]
            else:
                d[s.key] = list(d[s.key])
                d[s.key][s.index] = values[s.name]
        d["beta_init"] = [values[f"beta[{i + 1}]"] for i in range(self._n)]
        d["beta0_init"] = values["beta0"]
        return WellParams(**d)

    def _vector(self, base: str) -> list[float]:
        return [self._values[f"{base}[{i + 1}]"] for i in range(self._n)]

    def _ensure_model(self) -> WellDynamics:
        if self._model is None:
            params = self._params_from(self._values)
            self._model = WellDynamics(
                params,
                micro_step_s=self._values["micro_step"],
                t_start=self._t_start,
                beta_act0=self._vector("beta_act0"),
                beta0=self._values["beta0"],
            )
            self._changed.clear()
        return self._model

    # ------------------------------------------------------------------------------------------------
    # get / set (pythonfmu's versions raise for unknown references and wrong types: fmi2Fatal)
    # ------------------------------------------------------------------------------------------------
    def _spec(self, call: str, vr: int) -> VarSpec | None:
        s = self._by_vr.get(vr)
        if s is None:
            self._refuse_call(f"{call}: no variable has value reference {vr} (this FMU has 0..{len(self._by_vr) - 1})")
        return s

    @_entry("getReal", lambda vrs: [math.nan] * len(vrs))
    def get_real(self, vrs: list[int]) -> list[float]:
        out = []
        for vr in vrs:
            s = self._spec("getReal", vr)
            out.append(math.nan if s is None else float(self.vars[vr].getter()))
        return out

    @_entry("setReal", _none)
    def set_real(self, vrs: list[int], values: list[float]) -> None:
        for vr, value in zip(vrs, values, strict=False):
            s = self._spec("setReal", vr)
            if s is None:
                continue
            if s.kind == "output":
                self._refuse_call(f"setReal({s.name}): {s.name} is an output and cannot be set; value not applied")
            elif self._phase == TERMINATED:
                self.log(
                    f"setReal({s.name}): not allowed after fmi2Terminate (call fmi2Reset to start again); "
                    "value not applied",
                    Fmi2Status.error,
                )
            else:
                self._set_value(s, value)

    def _no_such_type(self, call: str, kind: str, vrs: list[int]) -> None:
        for vr in vrs:
            s = self._by_vr.get(vr)
            what = (
                f"{s.name} (value reference {vr}) is a Real variable" if s else f"no variable has value reference {vr}"
            )
            self._refuse_call(f"{call}: this FMU has no {kind} variables; {what}")

    @_entry("getInteger", lambda vrs: [0] * len(vrs))
    def get_integer(self, vrs: list[int]) -> list[int]:
        self._no_such_type("getInteger", "Integer", vrs)
        return [0] * len(vrs)

    @_entry("getBoolean", lambda vrs: [False] * len(vrs))
    def get_boolean(self, vrs: list[int]) -> list[bool]:
        self._no_such_type("getBoolean", "Boolean", vrs)
        return [False] * len(vrs)

    @_entry("getString", lambda vrs: [""] * len(vrs))
    def get_string(self, vrs: list[int]) -> list[str]:
        self._no_such_type("getString", "String", vrs)
        return [""] * len(vrs)

    @_entry("setInteger", _none)
    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._no_such_type("setInteger", "Integer", vrs)

    @_entry("setBoolean", _none)
    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._no_such_type("setBoolean", "Boolean", vrs)

    @_entry("setString", _none)
    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._no_such_type("setString", "String", vrs)  # the values are not looked at

    # ------------------------------------------------------------------------------------------------
    # FMI life cycle
    # ------------------------------------------------------------------------------------------------
    @_entry("setupExperiment", _none)
    def setup_experiment(self, start_time: float, stop_time: float | None = None, tolerance: float | None = None):
        if self._phase != INSTANTIATED:
            self._refuse_call(
                f"setupExperiment: not allowed in phase '{self._phase}' (only before "
                "fmi2EnterInitializationMode); ignored"
            )
            return
        start = float(start_time)
        if not math.isfinite(start):
            self._refuse_call(f"setupExperiment: start time must be finite, got {start_time!r}; ignored")
            return
        if stop_time is not None and not (math.isfinite(float(stop_time)) and float(stop_time) >= start):
            self._refuse_call(
                f"setupExperiment: stop time must be finite and >= the start time {start!r} s, got {stop_time!r}; "
                "ignored"
            )
            return
        if self._setup_done:
            self.log(f"setupExperiment called again: the start time is now {start!r} s", Fmi2Status.warning)
        self._setup_done = True
        self._t_start = start
        self._model = None

    @_entry("enterInitializationMode", _none)
    def enter_initialization_mode(self):
        if self._phase != INSTANTIATED:
            self._refuse_call(f"enterInitializationMode: not allowed in phase '{self._phase}'; ignored")
            return
        self._phase = INITIALIZATION

    @_entry("exitInitializationMode", _none)
    def exit_initialization_mode(self):
        if self._phase != INITIALIZATION:
            self._refuse_call(
                f"exitInitializationMode: not allowed in phase '{self._phase}' "
                "(only after fmi2EnterInitializationMode); ignored"
            )
            return
        self._phase = STEPPING
        self._model = None
        try:
            self._ensure_model()
        except PlantError as exc:  # every doStep is discarded with this reason until it is fixed
            self.log(f"exitInitializationMode: the plant cannot be built: {exc}", Fmi2Status.error)

    @_entry("terminate", _none)
    def terminate(self):
        if self._phase == TERMINATED:
            self.log("terminate: already terminated; nothing to do", Fmi2Status.warning)
            return
        if self._phase == INSTANTIATED:
            self.log("terminate: called before initialisation", Fmi2Status.warning)
        self._phase = TERMINATED

    @_entry("doStep", _false)
    def do_step(self, current_time: float, step_size: float) -> bool:
        call = f"doStep(t={current_time!r}, h={step_size!r})"
        if self._phase != STEPPING:
            when = {
                INSTANTIATED: "before fmi2ExitInitializationMode",
                INITIALIZATION: "before fmi2ExitInitializationMode",
                TERMINATED: "after fmi2Terminate (call fmi2Reset to start again)",
            }[self._phase]
            self.log(f"{call}: not allowed {when}; the instance is in phase '{self._phase}'", Fmi2Status.error)
            return False
        if self._call_errors:
            for msg in self._call_errors:
                self.log(f"{call} discarded: an earlier call was refused: {msg}", Fmi2Status.discard)
            self._call_errors.clear()
            return False
        if self._pending:
            for msg in self._pending.values():
                self.log(f"doStep rejected: {msg}", Fmi2Status.discard)
            return False
        h_max = max_step_s(self._values["micro_step"])
        if math.isfinite(step_size) and step_size > h_max:
            self.log(
                f"{call} rejected: the largest communication step is {h_max:g} s ({MAX_STEP_MICRO_STEPS} "
                f"micro-steps of {self._values['micro_step']:g} s); split the step",
                Fmi2Status.discard,
            )
            return False
        try:
            model = self._ensure_model()
            if self._changed:
                new = self._params_from(self._values)
                model.set_parameters(**{k: getattr(new, k) for k in self._changed})
                self._changed.clear()
            model.step(current_time, step_size, self._vector("beta"), self._values["beta0"])
        except PlantError as exc:
            self.log(f"{call} rejected: {exc}", Fmi2Status.discard)
            return False
        return True

    # ------------------------------------------------------------------------------------------------
    # FMU state
    # ------------------------------------------------------------------------------------------------
    @_entry("getFMUstate", lambda: _RefusedState("getFMUstate failed (see the log)"))
    def _get_fmu_state(self) -> _PlantState:
        try:
            model_state = self._ensure_model().get_state()
        except PlantError:
            model_state = None
        return _PlantState(
            {
                "kind": "state",
                "fmu": dict(self._signature),
                "fmu_version": __version__,
                "phase": self._phase,
                "setup_done": self._setup_done,
                "t_start": self._t_start,
                "values": dict(self._values),
                "pending": dict(self._pending),
                "changed": sorted(self._changed),
                "model": copy.deepcopy(model_state),
            }
        )

    @_entry("setFMUstate", _none)
    def _set_fmu_state(self, state: Any) -> None:
        try:
            if isinstance(state, _RefusedState):
                raise StateFormatError(f"deSerializeFMUstate could not read the bytes: {state.reason}")
            if not isinstance(state, _PlantState):
                raise StateFormatError(f"not a state of this FMU (a {type(state).__name__})")
            restored = self._restored(state.payload)
        except Exception as exc:  # whatever is wrong with the state, it is refused and nothing changes
            reason = str(exc) if isinstance(exc, StateFormatError | PlantError) else repr(exc)
            self._reject("FMUstate", f"setFMUstate: state refused, the instance keeps its state: {reason}")
            return
        (self._phase, self._setup_done, self._t_start, self._values, self._pending, self._changed, self._model) = (
            restored
        )
        self._call_errors.clear()

    def _restored(self, p: dict[str, Any]) -> tuple:
        """Everything a payload restores, validated completely (nothing is changed here)."""
        if p.get("kind") != "state":
            raise StateFormatError(str(p.get("reason", f"unknown state kind {p.get('kind')!r}")))
        expected = {"kind", "fmu", "fmu_version", "phase", "setup_done", "t_start", "values", "pending", "changed"}
        expected.add("model")
        if set(p) != expected:
            missing, unknown = sorted(expected - set(p)), sorted(str(k) for k in set(p) - expected)
            parts = [f"missing key(s) {missing}" if missing else "", f"unknown key(s) {unknown}" if unknown else ""]
            raise StateFormatError(", ".join(x for x in parts if x))
        if p["fmu"] != self._signature:
            raise StateFormatError(f"the state belongs to another FMU ({p['fmu']!r}, this is {self._signature!r})")
        if p["phase"] not in _PHASES:
            raise StateFormatError(f"unknown phase {p['phase']!r}")
        if not isinstance(p["setup_done"], bool):
            raise StateFormatError(f"setup_done must be true or false, got {p['setup_done']!r}")
        t_start = _finite_number("t_start", p["t_start"])
        raw = p["values"]
        if not isinstance(raw, dict) or set(raw) != set(self._values):
            raise StateFormatError("the state's variables do not match this FMU")
        values: dict[str, float] = {}
        specs = {s.name: s for s in self._specs}
        for name, v in raw.items():
            x = _finite_number(f"values[{name!r}]", v)
            msg = specs[name].bound.violation(name, x)
            if msg:
                raise StateFormatError(f"values: {msg}")
            values[name] = x
        if not isinstance(p["pending"], dict) or not all(isinstance(m, str) for m in p["pending"].values()):
            raise StateFormatError("pending must map names to messages")
        if not isinstance(p["changed"], list) or not set(p["changed"]) <= set(TUNABLE_FIELDS):
            raise StateFormatError(f"changed must list tunable fields, got {p['changed']!r}")
        changed = set(p["changed"])
        params = self._params_from(values)  # every range and the cross checks (Pm above every b)
        model = None
        if p["model"] is not None:
            ms = p["model"]
            if not isinstance(ms, dict) or not isinstance(ms.get("params"), dict):
                raise StateFormatError("model must be a saved model state")
            model_params = WellParams(**ms["params"])
            free = changed | {"name", "description", "beta_init", "beta0_init"}  # inputs and pending tunables
            for f in params.to_dict():
                if f not in free and getattr(model_params, f) != getattr(params, f):
                    raise StateFormatError(f"the model's {f} disagrees with the state's parameter values")
            if ms.get("h") != values["micro_step"]:
                raise StateFormatError(f"the model's micro-step {ms.get('h')!r} differs from micro_step")
            model = WellDynamics(model_params, micro_step_s=values["micro_step"], t_start=t_start)
            model.set_state(copy.deepcopy(ms))
        return (p["phase"], p["setup_done"], t_start, values, dict(p["pending"]), changed, model)

    @staticmethod
    def _fmu_state_to_bytes(state: Any) -> bytes:
        """Serialise a state handed out by this FMU (never raises: pythonfmu would answer fmi2Fatal)."""
        try:
            if isinstance(state, _PlantState):
                return encode_state(state.payload)
            reason = state.reason if isinstance(state, _RefusedState) else f"not a state of this FMU ({type(state)})"
            return encode_state({"kind": "refused", "reason": str(reason)})
        except BaseException as exc:  # a refused state survives the round trip with its reason
            return encode_state({"kind": "refused", "reason": f"serializeFMUstate failed: {exc!r}"})

    @staticmethod
    def _fmu_state_from_bytes(blob: Any) -> _PlantState | _RefusedState:
        """Read serialised bytes; bytes that are not a state give a state that setFMUstate refuses (never raises).

        pythonfmu calls this on the class, so there is no instance to log to: the reason travels with the
        returned object and is logged by fmi2SetFMUstate.
        """
        try:
            payload = decode_state(blob)
            if payload.get("kind") == "refused":
                return _RefusedState(str(payload.get("reason", "refused")))
            return _PlantState(payload)
        except StateFormatError as exc:
            return _RefusedState(str(exc))
        except BaseException as exc:
            return _RefusedState(f"unreadable state: {exc!r}")


def _finite_number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise StateFormatError(f"{name} must be a number, got {type(v).__name__}")
    x = float(v)
    if not math.isfinite(x):
        raise StateFormatError(f"{name} is {x!r}, expected a finite number")
    return x
