"""Wave-code communication: frames, line codes, set-point schedules, decoding and quality figures.

Signal-level only (numpy and scipy); the closed loop through the plant uses these pieces:

* :mod:`~cosim.wavecode.crc` - CRC-8/AUTOSAR and CRC-16/IBM-3740 (CCITT-FALSE) in the Rocksoft model.
* :mod:`~cosim.wavecode.protocol` - preambles, frame format, frames, the 32-bit command, NRZ and Manchester.
* :mod:`~cosim.wavecode.schedule` - :class:`WaveCode`, a frame as a set-point change, and the scenario entries.
* :mod:`~cosim.wavecode.decoder` - :func:`decode` from a recorded signal, two decision methods.
* :mod:`~cosim.wavecode.quality` - square-wave fidelity, symbol error rate, frame success, timing, valve travel.
* :mod:`~cosim.wavecode.synthetic` - test signals (lag, overshoot, noise, drift, uneven and held samples) and the
  comparison of the decision methods (``python -m cosim.wavecode.synthetic``).

The closed loop (imported by name, not from this package, since they build on :mod:`cosim.scenario`):

* :mod:`~cosim.wavecode.config` - the scenario tables ``[wellhead]``, ``[downhole]``, ``[decoder]``, ``[throughput]``.
* :mod:`~cosim.wavecode.limits` - the Fig. 5 limit amplitude at an operating point, the openings of given flows.
* :mod:`~cosim.wavecode.sensors` - the wellhead recorder and the downhole gauge the master records.
* :mod:`~cosim.wavecode.link` - a run's frames decoded from the sensors, their quality figures, what each frame
  is for (a message or a demonstration), and a user's message sent in frames and read back.
* :mod:`~cosim.wavecode.throughput` - the throughput search of the frames a scenario sends (trials as plain
  functions, a local process pool; worst-case payloads, Clopper-Pearson bounds, a group of layer data).
* :mod:`~cosim.wavecode.multiplex` - two layers uploading at once: Walsh-Hadamard spreading against time slots.
* :mod:`~cosim.wavecode.report` and :mod:`~cosim.wavecode.plots` - the text tables and the waterfall plot.
"""

from .crc import CRC_ALIASES, CRC_CATALOGUE, CrcSpec, crc_spec
from .decoder import (
    DECODE_METHODS,
    DecodeResult,
    DecoderSettings,
    SymbolDecisions,
    Verdict,
    decode,
    decode_many,
    subtract_code,
)
from .exceptions import (
    BadLengthError,
    CrcMismatchError,
    DecodeFailure,
    NoPreambleError,
    TruncatedFrameError,
    WavecodeError,
    WavecodeSpecError,
    WeakSignalError,
)
from .protocol import (
    COMMAND_FORMAT,
    LINE_CODES,
    PREAMBLES,
    Frame,
    FrameFormat,
    Protocol,
    bits_to_bytes,
    build_frame,
    bytes_to_bits,
    command_frame,
    command_payload,
    line_encode,
    parse_body,
    parse_command,
)
from .quality import (
    Fidelity,
    Transition,
    bits_per_minute,
    command_delivery_time_s,
    frame_success,
    square_wave_fidelity,
    symbol_error_rate,
    symbol_errors,
    valve_travel_per_bit,
)
from .schedule import (
    WAVECODE_CHANGE_KEYS,
    WAVECODE_TABLE_KEYS,
    WaveCode,
    check_swing,
    wavecode_from_dict,
    wavecode_tables_from_data,
)

__all__ = [
    "COMMAND_FORMAT",
    "CRC_ALIASES",
    "CRC_CATALOGUE",
    "DECODE_METHODS",
    "LINE_CODES",
    "PREAMBLES",
    "WAVECODE_CHANGE_KEYS",
    "WAVECODE_TABLE_KEYS",
    "BadLengthError",
    "CrcMismatchError",
    "CrcSpec",
    "DecodeFailure",
    "DecodeResult",
    "DecoderSettings",
    "Fidelity",
    "Frame",
    "FrameFormat",
    "NoPreambleError",
    "Protocol",
    "SymbolDecisions",
    "Transition",
    "TruncatedFrameError",
    "Verdict",
    "WaveCode",
    "WavecodeError",
    "WavecodeSpecError",
    "WeakSignalError",
    "bits_per_minute",
    "bits_to_bytes",
    "build_frame",
    "bytes_to_bits",
    "check_swing",
    "command_delivery_time_s",
    "command_frame",
    "command_payload",
    "crc_spec",
    "decode",
    "decode_many",
    "frame_success",
    "line_encode",
    "parse_body",
    "parse_command",
    "square_wave_fidelity",
    "subtract_code",
    "symbol_error_rate",
    "symbol_errors",
    "valve_travel_per_bit",
    "wavecode_from_dict",
    "wavecode_tables_from_data",
]
