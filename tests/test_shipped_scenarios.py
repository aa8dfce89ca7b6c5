"""Every shipped scenario runs (shortened to 600 s) through the plant FMU with every registered controller kind."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.registry import CONTROLLER_KINDS
from controllers.weights import optimal_weights
from cosim.master import design_model, metrics_spec, run_scenario
from cosim.metrics import table3
from cosim.scenario import load_scenario

KINDS = list(CONTROLLER_KINDS)


def _load(name):
    return load_scenario(name).replace(duration_s=600.0)


# every shipped scenario runs through the built FMU for 600 s
pytestmark = [pytest.mark.fmu, pytest.mark.slow]


@pytest.fixture(scope="module")
def weights():
    """The optimal fusion weights: the three scenarios share the design model and settings."""
    scs = [_load(n) for n in ("paper_flow_control", "paper_poor_sampling", "paper_model_mismatch")]
    assert all(s.fusion_weights == "optimal" for s in scs)
    models = [design_model(s) for s in scs]
    assert all(np.array_equal(m.gain, models[0].gain) for m in models)
    return optimal_weights(models[0], scs[0].controller_config).weights


def _runs(name, built_fmu, weights):
    sc = _load(name)
    res = run_scenario(sc, KINDS, fmu=built_fmu, weights=weights)
    return sc, {r.controller: r.table for r in res}


def _error_pct(df, t, loop):
    row = df[np.isclose(df["time"], t, atol=0.5)].iloc[0]
    return 100 * abs(row[f"q[{loop}]"] - row[f"r[{loop}]"]) / row[f"r[{loop}]"]


def test_paper_flow_control(built_fmu, weights):
    sc, runs = _runs("paper_flow_control", built_fmu, weights)
    for kind, df in runs.items():
        # every loop reaches its set-point before the next event: start-up, the steps, the pump disturbance
        for t, loops in ((149, (1, 2, 3)), (299, (1, 2, 3)), (449, (1, 2, 3)), (549, (1, 2, 3)), (599, (1, 2, 3))):
            for i in loops:
                assert _error_pct(df, t, i) < 1.0, (kind, t, i, _error_pct(df, t, i))
        assert df["par.pump_H0"].iloc[-1] == pytest.approx(700 * 0.9285)
    t3 = table3(runs, metrics_spec(sc))
    assert np.isfinite(t3[["sigma_p_q", "sigma_d_q", "sigma_d_H", "t_s", "sum_Lu"]].to_numpy()).all()
    assert t3.loc["mpc", "sigma_p_q"] < 1.0  # Table 2's MPC does not overshoot at start-up
    assert np.allclose(runs["fusion"]["ctrl.w[1]"].iloc[0], weights[0])


def test_paper_poor_sampling(built_fmu, weights):
    _, runs = _runs("paper_poor_sampling", built_fmu, weights)
    first = next(iter(runs.values()))
    held = first["anom.held"].mean()
    assert 0.08 <= held <= 0.30, held  # drops, bursts and the 20 s outage
    assert first["anom.jitter_s"].std() > 0.1  # the FMU got variable communication steps
    for kind, df in runs.items():
        window = df[(df["time"] >= 420) & (df["time"] < 449)]
        for i in (1, 2, 3):
            err = 100 * np.abs(window[f"q[{i}]"] - window[f"r[{i}]"]).mean() / window[f"r[{i}]"].mean()
            assert err < 3.0, (kind, i, err)  # still in control despite the lost samples and the noise


def test_paper_model_mismatch(built_fmu, weights):
    sc, runs = _runs("paper_model_mismatch", built_fmu, weights)
    assert sc.mismatch.any and sc.plant.tau_c_s != sc.well.tau_c_s
    for kind, df in runs.items():
        assert np.all(np.isfinite(df[["q[1]", "q[2]", "q[3]"]].to_numpy()))
        # every level of the wave codes is reached before the next transition: within 3 % for the PID, the MPC
        # and the fusion; the paper cascade is the least robust under this mismatch (its MPC's model includes the
        # inner PID loops, and those loops are what the mismatch changes most) and stays within 5 %
        limit = 5.0 if kind == "cascade" else 3.0
        for t in (399, 499, 599):
            for i in (1, 2, 3):
                assert _error_pct(df, t, i) < limit, (kind, t, i, _error_pct(df, t, i))


def test_paper_claims_variant(built_fmu):
    """The plant variant: its own well, its own optimal weights, the cascade's ordering of the paper."""
    sc = _load("paper_claims_variant")
    res = run_scenario(sc, KINDS, fmu=built_fmu)  # weights = "optimal": computed on the variant's design model
    runs = {r.controller: r.table for r in res}
    np.testing.assert_allclose(res[-1].weights, [0.112, 0.142, 0.045], atol=1e-3)
    for kind, df in runs.items():
        for t in (149, 299, 449, 549, 599):
            for i in (1, 2, 3):
                assert _error_pct(df, t, i) < 1.0, (kind, t, i, _error_pct(df, t, i))
        assert df["par.pump_H0"].iloc[-1] == pytest.approx(700 * 0.9287)
        assert df["par.b[2]"].iloc[-1] == 2.12
        # after the smaller 550 s rise layer 2's 2.5 m^3/h is reached without the nozzle hitting full opening
        assert df.loc[df["time"] >= 550, "u[2]"].max() < 0.999
    t3 = table3(runs, metrics_spec(sc))  # sigma_p, sigma_d and t_s end by 550 s: those of the full run
    sp, ts = t3["sigma_p_q"], t3["t_s"]
    assert sp["mpc"] < sp["cascade"] < sp["pid"], sp  # the paper's ordering, which paper_flow_control misses
    assert sp["fusion"] < 1.0 and t3.loc["fusion", "sigma_p_H"] < 1.0
    assert ts["mpc"] < ts["fusion"] < ts["pid"] < ts["cascade"], ts  # the fusion still does not settle fastest
    assert (t3["t_s_settled"] == 3).all()
    assert t3["sum_Lu"].idxmin() == "fusion"
