"""The parser: one reader per section of a scenario file. It checks the file's shape (tables, lists, keys, the
words "well", "optimal", "Pm") and fills the dataclasses, which check the values; nothing is computed here."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from collections.abc import Set as AbstractSet
from pathlib import Path
from typing import Any

from controllers.config import SETTINGS_PARTS, WEIGHT_RULES, ControllerConfig
from controllers.exceptions import ControllerSettingsError
from controllers.registry import CONTROLLER_KINDS
from fmu_plant.exceptions import WellParameterError
from fmu_plant.params import WellParams, find_well, load_well

from ..exceptions import ScenarioError
from ..wavecode.config import decoder_from_data, downhole_from_data, throughput_from_data, wellhead_from_data
from ..wavecode.schedule import wavecode_from_dict, wavecode_tables_from_data
from ._scenario import Scenario
from ._schedules import Change, Ramp, SetpointSchedule, Square, Step
from ._sections import MISMATCH_FIELDS, Anomalies, Disturbance, Mismatch, Outage, Outputs
from ._values import located

__all__ = ["scenario_from_dict"]

_TOP = {
    "name", "description", "well", "reference", "te_s", "duration_s", "seed", "io_delay_samples", "controllers",
    "initial", "setpoints", "disturbances", "anomalies", "mismatch", "outputs",
    "wavecode", "ground_valve", "wellhead", "downhole", "decoder", "throughput",
}  # fmt: skip

_CHANGE_KEYS: dict[str, tuple[AbstractSet[str], type[Step | Ramp | Square]]] = {
    "step": ({"type", "t_s", "value"}, Step),
    "ramp": ({"type", "t_s", "duration_s", "value"}, Ramp),
    "square": ({"type", "t_s", "end_s", "period_s", "low", "high", "duty", "first"}, Square),
}
"""Each change type but "wavecode" (its own reader): the keys of its table and its class."""

_ANOMALY_KEYS = {f.name for f in dataclasses.fields(Anomalies)}

_LINK_READERS = (
    ("wellhead", wellhead_from_data),
    ("downhole", downhole_from_data),
    ("decoder", decoder_from_data),
    ("throughput", throughput_from_data),
)
"""The wave-code link's tables and their readers (cosim.wavecode.config)."""


def _table(
    data: Any, where: str, keys: AbstractSet[str], required: AbstractSet[str] = frozenset()
) -> Mapping[str, Any]:
    """``data`` as a table with only ``keys``, ``required`` among them."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{where} must be a table, got {data!r}")
    unknown = sorted(set(data) - keys)
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {unknown}; expected {sorted(keys)}")
    missing = sorted(set(required) - set(data))
    if missing:
        raise ScenarioError(f"{where}: missing key(s) {missing}")
    return data


def _list(data: Any) -> Any:
    """TOML arrays as tuples (what the dataclasses hold); anything else as it is, for them to reject."""
    return tuple(data) if isinstance(data, list) else data


def _top_level(top: Mapping[str, Any], source: str, base_dir: Path) -> dict[str, Any]:
    """The top-level keys: the well file (read here), name, description, reference, te_s, duration_s, seed,
    io_delay_samples."""
    well_file = top["well"]
    if not isinstance(well_file, str):
        raise ScenarioError(f"{source}: well must be a path string, got {well_file!r}")
    try:
        well_path = find_well(well_file, base_dir)
        well = load_well(well_path)
    except WellParameterError as exc:
        raise ScenarioError(f"{source}: well: {exc}") from None
    return {
        "name": top.get("name", Path(source).stem),
        "description": top.get("description", ""),
        "reference": top.get("reference"),
        "well_file": str(well_path),
        "well": well,
        "te_s": top["te_s"],
        "duration_s": top["duration_s"],
        "seed": top.get("seed", 0),
        "io_delay_samples": top.get("io_delay_samples", 0),
    }


def _refuse_converted_items(settings: Mapping[str, Any], where: str) -> None:
    """Per-loop lists of the controller settings hold numbers: a boolean or a quoted number in one (``true``,
    ``"2.75"``) would be converted silently further on, so it is refused here by name and index."""
    for part, table in settings.items():
        if not isinstance(table, Mapping):
            continue
        for key, value in table.items():
            if not isinstance(value, list):
                continue
            for i, item in enumerate(value):
                bad = isinstance(item, bool)
                if isinstance(item, str):
                    try:
                        float(item)
                        bad = True
                    except ValueError:
                        pass
                if bad:
                    raise ScenarioError(
                        f"{where}.{part}.{key}[{i + 1}]: must be a number, got {item!r} "
                        f"({'a boolean' if isinstance(item, bool) else 'a string'})"
                    )


def _controllers(data: Any, where: str, n_layers: int) -> dict[str, Any]:
    """``[controllers]``: which controllers run (default: every registered kind) and their settings tables
    (per-loop defaults for ``n_layers`` loops)."""
    ctrl = dict(_table(data, where, {"run", *SETTINGS_PARTS}))
    kinds = _list(ctrl.pop("run", list(CONTROLLER_KINDS)))
    settings = {k: dict(v) if isinstance(v, Mapping) else v for k, v in ctrl.items()}
    fusion_weights = "fixed"
    if isinstance(settings.get("fusion"), dict) and settings["fusion"].get("weights") in WEIGHT_RULES:
        fusion_weights = settings["fusion"].pop("weights")
    total_flow_min_at = None
    if isinstance(settings.get("mpc"), dict) and settings["mpc"].get("total_flow_min") == "Pm":
        total_flow_min_at = "Pm"  # kept as the word: the flow is worked out where the model is built
        del settings["mpc"]["total_flow_min"]
    _refuse_converted_items(settings, where)
    try:
        config = ControllerConfig.from_dict(settings, where=where, n_loops=n_layers)
    except ControllerSettingsError as exc:
        raise ScenarioError(str(exc)) from None
    return {
        "controllers": kinds,
        "controller_config": config,
        "fusion_weights": fusion_weights,
        "total_flow_min_at": total_flow_min_at,
    }


def _initial(data: Any, where: str, well: WellParams) -> dict[str, Any]:
    """``[initial]``: nozzle openings ("well": the well's own) and ground valve at t = 0."""
    init = _table(data, where, {"openings", "ground_valve"})
    openings = init.get("openings", "well")
    if isinstance(openings, str):
        if openings != "well":
            raise ScenarioError(f'{where}.openings must be "well" or {well.n_layers} openings, got {openings!r}')
        openings = well.beta_init
    return {"initial_openings": _list(openings), "ground_valve": init.get("ground_valve", well.beta0_init)}


def _setpoints(data: Any, source: str) -> Any:
    """``[[setpoints]]``: one schedule per layer (their number is checked by :class:`Scenario`)."""
    if not isinstance(data, list):
        return data  # not a list of tables: Scenario reports it with the number of layers it needs
    return tuple(_schedule(s, f"{source}: setpoints[{i + 1}]") for i, s in enumerate(data))


def _schedule(data: Any, where: str) -> SetpointSchedule:
    """One ``[[setpoints]]`` table: ``initial`` and its ``changes``."""
    d = _table(data, where, {"initial", "changes"}, {"initial"})
    changes = _changes(d, where)
    with located(where):
        return SetpointSchedule(d["initial"], changes)


def _changes(table: Mapping[str, Any], where: str) -> tuple[Change, ...]:
    """The ``changes`` list of a schedule's table (default: none)."""
    raw = table.get("changes", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}.changes must be a list of tables, got {raw!r}")
    return tuple(_change(ch, f"{where}.changes[{j + 1}]") for j, ch in enumerate(raw))


def _change(ch: Any, where: str) -> Change:
    """One change: a table with its ``type`` and that type's keys."""
    if not isinstance(ch, Mapping) or "type" not in ch:
        raise ScenarioError(f"{where} must be a table with a 'type', got {ch!r}")
    types = sorted([*_CHANGE_KEYS, "wavecode"])
    if not isinstance(ch["type"], str) or ch["type"] not in types:
        raise ScenarioError(f"{where}: unknown type {ch['type']!r}; expected one of {types}")
    if ch["type"] == "wavecode":
        return wavecode_from_dict(ch, where)  # its own reader checks every key and names the field
    keys, cls = _CHANGE_KEYS[ch["type"]]
    _table(ch, where, keys, keys - {"duty", "first"})
    with located(where):
        return cls(**{k: v for k, v in ch.items() if k != "type"})


def _with_wavecode_tables(setpoints: Any, data: Any, n_layers: int, source: str) -> Any:
    """The ``[wavecode]`` table(s) put into their layers' set-point changes, in time order (after the changes
    that start at the same instant)."""
    if data is None or not isinstance(setpoints, tuple) or len(setpoints) != n_layers:
        return setpoints  # no tables, or set-points that Scenario reports
    where = f"{source}: wavecode"
    out = list(setpoints)
    for layer, code in wavecode_tables_from_data(data, n_layers, where):
        s = out[layer - 1]
        k = sum(1 for ch in s.changes if ch.t_s <= code.t_s)
        with located(f"{source}: setpoints[{layer}]"):
            out[layer - 1] = SetpointSchedule(s.initial, (*s.changes[:k], code, *s.changes[k:]))
    return tuple(out)


def _ground_valve(data: Any, where: str) -> tuple[Change, ...]:
    """``[ground_valve]``: the changes of the ground valve opening (Scenario checks order and range)."""
    return _changes(_table(data, where, {"changes"}), where)


def _link_tables(top: Mapping[str, Any], source: str) -> dict[str, Any]:
    """``[wellhead]``, ``[downhole]``, ``[decoder]``, ``[throughput]`` (cosim.wavecode.config)."""
    return {key: reader(top[key], f"{source}: {key}") for key, reader in _LINK_READERS if key in top}


def _disturbances(data: Any, where: str) -> tuple[Disturbance, ...]:
    """``[[disturbances]]``, in the file's order (:class:`Scenario` sorts them by time)."""
    if not isinstance(data, list):
        raise ScenarioError(f"{where} must be a list of tables, got {data!r}")
    out = []
    for j, d in enumerate(data):
        w = f"{where}[{j + 1}]"
        dd = _table(d, w, {"t_s", "parameter", "value", "scale", "ramp_s"}, {"t_s", "parameter"})
        with located(w):
            out.append(Disturbance(**dd))
    return tuple(out)


def _anomalies(data: Any, where: str) -> Anomalies:
    """``[anomalies]``."""
    an = dict(_table(data, where, _ANOMALY_KEYS))
    raw = an.get("outages", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}.outages must be a list of {{t_s, duration_s}} tables, got {raw!r}")
    outages = []
    for j, o in enumerate(raw):
        w = f"{where}.outages[{j + 1}]"
        oo = _table(o, w, {"t_s", "duration_s"}, {"t_s", "duration_s"})
        with located(w):
            outages.append(Outage(**oo))
    an["outages"] = tuple(outages)
    with located(where):
        return Anomalies(**{k: _list(v) for k, v in an.items()})


def _mismatch(data: Any, where: str) -> Mismatch:
    """``[mismatch]``."""
    mm = _table(data, where, set(MISMATCH_FIELDS))
    with located(where):
        return Mismatch(**{k: _list(v) for k, v in mm.items()})


def _outputs(data: Any, where: str, name: Any) -> Outputs:
    """``[outputs]`` (default folder: ``results/<name>``)."""
    out: dict[str, Any] = {"dir": f"results/{name}"}
    out.update(_table(data, where, {"dir", "csv", "parquet", "plots"}))
    with located(where):
        return Outputs(**out)


def _check_inside_run(scenario: Scenario, disturbances: tuple[Disturbance, ...]) -> None:
    """A file's own ``disturbances`` (in the file's order) start, and its wave codes end, inside its run (a
    shortened copy, a :meth:`Scenario.replace`, may cut them)."""
    source, duration = scenario.source, scenario.duration_s
    for j, d in enumerate(disturbances):
        if d.t_s >= duration:
            raise ScenarioError(
                f"{source}: disturbances[{j + 1}].t_s must be inside the run (before duration_s = "
                f"{duration:g} s), got {d.t_s:g}"
            )
    for site in scenario.wave_codes:
        if site.code.end_s > duration + 1e-9:
            raise ScenarioError(
                f"{source}: {site.where} lasts until {site.code.end_s:g} s ({site.code.n_bits} bits of "
                f"{site.code.Ts_s:g} s): it must end inside the run (duration_s = {duration:g} s)"
            )


def scenario_from_dict(data: Mapping[str, Any], source: str = "scenario", base_dir: Path | None = None) -> Scenario:
    """A scenario from a parsed TOML document.

    Parameters
    ----------
    data : mapping
        The document, as :mod:`tomllib` reads it (the format: :mod:`cosim.scenario`).
    source : str
        Where it comes from, named in every error message (the file's path).
    base_dir : Path, optional
        Resolves a relative well path (default: the working folder).

    Notes
    -----
    Each section has its reader; the values are checked by the dataclasses they fill and the relations
    between sections by :class:`Scenario`. Nothing is computed here: what a run derives from the scenario
    (the design model, the settings in use) is in :mod:`cosim.design`.

    Raises
    ------
    ScenarioError
        Unknown keys (listed), missing keys or invalid values; the message names ``source`` and the field.
    """
    top = _table(data, source, _TOP, {"well", "te_s", "duration_s", "setpoints"})
    fields = _top_level(top, source, base_dir or Path("."))
    well = fields["well"]
    fields |= _controllers(top.get("controllers", {}), f"{source}: controllers", well.n_layers)
    fields |= _initial(top.get("initial", {}), f"{source}: initial", well)
    fields["setpoints"] = _with_wavecode_tables(
        _setpoints(top["setpoints"], source), top.get("wavecode"), well.n_layers, source
    )
    fields["ground_valve_changes"] = _ground_valve(top.get("ground_valve", {}), f"{source}: ground_valve")
    fields |= _link_tables(top, source)
    fields["disturbances"] = _disturbances(top.get("disturbances", []), f"{source}: disturbances")
    fields["anomalies"] = _anomalies(top.get("anomalies", {}), f"{source}: anomalies")
    fields["mismatch"] = _mismatch(top.get("mismatch", {}), f"{source}: mismatch")
    fields["outputs"] = _outputs(top.get("outputs", {}), f"{source}: outputs", fields["name"])
    scenario = Scenario(source=source, raw=data, **fields)
    _check_inside_run(scenario, fields["disturbances"])
    return scenario
