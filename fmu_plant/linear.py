"""Linear model of the well around an operating point, for control design.

The small-signal model of :class:`fmu_plant.dynamics.WellDynamics` from the nozzle openings ``beta`` to the
layer flows ``q``: for every channel (nozzle i -> layer j)

    dq_j(s) = G[j, i] * A_i(s) * L_ij(s) * exp(-D_ij s) * dbeta_i(s)

with ``G = dq/dbeta`` the static gain of the hydraulics (:func:`fmu_plant.hydraulics.flow_sensitivity`,
the ``K_q`` of Eq. 15d), ``A_i = eps / (m s^2 + mu s + eps)`` the actuator (Eq. 10), ``L_ij = 1/(tau_w s + 1)``
the wave lag for ``i != j`` (Eq. 13) and ``D_ij = tau_c + |i - j| tau_e`` the dead time (Eq. 14).

It is discretised exactly at the sampling period ``te`` with a zero-order hold; a dead time
``D = d te + theta`` (``0 <= theta < te``) becomes a shift register of the input (the extra states) and a split
input matrix, ``x[k+1] = Phi x[k] + Gamma0 u[k-d] + Gamma1 u[k-d-1]`` (Franklin, Powell & Workman, *Digital
Control of Dynamic Systems*, Sec. 4.3.4). Sampling convention: ``y[k] = q(k te)`` is measured before
``u[k]`` is applied over ``[k te, (k+1) te)``, as the co-simulation master does.

The model holds plain matrices; python-control (slow to import) is imported only when its state space
:attr:`LinearModel.ss` is asked for, never to build or run a controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from ._blas import single_blas_thread
from .hydraulics import flow_sensitivity, operating_point
from .params import WellParams

if TYPE_CHECKING:  # python-control only for the ``ss`` view of the model
    import control

__all__ = ["LinearModel", "linearize"]


@dataclass(frozen=True)
class LinearModel:
    """Discrete-time linear model ``dbeta -> dq`` of the well at one operating point."""

    te: float
    """Sampling period, s."""
    beta_bar: np.ndarray
    """Openings of the operating point, fraction."""
    q_bar: np.ndarray
    """Layer flows at the operating point, m^3/h."""
    gain: np.ndarray
    """Static gain ``G[j, i] = dq_j / dbeta_i``, (m^3/h) per unit opening."""
    A: np.ndarray
    """State matrix, ``x[k+1] = A x[k] + B du[k]`` (the design-model protocol of
    :class:`controllers.model.DesignModel`); delays are states."""
    B: np.ndarray
    """Input matrix."""
    C: np.ndarray
    """Output matrix, ``dq[k] = C x[k]`` (the model is strictly proper: no direct feed-through)."""

    @property
    def n_layers(self) -> int:
        return int(self.beta_bar.size)

    @property
    def D(self) -> np.ndarray:
        """Feed-through matrix: zero (``y[k]`` is measured before ``u[k]`` is applied)."""
        return np.zeros((self.C.shape[0], self.B.shape[1]))

    @cached_property
    def ss(self) -> control.StateSpace:
        """The model as a discrete-time python-control state space (``dt = te``), built on first use."""
        import control

        n = self.n_layers
        return control.ss(self.A, self.B, self.C, np.zeros((n, n)), self.te)

    def step_coefficients(self, horizon: int) -> np.ndarray:
        """Step-response coefficients ``a[i, j, n - 1] = a_ij(n)`` of Eq. 16a, ``n = 1..horizon``.

        ``a_ij(n)`` is the change of output i (m^3/h) ``n`` samples after a unit step of input j. The same
        computation as :func:`controllers.model.step_response` (a test keeps the two bit-identical).
        """
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
        cached = self.__dict__.get("_step_cache")
        if cached is not None and cached.shape[2] >= horizon:
            return cached[:, :, :horizon].copy()
        A, B, C = self.A, self.B, self.C
        n_u = B.shape[1]
        out = np.empty((C.shape[0], n_u, horizon))
        x = np.zeros((A.shape[0], n_u))
        for k in range(horizon):
            x = A @ x + B  # unit step on every input, one column each
            out[:, :, k] = C @ x
        object.__setattr__(self, "_step_cache", out)  # the model is immutable: keep the longest response
        return out.copy()

    def impulse_coefficients(self, horizon: int) -> np.ndarray:
        """Markov parameters: ``h[i, j, n - 1]`` = output i, n samples after a unit pulse of input j."""
        a = self.step_coefficients(horizon)
        return np.diff(np.concatenate([np.zeros((*a.shape[:2], 1)), a], axis=2), axis=2)


def _channel(A: np.ndarray, B: np.ndarray, te: float, theta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH of ``x' = A x + B u(t - theta)`` (0 <= theta < te): Phi, Gamma0 (u[k]), Gamma1 (u[k-1])."""
    from scipy.linalg import expm  # here, not at import: a run whose design model is cached never needs it

    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = B

    def zoh(t: float) -> tuple[np.ndarray, np.ndarray]:
        E = expm(M * t)
        return E[:n, :n], E[:n, n]

    Phi, _ = zoh(te)
    if theta <= 0.0:
        return Phi, zoh(te)[1], np.zeros(n)
    Phi_r, Gam0 = zoh(te - theta)
    _, Gam_theta = zoh(theta)
    return Phi, Gam0, Phi_r @ Gam_theta


def linearize(params: WellParams, beta=None, beta0=None, te: float = 1.0) -> LinearModel:
    """Linear discrete-time model of the well around the operating point at openings ``beta``.

    Parameters
    ----------
    params : WellParams
        The well.
    beta : array_like, optional
        Nozzle openings of the operating point (default: the well's initial openings).
    beta0 : float, optional
        Ground valve opening (default: the well's initial opening).
    te : float
        Sampling period, s.

    Notes
    -----
    The matrix exponentials of the channels (4 x 4 at most) run with one BLAS thread
    (:func:`fmu_plant._blas.single_blas_thread`): the numbers are the same, without the thread wake-ups that
    made each one cost milliseconds.
    """
    import scipy.linalg  # noqa: F401 - loaded before the limit is set, so that the limit covers its BLAS library too

    with single_blas_thread():
        return _linearize(params, beta, beta0, te)


def _linearize(params: WellParams, beta, beta0, te: float) -> LinearModel:
    """:func:`linearize` with the BLAS threads as they are."""
    te = float(te)
    if not (math.isfinite(te) and te > 0):
        raise ValueError(f"te must be a finite number > 0 s, got {te!r}")
    op = operating_point(params, beta, beta0)
    G = flow_sensitivity(params, op.beta, op.beta0)
    n = params.n_layers
    tau_w = params.tau_w_s
    # shared shift registers: register i holds u_i[k-1], ..., u_i[k-L_i]
    delays = [[params.tau_c_s[i] + abs(i - j) * params.tau_e_s for j in range(n)] for i in range(n)]
    split = [[_divmod_delay(delays[i][j], te) for j in range(n)] for i in range(n)]
    L = [max(d + (1 if th > 0 else 0) for d, th in split[i]) for i in range(n)]
    blocks = []  # (i, j, Phi, Gam0, Gam1, c)
    for i in range(n):
        m, mu, eps = params.act_m_s2[i], params.act_mu_s[i], params.act_eps[i]
        for j in range(n):
            if i == j or tau_w <= 0:
                A = np.array([[0.0, 1.0], [-eps / m, -mu / m]])
                B = np.array([0.0, eps / m])
                c = np.array([1.0, 0.0])
            else:
                A = np.array([[0.0, 1.0, 0.0], [-eps / m, -mu / m, 0.0], [1.0 / tau_w, 0.0, -1.0 / tau_w]])
                B = np.array([0.0, eps / m, 0.0])
                c = np.array([0.0, 0.0, 1.0])
            Phi, G0, G1 = _channel(A, B, te, split[i][j][1])
            blocks.append((i, j, Phi, G0, G1, c))
    nx = sum(b[2].shape[0] for b in blocks) + sum(L)
    Ad = np.zeros((nx, nx))
    Bd = np.zeros((nx, n))
    Cd = np.zeros((n, nx))
    reg_start = []
    pos = sum(b[2].shape[0] for b in blocks)
    for i in range(n):
        reg_start.append(pos)
        for r in range(L[i]):
            if r == 0:
                Bd[pos, i] = 1.0  # z_i[0] <- u_i[k]
            else:
                Ad[pos + r, pos + r - 1] = 1.0  # z_i[r] <- z_i[r-1]
        pos += L[i]

    def add_input(rows: slice, i: int, lag: int, vec: np.ndarray) -> None:
        """Add ``vec * u_i[k - lag]`` to the update of ``rows``."""
        if lag == 0:
            Bd[rows, i] += vec
        else:
            Ad[rows, reg_start[i] + lag - 1] += vec

    pos = 0
    for i, j, Phi, G0, G1, c in blocks:
        k = Phi.shape[0]
        rows = slice(pos, pos + k)
        Ad[rows, rows] = Phi
        d, th = split[i][j]
        add_input(rows, i, d, G0)
        if th > 0:
            add_input(rows, i, d + 1, G1)
        Cd[j, rows] = G[j, i] * c
        pos += k
    return LinearModel(
        te=te, beta_bar=np.asarray(op.beta, dtype=float), q_bar=np.asarray(op.q, dtype=float), gain=G, A=Ad, B=Bd, C=Cd
    )


def _divmod_delay(D: float, te: float) -> tuple[int, float]:
    """Split a dead time into whole samples and a remainder: ``D = d te + theta``, ``0 <= theta < te``."""
    r = D / te
    d = round(r)
    if abs(r - d) <= 1e-9:
        return int(d), 0.0
    d = math.floor(r)
    return int(d), D - d * te
