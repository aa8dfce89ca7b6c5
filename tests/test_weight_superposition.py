"""The weight search's designs by superposition (controllers.structures._weight_basis / _steps_for_weights) and
the weights the search finds, against the simulated designs and against the weights of the code before.

The search designs one MPC per candidate weight vector, on the generalized system's step response (2,000
samples for the settling check). For a large model the candidates of one loop (the other weights fixed) now
come from one simulation with an extra input and one series inverse and two FFT convolutions each; these tests
hold that to the simulation, and the weights to those the one-simulation-per-candidate search found.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.cascade import CascadeSettings
from controllers.factory import ControllerConfig
from controllers.fusion import FusionSettings
from controllers.mpc import MPCSettings
from controllers.pid import PIDSettings
from controllers.structures import (
    _simulate_step,
    _step_outputs,
    _step_outputs_many,
    _steps_for_weights,
    _weight_basis,
)
from controllers.weights import _analysis_config, _Responses, optimal_weights
from fmu_plant.linear import linearize
from fmu_plant.scaling import well_for_layers

GENERIC = ControllerConfig(
    pid=PIDSettings(kp_pct=3.0, ti_s=1.0, td_s=0.5),
    mpc=MPCSettings(q_weight=0.3, r_weight=5.0, correction=0.25),
    cascade=CascadeSettings(),
    fusion=FusionSettings(),
)

#: weights of optimal_weights as the search found them before the superposition (one simulated design per
#: candidate, commit 49adb2d), with the cache off: (case, settings) -> weights
BEFORE = {
    "3-layer": [0.08261718750000001, 0.34843750000000007, 0.0703125],
    "12-layer, coarse 6, 1 sweep, 100 samples": [
        0.06474609375000001,
        0.29804687500000004,
        0.04560546875,
        0.0654296875,
        0.2984375,
        0.046875,
        0.066015625,
        0.298828125,
        0.048046875,
        0.0666015625,
        0.29931640625,
        0.04892578125,
    ],
}
XTOL = 1e-4  #: optimal_weights' default bisection tolerance


def test_superposed_steps_equal_the_simulation(well):
    """Any weight of one loop from the basis of another weight: the step responses of every input to rounding."""
    model = linearize(well, te=1.0)
    ev = _Responses(model, _analysis_config(GENERIC, 3), 0.1, 150)
    base = ev.ctrl.design._parts
    w0 = np.array([0.2, 0.0, 0.7])
    parts = dataclasses.replace(base, w=w0)
    basis = _weight_basis(parts, 1, 600)
    d = np.array([0.0, 0.05, 0.5, 1.0])
    fast = _steps_for_weights(basis, d)
    for k, dk in enumerate(d):
        w = w0.copy()
        w[1] += dk
        ref, _ = _simulate_step(*parts.closed(w), 600)
        assert np.max(np.abs(fast[k] - ref)) <= 1e-13 * np.max(np.abs(ref)), dk


def test_stacked_step_outputs_equal_one_by_one(well):
    """The small model's candidates of one loop, stacked (_step_outputs_many): each response is that of
    _step_outputs bit for bit, and both are the simulated state response to rounding."""
    model = linearize(well, te=1.0)
    ev = _Responses(model, _analysis_config(GENERIC, 3), 0.1, 150)
    parts = ev.ctrl.design._parts
    systems = [parts.closed(np.array([0.2, w1, 0.7])) for w1 in (0.0, 0.05, 0.5, 1.0)]
    many = _step_outputs_many(systems, 723)  # the last block of 50 samples cut short
    assert len(many) == len(systems)
    for sys_, a in zip(systems, many, strict=True):
        np.testing.assert_array_equal(a, _step_outputs(*sys_, 723))
        ref, _ = _simulate_step(*sys_, 723)
        assert np.max(np.abs(a - ref)) <= 1e-12 * np.max(np.abs(ref))
    mixed = [systems[0], (np.eye(2) * 0.5, np.ones((2, 1)), np.ones((1, 2)))]  # other dimensions: one by one
    for sys_, a in zip(mixed, _step_outputs_many(mixed, 30), strict=True):
        np.testing.assert_array_equal(a, _step_outputs(*sys_, 30))


@pytest.mark.slow
def test_superposed_designs_equal_the_designed_controller():
    """A 12-layer well (sparse plant): the search's MPC for a weight vector (step coefficients, model horizon,
    gain of Eq. 16b) is the one PaperFusion.set_weights designs."""
    model = linearize(well_for_layers(12), te=1.0)
    ev = _Responses(model, _analysis_config(GENERIC, 12), 0.1, 150)
    w = np.linspace(0.1, 0.9, 12)
    cands = []
    for g in (0.0, 0.35, 1.0):
        w[4] = g
        cands.append(w.copy())
    other = cands[1].copy()
    other[0] = 0.55  # another loop's weight differs: not from this basis, designed the usual way
    cands.append(other)
    assert ev._superposed(4, cands[0])
    for (mpc, wv), cand in zip(ev._designs(4, cands), cands, strict=True):
        ev.ctrl.set_weights(cand)
        ref = ev.ctrl.mpc
        assert np.array_equal(wv, ev.ctrl.w) and mpc.Nm == ref.Nm
        np.testing.assert_allclose(mpc.a, ref.a, rtol=0, atol=1e-13 * np.max(np.abs(ref.a)))
        np.testing.assert_allclose(mpc._K, ref._K, rtol=0, atol=1e-10 * np.max(np.abs(ref._K)))


@pytest.mark.slow
def test_weights_as_before_three_layers(monkeypatch):
    """A 3-layer well (dense: every design simulated, the closed loops stacked as before); paper_flow_control's
    weights are held to 1e-12 by tests/test_controller_golden.py."""
    monkeypatch.setenv("WATERFLOOD_WEIGHT_CACHE", "0")
    wa = optimal_weights(linearize(well_for_layers(3), te=1.0), GENERIC)
    np.testing.assert_allclose(wa.weights, BEFORE["3-layer"], rtol=0, atol=XTOL)


@pytest.mark.slow
def test_weights_as_before_twelve_layers(monkeypatch):
    """The superposition on a 12-layer well (coarse grid and one sweep to keep it short): the same weights."""
    monkeypatch.setenv("WATERFLOOD_WEIGHT_CACHE", "0")
    model = linearize(well_for_layers(12), te=1.0)
    wa = optimal_weights(model, GENERIC, coarse=6, max_sweeps=1, n_steps=100)
    np.testing.assert_allclose(wa.weights, BEFORE["12-layer, coarse 6, 1 sweep, 100 samples"], rtol=0, atol=XTOL)


def test_settling_test_is_check_settling(well):
    """The search's own settling test (on the last half) decides as StructureModel.check_settling does."""
    from controllers.exceptions import ControllerSettingsError
    from controllers.structures import generalized_model
    from controllers.weights import _grows

    model = linearize(well, te=1.0)
    ctrl = _Responses(model, _analysis_config(GENERIC, 3), 0.1, 150).ctrl
    a = ctrl.design.step_coefficients(2000)
    k = np.arange(2000)
    for label, resp in (
        ("settles", a),
        ("grows late", a + 1e-9 * np.maximum(k - 1600, 0) ** 2),
        ("decays slowly", a + 1e-3 * 0.999**k),
        ("constant rate", a + 1e-9 * k),
    ):
        m = generalized_model(model, ctrl.pid, ctrl.decoupler, ctrl.w, "full", "closed-loop")
        m._cache["step"] = (resp, None)
        try:
            m.check_settling("fusion")
            official = False
        except ControllerSettingsError:
            official = True
        assert _grows(resp) == official, label
    assert _grows(a + 1e-9 * np.maximum(k - 1600, 0) ** 2)  # the growing case is one


@pytest.mark.parametrize("fft_out", [True, False])
def test_superposed_steps_in_buffers_equal_the_one_expression_form(monkeypatch, fft_out):
    """_steps_for_weights writes each candidate's products and transforms into reused buffers (and NumPy < 2,
    whose FFTs take no ``out``, into fresh arrays): the responses are those of the one-expression form
    ``a_b + d irfft(G Qb)[:K]`` of the code before, bit for bit."""
    from controllers import structures

    monkeypatch.setattr(structures, "_FFT_OUT", fft_out and structures._FFT_OUT)
    rng = np.random.default_rng(7)
    n, K = 4, 300
    a_b, q_b, y_z = rng.standard_normal((n, n, K)), rng.standard_normal((n, K)), 1e-2 * rng.standard_normal((n, K))
    q_z = np.concatenate([[0.0], 1e-3 * rng.standard_normal(K - 1)])
    d = np.array([0.02, -0.05, 0.0, 0.3])
    got = _steps_for_weights((a_b, q_b, y_z, q_z), d)
    r = structures._series_inverse(np.concatenate([np.ones((d.size, 1)), -d[:, None] * q_z[None, 1:]], axis=1))
    F = structures._fft_size(2 * K)
    g = np.fft.irfft(np.fft.rfft(y_z, F)[None] * np.fft.rfft(r, F)[:, None, :], F)[:, :, :K]
    Qb = np.fft.rfft(q_b, F)
    for k in range(d.size):
        G = np.fft.rfft(g[k], F)
        np.testing.assert_array_equal(got[k], a_b + d[k] * np.fft.irfft(G[:, None, :] * Qb[None, :, :], F)[:, :, :K])
