"""The PID row of Table 3 on the scenario with some calibration parameters (:func:`pid_row`, from a run shortened
to the stage) and its relative errors against the paper's (:func:`residuals`). See :mod:`cosim.calibration`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from controllers.exceptions import ControllerError
from controllers.paper import PAPER_TABLE3
from fmu_plant.exceptions import PlantError
from fmu_plant.linear import LinearModel

from ..design import design_model
from ..exceptions import CosimError, ScenarioError
from ..master import metrics_spec, run_controller
from ..metrics import run_metrics, step_metrics
from ..plant import InProcessPlant
from ..scenario import Scenario
from ._parameters import TARGET_KEYS, _plant, apply_parameters

__all__ = ["pid_row", "residuals"]

_FLOOR = {"sigma_p_q": 2.0, "sigma_p_H": 2.0, "sigma_d_q": 2.0, "sigma_d_H": 2.0, "t_s": 10.0}
_PENALTY = 10.0  # residual of a metric that cannot be computed (NaN) or of a run that fails
_RUN_ERRORS = (CosimError, ControllerError, PlantError, ValueError)


# ---------------------------------------------------------------------------------------------------
# the PID row
# ---------------------------------------------------------------------------------------------------
def _stage_durations(scenario: Scenario) -> tuple[float, float]:
    """(end of the actuator stage, end of the disturbance stage), s: the disturbance and the end of its window."""
    spec = metrics_spec(scenario)
    td = spec.disturbance_time_s
    if td is None or not any(d.parameter == "pump_H0" and d.t_s == td for d in scenario.disturbances):
        raise ScenarioError(
            f"{scenario.source}: the calibration needs a pump_H0 disturbance as the first disturbance (the paper's "
            f"450 s 'strong disturbance'), got {[(d.t_s, d.parameter) for d in scenario.disturbances]}"
        )
    changes = [ch.t_s for s in scenario.setpoints for ch in s.changes]
    if not changes or max(changes) >= td:
        raise ScenarioError(
            f"{scenario.source}: the calibration needs set-point steps before the disturbance at {td:g} s (the PID "
            f"row's t_s), got changes at {changes}"
        )
    te = scenario.te_s
    end = spec.disturbance_end_s
    if end is None:
        later = [c for c in changes if c > td]
        end = min(later) if later else scenario.duration_s

    def whole(x: float) -> float:  # a whole number of samples
        return min(math.ceil(x / te - 1e-9) * te, scenario.duration_s)

    return whole(td), whole(end)


def pid_row(
    scenario: Scenario, theta: Mapping[str, float] | None = None, stage: str = "all", model: LinearModel | None = None
) -> dict[str, float]:
    """Table 3 metrics of the PID on the scenario with parameters ``theta``, from a shortened run.

    Parameters
    ----------
    scenario : Scenario
        The paper's flow-control scenario (set-point steps, then a ``pump_H0`` disturbance).
    theta : Mapping of str to float, optional
        Calibration parameters to apply first (:func:`apply_parameters`).
    stage : {"actuator", "all"}
        "actuator": the run ends at the disturbance and only :data:`ACTUATOR_TARGETS` are meaningful;
        "all": it ends with the disturbance window.
    model : LinearModel, optional
        Design model handed to the controller factory (default: :func:`cosim.design.design_model` of the
        scenario). The PID takes only its number of loops and sampling period from it, so the model of the
        uncalibrated scenario serves every parameter set and is not linearised again for each run.

    Returns
    -------
    dict of str to float
        :func:`cosim.metrics.run_metrics` of the run, plus ``t_s_censored`` (s): the mean settling time of the
        set-point steps with an unsettled step counted as its window length.

    Raises
    ------
    ValueError
        Bad ``theta`` or ``stage``.
    ScenarioError
        The scenario does not have the structure the calibration needs.
    MasterError, ControllerError, PlantError
        The run failed.
    """
    if stage not in ("actuator", "all"):
        raise ValueError(f"stage must be 'actuator' or 'all': got {stage!r}")
    sc = apply_parameters(scenario, theta) if theta else scenario
    t_act, t_all = _stage_durations(sc)
    sc = sc.replace(duration_s=t_act if stage == "actuator" else t_all)
    model = model if model is not None else design_model(sc)
    if model.n_layers != sc.n_layers or model.te != sc.te_s:
        raise ValueError(
            f"model must have the scenario's {sc.n_layers} loops and te = {sc.te_s:g} s: got {model.n_layers} "
            f"loops, te = {model.te:g} s"
        )
    plant = InProcessPlant(_plant(sc))
    try:
        table = run_controller(sc, "pid", plant, model).table
    finally:
        plant.close()
    spec = metrics_spec(scenario)
    row = run_metrics(table, spec)
    steps = step_metrics(table, spec)
    steps = steps[steps["kind"] == "set-point"]
    length = steps["window_end_s"] - steps["step_time_s"]
    row["t_s_censored"] = float(np.where(steps["settled"], steps["settling_time_s"], length).mean())
    return row


def residuals(row: Mapping[str, float], keys: Iterable[str] = TARGET_KEYS) -> dict[str, float]:
    """Relative errors of our PID row against the paper's: ``(ours - paper) / max(|paper|, floor)``.

    ``t_s`` is taken from ``t_s_censored`` when present (see :func:`pid_row`); a NaN metric gives
    ``_PENALTY`` (10, a relative error of 1000 %).

    Parameters
    ----------
    row : mapping of str to float
        Our PID row (:func:`pid_row`).
    keys : iterable of str
        The targets (default: :data:`TARGET_KEYS`).
    """
    out: dict[str, float] = {}
    for key in keys:
        if key not in _FLOOR:
            raise ValueError(f"unknown target {key!r}; valid targets: {list(TARGET_KEYS)}")
        got = row.get("t_s_censored", row.get("t_s")) if key == "t_s" else row.get(key)
        target = PAPER_TABLE3["pid"][key]
        out[key] = (
            (float(got) - target) / max(abs(target), _FLOOR[key])
            if got is not None and math.isfinite(got)
            else _PENALTY
        )
    return out
