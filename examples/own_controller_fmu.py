"""Build the plant FMU and step it with fmpy under a controller of your own.

The controller here is a plain integral law per layer, u += te * ki * (r - q) clipped to [0, 1], written in
the script: nothing of this package runs inside the loop but the FMU. Writes ``flows.csv`` (time, set-points,
flows, openings) and ``own_controller.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from fmu_plant.build import build_fmu

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("out", nargs="?", type=Path, default=Path("own_controller_fmu-output"), help="output folder")
parser.add_argument("--quick", action="store_true", help="a shorter run (the tests use it)")
args = parser.parse_args()
args.out.mkdir(parents=True, exist_ok=True)
fmu = build_fmu(args.out / "fmu")  # LayeredInjectionWell.fmu for the shipped three-layer well
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
n = sum(1 for name in vr if name.startswith("q["))  # layers (3 for the shipped well)

te, duration = 1.0, 120.0 if args.quick else 600.0
before = np.array([2.0, 1.5, 3.0])  # set-points, m³/h (the paper's, Fig. 10)
after = np.array([1.0, 2.5, 3.7])  # from t_step on
t_step = 30.0 if args.quick else 150.0
if n != len(before):
    raise SystemExit(f"this example's set-points are for 3 layers; the FMU has {n}")
ki = 0.02  # opening per (m³/h) per s

unzipped = extract(fmu)
slave = FMU2Slave(
    guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="well"
)
slave.instantiate()
slave.setupExperiment(startTime=0.0)
slave.enterInitializationMode()
slave.exitInitializationMode()
q_refs = [vr[f"q[{i + 1}]"] for i in range(n)]
beta_refs = [vr[f"beta[{i + 1}]"] for i in range(n)]
u = np.array(slave.getReal([vr[f"beta_act[{i + 1}]"] for i in range(n)]))
rows = []
try:
    for k in range(int(duration / te)):
        t = k * te
        setpoints = before if t < t_step else after
        q = np.array(slave.getReal(q_refs))
        u = np.clip(u + te * ki * (setpoints - q), 0.0, 1.0)  # the controller
        slave.setReal(beta_refs, list(u))
        rows.append([t, *setpoints, *q, *u])
        slave.doStep(currentCommunicationPoint=t, communicationStepSize=te)
finally:
    slave.terminate()
    slave.freeInstance()

names = ["time"] + [f"r[{i + 1}]" for i in range(n)] + [f"q[{i + 1}]" for i in range(n)]
table = pd.DataFrame(rows, columns=names + [f"beta[{i + 1}]" for i in range(n)])
table.to_csv(args.out / "flows.csv", index=False)

fig, ax = plt.subplots(figsize=(8, 4))
for i in range(n):
    line = ax.plot(table["time"], table[f"q[{i + 1}]"], label=f"layer {i + 1}")[0]
    ax.plot(table["time"], table[f"r[{i + 1}]"], "--", color=line.get_color())
ax.set_xlabel("time (s)")
ax.set_ylabel("layer flow (m³/h)")
ax.set_title("plant FMU in fmpy, integral control per layer (dashed: set-points)")
ax.legend()
fig.tight_layout()
fig.savefig(args.out / "own_controller.png", dpi=110)
print(f"final flows {np.round(table.iloc[-1][[f'q[{i + 1}]' for i in range(n)]].to_numpy(), 3)} m³/h")
print(f"wrote {args.out}")
