"""The SSP archive (System Structure and Parameterization 1.0) of a :class:`~cosim.engines.system.SystemSpec`.

The archive ``<name>.ssp`` is a zip holding

* ``SystemStructure.ssd``: one system ``<name>`` with its components (``source="resources/<fmu>"``), their
  connectors (every output and every connected input, typed ``ssc:Real`` with its FMI unit), one inline
  parameter binding per component (an ``ssv:ParameterSet`` named ``scenario`` with every start value of the
  system), the connections and a ``DefaultExperiment`` from 0 to the scenario's duration; the communication
  step (te; te/2 with a sampling channel; SSP 1.0 does not standardise it) is in two annotations of the system,
  the OpenModelica one first (``oms:FixedStepMaster``, master ``oms-ma``: OMSimulator reads the system type, a
  weakly coupled system with a fixed-step master, from the first ``org.openmodelica`` annotation and cannot
  open the archive without it) and the OSP one libcosim reads (``osp:FixedStepMaster``);
* ``resources/``: the FMUs, three (four with a sampling channel); the disturbances travel as connections, no
  other file is needed.

The standard's namespace prefixes ``ssd``, ``ssc``, ``ssv`` are used as the standard writes them (some readers,
Ecos among them, look elements up by these prefixed names). fmpy reads it with schema validation.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from fmu_plant.fmi import fmi_double

from .system import SystemSpec

__all__ = ["ANNOTATION_TYPES", "PARAMETER_SET", "SSD_FILE", "ssd_document", "write_ssp"]

SSD_FILE = "SystemStructure.ssd"
#: name of the parameter set of every component's binding (Ecos applies a set by name: ``init(parameter_set=)``)
PARAMETER_SET = "scenario"
_NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
#: the annotation types of the system, in the order they are written
ANNOTATION_TYPES = ("org.openmodelica", "org.open-simulation-platform")


def _q(prefix: str, tag: str) -> str:
    return f"{prefix}:{tag}"


def _num(x: float) -> str:
    return fmi_double(x)  # 17 significant digits (the exact double); never infinite


def ssd_document(spec: SystemSpec, units: dict[str, dict[str, float]] | None = None) -> bytes:
    """``SystemStructure.ssd`` of ``spec``, UTF-8. ``units``: FMI unit name -> SI base-unit exponents (and
    ``factor``/``offset``) for the ``Units`` section; a connector's unit outside it is not written.

    Parameters
    ----------
    spec : SystemSpec
        The closed loop: components, start values, connections, times (s).
    units : dict, optional
        FMI unit name -> ``{"kg": ..., "m": ..., "s": ..., "factor": ..., "offset": ...}`` (SSP ``BaseUnit``
        attributes); None: no ``Units`` section and no connector units.

    Returns
    -------
    bytes
        The XML document.
    """
    units = units or {}
    attrs = {f"xmlns:{p}": uri for p, uri in _NS.items() if p not in ("osp", "oms")}
    attrs |= {"version": "1.0", "name": spec.name}
    root = ET.Element(_q("ssd", "SystemStructureDescription"), attrs)
    system = ET.SubElement(
        root,
        _q("ssd", "System"),
        {"name": spec.name, "description": f"closed loop of {spec.name}: plant, {spec.kind} controller, set-points"},
    )
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    used_units: set[str] = set()
    for c in spec.components:
        comp = ET.SubElement(
            elements,
            _q("ssd", "Component"),
            {"name": c.name, "type": "application/x-fmu-sharedlibrary", "source": f"resources/{c.fmu}"},
        )
        conns = ET.SubElement(comp, _q("ssd", "Connectors"))
        for k in c.connectors:
            conn = ET.SubElement(conns, _q("ssd", "Connector"), {"name": k.name, "kind": k.causality})
            real = ET.SubElement(conn, _q("ssc", "Real"))
            if k.unit and k.unit in units:
                real.set("unit", k.unit)
                used_units.add(k.unit)
        if c.start_values:
            bindings = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
            binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
            values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
            pset = ET.SubElement(values, _q("ssv", "ParameterSet"), {"version": "1.0", "name": PARAMETER_SET})
            params = ET.SubElement(pset, _q("ssv", "Parameters"))
            for name, value in c.start_values:
                p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": name})
                if isinstance(value, int):
                    ET.SubElement(p, _q("ssv", "Integer"), {"value": str(value)})
                else:
                    ET.SubElement(p, _q("ssv", "Real"), {"value": _num(value)})
    connections = ET.SubElement(system, _q("ssd", "Connections"))
    for link in spec.connections:
        ET.SubElement(
            connections,
            _q("ssd", "Connection"),
            {"startElement": link.start_component, "startConnector": link.start, "endElement": link.end_component,
             "endConnector": link.end},
        )  # fmt: skip
    annotations = ET.SubElement(system, _q("ssd", "Annotations"))
    oms = ET.SubElement(annotations, _q("ssc", "Annotation"), {"type": ANNOTATION_TYPES[0], "xmlns:oms": _NS["oms"]})
    oms_info = ET.SubElement(ET.SubElement(oms, _q("oms", "Annotations")), _q("oms", "SimulationInformation"))
    ET.SubElement(oms_info, _q("oms", "FixedStepMaster"), {"description": "oms-ma", "stepSize": _num(spec.comm_step_s)})
    osp = ET.SubElement(annotations, _q("ssc", "Annotation"), {"type": ANNOTATION_TYPES[1], "xmlns:osp": _NS["osp"]})
    info = ET.SubElement(osp, _q("osp", "SimulationInformation"))
    fixed_step = {"description": "FixedStepAlgorithm", "stepSize": _num(spec.comm_step_s)}
    ET.SubElement(info, _q("osp", "FixedStepMaster"), fixed_step)
    if used_units:
        units_el = ET.SubElement(root, _q("ssd", "Units"))
        for name in sorted(used_units):
            u = ET.SubElement(units_el, _q("ssc", "Unit"), {"name": name})
            base = {k: (_num(v) if k in ("factor", "offset") else str(int(v))) for k, v in units[name].items()}
            ET.SubElement(u, _q("ssc", "BaseUnit"), base)
    experiment = {"startTime": _num(spec.start_s), "stopTime": _num(spec.stop_s)}
    ET.SubElement(root, _q("ssd", "DefaultExperiment"), experiment)
    return parseString(ET.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")


def write_ssp(spec: SystemSpec, fmu_dir: str | os.PathLike, path: str | os.PathLike, units=None) -> Path:
    """Write the SSP archive of ``spec`` to ``path``, taking the FMUs from ``fmu_dir``; return ``path``.

    Parameters
    ----------
    spec : SystemSpec
        The closed loop.
    fmu_dir : str or os.PathLike
        Folder holding the components' FMUs (stored under ``resources/`` in the archive).
    path : str or os.PathLike
        The ``.ssp`` file to write.
    units : dict, optional
        The ``Units`` section, as in :func:`ssd_document`.

    Returns
    -------
    Path
        ``path``.
    """
    path, fmu_dir = Path(path), Path(fmu_dir)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(SSD_FILE, ssd_document(spec, units))
        for c in spec.components:
            z.write(fmu_dir / c.fmu, f"resources/{c.fmu}")
    return path
