"""``WaterfloodSetpoints.fmu``: the scenario's set-points as an FMI 2.0 co-simulation FMU (pythonfmu).

The exported system (:mod:`cosim.engines.export`) feeds the controller FMU's inputs ``r[i]`` from this FMU's
outputs ``r[i]``: set-points are signals, so an FMI connection carries them to the controller in every master,
fmpy's SSP master included, and a user can replace this FMU by a set-point source of their own. The FMU holds
the set-points at the scenario's sampling instants (what our master hands the controller), computed here with
:meth:`cosim.scenario.Scenario.setpoints_at`, so ramps, square waves and wave codes come out exactly as in our
master; its slave (:mod:`cosim.engines._setpoint_slave`) only looks them up.

The slave module is shipped under a name unique to its source code (``_wf_setpoints_<digest>``): pythonfmu runs
every Python FMU of a process in one interpreter and shares same-named modules, so two set-point FMUs of
different versions in one process never pick up each other's code; two of the same version share the code and
each reads its own table from its own resources folder.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import zipfile
from pathlib import Path
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from fmu_plant.build import UNITS

from ..scenario import Scenario
from ._setpoint_slave import DATA_FILE, DATA_FORMAT, read_table

__all__ = ["SETPOINT_FMU_NAME", "SETPOINT_MODEL_IDENTIFIER", "build_setpoint_fmu", "setpoint_table"]

SETPOINT_MODEL_IDENTIFIER = "WaterfloodSetpoints"
SETPOINT_FMU_NAME = f"{SETPOINT_MODEL_IDENTIFIER}.fmu"
_SLAVE = Path(__file__).with_name("_setpoint_slave.py")


def setpoint_table(scenario: Scenario, t0: float = 0.0) -> dict:
    """The set-points of ``scenario`` at its sampling instants t0 + k te, k = 0 .. n_steps - 1, as the samples
    where they change (``change_samples``) and the values from there on (``values``, m^3/h per layer)."""
    te = scenario.te_s
    samples: list[int] = []
    values: list[list[float]] = []
    for k in range(scenario.n_steps):
        r = [float(x) for x in scenario.setpoints_at(t0 + k * te)]  # the master's instants (no jitter)
        if not values or r != values[-1]:
            samples.append(k)
            values.append(r)
    return {
        "format": DATA_FORMAT,
        "scenario": scenario.name,
        "n_layers": scenario.n_layers,
        "te_s": te,
        "t0_s": t0,
        "n_samples": scenario.n_steps,
        "change_samples": samples,
        "values": values,
    }


def _module_name() -> str:
    """The slave's module name inside the FMU: unique to the slave's source code."""
    digest = hashlib.sha256(_SLAVE.read_bytes()).hexdigest()[:12]
    return f"_wf_setpoints_{digest}"


def _complete_model_description(xml_bytes: bytes, scenario: Scenario) -> bytes:
    """Units, a complete ModelStructure and a DefaultExperiment, which pythonfmu does not write."""
    root = ET.fromstring(xml_bytes)
    root.set(
        "description",
        f"Set-points r[i] (m3/h) of the layers of scenario {scenario.name}, sampled every te = {scenario.te_s:g} s "
        f"from t = 0 to {scenario.duration_s:g} s (held before and after)",
    )
    units = ET.Element("UnitDefinitions")
    u = ET.SubElement(units, "Unit", {"name": "m3/h"})
    ET.SubElement(
        u, "BaseUnit", {k: repr(float(v)) if k == "factor" else str(int(v)) for k, v in UNITS["m3/h"].items()}
    )
    root.insert(list(root).index(root.find("CoSimulation")) + 1, units)
    if root.find("DefaultExperiment") is None:
        de = ET.Element(
            "DefaultExperiment",
            {"startTime": "0.0", "stopTime": repr(float(scenario.duration_s)), "stepSize": repr(float(scenario.te_s))},
        )
        root.insert(list(root).index(root.find("ModelVariables")), de)
    outputs = []
    for idx, sv in enumerate(root.find("ModelVariables").findall("ScalarVariable"), start=1):
        sv.find("Real").set("unit", "m3/h")
        outputs.append(idx)
    ms = root.find("ModelStructure")
    for child in list(ms):
        ms.remove(child)
    out_el = ET.SubElement(ms, "Outputs")
    init_el = ET.SubElement(ms, "InitialUnknowns")
    for idx in outputs:
        ET.SubElement(out_el, "Unknown", {"index": str(idx), "dependencies": ""})
        ET.SubElement(init_el, "Unknown", {"index": str(idx)})
    return parseString(ET.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")


def build_setpoint_fmu(scenario: Scenario, out_dir: str | os.PathLike) -> Path:
    """Build ``WaterfloodSetpoints.fmu`` for ``scenario`` into ``out_dir``; return its path.

    The FMU is written under a temporary name and renamed: the destination is complete or untouched.
    """
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    module = _module_name()
    with tempfile.TemporaryDirectory(prefix="wf_setpoints_") as tmp:
        stage = Path(tmp) / "stage"
        stage.mkdir()
        script = stage / f"{module}.py"
        script.write_bytes(_SLAVE.read_bytes())
        data = stage / DATA_FILE
        data.write_text(json.dumps(setpoint_table(scenario), indent=1), encoding="utf-8")
        read_table(str(stage))  # the table the FMU will read, checked as the FMU checks it
        saved_path = list(sys.path)
        saved_modules = set(sys.modules)
        try:
            raw = FmuBuilder.build_FMU(script, dest=Path(tmp) / "raw", project_files=[data])
        finally:  # pythonfmu leaves its import path and the staged module behind: remove them
            sys.path[:] = saved_path
            for name in set(sys.modules) - saved_modules:
                if name == module:
                    del sys.modules[name]
        tmp_fmu = out_dir / f".{SETPOINT_FMU_NAME}.tmp"
        with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as zout:
            for item in zin.infolist():
                content = zin.read(item.filename)
                if item.filename == "modelDescription.xml":
                    content = _complete_model_description(content, scenario)
                zout.writestr(item, content)
        target = out_dir / SETPOINT_FMU_NAME
        os.replace(tmp_fmu, target)
    return target
