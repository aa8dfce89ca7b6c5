"""What the decoders read: the wellhead recorder (Q, P0) and the distributor's downhole gauge (P) of one run.

The master samples the plant at every control instant ``t_k``; a sensor of sampling period ``m te`` records
every m-th of them (k = 0, m, 2m, ...), time-stamped with the true instant (``t_k`` with the scenario's
jitter: the decoder handles uneven times). Each record is the true value plus Gaussian noise, quantised; a
sample the sensor loses (its own draws of the scenario's drops, outages and bursts, when ``anomalies`` is on)
holds the last recorded value and is flagged, so the decoder can be told to ignore it. Between its samples a
sensor's columns are NaN. Every sensor draws from its own random streams (spawned from the scenario seed and
a tag of the sensor), so a sensor setting never changes the controller's anomalies or another sensor's draws.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..anomalies import AnomalyInjector
from ..scenario import Scenario

__all__ = ["SENSOR_COLUMNS", "SensorRecorder"]

SENSOR_COLUMNS = {"wh": ("Q", "P0"), "dh": ("P",)}
"""Columns the recorder writes, by prefix: ``wh.Q``, ``wh.P0``, ``wh.held`` and ``dh.P``, ``dh.held``."""
_TAGS = {"wh": 0x5748, "dh": 0x4448}  # "WH", "DH": the sensors' random streams


class _Channel:
    """One sensor: its signals, sampling, noise, resolution and lost samples."""

    def __init__(self, prefix: str, sensor, scenario: Scenario, n_steps: int, names: Sequence[str]) -> None:
        te = scenario.te_s
        self.prefix = prefix
        self.signals = SENSOR_COLUMNS[prefix]
        self.every = round((sensor.te_s or te) / te)
        self.idx = [list(names).index(s) for s in self.signals]
        ss = np.random.SeedSequence([scenario.seed, _TAGS[prefix]])
        s_lost, *s_noise = ss.spawn(1 + len(self.signals))
        self.lost = np.zeros(n_steps, bool)
        if sensor.anomalies and scenario.anomalies.any:
            inj = AnomalyInjector(scenario.anomalies, 1, te, n_steps, int(s_lost.generate_state(1)[0]))
            self.lost = inj.dropped | inj.outage
        self.noise = np.column_stack(
            [
                np.random.default_rng(s).standard_normal(n_steps) * sensor.noise_std(sig)
                for s, sig in zip(s_noise, self.signals, strict=True)
            ]
        )
        self.quant = [sensor.quantization(sig) for sig in self.signals]
        self.last: list[float] | None = None

    def record(self, k: int, y: np.ndarray) -> dict[str, float]:
        p = self.prefix
        if k % self.every:
            return {**{f"{p}.{s}": math.nan for s in self.signals}, f"{p}.held": math.nan}
        held = bool(self.lost[k]) and self.last is not None
        if held and self.last is not None:
            vals = self.last
        else:
            vals = []
            for j, i in enumerate(self.idx):
                v = float(y[i]) + float(self.noise[k, j])
                q = self.quant[j]
                vals.append(round(v / q) * q if q else v)
            self.last = vals
        return {**{f"{p}.{s}": v for s, v in zip(self.signals, vals, strict=True)}, f"{p}.held": float(held)}


class SensorRecorder:
    """The sensors of one run (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Its ``wellhead`` and ``downhole`` sensors (None: that sensor is not recorded), seed and anomalies.
    n_steps : int
        Control samples of the run.
    names : sequence of str
        FMI names of the plant outputs, in the order of the output vector given to :meth:`record`.
    """

    def __init__(self, scenario: Scenario, n_steps: int, names: Sequence[str]) -> None:
        self.channels = [
            _Channel(prefix, sensor, scenario, n_steps, names)
            for prefix, sensor in (("wh", scenario.wellhead), ("dh", scenario.downhole))
            if sensor is not None
        ]

    @classmethod
    def for_scenario(cls, scenario: Scenario, n_steps: int, names: Sequence[str]) -> SensorRecorder | None:
        """The recorder, or None if the scenario has no sensor (no wave code and no sensor table)."""
        if scenario.wellhead is None and scenario.downhole is None:
            return None
        return cls(scenario, n_steps, names)

    def record(self, k: int, y: np.ndarray) -> dict[str, float]:
        """The sensors' columns at control sample ``k`` for the plant outputs ``y`` read at ``t_k``."""
        out: dict[str, float] = {}
        for ch in self.channels:
            out.update(ch.record(k, y))
        return out
