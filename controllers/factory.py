"""Build any of the four controllers from one settings object and the plant's linear design model."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .base import Controller
from .cascade import CascadeSettings, PaperCascade, PlannedOutputCascade
from .decoupler import StaticDecoupler
from .exceptions import ControllerSettingsError
from .fusion import BlendFusion, FusionSettings, PaperFusion
from .mpc import MPC, MPCSettings
from .pid import PID, PIDSettings

__all__ = ["CONTROLLER_KINDS", "ControllerConfig", "build_controller"]

#: the controllers of the paper's comparison, in its order
CONTROLLER_KINDS = ("pid", "mpc", "cascade", "fusion")


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of every controller; each controller uses the parts it needs."""

    pid: PIDSettings = field(default_factory=PIDSettings)
    """PID loops (the PID controller, and the inner loops of the cascade and the fusion)."""
    mpc: MPCSettings = field(default_factory=MPCSettings)
    """MPC (the MPC controller, and the outer loop of the cascade and the fusion)."""
    cascade: CascadeSettings = field(default_factory=CascadeSettings)
    """How the cascade (and the fusion's cascade branch) connect MPC and PID."""
    fusion: FusionSettings = field(default_factory=FusionSettings)
    """Fusion weights and structure."""

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "controllers") -> ControllerConfig:
        """From a scenario's ``[controllers]`` table with sub-tables ``pid``, ``mpc``, ``cascade``, ``fusion``."""
        if not isinstance(data, Mapping):
            raise ControllerSettingsError(f"{where} must be a table, got {data!r}")
        parts = {"pid": PIDSettings, "mpc": MPCSettings, "cascade": CascadeSettings, "fusion": FusionSettings}
        unknown = sorted(set(data) - set(parts))
        if unknown:
            raise ControllerSettingsError(f"{where}: unknown table(s) {unknown}; valid: {sorted(parts)}")
        return cls(**{k: parts[k].from_dict(dict(data.get(k, {})), f"{where}.{k}") for k in parts})


def build_controller(kind: str, model: Any, config: ControllerConfig | None = None) -> Controller:
    """A controller of ``kind`` ("pid", "mpc", "cascade" or "fusion") designed on ``model``.

    The cascade's structure is ``config.cascade.structure`` ("paper": :class:`PaperCascade`, "planned_output":
    :class:`PlannedOutputCascade`), the fusion's ``config.fusion.structure`` ("paper": :class:`PaperFusion`,
    "blend": :class:`BlendFusion`, whose cascade branch is always the planned-output cascade).

    Parameters
    ----------
    kind : str
    model : fmu_plant.linear.LinearModel
        The linear design model (operating point, static gain, step response, te).
    config : ControllerConfig, optional
    """
    cfg = config or ControllerConfig()
    n, te = model.n_layers, model.te
    if kind == "pid":
        return PID(cfg.pid, n, te)
    if kind not in CONTROLLER_KINDS:
        raise ControllerSettingsError(f"controller must be one of {list(CONTROLLER_KINDS)}, got {kind!r}")
    if kind == "mpc":
        return MPC.from_linear_model(model, cfg.mpc)
    dec = StaticDecoupler.from_linear_model(model) if cfg.cascade.decoupler == "static" else None
    pid = PID(cfg.pid, n, te)
    if kind == "cascade" and cfg.cascade.structure == "paper":
        return PaperCascade(model, pid, dec, cfg.mpc, cfg.cascade)
    if kind == "fusion" and cfg.fusion.structure == "paper":
        return PaperFusion(model, pid, dec, cfg.mpc, cfg.cascade, cfg.fusion)
    cascade = PlannedOutputCascade(MPC.from_linear_model(model, cfg.mpc), pid, dec, cfg.cascade)
    if kind == "cascade":
        return cascade
    return BlendFusion(cascade, cfg.fusion)
