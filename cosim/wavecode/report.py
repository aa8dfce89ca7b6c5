"""Text tables of the wave-code link: the decoded frames of a run (with what each frame is for), a message as
each controller received it, and the throughput search (per configuration: the shortest reliable bit period,
the frame error rate and its 95 % Clopper-Pearson bounds at every rung, the time of a group of layer data)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pandas as pd

from .link import MessageReading

__all__ = ["format_frames", "format_ladder", "format_message", "format_search"]


def _fmt(v, spec: str, none: str = "-") -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return none
    return none if not math.isfinite(x) else format(x, spec)


def format_frames(df: pd.DataFrame) -> str:
    """The decoded frames, one row per controller and frame (:func:`cosim.wavecode.link.link_table` rows).

    A frame meant to be decoded shows its verdict ("yes" or "no: <verdict>"); a demonstration (codes sent against
    each other, see :attr:`cosim.wavecode.link.Transmission.demonstration`) shows "demo" and the whole-well flow
    spread it demonstrates (5th to 95th percentile of the true Q over the frame), not a decoding failure.

    Parameters
    ----------
    df : pandas.DataFrame
        :func:`cosim.wavecode.link.link_table`.
    """
    head = (
        f"{'controller':<10} {'frame':<26} {'decoded':<26} {'SER':>7} {'frame ok':<17} {'bits/min':>8} "
        f"{'tx time s':>9} {'travel/bit':>10} {'NRMSE':>6} {'Q spread':>8}"
    )
    lines = [head, "-" * len(head)]
    for _, r in df.iterrows():
        if r.get("purpose") == "demonstration":
            ok = "demo: decoded" if r["frame_ok"] else "demo (not read)"
        else:
            ok = "yes" if r["frame_ok"] else f"no: {r['verdict']}"
        nrmse = r["nrmse"] if r["link"] == "uplink" else r["nrmse_signal"]
        lines.append(
            f"{r['controller']:<10} {r['frame'] + ' (' + r['signal'] + ')':<26} {str(r['decoded'])[:26]:<26} "
            f"{_fmt(r['ser'], '.4f'):>7} {ok:<17} {_fmt(r['bits_per_min'], '.2f'):>8} "
            f"{_fmt(r['transmission_time_s'], '.1f'):>9} {_fmt(r['valve_travel_per_bit'], '.4f'):>10} "
            f"{_fmt(nrmse, '.3f'):>6} {_fmt(r['Q_range'], '.3f'):>8}"
        )
    return "\n".join(lines)


def format_message(readings: Sequence[MessageReading], direction: str) -> str:
    """A message as each controller's run delivered it: the text, frames decoded, bit errors, the verdicts.

    Parameters
    ----------
    readings : sequence of MessageReading
        :func:`cosim.wavecode.link.read_message` of each controller's run.
    direction : str
        "up" or "down".
    """
    where = "upload, read at the wellhead" if direction == "up" else "download, read downhole"
    lines = [f"message ({where}):"]
    for m in readings:
        verdict = "delivered" if m.ok else f"NOT delivered ({m.frames - m.frames_ok} of {m.frames} frames lost)"
        took = f", {m.delivery_s / 60:.1f} min" if math.isfinite(m.delivery_s) else ""
        lines.append(
            f"  {m.controller:<8} {m.text!r}: {verdict}; {m.frames_ok}/{m.frames} frames, {m.symbol_errors} bit "
            f"error(s){took}; frames: {', '.join(m.verdicts)}"
        )
    return "\n".join(lines)


def format_ladder(ladder: pd.DataFrame) -> str:
    """Every rung of the bit-period ladders: frames decoded (worst-case ones apart), the frame error rate and its
    95 % Clopper-Pearson interval, the bit error rate.

    Parameters
    ----------
    ladder : pandas.DataFrame
        :func:`cosim.wavecode.throughput.ladder_table`.
    """
    head = f"{'configuration':<22} {'controller':<10} {'Ts s':>5} {'decoded':>8} {'worst':>6} {'FER':>6} " + (
        f"{'FER 95 % CI':>16} {'BER':>8}"
    )
    lines = [head, "-" * len(head)]
    for _, r in ladder.iterrows():
        lines.append(
            f"{str(r['config'])[:22]:<22} {r['controller']:<10} {r['Ts_s']:>5g} "
            f"{int(r['frames_ok']):>3}/{int(r['frames']):<4} {int(r['worst_case_ok']):>2}/{int(r['worst_case']):<3} "
            f"{r['fer']:>6.3f} {'[' + format(r['fer_low95'], '.3f') + ', ' + format(r['fer_high95'], '.3f') + ']':>16} "
            f"{r['ber']:>8.4f}"
        )
    return "\n".join(lines)


def format_search(summary: pd.DataFrame, frames: int, worst_case: int, amplitude_Ts: float | None) -> str:
    """Per configuration and controller: the shortest reliable bit period, the rates there, the frame error
    rate's 95 % upper bound there, the time of a group of layer data, and for a scenario's frame its bit period
    and whether the search vouches for it.

    Parameters
    ----------
    summary : pandas.DataFrame
        :func:`cosim.wavecode.throughput.summary_table`.
    frames : int
        Random frames per rung.
    worst_case : int
        Worst-case patterns per rung.
    amplitude_Ts : float or None
        The bit period of the swing search, s (None: no swing search).
    """
    amp = amplitude_Ts is not None and "swing_min_m3h" in summary
    head = (
        f"{'configuration':<22} {'controller':<10} {'Ts min s':>8} {'bits/min':>8} {'FER<= (95%)':>11} "
        f"{'group h':>7} {'frame Ts':>8} {'vouched':>7}" + (f" {'swing min':>9}" if amp else "")
    )
    lines = [head, "-" * len(head)]
    for _, r in summary.iterrows():
        frame = math.isfinite(r["frame_Ts_s"])
        line = (
            f"{str(r['config'])[:22]:<22} {r['controller']:<10} {_fmt(r['Ts_min_s'], 'g', 'none'):>8} "
            f"{_fmt(r['bits_per_min'], '.2f'):>8} {_fmt(r['fer_high95_at_Ts_min'], '.3f'):>11} "
            f"{_fmt(r.get('group_time_h'), '.2f'):>7} {_fmt(r['frame_Ts_s'], 'g'):>8} "
            f"{('yes' if r['vouched'] else 'NO') if frame else '-':>7}"
        )
        if amp:
            line += f" {_fmt(r['swing_min_m3h'], 'g', 'none' if not frame else '-'):>9}"
        lines.append(line)
    n = frames + worst_case
    note = (
        f"Ts min: the shortest bit period at which all {n} frames ({frames} random payloads"
        + (f", {worst_case} worst-case patterns" if worst_case else "")
        + ") decoded, and at every longer one; FER<=: the frame error rate's 95 % Clopper-Pearson upper bound "
        "there; group h: one group of layer data (3 layers x flow and pressure, 16-bit values: 12 bytes in 4 "
        "frames) at Ts min, hours (the field: about 2.5 h); vouched: the scenario's frame runs at Ts min or longer"
    )
    if amp:
        note += f"; swing min: the smallest swing at which all {n} frames decoded at Ts = {amplitude_Ts:g} s, m3/h"
    return "\n".join(lines) + "\n" + note
