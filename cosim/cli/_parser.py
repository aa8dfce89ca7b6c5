"""The argparse tree of the ``waterflood`` command line: the parser class, the shared option types and one
function per command group that adds its sub-commands (each sub-command's ``func`` is its command function)."""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, NoReturn, overload

from ._design import cmd_build_fmu, cmd_calibrate, cmd_steady, cmd_weights, cmd_well
from ._errors import CliError
from ._info import cmd_scenarios
from ._run import cmd_export, cmd_run
from ._sweep import cmd_sweep
from ._wavecode import cmd_wavecode

__all__ = ["Parser", "build_parser", "float_list"]


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (raised, so :func:`cosim.cli.main` prints them) and negative values.

    A value such as ``-0.1,0.5,0.5`` or ``-1e3`` is taken as the option's value, not as an unknown option.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # argparse's own pattern accepts only "-1" and "-1.5" as negative numbers
        self._negative_number_matcher = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)

    def error(self, message: str) -> NoReturn:
        raise CliError(message)


if TYPE_CHECKING:
    from typing import TypeAlias

    _Sub: TypeAlias = argparse._SubParsersAction[Parser]  # what add_subparsers returns (argparse names it privately)


def float_list(text: str) -> list[float]:
    """The type of an option of comma-separated numbers."""
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


class _Names(Sequence[str]):
    """The choices of an option, read from their registry when argparse first needs them (to check a given
    value, to write the help), so that starting the command line imports neither the controllers nor the
    engines."""

    def __init__(self, load: Callable[[], Iterable[str]]) -> None:
        self._load = load
        self._names: tuple[str, ...] | None = None

    def _get(self) -> tuple[str, ...]:
        if self._names is None:
            self._names = tuple(self._load())
        return self._names

    @overload
    def __getitem__(self, index: int) -> str: ...

    @overload
    def __getitem__(self, index: slice) -> Sequence[str]: ...

    def __getitem__(self, index: int | slice) -> str | Sequence[str]:
        return self._get()[index]

    def __len__(self) -> int:
        return len(self._get())

    def __iter__(self) -> Iterator[str]:
        return iter(self._get())

    def __contains__(self, value: object) -> bool:
        return value in self._get()


def _controller_kinds() -> tuple[str, ...]:
    from controllers.registry import CONTROLLER_KINDS

    return CONTROLLER_KINDS


def _controller_kinds_or_all() -> tuple[str, ...]:
    return (*_controller_kinds(), "all")


def _engine_names() -> list[str]:
    from ..engines import ENGINES

    return list(ENGINES)


def _add_choice(parser: argparse.ArgumentParser, option: str, names: Callable[[], Iterable[str]], **kw: Any) -> None:
    """``parser.add_argument(option, choices=names(), **kw)``, the choices read when argparse first needs them.

    (They are set on the action after it is added: ``add_argument`` itself lists the choices, for its check of
    the metavar.)
    """
    action = parser.add_argument(option, **kw)
    action.choices = _Names(names)


def build_parser() -> Parser:
    """The ``waterflood`` parser with every sub-command."""
    from fmu_plant._version import __version__

    debug = Parser(add_help=False)
    debug.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="print the traceback of an error"
    )
    p = Parser(prog="waterflood", description="Layered water injection co-simulation toolkit", parents=[debug])
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_run_parsers(sub, debug)
    _add_design_parsers(sub, debug)
    _add_wavecode_parser(sub, debug)
    _add_sweep_parser(sub, debug)
    _add_info_parsers(sub, debug)
    _add_well_parser(sub, debug)  # last in the list of sub-commands
    return p


# ---------------------------------------------------------------------------------------------------
# run, export
# ---------------------------------------------------------------------------------------------------
def _add_run_parsers(sub: _Sub, debug: Parser) -> None:
    """``run`` and ``export``."""
    r = sub.add_parser("run", parents=[debug], help="run a scenario with one or all controllers: Table 3, files, plots")
    r.add_argument("scenario", help="a shipped scenario's name (waterflood scenarios) or a scenario TOML file")
    _add_choice(r, "--controller", _controller_kinds_or_all, default="all")
    r.add_argument("--out", default=None, help="output folder (default: the scenario's outputs.dir)")
    plant = r.add_mutually_exclusive_group()
    plant.add_argument(
        "--fmu", default=None, help="plant FMU (default: build/LayeredInjectionWell.fmu, built if missing)"
    )
    plant.add_argument("--in-process", action="store_true", help="call the plant model in-process instead of the FMU")
    r.add_argument("--duration", type=float, default=None, help="override the scenario duration, s (whole samples)")
    r.add_argument("--weights", type=float_list, default=None, help="fusion weights, comma-separated (0..1)")
    r.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_other_master_options(r)
    r.set_defaults(func=cmd_run)
    _add_export_parser(sub, debug)


def _add_other_master_options(r: Parser) -> None:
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
    _add_choice(
        r,
        "--engine",
        _engine_names,
        default=None,
        help="run the exported FMU system in another master: libcosim (OSP), ssp (fmpy's SSP master), ecos",
    )
    r.add_argument(
        "--native",
        action="store_true",
        help="with --engine: the exported system of Python-free FMUs (native plant, controller, set-point source)",
    )


def _add_export_parser(sub: _Sub, debug: Parser) -> None:
    e = sub.add_parser(
        "export",
        parents=[debug],
        help="write the closed loop as FMUs, OspSystemStructure.xml and an SSP archive for other FMI masters",
    )
    e.add_argument("scenario", help="a shipped scenario's name or a scenario TOML file")
    _add_choice(e, "--controller", _controller_kinds, required=True)
    e.add_argument("--out", required=True, help="the folder to write (its earlier export is replaced)")
    e.add_argument("--controller-fmu", default=None, metavar="FILE", help="use this controller FMU (default: built)")
    e.add_argument("--weights", type=float_list, default=None, help="fusion weights of the built controller FMU")
    e.add_argument("--duration", type=float, default=None, help="override the scenario duration, s (whole samples)")
    e.add_argument(
        "--native",
        action="store_true",
        help="Python-free FMUs: the native plant, controller and set-point source (C, FMI 2.0, built for linux64)",
    )
    e.set_defaults(func=cmd_export)


# ---------------------------------------------------------------------------------------------------
# weights, steady, build-fmu, calibrate, well
# ---------------------------------------------------------------------------------------------------
def _add_design_parsers(sub: _Sub, debug: Parser) -> None:
    """``weights``, ``steady``, ``build-fmu`` and ``calibrate``."""
    from fmu_plant.params import DEFAULT_WELL

    w = sub.add_parser("weights", parents=[debug], help="optimal fusion weights (Sec. 3.3) and the Fig. 18 plot")
    w.add_argument("scenario", help="a shipped scenario's name or a scenario TOML file")
    w.add_argument("--out", default=None, help="folder for the Fig. 18 plot (default: the scenario's outputs.dir)")
    w.add_argument("--step", type=float, default=0.1, help="set-point step of the analysis, m3/h (default 0.1)")
    w.add_argument(
        "--tolerance",
        type=float,
        default=None,
        help="overshoot counted as none, fraction of the step (default: the scenario's "
        "controllers.fusion.overshoot_tolerance, 0.001)",
    )
    w.add_argument(
        "--tolerances",
        type=float_list,
        default=None,
        help="tolerances of the w*(tolerance) curve, comma-separated fractions (default 0,0.001,0.005,0.01,0.02,0.05)",
    )
    w.add_argument(
        "--no-closed-form",
        action="store_true",
        help="leave out the closed form of Eq. 35-38a (and its plot): the exact evaluation only",
    )
    w.set_defaults(func=cmd_weights)

    s = sub.add_parser("steady", parents=[debug], help="operating point, limits (Eq. 2-8) and Fig. 4/5 plots of a well")
    s.add_argument("well", help=f"a shipped well's name (e.g. {DEFAULT_WELL}) or a well TOML file")
    s.add_argument("--beta", type=float_list, default=None, help="nozzle openings, comma-separated (0..1)")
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
    s.set_defaults(func=cmd_steady)

    _add_build_fmu_parser(sub, debug, DEFAULT_WELL)

    c = sub.add_parser(
        "calibrate",
        parents=[debug],
        help="fit the actuator and the disturbance to the PID row of the paper's Table 3",
    )
    c.add_argument("scenario", help="the paper's flow-control scenario (name or file)")
    c.add_argument("--maxfev", type=int, default=200, help="Nelder-Mead evaluations at most (default 200)")
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=cmd_calibrate)


def _add_build_fmu_parser(sub: _Sub, debug: Parser, default_well: str) -> None:
    b = sub.add_parser(
        "build-fmu",
        parents=[debug],
        help="build the plant FMU, and with --controllers the four controller FMUs (FMI 2.0 co-simulation)",
    )
    b.add_argument("--layers", type=int, default=None, help="number of layers N, 1..64 (default: the well's)")
    b.add_argument(
        "--well",
        default=None,
        help=f"well name or TOML file of the plant FMU (default {default_well}; with --controllers the scenario's)",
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
    b.add_argument("--weights", type=float_list, default=None, help="fusion weights, comma-separated (0..1)")
    b.add_argument(
        "--sample-tolerance",
        type=float,
        default=None,
        help="start value of the controllers' sample_tolerance, fraction of te in [0, 0.5] (default: 0.5 if "
        "the scenario jitters its sampling, else 0)",
    )
    b.add_argument(
        "--native",
        action="store_true",
        help="write the Python-free plant FMUs (C, LayeredInjectionWell-native-fmi2.fmu / -fmi3.fmu) instead of the "
        "pythonfmu plant; with --controllers also the Python-free controller FMUs (PIDController-native-fmi2.fmu, "
        "-fmi3.fmu, -fmi3-clocked.fmu; the same for MPCController, CascadeController, FusionController)",
    )
    b.add_argument(
        "--fmi", choices=("2", "3", "both"), default=None, help="with --native: FMI version(s) (default both)"
    )
    b.add_argument(
        "--platforms",
        default=None,
        help="with --native: comma-separated among linux64, win64, darwin64 (default linux64; win64 and darwin64 are "
        "cross-compiled with the ziglang package)",
    )
    b.set_defaults(func=cmd_build_fmu)


def _add_well_parser(sub: _Sub, debug: Parser) -> None:
    from fmu_plant.params import DEFAULT_WELL

    wl = sub.add_parser("well", parents=[debug], help="write an N-layer well file built from a well's layers")
    wl.add_argument("--layers", type=int, required=True, help="number of layers N, 1..64")
    wl.add_argument("--base", default=DEFAULT_WELL, help=f"well whose layers are repeated (default {DEFAULT_WELL})")
    wl.add_argument("--out", required=True, help="the well TOML file to write")
    wl.add_argument("--force", action="store_true", help="replace --out if it exists")
    wl.set_defaults(func=cmd_well)


# ---------------------------------------------------------------------------------------------------
# wavecode, sweep, scenarios
# ---------------------------------------------------------------------------------------------------
def _add_wavecode_parser(sub: _Sub, debug: Parser) -> None:
    wc = sub.add_parser(
        "wavecode",
        parents=[debug],
        help="send a scenario's wave codes, decode them from the sensors, quality figures and throughput search",
    )
    wc.add_argument("scenario", help="a shipped scenario's name or a scenario TOML file with wave codes")
    wc.add_argument(
        "--message",
        default=None,
        help="text (1-64 bytes, UTF-8) to send instead of the first upload frame (3 bytes a frame, in order)",
    )
    wc.add_argument(
        "--direction",
        choices=["up", "down"],
        default=None,
        help="where --message rides: up (the distributor's codes, read at the wellhead; default) or down "
        "(the ground valve, read downhole)",
    )
    wc.add_argument("--search", action="store_true", help="run the throughput search of the [throughput] table")
    wc.add_argument("--out", default=None, help="output folder (default: the scenario's outputs.dir)")
    _add_choice(wc, "--controller", _controller_kinds_or_all, default="all")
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
    wc.set_defaults(func=cmd_wavecode)


def _add_sweep_parser(sub: _Sub, debug: Parser) -> None:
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
    sw.set_defaults(func=cmd_sweep)


def _add_info_parsers(sub: _Sub, debug: Parser) -> None:
    """``scenarios``."""
    sc = sub.add_parser("scenarios", parents=[debug], help="list the shipped scenarios")
    sc.set_defaults(func=cmd_scenarios)
