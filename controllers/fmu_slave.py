"""FMI 2.0 co-simulation slaves of the controllers: PID, MPC, cascade and fusion as sampled-data FMUs.

:class:`ControllerFmu` is a thin mapping of :mod:`controllers` onto FMI; :class:`PIDController`,
:class:`MPCController`, :class:`CascadeController` and :class:`FusionController` are the four FMUs
(:mod:`controllers.fmu_build` builds them). This is the only module of :mod:`controllers` that imports
pythonfmu. Inside an FMU it lives in the FMU's private package, a copy of the modules of :mod:`controllers` it
imports (and of :mod:`fmu_plant.fmi`) made at build time, under a name unique to the FMU's code and settings; the FMU's
resources folder holds ``controller.json``: the kind, the design model (:class:`controllers.model.MatrixModel`)
and the start values of every parameter and input. Numpy, scipy and osqp are all it needs.

FMI boundary
------------
The guard rules, the life cycle and the checksummed FMU state are those of the plant FMU
(:class:`fmu_plant.fmi.GuardedSlave`, read :mod:`fmu_plant.fmi.guarded`): every entry point is total, a refused value or
call is logged at fmi2Error naming the variable and its range and answered with fmi2Discard at the next doStep,
never fmi2Fatal; an OSQP failure is logged (at fmi2Warning) and survived with the MPC's safe move. Every
parameter is *fixed*: it can be set until fmi2ExitInitializationMode, where the controller is built from the
parameters and the design model (its MPC designed on the generalized system for the fusion's weights, ...).
A parameter combination that cannot be built (e.g. ``mpc.control_horizon`` above ``mpc.prediction_horizon``)
is refused when it is set; a design that fails (e.g. an unstable inner loop) is logged at
exitInitializationMode and every doStep is discarded with the reason until fmi2Reset.

Sampled-data semantics (``te`` is the design model's sampling period, ``t0`` the start time of
fmi2SetupExperiment, ``tau = sample_tolerance``)
-------------------------------------------------------------------------------------------------------------
* The control law runs at the sampling instants ``t_k = t0 + k te`` (computed, never accumulated), k = 0, 1, ...
  Sample k is taken by the fmi2DoStep(t, h) whose interval ``[t, t + h)`` contains ``t_k + tau te``
  (compared with a tolerance of 1e-9 te), from the inputs ``y``, ``r`` present at that step's start.
* So with tau = 0: a doStep of length te from ``t_k`` computes ``u`` from the inputs at ``t_k``; a longer doStep
  runs every sample in ``[t, t + h)``, in order, all with the inputs held at their start values; a shorter one
  that does not reach the next instant holds ``u`` (and every output).
* After the doStep returns, the outputs are those of the last sample it ran: ``u[i]`` is the opening to apply
  from that sample on. The outputs do not depend directly on the inputs (ModelStructure dependencies=""):
  setting ``y`` changes ``u`` only in a later doStep. A master that sets ``y(t_k)``, calls doStep(t_k, te) and
  then reads ``u`` (Gauss-Seidel, our master) applies ``u(t_k)`` over ``[t_k, t_k + te)``; a master that
  exchanges values only between steps (Jacobi, most fixed-step FMI masters) applies it one sample later.
* The controller starts (``reset(u_start, y)``) at fmi2ExitInitializationMode from the parameters ``u_start[i]``
  and the inputs ``y[i]`` present then, so a master sets ``y`` to the measured flows before it; before the first
  sample ``u = u_start`` (clipped to the limits) and every other output is 0. If an input is invalid then, the
  start is deferred to the first doStep that runs a sample.
* ``sample_tolerance`` > 0 lets a jittered master (communication points ``t_k + d_k``, ``|d_k| < tau te``)
  take exactly one sample per step; a host stepping from an instant in steps shorter than ``tau te`` then takes
  that sample up to ``tau te`` late.
* A doStep is atomic: if it fails (an interrupt, an internal error) the controller is as before the call. A
  communication point that does not continue the previous step, a non-positive or non-finite step, and a step
  that would run more than :data:`MAX_SAMPLES_PER_STEP` samples are answered with fmi2Discard.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from pythonfmu.enums import Fmi2Status

from fmu_plant.fmi import (
    STEPPING,
    TIME_TOL,
    GuardedSlave,
    StateCodec,
    StateFormatError,
    finite_number,
    guard_exit,
    read_last_good,
)

from .base import Controller
from .exceptions import ControllerError
from .factory import build_controller
from .fmu_variables import (
    MAX_SAMPLES_PER_STEP,
    VarSpec,
    config_from_values,
    output_values,
    variable_table,
)
from .model import MatrixModel
from .mpc import MPC
from .registry import KINDS

__all__ = [
    "FMU_CLASSES",
    "RESOURCE_FILE",
    "STATE_MAGIC",
    "CascadeController",
    "ControllerFmu",
    "FusionController",
    "MPCController",
    "PIDController",
    "decode_state",
    "encode_state",
    "resource_data",
]

#: Name of the JSON file in the FMU resources: kind, design model, start values.
RESOURCE_FILE = "controller.json"
#: Format tag of :data:`RESOURCE_FILE`.
RESOURCE_FORMAT = "waterflood-controller-fmu/1"
#: First bytes of every serialised state of a controller FMU.
STATE_MAGIC = b"WFCTRL\x00\x00"
_CODEC = StateCodec(STATE_MAGIC, 1)
#: The serialised form of a state payload (header with length and checksum, then JSON).
encode_state = _CODEC.encode
#: The payload of serialised state bytes.
decode_state = _CODEC.decode


def resource_data(kind: str, model: MatrixModel, start_values: Mapping[str, Any], info: Mapping[str, Any]) -> dict:
    """The content of :data:`RESOURCE_FILE` (plain JSON data) of a ``kind`` controller FMU.

    Parameters
    ----------
    kind : str
        Controller FMU kind: "pid", "mpc", "cascade" or "fusion".
    model : MatrixModel
        The design model the FMU's controller is built from at initialisation.
    start_values : Mapping
        Start value of every input and parameter, by FMI name (flows in m3/h, openings as fractions).
    info : Mapping
        Provenance recorded with the FMU (``source``: where the settings came from; ``weights_source``: where the
        fusion weights came from).

    Returns
    -------
    dict
        JSON-serialisable data with the keys "format", "kind", "model", "start" and "info".
    """
    return {
        "format": RESOURCE_FORMAT,
        "kind": kind,
        "model": model.to_dict(),
        "start": dict(start_values),
        "info": dict(info),
    }


_RESOURCE_CACHE: dict[str | None, dict[str, Any]] = {}


def _check_resource(data: Any, kind: str) -> None:
    if not isinstance(data, dict) or data.get("format") != RESOURCE_FORMAT:
        raise ValueError(f"{RESOURCE_FILE}: not a controller FMU resource of format {RESOURCE_FORMAT}")
    if data.get("kind") != kind:
        raise ValueError(f"{RESOURCE_FILE}: a {data.get('kind')!r} controller, this FMU is {kind!r}")
    MatrixModel.from_dict(data["model"])
    if not isinstance(data.get("start"), dict):
        raise ValueError(f"{RESOURCE_FILE}: start values missing")


def _read_resource(resources: str | None, kind: str) -> dict[str, Any]:
    """The FMU's resource (the last good copy if it cannot be read again, e.g. at fmi2Reset: pythonfmu turns a
    failure there into fmi2Fatal; a failure of the first instance fails fmi2Instantiate, as FMI expects)."""

    def read() -> dict[str, Any]:
        with open(os.path.join(resources or "", RESOURCE_FILE), encoding="utf-8") as f:
            data = json.load(f)
        _check_resource(data, kind)
        return data

    return read_last_good(resources, read, _RESOURCE_CACHE, (OSError, ValueError, KeyError, TypeError, ControllerError))


def _parts(ctrl: Controller) -> list[Controller]:
    """The controller and the controllers it is made of (the cascade's MPC and PID, ...)."""
    out, todo = [], [ctrl]
    while todo:
        c = todo.pop()
        out.append(c)
        todo += [v for v in vars(c).values() if isinstance(v, Controller) and v not in out]
    return out


def _snapshot(parts: list[Controller]) -> list[tuple[Controller, dict]]:
    """What a sample can change in the controller's ``parts``: a sample replaces the arrays it changes, so
    shallow copies suffice."""
    return [(c, dict(vars(c))) for c in parts]


def _restore_snapshot(snap: list[tuple[Controller, dict]]) -> None:
    for c, d in snap:
        vars(c).clear()
        vars(c).update(d)
        if isinstance(c, MPC) and c.settings.solver == "osqp":
            c._set_polishing(c._polishing)  # the solver's settings may have moved on in the failed sample
            c._prepare_solver()


class ControllerFmu(GuardedSlave):
    """A controller of :mod:`controllers` as an FMI 2.0 co-simulation slave (see the module docstring)."""

    kind = ""
    author = "waterflood-cosim"
    license = "MIT"
    version = "1"
    STATE_CODEC = _CODEC
    STATE_ERRORS = (StateFormatError, ControllerError)
    OUTPUT_VARIABILITY = "discrete"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        data = _read_resource(self.resources, self.kind)
        self._design = MatrixModel.from_dict(data["model"])
        self._n = self._design.n_layers
        self._te = self._design.te
        self._specs = variable_table(self.kind, self._n)
        self._by_name = {s.name: s for s in self._specs}
        self._out_specs = [s for s in self._specs if s.kind == "output"]
        start = data["start"]
        self._values = {s.name: start[s.name] for s in self._specs if s.kind in ("input", "parameter")}
        self._ctrl: Controller | None = None
        self._ctrl_key: str | None = None  # the parameter values the controller was built from
        self._parts: list[Controller] = []
        self._parts_of: Controller | None = None
        self._started = False
        self._t_now = 0.0
        self._k_next = 0
        self._samples = 0
        self._outputs: dict[str, float] = {}
        self._reset_outputs()
        self._register_variables(self._specs)
        names = "\n".join(f"{s.name}:{s.type}" for s in self._specs).encode("utf-8")
        design = json.dumps(data["model"], sort_keys=True).encode("utf-8")
        self._signature = {
            "model": type(self).__name__,
            "n_layers": self._n,
            "variables": hashlib.sha256(names).hexdigest()[:16],
            "design": hashlib.sha256(design).hexdigest()[:16],
        }
        guard_exit(self.resources, type(self).__name__)

    # ------------------------------------------------------------------------------------------------
    # variables
    # ------------------------------------------------------------------------------------------------
    def _read_value(self, s: VarSpec) -> Any:
        if s.kind == "output":
            return self._outputs[s.name]
        if s.kind == "calculatedParameter":
            return self._te
        return self._values[s.name]

    def _reset_outputs(self) -> None:
        """Outputs before the first sample: ``u = u_start`` (clipped to the opening limits), the rest 0."""
        u = np.array([self._values[f"u_start[{i + 1}]"] for i in range(self._n)])
        if self._ctrl is not None:
            u = np.minimum(np.maximum(u, self._ctrl.u_min), self._ctrl.u_max)
        self._outputs = output_values(self._out_specs, {}, u, 0)

    def _set_value(self, s: VarSpec, value: Any) -> None:
        if s.kind == "calculatedParameter":
            self._refuse_call(f"set({s.name}): {s.name} is calculated from the design model; value not applied")
            return
        if s.type == "Integer":
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                self._reject(s.name, f"{s.name}: expected an integer, got {value!r}; value not applied")
                return
            v: float | int = int(value)
        else:
            try:
                v = float(value)
            except (TypeError, ValueError):
                self._reject(s.name, f"{s.name}: expected a real number, got {value!r}; value not applied")
                return
            if math.isnan(v) or (math.isinf(v) and not (s.range is not None and _allows(s.range, v))):
                self._reject(s.name, f"{s.name}: expected a finite value, got {v!r}; value not applied")
                return
        msg = s.range.violation(s.name, v, s.unit) if s.range is not None else ""
        if msg:
            self._reject(s.name, f"{msg}; value not applied")
            return
        if s.kind == "parameter" and self._phase == STEPPING and v != self._values[s.name]:
            self._reject(
                s.name,
                f"{s.name}: fixed parameter cannot change after initialisation "
                f"(is {self._values[s.name]!r}, got {v!r}); value not applied",
            )
            return
        if s.kind == "parameter" and s.setting is not None:
            values = dict(self._values)
            values[s.name] = v
            try:
                config_from_values(self.kind, values, self._n)
            except ControllerError as exc:
                self._reject(s.name, f"{s.name}: {exc}; value not applied")
                return
        self._values[s.name] = v
        self._pending.pop(s.name, None)
        if s.kind == "parameter" and self._phase != STEPPING:
            self._reset_outputs()

    # ------------------------------------------------------------------------------------------------
    # the controller
    # ------------------------------------------------------------------------------------------------
    def _config_key(self, values: Mapping[str, Any]) -> str:
        return json.dumps({k: v for k, v in values.items() if self._by_name[k].setting is not None}, sort_keys=True)

    def _built(self, values: Mapping[str, Any]) -> Controller:
        """A controller for the parameter values ``values`` (the current one if it was built from the same)."""
        key = self._config_key(values)
        if self._ctrl is not None and key == self._ctrl_key:
            return self._ctrl
        return build_controller(self.kind, self._design, config_from_values(self.kind, values, self._n))

    def _vector(self, base: str) -> np.ndarray:
        return np.array([self._values[f"{base}[{i + 1}]"] for i in range(self._n)], dtype=float)

    def _start(self, ctrl: Controller) -> None:
        """Reset the controller ``ctrl`` at ``u_start`` and the current measurements (bumpless start)."""
        ctrl.reset(self._vector("u_start"), self._vector("y"))
        self._started = True
        self._reset_outputs()

    def _on_setup(self, start: float) -> None:
        self._t_now = start

    def _on_exit_initialization(self) -> None:
        self._t_now, self._k_next, self._samples = self._t_start, 0, 0
        try:
            self._ctrl = self._built(self._values)
            self._ctrl_key = self._config_key(self._values)
        except ControllerError as exc:
            self._ctrl, self._ctrl_key = None, None
            self._reject("design", f"exitInitializationMode: the {self.kind} controller cannot be built: {exc}")
            return
        self._started = False
        if not any(k.startswith(("y[", "u_start[")) for k in self._pending):
            self._start(self._ctrl)
        else:
            self._reset_outputs()

    def _step(self, call: str, t: float, h: float) -> bool:
        te, tol = self._te, TIME_TOL * self._te
        if not self._continues(call, t, h, self._t_now, tol):
            return False
        if self._ctrl is None:  # cannot happen without a pending reason; kept total
            self.log(f"{call} rejected: the controller is not built", Fmi2Status.discard)
            return False
        shift = self._values["sample_tolerance"] * te
        end = t + h - tol
        k_end = self._k_next
        while self._t_start + k_end * te + shift < end:  # the samples whose t_k + tau te is in [t, t + h)
            k_end += 1
            if k_end - self._k_next > MAX_SAMPLES_PER_STEP:
                self.log(
                    f"{call} rejected: it would run more than {MAX_SAMPLES_PER_STEP} control samples of "
                    f"te = {te:g} s; split the step",
                    Fmi2Status.discard,
                )
                return False
        if k_end == self._k_next:  # no sampling instant in this step: hold every output
            self._t_now = t + h
            return True
        ctrl = self._ctrl
        if self._parts_of is not ctrl:  # the parts of a controller never change: found once per controller
            self._parts, self._parts_of = _parts(ctrl), ctrl
        snap = _snapshot(self._parts)
        saved = (self._started, self._outputs, self._samples)
        try:
            if not self._started:
                self._start(ctrl)
            y, r = self._vector("y"), self._vector("r")
            samples = self._samples
            for k in range(self._k_next, k_end):
                u = ctrl.step(self._t_start + k * te, y, r)
                ctrl.observe_applied(u)
                samples += 1
                info = ctrl.info
                if info.get("qp_fallback", info.get("mpc.qp_fallback", 0.0)) > 0:
                    self.log(
                        f"{call}: sample at t = {self._t_start + k * te:g} s: the QP was not solved (OSQP status "
                        f"{info.get('qp_status', info.get('mpc.qp_status'))!r}); the safe move was applied",
                        Fmi2Status.warning,
                    )
            outputs = output_values(self._out_specs, info, u, samples)
        except BaseException as exc:  # the step did not happen
            _restore_snapshot(snap)
            self._started, self._outputs, self._samples = saved
            if isinstance(exc, ControllerError):
                self.log(f"{call} rejected: {exc}", Fmi2Status.discard)
                return False
            raise
        self._outputs, self._samples, self._k_next, self._t_now = outputs, samples, k_end, t + h
        return True

    # ------------------------------------------------------------------------------------------------
    # FMU state: the controller's part
    # ------------------------------------------------------------------------------------------------
    def _extra_state_keys(self) -> tuple[str, ...]:
        return ("t_now", "k_next", "samples", "started", "outputs", "controller")

    def _extra_state(self) -> dict[str, Any]:
        return {
            "t_now": self._t_now,
            "k_next": self._k_next,
            "samples": self._samples,
            "started": self._started,
            "outputs": dict(self._outputs),
            "controller": None if self._ctrl is None else copy.deepcopy(self._ctrl.get_state()),
        }

    def _state_value(self, name: str, v: Any) -> float | int:
        s = self._by_name[name]
        if s.type == "Integer":
            if isinstance(v, bool) or not isinstance(v, int):
                raise StateFormatError(f"values[{name!r}] must be an integer, got {v!r}")
            x: float | int = v
        else:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise StateFormatError(f"values[{name!r}] must be a number, got {type(v).__name__}")
            x = float(v)
            if math.isnan(x) or (math.isinf(x) and not _allows(s.range, x)):
                raise StateFormatError(f"values[{name!r}] is {x!r}, expected a finite number")
        msg = s.range.violation(name, x, s.unit) if s.range is not None else ""
        if msg:
            raise StateFormatError(f"values: {msg}")
        return x

    def _restore_extra(
        self,
        p: dict[str, Any],
        values: dict[str, Any],
        t_start: float,  # noqa: ARG002 - GuardedSlave's hook; the start time is in the common part
    ) -> Callable[[], None]:
        t_now = finite_number("t_now", p["t_now"])
        for counter in ("k_next", "samples"):
            if isinstance(p[counter], bool) or not isinstance(p[counter], int) or p[counter] < 0:
                raise StateFormatError(f"{counter} must be an integer >= 0, got {p[counter]!r}")
        if not isinstance(p["started"], bool):
            raise StateFormatError(f"started must be true or false, got {p['started']!r}")
        outs = p["outputs"]
        names = {s.name for s in self._specs if s.kind == "output"}
        if not isinstance(outs, dict) or set(outs) != names:
            raise StateFormatError("outputs must give every output of this FMU")
        outputs = {k: finite_number(f"outputs[{k!r}]", v) for k, v in outs.items()}
        ctrl: Controller | None = None
        key: str | None = None
        if p["controller"] is not None:  # the last check: restoring it validates it completely
            ctrl = self._built(values)
            key = self._config_key(values)
            ctrl.set_state(copy.deepcopy(p["controller"]))

        def apply() -> None:
            self._t_now, self._k_next, self._samples, self._started = t_now, p["k_next"], p["samples"], p["started"]
            self._outputs, self._ctrl, self._ctrl_key = outputs, ctrl, key

        return apply


def _allows(rng: Any, x: float) -> bool:
    """An infinite value is allowed where the range reaches it (e.g. ``pid.ti_s = INF``)."""
    return rng is not None and ((x == math.inf and rng.hi == math.inf) or (x == -math.inf and rng.lo == -math.inf))


class PIDController(ControllerFmu):
    """N discrete PID loops with anti-windup (controllers.pid) as an FMI 2.0 co-simulation FMU."""

    kind = "pid"
    description = "N discrete PID loops (opening per layer flow) with anti-windup; sampled-data FMU"


class MPCController(ControllerFmu):
    """The MIMO DMC on OSQP (controllers.mpc, Eq. 16-19) as an FMI 2.0 co-simulation FMU."""

    kind = "mpc"
    description = "MIMO dynamic matrix control (Eq. 16-19) on OSQP; sampled-data FMU"


class CascadeController(ControllerFmu):
    """The MPC-PID cascade (controllers.cascade, Fig. 6) as an FMI 2.0 co-simulation FMU."""

    kind = "cascade"
    description = "MPC-PID cascade (Fig. 6) with decoupled inner PID loops; sampled-data FMU"


class FusionController(ControllerFmu):
    """The output-weighted MPC-PID fusion (controllers.fusion, Eq. 21-28) as an FMI 2.0 co-simulation FMU."""

    kind = "fusion"
    description = "Output-weighted MPC-PID fusion (Eq. 21-28); sampled-data FMU"


#: the FMU class of each controller kind; its name is the kind's model identifier (:data:`controllers.registry.KINDS`)
FMU_CLASSES: dict[str, type[ControllerFmu]] = {
    c.kind: c for c in (PIDController, MPCController, CascadeController, FusionController)
}
if {k: c.__name__ for k, c in FMU_CLASSES.items()} != {
    k.name: k.model_identifier for k in KINDS.values()
}:  # pragma: no cover - a new kind needs its FMU class, named by its model identifier
    raise RuntimeError(
        "controller FMU classes must be one per kind of controllers.registry.KINDS, named by its model identifier"
    )
