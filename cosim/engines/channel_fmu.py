"""``WaterfloodChannel.fmu``: the scenario's sampling anomalies as an FMI 2.0 co-simulation FMU (pythonfmu).

The exported system (:mod:`cosim.engines.export`) of a scenario with ``[anomalies]`` puts this FMU between the
plant and the controller: ``well.q[i] -> channel.q_in[i]``, ``channel.y[i] -> controller.y[i]``. It holds the
scenario's anomaly settings and seed in its resources (``channel.json``) and draws the anomalies as our master
does (:mod:`fmu_plant.sampling`), so the controller gets the measurements of our master, bit for bit; its slave
is :mod:`cosim.engines.channel_slave`. Jitter cannot be a setting of it (the channel samples on the grid):
:func:`channel_table` refuses a scenario with ``jitter_s`` > 0 (docs/FMI.md, "The sampling channel").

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

__all__ = ["CHANNEL_FMU_NAME", "CHANNEL_MODEL_IDENTIFIER", "build_channel_fmu", "channel_table", "markdown_table"]

CHANNEL_MODEL_IDENTIFIER = WaterfloodChannel.__name__
CHANNEL_FMU_NAME = f"{CHANNEL_MODEL_IDENTIFIER}.fmu"
_UNITS = {"m3/h": {"m": 3, "s": -1, "factor": 1.0 / 3600.0}, "1": {}}


def channel_table(scenario: Scenario, t0: float = 0.0) -> dict:
    """The channel's settings for ``scenario`` (the content of ``channel.json``); CosimError for jitter."""
    a = scenario.anomalies
    if a.jitter_s:
        raise CosimError(
            f"{scenario.source}: anomalies.jitter_s = {a.jitter_s:g} s: the sampling channel FMU samples on the "
            "communication grid t0 + k te, while our master moves the sampling instants and the instants its "
            "commands reach the plant; set jitter_s = 0 to export"
        )
    noise = a.noise_std
    noise_list = [float(x) for x in noise] if isinstance(noise, tuple) else [float(noise)] * scenario.n_layers
    return {
        "format": DATA_FORMAT,
        "scenario": scenario.name,
        "n_layers": scenario.n_layers,
        "te_s": scenario.te_s,
        "t0_s": t0,
        "n_samples": scenario.n_steps,
        "seed": int(scenario.seed),
        "anomalies": {
            "jitter_s": 0.0,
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
    markup["delay_samples"] = VariableMarkup(unit="1", min=0.0)
    markup["sample"] = VariableMarkup(unit="1", min=-1.0)
    deps: dict[str, tuple[str, ...]] = {f"y[{i + 1}]": (f"q_in[{i + 1}]",) for i in range(n)}
    deps |= {name: () for name in markup if name not in deps and not name.startswith("q_in")}
    return complete_model_description(
        xml_bytes,
        variables=markup,
        units=_UNITS,
        stop_time=scenario.duration_s,
        step_size=scenario.te_s / 2.0,
        dependencies=deps,  # in initialisation y[i] is q_in[i]; the anomalies come from the resources
        description=description,
    )


def build_channel_fmu(scenario: Scenario, out_dir: str | os.PathLike) -> Path:
    """Build ``WaterfloodChannel.fmu`` for ``scenario`` into ``out_dir``; return its path.

    The FMU is written under a temporary name and renamed: the destination is complete or untouched.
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
        ("`dropped`", "output", "1", "[0, 1]", "1 if the last sample was dropped at random"),
        ("`outage`", "output", "1", "[0, 1]", "1 if the last sample fell in an outage or a random burst"),
        ("`held`", "output", "1", "[0, 1]", "1 if the measurement is the last one held (a lost sample)"),
        ("`delay_samples`", "output", "1", "[0, INF)", "samples of measurement delay of the last sample"),
        ("`sample`", "output", "1", "[-1, INF)", "index k of the last sample taken (-1 before the first)"),
    ]
    assert {r[0].strip("`") for r in rows} >= set(FLAG_OUTPUTS)
    head = "| name | causality | unit | range | meaning |\n|---|---|---|---|---|\n"
    return head + "".join(f"| {' | '.join(r)} |\n" for r in rows)


if __name__ == "__main__":  # pragma: no cover - documentation helper
    print(markdown_table(), end="")
