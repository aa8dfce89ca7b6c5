"""Design two MPC tunings on the paper's flow-control scenario and compare them.

Tuning "paper" is the paper's Table 2 MPC; tuning "calm" weighs every move ten times more (``r_weight``) and
looks further ahead (``prediction_horizon``). Both are designed on the same step-response model of the well
and run against the same plant. Writes ``mpc_tunings.csv`` (the Table 3 metrics of each) and
``mpc_tunings.png`` (layer flows and nozzle openings).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cosim.master import metrics_spec, run_scenario
from cosim.metrics import table3
from cosim.scenario import load_scenario

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("out", nargs="?", type=Path, default=Path("mpc_tunings-output"), help="output folder")
parser.add_argument("--quick", action="store_true", help="a shorter run (the tests use it)")
args = parser.parse_args()
args.out.mkdir(parents=True, exist_ok=True)
base = load_scenario("paper_flow_control")
if args.quick:
    base = dataclasses.replace(base, duration_s=400.0)
paper = base.controller_config.mpc
calm = dataclasses.replace(
    paper,
    r_weight=tuple(10.0 * np.broadcast_to(paper.r_weight, base.n_layers)),
    prediction_horizon=2 * paper.prediction_horizon,
)

runs = {}
for name, mpc in [("paper", paper), ("calm", calm)]:
    config = dataclasses.replace(base.controller_config, mpc=mpc)
    scenario = dataclasses.replace(base, controller_config=config)
    (result,) = run_scenario(scenario, kinds=["mpc"])
    runs[name] = result.table

metrics = table3(runs, metrics_spec(base))
metrics.to_csv(args.out / "mpc_tunings.csv")
print(metrics[["sigma_p_q", "t_s", "sum_Lu", "IAE"]].round(3).to_string())

fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
for name, table in runs.items():
    style = "-" if name == "paper" else ":"
    for i in range(base.n_layers):
        top.plot(table["time"], table[f"q[{i + 1}]"], style, color=f"C{i}")
        bottom.plot(table["time"], table[f"u[{i + 1}]"], style, color=f"C{i}")
top.set_ylabel("layer flow (m³/h)")
bottom.set_ylabel("nozzle opening")
bottom.set_xlabel("time (s)")
top.set_title("MPC tunings: paper (solid) and calm (dotted); colour = layer")
fig.tight_layout()
fig.savefig(args.out / "mpc_tunings.png", dpi=110)
print(f"wrote {args.out}")
