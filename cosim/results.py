"""Result files of a scenario run, readable by any tool, and the one description of their columns.

A run writes into its output folder (all files of one run are replaced together, :class:`cosim.fileio.OutputStage`):

``results.csv``
    One table, all controllers in long format (a ``controller`` column), one header row: a plain
    ``pandas.read_csv("results.csv")`` reads it.
``results.parquet``
    The same table. Every field carries its ``unit`` and ``description`` in the Arrow field metadata; the
    run's metadata (without the wall-clock figures) is JSON under the schema metadata key ``waterflood``.
``results.json``
    The sidecar: the run's metadata (scenario as parsed, well, software versions, controllers, fusion
    weights, plant FMU), the unit and description of every column, the list of the run's files, and the
    wall-clock figures (loop times, QP solve times), which are kept out of the data so that two identical
    runs write byte-identical ``results.csv`` and ``results.parquet``.
``table3.csv``
    The Table 3 metrics.

:data:`COLUMNS` documents every column a run can write; ``docs/RESULTS.md`` is generated from it
(:func:`column_table_markdown`).
"""

from __future__ import annotations

import json
import platform
import re
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fmu_plant.variables import variable_table

from .fileio import OutputStage

if TYPE_CHECKING:  # pandas (and the master, which imports it) only where a table is made or read: the size
    # check of a run (estimated_run_memory) runs before any work and must not wait for them
    import pandas as pd

    from .master import RunResult
    from .scenario import Scenario

__all__ = [
    "COLUMNS",
    "FORMAT",
    "MEMORY_LIMIT_BYTES",
    "ColumnSpec",
    "column_table_markdown",
    "combine",
    "describe_column",
    "estimated_columns",
    "estimated_run_memory",
    "read_results",
    "run_metadata",
    "wall_clock_summary",
    "write_results",
]

#: format tag of the files written by :func:`write_results`
FORMAT = "waterflood-cosim results 2"
_PACKAGES = ("waterflood-cosim", "numpy", "scipy", "pandas", "control", "osqp", "fmpy", "pythonfmu", "pyarrow")


# ---------------------------------------------------------------------------------------------------
# the columns
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ColumnSpec:
    """One column (or one family ``name[i]``, i = 1..N the layer or loop) of the results table."""

    name: str
    """Column name; ``[i]`` marks a per-layer (per-loop) family, e.g. ``q[i]``."""
    unit: str
    """Unit (FMI unit names: ``m3/h``, ``MPa``, ``s``, ``1`` for fractions and flags, ``-`` for text)."""
    description: str
    """What it holds (``layer i`` names the layer of a family member)."""
    source: str
    """Who produces it: master, plant, anomalies, sensors (the wave-code link), controller."""
    wall_clock: bool = False
    """A wall-clock figure: kept out of the data rows, summarised in the sidecar (``results.json``)."""


def _layer_family(name: str) -> str:
    return name.replace("[1]", "[i]")


def _plant_columns() -> list[ColumnSpec]:
    cols = []
    for s in variable_table(1):
        desc = s.description.removesuffix(", layer 1") + (", layer i" if s.index is not None else "")
        if s.kind == "output":
            cols.append(ColumnSpec(_layer_family(s.name), s.unit, f"FMU output at t_k: {desc}", "plant"))
        elif s.kind == "parameter" and s.tunable:
            cols.append(
                ColumnSpec(
                    f"par.{_layer_family(s.name)}",
                    s.unit,
                    f"tunable FMU parameter {_layer_family(s.name)} during the sample (a column only for "
                    f"the parameters the scenario disturbs): {desc}",
                    "master",
                )
            )
    return cols


_PID_INFO = (
    ("p[i]", "1", "PID proportional term of loop i (opening fraction)"),
    ("i[i]", "1", "PID integral term of loop i used in this sample, before its update (opening fraction)"),
    ("d[i]", "1", "PID filtered derivative term of loop i (opening fraction)"),
    ("v[i]", "1", "PID output of loop i before the opening limits (opening fraction)"),
    ("sat[i]", "1", "1 if the PID output of loop i was clipped at an opening limit, else 0"),
)
_MPC_INFO = (
    ("qp_status", "1", "OSQP status value of the QP (1 solved, 2 solved inaccurate, other: not solved; 0 closed form)"),
    ("qp_iter", "1", "OSQP iterations of the QP"),
    ("qp_solve_us", "us", "wall time of the QP solve"),
    ("qp_fallback", "1", "1 if the QP was not solved and the closed-form move clipped into the bounds was applied"),
    ("qp_active", "1", "1 if the unconstrained optimum (Eq. 16b) violated a limit (the QP had an active set)"),
    ("u_m[i]", "1", "opening the MPC proposed for loop i (fraction 0..1)"),
    ("du_cf[i]", "1", "first move of the unconstrained closed-form solution (Eq. 16b), loop i"),
    ("err[i]", "m3/h", "MPC prediction error e(k) = y(k) - y~(k|k-1) of loop i (Eq. 18)"),
    ("y_next[i]", "m3/h", "flow of loop i the MPC predicts for the next sample"),
    ("y_end[i]", "m3/h", "flow of loop i the MPC predicts at the end of its prediction horizon"),
)


def _controller_columns() -> list[ColumnSpec]:
    cols: list[ColumnSpec] = []

    def add(prefix: str, table, who: str) -> None:
        for key, unit, desc in table:
            by = "mpc, fusion: " if (prefix, key) == ("", "u_m[i]") else who  # the fusion records u_m too
            cols.append(
                ColumnSpec(f"ctrl.{prefix}{key}", unit, f"{by}{desc}", "controller", wall_clock=key == "qp_solve_us")
            )

    add("", _PID_INFO, "pid: ")
    add("", _MPC_INFO, "mpc: ")
    add("pid.", _PID_INFO, "cascade, fusion (inner loops): ")
    add("mpc.", _MPC_INFO, "cascade, fusion (outer MPC): ")
    add(
        "",
        (
            ("r_c[i]", "m3/h", "inner set-point of loop i, from the MPC's plan"),
            ("u_c[i]", "1", "opening of loop i from the inner PID through the decoupler (fraction 0..1)"),
        ),
        "cascade, fusion: ",
    )
    add("", (("w[i]", "1", "fusion weight of loop i (Eq. 22: u = w u_c + (1 - w) u_m)"),), "fusion: ")
    cols.append(
        ColumnSpec(
            "ctrl.samples",
            "1",
            "controller FMUs only: control samples the FMU has taken, this one included (output samples)",
            "controller",
        )
    )
    return cols


#: every column a run can write, in the order of the documented table
COLUMNS: tuple[ColumnSpec, ...] = (
    ColumnSpec("controller", "-", "controller of the run: pid, mpc, cascade or fusion", "master"),
    ColumnSpec("time", "s", "sampling instant t_k = k te (plus the jitter): outputs read, inputs set", "master"),
    ColumnSpec("r[i]", "m3/h", "flow set-point of layer i at t_k", "master"),
    *[c for c in _plant_columns() if not c.name.startswith("par.")],
    ColumnSpec("u[i]", "1", "nozzle opening command of layer i applied over [t_k, t_k+1) (fraction 0..1)", "master"),
    ColumnSpec("y_meas[i]", "m3/h", "flow of layer i the controller received (after the sampling anomalies)", "master"),
    ColumnSpec(
        "u_cmd[i]",
        "1",
        "opening of layer i the controller commanded at t_k; it reaches the plant io_delay_samples samples later "
        "(a column only when io_delay_samples > 0; otherwise it is u[i])",
        "master",
    ),
    *[c for c in _plant_columns() if c.name.startswith("par.")],
    ColumnSpec("anom.jitter_s", "s", "offset of the sampling instant from k te", "anomalies"),
    ColumnSpec("anom.dropped", "1", "1 if the sample was lost at random (drop_probability)", "anomalies"),
    ColumnSpec("anom.outage", "1", "1 if the sample fell in an outage (configured or a random burst)", "anomalies"),
    ColumnSpec("anom.held", "1", "1 if the controller got no new measurement and held the last one", "anomalies"),
    ColumnSpec("anom.delay_samples", "1", "age of the measurement the controller received, samples", "anomalies"),
    ColumnSpec("anom.noise[i]", "m3/h", "measurement noise added to the flow of layer i", "anomalies"),
    ColumnSpec(
        "beta0",
        "1",
        "ground valve opening applied over [t_k, t_k+1) (fraction 0..1; a column only when the scenario gives the "
        "ground valve a schedule: a download pulses it)",
        "master",
    ),
    ColumnSpec(
        "wh.Q",
        "m3/h",
        "whole-well flow as the wellhead recorder measured it at t_k (its noise and resolution, [wellhead]); NaN "
        "between its samples; a column only with wave codes or a [wellhead] table",
        "sensors",
    ),
    ColumnSpec(
        "wh.P0",
        "MPa",
        "wellhead pressure as the wellhead recorder measured it at t_k; NaN between its samples",
        "sensors",
    ),
    ColumnSpec(
        "wh.held",
        "1",
        "1 if the wellhead recorder lost this sample and holds its last value (the decoder ignores it), 0 if "
        "measured; NaN between its samples",
        "sensors",
    ),
    ColumnSpec(
        "dh.P",
        "MPa",
        "post-valve downhole pressure as the distributor's gauge measured it at t_k ([downhole]); NaN between its "
        "samples; a column only with downloads or a [downhole] table",
        "sensors",
    ),
    ColumnSpec(
        "dh.held",
        "1",
        "1 if the downhole gauge lost this sample and holds its last value, 0 if measured; NaN between its samples",
        "sensors",
    ),
    *_controller_columns(),
)
_BY_NAME = {c.name: c for c in COLUMNS}
_INDEXED = re.compile(r"^(?P<base>.*)\[(?P<i>\d+)\]$")


def describe_column(name: str) -> ColumnSpec | None:
    """The documented column ``name`` (``q[2]`` is the family ``q[i]`` with i = 2), or None if undocumented.

    Parameters
    ----------
    name : str
        A column of the results table.
    """
    if name in _BY_NAME:
        return _BY_NAME[name]
    m = _INDEXED.match(name)
    if m is None:
        return None
    fam = _BY_NAME.get(f"{m.group('base')}[i]")
    if fam is None:
        return None
    i = m.group("i")
    desc = re.sub(r"\b(layer|loop) i\b", rf"\1 {i}", fam.description)
    return ColumnSpec(name, fam.unit, desc, fam.source, fam.wall_clock)


def _column_doc(name: str) -> dict[str, str]:
    spec = describe_column(name)
    if spec is None:  # a test keeps every written column documented
        return {"unit": "", "description": "(undocumented)"}
    return {"unit": spec.unit, "description": spec.description}


def column_table_markdown() -> str:
    """``docs/RESULTS.md``: the column table generated from :data:`COLUMNS` (a test compares the file)."""
    lines = [
        "# Result files",
        "",
        "<!-- generated from cosim/results.py (COLUMNS): python -m cosim.results > docs/RESULTS.md -->",
        "",
        "`waterflood run` writes into its output folder (every file of one run is replaced together):",
        "",
        "| file | what |",
        "|---|---|",
        "| `results.csv` | the results table: all controllers in long format, one header row "
        "(`pandas.read_csv` reads it as it is) |",
        "| `results.parquet` | the same table; each field has `unit` and `description` in its Arrow field "
        "metadata, the run's metadata (without wall-clock figures) is JSON under the schema metadata key "
        "`waterflood` |",
        "| `results.json` | the run's metadata: scenario as parsed, well, software versions, controllers, fusion "
        "weights, plant FMU, io delay, controller FMU or external engine; the unit and description of every "
        "column; the run's files; and the wall-clock figures (loop time, QP solve times) |",
        "| `table3.csv` | the Table 3 metrics of every controller |",
        "| `fig11_12_layer_flows.png`, `fig13_equipment.png` | the plots (unless `--no-plots`) |",
        "",
        "`waterflood wavecode` writes `results.csv`, `results.parquet` and `results.json` likewise (with the sensor "
        "columns below), and:",
        "",
        "| file | what |",
        "|---|---|",
        "| `wavecode.csv` | one row per controller, frame and wellhead signal: the decoded payload, verdict, symbol "
        "errors and rate, bits per minute, transmission time, 32-bit command time, valve travel per bit, square-wave "
        "fidelity (NRMSE, rise time, overshoot), the whole-well flow's spread and the pump efficiency over the frame, "
        "the Fig. 5 limit amplitude (`cosim.wavecode.link.LinkResult.row`) |",
        "| `fig15_16_layer_codes.png`, `fig17_equipment_codes.png` | the layer codes and the measured equipment "
        "signals with the decoded bits |",
        "| `throughput.csv`, `throughput_ladder.csv`, `throughput_amplitude.csv`, `throughput_trials.csv`, "
        "`throughput_ser.png` | with `--search`: per controller the shortest reliable bit period and its bits per "
        "minute, each rung's frame success and symbol error rate, the swing ladder, every trial, and the plot |",
        "",
        "Two runs of the same scenario with the same software write byte-identical `results.csv` and "
        "`results.parquet`: wall-clock figures are not in the data rows but summarised in `results.json` "
        "(`wall_clock`). A column a controller does not produce is empty (NaN) in that controller's rows. "
        "A run with a controller FMU (`--controller-fmu`, or another master with `--engine`) records the FMU's "
        "internals in the same `ctrl.*` columns as the in-process controller (no wall-clock ones), and "
        "`ctrl.samples`; `results.json` then names the FMU, its parameter values and the engine. "
        f'`results.json` has `"format": "{FORMAT}"`.',
        "",
        "## Columns",
        "",
        "`[i]` is the layer (or control loop) 1..N. Units are FMI unit names: `1` is a fraction or a 0/1 flag, "
        "`m3/h/MPa0.5` is (m³/h)/√MPa.",
        "",
        "| column | unit | description | source |",
        "|---|---|---|---|",
    ]
    for c in COLUMNS:
        name = f"`{c.name}`" + (" (wall clock: in `results.json`, not in the data)" if c.wall_clock else "")
        desc = c.description.replace("|", "\\|")  # a | would end the table cell
        lines.append(f"| {name} | {c.unit} | {desc} | {c.source} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------
# memory bound of a run
# ---------------------------------------------------------------------------------------------------
#: largest estimated peak memory of one ``waterflood run`` (the refused runs are listed by the CLI with the
#: longest duration that fits)
MEMORY_LIMIT_BYTES = 4_000_000_000
# Measured (python benchmarks/bench_memory.py): while a controller runs, the master keeps every sample as
# Python lists and dicts, about 105 bytes per column; each finished run is kept as a table of 8-byte floats
# (12 bytes per column with pandas' copies). 3 layers, 10,000 samples: 9.0 kB/sample measured for the fusion
# alone (estimate 9.9), 10.8 kB/sample for all four controllers (estimate 13.0).
_BYTES_PER_COLUMN_RUNNING = 105
_BYTES_PER_COLUMN_KEPT = 12


def estimated_columns(n_layers: int, n_disturbed: int = 0, io_delay: bool = False) -> int:
    """Columns of the widest controller's table (the fusion's) in an N-layer run: 17 + 22 N + disturbed
    parameters, N more with an io delay (``u_cmd[i]``) (a test checks it against real runs).

    Parameters
    ----------
    n_layers : int
        Layers N.
    n_disturbed : int
        Parameters the scenario's disturbances change (one ``par.<name>`` column each).
    io_delay : bool
        The run delays its commands (``io_delay_samples`` > 0).
    """
    return 17 + 22 * n_layers + n_disturbed + (n_layers if io_delay else 0)


def estimated_run_memory(
    n_samples: float, n_controllers: int, n_layers: int, n_disturbed: int = 0, io_delay: bool = False
) -> float:
    """Estimated peak memory of a run, bytes (a float, it may be huge).

    Parameters
    ----------
    n_samples : float
        Samples per controller.
    n_controllers : int
        Controllers of the run (each finished one's table is kept).
    n_layers, n_disturbed, io_delay
        As for :func:`estimated_columns`.
    """
    cols = estimated_columns(n_layers, n_disturbed, io_delay)
    return float(n_samples) * cols * (_BYTES_PER_COLUMN_RUNNING + _BYTES_PER_COLUMN_KEPT * n_controllers)


# ---------------------------------------------------------------------------------------------------
# metadata
# ---------------------------------------------------------------------------------------------------
def _version(pkg: str) -> str:
    try:
        return importlib_metadata.version(pkg)
    except importlib_metadata.PackageNotFoundError:
        return "not installed"


def run_metadata(scenario: Scenario, results: Sequence[RunResult], extra: dict[str, Any] | None = None) -> dict:
    """What produced the results: the scenario (as parsed), well, versions, controllers, weights.

    Only deterministic figures: the wall-clock ones are in :func:`wall_clock_summary`.

    Parameters
    ----------
    scenario : Scenario
        The scenario that was run.
    results : sequence of RunResult
        The runs (:func:`cosim.master.run_scenario`).
    extra : dict, optional
        Further entries (an engine's, a controller FMU's), merged in.
    """
    meta: dict[str, Any] = {
        "format": FORMAT,
        "scenario": scenario.name,
        "scenario_file": Path(scenario.source).name,
        "scenario_toml": scenario.raw,
        "well": Path(scenario.well_file).name,
        "versions": {"python": platform.python_version(), **{p: _version(p) for p in _PACKAGES}},
        "controllers": [r.controller for r in results],
        "io_delay_samples": results[0].io_delay_samples if results else scenario.io_delay_samples,
    }
    fmus = {r.controller: r.meta["controller_fmu"] for r in results if "controller_fmu" in r.meta}
    if fmus:
        meta["controller_fmu"] = fmus
    engines = {r.controller: r.meta["engine"] for r in results if "engine" in r.meta}
    if engines:
        meta["engine"] = engines
    for r in results:
        if r.weights is not None:
            meta["fusion_weights"] = [float(w) for w in r.weights]
    meta.update(extra or {})
    return meta


def _wall_clock_specs(columns) -> list[tuple[str, ColumnSpec]]:
    """The wall-clock columns among ``columns`` with their documentation."""
    return [(c, spec) for c in columns if (spec := describe_column(c)) is not None and spec.wall_clock]


def _wall_clock_columns(columns) -> list[str]:
    return [c for c, _ in _wall_clock_specs(columns)]


def wall_clock_summary(results: Sequence[RunResult]) -> dict:
    """Wall-clock figures of the runs: loop time per controller, s, and each wall-clock column's statistics.

    Parameters
    ----------
    results : sequence of RunResult
        The runs (:func:`cosim.master.run_scenario`).
    """
    out: dict[str, Any] = {"loop_s": {r.controller: round(r.wall_s, 6) for r in results}, "columns": {}}
    for r in results:
        for c, spec in _wall_clock_specs(r.table.columns):
            x = r.table[c].to_numpy(dtype=float)
            x = x[np.isfinite(x)]
            if x.size:
                out["columns"].setdefault(c, {})[r.controller] = {
                    "unit": spec.unit,
                    "median": float(np.median(x)),
                    "p95": float(np.percentile(x, 95)),
                    "max": float(x.max()),
                    "total": float(x.sum()),
                }
    return out


# ---------------------------------------------------------------------------------------------------
# writing and reading
# ---------------------------------------------------------------------------------------------------
def combine(results: Sequence[RunResult]) -> pd.DataFrame:
    """All runs in one table with a ``controller`` column (columns a controller lacks are empty).

    Wall-clock columns are left out (they are summarised in the metadata).

    Parameters
    ----------
    results : sequence of RunResult
        The runs (:func:`cosim.master.run_scenario`).
    """
    import pandas as pd

    frames = [
        r.table.drop(columns=_wall_clock_columns(r.table.columns)).assign(controller=r.controller) for r in results
    ]
    df = pd.concat(frames, ignore_index=True, sort=False)
    cols = ["controller", *[c for c in df.columns if c != "controller"]]
    return df[cols]


_CSV_SPECIAL = re.compile(r'[,"\r\n]')  # a field with one of these is quoted (csv.QUOTE_MINIMAL)


def _write_csv(df: pd.DataFrame, f: Any) -> None:
    """``df.to_csv(f, index=False)``, the same text (a test compares the bytes), in half the time for a run's
    table: every float column formatted as pandas formats it, the shortest repr that reads back to the same
    number (Python's ``repr``; NaN an empty field), the rows joined by plain string joins. Any other column is
    formatted with ``str`` while no value needs quoting; a table with anything else (a value or a name that
    needs quoting, a missing text value, another dtype) is written by pandas itself."""
    import os

    names = [str(c) for c in df.columns]
    cols: list[list[str]] = []
    for name, (_, col) in zip(names, df.items(), strict=True):
        v = col.to_numpy()
        if v.dtype == np.float64:
            texts = [repr(x) for x in v.tolist()]
            if np.isnan(v).any():
                texts = ["" if x != x else t for x, t in zip(v.tolist(), texts, strict=True)]  # NaN: na_rep ""
            cols.append(texts)
        elif v.dtype == object and all(type(x) is str for x in v.tolist()):
            cols.append(v.tolist())
        else:
            df.to_csv(f, index=False)
            return
        if any(_CSV_SPECIAL.search(t) for t in (name, *cols[-1])) or not name:
            df.to_csv(f, index=False)
            return
    if not cols or (len(cols) == 1 and "" in cols[0]):  # one empty field alone on a row: pandas quotes it
        df.to_csv(f, index=False)
        return
    nl = os.linesep  # pandas' line terminator
    f.write(",".join(names) + nl)
    f.write("".join(",".join(row) + nl for row in zip(*cols, strict=True)))


def _arrow_table(df: pd.DataFrame, meta_json: str):
    import pyarrow as pa

    table = pa.Table.from_pandas(df, preserve_index=False)
    fields = []
    for f in table.schema:
        doc = _column_doc(f.name)
        fields.append(f.with_metadata({b"unit": doc["unit"].encode(), b"description": doc["description"].encode()}))
    schema = pa.schema(fields, metadata={**(table.schema.metadata or {}), b"waterflood": meta_json.encode()})
    return table.cast(schema)


def write_results(
    out: str | Path | OutputStage,
    scenario: Scenario,
    results: Sequence[RunResult],
    table3: pd.DataFrame | None = None,
    csv: bool = True,
    parquet: bool = True,
    extra_meta: dict[str, Any] | None = None,
) -> list[Path]:
    """Write ``results.csv``, ``results.parquet``, ``results.json`` and ``table3.csv``; return their paths.

    Parameters
    ----------
    out : path or OutputStage
        The output folder: the files are written into a stage and moved there together. Or an open
        :class:`~cosim.fileio.OutputStage` (with ``manifest="results.json"``) that holds further files of the
        run (plots, written before this call so that the sidecar lists them); the caller commits it, and
        the returned paths exist after that.
    scenario : Scenario
        The scenario that was run.
    results : sequence of RunResult
        The runs (:func:`cosim.master.run_scenario`).
    table3 : pandas.DataFrame, optional
        The Table 3 metrics (:func:`cosim.metrics.table3`), written as ``table3.csv``.
    csv : bool
        Write ``results.csv``.
    parquet : bool
        Write ``results.parquet``.
    extra_meta : dict, optional
        Further metadata (:func:`run_metadata`'s ``extra``).
    """
    if not isinstance(out, OutputStage):
        with OutputStage(out, manifest="results.json") as stage:
            write_results(stage, scenario, results, table3, csv, parquet, extra_meta)
            return stage.commit()
    stage = out
    df = combine(results)
    meta = run_metadata(scenario, results, extra_meta)
    meta_json = json.dumps(meta, default=str, sort_keys=True)
    if csv:
        with open(stage.path("results.csv"), "w", encoding="utf-8", newline="") as f:
            _write_csv(df, f)
    if parquet:
        import pyarrow.parquet as pq

        pq.write_table(_arrow_table(df, meta_json), stage.path("results.parquet"))
    if table3 is not None:
        table3.to_csv(stage.path("table3.csv"), float_format="%.6g")
    sidecar = stage.path("results.json")
    side = {
        **meta,
        "files": list(stage.names),
        "columns": {c: _column_doc(c) for c in df.columns},
        "wall_clock": wall_clock_summary(results),
    }
    sidecar.write_text(json.dumps(side, default=str, indent=1) + "\n", "utf-8")
    return stage.targets()


def read_results(path: str | Path) -> tuple[pd.DataFrame, dict]:
    """Read a run's table and metadata back: ``results.parquet``, ``results.csv`` or the folder holding them.

    For the CSV the metadata is the sidecar ``results.json`` next to it (empty if there is none); for the
    Parquet file it is the schema metadata (no wall-clock figures).

    Parameters
    ----------
    path : str or Path
        ``results.parquet``, ``results.csv``, or the folder (its Parquet file if there is one).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "results.parquet" if (path / "results.parquet").is_file() else path / "results.csv"
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        raw = (table.schema.metadata or {}).get(b"waterflood")
        return table.to_pandas(), json.loads(raw.decode()) if raw else {}
    import pandas as pd

    sidecar = path.with_name("results.json")
    meta = json.loads(sidecar.read_text(encoding="utf-8")) if sidecar.is_file() else {}
    return pd.read_csv(path), meta


if __name__ == "__main__":  # python -m cosim.results > docs/RESULTS.md
    print(column_table_markdown(), end="")
