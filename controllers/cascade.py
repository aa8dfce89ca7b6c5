"""MPC-PID cascade (paper Sec. 3.2, Fig. 6): the MPC in the outer loop gives the set-points of the decoupled
PID inner loops. Two structures (``CascadeSettings.structure``):

``"paper"`` (default, :class:`PaperCascade`)
    The paper's: the MPC's output *is* the inner loops' set-point, and the MPC is designed on the closed inner
    loop (set-point -> layer flow through the decoupled PID loops and the plant model,
    :func:`controllers.structures.inner_loop_model`). The MPC's output ``u_M`` is in opening units (see
    :mod:`controllers.structures`): the inner set-points are ``r_c = q_bar + S (u_M - beta_bar)``, the flows
    the openings ``u_M`` give in the linear design model, so Table 2's R keeps its unit. The MPC's prediction
    is updated with its own moves (its model input is u_M) and corrected with the measured flows (Eq. 18-19).
    It is the default because it is the structure the paper describes and evaluates (Fig. 6, Eq. 27b with
    w = 1), and the one whose limit the paper fusion reaches at w = 1.

``"planned_output"`` (:class:`PlannedOutputCascade`)
    This project's earlier structure: the MPC is designed on the plant, and the flows it *plans* to reach,
    ``y~(k + n | k)``, become the inner set-points (``inner_reference``: n = P by default). Its prediction is
    corrected with the input the cascade applies (the PID's), not with its own proposal.

In both, the PID loops' saturation and back-calculation act on their own limits, and the nozzle openings
stay in ``[u_min, u_max]`` (the decoupled openings are clipped).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .base import Controller, as_loop_vector, settings_from_dict, state_entries, state_info, state_vector
from .decoupler import DECOUPLERS, StateFeedbackDecoupler, StaticDecoupler
from .exceptions import ControllerInputError, ControllerSettingsError, ControllerStateError
from .mpc import MPC, MPCSettings
from .pid import PID
from .structures import SETPOINT_MAPS, StructureModel, generalized_model, setpoint_matrix

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["CASCADE_STRUCTURES", "CascadeSettings", "PaperCascade", "PlannedOutputCascade"]

#: valid values of :attr:`CascadeSettings.structure`
CASCADE_STRUCTURES = ("paper", "planned_output")


@dataclass(frozen=True)
class CascadeSettings:
    """How the MPC and the PID loops are connected (the cascade, and the fusion's cascade branch)."""

    structure: str = "paper"
    """"paper" (the MPC designed on the closed inner loop, its output the inner set-point) or
    "planned_output" (the MPC designed on the plant, its planned flow the inner set-point)."""
    inner_reference: str | int = "end"
    """"planned_output" only: which planned output is the inner set-point: "end" (y~(k+P), the planned flow at
    the end of the prediction horizon), "next" (y~(k+1)) or an integer n in 1..P (y~(k+n))."""
    decoupler: str = "static"
    """Decoupler of the inner loops: "static" (Eq. 20 at steady state, the default), "state_feedback" (Eq. 20's
    state feedback with placed poles, :class:`controllers.decoupler.StateFeedbackDecoupler`; "paper" structures
    only) or "none"."""
    setpoint_map: str = "full"
    """"paper" structures only: how the MPC's output u_M (openings) becomes the inner set-points,
    ``r_c = q_bar + S (u_M - beta_bar)``: "full" (S = G, the flows u_M gives in the design model; the inner
    loop then applies u_M at steady state) or "diagonal" (S = diag(G), each loop its own gain)."""

    def __post_init__(self) -> None:
        if not isinstance(self.structure, str) or self.structure not in CASCADE_STRUCTURES:
            raise ControllerSettingsError(
                f"structure must be one of {list(CASCADE_STRUCTURES)}, got {self.structure!r}"
            )
        ref = self.inner_reference
        if isinstance(ref, bool) or not (ref in ("end", "next") or (isinstance(ref, int) and ref >= 1)):
            raise ControllerSettingsError(f"inner_reference must be 'end', 'next' or an integer >= 1, got {ref!r}")
        if not isinstance(self.decoupler, str) or self.decoupler not in DECOUPLERS:
            raise ControllerSettingsError(f"decoupler must be one of {list(DECOUPLERS)}, got {self.decoupler!r}")
        if not isinstance(self.setpoint_map, str) or self.setpoint_map not in SETPOINT_MAPS:
            raise ControllerSettingsError(
                f"setpoint_map must be one of {list(SETPOINT_MAPS)}, got {self.setpoint_map!r}"
            )

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "cascade") -> CascadeSettings:
        return settings_from_dict(cls, data, where)


def _check_pair(mpc_loops: int, mpc_te: float, pid: PID) -> None:
    if pid.n_loops != mpc_loops or pid.te != mpc_te:
        raise ControllerSettingsError(
            f"MPC ({mpc_loops} loops, te {mpc_te} s) and PID ({pid.n_loops} loops, te {pid.te} s) differ"
        )


class PlannedOutputCascade(Controller):
    """MPC (designed on the plant) -> its planned flows as set-points -> decoupled PID inner loops.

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
        self,
        mpc: MPC,
        pid: PID,
        decoupler: StaticDecoupler | StateFeedbackDecoupler | None,
        settings: CascadeSettings | None = None,
    ) -> None:
        s = settings or CascadeSettings(structure="planned_output")
        _check_pair(mpc.n_loops, mpc.te, pid)
        if isinstance(decoupler, StateFeedbackDecoupler):
            raise ControllerSettingsError(
                "decoupler 'state_feedback' needs a paper structure (cascade/fusion structure 'paper' or "
                "'literal'); the planned-output cascade and the blend fusion take 'static' or 'none'"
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

    def _inner(self, y: ArrayLike, r: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MPC plan -> inner set-points -> PID -> decoupler. Returns (u_c, u_m, r_c)."""
        if not self.mpc._ready:
            raise ControllerInputError("MPC.step called before reset(u0, y0)")
        y = self._vector("y", y)
        u_m = self.mpc._step(y, self._vector("r", r))
        r_c = self.mpc._planned[:, self._ref_index].copy()
        v = self.pid._step(y, r_c)
        u_c = self._clip(v if self.decoupler is None else self.decoupler.apply(v))
        return u_c, u_m, r_c

    def _record(self, u_c: np.ndarray, r_c: np.ndarray, extra: tuple = ()) -> None:
        """``info``: the MPC's (``mpc.``), the PID's (``pid.``), per loop ``r_c[i]`` and ``u_c[i]``, then the
        groups ``extra`` (see :func:`_compose_info`)."""
        self._info = _compose_info(self, ((("r_c", "u_c"), (r_c, u_c)), *extra))

    def step(self, t: float, y: ArrayLike, r: ArrayLike) -> np.ndarray:  # noqa: ARG002 - the Controller interface
        u_c, _, r_c = self._inner(y, r)
        self.mpc.observe_applied(u_c)  # the cascade applies the PID's input
        self._u_c = u_c
        self._record(u_c, r_c)
        return u_c.copy()

    def observe_applied(self, u) -> None:
        self.mpc.observe_applied(u)

    #: ``kind`` of this structure's saved states
    state_kind = "cascade/planned_output"

    def get_state(self) -> dict[str, Any]:
        """The MPC's and the PID's states, the last cascade opening and ``info``."""
        return {
            "kind": self.state_kind,
            "mpc": self.mpc.get_state(),
            "pid": self.pid.get_state(),
            "u_c": self._u_c.tolist(),
            "info": dict(self._info),
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`get_state` (validated completely first; nothing changes if it is invalid)."""
        st = state_entries("cascade state", state, self.state_kind, ("mpc", "pid", "u_c", "info"))
        u_c = state_vector("cascade state u_c", st["u_c"], self.n_loops)
        info = state_info("cascade state info", st["info"])
        _restore_parts(((self.mpc, st["mpc"]), (self.pid, st["pid"])))
        self._u_c, self._info = u_c, info


def _compose_info(ctrl: Any, groups: tuple[tuple[tuple[str, ...], tuple[np.ndarray, ...]], ...]) -> dict[str, float]:
    """A composite controller's ``info``: its MPC's entries prefixed ``mpc.``, its PID's ``pid.``, then for each
    group ``(names, vectors)`` the entries ``name[i]`` loop by loop (``name[1]`` of every name, then ``name[2]``
    ...), the values of ``names[k]`` from ``vectors[k]``."""
    mpc_info, pid_info = ctrl.mpc._info, ctrl.pid._info
    layout = tuple(names for names, _ in groups)
    key = (ctrl.mpc._info_keys, ctrl.pid._info_keys, layout)
    cached = ctrl.__dict__.get("_info_names")
    if cached is None or cached[0] != key:
        n = ctrl.n_loops
        names = [*(f"mpc.{k}" for k in mpc_info), *(f"pid.{k}" for k in pid_info)]
        for group in layout:
            names += [f"{name}[{i + 1}]" for i in range(n) for name in group]
        cached = (key, tuple(names))
        ctrl._info_names = cached
    values = [*mpc_info.values(), *pid_info.values()]
    for group, vectors in groups:
        cols = np.empty((ctrl.n_loops, len(group)))
        for k, v in enumerate(vectors):
            cols[:, k] = v
        values += cols.reshape(-1).tolist()
    return dict(zip(cached[1], values, strict=True))


def _restore_parts(parts: tuple[tuple[Controller, Any], ...]) -> None:
    """Restore several parts' states: all validated (by restoring) before any stays changed."""
    saved = [c.get_state() for c, _ in parts]
    done = 0
    try:
        for c, st in parts:
            c.set_state(st)
            done += 1
    except BaseException:
        for (c, _), old in zip(parts[:done], saved, strict=False):
            c.set_state(old)
        raise


class PaperCascade(Controller):
    """The paper's cascade: an MPC designed on the closed inner loop, whose output is the inner set-point.

    Each sample: ``u_M = MPC(y, r)`` (Eq. 16-19 on the inner-loop model); ``r_c = q_bar + S (u_M - beta_bar)``;
    ``v = PID(r_c, y)``; openings ``u = clip(beta_bar + D (v - beta_bar))`` (static decoupler D, Eq. 20).

    Parameters
    ----------
    model : fmu_plant.linear.LinearModel
        Plant design model (operating point, static gain, state space).
    pid : PID
        Inner loops (same loops and sampling period as the model).
    decoupler : StaticDecoupler or None
    mpc_settings : MPCSettings
        Outer MPC (Table 2). Its opening bounds bound u_M, so the inner set-points stay in
        ``q_bar + S ([u_min, u_max] - beta_bar)``.
    settings : CascadeSettings
        ``setpoint_map`` is used.

    Notes
    -----
    :meth:`observe_applied` leaves the MPC alone: its model input is its own u_M, which it applied; an input
    that reached the plant differently shows in the measured flows and is corrected through Eq. 18. (A
    state-feedback decoupler's model state follows the observed openings.)
    """

    kind = "cascade"

    def __init__(
        self,
        model: Any,
        pid: PID,
        decoupler: StaticDecoupler | StateFeedbackDecoupler | None,
        mpc_settings: MPCSettings | None = None,
        settings: CascadeSettings | None = None,
    ) -> None:
        s = settings or CascadeSettings()
        ms = mpc_settings or MPCSettings()
        n = model.n_layers
        _check_pair(n, float(model.te), pid)
        super().__init__(n, float(model.te), as_loop_vector("u_min", ms.u_min, n), as_loop_vector("u_max", ms.u_max, n))
        self.model, self.pid, self.decoupler, self.settings, self.mpc_settings = model, pid, decoupler, s, ms
        self.S = setpoint_matrix(model.gain, s.setpoint_map)
        try:
            self._S_inv = np.linalg.inv(self.S)
        except np.linalg.LinAlgError:
            raise ControllerSettingsError("setpoint_map: the design model's static gain is singular") from None
        self._design_weights(self._initial_weights())

    def _design_weights(self, w: np.ndarray) -> None:
        """(Re)design the MPC on the generalized system for the cascade weights w (1: the inner loop)."""
        self.w = np.asarray(w, dtype=float).copy()
        self.design: StructureModel = generalized_model(
            self.model, self.pid, self.decoupler, self.w, self.settings.setpoint_map, self._model_form()
        )
        self.design.check_settling(self.kind)
        self.mpc = MPC.from_linear_model(self.design, self.mpc_settings)

    def _initial_weights(self) -> np.ndarray:
        return np.ones(self.n_loops)  # the cascade: the inner loop only

    def _model_form(self) -> str:
        return "closed-loop"

    def setpoint(self, u_m: np.ndarray) -> np.ndarray:
        """Inner set-points of the MPC output u_M (openings): ``r_c = q_bar + S (u_M - beta_bar)``, m^3/h."""
        return self.model.q_bar + self.S @ (np.asarray(u_m, dtype=float) - self.model.beta_bar)

    def virtual_opening(self, q: np.ndarray) -> np.ndarray:
        """The u_M whose inner set-points are the flows ``q``: ``beta_bar + S^-1 (q - q_bar)`` (not clipped)."""
        return self.model.beta_bar + self._S_inv @ (np.asarray(q, dtype=float) - self.model.q_bar)

    def _start(self, u0: np.ndarray, y0: np.ndarray, w: np.ndarray) -> None:
        """Reset the MPC at ``u_M0 = (1 - w) u0 + w m0`` (m0: the virtual opening of y0) and the PID bumplessly at
        the applied openings: each limit (w = 0 direct, w = 1 cascade) then starts without a bump."""
        m0 = self._clip(self.virtual_opening(y0))
        self.mpc.reset(self._clip((1.0 - w) * u0 + w * m0), y0)
        v0 = u0 if self.decoupler is None else np.clip(self.decoupler.inverse(u0), self.pid.u_min, self.pid.u_max)
        self.pid.reset(v0, y0)
        if isinstance(self.decoupler, StateFeedbackDecoupler):
            self.decoupler.reset(u0)  # the model state of the openings u0 held (the plant at rest)
        self._info = {}

    def _applied(self, u: np.ndarray) -> None:
        """The openings of this sample: a state-feedback decoupler's model state moves on with them."""
        if isinstance(self.decoupler, StateFeedbackDecoupler):
            self.decoupler.advance(u)

    def observe_applied(self, u) -> None:
        """The MPC's model input is its own u_M (nothing to do); a state-feedback decoupler's model state is
        driven by the openings ``u`` instead of the controller's own output."""
        if isinstance(self.decoupler, StateFeedbackDecoupler):
            self.decoupler.replace_last(self._clip(self._vector("u", u)))

    def reset(self, u0, y0) -> None:
        u0 = self._clip(self._vector("u0", u0))
        y0 = self._vector("y0", y0)
        self._start(u0, y0, np.ones(self.n_loops))

    def _branches(self, y: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MPC -> u_M -> set-points -> PID -> decoupler. Returns (u_M, r_c, u_c)."""
        u_m = self.mpc._step(y, r)  # prediction updated with its own move (Eq. 19)
        r_c = self.model.q_bar + self.S @ (u_m - self.model.beta_bar)  # self.setpoint(u_m)
        v = self.pid._step(y, r_c)
        u_c = self._clip(v if self.decoupler is None else self.decoupler.apply(v))
        return u_m, r_c, u_c

    def _record(self, u_m: np.ndarray, r_c: np.ndarray, u_c: np.ndarray, weights: np.ndarray | None = None) -> None:
        """``info``: the MPC's (``mpc.``), the PID's (``pid.``), then per loop ``u_m[i]``, ``r_c[i]``, ``u_c[i]``,
        then ``w[i]`` of every loop if ``weights`` are given."""
        groups: tuple[tuple[tuple[str, ...], tuple[np.ndarray, ...]], ...] = ((("u_m", "r_c", "u_c"), (u_m, r_c, u_c)),)
        if weights is not None:
            groups += (((("w",), (weights,))),)
        self._info = _compose_info(self, groups)

    def step(self, t: float, y: ArrayLike, r: ArrayLike) -> np.ndarray:  # noqa: ARG002 - the Controller interface
        yv = self._vector("y", y)
        rv = self._vector("r", r)
        u_m, r_c, u_c = self._branches(yv, rv)
        self._applied(u_c)
        self._record(u_m, r_c, u_c)
        return u_c.copy()

    #: ``kind`` of this structure's saved states
    state_kind = "cascade/paper"

    def _state_keys(self) -> tuple[str, ...]:
        sf = isinstance(self.decoupler, StateFeedbackDecoupler)
        return ("w", "mpc", "pid", "info", *(("decoupler",) if sf else ()))

    def get_state(self) -> dict[str, Any]:
        """The design weights w (1 for the cascade), the MPC's and the PID's states and ``info`` (and a
        state-feedback decoupler's model state, ``decoupler``)."""
        st = {
            "kind": self.state_kind,
            "w": self.w.tolist(),
            "mpc": self.mpc.get_state(),
            "pid": self.pid.get_state(),
            "info": dict(self._info),
        }
        if isinstance(self.decoupler, StateFeedbackDecoupler):
            st["decoupler"] = self.decoupler.get_state()
        return st

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`get_state`. A state saved with other weights redesigns the MPC for them (the fusion's
        :meth:`set_weights`); validated completely first, nothing changes if it is invalid."""
        st = state_entries(f"{self.kind} state", state, self.state_kind, self._state_keys())
        w = state_vector(f"{self.kind} state w", st["w"], self.n_loops)
        x_dec = None
        if isinstance(self.decoupler, StateFeedbackDecoupler):
            x_dec = state_vector(f"{self.kind} state decoupler", st["decoupler"], self.decoupler.A.shape[0])
        if np.any((w < 0.0) | (w > 1.0)):
            raise ControllerStateError(f"{self.kind} state w must be in [0, 1], got {w.tolist()}")
        info = state_info(f"{self.kind} state info", st["info"])
        if np.array_equal(w, self.w):
            _restore_parts(((self.mpc, st["mpc"]), (self.pid, st["pid"])))
        else:
            self._restore_redesigned(w, st["mpc"], st["pid"])
        if x_dec is not None and isinstance(self.decoupler, StateFeedbackDecoupler):
            self.decoupler.set_state(x_dec)
        self._info = info

    def _restore_redesigned(self, w: np.ndarray, mpc_state: Any, pid_state: Any) -> None:
        """Restore a state saved with other weights: redesign for them, restore, keep the old design on failure."""
        if self.kind == "cascade":
            raise ControllerStateError(f"cascade state w must be all 1 (the inner loop), got {w.tolist()}")
        old = (self.w, self.design, self.mpc)
        try:
            self._design_weights(w)
            _restore_parts(((self.mpc, mpc_state), (self.pid, pid_state)))
        except BaseException:
            self.w, self.design, self.mpc = old
            raise
