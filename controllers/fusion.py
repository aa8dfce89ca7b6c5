"""Output-weighted MPC-PID fusion (paper Sec. 3.2, Eq. 21-28, Figs. 6-7). Three structures
(``FusionSettings.structure``):

``"paper"`` (default, :class:`PaperFusion`)
    One MPC, designed on the generalized system of Eq. 23b-24a for the given weights
    (:func:`controllers.structures.generalized_model`). Its accumulated output ``u_M`` (openings; its prediction
    is updated with its own moves, Eq. 19/28) drives both branches: the *direct branch* applies ``u_M`` as the
    openings ("applied directly to the object", Eq. 22's ``w' = 1 - w`` part, no decoupler); the *cascade
    branch* is the decoupled PID tracking the set-points ``r_c = q_bar + S (u_M - beta_bar)``. Per loop::

        u = clip((1 - w) u_M + w clip(beta_bar + D (v - beta_bar)))      (Eq. 22, 27b)
        v = PID(r_c, y)

    and the MPC's prediction is corrected with the measured flows at the next sample (Eq. 28, i.e. Eq. 18).
    ``w = 0`` is exactly the MPC alone (the generalized system is then the plant), ``w = 1`` exactly the paper
    cascade (:class:`controllers.cascade.PaperCascade`). It is the default because it is the fusion the paper
    describes and analyses (Figs. 6-7, Eq. 23-33); the blend is kept for comparison.

    Where the paper is garbled: Eq. 27b applies the PID's transfer function to ``u_M`` itself
    (``u* = u_M {I + w [PID(z) - I]}``), i.e. a PID without feedback; here the PID closes its loop on the
    measured flows, as in Fig. 6. Eq. 23b superposes two plant copies; the default design model is the one
    closed loop that actually runs (see :mod:`controllers.structures`; ``generalized_model = "superposition"``
    gives the two-copy form for comparison).

    Constraints: the MPC's hard bounds (``u_min``/``u_max``, ``du_max`` of the MPC settings) bound ``u_M`` and
    its moves, so the direct branch is always a valid opening; the PID's own saturation ``[u_min, u_max]`` and
    back-calculation act on its own output ``v``, as in the cascade (it is not told the blended input, so the
    cascade branch stays the controller it is at w = 1); the decoupled and the blended openings are clipped to
    the MPC's opening limits, so the applied openings stay in [0, 1].

``"literal"`` (:class:`LiteralFusion`)
    Eq. 23b as printed: the MPC designed on the printed generalized system, and at run time the weighted
    feedback ``u_M - w (y - q_bar)`` driving the PID (in flows) and the direct branch (in openings, through
    ``S^-1``). ``w = 0`` is the MPC, ``w = 1`` the paper cascade, exactly; docs/REPRODUCTION.md shows what it
    does in between on the paper's plant (stable, but every PID weight overshoots).

``"blend"`` (:class:`BlendFusion`)
    This project's earlier structure: ``u = w u_c + (1 - w) u_m`` with ``u_c`` the output of the
    planned-output cascade and ``u_m`` the output of the MPC designed on the plant, the MPC's prediction
    corrected with the blended input.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .base import as_loop_vector, check_range, per_loop, settings_from_dict, state_entries, state_info, state_vector
from .cascade import PaperCascade, PlannedOutputCascade, _restore_parts
from .exceptions import ControllerSettingsError, ControllerStateError
from .paper import PAPER_WEIGHTS
from .structures import MODEL_FORMS

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["FUSION_STRUCTURES", "OVERSHOOT_TOLERANCE", "BlendFusion", "FusionSettings", "LiteralFusion", "PaperFusion"]

#: valid values of :attr:`FusionSettings.structure`
FUSION_STRUCTURES = ("paper", "blend", "literal")

#: the overshoot (fraction of the step) that counts as none in the weight analysis (Sec. 3.3), by default
OVERSHOOT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class FusionSettings:
    """Fusion weights and structure."""

    weights: tuple[float, ...] | float = PAPER_WEIGHTS
    """Cascade weight w_i of each loop, in [0, 1] (Eq. 22); the direct MPC branch gets 1 - w_i. Default: the
    paper's [0.625, 0.57, 0.25]; :func:`controllers.weights.optimal_weights` computes them for a given well."""
    structure: str = "paper"
    """"paper" (one MPC on the generalized system, its output u_M driving both branches), "blend" (the
    planned-output cascade's and the plant MPC's outputs blended) or "literal" (Eq. 23b as printed: the
    weighted feedback ``u - w C_m x_mo``, :class:`LiteralFusion`)."""
    generalized_model: str = "closed-loop"
    """"paper" structure only: the MPC's design model, "closed-loop" (the one plant with both branches, the
    loop that runs) or "superposition" (Eq. 23b's two plant copies, for comparison)."""
    overshoot_tolerance: float = OVERSHOOT_TOLERANCE
    """The first-peak overshoot, as a fraction of the set-point step, that the weight analysis (Sec. 3.3,
    :func:`controllers.weights.optimal_weights`) counts as none: a weight with ``sigma(w) <= overshoot_tolerance``
    is in W*. Default 1e-3 (0.1 % of the step). It decides w* on the paper's plant, whose sigma(w) rises from 0
    at w = 0 without a critical peak. The controller itself does not use it."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "weights", per_loop(self.weights, "weights"))
        check_range("weights", self.weights, 0.0, 1.0)
        if not isinstance(self.structure, str) or self.structure not in FUSION_STRUCTURES:
            raise ControllerSettingsError(f"structure must be one of {list(FUSION_STRUCTURES)}, got {self.structure!r}")
        tol = self.overshoot_tolerance
        if isinstance(tol, bool) or not isinstance(tol, int | float) or not (0.0 <= float(tol) < 1.0):
            raise ControllerSettingsError(
                f"overshoot_tolerance must be a number in [0, 1) (a fraction of the step), got {tol!r}"
            )
        object.__setattr__(self, "overshoot_tolerance", float(tol))
        if not isinstance(self.generalized_model, str) or self.generalized_model not in MODEL_FORMS:
            raise ControllerSettingsError(
                f"generalized_model must be one of {list(MODEL_FORMS)}, got {self.generalized_model!r}"
            )

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "fusion") -> FusionSettings:
        return settings_from_dict(cls, {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}, where)


def _weight_vector(w: Any, n: int) -> np.ndarray:
    v = as_loop_vector("weights", w, n)
    check_range("weights", tuple(v), 0.0, 1.0)
    return v


class PaperFusion(PaperCascade):
    """The paper's fusion: one MPC on the generalized system, its output u_M driving the direct and the
    cascade branch, blended per loop with the weights w (Eq. 22-28).

    Parameters
    ----------
    model, pid, decoupler, mpc_settings, settings
        As :class:`controllers.cascade.PaperCascade` (``settings`` is the cascade branch's).
    fusion_settings : FusionSettings
        Weights and design-model form.
    """

    kind = "fusion"
    state_kind = "fusion/paper"

    def __init__(
        self,
        model: Any,
        pid: Any,
        decoupler: Any,
        mpc_settings: Any = None,
        settings: Any = None,
        fusion_settings: FusionSettings | None = None,
    ) -> None:
        self.fusion_settings = fusion_settings or FusionSettings()
        self._w0 = _weight_vector(self.fusion_settings.weights, model.n_layers)  # a clear error before any design
        super().__init__(model, pid, decoupler, mpc_settings, settings)

    def _initial_weights(self) -> np.ndarray:
        return self._w0

    def _model_form(self) -> str:
        return self.fusion_settings.generalized_model

    def set_weights(self, w) -> None:
        """Change the weights (each in [0, 1]) and redesign the MPC on the generalized system for them."""
        w = _weight_vector(w, self.n_loops)
        if not np.array_equal(w, self.w):
            self._design_weights(w)

    def reset(self, u0, y0) -> None:
        u0 = self._clip(self._vector("u0", u0))
        y0 = self._vector("y0", y0)
        self._start(u0, y0, self.w)

    def step(self, t: float, y: ArrayLike, r: ArrayLike) -> np.ndarray:  # noqa: ARG002 - the Controller interface
        yv = self._vector("y", y)
        rv = self._vector("r", r)
        u_m, r_c, u_c = self._branches(yv, rv)
        u = self._clip((1.0 - self.w) * u_m + self.w * u_c)  # Eq. 22: direct branch u_M, cascade branch u_c
        self._applied(u)
        self._record(u_m, r_c, u_c, self.w)
        return u


class LiteralFusion(PaperFusion):
    """The fusion of Eq. 23b read as printed: both branches are driven by the *weighted feedback*
    ``u_M - w C_m x_mo``.

    The MPC is designed on Eq. 23b's system as printed (:meth:`controllers.structures._Parts.literal`: two plant
    copies, the cascade copy's weighted output fed back to the PID and subtracted from the direct copy's
    input). At run time the one flow measurement stands for ``C_m x_mo`` (the controller has no other), so per
    loop::

        v   = PID(r_c, q_bar + w (y - q_bar))                       (Eq. 23b's -B_p C_m w x_mo)
        u_d = u_M - S^-1 w (y - q_bar)                               (Eq. 23b's -B_m C_m w x_mo)
        u   = clip((1 - w) u_d + w clip(beta_bar + D (v - beta_bar)))  (Eq. 22)

    ``w = 1`` is the paper cascade (the direct branch has weight 0); ``w = 0`` is the MPC alone (the PID sees
    no feedback, integrates against its limits and is weighted 0). In between the PID's integral drives
    ``w_i (y_i - q_bar_i)`` to ``[S (u_M - beta_bar)]_i`` while the MPC drives y to the set-point: the two
    integrators agree only through u_M, so the loop is a different system from the design model (see
    docs/REPRODUCTION.md for what it does on the paper's plant).
    """

    state_kind = "fusion/literal"

    def _model_form(self) -> str:
        return "literal"

    def _design_weights(self, w: np.ndarray) -> None:
        super()._design_weights(w)
        self._S_inv_w = self._S_inv @ np.diag(self.w)

    def step(self, t: float, y: ArrayLike, r: ArrayLike) -> np.ndarray:  # noqa: ARG002 - the Controller interface
        yv = self._vector("y", y)
        rv = self._vector("r", r)
        dy = yv - self.model.q_bar
        u_m = self.mpc._step(yv, rv)  # the MPC's correction uses the measured flows (Eq. 18)
        r_c = self.model.q_bar + self.S @ (u_m - self.model.beta_bar)
        v = self.pid._step(self.model.q_bar + self.w * dy, r_c)
        u_c = self._clip(v if self.decoupler is None else self.decoupler.apply(v))
        u_d = u_m - self._S_inv_w @ dy
        u = self._clip((1.0 - self.w) * u_d + self.w * u_c)
        self._applied(u)
        self._record(u_m, r_c, u_c, self.w)
        return u


class BlendFusion(PlannedOutputCascade):
    """The planned-output cascade's and the plant MPC's outputs blended per loop with weights ``w`` (Eq. 22).

    ``u = w u_c + (1 - w) u_m``: ``u_c`` is the output of the planned-output cascade and ``u_m`` the MPC's own
    opening, both from one MPC designed on the plant; its prediction is corrected with the blended input
    actually applied (:meth:`MPC.observe_applied`). The PID loops run as in the cascade. ``w = 0`` is the MPC
    alone, ``w = 1`` the planned-output cascade alone.

    Parameters
    ----------
    cascade : PlannedOutputCascade
        The planned-output cascade whose MPC, PID loops and decoupler the fusion uses.
    settings : FusionSettings, optional
        The weights (default: ``FusionSettings(structure="blend")``).
    """

    kind = "fusion"

    def __init__(self, cascade: PlannedOutputCascade, settings: FusionSettings | None = None) -> None:
        s = settings or FusionSettings(structure="blend")
        super().__init__(cascade.mpc, cascade.pid, cascade.decoupler, cascade.settings)
        self.fusion_settings = s
        self.w = _weight_vector(s.weights, self.n_loops)

    def set_weights(self, w) -> None:
        """Change the weights (e.g. for a weight sweep); each in [0, 1]."""
        self.w = _weight_vector(w, self.n_loops)

    def step(self, t: float, y: ArrayLike, r: ArrayLike) -> np.ndarray:  # noqa: ARG002 - the Controller interface
        u_c, u_m, r_c = self._inner(y, r)
        u = self._clip(self.w * u_c + (1.0 - self.w) * u_m)  # Eq. 22
        self.mpc.observe_applied(u)  # prediction corrected with the input actually applied
        self._record(u_c, r_c, ((("u_m", "w"), (u_m, self.w)),))
        return u

    state_kind = "fusion/blend"

    def get_state(self) -> dict[str, Any]:
        """The weights, the MPC's and the PID's states, the last cascade opening and ``info``."""
        return {**super().get_state(), "w": self.w.tolist()}

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`get_state` (validated completely first; nothing changes if it is invalid)."""
        st = state_entries("fusion state", state, self.state_kind, ("w", "mpc", "pid", "u_c", "info"))
        w = state_vector("fusion state w", st["w"], self.n_loops)
        if np.any((w < 0.0) | (w > 1.0)):
            raise ControllerStateError(f"fusion state w must be in [0, 1], got {w.tolist()}")
        u_c = state_vector("fusion state u_c", st["u_c"], self.n_loops)
        info = state_info("fusion state info", st["info"])
        _restore_parts(((self.mpc, st["mpc"]), (self.pid, st["pid"])))
        self.w, self._u_c, self._info = w, u_c, info
