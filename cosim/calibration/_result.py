"""What :func:`cosim.calibration.calibrate` returns: :class:`CalibrationResult` and its profile points."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["CalibrationResult", "ProfilePoint"]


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
    """What :func:`~cosim.calibration.calibrate` found. Every float is in the unit of its name."""

    parameters: dict[str, float]
    """The fit, by :data:`~cosim.calibration.PARAM_NAMES` (the held ones included)."""
    fixed: tuple[str, ...]
    """The parameters held, not fitted."""
    well_actuator: dict[str, float]
    """The fit in the well file's [actuator] keys: mass_s2, friction_s, stiffness, dead_time_s."""
    actuator: dict[str, Any]
    """:func:`~cosim.calibration.actuator_properties` of the fitted actuator."""
    targets: dict[str, float]
    """The paper's PID row (the targets), plus its sum_Lu (not fitted)."""
    achieved: dict[str, float]
    """Our PID row at the fit (:func:`~cosim.calibration.pid_row`, stage "all"), plus sum_Lu of the full scenario
    run."""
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
    """``sensitivity[target][parameter]``: change of a fitted parameter (its unit) that a +10 % change of the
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
