"""What a Python FMU reads from its resources folder, and the last good copy of it.

fmi2Reset builds a fresh slave instance, which reads its resources again; pythonfmu turns a failure there into
fmi2Fatal with freed objects. So every FMU keeps, per resources folder, the last value it read and checked, and
uses it when a later read fails. A failure of the first read (nothing kept yet) is raised: it fails
fmi2Instantiate, as FMI expects.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["read_last_good"]

T = TypeVar("T")


def read_last_good(
    resources: str | None,
    read: Callable[[], T],
    kept: dict[str | None, Any],
    errors: tuple[type[BaseException], ...],
) -> T:
    """``read()``, kept in ``kept[resources]``; the kept value of ``resources`` if ``read`` raises one of
    ``errors`` (the error again if none is kept).

    Parameters
    ----------
    resources : str or None
        The FMU's resources folder, as the FMI importer gives it (the key of the kept values).
    read : callable
        Reads and checks the resource; raises one of ``errors`` when it cannot.
    kept : dict
        The FMU module's kept values, one per resources folder.
    errors : tuple of exception types
        The failures that fall back to the kept value.
    """
    try:
        value = read()
    except errors:
        if resources not in kept:
            raise
        return kept[resources]
    kept[resources] = value
    return value
