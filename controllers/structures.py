"""Design models of the paper's cascade and fusion (Sec. 3.2, Eq. 22-24a, Figs. 6-7): what the MPC is designed on.

In both structures the MPC's output ``u_M`` drives decoupled PID inner loops, so the MPC is designed on the
plant *together with* those loops, not on the plant alone.

**How u_M is read.** ``u_M`` is in opening units (fraction), the unit of the generalized system's input
(Eq. 23c: ``u = beta``, the nozzle's "flow ratio" of Sec. 2.2, Eq. 11 and 15f, i.e. its relative opening):

* the *direct branch* applies ``u_M`` as the openings (Eq. 22: the MPC part "is applied directly to the
  object", no decoupler);
* the *cascade branch* gives its PID loops the set-points ``r_c = q_bar + S (u_M - beta_bar)``, the flows
  the openings ``u_M`` give in the linear design model. With ``setpoint_map = "full"`` (default) ``S = G``, the
  plant's static gain: at steady state the decoupled inner loop then applies exactly the openings ``u_M``
  (``G D (v - beta_bar) = diag(G) (v - beta_bar) = G (u_M - beta_bar)`` gives ``u_c = u_M``), so on the
  design model both branches mean the same openings by ``u_M``, for every weight. With ``"diagonal"``
  ``S = diag(G)``: the inner loop's steady-state *virtual* opening equals ``u_M`` (each loop its own gain),
  but its real openings ``beta_bar + D (u_M - beta_bar)`` differ from the direct branch's ``u_M`` by the
  coupling; in the fusion the PID must then make up ``(1 - w)/w`` times that difference at steady state
  (``benchmarks/compare_structures.py`` measures both maps).

Either way the MPC keeps the units of Table 2 (Q per (m^3/h)^2, R per (unit opening)^2), ``w = 0`` is the
MPC alone exactly (the generalized system is then the plant) and ``w = 1`` the paper cascade. Reading ``u_M``
as a flow instead (the cascade branch's set-point itself, the direct branch through a static inverse gain)
breaks the ``w = 0`` limit: R would weigh flow moves, and an opening-unit R maps to a non-diagonal weight.

**The generalized system.** Eq. 23b as printed superposes two *copies* of the plant, one driven by the PID
whose feedback is the weighted copy output ``C_m w x_mo``, one driven by ``u`` directly, with a feedback
``-B_m C_m w`` that a direct branch cannot have; the output weights ``C = [0, C_m w, C_m (1 - w)]``. Read
literally it is not the loop that runs: there is one plant, driven by the blended input of Eq. 22, and the PID
sees the measured total flow. :func:`generalized_model` therefore builds (``form = "closed-loop"``, default)
the exact nominal closed loop of both branches on one linear plant, per loop ``i``::

    du_i = (1 - w_i) du_M,i + w_i [D dv]_i                  (Eq. 22, 27b with the PID's feedback)
    dv   = PID(r_c = S du_M, y),   y = plant(du)            (decoupler D, PID state space, plant model)

``form = "literal"`` is Eq. 23b as printed (:meth:`_Parts.literal`, the design model of the fusion structure
"literal"): the two copies with the weighted feedback ``u - w C_m x_mo`` driving both the PID and the direct
copy. A state-feedback decoupler (Eq. 20, :class:`controllers.decoupler.StateFeedbackDecoupler`) adds its
``-K x`` to the cascade branch in every form (``u_c = M v - K x``: ``-w B K x`` in the closed loop).

``form = "superposition"`` is the clean two-copy reading of Eq. 23b for comparison:
``y = W T_c(z) du_M + (I - W) G(z) du_M`` with ``T_c`` the closed inner loop (each copy a complete
system, the PID fed back with its own copy's unweighted output). Both forms agree at ``w = 0`` and ``w = 1``.

Sampling convention (that of :mod:`fmu_plant.linear`): ``y[k]`` is measured before ``u[k]`` is applied; the
PID has direct feed-through (``v[k]`` depends on ``r[k]`` and ``y[k]``), the plant has none, so the closed loop
is strictly proper: a move of ``u_M`` at sample k shows in ``y[k+1]``, as DMC's step coefficients assume.
All models are deviations from the operating point and use the PID without saturation (linear design).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .base import as_loop_vector, check_range
from .exceptions import ControllerSettingsError
from .model import DesignModel

if TYPE_CHECKING:  # python-control only for the ``ss`` view of a structure model, never to run a controller
    import control

__all__ = [
    "GENERALIZED_FORMS",
    "MODEL_FORMS",
    "SETPOINT_MAPS",
    "StructureModel",
    "generalized_model",
    "inner_loop_model",
    "setpoint_matrix",
]

#: valid values of the ``setpoint_map`` setting: how u_M becomes the inner loops' flow set-points
SETPOINT_MAPS = ("full", "diagonal")
#: valid values of the fusion's ``generalized_model`` setting
MODEL_FORMS = ("closed-loop", "superposition")
#: every form :func:`generalized_model` builds: the settings' and "literal" (Eq. 23b as printed, the design model
#: of the fusion structure "literal")
GENERALIZED_FORMS = (*MODEL_FORMS, "literal")

_SPARSE_FROM = 120  # state dimension from which the step response is simulated with sparse matrices
_BLOCK = 50  # samples per block of the dense step-response simulation


def setpoint_matrix(gain: np.ndarray, setpoint_map: str = "full") -> np.ndarray:
    """``S`` of ``r_c = q_bar + S (u_M - beta_bar)``, (m^3/h) per unit opening: ``G`` ("full") or ``diag(G)``.

    Parameters
    ----------
    gain : ndarray
        The static gain matrix G, (m^3/h) per unit opening.
    setpoint_map : str
        "full" (S = G) or "diagonal" (S = diag(G)).
    """
    if setpoint_map not in SETPOINT_MAPS:
        raise ControllerSettingsError(f"setpoint_map must be one of {list(SETPOINT_MAPS)}, got {setpoint_map!r}")
    G = np.asarray(gain, dtype=float)
    return G.copy() if setpoint_map == "full" else np.diag(np.diag(G))


@dataclass(frozen=True)
class _Parts:
    """The pieces of a generalized system: plant ``(A, B, C)``, PID law split by input, decoupler, map, weights."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Ap: np.ndarray
    Bpr: np.ndarray
    Bpy: np.ndarray
    Cp: np.ndarray
    Dpr: np.ndarray
    Dpy: np.ndarray
    Dd: np.ndarray
    S: np.ndarray
    w: np.ndarray
    Kx: np.ndarray | None = None
    """State feedback of the decoupler (Eq. 20, :class:`controllers.decoupler.StateFeedbackDecoupler`: its
    ``u_c = Dd v - Kx x``); None: a static decoupler."""

    def closed(self, wv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One plant with both branches, states ``[x, s]``::

        du = (1 - w) du_M + w (Dd dv - Kx x),   dv = Cp s + Dpr S du_M + Dpy C x,   s+ = Ap s + Bpr S du_M + Bpy C x
        """
        n, ns = self.C.shape[0], self.Ap.shape[0]
        W = np.diag(wv)
        BWD = self.B @ W @ self.Dd
        Axx = self.A + BWD @ self.Dpy @ self.C
        if self.Kx is not None:
            Axx = Axx - self.B @ W @ self.Kx
        Acl = np.block([[Axx, BWD @ self.Cp], [self.Bpy @ self.C, self.Ap]])
        Bcl = np.vstack([self.B @ (np.diag(1.0 - wv) + W @ self.Dd @ self.Dpr @ self.S), self.Bpr @ self.S])
        Ccl = np.hstack([self.C, np.zeros((n, ns))])
        return Acl, Bcl, Ccl

    def literal(self, wv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eq. 23b as printed, states ``[x_po, x_mo, x_co]`` (PID, cascade copy, direct copy)::

            A = [[A_p, -B_p C_m w, 0], [B_m M C_p, A_m - B_m K - B_m M D_p C_m w, 0], [0, -B_m C_m w, A_m]]
            B = [B_p; B_m M D_p; B_m],   C = [0, C_m w, C_m (1 - w)]

        Both the PID and the direct copy are driven by the *weighted feedback* ``u - w C_m x_mo``; ``M``, ``K`` are
        the decoupler's (``Dd``, ``Kx``; K = 0 for the static one). Two unit bridges, the only changes: the PID
        gets that error in flows, ``S u - w C_m x_mo`` (u_M is an opening, the PID's error a flow: the set-point
        map of every paper structure), the direct copy in openings, ``u - S^-1 w C_m x_mo``. The PID's law is
        split by input, ``B_p e = Bpr r + Bpy y`` (with set-point weight 1, ``Bpy = -Bpr``: Eq. 23b's signs).
        """
        n, nx, ns = self.C.shape[0], self.A.shape[0], self.Ap.shape[0]
        W = np.diag(wv)
        WC = W @ self.C
        S_inv_WC = np.linalg.solve(self.S, WC)
        BD = self.B @ self.Dd
        Amo = self.A + BD @ self.Dpy @ WC
        if self.Kx is not None:
            Amo = Amo - self.B @ self.Kx
        Z = np.zeros
        A = np.block(
            [
                [self.Ap, self.Bpy @ WC, Z((ns, nx))],
                [BD @ self.Cp, Amo, Z((nx, nx))],
                [Z((nx, ns)), -self.B @ S_inv_WC, self.A],
            ]
        )
        B = np.vstack([self.Bpr @ self.S, BD @ self.Dpr @ self.S, self.B])
        C = np.hstack([Z((n, ns)), WC, np.diag(1.0 - wv) @ self.C])
        return A, B, C

    def step_closed(self, wv: np.ndarray, horizon: int, state=None):
        """Step response of :meth:`closed` computed branch by branch (sparse plant), for ``horizon`` more samples
        from ``state`` (None: at rest). Returns (response, state)."""
        import scipy.sparse as sp  # large models only (start-up imports stay light)

        n = self.C.shape[0]
        A, C = sp.csr_matrix(self.A), sp.csr_matrix(self.C)
        B = self.B
        rc = self.S  # set-points of a unit step of every input, one column each
        direct = np.diag(1.0 - wv)
        WDd = np.diag(wv) @ self.Dd
        prs = self.Dpr @ rc
        brs = self.Bpr @ rc
        if state is None:
            x, sv = np.zeros((self.A.shape[0], n)), np.zeros((self.Ap.shape[0], n))
        else:
            x, sv = state
        y = C @ x
        out = np.empty((n, n, horizon))
        for k in range(horizon):
            v = self.Cp @ sv + prs + self.Dpy @ y
            sv = self.Ap @ sv + brs + self.Bpy @ y
            x = A @ x + B @ (direct + WDd @ v)
            y = C @ x
            out[:, :, k] = y
        return out, (x, sv)


@dataclass(frozen=True)
class StructureModel:
    """Linear model ``du_M -> dy`` the MPC of a paper structure is designed on (a
    :class:`controllers.model.DesignModel`: ``te``, ``beta_bar``, ``q_bar``, ``gain``, ``A``, ``B``, ``C``,
    ``step_coefficients``; ``ss`` gives the python-control view)."""

    te: float
    """Sampling period, s."""
    beta_bar: np.ndarray
    """Operating point of the input u_M, fraction (the plant's openings at the operating point)."""
    q_bar: np.ndarray
    """Layer flows at the operating point, m^3/h."""
    weights: np.ndarray
    """Cascade weight w of each loop the model was built for (1: the paper cascade's inner loop)."""
    setpoint_gain: np.ndarray
    """``S`` of the cascade branch's set-point ``r_c = q_bar + S (u_M - beta_bar)``."""
    form: str
    """"closed-loop", "superposition" or "literal" (see the module docstring)."""
    _parts: _Parts = field(repr=False, compare=False)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_layers(self) -> int:
        return int(self.beta_bar.size)

    def _matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C)`` of the model: states ``[x, s]`` (plant, PID) for "closed-loop", ``[x_c, s_c, x_d]``
        (cascade copy, its PID, direct copy) for "superposition"."""
        abc = self._cache.get("abc")
        if abc is None:
            p, n = self._parts, self.n_layers
            if self.form == "closed-loop":
                Ag, Bg, Cg = p.closed(self.weights)
            elif self.form == "literal":
                Ag, Bg, Cg = p.literal(self.weights)
            else:  # Eq. 23b's superposition: y = W T_c du_M + (I - W) G du_M
                Ac, Bc, Cc = p.closed(np.ones(n))
                nx, nc = p.A.shape[0], Ac.shape[0]
                Ag = np.block([[Ac, np.zeros((nc, nx))], [np.zeros((nx, nc)), p.A]])
                Bg = np.vstack([Bc, p.B])
                Cg = np.hstack([np.diag(self.weights) @ Cc, np.diag(1.0 - self.weights) @ p.C])
            abc = tuple(np.ascontiguousarray(M, dtype=float) for M in (Ag, Bg, Cg))
            self._cache["abc"] = abc
        return abc

    @property
    def A(self) -> np.ndarray:
        """State matrix (see :meth:`_matrices` for the states)."""
        return self._matrices()[0]

    @property
    def B(self) -> np.ndarray:
        """Input matrix (the inputs are u_M)."""
        return self._matrices()[1]

    @property
    def C(self) -> np.ndarray:
        """Output matrix (the outputs are the layer flows)."""
        return self._matrices()[2]

    @property
    def ss(self) -> control.StateSpace:
        """The model as a discrete-time python-control state space (``dt = te``), matrices ``A``, ``B``, ``C``."""
        import control

        sys = self._cache.get("ss")
        if sys is None:
            n = self.n_layers
            sys = control.ss(self.A, self.B, self.C, np.zeros((n, n)), self.te)
            self._cache["ss"] = sys
        return sys

    @property
    def gain(self) -> np.ndarray:
        """Static gain ``dy/du_M = C (I - A)^-1 B``, (m^3/h) per unit opening; with ``setpoint_map = "full"`` it
        is the plant's ``G`` for every w (the inner loops integrate to ``r_c = q_bar + G du_M``). Solved in the
        least-squares sense: the integrator of a loop with w = 0 is a mode at z = 1 that the output does not see."""
        g = self._cache.get("gain")
        if g is None:
            A, B, C = self._matrices()
            g = C @ np.linalg.lstsq(np.eye(A.shape[0]) - A, B, rcond=None)[0]
            self._cache["gain"] = g
        return g.copy()

    def step_coefficients(self, horizon: int) -> np.ndarray:
        """``a[i, j, n - 1]``: change of y_i (m^3/h) n samples after a unit step of u_M,j (Eq. 16a), n = 1..horizon."""
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ControllerSettingsError(f"horizon must be an integer >= 1, got {horizon!r}")
        a, state = self._cache.get("step", (None, None))
        if a is None or a.shape[2] < horizon:
            more, state = self._simulate(int(horizon) - (0 if a is None else a.shape[2]), state)
            a = more if a is None else np.concatenate([a, more], axis=2)
            if not np.all(np.isfinite(a)):
                raise ControllerSettingsError(f"the step response of the design model diverges (w = {self.weights})")
            self._cache["step"] = (a, state)
        return a[:, :, :horizon].copy()

    def _simulate(self, horizon: int, state):
        p = self._parts
        if p.A.shape[0] < _SPARSE_FROM or p.Kx is not None or self.form == "literal":
            return _simulate_step(*self._matrices(), horizon, state)
        if self.form == "closed-loop":
            return p.step_closed(self.weights, horizon, state)
        # superposition: the two copies' step responses, weighted per output
        st_c, st_d = (None, None) if state is None else state
        a_c, st_c = p.step_closed(np.ones(self.n_layers), horizon, st_c)
        a_d, st_d = p.step_closed(np.zeros(self.n_layers), horizon, st_d)  # w = 0: the plant alone
        w = self.weights[:, None, None]
        return w * a_c + (1.0 - w) * a_d, (st_c, st_d)

    def check_settling(self, what: str, horizon: int = 2000) -> None:
        """Raise :class:`ControllerSettingsError` if the step response grows: DMC needs a stable one.

        Over the last ``horizon / 2`` samples the largest per-sample change of the second quarter must not exceed
        that of the first (a decaying tail, however slow, passes; so do modes the output does not see).
        """
        a = self.step_coefficients(horizon)
        d = np.abs(np.diff(a, axis=2))
        q = max(horizon // 4, 1)
        early, late = float(d[:, :, -2 * q : -q].max(initial=0.0)), float(d[:, :, -q:].max(initial=0.0))
        scale = float(np.max(np.abs(a)))
        if late > early + 1e-12 * max(scale, 1e-300):
            raise ControllerSettingsError(
                f"{what}: the design model (plant with the inner PID loops, w = {self.weights.tolist()}) is "
                f"unstable: its step response still grows after {horizon} samples (largest change per sample "
                f"{late:.3g} against {early:.3g} a quarter earlier); the PID tuning does not stabilise the "
                "nominal plant, and DMC needs a stable step response"
            )


def _simulate_step(A: np.ndarray, B: np.ndarray, C: np.ndarray, horizon: int, x0: np.ndarray | None = None):
    """Unit-step response of every input of a strictly proper discrete system ``(A, B, C)`` for ``horizon`` more
    samples, continuing from the state ``x0`` (one column per input; None: at rest). Returns (response, last state).

    Small systems go by blocks of ``m`` samples, ``x(n + m) = A^m x(n) + sum_{j<m} A^j B`` (one matrix product
    per block instead of m); large ones (the N^2 channel blocks of the plant model are mostly zeros) sample by
    sample with sparse matrices.
    """
    A, B, C = (np.asarray(M, dtype=float) for M in (A, B, C))
    nx, nu = B.shape
    x = np.zeros((nx, nu)) if x0 is None else np.asarray(x0, dtype=float)
    out = np.empty((C.shape[0], nu, horizon))
    if nx >= _SPARSE_FROM:
        import scipy.sparse as sp  # large models only (start-up imports stay light)

        As, Cs = sp.csr_matrix(A), sp.csr_matrix(C)
        for k in range(horizon):
            x = As @ x + B
            out[:, :, k] = Cs @ x
        return out, x
    m = min(_BLOCK, horizon)
    X = np.empty((nx, m, nu))  # states after 1..m samples
    xk = x
    for k in range(m):
        xk = A @ xk + B
        X[:, k, :] = xk
    Am = np.linalg.matrix_power(A, m)
    SmB = X[:, m - 1, :] - Am @ x  # sum_{j<m} A^j B
    done = 0
    while True:
        n_here = min(m, horizon - done)
        Y = (C @ X.reshape(nx, m * nu)).reshape(-1, m, nu)
        out[:, :, done : done + n_here] = Y[:, :n_here, :].transpose(0, 2, 1)
        done += n_here
        if done >= horizon:
            return out, X[:, n_here - 1, :].copy()
        X = (Am @ X.reshape(nx, m * nu)).reshape(nx, m, nu) + SmB[:, None, :]


def _pid_matrices(pid: Any, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The PID's linear law split by input: ``(Ap, Bpr, Bpy, Cp, Dpr, Dpy)``."""
    Ap, Bp, Cp, Dp = (np.asarray(M, dtype=float) for M in pid.state_matrices())
    return Ap, Bp[:, :n], Bp[:, n:], Cp, Dp[:, :n], Dp[:, n:]


def _check_parts(model: DesignModel, pid: Any, decoupler: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """The decoupler's matrices ``(Dd, Kx)`` of ``u_c = Dd v - Kx x`` (Kx None: no state feedback)."""
    n = model.n_layers
    if pid.n_loops != n or not np.isclose(pid.te, model.te):
        raise ControllerSettingsError(
            f"PID ({pid.n_loops} loops, te {pid.te} s) and design model ({n} layers, te {model.te} s) differ"
        )
    D = getattr(model, "D", None)  # a DesignModel is strictly proper; a model with a feed-through says so
    if D is not None and np.asarray(D).any():
        raise ControllerSettingsError("the plant model must be strictly proper (y[k] measured before u[k])")
    if decoupler is None:
        return np.eye(n), None
    D = np.asarray(decoupler.D, dtype=float)
    if D.shape != (n, n):
        raise ControllerSettingsError(f"decoupler must be {n} x {n}, got {D.shape}")
    K = getattr(decoupler, "K", None)
    if K is None:
        return D, None
    K = np.asarray(K, dtype=float)
    if K.shape != (n, np.asarray(model.A).shape[0]):
        raise ControllerSettingsError(
            f"decoupler state feedback must be {n} x {np.asarray(model.A).shape[0]} (the model's states), got {K.shape}"
        )
    return D, K


def _weights(weights: Any, n: int) -> np.ndarray:
    w = as_loop_vector("weights", weights, n)
    check_range("weights", tuple(w), 0.0, 1.0)
    return w


def generalized_model(
    model: Any,
    pid: Any,
    decoupler: Any,
    weights: Any,
    setpoint_map: str = "full",
    form: str = "closed-loop",
) -> StructureModel:
    """The fusion's generalized system ``du_M -> dy`` for the weights ``w`` (Eq. 23b-24a, read as explained in
    the module docstring).

    Parameters
    ----------
    model : controllers.model.DesignModel
        Plant design model (discrete, strictly proper, deviations from ``beta_bar``/``q_bar``), e.g. a
        :class:`fmu_plant.linear.LinearModel` or a :class:`controllers.model.MatrixModel`.
    pid : controllers.pid.PID
        Inner loops (their linear law, :meth:`controllers.pid.PID.state_space`).
    decoupler : controllers.decoupler.StaticDecoupler, StateFeedbackDecoupler or None
        Decoupler of the inner loops (None: none); a state-feedback one adds ``-w B K x`` (Eq. 20c).
    weights : float or array_like
        Cascade weight w_i of each loop, in [0, 1]; 1 - w_i goes to the direct branch (Eq. 21-22).
    setpoint_map : str
        "full" or "diagonal": ``S`` of the cascade branch's set-point (:func:`setpoint_matrix`).
    form : str
        "closed-loop" (one plant, the real loop), "superposition" (Eq. 23b's two copies, each a complete
        system) or "literal" (Eq. 23b as printed, :meth:`_Parts.literal`).

    Returns
    -------
    StructureModel
    """
    if form not in GENERALIZED_FORMS:
        raise ControllerSettingsError(
            f"generalized_model must be one of {list(MODEL_FORMS)}, got {form!r} (and form 'literal' builds Eq. 23b "
            "as printed, the design model of the fusion structure 'literal')"
        )
    n = model.n_layers
    Dd, Kx = _check_parts(model, pid, decoupler)
    w = _weights(weights, n)
    S = setpoint_matrix(model.gain, setpoint_map)
    A, B, C = (np.asarray(M, dtype=float) for M in (model.A, model.B, model.C))
    parts = _Parts(A, B, C, *_pid_matrices(pid, n), Dd, S, w, Kx)
    return StructureModel(
        te=float(model.te),
        beta_bar=np.asarray(model.beta_bar, dtype=float).copy(),
        q_bar=np.asarray(model.q_bar, dtype=float).copy(),
        weights=w,
        setpoint_gain=S,
        form=form,
        _parts=parts,
    )


def inner_loop_model(model: Any, pid: Any, decoupler: Any, setpoint_map: str = "full") -> StructureModel:
    """The paper cascade's design model: ``du_M -> dy`` through the set-point map, the decoupled PID loops and
    the plant (the generalized system with every w = 1).

    Parameters
    ----------
    model : DesignModel
        The plant's design model.
    pid : controllers.pid.PID
        Inner loops (their linear law, :meth:`controllers.pid.PID.state_space`).
    decoupler : controllers.decoupler.StaticDecoupler, StateFeedbackDecoupler or None
        Decoupler of the inner loops (None: none).
    setpoint_map : str
        "full" or "diagonal" (:func:`setpoint_matrix`).
    """
    return generalized_model(model, pid, decoupler, 1.0, setpoint_map, "closed-loop")


# ---------------------------------------------------------------------------------------------------
# the weight search's designs: one simulation per loop and set of other weights, every weight of the loop by
# superposition
# ---------------------------------------------------------------------------------------------------
def _weight_basis(parts: _Parts, loop: int, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the "closed-loop" step response for *any* weight of ``loop`` follows from (the other weights those of
    ``parts.w``, the base): the base's simulation with one more input, a pulse at the plant input ``loop``.

    A weight ``w_loop = parts.w[loop] + d`` adds ``d q(k)`` to the plant input ``loop`` (Eq. 22), with
    ``q = [Dd v]_loop - du_M,loop``: a scalar feedback around the base loop. Returns, for ``horizon`` samples,
    ``a_b`` (n, n, K) the base's step responses (as :meth:`_Parts.step_closed`), ``q_b`` (n, K) the signal q of
    each step, ``y_z`` (n, K) the outputs after a unit pulse of the extra input at sample 0 and ``q_z`` (K) its
    signal q (``q_z[0] = 0``: the plant has no feed-through). See :func:`_steps_for_weights`.
    """
    n = parts.C.shape[0]
    A_mul, B_mul, C_mul = parts.A.__matmul__, parts.B.__matmul__, parts.C.__matmul__
    if parts.A.shape[0] >= _SPARSE_FROM:
        import scipy.sparse as sp  # large models only (start-up imports stay light)

        A_mul, C_mul = _csr_product(sp.csr_matrix(parts.A)), _csr_product(sp.csr_matrix(parts.C))
        B_mul = _csr_product(sp.csr_matrix(parts.B))  # one entry per row (each state fed by one input)
    um = np.zeros((n, n + 1))
    um[:, :n] = np.eye(n)  # unit steps of u_M, and no u_M in the pulse column
    rc = parts.S @ um
    prs, brs = parts.Dpr @ rc, parts.Bpr @ rc
    w0 = parts.w
    direct = (1.0 - w0)[:, None] * um
    WDd = w0[:, None] * parts.Dd
    dd_row = parts.Dd[loop]
    x = np.zeros((parts.A.shape[0], n + 1))
    s = np.zeros((parts.Ap.shape[0], n + 1))
    y = np.zeros((n, n + 1))
    out = np.empty((n, n + 1, horizon))
    q = np.empty((n + 1, horizon))
    for k in range(horizon):
        v = parts.Cp @ s + prs + parts.Dpy @ y
        q[:, k] = dd_row @ v - um[loop]
        s = parts.Ap @ s + brs + parts.Bpy @ y
        u = direct + WDd @ v
        if k == 0:
            u[loop, n] += 1.0  # the pulse
        x = A_mul(x) + B_mul(u)
        y = C_mul(x)
        out[:, :, k] = y
    return out[:, :n, :], q[:n], out[:, n, :], q[n]


def _csr_product(M: Any) -> Any:
    """``X -> M @ X`` for a scipy CSR matrix ``M`` and a float array ``X`` (a vector or one column per signal):
    scipy's own CSR kernel called without the operator's per-call dispatch (half the cost of a small product,
    the same numbers). Falls back to the operator where the kernel is not found."""
    try:
        from scipy.sparse import _sparsetools
    except ImportError:  # pragma: no cover - another scipy layout
        return M.__matmul__
    kernel_vec, kernel_vecs = getattr(_sparsetools, "csr_matvec", None), getattr(_sparsetools, "csr_matvecs", None)
    if kernel_vec is None or kernel_vecs is None or M.dtype != np.float64:  # pragma: no cover
        return M.__matmul__
    rows, cols = M.shape
    indptr, indices, data = M.indptr, M.indices, M.data

    def product(X: np.ndarray) -> np.ndarray:
        if X.dtype != np.float64 or not X.flags.c_contiguous:  # (the usual state array is both: no call)
            X = np.ascontiguousarray(X, dtype=float)
        if X.ndim == 1:
            y = np.zeros(rows)
            kernel_vec(rows, cols, indptr, indices, data, X, y)
            return y
        Y = np.zeros((rows, X.shape[1]))
        kernel_vecs(rows, cols, X.shape[1], indptr, indices, data, X.ravel(), Y.ravel())
        return Y

    return product


#: NumPy's FFTs take an ``out`` array (NumPy >= 2.0)
_FFT_OUT = int(np.__version__.split(".")[0]) >= 2


def _fft_size(length: int) -> int:
    return 1 << max(int(length) - 1, 1).bit_length()


def _series_inverse(f: np.ndarray) -> np.ndarray:
    """``1 / f`` of power series (rows of ``f``, ``f[:, 0] = 1``) to ``f.shape[1]`` terms, by Newton's iteration
    ``r <- r (2 - f r)`` (doubling the terms each time) with products by FFT."""
    c, K = f.shape
    r = np.ones((c, 1))
    L = 1
    while L < K:
        L2 = min(2 * L, K)
        F = _fft_size(L2 + L)
        fr = np.fft.irfft(np.fft.rfft(f[:, :L2], F) * np.fft.rfft(r, F), F)[:, :L2]
        e = -fr
        e[:, 0] += 2.0
        r = np.fft.irfft(np.fft.rfft(e, F) * np.fft.rfft(r, F), F)[:, :L2]
        L = L2
    return r


def _steps_for_weights(basis: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], d: np.ndarray) -> np.ndarray:
    """Step responses ``a`` (c, n, n, K) of the closed loop for the weight changes ``d`` (c) of the loop of
    :func:`_weight_basis` (the same response as :meth:`_Parts.step_closed` for those weights, to rounding).

    The extra input is ``z = d q`` with ``q = q_b + q_z * z`` (``*``: the causal convolution), so
    ``z = d q_b / (1 - d Q)`` with ``Q`` the power series of ``q_z``, and ``a = a_b + y_z * z``: one series
    inverse and two convolutions (by FFT) per weight instead of a simulation.
    """
    a_b, q_b, y_z, q_z = basis
    n, K = y_z.shape
    d = np.asarray(d, dtype=float).reshape(-1)
    r = _series_inverse(np.concatenate([np.ones((d.size, 1)), -d[:, None] * q_z[None, 1:]], axis=1))  # 1/(1 - dQ)
    F = _fft_size(2 * K)
    g = np.fft.irfft(np.fft.rfft(y_z, F)[None] * np.fft.rfft(r, F)[:, None, :], F)[:, :, :K]  # y_z * r, (c, n, K)
    Qb = np.fft.rfft(q_b, F)[None, :, :]  # (1, n, F'), one row per step
    out = np.empty((d.size, n, n, K))
    # the per-candidate products and transforms written into buffers reused by every candidate (a fresh 4 MB
    # temporary per candidate costs its page faults); the same operations, in the same order, as
    # out[k] = a_b + d[k] * irfft(G[:, None, :] * Qb, F)[:, :, :K]
    prod = np.empty((n, n, Qb.shape[2]), dtype=complex)
    conv = np.empty((n, n, F)) if _FFT_OUT else None
    for k in range(d.size):
        G = np.fft.rfft(g[k], F)  # (n, F'), one row per output
        np.multiply(G[:, None, :], Qb, out=prod)
        if conv is not None:
            np.fft.irfft(prod, F, out=conv)
            full = conv
        else:  # NumPy < 2: the transforms have no out argument
            full = np.fft.irfft(prod, F)
        np.multiply(full[:, :, :K], d[k], out=out[k])
        out[k] += a_b  # a_b + d x: IEEE addition is commutative, the same numbers
    return out


def _step_outputs(A: np.ndarray, B: np.ndarray, C: np.ndarray, horizon: int) -> np.ndarray:
    """Unit-step responses from rest of a small strictly proper system, outputs only: ``a`` (ny, nu, horizon).

    By blocks of ``m`` samples, ``y(n + j) = C A^j x(n) + C S_j B`` for j = 1..m with the ``C A^j`` stacked (one
    product per block) and ``x(n + m) = A^m x(n) + S_m B``: the states inside a block are never formed, a tenth
    of the products of :func:`_simulate_step` when the outputs are few. The same response to rounding (the
    products are grouped differently), so the weight search uses it and the designs of a run do not.
    """
    A, B, C = (np.asarray(M, dtype=float) for M in (A, B, C))
    nx, nu = B.shape
    ny = C.shape[0]
    m = min(_BLOCK, horizon)
    CA = np.empty((m, ny, nx))  # C A^j, j = 1..m
    F = np.empty((m, ny, nu))  # C S_j B: the outputs of a block from rest
    Mj, z = C, np.zeros((nx, nu))
    for j in range(m):
        Mj = Mj @ A
        z = A @ z + B
        CA[j] = Mj
        F[j] = C @ z
    CA2 = CA.reshape(m * ny, nx)
    Am = np.linalg.matrix_power(A, m)
    out = np.empty((ny, nu, horizon))
    x = np.zeros((nx, nu))
    done = 0
    while done < horizon:
        n_here = min(m, horizon - done)
        Y = (CA2 @ x).reshape(m, ny, nu) + F
        out[:, :, done : done + n_here] = Y[:n_here].transpose(1, 2, 0)
        x = Am @ x + z  # z = S_m B
        done += n_here
    return out


def _step_outputs_many(systems: list[tuple[np.ndarray, np.ndarray, np.ndarray]], horizon: int) -> list[np.ndarray]:
    """:func:`_step_outputs` of several systems of the same dimensions at once (the weight search's candidates
    of one loop): the same products, each on the stack of systems (NumPy's stacked ``matmul`` multiplies every
    system's matrices as the single product does, so the responses are those of :func:`_step_outputs`, bit for
    bit); one NumPy call per product for all of them instead of one per system."""
    if len(systems) < 2 or len({tuple(M.shape for M in sys_) for sys_ in systems}) > 1:
        return [_step_outputs(*sys_, horizon) for sys_ in systems]
    A, B, C = (np.array([np.asarray(sys_[i], dtype=float) for sys_ in systems]) for i in range(3))
    c, nx, nu = B.shape
    ny = C.shape[1]
    m = min(_BLOCK, horizon)
    CA = np.empty((c, m, ny, nx))  # C A^j, j = 1..m, per system
    F = np.empty((c, m, ny, nu))  # C S_j B: the outputs of a block from rest
    Mj, z = C, np.zeros((c, nx, nu))
    for j in range(m):
        Mj = Mj @ A
        z = A @ z + B
        CA[:, j] = Mj
        F[:, j] = C @ z
    CA2 = CA.reshape(c, m * ny, nx)
    Am = np.stack([np.linalg.matrix_power(A[k], m) for k in range(c)])  # as _step_outputs forms it
    out = np.empty((c, ny, nu, horizon))
    x = np.zeros((c, nx, nu))
    done = 0
    while done < horizon:
        n_here = min(m, horizon - done)
        Y = (CA2 @ x).reshape(c, m, ny, nu) + F
        out[:, :, :, done : done + n_here] = Y[:, :n_here].transpose(0, 2, 3, 1)
        x = Am @ x + z  # z = S_m B
        done += n_here
    return list(out)
