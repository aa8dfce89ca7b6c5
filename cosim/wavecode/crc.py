"""Cyclic redundancy checks of the wave-code frames, in the parametrised (Rocksoft / Williams) model.

A CRC is named by its entry in the catalogue of parametrised CRC algorithms (R. Ellis, "Catalogue of
parametrised CRC algorithms", reveng.sourceforge.io/crc-catalogue), which gives for each the width, the generator
polynomial (normal form, top bit implied), the initial register, the input/output reflection, the final XOR and the
``check`` value: the CRC of the nine ASCII bytes ``"123456789"``. The two CRCs the frames use:

``crc8`` = **CRC-8/AUTOSAR**: width 8, poly 0x2F, init 0xFF, no reflection, xorout 0xFF, check 0xDF.
    The polynomial x^8 + x^5 + x^3 + x^2 + x + 1 has Hamming distance 4 up to 119 data bits (P. Koopman's CRC
    tables list it as 0x97 in implicit-+1 notation), so every 1-, 2- and 3-bit error of a short frame is caught.
    The non-zero ``init`` and ``xorout`` matter for a wave code: a line stuck at one level gives an all-zero or
    all-one word, and with CRC-8/SMBUS (init 0, xorout 0) the all-zero word of any length carries a valid CRC of
    zero; with CRC-8/AUTOSAR no stuck word of 2 to 8 data bytes does (the 32-bit command has 3). The one-byte
    all-one word does, but as a frame it would announce a 255-byte payload, which the format refuses.
``crc16`` = **CRC-16/IBM-3740** (better known as CRC-16/CCITT-FALSE): width 16, poly 0x1021, init 0xFFFF, no
    reflection, xorout 0, check 0x29B1. Hamming distance 4 up to 32751 data bits; the usual choice for long
    messages.

CRC-8/SMBUS (poly 0x07, init 0, check 0xF4) is in the catalogue as well, for links that must interoperate with it.
Bits enter MSB first (no reflection), matching the frame's MSB-first bit order, and the CRC is sent MSB first, so
running the register over the data followed by its CRC leaves the catalogue's ``residue`` whatever the data
(0 when ``xorout`` is 0, 0x42 for CRC-8/AUTOSAR): a receiver may check either way. Widths below 8 bits are not
supported (no frame needs one).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from .exceptions import WavecodeError

__all__ = ["CRC_ALIASES", "CRC_CATALOGUE", "CrcSpec", "crc_spec"]


@dataclass(frozen=True)
class CrcSpec:
    """One CRC algorithm in the Rocksoft model (the fields of the reveng catalogue)."""

    name: str
    """The catalogue name ("CRC-8/SMBUS", ...)."""
    width: int
    """Register width, bits (the CRC occupies ``width`` bits in a frame)."""
    poly: int
    """Generator polynomial, normal (MSB-first) form without the implied x^width term."""
    init: int
    """Register value before the first byte."""
    refin: bool
    """Reflect each input byte (LSB first)."""
    refout: bool
    """Reflect the register before the final XOR."""
    xorout: int
    """XOR applied to the final register."""
    check: int
    """The catalogue's CRC of the ASCII bytes ``b"123456789"`` (tested against)."""
    residue: int = 0
    """The catalogue's residue: the register after the data and its CRC, before ``xorout`` (not reflected)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.width, int) and 8 <= self.width <= 64):
            raise WavecodeError(f"CRC {self.name}: width must be an integer in 8..64 bits, got {self.width!r}")
        top = 1 << self.width
        for fld in ("poly", "init", "xorout", "check", "residue"):
            v = getattr(self, fld)
            if not (isinstance(v, int) and 0 <= v < top):
                raise WavecodeError(f"CRC {self.name}: {fld} must be an integer in 0..{top - 1:#x}, got {v!r}")
        if not self.poly & 1:
            raise WavecodeError(f"CRC {self.name}: poly must have its x^0 term (odd), got {self.poly:#x}")

    @property
    def n_bytes(self) -> int:
        """Bytes the CRC takes when sent (``ceil(width / 8)``)."""
        return (self.width + 7) // 8

    @cached_property
    def _table(self) -> tuple[int, ...]:
        # the register after shifting one byte through it, MSB first (normal form)
        w, mask = self.width, (1 << self.width) - 1
        table = []
        for byte in range(256):
            reg = byte << (w - 8)
            for _ in range(8):
                reg = ((reg << 1) ^ self.poly) & mask if reg >> (w - 1) & 1 else (reg << 1) & mask
            table.append(reg)
        return tuple(table)

    def register(self, data: bytes, reg: int | None = None) -> int:
        """The raw register after ``data`` (no output reflection, no final XOR), from ``reg`` (default ``init``)."""
        data = _as_bytes(data, f"CRC {self.name}: data")
        w, mask, table = self.width, (1 << self.width) - 1, self._table
        reg = self.init if reg is None else reg
        for byte in data:
            if self.refin:
                byte = _reflect(byte, 8)
            reg = ((reg << 8) & mask) ^ table[((reg >> (w - 8)) ^ byte) & 0xFF]
        return reg

    def __call__(self, data: bytes) -> int:
        """The CRC of ``data`` (an integer of ``width`` bits)."""
        reg = self.register(data)
        if self.refout:
            reg = _reflect(reg, self.width)
        return reg ^ self.xorout

    def to_bytes(self, value: int) -> bytes:
        """The CRC as it is sent: ``n_bytes`` bytes, most significant first."""
        return int(value).to_bytes(self.n_bytes, "big")


def _reflect(value: int, width: int) -> int:
    out = 0
    for _ in range(width):
        out = (out << 1) | (value & 1)
        value >>= 1
    return out


def _as_bytes(data, where: str) -> bytes:
    if isinstance(data, bytes | bytearray | memoryview):
        return bytes(data)
    raise WavecodeError(f"{where} must be bytes, got {type(data).__name__}")


CRC_CATALOGUE: dict[str, CrcSpec] = {
    s.name: s
    for s in (
        CrcSpec("CRC-8/AUTOSAR", 8, 0x2F, 0xFF, False, False, 0xFF, check=0xDF, residue=0x42),
        CrcSpec("CRC-8/SMBUS", 8, 0x07, 0x00, False, False, 0x00, check=0xF4, residue=0x00),
        CrcSpec("CRC-16/IBM-3740", 16, 0x1021, 0xFFFF, False, False, 0x0000, check=0x29B1, residue=0x0000),
    )
}
"""The CRCs a frame may use, by catalogue name."""

CRC_ALIASES: dict[str, str] = {
    "crc8": "CRC-8/AUTOSAR",
    "crc16": "CRC-16/IBM-3740",
    "CRC-16/CCITT-FALSE": "CRC-16/IBM-3740",
}
"""Short names accepted wherever a CRC is named (``crc = "crc16"`` in a scenario)."""


def crc_spec(name: str | CrcSpec) -> CrcSpec:
    """The CRC called ``name`` (a catalogue name or an alias of :data:`CRC_ALIASES`), or ``name`` itself.

    Raises
    ------
    WavecodeError
        Unknown name (the message lists the known ones).

    Parameters
    ----------
    name : str or CrcSpec
        A catalogue name, an alias of :data:`CRC_ALIASES`, or a spec (returned as it is).
    """
    if isinstance(name, CrcSpec):
        return name
    if isinstance(name, str):
        key = CRC_ALIASES.get(name, name)
        if key in CRC_CATALOGUE:
            return CRC_CATALOGUE[key]
    known = sorted(CRC_ALIASES) + sorted(CRC_CATALOGUE)
    raise WavecodeError(f"crc must be one of {known}, got {name!r}")
