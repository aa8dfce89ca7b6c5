"""Steady-state hydraulics (Eq. 1-9, 11) against hand calculations and independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from fmu_plant import hydraulics as hy


# ---------------------------------------------------------------------------------------------------
# hand calculations
# ---------------------------------------------------------------------------------------------------
def test_eq1_layer_pressure():
    assert hy.layer_pressure(2.0, 1 / 2.23, 1.35) == pytest.approx(2.0 / 2.23 + 1.35, rel=1e-15)


def test_eq7_layer_flow_hand_calculation():
    # C = 1, k = 0.5, b = 1, P = 3:  q = (1 * sqrt(0.25 + 8) - 0.5) / 2 = (2.8722813232690143 - 0.5) / 2
    q = hy.layer_flow(3.0, 1.0, 0.5, 1.0)
    assert q == pytest.approx(1.1861406616345072, rel=1e-14)
    # the root satisfies nozzle law + Eq. 1:  P - (k q + b) = q^2 / C^2
    assert 3.0 - (0.5 * q + 1.0) == pytest.approx(q**2, rel=1e-14)


def test_eq7_zero_at_and_below_opening_pressure():
    assert hy.layer_flow(1.0, 2.0, 0.5, 1.0) == 0.0
    assert hy.layer_flow(0.2, 2.0, 0.5, 1.0) == 0.0
    # just above b the flow is ~ (P - b) / k (the layer resistance dominates), not a cancellation artefact
    assert hy.layer_flow(1.0 + 1e-12, 2.0, 0.5, 1.0) == pytest.approx(2e-12, rel=1e-6)


def test_eq7_printed_form_agrees():
    C, k, b = np.array([0.7, 1.1, 2.5]), np.array([0.45, 0.9, 0.6]), np.array([1.35, 2.07, 1.7])
    P = 5.0
    printed = (C * np.sqrt(C**2 * k**2 - 4 * (b - P)) - C**2 * k) / 2  # Eq. 7 as printed
    assert np.allclose(hy.layer_flow(P, C, k, b), printed, rtol=1e-13)


def test_eq9_nozzle_coefficient_hand_calculation():
    # d = 10 mm, C_m = 0.65, full opening: area ratio 0.6
    area = math.pi * 0.01**2 / 4
    c_si = 0.65 * area * 0.6 * math.sqrt(2 / (1000 * (1 - 0.36)))  # m^3/s per sqrt(Pa)
    expected = c_si * 3600 * 1000  # (m^3/h) per sqrt(MPa)
    assert expected == pytest.approx(6.16428, rel=1e-5)
    assert hy.nozzle_coefficient(1.0, 0.01, 0.65, 0.6, 20.0, 1000.0) == pytest.approx(expected, rel=1e-14)
    # equal percentage: closing by 1/2 of the stroke divides the area by sqrt(R)
    r = hy.nozzle_area_ratio(0.5, 0.6, 20.0)
    assert r == pytest.approx(0.6 / math.sqrt(20.0), rel=1e-14)


def test_eq11_gain_is_slope_of_characteristic():
    beta = np.linspace(0.05, 0.95, 7)
    h = 1e-6
    slope = (hy.nozzle_area_ratio(beta + h, 1.0, 20.0) - hy.nozzle_area_ratio(beta - h, 1.0, 20.0)) / (2 * h)
    assert np.allclose(hy.opening_gain(beta, 20.0), slope, rtol=1e-8)
    dC = hy.nozzle_coefficient_dbeta(beta, 0.01, 0.65, 0.6, 20.0, 1000.0)
    fd = (
        hy.nozzle_coefficient(beta + h, 0.01, 0.65, 0.6, 20.0, 1000.0)
        - hy.nozzle_coefficient(beta - h, 0.01, 0.65, 0.6, 20.0, 1000.0)
    ) / (2 * h)
    assert np.allclose(dC, fd, rtol=1e-7)


def test_eq5_lower_limit_matches_printed_formula(well):
    op = hy.operating_point(well)
    C, k, b = op.C, np.array(well.k_MPa_per_m3h), np.array(well.b_MPa)
    bmax = b.max()
    printed = np.sum((C * np.sqrt(C**2 * k**2 - 4 * (b - bmax)) - C**2 * k) / 2)
    assert hy.lower_flow_limit(C, k, b) == pytest.approx(printed, rel=1e-13)


def test_eq6_wellhead_section_and_pump(well):
    op = hy.operating_point(well)
    # Eq. 6: P = P0 - Q^2 / C0^2
    assert float(op.P0 - op.P) == pytest.approx(float(op.Q) ** 2 / well.C0_max**2, rel=1e-12)
    # pump curve: H = H0 - a Q^2 and P0 = rho g H
    assert float(op.H) == pytest.approx(700.0 - 2.08 * float(op.Q) ** 2, rel=1e-14)
    assert float(op.P0) == pytest.approx(1000 * 9.81 * float(op.H) * 1e-6, rel=1e-14)


def test_pump_efficiency_parabola():
    assert hy.pump_efficiency(7.5, 7.5, 0.82) == pytest.approx(0.82)
    assert hy.pump_efficiency(0.0, 7.5, 0.82) == 0.0
    assert hy.pump_efficiency(15.0, 7.5, 0.82) == 0.0
    assert hy.pump_efficiency(20.0, 7.5, 0.82) == 0.0  # clipped beyond 2 Q_bep


# ---------------------------------------------------------------------------------------------------
# operating point
# ---------------------------------------------------------------------------------------------------
def test_paper_initial_point_meets_setpoints(well):
    # the nozzle bores were sized so the initial openings give the paper's initial set-points
    op = hy.operating_point(well)
    assert np.allclose(op.q, [2.0, 1.5, 3.0], atol=5e-4), op.q


def test_mass_balance_and_layer_laws(well):
    rng = np.random.default_rng(4)
    beta = rng.uniform(0, 1, size=(200, 3))
    ops = hy.operating_point(well, beta)
    assert np.array_equal(ops.Q, ops.q.sum(axis=1))
    # every flowing layer obeys nozzle law + Eq. 1 at the common P
    k, b = np.array(well.k_MPa_per_m3h), np.array(well.b_MPa)
    lhs = ops.P[:, None] - (k * ops.q + b)
    flowing = ops.q > 0
    assert np.allclose(lhs[flowing], (ops.q / ops.C)[flowing] ** 2, rtol=1e-10, atol=1e-13)
    # non-flowing layers: P at or below b
    assert np.all(ops.P[:, None][~flowing.any(axis=1, keepdims=True)] <= b.max() + 1e-12)


def test_solver_against_brentq(well):
    """Independent reference: bracketed root of the pressure residual with scipy's brentq."""
    k, b = np.array(well.k_MPa_per_m3h), np.array(well.b_MPa)
    c = 1000 * 9.81 * 2.08e-6 + 1 / well.C0_max**2
    Ps = well.shutoff_pressure_MPa
    rng = np.random.default_rng(7)
    for _ in range(30):
        beta = rng.uniform(0, 1, 3)
        C = hy.nozzle_coefficients(well, beta)

        def residual(P, C=C):
            return hy.layer_flow(P, C, k, b).sum() - math.sqrt(max(Ps - P, 0.0) / c)

        P_ref = brentq(residual, b.min(), Ps, xtol=1e-15, rtol=1e-15)
        op = hy.operating_point(well, beta)
        assert float(op.P) == pytest.approx(P_ref, rel=1e-12, abs=1e-12)
        assert np.allclose(op.q, hy.layer_flow(P_ref, C, k, b), rtol=1e-10, atol=1e-12)


def test_scalar_solver_equals_vectorised(well):
    k, b = well.k_MPa_per_m3h, well.b_MPa
    c = 1000 * 9.81 * 2.08e-6 + 1 / well.C0_max**2
    rng = np.random.default_rng(11)
    C = hy.nozzle_coefficients(well, rng.uniform(0, 1, (50, 3)))
    P_vec, q_vec = hy.solve_flows(C, k, b, well.shutoff_pressure_MPa, c)
    for r in range(50):
        P, q = hy.solve_flows_scalar(tuple(C[r]), k, b, well.shutoff_pressure_MPa, c)
        assert P == pytest.approx(P_vec[r], rel=1e-14)
        assert np.allclose(q, q_vec[r], rtol=1e-13, atol=1e-15)


def test_edge_cases(well):
    # closed ground valve: no flow, the column rests at the lowest opening pressure
    op = hy.operating_point(well, beta0=0.0)
    assert float(op.Q) == 0.0 and float(op.P) == min(well.b_MPa)
    # pump too weak to open layer 2 (shut-off 2.0 MPa < b2 = 2.07): layer 2 takes nothing
    weak = well.replace(pump_H0_m=2.0e6 / (1000 * 9.81))
    op = hy.operating_point(weak)
    assert op.q[1] == 0.0 and op.q[0] > 0 and op.q[2] > 0
    # pump below every opening pressure: no flow, P is the pump's shut-off pressure
    dead = well.replace(pump_H0_m=1.0e6 / (1000 * 9.81))
    op = hy.operating_point(dead)
    assert float(op.Q) == 0.0 and float(op.P) == pytest.approx(dead.shutoff_pressure_MPa)


@pytest.mark.parametrize(
    ("beta", "beta0", "match"),
    [
        ([0.2, 0.3], None, "beta must have 3 values"),
        ([0.2, 1.3, 0.5], None, r"beta must be in \[0, 1\]"),
        ([0.2, np.nan, 0.5], None, "beta must be finite"),
        (None, -0.5, r"beta0 must be in \[0, 1\]"),
    ],
)
def test_bad_openings(well, beta, beta0, match):
    with pytest.raises(ValueError, match=match):
        hy.operating_point(well, beta, beta0)


def test_flow_sensitivity_against_finite_differences(well):
    beta = np.array([0.35, 0.5, 0.5])
    G = hy.flow_sensitivity(well, beta)
    h = 1e-6
    fd = np.empty((3, 3))
    for i in range(3):
        bp, bm = beta.copy(), beta.copy()
        bp[i] += h
        bm[i] -= h
        fd[:, i] = (hy.operating_point(well, bp).q - hy.operating_point(well, bm).q) / (2 * h)
    assert np.allclose(G, fd, rtol=1e-7, atol=1e-9), np.abs(G - fd).max()
    # opening one nozzle raises its own flow and lowers the others (interlayer interference)
    assert np.all(np.diag(G) > 0) and np.all(G[~np.eye(3, dtype=bool)] < 0)


# ---------------------------------------------------------------------------------------------------
# limits, curves, amplitude
# ---------------------------------------------------------------------------------------------------
def test_constraints_ok_at_paper_point(well):
    rep = hy.check_constraints(well, hy.operating_point(well))
    assert rep.ok and rep.violations == ()
    assert rep.q_max == pytest.approx(
        tuple((well.Pm_MPa - b) / k for k, b in zip(well.k_MPa_per_m3h, well.b_MPa, strict=True))
    )


def test_constraints_name_the_violated_limit(well):
    rep = hy.check_constraints(well, hy.operating_point(well, [0.0, 0.0, 0.0]))
    assert not rep.ok
    assert any(v.startswith("safety-pressure (Eq. 8)") for v in rep.violations)
    weak = well.replace(pump_H0_m=2.0e6 / (1000 * 9.81))
    rep = hy.check_constraints(weak, hy.operating_point(weak))
    assert any(v.startswith("all-layers-open (Eq. 4/5)") and "layer 2" in v for v in rep.violations)
    assert any(v.startswith("fracturing (Eq. 2)") for v in rep.violations)


def test_fracturing_range(well):
    fr = hy.fracturing_flow_range(well)
    C_full = hy.nozzle_coefficients(well, np.ones(3))
    k, b = np.array(well.k_MPa_per_m3h), np.array(well.b_MPa)
    assert fr.Q_min == pytest.approx(hy.layer_flow(2.07, C_full, k, b).sum())
    assert fr.Q_max == pytest.approx(hy.layer_flow(well.Pm_MPa, C_full, k, b).sum())
    assert fr.Q_min_as_printed == pytest.approx(well.C0_max * np.sum(np.sqrt(2.07 - b)))
    assert hy.fracturing_condition(2.07, b) and not hy.fracturing_condition(2.0, b)


def test_curves_cross_at_operating_point(well):
    op = hy.operating_point(well)
    cur = hy.pressure_flow_curves(well, [float(op.P)])
    assert cur["Q"][0] == pytest.approx(float(op.Q), rel=1e-12)
    assert cur["Q_supply"][0] == pytest.approx(float(op.Q), rel=1e-10)


def test_wave_code_amplitude_fig5(well):
    amp = hy.wave_code_amplitude(well, 2, 0.5, 0.75)
    assert amp.dq[1] > 0 and amp.dq[0] < 0 and amp.dq[2] < 0  # opening layer 2 robs the others
    assert amp.dP < 0 and amp.dP0 < 0 and amp.dQ > 0
    assert amp.dQ == pytest.approx(float(amp.dq.sum()), rel=1e-12)
    with pytest.raises(ValueError, match=r"layer must be an integer in 1\.\.3"):
        hy.wave_code_amplitude(well, 4, 0.5, 0.75)


def test_flow_at_pressure_is_the_pressure_limit(well):
    """Below this whole-well flow the post-valve pressure exceeds the limit, whatever the openings."""
    Q_lim = hy.flow_at_pressure(well, well.Pm_MPa)
    rng = np.random.default_rng(8)
    ops = hy.operating_point(well, rng.uniform(0, 1, (300, 3)))
    above = ops.P >= well.Pm_MPa
    assert above.any() and (~above).any()
    assert np.array_equal(above, ops.Q <= Q_lim)
    op = hy.operating_point(well)
    assert hy.flow_at_pressure(well, float(op.P)) == pytest.approx(float(op.Q), rel=1e-12)
