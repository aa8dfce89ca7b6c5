"""The native plant FMU against the in-process plant on every shipped scenario, every controller, full length.

    python benchmarks/compare_native_plant.py [--fmu LayeredInjectionWell-native-fmi2.fmu] [--duration S]

Builds the native FMI 2.0 plant of the paper's well (unless ``--fmu`` is given), runs each shipped scenario with
every controller kind through it and in-process (``run_scenario``, as ``waterflood run SCENARIO --fmu`` and
``--in-process`` do), and prints per scenario the largest difference over every float column of the master's
table (timing columns aside), relative to max(1, |value|), and where it is. The issue asks for 1e-9.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    from controllers.registry import CONTROLLER_KINDS
    from cosim.master import run_scenario
    from cosim.scenario import load_scenario, shipped_scenarios
    from fmu_plant.native import build_native_fmu
    from fmu_plant.params import load_well

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu", default=None, help="a native FMI 2.0 plant FMU (default: build one)")
    ap.add_argument("--duration", type=float, default=None, help="override every scenario's duration, s")
    args = ap.parse_args()
    kinds = list(CONTROLLER_KINDS)
    with tempfile.TemporaryDirectory(prefix="compare_native_") as tmp:
        fmu = Path(args.fmu) if args.fmu else build_native_fmu(tmp, load_well(), "2")
        overall = 0.0
        for name in shipped_scenarios():
            sc = load_scenario(name)
            if args.duration:
                sc = sc.replace(duration_s=args.duration)
            t0 = time.perf_counter()
            ref = run_scenario(sc, kinds, fmu=None)
            t1 = time.perf_counter()
            nat = run_scenario(sc, kinds, fmu=fmu)
            t2 = time.perf_counter()
            worst, where = 0.0, ""
            for ra, rb in zip(ref, nat, strict=True):
                if list(ra.table.columns) != list(rb.table.columns):
                    raise SystemExit(f"{name} {ra.controller}: the tables have other columns")
                for col in ra.table.columns:
                    if ra.table[col].dtype.kind != "f" or col.endswith("_us"):
                        continue
                    x, y = ra.table[col].to_numpy(), rb.table[col].to_numpy()
                    if not np.array_equal(np.isnan(x), np.isnan(y)):
                        raise SystemExit(f"{name} {ra.controller} {col}: NaN in one table only")
                    ok = ~np.isnan(x)
                    if ok.any():
                        err = float(np.max(np.abs(x[ok] - y[ok]) / np.maximum(1.0, np.abs(x[ok]))))
                        if err > worst:
                            worst, where = err, f"{ra.controller} {col}"
            overall = max(overall, worst)
            print(
                f"{name:26} {sc.duration_s:6g} s x {len(kinds)} controllers: largest difference {worst:.2e} "
                f"({where}); in-process {t1 - t0:.1f} s, native {t2 - t1:.1f} s"
            )
        print(f"all scenarios: {overall:.2e} ({'within' if overall <= 1e-9 else 'ABOVE'} 1e-9)")


if __name__ == "__main__":
    main()
