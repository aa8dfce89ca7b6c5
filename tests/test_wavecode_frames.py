"""Frames and line codes: the bit layout by hand, the preambles' autocorrelation, Manchester's DC balance, the
32-bit command, and the bad-input table."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.wavecode import (
    COMMAND_FORMAT,
    PREAMBLES,
    Frame,
    FrameFormat,
    Protocol,
    WavecodeError,
    bits_to_bytes,
    build_frame,
    bytes_to_bits,
    command_frame,
    command_payload,
    crc_spec,
    line_encode,
    parse_body,
    parse_command,
)

BARKER13 = (1, 1, 1, 1, 1, 0, 0, 1, 1, 0, 1, 0, 1)


def test_frame_layout_by_hand():
    """'A' in the default format: Barker-13, length 0x01, 0x41, CRC-16/IBM-3740 of b'\\x01A' (MSB first)."""
    f = build_frame("A")
    crc = crc_spec("crc16")(b"\x01A")
    expected = (
        *BARKER13,
        *(0, 0, 0, 0, 0, 0, 0, 1),  # length 1
        *(0, 1, 0, 0, 0, 0, 0, 1),  # 'A' = 0x41
        *(int(b) for b in f"{crc:016b}"),
    )
    assert f.bits == expected
    assert f.n_bits == 13 + 8 + 8 + 16 == FrameFormat().n_bits(1)
    assert f.body == expected[13:]


def test_fixed_length_format_has_no_length_field():
    f = Frame(b"\x03\x05\xdc", COMMAND_FORMAT)
    assert f.n_bits == 13 + 32
    assert f.covered == b"\x03\x05\xdc"
    assert f.body[:24] == bytes_to_bits(b"\x03\x05\xdc")


@pytest.mark.parametrize("name", sorted(PREAMBLES))
def test_preambles_are_barker_sequences(name):
    """Aperiodic autocorrelation: peak N, every sidelobe of magnitude <= 1."""
    s = np.asarray(PREAMBLES[name]) * 2 - 1
    r = np.correlate(s, s, mode="full")
    assert r[s.size - 1] == s.size
    side = np.delete(r, s.size - 1)
    assert np.abs(side).max() == 1


def test_manchester_convention_and_dc_balance():
    # IEEE 802.3: 1 = low then high, 0 = high then low
    assert line_encode([1, 0, 1, 1], "manchester").tolist() == [0, 1, 1, 0, 0, 1, 0, 1]
    assert line_encode([1, 0, 1, 1], "nrz").tolist() == [1, 0, 1, 1]
    chips = line_encode(build_frame("some payload").bits, "manchester")
    pairs = chips.reshape(-1, 2)
    assert (pairs.sum(axis=1) == 1).all()  # every bit spends half its time at each level
    assert (pairs[:, 0] != pairs[:, 1]).all()  # a transition in the middle of every bit


@settings(max_examples=50, deadline=None, database=None, derandomize=True)
@given(st.binary(max_size=64), st.sampled_from(["crc8", "crc16"]), st.sampled_from(sorted(PREAMBLES)))
def test_body_round_trip(payload, crc, preamble):
    fmt = FrameFormat(preamble=preamble, crc=crc)
    f = Frame(payload, fmt)
    assert f.bits[: len(fmt.preamble_bits)] == PREAMBLES[preamble]
    got, rx, calc = parse_body(f.body, fmt)
    assert got == payload
    assert rx == calc == f.crc
    assert bits_to_bytes(bytes_to_bits(payload)) == payload


def test_text_is_utf8():
    assert build_frame("Δp").payload == "Δp".encode()


def test_command():
    assert command_payload(3, 1500) == bytes([3, 0x05, 0xDC])
    f = command_frame(3, 1500)
    assert f.format == COMMAND_FORMAT
    assert len(f.body) == 32
    assert parse_command(f.payload) == (3, 1500)
    assert int("".join(map(str, f.body[24:])), 2) == crc_spec("crc8")(bytes([3, 0x05, 0xDC]))
    assert command_frame(1, 2, preamble="barker7").n_bits == 7 + 32


def test_protocol_timing():
    p = Protocol(20.0, "manchester")
    assert p.chip_s == 10.0
    assert p.frame_duration_s(3) == (13 + 8 + 24 + 16) * 20.0
    assert Protocol(20.0, "nrz").chip_s == 20.0


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: build_frame(b"x" * 65), "at most max_payload_bytes = 64 bytes, got 65"),
        (lambda: build_frame(12), "message must be text or bytes, got int"),
        (lambda: Frame(b"ab", COMMAND_FORMAT), "exactly 3 bytes for this format, got 2"),
        (lambda: FrameFormat(crc="crc32"), "crc must be one of"),
        (lambda: FrameFormat(preamble="barker5"), "preamble must be one of"),
        (lambda: FrameFormat(preamble=(1, 1, 1, 1)), "at least 5 bits"),
        (lambda: FrameFormat(max_payload_bytes=256), "max_payload_bytes must be an integer in 1..255, got 256"),
        (lambda: FrameFormat(payload_bytes=0), "payload_bytes must be None or an integer >= 1, got 0"),
        (lambda: Protocol(0.0), "Ts_s must be > 0 s, got 0.0"),
        (lambda: Protocol(float("nan")), "Ts_s must be a finite number"),
        (lambda: Protocol(10.0, "ami"), "code must be one of \\['manchester', 'nrz'\\], got 'ami'"),
        (lambda: line_encode([0, 2], "nrz"), "bits must be 0 or 1"),
        (lambda: command_payload(256, 1), "command address must be an integer in 0..255, got 256"),
        (lambda: command_payload(1, 70000), "command value must be an integer in 0..65535, got 70000"),
        (lambda: parse_command(b"ab"), "a command payload must be 3 bytes"),
        (lambda: bits_to_bytes([1, 0, 1]), "a whole number of bytes is needed, got 3 bits"),
        (lambda: parse_body([0] * 7, FrameFormat()), "the length field needs 8 bits, got 7"),
        (lambda: parse_body([0] * 20, FrameFormat()), "a body of 0 payload bytes has 24 bits, got 20"),
    ],
)
def test_bad_input(make, match):
    with pytest.raises(WavecodeError, match=match):
        make()
