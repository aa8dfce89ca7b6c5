"""Build the native (Python-free) controller FMUs: FMI 2.0 co-simulation, the runtime in C, the design from Python.

:func:`build_native_controller_fmu` generates ``ctrl_model.h``/``.c`` and modelDescription.xml
(:mod:`controllers.native.generate`), compiles the runtime (``src/ctrl_core.c``), the FMI 2.0 wrapper and the DAQP
QP solver (``src/daqp``, MIT licence) with the native plant's compiler functions
(:func:`fmu_plant.native.build.compile_library`: the system ``cc`` for linux64, ``ziglang`` for the others), and
zips binaries, sources and the model description into one FMU (written to a temporary name and renamed).
"""

from __future__ import annotations

import importlib.resources
import math
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fmu_plant.native.build import PLATFORMS, NativeBuildError, compile_binaries, write_fmu_archive

from ..config import ControllerConfig
from ..exceptions import ControllerSettingsError
from ..fmu_variables import MODEL_IDENTIFIERS, setting_values, variable_table
from ..model import DesignModel, matrix_model
from .generate import NATIVE_KINDS, build_description, generate, model_description_fmi2, model_description_fmi3

__all__ = ["NativeBuildError", "build_native_controller_fmu", "native_controller_fmu_name", "native_start_values"]

_CORE = ("ctrl_core.h", "ctrl_core.c")
_HEADERS = {
    "2": ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
    "3": ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
}
#: FMI 3.0 has a folder per architecture: darwin64 gives two
_DESCRIPTION = {
    "pid": "N discrete PID loops (opening per layer flow) with anti-windup; sampled-data FMU, native C",
    "mpc": "MIMO dynamic matrix control (Eq. 16-19) with the DAQP QP solver; sampled-data FMU, native C",
    "cascade": "MPC-PID cascade (Fig. 6) with decoupled inner PID loops and the DAQP QP solver; "
    "sampled-data FMU, native C",
    "fusion": "Output-weighted MPC-PID fusion (Eq. 21-28) with the DAQP QP solver; sampled-data FMU, native C",
}


def _src() -> Path:
    return Path(str(importlib.resources.files(__package__ or "controllers.native") / "src"))


def native_controller_fmu_name(kind: str, fmi: str = "2", scheduled: bool = False) -> str:
    """File name of the native ``kind`` controller FMU (``PIDController-native-fmi2.fmu``, ...; the FMI 3.0
    Scheduled Execution variant ``...-native-fmi3-clocked.fmu``).

    Parameters
    ----------
    kind : str
        Controller kind: "pid", "mpc", "cascade" or "fusion".
    fmi : str, optional
        FMI version, "2" or "3".
    scheduled : bool, optional
        True: the FMI 3.0 Scheduled Execution variant.

    Returns
    -------
    str
        ``<ModelIdentifier>-native-fmi<fmi>[-clocked].fmu``.
    """
    return f"{MODEL_IDENTIFIERS[kind]}-native-fmi{fmi}{'-clocked' if scheduled else ''}.fmu"


def native_start_values(
    kind: str,
    model: Any,
    config: ControllerConfig,
    u_start: Sequence[float] | None = None,
    y_start: Sequence[float] | None = None,
    r_start: Sequence[float] | None = None,
    sample_tolerance: float = 0.0,
) -> dict[str, float | int]:
    """The start value of every input and parameter (as :func:`controllers.fmu_build.build_controller_fmu`).

    Parameters
    ----------
    kind : str
        Controller kind: "pid", "mpc", "cascade" or "fusion".
    model : DesignModel or MatrixModel
        The design model (its ``beta_bar`` and ``q_bar`` are the default starts).
    config : ControllerConfig
        The settings: start values of the setting parameters.
    u_start : sequence of float, optional
        Start value of ``u_start[i]`` (openings the controller starts from, fraction); default ``beta_bar``.
    y_start, r_start : sequence of float, optional
        Start values of the inputs ``y[i]``, ``r[i]``, m3/h; default ``q_bar``.
    sample_tolerance : float, optional
        Start value of ``sample_tolerance`` (fraction of te, in [0, 0.5]).

    Returns
    -------
    dict
        Input or parameter name -> start value, in value-reference order.

    Raises
    ------
    ControllerSettingsError
        A setting or start value out of its range (names it).
    """
    from ..fmu_build import _loop_values

    mm = matrix_model(model)
    n = mm.n_layers
    st = float(sample_tolerance)
    if not (math.isfinite(st) and 0.0 <= st <= 0.5):
        raise ControllerSettingsError(
            f"sample_tolerance must be in [0, 0.5] (fraction of te), got {sample_tolerance!r}"
        )
    values: dict[str, float | int] = setting_values(kind, config, n)
    for base, given, default, hi in (
        ("u_start", u_start, mm.beta_bar, 1.0),
        ("y", y_start, mm.q_bar, 1.0e4),
        ("r", r_start, mm.q_bar, 1.0e4),
    ):
        for i, v in enumerate(_loop_values(base, given, np.asarray(default), 0.0, hi)):
            values[f"{base}[{i + 1}]"] = v
    values["sample_tolerance"] = st
    return {s.name: values[s.name] for s in variable_table(kind, n) if s.kind in ("input", "parameter")}


def build_native_controller_fmu(
    kind: str,
    model: DesignModel,
    config: ControllerConfig,
    out_dir: str | os.PathLike = "build",
    *,
    u_start: Sequence[float] | None = None,
    y_start: Sequence[float] | None = None,
    r_start: Sequence[float] | None = None,
    sample_tolerance: float = 0.0,
    source: str = "",
    stop_time: float = 1200.0,
    platforms: Sequence[str] = ("linux64",),
    sanitize: bool = False,
    name: str | None = None,
    fmi: str = "2",
    scheduled: bool = False,
) -> Path:
    """Build the native FMI 2.0 ``kind`` controller FMU and return its path ("pid", "mpc", "cascade" or "fusion":
    every structure, "paper" / "planned_output" / "literal" / "blend", with the decoupler "static", "none" or
    "state_feedback").

    The arguments are those of :func:`controllers.fmu_build.build_controller_fmu`; ``platforms`` as the native
    plant's (``linux64``, ``win64``, ``darwin64``), ``sanitize`` builds linux64 with ``-fsanitize=address,undefined``;
    ``fmi`` "2" or "3" (co-simulation), ``scheduled`` (FMI 3.0 only) the clocked Scheduled Execution variant.

    Parameters
    ----------
    kind : str
        Controller kind: "pid", "mpc", "cascade" or "fusion".
    model : DesignModel
        The design model; its design is computed here and compiled into the FMU.
    config : ControllerConfig
        The settings: start values of the FMU's parameters.
    out_dir : str or os.PathLike, optional
        Destination folder (created if needed).
    u_start : sequence of float, optional
        Start value of ``u_start[i]`` (openings the controller starts from, fraction); default ``beta_bar``.
    y_start, r_start : sequence of float, optional
        Start values of the inputs ``y[i]``, ``r[i]``, m3/h; default ``q_bar``.
    sample_tolerance : float, optional
        Start value of ``sample_tolerance`` (fraction of te, in [0, 0.5]).
    source : str, optional
        Where the settings come from (written into the description, e.g. the scenario's name).
    stop_time : float, optional
        Stop time of the DefaultExperiment, s.
    platforms : Sequence of str, optional
        Any of "linux64" (system compiler), "win64" and "darwin64" (cross-compiled with ziglang).
    sanitize : bool, optional
        Build the linux64 binary with the address and undefined-behaviour sanitizers.
    name : str, optional
        File name of the FMU; default :func:`native_controller_fmu_name`.
    fmi : str, optional
        FMI version, "2" or "3".
    scheduled : bool, optional
        FMI 3.0 only: the clocked Scheduled Execution variant.

    Returns
    -------
    Path
        The FMU written (whole, or not at all).

    Raises
    ------
    ValueError
        An unknown ``fmi`` or platform, or ``scheduled`` with FMI 2.0.
    ControllerSettingsError
        A kind without a native FMU, a setting or start value out of range, or a ``stop_time`` that is not > 0 s.
    """
    if fmi not in ("2", "3"):
        raise ValueError(f"fmi must be '2' or '3', got {fmi!r}")
    if scheduled and fmi != "3":
        raise ValueError("the clocked (Scheduled Execution) variant is an FMI 3.0 FMU: give fmi='3'")
    if kind not in NATIVE_KINDS:
        raise ControllerSettingsError(f"a native controller FMU is one of {list(NATIVE_KINDS)}, got {kind!r}")
    if not isinstance(config, ControllerConfig):
        raise ControllerSettingsError(f"config must be a ControllerConfig, got {type(config).__name__}")
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown or not platforms:
        raise ValueError(f"platforms must be among {sorted(PLATFORMS)}, got {list(platforms)}")
    if not (math.isfinite(float(stop_time)) and float(stop_time) > 0):
        raise ControllerSettingsError(f"stop_time must be a finite number > 0 s, got {stop_time!r}")
    mm = matrix_model(model)
    start = native_start_values(kind, mm, config, u_start, y_start, r_start, sample_tolerance)
    g = generate(kind, mm, start, scheduled)
    description = f"{_DESCRIPTION[kind]}. Design model (fixed at build time): {mm.summary()}."
    if kind in ("cascade", "fusion"):
        structure = getattr(config, kind).structure
        description += f" Structure {structure!r}, decoupler {config.cascade.decoupler!r}."
    if g.kind == "mpc":
        description += (
            " The MPC's design (dynamic matrix, Hessian, gain, constraint rows) is computed at build time: the mpc.* "
            "parameters are fixed at their start values (rebuild to change them)."
        )
    elif g.fixed:
        description += (
            " The design (the MPC on its design model: the closed inner loop, the generalized system or the "
            "plant; its QP, the decoupler, the "
            "set-point map, the weights) is computed at build time: every controller parameter is fixed at its "
            "start value (rebuild to change it)."
        )
    if source:
        description += f" Parameter start values: the settings of {source}."
    out_path = Path(out_dir) / (name or native_controller_fmu_name(kind, fmi, scheduled))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    ident = MODEL_IDENTIFIERS[kind]
    with tempfile.TemporaryDirectory(prefix="wf_native_ctrl_") as tmp:
        stage = Path(tmp) / "sources"
        stage.mkdir()
        src = _src()
        for name_ in (*_CORE, f"fmi{fmi}_wrapper.c"):
            shutil.copyfile(src / name_, stage / name_)
        plant_include = Path(str(importlib.resources.files("fmu_plant.native") / "src" / "include"))
        for name_ in _HEADERS[fmi]:
            shutil.copyfile(plant_include / name_, stage / name_)
        daqp: list[str] = []
        if g.kind != "pid":
            for f in sorted((src / "daqp").iterdir()):
                if f.suffix in (".c", ".h"):
                    shutil.copyfile(f, stage / f.name)
                    if f.suffix == ".c":
                        daqp.append(f.name)
            shutil.copyfile(src / "daqp" / "LICENSE", stage / "DAQP_LICENSE.txt")
        (stage / "ctrl_model.h").write_text(g.model_h, encoding="utf-8")
        (stage / "ctrl_model.c").write_text(g.model_c, encoding="utf-8")
        sources = ["ctrl_model.c", "ctrl_core.c", f"fmi{fmi}_wrapper.c", *daqp]
        binaries = compile_binaries(stage, sources, platforms, fmi, ident, Path(tmp), sanitize)
        if fmi == "2":
            md = model_description_fmi2(g, sources, description, float(stop_time))
        else:
            if scheduled:
                description += (
                    " FMI 3.0 Scheduled Execution: the input clock `sample` (interval te) runs the control law."
                )
            md = model_description_fmi3(g, description, float(stop_time), scheduled)
            (stage / "buildDescription.xml").write_bytes(build_description(kind, sources))
        write_fmu_archive(out_path, md, binaries, stage)
    return out_path
