"""Pool workers end with their parent (issue 20, row 3): SIGKILL or SIGTERM to a process running the
throughput search's pool or the calibration's pool leaves no worker behind (as the sweep's pool already did).

The child process starts the real pool of each (the task it runs is replaced by one that writes the worker's
process id and waits), the test waits until every worker has written its id, sends the signal to the child,
and then waits for the workers to end (a generous limit: they end at once, the limit only keeps a failing test
from hanging). Nothing depends on timing to pass.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytestmark = pytest.mark.slow

CHILD = {
    "throughput": """
        import cosim.wavecode.throughput as tp
        from cosim.scenario import load_scenario
        def waiting(task):
            open(os.path.join(PIDS, str(os.getpid())), "w").close()
            time.sleep(3600)
        tp._trial_task = waiting   # forked workers run this module's function
        tp.search(load_scenario("paper_wavecode"), ["pid"], workers=2, amplitude=False)
    """,
    "calibration": """
        from cosim.calibration._evaluator import _Evaluator
        from cosim.scenario import load_scenario
        ev = _Evaluator(load_scenario("paper_flow_control"), print, workers=2)
        futures = [ev._submit(mark_and_wait, k) for k in range(2)]
        time.sleep(3600)
    """,
}

HELPER = """
def mark_and_wait(_k):
    open(os.path.join(PIDS, str(os.getpid())), "w").close()
    time.sleep(3600)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().split(") ")[-1].split()[0] != "Z"  # a zombie has ended
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
@pytest.mark.parametrize("pool", sorted(CHILD))
def test_pool_workers_end_with_their_parent(tmp_path, pool, sig):
    pids_dir = tmp_path / "pids"
    pids_dir.mkdir()
    script = tmp_path / "child.py"
    module = tmp_path / "orphan_helper.py"  # importable by the calibration's workers (fork: already imported)
    module.write_text(f"import os, time\nPIDS = {str(pids_dir)!r}\n" + HELPER)
    script.write_text(
        "import os, sys, time\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        f"PIDS = {str(pids_dir)!r}\n"
        "from orphan_helper import mark_and_wait\n" + textwrap.dedent(CHILD[pool])
    )
    err = tmp_path / "stderr.txt"
    with err.open("wb") as f:
        proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.DEVNULL, stderr=f)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 300
        while len(workers) < 2:
            assert proc.poll() is None, err.read_text()
            assert time.monotonic() < deadline, "the workers did not start"
            time.sleep(0.05)
            workers = [int(p.name) for p in pids_dir.iterdir()]
        proc.send_signal(sig)
        proc.wait(timeout=60)
        deadline = time.monotonic() + 60
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [p for p in workers if _alive(p)], f"{pool}: workers left running after {sig.name} to the parent"
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in workers:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
