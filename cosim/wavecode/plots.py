"""Plots of the wave-code throughput search: the comms engineer's waterfall, bit error rate and frame error rate
(with its 95 % Clopper-Pearson interval) against the bit period, per controller, for one or several searches
(nominal and under mismatch)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from ..plots import save_figure
from .exceptions import WavecodeError

__all__ = ["plot_waterfall", "waterfall_figure"]

_STYLES = ("-", "--", ":", "-.")
_BER_FLOOR = 1e-4
"""A bit error rate of 0 is drawn here (log axis), with a hollow marker."""


def waterfall_figure(ladders: Mapping[str, pd.DataFrame], config: str | None = None, title: str = ""):
    """BER (log) and FER (with its 95 % interval) against the bit period, one colour per controller, one line
    style per search (``ladders``: a label, e.g. "nominal", to a :func:`cosim.wavecode.throughput.ladder_table`)
    of the configuration ``config`` (default: each table's last one, a scenario's first frame when it has one).

    Parameters
    ----------
    ladders : mapping of str to pandas.DataFrame
        A label ("nominal", ...) to a :func:`cosim.wavecode.throughput.ladder_table`.
    config : str, optional
        The configuration shown (default: each table's last one, a scenario's first frame when it has one).
    title : str
        The figure's title.
    """
    import matplotlib.pyplot as plt

    if not ladders:
        raise WavecodeError("ladders must hold at least one ladder table")
    fig, (ax_b, ax_f) = plt.subplots(1, 2, figsize=(11, 4.2))
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    kinds: list[str] = []
    for j, (label, df) in enumerate(ladders.items()):
        for col in ("config", "controller", "Ts_s", "ber", "fer", "fer_low95", "fer_high95"):
            if col not in df:
                raise WavecodeError(f"ladders[{label!r}] has no column {col!r}: give a ladder_table")
        name = config if config is not None else list(dict.fromkeys(df["config"]))[-1]
        sub = df[df["config"] == name]
        if sub.empty:
            raise WavecodeError(f"ladders[{label!r}] has no configuration {name!r}")
        for kind, d in sub.groupby("controller", sort=False):
            if kind not in kinds:
                kinds.append(str(kind))
            color = cycle[kinds.index(str(kind)) % len(cycle)]
            d = d.sort_values("Ts_s")
            ts, ber = d["Ts_s"].to_numpy(float), d["ber"].to_numpy(float)
            style = _STYLES[j % len(_STYLES)]
            ax_b.plot(ts, np.maximum(ber, _BER_FLOOR), style, color=color, label=f"{kind} ({label})")
            zero = ber <= 0
            ax_b.plot(ts[zero], np.full(zero.sum(), _BER_FLOOR), "o", mfc="none", color=color)
            ax_b.plot(ts[~zero], ber[~zero], "o", color=color)
            fer = d["fer"].to_numpy(float)
            err = np.vstack([fer - d["fer_low95"].to_numpy(float), d["fer_high95"].to_numpy(float) - fer])
            ax_f.errorbar(ts, fer, yerr=err, fmt="o" + style, color=color, capsize=3, label=f"{kind} ({label})")
    ax_b.set_yscale("log")
    ax_b.set_ylim(_BER_FLOOR * 0.5, 1.0)
    ax_b.set_xlabel("bit period Ts, s")
    ax_b.set_ylabel("bit error rate (hollow: 0)")
    ax_b.grid(True, which="both", alpha=0.3)
    ax_f.set_ylim(-0.02, 1.02)
    ax_f.set_xlabel("bit period Ts, s")
    ax_f.set_ylabel("frame error rate, 95 % Clopper-Pearson")
    ax_f.grid(True, alpha=0.3)
    ax_f.legend(fontsize=7, ncol=2)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_waterfall(
    ladders: Mapping[str, pd.DataFrame], path: str | os.PathLike, config: str | None = None, title: str = ""
) -> Path:
    """:func:`waterfall_figure` written to ``path`` (PNG).

    Parameters
    ----------
    ladders : mapping of str to pandas.DataFrame
        A label ("nominal", ...) to a :func:`cosim.wavecode.throughput.ladder_table`.
    path : str or path
        The PNG file (written atomically).
    config : str, optional
        The configuration shown (default: each table's last one, a scenario's first frame when it has one).
    title : str
        The figure's title.
    """
    return save_figure(waterfall_figure(ladders, config, title), path)
