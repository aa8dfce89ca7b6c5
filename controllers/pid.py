"""N independent discrete PID loops (nozzle opening ``u_i`` -> layer flow ``y_i``) with anti-windup.

Position form of Åström & Hägglund, *Advanced PID Control* (ISA, 2006), ch. 13 ("Implementation"):
set-point weighting on the proportional part, derivative on the measurement through a first-order filter
``Td/N``, backward differences, and the integral updated *after* the output has been computed (so that the
anti-windup sees the saturated output). For loop ``i`` at sample ``k`` (all quantities per loop)::

    P_k = Kp (b r_k - y_k)
    D_k = Td/(Td + N te) D_{k-1} - Kp Td N/(Td + N te) (y_k - y_{k-1})
    v_k = I_k + P_k + D_k,            u_k = clip(v_k, u_min, u_max)
    I_{k+1} = I_k + Kp te/Ti (r_k - y_k) + te/Tt (u_k - v_k)        (back-calculation)

Units: flows and set-points in m^3/h, openings as a fraction 0..1, so ``Kp`` is in (unit opening) per
(m^3/h); the settings give it in percent of full opening per m^3/h (``kp_pct``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .base import (
    Controller,
    as_loop_vector,
    check_positive,
    check_range,
    per_loop,
    settings_from_dict,
    state_entries,
    state_info,
    state_vector,
)
from .exceptions import ControllerInputError, ControllerSettingsError
from .paper import PAPER_PID

if TYPE_CHECKING:  # python-control is needed only for the linear analysis helpers, not to run the PID
    import control
    from numpy.typing import ArrayLike

__all__ = ["ANTI_WINDUP_MODES", "PID", "PIDSettings"]

#: valid values of :attr:`PIDSettings.anti_windup`
ANTI_WINDUP_MODES = ("back-calculation", "conditional", "none")


def _is_inf(x: Any) -> bool:
    return isinstance(x, float | int | np.floating) and not isinstance(x, bool) and x == math.inf


def _per_loop_inf(value: Any, name: str) -> tuple[float, ...] | float:
    """:func:`per_loop`, but ``+inf`` is allowed (``ti_s = inf``: no integral action)."""
    if isinstance(value, Sequence | np.ndarray) and not isinstance(value, str | bytes):
        out = per_loop([1.0 if _is_inf(x) else x for x in value], name)
        return tuple(math.inf if _is_inf(x) else o for x, o in zip(value, out, strict=True))
    return math.inf if _is_inf(value) else per_loop(value, name)


def _loop_vector_inf(name: str, value: Any, n: int) -> np.ndarray:
    """:func:`as_loop_vector`, but ``+inf`` entries are kept."""
    raw = np.array(value, dtype=float)
    finite = as_loop_vector(name, np.where(np.isposinf(raw), 1.0, raw), n)
    return np.where(np.isposinf(np.broadcast_to(raw, finite.shape)), math.inf, finite)


@dataclass(frozen=True)
class PIDSettings:
    """Tuning of the N PID loops. Per-loop fields take a scalar (same for every loop) or one value per loop."""

    kp_pct: tuple[float, ...] | float = PAPER_PID["kp_pct"]
    """Proportional gain Kp, % of full opening per m^3/h of flow error (> 0). The paper's Table 3 read in
    percent: the paper gives no unit, and read per unit opening these gains make every loop unstable."""
    ti_s: tuple[float, ...] | float = PAPER_PID["ti_s"]
    """Integral time Ti, s (> 0; ``math.inf`` = no integral action)."""
    td_s: tuple[float, ...] | float = PAPER_PID["td_s"]
    """Derivative time Td, s (>= 0; 0 = no derivative action)."""
    derivative_filter: tuple[float, ...] | float = 10.0
    """N, dimensionless (> 0): the derivative is filtered with the time constant Td/N, s."""
    setpoint_weight: tuple[float, ...] | float = 1.0
    """b, dimensionless, in [0, 1]: weight of the set-point in the proportional part (0: no proportional kick
    on set-point steps)."""
    anti_windup: str = "back-calculation"
    """Integrator anti-windup: "back-calculation" (tracking with time constant Tt), "conditional" (integrate
    only while the output is inside the limits or the error drives it back inside) or "none"."""
    tracking_time_s: tuple[float, ...] | float | None = None
    """Tracking time Tt of the back-calculation, s (> 0). None: Åström-Hägglund rule Tt = sqrt(Ti Td) if
    Td > 0 else Ti, never below the sampling period te. An explicit Tt < te/2 makes the tracking diverge."""
    u_min: tuple[float, ...] | float = 0.0
    """Lower limit of the opening, fraction in [0, 1]."""
    u_max: tuple[float, ...] | float = 1.0
    """Upper limit of the opening, fraction in [0, 1], > u_min."""

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        for name in ("kp_pct", "td_s", "derivative_filter", "setpoint_weight", "u_min", "u_max"):
            put(name, per_loop(getattr(self, name), name))
        put("ti_s", _per_loop_inf(self.ti_s, "ti_s"))
        check_positive("kp_pct", self.kp_pct)
        check_positive("ti_s", self.ti_s)
        check_positive("td_s", self.td_s, strict=False)
        check_positive("derivative_filter", self.derivative_filter)
        check_range("setpoint_weight", self.setpoint_weight, 0.0, 1.0)
        if not isinstance(self.anti_windup, str) or self.anti_windup not in ANTI_WINDUP_MODES:
            raise ControllerSettingsError(
                f"anti_windup must be one of {list(ANTI_WINDUP_MODES)}, got {self.anti_windup!r}"
            )
        if self.tracking_time_s is not None:
            put("tracking_time_s", per_loop(self.tracking_time_s, "tracking_time_s"))
            check_positive("tracking_time_s", self.tracking_time_s)
        check_range("u_min", self.u_min, 0.0, 1.0)
        check_range("u_max", self.u_max, 0.0, 1.0)
        lo, hi = np.array(self.u_min), np.array(self.u_max)
        if (lo.size == 1 or hi.size == 1 or lo.size == hi.size) and np.any(lo >= hi):
            raise ControllerSettingsError(
                f"u_min must be < u_max for every loop, got u_min={self.u_min!r}, u_max={self.u_max!r}"
            )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "pid") -> PIDSettings:
        """Settings from a table (e.g. a TOML section); unknown keys are rejected and listed.

        Parameters
        ----------
        data : mapping
            ``{setting name: value}``; lists are stored as tuples.
        where : str
            Name of the table, prefixed to error messages.
        """
        return settings_from_dict(cls, data, where=where)


class PID(Controller):
    """N independent PID loops ``u_i = PID_i(r_i, y_i)``, vectorised over the loops.

    Parameters
    ----------
    settings : PIDSettings
        Tuning; per-loop values must have ``n_loops`` entries.
    n_loops : int
        Number of loops N.
    te : float
        Sampling period, s.

    Notes
    -----
    The PID has no model and does not track an externally applied input: :meth:`observe_applied` is the
    base-class no-op. Anti-windup uses the controller's own clipped output ``u``.
    ``info`` after a step holds, per loop ``i`` (1-based): ``p[i]``, ``i[i]`` (integral used in this sample,
    before its update), ``d[i]``, ``v[i]`` (unsaturated output) and ``sat[i]`` (1.0 if clipped).
    """

    kind = "pid"

    def __init__(self, settings: PIDSettings, n_loops: int, te: float) -> None:
        if not isinstance(settings, PIDSettings):
            raise ControllerSettingsError(f"settings must be a PIDSettings, got {type(settings).__name__}")
        super().__init__(n_loops, te, np.asarray(settings.u_min), np.asarray(settings.u_max))
        n, te = self.n_loops, self.te
        self.settings = settings
        self.u_min = as_loop_vector("u_min", settings.u_min, n)
        self.u_max = as_loop_vector("u_max", settings.u_max, n)
        if np.any(self.u_min >= self.u_max):
            raise ControllerSettingsError(
                f"u_min must be < u_max for every loop, got {self.u_min.tolist()}, {self.u_max.tolist()}"
            )
        self.kp = as_loop_vector("kp_pct", settings.kp_pct, n) / 100.0  # per unit opening per m^3/h
        self.ti = _loop_vector_inf("ti_s", settings.ti_s, n)
        self.td = as_loop_vector("td_s", settings.td_s, n)
        self.nf = as_loop_vector("derivative_filter", settings.derivative_filter, n)
        self.b = as_loop_vector("setpoint_weight", settings.setpoint_weight, n)
        if settings.tracking_time_s is None:
            # Åström & Hägglund (2006), integrator windup: Tt = sqrt(Ti Td) with derivative action, else Tt = Ti
            with np.errstate(invalid="ignore"):
                tt = np.where(self.td > 0, np.sqrt(self.ti * self.td), self.ti)
            self.tt = np.maximum(tt, te)
        else:
            self.tt = as_loop_vector("tracking_time_s", settings.tracking_time_s, n)
        # coefficients of the discrete laws (backward differences)
        self.ki = self.kp * te / self.ti  # integral gain per sample; 0 when Ti = inf
        self.kt = np.where(np.isfinite(self.ti), te / self.tt, 0.0)  # no integrator, nothing to wind up
        self.ad = self.td / (self.td + self.nf * te)  # derivative filter pole
        self.bd = self.kp * self.td * self.nf / (self.td + self.nf * te)  # derivative gain
        self._mode = ANTI_WINDUP_MODES.index(settings.anti_windup)
        #: names of the ``info`` entries, in this order
        self._info_keys = tuple(f"{name}[{k + 1}]" for k in range(n) for name in ("p", "i", "d", "v", "sat"))
        self._i: np.ndarray | None = None
        self._d = np.zeros(n)
        self._y_prev = np.zeros(n)

    def reset(self, u0: ArrayLike, y0: ArrayLike) -> None:
        """Bumpless start from the applied openings ``u0`` (fraction) and the measured flows ``y0`` (m^3/h).

        The integral is set so that with ``r = y0`` the first output is ``u0`` (clipped to the limits):
        ``I = u0 - Kp (b - 1) y0``; the derivative state is zeroed and ``y0`` is the previous measurement.
        """
        u0v = self._clip(self._vector("u0", u0))
        y0v = self._vector("y0", y0)
        self._i = u0v - self.kp * (self.b - 1.0) * y0v
        self._d = np.zeros(self.n_loops)
        self._y_prev = y0v.copy()
        self._info = {}

    def step(self, t: float, y: ArrayLike, r: ArrayLike) -> np.ndarray:  # noqa: ARG002 - the Controller interface
        """One sample: measured flows ``y`` and set-points ``r`` (m^3/h) -> openings ``u`` (fraction).

        Parameters
        ----------
        t : float
            Time of the sample, s (unused: the PID is time-invariant at the fixed period ``te``).
        y, r : sequence of float
            Measured flows and set-points, m^3/h, one per loop.

        Returns
        -------
        numpy.ndarray
            Openings, inside ``[u_min, u_max]``.
        """
        if self._i is None:
            raise ControllerInputError("PID.step called before reset(u0, y0)")
        return self._step(self._vector("y", y), self._vector("r", r))

    def _step(self, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """:meth:`step` with ``y`` and ``r`` already checked (float vectors of N finite values)."""
        if self._i is None:
            raise ControllerInputError("PID.step called before reset(u0, y0)")
        e = r - y
        p = self.kp * (self.b * r - y)
        # filtered derivative of -y, backward difference (A&H 2006 ch. 13)
        d = self.ad * self._d - self.bd * (y - self._y_prev)
        i = self._i
        v = i + p + d
        u = np.minimum(np.maximum(v, self.u_min), self.u_max)
        mode = self._mode
        if mode == 0:  # back-calculation: tracking of the saturated output (A&H 2006)
            self._i = i + self.ki * e + self.kt * (u - v)
        elif mode == 1:  # conditional: integrate only if inside the limits or if e drives v back inside
            ok = ((v >= self.u_min) & (v <= self.u_max)) | ((v > self.u_max) & (e < 0)) | ((v < self.u_min) & (e > 0))
            self._i = i + np.where(ok, self.ki * e, 0.0)
        else:
            self._i = i + self.ki * e
        self._d = d
        self._y_prev = y
        per_loop = np.empty((self.n_loops, 5))
        per_loop[:, 0] = p
        per_loop[:, 1] = i
        per_loop[:, 2] = d
        per_loop[:, 3] = v
        per_loop[:, 4] = u != v  # sat: 1.0 if clipped
        self._info = dict(zip(self._info_keys, per_loop.reshape(-1).tolist(), strict=True))
        return u

    def get_state(self) -> dict[str, Any]:
        """Integrals (None before :meth:`reset`), filtered derivatives, previous measurements and ``info``."""
        return {
            "kind": self.kind,
            "i": None if self._i is None else self._i.tolist(),
            "d": self._d.tolist(),
            "y_prev": self._y_prev.tolist(),
            "info": dict(self._info),
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`get_state` (validated completely first; nothing changes if it is invalid)."""
        n = self.n_loops
        st = state_entries("PID state", state, self.kind, ("i", "d", "y_prev", "info"))
        i = state_vector("PID state i", st["i"], n, allow_none=True)
        d = state_vector("PID state d", st["d"], n)
        y_prev = state_vector("PID state y_prev", st["y_prev"], n)
        info = state_info("PID state info", st["info"])
        self._i, self._d, self._y_prev, self._info = i, d, y_prev, info

    def state_space(self) -> control.StateSpace:
        """Linear (unsaturated) law of all N loops as one discrete state space, ``dt = te`` (python-control).

        The matrices of :meth:`state_matrices`, see there.
        """
        import control

        return control.ss(*self.state_matrices(), self.te)

    def state_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Linear (unsaturated) law of all N loops as discrete state-space matrices ``(A, B, C, D)``, ``dt = te``.

        Inputs ``[r_1 .. r_N, y_1 .. y_N]`` (m^3/h), outputs the unsaturated openings ``v_1 .. v_N`` (fraction).
        From the law in the module docstring without saturation (so without the anti-windup term)::

            v_k     = I_k + Kp b r_k - Kp y_k + D_k,   D_k = ad D_{k-1} - bd (y_k - y_{k-1})
            I_{k+1} = I_k + ki (r_k - y_k)

        States per loop, in this order: ``I_k`` if the loop integrates (``ki != 0``), then ``D_{k-1}`` and
        ``y_{k-1}`` if it has derivative action (``bd != 0``); a loop without either has no state. The law has
        direct feed-through (``D`` matrix: ``Kp b`` from r, ``-(Kp + bd)`` from y). Used to build the closed
        inner loop of the cascade and the fusion's generalized system (:mod:`controllers.structures`).
        """
        n = self.n_loops
        rows: list[tuple[int, str]] = []  # (loop, "I" | "D" | "y")
        for i in range(n):
            if self.ki[i] != 0.0:
                rows.append((i, "I"))
            if self.bd[i] != 0.0:
                rows += [(i, "D"), (i, "y")]
        ns = len(rows)
        idx = {key: k for k, key in enumerate(rows)}
        A = np.zeros((ns, ns))
        B = np.zeros((ns, 2 * n))
        C = np.zeros((n, ns))
        D = np.zeros((n, 2 * n))
        for i in range(n):
            kp, b, ki, ad, bd = (float(x[i]) for x in (self.kp, self.b, self.ki, self.ad, self.bd))
            D[i, i], D[i, n + i] = kp * b, -(kp + bd)
            if (i, "I") in idx:
                s = idx[(i, "I")]
                A[s, s] = 1.0
                B[s, i], B[s, n + i] = ki, -ki
                C[i, s] = 1.0
            if (i, "D") in idx:
                sd, sy = idx[(i, "D")], idx[(i, "y")]
                A[sd, sd], A[sd, sy] = ad, bd  # D_k = ad D_{k-1} + bd y_{k-1} - bd y_k
                B[sd, n + i] = -bd
                B[sy, n + i] = 1.0
                C[i, sd], C[i, sy] = ad, bd
        return A, B, C, D

    def transfer_functions(self, loop: int) -> tuple[control.TransferFunction, control.TransferFunction]:
        """Linear (unsaturated) law of one loop as ``u = C_r(z) r - C_y(z) y``, discrete with ``dt = te``.

        Parameters
        ----------
        loop : int
            0-based loop index.

        Returns
        -------
        (C_r, C_y) : tuple of control.TransferFunction
            ``C_r = Kp b + ki/(z - 1)`` and ``C_y = Kp + ki/(z - 1) + bd (z - 1)/(z - ad)``, with
            ``ki = Kp te/Ti`` (the integral used at sample k sums the errors up to k - 1), ``ad`` and ``bd`` the
            derivative filter pole and gain; in (unit opening) per (m^3/h).
        """
        import control

        if isinstance(loop, bool) or not isinstance(loop, int | np.integer) or not 0 <= loop < self.n_loops:
            raise ControllerInputError(f"loop must be an integer in [0, {self.n_loops - 1}], got {loop!r}")
        kp, b, ki, ad, bd = (float(x[loop]) for x in (self.kp, self.b, self.ki, self.ad, self.bd))
        P = np.polynomial.Polynomial
        z1 = P([-1.0, 1.0])  # z - 1
        # C_r
        num_r, den_r = (P([kp * b]) * z1 + ki, z1) if ki != 0.0 else (P([kp * b]), P([1.0]))
        # C_y = Kp + ki/(z-1) + bd (z-1)/(z-ad)
        num_y, den_y = P([kp]), P([1.0])
        if ki != 0.0:
            num_y, den_y = num_y * z1 + ki * den_y, den_y * z1
        if bd != 0.0:
            zd = P([-ad, 1.0])
            num_y, den_y = num_y * zd + bd * z1 * den_y, den_y * zd

        def tf(num: np.polynomial.Polynomial, den: np.polynomial.Polynomial) -> control.TransferFunction:
            return control.tf(num.coef[::-1].tolist(), den.coef[::-1].tolist(), self.te)

        return tf(num_r, den_r), tf(num_y, den_y)
