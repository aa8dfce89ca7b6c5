"""The command line's own user error."""

from __future__ import annotations

__all__ = ["CliError"]


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""
