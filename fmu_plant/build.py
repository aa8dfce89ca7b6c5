"""Build ``LayeredInjectionWell.fmu`` (FMI 2.0 co-simulation) from the pythonfmu slave.

pythonfmu writes the archive; this module then completes its ``modelDescription.xml``:

* ``UnitDefinitions`` and a ``unit`` attribute on every variable (pythonfmu writes none);
* ``min``/``max`` on every input and parameter and on the outputs with a guaranteed range, from the variable
  table (:mod:`fmu_plant.variables`, the same ranges the slave enforces; FMI's bounds are inclusive, the open
  ends are listed in the README), start values with 17 significant digits (exact round trip);
* ``ModelStructure``: outputs without direct feed-through (``dependencies=""``: an output changes only in
  ``fmi2DoStep``) and the ``InitialUnknowns`` that pythonfmu leaves empty;
* a ``DefaultExperiment`` (0 to 1200 s at the paper's te = 1 s).

The physics ships in the FMU as a private package (numpy and scipy only: the slave, the modules it imports and
the shared FMI boundary :mod:`fmu_plant.fmi`, :func:`fmu_plant.fmi.private_package`) together with the default
well as JSON, so the FMU runs wherever Python with numpy and scipy is available. The package and the pythonfmu
slave module have names unique to the FMU's code and well (``_wf_plant_<hash>``, ``wf_plant_<hash>``:
:mod:`fmu_plant.fmi.build`), so several FMUs load into one process without sharing modules.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .fmi import VariableMarkup, build_python_fmu, complete_model_description
from .params import DEFAULT_WELL_FILE, WellParams, load_well
from .scaling import well_for_layers
from .slave import DEFAULTS_FILE, LayeredInjectionWell
from .variables import MICRO_STEP, initial_dependencies, input_start_values, parameter_values, variable_table

__all__ = ["FMU_NAME", "MODEL_IDENTIFIER", "UNITS", "build_fmu"]

MODEL_IDENTIFIER = LayeredInjectionWell.__name__
FMU_NAME = f"{MODEL_IDENTIFIER}.fmu"

#: unit name -> SI base-unit exponents and factor (None: no SI expression with integer exponents)
UNITS: dict[str, dict[str, float] | None] = {
    "1": {},
    "MPa": {"kg": 1, "m": -1, "s": -2, "factor": 1e6},
    "m3/h": {"m": 3, "s": -1, "factor": 1.0 / 3600.0},
    "m": {"m": 1},
    "s": {"s": 1},
    "s2": {"s": 2},
    "kg/m3": {"kg": 1, "m": -3},
    "m/s2": {"m": 1, "s": -2},
    "m/s": {"m": 1, "s": -1},
    "MPa.h/m3": {"kg": 1, "m": -4, "s": -1, "factor": 3.6e9},
    "m.h2/m6": {"m": -5, "s": 2, "factor": 3600.0**2},
    "m3/h/MPa0.5": None,  # (m^3/h)/sqrt(MPa): half-integer exponents cannot be written in FMI 2.0
}


def _complete_model_description(xml_bytes: bytes, n_layers: int, start: dict[str, float]) -> bytes:
    """Units, ranges, exact start values, ModelStructure and the DefaultExperiment (0 to 1200 s, te = 1 s)."""
    markup = {
        s.name: VariableMarkup(
            unit=s.unit,
            min=None if s.bound is None else float(s.bound.lo),
            max=None if s.bound is None else float(s.bound.hi),
            start=start.get(s.name),
        )
        for s in variable_table(n_layers)
    }
    return complete_model_description(
        xml_bytes,
        variables=markup,
        units=UNITS,
        stop_time=1200.0,
        step_size=1.0,
        dependencies=initial_dependencies(n_layers),
    )


def build_fmu(
    out_dir: str | os.PathLike = "build",
    well: str | os.PathLike | WellParams = DEFAULT_WELL_FILE,
    n_layers: int | None = None,
    micro_step_s: float = 0.1,
) -> Path:
    """Build the plant FMU and return its path (``out_dir/LayeredInjectionWell.fmu``).

    Parameters
    ----------
    out_dir : path
        Destination folder (created if needed).
    well : path or WellParams
        Default parameter values of the FMU (every one stays an FMU parameter).
    n_layers : int, optional
        Number of layers; if it differs from the well's, the well's layers are repeated in turn and its
        wellhead scaled with the flow (see :func:`fmu_plant.scaling.well_for_layers`).
    micro_step_s : float
        Default internal integration step, s.

    Notes
    -----
    The FMU is written to a temporary name and renamed, so the destination is either complete or untouched.
    """
    params = well if isinstance(well, WellParams) else load_well(well)
    if n_layers is not None:
        params = well_for_layers(n_layers, params)
    msg = MICRO_STEP.violation("micro_step_s", float(micro_step_s))
    if msg:
        raise ValueError(msg)
    defaults = json.dumps({"params": params.to_dict(), "micro_step": float(micro_step_s)}, indent=1)
    start = parameter_values(params, params.beta_init, float(micro_step_s))  # what the slave starts with
    start.update(input_start_values(params))
    return build_python_fmu(
        out_path=Path(out_dir) / FMU_NAME,
        tag="plant",
        slave=LayeredInjectionWell,
        resources={DEFAULTS_FILE: defaults.encode("utf-8")},
        complete=lambda xml: _complete_model_description(xml, params.n_layers, start),
        package_doc="Private copy of the waterflood-cosim plant physics and its FMI slave.",
    )
