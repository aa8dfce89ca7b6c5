"""Our master closes the loop with a controller FMU (``--controller-fmu``): the same flows as the in-process
controller on every shipped scenario, the FMU's internals in the same ``ctrl.*`` columns, its loops and te
checked before any work."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest

from cosim.cli import main
from cosim.controller_fmus import build_scenario_fmus
from cosim.exceptions import MasterError
from cosim.master import run_scenario
from cosim.plant import FmuController, controller_output_columns
from cosim.results import describe_column
from cosim.scenario import load_scenario

pytestmark = pytest.mark.fmu

#: the shipped scenarios, shortened: the flow-control run keeps both set-point steps and both disturbances, the
#: mismatch run its first wave codes, the poor-sampling run its jitter, drops, bursts, noise and quantisation
SHORT = {"paper_flow_control": 600.0, "paper_model_mismatch": 500.0, "paper_poor_sampling": 150.0}
KINDS = ("pid", "mpc", "cascade", "fusion")
Q = ["q[1]", "q[2]", "q[3]"]


@pytest.fixture(scope="module")
def scenario_fmus(tmp_path_factory, controller_fmus_of):
    out = {}
    for name, duration in SHORT.items():
        out[name] = (load_scenario(name).replace(duration_s=duration), controller_fmus_of(name))
    sc = load_scenario("paper_flow_control").replace(te_s=2.0, duration_s=600.0)
    out["te2"] = build_scenario_fmus(sc, tmp_path_factory.mktemp("te2"), ["pid"])["pid"]
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SHORT))
def test_fmu_controller_gives_the_in_process_flows_on_every_shipped_scenario(scenario_fmus, name):
    sc, fmus = scenario_fmus[name]
    for kind in KINDS:
        ref = run_scenario(sc, [kind], fmu=None)[0]
        got = run_scenario(sc, None, fmu=None, controller_fmu=fmus[kind])[0]
        assert got.controller == kind
        worst = float(np.max(np.abs(got.table[Q].to_numpy() - ref.table[Q].to_numpy())))
        assert worst <= 1e-9, f"{name} {kind}: flows differ by {worst:.3g} m3/h"
        # every column both record is the same, the FMU's internals included (wall-clock ones aside)
        common = [c for c in ref.table.columns if c in got.table.columns and not describe_column(c).wall_clock]
        assert {c for c in got.table.columns if c.startswith("ctrl.")} - set(ref.table.columns) == {"ctrl.samples"}
        diff = {c: float(np.nanmax(np.abs(got.table[c] - ref.table[c]))) for c in common}
        assert max(diff.values()) <= 1e-9, sorted(diff.items(), key=lambda x: -x[1])[:3]
        assert np.array_equal(got.table["ctrl.samples"], np.arange(1, sc.n_steps + 1))
        if kind == "fusion":
            assert np.allclose(got.weights, ref.weights, rtol=0, atol=1e-15)


def test_internal_outputs_take_the_in_process_names():
    names = ["u[1]", "samples", "pid.p[1]", "pid.i[1]"]
    assert controller_output_columns("pid", 1, names) == [("samples", "samples"), ("pid.p[1]", "p[1]"),
                                                         ("pid.i[1]", "i[1]")]  # fmt: skip
    nested = ["u[1]", "u_m[1]", "mpc.u_m[1]", "pid.p[1]", "mpc.qp_status"]
    assert controller_output_columns("fusion", 1, nested) == [
        ("u_m[1]", "u_m[1]"),  # an output of its own name: kept (the other is mpc.u_m[1])
        ("mpc.u_m[1]", "mpc.u_m[1]"),
        ("pid.p[1]", "pid.p[1]"),
        ("mpc.qp_status", "mpc.qp_status"),
    ]


def test_loops_and_sampling_period_are_checked(scenario_fmus):
    _, fmus = scenario_fmus["paper_flow_control"]
    ctrl = FmuController(fmus["mpc"])
    try:
        assert (ctrl.kind, ctrl.n_loops, ctrl.te_s) == ("mpc", 3, 1.0)
        with pytest.raises(MasterError, match="has 3 loops but the scenario's well has 4 layers"):
            ctrl.check_against(4, 1.0)
        with pytest.raises(MasterError, match=r"samples every te = 1 s but the scenario's te_s is 2 s"):
            ctrl.check_against(3, 2.0)
        assert ctrl.meta["parameters"]["mpc.prediction_horizon"] == 25
    finally:
        ctrl.close()


def test_cli_run_with_a_controller_fmu(scenario_fmus, tmp_path, capsys):
    _, fmus = scenario_fmus["paper_flow_control"]
    out = tmp_path / "r"
    code = main(["run", "paper_flow_control", "--controller-fmu", str(fmus["fusion"]), "--duration", "30",
                 "--in-process", "--no-plots", "--no-progress", "--out", str(out)])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    df = pd.read_csv(out / "results.csv")
    meta = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert list(df["controller"].unique()) == ["fusion"] and len(df) == 30
    assert [c for c in df.columns if describe_column(c) is None] == []
    fmu_meta = meta["controller_fmu"]["fusion"]
    assert fmu_meta["model_identifier"] == "FusionController" and meta["io_delay_samples"] == 0
    assert len(meta["fusion_weights"]) == 3
    assert meta["fusion_weights"] == [fmu_meta["parameters"][f"fusion.weights[{i}]"] for i in (1, 2, 3)]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--controller-fmu", "missing.fmu"], r"--controller-fmu missing.fmu: no such file"),
        (["--controller", "pid", "--controller-fmu", "{mpc}"], r"--controller pid and --controller-fmu MPCController"),
        (["--controller-fmu", "{fusion}", "--weights", "0.1,0.2,0.3"], r"--weights and --controller-fmu"),
        (["--controller-fmu", "{te2}"], r"samples every te = 2 s but the scenario's te_s is 1 s"),
        (["--controller-fmu", "{plant}"], r"is not a controller FMU of this project: model identifier"),
        (["--io-delay-samples", "-1"], r"--io-delay-samples must be an integer >= 0, got -1"),
    ],
)
def test_cli_errors_before_any_work(scenario_fmus, built_fmu, tmp_path, capsys, args, message):
    _, fmus = scenario_fmus["paper_flow_control"]
    paths = {**{k: str(v) for k, v in fmus.items()}, "te2": str(scenario_fmus["te2"]), "plant": str(built_fmu)}
    argv = ["run", "paper_flow_control", "--in-process", "--out", str(tmp_path / "r")] + [
        a.format(**paths) for a in args
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("waterflood: error: ") and len(err.splitlines()) == 1
    assert re.search(message, err), err
    assert not (tmp_path / "r").exists()
