"""The FMI 2.0 co-simulation boundary of every FMU of this project (the plant, the controllers, the set-points).

One home for what the three pythonfmu FMUs share, by job:

* :mod:`~fmu_plant.fmi.guarded`: :class:`GuardedSlave`, the pythonfmu slave whose every entry point is total
  (the guard rules, the life cycle; read its module docstring for what pythonfmu 0.7 makes of our answers);
* :mod:`~fmu_plant.fmi.registration`: a table of variable specs as pythonfmu variables;
* :mod:`~fmu_plant.fmi.steps`: the check that a step continues the previous one;
* :mod:`~fmu_plant.fmi.state`: the versioned, checksummed byte format of FMU states;
* :mod:`~fmu_plant.fmi.exit_guard`: the work-around for pythonfmu's exit-time heap corruption;
* :mod:`~fmu_plant.fmi.model_description`: the completion of pythonfmu's ``modelDescription.xml`` (units,
  ranges, exact start values, ModelStructure, DefaultExperiment);
* :mod:`~fmu_plant.fmi.bundle` and :mod:`~fmu_plant.fmi.build`: the private package an FMU ships (derived from
  its slave's imports) and the pythonfmu build under names unique to the FMU's content (pythonfmu issue #228).

This package imports nothing else of the project (the standard library and pythonfmu only): it ships inside
every FMU, next to the slave that uses it.
"""

from __future__ import annotations

from .build import build_python_fmu, fmu_module_names, unique_names
from .bundle import PrivatePackage, private_package
from .exit_guard import EXIT_GUARDED, guard_exit
from .guarded import INITIALIZATION, INSTANTIATED, PHASES, STEPPING, TERMINATED, GuardedSlave, entry
from .model_description import VariableMarkup, complete_model_description, fmi_double, unit_definitions
from .registration import VariableSpec, pythonfmu_variable, spec_type
from .resources import read_last_good
from .state import FmuState, RefusedState, StateCodec, StateFormatError, finite_number
from .steps import TIME_TOL, step_refusal

__all__ = [
    "EXIT_GUARDED",
    "INITIALIZATION",
    "INSTANTIATED",
    "PHASES",
    "STEPPING",
    "TERMINATED",
    "TIME_TOL",
    "FmuState",
    "GuardedSlave",
    "PrivatePackage",
    "RefusedState",
    "StateCodec",
    "StateFormatError",
    "VariableMarkup",
    "VariableSpec",
    "build_python_fmu",
    "complete_model_description",
    "entry",
    "finite_number",
    "fmi_double",
    "fmu_module_names",
    "guard_exit",
    "private_package",
    "pythonfmu_variable",
    "read_last_good",
    "spec_type",
    "step_refusal",
    "unique_names",
    "unit_definitions",
]
