"""Benchmark: a whole ``waterflood run --controller fusion`` process against a process that only imports its stack.

    python benchmarks/bench_startup.py [--repeat 5] [--scenario paper_flow_control] [--in-process]

Each figure is the wall time of a fresh Python process, from its start to its exit (median and range over
``--repeat`` processes, run interleaved so that a busy moment of the shared machine hits every kind alike):

* ``floor``: ``python -c "import numpy, scipy, osqp, fmpy"``, the libraries a run cannot do without;
* ``imports``: ``python -c "import cosim.cli"``, what the command line imports before it does anything;
* ``run, cache off``: ``python -m cosim.cli run SCENARIO --controller fusion --no-plots --no-progress --out DIR``
  with the weight cache switched off (``WATERFLOOD_WEIGHT_CACHE=0``): the optimal weights are computed;
* ``run, cache warm``: the same with an on-disk weight cache (``WATERFLOOD_CACHE_DIR`` in a temporary
  folder, filled by one run before the timing): the optimal weights are read back.

Printed ratios: each run over the floor (goal <= 5), in wall time and in CPU time (user + system of the
process; on a machine shared with other jobs the wall time mostly measures the other jobs). The plant is the
FMU (built once, before the timing, if missing) unless ``--in-process``. No assertion; it only prints figures.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system) of one process, s."""
    c0, t0 = _children_cpu(), time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return time.perf_counter() - t0, _children_cpu() - c0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="processes per figure")
    ap.add_argument("--scenario", default="paper_flow_control", help="shipped scenario name or TOML file")
    ap.add_argument("--in-process", action="store_true", help="in-process plant instead of the FMU")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        base = {**os.environ}
        off = {**base, "WATERFLOOD_WEIGHT_CACHE": "0"}
        warm = {**base, "WATERFLOOD_CACHE_DIR": str(Path(tmp) / "cache")}
        run = [py, "-m", "cosim.cli", "run", args.scenario, "--controller", "fusion", "--no-plots", "--no-progress"]
        if args.in_process:
            run.append("--in-process")
        cases = {
            "floor": ([py, "-c", "import numpy, scipy, osqp, fmpy"], base),
            "imports": ([py, "-c", "import cosim.cli"], base),
            "run, cache off": ([*run, "--out", str(Path(tmp) / "off")], off),
            "run, cache warm": ([*run, "--out", str(Path(tmp) / "warm")], warm),
        }
        timed(cases["run, cache warm"][0], warm)  # builds the FMU if missing and fills the weight cache
        times: dict[str, list[float]] = {name: [] for name in cases}
        cpus: dict[str, list[float]] = {name: [] for name in cases}
        for _ in range(args.repeat):
            for name, (cmd, env) in cases.items():
                wall, cpu = timed(cmd, env)
                times[name].append(wall)
                cpus[name].append(cpu)
    floor, floor_cpu = statistics.median(times["floor"]), statistics.median(cpus["floor"])
    plant = "in-process plant" if args.in_process else "plant FMU"
    print(f"whole processes, {args.scenario}, fusion, {plant}, median (range) over {args.repeat}, s:")
    print(f"{'':<16} {'wall':>6} {'(range)':<15} {'':<14} {'CPU':>6} {'(range)':<15}")
    for name in cases:
        ts, cs = times[name], cpus[name]
        med, cmed = statistics.median(ts), statistics.median(cs)
        ratio = f"{med / floor:5.2f} x floor" if name != "floor" else ""
        cratio = f"{cmed / floor_cpu:5.2f} x floor" if name != "floor" else ""
        print(
            f"{name:<16} {med:6.2f} ({min(ts):.2f} - {max(ts):.2f})  {ratio:<14} "
            f"{cmed:6.2f} ({min(cs):.2f} - {max(cs):.2f})  {cratio}"
        )
    print("goal: run <= 5 x floor (CPU time: the figure to compare when the machine is shared)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
