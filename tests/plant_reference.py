"""Reference propagation of the delayed well model: the plain micro-step recursion (used only by tests).

This is the integration the plant used before a communication step became one transition: the state advances
micro-step by micro-step with the exact zero-order-hold transition ``expm([[A, B], [0, 0]] h)``, and a delayed
switch inside micro-step K is added there by superposition of its step response ``expm(... (1 - theta) h)``.
The matrix exponentials come from each nozzle's eigendecomposition, ``V diag(exp(lambda s)) V^-1`` (a method
independent of the model's Taylor polynomial), checked once against scipy's expm. The outputs solve the steady hydraulics with the vectorised
:func:`fmu_plant.hydraulics.solve_flows` (a second implementation of the Newton solve the model uses) for
every layer's view of the nozzles. Nothing here is shared with :class:`fmu_plant.dynamics.WellDynamics` but
the parameters and the elementary laws of :mod:`fmu_plant.hydraulics` (Eq. 1, 6, 7, 9).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from fmu_plant.hydraulics import layer_pressure, nozzle_coefficients, pump_efficiency, pump_head, solve_flows
from fmu_plant.params import WellParams

_SNAP = 1e-9


def _grid_position(rel: float) -> tuple[int, float]:
    r = round(rel)
    if abs(rel - r) <= _SNAP * max(1.0, abs(rel) * 1e-6):
        return int(r), 0.0
    n = math.floor(rel)
    return int(n), rel - n


class MicroStepReference:
    """The well stepped micro-step by micro-step; ``step(t, dt, beta, beta0)`` returns the outputs."""

    def __init__(self, params: WellParams, micro_step_s: float) -> None:
        self.params = params
        self.h = float(micro_step_s)
        n = params.n_layers
        A = np.zeros((n, 4, 4))
        for i in range(n):  # Eq. 10 (stem, unit static gain) and the wave lag of Eq. 13
            m, mu, eps = params.act_m_s2[i], params.act_mu_s[i], params.act_eps[i]
            A[i, 0, 1] = 1.0
            A[i, 1, 0], A[i, 1, 1], A[i, 1, 3] = -eps / m, -mu / m, eps / m
            if params.tau_w_s > 0:
                A[i, 2, 0], A[i, 2, 2] = 1.0 / params.tau_w_s, -1.0 / params.tau_w_s
            else:
                A[i, 2, 2] = -1.0
        self.A = A
        self._eig = []
        for a in A:  # eigendecomposition per nozzle, validated against scipy's Pade approximant
            w, V = np.linalg.eig(a)
            if np.linalg.cond(V) > 1e3:
                raise ValueError(f"reference: eigenvectors too ill-conditioned ({np.linalg.cond(V):.3g})")
            Vi = np.linalg.inv(V)
            err = np.max(np.abs(((V * np.exp(w * self.h)) @ Vi).real - expm(a * self.h)))
            if err > 1e-13:
                raise ValueError(f"reference: eigendecomposition off scipy's expm by {err:.3g}")
            self._eig.append((w, V, Vi))
        idx = np.arange(n)
        dist = np.abs(idx[:, None] - idx[None, :])
        self.delay = np.asarray(params.tau_c_s)[:, None] + dist * params.tau_e_s  # Eq. 14 plus the dead time
        self.out_idx = np.where((dist == 0) | (params.tau_w_s <= 0), 0, 2)
        self._cache: dict[float, np.ndarray] = {}
        b0 = np.asarray(params.beta_init, dtype=float)
        self.x = np.zeros((n, n, 3))
        self.x[:, :, 0] = b0[:, None]
        self.x[:, :, 2] = b0[:, None]
        self.U = np.repeat(b0[:, None], n, axis=1)
        self.events: list[list[list[tuple[int, float, float]]]] = [[[] for _ in range(n)] for _ in range(n)]
        self.cmd = b0.copy()
        self.beta0 = float(params.beta0_init)
        self.n = 0
        self.t_now = 0.0

    def _E(self, frac: float) -> np.ndarray:
        E = self._cache.get(frac)
        if E is None:
            s = frac * self.h
            E = self._cache[frac] = np.array([((V * np.exp(w * s)) @ Vi).real for w, V, Vi in self._eig])
        return E

    def _micro_step(self, frac: float, commit: bool) -> np.ndarray:
        E = self._E(frac)
        x = np.einsum("iab,ijb->ija", E[:, :3, :3], self.x) + self.U[:, :, None] * E[:, None, :3, 3]
        U = self.U if commit else self.U.copy()
        n_layers = self.params.n_layers
        for i in range(n_layers):
            for j in range(n_layers):
                evs = self.events[i][j]
                used = 0
                for K, theta, v in evs:
                    if K > self.n or theta >= frac:
                        break
                    x[i, j] += self._E(frac - theta)[i, :3, 3] * (v - U[i, j])
                    U[i, j] = v
                    used += 1
                if commit:
                    del evs[:used]
        if commit:
            self.x = x
            self.n += 1
        return x

    def set_parameters(self, **changes) -> None:
        self.params = self.params.replace(**changes)

    def step(self, t: float, dt: float, beta, beta0: float) -> dict[str, np.ndarray | float]:
        beta = np.asarray(beta, dtype=float)
        changed = np.nonzero(beta != self.cmd)[0]
        if changed.size:
            m, theta_c = _grid_position(t / self.h)
            for i in changed:
                for j in range(self.params.n_layers):
                    self.events[i][j].append((*_grid_position(m + theta_c + self.delay[i, j] / self.h), float(beta[i])))
            self.cmd = beta.copy()
        self.beta0 = float(beta0)
        n_end, frac_end = _grid_position((t + dt) / self.h)
        while self.n < n_end:
            self._micro_step(1.0, commit=True)
        x = self.x if frac_end == 0.0 else self._micro_step(frac_end, commit=False)
        self.t_now = t + dt
        return self.evaluate(x)

    def evaluate(self, x: np.ndarray) -> dict[str, np.ndarray | float]:
        p = self.params
        n = p.n_layers
        view = np.array([[min(max(x[i, j, self.out_idx[i, j]], 0.0), 1.0) for i in range(n)] for j in range(n)])
        beta_act = np.clip(np.array([x[i, i, 0] for i in range(n)]), 0.0, 1.0)
        C0 = self.beta0 * p.C0_max
        c = p.rho_kg_m3 * p.g_m_s2 * p.pump_a_m_per_m3h2 * 1e-6 + (1.0 / C0**2 if C0 > 0 else math.inf)
        # every layer's view solved on its own (Eq. 6-7): the flow of layer j from its view j
        _, q_views = solve_flows(nozzle_coefficients(p, view), p.k_MPa_per_m3h, p.b_MPa, p.shutoff_pressure_MPa, c)
        q = np.array([q_views[j, j] for j in range(n)])
        Q = float(q.sum())
        H = float(pump_head(Q, p.pump_H0_m, p.pump_a_m_per_m3h2))
        P0 = p.p_supply_MPa + p.rho_kg_m3 * p.g_m_s2 * H * 1e-6
        P = P0 - Q * Q / C0**2 if C0 > 0 else float(min(p.b_MPa))  # Eq. 6
        return {
            "q": q,
            "Q": Q,
            "P": P,
            "P0": P0,
            "H": H,
            "eta": float(pump_efficiency(Q, p.pump_Q_bep_m3h, p.pump_eta_max)),
            "C": nozzle_coefficients(p, beta_act),
            "C0": C0,
            "p_layer": layer_pressure(q, np.asarray(p.k_MPa_per_m3h), np.asarray(p.b_MPa)),
            "beta_act": beta_act,
        }
