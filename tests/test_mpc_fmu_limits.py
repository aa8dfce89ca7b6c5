"""The MPC controller FMU's declared horizon limits are ones it meets (issue 20, row 7).

P = M = 2000 (the former declared maximum) took 251 s and 3.4 GB in exitInitializationMode. The declared
maxima are now 6000 / N and 600 / N (at most 2000; :func:`controllers.fmu_variables.max_horizons`): the FMU at
its declared maximum initialises and steps in a child process (a crash is a failed test) with bounded memory,
and one more is refused by name. Times are measured by benchmarks/bench_mpc_fmu_horizon.py, not here.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from controllers.fmu_variables import MAX_QP_MOVES, max_horizons, setting_values

CHILD = """
import json, resource, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path, P, M = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
limits = {v.name: (v.min, v.max) for v in md.modelVariables if v.name.startswith("mpc.") and "horizon" in v.name}
msgs = []
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="limits")
fmu.instantiate(loggingOn=True)
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.setInteger([vr["mpc.prediction_horizon"]], [P])
fmu.setInteger([vr["mpc.control_horizon"]], [M])
fmu.exitInitializationMode()
try:
    status = fmu.fmi2DoStep(fmu.component, 0.0, float(md.defaultExperiment.stepSize), 1)
except Exception as exc:  # fmpy raises on fmi2Discard
    status = exc.status
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print("RESULT " + json.dumps({"limits": limits, "status": int(status), "rss_MB": rss}), flush=True)
import os; os._exit(0)
"""


def test_max_horizons_scale_with_the_loops():
    assert max_horizons(3) == (2000, 200)
    assert max_horizons(64) == (93, 9)
    assert max_horizons(1) == (2000, MAX_QP_MOVES)


def test_a_scenario_beyond_the_fmu_limit_is_refused_by_name():
    from controllers.config import ControllerConfig

    cfg = ControllerConfig.from_dict({"mpc": {"prediction_horizon": 300, "control_horizon": 201}}, n_loops=3)
    with pytest.raises(ValueError, match=r"controllers\.mpc\.control_horizon: .*200"):
        setting_values("mpc", cfg, 3)


def _child(fmu, P, M):
    proc = subprocess.run([sys.executable, "-c", CHILD, str(fmu), str(P), str(M)], capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(next(x for x in proc.stdout.splitlines() if x.startswith("RESULT "))[len("RESULT ") :])


@pytest.mark.fmu
@pytest.mark.slow
def test_mpc_fmu_at_its_declared_maximum_initialises_with_bounded_memory(controller_fmus_of):
    fmu = controller_fmus_of("paper_flow_control")["mpc"]
    P, M = max_horizons(3)
    res = _child(fmu, P, M)
    assert res["limits"]["mpc.prediction_horizon"][1] == str(P)
    assert res["limits"]["mpc.control_horizon"][1] == str(M)
    assert res["status"] == 0  # built and stepped
    assert res["rss_MB"] < 1024  # bounded memory (measured: about 200 MB)
    assert _child(fmu, P, M + 1)["status"] == 2  # one more: refused by name, the step discarded
