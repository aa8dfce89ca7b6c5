"""Benchmark: what the MPC controller FMU's exitInitializationMode costs for large horizons P = M.

    python benchmarks/bench_mpc_fmu_horizon.py [--sizes 100,200,400,2000x50] [--fmu FMU]

Builds the MPC FMU of ``paper_flow_control`` (or takes ``--fmu``), then for each size runs a fresh child process
that loads the FMU with fmpy, sets ``mpc.prediction_horizon = P`` and ``mpc.control_horizon = M`` (a size
``P`` or ``PxM``; M = P if not given) as start values, and
times fmi2ExitInitializationMode (the design of the controller) and one fmi2DoStep (one QP). Printed per size:
both wall times (s) and the child's peak resident memory (MB, ru_maxrss), which bound what the FMU's declared
maximum horizon (controllers.fmu_variables) may be.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

CHILD = textwrap.dedent(
    """
    import json, resource, sys, time
    from ctypes import byref, c_int, c_uint
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path, P, M = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="bench")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setInteger([vr["mpc.prediction_horizon"]], [P])
    fmu.setInteger([vr["mpc.control_horizon"]], [M])
    t0 = time.perf_counter()
    fmu.exitInitializationMode()
    t1 = time.perf_counter()
    fmu.doStep(0.0, float(md.defaultExperiment.stepSize))
    t2 = time.perf_counter()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("RESULT " + json.dumps({"P": P, "M": M, "exit_s": t1 - t0, "step_s": t2 - t1, "rss_MB": rss}), flush=True)
    import os; os._exit(0)
    """
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="100,200,400,2000x50")
    ap.add_argument("--fmu", default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        fmu = args.fmu
        if fmu is None:
            from cosim.controller_fmus import build_scenario_fmus
            from cosim.scenario import load_scenario

            fmu = str(build_scenario_fmus(load_scenario("paper_flow_control"), Path(tmp))["mpc"])
        print(f"{'P':>5} {'M':>5} {'exitInit s':>11} {'doStep s':>9} {'peak MB':>8}")
        for size in args.sizes.split(","):
            P, _, M = size.partition("x")
            P, M = int(P), int(M or P)
            proc = subprocess.run([sys.executable, "-c", CHILD, fmu, str(P), str(M)], capture_output=True, text=True)
            line = next((x for x in proc.stdout.splitlines() if x.startswith("RESULT ")), None)
            if line is None:
                print(f"{P:>6} failed (exit {proc.returncode}): {proc.stderr.strip()[-300:]}")
                continue
            r = json.loads(line[len("RESULT ") :])
            print(f"{P:>5} {M:>5} {r['exit_s']:>11.2f} {r['step_s']:>9.2f} {r['rss_MB']:>8.0f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
