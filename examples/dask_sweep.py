"""A 20-run Monte-Carlo sweep on a Dask LocalCluster: the MPC and the fusion under random model mismatch.

The sweep is built in Python (the same table a sweep file holds, ``cosim.sweep_config``): the paper's
flow-control scenario, each layer's nozzle gain drawn from a lognormal distribution (median 1, sigma 0.3).
Runs on a LocalCluster of two single-threaded workers (``pip install 'waterflood-cosim[dask]'``); ``--quick``
runs 4 runs of the MPC alone, for 600 s (what the tests run; the site shows the 20 runs). Writes the sweep's
own files into ``sweep/`` (``summary.csv``, ``spread.csv``, one Parquet file per run, box plots) and
``iae.png``, the IAE of each run against layer 2's gain.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from cosim.sweep import run_sweep
from cosim.sweep_config import sweep_from_dict

if __name__ == "__main__":  # the cluster starts processes: a script that starts them needs this guard
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", type=Path, default=Path("dask_sweep-output"), help="output folder")
    parser.add_argument("--quick", action="store_true", help="a shorter run (the tests use it)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    sweep = sweep_from_dict(
        {
            "name": "gain_mismatch",
            "scenario": "paper_flow_control",
            "seed": 7,
            "runs": 4 if args.quick else 20,
            "controllers": ["mpc"] if args.quick else ["mpc", "fusion"],
            "set": {"duration_s": 600.0 if args.quick else 1200.0},  # both disturbances (450 s, 550 s) inside
            "vary": [
                {"key": f"mismatch.gain[{i}]", "distribution": "lognormal", "median": 1.0, "sigma": 0.3}
                for i in (1, 2, 3)
            ],
        }
    )
    run_sweep(sweep, args.out / "sweep", workers=2, dask="local")

    summary = pd.read_csv(args.out / "sweep" / "summary.csv")
    fig, ax = plt.subplots(figsize=(7, 4))
    for kind in sweep.controllers:
        ax.plot(summary["mismatch.gain[2]"], summary[f"{kind}.IAE"], "o", label=kind)
    ax.set_xlabel("layer 2 nozzle gain, plant / design model")
    ax.set_ylabel("IAE (m³/h·s)")
    ax.set_title(f"{len(summary)} runs on a Dask LocalCluster")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "iae.png", dpi=110)
    print(pd.read_csv(args.out / "sweep" / "spread.csv").to_string())
    print(f"wrote {args.out}")
