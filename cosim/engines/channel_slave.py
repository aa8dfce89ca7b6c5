"""FMI 2.0 co-simulation slave of a scenario's sampling channel: inputs ``q_in[i]`` (the true layer flows, m^3/h),
outputs ``y[i]`` (the measurement the controller receives, m^3/h) and what was injected.

Inside the built FMU (``WaterfloodChannel.fmu``, :func:`cosim.engines.channel_fmu.build_channel_fmu`) this
module lives in the FMU's private package next to copies of the shared FMI boundary (:mod:`fmu_plant.fmi`) and
of :mod:`fmu_plant.sampling`, the draws and the measurement our master runs too
(:class:`cosim.anomalies.AnomalyInjector`); it imports nothing else but the standard library, numpy and
pythonfmu. The settings come from ``channel.json`` in the FMU's own resources folder: the scenario's anomalies,
its seed, te, the start time t0 and the number of samples; the FMU draws the anomalies from the seed as our
master does, so it hands the controller the same measurements bit for bit.

Semantics
---------
* The samples are taken at the instants t_k = t0 + k te (computed, never accumulated), k = 0 .. n - 1. Sample k
  is taken by the fmi2DoStep(t, h) whose interval ``[t, t + h)`` contains t_k (within 1e-9 te), from the inputs
  ``q_in`` present at that step's start; a step that contains several instants takes each of them in order, all
  from those inputs; a step that contains none holds every output. After the last sample the outputs hold.
* The measurement of sample k (:class:`fmu_plant.sampling.ChannelState`): the flows plus the sample's noise,
  quantised, through the delay line of ``delay_samples`` samples, and replaced by the last measurement handed
  out if the sample is lost (a random drop, a fixed outage or a random burst). The outputs after the step are
  that measurement and the sample's anomalies: ``noise[i]``, ``dropped``, ``outage``, ``held`` (1 if the
  measurement is the last one held), ``delay_samples`` (the delay line's length then), ``sample`` (k).
* In initialisation ``y[i]`` is ``q_in[i]`` (our master starts the controller from the true flows); from
  fmi2ExitInitializationMode until the first sample it holds the flows present then. So the ModelStructure's
  InitialUnknowns have ``y[i]`` depend on ``q_in[i]``, while the Outputs depend on no input (a measurement
  reaches ``y`` only through a doStep).
* Jitter (``jitter_s`` > 0: our master's sampling instants t'_k = t_k + d_k, d_k drawn from the seed as our
  master draws them) has the channel carry the commands as well: inputs ``u_in[i]`` (the controller's ``u[i]``),
  outputs ``u[i]`` (to the plant's ``beta[i]``), starting at ``u_start`` (the scenario's initial openings). Each
  instant is taken at the communication point nearest to it: sample k by the doStep(t, h) whose interval
  contains t'_k + h/2 (so ``q_in`` at the point nearest t'_k), and for k >= 1 the command present at the start
  of the doStep whose interval contains t'_k - h/2 is handed to ``u`` at its end (the point nearest t'_k). That
  is our master's coupling at ``io_delay_samples = 1`` (the command of sample k - 1 applied from t'_k) with every
  instant rounded to the communication grid. The output ``jitter_s`` is d_k of the last sample (0 without
  jitter). docs/FMI.md ("The sampling channel") gives the communication step this needs.
* The boundary is the project's (:class:`fmu_plant.fmi.GuardedSlave`): every entry point total, a refused value
  or call logged and answered with fmi2Discard at the next doStep, never fmi2Fatal; an input must be a finite
  flow; setting an output is refused. A non-positive or non-finite step, or a communication point that does not
  continue the previous step, is discarded. The FMU state (the time, the next sample, the delay line, the last
  measurement, every output and input) can be saved, serialised and restored: save, run, restore, run again
  gives the same outputs bit for bit.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fmu_plant.fmi import (
    INITIALIZATION,
    INSTANTIATED,
    TIME_TOL,
    GuardedSlave,
    StateCodec,
    StateFormatError,
    finite_number,
    guard_exit,
    read_last_good,
)
from fmu_plant.sampling import AnomalySettings, ChannelState, draw_anomalies

__all__ = ["DATA_FILE", "DATA_FORMAT", "FLAG_OUTPUTS", "STATE_MAGIC", "WaterfloodChannel", "check_table", "read_table"]

DATA_FILE = "channel.json"
DATA_FORMAT = "waterflood channel 1"
STATE_MAGIC = b"WFCHANL\x00"
#: the outputs that report a sample's anomalies (besides ``noise[i]``), as the master's ``anom.*`` columns
FLAG_OUTPUTS = ("jitter_s", "dropped", "outage", "held", "delay_samples")
_SETTINGS = (
    "jitter_s",
    "drop_probability",
    "burst_probability",
    "burst_length",
    "outages",
    "delay_samples",
    "noise_std",
    "quantization",
)


def _number(where: str, x: Any, lo: float, hi: float = math.inf) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not (math.isfinite(x) and lo <= x <= hi):
        raise ValueError(f"{DATA_FILE}: {where} must be a finite number in [{lo:g}, {hi:g}], got {x!r}")
    return float(x)


def _integer(where: str, x: Any, lo: int) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or x < lo:
        raise ValueError(f"{DATA_FILE}: {where} must be an integer >= {lo}, got {x!r}")
    return int(x)


def check_table(table: Any) -> dict[str, Any]:
    """The channel's settings (the content of :data:`DATA_FILE`), checked; ValueError naming the field otherwise.

    Parameters
    ----------
    table : object
        The parsed content of :data:`DATA_FILE`.
    """
    if not isinstance(table, dict) or table.get("format") != DATA_FORMAT:
        raise ValueError(f"{DATA_FILE}: not a channel table of format {DATA_FORMAT!r}")
    missing = sorted({"n_layers", "te_s", "t0_s", "n_samples", "seed", "anomalies"} - set(table))
    if missing:
        raise ValueError(f"{DATA_FILE}: missing {missing}")
    n = _integer("n_layers", table["n_layers"], 1)
    te = _number("te_s", table["te_s"], 0.0)
    if te <= 0:
        raise ValueError(f"{DATA_FILE}: te_s must be > 0, got {te!r}")
    t0 = _number("t0_s", table["t0_s"], -math.inf)
    n_samples = _integer("n_samples", table["n_samples"], 1)
    seed = _integer("seed", table["seed"], 0)
    a = table["anomalies"]
    if not isinstance(a, dict) or set(a) != set(_SETTINGS):
        got = sorted(a) if isinstance(a, dict) else a
        raise ValueError(f"{DATA_FILE}: anomalies must have exactly the keys {sorted(_SETTINGS)}, got {got!r}")
    jitter = _number("anomalies.jitter_s", a["jitter_s"], 0.0, te / 2)
    if jitter >= te / 2:
        raise ValueError(f"{DATA_FILE}: anomalies.jitter_s must be below te/2 = {te / 2:g} s, got {jitter!r}")
    u_start = table.get("u_start")
    if jitter and (not isinstance(u_start, list) or len(u_start) != n):
        raise ValueError(f"{DATA_FILE}: u_start must be {n} openings (the channel carries the commands), got {u_start}")
    u0 = [_number(f"u_start[{i + 1}]", x, 0.0, 1.0) for i, x in enumerate(u_start or [])] if jitter else []
    noise = a["noise_std"]
    if not isinstance(noise, list) or len(noise) not in (0, n):
        raise ValueError(f"{DATA_FILE}: anomalies.noise_std must be [] or {n} values (one per layer), got {noise!r}")
    outages = a["outages"]
    if not isinstance(outages, list) or not all(isinstance(o, list) and len(o) == 2 for o in outages):
        raise ValueError(f"{DATA_FILE}: anomalies.outages must be a list of [t_s, duration_s], got {outages!r}")
    settings = AnomalySettings(
        jitter_s=jitter,
        drop_probability=_number("anomalies.drop_probability", a["drop_probability"], 0.0, 1.0),
        burst_probability=_number("anomalies.burst_probability", a["burst_probability"], 0.0, 1.0),
        burst_length=_integer("anomalies.burst_length", a["burst_length"], 1),
        outages=tuple(
            (
                _number(f"anomalies.outages[{j + 1}].t_s", o[0], -math.inf),
                _number(f"anomalies.outages[{j + 1}].duration_s", o[1], 0.0),
            )
            for j, o in enumerate(outages)
        ),
        delay_samples=_integer("anomalies.delay_samples", a["delay_samples"], 0),
        noise_std=tuple(_number(f"anomalies.noise_std[{i + 1}]", x, 0.0) for i, x in enumerate(noise)),
        quantization=_number("anomalies.quantization", a["quantization"], 0.0),
    )
    return {"n": n, "te": te, "t0": t0, "n_samples": n_samples, "seed": seed, "settings": settings, "u_start": u0}


_CACHE: dict[str | None, dict[str, Any]] = {}


def read_table(resources: str | None) -> dict[str, Any]:
    """The FMU's channel settings; the last good copy if they cannot be read again (fmi2Reset builds a new
    instance, and a failure there would be fmi2Fatal).

    Parameters
    ----------
    resources : str or None
        The FMU's resources folder.
    """

    def read() -> dict[str, Any]:
        with open(os.path.join(resources or "", DATA_FILE), encoding="utf-8") as f:
            return check_table(json.load(f))

    return read_last_good(resources, read, _CACHE, (OSError, ValueError, TypeError))


@dataclass(frozen=True)
class _Spec:
    """One variable: ``q_in[i]``, ``u_in[i]`` (inputs), ``y[i]``, ``noise[i]``, ``u[i]`` (index i - 1), or a flag
    output (index -1)."""

    name: str
    kind: str
    group: str
    index: int
    description: str


class WaterfloodChannel(GuardedSlave):
    """The sampling channel of a waterflood-cosim scenario: the true flows in, the measurement out (m^3/h)."""

    author = "waterflood-cosim"
    description = "Sampling channel (noise, quantisation, delay, lost samples) of a waterflood-cosim scenario"
    license = "MIT"
    version = "1"
    STATE_CODEC = StateCodec(STATE_MAGIC, 1)
    OUTPUT_VARIABILITY = "discrete"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        tab = self._table = read_table(self.resources)
        n = tab["n"]
        self._draws = draw_anomalies(tab["settings"], n, tab["te"], tab["n_samples"], tab["seed"], tab["t0"])
        self._chain = ChannelState(self._draws, tab["settings"].delay_samples, tab["settings"].quantization)
        self._time = tab["t0"]
        self._k_next = 0
        self._k_release = 1  # the next command instant (k >= 1; with jitter only)
        self._commands = bool(tab["u_start"])
        self._out = self._zero_outputs()
        specs = [_Spec(f"q_in[{i + 1}]", "input", "q_in", i, f"true flow of layer {i + 1}") for i in range(n)]
        if self._commands:
            specs += [_Spec(f"u_in[{i + 1}]", "input", "u_in", i, f"command of loop {i + 1}") for i in range(n)]
        specs += [
            _Spec(f"y[{i + 1}]", "output", "y", i, f"measured flow of layer {i + 1} (sampled at te, held)")
            for i in range(n)
        ]
        specs += [
            _Spec(f"noise[{i + 1}]", "output", "noise", i, f"sensor noise of the last sample, layer {i + 1}")
            for i in range(n)
        ]
        if self._commands:
            text = "opening applied to layer {} (the command, at the sampling instants)"
            specs += [_Spec(f"u[{i + 1}]", "output", "u", i, text.format(i + 1)) for i in range(n)]
        flags = {
            "jitter_s": "jitter d_k of the last sample's instant, s",
            "dropped": "1 if the last sample was dropped at random",
            "outage": "1 if the last sample fell in an outage (fixed or a random burst)",
            "held": "1 if the measurement is the last one held (a lost sample)",
            "delay_samples": "samples of measurement delay applied to the last sample",
            "sample": "index k of the last sample taken (-1 before the first)",
        }
        specs += [_Spec(name, "output", name, -1, text) for name, text in flags.items()]
        for i in range(n):
            self._values[f"q_in[{i + 1}]"] = 0.0
            if self._commands:
                self._values[f"u_in[{i + 1}]"] = float(tab["u_start"][i])
        self._register_variables(specs)
        self._signature = {
            "model": type(self).__name__,
            "n_layers": n,
            "te": tab["te"],
            "n_samples": tab["n_samples"],
            "seed": tab["seed"],
        }
        guard_exit(self.resources, type(self).__name__)

    def _zero_outputs(self) -> dict[str, Any]:
        n = self._table["n"]
        return {
            "y": [0.0] * n,
            "noise": [0.0] * n,
            "u": list(self._table["u_start"]),
            "jitter_s": 0.0,
            "dropped": 0.0,
            "outage": 0.0,
            "held": 0.0,
            "delay_samples": 0.0,
            "sample": -1.0,
        }

    def _q_in(self, group: str = "q_in") -> list[float]:
        return [float(self._values[f"{group}[{i + 1}]"]) for i in range(self._table["n"])]

    def _read_value(self, spec: _Spec) -> float:
        if spec.kind == "input":
            return float(self._values[spec.name])
        if spec.group == "y" and self._phase in (INSTANTIATED, INITIALIZATION):
            return float(self._values[f"q_in[{spec.index + 1}]"])  # the true flows until initialisation ends
        value = self._out[spec.group]
        return float(value[spec.index] if spec.index >= 0 else value)

    def _set_value(self, spec: _Spec, value: Any) -> None:
        if spec.kind != "input":  # GuardedSlave refuses outputs before calling this
            self._refuse_call(f"set({spec.name}): {spec.name} is an output; value not applied")
            return
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        if spec.group == "u_in" and not (ok and 0.0 <= value <= 1.0):
            self._reject(spec.name, f"set({spec.name}): must be an opening in [0, 1], got {value!r}; not applied")
            return
        if not ok:
            self._reject(spec.name, f"set({spec.name}): must be a finite flow in m3/h, got {value!r}; not applied")
            return
        self._values[spec.name] = float(value)
        self._pending.pop(spec.name, None)

    def _on_setup(self, start: float) -> None:
        self._time = start

    def _on_exit_initialization(self) -> None:
        self._time = self._t_start
        self._out["y"] = self._q_in()

    def _instant(self, k: int) -> float:
        """Our master's instant of sample k: t0 + k te + d_k (d_k = 0 without jitter)."""
        return self._table["t0"] + k * self._table["te"] + float(self._draws.offsets[k])

    def _due(self, k: int, t: float, h: float, shift: float, last: int) -> tuple[list[int], int]:
        """The instants k, k + 1, .. (up to ``last``) whose time plus ``shift`` falls in the step [t, t + h)."""
        tol = TIME_TOL * self._table["te"]
        ks = []
        while k <= last and self._instant(k) + shift < t + h - tol:
            if self._instant(k) + shift >= t - tol:
                ks.append(k)
            k += 1
        return ks, k

    def _step(self, call: str, t: float, h: float) -> bool:
        te = self._table["te"]
        if not self._continues(call, t, h, self._time, TIME_TOL * te):
            return False
        n_samples = self._table["n_samples"]
        jittered = self._commands
        # without jitter sample k is taken by the step that contains t_k; with it, at the point nearest t'_k
        ks, k = self._due(self._k_next, t, h, h / 2 if jittered else 0.0, n_samples - 1)
        released, k_release = self._due(self._k_release, t, h, -h / 2, n_samples - 1) if jittered else ([], 0)
        if released:
            self._out["u"] = self._q_in("u_in")
        if ks:
            q = self._q_in()
            saved = self._chain.get()
            try:
                for j in ks:
                    y, info = self._chain.measure(j, q)
            except Exception:  # atomic: a failure leaves the channel as before the call
                self._chain.put(saved["delayed"], saved["last"])
                raise
            n = self._table["n"]
            self._out = {
                "y": [float(x) for x in y],
                "noise": [info[f"anom.noise[{i + 1}]"] for i in range(n)],
                "u": self._out["u"],
                "jitter_s": info["anom.jitter_s"],
                "dropped": info["anom.dropped"],
                "outage": info["anom.outage"],
                "held": info["anom.held"],
                "delay_samples": info["anom.delay_samples"],
                "sample": float(ks[-1]),
            }
        self._k_next = k
        if jittered:
            self._k_release = k_release
        self._time = t + h
        return True

    # FMU state: the time, the next sample, the delay line, the last measurement and the outputs
    def _extra_state_keys(self) -> tuple[str, ...]:
        return ("time", "k_next", "k_release", "chain", "outputs")

    def _extra_state(self) -> dict[str, Any]:
        out = {k: (list(v) if isinstance(v, list) else v) for k, v in self._out.items()}
        return {
            "time": self._time,
            "k_next": self._k_next,
            "k_release": self._k_release,
            "chain": self._chain.get(),
            "outputs": out,
        }

    def _state_value(self, name: str, v: Any) -> Any:
        return finite_number(name, v)

    def _restore_extra(
        self,
        p: dict[str, Any],
        values: dict[str, Any],  # noqa: ARG002 - GuardedSlave restores the inputs itself
        t_start: float,  # noqa: ARG002 - the time is the FMU's own
    ) -> Callable[[], None]:
        n = self._table["n"]
        t = finite_number("time", p["time"])
        k_next = p["k_next"]
        if isinstance(k_next, bool) or not isinstance(k_next, int) or not 0 <= k_next <= self._table["n_samples"]:
            raise StateFormatError(f"k_next must be a sample index in [0, {self._table['n_samples']}], got {k_next!r}")
        k_release = p["k_release"]
        bad = isinstance(k_release, bool) or not isinstance(k_release, int)
        if bad or not 1 <= k_release <= self._table["n_samples"] + 1:
            raise StateFormatError(f"k_release must be in [1, {self._table['n_samples'] + 1}], got {k_release!r}")
        chain = p["chain"]
        if not isinstance(chain, dict) or set(chain) != {"delayed", "last"}:
            raise StateFormatError("chain must hold the delay line and the last measurement")
        delayed = chain["delayed"]
        if not isinstance(delayed, list) or len(delayed) > self._chain.delay_samples + 1:
            raise StateFormatError(f"the delay line must hold at most {self._chain.delay_samples + 1} measurements")
        rows = [*delayed, *([chain["last"]] if chain["last"] != [] else [])]
        for row in rows:
            if not isinstance(row, list) or len(row) != n:
                raise StateFormatError(f"every measurement of the state must have {n} values, got {row!r}")
            for x in row:
                finite_number("measurement", x)
        out = p["outputs"]
        if not isinstance(out, dict) or set(out) != set(self._out):
            raise StateFormatError(f"outputs must have exactly the keys {sorted(self._out)}")
        restored: dict[str, Any] = {}
        for key, v in out.items():
            if isinstance(self._out[key], list):
                size = len(self._out[key])
                if not isinstance(v, list) or len(v) != size:
                    raise StateFormatError(f"outputs.{key} must have {size} values, got {v!r}")
                restored[key] = [finite_number(f"outputs.{key}", x) for x in v]
            else:
                restored[key] = finite_number(f"outputs.{key}", v)

        def apply() -> None:
            self._time = t
            self._k_next = k_next
            self._k_release = k_release
            self._chain.put(delayed, chain["last"])
            self._out = restored

        return apply
