"""Ctrl-C and SIGKILL at every stage of `waterflood run`: the previous results stay intact, no temporaries
remain, the message tells what happened, SIGINT exits 130.

Each case runs the CLI in a child process (a few seconds each: marked slow). The signal is sent by the child to itself from a hook inside the
run (the progress callback, the plant's doStep inside the FMU, the Parquet writer, a plot function, the rename
of the results), never from a timer, so no case depends on timing.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import textwrap
import threading

import pytest

from cosim.cli import main
from cosim.interrupts import deferred_interrupts, interrupt_point, is_default_sigint_handler
from cosim.results import read_results

RUN = ["run", "paper_flow_control", "--controller", "mpc", "--duration", "20", "--no-progress"]

# the hooks, each installed in the child before the CLI runs; SIG is the signal, AT the sample or call
HOOKS = {
    "loop": """
        import cosim.cli as cli
        def _bars(kinds, n_steps, enabled):
            def update(kind, k):
                if k == AT:
                    os.kill(os.getpid(), SIG)
            return update
        cli._progress_bars = _bars
    """,
    "fmu_do_step": """
        import cosim.plant as plant
        _start = plant.FmuPlant.start
        calls = [0]
        def start(self, *a, **k):
            _start(self, *a, **k)
            slave = next(m for n, m in sys.modules.items() if n.startswith("wf_plant_"))   # the FMU's slave module
            cls = slave.LayeredInjectionWell   # the slave class inside the FMU, this interpreter
            if getattr(cls, "_hooked", False):
                return
            original = cls.do_step
            def do_step(self, t, h):
                calls[0] += 1
                if calls[0] == AT:
                    os.kill(os.getpid(), SIG)   # handled while fmi2DoStep runs the slave's Python code
                return original(self, t, h)
            cls.do_step, cls._hooked = do_step, True
        plant.FmuPlant.start = start
    """,
    "writing": """
        import pyarrow.parquet as pq
        _write = pq.write_table
        def write_table(*a, **k):
            os.kill(os.getpid(), SIG)
            return _write(*a, **k)
        pq.write_table = write_table
    """,
    "plotting": """
        import cosim.plots as plots
        _plot = plots.plot_equipment
        def plot_equipment(*a, **k):   # the first plot is already written into the stage
            os.kill(os.getpid(), SIG)
            return _plot(*a, **k)
        plots.plot_equipment = plot_equipment
    """,
    "renaming": """
        import cosim.fileio as fileio
        _replace, _exchange = os.replace, fileio._exchange
        moved = [0]
        def count():
            moved[0] += 1
            if moved[0] == AT:
                os.kill(os.getpid(), SIG)
        def replace(src, dst):
            _replace(src, dst)
            if os.path.basename(os.path.dirname(dst)).startswith(".waterflood-tmp-"):
                return   # a rename inside the stage (a plot's own atomic write), not into --out
            count()
        def exchange(a, b):   # the swap of the stage and --out (cosim.fileio: the folder exchange)
            _exchange(a, b)
            count()
        os.replace, fileio._exchange = replace, exchange
    """,
    "linking": """
        _link = os.link
        linked = [0]
        def link(*a, **k):   # the hard links of the other entries of --out into the stage
            _link(*a, **k)
            linked[0] += 1
            if linked[0] == AT:
                os.kill(os.getpid(), SIG)
        os.link = link
    """,
    "before_exchange": """
        import cosim.fileio as fileio
        _exchange = fileio._exchange
        def exchange(a, b):
            os.kill(os.getpid(), SIG)
            _exchange(a, b)
        fileio._exchange = exchange
    """,
}


@pytest.fixture(autouse=True)
def terminal_sigint():
    """Python's own SIGINT handler for each test, as a terminal gives it, also when the tests were started with
    SIGINT ignored (nohup, a background job: an ignored signal stays ignored); restored afterwards. The child
    processes set theirs themselves (the first line of each child script)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.getsignal(signal.SIGINT)
    if before is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


def _child(tmp_path, hook, sig, at, args):
    script = tmp_path / "child.py"
    script.write_text(
        "import os, signal, sys\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"  # a terminal's Ctrl-C, however started
        f"SIG, AT = signal.{sig}, {at}\n"
        + textwrap.dedent(HOOKS[hook])
        + "\nfrom cosim.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    )
    return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def previous(tmp_path_factory):
    """The folder of a complete earlier run (in-process, with plots)."""
    out = tmp_path_factory.mktemp("previous")
    assert main([*RUN, "--in-process", "--duration", "10", "--out", str(out)]) == 0
    return out


def _snapshot(folder):
    return {p.name: p.read_bytes() if p.is_file() else "<folder>" for p in sorted(folder.iterdir())}


def _assert_untouched(out, before, proc):
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        f"waterflood: interrupted; no result file was written (the files in {out} are as they were)"
    )
    assert "Traceback" not in proc.stderr
    assert _snapshot(out) == before  # same names (no temporaries), same bytes


@pytest.mark.slow
@pytest.mark.parametrize(
    ("hook", "at"),
    [("loop", 7), ("writing", 0), ("plotting", 0)],
    ids=["stepping loop", "writing the results", "plotting"],
)
def test_sigint_in_process_leaves_the_previous_results(tmp_path, previous, hook, at):
    out = tmp_path / "out"
    shutil.copytree(previous, out)
    before = _snapshot(out)
    proc = _child(tmp_path, hook, "SIGINT", at, [*RUN, "--in-process", "--out", str(out)])
    _assert_untouched(out, before, proc)
    if hook == "loop":
        assert "sigma_p q" not in proc.stdout  # it stopped in the loop, before the table


@pytest.mark.fmu
@pytest.mark.slow
@pytest.mark.parametrize(("hook", "at"), [("loop", 7), ("fmu_do_step", 5)], ids=["stepping loop", "inside doStep"])
def test_sigint_with_the_fmu_leaves_the_previous_results(tmp_path, previous, built_fmu, hook, at):
    out = tmp_path / "out"
    shutil.copytree(previous, out)
    before = _snapshot(out)
    proc = _child(tmp_path, hook, "SIGINT", at, [*RUN, "--fmu", str(built_fmu), "--out", str(out)])
    _assert_untouched(out, before, proc)
    assert "fmi2DoStep" not in proc.stderr and "status 4" not in proc.stderr  # the FMU was never stopped mid-step


@pytest.mark.slow
def test_sigint_while_the_files_are_renamed_completes_the_set(tmp_path, previous):
    out = tmp_path / "out"
    shutil.copytree(previous, out)
    old = _snapshot(out)
    proc = _child(tmp_path, "renaming", "SIGINT", 1, [*RUN, "--in-process", "--duration", "15", "--out", str(out)])
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        f"waterflood: interrupted after this run's files were complete in {out} (all of them replaced)"
    )
    new = _snapshot(out)
    assert sorted(new) == sorted(old)  # the same set of files, no temporary
    assert sorted(n for n in new if new[n] != old[n]) == sorted(new)  # every file is the new run's
    df, meta = read_results(out / "results.csv")
    assert len(df) == 15 and sorted(meta["files"]) == sorted(new)


@pytest.mark.slow
def test_sigkill_while_plotting_leaves_nothing_after_the_next_run(tmp_path, previous):
    out = tmp_path / "out"
    shutil.copytree(previous, out)
    before = _snapshot(out)
    proc = _child(tmp_path, "plotting", "SIGKILL", 0, [*RUN, "--in-process", "--out", str(out)])
    assert proc.returncode == -signal.SIGKILL
    assert _snapshot(out) == before  # the previous results are intact
    stale = [p for p in out.parent.iterdir() if p.name.startswith(".waterflood-tmp-")]
    assert len(stale) == 1 and stale[0].is_dir()  # the stage, beside --out (the folder exchange)
    # a file an old version left with its own atomic writer is cleaned as well
    (out / ".fig13_equipment.png.abcd1234.tmp").write_bytes(b"half a png")
    assert main([*RUN, "--in-process", "--duration", "12", "--no-plots", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "results.csv",
        "results.json",
        "results.parquet",
        "steps.csv",
        "table3.csv",
    ]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".waterflood-tmp-")]  # removed as well


def _with_user_entries(out):
    (out / "notes.txt").write_text("the user's own file")
    (out / "extra").mkdir()
    (out / "extra" / "data.csv").write_text("a,b\n1,2\n")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("hook", "at", "complete"),
    [("linking", 1, "old"), ("before_exchange", 0, "old"), ("renaming", 1, "new")],
    ids=["after-the-first-link", "before-the-exchange", "after-the-exchange"],
)
def test_sigkill_in_the_final_move_leaves_one_complete_set(tmp_path, previous, hook, at, complete):
    """SIGKILL at each point of the final move (issue 20): the folder holds the old complete set or the new
    complete set (the folder exchange of cosim.fileio), and the user's own entries in it stay."""
    out = tmp_path / "out"
    shutil.copytree(previous, out)
    _with_user_entries(out)
    before = _snapshot(out)
    proc = _child(tmp_path, hook, "SIGKILL", at, [*RUN, "--in-process", "--duration", "15", "--out", str(out)])
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    after = _snapshot(out)
    assert (out / "notes.txt").read_text() == "the user's own file"
    assert (out / "extra" / "data.csv").read_text() == "a,b\n1,2\n"
    if complete == "old":
        assert after == before
        return
    assert sorted(after) == sorted(before)  # the same names, nothing hidden
    ours = [n for n in after if n not in ("notes.txt", "extra")]
    assert all(after[n] != before[n] for n in ours)  # every file of the run is the new run's
    df, meta = read_results(out / "results.csv")
    assert len(df) == 15 and sorted(meta["files"]) == sorted(ours)


def test_the_sigint_handler_is_restored(tmp_path):
    assert is_default_sigint_handler(signal.getsignal(signal.SIGINT))
    assert main([*RUN, "--in-process", "--duration", "3", "--no-plots", "--out", str(tmp_path)]) == 0
    assert is_default_sigint_handler(signal.getsignal(signal.SIGINT))


# ---------------------------------------------------------------------------------------------------
# the mechanism
# ---------------------------------------------------------------------------------------------------
def _sigint():
    signal.raise_signal(signal.SIGINT)


def test_a_sigint_in_a_block_is_raised_at_the_next_safe_point():
    done = []
    with pytest.raises(KeyboardInterrupt), deferred_interrupts():
        _sigint()
        done.append("after the signal")  # not interrupted here
        interrupt_point()
        done.append("after the safe point")
    assert done == ["after the signal"]
    assert is_default_sigint_handler(signal.getsignal(signal.SIGINT))


def test_a_sigint_after_the_last_safe_point_is_raised_at_the_end_of_the_block():
    done = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupts():
            with deferred_interrupts():  # nested: only the outermost block acts
                _sigint()
                done.append("inner")
            done.append("outer")
        done.append("after")
    assert done == ["inner", "outer"]
    interrupt_point()  # nothing pending any more
    with pytest.raises(KeyboardInterrupt):
        _sigint()  # outside a block SIGINT raises at once again


def test_nothing_is_installed_over_a_program_s_own_handler_or_off_the_main_thread():
    seen = []
    previous = signal.signal(signal.SIGINT, lambda s, f: seen.append(s))
    try:
        with deferred_interrupts():
            _sigint()
            interrupt_point()
        assert seen == [signal.SIGINT]
    finally:
        signal.signal(signal.SIGINT, previous)
    errors = []

    def worker():
        try:
            with deferred_interrupts():
                interrupt_point()
        except BaseException as exc:  # pragma: no cover - the assertion below reports it
            errors.append(exc)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert errors == [] and is_default_sigint_handler(signal.getsignal(signal.SIGINT))
