"""Output-weighted MPC-PID fusion (paper Sec. 3.2, Eq. 21-22).

Per loop, ``u = w u_c + (1 - w) u_m`` (Eq. 22 with ``w' = 1 - w``, Eq. 21): ``u_c`` is the output of the
MPC-PID cascade and ``u_m`` the MPC's own opening, both computed from one MPC. The MPC's prediction is then
corrected with the fused input that is actually applied (:meth:`MPC.observe_applied`), not with ``u_m``.
With ``w = 0`` the fusion is the MPC alone, with ``w = 1`` the cascade alone.

The PID loops are not told about the fused input: they run as in the cascade (their anti-windup acts on their
own limits), so the two branches stay the controllers they are and only their outputs are blended.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import as_loop_vector, check_range, per_loop, settings_from_dict
from .cascade import Cascade
from .paper import PAPER_WEIGHTS

__all__ = ["Fusion", "FusionSettings"]


@dataclass(frozen=True)
class FusionSettings:
    """Fusion weights."""

    weights: tuple[float, ...] | float = PAPER_WEIGHTS
    """Cascade weight w_i of each loop, in [0, 1] (Eq. 22); the MPC gets 1 - w_i. Default: the paper's
    [0.625, 0.57, 0.25]; :func:`controllers.weights.optimal_weights` computes them for a given well."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "weights", per_loop(self.weights, "weights"))
        check_range("weights", self.weights, 0.0, 1.0)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "fusion") -> FusionSettings:
        return settings_from_dict(cls, {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}, where)


class Fusion(Cascade):
    """Cascade and MPC outputs blended per loop with weights ``w`` (Eq. 22)."""

    kind = "fusion"

    def __init__(self, cascade: Cascade, settings: FusionSettings | None = None) -> None:
        s = settings or FusionSettings()
        super().__init__(cascade.mpc, cascade.pid, cascade.decoupler, cascade.settings)
        self.fusion_settings = s
        self.w = as_loop_vector("weights", s.weights, self.n_loops)

    def set_weights(self, w) -> None:
        """Change the weights (e.g. for a weight sweep); each in [0, 1]."""
        w = as_loop_vector("weights", w, self.n_loops)
        check_range("weights", tuple(w), 0.0, 1.0)
        self.w = w

    def step(self, t: float, y, r) -> np.ndarray:
        u_c, u_m, r_c = self._inner(t, y, r)
        u = self._clip(self.w * u_c + (1.0 - self.w) * u_m)  # Eq. 22
        self.mpc.observe_applied(u)  # prediction corrected with the input actually applied
        extra = {}
        for i in range(self.n_loops):
            extra[f"u_m[{i + 1}]"] = float(u_m[i])
            extra[f"w[{i + 1}]"] = float(self.w[i])
        self._record(u_c, r_c, extra)
        return u
