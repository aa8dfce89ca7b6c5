"""Quality figures of a wave code, pure functions of a run's columns and of decode results.

Paper, Sec. 4.2: the quality of a generated wave code is its generation time and its closeness to the standard
square wave (Figs. 15-16); overshoot and oscillation "destroy the wave code curve structure" and cause symbol
errors, and a smaller valve stroke saves power. The figures:

* :func:`square_wave_fidelity` - normalised RMS error against the ideal square wave, and per transition the
  delay (to 10 %), the rise time (10 % to 90 %) and the overshoot.
* :func:`symbol_errors`, :func:`symbol_error_rate`, :func:`frame_success` - against what was sent.
* :func:`bits_per_minute` and ``DecodeResult.transmission_time_s`` - first pulse to the last decided bit.
* :func:`valve_travel_per_bit` - ``sum |delta beta|`` over the frame divided by its bits.
* :func:`command_delivery_time_s` - the time to deliver one 32-bit command (address, value, CRC-8).

Time integrals use the zero-order hold of the samples (as :func:`cosim.metrics.iae`): sample ``k`` holds over
``[t_k, t_{k+1})``, clipped to the window; crossing times are interpolated linearly between samples.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .decoder import DecodeResult
from .exceptions import WavecodeError
from .protocol import COMMAND_FORMAT, FrameFormat

__all__ = [
    "Fidelity",
    "Transition",
    "bits_per_minute",
    "command_delivery_time_s",
    "frame_success",
    "square_wave_fidelity",
    "symbol_error_rate",
    "symbol_errors",
    "valve_travel_per_bit",
]


def _times(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise WavecodeError(f"t must be a 1-D array of at least 2 sample times, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise WavecodeError("t must be finite")
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        k = int(bad[0])
        raise WavecodeError(f"t must increase strictly, got t[{k}] = {float(t[k])!r} then {float(t[k + 1])!r}")
    return t


def _column(name: str, v, t: np.ndarray) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape[0:1] != t.shape:
        raise WavecodeError(f"{name} must have one value per sample time ({t.size}), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise WavecodeError(f"{name} must be finite, got {int((~np.isfinite(a)).sum())} non-finite values")
    return a


def _window(t: np.ndarray, t_start, t_end) -> tuple[float, float]:
    lo = float(t[0]) if t_start is None else float(t_start)
    hi = float(t[-1]) if t_end is None else float(t_end)
    if not (math.isfinite(lo) and math.isfinite(hi)) or not hi > lo:
        raise WavecodeError(f"the window [t_start, t_end] must be finite with t_end > t_start, got [{lo!r}, {hi!r}]")
    return lo, hi


@dataclass(frozen=True)
class Transition:
    """One level change of the ideal square wave and the response to it."""

    t_s: float
    """Time of the ideal change, s (the first sample at the new level)."""
    before: float
    """The ideal level before the change."""
    after: float
    """The ideal level after it."""
    delay_s: float
    """From the change to the response's first crossing of 10 % of the step, s (NaN if never)."""
    rise_time_s: float
    """From 10 % to the first crossing of 90 % of the step, s (NaN if 90 % is not reached before the next change)."""
    overshoot_pct: float
    """``100 * max(0, max s*(y - after)) / |after - before|`` until the next change, %."""


@dataclass(frozen=True)
class Fidelity:
    """Closeness of a response to its ideal square wave."""

    nrmse: float
    """RMS of ``y - ideal`` over the window divided by the ideal's peak-to-peak swing (0: a perfect square wave)."""
    transitions: tuple[Transition, ...]
    """Every level change of the ideal wave in the window, in time order."""

    @property
    def mean_rise_time_s(self) -> float:
        """Mean rise time over the transitions (NaN if one did not reach 90 %, or there are none)."""
        return float(np.mean([x.rise_time_s for x in self.transitions])) if self.transitions else math.nan

    @property
    def max_overshoot_pct(self) -> float:
        return max((x.overshoot_pct for x in self.transitions), default=math.nan)


def _crossing(t: np.ndarray, x: np.ndarray, level: float) -> float:
    """First time after ``t[1]`` (the change) that ``x`` reaches ``level``, interpolated linearly from ``t[0]``
    (the last sample before the change) and not earlier than the change; NaN if never."""
    idx = np.nonzero(x[1:] >= level)[0]
    if idx.size == 0:
        return math.nan
    k = int(idx[0]) + 1
    x0, x1 = x[k - 1], x[k]
    if x0 >= level:  # already past the level when the change came (the previous level was never reached)
        return float(t[k] if k > 1 else t[1])
    return max(float(t[1]), float(t[k - 1] + (level - x0) / (x1 - x0) * (t[k] - t[k - 1])))


def square_wave_fidelity(t, y, ideal, t_start: float | None = None, t_end: float | None = None) -> Fidelity:
    """How well ``y`` follows the ideal square wave ``ideal`` (e.g. ``q[3]`` against ``r[3]`` of a run, or the
    ideal of a :class:`WaveCode` from ``code.ideal(t, before)``).

    Parameters
    ----------
    t : array_like
        Sample times, s.
    y : array_like
        Response (the layer flow, the whole-well flow, ...).
    ideal : array_like
        Ideal square wave at the same times (same unit); its changes are the transitions.
    t_start, t_end : float, optional
        Window, s (default: the whole record); the transitions counted are the changes of ``ideal`` inside it,
        each followed up to the next change or the window's end.

    Returns
    -------
    Fidelity

    Raises
    ------
    WavecodeError
        Mismatched lengths, non-finite values, a bad window, or an ideal without a swing in the window.
    """
    t = _times(t)
    y = _column("y", y, t)
    r = _column("ideal", ideal, t)
    if y.ndim != 1 or r.ndim != 1:
        raise WavecodeError("y and ideal must be 1-D")
    lo, hi = _window(t, t_start, t_end)
    # zero-order hold weights, clipped to the window
    left = np.maximum(t, lo)
    right = np.minimum(np.append(t[1:], t[-1]), hi)
    w = np.maximum(right - left, 0.0)
    if w.sum() <= 0:
        raise WavecodeError(f"no sample holds inside the window [{lo:g}, {hi:g}] s")
    inside = (t >= lo) & (t <= hi)
    swing = float(r[inside].max() - r[inside].min()) if inside.any() else 0.0
    if swing <= 0:
        raise WavecodeError(f"ideal has no swing inside the window [{lo:g}, {hi:g}] s: it is not a square wave there")
    nrmse = math.sqrt(float((w * (y - r) ** 2).sum() / w.sum())) / swing
    changes = [k for k in range(1, t.size) if r[k] != r[k - 1] and lo <= t[k] < hi]
    out = []
    for j, k in enumerate(changes):
        k_next = changes[j + 1] if j + 1 < len(changes) else int(np.searchsorted(t, hi, side="right"))
        before, after = float(r[k - 1]), float(r[k])
        step = after - before
        seg = slice(k - 1, max(k_next, k + 1))  # from the last sample before the change
        ts, x = t[seg], (y[seg] - before) / step
        t10 = _crossing(ts, x, 0.1)
        t90 = _crossing(ts, x, 0.9)
        over = max(0.0, float(np.max(x[1:]) - 1.0)) * 100.0 if x.size > 1 else 0.0
        out.append(
            Transition(
                t_s=float(t[k]),
                before=before,
                after=after,
                delay_s=t10 - float(t[k]) if math.isfinite(t10) else math.nan,
                rise_time_s=t90 - t10 if math.isfinite(t90) and math.isfinite(t10) else math.nan,
                overshoot_pct=over,
            )
        )
    return Fidelity(nrmse=nrmse, transitions=tuple(out))


def _bits(name: str, v) -> np.ndarray:
    try:
        a = np.asarray([int(x) for x in v], dtype=np.int8)
    except (TypeError, ValueError):
        raise WavecodeError(f"{name} must be a sequence of 0/1 bits") from None
    if a.size and not np.isin(a, (0, 1)).all():
        raise WavecodeError(f"{name} must hold only 0 and 1")
    return a


def symbol_errors(decoded, reference) -> int:
    """Bits of ``reference`` that ``decoded`` got wrong or did not decide (``decoded`` may be shorter).

    Parameters
    ----------
    decoded : sequence of int
        The decided bits (may be shorter than ``reference``).
    reference : sequence of int
        The bits sent.
    """
    d, r = _bits("decoded", decoded), _bits("reference", reference)
    n = min(d.size, r.size)
    return int((d[:n] != r[:n]).sum() + (r.size - n))


def symbol_error_rate(decoded, reference) -> float:
    """``symbol_errors / len(reference)``.

    Parameters
    ----------
    decoded : sequence of int
        The decided bits (may be shorter than ``reference``).
    reference : sequence of int
        The bits sent.
    """
    r = _bits("reference", reference)
    if r.size == 0:
        raise WavecodeError("reference must hold at least one bit")
    return symbol_errors(decoded, r) / r.size


def frame_success(results: Iterable[DecodeResult]) -> float:
    """Share of the decode results whose verdict is ok (0..1).

    Parameters
    ----------
    results : iterable of DecodeResult
        Decoded frames.
    """
    rs = list(results)
    if not rs or not all(isinstance(r, DecodeResult) for r in rs):
        raise WavecodeError("results must be a non-empty sequence of DecodeResult")
    return sum(r.ok for r in rs) / len(rs)


def bits_per_minute(result: DecodeResult) -> float:
    """Payload bits per minute of a decoded frame: ``8 len(payload) * 60 / transmission time`` (0 if not ok).

    Parameters
    ----------
    result : DecodeResult
        A decoded frame.
    """
    if not isinstance(result, DecodeResult):
        raise WavecodeError(f"result must be a DecodeResult, got {type(result).__name__}")
    if not result.ok or result.payload is None:  # an ok frame was read to its end: it has its payload
        return 0.0
    return 8 * len(result.payload) * 60.0 / result.transmission_time_s


def valve_travel_per_bit(t, beta, t_start: float, t_end: float, n_bits: int) -> float:
    """Valve travel per bit: ``sum_k sum_i |beta_i[k] - beta_i[k-1]|`` over the samples ``t_start < t_k <= t_end``,
    divided by ``n_bits``.

    Parameters
    ----------
    t : array_like
        Sample times, s.
    beta : array_like, shape (n,) or (n, m)
        Opening(s) moved to send the code (the layer's nozzle command ``u[i]`` or stem ``beta_act[i]``, or the
        ground valve for a download), fraction 0..1.
    t_start, t_end : float
        The frame's window, s (e.g. ``code.t_s`` and the decoder's ``t_last_bit_s``).
    n_bits : int
        Bits the frame carried (e.g. ``code.n_bits``).
    """
    t = _times(t)
    b = _column("beta", beta, t)
    if b.ndim not in (1, 2):
        raise WavecodeError(f"beta must be 1-D or 2-D, got ndim {b.ndim}")
    if isinstance(n_bits, bool) or not isinstance(n_bits, int | np.integer) or n_bits < 1:
        raise WavecodeError(f"n_bits must be an integer >= 1, got {n_bits!r}")
    lo, hi = _window(t, t_start, t_end)
    k = np.nonzero((t[1:] > lo) & (t[1:] <= hi))[0] + 1
    travel = float(np.abs(b[k] - b[k - 1]).sum())
    return travel / int(n_bits)


def command_delivery_time_s(Ts_s: float, delay_s: float = 0.0, fmt: FrameFormat = COMMAND_FORMAT) -> float:
    """Time to deliver one 32-bit command at the bit period ``Ts_s``: its frame (preamble and 32 bits) on the line
    plus the channel ``delay_s`` (from the first pulse sent to the last bit decided; a decode gives it measured as
    ``DecodeResult.transmission_time_s`` plus the delay to the first pulse received), s.

    Parameters
    ----------
    Ts_s : float
        Bit period, s.
    delay_s : float
        The channel's delay, s.
    fmt : FrameFormat
        The command's frame format.
    """
    if isinstance(Ts_s, bool) or not isinstance(Ts_s, int | float) or not (math.isfinite(Ts_s) and Ts_s > 0):
        raise WavecodeError(f"Ts_s must be a finite number > 0 s, got {Ts_s!r}")
    if (
        isinstance(delay_s, bool)
        or not isinstance(delay_s, int | float)
        or not (math.isfinite(delay_s) and delay_s >= 0)
    ):
        raise WavecodeError(f"delay_s must be a finite number >= 0 s, got {delay_s!r}")
    if not isinstance(fmt, FrameFormat) or fmt.payload_bytes is None:
        raise WavecodeError("fmt must be a fixed-length FrameFormat (the command's)")
    return fmt.n_bits(fmt.payload_bytes) * float(Ts_s) + float(delay_s)
