"""Build the controller FMUs (FMI 2.0 co-simulation): ``PIDController.fmu``, ``MPCController.fmu``,
``CascadeController.fmu`` and ``FusionController.fmu``.

Each FMU ships a copy of the modules of :mod:`controllers` that its slave imports (what running a controller
needs; numpy, scipy and osqp only) and of the shared FMI boundary :mod:`fmu_plant.fmi` as its private package,
under a name unique to its code and settings (:func:`fmu_plant.fmi.build_python_fmu`), and one resource,
``controller.json``: the design model (a :class:`controllers.model.MatrixModel`, fixed at build time) and the
start value of every parameter (the settings it was built with) and input. pythonfmu writes the archive; this
module completes its ``modelDescription.xml`` (:func:`fmu_plant.fmi.complete_model_description`):

* the FMU's description: what it is, the design model in one line (loops, te, states, operating point, static
  gain), where the settings come from and, for the fusion, its weights and whether they are optimal;
* ``UnitDefinitions`` and a ``unit`` on every Real, ``min``/``max`` from :mod:`controllers.fmu_variables` (the
  ranges the slave enforces; an infinite end is left out, which in FMI means unbounded), start values with 17
  significant digits and ``INF`` for infinity;
* ``ModelStructure``: every output without direct feed-through (``dependencies=""``: the outputs change only
  in fmi2DoStep, see the sampled-data semantics of :mod:`controllers.fmu_slave`), the ``InitialUnknowns``;
* a ``DefaultExperiment`` at the design model's te.

:func:`build_controller_fmu` builds one, :func:`build_controller_fmus` all four; the scenario-level entry
point (settings, weights and start values from a scenario file) is :func:`cosim.controller_fmus.build_scenario_fmus`.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fmu_plant.fmi import VariableMarkup, build_python_fmu, complete_model_description

from .config import ControllerConfig
from .exceptions import ControllerSettingsError
from .factory import build_controller
from .fmu_slave import FMU_CLASSES, RESOURCE_FILE, resource_data
from .fmu_variables import (
    FMU_KINDS,
    MODEL_IDENTIFIERS,
    config_from_values,
    initial_dependencies,
    setting_values,
    variable_table,
)
from .model import DesignModel, MatrixModel, matrix_model

__all__ = [
    "FMU_KINDS",
    "MODEL_IDENTIFIERS",
    "UNITS",
    "build_controller_fmu",
    "build_controller_fmus",
    "fmu_name",
    "start_values",
]

#: unit name -> SI base-unit exponents and factor
UNITS: dict[str, dict[str, float] | None] = {
    "1": {},
    "m3/h": {"m": 3, "s": -1, "factor": 1.0 / 3600.0},
    "s": {"s": 1},
    "%/(m3/h)": {"m": -3, "s": 1, "factor": 36.0},  # 0.01 per (m3/h) = 36 s/m3
    "1/(m3/h)2": {"m": -6, "s": 2, "factor": 3600.0**2},
}


def fmu_name(kind: str) -> str:
    """File name of the ``kind`` controller FMU (``PIDController.fmu``, ...).

    Parameters
    ----------
    kind : str
        "pid", "mpc", "cascade" or "fusion".
    """
    if kind not in MODEL_IDENTIFIERS:
        raise ControllerSettingsError(f"controller kind must be one of {list(MODEL_IDENTIFIERS)}, got {kind!r}")
    return f"{MODEL_IDENTIFIERS[kind]}.fmu"


def _loop_values(name: str, value: Sequence[float] | None, default: np.ndarray, lo: float, hi: float) -> list[float]:
    v = np.array(default if value is None else value, dtype=float).reshape(-1)
    if v.size != default.size or not np.all(np.isfinite(v)) or np.any(v < lo) or np.any(v > hi):
        raise ControllerSettingsError(
            f"{name} must be {default.size} finite numbers in [{lo:g}, {hi:g}] (one per loop), got {v.tolist()}"
        )
    return [float(x) for x in v]


def _description(
    kind: str, model: MatrixModel, config: ControllerConfig, source: str, weights_source: str | None
) -> str:
    cls = FMU_CLASSES[kind]
    text = f"{cls.description}. Design model (fixed at build time, resources/controller.json): {model.summary()}."
    if source:
        text += f" Parameter start values: the settings of {source}."
    if kind == "fusion":
        w = np.broadcast_to(np.asarray(config.fusion.weights, dtype=float), (model.n_layers,))
        how = {
            "optimal": "the optimal weights of Sec. 3.3 (Eq. 34-39) on the design model",
            "configured": "the configured weights",
            "given": "weights given at build time",
        }.get(weights_source or "", "weights")
        text += f" Fusion weights w = [{', '.join(f'{x:.6g}' for x in w)}]: {how}."
    return text


def _complete_model_description(
    xml_bytes: bytes, kind: str, n: int, te: float, description: str, stop_time: float, start: Mapping[str, Any]
) -> bytes:
    markup = {
        s.name: VariableMarkup(
            type=s.type,
            unit=s.unit if s.type == "Real" else None,
            min=None if s.range is None else s.range.lo,
            max=None if s.range is None else s.range.hi,
            start=start.get(s.name),
        )
        for s in variable_table(kind, n)
    }
    return complete_model_description(
        xml_bytes,
        variables=markup,
        units=UNITS,
        stop_time=stop_time,
        step_size=te,
        dependencies=initial_dependencies(kind, n),
        description=description,
    )


def build_controller_fmu(
    kind: str,
    model: DesignModel,
    config: ControllerConfig,
    out_dir: str | Path = "build",
    *,
    u_start: Sequence[float] | None = None,
    y_start: Sequence[float] | None = None,
    r_start: Sequence[float] | None = None,
    sample_tolerance: float = 0.0,
    source: str = "",
    weights_source: str | None = None,
    stop_time: float = 1200.0,
) -> Path:
    """Build the ``kind`` controller FMU and return its path (``out_dir/<ModelIdentifier>.fmu``).

    Parameters
    ----------
    kind : str
        "pid", "mpc", "cascade" or "fusion".
    model : controllers.model.DesignModel
        The design model (e.g. :func:`cosim.design.design_model` of a scenario), shipped in the FMU.
    config : ControllerConfig
        The settings: start values of the FMU's parameters (the cascade's structure, the fusion's weights, ...).
    out_dir : path
        Destination folder (created if needed).
    u_start : sequence of float, optional
        Start value of ``u_start[i]`` (openings the controller starts from, fraction); default ``beta_bar``.
    y_start, r_start : sequence of float, optional
        Start values of the inputs ``y[i]``, ``r[i]``, m3/h; default ``q_bar``.
    sample_tolerance : float
        Start value of ``sample_tolerance`` (fraction of te, in [0, 0.5]).
    source : str
        Where the settings come from (written into the description, e.g. the scenario's name).
    weights_source : str, optional
        Fusion only: "optimal", "configured" or "given" (the description says which).
    stop_time : float
        Stop time of the DefaultExperiment, s.

    Notes
    -----
    The settings are checked, and the controller is built once here from the FMU's own parameter values, so an
    FMU whose start values cannot be built is never written. The FMU is written to a temporary name and
    renamed, so the destination is either complete or untouched.
    """
    ident = MODEL_IDENTIFIERS.get(kind)
    if ident is None:
        raise ControllerSettingsError(f"controller kind must be one of {list(MODEL_IDENTIFIERS)}, got {kind!r}")
    if not isinstance(config, ControllerConfig):
        raise ControllerSettingsError(f"config must be a ControllerConfig, got {type(config).__name__}")
    mm = matrix_model(model)
    n = mm.n_layers
    st = float(sample_tolerance)
    if not (math.isfinite(st) and 0.0 <= st <= 0.5):
        raise ControllerSettingsError(
            f"sample_tolerance must be in [0, 0.5] (fraction of te), got {sample_tolerance!r}"
        )
    if not (math.isfinite(float(stop_time)) and float(stop_time) > 0):
        raise ControllerSettingsError(f"stop_time must be a finite number > 0 s, got {stop_time!r}")
    values: dict[str, Any] = setting_values(kind, config, n)
    for base, given, default, hi in (
        ("u_start", u_start, mm.beta_bar, 1.0),
        ("y", y_start, mm.q_bar, 1.0e4),
        ("r", r_start, mm.q_bar, 1.0e4),
    ):
        for i, v in enumerate(_loop_values(base, given, np.asarray(default), 0.0, hi)):
            values[f"{base}[{i + 1}]"] = v
    values["sample_tolerance"] = st
    # the FMU builds exactly this at initialisation: fail here, not in the user's tool
    build_controller(kind, mm, config_from_values(kind, values, n))
    specs = variable_table(kind, n)
    start = {s.name: values[s.name] for s in specs if s.kind in ("input", "parameter")}
    info = {"source": source, "weights_source": weights_source}
    resource = json.dumps(resource_data(kind, mm, start, info), indent=1).encode("utf-8")
    description = _description(kind, mm, config, source, weights_source)
    return build_python_fmu(
        out_path=Path(out_dir) / fmu_name(kind),
        tag=kind,
        slave=FMU_CLASSES[kind],
        resources={RESOURCE_FILE: resource},
        complete=lambda xml: _complete_model_description(xml, kind, n, mm.te, description, stop_time, start),
        package_doc=f"Private copy of the waterflood-cosim controllers: the {ident} FMU.",
    )


def build_controller_fmus(
    model: DesignModel,
    config: ControllerConfig,
    out_dir: str | Path = "build",
    kinds: Iterable[str] = FMU_KINDS,
    **kwargs: Any,
) -> dict[str, Path]:
    """Build several controller FMUs (default all four) with :func:`build_controller_fmu`; ``{kind: path}``.

    Parameters
    ----------
    model : DesignModel
        The design model.
    config : ControllerConfig
        The settings.
    out_dir : str or Path
        Destination folder.
    kinds : iterable of str
        The kinds to build.
    kwargs
        Further arguments of :func:`build_controller_fmu`.
    """
    kinds = list(kinds)
    bad = [k for k in kinds if k not in MODEL_IDENTIFIERS]
    if bad:
        raise ControllerSettingsError(f"unknown controller kind(s) {bad}; valid: {list(MODEL_IDENTIFIERS)}")
    return {k: build_controller_fmu(k, model, config, out_dir, **kwargs) for k in kinds}


def start_values(fmu: str | Path) -> Mapping[str, Any]:
    """The start values of the parameters and inputs of a built controller FMU (from its resource).

    Parameters
    ----------
    fmu : str or Path
        A controller FMU built by :func:`build_controller_fmu`.
    """
    with zipfile.ZipFile(fmu) as z:
        return json.loads(z.read(f"resources/{RESOURCE_FILE}"))["start"]
