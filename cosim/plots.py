"""PNG figures in the style of the paper's Fig. 4, 5, 11-13, 15-18 (matplotlib, Agg backend).

Each figure has a builder that returns the :class:`matplotlib.figure.Figure` (``*_figure``, to show or adjust it)
and a ``plot_*`` function that builds it and writes it atomically to a PNG file (:func:`save_figure`).
Every layout works for 1 to
12 layers (and more): per-layer panels go into columns of at most six, the per-loop panels of Fig. 18 into
rows of at most four, layers keep one colour in every figure, and every legend sits outside the axes.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from fmu_plant import hydraulics as hy
from fmu_plant.params import WellParams

from .fileio import atomic_path

__all__ = [
    "equipment_figure",
    "layer_colors",
    "layer_flows_figure",
    "plot_equipment",
    "plot_layer_flows",
    "plot_pressure_flow",
    "plot_wave_amplitude",
    "plot_weight_ladder",
    "pressure_flow_figure",
    "save_figure",
    "wave_amplitude_figure",
    "weight_ladder_figure",
]

_MAX_ROWS = 6
"""Per-layer panels per column (Fig. 11/12)."""
_MAX_COLS = 4
"""Per-loop panels per row (Fig. 18)."""
_NOZZLE_STYLES = ("-", "--", ":", "-.")
"""Up to this many nozzles share one openings panel, told apart by line style (Fig. 13)."""


def save_figure(fig: Figure, path: str | os.PathLike) -> Path:
    """Write ``fig`` to ``path`` as a PNG (130 dpi) atomically, close it and return the path."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def layer_colors(n_layers: int) -> list:
    """One distinct colour per layer: matplotlib's cycle up to 10 layers, ``tab20`` up to 20, then ``viridis``."""
    if n_layers <= 10:
        cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        return [cycle[j % len(cycle)] for j in range(n_layers)]
    if n_layers <= 20:
        return [plt.get_cmap("tab20")(j) for j in range(n_layers)]
    return [plt.get_cmap("viridis")(x) for x in np.linspace(0.0, 0.95, n_layers)]


def _panel_grid(n: int, max_rows: int) -> tuple[int, int]:
    """(rows, columns) for n panels in columns of at most ``max_rows``."""
    ncols = math.ceil(n / max_rows)
    return math.ceil(n / ncols), ncols


def _hide_unused(axes: np.ndarray, n: int, column_major: bool) -> list:
    """Hide the panels past the n-th; returns the used axes in order (column by column if ``column_major``)."""
    flat = list(axes.T.flat) if column_major else list(axes.flat)
    for ax in flat[n:]:
        ax.set_visible(False)
    return flat[:n]


def _bottom_labels(axes: np.ndarray, used: list, label: str) -> None:
    """An x label (and tick labels) on the lowest used panel of every column."""
    for c in range(axes.shape[1]):
        col = [ax for ax in axes[:, c] if ax in used]
        if col:
            col[-1].xaxis.set_tick_params(labelbottom=True)
            col[-1].set_xlabel(label)


# ---------------------------------------------------------------------------------------------------
# steady state
# ---------------------------------------------------------------------------------------------------
def pressure_flow_figure(params: WellParams, beta=None, beta0=None) -> Figure:
    """Fig. 4 style: post-valve pressure versus layer and whole-well flow.

    Left: Eq. 7 for every layer at its opening (colours), their sum (black), the pump-and-ground-valve supply
    curve (dashed) and the operating point. Right: the whole-well operating point as the nozzle of the most
    permeable layer sweeps 0..1 - opening one nozzle drives the whole-well pressure-flow point downward.
    """
    n = params.n_layers
    beta = np.asarray(params.beta_init if beta is None else beta, dtype=float)
    op = hy.operating_point(params, beta, beta0)
    P_grid = np.linspace(0.0, params.shutoff_pressure_MPa, 400)
    cur = hy.pressure_flow_curves(params, P_grid, beta, beta0)
    colors = layer_colors(n)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.5), layout="constrained")
    for j in range(n):
        ax.plot(cur["q"][:, j], P_grid, color=colors[j], label=f"layer {j + 1} (opening {beta[j]:.0%})")
        ax.plot(float(op.q[j]), float(op.P), "o", color=colors[j])
    ax.plot(cur["Q"], P_grid, color="k", lw=2, label="whole well (sum)")
    ax.plot(cur["Q_supply"], P_grid, "k--", lw=1, label="pump + ground valve")
    ax.plot(float(op.Q), float(op.P), "ko", ms=7)
    ax.annotate(
        f"P = {float(op.P):.3f} MPa\nQ = {float(op.Q):.3f} m$^3$/h",
        (float(op.Q), float(op.P)),
        textcoords="offset points",
        xytext=(-120, -40),
    )
    ax.axhline(params.Pm_MPa, color="r", lw=0.8, ls=":", label=f"safety pressure Pm = {params.Pm_MPa:g} MPa")
    ax.set_xlim(0, max(1.2 * float(op.Q), 1.0))
    ax.set_xlabel("flow (m$^3$/h)")
    ax.set_ylabel("post-valve pressure P (MPa)")
    ax.set_title("Steady-state pressure-flow curves (Eq. 6-7)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2 if n + 3 <= 8 else 3)

    # right: the whole-well demand curve for a ladder of openings of the most permeable layer's nozzle
    jm = int(np.argmin(params.k_MPa_per_m3h))
    for opening in (0.0, 0.25, 0.5, 0.75, 1.0):
        b = beta.copy()
        b[jm] = opening
        c2 = hy.pressure_flow_curves(params, P_grid, b, beta0)
        o2 = hy.operating_point(params, b, beta0)
        (line,) = ax2.plot(c2["Q"], P_grid, label=f"nozzle {jm + 1} at {opening:.0%}")
        ax2.plot(float(o2.Q), float(o2.P), "o", color=line.get_color())
    ax2.plot(cur["Q_supply"], P_grid, "k--", lw=1, label="pump + ground valve")
    ax2.set_xlim(0, max(1.6 * float(op.Q), 1.0))
    ax2.set_xlabel("whole-well flow Q (m$^3$/h)")
    ax2.set_ylabel("post-valve pressure P (MPa)")
    ax2.set_title(f"Opening nozzle {jm + 1} drives the whole-well curve down")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    fig.suptitle(f"{params.name}: steady state")
    return fig


def plot_pressure_flow(params: WellParams, path: str | os.PathLike, beta=None, beta0=None) -> Path:
    """:func:`pressure_flow_figure` written to ``path`` (PNG)."""
    return save_figure(pressure_flow_figure(params, beta, beta0), path)


def wave_amplitude_figure(
    params: WellParams,
    layer: int | None = None,
    beta_low: float = 0.5,
    beta_high: float = 0.75,
    beta=None,
    beta0=None,
) -> Figure:
    """Fig. 5 style: pressure-flow curves with one nozzle at two openings and the resulting limit amplitude.

    ``layer`` (1-based) is the nozzle that makes the wave code; default: layer 2 as in the paper (layer 1 of
    a one-layer well).
    """
    layer = min(2, params.n_layers) if layer is None else layer
    amp = hy.wave_code_amplitude(params, layer, beta_low, beta_high, beta, beta0)
    color = layer_colors(params.n_layers)[layer - 1]
    P_grid = np.linspace(0.0, params.shutoff_pressure_MPa, 400)
    fig, ax = plt.subplots(figsize=(7, 5), layout="constrained")
    for opening, op, ls in ((beta_low, amp.low, "-"), (beta_high, amp.high, "--")):
        cur = hy.pressure_flow_curves(params, P_grid, op.beta, beta0)
        ax.plot(cur["q"][:, layer - 1], P_grid, ls, color=color, label=f"layer {layer} at {opening:.0%}")
        ax.plot(cur["Q"], P_grid, ls, color="k", label=f"whole well, layer {layer} at {opening:.0%}")
        ax.plot(float(op.Q), float(op.P), "ko")
        ax.plot(float(op.q[layer - 1]), float(op.P), "o", color=color)
    cur = hy.pressure_flow_curves(params, P_grid, amp.low.beta, beta0)
    ax.plot(cur["Q_supply"], P_grid, ":", color="grey", label="pump + ground valve")
    txt = (
        f"limit amplitude, layer {layer} {beta_low:.0%} -> {beta_high:.0%}:\n"
        f"dP = {amp.dP:+.4f} MPa, dP0 = {amp.dP0:+.4f} MPa\n"
        f"dQ = {amp.dQ:+.4f} m$^3$/h, dq{layer} = {amp.dq[layer - 1]:+.4f} m$^3$/h"
    )
    ax.text(
        0.02,
        0.97,
        txt,
        transform=ax.transAxes,
        fontsize=9,
        va="top",
        bbox={"boxstyle": "round", "fc": "white", "alpha": 0.8},
    )
    ax.set_xlim(0, 1.25 * max(float(amp.high.Q), float(amp.low.Q)))
    ax.set_ylim(0.5 * min(params.b_MPa), params.shutoff_pressure_MPa)
    ax.set_xlabel("flow (m$^3$/h)")
    ax.set_ylabel("post-valve pressure P (MPa)")
    ax.set_title(f"Wave-code limit amplitude (Fig. 5 style): nozzle {layer} {beta_low:.0%}-{beta_high:.0%}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    return fig


def plot_wave_amplitude(
    params: WellParams,
    path: str | os.PathLike,
    layer: int | None = None,
    beta_low: float = 0.5,
    beta_high: float = 0.75,
    beta=None,
    beta0=None,
) -> Path:
    """:func:`wave_amplitude_figure` written to ``path`` (PNG)."""
    return save_figure(wave_amplitude_figure(params, layer, beta_low, beta_high, beta, beta0), path)


# ---------------------------------------------------------------------------------------------------
# runs
# ---------------------------------------------------------------------------------------------------
_CTRL_STYLE = {
    "pid": {"color": "tab:orange", "ls": "-"},
    "mpc": {"color": "tab:blue", "ls": "-"},
    "cascade": {"color": "tab:green", "ls": "-"},
    "fusion": {"color": "tab:red", "ls": "-"},
}


def _style(name: str) -> dict:
    return _CTRL_STYLE.get(name, {"color": None, "ls": "-"})


def _n_layers(df) -> int:
    return sum(1 for c in df.columns if c.startswith("r["))


def layer_flows_figure(runs: dict, title: str = "") -> Figure:
    """Fig. 11/12 style: each layer's flow against its set-point for every controller run.

    ``runs`` maps a controller name to its results table (columns ``time``, ``r[i]``, ``q[i]``). One panel
    per layer, in columns of at most six; one legend below the panels.
    """
    first = next(iter(runs.values()))
    n = _n_layers(first)
    nrows, ncols = _panel_grid(n, _MAX_ROWS)
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(10 if ncols == 1 else 7 * ncols, 1.2 + 2.3 * nrows),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    used = _hide_unused(axes, n, column_major=True)
    for i, ax in enumerate(used):
        ax.plot(first["time"], first[f"r[{i + 1}]"], "k--", lw=1.2, label="set-point")
        for name, df in runs.items():
            st = _style(name)
            ax.plot(df["time"], df[f"q[{i + 1}]"], color=st["color"], ls=st["ls"], lw=1.2, label=name)
        ax.set_ylabel(f"q{i + 1} (m$^3$/h)")
        ax.grid(alpha=0.3)
    _bottom_labels(axes, used, "time (s)")
    handles, labels = used[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9)
    fig.suptitle(title or "Layer flow control")
    return fig


def plot_layer_flows(runs: dict, path: str | os.PathLike, title: str = "") -> Path:
    """:func:`layer_flows_figure` written to ``path`` (PNG)."""
    return save_figure(layer_flows_figure(runs, title), path)


def equipment_figure(runs: dict, title: str = "") -> Figure:
    """Fig. 13 style: pump head, whole-well flow, pump efficiency and the distributor signal (openings).

    Up to four nozzles share one openings panel (colour: controller, line style: nozzle); with more, each
    controller has its own openings panel (colour: layer, as in every other figure).
    """
    first = next(iter(runs.values()))
    n = _n_layers(first)
    shared = n <= len(_NOZZLE_STYLES)
    n_open = 1 if shared else len(runs)
    fig, axes = plt.subplots(
        3 + n_open,
        1,
        figsize=(10, 7.5 + 2.5 * n_open),
        sharex=True,
        layout="constrained",
        gridspec_kw={"height_ratios": [1, 1, 1] + [1.0 if shared else 0.9] * n_open},
    )
    colors = layer_colors(n)
    for k, (name, df) in enumerate(runs.items()):
        st = _style(name)
        axes[0].plot(df["time"], df["H"], color=st["color"], lw=1.1, label=name)
        axes[1].plot(df["time"], df["Q"], color=st["color"], lw=1.1)
        axes[2].plot(df["time"], 100 * df["eta"], color=st["color"], lw=1.1)
        for i in range(n):
            u = df[f"u[{i + 1}]"]
            if shared:
                axes[3].plot(df["time"], u, color=st["color"], lw=0.9, ls=_NOZZLE_STYLES[i])
            else:
                axes[3 + k].plot(df["time"], u, color=colors[i], lw=0.9)
        if not shared:
            axes[3 + k].set_ylabel(f"{name}:\nopening command")
    axes[0].set_ylabel("pump head H (m)")
    axes[1].set_ylabel("whole-well flow Q (m$^3$/h)")
    axes[2].set_ylabel("pump efficiency (%)")
    if shared:
        axes[3].set_ylabel("distributor signal\n(opening command)")
    axes[-1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    if shared and n > 1:  # nozzles by line style
        handles += [Line2D([], [], color="k", lw=0.9, ls=_NOZZLE_STYLES[i]) for i in range(n)]
        labels += [f"nozzle {i + 1}" for i in range(n)]
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 8), fontsize=9)
    if not shared:  # nozzles by colour
        fig.legend(
            [Line2D([], [], color=colors[i], lw=1.5) for i in range(n)],
            [f"nozzle {i + 1}" for i in range(n)],
            loc="outside right lower",
            fontsize=8,
            title="openings",
        )
    fig.suptitle(title or "Equipment operating parameters")
    return fig


def plot_equipment(runs: dict, path: str | os.PathLike, title: str = "") -> Path:
    """:func:`equipment_figure` written to ``path`` (PNG)."""
    return save_figure(equipment_figure(runs, title), path)


def weight_ladder_figure(responses: dict, w_star, step: float, title: str = "") -> Figure:
    """Fig. 18 style: each loop's set-point step response for a ladder of fusion weights.

    ``responses[loop][w] = (t, y)`` (normalised by the step), ``w_star[loop]`` the optimal weight. One panel
    per loop, in rows of at most four; one legend for the ladder beside the panels.
    """
    n = len(responses)
    nrows = math.ceil(n / _MAX_COLS)
    ncols = math.ceil(n / nrows)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(4.2 * ncols + 1.5, 0.8 + 3.2 * nrows), sharey=True, squeeze=False, layout="constrained"
    )
    used = _hide_unused(axes, n, column_major=False)
    cmap = plt.get_cmap("viridis")
    ladder: set[float] = set()
    for i, ax in enumerate(used):
        for w in sorted(responses[i]):
            t, z = responses[i][w]
            is_star = abs(w - w_star[i]) < 1e-9
            if not is_star:
                ladder.add(float(w))
            ax.plot(t, z, color="red" if is_star else cmap(w), lw=2.2 if is_star else 1.0, zorder=3 if is_star else 2)
        ax.axhline(1.0, color="k", ls="--", lw=1)
        ax.set_title(f"loop {i + 1}: w* = {w_star[i]:.3f}", fontsize=10)
        ax.grid(alpha=0.3)
    for r in range(nrows):
        axes[r, 0].set_ylabel(f"normalised flow\n(step {step:g} m$^3$/h)")
    _bottom_labels(axes, used, "time after the step (s)")
    handles = [Line2D([], [], color=cmap(w), lw=1.0) for w in sorted(ladder)]
    handles.append(Line2D([], [], color="red", lw=2.2))
    labels = [f"w = {w:.2f}" for w in sorted(ladder)] + ["w* (optimal)"]
    fig.legend(handles, labels, loc="outside right upper", fontsize=8, title="cascade weight")
    fig.suptitle(title or "Fusion output for different cascade weights (Fig. 18 style)")
    return fig


def plot_weight_ladder(responses: dict, w_star, path: str | os.PathLike, step: float, title: str = "") -> Path:
    """:func:`weight_ladder_figure` written to ``path`` (PNG)."""
    return save_figure(weight_ladder_figure(responses, w_star, step, title), path)
