"""The table level of :mod:`cosim.metrics`: Table 3 of one run and of several (:func:`run_metrics`,
:func:`table3`), the per-step table (:func:`step_metrics`, :func:`step_table`), the meter-noise estimate of a
run and :class:`Table3Spec`, on the results tables of the runs (the definitions are in the package docstring).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ._signals import (
    _as_1d,
    _settling,
    _time,
    _window,
    cumulative_control_change,
    deviation_pct,
    iae,
    overshoot_pct,
    robust_sigma,
    step_events,
)

__all__ = [
    "STEP_COLUMNS",
    "SUMMARY_COLUMNS",
    "Table3Spec",
    "meter_noise_sigma",
    "run_metrics",
    "step_metrics",
    "step_table",
    "table3",
]

#: The Table 3 columns of :func:`table3`, in order (followed by ``t_s_max, t_s_settled, t_s_steps, Lu_first``
#: and the per-loop columns).
SUMMARY_COLUMNS: tuple[str, ...] = ("sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "sum_Lu", "IAE")
_EXTRA = ("t_s_max", "t_s_settled", "t_s_steps", "Lu_first")
_PER_LOOP = ("sigma_p_q", "sigma_d_q", "t_s", "IAE")
_SETPOINT_RE = re.compile(r"^r\[(\d+)\]$")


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
    loops = range(1, run.n + 1)
    u = np.column_stack([_column(df, f"u[{i}]") for i in loops])  # read (and checked) before H, as always
    H = _column(df, "H")
    out: dict[str, float] = {}
    per: dict[str, float] = {}
    _startup_overshoot(run, H, spec, out, per)
    _disturbance_deviation(run, H, spec, out, per)
    _settling_times(run, spec, out, per)
    _valve_travel_and_iae(run, u, _initial_openings(df, run.n, initial_openings), spec, out, per)
    for key in _PER_LOOP:
        out.update({f"{key}[{i}]": per[f"{key}[{i}]"] for i in loops})
    return out


def _startup_overshoot(run: _Run, H: np.ndarray, spec: Table3Spec, out: dict, per: dict) -> None:
    """The paper's sigma_p of the flows and the head: the start-up window of each loop (module docstring)."""
    t, q, r, loops = run.t, run.q, run.r, range(1, run.n + 1)
    t_first, td = float(t[0]), spec.disturbance_time_s
    startup_end = {}
    for i in loops:
        if spec.startup_end_s is not None:
            startup_end[i] = float(spec.startup_end_s)
        else:
            first = run.events[i][0][0] if run.events[i] else math.inf
            startup_end[i] = min(first, float(td) if td is not None and run.disturbed and td > t_first else math.inf)
        y0, yt = float(q[i][0]), float(r[i][0])
        per[f"sigma_p_q[{i}]"] = math.nan if y0 == yt else overshoot_pct(t, q[i], t_first, startup_end[i], y0, yt)
    end_H = min(startup_end.values())
    H0, H_end = float(H[0]), _last_in(t, H, t_first, end_H)
    out["sigma_p_q"] = _nanmax(per[f"sigma_p_q[{i}]"] for i in loops)
    out["sigma_p_H"] = math.nan if H0 == H_end else overshoot_pct(t, H, t_first, end_H, H0, H_end)


def _disturbance_deviation(run: _Run, H: np.ndarray, spec: Table3Spec, out: dict, per: dict) -> None:
    """The paper's sigma_d of the flows and the head after the disturbance (NaN without one in the run)."""
    t, q, r, loops = run.t, run.q, run.r, range(1, run.n + 1)
    td = spec.disturbance_time_s
    if td is None or not run.disturbed:  # (disturbed: td is in the run)
        per.update({f"sigma_d_q[{i}]": math.nan for i in loops})
        out["sigma_d_q"] = out["sigma_d_H"] = math.nan
        return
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


def _settling_times(run: _Run, spec: Table3Spec, out: dict, per: dict) -> None:
    """The paper's t_s: the set-point rows of the per-step table (mean, max, how many settled, per loop)."""
    steps = [row for row in _step_rows(run, spec) if row["kind"] == "set-point"]
    settled = [row["settling_time_s"] for row in steps if row["settled"]]
    out["t_s"] = float(np.mean(settled)) if settled else math.nan
    out["t_s_max"] = float(np.max(settled)) if settled else math.nan
    out["t_s_settled"] = float(len(settled))
    out["t_s_steps"] = float(len(steps))
    for i in range(1, run.n + 1):
        ts_i = [row["settling_time_s"] for row in steps if row["layer"] == i and row["settled"]]
        per[f"t_s[{i}]"] = float(np.mean(ts_i)) if ts_i else math.nan


def _valve_travel_and_iae(
    run: _Run, u: np.ndarray, u0: np.ndarray | None, spec: Table3Spec, out: dict, per: dict
) -> None:
    """The paper's sum L_u (with or without the first move), the first move, and the IAE per loop and in all;
    ``u`` the openings (samples x loops), ``u0`` the openings before the first sample (None: unknown)."""
    loops = range(1, run.n + 1)
    if spec.count_first_move and u0 is None:
        raise ValueError(
            f"the initial openings are unknown: the results table has no {[f'beta_act[{i}]' for i in loops]} "
            "columns; pass initial_openings=..., or Table3Spec(count_first_move=False) to leave the first move out"
        )
    out["sum_Lu"] = cumulative_control_change(u, u0 if spec.count_first_move else None)
    out["Lu_first"] = math.nan if u0 is None else float(np.sum(np.abs(u[0] - u0)))
    for i in loops:
        per[f"IAE[{i}]"] = iae(run.t, run.q[i], run.r[i])
    out["IAE"] = float(sum(per[f"IAE[{i}]"] for i in loops))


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
