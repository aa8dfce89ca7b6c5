"""The ModelStructure, start values and SSP annotations of every FMU and archive we build (issue 18, item 2).

The static checks are in ``tests/fmi_static.py``; here they run on the pythonfmu plant, the four controller
FMUs, the set-point source and both native plant FMUs, and the initial dependencies are checked against the
FMUs themselves: perturb one known before ``exitInitializationMode`` and see which outputs move.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmi_static import fmu_problems, initial_graph, initial_loop, model_description
from native_controller_support import native_controller_fmus  # noqa: F401 - the fixture
from native_support import native_fmus  # noqa: F401 - the fixture

from controllers.config import ControllerConfig
from controllers.fmu_variables import FMI_INF, PARTS, config_from_values, initial_dependencies, setting_values
from fmu_plant.build import DEFAULT_WELL_FILE
from fmu_plant.dynamics import WellDynamics
from fmu_plant.fmi import VariableMarkup, complete_model_description, fmi_double
from fmu_plant.params import FIELD_BOUNDS, WellParams, load_well
from fmu_plant.variables import initial_dependencies as plant_dependencies
from fmu_plant.variables import parameter_values, variable_table

KINDS = ("pid", "mpc", "cascade", "fusion")


# --------------------------------------------------------------------------------------------------------------
# the tables against the models (in process)
# --------------------------------------------------------------------------------------------------------------
def _plant_outputs(p0: WellParams, values: dict[str, float]) -> dict[str, float]:
    """The outputs of the plant at rest built from the FMI values ``values`` (as the slave builds it)."""
    n = p0.n_layers
    specs = variable_table(n)
    d = p0.to_dict()
    for s in specs:
        if s.kind != "parameter" or s.key in ("beta_act0", "micro_step"):
            continue
        if s.index is None:
            d[s.key] = values[s.name]
        else:
            d[s.key] = list(d[s.key])
            d[s.key][s.index] = values[s.name]
    d["beta_init"] = [values[f"beta[{i + 1}]"] for i in range(n)]
    d["beta0_init"] = values["beta0"]
    model = WellDynamics(
        WellParams(**d),
        micro_step_s=values["micro_step"],
        t_start=0.0,
        beta_act0=[values[f"beta_act0[{i + 1}]"] for i in range(n)],
        beta0=values["beta0"],
    )
    return {s.name: model.output_value(s.key, s.index) for s in specs if s.kind == "output"}


def test_plant_initial_dependencies_are_what_the_plant_at_rest_depends_on():
    """Each known moved by 0.1 % (inside its range): the outputs that change are exactly the table's."""
    p0 = load_well(DEFAULT_WELL_FILE)
    specs = variable_table(p0.n_layers)
    base = parameter_values(p0, p0.beta_init, 0.1)
    base.update({f"beta[{i + 1}]": float(b) for i, b in enumerate(p0.beta_init)}, beta0=float(p0.beta0_init))
    base.update({s.name: 0.0 for s in specs if s.name.startswith("d_")})  # the offsets act in doStep only
    declared = plant_dependencies(p0.n_layers)
    o0 = _plant_outputs(p0, base)
    seen: dict[str, set[str]] = {k: set() for k in o0}
    for s in specs:
        if s.kind == "output":
            continue
        values = dict(base)
        x = values[s.name]
        values[s.name] = x * 0.999 if x != 0 else 1e-3
        bound = s.bound if s.bound is not None else FIELD_BOUNDS.get(s.key)
        if bound is not None and bound.violation(s.name, values[s.name]):
            values[s.name] = x * 1.001
        assert bound is None or not bound.violation(s.name, values[s.name]), s.name
        for k, v in _plant_outputs(p0, values).items():
            if v != o0[k]:
                seen[k].add(s.name)
    assert {k: set(v) for k, v in declared.items()} == seen
    assert not any(f"beta[{i + 1}]" in d for d in declared.values() for i in range(p0.n_layers))


@pytest.mark.parametrize("kind", KINDS)
def test_controller_initial_dependencies_name_only_parameters(kind):
    deps = initial_dependencies(kind, 2)
    assert deps["u[2]"][0] == "u_start[2]" and all(d.endswith("[2]") for d in deps["u[2]"])
    assert deps["te"] == () and deps["samples"] == ()
    assert not any(d.startswith(("y[", "r[")) for ds in deps.values() for d in ds)


# --------------------------------------------------------------------------------------------------------------
# infinity as a finite value
# --------------------------------------------------------------------------------------------------------------
def test_infinite_settings_travel_as_finite_values_and_mean_the_same():
    from controllers.mpc import MPCSettings
    from controllers.pid import PIDSettings

    cfg = ControllerConfig(
        pid=PIDSettings(ti_s=(math.inf, 20.0, 30.0)),
        mpc=MPCSettings(du_max=math.inf, y_max=(5.0, 6.0, 7.0), total_flow_max=None),
    )
    for kind in KINDS:
        values = setting_values(kind, cfg, 3)
        assert all(math.isfinite(v) for v in values.values()), kind
        back = config_from_values(kind, values, 3)
        if "pid" in PARTS[kind]:
            assert back.pid.ti_s == (math.inf, 20.0, 30.0), kind
        if "mpc" in PARTS[kind]:
            assert back.mpc.du_max == (math.inf,) * 3 and back.mpc.y_max == (5.0, 6.0, 7.0), kind
            assert back.mpc.y_min is None and back.mpc.total_flow_max is None and back.mpc.total_flow_min is None
    values = setting_values("mpc", cfg, 3)
    assert values["mpc.du_max[1]"] == FMI_INF and values["mpc.total_flow_max"] == FMI_INF
    assert values["mpc.y_min[2]"] == -FMI_INF  # y_min None: off in every loop
    # INF set by a master keeps its meaning, and so does anything beyond the finite stand-in
    for v in (math.inf, 2 * FMI_INF):
        again = config_from_values("mpc", {**values, "mpc.du_max[1]": v, "mpc.y_max[2]": v}, 3)
        assert again.mpc.du_max == (math.inf,) * 3 and again.mpc.y_max == (5.0, 1e30, 7.0)  # 1e30: never binds


def test_fmi_files_refuse_what_is_not_finite():
    for x in (math.inf, -math.inf, math.nan):
        with pytest.raises(ValueError, match="must be finite"):
            fmi_double(x)
    assert fmi_double(0.1) == "0.1" and float(fmi_double(1 / 3)) == 1 / 3
    md = (
        b'<fmiModelDescription fmiVersion="2.0" modelName="m" guid="g"><CoSimulation modelIdentifier="m"/>'
        b'<ModelVariables><ScalarVariable name="x" valueReference="0" causality="parameter" variability="fixed" '
        b'initial="exact"><Real start="1.0"/></ScalarVariable><ScalarVariable name="y" valueReference="1" '
        b'causality="output"><Real/></ScalarVariable></ModelVariables><ModelStructure/></fmiModelDescription>'
    )
    kw = {"units": {}, "stop_time": 1.0, "step_size": 1.0}
    ok = {"x": VariableMarkup(start=2.0), "y": VariableMarkup()}
    out = complete_model_description(md, variables=ok, dependencies={"y": ("x",)}, **kw)
    assert b'<Unknown index="2" dependencies="1"/>' in out
    with pytest.raises(RuntimeError, match="no initial dependencies"):
        complete_model_description(md, variables=ok, dependencies={}, **kw)
    with pytest.raises(RuntimeError, match="not inputs or parameters"):
        complete_model_description(md, variables=ok, dependencies={"y": ("y",)}, **kw)
    with pytest.raises(RuntimeError, match="must be finite"):
        complete_model_description(md, variables={**ok, "x": VariableMarkup(start=math.inf)},
                                   dependencies={"y": ()}, **kw)  # fmt: skip


def test_loop_check_finds_the_loop_of_fmus_without_dependencies():
    """Without ``dependencies`` (every input feeds every initial output) plant and controller form a loop."""
    links = [("plant", "q[1]", "ctrl", "y[1]"), ("ctrl", "u[1]", "plant", "beta[1]")]
    every = {"plant": {"q[1]": {"beta[1]"}}, "ctrl": {"u[1]": {"y[1]"}}}
    assert initial_loop(every, links) == ["ctrl.u[1]", "plant.beta[1]", "plant.q[1]", "ctrl.y[1]", "ctrl.u[1]"]
    exact = {"plant": {"q[1]": {"beta0"}}, "ctrl": {"u[1]": {"u_start[1]"}}}
    assert initial_loop(exact, links) == []


# --------------------------------------------------------------------------------------------------------------
# every FMU we build
# --------------------------------------------------------------------------------------------------------------
@pytest.mark.fmu
def test_every_fmu_we_build_is_statically_clean(
    built_fmu,
    controller_fmus_of,
    native_fmus,  # noqa: F811
    native_controller_fmus,  # noqa: F811
    tmp_path,
):
    from cosim.engines.source_fmu import build_setpoint_fmu
    from cosim.scenario import load_scenario

    fmus = [built_fmu, *controller_fmus_of("paper_flow_control").values(), *native_fmus.values()]
    fmus.append(build_setpoint_fmu(load_scenario("paper_flow_control"), tmp_path))
    assert len(fmus) == 8
    fmus += list(native_controller_fmus.values())  # FMI 2.0, FMI 3.0 and the clocked FMI 3.0 controllers
    problems = [p for f in fmus for p in fmu_problems(f)]
    assert problems == []
    # the native controllers declare the pythonfmu controllers' dependencies, by name
    for (kind, version), fmu in native_controller_fmus.items():
        if version == "2" and kind in ("pid", "mpc", "cascade", "fusion"):
            python_fmu = controller_fmus_of("paper_flow_control")[kind]
            assert initial_graph(model_description(fmu))[0] == initial_graph(model_description(python_fmu))[0]
    # the plant's three builds declare the same dependencies, by name
    python_deps = initial_graph(model_description(built_fmu))[0]
    assert initial_graph(model_description(native_fmus["2"]))[0] == python_deps
    fmi3 = initial_graph(model_description(native_fmus["3"]))[0]
    assert fmi3["q"] == {"beta0", "beta_act0", *(n.split("[")[0] for n in python_deps["q[1]"])} - {"beta_act0[1]"}


@pytest.mark.fmu
@pytest.mark.parametrize("kind", ["mpc", "fusion"])
def test_controller_fmu_initial_outputs_move_with_their_dependencies_only(kind, controller_fmus_of, fmu_run):
    fmu = controller_fmus_of("paper_flow_control")[kind]
    deps = initial_graph(model_description(fmu))[0]
    outputs = sorted(deps)
    base = fmu_run(fmu, name="base")
    u0 = np.array(base.get(*outputs))
    for known, value in (("y[1]", 3.0), ("r[2]", 4.0), ("u_start[1]", 0.2), ("u_start[3]", 0.9)):
        run = fmu_run(fmu, name=known, parameters={known: value})
        moved = {o for o, a, b in zip(outputs, u0, run.get(*outputs), strict=True) if a != b}
        assert moved == {o for o in outputs if known in deps[o]}, known


@pytest.mark.fmu
def test_plant_fmu_initial_outputs_do_not_move_with_the_commands_or_offsets(built_fmu, fmu_run):
    deps = initial_graph(model_description(built_fmu))[0]
    outputs = sorted(deps)
    base = np.array(fmu_run(name="base").get(*outputs))
    knowns = (("beta[1]", 0.1), ("beta[3]", 0.95), ("beta0", 0.7), ("d_pump_H0", -50.0), ("d_b[2]", 0.1))
    for known, value in knowns:  # the offset inputs, like the commands, act from the first doStep on
        after = fmu_run(name=known, parameters={known: value}).get(*outputs)
        moved = {o for o, a, b in zip(outputs, base, after, strict=True) if a != b}
        assert moved == {o for o in outputs if known in deps[o]}, known
