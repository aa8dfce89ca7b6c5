"""The exported system in libcosim (Open Simulation Platform), through libcosimpy.

``CosimExecution.from_osp_config_file`` opens the exported folder's ``OspSystemStructure.xml`` as it is (the
disturbances are connections of the set-point source to the plant's offset inputs: nothing is set between
steps); a time-series observer records every connected and output variable. The execution steps with
libcosim's fixed-step algorithm (in chunks, so that a Ctrl-C is acted on between them).

libcosim's fixed-step algorithm steps every FMU from t_k with the values exchanged at t_k (outputs are passed to
inputs after each step) and, in initialisation, passes the initial outputs to the connected inputs, so the
controller's first sample sees y(t_0) and r(t_0) and the plant's first step the controller's initial output
and the offsets d(t_0). That is our master with ``io_delay_samples = 1`` exactly: the flows agree to the last
bit.

The time-series observer samples after initialisation (step 0) and after every step. An output's sample at step
k is its value at t_k; an input's sample at step k + 1 is the value it had during the step from t_k (observed
before the exchange that follows the step). With a sampling channel the system steps m times per te
(:attr:`~cosim.engines.system.SystemSpec.comm_step_s`; m = 2 without jitter): sample k's instant t_k is step
m k, the plant's inputs during [t_k, t_k + te/2) are observed at step m k + 1 and so are the channel's outputs
(sample k's measurement and anomalies), the controller's inputs and outputs of sample k (run in the step from
t_k + te/2) at step m k + m/2 + 1; with jitter the plant's values are those at the communication point nearest
t'_k (:func:`cosim.engines.record.observation_steps`).
"""

from __future__ import annotations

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

__all__ = ["ENGINE", "NAME", "run_libcosim", "version"]

NAME = "libcosim"
_CHUNK = 100  # steps per call between two safe points for a Ctrl-C


def version() -> str:
    """The engine's package and its version ("libcosimpy X.Y.Z"), for the results' metadata."""
    from importlib.metadata import version as v

    return f"libcosimpy {v('libcosimpy')}"


def _check(ok, what: str) -> None:
    if not ok:
        from libcosimpy.CosimExecution import get_last_error_message

        raise CosimError(f"libcosim: {what} failed: {get_last_error_message()}")


def _samples(observer, slave: int, ref: int, first: int, count: int) -> np.ndarray:
    """The observed values of one real variable at steps first .. first + count - 1."""
    if first == 0:  # libcosimpy drops step numbers 0 when it trims its arrays: read step 0 on its own
        _, steps0, values0 = observer.time_series_real_samples(slave, ref, 0, 2)
        if not steps0 or steps0[0] != 0:
            raise CosimError(f"libcosim: no initial sample of variable {ref} of simulator {slave}")
        rest = _samples(observer, slave, ref, 1, count - 1) if count > 1 else np.empty(0)
        return np.concatenate([[values0[0]], rest])
    _, steps, values = observer.time_series_real_samples(slave, ref, first, count)
    if list(steps) != list(range(first, first + count)):
        raise CosimError(
            f"libcosim: observed steps {steps[:3]}..{steps[-3:] if steps else []} of variable {ref} of simulator "
            f"{slave}, expected {first} .. {first + count - 1}"
        )
    return np.asarray(values, dtype=float)


def run_libcosim(
    scenario: Scenario, system: ExportedSystem, progress: Callable[[int], None] | None = None
) -> EngineRun:
    """Run ``system`` in libcosim for the scenario's duration; return the recorded columns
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
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    spec = system.spec
    n, n_steps, m = spec.n_layers, scenario.n_steps, spec.steps_per_sample
    try:
        ex = CosimExecution.from_osp_config_file(str(system.osp))
    except AssertionError as exc:  # libcosimpy reports a failed creation with assert
        raise CosimError(f"libcosim cannot open {system.osp}: {exc}") from None
    observer = CosimObserver.create_time_series(buffer_size=n_steps * m + 2)  # every step kept
    _check(ex.add_observer(observer), "adding the observer")
    channel = channel_signals(spec)
    names = (PLANT, CONTROLLER, SETPOINTS, *((CHANNEL,) if channel else ()))
    index = {name: ex.slave_index_from_instance_name(name) for name in names}
    if None in index.values():
        raise CosimError(f"libcosim: {system.osp.name} lacks a simulator of {sorted(index)}")
    refs = {name: {v.name.decode(): v.reference for v in ex.slave_variables(idx)} for name, idx in index.items()}
    internal, disturbed, plant_outputs = recorded_signals(spec, scenario)
    # (column, component, variable, group of observation_steps: the observed step of each sample)
    wanted = [(f"r[{i + 1}]", SETPOINTS, f"r[{i + 1}]", "setpoints") for i in range(n)]
    wanted += [(name, PLANT, name, "plant_out") for name in plant_outputs]
    wanted += [(f"u[{i + 1}]", PLANT, f"beta[{i + 1}]", "plant_in") for i in range(n)]
    wanted += [(f"y_meas[{i + 1}]", CONTROLLER, f"y[{i + 1}]", "controller") for i in range(n)]
    wanted += [("beta0", PLANT, "beta0", "plant_in")] if scenario.ground_valve_changes else []
    wanted += [(f"par.{p}", PLANT, p, "plant_in") for p in disturbed]  # + the offset input: the effective value
    wanted += [(f"d_{p}", PLANT, f"d_{p}", "plant_in") for p in disturbed]
    wanted += [(f"u_cmd[{i + 1}]", CONTROLLER, f"u[{i + 1}]", "controller") for i in range(n)]
    wanted += [(f"ctrl.{key}", CONTROLLER, name, "controller") for name, key in internal]
    wanted += [(col, CHANNEL, name, "channel") for col, name in channel]
    steps = observation_steps(spec, scenario)
    for _, comp, var, _ in wanted:
        if var not in refs[comp]:
            raise CosimError(f"libcosim: simulator {comp} has no variable {var}")
        _check(observer.start_time_series(index[comp], refs[comp][var], CosimVariableType.REAL), f"observing {var}")
    t_wall = time.perf_counter()
    done = 0
    while done < n_steps:
        interrupt_point()
        k = min(_CHUNK, n_steps - done)
        _check(ex.step(k * m), f"stepping from t = {done * spec.te_s:g} s")
        done += k
        if progress is not None:
            progress(done)
    wall = time.perf_counter() - t_wall
    data = {"time": steps["plant_out"] * spec.comm_step_s}  # k te; with jitter the point nearest t'_k
    for column, comp, var, group in wanted:
        data[column] = _samples(observer, index[comp], refs[comp][var], 0, n_steps * m + 1)[steps[group]]
    for p in disturbed:
        data[f"par.{p}"] = effective_parameter(data[f"par.{p}"], data.pop(f"d_{p}"))
    ex.stop()
    return data, wall, [key for _, key in internal]


class _Libcosim:
    """Libcosim (Open Simulation Platform) through libcosimpy as an :class:`~cosim.engines.engine.Engine`."""

    name = NAME
    package = "libcosimpy"
    extra = "libcosim"

    def version(self) -> str:
        return version()

    def run(
        self, scenario: Scenario, system: ExportedSystem, progress: Callable[[int], None] | None = None
    ) -> EngineRun:
        return run_libcosim(scenario, system, progress)


ENGINE: Engine = _Libcosim()
"""This module's engine (registered in :data:`cosim.engines.ENGINES`)."""
