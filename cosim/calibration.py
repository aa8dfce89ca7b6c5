"""Fit the plant parameters the paper does not give to the PID row of its Table 3, and only to that row.

The paper reports the dynamic-performance indices of Table 3 but neither the nozzle actuator's dynamics
(Eq. 10 without numbers) nor the size of its 'strong disturbance' at 450 s. They are fitted here to the
**PID row alone**, the one controller whose behaviour is fixed by parameters the paper prints in full (Kp,
Ti, Td of its PID table) and that does not use our plant model: the MPC, cascade and fusion rows computed on
the fitted plant are predictions, never fitted. (Fitting the MPC row as well is ill-posed: the Table 2
MPC's speed is set by its weights against the plant's flow gain, which Table 1 and the set-points fix, so
no actuator that suits the PID row makes it as slow as the paper's 99 s.)

Parameters (:data:`PARAM_NAMES`)
--------------------------------
* ``lag_s`` - the actuator's lag ``mu / eps`` of Eq. 10 (s): the mean delay of the stem behind a command,
  equal to the sum of its two time constants when it is not oscillatory. With ``eps = 1`` (unit static
  gain) the well file's ``friction_s = lag_s``.
* ``zeta`` - its damping ratio; ``mass_s2 = lag_s^2 / (4 zeta^2)`` (``omega_n = 2 zeta / lag_s``).
* ``dead_time_s`` - the valve dead time ``tau_c`` (s).
* ``pump_scale`` - the pump shut-off head after the 450 s disturbance, fraction of before.
* ``pump_ramp_s`` - how long that head loss takes (s).

The actuator is the same for every layer: the PID row gives five aggregate numbers (maxima over layers,
a mean over steps), too few to tell per-layer values apart (:func:`fit_per_layer_lags` checks whether one
lag per layer would fit better). By default the dead time is held at the well file's value and not
fitted (``calibrate(fixed=...)``): its effect on the row is nearly that of more lag, so the row does not
determine it.

Targets and objective
---------------------
``sigma_p(q), sigma_p(H), t_s, sigma_d(q), sigma_d(H)`` of the paper's PID row; residual ``e_k = (ours -
paper) / max(|paper|, floor)`` (floors 2 % for the overshoots, 10 s for t_s; all PID targets are above
them, so these are relative errors). ``sum L_u`` is not a target: the paper gives no unit, and any unit
(fraction, percent, mm of stem travel) is a free scale factor that absorbs the one number; it is reported
next to ours (in fractions of full opening) as an unfitted comparison. For the objective a set-point step
that has not settled by the end of its window counts with its window length (a lower bound of its
settling time), so that the objective stays finite and grows towards oscillatory actuators; Table 3 itself
reports such a step as not settled.

Structure of the fit
--------------------
The targets split by causality. The actuator targets ``sigma_p(q), sigma_p(H), t_s`` are measured before
the disturbance (start-up window, the set-point steps at 150 s and 300 s whose windows end at 450 s), so
they do not depend on the disturbance parameters; the disturbance targets depend on both. Stage 1 fits the
actuator parameters to the three actuator targets, on runs that end at the disturbance; stage 2 fits
the two disturbance parameters to ``sigma_d(q), sigma_d(H)`` with the actuator fixed, on runs that end with
the disturbance window. When stage 2 matches its two targets (it does, to the printed digits), this is
exactly the joint least-squares fit. Minimiser, both stages: a fixed coarse grid, then bounded Nelder-Mead
from the best grid point, on the in-process plant (the same model as the FMU) with the PID only;
deterministic, so every run gives the same numbers.

How well posed the fit is
-------------------------
:func:`calibrate` reports the Jacobian of the five residuals at the fit (central differences over the
parameter changes of :data:`JACOBIAN_STEPS`; the settling time moves in whole samples, so a derivative
over a finite change is the meaningful one), its singular values and condition numbers, the change of
every parameter that a +10 % change of each target would ask for (the pseudo-inverse), a profile over the
actuator lag (for each lag the best damping and dead time and the remaining cost) and a slice (damping and
dead time held at the fit), from which the lag that each actuator target alone asks for is read.
:func:`fit_per_layer_lags` checks whether one lag per layer would fit the row better than the common lag.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize

from controllers.exceptions import ControllerError
from controllers.paper import PAPER_TABLE3
from fmu_plant.exceptions import PlantError
from fmu_plant.linear import LinearModel

from .design import design_model
from .exceptions import CosimError, ScenarioError
from .master import metrics_spec, run_controller, run_scenario
from .metrics import run_metrics, step_metrics
from .plant import InProcessPlant
from .scenario import Scenario

__all__ = [
    "ACTUATOR_PARAMS",
    "ACTUATOR_TARGETS",
    "BOUNDS",
    "DEFAULT_GRID",
    "DEFAULT_PROFILE_LAGS",
    "DISTURBANCE_PARAMS",
    "DISTURBANCE_TARGETS",
    "JACOBIAN_STEPS",
    "PARAM_NAMES",
    "TARGET_KEYS",
    "WORKERS_ENV",
    "CalibrationResult",
    "ProfilePoint",
    "actuator_properties",
    "apply_parameters",
    "calibrate",
    "current_parameters",
    "default_workers",
    "fit_per_layer_lags",
    "pid_row",
    "residuals",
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
_FLOOR = {"sigma_p_q": 2.0, "sigma_p_H": 2.0, "sigma_d_q": 2.0, "sigma_d_H": 2.0, "t_s": 10.0}
_SIMPLEX = {"lag_s": 0.15, "zeta": 0.25, "dead_time_s": 0.3, "pump_scale": 0.01, "pump_ramp_s": 3.0}
_SIMPLEX_REL = {"lag_s", "zeta"}
_PENALTY = 10.0  # residual of a metric that cannot be computed (NaN) or of a run that fails
_RUN_ERRORS = (CosimError, ControllerError, PlantError, ValueError)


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
    changes: dict = {}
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
                scale=th.get("pump_scale", d.scale if d.value is None else d.value / scenario.plant.pump_H0_m),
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
    scale = d.scale if d.value is None else d.value / scenario.plant.pump_H0_m
    return {
        "lag_s": mu,
        "zeta": mu / (2.0 * math.sqrt(m)),
        "dead_time_s": tau,
        "pump_scale": scale,
        "pump_ramp_s": d.ramp_s,
    }


def actuator_properties(mass_s2: float, friction_s: float, dead_time_s: float, stiffness: float = 1.0) -> dict:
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


# ---------------------------------------------------------------------------------------------------
# the PID row
# ---------------------------------------------------------------------------------------------------
def _stage_durations(scenario: Scenario) -> tuple[float, float]:
    """(end of the actuator stage, end of the disturbance stage), s: the disturbance and the end of its window."""
    spec = metrics_spec(scenario)
    td = spec.disturbance_time_s
    if td is None or not any(d.parameter == "pump_H0" and d.t_s == td for d in scenario.disturbances):
        raise ScenarioError(
            f"{scenario.source}: the calibration needs a pump_H0 disturbance as the first disturbance (the paper's "
            f"450 s 'strong disturbance'), got {[(d.t_s, d.parameter) for d in scenario.disturbances]}"
        )
    changes = [ch.t_s for s in scenario.setpoints for ch in s.changes]
    if not changes or max(changes) >= td:
        raise ScenarioError(
            f"{scenario.source}: the calibration needs set-point steps before the disturbance at {td:g} s (the PID "
            f"row's t_s), got changes at {changes}"
        )
    te = scenario.te_s
    end = spec.disturbance_end_s
    if end is None:
        later = [c for c in changes if c > td]
        end = min(later) if later else scenario.duration_s

    def whole(x: float) -> float:  # a whole number of samples
        return min(math.ceil(x / te - 1e-9) * te, scenario.duration_s)

    return whole(td), whole(end)


def pid_row(
    scenario: Scenario, theta: Mapping[str, float] | None = None, stage: str = "all", model: LinearModel | None = None
) -> dict[str, float]:
    """Table 3 metrics of the PID on the scenario with parameters ``theta``, from a shortened run.

    Parameters
    ----------
    scenario : Scenario
        The paper's flow-control scenario (set-point steps, then a ``pump_H0`` disturbance).
    theta : Mapping of str to float, optional
        Calibration parameters to apply first (:func:`apply_parameters`).
    stage : {"actuator", "all"}
        "actuator": the run ends at the disturbance and only :data:`ACTUATOR_TARGETS` are meaningful;
        "all": it ends with the disturbance window.
    model : LinearModel, optional
        Design model handed to the controller factory (default: :func:`cosim.design.design_model` of the
        scenario). The PID takes only its number of loops and sampling period from it, so the model of the
        uncalibrated scenario serves every parameter set and is not linearised again for each run.

    Returns
    -------
    dict of str to float
        :func:`cosim.metrics.run_metrics` of the run, plus ``t_s_censored`` (s): the mean settling time of the
        set-point steps with an unsettled step counted as its window length.

    Raises
    ------
    ValueError
        Bad ``theta`` or ``stage``.
    ScenarioError
        The scenario does not have the structure the calibration needs.
    MasterError, ControllerError, PlantError
        The run failed.
    """
    if stage not in ("actuator", "all"):
        raise ValueError(f"stage must be 'actuator' or 'all': got {stage!r}")
    sc = apply_parameters(scenario, theta) if theta else scenario
    t_act, t_all = _stage_durations(sc)
    sc = sc.replace(duration_s=t_act if stage == "actuator" else t_all)
    model = model if model is not None else design_model(sc)
    if model.n_layers != sc.n_layers or model.te != sc.te_s:
        raise ValueError(
            f"model must have the scenario's {sc.n_layers} loops and te = {sc.te_s:g} s: got {model.n_layers} "
            f"loops, te = {model.te:g} s"
        )
    plant = InProcessPlant(sc.plant)
    try:
        table = run_controller(sc, "pid", plant, model).table
    finally:
        plant.close()
    spec = metrics_spec(scenario)
    row = run_metrics(table, spec)
    steps = step_metrics(table, spec)
    steps = steps[steps["kind"] == "set-point"]
    length = steps["window_end_s"] - steps["step_time_s"]
    row["t_s_censored"] = float(np.where(steps["settled"], steps["settling_time_s"], length).mean())
    return row


def residuals(row: Mapping[str, float], keys: Iterable[str] = TARGET_KEYS) -> dict[str, float]:
    """Relative errors of our PID row against the paper's: ``(ours - paper) / max(|paper|, floor)``.

    ``t_s`` is taken from ``t_s_censored`` when present (see :func:`pid_row`); a NaN metric gives
    ``_PENALTY`` (10, a relative error of 1000 %).
    """
    out = {}
    for key in keys:
        if key not in _FLOOR:
            raise ValueError(f"unknown target {key!r}; valid targets: {list(TARGET_KEYS)}")
        got = row.get("t_s_censored", row.get("t_s")) if key == "t_s" else row.get(key)
        target = PAPER_TABLE3["pid"][key]
        out[key] = (
            (float(got) - target) / max(abs(target), _FLOOR[key])
            if got is not None and math.isfinite(got)
            else _PENALTY
        )
    return out


# ---------------------------------------------------------------------------------------------------
# result
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ProfilePoint:
    """The best actuator fit with the lag held at ``lag_s``."""

    lag_s: float
    """Actuator lag held fixed, s."""
    zeta: float
    """Best damping ratio at this lag."""
    dead_time_s: float
    """Best dead time at this lag, s."""
    cost: float
    """Stage-1 cost (sum of squared relative errors of the actuator targets)."""
    metrics: dict[str, float]
    """sigma_p_q, sigma_p_H (%), t_s (s, censored mean) at this point."""
    dominant_lag_s: float
    """The stem's larger time constant at this point, s."""


@dataclass(frozen=True)
class CalibrationResult:
    """What :func:`calibrate` found. Every float is in the unit of its name."""

    parameters: dict[str, float]
    """The fit, by :data:`PARAM_NAMES` (the held ones included)."""
    fixed: tuple[str, ...]
    """The parameters held, not fitted."""
    well_actuator: dict[str, float]
    """The fit in the well file's [actuator] keys: mass_s2, friction_s, stiffness, dead_time_s."""
    actuator: dict
    """:func:`actuator_properties` of the fitted actuator."""
    targets: dict[str, float]
    """The paper's PID row (the targets), plus its sum_Lu (not fitted)."""
    achieved: dict[str, float]
    """Our PID row at the fit (:func:`pid_row`, stage "all"), plus sum_Lu of the full scenario run."""
    residuals: dict[str, float]
    """Relative error per target."""
    cost: float
    """Sum of the squared relative errors."""
    jacobian: np.ndarray | None
    """d(residual i)/d(parameter j) over the change ``jacobian_steps[j]``, shape (5, 5), rows TARGET_KEYS,
    columns PARAM_NAMES (None if not computed)."""
    jacobian_steps: dict[str, float]
    """The parameter change of each Jacobian column (unit of the parameter)."""
    singular_values: tuple[float, ...]
    """Of the Jacobian (columns scaled to 10 % of the parameter value; dead time: 0.1 s)."""
    condition: dict[str, float]
    """Condition numbers of the scaled Jacobian: "all", "actuator" (3 x 3 block), "disturbance" (2 x 2),
    "fitted" (the columns of the fitted parameters)."""
    sensitivity: dict[str, dict[str, float]]
    """sensitivity[target][parameter]: change of a fitted parameter (its unit) that a +10 % change of the
    target asks for (least squares over the fitted parameters)."""
    profile: tuple[ProfilePoint, ...]
    """The profile over the actuator lag: damping and dead time re-fitted at each lag."""
    lag_slice: tuple[ProfilePoint, ...]
    """The slice over the actuator lag: damping and dead time held at the fit."""
    lag_per_target: dict[str, float | None]
    """The lag at which the slice meets each actuator target alone, s (None: not within the slice)."""
    evaluations: int
    """Closed-loop runs done."""
    wall_s: float
    """Wall time of the calibration, s."""
    run_s: dict[str, float] = field(default_factory=dict)
    """Length of the runs of each stage, s."""

    @property
    def theta(self) -> dict[str, float]:
        """The fitted parameters (as :attr:`parameters`)."""
        return self.parameters


# ---------------------------------------------------------------------------------------------------
# the fit
# ---------------------------------------------------------------------------------------------------
def _row_key(theta: Mapping[str, float], stage: str) -> tuple:
    return (stage, *(round(float(theta[k]), 9) for k in PARAM_NAMES if k in theta))


# the worker processes' scenario and design model (set once per worker by the pool's initializer)
_WORKER: dict[str, object] = {}


def _init_worker(scenario: Scenario, model: LinearModel) -> None:
    _WORKER["scenario"], _WORKER["model"] = scenario, model


def _row_task(theta: dict[str, float], stage: str) -> tuple[str, object]:
    """One evaluation in a worker: ("ok", row) or ("failed", message) for a run that failed."""
    try:
        return "ok", pid_row(_WORKER["scenario"], theta, stage, _WORKER["model"])
    except _RUN_ERRORS as exc:
        return "failed", str(exc)


def _sum_lu_task(theta: dict[str, float]) -> float:
    """sum L_u of the PID over the whole scenario with the parameters ``theta`` (in a worker or here)."""
    scenario = _WORKER["scenario"]
    full = run_scenario(apply_parameters(scenario, theta), ["pid"], fmu=None)[0].table
    return run_metrics(full, metrics_spec(scenario))["sum_Lu"]


def _mp_context():
    """Worker processes forked where the platform can (they start in milliseconds instead of importing the
    package again: a run takes a tenth of a second), else spawned."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else "spawn")


WORKERS_ENV = "WATERFLOOD_CALIBRATION_WORKERS"
"""Environment variable: the worker processes of :func:`calibrate` when it is not given ``workers`` (e.g. 1 on a
machine whose cores other jobs use: the runs are short, and speculative runs only pay with a free core)."""


def default_workers() -> int:
    """Worker processes of :func:`calibrate` by default: :data:`WORKERS_ENV` if set, else the cores this process
    may use."""
    v = os.environ.get(WORKERS_ENV, "").strip()
    if v:
        try:
            n = int(v)
        except ValueError:
            raise ValueError(f"{WORKERS_ENV} must be an integer >= 1: got {v!r}") from None
        if n < 1:
            raise ValueError(f"{WORKERS_ENV} must be an integer >= 1: got {v!r}")
        return n
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


class _Evaluator:
    """Runs the PID row for parameter vectors, with a cache and an evaluation count; with ``workers > 1`` on a
    process pool, to which :meth:`prefetch` hands the runs the search will ask for next.

    Every run is a pure function of its parameters, so the results (and the search, which asks for them in the
    same order) do not depend on the number of workers; with more than one worker, ``count`` also counts the
    speculative runs whose results the search did not need."""

    def __init__(self, scenario: Scenario, log: Callable[[str], None], workers: int = 1) -> None:
        self.scenario = scenario
        self.cache: dict[tuple, dict[str, float] | None] = {}
        self.count = 0
        self.model = design_model(scenario)
        self.workers = int(workers)
        self._log = log
        self._pool: ProcessPoolExecutor | None = None
        self._pending: dict[tuple, Future] = {}
        self._lock = threading.Lock()
        self._local = threading.local()
        #: ("submit" | "wait", key) in the order this process did them (benchmarks/bench_calibrate.py)
        self.trace: list[tuple[str, tuple]] = []

    # the pool ------------------------------------------------------------------------------------
    def _submit(self, fn: Callable, *args: Any) -> Future:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=_mp_context(),
                initializer=_init_worker,
                initargs=(self.scenario, self.model),
            )
        return self._pool.submit(fn, *args)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def sum_lu(self, theta: dict[str, float]) -> Callable[[], float]:
        """Start the whole-scenario run of :func:`_sum_lu_task` (on the pool if there is one); returns a
        function that waits for its result."""
        self.count += 1
        self.trace += [("submit", ("sum_Lu",)), ("wait", ("sum_Lu",))]
        if self.workers > 1:
            fut = self._submit(_sum_lu_task, dict(theta))
            return lambda: (lambda v: math.nan if v != v else v)(fut.result())
        _init_worker(self.scenario, self.model)
        return lambda: _sum_lu_task(dict(theta))

    # logging: a thread can collect its lines, written later in a fixed order ----------------------
    def log(self, line: str) -> None:
        buf = getattr(self._local, "buffer", None)
        if buf is None:
            self._log(line)
        else:
            buf.append(line)

    def buffered(self, fn: Callable[[], Any]) -> tuple[Any, list[str]]:
        """Run ``fn`` with this thread's log lines collected; returns (its result, the lines)."""
        self._local.buffer = []
        try:
            return fn(), self._local.buffer
        finally:
            self._local.buffer = None

    # the runs -----------------------------------------------------------------------------------
    def prefetch(self, requests: Iterable[tuple[Mapping[str, float], str]]) -> None:
        """Start the runs of ``(theta, stage)`` not done or under way (only with more than one worker)."""
        if self.workers <= 1:
            return
        with self._lock:
            for theta, stage in requests:
                key = _row_key(theta, stage)
                if key not in self.cache and key not in self._pending:
                    self.count += 1
                    self.trace.append(("submit", key))
                    self._pending[key] = self._submit(_row_task, dict(theta), stage)

    def row(self, theta: Mapping[str, float], stage: str) -> dict[str, float] | None:
        key = _row_key(theta, stage)
        with self._lock:
            if key in self.cache:
                return self.cache[key]
            fut = self._pending.get(key)
            if fut is None:
                self.count += 1
                self.trace.append(("submit", key))
                if self.workers > 1:
                    fut = self._pending[key] = self._submit(_row_task, dict(theta), stage)
            self.trace.append(("wait", key))
        if fut is None:
            try:
                row = pid_row(self.scenario, theta, stage, self.model)
            except _RUN_ERRORS as exc:  # an unstable or invalid parameter set must not stop the search
                self.log(f"  run failed for {dict(theta)}: {exc}")
                row = None
        else:
            status, value = fut.result()
            if status == "failed":
                self.log(f"  run failed for {dict(theta)}: {value}")
            # a NaN comes back from a worker as a new float: the metrics' own math.nan again, as in-process
            row = {k: math.nan if v != v else v for k, v in value.items()} if status == "ok" else None
        with self._lock:
            self.cache[key] = row
            self._pending.pop(key, None)
        return row

    def cost(self, theta: Mapping[str, float], stage: str, keys: Sequence[str]) -> float:
        row = self.row(theta, stage)
        res = residuals(row, keys) if row is not None else dict.fromkeys(keys, _PENALTY)
        c = float(sum(v * v for v in res.values()))
        shown = " ".join(f"{k}={float(theta[k]):.4g}" for k in PARAM_NAMES if k in theta)
        self.log(f"  [{self.count:3d}] {stage:<8} {shown}  cost={c:.4g}")
        return c


class _MaxFev(Exception):
    """The Nelder-Mead evaluation budget is spent."""


def _nelder_mead_bounded(
    f: Callable[[np.ndarray], float],
    x0: np.ndarray,
    bounds: Sequence[tuple[float, float]],
    initial_simplex: np.ndarray,
    maxfev: int,
    xatol: float,
    fatol: float,
    prefetch: Callable[[list[np.ndarray]], None] | None = None,
) -> np.ndarray:
    """Bounded Nelder-Mead, step for step the algorithm of ``scipy.optimize.minimize(method="Nelder-Mead",
    bounds=..., options={"maxfev", "xatol", "fatol", "initial_simplex"})`` (SciPy 1.17; reflection 1,
    expansion 2, contraction 1/2, shrink 1/2; trial points clipped into the bounds), so that it visits the
    same points and returns the same minimum (a test compares the two). What it adds: ``prefetch`` is told,
    before a trial point is evaluated, the points the iteration may evaluate next (the reflection with the
    likeliest second point, every vertex of a shrink), so that they can be evaluated in parallel; ``f`` is
    then asked for them one by one as SciPy would."""
    lb = np.array([lo for lo, _ in bounds], dtype=float)
    ub = np.array([hi for _, hi in bounds], dtype=float)
    rho, chi, psi, sigma = 1.0, 2.0, 0.5, 0.5
    sim = np.asarray(np.atleast_2d(initial_simplex), dtype=float).copy()
    N = sim.shape[1]
    sim = np.clip(np.where(sim > ub, 2 * ub - sim, sim), lb, ub)  # reflected into the interior, as SciPy does
    calls = [0]

    def func(x: np.ndarray) -> float:
        if calls[0] >= maxfev:
            raise _MaxFev
        calls[0] += 1
        fx = f(np.copy(x))
        return fx if np.isscalar(fx) else np.asarray(fx).item()

    def ahead(points: list[np.ndarray]) -> None:
        if prefetch is not None:
            prefetch(points[: max(maxfev - calls[0], 0)])

    fsim = np.full((N + 1,), np.inf, dtype=float)
    ahead(list(sim))
    try:
        for k in range(N + 1):
            fsim[k] = func(sim[k])
    except _MaxFev:
        pass
    ind = np.argsort(fsim)
    sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    ind = np.argsort(fsim)
    fsim, sim = np.take(fsim, ind, 0), np.take(sim, ind, 0)
    last = "expand"  # which second point the last iteration needed (the guess for this one's)
    while calls[0] < maxfev:
        try:
            if np.max(np.ravel(np.abs(sim[1:] - sim[0]))) <= xatol and np.max(np.abs(fsim[0] - fsim[1:])) <= fatol:
                break
            xbar = np.add.reduce(sim[:-1], 0) / N
            xr = np.clip((1 + rho) * xbar - rho * sim[-1], lb, ub)
            xe = np.clip((1 + rho * chi) * xbar - rho * chi * sim[-1], lb, ub)
            xc = np.clip((1 + psi * rho) * xbar - psi * rho * sim[-1], lb, ub)
            xcc = np.clip((1 - psi) * xbar + psi * sim[-1], lb, ub)
            ahead([xr, {"expand": xe, "outside": xc}.get(last, xcc)])
            fxr = func(xr)
            doshrink = 0
            if fxr < fsim[0]:
                last = "expand"
                fxe = func(xe)
                if fxe < fxr:
                    sim[-1], fsim[-1] = xe, fxe
                else:
                    sim[-1], fsim[-1] = xr, fxr
            elif fxr < fsim[-2]:
                sim[-1], fsim[-1] = xr, fxr
            else:
                if fxr < fsim[-1]:
                    last = "outside"
                    fxc = func(xc)
                    if fxc <= fxr:
                        sim[-1], fsim[-1] = xc, fxc
                    else:
                        doshrink = 1
                else:
                    last = "inside"
                    fxcc = func(xcc)
                    if fxcc < fsim[-1]:
                        sim[-1], fsim[-1] = xcc, fxcc
                    else:
                        doshrink = 1
                if doshrink:
                    shrunk = [np.clip(sim[0] + sigma * (sim[j] - sim[0]), lb, ub) for j in range(1, N + 1)]
                    ahead(shrunk)
                    for j in range(1, N + 1):
                        sim[j] = shrunk[j - 1]
                        fsim[j] = func(sim[j])
        except _MaxFev:
            pass
        ind = np.argsort(fsim)
        sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    return sim[0].copy()


def _nelder_mead(
    f: Callable[[np.ndarray], float],
    x0: np.ndarray,
    names: Sequence[str],
    maxfev: int,
    tol: tuple[float, float],
    prefetch: Callable[[list[np.ndarray]], None] | None = None,
) -> np.ndarray:
    bounds = [BOUNDS[k] for k in names]
    pts = [x0.copy()]
    for j, k in enumerate(names):
        p = x0.copy()
        step = _SIMPLEX[k] * abs(x0[j]) if k in _SIMPLEX_REL else _SIMPLEX[k]
        lo, hi = bounds[j]
        p[j] = x0[j] + step if x0[j] + step <= hi else x0[j] - step
        p[j] = min(max(p[j], lo), hi)
        pts.append(p)
    return _nelder_mead_bounded(f, x0, bounds, np.array(pts), int(maxfev), tol[0], tol[1], prefetch)


def _grid_points(grid: Mapping[str, Sequence[float]], names: Sequence[str]) -> list[dict[str, float]]:
    missing = [k for k in names if k not in grid or len(grid[k]) == 0]
    if missing:
        raise ValueError(f"the start grid needs values for {list(names)}: missing {missing}")
    points = [{}]
    for k in names:
        points = [{**p, k: float(v)} for p in points for v in grid[k]]
    return [_check_parameters(p) for p in points]


#: Nelder-Mead stopping tolerances (xatol in the parameters' units, fatol of the cost) per stage.
_TOL = {"actuator": (1e-2, 1e-4), "all": (1e-3, 1e-6)}


def _fit_stage(
    ev: _Evaluator,
    fixed: Mapping[str, float],
    names: Sequence[str],
    stage: str,
    keys: Sequence[str],
    grid: Mapping[str, Sequence[float]],
    maxfev: int,
) -> dict[str, float]:
    """Best point of ``grid``, then bounded Nelder-Mead from it over ``names`` (the others ``fixed``)."""
    if not names:
        return {}
    best, best_cost = None, math.inf
    points = _grid_points(grid, names)
    ev.prefetch(({**fixed, **p}, stage) for p in points)
    for p in points:
        c = ev.cost({**fixed, **p}, stage, keys)
        if c < best_cost:
            best, best_cost = p, c
    if maxfev <= 0:
        return dict(best)
    x0 = np.array([best[k] for k in names])

    def theta_of(x) -> dict[str, float]:
        return {**fixed, **dict(zip(names, map(float, x), strict=True))}

    def f(x):
        return ev.cost(theta_of(x), stage, keys)

    def ahead(xs: list[np.ndarray]) -> None:
        ev.prefetch((theta_of(x), stage) for x in xs)

    x = _nelder_mead(f, x0, names, maxfev, _TOL[stage], ahead)
    fit = dict(zip(names, map(float, x), strict=True))
    return fit if f(x) <= best_cost else dict(best)


def _jacobian_points(theta: dict[str, float]) -> list[tuple[str, float, float]]:
    """(parameter, value up, value down) of every column of the central-difference Jacobian."""
    out = []
    for k in PARAM_NAMES:
        kind, size = JACOBIAN_STEPS[k]
        h = size * abs(theta[k]) if kind == "rel" else size
        lo, hi = BOUNDS[k]
        out.append((k, min(theta[k] + h, hi), max(theta[k] - h, lo)))
    return out


def _jacobian(ev: _Evaluator, theta: dict[str, float]) -> tuple[np.ndarray, dict[str, float]]:
    J = np.zeros((len(TARGET_KEYS), len(PARAM_NAMES)))
    steps = {}
    for j, (k, up, down) in enumerate(_jacobian_points(theta)):
        r_up = residuals(ev.row({**theta, k: up}, "all") or {}, TARGET_KEYS)
        r_dn = residuals(ev.row({**theta, k: down}, "all") or {}, TARGET_KEYS)
        J[:, j] = [(r_up[t] - r_dn[t]) / (up - down) for t in TARGET_KEYS]
        steps[k] = up - down
    return J, steps


def _scale(theta: Mapping[str, float]) -> np.ndarray:
    """Column scale of the Jacobian: 10 % of the value (head loss 1 - scale for pump_scale; 0.1 s dead time)."""
    return np.array(
        [
            0.1 if k == "dead_time_s" else 0.1 * (1.0 - theta[k]) if k == "pump_scale" else 0.1 * abs(theta[k])
            for k in PARAM_NAMES
        ]
    )


def _condition(M: np.ndarray) -> float:
    s = np.linalg.svd(M, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


def _point(ev: _Evaluator, theta: Mapping[str, float]) -> ProfilePoint:
    row = ev.row(theta, "actuator") or {}
    res = residuals(row, ACTUATOR_TARGETS)
    m, mu = _actuator_fields(theta["lag_s"], theta["zeta"])
    return ProfilePoint(
        lag_s=float(theta["lag_s"]),
        zeta=float(theta["zeta"]),
        dead_time_s=float(theta["dead_time_s"]),
        cost=float(sum(v * v for v in res.values())),
        metrics={
            "sigma_p_q": row.get("sigma_p_q", math.nan),
            "sigma_p_H": row.get("sigma_p_H", math.nan),
            "t_s": row.get("t_s_censored", math.nan),
        },
        dominant_lag_s=actuator_properties(m, mu, theta["dead_time_s"])["dominant_lag_s"],
    )


def _profile(
    ev: _Evaluator, theta: dict[str, float], lags: Sequence[float], maxfev: int, refit: Sequence[str]
) -> tuple[ProfilePoint, ...]:
    """``refit`` (of damping and dead time) re-fitted at each lag, the rest held at ``theta``; each fit starts
    from its neighbour's towards the fit (the lag nearest the fit starts from the fit), so few runs suffice."""
    order = sorted(lags)
    k0 = min(range(len(order)), key=lambda k: abs(order[k] - theta["lag_s"]))
    fits: dict[int, dict[str, float]] = {}

    def walk(path: Iterable[int]) -> None:
        for k in path:
            prev = fits.get(k - 1 if k > k0 else k + 1, theta)
            held = {"lag_s": order[k], **{n: theta[n] for n in ("zeta", "dead_time_s") if n not in refit}}
            start = {name: (prev[name],) for name in refit}
            fit = _fit_stage(ev, held, refit, "actuator", ACTUATOR_TARGETS, start, maxfev) if refit else {}
            fits[k] = {**held, **fit}

    walk([k0])
    # the two walks away from k0 depend on fits[k0] only: with workers, side by side (each in a thread that
    # waits for its runs), their log lines written afterwards in the order of the walk one by one
    up, down = range(k0 + 1, len(order)), range(k0 - 1, -1, -1)
    if ev.workers > 1:
        with ThreadPoolExecutor(max_workers=2) as threads:
            walks = [threads.submit(ev.buffered, lambda p=p: walk(p)) for p in (up, down)]
            for w in walks:
                for line in w.result()[1]:
                    ev.log(line)
    else:
        walk(up)
        walk(down)
    return tuple(_point(ev, fits[k]) for k in range(len(order)))


def _crossings(points: Sequence[ProfilePoint]) -> dict[str, float | None]:
    """The lag at which each actuator target is met along ``points`` (linear interpolation, first crossing)."""
    out: dict[str, float | None] = {}
    for key in ACTUATOR_TARGETS:
        target = PAPER_TABLE3["pid"][key]
        out[key] = None
        for a, b in itertools.pairwise(points):
            ya, yb = a.metrics[key] - target, b.metrics[key] - target
            if math.isfinite(ya) and math.isfinite(yb) and ya * yb <= 0 and ya != yb:
                out[key] = a.lag_s + (b.lag_s - a.lag_s) * ya / (ya - yb)
                break
    return out


def fit_per_layer_lags(
    scenario: Scenario, parameters: Mapping[str, float], maxfev: int = 80, log: Callable[[str], None] = print
) -> dict:
    """Would per-layer actuator lags fit the PID row better than the common one? (A check, not a fit to ship.)

    Starting from the common actuator of ``parameters`` (damping and dead time kept), bounded Nelder-Mead over
    one lag per layer minimises the stage-1 cost.

    Parameters
    ----------
    scenario : Scenario
    parameters : Mapping of str to float
        A calibration result's :attr:`CalibrationResult.parameters` (at least the actuator ones).
    maxfev : int, default 80
        Runs at most.
    log : callable

    Returns
    -------
    dict
        ``lags_s`` (per layer), ``cost`` and ``residuals`` (actuator targets) at the best point,
        ``common_cost`` (the common lag's cost), ``evaluations``.
    """
    th = _check_parameters({k: parameters[k] for k in ACTUATOR_PARAMS})
    if isinstance(maxfev, bool) or not isinstance(maxfev, int) or maxfev < 0:
        raise ValueError(f"maxfev must be an integer >= 0: got {maxfev!r}")
    n = scenario.n_layers
    model = design_model(scenario)
    zeta, tau = th["zeta"], th["dead_time_s"]
    cache: dict[tuple, tuple[float, dict[str, float]]] = {}
    lo, hi = BOUNDS["lag_s"]

    def run(lags: np.ndarray) -> tuple[float, dict[str, float]]:
        key = tuple(round(float(x), 9) for x in lags)
        if key not in cache:
            well = scenario.well.replace(
                act_m_s2=tuple(lag * lag / (4 * zeta * zeta) for lag in key),
                act_mu_s=key,
                act_eps=(1.0,) * n,
                tau_c_s=(tau,) * n,
            )
            sc = scenario.replace(well=well, plant=scenario.mismatch.apply(well))
            try:
                res = residuals(pid_row(sc, None, "actuator", model), ACTUATOR_TARGETS)
            except _RUN_ERRORS as exc:
                log(f"  run failed for lags {key}: {exc}")
                res = dict.fromkeys(ACTUATOR_TARGETS, _PENALTY)
            cache[key] = (float(sum(v * v for v in res.values())), res)
            log(f"  [{len(cache):3d}] lags_s={key}  cost={cache[key][0]:.4g}")
        return cache[key]

    x0 = np.full(n, th["lag_s"])
    common = run(x0)[0]
    best = x0
    if maxfev > 0:
        pts = [x0] + [x0 + 0.35 * th["lag_s"] * np.eye(n)[j] for j in range(n)]
        out = minimize(
            lambda x: run(np.clip(x, lo, hi))[0],
            x0,
            method="Nelder-Mead",
            bounds=[(lo, hi)] * n,
            options={"maxfev": maxfev, "xatol": 1e-2, "fatol": 1e-4, "initial_simplex": np.clip(pts, lo, hi)},
        )
        best = np.clip(np.asarray(out.x, dtype=float), lo, hi)
    cost, res = run(best)
    return {
        "lags_s": tuple(float(x) for x in best),
        "cost": cost,
        "residuals": res,
        "common_cost": common,
        "evaluations": len(cache),
    }


def calibrate(
    scenario: Scenario,
    log: Callable[[str], None] = print,
    grid: Mapping[str, Sequence[float]] | bool = True,
    maxfev: int = 200,
    maxfev_disturbance: int = 60,
    profile_lags: Sequence[float] = DEFAULT_PROFILE_LAGS,
    profile_maxfev: int = 12,
    jacobian: bool = True,
    fixed: Sequence[str] | Mapping[str, float] = ("dead_time_s",),
    workers: int | None = None,
) -> CalibrationResult:
    """Fit the actuator and the 450 s pump disturbance to the paper's PID row of Table 3 (deterministic).

    Parameters
    ----------
    scenario : Scenario
        The paper's flow-control scenario (``paper_flow_control``); its PID settings are the paper's.
    log : callable
        Called with one line per closed-loop run (``lambda s: None`` for quiet).
    grid : Mapping or bool, default True
        Stage-1 start grid: True :data:`DEFAULT_GRID`, a mapping of the actuator parameters to their values,
        or False (start from the scenario well's own actuator, taken as ``lag = mu / eps``,
        ``zeta = mu / (2 sqrt(m eps))``, clipped into :data:`BOUNDS`).
    maxfev : int, default 200
        Nelder-Mead runs of stage 1 at most (0: the best grid point).
    maxfev_disturbance : int, default 60
        Nelder-Mead runs of stage 2 at most.
    profile_lags : sequence of float
        Lags (s) of the profile and of the slice; empty: neither.
    profile_maxfev : int, default 12
        Nelder-Mead runs per profile point (each starts from its neighbour's fit).
    jacobian : bool, default True
        Compute the Jacobian and the sensitivity at the fit (10 runs).
    fixed : sequence of str or Mapping of str to float, default ("dead_time_s",)
        Parameters held instead of fitted: names (held at the scenario's own values,
        :func:`current_parameters`) or name -> value. By default the dead time is held: the PID row does not
        determine it (its effect is that of about 1.6 times as much lag, and with the lag re-fitted any dead
        time below about 0.5 s gives the same cost to within a few %), so it stays the well file's
        assumption. ``()`` fits all five.
    workers : int, optional
        Processes the closed-loop runs are spread over (default: :func:`default_workers`,
        ``$WATERFLOOD_CALIBRATION_WORKERS`` or every core this process may use; 1: all in this process). The fit
        does not depend on it: every run is a pure function of its parameters and the search asks for them in the
        same order; with more than one worker the runs
        the search will ask for next are started ahead (the grid points, the Nelder-Mead trial points that an
        iteration may need, the Jacobian and slice points, the two halves of the profile side by side), so
        :attr:`CalibrationResult.evaluations` then also counts the speculative runs it did not need.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    ValueError
        Bad settings.
    ScenarioError
        The scenario lacks the set-point steps before a ``pump_H0`` disturbance.
    """
    for name, v in (("maxfev", maxfev), ("maxfev_disturbance", maxfev_disturbance), ("profile_maxfev", profile_maxfev)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{name} must be an integer >= 0: got {v!r}")
    if workers is None:
        workers = default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1: got {workers!r}")
    lags = tuple(float(x) for x in profile_lags)
    bad = [x for x in lags if not BOUNDS["lag_s"][0] <= x <= BOUNDS["lag_s"][1]]
    if bad:
        raise ValueError(f"profile_lags must be in {BOUNDS['lag_s']} s: got {bad}")
    t_start = time.perf_counter()
    t_act, t_all = _stage_durations(scenario)
    own = current_parameters(scenario)
    if isinstance(fixed, Mapping):
        held = _check_parameters(fixed)
    elif isinstance(fixed, str) or not isinstance(fixed, Sequence):
        raise ValueError(f"fixed must be a sequence of parameter names or a mapping of name to value: got {fixed!r}")
    else:
        unknown = sorted(set(fixed) - set(PARAM_NAMES))
        if unknown:
            raise ValueError(f"fixed names unknown parameter(s) {unknown}; valid names: {list(PARAM_NAMES)}")
        held = _check_parameters({k: min(max(own[k], BOUNDS[k][0]), BOUNDS[k][1]) for k in fixed})
    free_act = [k for k in ACTUATOR_PARAMS if k not in held]
    free_dist = [k for k in DISTURBANCE_PARAMS if k not in held]
    ev = _Evaluator(scenario, log, workers)
    try:
        return _calibrate(
            ev,
            scenario,
            t_start,
            t_act,
            t_all,
            own,
            held,
            free_act,
            free_dist,
            grid,
            maxfev,
            maxfev_disturbance,
            lags,
            profile_maxfev,
            jacobian,
        )
    finally:
        ev.close()


def _calibrate(
    ev,
    scenario,
    t_start,
    t_act,
    t_all,
    own,
    held,
    free_act,
    free_dist,
    grid,
    maxfev,
    maxfev_disturbance,
    lags,
    profile_maxfev,
    jacobian,
) -> CalibrationResult:
    """The stages of :func:`calibrate` (settings checked) on the evaluator ``ev``."""

    # stage 1: the actuator, from the runs up to the disturbance
    if grid is True:
        g1 = {k: v for k, v in DEFAULT_GRID.items() if k in free_act}
    elif grid is False:
        g1 = {k: (min(max(own[k], BOUNDS[k][0]), BOUNDS[k][1]),) for k in free_act}
    elif isinstance(grid, Mapping):
        extra = sorted(set(grid) - set(free_act))
        if extra:
            raise ValueError(f"grid gives values for {extra}, which are not fitted actuator parameters {free_act}")
        g1 = grid
    else:
        raise ValueError(f"grid must be True, False or a mapping of parameter to values: got {grid!r}")
    fixed_act = {k: held[k] for k in ACTUATOR_PARAMS if k in held}
    act = {**fixed_act, **_fit_stage(ev, fixed_act, free_act, "actuator", ACTUATOR_TARGETS, g1, maxfev)}

    # stage 2: the disturbance, actuator fixed, from the runs up to the end of the disturbance window
    fixed_dist = {k: held[k] for k in DISTURBANCE_PARAMS if k in held}
    g2 = {k: v for k, v in DISTURBANCE_GRID.items() if k in free_dist}
    dist = {
        **fixed_dist,
        **_fit_stage(ev, {**act, **fixed_dist}, free_dist, "all", DISTURBANCE_TARGETS, g2, maxfev_disturbance),
    }
    theta = {k: {**act, **dist}[k] for k in PARAM_NAMES}
    row = ev.row(theta, "all")
    if row is None:
        raise CosimError(f"the PID run at the fit {theta} failed; see the log")
    res = residuals(row)
    # the runs that depend on the fit alone, started now (with workers): sum L_u, the Jacobian, the slice
    sum_lu = ev.sum_lu(theta)
    if jacobian:
        ev.prefetch(({**theta, k: v}, "all") for k, up, down in _jacobian_points(theta) for v in (up, down))
    ev.prefetch(({**act, "lag_s": lag}, "actuator") for lag in sorted(lags))

    J = steps = None
    sv: tuple[float, ...] = ()
    cond: dict[str, float] = {}
    sens: dict[str, dict[str, float]] = {}
    if jacobian:
        J, steps = _jacobian(ev, theta)
        Js = J * _scale(theta)[None, :]
        sv = tuple(float(s) for s in np.linalg.svd(Js, compute_uv=False))
        cols = [j for j, k in enumerate(PARAM_NAMES) if k not in held]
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

    refit = [k for k in ("zeta", "dead_time_s") if k not in held]
    prof = _profile(ev, theta, lags, profile_maxfev, refit) if lags and "lag_s" not in held else ()
    cut = tuple(_point(ev, {**act, "lag_s": lag}) for lag in sorted(lags))

    # sum L_u: not a target; ours over the whole scenario (first move counted) next to the paper's number
    achieved = {**row, "sum_Lu": sum_lu()}
    m, mu = _actuator_fields(theta["lag_s"], theta["zeta"])
    return CalibrationResult(
        parameters=theta,
        fixed=tuple(k for k in PARAM_NAMES if k in held),
        well_actuator={"mass_s2": m, "friction_s": mu, "stiffness": 1.0, "dead_time_s": theta["dead_time_s"]},
        actuator=actuator_properties(m, mu, theta["dead_time_s"]),
        targets={k: float(PAPER_TABLE3["pid"][k]) for k in (*TARGET_KEYS, "sum_Lu")},
        achieved=achieved,
        residuals=res,
        cost=float(sum(v * v for v in res.values())),
        jacobian=J,
        jacobian_steps=steps or {},
        singular_values=sv,
        condition=cond,
        sensitivity=sens,
        profile=prof,
        lag_slice=cut,
        lag_per_target=_crossings(cut) if cut else {},
        evaluations=ev.count,
        wall_s=time.perf_counter() - t_start,
        run_s={"actuator": t_act, "disturbance": t_all, "sum_Lu": scenario.duration_s},
    )
