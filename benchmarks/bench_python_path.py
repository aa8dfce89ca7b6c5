"""Benchmark: the Python path (no FMU code of ours in the controller): BLAS threads, the whole run, the weight
search, the MPC step, the start-up checks. Every figure is a ratio measured in one run, interleaved.

    python benchmarks/bench_python_path.py [--repeat 3] [--only blas run weights mpc startup fmu_import
                                           plant design] [--before DIR] [--layers 3 12]

* ``blas``: one 4 x 4 :func:`scipy.linalg.expm` (numpy, scipy, osqp, fmpy and pandas imported) with the BLAS
  threads as they are and inside :func:`fmu_plant._blas.single_blas_thread`, and :func:`fmu_plant.linear.linearize`
  both ways (the paper's 3-layer well);
* ``run``: CPU time (user + system) of the process ``waterflood run paper_flow_control --controller fusion
  --no-plots`` (plant FMU, weight cache warm) against ``python -c "import numpy, scipy, osqp, fmpy, pandas,
  pyarrow"`` (goal <= 1.6x) and ``import numpy, scipy, osqp, fmpy``; with ``--before DIR`` the same run of the
  checkout in DIR (its own FMU and cache), interleaved;
* ``weights``: CPU time of a cold :func:`controllers.weights.optimal_weights` (cache off) on the generic
  N-layer wells of ``--layers`` (goals: N = 3 <= 0.5 s, N = 12 <= 15 s), in a subprocess per figure, and of the
  checkout in DIR with ``--before`` (N = 12 takes minutes there);
* ``mpc``: the MPC of paper_flow_control (with an opening-rate bound ``du_max = 0.01`` per sample, which its
  scenario does not set: without it no bound is ever active there) in closed loop on its design model,
  set-points jumping every 100 samples, bounds active in about a quarter of the samples: median step time in samples
  without an active bound (goal <= 15 us) and with one, against OSQP's Python ``solve()`` in the same loop (an
  MPC driven through ``osqp.OSQP``'s Python interface; goal: step <= 1.5x that solve with a bound active), and
  the step of the MPC that calls OSQP in every sample (the code before the shortcut), and a bare NumPy
  closed-form DMC step on the same matrices (no checks, bounds or info: the machine's reference); a fresh
  process per set of loops, with ``--before DIR`` the checkout in DIR interleaved;
* ``startup``: what ``waterflood run``'s checks import (scenario, run size, options) before any work;
* ``plant``: the plant FMU's per-sample FMI path as the master drives it (:class:`cosim.plant.FmuPlant`: one
  getReal of every output, one setReal of the openings, one doStep; 1,200 samples, openings changing every
  sample), microseconds per call, the FMU built from each tree in a fresh process, interleaved;
* ``design``: CPU of :func:`cosim.design.design_model` for paper_flow_control in a fresh process, with an empty
  cache folder (cold) and with the one a first run left (warm), and whether the process imported
  ``scipy.linalg``;
* ``fmu_import``: CPU of importing the plant FMU's private package from an unpacked copy, with the bytecode the
  FMU ships and without it (its ``__pycache__`` folders removed), a fresh process each.

No assertion; it only prints figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _process_cpu(cmd: list[str], env: dict[str, str], cwd: Path) -> float:
    c0 = _cpu_children()
    subprocess.run(cmd, check=True, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return _cpu_children() - c0


def _env(tree: Path, **extra: str) -> dict[str, str]:
    """The environment of a measured process: ``tree`` first on the path; bytecode caching on (an installed
    package has its ``.pyc`` files; ``PYTHONDONTWRITEBYTECODE`` would compile every module of ours each run)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, "PYTHONPATH": str(tree), **extra}


def _span(xs: list[float], fmt: str = ".2f") -> str:
    return f"{statistics.median(xs):{fmt}} ({min(xs):{fmt}} - {max(xs):{fmt}})"


def bench_blas(repeat: int) -> None:
    import fmpy  # noqa: F401 - the libraries a run has loaded
    import numpy as np
    import osqp  # noqa: F401
    import pandas  # noqa: F401
    from scipy.linalg import expm

    from fmu_plant._blas import single_blas_thread
    from fmu_plant.linear import _linearize, linearize
    from fmu_plant.params import DEFAULT_WELL_FILE, load_well

    well = load_well(DEFAULT_WELL_FILE)
    M = np.array([[0.0, 1.0, 0.0, 0.0], [-2.0, -14.2, 0.0, 2.0], [100.0, 0.0, -100.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    fig: dict[str, list[float]] = {"expm, threads as they are": [], "expm, one BLAS thread": []}
    fig.update({"linearize, threads as they are": [], "linearize, one BLAS thread": []})
    for _ in range(repeat):
        for label, limited in (("threads as they are", False), ("one BLAS thread", True)):
            t0 = time.perf_counter()
            if limited:
                with single_blas_thread():
                    for _ in range(20):
                        expm(M)
            else:
                for _ in range(20):
                    expm(M)
            fig[f"expm, {label}"].append((time.perf_counter() - t0) / 20 * 1e3)
            t0 = time.perf_counter()
            (linearize if limited else _linearize)(well, None, None, 1.0)
            fig[f"linearize, {label}"].append((time.perf_counter() - t0) * 1e3)
    print("BLAS threads (ms per call, median (range) over the repeats):")
    for k, v in fig.items():
        print(f"  {k:<34} {_span(v, '.3f')}")


def bench_run(repeat: int, before: Path | None) -> None:
    run = ["-m", "cosim.cli", "run", "paper_flow_control", "--controller", "fusion", "--no-plots", "--no-progress"]
    trees = {"this tree": ROOT} | ({"before": before} if before else {})
    with tempfile.TemporaryDirectory() as tmp:
        cases = {
            "floor: numpy scipy osqp fmpy pandas pyarrow": (
                [PY, "-c", "import numpy, scipy, osqp, fmpy, pandas, pyarrow"],
                _env(ROOT),
                ROOT,
            ),
            "numpy scipy osqp fmpy": ([PY, "-c", "import numpy, scipy, osqp, fmpy"], _env(ROOT), ROOT),
        }
        for name, tree in trees.items():
            env = _env(tree, WATERFLOOD_CACHE_DIR=str(Path(tmp) / f"cache-{name}"))
            cmd = [PY, *run, "--out", str(Path(tmp) / f"out-{name}")]
            _process_cpu(cmd, env, tree)  # builds the FMU if missing, fills the weight cache
            cases[f"run, {name}"] = (cmd, env, tree)
        cpu: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(repeat):
            for k, (cmd, env, cwd) in cases.items():
                cpu[k].append(_process_cpu(cmd, env, cwd))
    floor = cpu["floor: numpy scipy osqp fmpy pandas pyarrow"]
    small = cpu["numpy scipy osqp fmpy"]
    print("whole processes, CPU s, median (range); ratios per repeat (same round):")
    for k, v in cpu.items():
        line = f"  {k:<46} {_span(v)}"
        if k.startswith("run"):
            r1 = [a / b for a, b in zip(v, floor, strict=True)]
            r2 = [a / b for a, b in zip(v, small, strict=True)]
            line += f"   {min(r1):.2f} - {max(r1):.2f}x the floor (goal <= 1.6)"
            line += f", {min(r2):.2f} - {max(r2):.2f}x numpy..fmpy"
        print(line)


_WEIGHTS = """
import os, sys, time
os.environ["WATERFLOOD_WEIGHT_CACHE"] = "0"
from controllers.cascade import CascadeSettings
from controllers.factory import ControllerConfig
from controllers.fusion import FusionSettings
from controllers.mpc import MPCSettings
from controllers.pid import PIDSettings
from controllers.weights import optimal_weights
from fmu_plant.linear import linearize
from fmu_plant.scaling import well_for_layers
cfg = ControllerConfig(pid=PIDSettings(kp_pct=3.0, ti_s=1.0, td_s=0.5),
                       mpc=MPCSettings(q_weight=0.3, r_weight=5.0, correction=0.25),
                       cascade=CascadeSettings(), fusion=FusionSettings())
model = linearize(well_for_layers(int(sys.argv[1])), te=1.0)
c0 = time.process_time()
wa = optimal_weights(model, cfg)
print(time.process_time() - c0, wa.responses, " ".join(f"{w:.6f}" for w in wa.weights))
"""


def bench_weights(layers: list[int], repeat: int, before: Path | None) -> None:
    trees = {"this tree": ROOT} | ({"before": before} if before else {})
    print("cold weight search (cache off), generic N-layer wells, CPU s of the search, median (range):")
    for n in layers:
        res: dict[str, list[float]] = {k: [] for k in trees}
        weights: dict[str, str] = {}
        for _ in range(repeat):
            for name, tree in trees.items():
                out = subprocess.run(
                    [PY, "-c", _WEIGHTS, str(n)], check=True, env=_env(tree), cwd=tree, capture_output=True, text=True
                ).stdout.split()
                res[name].append(float(out[0]))
                weights[name] = f"{out[1]} responses, w = [{', '.join(out[2:])}]"
        goal = {3: "<= 0.5", 12: "<= 15"}.get(n, "")
        for name in trees:
            print(f"  N = {n:<3} {name:<10} {_span(res[name])} s  (goal {goal})  {weights[name]}")
        if before:
            r = [b / a for a, b in zip(res["this tree"], res["before"], strict=True)]
            print(f"  N = {n:<3} speed-up in the same round: {min(r):.1f} - {max(r):.1f}x")


def _mpc_figures(samples: int = 1200) -> dict[str, float]:
    """One closed loop per MPC variant (see the module docstring): median step times, us."""
    import numpy as np

    from controllers.factory import build_controller
    from controllers.paper import PAPER_WEIGHTS
    from cosim.design import controller_config, design_model
    from cosim.scenario import load_scenario

    sc = load_scenario("paper_flow_control")
    model = design_model(sc)
    cfg = controller_config(sc, PAPER_WEIGHTS)
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, du_max=0.01))
    rng = np.random.default_rng(3)
    q = np.asarray(model.q_bar, dtype=float)
    r_seq = np.repeat(q[None, :] * rng.uniform(0.5, 1.6, size=(samples // 100 + 1, q.size)), 100, axis=0)[:samples]
    A, B, C = (np.asarray(M, dtype=float) for M in (model.A, model.B, model.C))
    beta_bar = np.asarray(model.beta_bar, dtype=float)
    mpcs = {"shortcut": build_controller("mpc", model, cfg), "osqp always": build_controller("mpc", model, cfg)}
    mpcs["osqp always"]._closed_form_when_inactive = False
    py = build_controller("mpc", model, cfg)  # OSQP's Python interface, every sample: its solve() is the floor
    py._closed_form_when_inactive, py._osqp_solver = False, None
    mpcs["osqp python"] = py
    fig: dict[str, float] = {}
    for name, mpc in mpcs.items():
        x = np.zeros(A.shape[0])
        y = q.copy()
        mpc.reset(beta_bar, y)
        times: dict[bool, list[float]] = {True: [], False: []}
        solves: list[float] = []
        for k in range(samples):
            t0 = time.perf_counter()
            u = mpc.step(float(k), y, r_seq[k])
            dt = (time.perf_counter() - t0) * 1e6
            info = mpc.info
            active = info["qp_active"] > 0
            times[active].append(dt)
            if active:
                solves.append(info["qp_solve_us"])
            x = A @ x + B @ (u - beta_bar)
            y = q + C @ x
        for active in (False, True):
            fig[f"{name}, {'bound active' if active else 'no bound active'}"] = statistics.median(times[active])
        if name == "osqp python":
            fig["osqp python solve(), bound active"] = statistics.median(solves)
    # the machine's reference: a bare NumPy closed-form DMC step (Eq. 16b, 18, 19; clip, prediction update) on
    # the same MPC's matrices, no checks, no bounds, no info
    m = mpcs["shortcut"]
    n, P, Nm, K, aN, h = m.n_loops, m.P, m.Nm, m._K, m._aN, m.h
    u_min, u_max = m.u_min, m.u_max
    pred, ua = np.repeat(q, Nm), beta_bar.copy()
    x, y = np.zeros(A.shape[0]), q.copy()
    bare: list[float] = []
    for k in range(samples):
        t0 = time.perf_counter()
        yv, rv = np.array(y, dtype=float), np.array(r_seq[k], dtype=float)
        p2 = pred.reshape(n, Nm)
        e = yv - p2[:, 0]
        free = np.empty((n, Nm))
        free[:, :-1] = p2[:, 1:] + (h * e)[:, None]
        free[:, -1] = free[:, -2]
        du = K @ (rv[:, None] - free[:, :P]).reshape(-1)
        u = np.minimum(np.maximum(ua + du, u_min), u_max)
        pred = free.reshape(-1) + aN @ (u - ua)
        ua = u
        bare.append((time.perf_counter() - t0) * 1e6)
        x = A @ x + B @ (u - beta_bar)
        y = q + C @ x
    fig["bare NumPy closed-form DMC step (reference)"] = statistics.median(bare)
    return fig


def bench_mpc(repeat: int, before: Path | None) -> None:
    trees = {"this tree": ROOT} | ({"before": before} if before else {})
    figs: dict[str, dict[str, list[float]]] = {name: {} for name in trees}
    for _ in range(repeat):  # a fresh process per loop set, the trees interleaved
        for name, tree in trees.items():
            out = subprocess.run(
                [PY, str(Path(__file__).resolve()), "--mpc-json"],
                check=True,
                env=_env(tree),
                cwd=tree,
                capture_output=True,
                text=True,
            ).stdout
            for k, v in json.loads(out.splitlines()[-1]).items():
                figs[name].setdefault(k, []).append(v)
    print("MPC step of paper_flow_control (1200 samples, median per loop, us, median (range) over processes):")
    for name, fig in figs.items():
        print(f"  {name}:")
        for k, v in fig.items():
            print(f"    {k:<44} {_span(v, '.1f')}")
        floor = fig["osqp python solve(), bound active"]
        ratio = [a / b for a, b in zip(fig["shortcut, bound active"], floor, strict=True)]
        print(f"    bound active: step / OSQP's Python solve() {min(ratio):.2f} - {max(ratio):.2f} (goal <= 1.5)")
        cf = fig["shortcut, no bound active"]
        ref = [a / b for a, b in zip(cf, fig["bare NumPy closed-form DMC step (reference)"], strict=True)]
        span = f"{min(cf):.1f} - {max(cf):.1f} us (goal <= 15)"
        print(f"    no bound active: {span}, {min(ref):.2f} - {max(ref):.2f}x the bare step")


_FMU_IMPORT = """
import importlib, sys, time
sys.dont_write_bytecode = True
import numpy, pythonfmu  # noqa: F401 - loaded before the FMU in a run
sys.path.insert(0, sys.argv[1])
t0 = time.process_time()
importlib.import_module(sys.argv[2] + ".slave")
print(time.process_time() - t0)
"""


def bench_fmu_import(repeat: int) -> None:
    """CPU of importing the plant FMU's private package from an unpacked copy (what every run's fmi2Instantiate
    does), with the bytecode the FMU ships and with its ``__pycache__`` folders removed (the FMUs before)."""
    import shutil
    import zipfile

    from fmu_plant.build import FMU_NAME, build_fmu
    from fmu_plant.fmi import fmu_module_names

    with tempfile.TemporaryDirectory() as tmp:
        fmu = build_fmu(Path(tmp) / "fmu", n_layers=3)
        _, package = fmu_module_names(fmu)
        res: dict[str, list[float]] = {"shipped bytecode": [], "sources only": []}
        for name in res:
            with zipfile.ZipFile(fmu) as z:
                z.extractall(Path(tmp) / name)
            if name == "sources only":
                for cache in sorted((Path(tmp) / name).rglob("__pycache__")):
                    shutil.rmtree(cache)
        for _ in range(repeat):
            for name in res:
                resources = str(Path(tmp) / name / "resources")
                out = subprocess.run(
                    [PY, "-c", _FMU_IMPORT, resources, package], check=True, capture_output=True, text=True
                ).stdout
                res[name].append(float(out) * 1e3)
    print(f"importing the plant FMU's package ({FMU_NAME}, unpacked), CPU ms, median (range):")
    for name, v in res.items():
        print(f"  {name:<18} {_span(v, '.1f')}")


_PLANT = """
import json, math, sys, tempfile, time
from pathlib import Path
from cosim.master import output_names, plant_parameters
from cosim.plant import FmuPlant
from cosim.scenario import load_scenario
from fmu_plant.build import build_fmu
sc = load_scenario("paper_flow_control")
n = sc.n_layers
fmu = build_fmu(Path(tempfile.mkdtemp()), n_layers=n)
plant = FmuPlant(fmu)
plant.start(0.0, plant_parameters(sc.well, sc.initial_openings, 0.1),
            {**{f"beta[{i + 1}]": sc.initial_openings[i] for i in range(n)}, "beta0": sc.ground_valve})
refs = plant.value_references(output_names(n))
clock = time.perf_counter
tg = ts = td = 0.0
N = 1200
for k in range(N):
    beta = [0.35 + 0.1 * math.sin(0.05 * k + i) for i in range(n)]
    a = clock(); plant.get_refs(refs); b = clock(); plant.set_inputs(beta, sc.ground_valve); c = clock()
    plant.do_step(float(k), 1.0); d = clock()
    tg += b - a; ts += c - b; td += d - c
plant.close()
print(json.dumps({"getReal, every output": tg / N * 1e6, "setReal, the openings": ts / N * 1e6,
                  "doStep": td / N * 1e6, "the three": (tg + ts + td) / N * 1e6}))
"""


def bench_plant(repeat: int, before: Path | None) -> None:
    trees = {"this tree": ROOT} | ({"before": before} if before else {})
    figs: dict[str, dict[str, list[float]]] = {name: {} for name in trees}
    for _ in range(repeat):
        for name, tree in trees.items():
            out = subprocess.run(
                [PY, "-c", _PLANT], check=True, env=_env(tree), cwd=tree, capture_output=True, text=True
            ).stdout
            for k, v in json.loads(out.splitlines()[-1]).items():
                figs[name].setdefault(k, []).append(v)
    print("the plant FMU's per-sample FMI path (FmuPlant through fmpy, 1200 samples), us per call, median (range):")
    for name, fig in figs.items():
        print(f"  {name}:")
        for k, v in fig.items():
            print(f"    {k:<24} {_span(v, '.1f')}")
    if before:
        r = [a / b for a, b in zip(figs["this tree"]["the three"], figs["before"]["the three"], strict=True)]
        print(f"  this tree / before, the three calls, per repeat: {min(r):.2f} - {max(r):.2f}")


_DESIGN = """
import sys, time
from cosim.scenario import load_scenario
sc = load_scenario("paper_flow_control")
t0 = time.process_time()
from cosim.design import design_model
design_model(sc)
print(time.process_time() - t0, "scipy.linalg" in sys.modules)
"""


def bench_design(repeat: int, before: Path | None) -> None:
    trees = {"this tree": ROOT} | ({"before": before} if before else {})
    res: dict[str, list[float]] = {}
    linalg: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeat):
            for name, tree in trees.items():
                warm = str(Path(tmp) / f"warm-{name}")
                for state, folder in (("cold", str(Path(tmp) / f"cold-{name}-{r}")), ("warm", warm)):
                    env = _env(tree, WATERFLOOD_CACHE_DIR=folder)
                    if state == "warm" and r == 0:
                        subprocess.run([PY, "-c", _DESIGN], check=True, env=env, cwd=tree, capture_output=True)
                    out = subprocess.run(
                        [PY, "-c", _DESIGN], check=True, env=env, cwd=tree, capture_output=True, text=True
                    ).stdout.split()
                    res.setdefault(f"{name}, {state}", []).append(float(out[0]) * 1e3)
                    linalg[f"{name}, {state}"] = out[1]
    print("design_model(paper_flow_control) in a fresh process (its imports included), CPU ms, median (range):")
    for k, v in res.items():
        print(f"  {k:<20} {_span(v, '.1f')}  scipy.linalg imported: {linalg[k]}")


_STARTUP = """
import sys, time
t0 = time.process_time()
from cosim.scenario import load_scenario
from cosim.cli._options import check_run_size
sc = load_scenario("paper_flow_control")
check_run_size(sc, ["fusion"], "duration_s")
heavy = [m for m in ("pandas", "pyarrow", "osqp", "scipy.sparse", "scipy.linalg", "fmpy", "matplotlib", "control")
         if m in sys.modules]
print(time.process_time() - t0, ",".join(heavy) or "none")
"""


def bench_startup(repeat: int, before: Path | None) -> None:
    trees = {"this tree": ROOT} | ({"before": before} if before else {})
    res: dict[str, list[float]] = {k: [] for k in trees}
    heavy: dict[str, str] = {}
    for _ in range(repeat):
        for name, tree in trees.items():
            out = subprocess.run(
                [PY, "-c", _STARTUP], check=True, env=_env(tree), cwd=tree, capture_output=True, text=True
            ).stdout.split()
            res[name].append(float(out[0]))
            heavy[name] = out[1]
    print("a run's checks (load the scenario, size check), CPU s in the process, and what they imported:")
    for name in trees:
        print(f"  {name:<10} {_span(res[name], '.3f')} s  heavy modules: {heavy[name]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--only",
        nargs="*",
        default=["blas", "run", "weights", "mpc", "startup", "fmu_import", "plant", "design"],
    )
    ap.add_argument("--before", type=Path, default=None, help="another checkout to compare with, same run")
    ap.add_argument("--layers", type=int, nargs="*", default=[3, 12])
    ap.add_argument("--mpc-json", action="store_true", help=argparse.SUPPRESS)  # one set of MPC loops, as JSON
    args = ap.parse_args(argv)
    if args.mpc_json:
        print(json.dumps(_mpc_figures()))
        return 0
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")
    if args.before is not None and not (args.before / "cosim").is_dir():
        ap.error(f"--before must be a checkout of the project, got {args.before}")
    for part in args.only:
        {
            "blas": lambda: bench_blas(args.repeat),
            "run": lambda: bench_run(args.repeat, args.before),
            "weights": lambda: bench_weights(args.layers, args.repeat, args.before),
            "mpc": lambda: bench_mpc(args.repeat, args.before),
            "startup": lambda: bench_startup(args.repeat, args.before),
            "fmu_import": lambda: bench_fmu_import(args.repeat),
            "plant": lambda: bench_plant(args.repeat, args.before),
            "design": lambda: bench_design(args.repeat, args.before),
        }[part]()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
