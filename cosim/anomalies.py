"""Sampling anomalies injected by the master (the paper's 'poor sampling', Fig. 13), seeded and reproducible.

Per sample k the injector decides the sampling instant (jitter), and turns the true layer flows into the
measurement the controller receives: sensor noise and quantisation, a measurement delay, and lost samples
(random drops, fixed outages, random bursts), for which the controller gets the last measurement it received.
Each kind of anomaly draws from its own random stream (spawned from the scenario seed), so changing one
setting does not change the others' draws, and every controller of a comparison sees the same anomalies.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .scenario import Anomalies

__all__ = ["AnomalyInjector"]


class AnomalyInjector:
    """Anomalies of one run.

    Parameters
    ----------
    anomalies : Anomalies
    n_layers : int
    te : float
        Nominal sampling period, s.
    n_steps : int
        Samples in the run.
    seed : int
    t0 : float
        Start time, s.
    """

    def __init__(self, anomalies: Anomalies, n_layers: int, te: float, n_steps: int, seed: int, t0: float = 0.0):
        self.a = anomalies
        self.n = n_layers
        self.te = te
        self.t0 = t0
        ss = np.random.SeedSequence(seed)
        r_jit, r_drop, r_burst, r_noise = (np.random.default_rng(s) for s in ss.spawn(4))
        # sampling instants t_k = t0 + k te + d_k: d_0 = d_n = 0 so the run starts and ends on time
        d = (
            r_jit.uniform(-anomalies.jitter_s, anomalies.jitter_s, n_steps + 1)
            if anomalies.jitter_s
            else np.zeros(n_steps + 1)
        )
        d[0] = 0.0
        d[-1] = 0.0
        self.offsets = d
        self.dropped = (
            r_drop.random(n_steps) < anomalies.drop_probability
            if anomalies.drop_probability
            else np.zeros(n_steps, bool)
        )
        burst = np.zeros(n_steps, bool)
        if anomalies.burst_probability:
            starts = np.nonzero(r_burst.random(n_steps) < anomalies.burst_probability)[0]
            for s in starts:
                burst[s : s + anomalies.burst_length] = True
        t_nom = t0 + te * np.arange(n_steps)
        outage = np.zeros(n_steps, bool)
        for o in anomalies.outages:
            outage |= (t_nom >= o.t_s - 1e-9) & (t_nom < o.t_s + o.duration_s - 1e-9)
        self.outage = outage | burst
        sigma = np.asarray(anomalies.noise_std if anomalies.noise_std else np.zeros(n_layers), dtype=float)
        self.noise = r_noise.standard_normal((n_steps, n_layers)) * sigma
        self._delayed: deque[np.ndarray] = deque(maxlen=anomalies.delay_samples + 1)
        self._last: np.ndarray | None = None

    def time(self, k: int) -> float:
        """Sampling instant of sample k, s (``t0 + k te`` plus the jitter; never accumulated)."""
        return self.t0 + k * self.te + float(self.offsets[k])

    def measure(self, k: int, q_true: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """The measurement the controller receives at sample k, and what was injected."""
        y = np.asarray(q_true, dtype=float) + self.noise[k]
        if self.a.quantization:
            y = np.round(y / self.a.quantization) * self.a.quantization
        self._delayed.append(y)
        y = self._delayed[0]  # the oldest kept: delay_samples ago (or the first, at the start)
        lost = bool(self.dropped[k] or self.outage[k]) and self._last is not None
        if lost:
            y = self._last
        self._last = y
        info = {
            "anom.jitter_s": float(self.offsets[k]),
            "anom.dropped": float(self.dropped[k]),
            "anom.outage": float(self.outage[k]),
            "anom.held": float(lost),
            "anom.delay_samples": float(len(self._delayed) - 1),
        }
        for i in range(self.n):
            info[f"anom.noise[{i + 1}]"] = float(self.noise[k, i])
        return y.copy(), info
