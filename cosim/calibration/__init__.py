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

Layout
------
The package's modules by job: :mod:`~cosim.calibration._parameters` (names, bounds, grids and what the
parameters do to a scenario), :mod:`~cosim.calibration._row` (the PID row of one run and its residuals),
:mod:`~cosim.calibration._plan` (:class:`CalibrationPlan`: what a calibration fits, to what, from where, with
how many runs and workers), :mod:`~cosim.calibration._evaluator` (the runs, cached, on a process pool),
:mod:`~cosim.calibration._search` (grid and bounded Nelder-Mead), :mod:`~cosim.calibration._analysis`
(Jacobian, profile, slice, per-layer lags), :mod:`~cosim.calibration._stages` (the stages on a plan) and
:mod:`~cosim.calibration._result`; everything public is imported from here, and :func:`calibrate` is
defined here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence

from ..scenario import Scenario
from ._analysis import fit_per_layer_lags
from ._evaluator import WORKERS_ENV, _Evaluator, default_workers
from ._parameters import (
    ACTUATOR_PARAMS,
    ACTUATOR_TARGETS,
    BOUNDS,
    DEFAULT_GRID,
    DEFAULT_PROFILE_LAGS,
    DISTURBANCE_GRID,
    DISTURBANCE_PARAMS,
    DISTURBANCE_TARGETS,
    JACOBIAN_STEPS,
    PARAM_NAMES,
    TARGET_KEYS,
    actuator_properties,
    apply_parameters,
    current_parameters,
)
from ._plan import CalibrationPlan, StagePlan
from ._result import CalibrationResult, ProfilePoint
from ._row import _stage_durations as _stage_durations
from ._row import pid_row, residuals
from ._search import _nelder_mead_bounded as _nelder_mead_bounded
from ._stages import _fit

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
    "WORKERS_ENV",
    "CalibrationPlan",
    "CalibrationResult",
    "ProfilePoint",
    "StagePlan",
    "actuator_properties",
    "apply_parameters",
    "calibrate",
    "current_parameters",
    "default_workers",
    "fit_per_layer_lags",
    "pid_row",
    "residuals",
]
# also here, not public: _Evaluator, _stage_durations (benchmarks/bench_calibrate.py), _nelder_mead_bounded (its
# test against SciPy)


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

    The settings become a :class:`CalibrationPlan` (:meth:`CalibrationPlan.for_scenario`, checked before the
    first run), which the stages then follow on the runs of one evaluator.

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
    t_start = time.perf_counter()
    plan = CalibrationPlan.for_scenario(
        scenario,
        grid=grid,
        maxfev=maxfev,
        maxfev_disturbance=maxfev_disturbance,
        profile_lags=profile_lags,
        profile_maxfev=profile_maxfev,
        jacobian=jacobian,
        fixed=fixed,
        workers=workers,
    )
    # _Evaluator is looked up in this package when the calibration starts, so that a benchmark can record the
    # runs by putting a subclass in its place (benchmarks/bench_calibrate.py)
    ev = _Evaluator(scenario, log, plan.workers)
    try:
        return _fit(ev, scenario, plan, t_start)
    finally:
        ev.close()
