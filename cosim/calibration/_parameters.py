"""The calibration's parameters and targets (names, bounds, start grids), and what the parameters mean: the
scenario they give (:func:`apply_parameters`, :func:`current_parameters`) and the actuator's step response
(:func:`actuator_properties`). See :mod:`cosim.calibration`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from fmu_plant.params import WellParams

from ..exceptions import ScenarioError
from ..scenario import Disturbance, Scenario

__all__ = [
    "ACTUATOR_PARAMS",
    "ACTUATOR_TARGETS",
    "BOUNDS",
    "DEFAULT_GRID",
    "DEFAULT_PROFILE_LAGS",
    "DISTURBANCE_GRID",
    "DISTURBANCE_PARAMS",
    "DISTURBANCE_TARGETS",
    "JACOBIAN_STEPS",
    "PARAM_NAMES",
    "TARGET_KEYS",
    "actuator_properties",
    "apply_parameters",
    "current_parameters",
]

ACTUATOR_PARAMS = ("lag_s", "zeta", "dead_time_s")
DISTURBANCE_PARAMS = ("pump_scale", "pump_ramp_s")
PARAM_NAMES = (*ACTUATOR_PARAMS, *DISTURBANCE_PARAMS)
ACTUATOR_TARGETS = ("sigma_p_q", "sigma_p_H", "t_s")
DISTURBANCE_TARGETS = ("sigma_d_q", "sigma_d_H")
TARGET_KEYS = (*ACTUATOR_TARGETS, *DISTURBANCE_TARGETS)
#: Lower and upper bound of each parameter (unit of the parameter).
BOUNDS: Mapping[str, tuple[float, float]] = {
    "lag_s": (0.3, 20.0),
    "zeta": (0.5, 5.0),
    "dead_time_s": (0.0, 3.0),
    "pump_scale": (0.7, 0.99),
    "pump_ramp_s": (0.0, 60.0),
}
#: Stage-1 start grid: every combination of these values (the disturbance parameters are not used there).
DEFAULT_GRID: Mapping[str, tuple[float, ...]] = {
    "lag_s": (1.0, 3.0, 5.0, 7.0, 9.0, 12.0),
    "zeta": (1.0, 3.0),
    "dead_time_s": (0.0, 1.0),
}
#: Stage-2 start grid.
DISTURBANCE_GRID: Mapping[str, tuple[float, ...]] = {"pump_scale": (0.9, 0.95), "pump_ramp_s": (5.0, 20.0)}
#: Actuator lags of the profile and of the slice, s.
DEFAULT_PROFILE_LAGS: tuple[float, ...] = (4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0)
#: Parameter changes of the central-difference Jacobian: ("rel", f) is f times the value, ("abs", h) is h.
JACOBIAN_STEPS: Mapping[str, tuple[str, float]] = {
    "lag_s": ("rel", 0.05),
    "zeta": ("rel", 0.10),
    "dead_time_s": ("abs", 0.10),
    "pump_scale": ("abs", 0.005),
    "pump_ramp_s": ("rel", 0.10),
}


# ---------------------------------------------------------------------------------------------------
# parameters -> scenario
# ---------------------------------------------------------------------------------------------------
def _check_parameters(theta: Mapping[str, float]) -> dict[str, float]:
    if not isinstance(theta, Mapping):
        raise ValueError(f"parameters must be a mapping of name to value: got {type(theta).__name__}")
    unknown = sorted(set(theta) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"unknown calibration parameter(s) {unknown}; valid names: {list(PARAM_NAMES)}")
    out = {}
    for name, v in theta.items():
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"calibration parameter {name} must be a number: got {v!r}") from None
        lo, hi = BOUNDS[name]
        if not (math.isfinite(x) and lo <= x <= hi):
            raise ValueError(f"calibration parameter {name} must be in [{lo:g}, {hi:g}]: got {v!r}")
        out[name] = x
    return out


def _actuator_fields(lag_s: float, zeta: float) -> tuple[float, float]:
    """(mass m in s^2, friction mu in s) of Eq. 10 with eps = 1: mu = lag, m = lag^2 / (4 zeta^2)."""
    return lag_s * lag_s / (4.0 * zeta * zeta), lag_s


def _plant(scenario: Scenario) -> WellParams:
    """The scenario's plant parameters (a Scenario derives them from its well and mismatch)."""
    if scenario.plant is None:
        raise ScenarioError(f"{scenario.source}: the scenario has no plant parameters")
    return scenario.plant


def _pump_scale(scenario: Scenario, d: Disturbance) -> float:
    """The shut-off head a ``pump_H0`` disturbance leaves, as a fraction of the plant's: its ``scale``, or its
    ``value`` over the plant's head."""
    if d.value is not None:
        return d.value / _plant(scenario).pump_H0_m
    if d.scale is None:
        raise ScenarioError(f"{scenario.source}: the pump_H0 disturbance gives neither a value nor a scale")
    return d.scale


def apply_parameters(scenario: Scenario, theta: Mapping[str, float]) -> Scenario:
    """The scenario with some of the calibration parameters changed.

    Parameters
    ----------
    scenario : Scenario
    theta : Mapping of str to float
        Any of :data:`PARAM_NAMES`. The actuator parameters replace the well's actuator in every layer (all of
        ``lag_s``, ``zeta`` and ``dead_time_s`` must then be given; the stiffness becomes 1); the disturbance
        parameters replace ``scale`` and ``ramp_s`` of the scenario's ``pump_H0`` disturbance.

    Returns
    -------
    Scenario
        The changed scenario (the plant gets the scenario's mismatch applied to the new well).

    Raises
    ------
    ValueError
        Unknown names, values out of :data:`BOUNDS`, only some of the actuator parameters.
    ScenarioError
        Disturbance parameters for a scenario without a ``pump_H0`` disturbance.
    """
    th = _check_parameters(theta)
    changes: dict[str, Any] = {}
    given = [k for k in ACTUATOR_PARAMS if k in th]
    if given and len(given) != len(ACTUATOR_PARAMS):
        missing = [k for k in ACTUATOR_PARAMS if k not in th]
        raise ValueError(f"the actuator parameters go together: got {given}, missing {missing}")
    if given:
        n = scenario.n_layers
        m, mu = _actuator_fields(th["lag_s"], th["zeta"])
        well = scenario.well.replace(
            act_m_s2=(m,) * n, act_mu_s=(mu,) * n, act_eps=(1.0,) * n, tau_c_s=(th["dead_time_s"],) * n
        )
        changes["well"] = well
        changes["plant"] = scenario.mismatch.apply(well)
    if any(k in th for k in DISTURBANCE_PARAMS):
        if not any(d.parameter == "pump_H0" for d in scenario.disturbances):
            raise ScenarioError(f"{scenario.source}: no pump_H0 disturbance to calibrate")
        changes["disturbances"] = tuple(
            dataclasses.replace(
                d,
                value=None,
                scale=th.get("pump_scale", _pump_scale(scenario, d)),
                ramp_s=th.get("pump_ramp_s", d.ramp_s),
            )
            if d.parameter == "pump_H0"
            else d
            for d in scenario.disturbances
        )
    return scenario.replace(**changes)


def current_parameters(scenario: Scenario) -> dict[str, float]:
    """The scenario's own values of :data:`PARAM_NAMES`: its well's actuator and its pump disturbance.

    Raises
    ------
    ValueError
        The layers' actuators differ (the calibration has one actuator for all layers).
    ScenarioError
        No ``pump_H0`` disturbance.

    Parameters
    ----------
    scenario : Scenario
        A scenario with the paper's disturbance (a pump ramp).
    """
    w = scenario.well
    rows = {(m / e, mu / e, tau) for m, mu, e, tau in zip(w.act_m_s2, w.act_mu_s, w.act_eps, w.tau_c_s, strict=True)}
    if len(rows) != 1:
        raise ValueError(
            f"{scenario.source}: the calibration has one actuator for every layer, but the well's layers differ: "
            f"(m/eps, mu/eps, tau_c) = {sorted(rows)}"
        )
    m, mu, tau = rows.pop()
    pump = [d for d in scenario.disturbances if d.parameter == "pump_H0"]
    if not pump:
        raise ScenarioError(f"{scenario.source}: no pump_H0 disturbance to calibrate")
    d = pump[0]
    scale = _pump_scale(scenario, d)
    return {
        "lag_s": mu,
        "zeta": mu / (2.0 * math.sqrt(m)),
        "dead_time_s": tau,
        "pump_scale": scale,
        "pump_ramp_s": d.ramp_s,
    }


def actuator_properties(
    mass_s2: float, friction_s: float, dead_time_s: float, stiffness: float = 1.0
) -> dict[str, Any]:
    """What an Eq. 10 actuator ``m x'' + mu x' + eps x = eps u(t - tau_c)`` does after a step command.

    Parameters
    ----------
    mass_s2, friction_s, dead_time_s, stiffness : float
        ``m`` (s^2, > 0), ``mu`` (s, > 0), ``tau_c`` (s, >= 0), ``eps`` (> 0).

    Returns
    -------
    dict
        ``omega_n`` (rad/s), ``zeta``, ``lag_s`` (``mu / eps``, s), ``time_constants_s`` (the two time constants
        if not oscillatory, else the envelope time constant ``1 / (zeta omega_n)`` twice), ``dominant_lag_s``
        (the larger time constant) and ``settling_2pct_s`` (s from the command until the stem stays within
        2 % of the step, dead time included; sampled every 1e-3 of the dominant lag).

    Raises
    ------
    ValueError
        A value out of range.
    """
    vals = {"mass_s2": mass_s2, "friction_s": friction_s, "dead_time_s": dead_time_s, "stiffness": stiffness}
    for name, v in vals.items():
        ok = isinstance(v, int | float) and math.isfinite(v) and (v >= 0 if name == "dead_time_s" else v > 0)
        if not ok:
            raise ValueError(f"{name} must be a finite number {'>= 0' if name == 'dead_time_s' else '> 0'}: got {v!r}")
    m, mu, eps = mass_s2 / stiffness, friction_s / stiffness, 1.0
    wn = math.sqrt(eps / m)
    zeta = mu / (2.0 * math.sqrt(m * eps))
    if zeta >= 1.0:
        root = math.sqrt(max(mu * mu - 4.0 * m, 0.0))
        tcs = ((mu + root) / 2.0, (mu - root) / 2.0)
    else:
        tcs = (1.0 / (zeta * wn),) * 2
    dom = tcs[0]
    t = np.arange(0.0, 40.0 * dom + 20.0 / wn, 1e-3 * dom)
    if zeta > 1.0:
        t1, t2 = tcs
        y = 1.0 - (t1 * np.exp(-t / t1) - t2 * np.exp(-t / t2)) / (t1 - t2)
    elif zeta == 1.0:
        y = 1.0 - (1.0 + wn * t) * np.exp(-wn * t)
    else:
        wd = wn * math.sqrt(1.0 - zeta * zeta)
        y = 1.0 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
    outside = np.flatnonzero(np.abs(y - 1.0) > 0.02)
    settle = float(t[outside[-1] + 1]) if outside.size else 0.0
    return {
        "omega_n": wn,
        "zeta": zeta,
        "lag_s": mu,
        "time_constants_s": tcs,
        "dominant_lag_s": dom,
        "settling_2pct_s": settle + dead_time_s,
    }
