"""The sampling-channel FMU (``WaterfloodChannel.fmu``) driven directly in fmpy against our master's
:class:`cosim.anomalies.AnomalyInjector`, sample by sample; its boundary and its state; and the exported systems of
the anomaly scenarios in libcosim and Ecos against our master at ``io_delay_samples = 1``."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from cosim.anomalies import AnomalyInjector
from cosim.engines import check_exportable, engine_available, export_system, run_exported
from cosim.engines.channel_fmu import CHANNEL_FMU_NAME, build_channel_fmu, channel_comm_step, channel_table
from cosim.engines.channel_slave import DATA_FILE, check_table
from cosim.engines.system import CHANNEL, CONTROLLER, PLANT
from cosim.exceptions import CosimError
from cosim.master import run_scenario
from cosim.scenario import Outage, load_scenario
from tests.conftest import FmuRun

pytestmark = [pytest.mark.fmu]

Q = ["q[1]", "q[2]", "q[3]"]
#: every kind of anomaly but jitter, seeded, short: a delay line, drops, bursts, two outages, noise, quantisation
_EVERY_KIND = dict(
    jitter_s=0.0,
    drop_probability=0.2,
    burst_probability=0.05,
    burst_length=3,
    outages=(Outage(t_s=10.0, duration_s=4.0), Outage(t_s=31.0, duration_s=2.0)),
    delay_samples=2,
    noise_std=(0.02, 0.0, 0.05),
    quantization=0.01,
)


def _variant(name: str = "paper_poor_sampling", duration_s: float = 60.0, **anomalies):
    sc = load_scenario(name)
    a = dataclasses.replace(sc.anomalies, **(anomalies or _EVERY_KIND))
    return sc.replace(anomalies=a, disturbances=(), duration_s=duration_s)


@pytest.fixture(scope="module")
def scenario():
    return _variant()


@pytest.fixture(scope="module")
def channel(scenario, shared_build):
    return shared_build("channel-fmu-every-kind", lambda folder: build_channel_fmu(scenario, folder))


def _flows(k: int) -> list[float]:
    """Made-up true flows of sample k (m3/h), different in every sample."""
    return [1.0 + 0.37 * np.sin(0.3 * k), 2.0 + 0.011 * k, 3.0 - 0.5 * np.cos(0.7 * k)]


def _channel_outputs(run: FmuRun, n: int = 3) -> tuple[list[float], dict[str, float]]:
    y = run.get(*(f"y[{i + 1}]" for i in range(n)))
    names = ["dropped", "outage", "held", "delay_samples", *(f"noise[{i + 1}]" for i in range(n))]
    return y, dict(zip([f"anom.{x}" for x in names], run.get(*names), strict=True))


def test_every_sample_equals_the_injector(scenario, channel):
    """Stepped at te/2, the channel hands out the injector's measurement of sample k after its step from t_k."""
    te, n_steps = scenario.te_s, scenario.n_steps
    inj = AnomalyInjector(scenario.anomalies, 3, te, n_steps, scenario.seed)
    run = FmuRun(channel)
    try:
        assert run.get("y[1]", "sample") == [0.0, -1.0]
        seen = {"held": 0, "dropped": 0, "outage": 0}
        for k in range(n_steps):
            run.set(**{f"q_in[{i + 1}]": q for i, q in enumerate(_flows(k))})
            y_ref, info = inj.measure(k, np.array(_flows(k)))
            assert run.step(k * te, te / 2) == 0
            y, anom = _channel_outputs(run)
            assert y == y_ref.tolist(), k  # bit for bit
            assert anom == {key: info[key] for key in anom}, k
            assert run.get("sample") == [float(k)]
            run.set(**{f"q_in[{i + 1}]": 99.0 for i in range(3)})  # no sample in the second half: outputs hold
            assert run.step(k * te + te / 2, te / 2) == 0
            assert _channel_outputs(run)[0] == y
            for key in seen:
                seen[key] += int(info[f"anom.{key}"])
        assert all(v > 0 for v in seen.values()), seen  # every kind of loss happened
    finally:
        run.close()


def test_initial_output_is_the_true_flow_and_whole_steps_work(scenario, channel):
    """In initialisation y is q_in; a step of te takes one sample, one of 3 te takes three (from the same inputs)."""
    inj = AnomalyInjector(scenario.anomalies, 3, scenario.te_s, scenario.n_steps, scenario.seed)
    run = FmuRun(channel, parameters={"q_in[1]": 1.5, "q_in[2]": 2.5, "q_in[3]": 3.5})
    try:
        assert run.get("y[1]", "y[2]", "y[3]") == [1.5, 2.5, 3.5]
        assert run.step(0.0, 1.0) == 0
        assert run.get("y[1]", "y[2]", "y[3]") == inj.measure(0, np.array([1.5, 2.5, 3.5]))[0].tolist()
        assert run.step(1.0, 3.0) == 0
        for k in (1, 2, 3):
            y = inj.measure(k, np.array([1.5, 2.5, 3.5]))[0]
        assert run.get("y[1]", "y[2]", "y[3]") == y.tolist() and run.get("sample") == [3.0]
    finally:
        run.close()


def test_state_save_run_restore_run_is_bit_identical(scenario, channel):
    from fmpy.fmi2 import FMU2Slave  # noqa: F401 - the FMU's state calls go through fmpy

    run = FmuRun(channel)
    try:
        h = scenario.te_s / 2
        for j in range(14):
            run.set(**{f"q_in[{i + 1}]": q for i, q in enumerate(_flows(j))})
            assert run.step(j * h, h) == 0
        blob = run.fmu.serializeFMUstate(run.fmu.getFMUstate())
        first = []
        for j in range(14, 60):
            run.set(**{f"q_in[{i + 1}]": q for i, q in enumerate(_flows(j))})
            assert run.step(j * h, h) == 0
            first.append(run.get("y[1]", "y[2]", "y[3]", "held", "sample"))
        run.fmu.setFMUstate(run.fmu.deSerializeFMUstate(blob))
        again = []
        for j in range(14, 60):
            run.set(**{f"q_in[{i + 1}]": q for i, q in enumerate(_flows(j))})
            assert run.step(j * h, h) == 0
            again.append(run.get("y[1]", "y[2]", "y[3]", "held", "sample"))
        assert again == first
        bad = bytearray(blob)
        bad[-3] ^= 0xFF  # a corrupted state is refused, the instance keeps its own
        run.fmu.setFMUstate(run.fmu.deSerializeFMUstate(bytes(bad)))
        assert any("state refused" in m for _, m in run.logs)
    finally:
        run.close()


def test_boundary_bad_inputs_and_out_of_order_calls(channel):
    run = FmuRun(channel)
    try:
        run.set(**{"q_in[1]": float("nan")})
        assert run.step(0.0, 0.5) == 2  # discarded, naming the variable
        assert any("q_in[1]" in m and "finite" in m for _, m in run.logs)
        run.set(**{"q_in[1]": 1.0})
        assert run.step(0.0, 0.5) == 0
        assert run.step(2.0, 0.5) == 2  # does not continue the previous step
        assert run.step(0.5, -1.0) == 2
        run.fmu.setReal([run.vr["y[1]"]], [3.0])  # an output
        assert run.step(0.5, 0.5) == 2
        assert any("y[1]" in m and "output" in m for _, m in run.logs)
        assert run.step(0.5, 0.5) == 0
    finally:
        run.close()


def test_model_description_dependencies_and_units(channel):
    with zipfile.ZipFile(channel) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
        table = json.loads(z.read(f"resources/{DATA_FILE}"))
    names = {str(i): sv.get("name") for i, sv in enumerate(root.iter("ScalarVariable"), start=1)}
    initial = {names[u.get("index")]: u.get("dependencies") for u in root.find("ModelStructure/InitialUnknowns")}
    outputs = {names[u.get("index")]: u.get("dependencies") for u in root.find("ModelStructure/Outputs")}
    for i in (1, 2, 3):
        assert names[initial[f"y[{i}]"]] == f"q_in[{i}]"
        assert outputs[f"y[{i}]"] == ""
    assert initial["held"] == "" and initial["noise[1]"] == ""
    units = {sv.get("name"): sv.find("Real").get("unit") for sv in root.iter("ScalarVariable")}
    assert units["q_in[1]"] == units["y[2]"] == units["noise[3]"] == "m3/h"
    assert check_table(table)["seed"] == 13


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda t: t["anomalies"].update(jitter_s=0.5), "jitter_s must be below te/2"),
        (lambda t: t["anomalies"].update(jitter_s=0.1), r"u_start must be 3 openings"),
        (lambda t: t["anomalies"].update(drop_probability=1.5), "drop_probability"),
        (lambda t: t["anomalies"].update(noise_std=[0.1]), "noise_std"),
        (lambda t: t["anomalies"].pop("quantization"), "exactly the keys"),
        (lambda t: t.update(seed=-1), "seed"),
        (lambda t: t.update(te_s=0.0), "te_s"),
        (lambda t: t.update(format="x"), "format"),
    ],
)
def test_settings_refused_by_name(scenario, edit, match):
    table = channel_table(scenario)
    check_table(table)
    edit(table)
    with pytest.raises(ValueError, match=match):
        check_table(table)


def test_communication_step_by_hand():
    """te/2 without jitter; with jitter j the smallest te/2^p with 3 h <= te/2 - j (0.3 s: 3/m <= 0.2, m = 16)."""
    assert channel_comm_step(1.0, 0.0) == 0.5
    assert channel_comm_step(1.0, 0.3) == 1 / 16
    assert channel_comm_step(2.0, 0.1) == 2.0 / 8  # 6/m <= 0.9: m >= 6.7, so 8
    assert channel_comm_step(1.0, 0.45) == 1 / 64
    with pytest.raises(CosimError, match=r"jitter_s = 0\.499 s is too close to te/2 = 0\.5 s"):
        channel_comm_step(1.0, 0.499)
    sc = load_scenario("paper_poor_sampling")
    check_exportable(sc, "pid")  # every shipped anomaly is exported, jitter included
    close = sc.replace(anomalies=dataclasses.replace(sc.anomalies, jitter_s=0.4999))
    with pytest.raises(CosimError, match=r"jitter_s = 0\.4999 s is too close"):
        check_exportable(close, "pid")


@pytest.mark.slow
@pytest.mark.parametrize(("engine", "kind"), [("libcosim", "pid"), ("ecos", "pid"), ("ecos", "fusion")])
def test_anomaly_scenario_in_engines_equals_our_master(engine, kind, tmp_path):
    """paper_poor_sampling without jitter and disturbances, its 20 s outage moved to 120 s (250 s, through the
    first set-point step): the channel system at te/2 in libcosim and Ecos equals our master at
    io_delay_samples = 1 to 1e-9 (measured over the full 1200 s with the outage at 600 s, every controller:
    below 5e-15 m3/h, the measurements and commands bit for bit)."""
    why = engine_available(engine)
    if why:
        pytest.skip(why)
    sc = load_scenario("paper_poor_sampling")
    a = dataclasses.replace(sc.anomalies, jitter_s=0.0, outages=(Outage(t_s=120.0, duration_s=20.0),))
    sc = sc.replace(anomalies=a, disturbances=(), duration_s=250.0)
    system = export_system(sc, kind, tmp_path / "system")
    assert system.spec.comm_step_s == sc.te_s / 2
    assert (system.folder / CHANNEL_FMU_NAME).is_file()
    manifest = json.loads((system.folder / "waterflood_system.json").read_text())
    assert manifest["components"][CHANNEL] == CHANNEL_FMU_NAME and manifest["comm_step_s"] == 0.5
    conns = {(c.start_component, c.start, c.end_component, c.end) for c in system.spec.connections}
    assert (PLANT, "q[1]", CHANNEL, "q_in[1]") in conns and (CHANNEL, "y[1]", CONTROLLER, "y[1]") in conns
    assert dict(system.spec.component(CONTROLLER).start_values)["sample_tolerance"] == 0.5
    ours = run_scenario(sc, [kind], fmu=None, io_delay_samples=1)[0].table
    res = run_exported(sc, engine, system).table
    for cols in (Q, ["y_meas[1]", "y_meas[2]", "y_meas[3]"], ["u[1]", "u[2]", "u[3]", "u_cmd[1]"]):
        assert np.max(np.abs(res[cols].to_numpy() - ours[cols].to_numpy())) < 1e-9, cols
    anom = [c for c in ours.columns if c.startswith("anom.")]
    assert (res[anom].to_numpy() == ours[anom].to_numpy()).all()
    assert ours["anom.held"].sum() > 20  # the outage and the drops were in the run


@pytest.mark.slow
@pytest.mark.parametrize(("jitter_s", "step_s"), [(0.0, 0.5), (0.3, 1 / 16)])
def test_exported_channel_system_is_statically_clean(tmp_path, jitter_s, step_s):
    """The system with the channel: exact initial dependencies, finite values, the annotations at the
    communication step, and no loop at initialisation (the channel's y depends on q_in there, the plant's q not
    on its inputs, the channel's u on nothing)."""
    from fmi_static import fmu_problems, osp_problems, ssp_problems

    system = export_system(_variant(duration_s=20.0, **{**_EVERY_KIND, "jitter_s": jitter_s}), "pid", tmp_path / "s")
    assert system.spec.comm_step_s == step_s
    problems = ssp_problems(system.ssp, te_s=step_s)
    problems += osp_problems(system.osp)
    problems += [p for f in sorted(system.folder.glob("*.fmu")) for p in fmu_problems(f)]
    assert problems == []
    osp = ET.parse(system.osp).getroot()
    ns = "{http://opensimulationplatform.com/MSMI/OSPSystemStructure}"
    assert float(osp.find(f"{ns}BaseStepSize").text) == step_s
    assert {s.get("stepSize") for s in osp.iter(f"{ns}Simulator")} == {osp.find(f"{ns}BaseStepSize").text}


@pytest.fixture(scope="module")
def jittered(shared_build):
    sc = _variant(**{**_EVERY_KIND, "jitter_s": 0.3})
    return sc, shared_build("channel-fmu-jitter", lambda folder: build_channel_fmu(sc, folder))


def test_jitter_takes_each_instant_at_the_nearest_communication_point(jittered):
    """Stepped at h = te/16 with flows and commands that change at every point, the channel measures sample k
    from the flows at the point nearest t'_k = t_k + d_k (the injector's d_k and measurement) and hands on the
    command present one point before it, so that the plant gets it from the point nearest t'_k."""
    sc, fmu = jittered
    te, n_steps = sc.te_s, sc.n_steps
    h = channel_comm_step(te, 0.3)
    inj = AnomalyInjector(sc.anomalies, 3, te, n_steps, sc.seed)
    nearest = [int(np.floor(inj.time(k) / h + 0.5)) for k in range(n_steps)]
    assert any(j % 16 for j in nearest)  # the jitter moves instants off the te grid

    def flows(j):
        return [1.0 + 0.001 * j, 2.0 - 0.0005 * j, 3.0 + 0.1 * np.sin(j)]

    def command(j):
        return [0.5 + 0.4 * np.sin(0.1 * j + i) for i in range(3)]

    run = FmuRun(fmu, parameters={f"u_in[{i + 1}]": u for i, u in enumerate(sc.initial_openings)})
    try:
        assert run.get("u[1]", "u[2]", "u[3]") == list(sc.initial_openings)
        k_seen = -1
        applied = list(sc.initial_openings)
        for j in range(n_steps * 16):
            run.set(**{f"q_in[{i + 1}]": q for i, q in enumerate(flows(j))})
            run.set(**{f"u_in[{i + 1}]": u for i, u in enumerate(command(j))})
            assert run.step(j * h, h) == 0
            (k,) = run.get("sample")
            if k != k_seen:  # a sample was taken in this step: the one whose nearest point is j
                k_seen = int(k)
                assert nearest[k_seen] == j, (k_seen, j)
                y_ref, info = inj.measure(k_seen, np.array(flows(j)))
                assert run.get("y[1]", "y[2]", "y[3]") == y_ref.tolist()
                assert run.get("jitter_s") == [info["anom.jitter_s"]]
            if j + 1 in nearest[1:]:  # the command present now is applied from the next point on
                applied = command(j)
            assert run.get("u[1]", "u[2]", "u[3]") == [float(x) for x in applied], j
        assert k_seen == n_steps - 1
    finally:
        run.close()


@pytest.mark.slow
def test_jittered_poor_sampling_comes_close_to_our_master(tmp_path):
    """paper_poor_sampling as shipped (jitter 0.3 s) without its disturbances, 160 s (through the first set-point
    step), PID: the system at te/16 stays within 0.01 m3/h of our master (measured 0.0064 over 1200 s,
    benchmarks/channel_jitter.py), far closer than our master without the jitter (0.077); set-points and
    anomalies are our master's exactly."""
    sc = load_scenario("paper_poor_sampling").replace(disturbances=(), duration_s=160.0)
    system = export_system(sc, "pid", tmp_path / "system")
    assert system.spec.comm_step_s == 1 / 16
    conns = {(c.start_component, c.start, c.end_component, c.end) for c in system.spec.connections}
    assert (CONTROLLER, "u[1]", CHANNEL, "u_in[1]") in conns and (CHANNEL, "u[1]", PLANT, "beta[1]") in conns
    ours = run_scenario(sc, ["pid"], fmu=None, io_delay_samples=1)[0].table
    still = sc.replace(anomalies=dataclasses.replace(sc.anomalies, jitter_s=0.0))
    base = run_scenario(still, ["pid"], fmu=None, io_delay_samples=1)[0].table
    no_jitter = np.max(np.abs(base[Q].to_numpy() - ours[Q].to_numpy()))
    for engine in ("libcosim",):  # Ecos gives the same figures (benchmarks/channel_jitter.py)
        if engine_available(engine):
            pytest.skip(engine_available(engine))
        res = run_exported(sc, engine, system).table
        worst = np.max(np.abs(res[Q].to_numpy() - ours[Q].to_numpy()))
        assert worst < 0.01 and worst < no_jitter / 5, (engine, worst, no_jitter)
        assert np.max(np.abs(res["time"] - ours["time"])) <= system.spec.comm_step_s / 2  # the nearest points
        anom = [c for c in ours.columns if c.startswith("anom.")]
        assert (res[anom].to_numpy() == ours[anom].to_numpy()).all()
        assert (res[["r[1]", "r[2]", "r[3]"]].to_numpy() == ours[["r[1]", "r[2]", "r[3]"]].to_numpy()).all()


def test_fmi_doc_table_of_the_channel_is_generated_from_the_code():
    import re
    from pathlib import Path

    from cosim.engines.channel_fmu import markdown_table

    doc = (Path(__file__).resolve().parents[1] / "docs" / "FMI.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- table channel: [^>]*-->\n(.*?)<!-- end of table channel -->", doc, re.S)
    assert m is not None and m.group(1) == markdown_table()


def test_jittered_source_signals_by_hand():
    """With jitter the source's signals are our master's at t'_k (the set-points, and each disturbance offset
    v(t'_k) - P from DisturbanceSchedule), changing at the communication point nearest t'_k, where the channel
    takes sample k and hands on the command; without jitter they change at k te."""
    from cosim.engines.source_fmu import setpoint_table, source_signals
    from cosim.master import DisturbanceSchedule
    from cosim.plant import plant_parameters

    sc = load_scenario("paper_poor_sampling")
    h = channel_comm_step(sc.te_s, sc.anomalies.jitter_s)
    inj = AnomalyInjector(sc.anomalies, 3, sc.te_s, sc.n_steps, sc.seed)
    times = [inj.time(k) for k in range(sc.n_steps)]
    points = [int(np.floor(t / h + 0.5)) for t in times]
    system = plant_parameters(sc.plant, sc.initial_openings, sc.te_s / 10.0)
    ref = DisturbanceSchedule(sc.disturbances, {p: system[p] for p in ("b[2]", "pump_H0")})
    per_sample = {"d_b[2]": [], "d_pump_H0": [], "r[2]": []}
    for t in times:
        ref.changes_at(t)
        per_sample["d_b[2]"].append(ref.values["b[2]"] - system["b[2]"])
        per_sample["d_pump_H0"].append(ref.values["pump_H0"] - system["pump_H0"])
        per_sample["r[2]"].append(float(sc.setpoints_at(t)[1]))
    signals = {s.name: s for s in source_signals(sc, h)}
    for name, values in per_sample.items():
        changes = [k for k in range(sc.n_steps) if k == 0 or values[k] != values[k - 1]]
        assert signals[name].change_samples == tuple(points[k] for k in changes), name
        assert signals[name].values == tuple(values[k] for k in changes), name
    assert len(signals["d_pump_H0"].change_samples) > 10  # the ramp, one change per sample
    assert any(j % 16 for j in signals["d_pump_H0"].change_samples)  # off the te grid
    table = setpoint_table(sc, h)
    assert table["te_s"] == h and table["n_samples"] == 1200 * 16
    still = sc.replace(anomalies=dataclasses.replace(sc.anomalies, jitter_s=0.0))
    assert source_signals(still, 0.5) == source_signals(still)  # no jitter: at k te, counted in samples


def test_jittered_channel_state_and_command_boundary(jittered):
    """With jitter the state holds the next command instant too (save, run, restore, run: bit for bit), and a
    command outside [0, 1] is refused by name."""
    sc, fmu = jittered
    h = channel_comm_step(sc.te_s, sc.anomalies.jitter_s)
    run = FmuRun(fmu, parameters={f"u_in[{i + 1}]": 0.0 for i in range(3)})

    def stepped(j0, j1):
        out = []
        for j in range(j0, j1):
            run.set(**{f"q_in[{i + 1}]": 1.0 + 0.01 * j for i in range(3)})
            run.set(**{f"u_in[{i + 1}]": (0.013 * j * (i + 1)) % 1.0 for i in range(3)})
            assert run.step(j * h, h) == 0
            out.append(run.get("y[1]", "u[1]", "u[2]", "u[3]", "sample", "jitter_s"))
        return out

    try:
        stepped(0, 100)
        blob = run.fmu.serializeFMUstate(run.fmu.getFMUstate())
        first = stepped(100, 400)
        run.fmu.setFMUstate(run.fmu.deSerializeFMUstate(blob))
        assert stepped(100, 400) == first
        assert len({row[1] for row in first}) > 10  # the commands changed at the jittered instants
        run.set(**{"u_in[2]": 1.5})
        assert run.step(400 * h, h) == 2
        assert any("u_in[2]" in m and "[0, 1]" in m for _, m in run.logs)
    finally:
        run.close()
