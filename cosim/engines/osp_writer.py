"""``OspSystemStructure.xml`` and the libcosim scenario file of a :class:`~cosim.engines.system.SystemSpec`.

``OspSystemStructure.xml`` (Open Simulation Platform system structure, version 0.1) names the three FMUs by
file (next to it), sets the start value of every parameter and initial input (``InitialValues``) and connects
outputs to inputs (``VariableConnection``, source first); ``BaseStepSize`` and every simulator's ``stepSize``
are the communication step (te; te/2 with a sampling channel), ``EndTime`` the scenario's duration, the
algorithm ``fixedStep``. libcosim (``cosim run``, Vico, libcosimpy's ``CosimExecution.from_osp_config_file``)
opens it as it is.

The disturbances change tunable plant parameters, which no FMI connection can drive: they are written as a
libcosim scenario file (``disturbances.json``: one ``override`` event per parameter change, at the sampling
instant, relative to the start), which libcosim loads next to the system (``cosim run OspSystemStructure.xml
--scenario disturbances.json``, or a scenario manager in libcosimpy). The other engines read the same events
(:func:`read_events`).
"""

from __future__ import annotations

import json
from pathlib import Path
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from fmu_plant.fmi import fmi_double

from ..exceptions import CosimError
from .system import ParameterEvent, SystemSpec

__all__ = ["EVENTS_FILE", "OSP_FILE", "OSP_NAMESPACE", "events_document", "osp_document", "read_events"]

OSP_FILE = "OspSystemStructure.xml"
EVENTS_FILE = "disturbances.json"
OSP_NAMESPACE = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"


def _num(x: float) -> str:
    return fmi_double(x)  # 17 significant digits (the exact double); never infinite


def osp_document(spec: SystemSpec) -> bytes:
    """The ``OspSystemStructure.xml`` of ``spec``, UTF-8."""
    root = ET.Element("OspSystemStructure", {"xmlns": OSP_NAMESPACE, "version": "0.1"})
    ET.SubElement(root, "StartTime").text = _num(spec.start_s)
    ET.SubElement(root, "EndTime").text = _num(spec.stop_s)
    ET.SubElement(root, "BaseStepSize").text = _num(spec.comm_step_s)
    ET.SubElement(root, "Algorithm").text = "fixedStep"
    sims = ET.SubElement(root, "Simulators")
    for c in spec.components:
        sim = ET.SubElement(sims, "Simulator", {"name": c.name, "source": c.fmu, "stepSize": _num(spec.comm_step_s)})
        if c.start_values:
            iv = ET.SubElement(sim, "InitialValues")
            for name, value in c.start_values:
                el = ET.SubElement(iv, "InitialValue", {"variable": name})
                if isinstance(value, int):
                    ET.SubElement(el, "Integer", {"value": str(value)})
                else:
                    ET.SubElement(el, "Real", {"value": _num(value)})
    conns = ET.SubElement(root, "Connections")
    for k in spec.connections:
        vc = ET.SubElement(conns, "VariableConnection")
        ET.SubElement(vc, "Variable", {"simulator": k.start_component, "name": k.start})
        ET.SubElement(vc, "Variable", {"simulator": k.end_component, "name": k.end})
    return parseString(ET.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")


def events_document(spec: SystemSpec) -> bytes:
    """The disturbances of ``spec`` as a libcosim scenario file (JSON, which libcosim's YAML reader takes)."""
    doc = {
        "description": (
            f"disturbances of {spec.name}: tunable plant parameters changed at the sampling instants "
            f"(te = {spec.te_s:g} s), before the step from each"
        ),
        "events": [
            {"time": e.t_s, "model": e.component, "variable": e.variable, "action": "override", "value": e.value}
            for e in spec.events
        ],
        "end": spec.stop_s,
    }
    return (json.dumps(doc, indent=1) + "\n").encode("utf-8")


def read_events(path: str | Path) -> tuple[ParameterEvent, ...]:
    """The parameter events of a ``disturbances.json`` (only ``override`` events are written or accepted)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CosimError(f"cannot read the disturbance events {path}: {exc}") from None
    events = []
    for j, e in enumerate(doc.get("events", [])):
        try:
            if e["action"] != "override":
                raise ValueError(f"action {e['action']!r}, expected 'override'")
            events.append(ParameterEvent(float(e["time"]), str(e["model"]), str(e["variable"]), float(e["value"])))
        except (KeyError, TypeError, ValueError) as exc:
            raise CosimError(f"{path}: events[{j + 1}] is not a parameter event: {exc}") from None
    return tuple(events)
