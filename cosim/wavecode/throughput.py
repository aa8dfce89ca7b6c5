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

*What is searched* (:func:`configurations`): the table's own sender (``layer`` between ``low`` and ``high``,
every other layer at its initial set-point) and, with ``scenario_frames = true`` (the default), every frame of
the scenario meant to be decoded (:attr:`cosim.wavecode.link.Transmission.demonstration` is false): for an
upload its layers, their levels and directions, for a download the ground valve's levels (decoded downhole from
the gauge's pressure), the line code, the preamble and the frame layout, every layer held at its set-point at
the frame's start. A frame's own bit period is added to its ladder, so that the search says
whether the frame as shipped is reliable (:func:`summary_table`, ``vouched``).

*What is sent* per rung: K random payloads (seeds ``seed .. seed + K - 1``) and, with ``worst_case = true``
(the default), the worst-case bit patterns of :data:`WORST_CASE` (long runs of equal bits for NRZ's drifting
threshold, alternating bits for the channel's lag), each with its own noise seed. A rung's frame error rate
comes with its two-sided 95 % Clopper-Pearson interval (:func:`clopper_pearson`); with no failure in ``n``
frames the upper bound is ``1 - 0.025^(1/n)`` (0.31 for 10 frames, 0.21 for 16).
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
from .link import MESSAGE_CHUNK_BYTES, Transmission, decode_run, slot_guard_s, transmissions
from .protocol import COMMAND_FORMAT, FrameFormat, Protocol, bits_to_bytes, build_frame, command_frame
from .schedule import WaveCode

__all__ = [
    "WORST_CASE",
    "Configuration",
    "Sender",
    "ThroughputResult",
    "TrialResult",
    "amplitude_table",
    "clopper_pearson",
    "configurations",
    "group_delivery_time_s",
    "ladder_table",
    "plan_tasks",
    "run_trial",
    "search",
    "summary_table",
    "trial_code",
    "trial_codes",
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


def _pattern_bits(name: str, n_bits: int) -> tuple[int, ...]:
    half = n_bits // 2
    return {
        "zeros": (0,) * n_bits,
        "ones": (1,) * n_bits,
        "alternating": (1, 0) * half + (1,) * (n_bits % 2),
        "alternating_inverse": (0, 1) * half + (0,) * (n_bits % 2),
        "run_zeros_ones": (0,) * half + (1,) * (n_bits - half),
        "run_ones_zeros": (1,) * half + (0,) * (n_bits - half),
    }[name]


WORST_CASE = ("zeros", "ones", "alternating", "alternating_inverse", "run_zeros_ones", "run_ones_zeros")
"""The worst-case payload patterns of a search: every payload bit 0, every bit 1, alternating from 1 and from
0, and half the bits 0 then the other half 1 and the reverse (the longest runs a payload can hold). The CRC
that follows is the frame's own."""


@dataclass(frozen=True)
class Sender:
    """One sender of a searched configuration: a layer coding between ``low`` and ``high`` (m^3/h), or the
    ground valve (``layer`` None, openings), inverted or not."""

    layer: int | None
    """The coding layer, 1-based (None: the ground valve)."""
    low: float
    """The low level: m^3/h for a layer, an opening for the ground valve."""
    high: float
    """The high level, in the same unit."""
    invert: bool = False
    """Send the inverted chips (a layer sending against another)."""


@dataclass(frozen=True)
class Configuration:
    """What one search sends (see the module docstring): the coding layers, the held set-points, the frame."""

    name: str
    """``"[throughput] layer 3"`` or the scenario frame's name (``"layers 1+3 at 400 s"``)."""
    senders: tuple[Sender, ...]
    """Who sends the frame: the coding layers (or the ground valve)."""
    setpoints: tuple[float, ...]
    """Every layer's set-point outside the code (held), m^3/h."""
    ground_valve: float
    """The ground valve's opening outside the code, fraction 0..1."""
    code: str
    """Line code."""
    preamble: str | tuple[int, ...]
    """The preamble's name or its bits."""
    payload_bytes: int
    """0: a 32-bit command's layout (24 payload bits, CRC-8); n: an n-byte message frame with ``crc``."""
    crc: str
    """The CRC of a message frame (a name of :mod:`cosim.wavecode.crc`)."""
    Ts_s: tuple[float, ...]
    """The ladder of bit periods, longest first."""
    frame_Ts_s: float | None = None
    """The bit period the scenario's frame runs at (None: the table's own configuration)."""

    @property
    def swing(self) -> float:
        """Peak-to-peak swing of the first sender, m^3/h."""
        return self.senders[0].high - self.senders[0].low


def _table_configuration(scenario: Scenario, tp: ThroughputSpec) -> Configuration:
    r = tuple(float(s.initial) for s in scenario.setpoints)
    return Configuration(
        f"[throughput] layer {tp.layer}",
        (Sender(tp.layer, tp.low, tp.high),),
        r,
        scenario.ground_valve,
        tp.code,
        tp.preamble,
        tp.payload_bytes,
        tp.crc,
        tp.Ts_s,
    )


def _frame_configuration(scenario: Scenario, tr: Transmission, ladder: tuple[float, ...]) -> Configuration:
    code = tr.code
    r, beta0 = scenario.operating_point(code.t_s, tr.sites)
    senders = []
    for site in tr.sites:
        layer = site.layer
        before = float(beta0) if layer is None else float(r[layer - 1])
        lo, hi = site.code.levels(before)
        senders.append(Sender(layer, lo, hi, site.code.invert))
    fmt = code.protocol.format
    command = fmt.payload_bytes == COMMAND_FORMAT.payload_bytes and fmt.crc == COMMAND_FORMAT.crc
    n = 0 if command else len(code.frame.payload)
    crc = "crc8" if command else fmt.crc
    return Configuration(
        tr.name,
        tuple(senders),
        tuple(float(x) for x in r),
        float(beta0),
        code.protocol.code,
        fmt.preamble,
        n,
        crc,
        tuple(sorted({*ladder, code.Ts_s}, reverse=True)),
        code.Ts_s,
    )


def configurations(scenario: Scenario) -> tuple[Configuration, ...]:
    """The configurations the search of ``scenario`` covers (see the module docstring): the table's own, then
    each frame meant to be decoded (uploads and downloads), in time order (a frame equal to one before it in
    everything but its start is searched once, under the first one's name).

    Parameters
    ----------
    scenario : Scenario
        A scenario with a ``[throughput]`` table.
    """
    tp = _spec(scenario)
    out = [_table_configuration(scenario, tp)]
    if tp.scenario_frames:
        seen = set()
        for tr in transmissions(scenario):
            if tr.demonstration:
                continue
            c = _frame_configuration(scenario, tr, tp.Ts_s)
            key = (c.senders, c.setpoints, c.ground_valve, c.code, c.preamble, c.payload_bytes, c.crc, c.Ts_s)
            if key not in seen:
                seen.add(key)
                out.append(c)
    return tuple(out)


def _check_trial_args(Ts_s: float, seed: int, swing: float | None, pattern: str | None = None) -> None:
    if isinstance(Ts_s, bool) or not isinstance(Ts_s, int | float) or not (math.isfinite(Ts_s) and Ts_s > 0):
        raise WavecodeError(f"Ts_s must be a finite number > 0 s, got {Ts_s!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise WavecodeError(f"seed must be an integer >= 0, got {seed!r}")
    if swing is not None and (
        isinstance(swing, bool) or not isinstance(swing, int | float) or not (math.isfinite(swing) and swing > 0)
    ):
        raise WavecodeError(f"swing must be a finite number > 0 m3/h or None, got {swing!r}")
    if pattern is not None and pattern not in WORST_CASE:
        raise WavecodeError(f"pattern must be None (a random payload) or one of {list(WORST_CASE)}, got {pattern!r}")


def _payload(config: Configuration, seed: int, pattern: str | None) -> bytes:
    n = config.payload_bytes or COMMAND_FORMAT.payload_bytes or 3
    if pattern is not None:
        return bits_to_bytes(_pattern_bits(pattern, 8 * n))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _MESSAGE_TAG]))
    if config.payload_bytes == 0:
        address, value = int(rng.integers(0, 256)), int(rng.integers(0, 65536))
        return bytes([address]) + value.to_bytes(2, "big")
    return bytes(rng.integers(0, 256, n, dtype=np.uint8).tolist())


def trial_codes(
    scenario: Scenario,
    Ts_s: float,
    seed: int,
    swing: float | None = None,
    config: Configuration | None = None,
    pattern: str | None = None,
) -> dict[int | None, WaveCode]:
    """The codes of one trial by layer (None: the ground valve): the payload of ``pattern`` (a name of
    :data:`WORST_CASE`) or, without one, a random command (or message) drawn from ``seed``, at ``Ts_s``, in the
    frame of ``config`` (default: the ``[throughput]`` table's own), sent by each of its senders; ``swing`` moves
    the first sender's high level to ``low + swing``.

    Parameters
    ----------
    scenario : Scenario
        A scenario with a ``[throughput]`` table.
    Ts_s : float
        Bit period, s.
    seed : int
        The trial's seed (its random payload and the run's noise).
    swing : float, optional
        Moves the first sender's high level to ``low + swing``.
    config : Configuration, optional
        The searched frame (default: the table's own configuration).
    pattern : str, optional
        A worst-case payload, a name of :data:`WORST_CASE` (default: a random one).
    """
    tp = _spec(scenario)
    _check_trial_args(Ts_s, seed, swing, pattern)
    cfg = config if config is not None else _table_configuration(scenario, tp)
    payload = _payload(cfg, seed, pattern)
    if cfg.payload_bytes == 0:
        frame = command_frame(payload[0], int.from_bytes(payload[1:], "big"), cfg.preamble)
    else:
        frame = build_frame(payload, FrameFormat(preamble=cfg.preamble, crc=cfg.crc))
    protocol = Protocol(float(Ts_s), cfg.code, frame.format)
    out = {}
    for k, snd in enumerate(cfg.senders):
        high = snd.low + float(swing) if (swing is not None and k == 0) else snd.high
        out[snd.layer] = WaveCode(tp.t_s, protocol, frame, snd.low, high, None, snd.invert)
    return out


def trial_code(
    scenario: Scenario,
    Ts_s: float,
    seed: int,
    swing: float | None = None,
    config: Configuration | None = None,
    pattern: str | None = None,
) -> WaveCode:
    """The frame of the trial ``seed`` as its first sender sends it (:func:`trial_codes`).

    Parameters
    ----------
    scenario : Scenario
        A scenario with a ``[throughput]`` table.
    Ts_s : float
        Bit period, s.
    seed : int
        The trial's seed (its random payload and the run's noise).
    swing : float, optional
        Moves the first sender's high level to ``low + swing``.
    config : Configuration, optional
        The searched frame (default: the table's own configuration).
    pattern : str, optional
        A worst-case payload, a name of :data:`WORST_CASE` (default: a random one).
    """
    return next(iter(trial_codes(scenario, Ts_s, seed, swing, config, pattern).values()))


def trial_scenario(
    scenario: Scenario,
    Ts_s: float,
    seed: int,
    swing: float | None = None,
    config: Configuration | None = None,
    pattern: str | None = None,
) -> Scenario:
    """The scenario of one trial (see the module docstring); checked like any scenario (the code's limits).

    Parameters
    ----------
    scenario : Scenario
        A scenario with a ``[throughput]`` table.
    Ts_s : float
        Bit period, s.
    seed : int
        The trial's seed (its random payload and the run's noise).
    swing : float, optional
        Moves the first sender's high level to ``low + swing``.
    config : Configuration, optional
        The searched frame (default: the table's own configuration).
    pattern : str, optional
        A worst-case payload, a name of :data:`WORST_CASE` (default: a random one).
    """
    tp = _spec(scenario)
    cfg = config if config is not None else _table_configuration(scenario, tp)
    codes = trial_codes(scenario, Ts_s, seed, swing, cfg, pattern)
    setpoints = tuple(
        SetpointSchedule(cfg.setpoints[i], (codes[i + 1],) if i + 1 in codes else ()) for i in range(len(cfg.setpoints))
    )
    gv_changes = (codes[None],) if None in codes else ()
    r = np.array(cfg.setpoints)
    st = steady_openings(_plant(scenario), r, cfg.ground_valve)
    openings = tuple(float(b) for b in np.clip(st.beta, 0.0, 1.0)) if st.reachable else scenario.initial_openings
    te = scenario.te_s
    end = max(c.end_s + slot_guard_s(c) for c in codes.values())
    duration = math.ceil(end / te - 1e-9) * te
    return scenario.replace(
        setpoints=setpoints,
        ground_valve=cfg.ground_valve,
        ground_valve_changes=gv_changes,
        disturbances=(),
        duration_s=duration,
        seed=int(seed),
        initial_openings=openings,
    )


@dataclass(frozen=True)
class TrialResult:
    """One trial: what was decoded and its figures (deterministic: no wall-clock time)."""

    controller: str
    """The trial's controller."""
    Ts_s: float
    """Bit period, s."""
    swing: float
    """Peak-to-peak swing of the code, m^3/h."""
    seed: int
    """The trial's seed (its random payload and noise)."""
    verdict: str
    """The decoder's verdict (a :class:`cosim.wavecode.decoder.Verdict` value)."""
    ok: bool
    """The frame was decoded with a valid CRC."""
    symbol_errors: int
    """Reference bits after the preamble decided wrong or not decided."""
    n_bits: int
    """Reference bits after the preamble."""
    ser: float
    """Symbol error rate: ``symbol_errors / n_bits``."""
    snr_symbol_db: float
    """SNR of one chip decision, dB."""
    transmission_time_s: float
    """First pulse to the last decided bit, s."""
    bits_per_min: float
    """Payload bits per minute of the decoded frame (0 if not decoded)."""
    valve_travel_per_bit: float
    """Sum of the nozzle commands' (or the ground valve's) travel per bit over the frame."""
    nrmse: float
    """Square-wave fidelity of the coding layers' flows (the largest normalised RMS error)."""
    overshoot_pct: float
    """The largest overshoot of the coding layers' flows at a transition, % of the step."""
    config: str = ""
    """Name of the searched configuration (:class:`Configuration`)."""
    payload: str = "random"
    """"random" (drawn from the seed) or the name of a worst-case pattern (:data:`WORST_CASE`)."""


def run_trial(
    scenario: Scenario,
    controller: str,
    Ts_s: float,
    seed: int,
    swing: float | None = None,
    weights: Sequence[float] | None = None,
    fmu=None,
    config: Configuration | None = None,
    pattern: str | None = None,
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
    config : Configuration, optional
        What is sent (default: the ``[throughput]`` table's own configuration).
    pattern : str, optional
        A worst-case payload (:data:`WORST_CASE`) instead of the random one of ``seed``.
    """
    tp = _spec(scenario)
    cfg = config if config is not None else _table_configuration(scenario, tp)
    sc = trial_scenario(scenario, Ts_s, seed, swing, cfg, pattern)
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
        swing=float(swing) if swing is not None else cfg.swing,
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
        config=cfg.name,
        payload=pattern or "random",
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


#: One trial as a picklable task: (scenario, controller, Ts_s, seed, swing, fusion weights, configuration,
#: worst-case pattern).
_Task = tuple[Scenario, str, float, int, float | None, Sequence[float] | None, Configuration, str | None]


def _trial_task(args: _Task) -> TrialResult:
    scenario, controller, Ts_s, seed, swing, weights, config, pattern = args
    return run_trial(scenario, controller, Ts_s, seed, swing, weights, config=config, pattern=pattern)


def _payloads(scenario: Scenario, tp: ThroughputSpec) -> list[tuple[int, str | None]]:
    """(seed, pattern) of every frame of a rung: K random payloads, then the worst-case patterns (each with a
    noise seed of its own, after the random ones)."""
    out: list[tuple[int, str | None]] = [(scenario.seed + k, None) for k in range(tp.frames)]
    if tp.worst_case:
        out += [(scenario.seed + tp.frames + j, name) for j, name in enumerate(WORST_CASE)]
    return out


def plan_tasks(scenario: Scenario, kinds: Sequence[str], w, amplitude: bool = True) -> tuple[list[_Task], int]:
    """Every trial of a search, and how many of them belong to the bit-period ladders.

    Parameters
    ----------
    scenario : Scenario
        A scenario with a ``[throughput]`` table.
    kinds : sequence of str
        The controllers.
    w : sequence of float or None
        Fusion weights (None: the scenario's).
    amplitude : bool
        Include the swing ladder.
    """
    tp = _spec(scenario)
    payloads = _payloads(scenario, tp)
    configs = configurations(scenario)
    tasks: list[_Task] = [
        (scenario, kind, Ts, s, None, w if kind == "fusion" else None, cfg, pat)
        for cfg in configs
        for kind in kinds
        for Ts in cfg.Ts_s
        for s, pat in payloads
    ]
    n_ladder = len(tasks)
    if amplitude and tp.amplitude_Ts_s is not None:
        tasks += [
            (scenario, kind, tp.amplitude_Ts_s, s, sw, w if kind == "fusion" else None, configs[0], pat)
            for kind in kinds
            for sw in tp.swings
            for s, pat in payloads
        ]
    return tasks, n_ladder


@dataclass(frozen=True)
class ThroughputResult:
    """Every trial of a search, in task order (controller, then bit period or swing, then seed)."""

    scenario: str
    """The searched scenario's name."""
    controllers: tuple[str, ...]
    """The controllers searched, in order."""
    trials: tuple[TrialResult, ...]
    """The bit-period ladder's trials (at the table's swing)."""
    amplitude_trials: tuple[TrialResult, ...]
    """The swing ladder's trials at ``amplitude_Ts_s`` (empty without an amplitude search)."""
    frames: int
    """K: random payloads per rung (the worst-case patterns come on top)."""
    weights: tuple[float, ...] | None
    """Fusion weights used (None without a fusion)."""
    configurations: tuple[Configuration, ...] = ()
    """What was searched (:func:`configurations`), the table's own first."""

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
    tasks, n_ladder = plan_tasks(scenario, kinds, w, amplitude)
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
        configurations=configurations(scenario),
    )


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The exact (Clopper-Pearson) two-sided interval of a proportion with ``k`` events in ``n`` trials: the
    quantiles ``B(a/2; k, n - k + 1)`` and ``B(1 - a/2; k + 1, n - k)`` of the beta distribution, ``a = 1 -
    confidence`` (what ``scipy.stats.binomtest(k, n).proportion_ci(method="exact")`` gives, from the lighter
    ``scipy.special``).

    Parameters
    ----------
    k : int
        Events.
    n : int
        Trials (>= 1).
    confidence : float
        Coverage of the interval, in (0, 1).
    """
    from scipy.special import betaincinv

    if isinstance(k, bool) or isinstance(n, bool) or n < 1 or not 0 <= k <= n:
        raise WavecodeError(f"need 0 <= k <= n and n >= 1, got k = {k!r}, n = {n!r}")
    if not 0.0 < confidence < 1.0:
        raise WavecodeError(f"confidence must be in (0, 1), got {confidence!r}")
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, a / 2))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1 - a / 2))
    return lo, hi


def _trials_df(result: ThroughputResult, key: str) -> pd.DataFrame:
    trials = result.trials if key == "Ts_s" else result.amplitude_trials
    return pd.DataFrame([asdict(t) for t in trials])


def ladder_table(result: ThroughputResult, key: str = "Ts_s") -> pd.DataFrame:
    """Per configuration, controller and rung (``key`` "Ts_s" or "swing"): frames sent (random and worst-case),
    frames decoded, frame success, the frame error rate ``fer`` with its 95 % Clopper-Pearson bounds, the
    worst-case frames decoded, the bit error rate ``ber`` (bit errors over all bits after the preamble of every
    frame, undecided bits counted as errors) and the mean payload bits per minute.

    Parameters
    ----------
    result : ThroughputResult
        :func:`search`.
    key : str
        The rung: "Ts_s" (the bit-period ladder) or "swing" (the swing ladder).
    """
    df = _trials_df(result, key)
    if df.empty:
        return df
    g = df.groupby(["config", "controller", key], sort=False)
    out = pd.DataFrame(
        {
            "frames": g.size(),
            "frames_ok": g["ok"].sum(),
            "frame_success": g["ok"].mean(),
            "worst_case": g["payload"].agg(lambda p: int((p != "random").sum())),
            "worst_case_ok": g.apply(lambda d: int(d.loc[d["payload"] != "random", "ok"].sum()), include_groups=False),
            "ber": g["symbol_errors"].sum() / g["n_bits"].sum(),
            "ser": g["symbol_errors"].sum() / g["n_bits"].sum(),
            "bits_per_min": g["bits_per_min"].mean(),
            "valve_travel_per_bit": g["valve_travel_per_bit"].mean(),
            "nrmse": g["nrmse"].mean(),
        }
    ).reset_index()
    bounds = [clopper_pearson(int(n - k), int(n)) for n, k in zip(out["frames"], out["frames_ok"], strict=True)]
    out.insert(6, "fer", 1.0 - out["frame_success"])
    out.insert(7, "fer_low95", [b[0] for b in bounds])
    out.insert(8, "fer_high95", [b[1] for b in bounds])
    return out


GROUP_BYTES = 3 * 2 * 2
"""One "group of layer data" of the field: 3 layers x (flow, pressure), 16-bit values, 12 bytes."""


def group_delivery_time_s(Ts_s: float, tx_time_s: float, n_bytes: int = GROUP_BYTES) -> float:
    """Time to deliver ``n_bytes`` of data in message frames (:data:`cosim.wavecode.link.MESSAGE_CHUNK_BYTES`
    per frame, the command's 45-bit layout) at the bit period ``Ts_s``, s: the frames sent one after another a
    slot guard apart, the last one done ``tx_time_s`` (first pulse to last decided bit, measured) after it
    starts. 12 bytes in 4 frames at 8 s: 3 (360 + 30) + 361 s = 0.43 h.

    Parameters
    ----------
    Ts_s : float
        Bit period, s.
    tx_time_s : float
        Measured transmission time of one frame, s.
    n_bytes : int
        Data bytes to deliver.
    """
    if not (math.isfinite(Ts_s) and Ts_s > 0 and math.isfinite(tx_time_s) and tx_time_s > 0):
        return math.nan
    n_frames = math.ceil(n_bytes / MESSAGE_CHUNK_BYTES)
    duration = COMMAND_FORMAT.n_bits(MESSAGE_CHUNK_BYTES) * Ts_s
    return (n_frames - 1) * (duration + slot_guard_s(Ts_s)) + tx_time_s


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
    """One row per configuration and controller: the shortest reliable bit period (every frame, random and
    worst-case, decoded there and at every longer rung), its payload bits per minute and line rate, the frame
    error rate's 95 % upper bound and the bit error rate there, the valve travel per bit; for a scenario's
    frame its bit period and ``vouched`` (it is at or above the shortest reliable one); for the table's own
    configuration the smallest reliable swing at ``amplitude_Ts_s``.

    Parameters
    ----------
    result : ThroughputResult
        :func:`search`.
    """
    ladder = ladder_table(result, "Ts_s")
    amp = ladder_table(result, "swing")
    frame_Ts = {c.name: c.frame_Ts_s for c in result.configurations}
    trials = _trials_df(result, "Ts_s")
    rows = []
    names = list(dict.fromkeys(ladder["config"])) if len(ladder) else []
    for name in names:
        for kind in result.controllers:
            rungs = ladder[(ladder["config"] == name) & (ladder["controller"] == kind)]
            ts = _smallest_reliable(rungs, "Ts_s")
            at = rungs[rungs["Ts_s"] == ts]
            fts = frame_Ts.get(name)
            row = {
                "config": name,
                "controller": kind,
                "Ts_min_s": ts,
                "bits_per_min": float(at["bits_per_min"].iloc[0]) if len(at) else 0.0,
                "line_rate_bits_per_min": 60.0 / ts if math.isfinite(ts) else 0.0,
                "frames_at_Ts_min": int(at["frames"].iloc[0]) if len(at) else 0,
                "fer_high95_at_Ts_min": float(at["fer_high95"].iloc[0]) if len(at) else math.nan,
                "ser_at_Ts_min": float(at["ser"].iloc[0]) if len(at) else math.nan,
                "valve_travel_per_bit": float(at["valve_travel_per_bit"].iloc[0]) if len(at) else math.nan,
                "frames_ok": int(rungs["frames_ok"].sum()),
                "frames": int(rungs["frames"].sum()),
                "frame_Ts_s": math.nan if fts is None else float(fts),
                "vouched": bool(fts is not None and math.isfinite(ts) and fts >= ts - 1e-9),
            }
            done = trials[
                (trials["config"] == name) & (trials["controller"] == kind) & (trials["Ts_s"] == ts) & trials["ok"]
            ]
            tx = float(done["transmission_time_s"].mean()) if len(done) else math.nan
            row["group_time_h"] = group_delivery_time_s(ts, tx) / 3600.0
            if not amp.empty:
                sub = amp[(amp["config"] == name) & (amp["controller"] == kind)]
                row["swing_min_m3h"] = _smallest_reliable(sub, "swing") if len(sub) else math.nan
            rows.append(row)
    return pd.DataFrame(rows)


def amplitude_table(result: ThroughputResult) -> pd.DataFrame:
    """:func:`ladder_table` of the swing ladder.

    Parameters
    ----------
    result : ThroughputResult
        :func:`search`.
    """
    return ladder_table(result, "swing")
