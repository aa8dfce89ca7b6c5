"""Benchmark: the paper's flow-control scenario (1200 s at te = 1 s) with plant and fusion FMUs in libcosim
against our master with plant and fusion in-process (target: libcosim at most 2x). Prints the figures, asserts
nothing. (The cost per sample of each controller FMU through fmpy: ``benchmarks/bench_controller_fmu.py``.)

    python benchmarks/bench_engines.py [--repeat 3]

libcosim runs the folder ``waterflood export`` writes (plant, controller and set-point FMUs, OspSystemStructure.xml,
the disturbance events) with its fixed-step algorithm; its stepping time is the time of ``execution.step`` over the
run (libcosim's own time series observer records meanwhile), the whole run adds opening the system and reading the
records back. Our master's stepping time is its loop (:attr:`cosim.master.RunResult.wall_s`), the whole run adds
building the controller. Both use the same fusion weights (computed once, before any timing).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.design import fusion_weights
from cosim.engines import export_system, run_exported
from cosim.master import run_scenario
from cosim.scenario import load_scenario


def _median(xs) -> float:
    return statistics.median(xs)


def closed_loop(sc, repeat: int) -> None:
    fw = fusion_weights(sc)
    ours_run, ours_loop, lc_run, lc_loop = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        system = export_system(sc, "fusion", Path(tmp) / "system", weights=list(fw.weights))
        for _ in range(repeat):
            t0 = time.perf_counter()
            res = run_scenario(sc, ["fusion"], fmu=None, weights=fw)[0]
            ours_run.append(time.perf_counter() - t0)
            ours_loop.append(res.wall_s)
            t0 = time.perf_counter()
            lc = run_exported(sc, "libcosim", system)
            lc_run.append(time.perf_counter() - t0)
            lc_loop.append(lc.wall_s)
            worst = float(np.max(np.abs(lc.table[["q[1]", "q[2]", "q[3]"]].to_numpy()
                                        - run_scenario(sc, ["fusion"], fmu=None, weights=fw,
                                                       io_delay_samples=1)[0].table[["q[1]", "q[2]", "q[3]"]]
                                        .to_numpy())))  # fmt: skip
    print(f"{sc.name}: {sc.duration_s:g} s at te = {sc.te_s:g} s ({sc.n_steps} samples), fusion, {repeat} repeats")
    print(f"  {'':<44} {'stepping (s)':>13} {'whole run (s)':>14}")
    print(f"  {'our master, plant and fusion in-process':<44} {_median(ours_loop):>13.3f} {_median(ours_run):>14.3f}")
    print(f"  {'libcosim, plant and fusion FMUs (+set-points)':<44} {_median(lc_loop):>13.3f} {_median(lc_run):>14.3f}")
    print(
        f"  ratio libcosim / ours: {_median(lc_loop) / _median(ours_loop):.2f} (stepping), "
        f"{_median(lc_run) / _median(ours_run):.2f} (whole run)   (target <= 2)"
    )
    print(f"  libcosim vs our master at io_delay_samples = 1: largest layer-flow difference {worst:.3g} m3/h")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    closed_loop(load_scenario("paper_flow_control"), args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
