"""Benchmark: wall time of the optimal-weight analysis (Sec. 3.3, Eq. 34-39) that runs before every fusion run
with ``weights = "optimal"``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_weights.py [--layers 1 3 5] [--repeat 1]

For the paper's 3-layer well with the Table 2/3 settings (``paper_flow_control``) and for N-layer wells of
:func:`fmu_plant.params.well_for_layers` (scalar PID/MPC settings), per fusion structure ("paper", "blend"):
the wall time of :func:`controllers.weights.optimal_weights` (best of ``--repeat``), the Gauss-Seidel sweeps,
the number of distinct closed-loop responses simulated and the time per response. No assertions; it only
prints figures. On a shared machine set OPENBLAS_NUM_THREADS=1: the small matrix products otherwise start
BLAS threads that compete for the cores and the figures vary tenfold.
"""

from __future__ import annotations

import argparse
import dataclasses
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
from fmu_plant.params import well_for_layers


def _structure(cfg: ControllerConfig, structure: str) -> ControllerConfig:
    if structure == "blend":
        cfg = dataclasses.replace(cfg, cascade=dataclasses.replace(cfg.cascade, structure="planned_output"))
    return dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, structure=structure))


def _time(model, cfg, repeat: int) -> tuple[float, wmod.WeightAnalysis]:
    best, wa = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        wa = wmod.optimal_weights(model, cfg)
        best = min(best, time.perf_counter() - t0)
    return best, wa


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--layers", type=int, nargs="*", default=[1, 3, 5], help="N of the generated wells")
    p.add_argument("--repeat", type=int, default=1)
    args = p.parse_args()
    cases = [("paper_flow_control (Table 2/3)", design_model(load_scenario("paper_flow_control")), None)]
    generic = ControllerConfig(
        pid=PIDSettings(kp_pct=3.0, ti_s=1.0, td_s=0.5),
        mpc=MPCSettings(q_weight=0.3, r_weight=5.0, correction=0.25),
        cascade=CascadeSettings(),
        fusion=FusionSettings(),
    )
    cases += [(f"{n}-layer well", linearize(well_for_layers(n), te=1.0), generic) for n in args.layers]
    print(f"{'case':<32} {'structure':<9} {'wall (s)':>9} {'sweeps':>6} {'responses':>9} {'ms/response':>11}")
    for name, model, cfg in cases:
        base = cfg or load_scenario("paper_flow_control").controller_config
        for structure in ("paper", "blend"):
            wall, wa = _time(model, _structure(base, structure), args.repeat)
            n = wa.responses
            print(f"{name:<32} {structure:<9} {wall:>9.2f} {wa.sweeps:>6} {n:>9} {1e3 * wall / max(n, 1):>11.1f}")


if __name__ == "__main__":
    main()
