"""CRCs of the wave-code frames against the catalogue's check values, two independent implementations (the
standard library's CRC-16/XMODEM-family ``binascii.crc_hqx`` and CRC-32 ``zlib.crc32``) and polynomial division
over GF(2) done by hand."""

from __future__ import annotations

import binascii
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.wavecode import COMMAND_FORMAT, CRC_CATALOGUE, CrcSpec, WavecodeError, crc_spec
from cosim.wavecode.protocol import bytes_to_bits

CHECK = b"123456789"


# reveng catalogue entries with reflection and a final XOR, to exercise every path of the register
EXTRA = (
    CrcSpec("CRC-16/KERMIT", 16, 0x1021, 0x0000, True, True, 0x0000, check=0x2189),
    CrcSpec("CRC-16/IBM-SDLC", 16, 0x1021, 0xFFFF, True, True, 0xFFFF, check=0x906E),
    CrcSpec("CRC-16/XMODEM", 16, 0x1021, 0x0000, False, False, 0x0000, check=0x31C3),
    CrcSpec("CRC-8/MAXIM-DOW", 8, 0x31, 0x00, True, True, 0x00, check=0xA1),
    CrcSpec("CRC-32/ISO-HDLC", 32, 0x04C11DB7, 0xFFFFFFFF, True, True, 0xFFFFFFFF, check=0xCBF43926),
)


@pytest.mark.parametrize("spec", [*CRC_CATALOGUE.values(), *EXTRA], ids=lambda s: s.name)
def test_catalogue_check_value(spec):
    assert spec(CHECK) == spec.check, f"{spec.name}: got {spec(CHECK):#x}, catalogue check {spec.check:#x}"


@pytest.mark.parametrize(
    ("alias", "name", "check"),
    [
        ("crc8", "CRC-8/AUTOSAR", 0xDF),
        ("crc16", "CRC-16/IBM-3740", 0x29B1),
        ("CRC-16/CCITT-FALSE", "CRC-16/IBM-3740", 0x29B1),
    ],
)
def test_aliases(alias, name, check):
    spec = crc_spec(alias)
    assert spec.name == name
    assert spec(CHECK) == check


def _gf2_crc(data: bytes, spec: CrcSpec) -> int:
    """Non-reflected CRC by long division: (init x^(8n) + M(x)) x^w mod G(x), then xorout."""
    w = spec.width
    bits = bytes_to_bits(data)
    n = len(bits)
    m = int("".join(map(str, bits)) or "0", 2)
    dividend = (spec.init << n) ^ (m << w)  # CRC = (init x^n + M(x) x^w) mod G(x)
    g = (1 << w) | spec.poly
    for shift in range(dividend.bit_length() - 1, w - 1, -1):
        if dividend >> shift & 1:
            dividend ^= g << (shift - w)
    return dividend ^ spec.xorout


@settings(max_examples=60, deadline=None, database=None, derandomize=True)
@given(st.binary(max_size=40))
def test_frame_crcs_match_long_division(data):
    for name in ("CRC-8/AUTOSAR", "CRC-8/SMBUS", "CRC-16/IBM-3740"):
        spec = CRC_CATALOGUE[name]
        assert spec(data) == _gf2_crc(data, spec), name


@settings(max_examples=60, deadline=None, database=None, derandomize=True)
@given(st.binary(max_size=64))
def test_against_standard_library(data):
    # binascii.crc_hqx is the MSB-first 0x1021 CRC with a given start value: CCITT-FALSE starts at 0xFFFF
    assert crc_spec("crc16")(data) == binascii.crc_hqx(data, 0xFFFF)
    assert EXTRA[2](data) == binascii.crc_hqx(data, 0)
    assert EXTRA[4](data) == zlib.crc32(data)


@settings(max_examples=40, deadline=None, database=None, derandomize=True)
@given(st.binary(max_size=32))
def test_residue_after_appended_crc(data):
    for spec in CRC_CATALOGUE.values():
        sent = data + spec.to_bytes(spec(data))
        assert spec.register(sent) == spec.residue, spec.name


def test_every_single_double_and_triple_bit_error_of_a_command_is_caught():
    """CRC-8/AUTOSAR has Hamming distance 4 for up to 119 data bits: all 1-3 bit errors of a 32-bit command."""
    from itertools import combinations

    spec = crc_spec("crc8")
    data = bytes([0x03, 0x05, 0xDC])
    word = int.from_bytes(data + spec.to_bytes(spec(data)), "big")
    missed = 0
    for k in (1, 2, 3):
        for pos in combinations(range(32), k):
            bad = word
            for p in pos:
                bad ^= 1 << p
            b = bad.to_bytes(4, "big")
            missed += spec(b[:3]) == b[3]
    assert missed == 0


@pytest.mark.parametrize("name", ["crc8", "crc16"])
def test_a_line_stuck_at_one_level_is_not_a_valid_frame(name):
    """Checked for 2..8 data bytes (a frame covers at least the length byte and a payload, or the command's 3);
    the one-byte all-one word does carry a valid CRC-8/AUTOSAR, but as a length field it announces 255 bytes."""
    spec = crc_spec(name)
    for n in range(2, 9):
        for fill in (0x00, 0xFF):
            data = bytes([fill]) * n
            crc = spec.to_bytes(spec(data))
            assert crc != bytes([fill]) * spec.n_bytes, f"{spec.name}: {n} bytes of {fill:#x} carry a stuck CRC"
    # and CRC-8/SMBUS, which the frames do not use, accepts the all-zero command word
    smbus = CRC_CATALOGUE["CRC-8/SMBUS"]
    assert smbus(bytes(3)) == 0
    assert COMMAND_FORMAT.crc_spec.name == "CRC-8/AUTOSAR"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"width": 4}, "width must be an integer in 8..64"),
        ({"poly": 0x1020}, "must have its x\\^0 term"),
        ({"init": 0x1FFFF}, "init must be an integer in 0..0xffff"),
        ({"check": -1}, "check must be an integer"),
    ],
)
def test_bad_spec(kwargs, match):
    base = {
        "name": "X",
        "width": 16,
        "poly": 0x1021,
        "init": 0,
        "refin": False,
        "refout": False,
        "xorout": 0,
        "check": 0,
    }
    with pytest.raises(WavecodeError, match=match):
        CrcSpec(**{**base, **kwargs})


def test_unknown_name_lists_the_known():
    with pytest.raises(WavecodeError, match=r"crc must be one of .*'crc16'.*got 'crc32'"):
        crc_spec("crc32")


def test_data_must_be_bytes():
    with pytest.raises(WavecodeError, match="data must be bytes, got str"):
        crc_spec("crc8")("123")
