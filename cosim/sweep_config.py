"""Sweep files: a base scenario and the values that change from run to run, validated and frozen.

A sweep is a TOML file (shipped ones in ``cosim/sweeps/``, named like the scenarios, :func:`find_sweep`)::

    name = "mismatch_robustness"             # default: the file's name without .toml
    description = "..."
    scenario = "paper_model_mismatch"        # a shipped scenario by name, or a path relative to this file
    seed = 2026                              # of every draw (integer >= 0)
    runs = 200                               # default: the size of the grid times repeat (1 without a grid)
    repeat = 1                               # runs in a row at each grid point (each with its own seed)
    controllers = ["pid", "mpc", "cascade", "fusion"]   # default: the scenario's controllers.run
    scenario_seed = "per-run"                # the anomalies' seed: "per-run" (default) or "scenario" (its own)

    [set]                                    # fixed changes of the base scenario, same keys as [[vary]]
    duration_s = 600.0

    [metrics]                                # Table 3 windows (cosim.metrics.Table3Spec); default: the ones
    settling_band = 0.02                     # `waterflood run` uses (cosim.master.metrics_spec)

    [[vary]]                                 # a distribution ...
    key = "mismatch.gain[1]"
    distribution = "lognormal"               # uniform {low, high}; normal {mean, std};
    median = 1.0                             # lognormal {median, sigma}: median * exp(sigma * z);
    sigma = 0.2                              # choice {values}: one of the values, equally likely

    [[vary]]                                 # ... or a grid
    key = "anomalies.jitter_s"
    grid = [0.0, 0.15, 0.3]

A key is a path into the scenario file (``cosim.scenario``): table names and keys joined by dots, a 1-based
``[i]`` for the i-th element of a list (a layer's value, a set-point table, a change): ``mismatch.gain[2]``,
``anomalies.noise_std``, ``controllers.fusion.weights[1]``, ``setpoints[2].initial``,
``setpoints[3].changes[1].Ts_s`` (a wave code's symbol period), ``wavecode[1].Ts_s``, ``duration_s``. A key that
starts with ``well.`` changes a parameter of the scenario's well (:class:`fmu_plant.params.WellParams`, the
design well and so the plant): ``well.b_MPa[2]``, ``well.pump_H0_m``. A per-layer value given as one number in
the scenario (or left out: the default) is spread over the layers before one of its layers is changed.

Run ``i`` (0-based) takes point ``(i // repeat) mod G`` of the grid (G points: every combination of the grids,
the first grid varying slowest) and one draw of each distribution from ``numpy.random.SeedSequence(seed,
spawn_key=(i, 0))`` in the file's order; with ``scenario_seed = "per-run"`` its scenario seed comes from
``spawn_key=(i, 1)``. A run's values therefore depend only on the file and its index, never on how many runs
or workers there are or in which order they finish.

Every run's scenario is built by changing the parsed TOML document of the base scenario and parsing it again
(:func:`cosim.scenario.scenario_from_dict`), so each value is checked by the scenario's own checks, with the
sweep file, the run and the field in the message.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import numbers
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.registry import CONTROLLER_KINDS
from fmu_plant.exceptions import WellParameterError

from .exceptions import CosimError, ScenarioError
from .metrics import Table3Spec
from .scenario import Scenario, find_scenario, find_shipped, read_toml, scenario_from_dict, shipped_files

__all__ = [
    "DISTRIBUTIONS",
    "Parameter",
    "Sweep",
    "SweepError",
    "SweepRun",
    "find_sweep",
    "load_sweep",
    "shipped_sweeps",
    "sweep_from_dict",
]


class SweepError(CosimError, ValueError):
    """A sweep file is missing, not valid TOML, or holds an unknown key or an invalid value."""


#: distribution -> its parameters
DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "lognormal": ("median", "sigma"),
    "choice": ("values",),
}
_SCENARIO_SEEDS = ("per-run", "scenario")
_KeyPath = tuple[tuple[str, int | None], ...]
"""A key of the scenario file as (name, 1-based index or None) pairs: ``"a.b[2]"`` is ((a, None), (b, 2))."""
_KEY_RE = re.compile(r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:\[(?P<index>\d+)\])?$")


def _finite(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)):
        raise SweepError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def _parse_key(key: Any, where: str) -> _KeyPath:
    """``"a.b[2].c"`` as ((a, None), (b, 2), (c, None)); indices are 1-based."""
    if not isinstance(key, str) or not key:
        raise SweepError(f"{where} must be a key of the scenario file such as 'mismatch.gain[1]', got {key!r}")
    parts = []
    for part in key.split("."):
        m = _KEY_RE.match(part)
        if m is None or (m.group("index") is not None and int(m.group("index")) < 1):
            raise SweepError(
                f"{where} {key!r}: {part!r} is not a name or name[i] (i >= 1); expected e.g. 'mismatch.gain[1]'"
            )
        parts.append((m.group("name"), None if m.group("index") is None else int(m.group("index"))))
    if parts[0][0] in ("seed",) and len(parts) == 1:
        raise SweepError(f"{where} {key!r}: the scenario seed is set by the sweep's seed and scenario_seed")
    if parts[0][0] == "well" and (len(parts) != 2 or parts[0][1] is not None):
        raise SweepError(f"{where} {key!r}: a well parameter is 'well.<field>' or 'well.<field>[i]'")
    return tuple(parts)


def _check_value(where: str, v: Any) -> Any:
    """A value a TOML file can hold (number, string, boolean or a list of them)."""
    if isinstance(v, bool | str):
        return v
    if isinstance(v, numbers.Integral):
        return int(v)
    if isinstance(v, numbers.Real):
        return _finite(where, v)
    if isinstance(v, list) and v:
        return [_check_value(f"{where}[{i + 1}]", x) for i, x in enumerate(v)]
    raise SweepError(f"{where} must be a number, a string, a boolean or a non-empty list of them, got {v!r}")


@dataclass(frozen=True)
class Parameter:
    """One varied key: a distribution (``distribution`` and its ``args``) or a grid (``grid``)."""

    key: str
    """The key as written in the file (``"mismatch.gain[2]"``)."""
    path: _KeyPath
    """The key parsed into its parts (tables, names and 0-based indices)."""
    distribution: str | None = None
    """"uniform", "normal", "lognormal" or "choice" (None: a grid)."""
    args: tuple[tuple[str, Any], ...] = ()
    """The distribution's arguments as (name, value) pairs (``low``/``high``, ``mean``/``std``, ...)."""
    grid: tuple[Any, ...] | None = None
    """The grid's values (None: a distribution)."""

    def draw(self, rng: np.random.Generator) -> Any:
        """One value of the distribution (one draw of ``rng``)."""
        a = dict(self.args)
        if self.distribution == "uniform":
            return float(rng.uniform(a["low"], a["high"]))
        if self.distribution == "normal":
            return float(rng.normal(a["mean"], a["std"]))
        if self.distribution == "lognormal":
            return float(a["median"] * math.exp(a["sigma"] * rng.standard_normal()))
        values = a["values"]
        return copy.deepcopy(values[int(rng.integers(len(values)))])


def _parameter(data: Any, where: str) -> Parameter:
    """One ``[[vary]]`` table: a key and a grid or a distribution with its parameters."""
    if not isinstance(data, Mapping):
        raise SweepError(f"{where} must be a table, got {data!r}")
    dist = data.get("distribution")
    allowed = {"key", "distribution", "grid"} | ({*DISTRIBUTIONS[dist]} if dist in DISTRIBUTIONS else set())
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise SweepError(f"{where}: unknown key(s) {unknown}; expected {sorted(allowed)}")
    if "key" not in data:
        raise SweepError(f"{where}: missing key(s) ['key']")
    path = _parse_key(data["key"], f"{where}.key")
    if ("distribution" in data) == ("grid" in data):
        raise SweepError(f"{where} ({data['key']}): give exactly one of 'distribution' and 'grid'")
    if "grid" in data:
        grid = data["grid"]
        if not isinstance(grid, list) or not grid:
            raise SweepError(f"{where}.grid must be a non-empty list of values, got {grid!r}")
        return Parameter(
            data["key"], path, grid=tuple(_check_value(f"{where}.grid[{i + 1}]", v) for i, v in enumerate(grid))
        )
    if dist not in DISTRIBUTIONS:
        raise SweepError(f"{where}.distribution must be one of {sorted(DISTRIBUTIONS)}, got {dist!r}")
    return Parameter(data["key"], path, distribution=dist, args=tuple(_distribution_args(data, dist, where).items()))


def _distribution_args(data: Mapping[str, Any], dist: str, where: str) -> dict[str, Any]:
    """The parameters of the distribution ``dist`` in the ``[[vary]]`` table ``data``, checked."""
    missing = sorted(set(DISTRIBUTIONS[dist]) - set(data))
    if missing:
        raise SweepError(f"{where}: a {dist} distribution needs {list(DISTRIBUTIONS[dist])}; missing {missing}")
    if dist == "choice":
        values = data["values"]
        if not isinstance(values, list) or not values:
            raise SweepError(f"{where}.values must be a non-empty list, got {values!r}")
        return {"values": [_check_value(f"{where}.values[{i + 1}]", v) for i, v in enumerate(values)]}
    args = {k: _finite(f"{where}.{k}", data[k]) for k in DISTRIBUTIONS[dist]}
    if dist == "uniform" and not args["low"] < args["high"]:
        raise SweepError(f"{where}: uniform needs low < high, got low = {args['low']:g}, high = {args['high']:g}")
    for k in ("std", "sigma", "median"):
        if k in args and not args[k] > 0:
            raise SweepError(f"{where}.{k} must be > 0, got {args[k]:g}")
    return args


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its index, the values of its varied keys and its scenario (checked)."""

    index: int
    """The run's index i (0-based)."""
    values: dict[str, Any]
    """The value of each varied key in this run."""
    scenario: Scenario
    """The run's scenario, checked by the scenario parser."""
    fingerprint: str
    """Hash of everything the run's results depend on (its scenario document, well, controllers, metrics)."""


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file."""

    name: str
    """The sweep's name (default: the file's name without .toml)."""
    description: str
    """One line on what it shows."""
    source: str
    """Where it comes from (the file), named in every error."""
    scenario_file: str
    """The base scenario's file."""
    base: Mapping[str, Any]
    """The base scenario's TOML document (with the ``[set]`` changes)."""
    base_dir: str
    """The folder a relative well path of the base scenario is resolved in."""
    base_scenario: Scenario
    """The base scenario with the ``[set]`` changes, checked."""
    seed: int
    """Seed of every draw (integer >= 0)."""
    runs: int
    """Number of runs."""
    controllers: tuple[str, ...]
    """The controller kinds of every run."""
    scenario_seed: str
    """The anomalies' seed: "per-run" (drawn for each run) or "scenario" (the base scenario's)."""
    metrics: tuple[tuple[str, Any], ...]
    """The ``[metrics]`` table: Table 3 windows as (name, value) pairs."""
    parameters: tuple[Parameter, ...]
    """The varied keys, in the file's order."""
    fixed: tuple[tuple[str, Any], ...] = ()
    """The ``[set]`` changes as (key, value) pairs."""
    repeat: int = 1
    """Runs in a row at each grid point."""

    @property
    def grid(self) -> list[Parameter]:
        return [p for p in self.parameters if p.grid is not None]

    @property
    def grid_size(self) -> int:
        return math.prod([len(p.grid) for p in self.grid if p.grid is not None])

    def values(self, index: int) -> dict[str, Any]:
        """The varied values of run ``index`` (key -> value, in the file's order)."""
        if isinstance(index, bool) or not isinstance(index, numbers.Integral) or index < 0:
            raise SweepError(f"run index must be an integer >= 0, got {index!r}")
        grid = self.grid
        point = next(
            itertools.islice(itertools.product(*(p.grid for p in grid)), (index // self.repeat) % self.grid_size, None)
        )
        at = dict(zip((p.key for p in grid), point, strict=True))
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(int(index), 0)))
        return {p.key: copy.deepcopy(at[p.key]) if p.grid is not None else p.draw(rng) for p in self.parameters}

    def scenario_seed_of(self, index: int) -> int:
        """The anomalies' seed of run ``index``."""
        if self.scenario_seed == "scenario":
            return self.base_scenario.seed
        return int(np.random.SeedSequence(self.seed, spawn_key=(int(index), 1)).generate_state(1, np.uint32)[0])

    def metrics_spec(self, scenario: Scenario) -> Table3Spec:
        """The Table 3 windows of a run: those of ``waterflood run`` with the sweep's ``[metrics]``."""
        from .master import metrics_spec

        try:
            return dataclasses.replace(metrics_spec(scenario), **dict(self.metrics))
        except (ValueError, TypeError) as exc:
            raise SweepError(f"{self.source}: metrics: {exc}") from None

    def run(self, index: int) -> SweepRun:
        """Run ``index``: its values and its scenario, checked (errors name the file, the run and the field)."""
        values = self.values(index)
        where = f"{self.source}: run {index}"
        doc = copy.deepcopy(dict(self.base))
        doc["seed"] = self.scenario_seed_of(index)
        well_changes = []
        for p in self.parameters:
            if p.path[0][0] == "well":
                well_changes.append((p, values[p.key]))
            else:
                _apply(doc, p.path, values[p.key], p.key, self.base_scenario, where)
        source = f"{where} ({', '.join(f'{k} = {_short(v)}' for k, v in values.items())})" if values else where
        try:
            sc = scenario_from_dict(doc, source=source, base_dir=Path(self.base_dir))
            if well_changes:
                sc = _with_well(sc, well_changes, source)
        except ScenarioError as exc:
            raise SweepError(str(exc)) from None
        spec = self.metrics_spec(sc)
        fp = _fingerprint(
            {
                "scenario": doc,
                "well": sc.well.to_dict(),
                "well_changes": [[p.key, v] for p, v in well_changes],
                "controllers": list(self.controllers),
                "metrics": dataclasses.asdict(spec),
            }
        )
        return SweepRun(index, values, sc, fp)


def _short(v: Any) -> str:
    return f"{v:.6g}" if isinstance(v, float) else json.dumps(v)


def _fingerprint(data: Any) -> str:
    text = json.dumps(data, sort_keys=True, default=repr, allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _base_value(sc: Scenario, table: str, name: str) -> Any:
    """A per-layer value the scenario file left out: the value the parsed base scenario uses."""
    try:
        if table == "mismatch":
            return getattr(sc.mismatch, name)
        if table == "anomalies":
            return getattr(sc.anomalies, name)
        if table.startswith("controllers."):
            return getattr(getattr(sc.controller_config, table.split(".", 1)[1]), name)
    except AttributeError:
        return None
    return None


def _apply(doc: dict[str, Any], path: _KeyPath, value: Any, key: str, base: Scenario, where: str) -> None:
    """Put ``value`` at ``path`` of the scenario document ``doc`` (tables created on the way)."""
    node: Any = doc
    n = base.n_layers
    for depth, (name, index) in enumerate(path):
        last = depth == len(path) - 1
        if not isinstance(node, dict):
            raise SweepError(f"{where}: {key}: {'.'.join(p for p, _ in path[:depth])} is not a table in the scenario")
        if index is None:
            if last:
                node[name] = copy.deepcopy(value)
                return
            node = node.setdefault(name, {})
            continue
        current = node.get(name)
        if current is None:  # left out: the base scenario's value, spread over the layers
            current = _base_value(base, ".".join(p for p, _ in path[:depth]), name)
            if current is None:
                raise SweepError(f"{where}: {key}: the scenario has no {name} to change element {index} of")
        if isinstance(current, tuple):
            current = list(current)
        if isinstance(current, numbers.Real) and not isinstance(current, bool):
            current = [float(current)] * n
        if not isinstance(current, list):
            raise SweepError(f"{where}: {key}: {name} is not a list in the scenario, got {current!r}")
        if index > len(current):
            raise SweepError(f"{where}: {key}: {name} has {len(current)} element(s), no element {index}")
        node[name] = current
        if last:
            current[index - 1] = copy.deepcopy(value)
            return
        node = current[index - 1]


def _with_well(sc: Scenario, changes: Sequence[tuple[Parameter, Any]], source: str) -> Scenario:
    """``sc`` with its well (the design well, and so the plant) changed by the ``well.`` keys ``changes``."""
    well = sc.well
    fields = {f.name for f in dataclasses.fields(well)}
    for p, value in changes:
        (_, _), (name, index) = p.path
        if name not in fields:
            raise SweepError(f"{source}: {p.key}: the well has no parameter {name!r}; expected one of {sorted(fields)}")
        old = getattr(well, name)
        if index is None:
            new = tuple(value) if isinstance(value, list) else value
        else:
            if not isinstance(old, tuple):
                raise SweepError(f"{source}: {p.key}: well.{name} is one number, not one per layer")
            if index > len(old):
                raise SweepError(f"{source}: {p.key}: well.{name} has {len(old)} values, no element {index}")
            new = tuple(value if i == index - 1 else x for i, x in enumerate(old))
        try:
            well = well.replace(**{name: new})
        except (WellParameterError, TypeError, ValueError) as exc:
            raise SweepError(f"{source}: {p.key}: {exc}") from None
    try:
        return sc.replace(well=well)
    except ScenarioError as exc:
        raise SweepError(str(exc)) from None


_TOP = {
    "name", "description", "scenario", "seed", "runs", "repeat", "controllers", "scenario_seed", "set", "metrics",
    "vary",
}  # fmt: skip
_METRIC_KEYS = {f.name for f in dataclasses.fields(Table3Spec)}


def _top_table(data: Any, source: str) -> Mapping[str, Any]:
    """The sweep file as a table of the known top-level keys, with its ``scenario``."""
    if not isinstance(data, Mapping):
        raise SweepError(f"{source} must be a table, got {data!r}")
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise SweepError(f"{source}: unknown key(s) {unknown}; expected {sorted(_TOP)}")
    if "scenario" not in data:
        raise SweepError(f"{source}: missing key(s) ['scenario']")
    return data


def _name_and_description(data: Mapping[str, Any], source: str) -> tuple[str, str]:
    """``name`` (default: the file's name without .toml) and ``description``."""
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise SweepError(f"{source}: name must be a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SweepError(f"{source}: description must be a string, got {description!r}")
    return name, description


def _base_document(data: Mapping[str, Any], source: str, base_dir: Path) -> tuple[Path, dict[str, Any]]:
    """The base scenario's file (a path relative to ``base_dir``, or a shipped scenario's name) and its TOML
    document."""
    scen = data["scenario"]
    if not isinstance(scen, str) or not scen:
        raise SweepError(f"{source}: scenario must be a shipped scenario's name or a path, got {scen!r}")
    rel = base_dir / scen
    try:
        path = find_scenario(rel if rel.exists() else scen)
        return path, read_toml(path)
    except ScenarioError as exc:
        raise SweepError(f"{source}: scenario: {exc}") from None


def _seeds(data: Mapping[str, Any], source: str) -> tuple[int, str]:
    """``seed`` (integer >= 0, default 0) and ``scenario_seed`` ("per-run" or "scenario")."""
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise SweepError(f"{source}: seed must be an integer >= 0, got {seed!r}")
    ss = data.get("scenario_seed", "per-run")
    if ss not in _SCENARIO_SEEDS:
        raise SweepError(f"{source}: scenario_seed must be one of {list(_SCENARIO_SEEDS)}, got {ss!r}")
    return int(seed), ss


def _set_table(data: Mapping[str, Any], source: str) -> Mapping[str, Any]:
    """``[set]``: key = value."""
    fixed = data.get("set", {})
    if not isinstance(fixed, Mapping):
        raise SweepError(f"{source}: set must be a table of key = value, got {fixed!r}")
    return fixed


def _base_scenario(
    doc: dict[str, Any], path: Path, fixed: Mapping[str, Any], source: str
) -> tuple[Scenario, tuple[tuple[str, Any], ...]]:
    """The base scenario of the document ``doc`` of the file ``path``, with the ``[set]`` changes ``fixed`` put
    into ``doc``; those changes as checked (key, value) pairs."""
    try:
        base_sc = scenario_from_dict(doc, source=str(path), base_dir=path.parent)
    except ScenarioError as exc:
        raise SweepError(f"{source}: scenario: {exc}") from None
    fixed_items = []
    for k, v in fixed.items():
        where = f"{source}: set.{k}"
        p = _parse_key(k, where)
        if p[0][0] == "well":
            raise SweepError(f"{where}: a well parameter can only be varied ([[vary]]), not set")
        fixed_items.append((k, _check_value(where, v)))
        _apply(doc, p, fixed_items[-1][1], k, base_sc, where)
    if fixed_items:
        try:
            base_sc = scenario_from_dict(doc, source=f"{source}: scenario {path} with [set]", base_dir=path.parent)
        except ScenarioError as exc:
            raise SweepError(str(exc)) from None
    return base_sc, tuple(fixed_items)


def _controllers(data: Mapping[str, Any], source: str, base: Scenario) -> tuple[str, ...]:
    """``controllers``: distinct registered kinds (default: the base scenario's ``controllers.run``)."""
    ctrl = data.get("controllers", list(base.controllers))
    if (
        not isinstance(ctrl, list)
        or not ctrl
        or any(c not in CONTROLLER_KINDS for c in ctrl)
        or len(set(ctrl)) != len(ctrl)
    ):
        raise SweepError(
            f"{source}: controllers must be a non-empty list of distinct names from {list(CONTROLLER_KINDS)}, "
            f"got {ctrl!r}"
        )
    return tuple(ctrl)


def _metrics(data: Mapping[str, Any], source: str) -> tuple[tuple[str, Any], ...]:
    """``[metrics]``: fields of :class:`~cosim.metrics.Table3Spec` (their values are checked with the base
    scenario, :meth:`Sweep.metrics_spec`)."""
    metrics = data.get("metrics", {})
    if not isinstance(metrics, Mapping):
        raise SweepError(f"{source}: metrics must be a table, got {metrics!r}")
    unknown = sorted(set(metrics) - _METRIC_KEYS)
    if unknown:
        raise SweepError(f"{source}: metrics: unknown key(s) {unknown}; expected {sorted(_METRIC_KEYS)}")
    return tuple(metrics.items())


def _parameters(data: Mapping[str, Any], source: str) -> tuple[Parameter, ...]:
    """``[[vary]]``: each key varied once."""
    vary = data.get("vary", [])
    if not isinstance(vary, list):
        raise SweepError(f"{source}: vary must be a list of [[vary]] tables, got {vary!r}")
    params = tuple(_parameter(v, f"{source}: vary[{i + 1}]") for i, v in enumerate(vary))
    keys = [p.key for p in params]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise SweepError(f"{source}: vary: key(s) {dup} varied more than once")
    return params


def _runs(data: Mapping[str, Any], source: str, params: tuple[Parameter, ...]) -> tuple[int, int]:
    """``repeat`` (>= 1, default 1) and ``runs`` (>= 1, default: the size of the grid times repeat)."""
    grid_size = math.prod([len(p.grid) for p in params if p.grid is not None])
    repeat = data.get("repeat", 1)
    if isinstance(repeat, bool) or not isinstance(repeat, numbers.Integral) or repeat < 1:
        raise SweepError(f"{source}: repeat must be an integer >= 1, got {repeat!r}")
    runs = data.get("runs", grid_size * repeat)
    if isinstance(runs, bool) or not isinstance(runs, numbers.Integral) or runs < 1:
        raise SweepError(f"{source}: runs must be an integer >= 1, got {runs!r}")
    return int(repeat), int(runs)


def sweep_from_dict(data: Mapping[str, Any], source: str = "sweep", base_dir: Path | None = None) -> Sweep:
    """A sweep from a parsed TOML document.

    Parameters
    ----------
    data : mapping
        The document, as :mod:`tomllib` reads it, or a dict of the same tables (the format: the module
        docstring).
    source : str
        Where it comes from, named in every error message.
    base_dir : Path, optional
        Resolves a relative scenario path (default: the working folder).

    Raises
    ------
    SweepError
        Unknown keys (listed), missing keys or invalid values; the message names ``source`` and the field.
        Every run's scenario is checked when it is built (:meth:`Sweep.run`).
    """
    data = _top_table(data, source)
    name, description = _name_and_description(data, source)
    path, doc = _base_document(data, source, base_dir or Path("."))
    seed, scenario_seed = _seeds(data, source)
    fixed = _set_table(data, source)
    base_sc, fixed_items = _base_scenario(doc, path, fixed, source)
    controllers = _controllers(data, source, base_sc)
    metrics = _metrics(data, source)
    params = _parameters(data, source)
    repeat, runs = _runs(data, source, params)
    sweep = Sweep(
        name=name,
        description=description,
        source=source,
        scenario_file=str(path),
        base=doc,
        base_dir=str(path.parent),
        base_scenario=base_sc,
        seed=seed,
        runs=runs,
        controllers=controllers,
        scenario_seed=scenario_seed,
        metrics=metrics,
        parameters=params,
        fixed=fixed_items,
        repeat=repeat,
    )
    sweep.metrics_spec(base_sc)  # the [metrics] values are checked now
    return sweep


def shipped_sweeps() -> dict[str, Path]:
    """The sweeps shipped with the package: ``{name: path}``, sorted by name."""
    return shipped_files("sweeps")


def find_sweep(name_or_path: str | os.PathLike) -> Path:
    """The file of a sweep given by path or by the name of a shipped sweep (a path that exists wins).

    Parameters
    ----------
    name_or_path : str or path
        A sweep file, or the name of a shipped sweep ("mismatch_robustness", "sampling_robustness").

    Raises
    ------
    SweepError
        Neither an existing file nor a shipped sweep's name (the message lists the shipped names).
    """
    shipped = shipped_sweeps()
    found = find_shipped(name_or_path, shipped)
    if found is not None:
        return found
    raise SweepError(
        f"cannot read sweep file {Path(name_or_path)}: No such file or directory, and {str(name_or_path)!r} is not "
        f"a shipped sweep (shipped: {', '.join(shipped) or 'none'})"
    )


def load_sweep(path: str | os.PathLike) -> Sweep:
    """Read and validate a sweep file, given by path or by the name of a shipped sweep.

    Parameters
    ----------
    path : str or path
        A sweep file, or the name of a shipped sweep.

    Raises
    ------
    SweepError
        Missing file, invalid TOML, unknown keys (listed) or invalid values (field, expected, got).
    """
    path = find_sweep(path)
    if path.is_dir():
        raise SweepError(f"cannot read sweep file {path}: it is a folder")
    data = read_toml(path, SweepError, "sweep file")
    return sweep_from_dict(data, source=str(path), base_dir=path.parent)
