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

from fmu_plant.native.build import PLATFORMS, compile_binaries, write_fmu_archive

from ...scenario import Scenario
from ..source_fmu import source_signals
from .generate import MODEL_IDENTIFIER, Signal, check_signals, generate, model_description

__all__ = ["NATIVE_SOURCE_FMU_NAME", "build_native_source_fmu", "scenario_signals"]

NATIVE_SOURCE_FMU_NAME = f"{MODEL_IDENTIFIER}.fmu"
_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")


def scenario_signals(scenario: Scenario) -> list[Signal]:
    """The source's signals of ``scenario`` as records of :func:`build_native_source_fmu`.

    Parameters
    ----------
    scenario : Scenario
        Its set-points ``r[i]``, ground valve opening ``beta0`` and disturbances' offsets ``d_<parameter>``
        (:func:`cosim.engines.source_fmu.source_signals`, on the sampling instants k te; a unit of None: none
        declared).
    """
    return [Signal(s.name, s.unit or "", s.description, s.change_samples, s.values) for s in source_signals(scenario)]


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
    """Build the native FMI 2.0 source FMU of ``signals`` and return its path (written whole or not at all).

    Parameters
    ----------
    signals : sequence of Signal
        The outputs, ``(name, unit, description, change_samples, values)`` each (:func:`check_signals`).
    te : float
        The sampling period, s: sample k is the instant t = k te.
    out_path : path
        The FMU file to write.
    stop_time : float
        The DefaultExperiment's stop time, s.
    description : str, optional
        The modelDescription's description (default: the signals' names and te).
    platforms : sequence of str, optional
        As the native plant's (``linux64``, ``win64``, ``darwin64``).
    sanitize : bool, optional
        Build linux64 with ``-fsanitize=address,undefined``.
    """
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
        binaries = compile_binaries(stage, sources, platforms, "2", MODEL_IDENTIFIER, Path(tmp), sanitize)
        md = model_description(sig, g.guid, float(te), float(stop_time), text, sources)
        write_fmu_archive(out, md, binaries, stage)
    return out
