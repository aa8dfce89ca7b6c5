"""Steady-state hydraulics of a layered injection well (paper Sec. 2.1, Eq. 1-9 and Eq. 11).

The well is a pump, a ground (wellhead) valve with coefficient ``C0``, and N nozzles in parallel, one per
layer, each feeding a layer with the linear injectivity law of Eq. 1. With ``P`` the pressure after the
ground valve and in front of the nozzles (the post-valve downhole pressure, referred to the wellhead datum:
the hydrostatic head of the column is the same for every path and is left out, as in the paper):

- layer law (Eq. 1): ``p_j = k_j q_j + b_j``;
- nozzle (orifice) law: ``P - p_j = q_j^2 / C_j^2``; with Eq. 1 this gives the layer flow of Eq. 7;
- wellhead (Eq. 6): ``P = P0(Q) - Q^2 / C0^2`` with ``Q = sum_j q_j``, and the pump curve
  ``P0(Q) = p_supply + rho g (H0 - a Q^2)``.

All functions are vectorised over leading axes (last axis = layer where there is one) and take the units of
:mod:`fmu_plant.params`: MPa, m^3/h, (m^3/h)/sqrt(MPa), m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .exceptions import HydraulicsError
from .params import WellParams

__all__ = [
    "SI_TO_M3H_SQRT_MPA",
    "AmplitudeResult",
    "ConstraintReport",
    "FracturingRange",
    "OperatingPoint",
    "check_constraints",
    "flow_at_pressure",
    "flow_sensitivity",
    "fracturing_condition",
    "fracturing_flow_range",
    "ground_valve_coefficient",
    "layer_flow",
    "layer_flow_dC",
    "layer_flow_dP",
    "layer_pressure",
    "lower_flow_limit",
    "nozzle_area_ratio",
    "nozzle_coefficient",
    "nozzle_coefficient_dbeta",
    "nozzle_coefficients",
    "opening_gain",
    "operating_point",
    "pressure_flow_curves",
    "pump_efficiency",
    "pump_head",
    "solve_flows",
    "solve_flows_scalar",
    "solve_view_flows",
    "wave_code_amplitude",
]

#: m^3/s per sqrt(Pa)  ->  (m^3/h) per sqrt(MPa):  3600 s/h * sqrt(1e6 Pa/MPa)
SI_TO_M3H_SQRT_MPA = 3600.0 * 1e3

_MAX_ITER = 100


# ---------------------------------------------------------------------------------------------------
# Elementary laws
# ---------------------------------------------------------------------------------------------------
def layer_pressure(q_m3h, k, b):
    """Layer pressure from its flow, Eq. 1: ``p = k q + b`` (MPa).

    Parameters
    ----------
    q_m3h : float or array_like
        Layer flow, m^3/h.
    k : float or array_like
        Layer resistance, MPa per m^3/h.
    b : float or array_like
        Opening pressure, MPa.
    """
    return np.asarray(k) * np.asarray(q_m3h) + np.asarray(b)


def nozzle_area_ratio(beta, area_ratio_max: float, rangeability: float):
    """Nozzle flow-area ratio (beta-bar of Eq. 9) for a stem opening ``beta`` in [0, 1].

    Equal-percentage characteristic: ``beta_bar = beta_bar_max * R**(beta - 1)``, so each equal step of
    opening multiplies the flow area by the same factor and ``beta = 0`` is the minimum controllable area
    ``beta_bar_max / R`` (a tight shut-off is not modelled).

    Parameters
    ----------
    beta : float or array_like
        Stem opening, fraction 0..1.
    area_ratio_max : float
        Flow-area ratio at full opening (beta-bar max).
    rangeability : float
        Rangeability R of Eq. 11 (> 1).
    """
    return area_ratio_max * np.power(rangeability, np.asarray(beta, dtype=float) - 1.0)


def opening_gain(beta, rangeability: float):
    """Equal-percentage gain K_v of Eq. 11, as read here: ``K_v = R**(beta - 1) * ln R``.

    The paper prints ``R**(1/beta - 1) * ln R``, which grows without bound as the nozzle closes and is not
    the slope of any valve characteristic; the equal-percentage characteristic ``phi = R**(beta - 1)`` has
    the slope ``d phi / d beta = R**(beta - 1) ln R``, which is what this function returns (dimensionless,
    relative to full opening).

    Parameters
    ----------
    beta : float or array_like
        Stem opening, fraction 0..1.
    rangeability : float
        Rangeability R (> 1).
    """
    return np.power(rangeability, np.asarray(beta, dtype=float) - 1.0) * math.log(rangeability)


def _nozzle_scale(d_m, discharge_coeff: float, rho: float):
    """``C_m * pi d^2 / 4 * sqrt(2 / rho)`` converted to (m^3/h)/sqrt(MPa)."""
    area = math.pi * np.asarray(d_m, dtype=float) ** 2 / 4.0
    return discharge_coeff * area * math.sqrt(2.0 / rho) * SI_TO_M3H_SQRT_MPA


def nozzle_coefficient(beta, d_m, discharge_coeff: float, area_ratio_max: float, rangeability: float, rho: float):
    """Nozzle throttling coefficient C of Eq. 9, (m^3/h)/sqrt(MPa).

    Eq. 9 is the orifice equation ``C = C_m A sqrt(2 / (rho (1 - beta_bar^2)))``. As printed, its flow area
    is the full channel area ``pi d^2 / 4`` whatever the opening, so C would hardly change with the
    opening (a factor 1.15 from closed to half open). Here the flow area is the opened part of the channel,
    ``A = beta_bar * pi d^2 / 4``, with ``beta_bar`` the area ratio of :func:`nozzle_area_ratio`; the
    velocity-of-approach factor ``1 / sqrt(1 - beta_bar^2)`` is kept as printed.

    Parameters
    ----------
    beta : float or array_like
        Stem opening, fraction 0..1.
    d_m : float or array_like
        Nozzle channel bore d, m.
    discharge_coeff : float
        Nozzle flow parameter C_m of Eq. 9.
    area_ratio_max : float
        Flow-area ratio at full opening (beta-bar max).
    rangeability : float
        Rangeability R of Eq. 11 (> 1).
    rho : float
        Water density, kg/m^3.
    """
    ratio = nozzle_area_ratio(beta, area_ratio_max, rangeability)
    return _nozzle_scale(d_m, discharge_coeff, rho) * ratio / np.sqrt(1.0 - ratio**2)


def nozzle_coefficient_dbeta(beta, d_m, discharge_coeff, area_ratio_max, rangeability, rho):
    """Derivative ``dC / d beta`` of :func:`nozzle_coefficient`, (m^3/h)/sqrt(MPa) per unit opening.

    ``d beta_bar / d beta = beta_bar_max * K_v`` (Eq. 11), and ``d/dr [r / sqrt(1 - r^2)] = (1 - r^2)^-1.5``.

    Parameters
    ----------
    beta : float or array_like
        Stem opening, fraction 0..1.
    d_m : float or array_like
        Nozzle channel bore d, m.
    discharge_coeff : float
        Nozzle flow parameter C_m of Eq. 9.
    area_ratio_max : float
        Flow-area ratio at full opening (beta-bar max).
    rangeability : float
        Rangeability R of Eq. 11 (> 1).
    rho : float
        Water density, kg/m^3.
    """
    ratio = nozzle_area_ratio(beta, area_ratio_max, rangeability)
    dratio = area_ratio_max * opening_gain(beta, rangeability)
    return _nozzle_scale(d_m, discharge_coeff, rho) * dratio / (1.0 - ratio**2) ** 1.5


def ground_valve_coefficient(beta0, C0_max: float):
    """Ground valve coefficient C0 for an opening ``beta0`` (linear characteristic), (m^3/h)/sqrt(MPa).

    Parameters
    ----------
    beta0 : float or array_like
        Ground valve opening, fraction 0..1.
    C0_max : float
        The coefficient at full opening, (m^3/h)/sqrt(MPa).
    """
    return np.asarray(beta0, dtype=float) * C0_max


def layer_flow(P, C, k, b):
    """Layer flow of Eq. 7 for a post-valve pressure ``P`` (MPa), m^3/h.

    Eq. 7, ``q = (C sqrt(C^2 k^2 + 4 (P - b)) - C^2 k) / 2``, is the positive root of
    ``q^2 / C^2 + k q = P - b`` (nozzle law plus Eq. 1). It is evaluated in the algebraically identical form
    ``q = 2 C (P - b) / (sqrt(C^2 k^2 + 4 (P - b)) + C k)``, which does not cancel for small ``P - b``.
    The flow is zero when ``P <= b`` (the distributor's check valve stops back-flow).

    Parameters
    ----------
    P : float or array_like
        Post-valve pressure, MPa.
    C : float or array_like
        Nozzle coefficient, (m^3/h)/sqrt(MPa).
    k : float or array_like
        Layer resistance of Eq. 1, MPa per m^3/h.
    b : float or array_like
        Layer opening pressure of Eq. 1, MPa.
    """
    P = np.asarray(P, dtype=float)
    C = np.asarray(C, dtype=float)
    k = np.asarray(k, dtype=float)
    dp = np.maximum(P - np.asarray(b, dtype=float), 0.0)
    ck = C * k
    den = np.sqrt(ck * ck + 4.0 * dp) + ck
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.where(den > 0.0, 2.0 * C * dp / np.where(den > 0.0, den, 1.0), 0.0)
    return q


def layer_flow_dP(q, C, k):
    """``dq/dP`` at fixed C for a flowing layer: ``C^2 / (2 q + k C^2)``, (m^3/h)/MPa.

    Differentiating ``q^2 / C^2 + k q = P - b``. Returns 0 where the layer does not flow; the caller masks
    by ``P > b``.

    Parameters
    ----------
    q : float or array_like
        Layer flow, m^3/h.
    C : float or array_like
        Nozzle coefficient, (m^3/h)/sqrt(MPa).
    k : float or array_like
        Layer resistance of Eq. 1, MPa per m^3/h.
    """
    C2 = np.asarray(C, dtype=float) ** 2
    den = 2.0 * np.asarray(q, dtype=float) + np.asarray(k, dtype=float) * C2
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0.0, C2 / np.where(den > 0.0, den, 1.0), 0.0)


def layer_flow_dC(q, C, k):
    """``dq/dC`` at fixed P: ``2 q^2 / (C (2 q + k C^2))``, (m^3/h) per (m^3/h)/sqrt(MPa).

    Parameters
    ----------
    q : float or array_like
        Layer flow, m^3/h.
    C : float or array_like
        Nozzle coefficient, (m^3/h)/sqrt(MPa).
    k : float or array_like
        Layer resistance of Eq. 1, MPa per m^3/h.
    """
    q = np.asarray(q, dtype=float)
    C = np.asarray(C, dtype=float)
    den = C * (2.0 * q + np.asarray(k, dtype=float) * C * C)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0.0, 2.0 * q * q / np.where(den > 0.0, den, 1.0), 0.0)


def pump_head(Q_m3h, H0_m: float, a_m_per_m3h2: float):
    """Pump head on its curve ``H = H0 - a Q^2``, m.

    Parameters
    ----------
    Q_m3h : float or array_like
        Whole-well flow, m^3/h.
    H0_m : float
        Shut-off head, m.
    a_m_per_m3h2 : float
        Curve coefficient a, m per (m^3/h)^2.
    """
    Q = np.asarray(Q_m3h, dtype=float)
    return H0_m - a_m_per_m3h2 * Q * Q


def pump_efficiency(Q_m3h, Q_bep_m3h: float, eta_max: float):
    """Pump efficiency, a parabola through 0 at Q = 0 with its maximum ``eta_max`` at ``Q_bep``.

    ``eta = eta_max * x (2 - x)`` with ``x = Q / Q_bep``, clipped at 0 beyond ``2 Q_bep``.

    Parameters
    ----------
    Q_m3h : float or array_like
        Whole-well flow, m^3/h.
    Q_bep_m3h : float
        Best-efficiency flow, m^3/h.
    eta_max : float
        Efficiency there, in (0, 1].
    """
    x = np.asarray(Q_m3h, dtype=float) / Q_bep_m3h
    return np.clip(eta_max * x * (2.0 - x), 0.0, 1.0)


# ---------------------------------------------------------------------------------------------------
# Operating point
# ---------------------------------------------------------------------------------------------------
def solve_flows(C, k, b, Ps, c):
    """Solve the whole-well operating point for given throttling coefficients.

    Unknowns: the whole-well flow Q and the post-valve pressure P. Equations: ``P = Ps - c Q^2`` (pump curve
    plus Eq. 6, ``c = rho g a 1e-6 + 1/C0^2``) and ``Q = sum_j q_j(P)`` (Eq. 7). Eliminating P gives the scalar
    equation ``h(Q) = sum_j q_j(Ps - c Q^2) - Q = 0``, strictly decreasing (``h' <= -1``) and bracketed by
    ``[0, sqrt((Ps - P_lo)/c)]`` with ``P_lo = min(Ps, min_j b_j)``. It is solved by Newton's method, with a
    bisection step whenever Newton leaves the bracket (the kinks at ``P = b_j`` are convex).

    Parameters
    ----------
    C : array_like, shape (..., N)
        Nozzle coefficients, (m^3/h)/sqrt(MPa).
    k, b : array_like, shape (N,) or (..., N)
        Layer resistance (MPa per m^3/h) and opening pressure (MPa).
    Ps : float or array_like, shape (...)
        Pump outlet pressure at zero flow, MPa.
    c : float or array_like, shape (...)
        Wellhead resistance ``rho g a 1e-6 + 1 / C0^2``, MPa/(m^3/h)^2; ``inf`` for a closed ground valve.

    Returns
    -------
    P : ndarray, shape (...)
        Post-valve pressure, MPa.
    q : ndarray, shape (..., N)
        Layer flows, m^3/h.

    Raises
    ------
    HydraulicsError
        Non-finite input or no convergence in 100 iterations (never returns an unconverged point).
    """
    C = np.asarray(C, dtype=float)
    k = np.broadcast_to(np.asarray(k, dtype=float), C.shape)
    b = np.broadcast_to(np.asarray(b, dtype=float), C.shape)
    shape = C.shape[:-1]
    Ps = np.broadcast_to(np.asarray(Ps, dtype=float), shape).copy()
    c = np.broadcast_to(np.asarray(c, dtype=float), shape).copy()
    if not (np.all(np.isfinite(C)) and np.all(np.isfinite(Ps)) and not np.any(np.isnan(c))):
        raise HydraulicsError("operating point: non-finite nozzle coefficient or pump pressure")
    if np.any(C < 0) or np.any(c <= 0):
        raise HydraulicsError("operating point: throttling coefficients must be >= 0")

    b_min = b.min(axis=-1)
    P_lo = np.minimum(Ps, b_min)
    closed = ~np.isfinite(c)  # ground valve closed: no flow, the lowest-pressure layer holds the column
    c_safe = np.where(closed, 1.0, c)
    Q_hi = np.where(closed, 0.0, np.sqrt(np.maximum(Ps - P_lo, 0.0) / c_safe))
    lo = np.zeros(shape)
    hi = Q_hi.copy()
    Q = Q_hi.copy()  # start at the right end: h is concave between kinks, Newton then moves monotonically
    done = Q_hi <= 0.0
    for _ in range(_MAX_ITER):
        P = Ps - c_safe * Q * Q
        q = layer_flow(P[..., None], C, k, b)
        flowing = P[..., None] > b
        s = np.where(flowing, layer_flow_dP(q, C, k), 0.0)
        h = q.sum(axis=-1) - Q
        dh = -2.0 * c_safe * Q * s.sum(axis=-1) - 1.0
        pos = h > 0.0
        lo = np.where(pos, Q, lo)
        hi = np.where(pos, hi, Q)
        Qn = Q - h / dh
        outside = (Qn <= lo) | (Qn >= hi)
        Qn = np.where(outside & (h != 0.0), 0.5 * (lo + hi), Qn)
        step = np.abs(Qn - Q)
        conv = (step <= 4e-16 * np.maximum(Q, 1.0)) | (h == 0.0) | (hi - lo <= 4e-16 * np.maximum(hi, 1.0))
        Q = np.where(done, Q, Qn)
        done = done | conv
        if np.all(done):
            break
    else:
        bad = int(np.count_nonzero(~done))
        raise HydraulicsError(f"operating point: Newton did not converge in {_MAX_ITER} iterations for {bad} case(s)")
    P = np.where(closed, b_min, Ps - c_safe * Q * Q)
    q = np.where(closed[..., None], 0.0, layer_flow(P[..., None], C, k, b))
    return P, q


def _newton_total_flow(rows, Ps: float, c: float, Q: float, hi: float) -> float:
    """Newton's method of :func:`solve_flows` on ``h(Q) = sum_j q_j(Ps - c Q^2) - Q`` in plain Python floats.

    ``rows`` holds per layer ``(b, (C k)^2, C k, 2 C, C^2 k, C^2)``, the parts of Eq. 7 and of its derivative
    that do not change with P; the bracket is ``[0, hi]`` and Newton starts at ``Q`` (in it).
    """
    lo = 0.0
    sqrt = math.sqrt
    for _ in range(_MAX_ITER):
        P = Ps - c * Q * Q
        qs = 0.0
        ss = 0.0
        for bj, ck2, ck, C2x, ckC, CC in rows:
            dp = P - bj
            if dp > 0.0:
                den = sqrt(ck2 + 4.0 * dp) + ck
                if den > 0.0:
                    qj = C2x * dp / den  # Eq. 7 in its non-cancelling form
                    qs += qj
                    d2 = 2.0 * qj + ckC
                    if d2 > 0.0:
                        ss += CC / d2
        h = qs - Q
        if h == 0.0:
            return Q
        if h > 0.0:
            lo = Q
        else:
            hi = Q
        Qn = Q - h / (-2.0 * c * Q * ss - 1.0)
        if Qn <= lo or Qn >= hi:
            Qn = 0.5 * (lo + hi)
        step = abs(Qn - Q)
        Q = Qn
        if step <= 4e-16 * max(Q, 1.0) or hi - lo <= 4e-16 * max(hi, 1.0):
            return Q
    raise HydraulicsError(f"operating point: Newton did not converge in {_MAX_ITER} iterations")


def _flow(row, P: float) -> float:
    """Eq. 7 for one layer (``row`` as in :func:`_newton_total_flow`) at the post-valve pressure P."""
    dp = P - row[0]
    if dp > 0.0:
        den = math.sqrt(row[1] + 4.0 * dp) + row[2]
        return row[3] * dp / den if den > 0.0 else 0.0
    return 0.0


def _bracket(b, Ps: float, c: float) -> float:
    """Right end of the bracket of Q, ``sqrt((Ps - P_lo) / c)`` with ``P_lo = min(Ps, min b)``; 0 if closed."""
    if math.isinf(c):
        return 0.0
    return math.sqrt(max(Ps - min(Ps, min(b)), 0.0) / c)


def solve_flows_scalar(C, k, b, Ps: float, c: float, Q_start: float | None = None) -> tuple[float, list[float]]:
    """Same algorithm as :func:`solve_flows` for one well, in plain Python floats.

    About 10x faster than the vectorised solver for a handful of layers. ``C``, ``k``, ``b`` are sequences of
    length N. ``Q_start`` (m^3/h, optional) starts Newton's method there instead of at the right end of the
    bracket (a nearby root saves iterations); the bracket and the convergence test are the same, so the result
    is the same root to rounding.

    Parameters
    ----------
    C : sequence of float
        Nozzle coefficients, (m^3/h)/sqrt(MPa), length N.
    k, b : sequence of float
        Layer resistance (MPa per m^3/h) and opening pressure (MPa), length N.
    Ps : float
        Pump outlet pressure at zero flow, MPa.
    c : float
        Wellhead resistance ``rho g a 1e-6 + 1 / C0^2``, MPa/(m^3/h)^2.
    Q_start : float, optional
        Newton's starting point, m^3/h.
    """
    n = len(C)
    if math.isinf(c):
        return min(b), [0.0] * n
    hi = _bracket(b, Ps, c)
    if hi <= 0.0:
        return Ps, [0.0] * n
    rows = []
    for j in range(n):
        Cj = C[j]
        ck = Cj * k[j]
        rows.append((b[j], ck * ck, ck, 2.0 * Cj, ck * Cj, Cj * Cj))
    start = Q_start if Q_start is not None and 0.0 < Q_start < hi else hi
    Q = _newton_total_flow(rows, Ps, c, start, hi)
    P = Ps - c * Q * Q
    return P, [_flow(row, P) for row in rows]


def solve_view_flows(C_views, k, b, Ps: float, c: float) -> list[float]:
    """Flow of every layer in its own view of the nozzles: ``q_j`` of the operating point with coefficients
    ``C_views[j]`` (N, N; the dynamic model's delayed views, :mod:`fmu_plant.dynamics`), m^3/h.

    One Newton solve of :func:`solve_flows_scalar` per distinct view (at rest every layer sees the same
    positions); each solve after the first starts at the previous view's root, which differs from its own only
    by the small differences between the views. The per-layer constants of all views are formed at once (the
    same floating-point operations as :func:`solve_flows_scalar`), and only layer j's flow is formed from view
    j's root. The result depends on the views alone (in order), not on any history.

    Parameters
    ----------
    C_views : sequence of sequence of float
        ``C_views[j]``: the N nozzle coefficients layer j sees, (m^3/h)/sqrt(MPa).
    k, b : sequence of float
        Layer resistance (MPa per m^3/h) and opening pressure (MPa), length N.
    Ps : float
        Pump outlet pressure at zero flow, MPa.
    c : float
        Wellhead resistance ``rho g a 1e-6 + 1 / C0^2``, MPa/(m^3/h)^2.
    """
    C = np.asarray(C_views, dtype=float)
    n = C.shape[0]
    if math.isinf(c):
        return [0.0] * n
    hi = _bracket(b, Ps, c)
    if hi <= 0.0:
        return [0.0] * n
    ck = C * np.asarray(k, dtype=float)
    cols = [col.tolist() for col in (ck * ck, ck, 2.0 * C, ck * C, C * C)]
    b = list(b)
    keys = C.tolist()
    q = [0.0] * n
    roots: dict[tuple[float, ...], float] = {}
    Q = hi
    for j in range(n):
        rows = list(zip(b, *(col[j] for col in cols), strict=True))
        key = tuple(keys[j])
        root = roots.get(key)
        if root is None:
            root = roots[key] = _newton_total_flow(rows, Ps, c, Q, hi)
            Q = root if 0.0 < root < hi else hi
        q[j] = _flow(rows[j], Ps - c * root * root)
    return q


@dataclass(frozen=True)
class OperatingPoint:
    """A steady operating point of the well (arrays broadcast over any batch axes)."""

    P: np.ndarray
    """Post-valve downhole pressure, MPa."""
    q: np.ndarray
    """Layer flows, m^3/h (last axis = layer)."""
    Q: np.ndarray
    """Whole-well flow (sum of the layer flows), m^3/h."""
    P0: np.ndarray
    """Pump outlet (wellhead) pressure, MPa."""
    H: np.ndarray
    """Pump head, m."""
    eta: np.ndarray
    """Pump efficiency, fraction."""
    p_layer: np.ndarray
    """Layer pressures (Eq. 1), MPa."""
    C: np.ndarray
    """Nozzle coefficients, (m^3/h)/sqrt(MPa)."""
    C0: np.ndarray
    """Ground valve coefficient, (m^3/h)/sqrt(MPa)."""
    beta: np.ndarray = field(repr=False)
    """Nozzle openings used, fraction."""
    beta0: np.ndarray = field(repr=False)
    """Ground valve opening used, fraction."""


def _wellhead_resistance(params: WellParams, C0):
    """``c = rho g a 1e-6 + 1/C0^2`` in MPa/(m^3/h)^2 (inf where the ground valve is closed)."""
    C0 = np.asarray(C0, dtype=float)
    a_P = params.rho_kg_m3 * params.g_m_s2 * params.pump_a_m_per_m3h2 * 1e-6
    with np.errstate(divide="ignore"):
        return a_P + np.where(C0 > 0, 1.0 / np.where(C0 > 0, C0, 1.0) ** 2, np.inf)


def _check_openings(name: str, x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite, got {x.tolist()}")
    if np.any(x < 0.0) or np.any(x > 1.0):
        raise ValueError(f"{name} must be in [0, 1], got {x.tolist()}")
    return x


def nozzle_coefficients(params: WellParams, beta) -> np.ndarray:
    """Nozzle coefficients of every layer for openings ``beta`` (shape (..., N)).

    Parameters
    ----------
    params : WellParams
        The well.
    beta : array_like, shape (..., N)
        Stem openings, fraction 0..1.
    """
    return nozzle_coefficient(
        beta,
        np.asarray(params.nozzle_bore_m),
        params.discharge_coeff,
        params.area_ratio_max,
        params.rangeability,
        params.rho_kg_m3,
    )


def operating_point(params: WellParams, beta=None, beta0=None) -> OperatingPoint:
    """Steady operating point of the well for nozzle openings ``beta`` and ground valve opening ``beta0``.

    Parameters
    ----------
    params : WellParams
        The well.
    beta : array_like, shape (..., N), optional
        Nozzle openings, fraction 0..1; default the well's initial openings.
    beta0 : float or array_like, shape (...), optional
        Ground valve opening, fraction 0..1; default the well's initial opening.
    """
    n = params.n_layers
    beta = _check_openings("beta", params.beta_init if beta is None else beta)
    if beta.shape[-1:] != (n,):
        raise ValueError(f"beta must have {n} values on its last axis (one per layer), got shape {beta.shape}")
    beta0 = _check_openings("beta0", params.beta0_init if beta0 is None else beta0)
    C = nozzle_coefficients(params, beta)
    C0 = ground_valve_coefficient(beta0, params.C0_max)
    shape = np.broadcast_shapes(C.shape[:-1], C0.shape)
    C = np.broadcast_to(C, (*shape, n))
    C0 = np.broadcast_to(C0, shape)
    c = _wellhead_resistance(params, C0)
    P, q = solve_flows(C, params.k_MPa_per_m3h, params.b_MPa, params.shutoff_pressure_MPa, c)
    return _assemble(params, P, q, C, C0, np.broadcast_to(beta, (*shape, n)), beta0)


def _assemble(params: WellParams, P, q, C, C0, beta, beta0) -> OperatingPoint:
    Q = q.sum(axis=-1)
    H = pump_head(Q, params.pump_H0_m, params.pump_a_m_per_m3h2)
    P0 = params.p_supply_MPa + params.rho_kg_m3 * params.g_m_s2 * H * 1e-6
    eta = pump_efficiency(Q, params.pump_Q_bep_m3h, params.pump_eta_max)
    p_layer = layer_pressure(q, params.k_MPa_per_m3h, params.b_MPa)
    return OperatingPoint(
        P=P,
        q=q,
        Q=Q,
        P0=P0,
        H=H,
        eta=eta,
        p_layer=p_layer,
        C=np.asarray(C),
        C0=np.asarray(C0),
        beta=np.asarray(beta),
        beta0=np.asarray(beta0),
    )


def flow_at_pressure(params: WellParams, P_MPa: float, beta0=None) -> float:
    """Whole-well flow at which the post-valve pressure equals ``P_MPa`` on the wellhead curve, m^3/h.

    From the pump curve and Eq. 6, ``P = Ps - c Q^2``: the downhole pressure stays below ``P_MPa`` exactly while
    the whole-well flow is above ``sqrt((Ps - P_MPa) / c)``, whatever the nozzle openings. This turns the
    safety pressure Pm into a (linear) lower limit on the sum of the layer flows, for the MPC.

    Parameters
    ----------
    params : WellParams
        The well.
    P_MPa : float
        The post-valve pressure, MPa.
    beta0 : float, optional
        Ground valve opening, fraction 0..1 (default: the well's).
    """
    beta0 = params.beta0_init if beta0 is None else beta0
    c = float(_wellhead_resistance(params, ground_valve_coefficient(beta0, params.C0_max)))
    if not math.isfinite(c):
        raise ValueError("flow_at_pressure: the ground valve is closed (no flow reaches the well)")
    return math.sqrt(max(params.shutoff_pressure_MPa - P_MPa, 0.0) / c)


def flow_sensitivity(params: WellParams, beta=None, beta0=None) -> np.ndarray:
    """Static gain matrix ``G[j, i] = d q_j / d beta_i`` at an operating point, (m^3/h) per unit opening.

    Implicit differentiation of the operating point: with ``s_j = dq_j/dP`` and ``r_i = dq_i/dC_i``,
    ``dP/dC_i = -2 c Q r_i / (1 + 2 c Q sum_j s_j)`` and ``dq_j/dC_i = s_j dP/dC_i + delta_ij r_i``; then
    ``dC_i / d beta_i`` from Eq. 9 and Eq. 11. This is the ``K_q = K_v * q_bar`` of Eq. 15d, worked out.

    Parameters
    ----------
    params : WellParams
        The well.
    beta : array_like, optional
        Nozzle openings, fraction 0..1 per layer (default: the well's initial openings).
    beta0 : float, optional
        Ground valve opening, fraction 0..1 (default: the well's).
    """
    op = operating_point(params, beta, beta0)
    if op.P.ndim:
        raise ValueError("flow_sensitivity takes a single operating point (no batch axes)")
    k = np.asarray(params.k_MPa_per_m3h)
    flowing = op.P > np.asarray(params.b_MPa)
    s = np.where(flowing, layer_flow_dP(op.q, op.C, k), 0.0)
    r = np.where(flowing, layer_flow_dC(op.q, op.C, k), 0.0)
    c = float(_wellhead_resistance(params, op.C0))
    if not math.isfinite(c):
        return np.zeros((params.n_layers, params.n_layers))
    Q = float(op.Q)
    dP_dC = -2.0 * c * Q * r / (1.0 + 2.0 * c * Q * s.sum())
    dq_dC = np.outer(s, dP_dC) + np.diag(r)
    dC_dbeta = nozzle_coefficient_dbeta(
        op.beta,
        np.asarray(params.nozzle_bore_m),
        params.discharge_coeff,
        params.area_ratio_max,
        params.rangeability,
        params.rho_kg_m3,
    )
    return dq_dC * dC_dbeta[None, :]


# ---------------------------------------------------------------------------------------------------
# Limits (Eq. 2, 3, 5, 8)
# ---------------------------------------------------------------------------------------------------
def fracturing_condition(P0_MPa, b_MPa) -> bool | np.ndarray:
    """Eq. 2: the whole well can be fractured (every layer opened) when ``P0 >= max_j b_j``.

    Parameters
    ----------
    P0_MPa : float or array_like
        Wellhead pressure, MPa.
    b_MPa : array_like
        Opening pressures of the layers, MPa (the largest one counts).
    """
    return np.asarray(P0_MPa) >= np.max(np.asarray(b_MPa))


def lower_flow_limit(C, k, b):
    """Eq. 5: lower limit of the whole-well flow, ``Q_0l = sum_i q_i(P = b_max)``, m^3/h.

    Below this flow the post-valve pressure is under the highest opening pressure (Eq. 4) and at least one
    layer takes no water. Eq. 5 is Eq. 7 evaluated at ``P = b_max`` and is implemented that way.

    Parameters
    ----------
    C : array_like
        Nozzle coefficients of the layers, (m^3/h)/sqrt(MPa).
    k, b : array_like
        Layer resistances (MPa per m^3/h) and opening pressures (MPa).
    """
    b = np.asarray(b, dtype=float)
    return layer_flow(np.max(b), C, k, b).sum(axis=-1)


@dataclass(frozen=True)
class FracturingRange:
    """Whole-well flow range during fracturing (Eq. 3), m^3/h."""

    Q_min: float
    """Flow with every nozzle fully open at ``P = b_max`` (every layer just opened)."""
    Q_max: float
    """Flow with every nozzle fully open at ``P = Pm`` (safety pressure reached); the range is open here."""
    Q_min_as_printed: float
    """Eq. 3's printed lower bound ``sum_i C0 sqrt(b_max - b_i)``."""
    Q_max_as_printed: float
    """Eq. 3's printed upper bound ``sum_i C0 sqrt(Pm - b_i)``."""


def fracturing_flow_range(params: WellParams, beta0=None) -> FracturingRange:
    """Eq. 3: range of the whole-well flow ``Q_f`` during fracturing (all nozzles fully open).

    As printed, Eq. 3 sends each layer's flow through the ground-valve coefficient ``C0`` with the layer's
    own resistance and nozzle left out (``sum_i C0 sqrt(P - b_i)``). Physically the flow into layer i at a
    post-valve pressure P is Eq. 7 with the fully open nozzle, so the range is
    ``sum_i q_i(b_max) <= Q_f < sum_i q_i(Pm)``: that is what ``Q_min``/``Q_max`` hold; the printed values
    are kept alongside for comparison.

    Parameters
    ----------
    params : WellParams
        The well.
    beta0 : float, optional
        Ground valve opening, fraction 0..1 (default: the well's).
    """
    beta0 = params.beta0_init if beta0 is None else beta0
    C_full = nozzle_coefficients(params, np.ones(params.n_layers))
    k, b = np.asarray(params.k_MPa_per_m3h), np.asarray(params.b_MPa)
    C0 = float(ground_valve_coefficient(beta0, params.C0_max))
    b_max = float(b.max())
    return FracturingRange(
        Q_min=float(layer_flow(b_max, C_full, k, b).sum()),
        Q_max=float(layer_flow(params.Pm_MPa, C_full, k, b).sum()),
        Q_min_as_printed=float(np.sum(C0 * np.sqrt(b_max - b))),
        Q_max_as_printed=float(np.sum(C0 * np.sqrt(params.Pm_MPa - b))),
    )


@dataclass(frozen=True)
class ConstraintReport:
    """Result of the Eq. 8 constraint check at one operating point."""

    ok: bool
    """True when no limit is violated."""
    violations: tuple[str, ...]
    """One sentence per violated limit, naming it."""
    Q_0l: float
    """Lower whole-well flow limit (Eq. 5), m^3/h."""
    Q_max: float
    """Whole-well flow at which the post-valve pressure reaches the safety pressure Pm, m^3/h."""
    q_max: tuple[float, ...]
    """Per-layer flow at which the layer pressure would reach Pm, ``(Pm - b_j) / k_j``, m^3/h."""


def check_constraints(params: WellParams, op: OperatingPoint) -> ConstraintReport:
    """Eq. 8: check an operating point against the opening and pressure limits and say which is violated.

    The conditions, in their physically consistent form:

    1. every layer injects (Eq. 4): ``P > b_max``, i.e. ``Q > Q_0l`` of Eq. 5 at the current openings;
    2. safety (Eq. 8, upper bound): ``P < Pm``, i.e. ``Q < Q_max = sum_j q_j(Pm)`` at the current openings.
       Eq. 8 prints this bound as ``2 C0 sqrt(Pm - b_min)``, a wellhead-valve flow with an unexplained factor
       2 that does not depend on the nozzles; it is not used;
    3. per layer: the layer pressure ``p_j = k_j q_j + b_j`` stays below Pm. (Eq. 8 prints
       ``q_j < C0 sqrt(Pm - b_j)``, the ground-valve flow at the layer's pressure margin.)
    4. the pump can open every layer (Eq. 2): ``P0 >= b_max``.

    Parameters
    ----------
    params : WellParams
        The well.
    op : OperatingPoint
        The operating point (:func:`operating_point`).
    """
    if np.ndim(op.P):
        raise ValueError("check_constraints takes a single operating point (no batch axes)")
    k, b = np.asarray(params.k_MPa_per_m3h), np.asarray(params.b_MPa)
    b_max = float(b.max())
    j_max = int(np.argmax(b))
    Pm = params.Pm_MPa
    Q = float(op.Q)
    Q_0l = float(lower_flow_limit(op.C, k, b))
    Q_max = float(layer_flow(Pm, op.C, k, b).sum())
    q_max = tuple(float(x) for x in (Pm - b) / k)
    v: list[str] = []
    if not float(op.P) > b_max:
        v.append(
            f"all-layers-open (Eq. 4/5): P = {float(op.P):.4g} MPa is not above the highest opening pressure "
            f"b = {b_max:.4g} MPa of layer {j_max + 1}; Q = {Q:.4g} m^3/h is not above Q_0l = {Q_0l:.4g} m^3/h"
        )
    if not float(op.P) < Pm:
        v.append(
            f"safety-pressure (Eq. 8): P = {float(op.P):.4g} MPa is not below Pm = {Pm:.4g} MPa; "
            f"Q = {Q:.4g} m^3/h is not below Q_max = {Q_max:.4g} m^3/h"
        )
    for j in range(params.n_layers):
        if not float(op.p_layer[j]) < Pm:
            v.append(
                f"layer-pressure (Eq. 8): layer {j + 1} pressure {float(op.p_layer[j]):.4g} MPa is not below "
                f"Pm = {Pm:.4g} MPa (q = {float(op.q[j]):.4g} m^3/h, limit {q_max[j]:.4g} m^3/h)"
            )
    if not bool(fracturing_condition(op.P0, b)):
        v.append(
            f"fracturing (Eq. 2): pump pressure P0 = {float(op.P0):.4g} MPa is below the highest opening "
            f"pressure {b_max:.4g} MPa"
        )
    return ConstraintReport(ok=not v, violations=tuple(v), Q_0l=Q_0l, Q_max=Q_max, q_max=q_max)


# ---------------------------------------------------------------------------------------------------
# Curves (Fig. 4) and wave-code limit amplitude (Fig. 5)
# ---------------------------------------------------------------------------------------------------
def pressure_flow_curves(params: WellParams, P_grid, beta=None, beta0=None) -> dict[str, np.ndarray]:
    """Pressure-flow curves of Fig. 4 at fixed openings.

    Returns a dict with ``P`` (the grid, MPa), ``q`` (shape (len(P), N): Eq. 7 per layer), ``Q`` (their sum:
    the whole-well demand curve) and ``Q_supply`` (what the pump and ground valve deliver at that post-valve
    pressure, ``sqrt((Ps - P)/c)``, zero above Ps). The operating point is where ``Q == Q_supply``.

    Parameters
    ----------
    params : WellParams
        The well.
    P_grid : array_like
        Post-valve pressures, MPa.
    beta : array_like, optional
        Nozzle openings, fraction 0..1 per layer (default: the well's initial openings).
    beta0 : float, optional
        Ground valve opening, fraction 0..1 (default: the well's).
    """
    P = np.asarray(P_grid, dtype=float)
    beta = _check_openings("beta", params.beta_init if beta is None else beta)
    beta0 = float(_check_openings("beta0", params.beta0_init if beta0 is None else beta0))
    C = nozzle_coefficients(params, beta)
    q = layer_flow(P[:, None], C, np.asarray(params.k_MPa_per_m3h), np.asarray(params.b_MPa))
    c = float(_wellhead_resistance(params, ground_valve_coefficient(beta0, params.C0_max)))
    Q_supply = np.sqrt(np.maximum(params.shutoff_pressure_MPa - P, 0.0) / c) if math.isfinite(c) else 0 * P
    return {"P": P, "q": q, "Q": q.sum(axis=1), "Q_supply": Q_supply}


@dataclass(frozen=True)
class AmplitudeResult:
    """Steady-state wave-code amplitude for a nozzle swinging between two openings (Fig. 5)."""

    layer: int
    """Layer whose nozzle swings (1-based)."""
    beta_low: float
    """The nozzle's low opening, fraction 0..1."""
    beta_high: float
    """The nozzle's high opening, fraction 0..1."""
    low: OperatingPoint
    """Operating point with the nozzle at ``beta_low``."""
    high: OperatingPoint
    """Operating point with the nozzle at ``beta_high``."""

    @property
    def dP(self) -> float:
        """Post-valve pressure amplitude (high minus low opening), MPa (negative: opening lowers P)."""
        return float(self.high.P - self.low.P)

    @property
    def dP0(self) -> float:
        """Wellhead (pump outlet) pressure amplitude, MPa."""
        return float(self.high.P0 - self.low.P0)

    @property
    def dQ(self) -> float:
        """Whole-well flow amplitude, m^3/h."""
        return float(self.high.Q - self.low.Q)

    @property
    def dq(self) -> np.ndarray:
        """Per-layer flow amplitudes, m^3/h."""
        return np.asarray(self.high.q - self.low.q)


def wave_code_amplitude(
    params: WellParams, layer: int, beta_low: float, beta_high: float, beta=None, beta0=None
) -> AmplitudeResult:
    """Wave-code limit amplitude (Fig. 5): the steady-state swing of pressure and flows when the nozzle of
    ``layer`` (1-based) moves between ``beta_low`` and ``beta_high`` with every other opening held.

    This is the largest amplitude a code can reach; the dynamic response only approaches it.

    Parameters
    ----------
    params : WellParams
        The well.
    layer : int
        The swinging nozzle's layer, 1-based.
    beta_low, beta_high : float
        Its two openings, fraction 0..1.
    beta : array_like, optional
        Every nozzle's opening, fraction 0..1 per layer, ``layer``'s replaced by the two (default: the well's
        initial openings).
    beta0 : float, optional
        Ground valve opening, fraction 0..1 (default: the well's).
    """
    n = params.n_layers
    if not (isinstance(layer, int | np.integer) and 1 <= layer <= n):
        raise ValueError(f"layer must be an integer in 1..{n}, got {layer!r}")
    base = _check_openings("beta", params.beta_init if beta is None else beta).copy()
    _check_openings("beta_low/beta_high", [beta_low, beta_high])
    lo, hi = base.copy(), base.copy()
    lo[layer - 1], hi[layer - 1] = beta_low, beta_high
    return AmplitudeResult(
        layer=int(layer),
        beta_low=float(beta_low),
        beta_high=float(beta_high),
        low=operating_point(params, lo, beta0),
        high=operating_point(params, hi, beta0),
    )
