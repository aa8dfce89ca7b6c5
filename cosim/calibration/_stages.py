"""The stages of a calibration on its plan: stage 1 (the actuator), stage 2 (the disturbance), then the
figures at the fit (residuals, sum L_u, Jacobian and sensitivity, profile and slice). See
:mod:`cosim.calibration`.
"""

from __future__ import annotations

import time

import numpy as np

from controllers.paper import PAPER_TABLE3

from ..exceptions import CosimError
from ..scenario import Scenario
from ._analysis import _condition, _crossings, _jacobian, _jacobian_points, _point, _profile, _scale
from ._evaluator import _Evaluator
from ._parameters import PARAM_NAMES, TARGET_KEYS, _actuator_fields, actuator_properties
from ._plan import CalibrationPlan
from ._result import CalibrationResult
from ._row import _FLOOR, residuals
from ._search import _fit_stage

__all__: list[str] = []


def _fit(ev: _Evaluator, scenario: Scenario, plan: CalibrationPlan, t_start: float) -> CalibrationResult:
    """The calibration ``plan`` of ``scenario`` on the evaluator ``ev`` (``t_start``: the wall-clock start of
    the calibration, :func:`time.perf_counter`)."""

    # stage 1: the actuator, from the runs up to the disturbance
    stage1 = plan.actuator
    act = {**stage1.held, **_fit_stage(ev, stage1, stage1.held)}

    # stage 2: the disturbance, actuator fixed, from the runs up to the end of the disturbance window
    stage2 = plan.disturbance
    dist = {**stage2.held, **_fit_stage(ev, stage2, {**act, **stage2.held})}
    theta = {k: {**act, **dist}[k] for k in PARAM_NAMES}
    row = ev.row(theta, "all")
    if row is None:
        raise CosimError(f"the PID run at the fit {theta} failed; see the log")
    res = residuals(row)
    # the runs that depend on the fit alone, started now (with workers): sum L_u, the Jacobian, the slice
    sum_lu = ev.sum_lu(theta)
    if plan.jacobian:
        ev.prefetch(({**theta, k: v}, "all") for k, up, down in _jacobian_points(theta) for v in (up, down))
    ev.prefetch(({**act, "lag_s": lag}, "actuator") for lag in sorted(plan.profile_lags))

    J: np.ndarray | None = None
    steps: dict[str, float] = {}
    sv: tuple[float, ...] = ()
    cond: dict[str, float] = {}
    sens: dict[str, dict[str, float]] = {}
    if plan.jacobian:
        J, steps = _jacobian(ev, theta)
        Js = J * _scale(theta)[None, :]
        sv = tuple(float(s) for s in np.linalg.svd(Js, compute_uv=False))
        cols = [j for j, k in enumerate(PARAM_NAMES) if k not in plan.held]
        cond = {
            "all": _condition(Js),
            "actuator": _condition(Js[:3, :3]),
            "disturbance": _condition(Js[3:, 3:]),
            "fitted": _condition(Js[:, cols]),
        }
        # change of the fitted parameters for a +10 % change of target i: least squares J dtheta = d(residual)
        pinv = np.linalg.pinv(J[:, cols])
        for i, key in enumerate(TARGET_KEYS):
            target = PAPER_TABLE3["pid"][key]
            d_res = 0.1 * abs(target) / max(abs(target), _FLOOR[key])
            sens[key] = {PARAM_NAMES[j]: float(pinv[c, i] * d_res) for c, j in enumerate(cols)}

    lags = plan.profile_lags
    prof = _profile(ev, theta, plan) if lags and "lag_s" not in plan.held else ()
    cut = tuple(_point(ev, {**act, "lag_s": lag}) for lag in sorted(lags))

    # sum L_u: not a target; ours over the whole scenario (first move counted) next to the paper's number
    achieved = {**row, "sum_Lu": sum_lu()}
    m, mu = _actuator_fields(theta["lag_s"], theta["zeta"])
    return CalibrationResult(
        parameters=theta,
        fixed=tuple(k for k in PARAM_NAMES if k in plan.held),
        well_actuator={"mass_s2": m, "friction_s": mu, "stiffness": 1.0, "dead_time_s": theta["dead_time_s"]},
        actuator=actuator_properties(m, mu, theta["dead_time_s"]),
        targets={k: float(PAPER_TABLE3["pid"][k]) for k in (*TARGET_KEYS, "sum_Lu")},
        achieved=achieved,
        residuals=res,
        cost=float(sum(v * v for v in res.values())),
        jacobian=J,
        jacobian_steps=steps,
        singular_values=sv,
        condition=cond,
        sensitivity=sens,
        profile=prof,
        lag_slice=cut,
        lag_per_target=_crossings(cut) if cut else {},
        evaluations=ev.count,
        wall_s=time.perf_counter() - t_start,
        run_s={"actuator": stage1.run_s, "disturbance": stage2.run_s, "sum_Lu": scenario.duration_s},
    )
