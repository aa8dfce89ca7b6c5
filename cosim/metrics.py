"""Performance metrics of a closed-loop run: the paper's Table 3 and a per-step table next to it.

Pure functions on numpy arrays and on the results table of one run (no I/O, no plotting).

The results table
-----------------
One :class:`pandas.DataFrame` per run, one row per sample: ``time`` (s), and per loop ``i = 1..N``
(FMI-style 1-based names) ``r[i]`` set-point (m^3/h), ``q[i]`` true layer flow (m^3/h), ``u[i]`` applied
nozzle opening (fraction 0..1), plus ``H`` pump head (m). Optional: ``beta_act[i]`` stem position (fraction;
its first sample is the initial opening, the plant starts at rest), ``y_meas[i]`` the flow the controller
received (m^3/h) and ``anom.held`` (1 where a lost sample was replaced by the last one received). Other
columns are ignored. ``N`` is found from the ``r[i]`` columns.

Table 3 (:func:`run_metrics`, :func:`table3`): the paper's columns, as the paper defines them
------------------------------------------------------------------------------------------
All windows are half-open, ``t0 <= t < t1``, over the samples of the run; boundaries are compared with a
tolerance of 1e-9 of the smallest sample spacing so that times stored as ``t0 + k*te`` with rounding land
on the intended side.

``sigma_p`` (start-up overshoot, %)
    ``100 * max(0, max_k s*(y_k - y_target)) / |y_target - y_start|`` with ``s = sign(y_target - y_start)``
    (:func:`overshoot_pct`). For layer flow ``q[i]``: from the first sample to the loop's start-up end,
    ``y_start = q[i]`` and ``y_target = r[i]`` at the first sample. For the pump head ``H``: the window ends
    at the earliest start-up end over the loops, ``y_start`` is ``H`` at the first sample and ``y_target``
    is ``H`` at the last sample of that window.
``sigma_d`` (deviation after the disturbance, %)
    ``100 * max_k |y_k - y_ref| / |y_ref|`` over ``[disturbance_time, disturbance_end)``
    (:func:`deviation_pct`): ``y_ref = r[i]`` for ``q[i]``, ``y_ref`` = ``H`` at the last sample of the
    window for ``H``.
``t_s`` (settling time, s)
    The mean settling time of the set-point steps of all loops (the ``"set-point"`` rows of the per-step
    table below) that settle; ``t_s_settled`` of ``t_s_steps`` steps settled (NaN if none did).
``sum L_u`` (cumulative control change, opening fraction)
    ``sum_k sum_i |u_i[k] - u_i[k-1]|`` with ``u_i[-1]`` the initial opening, so the first move from the
    initial openings counts (:func:`cumulative_control_change`); ``Lu_first`` is that first move alone.
    The initial openings are an explicit argument or ``beta_act[i]`` at the first sample.
    ``Table3Spec(count_first_move=False)`` leaves the first move out (for comparison with earlier tables).
``IAE`` (m^3/h * s)
    ``integral |r - q| dt`` of the zero-order-hold (sample-and-hold) signals (:func:`iae`).

Per-step table (:func:`step_metrics`, :func:`step_table`)
------------------------------------------------------
One row per step of a loop: its start-up (``kind = "start-up"``, from the first flow ``q[i]`` to the first
set-point, skipped if they are equal) and every change of its set-point (``kind = "set-point"``; a wave-code
transition is one; changes on consecutive samples, a ramp, form one step from the value before to the value
after). The **window** of a step runs from the step to the next *event*: a set-point change of any loop,
the disturbance instant (``disturbance_time_s``), the end of the disturbance window (``disturbance_end_s``),
or the end of the run. In the window: ``overshoot_pct`` (:func:`overshoot_pct`, relative to the step),
``settling_time_s`` (:func:`settling_time`) with ``settled`` (False: outside the band at the end of the
window; the time is then NaN in the table and printed as "not settled") and ``IAE`` (:func:`iae`).

The settling band and measurement noise
    Half-width ``band = max(settling_band * |step|, noise_k * sigma_i)`` (m^3/h), judged on the true flow
    ``q[i]``. ``sigma_i`` is the flow meter's noise: given (``Table3Spec.noise_sigma``) or estimated from the
    run as the robust standard deviation ``1.4826 * median(|e - median(e)|)`` of ``e = y_meas[i] - q[i]``
    over the samples that were received fresh (``anom.held == 0``; lost samples carry an old value); 0 if
    the table has no ``y_meas[i]``. With ``noise_k = 2`` a flow counts as settled once it stays within what
    one meter reading can tell apart from the set-point (about 95 % for Gaussian noise). On a noise-free run
    ``y_meas = q`` and the band is exactly ``settling_band`` of the step. Why not the flow's own
    fluctuation at the end of the window: that estimate is contaminated by a response that has not settled
    yet, and it would widen the band of noise-free runs. The band (m^3/h and % of the step) and
    ``noise_sigma`` are columns of the table.

Choices that are ours (the paper does not state them)
-----------------------------------------------------
* The settling band: 2 % of the step size by default (:attr:`Table3Spec.settling_band`), widened to
  ``noise_k`` meter noise standard deviations under measurement noise (above).
* The aggregation over loops: the maximum for overshoots and deviations (``sigma_p_q``, ``sigma_d_q``),
  the mean over the settled set-point steps of all loops for the settling time (``t_s``; ``t_s_max`` is
  their maximum), the sum for ``IAE`` and ``sum_Lu``.
* ``sigma_d`` is level-relative: relative to the set-point (``q``) or to the settled head (``H``), not to
  a step size (a disturbance has none).
* The step size of a settling-time window is the set-point step ``|r_after - r_before|``.
* Table 3's start-up window (``sigma_p``) ends at the loop's own first set-point change or at the
  disturbance, whichever comes first (the paper: 'from 0 s until the output reaches the set value'); the
  start-up row of the per-step table ends at the next event of any loop, like every step window.
* A loop whose flow starts at its set-point has no start-up step: its ``sigma_p_q[i]`` is NaN (likewise
  ``sigma_p_H`` if the head does not move over the start-up window); a loop whose set-point is zero in the
  disturbance window has ``sigma_d_q[i]`` = NaN. Maxima skip NaN.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = [
    "STEP_COLUMNS",
    "SUMMARY_COLUMNS",
    "Table3Spec",
    "cumulative_control_change",
    "deviation_pct",
    "iae",
    "meter_noise_sigma",
    "overshoot_pct",
    "robust_sigma",
    "run_metrics",
    "settling_time",
    "step_events",
    "step_metrics",
    "step_table",
    "table3",
]

#: The Table 3 columns of :func:`table3`, in order (followed by ``t_s_max, t_s_settled, t_s_steps, Lu_first``
#: and the per-loop columns).
SUMMARY_COLUMNS: tuple[str, ...] = ("sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "sum_Lu", "IAE")
_EXTRA = ("t_s_max", "t_s_settled", "t_s_steps", "Lu_first")
_PER_LOOP = ("sigma_p_q", "sigma_d_q", "t_s", "IAE")
_EVENT_TOL = 1e-12
_WINDOW_TOL = 1e-9
_SETPOINT_RE = re.compile(r"^r\[(\d+)\]$")


# ---------------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------------
def _as_1d(name: str, x) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric: {exc}") from exc
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D: expected ndim 1, got ndim {a.ndim} (shape {a.shape})")
    if a.size == 0:
        raise ValueError(f"{name} is empty: expected at least 1 sample, got 0")
    bad = ~np.isfinite(a)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{name} must be finite: expected finite values, got {a[k]} at index {k} ({int(bad.sum())} non-finite)"
        )
    return a


def _time(t, name: str = "t") -> np.ndarray:
    t = _as_1d(name, t)
    if t.size > 1:
        dt = np.diff(t)
        if not (dt > 0).all():
            k = int(np.flatnonzero(dt <= 0)[0])
            raise ValueError(
                f"{name} must be strictly increasing: expected {name}[{k + 1}] > {name}[{k}], got {t[k + 1]} <= {t[k]}"
            )
    return t


def _signal(name: str, y, t: np.ndarray) -> np.ndarray:
    y = _as_1d(name, y)
    if y.size != t.size:
        raise ValueError(f"{name} and t must have the same length: expected {t.size}, got {y.size}")
    return y


def _signal_or_scalar(name: str, y, t: np.ndarray) -> np.ndarray:
    if np.ndim(y) == 0:
        return np.full(t.size, _scalar(name, y))
    return _signal(name, y, t)


def _scalar(name: str, x) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number: got {x!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite: got {v}")
    return v


def _bound(name: str, x, default: float) -> float:
    if x is None:
        return default
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number or None: got {x!r}") from exc
    if math.isnan(v):
        raise ValueError(f"{name} must not be NaN")
    return v


def _window(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Boolean mask of the samples with ``t0 <= t < t1`` (up to the tolerance), never empty."""
    if not t1 > t0:
        raise ValueError(f"empty window: expected t1 > t0, got t0={t0}, t1={t1}")
    tol = _WINDOW_TOL * float(np.min(np.diff(t))) if t.size > 1 else 0.0
    mask = (t >= t0 - tol) & (t < t1 - tol)
    if not mask.any():
        raise ValueError(
            f"empty window: expected at least one sample with t0 <= t < t1, got none for t0={t0}, t1={t1} "
            f"(t spans [{t[0]}, {t[-1]}])"
        )
    return mask


def _step(y_start, y_target) -> tuple[float, float, float]:
    y_start, y_target = _scalar("y_start", y_start), _scalar("y_target", y_target)
    step = y_target - y_start
    if step == 0.0:
        raise ValueError(f"y_start and y_target must differ (the step size is zero): got both = {y_start}")
    return y_start, y_target, step


# ---------------------------------------------------------------------------------------------------
# low-level metrics
# ---------------------------------------------------------------------------------------------------
def overshoot_pct(t, y, t0: float, t1: float, y_start: float, y_target: float) -> float:
    """Percentage overshoot of a step response (the paper's sigma_p, Table 3).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times (s), strictly increasing.
    y : array_like, shape (n,)
        Response (any unit, e.g. m^3/h or m).
    t0, t1 : float
        Window ``t0 <= t < t1`` (s); ``t1`` may be ``inf``.
    y_start, y_target : float
        Value before the step and its target (unit of ``y``); they must differ.

    Returns
    -------
    float
        ``100 * max(0, max s*(y - y_target)) / |y_target - y_start|`` (%), ``s = sign(y_target - y_start)``:
        for a downward step the overshoot is how far ``y`` goes below the target. 0 if ``y`` never passes
        the target.

    Raises
    ------
    ValueError
        Mismatched lengths, non-finite values, an empty window or ``y_start == y_target``.
    """
    t = _time(t)
    y = _signal("y", y, t)
    _, y_target, step = _step(y_start, y_target)
    w = _window(t, _bound("t0", t0, -math.inf), _bound("t1", t1, math.inf))
    excess = float(np.max(math.copysign(1.0, step) * (y[w] - y_target)))
    return 100.0 * max(0.0, excess) / abs(step)


def settling_time(
    t, y, t0: float, t1: float, y_start: float, y_target: float, band: float = 0.02, band_min: float = 0.0
) -> float:
    """Settling time of a step response (the paper's t_s, Table 3).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times (s), strictly increasing.
    y : array_like, shape (n,)
        Response (unit of ``y_target``).
    t0 : float
        Instant of the step (s), start of the window; finite.
    t1 : float
        End of the window ``t0 <= t < t1`` (s); may be ``inf``.
    y_start, y_target : float
        Value before the step and its target; they must differ.
    band : float, default 0.02
        Half-width of the settling band as a fraction of the step size ``|y_target - y_start|``
        (the paper does not state its band; 2 % is our choice).
    band_min : float, default 0.0
        Smallest half-width of the band (unit of ``y``), e.g. a multiple of the measurement noise; the band
        is ``max(band * |y_target - y_start|, band_min)``.

    Returns
    -------
    float
        ``t_k - t0`` (s) for the first sample ``t_k`` of the window from which ``|y - y_target| <= half-width``
        holds up to the end of the window; NaN if ``y`` is outside the band at the last sample of the window
        (it has not settled).

    Raises
    ------
    ValueError
        Mismatched lengths, non-finite values, an empty window, ``band <= 0``, ``band_min < 0`` or
        ``y_start == y_target``.
    """
    t = _time(t)
    y = _signal("y", y, t)
    _, y_target, step = _step(y_start, y_target)
    band = _scalar("band", band)
    if band <= 0.0:
        raise ValueError(f"band must be positive: got {band}")
    band_min = _scalar("band_min", band_min)
    if band_min < 0.0:
        raise ValueError(f"band_min must be >= 0: got {band_min}")
    t0 = _scalar("t0", t0)
    w = _window(t, t0, _bound("t1", t1, math.inf))
    return _settling(t[w], y[w], t0, y_target, max(band * abs(step), band_min))


def _settling(tw: np.ndarray, yw: np.ndarray, t0: float, y_target: float, half_width: float) -> float:
    inside = np.abs(yw - y_target) <= half_width
    if not inside[-1]:
        return math.nan
    outside = np.flatnonzero(~inside)
    k = int(outside[-1]) + 1 if outside.size else 0
    return float(tw[k] - t0)


def deviation_pct(t, y, t0: float, t1: float, y_ref) -> float:
    """Largest level-relative deviation in a window (the paper's sigma_d after a disturbance, Table 3).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times (s), strictly increasing.
    y : array_like, shape (n,)
        Signal (e.g. layer flow in m^3/h or head in m).
    t0, t1 : float
        Window ``t0 <= t < t1`` (s); ``t1`` may be ``inf``.
    y_ref : float or array_like, shape (n,)
        Reference level (unit of ``y``), non-zero in the window; an array is compared sample by sample
        (e.g. a piecewise-constant set-point).

    Returns
    -------
    float
        ``100 * max |y - y_ref| / |y_ref|`` over the window (%).

    Raises
    ------
    ValueError
        Mismatched lengths, non-finite values, an empty window or ``y_ref == 0`` in the window.
    """
    t = _time(t)
    y = _signal("y", y, t)
    ref = _signal_or_scalar("y_ref", y_ref, t)
    w = _window(t, _bound("t0", t0, -math.inf), _bound("t1", t1, math.inf))
    rw = ref[w]
    if (rw == 0.0).any():
        raise ValueError("y_ref must be non-zero in the window (the deviation is relative to it): got 0")
    return 100.0 * float(np.max(np.abs(y[w] - rw) / np.abs(rw)))


def cumulative_control_change(u, u0=None) -> float:
    """Cumulative control change, the paper's sum L_u (Table 3).

    Parameters
    ----------
    u : array_like, shape (n_samples,) or (n_samples, N)
        Applied control (nozzle opening, fraction 0..1), one column per loop.
    u0 : float or array_like, shape (N,), optional
        The openings before the first sample (the initial openings). Given, the first move
        ``|u[0] - u0|`` counts; None: only the changes between samples.

    Returns
    -------
    float
        ``sum_k sum_i |u[k, i] - u[k-1, i]|`` with ``u[-1] = u0`` (opening fraction); without ``u0`` the sum
        starts at ``k = 1`` (0 for a single sample).

    Raises
    ------
    ValueError
        ``u`` empty, not 1-D or 2-D, or not finite; ``u0`` of the wrong length or not finite.
    """
    try:
        a = np.asarray(u, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"u must be numeric: {exc}") from exc
    if a.ndim not in (1, 2):
        raise ValueError(f"u must be 1-D or 2-D (n_samples[, N]): expected ndim 1 or 2, got ndim {a.ndim}")
    if a.shape[0] == 0 or a.size == 0:
        raise ValueError(f"u is empty: expected at least 1 sample, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"u must be finite: expected finite values, got {int((~np.isfinite(a)).sum())} non-finite")
    if u0 is not None:
        try:
            first = np.asarray(u0, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"u0 must be numeric: {exc}") from exc
        width = 1 if a.ndim == 1 else a.shape[1]
        if first.size != width or first.ndim > 1:
            raise ValueError(f"u0 must have one value per loop: expected {width}, got shape {first.shape}")
        if not np.isfinite(first).all():
            raise ValueError(f"u0 must be finite: got {first.tolist()}")
        a = np.concatenate([first.reshape((1,) if a.ndim == 1 else (1, width)), a], axis=0)
    return float(np.sum(np.abs(np.diff(a, axis=0))))


def iae(t, y, r, t0: float | None = None, t1: float | None = None) -> float:
    """Integral of the absolute error ``|r - y|`` (IAE, Table 3).

    The integral is exact for the zero-order-hold (sample-and-hold) reconstruction of the samples: the error
    at sample ``k`` is held over ``[t_k, t_{k+1})`` (rectangle rule with the sample spacing,
    ``sum_k |e_k| (t_{k+1} - t_k)``), clipped to ``[max(t0, t_first), min(t1, t_last)]``. The last sample
    only starts a period beyond the data and adds nothing; a window starting between two samples holds
    the earlier sample's error up to the next one. For an error ramp ``e = t`` sampled at ``k*te`` over
    ``[0, T]`` this gives ``T^2/2 - T*te/2``.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times (s), strictly increasing.
    y : array_like, shape (n,)
        Controlled variable (e.g. m^3/h).
    r : float or array_like, shape (n,)
        Set-point (unit of ``y``).
    t0, t1 : float or None
        Integration window (s); None: the first / last sample.

    Returns
    -------
    float
        IAE (unit of ``y`` times s, e.g. m^3/h * s).

    Raises
    ------
    ValueError
        Mismatched lengths, non-finite values or no sample with ``t0 <= t < t1``.
    """
    t = _time(t)
    y = _signal("y", y, t)
    r = _signal_or_scalar("r", r, t)
    lo_b, hi_b = _bound("t0", t0, -math.inf), _bound("t1", t1, math.inf)
    _window(t, lo_b, hi_b)
    a, b = max(lo_b, t[0]), min(hi_b, t[-1])
    e = np.abs(r - y)
    width = np.clip(np.minimum(t[1:], b) - np.maximum(t[:-1], a), 0.0, None)
    return float(np.sum(e[:-1] * width))


def step_events(t, r) -> list[tuple[float, float, float]]:
    """Instants where a piecewise-constant set-point changes.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times (s), strictly increasing.
    r : array_like, shape (n,)
        Set-point (e.g. m^3/h).

    Returns
    -------
    list of (float, float, float)
        ``(t_change, r_before, r_after)``, one per change: ``t_change`` is the first sample with a new value
        (``|r[k] - r[k-1]| > 1e-12``). Changes on consecutive samples (a ramp) form one change, from the value
        before the first to the value after the last; one that ends where it started is no change.

    Raises
    ------
    ValueError
        Mismatched lengths or non-finite values.
    """
    t = _time(t)
    r = _signal("r", r, t)
    ks = np.flatnonzero(np.abs(np.diff(r)) > _EVENT_TOL)
    events = []
    j = 0
    while j < ks.size:
        first = last = int(ks[j])
        while j + 1 < ks.size and ks[j + 1] == last + 1:
            j += 1
            last = int(ks[j])
        if abs(r[last + 1] - r[first]) > _EVENT_TOL:
            events.append((float(t[first + 1]), float(r[first]), float(r[last + 1])))
        j += 1
    return events


def robust_sigma(x) -> float:
    """Robust standard deviation: ``1.4826 * median(|x - median(x)|)`` (the normal-consistent MAD).

    Parameters
    ----------
    x : array_like, shape (n,)
        Samples (any unit); at least one.

    Returns
    -------
    float
        The estimate (unit of ``x``): the standard deviation for Gaussian samples, insensitive to a minority
        of outliers (e.g. the samples of a transient).

    Raises
    ------
    ValueError
        ``x`` empty, not 1-D or not finite.
    """
    a = _as_1d("x", x)
    return float(1.4826 * np.median(np.abs(a - np.median(a))))


# ---------------------------------------------------------------------------------------------------
# table level
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Table3Spec:
    """How the Table 3 metrics and the per-step table are taken from a run.

    Attributes
    ----------
    disturbance_time_s : float or None, default 450.0
        Instant of the disturbance (s); None (or outside the run): no ``sigma_d`` (NaN).
    disturbance_end_s : float or None, default None
        End of the ``sigma_d`` window (s); None: the next set-point change of any loop after the
        disturbance, or the end of the run. Both instants end step windows.
    settling_band : float, default 0.02
        Settling band as a fraction of the step size (2 %). The paper does not state its band; this is our
        choice.
    startup_end_s : float or None, default None
        End of the start-up (``sigma_p``) window (s), for all loops; None: per loop, the first set-point
        change of that loop or the disturbance, whichever comes first, or the end of the run.
    noise_k : float, default 2.0
        The settling band is at least ``noise_k`` meter noise standard deviations wide (half-width).
    noise_sigma : float, tuple of float or None, default None
        Meter noise standard deviation per loop (m^3/h; a scalar: every loop); None: estimated from the run
        (robust standard deviation of ``y_meas[i] - q[i]`` over the fresh samples; 0 without ``y_meas``).
    count_first_move : bool, default True
        ``sum_Lu`` counts the first move from the initial openings (False: only the changes between samples,
        as in earlier versions, for comparison).
    """

    disturbance_time_s: float | None = 450.0
    disturbance_end_s: float | None = None
    settling_band: float = 0.02
    startup_end_s: float | None = None
    noise_k: float = 2.0
    noise_sigma: float | tuple[float, ...] | None = None
    count_first_move: bool = True

    def __post_init__(self):
        for name in ("disturbance_time_s", "disturbance_end_s", "startup_end_s"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(float(v)):
                raise ValueError(f"Table3Spec.{name} must be finite or None: got {v}")
        band = float(self.settling_band)
        if not (math.isfinite(band) and band > 0.0):
            raise ValueError(f"Table3Spec.settling_band must be a positive fraction: got {self.settling_band}")
        k = self.noise_k
        if isinstance(k, bool) or not isinstance(k, int | float) or not (math.isfinite(k) and k >= 0.0):
            raise ValueError(f"Table3Spec.noise_k must be a finite number >= 0: got {k!r}")
        if self.noise_sigma is not None:
            values = self.noise_sigma if isinstance(self.noise_sigma, tuple | list) else (self.noise_sigma,)
            if len(values) == 0:
                raise ValueError("Table3Spec.noise_sigma must not be empty: give a number, one per loop, or None")
            for v in values:
                if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v >= 0.0):
                    raise ValueError(f"Table3Spec.noise_sigma must be finite numbers >= 0 m^3/h: got {v!r}")
            if isinstance(self.noise_sigma, list):
                object.__setattr__(self, "noise_sigma", tuple(self.noise_sigma))
        if not isinstance(self.count_first_move, bool):
            raise ValueError(f"Table3Spec.count_first_move must be True or False: got {self.count_first_move!r}")
        if self.disturbance_end_s is not None:
            if self.disturbance_time_s is None:
                raise ValueError("Table3Spec.disturbance_end_s needs disturbance_time_s: got None")
            if not self.disturbance_end_s > self.disturbance_time_s:
                raise ValueError(
                    f"Table3Spec.disturbance_end_s must be after disturbance_time_s: got "
                    f"{self.disturbance_end_s} <= {self.disturbance_time_s}"
                )


#: Columns of :func:`step_metrics` (``step_table`` puts ``controller`` first).
STEP_COLUMNS: tuple[str, ...] = (
    "layer",
    "kind",
    "step_time_s",
    "window_end_s",
    "from",
    "to",
    "overshoot_pct",
    "settling_time_s",
    "settled",
    "IAE",
    "band",
    "band_pct",
    "noise_sigma",
)


def _loop_count(df: pd.DataFrame) -> int:
    idx = sorted(int(m.group(1)) for c in df.columns if (m := _SETPOINT_RE.match(str(c))))
    if not idx:
        raise ValueError(
            f"results table has no set-point column: expected 'r[1]', 'r[2]', ..., got columns {list(df.columns)}"
        )
    n = idx[-1]
    gaps = [f"r[{i}]" for i in range(1, n + 1) if i not in idx]
    if gaps:
        raise ValueError(f"results table is missing column(s) {gaps}: set-points must be r[1]..r[{n}]")
    return n


def _column(df: pd.DataFrame, name: str) -> np.ndarray:
    return _as_1d(f"column {name!r}", df[name].to_numpy(dtype=float))


def _nanmax(values) -> float:
    v = np.asarray(list(values), dtype=float)
    v = v[~np.isnan(v)]
    return float(np.max(v)) if v.size else math.nan


def _last_in(t: np.ndarray, y: np.ndarray, t0: float, t1: float) -> float:
    return float(y[_window(t, t0, t1)][-1])


def _require(df: pd.DataFrame, required: list[str]) -> None:
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"df must be a pandas DataFrame: got {type(df).__name__}")
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise ValueError(f"results table is missing column(s) {missing}: expected {required}")


def meter_noise_sigma(df: pd.DataFrame) -> np.ndarray:
    """Flow meter noise of a run, per loop, estimated from the measured-minus-true flow.

    Parameters
    ----------
    df : pandas.DataFrame
        Results table with ``r[i]`` and ``q[i]`` (m^3/h); ``y_meas[i]`` (m^3/h) and ``anom.held`` are used if
        present.

    Returns
    -------
    numpy.ndarray, shape (N,)
        :func:`robust_sigma` of ``y_meas[i] - q[i]`` over the samples received fresh (``anom.held == 0``, all
        samples without that column), m^3/h; 0 for a loop without ``y_meas[i]``. Quantisation and a
        measurement delay are included (the delay only while the flow moves, which the robust estimate
        largely ignores).

    Raises
    ------
    ValueError
        Missing ``r[i]``/``q[i]`` columns or non-finite values.
    """
    n = _loop_count(df) if isinstance(df, pd.DataFrame) else 0
    _require(df, [f"q[{i}]" for i in range(1, n + 1)])
    fresh = np.ones(len(df), dtype=bool)
    if "anom.held" in df.columns:
        fresh = _column(df, "anom.held") == 0.0
    out = np.zeros(n)
    for i in range(1, n + 1):
        if f"y_meas[{i}]" in df.columns and fresh.any():
            e = _column(df, f"y_meas[{i}]") - _column(df, f"q[{i}]")
            out[i - 1] = robust_sigma(e[fresh])
    return out


class _Run:
    """The columns of one run that the metrics need, validated once."""

    def __init__(self, df: pd.DataFrame, spec: Table3Spec, need_u: bool) -> None:
        n = _loop_count(df) if isinstance(df, pd.DataFrame) else 0
        loops = range(1, n + 1)
        required = ["time", *(f"{v}[{i}]" for v in ("r", "q", *(("u",) if need_u else ())) for i in loops)]
        if need_u:
            required.append("H")
        _require(df, required)
        self.n = n
        self.t = _time(_column(df, "time"), "column 'time'")
        self.r = {i: _column(df, f"r[{i}]") for i in loops}
        self.q = {i: _column(df, f"q[{i}]") for i in loops}
        self.events = {i: step_events(self.t, self.r[i]) for i in loops}
        self.change_times = sorted({e[0] for i in loops for e in self.events[i]})
        t = self.t
        td = spec.disturbance_time_s
        self.disturbed = td is not None and t[0] <= td <= t[-1]
        extra = [float(x) for x in (td, spec.disturbance_end_s) if x is not None and t[0] < x <= t[-1]]
        self.boundaries = sorted({*self.change_times, *extra})
        self.t_end = float(t[-1] + (t[-1] - t[-2])) if t.size > 1 else float(t[-1])
        if spec.noise_sigma is None:
            self.sigma = meter_noise_sigma(df)
        else:
            s = spec.noise_sigma if isinstance(spec.noise_sigma, tuple) else (spec.noise_sigma,) * n
            if len(s) != n:
                raise ValueError(f"Table3Spec.noise_sigma must have one value per loop: expected {n}, got {len(s)}")
            self.sigma = np.asarray(s, dtype=float)

    def next_boundary(self, after: float) -> float:
        return min((b for b in self.boundaries if b > after), default=math.inf)


def _step_rows(run: _Run, spec: Table3Spec) -> list[dict]:
    t = run.t
    rows = []
    for i in range(1, run.n + 1):
        q, r = run.q[i], run.r[i]
        steps = [("set-point", tc, rb, ra) for tc, rb, ra in run.events[i]]
        q0, r0 = float(q[0]), float(r[0])
        if q0 != r0:
            steps.insert(0, ("start-up", float(t[0]), q0, r0))
        for kind, tc, y0, yt in steps:
            t1 = run.next_boundary(tc)
            w = _window(t, tc, t1)
            half = max(spec.settling_band * abs(yt - y0), spec.noise_k * float(run.sigma[i - 1]))
            ts = _settling(t[w], q[w], tc, yt, half)
            rows.append(
                {
                    "layer": i,
                    "kind": kind,
                    "step_time_s": tc,
                    "window_end_s": min(t1, run.t_end),
                    "from": y0,
                    "to": yt,
                    "overshoot_pct": overshoot_pct(t, q, tc, t1, y0, yt),
                    "settling_time_s": ts,
                    "settled": not math.isnan(ts),
                    "IAE": iae(t, q, r, tc, t1),
                    "band": half,
                    "band_pct": 100.0 * half / abs(yt - y0),
                    "noise_sigma": float(run.sigma[i - 1]),
                }
            )
    rows.sort(key=lambda row: (row["step_time_s"], row["layer"]))
    return rows


def _step_frame(rows: list[dict]) -> pd.DataFrame:
    frame = pd.DataFrame(rows, columns=list(STEP_COLUMNS))
    return frame.astype({"layer": int, "kind": str, "settled": bool}) if rows else frame


def step_metrics(df: pd.DataFrame, spec: Table3Spec = Table3Spec()) -> pd.DataFrame:
    """Overshoot, settling time and IAE of every step of every loop of one run (the per-step table).

    Parameters
    ----------
    df : pandas.DataFrame
        Results table of the run: ``time`` (s), ``r[i]`` and ``q[i]`` (m^3/h) for ``i = 1..N``; ``y_meas[i]``
        and ``anom.held`` for the noise estimate; other columns are ignored.
    spec : Table3Spec
        Event instants, settling band and noise allowance.

    Returns
    -------
    pandas.DataFrame
        One row per step (:data:`STEP_COLUMNS`), ordered by step time, then layer: ``layer`` (1-based),
        ``kind`` ("start-up" or "set-point"), ``step_time_s`` and ``window_end_s`` (s), ``from`` and ``to``
        (m^3/h), ``overshoot_pct`` (% of the step), ``settling_time_s`` (s after the step, NaN if not
        settled), ``settled`` (bool), ``IAE`` (m^3/h * s, over the window), ``band`` (half-width used, m^3/h),
        ``band_pct`` (% of the step) and ``noise_sigma`` (meter noise used, m^3/h). The definitions are in
        the module docstring.

    Raises
    ------
    ValueError
        Missing columns (named in the message), non-finite or non-increasing times, non-finite values.
    """
    return _step_frame(_step_rows(_Run(df, spec, need_u=False), spec))


def step_table(runs: Mapping[str, pd.DataFrame], spec: Table3Spec = Table3Spec()) -> pd.DataFrame:
    """The per-step table of several runs: :func:`step_metrics` of each, with a ``controller`` column first.

    Parameters
    ----------
    runs : Mapping of str to pandas.DataFrame
        Results table of each run, keyed by the run's name (the controller).
    spec : Table3Spec
        The same for all runs.

    Returns
    -------
    pandas.DataFrame
        Columns ``controller`` and :data:`STEP_COLUMNS`; the runs in the mapping's order.

    Raises
    ------
    ValueError
        No runs, or a run's table is invalid (the message names the run).
    """
    if len(runs) == 0:
        raise ValueError("runs is empty: expected at least one results table, got 0")
    frames = []
    for name, df in runs.items():
        try:
            frames.append(step_metrics(df, spec).assign(controller=str(name)))
        except ValueError as exc:
            raise ValueError(f"run {name!r}: {exc}") from exc
    table = pd.concat(frames, ignore_index=True)
    return table[["controller", *STEP_COLUMNS]]


def _initial_openings(df: pd.DataFrame, n: int, initial_openings) -> np.ndarray | None:
    if initial_openings is not None:
        u0 = np.asarray(initial_openings, dtype=float).reshape(-1)
        if u0.size != n or not np.isfinite(u0).all():
            raise ValueError(f"initial_openings must be {n} finite openings (one per loop): got {initial_openings!r}")
        return u0
    cols = [f"beta_act[{i}]" for i in range(1, n + 1)]
    if all(c in df.columns for c in cols):
        return np.array([_column(df, c)[0] for c in cols])
    return None


def run_metrics(df: pd.DataFrame, spec: Table3Spec = Table3Spec(), initial_openings=None) -> dict[str, float]:
    """Table 3 metrics of one run.

    Parameters
    ----------
    df : pandas.DataFrame
        Results table of the run: ``time`` (s), ``r[i]``, ``q[i]`` (m^3/h), ``u[i]`` (fraction) for
        ``i = 1..N``, and ``H`` (m); ``beta_act[i]`` (the initial openings at the first sample), ``y_meas[i]``
        and ``anom.held`` (the noise estimate) if present; other columns are ignored.
    spec : Table3Spec
        Windows, settling band, noise allowance and whether the first move counts.
    initial_openings : array_like, shape (N,), optional
        The openings before the first sample (fraction); default ``beta_act[i]`` at the first sample.
        Needed when ``spec.count_first_move``.

    Returns
    -------
    dict of str to float
        ``sigma_p_q`` (%, max over loops), ``sigma_p_H`` (%), ``sigma_d_q`` (%, max over loops),
        ``sigma_d_H`` (%), ``t_s`` (s, mean over the settled set-point steps of all loops), ``t_s_max`` (s),
        ``t_s_settled`` and ``t_s_steps`` (how many set-point steps settled, of how many), ``sum_Lu`` (opening
        fraction), ``Lu_first`` (the first move, NaN if the initial openings are unknown), ``IAE`` (m^3/h * s,
        sum over loops), then per loop ``i``: ``sigma_p_q[i]``, ``sigma_d_q[i]``, ``t_s[i]`` (mean over the
        loop's settled steps, NaN if none) and ``IAE[i]``. The definitions are in the module docstring.

    Raises
    ------
    ValueError
        Missing columns (named in the message), non-finite or non-increasing times, non-finite values,
        unknown initial openings while ``spec.count_first_move``.
    """
    run = _Run(df, spec, need_u=True)
    n, t = run.n, run.t
    loops = range(1, n + 1)
    r, q = run.r, run.q
    u = np.column_stack([_column(df, f"u[{i}]") for i in loops])
    H = _column(df, "H")
    t_first = float(t[0])
    td = spec.disturbance_time_s
    events = run.events

    out: dict[str, float] = {}
    per: dict[str, float] = {}

    # start-up overshoot: the paper's sigma_p, window per loop (module docstring)
    startup_end = {}
    for i in loops:
        if spec.startup_end_s is not None:
            startup_end[i] = float(spec.startup_end_s)
        else:
            first = events[i][0][0] if events[i] else math.inf
            startup_end[i] = min(first, float(td) if run.disturbed and td > t_first else math.inf)
        y0, yt = float(q[i][0]), float(r[i][0])
        per[f"sigma_p_q[{i}]"] = math.nan if y0 == yt else overshoot_pct(t, q[i], t_first, startup_end[i], y0, yt)
    end_H = min(startup_end.values())
    H0, H_end = float(H[0]), _last_in(t, H, t_first, end_H)
    out["sigma_p_q"] = _nanmax(per[f"sigma_p_q[{i}]"] for i in loops)
    out["sigma_p_H"] = math.nan if H0 == H_end else overshoot_pct(t, H, t_first, end_H, H0, H_end)

    # deviation after the disturbance
    if run.disturbed:
        if spec.disturbance_end_s is not None:
            d_end = float(spec.disturbance_end_s)
        else:
            d_end = min((b for b in run.change_times if b > td), default=math.inf)
        w = _window(t, td, d_end)
        for i in loops:
            zero = (r[i][w] == 0.0).any()
            per[f"sigma_d_q[{i}]"] = math.nan if zero else deviation_pct(t, q[i], td, d_end, r[i])
        H_ref = _last_in(t, H, td, d_end)
        out["sigma_d_q"] = _nanmax(per[f"sigma_d_q[{i}]"] for i in loops)
        out["sigma_d_H"] = math.nan if H_ref == 0.0 else deviation_pct(t, H, td, d_end, H_ref)
    else:
        per.update({f"sigma_d_q[{i}]": math.nan for i in loops})
        out["sigma_d_q"] = out["sigma_d_H"] = math.nan

    # settling time: the set-point rows of the per-step table
    steps = [row for row in _step_rows(run, spec) if row["kind"] == "set-point"]
    settled = [row["settling_time_s"] for row in steps if row["settled"]]
    out["t_s"] = float(np.mean(settled)) if settled else math.nan
    out["t_s_max"] = float(np.max(settled)) if settled else math.nan
    out["t_s_settled"] = float(len(settled))
    out["t_s_steps"] = float(len(steps))
    for i in loops:
        ts_i = [row["settling_time_s"] for row in steps if row["layer"] == i and row["settled"]]
        per[f"t_s[{i}]"] = float(np.mean(ts_i)) if ts_i else math.nan

    u0 = _initial_openings(df, n, initial_openings)
    if spec.count_first_move and u0 is None:
        raise ValueError(
            f"the initial openings are unknown: the results table has no {[f'beta_act[{i}]' for i in loops]} "
            "columns; pass initial_openings=..., or Table3Spec(count_first_move=False) to leave the first move out"
        )
    out["sum_Lu"] = cumulative_control_change(u, u0 if spec.count_first_move else None)
    out["Lu_first"] = math.nan if u0 is None else float(np.sum(np.abs(u[0] - u0)))
    for i in loops:
        per[f"IAE[{i}]"] = iae(t, q[i], r[i])
    out["IAE"] = float(sum(per[f"IAE[{i}]"] for i in loops))

    for key in _PER_LOOP:
        out.update({f"{key}[{i}]": per[f"{key}[{i}]"] for i in loops})
    return out


def table3(runs: Mapping[str, pd.DataFrame], spec: Table3Spec = Table3Spec(), initial_openings=None) -> pd.DataFrame:
    """The paper's Table 3: one row of :func:`run_metrics` per run.

    Parameters
    ----------
    runs : Mapping of str to pandas.DataFrame
        Results table of each run, keyed by the run's name (the controller, e.g. ``"PID"``, ``"MPC"``).
    spec : Table3Spec
        Windows, settling band and noise allowance, the same for all runs.
    initial_openings : array_like, optional
        The openings before the first sample, the same for all runs; default: each run's ``beta_act[i]`` at
        its first sample.

    Returns
    -------
    pandas.DataFrame
        Index: the run names (in the mapping's order, index name ``"run"``). Columns: ``sigma_p_q, sigma_p_H,
        sigma_d_q, sigma_d_H, t_s, sum_Lu, IAE`` (:data:`SUMMARY_COLUMNS`), then ``t_s_max, t_s_settled,
        t_s_steps, Lu_first``, then the per-loop columns ``sigma_p_q[i]``, ``sigma_d_q[i]``, ``t_s[i]``,
        ``IAE[i]`` for ``i`` up to the largest loop count of the runs (NaN for a run with fewer loops).

    Raises
    ------
    ValueError
        No runs, or a run's table is invalid (the message names the run).
    """
    if len(runs) == 0:
        raise ValueError("runs is empty: expected at least one results table, got 0")
    rows = {}
    for name, df in runs.items():
        try:
            rows[name] = run_metrics(df, spec, initial_openings)
        except ValueError as exc:
            raise ValueError(f"run {name!r}: {exc}") from exc
    n = max(_loop_count(df) for df in runs.values())
    columns = [*SUMMARY_COLUMNS, *_EXTRA, *(f"{k}[{i}]" for k in _PER_LOOP for i in range(1, n + 1))]
    table = pd.DataFrame.from_dict(rows, orient="index").reindex(columns=columns).astype(float)
    table.index.name = "run"
    return table
