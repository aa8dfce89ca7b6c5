"""Performance metrics of a closed-loop run: the paper's Table 3 and a per-step table next to it.

Pure functions on numpy arrays and on the results table of one run (no I/O, no plotting): the metrics of one
signal on plain arrays (:mod:`cosim.metrics._signals`: :func:`overshoot_pct`, :func:`settling_time`,
:func:`deviation_pct`, :func:`cumulative_control_change`, :func:`iae`, :func:`step_events`,
:func:`robust_sigma`) and the tables built from them on the results tables of runs
(:mod:`cosim.metrics._tables`: :func:`run_metrics`, :func:`table3`, :func:`step_metrics`, :func:`step_table`,
:func:`meter_noise_sigma`, :class:`Table3Spec`), all imported from here.

The results table
-----------------
One :class:`pandas.DataFrame` per run, one row per sample: ``time`` (s), and per loop ``i = 1..N``
(FMI-style 1-based names) ``r[i]`` set-point (m^3/h), ``q[i]`` true layer flow (m^3/h), ``u[i]`` applied
nozzle opening (fraction 0..1), plus ``H`` pump head (m). Optional: ``beta_act[i]`` stem position (fraction;
its first sample is the initial opening, the plant starts at rest), ``y_meas[i]`` the flow the controller
received (m^3/h) and ``anom.held`` (1 where a lost sample was replaced by the last one received). Other
columns are ignored. ``N`` is found from the ``r[i]`` columns.

Table 3 (:func:`run_metrics`, :func:`table3`): the paper's columns, as the paper defines them
------------------------------------------------------------------------------------------
All windows are half-open, ``t0 <= t < t1``, over the samples of the run; boundaries are compared with a
tolerance of 1e-9 of the smallest sample spacing so that times stored as ``t0 + k*te`` with rounding land
on the intended side.

``sigma_p`` (start-up overshoot, %)
    ``100 * max(0, max_k s*(y_k - y_target)) / |y_target - y_start|`` with ``s = sign(y_target - y_start)``
    (:func:`overshoot_pct`). For layer flow ``q[i]``: from the first sample to the loop's start-up end,
    ``y_start = q[i]`` and ``y_target = r[i]`` at the first sample. For the pump head ``H``: the window ends
    at the earliest start-up end over the loops, ``y_start`` is ``H`` at the first sample and ``y_target``
    is ``H`` at the last sample of that window.
``sigma_d`` (deviation after the disturbance, %)
    ``100 * max_k |y_k - y_ref| / |y_ref|`` over ``[disturbance_time, disturbance_end)``
    (:func:`deviation_pct`): ``y_ref = r[i]`` for ``q[i]``, ``y_ref`` = ``H`` at the last sample of the
    window for ``H``.
``t_s`` (settling time, s)
    The mean settling time of the set-point steps of all loops (the ``"set-point"`` rows of the per-step
    table below) that settle; ``t_s_settled`` of ``t_s_steps`` steps settled (NaN if none did).
``sum L_u`` (cumulative control change, opening fraction)
    ``sum_k sum_i |u_i[k] - u_i[k-1]|`` with ``u_i[-1]`` the initial opening, so the first move from the
    initial openings counts (:func:`cumulative_control_change`); ``Lu_first`` is that first move alone.
    The initial openings are an explicit argument or ``beta_act[i]`` at the first sample.
    ``Table3Spec(count_first_move=False)`` leaves the first move out (for comparison with earlier tables).
``IAE`` (m^3/h * s)
    ``integral |r - q| dt`` of the zero-order-hold (sample-and-hold) signals (:func:`iae`).

Per-step table (:func:`step_metrics`, :func:`step_table`)
------------------------------------------------------
One row per step of a loop: its start-up (``kind = "start-up"``, from the first flow ``q[i]`` to the first
set-point, skipped if they are equal) and every change of its set-point (``kind = "set-point"``; a wave-code
transition is one; changes on consecutive samples, a ramp, form one step from the value before to the value
after). The **window** of a step runs from the step to the next *event*: a set-point change of any loop,
the disturbance instant (``disturbance_time_s``), the end of the disturbance window (``disturbance_end_s``),
or the end of the run. In the window: ``overshoot_pct`` (:func:`overshoot_pct`, relative to the step),
``settling_time_s`` (:func:`settling_time`) with ``settled`` (False: outside the band at the end of the
window; the time is then NaN in the table and printed as "not settled") and ``IAE`` (:func:`iae`).

The settling band and measurement noise
    Half-width ``band = max(settling_band * |step|, noise_k * sigma_i)`` (m^3/h), judged on the true flow
    ``q[i]``. ``sigma_i`` is the flow meter's noise: given (``Table3Spec.noise_sigma``) or estimated from the
    run as the robust standard deviation ``1.4826 * median(|e - median(e)|)`` of ``e = y_meas[i] - q[i]``
    over the samples that were received fresh (``anom.held == 0``; lost samples carry an old value); 0 if
    the table has no ``y_meas[i]``. With ``noise_k = 2`` a flow counts as settled once it stays within what
    one meter reading can tell apart from the set-point (about 95 % for Gaussian noise). On a noise-free run
    ``y_meas = q`` and the band is exactly ``settling_band`` of the step. Why not the flow's own
    fluctuation at the end of the window: that estimate is contaminated by a response that has not settled
    yet, and it would widen the band of noise-free runs. The band (m^3/h and % of the step) and
    ``noise_sigma`` are columns of the table.

Choices that are ours (the paper does not state them)
-----------------------------------------------------
* The settling band: 2 % of the step size by default (:attr:`Table3Spec.settling_band`), widened to
  ``noise_k`` meter noise standard deviations under measurement noise (above).
* The aggregation over loops: the maximum for overshoots and deviations (``sigma_p_q``, ``sigma_d_q``),
  the mean over the settled set-point steps of all loops for the settling time (``t_s``; ``t_s_max`` is
  their maximum), the sum for ``IAE`` and ``sum_Lu``.
* ``sigma_d`` is level-relative: relative to the set-point (``q``) or to the settled head (``H``), not to
  a step size (a disturbance has none).
* The step size of a settling-time window is the set-point step ``|r_after - r_before|``.
* Table 3's start-up window (``sigma_p``) ends at the loop's own first set-point change or at the
  disturbance, whichever comes first (the paper: 'from 0 s until the output reaches the set value'); the
  start-up row of the per-step table ends at the next event of any loop, like every step window.
* A loop whose flow starts at its set-point has no start-up step: its ``sigma_p_q[i]`` is NaN (likewise
  ``sigma_p_H`` if the head does not move over the start-up window); a loop whose set-point is zero in the
  disturbance window has ``sigma_d_q[i]`` = NaN. Maxima skip NaN.
"""

from __future__ import annotations

from ._signals import (
    cumulative_control_change,
    deviation_pct,
    iae,
    overshoot_pct,
    robust_sigma,
    settling_time,
    step_events,
)
from ._tables import (
    STEP_COLUMNS,
    SUMMARY_COLUMNS,
    Table3Spec,
    meter_noise_sigma,
    run_metrics,
    step_metrics,
    step_table,
    table3,
)

__all__ = [
    "STEP_COLUMNS",
    "SUMMARY_COLUMNS",
    "Table3Spec",
    "cumulative_control_change",
    "deviation_pct",
    "iae",
    "meter_noise_sigma",
    "overshoot_pct",
    "robust_sigma",
    "run_metrics",
    "settling_time",
    "step_events",
    "step_metrics",
    "step_table",
    "table3",
]
