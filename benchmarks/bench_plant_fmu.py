"""Benchmark: 1200 s of plant time at te = 1 s through the built FMU in fmpy (target: under 1 s wall).

    python benchmarks/bench_plant_fmu.py [--fmu build/LayeredInjectionWell.fmu] [--repeat 5]

Each sample sets the three openings (a schedule that changes every sample, so every delayed channel has
switches to integrate), calls fmi2DoStep and reads every output, as the co-simulation master does. The same
loop on the in-process model is timed for comparison.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _schedule(k: int) -> list[float]:
    return [
        0.35 + 0.1 * math.sin(0.05 * k),
        0.5 + 0.1 * math.cos(0.03 * k),
        0.5 + 0.1 * math.sin(0.07 * k + 1),
    ]


def bench_fmu(path: Path, n_steps: int, te: float) -> float:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    unzip = extract(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    inputs = [vr[f"beta[{i}]"] for i in (1, 2, 3)]
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=unzip,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="bench",
    )
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    t0 = time.perf_counter()
    for k in range(n_steps):
        fmu.setReal(inputs, _schedule(k))
        fmu.doStep(currentCommunicationPoint=k * te, communicationStepSize=te)
        fmu.getReal(outputs)
    wall = time.perf_counter() - t0
    fmu.terminate()
    fmu.freeInstance()
    return wall


def bench_in_process(n_steps: int, te: float) -> float:
    from fmu_plant import WellDynamics, load_well

    model = WellDynamics(load_well())
    t0 = time.perf_counter()
    for k in range(n_steps):
        model.step(k * te, te, _schedule(k))
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu", default=None, help="FMU to time (default: build a fresh one)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--duration", type=float, default=1200.0, help="plant time, s")
    ap.add_argument("--te", type=float, default=1.0, help="sampling period, s")
    args = ap.parse_args(argv)
    n = round(args.duration / args.te)
    with tempfile.TemporaryDirectory() as tmp:
        if args.fmu:
            path = Path(args.fmu)
        else:
            from fmu_plant.build import build_fmu

            path = build_fmu(tmp)
        fmu_walls = [bench_fmu(path, n, args.te) for _ in range(args.repeat)]
    proc_walls = [bench_in_process(n, args.te) for _ in range(args.repeat)]
    print(f"{args.duration:g} s of plant time at te = {args.te:g} s ({n} steps), {args.repeat} repeats")
    print(
        f"  through the FMU in fmpy : median {statistics.median(fmu_walls):.3f} s, "
        f"min {min(fmu_walls):.3f} s, max {max(fmu_walls):.3f} s   (target < 1 s)"
    )
    print(f"  in-process model        : median {statistics.median(proc_walls):.3f} s")
    print(f"  per step through the FMU: {1e6 * statistics.median(fmu_walls) / n:.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
