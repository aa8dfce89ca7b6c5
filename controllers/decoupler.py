"""Decoupler for the inner PID loops (paper Sec. 3.2, Eq. 20), designed from the plant's linear model.

:class:`StaticDecoupler` is the steady-state decoupler ``D = G(1)^-1 diag(G(1))``: the PID of loop i
commands a *virtual* opening ``v_i`` and the nozzles get ``u = u_bar + D (v - u_bar)``, so that at steady
state ``G (u - u_bar) = diag(G) (v - u_bar)``: loop i moves only its own flow, with its own gain, and the
Table 3 tuning keeps its single-loop meaning.

In this plant the flow gain is static (the hydraulics) and each nozzle has one actuator, so the transfer
matrix is ``G(z) ~ G(1) diag(A_i(z))`` up to the 25-50 ms wave delays of Eq. 14. When the actuators are
alike, ``A_i = A``, the static decoupler therefore decouples the dynamics too: ``G(z) D = A(z) diag(G(1))``.
The paper's state-feedback decoupling (Eq. 20, Falb-Wolovich) would achieve the same through feedback of the
actuator states, which the controllers do not measure; it is not implemented (see the README).
"""

from __future__ import annotations

import numpy as np

from .exceptions import ControllerSettingsError

__all__ = ["StaticDecoupler"]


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
