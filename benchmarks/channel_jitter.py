"""How close the exported system with the sampling channel comes to our master on ``paper_poor_sampling``.

For each controller and engine, the largest and the RMS difference of the layer flows (m^3/h) between the
exported system and our master at ``io_delay_samples = 1``, sample by sample (our master's row k is at its
jittered instant t'_k, the system's at the communication point nearest it), and for scale the difference
between our master with the scenario's jitter and our master without it (the other anomalies the same)::

    python benchmarks/channel_jitter.py                       # jitter as shipped, without the disturbances
    python benchmarks/channel_jitter.py --jitter 0            # no jitter: the exact case (rounding only)
    python benchmarks/channel_jitter.py --disturbances        # with the scenario's disturbances too
    python benchmarks/channel_jitter.py --kinds pid --engines libcosim --duration 300
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

Q = ["q[1]", "q[2]", "q[3]"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default="pid,mpc,cascade,fusion")
    ap.add_argument("--engines", default="libcosim,ecos")
    ap.add_argument("--jitter", type=float, default=None, help="jitter_s (default: the scenario's, 0.3 s)")
    ap.add_argument("--duration", type=float, default=None, help="s (default: the scenario's, 1200 s)")
    ap.add_argument("--disturbances", action="store_true", help="keep the scenario's disturbances")
    args = ap.parse_args()

    from cosim.engines import export_system, run_exported
    from cosim.master import run_scenario
    from cosim.scenario import load_scenario

    sc = load_scenario("paper_poor_sampling")
    if args.jitter is not None:
        sc = sc.replace(anomalies=dataclasses.replace(sc.anomalies, jitter_s=args.jitter))
    if not args.disturbances:
        sc = sc.replace(disturbances=())
    if args.duration is not None:
        sc = sc.replace(duration_s=args.duration)
    still = sc.replace(anomalies=dataclasses.replace(sc.anomalies, jitter_s=0.0))
    print(
        f"paper_poor_sampling: jitter_s {sc.anomalies.jitter_s:g} s, duration {sc.duration_s:g} s, "
        f"disturbances {'on' if sc.disturbances else 'off'}"
    )
    print(f"{'kind':8} {'engine':9} {'comm step s':>11} {'max |dq| m3/h':>14} {'rms |dq|':>10} {'wall s':>7}")
    for kind in args.kinds.split(","):
        ours = run_scenario(sc, [kind], fmu=None, io_delay_samples=1)[0].table
        if sc.anomalies.jitter_s:
            base = run_scenario(still, [kind], fmu=None, io_delay_samples=1)[0].table
            d = np.abs(base[Q].to_numpy() - ours[Q].to_numpy())
            print(f"{kind:8} {'(no jit.)':9} {'':>11} {d.max():14.3g} {np.sqrt((d**2).mean()):10.3g}")
        with tempfile.TemporaryDirectory() as tmp:
            system = export_system(sc, kind, Path(tmp) / "system")
            for engine in args.engines.split(","):
                t0 = time.perf_counter()
                res = run_exported(sc, engine, system).table
                wall = time.perf_counter() - t0
                d = np.abs(res[Q].to_numpy() - ours[Q].to_numpy())
                print(
                    f"{kind:8} {engine:9} {system.spec.comm_step_s:11.4g} {d.max():14.3g} "
                    f"{np.sqrt((d**2).mean()):10.3g} {wall:7.1f}"
                )


if __name__ == "__main__":
    main()
