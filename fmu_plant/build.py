"""Build ``LayeredInjectionWell.fmu`` (FMI 2.0 co-simulation) from the pythonfmu slave.

pythonfmu writes the archive; this module then completes its ``modelDescription.xml``:

* ``UnitDefinitions`` and a ``unit`` attribute on every variable (pythonfmu writes none);
* ``min``/``max`` on every input and parameter and on the outputs with a guaranteed range, from the variable
  table (:mod:`fmu_plant.variables`, the same ranges the slave enforces; FMI's bounds are inclusive, the open
  ends are listed in the README), start values with 17 significant digits (exact round trip);
* ``ModelStructure``: outputs without direct feed-through (``dependencies=""``: an output changes only in
  ``fmi2DoStep``) and the ``InitialUnknowns`` that pythonfmu leaves empty;
* a ``DefaultExperiment`` (0 to 1200 s at the paper's te = 1 s).

The physics ships in the FMU as a private package (numpy and scipy only; the slave and the shared FMI
boundary :mod:`fmu_plant.fmi_base` with it) together with the default well as JSON, so the FMU runs wherever
Python with numpy and scipy is available. The package and the pythonfmu slave module have names unique to the
FMU's code and well (``_wf_plant_<hash>``, ``wf_plant_<hash>``: :mod:`fmu_plant.fmi_build`), so several FMUs
load into one process without sharing modules.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from .fmi_build import build_python_fmu, shipped_modules, unit_definitions
from .params import DEFAULT_WELL_FILE, WellParams, load_well
from .scaling import well_for_layers
from .variables import MICRO_STEP, parameter_values, variable_table

__all__ = ["FMU_NAME", "MODEL_IDENTIFIER", "UNITS", "build_fmu"]

MODEL_IDENTIFIER = "LayeredInjectionWell"
FMU_NAME = f"{MODEL_IDENTIFIER}.fmu"

_HERE = Path(__file__).resolve().parent
#: modules of the plain-Python physics and the slave that go into the FMU (numpy/scipy only)
_PHYSICS_MODULES = (
    "_version.py",
    "exceptions.py",
    "params.py",
    "hydraulics.py",
    "dynamics.py",
    "variables.py",
    "fmi_base.py",
    "slave.py",
)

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
    specs = {s.name: s for s in variable_table(n_layers)}
    root = ET.fromstring(xml_bytes)
    # --- units ---------------------------------------------------------------------------------------
    units = unit_definitions(UNITS)
    cs_index = list(root).index(root.find("CoSimulation"))
    root.insert(cs_index + 1, units)
    # --- default experiment -------------------------------------------------------------------------
    if root.find("DefaultExperiment") is None:
        de = ET.Element("DefaultExperiment", {"startTime": "0.0", "stopTime": "1200.0", "stepSize": "1.0"})
        root.insert(list(root).index(root.find("ModelVariables")), de)
    # --- variables -----------------------------------------------------------------------------------
    outputs: list[int] = []
    for idx, sv in enumerate(root.find("ModelVariables").findall("ScalarVariable"), start=1):
        spec = specs.get(sv.get("name"))
        if spec is None:
            raise RuntimeError(f"modelDescription variable {sv.get('name')!r} has no unit specification")
        real = sv.find("Real")
        real.set("unit", spec.unit)
        if spec.bound is not None:
            real.set("min", repr(float(spec.bound.lo)))
            real.set("max", repr(float(spec.bound.hi)))
        if real.get("start") is not None:  # pythonfmu writes 16 digits: write the exact value
            real.set("start", repr(float(start[spec.name])))
        if spec.kind == "output":
            outputs.append(idx)
    # --- model structure --------------------------------------------------------------------------------
    ms = root.find("ModelStructure")
    for child in list(ms):
        ms.remove(child)
    out_el = ET.SubElement(ms, "Outputs")
    for idx in outputs:
        ET.SubElement(out_el, "Unknown", {"index": str(idx), "dependencies": ""})
    init_el = ET.SubElement(ms, "InitialUnknowns")
    for idx in outputs:
        ET.SubElement(init_el, "Unknown", {"index": str(idx)})
    return parseString(ET.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")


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
    start.update({f"beta[{i + 1}]": float(b) for i, b in enumerate(params.beta_init)}, beta0=float(params.beta0_init))
    return build_python_fmu(
        out_path=Path(out_dir) / FMU_NAME,
        tag="plant",
        class_name=MODEL_IDENTIFIER,
        class_module="slave",
        package_files=shipped_modules(_HERE, _PHYSICS_MODULES),
        resources={"well_defaults.json": defaults.encode("utf-8")},
        complete=lambda xml: _complete_model_description(xml, params.n_layers, start),
        package_doc="Private copy of the waterflood-cosim plant physics and its FMI slave.",
    )
