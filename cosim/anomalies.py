"""Sampling anomalies injected by the master (the paper's 'poor sampling', Fig. 13), seeded and reproducible.

Per sample k the injector decides the sampling instant (jitter), and turns the true layer flows into the
measurement the controller receives: sensor noise and quantisation, a measurement delay, and lost samples
(random drops, fixed outages, random bursts), for which the controller gets the last measurement it received.
Each kind of anomaly draws from its own random stream (spawned from the scenario seed), so changing one
setting does not change the others' draws, and every controller of a comparison sees the same anomalies.

The draws and the measurement are those of :mod:`fmu_plant.sampling`, which the sampling-channel FMU of the
exported systems (:mod:`cosim.engines.channel_slave`) runs as well.
"""

from __future__ import annotations

import numpy as np

from fmu_plant.sampling import AnomalySettings, ChannelState, draw_anomalies

from .scenario import Anomalies

__all__ = ["AnomalyInjector", "anomaly_settings"]


def anomaly_settings(anomalies: Anomalies, n_layers: int) -> AnomalySettings:
    """The settings of ``anomalies`` as plain numbers (noise one value per layer, or none).

    Parameters
    ----------
    anomalies : Anomalies
        The scenario's ``[anomalies]``.
    n_layers : int
        Layers of the well (a single noise value is given to each).
    """
    noise = anomalies.noise_std
    noise_t = tuple(float(x) for x in noise) if isinstance(noise, tuple) else (float(noise),) * n_layers
    return AnomalySettings(
        jitter_s=float(anomalies.jitter_s),
        drop_probability=float(anomalies.drop_probability),
        burst_probability=float(anomalies.burst_probability),
        burst_length=int(anomalies.burst_length),
        outages=tuple((float(o.t_s), float(o.duration_s)) for o in anomalies.outages),
        delay_samples=int(anomalies.delay_samples),
        noise_std=noise_t,
        quantization=float(anomalies.quantization),
    )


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
        draws = draw_anomalies(anomaly_settings(anomalies, n_layers), n_layers, te, n_steps, seed, t0)
        self.offsets: np.ndarray = draws.offsets
        self.dropped: np.ndarray = draws.dropped
        self.outage: np.ndarray = draws.outage
        self.noise: np.ndarray = draws.noise
        self._channel = ChannelState(draws, anomalies.delay_samples, anomalies.quantization)

    def time(self, k: int) -> float:
        """Sampling instant of sample k, s (``t0 + k te`` plus the jitter; never accumulated)."""
        return self.t0 + k * self.te + float(self.offsets[k])

    def measure(self, k: int, q_true: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """The measurement the controller receives at sample k, and what was injected."""
        return self._channel.measure(k, q_true)
