"""The controller FMUs of a scenario: what they are built from, and building them.

A controller FMU (:mod:`controllers.fmu_slave`) is the scenario's controller with the scenario's settings as
its parameters' start values: :func:`scenario_fmu_spec` gives everything a build needs (design model,
settings with ``total_flow_min = "Pm"`` worked out, the fusion weights of :func:`cosim.design.fusion_weights`,
start values of the inputs and of ``u_start``), and :func:`build_scenario_fmus` builds them. The start values
are those our master uses: ``u_start`` the scenario's initial openings, ``y`` the plant's flows at rest there,
``r`` the set-points at t = 0; ``sample_tolerance`` is 0.5 when the scenario jitters its sampling instants
(``anomalies.jitter_s > 0``: one sample per communication step, see :mod:`controllers.fmu_slave`), else 0.

The variable names of a built FMU are in :func:`controllers.fmu_variables.variable_table` (inputs ``y[i]``,
``r[i]``, output ``u[i]``; the parameters named after the scenario keys, ``pid.kp_pct[1]``, ...).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controllers.factory import ControllerConfig
from controllers.fmu_build import FMU_KINDS, build_controller_fmu
from fmu_plant.hydraulics import operating_point
from fmu_plant.linear import LinearModel

from .design import FusionWeights, controller_config, design_model, fusion_weights
from .exceptions import ScenarioError
from .scenario import Scenario

__all__ = ["ControllerFmuSpec", "build_scenario_fmus", "scenario_fmu_spec"]


@dataclass(frozen=True)
class ControllerFmuSpec:
    """What the controller FMUs of a scenario are built from (the same as our master's in-process controllers)."""

    model: LinearModel
    """The design model (:func:`cosim.design.design_model`)."""
    config: ControllerConfig
    """The settings a run uses (:func:`cosim.design.controller_config`, with the fusion weights below)."""
    weights: FusionWeights | None
    """The fusion weights and where they come from (None if no fusion FMU is built)."""
    u_start: tuple[float, ...]
    """Start value of ``u_start[i]``: the scenario's initial openings."""
    y_start: tuple[float, ...]
    """Start value of ``y[i]``: the plant's layer flows at rest at the initial openings, m3/h."""
    r_start: tuple[float, ...]
    """Start value of ``r[i]``: the set-points at t = 0, m3/h."""
    sample_tolerance: float
    """Start value of ``sample_tolerance``: 0.5 if the scenario jitters its sampling instants, else 0."""
    source: str
    """Where the settings come from (for the FMU's description)."""
    stop_time: float
    """The scenario's duration, s (the FMU's DefaultExperiment)."""


def scenario_fmu_spec(
    scenario: Scenario, kinds: Iterable[str] = FMU_KINDS, weights: Sequence[float] | None = None
) -> ControllerFmuSpec:
    """The build inputs of the controller FMUs ``kinds`` of ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    kinds : iterable of str
        The controllers to build ("pid", "mpc", "cascade", "fusion").
    weights : sequence of float, optional
        Fusion weights chosen by the caller (else the scenario's: optimal or configured).
    """
    kinds = list(kinds)
    bad = [k for k in kinds if k not in FMU_KINDS]
    if bad:
        raise ScenarioError(f"unknown controller kind(s) {bad}; valid: {list(FMU_KINDS)}")
    model = design_model(scenario)
    fw = fusion_weights(scenario, weights, model) if "fusion" in kinds else None
    cfg = controller_config(scenario, None if fw is None else fw.weights)
    if scenario.plant is None:  # derived when the scenario is checked
        raise ScenarioError(f"{scenario.source}: the scenario has no plant (scenario.plant is None)")
    op = operating_point(scenario.plant, list(scenario.initial_openings), scenario.ground_valve)
    return ControllerFmuSpec(
        model=model,
        config=cfg,
        weights=fw,
        u_start=tuple(float(x) for x in scenario.initial_openings),
        y_start=tuple(float(x) for x in op.q),
        r_start=tuple(float(x) for x in scenario.setpoints_at(0.0)),
        sample_tolerance=0.5 if scenario.anomalies.jitter_s else 0.0,
        source=f"scenario {scenario.name}",
        stop_time=float(scenario.duration_s),
    )


def build_scenario_fmus(
    scenario: Scenario,
    out_dir: str | Path = "build",
    kinds: Iterable[str] = FMU_KINDS,
    weights: Sequence[float] | None = None,
    sample_tolerance: float | None = None,
) -> dict[str, Path]:
    """Build the controller FMUs ``kinds`` of ``scenario`` into ``out_dir``; returns ``{kind: path}``.

    Parameters
    ----------
    scenario : Scenario
    out_dir : path
        Folder (created if needed): ``PIDController.fmu``, ``MPCController.fmu``, ``CascadeController.fmu``,
        ``FusionController.fmu``.
    kinds : iterable of str
        Which controllers (default all four).
    weights : sequence of float, optional
        Fusion weights (default: :func:`cosim.design.fusion_weights` of the scenario).
    sample_tolerance : float, optional
        Start value of the FMUs' ``sample_tolerance`` (default: see :class:`ControllerFmuSpec`).
    """
    kinds = list(kinds)
    spec = scenario_fmu_spec(scenario, kinds, weights)
    kw: dict[str, Any] = {
        "u_start": spec.u_start,
        "y_start": spec.y_start,
        "r_start": spec.r_start,
        "sample_tolerance": spec.sample_tolerance if sample_tolerance is None else sample_tolerance,
        "source": spec.source,
        "stop_time": spec.stop_time,
    }
    out = {}
    for kind in kinds:
        ws = spec.weights.source if kind == "fusion" and spec.weights is not None else None
        out[kind] = build_controller_fmu(kind, spec.model, spec.config, out_dir, weights_source=ws, **kw)
    return out
