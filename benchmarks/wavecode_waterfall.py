"""The comms engineer's waterfall of two throughput searches side by side (nominal and under mismatch): bit and
frame error rate against the bit period per controller, from the folders `waterflood wavecode SCENARIO --search`
wrote; prints the curves' numbers and the time of a group of layer data per controller.

    waterflood wavecode paper_wavecode --search --out results/paper_wavecode
    waterflood wavecode paper_wavecode_mismatch --search --out results/paper_wavecode_mismatch
    python benchmarks/wavecode_waterfall.py results/paper_wavecode results/paper_wavecode_mismatch \\
        [--config "layers 1+3 at 400 s"] [--out docs/figures/wavecode_waterfall.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from cosim.wavecode.plots import plot_waterfall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("nominal", help="output folder of the nominal search")
    ap.add_argument("mismatch", help="output folder of the search under mismatch")
    ap.add_argument("--config", default="layers 1+3 at 400 s", help="the searched configuration to draw")
    ap.add_argument("--out", default="wavecode_waterfall.png")
    a = ap.parse_args(argv)
    ladders, summaries = {}, {}
    for label, folder in (("nominal", a.nominal), ("mismatch", a.mismatch)):
        ladders[label] = pd.read_csv(Path(folder) / "throughput_ladder.csv")
        summaries[label] = pd.read_csv(Path(folder) / "throughput.csv")
    plot_waterfall(ladders, a.out, a.config, f"{a.config}: bit and frame error rates, nominal and mismatch")
    for label, lad in ladders.items():
        sub = lad[lad["config"] == a.config]
        print(f"\n{label}: {a.config} (frames decoded / sent, FER [95 % CI], BER)")
        table = sub.pivot(index="Ts_s", columns="controller", values="ber").sort_index(ascending=False)
        fer = sub.assign(
            cell=[
                f"{int(k)}/{int(n)} {f:.2f} [{lo:.2f},{hi:.2f}]"
                for k, n, f, lo, hi in zip(
                    sub["frames_ok"], sub["frames"], sub["fer"], sub["fer_low95"], sub["fer_high95"], strict=True
                )
            ]
        ).pivot(index="Ts_s", columns="controller", values="cell")
        print(fer.sort_index(ascending=False).to_string())
        print("BER:\n" + table.to_string(float_format=lambda x: f"{x:.4f}"))
    for label, s in summaries.items():
        print(f"\n{label}: shortest reliable Ts, FER upper bound there, a group of layer data (12 bytes)")
        cols = ["config", "controller", "Ts_min_s", "fer_high95_at_Ts_min", "group_time_h", "frame_Ts_s", "vouched"]
        print(s[cols].to_string(index=False, float_format=lambda x: f"{x:.3g}"))
    print(f"\nwrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
