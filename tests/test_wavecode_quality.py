"""Quality figures against analytic results (first- and second-order step responses) and hand counts; the
synthetic signal generator against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.wavecode import (
    COMMAND_FORMAT,
    WaveCode,
    WavecodeError,
    bits_per_minute,
    command_delivery_time_s,
    decode,
    frame_success,
    square_wave_fidelity,
    symbol_error_rate,
    symbol_errors,
    valve_travel_per_bit,
)
from cosim.wavecode.synthetic import compare_methods, hold_samples, synthesize, uneven_times


def _nrz(message="A", Ts=100.0, t_s=100.0):
    return WaveCode.from_message(message, t_s, Ts, code="nrz", low=3.0, high=3.7)


def test_fidelity_of_the_ideal_wave_is_perfect():
    wc = _nrz()
    t = np.arange(0.0, wc.end_s + 200.0, 1.0)
    r = wc.ideal(t, 3.0)
    fid = square_wave_fidelity(t, r, r)
    assert fid.nrmse == 0.0
    # the code starts high (Barker-13 opens with 1) above the level before it, and ends on the CRC's last bit
    changes = [wc.t_s, *wc.transitions().tolist()] + ([wc.end_s] if wc.chips[-1] else [])
    assert [x.t_s for x in fid.transitions] == changes
    assert all(x.overshoot_pct == 0.0 and x.delay_s == 0.0 and x.rise_time_s == 0.0 for x in fid.transitions)


def test_first_order_lag_against_closed_form():
    """y = 1 - exp(-t/tau): 10 % at tau ln(10/9), 90 % at tau ln 10, rise time tau ln 9, no overshoot; and the
    squared error of one step integrates to tau/2, so over transitions far apart
    nrmse = sqrt(n tau / 2 / T) (swing 1)."""
    wc = _nrz(Ts=100.0)
    tau = 5.0
    t = np.arange(0.0, wc.end_s + 200.0, 0.01)
    r = wc.ideal(t, 3.0)
    y = synthesize(wc, t, 3.0, tau_s=tau)
    fid = square_wave_fidelity(t, y, r)
    for x in fid.transitions:
        assert x.delay_s == pytest.approx(tau * math.log(10 / 9), abs=0.01)
        assert x.rise_time_s == pytest.approx(tau * math.log(9), abs=0.01)
        assert x.overshoot_pct == pytest.approx(0.0, abs=1e-9)
    T = t[-1] - t[0]
    n = len(fid.transitions)
    expected = math.sqrt(n * tau / 2 / T)
    assert fid.nrmse == pytest.approx(expected, rel=0.01), f"{fid.nrmse} vs {expected}"
    assert fid.mean_rise_time_s == pytest.approx(tau * math.log(9), abs=0.01)


def test_second_order_overshoot_against_closed_form():
    """Underdamped second order: overshoot 100 exp(-zeta pi / sqrt(1 - zeta^2)) %."""
    wc = _nrz(Ts=100.0)
    t = np.arange(0.0, wc.end_s + 200.0, 0.01)
    for zeta in (0.2, 0.5):
        y = synthesize(wc, t, 3.0, zeta=zeta, omega_n=0.5)
        fid = square_wave_fidelity(t, y, wc.ideal(t, 3.0))
        expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
        assert fid.max_overshoot_pct == pytest.approx(expected, abs=0.1)
        assert all(x.overshoot_pct == pytest.approx(expected, abs=0.1) for x in fid.transitions)


def test_fidelity_window_and_unreached_level():
    wc = _nrz(Ts=10.0)
    t = np.arange(0.0, wc.end_s + 100.0, 0.1)
    y = synthesize(wc, t, 3.0, tau_s=20.0)  # far too slow: 90 % is never reached within a chip
    fid = square_wave_fidelity(t, y, wc.ideal(t, 3.0), t_start=wc.t_s, t_end=wc.end_s)
    assert len(fid.transitions) == len(wc.transitions()) + 1  # and the start of the code at t_s
    assert fid.transitions[0].rise_time_s == pytest.approx(20.0 * math.log(9), abs=0.1)  # 50 s high: reached
    assert math.isnan(fid.transitions[1].rise_time_s)  # 20 s low: not reached
    assert math.isnan(fid.mean_rise_time_s)
    assert all(x.delay_s >= 0 for x in fid.transitions if math.isfinite(x.delay_s))


def test_symbol_errors_by_hand():
    assert symbol_errors([1, 0, 1, 1], [1, 1, 1, 0]) == 2
    assert symbol_errors([1, 0], [1, 0, 1, 1]) == 2  # undecided bits count
    assert symbol_error_rate([1, 0, 0, 1], [1, 0, 1, 1]) == 0.25


def test_frame_figures_from_decodes():
    wc = WaveCode.from_command(3, 1500, 100.0, 10.0, code="manchester", low=3.0, high=3.7)
    t = np.arange(0.0, wc.end_s + 100.0, 1.0)
    good = decode(t, wc.ideal(t, 3.0), wc.protocol)
    bad = decode(t, np.full(t.size, 3.0), wc.protocol)
    assert frame_success([good, bad, good, good]) == 0.75
    # 24 payload bits over the transmission time (about the frame's 45 bits x 10 s)
    assert bits_per_minute(good) == pytest.approx(24 * 60 / good.transmission_time_s)
    assert good.transmission_time_s == pytest.approx(450.0, abs=10.0)
    assert bits_per_minute(bad) == 0.0
    assert command_delivery_time_s(10.0) == 450.0
    assert command_delivery_time_s(10.0, delay_s=3.5) == 453.5
    assert COMMAND_FORMAT.n_bits(3) == 45


def test_valve_travel_per_bit_by_hand():
    t = np.arange(6.0)
    beta = np.array([0.5, 0.6, 0.4, 0.4, 0.7, 0.7])
    # changes at t = 1, 2, 4: |0.1| + |0.2| + |0.3| over 3 bits
    assert valve_travel_per_bit(t, beta, 0.0, 5.0, 3) == pytest.approx(0.2)
    # window (1, 4]: the changes at t = 2 and 4
    assert valve_travel_per_bit(t, beta, 1.0, 4.0, 1) == pytest.approx(0.5)
    two = np.column_stack([beta, beta])
    assert valve_travel_per_bit(t, two, 0.0, 5.0, 3) == pytest.approx(0.4)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: square_wave_fidelity([0, 1, 2], [1, 1], [1, 1, 1]), "y must have one value per sample time"),
        (lambda: square_wave_fidelity([0, 1, 2], [1, 1, 1], [1, 1, 1]), "ideal has no swing inside the window"),
        (lambda: square_wave_fidelity([0, 1, 1], [1, 1, 1], [1, 2, 1]), "t must increase strictly"),
        (lambda: square_wave_fidelity([0, 1, 2], [1, 1, 1], [1, 2, 1], 2.0, 1.0), "t_end > t_start"),
        (lambda: symbol_errors([0, 2], [0, 1]), "decoded must hold only 0 and 1"),
        (lambda: symbol_error_rate([], []), "reference must hold at least one bit"),
        (lambda: frame_success([]), "non-empty sequence of DecodeResult"),
        (lambda: valve_travel_per_bit([0, 1], [0.1, 0.2], 0.0, 1.0, 0), "n_bits must be an integer >= 1, got 0"),
        (lambda: valve_travel_per_bit([0, 1], [0.1, np.nan], 0.0, 1.0, 1), "beta must be finite"),
        (lambda: command_delivery_time_s(0.0), "Ts_s must be a finite number > 0 s, got 0.0"),
        (lambda: command_delivery_time_s(1.0, -1.0), "delay_s must be a finite number >= 0 s, got -1.0"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(WavecodeError, match=match):
        call()


# ---------------------------------------------------------------------------------------------------
# the generator itself
# ---------------------------------------------------------------------------------------------------
def test_synthesize_first_order_closed_form_at_uneven_times():
    wc = _nrz(Ts=100.0)
    t = np.sort(uneven_times(0.0, 600.0, 0.7, 0.4, rng=1))
    y = synthesize(wc, t, 3.0, gain=-2.0, offset=10.0, tau_s=8.0, delay_s=2.0, drift_per_s=0.001)
    # Barker-13 starts with five 1 bits: from t_s + delay the set-point steps 3.0 -> 3.7
    s = np.clip(t - wc.t_s - 2.0, 0.0, None)
    expected = 10.0 - 2.0 * (3.0 + 0.7 * (1 - np.exp(-s / 8.0))) + 0.001 * (t - wc.t_s)
    assert np.max(np.abs(y - expected)) < 1e-4, np.max(np.abs(y - expected))


def test_synthesize_noise_quantisation_flips():
    wc = _nrz(Ts=10.0)
    t = np.arange(0.0, wc.end_s + 50.0, 0.5)
    y = synthesize(wc, t, 3.0, noise_std=0.05, quantization=0.01, rng=3)
    assert np.allclose(np.round(y / 0.01) * 0.01, y)
    ideal = wc.ideal(t, 3.0)
    assert np.std(y - ideal) == pytest.approx(0.05, rel=0.1)
    flipped = synthesize(wc, t, 3.0, flip_bits=[0, 5])
    diff = np.nonzero(flipped != ideal)[0]
    assert t[diff].min() >= wc.t_s + 13 * 10.0 and t[diff].max() < wc.t_s + 19 * 10.0
    with pytest.raises(WavecodeError, match="bit index must be in"):
        synthesize(wc, t, 3.0, flip_bits=[999])


def test_hold_samples():
    assert hold_samples([1.0, 2.0, 3.0, 4.0], [False, True, True, False]).tolist() == [1.0, 1.0, 1.0, 4.0]


def test_compare_methods_runs_and_is_deterministic():
    kw = {"snr_db": (12.0,), "ts_over_tau": (8.0,), "trials": 1, "n_bytes": 2}
    a = compare_methods(**kw)
    assert a == compare_methods(**kw)
    assert len(a) == 2 * 4
    assert all(r["ser"] == 0.0 and r["frames_ok"] == 1.0 and r["sync"] == 1.0 for r in a)
