"""Box plots of a sweep's summary: the spread of every Table 3 metric, one box per controller."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from .metrics import SUMMARY_COLUMNS
from .plots import save_figure

__all__ = ["metric_boxes_figure", "plot_metric_boxes"]

_LABELS = {
    "sigma_p_q": "sigma_p q (%)",
    "sigma_p_H": "sigma_p H (%)",
    "sigma_d_q": "sigma_d q (%)",
    "sigma_d_H": "sigma_d H (%)",
    "t_s": "t_s (s)",
    "sum_Lu": "sum L_u (opening)",
    "IAE": "IAE (m3/h s)",
}


def metric_boxes_figure(summary: pd.DataFrame, controllers: Sequence[str], title: str = "") -> Figure:
    """One panel per Table 3 metric (:data:`cosim.metrics.SUMMARY_COLUMNS`), a box per controller over the
    runs (whiskers at 1.5 IQR, the runs beyond as points; NaN values, e.g. t_s of a run in which no step
    settled, are left out and counted in the label; a metric undefined in every run, e.g. sigma_d without a
    disturbance, has no panel and is named in the title; a panel with a few values far above the rest has a
    log axis).

    Parameters
    ----------
    summary : pandas.DataFrame
        :func:`cosim.sweep.summary_table`.
    controllers : sequence of str
        The controllers, in the order of the boxes.
    title : str
        The figure's title.
    """
    present = [m for m in SUMMARY_COLUMNS if any(f"{k}.{m}" in summary for k in controllers)]

    def values(k: str, m: str) -> np.ndarray:
        col = f"{k}.{m}"
        return summary[col].to_numpy(dtype=float) if col in summary else np.array([])

    metrics = [m for m in present if any(np.isfinite(values(k, m)).any() for k in controllers)]
    undefined = [m for m in present if m not in metrics]
    n = max(1, len(metrics))
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(3.4 * cols, 2.9 * rows), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, m in zip(axes, metrics, strict=False):
        data, labels = [], []
        for k in controllers:
            v = values(k, m)
            finite = v[np.isfinite(v)]
            data.append(finite)
            missing = len(v) - len(finite)
            labels.append(f"{k}\n({missing} NaN)" if missing else k)
        ax.boxplot([d if len(d) else [np.nan] for d in data], tick_labels=labels, showfliers=True)
        every = np.concatenate(data)
        p75 = np.percentile(every, 75)
        if every.min() > 0 and p75 > 0 and every.max() > 20 * p75:  # a few huge values: a log axis shows the boxes
            ax.set_yscale("log")
        ax.set_title(_LABELS.get(m, m), fontsize=10)
        ax.tick_params(axis="x", labelsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    if undefined:
        title = f"{title} (undefined in every run: {', '.join(undefined)})".strip()
    if title:
        fig.suptitle(title)
    return fig


def plot_metric_boxes(
    summary: pd.DataFrame, controllers: Sequence[str], path: str | os.PathLike, title: str = ""
) -> Path:
    """Write :func:`metric_boxes_figure` as a PNG (atomically).

    Parameters
    ----------
    summary : pandas.DataFrame
        :func:`cosim.sweep.summary_table`.
    controllers : sequence of str
        The controllers, in the order of the boxes.
    path : str or path
        The PNG file (written atomically).
    title : str
        The figure's title.
    """
    return save_figure(metric_boxes_figure(summary, controllers, title), path)
