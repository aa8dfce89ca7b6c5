"""What a calibration does, decided before its first run: :class:`CalibrationPlan` (the settings of
:func:`cosim.calibration.calibrate`, checked) and its two :class:`StagePlan` stages. See :mod:`cosim.calibration`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from ..scenario import Scenario
from ._evaluator import default_workers
from ._parameters import (
    ACTUATOR_PARAMS,
    ACTUATOR_TARGETS,
    BOUNDS,
    DEFAULT_GRID,
    DEFAULT_PROFILE_LAGS,
    DISTURBANCE_GRID,
    DISTURBANCE_PARAMS,
    DISTURBANCE_TARGETS,
    PARAM_NAMES,
    _check_parameters,
    current_parameters,
)
from ._row import _stage_durations

__all__ = ["CalibrationPlan", "StagePlan"]


@dataclass(frozen=True)
class StagePlan:
    """One stage of the fit: a start grid, then bounded Nelder-Mead over ``free`` to ``targets``."""

    free: tuple[str, ...]
    """The parameters fitted (:data:`~cosim.calibration.PARAM_NAMES`, in their order)."""
    held: Mapping[str, float]
    """This stage's parameters that are held instead, with their values (unit of the parameter)."""
    targets: tuple[str, ...]
    """The paper's PID-row metrics fitted to (:data:`~cosim.calibration.TARGET_KEYS`)."""
    run: str
    """The runs: "actuator" (they end at the disturbance) or "all" (with the disturbance window), as for
    :func:`~cosim.calibration.pid_row`."""
    run_s: float
    """Length of those runs, s."""
    grid: Mapping[str, Sequence[float]]
    """Start grid: values of every parameter of ``free``; the search starts from the best combination."""
    maxfev: int
    """Nelder-Mead runs at most (0: the best grid point)."""

    @property
    def bounds(self) -> dict[str, tuple[float, float]]:
        """The bounds of the fitted parameters (unit of the parameter)."""
        return {k: BOUNDS[k] for k in self.free}


@dataclass(frozen=True)
class CalibrationPlan:
    """What :func:`~cosim.calibration.calibrate` fits, to what, from where, with how many runs and workers: the
    actuator stage (its parameters to the actuator targets, on runs that end at the disturbance), then the
    disturbance stage (its parameters to the disturbance targets, actuator fixed at the fit), then the analysis at
    the fit (Jacobian, profile and slice over the lag)."""

    actuator: StagePlan
    """Stage 1: :data:`~cosim.calibration.ACTUATOR_PARAMS` to :data:`~cosim.calibration.ACTUATOR_TARGETS`."""
    disturbance: StagePlan
    """Stage 2: :data:`~cosim.calibration.DISTURBANCE_PARAMS` to
    :data:`~cosim.calibration.DISTURBANCE_TARGETS`."""
    profile_lags: tuple[float, ...]
    """Actuator lags of the profile and of the slice, s (empty: neither)."""
    profile_maxfev: int
    """Nelder-Mead runs per profile point."""
    jacobian: bool
    """Compute the Jacobian and the sensitivity at the fit."""
    workers: int
    """Processes the closed-loop runs are spread over (1: all in this process)."""

    @property
    def held(self) -> dict[str, float]:
        """Every parameter held instead of fitted, with its value."""
        return {**self.actuator.held, **self.disturbance.held}

    @property
    def fitted(self) -> tuple[str, ...]:
        """Every parameter fitted, stage 1's then stage 2's."""
        return (*self.actuator.free, *self.disturbance.free)

    @property
    def bounds(self) -> dict[str, tuple[float, float]]:
        """The bounds of the fitted parameters (unit of the parameter)."""
        return {**self.actuator.bounds, **self.disturbance.bounds}

    @classmethod
    def for_scenario(
        cls,
        scenario: Scenario,
        *,
        grid: Mapping[str, Sequence[float]] | bool = True,
        maxfev: int = 200,
        maxfev_disturbance: int = 60,
        profile_lags: Sequence[float] = DEFAULT_PROFILE_LAGS,
        profile_maxfev: int = 12,
        jacobian: bool = True,
        fixed: Sequence[str] | Mapping[str, float] = ("dead_time_s",),
        workers: int | None = None,
    ) -> CalibrationPlan:
        """The plan of :func:`~cosim.calibration.calibrate` on ``scenario`` with these settings (its parameters,
        with the same defaults), checked.

        Raises
        ------
        ValueError
            Bad settings.
        ScenarioError
            The scenario lacks the set-point steps before a ``pump_H0`` disturbance.
        """
        counts = (("maxfev", maxfev), ("maxfev_disturbance", maxfev_disturbance), ("profile_maxfev", profile_maxfev))
        for name, v in counts:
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
        t_act, t_all = _stage_durations(scenario)
        own = current_parameters(scenario)
        held = _held(fixed, own)
        free_act = tuple(k for k in ACTUATOR_PARAMS if k not in held)
        free_dist = tuple(k for k in DISTURBANCE_PARAMS if k not in held)
        return cls(
            actuator=StagePlan(
                free=free_act,
                held={k: held[k] for k in ACTUATOR_PARAMS if k in held},
                targets=ACTUATOR_TARGETS,
                run="actuator",
                run_s=t_act,
                grid=_actuator_grid(grid, free_act, own),
                maxfev=maxfev,
            ),
            disturbance=StagePlan(
                free=free_dist,
                held={k: held[k] for k in DISTURBANCE_PARAMS if k in held},
                targets=DISTURBANCE_TARGETS,
                run="all",
                run_s=t_all,
                grid={k: v for k, v in DISTURBANCE_GRID.items() if k in free_dist},
                maxfev=maxfev_disturbance,
            ),
            profile_lags=lags,
            profile_maxfev=profile_maxfev,
            jacobian=jacobian,
            workers=workers,
        )


def _clipped(own: Mapping[str, float], name: str) -> float:
    """The scenario's own value of parameter ``name``, clipped into its bounds."""
    return min(max(own[name], BOUNDS[name][0]), BOUNDS[name][1])


def _held(fixed: Sequence[str] | Mapping[str, float], own: Mapping[str, float]) -> dict[str, float]:
    """The held parameters and their values: ``fixed`` names (at the scenario's own values ``own``) or name ->
    value."""
    if isinstance(fixed, Mapping):
        return _check_parameters(fixed)
    if isinstance(fixed, str) or not isinstance(fixed, Sequence):
        raise ValueError(f"fixed must be a sequence of parameter names or a mapping of name to value: got {fixed!r}")
    unknown = sorted(set(fixed) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"fixed names unknown parameter(s) {unknown}; valid names: {list(PARAM_NAMES)}")
    return _check_parameters({k: _clipped(own, k) for k in fixed})


def _actuator_grid(
    grid: Mapping[str, Sequence[float]] | bool, free: Sequence[str], own: Mapping[str, float]
) -> Mapping[str, Sequence[float]]:
    """Stage 1's start grid over the fitted actuator parameters ``free`` (see ``calibrate(grid=...)``)."""
    if grid is True:
        return {k: v for k, v in DEFAULT_GRID.items() if k in free}
    if grid is False:
        return {k: (_clipped(own, k),) for k in free}
    if isinstance(grid, Mapping):
        extra = sorted(set(grid) - set(free))
        if extra:
            raise ValueError(f"grid gives values for {extra}, which are not fitted actuator parameters {list(free)}")
        return grid
    raise ValueError(f"grid must be True, False or a mapping of parameter to values: got {grid!r}")
