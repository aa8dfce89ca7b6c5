"""The exported system in Ecos (``ecospy``), from the SSP archive.

``EcosSimulation(step_size=te, ssp_path=...)`` loads the exported ``.ssp`` (components, connectors,
connections); ``init(0, "scenario")`` applies the archive's parameter set ``scenario`` (every start value of the
system) in initialisation. The disturbances are connections of the set-point source to the plant's offset
inputs, so nothing is set between steps (earlier versions set the parameters with ``set_real`` before each
step: Ecos' scenario actions were not reliable in ecospy 0.7.2, its binding cannot load a scenario file and
actions given with ``add_scenario(real_actions=...)`` were now and then applied too early on a loaded machine).

Ecos' fixed-step algorithm, like libcosim's, steps every FMU from t_k with the values exchanged at t_k; its
initialisation passes outputs to connected inputs (iterated once per instance). So it is our master with
``io_delay_samples = 1`` exactly.

Between two steps, Ecos' getters return each output at t_k and each input as it will be during the next step
(the exchange has been done); the controller's outputs are read after the step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from ..exceptions import CosimError
from ..interrupts import interrupt_point
from ..scenario import Scenario
from .engine import Engine, EngineRun
from .export import ExportedSystem
from .record import effective_parameter, recorded_signals
from .ssp_writer import PARAMETER_SET
from .system import CONTROLLER, PLANT, SETPOINTS

__all__ = ["ENGINE", "NAME", "run_ecos", "version"]

NAME = "ecos"


def version() -> str:
    """The engine's package and its version ("ecospy X.Y.Z"), for the results' metadata."""
    from importlib.metadata import version as v

    return f"ecospy {v('ecospy')}"


def _fail(what: str, exc: BaseException | None = None) -> CosimError:
    from ecospy import EcosLib

    detail = EcosLib.get_last_error() or (str(exc) if exc else "")
    return CosimError(f"Ecos: {what} failed{': ' + detail if detail else ''}")


def run_ecos(scenario: Scenario, system: ExportedSystem, progress: Callable[[int], None] | None = None) -> EngineRun:
    """Run ``system`` in Ecos for the scenario's duration; return the recorded columns
    (:mod:`cosim.engines.record`), the wall time of the stepping, s, and the ``info`` keys of the controller's
    internal outputs.

    Parameters
    ----------
    scenario : Scenario
        The scenario the system was exported from (its duration, disturbances and columns).
    system : ExportedSystem
        :func:`cosim.engines.export.export_system`.
    progress : callable, optional
        Called with the samples done.
    """
    try:
        from ecospy import EcosLib, EcosSimulation
    except OSError as exc:  # the native library needs libtbb.so.12 (Debian: apt-get install libtbb12)
        raise CosimError(f"Ecos cannot be loaded: {exc} (on Debian: apt-get install libtbb12)") from None

    EcosLib.set_log_level("warn")
    spec = system.spec
    n, n_steps, te = spec.n_layers, scenario.n_steps, spec.te_s
    internal, disturbed, plant_outputs = recorded_signals(spec, scenario)
    before = [(f"r[{i + 1}]", f"{SETPOINTS}::r[{i + 1}]") for i in range(n)]
    before += [(name, f"{PLANT}::{name}") for name in plant_outputs]
    before += [(f"u[{i + 1}]", f"{PLANT}::beta[{i + 1}]") for i in range(n)]
    before += [(f"y_meas[{i + 1}]", f"{CONTROLLER}::y[{i + 1}]") for i in range(n)]
    before += [("beta0", f"{PLANT}::beta0")] if scenario.ground_valve_changes else []
    before += [(f"d_{p}", f"{PLANT}::d_{p}") for p in disturbed]  # the offsets during the step from t_k
    after = [(f"par.{p}", f"{PLANT}::{p}") for p in disturbed]
    after += [(f"u_cmd[{i + 1}]", f"{CONTROLLER}::u[{i + 1}]") for i in range(n)]
    after += [(f"ctrl.{key}", f"{CONTROLLER}::{name}") for name, key in internal]
    try:
        sim = EcosSimulation(step_size=te, ssp_path=str(system.ssp))
    except Exception as exc:  # ecospy raises plain exceptions
        raise _fail(f"loading {system.ssp.name}", exc) from None
    try:
        if not sim.init(0.0, PARAMETER_SET):
            raise _fail("initialisation")
        data: dict[str, np.ndarray] = {col: np.empty(n_steps) for col, _ in before + after}
        t_wall = time.perf_counter()
        for k in range(n_steps):
            if k % 100 == 0:
                interrupt_point()
            try:
                for col, ident in before:
                    data[col][k] = sim.get_real(ident)
                t_new = sim.step(1)
                for col, ident in after:
                    data[col][k] = sim.get_real(ident)
            except Exception as exc:  # ecospy raises plain exceptions
                raise _fail(f"the step from t = {k * te:g} s", exc) from None
            if not math.isclose(t_new, (k + 1) * te, rel_tol=1e-9, abs_tol=1e-9):
                raise _fail(f"the step from t = {k * te:g} s (it reached t = {t_new!r})")
            if progress is not None:
                progress(k + 1)
        wall = time.perf_counter() - t_wall
        sim.terminate()
    finally:
        sim.free()
    for p in disturbed:
        data[f"par.{p}"] = effective_parameter(data[f"par.{p}"], data.pop(f"d_{p}"))
    data["time"] = np.arange(n_steps) * te
    return data, wall, [key for _, key in internal]


class _Ecos:
    """Ecos through ecospy as an :class:`~cosim.engines.engine.Engine`."""

    name = NAME
    package = "ecospy"
    extra = "ecos"

    def version(self) -> str:
        return version()

    def run(
        self, scenario: Scenario, system: ExportedSystem, progress: Callable[[int], None] | None = None
    ) -> EngineRun:
        return run_ecos(scenario, system, progress)


ENGINE: Engine = _Ecos()
"""This module's engine (registered in :data:`cosim.engines.ENGINES`)."""
