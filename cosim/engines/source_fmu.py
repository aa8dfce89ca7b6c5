"""``WaterfloodSetpoints.fmu``: the scenario's set-points as an FMI 2.0 co-simulation FMU (pythonfmu).

The exported system (:mod:`cosim.engines.export`) feeds the controller FMU's inputs ``r[i]`` from this FMU's
outputs ``r[i]``: set-points are signals, so an FMI connection carries them to the controller in every master,
fmpy's SSP master included, and a user can replace this FMU by a set-point source of their own. The FMU holds
the set-points at the scenario's sampling instants (what our master hands the controller), computed here with
:meth:`cosim.scenario.Scenario.setpoints_at`, so ramps, square waves and wave codes come out exactly as in our
master; its slave (:mod:`cosim.engines.setpoint_slave`) only looks them up.

It is built like the plant and the controller FMUs (:func:`fmu_plant.fmi.build_python_fmu`): the slave and a
copy of the shared FMI boundary (:mod:`fmu_plant.fmi`) ship as a private package under names unique to the FMU's
content, the table as a resource, units and a complete ModelStructure in modelDescription.xml.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from fmu_plant.fmi import VariableMarkup, build_python_fmu, complete_model_description

from ..scenario import Scenario
from .setpoint_slave import DATA_FILE, DATA_FORMAT, WaterfloodSetpoints, check_table

__all__ = ["SETPOINT_FMU_NAME", "SETPOINT_MODEL_IDENTIFIER", "build_setpoint_fmu", "markdown_table", "setpoint_table"]

SETPOINT_MODEL_IDENTIFIER = WaterfloodSetpoints.__name__
SETPOINT_FMU_NAME = f"{SETPOINT_MODEL_IDENTIFIER}.fmu"
#: the unit of the outputs
_UNITS = {"m3/h": {"m": 3, "s": -1, "factor": 1.0 / 3600.0}, "1": {}}


def setpoint_table(scenario: Scenario, t0: float = 0.0, offsets=None) -> dict:
    """The set-points of ``scenario`` at its sampling instants t0 + k te, k = 0 .. n_steps - 1, as the samples
    where they change (``change_samples``) and the values from there on (``values``, m^3/h per layer); the
    ground valve opening likewise (``beta0_change_samples``, ``beta0_values``: the scenario's schedule, a
    wave-code download, or its constant opening). ``offsets`` (s, per sample): the values are those at the
    jittered instants t0 + k te + offsets[k], as our master samples them (a system with sampling jitter)."""
    te = scenario.te_s
    samples: list[int] = []
    values: list[list[float]] = []
    b_samples: list[int] = []
    b_values: list[float] = []
    for k in range(scenario.n_steps):
        t = t0 + k * te + (0.0 if offsets is None else float(offsets[k]))  # the master's instants
        r = [float(x) for x in scenario.setpoints_at(t)]
        if not values or r != values[-1]:
            samples.append(k)
            values.append(r)
        b = float(scenario.ground_valve_at(t))
        if not b_values or b != b_values[-1]:
            b_samples.append(k)
            b_values.append(b)
    return {
        "format": DATA_FORMAT,
        "scenario": scenario.name,
        "n_layers": scenario.n_layers,
        "te_s": te,
        "t0_s": t0,
        "n_samples": scenario.n_steps,
        "change_samples": samples,
        "values": values,
        "beta0_change_samples": b_samples,
        "beta0_values": b_values,
    }


def _complete_model_description(xml_bytes: bytes, scenario: Scenario) -> bytes:
    """Units, a complete ModelStructure and a DefaultExperiment, which pythonfmu does not write."""
    description = (
        f"Set-points r[i] (m3/h) of the layers and the ground valve opening beta0 of scenario {scenario.name}, "
        f"sampled every te = {scenario.te_s:g} s from t = 0 to {scenario.duration_s:g} s (held before and after)"
    )
    markup = {f"r[{i + 1}]": VariableMarkup(unit="m3/h") for i in range(scenario.n_layers)}
    markup["beta0"] = VariableMarkup(unit="1", min=0.0, max=1.0)
    return complete_model_description(
        xml_bytes,
        variables=markup,
        units=_UNITS,
        stop_time=scenario.duration_s,
        step_size=scenario.te_s,
        dependencies={name: () for name in markup},  # the table in the resources
        description=description,
    )


def build_setpoint_fmu(scenario: Scenario, out_dir: str | os.PathLike, offsets=None) -> Path:
    """Build ``WaterfloodSetpoints.fmu`` for ``scenario`` into ``out_dir``; return its path (``offsets``: those
    of :func:`setpoint_table`).

    The FMU is written under a temporary name and renamed: the destination is complete or untouched.
    """
    table = setpoint_table(scenario, offsets=offsets)
    check_table(table)  # the table the FMU will read, checked as the FMU checks it
    return build_python_fmu(
        out_path=Path(out_dir) / SETPOINT_FMU_NAME,
        tag="setpoints",
        slave=WaterfloodSetpoints,
        resources={DATA_FILE: (json.dumps(table, indent=1) + "\n").encode("utf-8")},
        complete=lambda xml: _complete_model_description(xml, scenario),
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
    )


if __name__ == "__main__":  # pragma: no cover - documentation helper
    print(markdown_table(), end="")
