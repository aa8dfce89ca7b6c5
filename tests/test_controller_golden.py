"""Every controller kind on every shipped scenario gives the reference closed loop of ``tests/data``.

The reference (``tests/data/controller_golden.npz``) was written by ``tests/controller_replay.py`` with the
controllers as they were before their step was made faster; the control law must not have changed: the
openings, every ``info`` entry (but the wall-clock ``qp_solve_us``) and the final saved state agree to 1e-12.
Besides the shipped scenarios, variants of ``paper_flow_control`` cover the settings they do not use (control
horizons above 1 with rate bounds, soft flow limits, the closed-form solver, the blend and planned-output
structures, the other anti-windup modes, the diagonal set-point map).

What this test is and is not: a **regression guard** for refactoring (the code gives what the earlier code
gave), not a check of correctness. The reference is our own earlier output; if that output was wrong, this test
keeps it wrong. Correctness is checked against independent references elsewhere: the unconstrained MPC move
against the DMC closed form (test_mpc.py), the fusion limits w = 0 / w = 1 against the MPC and the cascade
alone (test_fusion.py), the optimal weights against a brute-force sweep (test_weights.py), the PID against
hand-computed sequences (test_pid.py). Regenerate the reference only for an intended change of a control law,
and say so in the commit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.factory import CONTROLLER_KINDS
from tests.controller_replay import SCENARIO_DIR, VARIANTS, closed_loop, scenario_paths

GOLDEN = Path(__file__).parent / "data" / "controller_golden.npz"
TOL = 1e-12


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as data:
        return {k: data[k] for k in data.files}


CASES = [(p, p.stem, None) for p in scenario_paths()]
CASES += [(SCENARIO_DIR / "paper_flow_control.toml", f"variant-{v}", v) for v in VARIANTS]


def test_golden_covers_every_shipped_scenario(golden):
    names = {k.split("/")[0] for k in golden}
    assert names == {name for _, name, _ in CASES}


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
@pytest.mark.parametrize(("path", "name", "variant"), CASES, ids=[c[1] for c in CASES])
def test_closed_loop_equals_reference(golden, path, name, variant, kind):
    got = closed_loop(path, kind, variant)
    pre = f"{name}/{kind}/"
    assert list(got["info_keys"]) == list(golden[pre + "info_keys"])  # same entries, in the same order
    np.testing.assert_allclose(got["weights"], golden[pre + "weights"], rtol=0, atol=TOL)
    np.testing.assert_allclose(got["u"], golden[pre + "u"], rtol=TOL, atol=TOL)
    for name in ("info", "info_sum", "info_abs_sum"):
        np.testing.assert_allclose(got[name], golden[pre + name], rtol=TOL, atol=TOL, err_msg=name)
    assert str(got["state_structure"]) == str(golden[pre + "state_structure"])  # same entries, same flags
    np.testing.assert_allclose(got["state_numbers"], golden[pre + "state_numbers"], rtol=TOL, atol=TOL)
