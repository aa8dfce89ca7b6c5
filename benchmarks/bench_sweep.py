"""Runs per minute of `waterflood sweep` on a local pool (1 and 2 workers) and a 2-worker Dask LocalCluster, and
the overhead of the sweep machinery against the bare runs.

The sweep: ``--runs`` runs of the paper's flow-control scenario shortened to ``--duration`` s, every
controller, the gain of each layer's nozzle drawn at random, the paper's own fixed fusion weights (so no run
computes optimal weights and the bare runs do the same work). Figures printed:

* runs per minute of each executor (wall time of ``run_sweep`` from the call to the summary written, executor
  start-up included) and the speed-up against one worker (goal: >= 1.7x with 2 workers on 2 free cores);
* the bare runs: ``run_scenario`` of the same scenarios in this process, one after the other;
* the overhead of the sweep machinery per run, against a bare run: in the worker (Table 3 metrics and the
  Parquet bytes: the worker's wall time per run minus the bare run), and in all (one worker's sweep wall time
  minus the bare total, per run; this includes the pool's start-up, the client's file writes and the summary).
  Goal: < 10 % of a run.

The machine's load average is printed with the figures: on a shared machine the ratios are what count.

    python benchmarks/bench_sweep.py [--runs 12] [--duration 600] [--fmu build/LayeredInjectionWell.fmu]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import textwrap
import time
from pathlib import Path


def _sweep_file(folder: Path, runs: int, duration: float) -> Path:
    path = folder / "bench.toml"
    body = f"""
        scenario = "paper_flow_control"
        seed = 99
        runs = {runs}
        controllers = ["pid", "mpc", "cascade", "fusion"]
        [set]
        duration_s = {duration}
        "controllers.fusion.weights" = [0.625, 0.57, 0.25]
    """
    for j in (1, 2, 3):
        body += f"""
        [[vary]]
        key = "mismatch.gain[{j}]"
        distribution = "uniform"
        low = 0.9
        high = 1.1
        """
    path.write_text(textwrap.dedent(body), encoding="utf-8")
    return path


def main() -> None:
    from cosim.master import run_scenario
    from cosim.sweep import run_sweep
    from cosim.sweep_config import load_sweep

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--duration", type=float, default=600.0, help="s, at least 600 (the disturbances)")
    ap.add_argument("--fmu", default=None, help="the plant FMU (default: the in-process plant)")
    ap.add_argument("--no-dask", action="store_true", help="skip the LocalCluster")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        tmp = Path(tmp)
        sw = load_sweep(_sweep_file(tmp, args.runs, args.duration))
        scenarios = [sw.run(i).scenario for i in range(args.runs)]
        print(
            f"{args.runs} runs of {sw.base_scenario.name}, {args.duration:g} s, {len(sw.controllers)} controllers, "
            f"plant {'in-process' if args.fmu is None else args.fmu}; load average {os.getloadavg()[0]:.1f} "
            f"on {os.cpu_count()} cores"
        )

        t = time.perf_counter()
        for sc in scenarios:
            run_scenario(sc, list(sw.controllers), fmu=args.fmu)
        bare = time.perf_counter() - t
        print(f"bare run_scenario, one process:   {bare:7.2f} s  {60 * args.runs / bare:6.1f} runs/min")

        rows = {}
        for label, workers, dask in (
            ("local pool, 1 worker", 1, None),
            ("local pool, 2 workers", 2, None),
            ("Dask LocalCluster, 2 workers", 2, "local"),
        ):
            if dask and args.no_dask:
                continue
            t = time.perf_counter()
            state = run_sweep(
                sw,
                tmp / label.replace(" ", "_").replace(",", ""),
                workers=workers,
                dask=dask,
                fmu=args.fmu,
                plots=False,
            )
            wall = time.perf_counter() - t
            rows[label] = (wall, state)
            speed = rows["local pool, 1 worker"][0] / wall
            print(
                f"{label + ':':34}{wall:7.2f} s  {60 * args.runs / wall:6.1f} runs/min  {speed:5.2f}x one worker "
                f"(load {os.getloadavg()[0]:.1f})"
            )

        wall1, st1 = rows["local pool, 1 worker"]
        in_worker = sum(st1.walls) / len(st1.walls)
        per_bare = bare / args.runs
        print(
            f"\nper run: bare {per_bare:.3f} s; in a worker (runs + metrics + Parquet) {in_worker:.3f} s: "
            f"{100 * (in_worker - per_bare) / per_bare:+.1f} %"
        )
        print(
            f"whole sweep on 1 worker against the bare runs (start-up, files, summary included): "
            f"{(wall1 - bare) / args.runs:+.3f} s per run, {100 * (wall1 - bare) / bare:+.1f} %"
        )


if __name__ == "__main__":
    main()
