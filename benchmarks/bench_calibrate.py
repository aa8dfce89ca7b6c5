"""Benchmark: ``waterflood calibrate`` (:func:`cosim.calibration.calibrate`) with one and with several workers.

    python benchmarks/bench_calibrate.py [--workers 2] [--scenario paper_flow_control]

Per worker count it prints the wall time, the CPU time of this process and of its worker processes, the
closed-loop runs done (with several workers: including the speculative ones the search did not need), the
runs the search itself asked for, and the fitted parameters to the printed precision (they must not depend
on the worker count). On a machine shared with other jobs the wall time says little, so it also prints the
**schedule length**: the recorded order of starts and waits of the runs replayed on ideal workers that take
one unit per run (the whole-scenario sum L_u run: its length over the stage runs' length), FIFO, the main
process waiting where it waited. ``sequential runs / schedule length`` is the speed-up the parallel search
gets from the worker count alone, free of the machine's load (an upper bound for the profile's two walks,
whose waits are replayed one after the other). No assertion; it only prints figures.
"""

from __future__ import annotations

import argparse
import heapq
import resource
import time

from cosim import calibration as cal
from cosim.scenario import load_scenario


def schedule_length(trace: list[tuple[str, tuple]], workers: int, weight: dict[tuple, float]) -> float:
    """Length of the recorded schedule on ``workers`` ideal workers (unit runs, ``weight`` for others)."""
    free = [0.0] * workers
    heapq.heapify(free)
    done: dict[tuple, float] = {}
    now = 0.0
    for event, key in trace:
        if event == "submit":
            start = max(now, heapq.heappop(free))
            done[key] = start + weight.get(key, 1.0)
            heapq.heappush(free, done[key])
        else:
            now = max(now, done[key])
    return now


def cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="*", default=[2], help="worker counts to run")
    ap.add_argument("--scenario", default="paper_flow_control")
    args = ap.parse_args(argv)
    if not args.workers or min(args.workers) < 1:
        ap.error(f"--workers must be integers >= 1, got {args.workers}")
    sc = load_scenario(args.scenario)
    t_act, t_all = cal._stage_durations(sc)
    seen: list[cal._Evaluator] = []

    class Recorded(cal._Evaluator):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            seen.append(self)

    cal._Evaluator = Recorded
    print(f"calibration of {sc.name}: runs of {t_act:g} s (actuator), {t_all:g} s (disturbance), {sc.duration_s:g} s")
    for w in args.workers:
        c0, t0 = cpu_s(), time.perf_counter()
        res = cal.calibrate(sc, log=lambda _msg: None, workers=w)
        wall, cpu = time.perf_counter() - t0, cpu_s() - c0
        trace = seen[-1].trace
        asked = len({key for event, key in trace if event == "wait"})
        length = schedule_length(trace, w, {("sum_Lu",): sc.duration_s / t_act})
        fit = ", ".join(f"{k}={v:.4g}" for k, v in res.parameters.items())
        print(f"workers {w}: wall {wall:7.1f} s, CPU {cpu:7.1f} s (this process and its workers)")
        print(f"  runs done {res.evaluations}, asked for by the search {asked}")
        speedup = asked / length
        print(f"  schedule length on {w} ideal worker(s): {length:.1f} runs -> speed-up from the workers {speedup:.2f}")
        print(f"  fit: {fit}; cost {res.cost:.6g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
