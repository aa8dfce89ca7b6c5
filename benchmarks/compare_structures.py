"""Table 3 of every cascade and fusion structure on a scenario, with the optimal weights of each fusion.

Prints, for the in-process plant: the optimal weights w* of every fusion variant (paper; paper with the
diagonal set-point map; paper designed on Eq. 23b's superposition; blend), with the Eq. 39 case of every loop,
W* and the wall time of the analysis; how far the superposition is from the closed-loop design model; then
the Table 3 metrics of pid, mpc, the cascade (paper, paper with the diagonal set-point map, planned_output)
and the fusion (every variant with its own w*, paper and blend with the paper's weights), and the overshoot
and settling time of the set-point steps at 150 s (layer 1) and 300 s (layers 2 and 3), the steps every
wave-code transition is like. Run with OPENBLAS_NUM_THREADS=1 on a shared machine.

    python benchmarks/compare_structures.py [--scenario paper_flow_control] [--duration S]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import pandas as pd

from controllers.decoupler import StaticDecoupler
from controllers.paper import PAPER_WEIGHTS
from controllers.pid import PID
from controllers.structures import generalized_model
from controllers.weights import optimal_weights
from cosim.design import design_model
from cosim.master import metrics_spec, run_scenario
from cosim.metrics import overshoot_pct, settling_time, table3
from cosim.scenario import load_scenario


def _variant(sc, cascade=None, fusion=None):
    cfg = sc.controller_config
    if cascade:
        cfg = dataclasses.replace(cfg, cascade=dataclasses.replace(cfg.cascade, **cascade))
    if fusion:
        cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, **fusion))
    return sc.replace(controller_config=cfg)


def _step_metrics(df: pd.DataFrame, t0: float, t1: float, loop: int) -> tuple[float, float]:
    t = df["time"].to_numpy()
    y = df[f"q[{loop}]"].to_numpy()
    r = df[f"r[{loop}]"].to_numpy()
    before, after = float(r[t < t0][-1]), float(r[t >= t0][0])
    y0 = float(y[t < t0][-1])
    return overshoot_pct(t, y, t0, t1, y0, after), settling_time(t, y, t0, t1, before, after)


def _design_model_difference(sc, model, weights: dict) -> None:
    """How far Eq. 23b's two-copy superposition is from the closed loop that runs (step responses)."""
    cfg = sc.controller_config
    pid = PID(cfg.pid, model.n_layers, model.te)
    dec = StaticDecoupler.from_linear_model(model)
    print("\ngeneralized system, superposition against closed loop (max over 300 step coefficients):")
    for name, w in weights.items():
        a = generalized_model(model, pid, dec, w).step_coefficients(300)
        b = generalized_model(model, pid, dec, w, form="superposition").step_coefficients(300)
        diag = np.abs(a - b)[np.arange(model.n_layers), np.arange(model.n_layers)]
        worst, scale = float(np.max(np.abs(a - b))), float(np.max(np.abs(a)))
        print(
            f"  {name} w = {np.round(w, 4).tolist()}: max |difference| {worst:.4f} m^3/h per unit opening "
            f"({100 * worst / scale:.1f} % of the largest coefficient; diagonal channels "
            f"{100 * diag.max() / scale:.1f} %)"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper_flow_control")
    p.add_argument("--duration", type=float, default=None, help="shorten the scenario, s")
    args = p.parse_args()
    sc = load_scenario(args.scenario)
    if args.duration:
        sc = sc.replace(duration_s=args.duration)
    model = design_model(sc)
    print(f"scenario {sc.name}, {sc.duration_s:g} s, in-process plant")
    fusions = {
        "paper": _variant(sc, fusion={"structure": "paper"}),
        "paper diagonal": _variant(sc, cascade={"setpoint_map": "diagonal"}, fusion={"structure": "paper"}),
        "paper superposition": _variant(sc, fusion={"structure": "paper", "generalized_model": "superposition"}),
        "blend": _variant(sc, cascade={"structure": "planned_output"}, fusion={"structure": "blend"}),
    }
    w_star = {}
    for name, v in fusions.items():
        t = time.perf_counter()
        wa = optimal_weights(model, v.controller_config)
        wall = time.perf_counter() - t
        w_star[name] = wa.weights
        print(f"\n{name} fusion: w* = {np.round(wa.weights, 4).tolist()} ({wa.sweeps} sweeps, {wall:.2f} s)")
        for i in range(model.n_layers):
            free = " U ".join(f"[{lo:.4f}, {hi:.4f}]" for lo, hi in wa.free_sets[i]) or "none"
            print(f"  loop {i + 1}: cascade overshoot {100 * wa.cascade_overshoot[i]:.3f} %, W* = {free}: {wa.rule[i]}")
    _design_model_difference(sc, model, {"paper-w": np.array(PAPER_WEIGHTS), "w*": w_star["paper"]})
    runs = {
        "pid": (sc, "pid", None),
        "mpc": (sc, "mpc", None),
        "cascade paper": (_variant(sc, cascade={"structure": "paper"}), "cascade", None),
        "cascade paper diagonal": (
            _variant(sc, cascade={"structure": "paper", "setpoint_map": "diagonal"}),
            "cascade",
            None,
        ),
        "cascade planned_output": (_variant(sc, cascade={"structure": "planned_output"}), "cascade", None),
        **{f"fusion {name} w*": (v, "fusion", w_star[name]) for name, v in fusions.items()},
        **{f"fusion {name} paper-w": (fusions[name], "fusion", PAPER_WEIGHTS) for name in ("paper", "blend")},
    }
    tables = {}
    for name, (v, kind, w) in runs.items():
        (res,) = run_scenario(v, [kind], fmu=None, weights=None if w is None else list(w))
        tables[name] = res.table
    t3 = table3(tables, metrics_spec(sc))
    cols = ["sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "t_s_max", "sum_Lu", "IAE"]
    step_cols = {}
    for name, df in tables.items():
        row = {}
        for loop in (2, 3):
            ov, ts = _step_metrics(df, 300.0, 450.0, loop)
            row[f"os300_q{loop}"], row[f"ts300_q{loop}"] = ov, ts
        ov, ts = _step_metrics(df, 150.0, 300.0, 1)
        row["os150_q1"], row["ts150_q1"] = ov, ts
        step_cols[name] = row
    out = pd.concat([t3[cols], pd.DataFrame.from_dict(step_cols, orient="index")], axis=1)
    with pd.option_context("display.width", 200, "display.max_columns", 30, "display.float_format", "{:.2f}".format):
        print("\nTable 3 (sigma in %, t_s in s; os/ts: overshoot % and settling s of the step at 150 s / 300 s):")
        print(out)


if __name__ == "__main__":
    main()
