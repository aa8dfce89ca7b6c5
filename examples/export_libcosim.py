"""Export the fusion loop of the paper scenario as FMUs and an OSP system, and run it in libcosim.

The export writes the plant FMU, the fusion controller FMU, the set-point source FMU,
``OspSystemStructure.xml`` and an SSP archive into ``system/``; libcosim (``pip install
'waterflood-cosim[libcosim]'``) runs that system, and our own master runs the same loop with the coupling of a
fixed-step FMI master (``io_delay_samples=1``) for comparison. Writes ``libcosim.csv`` (libcosim's flows and
ours) and ``libcosim.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from cosim.engines import run_exported
from cosim.engines.export import export_system
from cosim.master import run_scenario
from cosim.scenario import load_scenario

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("out", nargs="?", type=Path, default=Path("export_libcosim-output"), help="output folder")
parser.add_argument("--quick", action="store_true", help="a shorter run (the tests use it)")
args = parser.parse_args()
args.out.mkdir(parents=True, exist_ok=True)
scenario = load_scenario("paper_flow_control")
if args.quick:
    scenario = dataclasses.replace(scenario, duration_s=200.0)
system = export_system(scenario, "fusion", args.out / "system")
theirs = run_exported(scenario, "libcosim", system).table
(ours,) = run_scenario(scenario, kinds=["fusion"], io_delay_samples=1)

n = scenario.n_layers
flows = [f"q[{i + 1}]" for i in range(n)]
table = pd.concat(
    [theirs[["time"]], theirs[flows].add_prefix("libcosim."), ours.table[flows].add_prefix("ours.")], axis=1
)
table.to_csv(args.out / "libcosim.csv", index=False)
diff = float(np.max(np.abs(theirs[flows].to_numpy() - ours.table[flows].to_numpy())))
print(f"largest difference of the layer flows, libcosim against our master: {diff:.3g} m³/h")

fig, ax = plt.subplots(figsize=(8, 4))
for i, q in enumerate(flows):
    ax.plot(theirs["time"], theirs[q], color=f"C{i}", label=f"layer {i + 1}, libcosim")
    ax.plot(ours.table["time"], ours.table[q], "k:", lw=1)
ax.set_xlabel("time (s)")
ax.set_ylabel("layer flow (m³/h)")
ax.set_title(f"{scenario.name}, fusion: libcosim (colour) and our master (dotted); max diff {diff:.2g} m³/h")
ax.legend()
fig.tight_layout()
fig.savefig(args.out / "libcosim.png", dpi=110)
print(f"wrote {args.out}")
