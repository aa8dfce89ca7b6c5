"""Schedules: the set-point of a layer (and the ground valve opening) as an initial value and changes in time
order, and where the wave codes among those changes sit."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..wavecode.schedule import WaveCode
from ._values import Invalid, number, put

__all__ = ["Change", "Ramp", "SetpointSchedule", "Square", "Step", "WaveCodeSite", "operating_point", "wave_code_sites"]


@dataclass(frozen=True)
class Step:
    """Jump to ``value`` (m^3/h, >= 0) at ``t_s`` (s, >= 0)."""

    t_s: float
    """When, s (>= 0)."""
    value: float
    """The set-point from then on, m^3/h (>= 0)."""

    def __post_init__(self) -> None:
        put(self, "t_s", number("t_s", self.t_s, 0.0))
        put(self, "value", number("value", self.value, 0.0))

    def value_at(self, t: float, before: float) -> float:  # noqa: ARG002 (the signature every change has)
        return self.value


@dataclass(frozen=True)
class Ramp:
    """Linear change from the value at ``t_s`` to ``value`` (m^3/h, >= 0) over ``duration_s`` (s, > 0)."""

    t_s: float
    """Start of the ramp, s (>= 0)."""
    duration_s: float
    """How long it takes, s (> 0)."""
    value: float
    """The set-point at its end and after, m^3/h (>= 0)."""

    def __post_init__(self) -> None:
        put(self, "t_s", number("t_s", self.t_s, 0.0))
        put(self, "duration_s", number("duration_s", self.duration_s, 0.0, lo_open=True))
        put(self, "value", number("value", self.value, 0.0))

    def value_at(self, t: float, before: float) -> float:
        return before + (self.value - before) * min(1.0, (t - self.t_s) / self.duration_s)


@dataclass(frozen=True)
class Square:
    """Square wave between ``high`` and ``low`` (m^3/h, 0 <= low < high) from ``t_s`` to ``end_s`` (s, after
    ``t_s``) with period ``period_s`` (s, > 0), a wave code, then back to the value before it. Each period
    starts with ``first`` ("high" or "low") for ``duty`` (in (0, 1)) of the period."""

    t_s: float
    """Start of the wave, s (>= 0)."""
    end_s: float
    """End of the wave, s (after ``t_s``); the set-point returns to its value before the wave."""
    period_s: float
    """Period, s (> 0)."""
    low: float
    """The low level, m^3/h (>= 0)."""
    high: float
    """The high level, m^3/h (> ``low``)."""
    duty: float = 0.5
    """Share of each period at the ``first`` level, in (0, 1)."""
    first: str = "high"
    """The level each period starts with: "high" or "low"."""

    def __post_init__(self) -> None:
        for name in ("t_s", "end_s", "low", "high"):
            put(self, name, number(name, getattr(self, name), 0.0))
        put(self, "period_s", number("period_s", self.period_s, 0.0, lo_open=True))
        duty = number("duty", self.duty)
        if not 0 < duty < 1:
            raise Invalid("duty", f"must be in (0, 1), got {self.duty!r}")
        put(self, "duty", duty)
        if self.first not in ("high", "low"):
            raise Invalid("first", f"must be 'high' or 'low', got {self.first!r}")
        if self.end_s <= self.t_s:
            raise Invalid("end_s", f"must be after t_s ({self.t_s:g}), got {self.end_s!r}")
        if not self.low < self.high:
            raise Invalid(None, f"low must be below high, got low = {self.low!r}, high = {self.high!r}")

    def value_at(self, t: float, before: float) -> float:
        if t >= self.end_s:
            return before
        a, b = (self.high, self.low) if self.first == "high" else (self.low, self.high)
        return a if math.fmod(t - self.t_s, self.period_s) < self.duty * self.period_s else b


Change = Step | Ramp | Square | WaveCode
"""A change of a schedule: each has ``t_s`` and ``value_at(t, before)``."""


@dataclass(frozen=True)
class SetpointSchedule:
    """Set-point of one layer: an initial value (m^3/h, >= 0) and changes in time order."""

    initial: float
    """The set-point at t = 0, m^3/h (>= 0)."""
    changes: tuple[Change, ...] = ()
    """Steps, ramps, square waves and wave codes, in time order."""

    def __post_init__(self) -> None:
        put(self, "initial", number("initial", self.initial, 0.0))
        if not isinstance(self.changes, tuple | list):
            raise Invalid("changes", f"must be a sequence of Step, Ramp, Square or WaveCode, got {self.changes!r}")
        t_last = -math.inf
        for j, ch in enumerate(self.changes):
            if not isinstance(ch, Change):
                raise Invalid(f"changes[{j + 1}]", f"must be a Step, Ramp, Square or WaveCode, got {ch!r}")
            if ch.t_s < t_last:
                raise Invalid(
                    f"changes[{j + 1}].t_s", f"must not be before the previous change ({t_last:g} s), got {ch.t_s!r}"
                )
            t_last = ch.t_s
        put(self, "changes", tuple(self.changes))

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
    """The wave code itself (:class:`cosim.wavecode.schedule.WaveCode`)."""

    @property
    def where(self) -> str:
        """The code in an error message: ``"layer 3, wave code at 400 s"`` or ``"ground valve, wave code at ..."``."""
        who = f"layer {self.layer}" if self.layer is not None else "ground valve"
        return f"{who}, wave code at {self.code.t_s:g} s"


def wave_code_sites(
    setpoints: Sequence[SetpointSchedule], ground_valve_changes: Sequence[Change]
) -> tuple[WaveCodeSite, ...]:
    """Every wave code of the layers' ``setpoints`` (uploads) and of the ground valve's changes (downloads), in
    time order (stable)."""
    sites = [
        WaveCodeSite("uplink", i + 1, j, ch)
        for i, s in enumerate(setpoints)
        for j, ch in enumerate(s.changes)
        if isinstance(ch, WaveCode)
    ]
    sites += [
        WaveCodeSite("downlink", None, j, ch) for j, ch in enumerate(ground_valve_changes) if isinstance(ch, WaveCode)
    ]
    return tuple(sorted(sites, key=lambda c: c.code.t_s))


def operating_point(
    setpoints: Sequence[SetpointSchedule], ground_valve: SetpointSchedule, t: float, sites: Sequence[WaveCodeSite] = ()
) -> tuple[np.ndarray, float]:
    """The operating point of codes starting at ``t``: the set-points under the codes ``sites`` (every other
    layer's at ``t``), m^3/h, and the ground valve opening of the schedule ``ground_valve`` (under a download
    among ``sites``)."""
    r = np.array([s.value(t) for s in setpoints])
    for site in sites:
        if site.layer is not None:
            r[site.layer - 1] = setpoints[site.layer - 1].value(t, site.index)
    gv = ground_valve.value(t)
    for site in sites:
        if site.layer is None:
            gv = ground_valve.value(t, site.index)
    return r, float(gv)
