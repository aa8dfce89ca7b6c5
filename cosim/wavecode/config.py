"""The scenario tables of a wave-code link: the sensors the decoders read, the decoder, the throughput search.

The decoders never see the simulation's truth: an upload (a layer's code) is decoded from what the wellhead
recorder measures, a download (the ground valve pulsed) from what the distributor's pressure gauge measures.
Each sensor has its own sampling period, noise and resolution, and may lose samples like the controller's
measurements (the scenario's ``[anomalies]``). The tables, every key optional::

    [wellhead]                             # the wellhead recorder: whole-well flow Q and wellhead pressure P0
    te_s = 1.0                             # its sampling period, a whole number of the scenario's te_s (default te_s)
    noise_std = { Q = 0.03, P0 = 0.005 }   # Gaussian noise per sample, m^3/h and MPa (default 0)
    quantization = { Q = 0.01, P0 = 0.001 }  # resolution, m^3/h and MPa (default 0: none)
    anomalies = true                       # its samples are lost like [anomalies] says (drops, outages, bursts;
                                           # its own draws); a lost sample holds the last value (default true)

    [downhole]                             # the distributor's gauge of the post-valve pressure P (download)
    te_s = 1.0
    noise_std = { P = 0.005 }              # MPa
    quantization = { P = 0.001 }           # MPa
    anomalies = true

    [decoder]
    method = "threshold"                   # "threshold" (flow-adaptive double threshold) or "matched"
    uplink_signal = "Q"                    # what an upload is decoded from: "Q" or "P0"
    separation = "slots"                   # codes of several layers at once: "slots" (each decoded in its time
                                           # slot; codes that overlap must be the same frame, same or opposite
                                           # direction) or "cancellation" (decode_many; overlapping codes need
                                           # different protocols: bit period, line code or preamble)
    min_snr_db = 6.0                       # symbol SNR below which a decoded frame is not trusted, dB

    [throughput]                           # the throughput search (cosim.wavecode.throughput)
    layer = 3                              # the layer that sends (an upload)
    low = 3.0                              # the code's levels, m^3/h (the low level stays when the swing shrinks)
    high = 3.7
    code = "nrz"                           # line code (default "manchester")
    preamble = "barker13"
    payload_bytes = 0                      # 0: random 32-bit commands (address, value, CRC-8); n: random
    crc = "crc8"                           #    n-byte messages with this CRC (default crc8)
    Ts_s = [30.0, 24.0, 20.0, 16.0, 12.0, 10.0, 8.0, 6.0]   # the ladder of bit periods, s
    frames = 10                            # K: frames per rung (seeds seed, seed + 1, ...)
    t_s = 20.0                             # start of each trial's frame, s
    amplitude_Ts_s = 12.0                  # the bit period of the amplitude search, s (default: none)
    swings = [0.7, 0.5, 0.35, 0.25, 0.18]  # its ladder of peak-to-peak swings, m^3/h (high = low + swing)
    worst_case = true                      # add the worst-case payloads to each rung (runs, alternating bits)
    scenario_frames = true                 # search every frame of the scenario meant to be decoded too: each
                                           # upload (its layers, levels, line code) and download (the ground
                                           # valve's levels); its own bit period joins its ladder

Every value is checked here; the relations with the rest of the scenario (sampling periods that are whole
multiples of ``te_s``, the layer number, the levels) are checked by :class:`cosim.scenario.Scenario`.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from .crc import CRC_CATALOGUE
from .decoder import DECODE_METHODS
from .exceptions import WavecodeSpecError
from .protocol import LINE_CODES, PREAMBLES

__all__ = [
    "SEPARATIONS",
    "UPLINK_SIGNALS",
    "DecoderConfig",
    "DownholeSensor",
    "ThroughputSpec",
    "WellheadSensors",
    "decoder_from_data",
    "downhole_from_data",
    "throughput_from_data",
    "wellhead_from_data",
]

UPLINK_SIGNALS = ("Q", "P0")
"""Wellhead signals an upload can be decoded from."""
SEPARATIONS = ("slots", "cancellation")
"""How codes of several layers at once are told apart."""


class _Field(WavecodeSpecError):
    """A bad value of one field; the reader adds the table's location."""

    def __init__(self, name: str, detail: str) -> None:
        super().__init__(f"{name} {detail}")
        self.field = name
        self.detail = detail


@contextlib.contextmanager
def _at(where: str) -> Iterator[None]:
    try:
        yield
    except _Field as exc:
        raise WavecodeSpecError(f"{where}.{exc.field} {exc.detail}") from None


def _number(name: str, v: Any, lo: float = 0.0, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _Field(name, f"must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise _Field(name, f"must be finite, got {v!r}")
    if x < lo or (lo_open and x == lo):
        raise _Field(name, f"must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    return x


def _period(name: str, v: Any) -> float | None:
    return None if v is None else _number(name, v, 0.0, lo_open=True)


def _flag(name: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise _Field(name, f"must be true or false, got {v!r}")
    return v


def _choice(name: str, v: Any, options) -> str:
    if not isinstance(v, str) or v not in options:
        raise _Field(name, f"must be one of {sorted(options)}, got {v!r}")
    return v


def _count(name: str, v: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        rng = f"an integer >= {lo}" if hi is None else f"an integer in {lo}..{hi}"
        raise _Field(name, f"must be {rng}, got {v!r}")
    return int(v)


def _ladder(name: str, v: Any) -> tuple[float, ...]:
    if not isinstance(v, list | tuple) or not v:
        raise _Field(name, f"must be a non-empty list of numbers, got {v!r}")
    values = tuple(_number(f"{name}[{i + 1}]", x, 0.0, lo_open=True) for i, x in enumerate(v))
    if len(set(values)) != len(values):
        raise _Field(name, f"must not repeat a value, got {list(v)!r}")
    return tuple(sorted(values, reverse=True))


def _put(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


# ---------------------------------------------------------------------------------------------------
# sensors
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WellheadSensors:
    """The wellhead recorder an upload is decoded from (whole-well flow ``Q``, wellhead pressure ``P0``)."""

    te_s: float | None = None
    """Sampling period, s (a whole number of the scenario's ``te_s``; None: the scenario's ``te_s``)."""
    noise_std_Q: float = 0.0
    """Gaussian noise on Q, m^3/h (>= 0)."""
    noise_std_P0: float = 0.0
    """Gaussian noise on P0, MPa (>= 0)."""
    quantization_Q: float = 0.0
    """Resolution of Q, m^3/h (0: none)."""
    quantization_P0: float = 0.0
    """Resolution of P0, MPa (0: none)."""
    anomalies: bool = True
    """Lose samples as the scenario's ``[anomalies]`` says (drops, outages, bursts; the recorder's own draws)."""

    signals = ("Q", "P0")

    def __post_init__(self) -> None:
        _put(self, "te_s", _period("te_s", self.te_s))
        for s in self.signals:
            _put(self, f"noise_std_{s}", _number(f"noise_std.{s}", getattr(self, f"noise_std_{s}")))
            _put(self, f"quantization_{s}", _number(f"quantization.{s}", getattr(self, f"quantization_{s}")))
        _flag("anomalies", self.anomalies)

    def noise_std(self, signal: str) -> float:
        return getattr(self, f"noise_std_{signal}")

    def quantization(self, signal: str) -> float:
        return getattr(self, f"quantization_{signal}")


@dataclass(frozen=True)
class DownholeSensor:
    """The distributor's gauge a download is decoded from (post-valve pressure ``P``)."""

    te_s: float | None = None
    """Sampling period, s (a whole number of the scenario's ``te_s``; None: the scenario's ``te_s``)."""
    noise_std_P: float = 0.0
    """Gaussian noise on P, MPa (>= 0)."""
    quantization_P: float = 0.0
    """Resolution of P, MPa (0: none)."""
    anomalies: bool = True
    """Lose samples as the scenario's ``[anomalies]`` says (the gauge's own draws)."""

    signals = ("P",)

    def __post_init__(self) -> None:
        _put(self, "te_s", _period("te_s", self.te_s))
        _put(self, "noise_std_P", _number("noise_std.P", self.noise_std_P))
        _put(self, "quantization_P", _number("quantization.P", self.quantization_P))
        _flag("anomalies", self.anomalies)

    def noise_std(self, signal: str) -> float:
        return getattr(self, f"noise_std_{signal}")

    def quantization(self, signal: str) -> float:
        return getattr(self, f"quantization_{signal}")


def _table(data: Any, where: str, keys: set[str]) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise WavecodeSpecError(f"{where} must be a table, got {data!r}")
    unknown = sorted(set(data) - keys)
    if unknown:
        raise WavecodeSpecError(f"{where}: unknown key(s) {unknown}; expected {sorted(keys)}")
    return data


def _per_signal(data: Mapping[str, Any], key: str, signals: tuple[str, ...], where: str) -> dict[str, Any]:
    """``noise_std = { Q = ..., P0 = ... }`` as ``{"noise_std_Q": ..., ...}`` (only the signals given)."""
    if key not in data:
        return {}
    d = data[key]
    if not isinstance(d, Mapping):
        raise WavecodeSpecError(f"{where}.{key} must be a table {{{', '.join(signals)}}}, got {d!r}")
    unknown = sorted(set(d) - set(signals))
    if unknown:
        raise WavecodeSpecError(f"{where}.{key}: unknown signal(s) {unknown}; expected {list(signals)}")
    return {f"{key}_{s}": v for s, v in d.items()}


def _sensor_from_data(cls, data: Any, where: str):
    d = _table(data, where, {"te_s", "noise_std", "quantization", "anomalies"})
    kw: dict[str, Any] = {k: d[k] for k in ("te_s", "anomalies") if k in d}
    kw |= _per_signal(d, "noise_std", cls.signals, where)
    kw |= _per_signal(d, "quantization", cls.signals, where)
    with _at(where):
        return cls(**kw)


def wellhead_from_data(data: Any, where: str = "wellhead") -> WellheadSensors:
    """The ``[wellhead]`` table (see the module docstring); errors name ``where`` and the field.

    Parameters
    ----------
    data : mapping
        The parsed ``[wellhead]`` table.
    where : str
        The table's name in the messages (with the field).
    """
    return _sensor_from_data(WellheadSensors, data, where)


def downhole_from_data(data: Any, where: str = "downhole") -> DownholeSensor:
    """The ``[downhole]`` table (see the module docstring); errors name ``where`` and the field.

    Parameters
    ----------
    data : mapping
        The parsed ``[downhole]`` table.
    where : str
        The table's name in the messages (with the field).
    """
    return _sensor_from_data(DownholeSensor, data, where)


# ---------------------------------------------------------------------------------------------------
# decoder
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DecoderConfig:
    """How a run's codes are decoded (:func:`cosim.wavecode.link.decode_run`)."""

    method: str = "threshold"
    """Decision method of :func:`cosim.wavecode.decode`: "threshold" or "matched"."""
    uplink_signal: str = "Q"
    """Wellhead signal an upload is decoded from: "Q" or "P0"."""
    separation: str = "slots"
    """Codes of several layers at once: "slots" or "cancellation" (see the module docstring)."""
    min_snr_db: float = 6.0
    """Symbol SNR below which a decoded frame is not trusted (the verdict is weak_signal), dB."""

    def __post_init__(self) -> None:
        _choice("method", self.method, DECODE_METHODS)
        _choice("uplink_signal", self.uplink_signal, UPLINK_SIGNALS)
        _choice("separation", self.separation, SEPARATIONS)
        if isinstance(self.min_snr_db, bool) or not isinstance(self.min_snr_db, int | float):
            raise _Field("min_snr_db", f"must be a number, got {self.min_snr_db!r}")
        if not math.isfinite(self.min_snr_db):
            raise _Field("min_snr_db", f"must be finite, got {self.min_snr_db!r}")
        _put(self, "min_snr_db", float(self.min_snr_db))


def decoder_from_data(data: Any, where: str = "decoder") -> DecoderConfig:
    """The ``[decoder]`` table (see the module docstring).

    Parameters
    ----------
    data : mapping
        The parsed ``[decoder]`` table.
    where : str
        The table's name in the messages (with the field).
    """
    d = _table(data, where, {"method", "uplink_signal", "separation", "min_snr_db"})
    with _at(where):
        return DecoderConfig(**d)


# ---------------------------------------------------------------------------------------------------
# throughput search
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ThroughputSpec:
    """What the throughput search sends (see the module docstring). Levels in m^3/h, times in s."""

    layer: int
    """The sending layer (1-based; checked against the well by :class:`cosim.scenario.Scenario`)."""
    low: float
    """Low level of the code, m^3/h (>= 0)."""
    high: float
    """High level of the code on the bit-period ladder, m^3/h (> low)."""
    Ts_s: tuple[float, ...]
    """Ladder of bit periods, s (> 0, distinct; held longest first)."""
    frames: int = 10
    """K: frames per rung, with the seeds ``seed .. seed + K - 1`` of the scenario."""
    t_s: float = 20.0
    """Start of each trial's frame, s (>= 0)."""
    code: str = "manchester"
    """Line code."""
    preamble: str = "barker13"
    """Preamble name."""
    payload_bytes: int = 0
    """0: random 32-bit commands; 1..64: random messages of this many bytes."""
    crc: str = "crc8"
    """CRC of the messages (a command always carries CRC-8)."""
    amplitude_Ts_s: float | None = None
    """Bit period of the smallest-amplitude search, s (None: no amplitude search)."""
    swings: tuple[float, ...] = ()
    """Ladder of peak-to-peak swings of that search, m^3/h (> 0, distinct; held largest first)."""
    worst_case: bool = True
    """Send the worst-case payloads (:data:`cosim.wavecode.throughput.WORST_CASE`) at every rung too."""
    scenario_frames: bool = True
    """Search every frame of the scenario meant to be decoded too (uploads and downloads, not only ``layer``)."""

    def __post_init__(self) -> None:
        _count("layer", self.layer, 1)
        _put(self, "low", _number("low", self.low))
        _put(self, "high", _number("high", self.high))
        if not self.low < self.high:
            raise _Field("high", f"must be above low ({self.low:g}), got {self.high:g}")
        _put(self, "Ts_s", _ladder("Ts_s", self.Ts_s))
        _count("frames", self.frames, 1, 1000)
        _put(self, "t_s", _number("t_s", self.t_s))
        _choice("code", self.code, LINE_CODES)
        _choice("preamble", self.preamble, PREAMBLES)
        _count("payload_bytes", self.payload_bytes, 0, 64)
        _choice("crc", self.crc, {"crc8", "crc16", *CRC_CATALOGUE})
        if self.payload_bytes == 0 and self.crc != "crc8":
            raise _Field("crc", f"a command always carries CRC-8 ('crc8'), got {self.crc!r}")
        _put(self, "amplitude_Ts_s", _period("amplitude_Ts_s", self.amplitude_Ts_s))
        swings = _ladder("swings", self.swings) if self.swings != () else ()
        if (self.amplitude_Ts_s is None) != (swings == ()):
            raise _Field("swings", "and amplitude_Ts_s go together: give both or neither")
        _put(self, "swings", swings)
        _flag("worst_case", self.worst_case)
        _flag("scenario_frames", self.scenario_frames)


_THROUGHPUT_KEYS = {f for f in ThroughputSpec.__dataclass_fields__}


def throughput_from_data(data: Any, where: str = "throughput") -> ThroughputSpec:
    """The ``[throughput]`` table (see the module docstring).

    Parameters
    ----------
    data : mapping
        The parsed ``[throughput]`` table.
    where : str
        The table's name in the messages (with the field).
    """
    d = _table(data, where, _THROUGHPUT_KEYS)
    missing = sorted({"layer", "low", "high", "Ts_s"} - set(d))
    if missing:
        raise WavecodeSpecError(f"{where}: missing key(s) {missing}")
    with _at(where):
        fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}  # checked there
        return ThroughputSpec(**fields)
