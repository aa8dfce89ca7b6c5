"""Every native controller against the in-process one on every shipped scenario, in our master.

Each scenario runs long enough to cover what it adds (the set-point steps and the disturbances of
paper_claims_variant, the sampling anomalies of paper_poor_sampling with their outage at
600 s, the plant-model mismatch, the ground-valve download of the wave-code scenarios and their first set-point
steps after it), once with the in-process controller and once with the native FMU (``--controller-fmu``). The
native FMUs are the build's for the scenario; where a scenario's design is paper_flow_control's (the same design
model and settings: the initial openings, flows and set-points are the FMU's free start values, which the master
sets), the session's paper_flow_control FMUs are used.

Checked: the PID's openings bit for bit; the MPC's, the cascade's and the fusion's to 1e-6 everywhere (the QP's
tolerance) and to 1e-9 in the samples where no limit is active and the in-process MPC applies its closed form.
paper_flow_control, whole, is tests/test_native_controllers.py's (the same checks).
"""

from __future__ import annotations

import numpy as np
import pytest
from native_controller_support import KINDS, native_controller_fmus  # noqa: F401 - the fixture

pytestmark = [pytest.mark.fmu, pytest.mark.slow, pytest.mark.extended]

#: scenario -> the duration run, s (what it adds lies before it); paper_flow_control runs whole in
#: tests/test_native_controllers.py (test_master_run_equals_in_process)
DURATIONS = {
    "paper_claims_variant": 600.0,
    "paper_model_mismatch": 650.0,
    "paper_poor_sampling": 650.0,
    "paper_wavecode": 460.0,
    "paper_wavecode_mismatch": 500.0,
}
N = 3


def _design_key(spec, kind: str) -> str:
    """The GUID of the native FMU's design with the free start values left at their defaults."""
    from controllers.model import matrix_model
    from controllers.native.build import native_start_values
    from controllers.native.generate import generate

    mm = matrix_model(spec.model)
    start = native_start_values(kind, mm, spec.config, None, None, None, spec.sample_tolerance)
    return generate(kind, mm, start, False).guid


@pytest.fixture(scope="module")
def scenario_fmus(shared_build, native_controller_fmus):  # noqa: F811 - the fixture
    """(scenario, kind) -> the native FMU of the scenario's design (paper_flow_control's where it is the same)."""
    from controllers.native import build_native_controller_fmu
    from cosim.controller_fmus import scenario_fmu_spec
    from cosim.scenario import load_scenario, shipped_scenarios

    assert set(DURATIONS) | {"paper_flow_control"} == set(shipped_scenarios())
    flow = scenario_fmu_spec(load_scenario("paper_flow_control"), KINDS)
    flow_keys = {_design_key(flow, k): native_controller_fmus[(k, "2")] for k in KINDS}
    out, to_build = {}, []
    for name in sorted(DURATIONS):
        spec = scenario_fmu_spec(load_scenario(name), KINDS)
        for kind in KINDS:
            hit = flow_keys.get(_design_key(spec, kind))
            if hit is not None:
                out[(name, kind)] = hit
            else:
                to_build.append((name, kind))

    def build(folder):
        built = {}
        for name, kind in to_build:
            spec = scenario_fmu_spec(load_scenario(name), KINDS)
            built[(name, kind)] = build_native_controller_fmu(
                kind, spec.model, spec.config, folder / name, u_start=spec.u_start, y_start=spec.y_start,
                r_start=spec.r_start, sample_tolerance=spec.sample_tolerance, source=spec.source,
            )  # fmt: skip
        return built

    out.update(shared_build("native-controller-fmus-scenarios", build))
    assert len(out) == len(DURATIONS) * len(KINDS)
    return out


def _run(name: str, kind: str, fmu=None):
    from cosim.controller_fmus import scenario_fmu_spec
    from cosim.master import make_plant, run_controller
    from cosim.scenario import load_scenario

    sc = load_scenario(name)
    sc = sc.replace(duration_s=DURATIONS[name])
    spec = scenario_fmu_spec(sc, [kind])
    plant = make_plant(sc, None)
    try:
        return run_controller(sc, kind, plant, spec.model, spec.weights, controller_fmu=fmu).table
    finally:
        plant.close()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", sorted(DURATIONS))
def test_native_equals_in_process_on_every_shipped_scenario(scenario_fmus, name, kind):
    ref, nat = _run(name, kind), _run(name, kind, scenario_fmus[(name, kind)])
    cols = [f"u[{i + 1}]" for i in range(N)]
    assert len(ref) == len(nat) == round(DURATIONS[name])
    diff = np.abs(ref[cols].to_numpy() - nat[cols].to_numpy())
    if kind == "pid":
        assert diff.max() == 0.0, (name, diff.max())
        return
    qp = "ctrl.qp_" if kind == "mpc" else "ctrl.mpc.qp_"
    assert diff.max() <= 1e-6, (name, kind, diff.max())
    inactive = ref[qp + "active"].to_numpy() == 0
    closed_form = ref[qp + "iter"].to_numpy() == 0
    both = inactive & closed_form
    assert both.sum() > 0.5 * len(ref), (name, kind, int(both.sum()))
    assert diff[both].max() <= 1e-9, (name, kind, diff[both].max())
    assert (nat[qp + "fallback"] == 0).all()
