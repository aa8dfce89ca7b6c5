"""``run`` with a controller FMU, an io delay or another master: the options ``--controller-fmu``,
``--io-delay-samples`` and ``--engine``, checked before any work, and the run they choose."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from ._errors import CliError

if TYPE_CHECKING:
    from ..design import FusionWeights
    from ..master import RunResult
    from ..scenario import Scenario

__all__ = ["OtherMasters", "check_controller_fmu", "check_other_masters"]


class OtherMasters:
    """The run options ``--controller-fmu``, ``--io-delay-samples`` and ``--engine``, checked."""

    def __init__(self, controller_fmu: Path | None = None, engine: str | None = None, fmu_kind: str = "") -> None:
        self.controller_fmu = controller_fmu
        self.engine = engine
        self.fmu_kind = fmu_kind
        self.native = False

    @property
    def active(self) -> bool:
        """True if the run is not our master's with the in-process controllers."""
        return self.controller_fmu is not None or self.engine is not None

    def describe(self, fmu: Path | None) -> str:
        """What runs the plant: the engine's exported system, else the plant ``fmu`` (None: in-process)."""
        if self.engine is None:
            return f"plant {'in-process' if fmu is None else fmu}"
        from ..engines import ENGINES

        what = "the exported native (C) FMU system" if self.native else "the exported FMU system"
        return f"{what} in {self.engine} ({ENGINES[self.engine].module})"

    def lines(self, sc: Scenario) -> list[str]:
        """The lines of the run's header about the controller FMU and the coupling."""
        out = []
        if self.controller_fmu is not None:
            out.append(f"controller FMU {self.controller_fmu} ({self.fmu_kind}, its own parameter values)")
        if self.engine is not None:
            out.append("coupling: the engine's fixed-step master (commands reach the plant one sample later)")
        elif sc.io_delay_samples:
            out.append(f"io delay: commands reach the plant {sc.io_delay_samples} sample(s) later")
        return out

    def run(
        self,
        sc: Scenario,
        kinds: list[str],
        fmu: Path | None,
        weights: FusionWeights | None,
        progress: Callable[[str, int], None],
    ) -> list[RunResult]:
        """Run the scenario in the engine, or in our master with the controller FMU."""
        if self.engine is not None:
            from ..engines import run_engine

            w = None if weights is None else list(weights.weights)
            return run_engine(sc, self.engine, kinds, progress, self.controller_fmu, w, self.native)
        from ..master import run_scenario

        return run_scenario(sc, kinds, fmu=fmu, progress=progress, controller_fmu=self.controller_fmu)


def check_controller_fmu(path: Path, sc: Scenario, option: str = "--controller-fmu") -> str:
    """``path`` is a controller FMU for the scenario's loops and te; returns its kind."""
    from ..exceptions import MasterError
    from ..plant import FmuController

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


def _check_engine(engine: str, sc: Scenario, kinds: list[str]) -> None:
    from ..engines import check_exportable, engine_available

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


def check_other_masters(
    args: argparse.Namespace, sc: Scenario, kinds: list[str]
) -> tuple[Scenario, list[str], OtherMasters]:
    """Check ``--controller-fmu``, ``--io-delay-samples`` and ``--engine`` (before any work).

    Returns the scenario with the io delay applied, the kinds that run (the controller FMU's alone) and the
    checked options.
    """
    other = OtherMasters()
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
        kind = check_controller_fmu(path, sc)
        if args.controller != "all" and args.controller != kind:
            raise CliError(f"--controller {args.controller} and --controller-fmu {path.name} (a {kind} controller)")
        if args.weights is not None:
            raise CliError("--weights and --controller-fmu: the FMU's parameters fusion.weights[i] are its weights")
        kinds = [kind]
        other.controller_fmu, other.fmu_kind = path, kind
    if getattr(args, "native", False) and not args.engine:
        raise CliError("--native chooses the FMUs of the system --engine runs: add --engine libcosim, ssp or ecos")
    if args.engine:
        _check_engine(args.engine, sc, kinds)
        other.engine = args.engine
        other.native = bool(getattr(args, "native", False))
    return sc, kinds, other
