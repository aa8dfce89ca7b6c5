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

The package's modules (private; this one holds :func:`main` and its net of user errors):

* ``_parser`` - the argparse tree, one function per command group; ``_options`` - the checks before any work;
  ``_progress`` - the progress bars; ``_outcome`` - what a Ctrl-C leaves behind; ``_errors`` - :class:`CliError`.
* the commands: ``_run`` (run, export) with ``_masters`` (run's ``--controller-fmu``, ``--io-delay-samples``,
  ``--engine``), ``_design`` (weights, steady, calibrate, build-fmu, well), ``_wavecode``, ``_sweep``, ``_info``
  (scenarios).
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Callable, Sequence

from ._errors import CliError
from ._outcome import Outcome
from ._parser import build_parser
from ._progress import run_progress as _progress_bars

__all__ = ["CliError", "main"]

# ``_progress_bars`` makes the progress callback of ``run``; main hands the run command this name of the
# package when it starts, so that a caller may replace it here (``cosim.cli._progress_bars = ...``), e.g. to
# act at a given sample of the run.


def _user_errors() -> tuple[type[BaseException], ...]:
    from controllers.exceptions import ControllerError
    from fmu_plant.exceptions import PlantError

    from ..exceptions import CosimError

    return (CliError, CosimError, ControllerError, PlantError)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``waterflood`` console script; returns the exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default: ``sys.argv[1:]``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    outcome = Outcome()
    try:
        args = build_parser().parse_args(argv)
        args.progress_bars = _progress_bars
        func: Callable[[argparse.Namespace, Outcome], int] = args.func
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
