"""The relations between a scenario's sections, one check per concern (the wave-code link's are in
:mod:`._link_checks`): each takes the values it relates and returns them normalised, or raises :class:`Invalid`
naming the field (:class:`~cosim.scenario.Scenario` adds its source)."""

from __future__ import annotations

import dataclasses
import functools
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from controllers.config import WEIGHT_RULES, ControllerConfig
from controllers.exceptions import ControllerSettingsError
from controllers.paper import REFERENCE_TABLES
from controllers.registry import CONTROLLER_KINDS
from fmu_plant.exceptions import WellParameterError
from fmu_plant.params import WellParams
from fmu_plant.variables import variable_table

from ._schedules import SetpointSchedule
from ._sections import MISMATCH_FIELDS, Anomalies, Disturbance, Mismatch, Outputs, tunable_parameter_names
from ._values import Invalid, broadcast, number, per_layer

__all__ = [
    "ScenarioWarning",
    "check_anomalies",
    "check_controller_settings",
    "check_controllers",
    "check_disturbances",
    "check_initial",
    "check_io_delay",
    "check_names",
    "check_outputs",
    "check_plant",
    "check_setpoints",
    "check_timing",
    "check_well",
    "warn_unreachable_setpoints",
]


class ScenarioWarning(UserWarning):
    """A scenario that runs but asks for something the well cannot do (the message says what and the range)."""


def check_names(name: Any, description: Any, reference: Any) -> None:
    """The scenario's name (non-empty), description and the paper's table it is compared with (or None)."""
    if not isinstance(name, str) or not name:
        raise Invalid("name", f"must be a non-empty string, got {name!r}")
    # the name becomes a file and folder name (the run's results folder, the exported system): a plain name
    if (
        name in (".", "..")
        or name.startswith(".")
        or any(c in name for c in '/\\:*?"<>|')
        or any(ord(c) < 32 or ord(c) == 127 for c in name)
        or len(name.encode("utf-8")) > 128
    ):
        raise Invalid(
            "name",
            "must be a plain file name (no / \\ : * ? \" < > |, no control character, not starting with '.', "
            f"at most 128 bytes; where results go is outputs.dir), got {name!r}",
        )
    if not isinstance(description, str):
        raise Invalid("description", f"must be a string, got {description!r}")
    if reference is not None and (not isinstance(reference, str) or reference not in REFERENCE_TABLES):
        raise Invalid(
            "reference", f"must be one of {sorted(REFERENCE_TABLES)} (a table of the paper), got {reference!r}"
        )


def check_well(well: Any) -> int:
    """The design well; its number of layers."""
    if not isinstance(well, WellParams):
        raise Invalid("well", f"must be a WellParams, got {well!r}")
    return well.n_layers


def check_timing(te_s: Any, duration_s: Any) -> tuple[float, float]:
    """The sampling period (s, > 0) and the run's length (s, a whole number >= 1 of sampling periods)."""
    te = number("te_s", te_s, 0.0, lo_open=True)
    duration = number("duration_s", duration_s)
    if duration < te:
        raise Invalid("duration_s", f"must be at least te_s ({te:g} s), got {duration:g}")
    if abs(duration / te - round(duration / te)) > 1e-9:
        raise Invalid("duration_s", f"must be a whole number of samples of te_s = {te:g} s, got {duration:g}")
    return te, duration


def check_controllers(kinds: Any) -> tuple[str, ...]:
    """The controllers a run compares: distinct registered kinds (:data:`controllers.registry.CONTROLLER_KINDS`)."""
    if (
        not isinstance(kinds, tuple | list)
        or not kinds
        or len(set(map(str, kinds))) != len(kinds)
        or any(k not in CONTROLLER_KINDS for k in kinds)
    ):
        got = list(kinds) if isinstance(kinds, tuple) else kinds
        raise Invalid(
            "controllers.run",
            f"must be a non-empty list of distinct kinds from {list(CONTROLLER_KINDS)}, got {got!r}",
        )
    return tuple(kinds)


def check_controller_settings(config: Any, fusion_weights: Any, total_flow_min_at: Any, n_layers: int) -> None:
    """The controller settings (per-loop settings for ``n_layers`` loops), the fusion weights' kind and the
    MPC's whole-well flow floor (a number in the settings or the word "Pm", not both)."""
    if not isinstance(config, ControllerConfig):
        raise Invalid("controller_config", f"must be a ControllerConfig, got {config!r}")
    try:
        config.check_loops(n_layers, "controllers")
    except ControllerSettingsError as exc:
        raise Invalid(None, str(exc)) from None
    if fusion_weights not in ("fixed", *WEIGHT_RULES):
        raise Invalid("fusion_weights", f"must be one of {['fixed', *WEIGHT_RULES]}, got {fusion_weights!r}")
    if total_flow_min_at not in (None, "Pm"):
        raise Invalid("controllers.mpc.total_flow_min", f'must be a number or "Pm", got {total_flow_min_at!r}')
    if total_flow_min_at is not None and config.mpc.total_flow_min is not None:
        raise Invalid("controllers.mpc.total_flow_min", 'is "Pm" and a number at once')


def check_initial(openings: Any, ground_valve: Any, n_layers: int) -> tuple[tuple[float, ...], float]:
    """The plant state at t = 0: the nozzle openings (one per layer) and the ground valve opening, in [0, 1]."""
    checked = per_layer("initial.openings", openings, 0.0, 1.0)
    return broadcast("initial.openings", checked, n_layers), number("initial.ground_valve", ground_valve, 0.0, 1.0)


def check_setpoints(setpoints: Any, n_layers: int) -> tuple[SetpointSchedule, ...]:
    """One set-point schedule per layer."""
    if not isinstance(setpoints, tuple | list) or len(setpoints) != n_layers:
        got = len(setpoints) if isinstance(setpoints, tuple | list) else setpoints
        raise Invalid("setpoints", f"must be {n_layers} [[setpoints]] tables (one per layer), got {got!r}")
    for i, s in enumerate(setpoints):
        if not isinstance(s, SetpointSchedule):
            raise Invalid(f"setpoints[{i + 1}]", f"must be a SetpointSchedule, got {s!r}")
    return tuple(setpoints)


def check_anomalies(anomalies: Any, te: float, n_layers: int) -> Anomalies:
    """The sampling anomalies: a jitter below half the sampling period ``te`` (s), one noise level per layer."""
    if not isinstance(anomalies, Anomalies):
        raise Invalid("anomalies", f"must be an Anomalies, got {anomalies!r}")
    if anomalies.jitter_s >= te / 2:
        raise Invalid(
            "anomalies.jitter_s",
            f"must be below te_s / 2 = {te / 2:g} s (samples must stay in order), got {anomalies.jitter_s:g}",
        )
    noise = anomalies.noise_std if anomalies.noise_std != () else 0.0
    return dataclasses.replace(anomalies, noise_std=broadcast("anomalies.noise_std", noise, n_layers))


def check_plant(mismatch: Any, well: WellParams, plant: Any) -> tuple[Mismatch, WellParams]:
    """The mismatch (one factor per layer) and the plant it gives: the design ``well`` with it applied (a given
    ``plant`` must be that one; None: derived)."""
    if not isinstance(mismatch, Mismatch):
        raise Invalid("mismatch", f"must be a Mismatch, got {mismatch!r}")
    n = well.n_layers
    mm = Mismatch(**{k: broadcast(f"mismatch.{k}", getattr(mismatch, k), n) for k in MISMATCH_FIELDS})
    try:
        derived = mm.apply(well)
    except WellParameterError as exc:
        raise Invalid(None, f"mismatch gives an invalid plant: {exc}") from None
    if plant is not None and plant != derived:
        raise Invalid("plant", "must be the design well with the mismatch applied (None: derived from them)")
    return mm, derived


def check_disturbances(disturbances: Any, plant: WellParams) -> tuple[Disturbance, ...]:
    """The disturbances in time order (stable): tunable parameters of this well, every plant on the way valid.

    A shortened copy may end before some of them: only a file's own disturbances must lie inside its run
    (:func:`~cosim.scenario.scenario_from_dict`).
    """
    names = tunable_parameter_names(plant.n_layers)
    if not isinstance(disturbances, tuple | list) or not all(isinstance(d, Disturbance) for d in disturbances):
        raise Invalid("disturbances", f"must be a sequence of Disturbance, got {disturbances!r}")
    for j, d in enumerate(disturbances):
        if d.parameter not in names:
            raise Invalid(
                f"disturbances[{j + 1}].parameter", f"must be a tunable FMU parameter {names}, got {d.parameter!r}"
            )
    order = sorted(range(len(disturbances)), key=lambda j: disturbances[j].t_s)
    _check_disturbed_plant(plant, [(j, disturbances[j]) for j in order])
    return tuple(disturbances[j] for j in order)


def _check_disturbed_plant(plant: WellParams, disturbances: Sequence[tuple[int, Disturbance]]) -> None:
    """Apply the disturbances (index in the file, disturbance) in time order to the plant's parameters: every
    intermediate plant must be valid."""
    fields = {s.name: (s.key, s.index) for s in variable_table(plant.n_layers) if s.kind == "parameter"}
    current = plant
    for j, d in disturbances:
        key, index = fields[d.parameter]
        old = getattr(current, key)
        start = float(old if index is None else old[index])
        new = d.target(start)
        value = new if index is None else tuple(new if i == index else x for i, x in enumerate(old))
        try:
            current = current.replace(**{key: value})
        except WellParameterError as exc:
            raise Invalid(
                None, f"disturbances[{j + 1}] ({d.parameter} -> {new:g} at {d.t_s:g} s) gives an invalid plant: {exc}"
            ) from None


def check_outputs(outputs: Any) -> None:
    """The result files (their own values are checked by :class:`Outputs`)."""
    if not isinstance(outputs, Outputs):
        raise Invalid("outputs", f"must be an Outputs, got {outputs!r}")


def check_io_delay(io_delay_samples: int, n_steps: int) -> int:
    """The command's delay in samples: fewer than the run's samples (else no command would ever act)."""
    if io_delay_samples >= n_steps:
        raise Invalid(
            "io_delay_samples",
            f"must be less than the run's {n_steps} samples (duration_s / te_s): no command would reach the plant "
            f"within the run, got {io_delay_samples}",
        )
    return io_delay_samples


def _schedule_peak(s: SetpointSchedule) -> float:
    values = [s.initial]
    for ch in s.changes:
        values += [float(getattr(ch, a)) for a in ("value", "high") if isinstance(getattr(ch, a, None), int | float)]
    return max(values)


@functools.lru_cache(maxsize=64)
def _layer_maxima(plant: WellParams) -> tuple[float, ...]:
    """The most each layer takes: its nozzle fully open, the others at 0, the ground valve open (Eq. 1-9), m^3/h."""
    from fmu_plant.hydraulics import operating_point

    n = plant.n_layers
    q = np.asarray(operating_point(plant, beta=np.eye(n), beta0=np.ones(n)).q)  # row i: nozzle i open
    return tuple(float(q[i, i]) for i in range(n))


def warn_unreachable_setpoints(setpoints: Sequence[SetpointSchedule], plant: WellParams, source: str = "") -> list[str]:
    """Warn (:class:`ScenarioWarning`) for each layer whose set-point exceeds the most the plant's layer can take:
    its nozzle fully open, every other nozzle at its smallest opening and the ground valve fully open (Eq. 1-9).
    A run still goes (a disturbance may raise the pump's head); the messages are returned too."""
    q = _layer_maxima(plant)
    out = []
    for i, s in enumerate(setpoints):
        peak, q_max = _schedule_peak(s), q[i]
        if peak > q_max:
            where = f"{source}: " if source else ""
            msg = (
                f"{where}setpoints[{i + 1}]: {peak:g} m^3/h is more than layer {i + 1} can take (at most "
                f"{q_max:.3g} m^3/h: its nozzle fully open, the others at their smallest opening); reachable: 0 to "
                f"{q_max:.3g} m^3/h"
            )
            warnings.warn(msg, ScenarioWarning, stacklevel=2)
            out.append(msg)
    return out
