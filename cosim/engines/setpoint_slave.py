"""FMI 2.0 co-simulation slave of a scenario's schedule: outputs ``r[i]`` (set-points, m^3/h) and ``beta0`` (the
ground valve opening, fraction), no inputs or parameters.

Inside the built FMU (``WaterfloodSetpoints.fmu``, :func:`cosim.engines.source_fmu.build_setpoint_fmu`) this
module lives in the FMU's private package next to a copy of the shared FMI boundary (:mod:`fmu_plant.fmi`),
under names unique to the FMU's content (:func:`fmu_plant.fmi.build_python_fmu`); it imports nothing else but
the standard library and pythonfmu. The set-points come from ``setpoints.json`` in the FMU's
own resources folder: the scenario's set-points and ground valve openings at its sampling instants t0 + k te
(t0 = 0), stored as the samples where they change.

Semantics
---------
* The output at time t is the value of the last sampling instant at or before t (within 1e-9 te): a sampled
  set-point, held between instants, as our master hands it to the controller, and the ground valve opening as
  our master applies it to the plant over [t_k, t_k+1); before t0 it is the first value, after the last sample
  the last one.
* After initialisation the outputs are the values at the start time; after ``fmi2DoStep(t, h)`` those at
  t + h. So a fixed-step master hands the controller r(t_k), and the plant beta0(t_k), in its step from t_k.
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

from fmu_plant.fmi import TIME_TOL, GuardedSlave, StateCodec, StateFormatError, finite_number, guard_exit

__all__ = ["DATA_FILE", "DATA_FORMAT", "STATE_MAGIC", "WaterfloodSetpoints", "check_table", "read_table"]

DATA_FILE = "setpoints.json"
DATA_FORMAT = "waterflood setpoints 2"
STATE_MAGIC = b"WFSETPT\x00"


def check_table(table: Any) -> dict[str, Any]:
    """The set-point table (the content of :data:`DATA_FILE`), checked and normalised; ValueError otherwise."""
    if not isinstance(table, dict) or table.get("format") != DATA_FORMAT:
        raise ValueError(f"{DATA_FILE}: not a set-point table of format {DATA_FORMAT!r}")
    n, te, t0 = int(table["n_layers"]), float(table["te_s"]), float(table["t0_s"])
    samples, values = [int(k) for k in table["change_samples"]], table["values"]
    if n < 1 or not (math.isfinite(te) and te > 0) or not math.isfinite(t0):
        raise ValueError(f"{DATA_FILE}: n_layers {n}, te_s {te!r}, t0_s {t0!r} out of range")
    if not samples or samples[0] != 0 or samples != sorted(set(samples)) or len(values) != len(samples):
        raise ValueError(f"{DATA_FILE}: change_samples must start at 0, rise and match the values")
    for row in values:
        ok = isinstance(row, list) and len(row) == n
        if not ok or not all(isinstance(x, int | float) and math.isfinite(x) and x >= 0 for x in row):
            raise ValueError(f"{DATA_FILE}: every row of values must be {n} finite flows >= 0 m3/h, got {row!r}")
    b_samples, b_values = [int(k) for k in table["beta0_change_samples"]], table["beta0_values"]
    if not b_samples or b_samples[0] != 0 or b_samples != sorted(set(b_samples)) or len(b_values) != len(b_samples):
        raise ValueError(f"{DATA_FILE}: beta0_change_samples must start at 0, rise and match beta0_values")
    for x in b_values:
        if not (isinstance(x, int | float) and math.isfinite(x) and 0.0 <= x <= 1.0):
            raise ValueError(f"{DATA_FILE}: every beta0 value must be an opening in [0, 1], got {x!r}")
    return {
        "n": n,
        "te": te,
        "t0": t0,
        "samples": samples,
        "values": [[float(x) for x in r] for r in values],
        "beta0_samples": b_samples,
        "beta0_values": [float(x) for x in b_values],
    }


_CACHE: dict[str | None, dict[str, Any]] = {}


def read_table(resources: str | None) -> dict[str, Any]:
    """The FMU's set-point table; the last good copy if it cannot be read again (fmi2Reset builds a new
    instance, and a failure there would be fmi2Fatal)."""
    try:
        with open(os.path.join(resources or "", DATA_FILE), encoding="utf-8") as f:
            table = check_table(json.load(f))
    except (OSError, ValueError, KeyError, TypeError):
        cached = _CACHE.get(resources)
        if cached is None:
            raise
        return cached
    _CACHE[resources] = table
    return table


@dataclass(frozen=True)
class _Spec:
    """One output ``r[i]`` (index i - 1) or ``beta0`` (index -1): the only variables of this FMU."""

    name: str
    index: int
    description: str
    kind: str = "output"


class WaterfloodSetpoints(GuardedSlave):
    """The layer-flow set-points of a waterflood-cosim scenario as FMU outputs (m^3/h), sampled at its te."""

    author = "waterflood-cosim"
    description = "Set-points r[i] of the layers (m3/h) of a waterflood-cosim scenario, sampled at its te"
    license = "MIT"
    version = "1"
    STATE_CODEC = StateCodec(STATE_MAGIC, 1)
    OUTPUT_VARIABILITY = "discrete"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._table = read_table(self.resources)
        self._time = self._table["t0"]
        self._r = list(self._table["values"][0])
        self._beta0 = self._table["beta0_values"][0]
        specs = [
            _Spec(f"r[{i + 1}]", i, f"flow set-point of layer {i + 1} (sampled at te, held between samples)")
            for i in range(self._table["n"])
        ]
        specs.append(_Spec("beta0", -1, "ground valve opening, fraction (sampled at te, held between samples)"))
        self._register_variables(specs)
        self._signature = {"model": type(self).__name__, "n_layers": self._table["n"], "te": self._table["te"]}
        guard_exit(self.resources, type(self).__name__)

    def _at(self, t: float) -> list[float]:
        """The set-points at time ``t``: those of the last sampling instant at or before it."""
        tab = self._table
        k = max(math.floor((t - tab["t0"]) / tab["te"] + TIME_TOL), 0)
        self._beta0 = tab["beta0_values"][bisect.bisect_right(tab["beta0_samples"], k) - 1]
        j = bisect.bisect_right(tab["samples"], k) - 1
        return list(tab["values"][j])

    def _read_value(self, spec: _Spec) -> float:
        return self._beta0 if spec.index < 0 else self._r[spec.index]

    def _set_value(self, spec: _Spec, value: Any) -> None:  # noqa: ARG002 - only outputs here: never called
        self._refuse_call(f"set({spec.name}): {spec.name} is an output; value not applied")

    def _on_setup(self, start: float) -> None:
        self._time = start
        self._r = self._at(start)

    def _on_exit_initialization(self) -> None:
        self._time = self._t_start
        self._r = self._at(self._time)

    def _step(self, call: str, t: float, h: float) -> bool:
        if not self._continues(call, t, h, self._time, TIME_TOL * self._table["te"]):
            return False
        self._time = t + h
        self._r = self._at(self._time)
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
            self._r = self._at(t)

        return apply
