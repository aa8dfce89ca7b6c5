"""How well posed the fit is: the Jacobian of the residuals at the fit (:func:`_jacobian`), the profile and the
slice over the actuator lag (:func:`_profile`, :func:`_point`) and the lag each actuator target alone asks for
(:func:`_crossings`); and :func:`fit_per_layer_lags`, whether one lag per layer would fit better. See
:mod:`cosim.calibration`.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from scipy.optimize import minimize

from controllers.paper import PAPER_TABLE3

from ..design import design_model
from ..scenario import Scenario
from ._evaluator import _Evaluator
from ._parameters import (
    ACTUATOR_PARAMS,
    ACTUATOR_TARGETS,
    BOUNDS,
    JACOBIAN_STEPS,
    PARAM_NAMES,
    TARGET_KEYS,
    _actuator_fields,
    _check_parameters,
    actuator_properties,
)
from ._plan import CalibrationPlan
from ._result import ProfilePoint
from ._row import _PENALTY, _RUN_ERRORS, pid_row, residuals
from ._search import _fit_stage

__all__ = ["fit_per_layer_lags"]


def _jacobian_points(theta: dict[str, float]) -> list[tuple[str, float, float]]:
    """(parameter, value up, value down) of every column of the central-difference Jacobian."""
    out: list[tuple[str, float, float]] = []
    for k in PARAM_NAMES:
        kind, size = JACOBIAN_STEPS[k]
        h = size * abs(theta[k]) if kind == "rel" else size
        lo, hi = BOUNDS[k]
        out.append((k, min(theta[k] + h, hi), max(theta[k] - h, lo)))
    return out


def _jacobian(ev: _Evaluator, theta: dict[str, float]) -> tuple[np.ndarray, dict[str, float]]:
    J = np.zeros((len(TARGET_KEYS), len(PARAM_NAMES)))
    steps: dict[str, float] = {}
    for j, (k, up, down) in enumerate(_jacobian_points(theta)):
        r_up = residuals(ev.row({**theta, k: up}, "all") or {}, TARGET_KEYS)
        r_dn = residuals(ev.row({**theta, k: down}, "all") or {}, TARGET_KEYS)
        J[:, j] = [(r_up[t] - r_dn[t]) / (up - down) for t in TARGET_KEYS]
        steps[k] = up - down
    return J, steps


def _scale(theta: Mapping[str, float]) -> np.ndarray:
    """Column scale of the Jacobian: 10 % of the value (head loss 1 - scale for pump_scale; 0.1 s dead time)."""
    return np.array(
        [
            0.1 if k == "dead_time_s" else 0.1 * (1.0 - theta[k]) if k == "pump_scale" else 0.1 * abs(theta[k])
            for k in PARAM_NAMES
        ]
    )


def _condition(M: np.ndarray) -> float:
    s = np.linalg.svd(M, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


def _point(ev: _Evaluator, theta: Mapping[str, float]) -> ProfilePoint:
    row = ev.row(theta, "actuator") or {}
    res = residuals(row, ACTUATOR_TARGETS)
    m, mu = _actuator_fields(theta["lag_s"], theta["zeta"])
    return ProfilePoint(
        lag_s=float(theta["lag_s"]),
        zeta=float(theta["zeta"]),
        dead_time_s=float(theta["dead_time_s"]),
        cost=float(sum(v * v for v in res.values())),
        metrics={
            "sigma_p_q": row.get("sigma_p_q", math.nan),
            "sigma_p_H": row.get("sigma_p_H", math.nan),
            "t_s": row.get("t_s_censored", math.nan),
        },
        dominant_lag_s=actuator_properties(m, mu, theta["dead_time_s"])["dominant_lag_s"],
    )


def _profile(ev: _Evaluator, theta: dict[str, float], plan: CalibrationPlan) -> tuple[ProfilePoint, ...]:
    """The profile over the plan's lags: damping and dead time, those of them the plan fits, re-fitted at each
    lag (stage 1 with the lag held, ``profile_maxfev`` runs), the rest held at ``theta``; each fit starts from its
    neighbour's towards the fit (the lag nearest the fit starts from the fit), so few runs suffice."""
    refit = tuple(k for k in ("zeta", "dead_time_s") if k not in plan.held)
    order = sorted(plan.profile_lags)
    k0 = min(range(len(order)), key=lambda k: abs(order[k] - theta["lag_s"]))
    fits: dict[int, dict[str, float]] = {}

    def walk(path: Iterable[int]) -> None:
        for k in path:
            prev = fits.get(k - 1 if k > k0 else k + 1, theta)
            held = {"lag_s": order[k], **{n: theta[n] for n in ("zeta", "dead_time_s") if n not in refit}}
            start = {name: (prev[name],) for name in refit}
            stage = dataclasses.replace(plan.actuator, free=refit, held=held, grid=start, maxfev=plan.profile_maxfev)
            fit = _fit_stage(ev, stage, held) if refit else {}
            fits[k] = {**held, **fit}

    walk([k0])
    # the two walks away from k0 depend on fits[k0] only: with workers, side by side (each in a thread that
    # waits for its runs), their log lines written afterwards in the order of the walk one by one
    up, down = range(k0 + 1, len(order)), range(k0 - 1, -1, -1)
    if ev.workers > 1:
        with ThreadPoolExecutor(max_workers=2) as threads:
            walks = [threads.submit(ev.buffered, functools.partial(walk, p)) for p in (up, down)]
            for w in walks:
                for line in w.result()[1]:
                    ev.log(line)
    else:
        walk(up)
        walk(down)
    return tuple(_point(ev, fits[k]) for k in range(len(order)))


def _crossings(points: Sequence[ProfilePoint]) -> dict[str, float | None]:
    """The lag at which each actuator target is met along ``points`` (linear interpolation, first crossing)."""
    out: dict[str, float | None] = {}
    for key in ACTUATOR_TARGETS:
        target = PAPER_TABLE3["pid"][key]
        out[key] = None
        for a, b in itertools.pairwise(points):
            ya, yb = a.metrics[key] - target, b.metrics[key] - target
            if math.isfinite(ya) and math.isfinite(yb) and ya * yb <= 0 and ya != yb:
                out[key] = a.lag_s + (b.lag_s - a.lag_s) * ya / (ya - yb)
                break
    return out


def fit_per_layer_lags(
    scenario: Scenario, parameters: Mapping[str, float], maxfev: int = 80, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Would per-layer actuator lags fit the PID row better than the common one? (A check, not a fit to ship.)

    Starting from the common actuator of ``parameters`` (damping and dead time kept), bounded Nelder-Mead over
    one lag per layer minimises the stage-1 cost.

    Parameters
    ----------
    scenario : Scenario
    parameters : Mapping of str to float
        A calibration result's :attr:`CalibrationResult.parameters` (at least the actuator ones).
    maxfev : int, default 80
        Runs at most.
    log : callable

    Returns
    -------
    dict
        ``lags_s`` (per layer), ``cost`` and ``residuals`` (actuator targets) at the best point,
        ``common_cost`` (the common lag's cost), ``evaluations``.
    """
    th = _check_parameters({k: parameters[k] for k in ACTUATOR_PARAMS})
    if isinstance(maxfev, bool) or not isinstance(maxfev, int) or maxfev < 0:
        raise ValueError(f"maxfev must be an integer >= 0: got {maxfev!r}")
    n = scenario.n_layers
    model = design_model(scenario)
    zeta, tau = th["zeta"], th["dead_time_s"]
    cache: dict[tuple, tuple[float, dict[str, float]]] = {}
    lo, hi = BOUNDS["lag_s"]

    def run(lags: np.ndarray) -> tuple[float, dict[str, float]]:
        key = tuple(round(float(x), 9) for x in lags)
        if key not in cache:
            well = scenario.well.replace(
                act_m_s2=tuple(lag * lag / (4 * zeta * zeta) for lag in key),
                act_mu_s=key,
                act_eps=(1.0,) * n,
                tau_c_s=(tau,) * n,
            )
            sc = scenario.replace(well=well, plant=scenario.mismatch.apply(well))
            try:
                res = residuals(pid_row(sc, None, "actuator", model), ACTUATOR_TARGETS)
            except _RUN_ERRORS as exc:
                log(f"  run failed for lags {key}: {exc}")
                res = dict.fromkeys(ACTUATOR_TARGETS, _PENALTY)
            cache[key] = (float(sum(v * v for v in res.values())), res)
            log(f"  [{len(cache):3d}] lags_s={key}  cost={cache[key][0]:.4g}")
        return cache[key]

    x0 = np.full(n, th["lag_s"])
    common = run(x0)[0]
    best = x0
    if maxfev > 0:
        pts = [x0] + [x0 + 0.35 * th["lag_s"] * np.eye(n)[j] for j in range(n)]
        out = minimize(
            lambda x: run(np.clip(x, lo, hi))[0],
            x0,
            method="Nelder-Mead",
            bounds=[(lo, hi)] * n,
            options={"maxfev": maxfev, "xatol": 1e-2, "fatol": 1e-4, "initial_simplex": np.clip(pts, lo, hi)},
        )
        best = np.clip(np.asarray(out.x, dtype=float), lo, hi)
    cost, res = run(best)
    return {
        "lags_s": tuple(float(x) for x in best),
        "cost": cost,
        "residuals": res,
        "common_cost": common,
        "evaluations": len(cache),
    }
