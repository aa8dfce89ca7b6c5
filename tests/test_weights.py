"""Optimal fusion weights (Sec. 3.3, Eq. 34-39) on either fusion structure: the numerical method against a
brute-force weight sweep, W* per loop, the Fig. 18 data, any number of loops, and the scenario path that
computes "optimal" weights for every caller."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controllers.cascade import CascadeSettings
from controllers.exceptions import ControllerSettingsError
from controllers.factory import ControllerConfig
from controllers.fusion import FusionSettings
from controllers.mpc import MPCSettings
from controllers.pid import PIDSettings
from controllers.weights import (
    RULE_LARGEST,
    RULE_SMALLEST,
    _Responses,
    first_peak_overshoot,
    fusion_step_response,
    optimal_weights,
    overshoot_curve,
    weight_ladder,
)
from fmu_plant.linear import linearize
from fmu_plant.scaling import well_for_layers

CONFIGS = {
    "paper": ControllerConfig(),
    "blend": ControllerConfig(
        cascade=CascadeSettings(structure="planned_output"), fusion=FusionSettings(structure="blend")
    ),
}


@pytest.fixture(scope="module")
def lin(well):
    return linearize(well, te=1.0)


@pytest.fixture(scope="module", params=["paper", "blend"])
def analysis(request, lin):
    return request.param, optimal_weights(lin, CONFIGS[request.param])


def test_first_peak_of_analytic_responses():
    t = np.arange(0, 60, 0.01)
    zeta, wn = 0.3, 1.0
    wd = wn * math.sqrt(1 - zeta**2)
    z = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    assert first_peak_overshoot(z) == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-4)
    # monotone first-order response: no peak, max - 1 (just below zero at the end of the window)
    z1 = 1 - np.exp(-t / 5.0)
    assert first_peak_overshoot(z1) == pytest.approx(-math.exp(-t[-1] / 5.0), abs=1e-12)
    # a first peak below the set-point (rise, dip, rise): negative
    z2 = np.concatenate([np.linspace(0, 0.9, 50), np.linspace(0.9, 0.8, 20), np.linspace(0.8, 1.0, 50)])
    assert first_peak_overshoot(z2) == pytest.approx(-0.1, abs=1e-12)


def _rule(grid, sigma, tol):
    """Eq. 39 on a grid, written out independently of the module's bisection."""
    free = sigma <= tol
    if free.all():
        return grid[np.argmax(sigma)]
    if not free.any():
        return grid[np.argmin(sigma)]
    if not free[-1]:
        return grid[np.nonzero(free)[0][-1]]  # largest overshoot-free weight
    return grid[np.nonzero(~free)[0][-1] + 1]  # smallest weight of the free set that reaches w = 1


def test_analysis_runs_on_the_chosen_structure(analysis):
    structure, wa = analysis
    assert wa.structure == structure and wa.step == 0.1 and wa.tol == 1e-3


@pytest.mark.slow
def test_brute_force_sweep_agrees(lin, analysis):
    """A sweep of 101 weights per loop (the other loops at the result) gives the same w* within 0.01, and the
    same overshoot-free set W*."""
    structure, wa = analysis
    grid = np.linspace(0.0, 1.0, 101)
    for i in range(lin.n_layers):
        sigma = overshoot_curve(lin, CONFIGS[structure], i, grid, wa.weights, n_steps=150)
        w_bf = _rule(grid, sigma, 1e-3)
        assert abs(w_bf - wa.weights[i]) <= 0.01, (structure, i, w_bf, wa.weights[i])
        assert wa.rule[i] == (RULE_LARGEST if sigma[-1] > 1e-3 else RULE_SMALLEST)
        inside = np.zeros(grid.size, dtype=bool)
        for lo, hi in wa.free_sets[i]:
            inside |= (grid >= lo - 1e-4) & (grid <= hi + 1e-4)
        near_edge = np.zeros(grid.size, dtype=bool)
        for lo, hi in wa.free_sets[i]:
            near_edge |= (np.abs(grid - lo) <= 0.011) | (np.abs(grid - hi) <= 0.011)
        assert np.array_equal(inside[~near_edge], (sigma <= 1e-3)[~near_edge]), (structure, i, wa.free_sets[i])


def test_optimal_weight_is_the_critical_point(lin, analysis):
    """At w* the first peak is at the set-point (within the tolerance): just overshoot-free; one step past it
    overshoots."""
    structure, wa = analysis
    cfg = CONFIGS[structure]
    for i in range(lin.n_layers):
        y = fusion_step_response(lin, cfg, i, wa.weights, 0.1, 150)
        assert first_peak_overshoot((y[:, i] - y[0, i]) / 0.1) <= 1e-3
        w = wa.weights.copy()
        w[i] = max(0.0, w[i] - 0.01) if wa.rule[i] == RULE_SMALLEST else min(1.0, w[i] + 0.01)
        y2 = fusion_step_response(lin, cfg, i, w, 0.1, 150)
        assert first_peak_overshoot((y2[:, i] - y2[0, i]) / 0.1) > 1e-3
    assert np.all((wa.weights >= 0) & (wa.weights <= 1))


def test_structures_give_different_weights(lin):
    """The paper fusion needs more cascade weight than the blend to lose the MPC's first peak."""
    paper = optimal_weights(lin, CONFIGS["paper"], max_sweeps=1)
    blend = optimal_weights(lin, CONFIGS["blend"], max_sweeps=1)
    assert np.all(np.abs(paper.weights - blend.weights) > 0.02), (paper.weights, blend.weights)


@pytest.mark.parametrize("w", [(0.1, 0.5, 0.9), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.3, 0.02, 0.7)])
def test_fast_linear_loop_is_the_paper_fusion(lin, w):
    """The analysis simulates the paper fusion's linear law directly; it equals the controller object's run."""
    ev = _Responses(lin, CONFIGS["paper"], 0.1, 120)
    ev.ctrl.set_weights(w)
    for loop in range(3):
        fast, slow = ev._simulate_paper(loop), ev._simulate_controller(loop)
        assert np.max(np.abs(fast - slow)) <= 1e-12, np.max(np.abs(fast - slow))


@pytest.mark.parametrize("n_layers", [1, pytest.param(5, marks=pytest.mark.slow)])
def test_any_number_of_loops(n_layers):
    """The analysis does not use the configured weights (three by default), only the structure."""
    model = linearize(well_for_layers(n_layers), te=1.0)
    cfg = ControllerConfig(
        pid=PIDSettings(kp_pct=3.0, ti_s=1.0, td_s=0.5),
        mpc=MPCSettings(q_weight=0.3, r_weight=5.0, correction=0.25),
    )
    assert len(cfg.fusion.weights) == 3
    wa = optimal_weights(model, cfg, coarse=11)
    assert wa.weights.shape == (n_layers,) and len(wa.free_sets) == n_layers and len(wa.rule) == n_layers
    for i in range(n_layers):
        y = fusion_step_response(model, cfg, i, wa.weights, 0.1, 150)
        assert first_peak_overshoot((y[:, i] - y[0, i]) / 0.1) <= 1e-3


def test_weight_ladder_is_fig18_data(lin):
    wa_w = np.array([0.0854, 0.0868, 0.0651])
    ladder = weight_ladder(lin, CONFIGS["paper"], wa_w, levels=6, n_steps=120)
    assert sorted(ladder) == [0, 1, 2]
    for i in range(3):
        ws = sorted(ladder[i])
        assert ws == sorted({0.0, 0.2, 0.4, 0.6, 0.8, 1.0, float(wa_w[i])})
        for w in ws:
            t, z = ladder[i][w]
            assert t[0] == 0.0 and t[-1] == 120.0 and z[0] == 0.0
            assert z[-1] == pytest.approx(1.0, abs=0.02)  # offset-free: every weight reaches the set-point
            ww = wa_w.copy()
            ww[i] = w
            y = fusion_step_response(lin, CONFIGS["paper"], i, ww, 0.1, 120)
            assert np.allclose(z, (y[:, i] - y[0, i]) / 0.1, atol=1e-12)
    with pytest.raises(ControllerSettingsError, match="levels must be an integer >= 2"):
        weight_ladder(lin, None, wa_w, levels=1)


def test_bad_arguments(lin):
    with pytest.raises(ControllerSettingsError, match="weight analysis needs step > 0"):
        optimal_weights(lin, step=0.0)
    with pytest.raises(ControllerSettingsError, match=r"loop must be an integer in \[0, 2\], got 3"):
        fusion_step_response(lin, None, 3, (0.5, 0.5, 0.5))
    with pytest.raises(ControllerSettingsError, match=r"weights must have 3 values"):
        weight_ladder(lin, None, (0.5, 0.5))


# ---------------------------------------------------------------------------------------------------
# one path for "optimal": the scenario layer computes them for library callers and the command line alike
# ---------------------------------------------------------------------------------------------------
def test_run_scenario_computes_optimal_weights():
    from cosim.design import design_model, fusion_weights
    from cosim.master import run_scenario
    from cosim.scenario import load_scenario

    sc = load_scenario("paper_flow_control").replace(duration_s=20.0)
    assert sc.fusion_weights == "optimal"
    expected = optimal_weights(design_model(sc), sc.controller_config)
    casc, res = run_scenario(sc, ["cascade", "fusion"])
    assert casc.weights is None and casc.meta == {}
    assert np.array_equal(res.weights, expected.weights)
    for i in range(3):
        assert np.all(res.table[f"ctrl.w[{i + 1}]"] == expected.weights[i])
    assert res.meta["weights_source"] == "optimal"
    assert res.meta["weight_analysis"].rule == expected.rule
    # weights given by the caller win; a scenario with fixed weights runs with them
    (given,) = run_scenario(sc, ["fusion"], weights=[0.2, 0.3, 0.4])
    assert given.weights.tolist() == [0.2, 0.3, 0.4] and given.meta["weights_source"] == "given"
    fixed = dataclasses.replace(sc, fusion_weights="fixed")
    fw = fusion_weights(fixed)
    assert fw.source == "configured" and fw.weights == (0.625, 0.57, 0.25) and fw.analysis is None


def test_fusion_weights_checks_given_weights():
    from cosim.design import fusion_weights
    from cosim.exceptions import ScenarioError
    from cosim.scenario import load_scenario

    sc = load_scenario("paper_flow_control")
    with pytest.raises(
        ScenarioError, match=r"fusion weights must be 3 numbers in \[0, 1\] \(one per layer\), got \[0.5, 2.0\]"
    ):
        fusion_weights(sc, [0.5, 2.0])
    with pytest.raises(ScenarioError, match=r"fusion weights must be 3 numbers in \[0, 1\]"):
        fusion_weights(sc, ["a", 0.1, 0.2])
