"""What a controller needs of the plant's linear design model, and a plain-numpy model that has exactly that.

The controllers are designed on a discrete-time linear model ``du -> dy`` of the well around an operating
point (deviations from ``beta_bar`` and ``q_bar``), sampled at ``te``, strictly proper (``y[k]`` is measured
before ``u[k]`` is applied, so a move at sample k shows first in ``y[k+1]``). :class:`DesignModel` is that
dependency as a protocol: the project's :class:`fmu_plant.linear.LinearModel` (numpy matrices; python-control
only for its ``ss`` view) satisfies it, and so does :class:`MatrixModel`, a frozen dataclass of numpy arrays that
can be written to and read from JSON exactly (:meth:`MatrixModel.to_dict`, :meth:`MatrixModel.from_dict`). The
controller FMUs ship a :class:`MatrixModel` as a resource, so the controllers run where python-control is not
installed (numpy, scipy and osqp are all they need).

:func:`step_response` is the one implementation of the unit-step response of such a model; both model
classes use it, so a :class:`MatrixModel` made from a :class:`~fmu_plant.linear.LinearModel` gives the same
step coefficients bit for bit, and every controller designed on it the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .exceptions import ControllerSettingsError

__all__ = ["MODEL_FORMAT", "DesignModel", "MatrixModel", "matrix_model", "step_response"]

#: ``format`` tag of the JSON form of a :class:`MatrixModel`.
MODEL_FORMAT = "waterflood-design-model/1"


@runtime_checkable
class DesignModel(Protocol):
    """The linear design model the controllers are built from (deviation variables, discrete, strictly proper).

    ``x[k+1] = A x[k] + B du[k]``, ``dy[k] = C x[k]`` with ``du = u - beta_bar`` (openings, fraction) and
    ``dy = y - q_bar`` (layer flows, m^3/h), sampled every ``te`` seconds.
    """

    @property
    def te(self) -> float:
        """Sampling period, s."""

    @property
    def beta_bar(self) -> np.ndarray:
        """Openings of the operating point, fraction, shape (N,)."""

    @property
    def q_bar(self) -> np.ndarray:
        """Layer flows at the operating point, m^3/h, shape (N,)."""

    @property
    def gain(self) -> np.ndarray:
        """Static gain ``G[j, i] = dq_j / du_i``, (m^3/h) per unit opening, shape (N, N)."""

    @property
    def A(self) -> np.ndarray:
        """State matrix of the discrete model, shape (n_x, n_x)."""

    @property
    def B(self) -> np.ndarray:
        """Input matrix, shape (n_x, N)."""

    @property
    def C(self) -> np.ndarray:
        """Output matrix, shape (N, n_x)."""

    @property
    def n_layers(self) -> int:
        """Number of loops N."""

    def step_coefficients(self, horizon: int) -> np.ndarray:
        """``a[i, j, n - 1]``: change of y_i (m^3/h) n samples after a unit step of u_j, n = 1..horizon."""


def step_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, horizon: int) -> np.ndarray:
    """Unit-step response of every input of ``x+ = A x + B u, y = C x`` from rest, ``horizon`` samples.

    Returns ``a`` of shape (N_out, N_in, horizon), ``a[i, j, n - 1]`` = output i, n samples after a unit step
    of input j (Eq. 16a's step coefficients). One propagation of all inputs at once per sample.

    Parameters
    ----------
    A, B, C : ndarray
        The state-space matrices.
    horizon : int
        Samples.
    """
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
    A, B, C = (np.asarray(M) for M in (A, B, C))
    n_u = B.shape[1]
    out = np.empty((C.shape[0], n_u, int(horizon)))
    x = np.zeros((A.shape[0], n_u))
    for k in range(int(horizon)):
        x = A @ x + B  # unit step on every input, one column each
        out[:, :, k] = C @ x
    return out


def _matrix(name: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """A finite float64 C-contiguous array of the given shape (None: any length)."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ControllerSettingsError(f"design model: {name} must be an array of numbers") from None
    if a.ndim != len(shape) or any(s is not None and a.shape[k] != s for k, s in enumerate(shape)):
        want = " x ".join("n" if s is None else str(s) for s in shape)
        raise ControllerSettingsError(f"design model: {name} must have shape ({want}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ControllerSettingsError(f"design model: {name} must be finite")
    return np.ascontiguousarray(a)


@dataclass(frozen=True)
class MatrixModel:
    """A :class:`DesignModel` held as plain numpy arrays (no python-control), e.g. read from a resource file."""

    te: float
    """Sampling period, s (> 0)."""
    beta_bar: np.ndarray
    """Openings of the operating point, fraction, shape (N,)."""
    q_bar: np.ndarray
    """Layer flows at the operating point, m^3/h, shape (N,)."""
    gain: np.ndarray
    """Static gain ``G[j, i] = dq_j / du_i``, (m^3/h) per unit opening, shape (N, N)."""
    A: np.ndarray
    """State matrix, shape (n_x, n_x)."""
    B: np.ndarray
    """Input matrix, shape (n_x, N)."""
    C: np.ndarray
    """Output matrix, shape (N, n_x)."""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        te = self.te
        if isinstance(te, bool) or not isinstance(te, int | float | np.floating) or not (math.isfinite(te) and te > 0):
            raise ControllerSettingsError(f"design model: te must be a finite number > 0 s, got {te!r}")
        object.__setattr__(self, "te", float(te))
        beta_bar = _matrix("beta_bar", self.beta_bar, (None,))
        n = beta_bar.size
        if n < 1:
            raise ControllerSettingsError("design model: beta_bar must have at least one opening")
        A = _matrix("A", self.A, (None, None))
        nx = A.shape[0]
        if A.shape != (nx, nx):
            raise ControllerSettingsError(f"design model: A must be square, got {A.shape}")
        for name, value in (
            ("beta_bar", beta_bar),
            ("q_bar", _matrix("q_bar", self.q_bar, (n,))),
            ("gain", _matrix("gain", self.gain, (n, n))),
            ("A", A),
            ("B", _matrix("B", self.B, (nx, n))),
            ("C", _matrix("C", self.C, (n, nx))),
        ):
            object.__setattr__(self, name, value)

    @property
    def n_layers(self) -> int:
        return int(self.beta_bar.size)

    def step_coefficients(self, horizon: int) -> np.ndarray:
        """Step coefficients of Eq. 16a (:func:`step_response`), the longest computed so far kept."""
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
        cached = self._cache.get("step")
        if cached is None or cached.shape[2] < horizon:
            cached = step_response(self.A, self.B, self.C, int(horizon))
            self._cache["step"] = cached
        return cached[:, :, :horizon].copy()

    # ------------------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (every float written with :func:`repr` reads back exactly)."""
        return {
            "format": MODEL_FORMAT,
            "te": self.te,
            "beta_bar": self.beta_bar.tolist(),
            "q_bar": self.q_bar.tolist(),
            "gain": self.gain.tolist(),
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MatrixModel:
        """The model of :meth:`to_dict`; unknown or missing keys are refused and listed."""
        if not isinstance(data, Mapping):
            raise ControllerSettingsError(f"design model must be a table, got {type(data).__name__}")
        keys = {"format", "te", "beta_bar", "q_bar", "gain", "A", "B", "C"}
        missing, unknown = sorted(keys - set(data)), sorted(str(k) for k in set(data) - keys)
        if missing or unknown:
            raise ControllerSettingsError(f"design model: missing key(s) {missing}, unknown key(s) {unknown}")
        if data["format"] != MODEL_FORMAT:
            raise ControllerSettingsError(f"design model: format {data['format']!r}, expected {MODEL_FORMAT!r}")
        return cls(**{k: data[k] for k in keys - {"format"}})

    def summary(self) -> str:
        """One line for a human: loops, te, states, operating point and static gain."""
        fmt = ", ".join
        return (
            f"{self.n_layers} loops, te = {self.te:g} s, {self.A.shape[0]} states; operating point "
            f"openings [{fmt(f'{v:.4g}' for v in self.beta_bar)}], flows [{fmt(f'{v:.4g}' for v in self.q_bar)}] "
            f"m3/h; static gain dq/du [{'; '.join(fmt(f'{v:.4g}' for v in row) for row in self.gain)}] "
            "(m3/h per unit opening)"
        )


def matrix_model(model: DesignModel) -> MatrixModel:
    """A :class:`MatrixModel` with the same numbers as any :class:`DesignModel` (e.g. a ``LinearModel``).

    Parameters
    ----------
    model : DesignModel
        Any design model.
    """
    if isinstance(model, MatrixModel):
        return model
    missing = [a for a in ("te", "beta_bar", "q_bar", "gain", "A", "B", "C") if not hasattr(model, a)]
    if missing:
        raise ControllerSettingsError(f"not a design model: it has no {', '.join(missing)}")
    return MatrixModel(
        te=float(model.te),
        beta_bar=np.asarray(model.beta_bar),
        q_bar=np.asarray(model.q_bar),
        gain=np.asarray(model.gain),
        A=np.asarray(model.A),
        B=np.asarray(model.B),
        C=np.asarray(model.C),
    )
