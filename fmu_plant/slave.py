"""FMI 2.0 co-simulation slave of the layered injection well: a thin mapping onto :class:`WellDynamics`.

Inside the built FMU this file is the pythonfmu slave module and the plain-Python physics ships next to it
as the private package ``_waterflood_plant`` (numpy and scipy are the only requirements at run time).

Error handling: pythonfmu turns any exception that escapes a callback into fmi2Fatal, after which a host
may not call the FMU again. So no callback raises. An invalid value (NaN, opening outside [0, 1], a fixed
parameter set after initialisation, an invalid parameter combination) is logged with the variable's name at
fmi2Error level, is *not* applied, and every following ``fmi2DoStep`` returns fmi2Discard (with the message
logged again) until a valid value is set for that variable. A bad step request (non-positive or non-finite
step, a communication point that does not continue the previous step) returns fmi2Discard and leaves the
state untouched.
"""

from __future__ import annotations

import copy
import json
import math
import os
from typing import Any

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

try:  # inside the FMU: the private copy of the physics shipped in resources/
    from _waterflood_plant._version import __version__
    from _waterflood_plant.dynamics import WellDynamics
    from _waterflood_plant.exceptions import PlantError
    from _waterflood_plant.params import WellParams
    from _waterflood_plant.variables import VarSpec, parameter_values, variable_table
except ImportError:  # in the project
    from fmu_plant._version import __version__
    from fmu_plant.dynamics import WellDynamics
    from fmu_plant.exceptions import PlantError
    from fmu_plant.params import WellParams
    from fmu_plant.variables import VarSpec, parameter_values, variable_table

__all__ = ["DEFAULTS_FILE", "LayeredInjectionWell"]

#: Name of the JSON file in the FMU resources holding the default well and settings.
DEFAULTS_FILE = "well_defaults.json"


def _read_defaults(resources: str | None) -> dict[str, Any]:
    if resources:
        path = os.path.join(resources, DEFAULTS_FILE)
        if os.path.isfile(path):
            with open(path, encoding="utf-8") as f:
                return json.load(f)
    # in the project (slave used directly, e.g. by tests): the shipped default well
    from fmu_plant.params import load_well

    params = load_well()
    return {"params": params.to_dict(), "micro_step": 0.1}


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
        # current values of inputs and parameters, by FMI name
        self._values = parameter_values(params, params.beta_init, defaults.get("micro_step", 0.1))
        for s in self._specs:
            if s.kind == "input":
                self._values[s.name] = float(params.beta_init[s.index] if s.key == "beta" else params.beta0_init)
        self._base = params.to_dict()  # name / description / beta_init for rebuilding WellParams
        self._pending: dict[str, str] = {}  # variable name -> why its last value was rejected
        self._model: WellDynamics | None = None
        self._initialized = False
        self._t_start = 0.0
        self._changed: set[str] = set()  # tunable fields set since the model last saw them
        for s in self._specs:
            self._register(s)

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

    def _get_output(self, s: VarSpec) -> float:
        try:
            model = self._ensure_model()
        except PlantError:
            return math.nan
        return model.output_value(s.key, s.index)

    def _reject(self, name: str, msg: str) -> None:
        self._pending[name] = msg
        self.log(msg, Fmi2Status.error)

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
            if not 0.0 <= v <= 1.0:
                self._reject(s.name, f"{s.name}: opening must be in [0, 1], got {v!r}; value not applied")
                return
        if s.kind == "parameter" and self._initialized and not s.tunable and v != self._values[s.name]:
            self._reject(
                s.name,
                f"{s.name}: fixed parameter cannot change after initialisation "
                f"(is {self._values[s.name]!r}, got {v!r}); value not applied",
            )
            return
        if s.kind == "parameter" and s.key not in ("beta_act0", "micro_step"):
            msg = self._check_parameter(s, v)
            if msg:
                self._reject(s.name, msg)
                return
        if s.key == "micro_step" and not v > 0.0:
            self._reject(s.name, f"{s.name}: must be > 0 s, got {v!r}; value not applied")
            return
        changed = v != self._values[s.name]
        self._values[s.name] = v
        self._pending.pop(s.name, None)
        if s.kind == "parameter" and not self._initialized:
            self._model = None  # rebuilt from the new values when next needed
        elif s.tunable and changed:
            self._changed.add(s.key)  # handed to the model at the next doStep

    def _check_parameter(self, s: VarSpec, v: float) -> str:
        """Validate one parameter value in the context of all current values ('' if fine)."""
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
    # FMI life cycle
    # ------------------------------------------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time: float | None = None, tolerance: float | None = None):
        if math.isfinite(start_time):
            self._t_start = float(start_time)
            self._model = None
        else:
            self._reject("startTime", f"setupExperiment: start time must be finite, got {start_time!r}")

    def exit_initialization_mode(self):
        self._model = None
        try:
            self._ensure_model()
        except PlantError as exc:
            self._reject("parameters", f"exitInitializationMode: invalid parameters: {exc}")
        except Exception as exc:  # never let an exception reach pythonfmu (it would be fmi2Fatal)
            self._reject("parameters", f"exitInitializationMode: internal error: {exc!r}")
        self._initialized = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            if self._pending:
                for msg in self._pending.values():
                    self.log(f"doStep rejected: {msg}", Fmi2Status.discard)
                return False
            model = self._ensure_model()
            if self._changed:
                new = self._params_from(self._values)
                model.set_parameters(**{k: getattr(new, k) for k in self._changed})
                self._changed.clear()
            model.step(current_time, step_size, self._vector("beta"), self._values["beta0"])
            return True
        except PlantError as exc:
            self.log(f"doStep(t={current_time!r}, h={step_size!r}) rejected: {exc}", Fmi2Status.discard)
            return False
        except Exception as exc:  # never let an exception reach pythonfmu (it would be fmi2Fatal)
            self.log(f"doStep(t={current_time!r}, h={step_size!r}): internal error {exc!r}", Fmi2Status.error)
            return False

    # ------------------------------------------------------------------------------------------------
    # FMU state
    # ------------------------------------------------------------------------------------------------
    def _get_fmu_state(self) -> dict[str, Any]:
        try:
            model = self._ensure_model()
            model_state = model.get_state()
        except PlantError:
            model_state = None
        return {
            "values": dict(self._values),
            "pending": dict(self._pending),
            "initialized": self._initialized,
            "t_start": self._t_start,
            "changed": sorted(self._changed),
            "model": copy.deepcopy(model_state),
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        try:
            values = {str(k): float(v) for k, v in state["values"].items()}
            if set(values) != set(self._values):
                raise ValueError("state variables do not match this FMU")
            model = None
            if state["model"] is not None:
                model = WellDynamics(self._params_from(values), micro_step_s=values["micro_step"])
                model.set_state(copy.deepcopy(state["model"]))
            self._values = values
            self._pending = {str(k): str(v) for k, v in state["pending"].items()}
            self._initialized = bool(state["initialized"])
            self._t_start = float(state["t_start"])
            self._changed = {str(k) for k in state["changed"]}
            self._model = model
        except Exception as exc:  # a bad state must not become fmi2Fatal; refuse it and discard steps
            self._reject("FMUstate", f"setFMUstate: invalid state, not restored: {exc!r}")
