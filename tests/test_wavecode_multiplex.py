"""Two layers at once: the Walsh-Hadamard pair's chips are the rows of H2, the despreader separates two ideal
square waves summed with flowmeter noise, and fails, as it must, on a stream it was not given; time slots put
the second frame a guard after the first. One closed-loop pair of each method (slow)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.scenario import load_scenario
from cosim.wavecode import WavecodeError
from cosim.wavecode.multiplex import WALSH_2, _lagged, decide_joint, despread, despread_joint, pair_codes, run_pair

SENDERS = ((1, 1.0, 2.0), (3, 3.0, 3.7))


def test_the_pair_s_chips_are_the_rows_of_h2():
    codes = pair_codes(20.0, 10.0, 4, "walsh", SENDERS)
    a, b = codes[1], codes[3]
    assert a.t_s == b.t_s == 20.0 and a.n_bits == b.n_bits == 45
    for code, row in ((a, WALSH_2[0]), (b, WALSH_2[1])):
        chips = np.asarray(code.chips, dtype=int).reshape(-1, len(code.chips) // code.n_bits)
        signs = 2 * np.asarray(code.bits)[:, None] - 1
        spread = 2 * chips - 1 if chips.shape[1] == 2 else np.repeat(2 * chips - 1, 2, axis=1)
        # each bit's chips are +-(its row): A's (b, b), B's (b, -b) up to Manchester's sign convention
        assert (np.abs((spread * np.asarray(row)).sum(axis=1)) == 2).all()
        assert len({int(x) for x in (spread * np.asarray(row)).sum(axis=1) * signs[:, 0]}) == 1
    assert np.dot(WALSH_2[0], WALSH_2[1]) == 0
    slots = pair_codes(20.0, 10.0, 4, "slots", SENDERS)
    assert slots[3].t_s == slots[1].end_s + 30.0 and slots[3].protocol.code == "nrz"
    assert slots[1].frame == a.frame and slots[3].frame == b.frame  # the same payloads either way


def test_the_despreader_separates_two_square_waves_sent_at_once():
    rng = np.random.default_rng(11)
    for seed in range(4):
        codes = pair_codes(20.0, 10.0, seed, "walsh", SENDERS)
        a, b = codes[1], codes[3]
        t = np.arange(0.0, a.end_s + 40.0, 1.0)
        q = 1.5 + a.ideal(t, 1.0) + b.ideal(t, 3.0) + rng.normal(0.0, 0.03, t.size)
        ra, rb = despread(t, q, a, 0), despread(t, q, b, 1)
        assert ra.ok and rb.ok and ra.errors == rb.errors == 0, seed
        assert ra.payload == a.frame.payload and rb.payload == b.frame.payload
        # each stream alone is invisible to the other row: B's row reads nothing of A's square wave
        alone = 1.5 + a.ideal(t, 1.0) + rng.normal(0.0, 0.03, t.size)
        assert not despread(t, alone, b, 1).ok


@pytest.mark.slow
def test_lagged_chips_leak_into_the_correlator_and_the_joint_receiver_undoes_it():
    """Both layers' flows through first-order lags (8 s and 4 s after a 2 s dead time) at 8 s bits: the rows stop
    being orthogonal for the per-bit correlator, the joint receiver (the lags fitted on the preambles, decision
    feedback) decides every bit."""
    rng = np.random.default_rng(5)
    lost = 0
    for seed in range(3):
        codes = pair_codes(20.0, 8.0, seed, "walsh", SENDERS)
        a, b = codes[1], codes[3]
        t = np.arange(0.0, a.end_s + 30.0, 1.0)
        q = 4.0 + 1.0 * _lagged(t, a, 8.0, 2.0) + 0.7 * _lagged(t, b, 4.0, 2.0) + rng.normal(0.0, 0.03, t.size)
        ja, jb = despread_joint(t, q, a, b)
        assert ja.ok and jb.ok and ja.errors == jb.errors == 0, seed
        assert (ja.payload, jb.payload) == (a.frame.payload, b.frame.payload)
        lost += (not despread(t, q, a, 0).ok) + (not despread(t, q, b, 1).ok)
    assert lost >= 3
    # the first-order lag itself: 63.2 % of a step one time constant after the dead time
    step = pair_codes(0.0, 100.0, 0, "walsh", SENDERS)[1]
    first_one = step.t_s + step.chips.index(1) * step.chip_s
    x = _lagged(np.array([first_one + 2.0 + 8.0]), step, 8.0, 2.0)
    assert x[0] == pytest.approx(1 - np.exp(-1), abs=0.02)


def test_bad_pair_arguments():
    with pytest.raises(
        WavecodeError, match=r"method must be one of \['walsh', 'walsh_joint', 'slots', 'slots_j.*got 'cdma'"
    ):
        pair_codes(0.0, 10.0, 1, "cdma", SENDERS)
    with pytest.raises(WavecodeError, match=r"senders must be two different layers"):
        pair_codes(0.0, 10.0, 1, "walsh", (SENDERS[0], SENDERS[0]))
    code = pair_codes(0.0, 10.0, 1, "walsh", SENDERS)[1]
    with pytest.raises(WavecodeError, match=r"row must be 0 or 1, got 2"):
        despread(np.arange(10.0), np.zeros(10), code, 2)
    with pytest.raises(WavecodeError, match=r"codes must hold one or two codes, got 3"):
        decide_joint(np.arange(10.0), np.zeros(10), [code] * 3)
    later = pair_codes(5.0, 10.0, 1, "walsh", SENDERS)[3]
    with pytest.raises(WavecodeError, match=r"must start together with the same bit period and length"):
        decide_joint(np.arange(10.0), np.zeros(10), [code, later])


def test_the_joint_receiver_decides_the_same_slot_codes_as_the_decoder():
    # "slots_joint" compares receivers on the same frames: both layers in NRZ, B a slot guard after A
    for Ts in (4.0, 12.0):
        slots, joint = pair_codes(5.0, Ts, 3, "slots", SENDERS), pair_codes(5.0, Ts, 3, "slots_joint", SENDERS)
        assert slots == joint
        assert [c.protocol.code for c in slots.values()] == ["nrz", "nrz"]
        walsh = pair_codes(5.0, Ts, 3, "walsh_joint", SENDERS)
        assert [c.protocol.code for c in walsh.values()] == ["nrz", "manchester"]


@pytest.mark.slow
def test_one_closed_loop_pair_of_each_method():
    sc = load_scenario("paper_wavecode")
    slots = run_pair(sc, "mpc", 12.0, 21, "slots")
    assert slots.both and slots.errors == (0, 0)
    assert slots.delivery_s == pytest.approx(2 * 45 * 12.0 + 30.0, abs=12.0)
    walsh = run_pair(sc, "mpc", 12.0, 21, "walsh")
    assert walsh.delivery_s < 0.6 * slots.delivery_s  # both frames at once (whether they decode: the benchmark)
    for method in ("walsh_joint", "slots_joint"):
        joint = run_pair(sc, "mpc", 8.0, 21, method)
        assert joint.both and joint.errors == (0, 0), joint
