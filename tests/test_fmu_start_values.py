"""Start values through ``fmpy.simulate_fmu`` (issue 20, row 6): ``Pm = 100`` and ``b[1] = 10`` are valid
together, and the plant FMU checks the combination at the end of initialisation, whatever the order in which
fmpy sets them. Runs in a child process (a crash is a failed test)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

CHILD = """
import json, sys
from fmpy import simulate_fmu
res = simulate_fmu(sys.argv[1], start_values=json.loads(sys.argv[2]), stop_time=5.0, output_interval=1.0,
                   output=["Pm", "b[1]", "Q"])
print("RESULT " + json.dumps({"time": [float(t) for t in res["time"]], "Pm": float(res["Pm"][-1]),
                              "b1": float(res["b[1]"][-1]), "Q": float(res["Q"][-1])}))
"""


@pytest.mark.parametrize(
    "start", [{"Pm": 100.0, "b[1]": 10.0}, {"b[1]": 10.0, "Pm": 100.0}], ids=["Pm-first", "b-first"]
)
def test_simulate_fmu_with_pm_100_and_b1_10(built_fmu, start):
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(built_fmu), json.dumps(start)], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(next(x for x in proc.stdout.splitlines() if x.startswith("RESULT "))[len("RESULT ") :])
    assert res["time"][-1] == 5.0  # the run went to its end, not stopped at t = 0
    assert res["Pm"] == 100.0 and res["b1"] == 10.0
    assert res["Q"] >= 0.0
