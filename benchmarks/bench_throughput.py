"""Benchmark: the throughput search of paper_wavecode (4 controllers x 8 bit periods x 10 seeds = 320 closed-loop
trials of a 32-bit command, plant in-process), its wall time (target: under 5 minutes on this 2-core machine) and
where the time of one trial goes (cProfile of a fusion trial at 12 s bits).

    python benchmarks/bench_throughput.py [--scenario paper_wavecode] [--workers 2] [--frames 10] [--no-profile]
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import os
import pstats
import sys
import time

from cosim.design import fusion_weights
from cosim.scenario import load_scenario
from cosim.wavecode.throughput import run_trial, search, summary_table

_GROUPS = (
    ("plant: matrix exponentials (scipy expm)", ("_matfuncs", "pade_UV_calc", "expm")),
    ("plant: the rest of the FMU step", ("fmu_plant/",)),
    ("controllers (PID, MPC on OSQP)", ("controllers/", "osqp")),
    ("decoding and quality figures", ("cosim/wavecode/decoder.py", "cosim/wavecode/quality.py")),
)


def _where_the_time_goes(sc, weights) -> None:
    """Profile one fusion trial and attribute its self time to the groups above."""
    run_trial(sc, "fusion", 12.0, sc.seed, weights=weights)  # warm: imports, caches of this process
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    run_trial(sc, "fusion", 12.0, sc.seed + 1, weights=weights)
    pr.disable()
    wall = time.perf_counter() - t0
    st = pstats.Stats(pr)
    total = sum(v[2] for v in st.stats.values())
    share = dict.fromkeys([g for g, _ in _GROUPS] + ["everything else (master, pandas, ...)"], 0.0)
    for (fname, _, func), v in st.stats.items():
        where = f"{fname}:{func}"  # built-ins (scipy's compiled expm) have no file, only their name
        for group, keys in _GROUPS:
            if any(k in where for k in keys):
                share[group] += v[2]
                break
        else:
            share["everything else (master, pandas, ...)"] += v[2]
    print(f"\none fusion trial at 12 s bits ({wall:.2f} s wall under the profiler), self time by part:")
    for group, s in share.items():
        print(f"  {group:<42} {s:6.2f} s  {100 * s / total:5.1f} %")
    top = sorted(st.stats.items(), key=lambda kv: kv[1][3], reverse=True)[:8]
    print("  largest cumulative times:")
    for (fname, line, func), v in top:
        print(f"    {v[3]:6.2f} s  {os.path.basename(fname)}:{line} {func}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper_wavecode")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--frames", type=int, default=10, help="seeds per bit period (K)")
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    # the table's own sender and random payloads only (what this benchmark has always timed); the full search
    # adds every upload frame of the scenario and the worst-case payloads
    sc = sc.replace(
        throughput=dataclasses.replace(sc.throughput, frames=args.frames, scenario_frames=False, worst_case=False)
    )
    tp = sc.throughput
    kinds = list(sc.controllers)
    t0 = time.perf_counter()
    weights = fusion_weights(sc).weights
    t_weights = time.perf_counter() - t0
    n = len(kinds) * len(tp.Ts_s) * tp.frames
    print(
        f"{sc.name}: throughput search, {len(kinds)} controllers x {len(tp.Ts_s)} bit periods "
        f"({', '.join(f'{x:g}' for x in tp.Ts_s)} s) x {tp.frames} seeds = {n} trials, plant in-process, "
        f"{args.workers} worker(s), {os.cpu_count()} CPUs"
    )
    cpu0 = os.times()
    t0 = time.perf_counter()
    res = search(sc, kinds, workers=args.workers, weights=weights, amplitude=False)
    wall = time.perf_counter() - t0
    cpu1 = os.times()
    cpu = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    cpu += (cpu1.children_user - cpu0.children_user) + (cpu1.children_system - cpu0.children_system)
    plant_s = sum(
        sc.te_s * round((tp.t_s + 45 * ts + max(2 * ts, 30.0)) / sc.te_s) for ts in tp.Ts_s
    ) * len(kinds) * tp.frames  # fmt: skip
    print(f"  optimal fusion weights (once): {t_weights:.2f} s")
    print(f"  search wall time: {wall:.1f} s = {wall / 60:.2f} min   (target < 5 min)")
    print(f"  CPU time (this process and its workers): {cpu:.1f} s; {cpu / n:.2f} s per trial")
    print(f"  plant time simulated: {plant_s:.0f} s, {plant_s / wall:.0f} s of plant time per wall second")
    print(summary_table(res).to_string(index=False))
    if not args.no_profile:
        _where_the_time_goes(sc, weights)
    return 0


if __name__ == "__main__":
    sys.exit(main())
