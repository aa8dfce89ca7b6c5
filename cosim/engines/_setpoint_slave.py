"""FMI 2.0 co-simulation slave of the scenario's set-points: outputs ``r[i]`` (m^3/h), nothing else.

Inside the built FMU (``WaterfloodSetpoints.fmu``, :func:`cosim.engines.source_fmu.build_setpoint_fmu`) this
file is the slave module under a name unique to its code (pythonfmu runs every Python FMU of a process in one
interpreter and shares same-named modules between them), and it imports nothing but the standard library and
pythonfmu. The set-points come from ``setpoints.json`` in the FMU's own resources folder: the scenario's
set-points at its sampling instants t0 + k te, stored as the samples where they change. Between two sampling
instants the output holds the value of the last one (a sampled set-point, as the master gives it to the
controller); before t0 it is the first value, after the last sample the last one.

After initialisation the outputs are the set-points at the start time; after ``fmi2DoStep(t, h)`` they are the
set-points at t + h, so a fixed-step master hands the controller r(t_k) in its step from t_k.

Every FMI entry point is total: an exception is logged at fmi2Error level naming the call and answered with a
harmless default (``fmi2DoStep`` then returns fmi2Discard), never fmi2Fatal (after which pythonfmu 0.7 works on
freed objects). A step that is not finite and positive is discarded. There are no inputs and no parameters;
setting an output is refused with a logged message.
"""

from __future__ import annotations

import bisect
import functools
import json
import math
import os
from collections.abc import Callable
from typing import Any

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

DATA_FILE = "setpoints.json"
DATA_FORMAT = "waterflood setpoints 1"


def _entry(call: str, default: Callable[..., Any]) -> Callable:
    """Make an FMI entry point total: an exception is logged and answered with ``default(*args)``."""

    def wrap(method: Callable) -> Callable:
        @functools.wraps(method)
        def entry(self, *args):
            try:
                return method(self, *args)
            except BaseException as exc:  # pythonfmu would answer fmi2Fatal and then use freed objects
                try:
                    self.log(f"{call}: internal error {exc!r}", Fmi2Status.error)
                except BaseException:
                    pass
                return default(*args)

        return entry

    return wrap


def _none(*_args):
    return None


def _false(*_args):
    return False


def read_table(resources: str | None) -> dict[str, Any]:
    """The set-point table of the FMU (``setpoints.json`` in ``resources``), checked."""
    if not resources:
        raise ValueError("no resources folder: the set-point table cannot be read")
    with open(os.path.join(resources, DATA_FILE), encoding="utf-8") as f:
        table = json.load(f)
    if table.get("format") != DATA_FORMAT:
        raise ValueError(f"{DATA_FILE}: format {table.get('format')!r}, expected {DATA_FORMAT!r}")
    n, te, t0 = int(table["n_layers"]), float(table["te_s"]), float(table["t0_s"])
    samples, values = [int(k) for k in table["change_samples"]], table["values"]
    if n < 1 or not (math.isfinite(te) and te > 0) or not math.isfinite(t0):
        raise ValueError(f"{DATA_FILE}: n_layers {n}, te_s {te!r}, t0_s {t0!r} out of range")
    if not samples or samples[0] != 0 or samples != sorted(set(samples)) or len(values) != len(samples):
        raise ValueError(f"{DATA_FILE}: change_samples must start at 0, rise and match the values")
    for row in values:
        if len(row) != n or not all(isinstance(x, int | float) and math.isfinite(x) and x >= 0 for x in row):
            raise ValueError(f"{DATA_FILE}: every row of values must be {n} finite flows >= 0 m3/h, got {row!r}")
    return {"n": n, "te": te, "t0": t0, "samples": samples, "values": [[float(x) for x in r] for r in values]}


class WaterfloodSetpoints(Fmi2Slave):
    """The layer flow set-points of a waterflood-cosim scenario as FMU outputs (m^3/h), sampled at te."""

    author = "waterflood-cosim"
    description = "Set-points r[i] of the layers (m3/h) of a waterflood-cosim scenario, sampled at its te"
    license = "MIT"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._table = read_table(self.resources)
        self._time = self._table["t0"]
        self._r = list(self._table["values"][0])
        for i in range(self._table["n"]):
            self.register_variable(
                Real(
                    f"r[{i + 1}]",
                    causality=Fmi2Causality.output,
                    variability=Fmi2Variability.discrete,
                    initial=Fmi2Initial.calculated,
                    description=f"flow set-point of layer {i + 1} (sampled at te, held between samples)",
                    getter=lambda i=i: self._r[i],
                ),
                nested=False,
            )

    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None, debug=None) -> None:
        """Queue a message for the host; always valid UTF-8 (pythonfmu's C++ side needs it)."""
        super().log(str(msg).encode("utf-8", "backslashreplace").decode("utf-8"), status, category)

    def _at(self, t: float) -> list[float]:
        """The set-points at time ``t``: those of the last sampling instant at or before it."""
        tab = self._table
        k = math.floor((t - tab["t0"]) / tab["te"] + 1e-9)
        j = bisect.bisect_right(tab["samples"], max(k, 0)) - 1
        return list(tab["values"][j])

    @_entry("setupExperiment", _none)
    def setup_experiment(self, start_time: float, stop_time: float | None = None, tolerance: float | None = None):
        t = float(start_time)
        if not math.isfinite(t):
            self.log(f"setupExperiment: start time must be finite, got {start_time!r}; 0 used", Fmi2Status.error)
            t = 0.0
        self._time = t
        self._r = self._at(t)

    @_entry("enterInitializationMode", _none)
    def enter_initialization_mode(self):
        self._r = self._at(self._time)

    @_entry("exitInitializationMode", _none)
    def exit_initialization_mode(self):
        self._r = self._at(self._time)

    @_entry("doStep", _false)
    def do_step(self, current_time: float, step_size: float) -> bool:
        t, h = float(current_time), float(step_size)
        if not (math.isfinite(t) and math.isfinite(h) and h > 0):
            self.log(
                f"doStep(t={current_time!r}, h={step_size!r}) rejected: h must be finite and > 0", Fmi2Status.discard
            )
            return False
        self._time = t + h
        self._r = self._at(self._time)
        return True

    @_entry("terminate", _none)
    def terminate(self):
        return None

    @_entry("getReal", lambda vrs: [math.nan] * len(vrs))
    def get_real(self, vrs: list[int]) -> list[float]:
        n = self._table["n"]
        bad = [vr for vr in vrs if not 0 <= vr < n]
        if bad:
            self.log(f"getReal: no Real variable with value reference(s) {bad}", Fmi2Status.error)
            return [self._r[vr] if 0 <= vr < n else math.nan for vr in vrs]
        return [self._r[vr] for vr in vrs]

    @_entry("setReal", _none)
    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self.log(
            f"setReal: the set-points r[i] are outputs and cannot be set (value references {list(vrs)})",
            Fmi2Status.error,
        )

    @_entry("getInteger", lambda vrs: [0] * len(vrs))
    def get_integer(self, vrs: list[int]) -> list[int]:
        self.log(f"getInteger: this FMU has no Integer variables (value references {list(vrs)})", Fmi2Status.error)
        return [0] * len(vrs)

    @_entry("getBoolean", lambda vrs: [False] * len(vrs))
    def get_boolean(self, vrs: list[int]) -> list[bool]:
        self.log(f"getBoolean: this FMU has no Boolean variables (value references {list(vrs)})", Fmi2Status.error)
        return [False] * len(vrs)

    @_entry("getString", lambda vrs: [""] * len(vrs))
    def get_string(self, vrs: list[int]) -> list[str]:
        self.log(f"getString: this FMU has no String variables (value references {list(vrs)})", Fmi2Status.error)
        return [""] * len(vrs)

    @_entry("setInteger", _none)
    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self.log(f"setInteger: this FMU has no Integer variables (value references {list(vrs)})", Fmi2Status.error)

    @_entry("setBoolean", _none)
    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self.log(f"setBoolean: this FMU has no Boolean variables (value references {list(vrs)})", Fmi2Status.error)

    @_entry("setString", _none)
    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self.log(f"setString: this FMU has no String variables (value references {list(vrs)})", Fmi2Status.error)
