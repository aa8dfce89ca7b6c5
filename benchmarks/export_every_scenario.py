"""Every shipped scenario exported and run by another FMI master, against our master at ``io_delay_samples = 1``.

For each shipped scenario, controller kind and engine: the largest difference of the layer flows (m^3/h) between
the exported system (set-points, ground valve, disturbances and sampling anomalies inside it) and our master, and
the system's communication step::

    python benchmarks/export_every_scenario.py                          # PID and fusion, libcosim
    python benchmarks/export_every_scenario.py --kinds pid,mpc,cascade,fusion --engines libcosim,ecos
    python benchmarks/export_every_scenario.py --scenarios paper_model_mismatch --native

Every difference is 0 (to the bit) but ``paper_poor_sampling``'s, whose 0.3 s jitter the system holds on a
te/16 grid (docs/FMI.md, "The sampling channel"); ``--native`` refuses scenarios with sampling anomalies.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    from cosim.engines import export_system, run_exported
    from cosim.exceptions import CosimError
    from cosim.master import run_scenario
    from cosim.scenario import load_scenario, shipped_scenarios

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    shipped = ",".join(sorted(shipped_scenarios()))
    ap.add_argument("--scenarios", default=shipped, help="comma-separated (default: every shipped scenario)")
    ap.add_argument("--kinds", default="pid,fusion")
    ap.add_argument("--engines", default="libcosim")
    ap.add_argument("--native", action="store_true", help="the Python-free system (native plant, controller, source)")
    a = ap.parse_args()
    print(f"{'scenario':26s} {'kind':8s} {'engine':9s} {'comm step s':>11s} {'max |dq| m3/h':>14s} {'wall s':>7s}")
    for name in a.scenarios.split(","):
        sc = load_scenario(name)
        q = [f"q[{i + 1}]" for i in range(sc.n_layers)]
        for kind in a.kinds.split(","):
            ref = run_scenario(sc, [kind], fmu=None, io_delay_samples=1)[0].table[q].to_numpy()
            with tempfile.TemporaryDirectory() as folder:
                try:
                    system = export_system(sc, kind, Path(folder) / "system", native=a.native)
                except CosimError as exc:
                    print(f"{name:26s} {kind:8s} {'-':9s} refused: {exc}")
                    continue
                for engine in a.engines.split(","):
                    t0 = time.perf_counter()
                    got = run_exported(sc, engine, system).table[q].to_numpy()
                    wall = time.perf_counter() - t0
                    worst = float(np.max(np.abs(got - ref)))
                    step = system.spec.comm_step_s
                    print(f"{name:26s} {kind:8s} {engine:9s} {step:11.4g} {worst:14.3g} {wall:7.1f}", flush=True)


if __name__ == "__main__":
    main()
