"""The guarded FMI 2.0 co-simulation slave shared by every FMU of this project (pythonfmu 0.7).

The plant slave (:mod:`fmu_plant.slave`), the controller slaves (:mod:`controllers.fmu_slave`) and the set-point
source (:mod:`cosim.engines.setpoint_slave`) derive from :class:`GuardedSlave`; each FMU ships a copy of
:mod:`fmu_plant.fmi` in its private package (:mod:`fmu_plant.fmi.bundle`).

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

So every FMI entry point of :class:`GuardedSlave` is total (the guard rules):

* an exception is caught at the entry point and logged at fmi2Error level naming the call (:func:`entry`); the
  subclass's step must be atomic, so a failed step leaves the state as it was;
* a SIGINT that arrives while the FMU's Python code runs does not interrupt it (:class:`SigintGuard`, installed
  by the first instance when the host uses Python's default SIGINT handler): the call completes and answers as
  it would have (fmi2OK, or fmi2Discard for a refused step), a warning names the call, and the interrupt is
  passed on to the host once the call has returned (its ``KeyboardInterrupt`` is raised in the host's own code,
  between two FMI calls). A ``KeyboardInterrupt`` raised inside a call anyway (a host handler of its own that
  raises it) is caught like any exception: the call answers fmi2Discard (doStep) or its default, and the
  instance stays usable;
* an invalid value (NaN, outside the variable's range, a fixed parameter changed after initialisation, an invalid
  parameter combination) is logged at fmi2Error level with the variable's name and range, is *not* applied
  (:meth:`GuardedSlave._reject`), and every following ``fmi2DoStep`` returns fmi2Discard (logging the reason
  again) until a valid value is set;
* a call that is not allowed where the instance is (see the life cycle below), an unknown value reference,
  setting an output or a variable of another type is logged at fmi2Error level naming the call, changes
  nothing, and makes the *next* ``fmi2DoStep`` return fmi2Discard with the same message
  (:meth:`GuardedSlave._refuse_call`);
* a state that cannot be restored (bytes that are not a state of this FMU, a wrong checksum, NaN, a value out of
  range) is refused by fmi2SetFMUstate with an fmi2Error message giving the reason; the instance keeps its state
  and every ``fmi2DoStep`` returns fmi2Discard until a valid state is set or the instance is reset;
* the subclass answers a bad step (non-positive or non-finite step, a communication point that does not continue
  the previous step, a step longer than it accepts) with fmi2Discard and leaves the state untouched.

Life cycle: ``instantiated`` -> (setupExperiment, may be repeated: the last start time wins) ->
enterInitializationMode -> ``initialization`` -> exitInitializationMode -> ``stepping`` -> terminate ->
``terminated``; fmi2Reset (done by pythonfmu: a fresh Python instance) starts again. fmi2DoStep is accepted
only in ``stepping``; values can be set in every phase but ``terminated``; getReal and the FMU-state calls work
in every phase; fmi2Terminate twice is a no-op with a warning.

The FMU state is a versioned, checksummed byte format (:class:`fmu_plant.fmi.state.StateCodec`: magic, format
version, payload length, SHA-256 of the payload, JSON payload), validated completely before anything changes.
pythonfmu's exit-time heap corruption is worked around in :func:`fmu_plant.fmi.exit_guard.guard_exit`.
"""

from __future__ import annotations

import _thread
import functools
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from types import FrameType
from typing import Any, ClassVar

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import ScalarVariable

from .registration import pythonfmu_variable, spec_type
from .state import FmuState, RefusedState, StateCodec, StateFormatError, finite_number
from .steps import step_refusal

__all__ = [
    "INITIALIZATION",
    "INSTANTIATED",
    "PHASES",
    "SIGINT_GUARD_MARK",
    "STEPPING",
    "TERMINATED",
    "GuardedSlave",
    "SigintGuard",
    "entry",
    "install_sigint_guard",
]

INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED = "instantiated", "initialization", "stepping", "terminated"
PHASES = (INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED)


# ---------------------------------------------------------------------------------------------------
# entry-point guard
# ---------------------------------------------------------------------------------------------------
def entry(call: str, default: Callable[..., Any]) -> Callable:
    """Make an FMI entry point total: nothing escapes to pythonfmu (which would answer fmi2Fatal).

    ``default(*args)`` is the answer after an unexpected exception, logged at fmi2Error level naming ``call``.
    A ``KeyboardInterrupt`` raised inside the call is answered the same way (the host's own handler raised it:
    with Python's default handler, :class:`SigintGuard` defers the signal until the call has returned). A
    ``KeyboardInterrupt`` cannot be passed on from here: pythonfmu would answer fmi2Fatal.

    Parameters
    ----------
    call : str
        The FMI call's name, for the log.
    default : callable
        Gives the answer after an unexpected exception, from the call's arguments.
    """

    def wrap(method: Callable) -> Callable:
        @functools.wraps(method)
        def guarded(self, *args):
            _fmi_call = call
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

        return guarded

    return wrap


# ---------------------------------------------------------------------------------------------------
# SIGINT inside an FMI call
# ---------------------------------------------------------------------------------------------------
#: attribute set on the process's :class:`SigintGuard` (every FMU of the project ships its own copy of this
#: module, so the copies recognise each other's guard by this name, not by class)
SIGINT_GUARD_MARK = "waterflood_fmi_sigint_guard"


class SigintGuard:
    """The SIGINT handler of a host that uses Python's default one, while FMUs of this project are loaded.

    Python raises ``KeyboardInterrupt`` at the next check of the interpreter loop after SIGINT, wherever that
    is; inside an FMU's Python code that is between two lines of an FMI call (even before the guard of
    :func:`entry` is entered, or in pythonfmu's ``_get_log_queue``, which the C++ side calls after every call),
    and pythonfmu answers fmi2Fatal, then uses freed objects. This handler looks at the interrupted frame and
    its callers: if one of them is code of a loaded FMU (a file under one of :attr:`roots`: the FMUs'
    resources folders, pythonfmu's package), the signal is recorded, a warning is logged to the instance whose
    call it interrupted, and the interrupt is passed on later: a helper thread waits until the main thread runs
    none of that code and then raises the interrupt there again (``_thread.interrupt_main``), so the host gets
    its ``KeyboardInterrupt`` in its own code, between two FMI calls. A SIGINT outside FMU code goes straight
    to the previous handler (Python's default: ``KeyboardInterrupt``).

    The guard is installed by the first instance created in the main thread while the SIGINT handler is
    Python's default, and stays for the life of the process (an instance cannot tell when the host is done
    with every FMU); a host with a SIGINT handler of its own (our master's deferred interrupts, a flag) or one
    that ignores SIGINT is left alone.

    Parameters
    ----------
    previous : callable
        The handler it replaces (Python's default), called for a SIGINT outside FMU code.
    """

    def __init__(self, previous: Callable[[int, FrameType | None], Any]) -> None:
        setattr(self, SIGINT_GUARD_MARK, True)
        self.previous = previous
        self.roots: tuple[str, ...] = ()
        self.deferred = 0  # signals received inside FMU code (read by tests)
        self._armed = False
        self._lock = threading.Lock()

    def add_root(self, folder: str) -> None:
        root = os.path.join(os.path.abspath(folder), "")
        if root not in self.roots:
            self.roots = (*self.roots, root)

    def inside(self, frame: FrameType | None) -> bool:
        """Whether ``frame`` or one of its callers runs code of a loaded FMU."""
        roots = self.roots
        while frame is not None:
            if frame.f_code.co_filename.startswith(roots):
                return True
            frame = frame.f_back
        return False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if not self.inside(frame):
            self.previous(signum, frame)  # the host's own code: Python's KeyboardInterrupt, now
            return
        self.deferred += 1
        self._note(frame)
        with self._lock:
            if self._armed:
                return
            self._armed = True
        threading.Thread(target=self._pass_on, daemon=True, name="fmu-sigint").start()

    @staticmethod
    def _note(frame: FrameType | None) -> None:
        """Log a warning to the instance whose FMI call was interrupted (the innermost guarded entry point)."""
        while frame is not None:
            call = frame.f_code.co_name == "guarded" and frame.f_locals.get("_fmi_call")
            if call:
                slave: Any = frame.f_locals.get("self")
                try:
                    slave.log(
                        f"{call}: SIGINT arrived during the call; the call was completed, and the interrupt is "
                        "passed on to the host when it has returned",
                        Fmi2Status.warning,
                    )
                except Exception:
                    pass
                return
            frame = frame.f_back

    def _pass_on(self) -> None:
        main = threading.main_thread().ident
        while True:
            time.sleep(0.001)
            frame = sys._current_frames().get(main) if main is not None else None
            if frame is None or not self.inside(frame):
                break
        with self._lock:
            self._armed = False
        if main is not None and frame is not None:
            _thread.interrupt_main()  # if it lands in FMU code again after all, it is deferred again


def install_sigint_guard(root: str | None) -> SigintGuard | None:
    """The process's :class:`SigintGuard`, installed if needed, with ``root`` (an FMU's resources folder) among
    its roots; None where none can be installed (not the main thread, or the host handles SIGINT itself).

    Parameters
    ----------
    root : str or None
        An FMU's resources folder (None: none to add).
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    current: Any = signal.getsignal(signal.SIGINT)
    if getattr(current, SIGINT_GUARD_MARK, False):
        guard = current
    elif current is signal.default_int_handler:
        guard = SigintGuard(current)
        import pythonfmu

        guard.add_root(os.path.dirname(os.path.abspath(pythonfmu.__file__)))
        signal.signal(signal.SIGINT, guard)
    else:
        return None
    if root:
        guard.add_root(root)
    return guard


def _none(*_args):
    return None


def _false(*_args):
    return False


_TYPE_DEFAULTS: dict[str, Any] = {"Real": math.nan, "Integer": 0, "Boolean": False, "String": ""}


class GuardedSlave(Fmi2Slave):
    """pythonfmu slave with the guard rules, the life cycle and the checksummed state of the module docstring.

    A subclass registers its variable table with :meth:`_register_variables` (the specs of
    :mod:`fmu_plant.fmi.registration`: ``name``, ``kind``, ``description``, optionally ``type`` "Real" or
    "Integer" and ``tunable``), sets :attr:`OUTPUT_VARIABILITY`, and implements

    * ``_read_value(spec)`` and ``_set_value(spec, value)`` (the value checks; :meth:`_reject` refuses);
    * ``_on_setup(start)``, ``_on_exit_initialization()`` (build what the run needs; log why not);
    * ``_step(call, t, h) -> bool``: an atomic step (only called in ``stepping`` with no refused call or value;
      :meth:`_continues` checks that a sampled FMU's step continues the previous one);
    * ``_extra_state() -> dict`` and ``_restore_extra(payload, values, t_start) -> apply`` for its part of the
      FMU state (validated completely before ``apply()`` changes anything), ``_state_value(name, v)`` for the
      check of one saved variable value;

    and sets :attr:`STATE_CODEC`, the instance attributes ``_signature`` (which FMU a state belongs to) and
    ``_values`` (the current inputs and parameters by name). Everything else is here.
    """

    #: byte format of this FMU's states (each FMU type has its own magic)
    STATE_CODEC: StateCodec = StateCodec(b"WFFMU\x00\x00\x00", 1)
    #: version written into every state (informative)
    FMU_VERSION = "0"
    #: FMI variability of the outputs: "continuous" (the plant) or "discrete" (the sampled FMUs)
    OUTPUT_VARIABILITY: ClassVar[str] = "continuous"
    #: refused calls that the next doStep repeats in its fmi2Discard messages (the rest: a count)
    MAX_CALL_MESSAGES: ClassVar[int] = 20
    #: refusals (calls and values) logged between two doSteps; the rest are counted (bounded logging)
    MAX_LOGGED_REFUSALS: ClassVar[int] = 1000
    #: exceptions whose message alone explains a refused state (others are logged with their repr)
    STATE_ERRORS: tuple[type[BaseException], ...] = (StateFormatError,)

    def __init__(self, **kwargs: Any) -> None:
        if kwargs.get("resources"):  # inside an FMU (a host loaded it): SIGINT while our code runs is deferred
            install_sigint_guard(kwargs["resources"])
        super().__init__(**kwargs)
        self._by_vr: dict[int, Any] = {}
        self._vr_type: dict[int, str] = {}  # value reference -> FMI type (the hot path of get/set)
        self._types_present: set[str] = set()
        self._values: dict[str, Any] = {}
        self._pending: dict[str, str] = {}  # variable name -> why its last value was rejected (persistent)
        self._call_errors: list[str] = []  # refused calls, reported by the next doStep (once)
        self._call_errors_unlisted = 0  # refused calls beyond MAX_CALL_MESSAGES, reported by count
        self._logged_since_step = 0  # refusals logged since the last doStep
        self._unlogged = 0  # refusals not logged since the last doStep (beyond MAX_CALL_MESSAGES)
        self._phase = INSTANTIATED
        self._t_start = 0.0
        self._setup_done = False
        self._signature: dict[str, Any] = {}

    # ------------------------------------------------------------------------------------------------
    # logging
    # ------------------------------------------------------------------------------------------------
    def log(
        self,
        msg: str,
        status: Fmi2Status = Fmi2Status.ok,
        category: str | None = None,
        debug: bool | None = None,  # noqa: ARG002 - pythonfmu's signature (deprecated there, no effect)
    ) -> None:
        """Queue a message for the host; always valid UTF-8 (pythonfmu's C++ side needs it)."""
        text = str(msg).encode("utf-8", "backslashreplace").decode("utf-8")
        super().log(text, status, category)

    def _get_log_queue(self) -> list:
        """The queued messages (pythonfmu's C++ side calls this after every call; it must not raise)."""
        try:
            return self.log_queue
        except BaseException:
            return []

    def _bounded_log(self, msg: str) -> None:
        """An fmi2Error message of a refused call or value: the first :attr:`MAX_LOGGED_REFUSALS` since the last
        doStep are logged, the rest counted (the doStep says how many; bounded logging)."""
        if self._logged_since_step < self.MAX_LOGGED_REFUSALS:
            self._logged_since_step += 1
            self.log(msg, Fmi2Status.error)
            return
        if self._unlogged == 0:
            self.log(
                f"more than {self.MAX_LOGGED_REFUSALS} refused calls or values since the last doStep: the rest are "
                "counted, not logged",
                Fmi2Status.error,
            )
        self._unlogged += 1

    def _refuse_call(self, msg: str) -> None:
        """A call that cannot be honoured: logged now, and the next doStep is discarded with the message."""
        if len(self._call_errors) < self.MAX_CALL_MESSAGES:
            self._call_errors.append(msg)
        else:
            self._call_errors_unlisted += 1
        self._bounded_log(msg)

    def _reject(self, name: str, msg: str) -> None:
        """A value or state that is not applied: logged now, and every doStep is discarded until it is fixed."""
        self._pending[name] = msg
        self._bounded_log(msg)

    # ------------------------------------------------------------------------------------------------
    # variables
    # ------------------------------------------------------------------------------------------------
    def _register_variables(self, specs: Iterable[Any]) -> None:
        """Register a variable table with pythonfmu, in value-reference order (:mod:`fmu_plant.fmi.registration`).

        Every variable reads through :meth:`_read_value`; inputs and parameters are set through :meth:`_set_value`.
        """
        for s in specs:
            settable = s.kind in ("input", "parameter")
            var = pythonfmu_variable(
                s,
                getter=functools.partial(self._read_value, s),
                setter=functools.partial(self._set_value, s) if settable else None,
                output_variability=self.OUTPUT_VARIABILITY,
            )
            self._register_spec(s, var)

    def _register_spec(self, spec: Any, var: ScalarVariable) -> None:
        """Register the pythonfmu variable ``var`` described by ``spec`` (value references in order)."""
        self.register_variable(var, nested=False)
        self._by_vr[var.value_reference] = spec
        self._vr_type[var.value_reference] = spec_type(spec)
        self._types_present.add(spec_type(spec))

    def _spec(self, call: str, vr: int) -> Any | None:
        s = self._by_vr.get(vr)
        if s is None:
            self._refuse_call(f"{call}: no variable has value reference {vr} (this FMU has 0..{len(self._by_vr) - 1})")
        return s

    def _read_value(self, spec: Any) -> Any:  # pragma: no cover - every subclass overrides
        """The current value of the variable ``spec``."""
        raise NotImplementedError

    def _set_value(self, spec: Any, value: Any) -> None:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    def _wrong_type(self, call: str, kind: str, vr: int, s: Any) -> None:
        def a(t: str) -> str:
            return f"an {t}" if t[0] in "AEIOU" else f"a {t}"

        if kind not in self._types_present:
            what = (
                f"{s.name} (value reference {vr}) is {a(spec_type(s))} variable"
                if s
                else (f"no variable has value reference {vr}")
            )
            self._refuse_call(f"{call}: this FMU has no {kind} variables; {what}")
        elif s is None:
            self._spec(call, vr)
        else:
            self._refuse_call(
                f"{call}: {s.name} (value reference {vr}) is {a(spec_type(s))} variable, not {a(kind)} variable"
            )

    def _value_reader(self) -> Callable[[Any], Any]:
        """The reader of one get call's variables (default :meth:`_read_value`; a subclass may return one that
        fetches what every variable of the call shares once)."""
        return self._read_value

    def _get(self, call: str, kind: str, vrs: list[int]) -> list:
        out = []
        types, by_vr, read = self._vr_type, self._by_vr, self._value_reader()
        convert = float if kind == "Real" else int if kind == "Integer" else (lambda v: v)
        for vr in vrs:
            if types.get(vr) != kind:
                self._wrong_type(call, kind, vr, by_vr.get(vr))
                out.append(_TYPE_DEFAULTS[kind])
            else:
                out.append(convert(read(by_vr[vr])))
        return out

    def _set(self, call: str, kind: str, vrs: list[int], values: list) -> None:
        for vr, value in zip(vrs, values, strict=False):
            s = self._by_vr.get(vr)
            if s is None or self._vr_type.get(vr) != kind:
                self._wrong_type(call, kind, vr, s)
                continue
            if s.kind == "output":
                self._refuse_call(f"{call}({s.name}): {s.name} is an output and cannot be set; value not applied")
            elif self._phase == TERMINATED:
                self.log(
                    f"{call}({s.name}): not allowed after fmi2Terminate (call fmi2Reset to start again); "
                    "value not applied",
                    Fmi2Status.error,
                )
            else:
                self._set_value(s, value)

    @entry("getReal", lambda vrs: [math.nan] * len(vrs))
    def get_real(self, vrs: list[int]) -> list[float]:
        return self._get("getReal", "Real", vrs)

    @entry("setReal", _none)
    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self._set("setReal", "Real", vrs, values)

    @entry("getInteger", lambda vrs: [0] * len(vrs))
    def get_integer(self, vrs: list[int]) -> list[int]:
        return self._get("getInteger", "Integer", vrs)

    @entry("setInteger", _none)
    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set("setInteger", "Integer", vrs, values)

    @entry("getBoolean", lambda vrs: [False] * len(vrs))
    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._get("getBoolean", "Boolean", vrs)

    @entry("setBoolean", _none)
    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set("setBoolean", "Boolean", vrs, values)

    @entry("getString", lambda vrs: [""] * len(vrs))
    def get_string(self, vrs: list[int]) -> list[str]:
        return self._get("getString", "String", vrs)

    @entry("setString", _none)
    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set("setString", "String", vrs, values)  # the values are not looked at unless the type exists

    # ------------------------------------------------------------------------------------------------
    # FMI life cycle
    # ------------------------------------------------------------------------------------------------
    def _on_setup(self, start: float) -> None:
        """The start time is now ``start`` (before initialisation)."""

    def _on_exit_initialization(self) -> None:
        """Initialisation is over: build what the run needs (log at fmi2Error why not; doStep then discards)."""

    def _step(self, call: str, t: float, h: float) -> bool:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    def _continues(self, call: str, t: float, h: float, t_end: float, tol: float) -> bool:
        """Whether the step ``(t, h)`` continues the previous one, which ended at ``t_end`` (within ``tol`` s);
        if not, the reason is logged at fmi2Discard (:func:`fmu_plant.fmi.steps.step_refusal`)."""
        why = step_refusal(t, h, t_end, tol)
        if why:
            self.log(f"{call} rejected: {why}", Fmi2Status.discard)
        return not why

    @entry("setupExperiment", _none)
    def setup_experiment(
        self,
        start_time: float,
        stop_time: float | None = None,
        tolerance: float | None = None,  # noqa: ARG002 - the FMI call's signature; a fixed-step FMU has none
    ) -> None:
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
        self._on_setup(start)

    @entry("enterInitializationMode", _none)
    def enter_initialization_mode(self):
        if self._phase != INSTANTIATED:
            self._refuse_call(f"enterInitializationMode: not allowed in phase '{self._phase}'; ignored")
            return
        self._phase = INITIALIZATION

    @entry("exitInitializationMode", _none)
    def exit_initialization_mode(self):
        if self._phase != INITIALIZATION:
            self._refuse_call(
                f"exitInitializationMode: not allowed in phase '{self._phase}' "
                "(only after fmi2EnterInitializationMode); ignored"
            )
            return
        self._phase = STEPPING
        self._on_exit_initialization()

    @entry("terminate", _none)
    def terminate(self):
        if self._phase == TERMINATED:
            self.log("terminate: already terminated; nothing to do", Fmi2Status.warning)
            return
        if self._phase == INSTANTIATED:
            self.log("terminate: called before initialisation", Fmi2Status.warning)
        self._phase = TERMINATED

    @entry("doStep", _false)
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
        unlogged, self._unlogged, self._logged_since_step = self._unlogged, 0, 0
        if unlogged:
            self.log(
                f"{call}: {unlogged} refused calls or values since the last doStep were not logged", Fmi2Status.error
            )
        if self._call_errors:
            for msg in self._call_errors:
                self.log(f"{call} discarded: an earlier call was refused: {msg}", Fmi2Status.discard)
            if self._call_errors_unlisted:
                self.log(f"{call} discarded: and {self._call_errors_unlisted} more refused calls", Fmi2Status.discard)
            self._call_errors.clear()
            self._call_errors_unlisted = 0
            return False
        if self._pending:
            for msg in self._pending.values():
                self.log(f"doStep rejected: {msg}", Fmi2Status.discard)
            return False
        return self._step(call, current_time, step_size)

    # ------------------------------------------------------------------------------------------------
    # FMU state
    # ------------------------------------------------------------------------------------------------
    def _extra_state(self) -> dict[str, Any]:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    def _restore_extra(self, p: dict[str, Any], values: dict[str, Any], t_start: float) -> Callable[[], None]:
        raise NotImplementedError  # pragma: no cover - every subclass overrides

    def _state_value(self, name: str, v: Any) -> Any:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    @entry("getFMUstate", lambda: RefusedState("getFMUstate failed (see the log)"))
    def _get_fmu_state(self) -> FmuState:
        return FmuState(
            {
                "kind": "state",
                "fmu": dict(self._signature),
                "fmu_version": self.FMU_VERSION,
                "phase": self._phase,
                "setup_done": self._setup_done,
                "t_start": self._t_start,
                "values": dict(self._values),
                "pending": dict(self._pending),
                **self._extra_state(),
            }
        )

    @entry("setFMUstate", _none)
    def _set_fmu_state(self, state: Any) -> None:
        try:
            if isinstance(state, RefusedState):
                raise StateFormatError(f"deSerializeFMUstate could not read the bytes: {state.reason}")
            if not isinstance(state, FmuState):
                raise StateFormatError(f"not a state of this FMU (a {type(state).__name__})")
            phase, setup_done, t_start, values, pending, apply = self._restored(state.payload)
        except Exception as exc:  # whatever is wrong with the state, it is refused and nothing changes
            reason = str(exc) if isinstance(exc, self.STATE_ERRORS) else repr(exc)
            self._reject("FMUstate", f"setFMUstate: state refused, the instance keeps its state: {reason}")
            return
        self._phase, self._setup_done, self._t_start, self._values, self._pending = (
            phase,
            setup_done,
            t_start,
            values,
            pending,
        )
        apply()
        self._call_errors.clear()
        self._call_errors_unlisted = 0

    def _restored(self, p: dict[str, Any]) -> tuple:
        """Everything a payload restores, validated completely (nothing is changed here)."""
        if p.get("kind") != "state":
            raise StateFormatError(str(p.get("reason", f"unknown state kind {p.get('kind')!r}")))
        expected = {"kind", "fmu", "fmu_version", "phase", "setup_done", "t_start", "values", "pending"}
        expected |= set(self._extra_state_keys())
        if set(p) != expected:
            missing, unknown = sorted(expected - set(p)), sorted(str(k) for k in set(p) - expected)
            parts = [f"missing key(s) {missing}" if missing else "", f"unknown key(s) {unknown}" if unknown else ""]
            raise StateFormatError(", ".join(x for x in parts if x))
        if p["fmu"] != self._signature:
            raise StateFormatError(f"the state belongs to another FMU ({p['fmu']!r}, this is {self._signature!r})")
        if p["phase"] not in PHASES:
            raise StateFormatError(f"unknown phase {p['phase']!r}")
        if not isinstance(p["setup_done"], bool):
            raise StateFormatError(f"setup_done must be true or false, got {p['setup_done']!r}")
        t_start = finite_number("t_start", p["t_start"])
        raw = p["values"]
        if not isinstance(raw, dict) or set(raw) != set(self._values):
            raise StateFormatError("the state's variables do not match this FMU")
        values = {name: self._state_value(name, v) for name, v in raw.items()}
        if not isinstance(p["pending"], dict) or not all(isinstance(m, str) for m in p["pending"].values()):
            raise StateFormatError("pending must map names to messages")
        apply = self._restore_extra(p, values, t_start)
        return (p["phase"], p["setup_done"], t_start, values, dict(p["pending"]), apply)

    def _extra_state_keys(self) -> tuple[str, ...]:
        """Top-level keys of the subclass's part of the state (those of :meth:`_extra_state`)."""
        return ()

    @classmethod
    def _fmu_state_to_bytes(cls, state: Any) -> bytes:
        """Serialise a state handed out by this FMU (never raises: pythonfmu would answer fmi2Fatal)."""
        try:
            if isinstance(state, FmuState):
                return cls.STATE_CODEC.encode(state.payload)
            reason = state.reason if isinstance(state, RefusedState) else f"not a state of this FMU ({type(state)})"
            return cls.STATE_CODEC.encode({"kind": "refused", "reason": str(reason)})
        except BaseException as exc:  # a refused state survives the round trip with its reason
            return cls.STATE_CODEC.encode({"kind": "refused", "reason": f"serializeFMUstate failed: {exc!r}"})

    @classmethod
    def _fmu_state_from_bytes(cls, blob: Any) -> FmuState | RefusedState:
        """Read serialised bytes; bytes that are not a state give a state that setFMUstate refuses (never raises).

        pythonfmu calls this on the class, so there is no instance to log to: the reason travels with the
        returned object and is logged by fmi2SetFMUstate.
        """
        try:
            payload = cls.STATE_CODEC.decode(blob)
            if payload.get("kind") == "refused":
                return RefusedState(str(payload.get("reason", "refused")))
            return FmuState(payload)
        except StateFormatError as exc:
            return RefusedState(str(exc))
        except BaseException as exc:
            return RefusedState(f"unreadable state: {exc!r}")
