"""What the controllers are built from, given a scenario: the linear design model and the settings in use.

Everything a run derives from the scenario before its first sample lives here (and nowhere in the scenario
parser, which only parses): :func:`design_model` linearises the *design* well, :func:`controller_config`
gives the controller settings a run uses (with ``total_flow_min = "Pm"`` worked out as a flow).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from controllers.factory import ControllerConfig
from controllers.fusion import FusionSettings
from fmu_plant.hydraulics import flow_at_pressure
from fmu_plant.linear import LinearModel, linearize

from .exceptions import ScenarioError
from .scenario import Scenario

__all__ = ["controller_config", "design_model", "total_flow_min"]


def design_model(scenario: Scenario) -> LinearModel:
    """The linear model the controllers are designed on: the *design* well at its initial openings."""
    return linearize(scenario.well, scenario.well.beta_init, scenario.ground_valve, scenario.te_s)


def total_flow_min(scenario: Scenario) -> float | None:
    """The MPC's lower limit of the whole-well flow, m^3/h (None: none).

    ``total_flow_min = "Pm"`` is the flow at which the downhole pressure of the *design* well reaches its
    safety pressure Pm on the wellhead curve at the scenario's ground valve opening
    (:func:`fmu_plant.hydraulics.flow_at_pressure`): the pressure stays below Pm while the flow is above it.

    Raises
    ------
    ScenarioError
        ``"Pm"`` with a closed ground valve (no flow reaches the well).
    """
    if scenario.total_flow_min_at != "Pm":
        return scenario.controller_config.mpc.total_flow_min
    try:
        return flow_at_pressure(scenario.well, scenario.well.Pm_MPa, scenario.ground_valve)
    except ValueError as exc:
        raise ScenarioError(f'{scenario.source}: controllers.mpc.total_flow_min = "Pm": {exc}') from None


def controller_config(scenario: Scenario, weights: Sequence[float] | None = None) -> ControllerConfig:
    """The controller settings of a run: the scenario's, with ``total_flow_min = "Pm"`` as a flow
    (:func:`total_flow_min`) and the fusion weights ``weights`` if given (one per layer, each in [0, 1])."""
    cfg = scenario.controller_config
    if scenario.total_flow_min_at is not None:
        cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, total_flow_min=total_flow_min(scenario)))
    if weights is not None:
        cfg = dataclasses.replace(cfg, fusion=FusionSettings(tuple(float(w) for w in weights)))
    return cfg
