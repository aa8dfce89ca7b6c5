"""The one interface every controller has, and the validation helpers of the settings dataclasses.

Every controller controls N loops (nozzle opening ``u_i`` -> layer flow ``y_i``) at a fixed sampling period
``te`` and is used the same way::

    ctrl.reset(u0, y0)               # before the first sample: current openings and measured flows
    u = ctrl.step(t, y, r)           # each sample: measured flows y, set-points r -> openings u
    ctrl.observe_applied(u_applied)  # optional: the input really applied (if it differs from u)
    ctrl.info                        # what the last step did, as a flat {name: float} dict for logging
    s = ctrl.get_state()             # everything later samples depend on, as plain JSON data
    ctrl.set_state(s)                # back to that point: the following samples repeat bit for bit

``u`` is always inside ``[u_min, u_max]``. ``observe_applied`` lets a controller with an internal model
(the MPC) correct its prediction with the input that actually reached the plant; controllers without a
model ignore it.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Literal, TypeVar, overload

import numpy as np

from .exceptions import ControllerInputError, ControllerSettingsError, ControllerStateError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance
    from numpy.typing import ArrayLike

__all__ = [
    "Controller",
    "as_loop_vector",
    "check_positive",
    "check_range",
    "per_loop",
    "settings_from_dict",
    "state_entries",
    "state_info",
    "state_number",
    "state_vector",
]

_S = TypeVar("_S", bound="DataclassInstance")


class Controller(ABC):
    """Base class: N loops, sampling period ``te`` (s), output limits ``[u_min, u_max]``.

    Parameters
    ----------
    n_loops : int
        Loops N (>= 1).
    te : float
        Sampling period, s (> 0).
    u_min, u_max : ndarray
        Output limits per loop, opening fraction 0..1.
    """

    #: short name used in result tables and plots ("pid", "mpc", "cascade", "fusion")
    kind: str = "controller"

    def __init__(self, n_loops: int, te: float, u_min: np.ndarray, u_max: np.ndarray) -> None:
        if isinstance(n_loops, bool) or not isinstance(n_loops, int | np.integer) or n_loops < 1:
            raise ControllerSettingsError(f"n_loops must be an integer >= 1, got {n_loops!r}")
        if not (isinstance(te, int | float) and math.isfinite(te) and te > 0):
            raise ControllerSettingsError(f"te must be a finite number > 0 s, got {te!r}")
        self.n_loops = int(n_loops)
        self.te = float(te)
        self.u_min = np.asarray(u_min, dtype=float)
        self.u_max = np.asarray(u_max, dtype=float)
        self._info: dict[str, float] = {}

    @abstractmethod
    def reset(self, u0: ArrayLike, y0: ArrayLike) -> None:
        """Start from the openings ``u0`` currently applied and the flows ``y0`` currently measured."""

    @abstractmethod
    def step(self, t: float, y: ArrayLike, r: ArrayLike) -> np.ndarray:
        """One sample: measured flows ``y`` (m^3/h) and set-points ``r`` (m^3/h) -> openings ``u`` (0..1)."""

    def observe_applied(self, u: ArrayLike) -> None:  # noqa: B027 - optional hook, no-op by default
        """Tell the controller which input was really applied after the last ``step`` (default: ignored)."""

    @property
    def info(self) -> dict[str, float]:
        """Internals of the last step as a flat ``{name: value}`` dict (copied)."""
        return dict(self._info)

    @abstractmethod
    def get_state(self) -> dict[str, Any]:
        """Everything the following samples depend on, as plain JSON-serialisable data (a copy)."""

    @abstractmethod
    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore a state of :meth:`get_state`; :class:`ControllerStateError` (and no change) if it is invalid."""

    # helpers --------------------------------------------------------------------------------------
    def _vector(self, name: str, x: ArrayLike) -> np.ndarray:
        """A measured/reference vector of length N, finite."""
        try:
            v = np.array(x, dtype=float)
        except (TypeError, ValueError):
            raise ControllerInputError(f"{name} must be {self.n_loops} numbers, got {x!r}") from None
        if v.ndim != 1:
            v = v.reshape(-1)
        if v.size != self.n_loops:
            raise ControllerInputError(f"{name} must have {self.n_loops} values (one per loop), got {v.size}")
        # a finite sum means every value is finite (NaN and inf propagate); an overflowing sum is checked in full
        # (the sum of the N Python floats: cheaper than a NumPy reduction on a few values)
        if not (math.isfinite(sum(v.tolist())) or np.isfinite(v).all()):
            raise ControllerInputError(f"{name} must be finite, got {v.tolist()}")
        return v

    def _clip(self, u: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(u, self.u_min), self.u_max)


def as_loop_vector(name: str, value: Any, n: int) -> np.ndarray:
    """A per-loop setting as a length-n float vector: a scalar is broadcast, a sequence must have length n.

    Parameters
    ----------
    name : str
        The setting's name in the message.
    value : float or sequence of float
        The setting.
    n : int
        Loops.
    """
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ControllerSettingsError(f"{name} must be a number or {n} numbers, got {value!r}") from None
    if v.ndim == 0:
        v = np.full(n, float(v))
    v = v.reshape(-1)
    if v.size != n:
        raise ControllerSettingsError(f"{name} must have {n} values (one per loop), got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ControllerSettingsError(f"{name} must be finite, got {v.tolist()}")
    return v


@overload
def per_loop(value: Sequence[Any] | np.ndarray, name: str) -> tuple[float, ...]: ...


@overload
def per_loop(value: Any, name: str) -> tuple[float, ...] | float: ...


def per_loop(value: Any, name: str) -> tuple[float, ...] | float:
    """Normalise a per-loop setting in a dataclass ``__post_init__``: a finite scalar or tuple of floats.

    Parameters
    ----------
    value : float or sequence of float
        The setting as given.
    name : str
        The setting's name in the message.
    """
    if isinstance(value, str | bytes):
        raise ControllerSettingsError(f"{name} must be a number or a sequence of numbers, got {value!r}")
    if isinstance(value, Sequence | np.ndarray):
        try:
            out = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            raise ControllerSettingsError(f"{name} must be numbers, got {value!r}") from None
        if not out:
            raise ControllerSettingsError(f"{name} must not be empty")
        if not all(math.isfinite(v) for v in out):
            raise ControllerSettingsError(f"{name} must be finite, got {list(out)}")
        return out
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ControllerSettingsError(f"{name} must be a number or a sequence of numbers, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(x):
        raise ControllerSettingsError(f"{name} must be a finite number, got {value!r}")
    return x


def _values(v: tuple[float, ...] | float) -> tuple[float, ...]:
    return v if isinstance(v, tuple) else (v,)


def check_positive(name: str, value: tuple[float, ...] | float, strict: bool = True) -> None:
    """Every value > 0 (``strict``) or >= 0.

    Parameters
    ----------
    name : str
        The setting's name in the message.
    value : float or tuple of float
        The setting (one value, or one per loop).
    strict : bool
        > 0 (True) or >= 0 (False).
    """
    for x in _values(value):
        if (x <= 0) if strict else (x < 0):
            raise ControllerSettingsError(f"{name} must be {'> 0' if strict else '>= 0'}, got {value!r}")


def check_range(name: str, value: tuple[float, ...] | float, lo: float, hi: float) -> None:
    """Every value in [lo, hi].

    Parameters
    ----------
    name : str
        The setting's name in the message.
    value : float or tuple of float
        The setting (one value, or one per loop).
    lo, hi : float
        The bounds (inclusive).
    """
    for x in _values(value):
        if not lo <= x <= hi:
            raise ControllerSettingsError(f"{name} must be in [{lo:g}, {hi:g}], got {value!r}")


def settings_from_dict(cls: type[_S], data: Mapping[str, Any], where: str = "settings") -> _S:
    """Build a settings dataclass from a mapping, rejecting unknown keys (all listed) with the valid ones.

    Parameters
    ----------
    cls : type
        The settings dataclass.
    data : mapping
        Its fields by name (a scenario's ``[controllers.<kind>]`` table).
    where : str
        The table's name in the messages.
    """
    if not isinstance(data, Mapping):
        raise ControllerSettingsError(f"{where} must be a table of settings, got {data!r}")
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ControllerSettingsError(f"{where}: unknown setting(s) {unknown}; valid settings: {sorted(names)}")
    try:
        return cls(**data)
    except ControllerSettingsError as exc:
        raise ControllerSettingsError(f"{where}: {exc}") from None


# ---------------------------------------------------------------------------------------------------
# validation of saved states (used by every controller's set_state)
# ---------------------------------------------------------------------------------------------------
def state_entries(where: str, state: Any, kind: str, keys: Sequence[str]) -> Mapping[str, Any]:
    """``state`` is a mapping of exactly ``keys`` (plus ``kind``) whose ``kind`` is ``kind``.

    Parameters
    ----------
    where : str
        What is read (the state's entry), named in the message.
    state : mapping
        A saved state (``get_state()``).
    kind : str
        The controller kind it must be of.
    keys : sequence of str
        The entries it must have.
    """
    if not isinstance(state, Mapping):
        raise ControllerStateError(f"{where} must be a saved controller state (a table), got {type(state).__name__}")
    if state.get("kind") != kind:
        raise ControllerStateError(f"{where} is a state of {state.get('kind')!r}, this controller is {kind!r}")
    expected = {"kind", *keys}
    missing, unknown = sorted(expected - set(state)), sorted(str(k) for k in set(state) - expected)
    if missing or unknown:
        parts = [f"missing key(s) {missing}" if missing else "", f"unknown key(s) {unknown}" if unknown else ""]
        raise ControllerStateError(f"{where}: " + ", ".join(p for p in parts if p))
    return state


def state_number(where: str, value: Any) -> float:
    """A finite number of a saved state.

    Parameters
    ----------
    where : str
        What is read (the state's entry), named in the message.
    value : float
        The saved number.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ControllerStateError(f"{where} must be a number, got {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        raise ControllerStateError(f"{where} is {x!r}, expected a finite number")
    return x


@overload
def state_vector(
    where: str, value: Any, shape: int | tuple[int, ...], allow_none: Literal[False] = False
) -> np.ndarray: ...


@overload
def state_vector(where: str, value: Any, shape: int | tuple[int, ...], allow_none: bool) -> np.ndarray | None: ...


def state_vector(where: str, value: Any, shape: int | tuple[int, ...], allow_none: bool = False) -> np.ndarray | None:
    """A finite float array of the given shape from a saved state (nested lists); None if allowed.

    Parameters
    ----------
    where : str
        What is read (the state's entry), named in the message.
    value : list or None
        The saved array, as nested lists.
    shape : int or tuple of int
        Its shape.
    allow_none : bool
        None is a valid value.
    """
    if value is None and allow_none:
        return None
    shape = (shape,) if isinstance(shape, int) else tuple(shape)

    def check(v: Any, depth: int, path: str) -> None:
        if depth == len(shape):
            state_number(path, v)
            return
        if not isinstance(v, list | tuple) or len(v) != shape[depth]:
            got = f"{len(v)} values" if isinstance(v, list | tuple) else type(v).__name__
            raise ControllerStateError(f"{path} must be a list of {shape[depth]} values, got {got}")
        for k, x in enumerate(v):
            check(x, depth + 1, f"{path}[{k}]")

    check(value, 0, where)
    return np.array(value, dtype=float).reshape(shape)


def state_info(where: str, value: Any) -> dict[str, float]:
    """The ``info`` dict of a saved state: names -> numbers.

    Parameters
    ----------
    where : str
        What is read (the state's entry), named in the message.
    value : mapping
        The saved ``info``.
    """
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise ControllerStateError(f"{where} must map names to numbers")
    out = {}
    for k, v in value.items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ControllerStateError(f"{where}[{k!r}] must be a number, got {type(v).__name__}")
        out[k] = float(v)
    return out
