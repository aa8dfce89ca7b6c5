"""The native (C, Python-free) signal source FMU of an exported closed loop (``waterflood export --native``).

:mod:`.generate` turns a list of :class:`Signal` records ``(name, unit, description, change_samples, values)``
into C constants and an FMI 2.0 modelDescription.xml; ``src/source_fmu.c`` is the whole FMU (the FMI 2.0 entry
points and the look-up of the value at the last sampling instant at or before t); :mod:`.build` compiles it with
the native plant's compiler functions and writes the FMU archive. :func:`scenario_signals` gives a scenario's
set-points ``r[i]`` and ground valve opening ``beta0`` as such records, the same variables as the pythonfmu source
``WaterfloodSetpoints`` (:mod:`cosim.engines.source_fmu`).
"""

from __future__ import annotations

from .build import build_native_source_fmu, scenario_signals
from .generate import Signal, check_signals

__all__ = ["Signal", "build_native_source_fmu", "check_signals", "scenario_signals"]
