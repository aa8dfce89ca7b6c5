"""Bad input at the boundaries, second round (issue 20): each is refused by name, nothing crashes.

The well file's layer cap and size limit, a scenario name that is not a plain file name, the calibration's
worker variable, a scenario file without end (``/dev/zero``), booleans and quoted numbers inside per-loop
lists, the ground valve below its physical minimum, the cross-parameter checks of a well.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from cosim.calibration import default_workers
from cosim.cli import main
from cosim.exceptions import CosimError, ScenarioError
from cosim.scenario import load_scenario
from cosim.scenario._files import MAX_TOML_BYTES
from fmu_plant.exceptions import WellParameterError
from fmu_plant.params import BETA0_MIN, DEFAULT_WELL_FILE, MAX_LAYERS, load_well

SCENARIO = Path(load_scenario.__code__.co_filename).parent.parent / "scenarios" / "paper_flow_control.toml"


def _well_with_layers(tmp_path: Path, n: int) -> Path:
    text = Path(DEFAULT_WELL_FILE).read_text(encoding="utf-8")
    head, _, rest = text.partition("[[layer]]")
    layer = "[[layer]]" + rest.split("[[layer]]")[0]
    path = tmp_path / f"well_{n}.toml"
    path.write_text(head + layer * n, encoding="utf-8")
    return path


def test_well_file_with_65_layers_is_refused_by_the_cap(tmp_path):
    assert load_well(_well_with_layers(tmp_path, MAX_LAYERS)).n_layers == MAX_LAYERS
    with pytest.raises(WellParameterError, match=r"\[\[layer\]\]: a well has at most 64 layers, got 65"):
        load_well(_well_with_layers(tmp_path, MAX_LAYERS + 1))


def test_well_file_with_100000_layers_is_refused_before_it_is_parsed(tmp_path):
    path = _well_with_layers(tmp_path, 1)
    with path.open("a", encoding="utf-8") as f:  # 100,000 layers: far more bytes than the limit
        f.write(("[[layer]]\n" + "x = 1\n" * 10) * 100_000)
    with pytest.raises(WellParameterError, match="a well file may hold at most 1048576 bytes"):
        load_well(path)


def test_well_keywords_with_65_layers_are_refused():
    d = load_well().to_dict()
    for key, value in list(d.items()):
        if isinstance(value, list | tuple) and len(value) == 3:
            d[key] = list(value) * 22  # 66 layers
    from fmu_plant.params import WellParams

    with pytest.raises(WellParameterError, match="at most 64 layers"):
        WellParams(**d)


@pytest.mark.parametrize("value", [1e-200, 1e-7])
def test_ground_valve_opening_below_the_minimum_is_refused_in_a_well(value):
    from fmu_plant.params import WellParams

    d = load_well().to_dict()
    d["beta0_init"] = value
    with pytest.raises(WellParameterError, match=rf"must be 0 \(closed\) or >= {BETA0_MIN:g}"):
        WellParams(**d)
    d["beta0_init"] = 0.0  # closed: exact
    assert WellParams(**d).beta0_init == 0.0


def _scenario(tmp_path: Path, edit) -> Path:
    text = edit(SCENARIO.read_text(encoding="utf-8"))
    path = tmp_path / "s.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("name", ["../../../x", "a/b", ".hidden", "x\\y", "a\x01b"])
def test_scenario_name_must_be_a_plain_file_name(tmp_path, name, capsys):
    path = _scenario(tmp_path, lambda t: t.replace('name = "paper_flow_control"', f"name = {_toml_str(name)}"))
    escape = tmp_path.parent.parent.parent / "x"  # where "../../../x" would lead from the results folder
    existed = escape.exists()  # another program's folder of that name is not ours to judge
    with pytest.raises(ScenarioError, match=r"name.*must be a plain file name"):
        load_scenario(path)
    for cmd in (
        ["run", str(path), "--duration", "5", "--in-process"],
        ["export", str(path), "--controller", "pid", "--out", str(tmp_path / "x")],
    ):
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert "must be a plain file name" in err and "internal error" not in err
    assert escape.exists() == existed


def _toml_str(s: str) -> str:
    return '"' + "".join(c if c.isprintable() and c not in '"\\' else f"\\u{ord(c):04x}" for c in s) + '"'


@pytest.mark.parametrize("value", ["abc", "0", "-3", "1.5"])
def test_calibration_workers_variable_is_refused_by_name(monkeypatch, value):
    monkeypatch.setenv("WATERFLOOD_CALIBRATION_WORKERS", value)
    with pytest.raises(CosimError, match=f"WATERFLOOD_CALIBRATION_WORKERS must be an integer >= 1, got {value!r}"):
        default_workers()


@pytest.mark.slow
def test_calibration_workers_variable_is_a_usage_error_of_the_cli(monkeypatch, capsys):
    monkeypatch.setenv("WATERFLOOD_CALIBRATION_WORKERS", "abc")
    assert main(["calibrate", "paper_flow_control", "--maxfev", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "WATERFLOOD_CALIBRATION_WORKERS must be an integer >= 1" in err and "internal error" not in err


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_dev_zero_as_the_scenario_is_refused_by_its_size(capsys):
    with pytest.raises(ScenarioError, match=f"at most {MAX_TOML_BYTES} bytes"):
        load_scenario("/dev/zero")
    assert main(["run", "/dev/zero", "--in-process"]) == 2
    assert "MAX_TOML_BYTES" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("old", "new", "where"),
    [
        ("kp_pct = [2.75, 3.00, 7.67]", 'kp_pct = ["2.75", 3.00, 7.67]', r"controllers\.pid\.kp_pct\[1\]"),
        ("kp_pct = [2.75, 3.00, 7.67]", "kp_pct = [2.75, true, 7.67]", r"controllers\.pid\.kp_pct\[2\]"),
        ("q_weight = [0.2, 0.15, 0.5]", 'q_weight = [0.2, 0.15, "0.5"]', r"controllers\.mpc\.q_weight\[3\]"),
    ],
)
def test_quoted_numbers_and_booleans_in_per_loop_lists_are_refused(tmp_path, old, new, where):
    path = _scenario(tmp_path, lambda t: t.replace(old, new))
    with pytest.raises(ScenarioError, match=where + r": must be a number, got"):
        load_scenario(path)


def test_fusion_weights_list_with_a_boolean_is_refused(tmp_path):
    path = _scenario(tmp_path, lambda t: re.sub(r'weights = "optimal"', "weights = [0.5, true, 0.25]", t))
    with pytest.raises(ScenarioError, match=re.escape("controllers.fusion.weights[2]: must be a number")):
        load_scenario(path)


def test_a_setpoint_beyond_what_the_layer_can_take_is_warned_with_the_range(tmp_path):
    from cosim.scenario._checks import ScenarioWarning

    path = _scenario(tmp_path, lambda t: t.replace("initial = 2.0\n", "initial = 300.0\n", 1))
    with pytest.warns(ScenarioWarning, match=r"setpoints\[1\]: 300 m\^3/h is more than layer 1 can take .* 0 to 6\.75"):
        load_scenario(path)


def test_an_io_delay_longer_than_the_run_is_refused(tmp_path):
    path = _scenario(tmp_path, lambda t: t.replace("seed = 1\n", "seed = 1\nio_delay_samples = 1000000\n", 1))
    with pytest.raises(ScenarioError, match=r"io_delay_samples.*less than the run's 1200 samples.*got 1000000"):
        load_scenario(path)
