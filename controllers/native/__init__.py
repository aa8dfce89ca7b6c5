"""Native controller FMUs: the PID and the MPC in plain C (FMI 2.0 co-simulation), with no Python at run time.

Python designs, C runs: :mod:`.generate` builds the controller with the same Python code as the in-process one and
emits its design as C constants, with the variable table of the pythonfmu controller FMUs
(:mod:`controllers.fmu_variables`); ``src/ctrl_core.c`` does the per-sample work and the MPC's QP is solved by
the DAQP dual active-set solver (``src/daqp``); :mod:`.build` compiles and zips the FMU.
"""

from .build import NativeBuildError, build_native_controller_fmu, native_controller_fmu_name, native_start_values
from .generate import NATIVE_KINDS

__all__ = [
    "NATIVE_KINDS",
    "NativeBuildError",
    "build_native_controller_fmu",
    "native_controller_fmu_name",
    "native_start_values",
]
