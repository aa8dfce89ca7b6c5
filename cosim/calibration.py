"""Fit the plant parameters the paper does not give to its Table 3 rows for PID and MPC only.

The paper reports the dynamic-performance indices of Table 3 but not the actuator dynamics or the size of its
'strong disturbances'. They are fitted here - and only to the PID and MPC rows, so that the cascade and fusion
rows of our table are out-of-sample predictions, not fits:

* ``wn``  natural frequency of the nozzle actuator (Eq. 10, the same for every layer), rad/s;
* ``zeta`` its damping ratio;
* ``tau_c`` the valve dead time, s;
* ``pump_scale`` the pump shut-off head after the 450 s disturbance, fraction of before;
* ``pump_ramp_s`` how long that head loss takes, s.

Targets: sigma_p(q), sigma_p(H), sigma_d(q), sigma_d(H) and t_s of the two rows (ten numbers; sum L_u is left
out because the paper does not give its unit). The objective is the sum of squared errors relative to
``max(|target|, floor)`` (floors: 2 % for overshoots, 10 s for settling times). Minimiser: a fixed coarse
grid over the actuator parameters, then Nelder-Mead with bounds from the best grid point - deterministic, so
the fit is reproducible. The runs use the in-process plant (the same model as the FMU) and the first 600 s
of the scenario (start-up, both set-point steps, and the disturbance window).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from controllers.paper import PAPER_TABLE3

from .master import metrics_spec, run_scenario
from .metrics import table3
from .scenario import Scenario

__all__ = ["CalibrationResult", "apply_parameters", "calibrate", "objective"]


TARGET_KEYS = ("sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s")
_FLOOR = {"sigma_p_q": 2.0, "sigma_p_H": 2.0, "sigma_d_q": 2.0, "sigma_d_H": 2.0, "t_s": 10.0}
PARAM_NAMES = ("wn", "zeta", "tau_c", "pump_scale", "pump_ramp_s")
BOUNDS = ((0.05, 3.0), (0.3, 3.0), (0.0, 5.0), (0.5, 0.99), (0.0, 60.0))


def apply_parameters(scenario: Scenario, theta) -> Scenario:
    """The scenario with the actuator and pump-disturbance parameters ``theta`` (see :data:`PARAM_NAMES`)."""
    wn, zeta, tau_c, pump_scale, ramp = (float(x) for x in theta)
    n = scenario.n_layers
    act = {
        "act_m_s2": (1.0 / wn**2,) * n,
        "act_mu_s": (2.0 * zeta / wn,) * n,
        "act_eps": (1.0,) * n,
        "tau_c_s": (tau_c,) * n,
    }
    well = scenario.well.replace(**act)
    plant = scenario.mismatch.apply(well)
    dist = tuple(
        dataclasses.replace(d, value=None, scale=pump_scale, ramp_s=ramp) if d.parameter == "pump_H0" else d
        for d in scenario.disturbances
    )
    return scenario.replace(well=well, plant=plant, disturbances=dist)


def _metrics(scenario: Scenario, kinds=("pid", "mpc")) -> dict[str, dict[str, float]]:
    res = run_scenario(scenario, list(kinds), fmu=None)
    t3 = table3({r.controller: r.table for r in res}, metrics_spec(scenario))
    return {k: {c: float(t3.loc[k, c]) for c in (*TARGET_KEYS, "sum_Lu")} for k in kinds}


def objective(scenario: Scenario, theta, duration_s: float = 600.0) -> tuple[float, dict]:
    """Sum of squared relative errors to the PID and MPC rows of Table 3 for parameters ``theta``."""
    sc = apply_parameters(scenario, theta).replace(duration_s=min(duration_s, scenario.duration_s))
    try:
        got = _metrics(sc)
    except Exception:  # an unstable parameter set must not stop the search
        return 1e6, {}
    total = 0.0
    for kind in ("pid", "mpc"):
        for key in TARGET_KEYS:
            g, target = got[kind][key], PAPER_TABLE3[kind][key]
            err = (g - target) / max(abs(target), _FLOOR[key]) if math.isfinite(g) else 10.0
            total += err * err
    return total, got


@dataclass(frozen=True)
class CalibrationResult:
    theta: dict[str, float]
    cost: float
    metrics: dict[str, dict[str, float]]
    evaluations: int


def calibrate(
    scenario: Scenario, log: Callable[[str], None] = print, grid: bool = True, maxfev: int = 120
) -> CalibrationResult:
    """Fit :data:`PARAM_NAMES` to the PID and MPC rows of Table 3 (deterministic)."""
    n_eval = 0
    cache: dict[tuple, tuple[float, dict]] = {}

    def f(theta) -> float:
        nonlocal n_eval
        key = tuple(np.round(theta, 6))
        if key not in cache:
            n_eval += 1
            cache[key] = objective(scenario, theta)
            log(
                f"  [{n_eval:3d}] "
                + " ".join(f"{n}={v:.4g}" for n, v in zip(PARAM_NAMES, theta, strict=True))
                + f"  cost={cache[key][0]:.4g}"
            )
        return cache[key][0]

    start = np.array([0.4, 1.0, 1.0, 0.9, 10.0])
    if grid:
        best = (math.inf, start)
        for wn, zeta, tau in itertools.product((0.2, 0.4, 0.8), (0.7, 1.0, 1.5), (0.5, 2.0)):
            th = np.array([wn, zeta, tau, 0.9, 10.0])
            c = f(th)
            if c < best[0]:
                best = (c, th)
        start = best[1]
    res = minimize(
        f,
        start,
        method="Nelder-Mead",
        bounds=BOUNDS,
        options={"maxfev": maxfev, "xatol": 1e-3, "fatol": 1e-4, "initial_simplex": _simplex(start)},
    )
    cost, metrics = cache[tuple(np.round(res.x, 6))]
    return CalibrationResult(
        theta=dict(zip(PARAM_NAMES, map(float, res.x), strict=True)),
        cost=float(cost),
        metrics=metrics,
        evaluations=n_eval,
    )


def _simplex(x0: np.ndarray) -> np.ndarray:
    """A start simplex with steps sized to each parameter (30 % or an absolute minimum), inside the bounds."""
    steps = np.maximum(0.3 * np.abs(x0), [0.05, 0.1, 0.3, 0.03, 5.0])
    pts = [x0]
    for i in range(x0.size):
        p = x0.copy()
        lo, hi = BOUNDS[i]
        p[i] = x0[i] + steps[i] if x0[i] + steps[i] <= hi else x0[i] - steps[i]
        p[i] = min(max(p[i], lo), hi)
        pts.append(p)
    return np.array(pts)
