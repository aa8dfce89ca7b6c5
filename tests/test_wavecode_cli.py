"""`waterflood wavecode`: every option checked before any work (one line, exit 2, nothing written), and a short
run that decodes a message and writes its files (plant in-process)."""

from __future__ import annotations

import pandas as pd
import pytest

from cosim.cli import main
from cosim.results import read_results
from cosim.scenario import shipped_scenarios

TINY = """
name = "tiny"
well = "paper_3layer"
te_s = 1.0
duration_s = 200.0
seed = 3

[initial]
openings = "well"

[[setpoints]]
initial = 2.0
[[setpoints]]
initial = 1.5
[[setpoints]]
initial = 3.0

[ground_valve]
changes = [{ type = "wavecode", t_s = 20.0, Ts_s = 4.0, message = "x", preamble = "barker7", crc = "crc8", low = 0.8, high = 1.0, code = "manchester" }]

[downhole]
noise_std = { P = 0.005 }

[controllers]
run = ["pid", "fusion"]
[controllers.fusion]
weights = [0.11, 0.15, 0.04]
"""


def _write(tmp_path, text=TINY, name="tiny.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return str(p)


def _one_error_line(capsys, *needles):
    err = capsys.readouterr().err
    assert err.startswith("waterflood: error: ") and err.count("\n") == 1, err
    for n in needles:
        assert n in err, (n, err)
    return err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--message", "x" * 65], "--message must be 1 to 64 bytes of text (UTF-8), got 65"),
        (["--direction", "down"], "--direction down needs --message TEXT"),
        (["--message", "a\0b", "--direction", "down"], "--message: message must not hold a NUL character"),
        (["--message", ""], "--message must be 1 to 64 bytes of text (UTF-8), got 0"),
        (["--message", "bad \udcff byte"], "--message must be text that can be sent as UTF-8"),
        (["--search"], "--search needs a [throughput] table in"),
        (["--workers", "0"], "--workers must be an integer >= 1, got 0"),
        (["--workers", "two"], "argument --workers: invalid int value: 'two'"),
        (["--controller", "lqr"], "argument --controller: invalid choice: 'lqr'"),
        (["--fmu", "nowhere.fmu"], "--fmu: plant FMU nowhere.fmu not found"),
        (["--fmu", "a.fmu", "--in-process"], "argument --in-process: not allowed with argument --fmu"),
    ],
)
def test_option_errors_are_one_line_and_nothing_is_written(extra, message, tmp_path, capsys, monkeypatch):
    sc = _write(tmp_path)
    out = tmp_path / "out"
    monkeypatch.chdir(tmp_path)
    assert main(["wavecode", sc, "--out", str(out), *extra]) == 2
    _one_error_line(capsys, message)
    assert not out.exists()


def test_a_scenario_without_codes_is_refused(tmp_path, capsys):
    flow = str(shipped_scenarios()["paper_flow_control"])
    assert main(["wavecode", flow, "--in-process", "--out", str(tmp_path / "o")]) == 2
    _one_error_line(capsys, "has no wave code: give a [[wavecode]] table")
    assert not (tmp_path / "o").exists()


def test_an_out_folder_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "results"
    f.write_text("mine")
    assert main(["wavecode", _write(tmp_path), "--in-process", "--out", str(f)]) == 2
    _one_error_line(capsys, f"--out {f} is an existing file, not a folder")
    assert f.read_text() == "mine"


def test_a_bad_scenario_and_a_message_that_cuts_a_square_wave(tmp_path, capsys):
    bad = TINY.replace('Ts_s = 4.0, message = "x"', "Ts_s = 4.0, message = 5")
    assert main(["wavecode", _write(tmp_path, bad), "--in-process"]) == 2
    _one_error_line(capsys, "ground_valve.changes[1].message must be a text string, got 5")
    cut = TINY.replace("[[setpoints]]\ninitial = 1.5", '[[setpoints]]\ninitial = 1.5\nchanges = [{ type = "square", '
                       't_s = 30.0, end_s = 150.0, period_s = 40.0, low = 1.4, high = 1.6 }]')  # fmt: skip
    args = ["wavecode", _write(tmp_path, cut, "cut.toml"), "--in-process", "--message", "longer text"]
    assert main([*args, "--direction", "down"]) == 2
    _one_error_line(capsys, "--message: the square wave of layer 2 from 30 to 150 s runs across the end")


def test_a_message_is_sent_decoded_and_written(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["wavecode", _write(tmp_path), "--in-process", "--out", str(out), "--message", "Hi"]
    assert main(args) == 2  # the message rides the upload by default, and this scenario has none
    _one_error_line(capsys, "has no upload frame meant to be decoded")
    assert not out.exists()
    assert main([*args, "--direction", "down"]) == 0
    text = capsys.readouterr().out
    # per controller: the text, delivered, its frames and bit errors
    assert "message (download, read downhole):" in text
    assert "pid      'Hi': delivered; 1/1 frames, 0 bit error(s)" in text, text
    # one row per controller: the decoded message, frame ok
    rows = [line for line in text.splitlines() if line.startswith(("pid ", "fusion "))]
    assert len(rows) == 2 and all("'Hi'" in r and " yes " in r for r in rows), text
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "fig15_16_layer_codes.png",
        "fig17_equipment_codes.png",
        "results.csv",
        "results.json",
        "results.parquet",
        "wavecode.csv",
    ]
    wc = pd.read_csv(out / "wavecode.csv")
    assert list(wc["controller"]) == ["pid", "fusion"] and wc["frame_ok"].all()
    assert (wc["decoded"] == "'Hi'").all() and (wc["symbol_errors"] == 0).all()
    # the run was extended to fit the longer frame: 7 + 24 + 8 bits of 4 s ("Hi" and a NUL in the command's
    # layout) from 20 s, 8 more than the 7 + 8 + 8 + 8 of "x"
    df, meta = read_results(out)
    assert df["time"].max() == pytest.approx(200 + (39 - 31) * 4 - 1)
    assert meta["message"] == "Hi" and meta["direction"] == "down"
    assert {"beta0", "dh.P", "dh.held"} <= set(df.columns)


SEARCHED = """
name = "searched"
well = "paper_3layer"
te_s = 1.0
duration_s = 800.0
seed = 3

[[setpoints]]
initial = 1.0
[[setpoints]]
initial = 1.5
[[setpoints]]
initial = 3.0
changes = [{ type = "wavecode", t_s = 50.0, Ts_s = 14.0, command = { address = 1, value = 2 }, low = 3.0, high = 3.7, code = "nrz" }]

[wellhead]
noise_std = { Q = 0.03 }

[throughput]
layer = 3
low = 3.0
high = 3.5
code = "nrz"
Ts_s = [16.0]
frames = 1
worst_case = false

[controllers]
run = ["mpc"]
"""


@pytest.mark.slow
def test_the_search_covers_the_scenario_s_frame_and_says_whether_it_is_vouched_for(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["wavecode", _write(tmp_path, SEARCHED, "searched.toml"), "--in-process", "--out", str(out)]
    assert main([*args, "--search", "--workers", "1", "--no-progress", "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "throughput search of [throughput] layer 3, layer 3 at 50 s: 3 trials" in text, text
    assert "vouched" in text and "FER 95 % CI" in text
    summary = pd.read_csv(out / "throughput.csv")
    assert list(summary["config"]) == ["[throughput] layer 3", "layer 3 at 50 s"]
    frame = summary.set_index("config").loc["layer 3 at 50 s"]
    assert frame["frame_Ts_s"] == 14.0 and {"fer_high95_at_Ts_min", "group_time_h", "vouched"} <= set(summary)
    ladder = pd.read_csv(out / "throughput_ladder.csv")
    # the frame's own bit period joins its ladder
    assert sorted(ladder.loc[ladder["config"] == "layer 3 at 50 s", "Ts_s"]) == [14.0, 16.0]
    assert {"fer", "fer_low95", "fer_high95", "ber"} <= set(ladder)
