"""FMUContainer (the ``fmu-manipulation-toolbox`` package): a container FMU built from our exported SSP archive,
run in fmpy, against our master at ``io_delay_samples = 1``.

The container is a fixed-step master inside one FMU: it propagates the links during initialisation and passes
outputs to inputs between steps, so it couples as libcosim does. It reads the SSP's components and connections
(not its parameter bindings: the FMUs' own start values are the scenario's, so nothing is lost) and exposes every
link as a local variable (``layeredinjectionwell.q[1]``, ...), which fmpy records.
"""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from cosim.engines import export_system
from cosim.master import run_scenario
from cosim.scenario import load_scenario

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

Q = ["q[1]", "q[2]", "q[3]"]


#: builds and simulates the container in a child process: FMUContainer's binary loads the embedded pythonfmu
#: FMUs into the process, and in a process that has loaded other builds of them before (the test run) it
#: crashed in fmi2Instantiate; a fresh process runs it every time
_CHILD = """
import sys
from pathlib import Path
import numpy as np
from fmu_manipulation_toolbox.assembly import Assembly
from fmpy import simulate_fmu
ssp, work, stop, step, out = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4]), sys.argv[5]
names = sys.argv[6:]
Assembly(ssp, fmu_directory=Path(work)).make_fmu()
res = simulate_fmu(work + "/" + ssp[: -len(".ssp")] + ".fmu", stop_time=stop, output_interval=step, output=names)
np.savez(out, time=res["time"], **{n: res[n] for n in names})
"""


def _container_run(scenario, kind, tmp_path):
    """Export, build the container FMU from the SSP archive alone, simulate it in fmpy: the layer flows and the
    ground valve opening at t_k (rows k = 0 .. n_steps - 1)."""
    pytest.importorskip("fmu_manipulation_toolbox.assembly")
    system = export_system(scenario, kind, tmp_path / "system")
    work = tmp_path / "container"
    work.mkdir()
    shutil.copy(system.ssp, work / system.ssp.name)  # the archive alone: FMUContainer unpacks the FMUs from it
    names = [f"layeredinjectionwell.{q}" for q in Q]
    if scenario.ground_valve_changes:
        names.append("waterfloodsetpoints.beta0")
    out = tmp_path / "run.npz"
    args = [system.ssp.name, str(work), repr(scenario.duration_s), repr(scenario.te_s), str(out), *names]
    done = subprocess.run([sys.executable, "-c", _CHILD, *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    res = np.load(out)
    n = scenario.n_steps
    assert np.array_equal(res["time"][:n], np.arange(n) * scenario.te_s)
    return {name.split(".", 1)[1]: np.asarray(res[name][:n]) for name in names}


def test_container_runs_the_ground_valve_download_as_our_master(tmp_path):
    """paper_wavecode (a download by the ground valve, no disturbances): every sample equal."""
    sc = load_scenario("paper_wavecode")
    got = _container_run(sc, "pid", tmp_path)
    ref = run_scenario(sc, ["pid"], fmu=None, io_delay_samples=1)[0].table
    worst = float(np.max(np.abs(np.column_stack([got[q] for q in Q]) - ref[Q].to_numpy())))
    assert worst <= 1e-9, worst
    # the valve reaches the plant from the source FMU: the plant sees our master's openings
    assert np.array_equal(got["beta0"], ref["beta0"].to_numpy()) and sorted(set(got["beta0"])) == [0.8, 1.0]


def test_container_lacks_the_disturbances_that_are_still_events(tmp_path):
    """paper_flow_control: equal until the pump head ramp at 450 s, which the system carries as master events
    (disturbances.json) that FMUContainer does not read; measured 0.195 m3/h at most (the MPC)."""
    sc = load_scenario("paper_flow_control")
    got = _container_run(sc, "mpc", tmp_path)
    ref = run_scenario(sc, ["mpc"], fmu=None, io_delay_samples=1)[0].table
    d = np.max(np.abs(np.column_stack([got[q] for q in Q]) - ref[Q].to_numpy()), axis=1)
    assert d[:452].max() <= 1e-9 and d.max() > 0.1
