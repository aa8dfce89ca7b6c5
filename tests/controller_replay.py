"""Closed loops of every controller kind on every shipped scenario, against a linear stand-in plant.

The controllers are built exactly as a run builds them (the scenario's design model, its controller settings,
its fusion weights, optimal ones where the scenario asks for them), and then run against the design model itself
as the plant, in deviations from the operating point, with a seeded measurement noise, an output load step and an
applied input that is the command rate-limited (so that ``observe_applied`` gets an input that differs from the
controller's own). The plant stand-in depends on nothing but numpy and the design model, so the recorded
closed loop tests the controllers alone.

``python tests/controller_replay.py OUT.npz`` writes the reference data that ``tests/test_controller_golden.py``
compares against (generated with the code before the controller step was made faster, and before the MPC
applied its closed form without OSQP when no bound is active: the reference is replayed with ``qp_always``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import sys
from pathlib import Path

import numpy as np

from controllers.factory import CONTROLLER_KINDS, build_controller
from controllers.mpc import MPC
from controllers.paper import PAPER_WEIGHTS
from cosim.design import controller_config, design_model, fusion_weights
from cosim.scenario import load_scenario

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "cosim" / "scenarios"
N_STEPS = 800  #: samples per closed loop (the shipped scenarios' set-point steps and disturbances lie inside)
U_EVERY = 4  #: every U_EVERY-th opening is stored
INFO_EVERY = 80  #: every INFO_EVERY-th info dict is stored in full
RATE = 0.04  #: rate limit of the applied opening, fraction per sample
WALL_CLOCK = ("qp_solve_us",)  #: info entries that are wall-clock figures (not compared)


def state_leaves(state, path: str = ""):
    """The leaves of a saved state as (path, value), in a fixed order (wall-clock info entries left out)."""
    if isinstance(state, dict):
        for k in sorted(state):
            if not str(k).endswith(WALL_CLOCK):
                yield from state_leaves(state[k], f"{path}.{k}")
    elif isinstance(state, list | tuple):
        for i, v in enumerate(state):
            yield from state_leaves(v, f"{path}[{i}]")
    else:
        yield path, state


def state_fingerprint(state) -> tuple[np.ndarray, str]:
    """The numbers of a saved state (float array) and a hash of its structure and of its other leaves."""
    numbers, rest = [], []
    for path, v in state_leaves(state):
        if isinstance(v, int | float) and not isinstance(v, bool):
            numbers.append(float(v))
            rest.append(path)
        else:
            rest.append(f"{path}={v!r}")
    return np.array(numbers), hashlib.sha256("\n".join(rest).encode()).hexdigest()


def scenario_paths() -> list[Path]:
    return sorted(SCENARIO_DIR.glob("*.toml"))


def _replace(cfg, part: str, **changes):
    return dataclasses.replace(cfg, **{part: dataclasses.replace(getattr(cfg, part), **changes)})


#: settings the shipped scenarios do not use, on paper_flow_control (the paper's weights): name -> change
VARIANTS = {
    "horizon5_rate": lambda c: _replace(c, "mpc", control_horizon=5, du_max=0.01),
    "soft_limits": lambda c: _replace(
        c, "mpc", y_min=(0.5, 0.5, 0.5), y_max=(3.0, 3.2, 4.0), total_flow_min=5.0, total_flow_max=9.0
    ),
    "horizon3_soft": lambda c: _replace(c, "mpc", control_horizon=3, total_flow_min=6.5, du_max=(0.02, 0.03, 0.05)),
    "closed_form": lambda c: _replace(c, "mpc", solver="closed-form"),
    "blend_planned": lambda c: _replace(
        _replace(c, "cascade", structure="planned_output", inner_reference=5), "fusion", structure="blend"
    ),
    "conditional_pid": lambda c: _replace(_replace(c, "pid", anti_windup="conditional"), "cascade", decoupler="none"),
    "plain_pid_diag": lambda c: _replace(
        _replace(c, "pid", anti_windup="none", setpoint_weight=0.5), "cascade", setpoint_map="diagonal"
    ),
}


def closed_loop(path: Path, kind: str, variant: str | None = None, qp_always: bool = False) -> dict[str, object]:
    """Run ``kind`` on the stand-in plant of scenario ``path`` (with the settings of ``VARIANTS[variant]`` and
    the paper's weights, if given); returns the figures that are compared.

    ``qp_always``: the MPC calls OSQP in every sample, also when the closed form satisfies every bound (the
    code path of the reference data, written before that shortcut existed)."""
    sc = load_scenario(path)
    model = design_model(sc)
    if variant is None:
        weights = fusion_weights(sc, None, model).weights if kind == "fusion" else None
        cfg = controller_config(sc, weights)
    else:
        cfg = VARIANTS[variant](controller_config(sc, PAPER_WEIGHTS))
    ctrl = build_controller(kind, model, cfg)
    mpc = ctrl if isinstance(ctrl, MPC) else getattr(ctrl, "mpc", None)
    if qp_always and mpc is not None:
        mpc._closed_form_when_inactive = False
    n = sc.n_layers
    A, B, C = (np.asarray(M, dtype=float) for M in (model.A, model.B, model.C))
    beta_bar, q_bar = np.asarray(model.beta_bar, float), np.asarray(model.q_bar, float)
    n_steps = min(sc.n_steps, N_STEPS)
    noise = np.random.default_rng(20261214).normal(0.0, 0.01, (n_steps, n))
    u0 = np.asarray(sc.initial_openings, dtype=float)
    x = np.linalg.solve(np.eye(A.shape[0]) - A, B @ (u0 - beta_bar))  # at rest at the initial openings
    load = np.zeros(n)
    load[0] = -0.3
    y = q_bar + C @ x
    ctrl.reset(u0, y)
    u_applied = u0.copy()
    us, infos = [], []
    for k in range(n_steps):
        t = k * sc.te_s
        y_meas = y + noise[k] + (load if k >= n_steps // 2 else 0.0)
        u = ctrl.step(t, y_meas, sc.setpoints_at(t))
        u_applied = np.clip(u, u_applied - RATE, u_applied + RATE)
        ctrl.observe_applied(u_applied)
        us.append(np.array(u, dtype=float))
        infos.append(ctrl.info)
        x = A @ x + B @ (u_applied - beta_bar)
        y = q_bar + C @ x
    keys = sorted(k for k in infos[0] if not k.endswith(WALL_CLOCK))
    table = np.array([[info[k] for k in keys] for info in infos])
    numbers, structure = state_fingerprint(ctrl.get_state())
    return {
        "u": np.array(us)[::U_EVERY],
        "info_keys": np.array(keys),
        "info": table[::INFO_EVERY],
        "info_sum": table.sum(axis=0),
        "info_abs_sum": np.abs(table).sum(axis=0),
        "weights": np.array(getattr(ctrl, "w", [])),
        "state_numbers": numbers,
        "state_structure": np.array(structure),
    }


def main(out: str) -> None:
    data = {}
    cases = [(path, path.stem, None) for path in scenario_paths()]
    cases += [(SCENARIO_DIR / "paper_flow_control.toml", f"variant-{v}", v) for v in VARIANTS]
    for path, name, variant in cases:
        for kind in CONTROLLER_KINDS:
            res = closed_loop(path, kind, variant, qp_always=True)
            for field, value in res.items():
                data[f"{name}/{kind}/{field}"] = value
            print(name, kind, "done", flush=True)
    np.savez_compressed(out, **data)


if __name__ == "__main__":
    main(sys.argv[1])
