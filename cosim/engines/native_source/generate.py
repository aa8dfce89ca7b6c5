"""The generated part of the native signal source FMU: the signals as C constants, and its modelDescription.xml.

A signal is a :class:`Signal` ``(name, unit, description, change_samples, values)``: its value is
``values[j]`` from the sampling instant ``t = t0 + change_samples[j] te`` on (until the next change), the first
change sample is 0. The C runtime (``src/source_fmu.c``) only looks the values up.
"""

from __future__ import annotations

import hashlib
import math
import re
import uuid
from collections.abc import Sequence
from typing import Any, NamedTuple
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from fmu_plant._version import __version__
from fmu_plant.build import UNITS
from fmu_plant.fmi.model_description import fmi_double, unit_definitions

__all__ = ["MODEL_IDENTIFIER", "GeneratedSource", "Signal", "check_signals", "generate", "model_description"]

#: the model identifier: the pythonfmu source's (cosim.engines.setpoint_slave.WaterfloodSetpoints)
MODEL_IDENTIFIER = "WaterfloodSetpoints"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*(\[[1-9][0-9]*\])?$")
_LOG_CATEGORIES = {
    "logStatusWarning": "warnings",
    "logStatusDiscard": "refused steps (fmi2Discard)",
    "logStatusError": "refused calls (fmi2Error)",
    "logStatusFatal": "fatal errors",
    "logAll": "every message",
}


class Signal(NamedTuple):
    """One output of the source: ``values[j]`` from sample ``change_samples[j]`` on (t = t0 + k te)."""

    name: str
    unit: str
    description: str
    change_samples: Sequence[int]
    values: Sequence[float]


def check_signals(signals: Any) -> list[Signal]:
    """The signals, checked (ValueError naming the signal and the field, expected vs got) and normalised.

    Parameters
    ----------
    signals : sequence
        Records ``(name, unit, description, change_samples, values)``: a variable name, a unit ("" for none), a
        one-line description, the samples where the value changes (integers, rising, the first 0) and the value
        from each of them on (finite).
    """
    try:
        items = list(signals)
    except TypeError:
        raise ValueError(f"signals must be a sequence of (name, unit, description, change_samples, values), got "
                         f"{type(signals).__name__}") from None  # fmt: skip
    if not items:
        raise ValueError("signals: at least one signal is needed, got none")
    out: list[Signal] = []
    seen: set[str] = set()
    for pos, item in enumerate(items):
        try:
            name, unit, description, samples, values = item
        except (TypeError, ValueError):
            raise ValueError(f"signals[{pos}] must be (name, unit, description, change_samples, values), got "
                             f"{item!r:.120}") from None  # fmt: skip
        if not isinstance(name, str) or not _NAME.match(name):
            raise ValueError(f"signals[{pos}].name must be a variable name such as r[1] or beta0, got {name!r}")
        if name in seen:
            raise ValueError(f"signals[{pos}].name: {name!r} is given twice")
        seen.add(name)
        where = f"signal {name}"
        if not isinstance(unit, str) or any(c in unit for c in "<>&\"'\n"):
            raise ValueError(f"{where}: unit must be a unit name such as m3/h or 1, got {unit!r}")
        if not isinstance(description, str) or "\n" in description:
            raise ValueError(f"{where}: description must be a one-line string, got {description!r:.80}")
        try:
            ks = [_sample(k) for k in samples]
            vs = [float(v) for v in values]
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: change_samples must be integers >= 0 and values numbers ({exc})") from None
        if not ks or ks[0] != 0:
            raise ValueError(f"{where}: change_samples must start at 0, got {ks[:3]!r}")
        bad = next((j for j in range(1, len(ks)) if ks[j] <= ks[j - 1]), None)
        if bad is not None:
            raise ValueError(f"{where}: change_samples must rise, got {ks[bad - 1]} then {ks[bad]}")
        if len(vs) != len(ks):
            raise ValueError(f"{where}: one value per change sample: {len(ks)} change samples, {len(vs)} values")
        bad_v = next((v for v in vs if not math.isfinite(v)), None)
        if bad_v is not None:
            raise ValueError(f"{where}: values must be finite, got {bad_v!r}")
        out.append(Signal(name, unit, description, tuple(ks), tuple(vs)))
    return out


def _sample(k: Any) -> int:
    if isinstance(k, bool) or not float(k).is_integer() or not 0 <= float(k) <= 2.0**52:
        raise ValueError(f"{k!r} is not an integer in [0, 2^52]")
    return int(k)


class GeneratedSource(NamedTuple):
    guid: str
    model_h: str
    model_c: str


def _c_double(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else "0.0"


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _array(ctype: str, name: str, values: Sequence[Any], fmt) -> str:
    flat = list(values) or [0]
    body = ",\n".join(", ".join(fmt(v) for v in flat[k : k + 6]) for k in range(0, len(flat), 6))
    return f"const {ctype} {name}[{len(flat)}] = {{\n{body}\n}};\n"


def generate(signals: Sequence[Signal], te: float, t0: float = 0.0) -> GeneratedSource:
    """``source_model.h`` / ``.c`` of the signals: their names, change samples and values as C constants.

    Parameters
    ----------
    signals : sequence of Signal
        Checked by :func:`check_signals`.
    te : float
        The sampling period, s.
    t0 : float, optional
        The time of sample 0, s.
    """
    sig = check_signals(signals)
    te, t0 = float(te), float(t0)
    if not (math.isfinite(te) and te > 0):
        raise ValueError(f"te must be a finite number > 0 s, got {te!r}")
    if not math.isfinite(t0):
        raise ValueError(f"t0 must be finite, got {t0!r}")
    offsets = [0]
    samples: list[float] = []
    values: list[float] = []
    for s in sig:
        samples += [float(k) for k in s.change_samples]
        values += list(s.values)
        offsets.append(len(samples))
    arrays = [
        _array("char *const", "ws_names", [s.name for s in sig], _c_string),
        _array("int", "ws_offset", offsets, str),
        _array("double", "ws_samples", samples, _c_double),
        _array("double", "ws_values", values, _c_double),
    ]
    content = hashlib.sha256(
        repr([(s.name, s.unit, s.description) for s in sig]).encode()
        + "".join(arrays).encode()
        + repr((te, t0)).encode()
        + __version__.encode()
    ).hexdigest()
    guid = "{" + str(uuid.UUID(content[:32])) + "}"
    model_h = f"""/* Generated by cosim.engines.native_source.generate: do not edit. */
#ifndef WS_SOURCE_MODEL_H
#define WS_SOURCE_MODEL_H

#define WS_GUID "{guid}"
#define WS_NSIG {len(sig)}
#define WS_TE {_c_double(te)}
#define WS_T0 {_c_double(t0)}

extern const char *const ws_names[];
extern const int ws_offset[];
extern const double ws_samples[];
extern const double ws_values[];

#endif
"""
    model_c = (
        "/* Generated by cosim.engines.native_source.generate: the signals, as the samples where they change and the "
        "values from there on. Do not edit. */\n"
        '#include "source_model.h"\n\n' + "\n".join(arrays)
    )
    return GeneratedSource(guid, model_h, model_c)


def model_description(
    signals: Sequence[Signal], guid: str, te: float, stop_time: float, description: str, sources: Sequence[str]
) -> bytes:
    """FMI 2.0 modelDescription.xml: one discrete Real output per signal (value reference = its position).

    Parameters
    ----------
    signals : sequence of Signal
        The outputs.
    guid : str
        The GUID of the generated constants (:func:`generate`).
    te : float
        The sampling period, s (the DefaultExperiment's step size).
    stop_time : float
        The DefaultExperiment's stop time, s.
    description : str
        The model's description.
    sources : sequence of str
        The C files of ``SourceFiles``.
    """
    sig = check_signals(signals)
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": MODEL_IDENTIFIER,
            "guid": guid,
            "description": description,
            "author": "waterflood-cosim",
            "version": __version__,
            "license": "MIT",
            "generationTool": f"waterflood-cosim {__version__} (cosim.engines.native_source)",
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
    units = sorted({s.unit for s in sig if s.unit})
    root.append(unit_definitions({u: UNITS.get(u) for u in units}))
    cats = ET.SubElement(root, "LogCategories")
    for name, desc in _LOG_CATEGORIES.items():
        ET.SubElement(cats, "Category", {"name": name, "description": desc})
    ET.SubElement(
        root, "DefaultExperiment", {"startTime": "0.0", "stopTime": fmi_double(stop_time), "stepSize": fmi_double(te)}
    )
    mv = ET.SubElement(root, "ModelVariables")
    for vr, s in enumerate(sig):
        sv = ET.SubElement(
            mv,
            "ScalarVariable",
            {
                "name": s.name,
                "valueReference": str(vr),
                "description": s.description,
                "causality": "output",
                "variability": "discrete",
                "initial": "calculated",
            },
        )
        ET.SubElement(sv, "Real", {"unit": s.unit} if s.unit else {})
    ms = ET.SubElement(root, "ModelStructure")
    outs = ET.SubElement(ms, "Outputs")
    init = ET.SubElement(ms, "InitialUnknowns")
    for vr in range(len(sig)):
        ET.SubElement(outs, "Unknown", {"index": str(vr + 1), "dependencies": ""})
        ET.SubElement(init, "Unknown", {"index": str(vr + 1), "dependencies": ""})
    return parseString(ET.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")
