"""PNG figures in the style of the paper's Fig. 4, 5, 11-13, 15-18 (matplotlib, Agg backend).

Every function takes the data it plots and a target path and writes the figure atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from fmu_plant import hydraulics as hy
from fmu_plant.params import WellParams

from .fileio import atomic_path

__all__ = ["plot_equipment", "plot_layer_flows", "plot_pressure_flow", "plot_wave_amplitude", "plot_weight_ladder"]

_LAYER_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _save(fig, path: str | os.PathLike) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def _color(j: int) -> str:
    return _LAYER_COLORS[j % len(_LAYER_COLORS)]


def plot_pressure_flow(params: WellParams, path: str | os.PathLike, beta=None, beta0=None) -> Path:
    """Fig. 4 style: post-valve pressure versus layer and whole-well flow.

    Left: Eq. 7 for every layer at its opening (colours), their sum (black), the pump-and-ground-valve supply
    curve (dashed) and the operating point. Right: the whole-well operating point as each nozzle alone
    sweeps 0..1 - opening one nozzle drives the whole-well pressure-flow point downward.
    """
    beta = np.asarray(params.beta_init if beta is None else beta, dtype=float)
    op = hy.operating_point(params, beta, beta0)
    P_grid = np.linspace(0.0, params.shutoff_pressure_MPa, 400)
    cur = hy.pressure_flow_curves(params, P_grid, beta, beta0)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    for j in range(params.n_layers):
        ax.plot(cur["q"][:, j], P_grid, color=_color(j), label=f"layer {j + 1} (opening {beta[j]:.0%})")
    ax.plot(cur["Q"], P_grid, color="k", lw=2, label="whole well (sum)")
    ax.plot(cur["Q_supply"], P_grid, "k--", lw=1, label="pump + ground valve")
    ax.plot(float(op.Q), float(op.P), "ko", ms=7)
    ax.annotate(
        f"P = {float(op.P):.3f} MPa\nQ = {float(op.Q):.3f} m$^3$/h",
        (float(op.Q), float(op.P)),
        textcoords="offset points",
        xytext=(-120, -40),
    )
    for j in range(params.n_layers):
        ax.plot(float(op.q[j]), float(op.P), "o", color=_color(j))
    ax.axhline(params.Pm_MPa, color="r", lw=0.8, ls=":", label=f"safety pressure Pm = {params.Pm_MPa:g} MPa")
    ax.set_xlim(0, max(1.2 * float(op.Q), 1.0))
    ax.set_xlabel("flow (m$^3$/h)")
    ax.set_ylabel("post-valve pressure P (MPa)")
    ax.set_title("Steady-state pressure-flow curves (Eq. 6-7)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")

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
    ax2.legend(fontsize=8, loc="lower right")
    fig.suptitle(f"{params.name}: steady state")
    return _save(fig, path)


def plot_wave_amplitude(
    params: WellParams,
    path: str | os.PathLike,
    layer: int = 2,
    beta_low: float = 0.5,
    beta_high: float = 0.75,
    beta=None,
    beta0=None,
) -> Path:
    """Fig. 5 style: pressure-flow curves with one nozzle at two openings and the resulting limit amplitude."""
    amp = hy.wave_code_amplitude(params, layer, beta_low, beta_high, beta, beta0)
    P_grid = np.linspace(0.0, params.shutoff_pressure_MPa, 400)
    fig, ax = plt.subplots(figsize=(7, 5))
    for opening, op, ls in ((beta_low, amp.low, "-"), (beta_high, amp.high, "--")):
        cur = hy.pressure_flow_curves(params, P_grid, op.beta, beta0)
        ax.plot(
            cur["q"][:, layer - 1],
            P_grid,
            ls,
            color=_color(layer - 1),
            label=f"layer {layer} at {opening:.0%}",
        )
        ax.plot(cur["Q"], P_grid, ls, color="k", label=f"whole well, layer {layer} at {opening:.0%}")
        ax.plot(float(op.Q), float(op.P), "ko")
        ax.plot(float(op.q[layer - 1]), float(op.P), "o", color=_color(layer - 1))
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
    ax.legend(fontsize=8, loc="lower right")
    return _save(fig, path)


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


def plot_layer_flows(runs: dict, path: str | os.PathLike, title: str = "") -> Path:
    """Fig. 11/12 style: each layer's flow against its set-point for every controller run.

    ``runs`` maps a controller name to its results table (columns ``time``, ``r[i]``, ``q[i]``).
    """
    first = next(iter(runs.values()))
    n = _n_layers(first)
    fig, axes = plt.subplots(n, 1, figsize=(10, 2.6 * n), sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        ax.plot(first["time"], first[f"r[{i + 1}]"], "k--", lw=1.2, label="set-point")
        for name, df in runs.items():
            st = _style(name)
            ax.plot(df["time"], df[f"q[{i + 1}]"], color=st["color"], ls=st["ls"], lw=1.2, label=name)
        ax.set_ylabel(f"q{i + 1} (m$^3$/h)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=len(runs) + 1, fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "Layer flow control")
    return _save(fig, path)


def plot_equipment(runs: dict, path: str | os.PathLike, title: str = "") -> Path:
    """Fig. 13 style: pump head, whole-well flow, pump efficiency and the distributor signal (openings)."""
    first = next(iter(runs.values()))
    n = _n_layers(first)
    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    for name, df in runs.items():
        st = _style(name)
        axes[0].plot(df["time"], df["H"], color=st["color"], lw=1.1, label=name)
        axes[1].plot(df["time"], df["Q"], color=st["color"], lw=1.1, label=name)
        axes[2].plot(df["time"], 100 * df["eta"], color=st["color"], lw=1.1, label=name)
        for i in range(n):
            axes[3].plot(
                df["time"],
                df[f"u[{i + 1}]"],
                color=st["color"],
                lw=0.9,
                ls=("-", "--", ":", "-.")[i % 4],
                label=f"{name} nozzle {i + 1}" if i == 0 else None,
            )
    axes[0].set_ylabel("pump head H (m)")
    axes[1].set_ylabel("whole-well flow Q (m$^3$/h)")
    axes[2].set_ylabel("pump efficiency (%)")
    axes[3].set_ylabel("distributor signal\n(opening command)")
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=len(runs), fontsize=8)
    axes[3].text(0.01, 0.02, "line style: nozzle 1 solid, 2 dashed, 3 dotted", transform=axes[3].transAxes, fontsize=7)
    fig.suptitle(title or "Equipment operating parameters")
    return _save(fig, path)


def plot_weight_ladder(responses: dict, w_star, path: str | os.PathLike, step: float, title: str = "") -> Path:
    """Fig. 18 style: each loop's set-point step response for a ladder of fusion weights.

    ``responses[loop][w] = (t, y)`` (normalised by the step; :func:`controllers.weights.weight_ladder` gives
    them), ``w_star[loop]`` the optimal weight (drawn in red). One panel per loop, at most four per row.
    """
    n = len(responses)
    ncols = min(n, 4)
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5 * ncols, 4 * nrows), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.set_visible(False)
            continue
        for w in sorted(responses[i]):
            t, z = responses[i][w]
            is_star = abs(w - w_star[i]) < 1e-9
            ax.plot(
                t,
                z,
                color="red" if is_star else cmap(w),
                lw=2.2 if is_star else 1.0,
                label=f"w* = {w:.3f}" if is_star else f"w = {w:.2g}",
                zorder=3 if is_star else 2,
            )
        ax.axhline(1.0, color="k", ls="--", lw=1)
        ax.set_title(f"loop {i + 1}")
        ax.set_xlabel("time after the set-point step (s)")
        ax.set_ylabel(f"normalised flow (step {step:g} m$^3$/h)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
    fig.suptitle(title or "Fusion output for different cascade weights (Fig. 18 style)")
    return _save(fig, path)
