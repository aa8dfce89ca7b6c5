"""Table 3 performance metrics (cosim.metrics) against analytic signals and hand-computed numbers."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from cosim import metrics as m


# ---------------------------------------------------------------------------------------------------
# analytic signals
# ---------------------------------------------------------------------------------------------------
def second_order_step(t, zeta, wn):
    """Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), zero for t < 0."""
    t = np.asarray(t, dtype=float)
    wd = wn * math.sqrt(1 - zeta**2)
    tp = np.clip(t, 0.0, None)
    y = 1 - np.exp(-zeta * wn * tp) * (np.cos(wd * tp) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * tp))
    return np.where(t >= 0, y, 0.0)


def wn_for_peak(zeta, t_peak):
    """Natural frequency whose step response peaks at t_peak (pi / wd = t_peak)."""
    return math.pi / t_peak / math.sqrt(1 - zeta**2)


def theory_overshoot(zeta):
    return 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))


def first_order_step(t, tau):
    t = np.asarray(t, dtype=float)
    return np.where(t >= 0, 1 - np.exp(-np.clip(t, 0.0, None) / tau), 0.0)


def bump(t, width):
    """sin^2 pulse of unit height on [0, width], peak exactly 1 at width / 2, zero elsewhere."""
    t = np.asarray(t, dtype=float)
    return np.where((t >= 0) & (t <= width), np.sin(np.pi * t / width) ** 2, 0.0)


# ---------------------------------------------------------------------------------------------------
# overshoot
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("zeta", [0.2, 0.45, 0.7])
def test_overshoot_second_order_matches_theory(zeta):
    t = np.arange(0, 6000) * 0.01
    y = second_order_step(t, zeta, wn=2.3)
    assert m.overshoot_pct(t, y, 0.0, 60.0, 0.0, 1.0) == pytest.approx(theory_overshoot(zeta), rel=1e-3)


@pytest.mark.parametrize("zeta", [0.2, 0.45, 0.7])
def test_overshoot_downward_step_is_the_same(zeta):
    t = np.arange(0, 6000) * 0.01
    y = 5.0 - 2.0 * second_order_step(t, zeta, wn=2.3)  # 5 -> 3, dips below 3
    assert m.overshoot_pct(t, y, 0.0, 60.0, 5.0, 3.0) == pytest.approx(theory_overshoot(zeta), rel=1e-3)
    # the dip below the target is an overshoot, a rise above it would not be
    assert m.overshoot_pct(t, y, 0.0, 60.0, 5.0, 3.0) > 0


def test_overshoot_zero_when_target_never_passed():
    t = np.arange(0.0, 200.0)
    y = first_order_step(t, 10.0)
    assert m.overshoot_pct(t, y, 0.0, 200.0, 0.0, 1.0) == 0.0
    assert m.overshoot_pct(t, 2.0 - y, 0.0, 200.0, 2.0, 1.0) == 0.0


def test_overshoot_respects_window():
    # first above the target at the 6 s sample, peak at 10 s: the half-open window [0, 6) sees no overshoot
    t = np.arange(0.0, 100.0)
    y = second_order_step(t, 0.3, wn_for_peak(0.3, 10.0))
    assert y[5] < 1.0 < y[6]
    assert m.overshoot_pct(t, y, 0.0, 6.0, 0.0, 1.0) == 0.0
    assert m.overshoot_pct(t, y, 0.0, 7.0, 0.0, 1.0) == pytest.approx(100 * (y[6] - 1.0), rel=1e-12)
    assert m.overshoot_pct(t, y, 0.0, 11.0, 0.0, 1.0) == pytest.approx(theory_overshoot(0.3), rel=1e-12)
    # from 20.5 s on only the second peak (30 s) remains: 100 exp(-3 pi zeta / sqrt(1 - zeta^2))
    second = 100 * math.exp(-3 * math.pi * 0.3 / math.sqrt(1 - 0.3**2))
    assert m.overshoot_pct(t, y, 20.5, 100.0, 0.0, 1.0) == pytest.approx(second, rel=1e-9)


def test_overshoot_relative_to_step_size():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    y = np.array([1.0, 2.0, 3.5, 3.0])  # step 1 -> 3, peak 3.5: 0.5 / 2 = 25 %
    assert m.overshoot_pct(t, y, 0.0, 4.0, 1.0, 3.0) == pytest.approx(25.0, rel=1e-15)


# ---------------------------------------------------------------------------------------------------
# settling time
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("tau", [7.3, 20.0, 41.7])
def test_settling_time_first_order(tau):
    te = 1.0
    t = np.arange(0.0, 400.0, te)
    y = first_order_step(t, tau)
    assert m.settling_time(t, y, 0.0, 400.0, 0.0, 1.0) == pytest.approx(tau * math.log(1 / 0.02), abs=te)
    assert m.settling_time(t, y, 0.0, 400.0, 0.0, 1.0, band=0.05) == pytest.approx(tau * math.log(20), abs=te)
    # the first sample at or after tau ln(1/band): the exact sampled answer
    assert m.settling_time(t, y, 0.0, 400.0, 0.0, 1.0) == math.ceil(tau * math.log(50))


def test_settling_time_downward_and_offset_window():
    tau, tc = 12.0, 100.0
    t = np.arange(0.0, 400.0)
    y = 3.0 - 0.7 * first_order_step(t - tc, tau)  # 3 -> 2.3 at 100 s
    assert m.settling_time(t, y, tc, 400.0, 3.0, 2.3) == math.ceil(tau * math.log(50))  # 47 s after the step


def test_settling_time_nan_if_window_ends_before_settling():
    tau = 20.0
    t = np.arange(0.0, 400.0)
    y = first_order_step(t, tau)
    assert math.isnan(m.settling_time(t, y, 0.0, 70.0, 0.0, 1.0))  # settles at 78.2 s
    assert not math.isnan(m.settling_time(t, y, 0.0, 80.0, 0.0, 1.0))


def test_settling_time_counts_the_last_band_entry():
    # enters the band at 2 s, leaves it at 4 s, re-enters for good at 5 s
    t = np.arange(0.0, 8.0)
    y = np.array([0.0, 0.5, 0.99, 1.01, 1.05, 1.0, 1.0, 1.0])
    assert m.settling_time(t, y, 0.0, 8.0, 0.0, 1.0) == 5.0
    assert m.settling_time(t, y, 0.0, 8.0, 0.0, 1.0, band=0.1) == 2.0
    # inside from the first sample of the window: 0 after its start
    assert m.settling_time(t, y, 5.0, 8.0, 0.0, 1.0) == 0.0


# ---------------------------------------------------------------------------------------------------
# deviation, IAE, control change, events
# ---------------------------------------------------------------------------------------------------
def test_deviation_pct_bump():
    t = np.arange(0.0, 100.0)
    y = 2.5 - 0.2 * bump(t - 40.0, 20.0)  # dip of 0.2 at 50 s
    assert m.deviation_pct(t, y, 40.0, 100.0, 2.5) == pytest.approx(8.0, rel=1e-12)
    assert m.deviation_pct(t, y, 0.0, 40.0, 2.5) == 0.0
    # a reference per sample
    ref = np.where(t < 60.0, 2.5, 5.0)
    assert m.deviation_pct(t, y, 40.0, 100.0, ref) == pytest.approx(100 * 2.5 / 5.0, rel=1e-12)


def test_iae_ramp_is_the_rectangle_rule_triangle():
    T, te = 10.0, 0.5
    t = np.arange(0.0, T + te / 2, te)  # 0, 0.5, ..., 10: 21 samples
    r = np.full_like(t, 5.0)
    y = r - t  # r - y is the ramp t
    # each sample's error held over the following period: sum_{k=0}^{19} (k te) te = te^2 * 19*20/2 = 47.5
    assert m.iae(t, y, r) == pytest.approx(T**2 / 2 - T * te / 2, rel=1e-14)
    assert m.iae(t, y, r) == pytest.approx(47.5, rel=1e-14)
    assert m.iae(t, r + t, r) == pytest.approx(47.5, rel=1e-14)  # |.|: the sign does not matter
    # converges to the triangle area T^2/2 as te -> 0
    tf = np.linspace(0.0, T, 100001)
    assert m.iae(tf, -tf, 0.0) == pytest.approx(T**2 / 2, rel=1e-4)


def test_iae_window():
    te = 0.5
    t = np.arange(0.0, 10.0 + te / 2, te)
    e = t.copy()
    # [2, 6): samples 2.0 .. 5.5 each held 0.5 s: 0.5 * (2 + 2.5 + ... + 5.5) = 0.5 * 30 = 15
    assert m.iae(t, e, 0.0, 2.0, 6.0) == pytest.approx(15.0, rel=1e-14)
    # starting between samples: the 2.0 s sample is held over [2.25, 2.5): 15 - 0.25 * 2 = 14.5
    assert m.iae(t, e, 0.0, 2.25, 6.0) == pytest.approx(14.5, rel=1e-14)


def test_cumulative_control_change_1d_and_2d():
    u1 = [0.5, 0.5, 0.7, 0.6, 0.6, 0.2]  # 0 + 0.2 + 0.1 + 0 + 0.4 = 0.7
    assert m.cumulative_control_change(u1) == pytest.approx(0.7, rel=1e-14)
    u2 = [0.1, 0.3, 0.3, 0.3, 0.0, 0.5]  # 0.2 + 0.3 + 0.5 = 1.0
    assert m.cumulative_control_change(np.column_stack([u1, u2])) == pytest.approx(1.7, rel=1e-14)
    assert m.cumulative_control_change([0.4]) == 0.0


def test_step_events_piecewise_constant():
    t = np.arange(0.0, 10.0)
    r = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0 + 1e-13, 1.0, 3.5, 3.5])
    assert m.step_events(t, r) == [(3.0, 2.0, 1.0), (8.0, 1.0, 3.5)]
    assert m.step_events(t, np.ones(10)) == []


# ---------------------------------------------------------------------------------------------------
# a synthetic run in the paper's scenario
# ---------------------------------------------------------------------------------------------------
TE = 1.0
T_END = 600.0
STARTUP = {1: (2.0, 0.3, 10.0), 2: (1.5, 0.5, 12.0), 3: (3.0, 0.7, 16.0)}  # r(0), zeta, peak time
STEPS = {1: (150.0, 2.0, 1.0), 2: (300.0, 1.5, 2.5), 3: (300.0, 3.0, 3.7)}  # t, before, after
TAU = {1: 8.0, 2: 12.0, 3: 5.0}  # first-order set-point step responses
BUMP = {1: 0.1, 2: -0.2, 3: 0.148}  # flow disturbance heights at 470 s (bump on [450, 490])
H_START, H_END, H_ZETA, H_PEAK, H_BUMP = 1300.0, 1200.0, 0.5, 8.0, -30.0
U_INIT = {1: 0.45, 2: 0.4, 3: 0.2}  # first moves 0.05, 0, 0


def synthetic_run(disturbance=450.0):
    t = np.arange(0.0, T_END, TE)
    data = {"time": t}
    for i in (1, 2, 3):
        r0, zeta, tp = STARTUP[i]
        tc, rb, ra = STEPS[i]
        data[f"r[{i}]"] = np.where(t < tc, rb, ra)
        q = r0 * second_order_step(t, zeta, wn_for_peak(zeta, tp))
        q = q + (ra - rb) * first_order_step(t - tc, TAU[i])
        data[f"q[{i}]"] = q + BUMP[i] * bump(t - disturbance, 40.0)
    data["u[1]"] = np.where(t < 150.0, 0.5, 0.3)  # 0.2
    u2 = np.where(t < 300.0, 0.4, 0.6)
    u2[t == 450.0] = 0.7  # 0.2 + 0.1 + 0.1
    data["u[2]"] = u2
    data["u[3]"] = np.interp(t, [0.0, 300.0], [0.2, 0.5])  # monotone: 0.3
    for i, b0 in U_INIT.items():  # stem positions: only the first sample (the initial opening) is used
        data[f"beta_act[{i}]"] = np.full_like(t, b0)
    h = H_START + (H_END - H_START) * second_order_step(t, H_ZETA, wn_for_peak(H_ZETA, H_PEAK))
    data["H"] = h + H_BUMP * bump(t - disturbance, 40.0)
    data["Q"] = data["q[1]"] + data["q[2]"] + data["q[3]"]
    data["P"] = np.full_like(t, 12.0)  # an extra column, ignored
    return pd.DataFrame(data)


def expected_iae(df, i):
    """Sample-and-hold IAE by an explicit loop (independent of the vectorised implementation)."""
    t, r, q = df["time"].tolist(), df[f"r[{i}]"].tolist(), df[f"q[{i}]"].tolist()
    return sum(abs(r[k] - q[k]) * (t[k + 1] - t[k]) for k in range(len(t) - 1))


def test_run_metrics_synthetic_paper_scenario():
    df = synthetic_run()
    res = m.run_metrics(df)

    # start-up overshoot: every response peaks exactly at a sample, so the sampled value is the theory
    for i in (1, 2, 3):
        assert res[f"sigma_p_q[{i}]"] == pytest.approx(theory_overshoot(STARTUP[i][1]), rel=1e-9)
    assert res["sigma_p_q"] == pytest.approx(theory_overshoot(0.3), rel=1e-9)  # 37.2 %
    assert res["sigma_p_q"] == pytest.approx(37.23, abs=0.01)
    assert res["sigma_p_H"] == pytest.approx(theory_overshoot(H_ZETA), rel=1e-9)  # downward head step, 16.3 %

    # disturbance: bump height relative to the set-point then in force
    assert res["sigma_d_q[1]"] == pytest.approx(100 * 0.1 / 1.0, rel=1e-4)
    assert res["sigma_d_q[2]"] == pytest.approx(100 * 0.2 / 2.5, rel=1e-4)
    assert res["sigma_d_q[3]"] == pytest.approx(100 * 0.148 / 3.7, rel=1e-4)
    assert res["sigma_d_q"] == pytest.approx(10.0, rel=1e-4)
    assert res["sigma_d_H"] == pytest.approx(100 * 30.0 / 1200.0, rel=1e-9)

    # settling: first sample with e^{-k/tau} <= 0.02, i.e. k = ceil(tau ln 50): 32, 47, 20 s
    ts = {i: math.ceil(TAU[i] * math.log(50)) for i in (1, 2, 3)}
    assert ts == {1: 32, 2: 47, 3: 20}
    for i in (1, 2, 3):
        assert res[f"t_s[{i}]"] == ts[i]
    assert res["t_s"] == pytest.approx((32 + 47 + 20) / 3, rel=1e-15)
    assert res["t_s_max"] == 47.0

    assert res["t_s_settled"] == 3.0
    assert res["t_s_steps"] == 3.0

    # the first move from the initial openings (0.45 -> 0.5 on loop 1) counts
    assert res["Lu_first"] == pytest.approx(0.05, rel=1e-12)
    assert res["sum_Lu"] == pytest.approx(0.05 + 0.2 + 0.4 + 0.3, rel=1e-12)
    for i in (1, 2, 3):
        assert res[f"IAE[{i}]"] == pytest.approx(expected_iae(df, i), rel=1e-12)
    assert res["IAE"] == pytest.approx(sum(expected_iae(df, i) for i in (1, 2, 3)), rel=1e-12)

    head = ["sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "t_s_max", "t_s_settled", "t_s_steps"]
    assert list(res)[:11] == [*head, "sum_Lu", "Lu_first", "IAE"]
    assert set(res) == {
        *list(res)[:11],
        *(f"{k}[{i}]" for k in ("sigma_p_q", "sigma_d_q", "t_s", "IAE") for i in (1, 2, 3)),
    }


def test_run_metrics_settling_band_from_spec():
    res = m.run_metrics(synthetic_run(), m.Table3Spec(settling_band=0.05))
    ts = [math.ceil(TAU[i] * math.log(20)) for i in (1, 2, 3)]
    assert ts == [24, 36, 15]
    assert [res[f"t_s[{i}]"] for i in (1, 2, 3)] == ts
    assert res["t_s"] == pytest.approx(sum(ts) / 3, rel=1e-15)


def test_run_metrics_settling_window_ends_at_the_disturbance():
    # a disturbance at 310 s, before loops 2 (47 s) and 3 (20 s) have settled: their windows [300, 310) end
    # unsettled
    res = m.run_metrics(synthetic_run(disturbance=310.0), m.Table3Spec(disturbance_time_s=310.0))
    assert math.isnan(res["t_s[2]"])
    assert math.isnan(res["t_s[3]"])
    # t_s is the mean over the steps that settled, and says how many did
    assert res["t_s"] == 32.0
    assert (res["t_s_settled"], res["t_s_steps"]) == (1.0, 3.0)
    assert res["t_s_max"] == 32.0
    assert res["t_s[1]"] == 32.0
    # a window long enough for loop 3 but not for loop 2
    res = m.run_metrics(synthetic_run(disturbance=330.0), m.Table3Spec(disturbance_time_s=330.0))
    assert res["t_s"] == pytest.approx((32 + 20) / 2, rel=1e-15)
    assert (res["t_s_settled"], res["t_s_steps"]) == (2.0, 3.0)


def test_run_metrics_without_disturbance():
    df = synthetic_run()
    for spec in (m.Table3Spec(disturbance_time_s=None), m.Table3Spec(disturbance_time_s=5000.0)):
        res = m.run_metrics(df, spec)
        assert math.isnan(res["sigma_d_q"])
        assert math.isnan(res["sigma_d_H"])
        assert all(math.isnan(res[f"sigma_d_q[{i}]"]) for i in (1, 2, 3))
        # the 300 s steps' windows now run to the end and take in the 8 % and 4 % bumps (outside the 2 % band):
        # they settle when the bumps (450..490 s) are back inside the band
        assert res["t_s[2]"] > 150.0
        assert res["t_s[1]"] == 32.0


def test_run_metrics_disturbance_end_and_startup_end():
    df = synthetic_run()
    # a disturbance window [450, 465) ends before the 470 s peak: the deviation at 464 s is sin^2(pi 14/40)
    res = m.run_metrics(df, m.Table3Spec(disturbance_end_s=465.0))
    assert res["sigma_d_q[1]"] == pytest.approx(100 * 0.1 * math.sin(math.pi * 14 / 40) ** 2, rel=1e-6)
    # a start-up window ending at 9 s, before the 10 s peak of loop 1: its overshoot is the value at 9 s
    res = m.run_metrics(df, m.Table3Spec(startup_end_s=10.0))
    r0, zeta, tp = STARTUP[1]
    y9 = r0 * second_order_step(9.0, zeta, wn_for_peak(zeta, tp))
    assert res["sigma_p_q[1]"] == pytest.approx(100 * (y9 - r0) / r0, rel=1e-12)


def test_run_metrics_loop_starting_at_setpoint_has_no_startup_overshoot():
    df = synthetic_run()
    df["q[3]"] = df["r[3]"]
    res = m.run_metrics(df)
    assert math.isnan(res["sigma_p_q[3]"])
    assert res["sigma_p_q"] == pytest.approx(theory_overshoot(0.3), rel=1e-9)


def test_table3_rows_and_column_order():
    df = synthetic_run()
    calm = df.copy()
    for i in (1, 2, 3):
        calm[f"u[{i}]"] = 0.5
        calm[f"beta_act[{i}]"] = 0.5
    two = df.drop(columns=["r[3]", "q[3]", "u[3]", "beta_act[3]"])
    tab = m.table3({"PID": df, "MPC": calm, "two-loop": two})
    assert list(tab.index) == ["PID", "MPC", "two-loop"]
    assert list(tab.columns[:7]) == ["sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "sum_Lu", "IAE"]
    assert list(tab.columns[7:]) == [
        "t_s_max",
        "t_s_settled",
        "t_s_steps",
        "Lu_first",
        *(f"{k}[{i}]" for k in ("sigma_p_q", "sigma_d_q", "t_s", "IAE") for i in (1, 2, 3)),
    ]
    assert tab.loc["PID", "sum_Lu"] == pytest.approx(0.95, rel=1e-12)
    assert tab.loc["MPC", "sum_Lu"] == 0.0
    assert tab.loc["MPC", "IAE"] == pytest.approx(tab.loc["PID", "IAE"], rel=1e-15)
    assert tab.loc["two-loop", "sum_Lu"] == pytest.approx(0.65, rel=1e-12)
    assert math.isnan(tab.loc["two-loop", "IAE[3]"])
    assert tab.loc["two-loop", "t_s"] == pytest.approx((32 + 47) / 2, rel=1e-15)
    assert tab.loc["PID", "t_s"] == pytest.approx(33.0, rel=1e-15)


# ---------------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------------
def test_bad_input_low_level():
    t = np.arange(0.0, 10.0)
    y = np.linspace(0.0, 1.0, 10)
    with pytest.raises(ValueError, match=r"y and t must have the same length: expected 10, got 9"):
        m.overshoot_pct(t, y[:-1], 0.0, 10.0, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"r and t must have the same length"):
        m.iae(t, y, np.ones(11))
    with pytest.raises(ValueError, match=r"empty window"):
        m.overshoot_pct(t, y, 20.0, 30.0, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"empty window.*t1 > t0"):
        m.settling_time(t, y, 5.0, 5.0, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"empty window"):
        m.iae(t, y, 1.0, 10.5, None)
    y_nan = y.copy()
    y_nan[3] = np.nan
    with pytest.raises(ValueError, match=r"y must be finite.*nan at index 3"):
        m.deviation_pct(t, y_nan, 0.0, 10.0, 1.0)
    with pytest.raises(ValueError, match=r"y_start and y_target must differ"):
        m.overshoot_pct(t, y, 0.0, 10.0, 1.0, 1.0)
    with pytest.raises(ValueError, match=r"y_start and y_target must differ"):
        m.settling_time(t, y, 0.0, 10.0, 0.5, 0.5)
    with pytest.raises(ValueError, match=r"t must be strictly increasing"):
        m.step_events(t[::-1], y)
    with pytest.raises(ValueError, match=r"t is empty"):
        m.iae([], [], [])
    with pytest.raises(ValueError, match=r"band must be positive"):
        m.settling_time(t, y, 0.0, 10.0, 0.0, 1.0, band=0.0)
    with pytest.raises(ValueError, match=r"y_ref must be non-zero"):
        m.deviation_pct(t, y, 0.0, 10.0, 0.0)
    with pytest.raises(ValueError, match=r"u must be finite"):
        m.cumulative_control_change([0.1, np.inf])
    with pytest.raises(ValueError, match=r"u must be 1-D or 2-D"):
        m.cumulative_control_change(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match=r"u is empty"):
        m.cumulative_control_change([])


def test_bad_input_table():
    df = synthetic_run()
    with pytest.raises(ValueError, match=r"missing column\(s\) \['q\[2\]', 'H'\]"):
        m.run_metrics(df.drop(columns=["q[2]", "H"]))
    with pytest.raises(ValueError, match=r"missing column\(s\) \['time'\]"):
        m.run_metrics(df.drop(columns=["time"]))
    with pytest.raises(ValueError, match=r"no set-point column.*'r\[1\]'"):
        m.run_metrics(df.drop(columns=["r[1]", "r[2]", "r[3]"]))
    with pytest.raises(ValueError, match=r"missing column\(s\) \['r\[2\]'\]"):
        m.run_metrics(df.drop(columns=["r[2]"]))
    bad = df.copy()
    bad.loc[7, "q[1]"] = np.nan
    with pytest.raises(ValueError, match=r"column 'q\[1\]' must be finite.*index 7"):
        m.run_metrics(bad)
    with pytest.raises(ValueError, match=r"column 'time' is empty"):
        m.run_metrics(df.iloc[:0])
    with pytest.raises(ValueError, match=r"run 'MPC': results table is missing column\(s\) \['u\[1\]'\]"):
        m.table3({"PID": df, "MPC": df.drop(columns=["u[1]"])})
    with pytest.raises(ValueError, match=r"runs is empty"):
        m.table3({})


def test_bad_spec():
    with pytest.raises(ValueError, match=r"settling_band must be a positive fraction"):
        m.Table3Spec(settling_band=-0.02)
    with pytest.raises(ValueError, match=r"disturbance_end_s must be after disturbance_time_s"):
        m.Table3Spec(disturbance_time_s=450.0, disturbance_end_s=400.0)
    with pytest.raises(ValueError, match=r"disturbance_time_s must be finite"):
        m.Table3Spec(disturbance_time_s=math.nan)


# ---------------------------------------------------------------------------------------------------
# sum L_u and the first move
# ---------------------------------------------------------------------------------------------------
def test_cumulative_control_change_counts_the_first_move():
    u = np.array([[0.3, 0.6], [0.3, 0.5], [0.4, 0.5]])  # between samples: 0.1 + 0.1 = 0.2
    assert m.cumulative_control_change(u) == pytest.approx(0.2, rel=1e-14)
    # from (0, 0): first move 0.3 + 0.6
    assert m.cumulative_control_change(u, [0.0, 0.0]) == pytest.approx(1.1, rel=1e-14)
    assert m.cumulative_control_change(u, u[0]) == pytest.approx(0.2, rel=1e-14)
    assert m.cumulative_control_change([0.25], 0.5) == pytest.approx(0.25, rel=1e-14)
    assert m.cumulative_control_change([0.5, 0.7], [0.2]) == pytest.approx(0.5, rel=1e-14)


def test_run_metrics_first_move_option_and_sources():
    df = synthetic_run()
    # the first move of each loop by hand: |0.5 - 0.45| + |0.4 - 0.4| + |0.2 - 0.2|; between samples 0.9
    with_first = m.run_metrics(df)
    without = m.run_metrics(df, m.Table3Spec(count_first_move=False))
    assert with_first["sum_Lu"] == pytest.approx(0.95, rel=1e-12)
    assert without["sum_Lu"] == pytest.approx(0.9, rel=1e-12)
    assert without["Lu_first"] == pytest.approx(0.05, rel=1e-12)  # still reported
    # an explicit argument wins over the beta_act columns
    explicit = m.run_metrics(df, initial_openings=[0.0, 0.0, 0.0])
    assert explicit["Lu_first"] == pytest.approx(0.5 + 0.4 + 0.2, rel=1e-12)
    assert explicit["sum_Lu"] == pytest.approx(1.1 + 0.9, rel=1e-12)
    # without beta_act columns the initial openings must be given, or the first move left out
    bare = df.drop(columns=["beta_act[1]", "beta_act[2]", "beta_act[3]"])
    with pytest.raises(ValueError, match=r"initial openings are unknown.*beta_act\[1\].*count_first_move=False"):
        m.run_metrics(bare)
    res = m.run_metrics(bare, m.Table3Spec(count_first_move=False))
    assert res["sum_Lu"] == pytest.approx(0.9, rel=1e-12)
    assert math.isnan(res["Lu_first"])
    assert m.table3({"x": bare}, initial_openings=[0.45, 0.4, 0.2]).loc["x", "sum_Lu"] == pytest.approx(0.95)
    with pytest.raises(ValueError, match=r"initial_openings must be 3 finite openings"):
        m.run_metrics(df, initial_openings=[0.1, 0.2])


# ---------------------------------------------------------------------------------------------------
# per-step table on analytic signals
# ---------------------------------------------------------------------------------------------------
def one_loop(t, r, q, **extra):
    """A one-loop results table (u, H constant: only the flow matters here)."""
    return pd.DataFrame({"time": t, "r[1]": r, "q[1]": q, "u[1]": 0.5, "H": 600.0, "beta_act[1]": 0.5, **extra})


def second_order_settling(zeta, wn, band):
    """Continuous 2 % settling time of the underdamped unit step, from the analytic response: the last
    extremum outside the band (at k pi / wd), then the band crossing after it by root finding."""
    from scipy.optimize import brentq

    wd = wn * math.sqrt(1 - zeta**2)
    k = 1
    while abs(second_order_step(k * math.pi / wd, zeta, wn) - 1) > band:
        k += 1
    lo, hi = (k - 1) * math.pi / wd, k * math.pi / wd
    return brentq(lambda x: abs(second_order_step(x, zeta, wn) - 1) - band, lo, hi, xtol=1e-12)


def test_step_metrics_first_order_steps():
    te, tau, A = 1.0, 8.0, 0.8
    t = np.arange(0.0, 400.0, te)
    r = np.where(t < 100.0, 2.0, 2.0 + A)
    q = 2.0 + A * first_order_step(t - 100.0, tau)
    steps = m.step_metrics(one_loop(t, r, q))
    assert list(steps.columns) == list(m.STEP_COLUMNS)
    assert len(steps) == 1  # the flow starts at its set-point: no start-up row
    row = steps.iloc[0]
    assert (row["layer"], row["kind"], row["step_time_s"], row["window_end_s"]) == (1, "set-point", 100.0, 400.0)
    assert (row["from"], row["to"]) == (2.0, 2.0 + A)
    assert row["overshoot_pct"] == 0.0
    assert row["settled"]
    assert row["settling_time_s"] == math.ceil(tau * math.log(50))  # first sample with e^{-k/tau} <= 2 %
    assert row["band"] == pytest.approx(0.02 * A, rel=1e-12)
    assert row["band_pct"] == pytest.approx(2.0, rel=1e-12)
    assert row["noise_sigma"] == 0.0
    # sample-and-hold IAE of A e^{-k te/tau}, k = 0..299: a geometric series
    geometric = A * te * (1 - math.exp(-300 * te / tau)) / (1 - math.exp(-te / tau))
    assert row["IAE"] == pytest.approx(geometric, rel=1e-12)


@pytest.mark.parametrize("zeta", [0.25, 0.45, 0.6])
def test_step_metrics_second_order_overshoot_and_settling(zeta):
    te = 0.01
    wn = wn_for_peak(zeta, 5.0)  # the peak lands on a sample (5 s after the step)
    t = np.arange(0.0, 120.0, te)
    r = np.where(t < 20.0 - te / 2, 1.0, 3.0)
    q = 1.0 + 2.0 * second_order_step(np.round(t - 20.0, 9), zeta, wn)
    row = m.step_metrics(one_loop(t, r, q)).iloc[0]
    assert row["overshoot_pct"] == pytest.approx(theory_overshoot(zeta), rel=1e-6)
    # the sampled settling time is the first sample after the last exit from the band
    assert row["settling_time_s"] == pytest.approx(second_order_settling(zeta, wn, 0.02), abs=te)
    # the same signal stepping down: the same overshoot and settling time
    down = m.step_metrics(one_loop(t, 4.0 - r, 4.0 - q)).iloc[0]
    assert down["overshoot_pct"] == pytest.approx(row["overshoot_pct"], rel=1e-9)
    assert down["settling_time_s"] == row["settling_time_s"]


def test_step_metrics_start_up_row_matches_sigma_p():
    df = synthetic_run()
    steps = m.step_metrics(df)
    res = m.run_metrics(df)
    start = steps[steps["kind"] == "start-up"].set_index("layer")
    assert list(start.index) == [1, 2, 3]
    for i in (1, 2, 3):
        # every start-up peak is inside both windows ([0, 150) here, Table 3's per-loop window is longer)
        assert start.loc[i, "overshoot_pct"] == pytest.approx(res[f"sigma_p_q[{i}]"], rel=1e-12)
        assert start.loc[i, "from"] == 0.0
        assert start.loc[i, "to"] == STARTUP[i][0]
        assert start.loc[i, "window_end_s"] == 150.0  # the next event of any loop: loop 1's step
    points = steps[steps["kind"] == "set-point"]
    assert [tuple(x) for x in points[["layer", "step_time_s", "window_end_s"]].to_numpy()] == [
        (1, 150.0, 300.0),
        (2, 300.0, 450.0),
        (3, 300.0, 450.0),
    ]
    assert list(points["settling_time_s"]) == [32.0, 47.0, 20.0]
    # Table 3's t_s is the mean of these rows
    assert res["t_s"] == pytest.approx(points["settling_time_s"].mean(), rel=1e-15)
    # the IAE of the windows adds up to the run's IAE minus what lies after the last window start
    for i in (1, 2, 3):
        rows = steps[steps["layer"] == i]
        tail = m.iae(df["time"], df[f"q[{i}]"], df[f"r[{i}]"], rows["window_end_s"].max(), None)
        gaps = m.iae(df["time"], df[f"q[{i}]"], df[f"r[{i}]"], 150.0, 300.0) if i > 1 else 0.0
        assert rows["IAE"].sum() + tail + gaps == pytest.approx(res[f"IAE[{i}]"], rel=1e-12)


def test_step_windows_end_at_the_next_event():
    t = np.arange(0.0, 300.0)
    r1 = np.where(t < 50.0, 1.0, 2.0)
    r2 = np.where(t < 80.0, 1.0, 1.5)
    q1 = 1.0 + first_order_step(t - 50.0, 5.0)
    q2 = 1.0 + 0.5 * first_order_step(t - 80.0, 5.0)
    df = pd.DataFrame({"time": t, "r[1]": r1, "r[2]": r2, "q[1]": q1, "q[2]": q2})
    ends = m.step_metrics(df, m.Table3Spec(disturbance_time_s=None)).set_index("layer")["window_end_s"]
    assert ends.to_dict() == {1: 80.0, 2: 300.0}  # loop 2's step ends loop 1's window; the run ends at 300 s
    # the disturbance instant and the end of its window are events too
    spec = m.Table3Spec(disturbance_time_s=200.0, disturbance_end_s=250.0)
    ends = m.step_metrics(df, spec).set_index("layer")["window_end_s"]
    assert ends.to_dict() == {1: 80.0, 2: 200.0}
    df2 = df.assign(**{"r[2]": 1.0, "q[2]": 1.0})
    spec = m.Table3Spec(disturbance_time_s=20.0, disturbance_end_s=40.0)
    assert m.step_metrics(df2, spec)["window_end_s"].tolist() == [300.0]  # both before the step: it runs to the end


def test_wave_code_transitions_are_steps():
    # a square wave set-point (a wave code): every transition is a step with its own window
    tau, half = 4.0, 50.0
    t = np.arange(0.0, 600.0)
    r = np.where(t < 200.0, 1.0, np.where(((t - 200.0) // half) % 2 == 0, 2.0, 1.0))
    q = np.empty_like(t)
    y = 1.0
    for k, rk in enumerate(r):  # exact first-order response sampled at 1 s, held set-point
        q[k] = y
        y = rk + (y - rk) * math.exp(-1.0 / tau)
    steps = m.step_metrics(one_loop(t, r, q), m.Table3Spec(disturbance_time_s=None))
    assert len(steps) == 8
    assert steps["step_time_s"].tolist() == [200.0 + half * j for j in range(8)]
    assert steps["from"].tolist() == [1.0, 2.0] * 4
    assert steps["to"].tolist() == [2.0, 1.0] * 4
    assert steps["window_end_s"].tolist() == [250.0 + half * j for j in range(8)]
    # j samples after a transition the error is e^{-j/tau} of the step: settled after ceil(tau ln 50) samples
    assert steps["settling_time_s"].tolist() == [math.ceil(tau * math.log(50))] * 8
    assert steps["overshoot_pct"].tolist() == [0.0] * 8
    assert steps["settled"].all()


def test_step_that_never_settles():
    t = np.arange(0.0, 400.0)
    r = np.where(t < 100.0, 1.0, 2.0)
    # a sustained oscillation of 0.1 around the new set-point: outside the 2 % band forever
    q = np.where(t < 100.0, 1.0, 2.0 + 0.1 * np.sin(2 * np.pi * (t - 100.0) / 17.0 + 0.3))
    df = one_loop(t, r, q)
    row = m.step_metrics(df).iloc[0]
    assert not row["settled"]
    assert math.isnan(row["settling_time_s"])
    assert row["band"] == pytest.approx(0.02, rel=1e-12)
    res = m.run_metrics(df)
    assert math.isnan(res["t_s"])
    assert (res["t_s_settled"], res["t_s_steps"]) == (0.0, 1.0)
    # with a band wider than the oscillation it is settled from the step sample on
    row = m.step_metrics(df, m.Table3Spec(settling_band=0.2)).iloc[0]
    assert row["settled"]
    assert row["settling_time_s"] == 0.0


def test_ramp_is_one_step():
    t = np.arange(0.0, 200.0)
    r = np.interp(t, [0.0, 50.0, 60.0, 200.0], [1.0, 1.0, 2.0, 2.0])
    assert m.step_events(t, r) == [(51.0, 1.0, 2.0)]
    # up and back down on consecutive samples is no step
    assert m.step_events(np.arange(4.0), [1.0, 2.0, 1.0, 1.0]) == []


# ---------------------------------------------------------------------------------------------------
# settling under measurement noise
# ---------------------------------------------------------------------------------------------------
def test_robust_sigma_of_gaussian_noise_with_outliers():
    rng = np.random.default_rng(7)
    x = rng.normal(0.3, 0.05, 20000)
    assert m.robust_sigma(x) == pytest.approx(0.05, rel=0.03)
    x[:1000] += 5.0  # 5 % gross outliers barely move it (the sample standard deviation grows 20-fold)
    assert m.robust_sigma(x) == pytest.approx(0.05, rel=0.1)
    assert np.std(x) > 20 * 0.05


def test_meter_noise_sigma_from_measured_minus_true():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 3000.0)
    q = 2.0 + 0.1 * np.sin(t / 50.0)
    sigma = 0.04
    y = q + rng.normal(0.0, sigma, t.size)
    held = rng.random(t.size) < 0.2
    y_held = y.copy()
    y_held[held] = 10.0  # lost samples carry an old, here absurd, value: they must not count
    df = one_loop(t, q, q, **{"y_meas[1]": y_held, "anom.held": held.astype(float)})
    assert m.meter_noise_sigma(df)[0] == pytest.approx(sigma, rel=0.05)
    assert m.meter_noise_sigma(one_loop(t, q, q))[0] == 0.0  # no meter column: no allowance
    assert m.meter_noise_sigma(one_loop(t, q, q, **{"y_meas[1]": q}))[0] == 0.0  # a noise-free meter


def test_settling_band_accounts_for_noise():
    rng = np.random.default_rng(11)
    tau, sigma, sigma_q = 10.0, 0.05, 0.01
    t = np.arange(0.0, 600.0)
    r = np.where(t < 100.0, 1.0, 2.0)
    # the true flow carries a little noise (what the loop makes of the meter noise), the meter much more
    q = 1.0 + first_order_step(t - 100.0, tau) + rng.normal(0.0, sigma_q, t.size)
    y = q + rng.normal(0.0, sigma, t.size)
    df = one_loop(t, r, q, **{"y_meas[1]": y})

    def the_step(spec=None):
        steps = m.step_metrics(df, spec or m.Table3Spec())
        return steps[steps["kind"] == "set-point"].iloc[0]  # the noisy flow does not start at its set-point

    # the plain 2 % band (0.02) is two sigma_q wide: the noisy flow leaves it again and again
    plain = the_step(m.Table3Spec(noise_k=0.0))
    assert plain["band"] == pytest.approx(0.02, rel=1e-12)
    assert (not plain["settled"]) or plain["settling_time_s"] > 200.0
    row = the_step()
    assert row["noise_sigma"] == pytest.approx(sigma, rel=0.1)
    assert row["band"] == pytest.approx(2 * row["noise_sigma"], rel=1e-12)
    assert row["band_pct"] == pytest.approx(100 * row["band"], rel=1e-12)
    assert row["settled"]
    # e^{-t/tau} = band -/+ the flow's own noise: between tau ln(1/(band+4 sigma_q)) and tau ln(1/(band-4 sigma_q))
    lo = tau * math.log(1 / (row["band"] + 4 * sigma_q))
    hi = tau * math.log(1 / (row["band"] - 4 * sigma_q)) + 1.0
    assert lo <= row["settling_time_s"] <= hi, (lo, row["settling_time_s"], hi)
    # a given noise level overrides the estimate
    given = the_step(m.Table3Spec(noise_sigma=0.1, noise_k=3.0))
    assert given["band"] == pytest.approx(0.3, rel=1e-12)
    assert given["noise_sigma"] == 0.1
    # Table 3's t_s uses the same band
    assert m.run_metrics(df)["t_s"] == row["settling_time_s"]


def test_step_table_of_several_runs():
    df = synthetic_run()
    tab = m.step_table({"PID": df, "MPC": df})
    assert list(tab.columns) == ["controller", *m.STEP_COLUMNS]
    assert tab["controller"].tolist() == ["PID"] * 6 + ["MPC"] * 6
    assert tab["settled"].dtype == bool
    with pytest.raises(ValueError, match=r"run 'MPC': results table is missing column\(s\) \['q\[1\]'\]"):
        m.step_table({"PID": df, "MPC": df.drop(columns=["q[1]"])})
    with pytest.raises(ValueError, match=r"runs is empty"):
        m.step_table({})


def test_bad_input_steps_and_noise():
    df = synthetic_run()
    with pytest.raises(ValueError, match=r"noise_k must be a finite number >= 0"):
        m.Table3Spec(noise_k=-1.0)
    with pytest.raises(ValueError, match=r"noise_sigma must be finite numbers >= 0"):
        m.Table3Spec(noise_sigma=(0.1, math.nan))
    with pytest.raises(ValueError, match=r"noise_sigma must not be empty"):
        m.Table3Spec(noise_sigma=())
    with pytest.raises(ValueError, match=r"count_first_move must be True or False"):
        m.Table3Spec(count_first_move=1)
    with pytest.raises(ValueError, match=r"noise_sigma must have one value per loop: expected 3, got 2"):
        m.step_metrics(df, m.Table3Spec(noise_sigma=(0.1, 0.2)))
    with pytest.raises(ValueError, match=r"band_min must be >= 0"):
        m.settling_time(np.arange(5.0), np.ones(5), 0.0, 5.0, 0.0, 1.0, band_min=-0.1)
    with pytest.raises(ValueError, match=r"u0 must have one value per loop: expected 2"):
        m.cumulative_control_change(np.zeros((3, 2)), [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"df must be a pandas DataFrame"):
        m.step_metrics({"time": [0.0]})
    with pytest.raises(ValueError, match=r"missing column\(s\) \['q\[2\]'\]"):
        m.step_metrics(df.drop(columns=["q[2]"]))
