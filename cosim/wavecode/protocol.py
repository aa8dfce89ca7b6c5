"""Wave-code frames and line codes: message bytes -> frame bits -> chips (the two flow levels in time).

The communication process of the paper (Sec. 2.1, Figs. 2-3): in the upload stage the downhole water distributor
swings one layer's nozzle between two openings so that the layer flow, and with it the wellhead's whole-well flow
and pressure, alternates between two levels; in the download stage the ground valve is pulsed and the
distributor reads the downhole pressure. The paper leaves the coding itself open; this module fixes it.

Frame (bits are sent most significant bit first)::

    | preamble (Barker-13) | length (1 byte) | payload (length bytes) | CRC over length + payload (1 or 2 bytes) |

* **Preamble**: a Barker sequence (13 bits by default). Its aperiodic autocorrelation has the peak N and
  sidelobes of magnitude at most 1, the best a binary sequence can have, so a correlator finds the frame start
  to within a fraction of a symbol and tells the polarity of the channel from the sign of the peak.
* **Length**: one byte, the number of payload bytes (0..``max_payload_bytes``). A fixed-length format
  (``payload_bytes = n``) has no length field: the 32-bit command below is one.
* **CRC**: CRC-8/AUTOSAR or CRC-16/IBM-3740 (CCITT-FALSE), see :mod:`cosim.wavecode.crc`.

Line codes, for a bit period (symbol period) ``Ts``:

* **NRZ**: bit 1 holds the high level for ``Ts``, bit 0 the low level. One level per symbol, so the shortest
  level is ``Ts``, but a run of equal bits holds one level for many symbols and the decision needs an absolute
  reference (a threshold between the levels), which a drifting baseline moves.
* **Manchester** (IEEE 802.3 convention): bit 1 is low then high, bit 0 high then low, each half ``Ts/2``.
  Every bit has a transition in its middle and the same time at each level, so the code carries no DC and each
  bit is decided from the *difference* of its own two halves: a baseline that drifts slowly (the pump head
  decaying, the other layers' flows changing) adds nearly the same amount to both halves and cancels; what is
  left is the drift over half a bit. The price is that the shortest level lasts ``Ts/2``.

A *chip* is one constant-level piece: one per bit for NRZ, two for Manchester (``chip_s = Ts / chips_per_bit``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .crc import CrcSpec, crc_spec
from .exceptions import WavecodeError

__all__ = [
    "COMMAND_FORMAT",
    "LINE_CODES",
    "PREAMBLES",
    "Frame",
    "FrameFormat",
    "Protocol",
    "bits_to_bytes",
    "build_frame",
    "bytes_to_bits",
    "command_frame",
    "command_payload",
    "line_encode",
    "parse_body",
    "parse_command",
]

PREAMBLES: dict[str, tuple[int, ...]] = {
    "barker7": (1, 1, 1, 0, 0, 1, 0),
    "barker11": (1, 1, 1, 0, 0, 0, 1, 0, 0, 1, 0),
    "barker13": (1, 1, 1, 1, 1, 0, 0, 1, 1, 0, 1, 0, 1),
}
"""Sync preambles by name, as bits (1 = +1, 0 = -1 of the Barker sequence)."""

LINE_CODES: dict[str, int] = {"nrz": 1, "manchester": 2}
"""Line codes and their chips per bit."""


def bytes_to_bits(data: bytes) -> tuple[int, ...]:
    """Bits of ``data``, most significant bit of each byte first.

    Parameters
    ----------
    data : bytes
        The bytes.
    """
    return tuple((byte >> (7 - i)) & 1 for byte in bytes(data) for i in range(8))


def bits_to_bytes(bits) -> bytes:
    """Bytes from bits (MSB first); the number of bits must be a multiple of 8.

    Parameters
    ----------
    bits : sequence of int
        0s and 1s, most significant bit of each byte first.
    """
    b = [int(x) for x in bits]
    if len(b) % 8:
        raise WavecodeError(f"bits: a whole number of bytes is needed, got {len(b)} bits")
    if any(x not in (0, 1) for x in b):
        raise WavecodeError("bits must be 0 or 1")
    return bytes(sum(bit << (7 - i) for i, bit in enumerate(b[k : k + 8])) for k in range(0, len(b), 8))


def _preamble_bits(preamble) -> tuple[int, ...]:
    if isinstance(preamble, str):
        if preamble not in PREAMBLES:
            raise WavecodeError(f"preamble must be one of {sorted(PREAMBLES)} or a sequence of bits, got {preamble!r}")
        return PREAMBLES[preamble]
    try:
        bits = tuple(int(b) for b in preamble)
    except (TypeError, ValueError):
        raise WavecodeError(f"preamble must be a name or a sequence of 0/1 bits, got {preamble!r}") from None
    if len(bits) < 5 or any(b not in (0, 1) for b in bits) or len(set(bits)) < 2:
        raise WavecodeError(f"preamble must be at least 5 bits of 0/1 with both values, got {preamble!r}")
    return bits


@dataclass(frozen=True)
class FrameFormat:
    """Layout of a frame: preamble, optional length field, payload and CRC."""

    preamble: str | tuple[int, ...] = "barker13"
    """Name in :data:`PREAMBLES` or the preamble's bits."""
    crc: str = "crc16"
    """Name of the CRC (``"crc8"``, ``"crc16"`` or a catalogue name of :mod:`cosim.wavecode.crc`)."""
    payload_bytes: int | None = None
    """Fixed payload length without a length field, bytes; None: a one-byte length field precedes the payload."""
    max_payload_bytes: int = 64
    """Largest payload a variable-length frame may announce, bytes (1..255); a longer decoded length is refused."""

    def __post_init__(self) -> None:
        _preamble_bits(self.preamble)
        crc_spec(self.crc)
        if not isinstance(self.max_payload_bytes, int) or not 1 <= self.max_payload_bytes <= 255:
            raise WavecodeError(f"max_payload_bytes must be an integer in 1..255, got {self.max_payload_bytes!r}")
        if self.payload_bytes is not None and (
            isinstance(self.payload_bytes, bool) or not isinstance(self.payload_bytes, int) or self.payload_bytes < 1
        ):
            raise WavecodeError(f"payload_bytes must be None or an integer >= 1, got {self.payload_bytes!r}")

    @property
    def preamble_bits(self) -> tuple[int, ...]:
        return _preamble_bits(self.preamble)

    @property
    def crc_spec(self) -> CrcSpec:
        return crc_spec(self.crc)

    @property
    def header_bits(self) -> int:
        """Bits between the preamble and the payload (the length field): 8, or 0 for a fixed length."""
        return 0 if self.payload_bytes is not None else 8

    def body_bits(self, n_payload: int) -> int:
        """Bits after the preamble for a payload of ``n_payload`` bytes (length field, payload, CRC)."""
        return self.header_bits + 8 * n_payload + self.crc_spec.width

    def n_bits(self, n_payload: int) -> int:
        """All bits of a frame with ``n_payload`` payload bytes, preamble included."""
        return len(self.preamble_bits) + self.body_bits(n_payload)


COMMAND_FORMAT = FrameFormat(preamble="barker13", crc="crc8", payload_bytes=3)
"""The 32-bit command after the preamble: address (8 bits), value (16 bits), CRC-8 (8 bits)."""


@dataclass(frozen=True)
class Frame:
    """A frame: the payload bytes in a :class:`FrameFormat`."""

    payload: bytes
    """The payload bytes (their number fixed by the format, or announced by its length field)."""
    format: FrameFormat = FrameFormat()
    """Preamble, length field, payload size and CRC."""

    def __post_init__(self) -> None:
        if not isinstance(self.payload, bytes):
            raise WavecodeError(f"payload must be bytes, got {type(self.payload).__name__}")
        if not isinstance(self.format, FrameFormat):
            raise WavecodeError(f"format must be a FrameFormat, got {type(self.format).__name__}")
        n, fmt = len(self.payload), self.format
        if fmt.payload_bytes is not None and n != fmt.payload_bytes:
            raise WavecodeError(f"payload must be exactly {fmt.payload_bytes} bytes for this format, got {n}")
        if fmt.payload_bytes is None and n > fmt.max_payload_bytes:
            raise WavecodeError(f"payload must be at most max_payload_bytes = {fmt.max_payload_bytes} bytes, got {n}")

    @property
    def covered(self) -> bytes:
        """The bytes the CRC covers: the length field (if any) and the payload."""
        head = b"" if self.format.payload_bytes is not None else bytes([len(self.payload)])
        return head + self.payload

    @property
    def crc(self) -> int:
        return self.format.crc_spec(self.covered)

    @cached_property
    def body(self) -> tuple[int, ...]:
        """Bits after the preamble: length field, payload, CRC."""
        w, crc = self.format.crc_spec.width, self.crc
        return bytes_to_bits(self.covered) + tuple((crc >> (w - 1 - i)) & 1 for i in range(w))

    @cached_property
    def bits(self) -> tuple[int, ...]:
        """Every bit of the frame, preamble first."""
        return self.format.preamble_bits + self.body

    @property
    def n_bits(self) -> int:
        return len(self.bits)


def build_frame(message: str | bytes, fmt: FrameFormat | None = None) -> Frame:
    """The frame of ``message`` (text is sent as UTF-8) in the format ``fmt`` (default: Barker-13, length, CRC-16).

    Raises
    ------
    WavecodeError
        The message is neither text nor bytes, or does not fit the format.

    Parameters
    ----------
    message : str or bytes
        The payload (text is sent as UTF-8).
    fmt : FrameFormat, optional
        The format (default: Barker-13, a length byte, CRC-16).
    """
    if isinstance(message, str):
        data = message.encode("utf-8")
    elif isinstance(message, bytes | bytearray):
        data = bytes(message)
    else:
        raise WavecodeError(f"message must be text or bytes, got {type(message).__name__}")
    return Frame(data, fmt or FrameFormat())


def command_payload(address: int, value: int) -> bytes:
    """Payload of the 32-bit command: address (0..255) then value (0..65535, big-endian).

    Parameters
    ----------
    address : int
        0..255.
    value : int
        0..65535.
    """
    for name, v, hi in (("address", address, 255), ("value", value, 65535)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 0 <= v <= hi:
            raise WavecodeError(f"command {name} must be an integer in 0..{hi}, got {v!r}")
    return bytes([int(address)]) + int(value).to_bytes(2, "big")


def command_frame(address: int, value: int, preamble: str | tuple[int, ...] = "barker13") -> Frame:
    """The frame of one 32-bit command (address, value, CRC-8) after a preamble (:data:`COMMAND_FORMAT`).

    Parameters
    ----------
    address : int
        The command's address, 0..255.
    value : int
        Its value, 0..65535.
    preamble : str or tuple of int
        A preamble's name ("barker13", ...) or its bits.
    """
    fmt = COMMAND_FORMAT if preamble == COMMAND_FORMAT.preamble else FrameFormat(preamble, "crc8", 3)
    return Frame(command_payload(address, value), fmt)


def parse_command(payload: bytes) -> tuple[int, int]:
    """``(address, value)`` of a command payload (the inverse of :func:`command_payload`).

    Parameters
    ----------
    payload : bytes
        Three bytes: address, then value (big-endian).
    """
    if not isinstance(payload, bytes) or len(payload) != 3:
        raise WavecodeError(f"a command payload must be 3 bytes, got {payload!r}")
    return payload[0], int.from_bytes(payload[1:], "big")


def parse_body(bits, fmt: FrameFormat) -> tuple[bytes, int, int]:
    """Split the bits after the preamble into ``(payload, received CRC, CRC computed over the received bytes)``.

    ``bits`` must hold exactly ``fmt.body_bits(n)`` bits, ``n`` being the announced (or fixed) payload length.

    Parameters
    ----------
    bits : sequence of int
        The decided bits after the preamble.
    fmt : FrameFormat
        The frame format.
    """
    b = [int(x) for x in bits]
    spec = fmt.crc_spec
    n = fmt.payload_bytes if fmt.payload_bytes is not None else None
    if n is None:
        if len(b) < 8:
            raise WavecodeError(f"bits: the length field needs 8 bits, got {len(b)}")
        n = bits_to_bytes(b[:8])[0]
    if len(b) != fmt.body_bits(n):
        raise WavecodeError(f"bits: a body of {n} payload bytes has {fmt.body_bits(n)} bits, got {len(b)}")
    covered = bits_to_bytes(b[: len(b) - spec.width])
    received = int("".join(map(str, b[len(b) - spec.width :])), 2)
    payload = covered[1:] if fmt.payload_bytes is None else covered
    return payload, received, spec(covered)


def line_encode(bits, code: str) -> np.ndarray:
    """Chips (0 = low level, 1 = high level) of ``bits`` in the line code ``code`` ("nrz" or "manchester").

    Parameters
    ----------
    bits : sequence of int
        0s and 1s.
    code : str
        "nrz" or "manchester".
    """
    if code not in LINE_CODES:
        raise WavecodeError(f"code must be one of {sorted(LINE_CODES)}, got {code!r}")
    b = np.asarray([int(x) for x in bits], dtype=np.int8)
    if b.size and not np.isin(b, (0, 1)).all():
        raise WavecodeError("bits must be 0 or 1")
    if code == "nrz":
        return b.copy()
    out = np.empty(2 * b.size, dtype=np.int8)
    out[0::2] = 1 - b  # IEEE 802.3: 1 = low -> high, 0 = high -> low
    out[1::2] = b
    return out


@dataclass(frozen=True)
class Protocol:
    """The constants both ends agree on: symbol period, line code and frame format (what the decoder knows)."""

    Ts_s: float
    """Bit (symbol) period, s: one level for NRZ, two half-levels for Manchester."""
    code: str = "manchester"
    """Line code, a key of :data:`LINE_CODES`."""
    format: FrameFormat = FrameFormat()
    """The frame format (preamble, length field, payload size, CRC)."""

    def __post_init__(self) -> None:
        if isinstance(self.Ts_s, bool) or not isinstance(self.Ts_s, int | float) or not math.isfinite(self.Ts_s):
            raise WavecodeError(f"Ts_s must be a finite number of seconds, got {self.Ts_s!r}")
        if self.Ts_s <= 0:
            raise WavecodeError(f"Ts_s must be > 0 s, got {self.Ts_s!r}")
        if self.code not in LINE_CODES:
            raise WavecodeError(f"code must be one of {sorted(LINE_CODES)}, got {self.code!r}")
        if not isinstance(self.format, FrameFormat):
            raise WavecodeError(f"format must be a FrameFormat, got {type(self.format).__name__}")

    @property
    def chips_per_bit(self) -> int:
        return LINE_CODES[self.code]

    @property
    def chip_s(self) -> float:
        """Duration of one constant-level chip, s (Ts for NRZ, Ts/2 for Manchester)."""
        return self.Ts_s / self.chips_per_bit

    def frame_duration_s(self, n_payload: int) -> float:
        """Time a frame with ``n_payload`` payload bytes takes on the line, s (preamble to last bit)."""
        return self.format.n_bits(n_payload) * self.Ts_s

    def chips(self, frame: Frame) -> np.ndarray:
        """The chips of ``frame`` in this protocol's line code."""
        return line_encode(frame.bits, self.code)
