"""Delayed dynamic model (Eq. 10-14): steady-state agreement, delays, exact integration, state, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fmu_plant import hydraulics as hy
from fmu_plant.dynamics import WellDynamics
from fmu_plant.exceptions import HydraulicsError, PlantInputError

OUTPUT_KEYS = ("q", "Q", "P", "P0", "H", "eta", "C", "C0", "p_layer", "beta_act")


def _run(model, beta, t0, t1, dt):
    t = t0
    out = model.outputs
    while t < t1 - 1e-12:
        out = model.step(t, dt, beta)
        t = t + dt
    return out


def test_starts_at_rest_on_the_operating_point(well):
    out = WellDynamics(well).outputs
    op = hy.operating_point(well)
    for key in ("q", "Q", "P", "P0", "H", "eta", "C", "p_layer"):
        assert np.allclose(out[key], getattr(op, key), rtol=1e-12), key


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_converges_to_steady_state(well, seed):
    """For constant inputs every output converges to the operating-point solution (relative 1e-6)."""
    beta = np.random.default_rng(seed).uniform(0.05, 0.95, 3)
    model = WellDynamics(well)
    out = _run(model, beta, 0.0, 900.0, 1.0)
    op = hy.operating_point(well, beta)
    for key in ("q", "Q", "P", "P0", "H", "eta", "C", "p_layer"):
        ref = np.asarray(getattr(op, key))
        assert np.allclose(out[key], ref, rtol=1e-6, atol=0), (
            key,
            np.max(np.abs(out[key] - ref) / np.abs(ref)),
        )
    assert np.allclose(out["beta_act"], beta, rtol=1e-6)


def test_actuator_is_second_order_with_dead_time(well):
    """Stem position after a command step against the closed-form underdamped step response."""
    # an underdamped stem (the shipped one is overdamped since its calibration to the paper's PID row)
    well = well.replace(act_m_s2=(0.8525,) * 3, act_mu_s=(1.502,) * 3)
    m, mu, eps = well.act_m_s2[0], well.act_mu_s[0], well.act_eps[0]
    wn = math.sqrt(eps / m)
    zeta = mu / (2 * math.sqrt(m * eps))
    assert zeta < 1
    wd = wn * math.sqrt(1 - zeta**2)
    tau_c = well.tau_c_s[0]
    model = WellDynamics(well)
    b0 = np.array(well.beta_init)
    b1 = b0.copy()
    b1[0] += 0.2
    t, dt = 0.0, 0.25
    for _ in range(200):
        out = model.step(t, dt, b1)
        t += dt
        s = t - tau_c
        y = (
            0.0
            if s <= 0
            else 1 - math.exp(-zeta * wn * s) * (math.cos(wd * s) + zeta / math.sqrt(1 - zeta**2) * math.sin(wd * s))
        )
        assert out["beta_act"][0] == pytest.approx(b0[0] + 0.2 * y, abs=1e-12), t
        assert out["beta_act"][1] == pytest.approx(b0[1], abs=1e-13)


def test_wave_path_delays_eq14(well):
    """A move of nozzle 1 reaches layer j only after tau_c + |1 - j| h_d / v."""
    model = WellDynamics(well)
    q_init = model.outputs["q"].copy()
    beta = np.array(well.beta_init)
    beta[0] += 0.1
    tau_c, tau_e = well.tau_c_s[0], well.tau_e_s
    arrival = {j: tau_c + j * tau_e for j in range(3)}  # 0-based layer j
    times = sorted({*(a - 0.001 for a in arrival.values()), *(a + 0.004 for a in arrival.values())})
    t = 0.0
    for tt in times:
        out = model.step(t, tt - t, beta)
        t = tt
        for j, a in arrival.items():
            change = abs(out["q"][j] - q_init[j])
            if tt < a:
                assert change <= 1e-13, (tt, j, change)  # unchanged up to rounding
            else:
                assert change > 1e-11, (tt, j, change)  # 4 ms after arrival the move is visible


@pytest.mark.parametrize("seed", [3, 4])
def test_slicing_invariance_on_grid(well, seed):
    """doStep(0, 1) + doStep(1, 1) equals doStep(0, 2): outputs to 1e-9, states to rounding (1e-12).

    A step is one transition E(h)**M of its M micro-steps, so other slices compose the same powers in another
    order (about 1e-16 apart, not bit for bit).
    """
    rng = np.random.default_rng(seed)
    a, b = WellDynamics(well), WellDynamics(well)
    t = 0.0
    for _ in range(60):
        beta = rng.uniform(0.05, 0.95, 3)
        n_sub = int(rng.integers(1, 6))
        H = 0.1 * int(rng.integers(5, 30))  # a whole number of micro-steps
        out_a = a.step(t, H, beta)
        tb = t
        for k in range(n_sub):
            # sub-steps on the micro-step grid
            edge = t + H * (k + 1) / n_sub
            edge = t + 0.1 * round((edge - t) / 0.1) if k < n_sub - 1 else t + H
            if edge > tb:
                out_b = b.step(tb, edge - tb, beta)
                tb = edge
        t = t + H
        for key in OUTPUT_KEYS:
            assert np.max(np.abs(np.asarray(out_a[key]) - np.asarray(out_b[key]))) <= 1e-9, key
    dx = np.max(np.abs(np.array(a.get_state()["x"]) - np.array(b.get_state()["x"])))
    assert dx <= 1e-12, dx


def test_slicing_invariance_off_grid(well):
    """Communication points anywhere (jitter): same outputs within rounding (1e-12 relative)."""
    rng = np.random.default_rng(5)
    a, b = WellDynamics(well), WellDynamics(well)
    t = 0.0
    worst = 0.0
    for _ in range(80):
        beta = rng.uniform(0.05, 0.95, 3)
        H = rng.uniform(0.3, 2.7)  # command period off the grid
        cuts = np.sort(rng.uniform(0, H, int(rng.integers(1, 4))))
        out_a = a.step(t, H, beta)
        tb = t
        for c in [*cuts, H]:
            if t + c > tb + 1e-6:
                out_b = b.step(tb, t + c - tb, beta)
                tb = t + c
        t = t + H
        for key in ("q", "P", "H", "beta_act"):
            rel = np.max(np.abs(np.asarray(out_a[key]) - np.asarray(out_b[key])) / np.abs(np.asarray(out_a[key])))
            worst = max(worst, rel)
    assert worst <= 1e-12, worst


def test_state_save_restore_bit_identical(well):
    rng = np.random.default_rng(6)
    model = WellDynamics(well)
    betas = rng.uniform(0.05, 0.95, (40, 3))
    for k in range(10):
        model.step(float(k), 1.0, betas[k])
    saved = model.get_state()
    wire = json.loads(json.dumps(saved))  # what FMI serialisation does
    ref = [model.step(10.0 + k * 0.7, 0.7, betas[10 + k]) for k in range(30)]
    for state in (saved, wire):
        model.set_state(state)
        again = [model.step(10.0 + k * 0.7, 0.7, betas[10 + k]) for k in range(30)]
        for r, g in zip(ref, again, strict=True):
            for key in OUTPUT_KEYS:
                assert np.array_equal(r[key], g[key]), key


def test_restore_into_another_instance(well):
    a = WellDynamics(well)
    a.step(0.0, 1.3, [0.2, 0.6, 0.4])
    b = WellDynamics(well)
    b.set_state(a.get_state())
    assert np.array_equal(a.step(1.3, 2.0)["q"], b.step(1.3, 2.0)["q"])


def test_instances_are_independent(well):
    a, b = WellDynamics(well), WellDynamics(well)
    qa = a.step(0.0, 30.0, [0.9, 0.9, 0.9])["q"]
    qb = b.step(0.0, 30.0)["q"]
    assert not np.allclose(qa, qb)
    assert np.allclose(qb, hy.operating_point(well).q, rtol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t": 0.0, "dt": 0.0}, r"step size must be a finite number > 0 s, got 0.0"),
        ({"t": 0.0, "dt": -1.0}, r"step size must be a finite number > 0 s, got -1.0"),
        ({"t": 0.0, "dt": math.nan}, r"step size must be a finite number > 0 s, got nan"),
        ({"t": 0.0, "dt": math.inf}, r"step size must be a finite number > 0 s, got inf"),
        ({"t": 5.0, "dt": 1.0}, r"communication point t = 5.0 s does not continue the previous step"),
        (
            {"t": 0.0, "dt": 1.0, "beta": [0.1, math.nan, 0.2]},
            r"beta\[2\] must be a finite opening in \[0, 1\], got nan",
        ),
        (
            {"t": 0.0, "dt": 1.0, "beta": [0.1, 1.2, 0.2]},
            r"beta\[2\] must be a finite opening in \[0, 1\], got 1.2",
        ),
        ({"t": 0.0, "dt": 1.0, "beta": [0.1, 0.2]}, r"beta must have 3 values \(one per layer\), got 2"),
        ({"t": 0.0, "dt": 1.0, "beta0": -0.1}, r"beta0 must be a finite opening in \[0, 1\], got -0.1"),
    ],
)
def test_bad_steps_rejected_state_untouched(well, kwargs, match):
    model = WellDynamics(well)
    before = json.dumps(model.get_state())
    with pytest.raises(PlantInputError, match=match):
        model.step(**kwargs)
    assert json.dumps(model.get_state()) == before


def test_tunable_parameters(well):
    model = WellDynamics(well)
    model.step(0.0, 1.0)
    model.set_parameters(b_MPa=(1.35, 2.5, 1.7), pump_H0_m=650.0)
    out = model.step(1.0, 1.0)  # quasi-static hydraulics: acts at once
    op = hy.operating_point(well.replace(b_MPa=(1.35, 2.5, 1.7), pump_H0_m=650.0))
    assert np.allclose(out["q"], op.q, rtol=1e-12)
    with pytest.raises(PlantInputError, match=r"not tunable during a run"):
        model.set_parameters(act_m_s2=(1.0, 1.0, 1.0))
    with pytest.raises(PlantInputError, match="opening pressure b must be >= 0 MPa"):
        model.set_parameters(b_MPa=(1.35, -2.0, 1.7))
    assert model.params.b_MPa == (1.35, 2.5, 1.7)


def test_bad_micro_step(well):
    with pytest.raises(PlantInputError, match="micro_step_s must be a finite number > 0 s"):
        WellDynamics(well, micro_step_s=0.0)


def _driven(well, n=12):
    """A model with commands still travelling to the stems (pending delayed events), and its reference copy."""
    model = WellDynamics(well)
    betas = np.random.default_rng(4).uniform(0.05, 0.95, (n, 3))
    for k in range(n):
        model.step(k * 0.7, 0.7, betas[k])
    return model


@pytest.mark.parametrize("failure", [KeyboardInterrupt, MemoryError, HydraulicsError])
@pytest.mark.parametrize("where", ["advance", "evaluate"])
def test_a_failed_step_leaves_the_model_unchanged(well, monkeypatch, failure, where):
    """The step is atomic: an interrupt or a failure half-way (propagation or outputs) changes nothing."""
    model, ref = _driven(well), _driven(well)
    before = json.dumps(model.get_state())
    name = "_advance_one" if where == "advance" else "_evaluate"
    original, calls = getattr(WellDynamics, name), [0]

    def failing(self, *a, **k):
        calls[0] += 1
        if calls[0] == 1 or where == "evaluate":  # the step propagates in one call
            raise failure("injected")
        return original(self, *a, **k)

    monkeypatch.setattr(WellDynamics, name, failing)
    with pytest.raises(failure):
        model.step(12 * 0.7, 2.3, [0.9, 0.1, 0.5])
    monkeypatch.undo()
    assert json.dumps(model.get_state()) == before
    for m in (model, ref):
        out = m.step(12 * 0.7, 2.3, [0.9, 0.1, 0.5])
    for key in OUTPUT_KEYS:
        assert np.array_equal(out[key], ref.outputs[key]), key


def _corrupt(state, path, value):
    node = state
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return state


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        (("x", 1, 1, 0), math.nan, r"x\[1\]\[1\]\[0\] is nan, expected a finite number"),
        (("x", 0, 2, 1), -math.inf, r"x\[0\]\[2\]\[1\] is -inf"),
        (("x", 0, 0, 0), 2e6, r"x\[0\]\[0\]\[0\] = 2000000.0 is outside \[-1e\+06, 1e\+06\]"),
        (("x", 0), [[0.0, 0.0, 0.0]], r"x\[0\] must be a list of 3 entries, got 1 entries"),
        (("x", 0, 0, 0), "0.3", r"x\[0\]\[0\]\[0\] must be a number, got str"),
        (("x", 0, 0, 0), True, r"x\[0\]\[0\]\[0\] must be a number, got bool"),
        (("U", 1, 0), 1.01, r"U\[1\]\[0\] = 1.01 is outside \[0, 1\]"),
        (("cmd", 2), math.nan, r"cmd\[2\] is nan"),
        (("beta0",), 1.2, r"beta0 = 1.2 is outside \[0, 1\]"),
        (("h",), 0.0, "h = 0.0 must be > 0 s"),
        (("t_now",), math.inf, "t_now is inf"),
        (("n",), -1, "n = -1.0 must be a whole number >= 0"),
        (("n",), 3, "n = 3 does not match t_now"),
        (("version",), 2, "unsupported state version 2"),
        (
            ("params", "k_MPa_per_m3h"),
            [-1.0, 1.0, 1.0],
            r"params: layer 1: flow resistance k must be",
        ),
        (("params", "rho"), 1000.0, "params: .*unexpected keyword"),
        (("params",), [], "params must be a mapping"),
        (("events",), [], "events must be a 3 x 3 table of lists"),
        (("events", 0, 0), [[1.0, 0.0]], r"events\[0\]\[0\]\[0\] must be \[grid index, fraction, command\]"),
        (("events", 1, 2), [[1e9, 0.0, 0.5]], r"events\[1\]\[2\]\[0\]: grid index 1000000000.0 must be whole and in"),
        (("events", 1, 2), [[150.0, 0.25, math.nan]], r"events\[1\]\[2\]\[0\]\[2\] is nan"),
        (("beta0",), KeyError, r"missing key\(s\) \['beta0'\]"),
        (("extra",), 1, r"unknown key\(s\) \['extra'\]"),
    ],
)
def test_invalid_saved_state_is_refused_and_changes_nothing(well, path, value, match):
    model = _driven(well)
    before = json.dumps(model.get_state())
    outputs = model.outputs
    bad = _corrupt(json.loads(before), path, value)
    with pytest.raises(PlantInputError, match="invalid saved state: " + match):
        model.set_state(bad)
    assert json.dumps(model.get_state()) == before
    for key in OUTPUT_KEYS:
        assert np.array_equal(model.outputs[key], outputs[key]), key


def test_restore_that_fails_at_the_outputs_changes_nothing(well, monkeypatch):
    model, other = _driven(well), _driven(well, 20)
    before = json.dumps(model.get_state())

    def fail(self, x):
        raise HydraulicsError("injected")

    monkeypatch.setattr(WellDynamics, "_evaluate", fail)
    with pytest.raises(HydraulicsError):
        model.set_state(other.get_state())
    monkeypatch.undo()
    assert json.dumps(model.get_state()) == before
