"""Design models of the paper structures (Eq. 22-24a): the PID's state space, the closed inner loop and the
fusion's generalized system, each against a sample-by-sample simulation of the real controllers' laws."""

from __future__ import annotations

import numpy as np
import pytest

import controllers.structures as structures
from controllers.decoupler import StaticDecoupler
from controllers.exceptions import ControllerSettingsError
from controllers.pid import PID, PIDSettings
from controllers.structures import generalized_model, inner_loop_model, setpoint_matrix
from fmu_plant.linear import linearize


@pytest.fixture(scope="module")
def lin(well):
    return linearize(well, te=1.0)


@pytest.fixture(scope="module")
def dec(lin):
    return StaticDecoupler.from_linear_model(lin)


def _pid(**kw):
    return PID(PIDSettings(**kw), 3, 1.0)


@pytest.mark.parametrize(
    ("settings", "states_per_loop"),
    [
        ({}, 3),  # Table 3: integral, derivative filter, previous measurement
        ({"setpoint_weight": 0.4, "derivative_filter": 4.0}, 3),
        ({"td_s": 0.0}, 1),  # PI
        ({"ti_s": float("inf"), "td_s": 0.0}, 0),  # P only
    ],
)
def test_pid_state_space_is_the_pid_law(settings, states_per_loop):
    """PID.state_space() reproduces PID.step (unsaturated) sample by sample, in deviations from the bumpless
    start (r = y = y0 gives u0)."""
    pid = PID(PIDSettings(**settings), 3, 1.0)
    y0, u0 = np.array([2.0, 1.5, 3.0]), np.array([0.4, 0.5, 0.5])
    pid.reset(u0, y0)
    ss = pid.state_space()
    A, B, C, D = (np.asarray(M) for M in (ss.A, ss.B, ss.C, ss.D))
    assert A.shape == (3 * states_per_loop, 3 * states_per_loop) and ss.dt == 1.0
    rng = np.random.default_rng(1)
    s = np.zeros(A.shape[0])
    worst = 0.0
    for k in range(60):
        r = y0 + 0.02 * rng.standard_normal(3)
        y = y0 + 0.02 * rng.standard_normal(3)
        v = pid.step(float(k), y, r)
        assert np.all((v > 0) & (v < 1))  # never saturated: the linear law applies
        ry = np.concatenate([r - y0, y - y0])
        worst = max(worst, float(np.max(np.abs(v - (u0 + C @ s + D @ ry)))))
        s = A @ s + B @ ry
    assert worst <= 1e-12, worst


def _branches_step_response(lin, pid_settings, dec, w, S, horizon, size=1e-3):
    """Step responses du_M -> y by running the real PID (its own step()) and the decoupler on the linear plant,
    blended as the paper fusion blends: u = (1 - w) u_M + w D v (no clipping: small steps)."""
    A, B, C = (np.asarray(M) for M in (lin.ss.A, lin.ss.B, lin.ss.C))
    D = np.eye(3) if dec is None else dec.D
    out = np.empty((3, 3, horizon))
    for j in range(3):
        pid = PID(pid_settings, 3, 1.0)
        pid.reset(lin.beta_bar, lin.q_bar)
        x = np.zeros(A.shape[0])
        y = lin.q_bar.copy()
        u_m = lin.beta_bar.copy()
        u_m[j] += size
        for k in range(horizon):
            r_c = lin.q_bar + S @ (u_m - lin.beta_bar)
            v = pid.step(float(k), y, r_c)
            u = (1 - w) * u_m + w * (lin.beta_bar + D @ (v - lin.beta_bar))
            x = A @ x + B @ (u - lin.beta_bar)
            y = lin.q_bar + C @ x
            out[:, j, k] = (y - lin.q_bar) / size
    return out


@pytest.mark.parametrize(
    ("w", "setpoint_map", "use_dec"),
    [
        ((0.0, 0.0, 0.0), "full", True),
        ((1.0, 1.0, 1.0), "full", True),
        ((0.2, 0.6, 0.9), "full", True),
        ((0.0, 0.5, 1.0), "diagonal", True),
        ((0.3, 0.3, 0.3), "full", False),
    ],
)
def test_generalized_model_is_the_closed_loop_of_both_branches(lin, dec, w, setpoint_map, use_dec):
    """The step coefficients of the generalized system agree with a simulation of its two branches (1e-9)."""
    settings = PIDSettings()
    d = dec if use_dec else None
    gm = generalized_model(lin, PID(settings, 3, 1.0), d, w, setpoint_map)
    a = gm.step_coefficients(200)
    ref = _branches_step_response(lin, settings, d, np.array(w), setpoint_matrix(lin.gain, setpoint_map), 200)
    err = np.max(np.abs(a - ref))
    assert err <= 1e-9, err
    assert np.max(np.abs(a)) > 0.5  # a real response (m^3/h per unit opening), not two zeros agreeing


def test_inner_loop_model_is_the_closed_inner_loop(lin, dec):
    """The paper cascade's design model: set-point map -> decoupled PID -> plant, simulated with the real PID."""
    m = inner_loop_model(lin, _pid(), dec)
    ref = _branches_step_response(lin, PIDSettings(), dec, np.ones(3), lin.gain, 300)
    assert np.max(np.abs(m.step_coefficients(300) - ref)) <= 1e-9
    assert np.array_equal(m.weights, np.ones(3)) and m.form == "closed-loop"


@pytest.mark.parametrize("w", [(0.0, 0.0, 0.0), (0.4, 0.7, 0.1), (1.0, 1.0, 1.0)])
def test_full_setpoint_map_keeps_the_plant_gain(lin, dec, w):
    """With r_c = q_bar + G du_M the inner loops integrate to the flows u_M gives: dy/du_M = G for every w."""
    gm = generalized_model(lin, _pid(), dec, w)
    assert np.allclose(gm.gain, lin.gain, rtol=1e-9, atol=1e-12)
    assert np.allclose(gm.step_coefficients(2000)[:, :, -1], lin.gain, rtol=1e-6)


def test_diagonal_setpoint_map_gives_the_decoupled_gain(lin, dec):
    m = inner_loop_model(lin, _pid(), dec, "diagonal")
    assert np.allclose(m.gain, np.diag(np.diag(lin.gain)), atol=1e-9)


def test_zero_weights_give_the_plant(lin, dec):
    gm = generalized_model(lin, _pid(), dec, 0.0)
    assert np.max(np.abs(gm.step_coefficients(100) - lin.step_coefficients(100))) <= 1e-12


def test_superposition_form(lin, dec):
    """Eq. 23b's two copies: y = W T_c du_M + (I - W) G du_M; equal to the closed loop at w = 0 and w = 1 only."""
    pid = _pid()
    inner = inner_loop_model(lin, pid, dec).step_coefficients(300)
    plant = lin.step_coefficients(300)
    w = np.array([0.2, 0.6, 0.9])
    sup = generalized_model(lin, pid, dec, w, form="superposition")
    expected = w[:, None, None] * inner + (1 - w[:, None, None]) * plant
    assert np.max(np.abs(sup.step_coefficients(300) - expected)) <= 1e-12
    closed = generalized_model(lin, pid, dec, w).step_coefficients(300)
    assert np.max(np.abs(closed - expected)) > 1e-3  # the two readings differ in between
    for ends in (0.0, 1.0):
        a = generalized_model(lin, pid, dec, ends, form="superposition").step_coefficients(300)
        b = generalized_model(lin, pid, dec, ends).step_coefficients(300)
        assert np.max(np.abs(a - b)) <= 1e-12


@pytest.mark.parametrize("form", ["closed-loop", "superposition"])
def test_sparse_and_dense_step_responses_agree(lin, dec, form, monkeypatch):
    """The branch-by-branch (sparse) simulation used for large wells equals the dense block simulation."""
    w = (0.1, 0.5, 0.8)
    dense = generalized_model(lin, _pid(), dec, w, form=form).step_coefficients(700)
    monkeypatch.setattr(structures, "_SPARSE_FROM", 0)
    m = generalized_model(lin, _pid(), dec, w, form=form)
    part = m.step_coefficients(250)  # continued from the cached state
    sparse = m.step_coefficients(700)
    assert np.array_equal(part, sparse[:, :, :250])
    assert np.max(np.abs(dense - sparse)) <= 1e-12


def test_unstable_inner_loop_is_refused(lin, dec):
    m = inner_loop_model(lin, PID(PIDSettings(kp_pct=150.0), 3, 1.0), dec)
    with pytest.raises(ControllerSettingsError, match=r"cascade: the design model .* is unstable"):
        m.check_settling("cascade")


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda lin, dec: setpoint_matrix(lin.gain, "inverse"), r"setpoint_map must be one of \['full', 'diagonal'\]"),
        (
            lambda lin, dec: generalized_model(lin, _pid(), dec, 0.5, form="copies"),
            r"generalized_model must be one of \['closed-loop', 'superposition'\], got 'copies'",
        ),
        (lambda lin, dec: generalized_model(lin, _pid(), dec, (0.5, 1.5, 0.5)), r"weights must be in \[0, 1\]"),
        (lambda lin, dec: generalized_model(lin, _pid(), dec, (0.5, 0.5)), r"weights must have 3 values"),
        (
            lambda lin, dec: generalized_model(lin, PID(PIDSettings(), 3, 2.0), dec, 0.5),
            r"PID \(3 loops, te 2.0 s\) and design model \(3 layers, te 1.0 s\) differ",
        ),
        (lambda lin, dec: inner_loop_model(lin, _pid(), dec).step_coefficients(0), "horizon must be an integer >= 1"),
    ],
)
def test_bad_arguments(lin, dec, call, match):
    with pytest.raises(ControllerSettingsError, match=match):
        call(lin, dec)
