"""The wave codes of a run, decoded from what the sensors measured, and their quality figures.

A scenario's codes become *transmissions* (:func:`transmissions`): one frame on the line, sent by one layer (an
upload, distributor -> wellhead), by several layers at once with the same frame (in the same or, with
``invert``, the opposite direction: the paper's 500-800 s and 800-1200 s codes, Figs. 15-17), or by the ground
valve (a download, wellhead -> distributor). Each is decoded (:func:`decode_run`) from one recorded signal
only, never from the simulation's truth:

* an upload from the wellhead recorder's ``wh.Q`` (or ``wh.P0``, ``[decoder] uplink_signal``), with the
  polarity the receiver knows from the schedule: the high chip raises the whole-well flow by the sum of the
  layers' swings (signed by their direction) and lowers the wellhead pressure (the pump curve);
* a download from the distributor's gauge ``dh.P``, polarity found from the preamble (``polarity=None``);

held samples (``wh.held``, ``dh.held``) are left out (``valid``) and the record is uneven when the scenario
jitters. Codes of several layers that overlap are told apart by their time slots (``separation = "slots"``:
each transmission is decoded inside ``[t_s - 1 chip, end + guard]``, where the receiver knows the schedule) or
by successive cancellation (``"cancellation"``, :func:`cosim.wavecode.decode_many`), as the scenario says.

The quality figures of each transmission (Sec. 4.2; :mod:`cosim.wavecode.quality`): square-wave fidelity of
every coding layer's flow against its set-point and of the received signal against its ideal (the sum of the
set-points for Q; for P the post-valve pressure the ground valve's opening gives at the set-point flows),
symbol errors and their rate against the frame sent, the frame verdict, transmission time (first pulse to
last decided bit), payload bits per minute, valve travel per bit (the nozzle commands ``u[i]`` of every layer
for an upload, the ground valve for a download, over the frame's time on the line), the time one 32-bit
command would take at that bit period with the measured channel delay, and the wave-code limit amplitude at
the operating point (:mod:`cosim.wavecode.limits`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from fmu_plant import hydraulics as hy
from fmu_plant.params import WellParams

from ..scenario import Scenario, SetpointSchedule, Square, WaveCodeSite
from .decoder import DecodeResult, DecoderSettings, decode, decode_many
from .exceptions import WavecodeError
from .limits import LimitAmplitude, ground_valve_limit, layer_limit_amplitude
from .protocol import COMMAND_FORMAT, Frame, FrameFormat, Protocol, parse_command
from .quality import Fidelity, bits_per_minute, command_delivery_time_s, square_wave_fidelity, valve_travel_per_bit
from .schedule import WaveCode

__all__ = [
    "DIRECTIONS",
    "MESSAGE_CHUNK_BYTES",
    "LinkResult",
    "MessagePlan",
    "MessageReading",
    "Transmission",
    "decode_run",
    "describe_payload",
    "ideal_post_valve_pressure",
    "link_table",
    "message_chunks",
    "read_message",
    "send_message",
    "slot_guard_s",
    "transmissions",
    "with_message",
]

_COLUMNS = {"Q": "wh.Q", "P0": "wh.P0", "P": "dh.P"}
_HELD = {"wh": "wh.held", "dh": "dh.held"}


@dataclass(frozen=True)
class Transmission:
    """One frame on the line (see the module docstring)."""

    link: str
    """"uplink" or "downlink"."""
    sites: tuple[WaveCodeSite, ...]
    """The codes that send it: one, or several layers with the same frame from the same instant."""
    t_start: float
    """Start of the time slot the decoder searches, s."""
    t_end: float
    """End of that slot, s."""
    net_swing: float
    """Uplink: the whole-well flow's ideal swing when every sending layer follows its code, signed (> 0: the
    high chip raises Q), m^3/h. Downlink: the ground valve's swing (fraction)."""

    @property
    def code(self) -> WaveCode:
        return self.sites[0].code

    @property
    def layers(self) -> tuple[int, ...]:
        return tuple(s.layer for s in self.sites if s.layer is not None)

    @property
    def demonstration(self) -> bool:
        """True for an upload whose layers send the same frame in opposite directions (some inverted, some
        not): meant to hold the whole-well flow, so that the wellhead cannot read it by construction (the
        paper's 800-1200 s codes, Figs. 15-17). Such a frame demonstrates the whole-well flow spread
        (:attr:`LinkResult.Q_range`); its decoding is reported but is no decoding failure."""
        return self.link == "uplink" and len({s.code.invert for s in self.sites}) > 1

    @property
    def purpose(self) -> str:
        """ "message" (a frame meant to be decoded where it is read) or "demonstration"."""
        return "demonstration" if self.demonstration else "message"

    @property
    def name(self) -> str:
        """``"layers 1+3 at 400 s"``, ``"layer 3 at 400 s"`` or ``"ground valve at 100 s"``."""
        if self.link == "downlink":
            return f"ground valve at {self.code.t_s:g} s"
        ls = self.layers
        return f"layer{'s' if len(ls) > 1 else ''} {'+'.join(map(str, ls))} at {self.code.t_s:g} s"


def _plant(scenario: Scenario) -> WellParams:
    """The scenario's plant parameters (a Scenario derives them from its well and mismatch)."""
    if scenario.plant is None:
        raise WavecodeError(f"{scenario.source}: the scenario has no plant parameters")
    return scenario.plant


def slot_guard_s(code: WaveCode | float) -> float:
    """Time after a frame's last chip that its slot keeps, s: the lag of the channel and the last decision.

    Parameters
    ----------
    code : WaveCode or float
        The frame, or its bit period, s.
    """
    Ts = code.Ts_s if isinstance(code, WaveCode) else float(code)
    return max(2.0 * Ts, 30.0)


def transmissions(scenario: Scenario) -> tuple[Transmission, ...]:
    """The scenario's codes as frames on the line, in time order (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Its wave codes (set-point changes, ``[[wavecode]]`` tables, the ground valve's schedule).
    """
    sites = scenario.wave_codes
    groups: list[list[WaveCodeSite]] = []
    for s in sites:
        for g in groups:
            h = g[0]
            if (h.link, h.code.t_s, h.code.protocol, h.code.frame) == (
                s.link,
                s.code.t_s,
                s.code.protocol,
                s.code.frame,
            ):
                g.append(s)
                break
        else:
            groups.append([s])
    out = []
    starts = sorted({g[0].code.t_s for g in groups})
    for g in groups:
        code = g[0].code
        later = [t for t in starts if t >= code.end_s - 1e-9]
        t_end = min([code.end_s + slot_guard_s(code), *later[:1]]) if later else code.end_s + slot_guard_s(code)
        if g[0].link == "uplink":
            r, _ = scenario.operating_point(code.t_s, g)
            net: float = sum(
                s.code.swing(float(r[layer - 1])) * (-1.0 if s.code.invert else 1.0)
                for s in g
                if (layer := s.layer) is not None  # an upload's sites are layers
            )
        else:
            net = code.swing(scenario.operating_point(code.t_s, g)[1])
        out.append(Transmission(g[0].link, tuple(g), max(0.0, code.t_s - code.chip_s), t_end, float(net)))
    return tuple(out)


def describe_payload(result: DecodeResult) -> str:
    """The decoded payload for a table: a command as ``"address 3, value 3000"``, text in quotes, else hex; the
    verdict when nothing was read.

    Parameters
    ----------
    result : DecodeResult
        A decoded frame.
    """
    if result.payload is None:
        return f"({result.verdict.value})"
    if result.protocol.format == COMMAND_FORMAT:
        a, v = parse_command(result.payload)
        return f"address {a}, value {v}"
    text = result.text
    if text is not None and text.isprintable():
        return repr(text)
    return result.payload.hex()


def ideal_post_valve_pressure(scenario: Scenario, table: pd.DataFrame) -> np.ndarray:
    """The post-valve pressure P the ground valve opening of each row gives with every layer at its set-point
    (Eq. 6 and the pump curve, on the plant), MPa: the ideal of a download's pressure code.

    Parameters
    ----------
    scenario : Scenario
        Its plant.
    table : pandas.DataFrame
        A run's results table (its set-points ``r[i]`` and ground valve opening ``beta0``).
    """
    p = _plant(scenario)
    n = scenario.n_layers
    Q = table[[f"r[{i + 1}]" for i in range(n)]].to_numpy(float).sum(axis=1)
    beta0 = table["beta0"].to_numpy(float) if "beta0" in table else np.full(len(table), scenario.ground_valve)
    H = hy.pump_head(Q, p.pump_H0_m, p.pump_a_m_per_m3h2)
    P0 = p.p_supply_MPa + p.rho_kg_m3 * p.g_m_s2 * H * 1e-6
    C0 = hy.ground_valve_coefficient(beta0, p.C0_max)
    return P0 - Q * Q / (C0 * C0)


@dataclass(frozen=True)
class LinkResult:
    """One transmission of one controller's run, decoded, with its quality figures."""

    controller: str
    """The run's controller."""
    transmission: Transmission
    """The frame on the line."""
    signal: str
    """What it was decoded from: "Q", "P0" (uplink) or "P" (downlink)."""
    result: DecodeResult
    """What the decoder read: payload, verdict, symbol errors."""
    layer_fidelity: dict[int, Fidelity]
    """Uplink: each sending layer's flow ``q[i]`` against its set-point ``r[i]`` over the frame."""
    signal_fidelity: Fidelity
    """The true received quantity against its ideal: Q against the sum of the set-points (uplink), P against
    :func:`ideal_post_valve_pressure` (downlink)."""
    valve_travel_per_bit: float
    """Sum of |delta opening| per bit over the frame: all nozzle commands (uplink) or the ground valve
    (downlink)."""
    nozzle_travel_per_bit: float
    """All nozzle commands' travel per bit over the frame (for a download: the distributor compensating)."""
    limits: dict[int, LimitAmplitude | None]
    """Uplink: the Fig. 5 limit amplitude of each sending layer at the operating point (None: its set-points
    cannot be reached there)."""
    ground_valve_min: float
    """Downlink: the smallest ground-valve opening with the set-points still reachable (NaN for an upload)."""
    Q_range: float
    """Spread of the true whole-well flow over the frame (5th to 95th percentile), m^3/h: how much the code
    moves the well (the paper: constant for codes in opposite directions)."""
    eta_mean: float
    """Mean pump efficiency over the frame, fraction."""
    eta_min: float
    """Lowest pump efficiency over the frame, fraction."""

    @property
    def ok(self) -> bool:
        return self.result.ok

    @property
    def command_time_s(self) -> float:
        """Time to deliver one 32-bit command at this bit period with this frame's measured delay, s (NaN if the
        frame was not decoded)."""
        code = self.transmission.code
        if not self.ok:
            return math.nan
        delay = max(0.0, self.result.t_last_bit_s - code.t_s - code.duration_s)
        return command_delivery_time_s(code.Ts_s, delay)

    def row(self) -> dict[str, Any]:
        """The figures as one table row (see :func:`link_table`). Over the sending layers' flows: ``nrmse`` the
        largest normalised RMS error, ``rise_time_s`` the median 10-90 % rise time of the transitions that reached
        90 % before the next one, ``transitions_reached_pct`` their share, ``overshoot_pct`` the largest
        overshoot; ``nrmse_signal`` is the received quantity's."""
        tr, r, code = self.transmission, self.result, self.transmission.code
        fl = list(self.layer_fidelity.values())
        return {
            "controller": self.controller,
            "frame": tr.name,
            "link": tr.link,
            "layers": "+".join(map(str, tr.layers)) or "ground valve",
            "t_s": code.t_s,
            "Ts_s": code.Ts_s,
            "code": code.protocol.code,
            "bits": code.n_bits,
            "signal": self.signal,
            "purpose": tr.purpose,
            "verdict": r.verdict.value,
            "frame_ok": r.ok,
            "decoded": describe_payload(r),
            "symbol_errors": r.symbol_errors,
            "ser": r.symbol_error_rate,
            "bits_per_min": bits_per_minute(r),
            "transmission_time_s": r.transmission_time_s,
            "command_time_s": self.command_time_s,
            "valve_travel_per_bit": self.valve_travel_per_bit,
            "nozzle_travel_per_bit": self.nozzle_travel_per_bit,
            "snr_symbol_db": r.snr_symbol_db,
            "nrmse": max((f.nrmse for f in fl), default=math.nan),
            "rise_time_s": _median_finite([x.rise_time_s for f in fl for x in f.transitions]),
            "transitions_reached_pct": _share_finite([x.rise_time_s for f in fl for x in f.transitions]),
            "overshoot_pct": max((f.max_overshoot_pct for f in fl), default=math.nan),
            "nrmse_signal": self.signal_fidelity.nrmse,
            "net_swing": tr.net_swing,
            "limit_dq": min((lim.dq for lim in self.limits.values() if lim is not None), default=math.nan),
            "limit_dQ": min((lim.dQ for lim in self.limits.values() if lim is not None), default=math.nan),
            "ground_valve_min": self.ground_valve_min,
            "Q_range": self.Q_range,
            "eta_mean": self.eta_mean,
            "eta_min": self.eta_min,
        }


def _median_finite(values) -> float:
    """Median of the finite values (a rise time is NaN when 90 % was not reached before the next change)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else math.nan


def _share_finite(values) -> float:
    """Share of the finite values, % (NaN if there are none)."""
    x = np.asarray(values, dtype=float)
    return float(100.0 * np.isfinite(x).mean()) if x.size else math.nan


def _signal(table: pd.DataFrame, column: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, y, valid)`` of a sensor column: its samples only (NaN rows are between them)."""
    if column not in table:
        raise WavecodeError(f"the run has no column {column!r}: it recorded no sensor of this link")
    y = table[column].to_numpy(float)
    keep = np.isfinite(y)
    held = table[_HELD[column.split(".")[0]]].to_numpy(float)[keep]
    return table["time"].to_numpy(float)[keep], y[keep], held == 0


def _uplink_polarity(signal: str, net: float) -> int:
    s = 1 if net > 0 else -1
    # P0 falls when Q rises (the pump curve), and P = P0 - Q^2 / C0^2 falls further (the ground valve's drop)
    return s if signal == "Q" else -s


def decode_run(
    scenario: Scenario, table: pd.DataFrame, controller: str = "", signals: Sequence[str] | None = None
) -> list[LinkResult]:
    """Decode every transmission of ``scenario`` from the run's ``table`` (its sensor columns only) and compute
    the quality figures.

    Parameters
    ----------
    scenario : Scenario
        The scenario the run was made of (its codes, decoder settings and plant).
    table : pandas.DataFrame
        The run's results table (:attr:`cosim.master.RunResult.table`).
    controller : str
        Name of the run's controller, for the rows.
    signals : sequence of str, optional
        Signals to decode uploads from (default: the scenario's ``uplink_signal`` only): "Q", "P0" (the
        wellhead recorder) and "P" (the downhole gauge, which a download is read from; an upload's row from it
        says whether the frame could be read downhole); one :class:`LinkResult` per transmission and signal.

    Raises
    ------
    WavecodeError
        The table lacks the sensor columns (a run of another scenario).
    """
    trs = transmissions(scenario)
    dec = scenario.decoder
    st = DecoderSettings(min_snr_db=dec.min_snr_db)
    up_signals = list(signals) if signals is not None else [dec.uplink_signal]
    bad = sorted(set(up_signals) - {"Q", "P0", "P"})
    if bad:
        raise WavecodeError(f"signals must be 'Q', 'P0' or 'P', got {bad}")
    decoded: dict[tuple[int, str], DecodeResult] = {}
    for signal in up_signals:
        ups = [i for i, tr in enumerate(trs) if tr.link == "uplink"]
        if not ups:
            break
        t, y, valid = _signal(table, _COLUMNS[signal])
        if dec.separation == "cancellation":
            for cluster in _overlapping(trs, ups):
                res = decode_many(
                    t,
                    y,
                    [trs[i].code.protocol for i in cluster],
                    method=dec.method,
                    polarity=[_uplink_polarity(signal, trs[i].net_swing) for i in cluster],
                    slots=[(trs[i].t_start, trs[i].t_end) for i in cluster],
                    valid=valid,
                    references=[trs[i].code.frame for i in cluster],
                    settings=st,
                )
                decoded.update({(i, signal): r for i, r in zip(cluster, res, strict=True)})
        else:
            for i in ups:
                tr = trs[i]
                decoded[(i, signal)] = decode(
                    t,
                    y,
                    tr.code.protocol,
                    method=dec.method,
                    polarity=_uplink_polarity(signal, tr.net_swing),
                    t_start=tr.t_start,
                    t_end=tr.t_end,
                    valid=valid,
                    reference=tr.code.frame,
                    settings=st,
                )
    downs = [i for i, tr in enumerate(trs) if tr.link == "downlink"]
    if downs:
        t, y, valid = _signal(table, _COLUMNS["P"])
        for i in downs:
            tr = trs[i]
            decoded[(i, "P")] = decode(
                t,
                y,
                tr.code.protocol,
                method=dec.method,
                polarity=None,
                t_start=tr.t_start,
                t_end=tr.t_end,
                valid=valid,
                reference=tr.code.frame,
                settings=st,
            )
    return [_quality(scenario, table, controller, trs[i], signal, res) for (i, signal), res in sorted(decoded.items())]


def _overlapping(trs: Sequence[Transmission], idx: list[int]) -> list[list[int]]:
    """Clusters of transmissions whose frames overlap in time (for the cancellation)."""
    clusters: list[list[int]] = []
    for i in sorted(idx, key=lambda j: trs[j].code.t_s):
        if clusters and trs[i].code.t_s < max(trs[j].code.end_s for j in clusters[-1]) - 1e-9:
            clusters[-1].append(i)
        else:
            clusters.append([i])
    return clusters


def _quality(
    scenario: Scenario, table: pd.DataFrame, controller: str, tr: Transmission, signal: str, res: DecodeResult
) -> LinkResult:
    code = tr.code
    t = table["time"].to_numpy(float)
    lo, hi = code.t_s, code.end_s
    n = scenario.n_layers
    u = table[[f"u[{i + 1}]" for i in range(n)]].to_numpy(float)
    nozzle_travel = valve_travel_per_bit(t, u, lo, hi, code.n_bits)
    r_op, beta0 = scenario.operating_point(code.t_s, tr.sites)
    inside = (t >= lo) & (t < hi)
    Q_in, eta_in = table["Q"].to_numpy(float)[inside], table["eta"].to_numpy(float)[inside]
    moves = (
        float(np.percentile(Q_in, 95) - np.percentile(Q_in, 5)) if Q_in.size else math.nan,
        float(eta_in.mean()) if eta_in.size else math.nan,
        float(eta_in.min()) if eta_in.size else math.nan,
    )
    if tr.link == "uplink":
        layer_fid = {
            layer: square_wave_fidelity(t, table[f"q[{layer}]"], table[f"r[{layer}]"], lo, hi) for layer in tr.layers
        }
        ideal_Q = table[[f"r[{i + 1}]" for i in range(n)]].to_numpy(float).sum(axis=1)
        sig_fid = square_wave_fidelity(t, table["Q"], ideal_Q, lo, hi)
        limits = {layer: layer_limit_amplitude(_plant(scenario), r_op, beta0, layer) for layer in tr.layers}
        return LinkResult(
            controller, tr, signal, res, layer_fid, sig_fid, nozzle_travel, nozzle_travel, limits, math.nan, *moves
        )
    sig_fid = square_wave_fidelity(t, table["P"], ideal_post_valve_pressure(scenario, table), lo, hi)
    gv_travel = valve_travel_per_bit(t, table["beta0"].to_numpy(float), lo, hi, code.n_bits)
    gv_min = ground_valve_limit(_plant(scenario), r_op, code.levels(beta0)[1])
    return LinkResult(controller, tr, signal, res, {}, sig_fid, gv_travel, nozzle_travel, {}, gv_min, *moves)


def link_table(results: Sequence[LinkResult]) -> pd.DataFrame:
    """One row per controller and transmission (and signal): the figures of :meth:`LinkResult.row`.

    Parameters
    ----------
    results : sequence of LinkResult
        :func:`decode_run` of one or more runs.
    """
    return pd.DataFrame([r.row() for r in results])


def _shifted(ch, delta: float):
    """A change ``delta`` s later (a wave code is rebuilt, a square wave keeps its length)."""
    if isinstance(ch, WaveCode):
        return dataclasses.replace(ch, t_s=ch.t_s + delta)
    if isinstance(ch, Square):
        return dataclasses.replace(ch, t_s=ch.t_s + delta, end_s=ch.end_s + delta)
    return dataclasses.replace(ch, t_s=ch.t_s + delta)


MESSAGE_CHUNK_BYTES = 3
"""Text bytes per frame of a message. A frame of a message is laid out as the 32-bit command (Barker-13, 24
payload bits, CRC-8: 45 bits), so that the throughput search of a frame's configuration, which sends random
24-bit payloads and the worst-case patterns in that layout, vouches for every frame of any message. The last
frame is padded with NUL bytes (a message holds none)."""

DIRECTIONS = ("up", "down")
"""Where ``--message`` rides: "up" (the distributor's codes, read at the wellhead) or "down" (the ground valve,
read downhole)."""


def message_chunks(message: str) -> tuple[bytes, ...]:
    """``message`` as UTF-8 in frames of :data:`MESSAGE_CHUNK_BYTES` bytes, the last one padded with NUL.

    Parameters
    ----------
    message : str
        Non-empty text without NUL characters.
    """
    if not isinstance(message, str) or not message:
        raise WavecodeError(f"message must be a non-empty text, got {message!r}")
    if "\0" in message:
        raise WavecodeError("message must not hold a NUL character (it pads the last frame)")
    try:
        data = message.encode("utf-8")
    except UnicodeEncodeError:
        raise WavecodeError("message must be text that can be sent as UTF-8") from None
    n = MESSAGE_CHUNK_BYTES
    data += bytes(-len(data) % n)
    return tuple(data[k : k + n] for k in range(0, len(data), n))


@dataclass(frozen=True)
class MessagePlan:
    """A scenario with a message in it (:func:`send_message`)."""

    scenario: Scenario
    """The scenario with the message's frames in place of the first frame of its link."""
    message: str
    """The text sent."""
    direction: str
    """"up" or "down"."""
    chunks: tuple[bytes, ...]
    """The payload of each frame, in order."""
    starts: tuple[float, ...]
    """Start of each frame, s (in the same order)."""

    @property
    def link(self) -> str:
        return "uplink" if self.direction == "up" else "downlink"


@dataclass(frozen=True)
class MessageReading:
    """A message as one controller's run delivered it (:func:`read_message`)."""

    controller: str
    """The run's controller."""
    text: str
    """The decoded text; a frame not decoded gives three U+FFFD characters in its place."""
    frames_ok: int
    """Frames decoded with a valid CRC."""
    frames: int
    """Frames of the message."""
    symbol_errors: int
    """Over every frame of the message (undecided bits counted as errors)."""
    verdicts: tuple[str, ...]
    """Each frame's verdict, in order."""
    delivery_s: float
    """First pulse of the first frame to the last decided bit of the last one, s (NaN if a frame failed)."""

    @property
    def ok(self) -> bool:
        return self.frames_ok == self.frames


def _first_frame(scenario: Scenario, link: str) -> Transmission:
    trs = [tr for tr in transmissions(scenario) if tr.link == link and not tr.demonstration]
    if not trs:
        what = (
            "upload frame meant to be decoded (a layer's code not sent against another)"
            if link == "uplink"
            else ("download (a ground-valve code)")
        )
        raise WavecodeError(f"{scenario.source}: the scenario has no {what} to carry the message")
    return trs[0]


def send_message(scenario: Scenario, message: str, direction: str = "up") -> MessagePlan:
    """The scenario with ``message`` (text, sent as UTF-8) in the frames of its first upload meant to be
    decoded (``direction="up"``; the first frame that no layer sends against another) or of its first download
    (``"down"``), in frames of :data:`MESSAGE_CHUNK_BYTES` bytes sent one after another, each by every code of
    that frame with its bit period, line code, preamble, levels and direction, a slot guard
    (:func:`slot_guard_s`) apart. When the frames take longer than the old one, everything after the old frame's
    end (set-point changes, codes, ground-valve changes, disturbances, outages) moves later by the difference
    and the run is extended by it.

    Parameters
    ----------
    scenario : Scenario
        A scenario with at least one frame on the chosen link.
    message : str
        The text (UTF-8, no NUL characters).
    direction : str
        "up" (a layer's flow, read at the wellhead) or "down" (the ground valve, read downhole).

    Raises
    ------
    WavecodeError
        The direction is not "up" or "down", the scenario has no frame to carry the message, the message is not
        text, or a square wave runs across the old frame's end (it cannot be moved in part).
    """
    if direction not in DIRECTIONS:
        raise WavecodeError(f"direction must be one of {list(DIRECTIONS)}, got {direction!r}")
    chunks = message_chunks(message)
    link = "uplink" if direction == "up" else "downlink"
    first = _first_frame(scenario, link)
    old_end = first.code.end_s
    code0 = first.code
    starts: list[float] = []
    new: dict[tuple[str, int | None, int], list[WaveCode]] = {}
    t = code0.t_s
    for chunk in chunks:
        starts.append(t)
        for site in first.sites:
            c = site.code
            fmt = FrameFormat(preamble=c.protocol.format.preamble, crc="crc8", payload_bytes=MESSAGE_CHUNK_BYTES)
            frame = Frame(chunk, fmt)  # the command's layout (COMMAND_FORMAT with a Barker-13 preamble)
            protocol = Protocol(c.Ts_s, c.protocol.code, frame.format)
            wc = WaveCode(t, protocol, frame, c.low, c.high, c.amplitude, c.invert)
            new.setdefault((site.link, site.layer, site.index), []).append(wc)
        t = wc.end_s + slot_guard_s(wc)
    last_end = max(c.end_s for cs in new.values() for c in cs)
    delta = max(0.0, last_end - old_end)

    def moved(changes, link: str, layer: int | None):
        out: list[Any] = []
        for j, ch in enumerate(changes):
            key = (link, layer, j)
            if key in new:
                out.extend(new[key])
            elif delta and ch.t_s >= old_end - 1e-9:
                out.append(_shifted(ch, delta))
            elif delta and isinstance(ch, Square) and ch.end_s > old_end + 1e-9:
                who = f"layer {layer}" if layer is not None else "the ground valve"
                raise WavecodeError(
                    f"the square wave of {who} from {ch.t_s:g} to {ch.end_s:g} s runs across the end of the first "
                    f"frame ({old_end:g} s), which the longer message moves: it cannot be moved in part"
                )
            else:
                out.append(ch)
        return tuple(out)

    setpoints = tuple(
        SetpointSchedule(s.initial, moved(s.changes, "uplink", i + 1)) for i, s in enumerate(scenario.setpoints)
    )
    gv = moved(scenario.ground_valve_changes, "downlink", None)
    dist = tuple(_shifted(d, delta) if delta and d.t_s >= old_end - 1e-9 else d for d in scenario.disturbances)
    an = scenario.anomalies
    outages = tuple(_shifted(o, delta) if delta and o.t_s >= old_end - 1e-9 else o for o in an.outages)
    te = scenario.te_s
    duration = math.ceil((scenario.duration_s + delta) / te - 1e-9) * te
    duration = max(duration, math.ceil((last_end + slot_guard_s(code0)) / te - 1e-9) * te)
    sc = scenario.replace(
        setpoints=setpoints,
        ground_valve_changes=gv,
        disturbances=dist,
        anomalies=dataclasses.replace(an, outages=outages),
        duration_s=float(duration),
    )
    return MessagePlan(sc, message, direction, chunks, tuple(starts))


def with_message(scenario: Scenario, message: str, direction: str = "up") -> Scenario:
    """:func:`send_message`'s scenario.

    Parameters
    ----------
    scenario, message, direction
        As for :func:`send_message`.
    """
    return send_message(scenario, message, direction).scenario


def read_message(plan: MessagePlan, links: Sequence[LinkResult], controller: str = "") -> MessageReading:
    """The message of ``plan`` as one run's decoded frames delivered it.

    Parameters
    ----------
    plan : MessagePlan
        :func:`send_message`.
    links : sequence of LinkResult
        :func:`decode_run` of ``plan.scenario``, on the signal the link is read from.
    controller : str
        Only the frames of this controller's run (default: every frame given).
    """
    by_start = {
        round(lr.transmission.code.t_s, 6): lr
        for lr in links
        if lr.transmission.link == plan.link and (not controller or lr.controller == controller)
    }
    data = b""
    verdicts, ok, errors = [], 0, 0
    first_t, last_t = math.nan, math.nan
    for k, t0 in enumerate(plan.starts):
        lr = by_start.get(round(t0, 6))
        if lr is None:
            raise WavecodeError(f"no decoded frame at {t0:g} s (frame {k + 1} of the message) among the links")
        r = lr.result
        verdicts.append(r.verdict.value)
        errors += int(r.symbol_errors or 0)  # (counted: decode_run gives the references)
        if r.ok and r.payload is not None:
            ok += 1
            data += r.payload
        else:
            data += b"\xff" * MESSAGE_CHUNK_BYTES
        if k == 0:
            first_t = t0
        last_t = r.t_last_bit_s
    text = data.rstrip(b"\0").decode("utf-8", errors="replace")
    delivery = last_t - first_t if ok == len(plan.starts) else math.nan
    return MessageReading(controller, text, ok, len(plan.starts), errors, tuple(verdicts), float(delivery))
