"""Benchmark: the paper's flow-control scenario (1200 s at te = 1 s) with plant and fusion FMUs in libcosim
against our master with plant and fusion in-process (target: libcosim at most 2x); and the cost per sample of each
controller FMU through fmpy against the same controller in-process. Prints the figures, asserts nothing.

    python benchmarks/bench_engines.py [--repeat 3] [--controllers pid,mpc,cascade,fusion] [--samples 1200]

libcosim runs the folder ``waterflood export`` writes (plant, controller and set-point FMUs, OspSystemStructure.xml,
the disturbance events) with its fixed-step algorithm; its stepping time is the time of ``execution.step`` over the
run (libcosim's own time series observer records meanwhile), the whole run adds opening the system and reading the
records back. Our master's stepping time is its loop (:attr:`cosim.master.RunResult.wall_s`), the whole run adds
building the controller. Both use the same fusion weights (computed once, before any timing).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from controllers.factory import build_controller
from cosim.design import controller_config, design_model, fusion_weights
from cosim.engines import export_system, run_exported
from cosim.master import run_scenario
from cosim.plant import FmuController
from cosim.scenario import load_scenario


def _median(xs) -> float:
    return statistics.median(xs)


def closed_loop(sc, repeat: int) -> None:
    fw = fusion_weights(sc)
    ours_run, ours_loop, lc_run, lc_loop = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        system = export_system(sc, "fusion", Path(tmp) / "system", weights=list(fw.weights))
        for _ in range(repeat):
            t0 = time.perf_counter()
            res = run_scenario(sc, ["fusion"], fmu=None, weights=fw)[0]
            ours_run.append(time.perf_counter() - t0)
            ours_loop.append(res.wall_s)
            t0 = time.perf_counter()
            lc = run_exported(sc, "libcosim", system)
            lc_run.append(time.perf_counter() - t0)
            lc_loop.append(lc.wall_s)
            worst = float(np.max(np.abs(lc.table[["q[1]", "q[2]", "q[3]"]].to_numpy()
                                        - run_scenario(sc, ["fusion"], fmu=None, weights=fw,
                                                       io_delay_samples=1)[0].table[["q[1]", "q[2]", "q[3]"]]
                                        .to_numpy())))  # fmt: skip
    print(f"{sc.name}: {sc.duration_s:g} s at te = {sc.te_s:g} s ({sc.n_steps} samples), fusion, {repeat} repeats")
    print(f"  {'':<44} {'stepping (s)':>13} {'whole run (s)':>14}")
    print(f"  {'our master, plant and fusion in-process':<44} {_median(ours_loop):>13.3f} {_median(ours_run):>14.3f}")
    print(f"  {'libcosim, plant and fusion FMUs (+set-points)':<44} {_median(lc_loop):>13.3f} {_median(lc_run):>14.3f}")
    print(
        f"  ratio libcosim / ours: {_median(lc_loop) / _median(ours_loop):.2f} (stepping), "
        f"{_median(lc_run) / _median(ours_run):.2f} (whole run)   (target <= 2)"
    )
    print(f"  libcosim vs our master at io_delay_samples = 1: largest layer-flow difference {worst:.3g} m3/h")


def per_sample(sc, kinds: list[str], repeat: int, n_samples: int) -> None:
    """Each controller fed the same closed-loop measurements, in-process and as its FMU through fmpy."""
    model = design_model(sc)
    fw = fusion_weights(sc, None, model)
    from cosim.controller_fmus import build_scenario_fmus

    print(f"\ncost per control sample ({n_samples} samples of the in-process closed loop replayed, {repeat} repeats)")
    print(f"  {'controller':<10} {'in-process (us)':>16} {'FMU via fmpy (us)':>18} {'FMU / in-process':>17}")
    with tempfile.TemporaryDirectory() as tmp:
        fmus = build_scenario_fmus(sc, tmp, kinds)
        for kind in kinds:
            ref = run_scenario(sc.replace(duration_s=n_samples * sc.te_s), [kind], fmu=None)[0].table
            n = sc.n_layers
            ys = ref[[f"y_meas[{i + 1}]" for i in range(n)]].to_numpy()
            rs = ref[[f"r[{i + 1}]" for i in range(n)]].to_numpy()
            u0 = np.array(sc.initial_openings, dtype=float)
            times = {"in": [], "fmu": []}
            for _ in range(repeat):
                cfg = controller_config(sc, fw.weights if kind == "fusion" else None)
                ctrl = build_controller(kind, model, cfg)
                ctrl.reset(u0, ys[0])
                t0 = time.perf_counter()
                for k in range(len(ys)):
                    ctrl.observe_applied(ctrl.step(k * sc.te_s, ys[k], rs[k]))
                times["in"].append((time.perf_counter() - t0) / len(ys))
                fc = FmuController(fmus[kind])
                try:
                    fc.reset(u0, ys[0])
                    t0 = time.perf_counter()
                    for k in range(len(ys)):
                        fc.step(k * sc.te_s, ys[k], rs[k])
                    times["fmu"].append((time.perf_counter() - t0) / len(ys))
                finally:
                    fc.close()
            a, b = _median(times["in"]) * 1e6, _median(times["fmu"]) * 1e6
            print(f"  {kind:<10} {a:>16.1f} {b:>18.1f} {b / a:>17.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--controllers", default="pid,mpc,cascade,fusion", help="for the per-sample cost")
    ap.add_argument("--samples", type=int, default=1200, help="samples replayed for the per-sample cost")
    args = ap.parse_args(argv)
    sc = load_scenario("paper_flow_control")
    closed_loop(sc, args.repeat)
    per_sample(sc, args.controllers.split(","), args.repeat, args.samples)
    return 0


if __name__ == "__main__":
    sys.exit(main())
