"""`waterflood run` and `waterflood weights`: output files, printed table, user errors."""

from __future__ import annotations

import pytest

from cosim.cli import main
from cosim.results import read_results
from cosim.scenario import shipped_scenarios

FLOW = str(shipped_scenarios()["paper_flow_control"])
PNG = b"\x89PNG\r\n\x1a\n"


def test_run_one_controller_through_the_fmu(tmp_path, built_fmu, capsys):
    code = main(
        [
            "run",
            FLOW,
            "--controller",
            "pid",
            "--fmu",
            str(built_fmu),
            "--duration",
            "40",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "sigma_p q" in out and "\npid " in out and "paper, Table 3:" in out
    for name in ("results.csv", "results.parquet", "table3.csv", "fig11_12_layer_flows.png", "fig13_equipment.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert (tmp_path / "fig13_equipment.png").read_bytes()[:8] == PNG
    df, meta = read_results(tmp_path / "results.parquet")
    assert len(df) == 40 and meta["fmu"] == str(built_fmu)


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


def test_weights_command(tmp_path, capsys):
    assert main(["weights", FLOW, "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    lines = [line.split() for line in out.splitlines() if line[:4].strip() in ("1", "2", "3")]
    assert len(lines) == 3 and all(0.0 <= float(r[1]) <= 1.0 for r in lines)
    assert "paper's weights for its own well: 0.625, 0.57, 0.25" in out
    assert (tmp_path / "fig18_weights.png").read_bytes()[:8] == PNG


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "missing.toml"], "cannot read scenario file missing.toml"),
        (["run", FLOW, "--duration", "0.5", "--in-process"], "--duration must be at least te_s = 1 s, got 0.5"),
        (["run", FLOW, "--fmu", "nowhere.fmu"], "plant FMU nowhere.fmu not found"),
        (["weights", FLOW, "--step", "-1"], "--step must be > 0 m3/h, got -1"),
    ],
)
def test_user_errors_are_one_line(args, message, capsys, tmp_path):
    assert main([*args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("waterflood: error: ") and message in err and err.count("\n") == 1


def test_bad_choice_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", FLOW, "--controller", "lqr"])
    assert exc.value.code == 2 and "invalid choice: 'lqr'" in capsys.readouterr().err


def test_a_crash_mid_run_writes_no_result_file(tmp_path, monkeypatch, capsys):
    from controllers.mpc import MPC

    (tmp_path / "results.csv").write_text("previous results\n")
    calls = {"n": 0}
    original = MPC.step

    def crash(self, t, y, r):
        calls["n"] += 1
        if calls["n"] == 25:
            raise KeyboardInterrupt  # the user stops the run
        return original(self, t, y, r)

    monkeypatch.setattr(MPC, "step", crash)
    assert (
        main(
            [
                "run",
                FLOW,
                "--controller",
                "mpc",
                "--in-process",
                "--duration",
                "60",
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 130
    )
    assert "interrupted; no result file was written" in capsys.readouterr().err
    assert (tmp_path / "results.csv").read_text() == "previous results\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.csv"]


def test_weights_override(tmp_path, capsys):
    assert (
        main(
            [
                "run",
                FLOW,
                "--controller",
                "fusion",
                "--weights",
                "0.625,0.57,0.25",
                "--in-process",
                "--duration",
                "20",
                "--out",
                str(tmp_path),
                "--no-plots",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "fusion weights (from --weights): 0.625, 0.57, 0.25" in capsys.readouterr().out
    _, meta = read_results(tmp_path / "results.parquet")
    assert meta["fusion_weights"] == [0.625, 0.57, 0.25]
    assert main(["run", FLOW, "--weights", "0.5,2", "--in-process", "--out", str(tmp_path)]) == 2
    assert "--weights needs 3 weights in [0, 1], got [0.5, 2.0]" in capsys.readouterr().err
