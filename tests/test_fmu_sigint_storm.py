"""A storm of SIGINTs while fmpy steps the plant FMU or the MPC controller FMU (issue 20, row 2).

The child process (a host using Python's default SIGINT handler, as fmpy's users have) steps the FMU in a loop
while a thread sends it 20 real SIGINTs; each one lands wherever the main thread is (inside the FMU's Python
code or in the host's loop). Whatever the timing, nothing may be fatal or crash: every call answers fmi2OK or
fmi2Discard, the host gets its ``KeyboardInterrupt`` in its own code (the FMU defers a signal that arrives
inside an FMI call and passes it on after the call), and the instance steps on afterwards.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

CHILD = textwrap.dedent(
    """
    import json, os, signal, sys, threading, time
    from ctypes import byref
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
    from fmpy import calloc, free
    from fmpy.logging import addLoggerProxy

    signal.signal(signal.SIGINT, signal.default_int_handler)   # a terminal's Ctrl-C, whatever started this test
    path, step = sys.argv[1], float(sys.argv[2])
    md = read_model_description(path)
    logs = []
    def logger(component, instance, status, category, message):
        logs.append([int(status), message.decode("utf-8", "replace")])
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(cb))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="storm")
    fmu.instantiate(callbacks=cb, loggingOn=True)
    dll, c = fmu.dll, fmu.component
    statuses, interrupts = [], 0
    for call in (lambda: dll.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0),
                 lambda: dll.fmi2EnterInitializationMode(c), lambda: dll.fmi2ExitInitializationMode(c)):
        statuses.append(int(call()))

    go = threading.Event()

    def storm():
        go.wait()
        for _ in range(20):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.02)

    sender = threading.Thread(target=storm)
    sender.start()
    go.set()   # from here on, every line of the host may be interrupted: each one is inside the try
    import re

    def now():   # where the FMU is: the host may be interrupted between a step and counting it; the FMU's
        # refusal of a step that does not continue names the end of the previous one
        for status, msg in reversed(logs):
            m = re.search(r"which ended at (\\S+) s", msg)
            if m:
                return float(m.group(1))
        return None

    t = 0.0
    while True:
        try:
            if not (sender.is_alive() or t < 40 * step):   # at least 40 steps, and as long as the storm lasts
                break
            n = len(logs)
            status = int(dll.fmi2DoStep(c, t, step, 1))
            statuses.append(status)
            t = t + step if status == 0 else (now() if len(logs) > n and now() is not None else t)
        except KeyboardInterrupt:
            interrupts += 1
    final = None
    for _ in range(200):   # an interrupt passed on after the last call arrives here, in the host's code
        try:
            time.sleep(0.01)
            n = len(logs)
            final = int(dll.fmi2DoStep(c, t, step, 1))
            if final == 0:
                break
            t = now() if len(logs) > n and now() is not None else t
        except KeyboardInterrupt:
            interrupts += 1
    print("RESULT " + json.dumps({"statuses": statuses, "interrupts": interrupts, "final": final, "logs": logs}))
    sys.stdout.flush()
    os._exit(0)   # the result is out; pythonfmu's exit is not what this test is about
    """
)


def _storm(tmp_path, fmu, step):
    script = tmp_path / "storm.py"
    script.write_text(CHILD)
    proc = subprocess.run(
        [sys.executable, str(script), str(fmu), str(step)], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, f"the host died (exit {proc.returncode}): {proc.stderr[-3000:]}"
    line = next(x for x in proc.stdout.splitlines() if x.startswith("RESULT "))
    res = json.loads(line[len("RESULT ") :])
    assert set(res["statuses"]) <= {0, 2}, res["statuses"]  # fmi2OK or fmi2Discard, never Error or Fatal
    assert not [m for s, m in res["logs"] if s >= 3], res["logs"]  # no error or fatal message
    assert res["final"] == 0, res  # the instance steps on
    assert res["interrupts"] >= 1  # the host got its KeyboardInterrupt
    print("deferred inside the FMU:", sum("SIGINT arrived" in m for _, m in res["logs"]), "of", res["interrupts"])
    return res


def test_sigint_storm_while_fmpy_steps_the_plant(built_fmu, tmp_path):
    _storm(tmp_path, built_fmu, 1.0)


def test_sigint_storm_while_fmpy_steps_the_mpc_fmu(controller_fmus_of, tmp_path):
    _storm(tmp_path, controller_fmus_of("paper_flow_control")["mpc"], 1.0)
