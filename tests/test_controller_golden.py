"""Every controller kind on every shipped scenario gives the reference closed loop of ``tests/data``.

The reference (``tests/data/controller_golden.npz``) was written by ``tests/controller_replay.py`` with the
controllers as they were before their step was made faster; the control law must not have changed: the
openings, every ``info`` entry (but the wall-clock ``qp_solve_us``) and the final saved state agree to 1e-12.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controllers.factory import CONTROLLER_KINDS
from tests.controller_replay import WALL_CLOCK, closed_loop, scenario_paths

GOLDEN = Path(__file__).parent / "data" / "controller_golden.npz"
TOL = 1e-12


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as data:
        return {k: data[k] for k in data.files}


def _numbers(state, path=""):
    """The numbers of a saved state, flattened with their paths (wall-clock info entries left out)."""
    if isinstance(state, dict):
        for k in sorted(state):
            if not str(k).endswith(WALL_CLOCK):
                yield from _numbers(state[k], f"{path}.{k}")
    elif isinstance(state, list):
        for i, v in enumerate(state):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(state, bool) or state is None or isinstance(state, str):
        yield path, state
    else:
        yield path, float(state)


def test_golden_covers_every_shipped_scenario(golden):
    stems = {k.split("/")[0] for k in golden}
    assert stems == {p.stem for p in scenario_paths()}


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
@pytest.mark.parametrize("path", scenario_paths(), ids=lambda p: p.stem)
def test_closed_loop_equals_reference(golden, path, kind):
    got = closed_loop(path, kind)
    pre = f"{path.stem}/{kind}/"
    assert list(got["info_keys"]) == list(golden[pre + "info_keys"])  # same entries, in the same order
    np.testing.assert_allclose(got["weights"], golden[pre + "weights"], rtol=0, atol=TOL)
    np.testing.assert_allclose(got["u"], golden[pre + "u"], rtol=TOL, atol=TOL)
    for name in ("info", "info_sum", "info_abs_sum"):
        np.testing.assert_allclose(got[name], golden[pre + name], rtol=TOL, atol=TOL, err_msg=name)
    want = dict(_numbers(json.loads(str(golden[pre + "state"]))))
    have = dict(_numbers(json.loads(got["state"])))
    assert have.keys() == want.keys()
    for key, value in want.items():
        if isinstance(value, float):
            assert have[key] == pytest.approx(value, rel=TOL, abs=TOL), key
        else:
            assert have[key] == value, key
