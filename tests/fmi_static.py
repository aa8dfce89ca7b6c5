"""Static checks of the FMUs and archives the project writes: what OMSimulator, FMUContainer and the
FMUComplianceChecker stumbled on (issue 18, item 2).

* every ``InitialUnknowns`` entry (FMI 2.0) / ``InitialUnknown`` (FMI 3.0) and every output entry carries a
  ``dependencies`` attribute that lists only inputs and parameters of the FMU, and every output is listed;
* every start value, bound and SSP/OSP parameter value is a finite number (no ``INF``, ``-INF``, ``NaN``);
* an SSP archive's system carries the ``org.openmodelica`` annotation (a fixed-step master, step te) before the
  OSP one, with the same step;
* a system has no algebraic loop at initialisation: following connections (output -> input) and the initial
  dependencies (input -> output) of every FMU never comes back to where it started.

Each check returns the list of what is wrong (empty: clean), so a failing test names every offence.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
SSC = "{http://ssp-standard.org/SSP1/SystemStructureCommon}"
SSV = "{http://ssp-standard.org/SSP1/SystemStructureParameterValues}"
OMS = "{https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd}"
OSP_ANN = "{http://opensimulationplatform.com/SSP/OSPAnnotations}"
_NUMERIC = ("start", "min", "max", "nominal")


def _finite(text: str) -> bool:
    try:
        return all(math.isfinite(float(x)) for x in text.split())
    except ValueError:
        return False


def model_description(fmu: str | Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def _numeric_problems(where: str, el: ET.Element, type_tags: tuple[str, ...]) -> list[str]:
    out = []
    for t in el.iter():
        if t.tag in type_tags:
            out += [f"{where}: {t.tag} {a}={t.get(a)!r} is not finite" for a in _NUMERIC if t.get(a) is not None
                    and not _finite(t.get(a, ""))]  # fmt: skip
    return out


def initial_graph(root: ET.Element) -> tuple[dict[str, set[str]], dict[str, str]]:
    """``(deps, causality)``: each initial unknown's name -> the names it depends on, and every variable's
    causality, of an FMI 2.0 or 3.0 modelDescription."""
    if root.get("fmiVersion", "").startswith("3"):
        variables = [v for v in root.find("ModelVariables") if v.get("valueReference") is not None]
        by_key = {v.get("valueReference"): v for v in variables}
        ms = root.find("ModelStructure")
        entries = [e for e in ms if e.tag == "InitialUnknown"]
        key = "valueReference"
    else:
        variables = list(root.find("ModelVariables").findall("ScalarVariable"))
        by_key = {str(i): v for i, v in enumerate(variables, start=1)}
        entries = list(root.find("ModelStructure").find("InitialUnknowns"))
        key = "index"
    causality = {v.get("name"): v.get("causality", "local") for v in variables}
    inputs = {n for n, c in causality.items() if c == "input"}
    deps = {}
    for e in entries:
        name = by_key[e.get(key)].get("name")
        if e.get("dependencies") is None:  # FMI: no attribute means every known, so every input
            deps[name] = set(inputs)
        else:
            deps[name] = {by_key[d].get("name") for d in e.get("dependencies", "").split()}
    return deps, causality


def model_description_problems(root: ET.Element, where: str) -> list[str]:
    """What is wrong with one FMU's modelDescription (FMI 2.0 or 3.0)."""
    fmi3 = root.get("fmiVersion", "").startswith("3")
    out: list[str] = []
    ms = root.find("ModelStructure")
    if fmi3:
        variables = [v for v in root.find("ModelVariables") if v.get("valueReference") is not None]
        keys = {v.get("valueReference"): v for v in variables}
        out_entries = [e for e in ms if e.tag == "Output"]
        init_entries = [e for e in ms if e.tag == "InitialUnknown"]
        key = "valueReference"
        out += _numeric_problems(where, root.find("ModelVariables"), ("Float64", "Float32", "Int32", "Int64"))
    else:
        variables = list(root.find("ModelVariables").findall("ScalarVariable"))
        keys = {str(i): v for i, v in enumerate(variables, start=1)}
        out_entries = list(ms.find("Outputs")) if ms.find("Outputs") is not None else []
        init_entries = list(ms.find("InitialUnknowns")) if ms.find("InitialUnknowns") is not None else []
        key = "index"
        out += _numeric_problems(where, root.find("ModelVariables"), ("Real", "Integer"))
    outputs = {k for k, v in keys.items() if v.get("causality") == "output"}
    must_init = outputs | {k for k, v in keys.items() if v.get("causality") == "calculatedParameter"}
    # FMI 3.0: an output that belongs to a clock (``clocks``) gets its value when its clock ticks, not in
    # Initialization Mode, and is no initial unknown (the clocked controller FMUs)
    must_init -= {k for k in outputs if fmi3 and keys[k].get("clocks")}
    listed_out = {e.get(key) for e in out_entries}
    listed_init = {e.get(key) for e in init_entries}
    if listed_out != outputs:
        out.append(f"{where}: Outputs lists {sorted(listed_out)}, the outputs are {sorted(outputs)}")
    if not must_init <= listed_init:
        out.append(f"{where}: InitialUnknowns miss {sorted(must_init - listed_init)}")
    for e in out_entries + init_entries:
        deps = e.get("dependencies")
        name = keys[e.get(key)].get("name") if e.get(key) in keys else e.get(key)
        if deps is None:
            out.append(f"{where}: {e.tag} {name!r} has no dependencies attribute")
            continue
        for d in deps.split():
            v = keys.get(d)
            if v is None:
                out.append(f"{where}: {e.tag} {name!r} depends on {d}, which is no variable")
            elif v.get("causality") not in ("input", "parameter"):
                out.append(f"{where}: {e.tag} {name!r} depends on {v.get('name')!r} ({v.get('causality')})")
    return out


def fmu_problems(fmu: str | Path) -> list[str]:
    return model_description_problems(model_description(fmu), Path(fmu).name)


def ssp_problems(ssp: str | Path, te_s: float) -> list[str]:
    """What is wrong with an SSP archive: its SystemStructure.ssd, every FMU in it, and loops at initialisation."""
    out: list[str] = []
    with zipfile.ZipFile(ssp) as z:
        ssd = ET.fromstring(z.read("SystemStructure.ssd"))
        system = ssd.find(f"{SSD}System")
        anns = system.find(f"{SSD}Annotations")
        types = [a.get("type") for a in anns.findall(f"{SSC}Annotation")] if anns is not None else []
        if types[:1] != ["org.openmodelica"]:
            out.append(f"SystemStructure.ssd: the first system annotation is {types[:1]}, not org.openmodelica")
        else:
            master = anns.find(f"{SSC}Annotation").find(
                f"{OMS}Annotations/{OMS}SimulationInformation/{OMS}FixedStepMaster"
            )
            if master is None or float(master.get("stepSize", "nan")) != te_s:
                out.append(f"SystemStructure.ssd: no oms:FixedStepMaster with stepSize {te_s}")
        if "org.open-simulation-platform" not in types:
            out.append("SystemStructure.ssd: the OSP annotation is gone")
        for p in ssd.iter(f"{SSV}Parameter"):
            for v in p:
                if v.tag == f"{SSV}Real" and not _finite(v.get("value", "")):
                    out.append(f"SystemStructure.ssd: parameter {p.get('name')!r} = {v.get('value')!r} is not finite")
        graphs = {}
        for comp in system.find(f"{SSD}Elements").findall(f"{SSD}Component"):
            root = ET.fromstring(zipfile.ZipFile(z.open(comp.get("source"))).read("modelDescription.xml"))
            out += model_description_problems(root, f"{ssp}:{comp.get('source')}")
            graphs[comp.get("name")] = initial_graph(root)[0]
        links = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
                 for c in system.find(f"{SSD}Connections").findall(f"{SSD}Connection")]  # fmt: skip
    loop = initial_loop(graphs, links)
    if loop:
        out.append(f"{Path(ssp).name}: algebraic loop at initialisation: {' -> '.join(loop)}")
    return out


def initial_loop(graphs: dict[str, dict[str, set[str]]], links) -> list[str]:
    """A loop ``[a.x, b.y, ..., a.x]`` through connections and initial dependencies ([] if there is none)."""
    edges: dict[str, set[str]] = {}
    for a, x, b, y in links:
        edges.setdefault(f"{a}.{x}", set()).add(f"{b}.{y}")
    for comp, deps in graphs.items():
        for unknown, knowns in deps.items():
            for k in knowns:
                edges.setdefault(f"{comp}.{k}", set()).add(f"{comp}.{unknown}")
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(n: str) -> list[str]:
        state[n] = 1
        path.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                return [*path[path.index(m) :], m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        state[n] = 2
        path.pop()
        return []

    for n in sorted(edges):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return []


def osp_problems(osp_xml: str | Path) -> list[str]:
    """Non-finite initial values in an OspSystemStructure.xml."""
    root = ET.parse(osp_xml).getroot()
    return [f"{Path(osp_xml).name}: {el.tag} value={el.get('value')!r} is not finite" for el in root.iter()
            if el.tag.endswith("Real") and el.get("value") is not None and not _finite(el.get("value", ""))]  # fmt: skip
