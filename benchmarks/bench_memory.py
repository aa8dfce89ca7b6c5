"""Peak memory of a run against the estimate the CLI uses to refuse too long runs.

``python benchmarks/bench_memory.py [--samples N]`` runs the paper's flow-control scenario in-process for N
samples (default 10,000), once with the fusion alone and once with all four controllers, each in a fresh
child process, computes Table 3 and writes the result files, and prints the peak resident memory above the
process's baseline (imports, solver set-up) next to :func:`cosim.results.estimated_run_memory`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

_CHILD = r"""
import gc, json, resource, sys, time
from cosim.master import metrics_spec, run_scenario
from cosim.metrics import table3
from cosim.results import estimated_run_memory, write_results
from cosim.scenario import load_scenario

n, kinds, out = int(sys.argv[1]), sys.argv[2].split(","), sys.argv[3]
sc = load_scenario("paper_flow_control").replace(duration_s=float(n))
run_scenario(sc.replace(duration_s=5.0), kinds, weights=[0.5] * sc.n_layers)  # warm-up: imports, set-up
gc.collect()
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
t0 = time.perf_counter()
res = run_scenario(sc, kinds, weights=[0.5] * sc.n_layers)
write_results(out, sc, res, table3({r.controller: r.table for r in res}, metrics_spec(sc)))
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
est = estimated_run_memory(n, len(kinds), sc.n_layers, len({d.parameter for d in sc.disturbances}))
print(json.dumps({"peak": peak - base, "estimate": est, "wall": time.perf_counter() - t0}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10_000, help="samples per controller (default 10000)")
    args = ap.parse_args()
    print(f"paper_flow_control, 3 layers, in-process, {args.samples} samples per controller")
    print(f"{'controllers':<28} {'peak above baseline':>20} {'estimate':>10} {'per sample':>12} {'wall':>8}")
    for kinds in ("fusion", "pid,mpc,cascade,fusion"):
        with tempfile.TemporaryDirectory() as out:
            proc = subprocess.run(
                [sys.executable, "-c", _CHILD, str(args.samples), kinds, out], capture_output=True, text=True
            )
        if proc.returncode != 0:
            sys.exit(proc.stderr)
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        print(
            f"{kinds:<28} {r['peak'] / 1e6:>17.0f} MB {r['estimate'] / 1e6:>7.0f} MB "
            f"{r['peak'] / args.samples / 1e3:>8.1f} kB {r['wall']:>6.1f} s"
        )


if __name__ == "__main__":
    main()
