"""What an engine (another FMI master that runs an exported system) provides: the :class:`Engine` protocol.

Each engine module (:mod:`cosim.engines.libcosim`, :mod:`cosim.engines.fmpy_ssp`, :mod:`cosim.engines.ecos`)
holds one object ``ENGINE`` that satisfies it; :data:`cosim.engines.ENGINES` maps each engine's name to an
:class:`EngineEntry`. An engine imports its master's Python package only inside :meth:`Engine.run` (and
:meth:`Engine.version` reads the installed version without importing it), so that the package of every engine
can be imported, and asked whether the engine is available, on a machine that has none of them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np

from ..scenario import Scenario
from .export import ExportedSystem

__all__ = ["Engine", "EngineEntry", "EngineRun"]

EngineRun = tuple[dict[str, np.ndarray], float, list[str]]
"""What :meth:`Engine.run` returns: the recorded columns (:mod:`cosim.engines.record`, each ``n_steps`` long),
the wall time of the stepping, s, and the ``info`` keys of the controller's internal outputs."""


class Engine(Protocol):
    """An FMI master that runs an exported system (:func:`cosim.engines.export.export_system`)."""

    name: str
    """The engine's name on the command line (``--engine NAME``) and in the results' metadata."""
    package: str
    """The Python package it needs (found with :func:`importlib.util.find_spec`, imported only in :meth:`run`)."""
    extra: str
    """The optional extra of this package that installs it (``pip install 'waterflood-cosim[EXTRA]'``)."""

    def version(self) -> str:
        """The master and its version, one line (for the results' metadata)."""
        ...

    def run(
        self, scenario: Scenario, system: ExportedSystem, progress: Callable[[int], None] | None = None
    ) -> EngineRun:
        """Run ``system`` for the scenario's duration; ``progress`` is called with the samples done."""
        ...


class EngineEntry(NamedTuple):
    """One engine of the registry :data:`cosim.engines.ENGINES`."""

    module: str
    """The module that implements it (e.g. ``"cosim.engines.libcosim"``)."""
    engine: Engine
    """Its :class:`Engine` object."""
