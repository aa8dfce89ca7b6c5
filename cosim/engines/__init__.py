"""Other FMI masters: the closed loop exported as an FMU system and run in a master that is not ours.

:func:`cosim.engines.export.export_system` writes the plant FMU, a controller FMU, a set-point FMU,
``OspSystemStructure.xml`` and an SSP archive into a folder (the disturbances travel as signals of the set-point
FMU into the plant's offset inputs, so every master runs the system as it is); :func:`run_engine` runs
that system in

* ``libcosim`` (Open Simulation Platform, ``libcosimpy``; from ``OspSystemStructure.xml``),
* ``ssp`` (fmpy's own SSP master, ``fmpy.ssp.simulation.simulate_ssp``; from the ``.ssp``),
* ``ecos`` (Ecos, ``ecospy``; from the ``.ssp``),

and returns our results table (:mod:`cosim.engines.record`) as a :class:`cosim.master.RunResult`, so metrics,
plots and result files are those of our master. Only the modules of this package import ``libcosimpy``,
``ecospy`` and ``fmpy.ssp``; each engine is an optional extra of the package (``pip install
waterflood-cosim[libcosim]``, ``[ssp]``, ``[ecos]``).

The engines
-----------
An engine is an object that satisfies :class:`~cosim.engines.engine.Engine`: its ``name``, the Python
``package`` it needs and the pip ``extra`` that installs it, ``version()`` and ``run(scenario, system,
progress) -> (data, wall_s, internal)``. :data:`ENGINES` maps each name to an
:class:`~cosim.engines.engine.EngineEntry` ``(module, engine)``. To add an engine:

1. Write a module ``cosim/engines/<name>.py`` whose run function reads the exported system
   (:class:`~cosim.engines.export.ExportedSystem`: ``OspSystemStructure.xml``, the ``.ssp``),
   records what :func:`cosim.engines.record.recorded_signals` names, one value per sample (the columns
   :func:`cosim.engines.record.recorded_names` lists, without the anomaly columns), and returns them with the
   wall time and the controller's ``info`` keys. Import the engine's package inside that function only.
2. Give the module one object ``ENGINE: Engine`` (a small class with ``name``, ``package``, ``extra``,
   ``version`` and ``run``, as in :mod:`cosim.engines.libcosim`).
3. Add the module to :data:`_ENGINE_MODULES` below and the package as an optional extra in ``pyproject.toml``
   (the command line's ``--engine`` choices are the names of :data:`ENGINES`); check the engine's coupling
   against our master's (``tests/test_engines.py``).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from importlib.util import find_spec
from pathlib import Path

from ..exceptions import CosimError
from ..interrupts import deferred_interrupts
from ..master import RunResult
from ..plant import FmuController
from ..scenario import Scenario
from ..unpack import plain_tempdir
from . import ecos, fmpy_ssp, libcosim
from .engine import Engine, EngineEntry, EngineRun
from .export import ExportedSystem, check_exportable, export_system
from .record import engine_table
from .system import CONTROLLER

__all__ = [
    "ENGINES",
    "Engine",
    "EngineEntry",
    "EngineRun",
    "check_exportable",
    "engine_available",
    "export_system",
    "run_engine",
    "run_exported",
]

#: the engine modules, each with its ``ENGINE`` (importing them imports none of the engines' packages)
_ENGINE_MODULES = (libcosim, fmpy_ssp, ecos)

#: engine name -> (module, engine): ``ENGINES[name].module`` (also ``[0]``) names the module that implements it
ENGINES: dict[str, EngineEntry] = {m.ENGINE.name: EngineEntry(m.__name__, m.ENGINE) for m in _ENGINE_MODULES}


def engine_available(engine: str) -> str | None:
    """None if ``engine`` can run here, else why not (one line).

    Parameters
    ----------
    engine : str
        A name of :data:`ENGINES` ("libcosim", "ssp", "ecos").
    """
    if engine not in ENGINES:
        return f"unknown engine {engine!r}; expected one of {sorted(ENGINES)}"
    package, extra = ENGINES[engine].engine.package, ENGINES[engine].engine.extra
    if find_spec(package) is None:
        return f"the {engine} engine needs the Python package {package}: pip install 'waterflood-cosim[{extra}]'"
    return None


@deferred_interrupts()  # a Ctrl-C is acted on between two steps of the engine, never inside an FMU call
def run_exported(
    scenario: Scenario, engine: str, system: ExportedSystem, progress: Callable[[int], None] | None = None
) -> RunResult:
    """Run an exported system in ``engine``; the results table and metadata as our master's.

    Parameters
    ----------
    scenario : Scenario
        The scenario the system was exported from (its disturbances, duration, columns).
    engine : str
        A name of :data:`ENGINES` ("libcosim", "ssp", "ecos").
    system : ExportedSystem
        :func:`cosim.engines.export.export_system`.
    progress : callable, optional
        Called with the samples done.

    Returns
    -------
    RunResult
        As :func:`cosim.master.run_scenario`'s, with ``io_delay_samples`` 1 and the engine in ``meta``.
    """
    why = engine_available(engine)
    if why:
        raise CosimError(why)
    runner = ENGINES[engine].engine
    with plain_tempdir():  # the engine unpacks the FMUs under a path pythonfmu's FMUs can use (cosim.unpack)
        data, wall, internal = runner.run(scenario, system, progress)
    table = engine_table(scenario, data, internal)
    ctrl = FmuController(system.fmu(CONTROLLER))
    try:
        ctrl_meta, weights = ctrl.meta, ctrl.weights
    finally:
        ctrl.close()
    meta = {
        "engine": {"name": engine, "version": runner.version(), "system": system.spec.name},
        "controller_fmu": ctrl_meta,
    }
    return RunResult(system.spec.kind, table, wall, weights=weights, meta=meta, io_delay_samples=1)


@deferred_interrupts()
def run_engine(
    scenario: Scenario,
    engine: str,
    kinds: list[str],
    progress: Callable[[str, int], None] | None = None,
    controller_fmu: str | Path | None = None,
    weights=None,
    native: bool = False,
) -> list[RunResult]:
    """Export the closed loop of each controller kind (into a temporary folder) and run it in ``engine``.

    Parameters
    ----------
    scenario : Scenario
        Without sampling anomalies (:func:`cosim.engines.export.check_exportable`).
    engine : str
        A name of :data:`ENGINES` ("libcosim", "ssp", "ecos").
    kinds : list of str
        Controller kinds, one exported system and run each.
    progress : callable, optional
        Called with (kind, samples done).
    controller_fmu : path, optional
        Uses that controller FMU instead of building one (one kind only).
    weights : sequence of float, optional
        The fusion weights of a built fusion FMU (default: the scenario's).
    native : bool
        Export the Python-free FMUs (:func:`cosim.engines.export.export_system`).
    """
    why = engine_available(engine)
    if why:
        raise CosimError(why)
    if controller_fmu is not None and len(kinds) != 1:
        raise CosimError(f"a controller FMU is one controller; got kinds {kinds}")
    for kind in kinds:
        check_exportable(scenario, kind)
    results = []
    for kind in kinds:
        # the exported system too lies under a plain path (the engines' system files refer to it by URI)
        with plain_tempdir(), tempfile.TemporaryDirectory(prefix=f"wf_{engine}_{kind}_") as tmp:
            w = weights if kind == "fusion" else None
            system = export_system(scenario, kind, Path(tmp) / "system", controller_fmu, w, native)
            cb = (lambda k, kind=kind: progress(kind, k)) if progress else None
            results.append(run_exported(scenario, engine, system, cb))
    return results
