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
rows are orthogonal only for square chips). The despreader (:func:`despread`) takes the frames' start from the
schedule, finds each stream's channel delay from its preamble and decides each bit against the levels the
preamble shows.

:func:`run_pair` is one closed-loop trial of either method, deterministic in ``(scenario, controller, Ts,
seed)``; ``benchmarks/wavecode_two_layers.py`` runs the comparison and prints it.
"""

from __future__ import annotations

import dataclasses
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

__all__ = ["METHODS", "WALSH_2", "DespreadResult", "PairResult", "despread", "pair_codes", "run_pair"]

WALSH_2 = ((1, 1), (1, -1))
"""The rows of the 2 x 2 Hadamard matrix: layer A's chips per bit, layer B's."""

METHODS = ("walsh", "slots")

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
    ones and zeros show (which also gives the polarity)."""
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


def pair_codes(
    t0: float, Ts: float, seed: int, method: str, senders: Sequence[tuple[int, float, float]]
) -> dict[int, WaveCode]:
    """The two layers' codes of one trial: random 32-bit commands drawn from ``seed``; ``senders`` is ``((layer,
    low, high), (layer, low, high))`` for A and B. Walsh: A in NRZ and B in Manchester, both from ``t0``; slots:
    both in NRZ, B a slot guard after A's end."""
    if method not in METHODS:
        raise WavecodeError(f"method must be one of {list(METHODS)}, got {method!r}")
    if len(senders) != 2 or senders[0][0] == senders[1][0]:
        raise WavecodeError(f"senders must be two different layers (layer, low, high), got {senders!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _TAG]))
    out = {}
    start = t0
    for j, (layer, low, high) in enumerate(senders):
        a, v = int(rng.integers(0, 256)), int(rng.integers(0, 65536))
        line = "manchester" if (method == "walsh" and j == 1) else "nrz"
        code = WaveCode.from_command(a, v, start, Ts, code=line, low=low, high=high)
        out[layer] = code
        if method == "slots":
            start = code.end_s + slot_guard_s(code)
    return out


@dataclass(frozen=True)
class PairResult:
    """One trial of two layers uploading (see the module docstring)."""

    method: str
    controller: str
    Ts_s: float
    seed: int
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
    decoded at the wellhead from the recorded whole-well flow."""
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
        decoder=dataclasses.replace(scenario.decoder, separation="cancellation" if method == "walsh" else "slots"),
    )
    plant = make_plant(sc, None)
    try:
        run = run_controller(
            sc, controller, plant, _design_model(sc), weights=None if weights is None else list(weights)
        )
    finally:
        plant.close()
    a, b = (codes[s[0]] for s in senders)
    if method == "slots":
        links = {lr.transmission.layers: lr for lr in decode_run(sc, run.table, controller)}
        la, lb = links[(senders[0][0],)], links[(senders[1][0],)]
        ok = (la.ok, lb.ok)
        errors = (int(la.result.symbol_errors or 0), int(lb.result.symbol_errors or 0))  # references given
        delivery = lb.result.t_last_bit_s - a.t_s
    else:
        t, y, valid = _signal(run.table, "wh.Q")
        ra, rb = despread(t[valid], y[valid], a, 0), despread(t[valid], y[valid], b, 1)
        ok, errors = (ra.ok, rb.ok), (ra.errors, rb.errors)
        delivery = max(a.end_s + ra.delay_s, b.end_s + rb.delay_s) - a.t_s
    return PairResult(method, controller, float(Ts_s), int(seed), ok, errors, float(delivery))
