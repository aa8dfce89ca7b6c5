"""Errors raised by the well plant.

Every message names the offending field and gives the expected value and the value received, e.g.
``"layer 3: opening pressure b must be >= 0 MPa, got -1.2"``.
"""

__all__ = ["HydraulicsError", "PlantError", "PlantInputError", "WellParameterError"]


class PlantError(Exception):
    """Base class of every error raised by :mod:`fmu_plant`."""


class WellParameterError(PlantError, ValueError):
    """A well description (TOML file or keyword) holds a missing, unknown or out-of-range value."""


class PlantInputError(PlantError, ValueError):
    """An input or step request to the dynamic model is invalid (NaN, out of range, bad step)."""


class HydraulicsError(PlantError, RuntimeError):
    """The operating-point solver did not converge (never returned silently)."""
