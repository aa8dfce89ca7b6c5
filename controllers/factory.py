"""Build any controller kind from one settings object and the plant's linear design model."""

from __future__ import annotations

from .base import Controller
from .config import ControllerConfig
from .model import DesignModel
from .registry import CONTROLLER_KINDS, controller_kind

__all__ = ["CONTROLLER_KINDS", "ControllerConfig", "build_controller"]


def build_controller(kind: str, model: DesignModel, config: ControllerConfig | None = None) -> Controller:
    """A controller of ``kind`` (a name of :data:`controllers.registry.KINDS`: "pid", "mpc", "cascade" or
    "fusion") designed on ``model``.

    The cascade's structure is ``config.cascade.structure`` ("paper": :class:`~controllers.cascade.PaperCascade`,
    "planned_output": :class:`~controllers.cascade.PlannedOutputCascade`), the fusion's
    ``config.fusion.structure`` ("paper": :class:`~controllers.fusion.PaperFusion`, "blend":
    :class:`~controllers.fusion.BlendFusion`, whose cascade branch is always the planned-output cascade).

    Parameters
    ----------
    kind : str
    model : controllers.model.DesignModel
        The linear design model (operating point, static gain, step response, te), e.g.
        :class:`fmu_plant.linear.LinearModel`.
    config : ControllerConfig, optional

    Raises
    ------
    ControllerSettingsError
        ``kind`` is not a registered kind.
    """
    return controller_kind(kind).build(model, config or ControllerConfig())
