"""The plant step (one transition per communication step) against the plain micro-step recursion.

The reference (:mod:`plant_reference`) advances micro-step by micro-step with scipy's expm and solves every
layer view with the vectorised Newton solver; the model under test composes the micro-step transition into one
power per step, adds delayed switches by superposition and solves the views in turn with warm starts. Both are
driven with the plant, sampling period, ground valve and disturbances of every shipped scenario and the same
commands, on the micro-step grid and with jittered communication points. They must agree to rounding:
1e-12 absolute on flows (m^3/h), pressures (MPa), openings and efficiency, 1e-12 relative on the pump head (m)
and the nozzle coefficients.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from plant_reference import MicroStepReference
from scipy.linalg import expm

from cosim.master import DisturbanceSchedule
from cosim.scenario import load_scenario, shipped_scenarios
from fmu_plant.dynamics import WellDynamics, _expm_scaled, _grid_positions
from fmu_plant.hydraulics import nozzle_coefficients, solve_flows_scalar, solve_view_flows
from fmu_plant.params import load_well
from fmu_plant.scaling import well_for_layers
from fmu_plant.variables import variable_table

ABS = ("q", "Q", "P", "P0", "p_layer", "beta_act", "eta", "C0")  # m^3/h, MPa, fraction
REL = ("H", "C")  # m, (m^3/h)/sqrt(MPa)
N_STEPS = 240


def _commands(rng: np.random.Generator, n: int, n_steps: int, start) -> np.ndarray:
    """A random walk of the openings with jumps and held stretches (every kind of delayed switch)."""
    out = np.empty((n_steps, n))
    beta = np.asarray(start, dtype=float)
    for k in range(n_steps):
        if k % 40 == 20:
            beta = rng.uniform(0.05, 0.95, n)  # a jump: all channels switch at once
        elif k % 40 < 30:
            beta = np.clip(beta + rng.normal(0.0, 0.03, n), 0.02, 0.98)
        out[k] = beta  # k % 40 in 30..39 (not 20): held, so the switches die out and the well comes to rest
    return out


def _apply(models, params_field: dict[str, tuple[str, int | None]], name: str, value: float) -> None:
    key, index = params_field[name]
    for m in models:
        old = getattr(m.params, key)
        new = value if index is None else tuple(value if i == index else v for i, v in enumerate(old))
        m.set_parameters(**{key: new})


def _worst(a, b, rel: bool) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = np.abs(a - b)
    return float(np.max(d / np.maximum(np.abs(b), 1e-300) if rel else d))


@pytest.mark.parametrize("jitter", ["on the grid", "jittered"])
@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_step_equals_micro_step_recursion_on_every_shipped_scenario(name, jitter):
    sc = load_scenario(shipped_scenarios()[name])
    plant, te, n = sc.plant, sc.te_s, sc.n_layers
    h = te / 10.0  # the master's micro-step
    well = plant.replace(beta_init=tuple(sc.initial_openings), beta0_init=sc.ground_valve_at(0.0))
    model = WellDynamics(well, micro_step_s=h)
    ref = MicroStepReference(well, h)
    rng = np.random.default_rng(zlib.crc32(f"{name}/{jitter}".encode()))
    n_steps = min(N_STEPS, sc.n_steps)
    betas = _commands(rng, n, n_steps, sc.initial_openings)
    j = 0.0 if jitter == "on the grid" else (sc.anomalies.jitter_s or 0.3 * te)
    times = np.arange(n_steps + 1) * te + np.r_[0.0, rng.uniform(-j, j, n_steps)]
    specs = {s.name: (s.key, s.index) for s in variable_table(n) if s.tunable}
    disturbed = sorted({d.parameter for d in sc.disturbances})
    start = {}
    for dname in disturbed:
        key, index = specs[dname]
        v = getattr(well, key)
        start[dname] = v if index is None else v[index]
    dist = DisturbanceSchedule(sc.disturbances, start)
    worst = {key: 0.0 for key in (*ABS, *REL)}
    q_seen = []
    for k in range(n_steps):
        t, t_next = float(times[k]), float(times[k + 1])
        for dname, value in dist.changes_at(t):
            _apply((model, ref), specs, dname, value)
        beta0 = sc.ground_valve_at(t)
        got = model.step(t, t_next - t, betas[k], beta0)
        want = ref.step(t, t_next - t, betas[k], beta0)
        for key in ABS:
            worst[key] = max(worst[key], _worst(got[key], want[key], rel=False))
        for key in REL:
            worst[key] = max(worst[key], _worst(got[key], want[key], rel=True))
        q_seen.append(want["q"])
    bad = {key: v for key, v in worst.items() if v > 1e-12}
    assert not bad, f"{name}, {jitter}: differences above 1e-12: {bad} (all: {worst})"
    span = np.ptp(np.array(q_seen), axis=0)
    assert np.all(span > 0.05), f"the commands hardly moved the flows: span {span} m^3/h"


def test_fractional_transitions_match_scipy_expm():
    """The Taylor/scaling-and-squaring transitions for fractions of a micro-step against scipy's expm."""
    well = load_well()
    model = WellDynamics(well, micro_step_s=0.1)
    rng = np.random.default_rng(3)
    fracs = np.r_[0.0, 1e-12, 1e-6, rng.uniform(0, 1, 40), 1.0 - 1e-12, 1.0]
    worst = 0.0
    for f in fracs:
        got = model._fraction(np.full(well.n_layers, f))
        for i in range(well.n_layers):
            want = expm(model._Aaug[i] * (f * 0.1))
            worst = max(worst, float(np.max(np.abs(got[i] - want))))
    assert worst <= 1e-14, worst


def test_expm_scaled_against_closed_form():
    """A first-order lag exp(-a t) and a rotation, both with squarings, against their closed forms."""
    a, w = 40.0, 3.0
    X = np.array([[[-a, 0.0], [0.0, -a]], [[0.0, w], [-w, 0.0]]]) / 2.0**8
    E = _expm_scaled(X, 8)
    assert np.allclose(E[0], np.eye(2) * np.exp(-a), rtol=1e-13, atol=1e-30)
    rot = np.array([[np.cos(w), np.sin(w)], [-np.sin(w), np.cos(w)]])
    assert np.max(np.abs(E[1] - rot)) <= 1e-14


def test_warm_started_flow_solve_finds_the_same_root():
    well = load_well()
    rng = np.random.default_rng(8)
    c = well.rho_kg_m3 * well.g_m_s2 * well.pump_a_m_per_m3h2 * 1e-6 + 1.0 / well.C0_max**2
    worst = 0.0
    for _ in range(50):
        C = nozzle_coefficients(well, rng.uniform(0.0, 1.0, well.n_layers)).tolist()
        P, q = solve_flows_scalar(C, well.k_MPa_per_m3h, well.b_MPa, well.shutoff_pressure_MPa, c)
        for start in (1e-3, 0.5 * sum(q), sum(q) * (1 + 1e-3), 1e3):
            P2, q2 = solve_flows_scalar(C, well.k_MPa_per_m3h, well.b_MPa, well.shutoff_pressure_MPa, c, start)
            worst = max(worst, abs(P2 - P), *(abs(a - b) for a, b in zip(q, q2, strict=True)))
    assert worst <= 1e-13, worst


def test_jittered_runs_reuse_whole_step_transitions():
    """Under jitter the whole-micro-step powers are cached by their integer count: few distinct ones."""
    model = WellDynamics(load_well(), micro_step_s=0.1)
    rng = np.random.default_rng(9)
    t = 0.0
    for k in range(300):
        t_next = (k + 1) + rng.uniform(-0.3, 0.3)
        model.step(t, t_next - t, rng.uniform(0.1, 0.9, 3))
        t = t_next
    assert len(model._pow_cache) <= 20, sorted(model._pow_cache)


@pytest.mark.parametrize("n_layers", [1, 3, 12])
def test_view_flows_are_each_view_s_own_operating_point(n_layers):
    """solve_view_flows (warm-started, constants of all views at once) against a cold solve of every view."""
    well = well_for_layers(n_layers)
    rng = np.random.default_rng(n_layers)
    c = well.rho_kg_m3 * well.g_m_s2 * well.pump_a_m_per_m3h2 * 1e-6 + 1.0 / well.C0_max**2
    args = (well.k_MPa_per_m3h, well.b_MPa, well.shutoff_pressure_MPa)
    for spread in (0.0, 1e-3, 0.3):  # identical views (at rest), nearby views (moving), far apart
        base = rng.uniform(0.1, 0.9, n_layers)
        views = np.clip(base + spread * rng.uniform(-1, 1, (n_layers, n_layers)), 0.0, 1.0)
        C = nozzle_coefficients(well, views)
        got = solve_view_flows(C, *args, c)
        want = [solve_flows_scalar(C[j].tolist(), *args, c)[1][j] for j in range(n_layers)]
        assert np.max(np.abs(np.array(got) - want)) <= 1e-13, (spread, got, want)
    assert solve_view_flows(C, *args, np.inf) == [0.0] * n_layers  # closed ground valve: no flow


def test_cached_command_layout_equals_the_generic_grid_positions():
    """Switches of a command from the cached layout are those of the element-wise grid positions, bit for bit:
    on the grid and off it, near powers of two of the grid index, and beyond 1e6 micro-steps."""
    model = WellDynamics(well_for_layers(5), micro_step_s=0.1)
    rng = np.random.default_rng(11)
    ms = [0, 1, 2, 3, 7, 8, 63, 64, 65, 1023, 1024, 2**20 - 1, 2**20, 999_999, 1_000_000, 3_000_000]
    for m in ms:
        for theta_c in (0.0, 0.5, float(rng.uniform()), 1.0 - 2**-40):
            changed = rng.uniform(size=5) < 0.6
            changed[int(rng.integers(5))] = True
            beta = rng.uniform(size=5)
            got = model._command_switches(m, m + theta_c, beta, changed)
            K, theta = _grid_positions(m + theta_c + model._delay_steps)
            want = model._make_switches(K, theta, beta[:, None], changed[:, None])
            pend = np.broadcast_to(changed[:, None], K.shape)
            assert np.array_equal(got.K[pend], want.K[pend]), (m, theta_c)
            assert np.array_equal(got.theta[pend], want.theta[pend]), (m, theta_c)
            assert (got.K_first, got.K_done) == (want.K_first, want.K_done), (m, theta_c)
            assert np.array_equal(got.g[pend], want.g[pend]) and np.array_equal(got.r[pend], want.r[pend])
