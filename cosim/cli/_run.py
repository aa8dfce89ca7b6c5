"""The commands ``run`` (a scenario with one or all controllers: Table 3, files, plots) and ``export`` (the
closed loop as FMUs and system files for other FMI masters)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ._errors import CliError
from ._masters import OtherMasters, check_controller_fmu, check_other_masters
from ._options import check_duration, check_fmu, check_out_dir, check_run_size, default_fmu, fractions
from ._outcome import Outcome

if TYPE_CHECKING:
    import pandas as pd

    from ..design import FusionWeights
    from ..master import RunResult
    from ..scenario import Scenario

__all__ = ["cmd_export", "cmd_run"]


@dataclass
class _RunPlan:
    """A run's options, checked."""

    sc: Scenario
    kinds: list[str]
    weights: list[float] | None
    """--weights, one per layer"""
    other: OtherMasters
    out: Path
    fmu: Path | None
    """the plant FMU (None: in-process, or the engine's own)"""


def _check_run(args: argparse.Namespace, outcome: Outcome) -> _RunPlan:
    """Every option of ``run``, cheap checks first: nothing is computed before all are known to be usable."""
    from ..scenario import load_scenario

    sc = load_scenario(args.scenario)
    kinds = list(sc.controllers) if args.controller == "all" else [args.controller]
    if args.duration is not None:
        sc = sc.replace(duration_s=check_duration(args.duration, sc.te_s, "--duration"))
        check_run_size(sc, kinds, "--duration")
    else:
        check_run_size(sc, kinds, f"duration_s of {sc.source}:")
    weights = None
    if args.weights is not None:
        if "fusion" not in kinds:
            raise CliError(f"--weights sets the fusion weights, but this run has no fusion controller ({kinds})")
        weights = fractions(args.weights, sc.n_layers, "--weights", "one fusion weight per layer")
    sc, kinds, other = check_other_masters(args, sc, kinds)
    out = check_out_dir(Path(args.out) if args.out else Path(sc.outputs.dir), "--out")
    outcome.out = out
    if args.in_process or other.engine:
        fmu = None
    elif args.fmu:
        fmu = check_fmu(Path(args.fmu), sc.n_layers, "--fmu")
    else:
        fmu = default_fmu(sc.n_layers)
    return _RunPlan(sc, kinds, weights, other, out, fmu)


def _print_header(plan: _RunPlan) -> FusionWeights | None:
    """Print what runs; returns the fusion weights of the run (None: no in-process fusion controller)."""
    from ..design import fusion_weights

    sc = plan.sc
    lines = [
        f"scenario {sc.name}: {sc.n_layers} layers, te = {sc.te_s:g} s, {sc.duration_s:g} s, "
        + plan.other.describe(plan.fmu)
    ]
    lines += plan.other.lines(sc)
    fw = None
    if "fusion" in plan.kinds and plan.other.controller_fmu is None:  # the same resolution as the library's run
        fw = fusion_weights(sc, plan.weights)
        label = {
            "given": "from --weights",
            "optimal": "optimal, Sec. 3.3",
            "closed_form": "closed form, Eq. 35-38a",
            "configured": "fixed",
        }[fw.source]
        digits = ".3f" if fw.analysis else "g"
        lines.append(f"fusion weights ({label}): " + ", ".join(f"{w:{digits}}" for w in fw.weights))
    print("\n".join(lines), flush=True)
    return fw


def _print_tables(sc: Scenario, results: list[RunResult]) -> tuple[dict[str, pd.DataFrame], pd.DataFrame, pd.DataFrame]:
    """Print Table 3 (next to the paper's) and the per-step table; returns the runs' tables, Table 3, the steps."""
    from controllers.paper import REFERENCE_TABLES

    from ..master import metrics_spec
    from ..metrics import step_table, table3
    from ..report import format_step_table, format_table3

    spec = metrics_spec(sc)
    runs = {r.controller: r.table for r in results}
    t3 = table3(runs, spec)
    steps = step_table(runs, spec)
    paper = REFERENCE_TABLES[sc.reference] if sc.reference else None
    print()
    print(format_table3(t3, paper))
    window = (
        f"from {spec.disturbance_time_s:g} s to {spec.disturbance_end_s or sc.duration_s:g} s"
        if spec.disturbance_time_s is not None
        else "(no disturbance)"
    )
    print(
        f"\nsigma_p: start-up overshoot (max over layers); sigma_d: largest deviation {window}, % of the level;"
        "\nt_s: mean over the settled set-point steps of the time to stay within the band, max(2 % of the step, "
        "2 x the meter noise); sum L_u: total opening change from the initial openings (fraction).",
        flush=True,
    )
    print("\nper set-point step and layer:\n" + format_step_table(steps), flush=True)
    return runs, t3, steps


def cmd_run(args: argparse.Namespace, outcome: Outcome) -> int:
    """``waterflood run``: the scenario with one or all controllers; Table 3, result files and plots.

    ``args.progress_bars`` makes the progress callback (:func:`cosim.cli._progress.run_progress`'s signature).
    """
    plan = _check_run(args, outcome)
    from fmu_plant._blas import single_blas_thread

    with single_blas_thread():  # every matrix of a run is small: BLAS threads only cost (docs/PERFORMANCE.md)
        return _run_work(args, outcome, plan)


def _run_work(args: argparse.Namespace, outcome: Outcome, plan: _RunPlan) -> int:
    """The work of ``run`` once its options are checked: the runs, the tables, the files."""
    from ..fileio import OutputStage
    from ..master import run_scenario
    from ..results import write_results

    sc, kinds, fmu = plan.sc, plan.kinds, plan.fmu
    fw = _print_header(plan)
    progress: Callable[[str, int], None] = args.progress_bars(
        kinds, sc.n_steps, enabled=not args.no_progress and sys.stderr.isatty()
    )
    results = plan.other.run(sc, kinds, fmu, fw, progress) if plan.other.active else None
    if results is None:
        weights = fw if fw is not None else plan.weights
        results = run_scenario(sc, kinds, fmu=fmu, weights=weights, progress=progress)
    runs, t3, steps = _print_tables(sc, results)
    # every file of the run goes into a stage inside the output folder and is moved into place at the end
    try:
        with OutputStage(plan.out, manifest="results.json") as stage:
            outcome.stage = stage
            steps.to_csv(stage.path("steps.csv"), index=False, float_format="%.6g")
            if sc.outputs.plots and not args.no_plots:
                from ..plots import plot_equipment, plot_layer_flows  # matplotlib only when there are plots

                plot_layer_flows(runs, stage.path("fig11_12_layer_flows.png"), f"{sc.name}: layer flows")
                plot_equipment(runs, stage.path("fig13_equipment.png"), f"{sc.name}: equipment")
            write_results(
                stage,
                sc,
                results,
                t3,
                csv=sc.outputs.csv,
                parquet=sc.outputs.parquet,
                extra_meta={"fmu": None if fmu is None else str(fmu)},
            )
            written = stage.commit()
    except OSError as exc:
        if outcome.stage is not None and outcome.stage.committed:
            raise
        raise CliError(f"cannot write the results into {plan.out}: {exc} (the files there are as they were)") from None
    print("\n" + "\n".join(f"wrote {p}" for p in sorted(written, key=lambda p: p.suffix == ".png")))
    return 0


def _check_export(args: argparse.Namespace, outcome: Outcome) -> tuple[Scenario, Path | None, list[float] | None, Path]:
    """Every option of ``export`` (before any work): the scenario, the controller FMU, the weights, the folder."""
    from ..scenario import load_scenario

    sc = load_scenario(args.scenario)
    if args.duration is not None:
        sc = sc.replace(duration_s=check_duration(args.duration, sc.te_s, "--duration"))
    kind = args.controller
    from ..engines import check_exportable  # once the scenario is read: a mistake in it is told without the engines

    try:
        check_exportable(sc, kind)
    except Exception as exc:
        raise CliError(str(exc)) from None
    controller_fmu = None
    if args.controller_fmu is not None:
        controller_fmu = Path(args.controller_fmu)
        got = check_controller_fmu(controller_fmu, sc)
        if got != kind:
            raise CliError(f"--controller {kind} and --controller-fmu {controller_fmu.name} (a {got} controller)")
        if args.weights is not None:
            raise CliError("--weights and --controller-fmu: the FMU's parameters fusion.weights[i] are its weights")
    weights = None
    if args.weights is not None:
        if kind != "fusion":
            raise CliError(f"--weights sets the fusion weights, but --controller is {kind}")
        weights = fractions(args.weights, sc.n_layers, "--weights", "one fusion weight per layer")
    out = check_out_dir(Path(args.out), "--out")
    outcome.out = out
    return sc, controller_fmu, weights, out


def cmd_export(args: argparse.Namespace, outcome: Outcome) -> int:
    """``waterflood export``: the closed loop with one controller as FMUs, OspSystemStructure.xml and an SSP."""
    sc, controller_fmu, weights, out = _check_export(args, outcome)

    # --- the work ------------------------------------------------------------------------------------
    from ..engines.export import export_system

    kind = args.controller
    system = export_system(sc, kind, out, controller_fmu, weights, native=args.native)
    what = " (native C FMUs, no Python)" if args.native else ""
    print(f"exported {sc.name} with the {kind} controller{what} into {out} (te = {sc.te_s:g} s, {sc.duration_s:g} s):")
    for name in sorted(p.name for p in out.iterdir() if not p.name.startswith(".")):
        print(f"  {name}")
    print(
        f"open {system.osp.name} in OSP tools (libcosim: cosim run {system.osp.name}), or {system.ssp.name} in an "
        "SSP tool; docs/FMI.md says how"
    )
    return 0
