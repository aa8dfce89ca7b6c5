"""Result files of a scenario run: one table (all controllers, long format) as CSV and Parquet, with the
scenario and the software versions in the metadata, plus the Table 3 metrics. Every file is written to a
temporary name and renamed, so it is complete or absent.
"""

from __future__ import annotations

import contextlib
import json
import platform
from collections.abc import Sequence
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import pandas as pd

from .fileio import atomic_path
from .master import RunResult
from .scenario import Scenario

__all__ = ["combine", "read_results", "run_metadata", "write_results"]

_PACKAGES = ("waterflood-cosim", "numpy", "scipy", "pandas", "control", "osqp", "fmpy", "pythonfmu", "pyarrow")


def _version(pkg: str) -> str:
    try:
        return importlib_metadata.version(pkg)
    except importlib_metadata.PackageNotFoundError:
        return "not installed"


def run_metadata(scenario: Scenario, results: Sequence[RunResult], extra: dict[str, Any] | None = None) -> dict:
    """What produced the results: the scenario (as parsed), versions, weights, wall times."""
    meta = {
        "scenario": scenario.name,
        "scenario_file": Path(scenario.source).name,
        "scenario_toml": scenario.raw,
        "well": Path(scenario.well_file).name,
        "versions": {"python": platform.python_version(), **{p: _version(p) for p in _PACKAGES}},
        "controllers": [r.controller for r in results],
        "wall_s": {r.controller: round(r.wall_s, 4) for r in results},
    }
    for r in results:
        if r.weights is not None:
            meta["fusion_weights"] = [float(w) for w in r.weights]
    meta.update(extra or {})
    return meta


def combine(results: Sequence[RunResult]) -> pd.DataFrame:
    """All runs in one table with a ``controller`` column (columns a controller lacks are empty)."""
    frames = [r.table.assign(controller=r.controller) for r in results]
    df = pd.concat(frames, ignore_index=True, sort=False)
    cols = ["controller", *[c for c in df.columns if c != "controller"]]
    return df[cols]


def write_results(
    out_dir: str | Path,
    scenario: Scenario,
    results: Sequence[RunResult],
    table3: pd.DataFrame | None = None,
    csv: bool = True,
    parquet: bool = True,
    extra_meta: dict[str, Any] | None = None,
) -> list[Path]:
    """Write ``results.csv`` (metadata as ``#`` header lines), ``results.parquet`` (metadata in the schema) and
    ``table3.csv``; returns the written paths."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    df = combine(results)
    meta = run_metadata(scenario, results, extra_meta)
    meta_json = json.dumps(meta, default=str)
    targets = ([out / "results.csv"] if csv else []) + ([out / "results.parquet"] if parquet else [])
    targets += [out / "table3.csv"] if table3 is not None else []
    # all files are written to temporary names first and renamed together at the end: a failure anywhere
    # leaves every previous file as it was and no new one
    with contextlib.ExitStack() as stack:
        tmp = {t.name: stack.enter_context(atomic_path(t)) for t in targets}
        if csv:
            with open(tmp["results.csv"], "w", encoding="utf-8", newline="") as f:
                f.write(f"# waterflood-cosim results; metadata (JSON): {meta_json}\n")
                df.to_csv(f, index=False)
        if parquet:
            table = pa.Table.from_pandas(df, preserve_index=False)
            table = table.replace_schema_metadata({**(table.schema.metadata or {}), b"waterflood": meta_json.encode()})
            pq.write_table(table, tmp["results.parquet"])
        if table3 is not None:
            table3.to_csv(tmp["table3.csv"], float_format="%.6g")
    return targets


def read_results(path: str | Path) -> tuple[pd.DataFrame, dict]:
    """Read ``results.csv`` or ``results.parquet`` back: (table, metadata)."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        meta = json.loads(table.schema.metadata[b"waterflood"].decode())
        return table.to_pandas(), meta
    with open(path, encoding="utf-8") as f:
        first = f.readline()
    meta = json.loads(first.split("metadata (JSON): ", 1)[1])
    return pd.read_csv(path, comment=None, skiprows=1), meta
