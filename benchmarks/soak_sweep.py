"""Soak test of the sweep machinery with the plant FMU (not part of the test suite): many short runs in one sweep,
no crash, no hang, and the resident memory of every worker sampled as the runs go.

FMPy users report segfaults after about 1,000 simulations in one process (FMPy issue #110, also
OpenModelica #5894: a new FMU instance, and with a freshly unpacked FMU a new copy of its shared library, per
simulation) and hangs when FMUs are driven from several threads (FMPy #343, #363; pythonfmu's GIL handling,
pythonfmu #61), and pythonfmu FMUs leak memory with every instance (pythonfmu #229). A sweep unpacks the FMU once
per worker and keeps one instance per worker thread, reset with fmi2Reset for every run
(:class:`cosim.sweep._ReusedFmuPlant`). This script checks that, and measures what a new instance per run (what
`waterflood run` does, once per controller) would cost:

* ``--mode pool``: the sweep on a local pool of ``--workers`` processes (one thread each);
* ``--mode threads``: the sweep on a Dask LocalCluster of one worker process with ``--workers`` threads, so
  that several FMU instances are stepped from several threads of one process at once;
* ``--mode fresh``: no sweep; ``--runs`` runs in this process with a new :class:`cosim.plant.FmuPlant` each
  (unpacked, instantiated, freed), as a library caller looping over ``run_scenario(..., fmu=...)`` would.

Printed: runs done, wall time, and per worker the RSS after its first run, at 10 %, 50 % and at its last run,
with the growth per 1,000 runs (a straight-line fit over the second half of its runs).

    python benchmarks/soak_sweep.py --fmu build/LayeredInjectionWell.fmu [--runs 2000] [--mode pool|threads|fresh]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

SCENARIO = """
name = "soak"
well = "paper_3layer"
te_s = 1.0
duration_s = {duration}
seed = 1

[initial]
openings = [0.0, 0.0, 0.0]

[[setpoints]]
initial = 2.0
changes = [{{ type = "step", t_s = {step}, value = 1.0 }}]

[[setpoints]]
initial = 1.5

[[setpoints]]
initial = 3.0

[anomalies]
jitter_s = 0.0
noise_std = 0.02

[controllers.fusion]
weights = [0.625, 0.57, 0.25]
"""

SWEEP = """
scenario = "soak.toml"
seed = 2000
runs = {runs}
controllers = {controllers}

[[vary]]
key = "mismatch.gain[1]"
distribution = "uniform"
low = 0.8
high = 1.2
"""


def _rss() -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def _report(samples: dict[str, list[tuple[int, int]]]) -> None:
    for worker, pts in sorted(samples.items()):
        rss = np.array([r for _, r in pts], dtype=float) / 1e6
        n = len(rss)
        half = np.arange(n // 2, n)
        slope = np.polyfit(half, rss[half], 1)[0] * 1000 if len(half) > 2 else float("nan")
        print(
            f"  {worker}: {n} runs; RSS after run 1 {rss[0]:.1f} MB, at 10 % {rss[n // 10]:.1f}, at 50 % "
            f"{rss[n // 2]:.1f}, last {rss[-1]:.1f} MB; growth over the second half {slope:+.2f} MB per 1000 runs"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu", required=True, help="the plant FMU (python build_fmu.py --out build)")
    ap.add_argument("--runs", type=int, default=2000)
    ap.add_argument("--duration", type=float, default=20.0, help="s per run (default 20: a short run)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--mode", choices=["pool", "threads", "fresh"], default="pool")
    ap.add_argument("--controllers", default="pid,fusion", help="comma-separated (default pid,fusion)")
    args = ap.parse_args()

    from cosim.sweep import run_sweep
    from cosim.sweep_config import load_sweep

    with tempfile.TemporaryDirectory(prefix="soak_sweep_") as tmp:
        tmp = Path(tmp)
        (tmp / "soak.toml").write_text(SCENARIO.format(duration=args.duration, step=args.duration / 2))
        (tmp / "s.toml").write_text(
            textwrap.dedent(SWEEP.format(runs=args.runs, controllers=json.dumps(args.controllers.split(","))))
        )
        sw = load_sweep(tmp / "s.toml")
        print(
            f"{args.runs} runs of {args.duration:g} s ({', '.join(sw.controllers)}), FMU plant, mode {args.mode}, "
            f"{args.workers} worker(s); load average {os.getloadavg()[0]:.1f}",
            flush=True,
        )
        t = time.perf_counter()
        if args.mode == "fresh":
            from cosim.master import run_scenario

            samples: list[tuple[int, int]] = []
            for i in range(args.runs):
                run_scenario(sw.run(i).scenario, list(sw.controllers), fmu=args.fmu)  # a new instance per run
                samples.append((i, _rss()))
                if (i + 1) % 250 == 0:
                    print(
                        f"  {i + 1} runs, RSS {samples[-1][1] / 1e6:.1f} MB, {time.perf_counter() - t:.0f} s",
                        flush=True,
                    )
            print(f"done: {args.runs} runs in {time.perf_counter() - t:.1f} s")
            _report({f"this process ({len(sw.controllers)} instances per run)": samples})
            return
        dask = None
        cluster = None
        if args.mode == "threads":
            from distributed import LocalCluster

            cluster = LocalCluster(n_workers=1, threads_per_worker=args.workers, processes=True, dashboard_address=":0")
            dask = cluster.scheduler_address
        try:
            state = run_sweep(
                sw, tmp / "out", workers=None if dask else args.workers, dask=dask, fmu=args.fmu, plots=False
            )
        finally:
            if cluster is not None:
                cluster.close()
        wall = time.perf_counter() - t
        print(
            f"done: {state.new} runs in {wall:.1f} s ({60 * state.new / wall:.0f} runs/min), summary of "
            f"{state.total} runs written"
        )
        _report(state.rss)


if __name__ == "__main__":
    main()
