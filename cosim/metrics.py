"""Performance metrics of a closed-loop run, as compared in the paper's Table 3.

Pure functions on numpy arrays and on the results table of one run (no I/O, no plotting).

The results table
-----------------
One :class:`pandas.DataFrame` per run, one row per sample: ``time`` (s), and per loop ``i = 1..N``
(FMI-style 1-based names) ``r[i]`` set-point (m^3/h), ``q[i]`` layer flow (m^3/h), ``u[i]`` applied nozzle
opening (fraction 0..1), plus ``H`` pump head (m). Other columns are ignored. ``N`` is found from the
``r[i]`` columns.

Definitions
-----------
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
    For every set-point step of a loop (not the start-up), the time from the step until ``q[i]`` enters
    ``r_after +/- band * |r_after - r_before|`` for good, the window ending at the next event
    (:func:`settling_time`); NaN if the flow is outside the band at the end of the window.
``sum L_u`` (cumulative control change, opening fraction)
    ``sum_k sum_i |u_i[k] - u_i[k-1]|`` (:func:`cumulative_control_change`).
``IAE`` (m^3/h * s)
    ``integral |r - q| dt`` of the zero-order-hold (sample-and-hold) signals (:func:`iae`).

Choices that are ours (the paper does not state them)
-----------------------------------------------------
* The settling band: 2 % of the step size by default (:attr:`Table3Spec.settling_band`).
* The aggregation over loops: the maximum for overshoots and deviations (``sigma_p_q``, ``sigma_d_q``),
  the mean over all set-point steps of all loops for the settling time (``t_s``; ``t_s_max`` is the
  maximum), the sum for ``IAE`` and ``sum_Lu``.
* ``sigma_d`` is level-relative: relative to the set-point (``q``) or to the settled head (``H``), not to
  a step size (a disturbance has none).
* The step size of a settling-time window is the set-point step ``|r_after - r_before|``.
* "Events" that end the windows are the set-point changes of any loop and the disturbance instant: a
  start-up window ends at the loop's first set-point change or at the disturbance, whichever comes first;
  a settling-time window ends at the next set-point change of any loop or at the disturbance.
* A loop whose flow starts at its set-point has no start-up step: its ``sigma_p_q[i]`` is NaN (likewise
  ``sigma_p_H`` if the head does not move over the start-up window); a loop whose set-point is zero in the
  disturbance window has ``sigma_d_q[i]`` = NaN. Maxima skip NaN; the settling-time mean does not (a step
  that does not settle makes ``t_s`` NaN).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = [
    "SUMMARY_COLUMNS",
    "Table3Spec",
    "cumulative_control_change",
    "deviation_pct",
    "iae",
    "overshoot_pct",
    "run_metrics",
    "settling_time",
    "step_events",
    "table3",
]

#: The Table 3 columns of :func:`table3`, in order (followed by ``t_s_max`` and the per-loop columns).
SUMMARY_COLUMNS: tuple[str, ...] = ("sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "sum_Lu", "IAE")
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


def settling_time(t, y, t0: float, t1: float, y_start: float, y_target: float, band: float = 0.02) -> float:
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

    Returns
    -------
    float
        ``t_k - t0`` (s) for the first sample ``t_k`` of the window from which ``|y - y_target| <=
        band*|y_target - y_start|`` holds up to the end of the window; NaN if ``y`` is outside the band at
        the last sample of the window.

    Raises
    ------
    ValueError
        Mismatched lengths, non-finite values, an empty window, ``band <= 0`` or ``y_start == y_target``.
    """
    t = _time(t)
    y = _signal("y", y, t)
    _, y_target, step = _step(y_start, y_target)
    band = _scalar("band", band)
    if band <= 0.0:
        raise ValueError(f"band must be positive: got {band}")
    t0 = _scalar("t0", t0)
    w = _window(t, t0, _bound("t1", t1, math.inf))
    tw, yw = t[w], y[w]
    inside = np.abs(yw - y_target) <= band * abs(step)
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


def cumulative_control_change(u) -> float:
    """Cumulative control change, the paper's sum L_u (Table 3).

    Parameters
    ----------
    u : array_like, shape (n_samples,) or (n_samples, N)
        Applied control (nozzle opening, fraction 0..1), one column per loop.

    Returns
    -------
    float
        ``sum_k sum_i |u[k, i] - u[k-1, i]|`` (opening fraction); 0 for a single sample.

    Raises
    ------
    ValueError
        ``u`` empty, not 1-D or 2-D, or not finite.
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
        ``(t_change, r_before, r_after)`` for every sample ``k`` with ``|r[k] - r[k-1]| > 1e-12``;
        ``t_change = t[k]`` is the first sample with the new value.

    Raises
    ------
    ValueError
        Mismatched lengths or non-finite values.
    """
    t = _time(t)
    r = _signal("r", r, t)
    ks = np.flatnonzero(np.abs(np.diff(r)) > _EVENT_TOL)
    return [(float(t[k + 1]), float(r[k]), float(r[k + 1])) for k in ks]


# ---------------------------------------------------------------------------------------------------
# table level
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Table3Spec:
    """How the Table 3 metrics are taken from a run.

    Attributes
    ----------
    disturbance_time_s : float or None, default 450.0
        Instant of the disturbance (s); None (or outside the run): no ``sigma_d`` (NaN).
    disturbance_end_s : float or None, default None
        End of the ``sigma_d`` window (s); None: the next set-point change of any loop after the
        disturbance, or the end of the run.
    settling_band : float, default 0.02
        Settling band as a fraction of the step size (2 %). The paper does not state its band; this is our
        choice.
    startup_end_s : float or None, default None
        End of the start-up (``sigma_p``) window (s), for all loops; None: per loop, the first set-point
        change of that loop or the disturbance, whichever comes first, or the end of the run.
    """

    disturbance_time_s: float | None = 450.0
    disturbance_end_s: float | None = None
    settling_band: float = 0.02
    startup_end_s: float | None = None

    def __post_init__(self):
        for name in ("disturbance_time_s", "disturbance_end_s", "startup_end_s"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(float(v)):
                raise ValueError(f"Table3Spec.{name} must be finite or None: got {v}")
        band = float(self.settling_band)
        if not (math.isfinite(band) and band > 0.0):
            raise ValueError(f"Table3Spec.settling_band must be a positive fraction: got {self.settling_band}")
        if self.disturbance_end_s is not None:
            if self.disturbance_time_s is None:
                raise ValueError("Table3Spec.disturbance_end_s needs disturbance_time_s: got None")
            if not self.disturbance_end_s > self.disturbance_time_s:
                raise ValueError(
                    f"Table3Spec.disturbance_end_s must be after disturbance_time_s: got "
                    f"{self.disturbance_end_s} <= {self.disturbance_time_s}"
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


def run_metrics(df: pd.DataFrame, spec: Table3Spec = Table3Spec()) -> dict[str, float]:
    """Table 3 metrics of one run.

    Parameters
    ----------
    df : pandas.DataFrame
        Results table of the run: ``time`` (s), ``r[i]``, ``q[i]`` (m^3/h), ``u[i]`` (fraction) for
        ``i = 1..N``, and ``H`` (m); other columns are ignored.
    spec : Table3Spec
        Windows and settling band.

    Returns
    -------
    dict of str to float
        ``sigma_p_q`` (%, max over loops), ``sigma_p_H`` (%), ``sigma_d_q`` (%, max over loops),
        ``sigma_d_H`` (%), ``t_s`` (s, mean over all set-point steps of all loops), ``t_s_max`` (s),
        ``sum_Lu`` (opening fraction), ``IAE`` (m^3/h * s, sum over loops), then per loop ``i``:
        ``sigma_p_q[i]``, ``sigma_d_q[i]``, ``t_s[i]`` (mean over the loop's steps, NaN if none) and
        ``IAE[i]``. The definitions are in the module docstring.

    Raises
    ------
    ValueError
        Missing columns (named in the message), non-finite or non-increasing times, non-finite values.
    """
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"df must be a pandas DataFrame: got {type(df).__name__}")
    n = _loop_count(df)
    loops = range(1, n + 1)
    required = ["time", *(f"{v}[{i}]" for v in "rqu" for i in loops), "H"]
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise ValueError(f"results table is missing column(s) {missing}: expected {required}")
    t = _time(_column(df, "time"), "column 'time'")
    r = {i: _column(df, f"r[{i}]") for i in loops}
    q = {i: _column(df, f"q[{i}]") for i in loops}
    u = np.column_stack([_column(df, f"u[{i}]") for i in loops])
    H = _column(df, "H")
    t_first = float(t[0])

    events = {i: step_events(t, r[i]) for i in loops}
    change_times = sorted({e[0] for i in loops for e in events[i]})
    td = spec.disturbance_time_s
    disturbed = td is not None and t[0] <= td <= t[-1]
    boundaries = sorted({*change_times, *([float(td)] if disturbed else [])})

    def next_boundary(after: float, among) -> float:
        return min((b for b in among if b > after), default=math.inf)

    out: dict[str, float] = {}
    per: dict[str, float] = {}

    # start-up overshoot
    startup_end = {}
    for i in loops:
        if spec.startup_end_s is not None:
            startup_end[i] = float(spec.startup_end_s)
        else:
            first = events[i][0][0] if events[i] else math.inf
            startup_end[i] = min(first, float(td) if disturbed and td > t_first else math.inf)
        y0, yt = float(q[i][0]), float(r[i][0])
        per[f"sigma_p_q[{i}]"] = math.nan if y0 == yt else overshoot_pct(t, q[i], t_first, startup_end[i], y0, yt)
    end_H = min(startup_end.values())
    H0, H_end = float(H[0]), _last_in(t, H, t_first, end_H)
    out["sigma_p_q"] = _nanmax(per[f"sigma_p_q[{i}]"] for i in loops)
    out["sigma_p_H"] = math.nan if H0 == H_end else overshoot_pct(t, H, t_first, end_H, H0, H_end)

    # deviation after the disturbance
    if disturbed:
        d_end = float(spec.disturbance_end_s) if spec.disturbance_end_s is not None else next_boundary(td, change_times)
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

    # settling time of the set-point steps
    all_ts = []
    for i in loops:
        ts_i = [
            settling_time(t, q[i], tc, next_boundary(tc, boundaries), rb, ra, spec.settling_band)
            for tc, rb, ra in events[i]
        ]
        all_ts.extend(ts_i)
        per[f"t_s[{i}]"] = float(np.mean(ts_i)) if ts_i else math.nan
    out["t_s"] = float(np.mean(all_ts)) if all_ts else math.nan
    out["t_s_max"] = float(np.max(all_ts)) if all_ts else math.nan

    out["sum_Lu"] = cumulative_control_change(u)
    for i in loops:
        per[f"IAE[{i}]"] = iae(t, q[i], r[i])
    out["IAE"] = float(sum(per[f"IAE[{i}]"] for i in loops))

    for key in _PER_LOOP:
        out.update({f"{key}[{i}]": per[f"{key}[{i}]"] for i in loops})
    return out


def table3(runs: Mapping[str, pd.DataFrame], spec: Table3Spec = Table3Spec()) -> pd.DataFrame:
    """The paper's Table 3: one row of :func:`run_metrics` per run.

    Parameters
    ----------
    runs : Mapping of str to pandas.DataFrame
        Results table of each run, keyed by the run's name (the controller, e.g. ``"PID"``, ``"MPC"``).
    spec : Table3Spec
        Windows and settling band, the same for all runs.

    Returns
    -------
    pandas.DataFrame
        Index: the run names (in the mapping's order, index name ``"run"``). Columns: ``sigma_p_q, sigma_p_H,
        sigma_d_q, sigma_d_H, t_s, sum_Lu, IAE`` (:data:`SUMMARY_COLUMNS`), then ``t_s_max``, then the
        per-loop columns ``sigma_p_q[i]``, ``sigma_d_q[i]``, ``t_s[i]``, ``IAE[i]`` for ``i`` up to the largest
        loop count of the runs (NaN for a run with fewer loops).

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
            rows[name] = run_metrics(df, spec)
        except ValueError as exc:
            raise ValueError(f"run {name!r}: {exc}") from exc
    n = max(_loop_count(df) for df in runs.values())
    columns = [*SUMMARY_COLUMNS, "t_s_max", *(f"{k}[{i}]" for k in _PER_LOOP for i in range(1, n + 1))]
    table = pd.DataFrame.from_dict(rows, orient="index").reindex(columns=columns).astype(float)
    table.index.name = "run"
    return table
