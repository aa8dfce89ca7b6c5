"""MPC-PID cascade (paper Sec. 3.2, Fig. 6): the MPC in the outer loop gives the set-points of the decoupled
PID inner loops.

Both loops act on the layer flows. Each sample the MPC plans its moves from the input applied last; the
flows it plans to reach, ``y~(k + n | k)``, become the inner set-points ``r_c`` (``inner_reference``: n = P,
the end of the prediction horizon, by default; "next" is n = 1). The PID loops track ``r_c`` through the
static decoupler, and the MPC's prediction is corrected with the input the cascade applies (the PID's), not
with its own proposal, so its model stays in step with the plant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import Controller, settings_from_dict
from .decoupler import StaticDecoupler
from .exceptions import ControllerSettingsError
from .mpc import MPC
from .pid import PID

__all__ = ["Cascade", "CascadeSettings"]


@dataclass(frozen=True)
class CascadeSettings:
    """How the MPC and the PID loops are connected."""

    inner_reference: str | int = "end"
    """Which planned output is the inner set-point: "end" (y~(k+P), the planned flow at the end of the
    prediction horizon), "next" (y~(k+1)) or an integer n in 1..P (y~(k+n))."""
    decoupler: str = "static"
    """Decoupler of the inner loops: "static" (Eq. 20 at steady state) or "none"."""

    def __post_init__(self) -> None:
        ref = self.inner_reference
        if isinstance(ref, bool) or not (ref in ("end", "next") or (isinstance(ref, int) and ref >= 1)):
            raise ControllerSettingsError(f"inner_reference must be 'end', 'next' or an integer >= 1, got {ref!r}")
        if self.decoupler not in ("static", "none"):
            raise ControllerSettingsError(f"decoupler must be 'static' or 'none', got {self.decoupler!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "cascade") -> CascadeSettings:
        return settings_from_dict(cls, data, where)


class Cascade(Controller):
    """MPC outer loop -> decoupled PID inner loops.

    Parameters
    ----------
    mpc : MPC
    pid : PID
        Inner loops (same sampling period and number of loops as the MPC).
    decoupler : StaticDecoupler or None
    settings : CascadeSettings
    """

    kind = "cascade"

    def __init__(
        self, mpc: MPC, pid: PID, decoupler: StaticDecoupler | None, settings: CascadeSettings | None = None
    ) -> None:
        s = settings or CascadeSettings()
        if pid.n_loops != mpc.n_loops or pid.te != mpc.te:
            raise ControllerSettingsError(
                f"MPC ({mpc.n_loops} loops, te {mpc.te} s) and PID ({pid.n_loops} loops, te {pid.te} s) differ"
            )
        super().__init__(mpc.n_loops, mpc.te, mpc.u_min, mpc.u_max)
        ref = s.inner_reference
        self._ref_index = mpc.P - 1 if ref == "end" else 0 if ref == "next" else int(ref) - 1
        if not 0 <= self._ref_index < mpc.P:
            raise ControllerSettingsError(f"inner_reference must be <= the prediction horizon {mpc.P}, got {ref!r}")
        self.mpc, self.pid, self.decoupler, self.settings = mpc, pid, decoupler, s
        self._u_c = mpc.u_min.copy()

    def reset(self, u0, y0) -> None:
        u0 = self._clip(self._vector("u0", u0))
        y0 = self._vector("y0", y0)
        self.mpc.reset(u0, y0)
        v0 = u0 if self.decoupler is None else np.clip(self.decoupler.inverse(u0), self.pid.u_min, self.pid.u_max)
        self.pid.reset(v0, y0)
        self._u_c = u0.copy()
        self._info = {}

    def _inner(self, t: float, y, r) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MPC plan -> inner set-points -> PID -> decoupler. Returns (u_c, u_m, r_c)."""
        u_m = self.mpc.step(t, y, r)
        r_c = self.mpc.planned_outputs[:, self._ref_index]
        v = self.pid.step(t, y, r_c)
        u_c = self._clip(v if self.decoupler is None else self.decoupler.apply(v))
        return u_c, u_m, r_c

    def _record(self, u_c: np.ndarray, r_c: np.ndarray, extra: dict[str, float] | None = None) -> None:
        info = {f"mpc.{k}": v for k, v in self.mpc.info.items()}
        info.update({f"pid.{k}": v for k, v in self.pid.info.items()})
        for i in range(self.n_loops):
            info[f"r_c[{i + 1}]"] = float(r_c[i])
            info[f"u_c[{i + 1}]"] = float(u_c[i])
        info.update(extra or {})
        self._info = info

    def step(self, t: float, y, r) -> np.ndarray:
        u_c, _, r_c = self._inner(t, y, r)
        self.mpc.observe_applied(u_c)  # the cascade applies the PID's input
        self._u_c = u_c
        self._record(u_c, r_c)
        return u_c.copy()

    def observe_applied(self, u) -> None:
        self.mpc.observe_applied(u)
