"""The scenario's sections that change the run around the set-points: disturbances of the plant's parameters,
sampling anomalies, the plant-model mismatch and the result files."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

from fmu_plant.params import WellParams
from fmu_plant.variables import variable_table

from ._values import Invalid, broadcast, integer, layer_values, number, per_layer, put

__all__ = ["MISMATCH_FIELDS", "Anomalies", "Disturbance", "Mismatch", "Outage", "Outputs", "tunable_parameter_names"]


def tunable_parameter_names(n_layers: int) -> list[str]:
    """FMU names of the tunable parameters (what a disturbance may change).

    Parameters
    ----------
    n_layers : int
        Layers of the well (per-layer parameters are named ``k[1]`` .. ``k[N]``).
    """
    return [s.name for s in variable_table(n_layers) if s.tunable]


@dataclass(frozen=True)
class Disturbance:
    """From ``t_s`` (s, >= 0) move the tunable FMU parameter ``parameter`` to ``value`` (or to ``scale`` > 0
    times its value at ``t_s``; exactly one of the two), at once or linearly over ``ramp_s`` (s, >= 0).
    Whether ``parameter`` is a tunable parameter of the well is checked by :class:`~cosim.scenario.Scenario`."""

    t_s: float
    """When it starts, s (>= 0)."""
    parameter: str
    """The tunable FMU parameter it changes ("pump_H0", "k[2]", ...)."""
    value: float | None = None
    """The parameter's new value (None: ``scale`` gives it)."""
    scale: float | None = None
    """The new value as a factor (> 0) on the value at ``t_s`` (None: ``value`` gives it)."""
    ramp_s: float = 0.0
    """How long the change takes, s (>= 0; 0: at once)."""

    def __post_init__(self) -> None:
        if (self.value is None) == (self.scale is None):
            raise Invalid(None, "give exactly one of 'value' and 'scale'")
        put(self, "t_s", number("t_s", self.t_s, 0.0))
        if self.value is not None:
            put(self, "value", number("value", self.value))
        if self.scale is not None:
            put(self, "scale", number("scale", self.scale, 0.0, lo_open=True))
        put(self, "ramp_s", number("ramp_s", self.ramp_s, 0.0))

    def target(self, start: float) -> float:
        """Final value for a parameter that was ``start`` at ``t_s``."""
        if self.value is not None:
            return self.value
        return start * cast(float, self.scale)  # given when value is not (__post_init__)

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
    """Start of the outage, s (>= 0)."""
    duration_s: float
    """Its length, s (> 0)."""

    def __post_init__(self) -> None:
        put(self, "t_s", number("t_s", self.t_s, 0.0))
        put(self, "duration_s", number("duration_s", self.duration_s, 0.0, lo_open=True))


@dataclass(frozen=True)
class Anomalies:
    """Sampling anomalies (the paper's 'poor sampling', Fig. 13). All zero: clean sampling."""

    jitter_s: float = 0.0
    """Sampling instants are t0 + k te + U(-jitter, +jitter) (variable communication steps), s, >= 0 (below
    te/2, checked by :class:`~cosim.scenario.Scenario`)."""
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
    (empty: none). A :class:`~cosim.scenario.Scenario` holds one value per layer."""
    quantization: float = 0.0
    """Sensor resolution, m^3/h (0: none)."""

    def __post_init__(self) -> None:
        put(self, "jitter_s", number("jitter_s", self.jitter_s, 0.0))
        put(self, "drop_probability", number("drop_probability", self.drop_probability, 0.0, 1.0))
        if not isinstance(self.outages, tuple | list) or not all(isinstance(o, Outage) for o in self.outages):
            raise Invalid("outages", f"must be a sequence of Outage, got {self.outages!r}")
        put(self, "outages", tuple(self.outages))
        put(self, "burst_probability", number("burst_probability", self.burst_probability, 0.0, 1.0))
        put(self, "burst_length", integer("burst_length", self.burst_length, 1))
        put(self, "delay_samples", integer("delay_samples", self.delay_samples, 0))
        put(self, "noise_std", per_layer("noise_std", self.noise_std, 0.0))
        put(self, "quantization", number("quantization", self.quantization, 0.0))

    @property
    def any(self) -> bool:
        return bool(
            self.jitter_s
            or self.drop_probability
            or self.outages
            or self.burst_probability
            or self.delay_samples
            or any(layer_values(self.noise_std))
            or self.quantization
        )


MISMATCH_FIELDS = ("gain", "injectivity", "delay", "dynamics")
"""The factors of :class:`Mismatch`, in its order."""


@dataclass(frozen=True)
class Mismatch:
    """Plant parameters as factors (> 0) of the design model's: one number for every layer or one per layer
    (all 1: no mismatch). A :class:`~cosim.scenario.Scenario` holds one value per layer."""

    gain: tuple[float, ...] | float = 1.0
    """Factor on the nozzle throttling coefficient C (on the bore area)."""
    injectivity: tuple[float, ...] | float = 1.0
    """Factor on the water absorption index (the layer resistance k is divided by it)."""
    delay: tuple[float, ...] | float = 1.0
    """Factor on the valve dead time tau_c."""
    dynamics: tuple[float, ...] | float = 1.0
    """Factor on the actuator time scale: m times f^2, mu times f (natural frequency divided by f)."""

    def __post_init__(self) -> None:
        for name in MISMATCH_FIELDS:
            put(self, name, per_layer(name, getattr(self, name), 0.0, lo_open=True))

    @property
    def any(self) -> bool:
        return any(x != 1.0 for name in MISMATCH_FIELDS for x in layer_values(getattr(self, name)))

    def _factors(self, n: int) -> list[tuple[float, ...]]:
        """The factors, in :data:`MISMATCH_FIELDS` order, as ``n`` values each."""
        return [broadcast(name, getattr(self, name), n) for name in MISMATCH_FIELDS]

    def for_layers(self, n: int) -> Mismatch:
        """The same factors as ``n`` values each."""
        return Mismatch(*self._factors(n))

    def apply(self, well: WellParams) -> WellParams:
        """The plant's parameters: the design well with the factors applied."""
        gain, injectivity, delay, dynamics = self._factors(well.n_layers)
        return well.replace(
            nozzle_bore_m=tuple(d * math.sqrt(g) for d, g in zip(well.nozzle_bore_m, gain, strict=True)),
            k_MPa_per_m3h=tuple(k / f for k, f in zip(well.k_MPa_per_m3h, injectivity, strict=True)),
            tau_c_s=tuple(t * f for t, f in zip(well.tau_c_s, delay, strict=True)),
            act_m_s2=tuple(x * f * f for x, f in zip(well.act_m_s2, dynamics, strict=True)),
            act_mu_s=tuple(mu * f for mu, f in zip(well.act_mu_s, dynamics, strict=True)),
        )


@dataclass(frozen=True)
class Outputs:
    """Which result files a run writes, and where."""

    dir: str
    """Folder of the results (relative to the current directory)."""
    csv: bool = True
    """Write ``results.csv``."""
    parquet: bool = True
    """Write ``results.parquet``."""
    plots: bool = True
    """Write the PNG plots."""

    def __post_init__(self) -> None:
        if not isinstance(self.dir, str) or not self.dir:
            raise Invalid("dir", f"must be a folder path (a string), got {self.dir!r}")
        for name in ("csv", "parquet", "plots"):
            if not isinstance(getattr(self, name), bool):
                raise Invalid(name, f"must be true or false, got {getattr(self, name)!r}")
