"""Other FMI masters: the closed loop exported as an FMU system and run in a master that is not ours.

:func:`cosim.engines.export.export_system` writes the plant FMU, a controller FMU, a set-point FMU,
``OspSystemStructure.xml``, the disturbance events and an SSP archive into a folder; :func:`run_engine` runs
that system in

* ``libcosim`` (Open Simulation Platform, ``libcosimpy``; from ``OspSystemStructure.xml``),
* ``ssp`` (fmpy's own SSP master, ``fmpy.ssp.simulation.simulate_ssp``; from the ``.ssp``),
* ``ecos`` (Ecos, ``ecospy``; from the ``.ssp``),

and returns our results table (:mod:`cosim.engines.record`) as a :class:`cosim.master.RunResult`, so metrics,
plots and result files are those of our master. Only the modules of this package import ``libcosimpy``,
``ecospy`` and ``fmpy.ssp``; each engine is an optional extra of the package (``pip install
waterflood-cosim[libcosim]``, ``[ssp]``, ``[ecos]``).
"""

from __future__ import annotations

import importlib
import tempfile
from collections.abc import Callable
from importlib.util import find_spec
from pathlib import Path

from ..exceptions import CosimError
from ..interrupts import deferred_interrupts
from ..master import RunResult
from ..plant import FmuController
from ..scenario import Scenario
from .export import ExportedSystem, check_exportable, export_system
from .record import engine_table
from .system import CONTROLLER

__all__ = ["ENGINES", "check_exportable", "engine_available", "export_system", "run_engine", "run_exported"]

#: engine name -> (module, run function, the Python package it needs, the extra that installs it)
ENGINES = {
    "libcosim": ("cosim.engines.libcosim", "run_libcosim", "libcosimpy", "libcosim"),
    "ssp": ("cosim.engines.fmpy_ssp", "run_fmpy_ssp", "fmpy", "ssp"),
    "ecos": ("cosim.engines.ecos", "run_ecos", "ecospy", "ecos"),
}


def engine_available(engine: str) -> str | None:
    """None if ``engine`` can run here, else why not (one line)."""
    if engine not in ENGINES:
        return f"unknown engine {engine!r}; expected one of {sorted(ENGINES)}"
    package, extra = ENGINES[engine][2], ENGINES[engine][3]
    if find_spec(package) is None:
        return f"the {engine} engine needs the Python package {package}: pip install 'waterflood-cosim[{extra}]'"
    return None


@deferred_interrupts()  # a Ctrl-C is acted on between two steps of the engine, never inside an FMU call
def run_exported(
    scenario: Scenario, engine: str, system: ExportedSystem, progress: Callable[[int], None] | None = None
) -> RunResult:
    """Run an exported system in ``engine``; the results table and metadata as our master's."""
    why = engine_available(engine)
    if why:
        raise CosimError(why)
    module_name, func, _, _ = ENGINES[engine]
    module = importlib.import_module(module_name)
    data, wall, internal = getattr(module, func)(scenario, system, progress)
    table = engine_table(scenario, data, internal)
    ctrl = FmuController(system.fmu(CONTROLLER))
    try:
        ctrl_meta, weights = ctrl.meta, ctrl.weights
    finally:
        ctrl.close()
    meta = {
        "engine": {"name": engine, "version": module.version(), "system": system.spec.name},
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
) -> list[RunResult]:
    """Export the closed loop of each controller kind (into a temporary folder) and run it in ``engine``.

    ``controller_fmu`` (one kind only) uses that controller FMU instead of building one; ``weights`` are the
    fusion weights of a built fusion FMU (default: the scenario's).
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
        with tempfile.TemporaryDirectory(prefix=f"wf_{engine}_{kind}_") as tmp:
            w = weights if kind == "fusion" else None
            system = export_system(scenario, kind, Path(tmp) / "system", controller_fmu, w)
            cb = (lambda k, kind=kind: progress(kind, k)) if progress else None
            results.append(run_exported(scenario, engine, system, cb))
    return results
