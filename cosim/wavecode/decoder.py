"""Decoding a wave code from a recorded signal, knowing only the protocol constants.

:func:`decode` reads one frame from time stamps and values of any signal that carries the code (the wellhead's
whole-well flow ``Q`` or pressure ``P0`` for an upload, the downhole pressure ``P`` for a download), sampled
evenly or not, with held samples, noise and a slowly drifting baseline. It knows the :class:`Protocol` (bit
period, line code, frame format) and optionally the polarity of the channel, never the simulation's truth. Steps:

1. **Signal model.** The samples are joined linearly; every mean below is the exact mean of that piecewise-linear
   signal over a time window (so uneven sampling needs no resampling choice, and a window between samples still
   has a value). Samples flagged invalid (``valid``) or NaN are dropped first.
2. **Frame start.** The preamble's chips (+1 high, -1 low) are laid on a grid of ``cells_per_chip`` cells per
   chip and freed of their mean and linear trend; the normalised correlation ``rho`` of that template with the
   signal, itself freed of mean and trend over each window, is computed at every lag. Removing the trend from both
   makes ``rho`` blind to the working point and to a linear baseline drift over the preamble. A lag is a
   candidate if it is a local peak of ``rho`` (times the expected polarity, or of ``|rho|`` when the polarity is
   not given), ``|rho| >= min_correlation`` and the detection statistic ``|rho| sqrt(N - 3) / sqrt(1 - rho^2)``
   (``N`` the independent values in the window: the samples, or the cells if there are fewer cells) reaches
   ``min_detection``. The frame is the *earliest* candidate that reaches ``peak_fraction`` of the best one, so a
   copy of the preamble inside the payload cannot take over. The lag, refined to a fraction of a cell (the apex
   of the V through the peak), is the start of the first chip as received, ``t_first_pulse_s``; it includes the
   channel's delay (for a first-order lag ``tau`` the peak sits about ``tau ln 2`` after the transitions).
3. **Decision windows.** *Settled part* (method ``"threshold"``): each chip is judged on its last
   ``settled_fraction``; the chip onset is found by sliding these windows over the preamble from one chip before
   to half a chip after the correlation estimate and keeping the position where the known preamble chips are
   best separated (the centre of the stretch within 5 % of the best separation), so that for a lagged or
   overshooting response the windows end just before the next transition. *Matched filter* (method
   ``"matched"``): each chip is integrated over its whole length at the correlation timing, which is the
   correlation with the ideal rectangular chip. Both then decide the frame once, refine the timing with every
   chip so decided (decision-aided: the same separation over the whole frame, within half a chip, with a cubic
   baseline) and decide it again; the refined timing no longer rests on 13 noisy preamble bits.
4. **Levels and baseline.** On the preamble, whose chips are known, the window means are fitted by
   ``baseline + slope (t - t_mid) + a s_k`` (``s_k = +-1``): ``a`` is the half-swing, the residual scatter the
   noise of a chip statistic (``snr_symbol_db = 20 log10(a / sigma)``), the scatter of the raw samples around their
   window means the sensor noise (``snr_db = 20 log10(a / sigma_sample)``, the per-sample SNR of the +-a square
   wave). From there a decision-directed tracker follows the baseline (alpha-beta filter: offset and slope) and
   the half-swing, updated only by decisions outside the double-threshold band. This is what makes the
   thresholds "flow adaptive": they sit at ``baseline +- hysteresis * a`` and move with the estimated levels.
5. **Decisions.** *Threshold*: a chip is high if its settled mean is above the baseline (the mid-level); a mean
   inside the band ``baseline +- hysteresis * a`` between the two thresholds is decided the same way but flagged
   ambiguous (and does not update the levels). Manchester: the two chips of a bit must differ; a pair of equal
   chips (code violation) is decided by the sign of their difference and flagged. *Matched*: NRZ, the sign of the
   whole-bit mean against the tracked baseline; Manchester, the sign of the second half minus the first, which
   needs no baseline at all. The ``margin`` of a decision is its statistic in half-swings (+-1 on a clean
   level), ``confidence = min(1, |margin|)``.
6. **Frame.** The length field (if the format has one) gives the number of bits to decide; the CRC is checked.

:func:`decode` is these steps in turn: the signal (:func:`_as_signal`, :class:`_Signal`, :func:`_time_slot`), the
frame start (:func:`_find_preamble`), the decisions of both passes (:func:`_decide_frame`: the windows from
:func:`_settled_timing` and :func:`_refine_timing`, the preamble fit :func:`_preamble_fit`, the tracker
:class:`_Tracker`, one pass :func:`_run` deciding each bit with :func:`_decide`), the levels and SNRs
(:func:`_levels`) and the verdict (:func:`_outcome`).

The verdict names the outcome, in this order: ``no_preamble``, ``weak_signal`` (symbol SNR below
``min_snr_db``: the decisions are made but not trusted, since a CRC-8 also passes 1 random frame in 256; the
symbol SNR counts everything that scatters the preamble's chip statistics around the fitted levels, sensor noise
and also the intersymbol interference of a response too slow for the symbol period),
``bad_length`` (a length above the format's maximum), ``truncated`` (the record or the time slot ends before the
frame), ``crc_mismatch``, ``ok``.

Several layers at once. The decoder reads one code from one signal. Give it the signal of the talking end
(``q[i]`` when it is measured, else the wellhead's ``Q`` or ``P0``) and, when several codes share a signal,
what separates them: a time slot (``t_start``, ``t_end``: the other code is outside), or a different bit period
(each decode uses its own ``Protocol``; the other code is then interference that the settled windows and the
Manchester difference partly reject), or its own preamble. :func:`subtract_code` removes a decoded code from the
signal (successive interference cancellation) so that the next one is decoded from the rest. What it cannot
separate: two codes with the same bit period on the same signal at the same time, overlapping chip for chip,
whichever is decoded first sees the sum of both (a three-level signal), unless one is much stronger.
:func:`decode_many` does the cancellation for a list of protocols: in each round it decodes every code not yet
read from what is left of the signal, accepts the best (a valid frame with the highest symbol SNR), subtracts it
and goes on; a code that does not decode after the others were removed is returned with its failure.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .exceptions import (
    BadLengthError,
    CrcMismatchError,
    NoPreambleError,
    TruncatedFrameError,
    WavecodeError,
    WeakSignalError,
)
from .protocol import Frame, FrameFormat, Protocol, bits_to_bytes, line_encode, parse_body

__all__ = [
    "DECODE_METHODS",
    "DecodeResult",
    "DecoderSettings",
    "SymbolDecisions",
    "Verdict",
    "decode",
    "decode_many",
    "subtract_code",
]

DECODE_METHODS = ("threshold", "matched")
"""The decision methods: the flow-adaptive double threshold on the settled part, and the matched filter."""


class Verdict(enum.StrEnum):
    """Outcome of a decode."""

    OK = "ok"
    NO_PREAMBLE = "no_preamble"
    WEAK_SIGNAL = "weak_signal"
    BAD_LENGTH = "bad_length"
    TRUNCATED = "truncated"
    CRC_MISMATCH = "crc_mismatch"


_FAILURES = {
    Verdict.NO_PREAMBLE: NoPreambleError,
    Verdict.WEAK_SIGNAL: WeakSignalError,
    Verdict.BAD_LENGTH: BadLengthError,
    Verdict.TRUNCATED: TruncatedFrameError,
    Verdict.CRC_MISMATCH: CrcMismatchError,
}


@dataclass(frozen=True)
class DecoderSettings:
    """Tuning of :func:`decode` (the defaults suit codes of 10-100 samples per bit)."""

    cells_per_chip: int = 16
    """Resolution of the preamble search and of the timing, cells per chip."""
    settled_fraction: float = 0.5
    """Threshold method: the last part of each chip its decision uses (0 < f <= 1)."""
    hysteresis: float = 1.0 / 3.0
    """Half-width of the band between the two thresholds, in half-swings (0 <= h < 1): thresholds at
    ``baseline +- h a``."""
    track_gain: float = 0.2
    """Baseline tracker: share of a chip's residual added to the baseline (alpha, 0..1)."""
    slope_gain: float = 0.02
    """Baseline tracker: share of a chip's residual added to the slope, per chip (beta, 0..1)."""
    amplitude_gain: float = 0.05
    """Half-swing tracker: share of a chip's residual added to the half-swing (0..1)."""
    min_correlation: float = 0.3
    """Smallest normalised correlation with the preamble that may be a frame (0..1)."""
    min_detection: float = 6.0
    """Smallest detection statistic of the preamble (a t-statistic; about 6 keeps false alarms in noise rare)."""
    peak_fraction: float = 0.8
    """The frame is the earliest candidate peak reaching this share of the best one (0..1]."""
    min_snr_db: float = 6.0
    """Smallest symbol SNR ``20 log10(a / sigma_chip)`` at which the decisions are trusted, dB."""

    def __post_init__(self) -> None:
        if isinstance(self.cells_per_chip, bool) or not isinstance(self.cells_per_chip, int):
            raise WavecodeError(f"cells_per_chip must be an integer >= 4, got {self.cells_per_chip!r}")
        if self.cells_per_chip < 4:
            raise WavecodeError(f"cells_per_chip must be an integer >= 4, got {self.cells_per_chip!r}")
        checks = (
            ("settled_fraction", 0.0, 1.0, True, False),
            ("hysteresis", 0.0, 1.0, False, True),
            ("track_gain", 0.0, 1.0, False, False),
            ("slope_gain", 0.0, 1.0, False, False),
            ("amplitude_gain", 0.0, 1.0, False, False),
            ("min_correlation", 0.0, 1.0, False, True),
            ("min_detection", 0.0, math.inf, False, True),
            ("peak_fraction", 0.0, 1.0, True, False),
            ("min_snr_db", -math.inf, math.inf, True, True),
        )
        for name, lo, hi, lo_open, hi_open in checks:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v):
                raise WavecodeError(f"{name} must be a number, got {v!r}")
            if (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
                lb, rb = "(" if lo_open else "[", ")" if hi_open else "]"
                raise WavecodeError(f"{name} must be in {lb}{lo:g}, {hi:g}{rb}, got {v!r}")


@dataclass(frozen=True)
class SymbolDecisions:
    """Per decided bit (after the preamble), arrays of equal length."""

    t_s: np.ndarray
    """Middle of the bit as received, s."""
    margin: np.ndarray
    """Decision statistic in half-swings (+1 / -1: a clean high / low for NRZ, a clean 1 / 0 for Manchester)."""
    confidence: np.ndarray
    """``min(1, |margin|)``."""
    ambiguous: np.ndarray
    """Inside the double-threshold band, or a Manchester code violation."""
    n_samples: np.ndarray
    """Raw samples inside the bit's decision windows (0: decided on the line joining farther samples)."""


@dataclass(frozen=True)
class DecodeResult:
    """What :func:`decode` read. Times in s, levels in the signal's unit."""

    verdict: Verdict
    """The outcome (:class:`Verdict`)."""
    detail: str
    """One line that names the outcome with its figures."""
    method: str
    """The decision method: "threshold" or "matched"."""
    protocol: Protocol
    """The protocol the decoder was told (bit period, line code, frame format)."""
    bits: np.ndarray
    """Decided bits after the preamble (length field, payload, CRC; more when a longer reference was given)."""
    payload: bytes | None
    """Decoded payload bytes (also when the CRC fails; None if the frame was not read to its end)."""
    crc_received: int | None
    """The CRC as received (None if the frame was not read to its end)."""
    crc_computed: int | None
    """The CRC computed over the received length field and payload (None likewise)."""
    decisions: SymbolDecisions
    """The arrays of every decided bit (:class:`SymbolDecisions`)."""
    polarity: int
    """+1: the high chip is the higher value of the signal; -1: the lower (0: no frame)."""
    correlation: float
    """Peak normalised correlation with the preamble (in the found polarity)."""
    detection: float
    """Detection statistic of the peak."""
    t_first_pulse_s: float
    """Start of the first preamble chip as received (correlation estimate)."""
    t_onset_s: float
    """Chip onset used by the settled windows (threshold method)."""
    t_last_bit_s: float
    """End of the decision window of the last bit of the frame."""
    low: float
    """Level of the low chips at the preamble (from the settled windows, whatever the method), in the signal's
    unit (above ``high`` when the polarity is -1)."""
    high: float
    """Level of the high chips at the preamble."""
    noise_std: float
    """Sensor noise, standard deviation of the raw samples around their settled-window means (NaN if too few)."""
    snr_db: float
    """Per-sample SNR ``20 log10(a / noise_std)``, ``a`` the half-swing of the settled levels."""
    snr_symbol_db: float
    """SNR of one chip decision ``20 log10(a / sigma_chip)`` (inf on an ideal signal)."""
    n_frame_bits: int
    """Bits after the preamble the frame has (from its length field), 0 if unknown."""
    symbol_errors: int | None = None
    """Bits differing from the reference (undecided reference bits count as errors); None without a reference."""
    n_reference_bits: int = 0
    """Bits of the reference compared (0 without a reference)."""
    reference: Frame | None = field(default=None, repr=False)
    """The frame that was sent, when the caller knew it (for ``symbol_errors``)."""

    @property
    def ok(self) -> bool:
        return self.verdict is Verdict.OK

    @property
    def symbol_error_rate(self) -> float:
        """``symbol_errors / n_reference_bits`` (NaN without a reference)."""
        if self.symbol_errors is None or self.n_reference_bits == 0:
            return math.nan
        return self.symbol_errors / self.n_reference_bits

    @property
    def transmission_time_s(self) -> float:
        """First pulse to the last decided bit of the frame, s (NaN if the frame was not read to its end)."""
        return self.t_last_bit_s - self.t_first_pulse_s

    @property
    def text(self) -> str | None:
        """The payload as UTF-8 text (None if it is not valid UTF-8 or missing)."""
        if self.payload is None:
            return None
        try:
            return self.payload.decode("utf-8")
        except UnicodeDecodeError:
            return None

    def raise_for_verdict(self) -> DecodeResult:
        """Return self if the frame is ok, else raise the failure's :class:`DecodeFailure` subclass."""
        if self.ok:
            return self
        raise _FAILURES[self.verdict](self.detail)


# ---------------------------------------------------------------------------------------------------
# the piecewise-linear signal
# ---------------------------------------------------------------------------------------------------
class _Signal:
    """Samples joined linearly; exact window means and sample counts."""

    def __init__(self, t: np.ndarray, y: np.ndarray):
        self.t, self.y = t, y
        dt = np.diff(t)
        self.slope = np.diff(y) / dt
        self.F = np.concatenate(([0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * dt)))

    def integral(self, x: np.ndarray) -> np.ndarray:
        t = self.t
        i = np.clip(np.searchsorted(t, x, side="right") - 1, 0, t.size - 2)
        d = x - t[i]
        return self.F[i] + self.y[i] * d + 0.5 * self.slope[i] * d * d

    def mean(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (self.integral(b) - self.integral(a)) / (b - a)

    def count(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.t, b, side="left") - np.searchsorted(self.t, a, side="left")


def _as_signal(t: Any, y: Any, valid: Any) -> tuple[np.ndarray, np.ndarray]:
    """The valid samples of ``(t, y)`` (finite values, ``valid`` where given), checked."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or y.ndim != 1:
        raise WavecodeError(f"t and y must be 1-D arrays, got shapes {t.shape} and {y.shape}")
    if t.size != y.size:
        raise WavecodeError(f"t and y must have the same length, got {t.size} and {y.size}")
    keep = np.isfinite(y)
    if valid is not None:
        v = np.asarray(valid)
        if v.shape != t.shape or v.dtype != bool:
            raise WavecodeError(f"valid must be a boolean array of the shape of t {t.shape}, got {v.dtype} {v.shape}")
        keep &= v
    if not np.isfinite(t).all():
        raise WavecodeError(f"t must be finite, got a non-finite time at index {int(np.argmin(np.isfinite(t)))}")
    t, y = t[keep], y[keep]
    if t.size < 2:
        raise WavecodeError(f"the signal needs at least 2 valid samples, got {t.size}")
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        k = int(bad[0])
        raise WavecodeError(f"t must increase strictly, got t[{k}] = {float(t[k])!r} then {float(t[k + 1])!r}")
    return t, y


def _time_slot(t: np.ndarray, t_start: float | None, t_end: float | None) -> tuple[float, float]:
    """The part ``[t_lo, t_hi]`` of the record ``t`` (s) inside the time slot ``[t_start, t_end]``, checked."""
    t_lo, t_hi = float(t[0]), float(t[-1])
    for name, v in (("t_start", t_start), ("t_end", t_end)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)):
            raise WavecodeError(f"{name} must be a finite time in s or None, got {v!r}")
    if t_start is not None:
        t_lo = max(t_lo, float(t_start))
    if t_end is not None:
        t_hi = min(t_hi, float(t_end))
    if not t_hi > t_lo:
        raise WavecodeError(f"the time slot [{t_lo:g}, {t_hi:g}] s holds no part of the record")
    return t_lo, t_hi


def _chips(bits: Any, code: str) -> np.ndarray:
    """The chips of ``bits`` under the line ``code``, +1 high and -1 low."""
    return line_encode(bits, code).astype(float) * 2 - 1


# ---------------------------------------------------------------------------------------------------
# frame start: preamble correlation
# ---------------------------------------------------------------------------------------------------
def _detrended(v: np.ndarray) -> np.ndarray:
    u = np.arange(v.size) - (v.size - 1) / 2
    v = v - v.mean()
    return v - u * (u @ v) / (u @ u)


def _correlate(cells: np.ndarray, template: np.ndarray) -> np.ndarray:
    """Normalised correlation of the detrended ``template`` with every window of ``cells``, itself detrended."""
    L = template.size
    x = cells - cells.mean()
    num = np.correlate(x, template, mode="valid")
    c0 = np.concatenate(([0.0], np.cumsum(x)))
    c1 = np.concatenate(([0.0], np.cumsum(x * np.arange(x.size))))
    c2 = np.concatenate(([0.0], np.cumsum(x * x)))
    j = np.arange(num.size)
    S0 = c0[j + L] - c0[j]
    S1 = c1[j + L] - c1[j]
    S2 = c2[j + L] - c2[j]
    su = S1 - (j + (L - 1) / 2) * S0
    uu = L * (L * L - 1) / 12.0
    E = S2 - S0 * S0 / L - su * su / uu
    scale = np.sqrt(np.maximum(E, 0.0)) * np.sqrt(template @ template)
    floor = 1e-12 * max(float(np.max(scale)), 1e-300)
    return np.where(scale > floor, num / np.where(scale > floor, scale, 1.0), 0.0)


@dataclass
class _Sync:
    found: bool
    t0: float = math.nan
    rho: float = 0.0
    stat: float = 0.0
    polarity: int = 0
    best_rho: float = 0.0
    best_t: float = math.nan
    reason: str = ""


def _find_preamble(
    sig: _Signal, t_lo: float, t_hi: float, protocol: Protocol, polarity: int | None, settings: DecoderSettings
) -> _Sync:
    """The frame start: the earliest candidate peak of the preamble correlation (module docstring, step 2)."""
    M = settings.cells_per_chip
    c = protocol.chip_s
    h = c / M
    pre = _chips(protocol.format.preamble_bits, protocol.code)
    s = _detrended(np.repeat(pre, M))
    n_cells = math.floor((t_hi - t_lo) / h + 1e-9)
    if n_cells < s.size + 2:
        return _Sync(
            False,
            reason=f"the record ({t_hi - t_lo:g} s) is shorter than the preamble ({pre.size * c:g} s)",
        )
    edges = t_lo + h * np.arange(n_cells + 1)
    x = sig.mean(edges[:-1], edges[1:])
    rho = _correlate(x, s)
    score = rho if polarity is None else rho * polarity
    score = np.abs(score) if polarity is None else score
    L = s.size
    counts = sig.count(edges[: rho.size], edges[L : L + rho.size])
    n_eff = np.minimum(counts, L).astype(float)
    r2 = np.minimum(rho * rho, 1.0 - 1e-12)
    stat = np.abs(rho) * np.sqrt(np.maximum(n_eff - 3.0, 0.0)) / np.sqrt(1.0 - r2)
    # local peaks: the maximum over +- half a chip
    half = max(M // 2, 1)
    padded = np.pad(score, half, mode="constant", constant_values=-np.inf)
    win = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    is_peak = score >= win.max(axis=1)
    cand = np.nonzero(is_peak & (score >= settings.min_correlation) & (stat >= settings.min_detection))[0]
    best = int(np.argmax(score))
    if cand.size == 0:
        why = []
        if score[best] < settings.min_correlation:
            why.append(f"below min_correlation = {settings.min_correlation:g}")
        if stat[best] < settings.min_detection:
            why.append(f"detection {stat[best]:.2f} below min_detection = {settings.min_detection:g}")
        return _Sync(
            False,
            best_rho=float(rho[best]),
            best_t=float(edges[best]),
            reason=f"best correlation {rho[best]:+.3f} at t = {edges[best]:.6g} s ({', '.join(why) or 'not a peak'})",
        )
    top = score[cand].max()
    if polarity is not None:
        flip = int(np.argmax(-score))
        if -score[flip] * settings.peak_fraction > top:
            return _Sync(
                False,
                best_rho=float(rho[flip]),
                best_t=float(edges[flip]),
                reason=(
                    f"the best peak in polarity {polarity:+d} is {top:.3f}, but the opposite polarity correlates with "
                    f"{rho[flip]:+.3f} at t = {edges[flip]:.6g} s: check the polarity"
                ),
            )
    j = int(cand[np.nonzero(score[cand] >= settings.peak_fraction * top)[0][0]])
    # sub-cell refinement of the lag: the correlation of a rectangular-chip template peaks like a "V" (a triangle),
    # so the apex of the two lines through the three samples around the peak
    frac = 0.0
    if 0 < j < score.size - 1:
        a, b, cc = score[j - 1], score[j], score[j + 1]
        den = 2.0 * (b - min(a, cc))
        if den > 0:
            frac = float(np.clip((cc - a) / den, -0.5, 0.5))
    pol = int(np.sign(rho[j])) if polarity is None else int(polarity)
    return _Sync(
        True,
        t0=float(edges[j] + frac * h),
        rho=float(rho[j] * pol),
        stat=float(stat[j]),
        polarity=pol,
        best_rho=float(rho[best]),
        best_t=float(edges[best]),
    )


# ---------------------------------------------------------------------------------------------------
# levels and baseline at the preamble, decision windows and timing
# ---------------------------------------------------------------------------------------------------
@dataclass
class _Fit:
    baseline: float
    """At the middle of the preamble."""
    slope: float
    a: float
    sigma: float
    t_mid: float


def _preamble_design(preamble: np.ndarray, centres: np.ndarray) -> tuple[np.ndarray, float]:
    t_mid = float(centres.mean())
    return np.column_stack([np.ones(preamble.size), centres - t_mid, preamble]), t_mid


def _fit_windows(means: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares fit of each row of ``means`` (windows x chips) on X; returns coefficients and residual var."""
    P = np.linalg.pinv(X)
    coef = means @ P.T
    res = means - coef @ X.T
    dof = max(X.shape[0] - X.shape[1], 1)
    return coef, (res * res).sum(axis=1) / dof


def _best_onset(
    sig: _Signal,
    polarity: int,
    candidates: np.ndarray,
    chips: np.ndarray,
    chip_s: float,
    fraction: float,
    degree: int,
    t_lo: float,
    t_hi: float,
) -> float | None:
    """Of the ``candidates`` chip onsets, the one whose windows (the last ``fraction`` of each chip) best separate
    the known or decided ``chips`` (+-1): the window means are fitted by a polynomial baseline of ``degree`` plus
    ``a chips``, the separation is ``a^2 / residual variance``, and the result is the centre of the stretch of
    candidates within 5 % of the best (the middle of the open eye). None if no candidate fits the record."""
    c, f = chip_s, fraction
    k = np.arange(chips.size)
    cand = candidates[(candidates + (1 - f) * c >= t_lo) & (candidates + chips.size * c <= t_hi)]
    if cand.size == 0:
        return None
    a = cand[:, None] + (k + 1 - f) * c
    b = cand[:, None] + (k + 1) * c
    means = polarity * sig.mean(a.ravel(), b.ravel()).reshape(a.shape)
    u = (k - (chips.size - 1) / 2) / max(chips.size / 2, 1)
    X = np.column_stack([u**p for p in range(degree + 1)] + [chips])
    coef, var = _fit_windows(means, X)
    amp = np.maximum(coef[:, -1], 0.0)
    J = amp * amp / (var + 1e-12 * amp * amp + 1e-300)
    i = int(np.argmax(J))
    good = J >= 0.95 * J[i]
    lo = hi = i
    while lo > 0 and good[lo - 1]:
        lo -= 1
    while hi < good.size - 1 and good[hi + 1]:
        hi += 1
    return float(cand[lo : hi + 1].mean())


def _settled_timing(
    sig: _Signal,
    polarity: int,
    t0: float,
    t_lo: float,
    t_hi: float,
    preamble: np.ndarray,
    chip_s: float,
    settings: DecoderSettings,
) -> float:
    """Chip onset from the preamble: candidates from one chip before to half a chip after the correlation's
    ``t0``, in cells, with a linear baseline."""
    c = chip_s
    h = c / settings.cells_per_chip
    cand = t0 + np.arange(-c, 0.5 * c + 0.5 * h, h)
    best = _best_onset(sig, polarity, cand, preamble, c, settings.settled_fraction, 1, t_lo, t_hi)
    return t0 if best is None else best


def _windows(onset: float, chips: np.ndarray, chip_s: float, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Decision windows of chips ``chips`` (indices from the frame start): the last ``fraction`` of each chip."""
    return onset + (chips + 1 - fraction) * chip_s, onset + (chips + 1) * chip_s


def _preamble_fit(
    sig: _Signal, onset: float, preamble: np.ndarray, chip_s: float, fraction: float, polarity: int
) -> tuple[_Fit, float]:
    """Baseline, slope and half-swing of the preamble's window means, and the sensor noise (module docstring,
    step 4)."""
    k = np.arange(preamble.size)
    a, b = _windows(onset, k, chip_s, fraction)
    means = polarity * sig.mean(a, b)
    X, t_mid = _preamble_design(preamble, 0.5 * (a + b))
    coef, var = _fit_windows(means[None, :], X)
    fit = _Fit(float(coef[0, 0]), float(coef[0, 1]), float(coef[0, 2]), float(math.sqrt(var[0])), t_mid)
    # sensor noise: raw samples around their window means
    ss, dof = 0.0, 0
    for lo, hi in zip(a, b, strict=True):
        i0, i1 = np.searchsorted(sig.t, [lo, hi], side="left")
        if i1 - i0 >= 2:
            v = sig.y[i0:i1]
            ss += float(((v - v.mean()) ** 2).sum())
            dof += i1 - i0 - 1
    return fit, (math.sqrt(ss / dof) if dof >= 5 else math.nan)


def _snr_db(a: float, sigma: float) -> float:
    """``20 log10(a / sigma)``; inf when sigma is at rounding level (an ideal signal), NaN if unknown."""
    if math.isnan(sigma):
        return math.nan
    if a <= 0:
        return -math.inf
    if sigma <= 1e-9 * a:
        return math.inf
    return 20 * math.log10(a / sigma)


# ---------------------------------------------------------------------------------------------------
# decisions
# ---------------------------------------------------------------------------------------------------
class _Tracker:
    """Decision-directed baseline (offset + slope, alpha-beta) and half-swing (plain floats: it runs per chip)."""

    def __init__(self, fit: _Fit, t_ref: float, chip_s: float, settings: DecoderSettings):
        self.b = fit.baseline + fit.slope * (t_ref - fit.t_mid)
        self.g = fit.slope
        self.a = fit.a
        self.a_lo, self.a_hi = 0.2 * fit.a, 5.0 * fit.a
        self.t = t_ref
        self.c = chip_s
        self.alpha, self.beta, self.gamma = settings.track_gain, settings.slope_gain, settings.amplitude_gain

    def predict(self, t: float) -> float:
        return self.b + self.g * (t - self.t)

    def update(self, t: float, stat: float, level: int) -> None:
        """A confident decision ``level`` (+1 high, -1 low) of a chip statistic ``stat`` at ``t``."""
        bp = self.predict(t)
        r = stat - (bp + level * self.a)
        self.b = bp + self.alpha * r
        self.g += self.beta * r / self.c
        self.a = min(max(self.a + self.gamma * level * r, self.a_lo), self.a_hi)
        self.t = t

    def update_swing(self, half_swing: float) -> None:
        self.a = min(max(self.a + self.gamma * (half_swing - self.a), self.a_lo), self.a_hi)


def _decide(
    stats: list[float], centres: list[float], tracker: _Tracker, code: str, method: str, hysteresis: float
) -> tuple[int, float, bool]:
    """Decide one bit from its chips' statistics ``stats`` (polarity-corrected) at the times ``centres``; returns
    (bit, margin, ambiguous)."""
    h = hysteresis
    if code == "nrz" or method == "threshold":
        mus = []
        for mk, tk in zip(stats, centres, strict=True):
            mu = (mk - tracker.predict(tk)) / tracker.a
            if abs(mu) >= h:
                tracker.update(tk, mk, 1 if mu > 0 else -1)
            mus.append(mu)
        if code == "nrz":
            return int(mus[0] > 0), mus[0], abs(mus[0]) < h
        c1, c2 = mus[0] > 0, mus[1] > 0
        weakest = min(abs(mus[0]), abs(mus[1]))
        if c1 != c2:
            return int(c2), weakest if c2 else -weakest, weakest < h
        diff = 0.5 * (mus[1] - mus[0])  # a code violation: decided by the difference, flagged
        return int(diff > 0), diff, True
    # matched filter, Manchester: second half minus first half
    d = stats[1] - stats[0]
    mu = 0.5 * d / tracker.a
    if abs(mu) >= h:
        tracker.update_swing(0.5 * abs(d))
    return int(d > 0), mu, abs(mu) < h


@dataclass
class _Run:
    """One pass of decisions at a fixed timing."""

    onset: float
    fit: _Fit
    verdict: Verdict = Verdict.OK
    """OK (read to its end), TRUNCATED, BAD_LENGTH or WEAK_SIGNAL (no level separation: nothing decided)."""
    n_payload: int = 0
    n_frame: int = 0
    bits: list[int] = field(default_factory=list)
    margins: list[float] = field(default_factory=list)
    ambiguous: list[bool] = field(default_factory=list)
    counts: list[int] = field(default_factory=list)
    mids: list[float] = field(default_factory=list)
    ends: list[float] = field(default_factory=list)


def _run(
    sig: _Signal,
    polarity: int,
    onset: float,
    fraction: float,
    preamble: np.ndarray,
    protocol: Protocol,
    method: str,
    settings: DecoderSettings,
    t_hi: float,
    n_ref: int,
) -> _Run:
    """Decide the frame (and up to ``n_ref`` bits) with the chip onset ``onset`` and windows of ``fraction`` chips;
    the length field (if the format has one) gives the bits to decide (module docstring, steps 5 and 6)."""
    c = protocol.chip_s
    f = fraction
    cpb = protocol.chips_per_bit
    fmt = protocol.format
    fit, _ = _preamble_fit(sig, onset, preamble, c, f, polarity)
    run = _Run(onset, fit)
    if fit.a <= 0:  # the known preamble chips do not separate at this timing: nothing to decide with
        run.verdict = Verdict.WEAK_SIGNAL
        return run
    tracker = _Tracker(fit, onset + (preamble.size - 0.5 * f) * c, c, settings)
    # every window that fits the record, up to the longest frame the format allows (or the reference)
    n_fit = max(0, math.floor((t_hi + 1e-9 * c - onset) / c - preamble.size) // cpb)
    n_max = min(n_fit, max(fmt.body_bits(fmt.payload_bytes or fmt.max_payload_bytes), n_ref))
    chips = preamble.size + np.arange(n_max * cpb)
    a, b = _windows(onset, chips, c, f)
    means = (polarity * sig.mean(a, b)).reshape(n_max, cpb).tolist() if n_max else []
    centres = (0.5 * (a + b)).reshape(n_max, cpb).tolist() if n_max else []
    counts = sig.count(a, b).reshape(n_max, cpb).sum(axis=1).tolist() if n_max else []
    ends = b[cpb - 1 :: cpb].tolist() if n_max else []

    def upto(n_bits: int) -> bool:
        while len(run.bits) < n_bits:
            j = len(run.bits)
            if j >= n_max:
                return False
            bit, mu, amb = _decide(means[j], centres[j], tracker, protocol.code, method, settings.hysteresis)
            run.bits.append(bit)
            run.margins.append(mu)
            run.ambiguous.append(amb)
            run.counts.append(int(counts[j]))
            run.mids.append(onset + (preamble.size + (j + 0.5) * cpb) * c)
            run.ends.append(ends[j])
        return True

    if not upto(fmt.header_bits):
        run.verdict = Verdict.TRUNCATED
    else:
        run.n_payload = fmt.payload_bytes if fmt.payload_bytes is not None else bits_to_bytes(run.bits[:8])[0]
        if fmt.payload_bytes is None and run.n_payload > fmt.max_payload_bytes:
            run.verdict = Verdict.BAD_LENGTH
        else:
            run.n_frame = fmt.body_bits(run.n_payload)
            if not upto(run.n_frame):
                run.verdict = Verdict.TRUNCATED
    upto(n_ref)
    return run


def _refine_timing(
    sig: _Signal,
    polarity: int,
    onset: float,
    chips: np.ndarray,
    chip_s: float,
    fraction: float,
    settings: DecoderSettings,
    t_lo: float,
    t_hi: float,
) -> float:
    """Decision-aided timing: the chip onset within half a chip of ``onset`` (in half cells) whose windows best
    separate every chip of the frame as decided, with a cubic baseline over the frame; ``onset`` if none fits."""
    c = chip_s
    h = c / settings.cells_per_chip / 2
    cand = onset + np.arange(-0.5 * c, 0.5 * c + 0.5 * h, h)
    best = _best_onset(sig, polarity, cand, chips, c, fraction, 3, t_lo, t_hi)
    return onset if best is None else best


@dataclass(frozen=True)
class _Request:
    """What one :func:`decode` call works on: the signal, its time slot, the frame's format and the method."""

    sig: _Signal
    t_lo: float
    """Start of the time slot (s)."""
    t_hi: float
    """End of the time slot (s)."""
    preamble: np.ndarray
    """The preamble's chips (line-coded)."""
    protocol: Protocol
    method: str
    settings: DecoderSettings


def _decide_frame(req: _Request, sync: _Sync, n_ref: int) -> _Run:
    """The decisions of the frame found at ``sync`` (module docstring, step 3): pass 1 at the timing from the
    preamble, pass 2 at the timing refined with every chip pass 1 decided (when it moves, or when the reference
    asks for more bits: the reference only makes pass 2 decide more bits for the error count, it never moves the
    timing)."""
    sig, polarity, c, st = req.sig, sync.polarity, req.protocol.chip_s, req.settings
    if req.method == "threshold":
        onset1 = _settled_timing(sig, polarity, sync.t0, req.t_lo, req.t_hi, req.preamble, c, st)
        fraction = st.settled_fraction
    else:
        onset1, fraction = sync.t0, 1.0

    def decide(onset: float, n_bits: int) -> _Run:
        return _run(sig, polarity, onset, fraction, req.preamble, req.protocol, req.method, st, req.t_hi, n_bits)

    run = decide(onset1, 0)
    onset2 = onset1
    if run.bits:
        chips = np.concatenate([req.preamble, _chips(run.bits, req.protocol.code)])
        onset2 = _refine_timing(sig, polarity, onset1, chips, c, fraction, st, req.t_lo, req.t_hi)
    if onset2 != onset1 or n_ref > len(run.bits):
        run = decide(onset2, n_ref)
    return run


# ---------------------------------------------------------------------------------------------------
# levels, verdict and the result
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Levels:
    """What the settled windows of the preamble tell (whatever the method) and the SNRs."""

    t_onset: float
    low: float
    high: float
    noise_std: float
    snr_db: float
    snr_symbol_db: float


def _levels(req: _Request, sync: _Sync, run: _Run) -> _Levels:
    """Low and high levels and sensor noise from the settled windows at the chip onset (the threshold method's
    own, else found from the preamble), the per-sample SNR from them and the symbol SNR from the decision pass."""
    sig, preamble, settings = req.sig, req.preamble, req.settings
    polarity, c = sync.polarity, req.protocol.chip_s
    if req.method == "threshold":
        t_onset = run.onset
    else:
        t_onset = _settled_timing(sig, polarity, sync.t0, req.t_lo, req.t_hi, preamble, c, settings)
    fit_settled, noise = _preamble_fit(sig, t_onset, preamble, c, settings.settled_fraction, polarity)
    snr_sym, snr = _snr_db(run.fit.a, run.fit.sigma), _snr_db(fit_settled.a, noise)
    b_s, a_s = fit_settled.baseline, fit_settled.a
    low, high = polarity * (b_s - a_s), polarity * (b_s + a_s)
    return _Levels(t_onset, float(low), float(high), noise, snr, snr_sym)


@dataclass(frozen=True)
class _Outcome:
    """The verdict of a frame and what was read of it."""

    verdict: Verdict
    detail: str
    payload: bytes | None = None
    crc_received: int | None = None
    crc_computed: int | None = None
    t_last_bit_s: float = math.nan


def _outcome(
    run: _Run, fmt: FrameFormat, t_hi: float, slot_cut: bool, levels: _Levels, t0: float, settings: DecoderSettings
) -> _Outcome:
    """The frame's verdict (module docstring, last paragraph): from the decisions and the CRC, then weak signal
    whatever was read if the symbol SNR is below ``min_snr_db``. ``slot_cut``: the time slot ends before the
    record."""
    bits, n_frame, n_pay = run.bits, run.n_frame, run.n_payload
    snr_sym = levels.snr_symbol_db
    out = _Outcome(run.verdict, "")  # WEAK_SIGNAL: the message is written below
    if run.verdict is Verdict.BAD_LENGTH:
        detail = f"bad length: the length field says {n_pay} bytes, the format allows at most {fmt.max_payload_bytes}"
        out = _Outcome(run.verdict, detail)
    elif run.verdict is Verdict.TRUNCATED:
        where = "time slot" if slot_cut else "record"
        need = f"the frame has {n_frame}" if n_frame else f"the length field needs {fmt.header_bits}"
        detail = (
            f"frame truncated: the {where} ends at {t_hi:g} s, after {min(len(bits), n_frame or len(bits))} decided "
            f"bits following the preamble; {need}"
        )
        out = _Outcome(run.verdict, detail)
    elif run.verdict is Verdict.OK:
        payload, crc_rx, crc_calc = parse_body(bits[:n_frame], fmt)
        t_last = run.ends[n_frame - 1]
        if crc_rx != crc_calc:
            w = (fmt.crc_spec.width + 3) // 4
            detail = (
                f"CRC mismatch ({fmt.crc_spec.name}): received {crc_rx:#0{w + 2}x}, computed {crc_calc:#0{w + 2}x} "
                f"over the {n_pay} decoded payload bytes"
            )
            out = _Outcome(Verdict.CRC_MISMATCH, detail, payload, crc_rx, crc_calc, t_last)
        else:
            detail = (
                f"ok: {len(payload)} bytes, CRC {fmt.crc_spec.name} ok, symbol SNR {snr_sym:.1f} dB, "
                f"{t_last - t0:g} s from the first pulse"
            )
            out = _Outcome(Verdict.OK, detail, payload, crc_rx, crc_calc, t_last)
    a = run.fit.a
    if a <= 0 or snr_sym < settings.min_snr_db:
        detail = (
            f"signal too weak against the noise: symbol SNR {snr_sym:.1f} dB below min_snr_db = "
            f"{settings.min_snr_db:g} dB (half-swing {abs(a):.4g} against the scatter of the preamble's chip "
            f"statistics, noise and intersymbol interference; per-sample SNR {levels.snr_db:.1f} dB)"
        )
        out = dataclasses.replace(out, verdict=Verdict.WEAK_SIGNAL, detail=detail)
    return out


def _symbol_errors(bits: list[int], ref_bits: np.ndarray | None) -> int | None:
    """Decided bits differing from the reference, undecided reference bits counted as errors."""
    if ref_bits is None:
        return None
    got = np.asarray(bits[: ref_bits.size], dtype=np.int8)
    return int((got != ref_bits[: got.size]).sum() + (ref_bits.size - got.size))


def _decisions(run: _Run) -> SymbolDecisions:
    margins = np.asarray(run.margins)
    return SymbolDecisions(
        t_s=np.asarray(run.mids),
        margin=margins,
        confidence=np.minimum(1.0, np.abs(margins)),
        ambiguous=np.asarray(run.ambiguous, dtype=bool),
        n_samples=np.asarray(run.counts, dtype=int),
    )


def _no_preamble(
    sync: _Sync, method: str, protocol: Protocol, reference: Frame | None, ref_bits: np.ndarray | None
) -> DecodeResult:
    """The result of a decode that found no frame."""
    nan = math.nan
    empty = SymbolDecisions(
        t_s=np.empty(0),
        margin=np.empty(0),
        confidence=np.empty(0),
        ambiguous=np.empty(0, bool),
        n_samples=np.empty(0, int),
    )
    return DecodeResult(
        verdict=Verdict.NO_PREAMBLE,
        detail=f"no preamble found: {sync.reason}",
        method=method,
        protocol=protocol,
        bits=np.empty(0, np.int8),
        payload=None,
        crc_received=None,
        crc_computed=None,
        decisions=empty,
        polarity=0,
        correlation=sync.best_rho,
        detection=0.0,
        t_first_pulse_s=nan,
        t_onset_s=nan,
        t_last_bit_s=nan,
        low=nan,
        high=nan,
        noise_std=nan,
        snr_db=nan,
        snr_symbol_db=nan,
        n_frame_bits=0,
        symbol_errors=None if ref_bits is None else int(ref_bits.size),
        n_reference_bits=0 if ref_bits is None else int(ref_bits.size),
        reference=reference,
    )


def _check_request(
    protocol: Protocol, method: str, polarity: int | None, reference: Frame | None, settings: DecoderSettings | None
) -> DecoderSettings:
    """The decoder settings to use, after checking the arguments of :func:`decode` that are not the signal."""
    st = settings or DecoderSettings()
    if not isinstance(st, DecoderSettings):
        raise WavecodeError(f"settings must be a DecoderSettings, got {type(st).__name__}")
    if not isinstance(protocol, Protocol):
        raise WavecodeError(f"protocol must be a Protocol, got {type(protocol).__name__}")
    if method not in DECODE_METHODS:
        raise WavecodeError(f"method must be one of {list(DECODE_METHODS)}, got {method!r}")
    if polarity is not None and (isinstance(polarity, bool) or polarity not in (1, -1)):
        raise WavecodeError(f"polarity must be +1, -1 or None, got {polarity!r}")
    if reference is not None and (not isinstance(reference, Frame) or reference.format != protocol.format):
        raise WavecodeError("reference must be a Frame in the protocol's format")
    return st


# ---------------------------------------------------------------------------------------------------
def decode(
    t,
    y,
    protocol: Protocol,
    *,
    method: str = "threshold",
    polarity: int | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    valid=None,
    reference: Frame | None = None,
    settings: DecoderSettings | None = None,
) -> DecodeResult:
    """Decode the first frame of ``protocol`` in the signal ``(t, y)`` (see the module docstring).

    Parameters
    ----------
    t : array_like
        Sample times, s, strictly increasing (uneven spacing is fine).
    y : array_like
        Signal values (any unit: m^3/h, MPa); NaN marks a lost sample.
    protocol : Protocol
        Bit period, line code and frame format agreed by both ends.
    method : str
        "threshold" (flow-adaptive double threshold on the settled part) or "matched" (matched filter).
    polarity : int, optional
        +1 if a high chip raises the signal (a layer's flow in ``Q``), -1 if it lowers it (``P0``, ``P`` for an
        opening nozzle); None: found from the sign of the preamble correlation.
    t_start, t_end : float, optional
        Time slot to search, s (default: the whole record).
    valid : array_like of bool, optional
        False for samples to ignore (e.g. held samples, ``anom.held``).
    reference : Frame, optional
        The frame that was sent, to count symbol errors (testing only; it does not help the decoding).
    settings : DecoderSettings, optional

    Returns
    -------
    DecodeResult
        Its ``verdict`` says whether the frame was read; failures are not raised (see ``raise_for_verdict``).

    Raises
    ------
    WavecodeError
        Bad input: arrays of different length, non-increasing times, an unknown method, a bad polarity.
    """
    st = _check_request(protocol, method, polarity, reference, settings)
    tt, yy = _as_signal(t, y, valid)
    sig = _Signal(tt, yy)
    t_lo, t_hi = _time_slot(tt, t_start, t_end)
    preamble = _chips(protocol.format.preamble_bits, protocol.code)
    ref_bits = np.asarray(reference.body, dtype=np.int8) if reference is not None else None
    n_ref = 0 if ref_bits is None else int(ref_bits.size)

    sync = _find_preamble(sig, t_lo, t_hi, protocol, polarity, st)  # step 2: the frame start
    if not sync.found:
        return _no_preamble(sync, method, protocol, reference, ref_bits)
    req = _Request(sig, t_lo, t_hi, preamble, protocol, method, st)
    run = _decide_frame(req, sync, n_ref)  # steps 3 to 5
    levels = _levels(req, sync, run)  # step 4 (settled windows)
    slot_cut = t_end is not None and t_end < tt[-1]
    out = _outcome(run, protocol.format, t_hi, slot_cut, levels, sync.t0, st)  # step 6 and the verdict
    return DecodeResult(
        verdict=out.verdict,
        detail=out.detail,
        method=method,
        protocol=protocol,
        bits=np.asarray(run.bits, dtype=np.int8),
        payload=out.payload,
        crc_received=out.crc_received,
        crc_computed=out.crc_computed,
        decisions=_decisions(run),
        polarity=sync.polarity,
        correlation=sync.rho,
        detection=sync.stat,
        t_first_pulse_s=sync.t0,
        t_onset_s=levels.t_onset,
        t_last_bit_s=out.t_last_bit_s,
        low=levels.low,
        high=levels.high,
        noise_std=levels.noise_std,
        snr_db=levels.snr_db,
        snr_symbol_db=levels.snr_symbol_db,
        n_frame_bits=run.n_frame,
        symbol_errors=_symbol_errors(run.bits, ref_bits),
        n_reference_bits=n_ref,
        reference=reference,
    )


def subtract_code(t, y, result: DecodeResult, tau_s: float | None = None) -> np.ndarray:
    """The signal with a decoded code removed (successive interference cancellation).

    The decoded frame (preamble and decided bits) is rebuilt as a +-1 square wave through a first-order lag of
    time constant ``tau``, starting at ``result.t_first_pulse_s - tau ln 2`` (the correlation peak of a lagged
    code sits ``tau ln 2`` after its transitions), scaled by the least-squares gain over the frame's span (with
    an offset, so what else is in the signal does not bias it) and subtracted from ``y``. ``tau`` is ``tau_s``,
    or when None the best of 0 .. 1 chip in steps of 1/20 chip (least squares over the frame's span).

    Raises
    ------
    WavecodeError
        ``result`` has no frame, or the arrays are bad.

    Parameters
    ----------
    t : array_like
        Sample times, s.
    y : array_like
        The signal, in its unit.
    result : DecodeResult
        The decoded code to remove (:func:`decode` of ``t``, ``y``).
    tau_s : float, optional
        The channel's lag, s (default: fitted, see above).
    """
    if not isinstance(result, DecodeResult) or result.polarity == 0:
        raise WavecodeError("subtract_code needs the result of a decode that found a frame")
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.shape != y.shape or t.ndim != 1:
        raise WavecodeError(f"t and y must be 1-D arrays of the same length, got {t.shape} and {y.shape}")
    if tau_s is not None and (
        isinstance(tau_s, bool) or not isinstance(tau_s, int | float) or not (math.isfinite(tau_s) and tau_s >= 0)
    ):
        raise WavecodeError(f"tau_s must be a finite number >= 0 s or None, got {tau_s!r}")
    p = result.protocol
    bits = list(p.format.preamble_bits) + [int(b) for b in result.bits]
    chips = _chips(bits, p.code)
    c = p.chip_s
    steps = np.diff(np.concatenate(([0.0], chips, [0.0])))
    span = (t >= result.t_first_pulse_s - c) & (t <= result.t_first_pulse_s + (chips.size + 2) * c)
    ok = np.isfinite(y)

    def wave(tau: float) -> np.ndarray:
        """The +-1 chips through the lag, exactly at the sample times (a sum of step responses)."""
        edges = result.t_first_pulse_s - tau * math.log(2) + c * np.arange(chips.size + 1)
        out = np.zeros_like(t)
        for te, dv in zip(edges, steps, strict=True):
            dt = t - te
            on = dt >= 0
            out[on] += dv * (1 - np.exp(-dt[on] / tau)) if tau > 0 else dv
        return out

    def fit(tau: float) -> tuple[float, float]:
        w = wave(tau)
        m = span & ok
        X = np.column_stack([np.ones(int(m.sum())), w[m]])
        coef, *_ = np.linalg.lstsq(X, y[m], rcond=None)
        return float(coef[1]), float(((y[m] - X @ coef) ** 2).sum())

    taus = [float(tau_s)] if tau_s is not None else list(np.linspace(0.0, c, 21))
    fits = [fit(tau) for tau in taus]
    best = int(np.argmin([f[1] for f in fits]))
    return y - fits[best][0] * wave(taus[best])


def decode_many(
    t,
    y,
    protocols,
    *,
    method: str = "threshold",
    polarity=None,
    slots=None,
    valid=None,
    references=None,
    settings: DecoderSettings | None = None,
) -> list[DecodeResult]:
    """Decode several simultaneous codes from one signal by successive interference cancellation.

    Parameters
    ----------
    t, y : array_like
        The signal, as for :func:`decode`.
    protocols : sequence of Protocol
        One per code (codes with the same protocol need different ``slots``).
    method : str
        Decision method, as for :func:`decode`.
    polarity : int or sequence, optional
        One polarity for all codes, or one per code (None: found from the preamble).
    slots : sequence of (t_start, t_end), optional
        Time slot per code (None entries: the whole record).
    valid : array_like of bool, optional
    references : sequence of Frame, optional
        The frames sent, per code, for the error counts (testing only).
    settings : DecoderSettings, optional

    Returns
    -------
    list of DecodeResult
        In the order of ``protocols``. Each code is decoded from the signal with every code accepted before it
        removed (:func:`subtract_code`).
    """
    protocols = list(protocols)
    n = len(protocols)
    if n == 0:
        raise WavecodeError("protocols must hold at least one Protocol")

    def per_code(name: str, v: Any) -> list[Any]:
        """``v`` as one entry per code: a single value (None or a polarity) repeated, or its entries."""
        if v is None or isinstance(v, int | np.integer):
            return [v] * n
        v = list(v)
        if len(v) != n:
            raise WavecodeError(f"{name} must have one entry per protocol ({n}), got {len(v)}")
        return v

    pols = per_code("polarity", polarity)
    slot_of: list[Any] = per_code("slots", slots) if slots is not None else [None] * n
    refs: list[Any] = per_code("references", references) if references is not None else [None] * n
    tt = np.asarray(t, dtype=float)
    residual = np.asarray(y, dtype=float).copy()
    done: dict[int, DecodeResult] = {}
    while len(done) < n:
        trial = {}
        for i in range(n):
            if i in done:
                continue
            t0, t1 = slot_of[i] if slot_of[i] is not None else (None, None)
            trial[i] = decode(
                tt,
                residual,
                protocols[i],
                method=method,
                polarity=pols[i],
                t_start=t0,
                t_end=t1,
                valid=valid,
                reference=refs[i],
                settings=settings,
            )
        ok = [i for i, r in trial.items() if r.ok]
        if not ok:
            done.update(trial)  # nothing more can be removed: the rest is reported as decoded now
            break
        best = max(ok, key=lambda i: trial[i].snr_symbol_db)
        done[best] = trial[best]
        residual = subtract_code(tt, residual, trial[best])
    return [done[i] for i in range(n)]
