"""The serialised FMU state of this project's FMUs: a versioned, checksummed byte format.

The bytes are a header (an 8-byte magic naming the FMU type, the format version, the payload length and the
SHA-256 of the payload) followed by the payload as JSON (:class:`StateCodec`). Reading checks everything before
anything is used; bytes that are not a whole state raise :class:`StateFormatError` with the reason. What the
slave hands the host is an :class:`FmuState` (a state) or a :class:`RefusedState` (bytes that could not be read:
fmi2SetFMUstate refuses it with the reason, see :class:`fmu_plant.fmi.guarded.GuardedSlave`).
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from typing import Any

__all__ = ["FmuState", "RefusedState", "StateCodec", "StateFormatError", "finite_number"]

_HEADER = struct.Struct("<8sHI32s")  # magic, version, payload length, sha256(payload)


class StateFormatError(ValueError):
    """Serialised bytes that are not a state of this FMU (the message says why)."""


class StateCodec:
    """The byte form of an FMU state of one FMU type: ``magic`` (8 bytes) and format ``version`` identify it.

    Parameters
    ----------
    magic : bytes
        Eight bytes that mark the FMU type's states.
    version : int
        The format version.
    """

    def __init__(self, magic: bytes, version: int) -> None:
        if not isinstance(magic, bytes) or len(magic) != 8:
            raise ValueError(f"magic must be 8 bytes, got {magic!r}")
        self.magic = magic
        self.version = int(version)

    def encode(self, payload: dict[str, Any]) -> bytes:
        """The serialised form of a state payload (plain JSON data): header with length and checksum, then JSON."""
        body = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode("utf-8")
        return _HEADER.pack(self.magic, self.version, len(body), hashlib.sha256(body).digest()) + body

    def decode(self, blob: bytes) -> dict[str, Any]:
        """The payload of serialised state bytes; :class:`StateFormatError` if the bytes are not a whole state.

        Checked in this order: length of the header, magic, format version, payload length, checksum, JSON object.
        """
        if not isinstance(blob, bytes | bytearray):
            raise StateFormatError(f"expected bytes, got {type(blob).__name__}")
        blob = bytes(blob)
        if len(blob) < _HEADER.size:
            raise StateFormatError(f"{len(blob)} bytes is shorter than the {_HEADER.size}-byte header of a state")
        magic, version, length, digest = _HEADER.unpack_from(blob)
        if magic != self.magic:
            raise StateFormatError(f"the bytes do not start with {self.magic!r}: not a state of this FMU")
        if version != self.version:
            raise StateFormatError(f"unsupported state format version {version}, this FMU reads {self.version}")
        body = blob[_HEADER.size :]
        if len(body) != length:
            raise StateFormatError(f"truncated or padded: the header announces {length} payload bytes, got {len(body)}")
        if hashlib.sha256(body).digest() != digest:
            raise StateFormatError("checksum mismatch: the state bytes are corrupted")
        try:
            payload = json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise StateFormatError(f"the payload is not valid JSON: {exc}") from None
        if not isinstance(payload, dict):
            raise StateFormatError(f"the payload must be a JSON object, got {type(payload).__name__}")
        return payload


class FmuState:
    """An FMU state handed to the host by fmi2GetFMUstate / fmi2DeSerializeFMUstate (plain JSON data).

    Parameters
    ----------
    payload : dict
        The state, plain JSON data.
    """

    __slots__ = ("payload",)

    def __init__(self, payload: dict[str, Any]) -> None:
        self.payload = payload


class RefusedState:
    """What fmi2DeSerializeFMUstate hands out for bytes that are not a state: restoring it is refused.

    Parameters
    ----------
    reason : str
        Why the bytes are not a state (logged when it is restored).
    """

    __slots__ = ("reason",)

    def __init__(self, reason: str) -> None:
        self.reason = reason


def finite_number(name: str, v: Any) -> float:
    """A finite number of a saved state (:class:`StateFormatError` naming ``name`` otherwise).

    Parameters
    ----------
    name : str
        The entry, named in the message.
    v : object
        The saved value.
    """
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise StateFormatError(f"{name} must be a number, got {type(v).__name__}")
    x = float(v)
    if not math.isfinite(x):
        raise StateFormatError(f"{name} is {x!r}, expected a finite number")
    return x
