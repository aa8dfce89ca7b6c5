"""Scenario files: what to simulate, validated and frozen.

A scenario is a TOML file (see the shipped ``cosim/scenarios/paper_flow_control.toml``; shipped scenarios can be
named instead of a path, :func:`find_scenario`). The well fixes the number of layers N (1 or more); every
per-layer value below is one number (for every layer) or a list of N numbers::

    name = "paper_flow_control"              # default: the file's name without .toml
    description = "..."                      # optional
    well = "paper_3layer"                    # a shipped well by name, or a path relative to the scenario file
    reference = "table3"                     # optional: the paper's table to print next to ours
    te_s = 1.0                               # sampling period of the controllers, s (> 0)
    duration_s = 1200.0                      # a whole number of te_s
    seed = 1                                 # of every random anomaly (integer >= 0, default 0)
    io_delay_samples = 0                     # samples between the controller's command and the plant (default 0)

    [initial]                                # plant state at t = 0
    openings = [0.0, 0.0, 0.0]               # stem positions in [0, 1], per layer (default "well": the well's own)
    ground_valve = 1.0                       # in [0, 1] (default: the well's)

    [[setpoints]]                            # N tables, one per layer, in layer order; flows in m^3/h (>= 0)
    initial = 2.0
    changes = [{ type = "step", t_s = 150.0, value = 1.0 }]   # in time order
    # type "ramp": {t_s, duration_s, value};
    # type "square": {t_s, end_s, period_s, low, high, duty = 0.5, first = "high"} (a wave code)

    [[disturbances]]                         # tunable FMU parameters changed during the run (inside it)
    t_s = 450.0
    parameter = "pump_H0"                    # k[i], b[i], C0_max, pump_H0, pump_a, pump_Q_bep, pump_eta_max, p_supply
    scale = 0.9                              # or value = ... (exactly one of the two)
    ramp_s = 10.0                            # optional: reach it linearly over 10 s (default: at once)

    [anomalies]                              # sampling anomalies, all seeded
    jitter_s = 0.3                           # sampling instants t0 + k te + U(-jitter, +jitter), below te_s / 2
    drop_probability = 0.05                  # a sample is lost: the controller holds the last measurement
    outages = [{ t_s = 600.0, duration_s = 20.0 }]   # bursts of lost samples
    burst_probability = 0.0                  # a random outage starts at a sample ...
    burst_length = 5                         # ... and lasts this many samples
    delay_samples = 0                        # measurements reach the controller this many samples late
    noise_std = 0.0                          # m^3/h, per layer
    quantization = 0.0                       # m^3/h, 0 = none

    [mismatch]                               # plant = design model x factor (> 0), per layer (default 1)
    gain = [1.0, 1.0, 1.0]                   # nozzle throttling coefficient C (bore area)
    injectivity = [1.0, 1.0, 1.0]            # water absorption index (k / factor)
    delay = [1.0, 1.0, 1.0]                  # valve dead time tau_c
    dynamics = [1.0, 1.0, 1.0]               # actuator time scale (slower by the factor)

    [controllers]
    run = ["pid", "mpc", "cascade", "fusion"]  # which controllers `waterflood run --controller all` runs
    [controllers.pid]   /  [controllers.mpc]  /  [controllers.cascade]  /  [controllers.fusion]
    # settings of controllers.pid.PIDSettings etc. A per-loop setting is one number or N numbers; left out,
    # loop j takes the paper's value of loop (j - 1) mod 3 + 1 (the paper's 3 loops repeated, as
    # fmu_plant.params.well_for_layers repeats its 3 layers; controllers.factory.ControllerConfig.from_dict).
    # fusion.weights may be "optimal" (Sec. 3.3, computed on the design model before the run);
    # mpc.total_flow_min may be "Pm": the whole-well flow at the well's safety pressure (cosim.design).

    [outputs]
    dir = "results/paper_flow_control"       # relative to the current directory (default results/<name>)
    csv = true
    parquet = true
    plots = true

``io_delay_samples`` says when a command reaches the plant. 0 (the default, the master's own coupling): the
opening computed from the flows at t_k is applied over [t_k, t_k+1). 1: it is applied one sample later, over
[t_k+1, t_k+2) (the scenario's initial openings over the first sample), which is how a fixed-step FMI master
couples a controller FMU and a plant FMU (libcosim, fmpy's SSP master and Ecos, checked in the tests; OMSimulator's
default master and most tools, by their documentation): both step from t_k with the values exchanged at t_k, so a
command computed in the step from t_k reaches the plant at t_k+1. Larger values model a longer transport delay
of the command. Either way the controller is told its own command (what it will see applied), as a controller FMU
in such a master is.

Every table rejects unknown keys (listing them); every value is checked and errors name the file and the field.
The parser (:func:`scenario_from_dict`) reads each section and computes nothing; each dataclass checks its own
values and :class:`Scenario` the relations between sections, so a :meth:`Scenario.replace` is checked like a
file. Everything a run derives from a scenario (the design model, ``"Pm"`` as a flow) is in :mod:`cosim.design`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib.resources
import math
import numbers
import os
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.exceptions import ControllerSettingsError
from controllers.factory import CONTROLLER_KINDS, ControllerConfig
from controllers.paper import REFERENCE_TABLES
from fmu_plant.exceptions import WellParameterError
from fmu_plant.params import WellParams, find_well, load_well
from fmu_plant.variables import variable_table

from .exceptions import ScenarioError
from .wavecode.schedule import WaveCode

__all__ = [
    "Anomalies",
    "Disturbance",
    "Mismatch",
    "Outage",
    "Outputs",
    "Ramp",
    "Scenario",
    "SetpointSchedule",
    "Square",
    "Step",
    "find_scenario",
    "load_scenario",
    "scenario_from_dict",
    "shipped_scenarios",
    "tunable_parameter_names",
]


# ---------------------------------------------------------------------------------------------------
# value checks: each dataclass below checks its own fields with these, in its __post_init__
# ---------------------------------------------------------------------------------------------------
class _Invalid(ScenarioError):
    """A value that fails its check. ``field`` names it inside its table (None: the table as a whole); the
    parser adds the file and the table (:func:`_located`), :class:`Scenario` its source."""

    def __init__(self, field: str | None, detail: str) -> None:
        super().__init__(f"{field} {detail}" if field else detail)
        self.field = field
        self.detail = detail


@contextlib.contextmanager
def _located(where: str, sep: str = ".") -> Iterator[None]:
    """Turn an :class:`_Invalid` raised in the block into a :class:`ScenarioError` located at ``where``:
    ``"<where><sep><field> <detail>"`` (``sep`` "." after a table, ": " after a file name), or
    ``"<where>: <detail>"`` when the error is about the table as a whole."""
    try:
        yield
    except _Invalid as exc:
        raise ScenarioError(
            f"{where}{sep}{exc.field} {exc.detail}" if exc.field else f"{where}: {exc.detail}"
        ) from None


def _put(obj: Any, name: str, value: Any) -> None:
    """Store a checked (normalised) value on a frozen dataclass."""
    object.__setattr__(obj, name, value)


def _num(name: str, v: Any, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    """A finite real number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), as a float."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise _Invalid(name, f"must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise _Invalid(name, f"must be finite, got {v!r}")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise _Invalid(name, f"must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and x > hi:
        raise _Invalid(name, f"must be <= {hi:g}, got {v!r}")
    return x


def _int(name: str, v: Any, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo:
        raise _Invalid(name, f"must be an integer >= {lo}, got {v!r}")
    return int(v)


def _per_layer(
    name: str, v: Any, lo: float | None = None, hi: float | None = None, lo_open: bool = False
) -> float | tuple[float, ...]:
    """A per-layer value: one number (for every layer) or a sequence of numbers (checked one by one)."""
    if isinstance(v, list | tuple | np.ndarray):
        return tuple(_num(f"{name}[{i + 1}]", x, lo, hi, lo_open) for i, x in enumerate(v))
    return _num(name, v, lo, hi, lo_open)


def _broadcast(name: str, v: float | tuple[float, ...], n: int) -> tuple[float, ...]:
    """A checked per-layer value as ``n`` values: a number is repeated, a sequence must have ``n`` values."""
    if isinstance(v, tuple):
        if len(v) != n:
            raise _Invalid(name, f"must have {n} values (one per layer), got {len(v)}")
        return v
    return (float(v),) * n


def _values(v: float | tuple[float, ...]) -> tuple[float, ...]:
    return v if isinstance(v, tuple) else (v,)


# ---------------------------------------------------------------------------------------------------
# set-point schedules
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Step:
    """Jump to ``value`` (m^3/h, >= 0) at ``t_s`` (s, >= 0)."""

    t_s: float
    value: float

    def __post_init__(self) -> None:
        _put(self, "t_s", _num("t_s", self.t_s, 0.0))
        _put(self, "value", _num("value", self.value, 0.0))

    def value_at(self, t: float, before: float) -> float:
        return self.value


@dataclass(frozen=True)
class Ramp:
    """Linear change from the value at ``t_s`` to ``value`` (m^3/h, >= 0) over ``duration_s`` (s, > 0)."""

    t_s: float
    duration_s: float
    value: float

    def __post_init__(self) -> None:
        _put(self, "t_s", _num("t_s", self.t_s, 0.0))
        _put(self, "duration_s", _num("duration_s", self.duration_s, 0.0, lo_open=True))
        _put(self, "value", _num("value", self.value, 0.0))

    def value_at(self, t: float, before: float) -> float:
        return before + (self.value - before) * min(1.0, (t - self.t_s) / self.duration_s)


@dataclass(frozen=True)
class Square:
    """Square wave between ``high`` and ``low`` (m^3/h, 0 <= low < high) from ``t_s`` to ``end_s`` (s, after
    ``t_s``) with period ``period_s`` (s, > 0), a wave code, then back to the value before it. Each period
    starts with ``first`` ("high" or "low") for ``duty`` (in (0, 1)) of the period."""

    t_s: float
    end_s: float
    period_s: float
    low: float
    high: float
    duty: float = 0.5
    first: str = "high"

    def __post_init__(self) -> None:
        for name in ("t_s", "end_s", "low", "high"):
            _put(self, name, _num(name, getattr(self, name), 0.0))
        _put(self, "period_s", _num("period_s", self.period_s, 0.0, lo_open=True))
        duty = _num("duty", self.duty)
        if not 0 < duty < 1:
            raise _Invalid("duty", f"must be in (0, 1), got {self.duty!r}")
        _put(self, "duty", duty)
        if self.first not in ("high", "low"):
            raise _Invalid("first", f"must be 'high' or 'low', got {self.first!r}")
        if self.end_s <= self.t_s:
            raise _Invalid("end_s", f"must be after t_s ({self.t_s:g}), got {self.end_s!r}")
        if not self.low < self.high:
            raise _Invalid(None, f"low must be below high, got low = {self.low!r}, high = {self.high!r}")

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
    """Set-point of one layer: an initial value (m^3/h, >= 0) and changes in time order."""

    initial: float
    changes: tuple[Step | Ramp | Square | WaveCode, ...] = ()

    def __post_init__(self) -> None:
        _put(self, "initial", _num("initial", self.initial, 0.0))
        if not isinstance(self.changes, tuple | list):
            raise _Invalid("changes", f"must be a sequence of Step, Ramp, Square or WaveCode, got {self.changes!r}")
        t_last = -math.inf
        for j, ch in enumerate(self.changes):
            if not isinstance(ch, Step | Ramp | Square | WaveCode):
                raise _Invalid(f"changes[{j + 1}]", f"must be a Step, Ramp, Square or WaveCode, got {ch!r}")
            if ch.t_s < t_last:
                raise _Invalid(
                    f"changes[{j + 1}].t_s", f"must not be before the previous change ({t_last:g} s), got {ch.t_s!r}"
                )
            t_last = ch.t_s
        _put(self, "changes", tuple(self.changes))

    def value(self, t: float, _upto: int | None = None) -> float:
        """The set-point at time ``t`` (of the first ``_upto`` changes only, for internal use)."""
        v = self.initial
        for j, ch in enumerate(self.changes[:_upto]):
            if t < ch.t_s:
                break
            # a ramp starts from the value at its own start; a square wave returns to what is under it
            v = ch.value_at(t, self.value(ch.t_s, j) if isinstance(ch, Ramp) else v)
        return v


# ---------------------------------------------------------------------------------------------------
# disturbances, anomalies, mismatch, outputs
# ---------------------------------------------------------------------------------------------------
def tunable_parameter_names(n_layers: int) -> list[str]:
    """FMU names of the tunable parameters (what a disturbance may change)."""
    return [s.name for s in variable_table(n_layers) if s.tunable]


@dataclass(frozen=True)
class Disturbance:
    """From ``t_s`` (s, >= 0) move the tunable FMU parameter ``parameter`` to ``value`` (or to ``scale`` > 0
    times its value at ``t_s``; exactly one of the two), at once or linearly over ``ramp_s`` (s, >= 0).
    Whether ``parameter`` is a tunable parameter of the well is checked by :class:`Scenario`."""

    t_s: float
    parameter: str
    value: float | None = None
    scale: float | None = None
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        if (self.value is None) == (self.scale is None):
            raise _Invalid(None, "give exactly one of 'value' and 'scale'")
        _put(self, "t_s", _num("t_s", self.t_s, 0.0))
        if self.value is not None:
            _put(self, "value", _num("value", self.value))
        if self.scale is not None:
            _put(self, "scale", _num("scale", self.scale, 0.0, lo_open=True))
        _put(self, "ramp_s", _num("ramp_s", self.ramp_s, 0.0))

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
    """All samples in ``[t_s, t_s + duration_s)`` are lost (s; ``t_s`` >= 0, ``duration_s`` > 0)."""

    t_s: float
    duration_s: float

    def __post_init__(self) -> None:
        _put(self, "t_s", _num("t_s", self.t_s, 0.0))
        _put(self, "duration_s", _num("duration_s", self.duration_s, 0.0, lo_open=True))


@dataclass(frozen=True)
class Anomalies:
    """Sampling anomalies (the paper's 'poor sampling', Fig. 13). All zero: clean sampling."""

    jitter_s: float = 0.0
    """Sampling instants are t0 + k te + U(-jitter, +jitter) (variable communication steps), s, >= 0 (below
    te/2, checked by :class:`Scenario`)."""
    drop_probability: float = 0.0
    """Probability that a sample is lost, in [0, 1]; the controller then gets the last measurement it received."""
    outages: tuple[Outage, ...] = ()
    """Fixed bursts of lost samples."""
    burst_probability: float = 0.0
    """Probability, per sample, that a random outage of ``burst_length`` samples starts, in [0, 1]."""
    burst_length: int = 5
    """Length of a random outage, samples (>= 1)."""
    delay_samples: int = 0
    """Measurement delay: the controller gets the flows of this many samples ago (>= 0)."""
    noise_std: tuple[float, ...] | float = ()
    """Standard deviation of Gaussian sensor noise, m^3/h (>= 0): one number for every layer or one per layer
    (empty: none). A :class:`Scenario` holds one value per layer."""
    quantization: float = 0.0
    """Sensor resolution, m^3/h (0: none)."""

    def __post_init__(self) -> None:
        _put(self, "jitter_s", _num("jitter_s", self.jitter_s, 0.0))
        _put(self, "drop_probability", _num("drop_probability", self.drop_probability, 0.0, 1.0))
        if not isinstance(self.outages, tuple | list) or not all(isinstance(o, Outage) for o in self.outages):
            raise _Invalid("outages", f"must be a sequence of Outage, got {self.outages!r}")
        _put(self, "outages", tuple(self.outages))
        _put(self, "burst_probability", _num("burst_probability", self.burst_probability, 0.0, 1.0))
        _put(self, "burst_length", _int("burst_length", self.burst_length, 1))
        _put(self, "delay_samples", _int("delay_samples", self.delay_samples, 0))
        _put(self, "noise_std", _per_layer("noise_std", self.noise_std, 0.0))
        _put(self, "quantization", _num("quantization", self.quantization, 0.0))

    @property
    def any(self) -> bool:
        return bool(
            self.jitter_s
            or self.drop_probability
            or self.outages
            or self.burst_probability
            or self.delay_samples
            or any(_values(self.noise_std))
            or self.quantization
        )


_MISMATCH_FIELDS = ("gain", "injectivity", "delay", "dynamics")


@dataclass(frozen=True)
class Mismatch:
    """Plant parameters as factors (> 0) of the design model's: one number for every layer or one per layer
    (all 1: no mismatch). A :class:`Scenario` holds one value per layer."""

    gain: tuple[float, ...] | float = 1.0
    """Factor on the nozzle throttling coefficient C (on the bore area)."""
    injectivity: tuple[float, ...] | float = 1.0
    """Factor on the water absorption index (the layer resistance k is divided by it)."""
    delay: tuple[float, ...] | float = 1.0
    """Factor on the valve dead time tau_c."""
    dynamics: tuple[float, ...] | float = 1.0
    """Factor on the actuator time scale: m times f^2, mu times f (natural frequency divided by f)."""

    def __post_init__(self) -> None:
        for name in _MISMATCH_FIELDS:
            _put(self, name, _per_layer(name, getattr(self, name), 0.0, lo_open=True))

    @property
    def any(self) -> bool:
        return any(x != 1.0 for name in _MISMATCH_FIELDS for x in _values(getattr(self, name)))

    def for_layers(self, n: int) -> Mismatch:
        """The same factors as ``n`` values each."""
        return Mismatch(**{name: _broadcast(name, getattr(self, name), n) for name in _MISMATCH_FIELDS})

    def apply(self, well: WellParams) -> WellParams:
        """The plant's parameters: the design well with the factors applied."""
        m = self.for_layers(well.n_layers)
        return well.replace(
            nozzle_bore_m=tuple(d * math.sqrt(g) for d, g in zip(well.nozzle_bore_m, m.gain, strict=True)),
            k_MPa_per_m3h=tuple(k / f for k, f in zip(well.k_MPa_per_m3h, m.injectivity, strict=True)),
            tau_c_s=tuple(t * f for t, f in zip(well.tau_c_s, m.delay, strict=True)),
            act_m_s2=tuple(x * f * f for x, f in zip(well.act_m_s2, m.dynamics, strict=True)),
            act_mu_s=tuple(mu * f for mu, f in zip(well.act_mu_s, m.dynamics, strict=True)),
        )


@dataclass(frozen=True)
class Outputs:
    """Which result files a run writes, and where."""

    dir: str
    """Folder of the results (relative to the current directory)."""
    csv: bool = True
    parquet: bool = True
    plots: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.dir, str) or not self.dir:
            raise _Invalid("dir", f"must be a folder path (a string), got {self.dir!r}")
        for name in ("csv", "parquet", "plots"):
            if not isinstance(getattr(self, name), bool):
                raise _Invalid(name, f"must be true or false, got {getattr(self, name)!r}")


# ---------------------------------------------------------------------------------------------------
# the scenario
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module docstring for the file format).

    ``__post_init__`` checks the scenario's own values and every relation between its parts (the number of
    layers, the sampling period, the run's length); the parts check their own values. So a :meth:`replace`
    is checked exactly like a parsed file, and every check is written once.
    """

    name: str
    source: str
    """Where the scenario comes from (the file), named in every error."""
    well_file: str
    well: WellParams
    """The design well (what the controllers are designed on)."""
    te_s: float
    """Sampling period of the controllers, s (> 0)."""
    duration_s: float
    """Length of the run, s: a whole number (>= 1) of sampling periods."""
    seed: int
    controllers: tuple[str, ...]
    initial_openings: tuple[float, ...]
    """Nozzle stem positions at t = 0, fraction in [0, 1], one per layer (a number: every layer)."""
    ground_valve: float
    """Ground valve opening, fraction in [0, 1]."""
    setpoints: tuple[SetpointSchedule, ...]
    disturbances: tuple[Disturbance, ...]
    """In time order (sorted here, stable)."""
    anomalies: Anomalies
    mismatch: Mismatch
    controller_config: ControllerConfig
    """The controller settings as configured (per-loop settings: one value per layer, or a number).
    :func:`cosim.design.controller_config` gives the settings a run uses."""
    fusion_weights: str
    """"fixed" (the configured weights) or "optimal" (computed on the design model before the run)."""
    outputs: Outputs
    description: str = ""
    reference: str | None = None
    """Name of the paper's table the results are compared with (a key of
    :data:`controllers.paper.REFERENCE_TABLES`), or None."""
    total_flow_min_at: str | None = None
    """"Pm": the MPC's whole-well flow floor (``controllers.mpc.total_flow_min``) is the flow at the well's
    safety pressure Pm, worked out where the model is built (:func:`cosim.design.controller_config`); None:
    ``controller_config.mpc.total_flow_min`` as configured."""
    plant: WellParams | None = None
    """The plant's parameters: the design well with the mismatch applied (derived when None)."""
    io_delay_samples: int = 0
    """Samples from a controller's command to the plant (>= 0): 0 applies the opening computed at t_k over
    [t_k, t_k+1), 1 over [t_k+1, t_k+2) as a fixed-step FMI master does (see the module docstring)."""
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    """The parsed TOML, kept for the results' metadata."""

    def __post_init__(self) -> None:
        with _located(self.source, ": "):
            self._check()

    def _check(self) -> None:
        put = functools.partial(_put, self)
        # top level
        if not isinstance(self.name, str) or not self.name:
            raise _Invalid("name", f"must be a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str):
            raise _Invalid("description", f"must be a string, got {self.description!r}")
        if self.reference is not None and (
            not isinstance(self.reference, str) or self.reference not in REFERENCE_TABLES
        ):
            raise _Invalid(
                "reference", f"must be one of {sorted(REFERENCE_TABLES)} (a table of the paper), got {self.reference!r}"
            )
        if not isinstance(self.well, WellParams):
            raise _Invalid("well", f"must be a WellParams, got {self.well!r}")
        n = self.well.n_layers
        te = _num("te_s", self.te_s, 0.0, lo_open=True)
        duration = _num("duration_s", self.duration_s)
        if duration < te:
            raise _Invalid("duration_s", f"must be at least te_s ({te:g} s), got {duration:g}")
        if abs(duration / te - round(duration / te)) > 1e-9:
            raise _Invalid("duration_s", f"must be a whole number of samples of te_s = {te:g} s, got {duration:g}")
        put("te_s", te)
        put("duration_s", duration)
        put("seed", _int("seed", self.seed))
        put("io_delay_samples", _int("io_delay_samples", self.io_delay_samples))
        # controllers
        kinds = self.controllers
        if (
            not isinstance(kinds, tuple | list)
            or not kinds
            or len(set(map(str, kinds))) != len(kinds)
            or any(k not in CONTROLLER_KINDS for k in kinds)
        ):
            got = list(kinds) if isinstance(kinds, tuple) else kinds
            raise _Invalid(
                "controllers.run",
                f"must be a non-empty list of distinct kinds from {list(CONTROLLER_KINDS)}, got {got!r}",
            )
        put("controllers", tuple(kinds))
        if not isinstance(self.controller_config, ControllerConfig):
            raise _Invalid("controller_config", f"must be a ControllerConfig, got {self.controller_config!r}")
        try:
            self.controller_config.check_loops(n, "controllers")
        except ControllerSettingsError as exc:
            raise _Invalid(None, str(exc)) from None
        if self.fusion_weights not in ("fixed", "optimal"):
            raise _Invalid("fusion_weights", f"must be 'fixed' or 'optimal', got {self.fusion_weights!r}")
        if self.total_flow_min_at not in (None, "Pm"):
            raise _Invalid(
                "controllers.mpc.total_flow_min", f'must be a number or "Pm", got {self.total_flow_min_at!r}'
            )
        if self.total_flow_min_at is not None and self.controller_config.mpc.total_flow_min is not None:
            raise _Invalid("controllers.mpc.total_flow_min", 'is "Pm" and a number at once')
        # initial state
        openings = _per_layer("initial.openings", self.initial_openings, 0.0, 1.0)
        put("initial_openings", _broadcast("initial.openings", openings, n))
        put("ground_valve", _num("initial.ground_valve", self.ground_valve, 0.0, 1.0))
        # set-points
        sp = self.setpoints
        if not isinstance(sp, tuple | list) or len(sp) != n:
            got = len(sp) if isinstance(sp, tuple | list) else sp
            raise _Invalid("setpoints", f"must be {n} [[setpoints]] tables (one per layer), got {got!r}")
        for i, s in enumerate(sp):
            if not isinstance(s, SetpointSchedule):
                raise _Invalid(f"setpoints[{i + 1}]", f"must be a SetpointSchedule, got {s!r}")
        put("setpoints", tuple(sp))
        # anomalies
        an = self.anomalies
        if not isinstance(an, Anomalies):
            raise _Invalid("anomalies", f"must be an Anomalies, got {an!r}")
        if an.jitter_s >= te / 2:
            raise _Invalid(
                "anomalies.jitter_s",
                f"must be below te_s / 2 = {te / 2:g} s (samples must stay in order), got {an.jitter_s:g}",
            )
        noise = _broadcast("anomalies.noise_std", an.noise_std if an.noise_std != () else 0.0, n)
        put("anomalies", dataclasses.replace(an, noise_std=noise))
        # mismatch and the plant
        if not isinstance(self.mismatch, Mismatch):
            raise _Invalid("mismatch", f"must be a Mismatch, got {self.mismatch!r}")
        mm = Mismatch(**{k: _broadcast(f"mismatch.{k}", getattr(self.mismatch, k), n) for k in _MISMATCH_FIELDS})
        put("mismatch", mm)
        try:
            plant = mm.apply(self.well)
        except WellParameterError as exc:
            raise _Invalid(None, f"mismatch gives an invalid plant: {exc}") from None
        if self.plant is not None and self.plant != plant:
            raise _Invalid("plant", "must be the design well with the mismatch applied (None: derived from them)")
        put("plant", plant)
        # disturbances: tunable parameters of this well, every plant on the way valid (a shortened copy may end
        # before some of them: only a file's own disturbances must lie inside its run, scenario_from_dict)
        names = tunable_parameter_names(n)
        dist = self.disturbances
        if not isinstance(dist, tuple | list) or not all(isinstance(d, Disturbance) for d in dist):
            raise _Invalid("disturbances", f"must be a sequence of Disturbance, got {dist!r}")
        for j, d in enumerate(dist):
            if d.parameter not in names:
                raise _Invalid(
                    f"disturbances[{j + 1}].parameter", f"must be a tunable FMU parameter {names}, got {d.parameter!r}"
                )
        order = sorted(range(len(dist)), key=lambda j: dist[j].t_s)
        _check_disturbed_plant(plant, [(j, dist[j]) for j in order])
        put("disturbances", tuple(dist[j] for j in order))
        if not isinstance(self.outputs, Outputs):
            raise _Invalid("outputs", f"must be an Outputs, got {self.outputs!r}")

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
        """A copy with some fields changed (e.g. a shorter duration for a test), checked like a parsed file.
        A new well or mismatch without a new plant derives the plant again."""
        if ("well" in changes or "mismatch" in changes) and "plant" not in changes:
            changes["plant"] = None
        return dataclasses.replace(self, **changes)


def _check_disturbed_plant(plant: WellParams, disturbances: list[tuple[int, Disturbance]]) -> None:
    """Apply the disturbances (index in the file, disturbance) in time order to the plant's parameters: every
    intermediate plant must be valid."""
    fields = {s.name: (s.key, s.index) for s in variable_table(plant.n_layers) if s.kind == "parameter"}
    current = plant
    for j, d in disturbances:
        key, index = fields[d.parameter]
        old = getattr(current, key)
        start = float(old if index is None else old[index])
        new = d.target(start)
        value = new if index is None else tuple(new if i == index else x for i, x in enumerate(old))
        try:
            current = current.replace(**{key: value})
        except WellParameterError as exc:
            raise _Invalid(
                None, f"disturbances[{j + 1}] ({d.parameter} -> {new:g} at {d.t_s:g} s) gives an invalid plant: {exc}"
            ) from None


# ---------------------------------------------------------------------------------------------------
# the parser: one reader per section; it checks the file's shape (tables, lists, keys, the words "well",
# "optimal", "Pm") and fills the dataclasses above, which check the values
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


def _list(data: Any) -> Any:
    """TOML arrays as tuples (what the dataclasses hold); anything else as it is, for them to reject."""
    return tuple(data) if isinstance(data, list) else data


_TOP = {
    "name", "description", "well", "reference", "te_s", "duration_s", "seed", "io_delay_samples", "controllers",
    "initial", "setpoints", "disturbances", "anomalies", "mismatch", "outputs",
}  # fmt: skip


def _top_level(top: Mapping[str, Any], source: str, base_dir: Path) -> dict[str, Any]:
    """The top-level keys: the well file (read here), name, description, reference, te_s, duration_s, seed,
    io_delay_samples."""
    well_file = top["well"]
    if not isinstance(well_file, str):
        raise ScenarioError(f"{source}: well must be a path string, got {well_file!r}")
    try:
        well_path = find_well(well_file, base_dir)
        well = load_well(well_path)
    except WellParameterError as exc:
        raise ScenarioError(f"{source}: well: {exc}") from None
    return {
        "name": top.get("name", Path(source).stem),
        "description": top.get("description", ""),
        "reference": top.get("reference"),
        "well_file": str(well_path),
        "well": well,
        "te_s": top["te_s"],
        "duration_s": top["duration_s"],
        "seed": top.get("seed", 0),
        "io_delay_samples": top.get("io_delay_samples", 0),
    }


def _controllers(data: Any, where: str, n_layers: int) -> dict[str, Any]:
    """``[controllers]``: which controllers run and their settings (per-loop defaults for ``n_layers`` loops)."""
    ctrl = dict(_table(data, where, {"run", "pid", "mpc", "cascade", "fusion"}))
    kinds = _list(ctrl.pop("run", list(CONTROLLER_KINDS)))
    settings = {k: dict(v) if isinstance(v, Mapping) else v for k, v in ctrl.items()}
    fusion_weights = "fixed"
    if isinstance(settings.get("fusion"), dict) and settings["fusion"].get("weights") == "optimal":
        fusion_weights = "optimal"
        del settings["fusion"]["weights"]
    total_flow_min_at = None
    if isinstance(settings.get("mpc"), dict) and settings["mpc"].get("total_flow_min") == "Pm":
        total_flow_min_at = "Pm"  # kept as the word: the flow is worked out where the model is built
        del settings["mpc"]["total_flow_min"]
    try:
        config = ControllerConfig.from_dict(settings, where=where, n_loops=n_layers)
    except ControllerSettingsError as exc:
        raise ScenarioError(str(exc)) from None
    return {
        "controllers": kinds,
        "controller_config": config,
        "fusion_weights": fusion_weights,
        "total_flow_min_at": total_flow_min_at,
    }


def _initial(data: Any, where: str, well: WellParams) -> dict[str, Any]:
    """``[initial]``: nozzle openings ("well": the well's own) and ground valve at t = 0."""
    init = _table(data, where, {"openings", "ground_valve"})
    openings = init.get("openings", "well")
    if isinstance(openings, str):
        if openings != "well":
            raise ScenarioError(f'{where}.openings must be "well" or {well.n_layers} openings, got {openings!r}')
        openings = well.beta_init
    return {"initial_openings": _list(openings), "ground_valve": init.get("ground_valve", well.beta0_init)}


def _setpoints(data: Any, source: str) -> Any:
    """``[[setpoints]]``: one schedule per layer (their number is checked by :class:`Scenario`)."""
    if not isinstance(data, list):
        return data  # not a list of tables: Scenario reports it with the number of layers it needs
    return tuple(_schedule(s, f"{source}: setpoints[{i + 1}]") for i, s in enumerate(data))


def _schedule(data: Any, where: str) -> SetpointSchedule:
    d = _table(data, where, {"initial", "changes"}, {"initial"})
    raw = d.get("changes", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}.changes must be a list of tables, got {raw!r}")
    changes = tuple(_change(ch, f"{where}.changes[{j + 1}]") for j, ch in enumerate(raw))
    with _located(where):
        return SetpointSchedule(d["initial"], changes)


def _change(ch: Any, where: str) -> Step | Ramp | Square:
    if not isinstance(ch, Mapping) or "type" not in ch:
        raise ScenarioError(f"{where} must be a table with a 'type', got {ch!r}")
    if not isinstance(ch["type"], str) or ch["type"] not in _CHANGE_KEYS:
        raise ScenarioError(f"{where}: unknown type {ch['type']!r}; expected one of {sorted(_CHANGE_KEYS)}")
    keys, cls = _CHANGE_KEYS[ch["type"]]
    _table(ch, where, keys, keys - {"duty", "first"})
    with _located(where):
        return cls(**{k: v for k, v in ch.items() if k != "type"})


def _disturbances(data: Any, where: str) -> tuple[Disturbance, ...]:
    """``[[disturbances]]``, in the file's order (:class:`Scenario` sorts them by time)."""
    if not isinstance(data, list):
        raise ScenarioError(f"{where} must be a list of tables, got {data!r}")
    out = []
    for j, d in enumerate(data):
        w = f"{where}[{j + 1}]"
        dd = _table(d, w, {"t_s", "parameter", "value", "scale", "ramp_s"}, {"t_s", "parameter"})
        with _located(w):
            out.append(Disturbance(**dd))
    return tuple(out)


_ANOMALY_KEYS = {f.name for f in dataclasses.fields(Anomalies)}


def _anomalies(data: Any, where: str) -> Anomalies:
    """``[anomalies]``."""
    an = dict(_table(data, where, _ANOMALY_KEYS))
    raw = an.get("outages", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}.outages must be a list of {{t_s, duration_s}} tables, got {raw!r}")
    outages = []
    for j, o in enumerate(raw):
        w = f"{where}.outages[{j + 1}]"
        oo = _table(o, w, {"t_s", "duration_s"}, {"t_s", "duration_s"})
        with _located(w):
            outages.append(Outage(**oo))
    an["outages"] = tuple(outages)
    with _located(where):
        return Anomalies(**{k: _list(v) for k, v in an.items()})


def _mismatch(data: Any, where: str) -> Mismatch:
    """``[mismatch]``."""
    mm = _table(data, where, set(_MISMATCH_FIELDS))
    with _located(where):
        return Mismatch(**{k: _list(v) for k, v in mm.items()})


def _outputs(data: Any, where: str, name: Any) -> Outputs:
    """``[outputs]`` (default folder: ``results/<name>``)."""
    out = _table(data, where, {"dir", "csv", "parquet", "plots"})
    with _located(where):
        return Outputs(**({"dir": f"results/{name}"} | dict(out)))


def scenario_from_dict(data: Mapping[str, Any], source: str = "scenario", base_dir: Path | None = None) -> Scenario:
    """A scenario from a parsed TOML document; ``base_dir`` resolves a relative well path.

    Each section has its reader; the values are checked by the dataclasses they fill and the relations
    between sections by :class:`Scenario`. Nothing is computed here: what a run derives from the scenario
    (the design model, the settings in use) is in :mod:`cosim.design`.

    Raises
    ------
    ScenarioError
        Unknown keys (listed), missing keys or invalid values; the message names ``source`` and the field.
    """
    top = _table(data, source, _TOP, {"well", "te_s", "duration_s", "setpoints"})
    fields = _top_level(top, source, base_dir or Path("."))
    well = fields["well"]
    fields |= _controllers(top.get("controllers", {}), f"{source}: controllers", well.n_layers)
    fields |= _initial(top.get("initial", {}), f"{source}: initial", well)
    fields["setpoints"] = _setpoints(top["setpoints"], source)
    fields["disturbances"] = _disturbances(top.get("disturbances", []), f"{source}: disturbances")
    fields["anomalies"] = _anomalies(top.get("anomalies", {}), f"{source}: anomalies")
    fields["mismatch"] = _mismatch(top.get("mismatch", {}), f"{source}: mismatch")
    fields["outputs"] = _outputs(top.get("outputs", {}), f"{source}: outputs", fields["name"])
    scenario = Scenario(source=source, raw=data, **fields)
    for j, d in enumerate(fields["disturbances"]):  # in the file's order
        if d.t_s >= scenario.duration_s:
            raise ScenarioError(
                f"{source}: disturbances[{j + 1}].t_s must be inside the run (before duration_s = "
                f"{scenario.duration_s:g} s), got {d.t_s:g}"
            )
    return scenario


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
