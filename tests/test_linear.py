"""Linear model for control design against the nonlinear dynamic model and independent references."""

from __future__ import annotations

import control
import numpy as np
import pytest

from fmu_plant.dynamics import WellDynamics
from fmu_plant.hydraulics import flow_sensitivity
from fmu_plant.linear import linearize


@pytest.fixture(scope="module")
def lin(well):
    return linearize(well, te=1.0)


def test_is_a_discrete_python_control_model(lin):
    assert isinstance(lin.ss, control.StateSpace)
    assert lin.ss.dt == 1.0
    assert lin.ss.ninputs == 3 and lin.ss.noutputs == 3
    # the dead times are states: tau_c = 2 s adds two samples of shift register per input, plus one for
    # the fractional wave delays
    assert lin.ss.nstates > 3 * 3 * 2


def test_static_gain_is_hydraulic_sensitivity(well, lin):
    assert np.allclose(control.dcgain(lin.ss), flow_sensitivity(well), rtol=1e-9)


def test_step_coefficients_match_python_control(well, lin):
    a = lin.step_coefficients(40)
    T = np.arange(41)
    for j in range(3):
        resp = control.forced_response(lin.ss, T, np.ones((3, 41)) * (np.arange(3) == j)[:, None])
        assert np.allclose(a[:, j, :], resp.outputs[:, 1:], rtol=1e-10, atol=1e-13)
    # dead time: nothing moves during the whole samples of tau_c, then every channel does
    d = int(lin.ss.dt and np.floor(max(well.tau_c_s) / lin.te))
    assert np.all(a[:, :, :d] == 0.0)
    assert np.all(a[:, :, d + 1] != 0.0)


def test_one_percent_steps_match_nonlinear_model(well, lin):
    """For 1 % opening steps the linear response matches the nonlinear model within 2 % of the final change."""
    horizon = 150
    a = lin.step_coefficients(horizon)
    for i in range(3):
        model = WellDynamics(well)
        beta = np.array(well.beta_init)
        beta[i] += 0.01
        ys = np.array([model.step(float(k), 1.0, beta)["q"] for k in range(horizon)]) - lin.q_bar
        lin_resp = a[:, i, :].T * 0.01
        final = ys[-1]
        err = np.max(np.abs(ys - lin_resp), axis=0)
        assert np.all(err <= 0.02 * np.abs(final)), (i, err / np.abs(final))


def test_bad_arguments(well, lin):
    with pytest.raises(ValueError, match="te must be a finite number > 0 s"):
        linearize(well, te=0.0)
    with pytest.raises(ValueError, match="horizon must be an integer >= 1"):
        lin.step_coefficients(0)


@pytest.mark.slow  # the default thread count is the slow part (its wake-ups)
def test_design_model_same_with_one_blas_thread(well):
    """linearize runs its exponentials with one BLAS thread; the numbers are those of the default thread count,
    and the thread counts are restored afterwards."""
    from threadpoolctl import threadpool_info

    from fmu_plant._blas import single_blas_thread
    from fmu_plant.linear import _linearize

    before = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    limited = linearize(well, te=1.0)
    free = _linearize(well, None, None, 1.0)  # the BLAS threads as they are
    for name in ("A", "B", "C", "gain", "q_bar", "beta_bar"):
        assert np.array_equal(getattr(limited, name), getattr(free, name)), name
    with single_blas_thread(), single_blas_thread():
        assert all(lib["num_threads"] == 1 for lib in threadpool_info() if lib["user_api"] == "blas")
    assert [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"] == before
