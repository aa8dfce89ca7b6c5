"""The command ``sweep``: many runs of a scenario over distributions or grids of its values, on a local pool or
Dask; a rerun continues an interrupted sweep."""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ._errors import CliError
from ._options import check_fmu, check_out_dir, check_run_size
from ._outcome import Outcome
from ._progress import sweep_progress

if TYPE_CHECKING:
    from ..sweep_config import Sweep

__all__ = ["cmd_sweep"]

_DASK_ADDRESS = re.compile(r"^(tcp|tls|ws|wss)://[^\s/:]+:\d{1,5}$")


def _check_pool(args: argparse.Namespace) -> None:
    """``--workers`` and ``--dask``."""
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be an integer >= 1, got {args.workers}")
    if args.dask is not None and args.dask != "local":
        if not _DASK_ADDRESS.match(args.dask):
            raise CliError(f"--dask must be 'local' or a scheduler address such as tcp://HOST:8786, got {args.dask!r}")
        if args.workers is not None:
            raise CliError(
                "--workers sets the processes of the local pool or of --dask local; a running scheduler "
                "has its own workers"
            )
    if args.dask is not None:
        import importlib.util

        if importlib.util.find_spec("distributed") is None:
            raise CliError("--dask needs dask.distributed: pip install 'waterflood-cosim[dask]'")


def _check_sweep(args: argparse.Namespace, outcome: Outcome) -> tuple[Sweep, int, Path | None, Path]:
    """Every option of ``sweep``, cheap checks first: the sweep, its number of runs, the plant FMU, the folder."""
    from ..sweep_config import load_sweep

    sw = load_sweep(args.sweep)
    if args.runs is not None and args.runs < 1:
        raise CliError(f"--runs must be an integer >= 1, got {args.runs}")
    runs = sw.runs if args.runs is None else args.runs
    _check_pool(args)
    base = sw.base_scenario
    check_run_size(base, list(sw.controllers), f"duration_s of {sw.source}:")
    fmu = check_fmu(Path(args.fmu), base.n_layers, "--fmu") if args.fmu else None
    out = check_out_dir(Path(args.out), "--out")
    outcome.out = out
    return sw, runs, fmu, out


def _print_plan(args: argparse.Namespace, sw: Sweep, runs: int, fmu: Path | None) -> None:
    workers = args.workers or (os.cpu_count() or 1)
    where = (
        f"Dask scheduler {args.dask}"
        if args.dask not in (None, "local")
        else f"{'a Dask LocalCluster' if args.dask else 'a local pool'} of {workers} process(es)"
    )
    print(
        f"sweep {sw.name}: {runs} run(s) of {sw.base_scenario.name} ({', '.join(sw.controllers)}; "
        f"{', '.join(p.key for p in sw.parameters) or 'nothing'} varied), plant "
        f"{'in-process' if fmu is None else fmu}, on {where}",
        flush=True,
    )


def cmd_sweep(args: argparse.Namespace, outcome: Outcome) -> int:
    """``waterflood sweep``: the runs of a sweep, their files, the summary, the spread of the metrics."""
    sw, runs, fmu, out = _check_sweep(args, outcome)

    # --- the work ------------------------------------------------------------------------------------
    from ..report import format_spread
    from ..sweep import SweepProgress, run_sweep

    _print_plan(args, sw, runs, fmu)
    state = SweepProgress(out=out, total=runs)
    outcome.sweep = state
    progress = sweep_progress(not args.no_progress and sys.stderr.isatty(), sw.name)
    try:
        run_sweep(
            sw,
            out,
            runs=runs,
            workers=args.workers,
            dask=args.dask,
            fmu=fmu,
            progress=progress,
            state=state,
            plots=not args.no_plots,
        )
    except OSError as exc:
        raise CliError(f"cannot write the sweep's files into {out}: {exc}") from None
    if state.skipped:
        print(f"{state.skipped} run(s) were already done (their files are complete), {state.new} run now")
    sp = state.spread
    if sp is not None and len(sp):
        print("\n" + format_spread(sp, state.total))
    print("\n" + "\n".join(f"wrote {p}" for p in sorted(state.outputs, key=lambda p: p.suffix == ".png")))
    print(f"run files: {out / 'runs'}")
    return 0
