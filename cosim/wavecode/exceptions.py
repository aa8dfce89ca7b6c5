"""Errors of the wave-code layer.

Bad input (a negative symbol period, a message too long for its length field, an unknown line code) raises
:class:`WavecodeError`; a bad ``wavecode`` entry of a scenario raises :class:`WavecodeSpecError`, which is also a
:class:`cosim.exceptions.ScenarioError`, so the scenario loader and the CLI report it like any other scenario
mistake. A frame the decoder could not read is not an error of the caller: :func:`cosim.wavecode.decode` returns a
result whose verdict names the failure, and :meth:`~cosim.wavecode.DecodeResult.raise_for_verdict` turns it into
one of the :class:`DecodeFailure` subclasses below when an exception is wanted.
"""

from __future__ import annotations

from ..exceptions import CosimError, ScenarioError

__all__ = [
    "BadLengthError",
    "CrcMismatchError",
    "DecodeFailure",
    "NoPreambleError",
    "TruncatedFrameError",
    "WavecodeError",
    "WavecodeSpecError",
    "WeakSignalError",
]


class WavecodeError(CosimError, ValueError):
    """An input of the encoder, the decoder or a quality figure is invalid (names the field, expected vs got)."""


class WavecodeSpecError(WavecodeError, ScenarioError):
    """A ``wavecode`` set-point change or a ``[wavecode]`` table of a scenario holds an unknown key or a bad value."""


class DecodeFailure(CosimError, RuntimeError):
    """A recorded signal did not give a valid frame (raised only by ``DecodeResult.raise_for_verdict``)."""


class NoPreambleError(DecodeFailure):
    """No correlation peak with the preamble reached the detection thresholds."""


class TruncatedFrameError(DecodeFailure):
    """The preamble was found but the record (or the time slot) ends before the frame's last symbol."""


class BadLengthError(DecodeFailure):
    """The decoded length field asks for more payload bytes than the frame format allows."""


class WeakSignalError(DecodeFailure):
    """The preamble was found but the symbol SNR is below the decoder's minimum: the decisions are not trusted."""


class CrcMismatchError(DecodeFailure):
    """Every symbol was decided but the received CRC differs from the one computed over the decoded bytes."""
