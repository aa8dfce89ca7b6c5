"""io_delay_samples: a command reaches the plant that many samples late (1: a fixed-step FMI master's coupling);
the disturbance schedule the master and the exported systems share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.factory import build_controller
from cosim.design import controller_config, design_model
from cosim.exceptions import MasterError, ScenarioError
from cosim.master import CommandDelay, DisturbanceSchedule, run_controller, run_scenario
from cosim.plant import InProcessPlant, output_names, plant_parameters
from cosim.scenario import Disturbance, load_scenario

Q = ["q[1]", "q[2]", "q[3]"]


@pytest.fixture(scope="module")
def short():
    return load_scenario("paper_flow_control").replace(duration_s=40.0)


def test_command_delay_shifts_by_whole_samples():
    u0 = [0.1, 0.2]
    cmds = [np.array([k, 10.0 + k]) for k in range(5)]
    d0, d1, d3 = CommandDelay(0, u0), CommandDelay(1, u0), CommandDelay(3, u0)
    out0 = [d0.push(c) for c in cmds]
    out1 = [d1.push(c) for c in cmds]
    out3 = [d3.push(c) for c in cmds]
    assert all(np.array_equal(a, c) for a, c in zip(out0, cmds, strict=True))
    assert np.array_equal(out1[0], u0) and all(np.array_equal(out1[k], cmds[k - 1]) for k in range(1, 5))
    assert all(np.array_equal(out3[k], u0) for k in range(3))
    assert np.array_equal(out3[3], cmds[0]) and np.array_equal(out3[4], cmds[1])


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1", None])
def test_command_delay_rejects_non_integers(bad):
    with pytest.raises(MasterError, match="io_delay_samples must be an integer >= 0"):
        CommandDelay(bad, [0.0])


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (-1, r"io_delay_samples must be an integer >= 0, got -1"),
        (0.5, r"io_delay_samples must be an integer >= 0, got 0\.5"),
        (True, r"io_delay_samples must be an integer >= 0, got True"),
        ("one", r"io_delay_samples must be an integer >= 0, got 'one'"),
    ],
)
def test_scenario_key_is_validated(short, value, message):
    with pytest.raises(ScenarioError, match=message):
        short.replace(io_delay_samples=value)


def test_scenario_key_is_read_from_the_file(tmp_path):
    src = load_scenario("paper_flow_control")
    text = Path(src.source).read_text(encoding="utf-8").replace("seed = 1\n", "seed = 1\nio_delay_samples = 2\n", 1)
    path = tmp_path / "delayed.toml"
    path.write_text(text.replace('well = "paper_3layer"', f'well = "{src.well_file}"'), encoding="utf-8")
    sc = load_scenario(path)
    assert sc.io_delay_samples == 2
    assert load_scenario("paper_flow_control").io_delay_samples == 0  # the default


def _manual_loop(sc, kind, delay):
    """A second implementation of the master's loop with an io delay (no anomalies, no disturbance)."""
    n = sc.n_layers
    model = design_model(sc)
    ctrl = build_controller(kind, model, controller_config(sc))
    plant = InProcessPlant(sc.plant)
    params = plant_parameters(sc.plant, sc.initial_openings, sc.te_s / 10)
    inputs = {f"beta[{i + 1}]": sc.initial_openings[i] for i in range(n)} | {"beta0": sc.ground_valve}
    plant.start(0.0, params, inputs)
    outs = output_names(n)
    qi = [outs.index(f"q[{i + 1}]") for i in range(n)]
    ai = [outs.index(f"beta_act[{i + 1}]") for i in range(n)]
    y = plant.get(outs)
    ctrl.reset(y[ai], y[qi])
    pipe = [np.array(sc.initial_openings, dtype=float)] * delay
    q, u_applied = [], []
    for k in range(sc.n_steps):
        t = k * sc.te_s
        y = plant.get(outs)
        cmd = ctrl.step(t, y[qi], sc.setpoints_at(t))
        ctrl.observe_applied(cmd)
        pipe.append(cmd)
        u = pipe.pop(0)
        plant.set_inputs(u, sc.ground_valve)
        q.append(y[qi])
        u_applied.append(u)
        plant.do_step(t, sc.te_s)
    plant.close()
    return np.array(q), np.array(u_applied)


@pytest.mark.parametrize(("kind", "delay"), [("pid", 1), ("mpc", 1), ("pid", 3)])
def test_master_with_io_delay_matches_a_hand_written_loop(short, kind, delay):
    res = run_scenario(short, [kind], fmu=None, io_delay_samples=delay)[0]
    q_ref, u_ref = _manual_loop(short, kind, delay)
    t = res.table
    assert np.max(np.abs(t[Q].to_numpy() - q_ref)) <= 1e-12
    assert np.max(np.abs(t[["u[1]", "u[2]", "u[3]"]].to_numpy() - u_ref)) <= 1e-12
    cmd = t[["u_cmd[1]", "u_cmd[2]", "u_cmd[3]"]].to_numpy()
    u = t[["u[1]", "u[2]", "u[3]"]].to_numpy()
    assert np.array_equal(u[delay:], cmd[:-delay])  # the command of sample k acts from sample k + delay
    assert np.array_equal(u[:delay], np.tile(short.initial_openings, (delay, 1)))
    assert res.io_delay_samples == delay


def test_no_delay_is_the_default_coupling(short):
    a = run_scenario(short, ["pid"], fmu=None)[0]
    b = run_scenario(short, ["pid"], fmu=None, io_delay_samples=0)[0]
    c = run_scenario(short.replace(io_delay_samples=1), ["pid"], fmu=None)[0]
    d = run_scenario(short, ["pid"], fmu=None, io_delay_samples=1)[0]
    assert a.table.equals(b.table) and "u_cmd[1]" not in a.table
    assert c.table.equals(d.table)
    assert np.max(np.abs(a.table[Q].to_numpy() - d.table[Q].to_numpy())) > 1e-3  # the delay matters


def test_run_controller_takes_a_built_controller(short):
    model = design_model(short)
    ctrl = build_controller("pid", model, controller_config(short))
    res = run_controller(short, "pid", InProcessPlant(short.plant), controller=ctrl)
    ref = run_scenario(short, ["pid"], fmu=None)[0]
    assert res.table.equals(ref.table)
    with pytest.raises(MasterError, match="with its kind"):
        run_controller(short, None, InProcessPlant(short.plant), controller=ctrl)


def test_disturbance_schedule_by_hand():
    """A ramp from t = 2.5 s over 2 s and a step at 4 s on another parameter, sampled every second."""
    ramp = Disturbance(t_s=2.5, parameter="pump_H0", scale=0.9, ramp_s=2.0)
    step = Disturbance(t_s=4.0, parameter="b[2]", value=3.0)
    later = Disturbance(t_s=6.0, parameter="pump_H0", value=500.0)
    sched = DisturbanceSchedule([later, step, ramp], {"pump_H0": 700.0, "b[2]": 2.0})
    got = {k: sched.changes_at(float(k)) for k in range(8)}
    # the ramp starts at the first sample at or after 2.5 s (t = 3): 700 + (630 - 700) (3 - 2.5) / 2 = 682.5
    assert got[0] == got[1] == got[2] == [] and got[7] == []
    assert got[3] == [("pump_H0", pytest.approx(682.5, rel=1e-15))]
    assert got[4] == [("pump_H0", pytest.approx(647.5, rel=1e-15)), ("b[2]", 3.0)]
    assert got[5] == [("pump_H0", pytest.approx(630.0, rel=1e-15))]
    assert got[6] == [("pump_H0", 500.0)]
    assert sched.values == {"b[2]": 3.0, "pump_H0": 500.0}
    with pytest.raises(MasterError, match=r"no start value for the disturbed parameter\(s\) \['b\[2\]'\]"):
        DisturbanceSchedule([step], {})
