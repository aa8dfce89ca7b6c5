"""The ``waterflood`` command line.

Sub-commands::

    waterflood build-fmu [--layers N] [--well FILE] [--out DIR]
    waterflood steady WELL [--beta B,B,...] [--beta0 X] [--wave-layer J --wave-range LO HI] [--out DIR]

A user mistake (bad file, bad value) prints one line ``waterflood: error: ...`` and exits with status 2;
no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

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


_USER_ERRORS: tuple[type[BaseException], ...] = (CliError, ValueError, FileNotFoundError)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``waterflood`` console script; returns the exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except _USER_ERRORS as exc:
        print(f"waterflood: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
