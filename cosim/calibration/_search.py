"""The minimiser of both stages: the best point of a start grid, then bounded Nelder-Mead from it
(:func:`_fit_stage`), with a Nelder-Mead that tells the evaluator ahead which points it may ask for next
(:func:`_nelder_mead_bounded`). See :mod:`cosim.calibration`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ..exceptions import CosimError
from ._evaluator import _Evaluator
from ._parameters import BOUNDS, _check_parameters
from ._plan import StagePlan

__all__: list[str] = []

_SIMPLEX = {"lag_s": 0.15, "zeta": 0.25, "dead_time_s": 0.3, "pump_scale": 0.01, "pump_ramp_s": 3.0}
_SIMPLEX_REL = {"lag_s", "zeta"}


class _MaxFev(Exception):
    """The Nelder-Mead evaluation budget is spent."""


def _nelder_mead_bounded(
    f: Callable[[np.ndarray], float],
    _x0: np.ndarray,
    bounds: Sequence[tuple[float, float]],
    initial_simplex: np.ndarray,
    maxfev: int,
    xatol: float,
    fatol: float,
    prefetch: Callable[[list[np.ndarray]], None] | None = None,
) -> np.ndarray:
    """Bounded Nelder-Mead, step for step the algorithm of ``scipy.optimize.minimize(method="Nelder-Mead",
    bounds=..., options={"maxfev", "xatol", "fatol", "initial_simplex"})`` (SciPy 1.17; reflection 1,
    expansion 2, contraction 1/2, shrink 1/2; trial points clipped into the bounds), so that it visits the
    same points and returns the same minimum (a test compares the two). What it adds: ``prefetch`` is told,
    before a trial point is evaluated, the points the iteration may evaluate next (the reflection with the
    likeliest second point, every vertex of a shrink), so that they can be evaluated in parallel; ``f`` is
    then asked for them one by one as SciPy would. The start point ``_x0`` is not used (SciPy starts from
    ``initial_simplex`` too); it keeps SciPy's order of the arguments."""
    lb = np.array([lo for lo, _ in bounds], dtype=float)
    ub = np.array([hi for _, hi in bounds], dtype=float)
    rho, chi, psi, sigma = 1.0, 2.0, 0.5, 0.5
    sim = np.asarray(np.atleast_2d(initial_simplex), dtype=float).copy()
    N = sim.shape[1]
    sim = np.clip(np.where(sim > ub, 2 * ub - sim, sim), lb, ub)  # reflected into the interior, as SciPy does
    calls = [0]

    def func(x: np.ndarray) -> float:
        if calls[0] >= maxfev:
            raise _MaxFev
        calls[0] += 1
        return float(np.asarray(f(np.copy(x))).item())  # a scalar, or a one-element array as SciPy takes it

    def ahead(points: list[np.ndarray]) -> None:
        if prefetch is not None:
            prefetch(points[: max(maxfev - calls[0], 0)])

    fsim = np.full((N + 1,), np.inf, dtype=float)
    ahead(list(sim))
    try:
        for k in range(N + 1):
            fsim[k] = func(sim[k])
    except _MaxFev:
        pass
    ind = np.argsort(fsim)
    sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    ind = np.argsort(fsim)
    fsim, sim = np.take(fsim, ind, 0), np.take(sim, ind, 0)
    last = "expand"  # which second point the last iteration needed (the guess for this one's)
    while calls[0] < maxfev:
        try:
            if np.max(np.ravel(np.abs(sim[1:] - sim[0]))) <= xatol and np.max(np.abs(fsim[0] - fsim[1:])) <= fatol:
                break
            xbar = np.add.reduce(sim[:-1], 0) / N
            xr = np.clip((1 + rho) * xbar - rho * sim[-1], lb, ub)
            xe = np.clip((1 + rho * chi) * xbar - rho * chi * sim[-1], lb, ub)
            xc = np.clip((1 + psi * rho) * xbar - psi * rho * sim[-1], lb, ub)
            xcc = np.clip((1 - psi) * xbar + psi * sim[-1], lb, ub)
            ahead([xr, {"expand": xe, "outside": xc}.get(last, xcc)])
            fxr = func(xr)
            doshrink = 0
            if fxr < fsim[0]:
                last = "expand"
                fxe = func(xe)
                if fxe < fxr:
                    sim[-1], fsim[-1] = xe, fxe
                else:
                    sim[-1], fsim[-1] = xr, fxr
            elif fxr < fsim[-2]:
                sim[-1], fsim[-1] = xr, fxr
            else:
                if fxr < fsim[-1]:
                    last = "outside"
                    fxc = func(xc)
                    if fxc <= fxr:
                        sim[-1], fsim[-1] = xc, fxc
                    else:
                        doshrink = 1
                else:
                    last = "inside"
                    fxcc = func(xcc)
                    if fxcc < fsim[-1]:
                        sim[-1], fsim[-1] = xcc, fxcc
                    else:
                        doshrink = 1
                if doshrink:
                    shrunk = [np.clip(sim[0] + sigma * (sim[j] - sim[0]), lb, ub) for j in range(1, N + 1)]
                    ahead(shrunk)
                    for j in range(1, N + 1):
                        sim[j] = shrunk[j - 1]
                        fsim[j] = func(sim[j])
        except _MaxFev:
            pass
        ind = np.argsort(fsim)
        sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    return sim[0].copy()


def _nelder_mead(
    f: Callable[[np.ndarray], float],
    x0: np.ndarray,
    names: Sequence[str],
    maxfev: int,
    tol: tuple[float, float],
    prefetch: Callable[[list[np.ndarray]], None] | None = None,
) -> np.ndarray:
    bounds = [BOUNDS[k] for k in names]
    pts = [x0.copy()]
    for j, k in enumerate(names):
        p = x0.copy()
        step = _SIMPLEX[k] * abs(x0[j]) if k in _SIMPLEX_REL else _SIMPLEX[k]
        lo, hi = bounds[j]
        p[j] = x0[j] + step if x0[j] + step <= hi else x0[j] - step
        p[j] = min(max(p[j], lo), hi)
        pts.append(p)
    return _nelder_mead_bounded(f, x0, bounds, np.array(pts), int(maxfev), tol[0], tol[1], prefetch)


def _grid_points(grid: Mapping[str, Sequence[float]], names: Sequence[str]) -> list[dict[str, float]]:
    missing = [k for k in names if k not in grid or len(grid[k]) == 0]
    if missing:
        raise ValueError(f"the start grid needs values for {list(names)}: missing {missing}")
    points: list[dict[str, float]] = [{}]
    for k in names:
        points = [{**p, k: float(v)} for p in points for v in grid[k]]
    return [_check_parameters(p) for p in points]


#: Nelder-Mead stopping tolerances (xatol in the parameters' units, fatol of the cost) per stage.
_TOL = {"actuator": (1e-2, 1e-4), "all": (1e-3, 1e-6)}


def _fit_stage(ev: _Evaluator, plan: StagePlan, fixed: Mapping[str, float]) -> dict[str, float]:
    """Best point of the stage's grid, then bounded Nelder-Mead from it over its free parameters (the others
    ``fixed``): the fitted values."""
    names, stage, keys, maxfev = plan.free, plan.run, plan.targets, plan.maxfev
    if not names:
        return {}
    best: dict[str, float] | None = None
    best_cost = math.inf
    points = _grid_points(plan.grid, names)
    ev.prefetch(({**fixed, **p}, stage) for p in points)
    for p in points:
        c = ev.cost({**fixed, **p}, stage, keys)
        if c < best_cost:
            best, best_cost = p, c
    if best is None:
        raise CosimError(f"no point of the start grid {dict(plan.grid)} has a finite cost")
    if maxfev <= 0:
        return dict(best)
    x0 = np.array([best[k] for k in names])

    def theta_of(x: np.ndarray) -> dict[str, float]:
        return {**fixed, **dict(zip(names, map(float, x), strict=True))}

    def f(x: np.ndarray) -> float:
        return ev.cost(theta_of(x), stage, keys)

    def ahead(xs: list[np.ndarray]) -> None:
        ev.prefetch((theta_of(x), stage) for x in xs)

    x = _nelder_mead(f, x0, names, maxfev, _TOL[stage], ahead)
    fit = dict(zip(names, map(float, x), strict=True))
    return fit if f(x) <= best_cost else dict(best)
