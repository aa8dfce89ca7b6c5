"""The ``waterflood`` command line.

Sub-commands::

    waterflood run SCENARIO [--controller pid|mpc|cascade|fusion|all] [--out DIR] [--fmu FILE | --in-process]
    waterflood weights SCENARIO [--out DIR] [--step Q]
    waterflood steady WELL [--beta B,B,...] [--beta0 X] [--wave-layer J --wave-range LO HI] [--out DIR]
    waterflood build-fmu [--layers N] [--well FILE] [--out DIR]
    waterflood calibrate SCENARIO

A user mistake (bad file, bad value) prints one line ``waterflood: error: ...`` and exits with status 2;
no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["main"]


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def _float_list(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


# ---------------------------------------------------------------------------------------------------
# build-fmu
# ---------------------------------------------------------------------------------------------------
def _cmd_build_fmu(args: argparse.Namespace) -> int:
    from fmu_plant.build import build_fmu
    from fmu_plant.params import load_well

    params = load_well(args.well)
    path = build_fmu(args.out, params, n_layers=args.layers, micro_step_s=args.micro_step)
    print(f"wrote {path} (FMI 2.0 co-simulation, {args.layers or params.n_layers} layers)")
    return 0


# ---------------------------------------------------------------------------------------------------
# steady
# ---------------------------------------------------------------------------------------------------
def _cmd_steady(args: argparse.Namespace) -> int:
    import numpy as np

    from fmu_plant import hydraulics as hy
    from fmu_plant.params import load_well

    from .plots import plot_pressure_flow, plot_wave_amplitude

    params = load_well(args.well)
    n = params.n_layers
    beta = np.asarray(params.beta_init if args.beta is None else args.beta, dtype=float)
    if beta.size != n:
        raise CliError(f"--beta needs {n} values (one per layer), got {beta.size}")
    beta0 = params.beta0_init if args.beta0 is None else args.beta0
    try:
        op = hy.operating_point(params, beta, beta0)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    rep = hy.check_constraints(params, op)
    fr = hy.fracturing_flow_range(params, beta0)
    lines = [
        f"well {params.name}: {n} layers, ground valve opening {float(beta0):.0%}",
        "",
        f"{'layer':>5} {'opening':>8} {'C':>10} {'q':>9} {'p_layer':>9} {'b':>7} {'q_max(Pm)':>10}",
        f"{'':>5} {'':>8} {'m3/h/√MPa':>10} {'m3/h':>9} {'MPa':>9} {'MPa':>7} {'m3/h':>10}",
    ]
    for j in range(n):
        lines.append(
            f"{j + 1:>5} {beta[j]:>8.3f} {float(op.C[j]):>10.4f} {float(op.q[j]):>9.4f} "
            f"{float(op.p_layer[j]):>9.4f} {params.b_MPa[j]:>7.3f} {rep.q_max[j]:>10.3f}"
        )
    lines += [
        "",
        f"post-valve pressure P        {float(op.P):10.4f} MPa",
        f"wellhead pressure P0         {float(op.P0):10.4f} MPa   (pump shut-off {params.shutoff_pressure_MPa:.4f})",
        f"pump head H                  {float(op.H):10.2f} m",
        f"pump efficiency eta          {float(op.eta):10.4f}",
        f"whole-well flow Q            {float(op.Q):10.4f} m3/h  (sum of layer flows)",
        f"ground valve C0              {float(op.C0):10.4f} m3/h/√MPa",
        "",
        "limits",
        f"  Eq. 2  fracturing possible (P0 >= b_max = {max(params.b_MPa):g} MPa): "
        f"{'yes' if hy.fracturing_condition(op.P0, params.b_MPa) else 'NO'}",
        f"  Eq. 3  fracturing flow range (nozzles fully open): {fr.Q_min:.4f} <= Q_f < {fr.Q_max:.4f} m3/h"
        f"   [as printed in the paper: {fr.Q_min_as_printed:.3f} .. {fr.Q_max_as_printed:.3f}]",
        f"  Eq. 5  lower whole-well flow limit Q_0l = {rep.Q_0l:.4f} m3/h (all layers injecting above it)",
        f"  Eq. 8  safety limit: Q < {rep.Q_max:.4f} m3/h keeps P below Pm = {params.Pm_MPa:g} MPa",
        f"  Eq. 8  check: {'all limits satisfied' if rep.ok else 'VIOLATED'}",
    ]
    lines += [f"         - {v}" for v in rep.violations]
    layer = args.wave_layer
    if not 1 <= layer <= n:
        raise CliError(f"--wave-layer must be in 1..{n}, got {layer}")
    lo, hi = args.wave_range
    try:
        amp = hy.wave_code_amplitude(params, layer, lo, hi, beta, beta0)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    lines += [
        "",
        f"wave-code limit amplitude, nozzle {layer} {lo:.0%} -> {hi:.0%} (Fig. 5):",
        f"  dP = {amp.dP:+.4f} MPa   dP0 = {amp.dP0:+.4f} MPa   dQ = {amp.dQ:+.4f} m3/h   "
        + "  ".join(f"dq{j + 1} = {amp.dq[j]:+.4f}" for j in range(n)),
    ]
    out = Path(args.out) if args.out else Path("results") / "steady" / params.name
    f4 = plot_pressure_flow(params, out / "fig4_pressure_flow.png", beta, beta0)
    f5 = plot_wave_amplitude(params, out / "fig5_wave_amplitude.png", layer, lo, hi, beta, beta0)
    lines += ["", f"wrote {f4}", f"wrote {f5}"]
    print("\n".join(lines))
    return 0


# ---------------------------------------------------------------------------------------------------
# run
# ---------------------------------------------------------------------------------------------------
def _default_fmu(n_layers: int) -> Path:
    """build/LayeredInjectionWell.fmu in the current folder, built first if it is missing."""
    from fmu_plant.build import FMU_NAME, build_fmu

    path = Path("build") / FMU_NAME
    if not path.is_file():
        print(f"building the plant FMU into {path} (first run)", file=sys.stderr)
        build_fmu("build", n_layers=n_layers)
    return path


def _progress_bars(kinds: list[str], n_steps: int, enabled: bool):
    from tqdm import tqdm

    bars: dict[str, Any] = {}

    def update(kind: str, k: int) -> None:
        if not enabled:
            return
        bar = bars.get(kind)
        if bar is None:
            bar = bars[kind] = tqdm(total=n_steps, desc=f"{kind:>8}", unit="step", leave=True, file=sys.stderr)
        bar.update(k - bar.n)
        if k >= n_steps:
            bar.close()

    return update


def _cmd_run(args: argparse.Namespace) -> int:
    from controllers.paper import REFERENCE_TABLES

    from .design import fusion_weights
    from .master import metrics_spec, run_scenario
    from .metrics import table3
    from .plots import plot_equipment, plot_layer_flows
    from .report import format_table3
    from .results import write_results
    from .scenario import load_scenario

    sc = load_scenario(args.scenario)
    if args.duration is not None:
        if not args.duration >= sc.te_s:
            raise CliError(f"--duration must be at least te_s = {sc.te_s:g} s, got {args.duration:g}")
        sc = sc.replace(duration_s=float(args.duration))
    kinds = list(sc.controllers) if args.controller == "all" else [args.controller]
    fmu = None if args.in_process else Path(args.fmu) if args.fmu else _default_fmu(sc.n_layers)
    out = Path(args.out) if args.out else Path(sc.outputs.dir)
    weights = None
    if args.weights is not None:
        if len(args.weights) != sc.n_layers or not all(0.0 <= w <= 1.0 for w in args.weights):
            raise CliError(f"--weights needs {sc.n_layers} weights in [0, 1], got {args.weights}")
    lines = [
        f"scenario {sc.name}: {sc.n_layers} layers, te = {sc.te_s:g} s, {sc.duration_s:g} s, "
        f"plant {'in-process' if fmu is None else fmu}"
    ]
    if "fusion" in kinds:  # the same resolution as the library's run_scenario
        fw = fusion_weights(sc, args.weights)
        weights = fw
        label = {"given": "from --weights", "optimal": "optimal, Sec. 3.3", "configured": "fixed"}[fw.source]
        digits = ".3f" if fw.analysis else "g"
        lines.append(f"fusion weights ({label}): " + ", ".join(f"{w:{digits}}" for w in fw.weights))
    print("\n".join(lines), flush=True)
    progress = _progress_bars(kinds, sc.n_steps, enabled=not args.no_progress and sys.stderr.isatty())
    results = run_scenario(sc, kinds, fmu=fmu, weights=weights, progress=progress)
    t3 = table3({r.controller: r.table for r in results}, metrics_spec(sc))
    paper = REFERENCE_TABLES[sc.reference] if sc.reference else None
    print()
    print(format_table3(t3, paper))
    spec = metrics_spec(sc)
    window = (
        f"from {spec.disturbance_time_s:g} s to {spec.disturbance_end_s or sc.duration_s:g} s"
        if spec.disturbance_time_s is not None
        else "(no disturbance)"
    )
    print(
        f"\nsigma_p: start-up overshoot (max over layers); sigma_d: largest deviation {window}, % of the level;"
        "\nt_s: mean settling time of the set-point steps into +-2 % of the step; "
        "sum L_u: total opening change (fraction)."
    )
    written = write_results(
        out,
        sc,
        results,
        t3,
        csv=sc.outputs.csv,
        parquet=sc.outputs.parquet,
        extra_meta={"fmu": None if fmu is None else str(fmu)},
    )
    if sc.outputs.plots and not args.no_plots:
        runs = {r.controller: r.table for r in results}
        written.append(plot_layer_flows(runs, out / "fig11_12_layer_flows.png", f"{sc.name}: layer flows"))
        written.append(plot_equipment(runs, out / "fig13_equipment.png", f"{sc.name}: equipment"))
    print("\n" + "\n".join(f"wrote {p}" for p in written))
    return 0


# ---------------------------------------------------------------------------------------------------
# weights
# ---------------------------------------------------------------------------------------------------
def _cmd_weights(args: argparse.Namespace) -> int:
    from controllers.paper import PAPER_WEIGHTS
    from controllers.weights import optimal_weights, weight_ladder

    from .master import design_model
    from .plots import plot_weight_ladder
    from .scenario import load_scenario

    sc = load_scenario(args.scenario)
    if not args.step > 0:
        raise CliError(f"--step must be > 0 m3/h, got {args.step:g}")
    model = design_model(sc)
    wa = optimal_weights(model, sc.controller_config, step=args.step)  # what weights = "optimal" runs with
    print(
        f"optimal fusion weights of {sc.name} ({wa.structure} fusion; Sec. 3.3, Eq. 34-39, on the nominal linear "
        f"model; set-point steps of {args.step:g} m3/h):"
    )
    print(f"{'loop':>4} {'w*':>7} {'cascade overshoot':>18}  overshoot-free weights W*  rule")
    for i, w in enumerate(wa.weights):
        free = " U ".join(f"[{lo:.3f}, {hi:.3f}]" for lo, hi in wa.free_sets[i]) or "none"
        print(f"{i + 1:>4} {w:>7.3f} {100 * wa.cascade_overshoot[i]:>17.2f}%  {free:<25}  {wa.rule[i]}")
    if sc.n_layers == len(PAPER_WEIGHTS):
        print("paper's weights for its own well: " + ", ".join(f"{w:g}" for w in PAPER_WEIGHTS))
    responses = weight_ladder(model, sc.controller_config, wa.weights, levels=11, step=args.step, n_steps=80)
    out = Path(args.out) if args.out else Path(sc.outputs.dir)
    path = plot_weight_ladder(responses, wa.weights, out / "fig18_weights.png", args.step, f"{sc.name}: fusion weights")
    print(f"wrote {path}")
    return 0


# ---------------------------------------------------------------------------------------------------
# calibrate
# ---------------------------------------------------------------------------------------------------
def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .calibration import calibrate
    from .report import format_calibration
    from .scenario import load_scenario

    sc = load_scenario(args.scenario)
    res = calibrate(sc, log=(lambda s: None) if args.quiet else print, maxfev=args.maxfev)
    print(format_calibration(res))
    return 0


# ---------------------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    from fmu_plant.params import DEFAULT_WELL_FILE

    p = argparse.ArgumentParser(prog="waterflood", description="Layered water injection co-simulation toolkit")
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build-fmu", help="build the plant FMU (FMI 2.0 co-simulation)")
    b.add_argument("--layers", type=int, default=None, help="number of layers N (default: the well's)")
    b.add_argument("--well", default=str(DEFAULT_WELL_FILE), help="well TOML file with the default parameters")
    b.add_argument("--out", default="build", help="output folder (default: build)")
    b.add_argument("--micro-step", type=float, default=0.1, help="default internal step, s (default 0.1)")
    b.set_defaults(func=_cmd_build_fmu)

    r = sub.add_parser("run", help="run a scenario with one or all controllers: Table 3, CSV/Parquet, plots")
    r.add_argument("scenario", help="scenario TOML file, e.g. scenarios/paper_flow_control.toml")
    r.add_argument("--controller", default="all", choices=["pid", "mpc", "cascade", "fusion", "all"])
    r.add_argument("--out", default=None, help="output folder (default: the scenario's outputs.dir)")
    r.add_argument("--fmu", default=None, help="plant FMU (default build/LayeredInjectionWell.fmu, built if missing)")
    r.add_argument("--in-process", action="store_true", help="call the plant model in-process instead of the FMU")
    r.add_argument("--duration", type=float, default=None, help="override the scenario duration, s")
    r.add_argument("--weights", type=_float_list, default=None, help="fusion weights, comma-separated (0..1)")
    r.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)

    w = sub.add_parser("weights", help="optimal fusion weights of a scenario's controllers (Sec. 3.3, Fig. 18)")
    w.add_argument("scenario", help="scenario TOML file")
    w.add_argument("--out", default=None, help="folder for the Fig. 18 plot (default: the scenario's outputs.dir)")
    w.add_argument("--step", type=float, default=0.1, help="set-point step of the analysis, m3/h (default 0.1)")
    w.set_defaults(func=_cmd_weights)

    c = sub.add_parser("calibrate", help="fit the hidden plant parameters to the paper's PID and MPC rows")
    c.add_argument("scenario", help="scenario TOML file (the paper's flow-control scenario)")
    c.add_argument("--maxfev", type=int, default=200, help="Nelder-Mead evaluations at most")
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=_cmd_calibrate)

    s = sub.add_parser("steady", help="operating point, limits (Eq. 2-8) and Fig. 4/5 plots of a well")
    s.add_argument("well", help="well TOML file, e.g. wells/paper_3layer.toml")
    s.add_argument("--beta", type=_float_list, default=None, help="nozzle openings, comma-separated (0..1)")
    s.add_argument("--beta0", type=float, default=None, help="ground valve opening (0..1)")
    s.add_argument("--wave-layer", type=int, default=2, help="layer whose nozzle makes the wave code (default 2)")
    s.add_argument(
        "--wave-range",
        type=float,
        nargs=2,
        default=(0.5, 0.75),
        metavar=("LO", "HI"),
        help="opening range of the wave code (default 0.5 0.75, the paper's Fig. 5)",
    )
    s.add_argument("--out", default=None, help="folder for the PNG plots (default results/steady/<well>)")
    s.set_defaults(func=_cmd_steady)
    return p


def _user_errors() -> tuple[type[BaseException], ...]:
    from controllers.exceptions import ControllerError
    from fmu_plant.exceptions import PlantError

    from .exceptions import CosimError

    return (CliError, CosimError, ControllerError, PlantError, ValueError, FileNotFoundError)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``waterflood`` console script; returns the exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except _user_errors() as exc:
        print(f"waterflood: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("waterflood: interrupted; no result file was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
