"""``OspSystemStructure.xml`` of a :class:`~cosim.engines.system.SystemSpec`.

``OspSystemStructure.xml`` (Open Simulation Platform system structure, version 0.1) names the three FMUs by
file (next to it), sets the start value of every parameter and initial input (``InitialValues``) and connects
outputs to inputs (``VariableConnection``, source first); ``BaseStepSize`` and every simulator's ``stepSize``
are the communication step (te; te/2 with a sampling channel), ``EndTime`` the scenario's duration, the
algorithm ``fixedStep``. libcosim (``cosim run``, Vico, libcosimpy's ``CosimExecution.from_osp_config_file``)
opens it as it is.

The disturbances are connections like every other signal (the set-point source's ``d_<parameter>`` outputs to
the plant's offset inputs, :mod:`cosim.engines.system`): no scenario file goes with the system.
"""

from __future__ import annotations

from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from fmu_plant.fmi import fmi_double

from .system import SystemSpec

__all__ = ["OSP_FILE", "OSP_NAMESPACE", "osp_document"]

OSP_FILE = "OspSystemStructure.xml"
OSP_NAMESPACE = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"


def _num(x: float) -> str:
    return fmi_double(x)  # 17 significant digits (the exact double); never infinite


def osp_document(spec: SystemSpec) -> bytes:
    """The ``OspSystemStructure.xml`` of ``spec``, UTF-8.

    Parameters
    ----------
    spec : SystemSpec
        The closed loop: components, start values, connections, times (s) and communication step (s).

    Returns
    -------
    bytes
        The XML document (libcosim's fixed-step algorithm at the communication step).
    """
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
