"""The co-simulation master: steps the plant at the sampling period with a controller in the loop.

One run (:func:`run_controller`)::

    plant at rest at the scenario's initial openings, t0 = 0
    for k = 0 .. n-1:                                  t_k = t0 + k te (+ jitter), never accumulated
        read every plant output at t_k
        apply the disturbances due by t_k              (tunable FMU parameters)
        measurement = anomalies(true flows)            (noise, quantisation, delay, lost samples)
        u = controller.step(t_k, measurement, r(t_k))
        set the openings (u, or the command of io_delay_samples samples ago) and the ground valve (its
        schedule), tell the controller its command
        record the wellhead and downhole sensors (wave codes)
        record the row; fmi2DoStep(t_k, t_{k+1} - t_k)

The controller is the in-process one (:func:`controllers.factory.build_controller`) or a controller FMU
(``controller_fmu``: :class:`cosim.plant.FmuController`, stepped through fmpy on its own nominal grid k te,
one control sample per ``fmi2DoStep``), with the same loop, anomalies, disturbances and mismatch.
``io_delay_samples`` (the scenario's, or the argument) delays every command by that many samples before it
reaches the plant (:class:`CommandDelay`): 1 is the coupling of a fixed-step FMI master (see
:mod:`cosim.scenario`).

The rows are gathered and turned into one :class:`pandas.DataFrame` at the end (``time`` first; set-points
``r[i]``; every FMU output; applied openings ``u[i]``; measurements ``y_meas[i]``; disturbed parameters
``par.<name>``; injected anomalies ``anom.*``; the controller's internals ``ctrl.*``; with an io delay the
commands ``u_cmd[i]`` too; with wave codes, the ground valve opening ``beta0`` when it has a schedule, and what
the wellhead recorder and the downhole gauge measured, ``wh.*`` and ``dh.*``, for the decoders:
:mod:`cosim.wavecode.sensors`).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

import numpy as np
import pandas as pd

from controllers.factory import build_controller
from fmu_plant.linear import LinearModel
from fmu_plant.params import WellParams

from .anomalies import AnomalyInjector
from .columns import data_columns
from .design import FusionWeights, controller_config, design_model, fusion_weights
from .exceptions import MasterError
from .interrupts import deferred_interrupts, interrupt_point
from .metrics import Table3Spec
from .plant import FmuController, FmuPlant, InProcessPlant, PlantBackend, output_names, plant_parameters
from .scenario import Disturbance, Scenario
from .wavecode.sensors import SensorRecorder

__all__ = [
    "CommandDelay",
    "DisturbanceSchedule",
    "LoopController",
    "RunResult",
    "design_model",
    "make_plant",
    "metrics_spec",
    "run_controller",
    "run_scenario",
]


class LoopController(Protocol):
    """What the stepping loop needs of a controller: the in-process controllers
    (:class:`controllers.base.Controller`) and a controller FMU (:class:`cosim.plant.FmuController`) have it."""

    def reset(self, u0: Any, y0: Any) -> None:
        """Start from the openings ``u0`` applied and the flows ``y0`` measured now."""
        ...

    def step(self, t: float, y: Any, r: Any) -> np.ndarray:
        """One sample: measured flows ``y`` and set-points ``r`` (m^3/h) at ``t`` (s) -> openings (0..1)."""
        ...

    def observe_applied(self, u: Any) -> None:
        """The command of the last step as it was applied."""
        ...

    @property
    def info(self) -> dict[str, float]:
        """Internals of the last step, ``{name: value}``."""
        ...


@dataclass
class RunResult:
    """One controller's run of a scenario."""

    controller: str
    """The controller's kind ("pid", "mpc", "cascade", "fusion")."""
    table: pd.DataFrame
    """The results table, one row per sample, ``time`` first (the columns: ``docs/RESULTS.md``)."""
    wall_s: float
    """Wall time of the stepping loop, s."""
    weights: np.ndarray | None = None
    """Fusion weights used (fusion only)."""
    meta: dict = field(default_factory=dict)
    """Fusion only: ``weights_source`` ("given", "optimal" or "configured", see
    :func:`cosim.design.fusion_weights`) and ``weight_analysis`` (the Eq. 34-39 analysis, or None). A controller
    FMU's run: ``controller_fmu`` (its file, model identifier and parameter values)."""
    io_delay_samples: int = 0
    """Samples from a command to the plant in this run (:class:`CommandDelay`)."""


def metrics_spec(scenario: Scenario) -> Table3Spec:
    """Table 3 windows of a scenario: sigma_d from its first disturbance to the next one (or the end).

    Parameters
    ----------
    scenario : Scenario
        The scenario whose disturbances set the windows.
    """
    times = sorted({d.t_s for d in scenario.disturbances})
    return Table3Spec(
        disturbance_time_s=times[0] if times else None,
        disturbance_end_s=times[1] if len(times) > 1 else None,
    )


def _plant(scenario: Scenario) -> WellParams:
    """The scenario's plant parameters (a Scenario derives them from its well and mismatch)."""
    if scenario.plant is None:
        raise MasterError(f"{scenario.source}: the scenario has no plant parameters")
    return scenario.plant


def make_plant(scenario: Scenario, fmu: str | Path | None) -> PlantBackend:
    """The plant FMU at ``fmu`` (fmpy), or the in-process slave when ``fmu`` is None.

    Parameters
    ----------
    scenario : Scenario
        Its plant parameters (the in-process plant) and number of layers (checked against the FMU's).
    fmu : path or None
        A LayeredInjectionWell FMU, or None for the in-process plant.

    Raises
    ------
    MasterError
        The FMU has another number of layers than the scenario's well.
    """
    if fmu is None:
        return InProcessPlant(_plant(scenario))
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


class DisturbanceSchedule:
    """The scenario's disturbances as the parameter changes the master makes at its sampling instants.

    ``changes_at(t_k)`` (called once per sample, in time order) returns the (parameter, value) changes due at
    t_k, applied before the step from t_k: a disturbance starts at the first sample at or after its ``t_s``
    (within 1e-9 s) from the parameter's value then, a later one on the same parameter takes over, a ramp is
    evaluated at each sample until it ends. :attr:`values` holds every disturbed parameter's current value.
    The exported systems schedule the same changes (:mod:`cosim.engines.export`).

    Parameters
    ----------
    disturbances : sequence of Disturbance
        The scenario's disturbances (any order).
    start_values : dict of str to float
        The value of every disturbed parameter before its first disturbance.
    """

    def __init__(self, disturbances: Sequence[Disturbance], start_values: dict[str, float]) -> None:
        missing = sorted({d.parameter for d in disturbances} - set(start_values))
        if missing:
            raise MasterError(f"no start value for the disturbed parameter(s) {missing}")
        self.values = {name: float(v) for name, v in sorted(start_values.items())}
        self._pending = sorted(disturbances, key=lambda d: d.t_s)
        self._active: list[tuple[Disturbance, float]] = []  # (disturbance, parameter value at its start)

    def changes_at(self, t: float) -> list[tuple[str, float]]:
        """The parameter changes due at the sampling instant ``t`` (s), in the order they are applied."""
        while self._pending and self._pending[0].t_s <= t + 1e-9:
            d = self._pending.pop(0)
            self._active = [(a, s0) for a, s0 in self._active if a.parameter != d.parameter]  # a later one wins
            self._active.append((d, self.values[d.parameter]))
        changes = []
        for d, start in self._active:
            new = d.value_at(t, start)
            if new != self.values[d.parameter]:
                changes.append((d.parameter, new))
                self.values[d.parameter] = new
        self._active = [(d, s0) for d, s0 in self._active if t < d.t_s + d.ramp_s]
        return changes


class CommandDelay:
    """The commands on their way to the plant: ``push(u_k)`` returns the opening applied over [t_k, t_k+1).

    With ``samples`` = d it is the command of sample k - d, and the initial openings before the first command
    arrives (d = 0: ``u_k`` itself). d = 1 is the coupling of a fixed-step FMI master, whose controller FMU
    output computed in the step from t_k reaches the plant at t_k+1 (:mod:`cosim.scenario`).

    Parameters
    ----------
    samples : int
        The delay d, samples (>= 0).
    initial_openings : array_like
        The openings applied until the first command arrives, fraction 0..1 per layer.
    """

    def __init__(self, samples: int, initial_openings) -> None:
        if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 0:
            raise MasterError(f"io_delay_samples must be an integer >= 0, got {samples!r}")
        self.samples = int(samples)
        u0 = np.array(initial_openings, dtype=float)
        self._queue: deque[np.ndarray] = deque(u0.copy() for _ in range(self.samples))

    def push(self, u) -> np.ndarray:
        """The opening applied now, given the command ``u`` just computed."""
        self._queue.append(np.array(u, dtype=float))
        return self._queue.popleft()


def _io_delay(scenario: Scenario, io_delay_samples: int | None) -> int:
    """The io delay of a run: the argument if given (checked), else the scenario's."""
    if io_delay_samples is None:
        return scenario.io_delay_samples
    if isinstance(io_delay_samples, bool) or not isinstance(io_delay_samples, int | np.integer):
        raise MasterError(f"io_delay_samples must be an integer >= 0, got {io_delay_samples!r}")
    if io_delay_samples < 0:
        raise MasterError(f"io_delay_samples must be an integer >= 0, got {io_delay_samples!r}")
    return int(io_delay_samples)


def _controller_from_fmu(scenario: Scenario, kind: str | None, path: str | Path) -> FmuController:
    """The controller FMU at ``path``, checked against the scenario (loops, te) and the kind asked for."""
    ctrl = FmuController(path)
    try:
        ctrl.check_against(scenario.n_layers, scenario.te_s)
        if kind is not None and kind != ctrl.kind:
            raise MasterError(f"the controller FMU {Path(path).name} is a {ctrl.kind} controller, not {kind}")
    except BaseException:
        ctrl.close()
        raise
    return ctrl


@deferred_interrupts()  # a Ctrl-C is acted on between two plant calls, never inside one (cosim.interrupts)
def run_controller(
    scenario: Scenario,
    kind: str | None,
    plant: PlantBackend,
    model: LinearModel | None = None,
    weights=None,
    progress: Callable[[int], None] | None = None,
    controller_fmu: str | Path | None = None,
    io_delay_samples: int | None = None,
    controller=None,
) -> RunResult:
    """Run one controller against ``plant`` (started here, closed by the caller).

    Parameters
    ----------
    scenario : Scenario
    kind : str or None
        "pid", "mpc", "cascade" or "fusion" (None with ``controller_fmu``: the FMU's kind).
    plant : PlantBackend
        A plant not yet started (an :class:`FmuPlant` or :class:`InProcessPlant`).
    model : LinearModel, optional
        Design model (default: :func:`design_model`).
    weights : array_like or FusionWeights, optional
        Fusion weights (default: :func:`cosim.design.fusion_weights` of the scenario: the optimal ones if it
        says ``weights = "optimal"``, else its configured ones).
    progress : callable, optional
        Called with the number of samples done, every sample.
    controller_fmu : path, optional
        A controller FMU (FMI 2.0 co-simulation, inputs ``y[i]``, ``r[i]``, output ``u[i]``) to close the loop
        with instead of the in-process controller; it runs with its own parameter values (``model`` and
        ``weights`` are not used). Its loops and sampling period must be the scenario's.
    io_delay_samples : int, optional
        Samples from a command to the plant (default: the scenario's ``io_delay_samples``).
    controller : optional
        A controller already built (anything with the controllers' interface, ``reset``, ``step``,
        ``observe_applied``, ``info``), recorded under ``kind``; ``model`` and ``weights`` are not used.
    """
    delay = CommandDelay(_io_delay(scenario, io_delay_samples), scenario.initial_openings)
    if controller is not None:
        if controller_fmu is not None or not isinstance(kind, str):
            raise MasterError("give a built controller with its kind (a name) and without a controller FMU")
        return _run_loop(scenario, kind, controller, plant, delay, progress, {})
    if controller_fmu is not None:
        ctrl = _controller_from_fmu(scenario, kind, controller_fmu)
        try:
            result = _run_loop(scenario, ctrl.kind, ctrl, plant, delay, progress, {"controller_fmu": ctrl.meta})
        finally:
            ctrl.close()
        result.weights = ctrl.weights
        return result
    model = model or design_model(scenario)
    fw = None
    if kind == "fusion":
        fw = weights if isinstance(weights, FusionWeights) else fusion_weights(scenario, weights, model)
    cfg = controller_config(scenario, None if fw is None else fw.weights)
    name = cast(str, kind)  # None is refused by build_controller, like any name that is not a controller kind
    built = build_controller(name, model, cfg)
    meta: dict[str, Any] = {} if fw is None else {"weights_source": fw.source, "weight_analysis": fw.analysis}
    return _run_loop(scenario, name, built, plant, delay, progress, meta)


def _floats(x: Any) -> list:
    """The values of a vector as a list (a NumPy array's as Python floats, the same numbers)."""
    return x.tolist() if isinstance(x, np.ndarray) else list(x)


def _run_loop(
    scenario: Scenario,
    kind: str,
    ctrl: LoopController,
    plant: PlantBackend,
    delay: CommandDelay,
    progress: Callable[[int], None] | None,
    meta: dict[str, Any],
) -> RunResult:
    """The stepping loop of :func:`run_controller` with a built controller (in-process or an FMU)."""
    n = scenario.n_layers
    te = scenario.te_s
    n_steps = scenario.n_steps
    # micro-step: at most te/10 (the FMU's results do not depend on it; it bounds the integration grid)
    params = plant_parameters(_plant(scenario), scenario.initial_openings, te / 10.0)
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
    dist = DisturbanceSchedule(scenario.disturbances, dict(zip(disturbed, plant.get(disturbed), strict=True)))
    y0 = plant.get_refs(out_refs)
    ctrl.reset(y0[act_idx], y0[q_idx])  # start from the current stem positions and flows
    rows: list[list[float]] = []
    infos: list[dict[str, float]] = []
    t_wall = time.perf_counter()
    for k in range(n_steps):
        interrupt_point()  # a Ctrl-C during the previous sample is raised here
        t = inj.time(k)
        y = plant.get_refs(out_refs)
        for name, value in dist.changes_at(t):
            plant.set_parameter(name, value)
        y_meas, anom = inj.measure(k, y[q_idx])
        r = scenario.setpoints_at(t)
        try:
            u_cmd = ctrl.step(t, y_meas, r)
        except Exception as exc:
            raise MasterError(f"{kind} controller failed at t = {t:g} s: {exc}") from exc
        u = delay.push(u_cmd)
        beta0 = _ground_valve(scenario, t)
        plant.set_inputs(u, beta0)
        ctrl.observe_applied(u_cmd)  # its own command: with an io delay it reaches the plant later
        # Python floats, not NumPy scalars: the same float64 columns, a third of the time here and in the table
        rows.append([t, *_floats(r), *_floats(y), *_floats(u), *_floats(y_meas), *dist.values.values(),
                     *(_floats(u_cmd) if delay.samples else ())])  # fmt: skip
        info = {f"ctrl.{key}": v for key, v in ctrl.info.items()}
        info.update(anom)
        info.update(_link_columns(scenario, sensors, k, y, beta0))
        infos.append(info)
        plant.do_step(t, inj.time(k + 1) - t)
        if progress is not None:
            progress(k + 1)
    wall = time.perf_counter() - t_wall
    cols = data_columns(n, dist.values, commands=delay.samples > 0)
    table = pd.concat([pd.DataFrame(rows, columns=cols), pd.DataFrame.from_records(infos)], axis=1)
    w = getattr(ctrl, "w", None) if kind == "fusion" else None  # the paper cascade is the fusion at w = 1
    return RunResult(
        controller=kind,
        table=table,
        wall_s=wall,
        weights=None if w is None else np.array(w),
        meta=meta,
        io_delay_samples=delay.samples,
    )


@deferred_interrupts()
def run_scenario(
    scenario: Scenario,
    kinds: list[str] | None = None,
    fmu: str | Path | None = None,
    weights=None,
    progress: Callable[[str, int], None] | None = None,
    controller_fmu: str | Path | None = None,
    io_delay_samples: int | None = None,
) -> list[RunResult]:
    """Run several controllers on the same scenario, each against a fresh plant instance.

    Parameters
    ----------
    scenario : Scenario
        What to run (:func:`cosim.scenario.load_scenario`).
    kinds : list of str, optional
        Controller kinds, in the order of the results (default: the scenario's ``[controllers] run``).
    fmu : path, optional
        The plant FMU; None (default) uses the in-process plant (the same model, without the FMI boundary).
    weights : sequence of float or FusionWeights, optional
        Overrides the fusion weights; without it the fusion runs with :func:`cosim.design.fusion_weights` of
        the scenario (the optimal ones, computed once here, if the scenario says ``weights = "optimal"``).
    progress : callable, optional
        Called with (kind, samples done) as the runs go.
    controller_fmu : path, optional
        Runs that controller FMU instead (one run, its kind; ``kinds`` may only name that kind, ``weights``
        must be None).
    io_delay_samples : int, optional
        Overrides the scenario's ``io_delay_samples`` (1: the coupling of a fixed-step FMI master).

    Returns
    -------
    list of RunResult
        One per controller, in the order of ``kinds``.
    """
    if controller_fmu is not None:
        if weights is not None:
            raise MasterError("weights are the controller FMU's parameters: give them to the FMU, not here")
        kind = kinds[0] if kinds and len(kinds) == 1 else None
        if kinds and len(kinds) > 1:
            raise MasterError(f"a controller FMU is one controller; got kinds {list(kinds)}")
        plant = make_plant(scenario, fmu)
        try:
            cb = (lambda k: progress(kind or "fmu", k)) if progress else None
            return [run_controller(scenario, kind, plant, None, None, cb, controller_fmu, io_delay_samples)]
        finally:
            plant.close()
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
            w = fw if kind == "fusion" else None
            results.append(run_controller(scenario, kind, plant, model, w, cb, io_delay_samples=io_delay_samples))
        finally:
            plant.close()
    return results
