"""Every controller kind on every shipped scenario gives the reference closed loop of ``tests/data``.

The reference (``tests/data/controller_golden.npz``) was written by ``tests/controller_replay.py`` with the
controllers as they were before their step was made faster; the control law must not have changed: the
openings, every ``info`` entry (but the wall-clock ``qp_solve_us``) and the final saved state agree to 1e-12.

Since then the MPC applies the closed form (Eq. 16b) without calling OSQP when it satisfies every bound
exactly; OSQP returned the same move to its tolerance (``eps_abs`` = ``eps_rel`` = 1e-8) after some
iterations. So the reference is compared twice:

* with the MPC made to call OSQP in every sample (``qp_always``, the earlier code path): to 1e-12 with identical
  iteration counts, as before - the QP path, the prediction, the PID and the fusion are unchanged;
* as the controllers now run, on every shipped scenario: the openings and every ``info`` entry but
  ``qp_iter`` agree to ``TOL_QP`` = 1e-7 (OSQP's 1e-8 residual tolerance, through the Hessian's conditioning
  and the closed loop; the largest difference measured is 1.0e-8), and ``qp_iter`` is 0 where no bound was
  active. Two of the settings variants that no shipped scenario uses carry the 1e-8 differences further (a
  rate-limited control horizon of 3 with a soft limit, where OSQP's tolerance with an active limit is
  ``eps_active`` = 1e-5; and PID loops without anti-windup, whose windup amplifies them to 1e-4 over 800
  samples): they are compared on the earlier path only. ``tests/test_mpc.py`` checks the shortcut against
  OSQP sample by sample at identical states.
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
TOL_QP = 1e-7  #: the closed form against OSQP's solution of the reference (OSQP's tolerance 1e-8, see above)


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
    got = closed_loop(path, kind, variant, qp_always=True)
    pre = f"{name}/{kind}/"
    assert list(got["info_keys"]) == list(golden[pre + "info_keys"])  # same entries, in the same order
    np.testing.assert_allclose(got["weights"], golden[pre + "weights"], rtol=0, atol=TOL)
    np.testing.assert_allclose(got["u"], golden[pre + "u"], rtol=TOL, atol=TOL)
    for name in ("info", "info_sum", "info_abs_sum"):
        np.testing.assert_allclose(got[name], golden[pre + name], rtol=TOL, atol=TOL, err_msg=name)
    assert str(got["state_structure"]) == str(golden[pre + "state_structure"])  # same entries, same flags
    np.testing.assert_allclose(got["state_numbers"], golden[pre + "state_numbers"], rtol=TOL, atol=TOL)


SHIPPED = [c for c in CASES if c[2] is None]


@pytest.mark.slow
@pytest.mark.parametrize("kind", [k for k in CONTROLLER_KINDS if k != "pid"])
@pytest.mark.parametrize(("path", "name", "variant"), SHIPPED, ids=[c[1] for c in SHIPPED])
def test_closed_form_shortcut_within_osqp_tolerance(golden, path, name, variant, kind):
    got = closed_loop(path, kind, variant)
    pre = f"{name}/{kind}/"
    keys = list(got["info_keys"])
    assert keys == list(golden[pre + "info_keys"])
    it = keys.index("qp_iter" if "qp_iter" in keys else "mpc.qp_iter")
    act = keys.index("qp_active" if "qp_active" in keys else "mpc.qp_active")
    other = [i for i in range(len(keys)) if i != it]
    np.testing.assert_allclose(got["weights"], golden[pre + "weights"], rtol=0, atol=TOL)
    np.testing.assert_allclose(got["u"], golden[pre + "u"], rtol=0, atol=TOL_QP)
    np.testing.assert_allclose(got["info"][:, other], golden[pre + "info"][:, other], rtol=0, atol=TOL_QP)
    info = np.asarray(got["info"])
    assert np.all(info[info[:, act] == 0.0, it] == 0.0)  # no bound active: no OSQP iteration
    assert got["info_sum"][it] < 0.5 * golden[pre + "info_sum"][it]  # the shortcut saved most iterations
