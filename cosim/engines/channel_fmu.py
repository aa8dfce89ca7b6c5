"""``WaterfloodChannel.fmu``: the scenario's sampling anomalies as an FMI 2.0 co-simulation FMU (pythonfmu).

The exported system (:mod:`cosim.engines.export`) of a scenario with ``[anomalies]`` puts this FMU between the
plant and the controller: ``well.q[i] -> channel.q_in[i]``, ``channel.y[i] -> controller.y[i]``. It holds the
scenario's anomaly settings and seed in its resources (``channel.json``) and draws the anomalies as our master
does (:mod:`fmu_plant.sampling`), so the controller gets the measurements of our master, bit for bit; its slave
is :mod:`cosim.engines.channel_slave`. With sampling jitter it carries the commands too
(``controller.u[i] -> channel.u_in[i]``, ``channel.u[i] -> well.beta[i]``) and the system steps at the finer
communication step of :func:`channel_comm_step` (docs/FMI.md, "The sampling channel").

It is built like the other FMUs (:func:`fmu_plant.fmi.build_python_fmu`): the slave, a copy of the shared FMI
boundary and of :mod:`fmu_plant.sampling` ship as a private package under names unique to the FMU's content, the
settings as a resource, units and a complete ModelStructure in modelDescription.xml.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from fmu_plant.fmi import VariableMarkup, build_python_fmu, complete_model_description

from ..exceptions import CosimError
from ..scenario import Scenario
from .channel_slave import DATA_FILE, DATA_FORMAT, FLAG_OUTPUTS, WaterfloodChannel, check_table

__all__ = [
    "CHANNEL_FMU_NAME",
    "CHANNEL_MODEL_IDENTIFIER",
    "MAX_STEPS_PER_SAMPLE",
    "build_channel_fmu",
    "channel_comm_step",
    "channel_table",
    "markdown_table",
]

CHANNEL_MODEL_IDENTIFIER = WaterfloodChannel.__name__
CHANNEL_FMU_NAME = f"{CHANNEL_MODEL_IDENTIFIER}.fmu"
_UNITS: dict[str, dict[str, float] | None] = {"m3/h": {"m": 3, "s": -1, "factor": 1.0 / 3600.0}, "1": {}, "s": {"s": 1}}
#: the finest communication step a jittered system may need: te / MAX_STEPS_PER_SAMPLE
MAX_STEPS_PER_SAMPLE = 1024


def channel_comm_step(te_s: float, jitter_s: float) -> float:
    """The communication step of a system with the sampling channel, s.

    Without jitter te/2: the channel measures sample k in [t_k, t_k + te/2), the controller (``sample_tolerance``
    0.5) runs it in [t_k + te/2, t_k+1). With jitter |d_k| <= j, te/m for the smallest power of two m >= 2 with
    3 h <= te/2 - j: the channel's output of sample k (at most j + 3h/2 after t_k) is then in place before the
    controller's step from t_k + te/2, and the command it computes there (out at t_k + te/2 + h) is in place
    before the channel hands the command on at the point nearest t'_k+1 (at least te - j - 3h/2 after t_k).
    A power of two keeps every communication point an exact binary number (and a whole number of nanoseconds
    for te = 1 s). CosimError if m would exceed :data:`MAX_STEPS_PER_SAMPLE` (jitter too close to te/2).

    Parameters
    ----------
    te_s : float
        The sampling period te, s.
    jitter_s : float
        The largest sampling jitter j, s (0: none).
    """
    if not jitter_s:
        return te_s / 2.0
    m = 2
    while 3.0 * te_s / m > te_s / 2.0 - jitter_s:
        m *= 2
        if m > MAX_STEPS_PER_SAMPLE:
            raise CosimError(
                f"anomalies.jitter_s = {jitter_s:g} s is too close to te/2 = {te_s / 2:g} s for an exported system: "
                f"it would need a communication step below te/{MAX_STEPS_PER_SAMPLE}"
            )
    return te_s / m


def channel_table(scenario: Scenario, t0: float = 0.0) -> dict:
    """The channel's settings for ``scenario`` (the content of ``channel.json``); with jitter the commands' start
    values ``u_start`` (the initial openings) too. CosimError for a jitter too close to te/2.

    Parameters
    ----------
    scenario : Scenario
        Its sampling anomalies, te, run length, seed and initial openings.
    t0 : float
        Start time of the run, s.
    """
    a = scenario.anomalies
    channel_comm_step(scenario.te_s, a.jitter_s)  # refuses what no communication step can hold
    noise = a.noise_std
    noise_list = [float(x) for x in noise] if isinstance(noise, tuple) else [float(noise)] * scenario.n_layers
    extra = {"u_start": [float(x) for x in scenario.initial_openings]} if a.jitter_s else {}
    return {
        "format": DATA_FORMAT,
        "scenario": scenario.name,
        "n_layers": scenario.n_layers,
        "te_s": scenario.te_s,
        "t0_s": t0,
        "n_samples": scenario.n_steps,
        "seed": int(scenario.seed),
        **extra,
        "anomalies": {
            "jitter_s": float(a.jitter_s),
            "drop_probability": float(a.drop_probability),
            "burst_probability": float(a.burst_probability),
            "burst_length": int(a.burst_length),
            "outages": [[float(o.t_s), float(o.duration_s)] for o in a.outages],
            "delay_samples": int(a.delay_samples),
            "noise_std": noise_list,
            "quantization": float(a.quantization),
        },
    }


def _complete_model_description(xml_bytes: bytes, scenario: Scenario) -> bytes:
    """Units, ranges, a complete ModelStructure and a DefaultExperiment, which pythonfmu does not write."""
    n = scenario.n_layers
    description = (
        f"Sampling channel of scenario {scenario.name}: the true layer flows q_in[i] (m3/h) in, the measurement "
        f"y[i] the controller receives out (noise, quantisation, delay, lost samples; seed {scenario.seed}), "
        f"sampled every te = {scenario.te_s:g} s from t = 0 to {scenario.duration_s:g} s"
    )
    markup = {f"q_in[{i + 1}]": VariableMarkup(unit="m3/h", start=0.0) for i in range(n)}
    markup |= {f"y[{i + 1}]": VariableMarkup(unit="m3/h") for i in range(n)}
    markup |= {f"noise[{i + 1}]": VariableMarkup(unit="m3/h") for i in range(n)}
    markup |= {name: VariableMarkup(unit="1", min=0.0, max=1.0) for name in ("dropped", "outage", "held")}
    if scenario.anomalies.jitter_s:
        markup |= {f"u_in[{i + 1}]": VariableMarkup(unit="1", start=u0, min=0.0, max=1.0)
                   for i, u0 in enumerate(scenario.initial_openings)}  # fmt: skip
        markup |= {f"u[{i + 1}]": VariableMarkup(unit="1", min=0.0, max=1.0) for i in range(n)}
    markup["jitter_s"] = VariableMarkup(unit="s")
    markup["delay_samples"] = VariableMarkup(unit="1", min=0.0)
    markup["sample"] = VariableMarkup(unit="1", min=-1.0)
    deps: dict[str, tuple[str, ...]] = {f"y[{i + 1}]": (f"q_in[{i + 1}]",) for i in range(n)}
    deps |= {name: () for name in markup if name not in deps and not name.startswith(("q_in", "u_in"))}
    return complete_model_description(
        xml_bytes,
        variables=markup,
        units=_UNITS,
        stop_time=scenario.duration_s,
        step_size=channel_comm_step(scenario.te_s, scenario.anomalies.jitter_s),
        dependencies=deps,  # in initialisation y[i] is q_in[i]; the anomalies come from the resources
        description=description,
    )


def build_channel_fmu(scenario: Scenario, out_dir: str | os.PathLike) -> Path:
    """Build ``WaterfloodChannel.fmu`` for ``scenario`` into ``out_dir``; return its path.

    The FMU is written under a temporary name and renamed: the destination is complete or untouched.

    Parameters
    ----------
    scenario : Scenario
        Its sampling anomalies, te, run length and seed.
    out_dir : str or path
        Destination folder.
    """
    table = channel_table(scenario)
    check_table(table)  # the settings the FMU will read, checked as the FMU checks them
    return build_python_fmu(
        out_path=Path(out_dir) / CHANNEL_FMU_NAME,
        tag="channel",
        slave=WaterfloodChannel,
        resources={DATA_FILE: (json.dumps(table, indent=1) + "\n").encode("utf-8")},
        complete=lambda xml: _complete_model_description(xml, scenario),
        package_doc=f"Private copy of the waterflood-cosim sampling channel of scenario {scenario.name}.",
    )


def markdown_table() -> str:
    """The variable table of the channel FMU in Markdown (``docs/FMI.md``)."""
    rows = [
        ("`q_in[i]`", "input", "m3/h", "(-INF, INF)", "true flow of layer i (from the plant's `q[i]`)"),
        ("`y[i]`", "output", "m3/h", "(-INF, INF)", "measured flow of layer i the controller receives"),
        ("`noise[i]`", "output", "m3/h", "(-INF, INF)", "sensor noise drawn for the last sample"),
        ("`u_in[i]`", "input", "1", "[0, 1]", "with jitter only: the controller's command of loop i"),
        ("`u[i]`", "output", "1", "[0, 1]", "with jitter only: the opening to the plant's `beta[i]` (from t'_k)"),
        ("`jitter_s`", "output", "s", "(-te/2, te/2)", "jitter d_k of the last sample's instant (0 without jitter)"),
        ("`dropped`", "output", "1", "[0, 1]", "1 if the last sample was dropped at random"),
        ("`outage`", "output", "1", "[0, 1]", "1 if the last sample fell in an outage or a random burst"),
        ("`held`", "output", "1", "[0, 1]", "1 if the measurement is the last one held (a lost sample)"),
        ("`delay_samples`", "output", "1", "[0, INF)", "samples of measurement delay of the last sample"),
        ("`sample`", "output", "1", "[-1, INF)", "index k of the last sample taken (-1 before the first)"),
    ]
    assert {r[0].strip("`") for r in rows} >= set(FLAG_OUTPUTS)
    head = "| name | causality | unit | range | meaning |\n|---|---|---|---|---|\n"
    return head + "".join(f"| {' | '.join(r)} |\n" for r in rows)


if __name__ == "__main__":  # pragma: no cover - prints the documentation table
    print(markdown_table(), end="")
