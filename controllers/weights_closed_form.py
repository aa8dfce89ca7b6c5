"""The paper's closed-form weight rule (Sec. 3.3, Eq. 35-38a), next to the exact evaluation of
:mod:`controllers.weights`.

The paper obtains each loop's closed-loop set-point gain K(z) (Eq. 32), transforms it to continuous time with
Tustin's bilinear map (step 1, Eq. 35-36), reduces its order (step 2, Eq. 37) and reads the optimal weight
off the reduced model in closed form (step 3, Eq. 38a-c). This module does the same, step by step:

1. **K(z)** of loop i is the exact nominal closed loop the weight search simulates (the fusion controller
   with its MPC in closed form, on the linear design model): its Markov parameters ``h[k]`` are the
   differences of the normalised set-point step response (:class:`controllers.weights._Responses`).
2. **Tustin.** ``K(s) = K(z)`` at ``z = (1 + s te/2) / (1 - s te/2)``. Its Taylor coefficients at ``s = 0``
   follow from the moments of ``h``: ``z^-k = exp(-2k artanh(s te/2))``, so (``a = s te/2``,
   ``m_j = sum_k k^j h[k]``)::

       K = m_0 - 2 m_1 a + 2 m_2 a^2 - (4/3 m_3 + 2/3 m_1) a^3 + O(a^4)           (:func:`tustin_taylor`)

3. **Order reduction** to ``r = 2`` (Eq. 37 requires ``r < p/2``; the weights' formulas of Eq. 38 use
   ``alpha_1, alpha_2, beta_1, beta_2`` only)::

       K~(s) = (beta_1 s + beta_2) / (s^2 + alpha_1 s + alpha_2)

   Eq. 37 is a continued-fraction (Cauer second form) expansion about ``s = 0``; truncated after two
   iterations it matches the first four Taylor coefficients of K(s), i.e. it is the [1/2] Pade approximant at
   ``s = 0``, which :func:`pade_second_order` solves in closed form.
4. **Eq. 38.** ``delta = sqrt(alpha_2 - alpha_1^2 / 4)`` (38b, the damped frequency), ``sigma`` the overshoot
   discriminant of 38c, and the objective of 38a::

       J(w) = | pi - theta(w) - delta(w) t_s(w) |,   t_s = (8 + 2 ln sigma) / alpha_1   (cascade overshoots)
                                                     t_s = 8 / alpha_1                   (it does not)

   where ``pi - theta = delta t_p`` is the first peak's phase and ``t_s`` the 2 % settling time of the reduced
   model's envelope (``ln 0.02 ~ -4``). **Where the print is garbled:** 38a prints
   ``2 beta_1 arctg delta / (2 beta_2 - alpha_1 beta_1)``; the first peak of K~'s step response is at
   ``tan(delta t_p) = -2 beta_1 delta / (2 beta_2 - alpha_1 beta_1)``, so the term is read as
   ``theta = atan2(2 beta_1 delta, 2 beta_2 - alpha_1 beta_1)`` (the quadrant fixed by the two signs).
   38c evaluates sigma "at w = 1" (the cascade), which decides the branch (Eq. 39), and 38a uses sigma(w);
   both are used so.

The rule (Eq. 38a with Eq. 39): w* is the argmin of J over the grid (the first peak and the settling
coincide: the critical point of Eq. 34), ties broken by Eq. 39 (the largest weight when the reduced cascade,
w = 1, overshoots by more than the tolerance, else the smallest). J is defined where the reduced model
oscillates (complex poles); where it is defined nowhere, the Eq. 39 end of the set of weights whose reduced
model does not overshoot. The tolerance enters only the branch: Eq. 38a's argmin does not test the overshoot
at w* (the paper's W* constraint is "necessary and non-sufficient"); :attr:`ClosedFormAnalysis.exact_overshoot`
shows what the exact response does there. The loops are treated in turn from the cascade, as in
:func:`controllers.weights.optimal_weights`.

**Its assumptions** are that each loop's response is close to second order (one dominant complex pair and
one zero); where it holds the reduced model's first-peak overshoot (:meth:`SecondOrder.overshoot`) is the
exact one (tests check both the reduction and this limit).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import ControllerSettingsError
from .weights import (
    _cache_key,
    _cache_mode,
    _Responses,
    cache_dir,
    first_peak_overshoot,
    read_cache_entry,
    write_cache_entry,
)

__all__ = [
    "ClosedFormAnalysis",
    "SecondOrder",
    "closed_form_weights",
    "pade_second_order",
    "reduce_response",
    "replace_tolerance",
    "tustin_taylor",
]


def tustin_taylor(h: np.ndarray, te: float) -> np.ndarray:
    """Taylor coefficients ``c_0..c_3`` at ``s = 0`` of ``K(s) = sum_k h[k] z^-k`` with Tustin's
    ``z = (1 + s te/2) / (1 - s te/2)`` (``h[k]``: the Markov parameter k samples after the input, ``h[0]`` the
    feed-through).

    The sums run over the given samples: ``h`` must have decayed (the response settled) for the moments up to
    ``k^3`` to be those of K(z).

    Parameters
    ----------
    h : ndarray
        The Markov parameters, ``h[0]`` the feed-through.
    te : float
        Sampling period, s.
    """
    h = np.asarray(h, dtype=float).reshape(-1)
    if h.size < 4 or not np.all(np.isfinite(h)) or not (math.isfinite(te) and te > 0):
        raise ControllerSettingsError(f"tustin_taylor needs >= 4 finite samples and te > 0, got {h.size}, te={te!r}")
    k = np.arange(h.size, dtype=float)
    m0, m1, m2, m3 = (float(np.sum(k**j * h)) for j in range(4))
    a = np.array([m0, -2.0 * m1, 2.0 * m2, -(4.0 / 3.0) * m3 - (2.0 / 3.0) * m1])
    return a * (0.5 * te) ** np.arange(4)


@dataclass(frozen=True)
class SecondOrder:
    """``K~(s) = (beta_1 s + beta_2) / (s^2 + alpha_1 s + alpha_2)`` (Eq. 37 with r = 2) and Eq. 38's terms."""

    alpha1: float
    """Denominator coefficient alpha_1, 1/s."""
    alpha2: float
    """Denominator coefficient alpha_2, 1/s^2."""
    beta1: float
    """Numerator coefficient beta_1, 1/s."""
    beta2: float
    """Numerator coefficient beta_2, 1/s^2."""

    @property
    def gain(self) -> float:
        """Static gain ``beta_2 / alpha_2``."""
        return self.beta2 / self.alpha2

    @property
    def stable(self) -> bool:
        return self.alpha1 > 0 and self.alpha2 > 0

    @property
    def delta(self) -> float:
        """Eq. 38b: ``sqrt(alpha_2 - alpha_1^2/4)``, the damped frequency (rad/s); 0 for real poles."""
        d2 = self.alpha2 - 0.25 * self.alpha1**2
        return math.sqrt(d2) if d2 > 0 else 0.0

    @property
    def sigma(self) -> float:
        """Eq. 38c's overshoot discriminant ``sqrt(1 - alpha_1 b + alpha_2 b^2)``, ``b = beta_1/beta_2``: the
        distance of the zero ``-1/b`` from the poles, times ``|b|``."""
        b = self.beta1 / self.beta2
        return math.sqrt(max(1.0 - self.alpha1 * b + self.alpha2 * b * b, 0.0))

    @property
    def theta(self) -> float:
        """The phase of the first peak: ``delta t_p = pi - theta``, ``theta = atan2(2 b1 delta, 2 b2 - a1 b1)``."""
        return math.atan2(2.0 * self.beta1 * self.delta, 2.0 * self.beta2 - self.alpha1 * self.beta1)

    def step(self, t: np.ndarray) -> np.ndarray:
        """Unit-step response at times ``t`` (closed form)."""
        t = np.asarray(t, dtype=float)
        K, a = self.gain, 0.5 * self.alpha1
        d2 = self.alpha2 - a * a
        if d2 > 0:
            d = math.sqrt(d2)
            return K - np.exp(-a * t) * (K * np.cos(d * t) + (a * K - self.beta1) / d * np.sin(d * t))
        if d2 == 0:  # double pole -a: y = K - e^{-at} (K + (aK - beta1) t)
            return K - np.exp(-a * t) * (K + (a * K - self.beta1) * t)
        r = math.sqrt(-d2)
        p1, p2 = -a + r, -a - r  # y = K + c1 e^{p1 t} + c2 e^{p2 t}, y(0) = 0, y'(0) = beta1
        c1 = (self.beta1 + K * p2) / (p1 - p2)
        c2 = -K - c1
        return K + c1 * np.exp(p1 * t) + c2 * np.exp(p2 * t)

    def peak_time(self) -> float:
        """Time of the first maximum of the step response (s); inf if it has none (monotone)."""
        if self.delta > 0:
            return (math.pi - self.theta) / self.delta
        a = 0.5 * self.alpha1
        r2 = a * a - self.alpha2
        if r2 <= 0:  # double pole -a: y' = e^{-at} (beta1 + a c t), c = a K - beta1
            c = a * self.gain - self.beta1
            t = -self.beta1 / (a * c) if a * c != 0 else math.inf
            return t if t > 0 else math.inf
        r = math.sqrt(r2)
        p1, p2 = -a + r, -a - r
        K = self.gain
        c1 = (self.beta1 + K * p2) / (p1 - p2)
        c2 = -K - c1
        ratio = -(c2 * p2) / (c1 * p1) if c1 * p1 != 0 else -1.0  # h = c1 p1 e^{p1 t} + c2 p2 e^{p2 t} = 0
        if ratio <= 0:
            return math.inf
        t = math.log(ratio) / (p1 - p2)
        return t if t > 0 else math.inf

    def overshoot(self) -> float:
        """First-peak overshoot of the step response, fraction of the final value (<= 0: none; monotone: 0)."""
        tp = self.peak_time()
        if not math.isfinite(tp):
            return 0.0
        return float(self.step(np.array([tp]))[0] / self.gain - 1.0)

    def settling_time(self, overshoots: bool) -> float:
        """Eq. 38a's settling time: ``(8 + 2 ln sigma) / alpha_1`` if the cascade overshoots, else ``8 / alpha_1``."""
        if overshoots:
            s = self.sigma
            return (8.0 + 2.0 * math.log(s)) / self.alpha1 if s > 0 else 8.0 / self.alpha1
        return 8.0 / self.alpha1

    def objective(self, overshoots: bool) -> float:
        """Eq. 38a: ``|pi - theta - delta t_s|`` (``delta (t_p - t_s)``); nan for an unstable reduction or real
        poles (delta of Eq. 38b is then not real: the reduced response does not oscillate and Eq. 38a does not
        apply)."""
        if not self.stable or self.delta <= 0:
            return math.nan
        return abs(math.pi - self.theta - self.delta * self.settling_time(overshoots))


def pade_second_order(c: np.ndarray) -> SecondOrder:
    """The [1/2] Pade approximant at ``s = 0`` of ``K(s) = c_0 + c_1 s + c_2 s^2 + c_3 s^3 + ...``.

    ``(c_0 + c_1 s + c_2 s^2 + c_3 s^3)(alpha_2 + alpha_1 s + s^2) = beta_2 + beta_1 s + O(s^4)``::

        [c_1 c_2] [alpha_1]   [-c_0]
        [c_2 c_3] [alpha_2] = [-c_1],   beta_2 = c_0 alpha_2,   beta_1 = c_1 alpha_2 + c_0 alpha_1

    Parameters
    ----------
    c : ndarray
        The Taylor coefficients c_0 .. c_3 (:func:`tustin_taylor`).
    """
    c0, c1, c2, c3 = (float(x) for x in np.asarray(c, dtype=float)[:4])
    det = c1 * c3 - c2 * c2
    if not math.isfinite(det) or abs(det) <= 1e-300:
        raise ControllerSettingsError("second-order reduction: the moments are degenerate (K(s) of order < 2)")
    a1 = (-c0 * c3 + c1 * c2) / det
    a2 = (-c1 * c1 + c0 * c2) / det
    return SecondOrder(a1, a2, c1 * a2 + c0 * a1, c0 * a2)


def reduce_response(z: np.ndarray, te: float) -> SecondOrder:
    """The reduced model (steps 1-3) of a normalised step response ``z`` (``z[0] = 0`` at the step, one
    sample per ``te``).

    Parameters
    ----------
    z : ndarray
        The normalised step response, ``z[0] = 0`` at the step.
    te : float
        Sampling period, s.
    """
    z = np.asarray(z, dtype=float).reshape(-1)
    h = np.diff(z, prepend=0.0)  # Markov parameters (z[0] = 0: no feed-through)
    return pade_second_order(tustin_taylor(h, te))


@dataclass(frozen=True)
class ClosedFormAnalysis:
    """Result of :func:`closed_form_weights`."""

    weights: np.ndarray
    """w* of each loop by the closed form."""
    rule: tuple[str, ...]
    """How each loop's weight was chosen."""
    cascade_overshoots: tuple[bool, ...]
    """Whether the reduced cascade (w = 1) overshoots by more than the tolerance (the Eq. 38c / 39 branch)."""
    grid: np.ndarray
    """The weight grid."""
    objective: np.ndarray
    """J(w) of Eq. 38a on the grid, shape (N, len(grid)), from the last sweep (nan: unstable reduction)."""
    model_overshoot: np.ndarray
    """First-peak overshoot of the reduced model on the grid, shape (N, len(grid)), fraction."""
    exact_overshoot: np.ndarray
    """First-peak overshoot of the exact response on the grid, shape (N, len(grid)), fraction."""
    reduced: tuple[SecondOrder | None, ...]
    """The reduced model of each loop at its w* (None: the moments were degenerate)."""
    sweeps: int
    """Sweeps over the loops made (until no weight moved by more than 0.001)."""
    tol: float
    """Overshoot counted as none, fraction of the step."""
    structure: str
    """The fusion structure the weights are for (``fusion.structure``)."""


RULE_CF_ARGMIN = "argmin of J (Eq. 38a: the first peak at the settling time)"
RULE_CF_UNDEFINED = "J undefined (no oscillating reduction): the Eq. 39 end of the reduced model's overshoot-free set"


def _loop_curves(ev: _Responses, loop: int, weights: np.ndarray, grid: np.ndarray, te: float):
    """(reduced models, J-independent data) of ``loop`` on ``grid``, the other loops at ``weights``."""
    w = np.array(weights, dtype=float)
    cands = []
    for g in grid:
        w[loop] = g
        cands.append(w.copy())
    ev.prefetch(loop, cands)
    models: list[SecondOrder | None] = []
    exact = np.empty(grid.size)
    for k, g in enumerate(grid):
        w[loop] = g
        y = ev.response(loop, w)
        z = (y[:, loop] - y[0, loop]) / ev.step
        exact[k] = first_peak_overshoot(z)
        try:
            models.append(reduce_response(z, te))
        except ControllerSettingsError:
            models.append(None)
    return models, exact


def _one_loop_cf(ev: _Responses, loop: int, weights: np.ndarray, grid: np.ndarray, tol: float, te: float):
    models, exact = _loop_curves(ev, loop, weights, grid, te)
    mo = np.array([m.overshoot() if m is not None and m.stable else math.nan for m in models])
    casc = models[-1]
    overshoots = bool(casc is not None and casc.stable and casc.overshoot() > tol)
    J = np.array([m.objective(overshoots) if m is not None else math.nan for m in models])
    k = _argmin(J, overshoots)
    if k is None:
        ok = np.nonzero(np.nan_to_num(mo, nan=np.inf) <= tol)[0]
        k = (int(ok.max()) if overshoots else int(ok.min())) if ok.size else grid.size - 1
        return float(grid[k]), RULE_CF_UNDEFINED, overshoots, J, mo, exact, models[k]
    # refine: the argmin again on a grid 10 times finer between the coarse neighbours
    fine = np.linspace(grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)], _REFINE)
    f_models, _ = _loop_curves(ev, loop, weights, fine, te)
    fJ = np.array([m.objective(overshoots) if m is not None else math.nan for m in f_models])
    kf = _argmin(fJ, overshoots)
    if kf is None or fJ[kf] > J[k]:
        return float(grid[k]), RULE_CF_ARGMIN, overshoots, J, mo, exact, models[k]
    return float(fine[kf]), RULE_CF_ARGMIN, overshoots, J, mo, exact, f_models[kf]


_REFINE = 21  # points of the refinement between the coarse neighbours of the argmin


def _argmin(J: np.ndarray, overshoots: bool) -> int | None:
    """Index of the smallest finite J, ties broken by Eq. 39 (the largest weight when the cascade overshoots)."""
    finite = np.isfinite(J)
    if not finite.any():
        return None
    best = float(np.min(J[finite]))
    ties = np.nonzero(finite & (J <= best + 1e-9))[0]
    return int(ties.max() if overshoots else ties.min())


def closed_form_weights(
    model: Any,
    config: Any = None,
    step: float = 0.1,
    n_steps: int = 400,
    tol: float | None = None,
    points: int = 21,
    max_sweeps: int = 4,
) -> ClosedFormAnalysis:
    """Optimal fusion weights by the paper's closed form (Eq. 35-38a, module docstring), loop by loop.

    Parameters
    ----------
    model : fmu_plant.linear.LinearModel
        Nominal plant (design model).
    config : ControllerConfig
        Controller settings (fusion structure, decoupler, MPC, PID); the weights are not used.
    step : float
        Set-point step of the responses, m^3/h (the analysis is linear).
    n_steps : int
        Samples per response: long enough for the moments up to k^3 to converge (the response settled).
    tol : float, optional
        Overshoot counted as none, fraction of the step; None: ``config.fusion.overshoot_tolerance``.
    points : int
        Points of the coarse weight grid on [0, 1]; J's argmin on it is refined on a grid ten times finer
        between its neighbours (resolution ``1 / (10 (points - 1))``, 0.005 by default).
    max_sweeps : int
        Sweeps over the loops at most (until no weight moves by more than 0.001).

    Notes
    -----
    The result is cached like :func:`controllers.weights.optimal_weights`'s (same switches, same folder).
    """
    from .config import ControllerConfig

    cfg = config or ControllerConfig()
    tol_v = cfg.fusion.overshoot_tolerance if tol is None else tol
    if not (
        step > 0
        and isinstance(n_steps, int | np.integer)
        and n_steps >= 50
        and isinstance(points, int | np.integer)
        and points >= 5
        and isinstance(max_sweeps, int | np.integer)
        and max_sweeps >= 1
        and isinstance(tol_v, int | float)
        and 0 <= tol_v < 1
    ):
        raise ControllerSettingsError(
            f"closed-form weights need step > 0, n_steps >= 50, points >= 5, max_sweeps >= 1, 0 <= tol < 1; got "
            f"step={step!r}, n_steps={n_steps!r}, points={points!r}, max_sweeps={max_sweeps!r}, tol={tol_v!r}"
        )
    settings = {
        "rule": "closed_form",
        "format": _CF_FORMAT,
        "step": float(step),
        "n_steps": int(n_steps),
        "tol": float(tol_v),
        "points": int(points),
        "max_sweeps": int(max_sweeps),
    }
    mode = _cache_mode()
    key = _cache_key(model, cfg, settings) if mode != "off" else ""
    if key and key in _CF_MEMO:
        return _cf_copy(_CF_MEMO[key])
    path = cache_dir() / f"closed-form-{key}.json"
    cf = _read_cf(path, model.n_layers) if key and mode == "disk" else None
    if cf is None:
        cf = _closed_form(model, cfg, float(step), int(n_steps), float(tol_v), int(points), int(max_sweeps))
        if key and mode == "disk":
            _write_cf(path, cf)
    if key:
        _CF_MEMO[key] = cf
    return _cf_copy(cf)


def _cf_copy(cf: ClosedFormAnalysis) -> ClosedFormAnalysis:
    """A copy whose arrays the caller may change without changing the cached result."""
    return dataclasses.replace(
        cf,
        weights=cf.weights.copy(),
        grid=cf.grid.copy(),
        objective=cf.objective.copy(),
        model_overshoot=cf.model_overshoot.copy(),
        exact_overshoot=cf.exact_overshoot.copy(),
    )


def _closed_form(
    model: Any, cfg: Any, step: float, n_steps: int, tol_v: float, points: int, max_sweeps: int
) -> ClosedFormAnalysis:
    """The analysis of :func:`closed_form_weights` (settings checked), without the cache."""
    n = model.n_layers
    te = float(model.te)
    ev = _Responses(model, cfg, step, int(n_steps))
    grid = np.linspace(0.0, 1.0, int(points))
    w = np.ones(n)
    rules, casc = [""] * n, [False] * n
    J = np.zeros((n, grid.size))
    mo = np.zeros((n, grid.size))
    ex = np.zeros((n, grid.size))
    reduced: list[Any] = [None] * n
    sweeps = 0
    for sweeps in range(1, int(max_sweeps) + 1):  # noqa: B007 - reported
        old = w.copy()
        for i in range(n):
            w[i], rules[i], casc[i], J[i], mo[i], ex[i], reduced[i] = _one_loop_cf(ev, i, w, grid, float(tol_v), te)
        if np.max(np.abs(w - old)) <= 1e-3:
            break
    return ClosedFormAnalysis(
        weights=w,
        rule=tuple(rules),
        cascade_overshoots=tuple(casc),
        grid=grid,
        objective=J,
        model_overshoot=mo,
        exact_overshoot=ex,
        reduced=tuple(reduced),
        sweeps=sweeps,
        tol=float(tol_v),
        structure=ev.structure,
    )


# the cache (as :func:`controllers.weights.optimal_weights`'s: in memory, and one JSON file per result in
# :func:`controllers.weights.cache_dir`, keyed by the same hash of the model and the settings)
_CF_FORMAT = "waterflood-cosim closed-form weights 2"
_CF_MEMO: dict[str, ClosedFormAnalysis] = {}


def _cf_to_json(cf: ClosedFormAnalysis) -> dict[str, Any]:
    return {
        "format": _CF_FORMAT,
        "weights": cf.weights.tolist(),
        "rule": list(cf.rule),
        "cascade_overshoots": list(cf.cascade_overshoots),
        "grid": cf.grid.tolist(),
        "objective": np.where(np.isfinite(cf.objective), cf.objective, -1.0).tolist(),
        "model_overshoot": np.where(np.isfinite(cf.model_overshoot), cf.model_overshoot, -1e300).tolist(),
        "exact_overshoot": cf.exact_overshoot.tolist(),
        "reduced": [None if m is None else [m.alpha1, m.alpha2, m.beta1, m.beta2] for m in cf.reduced],
        "sweeps": cf.sweeps,
        "tol": cf.tol,
        "structure": cf.structure,
    }


def _read_cf(path: Path, n: int) -> ClosedFormAnalysis | None:
    """The analysis of a cache file, or None if it cannot be read, does not match its key and checksum
    (:func:`controllers.weights.read_cache_entry`) or is not a valid one for n loops."""
    d = read_cache_entry(path)
    if d is None:
        return None
    try:
        if d["format"] != _CF_FORMAT:
            return None
        J = np.array(d["objective"], dtype=float)
        mo = np.array(d["model_overshoot"], dtype=float)
        cf = ClosedFormAnalysis(
            weights=np.array(d["weights"], dtype=float),
            rule=tuple(str(r) for r in d["rule"]),
            cascade_overshoots=tuple(bool(b) for b in d["cascade_overshoots"]),
            grid=np.array(d["grid"], dtype=float),
            objective=np.where(J < 0, np.nan, J),
            model_overshoot=np.where(mo <= -1e299, np.nan, mo),
            exact_overshoot=np.array(d["exact_overshoot"], dtype=float),
            reduced=tuple(None if m is None else SecondOrder(*(float(x) for x in m)) for m in d["reduced"]),
            sweeps=int(d["sweeps"]),
            tol=float(d["tol"]),
            structure=str(d["structure"]),
        )
    except (ValueError, KeyError, TypeError, IndexError):
        return None
    ok = (
        cf.weights.shape == (n,)
        and len(cf.rule) == n
        and len(cf.reduced) == n
        and cf.objective.shape == (n, cf.grid.size)
        and bool(np.all((cf.weights >= 0) & (cf.weights <= 1)))
    )
    return cf if ok else None


def _write_cf(path: Path, cf: ClosedFormAnalysis) -> None:
    write_cache_entry(path, _cf_to_json(cf))


def replace_tolerance(config: Any, tol: float) -> Any:
    """``config`` with ``fusion.overshoot_tolerance = tol``.

    Parameters
    ----------
    config : ControllerConfig
        The settings.
    tol : float
        The overshoot tolerance, fraction of the step.
    """
    return dataclasses.replace(config, fusion=dataclasses.replace(config.fusion, overshoot_tolerance=float(tol)))
