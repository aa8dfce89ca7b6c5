"""Throughput of a well and a controller: how short a bit period, and how small a swing, still decodes.

The scenario's ``[throughput]`` table (:class:`cosim.wavecode.config.ThroughputSpec`) says what is sent: one
layer codes between two levels, a random 32-bit command (or a random message) per trial. A *trial*
(:func:`run_trial`) is a plain function of ``(scenario, controller, Ts, seed)`` (and optionally the swing):
the scenario with every set-point held at its initial value, the ground valve held, no disturbance, one frame
from ``t_s``, the plant starting at rest at the openings that give those set-points (on the plant, so no
start-up transient and no warm-up time), the run's seed ``seed`` (its anomalies and sensor noise: the
scenario's ``[anomalies]``, ``[wellhead]``), decoded from the wellhead recorder like any run
(:func:`cosim.wavecode.link.decode_run`). Trials are independent and deterministic, so they can be run in any
order, in a local process pool (:func:`search`, ``workers``) or distributed elsewhere, and give the same
numbers.

:func:`search` runs, per controller, K trials (seeds ``seed .. seed + K - 1``, the same messages and noise for
every controller and bit period) at every bit period of the ladder, and then, if the table asks, K trials at
``amplitude_Ts_s`` for every swing of its ladder (``high = low + swing``). Its figures
(:func:`summary_table`): the shortest bit period on the ladder at which all K frames decode *and* every longer
one does too (a user picking it can rely on the longer ones), the payload bits per minute there (the mean over
the K frames of payload bits over transmission time) and the line rate ``60 / Ts``; the symbol error rate and
the frame success at every rung (:func:`ladder_table`); and the smallest swing at which all K frames decode at
``amplitude_Ts_s`` (with every larger swing decoding too).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from controllers.factory import CONTROLLER_KINDS
from fmu_plant.linear import LinearModel
from fmu_plant.params import WellParams

from ..design import design_model, fusion_weights
from ..master import make_plant, run_controller
from ..scenario import Scenario, SetpointSchedule
from .config import ThroughputSpec
from .exceptions import WavecodeError
from .limits import steady_openings
from .link import decode_run, slot_guard_s
from .schedule import WaveCode

__all__ = [
    "ThroughputResult",
    "TrialResult",
    "amplitude_table",
    "ladder_table",
    "run_trial",
    "search",
    "summary_table",
    "trial_code",
    "trial_scenario",
]

_MESSAGE_TAG = 0x5450  # "TP": the stream of the trial messages, apart from the run's anomalies and sensors


def _spec(scenario: Scenario) -> ThroughputSpec:
    if not isinstance(scenario, Scenario):
        raise WavecodeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if scenario.throughput is None:
        raise WavecodeError(f"{scenario.source}: the scenario has no [throughput] table")
    return scenario.throughput


def _plant(scenario: Scenario) -> WellParams:
    """The scenario's plant parameters (a Scenario derives them from its well and mismatch)."""
    if scenario.plant is None:
        raise WavecodeError(f"{scenario.source}: the scenario has no plant parameters")
    return scenario.plant


def _check_trial_args(Ts_s: float, seed: int, swing: float | None) -> None:
    if isinstance(Ts_s, bool) or not isinstance(Ts_s, int | float) or not (math.isfinite(Ts_s) and Ts_s > 0):
        raise WavecodeError(f"Ts_s must be a finite number > 0 s, got {Ts_s!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise WavecodeError(f"seed must be an integer >= 0, got {seed!r}")
    if swing is not None and (
        isinstance(swing, bool) or not isinstance(swing, int | float) or not (math.isfinite(swing) and swing > 0)
    ):
        raise WavecodeError(f"swing must be a finite number > 0 m3/h or None, got {swing!r}")


def trial_code(scenario: Scenario, Ts_s: float, seed: int, swing: float | None = None) -> WaveCode:
    """The frame of the trial ``seed``: a random command (or message) of the ``[throughput]`` table at ``Ts_s``,
    between ``low`` and ``high`` (or ``low + swing``)."""
    tp = _spec(scenario)
    _check_trial_args(Ts_s, seed, swing)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _MESSAGE_TAG]))
    high = tp.high if swing is None else tp.low + float(swing)
    if tp.payload_bytes == 0:
        address, value = int(rng.integers(0, 256)), int(rng.integers(0, 65536))
        return WaveCode.from_command(
            address, value, tp.t_s, float(Ts_s), code=tp.code, preamble=tp.preamble, low=tp.low, high=high
        )
    payload = bytes(rng.integers(0, 256, tp.payload_bytes, dtype=np.uint8).tolist())
    return WaveCode.from_message(
        payload, tp.t_s, float(Ts_s), crc=tp.crc, code=tp.code, preamble=tp.preamble, low=tp.low, high=high
    )


def trial_scenario(scenario: Scenario, Ts_s: float, seed: int, swing: float | None = None) -> Scenario:
    """The scenario of one trial (see the module docstring); checked like any scenario (the code's limits)."""
    tp = _spec(scenario)
    code = trial_code(scenario, Ts_s, seed, swing)
    setpoints = tuple(
        SetpointSchedule(s.initial, (code,) if i + 1 == tp.layer else ()) for i, s in enumerate(scenario.setpoints)
    )
    r = np.array([s.initial for s in scenario.setpoints])
    st = steady_openings(_plant(scenario), r, scenario.ground_valve)
    openings = tuple(float(b) for b in np.clip(st.beta, 0.0, 1.0)) if st.reachable else scenario.initial_openings
    te = scenario.te_s
    duration = math.ceil((code.end_s + slot_guard_s(code)) / te - 1e-9) * te
    return scenario.replace(
        setpoints=setpoints,
        ground_valve_changes=(),
        disturbances=(),
        duration_s=duration,
        seed=int(seed),
        initial_openings=openings,
    )


@dataclass(frozen=True)
class TrialResult:
    """One trial: what was decoded and its figures (deterministic: no wall-clock time)."""

    controller: str
    Ts_s: float
    swing: float
    """Peak-to-peak swing of the code, m^3/h."""
    seed: int
    verdict: str
    ok: bool
    symbol_errors: int
    n_bits: int
    """Reference bits after the preamble."""
    ser: float
    snr_symbol_db: float
    transmission_time_s: float
    bits_per_min: float
    """Payload bits per minute of the decoded frame (0 if not decoded)."""
    valve_travel_per_bit: float
    nrmse: float
    """Square-wave fidelity of the coding layer's flow (normalised RMS error)."""
    overshoot_pct: float


def run_trial(
    scenario: Scenario,
    controller: str,
    Ts_s: float,
    seed: int,
    swing: float | None = None,
    weights: Sequence[float] | None = None,
    fmu=None,
) -> TrialResult:
    """Run and decode one trial (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        With a ``[throughput]`` table.
    controller : str
        "pid", "mpc", "cascade" or "fusion".
    Ts_s : float
        Bit period, s.
    seed : int
        The trial's seed (its message, anomalies and sensor noise).
    swing : float, optional
        Peak-to-peak swing, m^3/h (default: ``high - low`` of the table).
    weights : sequence of float, optional
        Fusion weights (default: the scenario's, computed here if it says "optimal": pass them when running
        many trials).
    fmu : path, optional
        The plant FMU (default: the plant in-process).
    """
    tp = _spec(scenario)
    sc = trial_scenario(scenario, Ts_s, seed, swing)
    plant = make_plant(sc, fmu)
    try:
        model = _design_model(sc)
        run = run_controller(sc, controller, plant, model, weights=None if weights is None else list(weights))
    finally:
        plant.close()
    [link] = decode_run(sc, run.table, controller)
    row = link.row()
    return TrialResult(
        controller=controller,
        Ts_s=float(Ts_s),
        swing=float(swing) if swing is not None else tp.high - tp.low,
        seed=int(seed),
        verdict=str(row["verdict"]),
        ok=bool(row["frame_ok"]),
        symbol_errors=int(row["symbol_errors"]),
        n_bits=int(link.result.n_reference_bits),
        ser=float(row["ser"]),
        snr_symbol_db=float(row["snr_symbol_db"]),
        transmission_time_s=float(row["transmission_time_s"]),
        bits_per_min=float(row["bits_per_min"]),
        valve_travel_per_bit=float(row["valve_travel_per_bit"]),
        nrmse=float(row["nrmse"]),
        overshoot_pct=float(row["overshoot_pct"]),
    )


_MODELS: dict[tuple, LinearModel] = {}


def _design_model(scenario: Scenario) -> LinearModel:
    """The design model of a trial, built once per process: every trial of a scenario has the same one (it
    depends on the design well, its openings, the ground valve and te_s only, :func:`cosim.design.design_model`),
    and building it costs about as much as running a short trial."""
    key = (scenario.well, scenario.ground_valve, scenario.te_s)
    if key not in _MODELS:
        if len(_MODELS) >= 8:
            _MODELS.clear()
        _MODELS[key] = design_model(scenario)
    return _MODELS[key]


#: One trial as a picklable task: (scenario, controller, Ts_s, seed, swing, fusion weights).
_Task = tuple[Scenario, str, float, int, float | None, Sequence[float] | None]


def _trial_task(args: _Task) -> TrialResult:
    scenario, controller, Ts_s, seed, swing, weights = args
    return run_trial(scenario, controller, Ts_s, seed, swing, weights)


@dataclass(frozen=True)
class ThroughputResult:
    """Every trial of a search, in task order (controller, then bit period or swing, then seed)."""

    scenario: str
    controllers: tuple[str, ...]
    trials: tuple[TrialResult, ...]
    """The bit-period ladder's trials (at the table's swing)."""
    amplitude_trials: tuple[TrialResult, ...]
    """The swing ladder's trials at ``amplitude_Ts_s`` (empty without an amplitude search)."""
    frames: int
    weights: tuple[float, ...] | None
    """Fusion weights used (None without a fusion)."""

    def trials_frame(self) -> pd.DataFrame:
        """All trials as a table (``search`` = "Ts" or "swing")."""
        rows = [{"search": "Ts", **asdict(t)} for t in self.trials]
        rows += [{"search": "swing", **asdict(t)} for t in self.amplitude_trials]
        return pd.DataFrame(rows)


def search(
    scenario: Scenario,
    controllers: Sequence[str] | None = None,
    *,
    workers: int = 1,
    weights: Sequence[float] | None = None,
    amplitude: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> ThroughputResult:
    """The throughput search of ``scenario`` (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        With a ``[throughput]`` table.
    controllers : sequence of str, optional
        Default: the scenario's ``controllers.run``.
    workers : int
        Processes running trials at once (1: in this process). The results do not depend on it.
    weights : sequence of float, optional
        Fusion weights (default: the scenario's; the optimal ones are computed once here).
    amplitude : bool
        Run the smallest-swing search too (if the table has one).
    progress : callable, optional
        Called with (trials done, trials in all) after every trial.
    """
    tp = _spec(scenario)
    kinds = tuple(controllers or scenario.controllers)
    bad = [k for k in kinds if k not in CONTROLLER_KINDS]
    if bad or not kinds:
        raise WavecodeError(f"controllers must be a non-empty list of {list(CONTROLLER_KINDS)}, got {list(kinds)}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise WavecodeError(f"workers must be an integer >= 1, got {workers!r}")
    w = None
    if "fusion" in kinds:
        w = fusion_weights(scenario, weights).weights
    seeds = [scenario.seed + k for k in range(tp.frames)]
    tasks: list[_Task] = [
        (scenario, kind, Ts, s, None, w if kind == "fusion" else None)
        for kind in kinds
        for Ts in tp.Ts_s
        for s in seeds
    ]
    n_ladder = len(tasks)
    if amplitude and tp.amplitude_Ts_s is not None:
        tasks += [
            (scenario, kind, tp.amplitude_Ts_s, s, sw, w if kind == "fusion" else None)
            for kind in kinds
            for sw in tp.swings
            for s in seeds
        ]
    results: list[TrialResult] = []
    if workers == 1:
        for task in tasks:
            results.append(_trial_task(task))
            if progress is not None:
                progress(len(results), len(tasks))
    else:
        from ..workers import pool_initializer  # workers that end with this process

        initializer, initargs = pool_initializer()
        with ProcessPoolExecutor(
            max_workers=min(workers, os.cpu_count() or 1, len(tasks)), initializer=initializer, initargs=initargs
        ) as pool:
            for res in pool.map(_trial_task, tasks, chunksize=1):
                results.append(res)
                if progress is not None:
                    progress(len(results), len(tasks))
    return ThroughputResult(
        scenario=scenario.name,
        controllers=kinds,
        trials=tuple(results[:n_ladder]),
        amplitude_trials=tuple(results[n_ladder:]),
        frames=tp.frames,
        weights=None if w is None else tuple(float(x) for x in w),
    )


def ladder_table(result: ThroughputResult, key: str = "Ts_s") -> pd.DataFrame:
    """Per controller and rung (``key`` "Ts_s" or "swing"): frames decoded, frame success, symbol error rate
    (over all K frames, undecided bits counted as errors) and the mean payload bits per minute."""
    trials = result.trials if key == "Ts_s" else result.amplitude_trials
    df = pd.DataFrame([asdict(t) for t in trials])
    if df.empty:
        return df
    g = df.groupby(["controller", key], sort=False)
    out = pd.DataFrame(
        {
            "frames": g.size(),
            "frames_ok": g["ok"].sum(),
            "frame_success": g["ok"].mean(),
            "ser": g["symbol_errors"].sum() / g["n_bits"].sum(),
            "bits_per_min": g["bits_per_min"].mean(),
            "valve_travel_per_bit": g["valve_travel_per_bit"].mean(),
            "nrmse": g["nrmse"].mean(),
        }
    ).reset_index()
    return out


def _smallest_reliable(rungs: pd.DataFrame, key: str) -> float:
    """The smallest rung value such that it and every larger one decoded all frames (NaN if the largest did
    not)."""
    best = math.nan
    for _, row in rungs.sort_values(key, ascending=False).iterrows():
        if row["frames_ok"] < row["frames"]:
            break
        best = float(row[key])
    return best


def summary_table(result: ThroughputResult) -> pd.DataFrame:
    """One row per controller: the shortest reliable bit period, its payload bits per minute and line rate, the
    symbol error rate and valve travel per bit there, and the smallest reliable swing at ``amplitude_Ts_s``."""
    ladder = ladder_table(result, "Ts_s")
    amp = ladder_table(result, "swing")
    rows = []
    for kind in result.controllers:
        rungs = ladder[ladder["controller"] == kind]
        ts = _smallest_reliable(rungs, "Ts_s")
        at = rungs[rungs["Ts_s"] == ts]
        row = {
            "controller": kind,
            "Ts_min_s": ts,
            "bits_per_min": float(at["bits_per_min"].iloc[0]) if len(at) else 0.0,
            "line_rate_bits_per_min": 60.0 / ts if math.isfinite(ts) else 0.0,
            "ser_at_Ts_min": float(at["ser"].iloc[0]) if len(at) else math.nan,
            "valve_travel_per_bit": float(at["valve_travel_per_bit"].iloc[0]) if len(at) else math.nan,
            "frames_ok": int(rungs["frames_ok"].sum()),
            "frames": int(rungs["frames"].sum()),
        }
        if not amp.empty:
            row["swing_min_m3h"] = _smallest_reliable(amp[amp["controller"] == kind], "swing")
        rows.append(row)
    return pd.DataFrame(rows)


def amplitude_table(result: ThroughputResult) -> pd.DataFrame:
    """:func:`ladder_table` of the swing ladder."""
    return ladder_table(result, "swing")
