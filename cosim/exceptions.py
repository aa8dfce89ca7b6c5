"""Errors raised by the co-simulation layer (messages name the field or the FMU call, expected vs got)."""

__all__ = ["CosimError", "MasterError", "ScenarioError"]


class CosimError(Exception):
    """Base class of every error raised by :mod:`cosim`."""


class ScenarioError(CosimError, ValueError):
    """A scenario file is missing, not valid TOML, or holds an unknown key or an invalid value."""


class MasterError(CosimError, RuntimeError):
    """The co-simulation could not go on: the FMU refused a call (its log message is included)."""
