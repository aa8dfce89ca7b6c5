"""The well plant: steady-state hydraulics and delayed dynamics of a layered injection well, and its FMU.

Importing this package needs only numpy and scipy (the FMU ships the same modules). The linear model for
control design (:mod:`fmu_plant.linear`, python-control) and the FMU builder (:mod:`fmu_plant.build`,
pythonfmu) are imported explicitly.
"""

from .dynamics import TUNABLE_FIELDS, WellDynamics
from .exceptions import HydraulicsError, PlantError, PlantInputError, WellParameterError
from .hydraulics import OperatingPoint, check_constraints, operating_point, wave_code_amplitude
from .params import DEFAULT_WELL_FILE, WellParams, load_well, resize_well

__all__ = [
    "DEFAULT_WELL_FILE",
    "TUNABLE_FIELDS",
    "HydraulicsError",
    "OperatingPoint",
    "PlantError",
    "PlantInputError",
    "WellDynamics",
    "WellParameterError",
    "WellParams",
    "check_constraints",
    "load_well",
    "operating_point",
    "resize_well",
    "wave_code_amplitude",
]
