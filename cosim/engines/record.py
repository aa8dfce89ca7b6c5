"""The results table of a run in another master, in our master's columns (:func:`cosim.columns.data_columns`).

Every engine records, for each sample k (t_k = k te, k = 0 .. n - 1):

* ``r[i]``: the set-point source's outputs at t_k (the set-points as defined);
* the plant's outputs at t_k;
* ``u[i]``: the plant's inputs ``beta[i]`` during the step from t_k (what the master applied); ``beta0``, the
  ground valve opening during that step, where the scenario has a ground-valve schedule (as our master records);
* ``y_meas[i]``: the controller's inputs ``y[i]`` during that step (what it received);
* ``par.<name>``: each disturbed parameter as the plant works with it during that step, its parameter plus its
  offset input ``d_<name>`` (one addition, as in the plant);
* ``u_cmd[i]`` and every other controller output after that step: the command and the internals computed
  from the inputs at t_k (``ctrl.<key>``, named as our master names them,
  :func:`cosim.plant.controller_output_columns`).

With a sampling channel (a scenario with anomalies, :mod:`cosim.engines.channel_fmu`) the system steps at te/2:
the values above are read at the same instants (outputs at t_k, inputs during [t_k, t_k + te/2), the
controller's ``y[i]`` during the half-step in which it runs sample k and its outputs after it), and the anomaly
columns ``anom.*`` are the channel's outputs after its step from t_k (:func:`channel_signals`). With jitter the
step is finer and t_k is the communication point nearest our master's t'_k (:func:`observation_steps`; the
``time`` column is that point). Without a channel the anomaly columns are those of a run without anomalies.
The wave-code sensors' columns (``wh.*``, ``dh.*``: what the wellhead recorder and the downhole gauge measured,
with their seeded noise) are computed from the recorded plant outputs as our master computes them from its own.
A fixed-step master hands a command to the plant one step later, so these runs have ``io_delay_samples = 1``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from ..anomalies import AnomalyInjector
from ..columns import data_columns
from ..exceptions import CosimError
from ..plant import controller_output_columns, output_names
from ..scenario import Scenario
from ..wavecode.sensors import SensorRecorder
from .channel_slave import FLAG_OUTPUTS
from .system import CHANNEL, CONTROLLER, PLANT, SystemSpec

__all__ = [
    "channel_signals",
    "effective_parameter",
    "engine_table",
    "observation_steps",
    "recorded_names",
    "recorded_signals",
]


def recorded_signals(spec: SystemSpec, scenario: Scenario) -> tuple[list[tuple[str, str]], list[str], list[str]]:
    """What an engine reads of the exported system ``spec``: the controller's internal outputs as (FMU output,
    ``info`` key) pairs, the disturbed plant parameters (the scenario's disturbances; the engine records
    ``par.<name>`` as :func:`effective_parameter`) and the plant's outputs.

    Parameters
    ----------
    spec : SystemSpec
        The exported system.
    scenario : Scenario
        The exported scenario.
    """
    outputs = [c.name for c in spec.component(CONTROLLER).connectors if c.causality == "output"]
    internal = controller_output_columns(spec.kind, spec.n_layers, outputs)
    disturbed = sorted({d.parameter for d in scenario.disturbances})
    plant_outputs = [c.name for c in spec.component(PLANT).connectors if c.causality == "output"]
    return internal, disturbed, plant_outputs


def channel_signals(spec: SystemSpec) -> list[tuple[str, str]]:
    """(column, channel output) of the anomaly columns an engine records, empty without a channel.

    Parameters
    ----------
    spec : SystemSpec
        The exported system.
    """
    if CHANNEL not in {c.name for c in spec.components}:
        return []
    pairs = [(f"anom.{name}", name) for name in FLAG_OUTPUTS]
    return pairs + [(f"anom.noise[{i + 1}]", f"noise[{i + 1}]") for i in range(spec.n_layers)]


def observation_steps(spec: SystemSpec, scenario: Scenario) -> dict[str, np.ndarray]:
    """Per sample k, the communication point at which each group of recorded values is observed, numbered as
    libcosim's observer numbers its samples: o = 0 after initialisation, o after the o-th step (an output's value
    at o h, an input's value during the step from (o - 1) h; h the communication step).

    ``setpoints``: the source's outputs of sample k; ``plant_out``: the plant's outputs at sample k's instant
    (t_k, or with jitter the communication point nearest t'_k, where the channel samples); ``plant_in``: the
    plant's inputs and parameters during the step from there; ``channel``: the channel's outputs after it;
    ``controller``: the controller's inputs during, and its outputs after, the step in which it runs sample k.

    Parameters
    ----------
    spec : SystemSpec
        The exported system (its components and communication step).
    scenario : Scenario
        The scenario it was exported from (its run length and, with jitter, its sampling instants).
    """
    n, m, h = scenario.n_steps, spec.steps_per_sample, spec.comm_step_s
    k = np.arange(n)
    nominal = m * k
    names = {c.name for c in spec.components}
    instant = nominal
    if CHANNEL in names and any(c.name == "u_in[1]" for c in spec.component(CHANNEL).connectors):  # jitter
        a = scenario.anomalies
        offsets = AnomalyInjector(a, scenario.n_layers, scenario.te_s, n, scenario.seed).offsets[:n]
        instant = np.floor((k * scenario.te_s + offsets) / h + 0.5).astype(int)
    ctrl = nominal + (m // 2 if CHANNEL in names else 0)  # sample_tolerance 0.5 with a channel, else 0
    return {
        "setpoints": instant,  # t_k; with jitter the source changes to sample k's values at the point nearest t'_k
        "plant_out": instant,
        "plant_in": instant + 1,
        "channel": instant + 1,
        "controller": ctrl + 1,
    }


def effective_parameter(parameter, offset) -> np.ndarray:
    """The values a plant works with: its parameter plus its offset input, P + d_P, as the plant adds them.

    Parameters
    ----------
    parameter : array_like
        The plant parameter's values (its FMU parameter).
    offset : array_like
        Its offset input ``d_<parameter>``, same shape.
    """
    return np.asarray(parameter, dtype=float) + np.asarray(offset, dtype=float)


def recorded_names(scenario: Scenario, internal_keys: Sequence[str]) -> list[str]:
    """The data columns an engine records (everything but the anomaly columns), in the table's order.

    Parameters
    ----------
    scenario : Scenario
        The exported scenario.
    internal_keys : sequence of str
        The ``info`` keys of the controller's internal outputs (recorded as ``ctrl.<key>``).
    """
    disturbed = sorted({d.parameter for d in scenario.disturbances})
    return [
        *data_columns(scenario.n_layers, disturbed, commands=True),
        *(f"ctrl.{key}" for key in internal_keys),
        *(["beta0"] if scenario.ground_valve_changes else []),
    ]


def engine_table(scenario: Scenario, data: Mapping[str, np.ndarray], internal_keys: Sequence[str]) -> pd.DataFrame:
    """The results table from an engine's recorded columns (each ``n_steps`` long).

    Parameters
    ----------
    scenario : Scenario
        The exported scenario.
    data : mapping of str to ndarray
        The recorded columns by name (:func:`recorded_names`).
    internal_keys : sequence of str
        The ``info`` keys of the controller's internal outputs (recorded as ``ctrl.<key>``).
    """
    names = recorded_names(scenario, internal_keys)
    n_steps = scenario.n_steps
    missing = [c for c in names if c not in data]
    if missing:
        raise CosimError(f"the engine recorded no {missing}")
    bad = [c for c in names if np.shape(data[c]) != (n_steps,)]
    if bad:
        raise CosimError(f"the engine recorded {n_steps} samples expected, got other lengths for {bad}")
    table = pd.DataFrame({c: np.asarray(data[c], dtype=float) for c in names})
    inj = AnomalyInjector(scenario.anomalies, scenario.n_layers, scenario.te_s, n_steps, scenario.seed)
    q = table[[f"q[{i + 1}]" for i in range(scenario.n_layers)]].to_numpy()
    anomalies = pd.DataFrame.from_records([inj.measure(k, q[k])[1] for k in range(n_steps)])
    recorded = [c for c in anomalies.columns if c in data]
    if recorded:  # the channel's own outputs (a system with a sampling channel)
        bad = [c for c in recorded if np.shape(data[c]) != (n_steps,)]
        if bad:
            raise CosimError(f"the engine recorded {n_steps} samples expected, got other lengths for {bad}")
        for c in recorded:
            anomalies[c] = np.asarray(data[c], dtype=float)
    parts = [table, anomalies]
    outs = output_names(scenario.n_layers)
    sensors = SensorRecorder.for_scenario(scenario, n_steps, outs)
    if sensors is not None and all(name in data for name in outs):
        y = np.column_stack([np.asarray(data[name], dtype=float) for name in outs])
        parts.append(pd.DataFrame.from_records([sensors.record(k, y[k]) for k in range(n_steps)]))
    return pd.concat(parts, axis=1)
