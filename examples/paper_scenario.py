"""Run the paper's flow-control scenario (Fig. 10-12, Table 3) from Python and plot one layer.

Writes ``layer3_flow.png`` (layer 3's flow against its set-point, every controller), ``layer3.csv`` (the same
data) and ``table3.csv`` (the Table 3 metrics of each controller).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from cosim.master import metrics_spec, run_scenario
from cosim.metrics import table3
from cosim.scenario import load_scenario

LAYER = 3

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("out", nargs="?", type=Path, default=Path("paper_scenario-output"), help="output folder")
parser.add_argument("--quick", action="store_true", help="a shorter run (the tests use it)")
args = parser.parse_args()
args.out.mkdir(parents=True, exist_ok=True)
scenario = load_scenario("paper_flow_control")  # a shipped scenario by name, or a path to a TOML file
if args.quick:
    scenario = dataclasses.replace(scenario, duration_s=300.0)
results = run_scenario(scenario)  # every controller of the scenario, the in-process plant

fig, ax = plt.subplots(figsize=(8, 4))
first = results[0].table
ax.plot(first["time"], first[f"r[{LAYER}]"], "k--", label="set-point")
columns = {"time": first["time"], f"r[{LAYER}]": first[f"r[{LAYER}]"]}
for run in results:
    ax.plot(run.table["time"], run.table[f"q[{LAYER}]"], label=run.controller)
    columns[f"{run.controller}.q[{LAYER}]"] = run.table[f"q[{LAYER}]"]
ax.set_xlabel("time (s)")
ax.set_ylabel(f"layer {LAYER} flow (m³/h)")
ax.set_title(f"{scenario.name}: layer {LAYER}")
ax.legend()
fig.tight_layout()
fig.savefig(args.out / "layer3_flow.png", dpi=110)

pd.DataFrame(columns).to_csv(args.out / "layer3.csv", index=False)
metrics = table3({r.controller: r.table for r in results}, metrics_spec(scenario))
metrics.to_csv(args.out / "table3.csv")
print(metrics[["sigma_p_q", "sigma_p_H", "t_s", "sum_Lu", "IAE"]].round(3).to_string())
print(f"wrote {args.out}")
