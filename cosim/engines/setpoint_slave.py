"""FMI 2.0 co-simulation slave of a scenario's schedule: one output per signal of its table (the set-points
``r[i]``, m^3/h, the ground valve opening ``beta0`` and the plant offsets ``d_<parameter>``,
:func:`cosim.engines.source_fmu.source_signals`), no inputs or parameters.

Inside the built FMU (``WaterfloodSetpoints.fmu``, :func:`cosim.engines.source_fmu.build_setpoint_fmu`) this
module lives in the FMU's private package next to a copy of the shared FMI boundary (:mod:`fmu_plant.fmi`),
under names unique to the FMU's content (:func:`fmu_plant.fmi.build_python_fmu`); it imports nothing else but
the standard library and pythonfmu. The signals come from ``setpoints.json`` in the FMU's own resources folder:
each signal's values at the scenario's sampling instants t0 + k te (t0 = 0), stored as the samples where they
change.

Semantics
---------
* The output at time t is the value of the last sampling instant at or before t (within 1e-9 te): a sampled
  set-point, held between instants, as our master hands it to the controller, and the ground valve opening as
  our master applies it to the plant over [t_k, t_k+1); before t0 it is the first value, after the last sample
  the last one.
* After initialisation the outputs are the values at the start time; after ``fmi2DoStep(t, h)`` those at
  t + h. So a fixed-step master hands the controller r(t_k), and the plant beta0(t_k) and d(t_k), in its step
  from t_k.
* The boundary is the project's (:class:`fmu_plant.fmi.GuardedSlave`): every entry point total, a refused
  call logged and answered with fmi2Discard at the next doStep, never fmi2Fatal; setting an output is refused.
  A non-positive or non-finite step, or a communication point that does not continue the previous step, is
  discarded. The FMU state (the current time) can be saved, serialised and restored.
"""

from __future__ import annotations

import bisect
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fmu_plant.fmi import (
    TIME_TOL,
    GuardedSlave,
    StateCodec,
    StateFormatError,
    finite_number,
    guard_exit,
    read_last_good,
)

__all__ = ["DATA_FILE", "DATA_FORMAT", "STATE_MAGIC", "WaterfloodSetpoints", "check_table", "read_table"]

DATA_FILE = "setpoints.json"
DATA_FORMAT = "waterflood setpoints 3"
STATE_MAGIC = b"WFSETPT\x00"


def check_table(table: Any) -> dict[str, Any]:
    """The source's table (the content of :data:`DATA_FILE`), checked and normalised; ValueError otherwise.

    Every signal has a name, change samples that start at 0 and rise, inside ``n_samples``, and one finite value
    per change sample; ``r[i]`` are flows >= 0 m3/h, ``beta0`` an opening in [0, 1].

    Parameters
    ----------
    table : Any
        The parsed JSON of :data:`DATA_FILE`: ``format``, ``te_s`` and ``t0_s`` (s), ``n_samples`` and
        ``signals`` (each with ``name``, ``change_samples``, ``values`` and an optional ``description``).

    Returns
    -------
    dict
        ``te`` and ``t0`` (s), ``n`` (the number of ``r[i]`` signals) and ``signals``, a list of
        ``(name, description, change_samples, values)``.

    Raises
    ------
    ValueError
        A table of another format or a signal that breaks a rule above (the message names it).
    """
    if not isinstance(table, dict) or table.get("format") != DATA_FORMAT:
        raise ValueError(f"{DATA_FILE}: not a source table of format {DATA_FORMAT!r}")
    te, t0, n_samples = float(table["te_s"]), float(table["t0_s"]), int(table["n_samples"])
    if not (math.isfinite(te) and te > 0) or not math.isfinite(t0) or n_samples < 1:
        raise ValueError(f"{DATA_FILE}: te_s {te!r}, t0_s {t0!r}, n_samples {n_samples} out of range")
    signals = table["signals"]
    if not isinstance(signals, list) or not signals:
        raise ValueError(f"{DATA_FILE}: signals must be a non-empty list")
    out = []
    for j, sig in enumerate(signals):
        name = sig.get("name") if isinstance(sig, dict) else None
        if not isinstance(name, str) or not name:
            raise ValueError(f"{DATA_FILE}: signals[{j}] has no name")
        samples, values = [int(k) for k in sig["change_samples"]], sig["values"]
        if not samples or samples[0] != 0 or samples != sorted(set(samples)) or samples[-1] >= n_samples:
            raise ValueError(f"{DATA_FILE}: {name}: change_samples must start at 0 and rise below {n_samples}")
        if not isinstance(values, list) or len(values) != len(samples):
            raise ValueError(f"{DATA_FILE}: {name}: one value per change sample expected")
        lo, hi = (0.0, 1.0) if name == "beta0" else (0.0, math.inf) if name.startswith("r[") else (-math.inf, math.inf)
        for x in values:
            if not (isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and lo <= x <= hi):
                raise ValueError(f"{DATA_FILE}: {name}: every value must be finite and in [{lo:g}, {hi:g}], got {x!r}")
        out.append((name, str(sig.get("description", "")), samples, [float(x) for x in values]))
    names = [name for name, *_ in out]
    if len(set(names)) != len(names):
        raise ValueError(f"{DATA_FILE}: signal names must be unique, got {names}")
    n = sum(1 for name in names if name.startswith("r["))
    return {"te": te, "t0": t0, "n": n, "signals": out}


_CACHE: dict[str | None, dict[str, Any]] = {}


def read_table(resources: str | None) -> dict[str, Any]:
    """The FMU's set-point table; the last good copy if it cannot be read again (fmi2Reset builds a new
    instance, and a failure there would be fmi2Fatal).

    Parameters
    ----------
    resources : str or None
        The FMU's resources folder (holding :data:`DATA_FILE`), as the FMI importer gives it.

    Returns
    -------
    dict
        The table checked by :func:`check_table`.

    Raises
    ------
    OSError, ValueError, KeyError, TypeError
        The file cannot be read or checked and no earlier copy of this folder was read.
    """

    def read() -> dict[str, Any]:
        with open(os.path.join(resources or "", DATA_FILE), encoding="utf-8") as f:
            return check_table(json.load(f))

    return read_last_good(resources, read, _CACHE, (OSError, ValueError, KeyError, TypeError))


@dataclass(frozen=True)
class _Spec:
    """One output: the signal ``index`` of the table (the only variables of this FMU)."""

    name: str
    index: int
    description: str
    kind: str = "output"


class WaterfloodSetpoints(GuardedSlave):
    """The schedule of a waterflood-cosim scenario as FMU outputs (set-points, ground valve, plant offsets)."""

    author = "waterflood-cosim"
    description = "The schedule of a waterflood-cosim scenario (set-points, ground valve, plant offsets), sampled at te"
    license = "MIT"
    version = "1"
    STATE_CODEC = StateCodec(STATE_MAGIC, 1)
    OUTPUT_VARIABILITY = "discrete"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._table = read_table(self.resources)
        self._time = self._table["t0"]
        self._now = [values[0] for _, _, _, values in self._table["signals"]]
        specs = [_Spec(name, j, desc) for j, (name, desc, _, _) in enumerate(self._table["signals"])]
        self._register_variables(specs)
        self._signature = {"model": type(self).__name__, "n_layers": self._table["n"], "te": self._table["te"]}
        guard_exit(self.resources, type(self).__name__)

    def _at(self, t: float) -> list[float]:
        """Every signal at time ``t``: its value at the last sampling instant at or before it."""
        tab = self._table
        k = max(math.floor((t - tab["t0"]) / tab["te"] + TIME_TOL), 0)
        return [values[bisect.bisect_right(samples, k) - 1] for _, _, samples, values in tab["signals"]]

    def _read_value(self, spec: _Spec) -> float:
        return self._now[spec.index]

    def _set_value(self, spec: _Spec, value: Any) -> None:  # noqa: ARG002 - only outputs here: never called
        self._refuse_call(f"set({spec.name}): {spec.name} is an output; value not applied")

    def _on_setup(self, start: float) -> None:
        self._time = start
        self._now = self._at(start)

    def _on_exit_initialization(self) -> None:
        self._time = self._t_start
        self._now = self._at(self._time)

    def _step(self, call: str, t: float, h: float) -> bool:
        if not self._continues(call, t, h, self._time, TIME_TOL * self._table["te"]):
            return False
        self._time = t + h
        self._now = self._at(self._time)
        return True

    # FMU state: the current time (the outputs follow from it)
    def _extra_state_keys(self) -> tuple[str, ...]:
        return ("time",)

    def _extra_state(self) -> dict[str, Any]:
        return {"time": self._time}

    def _state_value(self, name: str, v: Any) -> Any:  # noqa: ARG002 - GuardedSlave's hook; no value is valid
        raise StateFormatError(f"this FMU has no inputs or parameters, the state gives {name!r}")

    def _restore_extra(
        self,
        p: dict[str, Any],
        values: dict[str, Any],  # noqa: ARG002 - GuardedSlave's hook; this FMU has no values
        t_start: float,  # noqa: ARG002 - the time is the FMU's own
    ) -> Callable[[], None]:
        t = finite_number("time", p["time"])

        def apply() -> None:
            self._time = t
            self._now = self._at(t)

        return apply
