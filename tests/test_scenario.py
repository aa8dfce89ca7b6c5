"""Scenario files: the shipped scenarios, set-point and disturbance semantics, and the bad-input table.

Bad scenarios are built by mutating one entry of a shipped scenario (parsed with ``tomllib``) and validating
it with ``scenario_from_dict`` against the repository's ``scenarios`` folder (so the relative well path
resolves to the real well file); file-level errors go through ``load_scenario`` on files in ``tmp_path``.
"""

from __future__ import annotations

import copy
import math
import re
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cosim.exceptions import ScenarioError
from cosim.scenario import (
    Anomalies,
    Disturbance,
    Mismatch,
    Outage,
    Outputs,
    Ramp,
    Scenario,
    SetpointSchedule,
    Square,
    Step,
    find_scenario,
    load_scenario,
    scenario_from_dict,
    shipped_scenarios,
)
from fmu_plant.params import DEFAULT_WELL_FILE, load_well

REPO = Path(__file__).resolve().parent.parent
SCENARIO_DIR = find_scenario("paper_flow_control").parent
SHIPPED = ("paper_flow_control", "paper_poor_sampling", "paper_model_mismatch")


# ---------------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------------
def _raw(name: str = "paper_flow_control") -> dict:
    """A fresh parsed copy of a shipped scenario file."""
    return tomllib.loads((SCENARIO_DIR / f"{name}.toml").read_text(encoding="utf-8"))


def _build(data: dict) -> Scenario:
    """Validate ``data`` as if it were ``scenarios/s.toml`` (the relative well path resolves to the real well)."""
    return scenario_from_dict(data, "s.toml", base_dir=SCENARIO_DIR)


@pytest.fixture(scope="module")
def shipped() -> dict[str, Scenario]:
    return {name: load_scenario(SCENARIO_DIR / f"{name}.toml") for name in SHIPPED}


def _set(*keys, value):
    """A mutation: ``data[k1][k2]...[kn] = value`` (missing tables on the way are created)."""

    def mutate(data):
        for k in keys[:-1]:
            data = data.setdefault(k, {}) if isinstance(k, str) else data[k]
        data[keys[-1]] = value

    return mutate


def _drop(*keys):
    """A mutation: ``del data[k1]...[kn]``."""

    def mutate(data):
        for k in keys[:-1]:
            data = data[k]
        del data[keys[-1]]

    return mutate


def _changes(*changes):
    """A mutation: replace the set-point changes of layer 1."""
    return _set("setpoints", 0, "changes", value=list(changes))


def _square(**over):
    """A valid square-wave change of layer 1, with some entries overridden."""
    return {"type": "square", "t_s": 400.0, "end_s": 800.0, "period_s": 100.0, "low": 1.0, "high": 2.0} | over


def _write_scenario(path: Path, well: str | Path, name: str = "paper_flow_control") -> Path:
    """Write a shipped scenario to ``path`` with its ``well = ...`` line pointing at ``well``."""
    text = (SCENARIO_DIR / f"{name}.toml").read_text(encoding="utf-8")
    old = 'well = "paper_3layer"'
    assert old in text
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text.replace(old, f"well = {str(well)!r}"), encoding="utf-8")
    return path


# ---------------------------------------------------------------------------------------------------
# 1. the shipped scenarios
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenario_common_values(shipped, name):
    s = shipped[name]
    assert s.name == name
    assert s.n_layers == 3
    assert s.te_s == 1.0
    assert s.duration_s == 1200.0
    assert s.n_steps == 1200
    assert s.well_file == str(DEFAULT_WELL_FILE)
    assert s.well == load_well(DEFAULT_WELL_FILE)
    assert s.ground_valve == 1.0
    assert s.controllers == ("pid", "mpc", "cascade", "fusion")
    assert s.fusion_weights == "optimal"
    assert s.controller_config.pid.kp_pct == (2.75, 3.00, 7.67)
    assert s.controller_config.pid.ti_s == (1.00, 0.77, 2.00)
    assert s.controller_config.mpc.prediction_horizon == 25
    assert s.controller_config.mpc.control_horizon == 1
    assert s.controller_config.mpc.r_weight == (5.7, 2.5, 7.0)
    assert s.outputs.dir == f"results/{name}"
    assert (s.outputs.csv, s.outputs.parquet, s.outputs.plots) == (True, True, True)
    assert s.raw == _raw(name)


@pytest.mark.parametrize(
    ("name", "seed"), [("paper_flow_control", 1), ("paper_poor_sampling", 13), ("paper_model_mismatch", 16)]
)
def test_shipped_seeds(shipped, name, seed):
    assert shipped[name].seed == seed


@pytest.mark.parametrize("name", ["paper_flow_control", "paper_poor_sampling"])
@pytest.mark.parametrize(
    ("t", "expected"),
    [
        (0.0, [2.0, 1.5, 3.0]),
        (149.0, [2.0, 1.5, 3.0]),
        (150.0, [1.0, 1.5, 3.0]),
        (299.0, [1.0, 1.5, 3.0]),
        (300.0, [1.0, 2.5, 3.7]),
        (1200.0, [1.0, 2.5, 3.7]),
    ],
)
def test_flow_control_setpoints(shipped, name, t, expected):
    sp = shipped[name].setpoints_at(t)
    assert isinstance(sp, np.ndarray)
    np.testing.assert_array_equal(sp, expected)


@pytest.mark.parametrize("name", ["paper_flow_control", "paper_poor_sampling"])
def test_flow_control_initial_state_and_disturbances(shipped, name):
    s = shipped[name]
    assert s.initial_openings == (0.0, 0.0, 0.0)
    assert s.setpoints[0] == SetpointSchedule(2.0, (Step(150.0, 1.0),))
    assert s.disturbances == (
        Disturbance(t_s=450.0, parameter="pump_H0", scale=0.9285, ramp_s=11.95),
        Disturbance(t_s=550.0, parameter="b[2]", value=2.25),
    )
    assert s.plant == s.well


@pytest.mark.parametrize(
    ("t", "expected"),
    [
        (0.0, [1.0, 1.5, 3.0]),
        (399.0, [1.0, 1.5, 3.0]),
        (400.0, [2.0, 1.5, 3.7]),  # both waves start high
        (499.0, [2.0, 1.5, 3.7]),
        (500.0, [1.0, 1.5, 3.0]),
        (600.0, [2.0, 1.5, 3.7]),
        (799.0, [1.0, 1.5, 3.0]),
        (800.0, [2.0, 1.5, 3.7]),  # layer 1: second wave, first = "low" (2.0), opposite to layer 3
        (899.0, [2.0, 1.5, 3.7]),
        (900.0, [2.5, 1.5, 3.0]),
        (1000.0, [2.0, 1.5, 3.7]),
        (1199.0, [2.5, 1.5, 3.0]),
        (1200.0, [1.0, 1.5, 3.0]),  # both waves over: back to the value before them
    ],
)
def test_model_mismatch_wave_codes(shipped, t, expected):
    np.testing.assert_array_equal(shipped["paper_model_mismatch"].setpoints_at(t), expected)


def test_model_mismatch_parsed(shipped):
    s = shipped["paper_model_mismatch"]
    assert s.initial_openings == s.well.beta_init == (0.35, 0.50, 0.50)  # openings = "well"
    assert s.disturbances == ()
    assert s.setpoints[1] == SetpointSchedule(1.5)
    assert s.setpoints[0].changes[1] == Square(800.0, 1200.0, 200.0, low=2.0, high=2.5, first="low")
    assert s.mismatch == Mismatch(
        gain=(0.7, 1.3, 1.6), injectivity=(1.3, 0.9, 1.3), delay=(3.0, 3.0, 3.0), dynamics=(1.5, 1.5, 1.5)
    )


def test_model_mismatch_reaches_the_plant(shipped):
    s = shipped["paper_model_mismatch"]
    w, p = s.well, s.plant
    gain, inj, dyn = (0.7, 1.3, 1.6), (1.3, 0.9, 1.3), 1.5
    assert p.tau_c_s == pytest.approx([3 * x for x in w.tau_c_s])
    assert p.nozzle_bore_m == pytest.approx([d * math.sqrt(g) for d, g in zip(w.nozzle_bore_m, gain, strict=True)])
    assert p.k_MPa_per_m3h == pytest.approx([k / f for k, f in zip(w.k_MPa_per_m3h, inj, strict=True)])
    assert p.act_m_s2 == pytest.approx([m * dyn**2 for m in w.act_m_s2])
    assert p.act_mu_s == pytest.approx([mu * dyn for mu in w.act_mu_s])
    # the rest of the plant is the design well, and the design well is the file's
    assert p.b_MPa == w.b_MPa
    assert p.act_eps == w.act_eps
    assert p.pump_H0_m == w.pump_H0_m
    assert w == load_well(DEFAULT_WELL_FILE)


def test_poor_sampling_anomalies(shipped):
    assert shipped["paper_poor_sampling"].anomalies == Anomalies(
        jitter_s=0.3,
        drop_probability=0.08,
        outages=(Outage(600.0, 20.0),),
        burst_probability=0.01,
        burst_length=6,
        delay_samples=0,
        noise_std=(0.02, 0.02, 0.02),  # a scalar is broadcast to every layer
        quantization=0.01,
    )


# ---------------------------------------------------------------------------------------------------
# the plant variant (paper_claims_variant on the well paper_3layer_r12)
# ---------------------------------------------------------------------------------------------------
def _openings_for(well, flows):
    """Openings in [0, 1] that give ``flows`` at steady state (bounded least squares), and the flow error."""
    from scipy.optimize import least_squares

    from fmu_plant.hydraulics import operating_point

    fit = least_squares(
        lambda b: operating_point(well, np.clip(b, 0.0, 1.0)).q - flows, well.beta_init, bounds=(0.0, 1.0), xtol=1e-12
    )
    return fit.x, float(np.max(np.abs(fit.fun)))


def test_claims_variant_is_the_flow_control_scenario_on_another_well():
    variant, base = _raw("paper_claims_variant"), _raw("paper_flow_control")
    differs = {"name", "description", "well", "disturbances", "outputs"}
    assert {k for k in variant if variant[k] != base.get(k)} | {k for k in base if k not in variant} == differs
    assert variant["well"] == "paper_3layer_r12"
    assert variant["outputs"] == {"dir": "results/paper_claims_variant"}
    s = load_scenario("paper_claims_variant")
    assert s.name == "paper_claims_variant" and s.n_steps == 1200 and s.fusion_weights == "optimal"
    # the same disturbance times and kinds, with the pump loss fitted on this well and a smaller 550 s rise
    assert s.disturbances == (
        Disturbance(t_s=450.0, parameter="pump_H0", scale=0.9287, ramp_s=12.28),
        Disturbance(t_s=550.0, parameter="b[2]", value=2.12),
    )
    assert s.plant == s.well


def test_claims_variant_well_changes_only_the_rangeability_the_bores_and_the_actuator():
    from fmu_plant.hydraulics import flow_sensitivity, operating_point

    w, base = load_well("paper_3layer_r12"), load_well(DEFAULT_WELL_FILE)
    changed = ("rangeability", "nozzle_bore_m", "act_m_s2", "act_mu_s", "name", "description")
    assert w == base.replace(**{f: getattr(w, f) for f in changed})  # every other field is the shipped well's
    assert w.nozzle_bore_m == (10.591e-3, 8.466e-3, 12.222e-3)
    assert w.rangeability == 12.0
    # the design check of the file's header: the Table 1 openings give the initial set-points ...
    np.testing.assert_allclose(operating_point(w).q, [2.0, 1.5, 3.0], rtol=1e-4)
    # ... with a flow gain 16 % below the shipped well's
    ratio = np.diag(flow_sensitivity(w)) / np.diag(flow_sensitivity(base))
    np.testing.assert_allclose(ratio, 0.84, atol=0.01)
    # the actuator is the documented fit: lag 8.8 s, zeta just inside the calibration's bound of 5
    assert w.act_mu_s == (8.8,) * 3 and w.act_eps == (1.0,) * 3 and w.tau_c_s == (0.176,) * 3
    zeta = 8.8 / (2.0 * math.sqrt(w.act_m_s2[0]))
    assert 4.999 < zeta <= 5.0, zeta


def test_claims_variant_setpoints_stay_reachable_after_both_disturbances():
    s = load_scenario("paper_claims_variant")
    w = s.well
    final = np.array([1.0, 2.5, 3.7])
    beta, err = _openings_for(w, final)
    assert err < 1e-6 and np.all((beta > 0.0) & (beta < 1.0)), (beta, err)
    after_pump = w.replace(pump_H0_m=w.pump_H0_m * 0.9287)
    beta, err = _openings_for(after_pump.replace(b_MPa=(w.b_MPa[0], 2.12, w.b_MPa[2])), final)
    assert err < 1e-6 and 0.98 < beta[1] < 0.99, (beta, err)
    # paper_flow_control's rise to 2.25 MPa would put 2.5 m^3/h out of this well's reach
    _, err = _openings_for(after_pump.replace(b_MPa=(w.b_MPa[0], 2.25, w.b_MPa[2])), final)
    assert err > 1e-3, err


def test_claims_variant_is_at_its_documented_pid_row_fit():
    from cosim import calibration as cal

    s = load_scenario("paper_claims_variant")
    theta = cal.current_parameters(s)
    assert theta["lag_s"] == 8.8 and theta["pump_scale"] == 0.9287 and theta["pump_ramp_s"] == 12.28
    res = cal.residuals(cal.pid_row(s, None, "all"))
    documented = {"sigma_p_q": 0.236, "sigma_p_H": -0.309, "t_s": -0.011, "sigma_d_q": 0.002, "sigma_d_H": -0.002}
    for key, value in documented.items():
        assert res[key] == pytest.approx(value, abs=0.003), (key, res[key])
    assert sum(v * v for v in res.values()) == pytest.approx(0.151, abs=0.001)


# ---------------------------------------------------------------------------------------------------
# well path resolution and defaults
# ---------------------------------------------------------------------------------------------------
def test_relative_well_path_is_relative_to_the_scenario_file(tmp_path):
    well = tmp_path / "wells" / "w.toml"
    well.parent.mkdir()
    shutil.copyfile(DEFAULT_WELL_FILE, well)
    s = load_scenario(_write_scenario(tmp_path / "scen" / "s.toml", "../wells/w.toml"))
    assert s.well_file == str(well.resolve())
    assert s.well == load_well(DEFAULT_WELL_FILE)
    assert s.source == str(tmp_path / "scen" / "s.toml")


def test_absolute_well_path(tmp_path):
    s = load_scenario(_write_scenario(tmp_path / "s.toml", DEFAULT_WELL_FILE))
    assert s.well_file == str(DEFAULT_WELL_FILE)
    assert s.n_steps == 1200


def test_relative_well_path_without_base_dir_is_relative_to_cwd(monkeypatch):
    monkeypatch.chdir(DEFAULT_WELL_FILE.parent.parent)
    data = _raw() | {"well": "wells/paper_3layer.toml"}
    assert scenario_from_dict(data, "s.toml").well_file == str(DEFAULT_WELL_FILE)


def test_minimal_scenario_defaults():
    data = {"well": "paper_3layer", "te_s": 0.5, "duration_s": 10.0, "setpoints": [{"initial": 1.0}] * 3}
    s = _build(data)
    assert s.name == "s"  # the stem of the source
    assert s.seed == 0
    assert s.n_steps == 20
    assert s.controllers == ("pid", "mpc", "cascade", "fusion")
    assert s.fusion_weights == "fixed"
    assert s.initial_openings == s.well.beta_init
    assert s.ground_valve == s.well.beta0_init
    assert s.disturbances == ()
    assert s.anomalies == Anomalies(noise_std=(0.0, 0.0, 0.0))
    assert s.mismatch == Mismatch(*([(1.0, 1.0, 1.0)] * 4))
    assert s.plant == s.well
    assert s.outputs.dir == "results/s"
    assert s.description == ""


def test_disturbances_sorted_by_time():
    data = _raw()
    data["disturbances"].reverse()
    assert [d.t_s for d in _build(data).disturbances] == [450.0, 550.0]


# ---------------------------------------------------------------------------------------------------
# 2. schedule semantics (hand computation)
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("schedule", "t", "expected"),
    [
        # step 2 -> 1 at 10 s
        (SetpointSchedule(2.0, (Step(10.0, 1.0),)), 9.999, 2.0),
        (SetpointSchedule(2.0, (Step(10.0, 1.0),)), 10.0, 1.0),
        (SetpointSchedule(2.0, (Step(10.0, 1.0),)), 1e6, 1.0),
        # ramp 1 -> 3 over 20 s from 10 s
        (SetpointSchedule(1.0, (Ramp(10.0, 20.0, 3.0),)), 5.0, 1.0),
        (SetpointSchedule(1.0, (Ramp(10.0, 20.0, 3.0),)), 10.0, 1.0),
        (SetpointSchedule(1.0, (Ramp(10.0, 20.0, 3.0),)), 15.0, 1.5),
        (SetpointSchedule(1.0, (Ramp(10.0, 20.0, 3.0),)), 20.0, 2.0),  # halfway
        (SetpointSchedule(1.0, (Ramp(10.0, 20.0, 3.0),)), 30.0, 3.0),
        (SetpointSchedule(1.0, (Ramp(10.0, 20.0, 3.0),)), 100.0, 3.0),
        # ramp down 4 -> 2 over 8 s
        (SetpointSchedule(4.0, (Ramp(0.0, 8.0, 2.0),)), 2.0, 3.5),
        # no changes
        (SetpointSchedule(1.5), 123.0, 1.5),
    ],
)
def test_step_and_ramp(schedule, t, expected):
    assert schedule.value(t) == pytest.approx(expected)


_WAVE_HIGH = Square(100.0, 400.0, 100.0, low=1.0, high=2.0, duty=0.3)
_WAVE_LOW = Square(100.0, 400.0, 100.0, low=1.0, high=2.0, duty=0.3, first="low")


@pytest.mark.parametrize(
    ("wave", "t", "expected"),
    [
        (_WAVE_HIGH, 99.0, 0.5),  # before the wave: the initial value
        (_WAVE_HIGH, 100.0, 2.0),  # each period starts high ...
        (_WAVE_HIGH, 129.0, 2.0),
        (_WAVE_HIGH, 130.0, 1.0),  # ... for 30 % of it
        (_WAVE_HIGH, 199.0, 1.0),
        (_WAVE_HIGH, 200.0, 2.0),
        (_WAVE_HIGH, 315.0, 2.0),
        (_WAVE_HIGH, 399.0, 1.0),
        (_WAVE_HIGH, 400.0, 0.5),  # after end_s: back to the value before it
        (_WAVE_HIGH, 1e4, 0.5),
        (_WAVE_LOW, 100.0, 1.0),  # first = "low": each period starts low for 30 % of it
        (_WAVE_LOW, 129.0, 1.0),
        (_WAVE_LOW, 130.0, 2.0),
        (_WAVE_LOW, 200.0, 1.0),
        (_WAVE_LOW, 399.0, 2.0),
        (_WAVE_LOW, 400.0, 0.5),
    ],
)
def test_square(wave, t, expected):
    assert SetpointSchedule(0.5, (wave,)).value(t) == expected


def test_square_default_duty_and_first():
    wave = Square(0.0, 100.0, 20.0, low=1.0, high=3.0)
    assert (wave.duty, wave.first) == (0.5, "high")
    schedule = SetpointSchedule(0.0, (wave,))
    assert [schedule.value(t) for t in (0.0, 9.0, 10.0, 19.0, 20.0, 99.0, 100.0)] == [3, 3, 1, 1, 3, 1, 0]


_SEQUENCE = SetpointSchedule(
    1.0,
    (
        Step(10.0, 2.0),
        Ramp(20.0, 10.0, 4.0),
        Square(40.0, 60.0, 10.0, low=0.0, high=5.0),
        Step(70.0, 0.5),
        Ramp(80.0, 4.0, 1.5),
    ),
)


@pytest.mark.parametrize(
    ("t", "expected"),
    [
        (0.0, 1.0),
        (10.0, 2.0),
        (19.0, 2.0),
        (25.0, 3.0),  # the ramp starts from the step's 2.0
        (30.0, 4.0),
        (39.0, 4.0),
        (40.0, 5.0),
        (45.0, 0.0),
        (50.0, 5.0),
        (59.0, 0.0),
        (60.0, 4.0),  # the wave is over: back to the ramp's 4.0
        (70.0, 0.5),
        (81.0, 0.75),  # the last ramp starts from the step's 0.5
        (84.0, 1.5),
        (500.0, 1.5),
    ],
)
def test_changes_in_sequence(t, expected):
    assert _SEQUENCE.value(t) == pytest.approx(expected)


def test_ramp_starting_during_a_ramp_is_linear_from_the_value_at_its_start():
    schedule = SetpointSchedule(0.0, (Ramp(0.0, 10.0, 10.0), Ramp(5.0, 10.0, 20.0)))
    assert schedule.value(5.0) == pytest.approx(5.0)
    # from 5.0 at 5 s to 20.0 at 15 s: 12.5 halfway
    assert schedule.value(10.0) == pytest.approx(12.5)


@pytest.mark.parametrize(
    ("disturbance", "start", "t", "expected"),
    [
        (Disturbance(450.0, "pump_H0", scale=0.9, ramp_s=10.0), 700.0, 450.0, 700.0),
        (Disturbance(450.0, "pump_H0", scale=0.9, ramp_s=10.0), 700.0, 455.0, 665.0),
        (Disturbance(450.0, "pump_H0", scale=0.9, ramp_s=10.0), 700.0, 460.0, 630.0),
        (Disturbance(450.0, "pump_H0", scale=0.9, ramp_s=10.0), 700.0, 1000.0, 630.0),
        (Disturbance(550.0, "b[2]", value=2.25), 2.07, 550.0, 2.25),  # at once
        (Disturbance(550.0, "b[2]", value=2.25), 2.07, 600.0, 2.25),
        (Disturbance(10.0, "b[1]", value=3.0, ramp_s=4.0), 1.0, 11.0, 1.5),
        (Disturbance(10.0, "b[1]", value=3.0, ramp_s=4.0), 1.0, 14.0, 3.0),
        (Disturbance(0.0, "pump_a", scale=2.0), 2.08, 0.0, 4.16),
    ],
)
def test_disturbance_value_at(disturbance, start, t, expected):
    assert disturbance.value_at(t, start) == pytest.approx(expected)


def test_disturbance_target():
    assert Disturbance(0.0, "pump_H0", scale=0.941).target(700.0) == pytest.approx(658.7)
    assert Disturbance(0.0, "b[2]", value=2.25).target(2.07) == 2.25


# ---------------------------------------------------------------------------------------------------
# 3. bad scenarios
# ---------------------------------------------------------------------------------------------------
BAD = [
    # unknown keys (listed, with the valid ones)
    (
        "top-unknown",
        _set("colour", value="red"),
        r"^s\.toml: unknown key\(s\) \['colour'\]; expected \[.*'setpoints'.*'well', 'wellhead'\]$",
    ),
    (
        "initial-unknown",
        _set("initial", "temperature", value=20.0),
        r"s\.toml: initial: unknown key\(s\) \['temperature'\]; expected \['ground_valve', 'openings'\]",
    ),
    (
        "anomalies-unknown",
        _set("anomalies", "jitter", value=0.1),
        r"s\.toml: anomalies: unknown key\(s\) \['jitter'\]; expected \[.*'jitter_s'.*\]",
    ),
    (
        "mismatch-unknown",
        _set("mismatch", "gains", value=1.0),
        r"s\.toml: mismatch: unknown key\(s\) \['gains'\]; expected \['delay', 'dynamics', 'gain', 'injectivity'\]",
    ),
    (
        "outputs-unknown",
        _set("outputs", "json", value=True),
        r"s\.toml: outputs: unknown key\(s\) \['json'\]; expected \['csv', 'dir', 'parquet', 'plots'\]",
    ),
    (
        "controllers-unknown",
        _set("controllers", "lqr", value={}),
        r"s\.toml: controllers: unknown key\(s\) \['lqr'\]; expected \['cascade', 'fusion', 'mpc', 'pid', 'run'\]",
    ),
    (
        "change-unknown",
        _set("setpoints", 0, "changes", 0, "duration_s", value=5.0),
        r"setpoints\[1\]\.changes\[1\]: unknown key\(s\) \['duration_s'\]; expected \['t_s', 'type', 'value'\]",
    ),
    (
        "setpoint-unknown",
        _set("setpoints", 2, "final", value=1.0),
        r"setpoints\[3\]: unknown key\(s\) \['final'\]; expected \['changes', 'initial'\]",
    ),
    (
        "disturbance-unknown",
        _set("disturbances", 0, "until_s", value=500.0),
        r"disturbances\[1\]: unknown key\(s\) \['until_s'\]; expected \['parameter', 'ramp_s', 'scale', 't_s', 'value'\]",
    ),
    (
        "outage-unknown",
        _set("anomalies", "outages", value=[{"t_s": 1.0, "duration_s": 2.0, "every_s": 9.0}]),
        r"anomalies\.outages\[1\]: unknown key\(s\) \['every_s'\]",
    ),
    # missing keys
    ("missing-well", _drop("well"), r"^s\.toml: missing key\(s\) \['well'\]$"),
    ("missing-te", _drop("te_s"), r"^s\.toml: missing key\(s\) \['te_s'\]$"),
    ("missing-duration", _drop("duration_s"), r"^s\.toml: missing key\(s\) \['duration_s'\]$"),
    ("missing-setpoints", _drop("setpoints"), r"^s\.toml: missing key\(s\) \['setpoints'\]$"),
    ("missing-initial-setpoint", _drop("setpoints", 1, "initial"), r"setpoints\[2\]: missing key\(s\) \['initial'\]"),
    (
        "missing-square-high",
        _changes({k: v for k, v in _square().items() if k != "high"}),
        r"setpoints\[1\]\.changes\[1\]: missing key\(s\) \['high'\]",
    ),
    (
        "missing-disturbance-parameter",
        _drop("disturbances", 0, "parameter"),
        r"disturbances\[1\]: missing key\(s\) \['parameter'\]",
    ),
    # top-level values
    ("te-zero", _set("te_s", value=0.0), r"s\.toml: te_s must be > 0, got 0\.0"),
    ("te-negative", _set("te_s", value=-1.0), r"s\.toml: te_s must be > 0, got -1\.0"),
    ("te-string", _set("te_s", value="1"), r"s\.toml: te_s must be a number, got '1'"),
    ("te-bool", _set("te_s", value=True), r"s\.toml: te_s must be a number, got True"),
    ("te-nan", _set("te_s", value=math.nan), r"s\.toml: te_s must be finite, got nan"),
    (
        "duration-below-te",
        _set("duration_s", value=0.5),
        r"s\.toml: duration_s must be at least te_s \(1 s\), got 0\.5",
    ),
    ("seed-negative", _set("seed", value=-1), r"s\.toml: seed must be an integer >= 0, got -1"),
    ("seed-float", _set("seed", value=1.5), r"s\.toml: seed must be an integer >= 0, got 1\.5"),
    ("seed-bool", _set("seed", value=True), r"s\.toml: seed must be an integer >= 0, got True"),
    ("name-empty", _set("name", value=""), r"s\.toml: name must be a non-empty string, got ''"),
    ("well-not-string", _set("well", value=3), r"s\.toml: well must be a path string, got 3"),
    (
        "well-missing-file",
        _set("well", value="no_such_well.toml"),
        r"s\.toml: well: cannot read well file .*no_such_well\.toml: No such file",
    ),
    # set-points
    (
        "setpoints-two",
        _drop("setpoints", 2),
        r"s\.toml: setpoints must be 3 \[\[setpoints\]\] tables \(one per layer\), got 2",
    ),
    (
        "setpoints-four",
        lambda d: d["setpoints"].append({"initial": 1.0}),
        r"setpoints must be 3 \[\[setpoints\]\] tables \(one per layer\), got 4",
    ),
    (
        "setpoints-not-list",
        _set("setpoints", value=2.0),
        r"setpoints must be 3 \[\[setpoints\]\] tables \(one per layer\), got 2\.0",
    ),
    (
        "setpoint-negative",
        _set("setpoints", 0, "initial", value=-1.0),
        r"setpoints\[1\]\.initial must be >= 0, got -1\.0",
    ),
    (
        "changes-not-list",
        _set("setpoints", 0, "changes", value={"type": "step"}),
        r"setpoints\[1\]\.changes must be a list of tables, got \{'type': 'step'\}",
    ),
    (
        "change-without-type",
        _changes({"t_s": 1.0, "value": 1.0}),
        r"setpoints\[1\]\.changes\[1\] must be a table with a 'type', got \{'t_s': 1\.0, 'value': 1\.0\}",
    ),
    (
        "change-unknown-type",
        _changes({"type": "sine", "t_s": 1.0, "value": 1.0}),
        r"setpoints\[1\]\.changes\[1\]: unknown type 'sine'; expected one of \['ramp', 'square', 'step', 'wavecode'\]",
    ),
    (
        "step-negative",
        _changes({"type": "step", "t_s": 1.0, "value": -2.0}),
        r"setpoints\[1\]\.changes\[1\]\.value must be >= 0, got -2\.0",
    ),
    (
        "step-time-negative",
        _changes({"type": "step", "t_s": -1.0, "value": 2.0}),
        r"setpoints\[1\]\.changes\[1\]\.t_s must be >= 0, got -1\.0",
    ),
    (
        "ramp-duration-zero",
        _changes({"type": "ramp", "t_s": 1.0, "duration_s": 0.0, "value": 2.0}),
        r"setpoints\[1\]\.changes\[1\]\.duration_s must be > 0, got 0\.0",
    ),
    (
        "square-end-before-start",
        _changes(_square(end_s=300.0)),
        r"setpoints\[1\]\.changes\[1\]\.end_s must be after t_s \(400\), got 300\.0",
    ),
    (
        "square-end-at-start",
        _changes(_square(end_s=400.0)),
        r"changes\[1\]\.end_s must be after t_s \(400\), got 400\.0",
    ),
    (
        "square-period-zero",
        _changes(_square(period_s=0.0)),
        r"setpoints\[1\]\.changes\[1\]\.period_s must be > 0, got 0\.0",
    ),
    (
        "square-duty-one",
        _changes(_square(duty=1.0)),
        r"setpoints\[1\]\.changes\[1\]\.duty must be in \(0, 1\), got 1\.0",
    ),
    ("square-duty-zero", _changes(_square(duty=0.0)), r"changes\[1\]\.duty must be in \(0, 1\), got 0\.0"),
    (
        "square-first-bad",
        _changes(_square(first="middle")),
        r"setpoints\[1\]\.changes\[1\]\.first must be 'high' or 'low', got 'middle'",
    ),
    (
        "changes-out-of-order",
        _changes({"type": "step", "t_s": 300.0, "value": 1.0}, {"type": "step", "t_s": 150.0, "value": 2.0}),
        r"setpoints\[1\]\.changes\[2\]\.t_s must not be before the previous change \(300 s\), got 150\.0",
    ),
    # disturbances
    (
        "disturbances-not-list",
        _set("disturbances", value={"t_s": 1.0}),
        r"s\.toml: disturbances must be a list of tables, got \{'t_s': 1\.0\}",
    ),
    (
        "disturbance-not-tunable",
        _set("disturbances", 0, "parameter", value="rho"),
        r"disturbances\[1\]\.parameter must be a tunable FMU parameter \[.*'b\[2\]'.*'pump_H0'.*\], got 'rho'",
    ),
    (
        "disturbance-layer-4",
        _set("disturbances", 1, "parameter", value="b[4]"),
        r"disturbances\[2\]\.parameter must be a tunable FMU parameter .*, got 'b\[4\]'",
    ),
    (
        "disturbance-value-and-scale",
        _set("disturbances", 0, "value", value=600.0),
        r"disturbances\[1\]: give exactly one of 'value' and 'scale'",
    ),
    (
        "disturbance-neither",
        _drop("disturbances", 0, "scale"),
        r"disturbances\[1\]: give exactly one of 'value' and 'scale'",
    ),
    (
        "disturbance-scale-zero",
        _set("disturbances", 0, "scale", value=0.0),
        r"disturbances\[1\]\.scale must be > 0, got 0\.0",
    ),
    (
        "disturbance-ramp-negative",
        _set("disturbances", 0, "ramp_s", value=-1.0),
        r"disturbances\[1\]\.ramp_s must be >= 0, got -1\.0",
    ),
    (
        "disturbance-value-string",
        _set("disturbances", 1, "value", value="high"),
        r"disturbances\[2\]\.value must be a number, got 'high'",
    ),
    # anomalies
    (
        "jitter-half-te",
        _set("anomalies", "jitter_s", value=0.5),
        r"anomalies\.jitter_s must be below te_s / 2 = 0\.5 s \(samples must stay in order\), got 0\.5",
    ),
    ("jitter-negative", _set("anomalies", "jitter_s", value=-0.1), r"anomalies\.jitter_s must be >= 0, got -0\.1"),
    (
        "drop-above-one",
        _set("anomalies", "drop_probability", value=1.5),
        r"anomalies\.drop_probability must be <= 1, got 1\.5",
    ),
    (
        "burst-probability-negative",
        _set("anomalies", "burst_probability", value=-0.1),
        r"anomalies\.burst_probability must be >= 0, got -0\.1",
    ),
    (
        "burst-length-zero",
        _set("anomalies", "burst_length", value=0),
        r"anomalies\.burst_length must be an integer >= 1, got 0",
    ),
    (
        "delay-samples-float",
        _set("anomalies", "delay_samples", value=1.5),
        r"anomalies\.delay_samples must be an integer >= 0, got 1\.5",
    ),
    (
        "noise-two-layers",
        _set("anomalies", "noise_std", value=[0.1, 0.1]),
        r"anomalies\.noise_std must have 3 values \(one per layer\), got 2",
    ),
    (
        "noise-negative",
        _set("anomalies", "noise_std", value=[0.1, -0.1, 0.1]),
        r"anomalies\.noise_std\[2\] must be >= 0, got -0\.1",
    ),
    (
        "quantization-negative",
        _set("anomalies", "quantization", value=-0.01),
        r"anomalies\.quantization must be >= 0, got -0\.01",
    ),
    (
        "outage-duration-zero",
        _set("anomalies", "outages", value=[{"t_s": 600.0, "duration_s": 0.0}]),
        r"anomalies\.outages\[1\]\.duration_s must be > 0, got 0\.0",
    ),
    (
        "outage-missing-duration",
        _set("anomalies", "outages", value=[{"t_s": 600.0}]),
        r"anomalies\.outages\[1\]: missing key\(s\) \['duration_s'\]",
    ),
    # mismatch
    ("mismatch-gain-zero", _set("mismatch", "gain", value=0.0), r"s\.toml: mismatch\.gain must be > 0, got 0\.0"),
    (
        "mismatch-injectivity-negative",
        _set("mismatch", "injectivity", value=[1.0, -1.0, 1.0]),
        r"mismatch\.injectivity\[2\] must be > 0, got -1\.0",
    ),
    (
        "mismatch-delay-two-layers",
        _set("mismatch", "delay", value=[1.0, 2.0]),
        r"mismatch\.delay must have 3 values \(one per layer\), got 2",
    ),
    (
        "mismatch-dynamics-string",
        _set("mismatch", "dynamics", value="slow"),
        r"mismatch\.dynamics must be a number, got 'slow'",
    ),
    (
        "mismatch-invalid-plant",
        _set("mismatch", "gain", value=1000.0),
        r"s\.toml: mismatch gives an invalid plant: .*layer 1: nozzle bore d must be in \(0, 0\.2\) m",
    ),
    # initial state
    (
        "openings-above-one",
        _set("initial", "openings", value=[0.0, 1.5, 0.0]),
        r"^s\.toml: initial\.openings\[2\] must be <= 1, got 1\.5$",
    ),
    (
        "openings-negative",
        _set("initial", "openings", value=[-0.1, 0.0, 0.0]),
        r"initial\.openings\[1\] must be >= 0, got -0\.1",
    ),
    (
        "openings-two-layers",
        _set("initial", "openings", value=[0.0, 0.0]),
        r"initial\.openings must have 3 values \(one per layer\), got 2",
    ),
    (
        "ground-valve-above-one",
        _set("initial", "ground_valve", value=1.5),
        r"initial\.ground_valve must be <= 1, got 1\.5",
    ),
    # controllers
    (
        "run-unknown-kind",
        _set("controllers", "run", value=["pid", "lqr"]),
        r"s\.toml: controllers\.run must be a non-empty list of distinct kinds from \['pid', 'mpc', 'cascade', 'fusion'\], got \['pid', 'lqr'\]",
    ),
    ("run-empty", _set("controllers", "run", value=[]), r"controllers\.run must be a non-empty list of .*, got \[\]"),
    (
        "run-string",
        _set("controllers", "run", value="pid"),
        r"controllers\.run must be a non-empty list of .*, got 'pid'",
    ),
    (
        "pid-unknown-setting",
        _set("controllers", "pid", "kd", value=1.0),
        r"s\.toml: controllers\.pid: unknown setting\(s\) \['kd'\]; valid settings: \[.*'kp_pct'.*\]",
    ),
    (
        "mpc-invalid-value",
        _set("controllers", "mpc", "prediction_horizon", value=0),
        r"s\.toml: controllers\.mpc: prediction_horizon must be an integer >= 1, got 0",
    ),
    (
        "fusion-weights-word",
        _set("controllers", "fusion", "weights", value="best"),
        r"s\.toml: controllers\.fusion: weights .*got 'best'",
    ),
    ("controllers-not-table", _set("controllers", value=3), r"s\.toml: controllers must be a table, got 3"),
    # outputs
    ("csv-not-bool", _set("outputs", "csv", value="yes"), r"s\.toml: outputs\.csv must be true or false, got 'yes'"),
    ("plots-int", _set("outputs", "plots", value=1), r"s\.toml: outputs\.plots must be true or false, got 1"),
]


@pytest.mark.parametrize(("mutate", "match"), [pytest.param(m, r, id=i) for i, m, r in BAD])
def test_bad_scenario(mutate, match):
    data = _raw()
    mutate(data)
    with pytest.raises(ScenarioError, match=match):
        _build(data)


def test_bad_table_covers_distinct_cases():
    ids = [i for i, _, _ in BAD]
    assert len(ids) == len(set(ids)) >= 20


def test_the_shipped_file_itself_is_valid():
    # the bad cases above fail because of their one mutation, not because of the base
    assert _build(_raw()).name == "paper_flow_control"


def test_scenario_error_is_a_value_error():
    with pytest.raises(ValueError, match="te_s"):
        _build(_raw() | {"te_s": 0.0})


def test_top_level_not_a_table():
    with pytest.raises(ScenarioError, match=r"^s\.toml must be a table, got \[\]$"):
        scenario_from_dict([], "s.toml")


# Inputs that escape as a bare TypeError instead of a ScenarioError naming the field.
NOT_SCENARIO_ERRORS = [
    ("change-type-list", _changes({"type": ["step"], "t_s": 1.0, "value": 1.0}), r"changes\[1\].*type"),
    ("outages-number", _set("anomalies", "outages", value=3), r"anomalies\.outages"),
    ("pid-not-table", _set("controllers", "pid", value=3), r"controllers\.pid"),
]


@pytest.mark.parametrize(("mutate", "match"), [pytest.param(m, r, id=i) for i, m, r in NOT_SCENARIO_ERRORS])
def test_wrongly_typed_entry_raises_scenario_error(mutate, match):
    data = _raw()
    mutate(data)
    with pytest.raises(ScenarioError, match=match):
        _build(data)


# ---------------------------------------------------------------------------------------------------
# file-level errors
# ---------------------------------------------------------------------------------------------------
def test_nonexistent_scenario_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(
        ScenarioError,
        match=r"^cannot read scenario file .*nope\.toml: No such file or directory, and .* is not a shipped scenario "
        + re.escape(f"(shipped: {', '.join(shipped_scenarios())};"),
    ):
        load_scenario(path)


def test_scenario_path_is_a_directory(tmp_path):
    with pytest.raises(ScenarioError, match=r"^cannot read scenario file .*: Is a directory$"):
        load_scenario(tmp_path)


def test_invalid_toml(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('name = "x"\nte_s = = 1.0\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"s\.toml: not valid TOML: .*line 2"):
        load_scenario(path)


def test_missing_well_file_relative_to_scenario(tmp_path):
    path = _write_scenario(tmp_path / "s.toml", "../wells/paper_3layer.toml")  # no wells/ next to tmp_path
    with pytest.raises(ScenarioError, match=r"s\.toml: well: cannot read well file .*paper_3layer\.toml: No such file"):
        load_scenario(path)


def test_invalid_well_file(tmp_path):
    well = tmp_path / "w.toml"
    well.write_text(DEFAULT_WELL_FILE.read_text(encoding="utf-8").replace("rangeability = 20.0", "rangeability = 0.5"))
    with pytest.raises(ScenarioError, match=r"s\.toml: well: .*rangeability must be > 1, got 0\.5"):
        load_scenario(_write_scenario(tmp_path / "s.toml", well))


def test_error_names_the_file(tmp_path):
    path = _write_scenario(tmp_path / "named.toml", DEFAULT_WELL_FILE)
    path.write_text(path.read_text(encoding="utf-8").replace("te_s = 1.0", "te_s = -1.0"), encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"named\.toml: te_s must be > 0, got -1\.0"):
        load_scenario(path)


def test_not_utf8_file(tmp_path):
    path = tmp_path / "s.toml"
    path.write_bytes(b'name = "\xff"\n')
    with pytest.raises(ScenarioError, match=r"s\.toml"):
        load_scenario(path)


# ---------------------------------------------------------------------------------------------------
# 4. replace, Mismatch.any, Anomalies.any
# ---------------------------------------------------------------------------------------------------
def test_replace_duration_changes_n_steps(shipped):
    s = shipped["paper_flow_control"]
    short = s.replace(duration_s=60.0)
    assert short.n_steps == 60
    assert short.duration_s == 60.0
    assert s.n_steps == 1200  # the original is unchanged
    assert short.setpoints == s.setpoints
    assert s.replace(te_s=0.5).n_steps == 2400


@pytest.mark.parametrize(
    ("name", "mismatch", "anomalies"),
    [
        ("paper_flow_control", False, False),
        ("paper_poor_sampling", False, True),
        ("paper_model_mismatch", True, False),
    ],
)
def test_any_flags_of_shipped(shipped, name, mismatch, anomalies):
    assert shipped[name].mismatch.any is mismatch
    assert shipped[name].anomalies.any is anomalies


@pytest.mark.parametrize(
    "anomalies",
    [
        Anomalies(jitter_s=0.1),
        Anomalies(drop_probability=0.01),
        Anomalies(outages=(Outage(1.0, 1.0),)),
        Anomalies(burst_probability=0.01),
        Anomalies(delay_samples=1),
        Anomalies(noise_std=(0.0, 0.01, 0.0)),
        Anomalies(quantization=0.01),
    ],
)
def test_anomalies_any_each_field(anomalies):
    assert anomalies.any is True


def test_anomalies_any_false():
    assert Anomalies().any is False
    assert Anomalies(noise_std=(0.0, 0.0, 0.0), burst_length=9).any is False  # burst_length alone does nothing


@pytest.mark.parametrize("field_name", ["gain", "injectivity", "delay", "dynamics"])
def test_mismatch_any_each_field(field_name):
    ones = dict.fromkeys(("gain", "injectivity", "delay", "dynamics"), (1.0, 1.0, 1.0))
    assert Mismatch(**ones).any is False
    assert Mismatch(**(ones | {field_name: (1.0, 1.0, 1.01)})).any is True


def test_scenario_is_frozen(shipped):
    with pytest.raises(AttributeError):
        shipped["paper_flow_control"].te_s = 2.0  # type: ignore[misc]


def test_validation_does_not_modify_the_input():
    data = _raw()
    before = copy.deepcopy(data)
    _build(data)
    assert data == before  # validation does not modify the caller's data


MORE_BAD = [
    (
        "square-low-above-high",
        _set(
            "setpoints",
            0,
            "changes",
            value=[{"type": "square", "t_s": 10.0, "end_s": 50.0, "period_s": 10.0, "low": 3.0, "high": 1.0}],
        ),
        r"setpoints\[1\]\.changes\[1\]: low must be below high, got low = 3\.0, high = 1\.0",
    ),
    (
        "run-duplicate",
        _set("controllers", "run", value=["pid", "pid"]),
        r"controllers\.run must be a non-empty list of distinct kinds",
    ),
    (
        "disturbance-after-run",
        _set("disturbances", 0, "t_s", value=5000.0),
        r"^s\.toml: disturbances\[1\]\.t_s must be inside the run \(before duration_s = 1200 s\), got 5000$",
    ),
    (
        "disturbance-invalid-plant",
        _set("disturbances", 1, "value", value=-5.0),
        r"disturbances\[2\] \(b\[2\] -> -5 at 550 s\) gives an invalid plant: layer 2: opening pressure b must be >= 0",
    ),
    (
        "duration-not-whole",
        _set("duration_s", value=10.5),
        r"duration_s must be a whole number of samples of te_s = 1 s, got 10\.5",
    ),
    (
        "openings-word",
        _set("initial", "openings", value="rest"),
        r"initial\.openings must be \"well\" or 3 openings, got 'rest'",
    ),
    ("outputs-dir-number", _set("outputs", "dir", value=3), r"outputs\.dir must be a folder path \(a string\), got 3"),
]


@pytest.mark.parametrize(("mutate", "match"), [pytest.param(m, r, id=i) for i, m, r in MORE_BAD])
def test_more_bad_scenarios(mutate, match):
    data = _raw()
    mutate(data)
    with pytest.raises(ScenarioError, match=match):
        _build(data)


def test_replace_revalidates():
    sc = _build(_raw("paper_poor_sampling"))
    with pytest.raises(ScenarioError, match=r"duration_s must be at least te_s \(1 s\), got -5$"):
        sc.replace(duration_s=-5.0)
    with pytest.raises(
        ScenarioError, match=r"jitter_s must be below te_s / 2 = 0\.2 s \(samples must stay in order\), got 0\.3$"
    ):
        sc.replace(te_s=0.4)
    assert sc.replace(duration_s=60.0).n_steps == 60


# ---------------------------------------------------------------------------------------------------
# 5. the parser only parses: "Pm" stays a word until the model is built
# ---------------------------------------------------------------------------------------------------
def _with_pm(ground_valve=None) -> Scenario:
    data = _raw()
    data["controllers"]["mpc"]["total_flow_min"] = "Pm"
    if ground_valve is not None:
        data["initial"]["ground_valve"] = ground_valve
    return _build(data)


def test_pm_is_kept_as_a_word_in_the_scenario():
    sc = _with_pm()
    assert sc.total_flow_min_at == "Pm"
    assert sc.controller_config.mpc.total_flow_min is None
    assert _build(_raw()).total_flow_min_at is None


def test_pm_becomes_the_flow_at_the_safety_pressure_in_the_mpc_the_master_builds(monkeypatch):
    from controllers.factory import build_controller
    from cosim import master
    from cosim.design import controller_config
    from cosim.plant import InProcessPlant
    from fmu_plant.hydraulics import flow_at_pressure, pressure_flow_curves

    sc = _with_pm().replace(duration_s=2.0)
    # the number the parser used to put in: the wellhead curve of the design well at the file's ground valve
    expected = flow_at_pressure(sc.well, sc.well.Pm_MPa, 1.0)
    # cross-check on the supply curve of Fig. 4: pump and ground valve deliver exactly that flow at Pm
    supply = pressure_flow_curves(sc.well, [sc.well.Pm_MPa], sc.well.beta_init, 1.0)["Q_supply"][0]
    assert supply == pytest.approx(expected, rel=1e-12)
    assert 4.0 < expected < 5.0  # m^3/h
    assert controller_config(sc).mpc.total_flow_min == expected
    built = []

    def spy(kind, model, config=None):
        ctrl = build_controller(kind, model, config)
        built.append(ctrl)
        return ctrl

    monkeypatch.setattr(master, "build_controller", spy)
    plant = InProcessPlant(sc.plant)
    try:
        master.run_controller(sc, "mpc", plant)
    finally:
        plant.close()
    assert built[0].settings.total_flow_min == expected


def test_a_number_for_total_flow_min_is_passed_on():
    data = _raw()
    data["controllers"]["mpc"]["total_flow_min"] = 6.4
    sc = _build(data)
    from cosim.design import controller_config

    assert sc.total_flow_min_at is None
    assert controller_config(sc).mpc.total_flow_min == 6.4


def test_pm_with_a_closed_ground_valve_is_reported_where_the_model_is_built():
    from cosim.design import controller_config

    sc = _with_pm(ground_valve=0.0)  # parses: the scenario itself is valid
    with pytest.raises(
        ScenarioError, match=r'^s\.toml: controllers\.mpc\.total_flow_min = "Pm": .*ground valve is closed'
    ):
        controller_config(sc)


def test_another_word_for_total_flow_min_is_refused():
    data = _raw()
    data["controllers"]["mpc"]["total_flow_min"] = "Pmax"
    with pytest.raises(
        ScenarioError, match=r"^s\.toml: controllers\.mpc: total_flow_min must be a number .*got 'Pmax'"
    ):
        _build(data)


def test_parsing_imports_neither_pythonfmu_nor_fmpy():
    import subprocess
    import sys

    code = "import sys, cosim.scenario, cosim.design; print(sorted({'pythonfmu', 'fmpy'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


# ---------------------------------------------------------------------------------------------------
# 6. every check is in one place: a replace or a part built by hand is checked like a file
# ---------------------------------------------------------------------------------------------------
BAD_REPLACES = [
    ("te-zero", {"te_s": 0.0}, r"te_s must be > 0, got 0\.0$"),
    ("te-inf", {"te_s": math.inf}, r"te_s must be finite, got inf$"),
    ("te-string", {"te_s": "1"}, r"te_s must be a number, got '1'$"),
    ("duration-not-whole", {"duration_s": 10.5}, r"duration_s must be a whole number of samples of te_s = 1 s"),
    ("seed", {"seed": -1}, r"seed must be an integer >= 0, got -1$"),
    ("name", {"name": ""}, r"name must be a non-empty string, got ''$"),
    ("reference", {"reference": "table9"}, r"reference must be one of \['table3'\]"),
    ("run", {"controllers": ("pid", "lqr")}, r"controllers\.run must be a non-empty list .*got \['pid', 'lqr'\]$"),
    (
        "fusion-mode",
        {"fusion_weights": "best"},
        r"fusion_weights must be one of \['fixed', 'optimal', 'closed_form'\], got 'best'$",
    ),
    ("pm-word", {"total_flow_min_at": "P0"}, r'controllers\.mpc\.total_flow_min must be a number or "Pm", got \'P0\'$'),
    ("ground-valve", {"ground_valve": 1.5}, r"initial\.ground_valve must be <= 1, got 1\.5$"),
    (
        "openings-count",
        {"initial_openings": (0.1, 0.2)},
        r"initial\.openings must have 3 values \(one per layer\), got 2$",
    ),
    ("openings-range", {"initial_openings": (0.1, 0.2, 1.2)}, r"initial\.openings\[3\] must be <= 1, got 1\.2$"),
    ("setpoints-count", {"setpoints": (SetpointSchedule(1.0),) * 2}, r"setpoints must be 3 \[\[setpoints\]\] tables"),
    ("jitter", {"anomalies": Anomalies(jitter_s=0.5)}, r"anomalies\.jitter_s must be below te_s / 2 = 0\.5 s"),
    ("noise-count", {"anomalies": Anomalies(noise_std=(0.1, 0.1))}, r"anomalies\.noise_std must have 3 values"),
    ("mismatch-count", {"mismatch": Mismatch(gain=(1.0, 1.0))}, r"mismatch\.gain must have 3 values"),
    ("mismatch-plant", {"mismatch": Mismatch(gain=1000.0)}, r"mismatch gives an invalid plant: .*nozzle bore"),
    ("plant-stale", {"plant": "well"}, r"plant must be the design well with the mismatch applied"),
    (
        "disturbance-layer",
        {"disturbances": (Disturbance(1.0, "b[4]", value=2.0),)},
        r"disturbances\[1\]\.parameter must be a tunable FMU parameter .*, got 'b\[4\]'$",
    ),
    (
        "disturbance-plant",
        {"disturbances": (Disturbance(1.0, "pump_H0", value=2.0), Disturbance(0.5, "b[1]", value=-1.0))},
        r"disturbances\[2\] \(b\[1\] -> -1 at 0\.5 s\) gives an invalid plant",
    ),
]


@pytest.mark.parametrize(("changes", "match"), [pytest.param(c, m, id=i) for i, c, m in BAD_REPLACES])
def test_replace_that_breaks_an_invariant_is_refused(shipped, changes, match):
    sc = shipped["paper_flow_control"]
    if changes.get("plant") == "well":  # a plant that is not the well with the mismatch applied
        changes = {"plant": sc.well.replace(tau_c_s=(9.0, 9.0, 9.0))}
    with pytest.raises(ScenarioError, match=r"paper_flow_control\.toml: " + match):
        sc.replace(**changes)


def test_replace_of_the_controller_settings_is_checked_for_the_number_of_loops(shipped):
    from controllers.factory import ControllerConfig
    from controllers.fusion import FusionSettings

    sc = shipped["paper_flow_control"]
    with pytest.raises(
        ScenarioError, match=r"controllers\.fusion: weights must have 3 values \(one per loop\), got 2$"
    ):
        sc.replace(controller_config=ControllerConfig(fusion=FusionSettings((0.5, 0.5))))


def test_replace_normalises_like_the_parser(shipped):
    sc = shipped["paper_model_mismatch"]
    # scalars are one value per layer, a new mismatch derives the plant again, disturbances come out sorted
    new = sc.replace(
        initial_openings=0.2,
        anomalies=Anomalies(noise_std=0.01),
        mismatch=Mismatch(delay=2.0),
        disturbances=(Disturbance(300.0, "pump_H0", scale=0.9), Disturbance(100.0, "b[1]", value=2.0)),
    )
    assert new.initial_openings == (0.2, 0.2, 0.2)
    assert new.anomalies.noise_std == (0.01, 0.01, 0.01)
    assert new.mismatch == Mismatch(gain=(1.0,) * 3, injectivity=(1.0,) * 3, delay=(2.0,) * 3, dynamics=(1.0,) * 3)
    assert new.plant.tau_c_s == tuple(2 * t for t in sc.well.tau_c_s)
    assert new.plant.nozzle_bore_m == sc.well.nozzle_bore_m  # the old mismatch is gone with it
    assert [d.t_s for d in new.disturbances] == [100.0, 300.0]


def test_a_shortened_copy_may_end_before_its_disturbances(shipped):
    short = shipped["paper_flow_control"].replace(duration_s=60.0)
    assert [d.t_s for d in short.disturbances] == [450.0, 550.0]


BAD_PARTS = [
    ("step-negative", lambda: Step(1.0, -2.0), r"^value must be >= 0, got -2\.0$"),
    ("ramp-zero", lambda: Ramp(1.0, 0.0, 2.0), r"^duration_s must be > 0, got 0\.0$"),
    ("square-low-high", lambda: Square(0.0, 10.0, 5.0, low=2.0, high=1.0), r"^low must be below high"),
    ("square-first", lambda: Square(0.0, 10.0, 5.0, low=1.0, high=2.0, first="up"), r"^first must be 'high' or"),
    (
        "schedule-order",
        lambda: SetpointSchedule(1.0, (Step(5.0, 1.0), Step(2.0, 1.0))),
        r"^changes\[2\]\.t_s must not be before the previous change \(5 s\), got 2\.0$",
    ),
    ("schedule-type", lambda: SetpointSchedule(1.0, (1.0,)), r"^changes\[1\] must be a Step, Ramp, Square or WaveCode"),
    ("disturbance-both", lambda: Disturbance(0.0, "b[1]", 1.0, 1.0), r"^give exactly one of 'value' and 'scale'$"),
    ("outage", lambda: Outage(0.0, -1.0), r"^duration_s must be > 0, got -1\.0$"),
    ("drop", lambda: Anomalies(drop_probability=2.0), r"^drop_probability must be <= 1, got 2\.0$"),
    ("outages", lambda: Anomalies(outages=((1.0, 2.0),)), r"^outages must be a sequence of Outage"),
    ("mismatch", lambda: Mismatch(gain=(1.0, 0.0)), r"^gain\[2\] must be > 0, got 0\.0$"),
    ("outputs", lambda: Outputs("r", csv="yes"), r"^csv must be true or false, got 'yes'$"),
]


@pytest.mark.parametrize(("make", "match"), [pytest.param(m, r, id=i) for i, m, r in BAD_PARTS])
def test_parts_check_their_own_values(make, match):
    with pytest.raises(ScenarioError, match=match):
        make()


def test_parts_normalise_numbers():
    assert Step(1, 2) == Step(1.0, 2.0) and isinstance(Step(1, 2).t_s, float)
    assert Mismatch(gain=[1, 2]).gain == (1.0, 2.0)
    with pytest.raises(ScenarioError, match=r"^gain must have 3 values \(one per layer\), got 2$"):
        Mismatch(gain=(1.0, 2.0)).apply(load_well(DEFAULT_WELL_FILE))
