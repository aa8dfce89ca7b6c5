"""Benchmark: wall time of the optimal-weight analysis (Sec. 3.3, Eq. 34-39) that runs before every fusion run
with ``weights = "optimal"``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_weights.py [--layers 1 3 5] [--repeat 1] [--structures paper blend]

For the paper's 3-layer well with the Table 2/3 settings (``paper_flow_control``) and for N-layer wells of
:func:`fmu_plant.scaling.well_for_layers` (scalar PID/MPC settings), per fusion structure ("paper", "blend"):
the wall time of :func:`controllers.weights.optimal_weights` (best of ``--repeat``), the Gauss-Seidel sweeps,
the number of distinct closed-loop responses simulated and the time per response, all with the weight cache
switched off (``WATERFLOOD_WEIGHT_CACHE=0``: the analysis itself). ``cpu (s)`` is the process's CPU time of
the same call (the figure to compare when the machine is shared). Then, for the first case and structure, the
cache: the first call (computed and written), a call that reads the on-disk entry (memory cleared), and a
call from memory. No assertions; it only prints figures. On a shared machine set OPENBLAS_NUM_THREADS=1: the
small matrix products otherwise start BLAS threads that compete for the cores and the figures vary tenfold.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time

from controllers import weights as wmod
from controllers.cascade import CascadeSettings
from controllers.factory import ControllerConfig
from controllers.fusion import FusionSettings
from controllers.mpc import MPCSettings
from controllers.pid import PIDSettings
from cosim.design import design_model
from cosim.scenario import load_scenario
from fmu_plant.linear import linearize
from fmu_plant.scaling import well_for_layers


def _structure(cfg: ControllerConfig, structure: str) -> ControllerConfig:
    if structure == "blend":
        cfg = dataclasses.replace(cfg, cascade=dataclasses.replace(cfg.cascade, structure="planned_output"))
    return dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, structure=structure))


def _time(model, cfg, repeat: int) -> tuple[float, float, wmod.WeightAnalysis]:
    """Best wall time and CPU time of ``repeat`` uncached analyses, s."""
    best, cpu, wa = float("inf"), float("inf"), None
    old = os.environ.get(wmod.CACHE_ENV)
    os.environ[wmod.CACHE_ENV] = "0"
    try:
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            wa = wmod.optimal_weights(model, cfg)
            best = min(best, time.perf_counter() - t0)
            cpu = min(cpu, time.process_time() - c0)
    finally:
        if old is None:
            os.environ.pop(wmod.CACHE_ENV)
        else:
            os.environ[wmod.CACHE_ENV] = old
    return best, cpu, wa


def _cached(model, cfg) -> list[tuple[str, float]]:
    """Wall times of a first (computing) call, a call from the disk cache and one from memory, s."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        old = os.environ.get(wmod.CACHE_DIR_ENV)
        os.environ[wmod.CACHE_DIR_ENV] = tmp
        os.environ.pop(wmod.CACHE_ENV, None)
        try:
            wmod.clear_weight_cache()
            for what in ("computed and written", "from disk", "from memory"):
                if what == "from disk":
                    wmod.clear_weight_cache()
                t0 = time.perf_counter()
                wmod.optimal_weights(model, cfg)
                out.append((what, time.perf_counter() - t0))
        finally:
            wmod.clear_weight_cache()
            if old is None:
                os.environ.pop(wmod.CACHE_DIR_ENV)
            else:
                os.environ[wmod.CACHE_DIR_ENV] = old
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--layers", type=int, nargs="*", default=[1, 3, 5], help="N of the generated wells")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--structures", nargs="*", default=["paper", "blend"], choices=["paper", "blend"])
    p.add_argument("--no-paper-case", action="store_true", help="only the generated wells")
    args = p.parse_args()
    cases = []
    if not args.no_paper_case:
        cases.append(("paper_flow_control (Table 2/3)", design_model(load_scenario("paper_flow_control")), None))
    generic = ControllerConfig(
        pid=PIDSettings(kp_pct=3.0, ti_s=1.0, td_s=0.5),
        mpc=MPCSettings(q_weight=0.3, r_weight=5.0, correction=0.25),
        cascade=CascadeSettings(),
        fusion=FusionSettings(),
    )
    cases += [(f"{n}-layer well", linearize(well_for_layers(n), te=1.0), generic) for n in args.layers]
    head = f"{'case':<32} {'structure':<9} {'wall (s)':>9} {'cpu (s)':>8} {'sweeps':>6} {'responses':>9}"
    print(f"{head} {'ms/response':>11}  weights")
    for name, model, cfg in cases:
        base = cfg or load_scenario("paper_flow_control").controller_config
        for structure in args.structures:
            wall, cpu, wa = _time(model, _structure(base, structure), args.repeat)
            n = wa.responses
            w = ", ".join(f"{x:.5f}" for x in wa.weights)
            print(
                f"{name:<32} {structure:<9} {wall:>9.2f} {cpu:>8.2f} {wa.sweeps:>6} {n:>9} "
                f"{1e3 * wall / max(n, 1):>11.1f}  [{w}]"
            )
    if cases and args.structures:
        name, model, cfg = cases[0]
        base = cfg or load_scenario("paper_flow_control").controller_config
        print(f"cache, {name}, {args.structures[0]}:")
        for what, wall in _cached(model, _structure(base, args.structures[0])):
            print(f"  {what:<22} {1e3 * wall:10.1f} ms")


if __name__ == "__main__":
    main()
