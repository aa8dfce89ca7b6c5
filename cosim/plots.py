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
from typing import Any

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
    "plot_throughput",
    "plot_wave_amplitude",
    "plot_wavecode_equipment",
    "plot_wavecode_layers",
    "plot_weight_ladder",
    "pressure_flow_figure",
    "save_figure",
    "throughput_figure",
    "wave_amplitude_figure",
    "wavecode_equipment_figure",
    "wavecode_layers_figure",
    "weight_ladder_figure",
]

_MAX_ROWS = 6
"""Per-layer panels per column (Fig. 11/12)."""
_MAX_COLS = 4
"""Per-loop panels per row (Fig. 18)."""
_NOZZLE_STYLES = ("-", "--", ":", "-.")
"""Up to this many nozzles share one openings panel, told apart by line style (Fig. 13)."""


def save_figure(fig: Figure, path: str | os.PathLike) -> Path:
    """Write ``fig`` to ``path`` as a PNG (130 dpi) atomically, close it and return the path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (closed afterwards).
    path : str or path
        The PNG file (written atomically).
    """
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def layer_colors(n_layers: int) -> list:
    """One distinct colour per layer: matplotlib's cycle up to 10 layers, ``tab20`` up to 20, then ``viridis``.

    Parameters
    ----------
    n_layers : int
        Layers.
    """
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

    Parameters
    ----------
    params : WellParams
        The well.
    beta : array_like, optional
        Nozzle openings, fraction 0..1 per layer (default: the well's initial openings).
    beta0 : float, optional
        Ground valve opening, fraction 0..1 (default: the well's).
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
    """:func:`pressure_flow_figure` written to ``path`` (PNG).

    Parameters
    ----------
    params : WellParams
        The well.
    path : str or path
        The PNG file (written atomically).
    beta : array_like, optional
        Nozzle openings, fraction 0..1 per layer (default: the well's initial openings).
    beta0 : float, optional
        Ground valve opening, fraction 0..1 (default: the well's).
    """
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

    Parameters
    ----------
    params : WellParams
        The well.
    layer : int, optional
        The nozzle that makes the wave code, 1-based (default: layer 2 as in the paper, layer 1 of a one-layer
        well).
    beta_low, beta_high : float
        Its two openings, fraction 0..1.
    beta : array_like, optional
        The other nozzles' openings, fraction 0..1 per layer (default: the well's initial openings).
    beta0 : float, optional
        Ground valve opening, fraction 0..1 (default: the well's).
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
    """:func:`wave_amplitude_figure` written to ``path`` (PNG).

    Parameters
    ----------
    params : WellParams
        The well.
    path : str or path
        The PNG file (written atomically).
    layer : int, optional
        The nozzle that makes the wave code, 1-based (default: layer 2 as in the paper, layer 1 of a one-layer
        well).
    beta_low, beta_high : float
        Its two openings, fraction 0..1.
    beta : array_like, optional
        The other nozzles' openings, fraction 0..1 per layer (default: the well's initial openings).
    beta0 : float, optional
        Ground valve opening, fraction 0..1 (default: the well's).
    """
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

    Parameters
    ----------
    runs : dict
        Controller name -> its results table (:attr:`cosim.master.RunResult.table`).
    title : str
        The figure's title.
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
    """:func:`layer_flows_figure` written to ``path`` (PNG).

    Parameters
    ----------
    runs : dict
        Controller name -> its results table (:attr:`cosim.master.RunResult.table`).
    path : str or path
        The PNG file (written atomically).
    title : str
        The figure's title.
    """
    return save_figure(layer_flows_figure(runs, title), path)


def equipment_figure(runs: dict, title: str = "") -> Figure:
    """Fig. 13 style: pump head, whole-well flow, pump efficiency and the distributor signal (openings).

    Up to four nozzles share one openings panel (colour: controller, line style: nozzle); with more, each
    controller has its own openings panel (colour: layer, as in every other figure).

    Parameters
    ----------
    runs : dict
        Controller name -> its results table (:attr:`cosim.master.RunResult.table`).
    title : str
        The figure's title.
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
    """:func:`equipment_figure` written to ``path`` (PNG).

    Parameters
    ----------
    runs : dict
        Controller name -> its results table (:attr:`cosim.master.RunResult.table`).
    path : str or path
        The PNG file (written atomically).
    title : str
        The figure's title.
    """
    return save_figure(equipment_figure(runs, title), path)


def weight_ladder_figure(responses: dict, w_star, step: float, title: str = "") -> Figure:
    """Fig. 18 style: each loop's set-point step response for a ladder of fusion weights.

    ``responses[loop][w] = (t, y)`` (normalised by the step), ``w_star[loop]`` the optimal weight. One panel
    per loop, in rows of at most four; one legend for the ladder beside the panels.

    Parameters
    ----------
    responses : dict
        ``responses[loop][w] = (t, y)``: each loop's step response (normalised by the step) per weight w.
    w_star : sequence of float
        The optimal weight of each loop.
    step : float
        The set-point step, m^3/h.
    title : str
        The figure's title.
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
    """:func:`weight_ladder_figure` written to ``path`` (PNG).

    Parameters
    ----------
    responses : dict
        ``responses[loop][w] = (t, y)``: each loop's step response (normalised by the step) per weight w.
    w_star : sequence of float
        The optimal weight of each loop.
    path : str or path
        The PNG file (written atomically).
    step : float
        The set-point step, m^3/h.
    title : str
        The figure's title.
    """
    return save_figure(weight_ladder_figure(responses, w_star, step, title), path)


# ---------------------------------------------------------------------------------------------------
# wave codes (Sec. 4.2, Figs. 15-17) and the throughput search
# ---------------------------------------------------------------------------------------------------
def _frames_shaded(ax, links) -> None:
    """Shade each frame's time on the line (one shade per transmission, from the first controller's links)."""
    seen = set()
    for lr in links:
        tr = lr.transmission
        if tr.name in seen:
            continue
        seen.add(tr.name)
        ax.axvspan(tr.code.t_s, tr.code.end_s, color="0.85" if tr.link == "uplink" else "#dde8f5", lw=0, zorder=0)


def _decoded_bits(ax, links_by_ctrl: dict) -> None:
    """One row per controller: a tick at every decided bit after the preamble (its controller's colour when
    right, a red cross when wrong), and the frame's verdict after its last bit ("demo (not read)" for a frame that
    cannot be read where it is read, by construction)."""
    names = list(links_by_ctrl)
    for row, name in enumerate(names):
        st = _style(name)
        for lr in links_by_ctrl[name]:
            res = lr.result
            ref = np.asarray(lr.transmission.code.frame.body, dtype=int)
            t = res.decisions.t_s
            demo = lr.transmission.demonstration  # not readable where it is read, by construction: no failure
            if t.size == 0:
                label, colour = ("demo (not read)", "0.4") if demo else (res.verdict.value, "r")
                ax.text(lr.transmission.code.t_s, row, f" {label}", va="center", fontsize=7, color=colour)
                continue
            bits = np.asarray(res.bits[: t.size], dtype=int)
            m = min(bits.size, ref.size)
            right = np.zeros(t.size, bool)
            right[:m] = bits[:m] == ref[:m]
            y = row + 0.25 * (2 * bits - 1)
            ax.plot(t[right], y[right], "|", color=st["color"], ms=6, mew=1.2)
            ax.plot(t[~right], y[~right], "x", color="r", ms=5, mew=1.2)
            label = "ok" if res.ok else ("demo (not read)" if demo else res.verdict.value)
            colour = "k" if res.ok else ("0.4" if demo else "r")
            ax.text(t[-1], row, f"  {label}", va="center", fontsize=7, color=colour)
    ax.set_yticks(range(len(names)), names)
    ax.set_ylim(-0.7, len(names) - 0.3)
    ax.set_ylabel("decoded bits\n(up 1, down 0;\nx: wrong)")
    ax.grid(alpha=0.3, axis="x")


def wavecode_layers_figure(runs: dict, links: dict, title: str = "") -> Figure:
    """Fig. 15/16 style: each coding layer's flow against its wave-code set-point for every controller, frames
    on the line shaded, and the bits each controller's run was decoded to.

    ``runs`` maps a controller to its results table, ``links`` to its :class:`cosim.wavecode.link.LinkResult`
    list (one per transmission, the primary signal).

    Parameters
    ----------
    runs : dict
        Controller name -> its results table (:attr:`cosim.master.RunResult.table`).
    links : dict
        Controller name -> its :class:`cosim.wavecode.link.LinkResult` list (one per transmission, the primary
        signal).
    title : str
        The figure's title.
    """
    first = next(iter(runs.values()))
    layers = sorted({layer for ls in links.values() for lr in ls for layer in lr.transmission.layers})
    n = _n_layers(first)
    colors = layer_colors(n)
    fig, axes = plt.subplots(
        len(layers) + 1,
        1,
        figsize=(11, 2.6 * len(layers) + 1.0 + 0.45 * len(runs)),
        sharex=True,
        squeeze=False,
        layout="constrained",
        gridspec_kw={"height_ratios": [2.0] * len(layers) + [0.5 + 0.25 * len(runs)]},
    )
    axes = axes[:, 0]
    any_links: list[Any] = next(iter(links.values()), [])  # the first controller's links
    for ax, layer in zip(axes, layers, strict=False):
        _frames_shaded(ax, any_links)
        ax.plot(first["time"], first[f"r[{layer}]"], "k--", lw=1.0, label="set-point (the code)")
        for name, df in runs.items():
            st = _style(name)
            ax.plot(df["time"], df[f"q[{layer}]"], color=st["color"], lw=1.1, label=name)
        ax.set_ylabel(f"q{layer} (m$^3$/h)", color=colors[layer - 1])
        ax.grid(alpha=0.3)
    _decoded_bits(axes[-1], links)
    axes[-1].set_xlabel("time (s)")
    if layers:
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9)
    fig.suptitle(title or "Layer flow wave codes")
    return fig


def plot_wavecode_layers(runs: dict, links: dict, path: str | os.PathLike, title: str = "") -> Path:
    """:func:`wavecode_layers_figure` written to ``path`` (PNG).

    Parameters
    ----------
    runs : dict
        Controller name -> its results table (:attr:`cosim.master.RunResult.table`).
    links : dict
        Controller name -> its :class:`cosim.wavecode.link.LinkResult` list (one per transmission, the primary
        signal).
    path : str or path
        The PNG file (written atomically).
    title : str
        The figure's title.
    """
    return save_figure(wavecode_layers_figure(runs, links, title), path)


def wavecode_equipment_figure(runs: dict, links: dict, title: str = "") -> Figure:
    """Fig. 17 style: what the wellhead recorder measured (whole-well flow, wellhead pressure), the downhole
    pressure the distributor's gauge measured, the distributor signal (nozzle commands) and the pump efficiency
    for every controller, with the bits decoded from them.

    Parameters
    ----------
    runs : dict
        Controller name -> its results table (:attr:`cosim.master.RunResult.table`).
    links : dict
        Controller name -> its :class:`cosim.wavecode.link.LinkResult` list (one per transmission, the primary
        signal).
    title : str
        The figure's title.
    """
    first = next(iter(runs.values()))
    n = _n_layers(first)
    has_dh = "dh.P" in first
    panels = ["Q", "P0"] + (["P"] if has_dh else []) + ["u", "eta"]
    fig, axes = plt.subplots(
        len(panels) + 1,
        1,
        figsize=(11, 2.0 * len(panels) + 1.0 + 0.45 * len(runs)),
        sharex=True,
        layout="constrained",
        gridspec_kw={"height_ratios": [1.6] * len(panels) + [0.5 + 0.25 * len(runs)]},
    )
    any_links: list[Any] = next(iter(links.values()), [])  # the first controller's links
    for ax in axes[:-1]:
        _frames_shaded(ax, any_links)
    for name, df in runs.items():
        st = _style(name)
        for ax, p in zip(axes, panels, strict=False):
            if p in ("Q", "P0", "P"):
                col = {"Q": "wh.Q", "P0": "wh.P0", "P": "dh.P"}[p]
                src = df[col] if col in df else df[p]
                ok = np.isfinite(src.to_numpy(float))
                ax.plot(df["time"][ok], src[ok], color=st["color"], lw=0.9, label=name)
            elif p == "u":
                for i in range(n):
                    ax.plot(df["time"], df[f"u[{i + 1}]"], color=st["color"], lw=0.8, ls=_NOZZLE_STYLES[i % 4])
            else:
                ax.plot(df["time"], 100 * df["eta"], color=st["color"], lw=0.9)
    labels = {
        "Q": "whole-well flow Q\nat the wellhead (m$^3$/h)",
        "P0": "wellhead pressure\nP0 (MPa)",
        "P": "downhole pressure\nP, gauge (MPa)",
        "u": "distributor signal\n(opening command)",
        "eta": "pump efficiency (%)",
    }
    for ax, p in zip(axes, panels, strict=False):
        ax.set_ylabel(labels[p], fontsize=9)
        ax.grid(alpha=0.3)
    _decoded_bits(axes[-1], links)
    axes[-1].set_xlabel("time (s)")
    handles, lab = axes[0].get_legend_handles_labels()
    if n > 1:
        handles += [Line2D([], [], color="k", lw=0.8, ls=_NOZZLE_STYLES[i % 4]) for i in range(min(n, 4))]
        lab += [f"nozzle {i + 1}" for i in range(min(n, 4))]
    fig.legend(handles, lab, loc="outside lower center", ncol=min(len(lab), 8), fontsize=9)
    fig.suptitle(title or "Equipment during the wave codes (as measured)")
    return fig


def plot_wavecode_equipment(runs: dict, links: dict, path: str | os.PathLike, title: str = "") -> Path:
    """:func:`wavecode_equipment_figure` written to ``path`` (PNG).

    Parameters
    ----------
    runs : dict
        Controller name -> its results table (:attr:`cosim.master.RunResult.table`).
    links : dict
        Controller name -> its :class:`cosim.wavecode.link.LinkResult` list (one per transmission, the primary
        signal).
    path : str or path
        The PNG file (written atomically).
    title : str
        The figure's title.
    """
    return save_figure(wavecode_equipment_figure(runs, links, title), path)


def throughput_figure(ladder, amplitude=None, amplitude_Ts_s: float | None = None, title: str = "") -> Figure:
    """Symbol error rate and frame success against the bit period, per controller (the throughput search), and
    the frame success against the swing at ``amplitude_Ts_s`` when the search had one.

    ``ladder`` and ``amplitude`` are :func:`cosim.wavecode.throughput.ladder_table` frames.

    Parameters
    ----------
    ladder : pandas.DataFrame
        :func:`cosim.wavecode.throughput.ladder_table` of the search.
    amplitude : pandas.DataFrame, optional
        :func:`cosim.wavecode.throughput.amplitude_table` (the swing search), or None.
    amplitude_Ts_s : float, optional
        The bit period of the swing search, s.
    title : str
        The figure's title.
    """
    with_amp = amplitude is not None and len(amplitude)
    fig, axes = plt.subplots(
        1, 3 if with_amp else 2, figsize=(15 if with_amp else 10.5, 4.2), layout="constrained", squeeze=False
    )
    axes = axes[0]
    markers = "osD^v<>"  # overlapping curves stay visible
    for k, name in enumerate(dict.fromkeys(ladder["controller"])):
        st = _style(name)
        kw = {"color": st["color"], "marker": markers[k % len(markers)], "ms": 7 - k, "label": name}
        d = ladder[ladder["controller"] == name].sort_values("Ts_s")
        axes[0].plot(d["Ts_s"], d["ser"], **kw)
        axes[1].plot(d["Ts_s"], 100 * d["frame_success"], **kw)
        if with_amp:
            a = amplitude[amplitude["controller"] == name].sort_values("swing")
            axes[2].plot(a["swing"], 100 * a["frame_success"], **kw)
    axes[0].set_yscale("symlog", linthresh=1e-3)
    axes[0].set_ylim(bottom=0)
    axes[0].set_xlabel("bit period Ts (s)")
    axes[0].set_ylabel("symbol error rate")
    axes[0].set_title("Symbol error rate")
    axes[1].set_xlabel("bit period Ts (s)")
    axes[1].set_ylabel("frames decoded (%)")
    axes[1].set_title("Frame success")
    if with_amp:
        axes[2].set_xlabel("code swing (m$^3$/h, peak to peak)")
        axes[2].set_ylabel("frames decoded (%)")
        axes[2].set_title(f"Frame success at Ts = {amplitude_Ts_s:g} s")
    for ax in axes[1:]:
        ax.set_ylim(-5, 105)
    for ax in axes:
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9)
    fig.suptitle(title or "Throughput search")
    return fig


def plot_throughput(ladder, path: str | os.PathLike, amplitude=None, amplitude_Ts_s=None, title: str = "") -> Path:
    """:func:`throughput_figure` written to ``path`` (PNG).

    Parameters
    ----------
    ladder : pandas.DataFrame
        :func:`cosim.wavecode.throughput.ladder_table` of the search.
    path : str or path
        The PNG file (written atomically).
    amplitude : pandas.DataFrame, optional
        :func:`cosim.wavecode.throughput.amplitude_table` (the swing search), or None.
    amplitude_Ts_s : float, optional
        The bit period of the swing search, s.
    title : str
        The figure's title.
    """
    return save_figure(throughput_figure(ladder, amplitude, amplitude_Ts_s, title), path)
