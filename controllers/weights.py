"""Optimal fusion weights (paper Sec. 3.3, Eq. 34-39), computed numerically on the nominal linear model.

The paper's criterion: per loop, the optimal weight puts the closed-loop set-point response at the critical
point where its *first peak just disappears* (Eq. 34: the first peak equals the steady-state value). Of the
overshoot-free weights (Eq. 39) it takes

* the **largest** one when the cascade alone (w = 1) overshoots - as much PID as the overshoot allows;
* the **smallest** one when the cascade does not overshoot - the set of overshoot-free weights then extends
  up to 1 and its lower end is where the first peak just reaches the set-point.

Eq. 36-38 obtain this through a reduced-order model (Tustin transform, an order-r approximation and a
closed-form condition). Here the same criterion is evaluated on the exact closed loop instead: the fusion
controller (MPC in closed form, i.e. without active constraints, which is exact for the small steps of the
analysis) runs against the nominal linear plant model, and the first-peak overshoot ``sigma(w)`` of loop i's
response to a set-point step in loop i is located on a coarse grid and refined by bisection to 1e-4.

Two cases the paper's rule leaves open are resolved as follows and reported in :attr:`WeightAnalysis.rule`:
no weight overshoots -> the weight with the highest first peak (closest to the critical point);
every weight overshoots -> the weight with the smallest overshoot.

The loops interact, so loop i is analysed with the other loops at their current weights, starting from the
cascade (all 1) and sweeping the loops in turn until no weight moves by more than 0.001 (Gauss-Seidel).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from .exceptions import ControllerSettingsError
from .factory import ControllerConfig, build_controller
from .fusion import FusionSettings

__all__ = [
    "WeightAnalysis",
    "first_peak_overshoot",
    "fusion_step_response",
    "optimal_weights",
    "overshoot_curve",
]

RULE_LARGEST = "cascade overshoots: largest overshoot-free weight"
RULE_SMALLEST = "cascade does not overshoot: smallest overshoot-free weight"
RULE_NEVER = "no weight overshoots: weight with the highest first peak"
RULE_ALWAYS = "every weight overshoots: weight with the smallest overshoot"


def first_peak_overshoot(z: np.ndarray) -> float:
    """First-peak overshoot of a normalised step response ``z`` (0 before, 1 at the set-point).

    The first local maximum after the response has passed half-way is the first peak; its overshoot is
    ``z_peak - 1`` (negative: the first peak stays below the set-point). A response without a peak (monotone)
    gives ``max(z) - 1``.
    """
    z = np.asarray(z, dtype=float)
    above = np.nonzero(z >= 0.5)[0]
    if above.size == 0:
        return float(z.max() - 1.0)
    k0 = int(above[0])
    seg = z[k0:]
    for k in range(1, seg.size - 1):
        if seg[k] >= seg[k - 1] and seg[k] > seg[k + 1]:
            return float(seg[k] - 1.0)
    return float(seg.max() - 1.0)


def _analysis_config(config: ControllerConfig | None) -> ControllerConfig:
    cfg = config or ControllerConfig()
    # the weights under analysis are set on the controller (set_weights): the configured ones are not used
    return dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, solver="closed-form"), fusion=FusionSettings(1.0))


def fusion_step_response(
    model: Any, config: ControllerConfig | None, loop: int, weights, step: float = 0.1, n_steps: int = 300
) -> np.ndarray:
    """Closed-loop response of the fusion controller on the linear model to a set-point step in ``loop``.

    Parameters
    ----------
    model : fmu_plant.linear.LinearModel
        Nominal plant (the design model).
    config : ControllerConfig
        Controller settings (the MPC is used in closed form).
    loop : int
        0-based loop index of the set-point step.
    weights : array_like
        Fusion weights of every loop.
    step : float
        Set-point step, m^3/h (small: the analysis is linear).
    n_steps : int
        Samples to simulate.

    Returns
    -------
    ndarray, shape (n_steps + 1, N)
        Layer flows from the sample of the step on, m^3/h.
    """
    ctrl = build_controller("fusion", model, _analysis_config(config))
    ctrl.set_weights(weights)
    A, B, C = (np.asarray(M) for M in (model.ss.A, model.ss.B, model.ss.C))
    x = np.zeros(A.shape[0])
    u_bar, y_bar = model.beta_bar, model.q_bar
    r = y_bar.copy()
    r[loop] += step
    y = y_bar.copy()
    ctrl.reset(u_bar, y)
    out = np.empty((n_steps + 1, y.size))
    out[0] = y
    for k in range(n_steps):
        u = ctrl.step(k * model.te, y, r)
        x = A @ x + B @ (u - u_bar)
        y = y_bar + C @ x
        out[k + 1] = y
    return out


def _sigma(model, config, loop, weights, step, n_steps) -> float:
    y = fusion_step_response(model, config, loop, weights, step, n_steps)
    return first_peak_overshoot((y[:, loop] - y[0, loop]) / step)


def overshoot_curve(
    model: Any, config: ControllerConfig | None, loop: int, grid, weights, step: float = 0.1, n_steps: int = 300
) -> np.ndarray:
    """``sigma(w)`` of ``loop`` for each w in ``grid`` (the other loops at ``weights``)."""
    w = np.array(weights, dtype=float)
    out = []
    for g in np.asarray(grid, dtype=float):
        w[loop] = g
        out.append(_sigma(model, config, loop, w, step, n_steps))
    return np.array(out)


@dataclass(frozen=True)
class WeightAnalysis:
    """Result of :func:`optimal_weights`."""

    weights: np.ndarray
    """Optimal cascade weight w* of each loop."""
    rule: tuple[str, ...]
    """Which case of Eq. 39 decided each loop's weight."""
    cascade_overshoot: np.ndarray
    """First-peak overshoot of each loop with w = 1 (the cascade), fraction of the step."""
    grid: np.ndarray
    """The coarse weight grid."""
    sigma: np.ndarray
    """First-peak overshoot on the grid, shape (N, len(grid)), from the last sweep."""
    sweeps: int
    """Gauss-Seidel sweeps done."""


def _one_loop(model, config, loop, weights, grid, tol, xtol, step, n_steps) -> tuple[float, str, np.ndarray]:
    sig = overshoot_curve(model, config, loop, grid, weights, step, n_steps)
    free = sig <= tol
    w = np.array(weights, dtype=float)

    def f(x: float) -> float:
        w[loop] = x
        return _sigma(model, config, loop, w, step, n_steps) - tol

    def bisect(a: float, b: float) -> float:
        """Boundary between a (free) and b (overshooting)."""
        fa = f(a)
        while abs(b - a) > xtol:
            m = 0.5 * (a + b)
            fm = f(m)
            if (fm <= 0) == (fa <= 0):
                a, fa = m, fm
            else:
                b = m
        return a

    if free.all():
        return float(grid[int(np.argmax(sig))]), RULE_NEVER, sig
    if not free.any():
        return float(grid[int(np.argmin(sig))]), RULE_ALWAYS, sig
    if not free[-1]:  # the cascade overshoots: the largest overshoot-free weight (upper end of the free set)
        j = int(np.nonzero(free)[0][-1])
        return bisect(float(grid[j]), float(grid[j + 1])), RULE_LARGEST, sig
    # the cascade does not overshoot: the lower end of the free region that contains w = 1
    k = int(np.nonzero(~free)[0][-1])
    return bisect(float(grid[k + 1]), float(grid[k])), RULE_SMALLEST, sig


def optimal_weights(
    model: Any,
    config: ControllerConfig | None = None,
    step: float = 0.1,
    n_steps: int = 150,
    tol: float = 1e-3,
    coarse: int = 21,
    xtol: float = 1e-4,
    max_sweeps: int = 4,
) -> WeightAnalysis:
    """Optimal fusion weights of every loop (Eq. 34-39), numerically on the nominal linear model.

    Parameters
    ----------
    model : fmu_plant.linear.LinearModel
        Nominal plant (design model).
    config : ControllerConfig
        Controller settings (MPC, PID, cascade).
    step : float
        Set-point step of the analysis, m^3/h.
    n_steps : int
        Samples per response (long enough to settle).
    tol : float
        Overshoot below ``tol`` (fraction of the step) counts as none.
    coarse : int
        Points of the coarse grid on [0, 1].
    xtol : float
        Bisection tolerance on w.
    max_sweeps : int
        Gauss-Seidel sweeps over the loops at most.
    """
    if not (step > 0 and n_steps >= 10 and coarse >= 3 and 0 < xtol < 0.01 and tol >= 0):
        raise ControllerSettingsError(
            f"weight analysis needs step > 0, n_steps >= 10, coarse >= 3, 0 < xtol < 0.01, tol >= 0; got "
            f"step={step!r}, n_steps={n_steps!r}, coarse={coarse!r}, xtol={xtol!r}, tol={tol!r}"
        )
    n = model.n_layers
    grid = np.linspace(0.0, 1.0, coarse)
    w = np.ones(n)
    rules = [""] * n
    sigmas = np.zeros((n, coarse))
    sweeps = 0
    for sweeps in range(1, max_sweeps + 1):  # noqa: B007 - reported
        old = w.copy()
        for i in range(n):
            w[i], rules[i], sigmas[i] = _one_loop(model, config, i, w, grid, tol, xtol, step, n_steps)
        if np.max(np.abs(w - old)) <= 1e-3:
            break
    casc = np.array([_sigma(model, config, i, np.where(np.arange(n) == i, 1.0, w), step, n_steps) for i in range(n)])
    return WeightAnalysis(weights=w, rule=tuple(rules), cascade_overshoot=casc, grid=grid, sigma=sigmas, sweeps=sweeps)
