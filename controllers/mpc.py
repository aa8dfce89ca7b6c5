"""Multivariable model predictive control: dynamic matrix control with a QP solved by OSQP (paper Sec. 3.1).

The model is the step response ``a_ij(n)`` of Eq. 16a (output i, input j, n samples after a unit step).
Each sample k (Eq. 16-19):

1. **error feedback** (Eq. 18): ``e(k) = y(k) - y~(k|k-1)``; the stored prediction is corrected by
   ``H e(k)``, with ``h_t = [1, h_t, ..., h_t]`` per output;
2. **shift** (Eq. 19): ``y~_N0(k) = S [y~_N1(k-1) + H e(k)]`` (drop the past element, repeat the last one), the
   free response over the model horizon;
3. **optimisation**: minimise ``||R_w - y~_P0 - A du||_Q^2 + ||du||_R^2`` over the next M moves, with the
   dynamic matrix A of Eq. 16a, subject to opening bounds, opening-rate bounds and optional soft limits on
   the layer flows and on the whole-well flow (the safety pressure Pm becomes a lower bound on the whole-well
   flow through the wellhead curve). Without active constraints the solution is Eq. 16b,
   ``du* = L^T (A^T Q A + R)^-1 A^T Q (R_w - y~_P0)``: when that move satisfies every bound (checked
   exactly, every row of the QP with the slacks at zero) it is applied as it is and OSQP is not called
   (``qp_iter`` 0); otherwise the QP is solved;
4. **prediction update**: ``y~_N1(k) = y~_N0(k) + a_N du(k)`` with the move *actually applied*
   (:meth:`MPC.observe_applied`), which is what the fusion controller needs (Sec. 3.2).

The QP is set up once (fixed sparsity), warm-started, and only its linear term and bounds are updated each
sample. A solve that does not end ``solved`` is reported in :attr:`MPC.info` (``qp_status``,
``qp_fallback``) and replaced by a safe move: the closed-form move clipped into the hard bounds. Nothing
raises during a run.

**The solve is a pure function of the controller's state** (so that :meth:`MPC.get_state` /
:meth:`MPC.set_state` repeat a run bit for bit, also in a fresh controller). OSQP keeps between solves its
iterates ``(x, z, y)``, its step size rho (adapted during a solve, every 50 iterations, and kept for the next
solve), its settings and a factorisation that follows from rho and the bounds. The MPC therefore keeps the
last solution ``(x, y)``, rho and the polishing switch itself and hands them to OSQP before every solve
(``warm_start(x, y)``, which sets ``z = A x``; rho and the settings only when the solver's differ). The one
change to what OSQP would do on its own is ``z = A x`` instead of its last ``z`` iterate (they differ by the
primal residual, below the tolerance), and a solve whose solution is not finite restarts from zero (cold).
If the solver's rho cannot be read (an OSQP other than 1.x), adaptive rho is switched off (a fixed rho).

Units: outputs in m^3/h, inputs as opening fractions (0..1); Q per (m^3/h)^2, R per (unit opening)^2.
"""

from __future__ import annotations

import math
import operator
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from .base import (
    Controller,
    as_loop_vector,
    check_positive,
    check_range,
    per_loop,
    settings_from_dict,
    state_entries,
    state_info,
    state_number,
    state_vector,
)
from .exceptions import ControllerInputError, ControllerSettingsError, ControllerStateError
from .paper import PAPER_MPC

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["MPC", "MPCSettings", "dynamic_matrix"]

_INF = 1e30  # OSQP's infinity


@dataclass(frozen=True)
class MPCSettings:
    """Settings of the MIMO MPC (defaults: the paper's Table 2)."""

    prediction_horizon: int = PAPER_MPC["prediction_horizon"]
    """P, samples (Table 2: 25)."""
    control_horizon: int = PAPER_MPC["control_horizon"]
    """M, samples, 1 <= M <= P (Table 2: 1)."""
    q_weight: tuple[float, ...] | float = PAPER_MPC["q_weight"]
    """Error weights Q_i per output, per (m^3/h)^2 (Table 2), >= 0 and not all zero."""
    r_weight: tuple[float, ...] | float = PAPER_MPC["r_weight"]
    """Move weights R_j per input, per (unit opening)^2 (Table 2), >= 0."""
    correction: tuple[float, ...] | float = PAPER_MPC["correction"]
    """Correction coefficients h_i of Eq. 18, in [0, 1] (Table 2)."""
    model_horizon: int | None = None
    """Length of the step-response model, samples (>= P); None: until every step response has settled
    within 1e-5 of its final value (at most 2000)."""
    u_min: tuple[float, ...] | float = 0.0
    """Lower opening bound (hard), fraction."""
    u_max: tuple[float, ...] | float = 1.0
    """Upper opening bound (hard), fraction."""
    du_max: tuple[float, ...] | float = math.inf
    """Opening-rate bound (hard), fraction per sample; inf: none."""
    y_min: tuple[float, ...] | float | None = None
    """Soft lower limits of the layer flows over the prediction horizon, m^3/h; None: off."""
    y_max: tuple[float, ...] | float | None = None
    """Soft upper limits of the layer flows over the prediction horizon, m^3/h; None: off."""
    total_flow_min: float | None = None
    """Soft lower limit of the whole-well flow, m^3/h; None: off. The downhole pressure stays below a limit P
    exactly while the whole-well flow is above :func:`fmu_plant.hydraulics.flow_at_pressure` (in a scenario,
    ``total_flow_min = "Pm"`` sets it from the well's safety pressure)."""
    total_flow_max: float | None = None
    """Soft upper limit of the whole-well flow, m^3/h; None: off."""
    soft_weight: float = 1.0e4
    """Quadratic penalty of a soft-limit violation, per (m^3/h)^2 and horizon sample. A binding limit is then
    exceeded by about (its Lagrange multiplier) / (2 soft_weight), ~1e-4 m^3/h with the defaults. (A linear,
    exact penalty makes the QP degenerate and ADMM converge very slowly.)"""
    solver: str = "osqp"
    """"osqp": the constrained QP; "closed-form": Eq. 16b without any constraint (for linear analysis only, e.g.
    the optimal fusion weights on the nominal model; the output is still clipped to the opening bounds)."""
    eps_abs: float = 1e-8
    """OSQP absolute tolerance."""
    eps_rel: float = 1e-8
    """OSQP relative tolerance."""
    eps_active: float = 1e-5
    """OSQP tolerance when a limit is active; the polishing step then makes the solution exact."""
    max_iter: int = 10000
    """OSQP iteration limit per solve."""

    def __post_init__(self) -> None:
        for name in ("prediction_horizon", "control_horizon", "max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ControllerSettingsError(f"{name} must be an integer >= 1, got {v!r}")
        if self.control_horizon > self.prediction_horizon:
            raise ControllerSettingsError(
                f"control_horizon must be <= prediction_horizon ({self.prediction_horizon}), got {self.control_horizon}"
            )
        mh = self.model_horizon
        if mh is not None and (
            isinstance(mh, bool) or not isinstance(mh, int | np.integer) or mh < self.prediction_horizon
        ):
            raise ControllerSettingsError(
                f"model_horizon must be None or an integer >= prediction_horizon "
                f"({self.prediction_horizon}), got {mh!r}"
            )
        for name in ("q_weight", "r_weight", "correction", "u_min", "u_max"):
            object.__setattr__(self, name, per_loop(getattr(self, name), name))
        object.__setattr__(self, "du_max", _rate_bound(self.du_max))
        check_positive("q_weight", self.q_weight, strict=False)
        if all(x == 0 for x in (self.q_weight if isinstance(self.q_weight, tuple) else (self.q_weight,))):
            raise ControllerSettingsError(f"q_weight must not be all zero, got {self.q_weight!r}")
        check_positive("r_weight", self.r_weight, strict=False)
        check_range("correction", self.correction, 0.0, 1.0)
        check_range("u_min", self.u_min, 0.0, 1.0)
        check_range("u_max", self.u_max, 0.0, 1.0)
        for name in ("y_min", "y_max"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, per_loop(v, name))
        for name in ("total_flow_min", "total_flow_max"):
            v = getattr(self, name)
            if v is not None:
                x = per_loop(v, name)
                if isinstance(x, tuple):
                    raise ControllerSettingsError(f"{name} must be a number (the whole-well flow, m^3/h), got {v!r}")
                object.__setattr__(self, name, float(x))
        check_positive("soft_weight", self.soft_weight)
        if self.solver not in ("osqp", "closed-form"):
            raise ControllerSettingsError(f"solver must be 'osqp' or 'closed-form', got {self.solver!r}")
        check_positive("eps_abs", self.eps_abs)
        check_positive("eps_rel", self.eps_rel)
        check_positive("eps_active", self.eps_active)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "mpc") -> MPCSettings:
        """Settings from a scenario table (unknown keys rejected)."""
        return settings_from_dict(cls, {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}, where)


def _rate_bound(v: Any) -> tuple[float, ...] | float:
    """du_max: a positive number or inf, or a sequence of them."""
    vals = list(v) if isinstance(v, tuple | list | np.ndarray) else [v]
    try:
        out = [float(x) for x in vals]
    except (TypeError, ValueError):
        raise ControllerSettingsError(f"du_max must be > 0 (or inf), got {v!r}") from None
    if any(isinstance(x, bool | str) for x in vals) or not all(x > 0 for x in out):  # NaN fails x > 0
        raise ControllerSettingsError(f"du_max must be > 0 (or inf), got {v!r}")
    return tuple(out) if isinstance(v, tuple | list | np.ndarray) else out[0]


def _finite(v: np.ndarray) -> bool:
    """Every entry of ``v`` finite (a finite sum means that; an overflowing sum is checked entry by entry).

    A few values (a sample's) are summed as Python floats, which costs less than a NumPy reduction."""
    total = sum(v.tolist()) if v.size <= 64 else np.add.reduce(v)
    return math.isfinite(total) or bool(np.isfinite(v).all())


def _finite_both(x: np.ndarray, y: np.ndarray) -> bool:
    """:func:`_finite` of both (one sum of the two when they are short)."""
    if x.size + y.size <= 64 and math.isfinite(sum(x.tolist()) + sum(y.tolist())):
        return True
    return _finite(x) and _finite(y)


_clock = time.perf_counter  # the per-sample timings (qp_solve_us), bound once


def _float_copy(v: Any) -> np.ndarray | None:
    """A float array copy of a solver's vector (None stays None)."""
    if v is None:
        return None
    if type(v) is np.ndarray and v.dtype == np.float64:
        return v.copy()  # the usual case, without the conversion's dispatch
    return np.array(v, dtype=float)


def dynamic_matrix(a: np.ndarray, P: int, M: int) -> np.ndarray:
    """Dynamic matrix of Eq. 16a, shape (N_out P, N_in M).

    Block (i, j) is the P x M lower-triangular Toeplitz matrix with ``A_ij[p, m] = a_ij(p - m + 1)``
    (``a[i, j, p - m]`` 0-based) for p >= m. Rows are ordered output by output, columns input by input.

    Parameters
    ----------
    a : numpy.ndarray
        Step-response coefficients, shape (N_out, N_in, N_model): ``a[i, j, k]`` is output i's response to a unit
        step of input j after k + 1 samples (m^3/h per unit opening); N_model >= P.
    P : int
        Prediction horizon, samples.
    M : int
        Control horizon, moves (M <= P).

    Returns
    -------
    numpy.ndarray
        The dynamic matrix A, shape (N_out P, N_in M).
    """
    n_out, n_in, n_model = a.shape
    if n_model < P:
        raise ControllerSettingsError(f"step response has {n_model} coefficients, fewer than P = {P}")
    A = np.zeros((n_out * P, n_in * M))
    blocks = A.reshape(n_out, P, n_in, M)  # blocks[i, p, j, m] = A[i P + p, j M + m] (a view)
    for m in range(M):  # column m of every block: the coefficients from row m on (one copy per m)
        blocks[:, m:, :, m] = a[:, :, : P - m].transpose(0, 2, 1)
    return A


def _auto_model_horizon(a: np.ndarray, P: int, cap: int = 2000) -> int:
    """Smallest horizon >= P after which every step response stays within 1e-5 of its final value."""
    final = a[:, :, -1:]
    limit = 1e-5 * np.maximum(np.abs(final), 1e-12)
    n = 1
    end = a.shape[2]
    while end > 0:  # from the end, in chunks (small temporaries): the last sample that is off
        start = max(end - 128, 0)
        off = np.nonzero((np.abs(a[:, :, start:end] - final) > limit).any(axis=(0, 1)))[0]
        if off.size:
            n = start + int(off[-1]) + 2
            break
        end = start
    return int(min(max(n, P), cap, a.shape[2]))


class MPC(Controller):
    """MIMO DMC on OSQP. Build with :meth:`from_linear_model` or from step-response coefficients.

    Parameters
    ----------
    step_coefficients : ndarray, shape (N, N, n_model)
        ``a[i, j, n-1] = a_ij(n)``, change of output i (m^3/h) n samples after a unit step of input j. Must be
        long enough for the model horizon (the last coefficient is taken as the final value).
    te : float
        Sampling period, s.
    settings : MPCSettings
    """

    kind = "mpc"
    #: apply the closed form without calling OSQP when it satisfies every bound (False: OSQP solves every sample,
    #: as before that shortcut; the golden tests compare that path with the reference of the earlier code)
    _closed_form_when_inactive = True

    def __init__(self, step_coefficients: np.ndarray, te: float, settings: MPCSettings | None = None) -> None:
        s = settings or MPCSettings()
        a = np.asarray(step_coefficients, dtype=float)
        if a.ndim != 3 or a.shape[0] != a.shape[1]:
            raise ControllerSettingsError(f"step_coefficients must have shape (N, N, n), got {a.shape}")
        if not _finite(a.reshape(-1)):
            raise ControllerSettingsError("step_coefficients must be finite")
        n = a.shape[0]
        super().__init__(n, te, as_loop_vector("u_min", s.u_min, n), as_loop_vector("u_max", s.u_max, n))
        if np.any(self.u_min >= self.u_max):
            raise ControllerSettingsError(f"u_min must be < u_max, got {self.u_min.tolist()} and {self.u_max.tolist()}")
        self.settings = s
        P, M = s.prediction_horizon, s.control_horizon
        Nm = s.model_horizon or _auto_model_horizon(a, P)
        if a.shape[2] < Nm:
            raise ControllerSettingsError(
                f"model_horizon {Nm} needs {Nm} step coefficients, the model has {a.shape[2]}"
            )
        self.P, self.M, self.Nm = P, M, Nm
        self.a = a[:, :, :Nm].copy()
        self.q = as_loop_vector("q_weight", s.q_weight, n)
        self.r = as_loop_vector("r_weight", s.r_weight, n)
        self.h = as_loop_vector("correction", s.correction, n)
        self.du_max = as_loop_vector("du_max", np.minimum(s.du_max, _INF), n)
        self.y_min = None if s.y_min is None else as_loop_vector("y_min", s.y_min, n)
        self.y_max = None if s.y_max is None else as_loop_vector("y_max", s.y_max, n)
        # --- fixed matrices (Eq. 16a, 16c) ----------------------------------------------------------
        self.A = dynamic_matrix(self.a, P, M)
        self._Qdiag = np.repeat(self.q, P)
        self._Rdiag = np.repeat(self.r, M)
        AtQ = self.A.T * self._Qdiag
        self._Hess = AtQ @ self.A + np.diag(self._Rdiag)
        self._AtQ = AtQ
        self._AtQm2 = -2.0 * AtQ  # the QP's linear term -2 A^T Q dev in one product (x -2 is exact)
        try:
            self._K = np.linalg.solve(self._Hess, AtQ)  # (A^T Q A + R)^-1 A^T Q, Eq. 16b
        except np.linalg.LinAlgError:
            raise ControllerSettingsError(
                "A^T Q A + R is singular: give every input a move weight r_weight > 0 or a loop with q_weight > 0"
            ) from None
        # a_N of Eq. 19: prediction update over the model horizon, (n*Nm, n)
        self._aN = self.a.transpose(0, 2, 1).reshape(n * Nm, n)
        # cumulative-sum matrix: u(k + l) = u(k - 1) + sum_{m <= l} du(k + m)
        self._T = np.kron(np.eye(n), np.tril(np.ones((M, M))))
        self._closed_form = s.solver == "closed-form"
        self._per_loop = np.empty((n, 5))  # the per-loop info entries of a sample
        # S of Eq. 19 as indices into the stored prediction: y~(k + 1 .. k + Nm - 1), then y~(k + Nm - 1) again
        self._shift = (np.arange(n)[:, None] * Nm + np.minimum(np.arange(1, Nm + 1), Nm - 1)[None, :]).reshape(-1)
        self._loop_shape = (n,)  # the shape of y and r
        self._loop_of = np.repeat(np.arange(n), Nm)  # the loop of every prediction element
        self._loop_of_P = np.repeat(np.arange(n), P)  # the loop of every element of the first P
        self._first_P = (np.arange(n)[:, None] * Nm + np.arange(P)[None, :]).reshape(-1)  # the first P of each loop
        self._scalar_rows = False  # set by _step_buffers when every QP row is one move (see _finish_scalar)
        if not self._closed_form:
            self._build_qp()
            self._step_buffers()
        #: names of the ``info`` entries, in this order (the values follow them every sample)
        per = ("u_m", "du_cf", "err", "y_next", "y_end")
        loops = (f"{name}[{i + 1}]" for i in range(n) for name in per)
        self._info_keys = ("qp_status", "qp_iter", "qp_solve_us", "qp_fallback", "qp_active", *loops)
        self._ready = False

    @classmethod
    def from_linear_model(cls, model: Any, settings: MPCSettings | None = None) -> MPC:
        """Design on a :class:`fmu_plant.linear.LinearModel` (its step response and sampling period)."""
        s = settings or MPCSettings()
        return cls(model.step_coefficients(s.model_horizon or 2000), model.te, s)

    # ------------------------------------------------------------------------------------------------
    def _build_qp(self) -> None:
        """Set the QP up once. Variables: the moves du (N M) and one slack per soft-limit row.

        Rows: rate bounds on du, opening bounds on the cumulative moves, then the enabled soft limits
        ``G du + s >= b`` (lower) or ``G du - s <= b`` (upper), and ``s >= 0``. One slack per row (rather than
        one per output) keeps the rows independent, which ADMM needs to converge quickly.
        """
        # osqp and scipy.sparse are imported with the first QP, not with the settings: a scenario's checks import
        # the settings classes and must not wait for the solver
        import osqp
        import scipy.sparse as sp

        self._solved_codes = (
            int(osqp.SolverStatus.OSQP_SOLVED),
            int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE),
        )
        n, P = self.n_loops, self.P
        nu = n * self.M
        s = self.settings
        # whole-well flow over the horizon (n >= 1 terms: never the sum's start value 0)
        Asum = cast(np.ndarray, sum(self.A[i * P : (i + 1) * P] for i in range(n)))
        # (name, G, sign): sign +1 for a lower limit, -1 for an upper limit
        blocks: list[tuple[str, np.ndarray, float]] = []
        if self.y_min is not None:
            blocks.append(("y_min", self.A, 1.0))
        if self.y_max is not None:
            blocks.append(("y_max", self.A, -1.0))
        if s.total_flow_min is not None:
            blocks.append(("Q_min", Asum, 1.0))
        if s.total_flow_max is not None:
            blocks.append(("Q_max", Asum, -1.0))
        # rows no move can influence (inside the dead time) carry no decision and are left out
        keep_y = np.any(self.A != 0, axis=1)
        keep_Q = np.any(Asum != 0, axis=1)
        blocks = [(name, G[keep_y if G is self.A else keep_Q], sign) for name, G, sign in blocks]
        self._keep = {"y_min": keep_y, "y_max": keep_y, "Q_min": keep_Q, "Q_max": keep_Q}
        self._soft_blocks = [(name, G.shape[0], sign) for name, G, sign in blocks]
        n_slack = sum(G.shape[0] for _, G, _ in blocks)
        self._n_slack = n_slack
        nx = nu + n_slack
        # hard rows: every move (rate bound; the first move also carries the opening bound, so the two never
        # appear as duplicate rows, which stalls ADMM), and the cumulative openings of the later moves
        later = np.nonzero(np.tile(np.arange(self.M) >= 1, n))[0]
        self._later_rows = later
        rows = [
            sp.eye(nu, nx, format="csc"),
            sp.hstack([sp.csc_matrix(self._T[later]), sp.csc_matrix((later.size, n_slack))]),
        ]
        col = 0
        for _, G, sign in blocks:
            k = G.shape[0]
            E = sp.csc_matrix((np.full(k, sign), (np.arange(k), col + np.arange(k))), shape=(k, n_slack))
            rows.append(sp.hstack([sp.csc_matrix(G), E]))
            col += k
        if n_slack:
            rows.append(sp.hstack([sp.csc_matrix((n_slack, nu)), sp.eye(n_slack)]))
        Acon = sp.vstack(rows, format="csc")
        self._Acon = Acon
        self._polishing = False
        Hq = np.zeros((nx, nx))
        Hq[:nu, :nu] = 2.0 * self._Hess
        Hq[nu:, nu:] = 2.0 * s.soft_weight * np.eye(n_slack)
        self._q_slack = np.zeros(n_slack)
        self._nx, self._nu = nx, nu
        self._n_con = Acon.shape[0]
        self._qp = osqp.OSQP()
        self._qp.setup(
            P=sp.triu(sp.csc_matrix(Hq), format="csc"),
            q=np.zeros(nx),
            A=Acon,
            l=np.full(self._n_con, -_INF),
            u=np.full(self._n_con, _INF),
            verbose=False,
            warm_starting=True,
            polishing=False,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
            check_termination=5,
        )
        if self._solver_rho() is None:  # rho cannot be read back: keep it fixed so the solve stays reproducible
            self._qp.update_settings(adaptive_rho=0)
        # what the next solve starts from (see the module docstring): last solution, rho
        self._ws_x = np.zeros(nx)
        self._ws_y = np.zeros(self._n_con)
        self._rho = float(self._qp.settings.rho)

    def _solver_rho(self) -> float | None:
        """The step size rho OSQP will start the next solve with (OSQP 1.x), or None if it cannot be read."""
        get = getattr(getattr(self._qp, "_solver", None), "get_settings", None)
        try:
            return None if get is None else float(get().rho)
        except (AttributeError, TypeError, ValueError):
            return None

    def _prepare_solver(self) -> None:
        """Give OSQP the MPC's rho and polishing settings (only where they differ from the solver's)."""
        current = self._solver_rho()
        if current is not None and current != self._rho:
            self._qp.update_settings(rho=self._rho)
        self._rho_synced = True

    def _soft_bound(self, name: str, free: np.ndarray) -> np.ndarray:
        """Bound ``b`` of the soft-limit rows ``name`` for the free response ``free`` (N, P), before ``keep``."""
        if name in ("y_min", "y_max"):
            limit = self.y_min if name == "y_min" else self.y_max
            if limit is None:  # only an enabled limit has rows
                raise ControllerSettingsError(f"internal: MPC soft limit {name} has constraint rows but is not set")
            return (limit[:, None] - free).reshape(-1)
        if name == "Q_min":
            return self.settings.total_flow_min - free.sum(axis=0)
        return self.settings.total_flow_max - free.sum(axis=0)

    def _step_buffers(self) -> None:
        """Index arrays and buffers of the per-sample QP update (filled in place every sample)."""
        n, M, nu = self.n_loops, self.M, self.n_loops * self.M
        self._first_moves = np.arange(n) * M
        self._du_rep = np.repeat(self.du_max, M)
        self._neg_du_rep = -self._du_rep
        self._later_loops = self._later_rows // M  # the loop of each later-move row
        self._n_hard = nu + self._later_rows.size
        self._qvec = np.zeros(self._nx)  # the slacks' linear cost is zero
        self._l_vec = np.empty(self._n_con)
        self._u_vec = np.empty(self._n_con)
        self._soft_rows = []
        start = self._n_hard
        for name, k, sign in self._soft_blocks:
            rows = slice(start, start + k)
            if sign > 0:
                self._u_vec[rows] = _INF
            else:
                self._l_vec[rows] = -_INF
            keep = self._keep[name]
            self._soft_rows.append((name, rows, slice(None) if keep.all() else np.nonzero(keep)[0], sign))
            start += k
        self._zero_y = np.zeros(self._n_con)  # the multipliers of a solution without active rows
        self._l_vec[start:] = 0.0  # s >= 0
        self._u_vec[start:] = _INF
        # the constraint rows applied to the moves alone (the slacks at zero): the active-set check
        self._Acon_du = self._Acon[:, :nu].toarray()
        solver = getattr(self._qp, "_solver", None)
        ok = all(callable(getattr(solver, m, None)) for m in ("update_data_vec", "warm_start", "solve"))
        self._osqp_solver = solver if ok and hasattr(solver, "info") and hasattr(solver, "solution") else None
        self._solved_float = float(self._solved_codes[0])
        self._rho_synced = False
        # every row one move (M = 1, no soft limit): the per-sample bounds on Python floats (_finish_scalar)
        self._scalar_rows = M == 1 and not self._soft_rows and self._n_con == nu == self._nx
        self._row_limits = tuple(
            v.tolist() for v in (self._du_rep, self._neg_du_rep, np.asarray(self.u_min), np.asarray(self.u_max))
        )
        # the info of _finish_scalar: [5 head values, u_m (N), du_cf (N), err (N), (y_next, y_end) of each loop]
        # in the order of _info_keys
        ends = np.stack([np.arange(n) * self.P, np.arange(n) * self.P + self.P - 1], axis=1).reshape(-1)
        self._ends = ends  # y_next, y_end of every loop in the planned outputs (N P): the first and the last
        order = [0, 1, 2, 3, 4]
        for i in range(n):
            order += [5 + i, 5 + n + i, 5 + 2 * n + i, 5 + 3 * n + 2 * i, 5 + 3 * n + 2 * i + 1]
        self._info_order = operator.itemgetter(*order)

    # ------------------------------------------------------------------------------------------------
    def reset(self, u0, y0) -> None:
        u0 = self._clip(self._vector("u0", u0))
        y0 = self._vector("y0", y0)
        self._u_applied = u0.copy()
        self._pred = np.repeat(y0, self.Nm)  # y~_N1: prediction of y(k .. k + Nm - 1), no move yet
        self._free = self._pred.copy()
        self._planned = np.repeat(y0[:, None], self.P, axis=1)
        self._u_m = u0.copy()
        self._ready = True
        self._info = {}

    def _hard_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Bounds of the hard rows: (move_lo, move_hi) of every move, (cum_lo, cum_hi) of the later moves."""
        lo_u = self.u_min - self._u_applied
        hi_u = self.u_max - self._u_applied
        first = self._first_moves  # the first move of every input carries its opening bound
        move_lo = self._neg_du_rep.copy()
        move_hi = self._du_rep.copy()
        move_lo[first] = np.maximum(move_lo[first], lo_u)
        move_hi[first] = np.minimum(move_hi[first], hi_u)
        np.minimum(move_lo, move_hi, out=move_lo)  # an input applied outside its limits: move back as far as allowed
        return move_lo, move_hi, lo_u[self._later_loops], hi_u[self._later_loops]

    def step(self, t: float, y: ArrayLike, r: ArrayLike) -> np.ndarray:  # noqa: ARG002 - the Controller interface
        if not self._ready:
            raise ControllerInputError("MPC.step called before reset(u0, y0)")
        # the usual call (two vectors of N finite numbers) checked at once; anything else by _vector, which
        # says what is wrong
        try:
            yv, rv = np.array(y, dtype=float), np.array(r, dtype=float)
        except (TypeError, ValueError):
            return self._step(self._vector("y", y), self._vector("r", r))
        if yv.shape == rv.shape == self._loop_shape and math.isfinite(sum(yv.tolist()) + sum(rv.tolist())):
            return self._step(yv, rv)  # (a finite sum: every value finite)
        return self._step(self._vector("y", y), self._vector("r", r))

    def _step(self, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """:meth:`step` with ``y`` and ``r`` already checked (float vectors of N finite values)."""
        if not self._ready:
            raise ControllerInputError("MPC.step called before reset(u0, y0)")
        Nm = self.Nm
        # 1-2. error feedback (Eq. 18) and shift (Eq. 19): y~_N0 = S [y~_N1 + H e], h_t = [1, h, ..., h]
        pred = self._pred
        e = y - pred[::Nm]
        # the shift S as one gather (every element one place on, the last repeated; Nm = 1: the element itself),
        # then the correction: the corrected first element is the one S drops
        # (flat vectors and gathers by precomputed indices: a broadcast over the (N, Nm) view costs more)
        flat = pred[self._shift]
        flat += (self.h * e if Nm > 1 else e)[self._loop_of]
        self._free = flat
        free_P = flat[self._first_P]  # y~_P0, loop by loop (N P), contiguous
        # 3. optimisation: closed form (Eq. 16b) and the constrained QP
        dev = r[self._loop_of_P] - free_P  # R_w - y~_P0
        du_cf = self._K @ dev
        if self._scalar_rows:  # one move per input, no soft limit: the bounds and the check on Python floats
            return self._finish_scalar(free_P, e, dev, du_cf)
        n, P, M = self.n_loops, self.P, self.M
        free_P = free_P.reshape(n, P)
        if self._closed_form:
            du, status, iters, solve_us, ok, active = du_cf, 0, 0, 0.0, True, False
            self._status_text = "closed form"
        else:
            du, status, iters, solve_us, ok, active = self._solve_qp(dev, du_cf, free_P)
        first = du[::M] if M > 1 else du
        du_cf_first = du_cf[::M] if M > 1 else du_cf
        u_m = np.minimum(np.maximum(self._u_applied + first, self.u_min), self.u_max)
        self._u_m = u_m
        planned = free_P + (self.A @ du).reshape(n, P)
        self._planned = planned
        # 4. prediction update, assuming u_m is applied (observe_applied corrects it)
        self._commit(u_m)
        per_loop = self._per_loop  # read out by tolist() below: reused every sample
        per_loop[:, 0] = u_m
        per_loop[:, 1] = du_cf_first
        per_loop[:, 2] = e
        per_loop[:, 3] = planned[:, 0]
        per_loop[:, 4] = planned[:, -1]
        values = [float(status), float(iters), solve_us, 0.0 if ok else 1.0, 1.0 if active else 0.0]
        values += per_loop.reshape(-1).tolist()
        self._info = dict(zip(self._info_keys, values, strict=True))
        return u_m.copy()

    def _finish_scalar(self, free_P: np.ndarray, e: np.ndarray, dev: np.ndarray, du_cf: np.ndarray) -> np.ndarray:
        """Steps 3-4 of :meth:`_step` when every QP row is one move (M = 1, no soft limit; the usual case).

        The same numbers as the array code (every bound, the check and the clipped opening are the same IEEE
        operations, element by element), on the N Python floats of each vector: for a few loops a NumPy call
        costs more than the arithmetic. The opening of the closed form is clipped in the same pass as the
        check (it is the opening whenever the check passes).
        """
        t0 = _clock()
        ua = self._u_applied.tolist()
        d = du_cf.tolist()
        u_l = []
        inside = self._closed_form_when_inactive
        for a, x, dm, ndm, umn, umx in zip(ua, d, *self._row_limits, strict=True) if inside else ():
            h = umx - a
            h = dm if dm < h else h  # np.minimum(du_max, u_max - u)
            lo_j = umn - a
            lo_j = ndm if ndm > lo_j else lo_j  # np.maximum(-du_max, u_min - u)
            lo_j = h if h < lo_j else lo_j  # an input applied outside its limits: move back as far as allowed
            if not (lo_j <= x <= h):  # NaN: outside
                inside = False
                break
            v = a + x  # the opening of this move, clipped into its limits (the opening if every move is inside)
            v = umn if umn > v else v
            u_l.append(umx if umx < v else v)
        if inside:  # the closed form is the QP's solution (see _closed_form_solution)
            self._ws_x = du_cf  # no slacks: the moves are the QP's variables (du_cf is not changed later)
            self._ws_y = self._zero_y  # never changed in place: every solve replaces it
            self._status_text = "solved"
            du = du_cf
            head = [self._solved_float, 0.0, (_clock() - t0) * 1e6, 0.0, 0.0]
        else:
            lo, hi = [], []  # the bounds of every move, as in the check above
            active = False  # a move outside its bounds by more than rounding (see _solve_qp)
            for a, x, dm, ndm, umn, umx in zip(ua, d, *self._row_limits, strict=True):
                h = umx - a
                h = dm if dm < h else h
                lo_j = umn - a
                lo_j = ndm if ndm > lo_j else lo_j
                lo_j = h if h < lo_j else lo_j
                lo.append(lo_j)
                hi.append(h)
                if x < lo_j - 1e-12 or x > h + 1e-12:
                    active = True
            du, status, iters, solve_us, ok, active = self._solve_scalar(dev, du_cf, lo, hi, active)
            head = [float(status), float(iters), solve_us, 0.0 if ok else 1.0, 1.0 if active else 0.0]
            u_l = []
            for a, x, umn, umx in zip(ua, du.tolist(), self._row_limits[2], self._row_limits[3], strict=True):
                v = a + x
                v = umn if umn > v else v
                u_l.append(umx if umx < v else v)
        # the prediction update assuming the opening is applied (step 4), the planned outputs
        u_m = np.array(u_l)
        u_prev = self._u_applied
        pred = self._aN @ (u_m - u_prev)  # the applied move: the same subtraction as element by element
        pred += self._free
        self._pred = pred
        self._u_m = u_m  # never changed in place (every sample replaces it): shared with _u_applied
        self._u_applied_before = u_prev
        self._u_applied = u_m
        planned = self.A @ du
        planned += free_P  # free_P + A du (the sum in either order: the same numbers)
        self._planned = planned.reshape(self.n_loops, self.P)
        # the info values: head, then u_m, du_cf, err, y_next, y_end of loop 1, of loop 2, ... (one gather)
        self._info = dict(
            zip(
                self._info_keys,
                self._info_order([*head, *u_l, *d, *e.tolist(), *planned[self._ends].tolist()]),
                strict=True,
            )
        )
        return u_m.copy()

    def _solve_scalar(self, dev: np.ndarray, du_cf: np.ndarray, lo: list, hi: list, active: bool):
        """:meth:`_solve_qp` for the rows of :meth:`_finish_scalar` (bounds as lists, ``active`` found with them):
        OSQP, as there."""
        l_vec, u_vec = self._l_vec, self._u_vec
        l_vec[:] = lo  # within +-_INF (du_max is capped at _INF)
        u_vec[:] = hi
        np.dot(self._AtQm2, dev, out=self._qvec)  # -2 A^T Q dev (the factor exact: a power of two)
        if active != self._polishing:
            self._set_polishing(active)
        return self._run_osqp(du_cf, l_vec, u_vec, active)

    def _solve_qp(self, dev: np.ndarray, du_cf: np.ndarray, free: np.ndarray):
        """Update and solve the QP; returns (du, status, iterations, solve time us, solved?, limit active?).

        When the unconstrained optimum satisfies every bound, it is returned without calling OSQP
        (:meth:`_closed_form_solution`)."""
        t0 = time.perf_counter()
        nu = self._nu
        l_vec, u_vec = self._l_vec, self._u_vec
        if self.M == 1:  # every move is a first move: its rate bound and its opening bound, in place
            du_lo, du_hi = l_vec[:nu], u_vec[:nu]
            np.maximum(self._neg_du_rep, np.subtract(self.u_min, self._u_applied, out=du_lo), out=du_lo)
            np.minimum(self._du_rep, np.subtract(self.u_max, self._u_applied, out=du_hi), out=du_hi)
            np.minimum(du_lo, du_hi, out=du_lo)  # an input applied outside its limits: move back as far as allowed
        else:
            du_lo, du_hi, lo_u, hi_u = self._hard_bounds()
            l_vec[:nu], u_vec[:nu] = du_lo, du_hi
            l_vec[nu : self._n_hard], u_vec[nu : self._n_hard] = lo_u, hi_u
        for name, rows, keep, sign in self._soft_rows:
            b = self._soft_bound(name, free)[keep]
            if sign > 0:
                l_vec[rows] = b
            else:
                u_vec[rows] = b
        if self._soft_rows:  # the hard rows' bounds are within +-_INF already (du_max is capped at _INF)
            np.maximum(l_vec, -_INF, out=l_vec)
            np.minimum(u_vec, _INF, out=u_vec)
        # The unconstrained optimum (Eq. 16b) with every slack at zero: if it satisfies every row exactly (no
        # tolerance), it is the QP's solution (the QP's cost is the unconstrained one plus the slacks' penalty,
        # zero there), so OSQP is not called.
        Ax = du_cf if self._n_con == nu else self._Acon_du @ du_cf  # the rows are the moves themselves, or not
        if self._closed_form_when_inactive and (Ax >= l_vec).all() and (Ax <= u_vec).all():  # NaN: False
            return self._closed_form_solution(du_cf, t0)
        if not self._soft_rows:
            np.maximum(l_vec, -_INF, out=l_vec)
            np.minimum(u_vec, _INF, out=u_vec)
        qvec = self._qvec
        np.multiply(self._AtQ @ dev, -2.0, out=qvec[:nu])
        # Does the unconstrained optimum violate a limit by more than rounding? Then the optimum has an active
        # set and OSQP's polishing step (exact solution of the active set's KKT system) is switched on;
        # otherwise plain ADMM converges in a few warm-started iterations.
        active = bool((Ax < l_vec - 1e-12).any() or (Ax > u_vec + 1e-12).any())
        if active != self._polishing:
            self._set_polishing(active)
        return self._run_osqp(du_cf, du_lo, du_hi, active)

    def _run_osqp(self, du_cf: np.ndarray, du_lo: np.ndarray, du_hi: np.ndarray, active: bool):
        """Hand the updated vectors and the MPC's warm start to OSQP, solve, keep what the next solve starts from."""
        qvec, l_vec, u_vec, nu = self._qvec, self._l_vec, self._u_vec, self._nu
        solver = self._osqp_solver
        if solver is None:  # not OSQP 1.x's extension: its Python interface
            self._qp.update(q=qvec, l=l_vec, u=u_vec)
        else:
            solver.update_data_vec(q=qvec, l=l_vec, u=u_vec)
        if not self._rho_synced:
            self._prepare_solver()
        # the solve starts from the MPC's state only
        (self._qp if solver is None else solver).warm_start(self._ws_x, self._ws_y)
        if solver is None:
            t0 = time.perf_counter()
            res = self._qp.solve(raise_error=False)  # status checked here, never an exception mid-run
            solve_us = (time.perf_counter() - t0) * 1e6
            info, sol_x, sol_y = res.info, res.x, res.y
        else:
            t0 = time.perf_counter()
            solver.solve()  # status checked here, never an exception mid-run
            solve_us = (time.perf_counter() - t0) * 1e6
            info, sol = solver.info, solver.solution
            sol_x, sol_y = sol.x, sol.y
        status = int(info.status_val)
        x_all, y_all = _float_copy(sol_x), _float_copy(sol_y)
        if x_all is not None and y_all is not None and _finite_both(x_all, y_all):
            finite_all = True
            self._ws_x, self._ws_y = x_all, y_all
        else:  # nothing usable to start from: the next solve starts cold
            finite_all = False
            self._ws_x, self._ws_y = np.zeros(self._nx), np.zeros(self._n_con)
        if self._rho_synced and getattr(info, "rho_updates", None) == 0:
            pass  # rho was the MPC's before the solve and did not change during it
        else:
            rho = self._solver_rho()
            self._rho = self._rho if rho is None else rho
            self._rho_synced = rho is not None
        x = None if x_all is None else x_all[:nu]
        if x is not None and not (finite_all or _finite(x)):
            x = None  # not finite: no usable iterate
        solved = status in self._solved_codes
        ok = x is not None and solved
        self._status_text = str(info.status)
        if x is not None and solved:
            du = x
        else:  # safe move: the last iterate (or the closed form) clipped into the bounds of every move
            du = np.clip(du_cf if x is None else x, du_lo, du_hi)
        return du, status, int(info.iter), solve_us, ok, active

    def _closed_form_solution(self, du_cf: np.ndarray, t0: float):
        """The QP's solution when no bound is active: the closed form (Eq. 16b) itself, exact.

        OSQP would return it to its tolerance (``eps_abs``, ``eps_rel``) after some iterations; here it is
        taken as it is, reported as solved with 0 iterations, and kept as the next solve's warm start with
        zero multipliers (the KKT point of a problem without active rows). ``qp_solve_us`` is the time from the
        start of the QP update to here.
        """
        if self._nx == self._nu:  # no slacks: the moves are the QP's variables (du_cf is not changed later)
            self._ws_x = du_cf
        else:
            self._ws_x = np.zeros(self._nx)
            self._ws_x[: self._nu] = du_cf
        self._ws_y = self._zero_y  # never changed in place: every solve replaces it
        self._status_text = "solved"
        return du_cf, self._solved_codes[0], 0, (time.perf_counter() - t0) * 1e6, True, False

    def _set_polishing(self, on: bool) -> None:
        """Polishing (and the tolerances that go with it) on when a limit is active, off otherwise."""
        eps = self.settings.eps_active if on else self.settings.eps_abs
        eps_r = self.settings.eps_active if on else self.settings.eps_rel
        self._qp.update_settings(polishing=on, eps_abs=eps, eps_rel=eps_r)
        self._polishing = on
        self._rho_synced = False  # the solver's rho is checked again before the next solve

    def _commit(self, u_applied: np.ndarray) -> None:
        du_applied = u_applied - self._u_applied
        self._pred = self._free + self._aN @ du_applied
        self._u_applied_before = self._u_applied
        self._u_applied = u_applied.copy()

    def observe_applied(self, u) -> None:
        """Correct the prediction with the input really applied at this sample (instead of the MPC's own)."""
        u = self._vector("u", u)
        self._u_applied = self._u_applied_before
        self._commit(u)

    # ------------------------------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Prediction, free response, planned outputs, last applied input and proposal, ``info``, and the
        solver's state that later solutions depend on (last solution ``x``, ``y``, rho, polishing switch)."""

        def arr(name: str) -> list | None:
            v = getattr(self, name, None)
            return None if v is None or not self._ready else v.tolist()

        qp = None
        if self.settings.solver == "osqp":
            qp = {"x": self._ws_x.tolist(), "y": self._ws_y.tolist(), "rho": self._rho, "polishing": self._polishing}
        return {
            "kind": self.kind,
            "ready": self._ready,
            "pred": arr("_pred"),
            "free": arr("_free"),
            "planned": arr("_planned"),
            "u_applied": arr("_u_applied"),
            "u_applied_before": arr("_u_applied_before"),
            "u_m": arr("_u_m"),
            "status_text": getattr(self, "_status_text", None),
            "info": dict(self._info),
            "qp": qp,
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`get_state` into this MPC (same settings and model: the shapes are checked).

        Everything is validated before anything changes; the solver gets the saved rho and polishing switch.
        """
        keys = ("ready", "pred", "free", "planned", "u_applied", "u_applied_before", "u_m", "status_text", "info")
        st = state_entries("MPC state", state, self.kind, (*keys, "qp"))
        n, P, Nm = self.n_loops, self.P, self.Nm
        ready = st["ready"]
        if not isinstance(ready, bool):
            raise ControllerStateError(f"MPC state ready must be true or false, got {ready!r}")
        new: dict[str, Any] = {"_ready": ready}
        shapes: dict[str, int | tuple[int, ...]] = {
            "_pred": n * Nm,
            "_free": n * Nm,
            "_planned": (n, P),
            "_u_applied": n,
            "_u_m": n,
        }
        for attr, shape in shapes.items():
            key = attr[1:]
            if ready:
                new[attr] = state_vector(f"MPC state {key}", st[key], shape)
            elif st[key] is not None:
                raise ControllerStateError(f"MPC state {key} must be null before reset, got a value")
        new["_u_applied_before"] = state_vector("MPC state u_applied_before", st["u_applied_before"], n, True)
        if st["status_text"] is not None and not isinstance(st["status_text"], str):
            raise ControllerStateError("MPC state status_text must be a string or null")
        info = state_info("MPC state info", st["info"])
        qp = st["qp"]
        if self.settings.solver == "osqp":
            if not isinstance(qp, Mapping) or set(qp) != {"x", "y", "rho", "polishing"}:
                raise ControllerStateError("MPC state qp must hold the solver's x, y, rho and polishing")
            ws_x = state_vector("MPC state qp.x", qp["x"], self._nx)
            ws_y = state_vector("MPC state qp.y", qp["y"], self._n_con)
            rho = state_number("MPC state qp.rho", qp["rho"])
            if not rho > 0:
                raise ControllerStateError(f"MPC state qp.rho must be > 0, got {rho!r}")
            if not isinstance(qp["polishing"], bool):
                raise ControllerStateError("MPC state qp.polishing must be true or false")
        elif qp is not None:
            raise ControllerStateError("MPC state qp must be null for the closed-form solver")
        # --- valid: apply -------------------------------------------------------------------------------
        for attr in ("_pred", "_free", "_planned", "_u_applied", "_u_m", "_u_applied_before"):
            if attr in new and new[attr] is not None:
                setattr(self, attr, new[attr])
            elif hasattr(self, attr):
                delattr(self, attr)
        self._ready = ready
        if st["status_text"] is None:
            self.__dict__.pop("_status_text", None)
        else:
            self._status_text = st["status_text"]
        self._info = info
        if self.settings.solver == "osqp":
            self._ws_x, self._ws_y, self._rho = ws_x, ws_y, rho
            self._set_polishing(qp["polishing"])
            self._prepare_solver()

    @property
    def planned_outputs(self) -> np.ndarray:
        """Outputs planned at the last step, y~(k+1 .. k+P), shape (N, P), m^3/h."""
        return self._planned.copy()

    @property
    def applied_input(self) -> np.ndarray:
        """The openings the prediction was last updated with (the MPC's own, or those given to
        :meth:`observe_applied`), fraction."""
        if not self._ready:
            raise ControllerInputError("MPC.applied_input read before reset(u0, y0)")
        return self._u_applied.copy()

    @property
    def prediction(self) -> np.ndarray:
        """The stored prediction y~_N1 made at the last step for y(k+1 .. k+Nm) (after :meth:`reset`: y0 repeated),
        shape (N, Nm), m^3/h. The next :meth:`step` corrects it with the measured flows (Eq. 18)."""
        if not self._ready:
            raise ControllerInputError("MPC.prediction read before reset(u0, y0)")
        return self._pred.reshape(self.n_loops, self.Nm).copy()

    def seed_prediction(self, prediction) -> None:
        """Replace the stored prediction (shape (N, Nm), m^3/h) after :meth:`reset`, e.g. to start from a known free
        response, or to continue a prediction computed elsewhere. The opening last applied is unchanged."""
        if not self._ready:
            raise ControllerInputError("MPC.seed_prediction called before reset(u0, y0)")
        try:
            p = np.array(prediction, dtype=float)
        except (TypeError, ValueError):
            raise ControllerInputError(f"prediction must be numbers of shape ({self.n_loops}, {self.Nm})") from None
        if p.shape != (self.n_loops, self.Nm):
            raise ControllerInputError(f"prediction must have shape ({self.n_loops}, {self.Nm}), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ControllerInputError("prediction must be finite")
        self._pred = p.reshape(-1)

    @property
    def free_response(self) -> np.ndarray:
        """Free response y~_N0(k) at the last step (no further moves), shape (N, Nm), m^3/h."""
        return self._free.reshape(self.n_loops, self.Nm).copy()

    @property
    def proposed_input(self) -> np.ndarray:
        """The MPC's own opening u_m of the last step (before any fusion)."""
        return self._u_m.copy()

    @property
    def qp_status(self) -> str:
        """OSQP status text of the last solve."""
        return getattr(self, "_status_text", "not solved yet")

    def closed_form_move(self, free_P: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Eq. 16b for a given free response (N*P) and set-points (N): the first move of every input."""
        du = self._K @ (np.repeat(np.asarray(r, float), self.P) - np.asarray(free_P, float))
        return du.reshape(self.n_loops, self.M)[:, 0]
