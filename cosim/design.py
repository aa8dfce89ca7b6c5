"""What the controllers are built from, given a scenario: the linear design model and the settings in use.

Everything a run derives from the scenario before its first sample lives here (and nowhere in the scenario
parser, which only parses): :func:`design_model` linearises the *design* well, :func:`controller_config`
gives the controller settings a run uses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from controllers.factory import ControllerConfig
from controllers.fusion import FusionSettings
from fmu_plant.linear import LinearModel, linearize

from .scenario import Scenario

__all__ = ["controller_config", "design_model"]


def design_model(scenario: Scenario) -> LinearModel:
    """The linear model the controllers are designed on: the *design* well at its initial openings."""
    return linearize(scenario.well, scenario.well.beta_init, scenario.ground_valve, scenario.te_s)


def controller_config(scenario: Scenario, weights: Sequence[float] | None = None) -> ControllerConfig:
    """The controller settings of a run: the scenario's, with the fusion weights ``weights`` if given."""
    cfg = scenario.controller_config
    if weights is not None:
        cfg = dataclasses.replace(cfg, fusion=FusionSettings(tuple(float(w) for w in weights)))
    return cfg
