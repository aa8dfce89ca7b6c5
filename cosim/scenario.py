"""Scenario files: what to simulate, validated and frozen.

A scenario is a TOML file (see the shipped ``cosim/scenarios/paper_flow_control.toml``; shipped scenarios can be
named instead of a path, :func:`find_scenario`)::

    name = "paper_flow_control"
    well = "paper_3layer"                    # a shipped well by name, or a path relative to the scenario file
    reference = "table3"                     # optional: the paper's table to print next to ours
    te_s = 1.0                               # sampling period of the controllers, s
    duration_s = 1200.0
    seed = 1                                 # of every random anomaly

    [initial]                                # plant state at t = 0
    openings = [0.0, 0.0, 0.0]               # stem positions (or "well": the well's openings, at rest)
    ground_valve = 1.0

    [[setpoints]]                            # one table per layer, in layer order
    initial = 2.0
    changes = [{ type = "step", t_s = 150.0, value = 1.0 }]
    # type "ramp": {t_s, duration_s, value};
    # type "square": {t_s, end_s, period_s, low, high, duty = 0.5, first = "high"} (a wave code)

    [[disturbances]]                         # tunable FMU parameters changed during the run
    t_s = 450.0
    parameter = "pump_H0"
    scale = 0.9                              # or value = ...
    ramp_s = 10.0                            # optional: reach it linearly over 10 s (default: at once)

    [anomalies]                              # sampling anomalies, all seeded
    jitter_s = 0.3                           # sampling instants t0 + k te + U(-jitter, +jitter)
    drop_probability = 0.05                  # a sample is lost: the controller holds the last measurement
    outages = [{ t_s = 600.0, duration_s = 20.0 }]   # bursts of lost samples
    burst_probability = 0.0                  # a random outage starts at a sample ...
    burst_length = 5                         # ... and lasts this many samples
    delay_samples = 0                        # measurements reach the controller this many samples late
    noise_std = 0.0                          # m^3/h (a number or one per layer)
    quantization = 0.0                       # m^3/h, 0 = none

    [mismatch]                               # plant = design model x factor, per layer
    gain = [1.0, 1.0, 1.0]                   # nozzle throttling coefficient C (bore area)
    injectivity = [1.0, 1.0, 1.0]            # water absorption index (k / factor)
    delay = [1.0, 1.0, 1.0]                  # valve dead time tau_c
    dynamics = [1.0, 1.0, 1.0]               # actuator time scale (slower by the factor)

    [controllers]
    run = ["pid", "mpc", "cascade", "fusion"]  # which controllers `waterflood run --controller all` runs
    [controllers.pid]   /  [controllers.mpc]  /  [controllers.cascade]  /  [controllers.fusion]
    # settings of controllers.pid.PIDSettings etc.; fusion.weights may be "optimal"

    [outputs]
    dir = "results/paper_flow_control"       # relative to the current directory
    csv = true
    parquet = true
    plots = true

Every table rejects unknown keys (listing them); every value is checked and errors name the field.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.exceptions import ControllerSettingsError
from controllers.factory import CONTROLLER_KINDS, ControllerConfig
from controllers.paper import REFERENCE_TABLES
from fmu_plant.exceptions import WellParameterError
from fmu_plant.hydraulics import flow_at_pressure
from fmu_plant.params import WellParams, find_well, load_well
from fmu_plant.variables import variable_table

from .exceptions import ScenarioError

__all__ = [
    "Anomalies",
    "Disturbance",
    "Mismatch",
    "Outage",
    "Ramp",
    "Scenario",
    "SetpointSchedule",
    "Square",
    "Step",
    "find_scenario",
    "load_scenario",
    "scenario_from_dict",
    "shipped_scenarios",
]


# ---------------------------------------------------------------------------------------------------
# small validation helpers
# ---------------------------------------------------------------------------------------------------
def _table(data: Any, where: str, keys: set[str], required: set[str] = frozenset()) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{where} must be a table, got {data!r}")
    unknown = sorted(set(data) - keys)
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {unknown}; expected {sorted(keys)}")
    missing = sorted(set(required) - set(data))
    if missing:
        raise ScenarioError(f"{where}: missing key(s) {missing}")
    return data


def _num(where: str, v: Any, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ScenarioError(f"{where} must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise ScenarioError(f"{where} must be finite, got {v!r}")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise ScenarioError(f"{where} must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and x > hi:
        raise ScenarioError(f"{where} must be <= {hi:g}, got {v!r}")
    return x


def _int(where: str, v: Any, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ScenarioError(f"{where} must be an integer >= {lo}, got {v!r}")
    return int(v)


def _per_layer(where: str, v: Any, n: int, lo: float | None = None, lo_open: bool = False) -> tuple[float, ...]:
    if isinstance(v, list | tuple):
        if len(v) != n:
            raise ScenarioError(f"{where} must have {n} values (one per layer), got {len(v)}")
        return tuple(_num(f"{where}[{i + 1}]", x, lo, lo_open=lo_open) for i, x in enumerate(v))
    x = _num(where, v, lo, lo_open=lo_open)
    return (x,) * n


# ---------------------------------------------------------------------------------------------------
# set-point schedules
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Step:
    """Jump to ``value`` at ``t_s``."""

    t_s: float
    value: float

    def value_at(self, t: float, before: float) -> float:
        return self.value


@dataclass(frozen=True)
class Ramp:
    """Linear change from the value at ``t_s`` to ``value`` over ``duration_s``."""

    t_s: float
    duration_s: float
    value: float

    def value_at(self, t: float, before: float) -> float:
        return before + (self.value - before) * min(1.0, (t - self.t_s) / self.duration_s)


@dataclass(frozen=True)
class Square:
    """Square wave between ``high`` and ``low`` from ``t_s`` to ``end_s`` (a wave code), then back to the value
    before it. Each period starts with ``first`` ("high" or "low") for ``duty`` of the period."""

    t_s: float
    end_s: float
    period_s: float
    low: float
    high: float
    duty: float = 0.5
    first: str = "high"

    def value_at(self, t: float, before: float) -> float:
        if t >= self.end_s:
            return before
        a, b = (self.high, self.low) if self.first == "high" else (self.low, self.high)
        return a if math.fmod(t - self.t_s, self.period_s) < self.duty * self.period_s else b


_CHANGE_KEYS = {
    "step": ({"type", "t_s", "value"}, Step),
    "ramp": ({"type", "t_s", "duration_s", "value"}, Ramp),
    "square": ({"type", "t_s", "end_s", "period_s", "low", "high", "duty", "first"}, Square),
}


@dataclass(frozen=True)
class SetpointSchedule:
    """Set-point of one layer: an initial value and changes in time order, m^3/h."""

    initial: float
    changes: tuple[Step | Ramp | Square, ...] = ()

    def value(self, t: float, _upto: int | None = None) -> float:
        """The set-point at time ``t`` (of the first ``_upto`` changes only, for internal use)."""
        v = self.initial
        for j, ch in enumerate(self.changes[:_upto]):
            if t < ch.t_s:
                break
            # a ramp starts from the value at its own start; a square wave returns to what is under it
            v = ch.value_at(t, self.value(ch.t_s, j) if isinstance(ch, Ramp) else v)
        return v


def _schedule(data: Any, where: str) -> SetpointSchedule:
    d = _table(data, where, {"initial", "changes"}, {"initial"})
    initial = _num(f"{where}.initial", d["initial"], 0.0)
    raw = d.get("changes", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}.changes must be a list of tables, got {raw!r}")
    changes = []
    t_last = -math.inf
    for j, ch in enumerate(raw):
        w = f"{where}.changes[{j + 1}]"
        if not isinstance(ch, Mapping) or "type" not in ch:
            raise ScenarioError(f"{w} must be a table with a 'type', got {ch!r}")
        if not isinstance(ch["type"], str) or ch["type"] not in _CHANGE_KEYS:
            raise ScenarioError(f"{w}: unknown type {ch['type']!r}; expected one of {sorted(_CHANGE_KEYS)}")
        keys, cls = _CHANGE_KEYS[ch["type"]]
        _table(ch, w, keys, keys - {"duty", "first"})
        args: dict[str, Any] = {k: _num(f"{w}.{k}", ch[k], 0.0) for k in keys - {"type", "first"} if k in ch}
        if "first" in ch:
            if ch["first"] not in ("high", "low"):
                raise ScenarioError(f"{w}.first must be 'high' or 'low', got {ch['first']!r}")
            args["first"] = ch["first"]
        if cls is Ramp and args["duration_s"] <= 0:
            raise ScenarioError(f"{w}.duration_s must be > 0, got {ch['duration_s']!r}")
        if cls is Square:
            if args["period_s"] <= 0:
                raise ScenarioError(f"{w}.period_s must be > 0, got {ch['period_s']!r}")
            if args["end_s"] <= args["t_s"]:
                raise ScenarioError(f"{w}.end_s must be after t_s ({args['t_s']:g}), got {ch['end_s']!r}")
            if not 0 < args.get("duty", 0.5) < 1:
                raise ScenarioError(f"{w}.duty must be in (0, 1), got {ch['duty']!r}")
            if not args["low"] < args["high"]:
                raise ScenarioError(f"{w}: low must be below high, got low = {ch['low']!r}, high = {ch['high']!r}")
        if args["t_s"] < t_last:
            raise ScenarioError(f"{w}.t_s must not be before the previous change ({t_last:g} s), got {ch['t_s']!r}")
        t_last = args["t_s"]
        changes.append(cls(**args))
    return SetpointSchedule(initial=initial, changes=tuple(changes))


# ---------------------------------------------------------------------------------------------------
# disturbances, anomalies, mismatch
# ---------------------------------------------------------------------------------------------------
def tunable_parameter_names(n_layers: int) -> list[str]:
    """FMU names of the tunable parameters (what a disturbance may change)."""
    return [s.name for s in variable_table(n_layers) if s.tunable]


@dataclass(frozen=True)
class Disturbance:
    """From ``t_s`` move the tunable FMU parameter ``parameter`` to ``value`` (or to ``scale`` times its value
    at ``t_s``), at once or linearly over ``ramp_s`` seconds."""

    t_s: float
    parameter: str
    value: float | None = None
    scale: float | None = None
    ramp_s: float = 0.0

    def target(self, start: float) -> float:
        """Final value for a parameter that was ``start`` at ``t_s``."""
        return self.value if self.value is not None else start * float(self.scale)

    def value_at(self, t: float, start: float) -> float:
        """The parameter at time ``t >= t_s``."""
        end = self.target(start)
        if self.ramp_s <= 0 or t >= self.t_s + self.ramp_s:
            return end
        return start + (end - start) * (t - self.t_s) / self.ramp_s


@dataclass(frozen=True)
class Outage:
    """All samples in ``[t_s, t_s + duration_s)`` are lost."""

    t_s: float
    duration_s: float


@dataclass(frozen=True)
class Anomalies:
    """Sampling anomalies (the paper's 'poor sampling', Fig. 13). All zero: clean sampling."""

    jitter_s: float = 0.0
    """Sampling instants are t0 + k te + U(-jitter, +jitter) (variable communication steps), s (< te/2)."""
    drop_probability: float = 0.0
    """Probability that a sample is lost; the controller then gets the last measurement it received."""
    outages: tuple[Outage, ...] = ()
    """Fixed bursts of lost samples."""
    burst_probability: float = 0.0
    """Probability, per sample, that a random outage of ``burst_length`` samples starts."""
    burst_length: int = 5
    """Length of a random outage, samples."""
    delay_samples: int = 0
    """Measurement delay: the controller gets the flows of this many samples ago."""
    noise_std: tuple[float, ...] = ()
    """Standard deviation of Gaussian sensor noise per layer, m^3/h (empty: none)."""
    quantization: float = 0.0
    """Sensor resolution, m^3/h (0: none)."""

    @property
    def any(self) -> bool:
        return bool(
            self.jitter_s
            or self.drop_probability
            or self.outages
            or self.burst_probability
            or self.delay_samples
            or any(self.noise_std)
            or self.quantization
        )


@dataclass(frozen=True)
class Mismatch:
    """Plant parameters as factors of the design model's, per layer (all 1: no mismatch)."""

    gain: tuple[float, ...]
    """Factor on the nozzle throttling coefficient C (on the bore area)."""
    injectivity: tuple[float, ...]
    """Factor on the water absorption index (the layer resistance k is divided by it)."""
    delay: tuple[float, ...]
    """Factor on the valve dead time tau_c."""
    dynamics: tuple[float, ...]
    """Factor on the actuator time scale: m times f^2, mu times f (natural frequency divided by f)."""

    @property
    def any(self) -> bool:
        return any(x != 1.0 for f in dataclasses.fields(self) for x in getattr(self, f.name))

    def apply(self, well: WellParams) -> WellParams:
        """The plant's parameters: the design well with the factors applied."""
        return well.replace(
            nozzle_bore_m=tuple(d * math.sqrt(g) for d, g in zip(well.nozzle_bore_m, self.gain, strict=True)),
            k_MPa_per_m3h=tuple(k / f for k, f in zip(well.k_MPa_per_m3h, self.injectivity, strict=True)),
            tau_c_s=tuple(t * f for t, f in zip(well.tau_c_s, self.delay, strict=True)),
            act_m_s2=tuple(m * f * f for m, f in zip(well.act_m_s2, self.dynamics, strict=True)),
            act_mu_s=tuple(mu * f for mu, f in zip(well.act_mu_s, self.dynamics, strict=True)),
        )


def _check_disturbed_plant(plant: WellParams, disturbances: list[Disturbance], source: str) -> None:
    """Apply the disturbances in time order to the plant's parameters: every intermediate plant must be valid."""
    fields = {s.name: (s.key, s.index) for s in variable_table(plant.n_layers) if s.kind == "parameter"}
    current = plant
    for j, d in enumerate(disturbances):
        key, index = fields[d.parameter]
        old = getattr(current, key)
        start = float(old if index is None else old[index])
        new = d.target(start)
        value = new if index is None else tuple(new if i == index else x for i, x in enumerate(old))
        try:
            current = current.replace(**{key: value})
        except WellParameterError as exc:
            raise ScenarioError(
                f"{source}: disturbances[{j + 1}] ({d.parameter} -> {new:g} at {d.t_s:g} s) gives an invalid "
                f"plant: {exc}"
            ) from None


# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Outputs:
    dir: str
    csv: bool = True
    parquet: bool = True
    plots: bool = True


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module docstring for the file format)."""

    name: str
    source: str
    well_file: str
    well: WellParams
    """The design well (what the controllers are designed on)."""
    plant: WellParams
    """The plant's parameters (the design well with the mismatch applied)."""
    te_s: float
    duration_s: float
    seed: int
    controllers: tuple[str, ...]
    initial_openings: tuple[float, ...]
    ground_valve: float
    setpoints: tuple[SetpointSchedule, ...]
    disturbances: tuple[Disturbance, ...]
    anomalies: Anomalies
    mismatch: Mismatch
    controller_config: ControllerConfig
    fusion_weights: str
    """"fixed" (the configured weights) or "optimal" (computed on the design model before the run)."""
    outputs: Outputs
    description: str = ""
    reference: str | None = None
    """Name of the paper's table the results are compared with (a key of
    :data:`controllers.paper.REFERENCE_TABLES`), or None."""
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    """The parsed TOML, kept for the results' metadata."""

    def __post_init__(self) -> None:
        # invariants that a ``replace`` could break (the parser checks them with file positions)
        if not (self.te_s > 0 and math.isfinite(self.te_s)):
            raise ScenarioError(f"{self.source}: te_s must be > 0, got {self.te_s!r}")
        if (
            not self.duration_s >= self.te_s
            or abs(self.duration_s / self.te_s - round(self.duration_s / self.te_s)) > 1e-9
        ):
            raise ScenarioError(
                f"{self.source}: duration_s must be a whole number (>= 1) of samples of te_s = {self.te_s:g} s, "
                f"got {self.duration_s!r}"
            )
        if self.anomalies.jitter_s >= self.te_s / 2:
            raise ScenarioError(
                f"{self.source}: anomalies.jitter_s must be below te_s / 2 = {self.te_s / 2:g} s, "
                f"got {self.anomalies.jitter_s:g}"
            )
        if self.plant.n_layers != self.well.n_layers or len(self.setpoints) != self.well.n_layers:
            raise ScenarioError(f"{self.source}: plant, well and set-points must have the same number of layers")

    @property
    def n_layers(self) -> int:
        return self.well.n_layers

    @property
    def n_steps(self) -> int:
        """Number of control samples."""
        return round(self.duration_s / self.te_s)

    def setpoints_at(self, t: float) -> np.ndarray:
        """Set-points of every layer at time ``t``, m^3/h."""
        return np.array([s.value(t) for s in self.setpoints])

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (e.g. a shorter duration for a test)."""
        return dataclasses.replace(self, **changes)


_TOP = {
    "name", "description", "well", "reference", "te_s", "duration_s", "seed", "controllers", "initial",
    "setpoints", "disturbances", "anomalies", "mismatch", "outputs",
}  # fmt: skip


def scenario_from_dict(data: Mapping[str, Any], source: str = "scenario", base_dir: Path | None = None) -> Scenario:
    """Validate a parsed scenario; ``base_dir`` resolves the relative well path."""
    top = _table(data, source, _TOP, {"well", "te_s", "duration_s", "setpoints"})
    base_dir = base_dir or Path(".")
    well_file = top["well"]
    if not isinstance(well_file, str):
        raise ScenarioError(f"{source}: well must be a path string, got {well_file!r}")
    try:
        well_path = find_well(well_file, base_dir)
        well = load_well(well_path)
    except WellParameterError as exc:
        raise ScenarioError(f"{source}: well: {exc}") from None
    reference = top.get("reference")
    if reference is not None and (not isinstance(reference, str) or reference not in REFERENCE_TABLES):
        raise ScenarioError(
            f"{source}: reference must be one of {sorted(REFERENCE_TABLES)} (a table of the paper), got {reference!r}"
        )
    n = well.n_layers
    te = _num(f"{source}: te_s", top["te_s"], 0.0, lo_open=True)
    duration = _num(f"{source}: duration_s", top["duration_s"], 0.0, lo_open=True)
    if duration < te:
        raise ScenarioError(f"{source}: duration_s must be at least te_s ({te:g} s), got {duration:g}")
    if abs(duration / te - round(duration / te)) > 1e-9:
        raise ScenarioError(
            f"{source}: duration_s must be a whole number of samples of te_s = {te:g} s, got {duration:g}"
        )
    seed = _int(f"{source}: seed", top.get("seed", 0))
    # controllers: which to run, and their settings
    ctrl = dict(
        _table(top.get("controllers", {}), f"{source}: controllers", {"run", "pid", "mpc", "cascade", "fusion"})
    )
    kinds = ctrl.pop("run", list(CONTROLLER_KINDS))
    if (
        not isinstance(kinds, list)
        or not kinds
        or len(set(map(str, kinds))) != len(kinds)
        or any(k not in CONTROLLER_KINDS for k in kinds)
    ):
        raise ScenarioError(
            f"{source}: controllers.run must be a non-empty list of distinct kinds from {list(CONTROLLER_KINDS)}, "
            f"got {kinds!r}"
        )
    for key, table in ctrl.items():
        if not isinstance(table, Mapping):
            raise ScenarioError(f"{source}: controllers.{key} must be a table of settings, got {table!r}")
    fusion_mode = "fixed"
    st = {k: dict(v) if isinstance(v, Mapping) else v for k, v in ctrl.items()}
    if isinstance(st.get("mpc"), dict) and st["mpc"].get("total_flow_min") == "Pm":
        # the safety pressure as a lower limit of the whole-well flow (through the wellhead curve)
        gv = (
            top.get("initial", {}).get("ground_valve", well.beta0_init)
            if isinstance(top.get("initial"), Mapping)
            else None
        )
        try:
            st["mpc"]["total_flow_min"] = flow_at_pressure(well, well.Pm_MPa, gv)
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f'{source}: controllers.mpc.total_flow_min = "Pm": {exc}') from None
    if isinstance(st.get("fusion"), dict) and st["fusion"].get("weights") == "optimal":
        fusion_mode = "optimal"
        st["fusion"] = {k: v for k, v in st["fusion"].items() if k != "weights"}
    try:
        cfg = ControllerConfig.from_dict(st, where=f"{source}: controllers")
    except ControllerSettingsError as exc:
        raise ScenarioError(str(exc)) from None
    # initial state
    init = _table(top.get("initial", {}), f"{source}: initial", {"openings", "ground_valve"})
    op = init.get("openings", "well")
    if isinstance(op, str) and op != "well":
        raise ScenarioError(f'{source}: initial.openings must be "well" or {n} openings, got {op!r}')
    openings = well.beta_init if op == "well" else _per_layer(f"{source}: initial.openings", op, n, 0.0)
    if any(x > 1 for x in openings):
        raise ScenarioError(f"{source}: initial.openings must be in [0, 1], got {list(openings)}")
    gv = _num(f"{source}: initial.ground_valve", init.get("ground_valve", well.beta0_init), 0.0, 1.0)
    # set-points
    sp = top["setpoints"]
    if not isinstance(sp, list) or len(sp) != n:
        got = len(sp) if isinstance(sp, list) else sp
        raise ScenarioError(f"{source}: setpoints must be {n} [[setpoints]] tables (one per layer), got {got!r}")
    setpoints = tuple(_schedule(s, f"{source}: setpoints[{i + 1}]") for i, s in enumerate(sp))
    # disturbances
    names = tunable_parameter_names(n)
    dist = []
    raw_d = top.get("disturbances", [])
    if not isinstance(raw_d, list):
        raise ScenarioError(f"{source}: disturbances must be a list of tables, got {raw_d!r}")
    for j, d in enumerate(raw_d):
        w = f"{source}: disturbances[{j + 1}]"
        dd = _table(d, w, {"t_s", "parameter", "value", "scale", "ramp_s"}, {"t_s", "parameter"})
        if dd["parameter"] not in names:
            raise ScenarioError(f"{w}.parameter must be a tunable FMU parameter {names}, got {dd['parameter']!r}")
        if ("value" in dd) == ("scale" in dd):
            raise ScenarioError(f"{w}: give exactly one of 'value' and 'scale'")
        dist.append(
            Disturbance(
                t_s=_num(f"{w}.t_s", dd["t_s"], 0.0),
                parameter=dd["parameter"],
                value=_num(f"{w}.value", dd["value"]) if "value" in dd else None,
                scale=_num(f"{w}.scale", dd["scale"], 0.0, lo_open=True) if "scale" in dd else None,
                ramp_s=_num(f"{w}.ramp_s", dd.get("ramp_s", 0.0), 0.0),
            )
        )
    dist.sort(key=lambda d: d.t_s)
    for d in dist:
        if d.t_s >= duration:
            raise ScenarioError(
                f"{source}: disturbance at t_s = {d.t_s:g} s on {d.parameter} is not inside the run "
                f"(duration {duration:g} s)"
            )
    # anomalies
    an = _table(
        top.get("anomalies", {}),
        f"{source}: anomalies",
        {
            "jitter_s",
            "drop_probability",
            "outages",
            "burst_probability",
            "burst_length",
            "delay_samples",
            "noise_std",
            "quantization",
        },
    )
    w = f"{source}: anomalies"
    jitter = _num(f"{w}.jitter_s", an.get("jitter_s", 0.0), 0.0)
    if jitter >= te / 2:
        raise ScenarioError(
            f"{w}.jitter_s must be below te_s / 2 = {te / 2:g} s (samples must stay in order), got {jitter:g}"
        )
    outages = []
    raw_out = an.get("outages", [])
    if not isinstance(raw_out, list):
        raise ScenarioError(f"{w}.outages must be a list of {{t_s, duration_s}} tables, got {raw_out!r}")
    for j, o in enumerate(raw_out):
        oo = _table(o, f"{w}.outages[{j + 1}]", {"t_s", "duration_s"}, {"t_s", "duration_s"})
        outages.append(
            Outage(
                _num(f"{w}.outages[{j + 1}].t_s", oo["t_s"], 0.0),
                _num(f"{w}.outages[{j + 1}].duration_s", oo["duration_s"], 0.0, lo_open=True),
            )
        )
    noise = an.get("noise_std", 0.0)
    anomalies = Anomalies(
        jitter_s=jitter,
        drop_probability=_num(f"{w}.drop_probability", an.get("drop_probability", 0.0), 0.0, 1.0),
        outages=tuple(outages),
        burst_probability=_num(f"{w}.burst_probability", an.get("burst_probability", 0.0), 0.0, 1.0),
        burst_length=_int(f"{w}.burst_length", an.get("burst_length", 5), 1),
        delay_samples=_int(f"{w}.delay_samples", an.get("delay_samples", 0), 0),
        noise_std=_per_layer(f"{w}.noise_std", noise, n, 0.0),
        quantization=_num(f"{w}.quantization", an.get("quantization", 0.0), 0.0),
    )
    # mismatch
    mm = _table(top.get("mismatch", {}), f"{source}: mismatch", {"gain", "injectivity", "delay", "dynamics"})
    mismatch = Mismatch(
        **{
            k: _per_layer(f"{source}: mismatch.{k}", mm.get(k, 1.0), n, 0.0, lo_open=True)
            for k in ("gain", "injectivity", "delay", "dynamics")
        }
    )
    try:
        plant = mismatch.apply(well)
    except WellParameterError as exc:
        raise ScenarioError(f"{source}: mismatch gives an invalid plant: {exc}") from None
    _check_disturbed_plant(plant, dist, source)
    # outputs
    name = top.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: name must be a non-empty string, got {name!r}")
    out = _table(top.get("outputs", {}), f"{source}: outputs", {"dir", "csv", "parquet", "plots"})
    if "dir" in out and (not isinstance(out["dir"], str) or not out["dir"]):
        raise ScenarioError(f"{source}: outputs.dir must be a folder path (a string), got {out['dir']!r}")
    if not isinstance(top.get("description", ""), str):
        raise ScenarioError(f"{source}: description must be a string, got {top['description']!r}")
    for k in ("csv", "parquet", "plots"):
        if k in out and not isinstance(out[k], bool):
            raise ScenarioError(f"{source}: outputs.{k} must be true or false, got {out[k]!r}")
    outputs = Outputs(
        dir=str(out.get("dir", f"results/{name}")),
        csv=out.get("csv", True),
        parquet=out.get("parquet", True),
        plots=out.get("plots", True),
    )
    return Scenario(
        name=name,
        source=source,
        well_file=str(well_path),
        well=well,
        plant=plant,
        te_s=te,
        duration_s=duration,
        seed=seed,
        controllers=tuple(kinds),
        initial_openings=tuple(openings),
        ground_valve=gv,
        setpoints=setpoints,
        disturbances=tuple(dist),
        anomalies=anomalies,
        mismatch=mismatch,
        controller_config=cfg,
        fusion_weights=fusion_mode,
        outputs=outputs,
        description=str(top.get("description", "")),
        reference=reference,
        raw=data,
    )


def _scenarios_dir() -> Path:
    return Path(str(importlib.resources.files("cosim") / "scenarios"))


def shipped_scenarios() -> dict[str, Path]:
    """The scenarios shipped with the package: ``{name: path}``, sorted by name."""
    d = _scenarios_dir()
    return {p.stem: p for p in sorted(d.glob("*.toml"))} if d.is_dir() else {}


def find_scenario(name_or_path: str | os.PathLike) -> Path:
    """The file of a scenario given by path or by the name of a shipped scenario (a path that exists wins).

    Raises
    ------
    ScenarioError
        Neither an existing file nor a shipped scenario's name (the message lists the shipped names).
    """
    path = Path(name_or_path)
    if path.exists():  # a folder or unreadable file is reported when it is read
        return path
    shipped = shipped_scenarios()
    if path.suffix == "" and path.name == str(name_or_path) and path.name in shipped:
        return shipped[path.name]
    raise ScenarioError(
        f"cannot read scenario file {path}: No such file or directory, and {str(name_or_path)!r} is not a "
        f"shipped scenario (shipped: {', '.join(shipped) or 'none'}; `waterflood scenarios` lists them)"
    )


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario TOML file, given by path or by the name of a shipped scenario.

    Raises
    ------
    ScenarioError
        Missing file, invalid TOML, unknown keys (listed) or invalid values (field, expected, got).
    """
    path = find_scenario(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return scenario_from_dict(data, source=str(path), base_dir=path.parent)
