"""The exported closed loop as data: components, connections and start values.

One :class:`SystemSpec` is written as ``OspSystemStructure.xml`` (:mod:`cosim.engines.osp_writer`) and as an SSP
archive (:mod:`cosim.engines.ssp_writer`), so both files describe the same system:

* ``well``: the plant FMU, every parameter set to the scenario's plant (mismatch included) at rest at the
  initial openings, the inputs ``beta[i]`` starting at the initial openings and ``beta0`` at the ground valve's
  opening at t = 0;
* ``controller``: the controller FMU with the start value of every parameter it has (the scenario's settings,
  from its modelDescription.xml);
* ``setpoints``: ``WaterfloodSetpoints.fmu`` (:mod:`cosim.engines.source_fmu`): the set-points, the ground
  valve's opening (its schedule, a wave-code download, or its constant opening) and the offsets of the disturbed
  plant parameters;
* connections ``well.q[i] -> controller.y[i]``, ``controller.u[i] -> well.beta[i]``,
  ``setpoints.r[i] -> controller.r[i]``, and ``setpoints.beta0 -> well.beta0`` where the scenario has a
  ground-valve schedule (a wave-code download; a constant opening is the start value of ``well.beta0`` only:
  fmpy's SSP master starts every connected input at 0, which would close the ground valve in its first step);
* ``setpoints.d_<parameter> -> well.d_<parameter>`` for each disturbed parameter: the disturbances
  (:class:`cosim.master.DisturbanceSchedule`, the very changes our master makes at its sampling instants) reach
  the plant as its offset inputs, so that the plant works with P + d = the master's value from the step at t_k
  on. An offset is 0 until a disturbance starts, so a master that starts every connected input at 0 (fmpy's) or
  one that leaves it unconnected runs the plant as its parameters say;
* the step size te, the start time 0 and the stop time (the scenario's duration);
* with sampling anomalies (``[anomalies]``): ``channel``, the sampling channel ``WaterfloodChannel.fmu``
  (:mod:`cosim.engines.channel_fmu`) between the plant and the controller, ``well.q[i] -> channel.q_in[i]`` and
  ``channel.y[i] -> controller.y[i]`` instead of ``well.q[i] -> controller.y[i]``; the communication step
  (:attr:`SystemSpec.comm_step_s`) is then te/2 and the controller's ``sample_tolerance`` 0.5, so that the
  channel measures sample k in the step [t_k, t_k + te/2) and the controller runs it in [t_k + te/2, t_k+1):
  our master at ``io_delay_samples = 1`` (docs/FMI.md, "The sampling channel"). With sampling jitter the
  channel carries the commands too (``controller.u[i] -> channel.u_in[i]``, ``channel.u[i] -> well.beta[i]``),
  the step is the finer one of :func:`cosim.engines.channel_fmu.channel_comm_step`, and the set-point FMU's
  signals change at the communication points nearest our master's jittered instants.

No master sets a value between steps: the system is the whole scenario (the parameter events of earlier
versions, ``disturbances.json``, are gone; a master that applied them next to the offsets would disturb the
plant twice).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fmu_plant.variables import offset_name

from ..exceptions import CosimError
from ..plant import output_names, plant_parameters
from ..scenario import Scenario
from .channel_fmu import channel_comm_step

__all__ = [
    "CHANNEL",
    "CHANNEL_SAMPLE_TOLERANCE",
    "CONTROLLER",
    "PLANT",
    "SETPOINTS",
    "Component",
    "Connection",
    "Connector",
    "SystemSpec",
    "system_spec",
]

#: instance names of the three components
PLANT, CONTROLLER, SETPOINTS = "well", "controller", "setpoints"
#: instance name of the sampling channel (systems of scenarios with anomalies)
CHANNEL = "channel"
#: the controller's ``sample_tolerance`` in a system with a channel: sample k runs in the second half-step
CHANNEL_SAMPLE_TOLERANCE = 0.5


@dataclass(frozen=True)
class Connector:
    """An FMU variable the system connects or records: ``causality`` "input" or "output", FMI ``unit``.

    Parameters
    ----------
    name : str
        FMI variable name (``"beta[1]"``, ``"q[2]"``).
    causality : str
        "input" or "output".
    unit : str or None, optional
        The variable's FMI unit ("m3/h", "MPa", "1"); None: the FMU declares none.
    """

    name: str
    causality: str
    unit: str | None = None


@dataclass(frozen=True)
class Component:
    """One FMU instance of the system."""

    name: str
    """Instance name."""
    fmu: str
    """File name of the FMU (next to the system file; under ``resources/`` in the SSP archive)."""
    connectors: tuple[Connector, ...]
    """Every output and every connected input."""
    start_values: tuple[tuple[str, float | int], ...]
    """(variable, value) set before initialisation: parameters and initial inputs (an ``int`` is an FMI
    Integer, a ``float`` a Real)."""


@dataclass(frozen=True)
class Connection:
    """``start_component.start -> end_component.end`` (an output to an input).

    Parameters
    ----------
    start_component : str
        Instance name of the component whose output is connected.
    start : str
        Name of that output.
    end_component : str
        Instance name of the component whose input receives it.
    end : str
        Name of that input.
    """

    start_component: str
    start: str
    end_component: str
    end: str


@dataclass(frozen=True)
class SystemSpec:
    """The closed loop of one scenario and one controller kind.

    Parameters
    ----------
    name : str
        System name, ``<scenario>_<kind>`` (names the SSP archive).
    kind : str
        Controller kind: "pid", "mpc", "cascade" or "fusion".
    te_s : float
        Control sample time te, s.
    stop_s : float
        Stop time of the simulation, s.
    n_layers : int
        Number of layers (control loops).
    components : tuple of Component
        The FMU instances (plant, controller, set-points, and the sampling channel if any).
    connections : tuple of Connection
        Every output-to-input connection.
    start_s : float, optional
        Start time of the simulation, s.

    Raises
    ------
    CosimError
        A ``comm_step_s`` that does not divide ``te_s`` into a whole number of steps.
    """

    name: str
    kind: str
    te_s: float
    stop_s: float
    n_layers: int
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    start_s: float = 0.0
    comm_step_s: float = 0.0
    """The communication step of the master, s (0: te); te divided by a whole number of steps."""

    def __post_init__(self) -> None:
        if self.comm_step_s == 0.0:
            object.__setattr__(self, "comm_step_s", self.te_s)
        m = self.te_s / self.comm_step_s
        if not (self.comm_step_s > 0 and abs(m - round(m)) < 1e-9 and round(m) >= 1):
            raise CosimError(
                f"comm_step_s must be te_s / m for a whole m >= 1, got {self.comm_step_s!r} (te {self.te_s!r})"
            )

    @property
    def steps_per_sample(self) -> int:
        """Communication steps per sampling period te."""
        return round(self.te_s / self.comm_step_s)

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)


def _fmu_variables(path: Path):
    from fmpy import read_model_description

    try:
        md = read_model_description(str(path))
    except Exception as exc:  # fmpy raises plain exceptions for broken archives
        raise CosimError(f"{path} is not a readable FMU: {exc}") from None
    return md


def _unit(v) -> str | None:
    if getattr(v, "unit", None):
        return v.unit
    dt = getattr(v, "declaredType", None)
    return getattr(dt, "unit", None) if dt is not None else None


def system_spec(
    scenario: Scenario,
    kind: str,
    plant_fmu: Path,
    controller_fmu: Path,
    setpoint_fmu: Path,
    channel_fmu: Path | None = None,
) -> SystemSpec:
    """The closed loop of ``scenario`` with the controller FMU of ``kind`` (files as named here), and the
    sampling channel FMU between plant and controller when ``channel_fmu`` is given.

    Parameters
    ----------
    scenario : Scenario
        The checked scenario: its plant, openings, settings, set-points and disturbances.
    kind : str
        Controller kind: "pid", "mpc", "cascade" or "fusion".
    plant_fmu : Path
        The plant FMU (read for its variables and units; the system names it by file name).
    controller_fmu : Path
        The ``kind`` controller FMU (read likewise).
    setpoint_fmu : Path
        The set-point source FMU (read likewise).
    channel_fmu : Path, optional
        The sampling channel FMU (scenarios with sampling anomalies); None: the controller samples the plant
        directly.

    Returns
    -------
    SystemSpec
        The components, their start values and the connections.

    Raises
    ------
    CosimError
        An FMU that cannot be read, or that lacks a variable the system needs (named).
    """
    n = scenario.n_layers
    te = scenario.te_s
    plant_md = _fmu_variables(plant_fmu)
    ctrl_md = _fmu_variables(controller_fmu)
    sp_md = _fmu_variables(setpoint_fmu)
    plant_vars = {v.name: v for v in plant_md.modelVariables}
    ctrl_vars = {v.name: v for v in ctrl_md.modelVariables}
    # the plant: every parameter as our master sets it, the openings and the ground valve as start values
    if scenario.plant is None:  # derived when the scenario is checked
        raise CosimError(f"{scenario.source}: the scenario has no plant (scenario.plant is None)")
    params = plant_parameters(scenario.plant, scenario.initial_openings, te / 10.0)
    inputs = {f"beta[{i + 1}]": float(scenario.initial_openings[i]) for i in range(n)}
    inputs["beta0"] = float(scenario.ground_valve_at(0.0))  # what the master starts with
    offsets = [offset_name(p) for p in sorted({d.parameter for d in scenario.disturbances})]
    unknown = sorted((set(params) | set(inputs) | set(offsets)) - set(plant_vars))
    if unknown:
        raise CosimError(f"the plant FMU {plant_fmu.name} has no variable(s) {unknown}")
    plant_connectors = [Connector(f"beta[{i + 1}]", "input", _unit(plant_vars[f"beta[{i + 1}]"])) for i in range(n)]
    if scenario.ground_valve_changes:
        plant_connectors.append(Connector("beta0", "input", _unit(plant_vars["beta0"])))
    plant_connectors += [Connector(name, "input", _unit(plant_vars[name])) for name in offsets]
    plant_connectors += [Connector(name, "output", _unit(plant_vars[name])) for name in output_names(n)]
    plant = Component(
        PLANT,
        plant_fmu.name,
        tuple(plant_connectors),
        tuple((name, float(v)) for name, v in {**params, **inputs}.items()),
    )
    # the controller: its interface, every output, every parameter's start value (the scenario's settings)
    ctrl_connectors = [Connector(f"y[{i + 1}]", "input", _unit(ctrl_vars[f"y[{i + 1}]"])) for i in range(n)]
    ctrl_connectors += [Connector(f"r[{i + 1}]", "input", _unit(ctrl_vars[f"r[{i + 1}]"])) for i in range(n)]
    ctrl_connectors += [
        Connector(v.name, "output", _unit(v))
        for v in ctrl_md.modelVariables
        if v.causality == "output" and v.type == "Real"
    ]
    ctrl_starts = tuple(
        (v.name, int(v.start) if v.type == "Integer" else float(v.start))
        for v in ctrl_md.modelVariables
        if v.causality == "parameter" and v.type in ("Real", "Integer") and v.start is not None
    )
    if channel_fmu is not None:  # sample k runs in the second half of [t_k, t_k+1), from the channel's output
        if "sample_tolerance" not in dict(ctrl_starts):
            raise CosimError(f"the controller FMU {controller_fmu.name} has no parameter sample_tolerance")
        ctrl_starts = tuple(
            (name, CHANNEL_SAMPLE_TOLERANCE if name == "sample_tolerance" else v) for name, v in ctrl_starts
        )
    controller = Component(CONTROLLER, controller_fmu.name, tuple(ctrl_connectors), ctrl_starts)
    setpoints = Component(
        SETPOINTS,
        setpoint_fmu.name,
        tuple(Connector(v.name, "output", _unit(v)) for v in sp_md.modelVariables if v.causality == "output"),
        (),
    )
    components = [plant, controller, setpoints]
    if channel_fmu is not None:
        ch_md = _fmu_variables(channel_fmu)
        ch_connectors = [Connector(v.name, "input", _unit(v)) for v in ch_md.modelVariables if v.causality == "input"]
        ch_connectors += [
            Connector(v.name, "output", _unit(v)) for v in ch_md.modelVariables if v.causality == "output"
        ]
        expected = [f"q_in[{i + 1}]" for i in range(n)]
        expected += [f"u_in[{i + 1}]" for i in range(n)] if scenario.anomalies.jitter_s else []
        if [c.name for c in ch_connectors if c.causality == "input"] != expected:
            raise CosimError(f"the channel FMU {channel_fmu.name} must have the inputs {expected}")
        components.append(Component(CHANNEL, channel_fmu.name, tuple(ch_connectors), ()))
    jittered = channel_fmu is not None and bool(scenario.anomalies.jitter_s)
    comm_step = channel_comm_step(te, scenario.anomalies.jitter_s) if channel_fmu is not None else te
    connections = []
    for i in range(1, n + 1):
        if channel_fmu is not None:
            connections.append(Connection(PLANT, f"q[{i}]", CHANNEL, f"q_in[{i}]"))
            connections.append(Connection(CHANNEL, f"y[{i}]", CONTROLLER, f"y[{i}]"))
        else:
            connections.append(Connection(PLANT, f"q[{i}]", CONTROLLER, f"y[{i}]"))
        if jittered:  # the commands reach the plant at the jittered instants, through the channel
            connections.append(Connection(CONTROLLER, f"u[{i}]", CHANNEL, f"u_in[{i}]"))
            connections.append(Connection(CHANNEL, f"u[{i}]", PLANT, f"beta[{i}]"))
        else:
            connections.append(Connection(CONTROLLER, f"u[{i}]", PLANT, f"beta[{i}]"))
        connections.append(Connection(SETPOINTS, f"r[{i}]", CONTROLLER, f"r[{i}]"))
    if scenario.ground_valve_changes:  # a constant opening stays a start value (see the module docstring)
        connections.append(Connection(SETPOINTS, "beta0", PLANT, "beta0"))
    sp_outputs = {c.name for c in setpoints.connectors}
    missing = [name for name in offsets if name not in sp_outputs]
    if missing:
        raise CosimError(f"the set-point FMU {setpoint_fmu.name} has no output(s) {missing}")
    connections += [Connection(SETPOINTS, name, PLANT, name) for name in offsets]  # the disturbances
    return SystemSpec(
        name=f"{scenario.name}_{kind}",
        kind=kind,
        te_s=te,
        stop_s=scenario.duration_s,
        n_layers=n,
        components=tuple(components),
        connections=tuple(connections),
        comm_step_s=comm_step,
    )
