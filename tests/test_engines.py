"""The exported closed loop in masters that are not ours: libcosim, fmpy's SSP master and Ecos, against our
master with ``io_delay_samples = 1`` on ``paper_flow_control`` (no anomalies), for each of the four controllers.

The disturbances travel in the system (the set-point source's ``d_<parameter>`` outputs wired to the plant's
offset inputs): no master sets a value between steps, and fmpy's plain ``simulate_ssp`` finds them too."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from controllers.factory import build_controller
from cosim.cli import main
from cosim.design import controller_config, design_model, fusion_weights
from cosim.engines import export_system, run_exported
from cosim.master import run_controller, run_scenario
from cosim.plant import InProcessPlant
from cosim.results import describe_column
from cosim.scenario import load_scenario

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

KINDS = ("pid", "mpc", "cascade", "fusion")
Q = ["q[1]", "q[2]", "q[3]"]
#: from here on fmpy's start-up difference (its first step sees every input at 0) is below 1e-6 m3/h for every
#: controller (measured: the fusion's is the slowest to decay, below 1e-6 from about 630 s)
SSP_AGREES_FROM_S = 800.0


class FirstSampleSeesZeros:
    """fmpy's SSP master in our master: every connector is 0.0 until the first step has run, so the controller's
    first sample gets y = r = 0 (the plant's first openings are 0 as well: the scenario's initial openings)."""

    def __init__(self, ctrl) -> None:
        self.ctrl = ctrl
        self.k = 0

    def reset(self, u0, y0) -> None:
        self.ctrl.reset(u0, y0)

    def step(self, t, y, r):
        if self.k == 0:
            y, r = np.zeros_like(y), np.zeros_like(r)
        self.k += 1
        return self.ctrl.step(t, y, r)

    def observe_applied(self, u) -> None:
        self.ctrl.observe_applied(u)

    @property
    def info(self):
        return self.ctrl.info


@pytest.fixture(scope="module")
def scenario():
    sc = load_scenario("paper_flow_control")
    assert not sc.anomalies.any and sc.initial_openings == (0.0, 0.0, 0.0)
    return sc


@pytest.fixture(scope="module")
def systems(scenario, tmp_path_factory):
    return {kind: export_system(scenario, kind, tmp_path_factory.mktemp(kind)) for kind in KINDS}


@pytest.fixture(scope="module")
def ours(scenario):
    """Our master, in-process plant and controller, with the fixed-step FMI master's coupling."""
    return {kind: run_scenario(scenario, [kind], fmu=None, io_delay_samples=1)[0].table for kind in KINDS}


def _worst(a: pd.DataFrame, b: pd.DataFrame, cols, rows=slice(None)) -> float:
    return float(np.max(np.abs(a[cols].to_numpy()[rows] - b[cols].to_numpy()[rows])))


@pytest.mark.parametrize("engine", ["libcosim", "ecos"])
@pytest.mark.parametrize("kind", KINDS)
def test_engine_agrees_with_our_master_at_io_delay_1(scenario, systems, ours, engine, kind):
    res = run_exported(scenario, engine, systems[kind])
    ref = ours[kind]
    assert res.controller == kind and res.io_delay_samples == 1 and len(res.table) == scenario.n_steps
    worst = _worst(res.table, ref, Q)
    assert worst <= 1e-6, f"{engine} {kind}: layer flows differ from ours by {worst:.3g} m3/h"
    # every recorded column is our master's (the disturbed parameters, the commands, the internals)
    common = [c for c in ref.columns if c in res.table.columns and not describe_column(c).wall_clock]
    diff = {c: float(np.nanmax(np.abs(res.table[c] - ref[c]))) for c in common}
    assert max(diff.values()) <= 1e-9, sorted(diff.items(), key=lambda x: -x[1])[:3]
    assert {c for c in res.table.columns if c not in ref.columns} == {"ctrl.samples"}
    assert res.table["par.pump_H0"].iloc[450] == 700.0 and res.table["par.pump_H0"].iloc[451] < 700.0
    assert res.table["par.b[2]"].iloc[549] == 2.07 and res.table["par.b[2]"].iloc[550] == 2.25
    assert res.meta["engine"]["name"] == engine


@pytest.mark.parametrize("kind", KINDS)
def test_fmpy_ssp_master(scenario, systems, ours, kind):
    """fmpy's SSP master starts every connector at 0: exactly our master whose controller's first sample gets
    y = r = 0; after the start-up transient has decayed it agrees with our master to 1e-6."""
    res = run_exported(scenario, "ssp", systems[kind])
    t = res.table
    assert t[["y_meas[1]", "y_meas[2]", "y_meas[3]"]].iloc[0].tolist() == [0.0, 0.0, 0.0]
    assert t[["r[1]", "r[2]", "r[3]"]].iloc[0].tolist() == list(scenario.setpoints_at(0.0))
    model = design_model(scenario)
    fw = fusion_weights(scenario, None, model) if kind == "fusion" else None
    ctrl = build_controller(kind, model, controller_config(scenario, None if fw is None else fw.weights))
    emulated = run_controller(
        scenario, kind, InProcessPlant(scenario.plant), controller=FirstSampleSeesZeros(ctrl), io_delay_samples=1
    ).table
    assert _worst(t, emulated, Q) <= 1e-9
    assert _worst(t, emulated, ["u[1]", "u[2]", "u[3]", "u_cmd[1]", "u_cmd[2]", "u_cmd[3]"]) <= 1e-9
    start = round(SSP_AGREES_FROM_S / scenario.te_s)
    late = _worst(t, ours[kind], Q, slice(start, None))
    assert late <= 1e-6, f"fmpy {kind}: flows differ from ours by {late:.3g} m3/h after {SSP_AGREES_FROM_S:g} s"
    assert _worst(t, ours[kind], Q, slice(0, 50)) > 1e-3  # the start-up difference is real (and explained)


@pytest.mark.parametrize("engine", ["libcosim", "ecos"])
def test_engine_runs_the_other_disturbed_scenario_as_our_master(engine, tmp_path):
    """paper_claims_variant (another well, another pump head ramp and b[2] step; cut after both): every column
    equal to our master's to 1e-9, the disturbed parameters included (P + d exactly the master's values)."""
    sc = load_scenario("paper_claims_variant").replace(duration_s=600.0)
    assert not sc.anomalies.any and any(d.ramp_s > 0 for d in sc.disturbances)
    system = export_system(sc, "pid", tmp_path / "claims")
    ref = run_scenario(sc, ["pid"], fmu=None, io_delay_samples=1)[0].table
    res = run_exported(sc, engine, system).table
    common = [c for c in ref.columns if c in res.columns and not describe_column(c).wall_clock]
    assert {"par.pump_H0", "par.b[2]"} <= set(common)
    diff = {c: float(np.nanmax(np.abs(res[c] - ref[c]))) for c in common}
    assert max(diff.values()) <= 1e-9, sorted(diff.items(), key=lambda x: -x[1])[:3]
    assert res["par.pump_H0"].tolist() == ref["par.pump_H0"].tolist()  # to the bit
    assert res["par.b[2]"].tolist() == ref["par.b[2]"].tolist()


#: fmpy's plain simulate_ssp with the PID: its zero-start transient is below 1e-9 m3/h from 325 s on (measured),
#: well before the first disturbance at 450 s
PLAIN_AGREES_FROM_S = 330.0


def test_plain_fmpy_simulate_ssp_finds_the_disturbance_response(scenario, systems, ours):
    """fmpy's ``simulate_ssp`` on the exported archive, nothing of ours around it (no parameter set, no wrapper):
    the layer flows leave those of an undisturbed run at 451 s by what our master's disturbances give, and equal
    our master's once fmpy's zero-start transient has decayed (from PLAIN_AGREES_FROM_S on)."""
    from fmpy.ssp.simulation import simulate_ssp

    system = systems["pid"]
    res = simulate_ssp(str(system.ssp), stop_time=scenario.duration_s - scenario.te_s / 2, step_size=scenario.te_s)
    got = np.column_stack([res[f"well.{q}"] for q in Q])[:-1]  # row k: after the step from t_k, q(t_{k+1})
    ref = ours["pid"][Q].to_numpy()[1:]
    calm = run_scenario(scenario.replace(disturbances=()), ["pid"], fmu=None, io_delay_samples=1)[0].table
    calm_q = calm[Q].to_numpy()[1:]
    t = np.arange(1, scenario.n_steps) * scenario.te_s  # the time of each row's flows
    late = t >= PLAIN_AGREES_FROM_S
    assert np.max(np.abs(got - ref)[late]) <= 1e-9
    assert np.max(np.abs(got - ref)[t < 50]) > 1e-3  # fmpy's start-up difference is real (and explained)
    expected = np.max(np.abs(ref - calm_q), axis=1)  # the response to the disturbances
    off = np.max(np.abs(got - calm_q), axis=1)
    assert np.max(off[late & (t <= 451.0)]) <= 1e-9  # the pump head ramp starts at 450 s, acts from 451 s
    assert expected.max() > 0.1 and np.max(np.abs(off - expected)[late]) <= 1e-9
    assert res["well.d_pump_H0"][451] < 0.0 and res["well.d_b[2]"][549] > 0.0  # the offsets reached the plant


@pytest.fixture(scope="module")
def wave(tmp_path_factory):
    """``paper_wavecode`` (a ground-valve download, no disturbances) exported with the MPC, and our master's run."""
    sc = load_scenario("paper_wavecode")
    assert sc.ground_valve_changes and not sc.anomalies.any
    ref = run_scenario(sc, ["mpc"], fmu=None, io_delay_samples=1)[0].table
    return sc, export_system(sc, "mpc", tmp_path_factory.mktemp("wave")), ref


@pytest.mark.parametrize("engine", ["libcosim", "ecos"])
def test_engine_runs_the_ground_valve_download_as_our_master(wave, engine):
    """The download travels in the system (the source FMU's ``beta0``); no value is set between steps."""
    sc, system, ref = wave
    assert not any(c.end.startswith("d_") for c in system.spec.connections)  # no disturbances in this scenario
    res = run_exported(sc, engine, system).table
    common = [c for c in ref.columns if c in res.columns and not describe_column(c).wall_clock]
    assert {"beta0", "wh.Q", "wh.P0", "dh.P"} <= set(common)  # the valve and what the link's sensors measured
    assert [c for c in ref.columns if c not in res.columns] == ["ctrl.qp_solve_us"]  # a wall-clock column
    assert all(np.array_equal(np.isnan(res[c]), np.isnan(ref[c])) for c in common)
    diff = {c: float(np.nanmax(np.abs(res[c] - ref[c]))) for c in common}
    assert max(diff.values()) <= 1e-9, sorted(diff.items(), key=lambda x: -x[1])[:3]
    assert sorted(set(res["beta0"])) == [0.8, 1.0]


def test_fmpy_ssp_master_runs_the_ground_valve_download(wave):
    """fmpy starts the connected ``beta0`` at 0 in its first step (closed); from 200 s on it agrees to 1e-6
    (measured: the last sample off by more than 1e-6 m3/h is at 145 s)."""
    sc, system, ref = wave
    t = run_exported(sc, "ssp", system).table
    assert t["beta0"].iloc[0] == 0.0 and t["beta0"].iloc[1:].tolist() == ref["beta0"].iloc[1:].tolist()
    assert _worst(t, ref, Q, slice(200, None)) <= 1e-6


def test_cli_engine_run_writes_our_files(tmp_path, capsys):
    out_eng, out_ours = tmp_path / "libcosim", tmp_path / "ours"
    common = ["run", "paper_flow_control", "--controller", "cascade", "--duration", "60", "--no-progress"]
    assert main([*common, "--engine", "libcosim", "--out", str(out_eng)]) == 0, capsys.readouterr().err
    assert main([*common, "--in-process", "--io-delay-samples", "1", "--out", str(out_ours)]) == 0
    files = sorted(p.name for p in out_eng.iterdir())
    assert files == sorted(p.name for p in out_ours.iterdir())
    assert "fig11_12_layer_flows.png" in files and "table3.csv" in files
    a, b = pd.read_csv(out_eng / "results.csv"), pd.read_csv(out_ours / "results.csv")
    assert _worst(a, b, Q) <= 1e-9
    assert [c for c in a.columns if describe_column(c) is None] == []
    t3a, t3b = pd.read_csv(out_eng / "table3.csv"), pd.read_csv(out_ours / "table3.csv")
    assert t3a.equals(t3b)
    meta = json.loads((out_eng / "results.json").read_text(encoding="utf-8"))
    assert meta["engine"]["cascade"]["name"] == "libcosim" and meta["io_delay_samples"] == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["paper_flow_control", "--engine", "ssp", "--in-process"], "drop --fmu/--in-process"),
        (["paper_flow_control", "--engine", "libcosim", "--io-delay-samples", "0"], "cannot apply"),
        (["paper_flow_control", "--engine", "ode45"], "argument --engine: invalid choice"),
    ],
)
def test_cli_engine_errors(tmp_path, capsys, args, message):
    assert main(["run", *args, "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("waterflood: error: ") and message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r").exists()
