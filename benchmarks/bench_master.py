"""Benchmark: the paper's flow-control scenario (1200 s at te = 1 s) with one controller through the plant FMU,
and the same master loop with the plant model called in-process; prints wall times and their ratio
(target: FMU / in-process at most 1.3).

    python benchmarks/bench_master.py [--fmu build/LayeredInjectionWell.fmu] [--controller mpc] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from cosim.master import run_scenario
from cosim.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu", default=None, help="plant FMU (default: build a fresh one)")
    ap.add_argument("--controller", default="mpc", choices=["pid", "mpc", "cascade", "fusion"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper_flow_control.toml"))
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    weights = [0.5] * sc.n_layers if args.controller == "fusion" else None
    with tempfile.TemporaryDirectory() as tmp:
        if args.fmu:
            fmu = Path(args.fmu)
        else:
            from fmu_plant.build import build_fmu

            fmu = build_fmu(tmp)
        timings = {"fmu": [], "in-process": []}
        loops = {"fmu": [], "in-process": []}
        for _ in range(args.repeat):
            for name, plant in (("fmu", fmu), ("in-process", None)):
                t0 = time.perf_counter()
                res = run_scenario(sc, [args.controller], fmu=plant, weights=weights)
                timings[name].append(time.perf_counter() - t0)
                loops[name].append(res[0].wall_s)
    med = {k: statistics.median(v) for k, v in timings.items()}
    med_loop = {k: statistics.median(v) for k, v in loops.items()}
    print(
        f"{sc.name}: {sc.duration_s:g} s at te = {sc.te_s:g} s ({sc.n_steps} samples), controller {args.controller}, "
        f"{args.repeat} repeats (median)"
    )
    print(f"  {'plant':<12} {'whole run (s)':>14} {'step loop (s)':>14}")
    for k in ("fmu", "in-process"):
        print(f"  {k:<12} {med[k]:>14.3f} {med_loop[k]:>14.3f}")
    ratio = med["fmu"] / med["in-process"]
    ratio_loop = med_loop["fmu"] / med_loop["in-process"]
    print(f"  overhead ratio FMU / in-process: {ratio:.3f} (whole run), {ratio_loop:.3f} (step loop)   (target <= 1.3)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
