"""Send a text by wave code: a layer's flow carries it to the wellhead, which decodes it from its recorder.

The text rides on the first upload of the shipped ``paper_wavecode`` scenario, in frames of three bytes (the
32-bit command's layout, a CRC-8 each) sent one after another; the wellhead decodes them from the whole-well
flow it records, noise and resolution included. Each controller runs the same scenario; a better controller
holds the layer's flow closer to the square wave and the frames come through. Writes ``message.csv`` (per
controller: the decoded text, frames decoded, symbol errors, delivery time) and ``message.png`` (the recorded
whole-well flow of each run while the message is on the line).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from cosim.master import run_scenario
from cosim.scenario import load_scenario
from cosim.wavecode.link import decode_run, read_message, send_message

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("out", nargs="?", type=Path, default=Path("wavecode_message-output"), help="output folder")
parser.add_argument("--quick", action="store_true", help="a shorter run (the tests use it)")
args = parser.parse_args()
args.out.mkdir(parents=True, exist_ok=True)
text = "Hi!" if args.quick else "q3=3.21"
plan = send_message(load_scenario("paper_wavecode"), text, "up")
scenario = plan.scenario  # the scenario with the message's frames in place of its first upload
kinds = ["pid", "mpc"] if args.quick else list(scenario.controllers)
results = run_scenario(scenario, kinds=kinds)

rows = []
signal = scenario.decoder.uplink_signal  # "Q": the wellhead recorder's whole-well flow
for run in results:
    frames = decode_run(scenario, run.table, run.controller, [signal])
    reading = read_message(plan, frames, run.controller)
    rows.append(
        {
            "controller": run.controller,
            "sent": text,
            "decoded": reading.text,
            "ok": reading.ok,
            "frames_ok": reading.frames_ok,
            "frames": reading.frames,
            "symbol_errors": reading.symbol_errors,
            "delivery_s": reading.delivery_s,
        }
    )
table = pd.DataFrame(rows)
table.to_csv(args.out / "message.csv", index=False)
print(table.to_string(index=False))

t0 = plan.starts[0] - 60.0
t1 = plan.starts[-1] + 600.0
fig, axes = plt.subplots(len(results), 1, figsize=(8, 2.2 * len(results)), sharex=True, squeeze=False)
for ax, run, row in zip(axes[:, 0], results, rows, strict=True):
    window = run.table[(run.table["time"] >= t0) & (run.table["time"] <= t1)]
    ax.plot(window["time"], window[f"wh.{signal}"], lw=0.8)
    for start in plan.starts:
        ax.axvline(start, color="grey", lw=0.5)
    verdict = "received" if row["ok"] else "lost"
    ax.set_title(f"{run.controller}: {row['decoded']!r} ({verdict})", fontsize=9)
    ax.set_ylabel(f"{signal} (m³/h)")
axes[-1, 0].set_xlabel("time (s); grey lines: the start of each frame")
fig.suptitle(f"the text {text!r} by wave code, read at the wellhead")
fig.tight_layout()
fig.savefig(args.out / "message.png", dpi=110)
print(f"wrote {args.out}")
