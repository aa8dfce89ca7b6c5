"""The low-level metrics of :mod:`cosim.metrics` on plain arrays: overshoot, settling time, deviation, cumulative
control change, IAE, set-point events and the robust noise estimate (the definitions are in the package
docstring), and the checks of their inputs.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "cumulative_control_change",
    "deviation_pct",
    "iae",
    "overshoot_pct",
    "robust_sigma",
    "settling_time",
    "step_events",
]

_EVENT_TOL = 1e-12
_WINDOW_TOL = 1e-9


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
