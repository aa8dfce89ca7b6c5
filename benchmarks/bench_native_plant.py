"""Benchmark of the native (C) plant FMU against a trivial native FMU, the pythonfmu plant and in the C host.

    python benchmarks/bench_native_plant.py [--steps 1200] [--repeat 5] [--sweep-runs 40] [--workers 1]

Figures printed, all in one run:

1. one plant step through fmpy (``setReal`` of the three openings, ``fmi2DoStep`` of te = 1 s, ``getReal`` of
   every output, as the co-simulation master does): the native plant, a trivial native FMU (one state, one
   input, one output, built with the same compiler and flags: benchmarks/native_trivial_fmu.c; the same loop
   with its single input and output) and the pythonfmu plant, microseconds per step (median of ``--repeat``
   passes of ``--steps`` steps; openings that change every step, so every delayed channel has switches).
   Target: native plant <= 2x the trivial FMU.
2. the same step in the project's C host (tests/fmi_c_host.c, no Python in the process), nanoseconds per step,
   for N = 3 and N = 12 layers, on the grid and with communication points jittered by +-0.3 s (every step then
   ends between grid points and every switch needs fresh transitions). Target: <= 5 us for N = 3 and <= 4x that
   for N = 12.
3. the 1200 s paper scenario with the fusion controller (``run_scenario``) with the native plant, the pythonfmu
   plant and the in-process plant, wall seconds; and a ``--sweep-runs`` run sweep (the shipped
   mismatch_robustness sweep, ``--workers`` processes) with the native plant against the pythonfmu one.

The machine's load average is printed with the figures: on a shared machine the ratios are what count.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_TRIVIAL_MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Trivial" guid="{{8d6c1a52-3f7e-4f0c-9a1b-5b1f0f2c7e11}}"
  variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="Trivial" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="x" valueReference="1" causality="output" variability="continuous" initial="calculated">
      <Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2" dependencies=""/></Outputs>
    <InitialUnknowns><Unknown index="2"/></InitialUnknowns></ModelStructure>
</fmiModelDescription>
"""


def _schedule(k: int) -> list[float]:
    return [
        0.35 + 0.1 * math.sin(0.05 * k),
        0.5 + 0.1 * math.cos(0.03 * k),
        0.5 + 0.1 * math.sin(0.07 * k + 1),
    ]


def build_trivial(folder: Path) -> Path:
    """The trivial FMI 2.0 FMU, compiled like the native plant."""
    from fmu_plant.native.build import compile_library, source_dir

    stage = folder / "trivial_src"
    stage.mkdir()
    shutil.copy(ROOT / "benchmarks" / "native_trivial_fmu.c", stage)
    for h in ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"):
        shutil.copy(source_dir() / "include" / h, stage)
    lib = compile_library(stage, ["native_trivial_fmu.c"], "host", folder / "Trivial.so")
    fmu = folder / "Trivial.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", _TRIVIAL_MD)
        z.write(lib, "binaries/linux64/Trivial.so")
    return fmu


def fmpy_step_us(path: Path, steps: int, repeat: int, trivial: bool = False, like_plant: bool = False) -> float:
    """Median microseconds per set + doStep + get through fmpy's FMU2Slave (``like_plant``: the trivial FMU
    with the plant's call pattern, its one input set three times and its one output read 22 times)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    unzip = extract(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    if trivial:
        inputs, outputs = ([vr["u"]] * 3, [vr["x"]] * 22) if like_plant else ([vr["u"]], [vr["x"]])
    else:
        inputs = [vr[f"beta[{i}]"] for i in (1, 2, 3)]
        outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    sched = [_schedule(k) if len(inputs) == 3 else _schedule(k)[:1] for k in range(steps)]
    times = []
    for _ in range(repeat):
        fmu = FMU2Slave(
            guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="b"
        )
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        t0 = time.perf_counter()
        for k in range(steps):
            fmu.setReal(inputs, sched[k])
            fmu.doStep(currentCommunicationPoint=float(k), communicationStepSize=1.0)
            fmu.getReal(outputs)
        times.append((time.perf_counter() - t0) / steps * 1e6)
        fmu.terminate()
        fmu.freeInstance()
    shutil.rmtree(unzip, ignore_errors=True)
    return statistics.median(times)


def c_host_ns(host: Path, fmu: Path, n: int, steps: int, repeat: int, folder: Path, jitter: float = 0.0) -> float:
    """Nanoseconds per setReal + doStep + getReal of the native FMI 2.0 plant in the C host (``jitter``: the
    communication points t_k = k + U(-jitter, jitter) s, so every step ends off the 0.1 s grid)."""
    import random

    from fmu_plant.variables import variable_table

    specs = variable_table(n)
    vr = {s.name: k for k, s in enumerate(specs)}
    ins = ",".join(str(vr[f"beta[{i + 1}]"]) for i in range(n))
    outs = [str(k) for k, s in enumerate(specs) if s.kind == "output"]
    unzip = folder / f"host-{n}"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(unzip)
        import xml.etree.ElementTree as ET

        guid = ET.fromstring(z.read("modelDescription.xml")).get("guid")
    rows = folder / f"openings-{n}-{jitter:g}.txt"
    rng = random.Random(5)
    t = [0.0] + [k + rng.uniform(-jitter, jitter) for k in range(1, steps + 1)]
    with open(rows, "w") as f:
        for k in range(steps):
            s = _schedule(k)
            f.write(f"{t[k]!r} {t[k + 1] - t[k]!r} " + " ".join(repr(s[i % 3]) for i in range(n)) + "\n")
    lib = unzip / "binaries" / "linux64" / "LayeredInjectionWell.so"
    cmd = [str(host), "--run", "2", str(lib), guid, ins, ",".join(outs), str(len(outs)), str(rows), str(repeat)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.splitlines()
    assert "python-in-process no" in out
    return float(next(ln for ln in out if ln.startswith("ns-per-step")).split()[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--sweep-runs", type=int, default=40)
    ap.add_argument("--workers", type=int, default=1, help="processes of the sweeps (default 1)")
    args = ap.parse_args()

    from fmu_plant.build import build_fmu
    from fmu_plant.native import build_native_fmu
    from fmu_plant.params import load_well
    from fmu_plant.scaling import well_for_layers

    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; python {sys.version.split()[0]}")
    with tempfile.TemporaryDirectory(prefix="bench_native_") as tmp:
        tmp = Path(tmp)
        well = load_well()
        native = build_native_fmu(tmp / "n3", well, "2")
        native12 = build_native_fmu(tmp / "n12", well_for_layers(12, well), "2")
        pyfmu = build_fmu(tmp / "py", well)
        trivial = build_trivial(tmp)

        print("\n1. one step through fmpy (setReal, doStep, getReal), median of passes:")
        t_triv1 = fmpy_step_us(trivial, args.steps, args.repeat, trivial=True)
        t_triv = fmpy_step_us(trivial, args.steps, args.repeat, trivial=True, like_plant=True)
        t_nat = fmpy_step_us(native, args.steps, args.repeat)
        t_py = fmpy_step_us(pyfmu, args.steps, args.repeat)
        print(f"   trivial native FMU, 1 in, 1 out       {t_triv1:7.1f} us")
        print(f"   trivial native FMU, 3 in, 22 out      {t_triv:7.1f} us   (the plant's call pattern)")
        print(
            f"   native plant, N = 3, 3 in, 22 out     {t_nat:7.1f} us   {t_nat / t_triv:.2f}x the trivial FMU with "
            f"the same calls (target <= 2), {t_nat / t_triv1:.2f}x its own pattern"
        )
        print(f"   pythonfmu plant, N = 3, 3 in, 22 out  {t_py:7.1f} us   {t_py / t_nat:.1f}x the native plant")

        print("\n2. one step in the C host (no Python in the process):")
        cc = shutil.which("cc") or shutil.which("gcc")
        host = tmp / "fmi_c_host"
        src = ROOT / "tests" / "fmi_c_host.c"
        subprocess.run([cc, "-std=c99", "-O2", "-o", str(host), str(src), "-ldl", "-lm"], check=True)
        ns3 = c_host_ns(host, native, 3, args.steps, args.repeat, tmp)
        ns12 = c_host_ns(host, native12, 12, args.steps, args.repeat, tmp)
        print(f"   N = 3:  {ns3:8.0f} ns per step (target <= 5000)")
        print(f"   N = 12: {ns12:8.0f} ns per step ({ns12 / ns3:.1f}x N = 3; target <= 4x)")
        ns3j = c_host_ns(host, native, 3, args.steps, args.repeat, tmp, jitter=0.3)
        ns12j = c_host_ns(host, native12, 12, args.steps, args.repeat, tmp, jitter=0.3)
        print(f"   sampling jitter +-0.3 s: N = 3 {ns3j:8.0f} ns, N = 12 {ns12j:8.0f} ns per step")

        print("\n3. the 1200 s paper scenario, fusion controller (run_scenario), wall s:")
        from cosim.master import run_scenario
        from cosim.scenario import load_scenario

        sc = load_scenario("paper_flow_control")
        run_scenario(sc.replace(duration_s=10.0), ["fusion"], fmu=None)  # warm-up: the design and weights caches
        for label, fmu in (("native plant", native), ("pythonfmu plant", pyfmu), ("in-process plant", None)):
            t0 = time.perf_counter()
            run_scenario(sc, ["fusion"], fmu=fmu)
            print(f"   {label:17} {time.perf_counter() - t0:6.2f} s")

        from cosim.sweep import run_sweep
        from cosim.sweep_config import load_sweep

        sw = load_sweep("mismatch_robustness")
        print(
            f"\n   sweep mismatch_robustness, {args.sweep_runs} runs of {sw.base_scenario.duration_s:g} s, "
            f"{len(sw.controllers)} controllers, {args.workers} worker(s):"
        )
        walls = {}
        for label, fmu in (("native plant", native), ("pythonfmu plant", pyfmu)):
            t0 = time.perf_counter()
            run_sweep(sw, tmp / f"sweep-{label[:6]}", runs=args.sweep_runs, workers=args.workers, fmu=fmu, plots=False)
            walls[label] = time.perf_counter() - t0
            print(f"   {label:17} {walls[label]:6.1f} s  {60 * args.sweep_runs / walls[label]:6.1f} runs/min")
        print(f"   native / pythonfmu: {walls['native plant'] / walls['pythonfmu plant']:.2f}")


if __name__ == "__main__":
    main()
