"""Shared pieces of the native controller tests: the FMUs of paper_flow_control, built once per test run.

``fmus[(kind, variant)]``: variant "2" (FMI 2.0), "3" (FMI 3.0 co-simulation), "3-clocked" (FMI 3.0 Scheduled
Execution); ``fmus[("mpc-limits", "2")]`` is the MPC with a binding rate bound and soft upper flow limits (the QP
path). Under ``make test-native-sanitize`` (WATERFLOOD_NATIVE_SANITIZE=1) the linux64 binaries are built with
-fsanitize=address,undefined and only the FMI 2.0 ones and the FMI 3.0 co-simulation ones are built.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from native_support import SANITIZE

SCENARIO = "paper_flow_control"
KINDS = ("pid", "mpc", "cascade", "fusion")
#: the kinds whose FMI 3.0 variants are built (one without and one with the MPC's QP)
FMI3_KINDS = ("pid", "fusion")


def scenario_spec():
    from cosim.controller_fmus import scenario_fmu_spec
    from cosim.scenario import load_scenario

    return scenario_fmu_spec(load_scenario(SCENARIO), KINDS)


def constrained(config):
    """The scenario's MPC with a rate bound of 0.02 per sample and soft upper flow limits (the QP path)."""
    mpc = dataclasses.replace(config.mpc, du_max=0.02, y_max=(2.1, 2.6, 3.8))
    return dataclasses.replace(config, mpc=mpc)


def _build(folder: Path) -> dict[tuple[str, str], Path]:
    from controllers.native import build_native_controller_fmu

    spec = scenario_spec()
    kw = dict(u_start=spec.u_start, y_start=spec.y_start, r_start=spec.r_start, source=f"scenario {SCENARIO}")
    kw["sanitize"] = SANITIZE
    out = {(k, "2"): build_native_controller_fmu(k, spec.model, spec.config, folder, **kw) for k in KINDS}
    if SANITIZE:  # the FMI 3.0 co-simulation FMUs of the C host's fault tables too
        for k in FMI3_KINDS:
            out[(k, "3")] = build_native_controller_fmu(k, spec.model, spec.config, folder, fmi="3", **kw)
        return out
    out[("mpc-limits", "2")] = build_native_controller_fmu(
        "mpc", spec.model, constrained(spec.config), folder, name="MPCController-limits.fmu", **kw
    )
    for k in FMI3_KINDS:
        for variant, scheduled in (("3", False), ("3-clocked", True)):
            out[(k, variant)] = build_native_controller_fmu(
                k, spec.model, spec.config, folder, fmi="3", scheduled=scheduled, **kw
            )
    return out


@pytest.fixture(scope="session")
def native_controller_fmus(shared_build) -> dict[tuple[str, str], Path]:
    """The native controller FMUs of paper_flow_control (see the module docstring), built once per test run."""
    return shared_build("native-controller-fmus-asan" if SANITIZE else "native-controller-fmus", _build)


#: the cascade and fusion forms besides the paper structure with the static decoupler: name -> (kind, the
#: settings changed from paper_flow_control's), most used first (docs/REPRODUCTION.md's readings, then the
#: earlier structures)
FORMS = {
    "fusion-state_feedback": ("fusion", {"cascade": {"decoupler": "state_feedback"}}),
    "fusion-literal": ("fusion", {"fusion": {"structure": "literal"}}),
    "cascade-planned_output": ("cascade", {"cascade": {"structure": "planned_output"}}),
    "fusion-blend": ("fusion", {"fusion": {"structure": "blend"}}),
}


def form_config(config, form: str):
    """paper_flow_control's controller settings changed to the form ``form`` (see :data:`FORMS`)."""
    for part, changes in FORMS[form][1].items():
        config = dataclasses.replace(config, **{part: dataclasses.replace(getattr(config, part), **changes)})
    return config


def _build_forms(folder: Path) -> dict[tuple[str, str], Path]:
    from controllers.native import build_native_controller_fmu

    spec = scenario_spec()
    kw = dict(u_start=spec.u_start, y_start=spec.y_start, r_start=spec.r_start, source=f"scenario {SCENARIO}")
    kw["sanitize"] = SANITIZE
    out = {}
    for form, (kind, _) in FORMS.items():
        cfg = form_config(spec.config, form)
        out[(form, "2")] = build_native_controller_fmu(kind, spec.model, cfg, folder, name=f"{form}.fmu", **kw)
    # FMI 3.0 co-simulation of the form with the new state (the state-feedback decoupler's model state)
    form = "fusion-state_feedback"
    cfg = form_config(spec.config, form)
    out[(form, "3")] = build_native_controller_fmu(
        "fusion", spec.model, cfg, folder, name=f"{form}-fmi3.fmu", fmi="3", **kw
    )
    return out


@pytest.fixture(scope="session")
def native_form_fmus(shared_build) -> dict[tuple[str, str], Path]:
    """The native FMUs of :data:`FORMS` on paper_flow_control (FMI 2.0; the state-feedback fusion also FMI 3.0),
    built once per test run."""
    return shared_build("native-form-fmus-asan" if SANITIZE else "native-form-fmus", _build_forms)
