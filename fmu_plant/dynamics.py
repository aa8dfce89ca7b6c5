"""Delayed dynamic model of the layered injection well (paper Sec. 2.2, Eq. 10-15).

Structure (how the paper's Eq. 10-15 are read)
----------------------------------------------
* **Actuator, Eq. 10.** Each nozzle stem is a second-order system driven by the command with the valve dead
  time ``tau_c``: ``m x'' + mu x' + eps x = eps * beta_cmd(t - tau_c)``. The paper puts the valve gain
  ``K_v F_m`` on the right-hand side of Eq. 10/12 and multiplies by the operating-point flow; here the
  actuator is normalised to unit static gain and the flow gain comes from the nonlinear hydraulics of
  :mod:`fmu_plant.hydraulics`, whose linearisation is exactly the ``K_q = K_v * q_bar`` of Eq. 15d. That is
  what makes the dynamic model agree with the steady state by construction.
* **Self effect, Eq. 12.** Layer i's flow follows its own stem position through the quasi-static hydraulics
  (the paper: 'each dynamic process cycle is extremely short, so the pressure and flow value changes can be
  regarded as steady-state processes').
* **Cross effect, Eq. 13-14.** A move of nozzle i reaches layer j only through the pressure wave, after the
  path delay ``tau_l = |i - j| h_d / v`` (Eq. 14) and with the first-order wave lag of Eq. 13's factor
  ``(l_e d/dt + v)``, time constant ``l_e / v``. Eq. 13 multiplies this lag onto the actuator's second-order
  operator; here it acts on the stem position that layer j 'sees' (lagging the position instead of the flow
  is the same to first order and keeps every state linear). So each layer j has its own view of all nozzle
  positions: its own nozzle directly, nozzle i delayed by ``tau_c + |i - j| tau_e`` and lagged.
* **Eq. 15** (the state-space form with combinatorial coefficients ``g_j``) is printed garbled (the matrix
  sizes do not match ``n = N (N - 1) / 2``); it is not transcribed. Its content - per-channel actuator
  dynamics, path delays, and the output matrix ``K_q`` - is what this module and :mod:`fmu_plant.linear`
  implement.

Outputs are the layer flows ``q_j`` from layer j's view; the whole-well flow is their sum (mass balance), and
the wellhead quantities follow from it by Eq. 6 and the pump curve.

Integration
-----------
Every state is linear time-invariant and every input is piecewise constant (the host holds commands between
communication points; delayed commands switch at known instants). Between switches the exact solution is the
zero-order-hold transition ``[x; u](t + s) = E(s) [x; u](t)`` with ``E(s) = expm([[A, B], [0, 0]] s)`` of each
nozzle's channel (Eq. 10 for the stem, the wave lag of Eq. 13 for the lag state). The model keeps its state
on a fixed internal grid of micro-steps ``h`` and honours the grid only where it matters, at the switches:

* a communication step that ends on the grid is one transition ``E(h)**M`` (M micro-steps, binary powers of
  the micro-step transition, cached by the integer M) applied to every channel at once;
* a delayed switch at ``theta`` micro-steps into micro-step K (Eq. 14's path delay from the command instant)
  adds its exact step response by superposition, ``E(h)**m E((1 - theta) h) [0; dv]`` with m the whole
  micro-steps from the end of micro-step K to the end of the step (all switches of one command at once);
* the part of a step beyond the last grid point (a communication point off the grid) is ``E(f h)`` for the
  remaining fraction f, cached by f, and any fraction of a micro-step is ``E(a h / B) E(r h / B)`` with
  ``f B = a + r``: the first factor from a table cached by the integer a (so jittered instants hit it too),
  the second a Taylor polynomial (truncation below 1e-17).

The matrix exponentials are Taylor polynomials with scaling and squaring, in numpy's extended precision where
squarings are needed (one micro-step of the stiff wave lag, ``h / tau_w = 10`` for the paper's well, takes six).
Closed forms of the stem's second-order block from its eigenvalues would lose accuracy near the repeated
eigenvalue of critical damping (zeta = 1) and where a stem pole meets the lag's ``-1 / tau_w``; the Taylor
form is accurate for every damping the parameter bounds allow.

Every cached matrix is a function of its key alone (never of the cache's history), so a model restored from a
saved state continues bit for bit like the original. How a host slices time changes results only by
floating-point rounding (powers composed in a different order: about 1e-15 relative, far below 1e-12).
Instants closer than 1e-9 micro-steps to a grid point are snapped to it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .exceptions import PlantInputError
from .hydraulics import _nozzle_scale, solve_view_flows
from .params import WellParams, ground_valve_violation

__all__ = ["TUNABLE_FIELDS", "WellDynamics"]

#: Parameters that may change during a simulation (disturbances); they act on the hydraulics only.
TUNABLE_FIELDS = (
    "k_MPa_per_m3h",
    "b_MPa",
    "pump_H0_m",
    "pump_a_m_per_m3h2",
    "pump_Q_bep_m3h",
    "pump_eta_max",
    "p_supply_MPa",
    "C0_max",
)

_SNAP = 1e-9  # in micro-steps
_CACHE_MAX = 4096
_SWITCH_CACHE_MAX = 512  # switch responses: a handful of distinct ones on the grid, none repeat under jitter
_K_NONE = np.iinfo(np.int64).max
_TAYLOR_DEGREE = 12  # truncation error of the Taylor polynomial below 0.25**13 / 13! = 2.4e-18 for |X| <= 0.25
_BUCKET_BITS = 8  # at most 257 cached transitions over fractions of a micro-step


def _grid_position(rel: float) -> tuple[int, float]:
    """Split a time in micro-step units into (grid index, fraction in [0, 1)), snapping near-grid values."""
    r = round(rel)
    if abs(rel - r) <= _SNAP * max(1.0, abs(rel) * 1e-6):
        return int(r), 0.0
    n = math.floor(rel)
    return int(n), rel - n


def _grid_positions(rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_grid_position` of every entry of ``rel`` >= 0 (the same floating-point operations, element-wise)."""
    r = np.rint(rel)  # round half to even, as Python's round
    dist = np.abs(rel - r)
    # the snap tolerance is _SNAP * max(1, |rel| 1e-6): just _SNAP while every |rel| <= 1e6
    tol = _SNAP if rel.max() <= 1e6 else _SNAP * np.maximum(1.0, np.abs(rel) * 1e-6)
    snap = dist <= tol
    n = np.floor(rel)
    if not snap.any():
        return n.astype(np.int64), rel - n
    return np.where(snap, r, n).astype(np.int64), np.where(snap, 0.0, rel - n)


def _expm_scaled(X: np.ndarray, squarings: int, extended: bool = True) -> np.ndarray:
    """``expm(X * 2**squarings)`` for a stack of matrices ``X`` (..., k, k) with 1-norm <= 0.25.

    Taylor polynomial of degree 12 in Horner form (truncation below 2.4e-18), then ``squarings`` squarings
    (scaling and squaring). With ``extended`` the work is done in numpy's extended precision (``longdouble``:
    a 64-bit mantissa on x86-64), so that the squarings, which double the relative rounding error each, still
    leave a result correct to double precision; without squarings double precision is enough. numpy only:
    scipy's expm is slower on stacked arrays, and its LAPACK calls run on OpenBLAS threads that cost
    milliseconds per 4 x 4 matrix on a loaded machine.
    """
    if extended:
        X = X.astype(np.longdouble)
    eye = np.eye(X.shape[-1], dtype=X.dtype)
    T = eye + X / _TAYLOR_DEGREE
    for k in range(_TAYLOR_DEGREE - 1, 0, -1):
        T = eye + np.matmul(X, T) / k
    for _ in range(squarings):
        T = np.matmul(T, T)
    return T.astype(float) if extended else T


class _Switches:
    """The channel switches of one command (or one row of a restored state's event lists).

    ``K``, ``theta``: grid index of the micro-step each channel's switch falls in and its fraction into it
    (N, N); ``v``: the channel's new value, ``pending``: switches not yet applied, (N, N) or (N, 1) for one per
    nozzle (a command). ``K_first`` and
    ``K_done``: the first pending switch's micro-step and the first grid point after the last one. ``g``: the
    augmented step response ``E((1 - theta) h)[:, :, 3]`` of every channel (N, N, 4); ``r``: the state response
    at grid point ``K_done`` to a unit switch, ``E(h)**(K_done - 1 - K) g`` (N, N, 3). Never mutated (a step that
    consumes switches makes a new object), so a snapshot may keep references.
    """

    __slots__ = ("K", "K_done", "K_first", "g", "pending", "r", "theta", "v")

    def __init__(self, K, theta, v, pending, g, r, K_first, K_done) -> None:
        self.K, self.theta, self.v, self.pending, self.g = K, theta, v, pending, g
        self.r, self.K_first, self.K_done = r, K_first, K_done


class WellDynamics:
    """Delayed dynamic model of an N-layer well, advanced in communication steps.

    Parameters
    ----------
    params : WellParams
        The well.
    micro_step_s : float
        Internal integration grid, s (default 0.1 s, a tenth of the paper's sampling period te = 1 s).
    t_start : float
        Start time, s (the grid is anchored here).
    beta_act0 : array_like, optional
        Initial stem positions (at rest), fraction; default ``params.beta_init``.
    beta0 : float, optional
        Initial ground valve opening, fraction; default ``params.beta0_init``.
    """

    def __init__(
        self,
        params: WellParams,
        micro_step_s: float = 0.1,
        t_start: float = 0.0,
        beta_act0=None,
        beta0: float | None = None,
    ) -> None:
        h = float(micro_step_s)
        if not (math.isfinite(h) and h > 0):
            raise PlantInputError(f"micro_step_s must be a finite number > 0 s, got {micro_step_s!r}")
        self._h = h
        self._params = params
        self._build_matrices()
        self._hydraulic_constants()
        self.reset(t_start, beta_act0, beta0)

    # ------------------------------------------------------------------------------------------------
    # set-up
    # ------------------------------------------------------------------------------------------------
    def _build_matrices(self) -> None:
        p = self._params
        n = p.n_layers
        A = np.zeros((n, 4, 4))
        tau_w = p.tau_w_s
        for i in range(n):
            m, mu, eps = p.act_m_s2[i], p.act_mu_s[i], p.act_eps[i]
            # Eq. 10: m x'' + mu x' + eps x = eps u (states x, x'); Eq. 13's wave lag z' = (x - z) / tau_w
            A[i, 0, 1] = 1.0
            A[i, 1, 0] = -eps / m
            A[i, 1, 1] = -mu / m
            A[i, 1, 3] = eps / m  # input column of the augmented matrix [[A, B], [0, 0]]
            if tau_w > 0:
                A[i, 2, 0] = 1.0 / tau_w
                A[i, 2, 2] = -1.0 / tau_w
            else:
                A[i, 2, 2] = -1.0
        self._Aaug = A
        idx = np.arange(n)
        dist = np.abs(idx[:, None] - idx[None, :])  # [i, j] = |i - j|
        self._delay = np.asarray(p.tau_c_s)[:, None] + dist * p.tau_e_s  # D[i, j], s (Eq. 14 plus tau_c)
        self._delay_steps = self._delay / self._h  # D[i, j] in micro-steps
        self._max_delay_steps = float(self._delay_steps.max())
        self._layout_cache: dict[bytes, tuple] = {}
        # channel (i, j) feeds layer j with nozzle i's position: the stem itself for j == i, else the lag state
        self._out_idx = np.where((dist == 0) | (tau_w <= 0), 0, 2)
        # flat indices into x (N, N, 3) of what the outputs read: rows j < N the view of layer j,
        # view[j, i] = x[i, j, out_idx[i, j]]; row N the stems x[i, i, 0]
        pos = np.empty((n + 1, n), dtype=np.int64)
        pos[:n] = (idx[None, :] * n + idx[:, None]) * 3 + self._out_idx.T
        pos[n] = (idx * n + idx) * 3
        self._pos_flat = pos
        # scaling of the Taylor polynomial for any fraction of a micro-step: |A h| / 2**s <= 0.25
        norm = float(np.abs(A * self._h).sum(axis=-2).max())
        self._squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
        self._Ah_scaled = A * (self._h / 2.0**self._squarings)
        # E(a h / B) for a = 0..B, B = 2**min(s, 8), computed when first needed (see _fraction)
        self._n_buckets = 2 ** min(self._squarings, _BUCKET_BITS)
        self._buckets = np.zeros((self._n_buckets + 1, n, 4, 4))
        self._bucket_done = np.zeros(self._n_buckets + 1, dtype=bool)
        self._rows = idx
        self._frac_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._g_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        E1 = _expm_scaled(self._Ah_scaled, self._squarings)  # the micro-step transition E(h), (N, 4, 4)
        self._pow_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._squares = [E1]  # E1 ** (2 ** k)
        self._eye_T = (np.ascontiguousarray(np.broadcast_to(np.eye(3), (n, 3, 3))), np.zeros((n, 3)))

    def _hydraulic_constants(self) -> None:
        """Per-parameter constants of the output evaluation (again whenever the parameters change)."""
        p = self._params
        self._nozzle_scale = _nozzle_scale(np.asarray(p.nozzle_bore_m), p.discharge_coeff, p.rho_kg_m3)
        self._k_arr, self._b_arr = np.asarray(p.k_MPa_per_m3h), np.asarray(p.b_MPa)
        self._a_P = p.rho_kg_m3 * p.g_m_s2 * p.pump_a_m_per_m3h2 * 1e-6  # pump curve in MPa/(m^3/h)^2
        self._Ps = p.shutoff_pressure_MPa
        self._b_min = float(min(p.b_MPa))

    def _nozzle_C(self, beta: np.ndarray) -> np.ndarray:
        """Nozzle coefficients for openings ``beta`` (..., N): :func:`nozzle_coefficients` with its constant part
        computed once (Eq. 9 with the equal-percentage area ratio, the same operations)."""
        p = self._params
        ratio = p.area_ratio_max * np.power(p.rangeability, beta - 1.0)
        return self._nozzle_scale * ratio / np.sqrt(1.0 - ratio**2)

    def _responses(self, theta: np.ndarray, o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step responses of switches at fractions ``theta``, ``o`` whole micro-steps before a common grid point:
        ``g = E((1 - theta) h)[:, :, 3]`` (N, N, 4) and ``r = E(h)**o g`` without its last row (N, N, 3). Each
        channel's entries depend on its own theta and o alone."""
        g = np.ascontiguousarray(self._fraction(1.0 - theta)[..., 3])
        r = np.empty((*g.shape[:-1], 3))
        for m in np.unique(o).tolist():
            PhiT, Gam = self._power(m)
            sel = o == m
            r_m = np.matmul(g[:, :, None, :3], PhiT[:, None])[:, :, 0] + Gam[:, None, :]
            r[sel] = r_m[sel]
        return g, r

    def _make_switches(self, K: np.ndarray, theta: np.ndarray, v: np.ndarray, pending: np.ndarray) -> _Switches:
        """A group of switches with its step responses (cached by the switches' fractions and spacing)."""
        K_first = int(K.min(initial=_K_NONE, where=pending))
        K_done = int(K.max(initial=-1, where=pending)) + 1
        o = np.where(pending, (K_done - 1) - K, 0)  # whole micro-steps from each switch's micro-step to K_done
        key = theta.tobytes() + o.tobytes()
        got = self._g_cache.get(key)
        if got is None:
            if len(self._g_cache) > _SWITCH_CACHE_MAX:
                self._g_cache.clear()
            got = self._g_cache[key] = self._responses(theta, o)
        return _Switches(K, theta, v, pending, got[0], got[1], K_first, K_done)

    def _command_switches(self, m: int, base: float, beta: np.ndarray, changed: np.ndarray) -> _Switches:
        """The switches of a command given at grid position ``base = m + theta_c`` (micro-steps).

        The same switches as ``_make_switches(*_grid_positions(base + D / h), ...)``, with the layout cached by
        the exact offsets ``rel - m`` of the switch instants from grid point m: for ``rel = fl(base + D / h)``
        (what the generic path computes), ``rel - m`` is exact (both are multiples of the ulp of rel), so
        ``floor(rel) = m + floor(rel - m)``, ``rel - floor(rel) = (rel - m) - floor(rel - m)``, and the distance
        to the nearest integer, which decides the snapping, is the same (a tie at 0.5 is never snapped). On the
        grid (theta_c = 0) the offsets repeat, so the layout and the responses are found in the cache.
        """
        if base + self._max_delay_steps > 1e6:  # the snap tolerance grows with rel there: the generic path
            K, theta = _grid_positions(base + self._delay_steps)
            return self._make_switches(K, theta, beta[:, None], changed[:, None])
        offsets = (base + self._delay_steps) - m
        key = offsets.tobytes()
        layout = self._layout_cache.get(key)
        if layout is None:
            if len(self._layout_cache) > _SWITCH_CACHE_MAX:
                self._layout_cache.clear()
            K_rel, theta = _grid_positions(offsets)
            layout = self._layout_cache[key] = (
                K_rel,
                theta,
                K_rel.min(axis=1).tolist(),
                K_rel.max(axis=1).tolist(),
                {},
            )
        K_rel, theta, row_first, row_last, responses = layout
        rows = np.flatnonzero(changed).tolist()
        first = min(row_first[i] for i in rows)
        done = max(row_last[i] for i in rows) + 1
        got = responses.get(done)
        if got is None:  # every channel's response at the common grid point (channels of other rows unused)
            got = responses[done] = self._responses(theta, np.maximum((done - 1) - K_rel, 0))
        return _Switches(K_rel + m, theta, beta[:, None], changed[:, None], got[0], got[1], m + first, m + done)

    @staticmethod
    def _split(E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Phi transposed, Gamma) of augmented transitions E (..., 4, 4): (..., 3, 3) contiguous and (..., 3)."""
        return np.ascontiguousarray(np.swapaxes(E[..., :3, :3], -1, -2)), np.ascontiguousarray(E[..., :3, 3])

    def _power(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """Transition over ``m`` whole micro-steps, ``E(h)**m`` by binary powers: (Phi^T (N, 3, 3), Gamma (N, 3)).

        Cached by the integer ``m``; the value depends on ``m`` alone (the powers are multiplied in a fixed order).
        """
        got = self._pow_cache.get(m)
        if got is not None:
            return got
        if m == 0:
            return self._eye_T
        E = None
        k = 0
        rest = m
        while rest:
            if k == len(self._squares):
                self._squares.append(np.matmul(self._squares[-1], self._squares[-1]))
            if rest & 1:
                E = self._squares[k] if E is None else np.matmul(self._squares[k], E)
            rest >>= 1
            k += 1
        if E is None:  # only m = 0 has no set bit, returned above
            raise PlantInputError(f"internal: transition over {m!r} micro-steps, expected a whole number >= 0")
        if len(self._pow_cache) > _CACHE_MAX:
            self._pow_cache.clear()
        got = self._pow_cache[m] = self._split(E)
        return got

    def _fraction(self, f: np.ndarray) -> np.ndarray:
        """Augmented transitions ``E_i(f h)`` for fractions ``f`` in [0, 1] of a micro-step.

        ``f`` has shape (N,) (one fraction per nozzle) or (N, N) (one per channel, nozzle = row); returns
        f.shape + (4, 4). With ``B = 2**min(s, 8)`` (s the model's squarings, ``|A h| / 2**s <= 0.25``) and
        ``f B = a + r`` (a whole, r in [0, 1), both exact), ``E(f h) = E(a h / B) E(r h / B)``: the first factor
        from a table cached by the integer a (so jittered instants hit it too), the second a Taylor polynomial
        (squared ``s - 8`` times if s > 8). Each entry depends on its own fraction alone.
        """
        fB = f * self._n_buckets
        a = np.floor(fB).astype(np.int64)
        np.minimum(a, self._n_buckets, out=a)
        missing = ~self._bucket_done[a]
        if missing.any():
            new = np.unique(a[missing])
            X = self._Ah_scaled[None] * (new / self._n_buckets)[:, None, None, None]
            self._buckets[new] = _expm_scaled(X, self._squarings)
            self._bucket_done[new] = True
        A = self._Ah_scaled if f.ndim == 1 else self._Ah_scaled[:, None]
        rest = self._squarings - min(self._squarings, _BUCKET_BITS)  # squarings left for the second factor
        T = _expm_scaled(A * (fB - a)[..., None, None], rest, extended=rest > 0)
        rows = self._rows if f.ndim == 1 else self._rows[:, None]
        return np.matmul(self._buckets[a, rows], T)

    def _frac_transition(self, frac: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi^T, Gamma) over ``frac`` of a micro-step for every nozzle; cached by ``frac``."""
        got = self._frac_cache.get(frac)
        if got is None:
            if len(self._frac_cache) > _CACHE_MAX:
                self._frac_cache.clear()
            got = self._frac_cache[frac] = self._split(self._fraction(np.full(self._params.n_layers, frac)))
        return got

    def reset(self, t_start: float = 0.0, beta_act0=None, beta0: float | None = None) -> None:
        """Put every stem at rest at ``beta_act0`` at time ``t_start`` and forget the command history."""
        p = self._params
        n = p.n_layers
        t_start = float(t_start)
        if not math.isfinite(t_start):
            raise PlantInputError(f"t_start must be finite, got {t_start!r}")
        b0 = self._check_beta("beta_act0", p.beta_init if beta_act0 is None else beta_act0)
        self._float_outputs: tuple[dict[str, Any], dict[str, Any]] | None = None  # output_floats' copy
        self._t_start = t_start
        self._t_now = t_start
        self._n = 0
        self._x = np.zeros((n, n, 3))
        self._x[:, :, 0] = b0[:, None]
        self._x[:, :, 2] = b0[:, None]
        self._U = np.repeat(b0[:, None], n, axis=1)  # input value of channel (i, j) now
        self._switches: list[_Switches] = []  # pending delayed switches, oldest command first
        self._cmd = b0.copy()
        self._beta0 = self._check_scalar_beta("beta0", p.beta0_init if beta0 is None else beta0)
        self._outputs = self._evaluate(self._x)

    # ------------------------------------------------------------------------------------------------
    # properties
    # ------------------------------------------------------------------------------------------------
    @property
    def params(self) -> WellParams:
        """Current parameters (tunable fields may have been changed since construction)."""
        return self._params

    @property
    def time(self) -> float:
        """Current time (end of the last step), s."""
        return self._t_now

    @property
    def micro_step(self) -> float:
        """Internal grid step, s."""
        return self._h

    @property
    def outputs(self) -> dict[str, Any]:
        """Outputs at the current time: ``q, Q, P, P0, H, eta, C, C0, p_layer, beta_act`` (copies)."""
        return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self._outputs.items()}

    def output_value(self, key: str, index: int | None = None) -> float:
        """One output at the current time (``index``: 0-based layer for per-layer outputs)."""
        v = self._outputs[key]
        return float(v if index is None else v[index])

    def output_floats(self) -> dict[str, Any]:
        """Every output at the current time as Python floats: a float per scalar output, a list per per-layer
        one (the values of :meth:`output_value`, bit for bit). Formed once per state of the outputs (a step,
        a restored state and a parameter change replace them) and shared: the caller must not change it."""
        outs = self._outputs
        cached = self._float_outputs
        if cached is not None and cached[0] is outs:  # the dict it was made from is held: the identity is safe
            return cached[1]
        floats = {k: (v.tolist() if isinstance(v, np.ndarray) else float(v)) for k, v in outs.items()}
        self._float_outputs = (outs, floats)
        return floats

    @property
    def commands(self) -> np.ndarray:
        """The nozzle opening commands currently applied, fraction."""
        return self._cmd.copy()

    @property
    def beta0(self) -> float:
        """Ground valve opening currently applied, fraction."""
        return self._beta0

    # ------------------------------------------------------------------------------------------------
    # inputs
    # ------------------------------------------------------------------------------------------------
    def _check_beta(self, name: str, beta) -> np.ndarray:
        n = self._params.n_layers
        try:
            b = np.array(beta, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise PlantInputError(f"{name} must be {n} numbers in [0, 1], got {beta!r}") from None
        if b.size != n:
            raise PlantInputError(f"{name} must have {n} values (one per layer), got {b.size}")
        if all(0.0 <= v <= 1.0 for v in b.tolist()):  # a NaN fails every comparison (on Python floats: for
            return b  # a few openings NumPy's min and max cost more than the comparisons)
        for i, v in enumerate(b):
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise PlantInputError(f"{name}[{i + 1}] must be a finite opening in [0, 1], got {float(v)!r}")
        return b

    @staticmethod
    def _check_scalar_beta(name: str, v) -> float:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise PlantInputError(f"{name} must be a finite opening in [0, 1], got {v!r}") from None
        if not (math.isfinite(x) and 0.0 <= x <= 1.0):
            raise PlantInputError(f"{name} must be a finite opening in [0, 1], got {v!r}")
        if name == "beta0":
            msg = ground_valve_violation(name, x)  # 0 (closed) or >= BETA0_MIN (fmu_plant.params)
            if msg:
                raise PlantInputError(msg)
        return x

    def set_parameters(self, **changes: Any) -> None:
        """Change tunable parameters (see :data:`TUNABLE_FIELDS`); they act from the next output on.

        Raises
        ------
        PlantInputError
            A name is not tunable, or the new value is invalid (the well is left unchanged).
        """
        bad = sorted(set(changes) - set(TUNABLE_FIELDS))
        if bad:
            raise PlantInputError(f"parameter(s) {bad} are not tunable during a run; tunable: {list(TUNABLE_FIELDS)}")
        try:
            self._params = self._params.replace(**changes)
        except ValueError as exc:
            raise PlantInputError(str(exc)) from None
        self._hydraulic_constants()

    # ------------------------------------------------------------------------------------------------
    # stepping
    # ------------------------------------------------------------------------------------------------
    def _record_commands(self, beta: np.ndarray, t: float) -> None:
        """Record the command switches at time ``t`` as delayed channel switches (Eq. 14's path delays)."""
        changed = beta != self._cmd
        if not changed.any():
            return
        m, theta_c = _grid_position((t - self._t_start) / self._h)
        # one value and one pending flag per nozzle (row), broadcast over its channels
        self._switches = [*self._switches, self._command_switches(m, m + theta_c, beta, changed)]
        self._cmd = beta.copy()

    def _advance_one(self, n_end: int, frac_end: float, commit: bool) -> np.ndarray:
        """Propagate from grid point n to grid point ``n_end``, then ``frac_end`` of a micro-step further.

        One transition for the whole interval (``E(h)**M``), plus the exact step response of every delayed
        switch that falls inside it (superposition: the model is linear). With ``commit`` the state moves to
        grid point ``n_end`` and the consumed switches are dropped (the part beyond ``n_end`` is never
        committed); the state at ``t_{n_end} + frac_end h`` is returned.
        """
        n = self._n
        x, U = self._x, self._U
        if n_end > n:
            PhiT, Gam = self._power(n_end - n)
            x = np.matmul(x, PhiT) + U[:, :, None] * Gam[:, None, :]
        kept: list[_Switches] = []
        for sw in self._switches:
            if sw.K_first >= n_end:  # nothing of it inside this step
                kept.append(sw)
                continue
            if sw.K_first < n:  # cannot happen for a consistent state
                raise PlantInputError(f"internal: stale switch at grid {sw.K_first} before {n}")
            if sw.K_done <= n_end:  # every switch of the group inside this step: one response for all
                dv = np.where(sw.pending, sw.v - U, 0.0)[..., None]
                if sw.K_done == n_end:
                    x = x + sw.r * dv
                else:
                    PhiT, Gam = self._power(n_end - sw.K_done)
                    x = x + (np.matmul(sw.r, PhiT) + Gam[:, None, :]) * dv
                U = np.where(sw.pending, sw.v, U)
                continue
            due = sw.pending & (sw.K < n_end)  # the step ends among the group's switches
            m = n_end - 1 - sw.K  # whole micro-steps from the end of the switch's micro-step to n_end
            dv = np.where(due, sw.v - U, 0.0)
            for mu in np.unique(m[due]).tolist():
                PhiT, Gam = self._power(mu)
                w = np.where(m == mu, dv, 0.0)[..., None]
                # E(h)^mu applied to the augmented step response [gamma((1 - theta) h); 1], times dv
                x = x + (np.matmul(sw.g[:, :, None, :3], PhiT[:, None])[:, :, 0] + Gam[:, None, :]) * w
            U = np.where(due, sw.v, U)
            rest = sw.pending & ~due
            kept.append(self._make_switches(sw.K, sw.theta, sw.v, rest))
        if commit:
            self._x, self._U, self._switches, self._n = x, U, kept, n_end
        if frac_end == 0.0:
            return x
        PhiT, Gam = self._frac_transition(frac_end)
        xo = np.matmul(x, PhiT) + U[:, :, None] * Gam[:, None, :]
        for sw in kept:  # switches inside the last, partial micro-step
            due = sw.pending & (sw.K == n_end) & (sw.theta < frac_end)
            if due.any():
                g = self._fraction(np.where(due, frac_end - sw.theta, 0.0))[..., :3, 3]
                xo = xo + g * np.where(due, sw.v - U, 0.0)[..., None]
                U = np.where(due, sw.v, U)
        return xo

    def step(self, t: float, dt: float, beta=None, beta0: float | None = None) -> dict[str, Any]:
        """Advance from ``t`` to ``t + dt`` with commands held constant over the step.

        Parameters
        ----------
        t : float
            Current communication point, s; must equal the end of the previous step.
        dt : float
            Step size, s; finite and > 0.
        beta : array_like, optional
            Nozzle opening commands from ``t`` on (fraction 0..1); default: unchanged.
        beta0 : float, optional
            Ground valve opening from ``t`` on; default: unchanged.

        Returns
        -------
        dict
            The outputs at ``t + dt`` (see :attr:`outputs`).

        Raises
        ------
        PlantInputError
            Bad step or input; the state is unchanged.

        The step is atomic: if it fails for any reason (an interrupt included) the model is left as it was.
        """
        self.advance(t, dt, beta, beta0)
        return self.outputs

    def advance(self, t: float, dt: float, beta=None, beta0: float | None = None) -> None:
        """:meth:`step` without building the outputs' copies (read them with :meth:`output_value`)."""
        t = float(t)
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise PlantInputError(f"step size must be a finite number > 0 s, got {dt!r}")
        if not math.isfinite(t) or not math.isclose(t, self._t_now, rel_tol=1e-12, abs_tol=_SNAP * self._h):
            raise PlantInputError(
                f"communication point t = {t!r} s does not continue the previous step, which ended at "
                f"{self._t_now!r} s (restore a saved state to go back in time)"
            )
        b = self._cmd if beta is None else self._check_beta("beta", beta)
        b0 = self._beta0 if beta0 is None else self._check_scalar_beta("beta0", beta0)
        t_end = t + dt
        n_end, frac_end = _grid_position((t_end - self._t_start) / self._h)
        if not math.isfinite(t_end) or n_end < self._n:
            raise PlantInputError(f"step from t = {t!r} s by {dt!r} s does not move forward on the time grid")
        saved = self._snapshot()
        try:
            self._record_commands(b, t)
            self._beta0 = b0
            x = self._advance_one(n_end, frac_end, commit=True)
            self._t_now = _end_time(self._t_start, n_end, frac_end, self._h, t_end)
            self._outputs = self._evaluate(x)
        except BaseException:  # an interrupt or a failed output evaluation: the step did not happen
            self._restore(saved)
            raise

    def _snapshot(self) -> tuple:
        """What a step changes (arrays that a step replaces are kept by reference, mutated ones copied)."""
        return (self._x, self._U, self._switches, self._n, self._cmd, self._beta0, self._t_now,
                self._outputs)  # fmt: skip

    def _restore(self, saved: tuple) -> None:
        (self._x, self._U, self._switches, self._n, self._cmd, self._beta0, self._t_now,
         self._outputs) = saved  # fmt: skip

    # ------------------------------------------------------------------------------------------------
    # outputs
    # ------------------------------------------------------------------------------------------------
    def _evaluate(self, x: np.ndarray) -> dict[str, Any]:
        """Outputs for channel states ``x`` (N, N, 3)."""
        p = self._params
        n = p.n_layers
        # view[j, i]: position of nozzle i as seen by layer j (end stops clip it to [0, 1]); last row: the stems
        pos = np.take(x, self._pos_flat)
        np.minimum(np.maximum(pos, 0.0, out=pos), 1.0, out=pos)  # end stops (np.clip has a slow wrapper)
        C_all = self._nozzle_C(pos)  # Eq. 9 for every view and the stems in one call
        C_view = C_all[:n].tolist()
        C0 = float(p.C0_max * self._beta0)  # ground valve, linear characteristic
        c = self._a_P + 1.0 / (C0 * C0) if C0 > 0 else math.inf  # pump curve plus Eq. 6
        q = solve_view_flows(C_view, p.k_MPa_per_m3h, p.b_MPa, self._Ps, c)  # Eq. 6-7 once per distinct view
        Q = math.fsum(q)
        H = p.pump_H0_m - p.pump_a_m_per_m3h2 * Q * Q  # pump curve
        P0 = p.p_supply_MPa + p.rho_kg_m3 * p.g_m_s2 * H * 1e-6
        # wellhead from the mass balance, Eq. 6: P = P0(Q) - Q^2 / C0^2 (at rest: the solver's P)
        P = P0 - Q * Q / (C0 * C0) if C0 > 0 else self._b_min
        xq = Q / p.pump_Q_bep_m3h
        q_arr = np.array(q)
        return {
            "q": q_arr,
            "Q": Q,
            "P": P,
            "P0": P0,
            "H": H,
            "eta": min(max(p.pump_eta_max * xq * (2.0 - xq), 0.0), 1.0),  # pump efficiency parabola
            "C": C_all[n],
            "C0": C0,
            "p_layer": self._k_arr * q_arr + self._b_arr,  # Eq. 1, p = k q + b
            "beta_act": pos[n].copy(),
        }

    # ------------------------------------------------------------------------------------------------
    # state save / restore
    # ------------------------------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """The whole internal state as plain, JSON-serialisable data (deep copy)."""
        return {
            "version": 1,
            "params": self._params.to_dict(),
            "h": self._h,
            "t_start": self._t_start,
            "t_now": self._t_now,
            "n": self._n,
            "x": self._x.tolist(),
            "U": self._U.tolist(),
            "events": self._event_lists(),
            "cmd": self._cmd.tolist(),
            "beta0": self._beta0,
        }

    def _event_lists(self) -> list[list[list[list[float]]]]:
        """The pending switches as the saved state lists them: per channel (i, j), [grid index, fraction, value]."""
        n = self._params.n_layers
        events: list[list[list[list[float]]]] = [[[] for _ in range(n)] for _ in range(n)]
        for sw in self._switches:
            v = np.broadcast_to(sw.v, sw.K.shape)
            for i, j in zip(*np.nonzero(np.broadcast_to(sw.pending, sw.K.shape)), strict=True):
                events[i][j].append([float(sw.K[i, j]), float(sw.theta[i, j]), float(v[i, j])])
        return events

    def _switches_from(self, events: list[list[list[list[float]]]]) -> list[_Switches]:
        """Pending switches from per-channel event lists (the e-th switch of every channel forms one group)."""
        n = self._params.n_layers
        depth = max((len(ch) for row in events for ch in row), default=0)
        out = []
        for e in range(depth):
            K = np.zeros((n, n), dtype=np.int64)
            theta, v = np.zeros((n, n)), np.zeros((n, n))
            pending = np.zeros((n, n), dtype=bool)
            for i in range(n):
                for j in range(n):
                    if len(events[i][j]) > e:
                        Ke, theta[i, j], v[i, j] = events[i][j][e]
                        K[i, j], pending[i, j] = int(Ke), True
            out.append(self._make_switches(K, theta, v, pending))
        return out

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state`.

        The state is validated completely before anything changes: every key present and no other, the well
        parameters within their bounds, every number finite, openings and held commands in [0, 1], stem states
        within +-1e6, the grid index consistent with the time, delayed command events in time order and no
        further ahead than the longest delay. If anything is wrong, or the outputs cannot be evaluated, the
        model is left unchanged.

        Raises
        ------
        PlantInputError
            The state is invalid; the message names the offending entry.
        """
        new = _validated_state(state, self._params.n_layers)
        saved = dict(self.__dict__)
        try:
            params, h = new["params"], new["h"]
            rebuild = h != self._h or any(
                getattr(params, f) != getattr(self._params, f)
                for f in (
                    "act_m_s2",
                    "act_mu_s",
                    "act_eps",
                    "tau_c_s",
                    "wave_speed_m_s",
                    "layer_spacing_m",
                    "unit_tube_length_m",
                )
            )
            self._params, self._h = params, h
            if rebuild:
                self._build_matrices()
            self._hydraulic_constants()
            self._t_start, self._t_now, self._n = new["t_start"], new["t_now"], new["n"]
            self._x, self._U, self._cmd, self._beta0 = new["x"], new["U"], new["cmd"], new["beta0"]
            self._switches = self._switches_from(new["events"])
            _, frac = _grid_position((self._t_now - self._t_start) / h)
            xo = self._advance_one(self._n, frac, commit=False)
            self._outputs = self._evaluate(xo)
        except BaseException:
            self.__dict__.clear()
            self.__dict__.update(saved)
            raise


#: Largest magnitude accepted for an actuator state in a restored state (full travels, or full travels per
#: second for the stem velocity): far beyond anything reachable from openings in [0, 1] with the damping bounds
#: of Eq. 10's coefficients, and small enough that no product in a step can overflow.
_X_MAX = 1e6
_STATE_KEYS = ("version", "params", "h", "t_start", "t_now", "n", "x", "U", "events", "cmd", "beta0")


def _state_error(msg: str) -> PlantInputError:
    return PlantInputError(f"invalid saved state: {msg}")


def _state_number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _state_error(f"{name} must be a number, got {type(v).__name__}")
    x = float(v)
    if not math.isfinite(x):
        raise _state_error(f"{name} is {x!r}, expected a finite number")
    return x


def _state_array(name: str, v: Any, shape: tuple[int, ...], lo: float, hi: float) -> np.ndarray:
    """A nested list of numbers of exactly ``shape``, every entry finite and in [lo, hi]."""

    def walk(node: Any, depth: int, where: str) -> Any:
        if depth == len(shape):
            x = _state_number(where, node)
            if not lo <= x <= hi:
                raise _state_error(f"{where} = {x!r} is outside [{lo:g}, {hi:g}]")
            return x
        if not isinstance(node, list | tuple) or len(node) != shape[depth]:
            got = f"{len(node)} entries" if isinstance(node, list | tuple) else type(node).__name__
            raise _state_error(f"{where} must be a list of {shape[depth]} entries, got {got}")
        return [walk(c, depth + 1, f"{where}[{k}]") for k, c in enumerate(node)]

    return np.array(walk(v, 0, name), dtype=float).reshape(shape)


def reachable_stem_range(params: WellParams, i: int) -> tuple[float, float, float]:
    """``(lo, hi, v_max)``: the stem positions (fractions) and speeds (fractions per s) that nozzle ``i``'s
    actuator (Eq. 10, ``m x'' + mu x' + eps x = eps u``) can reach from rest with commands in [0, 1].

    The stem is the command filtered by the actuator's impulse response h. The extremes over every command
    sequence in [0, 1] are the integrals of the positive and the negative part of h (bang-bang commands):
    with the step response's overshoot ``M = exp(-pi zeta / sqrt(1 - zeta^2))`` (0 for zeta >= 1) the lobes of
    h have the areas (1 + M), -M (1 + M), M^2 (1 + M), ..., so the position stays in [-M / (1 - M),
    1 / (1 - M)]; the speed is at most the total variation of h, 2 omega_n / (1 - M). Eq. 13's wave-lag state
    is a first-order filter of the position and stays in the same range.
    """
    m, mu, eps = params.act_m_s2[i], params.act_mu_s[i], params.act_eps[i]
    wn = math.sqrt(eps / m)
    zeta = mu / (2.0 * math.sqrt(eps * m))
    M = math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta)) if zeta < 1.0 else 0.0
    return -M / (1.0 - M), 1.0 / (1.0 - M), 2.0 * wn / (1.0 - M)


def _check_reachable(x: np.ndarray, params: WellParams) -> None:
    """Every actuator state of a restored state within what the actuator can reach (:func:`reachable_stem_range`)."""
    for i in range(params.n_layers):
        lo, hi, v_max = reachable_stem_range(params, i)
        tol = 1e-9 * max(1.0, hi - lo)
        for j in range(params.n_layers):
            for c, what in ((0, "stem position"), (2, "wave-lag state")):
                v = float(x[i, j, c])
                if not lo - tol <= v <= hi + tol:
                    raise _state_error(
                        f"x[{i}][{j}][{c}] ({what} of nozzle {i + 1}) = {v!r} is outside [{lo:.6g}, {hi:.6g}], the "
                        "range its actuator reaches with openings in [0, 1] (Eq. 10)"
                    )
            v = float(x[i, j, 1])
            if abs(v) > v_max * (1 + 1e-9) + 1e-12:
                raise _state_error(
                    f"x[{i}][{j}][1] (stem speed of nozzle {i + 1}) = {v!r} /s is beyond +-{v_max:.6g} /s, the "
                    "fastest its actuator moves with openings in [0, 1] (Eq. 10)"
                )


def _validated_state(state: Any, n_layers: int) -> dict[str, Any]:
    """The entries of a saved state as model values, or :class:`PlantInputError` naming what is wrong."""
    if not isinstance(state, dict):
        raise _state_error(f"expected a mapping, got {type(state).__name__}")
    missing = [k for k in _STATE_KEYS if k not in state]
    unknown = sorted(str(k) for k in state if k not in _STATE_KEYS)
    if missing or unknown:
        parts = [f"missing key(s) {missing}" if missing else "", f"unknown key(s) {unknown}" if unknown else ""]
        raise _state_error(", ".join(p for p in parts if p))
    version = state["version"]
    if isinstance(version, bool) or version != 1:
        raise _state_error(f"unsupported state version {version!r}, expected 1")
    if not isinstance(state["params"], dict):
        raise _state_error(f"params must be a mapping, got {type(state['params']).__name__}")
    try:
        params = WellParams(**state["params"])
    except (TypeError, ValueError) as exc:
        raise _state_error(f"params: {exc}") from None
    n = params.n_layers
    if n != n_layers:
        raise _state_error(f"the state has {n} layers, this model has {n_layers}")
    h = _state_number("h", state["h"])
    if not h > 0:
        raise _state_error(f"h = {h!r} must be > 0 s")
    t_start, t_now = _state_number("t_start", state["t_start"]), _state_number("t_now", state["t_now"])
    k = _state_number("n", state["n"])
    if not (k >= 0 and k.is_integer()):
        raise _state_error(f"n = {k!r} must be a whole number >= 0")
    k = int(k)
    grid, _ = _grid_position((t_now - t_start) / h)
    if grid != k:
        raise _state_error(f"n = {k} does not match t_now = {t_now!r} s (grid index {grid} from t_start and h)")
    x = _state_array("x", state["x"], (n, n, 3), -_X_MAX, _X_MAX)
    _check_reachable(x, params)
    U = _state_array("U", state["U"], (n, n), 0.0, 1.0)
    cmd = _state_array("cmd", state["cmd"], (n,), 0.0, 1.0)
    beta0 = _state_number("beta0", state["beta0"])
    if not 0.0 <= beta0 <= 1.0:
        raise _state_error(f"beta0 = {beta0!r} is outside [0, 1]")
    longest = max(params.tau_c_s) + (n - 1) * params.tau_e_s  # Eq. 14: the longest command path
    horizon = k + math.ceil(longest / h) + 2
    raw = state["events"]
    if (
        not isinstance(raw, list | tuple)
        or len(raw) != n
        or any(not isinstance(r, list | tuple) or len(r) != n for r in raw)
    ):
        raise _state_error(f"events must be a {n} x {n} table of lists")
    events: list[list[list[list[float]]]] = []
    for i, row in enumerate(raw):
        out_row = []
        for j, ch in enumerate(row):
            where = f"events[{i}][{j}]"
            if not isinstance(ch, list | tuple):
                raise _state_error(f"{where} must be a list, got {type(ch).__name__}")
            evs = []
            last: tuple[float, float] = (k, 0.0)
            for e, entry in enumerate(ch):
                w = f"{where}[{e}]"
                if not isinstance(entry, list | tuple) or len(entry) != 3:
                    raise _state_error(f"{w} must be [grid index, fraction, command]")
                K, theta, v = (_state_number(f"{w}[{c}]", entry[c]) for c in range(3))
                if not (K.is_integer() and k <= K <= horizon):
                    raise _state_error(f"{w}: grid index {K!r} must be whole and in [{k}, {horizon}]")
                if not 0.0 <= theta < 1.0:
                    raise _state_error(f"{w}: fraction {theta!r} must be in [0, 1)")
                if not 0.0 <= v <= 1.0:
                    raise _state_error(f"{w}: command {v!r} must be in [0, 1]")
                if (K, theta) < last:
                    raise _state_error(f"{w} is earlier than the event before it")
                last = (K, theta)
                evs.append([K, theta, v])
            out_row.append(evs)
        events.append(out_row)
    return {"params": params, "h": h, "t_start": t_start, "t_now": t_now, "n": k, "x": x, "U": U, "cmd": cmd,
            "beta0": beta0, "events": events}  # fmt: skip


def _end_time(t_start: float, n: int, frac: float, h: float, t_end: float) -> float:
    """The new current time: exactly the grid instant when the end of the step was snapped to it."""
    return t_start + n * h if frac == 0.0 else t_end
