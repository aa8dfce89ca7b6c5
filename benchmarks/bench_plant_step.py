"""Benchmark: one plant communication step through fmpy, against a trivial pythonfmu FMU in the same run.

    python benchmarks/bench_plant_step.py [--steps 600] [--repeat 5] [--te 1.0] [--jitter 0.0] [--profile]
                                          [--before CHECKOUT]

Three FMUs are built into a temporary folder: a trivial pythonfmu FMU (one input, one output, doStep copies the
input to the output: the floor of any pythonfmu step), and the plant FMU for N = 3 and N = 12 layers
(:func:`fmu_plant.scaling.well_for_layers`, :func:`fmu_plant.build.build_fmu`). Each is stepped through fmpy the
way the master steps the plant (:class:`cosim.plant.FmuPlant`): set the N openings and the ground valve, doStep,
get every output. The openings change at every sample (a slow sine per layer), so every delayed channel has a
command switch to integrate in every step. ``--jitter J`` moves each communication point by a uniform offset
in [-J, J] s (the master's sampling jitter), so communication points fall off the micro-step grid.

Printed: the median microseconds per step of each repetition, their range over the repetitions, and the ratios
that count on a shared machine (N = 3 to the trivial FMU, N = 12 to N = 3) from the same run. ``--profile``
adds a cProfile breakdown of the N = 3 plant step in-process (the slave class called directly).
``--before CHECKOUT`` also builds the plant FMUs from another checkout of the project (for instance main's, with
``git worktree add ../before main``) in a subprocess run there, and steps them in the same run, so that before
and after are measured against the same floor (each FMU carries its own private copy of the physics).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import math
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

_TRIVIAL_SOURCE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class TrivialCopy(Fmi2Slave):
    """One input, one output; doStep copies the input to the output."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = self.u
        return True
'''


def build_trivial_fmu(out_dir: Path) -> Path:
    """The trivial pythonfmu FMU (the floor), built into ``out_dir``."""
    from pythonfmu.builder import FmuBuilder

    out_dir.mkdir(parents=True, exist_ok=True)
    script = out_dir / "trivialcopy.py"
    script.write_text(_TRIVIAL_SOURCE, encoding="utf-8")
    return Path(FmuBuilder.build_FMU(script, dest=out_dir))


def build_plant_elsewhere(checkout: Path, out_dir: Path, n_layers: int, micro_step_s: float) -> Path:
    """The plant FMU built by the code of another checkout (a subprocess started in it)."""
    code = (
        "import sys; from fmu_plant.build import build_fmu; "
        f"print(build_fmu({str(out_dir)!r}, n_layers={n_layers}, micro_step_s={micro_step_s!r}))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=checkout, capture_output=True, text=True, check=False, timeout=600
    )
    if done.returncode != 0:
        raise RuntimeError(f"building the plant FMU in {checkout} failed: {done.stderr.strip()[-400:]}")
    return Path(done.stdout.strip().splitlines()[-1])


def _openings(n: int, k: int) -> list[float]:
    return [0.45 + 0.1 * math.sin(0.05 * k + 0.7 * i) for i in range(n)]


class _Stepper:
    """An fmpy FMU2Slave instance and the value references the master uses."""

    def __init__(self, path: Path, name: str) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        md = read_model_description(str(path))
        self.unzip = extract(str(path))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        self.inputs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
        self.outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        self.n_layers = sum(1 for name_ in vr if name_.startswith("beta["))
        self.fmu = FMU2Slave(
            guid=md.guid, unzipDirectory=self.unzip, modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name
        )

    def run(self, n_steps: int, te: float, offsets: np.ndarray) -> list[float]:
        """Step ``n_steps`` times; the wall time of every step (set, doStep, get), s."""
        fmu = self.fmu
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        n = self.n_layers
        walls = []
        clock = time.perf_counter
        t = 0.0
        for k in range(n_steps):
            t_next = (k + 1) * te + offsets[k + 1]
            values = [*_openings(n, k), 1.0] if n else [float(k)]
            t0 = clock()
            fmu.setReal(self.inputs, values)
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t)
            fmu.getReal(self.outputs)
            walls.append(clock() - t0)
            t = t_next
        fmu.terminate()
        fmu.freeInstance()
        return walls


def _profile_in_process(n_steps: int, te: float, offsets: np.ndarray) -> str:
    """cProfile of the N = 3 plant slave stepped in-process (set inputs, doStep, get every output)."""
    from fmu_plant.slave import LayeredInjectionWell
    from fmu_plant.variables import variable_table

    slave = LayeredInjectionWell(instance_name="profile")
    specs = variable_table(3)
    vr = {v.name: ref for ref, v in slave.vars.items()}
    inputs = [vr[s.name] for s in specs if s.kind == "input"]
    outputs = [vr[s.name] for s in specs if s.kind == "output"]
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    prof = cProfile.Profile()
    t = 0.0
    prof.enable()
    for k in range(n_steps):
        t_next = (k + 1) * te + offsets[k + 1]
        slave.set_real(inputs, [*_openings(3, k), 1.0])
        slave.do_step(t, t_next - t)
        slave.get_real(outputs)
        t = t_next
    prof.disable()
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.sort_stats("tottime").print_stats(18)
    return out.getvalue()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600, help="communication steps per repetition")
    ap.add_argument("--repeat", type=int, default=5, help="repetitions (each a fresh instance)")
    ap.add_argument("--te", type=float, default=1.0, help="communication step, s")
    ap.add_argument("--jitter", type=float, default=0.0, help="uniform jitter of the communication points, s")
    ap.add_argument("--profile", action="store_true", help="also print a cProfile breakdown of the N = 3 step")
    ap.add_argument("--before", type=Path, default=None, help="also time the plant FMUs built by this checkout")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.repeat < 1 or not args.te > 0 or not 0 <= args.jitter < args.te / 2:
        print("bench_plant_step: need --steps >= 1, --repeat >= 1, --te > 0 and 0 <= --jitter < te/2", file=sys.stderr)
        return 2
    from fmu_plant.build import build_fmu

    offsets = np.random.default_rng(12).uniform(-args.jitter, args.jitter, args.steps + 1) if args.jitter else None
    offsets = np.zeros(args.steps + 1) if offsets is None else offsets
    offsets[0] = 0.0
    if args.before is not None and not (args.before / "fmu_plant" / "build.py").is_file():
        print(f"bench_plant_step: --before {args.before}: not a checkout of the project", file=sys.stderr)
        return 2
    keys = ["trivial", "N=3", "N=12"] + (["before N=3", "before N=12"] if args.before else [])
    med: dict[str, list[float]] = {k: [] for k in keys}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = {"trivial": build_trivial_fmu(tmp / "trivial")}
        for n in (3, 12):
            paths[f"N={n}"] = build_fmu(tmp / f"plant{n}", n_layers=n, micro_step_s=args.te / 10.0)
            if args.before:
                before_dir = (tmp / f"before{n}").resolve()
                paths[f"before N={n}"] = build_plant_elsewhere(args.before.resolve(), before_dir, n, args.te / 10.0)
        steppers = {k: _Stepper(p, f"bench_{k}") for k, p in paths.items()}
        for _ in range(args.repeat):  # interleaved, so that machine load hits every FMU alike
            for key, st in steppers.items():
                walls = st.run(args.steps, args.te, offsets)
                med[key].append(1e6 * statistics.median(walls))
    print(
        f"plant step through fmpy: {args.steps} steps of te = {args.te:g} s, jitter {args.jitter:g} s, "
        f"{args.repeat} repetitions (median us/step of each; range over repetitions)"
    )
    for key, vals in med.items():
        print(f"  {key:11s}: median {statistics.median(vals):8.1f} us   range {min(vals):8.1f} .. {max(vals):8.1f} us")

    def ratio(num: str, den: str, goal: str) -> None:
        r = [a / b for a, b in zip(med[num], med[den], strict=True)]
        label = f"{num} / {den}"
        print(f"  {label:22s}: median {statistics.median(r):5.1f}x  range {min(r):5.1f} .. {max(r):5.1f}x  {goal}")

    ratio("N=3", "trivial", "(goal <= 10x)")
    ratio("N=12", "N=3", "(goal <= 4x)")
    if args.before:
        ratio("before N=3", "trivial", "")
        ratio("before N=12", "before N=3", "")
        ratio("before N=3", "N=3", "(speed-up)")
        ratio("before N=12", "N=12", "(speed-up)")
    if args.profile:
        print("\ncProfile of the N = 3 plant step in-process (slave class called directly), by own time:")
        print(_profile_in_process(args.steps, args.te, offsets))
    return 0


if __name__ == "__main__":
    sys.exit(main())
