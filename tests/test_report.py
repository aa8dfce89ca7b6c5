"""Text reports (cosim.report): Table 3, the per-step table and the calibration, never printing NaN."""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest

from controllers.paper import PAPER_TABLE3
from cosim import metrics as m
from cosim.calibration import CalibrationResult, ProfilePoint
from cosim.report import format_calibration, format_step_table, format_table3


def _run(oscillate_loop2=False, noise=0.0):
    """Two loops: a first-order start-up and a step each; loop 2 may oscillate for ever after its step."""
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 400.0)
    r1 = np.where(t < 100.0, 1.0, 2.0)
    r2 = np.where(t < 200.0, 1.5, 1.0)
    q1 = np.where(t < 100.0, 1.0 - 0.5 * np.exp(-t / 5.0), 2.0 - np.exp(-(t - 100.0) / 5.0))
    q2 = np.where(t < 200.0, 1.5 - 0.5 * np.exp(-t / 5.0), 1.0 + 0.5 * np.exp(-(t - 200.0) / 5.0))
    if oscillate_loop2:
        q2 = np.where(t < 200.0, q2, 1.0 + 0.1 * np.sin((t - 200.0) / 3.0 + 1.0))
    y1 = q1 + rng.normal(0.0, noise, t.size) if noise else q1
    return pd.DataFrame(
        {
            "time": t,
            "r[1]": r1,
            "r[2]": r2,
            "q[1]": q1,
            "q[2]": q2,
            "y_meas[1]": y1,
            "y_meas[2]": q2,
            "u[1]": 0.5,
            "u[2]": 0.5,
            "beta_act[1]": 0.3,
            "beta_act[2]": 0.3,
            "H": np.where(t < 1.0, 650.0, 600.0),
        }
    )


SPEC = m.Table3Spec(disturbance_time_s=None)
NAN = re.compile(r"\bnan\b", re.IGNORECASE)


def test_format_table3_never_prints_nan():
    runs = {"pid": _run(), "mpc": _run(oscillate_loop2=True)}
    t3 = m.table3(runs, SPEC)
    assert math.isnan(t3.loc["pid", "sigma_d_q"])  # no disturbance: NaN in the table ...
    text = format_table3(t3)
    assert not NAN.search(text)  # ... a dash in print
    lines = text.splitlines()
    assert lines[0].split()[:2] == ["controller", "sigma_p"]
    pid, mpc = lines[2], lines[3]
    assert pid.startswith("pid")
    assert f"{t3.loc['pid', 't_s']:.1f}" in pid
    assert " - " in pid
    # one of the two steps of the mpc run never settles: a mean of one, and how many settled
    assert t3.loc["mpc", "t_s_settled"] == 1.0
    assert f"{t3.loc['mpc', 't_s']:.1f} (1/2)" in mpc
    assert "t_s (k/n): mean over the k of n set-point steps that settled" in text


def test_format_table3_no_step_settled_and_paper_rows():
    t3 = pd.DataFrame(
        {
            "sigma_p_q": [3.0, 1.0],
            "sigma_p_H": [math.nan, 0.5],
            "sigma_d_q": [2.0, 2.5],
            "sigma_d_H": [7.0, 7.5],
            "t_s": [math.nan, 40.0],
            "sum_Lu": [2.5, 2.6],
            "IAE": [70.0, 30.0],
            "t_s_settled": [0.0, 3.0],
            "t_s_steps": [3.0, 3.0],
        },
        index=pd.Index(["pid", "mpc"], name="run"),
    )
    text = format_table3(t3, PAPER_TABLE3)
    assert "not settled 0/3" in text
    assert not NAN.search(text)
    assert "paper, Table 3:" in text
    paper_pid = [ln for ln in text.splitlines() if ln.startswith("pid")][1]
    assert "13.65" in paper_pid and "62.0" in paper_pid and "5.826" in paper_pid
    assert "cascade" not in text  # only the runs in the table
    with pytest.raises(ValueError, match=r"t3 must be a pandas DataFrame"):
        format_table3({"pid": {}})


def test_format_step_table():
    steps = m.step_table({"pid": _run(noise=0.05), "mpc": _run(oscillate_loop2=True)}, SPEC)
    text = format_step_table(steps)
    assert not NAN.search(text)
    lines = text.splitlines()
    assert len(lines) == 2 + len(steps)
    unsettled = [ln for ln in lines if "not settled" in ln]
    assert len(unsettled) == 1
    # the oscillating loop-2 step of the mpc run: 1.5 -> 1.0 at 200 s, judged in +-2 % of 0.5 m3/h
    assert unsettled[0].split()[:4] == ["mpc", "2", "set-point", "200.0"]
    assert "+-0.0100 (2.0 %)" in unsettled[0]
    # the noisy meter of loop 1 widens its band to 2 sigma; the band and the noise are printed
    row = steps[(steps["controller"] == "pid") & (steps["layer"] == 1) & (steps["kind"] == "set-point")].iloc[0]
    assert row["band"] == pytest.approx(2 * row["noise_sigma"], rel=1e-12)
    noisy = next(ln for ln in lines if ln.startswith("pid") and "set-point" in ln and ln.split()[1] == "1")
    assert f"+-{row['band']:.4f} ({row['band_pct']:.1f} %; noise {row['noise_sigma']:.3g})" in noisy
    # one run without the controller column
    assert format_step_table(m.step_metrics(_run(), SPEC)).splitlines()[2].split()[0] == "1"
    with pytest.raises(ValueError, match=r"steps is missing column\(s\) \['band'"):
        format_step_table(steps.drop(columns=["band", "band_pct"]))


def _result(**changes):
    points = tuple(
        ProfilePoint(lag, 5.0, 0.0, cost, {"sigma_p_q": sp, "sigma_p_H": sh, "t_s": ts}, lag * 0.99)
        for lag, cost, sp, sh, ts in ((6.0, 0.25, 16.0, 13.2, 44.7), (8.0, 0.2, 18.6, 17.2, 50.3))
    )
    base = dict(
        parameters={"lag_s": 7.36, "zeta": 4.99, "dead_time_s": 0.0, "pump_scale": 0.9285, "pump_ramp_s": 12.0},
        fixed=("dead_time_s",),
        well_actuator={"mass_s2": 0.544, "friction_s": 7.36, "stiffness": 1.0, "dead_time_s": 0.0},
        actuator={
            "omega_n": 1.356,
            "zeta": 4.99,
            "lag_s": 7.36,
            "time_constants_s": (7.29, 0.0747),
            "dominant_lag_s": 7.29,
            "settling_2pct_s": 28.6,
        },
        targets={**{k: PAPER_TABLE3["pid"][k] for k in PAPER_TABLE3["pid"]}},
        achieved={"sigma_p_q": 16.48, "sigma_p_H": 15.01, "t_s": 49.0, "sigma_d_q": 6.45, "sigma_d_H": 9.24},
        residuals={"sigma_p_q": 0.207, "sigma_p_H": -0.301, "t_s": -0.21, "sigma_d_q": -0.001, "sigma_d_H": 0.001},
        cost=0.1778,
        jacobian=np.eye(5),
        jacobian_steps={},
        singular_values=(0.23, 0.15, 0.02, 0.011, 0.0012),
        condition={"all": 198.0, "actuator": 197.5, "disturbance": 7.7, "fitted": 150.0},
        sensitivity={
            t: {p: 0.5 for p in ("lag_s", "zeta", "pump_scale", "pump_ramp_s")}
            for t in ("sigma_p_q", "sigma_p_H", "t_s", "sigma_d_q", "sigma_d_H")
        },
        profile=points,
        lag_slice=points,
        lag_per_target={"sigma_p_q": None, "sigma_p_H": 9.33, "t_s": 9.55},
        evaluations=250,
        wall_s=61.0,
        run_s={"actuator": 450.0, "disturbance": 550.0, "sum_Lu": 1200.0},
    )
    base["achieved"]["sum_Lu"] = 3.594
    base.update(changes)
    return CalibrationResult(**base)


def test_format_calibration():
    text = format_calibration(_result())
    assert not NAN.search(text)
    assert "Fitted to the paper's PID row of Table 3 only: 250 closed-loop runs in 61.0 s" in text
    assert "runs of 450 s for the actuator, 550 s for the disturbance" in text
    lines = text.splitlines()
    dead = next(ln for ln in lines if ln.startswith("dead_time_s"))
    assert dead.endswith("held, not fitted")
    zeta = next(ln for ln in lines if ln.startswith("zeta"))
    assert zeta.endswith("(at a bound)")  # 4.99 of [0.5, 5]
    assert not next(ln for ln in lines if ln.startswith("lag_s")).endswith("(at a bound)")
    assert "mass_s2 = 0.5439, friction_s = 7.36, stiffness = 1, dead_time_s = 0" in text  # 7.36^2 / (4 * 4.99^2)
    assert "scale = 0.9285, ramp_s = 12" in text
    row = next(ln for ln in lines if ln.startswith("sigma_p q (%)"))
    assert row.split()[3:] == ["13.65", "16.48", "+20.7%"]
    assert "sum L_u" in text and "5.826" in text and "3.594" in text and "not fitted" in text
    assert "condition number 198 (actuator block 198, disturbance block 7.7)" in text
    assert "condition number of the fitted parameters' columns 150" in text
    header = next(ln for ln in lines if ln.strip().startswith("target") and "lag_s" in ln)
    assert header.split() == ["target", "lag_s", "zeta", "pump_scale", "pump_ramp_s"]  # the fitted ones
    assert "Profile over the actuator lag" in text and "Slice over the actuator lag" in text
    assert "sigma_p q (%) outside the slice, sigma_p H (%) at 9.33 s, t_s (s) at 9.55 s" in text
    # without Jacobian and profile
    short = format_calibration(_result(jacobian=None, profile=(), lag_slice=(), lag_per_target={}))
    assert "Jacobian" not in short and "Profile" not in short and "Slice" not in short


@pytest.mark.parametrize("lag", [8.7996, 7.055, 7.36, 0.31, 19.99])
def test_printed_well_actuator_reads_back_within_the_fitted_damping(lag):
    # the numbers printed for the well file must not read back as a damping above the fit's (its bound is 5)
    zeta = 5.0
    mass = lag * lag / (4 * zeta * zeta)
    res = _result(
        parameters={"lag_s": lag, "zeta": zeta, "dead_time_s": 0.176, "pump_scale": 0.93, "pump_ramp_s": 12.0},
        well_actuator={"mass_s2": mass, "friction_s": lag, "stiffness": 1.0, "dead_time_s": 0.176},
    )
    line = next(ln for ln in format_calibration(res).splitlines() if ln.startswith("well file [actuator]"))
    got = dict(re.findall(r"(\w+) = ([0-9.e+-]+)", line))
    m_print, mu_print = float(got["mass_s2"]), float(got["friction_s"])
    assert mu_print == float(f"{lag:.4g}")
    read_back = mu_print / (2 * math.sqrt(m_print))
    assert zeta - 2e-3 < read_back <= zeta, read_back
    assert m_print == pytest.approx(mass, rel=2e-3)


def test_naive_rounding_of_the_well_actuator_leaves_the_bounds():
    # the case the rounding up is for: both numbers rounded to 4 digits read back as zeta 5.0003
    lag = 8.7996
    m, mu = float(f"{lag * lag / 100:.4g}"), float(f"{lag:.4g}")
    assert mu / (2 * math.sqrt(m)) > 5.0
