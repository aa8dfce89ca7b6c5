"""The native plant FMU: the same well in plain C, FMI 2.0 and FMI 3.0 co-simulation, with no Python at run time.

``src/plant_core.c`` is the model (what :mod:`fmu_plant.dynamics` and :mod:`fmu_plant.hydraulics` compute),
``src/fmi2_wrapper.c`` and ``src/fmi3_wrapper.c`` are thin FMI wrappers over it, :mod:`.generate` writes the
generated C and both modelDescription.xml from the one variable table (:mod:`fmu_plant.variables`), and
:mod:`.build` compiles (system C compiler for linux64, ``ziglang`` for win64 and darwin64) and zips the FMUs.
"""

from .build import FMI_VERSIONS, PLATFORMS, NativeBuildError, build_native_fmu, build_native_fmus, native_fmu_name

__all__ = ["FMI_VERSIONS", "PLATFORMS", "NativeBuildError", "build_native_fmu", "build_native_fmus", "native_fmu_name"]
