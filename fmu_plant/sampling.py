"""The sampling anomalies of a measurement channel as plain data: the seeded draws and the measurement of a sample.

This module is what our master's :class:`cosim.anomalies.AnomalyInjector` and the sampling-channel FMU
(:mod:`cosim.engines.channel_slave`) both run, so the two give the same measurements from the same seed, bit for
bit. It depends on numpy only (no scenario types: the settings are plain numbers), so it ships inside the
channel FMU's private package.

* :func:`draw_anomalies`: the random and scheduled anomalies of a run, per sample k = 0 .. n - 1: the jitter of
  the sampling instant, random drops, fixed outages and random bursts, sensor noise. Each kind of anomaly draws
  from its own stream, spawned from the seed in the order jitter, drop, burst, noise, so changing one setting
  does not change the others' draws.
* :class:`ChannelState`: what one sample does with the true flows: noise, then quantisation, then the
  measurement delay line, then the hold of a lost sample (the last measurement handed out).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["AnomalyDraws", "AnomalySettings", "ChannelState", "draw_anomalies"]


@dataclass(frozen=True)
class AnomalySettings:
    """The anomaly settings of a run (those of :class:`cosim.scenario.Anomalies`, as plain numbers)."""

    jitter_s: float
    """Largest jitter of a sampling instant, s (uniform in [-jitter_s, jitter_s])."""
    drop_probability: float
    """Probability that a sample is lost."""
    burst_probability: float
    """Probability that a burst of lost samples starts at a sample."""
    burst_length: int
    """Samples lost in a burst."""
    outages: tuple[tuple[float, float], ...]
    """(start, duration) of each fixed outage, s."""
    delay_samples: int
    """Measurement delay, samples."""
    noise_std: tuple[float, ...]
    """Per layer, m^3/h (empty: no noise)."""
    quantization: float
    """Measurement resolution, m^3/h (0: none)."""


@dataclass(frozen=True)
class AnomalyDraws:
    """The anomalies of every sample of a run (arrays indexed by the sample k)."""

    offsets: np.ndarray
    """Jitter of the sampling instants d_0 .. d_n (n + 1 values; d_0 = d_n = 0), s."""
    dropped: np.ndarray
    """Random drops, bool per sample."""
    outage: np.ndarray
    """Fixed outages or random bursts, bool per sample."""
    noise: np.ndarray
    """Sensor noise, (n, layers), m^3/h."""


def draw_anomalies(
    a: AnomalySettings, n_layers: int, te: float, n_steps: int, seed: int, t0: float = 0.0
) -> AnomalyDraws:
    """The draws of a run of ``n_steps`` samples every ``te`` s from ``t0``, from ``seed``.

    Parameters
    ----------
    a : AnomalySettings
        What to draw.
    n_layers : int
        Layers of the well (noise per layer).
    te : float
        Nominal sampling period, s.
    n_steps : int
        Samples in the run.
    seed : int
        The run's seed; each kind of anomaly draws from its own stream spawned from it.
    t0 : float
        Start time, s.
    """
    ss = np.random.SeedSequence(seed)
    r_jit, r_drop, r_burst, r_noise = (np.random.default_rng(s) for s in ss.spawn(4))
    # sampling instants t_k = t0 + k te + d_k: d_0 = d_n = 0 so the run starts and ends on time
    d = r_jit.uniform(-a.jitter_s, a.jitter_s, n_steps + 1) if a.jitter_s else np.zeros(n_steps + 1)
    d[0] = 0.0
    d[-1] = 0.0
    dropped = r_drop.random(n_steps) < a.drop_probability if a.drop_probability else np.zeros(n_steps, bool)
    burst = np.zeros(n_steps, bool)
    if a.burst_probability:
        starts = np.nonzero(r_burst.random(n_steps) < a.burst_probability)[0]
        for s in starts:
            burst[s : s + a.burst_length] = True
    t_nom = t0 + te * np.arange(n_steps)
    outage = np.zeros(n_steps, bool)
    for t_s, duration_s in a.outages:
        outage |= (t_nom >= t_s - 1e-9) & (t_nom < t_s + duration_s - 1e-9)
    sigma = np.asarray(a.noise_std if a.noise_std else np.zeros(n_layers), dtype=float)
    noise = r_noise.standard_normal((n_steps, n_layers)) * sigma
    return AnomalyDraws(offsets=d, dropped=dropped, outage=outage | burst, noise=noise)


class ChannelState:
    """The measurement chain between the true flows and the controller: the delay line and the last measurement.

    ``measure(k, q_true)`` is sample k (samples are measured in order, each once); :meth:`get` and :meth:`put`
    give and take its whole state as plain lists (the delay line, oldest first, and the last measurement).

    Parameters
    ----------
    draws : AnomalyDraws
        The run's draws (:func:`draw_anomalies`).
    delay_samples : int
        Measurement delay, samples.
    quantization : float
        Measurement resolution, m^3/h (0: none).
    """

    def __init__(self, draws: AnomalyDraws, delay_samples: int, quantization: float) -> None:
        self.draws = draws
        self.delay_samples = int(delay_samples)
        self.quantization = float(quantization)
        self._delayed: deque[np.ndarray] = deque(maxlen=self.delay_samples + 1)
        self._last: np.ndarray | None = None

    def measure(self, k: int, q_true: Sequence[float] | np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """The measurement the controller receives at sample k, and what was injected (``anom.*`` columns)."""
        dr = self.draws
        y = np.asarray(q_true, dtype=float) + dr.noise[k]
        if self.quantization:
            y = np.round(y / self.quantization) * self.quantization
        self._delayed.append(y)
        y = self._delayed[0]  # the oldest kept: delay_samples ago (or the first, at the start)
        lost = bool(dr.dropped[k] or dr.outage[k]) and self._last is not None
        if lost:
            y = self._last
        self._last = y
        info = {
            "anom.jitter_s": float(dr.offsets[k]),
            "anom.dropped": float(dr.dropped[k]),
            "anom.outage": float(dr.outage[k]),
            "anom.held": float(lost),
            "anom.delay_samples": float(len(self._delayed) - 1),
        }
        for i in range(dr.noise.shape[1]):
            info[f"anom.noise[{i + 1}]"] = float(dr.noise[k, i])
        return y.copy(), info

    def get(self) -> dict[str, list]:
        """The state: the delay line (oldest first) and the last measurement (empty before the first sample)."""
        return {
            "delayed": [[float(x) for x in v] for v in self._delayed],
            "last": [] if self._last is None else [float(x) for x in self._last],
        }

    def put(self, delayed: Sequence[Sequence[float]], last: Sequence[float]) -> None:
        """Restore a state of :meth:`get` (checked by the caller)."""
        self._delayed = deque((np.array(v, dtype=float) for v in delayed), maxlen=self.delay_samples + 1)
        self._last = np.array(last, dtype=float) if len(last) else None
