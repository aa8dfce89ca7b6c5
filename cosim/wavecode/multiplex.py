"""Two layers uploading different frames: orthogonal spreading (Walsh-Hadamard chips) against time slots.

*Time slots* (what the shipped scenarios do): layer A sends its frame, then layer B sends its own, a slot guard
(:func:`cosim.wavecode.link.slot_guard_s`) later; the wellhead decodes each in its slot with the scenario's
decoder (:func:`cosim.wavecode.link.decode_run`). Two 45-bit commands take ``2 * 45 Ts + guard``.

*Walsh-Hadamard spreading*: both layers send at once, each bit spread over the two chips of its layer's row of
the Hadamard matrix ``H2 = [[+1, +1], [+1, -1]]``. Layer A's bit ``b`` gives the chips ``(b, b)``, which is NRZ
at the bit period ``Ts``; layer B's gives ``(b, -b)``, which is Manchester at ``Ts`` (up to its sign
convention). The whole-well flow is the sum of both, and the wellhead separates them by correlating each bit's
samples with each row: the mean over the whole bit is A's chip (B spends half of every bit at each level, so its
contribution is the same for every bit), the difference of the bit's two halves is B's (A holds its level over
the bit). Two commands take ``45 Ts``, half the time of the slots at the same ``Ts``; the price is B's chip of
``Ts / 2`` against a channel whose stem alone lags 7 s, and any lag of A's steps leaking into B's halves (the
rows are orthogonal only for square chips). The correlator (:func:`despread`) takes the frames' start from the
schedule, finds each stream's channel delay from its preamble and decides each bit against the levels the
preamble shows.

The *joint receiver* (:func:`decide_joint`) undoes the lag instead of suffering it: it models each layer's
level as its chips through a first-order lag after a dead time, fits the lags, the dead time and the gains on
the preambles (which the receiver knows) and then decides bit by bit among the hypotheses for the next bits,
the earlier ones as decided (decision feedback). It decides a Walsh pair (``"walsh_joint"``) or each frame of
the time slots (``"slots_joint"``), so that the two schemes are compared with the same receiver too.

:func:`run_pair` is one closed-loop trial of either method, deterministic in ``(scenario, controller, Ts,
seed)``; ``benchmarks/wavecode_two_layers.py`` runs the comparison and prints it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..master import make_plant, run_controller
from ..scenario import Scenario, SetpointSchedule
from .exceptions import WavecodeError
from .limits import steady_openings
from .link import _signal, decode_run, slot_guard_s
from .protocol import COMMAND_FORMAT, parse_body
from .schedule import WaveCode

__all__ = [
    "METHODS",
    "WALSH_2",
    "DespreadResult",
    "PairResult",
    "decide_joint",
    "despread",
    "despread_joint",
    "pair_codes",
    "run_pair",
]

WALSH_2 = ((1, 1), (1, -1))
"""The rows of the 2 x 2 Hadamard matrix: layer A's chips per bit, layer B's."""

METHODS = ("walsh", "walsh_joint", "slots", "slots_joint")
"""The Walsh pair decided by per-bit correlation (:func:`despread`), the same pair decided jointly against a model
of the layers' lags (:func:`despread_joint`); time slots decided by the scenario's decoder, and each slot's frame
decided against the same model (:func:`decide_joint` with one code)."""

_TAG = 0x5748  # "WH": the stream of the pair's payloads


@dataclass(frozen=True)
class DespreadResult:
    """One stream of a Walsh-spread pair, despread and decided."""

    bits: tuple[int, ...]
    """Every decided bit, preamble included."""
    payload: bytes | None
    """The payload when the CRC matched."""
    delay_s: float
    """Channel delay found from the preamble, s."""
    errors: int
    """Bits after the preamble that differ from the frame sent."""

    @property
    def ok(self) -> bool:
        return self.payload is not None


def _bit_stats(t, y, t0: float, Ts: float, n: int, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Per bit: the mean over the whole bit (row +,+) and first half minus second half (row +,-)."""
    k = np.floor((t - t0 - d) / (0.5 * Ts) + 1e-9).astype(np.int64)  # half-bit index
    inside = (k >= 0) & (k < 2 * n)
    sums = np.bincount(k[inside], weights=y[inside], minlength=2 * n)
    counts = np.bincount(k[inside], minlength=2 * n)
    with np.errstate(invalid="ignore", divide="ignore"):
        half = sums / counts
    half = np.where(counts > 0, half, np.nan)
    first, second = half[0::2], half[1::2]
    return 0.5 * (first + second), first - second


def despread(t, y, code: WaveCode, row: int, delays: Sequence[float] | None = None) -> DespreadResult:
    """Decide the frame of ``code`` (its start and bit period known from the schedule) from the signal ``(t,
    y)`` by correlating each bit with the Walsh row ``row`` (0: ``(+, +)``, 1: ``(+, -)``; see the module
    docstring). The delay is the one of ``delays`` (default: 0 to ``Ts / 2`` in steps of ``Ts / 40``; a longer
    one would slide the other row's steps into this one's halves) at which the preamble's ones and zeros stand
    farthest apart against their own spread; a bit is decided against the midpoint of the levels the preamble's
    ones and zeros show (which also gives the polarity).

    Parameters
    ----------
    t : array_like
        Sample times, s.
    y : array_like
        The received signal (the whole-well flow), m^3/h.
    code : WaveCode
        The frame (its start and bit period known from the schedule).
    row : int
        The Walsh row: 0 ``(+, +)`` or 1 ``(+, -)``.
    delays : sequence of float, optional
        Delays tried, s (default: see above).
    """
    if row not in (0, 1):
        raise WavecodeError(f"row must be 0 or 1, got {row!r}")
    t, y = np.asarray(t, float), np.asarray(y, float)
    Ts, n = code.Ts_s, code.n_bits
    pre = np.asarray(code.frame.format.preamble_bits, dtype=bool)
    grid = np.arange(0.0, 0.5 * Ts + 1e-9, Ts / 40.0) if delays is None else np.asarray(delays, float)
    best = None
    for d in grid:
        stats = _bit_stats(t, y, code.t_s, Ts, n, float(d))[row]
        p = stats[: pre.size]
        if not np.isfinite(p).all():
            continue
        sep = p[pre].mean() - p[~pre].mean()
        spread = math.sqrt(0.5 * (p[pre].var() + p[~pre].var()))
        score = abs(sep) / (spread + 1e-6 * (abs(sep) + 1e-12))  # the preamble's levels apart, in their spread
        if best is None or score > best[0]:
            best = (score, sep, float(d), stats)
    if best is None:
        return DespreadResult((), None, math.nan, n - pre.size)
    _, sep, d, stats = best
    p = stats[: pre.size]
    mid = 0.5 * (p[pre].mean() + p[~pre].mean())
    bits = tuple(int(((s - mid) * sep) > 0) if np.isfinite(s) else 0 for s in stats)
    body = bits[pre.size :]
    sent = code.bits[pre.size :]
    errors = sum(int(a != b) for a, b in zip(body, sent, strict=True))
    fmt = code.frame.format
    payload, received, computed = parse_body(body, fmt)
    ok = received == computed and tuple(bits[: pre.size]) == tuple(int(b) for b in pre)
    return DespreadResult(bits, payload if ok else None, d, errors)


def _lagged(t, code: WaveCode, tau: float, d: float) -> np.ndarray:
    """The chips of ``code`` (0/1, before ``invert``; 0 outside the frame) through a first-order lag ``tau`` (s)
    after a dead time ``d`` (s), at the times ``t`` (simulated on a 0.5 s grid)."""
    dt = 0.5
    grid = np.arange(code.t_s - dt, float(t[-1]) + dt, dt)
    k = np.floor((grid - d - code.t_s) / code.chip_s + 1e-9).astype(np.int64)
    chips = np.asarray(code.chips, dtype=float)
    u = np.where((k >= 0) & (k < chips.size), chips[np.clip(k, 0, chips.size - 1)], 0.0)
    a = math.exp(-dt / tau)
    from scipy.signal import lfilter

    y = lfilter([0.0, 1.0 - a], [1.0, -a], u)  # exact for chips held over each step (zero-order hold)
    return np.interp(t, grid, y, left=0.0)


_TAUS = (2.0, 4.0, 6.0, 8.0, 11.0, 15.0)
"""Time constants the joint receiver tries for each layer's lag, s."""


def decide_joint(t, y, codes: Sequence[WaveCode], taus: Sequence[float] = _TAUS) -> tuple[DespreadResult, ...]:
    """Decide one frame, or two sent at once from the same instant, jointly against a model of the channel:
    each code's level is modelled as its chips through a first-order lag after a dead time (``y = c + sum_j g_j
    lag_j(chips_j)``; the lags, the common dead time and the gains fitted by least squares on the preambles,
    which the receiver knows), then bit by bit the hypotheses for the next bits (2 for one frame, 4 for a pair)
    are compared against the samples of that bit, the earlier bits as decided (decision feedback).

    Parameters
    ----------
    t : array_like
        Sample times, s.
    y : array_like
        The received signal (the whole-well flow), m^3/h.
    codes : sequence of WaveCode
        One code, or the two sent at once (their schedules known).
    taus : sequence of float
        The lag time constants tried for each code, s.
    """
    t, y = np.asarray(t, float), np.asarray(y, float)
    codes = list(codes)
    if not 1 <= len(codes) <= 2:
        raise WavecodeError(f"codes must hold one or two codes, got {len(codes)}")
    c0 = codes[0]
    if any(c.t_s != c0.t_s or c.Ts_s != c0.Ts_s or c.n_bits != c0.n_bits for c in codes):
        raise WavecodeError("codes decided together must start together with the same bit period and length")
    Ts, n, t0 = c0.Ts_s, c0.n_bits, c0.t_s
    npre = len(c0.frame.format.preamble_bits)
    m = len(codes)

    def lags(bits, tau_d, at):
        return [_lagged(at, _with_bits(c, b), tau, d) for c, b, (tau, d) in zip(codes, bits, tau_d, strict=True)]

    pres = [c.bits[:npre] + (0,) * (n - npre) for c in codes]
    win = (t >= t0) & (t < t0 + npre * Ts)
    if not win.any():
        raise WavecodeError("no samples over the preambles")
    best = None
    for d in np.arange(0.0, 0.5 * Ts + 1e-9, 1.0):
        xs = [
            {tau: _lagged(t[win], _with_bits(c, p), tau, float(d)) for tau in taus}
            for c, p in zip(codes, pres, strict=True)
        ]
        for combo in itertools.product(taus, repeat=m):
            X = np.column_stack([np.ones(win.sum()), *(xs[j][combo[j]] for j in range(m))])
            coef, *_ = np.linalg.lstsq(X, y[win], rcond=None)
            sse = float(((X @ coef - y[win]) ** 2).sum())
            if best is None or sse < best[0]:
                best = (sse, combo, float(d), coef)
    assert best is not None  # the grid is never empty
    _, combo, d, coef = best
    tau_d = [(tau, d) for tau in combo]
    decided = [list(c.bits[:npre]) for c in codes]
    for k in range(npre, n):
        w = (t >= t0 + k * Ts + d) & (t < t0 + (k + 1) * Ts + d)
        if not w.any():  # no sample of this bit (lost): left undecided, as 0
            for bits in decided:
                bits.append(0)
            continue
        scores = []
        for hyp in itertools.product((0, 1), repeat=m):
            trial = [tuple(bits) + (h,) + (0,) * (n - k - 1) for bits, h in zip(decided, hyp, strict=True)]
            model = coef[0] + sum(g * x for g, x in zip(coef[1:], lags(trial, tau_d, t[w]), strict=True))
            scores.append((float(((model - y[w]) ** 2).sum()), hyp))
        _, hyp = min(scores)
        for bits, h in zip(decided, hyp, strict=True):
            bits.append(h)
    out = []
    for code, bits in zip(codes, decided, strict=True):
        body = tuple(bits[npre:])
        errors = sum(int(x != z) for x, z in zip(body, code.bits[npre:], strict=True))
        payload, received, computed = parse_body(body, code.frame.format)
        out.append(DespreadResult(tuple(bits), payload if received == computed else None, d, errors))
    return tuple(out)


def despread_joint(t, y, a: WaveCode, b: WaveCode) -> tuple[DespreadResult, DespreadResult]:
    """The Walsh pair ``a`` (row ``(+, +)``) and ``b`` (row ``(+, -)``) decided jointly (:func:`decide_joint`).

    Parameters
    ----------
    t : array_like
        Sample times, s.
    y : array_like
        The received signal (the whole-well flow), m^3/h.
    a, b : WaveCode
        The two codes, rows ``(+, +)`` and ``(+, -)``.
    """
    ra, rb = decide_joint(t, y, [a, b])
    return ra, rb


def _with_bits(code: WaveCode, bits: Sequence[int]) -> WaveCode:
    """``code`` with its chips made of ``bits`` (the line code of ``code``; no CRC check: a hypothesis)."""
    from .protocol import line_encode

    chips = tuple(int(c) for c in line_encode(bits, code.protocol.code))
    out = dataclasses.replace(code)
    object.__setattr__(out, "_chips", chips)
    return out


def pair_codes(
    t0: float, Ts: float, seed: int, method: str, senders: Sequence[tuple[int, float, float]]
) -> dict[int, WaveCode]:
    """The two layers' codes of one trial: random 32-bit commands drawn from ``seed``; ``senders`` is ``((layer,
    low, high), (layer, low, high))`` for A and B. Walsh: A in NRZ and B in Manchester, both from ``t0``; slots:
    both in NRZ, B a slot guard after A's end.

    Parameters
    ----------
    t0 : float
        Start of the first frame, s.
    Ts : float
        Bit period, s.
    seed : int
        The draws of the two commands.
    method : str
        A name of :data:`METHODS` ("walsh", "walsh_joint", "slots", "slots_joint").
    senders : sequence of (int, float, float)
        ``((layer, low, high), (layer, low, high))`` for A and B, levels in m^3/h.
    """
    if method not in METHODS:
        raise WavecodeError(f"method must be one of {list(METHODS)}, got {method!r}")
    if len(senders) != 2 or senders[0][0] == senders[1][0]:
        raise WavecodeError(f"senders must be two different layers (layer, low, high), got {senders!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _TAG]))
    out = {}
    start = t0
    for j, (layer, low, high) in enumerate(senders):
        a, v = int(rng.integers(0, 256)), int(rng.integers(0, 65536))
        line = "manchester" if (not method.startswith("slots") and j == 1) else "nrz"  # slots: NRZ both
        code = WaveCode.from_command(a, v, start, Ts, code=line, low=low, high=high)
        out[layer] = code
        if method.startswith("slots"):
            start = code.end_s + slot_guard_s(code)
    return out


@dataclass(frozen=True)
class PairResult:
    """One trial of two layers uploading (see the module docstring)."""

    method: str
    """A name of :data:`METHODS`: Walsh-Hadamard chips from the same instant ("walsh", "walsh_joint") or time
    slots one after the other ("slots", "slots_joint"); "_joint": the joint receiver."""
    controller: str
    """The trial's controller."""
    Ts_s: float
    """Bit period, s."""
    seed: int
    """The trial's seed (payloads and noise)."""
    ok: tuple[bool, bool]
    """A's and B's frame decoded."""
    errors: tuple[int, int]
    """Bit errors after the preamble, A and B."""
    delivery_s: float
    """First chip to the last decision of the later frame, s."""

    @property
    def both(self) -> bool:
        return all(self.ok)

    @property
    def bits_per_min(self) -> float:
        """Payload bits of both frames (2 x 24) per minute of :attr:`delivery_s` (0 unless both decoded)."""
        return 2 * 8 * COMMAND_FORMAT.payload_bytes * 60.0 / self.delivery_s if self.both else 0.0  # type: ignore[operator]


def run_pair(
    scenario: Scenario,
    controller: str,
    Ts_s: float,
    seed: int,
    method: str,
    senders: Sequence[tuple[int, float, float]] = ((1, 1.0, 2.0), (3, 3.0, 3.7)),
    weights: Sequence[float] | None = None,
    t0: float = 20.0,
) -> PairResult:
    """One closed-loop trial: ``scenario``'s plant, controller and sensors, every set-point held at its initial
    value but the two senders' codes, the plant at rest at the openings that give them, the run's seed ``seed``;
    decoded at the wellhead from the recorded whole-well flow.

    Parameters
    ----------
    scenario : Scenario
        The plant, controller settings and sensors.
    controller : str
        The controller kind.
    Ts_s : float
        Bit period, s.
    seed : int
        The trial's seed.
    method : str
        A name of :data:`METHODS` ("walsh", "walsh_joint", "slots", "slots_joint").
    senders : sequence of (int, float, float)
        ``((layer, low, high), (layer, low, high))`` for A and B, levels in m^3/h.
    weights : sequence of float, optional
        Fusion weights (default: the scenario's).
    t0 : float
        Start of the first frame, s.
    """
    from .throughput import _design_model

    codes = pair_codes(t0, Ts_s, seed, method, senders)
    r = np.array([s.initial for s in scenario.setpoints], dtype=float)
    for layer, low, _ in senders:
        r[layer - 1] = low
    setpoints = tuple(SetpointSchedule(float(r[i]), (codes[i + 1],) if i + 1 in codes else ()) for i in range(len(r)))
    plant_p = scenario.plant
    if plant_p is None:
        raise WavecodeError(f"{scenario.source}: the scenario has no plant parameters")
    st = steady_openings(plant_p, r, scenario.ground_valve)
    openings = tuple(float(b) for b in np.clip(st.beta, 0.0, 1.0)) if st.reachable else scenario.initial_openings
    end = max(c.end_s + slot_guard_s(c) for c in codes.values())
    te = scenario.te_s
    sc = scenario.replace(
        setpoints=setpoints,
        ground_valve_changes=(),
        disturbances=(),
        duration_s=math.ceil(end / te - 1e-9) * te,
        seed=int(seed),
        initial_openings=openings,
        throughput=None,
        # codes at once need "cancellation" to pass the scenario's checks (the walsh pair is despread here)
        decoder=dataclasses.replace(
            scenario.decoder, separation="slots" if method.startswith("slots") else "cancellation"
        ),
    )
    plant = make_plant(sc, None)
    try:
        run = run_controller(
            sc, controller, plant, _design_model(sc), weights=None if weights is None else list(weights)
        )
    finally:
        plant.close()
    a, b = (codes[s[0]] for s in senders)
    if method == "slots_joint":
        t, y, valid = _signal(run.table, "wh.Q")
        ra, rb = decide_joint(t[valid], y[valid], [a])[0], decide_joint(t[valid], y[valid], [b])[0]
        ok, errors = (ra.ok, rb.ok), (ra.errors, rb.errors)
        delivery = b.end_s + rb.delay_s - a.t_s
    elif method == "slots":
        links = {lr.transmission.layers: lr for lr in decode_run(sc, run.table, controller)}
        la, lb = links[(senders[0][0],)], links[(senders[1][0],)]
        ok = (la.ok, lb.ok)
        errors = (int(la.result.symbol_errors or 0), int(lb.result.symbol_errors or 0))  # references given
        delivery = lb.result.t_last_bit_s - a.t_s
    else:
        t, y, valid = _signal(run.table, "wh.Q")
        if method == "walsh":
            ra, rb = despread(t[valid], y[valid], a, 0), despread(t[valid], y[valid], b, 1)
        else:
            ra, rb = despread_joint(t[valid], y[valid], a, b)
        ok, errors = (ra.ok, rb.ok), (ra.errors, rb.errors)
        delivery = max(a.end_s + ra.delay_s, b.end_s + rb.delay_s) - a.t_s
    return PairResult(method, controller, float(Ts_s), int(seed), ok, errors, float(delivery))
