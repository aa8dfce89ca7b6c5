"""The ``waterflood`` command line.

Sub-commands::

    waterflood run SCENARIO [--controller pid|mpc|cascade|fusion|all] [--out DIR] [--fmu FILE | --in-process]
                   [--duration S] [--weights W,W,...] [--no-plots] [--no-progress]
                   [--controller-fmu FILE] [--io-delay-samples N] [--engine libcosim|ssp|ecos]
    waterflood export SCENARIO --controller pid|mpc|cascade|fusion --out DIR [--controller-fmu FILE]
                   [--weights W,W,...] [--duration S]
    waterflood weights SCENARIO [--out DIR] [--step Q]
    waterflood steady WELL [--beta B,B,...] [--beta0 X] [--wave-layer J] [--wave-range LO HI] [--out DIR]
    waterflood build-fmu [--layers N] [--well WELL] [--out DIR] [--micro-step S]
                         [--controllers [--scenario SCENARIO] [--weights W,W,...] [--sample-tolerance X]]
    waterflood calibrate SCENARIO [--maxfev N] [--quiet]
    waterflood wavecode SCENARIO [--message TEXT] [--search] [--out DIR] [--controller K] [--fmu FILE | --in-process]
                        [--workers N] [--no-plots] [--no-progress]
    waterflood sweep SWEEP --out DIR [--runs N] [--workers K] [--dask local|tcp://HOST:PORT] [--fmu FILE]
                     [--no-plots] [--no-progress]
    waterflood scenarios
    waterflood well --layers N [--base WELL] --out FILE [--force]
    waterflood --version

Every option is checked before any work (cheap checks first: files, folders, the FMU, the size of the run),
and a user mistake prints one line ``waterflood: error: ...`` naming the option, exit status 2, no
traceback. "User mistakes" are this check's findings and the errors of the project's own classes
(:class:`~cosim.exceptions.CosimError`, :class:`~fmu_plant.exceptions.PlantError`,
:class:`~controllers.exceptions.ControllerError`); anything else is a bug: one ``internal error`` line and
exit status 1. ``--debug`` (anywhere on the line) prints the traceback as well. Ctrl-C gives exit status 130
and says what was written; one run's files are replaced together or not at all (:class:`cosim.fileio.OutputStage`).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
import traceback
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

__all__ = ["CliError", "main"]


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


# ---------------------------------------------------------------------------------------------------
# argument parsing
# ---------------------------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (raised, so :func:`main` prints them) and negative values.

    A value such as ``-0.1,0.5,0.5`` or ``-1e3`` is taken as the option's value, not as an unknown option.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # argparse's own pattern accepts only "-1" and "-1.5" as negative numbers
        self._negative_number_matcher = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)

    def error(self, message: str):
        raise CliError(message)


def _float_list(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _finite(value: float, option: str) -> float:
    if not math.isfinite(value):
        raise CliError(f"{option} must be a finite number, got {value!r}")
    return value


def _fractions(values: Sequence[float], n: int, option: str, what: str) -> list[float]:
    if len(values) != n:
        raise CliError(f"{option} needs {n} values ({what}), got {len(values)}")
    bad = [v for v in values if not (math.isfinite(v) and 0.0 <= v <= 1.0)]
    if bad:
        raise CliError(f"{option} values must be in [0, 1], got {', '.join(f'{v:g}' for v in values)}")
    return [float(v) for v in values]


def _format_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000:
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"


# ---------------------------------------------------------------------------------------------------
# checks of files and folders (before any work)
# ---------------------------------------------------------------------------------------------------
def _check_out_dir(path: Path, option: str) -> Path:
    """``path`` is (or can be created as) a folder this process can write into; nothing is left behind."""
    if path.exists():
        if not path.is_dir():
            raise CliError(f"{option} {path} is an existing file, not a folder")
        probe = path
    else:
        probe = path.parent
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        if not probe.is_dir():
            raise CliError(f"{option} {path} cannot be created: {probe} is a file, not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".waterflood-probe-", dir=probe))
    except OSError as exc:
        where = "" if probe == path else f" (in {probe})"
        raise CliError(f"{option} {path} is not writable{where}: {exc.strerror or exc}") from None
    return path


def _check_out_file(path: Path, option: str, force: bool) -> Path:
    if path.is_dir():
        raise CliError(f"{option} {path} is a folder; give a file name")
    if path.exists() and not force:
        raise CliError(f"{option} {path} exists; add --force to replace it")
    _check_out_dir(path.parent, f"the folder of {option}")
    return path


def _check_fmu(path: Path, n_layers: int, option: str) -> Path:
    """``path`` is a readable FMI 2.0 co-simulation FMU of our plant, for this platform and ``n_layers``."""
    from fmpy import platform, sharedLibraryExtension

    from fmu_plant.build import MODEL_IDENTIFIER

    if not path.exists():
        raise CliError(
            f"{option}: plant FMU {path} not found (build one with: python build_fmu.py, or run with --in-process)"
        )
    if not path.is_file():
        raise CliError(f"{option} {path} is not a file")
    try:
        if not zipfile.is_zipfile(path):
            raise CliError(f"{option} {path} is not an FMU: not a zip archive")
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            if "modelDescription.xml" not in names:
                raise CliError(f"{option} {path} is not an FMU: it has no modelDescription.xml")
            xml = z.read("modelDescription.xml")
    except (OSError, zipfile.BadZipFile) as exc:
        raise CliError(f"{option} {path} cannot be read: {exc}") from None
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise CliError(f"{option} {path}: modelDescription.xml is not valid XML ({exc})") from None
    cs = root.find("CoSimulation")
    if root.tag != "fmiModelDescription" or root.get("fmiVersion") != "2.0" or cs is None:
        raise CliError(f"{option} {path} is not an FMI 2.0 co-simulation FMU")
    ident = cs.get("modelIdentifier")
    var_names = [v.get("name", "") for v in root.iter("ScalarVariable")]
    n_fmu = sum(1 for v in var_names if re.fullmatch(r"q\[\d+\]", v))
    if ident != MODEL_IDENTIFIER or n_fmu < 1 or "beta0" not in var_names:
        raise CliError(
            f"{option} {path} is not the plant FMU: model identifier {ident!r}, expected {MODEL_IDENTIFIER!r} "
            "with outputs q[i] and input beta0"
        )
    binary = f"binaries/{platform}/{ident}{sharedLibraryExtension}"
    if binary not in names:
        have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
        raise CliError(
            f"{option} {path} has no binary for this platform ({binary} missing; it has: {', '.join(have) or 'none'})"
        )
    if n_fmu != n_layers:
        raise CliError(
            f"{option} {path} has {n_fmu} layers but the scenario's well has {n_layers}: build a matching one with "
            f"python build_fmu.py --layers {n_layers}"
        )
    return path


# ---------------------------------------------------------------------------------------------------
# what an interrupt leaves behind (told truthfully)
# ---------------------------------------------------------------------------------------------------
class _Outcome:
    """What the command has written so far, for the message of a Ctrl-C."""

    def __init__(self) -> None:
        self.out: Path | None = None
        self.stage = None
        self.sweep = None  # cosim.sweep.SweepProgress of a sweep

    def interrupted(self) -> str:
        if self.sweep is not None:
            s = self.sweep
            if s.finished:
                return f"interrupted after the sweep was complete in {s.out} (summary written)"
            return (
                f"interrupted: {s.done} of {s.total} runs done ({s.new} in this call), their files are complete in "
                f"{s.out / 'runs'}; no summary was written; run the same command again to continue"
            )
        if self.stage is not None and self.stage.committed:
            return f"interrupted after this run's files were complete in {self.out} (all of them replaced)"
        if self.out is not None and self.out.is_dir() and any(p.name[:1] != "." for p in self.out.iterdir()):
            return f"interrupted; no result file was written (the files in {self.out} are as they were)"
        return "interrupted; no result file was written"


# ---------------------------------------------------------------------------------------------------
# build-fmu
# ---------------------------------------------------------------------------------------------------
def _check_layers(n: int | None, option: str = "--layers") -> int | None:
    if n is not None and not 1 <= n <= 64:
        raise CliError(f"{option} must be an integer in 1..64, got {n}")
    return n


def _cmd_build_fmu(args: argparse.Namespace, outcome: _Outcome) -> int:
    from fmu_plant.build import build_fmu
    from fmu_plant.params import DEFAULT_WELL, load_well

    _check_layers(args.layers)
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
        from .scenario import load_scenario

        sc = load_scenario(args.scenario or "paper_flow_control")
        if n_layers is not None and n_layers != sc.n_layers:
            raise CliError(f"--layers {n_layers} differs from the {sc.n_layers} layers of scenario {sc.name}")
        n_layers = sc.n_layers
        if args.weights is not None:
            weights = _fractions(args.weights, sc.n_layers, "--weights", "one fusion weight per layer")
        st = args.sample_tolerance
        if st is not None and not (math.isfinite(st) and 0.0 <= st <= 0.5):
            raise CliError(f"--sample-tolerance must be in [0, 0.5] (a fraction of te), got {st!r}")
    out = _check_out_dir(Path(args.out), "--out")
    if args.well is not None or sc is None:
        params = load_well(args.well or DEFAULT_WELL)
    else:  # the plant the scenario runs
        params = sc.plant
    outcome.out = out
    path = build_fmu(out, params, n_layers=n_layers, micro_step_s=args.micro_step)
    print(f"wrote {path} (FMI 2.0 co-simulation, {n_layers or params.n_layers} layers)")
    if sc is not None:
        from .controller_fmus import build_scenario_fmus

        paths = build_scenario_fmus(sc, out, weights=weights, sample_tolerance=args.sample_tolerance)
        for kind, p in paths.items():
            print(f"wrote {p} ({kind} controller of scenario {sc.name}: {sc.n_layers} loops, te = {sc.te_s:g} s)")
    return 0


# ---------------------------------------------------------------------------------------------------
# steady
# ---------------------------------------------------------------------------------------------------
def _cmd_steady(args: argparse.Namespace, outcome: _Outcome) -> int:
    import numpy as np

    from fmu_plant import hydraulics as hy
    from fmu_plant.params import load_well

    from .fileio import OutputStage
    from .plots import plot_pressure_flow, plot_wave_amplitude

    params = load_well(args.well)
    n = params.n_layers
    beta = np.asarray(params.beta_init if args.beta is None else _fractions(args.beta, n, "--beta", "one per layer"))
    beta0 = params.beta0_init if args.beta0 is None else args.beta0
    if not (math.isfinite(beta0) and 0.0 <= beta0 <= 1.0):
        raise CliError(f"--beta0 must be in [0, 1], got {beta0:g}")
    layer = min(2, n) if args.wave_layer is None else args.wave_layer  # the paper's Fig. 5 codes with layer 2
    if not 1 <= layer <= n:
        raise CliError(f"--wave-layer must be in 1..{n}, got {layer}")
    lo, hi = _fractions(args.wave_range, 2, "--wave-range", "LO HI")
    if lo == hi:
        raise CliError(f"--wave-range needs two different openings, got {lo:g} {hi:g}")
    out = _check_out_dir(Path(args.out) if args.out else Path("results") / "steady" / params.name, "--out")
    outcome.out = out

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
    print("\n".join(lines), flush=True)
    with OutputStage(out) as stage:
        outcome.stage = stage
        plot_pressure_flow(params, stage.path("fig4_pressure_flow.png"), beta, beta0)
        plot_wave_amplitude(params, stage.path("fig5_wave_amplitude.png"), layer, lo, hi, beta, beta0)
        written = stage.commit()
    print("\n" + "\n".join(f"wrote {p}" for p in written))
    return 0


# ---------------------------------------------------------------------------------------------------
# run
# ---------------------------------------------------------------------------------------------------
def _default_fmu(n_layers: int) -> Path:
    """build/LayeredInjectionWell.fmu in the current folder (checked, or built first if it is missing)."""
    from fmu_plant.build import FMU_NAME, build_fmu

    path = Path("build") / FMU_NAME
    what = f"the default plant FMU {path} (give --fmu FILE or --in-process)"
    if path.exists():
        return _check_fmu(path, n_layers, what)
    _check_out_dir(path.parent, f"the FMU folder {path.parent} (give --fmu FILE or --in-process)")
    print(f"building the plant FMU into {path} (first run)", file=sys.stderr, flush=True)
    return build_fmu(path.parent, n_layers=n_layers)


def _check_duration(value: float, te: float, option: str) -> float:
    if not math.isfinite(value):
        raise CliError(f"{option} must be a finite number of seconds, got {value!r}")
    if not value >= te:
        raise CliError(f"{option} must be at least te_s = {te:g} s, got {value:g}")
    n = value / te
    if abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise CliError(f"{option} must be a whole number of samples of te_s = {te:g} s, got {value:g}")
    return float(value)


def _check_run_size(sc, kinds: list[str], option: str) -> None:
    """Refuse at once a run whose results would not fit the memory bound (see the README)."""
    from .results import MEMORY_LIMIT_BYTES, estimated_run_memory

    n_dist = len({d.parameter for d in sc.disturbances})
    n_samples = sc.duration_s / sc.te_s
    need = estimated_run_memory(n_samples, len(kinds), sc.n_layers, n_dist)
    if need <= MEMORY_LIMIT_BYTES:
        return
    per_sample = estimated_run_memory(1, len(kinds), sc.n_layers, n_dist)
    max_d = math.floor(MEMORY_LIMIT_BYTES / per_sample) * sc.te_s
    raise CliError(
        f"{option} {sc.duration_s:g} s is {n_samples:.4g} samples x {len(kinds)} controller(s): the results would "
        f"need about {_format_bytes(need)} of memory, more than the {_format_bytes(MEMORY_LIMIT_BYTES)} a run may "
        f"use; the longest allowed here is --duration {max_d:g} s"
    )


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


def _cmd_run(args: argparse.Namespace, outcome: _Outcome) -> int:
    from .scenario import load_scenario

    # --- cheap checks first: nothing below is computed before every option is known to be usable ---------
    sc = load_scenario(args.scenario)
    kinds = list(sc.controllers) if args.controller == "all" else [args.controller]
    if args.duration is not None:
        sc = sc.replace(duration_s=_check_duration(args.duration, sc.te_s, "--duration"))
        _check_run_size(sc, kinds, "--duration")
    else:
        _check_run_size(sc, kinds, f"duration_s of {sc.source}:")
    weights = None
    if args.weights is not None:
        if "fusion" not in kinds:
            raise CliError(f"--weights sets the fusion weights, but this run has no fusion controller ({kinds})")
        weights = _fractions(args.weights, sc.n_layers, "--weights", "one fusion weight per layer")
    sc, kinds, other = _check_other_masters(args, sc, kinds)
    out = _check_out_dir(Path(args.out) if args.out else Path(sc.outputs.dir), "--out")
    outcome.out = out
    if args.in_process or other.engine:
        fmu = None
    elif args.fmu:
        fmu = _check_fmu(Path(args.fmu), sc.n_layers, "--fmu")
    else:
        fmu = _default_fmu(sc.n_layers)

    # --- the work ------------------------------------------------------------------------------------
    from controllers.paper import REFERENCE_TABLES

    from .design import fusion_weights
    from .fileio import OutputStage
    from .master import metrics_spec, run_scenario
    from .metrics import step_table, table3
    from .report import format_step_table, format_table3
    from .results import write_results

    lines = [
        f"scenario {sc.name}: {sc.n_layers} layers, te = {sc.te_s:g} s, {sc.duration_s:g} s, "
        + (other.describe() if other.engine else f"plant {'in-process' if fmu is None else fmu}")
    ]
    lines += other.lines(sc)
    if "fusion" in kinds and other.controller_fmu is None:  # the same resolution as the library's run_scenario
        fw = fusion_weights(sc, weights)
        weights = fw
        label = {"given": "from --weights", "optimal": "optimal, Sec. 3.3", "configured": "fixed"}[fw.source]
        digits = ".3f" if fw.analysis else "g"
        lines.append(f"fusion weights ({label}): " + ", ".join(f"{w:{digits}}" for w in fw.weights))
    print("\n".join(lines), flush=True)
    progress = _progress_bars(kinds, sc.n_steps, enabled=not args.no_progress and sys.stderr.isatty())
    results = other.run(sc, kinds, fmu, weights, progress) if other.active else None
    if results is None:
        results = run_scenario(sc, kinds, fmu=fmu, weights=weights, progress=progress)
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
    # every file of the run goes into a stage inside the output folder and is moved into place at the end
    try:
        with OutputStage(out, manifest="results.json") as stage:
            outcome.stage = stage
            steps.to_csv(stage.path("steps.csv"), index=False, float_format="%.6g")
            if sc.outputs.plots and not args.no_plots:
                from .plots import plot_equipment, plot_layer_flows  # matplotlib only when there are plots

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
        raise CliError(f"cannot write the results into {out}: {exc} (the files there are as they were)") from None
    print("\n" + "\n".join(f"wrote {p}" for p in sorted(written, key=lambda p: p.suffix == ".png")))
    return 0


# ---------------------------------------------------------------------------------------------------
# run with a controller FMU, an io delay or another master; export
# ---------------------------------------------------------------------------------------------------
class _OtherMasters:
    """The run options ``--controller-fmu``, ``--io-delay-samples`` and ``--engine``, checked."""

    def __init__(self, controller_fmu: Path | None = None, engine: str | None = None, fmu_kind: str = "") -> None:
        self.controller_fmu = controller_fmu
        self.engine = engine
        self.fmu_kind = fmu_kind

    @property
    def active(self) -> bool:
        return self.controller_fmu is not None or self.engine is not None

    def describe(self) -> str:
        from .engines import ENGINES

        return f"the exported FMU system in {self.engine} ({ENGINES[self.engine][0]})"

    def lines(self, sc) -> list[str]:
        out = []
        if self.controller_fmu is not None:
            out.append(f"controller FMU {self.controller_fmu} ({self.fmu_kind}, its own parameter values)")
        if self.engine is not None:
            out.append("coupling: the engine's fixed-step master (commands reach the plant one sample later)")
        elif sc.io_delay_samples:
            out.append(f"io delay: commands reach the plant {sc.io_delay_samples} sample(s) later")
        return out

    def run(self, sc, kinds, fmu, weights, progress):
        if self.engine is not None:
            from .engines import run_engine

            w = None if weights is None else list(weights.weights)
            return run_engine(sc, self.engine, kinds, progress, self.controller_fmu, w)
        from .master import run_scenario

        return run_scenario(sc, kinds, fmu=fmu, progress=progress, controller_fmu=self.controller_fmu)


def _check_controller_fmu(path: Path, sc, option: str = "--controller-fmu") -> str:
    """``path`` is a controller FMU for the scenario's loops and te; returns its kind."""
    from .exceptions import MasterError
    from .plant import FmuController

    if not path.is_file():
        raise CliError(f"{option} {path}: no such file (build one with: waterflood build-fmu --controllers)")
    try:
        ctrl = FmuController(path)
    except MasterError as exc:
        raise CliError(f"{option} {exc}") from None
    try:
        ctrl.check_against(sc.n_layers, sc.te_s)
    except MasterError as exc:
        raise CliError(f"{option}: {exc}") from None
    finally:
        ctrl.close()
    return ctrl.kind


def _check_engine(engine: str, sc, kinds: list[str]) -> None:
    from .engines import check_exportable, engine_available

    why = engine_available(engine)
    if why:
        raise CliError(f"--engine {engine}: {why}")
    if engine == "ecos":
        try:
            import ecospy  # noqa: F401 - loads the native library
        except OSError as exc:
            raise CliError(
                f"--engine ecos: Ecos' native library cannot be loaded ({exc}); on Debian: apt-get install libtbb12"
            ) from None
    for kind in kinds:
        try:
            check_exportable(sc, kind)
        except Exception as exc:
            raise CliError(f"--engine {engine}: {exc}") from None


def _check_other_masters(args: argparse.Namespace, sc, kinds: list[str]):
    """Check ``--controller-fmu``, ``--io-delay-samples`` and ``--engine`` (before any work)."""
    other = _OtherMasters()
    if args.io_delay_samples is not None:
        if args.io_delay_samples < 0:
            raise CliError(f"--io-delay-samples must be an integer >= 0, got {args.io_delay_samples}")
        if args.engine and args.io_delay_samples != 1:
            raise CliError(
                f"--engine {args.engine} couples the FMUs as every fixed-step FMI master does, a command reaching the "
                f"plant one sample later (io delay 1); --io-delay-samples {args.io_delay_samples} cannot apply"
            )
        sc = sc.replace(io_delay_samples=args.io_delay_samples)
    if args.engine and (args.fmu or args.in_process):
        raise CliError(
            f"--engine {args.engine} runs the exported system with its own plant FMU: drop --fmu/--in-process"
        )
    if args.controller_fmu is not None:
        path = Path(args.controller_fmu)
        kind = _check_controller_fmu(path, sc)
        if args.controller != "all" and args.controller != kind:
            raise CliError(f"--controller {args.controller} and --controller-fmu {path.name} (a {kind} controller)")
        if args.weights is not None:
            raise CliError("--weights and --controller-fmu: the FMU's parameters fusion.weights[i] are its weights")
        kinds = [kind]
        other.controller_fmu, other.fmu_kind = path, kind
    if args.engine:
        _check_engine(args.engine, sc, kinds)
        other.engine = args.engine
    return sc, kinds, other


def _cmd_export(args: argparse.Namespace, outcome: _Outcome) -> int:
    from .scenario import load_scenario

    # --- checks before any work ------------------------------------------------------------------------
    sc = load_scenario(args.scenario)
    if args.duration is not None:
        sc = sc.replace(duration_s=_check_duration(args.duration, sc.te_s, "--duration"))
    kind = args.controller
    from .engines import check_exportable

    try:
        check_exportable(sc, kind)
    except Exception as exc:
        raise CliError(str(exc)) from None
    controller_fmu = None
    if args.controller_fmu is not None:
        controller_fmu = Path(args.controller_fmu)
        got = _check_controller_fmu(controller_fmu, sc)
        if got != kind:
            raise CliError(f"--controller {kind} and --controller-fmu {controller_fmu.name} (a {got} controller)")
        if args.weights is not None:
            raise CliError("--weights and --controller-fmu: the FMU's parameters fusion.weights[i] are its weights")
    weights = None
    if args.weights is not None:
        if kind != "fusion":
            raise CliError(f"--weights sets the fusion weights, but --controller is {kind}")
        weights = _fractions(args.weights, sc.n_layers, "--weights", "one fusion weight per layer")
    out = _check_out_dir(Path(args.out), "--out")
    outcome.out = out

    # --- the work ------------------------------------------------------------------------------------
    from .engines.export import export_system

    system = export_system(sc, kind, out, controller_fmu, weights)
    print(f"exported {sc.name} with the {kind} controller into {out} (te = {sc.te_s:g} s, {sc.duration_s:g} s):")
    for name in sorted(p.name for p in out.iterdir() if not p.name.startswith(".")):
        print(f"  {name}")
    print(
        f"open {system.osp.name} in OSP tools (libcosim: cosim run {system.osp.name} --scenario "
        f"{system.events.name}), or {system.ssp.name} in an SSP tool; docs/FMI.md says how"
    )
    return 0


# ---------------------------------------------------------------------------------------------------
# weights
# ---------------------------------------------------------------------------------------------------
def _cmd_weights(args: argparse.Namespace, outcome: _Outcome) -> int:
    from .scenario import load_scenario

    sc = load_scenario(args.scenario)
    if not (math.isfinite(args.step) and args.step > 0):
        raise CliError(f"--step must be > 0 m3/h, got {args.step:g}")
    out = _check_out_dir(Path(args.out) if args.out else Path(sc.outputs.dir), "--out")
    outcome.out = out

    from controllers.paper import PAPER_WEIGHTS
    from controllers.weights import optimal_weights, weight_ladder

    from .design import controller_config, design_model
    from .fileio import OutputStage
    from .plots import plot_weight_ladder

    model = design_model(sc)
    cfg = controller_config(sc)
    wa = optimal_weights(model, cfg, step=args.step)  # what weights = "optimal" runs with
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
    responses = weight_ladder(model, cfg, wa.weights, levels=11, step=args.step, n_steps=80)
    with OutputStage(out) as stage:
        outcome.stage = stage
        title = f"{sc.name}: fusion weights"
        plot_weight_ladder(responses, wa.weights, stage.path("fig18_weights.png"), args.step, title)
        written = stage.commit()
    print("\n".join(f"wrote {p}" for p in written))
    return 0


# ---------------------------------------------------------------------------------------------------
# calibrate
# ---------------------------------------------------------------------------------------------------
def _cmd_calibrate(args: argparse.Namespace, outcome: _Outcome) -> int:
    from .scenario import load_scenario

    sc = load_scenario(args.scenario)
    if args.maxfev < 1:
        raise CliError(f"--maxfev must be >= 1, got {args.maxfev}")

    from .calibration import calibrate
    from .report import format_calibration

    res = calibrate(sc, log=(lambda s: None) if args.quiet else print, maxfev=args.maxfev)
    print(format_calibration(res))
    return 0


# ---------------------------------------------------------------------------------------------------
# wavecode
# ---------------------------------------------------------------------------------------------------
def _fmt(x, spec: str, none: str = "-") -> str:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return none
    return format(v, spec) if math.isfinite(v) else none


def _format_link_table(df) -> str:
    """The decoded frames, one row per controller and frame (the CLI's table)."""
    head = (
        f"{'controller':<10} {'frame':<26} {'decoded':<26} {'SER':>7} {'frame ok':<16} {'bits/min':>8} "
        f"{'tx time s':>9} {'travel/bit':>10} {'NRMSE':>6} {'overshoot':>9}"
    )
    lines = [head, "-" * len(head)]
    for _, r in df.iterrows():
        ok = "yes" if r["frame_ok"] else f"no: {r['verdict']}"
        over = _fmt(r["overshoot_pct"], ".1f")
        lines.append(
            f"{r['controller']:<10} {r['frame'] + ' (' + r['signal'] + ')':<26} {str(r['decoded'])[:26]:<26} "
            f"{_fmt(r['ser'], '.4f'):>7} {ok:<16} {_fmt(r['bits_per_min'], '.2f'):>8} "
            f"{_fmt(r['transmission_time_s'], '.1f'):>9} {_fmt(r['valve_travel_per_bit'], '.4f'):>10} "
            f"{_fmt(r['nrmse'] if r['link'] == 'uplink' else r['nrmse_signal'], '.3f'):>6} "
            f"{over + ('%' if over != '-' else ''):>9}"
        )
    return "\n".join(lines)


def _format_throughput(summary, frames: int, amplitude_Ts) -> str:
    head = (
        f"{'controller':<10} {'Ts min s':>8} {'bits/min':>8} {'line bits/min':>13} {'SER at Ts min':>13} "
        f"{'travel/bit':>10}" + (f" {'swing min m3/h':>14}" if amplitude_Ts is not None else "")
    )
    lines = [head, "-" * len(head)]
    for _, r in summary.iterrows():
        line = (
            f"{r['controller']:<10} {_fmt(r['Ts_min_s'], 'g', 'none'):>8} {_fmt(r['bits_per_min'], '.2f'):>8} "
            f"{_fmt(r['line_rate_bits_per_min'], '.2f'):>13} {_fmt(r['ser_at_Ts_min'], '.4f'):>13} "
            f"{_fmt(r['valve_travel_per_bit'], '.4f'):>10}"
        )
        if amplitude_Ts is not None:
            line += f" {_fmt(r['swing_min_m3h'], 'g', 'none'):>14}"
        lines.append(line)
    note = (
        f"Ts min: the shortest bit period at which all {frames} frames decoded, and at every longer one; bits/min: "
        "payload bits per minute there (transmission time from the first pulse to the last decided bit)"
    )
    if amplitude_Ts is not None:
        note += f"; swing min: the smallest swing at which all {frames} frames decoded at Ts = {amplitude_Ts:g} s"
    return "\n".join(lines) + "\n" + note


def _search_progress(n: int, enabled: bool):
    """A progress bar of the throughput search's trials on stderr (None when not wanted)."""
    if not enabled:
        return None
    from tqdm import tqdm

    bar = tqdm(total=n, desc="  trials", unit="trial", file=sys.stderr)

    def update(done: int, total: int) -> None:
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return update


def _cmd_wavecode(args: argparse.Namespace, outcome: _Outcome) -> int:
    from .scenario import load_scenario
    from .wavecode.exceptions import WavecodeError
    from .wavecode.link import transmissions, with_message

    # --- cheap checks first --------------------------------------------------------------------------
    sc = load_scenario(args.scenario)
    if args.message is not None:
        try:
            n_bytes = len(args.message.encode("utf-8"))
        except UnicodeEncodeError:
            raise CliError("--message must be text that can be sent as UTF-8") from None
        if not args.message or n_bytes > 64:
            raise CliError(f"--message must be 1 to 64 bytes of text (UTF-8), got {n_bytes}")
        try:
            sc = with_message(sc, args.message)
        except WavecodeError as exc:
            raise CliError(f"--message: {exc}") from None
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
    _check_run_size(sc, kinds, f"duration_s of {sc.source}:")
    out = _check_out_dir(Path(args.out) if args.out else Path(sc.outputs.dir), "--out")
    outcome.out = out
    if args.in_process:
        fmu = None
    elif args.fmu:
        fmu = _check_fmu(Path(args.fmu), sc.n_layers, "--fmu")
    else:
        fmu = _default_fmu(sc.n_layers)

    # --- the work ------------------------------------------------------------------------------------
    from .design import fusion_weights
    from .fileio import OutputStage
    from .master import run_scenario
    from .plots import plot_throughput, plot_wavecode_equipment, plot_wavecode_layers
    from .results import write_results
    from .wavecode.link import decode_run, link_table

    fw = fusion_weights(sc) if "fusion" in kinds else None
    print(
        f"scenario {sc.name}: {len(trs)} frame(s) on the line, decoded by the {sc.decoder.method} method "
        f"({'time slots' if sc.decoder.separation == 'slots' else 'successive cancellation'}); "
        f"{sc.duration_s:g} s, plant {'in-process' if fmu is None else fmu}",
        flush=True,
    )
    for tr in trs:
        c = tr.code
        what = f"{c.n_bits} bits ({len(c.frame.payload)} payload bytes) of {c.Ts_s:g} s, {c.protocol.code}"
        print(f"  {tr.name} to {c.end_s:g} s: {what}, slot {tr.t_start:g}-{tr.t_end:g} s", flush=True)
    results = run_scenario(sc, kinds, fmu=fmu, weights=fw)
    signals = ["Q", "P0"]
    links = {r.controller: decode_run(sc, r.table, r.controller, signals) for r in results}
    table = link_table([lr for ls in links.values() for lr in ls])
    primary = {k: [lr for lr in ls if lr.signal in (sc.decoder.uplink_signal, "P")] for k, ls in links.items()}
    shown = table[table["signal"].isin([sc.decoder.uplink_signal, "P"])]
    print("\n" + _format_link_table(shown), flush=True)
    print(
        "\nSER: symbol errors / bits after the preamble; tx time: first pulse to last decided bit; travel/bit: "
        "sum |delta opening| of the nozzle commands (upload) or the ground valve (download) per bit; NRMSE: "
        "the layer flows (upload) or the downhole pressure (download) against the ideal square wave.",
        flush=True,
    )
    for lr in links[kinds[0]]:
        if lr.signal not in (sc.decoder.uplink_signal, "P"):
            continue
        tr = lr.transmission
        if tr.link == "uplink":
            lims = ", ".join(f"layer {k}: dq {v.dq:.3f} m3/h (dQ {v.dQ:.3f})" for k, v in lr.limits.items())
            print(f"limit amplitude (Fig. 5, whole stroke) at {tr.name}: {lims}; the code swings {tr.net_swing:+.3f}")
        else:
            print(
                f"limit at {tr.name}: the set-points stay reachable down to a ground valve opening of "
                f"{lr.ground_valve_min:.3f}"
            )
    search = None
    if args.search:
        from .wavecode.throughput import amplitude_table, ladder_table, search, summary_table

        tp = sc.throughput
        n = len(kinds) * (len(tp.Ts_s) + len(tp.swings)) * tp.frames
        print(f"\nthroughput search: {n} trials (in-process plant, {args.workers} worker(s))", flush=True)
        progress = _search_progress(n, enabled=not args.no_progress and sys.stderr.isatty())
        found = search(sc, kinds, workers=args.workers, weights=None if fw is None else fw.weights, progress=progress)
        summary, ladder, amp = summary_table(found), ladder_table(found), amplitude_table(found)
        print(_format_throughput(summary, tp.frames, tp.amplitude_Ts_s), flush=True)
        search = (found, summary, ladder, amp)
    try:
        with OutputStage(out, manifest="results.json") as stage:
            outcome.stage = stage
            table.to_csv(stage.path("wavecode.csv"), index=False, float_format="%.6g")
            if sc.outputs.plots and not args.no_plots:
                runs = {r.controller: r.table for r in results}
                plot_wavecode_layers(runs, primary, stage.path("fig15_16_layer_codes.png"), f"{sc.name}: layer codes")
                plot_wavecode_equipment(
                    runs, primary, stage.path("fig17_equipment_codes.png"), f"{sc.name}: equipment, as measured"
                )
            if search is not None:
                found, summary, ladder, amp = search
                summary.to_csv(stage.path("throughput.csv"), index=False, float_format="%.6g")
                ladder.to_csv(stage.path("throughput_ladder.csv"), index=False, float_format="%.6g")
                if len(amp):
                    amp.to_csv(stage.path("throughput_amplitude.csv"), index=False, float_format="%.6g")
                found.trials_frame().to_csv(stage.path("throughput_trials.csv"), index=False, float_format="%.6g")
                if sc.outputs.plots and not args.no_plots:
                    plot_throughput(
                        ladder,
                        stage.path("throughput_ser.png"),
                        amp,
                        sc.throughput.amplitude_Ts_s,
                        f"{sc.name}: throughput search ({sc.throughput.frames} frames per point)",
                    )
            write_results(
                stage,
                sc,
                results,
                None,
                csv=sc.outputs.csv,
                parquet=sc.outputs.parquet,
                extra_meta={"fmu": None if fmu is None else str(fmu), "message": args.message},
            )
            written = stage.commit()
    except OSError as exc:
        if outcome.stage is not None and outcome.stage.committed:
            raise
        raise CliError(f"cannot write the results into {out}: {exc} (the files there are as they were)") from None
    print("\n" + "\n".join(f"wrote {p}" for p in sorted(written, key=lambda p: p.suffix == ".png")))
    return 0


# ---------------------------------------------------------------------------------------------------
# sweep
# ---------------------------------------------------------------------------------------------------
_DASK_ADDRESS = re.compile(r"^(tcp|tls|ws|wss)://[^\s/:]+:\d{1,5}$")


def _sweep_progress(enabled: bool, name: str):
    from tqdm import tqdm

    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if not enabled:
            return
        if bar is None:
            bar = tqdm(total=total, initial=done, desc=name, unit="run", leave=True, file=sys.stderr)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return update


def _cmd_sweep(args: argparse.Namespace, outcome: _Outcome) -> int:
    from .sweep_config import load_sweep

    # --- cheap checks first --------------------------------------------------------------------------
    sw = load_sweep(args.sweep)
    if args.runs is not None and args.runs < 1:
        raise CliError(f"--runs must be an integer >= 1, got {args.runs}")
    runs = sw.runs if args.runs is None else args.runs
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be an integer >= 1, got {args.workers}")
    if args.dask is not None and args.dask != "local":
        if not _DASK_ADDRESS.match(args.dask):
            raise CliError(f"--dask must be 'local' or a scheduler address such as tcp://HOST:8786, got {args.dask!r}")
        if args.workers is not None:
            raise CliError(
                "--workers sets the processes of the local pool or of --dask local; a running scheduler "
                "has its own workers"
            )
    if args.dask is not None:
        import importlib.util

        if importlib.util.find_spec("distributed") is None:
            raise CliError("--dask needs dask.distributed: pip install 'waterflood-cosim[dask]'")
    base = sw.base_scenario
    _check_run_size(base, list(sw.controllers), f"duration_s of {sw.source}:")
    fmu = _check_fmu(Path(args.fmu), base.n_layers, "--fmu") if args.fmu else None
    out = _check_out_dir(Path(args.out), "--out")
    outcome.out = out

    # --- the work ------------------------------------------------------------------------------------
    from .sweep import SweepProgress, run_sweep

    workers = args.workers or (os.cpu_count() or 1)
    where = (
        f"Dask scheduler {args.dask}"
        if args.dask not in (None, "local")
        else f"{'a Dask LocalCluster' if args.dask else 'a local pool'} of {workers} process(es)"
    )
    print(
        f"sweep {sw.name}: {runs} run(s) of {base.name} ({', '.join(sw.controllers)}; "
        f"{', '.join(p.key for p in sw.parameters) or 'nothing'} varied), plant "
        f"{'in-process' if fmu is None else fmu}, on {where}",
        flush=True,
    )
    state = SweepProgress(out=out, total=runs)
    outcome.sweep = state
    progress = _sweep_progress(not args.no_progress and sys.stderr.isatty(), sw.name)
    try:
        run_sweep(
            sw,
            out,
            runs=runs,
            workers=args.workers,
            dask=args.dask,
            fmu=fmu,
            progress=progress,
            state=state,
            plots=not args.no_plots,
        )
    except OSError as exc:
        raise CliError(f"cannot write the sweep's files into {out}: {exc}") from None
    if state.skipped:
        print(f"{state.skipped} run(s) were already done (their files are complete), {state.new} run now")
    sp = state.spread
    if sp is not None and len(sp):
        print("\nmedian [10th, 90th percentile] over the runs (NaN: undefined in that many runs):")
        kinds = list(dict.fromkeys(sp["controller"]))
        print(f"{'':>10} " + " ".join(f"{k:>26}" for k in kinds))
        for m, g in sp.groupby("metric", sort=False):
            cells = []
            for kind in kinds:
                r = g[g["controller"] == kind].iloc[0]
                if r["n_nan"] == state.total:
                    cells.append("undefined")
                    continue
                cell = f"{r['median']:.3g} [{r['p10']:.3g}, {r['p90']:.3g}]"
                cells.append(cell + (f" {int(r['n_nan'])} NaN" if r["n_nan"] else ""))
            print(f"{m:>10} " + " ".join(f"{c:>26}" for c in cells))
    print("\n" + "\n".join(f"wrote {p}" for p in sorted(state.outputs, key=lambda p: p.suffix == ".png")))
    print(f"run files: {out / 'runs'}")
    return 0


# ---------------------------------------------------------------------------------------------------
# scenarios, well
# ---------------------------------------------------------------------------------------------------
def _cmd_scenarios(args: argparse.Namespace, outcome: _Outcome) -> int:
    import tomllib

    from .scenario import shipped_scenarios

    shipped = shipped_scenarios()
    width = max((len(n) for n in shipped), default=4)
    print(f"{'name':<{width}}  description")
    for name, path in shipped.items():
        try:
            desc = str(tomllib.loads(path.read_text(encoding="utf-8")).get("description", ""))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            desc = f"(unreadable: {exc})"
        print(f"{name:<{width}}  {desc}")
    print("\nrun one with: waterflood run NAME (a path to a scenario file works too)")
    return 0


def _cmd_well(args: argparse.Namespace, outcome: _Outcome) -> int:
    from fmu_plant.params import load_well, well_for_layers, well_to_toml

    from .fileio import atomic_write

    _check_layers(args.layers)
    out = _check_out_file(Path(args.out), "--out", args.force)
    base = load_well(args.base)
    well = well_for_layers(args.layers, base)
    text = well_to_toml(well)
    atomic_write(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    print(f"wrote {out}: {well.name}, {well.n_layers} layers ({well.description})")
    return 0


# ---------------------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    from fmu_plant._version import __version__
    from fmu_plant.params import DEFAULT_WELL

    debug = argparse.ArgumentParser(add_help=False)
    debug.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="print the traceback of an error"
    )
    p = _Parser(prog="waterflood", description="Layered water injection co-simulation toolkit", parents=[debug])
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", parents=[debug], help="run a scenario with one or all controllers: Table 3, files, plots")
    r.add_argument("scenario", help="a shipped scenario's name (waterflood scenarios) or a scenario TOML file")
    r.add_argument("--controller", default="all", choices=["pid", "mpc", "cascade", "fusion", "all"])
    r.add_argument("--out", default=None, help="output folder (default: the scenario's outputs.dir)")
    plant = r.add_mutually_exclusive_group()
    plant.add_argument(
        "--fmu", default=None, help="plant FMU (default: build/LayeredInjectionWell.fmu, built if missing)"
    )
    plant.add_argument("--in-process", action="store_true", help="call the plant model in-process instead of the FMU")
    r.add_argument("--duration", type=float, default=None, help="override the scenario duration, s (whole samples)")
    r.add_argument("--weights", type=_float_list, default=None, help="fusion weights, comma-separated (0..1)")
    r.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_other_master_options(r)
    r.set_defaults(func=_cmd_run)
    _add_export_parser(sub, debug)

    w = sub.add_parser("weights", parents=[debug], help="optimal fusion weights (Sec. 3.3) and the Fig. 18 plot")
    w.add_argument("scenario", help="a shipped scenario's name or a scenario TOML file")
    w.add_argument("--out", default=None, help="folder for the Fig. 18 plot (default: the scenario's outputs.dir)")
    w.add_argument("--step", type=float, default=0.1, help="set-point step of the analysis, m3/h (default 0.1)")
    w.set_defaults(func=_cmd_weights)

    s = sub.add_parser("steady", parents=[debug], help="operating point, limits (Eq. 2-8) and Fig. 4/5 plots of a well")
    s.add_argument("well", help=f"a shipped well's name (e.g. {DEFAULT_WELL}) or a well TOML file")
    s.add_argument("--beta", type=_float_list, default=None, help="nozzle openings, comma-separated (0..1)")
    s.add_argument("--beta0", type=float, default=None, help="ground valve opening (0..1)")
    s.add_argument(
        "--wave-layer", type=int, default=None, help="layer whose nozzle makes the wave code (default 2, as Fig. 5)"
    )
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

    b = sub.add_parser(
        "build-fmu",
        parents=[debug],
        help="build the plant FMU, and with --controllers the four controller FMUs (FMI 2.0 co-simulation)",
    )
    b.add_argument("--layers", type=int, default=None, help="number of layers N, 1..64 (default: the well's)")
    b.add_argument(
        "--well",
        default=None,
        help=f"well name or TOML file of the plant FMU (default {DEFAULT_WELL}; with --controllers the scenario's)",
    )
    b.add_argument("--out", default="build", help="output folder (default: build)")
    b.add_argument("--micro-step", type=float, default=0.1, help="default internal step, s (default 0.1)")
    b.add_argument(
        "--controllers",
        action="store_true",
        help="also write PIDController.fmu, MPCController.fmu, CascadeController.fmu, FusionController.fmu",
    )
    b.add_argument(
        "--scenario",
        default=None,
        help="with --controllers: scenario (name or file) whose settings the controllers get (default "
        "paper_flow_control)",
    )
    b.add_argument("--weights", type=_float_list, default=None, help="fusion weights, comma-separated (0..1)")
    b.add_argument(
        "--sample-tolerance",
        type=float,
        default=None,
        help="start value of the controllers' sample_tolerance, fraction of te in [0, 0.5] (default: 0.5 if "
        "the scenario jitters its sampling, else 0)",
    )
    b.set_defaults(func=_cmd_build_fmu)

    c = sub.add_parser(
        "calibrate",
        parents=[debug],
        help="fit the actuator and the disturbance to the PID row of the paper's Table 3",
    )
    c.add_argument("scenario", help="the paper's flow-control scenario (name or file)")
    c.add_argument("--maxfev", type=int, default=200, help="Nelder-Mead evaluations at most (default 200)")
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=_cmd_calibrate)

    wc = sub.add_parser(
        "wavecode",
        parents=[debug],
        help="send a scenario's wave codes, decode them from the sensors, quality figures and throughput search",
    )
    wc.add_argument("scenario", help="a shipped scenario's name or a scenario TOML file with wave codes")
    wc.add_argument("--message", default=None, help="text (1-64 bytes, UTF-8) to send in the first frame instead")
    wc.add_argument("--search", action="store_true", help="run the throughput search of the [throughput] table")
    wc.add_argument("--out", default=None, help="output folder (default: the scenario's outputs.dir)")
    wc.add_argument("--controller", default="all", choices=["pid", "mpc", "cascade", "fusion", "all"])
    wplant = wc.add_mutually_exclusive_group()
    wplant.add_argument(
        "--fmu", default=None, help="plant FMU of the runs (default: build/LayeredInjectionWell.fmu, built if missing)"
    )
    wplant.add_argument("--in-process", action="store_true", help="call the plant model in-process instead of the FMU")
    wc.add_argument(
        "--workers", type=int, default=2, help="processes of the throughput search (in-process plant; default 2)"
    )
    wc.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    wc.add_argument("--no-progress", action="store_true", help="no progress bar of the search")
    wc.set_defaults(func=_cmd_wavecode)

    sw = sub.add_parser(
        "sweep",
        parents=[debug],
        help="many runs of a scenario over distributions or grids of its values, on a local pool or Dask",
    )
    sw.add_argument(
        "sweep", help="a shipped sweep's name (mismatch_robustness, sampling_robustness) or a sweep TOML file"
    )
    sw.add_argument("--out", required=True, help="output folder (run files, summary; a rerun continues it)")
    sw.add_argument("--runs", type=int, default=None, help="number of runs (default: the sweep file's runs)")
    sw.add_argument(
        "--workers", type=int, default=None, help="processes of the local pool or LocalCluster (default: all cores)"
    )
    sw.add_argument(
        "--dask", default=None, metavar="ADDRESS", help="run on Dask: 'local' (a LocalCluster) or tcp://HOST:PORT"
    )
    sw.add_argument("--fmu", default=None, help="run the plant FMU (default: the in-process plant)")
    sw.add_argument("--no-plots", action="store_true", help="do not write the box plots")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.set_defaults(func=_cmd_sweep)

    sc = sub.add_parser("scenarios", parents=[debug], help="list the shipped scenarios")
    sc.set_defaults(func=_cmd_scenarios)

    wl = sub.add_parser("well", parents=[debug], help="write an N-layer well file built from a well's layers")
    wl.add_argument("--layers", type=int, required=True, help="number of layers N, 1..64")
    wl.add_argument("--base", default=DEFAULT_WELL, help=f"well whose layers are repeated (default {DEFAULT_WELL})")
    wl.add_argument("--out", required=True, help="the well TOML file to write")
    wl.add_argument("--force", action="store_true", help="replace --out if it exists")
    wl.set_defaults(func=_cmd_well)
    return p


def _add_other_master_options(r: argparse.ArgumentParser) -> None:
    """``run``'s options for a controller FMU, the io delay and another master."""
    r.add_argument(
        "--controller-fmu",
        default=None,
        metavar="FILE",
        help="close the loop with this controller FMU instead of the in-process controller (its kind, loops, te)",
    )
    r.add_argument(
        "--io-delay-samples",
        type=int,
        default=None,
        metavar="N",
        help="samples before a command reaches the plant: 0 our master's coupling, 1 a fixed-step FMI master's "
        "(default: the scenario's io_delay_samples)",
    )
    r.add_argument(
        "--engine",
        choices=["libcosim", "ssp", "ecos"],
        default=None,
        help="run the exported FMU system in another master: libcosim (OSP), ssp (fmpy's SSP master), ecos",
    )


def _add_export_parser(sub, debug: argparse.ArgumentParser) -> None:
    e = sub.add_parser(
        "export",
        parents=[debug],
        help="write the closed loop as FMUs, OspSystemStructure.xml and an SSP archive for other FMI masters",
    )
    e.add_argument("scenario", help="a shipped scenario's name or a scenario TOML file (without [anomalies])")
    e.add_argument("--controller", required=True, choices=["pid", "mpc", "cascade", "fusion"])
    e.add_argument("--out", required=True, help="the folder to write (its earlier export is replaced)")
    e.add_argument("--controller-fmu", default=None, metavar="FILE", help="use this controller FMU (default: built)")
    e.add_argument("--weights", type=_float_list, default=None, help="fusion weights of the built controller FMU")
    e.add_argument("--duration", type=float, default=None, help="override the scenario duration, s (whole samples)")
    e.set_defaults(func=_cmd_export)


def _user_errors() -> tuple[type[BaseException], ...]:
    from controllers.exceptions import ControllerError
    from fmu_plant.exceptions import PlantError

    from .exceptions import CosimError

    return (CliError, CosimError, ControllerError, PlantError)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``waterflood`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    outcome = _Outcome()
    try:
        args = _parser().parse_args(argv)
        func: Callable[[argparse.Namespace, _Outcome], int] = args.func
        return func(args, outcome)
    except SystemExit as exc:  # --help, --version
        return exc.code if isinstance(exc.code, int) else 0
    except KeyboardInterrupt:
        print(f"waterflood: {outcome.interrupted()}", file=sys.stderr)
        return 130
    except _user_errors() as exc:
        if debug:
            traceback.print_exc()
        print(f"waterflood: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:
        if debug:
            traceback.print_exc()
        print(
            f"waterflood: internal error (a bug, please report it): {type(exc).__name__}: {_one_line(exc)}; "
            "rerun with --debug for the traceback",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
