"""The relations of the wave-code link with the rest of the scenario (see the package docstring): the ground
valve's schedule, codes that end before the next change, the sensors, codes at once, the wave-code limit amplitude
(Fig. 5) and the throughput search. Each check raises :class:`Invalid` naming the field."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from fmu_plant.params import WellParams

from ..wavecode.config import DecoderConfig, DownholeSensor, ThroughputSpec, WellheadSensors
from ..wavecode.exceptions import WavecodeError
from ..wavecode.limits import ground_valve_limit, layer_limit_amplitude, steady_openings
from ..wavecode.schedule import WaveCode, check_swing
from ._schedules import Change, Ramp, SetpointSchedule, Square, Step, WaveCodeSite, operating_point
from ._values import Invalid

__all__ = [
    "check_codes_end_before_next_change",
    "check_decoder",
    "check_ground_valve",
    "check_limits",
    "check_overlaps",
    "check_sensors",
    "check_throughput",
]

_SENSORS = (("wellhead", WellheadSensors, "uplink"), ("downhole", DownholeSensor, "downlink"))
"""Each sensor: its field, its class and the codes it records."""


def check_ground_valve(opening: float, changes: Any) -> SetpointSchedule:
    """The ground valve's schedule from ``opening`` with ``changes``: in time order, every level in [0, 1]."""
    if not isinstance(changes, tuple | list):
        raise Invalid("ground_valve.changes", f"must be a sequence of changes, got {changes!r}")
    try:
        sched = SetpointSchedule(opening, tuple(changes))
    except Invalid as exc:
        raise Invalid(f"ground_valve.{exc.field}" if exc.field else "ground_valve", exc.detail) from None
    for j, ch in enumerate(sched.changes):
        for name, v in _levels(ch, sched.value(ch.t_s, j)):
            if not 0.0 <= v <= 1.0:
                raise Invalid(f"ground_valve.changes[{j + 1}].{name}", f"must be a valve opening in [0, 1], got {v:g}")
    return sched


def _levels(ch: Change, before: float) -> list[tuple[str, float]]:
    """The values a change sets, by field name (for a range check of the ground valve)."""
    if isinstance(ch, Step | Ramp):
        return [("value", ch.value)]
    if isinstance(ch, Square):
        return [("low", ch.low), ("high", ch.high)]
    lo, hi = ch.levels(before)
    return [("low", lo), ("high", hi)]


def check_codes_end_before_next_change(setpoints: Sequence[SetpointSchedule], ground_valve: SetpointSchedule) -> None:
    """No change of a schedule (a layer's set-points, the ground valve's) starts before a wave code in it ends."""
    schedules = [(f"setpoints[{i + 1}]", s.changes) for i, s in enumerate(setpoints)]
    for where, changes in [*schedules, ("ground_valve", ground_valve.changes)]:
        for j, ch in enumerate(changes[:-1]):
            if isinstance(ch, WaveCode) and changes[j + 1].t_s < ch.end_s - 1e-9:
                raise Invalid(
                    f"{where}.changes[{j + 2}].t_s",
                    f"must not be before the end of the wave code changes[{j + 1}] ({ch.t_s:g} to "
                    f"{ch.end_s:g} s), got {changes[j + 1].t_s:g}",
                )


def check_sensors(wellhead: Any, downhole: Any, sites: Sequence[WaveCodeSite], te: float) -> dict[str, Any]:
    """The wellhead recorder and the downhole gauge (ideal ones when codes need them and the scenario has none),
    sampled every whole number (>= 1) of the sampling period ``te`` (s): ``{"wellhead": ..., "downhole": ...}``."""
    given = {"wellhead": wellhead, "downhole": downhole}
    out: dict[str, Any] = {}
    for name, cls, link in _SENSORS:
        sensor = given[name]
        if sensor is None and any(c.link == link for c in sites):
            sensor = cls()
        if sensor is not None:
            if not isinstance(sensor, cls):
                raise Invalid(name, f"must be a {cls.__name__}, got {sensor!r}")
            ts = te if sensor.te_s is None else sensor.te_s
            if ts < te - 1e-12 or abs(ts / te - round(ts / te)) > 1e-9:
                raise Invalid(
                    f"{name}.te_s", f"must be a whole number (>= 1) of the sampling period te_s = {te:g} s, got {ts:g}"
                )
        out[name] = sensor
    return out


def check_decoder(decoder: Any) -> None:
    """How the codes are decoded (its own values are checked by :class:`DecoderConfig`)."""
    if not isinstance(decoder, DecoderConfig):
        raise Invalid("decoder", f"must be a DecoderConfig, got {decoder!r}")


def check_overlaps(sites: Sequence[WaveCodeSite], separation: str) -> None:
    """Codes at once: never an upload and a download (half duplex); with ``separation`` "slots" one frame sent
    from the same instant, with "cancellation" different protocols."""
    for a_i, a in enumerate(sites):
        for b in sites[a_i + 1 :]:
            if not (a.code.t_s < b.code.end_s - 1e-9 and b.code.t_s < a.code.end_s - 1e-9):
                continue
            span = f"{b.where} (to {b.code.end_s:g} s)"
            if a.link != b.link:
                raise Invalid(
                    None,
                    f"{a.where} (to {a.code.end_s:g} s) overlaps {span}: an upload and a download "
                    "cannot share the line at once (the link is half duplex)",
                )
            mirror = math.isclose(a.code.t_s, b.code.t_s, abs_tol=1e-9) and (
                a.code.protocol == b.code.protocol and a.code.frame == b.code.frame
            )
            if separation == "slots" and not mirror:
                raise Invalid(
                    None,
                    f"{a.where} (to {a.code.end_s:g} s) overlaps {span}: with decoder.separation = "
                    '"slots" codes at once must send the same frame from the same instant (in the same '
                    'direction, or opposite with invert); or set separation = "cancellation" and give them '
                    "different bit periods, line codes or preambles",
                )
            if separation == "cancellation" and a.code.protocol == b.code.protocol:
                raise Invalid(
                    None,
                    f"{a.where} overlaps {span} with the same protocol (bit period, line code, frame "
                    'format): decoder.separation = "cancellation" cannot tell them apart',
                )


def _check_reachable(plant: WellParams, where: str, r: np.ndarray, beta0: float, levels: dict[int, float]) -> None:
    """The ``plant`` reaches the set-points ``r`` (m^3/h) with the layers of ``levels`` (1-based layer: flow)
    at those flows, with the ground valve at ``beta0``."""
    q = r.copy()
    for layer, v in levels.items():
        q[layer - 1] = v
    if np.any(q <= 0) or beta0 <= 0:
        raise Invalid(
            None,
            f"{where}: a wave code needs every layer flow > 0 and an open ground valve at its operating "
            f"point, got flows {q.tolist()} m3/h and ground valve {beta0:g}",
        )
    st = steady_openings(plant, q, beta0)
    if not st.reachable:
        j, b = st.worst()
        if math.isinf(b):
            need = f"a post-valve pressure above layer {j}'s pressure, more than the pump gives"
        else:
            need = f"opening {b:.3g} of layer {j} ({'more than fully open' if b > 1 else 'below its minimum'})"
        raise Invalid(
            None,
            f"{where}: the flows {np.round(q, 6).tolist()} m3/h need {need} with the ground valve at "
            f"{beta0:g}: not reachable (beyond the wave-code limit amplitude)",
        )


def _frame_groups(sites: Sequence[WaveCodeSite]) -> list[list[WaveCodeSite]]:
    """The codes as groups sending one frame at once (same link, instant, protocol and frame; several layers in
    the same or opposite direction), in the order of their first code."""
    groups: list[list[WaveCodeSite]] = []
    done: set[int] = set()
    for i, site in enumerate(sites):
        if i in done:
            continue
        group = [
            j
            for j, o in enumerate(sites)
            if o.link == site.link
            and o.code.t_s == site.code.t_s
            and (o.code.protocol, o.code.frame) == (site.code.protocol, site.code.frame)
        ]
        done.update(group)
        groups.append([sites[j] for j in group])
    return groups


def check_limits(
    plant: WellParams,
    setpoints: Sequence[SetpointSchedule],
    ground_valve: SetpointSchedule,
    sites: Sequence[WaveCodeSite],
) -> None:
    """No code asks for more than the wave-code limit amplitude at its operating point (Fig. 5)."""
    for members in _frame_groups(sites):
        site = members[0]
        r, beta0 = operating_point(setpoints, ground_valve, site.code.t_s, members)
        if site.link == "downlink":
            _check_download(plant, site, r, beta0)
        else:
            _check_upload(plant, members, r, beta0)


def _check_download(plant: WellParams, site: WaveCodeSite, r: np.ndarray, beta0: float) -> None:
    """A ground-valve code does not close the valve below the opening at which the set-points ``r`` (m^3/h)
    are still reachable."""
    _, hi = site.code.levels(beta0)
    _check_reachable(plant, f"{site.where} (its high level)", r, hi, {})
    limit = hi - ground_valve_limit(plant, r, hi)
    try:
        check_swing(site.code, beta0, limit, site.where + " (ground valve opening)")
    except WavecodeError as exc:
        raise Invalid(None, str(exc)) from None


def _check_upload(plant: WellParams, members: list[WaveCodeSite], r: np.ndarray, beta0: float) -> None:
    """The layer codes of one frame at once: each within its layer's limit amplitude at the set-points ``r``
    (m^3/h), both chips of them together reachable, and not cancelling in the whole-well flow."""
    layers = [(m, m.layer) for m in members if m.layer is not None]  # every upload has its layer
    for m, layer in layers:
        _check_reachable(plant, m.where, r, beta0, {})
        lim = layer_limit_amplitude(plant, r, beta0, layer)
        if lim is None:  # reachable: checked just above
            raise Invalid(None, f"{m.where}: the set-points {r.tolist()} m3/h are not reachable")
        try:
            check_swing(m.code, float(r[layer - 1]), lim.dq, f"{m.where} (layer flow, m3/h)")
        except WavecodeError as exc:
            raise Invalid(None, str(exc)) from None
    group_where = members[0].where
    if len(members) > 1:
        group_where = f"layers {'+'.join(str(m.layer) for m in members)}, wave code at {members[0].code.t_s:g} s"
    for chip in (0, 1):
        levels = {}
        for m, layer in layers:
            lo, hi = m.code.levels(float(r[layer - 1]))
            levels[layer] = hi if bool(chip) != m.code.invert else lo
        _check_reachable(plant, f"{group_where} ({'high' if chip else 'low'} chip)", r, beta0, levels)
    swings = [m.code.swing(float(r[layer - 1])) * (-1 if m.code.invert else 1) for m, layer in layers]
    if abs(sum(swings)) < 1e-9:
        raise Invalid(
            None,
            f"{group_where}: the codes of layers {[m.layer for m in members]} cancel in the "
            "whole-well flow (equal swings in opposite directions): the wellhead cannot see them",
        )


def check_throughput(
    throughput: Any, plant: WellParams, setpoints: Sequence[SetpointSchedule], ground_valve: float
) -> None:
    """The throughput search: a layer of the well, and its levels reachable from the initial set-points with
    the initial ground valve opening ``ground_valve``."""
    if throughput is None:
        return
    if not isinstance(throughput, ThroughputSpec):
        raise Invalid("throughput", f"must be a ThroughputSpec, got {throughput!r}")
    n = len(setpoints)
    if throughput.layer > n:
        raise Invalid("throughput.layer", f"must be a layer of the well (1..{n}), got {throughput.layer}")
    r = np.array([s.initial for s in setpoints])
    highs = [throughput.high] + ([throughput.low + throughput.swings[0]] if throughput.swings else [])
    for what, level in [("low", throughput.low), *(("high", h) for h in highs)]:
        _check_reachable(plant, f"throughput.{what}", r, ground_valve, {throughput.layer: level})
