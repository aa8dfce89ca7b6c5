"""The FMI variables of the controller FMUs: names, types, units, ranges, and how they map to the settings.

This table is the one description of a controller FMU's interface (no pythonfmu import): the slave
(:mod:`controllers.fmu_slave`) registers it, the builder (:mod:`controllers.fmu_build`) writes units, ranges and
the ModelStructure from it, and a master looks names up in it (:func:`variable_table`). It ships inside every
controller FMU.

Names
-----
* inputs ``y[i]`` (measured layer flow, m3/h) and ``r[i]`` (set-point, m3/h), ``i = 1..N``;
* output ``u[i]`` (opening command, fraction 0..1), ``samples`` (control samples taken so far), and the
  internals of the last sample: ``pid.p[i]``, ``pid.i[i]``, ``pid.d[i]``, ``pid.v[i]``, ``pid.sat[i]`` (PID),
  ``mpc.u_m[i]``, ``mpc.err[i]``, ``mpc.y_next[i]``, ``mpc.y_end[i]``, ``mpc.du_cf[i]``, ``mpc.qp_status``,
  ``mpc.qp_iter``, ``mpc.qp_fallback``, ``mpc.qp_active`` (MPC), and for the cascade and the fusion also
  ``u_m[i]`` (the MPC's opening), ``r_c[i]`` (inner set-point), ``u_c[i]`` (cascade-branch opening);
* a parameter per setting, named ``part.setting`` (``part.setting[i]`` for a per-loop one), exactly the
  scenario file's ``[controllers.part]`` keys: ``pid.kp_pct[1]``, ``mpc.prediction_horizon``,
  ``fusion.weights[2]``, ... (:data:`SETTINGS`); and ``u_start[i]`` (openings the controller starts from) and
  ``sample_tolerance``; ``te`` (the sampling period of the design model) is a calculated parameter.

Settings that are not numbers are Integer parameters whose value is the index of the choice (``pid.anti_windup``
0 back-calculation, 1 conditional, 2 none; ...). ``None`` settings have a value that means "off" or "automatic":
``mpc.y_min[i] = -INF`` / ``mpc.y_max[i] = INF`` (no soft limit), ``mpc.total_flow_min = -INF`` /
``mpc.total_flow_max = INF`` (none), ``mpc.model_horizon = 0`` (automatic), ``pid.tracking_time_s[i] = 0``
(the Astrom-Hagglund rule), ``cascade.inner_reference = 0`` (the end of the horizon); ``pid.ti_s[i] = INF`` is
"no integral action" and ``mpc.du_max[i] = INF`` "no rate limit".

Infinity as a finite value (:data:`FMI_INF`): the FMUs' start values and the SSP/OSP parameter values are
finite (several FMI masters reject ``INF``), so where a setting is infinite they carry ``FMI_INF = 1e300`` (or
``-FMI_INF``), and the FMU reads every value at or beyond +-1e300 as +-INF: ``mpc.y_max[i] = 1e300`` is "no soft
upper limit" exactly as ``INF`` is, ``pid.ti_s[i] = 1e300`` "no integral action". ``INF`` set by a master is
still accepted with the same meaning. No layer flow, time or rate of this project comes near 1e300.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .cascade import CASCADE_STRUCTURES, CascadeSettings
from .config import ControllerConfig
from .decoupler import DECOUPLERS
from .exceptions import ControllerSettingsError
from .fusion import FUSION_STRUCTURES, FusionSettings
from .mpc import MPCSettings
from .pid import ANTI_WINDUP_MODES, PIDSettings
from .registry import KINDS
from .structures import MODEL_FORMS, SETPOINT_MAPS

__all__ = [
    "FMI_INF",
    "FMU_KINDS",
    "MAX_SAMPLES_PER_STEP",
    "MODEL_IDENTIFIERS",
    "PARTS",
    "SETTINGS",
    "Range",
    "Setting",
    "VarSpec",
    "check_table_covers_settings",
    "config_from_values",
    "initial_dependencies",
    "markdown_table",
    "output_values",
    "setting_values",
    "variable_table",
]

#: the controller kinds that are exported as FMUs, and each one's FMI model identifier (and FMU file stem):
#: every kind of the registry (:data:`controllers.registry.KINDS`)
MODEL_IDENTIFIERS: dict[str, str] = {k.name: k.model_identifier for k in KINDS.values()}
FMU_KINDS: tuple[str, ...] = tuple(MODEL_IDENTIFIERS)

#: which settings tables each controller uses (the cascade's and the fusion's PID and MPC are their branches)
PARTS: dict[str, tuple[str, ...]] = {k.name: k.parts for k in KINDS.values()}

#: The most control samples one fmi2DoStep runs (a longer step is answered with fmi2Discard naming the limit):
#: at about 0.1-1 ms per MPC sample this keeps one call below about ten seconds.
MAX_SAMPLES_PER_STEP = 10_000

#: The finite value that stands for infinity in start values and parameter files: a value at or beyond +-FMI_INF
#: is read as +-INF (see the module docstring).
FMI_INF = 1.0e300

_FLOW_MAX = 1.0e4  # m3/h: far above any layer flow of a water-injection well; a bound for FMI tools


@dataclass(frozen=True)
class Range:
    """Allowed values ``[lo, hi]`` (``lo_open``/``hi_open``: that end excluded); an infinite end is a value.

    Parameters
    ----------
    lo : float
        Lower end, in the unit of the variable the range belongs to (``-inf``: no lower bound).
    hi : float
        Upper end, in the same unit (``inf``: no upper bound).
    lo_open : bool, optional
        True: ``lo`` itself is excluded (``(lo, hi]``).
    hi_open : bool, optional
        True: ``hi`` itself is excluded (``[lo, hi)``).
    """

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False

    def violation(self, name: str, x: float, unit: str = "") -> str:
        """'' if ``x`` is allowed, else a message naming ``name`` and the range."""
        ok_lo = x > self.lo if self.lo_open else x >= self.lo
        ok_hi = x < self.hi if self.hi_open else x <= self.hi
        if ok_lo and ok_hi and not math.isnan(x):
            return ""
        u = f" {unit}" if unit not in ("", "1") else ""
        return f"{name}: must be in {self.interval}{u}, got {x!r}"

    @property
    def interval(self) -> str:
        def fmt(v: float) -> str:
            return "INF" if v == math.inf else "-INF" if v == -math.inf else f"{v:g}"

        return f"{'(' if self.lo_open else '['}{fmt(self.lo)}, {fmt(self.hi)}{')' if self.hi_open else ']'}"


@dataclass(frozen=True)
class Setting:
    """One controller setting as an FMU parameter (one per loop if ``per_loop``).

    Parameters
    ----------
    unit : str
        FMI unit of the parameter ("1", "s", "m3/h", "%/(m3/h)", "1/(m3/h)2"; "" for an Integer).
    description : str
        The parameter's description in ``modelDescription.xml``.
    range : Range
        Values the parameter accepts, in ``unit``.
    per_loop : bool, optional
        True: one parameter per loop, ``<part>.<field>[i]``; False: one for the whole controller.
    """

    part: str
    """Settings table: "pid", "mpc", "cascade", "fusion"."""
    field: str
    """Field of the table's settings dataclass (the scenario key)."""
    type: str
    """"Real" or "Integer"."""
    unit: str
    description: str
    range: Range
    per_loop: bool = False
    choices: tuple[str, ...] = ()
    """Integer settings that are a choice: value k means ``choices[k]``."""
    off: float | None = None
    """The value that stands for the setting ``None`` (off / automatic)."""


def _r(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> Range:
    return Range(float(lo), float(hi), lo_open, hi_open)


_INF = math.inf
#: every setting of every part, in the order of the settings dataclasses
SETTINGS: tuple[Setting, ...] = (
    # --- PID (controllers.pid.PIDSettings) ------------------------------------------------------------
    Setting("pid", "kp_pct", "Real", "%/(m3/h)", "proportional gain Kp, % of full opening per m3/h",
            _r(0, 1e4, lo_open=True), True),
    Setting("pid", "ti_s", "Real", "s", "integral time Ti (INF or >= 1e300: no integral action)",
            _r(0, _INF, lo_open=True), True),
    Setting("pid", "td_s", "Real", "s", "derivative time Td (0: no derivative action)", _r(0, 1e6), True),
    Setting("pid", "derivative_filter", "Real", "1", "derivative filter N (time constant Td/N)",
            _r(0, 1e6, lo_open=True), True),
    Setting("pid", "setpoint_weight", "Real", "1", "set-point weight b of the proportional part", _r(0, 1), True),
    Setting("pid", "anti_windup", "Integer", "", "anti-windup: 0 back-calculation, 1 conditional, 2 none",
            _r(0, len(ANTI_WINDUP_MODES) - 1), choices=ANTI_WINDUP_MODES),
    Setting("pid", "tracking_time_s", "Real", "s", "back-calculation tracking time Tt (0 in every loop: the "
            "Astrom-Hagglund rule sqrt(Ti Td), or Ti, at least te)", _r(0, 1e9), True, off=0.0),
    Setting("pid", "u_min", "Real", "1", "lower opening limit of the PID, fraction", _r(0, 1), True),
    Setting("pid", "u_max", "Real", "1", "upper opening limit of the PID, fraction", _r(0, 1), True),
    # --- MPC (controllers.mpc.MPCSettings, Table 2) ---------------------------------------------------
    Setting("mpc", "prediction_horizon", "Integer", "", "prediction horizon P, samples", _r(1, 2000)),
    Setting("mpc", "control_horizon", "Integer", "", "control horizon M, samples (<= P)", _r(1, 2000)),
    Setting("mpc", "q_weight", "Real", "1/(m3/h)2", "error weight Q_i", _r(0, 1e12), True),
    Setting("mpc", "r_weight", "Real", "1", "move weight R_j, per (unit opening)^2", _r(0, 1e12), True),
    Setting("mpc", "correction", "Real", "1", "correction coefficient h_i of Eq. 18", _r(0, 1), True),
    Setting("mpc", "model_horizon", "Integer", "", "step-response model length, samples (0: until settled)",
            _r(0, 2000), off=0),
    Setting("mpc", "u_min", "Real", "1", "lower opening bound (hard), fraction", _r(0, 1), True),
    Setting("mpc", "u_max", "Real", "1", "upper opening bound (hard), fraction", _r(0, 1), True),
    Setting("mpc", "du_max", "Real", "1", "opening-rate bound (hard), fraction per sample (INF or >= 1e300: none)",
            _r(0, _INF, lo_open=True), True),
    Setting("mpc", "y_min", "Real", "m3/h", "soft lower layer-flow limit (-INF or <= -1e300: none)",
            _r(-_INF, _FLOW_MAX), True, off=-_INF),
    Setting("mpc", "y_max", "Real", "m3/h", "soft upper layer-flow limit (INF or >= 1e300: none)", _r(0, _INF), True,
            off=_INF),
    Setting("mpc", "total_flow_min", "Real", "m3/h", "soft lower whole-well flow limit (-INF or <= -1e300: none)",
            _r(-_INF, 10 * _FLOW_MAX), off=-_INF),
    Setting("mpc", "total_flow_max", "Real", "m3/h", "soft upper whole-well flow limit (INF or >= 1e300: none)",
            _r(0, _INF), off=_INF),
    Setting("mpc", "soft_weight", "Real", "1/(m3/h)2", "penalty of a soft-limit violation", _r(0, 1e12, lo_open=True)),
    Setting("mpc", "solver", "Integer", "", "0 OSQP (the constrained QP), 1 closed form (Eq. 16b, no constraint)",
            _r(0, 1), choices=("osqp", "closed-form")),
    Setting("mpc", "eps_abs", "Real", "1", "OSQP absolute tolerance", _r(0, 1, lo_open=True)),
    Setting("mpc", "eps_rel", "Real", "1", "OSQP relative tolerance", _r(0, 1, lo_open=True)),
    Setting("mpc", "eps_active", "Real", "1", "OSQP tolerance when a limit is active", _r(0, 1, lo_open=True)),
    Setting("mpc", "max_iter", "Integer", "", "OSQP iteration limit per solve", _r(1, 10_000_000)),
    # --- cascade (controllers.cascade.CascadeSettings) ------------------------------------------------
    Setting("cascade", "structure", "Integer", "", "0 paper (MPC on the closed inner loop), 1 planned_output",
            _r(0, len(CASCADE_STRUCTURES) - 1), choices=CASCADE_STRUCTURES),
    Setting("cascade", "inner_reference", "Integer", "", "planned_output only: inner set-point y~(k+n), n >= 1 "
            "(0: the end of the horizon, n = P)", _r(0, 2000), off=0),
    Setting("cascade", "decoupler", "Integer", "", "decoupler of the inner loops: 0 static (Eq. 20 at steady "
            "state), 1 none, 2 state_feedback (Eq. 20, paper structures)", _r(0, len(DECOUPLERS) - 1),
            choices=DECOUPLERS),
    Setting("cascade", "setpoint_map", "Integer", "", "paper structures: r_c = q_bar + S (u_M - beta_bar) with "
            "0 S = G (full), 1 S = diag(G)", _r(0, len(SETPOINT_MAPS) - 1), choices=SETPOINT_MAPS),
    # --- fusion (controllers.fusion.FusionSettings) ---------------------------------------------------
    Setting("fusion", "weights", "Real", "1", "cascade weight w_i of Eq. 22 (1 - w_i: the direct MPC branch)",
            _r(0, 1), True),
    Setting("fusion", "structure", "Integer", "", "0 paper (one MPC on the generalized system), 1 blend, "
            "2 literal (Eq. 23b as printed)", _r(0, len(FUSION_STRUCTURES) - 1), choices=FUSION_STRUCTURES),
    Setting("fusion", "generalized_model", "Integer", "", "paper structure: design model 0 closed-loop, "
            "1 superposition (Eq. 23b)", _r(0, len(MODEL_FORMS) - 1), choices=MODEL_FORMS),
    Setting("fusion", "overshoot_tolerance", "Real", "1", "overshoot counted as none by the weight analysis "
            "(fraction of the step; recorded, the FMU runs with the weights given)", _r(0, 1, hi_open=True)),
)  # fmt: skip

_SETTINGS_CLASSES: dict[str, type[PIDSettings | MPCSettings | CascadeSettings | FusionSettings]] = {
    "pid": PIDSettings,
    "mpc": MPCSettings,
    "cascade": CascadeSettings,
    "fusion": FusionSettings,
}
_UNITS = {"1", "m3/h", "s", "%/(m3/h)", "1/(m3/h)2", ""}


@dataclass(frozen=True)
class VarSpec:
    """One FMI variable of a controller FMU.

    Parameters
    ----------
    name : str
        FMI variable name (``"y[1]"``, ``"mpc.q_weight[2]"``, ``"samples"``).
    description : str
        The variable's description in ``modelDescription.xml``.
    setting : Setting or None, optional
        The controller setting a parameter stands for; None for inputs, outputs and other parameters.
    """

    name: str
    kind: str
    """"input", "output", "parameter" or "calculatedParameter"."""
    type: str
    """"Real" or "Integer"."""
    unit: str
    """Unit of a Real ('' for Integer variables, which carry none in FMI 2.0)."""
    description: str
    range: Range | None = None
    """Values accepted (inputs, parameters) or guaranteed (some outputs); None: none stated."""
    setting: Setting | None = None
    index: int | None = None
    """0-based loop of a per-loop variable."""
    key: str = ""
    """Outputs: the ``info`` key of the in-process controller whose value the output is ('' for ``u``)."""


def _loop_outputs(prefix: str, names: Sequence[tuple[str, str, str]], n: int, info_prefix: str) -> list[VarSpec]:
    out = []
    for base, unit, desc in names:
        out += [
            VarSpec(f"{prefix}{base}[{i + 1}]", "output", "Real", unit, f"{desc}, loop {i + 1}",
                    key=f"{info_prefix}{base}[{i + 1}]", index=i)
            for i in range(n)
        ]  # fmt: skip
    return out


_PID_OUT = (
    ("p", "1", "PID proportional part"),
    ("i", "1", "PID integral used in this sample"),
    ("d", "1", "PID derivative part"),
    ("v", "1", "PID unsaturated output"),
    ("sat", "1", "1 if the PID output was clipped"),
)
_MPC_LOOP_OUT = (
    ("u_m", "1", "the MPC's own opening u_M"),
    ("err", "m3/h", "MPC prediction error e(k), Eq. 18"),
    ("y_next", "m3/h", "MPC planned flow y~(k+1)"),
    ("y_end", "m3/h", "MPC planned flow y~(k+P)"),
    ("du_cf", "1", "MPC unconstrained first move (Eq. 16b)"),
)
_MPC_OUT = (
    ("qp_status", "OSQP status value of the last solve (1 solved, 2 inaccurate, < 0 not solved; 0: closed form)"),
    ("qp_iter", "OSQP iterations of the last solve"),
    ("qp_fallback", "1 if the QP was not solved and the safe move (closed form clipped into the bounds) was applied"),
    ("qp_active", "1 if a limit was active (the unconstrained optimum violates one)"),
)


#: The MPC FMU's largest problem: at most MAX_PREDICTED_OUTPUTS predicted outputs (P x loops: the dynamic
#: matrix's rows) and MAX_QP_MOVES moves (M x loops: the QP's variables). The cost of exitInitializationMode
#: (the design) and of a doStep (one QP) grows with (M n)^2 (P n) and the memory with (P n) (M n); measured on
#: this project's 3-loop MPC FMU (python benchmarks/bench_mpc_fmu_horizon.py --sizes 400,2000x200,500):
#: P = M = 400: 1.3 s and 1.3 s, 203 MB; P = 2000, M = 200: 0.9 s and 0.3 s, 197 MB; P = M = 500: 2.9 s, 282 MB;
#: the former declared maximum P = M = 2000 took 251 s and 3.4 GB. So the declared maxima of
#: ``mpc.prediction_horizon`` and ``mpc.control_horizon`` are 6000 / n and 600 / n (at most 2000): 2000 and 200
#: for 3 loops, 93 and 9 for 64; a design within them takes about a second and 200 MB.
MAX_PREDICTED_OUTPUTS = 6000
MAX_QP_MOVES = 600


def max_horizons(n_loops: int) -> tuple[int, int]:
    """The declared maxima ``(P, M)`` of the MPC's prediction and control horizons for ``n_loops`` loops."""
    p_max = max(1, min(2000, MAX_PREDICTED_OUTPUTS // n_loops))
    return p_max, max(1, min(p_max, MAX_QP_MOVES // n_loops))


def _setting_range(s: Setting, n_loops: int) -> Range:
    if s.part == "mpc" and s.field in ("prediction_horizon", "control_horizon"):
        p_max, m_max = max_horizons(n_loops)
        return _r(1, p_max if s.field == "prediction_horizon" else m_max)
    return s.range


def variable_table(kind: str, n_loops: int) -> list[VarSpec]:
    """All FMI variables of the ``kind`` controller FMU for ``n_loops`` loops, in value-reference order.

    Parameters
    ----------
    kind : str
        Controller FMU kind: "pid", "mpc", "cascade" or "fusion" (a key of :data:`MODEL_IDENTIFIERS`).
    n_loops : int
        Number of control loops (layers), at least 1.

    Returns
    -------
    list of VarSpec
        Inputs ``y[i]``, ``r[i]`` (m3/h), outputs ``u[i]`` (fraction), ``samples`` and the internals, then the
        parameters.

    Raises
    ------
    ControllerSettingsError
        An unknown ``kind`` or an ``n_loops`` that is not an integer >= 1.
    """
    if kind not in MODEL_IDENTIFIERS:
        raise ControllerSettingsError(f"controller FMU kind must be one of {list(MODEL_IDENTIFIERS)}, got {kind!r}")
    if isinstance(n_loops, bool) or not isinstance(n_loops, int) or n_loops < 1:
        raise ControllerSettingsError(f"n_loops must be an integer >= 1, got {n_loops!r}")
    n = n_loops
    flow = Range(0.0, _FLOW_MAX)
    # a measurement may read below 0 (sensor noise near a closed layer, a meter's offset): the in-process
    # controllers take any finite measurement, and so do the FMUs, up to the same magnitude
    measured = Range(-_FLOW_MAX, _FLOW_MAX)
    specs = [
        VarSpec(
            f"y[{i + 1}]",
            "input",
            "Real",
            "m3/h",
            f"measured flow of layer {i + 1} (may read below 0)",
            measured,
            index=i,
        )
        for i in range(n)
    ]
    specs += [
        VarSpec(f"r[{i + 1}]", "input", "Real", "m3/h", f"flow set-point of layer {i + 1}", flow, index=i)
        for i in range(n)
    ]
    specs += [
        VarSpec(f"u[{i + 1}]", "output", "Real", "1", f"nozzle opening command of layer {i + 1}, fraction 0..1",
                Range(0.0, 1.0), index=i)
        for i in range(n)
    ]  # fmt: skip
    specs.append(VarSpec("samples", "output", "Real", "1", "control samples taken since initialisation"))
    parts = PARTS[kind]
    nested = len(parts) > 1
    if nested:
        specs += _loop_outputs("", (("u_m", "1", "the MPC's opening u_M"),), n, "mpc.")
        specs += _loop_outputs("", (("r_c", "m3/h", "inner-loop flow set-point"),), n, "")
        specs += _loop_outputs("", (("u_c", "1", "cascade-branch opening"),), n, "")
    if "mpc" in parts:
        specs += _loop_outputs("mpc.", _MPC_LOOP_OUT, n, "mpc." if nested else "")
        specs += [VarSpec(f"mpc.{k}", "output", "Real", "1", d, key=f"mpc.{k}" if nested else k) for k, d in _MPC_OUT]
    if "pid" in parts:
        specs += _loop_outputs("pid.", _PID_OUT, n, "pid." if nested else "")
    for s in SETTINGS:
        if s.part not in parts:
            continue
        unit = s.unit if s.type == "Real" else ""
        if s.per_loop:
            specs += [
                VarSpec(f"{s.part}.{s.field}[{i + 1}]", "parameter", s.type, unit, f"{s.description}, loop {i + 1}",
                        s.range, s, i)
                for i in range(n)
            ]  # fmt: skip
        else:
            specs.append(
                VarSpec(f"{s.part}.{s.field}", "parameter", s.type, unit, s.description, _setting_range(s, n), s)
            )
    specs += [
        VarSpec(f"u_start[{i + 1}]", "parameter", "Real", "1",
                f"opening of layer {i + 1} the controller starts from (bumpless start at initialisation)",
                Range(0.0, 1.0), index=i)
        for i in range(n)
    ]  # fmt: skip
    specs.append(
        VarSpec("sample_tolerance", "parameter", "Real", "1",
                "a sample t_k = t0 + k te is taken by the doStep whose interval [t, t+h) holds t_k + "
                "sample_tolerance te (fraction of te; 0.5 tolerates jittered communication points)", Range(0.0, 0.5))
    )  # fmt: skip
    specs.append(VarSpec("te", "calculatedParameter", "Real", "s", "sampling period of the design model"))
    return specs


# ---------------------------------------------------------------------------------------------------
# settings <-> parameter values
# ---------------------------------------------------------------------------------------------------
def _finite(v: float | int) -> float | int:
    """``v`` with +-INF written as +-:data:`FMI_INF` (the finite form of start values and parameter files)."""
    return math.copysign(FMI_INF, v) if isinstance(v, float) and math.isinf(v) else v


def _infinite(v: Any) -> Any:
    """A parameter value read back: at or beyond +-:data:`FMI_INF` is +-INF."""
    return math.copysign(math.inf, v) if isinstance(v, float) and abs(v) >= FMI_INF else v


def _encode(s: Setting, value: Any, n: int) -> list[float | int]:
    """The FMU value(s) of setting ``s`` whose settings value is ``value`` (finite: INF as :data:`FMI_INF`)."""
    return [_finite(v) for v in _encode_exact(s, value, n)]


def _encode_exact(s: Setting, value: Any, n: int) -> list[float | int]:
    if value is None:
        if s.off is None:
            raise ControllerSettingsError(f"{s.part}.{s.field} = None cannot be exported")
        return [s.off] * (n if s.per_loop else 1)
    if s.choices:
        return [s.choices.index(value)]
    if s.part == "cascade" and s.field == "inner_reference":
        return [0 if value == "end" else 1 if value == "next" else int(value)]
    if s.type == "Integer":
        return [int(value)]
    if s.per_loop:
        return [float(x) for x in np.broadcast_to(np.asarray(value, dtype=float), (n,))]
    return [float(value)]


def setting_values(kind: str, config: ControllerConfig, n_loops: int) -> dict[str, float | int]:
    """The parameter values (by FMI name) that stand for the settings ``config`` of a ``kind`` FMU.

    Parameters
    ----------
    kind : str
        Controller FMU kind: "pid", "mpc", "cascade" or "fusion".
    config : ControllerConfig
        The controller settings; the tables ``kind`` uses are encoded.
    n_loops : int
        Number of control loops (a per-loop setting gives one value per loop).

    Returns
    -------
    dict
        FMI parameter name -> value, in the parameter's unit (Integer for choices and counts).

    Raises
    ------
    ControllerSettingsError
        A setting that the FMU cannot hold (its range; names the setting).
    """
    config.check_loops(n_loops)
    out: dict[str, float | int] = {}
    for s in SETTINGS:
        if s.part not in PARTS[kind]:
            continue
        vals = _encode(s, getattr(getattr(config, s.part), s.field), n_loops)
        names = [f"{s.part}.{s.field}[{i + 1}]" for i in range(n_loops)] if s.per_loop else [f"{s.part}.{s.field}"]
        for name, v in zip(names, vals, strict=True):
            msg = _setting_range(s, n_loops).violation(name, float(v), s.unit)
            if msg:
                raise ControllerSettingsError(f"controllers.{s.part}.{s.field}: {msg} (the FMU parameter's range)")
            out[name] = v
    return out


def _decode(s: Setting, vals: list[Any]) -> Any:
    """The settings value of the FMU value(s) ``vals`` of setting ``s`` (+-:data:`FMI_INF` and beyond: +-INF)."""
    if s.type == "Real":
        vals = [_infinite(float(v)) for v in vals]
    if s.choices:
        return s.choices[int(vals[0])]
    if s.part == "cascade" and s.field == "inner_reference":
        return "end" if int(vals[0]) == 0 else int(vals[0])
    if s.off is not None and all(v == s.off for v in vals):
        return None
    if s.type == "Integer":
        return int(vals[0])
    if s.field == "tracking_time_s" and any(v == 0.0 for v in vals):
        raise ControllerSettingsError(
            "pid.tracking_time_s: give every loop a value > 0 s, or 0 in every loop (the automatic rule)"
        )
    if s.field in ("y_min", "total_flow_min"):  # -INF in some loops only: a limit that never binds there
        vals = [-1e30 if v == -math.inf else v for v in vals]
    if s.field in ("y_max", "total_flow_max"):
        vals = [1e30 if v == math.inf else v for v in vals]
    return tuple(float(v) for v in vals) if s.per_loop else float(vals[0])


def config_from_values(kind: str, values: Mapping[str, Any], n_loops: int) -> ControllerConfig:
    """The :class:`ControllerConfig` the parameter values ``values`` (by FMI name) stand for.

    Parameters
    ----------
    kind : str
        Controller FMU kind: "pid", "mpc", "cascade" or "fusion".
    values : Mapping
        FMI parameter name -> value, in the parameter's unit, for every setting parameter of ``kind``
        (+-:data:`FMI_INF` and beyond: +-INF).
    n_loops : int
        Number of control loops.

    Returns
    -------
    ControllerConfig
        The settings tables of ``kind``.

    Raises
    ------
    ControllerSettingsError
        An invalid combination (e.g. ``mpc.control_horizon`` above ``mpc.prediction_horizon``), naming it.
    """
    tables: dict[str, dict[str, Any]] = {p: {} for p in PARTS[kind]}
    for s in SETTINGS:
        if s.part not in tables:
            continue
        if s.per_loop:
            vals = [values[f"{s.part}.{s.field}[{i + 1}]"] for i in range(n_loops)]
        else:
            vals = [values[f"{s.part}.{s.field}"]]
        tables[s.part][s.field] = _decode(s, vals)
    parts: dict[str, Any] = {p: _SETTINGS_CLASSES[p].from_dict(t, where=p) for p, t in tables.items()}
    return ControllerConfig(**parts)


def initial_dependencies(kind: str, n_loops: int) -> dict[str, tuple[str, ...]]:
    """Each output and calculated parameter of a ``kind`` FMU -> the parameters its value after initialisation
    depends on (the ``dependencies`` of its ``InitialUnknowns`` entry).

    Before the first sample (taken in the first ``fmi2DoStep``) ``u[i]`` is ``u_start[i]`` clipped to the
    opening limits of loop i, every other output is 0 and ``te`` comes from the design model in the FMU's
    resources: no output depends on an input at initialisation (``y`` enters the controller's start only, not
    an output), so a master sees no algebraic loop between the plant and the controller.

    Parameters
    ----------
    kind : str
        Controller FMU kind: "pid", "mpc", "cascade" or "fusion".
    n_loops : int
        Number of control loops.

    Returns
    -------
    dict
        Output or calculated-parameter name -> names of the parameters its initial value depends on.
    """
    out: dict[str, tuple[str, ...]] = {}
    for s in variable_table(kind, n_loops):
        if s.kind == "calculatedParameter" or (s.kind == "output" and not s.name.startswith("u[")):
            out[s.name] = ()
        elif s.kind == "output":
            i = s.name[len("u") :]  # "[i]"
            limits = [f"{p}.{b}{i}" for p in PARTS[kind] if p in ("pid", "mpc") for b in ("u_min", "u_max")]
            out[s.name] = (f"u_start{i}", *limits)
    return out


def output_values(spec_list: Sequence[VarSpec], info: Mapping[str, float], u: np.ndarray, samples: int) -> dict:
    """Every output's value after a sample: ``u``, ``samples`` and the internals from the controller's ``info``
    (0 for an internal the controller did not report).

    Parameters
    ----------
    spec_list : Sequence of VarSpec
        The FMU's variables (:func:`variable_table`); only the outputs are read.
    info : Mapping
        The controller's internals of this sample, by the outputs' ``key``.
    u : numpy.ndarray
        Nozzle openings of this sample, one per loop, fraction 0..1.
    samples : int
        Control samples taken since initialisation.

    Returns
    -------
    dict
        Output name -> value (float).
    """
    out: dict[str, float] = {}
    get = info.get
    for s in spec_list:
        if s.kind != "output":
            continue
        if s.key:
            out[s.name] = float(get(s.key, 0.0))
        elif s.name == "samples":
            out[s.name] = float(samples)
        else:  # u[i]
            out[s.name] = float(u[s.index])
    return out


def check_table_covers_settings() -> list[str]:
    """The settings fields that :data:`SETTINGS` misses (a test keeps this empty)."""
    have = {(s.part, s.field) for s in SETTINGS}
    missing = []
    for part, cls in _SETTINGS_CLASSES.items():
        for f in dataclasses.fields(cls):
            if f.init and (part, f.name) not in have:
                missing.append(f"{part}.{f.name}")
    return missing


def markdown_table(kind: str) -> str:
    """The variable table of a controller FMU in Markdown (per-loop variables once, as ``name[i]``).

    Parameters
    ----------
    kind : str
        Controller FMU kind: "pid", "mpc", "cascade" or "fusion".

    Returns
    -------
    str
        A Markdown table (name, causality, type, unit, range, meaning), one row a variable.
    """
    rows = ["| name | causality | type | unit | range | meaning |", "|---|---|---|---|---|---|"]
    seen: set[str] = set()
    for s in variable_table(kind, 1):
        name = s.name.replace("[1]", "[i]")
        if name in seen:
            continue
        seen.add(name)
        desc = s.description.replace(", loop 1", "").replace(" layer 1", " layer i").replace("layer 1 ", "layer i ")
        causality = "parameter, fixed" if s.kind == "parameter" else s.kind
        rng = s.range.interval if s.range is not None else ""
        if name == "mpc.prediction_horizon":
            rng = f"[1, min(2000, {MAX_PREDICTED_OUTPUTS} / N)]"
        elif name == "mpc.control_horizon":
            rng = f"[1, min(P max, {MAX_QP_MOVES} / N)]"
        rows.append(f"| `{name}` | {causality} | {s.type} | {s.unit} | {rng} | {desc} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":  # pragma: no cover - documentation helper
    import sys

    for k in sys.argv[1:] or FMU_KINDS:
        print(f"### {MODEL_IDENTIFIERS[k]}\n\n{markdown_table(k)}")
