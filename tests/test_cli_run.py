"""`waterflood run` and `waterflood weights`: output files, printed table, every option checked before any work."""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import zipfile

import pytest

from cosim.cli import main
from cosim.results import read_results
from cosim.scenario import shipped_scenarios

FLOW = str(shipped_scenarios()["paper_flow_control"])
PNG = b"\x89PNG\r\n\x1a\n"
RUN_FILES = [
    "fig11_12_layer_flows.png",
    "fig13_equipment.png",
    "results.csv",
    "results.json",
    "results.parquet",
    "steps.csv",
]


def _one_error_line(capsys, *needles):
    err = capsys.readouterr().err
    assert err.startswith("waterflood: error: ") and err.count("\n") == 1, err
    for n in needles:
        assert n in err, (n, err)
    assert "Traceback" not in err
    return err


@pytest.mark.fmu
def test_run_one_controller_through_the_fmu(tmp_path, built_fmu, capsys):
    args = ["run", FLOW, "--controller", "pid", "--fmu", str(built_fmu), "--duration", "40", "--out", str(tmp_path)]
    code = main([*args, "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out
    assert "sigma_p q" in out and "\npid " in out and "paper, Table 3:" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*RUN_FILES, "table3.csv"])
    for name in ("results.csv", "results.parquet", "table3.csv", "fig11_12_layer_flows.png", "fig13_equipment.png"):
        assert (tmp_path / name).stat().st_size > 0, name
        assert f"wrote {tmp_path / name}" in out
    assert (tmp_path / "fig13_equipment.png").read_bytes()[:8] == PNG
    df, meta = read_results(tmp_path / "results.parquet")
    assert len(df) == 40 and meta["fmu"] == str(built_fmu)


@pytest.mark.slow
def test_run_all_in_process_with_optimal_weights(tmp_path, capsys):
    assert (
        main(["run", FLOW, "--in-process", "--duration", "30", "--out", str(tmp_path), "--no-plots", "--no-progress"])
        == 0
    )
    out = capsys.readouterr().out
    assert "fusion weights (optimal, Sec. 3.3):" in out
    table = out.split("sigma_p q", 1)[1].split("paper, Table 3:")[0]
    rows = [line.split()[0] for line in table.splitlines() if len(line.split()) == 8]
    assert rows == ["pid", "mpc", "cascade", "fusion"]
    df, meta = read_results(tmp_path / "results.csv")
    assert sorted(set(df["controller"])) == ["cascade", "fusion", "mpc", "pid"]
    assert len(meta["fusion_weights"]) == 3
    assert not list(tmp_path.glob("*.png"))


def test_a_run_without_plots_removes_the_plots_of_the_previous_run(tmp_path, capsys):
    base = ["run", FLOW, "--controller", "pid", "--in-process", "--duration", "10", "--out", str(tmp_path)]
    (tmp_path / "notes.txt").write_text("mine")
    assert main([*base, "--no-progress"]) == 0
    assert (tmp_path / "fig13_equipment.png").is_file()
    assert main([*base, "--no-progress", "--no-plots"]) == 0
    # the plots were the previous run's: they would not match this run's results
    names = ["notes.txt", "results.csv", "results.json", "results.parquet", "steps.csv", "table3.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == names
    assert (tmp_path / "notes.txt").read_text() == "mine"  # not a file of a run: left alone


@pytest.mark.slow
def test_weights_command(tmp_path, capsys):
    # one tolerance (the analysis' own) and no closed form: the exact evaluation only (both: tests/test_readings.py)
    assert main(["weights", FLOW, "--out", str(tmp_path), "--tolerances", "0.001", "--no-closed-form"]) == 0
    out = capsys.readouterr().out.split("\n\n")[0]  # the first table: the exact w*
    lines = [line.split() for line in out.splitlines() if line[:4].strip() in ("1", "2", "3")]
    assert len(lines) == 3 and all(0.0 <= float(r[1]) <= 1.0 for r in lines)
    assert "paper's weights for its own well: 0.625, 0.57, 0.25" in out
    assert (tmp_path / "fig18_weights.png").read_bytes()[:8] == PNG
    assert [p.name for p in tmp_path.iterdir()] == ["fig18_weights.png"]


def test_weights_override(tmp_path, capsys):
    args = ["run", FLOW, "--controller", "fusion", "--weights", "0.625,0.57,0.25", "--in-process"]
    assert main([*args, "--duration", "20", "--out", str(tmp_path), "--no-plots", "--no-progress"]) == 0
    assert "fusion weights (from --weights): 0.625, 0.57, 0.25" in capsys.readouterr().out
    _, meta = read_results(tmp_path / "results.parquet")
    assert meta["fusion_weights"] == [0.625, 0.57, 0.25]


# ---------------------------------------------------------------------------------------------------
# user errors: one line naming the option, exit 2, before any work
# ---------------------------------------------------------------------------------------------------
def _fake_fmu(path, identifier="LayeredInjectionWell", binaries=("linux64",), n_layers=3, xml=None):
    """A zip that looks like an FMU as far as its modelDescription.xml and its file list go."""
    variables = "".join(f'<ScalarVariable name="q[{i + 1}]"><Real/></ScalarVariable>' for i in range(n_layers))
    variables += '<ScalarVariable name="beta0"><Real/></ScalarVariable>'
    md = xml or (
        f'<?xml version="1.0"?><fmiModelDescription fmiVersion="2.0" modelName="{identifier}" guid="x">'
        f'<CoSimulation modelIdentifier="{identifier}"/><ModelVariables>{variables}</ModelVariables>'
        "</fmiModelDescription>"
    )
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", md)
        for b in binaries:
            ext = {"linux64": ".so", "win64": ".dll", "darwin64": ".dylib"}[b]
            z.writestr(f"binaries/{b}/{identifier}{ext}", b"\0")
    return path


def _error_cases(tmp):
    (tmp / "a_file").write_text("not a folder")
    (tmp / "text.fmu").write_text("not a zip")
    return [
        (["run", "missing.toml"], "cannot read scenario file missing.toml"),
        (
            ["run", "no_such_name"],
            "'no_such_name' is not a shipped scenario (shipped: paper_claims_variant, paper_flow_control",
        ),
        (["run", FLOW, "--duration", "0.5", "--in-process"], "--duration must be at least te_s = 1 s, got 0.5"),
        (["run", FLOW, "--duration", "-5", "--in-process"], "--duration must be at least te_s = 1 s, got -5"),
        (["run", FLOW, "--duration", "-1e3", "--in-process"], "--duration must be at least te_s = 1 s, got -1000"),
        (["run", FLOW, "--duration", "inf", "--in-process"], "--duration must be a finite number of seconds, got inf"),
        (["run", FLOW, "--duration", "nan", "--in-process"], "--duration must be a finite number of seconds, got nan"),
        (["run", FLOW, "--duration", "10.5", "--in-process"], "--duration must be a whole number of samples of te_s"),
        (["run", FLOW, "--duration", "abc", "--in-process"], "argument --duration: invalid float value: 'abc'"),
        (["run", FLOW, "--duration", "1e9", "--in-process"], "--duration 1e+09 s is 1e+09 samples x 4 controller(s)"),
        (["run", FLOW, "--duration", "1e30", "--in-process"], "the longest allowed here is --duration "),
        (["run", FLOW, "--fmu", "nowhere.fmu"], "--fmu: plant FMU nowhere.fmu not found"),
        (["run", FLOW, "--fmu", str(tmp / "text.fmu")], "text.fmu is not an FMU: not a zip archive"),
        (["run", FLOW, "--fmu", str(tmp)], "is not a file"),
        (
            ["run", FLOW, "--fmu", str(_fake_fmu(tmp / "win.fmu", binaries=("win64",)))],
            "has no binary for this platform (binaries/linux64/LayeredInjectionWell.so missing; it has: win64)",
        ),
        (
            ["run", FLOW, "--fmu", str(_fake_fmu(tmp / "other.fmu", identifier="BouncingBall"))],
            "is not the plant FMU: model identifier 'BouncingBall'",
        ),
        (
            ["run", FLOW, "--fmu", str(_fake_fmu(tmp / "two.fmu", n_layers=2))],
            "has 2 layers but the scenario's well has 3: build a matching one with python build_fmu.py --layers 3",
        ),
        (
            ["run", FLOW, "--fmu", str(_fake_fmu(tmp / "bad.fmu", xml="<fmi"))],
            "modelDescription.xml is not valid XML",
        ),
        (["run", FLOW, "--fmu", "x.fmu", "--in-process"], "argument --in-process: not allowed with argument --fmu"),
        (["run", FLOW, "--out", str(tmp / "a_file"), "--in-process"], "a_file is an existing file, not a folder"),
        (
            ["run", FLOW, "--out", str(tmp / "a_file" / "sub"), "--in-process"],
            "sub cannot be created: " + str(tmp / "a_file") + " is a file, not a folder",
        ),
        (
            ["run", FLOW, "--weights", "0.5,2,0.5", "--in-process"],
            "--weights values must be in [0, 1], got 0.5, 2, 0.5",
        ),
        (["run", FLOW, "--weights", "0.5,0.5", "--in-process"], "--weights needs 3 values (one fusion weight per"),
        (["run", FLOW, "--weights", "-0.5,0.5,0.5", "--in-process"], "--weights values must be in [0, 1]"),
        (["run", FLOW, "--weights", "a,b", "--in-process"], "expected comma-separated numbers, got 'a,b'"),
        (
            ["run", FLOW, "--controller", "pid", "--weights", "0.5,0.5,0.5", "--in-process"],
            "--weights sets the fusion weights, but this run has no fusion controller (['pid'])",
        ),
        (["run", FLOW, "--controller", "lqr"], "argument --controller: invalid choice: 'lqr'"),
        (["run", FLOW, "--bogus"], "unrecognized arguments: --bogus"),
        (["weights", FLOW, "--step", "-1"], "--step must be > 0 m3/h, got -1"),
        (["weights", FLOW, "--step", "inf"], "--step must be > 0 m3/h, got inf"),
        (["weights", FLOW, "--out", str(tmp / "a_file")], "--out " + str(tmp / "a_file") + " is an existing file"),
        (["calibrate", FLOW, "--maxfev", "0"], "--maxfev must be >= 1, got 0"),
        ([], "the following arguments are required: COMMAND"),
    ]


def test_user_errors_are_one_line(tmp_path, capsys, monkeypatch):
    # nothing expensive may run before the options are checked
    import controllers.weights
    import cosim.design
    import cosim.master

    def forbidden(*a, **k):
        raise AssertionError("computed before the options were checked")

    monkeypatch.setattr(controllers.weights, "optimal_weights", forbidden)
    monkeypatch.setattr(cosim.design, "design_model", forbidden)
    monkeypatch.setattr(cosim.master, "design_model", forbidden)
    monkeypatch.setattr(cosim.master, "run_scenario", forbidden)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    for args, message in _error_cases(tmp_path):
        if args and args[0] in ("run", "weights") and "--out" not in args:
            args = [*args, "--out", str(out)]
        assert main(args) == 2, args
        _one_error_line(capsys, message)
    assert not out.exists()  # no folder was created by a refused command
    assert not list(tmp_path.glob(".waterflood-*"))


def test_too_long_a_run_names_what_it_would_need(capsys, tmp_path):
    assert main(["run", FLOW, "--duration", "1e9", "--in-process", "--out", str(tmp_path)]) == 2
    err = _one_error_line(capsys)
    # 1e9 samples x 4 controllers of 85 columns: terabytes; the longest duration that fits is stated
    assert "would need about 1" in err and " TB of memory, more than the 4 GB a run may use" in err
    longest = float(err.rsplit("--duration ", 1)[1].split()[0])
    assert 1e5 < longest < 1e6
    assert main(["run", FLOW, "--duration", f"{longest + 1:g}", "--in-process", "--out", str(tmp_path)]) == 2
    capsys.readouterr()


def _drop_dac_override():
    """In the child: root loses CAP_DAC_OVERRIDE (bounding set), so permissions bind as for any user."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(24, 1, 0, 0, 0) != 0:  # PR_CAPBSET_DROP, CAP_DAC_OVERRIDE
        raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP) failed")


@pytest.mark.slow  # a child process
@pytest.mark.parametrize("sub", ["", "new/folder"])
def test_a_read_only_output_folder_is_refused_before_the_run(tmp_path, sub):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    out = ro / sub if sub else ro
    preexec = _drop_dac_override if os.geteuid() == 0 else None
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "cosim.cli", "run", FLOW, "--in-process", "--out", str(out), "--no-progress"],
            capture_output=True,
            text=True,
            preexec_fn=preexec,
            timeout=300,
        )
    finally:
        ro.chmod(0o755)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(f"waterflood: error: --out {out} is not writable") and proc.stderr.count("\n") == 1
    assert "Permission denied" in proc.stderr
    assert "scenario paper_flow_control" not in proc.stdout  # refused before the run started
    assert list(ro.iterdir()) == []


# ---------------------------------------------------------------------------------------------------
# bugs are not user errors
# ---------------------------------------------------------------------------------------------------
def test_an_unexpected_error_is_an_internal_error_with_a_hint(tmp_path, capsys, monkeypatch):
    import cosim.metrics

    def broken(*a, **k):
        raise ValueError("boom")

    monkeypatch.setattr(cosim.metrics, "table3", broken)
    args = ["run", FLOW, "--controller", "pid", "--in-process", "--duration", "5", "--out", str(tmp_path)]
    assert main([*args, "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("waterflood: internal error (a bug, please report it): ValueError: boom")
    assert "rerun with --debug" in err
    assert main([*args, "--no-progress", "--debug"]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and 'raise ValueError("boom")' in err
    assert list(tmp_path.iterdir()) == []  # nothing was written


def test_debug_shows_the_traceback_of_a_user_error(capsys):
    assert main(["--debug", "run", "missing.toml"]) == 2
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "ScenarioError" in err
    assert err.splitlines()[-1].startswith("waterflood: error: cannot read scenario file missing.toml")


@pytest.mark.slow
def test_a_run_without_plots_imports_neither_matplotlib_nor_python_control(tmp_path):
    """The run path stays light: matplotlib only when plots are written, python-control only for an ss view."""
    code = (
        "import sys\n"
        "from cosim.cli import main\n"
        f"rc = main(['run', 'paper_flow_control', '--controller', 'fusion', '--in-process', '--no-plots',\n"
        f"           '--no-progress', '--duration', '10', '--out', {str(tmp_path / 'out')!r}])\n"
        "print(rc, sorted(m for m in ('matplotlib', 'control', 'scipy.signal') if m in sys.modules))\n"
    )
    env = {**os.environ, "WATERFLOOD_CACHE_DIR": str(tmp_path / "cache")}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "0 []", out.stdout + out.stderr
