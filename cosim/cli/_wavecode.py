"""The command ``wavecode``: send a scenario's wave codes, decode them from the sensors, print their quality
figures and, with ``--search``, the throughput search."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ._errors import CliError
from ._options import check_fmu, check_out_dir, check_run_size, default_fmu
from ._outcome import Outcome
from ._progress import search_progress

if TYPE_CHECKING:
    import pandas as pd

    from ..design import FusionWeights
    from ..fileio import OutputStage
    from ..master import RunResult
    from ..scenario import Scenario
    from ..wavecode.config import ThroughputSpec
    from ..wavecode.link import LinkResult, MessagePlan, MessageReading, Transmission
    from ..wavecode.throughput import ThroughputResult

__all__ = ["cmd_wavecode"]


@dataclass
class _Plan:
    """The options of ``wavecode``, checked."""

    sc: Scenario
    trs: tuple[Transmission, ...]
    kinds: list[str]
    out: Path
    fmu: Path | None
    message: MessagePlan | None


@dataclass
class _Search:
    """The throughput search's result and its tables."""

    spec: ThroughputSpec
    found: ThroughputResult
    summary: pd.DataFrame
    ladder: pd.DataFrame
    amp: pd.DataFrame


def _with_message(sc: Scenario, message: str, direction: str) -> MessagePlan:
    """The scenario with ``--message`` in the frames of its first upload meant to be decoded (or download)."""
    from ..wavecode.exceptions import WavecodeError
    from ..wavecode.link import send_message

    try:
        n_bytes = len(message.encode("utf-8"))
    except UnicodeEncodeError:
        raise CliError("--message must be text that can be sent as UTF-8") from None
    if not message or n_bytes > 64:
        raise CliError(f"--message must be 1 to 64 bytes of text (UTF-8), got {n_bytes}")
    try:
        return send_message(sc, message, direction)
    except WavecodeError as exc:
        raise CliError(f"--message: {exc}") from None


def _check_wavecode(args: argparse.Namespace, outcome: Outcome) -> _Plan:
    """Every option of ``wavecode``, cheap checks first."""
    from ..scenario import load_scenario
    from ..wavecode.link import transmissions

    sc = load_scenario(args.scenario)
    message = None
    if args.direction is not None and args.message is None:
        raise CliError(f"--direction {args.direction} needs --message TEXT (it says where the message rides)")
    if args.message is not None:
        message = _with_message(sc, args.message, args.direction or "up")
        sc = message.scenario
    trs = transmissions(sc)
    if not trs:
        raise CliError(
            f"{sc.source} has no wave code: give a [[wavecode]] table, a wavecode set-point change or a "
            "[ground_valve] code"
        )
    if args.search and sc.throughput is None:
        raise CliError(f"--search needs a [throughput] table in {sc.source}")
    if args.workers < 1:
        raise CliError(f"--workers must be an integer >= 1, got {args.workers}")
    kinds = list(sc.controllers) if args.controller == "all" else [args.controller]
    check_run_size(sc, kinds, f"duration_s of {sc.source}:")
    out = check_out_dir(Path(args.out) if args.out else Path(sc.outputs.dir), "--out")
    outcome.out = out
    if args.in_process:
        fmu = None
    elif args.fmu:
        fmu = check_fmu(Path(args.fmu), sc.n_layers, "--fmu")
    else:
        fmu = default_fmu(sc.n_layers)
    return _Plan(sc, trs, kinds, out, fmu, message)


def _print_plan(plan: _Plan) -> None:
    sc = plan.sc
    print(
        f"scenario {sc.name}: {len(plan.trs)} frame(s) on the line, decoded by the {sc.decoder.method} method "
        f"({'time slots' if sc.decoder.separation == 'slots' else 'successive cancellation'}); "
        f"{sc.duration_s:g} s, plant {'in-process' if plan.fmu is None else plan.fmu}",
        flush=True,
    )
    starts = set(plan.message.starts) if plan.message is not None else set()
    for tr in plan.trs:
        c = tr.code
        what = f"{c.n_bits} bits ({len(c.frame.payload)} payload bytes) of {c.Ts_s:g} s, {c.protocol.code}"
        why = " (the message)" if c.t_s in starts and plan.message and tr.link == plan.message.link else ""
        if tr.demonstration:
            why = " (demonstration: sent against each other to hold the whole-well flow, not read)"
        print(f"  {tr.name} to {c.end_s:g} s: {what}, slot {tr.t_start:g}-{tr.t_end:g} s{why}", flush=True)


def _print_limits(sc: Scenario, links: list[LinkResult]) -> None:
    """The limit amplitude (upload) or the ground valve limit (download) at each frame of one run."""
    for lr in links:
        tr = lr.transmission
        if lr.signal != (sc.decoder.uplink_signal if tr.link == "uplink" else "P"):
            continue
        if tr.link == "uplink":
            lims = ", ".join(
                f"layer {k}: dq {v.dq:.3f} m3/h (dQ {v.dQ:.3f})" for k, v in lr.limits.items() if v is not None
            )
            print(f"limit amplitude (Fig. 5, whole stroke) at {tr.name}: {lims}; the code swings {tr.net_swing:+.3f}")
        else:
            print(
                f"limit at {tr.name}: the set-points stay reachable down to a ground valve opening of "
                f"{lr.ground_valve_min:.3f}"
            )


def _decode(
    sc: Scenario, results: list[RunResult], kinds: list[str], message: MessagePlan | None = None
) -> tuple[pd.DataFrame, dict[str, list[LinkResult]]]:
    """Decode every run's frames and print them; returns the link table and each run's frames on its primary
    signal (the uplink signal, or P for a download)."""
    from ..wavecode.link import decode_run, link_table
    from ..wavecode.report import format_frames

    # the downhole gauge too, when the run recorded it: a demonstration frame is tried there as well
    signals = ["Q", "P0", "P"] if results and "dh.P" in results[0].table else ["Q", "P0"]
    links = {r.controller: decode_run(sc, r.table, r.controller, signals) for r in results}
    every = [lr for ls in links.values() for lr in ls]
    table = link_table(every)
    if message is not None:  # a message's frames show their text, not an address and a value
        starts = {round(t, 6) for t in message.starts}
        for k, lr in enumerate(every):
            if lr.transmission.link == message.link and round(lr.transmission.code.t_s, 6) in starts:
                p = lr.result.payload
                table.loc[k, "decoded"] = repr(p.rstrip(b"\0").decode("utf-8", "replace")) if p else "-"

    def is_primary(lr: LinkResult) -> bool:
        return lr.signal == (sc.decoder.uplink_signal if lr.transmission.link == "uplink" else "P")

    primary = {k: [lr for lr in ls if is_primary(lr)] for k, ls in links.items()}
    shown = table[[is_primary(lr) or lr.transmission.demonstration for lr in every]]
    print("\n" + format_frames(shown), flush=True)
    print(
        "\nSER: symbol errors / bits after the preamble; tx time: first pulse to last decided bit; travel/bit: "
        "sum |delta opening| of the nozzle commands (upload) or the ground valve (download) per bit; NRMSE: "
        "the layer flows (upload) or the downhole pressure (download) against the ideal square wave; Q spread: "
        "the true whole-well flow's 5-95 % spread over the frame, m3/h (what a demonstration frame shows: codes "
        "sent against each other hold the whole-well flow, so the wellhead cannot read them by construction, and "
        "the wellhead pressure and the downhole gauge, which follow Q, cannot either).",
        flush=True,
    )
    _print_limits(sc, links[kinds[0]])
    return table, primary


def _print_message(message: MessagePlan, primary: dict[str, list[LinkResult]]) -> list[MessageReading]:
    """The message as each controller's run delivered it, printed."""
    from ..wavecode.link import read_message
    from ..wavecode.report import format_message

    readings = [read_message(message, links, kind) for kind, links in primary.items()]
    print("\n" + format_message(readings, message.direction), flush=True)
    return readings


def _search(
    sc: Scenario, spec: ThroughputSpec, kinds: list[str], args: argparse.Namespace, fw: FusionWeights | None
) -> _Search:
    """The throughput search of the scenario's [throughput] table ``spec``, printed."""
    from ..wavecode.report import format_ladder, format_search
    from ..wavecode.throughput import (
        WORST_CASE,
        amplitude_table,
        configurations,
        ladder_table,
        plan_tasks,
        search,
        summary_table,
    )

    n = len(plan_tasks(sc, kinds, None)[0])
    names = ", ".join(c.name for c in configurations(sc))
    print(f"\nthroughput search of {names}: {n} trials (in-process plant, {args.workers} worker(s))", flush=True)
    progress = search_progress(n, enabled=not args.no_progress and sys.stderr.isatty())
    found = search(sc, kinds, workers=args.workers, weights=None if fw is None else fw.weights, progress=progress)
    summary, ladder, amp = summary_table(found), ladder_table(found), amplitude_table(found)
    n_worst = len(WORST_CASE) if spec.worst_case else 0
    print("\n" + format_ladder(ladder), flush=True)
    print("\n" + format_search(summary, spec.frames, n_worst, spec.amplitude_Ts_s), flush=True)
    return _Search(spec, found, summary, ladder, amp)


def _stage_search(stage: OutputStage, sc: Scenario, s: _Search, plots: bool) -> None:
    """The throughput search's tables (and its plot) into ``stage``."""
    from ..plots import plot_throughput
    from ..wavecode.plots import plot_waterfall

    s.summary.to_csv(stage.path("throughput.csv"), index=False, float_format="%.6g")
    s.ladder.to_csv(stage.path("throughput_ladder.csv"), index=False, float_format="%.6g")
    if len(s.amp):
        s.amp.to_csv(stage.path("throughput_amplitude.csv"), index=False, float_format="%.6g")
    s.found.trials_frame().to_csv(stage.path("throughput_trials.csv"), index=False, float_format="%.6g")
    if plots:
        own = s.found.configurations[0].name if s.found.configurations else None
        plot_throughput(
            s.ladder[s.ladder["config"] == own] if own is not None else s.ladder,  # the table's own sender
            stage.path("throughput_ser.png"),
            s.amp,
            s.spec.amplitude_Ts_s,
            f"{sc.name}: throughput search ({s.spec.frames} frames per point)",
        )
        for j, cfg in enumerate(s.found.configurations):
            plot_waterfall(
                {sc.name: s.ladder},
                stage.path(f"throughput_waterfall_{j + 1}.png"),
                cfg.name,
                f"{sc.name}: {cfg.name}, bit and frame error rates",
            )


def _write(
    plan: _Plan,
    outcome: Outcome,
    args: argparse.Namespace,
    results: list[RunResult],
    tables: tuple[pd.DataFrame, dict[str, list[LinkResult]], _Search | None],
) -> list[Path]:
    """Every file of the command into one stage of the output folder, moved into place together."""
    from ..fileio import OutputStage
    from ..plots import plot_wavecode_equipment, plot_wavecode_layers
    from ..results import write_results

    sc, fmu = plan.sc, plan.fmu
    table, primary, search = tables
    plots = sc.outputs.plots and not args.no_plots
    with OutputStage(plan.out, manifest="results.json") as stage:
        outcome.stage = stage
        table.to_csv(stage.path("wavecode.csv"), index=False, float_format="%.6g")
        if plots:
            runs = {r.controller: r.table for r in results}
            plot_wavecode_layers(runs, primary, stage.path("fig15_16_layer_codes.png"), f"{sc.name}: layer codes")
            plot_wavecode_equipment(
                runs, primary, stage.path("fig17_equipment_codes.png"), f"{sc.name}: equipment, as measured"
            )
        if search is not None:
            _stage_search(stage, sc, search, plots)
        write_results(
            stage,
            sc,
            results,
            None,
            csv=sc.outputs.csv,
            parquet=sc.outputs.parquet,
            extra_meta={
                "fmu": None if fmu is None else str(fmu),
                "message": args.message,
                "direction": None if plan.message is None else plan.message.direction,
            },
        )
        return stage.commit()


def cmd_wavecode(args: argparse.Namespace, outcome: Outcome) -> int:
    """``waterflood wavecode``: a scenario's wave codes sent, decoded from the sensors, their quality figures."""
    plan = _check_wavecode(args, outcome)

    # --- the work ------------------------------------------------------------------------------------
    from ..design import fusion_weights
    from ..master import run_scenario

    sc, kinds = plan.sc, plan.kinds
    fw = fusion_weights(sc) if "fusion" in kinds else None
    _print_plan(plan)
    results = run_scenario(sc, kinds, fmu=plan.fmu, weights=fw)
    table, primary = _decode(sc, results, kinds, plan.message)
    if plan.message is not None:
        _print_message(plan.message, primary)
    search = None
    if args.search and sc.throughput is not None:  # (checked: --search has its table)
        search = _search(sc, sc.throughput, kinds, args, fw)
    try:
        written = _write(plan, outcome, args, results, (table, primary, search))
    except OSError as exc:
        if outcome.stage is not None and outcome.stage.committed:
            raise
        raise CliError(f"cannot write the results into {plan.out}: {exc} (the files there are as they were)") from None
    print("\n" + "\n".join(f"wrote {p}" for p in sorted(written, key=lambda p: p.suffix == ".png")))
    return 0
