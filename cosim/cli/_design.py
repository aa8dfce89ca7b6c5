"""The design commands: ``weights`` (the optimal fusion weights), ``steady`` (a well's operating point and
limits), ``calibrate`` (the fit to the paper's Table 3), ``build-fmu`` (the plant and controller FMUs) and
``well`` (an N-layer well file)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ._errors import CliError
from ._options import check_layers, check_out_dir, check_out_file, fractions
from ._outcome import Outcome

if TYPE_CHECKING:
    import numpy as np

    from fmu_plant.params import WellParams

    from ..scenario import Scenario

__all__ = ["cmd_build_fmu", "cmd_calibrate", "cmd_steady", "cmd_weights", "cmd_well"]


# ---------------------------------------------------------------------------------------------------
# build-fmu
# ---------------------------------------------------------------------------------------------------
def _check_build_fmu(args: argparse.Namespace) -> tuple[Scenario | None, list[float] | None, int | None, Path]:
    """Every option of ``build-fmu``: the scenario of the controller FMUs, their weights, the layers, the folder."""
    check_layers(args.layers)
    if not (math.isfinite(args.micro_step) and args.micro_step > 0):
        raise CliError(f"--micro-step must be a finite number of seconds > 0, got {args.micro_step!r}")
    if not args.controllers:
        for option, given in (("--scenario", args.scenario), ("--weights", args.weights)):
            if given is not None:
                raise CliError(f"{option} chooses the controller FMUs' settings: add --controllers")
        if args.sample_tolerance is not None:
            raise CliError("--sample-tolerance sets the controller FMUs' sampling: add --controllers")
    sc = weights = None
    n_layers = args.layers
    if args.controllers:
        from ..scenario import load_scenario

        sc = load_scenario(args.scenario or "paper_flow_control")
        if n_layers is not None and n_layers != sc.n_layers:
            raise CliError(f"--layers {n_layers} differs from the {sc.n_layers} layers of scenario {sc.name}")
        n_layers = sc.n_layers
        if args.weights is not None:
            weights = fractions(args.weights, sc.n_layers, "--weights", "one fusion weight per layer")
        st = args.sample_tolerance
        if st is not None and not (math.isfinite(st) and 0.0 <= st <= 0.5):
            raise CliError(f"--sample-tolerance must be in [0, 0.5] (a fraction of te), got {st!r}")
    out = check_out_dir(Path(args.out), "--out")
    return sc, weights, n_layers, out


def _check_native_options(args: argparse.Namespace) -> list[str]:
    """The platforms of ``--native`` (``--fmi`` and ``--platforms`` need it)."""
    from fmu_plant.native import PLATFORMS

    if not args.native:
        for option, given in (("--fmi", args.fmi), ("--platforms", args.platforms)):
            if given is not None:
                raise CliError(f"{option} chooses what the native plant FMUs are built for: add --native")
        return []
    names = [p.strip() for p in (args.platforms or "linux64").split(",")]
    bad = [p for p in names if p not in PLATFORMS]
    if bad or not names:
        raise CliError(f"--platforms must be a comma-separated list of {', '.join(PLATFORMS)}, got {args.platforms!r}")
    return list(dict.fromkeys(names))


def _build_native(
    args: argparse.Namespace, params: WellParams, n_layers: int | None, out: Path, platforms: list[str]
) -> None:
    """The native plant FMUs (FMI 2.0 and/or 3.0) for the well ``params`` (resized to ``n_layers``)."""
    from fmu_plant.native import NativeBuildError, build_native_fmus
    from fmu_plant.scaling import well_for_layers

    if n_layers is not None:
        params = well_for_layers(n_layers, params)
    try:
        paths = build_native_fmus(out, params, args.fmi or "both", platforms, args.micro_step)
    except (NativeBuildError, ValueError) as exc:
        raise CliError(str(exc)) from None
    for path in paths:
        version = "3.0" if path.stem.endswith("fmi3") else "2.0"
        print(
            f"wrote {path} (native C, FMI {version} co-simulation, {params.n_layers} layers, "
            f"binaries for {', '.join(platforms)}, sources included)"
        )


def cmd_build_fmu(args: argparse.Namespace, outcome: Outcome) -> int:
    """``waterflood build-fmu``: the plant FMU, and with ``--controllers`` the four controller FMUs."""
    from fmu_plant.build import build_fmu
    from fmu_plant.params import DEFAULT_WELL, load_well

    sc, weights, n_layers, out = _check_build_fmu(args)
    platforms = _check_native_options(args)
    plant = None if sc is None else sc.plant  # the plant the scenario runs
    params = load_well(args.well or DEFAULT_WELL) if args.well is not None or plant is None else plant
    outcome.out = out
    if args.native:
        _build_native(args, params, n_layers, out, platforms)
    else:
        path = build_fmu(out, params, n_layers=n_layers, micro_step_s=args.micro_step)
        print(f"wrote {path} (FMI 2.0 co-simulation, {n_layers or params.n_layers} layers)")
    if sc is not None:
        from ..controller_fmus import build_scenario_fmus

        paths = build_scenario_fmus(sc, out, weights=weights, sample_tolerance=args.sample_tolerance)
        for kind, p in paths.items():
            print(f"wrote {p} ({kind} controller of scenario {sc.name}: {sc.n_layers} loops, te = {sc.te_s:g} s)")
        if args.native:
            _build_native_controllers(args, sc, out, platforms, weights)
    return 0


def _build_native_controllers(args: argparse.Namespace, sc: Any, out: Path, platforms: list[str], weights: Any) -> None:
    """The native (C) controller FMUs of the scenario ``sc`` for ``--fmi`` (FMI 2.0, FMI 3.0 co-simulation and the
    FMI 3.0 clocked variant): PID, MPC, the cascade and the fusion (every structure and decoupler)."""
    from controllers.native import NATIVE_KINDS, NativeBuildError, build_native_controller_fmu

    from ..controller_fmus import scenario_fmu_spec

    spec = scenario_fmu_spec(sc, NATIVE_KINDS, weights)
    tol = spec.sample_tolerance if args.sample_tolerance is None else args.sample_tolerance
    versions = ("2", "3") if args.fmi in (None, "both") else (args.fmi,)
    for kind in NATIVE_KINDS:
        variants = [(v, False) for v in versions] + ([("3", True)] if "3" in versions else [])
        for fmi, clocked in variants:
            try:
                p = build_native_controller_fmu(
                    kind, spec.model, spec.config, out, u_start=spec.u_start, y_start=spec.y_start,
                    r_start=spec.r_start, sample_tolerance=tol, source=spec.source, stop_time=spec.stop_time,
                    platforms=platforms, fmi=fmi, scheduled=clocked,
                )  # fmt: skip
            except (NativeBuildError, ValueError) as exc:
                raise CliError(str(exc)) from None
            what = "FMI 3.0 Scheduled Execution, clock te" if clocked else f"FMI {fmi}.0 co-simulation"
            print(f"wrote {p} ({kind} controller of scenario {sc.name}, native C, {what}, {', '.join(platforms)})")


# ---------------------------------------------------------------------------------------------------
# steady
# ---------------------------------------------------------------------------------------------------
def _steady_report(params: WellParams, beta: np.ndarray, beta0: float, layer: int, lo: float, hi: float) -> str:
    """The operating point, the limits (Eq. 2-8) and the wave code's limit amplitude (Fig. 5) as text."""
    from fmu_plant import hydraulics as hy

    n = params.n_layers
    op = hy.operating_point(params, beta, beta0)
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
    amp = hy.wave_code_amplitude(params, layer, lo, hi, beta, beta0)
    lines += [
        "",
        f"wave-code limit amplitude, nozzle {layer} {lo:.0%} -> {hi:.0%} (Fig. 5):",
        f"  dP = {amp.dP:+.4f} MPa   dP0 = {amp.dP0:+.4f} MPa   dQ = {amp.dQ:+.4f} m3/h   "
        + "  ".join(f"dq{j + 1} = {amp.dq[j]:+.4f}" for j in range(n)),
    ]
    return "\n".join(lines)


def cmd_steady(args: argparse.Namespace, outcome: Outcome) -> int:
    """``waterflood steady``: a well's operating point, its limits and the Fig. 4/5 plots."""
    import numpy as np

    from fmu_plant.params import load_well

    from ..fileio import OutputStage
    from ..plots import plot_pressure_flow, plot_wave_amplitude

    params = load_well(args.well)
    n = params.n_layers
    beta = np.asarray(params.beta_init if args.beta is None else fractions(args.beta, n, "--beta", "one per layer"))
    beta0 = params.beta0_init if args.beta0 is None else args.beta0
    if not (math.isfinite(beta0) and 0.0 <= beta0 <= 1.0):
        raise CliError(f"--beta0 must be in [0, 1], got {beta0:g}")
    layer = min(2, n) if args.wave_layer is None else args.wave_layer  # the paper's Fig. 5 codes with layer 2
    if not 1 <= layer <= n:
        raise CliError(f"--wave-layer must be in 1..{n}, got {layer}")
    lo, hi = fractions(args.wave_range, 2, "--wave-range", "LO HI")
    if lo == hi:
        raise CliError(f"--wave-range needs two different openings, got {lo:g} {hi:g}")
    out = check_out_dir(Path(args.out) if args.out else Path("results") / "steady" / params.name, "--out")
    outcome.out = out

    print(_steady_report(params, beta, beta0, layer, lo, hi), flush=True)
    with OutputStage(out) as stage:
        outcome.stage = stage
        plot_pressure_flow(params, stage.path("fig4_pressure_flow.png"), beta, beta0)
        plot_wave_amplitude(params, stage.path("fig5_wave_amplitude.png"), layer, lo, hi, beta, beta0)
        written = stage.commit()
    print("\n" + "\n".join(f"wrote {p}" for p in written))
    return 0


# ---------------------------------------------------------------------------------------------------
# weights, calibrate
# ---------------------------------------------------------------------------------------------------
DEFAULT_TOLERANCES = (0.0, 0.001, 0.005, 0.01, 0.02, 0.05)
"""Tolerances of the w*(tolerance) curve of ``waterflood weights`` (fractions of the step)."""


def _check_weights(args: argparse.Namespace) -> tuple[float | None, tuple[float, ...]]:
    if not (math.isfinite(args.step) and args.step > 0):
        raise CliError(f"--step must be > 0 m3/h, got {args.step:g}")
    tol = args.tolerance
    if tol is not None and not (math.isfinite(tol) and 0.0 <= tol < 1.0):
        raise CliError(f"--tolerance must be in [0, 1) (a fraction of the step), got {tol:g}")
    tols = DEFAULT_TOLERANCES if args.tolerances is None else tuple(args.tolerances)
    if not tols or not all(math.isfinite(t) and 0.0 <= t < 1.0 for t in tols):
        raise CliError(f"--tolerances must be fractions in [0, 1), got {list(tols)}")
    return tol, tols


def cmd_weights(args: argparse.Namespace, outcome: Outcome) -> int:
    """``waterflood weights``: the optimal fusion weights (Sec. 3.3) by the exact evaluation and by the paper's
    closed form (Eq. 35-38a), w*(tolerance), the Fig. 18 plot and the two readings' plots."""
    from ..scenario import load_scenario

    sc = load_scenario(args.scenario)
    tol_arg, tols = _check_weights(args)
    out = check_out_dir(Path(args.out) if args.out else Path(sc.outputs.dir), "--out")
    outcome.out = out

    import numpy as np

    from controllers.paper import PAPER_WEIGHTS
    from controllers.weights import optimal_weights, tolerance_curve, weight_ladder
    from controllers.weights_closed_form import closed_form_weights, replace_tolerance
    from fmu_plant._blas import single_blas_thread

    from ..design import controller_config, design_model
    from ..fileio import OutputStage
    from ..plots import plot_weight_ladder
    from ..plots_readings import plot_closed_form, plot_tolerance_curve

    model = design_model(sc)
    cfg = controller_config(sc)
    if tol_arg is not None:
        cfg = replace_tolerance(cfg, tol_arg)
    tol = cfg.fusion.overshoot_tolerance
    with single_blas_thread():  # small matrices only: BLAS threads only cost (docs/PERFORMANCE.md)
        wa = optimal_weights(model, cfg, step=args.step)  # what weights = "optimal" runs with
        print(
            f"optimal fusion weights of {sc.name} ({wa.structure} fusion, decoupler {cfg.cascade.decoupler}; Sec. 3.3, "
            f"Eq. 34-39, on the nominal linear model; set-point steps of {args.step:g} m3/h; overshoot tolerance "
            f"{tol:g} of the step):"
        )
        print(f"{'loop':>4} {'w*':>7} {'cascade overshoot':>18}  overshoot-free weights W*  rule")
        for i, w in enumerate(wa.weights):
            free = " U ".join(f"[{lo:.3f}, {hi:.3f}]" for lo, hi in wa.free_sets[i]) or "none"
            print(f"{i + 1:>4} {w:>7.3f} {100 * wa.cascade_overshoot[i]:>17.2f}%  {free:<25}  {wa.rule[i]}")
        paper = PAPER_WEIGHTS if sc.n_layers == len(PAPER_WEIGHTS) else None
        if paper is not None:
            print("paper's weights for its own well: " + ", ".join(f"{w:g}" for w in PAPER_WEIGHTS))

        cf = None if args.no_closed_form else closed_form_weights(model, cfg, step=args.step)
        if cf is not None:  # what weights = "closed_form" runs with
            print(
                "\nclosed form (Eq. 35-38a: Tustin, order-2 reduction, the argmin of Eq. 38a; what weights = "
                '"closed_form" runs with):'
            )
            print(f"{'loop':>4} {'exact w*':>9} {'closed w*':>10} {'difference':>11} {'reduced cascade':>16}  rule")
            for i in range(sc.n_layers):
                d = float(cf.weights[i] - wa.weights[i])
                casc = "overshoots" if cf.cascade_overshoots[i] else "no overshoot"
                print(f"{i + 1:>4} {wa.weights[i]:>9.3f} {cf.weights[i]:>10.3f} {d:>+11.3f} {casc:>16}  {cf.rule[i]}")

        tol_grid, w_tol = tolerance_curve(model, cfg, tols, step=args.step)
        print("\nw*(overshoot tolerance), exact evaluation:")
        print(f"{'tolerance':>10}  " + "  ".join(f"{'loop ' + str(i + 1):>7}" for i in range(sc.n_layers)))
        for t, row in zip(tol_grid, w_tol, strict=True):
            print(f"{100 * t:>9.2f}%  " + "  ".join(f"{x:>7.3f}" for x in row))

        responses = weight_ladder(model, cfg, wa.weights, levels=11, step=args.step, n_steps=80)
        with OutputStage(out) as stage:
            outcome.stage = stage
            title = f"{sc.name}: fusion weights"
            plot_weight_ladder(responses, wa.weights, stage.path("fig18_weights.png"), args.step, title)
            if tol_grid.size > 1:  # a curve needs two tolerances
                plot_tolerance_curve(
                    tol_grid, w_tol, stage.path("weights_tolerance.png"), paper, f"{sc.name}: w* against the tolerance"
                )
            if cf is not None:
                plot_closed_form(
                    cf, np.asarray(wa.weights), stage.path("weights_closed_form.png"), f"{sc.name}: Eq. 38a"
                )
            written = stage.commit()
        print("\n".join(f"wrote {p}" for p in written))
        return 0


def cmd_calibrate(args: argparse.Namespace, _outcome: Outcome) -> int:
    """``waterflood calibrate``: fit the actuator and the disturbance to the PID row of the paper's Table 3."""
    from ..scenario import load_scenario

    sc = load_scenario(args.scenario)
    if args.maxfev < 1:
        raise CliError(f"--maxfev must be >= 1, got {args.maxfev}")

    from ..calibration import calibrate
    from ..report import format_calibration

    res = calibrate(sc, log=(lambda _line: None) if args.quiet else print, maxfev=args.maxfev)
    print(format_calibration(res))
    return 0


# ---------------------------------------------------------------------------------------------------
# well
# ---------------------------------------------------------------------------------------------------
def cmd_well(args: argparse.Namespace, _outcome: Outcome) -> int:
    """``waterflood well``: write an N-layer well file built from a well's layers."""
    from fmu_plant.params import load_well, well_to_toml
    from fmu_plant.scaling import well_for_layers

    from ..fileio import atomic_write

    check_layers(args.layers)
    out = check_out_file(Path(args.out), "--out", args.force)
    base = load_well(args.base)
    well = well_for_layers(args.layers, base)
    text = well_to_toml(well)
    atomic_write(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    print(f"wrote {out}: {well.name}, {well.n_layers} layers ({well.description})")
    return 0
