"""A frame as a set-point change: :class:`WaveCode`, and the parsing of its scenario entries.

:class:`WaveCode` has the interface of the scenario's set-point changes (``t_s`` and ``value_at(t, before)``,
like :class:`cosim.scenario.Square`): from ``t_s`` the set-point follows the frame's chips, each ``chip_s`` long,
at the low or the high level, and after the last chip it returns to the value before the code. The levels are
either absolute (``low``, ``high``, in the unit of the schedule: m^3/h for a layer flow, a fraction for the ground
valve) or a peak-to-peak ``amplitude`` centred on the set-point under the code (the layer's working point).

Scenario forms (parsed by :func:`wavecode_from_dict` and :func:`wavecode_tables_from_data`; every key is checked
and errors name the field)::

    [[setpoints]]                                   # a change of one layer's schedule
    initial = 3.0
    changes = [
        { type = "wavecode", t_s = 400.0, Ts_s = 20.0, message = "P=12.3", low = 3.0, high = 3.7, crc = "crc16" },
    ]

    [[wavecode]]                                    # or a table of its own, naming the layer
    layer = 3
    t_s = 400.0
    command = { address = 3, value = 1500 }         # the 32-bit command (CRC-8), instead of a message
    code = "nrz"
    Ts_s = 20.0
    amplitude = 0.7                                 # centred on the layer's set-point at t_s

Keys: ``message`` (text, sent as UTF-8) or ``command`` (``{address, value}``), exactly one; ``t_s`` (start, s);
``Ts_s`` (bit period, s); ``low`` and ``high``, or ``amplitude`` (> 0); optional ``code`` ("manchester" default,
or "nrz"), ``crc`` ("crc16" default, "crc8", or a catalogue name; a command always uses CRC-8), ``preamble``
("barker13" default, "barker11", "barker7"), ``invert`` (false default: bit 1 / the high chip is the high level;
true sends the code upside down, e.g. a layer coding opposite to another, Fig. 17 at 800-1200 s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .crc import CRC_CATALOGUE, crc_spec
from .exceptions import WavecodeError, WavecodeSpecError
from .protocol import (
    COMMAND_FORMAT,
    LINE_CODES,
    PREAMBLES,
    Frame,
    FrameFormat,
    Protocol,
    build_frame,
    command_frame,
)

__all__ = [
    "WAVECODE_CHANGE_KEYS",
    "WAVECODE_TABLE_KEYS",
    "WaveCode",
    "check_swing",
    "wavecode_from_dict",
    "wavecode_tables_from_data",
]

_TIME_TOL = 1e-9
"""Chip boundaries are compared with this tolerance, in chips, so that ``t = k * te`` lands on the intended chip."""


def _level(name: str, v: object) -> float:
    """An absolute level of a code: a finite number."""
    if v is None or isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise WavecodeError(f"{name} must be a finite number, got {v!r}")
    return v


@dataclass(frozen=True)
class WaveCode:
    """One frame sent as a set-point schedule change (see the module docstring)."""

    t_s: float
    """Start of the first chip, s."""
    protocol: Protocol
    """Bit period, line code and frame format."""
    frame: Frame
    """What is sent."""
    low: float | None = None
    """Absolute low level (with ``high``), or None when ``amplitude`` is given."""
    high: float | None = None
    """Absolute high level (with ``low``), or None when ``amplitude`` is given."""
    amplitude: float | None = None
    """Peak-to-peak swing centred on the set-point under the code (instead of ``low`` and ``high``)."""
    invert: bool = False
    """Send the high chips at the low level and the low chips at the high level."""
    _chips: tuple[int, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.t_s, bool) or not isinstance(self.t_s, int | float) or not math.isfinite(self.t_s):
            raise WavecodeError(f"t_s must be a finite number of seconds, got {self.t_s!r}")
        if not isinstance(self.protocol, Protocol):
            raise WavecodeError(f"protocol must be a Protocol, got {type(self.protocol).__name__}")
        if not isinstance(self.frame, Frame):
            raise WavecodeError(f"frame must be a Frame, got {type(self.frame).__name__}")
        if self.frame.format != self.protocol.format:
            raise WavecodeError("frame: its format must be the protocol's format")
        absolute = self.low is not None or self.high is not None
        if absolute == (self.amplitude is not None):
            raise WavecodeError("give either low and high or amplitude, not both and not neither")
        if absolute:
            low, high = _level("low", self.low), _level("high", self.high)
            if not low < high:
                raise WavecodeError(f"low must be below high, got low = {self.low!r}, high = {self.high!r}")
        else:
            a = self.amplitude
            if isinstance(a, bool) or not isinstance(a, int | float) or not (math.isfinite(a) and a > 0):
                raise WavecodeError(f"amplitude must be a finite number > 0, got {a!r}")
        if not isinstance(self.invert, bool):
            raise WavecodeError(f"invert must be true or false, got {self.invert!r}")
        object.__setattr__(self, "_chips", tuple(int(c) for c in self.protocol.chips(self.frame)))

    # -- the schedule interface ----------------------------------------------------------------------
    @property
    def Ts_s(self) -> float:
        """Bit period, s."""
        return self.protocol.Ts_s

    @property
    def chip_s(self) -> float:
        """Duration of one chip, s."""
        return self.protocol.chip_s

    @property
    def chips(self) -> tuple[int, ...]:
        """The chips of the frame (1 = high chip, before ``invert``)."""
        return self._chips

    @property
    def bits(self) -> tuple[int, ...]:
        """The frame's bits, preamble first."""
        return self.frame.bits

    @property
    def n_bits(self) -> int:
        return self.frame.n_bits

    @property
    def duration_s(self) -> float:
        """Time on the line, s."""
        return self.n_bits * self.Ts_s

    @property
    def end_s(self) -> float:
        """End of the last chip, s: from here the set-point is the value before the code again."""
        return self.t_s + self.duration_s

    def levels(self, before: float) -> tuple[float, float]:
        """``(low, high)`` for a set-point ``before`` under the code."""
        if self.amplitude is not None:
            return before - 0.5 * self.amplitude, before + 0.5 * self.amplitude
        if self.low is None or self.high is None:  # either amplitude or both levels (checked when made)
            raise WavecodeError("give either low and high or amplitude, not both and not neither")
        return float(self.low), float(self.high)

    def swing(self, before: float) -> float:
        """Peak-to-peak swing of the code, ``high - low``."""
        lo, hi = self.levels(before)
        return hi - lo

    def chip_index(self, t: float) -> int:
        """Index of the chip on the line at ``t`` (negative before ``t_s``, ``len(chips)`` or more after the end)."""
        return math.floor((t - self.t_s) / self.chip_s + _TIME_TOL)

    def value_at(self, t: float, before: float) -> float:
        """The set-point at ``t`` (``t >= t_s``) given the value ``before`` under the code."""
        k = self.chip_index(t)
        if k < 0 or k >= len(self._chips):
            return before
        lo, hi = self.levels(before)
        return hi if self._chips[k] != self.invert else lo

    def ideal(self, t, before: float) -> np.ndarray:
        """The ideal square wave at the times ``t`` (``before`` outside the code), vectorised ``value_at``."""
        t = np.asarray(t, dtype=float)
        k = np.floor((t - self.t_s) / self.chip_s + _TIME_TOL).astype(np.int64)
        inside = (k >= 0) & (k < len(self._chips))
        lo, hi = self.levels(before)
        chips = np.asarray(self._chips, dtype=bool) != self.invert
        out = np.full(t.shape, float(before))
        out[inside] = np.where(chips[k[inside]], hi, lo)
        return out

    def transitions(self) -> np.ndarray:
        """Times of the level changes inside the code, s (the chip boundaries where the chip value changes)."""
        c = np.asarray(self._chips)
        idx = np.nonzero(np.diff(c))[0] + 1
        return self.t_s + idx * self.chip_s

    @classmethod
    def from_message(
        cls,
        message: str | bytes,
        t_s: float,
        Ts_s: float,
        *,
        code: str = "manchester",
        crc: str = "crc16",
        preamble: str = "barker13",
        low: float | None = None,
        high: float | None = None,
        amplitude: float | None = None,
        invert: bool = False,
    ) -> WaveCode:
        """A wave code sending ``message`` in a variable-length frame."""
        protocol = Protocol(Ts_s, code, FrameFormat(preamble=preamble, crc=crc))
        return cls(t_s, protocol, build_frame(message, protocol.format), low, high, amplitude, invert)

    @classmethod
    def from_command(
        cls,
        address: int,
        value: int,
        t_s: float,
        Ts_s: float,
        *,
        code: str = "manchester",
        preamble: str = "barker13",
        low: float | None = None,
        high: float | None = None,
        amplitude: float | None = None,
        invert: bool = False,
    ) -> WaveCode:
        """A wave code sending the 32-bit command (address, value, CRC-8)."""
        frame = command_frame(address, value, preamble)
        return cls(t_s, Protocol(Ts_s, code, frame.format), frame, low, high, amplitude, invert)


def check_swing(code: WaveCode, before: float, limit: float, where: str = "wave code") -> None:
    """Refuse a code whose swing exceeds ``limit`` (the wave-code limit amplitude of Fig. 5 at the operating point,
    e.g. ``abs(fmu_plant.hydraulics.wave_code_amplitude(...).dq[layer - 1])`` for a layer flow code).

    Raises
    ------
    WavecodeError
        The swing is larger than the limit (both named, in the schedule's unit).

    Parameters
    ----------
    code : WaveCode
        The code.
    before : float
        The schedule's value under the code (a code with ``amplitude`` is centred on it).
    limit : float
        The largest swing allowed, in the schedule's unit.
    where : str
        The code in the message.
    """
    if isinstance(limit, bool) or not isinstance(limit, int | float) or not (math.isfinite(limit) and limit >= 0):
        raise WavecodeError(f"{where}: the limit amplitude must be a finite number >= 0, got {limit!r}")
    s = code.swing(before)
    if s > limit * (1 + 1e-12):
        raise WavecodeError(
            f"{where}: the code swings {s:g} (low {code.levels(before)[0]:g}, high {code.levels(before)[1]:g}) but the "
            f"wave-code limit amplitude at the operating point is {limit:g}"
        )


# ---------------------------------------------------------------------------------------------------
# scenario entries
# ---------------------------------------------------------------------------------------------------
WAVECODE_CHANGE_KEYS = frozenset(
    {"type", "t_s", "Ts_s", "message", "command", "code", "crc", "preamble", "low", "high", "amplitude", "invert"}
)
"""Keys of a ``{ type = "wavecode", ... }`` set-point change."""

WAVECODE_TABLE_KEYS = (WAVECODE_CHANGE_KEYS - {"type"}) | {"layer"}
"""Keys of a ``[wavecode]`` / ``[[wavecode]]`` table."""


def _number(where: str, v: Any, lo: float | None = None, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise WavecodeSpecError(f"{where} must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise WavecodeSpecError(f"{where} must be finite, got {v!r}")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise WavecodeSpecError(f"{where} must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    return x


def _choice(where: str, v: Any, options) -> str:
    if not isinstance(v, str) or v not in options:
        raise WavecodeSpecError(f"{where} must be one of {sorted(options)}, got {v!r}")
    return v


def _int(where: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise WavecodeSpecError(f"{where} must be an integer in {lo}..{hi}, got {v!r}")
    return int(v)


def _parse(d: Mapping[str, Any], where: str, keys: frozenset[str]) -> WaveCode:
    unknown = sorted(set(d) - keys)
    if unknown:
        raise WavecodeSpecError(f"{where}: unknown key(s) {unknown}; expected {sorted(keys)}")
    missing = sorted({"t_s", "Ts_s"} - set(d))
    if missing:
        raise WavecodeSpecError(f"{where}: missing key(s) {missing}")
    if ("message" in d) == ("command" in d):
        raise WavecodeSpecError(f"{where}: give exactly one of 'message' (text) and 'command' ({{address, value}})")
    t_s = _number(f"{where}.t_s", d["t_s"], 0.0)
    Ts = _number(f"{where}.Ts_s", d["Ts_s"], 0.0, lo_open=True)
    code = _choice(f"{where}.code", d.get("code", "manchester"), LINE_CODES)
    preamble = _choice(f"{where}.preamble", d.get("preamble", "barker13"), PREAMBLES)
    invert = d.get("invert", False)
    if not isinstance(invert, bool):
        raise WavecodeSpecError(f"{where}.invert must be true or false, got {invert!r}")
    absolute = [k for k in ("low", "high") if k in d]
    if "amplitude" in d and absolute:
        raise WavecodeSpecError(f"{where}: give either 'low' and 'high' or 'amplitude', not both")
    if "amplitude" not in d and len(absolute) != 2:
        raise WavecodeSpecError(f"{where}: give both 'low' and 'high' (absolute levels) or 'amplitude'")
    levels: dict[str, float] = {}
    if "amplitude" in d:
        levels["amplitude"] = _number(f"{where}.amplitude", d["amplitude"], 0.0, lo_open=True)
    else:
        levels = {k: _number(f"{where}.{k}", d[k], 0.0) for k in ("low", "high")}
        if not levels["low"] < levels["high"]:
            raise WavecodeSpecError(f"{where}: low must be below high, got low = {d['low']!r}, high = {d['high']!r}")
    crc_names = {"crc8", "crc16", *CRC_CATALOGUE}
    if "command" in d:
        cmd = d["command"]
        if not isinstance(cmd, Mapping) or set(cmd) != {"address", "value"}:
            raise WavecodeSpecError(f"{where}.command must be a table {{address, value}}, got {cmd!r}")
        if "crc" in d and crc_spec(_choice(f"{where}.crc", d["crc"], crc_names)) != COMMAND_FORMAT.crc_spec:
            raise WavecodeSpecError(f"{where}.crc: a command always carries CRC-8 ('crc8'), got {d['crc']!r}")
        address = _int(f"{where}.command.address", cmd["address"], 0, 255)
        value = _int(f"{where}.command.value", cmd["value"], 0, 65535)
        return WaveCode.from_command(address, value, t_s, Ts, code=code, preamble=preamble, invert=invert, **levels)
    message = d["message"]
    if not isinstance(message, str):
        raise WavecodeSpecError(f"{where}.message must be a text string, got {message!r}")
    crc = _choice(f"{where}.crc", d.get("crc", "crc16"), crc_names)
    n = len(message.encode("utf-8"))
    limit = FrameFormat().max_payload_bytes
    if n > limit:
        raise WavecodeSpecError(f"{where}.message must be at most {limit} bytes in UTF-8, got {n}")
    return WaveCode.from_message(message, t_s, Ts, code=code, crc=crc, preamble=preamble, invert=invert, **levels)


def wavecode_from_dict(d: Any, where: str = "wavecode") -> WaveCode:
    """A ``{ type = "wavecode", ... }`` set-point change (the scenario parser calls this for that type).

    Parameters
    ----------
    d : mapping
        The parsed TOML table of the change (``type`` must be "wavecode").
    where : str
        Location for the error messages, e.g. ``"s.toml: setpoints[3].changes[1]"``.

    Raises
    ------
    WavecodeSpecError
        An unknown or missing key (listed) or an invalid value (field, expected, got). A ScenarioError too.
    """
    if not isinstance(d, Mapping):
        raise WavecodeSpecError(f"{where} must be a table, got {d!r}")
    if d.get("type") != "wavecode":
        raise WavecodeSpecError(f"{where}.type must be 'wavecode', got {d.get('type')!r}")
    return _parse(d, where, WAVECODE_CHANGE_KEYS)


def wavecode_tables_from_data(data: Any, n_layers: int, where: str = "wavecode") -> list[tuple[int, WaveCode]]:
    """The ``[wavecode]`` table (or ``[[wavecode]]`` list of tables) of a scenario: ``[(layer, WaveCode), ...]``.

    ``layer`` is 1-based, in ``1..n_layers``. The caller inserts each code into that layer's set-point changes
    (keeping them in time order; a code with ``amplitude`` is centred on the set-point under it).

    Raises
    ------
    WavecodeSpecError
        As :func:`wavecode_from_dict`, plus a missing or out-of-range ``layer``.

    Parameters
    ----------
    data : mapping or list of mapping
        The parsed table or tables.
    n_layers : int
        Layers of the well.
    where : str
        The table's name in the messages.
    """
    if isinstance(n_layers, bool) or not isinstance(n_layers, int) or n_layers < 1:
        raise WavecodeSpecError(f"{where}: n_layers must be an integer >= 1, got {n_layers!r}")
    tables = data if isinstance(data, list) else [data]
    out = []
    for j, d in enumerate(tables):
        w = f"{where}[{j + 1}]" if isinstance(data, list) else where
        if not isinstance(d, Mapping):
            raise WavecodeSpecError(f"{w} must be a table, got {d!r}")
        if "layer" not in d:
            raise WavecodeSpecError(f"{w}: missing key(s) ['layer']")
        layer = _int(f"{w}.layer", d["layer"], 1, n_layers)
        out.append((layer, _parse(d, w, WAVECODE_TABLE_KEYS)))
    return out
