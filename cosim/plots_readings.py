"""PNG figures of the readings of the paper's weight rule (Sec. 3.3): w*(tolerance) per loop, and the exact
overshoot sigma(w) next to the closed form's reduced model and its Eq. 38a objective."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .plots import plt, save_figure

__all__ = ["plot_closed_form", "plot_tolerance_curve", "tolerance_curve_figure"]


def tolerance_curve_figure(tolerances: np.ndarray, weights: np.ndarray, paper=None, title: str = "") -> Any:
    """w* of each loop against the overshoot tolerance (log axis; a tolerance of 0 is drawn at the left end),
    with the paper's weights as dashed lines.

    Parameters
    ----------
    tolerances : array_like
        Overshoot tolerances, fraction of the step.
    weights : array_like, shape (len(tolerances), N)
        w* of each loop at each tolerance.
    paper : sequence of float, optional
        The paper's weights (dashed lines).
    title : str
        The figure's title.
    """
    tol = np.asarray(tolerances, dtype=float)
    W = np.asarray(weights, dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    pos = tol[tol > 0]
    floor = pos.min() / 3 if pos.size else 1e-4
    x = np.where(tol > 0, tol, floor) * 100
    for i in range(W.shape[1]):
        (line,) = ax.plot(x, W[:, i], "o-", label=f"loop {i + 1}")
        if paper is not None and i < len(paper):
            ax.axhline(paper[i], color=line.get_color(), ls="--", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("overshoot tolerance (% of the step; leftmost point: 0)")
    ax.set_ylabel("w* (cascade weight)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(title="dashed: the paper's w", fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig


def plot_tolerance_curve(tolerances, weights, path: str | os.PathLike, paper=None, title: str = "") -> Path:
    """:func:`tolerance_curve_figure` written to ``path`` (PNG).

    Parameters
    ----------
    tolerances : array_like
        Overshoot tolerances, fraction of the step.
    weights : array_like, shape (len(tolerances), N)
        w* of each loop at each tolerance.
    path : str or path
        The PNG file (written atomically).
    paper : sequence of float, optional
        The paper's weights (dashed lines).
    title : str
        The figure's title.
    """
    return save_figure(tolerance_curve_figure(tolerances, weights, paper, title), path)


def plot_closed_form(cf: Any, w_exact, path: str | os.PathLike, title: str = "") -> Path:
    """Per loop: the exact first-peak overshoot sigma(w) and the reduced model's (left axis, % of the step) and
    Eq. 38a's objective J(w) (right axis), with the exact w* and the closed form's w* marked.

    Parameters
    ----------
    cf : ClosedFormAnalysis
        :func:`controllers.weights_closed_form.closed_form_weights`'s analysis.
    w_exact : sequence of float
        The exact optimal weight of each loop.
    path : str or path
        The PNG file (written atomically).
    title : str
        The figure's title.
    """
    n = cf.grid.size and cf.objective.shape[0]
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
    for i, ax in enumerate(axes[0]):
        ax.plot(cf.grid, 100 * cf.exact_overshoot[i], "k-", label="exact sigma(w)")
        ax.plot(cf.grid, 100 * cf.model_overshoot[i], "b--", label="reduced model")
        ax.axvline(float(w_exact[i]), color="k", ls=":", lw=1, label=f"exact w* {float(w_exact[i]):.3f}")
        ax.axvline(float(cf.weights[i]), color="r", ls=":", lw=1, label=f"closed form w* {float(cf.weights[i]):.3f}")
        ax.set_xlabel("w")
        ax.set_ylabel("first-peak overshoot (%)")
        top = float(np.nanmax(100 * np.concatenate([cf.exact_overshoot[i], cf.model_overshoot[i]])))
        ax.set_ylim(-1.0, max(top, 1.0) * 1.05)
        ax.set_title(f"loop {i + 1}")
        ax2 = ax.twinx()
        ax2.plot(cf.grid, cf.objective[i], "r-", lw=0.8, label="J(w), Eq. 38a")
        ax2.set_ylabel("J (rad)")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)
