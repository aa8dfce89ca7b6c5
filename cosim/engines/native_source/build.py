"""Build the native signal source FMU (FMI 2.0 co-simulation, C, no Python in the FMU).

:func:`build_native_source_fmu` generates ``source_model.h`` / ``.c`` and modelDescription.xml
(:mod:`.generate`), compiles ``src/source_fmu.c`` with the native plant's compiler functions
(:func:`fmu_plant.native.build.compile_library`: the system ``cc`` for linux64, ``ziglang`` for win64 and
darwin64) and writes binaries, sources and model description with :func:`fmu_plant.native.build.write_fmu_archive`
(whole or not at all). :func:`scenario_signals` is a scenario's set-points and ground valve opening as signals.
"""

from __future__ import annotations

import importlib.resources
import math
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

from fmu_plant.native.build import PLATFORMS, compile_library, fat_macho, write_fmu_archive

from ...scenario import Scenario
from ..setpoint_slave import check_table
from ..source_fmu import setpoint_table
from .generate import MODEL_IDENTIFIER, Signal, check_signals, generate, model_description

__all__ = ["NATIVE_SOURCE_FMU_NAME", "build_native_source_fmu", "scenario_signals"]

NATIVE_SOURCE_FMU_NAME = f"{MODEL_IDENTIFIER}.fmu"
_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
_EXT = {"linux": ".so", "windows": ".dll", "macos": ".dylib", "host": ".so"}


def scenario_signals(scenario: Scenario) -> list[Signal]:
    """The set-points ``r[i]`` (m3/h) and the ground valve opening ``beta0`` of ``scenario`` as signals: the
    table of the pythonfmu source (:func:`cosim.engines.source_fmu.setpoint_table`, checked as that FMU checks
    it), each signal with the samples where it changes."""
    table = check_table(setpoint_table(scenario))
    rows: list[tuple[str, str, str, list[int], list[float]]] = []
    for i in range(table["n"]):
        rows.append(
            (
                f"r[{i + 1}]",
                "m3/h",
                f"flow set-point of layer {i + 1} (sampled at te, held between samples)",
                table["samples"],
                [v[i] for v in table["values"]],
            )
        )
    rows.append(
        (
            "beta0",
            "1",
            "ground valve opening, fraction (sampled at te, held between samples)",
            table["beta0_samples"],
            table["beta0_values"],
        )
    )
    out = []
    for name, unit, desc, samples, values in rows:  # only the samples where this signal changes
        ks, vs = [samples[0]], [values[0]]
        for k, v in zip(samples[1:], values[1:], strict=True):
            if v != vs[-1]:
                ks.append(k)
                vs.append(v)
        out.append(Signal(name, unit, desc, ks, vs))
    return out


def _src() -> Path:
    return Path(str(importlib.resources.files(__package__ or "cosim.engines.native_source") / "src"))


def build_native_source_fmu(
    signals: Sequence[Signal],
    te: float,
    out_path: str | os.PathLike,
    *,
    stop_time: float,
    description: str = "",
    platforms: Sequence[str] = ("linux64",),
    sanitize: bool = False,
) -> Path:
    """Build the native FMI 2.0 source FMU of ``signals`` (sampled every ``te`` s from t = 0) into the file
    ``out_path``; return it. ``platforms`` as the native plant's (``linux64``, ``win64``, ``darwin64``),
    ``sanitize`` builds linux64 with ``-fsanitize=address,undefined``."""
    sig = check_signals(signals)
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown or not platforms:
        raise ValueError(f"platforms must be among {sorted(PLATFORMS)}, got {list(platforms)}")
    if not (math.isfinite(float(stop_time)) and float(stop_time) > 0):
        raise ValueError(f"stop_time must be a finite number > 0 s, got {stop_time!r}")
    g = generate(sig, te)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = description or (
        f"{len(sig)} sampled signals ({', '.join(s.name for s in sig[:6])}{', ...' if len(sig) > 6 else ''}), "
        f"piecewise constant on the instants k te, te = {float(te):g} s"
    )
    text += "; native C, no Python"
    with tempfile.TemporaryDirectory(prefix="wf_native_source_") as tmp:
        stage = Path(tmp) / "sources"
        stage.mkdir()
        shutil.copyfile(_src() / "source_fmu.c", stage / "source_fmu.c")
        plant_include = Path(str(importlib.resources.files("fmu_plant.native") / "src" / "include"))
        for name in _HEADERS:
            shutil.copyfile(plant_include / name, stage / name)
        (stage / "source_model.h").write_text(g.model_h, encoding="utf-8")
        (stage / "source_model.c").write_text(g.model_c, encoding="utf-8")
        sources = ["source_model.c", "source_fmu.c"]
        binaries: dict[str, Path] = {}
        for plat in dict.fromkeys(platforms):
            folder, targets = PLATFORMS[plat]["2"]
            ext = _EXT[targets[0].split("-")[1] if "-" in targets[0] else targets[0]]
            parts = []
            for k, target in enumerate(targets):
                lib = Path(tmp) / f"{folder}-{k}{ext}"
                compile_library(stage, sources, target, lib, sanitize=sanitize and target == "host")
                parts.append(lib)
            if len(parts) > 1:
                parts = [fat_macho(parts, Path(tmp) / f"{folder}-fat{ext}")]
            binaries[f"binaries/{folder}/{MODEL_IDENTIFIER}{ext}"] = parts[0]
        md = model_description(sig, g.guid, float(te), float(stop_time), text, sources)
        write_fmu_archive(out, md, binaries, stage)
    return out
