"""``waterflood export --native``: the closed loop of Python-free FMUs (native plant, native controller, native
set-point source) in libcosim, Ecos and fmpy's SSP master, against our master at ``io_delay_samples = 1``.

On paper_flow_control (the pump and layer-pressure disturbances as the masters' parameter events) with the fusion
(the session's native fusion FMU of that scenario, tests/native_controller_support.py, given to the export), and on
paper_wavecode (a ground-valve download carried by the source's ``beta0``) with the PID built by the export (the
controllers' own equivalence is tests/test_native_controller_scenarios.py): every recorded
column equals our master's (in-process plant and controller) to 1e-6 relative to max(1, |x|), the issue's bound
(measured: 2.2e-14 at most).
"""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from native_controller_support import native_controller_fmus  # noqa: F401 - the fixture

from cosim.cli import main
from cosim.engines import export_system, run_exported
from cosim.master import run_scenario
from cosim.results import describe_column
from cosim.scenario import load_scenario

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

CASES = (("paper_flow_control", "fusion"), ("paper_wavecode", "pid"))


@pytest.fixture(scope="module")
def systems(tmp_path_factory, native_controller_fmus):  # noqa: F811 - the fixture
    out = {}
    for name, kind in CASES:
        sc = load_scenario(name)
        given = native_controller_fmus[(kind, "2")] if name == "paper_flow_control" else None
        system = export_system(sc, kind, tmp_path_factory.mktemp(f"{name}-{kind}"), given, native=True)
        ref = run_scenario(sc, [kind], fmu=None, io_delay_samples=1)[0].table
        out[(name, kind)] = (sc, system, ref)
    return out


def _worst(res, ref) -> tuple[float, str]:
    common = [c for c in ref.columns if c in res.columns and not describe_column(c).wall_clock]
    diff = {c: float(np.nanmax(np.abs(res[c] - ref[c]) / np.maximum(1.0, np.abs(ref[c].to_numpy())))) for c in common}
    col = max(diff, key=lambda c: diff[c])
    return diff[col], col


@pytest.mark.parametrize("engine", ["libcosim", "ecos"])
@pytest.mark.parametrize(("name", "kind"), CASES)
def test_native_system_equals_our_master_at_io_delay_1(systems, engine, name, kind):
    sc, system, ref = systems[(name, kind)]
    res = run_exported(sc, engine, system)
    assert res.controller == kind and res.io_delay_samples == 1 and len(res.table) == sc.n_steps
    t = res.table
    assert {"q[1]", "u[1]", "H", "r[1]"} <= set(t.columns)
    worst, col = _worst(t, ref)
    assert worst <= 1e-6, f"{engine} {name} {kind}: {col} differs from our master by {worst:.3g}"
    if sc.ground_valve_changes:
        assert sorted(set(t["beta0"])) == sorted(set(ref["beta0"])) and len(set(t["beta0"])) > 1
    else:
        assert t["par.pump_H0"].iloc[450] == 700.0 and t["par.pump_H0"].iloc[451] < 700.0


def test_native_system_in_fmpys_ssp_master(systems):
    """fmpy's SSP master starts every connector at 0 (see tests/test_engines.py); from 800 s on it agrees."""
    sc, system, ref = systems[("paper_flow_control", "fusion")]
    t = run_exported(sc, "ssp", system).table
    q = ["q[1]", "q[2]", "q[3]"]
    late = float(np.max(np.abs(t[q].to_numpy()[800:] - ref[q].to_numpy()[800:])))
    assert late <= 1e-6


def test_the_exported_fmus_hold_no_python(systems):
    from fmpy import read_model_description

    _, system, _ = systems[("paper_flow_control", "fusion")]
    manifest = json.loads((system.folder / "waterflood_system.json").read_text(encoding="utf-8"))
    assert manifest["native"] is True
    for comp in system.spec.components:
        path = system.folder / comp.fmu
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
        assert not [n for n in names if n.endswith((".py", ".pyc"))], comp.fmu
        assert any(n.startswith("binaries/linux64/") and n.endswith(".so") for n in names), comp.fmu
        assert any(n.startswith("sources/") and n.endswith(".c") for n in names), comp.fmu
        assert "native" in read_model_description(str(path)).generationTool, comp.fmu


def test_cli_export_native_and_its_errors(tmp_path, capsys, native_controller_fmus):  # noqa: F811 - the fixture
    out = tmp_path / "exp"
    pid = str(native_controller_fmus[("pid", "2")])
    args = ["export", "paper_flow_control", "--controller", "pid", "--native", "--out", str(out)]
    assert main([*args, "--controller-fmu", pid]) == 0
    text = capsys.readouterr().out
    assert "native C FMUs, no Python" in text and "PIDController.fmu" in text
    assert json.loads((out / "waterflood_system.json").read_text(encoding="utf-8"))["native"] is True
    run_out = tmp_path / "run"
    args = ["run", "paper_flow_control", "--controller", "pid", "--native", "--out", str(run_out), "--no-plots"]
    assert main(args) == 2
    assert "--native chooses the FMUs of the system --engine runs" in capsys.readouterr().err
    assert not run_out.exists()


def test_a_form_without_a_design_is_refused_before_any_build(tmp_path):
    """Every structure and decoupler has a native runtime; a combination the design refuses (the blend fusion
    with the state-feedback decoupler) is refused by name before anything is compiled."""
    from cosim.exceptions import CosimError
    from cosim.scenario import shipped_scenarios

    text = shipped_scenarios()["paper_flow_control"].read_text(encoding="utf-8")
    text = text.replace('weights = "optimal"', 'weights = [0.5, 0.5, 0.5]\nstructure = "blend"')
    text = text.replace(
        "[controllers.fusion]", '[controllers.cascade]\ndecoupler = "state_feedback"\n\n[controllers.fusion]'
    )
    path = tmp_path / "blend.toml"
    path.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    with pytest.raises(CosimError, match="decoupler 'state_feedback' needs a paper structure"):
        export_system(load_scenario(path), "fusion", out, native=True)
    assert not out.exists() or not [p for p in out.iterdir() if not p.name.startswith(".")]


def test_sampling_anomalies_are_refused_with_native(tmp_path):
    from cosim.exceptions import CosimError

    with pytest.raises(CosimError, match="whose channel FMU has no native build yet"):
        export_system(load_scenario("paper_poor_sampling"), "pid", tmp_path / "out", native=True)
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*.fmu"))
