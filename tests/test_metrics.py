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

    assert res["sum_Lu"] == pytest.approx(0.2 + 0.4 + 0.3, rel=1e-12)
    for i in (1, 2, 3):
        assert res[f"IAE[{i}]"] == pytest.approx(expected_iae(df, i), rel=1e-12)
    assert res["IAE"] == pytest.approx(sum(expected_iae(df, i) for i in (1, 2, 3)), rel=1e-12)

    assert list(res)[:8] == ["sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "t_s_max", "sum_Lu", "IAE"]
    assert set(res) == {
        *list(res)[:8],
        *(f"{k}[{i}]" for k in ("sigma_p_q", "sigma_d_q", "t_s", "IAE") for i in (1, 2, 3)),
    }


def test_run_metrics_settling_band_from_spec():
    res = m.run_metrics(synthetic_run(), m.Table3Spec(settling_band=0.05))
    ts = [math.ceil(TAU[i] * math.log(20)) for i in (1, 2, 3)]
    assert ts == [24, 36, 15]
    assert [res[f"t_s[{i}]"] for i in (1, 2, 3)] == ts
    assert res["t_s"] == pytest.approx(sum(ts) / 3, rel=1e-15)


def test_run_metrics_settling_window_ends_at_the_disturbance():
    # a disturbance at 310 s, before loop 2 (47 s) has settled: its window [300, 310) ends unsettled
    res = m.run_metrics(synthetic_run(disturbance=310.0), m.Table3Spec(disturbance_time_s=310.0))
    assert math.isnan(res["t_s[2]"])
    assert math.isnan(res["t_s"])
    assert res["t_s[1]"] == 32.0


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
    two = df.drop(columns=["r[3]", "q[3]", "u[3]"])
    tab = m.table3({"PID": df, "MPC": calm, "two-loop": two})
    assert list(tab.index) == ["PID", "MPC", "two-loop"]
    assert list(tab.columns[:7]) == ["sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "sum_Lu", "IAE"]
    assert list(tab.columns[7:]) == [
        "t_s_max",
        *(f"{k}[{i}]" for k in ("sigma_p_q", "sigma_d_q", "t_s", "IAE") for i in (1, 2, 3)),
    ]
    assert tab.loc["PID", "sum_Lu"] == pytest.approx(0.9, rel=1e-12)
    assert tab.loc["MPC", "sum_Lu"] == 0.0
    assert tab.loc["MPC", "IAE"] == pytest.approx(tab.loc["PID", "IAE"], rel=1e-15)
    assert tab.loc["two-loop", "sum_Lu"] == pytest.approx(0.6, rel=1e-12)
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
