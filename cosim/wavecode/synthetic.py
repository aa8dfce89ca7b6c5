"""Synthetic wave-code signals with known impairments, and the comparison of the two decision methods.

:func:`synthesize` turns a :class:`WaveCode` into what a sensor would record: the ideal square wave, shaped by
the response of a controlled flow (a first-order lag ``tau_s``, or an underdamped second-order response with
``zeta`` and ``omega_n``, after a dead time ``delay_s``), scaled by the channel's ``gain`` (negative for a
pressure that falls when the flow rises), plus a baseline drift ``drift_per_s`` (the pump head decaying), Gaussian
noise and quantisation, at the given (possibly uneven, :func:`uneven_times`) sample times; :func:`hold_samples`
then holds chosen samples at their previous value.
The response is computed exactly for piecewise-constant input (zero-order-hold discretisation on a fine grid
with every chip boundary on a grid point, then linear interpolation to the sample times), so the signals are
independent of the decoder's own signal model.

``python -m cosim.wavecode.synthetic`` prints the symbol error rate of both decision methods against the SNR and
against the ratio of the chip length to the lag (:func:`compare_methods`).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
from scipy import signal as sps

from .decoder import DECODE_METHODS, DecoderSettings, decode
from .exceptions import WavecodeError
from .protocol import line_encode
from .schedule import WaveCode

__all__ = ["compare_methods", "hold_samples", "main", "synthesize", "uneven_times"]


def _check(name: str, v, lo: float = 0.0, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise WavecodeError(f"{name} must be a finite number, got {v!r}")
    if v < lo or (lo_open and v == lo):
        raise WavecodeError(f"{name} must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    return float(v)


def _response(u: np.ndarray, h: float, tau_s: float, zeta: float | None, omega_n: float | None) -> np.ndarray:
    """Unit-gain response to the piecewise-constant input ``u`` on a grid of step ``h``, from rest at ``u[0]``."""
    if zeta is not None and omega_n is not None:  # given together (checked by synthesize)
        num, den = [omega_n**2], [1.0, 2.0 * zeta * omega_n, omega_n**2]
    elif tau_s > 0:
        num, den = [1.0], [tau_s, 1.0]
    else:
        return u.copy()
    bd, ad, _ = sps.cont2discrete((num, den), h, method="zoh")
    bd = np.atleast_1d(np.squeeze(bd))
    du = u - u[0]
    return u[0] + sps.lfilter(bd, ad, du)


def _sent_chips(code: WaveCode, flip_bits) -> np.ndarray:
    n_pre = len(code.frame.format.preamble_bits)
    bits = list(code.frame.bits)
    for j in flip_bits:
        if isinstance(j, bool) or not isinstance(j, int | np.integer) or not 0 <= j < len(bits) - n_pre:
            raise WavecodeError(f"flip_bits: a bit index must be in 0..{len(bits) - n_pre - 1}, got {j!r}")
        bits[n_pre + j] ^= 1
    return line_encode(bits, code.protocol.code)


def _input_on_grid(code: WaveCode, chips: np.ndarray, n_before: int, n: int, per_chip: int, before: float):
    """The square wave of ``chips`` on a grid of ``per_chip`` points per chip whose point ``n_before`` is the code's
    start (by index, so every chip boundary is a grid point)."""
    lo, hi = code.levels(before)
    high = chips.astype(bool) != code.invert
    k = (np.arange(n) - n_before) // per_chip
    inside = (k >= 0) & (k < chips.size)
    out = np.full(n, float(before))
    out[inside] = np.where(high[k[inside]], hi, lo)
    return out


def synthesize(
    code: WaveCode,
    t,
    before: float,
    *,
    gain: float = 1.0,
    offset: float = 0.0,
    tau_s: float = 0.0,
    zeta: float | None = None,
    omega_n: float | None = None,
    delay_s: float = 0.0,
    drift_per_s: float = 0.0,
    noise_std: float = 0.0,
    quantization: float = 0.0,
    flip_bits=(),
    rng: np.random.Generator | int | None = None,
) -> np.ndarray:
    """The recorded signal of ``code`` at the sample times ``t``.

    ``y = offset + gain * response(ideal square wave) + drift_per_s * (t - code.t_s) + noise``, quantised.

    Parameters
    ----------
    code : WaveCode
    t : array_like
        Sample times, s (increasing).
    before : float
        Set-point under the code (the value outside it), in the code's unit.
    gain, offset : float
        Channel: signal = offset + gain * set-point response (gain < 0: a pressure falling with the flow).
    tau_s : float
        First-order lag time constant, s (0: none).
    zeta, omega_n : float, optional
        Second-order response instead (damping ratio, natural frequency rad/s; zeta < 1 overshoots).
    delay_s : float
        Dead time, s.
    drift_per_s : float
        Linear baseline drift from ``code.t_s``, signal unit per s.
    noise_std : float
        White Gaussian noise per sample, signal unit.
    quantization : float
        Resolution of the recorded value (0: none).
    flip_bits : sequence of int
        Frame bits (counted after the preamble) sent inverted: exactly that many symbol errors against the frame
        (the CRC is not recomputed).
    rng : Generator or int, optional
        Noise source (an int seeds one).
    """
    if not isinstance(code, WaveCode):
        raise WavecodeError(f"code must be a WaveCode, got {type(code).__name__}")
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
        raise WavecodeError("t must be a 1-D array of at least 2 strictly increasing times")
    for name, v in (("tau_s", tau_s), ("delay_s", delay_s), ("noise_std", noise_std), ("quantization", quantization)):
        _check(name, v)
    for name, v in (("gain", gain), ("offset", offset), ("drift_per_s", drift_per_s), ("before", before)):
        _check(name, v, -math.inf)
    if (zeta is None) != (omega_n is None):
        raise WavecodeError("give both zeta and omega_n for a second-order response, or neither")
    if omega_n is not None:
        _check("zeta", zeta, 0.0, lo_open=True)
        _check("omega_n", omega_n, 0.0, lo_open=True)
    # fine grid: at least 64 points per chip and 50 per time constant, a chip boundary on every chip-th point
    c = code.chip_s
    per_chip = 64
    if tau_s > 0:
        per_chip = max(per_chip, math.ceil(50 * c / tau_s))
    if omega_n is not None:
        per_chip = max(per_chip, math.ceil(50 * c * omega_n))
    h = c / per_chip
    start = code.t_s + delay_s  # the first chip as it arrives
    n_before = max(math.ceil((start - t[0]) / h), 0) + 1
    n = n_before + math.ceil((t[-1] - start) / h) + 2
    grid = start + h * (np.arange(n) - n_before)
    u = _input_on_grid(code, _sent_chips(code, flip_bits), n_before, n, per_chip, before)
    resp = _response(u, h, tau_s, zeta, omega_n)
    y = offset + gain * np.interp(t, grid, resp) + drift_per_s * (t - code.t_s)
    if noise_std:
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        y = y + gen.normal(0.0, noise_std, t.size)
    if quantization:
        y = np.round(y / quantization) * quantization
    return y


def uneven_times(t0: float, t1: float, mean_dt: float, jitter: float, rng) -> np.ndarray:
    """Sample times from ``t0`` to ``t1``: ``t0 + k mean_dt + U(-jitter, jitter) * mean_dt`` (jitter < 0.5).

    Parameters
    ----------
    t0, t1 : float
        First and last time, s.
    mean_dt : float
        Mean sampling period, s.
    jitter : float
        Jitter, fraction of ``mean_dt`` (< 0.5).
    rng : numpy.random.Generator
        The random draws.
    """
    _check("mean_dt", mean_dt, 0.0, lo_open=True)
    if not 0 <= jitter < 0.5:
        raise WavecodeError(f"jitter must be in [0, 0.5), got {jitter!r}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    k = np.arange(math.floor((t1 - t0) / mean_dt) + 1)
    return t0 + mean_dt * (k + gen.uniform(-jitter, jitter, k.size))


def hold_samples(y, held) -> np.ndarray:
    """``y`` with every sample flagged in ``held`` replaced by the last sample not held (a held measurement).

    Parameters
    ----------
    y : array_like
        The samples.
    held : array_like of bool
        The samples to replace, same length.
    """
    y = np.asarray(y, dtype=float).copy()
    held = np.asarray(held, dtype=bool)
    if held.shape != y.shape:
        raise WavecodeError(f"held must have the shape of y {y.shape}, got {held.shape}")
    idx = np.where(~held, np.arange(y.size), 0)
    np.maximum.accumulate(idx, out=idx)
    return y[idx]


# ---------------------------------------------------------------------------------------------------
# comparison of the decision methods
# ---------------------------------------------------------------------------------------------------
_TS = 20.0
"""Bit period of the comparison, s (sampled every 1 s: 20 samples per bit)."""
_GAIN = -0.8
"""Channel of the comparison: a pressure-like signal falling with the flow."""


def _trial(code_name, method, snr_db, ts_over_tau, seed, n_bytes, settings) -> tuple[int, int, bool, bool]:
    """One frame: (symbol errors, reference bits, preamble found, frame ok)."""
    rng = np.random.default_rng(seed)
    message = bytes(rng.integers(0, 256, n_bytes, dtype=np.uint8))
    code = WaveCode.from_message(message, 200.0, _TS, code=code_name, low=3.0, high=3.7)
    a = 0.35 * abs(_GAIN)  # received half-swing
    noise = a / 10 ** (snr_db / 20)
    t = np.arange(0.0, code.end_s + 200.0, 1.0)
    y = synthesize(
        code, t, 3.0, gain=_GAIN, offset=13.0, tau_s=_TS / ts_over_tau, noise_std=noise, drift_per_s=-2e-4, rng=rng
    )
    r = decode(t, y, code.protocol, method=method, reference=code.frame, settings=settings)
    if r.symbol_errors is None:  # counted whenever a reference is given
        raise WavecodeError("internal: a decode against a reference frame did not count its symbol errors")
    return int(r.symbol_errors), int(r.n_reference_bits), r.polarity != 0, r.ok


def compare_methods(
    snr_db=(-9.0, -6.0, -3.0, 0.0, 3.0, 6.0),
    ts_over_tau=(1.0, 1.5, 2.0, 3.0, 4.0, 8.0),
    trials: int = 10,
    n_bytes: int = 8,
    seed: int = 0,
    snr_ref_db: float = 6.0,
    tau_ref: float = 8.0,
    settings: DecoderSettings | None = None,
) -> list[dict]:
    """Symbol error rate and frame success of both decision methods, for both line codes.

    Frames of ``n_bytes`` random bytes (Ts = 20 s, a swing of 0.7 through a pressure-like channel of gain -0.8
    with a slow drift, a first-order lag, sampled every 1 s) in two sweeps: against the per-sample SNR
    ``20 log10(a / sigma)`` (``a`` the received half-swing) at ``Ts / tau = tau_ref``, and against ``Ts / tau``
    (bit period over the lag time constant, the same for both codes: Manchester's chips are half as long) at
    ``snr_ref_db``. Every (code, method) pair sees the same messages and noise (same seeds). The decoder gets no
    SNR floor (``min_snr_db`` very low) so that the rates measure the decisions themselves.

    Returns
    -------
    list of dict
        One row per (sweep, value, code, method): ``sweep`` ("snr_db" or "ts_over_tau"), ``value``, ``code``,
        ``method``, ``ser`` (symbol error rate over the frames whose preamble was found, NaN if none),
        ``sync`` (share of frames whose preamble was found), ``frames_ok`` (share decoded with a valid CRC),
        ``bits`` (reference bits counted in ``ser``).

    Parameters
    ----------
    snr_db : sequence of float
        The per-sample SNRs of the first sweep, dB.
    ts_over_tau : sequence of float
        The ratios Ts / tau of the second sweep.
    trials : int
        Frames per point.
    n_bytes : int
        Payload bytes per frame.
    seed : int
        Seed of the messages and the noise.
    snr_ref_db : float
        The SNR of the second sweep, dB.
    tau_ref : float
        The Ts / tau of the first sweep.
    settings : DecoderSettings, optional
        Decoder settings (default: the defaults, with no SNR floor).
    """
    st = settings or DecoderSettings(min_snr_db=-100.0)
    rows = []
    sweeps = [("snr_db", v, v, tau_ref) for v in snr_db] + [("ts_over_tau", v, snr_ref_db, v) for v in ts_over_tau]
    for sweep, value, snr, ratio in sweeps:
        for code_name in ("nrz", "manchester"):
            for method in DECODE_METHODS:
                err = bits = synced = ok = 0
                for k in range(trials):
                    e, b, found, good = _trial(code_name, method, snr, ratio, seed + k, n_bytes, st)
                    if found:
                        err, bits, synced = err + e, bits + b, synced + 1
                    ok += good
                rows.append(
                    {
                        "sweep": sweep,
                        "value": value,
                        "code": code_name,
                        "method": method,
                        "ser": err / bits if bits else math.nan,
                        "sync": synced / trials,
                        "frames_ok": ok / trials,
                        "bits": bits,
                    }
                )
    return rows


def _print_table(rows: list[dict], sweep: str, title: str, out) -> None:
    sel = [r for r in rows if r["sweep"] == sweep]
    values = sorted({r["value"] for r in sel})
    pairs = [(c, m) for c in ("nrz", "manchester") for m in DECODE_METHODS]
    print(title, file=out)
    print(f"{sweep:>12} " + " ".join(f"{c + '/' + m:>22}" for c, m in pairs), file=out)
    for v in values:
        cells = []
        for c, m in pairs:
            r = next(x for x in sel if x["value"] == v and x["code"] == c and x["method"] == m)
            cells.append(f"{r['ser']:.4f} {100 * r['frames_ok']:3.0f}% {100 * r['sync']:3.0f}%")
        print(f"{v:>12g} " + " ".join(f"{x:>22}" for x in cells), file=out)
    print(file=out)


def main(argv=None) -> int:
    """Print the comparison of the decision methods: symbol error rate, share of frames ok, share synchronised."""
    p = argparse.ArgumentParser(prog="python -m cosim.wavecode.synthetic", description=main.__doc__)
    p.add_argument("--trials", type=int, default=10, help="frames per point (default 10)")
    p.add_argument("--bytes", type=int, default=8, dest="n_bytes", help="payload bytes per frame (default 8)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.trials < 1 or not 1 <= args.n_bytes <= 64:
        print("error: --trials must be >= 1 and --bytes in 1..64", file=sys.stderr)
        return 2
    rows = compare_methods(trials=args.trials, n_bytes=args.n_bytes, seed=args.seed)
    n = 8 + 8 * args.n_bytes + 16
    print(
        f"{args.trials} frames of {args.n_bytes} random bytes ({n} bits after the preamble) per point, Ts = {_TS:g} s "
        f"sampled every 1 s, channel gain {_GAIN:g}, first-order lag tau, slow drift.\n"
        "Each cell: symbol error rate (over synchronised frames), frames decoded ok, frames synchronised.\n"
    )
    _print_table(rows, "snr_db", "vs per-sample SNR 20 log10(a / sigma), dB, at Ts / tau = 8:", sys.stdout)
    _print_table(rows, "ts_over_tau", "vs Ts / tau (bit period over lag time constant), at 6 dB:", sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
