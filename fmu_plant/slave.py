"""FMI 2.0 co-simulation slave of the layered injection well: a thin mapping onto :class:`WellDynamics`.

Inside the built FMU this module lives in the FMU's private package (a copy of the plain-Python physics, numpy
and scipy only, under a name unique to the FMU's code and settings: see :mod:`fmu_plant.build`), and the
pythonfmu slave module is a one-line file importing :class:`LayeredInjectionWell` from it.

The FMI boundary (the guard rules: every entry point total, refused values and calls logged at fmi2Error and
answered by fmi2Discard at the next doStep; the life cycle; the checksummed state format; the exit work-around
for pythonfmu; the registration of the variable table) is :class:`fmu_plant.fmi.GuardedSlave`, shared with the
controller and set-point FMUs; read :mod:`fmu_plant.fmi.guarded` for what pythonfmu 0.7 makes of our answers.
This class adds the plant's variables and ranges (:mod:`fmu_plant.variables`; the offset inputs ``d_<parameter>``
shift the tunable parameters: the plant works with P + d from the next doStep on, on the path of a parameter
change, see :meth:`LayeredInjectionWell._params_from`), the plant step (atomic: a failed
or interrupted step leaves the state as it was; a communication point that does not continue the previous step,
a non-positive or non-finite step and a step longer than :func:`max_step_s` are answered with fmi2Discard), and
its part of the FMU state (the model's state, validated completely before anything changes).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
from collections.abc import Callable
from typing import Any

from pythonfmu.enums import Fmi2Status

from ._version import __version__
from .dynamics import TUNABLE_FIELDS, WellDynamics
from .exceptions import PlantError
from .fmi import (
    EXIT_GUARDED,
    STEPPING,
    GuardedSlave,
    StateCodec,
    StateFormatError,
    finite_number,
    guard_exit,
    read_last_good,
)
from .params import FIELD_BOUNDS, WellParams, ground_valve_violation
from .variables import (
    MAX_STEP_MICRO_STEPS,
    MICRO_STEP,
    VarSpec,
    max_step_s,
    offset_field,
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

#: First bytes of every serialised state of this FMU.
STATE_MAGIC = b"WFPLANT\x00"
#: Version of the serialised state format (the header and the payload schema).
STATE_FORMAT_VERSION = 1
_CODEC = StateCodec(STATE_MAGIC, STATE_FORMAT_VERSION)
#: The serialised form of a state payload (header with length and checksum, then JSON).
encode_state = _CODEC.encode
#: The payload of serialised state bytes (:class:`StateFormatError` if the bytes are not a whole state).
decode_state = _CODEC.decode
_EXIT_GUARDED = EXIT_GUARDED  # libraries whose exit work-around is registered (read by tests)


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

    def read() -> dict[str, Any]:
        path = os.path.join(resources, DEFAULTS_FILE) if resources else None
        if path and os.path.isfile(path):
            with open(path, encoding="utf-8") as f:
                defaults = json.load(f)
        else:  # in the project (slave used directly, e.g. by tests): the shipped default well
            from .params import load_well

            defaults = {"params": load_well().to_dict(), "micro_step": 0.1}
        WellParams(**defaults["params"])
        msg = MICRO_STEP.violation("micro_step", float(defaults.get("micro_step", 0.1)))
        if msg:
            raise ValueError(f"{DEFAULTS_FILE}: {msg}")
        return defaults

    return read_last_good(resources, read, _DEFAULTS_CACHE, (OSError, ValueError, KeyError, TypeError))


def _violation(spec: VarSpec, what: str, x: float) -> str:
    """'' if ``x`` is in the variable's range (or it has none), else the message naming ``what``."""
    return spec.bound.violation(what, x) if spec.bound is not None else ""


class LayeredInjectionWell(GuardedSlave):
    """Layered water-injection well: nozzle and ground-valve openings in, flows, pressures and pump state out."""

    author = "waterflood-cosim"
    description = (
        "Layered (zonal) water injection well: steady hydraulics (Eq. 1-9) with delayed nozzle dynamics (Eq. 10-14)"
    )
    version = __version__
    license = "MIT"
    STATE_CODEC = _CODEC
    FMU_VERSION = __version__
    STATE_ERRORS = (StateFormatError, PlantError)
    OUTPUT_VARIABILITY = "continuous"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        defaults = _read_defaults(self.resources)
        params = WellParams(**defaults["params"])
        self._n = params.n_layers
        self._specs = variable_table(self._n)
        # current values of inputs and parameters, by FMI name
        self._values = parameter_values(params, params.beta_init, defaults.get("micro_step", 0.1))
        # the offset inputs d_<parameter>: field -> [(offset input, parameter)], in table order
        self._offsets: dict[str, list[tuple[str, str]]] = {}
        for s in self._specs:
            fld = offset_field(s.key)
            if fld is not None:
                self._values[s.name] = 0.0
                self._offsets.setdefault(fld, []).append((s.name, s.name[len("d_") :]))
            elif s.kind == "input":
                self._values[s.name] = float(params.beta_init[s.index] if s.index is not None else params.beta0_init)
        self._base = params.to_dict()  # name / description / beta_init for rebuilding WellParams
        self._vector_names = {b: [f"{b}[{i + 1}]" for i in range(self._n)] for b in ("beta", "beta_act0")}
        self._model: WellDynamics | None = None
        self._changed: set[str] = set()  # tunable fields set since the model last saw them
        self._register_variables(self._specs)
        names = "\n".join(s.name for s in self._specs).encode("utf-8")
        self._signature = {
            "model": type(self).__name__,
            "n_layers": self._n,
            "variables": hashlib.sha256(names).hexdigest()[:16],
        }
        guard_exit(self.resources, type(self).__name__)

    # ------------------------------------------------------------------------------------------------
    # variables
    # ------------------------------------------------------------------------------------------------
    def _read_value(self, spec: VarSpec) -> float:
        return self._get_output(spec) if spec.kind == "output" else self._values[spec.name]

    def _output_floats(self) -> dict[str, Any] | None:
        """The model's outputs as Python floats (:meth:`WellDynamics.output_floats`), None if there is no model."""
        try:
            return self._ensure_model().output_floats()
        except PlantError:
            return None

    def _value_reader(self) -> Callable[[VarSpec], float]:
        """:meth:`_read_value` for the variables of one get call: the model's outputs are fetched once for all
        of them (the same floats), and only if the call reads an output."""
        values = self._values
        fetched: list[dict[str, Any] | None] = []

        def read(s: VarSpec) -> float:
            if s.kind != "output":
                return values[s.name]
            if not fetched:
                fetched.append(self._output_floats())
            floats = fetched[0]
            if floats is None:
                return math.nan
            v = floats[s.key]
            return v if s.index is None else v[s.index]

        return read

    def _get_output(self, s: VarSpec) -> float:
        floats = self._output_floats()
        if floats is None:
            return math.nan
        v = floats[s.key]
        return v if s.index is None else v[s.index]

    def _set_value(self, s: VarSpec, value: Any) -> None:
        try:
            v = float(value)
        except (TypeError, ValueError):
            self._reject(s.name, f"{s.name}: expected a real number, got {value!r}; value not applied")
            return
        if not math.isfinite(v):
            self._reject(s.name, f"{s.name}: expected a finite value, got {v!r}; value not applied")
            return
        fld = offset_field(s.key)
        if fld is not None:
            msg = self._check_offset(s, fld, v)
            if msg:
                self._reject(s.name, msg)
                return
        elif s.kind == "input" or s.key == "beta_act0":
            msg = _violation(s, f"{s.name}: opening", v)
            if not msg and s.name == "beta0":
                msg = ground_valve_violation(f"{s.name}: opening", v)  # 0 (closed) or >= BETA0_MIN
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
            msg = _violation(s, f"{s.name}: internal step", v)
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
        if fld is not None:
            if changed:
                self._changed.add(fld)  # an offset acts from the next doStep on, also before the first one
        elif s.kind == "parameter" and self._phase != STEPPING:
            self._model = None  # rebuilt from the new values when next needed
        elif s.tunable and changed:
            self._changed.add(s.key)  # handed to the model at the next doStep

    def _check_offset(self, s: VarSpec, fld: str, v: float) -> str:
        """Validate the offset input ``s`` (of the well field ``fld``) set to ``v``; '' if fine.

        Its own range, then the effective value P + d: while stepping with every current value (as a tunable
        parameter set to P + d would be), before that against the parameter's range only (the cross checks
        are made when the first doStep applies it, as for a parameter).
        """
        msg = _violation(s, f"{s.name}: offset", v)
        if msg:
            return f"{msg}; value not applied"
        parameter = s.name[len("d_") :]
        effective = self._values[parameter] + v
        if self._phase != STEPPING:
            msg = FIELD_BOUNDS[fld].violation(f"{s.name}: effective {parameter} + {s.name}", effective)
            return f"{msg}; value not applied" if msg else ""
        values = dict(self._values)
        values[s.name] = v
        try:
            self._params_from(values)
        except ValueError as exc:
            return f"{s.name}: effective {parameter} + {s.name} = {effective!r}: {exc}; value not applied"
        return ""

    def _check_parameter(self, s: VarSpec, v: float) -> str:
        """Validate one parameter value; '' if fine.

        Before the end of initialisation only its own range is checked: the checks that involve several
        parameters (the safety pressure above every layer's opening pressure, ...) are made at
        fmi2ExitInitializationMode, on the values as they are then, so that the order in which a host sets start
        values does not matter (``Pm = 100`` and ``b[1] = 10`` in either order). A combination that is invalid
        then is logged at fmi2Error by exitInitializationMode, and every doStep is discarded with the reason.
        In ``stepping`` (tunable parameters), each new value is checked together with all current values.
        """
        if self._phase != STEPPING:
            msg = _violation(s, f"{s.name}: {s.key}", v)
            return f"{msg}; value not applied" if msg else ""
        values = dict(self._values)
        values[s.name] = v
        try:
            self._params_from(values)
        except ValueError as exc:
            return f"{s.name}: {exc}; value not applied"
        return ""

    def _params_from(self, values: dict[str, float], offsets: bool = True) -> WellParams:
        """The well of the parameter values ``values``; with ``offsets``, each tunable parameter P shifted by its
        offset input: P + d_P, one rounding (exact when d_P = v - P and v / P lies in [1/2, 2], Sterbenz;
        otherwise v within half an ulp of v, see ``tests/test_slave.py``)."""
        d = dict(self._base)
        for s in self._specs:
            if s.kind != "parameter" or s.key in ("beta_act0", "micro_step"):
                continue
            v = values[s.name]
            if offsets and s.tunable:
                v = v + values[f"d_{s.name}"]
            if s.index is None:
                d[s.key] = v
            else:
                d[s.key] = list(d[s.key])
                d[s.key][s.index] = v
        d["beta_init"] = [values[f"beta[{i + 1}]"] for i in range(self._n)]
        d["beta0_init"] = values["beta0"]
        return WellParams(**d)

    def _vector(self, base: str) -> list[float]:
        values = self._values
        return [values[name] for name in self._vector_names[base]]

    def _ensure_model(self) -> WellDynamics:
        if self._model is None:
            # at rest on the parameters alone: an offset input, like the nozzle commands, acts in doStep only
            # (the initial outputs do not depend on it), so the offsets that are not 0 are pending
            params = self._params_from(self._values, offsets=False)
            self._model = WellDynamics(
                params,
                micro_step_s=self._values["micro_step"],
                t_start=self._t_start,
                beta_act0=self._vector("beta_act0"),
                beta0=self._values["beta0"],
            )
            values = self._values
            self._changed = {f for f, pairs in self._offsets.items() if any(values[d] != 0.0 for d, _ in pairs)}
        return self._model

    # ------------------------------------------------------------------------------------------------
    # FMI life cycle (the guards are GuardedSlave's)
    # ------------------------------------------------------------------------------------------------
    def _on_setup(self, start: float) -> None:  # noqa: ARG002 - the model is rebuilt from the new start time
        self._model = None

    def _on_exit_initialization(self) -> None:
        self._model = None
        try:
            self._ensure_model()
        except PlantError as exc:  # every doStep is discarded with this reason until it is fixed
            self.log(f"exitInitializationMode: the plant cannot be built: {exc}", Fmi2Status.error)
            return
        try:  # the offsets act from the first doStep, which discards an invalid combination with the reason
            self._params_from(self._values)
        except ValueError as exc:
            self.log(f"exitInitializationMode: the parameters shifted by the offset inputs: {exc}", Fmi2Status.error)

    def _step(self, call: str, current_time: float, step_size: float) -> bool:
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
            model.advance(current_time, step_size, self._vector("beta"), self._values["beta0"])
        except PlantError as exc:
            self.log(f"{call} rejected: {exc}", Fmi2Status.discard)
            return False
        return True

    # ------------------------------------------------------------------------------------------------
    # FMU state: the plant's part (the common part and the byte format are GuardedSlave's)
    # ------------------------------------------------------------------------------------------------
    def _extra_state_keys(self) -> tuple[str, ...]:
        return ("changed", "model")

    def _extra_state(self) -> dict[str, Any]:
        try:
            model_state = self._ensure_model().get_state()
        except PlantError:
            model_state = None
        return {"changed": sorted(self._changed), "model": copy.deepcopy(model_state)}

    def _state_value(self, name: str, v: Any) -> float:
        x = finite_number(f"values[{name!r}]", v)
        spec = next(s for s in self._specs if s.name == name)
        msg = _violation(spec, name, x)
        if msg:
            raise StateFormatError(f"values: {msg}")
        return x

    def _restore_extra(self, p: dict[str, Any], values: dict[str, Any], t_start: float) -> Callable[[], None]:
        if not isinstance(p["changed"], list) or not set(p["changed"]) <= set(TUNABLE_FIELDS):
            raise StateFormatError(f"changed must list tunable fields, got {p['changed']!r}")
        changed = set(p["changed"])
        if self._phase == STEPPING:  # this instance's fixed parameters are set: a state of another plant is refused
            for spec in self._specs:
                if spec.kind == "parameter" and not spec.tunable and values[spec.name] != self._values[spec.name]:
                    raise StateFormatError(
                        f"the state was made with {spec.name} = {values[spec.name]!r}, this plant has "
                        f"{self._values[spec.name]!r} (a fixed parameter): a state of another plant"
                    )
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

        def apply() -> None:
            self._changed, self._model = changed, model

        return apply
