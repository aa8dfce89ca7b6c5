"""Optimal fusion weights (Sec. 3.3, Eq. 34-39): the numerical method against a brute-force weight sweep."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.exceptions import ControllerSettingsError
from controllers.weights import (
    RULE_LARGEST,
    RULE_SMALLEST,
    first_peak_overshoot,
    fusion_step_response,
    optimal_weights,
    overshoot_curve,
)
from fmu_plant.linear import linearize


@pytest.fixture(scope="module")
def lin(well):
    return linearize(well, te=1.0)


@pytest.fixture(scope="module")
def analysis(lin):
    return optimal_weights(lin)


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


def test_brute_force_sweep_agrees(lin, analysis):
    """A sweep of 101 weights per loop (the other loops at the result) gives the same w* within 0.01."""
    grid = np.linspace(0.0, 1.0, 101)
    for i in range(lin.n_layers):
        sigma = overshoot_curve(lin, None, i, grid, analysis.weights)
        w_bf = _rule(grid, sigma, 1e-3)
        assert abs(w_bf - analysis.weights[i]) <= 0.01, (i, w_bf, analysis.weights[i])
        assert analysis.rule[i] == (RULE_LARGEST if sigma[-1] > 1e-3 else RULE_SMALLEST)


def test_optimal_weight_is_the_critical_point(lin, analysis):
    """At w* the first peak is at the set-point (within the tolerance): just overshoot-free."""
    for i in range(lin.n_layers):
        y = fusion_step_response(lin, None, i, analysis.weights, 0.1, 150)
        sig = first_peak_overshoot((y[:, i] - y[0, i]) / 0.1)
        assert sig <= 1e-3
        w = analysis.weights.copy()
        w[i] = max(0.0, w[i] - 0.01) if analysis.rule[i] == RULE_SMALLEST else min(1.0, w[i] + 0.01)
        y2 = fusion_step_response(lin, None, i, w, 0.1, 150)
        assert first_peak_overshoot((y2[:, i] - y2[0, i]) / 0.1) > 1e-3  # one step past it overshoots
    assert np.all((analysis.weights >= 0) & (analysis.weights <= 1))


def test_bad_arguments(lin):
    with pytest.raises(ControllerSettingsError, match="weight analysis needs step > 0"):
        optimal_weights(lin, step=0.0)
