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
(the exchange has been done); the controller's outputs are read after the step. With a sampling channel the
system steps twice per te (:attr:`~cosim.engines.system.SystemSpec.comm_step_s`): the channel's outputs and the
controller's inputs of sample k are read after the first half-step, the controller's outputs after the second
(with jitter, at the points of :func:`cosim.engines.record.observation_steps`).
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
from .record import channel_signals, effective_parameter, observation_steps, recorded_signals
from .ssp_writer import PARAMETER_SET
from .system import CHANNEL, CONTROLLER, PLANT, SETPOINTS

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
    n, n_steps, m = spec.n_layers, scenario.n_steps, spec.steps_per_sample
    internal, disturbed, plant_outputs = recorded_signals(spec, scenario)
    # (column, identifier, is an input, group of observation_steps); Ecos' getters between steps give an output
    # at that point and an input as it will be during the next step, so an output observed at o is read after
    # o steps, an input after o - 1
    wanted = [(f"r[{i + 1}]", f"{SETPOINTS}::r[{i + 1}]", False, "setpoints") for i in range(n)]
    wanted += [(name, f"{PLANT}::{name}", False, "plant_out") for name in plant_outputs]
    wanted += [(f"u[{i + 1}]", f"{PLANT}::beta[{i + 1}]", True, "plant_in") for i in range(n)]
    wanted += [("beta0", f"{PLANT}::beta0", True, "plant_in")] if scenario.ground_valve_changes else []
    wanted += [(f"y_meas[{i + 1}]", f"{CONTROLLER}::y[{i + 1}]", True, "controller") for i in range(n)]
    wanted += [(col, f"{CHANNEL}::{name}", False, "channel") for col, name in channel_signals(spec)]
    wanted += [(f"par.{p}", f"{PLANT}::{p}", False, "plant_in") for p in disturbed]
    wanted += [(f"d_{p}", f"{PLANT}::d_{p}", True, "plant_in") for p in disturbed]  # the offsets during the step
    wanted += [(f"u_cmd[{i + 1}]", f"{CONTROLLER}::u[{i + 1}]", False, "controller") for i in range(n)]
    wanted += [(f"ctrl.{key}", f"{CONTROLLER}::{name}", False, "controller") for name, key in internal]
    steps = observation_steps(spec, scenario)
    reads: dict[int, list[tuple[str, str, int]]] = {}  # steps done -> (column, identifier, sample)
    for col, ident, is_input, group in wanted:
        for k, o in enumerate(steps[group]):
            reads.setdefault(int(o) - int(is_input), []).append((col, ident, k))
    try:
        sim = EcosSimulation(step_size=spec.comm_step_s, ssp_path=str(system.ssp))
    except Exception as exc:  # ecospy raises plain exceptions
        raise _fail(f"loading {system.ssp.name}", exc) from None
    try:
        if not sim.init(0.0, PARAMETER_SET):
            raise _fail("initialisation")
        data: dict[str, np.ndarray] = {col: np.empty(n_steps) for col, _, _, _ in wanted}
        t_wall = time.perf_counter()
        for j in range(n_steps * m + 1):  # j steps done: read what is due, then the step from j h
            try:
                for col, ident, sample in reads.get(j, ()):
                    data[col][sample] = sim.get_real(ident)
                if j == n_steps * m:
                    break
                if j % (100 * m) == 0:
                    interrupt_point()
                t_new = sim.step(1)
            except Exception as exc:  # ecospy raises plain exceptions
                raise _fail(f"the step from t = {j * spec.comm_step_s:g} s", exc) from None
            if not math.isclose(t_new, (j + 1) * spec.comm_step_s, rel_tol=1e-9, abs_tol=1e-9):
                raise _fail(f"the step from t = {j * spec.comm_step_s:g} s (it reached t = {t_new!r})")
            if progress is not None and (j + 1) % m == 0:
                progress((j + 1) // m)
        wall = time.perf_counter() - t_wall
        sim.terminate()
    finally:
        sim.free()
    for p in disturbed:
        data[f"par.{p}"] = effective_parameter(data[f"par.{p}"], data.pop(f"d_{p}"))
    data["time"] = steps["plant_out"] * spec.comm_step_s  # k te; with jitter the point nearest t'_k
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
