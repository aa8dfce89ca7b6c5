"""FMUContainer (the ``fmu-manipulation-toolbox`` package): a container FMU built from our exported SSP archive,
run in fmpy, against our master at ``io_delay_samples = 1``.

The container is a fixed-step master inside one FMU: it propagates the links during initialisation and passes
outputs to inputs between steps, so it couples as libcosim does. It reads the SSP's components and connections
(not its parameter bindings: the FMUs' own start values are the scenario's, so nothing is lost) and exposes every
link as a local variable (``layeredinjectionwell.q[1]``, ...), which fmpy records. Its internal step is the
system's communication step (``Assembly(..., default_step_size=...)``): left to itself it takes the largest
``DefaultExperiment`` step of the FMUs, te, which is wrong for a system with the sampling channel (te/2).
"""

from __future__ import annotations

import dataclasses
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
Assembly(ssp, fmu_directory=Path(work), default_step_size=step).make_fmu()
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
    h = system.spec.comm_step_s  # te, or te/2 with the sampling channel
    args = [system.ssp.name, str(work), repr(scenario.duration_s), repr(h), str(out), *names]
    done = subprocess.run([sys.executable, "-c", _CHILD, *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    res = np.load(out)
    n, m = scenario.n_steps, round(scenario.te_s / h)
    assert np.array_equal(res["time"][: n * m : m], np.arange(n) * scenario.te_s)
    return {name.split(".", 1)[1]: np.asarray(res[name][: n * m : m]) for name in names}


def test_container_runs_the_ground_valve_download_as_our_master(tmp_path):
    """paper_wavecode (a download by the ground valve, no disturbances): every sample equal."""
    sc = load_scenario("paper_wavecode")
    got = _container_run(sc, "pid", tmp_path)
    ref = run_scenario(sc, ["pid"], fmu=None, io_delay_samples=1)[0].table
    worst = float(np.max(np.abs(np.column_stack([got[q] for q in Q]) - ref[Q].to_numpy())))
    assert worst <= 1e-9, worst
    # the valve reaches the plant from the source FMU: the plant sees our master's openings
    assert np.array_equal(got["beta0"], ref["beta0"].to_numpy()) and sorted(set(got["beta0"])) == [0.8, 1.0]


def test_container_runs_the_disturbances_as_our_master(tmp_path):
    """paper_flow_control (cut after both disturbances): the pump head ramp at 450 s and the b[2] step at 550 s
    travel as the source's offsets into the plant's offset inputs, which FMUContainer links like every other
    signal: every sample equal (earlier versions carried them as master events it did not read, 0.195 m3/h)."""
    sc = load_scenario("paper_flow_control").replace(duration_s=600.0)
    got = _container_run(sc, "mpc", tmp_path)
    ref = run_scenario(sc, ["mpc"], fmu=None, io_delay_samples=1)[0].table
    calm = run_scenario(sc.replace(disturbances=()), ["mpc"], fmu=None, io_delay_samples=1)[0].table
    q = np.column_stack([got[q] for q in Q])
    assert float(np.max(np.abs(q - ref[Q].to_numpy()))) <= 1e-9
    assert float(np.max(np.abs(q - calm[Q].to_numpy()))) > 0.1  # the disturbance response is there


def test_container_runs_the_sampling_channel_as_our_master(tmp_path):
    """paper_poor_sampling without its jitter, cut at 200 s (drops, a burst, noise, quantisation): the sampling
    channel FMU between the plant and the controller, the container stepping at te/2: every sample equal."""
    sc = load_scenario("paper_poor_sampling")
    sc = sc.replace(anomalies=dataclasses.replace(sc.anomalies, jitter_s=0.0), duration_s=200.0)
    got = _container_run(sc, "pid", tmp_path)
    ref = run_scenario(sc, ["pid"], fmu=None, io_delay_samples=1)[0].table
    assert float(ref["anom.held"].sum()) > 0  # the anomalies are there
    worst = float(np.max(np.abs(np.column_stack([got[q] for q in Q]) - ref[Q].to_numpy())))
    assert worst <= 1e-9, worst
