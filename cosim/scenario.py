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
    # type "square": {t_s, end_s, period_s, low, high, duty = 0.5, first = "high"} (a plain square wave);
    # type "wavecode": a frame sent by this layer (an upload), cosim.wavecode.schedule:
    #   {t_s, Ts_s, message = "..." or command = {address, value}, low and high or amplitude,
    #    code = "manchester" | "nrz", crc, preamble, invert}

    [[wavecode]]                             # or a frame as a table of its own (one or several); each is put
    layer = 3                                # into that layer's changes in time order
    t_s = 400.0
    Ts_s = 10.0
    command = { address = 3, value = 3000 }
    low = 3.0
    high = 3.7
    code = "nrz"

    [ground_valve]                           # the ground valve opening as a schedule (default: held at
    changes = [                              # initial.ground_valve); a wave code here is a download; also
        { type = "wavecode", t_s = 100.0, Ts_s = 4.0, command = { address = 3, value = 3100 }, low = 0.8, high = 1.0 },
    ]                                        # "step", "ramp", "square"; every level in [0, 1]

    [wellhead]                               # the sensors the decoders read (cosim.wavecode.config):
    te_s = 1.0                               # the wellhead recorder of Q and P0, its sampling period, its
    noise_std = { Q = 0.03, P0 = 0.005 }     # noise and resolution (m^3/h, MPa) and whether the scenario's
    quantization = { Q = 0.01, P0 = 0.001 }  # [anomalies] lose its samples too (its own draws)
    anomalies = true
    [downhole]                               # the distributor's gauge of P (downloads): te_s, noise_std = {P},
    noise_std = { P = 0.005 }                # quantization = {P}, anomalies

    [decoder]
    method = "threshold"                     # or "matched"
    uplink_signal = "Q"                      # or "P0"
    separation = "slots"                     # or "cancellation" (codes of several layers at once)

    [throughput]                             # the throughput search: layer, low, high, Ts_s ladder, frames (K),
    layer = 3                                # t_s, code, preamble, payload_bytes, crc, amplitude_Ts_s, swings
    low = 3.0
    high = 3.7
    Ts_s = [30.0, 20.0, 12.0, 8.0]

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

Wave codes (Sec. 2.1, Fig. 5; :mod:`cosim.wavecode`): a code must end inside the run and before the next change of
its schedule; codes of several layers that overlap must, with ``separation = "slots"``, send the same frame from
the same instant (same direction, or opposite with ``invert``), with ``"cancellation"`` differ in their protocol;
an upload and a download never overlap (the link is half duplex). A code may not ask for more than the wave-code
limit amplitude at its operating point (:mod:`cosim.wavecode.limits`, on the plant): the swing of a layer code
against the Fig. 5 amplitude of that nozzle's whole stroke, and both of its levels must be reachable with the
other layers at their set-points; a ground-valve code may not close the valve below the opening at which the
set-points are still reachable. When a scenario has wave codes and no ``[wellhead]`` / ``[downhole]`` table, the
sensors are ideal (no noise, sampled every ``te_s``, losing samples with the ``[anomalies]``).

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

from .exceptions import CosimError, ScenarioError
from .wavecode.config import (
    DecoderConfig,
    DownholeSensor,
    ThroughputSpec,
    WellheadSensors,
    decoder_from_data,
    downhole_from_data,
    throughput_from_data,
    wellhead_from_data,
)
from .wavecode.exceptions import WavecodeError
from .wavecode.limits import ground_valve_limit, layer_limit_amplitude, steady_openings
from .wavecode.schedule import WaveCode, check_swing, wavecode_from_dict, wavecode_tables_from_data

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
    "WaveCodeSite",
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


@dataclass(frozen=True)
class WaveCodeSite:
    """Where a wave code of a scenario sits: an upload (a layer's set-point schedule) or a download (the ground
    valve's schedule)."""

    link: str
    """"uplink" (distributor -> wellhead: a layer's flow follows the code) or "downlink" (wellhead ->
    distributor: the ground valve follows it)."""
    layer: int | None
    """The coding layer, 1-based (None for a download)."""
    index: int
    """Position of the code in its schedule's changes, 0-based."""
    code: WaveCode

    @property
    def where(self) -> str:
        """The code in an error message: ``"layer 3, wave code at 400 s"`` or ``"ground valve, wave code at ..."``."""
        who = f"layer {self.layer}" if self.layer is not None else "ground valve"
        return f"{who}, wave code at {self.code.t_s:g} s"


def _levels(ch: Step | Ramp | Square | WaveCode, before: float) -> list[tuple[str, float]]:
    """The values a change sets, by field name (for a range check of the ground valve)."""
    if isinstance(ch, Step | Ramp):
        return [("value", ch.value)]
    if isinstance(ch, Square):
        return [("low", ch.low), ("high", ch.high)]
    lo, hi = ch.levels(before)
    return [("low", lo), ("high", hi)]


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
    ground_valve_changes: tuple[Step | Ramp | Square | WaveCode, ...] = ()
    """Changes of the ground valve opening from ``ground_valve`` (fractions in [0, 1], in time order; empty:
    held). A wave code here is a download."""
    wellhead: WellheadSensors | None = None
    """The wellhead recorder uploads are decoded from (ideal sensors when the scenario has uploads and no
    ``[wellhead]`` table; None without uploads or table: the master records no wellhead signals)."""
    downhole: DownholeSensor | None = None
    """The distributor's pressure gauge downloads are decoded from (ideal when needed and not given)."""
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    """How the codes of a run are decoded."""
    throughput: ThroughputSpec | None = None
    """What the throughput search sends (None: the scenario has no ``[throughput]`` table)."""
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
        self._check_link(put)

    # -- wave codes, the ground valve, the sensors, the decoder, the throughput search --------------------
    def _check_link(self, put) -> None:
        """The relations of the wave-code link with the rest of the scenario (see the module docstring)."""
        n, te = self.n_layers, self.te_s
        gv = self.ground_valve_changes
        if not isinstance(gv, tuple | list):
            raise _Invalid("ground_valve.changes", f"must be a sequence of changes, got {gv!r}")
        try:
            sched = SetpointSchedule(self.ground_valve, tuple(gv))
        except _Invalid as exc:
            raise _Invalid(f"ground_valve.{exc.field}" if exc.field else "ground_valve", exc.detail) from None
        for j, ch in enumerate(sched.changes):
            for name, v in _levels(ch, sched.value(ch.t_s, j)):
                if not 0.0 <= v <= 1.0:
                    raise _Invalid(
                        f"ground_valve.changes[{j + 1}].{name}", f"must be a valve opening in [0, 1], got {v:g}"
                    )
        put("ground_valve_changes", sched.changes)
        put("_ground_valve_schedule", sched)
        for where, changes in [(f"setpoints[{i + 1}]", s.changes) for i, s in enumerate(self.setpoints)] + [
            ("ground_valve", sched.changes)
        ]:
            for j, ch in enumerate(changes[:-1]):
                if isinstance(ch, WaveCode) and changes[j + 1].t_s < ch.end_s - 1e-9:
                    raise _Invalid(
                        f"{where}.changes[{j + 2}].t_s",
                        f"must not be before the end of the wave code changes[{j + 1}] ({ch.t_s:g} to "
                        f"{ch.end_s:g} s), got {changes[j + 1].t_s:g}",
                    )
        sites = self.wave_codes
        # sensors (ideal ones when codes need them and the scenario has no table)
        for name, cls, link in (("wellhead", WellheadSensors, "uplink"), ("downhole", DownholeSensor, "downlink")):
            sensor = getattr(self, name)
            if sensor is None and any(c.link == link for c in sites):
                sensor = cls()
            if sensor is None:
                continue
            if not isinstance(sensor, cls):
                raise _Invalid(name, f"must be a {cls.__name__}, got {sensor!r}")
            ts = te if sensor.te_s is None else sensor.te_s
            if ts < te - 1e-12 or abs(ts / te - round(ts / te)) > 1e-9:
                raise _Invalid(
                    f"{name}.te_s", f"must be a whole number (>= 1) of the sampling period te_s = {te:g} s, got {ts:g}"
                )
            put(name, sensor)
        if not isinstance(self.decoder, DecoderConfig):
            raise _Invalid("decoder", f"must be a DecoderConfig, got {self.decoder!r}")
        self._check_overlaps(sites)
        self._check_limits(sites)
        tp = self.throughput
        if tp is not None:
            if not isinstance(tp, ThroughputSpec):
                raise _Invalid("throughput", f"must be a ThroughputSpec, got {tp!r}")
            if tp.layer > n:
                raise _Invalid("throughput.layer", f"must be a layer of the well (1..{n}), got {tp.layer}")
            r = np.array([s.initial for s in self.setpoints])
            highs = [tp.high] + ([tp.low + tp.swings[0]] if tp.swings else [])
            for what, level in [("low", tp.low), *(("high", h) for h in highs)]:
                self._check_reachable(f"throughput.{what}", r, self.ground_valve, {tp.layer: level})

    def _check_overlaps(self, sites: tuple[WaveCodeSite, ...]) -> None:
        sep = self.decoder.separation
        for a_i, a in enumerate(sites):
            for b in sites[a_i + 1 :]:
                if not (a.code.t_s < b.code.end_s - 1e-9 and b.code.t_s < a.code.end_s - 1e-9):
                    continue
                span = f"{b.where} (to {b.code.end_s:g} s)"
                if a.link != b.link:
                    raise _Invalid(
                        None,
                        f"{a.where} (to {a.code.end_s:g} s) overlaps {span}: an upload and a download "
                        "cannot share the line at once (the link is half duplex)",
                    )
                mirror = math.isclose(a.code.t_s, b.code.t_s, abs_tol=1e-9) and (
                    a.code.protocol == b.code.protocol and a.code.frame == b.code.frame
                )
                if sep == "slots" and not mirror:
                    raise _Invalid(
                        None,
                        f"{a.where} (to {a.code.end_s:g} s) overlaps {span}: with decoder.separation = "
                        '"slots" codes at once must send the same frame from the same instant (in the same '
                        'direction, or opposite with invert); or set separation = "cancellation" and give them '
                        "different bit periods, line codes or preambles",
                    )
                if sep == "cancellation" and a.code.protocol == b.code.protocol:
                    raise _Invalid(
                        None,
                        f"{a.where} overlaps {span} with the same protocol (bit period, line code, frame "
                        'format): decoder.separation = "cancellation" cannot tell them apart',
                    )

    def operating_point(self, t: float, sites=()) -> tuple[np.ndarray, float]:
        """The operating point of codes starting at ``t``: the set-points under the codes ``sites`` (every other
        layer's at ``t``), m^3/h, and the ground valve opening (under a download among ``sites``)."""
        r = np.array([s.value(t) for s in self.setpoints])
        for site in sites:
            if site.layer is not None:
                r[site.layer - 1] = self.setpoints[site.layer - 1].value(t, site.index)
        sched = self._ground_valve_schedule
        gv = sched.value(t)
        for site in sites:
            if site.layer is None:
                gv = sched.value(t, site.index)
        return r, float(gv)

    def _check_reachable(self, where: str, r: np.ndarray, beta0: float, levels: dict[int, float]) -> None:
        """The plant reaches the set-points ``r`` with the layers of ``levels`` at those flows."""
        q = r.copy()
        for layer, v in levels.items():
            q[layer - 1] = v
        if np.any(q <= 0) or beta0 <= 0:
            raise _Invalid(
                None,
                f"{where}: a wave code needs every layer flow > 0 and an open ground valve at its operating "
                f"point, got flows {q.tolist()} m3/h and ground valve {beta0:g}",
            )
        st = steady_openings(self.plant, q, beta0)
        if not st.reachable:
            j, b = st.worst()
            if math.isinf(b):
                need = f"a post-valve pressure above layer {j}'s pressure, more than the pump gives"
            else:
                need = f"opening {b:.3g} of layer {j} ({'more than fully open' if b > 1 else 'below its minimum'})"
            raise _Invalid(
                None,
                f"{where}: the flows {np.round(q, 6).tolist()} m3/h need {need} with the ground valve at "
                f"{beta0:g}: not reachable (beyond the wave-code limit amplitude)",
            )

    def _check_limits(self, sites: tuple[WaveCodeSite, ...]) -> None:
        """No code asks for more than the wave-code limit amplitude at its operating point (Fig. 5)."""
        done: set[int] = set()
        for i, site in enumerate(sites):
            if i in done:
                continue
            group = [
                j
                for j, o in enumerate(sites)
                if o.link == site.link
                and o.code.t_s == site.code.t_s
                and (o.code.protocol, o.code.frame) == (site.code.protocol, site.code.frame)
            ]  # one frame sent by several layers at once (same or opposite direction)
            done.update(group)
            members = [sites[j] for j in group]
            r, beta0 = self.operating_point(site.code.t_s, members)
            if site.link == "downlink":
                lo, hi = site.code.levels(beta0)
                self._check_reachable(f"{site.where} (its high level)", r, hi, {})
                limit = hi - ground_valve_limit(self.plant, r, hi)
                try:
                    check_swing(site.code, beta0, limit, site.where + " (ground valve opening)")
                except WavecodeError as exc:
                    raise _Invalid(None, str(exc)) from None
                continue
            for m in members:
                self._check_reachable(m.where, r, beta0, {})
                lim = layer_limit_amplitude(self.plant, r, beta0, m.layer)
                try:
                    check_swing(m.code, float(r[m.layer - 1]), lim.dq, f"{m.where} (layer flow, m3/h)")
                except WavecodeError as exc:
                    raise _Invalid(None, str(exc)) from None
            group_where = site.where
            if len(members) > 1:
                group_where = f"layers {'+'.join(str(m.layer) for m in members)}, wave code at {site.code.t_s:g} s"
            for chip in (0, 1):
                levels = {}
                for m in members:
                    lo, hi = m.code.levels(float(r[m.layer - 1]))
                    levels[m.layer] = hi if bool(chip) != m.code.invert else lo
                self._check_reachable(f"{group_where} ({'high' if chip else 'low'} chip)", r, beta0, levels)
            net = sum(m.code.swing(float(r[m.layer - 1])) * (-1 if m.code.invert else 1) for m in members)
            if abs(net) < 1e-9:
                raise _Invalid(
                    None,
                    f"{group_where}: the codes of layers {[m.layer for m in members]} cancel in the "
                    "whole-well flow (equal swings in opposite directions): the wellhead cannot see them",
                )

    @property
    def wave_codes(self) -> tuple[WaveCodeSite, ...]:
        """Every wave code of the scenario, uploads and downloads, in time order (stable)."""
        sites = [
            WaveCodeSite("uplink", i + 1, j, ch)
            for i, s in enumerate(self.setpoints)
            for j, ch in enumerate(s.changes)
            if isinstance(ch, WaveCode)
        ]
        sites += [
            WaveCodeSite("downlink", None, j, ch)
            for j, ch in enumerate(self.ground_valve_changes)
            if isinstance(ch, WaveCode)
        ]
        return tuple(sorted(sites, key=lambda c: c.code.t_s))

    def ground_valve_at(self, t: float) -> float:
        """Ground valve opening at time ``t``, fraction 0..1."""
        return self._ground_valve_schedule.value(t)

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
    "wavecode", "ground_valve", "wellhead", "downhole", "decoder", "throughput",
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


def _change(ch: Any, where: str) -> Step | Ramp | Square | WaveCode:
    if not isinstance(ch, Mapping) or "type" not in ch:
        raise ScenarioError(f"{where} must be a table with a 'type', got {ch!r}")
    types = sorted([*_CHANGE_KEYS, "wavecode"])
    if not isinstance(ch["type"], str) or ch["type"] not in types:
        raise ScenarioError(f"{where}: unknown type {ch['type']!r}; expected one of {types}")
    if ch["type"] == "wavecode":
        return wavecode_from_dict(ch, where)  # its own reader checks every key and names the field
    keys, cls = _CHANGE_KEYS[ch["type"]]
    _table(ch, where, keys, keys - {"duty", "first"})
    with _located(where):
        return cls(**{k: v for k, v in ch.items() if k != "type"})


def _with_wavecode_tables(setpoints: Any, data: Any, n_layers: int, source: str) -> Any:
    """The ``[wavecode]`` table(s) put into their layers' set-point changes, in time order (after the changes
    that start at the same instant)."""
    if data is None or not isinstance(setpoints, tuple) or len(setpoints) != n_layers:
        return setpoints  # no tables, or set-points that Scenario reports
    where = f"{source}: wavecode"
    out = list(setpoints)
    for layer, code in wavecode_tables_from_data(data, n_layers, where):
        s = out[layer - 1]
        k = sum(1 for ch in s.changes if ch.t_s <= code.t_s)
        with _located(f"{source}: setpoints[{layer}]"):
            out[layer - 1] = SetpointSchedule(s.initial, (*s.changes[:k], code, *s.changes[k:]))
    return tuple(out)


def _ground_valve(data: Any, where: str) -> tuple[Step | Ramp | Square | WaveCode, ...]:
    """``[ground_valve]``: the changes of the ground valve opening (Scenario checks order and range)."""
    d = _table(data, where, {"changes"})
    raw = d.get("changes", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}.changes must be a list of tables, got {raw!r}")
    return tuple(_change(ch, f"{where}.changes[{j + 1}]") for j, ch in enumerate(raw))


def _link_tables(top: Mapping[str, Any], source: str) -> dict[str, Any]:
    """``[wellhead]``, ``[downhole]``, ``[decoder]``, ``[throughput]`` (cosim.wavecode.config)."""
    fields: dict[str, Any] = {}
    for key, reader in (
        ("wellhead", wellhead_from_data),
        ("downhole", downhole_from_data),
        ("decoder", decoder_from_data),
        ("throughput", throughput_from_data),
    ):
        if key in top:
            fields[key] = reader(top[key], f"{source}: {key}")
    return fields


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
    fields["setpoints"] = _with_wavecode_tables(
        _setpoints(top["setpoints"], source), top.get("wavecode"), well.n_layers, source
    )
    fields["ground_valve_changes"] = _ground_valve(top.get("ground_valve", {}), f"{source}: ground_valve")
    fields |= _link_tables(top, source)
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
    for site in scenario.wave_codes:  # a file's codes end inside its run (a shortened copy may cut them)
        if site.code.end_s > scenario.duration_s + 1e-9:
            raise ScenarioError(
                f"{source}: {site.where} lasts until {site.code.end_s:g} s ({site.code.n_bits} bits of "
                f"{site.code.Ts_s:g} s): it must end inside the run (duration_s = {scenario.duration_s:g} s)"
            )
    return scenario


def shipped_files(folder: str) -> dict[str, Path]:
    """The TOML files shipped in the package folder ``cosim/<folder>``: ``{name: path}``, sorted by name."""
    d = Path(str(importlib.resources.files("cosim") / folder))
    return {p.stem: p for p in sorted(d.glob("*.toml"))} if d.is_dir() else {}


def find_shipped(name_or_path: str | os.PathLike, shipped: Mapping[str, Path]) -> Path | None:
    """``name_or_path`` if it exists (a folder or unreadable file is reported when it is read), else the shipped
    file of that bare name, else None."""
    path = Path(name_or_path)
    if path.exists():
        return path
    if path.suffix == "" and path.name == str(name_or_path) and path.name in shipped:
        return shipped[path.name]
    return None


def shipped_scenarios() -> dict[str, Path]:
    """The scenarios shipped with the package: ``{name: path}``, sorted by name."""
    return shipped_files("scenarios")


def find_scenario(name_or_path: str | os.PathLike) -> Path:
    """The file of a scenario given by path or by the name of a shipped scenario (a path that exists wins).

    Raises
    ------
    ScenarioError
        Neither an existing file nor a shipped scenario's name (the message lists the shipped names).
    """
    shipped = shipped_scenarios()
    found = find_shipped(name_or_path, shipped)
    if found is not None:
        return found
    raise ScenarioError(
        f"cannot read scenario file {Path(name_or_path)}: No such file or directory, and {str(name_or_path)!r} is "
        f"not a shipped scenario (shipped: {', '.join(shipped) or 'none'}; `waterflood scenarios` lists them)"
    )


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario TOML file, given by path or by the name of a shipped scenario.

    Raises
    ------
    ScenarioError
        Missing file, invalid TOML, unknown keys (listed) or invalid values (field, expected, got).
    """
    path = find_scenario(path)
    return scenario_from_dict(read_toml(path), source=str(path), base_dir=path.parent)


def read_toml(path: Path, error: type[CosimError] = ScenarioError, what: str = "scenario file") -> dict[str, Any]:
    """The TOML document at ``path``; an unreadable file, one that is not UTF-8 or not TOML raises ``error``
    naming ``what`` it is and the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
