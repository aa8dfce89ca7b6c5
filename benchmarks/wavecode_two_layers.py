"""Two layers uploading different 32-bit commands: Walsh-Hadamard spreading (both at once) against time slots
(one after the other), closed loop on a scenario's plant, controllers and sensors (cosim.wavecode.multiplex);
each decided two ways: the Walsh pair by per-bit correlation ("walsh") or by the joint receiver
("walsh_joint"), the slots by the scenario's decoder ("slots") or by the joint receiver ("slots_joint").
Prints, per method, controller and bit period, the pairs whose two frames both decoded, the bit errors, and the
time and payload rate of a pair; then per method and controller the shortest bit period at which every pair
decoded (and at every longer one).

    python benchmarks/wavecode_two_layers.py [--scenario paper_wavecode] [--controllers mpc fusion]
        [--Ts 48 32 24 16 12 8 6 4] [--frames 5] [--csv FILE]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import pandas as pd

from cosim.design import fusion_weights
from cosim.scenario import load_scenario
from cosim.wavecode.multiplex import METHODS, run_pair


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper_wavecode")
    ap.add_argument("--controllers", nargs="+", default=["mpc", "fusion"])
    ap.add_argument("--Ts", nargs="+", type=float, default=[48.0, 32.0, 24.0, 16.0, 12.0, 8.0, 6.0, 4.0])
    ap.add_argument("--frames", type=int, default=5, help="pairs per bit period (seeds seed .. seed + n - 1)")
    ap.add_argument("--csv", default=None, help="write every pair's result here")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, help="default: all")
    a = ap.parse_args(argv)
    sc = load_scenario(a.scenario)
    w = fusion_weights(sc).weights if "fusion" in a.controllers else None
    rows = []
    t0 = time.perf_counter()
    for method in a.methods:
        for kind in a.controllers:
            for Ts in sorted(a.Ts, reverse=True):
                for k in range(a.frames):
                    r = run_pair(sc, kind, Ts, sc.seed + k, method, weights=w if kind == "fusion" else None)
                    rows.append(
                        {
                            "method": method,
                            "controller": kind,
                            "Ts_s": Ts,
                            "seed": r.seed,
                            "ok_a": r.ok[0],
                            "ok_b": r.ok[1],
                            "both": r.both,
                            "errors_a": r.errors[0],
                            "errors_b": r.errors[1],
                            "pair_time_s": r.delivery_s,
                            "bits_per_min": r.bits_per_min,
                        }
                    )
    df = pd.DataFrame(rows)
    if a.csv:
        df.to_csv(a.csv, index=False)
    g = df.groupby(["method", "controller", "Ts_s"], sort=False)
    lad = pd.DataFrame(
        {
            "pairs_ok": g["both"].sum(),
            "pairs": g.size(),
            "a_ok": g["ok_a"].sum(),
            "b_ok": g["ok_b"].sum(),
            "bit_errors": g["errors_a"].sum() + g["errors_b"].sum(),
            "pair_time_s": g["pair_time_s"].mean(),
            "bits_per_min": g["bits_per_min"].mean(),
        }
    ).reset_index()
    print(f"{a.scenario}: two 32-bit commands, layer 1 (1 <-> 2 m3/h) and layer 3 (3 <-> 3.7 m3/h)")
    print(lad.to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    print("\nshortest bit period with every pair decoded there and at every longer one:")
    for (method, kind), d in lad.groupby(["method", "controller"], sort=False):
        best = math.nan
        for _, row in d.sort_values("Ts_s", ascending=False).iterrows():
            if row["pairs_ok"] < row["pairs"]:
                break
            best = row["Ts_s"]
        at = d[d["Ts_s"] == best]
        rate = (
            f"{at['bits_per_min'].iloc[0]:.2f} bits/min, {at['pair_time_s'].iloc[0]:.0f} s a pair" if len(at) else "-"
        )
        print(f"  {method:<6} {kind:<8} {'none' if math.isnan(best) else f'{best:g} s':>6}  {rate}")
    print(f"\n{len(df)} closed-loop trials in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
