"""Decoupler for the inner PID loops (paper Sec. 3.2, Eq. 20), designed from the plant's linear model.

:class:`StaticDecoupler` is the steady-state decoupler ``D = G(1)^-1 diag(G(1))``: the PID of loop i
commands a *virtual* opening ``v_i`` and the nozzles get ``u = u_bar + D (v - u_bar)``, so that at steady
state ``G (u - u_bar) = diag(G) (v - u_bar)``: loop i moves only its own flow, with its own gain, and the
Table 3 tuning keeps its single-loop meaning.

In this plant the flow gain is static (the hydraulics) and each nozzle has one actuator, so the transfer
matrix is ``G(z) ~ G(1) diag(A_i(z))`` up to the 25-50 ms wave delays of Eq. 14. When the actuators are
alike, ``A_i = A``, the static decoupler therefore decouples the dynamics too: ``G(z) D = A(z) diag(G(1))``.
The paper's state-feedback decoupling (Eq. 20, Falb-Wolovich) is :class:`StateFeedbackDecoupler`: it achieves the
same through feedback of the actuator states, which the controllers do not measure (it feeds back the design
model's state, driven by the applied openings).
"""

from __future__ import annotations

import numpy as np

from .exceptions import ControllerSettingsError

__all__ = ["DECOUPLERS", "StateFeedbackDecoupler", "StaticDecoupler", "dominant_poles", "relative_degrees"]


class StaticDecoupler:
    """``u = u_bar + D (v - u_bar)`` with ``D = G^-1 diag(G)``.

    Parameters
    ----------
    gain : ndarray, shape (N, N)
        Static gain ``G[j, i] = dq_j / du_i`` at the design point, (m^3/h) per unit opening.
    u_bar : ndarray, shape (N,)
        Openings of the design point, fraction.
    """

    def __init__(self, gain: np.ndarray, u_bar: np.ndarray) -> None:
        G = np.asarray(gain, dtype=float)
        u_bar = np.asarray(u_bar, dtype=float).reshape(-1)
        if G.ndim != 2 or G.shape[0] != G.shape[1] or G.shape[0] != u_bar.size:
            raise ControllerSettingsError(
                f"decoupler gain must be N x N with N = {u_bar.size} openings, got shape {G.shape}"
            )
        if not np.all(np.isfinite(G)) or np.any(np.diag(G) == 0):
            raise ControllerSettingsError("decoupler gain must be finite with a non-zero diagonal")
        cond = np.linalg.cond(G)
        if not np.isfinite(cond) or cond > 1e8:
            raise ControllerSettingsError(f"decoupler gain is singular (condition number {cond:.3g})")
        self.gain = G
        self.u_bar = u_bar
        self.D = np.linalg.solve(G, np.diag(np.diag(G)))
        self._D_inv = np.linalg.solve(np.diag(np.diag(G)), G)

    @classmethod
    def from_linear_model(cls, model) -> StaticDecoupler:
        """From a :class:`fmu_plant.linear.LinearModel` (its static gain and operating point)."""
        return cls(model.gain, model.beta_bar)

    def apply(self, v: np.ndarray) -> np.ndarray:
        """Virtual openings -> nozzle openings (not clipped)."""
        return self.u_bar + self.D @ (np.asarray(v, dtype=float) - self.u_bar)

    def inverse(self, u: np.ndarray) -> np.ndarray:
        """Nozzle openings -> the virtual openings that give them."""
        return self.u_bar + self._D_inv @ (np.asarray(u, dtype=float) - self.u_bar)


#: valid values of ``CascadeSettings.decoupler``
DECOUPLERS = ("static", "none", "state_feedback")


def relative_degrees(A: np.ndarray, B: np.ndarray, C: np.ndarray, max_degree: int | None = None) -> np.ndarray:
    """Relative degree ``d_i`` of each output of ``x[k+1] = A x + B u, y = C x``: the smallest d with
    ``C_i A^(d-1) B != 0`` (the first sample at which some input reaches output i).

    Raises
    ------
    ControllerSettingsError
        An output that no input reaches within ``max_degree`` samples (default: the state dimension).

    Parameters
    ----------
    A, B, C : ndarray
        The discrete state-space matrices.
    max_degree : int, optional
        The largest degree searched (default: the state dimension).
    """
    A, B, C = (np.asarray(M, dtype=float) for M in (A, B, C))
    nx = A.shape[0]
    limit = nx if max_degree is None else int(max_degree)
    out = np.zeros(C.shape[0], dtype=int)
    for i in range(C.shape[0]):
        row = C[i]
        scale = float(np.abs(C[i]).max(initial=0.0)) * float(np.abs(B).max(initial=0.0))
        for d in range(1, limit + 1):
            if np.abs(row @ B).max(initial=0.0) > 1e-12 * max(scale, 1e-300):
                out[i] = d
                break
            row = row @ A
        else:
            raise ControllerSettingsError(f"state-feedback decoupler: no input reaches output {i + 1}")
    return out


def dominant_poles(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """The slowest discrete pole of each diagonal channel (input i -> output i): the eigenvalue of largest
    magnitude among the modes that input i excites and output i sees (residue above 1e-6 of the largest).

    Parameters
    ----------
    A, B, C : ndarray
        The discrete state-space matrices (square: as many inputs as outputs).
    """
    A, B, C = (np.asarray(M, dtype=float) for M in (A, B, C))
    ev, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    out = np.empty(C.shape[0])
    for i in range(C.shape[0]):
        res = np.abs((C[i] @ V) * (W @ B[:, i]))
        seen = res > 1e-6 * res.max(initial=0.0)
        j = int(np.argmax(np.where(seen, np.abs(ev), -1.0)))
        out[i] = float(ev[j].real)
    return out


class StateFeedbackDecoupler:
    """Eq. 20's decoupling by state feedback (Falb-Wolovich), with the decoupled poles placed, on the delayed
    discrete design model ``x[k+1] = A x + B (u - u_bar), q - q_bar = C x``.

    The law is ``u = u_bar + M (v - u_bar) - K x``: with ``d_i`` the relative degree of output i (the dead time
    in samples plus one), ``E`` the matrix of rows ``C_i A^(d_i - 1) B`` (Eq. 20a's ``M = [C_i A B]^-1`` with the
    paper's continuous relative degree 2), ``F`` the rows ``C_i A^(d_i) - p_i C_i A^(d_i - 1)``::

        K = E^-1 F,   M = E^-1 diag((1 - p_i) g_i)

    so that every loop becomes ``q_i(z) = z^-(d_i - 1) g_i (1 - p_i) / (z - p_i) v_i(z)``: decoupled, first order
    with its pole at ``p_i`` and its own static gain ``g_i = G[i, i]`` (Eq. 20c: ``A - B K``, ``B M``, ``C``). Eq.
    20a-b's canonical transformation T and pole matrix K~ are this law written in the decoupled canonical
    coordinates; in these coordinates they are not needed. The other ``n_x - N`` closed-loop poles are the
    plant's invariant zeros, which the decoupling cancels: they must lie inside the unit circle
    (:attr:`closed_loop_poles` lists them; a design with a pole on or outside it is refused).

    **The poles.** Default: each loop's pole is the slowest pole of its own nozzle channel
    (:func:`dominant_poles`, ``exp(-te / lag)`` of the actuator of Eq. 10: 0.8666 at the paper well's 6.98 s lag
    and te = 1 s). The decoupled loop then has the dynamics of its open nozzle without the cross-couplings, so
    the PID of Table 3, tuned for that nozzle, keeps its single-loop meaning, and the valves are asked for no
    faster moves than the open loop makes (a faster pole multiplies the first move by ``(1 - p)``'s ratio).

    **The states.** The controllers do not measure the actuator states (the plant gives the layer flows only),
    so ``x`` is the design model's own state, driven by the openings the controller applies
    (:meth:`advance`). On the nominal plant it is the plant's state and the law is Eq. 20's state feedback; on
    another plant it is the same law as a dynamic pre-compensator, ``u = [I + K (zI - A)^-1 B]^-1 M v``, which
    is stable whenever ``A - B K`` is. At steady state it is the static decoupler: ``inverse`` equals
    :meth:`StaticDecoupler.inverse`.

    Parameters
    ----------
    model : controllers.model.DesignModel
        Plant design model (``A``, ``B``, ``C``, ``gain``, ``beta_bar``).
    poles : float or array_like, optional
        Pole ``p_i`` of each decoupled loop, in [0, 1) (0: deadbeat). None: :func:`dominant_poles`.
    """

    def __init__(self, model, poles=None) -> None:
        A, B, C = (np.asarray(M, dtype=float) for M in (model.A, model.B, model.C))
        G = np.asarray(model.gain, dtype=float)
        u_bar = np.asarray(model.beta_bar, dtype=float).reshape(-1)
        n = u_bar.size
        if B.shape != (A.shape[0], n) or C.shape != (n, A.shape[0]) or G.shape != (n, n):
            raise ControllerSettingsError(
                f"state-feedback decoupler needs a square model with {n} inputs and outputs, got B {B.shape}, "
                f"C {C.shape}, gain {G.shape}"
            )
        if poles is None:
            p = dominant_poles(A, B, C)
        else:
            p = np.broadcast_to(np.asarray(poles, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(p)) or np.any((p < 0.0) | (p >= 1.0)):
            raise ControllerSettingsError(f"decoupler poles must be in [0, 1), got {p.tolist()}")
        d = relative_degrees(A, B, C)
        rows_e, rows_f = [], []
        for i in range(n):
            ci = C[i] @ np.linalg.matrix_power(A, int(d[i]) - 1)  # C_i A^(d_i - 1)
            rows_e.append(ci @ B)
            rows_f.append(ci @ A - p[i] * ci)
        E = np.array(rows_e)
        cond = np.linalg.cond(E)
        if not np.isfinite(cond) or cond > 1e10:
            raise ControllerSettingsError(
                f"state-feedback decoupler: the decoupling matrix [C_i A^(d_i-1) B] is singular (condition number "
                f"{cond:.3g}); the plant cannot be decoupled by state feedback"
            )
        g = np.diag(G)
        if np.any(g == 0):
            raise ControllerSettingsError("state-feedback decoupler: the static gain has a zero diagonal")
        self.K = np.linalg.solve(E, np.array(rows_f))
        self.D = np.linalg.solve(E, np.diag((1.0 - p) * g))  # M of Eq. 20c, on the virtual openings
        self.poles = p
        self.relative_degrees = d
        self.gain = G
        self.u_bar = u_bar
        self.A, self.B, self.C = A, B, C
        self.closed_loop_poles = np.linalg.eigvals(A - B @ self.K)
        rho = float(np.max(np.abs(self.closed_loop_poles)))
        if not rho < 1.0 - 1e-9:
            raise ControllerSettingsError(
                f"state-feedback decoupler: A - B K has a pole of magnitude {rho:.6g} >= 1 (the plant's invariant "
                "zeros, which the decoupling cancels, are not all inside the unit circle)"
            )
        # steady state: x = X (u - u_bar), X = (I - A)^-1 B
        self._X = np.linalg.solve(np.eye(A.shape[0]) - A, B)
        self._D_inv = np.linalg.solve(self.D, np.eye(n) + self.K @ self._X)
        self._x = np.zeros(A.shape[0])
        self._x_prev = self._x.copy()

    @classmethod
    def from_linear_model(cls, model, poles=None) -> StateFeedbackDecoupler:
        return cls(model, poles)

    @property
    def state(self) -> np.ndarray:
        """The model state ``x[k]`` the next :meth:`apply` feeds back (deviations)."""
        return self._x.copy()

    def reset(self, u0) -> None:
        """Start at the steady state of the openings ``u0``."""
        u0 = np.asarray(u0, dtype=float).reshape(-1)
        self._x = self._X @ (u0 - self.u_bar)
        self._x_prev = self._x.copy()

    def apply(self, v: np.ndarray) -> np.ndarray:
        """Virtual openings -> nozzle openings, ``u_bar + M (v - u_bar) - K x`` (not clipped)."""
        return self.u_bar + self.D @ (np.asarray(v, dtype=float) - self.u_bar) - self.K @ self._x

    def advance(self, u_applied) -> None:
        """The openings applied at this sample: ``x[k+1] = A x[k] + B (u - u_bar)``."""
        self._x_prev = self._x
        self._x = self.A @ self._x + self.B @ (np.asarray(u_applied, dtype=float) - self.u_bar)

    def replace_last(self, u_applied) -> None:
        """The openings of the last :meth:`advance` were ``u_applied`` instead (``observe_applied``)."""
        self._x = self.A @ self._x_prev + self.B @ (np.asarray(u_applied, dtype=float) - self.u_bar)

    def inverse(self, u: np.ndarray) -> np.ndarray:
        """Nozzle openings -> the virtual openings that hold them at steady state."""
        return self.u_bar + self._D_inv @ (np.asarray(u, dtype=float) - self.u_bar)

    def get_state(self) -> list[float]:
        return self._x.tolist()

    def set_state(self, x) -> None:
        x = np.asarray(x, dtype=float).reshape(-1)
        self._x = x.copy()
        self._x_prev = x.copy()
