"""``WaterfloodSetpoints.fmu``: the scenario's schedule as an FMI 2.0 co-simulation FMU (pythonfmu).

The exported system (:mod:`cosim.engines.export`) feeds the controller FMU's inputs ``r[i]``, the plant's
ground valve ``beta0`` and the plant's offset inputs ``d_<parameter>`` from this FMU's outputs: everything our
master schedules is a signal here, so an FMI connection carries it in every master, fmpy's SSP master included,
and a user can replace this FMU by a source of their own. The signals are :func:`source_signals`, the one
description of the source (the slave, the table file and the model description are generic over it):

* ``r[i]`` (m^3/h): the set-points at the scenario's sampling instants, computed with
  :meth:`cosim.scenario.Scenario.setpoints_at` (ramps, square waves, wave codes exactly as in our master);
* ``beta0`` (1): the ground valve opening (its schedule, a wave-code download, or its constant opening);
* ``d_<parameter>`` for each disturbed plant parameter: (the value :class:`cosim.master.DisturbanceSchedule`
  gives at t_k) - (the parameter's value in the system), so the plant's effective parameter P + d is the
  master's value (exactly when v / P lies in [1/2, 2], Sterbenz; see :mod:`fmu_plant.variables`).

Each signal is held from its change samples k on (t = k te, the first change at sample 0): the value at the
last sampling instant at or before t, the timing of ``beta0`` and ``r[i]`` in our master. With sampling jitter
(a system with the sampling channel at the finer communication step h,
:func:`cosim.engines.channel_fmu.channel_comm_step`) the table counts communication points instead (its
``te_s`` is h): sample k's values, those our master computes at its jittered instant t'_k, hold from the
communication point nearest t'_k, where the channel takes sample k and hands on the command.

It is built like the plant and the controller FMUs (:func:`fmu_plant.fmi.build_python_fmu`): the slave and a
copy of the shared FMI boundary (:mod:`fmu_plant.fmi`) ship as a private package under names unique to the FMU's
content, the table as a resource, units and a complete ModelStructure in modelDescription.xml.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from fmu_plant.build import UNITS
from fmu_plant.fmi import VariableMarkup, build_python_fmu, complete_model_description
from fmu_plant.variables import offset_name, variable_table

from ..master import DisturbanceSchedule
from ..plant import plant_parameters
from ..scenario import Scenario
from .setpoint_slave import DATA_FILE, DATA_FORMAT, WaterfloodSetpoints, check_table

__all__ = [
    "SETPOINT_FMU_NAME",
    "SETPOINT_MODEL_IDENTIFIER",
    "SourceSignal",
    "build_setpoint_fmu",
    "markdown_table",
    "setpoint_table",
    "source_signals",
]

SETPOINT_MODEL_IDENTIFIER = WaterfloodSetpoints.__name__
SETPOINT_FMU_NAME = f"{SETPOINT_MODEL_IDENTIFIER}.fmu"


@dataclass(frozen=True)
class SourceSignal:
    """One output of the source: ``values[j]`` from sample ``change_samples[j]`` on (t = k te), held."""

    name: str
    """The output's name (``"r[2]"``, ``"beta0"``, ``"d_pump_H0"``)."""
    unit: str | None
    """Its FMI unit (None: none declared)."""
    description: str
    """Its description in the modelDescription."""
    change_samples: tuple[int, ...]
    """Samples where the value changes, rising, the first 0."""
    values: tuple[float, ...]
    """The value from each change sample on."""


def _held(values: list[float]) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """(change samples, values) of a sequence of values at the samples 0 .. n - 1."""
    samples: list[int] = []
    out: list[float] = []
    for k, v in enumerate(values):
        if not out or v != out[-1]:
            samples.append(k)
            out.append(float(v))
    return tuple(samples), tuple(out)


def jitter_grid(scenario: Scenario, comm_step_s: float) -> tuple[list[float], list[int]]:
    """Our master's jittered instants t'_k and the communication points nearest them (indices j: t = j h).

    Parameters
    ----------
    scenario : Scenario
        Its sampling anomalies, te, run length and seed (the master's jitter draws).
    comm_step_s : float
        The exported system's communication step h, s.
    """
    from ..anomalies import AnomalyInjector

    a = scenario.anomalies
    inj = AnomalyInjector(a, scenario.n_layers, scenario.te_s, scenario.n_steps, scenario.seed)
    times = [inj.time(k) for k in range(scenario.n_steps)]
    return times, [math.floor(t / comm_step_s + 0.5) for t in times]


def source_signals(scenario: Scenario, comm_step_s: float | None = None) -> tuple[SourceSignal, ...]:
    """The source's outputs for ``scenario``: ``r[i]``, ``beta0`` and ``d_<parameter>`` for each disturbed
    parameter (sorted by name), sampled at the master's instants k te, k = 0 .. n_steps - 1; with sampling jitter
    and the system's ``comm_step_s``, at its jittered instants, the change samples then communication points.

    Parameters
    ----------
    scenario : Scenario
        Its set-points, ground valve schedule and disturbances.
    comm_step_s : float, optional
        The exported system's communication step, s (only a scenario with sampling jitter uses it).
    """
    signals = _signals(scenario, comm_step_s)
    if comm_step_s is None or not scenario.anomalies.jitter_s:
        return signals
    _, points = jitter_grid(scenario, comm_step_s)
    return tuple(dataclasses.replace(s, change_samples=tuple(points[k] for k in s.change_samples)) for s in signals)


def _signals(scenario: Scenario, comm_step_s: float | None) -> tuple[SourceSignal, ...]:
    n, te, n_steps = scenario.n_layers, scenario.te_s, scenario.n_steps
    times = [k * te for k in range(n_steps)]
    if comm_step_s is not None and scenario.anomalies.jitter_s:
        times = jitter_grid(scenario, comm_step_s)[0]
    setpoints = [[float(x) for x in scenario.setpoints_at(t)] for t in times]
    signals = []
    for i in range(n):
        samples, values = _held([row[i] for row in setpoints])
        desc = f"flow set-point of layer {i + 1} (sampled at te, held between samples)"
        signals.append(SourceSignal(f"r[{i + 1}]", "m3/h", desc, samples, values))
    samples, values = _held([float(scenario.ground_valve_at(t)) for t in times])
    desc = "ground valve opening, fraction (sampled at te, held between samples)"
    signals.append(SourceSignal("beta0", "1", desc, samples, values))
    disturbed = sorted({d.parameter for d in scenario.disturbances})
    if disturbed:
        if scenario.plant is None:  # derived when the scenario is checked
            raise ValueError(f"{scenario.source}: the scenario has no plant (scenario.plant is None)")
        system = plant_parameters(scenario.plant, scenario.initial_openings, te / 10.0)  # as system.py sets them
        schedule = DisturbanceSchedule(scenario.disturbances, {p: system[p] for p in disturbed})
        offsets: dict[str, list[float]] = {p: [] for p in disturbed}
        for t in times:
            schedule.changes_at(t)
            for p in disturbed:
                offsets[p].append(schedule.values[p] - system[p])  # P + (v - P) == v when v / P is in [1/2, 2]
        units = {s.name: s.unit for s in variable_table(n)}
        for p in disturbed:
            samples, values = _held(offsets[p])
            desc = (
                f"offset of the plant parameter {p} (connected to the plant's {offset_name(p)}): its value from the "
                f"scenario's disturbances minus its value in the system, {system[p]!r} (sampled at te, held)"
            )
            signals.append(SourceSignal(offset_name(p), units[p], desc, samples, values))
    return tuple(signals)


def setpoint_table(scenario: Scenario, comm_step_s: float | None = None) -> dict:
    """The content of the FMU's table file (:data:`DATA_FILE`): the signals of :func:`source_signals`.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose signals are written.
    comm_step_s : float, optional
        The exported system's communication step, s: with sampling jitter the table counts communication points.
    """
    te, n_samples = scenario.te_s, scenario.n_steps
    if comm_step_s is not None and scenario.anomalies.jitter_s:  # counted in communication points
        te, n_samples = comm_step_s, round(scenario.duration_s / comm_step_s)
    return {
        "format": DATA_FORMAT,
        "scenario": scenario.name,
        "te_s": te,
        "t0_s": 0.0,
        "n_samples": n_samples,
        "signals": [
            {
                "name": s.name,
                "unit": s.unit,
                "description": s.description,
                "change_samples": list(s.change_samples),
                "values": list(s.values),
            }
            for s in source_signals(scenario, comm_step_s)
        ],
    }


def _markup(s: SourceSignal) -> VariableMarkup:
    if s.name == "beta0":
        return VariableMarkup(unit=s.unit, min=0.0, max=1.0)
    if s.name.startswith("r["):
        return VariableMarkup(unit=s.unit, min=0.0)
    return VariableMarkup(unit=s.unit)


def _complete_model_description(xml_bytes: bytes, scenario: Scenario, signals: tuple[SourceSignal, ...]) -> bytes:
    """Units, a complete ModelStructure and a DefaultExperiment, which pythonfmu does not write."""
    offsets = [s.name for s in signals if s.name.startswith("d_")]
    description = (
        f"Set-points r[i] (m3/h) of the layers, the ground valve opening beta0"
        f"{' and the plant offsets ' + ', '.join(offsets) if offsets else ''} of scenario {scenario.name}, "
        f"sampled every te = {scenario.te_s:g} s from t = 0 to {scenario.duration_s:g} s (held before and after)"
    )
    markup = {s.name: _markup(s) for s in signals}
    used = {s.unit for s in signals if s.unit is not None}
    return complete_model_description(
        xml_bytes,
        variables=markup,
        units={u: UNITS[u] for u in sorted(used) if u in UNITS},
        stop_time=scenario.duration_s,
        step_size=scenario.te_s,
        dependencies={name: () for name in markup},  # the table in the resources
        description=description,
    )


def build_setpoint_fmu(scenario: Scenario, out_dir: str | os.PathLike, comm_step_s: float | None = None) -> Path:
    """Build ``WaterfloodSetpoints.fmu`` for ``scenario`` into ``out_dir``; return its path (``comm_step_s``: the
    system's communication step, for the jittered instants of :func:`source_signals`).

    The FMU is written under a temporary name and renamed: the destination is complete or untouched.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose signals the FMU plays.
    out_dir : str or path
        Destination folder.
    comm_step_s : float, optional
        The exported system's communication step, s (only a scenario with sampling jitter uses it).
    """
    table = setpoint_table(scenario, comm_step_s)
    check_table(table)  # the table the FMU will read, checked as the FMU checks it
    signals = source_signals(scenario, comm_step_s)
    return build_python_fmu(
        out_path=Path(out_dir) / SETPOINT_FMU_NAME,
        tag="setpoints",
        slave=WaterfloodSetpoints,
        resources={DATA_FILE: (json.dumps(table, indent=1) + "\n").encode("utf-8")},
        complete=lambda xml: _complete_model_description(xml, scenario, signals),
        package_doc=f"Private copy of the waterflood-cosim set-point source of scenario {scenario.name}.",
    )


def markdown_table() -> str:
    """The variable table of the set-point FMU in Markdown (``docs/FMI.md``; a test keeps the two equal)."""
    return (
        "| name | causality | type | unit | range | meaning |\n"
        "|---|---|---|---|---|---|\n"
        "| `r[i]` | output | Real | m3/h | [0, INF) | flow set-point of layer i (sampled at te, held between "
        "samples) |\n"
        "| `beta0` | output | Real | 1 | [0, 1] | ground valve opening, fraction (the scenario's schedule, a wave-code "
        "download, or its constant opening; sampled at te, held between samples) |\n"
        "| `d_<parameter>` | output | Real | the parameter's | | one per disturbed plant parameter (`d_pump_H0`, "
        "`d_b[2]`): the value the scenario's disturbances give it at t_k minus its value in the system, connected "
        "to the plant's offset input of the same name (sampled at te, held between samples) |\n"
    )


if __name__ == "__main__":  # pragma: no cover - documentation helper
    print(markdown_table(), end="")
