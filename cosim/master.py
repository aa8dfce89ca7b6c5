"""The co-simulation master: steps the plant at the sampling period with a controller in the loop.

One run (:func:`run_controller`)::

    plant at rest at the scenario's initial openings, t0 = 0
    for k = 0 .. n-1:                                  t_k = t0 + k te (+ jitter), never accumulated
        read every plant output at t_k
        apply the disturbances due by t_k              (tunable FMU parameters)
        measurement = anomalies(true flows)            (noise, quantisation, delay, lost samples)
        u = controller.step(t_k, measurement, r(t_k))
        set the openings and the ground valve (its schedule), tell the controller what was applied
        record the wellhead and downhole sensors (wave codes)
        record the row; fmi2DoStep(t_k, t_{k+1} - t_k)

The rows are gathered and turned into one :class:`pandas.DataFrame` at the end (``time`` first; set-points
``r[i]``; every FMU output; applied openings ``u[i]``; measurements ``y_meas[i]``; disturbed parameters
``par.<name>``; injected anomalies ``anom.*``; the controller's internals ``ctrl.*``; with wave codes, the
ground valve opening ``beta0`` when it has a schedule, and what the wellhead recorder and the downhole gauge
measured, ``wh.*`` and ``dh.*``, for the decoders: :mod:`cosim.wavecode.sensors`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from controllers.factory import build_controller
from fmu_plant.linear import LinearModel

from .anomalies import AnomalyInjector
from .design import FusionWeights, controller_config, design_model, fusion_weights
from .exceptions import MasterError
from .interrupts import deferred_interrupts, interrupt_point
from .metrics import Table3Spec
from .plant import FmuPlant, InProcessPlant, PlantBackend, output_names, plant_parameters
from .scenario import Scenario
from .wavecode.sensors import SensorRecorder

__all__ = ["RunResult", "design_model", "make_plant", "metrics_spec", "run_controller", "run_scenario"]


@dataclass
class RunResult:
    """One controller's run of a scenario."""

    controller: str
    table: pd.DataFrame
    wall_s: float
    """Wall time of the stepping loop, s."""
    weights: np.ndarray | None = None
    """Fusion weights used (fusion only)."""
    meta: dict = field(default_factory=dict)
    """Fusion only: ``weights_source`` ("given", "optimal" or "configured", see
    :func:`cosim.design.fusion_weights`) and ``weight_analysis`` (the Eq. 34-39 analysis, or None)."""


def metrics_spec(scenario: Scenario) -> Table3Spec:
    """Table 3 windows of a scenario: sigma_d from its first disturbance to the next one (or the end)."""
    times = sorted({d.t_s for d in scenario.disturbances})
    return Table3Spec(
        disturbance_time_s=times[0] if times else None,
        disturbance_end_s=times[1] if len(times) > 1 else None,
    )


def make_plant(scenario: Scenario, fmu: str | Path | None) -> PlantBackend:
    """The plant FMU at ``fmu`` (fmpy), or the in-process slave when ``fmu`` is None."""
    if fmu is None:
        return InProcessPlant(scenario.plant)
    plant = FmuPlant(fmu)
    if plant.n_layers != scenario.n_layers:
        plant.close()
        raise MasterError(
            f"the FMU {Path(fmu).name} has {plant.n_layers} layers but the well {Path(scenario.well_file).name} "
            f"has {scenario.n_layers}: build a matching one with python build_fmu.py --layers {scenario.n_layers}"
        )
    return plant


# -- the wave-code link: the ground valve's schedule and the sensors the decoders read ------------------
def _ground_valve(scenario: Scenario, t: float) -> float:
    """The ground valve opening applied from ``t`` (the scenario's schedule; a download pulses it)."""
    return scenario.ground_valve_at(t)


def _link_columns(
    scenario: Scenario, sensors: SensorRecorder | None, k: int, y: np.ndarray, beta0: float
) -> dict[str, float]:
    """Columns of sample ``k`` for the wave-code link: the ground valve opening (``beta0``, when it has a
    schedule) and what the wellhead recorder and the downhole gauge measured (``wh.*``, ``dh.*``)."""
    cols = {"beta0": beta0} if scenario.ground_valve_changes else {}
    if sensors is not None:
        cols.update(sensors.record(k, y))
    return cols


@deferred_interrupts()  # a Ctrl-C is acted on between two plant calls, never inside one (cosim.interrupts)
def run_controller(
    scenario: Scenario,
    kind: str,
    plant: PlantBackend,
    model: LinearModel | None = None,
    weights=None,
    progress: Callable[[int], None] | None = None,
) -> RunResult:
    """Run one controller against ``plant`` (started here, closed by the caller).

    Parameters
    ----------
    scenario : Scenario
    kind : str
        "pid", "mpc", "cascade" or "fusion".
    plant : PlantBackend
        A plant not yet started (an :class:`FmuPlant` or :class:`InProcessPlant`).
    model : LinearModel, optional
        Design model (default: :func:`design_model`).
    weights : array_like or FusionWeights, optional
        Fusion weights (default: :func:`cosim.design.fusion_weights` of the scenario: the optimal ones if it
        says ``weights = "optimal"``, else its configured ones).
    progress : callable, optional
        Called with the number of samples done, every sample.
    """
    model = model or design_model(scenario)
    fw = None
    if kind == "fusion":
        fw = weights if isinstance(weights, FusionWeights) else fusion_weights(scenario, weights, model)
    cfg = controller_config(scenario, None if fw is None else fw.weights)
    ctrl = build_controller(kind, model, cfg)
    n = scenario.n_layers
    te = scenario.te_s
    n_steps = scenario.n_steps
    # micro-step: at most te/10 (the FMU's results do not depend on it; it bounds the integration grid)
    params = plant_parameters(scenario.plant, scenario.initial_openings, te / 10.0)
    inputs = {f"beta[{i + 1}]": scenario.initial_openings[i] for i in range(n)}
    inputs["beta0"] = _ground_valve(scenario, 0.0)
    plant.start(0.0, params, inputs)
    outs = output_names(n)
    out_refs = plant.value_references(outs)
    q_idx = [outs.index(f"q[{i + 1}]") for i in range(n)]
    act_idx = [outs.index(f"beta_act[{i + 1}]") for i in range(n)]
    inj = AnomalyInjector(scenario.anomalies, n, te, n_steps, scenario.seed)
    sensors = SensorRecorder.for_scenario(scenario, n_steps, outs)  # the wave-code link's sensors, if any
    disturbed = sorted({d.parameter for d in scenario.disturbances})
    par_values = dict(zip(disturbed, plant.get(disturbed), strict=True)) if disturbed else {}
    active: list[tuple[object, float]] = []  # (disturbance, parameter value at its start)
    pending = list(scenario.disturbances)
    y0 = plant.get_refs(out_refs)
    ctrl.reset(y0[act_idx], y0[q_idx])  # start from the current stem positions and flows
    rows: list[list[float]] = []
    infos: list[dict[str, float]] = []
    t_wall = time.perf_counter()
    for k in range(n_steps):
        interrupt_point()  # a Ctrl-C during the previous sample is raised here
        t = inj.time(k)
        y = plant.get_refs(out_refs)
        while pending and pending[0].t_s <= t + 1e-9:
            d = pending.pop(0)
            active = [(a, s0) for a, s0 in active if a.parameter != d.parameter]  # a later one takes over
            active.append((d, par_values[d.parameter]))
        for d, start in active:
            new = d.value_at(t, start)
            if new != par_values[d.parameter]:
                plant.set_parameter(d.parameter, new)
                par_values[d.parameter] = new
        active = [(d, s0) for d, s0 in active if t < d.t_s + d.ramp_s]
        y_meas, anom = inj.measure(k, y[q_idx])
        r = scenario.setpoints_at(t)
        try:
            u = ctrl.step(t, y_meas, r)
        except Exception as exc:
            raise MasterError(f"{kind} controller failed at t = {t:g} s: {exc}") from exc
        beta0 = _ground_valve(scenario, t)
        plant.set_inputs(u, beta0)
        ctrl.observe_applied(u)
        rows.append([t, *r, *y, *u, *y_meas, *par_values.values()])
        info = {f"ctrl.{key}": v for key, v in ctrl.info.items()}
        info.update(anom)
        info.update(_link_columns(scenario, sensors, k, y, beta0))
        infos.append(info)
        plant.do_step(t, inj.time(k + 1) - t)
        if progress is not None:
            progress(k + 1)
    wall = time.perf_counter() - t_wall
    cols = [
        "time",
        *(f"r[{i + 1}]" for i in range(n)),
        *outs,
        *(f"u[{i + 1}]" for i in range(n)),
        *(f"y_meas[{i + 1}]" for i in range(n)),
        *(f"par.{p}" for p in par_values),
    ]
    table = pd.concat([pd.DataFrame(rows, columns=cols), pd.DataFrame.from_records(infos)], axis=1)
    w = getattr(ctrl, "w", None) if kind == "fusion" else None  # the paper cascade is the fusion at w = 1
    meta = {} if fw is None else {"weights_source": fw.source, "weight_analysis": fw.analysis}
    return RunResult(controller=kind, table=table, wall_s=wall, weights=None if w is None else np.array(w), meta=meta)


@deferred_interrupts()
def run_scenario(
    scenario: Scenario,
    kinds: list[str] | None = None,
    fmu: str | Path | None = None,
    weights=None,
    progress: Callable[[str, int], None] | None = None,
) -> list[RunResult]:
    """Run several controllers on the same scenario, each against a fresh plant instance.

    ``fmu`` None uses the in-process plant. ``weights`` (numbers, or a :class:`cosim.design.FusionWeights`)
    overrides the fusion weights; without it the fusion runs with :func:`cosim.design.fusion_weights` of the
    scenario (the optimal ones, computed once here, if the scenario says ``weights = "optimal"``).
    """
    model = design_model(scenario)
    kinds = list(kinds or scenario.controllers)
    fw = None
    if "fusion" in kinds:
        fw = weights if isinstance(weights, FusionWeights) else fusion_weights(scenario, weights, model)
    results = []
    for kind in kinds:
        plant = make_plant(scenario, fmu)
        try:
            cb = (lambda k, kind=kind: progress(kind, k)) if progress else None
            results.append(run_controller(scenario, kind, plant, model, fw if kind == "fusion" else None, cb))
        finally:
            plant.close()
    return results
