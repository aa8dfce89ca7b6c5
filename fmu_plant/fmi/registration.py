"""The pythonfmu variable of one entry of an FMU's variable table (:func:`pythonfmu_variable`).

Every FMU of this project describes its interface as a table of specs (the plant's
:class:`fmu_plant.variables.VarSpec`, the controllers' :class:`controllers.fmu_variables.VarSpec`, the
set-point source's outputs), and :meth:`fmu_plant.fmi.guarded.GuardedSlave._register_variables` registers the
table with pythonfmu through this function, in value-reference order. A spec has

* ``name`` and ``description``;
* ``kind``: "input", "output", "parameter" or "calculatedParameter" (the FMI causality);
* optionally ``type``: "Real" (the default) or "Integer";
* optionally ``tunable``: a parameter that may change while stepping (default False: fixed).

What it becomes in FMI: an input is continuous; an output has the FMU's output variability (continuous for the
plant, discrete for the sampled FMUs) and is calculated; a parameter is tunable or fixed with an exact start
value; a calculated parameter is fixed and calculated.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from pythonfmu import Fmi2Causality, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Initial
from pythonfmu.variables import ScalarVariable

__all__ = ["KINDS", "VariableSpec", "pythonfmu_variable", "spec_type"]

#: the causalities a spec's ``kind`` can name
KINDS = ("input", "output", "parameter", "calculatedParameter")


class VariableSpec(Protocol):
    """What registration reads of a variable spec (``type`` and ``tunable`` are optional attributes)."""

    @property
    def name(self) -> str: ...

    @property
    def kind(self) -> str: ...

    @property
    def description(self) -> str: ...


def spec_type(spec: Any) -> str:
    """The FMI type of a spec: its ``type``, "Real" if it has none.

    Parameters
    ----------
    spec : object
        A variable spec (its optional ``type`` attribute).
    """
    return getattr(spec, "type", "Real")


def pythonfmu_variable(
    spec: VariableSpec,
    getter: Callable[[], Any],
    setter: Callable[[Any], None] | None,
    output_variability: str,
) -> ScalarVariable:
    """The pythonfmu variable (not yet registered) that ``spec`` describes.

    Parameters
    ----------
    spec : VariableSpec
        One entry of the variable table.
    getter : callable
        Returns the variable's current value (pythonfmu reads the start values of modelDescription.xml with it).
    setter : callable or None
        Sets the value (inputs and parameters); None for outputs and calculated parameters.
    output_variability : str
        "continuous" or "discrete": the variability of an output.
    """
    cls = Integer if spec_type(spec) == "Integer" else Real
    kind = spec.kind
    if kind == "output":
        return cls(
            spec.name,
            causality=Fmi2Causality.output,
            variability=Fmi2Variability[output_variability],
            initial=Fmi2Initial.calculated,
            description=spec.description,
            getter=getter,
        )
    if kind == "input":
        return cls(
            spec.name,
            causality=Fmi2Causality.input,
            variability=Fmi2Variability.continuous,
            description=spec.description,
            getter=getter,
            setter=setter,
        )
    if kind == "calculatedParameter":
        return cls(
            spec.name,
            causality=Fmi2Causality.calculatedParameter,
            variability=Fmi2Variability.fixed,
            initial=Fmi2Initial.calculated,
            description=spec.description,
            getter=getter,
        )
    if kind == "parameter":
        tunable = bool(getattr(spec, "tunable", False))
        return cls(
            spec.name,
            causality=Fmi2Causality.parameter,
            variability=Fmi2Variability.tunable if tunable else Fmi2Variability.fixed,
            initial=Fmi2Initial.exact,
            description=spec.description,
            getter=getter,
            setter=setter,
        )
    raise ValueError(f"variable {spec.name!r}: kind must be one of {list(KINDS)}, got {kind!r}")
