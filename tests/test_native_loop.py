"""The Python-free closed loop: the native plant and a native controller FMU in the C master tests/fmi_c_loop.c.

The C master couples the two FMI 2.0 FMUs as a fixed-step master does (q[i] -> y[i], u[i] -> beta[i], both
stepped from t_k by te), which is our master's ``io_delay_samples = 1``. Over the 1200 s of paper_flow_control
(set-points, the pump and layer-pressure disturbances) and of a variant without disturbances, the applied openings,
the flows and the pump head of the C master equal those of our master with the in-process plant and controller
(``cosim.master.run_scenario(..., io_delay_samples=1)``) to 1e-8 where no limit is active, and to 1e-6 (the QP's
tolerance) for the MPC with a rate bound and soft flow limits (DAQP in C, OSQP in Python); the host's memory maps
hold no libpython. With ``io_delay_samples = 0`` our master is another loop, and the comparison says so.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from native_controller_support import SCENARIO, constrained, native_controller_fmus, scenario_spec
from native_loop_support import Unpacked, build_loop_host, loop_schedule, run_loop, unpack
from native_support import SANITIZE, native_fmus

__all__ = ["native_controller_fmus", "native_fmus"]

pytestmark = [
    pytest.mark.fmu,
    pytest.mark.slow,
    pytest.mark.skipif(SANITIZE, reason="the sanitized build is driven by the abuse tests, not the closed loop"),
]

N = 3
RECORD = ["q[1]", "q[2]", "q[3]", "H"]
COLUMNS = ["time", "u[1]", "u[2]", "u[3]", *RECORD]


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    return build_loop_host(tmp_path_factory.mktemp("loop") / "fmi_c_loop")


@pytest.fixture(scope="module")
def plant(native_fmus, tmp_path_factory) -> Unpacked:
    return unpack(native_fmus["2"], tmp_path_factory.mktemp("plant"))


@pytest.fixture(scope="module")
def no_disturbances(tmp_path_factory):
    """paper_flow_control without its two disturbances, as a scenario file of its own."""
    from cosim.scenario import find_scenario, load_scenario

    text = find_scenario(SCENARIO).read_text(encoding="utf-8")
    cut = re.sub(r"\[\[disturbances\]\].*?(?=\[controllers\])", "", text, flags=re.S)
    assert "disturbances]]" not in cut and "[controllers]" in cut
    path = tmp_path_factory.mktemp("scenario") / "flow_control_clean.toml"
    path.write_text(cut.replace('name = "paper_flow_control"', 'name = "flow_control_clean"'), encoding="utf-8")
    sc = load_scenario(path)
    assert sc.disturbances == () and sc.n_steps == 1200
    return sc


def _c_loop(host, plant, fmu: Path, scenario, tmp_path) -> np.ndarray:
    ctrl = unpack(fmu, tmp_path / "ctrl")
    schedule = tmp_path / "schedule.txt"
    schedule.write_text(loop_schedule(scenario, plant, ctrl, RECORD), encoding="utf-8")
    rows, python, _, _ = run_loop(host, plant, ctrl, schedule)
    assert python is False, "libpython is mapped into the C master"
    assert rows.shape == (scenario.n_steps, 1 + N + len(RECORD))
    return rows


def _master(scenario, kind: str, io_delay: int = 1, controller=None) -> np.ndarray:
    from cosim.master import make_plant, run_controller, run_scenario

    if controller is None:
        table = run_scenario(scenario, [kind], fmu=None, io_delay_samples=io_delay)[0].table
    else:
        plant = make_plant(scenario, None)
        try:
            table = run_controller(scenario, kind, plant, io_delay_samples=io_delay, controller=controller).table
        finally:
            plant.close()
    return table[COLUMNS].to_numpy()


def _error(got: np.ndarray, ref: np.ndarray) -> float:
    assert got.shape == ref.shape
    assert np.array_equal(got[:, 0], ref[:, 0])  # the same sampling instants, k te
    return float((np.abs(got[:, 1:] - ref[:, 1:]) / np.maximum(1.0, np.abs(ref[:, 1:]))).max())


@pytest.mark.parametrize(("kind", "clean"), [("fusion", False), ("fusion", True), ("pid", False), ("mpc", False)])
def test_c_master_equals_our_master_at_one_sample_io_delay(
    host, plant, native_controller_fmus, no_disturbances, kind, clean, tmp_path
):
    from cosim.scenario import load_scenario

    sc = no_disturbances if clean else load_scenario(SCENARIO)
    got = _c_loop(host, plant, native_controller_fmus[(kind, "2")], sc, tmp_path)
    ref = _master(sc, kind)
    assert _error(got, ref) <= 1e-8
    # the loop did its work: the set-point steps were followed (and, with disturbances, the pump head fell)
    q = got[:, 1 + N : 1 + 2 * N]
    assert np.abs(q[-1] - [1.0, 2.5, 3.7]).max() < 0.02
    assert np.ptp(got[:, -1]) > (10.0 if not clean else 0.0)


def test_c_master_equals_our_master_with_active_limits(host, plant, native_controller_fmus, tmp_path):
    """The MPC with a rate bound and soft upper flow limits: DAQP in C, OSQP in Python, to the QP's tolerance."""
    from controllers.factory import build_controller
    from cosim.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    spec = scenario_spec()
    got = _c_loop(host, plant, native_controller_fmus[("mpc-limits", "2")], sc, tmp_path)
    ref = _master(sc, "mpc", controller=build_controller("mpc", spec.model, constrained(spec.config)))
    assert _error(got, ref) <= 1e-6
    du = np.abs(np.diff(got[:, 1 : 1 + N], axis=0))
    assert du.max() <= 0.02 + 1e-9 and (du > 0.02 - 1e-6).any()  # the rate bound is active


def test_the_comparison_sees_another_coupling(host, plant, native_controller_fmus, tmp_path):
    from cosim.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    got = _c_loop(host, plant, native_controller_fmus[("fusion", "2")], sc, tmp_path)
    assert _error(got, _master(sc, "fusion", io_delay=0)) > 1e-3


def test_c_master_refuses_a_bad_schedule(host, plant, native_controller_fmus, tmp_path):
    from cosim.scenario import load_scenario

    ctrl = unpack(native_controller_fmus[("pid", "2")], tmp_path / "ctrl")
    good = loop_schedule(load_scenario(SCENARIO), plant, ctrl, RECORD)
    cases = {
        "loops 0": ("loops", good.replace("loops 3", "loops 0", 1)),
        "te": ("te: expected a number > 0", good.replace("te 1.0", "te -1.0", 1)),
        "record": ("record", good.replace("record 4", "record x", 1)),
        "keyword": ("unknown keyword 'bogus'", good.replace("\nend", "\nbogus 1\nend")),
        "no end": ("end", good.replace("\nend", "")),
        "r not from 0": ("r (the first)", re.sub(r"\nr 0 ", "\nr 5 ", good)),
        "set late": ("set", good.replace("\nend", "\nset 1200 0 1.0\nend")),
    }
    for case, (message, text) in cases.items():
        path = tmp_path / "bad.txt"
        path.write_text(text, encoding="utf-8")
        with pytest.raises(RuntimeError, match="exited 2") as err:
            run_loop(host, plant, ctrl, path)
        assert message in str(err.value), (case, str(err.value))
    with pytest.raises(RuntimeError, match="exited 2"):
        run_loop(host, plant, ctrl, tmp_path / "missing.txt")
    # a library that is not there, a GUID that is not the FMU's
    schedule = tmp_path / "good.txt"
    schedule.write_text(good, encoding="utf-8")
    with pytest.raises(RuntimeError, match=r"(?s)exited 3: cannot load"):
        run_loop(host, plant, dataclasses.replace(ctrl, lib=tmp_path / "none.so"), schedule)
    with pytest.raises(RuntimeError, match=r"(?s)exited 5: .*fmi2Instantiate of the controller returned NULL"):
        run_loop(host, plant, dataclasses.replace(ctrl, guid="{not-the-guid}"), schedule)
    # a controller refuses a set-point outside its range: the call and the sample are named
    path = tmp_path / "range.txt"
    path.write_text(good.replace("\nend", "").replace("r 0 2.0", "r 0 -5.0") + "\nend\n", encoding="utf-8")
    with pytest.raises(RuntimeError, match=r"(?s)exited 5: .*controller fmi2SetReal \(r\) at sample 0"):
        run_loop(host, plant, ctrl, path)
