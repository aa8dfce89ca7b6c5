"""Text reports of results: the tables the CLI prints (no I/O; every function returns a string).

No table prints NaN: a metric that does not exist for a run (e.g. no start-up step) shows as "-", a step
that never settles as "not settled" with the band it was judged in, and Table 3's t_s says how many
set-point steps it averages where not all settled.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import pandas as pd

__all__ = [
    "format_calibration",
    "format_spread",
    "format_step_table",
    "format_table3",
]

_T3_HEADER = (
    f"{'controller':<10} {'sigma_p q':>10} {'sigma_p H':>10} {'sigma_d q':>10} {'sigma_d H':>10} "
    f"{'t_s':>17} {'sum L_u':>8} {'IAE':>8}"
)
_T3_UNITS = f"{'':<10} {'%':>10} {'%':>10} {'%':>10} {'%':>10} {'s':>17} {'':>8} {'m3/h.s':>8}"


def _num(x, width: int, digits: int) -> str:
    """A number right-aligned in ``width``, or "-" for a missing (None/NaN) value."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return f"{'-':>{width}}"
    return f"{float(x):>{width}.{digits}f}"


def _t_s(row) -> tuple[str, bool]:
    """Table 3's t_s cell and whether it is a partial mean (not every step settled)."""
    ts = row.get("t_s", math.nan)
    settled, steps = row.get("t_s_settled", math.nan), row.get("t_s_steps", math.nan)
    if not (isinstance(steps, int | float) and math.isfinite(steps)) or steps == 0:
        return _num(ts, 17, 1), False
    k, n = int(settled), int(steps)
    if k == 0:
        return f"{f'not settled 0/{n}':>17}", True
    if k < n:
        return f"{f'{ts:.1f} ({k}/{n})':>17}", True
    return _num(ts, 17, 1), False


def _t3_line(name: str, row) -> tuple[str, bool]:
    ts, partial = _t_s(row)
    line = (
        f"{name:<10} {_num(row.get('sigma_p_q'), 10, 2)} {_num(row.get('sigma_p_H'), 10, 2)} "
        f"{_num(row.get('sigma_d_q'), 10, 2)} {_num(row.get('sigma_d_H'), 10, 2)} {ts} "
        f"{_num(row.get('sum_Lu'), 8, 3)} {_num(row.get('IAE', math.nan), 8, 1)}"
    )
    return line, partial


def format_table3(t3: pd.DataFrame, paper: Mapping | None = None) -> str:
    """Table 3 as text; with ``paper`` the paper's rows are printed below for comparison.

    Parameters
    ----------
    t3 : pandas.DataFrame
        :func:`cosim.metrics.table3` (one row per run).
    paper : Mapping, optional
        The paper's rows by run name (e.g. :data:`controllers.paper.PAPER_TABLE3`); only runs in ``t3``.

    Returns
    -------
    str
        The table; t_s is the mean over the settled set-point steps, "(k/n)" where only k of n settled,
        "not settled 0/n" where none did; a note line says so when it happens.
    """
    if not isinstance(t3, pd.DataFrame):
        raise ValueError(f"t3 must be a pandas DataFrame (cosim.metrics.table3): got {type(t3).__name__}")
    lines = [_T3_HEADER, _T3_UNITS]
    partial = False
    for name in t3.index:
        line, p = _t3_line(str(name), t3.loc[name].to_dict())
        lines.append(line)
        partial |= p
    if partial:
        lines.append("t_s (k/n): mean over the k of n set-point steps that settled; the others are 'not settled'.")
    if paper:
        lines += ["", "paper, Table 3:"]
        lines += [_t3_line(str(name), dict(row))[0] for name, row in paper.items() if name in t3.index]
    return "\n".join(lines)


_STEP_HEADER = (
    f"{'controller':<10} {'layer':>5} {'step':<9} {'at':>7} {'until':>7} {'from':>7} {'to':>7} "
    f"{'overshoot':>9} {'settling':>11} {'IAE':>7}  band (half-width)"
)
_STEP_UNITS = (
    f"{'':<10} {'':>5} {'':<9} {'s':>7} {'s':>7} {'m3/h':>7} {'m3/h':>7} {'%':>9} {'s':>11} {'m3/h.s':>7}  "
    "m3/h (% of step; meter noise)"
)


def format_step_table(steps: pd.DataFrame) -> str:
    """The per-step table (:func:`cosim.metrics.step_table` or :func:`~cosim.metrics.step_metrics`) as text.

    Parameters
    ----------
    steps : pandas.DataFrame
        One row per step; a ``controller`` column is optional.

    Returns
    -------
    str
        One line per step: layer, kind, step instant and window end, from -> to, overshoot (% of the step),
        settling time (or "not settled"), IAE over the window, and the band the settling was judged in
        (its half-width, % of the step, and the meter noise it allows for when there is any).
    """
    if not isinstance(steps, pd.DataFrame):
        raise ValueError(f"steps must be a pandas DataFrame (cosim.metrics.step_table): got {type(steps).__name__}")
    required = ["layer", "kind", "step_time_s", "window_end_s", "from", "to", "overshoot_pct"]
    required += ["settling_time_s", "settled", "IAE", "band", "band_pct", "noise_sigma"]
    missing = [c for c in required if c not in steps.columns]
    if missing:
        raise ValueError(f"steps is missing column(s) {missing}: expected the columns of cosim.metrics.step_table")
    lines = [_STEP_HEADER, _STEP_UNITS]
    for _, s in steps.iterrows():
        name = str(s["controller"]) if "controller" in steps.columns else ""
        settle = f"{s['settling_time_s']:>11.1f}" if bool(s["settled"]) else f"{'not settled':>11}"
        noise = f"; noise {s['noise_sigma']:.3g}" if s["noise_sigma"] > 0 else ""
        lines.append(
            f"{name:<10} {int(s['layer']):>5} {s['kind']:<9} {s['step_time_s']:>7.1f} {s['window_end_s']:>7.1f} "
            f"{s['from']:>7.3f} {s['to']:>7.3f} {s['overshoot_pct']:>9.2f} {settle} {s['IAE']:>7.2f}  "
            f"+-{s['band']:.4f} ({s['band_pct']:.1f} %{noise})"
        )
    return "\n".join(lines)


_TARGET_LABEL = {
    "sigma_p_q": "sigma_p q (%)",
    "sigma_p_H": "sigma_p H (%)",
    "t_s": "t_s (s)",
    "sigma_d_q": "sigma_d q (%)",
    "sigma_d_H": "sigma_d H (%)",
}
_UNIT = {"lag_s": "s", "zeta": "", "dead_time_s": "s", "pump_scale": "", "pump_ramp_s": "s"}


def _well_mass(friction_s: float, mass_s2: float, zeta: float) -> float:
    """The mass to print next to the printed (rounded) friction, s^2: ``friction^2 / (4 zeta^2)`` rounded *up* to
    4 significant digits (one more unit where float rounding needs it), so that the damping read back from the
    two printed numbers, ``friction / (2 sqrt(m))``, does not exceed the fitted ``zeta``. (A fit at the bound
    zeta = 5, lag 8.7996 s, printed as 0.7743 and 8.8 reads back as zeta = 5.0003, outside the calibration's
    bounds.) ``mass_s2`` (the unrounded fit) is printed as it is when ``zeta`` or the result is not positive."""
    m = friction_s * friction_s / (4.0 * zeta * zeta) if zeta > 0.0 else math.nan
    if not (math.isfinite(m) and m > 0.0):
        return mass_s2
    scale = 10.0 ** (3 - math.floor(math.log10(m)))
    m_print = math.ceil(m * scale) / scale
    while friction_s / (2.0 * math.sqrt(m_print)) > zeta:
        m_print += 1.0 / scale
    return m_print


def format_calibration(res) -> str:
    """The result of :func:`cosim.calibration.calibrate`: the fit, its residuals and how well posed it is.

    Parameters
    ----------
    res : cosim.calibration.CalibrationResult

    Returns
    -------
    str
        The fitted parameters (and what to write into the well file and the scenarios), the paper's PID row
        next to ours with the residual per target, sum L_u as an unfitted comparison, the singular values
        and condition numbers of the Jacobian, the parameter changes a +10 % change of each target asks for,
        and the profile over the actuator lag.
    """
    return "\n".join(_calibration_fit(res) + _calibration_jacobian(res) + _calibration_profiles(res))


def _calibration_fit(res) -> list[str]:
    """The fitted parameters, what to write into the well file and the scenarios, and the residuals."""
    from .calibration import BOUNDS, PARAM_NAMES, TARGET_KEYS

    p, a, w = res.parameters, res.actuator, res.well_actuator
    lines = [
        f"Fitted to the paper's PID row of Table 3 only: {res.evaluations} closed-loop runs in {res.wall_s:.1f} s "
        f"(runs of {res.run_s.get('actuator', math.nan):g} s for the actuator, "
        f"{res.run_s.get('disturbance', math.nan):g} s for the disturbance).",
        "",
        f"{'parameter':<14} {'fit':>10}  bounds",
    ]
    for k in PARAM_NAMES:
        lo, hi = BOUNDS[k]
        near = 0.005 * (hi - lo)
        at = "  (at a bound)" if min(abs(p[k] - lo), abs(p[k] - hi)) <= near else ""
        if k in getattr(res, "fixed", ()):
            at = "  held, not fitted"
        lines.append(f"{k:<14} {p[k]:>10.4g} {_UNIT[k]:<2} [{lo:g}, {hi:g}]{at}")
    t1, t2 = a["time_constants_s"]
    friction = float(f"{w['friction_s']:.4g}")
    lines += [
        "",
        f"well file [actuator]: mass_s2 = {_well_mass(friction, w['mass_s2'], p['zeta']):.4g}, "
        f"friction_s = {friction:.4g}, stiffness = {w['stiffness']:g}, dead_time_s = {w['dead_time_s']:.3g}",
        f"  the stem: omega_n = {a['omega_n']:.4g} rad/s, zeta = {a['zeta']:.3g}, time constants {t1:.3g} s and "
        f"{t2:.3g} s, within 2 % of a command step {a['settling_2pct_s']:.1f} s after it",
        f"scenarios, pump_H0 disturbance: scale = {p['pump_scale']:.4g}, ramp_s = {p['pump_ramp_s']:.3g}",
        "",
        f"{'target':<14} {'paper':>8} {'ours':>8} {'residual':>9}",
    ]
    for k in TARGET_KEYS:
        lines.append(
            f"{_TARGET_LABEL[k]:<14} {res.targets[k]:>8.2f} {res.achieved[k]:>8.2f} {100 * res.residuals[k]:>+8.1f}%"
        )
    lines.append(
        f"{'sum L_u':<14} {res.targets['sum_Lu']:>8.3f} {res.achieved['sum_Lu']:>8.3f}   not fitted: the paper "
        "gives no unit (ours: fraction of full opening, first move counted, whole run)"
    )
    lines.append(f"cost (sum of squared residuals) {res.cost:.4g}")
    return lines


def _calibration_jacobian(res) -> list[str]:
    """The singular values and condition numbers of the Jacobian and the sensitivity of the fit (if computed)."""
    from .calibration import PARAM_NAMES, TARGET_KEYS

    if res.jacobian is None:
        return []
    cond = res.condition
    fitted = [k for k in PARAM_NAMES if k in res.sensitivity.get(TARGET_KEYS[0], {})]
    lines = [
        "",
        "Jacobian of the residuals (parameters scaled to 10 % of their value, dead time to 0.1 s):",
        "  singular values " + ", ".join(f"{s:.3g}" for s in res.singular_values),
        f"  condition number {cond['all']:.3g} (actuator block {cond['actuator']:.3g}, "
        f"disturbance block {cond['disturbance']:.3g})",
        f"  condition number of the fitted parameters' columns {cond['fitted']:.3g}",
        "change of the fitted parameters for a +10 % change of one target (least squares):",
        f"  {'target':<14}" + "".join(f"{k:>13}" for k in fitted),
    ]
    for t in TARGET_KEYS:
        lines.append(f"  {_TARGET_LABEL[t]:<14}" + "".join(f"{res.sensitivity[t][k]:>13.3g}" for k in fitted))
    return lines


def _calibration_profiles(res) -> list[str]:
    """The profile and the slice over the actuator lag, and the lag at which each actuator target is met."""
    lines: list[str] = []
    header = (
        f"  {'lag':>6} {'dominant':>9} {'zeta':>6} {'dead time':>9} {'sigma_p q':>10} {'sigma_p H':>10} "
        f"{'t_s':>7} {'cost':>8}\n  {'s':>6} {'s':>9} {'':>6} {'s':>9} {'%':>10} {'%':>10} {'s':>7}"
    )
    for title, points in (
        ("Profile over the actuator lag (damping and dead time re-fitted at each lag; actuator targets):", res.profile),
        ("Slice over the actuator lag (damping and dead time held at the fit):", res.lag_slice),
    ):
        if not points:
            continue
        lines += ["", title, header]
        for pt in points:
            m = pt.metrics
            lines.append(
                f"  {pt.lag_s:>6.2f} {pt.dominant_lag_s:>9.2f} {pt.zeta:>6.2f} {pt.dead_time_s:>9.2f} "
                f"{_num(m['sigma_p_q'], 10, 2)} {_num(m['sigma_p_H'], 10, 2)} {_num(m['t_s'], 7, 1)} {pt.cost:>8.4f}"
            )
    if res.lag_per_target:
        alone = ", ".join(
            f"{_TARGET_LABEL[k]} at {v:.2f} s" if v is not None else f"{_TARGET_LABEL[k]} outside the slice"
            for k, v in res.lag_per_target.items()
        )
        lines.append(f"  on the slice each actuator target alone is met at a lag of: {alone}")
    return lines


def format_spread(spread: pd.DataFrame, runs: int) -> str:
    """A sweep's metrics over its runs: median [10th, 90th percentile] per metric (rows) and controller (columns).

    Parameters
    ----------
    spread : pandas.DataFrame
        :func:`cosim.sweep.spread_table` (columns ``controller``, ``metric``, ``median``, ``p10``, ``p90``,
        ``n_nan``).
    runs : int
        The sweep's runs: a metric undefined (NaN) in all of them shows as "undefined".

    Returns
    -------
    str
        A title line, the controllers' header and one line per metric; a cell says how many runs had NaN.
    """
    lines = ["median [10th, 90th percentile] over the runs (NaN: undefined in that many runs):"]
    kinds = list(dict.fromkeys(spread["controller"]))
    lines.append(f"{'':>10} " + " ".join(f"{k:>26}" for k in kinds))
    for m, g in spread.groupby("metric", sort=False):
        cells = []
        for kind in kinds:
            r = g[g["controller"] == kind].iloc[0]
            if r["n_nan"] == runs:
                cells.append("undefined")
                continue
            cell = f"{r['median']:.3g} [{r['p10']:.3g}, {r['p90']:.3g}]"
            cells.append(cell + (f" {int(r['n_nan'])} NaN" if r["n_nan"] else ""))
        lines.append(f"{m:>10} " + " ".join(f"{c:>26}" for c in cells))
    return "\n".join(lines)
