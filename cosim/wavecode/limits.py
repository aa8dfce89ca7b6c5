"""Steady-state limits of a wave code at its operating point (the paper's Sec. 2.1, Fig. 5).

A code can only swing as far as the hydraulics let it. Fig. 5 gives the *limit amplitude*: the steady-state
swing of the layer flow, the whole-well flow and the pressures when one nozzle moves between two openings
with every other opening held (:func:`fmu_plant.hydraulics.wave_code_amplitude`). Here the two openings are
the nozzle's whole stroke (0 to 1) and the other openings those that give the set-points under the code (the
operating point), so the limit amplitude is the largest swing that layer's flow can make there.

In closed loop the other layers' controllers hold their flows while one layer codes, so a level is reachable
when the openings that give *all* set-points with the coding layers at that level lie inside [0, 1]
(:func:`steady_openings`, the inverse of the steady state: the flows fix Q, the pump curve P0, Eq. 6 the
post-valve pressure P, and Eq. 1 with the nozzle law each nozzle's coefficient C, from which the opening
follows in closed form). A download swings the ground valve: its limit is the smallest ground-valve opening
at which the set-points are still reachable (:func:`ground_valve_limit`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fmu_plant import hydraulics as hy
from fmu_plant.params import WellParams

__all__ = ["LimitAmplitude", "SteadyState", "ground_valve_limit", "layer_limit_amplitude", "steady_openings"]


@dataclass(frozen=True)
class SteadyState:
    """The steady state that gives prescribed layer flows (openings may fall outside [0, 1])."""

    q: np.ndarray
    """Layer flows asked for, m^3/h."""
    beta: np.ndarray
    """Nozzle openings that give them (> 1: more than fully open; < 0: below the minimum opening; inf: the
    post-valve pressure does not reach the layer pressure)."""
    Q: float
    """Whole-well flow, m^3/h."""
    P0: float
    """Wellhead pressure, MPa."""
    P: float
    """Post-valve pressure, MPa."""

    @property
    def reachable(self) -> bool:
        return bool(np.all((self.beta >= 0.0) & (self.beta <= 1.0)))

    def worst(self) -> tuple[int, float]:
        """``(layer, opening)`` (1-based) of the opening farthest outside [0, 1] (or the largest one)."""
        out = np.where(self.beta > 1.0, self.beta - 1.0, np.where(self.beta < 0.0, -self.beta, 0.0))
        j = int(np.argmax(out)) if np.any(out > 0) else int(np.argmax(self.beta))
        return j + 1, float(self.beta[j])


def steady_openings(params: WellParams, q, beta0: float) -> SteadyState:
    """The nozzle openings at which the well delivers the layer flows ``q`` (m^3/h) at ground valve ``beta0``.

    ``Q = sum q``; ``P0 = p_supply + rho g (H0 - a Q^2)`` (pump curve); ``P = P0 - Q^2 / C0^2`` (Eq. 6);
    each layer needs ``C = q / sqrt(P - k q - b)`` (Eq. 1 and the nozzle law ``q = C sqrt(P - p_layer)``,
    whose positive root is Eq. 7), and the opening of that coefficient is the inverse of Eq. 9 with the
    equal-percentage area ratio: ``x = C / scale``, ``r = x / sqrt(1 + x^2)``, ``beta = 1 + ln(r / r_max) / ln R``.

    Parameters
    ----------
    params : WellParams
        The plant.
    q : array_like
        Layer flows (the set-points), m^3/h.
    beta0 : float
        Ground valve opening, fraction 0..1.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (params.n_layers,) or not np.all(np.isfinite(q)) or np.any(q <= 0):
        raise ValueError(f"q must be {params.n_layers} finite flows > 0 m^3/h, got {q.tolist()}")
    if not (math.isfinite(beta0) and 0.0 < beta0 <= 1.0):
        raise ValueError(f"beta0 must be in (0, 1], got {beta0!r}")
    Q = float(q.sum())
    H = float(hy.pump_head(Q, params.pump_H0_m, params.pump_a_m_per_m3h2))
    P0 = params.p_supply_MPa + params.rho_kg_m3 * params.g_m_s2 * H * 1e-6
    C0 = float(hy.ground_valve_coefficient(beta0, params.C0_max))
    P = P0 - Q * Q / (C0 * C0)  # Eq. 6
    dp = P - hy.layer_pressure(q, params.k_MPa_per_m3h, params.b_MPa)  # Eq. 1: drop across each nozzle
    scale = hy._nozzle_scale(np.asarray(params.nozzle_bore_m), params.discharge_coeff, params.rho_kg_m3)
    beta = np.full(q.shape, math.inf)
    ok = dp > 0
    x = q[ok] / np.sqrt(dp[ok]) / scale[ok]  # C / scale = r / sqrt(1 - r^2)
    r = x / np.sqrt(1.0 + x * x)
    beta[ok] = 1.0 + np.log(r / params.area_ratio_max) / math.log(params.rangeability)
    return SteadyState(q=q, beta=beta, Q=Q, P0=float(P0), P=float(P))


@dataclass(frozen=True)
class LimitAmplitude:
    """The Fig. 5 limit amplitude of a layer at an operating point (the nozzle's whole stroke)."""

    layer: int
    """The layer, 1-based."""
    dq: float
    """Swing of the layer's own flow, m^3/h (the limit a code on that layer is checked against)."""
    dQ: float
    """Swing of the whole-well flow, m^3/h."""
    dP0: float
    """Swing of the wellhead pressure, MPa."""
    dP: float
    """Swing of the post-valve pressure, MPa."""
    q_min: float
    """The layer's flow at its minimum opening (others held), m^3/h."""
    q_max: float
    """The layer's flow fully open (others held), m^3/h."""


def layer_limit_amplitude(params: WellParams, q, beta0: float, layer: int) -> LimitAmplitude | None:
    """The Fig. 5 limit amplitude of ``layer`` (1-based) at the operating point of the set-points ``q`` (None
    if the set-points themselves cannot be reached there).

    Parameters
    ----------
    params : WellParams
        The plant.
    q : array_like
        Layer flows (the set-points), m^3/h.
    beta0 : float
        Ground valve opening, fraction 0..1.
    layer : int
        The coding layer, 1-based.
    """
    st = steady_openings(params, q, beta0)
    if not st.reachable:
        return None
    amp = hy.wave_code_amplitude(params, layer, 0.0, 1.0, st.beta, beta0)
    j = layer - 1
    return LimitAmplitude(
        layer=layer,
        dq=abs(float(amp.dq[j])),
        dQ=abs(amp.dQ),
        dP0=abs(amp.dP0),
        dP=abs(amp.dP),
        q_min=float(amp.low.q[j]),
        q_max=float(amp.high.q[j]),
    )


def ground_valve_limit(params: WellParams, q, beta0_high: float, tol: float = 1e-6) -> float:
    """The smallest ground-valve opening (in ``(0, beta0_high]``) at which the set-points ``q`` are still
    reachable, by bisection (nozzles open further as the valve closes); ``beta0_high`` itself if they are not
    reachable there, 0 if they stay reachable down to ``tol``.

    Parameters
    ----------
    params : WellParams
        The plant.
    q : array_like
        Layer flows (the set-points), m^3/h.
    beta0_high : float
        The ground valve's opening from which the search goes down, fraction 0..1.
    tol : float
        Bisection tolerance on the opening.
    """
    if not steady_openings(params, q, beta0_high).reachable:
        return float(beta0_high)
    lo, hi = 0.0, float(beta0_high)
    if steady_openings(params, q, max(tol, 1e-9)).reachable:
        return 0.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if mid > 0 and steady_openings(params, q, mid).reachable:
            hi = mid
        else:
            lo = mid
    return hi
