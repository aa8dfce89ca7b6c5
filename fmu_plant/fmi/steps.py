"""The check that a communication step continues the previous one (the sampled FMUs: controllers, set-points).

An FMU that keeps its own clock (the end of the last accepted step) answers an ``fmi2DoStep(t, h)`` whose
step is not a finite positive number, or whose communication point ``t`` is not where the previous step ended,
with fmi2Discard (:func:`step_refusal` gives the reason; :meth:`fmu_plant.fmi.guarded.GuardedSlave._continues`
logs it). Going back in time is restoring a saved FMU state.
"""

from __future__ import annotations

import math

__all__ = ["TIME_TOL", "step_refusal"]

#: fraction of the sampling period te: instants closer than ``TIME_TOL * te`` are the same instant
TIME_TOL = 1e-9


def step_refusal(t: float, h: float, t_end: float, tol: float) -> str:
    """Why ``fmi2DoStep(t, h)`` cannot follow a step that ended at ``t_end``; '' if it can.

    Parameters
    ----------
    t : float
        Communication point of the call, s.
    h : float
        Communication step size, s; must be finite and > 0.
    t_end : float
        Where the previous step ended (or the start time), s.
    tol : float
        Absolute tolerance on ``t``, s (with a relative tolerance of 1e-12).
    """
    if not (math.isfinite(h) and h > 0):
        return f"step size must be a finite number > 0 s, got {h!r}"
    if not math.isfinite(t) or not math.isclose(t, t_end, rel_tol=1e-12, abs_tol=tol):
        return (
            f"communication point t = {t!r} s does not continue the previous step, which "
            f"ended at {t_end!r} s (restore a saved state to go back in time)"
        )
    return ""
