"""Value checks of the scenario's dataclasses: each checks its own fields with these, in its ``__post_init__``.

A failed check raises :class:`Invalid`, which names the field inside its table; the parser adds the file and the
table (:func:`located`), :class:`~cosim.scenario.Scenario` its source.
"""

from __future__ import annotations

import contextlib
import math
import numbers
from collections.abc import Iterator
from typing import Any

import numpy as np

from ..exceptions import ScenarioError

__all__ = ["Invalid", "broadcast", "integer", "layer_values", "located", "number", "per_layer", "put"]


class Invalid(ScenarioError):
    """A value that fails its check. ``field`` names it inside its table (None: the table as a whole); the
    parser adds the file and the table (:func:`located`), :class:`~cosim.scenario.Scenario` its source."""

    def __init__(self, field: str | None, detail: str) -> None:
        super().__init__(f"{field} {detail}" if field else detail)
        self.field = field
        self.detail = detail


@contextlib.contextmanager
def located(where: str, sep: str = ".") -> Iterator[None]:
    """Turn an :class:`Invalid` raised in the block into a :class:`ScenarioError` located at ``where``:
    ``"<where><sep><field> <detail>"`` (``sep`` "." after a table, ": " after a file name), or
    ``"<where>: <detail>"`` when the error is about the table as a whole."""
    try:
        yield
    except Invalid as exc:
        raise ScenarioError(
            f"{where}{sep}{exc.field} {exc.detail}" if exc.field else f"{where}: {exc.detail}"
        ) from None


def put(obj: Any, name: str, value: Any) -> None:
    """Store a checked (normalised) value on a frozen dataclass."""
    object.__setattr__(obj, name, value)


def number(name: str, v: Any, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    """A finite real number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), as a float."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise Invalid(name, f"must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise Invalid(name, f"must be finite, got {v!r}")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise Invalid(name, f"must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and x > hi:
        raise Invalid(name, f"must be <= {hi:g}, got {v!r}")
    return x


def integer(name: str, v: Any, lo: int = 0) -> int:
    """An integer ``>= lo`` (not a boolean), as an int."""
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo:
        raise Invalid(name, f"must be an integer >= {lo}, got {v!r}")
    return int(v)


def per_layer(
    name: str, v: Any, lo: float | None = None, hi: float | None = None, lo_open: bool = False
) -> float | tuple[float, ...]:
    """A per-layer value: one number (for every layer) or a sequence of numbers (checked one by one)."""
    if isinstance(v, list | tuple | np.ndarray):
        return tuple(number(f"{name}[{i + 1}]", x, lo, hi, lo_open) for i, x in enumerate(v))
    return number(name, v, lo, hi, lo_open)


def broadcast(name: str, v: float | tuple[float, ...], n: int) -> tuple[float, ...]:
    """A checked per-layer value as ``n`` values: a number is repeated, a sequence must have ``n`` values."""
    if isinstance(v, tuple):
        if len(v) != n:
            raise Invalid(name, f"must have {n} values (one per layer), got {len(v)}")
        return v
    return (float(v),) * n


def layer_values(v: float | tuple[float, ...]) -> tuple[float, ...]:
    """A checked per-layer value as the values it holds (one number: a 1-tuple)."""
    return v if isinstance(v, tuple) else (v,)
