"""The generated part of the native plant: ``plant_model.h`` / ``plant_model.c`` and both modelDescription.xml.

Everything comes from the one variable table (:func:`fmu_plant.variables.variable_table`) and the well the FMU is
built for: the number of layers, every variable's name, value reference, causality, variability, unit, range
(the :class:`fmu_plant.params.Bound` of the table, read here at generation time), the label its range messages
name, and its start value. The C core (``src/plant_core.c``) does the per-step arithmetic on them.

FMI 2.0 lists every variable as a scalar, with the names and value references of the pythonfmu plant. FMI 3.0
groups each per-layer quantity into one array variable (``beta`` with ``<Dimension start="N"/>``), whose value
reference is that of its first element in FMI 2.0; every scalar keeps its FMI 2.0 value reference, and the
independent variable ``time`` takes the next free one.
"""

from __future__ import annotations

import hashlib
import uuid
from dataclasses import dataclass
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from .._version import __version__
from ..fmi.model_description import fmi_double, unit_definitions
from ..params import _LAYER_LABELS, BETA0_MIN, MAX_LAYERS, PER_LAYER_FIELDS, WellParams
from ..variables import (
    MAX_STEP_MICRO_STEPS,
    VarSpec,
    initial_dependencies,
    input_start_values,
    offset_field,
    parameter_values,
    variable_table,
)

__all__ = [
    "C_KEYS",
    "MAX_LAYERS",
    "MODEL_IDENTIFIER",
    "Generated",
    "build_description",
    "generate",
    "model_description_fmi2",
    "model_description_fmi3",
]

#: The model identifier: the same as the pythonfmu plant's, so every command that takes ``--fmu`` accepts it.
MODEL_IDENTIFIER = "LayeredInjectionWell"

#: ``VarSpec.key`` -> the C core's ``enum wf_key``. A key the core does not know fails the build.
C_KEYS = {
    "beta": "WK_BETA",
    "beta0": "WK_BETA0",
    "q": "WK_OUT_q",
    "Q": "WK_OUT_Q",
    "P": "WK_OUT_P",
    "P0": "WK_OUT_P0",
    "H": "WK_OUT_H",
    "eta": "WK_OUT_eta",
    "C": "WK_OUT_C",
    "C0": "WK_OUT_C0",
    "p_layer": "WK_OUT_p_layer",
    "beta_act": "WK_OUT_beta_act",
    "k_MPa_per_m3h": "WK_k",
    "b_MPa": "WK_b",
    "nozzle_bore_m": "WK_d",
    "act_m_s2": "WK_m",
    "act_mu_s": "WK_mu",
    "act_eps": "WK_eps",
    "tau_c_s": "WK_tau_c",
    "discharge_coeff": "WK_Cm",
    "area_ratio_max": "WK_area_ratio_max",
    "rangeability": "WK_R",
    "rho_kg_m3": "WK_rho",
    "g_m_s2": "WK_g",
    "C0_max": "WK_C0_max",
    "pump_H0_m": "WK_H0",
    "pump_a_m_per_m3h2": "WK_pump_a",
    "pump_Q_bep_m3h": "WK_Q_bep",
    "pump_eta_max": "WK_eta_max",
    "p_supply_MPa": "WK_p_supply",
    "Pm_MPa": "WK_Pm",
    "wave_speed_m_s": "WK_v",
    "layer_spacing_m": "WK_h_d",
    "unit_tube_length_m": "WK_l_e",
    "beta_act0": "WK_BETA_ACT0",
    "micro_step": "WK_MICRO_STEP",
    "d_k_MPa_per_m3h": "WK_D_k",
    "d_b_MPa": "WK_D_b",
    "d_C0_max": "WK_D_C0_max",
    "d_pump_H0_m": "WK_D_H0",
    "d_pump_a_m_per_m3h2": "WK_D_pump_a",
    "d_pump_Q_bep_m3h": "WK_D_Q_bep",
    "d_pump_eta_max": "WK_D_eta_max",
    "d_p_supply_MPa": "WK_D_p_supply",
}

_KINDS = {"input": "WF_INPUT", "output": "WF_OUTPUT", "parameter": "WF_PARAMETER"}
_DESCRIPTION = (
    "Layered (zonal) water injection well, native C: steady hydraulics (Eq. 1-9) with delayed nozzle dynamics "
    "(Eq. 10-14); no Python needed"
)
_LOG_CATEGORIES = {
    "logStatusWarning": "Log messages with status Warning.",
    "logStatusDiscard": "Log messages with status Discard.",
    "logStatusError": "Log messages with status Error.",
    "logStatusFatal": "Log messages with status Fatal.",
    "logAll": "Every message.",
}


@dataclass(frozen=True)
class Generated:
    """The generated files of one native plant FMU (both FMI versions share the C files).

    Parameters
    ----------
    n_layers : int
        Number of layers of the well.
    guid : str
        The FMI 2.0 ``guid`` (FMI 3.0 ``instantiationToken``): a hash of the variable names, the start values
        and the package version.
    model_h : str
        Content of ``plant_model.h`` (the sizes, the model identifier, the guid, the variables' hash and the step
        limit).
    model_c : str
        Content of ``plant_model.c`` (each variable's key, range and start value by value reference, and the FMI 3.0
        array lengths).
    specs : tuple of VarSpec
        The FMU's variables, in value-reference order (:func:`fmu_plant.variables.variable_table`).
    start : dict
        Start value of every input and parameter, by FMI name, in the variable's unit.
    """

    n_layers: int
    guid: str
    model_h: str
    model_c: str
    specs: tuple[VarSpec, ...]
    start: dict[str, float]


def _c_string(s: str) -> str:
    out = s.replace("\\", "\\\\").replace('"', '\\"')
    if any(ord(ch) > 126 or ord(ch) < 32 for ch in out):
        out = "".join(ch if 32 <= ord(ch) <= 126 else "".join(f"\\{b:03o}" for b in ch.encode()) for ch in out)
    return f'"{out}"'


def _c_double(x: float) -> str:
    r = repr(float(x))
    return r if any(c in r for c in ".en") else r + ".0"


def _init_label(s: VarSpec) -> str:
    """What the range message of a parameter set before initialisation ends names (the pythonfmu plant's)."""
    if s.kind == "input" or s.key in ("beta_act0", "micro_step"):
        return _label(s)
    return f"{s.name}: {s.key}"


def _label(s: VarSpec) -> str:
    """What the range message of a settable variable names while stepping (the pythonfmu plant's messages)."""
    if offset_field(s.key) is not None:
        return f"{s.name}: offset"
    if s.kind == "input" or s.key == "beta_act0":
        return f"{s.name}: opening"
    if s.key == "micro_step":
        return f"{s.name}: internal step"
    if s.key in PER_LAYER_FIELDS and s.index is not None:
        return f"{s.name}: layer {s.index + 1}: {_LAYER_LABELS[s.key]}"
    return f"{s.name}: {'Pm_MPa (safety pressure)' if s.key == 'Pm_MPa' else s.key}"


def _start_values(params: WellParams, micro_step_s: float) -> dict[str, float]:
    start = parameter_values(params, params.beta_init, micro_step_s)
    start.update(input_start_values(params))
    return start


def generate(params: WellParams, micro_step_s: float) -> Generated:
    """The generated C of the FMU for the well ``params`` (its values are the start values).

    Parameters
    ----------
    params : WellParams
        The well (1 to ``MAX_LAYERS`` layers).
    micro_step_s : float
        Start value of the internal integration step ``micro_step``, s.

    Returns
    -------
    Generated
        The C files, the variables and their start values.

    Raises
    ------
    ValueError
        Too many layers, or a variable the C core does not know or without a range.
    """
    n = params.n_layers
    if not 1 <= n <= MAX_LAYERS:  # the C core's arrays (and fmu_plant.params.MAX_LAYERS)
        raise ValueError(f"n_layers must be in 1..{MAX_LAYERS} for the native plant, got {n}")
    specs = tuple(variable_table(n))
    start = _start_values(params, micro_step_s)
    unknown = sorted({s.key for s in specs} - set(C_KEYS))
    if unknown:
        raise ValueError(f"the native plant does not know the variable key(s) {unknown}; extend src/plant_core.c")
    rows = []
    for vr, s in enumerate(specs):
        b = s.bound
        if b is None and s.kind != "output":
            raise ValueError(f"{s.name}: every input and parameter needs a range")
        lo, hi = (b.lo, b.hi) if b is not None else (0.0, 0.0)
        rows.append(
            "    {"
            + ", ".join(
                [
                    _c_string(s.name),
                    _KINDS[s.kind],
                    C_KEYS[s.key],
                    str(-1 if s.index is None else s.index),
                    str(int(s.tunable)),
                    str(int(b is not None)),
                    _c_double(lo),
                    _c_double(hi),
                    str(int(bool(b and b.lo_open))),
                    str(int(bool(b and b.hi_open))),
                    _c_string(b.unit if b is not None else ""),
                    _c_string(_label(s)),
                    _c_string(_init_label(s)),
                    _c_double(start.get(s.name, 0.0)),
                ]
            )
            + f"}}, /* {vr} */"
        )
    names = "\n".join(s.name for s in specs).encode()
    var_hash = int.from_bytes(hashlib.sha256(names).digest()[:8], "little")
    content = hashlib.sha256(names + repr(sorted(start.items())).encode() + __version__.encode()).hexdigest()
    guid = "{" + str(uuid.UUID(content[:32])) + "}"
    lengths = _fmi3_lengths(specs)
    model_h = f"""/* Generated by fmu_plant.native.generate from fmu_plant/variables.py: do not edit. */
#ifndef WF_PLANT_MODEL_H
#define WF_PLANT_MODEL_H

#include "plant_core.h"

#define WF_N {n}
#define WF_NVARS {len(specs)}
#define WF_MODEL_IDENTIFIER "{MODEL_IDENTIFIER}"
#define WF_GUID "{guid}"
#define WF_VARS_HASH 0x{var_hash:016x}ull
#define WF_MAX_STEP_MICRO_STEPS {MAX_STEP_MICRO_STEPS}
/* the smallest ground-valve opening other than 0 (fmu_plant.params.BETA0_MIN) */
#define WF_BETA0_MIN {_c_double(BETA0_MIN)}
/* FMI 3.0: the value reference of the independent variable `time` */
#define WF_TIME_VR {len(specs)}

/* Every variable, by value reference. */
extern const wf_var WF_VARS[WF_NVARS];
/* FMI 3.0: the number of values of the variable with this value reference (N for an array, 1 for a scalar, 0
 * where FMI 3.0 has no variable: the later elements of an array). */
extern const int WF_FMI3_LEN[WF_NVARS];

#endif
"""
    model_c = (
        "/* Generated by fmu_plant.native.generate from fmu_plant/variables.py: do not edit. */\n"
        '#include "plant_model.h"\n\n'
        "const wf_var WF_VARS[WF_NVARS] = {\n" + "\n".join(rows) + "\n};\n\n"
        "const int WF_FMI3_LEN[WF_NVARS] = {" + ", ".join(map(str, lengths)) + "};\n"
    )
    return Generated(n, guid, model_h, model_c, specs, start)


def _fmi3_lengths(specs: tuple[VarSpec, ...]) -> list[int]:
    """Per value reference: N at the first element of a per-layer quantity, 0 at the others, 1 for scalars."""
    out = []
    for vr, s in enumerate(specs):
        if s.index is None:
            out.append(1)
            continue
        base = s.name.split("[")[0]
        first = vr - s.index
        if specs[first].index != 0 or specs[first].name != f"{base}[1]":
            raise ValueError(f"{s.name}: the elements of {base} are not consecutive value references")
        out.append(sum(1 for t in specs if t.key == s.key and t.kind == s.kind) if s.index == 0 else 0)
    return out


def _pretty(root: ET.Element) -> bytes:
    return parseString(ET.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")


def _units() -> ET.Element:
    from ..build import UNITS

    return unit_definitions(UNITS)


def _categories() -> ET.Element:
    el = ET.Element("LogCategories")
    for name, desc in _LOG_CATEGORIES.items():
        ET.SubElement(el, "Category", {"name": name, "description": desc})
    return el


def _variability(s: VarSpec) -> str:
    if s.kind == "parameter":
        return "tunable" if s.tunable else "fixed"
    return "continuous"


def model_description_fmi2(g: Generated, sources: list[str]) -> bytes:
    """FMI 2.0 modelDescription.xml: the pythonfmu plant's variables, value references, units and ranges.

    Parameters
    ----------
    g : Generated
        The generated FMU (:func:`generate`).
    sources : list of str
        The C files listed under ``SourceFiles`` (names inside the FMU's ``sources/``).

    Returns
    -------
    bytes
        The XML document, UTF-8.
    """
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": MODEL_IDENTIFIER,
            "guid": g.guid,
            "description": _DESCRIPTION,
            "author": "waterflood-cosim",
            "version": __version__,
            "license": "MIT",
            "generationTool": f"waterflood-cosim {__version__} (fmu_plant.native)",
            "variableNamingConvention": "structured",
            "numberOfEventIndicators": "0",
        },
    )
    cs = ET.SubElement(
        root,
        "CoSimulation",
        {
            "modelIdentifier": MODEL_IDENTIFIER,
            "canHandleVariableCommunicationStepSize": "true",
            "canGetAndSetFMUstate": "true",
            "canSerializeFMUstate": "true",
        },
    )
    files = ET.SubElement(cs, "SourceFiles")
    for name in sources:
        ET.SubElement(files, "File", {"name": name})
    root.append(_units())
    root.append(_categories())
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stopTime": "1200.0", "stepSize": "1.0"})
    mv = ET.SubElement(root, "ModelVariables")
    outputs = []
    for idx, s in enumerate(g.specs, start=1):
        attrs = {
            "name": s.name,
            "valueReference": str(idx - 1),
            "description": s.description,
            "causality": s.kind,
            "variability": _variability(s),
        }
        if s.kind == "output":
            attrs["initial"] = "calculated"
            outputs.append(idx)
        elif s.kind == "parameter":
            attrs["initial"] = "exact"
        sv = ET.SubElement(mv, "ScalarVariable", attrs)
        real = {"unit": s.unit}
        if s.kind != "output":
            real = {"start": fmi_double(g.start[s.name]), **real}
        if s.bound is not None:
            real.update(min=fmi_double(s.bound.lo), max=fmi_double(s.bound.hi))
        ET.SubElement(sv, "Real", real)
    ms = ET.SubElement(root, "ModelStructure")
    out_el = ET.SubElement(ms, "Outputs")
    for idx in outputs:
        ET.SubElement(out_el, "Unknown", {"index": str(idx), "dependencies": ""})
    init = ET.SubElement(ms, "InitialUnknowns")
    index = {s.name: idx for idx, s in enumerate(g.specs, start=1)}
    deps = initial_dependencies(g.n_layers)
    for idx in outputs:
        listed = " ".join(str(i) for i in sorted({index[d] for d in deps[g.specs[idx - 1].name]}))
        ET.SubElement(init, "Unknown", {"index": str(idx), "dependencies": listed})
    return _pretty(root)


def _generic_description(s: VarSpec) -> str:
    if s.index is None:
        return s.description
    return s.description.replace(f", layer {s.index + 1}", "").replace(f" layer {s.index + 1}", " each layer")


def model_description_fmi3(g: Generated) -> bytes:
    """FMI 3.0 modelDescription.xml: per-layer quantities as arrays, value references as in FMI 2.0.

    Parameters
    ----------
    g : Generated
        The generated FMU (:func:`generate`).

    Returns
    -------
    bytes
        The XML document, UTF-8.
    """
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "3.0",
            "modelName": MODEL_IDENTIFIER,
            "instantiationToken": g.guid,
            "description": _DESCRIPTION,
            "author": "waterflood-cosim",
            "version": __version__,
            "license": "MIT",
            "generationTool": f"waterflood-cosim {__version__} (fmu_plant.native)",
            "variableNamingConvention": "structured",
        },
    )
    ET.SubElement(
        root,
        "CoSimulation",
        {
            "modelIdentifier": MODEL_IDENTIFIER,
            "canHandleVariableCommunicationStepSize": "true",
            "canGetAndSetFMUState": "true",
            "canSerializeFMUState": "true",
            "hasEventMode": "false",
        },
    )
    root.append(_units())
    root.append(_categories())
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stopTime": "1200.0", "stepSize": "1.0"})
    mv = ET.SubElement(root, "ModelVariables")
    time_vr = len(g.specs)
    ET.SubElement(
        mv,
        "Float64",
        {
            "name": "time",
            "valueReference": str(time_vr),
            "description": "simulation time",
            "causality": "independent",
            "variability": "continuous",
            "unit": "s",
        },
    )
    lengths = _fmi3_lengths(g.specs)
    outputs = []
    for vr, s in enumerate(g.specs):
        if lengths[vr] == 0:
            continue
        array = s.index is not None
        members = [t for t in g.specs if t.key == s.key and t.kind == s.kind] if array else [s]
        attrs = {
            "name": s.name.split("[")[0] if array else s.name,
            "valueReference": str(vr),
            "description": _generic_description(s) if array else s.description,
            "causality": s.kind,
            "variability": _variability(s),
        }
        if s.kind == "output":
            attrs["initial"] = "calculated"
            outputs.append(vr)
        elif s.kind == "parameter":
            attrs["initial"] = "exact"
        if s.kind != "output":
            attrs["start"] = " ".join(fmi_double(g.start[t.name]) for t in members)
        attrs["unit"] = s.unit
        if s.bound is not None:
            attrs.update(min=fmi_double(s.bound.lo), max=fmi_double(s.bound.hi))
        el = ET.SubElement(mv, "Float64", attrs)
        if array:
            ET.SubElement(el, "Dimension", {"start": str(len(members))})
    ms = ET.SubElement(root, "ModelStructure")
    for vr in outputs:
        ET.SubElement(ms, "Output", {"valueReference": str(vr), "dependencies": ""})
    head = {}  # every variable's name -> the value reference of its FMI 3.0 variable (an array's first member)
    for vr, s in enumerate(g.specs):
        if lengths[vr] != 0:
            for t in [t for t in g.specs if t.key == s.key and t.kind == s.kind] if s.index is not None else [s]:
                head[t.name] = vr
    deps = initial_dependencies(g.n_layers)
    for vr in outputs:
        members = [t for t in g.specs if t.key == g.specs[vr].key and t.kind == "output"]
        listed = sorted({head[d] for t in members for d in deps[t.name]})
        ET.SubElement(ms, "InitialUnknown", {"valueReference": str(vr), "dependencies": " ".join(map(str, listed))})
    return _pretty(root)


def build_description(sources: list[str]) -> bytes:
    """``sources/buildDescription.xml`` of the FMI 3.0 FMU: the C99 files that make the binary (with libm).

    Parameters
    ----------
    sources : list of str
        The C files (names inside the FMU's ``sources/``).

    Returns
    -------
    bytes
        The XML document, UTF-8.
    """
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    bc = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": MODEL_IDENTIFIER})
    fs = ET.SubElement(bc, "SourceFileSet", {"language": "C99"})
    for name in sources:
        ET.SubElement(fs, "SourceFile", {"name": name})
    ET.SubElement(bc, "Library", {"name": "m", "description": "the C maths library (not needed on Windows)"})
    return _pretty(root)
