"""Errors raised by the controllers (messages name the setting, expected and received)."""

__all__ = ["ControllerError", "ControllerInputError", "ControllerSettingsError", "ControllerStateError"]


class ControllerError(Exception):
    """Base class of every error raised by :mod:`controllers`."""


class ControllerSettingsError(ControllerError, ValueError):
    """A controller setting is missing, unknown, of the wrong length or out of range."""


class ControllerInputError(ControllerError, ValueError):
    """A measurement or set-point passed to ``step`` is invalid (wrong length, NaN)."""


class ControllerStateError(ControllerError, ValueError):
    """A saved controller state cannot be restored (wrong kind, shape, missing entry, not finite)."""
