"""The exported system in fmpy's own SSP master (``fmpy.ssp.simulation.simulate_ssp``), from the SSP archive.

fmpy's master reads ``SystemStructure.ssd`` (schema-validated), instantiates every component, applies a
parameter set before initialisation and then, at every step from t, for each component sets its inputs from
the connectors, calls ``fmi2DoStep(t, te)`` and reads its outputs, and only after all components have stepped
passes outputs to inputs. What it does not do, and what that means here:

* It does not apply the SSD's own parameter bindings: this engine hands them over as its ``parameter_set``
  (``<component>.<variable>`` = value), the values the other engines take from the same archive.
* It has no events and no manipulator, and needs none: the disturbances are connections of the set-point
  source to the plant's offset inputs. This engine wraps fmpy's per-component step function during the run to
  record the values only (read before and after fmpy's step, which it calls unchanged); it sets nothing.
* It initialises every connector to 0.0 and passes values only after a step, so in its first step every
  connected input is 0: the controller computes its first command from y = 0 and r = 0, and the plant's
  openings are 0 whatever the controller's initial output. libcosim and Ecos pass the initial outputs to the
  inputs during initialisation. This start-up difference decays with the closed loop (see ``docs/FMI.md`` for
  how fast); after it the flows agree with the other engines and our master with ``io_delay_samples = 1``.
* Its time is accumulated (``time += step_size``); with te = 1 s (and te/2 with a sampling channel) that is
  exact.
* With a sampling channel the system steps m times per te (its communication step; m = 2 without jitter): the
  plant's values are read at its step from t_k, the channel's outputs after that step, the controller's inputs
  and outputs at and after its step from t_k + te/2, in which it runs sample k (the points of
  :func:`cosim.engines.record.observation_steps`).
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
from .system import CHANNEL, CONTROLLER, PLANT, SETPOINTS

__all__ = ["ENGINE", "NAME", "run_fmpy_ssp", "version"]

NAME = "ssp"


def version() -> str:
    """The engine's package and its version ("fmpy X.Y.Z"), for the results' metadata."""
    from importlib.metadata import version as v

    return f"fmpy {v('fmpy')} (fmpy.ssp.simulation.simulate_ssp)"


class _Parameter:
    """A parameter as fmpy's ``set_parameters`` reads it: ``name`` (``<component>.<variable>``), ``value``."""

    def __init__(self, name: str, value: str) -> None:
        self.name = name
        self.value = value


class _ParameterSet:
    def __init__(self, parameters: list[_Parameter]) -> None:
        self.parameters = parameters


def _bindings(ssd) -> _ParameterSet:
    """The inline parameter bindings of every component of the SSD, as one fmpy parameter set."""
    params = []
    for element in ssd.system.elements:
        for binding in getattr(element, "parameterBindings", []):
            for pset in binding.parameterValues:
                params += [_Parameter(f"{element.name}.{p.name}", p.value) for p in pset.parameters]
    return _ParameterSet(params)


def run_fmpy_ssp(
    scenario: Scenario, system: ExportedSystem, progress: Callable[[int], None] | None = None
) -> EngineRun:
    """Run ``system`` in fmpy's SSP master for the scenario's duration; return the recorded columns
    (:mod:`cosim.engines.record`), the wall time of the run, s, and the ``info`` keys of the controller's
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
    import fmpy.ssp.simulation as fmpy_ssp
    from fmpy.ssp.ssd import read_ssd

    spec = system.spec
    n, n_steps, h_comm, m = spec.n_layers, scenario.n_steps, spec.comm_step_s, spec.steps_per_sample
    internal, disturbed, plant_outputs = recorded_signals(spec, scenario)
    # (column, component, variable, is an input, group of observation_steps)
    wanted = [(f"r[{i + 1}]", SETPOINTS, f"r[{i + 1}]", False, "setpoints") for i in range(n)]
    wanted += [(name, PLANT, name, False, "plant_out") for name in plant_outputs]
    wanted += [(f"u[{i + 1}]", PLANT, f"beta[{i + 1}]", True, "plant_in") for i in range(n)]
    wanted += [("beta0", PLANT, "beta0", True, "plant_in")] if scenario.ground_valve_changes else []
    wanted += [(f"y_meas[{i + 1}]", CONTROLLER, f"y[{i + 1}]", True, "controller") for i in range(n)]
    wanted += [(col, CHANNEL, name, False, "channel") for col, name in channel_signals(spec)]
    wanted += [(f"par.{p}", PLANT, p, False, "plant_in") for p in disturbed]
    wanted += [(f"d_{p}", PLANT, f"d_{p}", True, "plant_in") for p in disturbed]  # the offsets during the step
    wanted += [(f"u_cmd[{i + 1}]", CONTROLLER, f"u[{i + 1}]", False, "controller") for i in range(n)]
    wanted += [(f"ctrl.{key}", CONTROLLER, name, False, "controller") for name, key in internal]
    steps = observation_steps(spec, scenario)
    # (component, step j) -> (column, variable, sample): an input observed at o is the connector value during the
    # component's step o - 1; an output observed at o is read after its step o - 1 (before step 0 if o = 0)
    during: dict[tuple[str, int], list[tuple[str, str, int]]] = {}
    after: dict[tuple[str, int], list[tuple[str, str, int]]] = {}
    for col, comp, var, is_input, group in wanted:
        for k, o in enumerate(steps[group]):
            if is_input:
                during.setdefault((comp, int(o) - 1), []).append((col, var, k))
            elif o == 0:
                during.setdefault((comp, 0), []).append((col, var, k))  # read before the first step
            else:
                after.setdefault((comp, int(o) - 1), []).append((col, var, k))
    try:
        ssd = read_ssd(str(system.ssp))
    except Exception as exc:  # fmpy raises plain exceptions (schema errors among them)
        raise CosimError(f"fmpy cannot read {system.ssp.name}: {exc}") from None
    data = {col: np.full(n_steps, np.nan) for col, _, _, _, _ in wanted}
    original = fmpy_ssp.do_step

    def step(component, t, h):
        j = round(t / h_comm)
        if not math.isclose(t, j * h_comm, rel_tol=0.0, abs_tol=1e-9 * max(1.0, abs(t))) or j >= n_steps * m:
            raise CosimError(f"fmpy's SSP master stepped from t = {t!r}, not a communication point of the run")
        k, phase = divmod(j, m)
        if component.name == PLANT and phase == 0 and k % 100 == 0:
            interrupt_point()
        for col, var, sample in during.get((component.name, j), ()):
            if any(c.name == var and c.kind == "input" for c in component.connectors):
                data[col][sample] = next(c for c in component.connectors if c.name == var).value
            else:
                data[col][sample] = fmpy_ssp.get_value(component, var)
        original(component, t, h)
        for col, var, sample in after.get((component.name, j), ()):
            data[col][sample] = fmpy_ssp.get_value(component, var)
        if component.name == CONTROLLER and progress is not None and phase == m - 1:
            progress(k + 1)

    t_wall = time.perf_counter()
    fmpy_ssp.do_step = step
    try:
        fmpy_ssp.simulate_ssp(
            str(system.ssp),
            start_time=0.0,
            stop_time=spec.stop_s - h_comm / 2,
            step_size=h_comm,
            parameter_set=_bindings(ssd),
        )
    except CosimError:
        raise
    except Exception as exc:  # fmpy raises plain exceptions for an FMU that fails
        raise CosimError(f"fmpy's SSP master failed: {exc}") from None
    finally:
        fmpy_ssp.do_step = original
    wall = time.perf_counter() - t_wall
    unfilled = sorted(col for col, x in data.items() if np.isnan(x).any())
    if unfilled:
        raise CosimError(f"fmpy's SSP master did not run every sample: {unfilled[:4]} incomplete")
    for p in disturbed:
        data[f"par.{p}"] = effective_parameter(data[f"par.{p}"], data.pop(f"d_{p}"))
    data["time"] = steps["plant_out"] * h_comm  # k te; with jitter the point nearest t'_k
    return data, wall, [key for _, key in internal]


class _FmpySsp:
    """Fmpy's SSP master as an :class:`~cosim.engines.engine.Engine`."""

    name = NAME
    package = "fmpy"
    extra = "ssp"

    def version(self) -> str:
        return version()

    def run(
        self, scenario: Scenario, system: ExportedSystem, progress: Callable[[int], None] | None = None
    ) -> EngineRun:
        return run_fmpy_ssp(scenario, system, progress)


ENGINE: Engine = _FmpySsp()
"""This module's engine (registered in :data:`cosim.engines.ENGINES`)."""
