"""``waterflood export``: the closed loop as FMUs, OspSystemStructure.xml and an SSP archive that describe one
system; the set-point source FMU with the disturbances as signals."""

from __future__ import annotations

import dataclasses
import json
import re
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from cosim.cli import main
from cosim.engines import check_exportable, export_system
from cosim.engines.source_fmu import build_setpoint_fmu, source_signals
from cosim.exceptions import CosimError
from cosim.scenario import load_scenario

pytestmark = pytest.mark.fmu

OSP = "{http://opensimulationplatform.com/MSMI/OSPSystemStructure}"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """``waterflood export paper_flow_control --controller mpc`` (through the command line)."""
    out = tmp_path_factory.mktemp("export") / "mpc"
    assert main(["export", "paper_flow_control", "--controller", "mpc", "--out", str(out)]) == 0
    return out


def test_folder_layout(exported):
    names = sorted(p.name for p in exported.iterdir())
    assert names == sorted(
        [
            "LayeredInjectionWell.fmu",
            "MPCController.fmu",
            "WaterfloodSetpoints.fmu",
            "OspSystemStructure.xml",
            "paper_flow_control_mpc.ssp",
            "waterflood_system.json",
        ]
    )
    manifest = json.loads((exported / "waterflood_system.json").read_text(encoding="utf-8"))
    assert sorted(manifest["files"]) == names
    assert (manifest["controller"], manifest["te_s"], manifest["stop_s"]) == ("mpc", 1.0, 1200.0)
    assert manifest["disturbed_parameters"] == ["b[2]", "pump_H0"]
    with zipfile.ZipFile(exported / "paper_flow_control_mpc.ssp") as z:
        assert sorted(z.namelist()) == sorted(
            [
                "SystemStructure.ssd",
                "resources/LayeredInjectionWell.fmu",
                "resources/MPCController.fmu",
                "resources/WaterfloodSetpoints.fmu",
            ]
        )
        for name in ("LayeredInjectionWell.fmu", "MPCController.fmu", "WaterfloodSetpoints.fmu"):
            assert z.read(f"resources/{name}") == (exported / name).read_bytes()


def test_exported_files_are_statically_clean(exported):
    """Exact initial dependencies, finite values, the OpenModelica annotation, no loop at initialisation."""
    from fmi_static import fmu_problems, osp_problems, ssp_problems

    problems = ssp_problems(exported / "paper_flow_control_mpc.ssp", te_s=1.0)
    problems += osp_problems(exported / "OspSystemStructure.xml")
    problems += [p for f in sorted(exported.glob("*.fmu")) for p in fmu_problems(f)]
    assert problems == []
    ssd = zipfile.ZipFile(exported / "paper_flow_control_mpc.ssp").read("SystemStructure.ssd").decode()
    assert 'value="1e+300"' in ssd  # the MPC's soft limits are off: the finite stand-in for INF


def test_osp_file_opens_in_libcosim_and_runs(exported):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_osp_config_file(str(exported / "OspSystemStructure.xml"))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    idx = {name: ex.slave_index_from_instance_name(name) for name in ("well", "controller", "setpoints")}
    vr = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for n, i in idx.items()}
    for _ in range(5):
        assert ex.step(1)
    q = obs.last_real_values(idx["well"], [vr["well"][f"q[{i}]"] for i in (1, 2, 3)])
    y = obs.last_real_values(idx["controller"], [vr["controller"][f"y[{i}]"] for i in (1, 2, 3)])
    r = obs.last_real_values(idx["controller"], [vr["controller"][f"r[{i}]"] for i in (1, 2, 3)])
    samples = obs.last_real_values(idx["controller"], [vr["controller"]["samples"]])
    assert np.all(np.isfinite(q)) and min(q) > 0 and samples == [5.0]
    assert r == [2.0, 1.5, 3.0]  # the set-point FMU's outputs reached the controller
    assert np.all(np.isfinite(y)) and min(y) > 0
    ex.stop()


def _osp_system(path):
    root = ET.parse(path).getroot()
    comps = {}
    for sim in root.iter(f"{OSP}Simulator"):
        values = {}
        for iv in sim.iter(f"{OSP}InitialValue"):
            (el,) = list(iv)
            values[iv.get("variable")] = int(el.get("value")) if el.tag.endswith("Integer") else float(el.get("value"))
        comps[sim.get("name")] = (sim.get("source"), values, float(sim.get("stepSize")))
    conns = sorted(
        tuple((v.get("simulator"), v.get("name")) for v in vc.iter(f"{OSP}Variable"))
        for vc in root.iter(f"{OSP}VariableConnection")
    )
    return comps, conns, float(root.find(f"{OSP}BaseStepSize").text), float(root.find(f"{OSP}EndTime").text)


def test_osp_and_ssp_describe_the_same_system(exported):
    from fmpy.ssp.ssd import read_ssd  # validates SystemStructure.ssd against the SSP 1.0 schema

    comps, conns, step, end = _osp_system(exported / "OspSystemStructure.xml")
    assert (step, end) == (1.0, 1200.0)
    ssd = read_ssd(str(exported / "paper_flow_control_mpc.ssp"))
    ssd_comps = {}
    for c in ssd.system.elements:
        values = {}
        for b in c.parameterBindings:
            for ps in b.parameterValues:
                values.update(
                    {p.name: (int(p.value) if p.type == "Integer" else float(p.value)) for p in ps.parameters}
                )
        ssd_comps[c.name] = (c.source.removeprefix("resources/"), values)
    assert {k: (v[0], v[1]) for k, v in comps.items()} == ssd_comps
    ssd_conns = sorted(
        ((k.startElement, k.startConnector), (k.endElement, k.endConnector)) for k in ssd.system.connections
    )
    assert conns == ssd_conns
    expected = [(("well", f"q[{i}]"), ("controller", f"y[{i}]")) for i in (1, 2, 3)]
    expected += [(("controller", f"u[{i}]"), ("well", f"beta[{i}]")) for i in (1, 2, 3)]
    expected += [(("setpoints", f"r[{i}]"), ("controller", f"r[{i}]")) for i in (1, 2, 3)]
    expected += [(("setpoints", d), ("well", d)) for d in ("d_b[2]", "d_pump_H0")]  # the disturbances
    assert conns == sorted(expected)
    # the scenario's plant at rest at its initial openings, and the controller's settings
    plant = comps["well"][1]
    sc = load_scenario("paper_flow_control")
    assert [plant[f"beta_act0[{i}]"] for i in (1, 2, 3)] == [0.0, 0.0, 0.0] == [plant[f"beta[{i}]"] for i in (1, 2, 3)]
    assert plant["beta0"] == 1.0 and plant["k[1]"] == sc.plant.k_MPa_per_m3h[0]
    ctrl = comps["controller"][1]
    assert ctrl["mpc.prediction_horizon"] == 25 and ctrl["mpc.q_weight[3]"] == 0.5 and ctrl["u_start[2]"] == 0.0
    assert ctrl["mpc.y_max[1]"] == 1e300  # no soft limit: the finite stand-in for INF (FMI_INF)


def test_disturbance_signals_are_the_scenario_s_by_hand(exported, fmu_run):
    """The source's offsets of paper_flow_control against a hand calculation: the pump head ramp and the step of
    b[2]; P + d is the master's value exactly (Sterbenz: v / P in [1/2, 2]); the FMU outputs them."""
    sc = load_scenario("paper_flow_control")
    signals = {s.name: s for s in source_signals(sc)}
    assert list(signals) == ["r[1]", "r[2]", "r[3]", "beta0", "d_b[2]", "d_pump_H0"]
    h0, b2 = 700.0, sc.plant.b_MPa[1]
    assert signals["d_pump_H0"].unit == "m" and signals["d_b[2]"].unit == "MPa"
    # pump_H0 700 m loses 7.15 % from 450 s over 11.95 s, sampled at 451 .. 461 s, the end value from 462 s on
    ramp = [700.0 * (1 + (0.9285 - 1) * (t - 450.0) / 11.95) for t in range(451, 462)] + [700.0 * 0.9285]
    d = signals["d_pump_H0"]
    assert d.change_samples == (0, *range(451, 463)) and d.values[0] == 0.0
    assert np.allclose([h0 + x for x in d.values[1:]], ramp, rtol=1e-14, atol=0.0)
    assert signals["d_b[2]"].change_samples == (0, 550) and signals["d_b[2]"].values == (0.0, 2.25 - b2)
    assert b2 + (2.25 - b2) == 2.25
    run = fmu_run(path=exported / "WaterfloodSetpoints.fmu", name="dist")
    seen = {}
    for k in range(600):
        seen[k] = run.get("d_pump_H0", "d_b[2]")
        assert run.step(float(k), 1.0) == 0
    assert seen[450] == [0.0, 0.0] and seen[451][0] == d.values[1] and seen[470] == [d.values[-1], 0.0]
    assert seen[549][1] == 0.0 and seen[550][1] == 2.25 - b2 == seen[599][1]


def test_setpoint_fmu_gives_the_scenario_s_setpoints(tmp_path, fmu_run):
    """Validate clean; the scenario's set-points at its sampling instants, held between them; two set-point FMUs
    of two scenarios in one process (their own module names) keep their own values."""
    from fmpy.validation import validate_fmu

    from fmu_plant.fmi import fmu_module_names

    mismatch = load_scenario("paper_model_mismatch")
    flow = load_scenario("paper_flow_control")
    a = build_setpoint_fmu(mismatch, tmp_path / "a")
    b = build_setpoint_fmu(flow, tmp_path / "b")
    assert validate_fmu(str(a)) == [] and validate_fmu(str(b)) == []
    assert fmu_module_names(a) != fmu_module_names(b)
    ra, rb = fmu_run(path=a, name="a"), fmu_run(path=b, name="b")
    names = ["r[1]", "r[2]", "r[3]"]
    for k in range(1200):
        t = float(k)
        assert ra.get(*names) == list(mismatch.setpoints_at(t)), t
        assert rb.get(*names) == list(flow.setpoints_at(t)), t
        assert ra.step(t, 0.5) == 0 and ra.get(*names) == list(mismatch.setpoints_at(t))  # held
        assert ra.step(t + 0.5, 0.5) == 0 and rb.step(t, 1.0) == 0
    assert ra.get(*names) == list(mismatch.setpoints_at(1199.0))  # held after the last sample


def test_setpoint_fmu_boundary(tmp_path, fmu_run):
    """Bad steps are discarded with a message, an output cannot be set, the FMU state restores."""
    sc = load_scenario("paper_model_mismatch")
    run = fmu_run(path=build_setpoint_fmu(sc, tmp_path), name="sp")
    names = ["r[1]", "r[2]", "r[3]"]
    for k in range(600):
        assert run.step(float(k), 1.0) == 0
    state = run.fmu.getFMUstate()
    blob = run.fmu.serializeFMUstate(state)
    for k in range(600, 700):
        assert run.step(float(k), 1.0) == 0
    after = run.get(*names)
    assert after == list(sc.setpoints_at(700.0)) != list(sc.setpoints_at(600.0))
    run.fmu.setFMUstate(run.fmu.deSerializeFMUstate(blob))
    assert run.get(*names) == list(sc.setpoints_at(600.0))
    run.fmu.setFMUstate(state)
    run.fmu.freeFMUstate(state)
    assert run.step(600.0, 1.0) == 0 and run.get(*names) == list(sc.setpoints_at(601.0))
    assert run.step(600.0, 1.0) == 2  # does not continue the previous step
    assert any(s == 2 and "does not continue the previous step" in m for s, m in run.logs), run.logs[-3:]
    assert run.step(601.0, -1.0) == 2 and run.step(601.0, 1.0) == 0
    run.set(**{"r[1]": 5.0})
    assert any(s == 3 and "r[1] is an output and cannot be set" in m for s, m in run.logs)
    assert run.step(602.0, 1.0) == 2  # the refused call is reported by the next doStep
    assert run.step(602.0, 1.0) == 0 and run.get(*names) == list(sc.setpoints_at(603.0))


def test_ground_valve_schedule_travels_in_the_system(tmp_path, fmu_run):
    """A wave-code download (the ground valve's schedule) is an output of the source FMU wired to the plant's
    ``beta0`` in both system files; the FMU gives the scenario's opening at every sampling instant."""
    from fmi_static import ssp_problems

    sc = load_scenario("paper_wavecode")
    assert sc.ground_valve_changes and not sc.anomalies.any
    system = export_system(sc, "pid", tmp_path / "wave")
    link = (("setpoints", "beta0"), ("well", "beta0"))
    assert link in _osp_system(system.folder / "OspSystemStructure.xml")[1]
    with zipfile.ZipFile(system.folder / "paper_wavecode_pid.ssp") as z:
        ssd = ET.fromstring(z.read("SystemStructure.ssd"))
    ns = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
    ssd_links = {((c.get("startElement"), c.get("startConnector")), (c.get("endElement"), c.get("endConnector")))
                 for c in ssd.iter(f"{ns}Connection")}  # fmt: skip
    assert link in ssd_links
    assert ssp_problems(system.folder / "paper_wavecode_pid.ssp", te_s=sc.te_s) == []
    run = fmu_run(path=system.folder / "WaterfloodSetpoints.fmu", name="wave")
    seen = []
    for k in range(sc.n_steps):
        t = k * sc.te_s
        seen.append(run.get("beta0")[0])
        assert seen[-1] == sc.ground_valve_at(t), t
        assert run.step(t, sc.te_s) == 0
    assert sorted(set(seen)) == [0.8, 1.0]  # the download pulses the valve between 80 % and 100 %


def test_a_constant_ground_valve_stays_a_start_value(exported):
    """Without a schedule ``well.beta0`` is not connected: fmpy's SSP master would start it at 0 (closed)."""
    comps, conns, _, _ = _osp_system(exported / "OspSystemStructure.xml")
    assert not any(end == ("well", "beta0") for _, end in conns) and comps["well"][1]["beta0"] == 1.0


def test_what_cannot_be_exported(tmp_path):
    poor = load_scenario("paper_poor_sampling")
    poor = poor.replace(anomalies=dataclasses.replace(poor.anomalies, jitter_s=0.4999))  # no step holds it
    with pytest.raises(CosimError, match=r"anomalies\.jitter_s = 0\.4999 s is too close to te/2"):
        check_exportable(poor, "pid")
    with pytest.raises(CosimError, match="controller kind must be one of"):
        check_exportable(load_scenario("paper_flow_control"), "lqr")
    with pytest.raises(CosimError, match="jitter_s"):
        export_system(poor, "pid", tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_a_new_export_replaces_the_old_one(tmp_path):
    sc = load_scenario("paper_flow_control").replace(duration_s=20.0)
    out = tmp_path / "sys"
    export_system(sc, "pid", out)
    assert (out / "PIDController.fmu").is_file()
    export_system(sc, "mpc", out)
    names = sorted(p.name for p in out.iterdir())
    assert "PIDController.fmu" not in names and "MPCController.fmu" in names
    assert "paper_flow_control_pid.ssp" not in names and "paper_flow_control_mpc.ssp" in names


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["paper_flow_control", "--controller", "pid", "--weights", "0.5,0.5,0.5"], r"--weights sets the fusion"),
        (["paper_flow_control", "--controller", "fusion", "--weights", "0.5,2,0.5"], r"--weights values must be in"),
        (["paper_flow_control", "--controller", "pid", "--duration", "10.5"], r"--duration must be a whole number"),
        (["paper_flow_control", "--controller", "pid", "--controller-fmu", "none.fmu"], r"no such file"),
        (["paper_flow_control", "--controller", "lqr"], r"argument --controller: invalid choice"),
    ],
)
def test_export_cli_errors(tmp_path, capsys, args, message):
    assert main(["export", *args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("waterflood: error: ") and len(err.splitlines()) == 1
    assert re.search(message, err), err
    assert not (tmp_path / "out").exists()


def test_fmi_doc_tables_are_generated_from_the_code():
    from pathlib import Path

    from controllers.fmu_variables import markdown_table as controller_table
    from cosim.engines.source_fmu import markdown_table as setpoint_table
    from fmu_plant.variables import markdown_table as plant_table

    doc = (Path(__file__).resolve().parents[1] / "docs" / "FMI.md").read_text(encoding="utf-8")
    tables = {"plant": plant_table(), "setpoints": setpoint_table()}
    tables |= {kind: controller_table(kind) for kind in ("pid", "mpc", "cascade", "fusion")}
    for tag, table in tables.items():
        m = re.search(rf"<!-- table {tag}: [^>]*-->\n(.*?)<!-- end of table {tag} -->", doc, re.S)
        assert m is not None, f"docs/FMI.md has no table {tag}"
        assert m.group(1) == table, f"docs/FMI.md: table {tag} is stale"


def test_engine_availability_is_told_in_one_line(monkeypatch):
    import cosim.engines as engines

    assert engines.engine_available("libcosim") is None and engines.engine_available("ecos") is None
    assert "unknown engine 'ode45'" in engines.engine_available("ode45")
    monkeypatch.setattr(engines, "find_spec", lambda name: None)
    assert engines.engine_available("ecos") == (
        "the ecos engine needs the Python package ecospy: pip install 'waterflood-cosim[ecos]'"
    )
    with pytest.raises(CosimError, match=r"pip install 'waterflood-cosim\[libcosim\]'"):
        engines.run_engine(load_scenario("paper_flow_control"), "libcosim", ["pid"])
