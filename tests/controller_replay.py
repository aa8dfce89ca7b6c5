"""Closed loops of every controller kind on every shipped scenario, against a linear stand-in plant.

The controllers are built exactly as a run builds them (the scenario's design model, its controller settings,
its fusion weights, optimal ones where the scenario asks for them), and then run against the design model itself
as the plant, in deviations from the operating point, with a seeded measurement noise, an output load step and an
applied input that is the command rate-limited (so that ``observe_applied`` gets an input that differs from the
controller's own). The plant stand-in depends on nothing but numpy and the design model, so the recorded
closed loop tests the controllers alone.

``python tests/controller_replay.py OUT.npz`` writes the reference data that ``tests/test_controller_golden.py``
compares against (generated with the code before the controller step was made faster).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from controllers.factory import CONTROLLER_KINDS, build_controller
from cosim.design import controller_config, design_model, fusion_weights
from cosim.scenario import load_scenario

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "cosim" / "scenarios"
N_STEPS = 800  #: samples per closed loop (the shipped scenarios' set-point steps and disturbances lie inside)
U_EVERY = 2  #: every U_EVERY-th opening is stored
INFO_EVERY = 40  #: every INFO_EVERY-th info dict is stored in full
RATE = 0.04  #: rate limit of the applied opening, fraction per sample
WALL_CLOCK = ("qp_solve_us",)  #: info entries that are wall-clock figures (not compared)


def scenario_paths() -> list[Path]:
    return sorted(SCENARIO_DIR.glob("*.toml"))


def closed_loop(path: Path, kind: str) -> dict[str, object]:
    """Run ``kind`` on the stand-in plant of scenario ``path``; returns the figures that are compared."""
    sc = load_scenario(path)
    model = design_model(sc)
    weights = fusion_weights(sc, None, model).weights if kind == "fusion" else None
    ctrl = build_controller(kind, model, controller_config(sc, weights))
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
    return {
        "u": np.array(us)[::U_EVERY],
        "info_keys": np.array(keys),
        "info": table[::INFO_EVERY],
        "info_sum": table.sum(axis=0),
        "info_abs_sum": np.abs(table).sum(axis=0),
        "weights": np.array(getattr(ctrl, "w", [])),
        "state": json.dumps(ctrl.get_state(), sort_keys=True),
    }


def main(out: str) -> None:
    data = {}
    for path in scenario_paths():
        for kind in CONTROLLER_KINDS:
            res = closed_loop(path, kind)
            for name, value in res.items():
                data[f"{path.stem}/{kind}/{name}"] = value
            print(path.stem, kind, "done", flush=True)
    np.savez_compressed(out, **data)


if __name__ == "__main__":
    main(sys.argv[1])
