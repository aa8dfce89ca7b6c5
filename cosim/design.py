"""What the controllers are built from, given a scenario: the linear design model and the settings in use.

Everything a run derives from the scenario before its first sample lives here (and nowhere in the scenario
parser, which only parses): :func:`design_model` linearises the *design* well, :func:`controller_config`
gives the controller settings a run uses (with ``total_flow_min = "Pm"`` worked out as a flow),
:func:`fusion_weights` the fusion weights it uses (computing the optimal ones when the scenario asks for them),
for library callers and the command line alike.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

from controllers.factory import ControllerConfig
from controllers.weights import WeightAnalysis, optimal_weights
from controllers.weights_closed_form import ClosedFormAnalysis, closed_form_weights
from fmu_plant.hydraulics import flow_at_pressure
from fmu_plant.linear import LinearModel, linearize

from .exceptions import ScenarioError
from .scenario import Scenario

__all__ = ["FusionWeights", "controller_config", "design_model", "fusion_weights", "total_flow_min"]


def design_model(scenario: Scenario) -> LinearModel:
    """The linear model the controllers are designed on: the *design* well at its initial openings.

    Parameters
    ----------
    scenario : Scenario
        Its design well, initial openings, ground valve opening and sampling period.
    """
    return linearize(scenario.well, scenario.well.beta_init, scenario.ground_valve, scenario.te_s)


def total_flow_min(scenario: Scenario) -> float | None:
    """The MPC's lower limit of the whole-well flow, m^3/h (None: none).

    ``total_flow_min = "Pm"`` is the flow at which the downhole pressure of the *design* well reaches its
    safety pressure Pm on the wellhead curve at the scenario's ground valve opening
    (:func:`fmu_plant.hydraulics.flow_at_pressure`): the pressure stays below Pm while the flow is above it.

    Parameters
    ----------
    scenario : Scenario
        Its ``controllers.mpc.total_flow_min`` (a flow, "Pm" or none), design well and ground valve.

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
    (:func:`total_flow_min`) and the fusion weights ``weights`` if given.

    Parameters
    ----------
    scenario : Scenario
        Its controller settings.
    weights : sequence of float, optional
        Fusion weights, one per layer, each in [0, 1] (default: the scenario's configured ones).
    """
    cfg = scenario.controller_config
    if scenario.total_flow_min_at is not None:
        cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, total_flow_min=total_flow_min(scenario)))
    if weights is not None:
        cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, weights=tuple(float(w) for w in weights)))
    return cfg


@dataclass(frozen=True)
class FusionWeights:
    """The fusion weights of a run and where they come from."""

    weights: tuple[float, ...]
    """Cascade weight w_i of each loop, in [0, 1]."""
    source: str
    """"given" (passed by the caller), "optimal" (the scenario's ``weights = "optimal"``, computed on the design
    model for the configured fusion structure, with its ``overshoot_tolerance``), "closed_form" (``weights =
    "closed_form"``: the paper's Eq. 35-38a on the same model) or "configured" (the scenario's fixed weights)."""
    analysis: WeightAnalysis | None = None
    """The weight analysis (Eq. 34-39: rules, W* per loop) when the weights are the optimal ones."""
    closed_form: ClosedFormAnalysis | None = None
    """The closed-form analysis (Eq. 35-38a) when the weights are the closed-form ones."""


def fusion_weights(
    scenario: Scenario, weights: Sequence[float] | None = None, model: LinearModel | None = None
) -> FusionWeights:
    """The fusion weights a run of ``scenario`` uses.

    Parameters
    ----------
    scenario : Scenario
    weights : sequence of float, optional
        Weights chosen by the caller (one per layer, each in [0, 1]); they take precedence.
    model : LinearModel, optional
        The design model, if already built (default: :func:`design_model`).

    Returns
    -------
    FusionWeights
        ``weights`` if given; else, if the scenario says ``weights = "optimal"``, the optimal weights of
        :func:`controllers.weights.optimal_weights` on the design model with the scenario's controller settings
        (so for its fusion structure and overshoot tolerance); if it says ``weights = "closed_form"``, those of
        :func:`controllers.weights_closed_form.closed_form_weights`; else the scenario's configured weights.
    """
    n = scenario.n_layers
    if weights is not None:
        try:
            w = tuple(float(x) for x in weights)
        except (TypeError, ValueError):
            raise ScenarioError(f"fusion weights must be {n} numbers in [0, 1], got {weights!r}") from None
        if len(w) != n or not all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in w):
            raise ScenarioError(f"fusion weights must be {n} numbers in [0, 1] (one per layer), got {list(w)}")
        return FusionWeights(w, "given")
    if scenario.fusion_weights == "optimal":
        wa = optimal_weights(model or design_model(scenario), controller_config(scenario))
        return FusionWeights(tuple(float(x) for x in wa.weights), "optimal", wa)
    if scenario.fusion_weights == "closed_form":
        cf = closed_form_weights(model or design_model(scenario), controller_config(scenario))
        return FusionWeights(tuple(float(x) for x in cf.weights), "closed_form", closed_form=cf)
    configured = scenario.controller_config.fusion.weights
    w = tuple(configured) if isinstance(configured, tuple) else (float(configured),) * n
    return FusionWeights(w, "configured")
