"""Completing the ``modelDescription.xml`` that pythonfmu writes (:func:`complete_model_description`).

pythonfmu 0.7 writes the variables (names, causality, variability, start values with 16 digits) and an empty
``ModelStructure``. Every FMU of this project adds, from its variable table:

* ``UnitDefinitions`` (:func:`unit_definitions`) and a ``unit`` on each Real variable;
* ``min``/``max`` where the table gives a finite bound (FMI's bounds are inclusive; an infinite end is left
  out, which in FMI means unbounded), start values with 17 significant digits (:func:`fmi_double`: the exact
  double; every start value is finite: ``INF`` is valid XML but several masters, OMSimulator among them,
  reject it, so a table gives a finite value with a documented meaning instead);
* ``ModelStructure``: every output without direct feed-through (``dependencies=""``: an output changes only in
  ``fmi2DoStep``) and the ``InitialUnknowns`` (the outputs and the calculated parameters), each with its exact
  ``dependencies``: the indices of the inputs and parameters its value after initialisation depends on (an
  unknown without the attribute depends on every known in FMI 2.0, and masters then see an algebraic loop
  between a plant and a controller that does not exist);
* a ``DefaultExperiment`` and, if given, the FMU's description.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

__all__ = ["VariableMarkup", "complete_model_description", "fmi_double", "unit_definitions"]


def fmi_double(x: float) -> str:
    """A real for modelDescription.xml or an SSP file: 17 significant digits (the exact double, round trip).

    Raises
    ------
    ValueError
        ``x`` is infinite or NaN: no file we write carries one (an infinite bound is left out instead).

    Parameters
    ----------
    x : float
        A finite number.
    """
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"a value written to an FMI or SSP file must be finite, got {x!r}")
    return repr(x)


def unit_definitions(units: Mapping[str, Mapping[str, float] | None]) -> ET.Element:
    """A ``UnitDefinitions`` element: unit name -> SI base-unit exponents and ``factor`` (None: no BaseUnit).

    Parameters
    ----------
    units : mapping
        Unit name -> ``{base unit: exponent, "factor": f}``, or None for a unit without a BaseUnit.
    """
    el = ET.Element("UnitDefinitions")
    for name, base in units.items():
        u = ET.SubElement(el, "Unit", {"name": name})
        if base is not None:
            ET.SubElement(u, "BaseUnit", {k: repr(float(v)) if k == "factor" else str(int(v)) for k, v in base.items()})
    return el


@dataclass(frozen=True)
class VariableMarkup:
    """What the builder writes on one variable that pythonfmu leaves out."""

    type: str = "Real"
    """FMI type: "Real" or "Integer" (checked against what pythonfmu wrote)."""
    unit: str | None = None
    """Unit of a Real (None: no ``unit`` attribute; Integer variables carry none in FMI 2.0)."""
    min: float | None = None
    """Lower bound (None or infinite: not written)."""
    max: float | None = None
    """Upper bound (None or infinite: not written)."""
    start: float | None = None
    """The exact start value, written over pythonfmu's where the variable has one."""


def _number(kind: str, v: float) -> str:
    return fmi_double(v) if kind == "Real" else str(int(v))


def _child(parent: ET.Element, tag: str) -> ET.Element:
    el = parent.find(tag)
    if el is None:
        raise RuntimeError(f"modelDescription.xml has no {tag} element")
    return el


def _mark(name: str, sv: ET.Element, markup: VariableMarkup) -> None:
    el = sv.find(markup.type)
    if el is None:
        raise RuntimeError(f"modelDescription variable {name!r} is not of type {markup.type}")
    if markup.type == "Real" and markup.unit is not None:
        el.set("unit", markup.unit)
    if el.get("start") is not None:  # pythonfmu writes 16 digits: write the exact value
        if markup.start is None:
            raise RuntimeError(f"modelDescription variable {name!r} has a start value but the builder gives none")
        if not math.isfinite(markup.start):
            raise RuntimeError(f"modelDescription variable {name!r}: start value must be finite, got {markup.start!r}")
        el.set("start", _number(markup.type, markup.start))
    for attr, v in (("min", markup.min), ("max", markup.max)):
        if v is not None and math.isfinite(v):
            el.set(attr, _number(markup.type, v))


def complete_model_description(
    xml_bytes: bytes,
    *,
    variables: Mapping[str, VariableMarkup],
    units: Mapping[str, Mapping[str, float] | None],
    stop_time: float,
    step_size: float,
    dependencies: Mapping[str, Sequence[str]],
    description: str | None = None,
) -> bytes:
    """The completed ``modelDescription.xml`` (UTF-8, indented) of the one pythonfmu wrote.

    Parameters
    ----------
    xml_bytes : bytes
        ``modelDescription.xml`` as pythonfmu writes it.
    variables : mapping
        Variable name -> :class:`VariableMarkup`, for every variable of the FMU.
    units : mapping
        The ``UnitDefinitions`` (:func:`unit_definitions`).
    stop_time, step_size : float
        The ``DefaultExperiment`` (from t = 0), s; written unless pythonfmu wrote one.
    dependencies : mapping
        Every output and calculated parameter -> the names of the inputs and parameters its value after
        initialisation depends on (``()``: none); written as the ``dependencies`` of its ``InitialUnknowns``
        entry. A missing or unknown name is an error.
    description : str, optional
        The FMU's description (default: the slave class's, as pythonfmu wrote it).
    """
    root = ET.fromstring(xml_bytes)
    if description is not None:
        root.set("description", description)
    root.insert(list(root).index(_child(root, "CoSimulation")) + 1, unit_definitions(units))
    if root.find("DefaultExperiment") is None:
        attrs = {"startTime": fmi_double(0.0), "stopTime": fmi_double(stop_time), "stepSize": fmi_double(step_size)}
        root.insert(list(root).index(_child(root, "ModelVariables")), ET.Element("DefaultExperiment", attrs))
    outputs: list[int] = []
    initial: list[int] = []
    index: dict[str, int] = {}
    knowns: set[str] = set()
    for idx, sv in enumerate(_child(root, "ModelVariables").findall("ScalarVariable"), start=1):
        name = sv.get("name", "")
        index[name] = idx
        if sv.get("causality") in ("input", "parameter"):
            knowns.add(name)
        markup = variables.get(name)
        if markup is None:
            raise RuntimeError(f"modelDescription variable {name!r} is not in the variable table")
        _mark(name, sv, markup)
        causality = sv.get("causality")
        if causality == "output":
            outputs.append(idx)
            initial.append(idx)
        elif causality == "calculatedParameter":
            initial.append(idx)
    ms = _child(root, "ModelStructure")
    for child in list(ms):
        ms.remove(child)
    out_el = ET.SubElement(ms, "Outputs")
    for idx in outputs:
        ET.SubElement(out_el, "Unknown", {"index": str(idx), "dependencies": ""})
    init_el = ET.SubElement(ms, "InitialUnknowns")
    names = {idx: name for name, idx in index.items()}
    for idx in initial:
        deps = dependencies.get(names[idx])
        if deps is None:
            raise RuntimeError(f"modelDescription variable {names[idx]!r} has no initial dependencies")
        bad = [d for d in deps if d not in knowns]
        if bad:
            raise RuntimeError(f"initial dependencies of {names[idx]!r}: {bad} are not inputs or parameters")
        attrs = {"index": str(idx), "dependencies": " ".join(str(i) for i in sorted({index[d] for d in deps}))}
        ET.SubElement(init_el, "Unknown", attrs)
    return parseString(ET.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")
