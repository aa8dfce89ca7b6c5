"""What the controllers are built from, given a scenario: the linear design model and the settings in use.

Everything a run derives from the scenario before its first sample lives here (and nowhere in the scenario
parser, which only parses): :func:`design_model` linearises the *design* well, :func:`controller_config`
gives the controller settings a run uses (with ``total_flow_min = "Pm"`` worked out as a flow),
:func:`fusion_weights` the fusion weights it uses (computing the optimal ones when the scenario asks for them),
for library callers and the command line alike.

**Design-model cache.** :func:`design_model` keeps its result like the weight search keeps the weights
(:mod:`controllers.weights`): in memory for the process and on disk as ``design-<key>.json`` in the weight
cache's folder, switched by the same ``WATERFLOOD_WEIGHT_CACHE``. The key is a SHA-256 hash of everything the
model depends on: every field of the design well, the openings, the ground valve opening and te (each float by
its exact hexadecimal form), the software version, the NumPy and SciPy versions (the matrix exponential is
SciPy's) and the sources of :mod:`fmu_plant.linear` and :mod:`fmu_plant.hydraulics`. The matrices are stored
bit for bit (their float64 bytes, compressed); an entry with another key, a content that does not match its
checksum, or matrices of the wrong shape or not finite is recomputed and rewritten. A warm run therefore needs
neither :mod:`scipy.linalg` nor the 9 to 144 matrix exponentials of :func:`fmu_plant.linear.linearize`.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.factory import ControllerConfig
from controllers.weights import (
    WeightAnalysis,
    _cache_mode,
    cache_dir,
    optimal_weights,
    read_cache_entry,
    write_cache_entry,
)
from controllers.weights_closed_form import ClosedFormAnalysis, closed_form_weights
from fmu_plant import hydraulics as _hydraulics
from fmu_plant import linear as _linear
from fmu_plant._version import __version__
from fmu_plant.hydraulics import flow_at_pressure
from fmu_plant.linear import LinearModel, linearize
from fmu_plant.params import WellParams

from .exceptions import ScenarioError
from .scenario import Scenario

__all__ = [
    "FusionWeights",
    "cached_linearize",
    "clear_design_cache",
    "controller_config",
    "design_model",
    "fusion_weights",
    "total_flow_min",
]


def design_model(scenario: Scenario) -> LinearModel:
    """The linear model the controllers are designed on: the *design* well at its initial openings.

    Parameters
    ----------
    scenario : Scenario
        Its design well, initial openings, ground valve opening and sampling period.

    Notes
    -----
    Cached (module docstring, :func:`cached_linearize`): the same numbers, bit for bit, as
    :func:`fmu_plant.linear.linearize`.
    """
    return cached_linearize(scenario.well, scenario.well.beta_init, scenario.ground_valve, scenario.te_s)


# ---------------------------------------------------------------------------------------------------
# the design-model cache
# ---------------------------------------------------------------------------------------------------
_DESIGN_FORMAT = "waterflood-cosim design model 1"
_DESIGN_ARRAYS = ("A", "B", "C", "beta_bar", "q_bar", "gain")
_DESIGN_MEMO: dict[str, LinearModel] = {}
_DESIGN_MEMO_MAX = 16  # models kept in memory (a 12-layer one holds some 1.5 MB)
_SOURCE_DIGEST: list[str] = []  # computed once per process: the sources cannot change under a running import


class _NotCanonical(Exception):
    """A value the key cannot spell exactly: the model is computed without the cache."""


def _canonical(v: Any) -> str:
    """An exact, unambiguous text of a parameter value (floats by ``float.hex``)."""
    if v is None or isinstance(v, bool | str):
        return repr(v)
    if isinstance(v, int | np.integer):
        return f"i{int(v)}"
    if isinstance(v, float | np.floating):
        return float(v).hex()
    if isinstance(v, tuple | list | np.ndarray):
        return "(" + ",".join(_canonical(x) for x in v) + ")"
    raise _NotCanonical(type(v).__name__)


def _source_digest() -> str:
    """SHA-256 of the sources the design model is computed by (empty if they cannot be read)."""
    if not _SOURCE_DIGEST:
        h = hashlib.sha256()
        try:
            for mod in (_linear, _hydraulics):
                h.update(Path(mod.__file__ or "").read_bytes())
            _SOURCE_DIGEST.append(h.hexdigest())
        except OSError:
            _SOURCE_DIGEST.append("")
    return _SOURCE_DIGEST[0]


def _design_key(params: WellParams, beta: Any, beta0: Any, te: Any) -> str | None:
    """The cache key of ``linearize(params, beta, beta0, te)``, or None (no cache for these inputs)."""
    import scipy  # the top-level package only (cheap); its version names the matrix exponential

    src = _source_digest()
    if not src or not isinstance(params, WellParams):
        return None
    try:
        fields = ";".join(f"{f.name}={_canonical(getattr(params, f.name))}" for f in dataclasses.fields(params))
        point = f"beta={_canonical(beta)};beta0={_canonical(beta0)};te={_canonical(te)}"
    except _NotCanonical:
        return None
    text = f"{_DESIGN_FORMAT}\n{__version__}\nnumpy {np.__version__}\nscipy {scipy.__version__}\n{src}\n"
    return hashlib.sha256(f"{text}{fields}\n{point}\n".encode()).hexdigest()


def _pack(a: np.ndarray) -> dict[str, Any]:
    b = np.ascontiguousarray(a, dtype="<f8").tobytes()
    return {"shape": list(a.shape), "f8": base64.b64encode(zlib.compress(b, 6)).decode("ascii")}


def _unpack(d: Any) -> np.ndarray:
    shape = tuple(int(x) for x in d["shape"])
    raw = zlib.decompress(base64.b64decode(d["f8"], validate=True))
    a = np.frombuffer(raw, dtype="<f8").astype(float)  # a fresh, writable, native-order copy
    return a.reshape(shape)


def _model_from_entry(d: dict[str, Any] | None, n: int, te: float) -> LinearModel | None:
    """The model of a cache entry, or None if it is not a valid design model of n layers at te."""
    if d is None or d.get("format") != _DESIGN_FORMAT:
        return None
    try:
        arrs = {name: _unpack(d[name]) for name in _DESIGN_ARRAYS}
        te_e = float.fromhex(d["te"])
    except (KeyError, TypeError, ValueError, zlib.error):
        return None
    nx = arrs["A"].shape[0] if arrs["A"].ndim == 2 else -1
    shapes = {"A": (nx, nx), "B": (nx, n), "C": (n, nx), "beta_bar": (n,), "q_bar": (n,), "gain": (n, n)}
    if te_e != te or any(arrs[k].shape != shapes[k] for k in _DESIGN_ARRAYS):
        return None
    if not all(np.isfinite(a).all() for a in arrs.values()):
        return None
    return LinearModel(te=te_e, **arrs)


def _copy_model(m: LinearModel) -> LinearModel:
    """A model with its own arrays (the caller may change them without changing the cached one)."""
    return LinearModel(te=m.te, **{name: getattr(m, name).copy() for name in _DESIGN_ARRAYS})


def cached_linearize(params: WellParams, beta: Any = None, beta0: Any = None, te: float = 1.0) -> LinearModel:
    """:func:`fmu_plant.linear.linearize`, cached (module docstring): the same model, bit for bit.

    Parameters
    ----------
    params, beta, beta0, te
        As for :func:`fmu_plant.linear.linearize` (bad input raises its errors: nothing invalid is cached).
    """
    mode = _cache_mode()
    key = _design_key(params, beta, beta0, te) if mode != "off" else None
    if key is None:
        return linearize(params, beta, beta0, te)
    model = _DESIGN_MEMO.get(key)
    path = cache_dir() / f"design-{key}.json"
    if model is None and mode == "disk":
        model = _model_from_entry(read_cache_entry(path), params.n_layers, float(te))
    if model is None:
        model = linearize(params, beta, beta0, te)
        if mode == "disk":
            entry: dict[str, Any] = {"format": _DESIGN_FORMAT, "te": float(model.te).hex()}
            entry.update({name: _pack(getattr(model, name)) for name in _DESIGN_ARRAYS})
            write_cache_entry(path, entry)
    if len(_DESIGN_MEMO) >= _DESIGN_MEMO_MAX and key not in _DESIGN_MEMO:  # a sweep over wells: the oldest goes
        del _DESIGN_MEMO[next(iter(_DESIGN_MEMO))]
    _DESIGN_MEMO[key] = model
    return _copy_model(model)


def clear_design_cache(disk: bool = False) -> None:
    """Forget the in-memory design models (and, with ``disk``, delete their files in the cache folder).

    Parameters
    ----------
    disk : bool
        Delete the cache files too.
    """
    _DESIGN_MEMO.clear()
    if disk:
        for f in cache_dir().glob("design-*.json"):
            f.unlink(missing_ok=True)


def total_flow_min(scenario: Scenario) -> float | None:
    """The MPC's lower limit of the whole-well flow, m^3/h (None: none).

    ``total_flow_min = "Pm"`` is the flow at which the downhole pressure of the *design* well reaches its
    safety pressure Pm on the wellhead curve at the scenario's ground valve opening
    (:func:`fmu_plant.hydraulics.flow_at_pressure`): the pressure stays below Pm while the flow is above it.

    Parameters
    ----------
    scenario : Scenario
        Its ``controllers.mpc.total_flow_min`` (a flow, "Pm" or none), design well and ground valve.

    Raises
    ------
    ScenarioError
        ``"Pm"`` with a closed ground valve (no flow reaches the well).
    """
    if scenario.total_flow_min_at != "Pm":
        return scenario.controller_config.mpc.total_flow_min
    try:
        return flow_at_pressure(scenario.well, scenario.well.Pm_MPa, scenario.ground_valve)
    except ValueError as exc:
        raise ScenarioError(f'{scenario.source}: controllers.mpc.total_flow_min = "Pm": {exc}') from None


def controller_config(scenario: Scenario, weights: Sequence[float] | None = None) -> ControllerConfig:
    """The controller settings of a run: the scenario's, with ``total_flow_min = "Pm"`` as a flow
    (:func:`total_flow_min`) and the fusion weights ``weights`` if given.

    Parameters
    ----------
    scenario : Scenario
        Its controller settings.
    weights : sequence of float, optional
        Fusion weights, one per layer, each in [0, 1] (default: the scenario's configured ones).
    """
    cfg = scenario.controller_config
    if scenario.total_flow_min_at is not None:
        cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, total_flow_min=total_flow_min(scenario)))
    if weights is not None:
        cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, weights=tuple(float(w) for w in weights)))
    return cfg


@dataclass(frozen=True)
class FusionWeights:
    """The fusion weights of a run and where they come from."""

    weights: tuple[float, ...]
    """Cascade weight w_i of each loop, in [0, 1]."""
    source: str
    """"given" (passed by the caller), "optimal" (the scenario's ``weights = "optimal"``, computed on the design
    model for the configured fusion structure, with its ``overshoot_tolerance``), "closed_form" (``weights =
    "closed_form"``: the paper's Eq. 35-38a on the same model) or "configured" (the scenario's fixed weights)."""
    analysis: WeightAnalysis | None = None
    """The weight analysis (Eq. 34-39: rules, W* per loop) when the weights are the optimal ones."""
    closed_form: ClosedFormAnalysis | None = None
    """The closed-form analysis (Eq. 35-38a) when the weights are the closed-form ones."""


def fusion_weights(
    scenario: Scenario, weights: Sequence[float] | None = None, model: LinearModel | None = None
) -> FusionWeights:
    """The fusion weights a run of ``scenario`` uses.

    Parameters
    ----------
    scenario : Scenario
    weights : sequence of float, optional
        Weights chosen by the caller (one per layer, each in [0, 1]); they take precedence.
    model : LinearModel, optional
        The design model, if already built (default: :func:`design_model`).

    Returns
    -------
    FusionWeights
        ``weights`` if given; else, if the scenario says ``weights = "optimal"``, the optimal weights of
        :func:`controllers.weights.optimal_weights` on the design model with the scenario's controller settings
        (so for its fusion structure and overshoot tolerance); if it says ``weights = "closed_form"``, those of
        :func:`controllers.weights_closed_form.closed_form_weights`; else the scenario's configured weights.
    """
    n = scenario.n_layers
    if weights is not None:
        try:
            w = tuple(float(x) for x in weights)
        except (TypeError, ValueError):
            raise ScenarioError(f"fusion weights must be {n} numbers in [0, 1], got {weights!r}") from None
        if len(w) != n or not all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in w):
            raise ScenarioError(f"fusion weights must be {n} numbers in [0, 1] (one per layer), got {list(w)}")
        return FusionWeights(w, "given")
    if scenario.fusion_weights == "optimal":
        wa = optimal_weights(model or design_model(scenario), controller_config(scenario))
        return FusionWeights(tuple(float(x) for x in wa.weights), "optimal", wa)
    if scenario.fusion_weights == "closed_form":
        cf = closed_form_weights(model or design_model(scenario), controller_config(scenario))
        return FusionWeights(tuple(float(x) for x in cf.weights), "closed_form", closed_form=cf)
    configured = scenario.controller_config.fusion.weights
    w = tuple(configured) if isinstance(configured, tuple) else (float(configured),) * n
    return FusionWeights(w, "configured")
