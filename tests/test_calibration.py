"""Calibration to the paper's PID row (cosim.calibration): parameter mapping, the stage split, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from controllers.paper import PAPER_TABLE3
from cosim import calibration as cal
from cosim.exceptions import ScenarioError
from cosim.scenario import load_scenario


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper_flow_control")


SLOW = {"lag_s": 7.0, "zeta": 3.0, "dead_time_s": 0.2, "pump_scale": 0.93, "pump_ramp_s": 10.0}


# ---------------------------------------------------------------------------------------------------
# parameters -> scenario
# ---------------------------------------------------------------------------------------------------
def test_apply_parameters_maps_to_eq10_fields(scenario):
    sc = cal.apply_parameters(scenario, {"lag_s": 6.0, "zeta": 2.0, "dead_time_s": 0.4})
    # mu = lag (eps = 1), m = lag^2 / (4 zeta^2) = 36 / 16
    assert sc.well.act_mu_s == (6.0,) * 3
    assert sc.well.act_m_s2 == (2.25,) * 3
    assert sc.well.act_eps == (1.0,) * 3
    assert sc.well.tau_c_s == (0.4,) * 3
    assert sc.plant == sc.well  # no mismatch in this scenario
    assert sc.disturbances == scenario.disturbances
    # omega_n = 2 zeta / lag, zeta = mu / (2 sqrt(m)) back from the fields
    props = cal.actuator_properties(2.25, 6.0, 0.4)
    assert props["omega_n"] == pytest.approx(4.0 / 6.0, rel=1e-14)
    assert props["zeta"] == pytest.approx(2.0, rel=1e-14)
    assert props["lag_s"] == 6.0

    sc = cal.apply_parameters(scenario, {"pump_scale": 0.9, "pump_ramp_s": 7.5})
    pump = [d for d in sc.disturbances if d.parameter == "pump_H0"]
    assert len(pump) == 1
    assert (pump[0].scale, pump[0].ramp_s, pump[0].value, pump[0].t_s) == (0.9, 7.5, None, 450.0)
    assert [d for d in sc.disturbances if d.parameter != "pump_H0"] == [
        d for d in scenario.disturbances if d.parameter != "pump_H0"
    ]
    assert sc.well == scenario.well


def test_apply_parameters_bad_input(scenario):
    cases = [
        ({"lag": 5.0}, ValueError, r"unknown calibration parameter\(s\) \['lag'\]"),
        ({"lag_s": 50.0, "zeta": 1.0, "dead_time_s": 0.0}, ValueError, r"lag_s must be in \[0.3, 20\]: got 50"),
        ({"lag_s": 5.0}, ValueError, r"the actuator parameters go together.*missing \['zeta', 'dead_time_s'\]"),
        ({"pump_scale": "x"}, ValueError, r"pump_scale must be a number"),
        ({"zeta": math.nan, "lag_s": 5.0, "dead_time_s": 0.0}, ValueError, r"zeta must be in"),
    ]
    for theta, err, match in cases:
        with pytest.raises(err, match=match):
            cal.apply_parameters(scenario, theta)
    with pytest.raises(ValueError, match=r"parameters must be a mapping"):
        cal.apply_parameters(scenario, [7.0, 3.0, 0.2])
    calm = load_scenario("paper_model_mismatch")  # no disturbances
    with pytest.raises(ScenarioError, match=r"no pump_H0 disturbance to calibrate"):
        cal.apply_parameters(calm, {"pump_scale": 0.9})


def _settle(y, lo, hi, band=0.02):
    return brentq(lambda t: abs(y(t) - 1.0) - band, lo, hi, xtol=1e-12)


def test_actuator_properties_against_analytic_step_responses():
    # overdamped: 2 s^2 + 3 s + 1 = (2 s + 1)(s + 1): time constants 2 s and 1 s
    p = cal.actuator_properties(2.0, 3.0, 0.5)
    assert p["time_constants_s"] == pytest.approx((2.0, 1.0), rel=1e-12)
    assert p["dominant_lag_s"] == pytest.approx(2.0, rel=1e-12)
    y = lambda t: 1 - (2 * math.exp(-t / 2) - math.exp(-t)) / (2 - 1)  # noqa: E731
    assert p["settling_2pct_s"] == pytest.approx(0.5 + _settle(y, 1.0, 30.0), abs=2e-3)
    # critically damped, omega_n = 1: (1 + t) e^{-t} = 0.02
    p = cal.actuator_properties(1.0, 2.0, 0.0)
    assert p["zeta"] == pytest.approx(1.0, rel=1e-14)
    assert p["settling_2pct_s"] == pytest.approx(_settle(lambda t: 1 - (1 + t) * math.exp(-t), 1.0, 20.0), abs=2e-3)
    # underdamped, zeta = 0.5, omega_n = 2: the last exit from the band, from the analytic response
    zeta, wn = 0.5, 2.0
    wd = wn * math.sqrt(1 - zeta**2)

    def y(t):
        return 1 - math.exp(-zeta * wn * t) * (math.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * math.sin(wd * t))

    k = 1
    while abs(y(k * math.pi / wd) - 1) > 0.02:  # extrema at k pi / wd
        k += 1
    exact = _settle(y, (k - 1) * math.pi / wd, k * math.pi / wd)
    p = cal.actuator_properties(1 / wn**2, 2 * zeta / wn, 0.0)
    assert p["settling_2pct_s"] == pytest.approx(exact, abs=2e-3)
    assert p["time_constants_s"] == pytest.approx((1 / (zeta * wn),) * 2, rel=1e-12)
    # a very overdamped stem is a first-order lag: 2 % after lag * ln 50
    p = cal.actuator_properties(1e-4, 5.0, 0.0)
    assert p["settling_2pct_s"] == pytest.approx(5.0 * math.log(50), rel=1e-3)
    with pytest.raises(ValueError, match=r"mass_s2 must be a finite number > 0"):
        cal.actuator_properties(0.0, 1.0, 0.0)
    with pytest.raises(ValueError, match=r"dead_time_s must be a finite number >= 0"):
        cal.actuator_properties(1.0, 1.0, -0.1)


# ---------------------------------------------------------------------------------------------------
# the PID row and its residuals
# ---------------------------------------------------------------------------------------------------
def test_residuals_are_relative_errors():
    paper = PAPER_TABLE3["pid"]
    exact = {k: paper[k] for k in cal.TARGET_KEYS}
    assert cal.residuals(exact) == dict.fromkeys(cal.TARGET_KEYS, 0.0)
    row = {**exact, "sigma_p_q": 2 * paper["sigma_p_q"], "t_s": 31.0}
    res = cal.residuals(row)
    assert res["sigma_p_q"] == pytest.approx(1.0, rel=1e-14)
    assert res["t_s"] == pytest.approx(-0.5, rel=1e-14)
    # the censored settling time takes precedence over t_s; a NaN metric is penalised
    res = cal.residuals({**row, "t_s_censored": 93.0, "sigma_d_H": math.nan})
    assert res["t_s"] == pytest.approx(0.5, rel=1e-14)
    assert res["sigma_d_H"] == 10.0
    assert cal.residuals({}, ["sigma_p_H"]) == {"sigma_p_H": 10.0}
    with pytest.raises(ValueError, match=r"unknown target 'IAE'"):
        cal.residuals(exact, ["IAE"])


def test_pid_row_stages_agree_before_the_disturbance(scenario):
    # causality: the actuator targets end before 450 s, so the run that stops there gives the same numbers
    short = cal.pid_row(scenario, SLOW, "actuator")
    long = cal.pid_row(scenario, SLOW, "all")
    for key in ("sigma_p_q", "sigma_p_H", "t_s", "t_s_censored", "t_s_settled", "t_s_steps"):
        assert short[key] == long[key], key
    assert math.isnan(short["sigma_d_q"])  # no disturbance window in the short run
    assert math.isfinite(long["sigma_d_q"]) and math.isfinite(long["sigma_d_H"])
    assert long["t_s_steps"] == 3.0
    # a slower stem overshoots more at start-up than the shipped one
    assert long["sigma_p_q"] > cal.pid_row(scenario, None, "all")["sigma_p_q"]
    with pytest.raises(ValueError, match=r"stage must be 'actuator' or 'all'"):
        cal.pid_row(scenario, SLOW, "start-up")


def test_pid_row_needs_the_paper_structure():
    calm = load_scenario("paper_model_mismatch")  # wave codes, no disturbance
    with pytest.raises(ScenarioError, match=r"needs a pump_H0 disturbance"):
        cal.pid_row(calm)


# ---------------------------------------------------------------------------------------------------
# the fit
# ---------------------------------------------------------------------------------------------------
REDUCED = dict(
    grid={"lag_s": (6.0, 8.0), "zeta": (3.0,)},
    maxfev=6,
    maxfev_disturbance=6,
    profile_lags=(6.0, 8.0),
    profile_maxfev=3,
)


def _compressed(scenario):
    """The paper's scenario on a shorter time line: steps at 40 s and 80 s, disturbances at 150 s and 200 s."""
    sp = tuple(
        dataclasses.replace(
            s, changes=tuple(dataclasses.replace(c, t_s=40.0 if c.t_s == 150.0 else 80.0) for c in s.changes)
        )
        for s in scenario.setpoints
    )
    dist = tuple(
        dataclasses.replace(d, t_s=150.0 if d.parameter == "pump_H0" else 200.0) for d in scenario.disturbances
    )
    return scenario.replace(setpoints=sp, disturbances=dist, duration_s=250.0)


@pytest.mark.slow
def test_reduced_calibration_is_deterministic(scenario):
    sc = _compressed(scenario)
    a = cal.calibrate(sc, log=lambda s: None, **REDUCED)
    b = cal.calibrate(sc, log=lambda s: None, **REDUCED)
    assert a.parameters == b.parameters
    assert a.residuals == b.residuals
    assert a.cost == b.cost
    assert a.achieved == b.achieved
    assert np.array_equal(a.jacobian, b.jacobian)
    assert a.singular_values == b.singular_values
    assert a.sensitivity == b.sensitivity
    assert a.profile == b.profile
    assert a.lag_slice == b.lag_slice
    assert a.evaluations == b.evaluations

    # the result is consistent with itself
    assert set(a.parameters) == set(cal.PARAM_NAMES)
    assert a.fixed == ("dead_time_s",)
    assert a.parameters["dead_time_s"] == sc.well.tau_c_s[0]  # held at the well's value
    for key in cal.TARGET_KEYS:
        got = a.achieved["t_s_censored"] if key == "t_s" else a.achieved[key]
        target = PAPER_TABLE3["pid"][key]
        assert a.residuals[key] == pytest.approx((got - target) / target, rel=1e-12)
    assert a.cost == pytest.approx(sum(v * v for v in a.residuals.values()), rel=1e-14)
    assert a.well_actuator["friction_s"] == a.parameters["lag_s"]
    assert a.well_actuator["mass_s2"] == pytest.approx(a.parameters["lag_s"] ** 2 / (4 * a.parameters["zeta"] ** 2))
    assert a.jacobian.shape == (5, 5)
    # block structure: the actuator targets do not depend on the disturbance parameters
    assert np.all(a.jacobian[:3, 3:] == 0.0)
    assert a.condition["all"] >= 1.0
    assert set(a.sensitivity["t_s"]) == {"lag_s", "zeta", "pump_scale", "pump_ramp_s"}
    assert [p.lag_s for p in a.profile] == [6.0, 8.0] == [p.lag_s for p in a.lag_slice]
    assert all(p.zeta == a.parameters["zeta"] for p in a.lag_slice)
    assert all(p.dead_time_s == a.parameters["dead_time_s"] for p in a.profile)
    assert a.targets["sum_Lu"] == PAPER_TABLE3["pid"]["sum_Lu"]
    assert a.achieved["sum_Lu"] > 0.0
    assert a.run_s == {"actuator": 150.0, "disturbance": 200.0, "sum_Lu": 250.0}
    # the fit is no worse than any start point of the stage-1 grid
    for lag in REDUCED["grid"]["lag_s"]:
        start = {"lag_s": lag, "zeta": 3.0, "dead_time_s": a.parameters["dead_time_s"]}
        res = cal.residuals(cal.pid_row(sc, start, "actuator"), cal.ACTUATOR_TARGETS)
        assert sum(v * v for v in res.values()) >= sum(a.residuals[k] ** 2 for k in cal.ACTUATOR_TARGETS)


def test_calibrate_bad_settings(scenario):
    quiet = {"log": lambda s: None}
    with pytest.raises(ValueError, match=r"maxfev must be an integer >= 0"):
        cal.calibrate(scenario, maxfev=-1, **quiet)
    with pytest.raises(ValueError, match=r"profile_maxfev must be an integer >= 0"):
        cal.calibrate(scenario, profile_maxfev=2.5, **quiet)
    with pytest.raises(ValueError, match=r"profile_lags must be in"):
        cal.calibrate(scenario, profile_lags=(0.1,), **quiet)
    with pytest.raises(ValueError, match=r"grid must be True, False or a mapping"):
        cal.calibrate(scenario, grid=3, **quiet)
    with pytest.raises(ScenarioError, match=r"needs a pump_H0 disturbance"):
        cal.calibrate(load_scenario("paper_model_mismatch"), **quiet)
    with pytest.raises(ValueError, match=r"fixed names unknown parameter\(s\) \['tau'\]"):
        cal.calibrate(scenario, fixed=("tau",), **quiet)
    with pytest.raises(ValueError, match=r"fixed must be a sequence of parameter names"):
        cal.calibrate(scenario, fixed="dead_time_s", **quiet)
    with pytest.raises(ValueError, match=r"grid gives values for \['dead_time_s'\]"):
        cal.calibrate(scenario, grid={"lag_s": (5.0,), "zeta": (1.0,), "dead_time_s": (0.0,)}, **quiet)


def test_current_parameters(scenario):
    own = cal.current_parameters(scenario)
    w = scenario.well
    assert own["lag_s"] == pytest.approx(w.act_mu_s[0] / w.act_eps[0], rel=1e-14)
    assert own["zeta"] == pytest.approx(w.act_mu_s[0] / (2 * math.sqrt(w.act_m_s2[0] * w.act_eps[0])), rel=1e-14)
    assert own["dead_time_s"] == w.tau_c_s[0]
    pump = next(d for d in scenario.disturbances if d.parameter == "pump_H0")
    assert (own["pump_scale"], own["pump_ramp_s"]) == (pump.scale, pump.ramp_s)
    # it inverts apply_parameters
    back = cal.current_parameters(cal.apply_parameters(scenario, SLOW))
    assert back == pytest.approx(SLOW, rel=1e-12)
    mixed = scenario.replace(well=w.replace(tau_c_s=(0.1, 0.2, 0.1)))
    with pytest.raises(ValueError, match=r"one actuator for every layer"):
        cal.current_parameters(mixed)


def test_fit_per_layer_lags_starts_from_the_common_lag(scenario):
    out = cal.fit_per_layer_lags(scenario, SLOW, maxfev=0, log=lambda s: None)
    assert out["lags_s"] == (7.0, 7.0, 7.0)
    assert out["cost"] == out["common_cost"]
    assert out["evaluations"] == 1
    common = cal.residuals(cal.pid_row(scenario, SLOW, "actuator"), cal.ACTUATOR_TARGETS)
    assert out["residuals"] == common
    with pytest.raises(ValueError, match=r"maxfev must be an integer >= 0"):
        cal.fit_per_layer_lags(scenario, SLOW, maxfev=-2)


@pytest.mark.slow
def test_calibration_does_not_depend_on_the_worker_count(scenario):
    sc = _compressed(scenario)
    one = cal.calibrate(sc, log=lambda s: None, workers=1, **REDUCED)
    lines: list[str] = []
    two = cal.calibrate(sc, log=lines.append, workers=2, **REDUCED)
    for f in dataclasses.fields(cal.CalibrationResult):
        if f.name in ("evaluations", "wall_s"):
            continue
        a, b = getattr(one, f.name), getattr(two, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b), f.name
        else:
            assert a == b, f.name
    assert two.evaluations >= one.evaluations  # plus the speculative runs
    assert lines and all(line.startswith("  ") for line in lines)


def _scipy_trace(f, x0, bounds, simplex, maxfev, xatol, fatol):
    from scipy.optimize import minimize

    seen = []

    def g(x):
        seen.append(np.array(x))
        return f(x)

    res = minimize(
        g,
        x0,
        method="Nelder-Mead",
        bounds=bounds,
        options={"maxfev": maxfev, "xatol": xatol, "fatol": fatol, "initial_simplex": simplex},
    )
    return np.asarray(res.x), seen


@pytest.mark.parametrize("maxfev", [3, 7, 40, 400])
@pytest.mark.parametrize("fn", ["rosenbrock", "kinked", "flat"])
def test_nelder_mead_visits_the_points_scipy_visits(fn, maxfev):
    """The bounded Nelder-Mead with look-ahead is SciPy's, point for point (the reference implementation)."""

    def f(x):
        if fn == "rosenbrock":
            return float((1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2)
        if fn == "kinked":
            return float(abs(x[0] - 0.3) + 2 * abs(x[1] + 0.7) + 0.1 * x[0] * x[1])
        return float(np.round(x[0] ** 2 + x[1] ** 2, 1))  # plateaus: ties and shrinks

    bounds = [(-1.0, 2.0), (-1.5, 1.0)]
    x0 = np.array([1.9, 0.9])
    simplex = np.array([x0, [2.2, 0.9], [1.9, 0.6]])  # one vertex outside: reflected into the bounds
    want_x, want_seen = _scipy_trace(f, x0, bounds, simplex, maxfev, 1e-6, 1e-9)
    seen, asked = [], []

    def g(x):
        seen.append(np.array(x))
        return f(x)

    got = cal._nelder_mead_bounded(g, x0, bounds, simplex, maxfev, 1e-6, 1e-9, asked.extend)
    assert np.array_equal(got, want_x)
    assert len(seen) == len(want_seen) and all(np.array_equal(a, b) for a, b in zip(seen, want_seen, strict=True))
    # the vertices and the reflections were announced before they were evaluated (the second points are a guess)
    announced = sum(any(np.array_equal(p, q) for q in asked) for p in seen)
    assert announced >= min(len(seen), 3)


def test_default_workers_from_the_environment(monkeypatch):
    monkeypatch.setenv(cal.WORKERS_ENV, "3")
    assert cal.default_workers() == 3
    for bad in ("0", "two"):
        monkeypatch.setenv(cal.WORKERS_ENV, bad)
        with pytest.raises(ValueError, match=cal.WORKERS_ENV):
            cal.default_workers()
    monkeypatch.delenv(cal.WORKERS_ENV)
    assert cal.default_workers() >= 1
