"""Benchmark: cost per control sample of each controller FMU through fmpy against the same controller in-process.

    python benchmarks/bench_controller_fmu.py [--scenario paper_flow_control] [--samples 1200] [--repeat 3]
                                              [--fmu-dir DIR]

The inputs are recorded from an in-process closed-loop run of the scenario (our master, in-process plant), so
both sides see the measurements and set-points of a real run (set-point steps, disturbances, active limits). Per
sample the FMU side sets ``y[1..N]`` and ``r[1..N]``, calls fmi2DoStep(t_k, te) and reads every output, as a
master does; the in-process side calls ``step`` and ``observe_applied`` and reads ``info``. Also timed: a doStep
that holds (no sampling instant in it: the FMI round trip alone). Printed: median wall time per sample (us), the
FMU's overhead, and whether the two gave the same openings (bit for bit).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

KINDS = ("pid", "mpc", "cascade", "fusion")


def record_inputs(scenario, spec, kind: str, n: int):
    """Measurements, set-points and times of the first ``n`` samples of an in-process closed-loop run."""
    from cosim.master import make_plant, run_controller

    plant = make_plant(scenario.replace(duration_s=n * scenario.te_s), None)
    try:
        sc = scenario.replace(duration_s=n * scenario.te_s)
        tab = run_controller(sc, kind, plant, spec.model, spec.weights).table
    finally:
        plant.close()
    m = scenario.n_layers
    return (
        tab["time"].to_numpy(),
        tab[[f"y_meas[{i + 1}]" for i in range(m)]].to_numpy(),
        tab[[f"r[{i + 1}]" for i in range(m)]].to_numpy(),
        tab[[f"q[{i + 1}]" for i in range(m)]].to_numpy()[0],
    )


def bench_in_process(kind, spec, times, y, r, y0):
    from controllers.factory import build_controller

    ctrl = build_controller(kind, spec.model, spec.config)
    ctrl.reset(spec.u_start, y0)
    us = []
    t0 = time.perf_counter()
    for k in range(len(times)):
        u = ctrl.step(float(times[k]), y[k], r[k])
        ctrl.observe_applied(u)
        ctrl.info  # noqa: B018 - a master reads the internals every sample
        us.append(u)
    return time.perf_counter() - t0, np.array(us)


def bench_fmu(path: Path, times, y, r, y0, te: float):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    m = y.shape[1]
    y_refs = [vr[f"y[{i + 1}]"] for i in range(m)]
    r_refs = [vr[f"r[{i + 1}]"] for i in range(m)]
    u_refs = [vr[f"u[{i + 1}]"] for i in range(m)]
    out_refs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    fmu = FMU2Slave(
        guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="bench",
    )  # fmt: skip
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal(y_refs, list(y0))
    fmu.exitInitializationMode()
    us = []
    t0 = time.perf_counter()
    for k in range(len(times)):
        fmu.setReal(y_refs + r_refs, [*y[k], *r[k]])
        t_next = times[k + 1] if k + 1 < len(times) else len(times) * te
        fmu.doStep(currentCommunicationPoint=float(times[k]), communicationStepSize=float(t_next - times[k]))
        fmu.getReal(out_refs)
        us.append(fmu.getReal(u_refs))
    wall = time.perf_counter() - t0
    # the FMI round trip alone: per te one quarter step that takes the sample and three that hold u (timed)
    t_end, hold, n_hold = len(times) * te, 0.0, 0
    for j in range(100):
        t = t_end + j * te
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=0.25 * te)
        for q in (1, 2, 3):
            t1 = time.perf_counter()
            fmu.setReal(y_refs + r_refs, [*y[-1], *r[-1]])
            fmu.doStep(currentCommunicationPoint=t + 0.25 * q * te, communicationStepSize=0.25 * te)
            fmu.getReal(out_refs)
            hold += time.perf_counter() - t1
            n_hold += 1
    fmu.terminate()
    fmu.freeInstance()
    return wall, np.array(us), hold / n_hold


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper_flow_control", help="shipped scenario (name or file)")
    ap.add_argument("--samples", type=int, default=1200, help="control samples per run (default 1200)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fmu-dir", default=None, help="folder with the scenario's controller FMUs (default: build)")
    args = ap.parse_args(argv)
    from cosim.controller_fmus import build_scenario_fmus, scenario_fmu_spec
    from cosim.scenario import load_scenario

    sc = load_scenario(args.scenario)
    spec = scenario_fmu_spec(sc)
    print(f"scenario {sc.name}: {sc.n_layers} loops, te = {sc.te_s:g} s, {args.samples} samples, {args.repeat} repeats")
    head = ("controller", "in-process", "FMU (fmpy)", "overhead", "ratio", "hold step")
    print(f"{head[0]:>10} {head[1]:>12} {head[2]:>12} {head[3]:>10} {head[4]:>6} {head[5]:>10}  same u")
    print(f"{'':>10} {'us/sample':>12} {'us/sample':>12} {'us':>10} {'':>6} {'us':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        fmu_dir = Path(args.fmu_dir) if args.fmu_dir else Path(tmp)
        if not args.fmu_dir:
            build_scenario_fmus(sc, fmu_dir)
        for kind in KINDS:
            from controllers.fmu_build import fmu_name

            times, y, r, y0 = record_inputs(sc, spec, kind, args.samples)
            inp, fmu, holds = [], [], []
            same = True
            for _ in range(args.repeat):
                w_in, u_in = bench_in_process(kind, spec, times, y, r, y0)
                w_fmu, u_fmu, hold = bench_fmu(fmu_dir / fmu_name(kind), times, y, r, y0, sc.te_s)
                inp.append(w_in)
                fmu.append(w_fmu)
                holds.append(hold)
                same = same and np.array_equal(u_in, u_fmu)
            n = len(times)
            a, b = 1e6 * statistics.median(inp) / n, 1e6 * statistics.median(fmu) / n
            print(
                f"{kind:>10} {a:>12.1f} {b:>12.1f} {b - a:>10.1f} {b / a:>6.2f} {1e6 * statistics.median(holds):>10.1f}"
                f"  {'yes' if same else 'NO'}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
