"""The generated part of a native controller FMU: ``ctrl_model.h`` / ``ctrl_model.c`` and modelDescription.xml.

Python designs, C runs. The variables are those of the pythonfmu controller FMUs (the one table,
:func:`controllers.fmu_variables.variable_table`: names, value references, units, ranges, start values); the
design is made here by the same Python code the in-process controller runs (:func:`controllers.factory.
build_controller` on the FMU's own parameter values) and emitted as C constants:

* PID: nothing is designed in advance; the C runtime computes the coefficients of :class:`controllers.pid.PID`
  from the ``pid.*`` parameters when initialisation ends, so every PID parameter can be set before then;
* MPC: the step-response model cut to the model horizon (``a_N`` of Eq. 19), the dynamic matrix A (Eq. 16a), the
  gain ``K = (A^T Q A + R)^-1 A^T Q`` of Eq. 16b, ``A^T Q``, the QP's Hessian and constraint rows (the moves, the
  cumulative openings of the later moves, the soft limits and their slacks) and the bounds. These depend on
  every ``mpc.*`` parameter, so the ``mpc.*`` parameters are **fixed at build time** in a native FMU: a value
  other than the built one is refused (naming the parameter), and the description says so. ``u_start[i]`` and
  ``sample_tolerance`` stay free.
"""

from __future__ import annotations

import hashlib
import re
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

import numpy as np

from fmu_plant._version import __version__
from fmu_plant.fmi.model_description import fmi_double, unit_definitions

from ..factory import build_controller
from ..fmu_variables import (
    MODEL_IDENTIFIERS,
    PARTS,
    VarSpec,
    config_from_values,
    initial_dependencies,
    variable_table,
)
from ..model import MatrixModel
from ..mpc import MPC

__all__ = [
    "NATIVE_KINDS",
    "Generated",
    "build_description",
    "generate",
    "model_description_fmi2",
    "model_description_fmi3",
]

#: the controller kinds with a native runtime (the cascade and the fusion with every structure and decoupler)
NATIVE_KINDS = ("pid", "mpc", "cascade", "fusion")
_QP_INF = 1e30

_LOG_CATEGORIES = {
    "logStatusWarning": "Log messages with status Warning.",
    "logStatusDiscard": "Log messages with status Discard.",
    "logStatusError": "Log messages with status Error.",
    "logStatusFatal": "Log messages with status Fatal.",
    "logAll": "Every message.",
}
_CAUSALITY = {
    "input": "WC_INPUT",
    "output": "WC_OUTPUT",
    "parameter": "WC_PARAMETER",
    "calculatedParameter": "WC_CALCULATED",
}
#: the C runtime's names of the first value reference of each variable group it reads or writes
_GROUPS = {
    "y": "VR_Y",
    "r": "VR_R",
    "u": "VR_U",
    "samples": "VR_SAMPLES",
    "u_start": "VR_U_START",
    "sample_tolerance": "VR_SAMPLE_TOL",
    "te": "VR_TE",
    "pid.kp_pct": "VR_PID_KP",
    "pid.ti_s": "VR_PID_TI",
    "pid.td_s": "VR_PID_TD",
    "pid.derivative_filter": "VR_PID_NF",
    "pid.setpoint_weight": "VR_PID_B",
    "pid.anti_windup": "VR_PID_AW",
    "pid.tracking_time_s": "VR_PID_TT",
    "pid.u_min": "VR_PID_UMIN",
    "pid.u_max": "VR_PID_UMAX",
    "pid.p": "VR_O_PID_P",
    "pid.i": "VR_O_PID_I",
    "pid.d": "VR_O_PID_D",
    "pid.v": "VR_O_PID_V",
    "pid.sat": "VR_O_PID_SAT",
    "u_m": "VR_O_UM",
    "r_c": "VR_O_RC",
    "u_c": "VR_O_UC",
    "mpc.u_m": "VR_O_MPC_UM",
    "mpc.err": "VR_O_MPC_ERR",
    "mpc.y_next": "VR_O_MPC_YNEXT",
    "mpc.y_end": "VR_O_MPC_YEND",
    "mpc.du_cf": "VR_O_MPC_DUCF",
    "mpc.qp_status": "VR_O_MPC_STATUS",
    "mpc.qp_iter": "VR_O_MPC_ITER",
    "mpc.qp_fallback": "VR_O_MPC_FALLBACK",
    "mpc.qp_active": "VR_O_MPC_ACTIVE",
}


@dataclass(frozen=True)
class Generated:
    """The generated files of one native controller FMU.

    Parameters
    ----------
    kind : str
        Controller kind: "pid", "mpc", "cascade" or "fusion".
    n_loops : int
        Number of control loops (layers of the design model).
    te : float
        Control sample time of the design model, s.
    guid : str
        The FMI 2.0 ``guid`` (FMI 3.0 ``instantiationToken``): a hash of the variables, the start values, the
        emitted design, the package version and the variant.
    model_h : str
        Content of ``ctrl_model.h`` (kind, sizes, sample time, the variables' hash).
    model_c : str
        Content of ``ctrl_model.c`` (the variable table and the design's arrays).
    specs : tuple of VarSpec
        The FMU's variables in value-reference order (:func:`controllers.fmu_variables.variable_table`).
    start : dict
        Start value of every input and parameter, by FMI name (flows in m3/h, openings as fractions).
    """

    kind: str
    n_loops: int
    te: float
    guid: str
    model_h: str
    model_c: str
    specs: tuple[VarSpec, ...]
    start: dict[str, float | int]
    fixed: frozenset[str]
    """The parameters fixed at build time (their value is part of the emitted design)."""


def _c_string(s: str) -> str:
    out = s.replace("\\", "\\\\").replace('"', '\\"')
    out = "".join(ch if 32 <= ord(ch) <= 126 else "".join(f"\\{b:03o}" for b in ch.encode()) for ch in out)
    return '"' + out + '"'


def _c_double(x: float) -> str:
    x = float(x)
    if x == np.inf:
        return "INFINITY"
    if x == -np.inf:
        return "(-INFINITY)"
    r = repr(x)
    return r if any(c in r for c in ".en") else r + ".0"


def _array(ctype: str, name: str, values: Any) -> str:
    flat = np.asarray(values).reshape(-1).tolist() or [0]  # C99 has no empty arrays
    fmt = _c_double if ctype == "double" else (lambda v: str(int(v)))
    body = ",\n".join(", ".join(fmt(v) for v in flat[k : k + 6]) for k in range(0, len(flat), 6))
    return f"const {ctype} {name}[{len(flat)}] = {{\n{body}\n}};\n"


def _group(name: str) -> str:
    return re.sub(r"\[\d+\]$", "", name)


def _mpc_of(ctrl: Any) -> MPC | None:
    return ctrl if isinstance(ctrl, MPC) else None


def _mpc_design(mpc: MPC) -> tuple[list[str], list[str]]:
    """The MPC's design as C: (defines, arrays)."""
    n, P, M, Nm = mpc.n_loops, mpc.P, mpc.M, mpc.Nm
    closed = mpc.settings.solver == "closed-form"
    defines = [f"#define WC_P {P}", f"#define WC_M {M}", f"#define WC_NM {Nm}", f"#define WC_NU {n * M}"]
    arrays = [
        _array("double", "wc_K", mpc._K),
        _array("double", "wc_AtQ", mpc._AtQ),
        _array("double", "wc_A", mpc.A),
        # a_N (Eq. 19) by columns: wc_aN_cols[(i * n + j) * Nm + m] = a_N[i * Nm + m, j], so that the prediction
        # update runs over the horizon with unit stride
        _array("double", "wc_aN_cols", np.asarray(mpc._aN).reshape(n, Nm, n).transpose(0, 2, 1)),
        _array("double", "wc_mpc_umin", mpc.u_min),
        _array("double", "wc_mpc_umax", mpc.u_max),
        _array("double", "wc_h", mpc.h),
        _array("double", "wc_du_rep", np.repeat(mpc.du_max, M)),
        _array("double", "wc_ymin", mpc.y_min if mpc.y_min is not None else np.zeros(n)),
        _array("double", "wc_ymax", mpc.y_max if mpc.y_max is not None else np.zeros(n)),
    ]
    s = mpc.settings
    qmin = s.total_flow_min if s.total_flow_min is not None else 0.0
    qmax = s.total_flow_max if s.total_flow_max is not None else 0.0
    defines += [f"#define WC_QMIN {_c_double(qmin)}", f"#define WC_QMAX {_c_double(qmax)}"]
    defines.append(f"#define WC_MPC_CLOSED {int(closed)}")
    defines.append(f"#define WC_MAX_ITER {int(s.max_iter)}")
    if closed:
        defines += [
            "#define WC_NX 1",
            "#define WC_NCON 1",
            "#define WC_NSLACK 0",
            "#define WC_NLATER 0",
            "#define WC_NSOFT 0",
        ]
        arrays += [
            _array("double", "wc_H", [0.0]),
            _array("double", "wc_Ag", [0.0]),
            _array("double", "wc_Acon_du", [0.0]),
            _array("int", "wc_later_loops", [0]),
            _array("int", "wc_soft_kind", [0]),
            _array("int", "wc_soft_index", [0]),
        ]
        return defines, arrays
    nu, nx, ncon, ns = mpc._nu, mpc._nx, mpc._n_con, mpc._n_slack
    later = np.asarray(mpc._later_rows)
    kinds, index = [], []
    code = {"y_min": 0, "y_max": 1, "Q_min": 2, "Q_max": 3}
    for name, k, _sign in mpc._soft_blocks:
        keep = np.nonzero(mpc._keep[name])[0]
        if keep.size != k:  # pragma: no cover - the MPC's own invariant
            raise RuntimeError(f"internal: soft block {name} has {k} rows but keeps {keep.size}")
        kinds += [code[name]] * k
        index += keep.tolist()
    Acon = mpc._Acon.toarray()
    n_soft = len(kinds)
    if nu + later.size + n_soft + ns != ncon:  # pragma: no cover - the MPC's own invariant
        raise RuntimeError("internal: the MPC's constraint rows are not moves, later moves, soft rows and slacks")
    Hq = np.zeros((nx, nx))
    Hq[:nu, :nu] = 2.0 * mpc._Hess
    Hq[nu:, nu:] = 2.0 * s.soft_weight * np.eye(ns)
    general = Acon[nu : ncon - ns]
    defines += [
        f"#define WC_NX {nx}",
        f"#define WC_NCON {ncon}",
        f"#define WC_NSLACK {ns}",
        f"#define WC_NLATER {later.size}",
        f"#define WC_NSOFT {n_soft}",
    ]
    arrays += [
        _array("double", "wc_H", Hq),
        _array("double", "wc_Ag", general),
        _array("double", "wc_Acon_du", mpc._Acon_du),
        _array("int", "wc_later_loops", later // M),
        _array("int", "wc_soft_kind", kinds),
        _array("int", "wc_soft_index", index),
    ]
    return defines, arrays


#: the composite structures with a native runtime, by their code in the generated C (``WC_STRUCTURE``)
STRUCTURE_CODES = {"paper": 0, "literal": 1, "planned_output": 2, "blend": 3}
#: the decouplers, by their code in the generated C (``WC_DECOUPLER``)
DECOUPLER_CODES = {"none": 0, "static": 1, "state_feedback": 2}


def _composite_design(kind: str, ctrl: Any) -> tuple[list[str], list[str]]:
    """The cascade's and the fusion's parts besides the MPC, for every structure (controllers.cascade,
    controllers.fusion): the structure's code, the operating point, the set-point map S and its inverse (the
    paper structures), the decoupler (static: D and its inverse; state feedback, Eq. 20: also its model
    ``x[k+1] = A x + B (u - u_bar)``, the gain K and the steady state X of ``reset``), the weights w, the literal
    fusion's ``S^-1 diag(w)``, the planned-output cascade's inner reference index and the opening limits."""
    from ..cascade import PaperCascade, PlannedOutputCascade
    from ..decoupler import StateFeedbackDecoupler, StaticDecoupler
    from ..fusion import BlendFusion, LiteralFusion

    n = ctrl.n_loops
    eye, zeros = np.eye(n), np.zeros(n)
    if isinstance(ctrl, LiteralFusion):
        structure = "literal"
    elif isinstance(ctrl, PaperCascade):
        structure = "paper"
    elif isinstance(ctrl, BlendFusion):
        structure = "blend"
    elif isinstance(ctrl, PlannedOutputCascade):
        structure = "planned_output"
    else:  # pragma: no cover - every structure of controllers.registry is listed above
        raise ValueError(f"a native {kind} FMU has no runtime for the controller {type(ctrl).__name__}")
    dec = ctrl.decoupler
    if dec is None:
        dcode = "none"
    elif isinstance(dec, StateFeedbackDecoupler):
        dcode = "state_feedback"
    elif isinstance(dec, StaticDecoupler):
        dcode = "static"
    else:  # pragma: no cover - controllers.decoupler.DECOUPLERS
        raise ValueError(f"a native {kind} FMU has no runtime for the decoupler {type(dec).__name__}")
    paper = structure in ("paper", "literal")
    u_bar = ctrl.model.beta_bar if paper else (dec.u_bar if dec is not None else zeros)
    w = np.asarray(getattr(ctrl, "w", np.ones(n)), dtype=float)
    sf = dec if isinstance(dec, StateFeedbackDecoupler) else None
    nxd = 1 if sf is None else sf.A.shape[0]
    arrays = [
        _array("double", "wc_q_bar", ctrl.model.q_bar if paper else zeros),
        _array("double", "wc_beta_bar", u_bar),
        _array("double", "wc_S", ctrl.S if paper else eye),
        _array("double", "wc_S_inv", ctrl._S_inv if paper else eye),
        _array("double", "wc_S_inv_w", ctrl._S_inv_w if structure == "literal" else np.zeros((n, n))),
        _array("double", "wc_D", eye if dec is None else dec.D),
        _array("double", "wc_D_inv", eye if dec is None else dec._D_inv),
        _array("double", "wc_w", w),
        _array("double", "wc_umin", ctrl.u_min),
        _array("double", "wc_umax", ctrl.u_max),
        _array("double", "wc_sf_A", np.zeros(1) if sf is None else sf.A),
        _array("double", "wc_sf_B", np.zeros(1) if sf is None else sf.B),
        _array("double", "wc_sf_K", np.zeros(1) if sf is None else sf.K),
        _array("double", "wc_sf_X", np.zeros(1) if sf is None else sf._X),
    ]
    defines = [
        f"#define WC_STRUCTURE {STRUCTURE_CODES[structure]}",
        f"#define WC_DECOUPLER {DECOUPLER_CODES[dcode]}",
        f"#define WC_NXD {nxd}",
        f"#define WC_REF_INDEX {int(getattr(ctrl, '_ref_index', 0))}",
    ]
    return defines, arrays


def generate(kind: str, model: MatrixModel, start: Mapping[str, float | int], scheduled: bool = False) -> Generated:
    """The generated C of the ``kind`` FMU for the design model ``model`` with the parameter start values
    ``start`` (every input and parameter by FMI name); ``scheduled``: the FMI 3.0 Scheduled Execution variant.

    Parameters
    ----------
    kind : str
        Controller kind: "pid", "mpc", "cascade" or "fusion".
    model : MatrixModel
        The design model; its design (dynamic matrix, QP, decoupler) is emitted into the C.
    start : Mapping
        Start value of every input and parameter, by FMI name (:func:`controllers.native.build.native_start_values`).
    scheduled : bool, optional
        True: the FMI 3.0 Scheduled Execution (clocked) variant.

    Returns
    -------
    Generated
        The C files, the variables and their start values.

    Raises
    ------
    ValueError
        An unknown ``kind`` or a start value missing.
    """
    if kind not in NATIVE_KINDS:
        raise ValueError(f"a native controller FMU is one of {list(NATIVE_KINDS)}, got {kind!r}")
    n = model.n_layers
    specs = tuple(variable_table(kind, n))
    missing = [s.name for s in specs if s.kind in ("input", "parameter") and s.name not in start]
    if missing:
        raise ValueError(f"start values missing for {missing}")
    ctrl = build_controller(kind, model, config_from_values(kind, start, n))
    composite = kind in ("cascade", "fusion")
    fixed = frozenset(
        s.name
        for s in specs
        if s.kind == "parameter" and s.setting is not None and (composite or s.setting.part == "mpc")
    )
    rows = []
    for vr, s in enumerate(specs):
        rng = s.range
        st = float(start.get(s.name, 0.0)) if s.kind in ("input", "parameter") else 0.0
        rows.append(
            "    {"
            + ", ".join(
                [
                    _c_string(s.name),
                    _CAUSALITY[s.kind],
                    "WC_INTEGER" if s.type == "Integer" else "WC_REAL",
                    str(int(rng is not None)),
                    _c_double(rng.lo if rng else 0.0),
                    _c_double(rng.hi if rng else 0.0),
                    str(int(bool(rng and rng.lo_open))),
                    str(int(bool(rng and rng.hi_open))),
                    _c_string(s.unit),
                    _c_double(st),
                    str(int(s.name in fixed)),
                ]
            )
            + f"}}, /* {vr} */"
        )
    first: dict[str, int] = {}
    for vr, s in enumerate(specs):
        first.setdefault(_group(s.name), vr)
    defines = [f"#define {c} {first[g]}" for g, c in _GROUPS.items() if g in first]
    mpc = _mpc_of(ctrl) if not composite else _mpc_of(getattr(ctrl, "mpc", None))
    arrays: list[str] = []
    if mpc is not None:
        d, arrays = _mpc_design(mpc)
        defines += d
    defines.append(f"#define WC_COMPOSITE {int(composite)}")
    if composite:
        d, a = _composite_design(kind, ctrl)
        defines += d
        arrays += a
    names = "\n".join(f"{s.name}:{s.type}" for s in specs).encode()
    var_hash = int.from_bytes(hashlib.sha256(names).digest()[:8], "little")
    content = hashlib.sha256(
        names
        + repr(sorted(start.items())).encode()
        + "".join(arrays).encode()
        + __version__.encode()
        + (b"scheduled" if scheduled else b"")
    ).hexdigest()
    guid = "{" + str(uuid.UUID(content[:32])) + "}"
    parts = PARTS[kind]
    ident = MODEL_IDENTIFIERS[kind]
    model_h = f"""/* Generated by controllers.native.generate from controllers/fmu_variables.py: do not edit. */
#ifndef WC_CTRL_MODEL_H
#define WC_CTRL_MODEL_H

#include <math.h>

#include "ctrl_core.h"

#define WC_KIND "{kind}"
#define WC_MODEL_IDENTIFIER "{ident}"
#define WC_GUID "{guid}"
#define WC_N {n}
#define WC_NVARS {len(specs)}
#define WC_TE {_c_double(model.te)}
#define WC_VARS_HASH 0x{var_hash:016x}ull
#define WC_HAS_PID {int("pid" in parts)}
#define WC_HAS_MPC {int("mpc" in parts)}
#define WC_SCHEDULED {int(scheduled)}
{chr(10).join(defines)}

extern const wc_var wc_vars[WC_NVARS];
{chr(10).join(f"extern {a.split('[')[0].strip()}[];" for a in arrays)}

#endif
"""
    model_c = (
        f"/* Generated by controllers.native.generate: the design of the {kind} controller. Do not edit. */\n"
        '#include "ctrl_model.h"\n\n'
        "const wc_var wc_vars[WC_NVARS] = {\n" + "\n".join(rows) + "\n};\n\n" + "\n".join(arrays)
    )
    return Generated(kind, n, float(model.te), guid, model_h, model_c, specs, dict(start), fixed)


def _pretty(root: ET.Element) -> bytes:
    return parseString(ET.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")


def _variability(s: VarSpec) -> str:
    if s.kind == "input":
        return "continuous" if s.type == "Real" else "discrete"
    if s.kind == "output":
        return "discrete"
    return "fixed"


def model_description_fmi2(g: Generated, sources: Sequence[str], description: str, stop_time: float) -> bytes:
    """FMI 2.0 modelDescription.xml: the pythonfmu controller FMU's variables, value references, units, ranges.

    Parameters
    ----------
    g : Generated
        The generated FMU (:func:`generate`).
    sources : Sequence of str
        The C files listed under ``SourceFiles`` (names inside the FMU's ``sources/``).
    description : str
        The model's description attribute.
    stop_time : float
        Stop time of the DefaultExperiment, s.

    Returns
    -------
    bytes
        The XML document, UTF-8.
    """
    from ..fmu_build import UNITS

    ident = MODEL_IDENTIFIERS[g.kind]
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": ident,
            "guid": g.guid,
            "description": description,
            "author": "waterflood-cosim",
            "version": __version__,
            "license": "MIT",
            "generationTool": f"waterflood-cosim {__version__} (controllers.native)",
            "variableNamingConvention": "structured",
            "numberOfEventIndicators": "0",
        },
    )
    cs = ET.SubElement(
        root,
        "CoSimulation",
        {
            "modelIdentifier": ident,
            "canHandleVariableCommunicationStepSize": "true",
            "canGetAndSetFMUstate": "true",
            "canSerializeFMUstate": "true",
        },
    )
    files = ET.SubElement(cs, "SourceFiles")
    for name in sources:
        ET.SubElement(files, "File", {"name": name})
    root.append(unit_definitions({u: UNITS[u] for u in sorted({s.unit for s in g.specs if s.unit})}))
    cats = ET.SubElement(root, "LogCategories")
    for name, desc in _LOG_CATEGORIES.items():
        ET.SubElement(cats, "Category", {"name": name, "description": desc})
    ET.SubElement(
        root,
        "DefaultExperiment",
        {"startTime": "0.0", "stopTime": fmi_double(stop_time), "stepSize": fmi_double(g.te)},
    )
    mv = ET.SubElement(root, "ModelVariables")
    outputs, calculated = [], []
    for idx, s in enumerate(g.specs, start=1):
        desc = s.description + (" (fixed at build time of this native FMU)" if s.name in g.fixed else "")
        attrs = {
            "name": s.name,
            "valueReference": str(idx - 1),
            "description": desc,
            "causality": s.kind,
            "variability": _variability(s),
        }
        if s.kind == "output":
            attrs["initial"] = "calculated"
            outputs.append(idx)
        elif s.kind == "calculatedParameter":
            attrs["initial"] = "calculated"
            calculated.append(idx)
        elif s.kind == "parameter":
            attrs["initial"] = "exact"
        sv = ET.SubElement(mv, "ScalarVariable", attrs)
        el: dict[str, str] = {}
        if s.kind in ("input", "parameter"):
            v = g.start[s.name]
            el["start"] = str(int(v)) if s.type == "Integer" else fmi_double(float(v))
        if s.type == "Real" and s.unit:
            el["unit"] = s.unit
        if s.range is not None:
            for key, bound in (("min", s.range.lo), ("max", s.range.hi)):
                if np.isfinite(bound):
                    el[key] = str(int(bound)) if s.type == "Integer" else fmi_double(bound)
        ET.SubElement(sv, s.type, el)
    ms = ET.SubElement(root, "ModelStructure")
    out_el = ET.SubElement(ms, "Outputs")
    for idx in outputs:
        ET.SubElement(out_el, "Unknown", {"index": str(idx), "dependencies": ""})
    init = ET.SubElement(ms, "InitialUnknowns")
    index = {s.name: idx for idx, s in enumerate(g.specs, start=1)}
    deps = initial_dependencies(g.kind, g.n_loops)  # the same table as the pythonfmu controller FMUs
    for idx in sorted(outputs + calculated):
        listed = " ".join(str(i) for i in sorted({index[d] for d in deps[g.specs[idx - 1].name]}))
        ET.SubElement(init, "Unknown", {"index": str(idx), "dependencies": listed})
    return _pretty(root)


def _fmi3_variability(s: VarSpec, scheduled: bool) -> str:
    if s.kind == "input":
        return "discrete" if scheduled else "continuous"
    return _variability(s)


def model_description_fmi3(g: Generated, description: str, stop_time: float, scheduled: bool) -> bytes:
    """FMI 3.0 modelDescription.xml: every variable a scalar with its FMI 2.0 name and value reference (flat naming),
    the independent variable ``time`` next; ``scheduled``: Scheduled Execution with the input clock ``sample``
    (interval te) that activates the control law, the inputs and outputs clocked by it.

    Parameters
    ----------
    g : Generated
        The generated FMU (:func:`generate`).
    description : str
        The model's description attribute.
    stop_time : float
        Stop time of the DefaultExperiment, s.
    scheduled : bool
        True: the Scheduled Execution interface; False: Co-Simulation.

    Returns
    -------
    bytes
        The XML document, UTF-8.
    """
    from ..fmu_build import UNITS

    ident = MODEL_IDENTIFIERS[g.kind]
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "3.0",
            "modelName": ident,
            "instantiationToken": g.guid,
            "description": description,
            "author": "waterflood-cosim",
            "version": __version__,
            "license": "MIT",
            "generationTool": f"waterflood-cosim {__version__} (controllers.native)",
            "variableNamingConvention": "flat",
        },
    )
    state = {"canGetAndSetFMUState": "true", "canSerializeFMUState": "true"}
    if scheduled:
        ET.SubElement(root, "ScheduledExecution", {"modelIdentifier": ident, **state})
    else:
        cs = {
            "modelIdentifier": ident,
            "canHandleVariableCommunicationStepSize": "true",
            **state,
            "hasEventMode": "false",
        }
        ET.SubElement(root, "CoSimulation", cs)
    root.append(unit_definitions({u: UNITS[u] for u in sorted({s.unit for s in g.specs if s.unit})}))
    cats = ET.SubElement(root, "LogCategories")
    for name, desc in _LOG_CATEGORIES.items():
        ET.SubElement(cats, "Category", {"name": name, "description": desc})
    ET.SubElement(
        root, "DefaultExperiment", {"startTime": "0.0", "stopTime": fmi_double(stop_time), "stepSize": fmi_double(g.te)}
    )
    mv = ET.SubElement(root, "ModelVariables")
    n_vars = len(g.specs)
    clock_vr = str(n_vars + 1)
    outputs, initial = [], []
    for vr, s in enumerate(g.specs):
        desc = s.description + (" (fixed at build time of this native FMU)" if s.name in g.fixed else "")
        attrs = {
            "name": s.name,
            "valueReference": str(vr),
            "description": desc,
            "causality": s.kind,
            "variability": _fmi3_variability(s, scheduled),
        }
        if s.kind in ("output", "calculatedParameter"):
            attrs["initial"] = "calculated"
            if not (scheduled and s.kind == "output"):  # a clocked output is no initial unknown
                initial.append(vr)
            if s.kind == "output":
                outputs.append(vr)
        elif s.kind == "parameter":
            attrs["initial"] = "exact"
        if scheduled and s.kind in ("input", "output"):
            attrs["clocks"] = clock_vr
        if s.kind in ("input", "parameter"):
            v = g.start[s.name]
            attrs["start"] = str(int(v)) if s.type == "Integer" else fmi_double(float(v))
        if s.type == "Real" and s.unit:
            attrs["unit"] = s.unit
        if s.range is not None:
            for key, bound in (("min", s.range.lo), ("max", s.range.hi)):
                if np.isfinite(bound):
                    attrs[key] = str(int(bound)) if s.type == "Integer" else fmi_double(bound)
        ET.SubElement(mv, "Int32" if s.type == "Integer" else "Float64", attrs)
    ET.SubElement(
        mv,
        "Float64",
        {"name": "time", "valueReference": str(n_vars), "causality": "independent", "variability": "continuous",
         "description": "simulation time"},
    )  # fmt: skip
    if scheduled:
        ET.SubElement(
            mv,
            "Clock",
            {"name": "sample", "valueReference": clock_vr, "causality": "input", "variability": "discrete",
             "intervalVariability": "constant", "intervalDecimal": fmi_double(g.te),
             "description": "the sampling instants t0 + k te: each tick runs one control sample"},
        )  # fmt: skip
    ms = ET.SubElement(root, "ModelStructure")
    for vr in outputs:
        ET.SubElement(ms, "Output", {"valueReference": str(vr), "dependencies": ""})
    deps = initial_dependencies(g.kind, g.n_loops)
    vr_of = {s.name: vr for vr, s in enumerate(g.specs)}
    for vr in initial:
        listed = " ".join(str(v) for v in sorted({vr_of[d] for d in deps[g.specs[vr].name]}))
        ET.SubElement(ms, "InitialUnknown", {"valueReference": str(vr), "dependencies": listed})
    return _pretty(root)


def build_description(kind: str, sources: Sequence[str]) -> bytes:
    """``sources/buildDescription.xml`` of an FMI 3.0 FMU: the C99 sources and the maths library.

    Parameters
    ----------
    kind : str
        Controller kind (its model identifier names the build configuration).
    sources : Sequence of str
        The C files (names inside the FMU's ``sources/``).

    Returns
    -------
    bytes
        The XML document, UTF-8.
    """
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    bc = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": MODEL_IDENTIFIERS[kind]})
    fs = ET.SubElement(bc, "SourceFileSet", {"language": "C99"})
    for name in sources:
        ET.SubElement(fs, "SourceFile", {"name": name})
    ET.SubElement(bc, "Library", {"name": "m", "description": "the C maths library (not needed on Windows)"})
    return _pretty(root)
