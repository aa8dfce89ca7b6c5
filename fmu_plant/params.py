"""Well description: a frozen, validated set of plant parameters for an N-layer injection well.

A well is read from a TOML file (see the shipped ``fmu_plant/wells/paper_3layer.toml``, which documents every
value with its unit and the reason it was chosen). Shipped wells are package data and can be named instead of
a path (:func:`find_well`, :func:`shipped_wells`). Units are part of every field name:

- pressures in MPa, flows in m^3/h, heads and lengths in m, times in s;
- throttling coefficients ``C`` in (m^3/h)/sqrt(MPa), so that ``q = C * sqrt(dp)``;
- openings (nozzle and ground valve) as fractions in [0, 1].

Layer 1 is the top layer (nearest the wellhead); layer ``j`` is ``(j - 1) * layer_spacing_m`` deeper.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .exceptions import WellParameterError

__all__ = [
    "BETA0_MIN",
    "DEFAULT_WELL",
    "DEFAULT_WELL_FILE",
    "FIELD_BOUNDS",
    "MAX_LAYERS",
    "OPENING",
    "PER_LAYER_FIELDS",
    "Bound",
    "WellParams",
    "find_well",
    "ground_valve_violation",
    "load_well",
    "resize_well",
    "shipped_wells",
    "well_from_dict",
    "well_to_toml",
]


def _wells_dir() -> Path:
    """The folder of the shipped wells (package data of :mod:`fmu_plant`)."""
    return Path(str(importlib.resources.files(__package__ or "fmu_plant") / "wells"))


#: Name of the default well: the paper's 3-layer well (Table 1 plus documented assumptions).
DEFAULT_WELL = "paper_3layer"
#: Path of the default well file, shipped as package data.
DEFAULT_WELL_FILE = _wells_dir() / f"{DEFAULT_WELL}.toml"


def shipped_wells() -> dict[str, Path]:
    """The wells shipped with the package: ``{name: path}``, sorted by name."""
    d = _wells_dir()
    return {p.stem: p for p in sorted(d.glob("*.toml"))} if d.is_dir() else {}


def find_well(name_or_path: str | os.PathLike, base_dir: str | os.PathLike | None = None) -> Path:
    """The file of a well given by path or by the name of a shipped well.

    A path (absolute, or relative to ``base_dir``, default the current folder) that names an existing file
    wins; otherwise a name without a folder or suffix is looked up among :func:`shipped_wells`.

    Parameters
    ----------
    name_or_path : str or path
        A well file, or the name of a shipped well ("paper_3layer").
    base_dir : str or path, optional
        The folder a relative path is relative to (default: the current folder).

    Raises
    ------
    WellParameterError
        Neither a file nor a shipped well (the message lists the shipped names).
    """
    raw = Path(name_or_path)
    path = raw if raw.is_absolute() or base_dir is None else Path(base_dir) / raw
    if path.exists():  # a folder or unreadable file is reported when it is read
        return path.resolve()
    shipped = shipped_wells()
    if raw.suffix == "" and raw.name == str(name_or_path) and raw.name in shipped:
        return shipped[raw.name]
    raise WellParameterError(
        f"cannot read well file {path}: No such file or directory, and {str(name_or_path)!r} is not a shipped well "
        f"(shipped: {', '.join(shipped) or 'none'})"
    )


#: Names of the fields that hold one value per layer.
PER_LAYER_FIELDS = (
    "k_MPa_per_m3h",
    "b_MPa",
    "beta_init",
    "nozzle_bore_m",
    "act_m_s2",
    "act_mu_s",
    "act_eps",
    "tau_c_s",
)


def _finite(name: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise WellParameterError(f"{name} must be a number, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(x):
        raise WellParameterError(f"{name} must be a finite number, got {value!r}")
    return x


def _check(name: str, value: float, ok: bool, expected: str, unit: str = "") -> None:
    if not ok:
        u = f" {unit}" if unit else ""
        raise WellParameterError(f"{name} must be {expected}{u}, got {value!r}")


@dataclass(frozen=True)
class Bound:
    """The physically sound range of one quantity, with the reason for it.

    ``lo`` and ``hi`` are inclusive unless ``lo_open`` / ``hi_open``. The same bound is enforced by
    :class:`WellParams` (well files and keywords), by the FMU's ``fmi2SetReal`` and written as ``min`` / ``max``
    into modelDescription.xml (where both ends are inclusive; the open ends are listed in the README).
    """

    lo: float
    """Lower bound, in ``unit``."""
    hi: float
    """Upper bound, in ``unit``."""
    unit: str
    """Unit as written in messages (``""`` for dimensionless)."""
    reason: str
    """One line: why these are the limits."""
    lo_open: bool = False
    """The lower bound itself is excluded."""
    hi_open: bool = False
    """The upper bound itself is excluded."""

    def contains(self, value: float) -> bool:
        """Whether ``value`` (a finite float) lies in the range."""
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below

    @property
    def interval(self) -> str:
        """The range in interval notation, e.g. ``[0.001, 1000]`` or ``(0, 0.2)``."""
        return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"

    def violation(self, label: str, value: float) -> str:
        """The message for ``value`` outside the range (``""`` inside it), naming ``label`` and the range.

        Below the range the message names the lower bound first (``"k must be >= 0.001 MPa, got 0 (range
        [0.001, 1000] MPa)"``); above it the range (``"d must be in (0, 0.2) m, got 0.3"``).
        """
        if self.contains(value):
            return ""
        u = f" {self.unit}" if self.unit else ""
        low = value <= self.lo if self.lo_open else value < self.lo
        if low:
            op = ">" if self.lo_open else ">="
            return f"{label} must be {op} {self.lo:g}{u}, got {value!r} (range {self.interval}{u})"
        return f"{label} must be in {self.interval}{u}, got {value!r}"


#: An opening (nozzle, ground valve, stem position): a fraction of the full opening.
OPENING = Bound(0.0, 1.0, "", "a fraction of the full opening")

#: The most layers a well may have (well files, keywords, the FMUs, ``--layers``): the design model's matrices
#: and the MPC's horizons grow with N^2 and more; 64 covers any real zonal injection completion (a handful to a
#: few tens of zones). The native C plant FMU has the same cap.
MAX_LAYERS = 64
#: The largest well file read, bytes (64 layers take a few kB)
MAX_WELL_FILE_BYTES = 1 << 20

#: The smallest ground-valve opening other than exactly 0 (closed), a fraction of the full opening.
#: Below it the wellhead resistance 1/C0^2 (Eq. 5) is so large that the pressure balance loses its digits in
#: double precision (at 1e-13 the flow is already 0.05 % off the exact Q proportional to beta0, at 1e-100 it is
#: meaningless, at 1e-200 a division by zero): a physical minimum as well, since no ground valve positions its
#: stem to a millionth of its stroke. A closed valve, beta0 = 0, is exact (no flow through the wellhead). The
#: FMUs (Python and native C), the well files and the plant model all refuse 0 < beta0 < BETA0_MIN by name.
BETA0_MIN = 1e-6


def ground_valve_violation(label: str, value: float) -> str:
    """'' if ``value`` is a ground-valve opening the plant can compute (0, or in [BETA0_MIN, 1]), else the message.

    Parameters
    ----------
    label : str
        The value's name in the message.
    value : float
        The opening, fraction 0..1.
    """
    msg = OPENING.violation(label, value)
    if msg:
        return msg
    if 0.0 < value < BETA0_MIN:
        return (
            f"{label} must be 0 (closed) or >= {BETA0_MIN:g} (the smallest opening the plant computes exactly), "
            f"got {value!r}"
        )
    return ""


#: The range of every numeric field of :class:`WellParams` (per-layer fields: of each layer's value).
#: One source of truth: :class:`WellParams` checks it, the FMU enforces it and writes it into modelDescription.xml.
FIELD_BOUNDS: dict[str, Bound] = {
    "k_MPa_per_m3h": Bound(
        1e-3, 1e3, "MPa/(m^3/h)", "1/k is the absorption index: 0.001-1000 m3/h per MPa spans tight to fractured layers"
    ),
    "b_MPa": Bound(0.0, 60.0, "MPa", "referred to the wellhead (Eq. 1); no injection pump delivers more than ~60 MPa"),
    "beta_init": OPENING,
    "nozzle_bore_m": Bound(
        0.0, 0.2, "m", "a nozzle channel is millimetres to centimetres wide; 0.2 m is wider than the tubing", True, True
    ),
    "act_m_s2": Bound(
        1e-4, 1e4, "s^2", "m = eps/omega_n^2: omega_n 0.01-100 rad/s, stems settling in 0.05 s to 10 min"
    ),
    "act_mu_s": Bound(0.0, 1e4, "s", "mu = 2 zeta sqrt(m eps): from undamped to zeta = 50 at the largest m (eps = 1)"),
    "act_eps": Bound(
        1e-3, 1e3, "", "the actuator has unit static gain for any eps (Eq. 10); eps only rescales m and mu"
    ),
    "tau_c_s": Bound(0.0, 300.0, "s", "controller cycle, motor start and backlash take ms to minutes, not hours"),
    "discharge_coeff": Bound(
        0.0, 1.0, "", "a discharge coefficient is at most 1 (ideal orifice); sharp-edged nozzles have 0.6-0.7", True
    ),
    "area_ratio_max": Bound(0.0, 1.0, "", "the open nozzle's flow area is a part of the channel's", True, True),
    "rangeability": Bound(
        1.0, 1000.0, "", "C_max/C_min exceeds 1; equal-percentage valves have 20-50, none above a few hundred", True
    ),
    "rho_kg_m3": Bound(800.0, 1300.0, "kg/m^3", "fresh water to saturated brine (1000-1200 kg/m3), with margin"),
    "g_m_s2": Bound(9.7, 9.9, "m/s^2", "gravity at the Earth's surface is 9.78-9.83 m/s2"),
    "C0_max": Bound(
        0.01, 1e4, "(m^3/h)/sqrt(MPa)", "0.01 passes 0.1 m3/h at 100 MPa, 1e4 passes 1000 m3/h at 0.01 MPa"
    ),
    "beta0_init": OPENING,
    "pump_H0_m": Bound(1.0, 6000.0, "m", "6000 m of water is 59 MPa, above the strongest injection pumps (~40 MPa)"),
    "pump_a_m_per_m3h2": Bound(
        0.0, 1e4, "m/(m^3/h)^2", "a = H0/Q_max^2: a flat curve up to a pump whose 6000 m are gone at 0.8 m3/h"
    ),
    "pump_Q_bep_m3h": Bound(0.01, 1e4, "m^3/h", "from a dosing pump (0.01 m3/h) to a water-plant pump (1e4 m3/h)"),
    "pump_eta_max": Bound(0.0, 1.0, "", "an efficiency is at most 1", True),
    "p_supply_MPa": Bound(0.0, 30.0, "MPa", "suction (gauge): atmospheric up to a booster-fed header"),
    "Pm_MPa": Bound(
        0.0, 100.0, "MPa", "tubing, packer and formation limits stay below 100 MPa; Pm must exceed every b", True
    ),
    "wave_speed_m_s": Bound(
        100.0, 1600.0, "m/s", "at most the speed of sound in water (1480-1530 m/s); elasticity and gas lower it"
    ),
    "layer_spacing_m": Bound(0.0, 1000.0, "m", "depth between neighbouring injection zones: 0 (same depth) to 1 km"),
    "unit_tube_length_m": Bound(0.0, 100.0, "m", "one tubing joint is 6-14 m, a stand about 30 m"),
}

#: Labels of the per-layer fields in messages (``"layer 2: opening pressure b"``).
_LAYER_LABELS = {
    "k_MPa_per_m3h": "flow resistance k",
    "b_MPa": "opening pressure b",
    "beta_init": "initial opening beta_init",
    "nozzle_bore_m": "nozzle bore d",
    "act_m_s2": "actuator inertia m",
    "act_mu_s": "actuator friction mu",
    "act_eps": "actuator stiffness eps",
    "tau_c_s": "valve dead time tau_c",
}


def _in_bounds(label: str, field_name: str, value: float) -> None:
    msg = FIELD_BOUNDS[field_name].violation(label, value)
    if msg:
        raise WellParameterError(msg)


@dataclass(frozen=True)
class WellParams:
    """Parameters of an N-layer injection well (all validated on construction).

    Per-layer fields are tuples of length ``n_layers``; index 0 is layer 1 (top).
    """

    # --- layers (Eq. 1: p = k q + b) ------------------------------------------------------------------
    k_MPa_per_m3h: tuple[float, ...]
    """Layer flow resistance k, MPa per m^3/h (the inverse of the water absorption index of Table 1)."""
    b_MPa: tuple[float, ...]
    """Layer opening pressure b, MPa: no water enters the layer while the pressure is at or below it."""
    beta_init: tuple[float, ...]
    """Initial nozzle opening of each layer, fraction 0..1 (Table 1's 'Opening' column)."""
    nozzle_bore_m: tuple[float, ...]
    """Nozzle channel bore d of Eq. 9, m (the nozzle is sized per layer, as in field practice)."""
    # --- nozzle actuator (Eq. 10) -------------------------------------------------------------------
    act_m_s2: tuple[float, ...]
    """Inertia coefficient m of the second-order nozzle actuator, s^2 (with eps = 1: 1/omega_n^2)."""
    act_mu_s: tuple[float, ...]
    """Viscous friction coefficient mu of the actuator, s (with eps = 1: 2 zeta / omega_n)."""
    act_eps: tuple[float, ...]
    """Stiffness coefficient eps of the actuator, dimensionless (the actuator has unit static gain)."""
    tau_c_s: tuple[float, ...]
    """Valve dead time tau_c between a command and the start of the stem motion, s."""
    # --- nozzle characteristic (Eq. 9, Eq. 11) ------------------------------------------------------
    discharge_coeff: float
    """Nozzle flow (discharge) parameter C_m of Eq. 9, dimensionless."""
    area_ratio_max: float
    """Nozzle-to-channel flow-area ratio at full opening (beta-bar of Eq. 9 at beta = 1), dimensionless."""
    rangeability: float
    """Rangeability R of the equal-percentage nozzle characteristic (Eq. 11), C_max/C_min, dimensionless."""
    # --- fluid -----------------------------------------------------------------------------------------
    rho_kg_m3: float
    """Injection water density, kg/m^3."""
    g_m_s2: float
    """Gravitational acceleration, m/s^2 (converts pump head to pressure)."""
    # --- wellhead: ground valve and pump (Eq. 6) ----------------------------------------------------
    C0_max: float
    """Ground (wellhead) valve throttling coefficient at full opening, (m^3/h)/sqrt(MPa)."""
    beta0_init: float
    """Initial ground valve opening, fraction 0..1 (linear characteristic C0 = beta0 * C0_max)."""
    pump_H0_m: float
    """Pump shut-off head, m (head at zero flow)."""
    pump_a_m_per_m3h2: float
    """Pump curve coefficient a in H(Q) = H0 - a Q^2, m per (m^3/h)^2."""
    pump_Q_bep_m3h: float
    """Pump best-efficiency flow, m^3/h."""
    pump_eta_max: float
    """Pump efficiency at the best-efficiency flow, fraction 0..1."""
    p_supply_MPa: float
    """Pressure at the pump suction (water supply line), MPa; the pump adds rho g H to it."""
    # --- limits (Eq. 2, 3, 8) ----------------------------------------------------------------------
    Pm_MPa: float
    """Safety pressure P_m, MPa: the downhole pressure must stay below it (Eq. 3, Eq. 8)."""
    # --- wave propagation (Eq. 13, 14) ------------------------------------------------------------
    wave_speed_m_s: float
    """Propagation speed v of pressure waves in the water column, m/s."""
    layer_spacing_m: float
    """Depth difference h_d between neighbouring layers, m."""
    unit_tube_length_m: float
    """Unit tube length l_e of Eq. 13, m; the wave lag time constant is l_e / v."""
    name: str = "well"
    """Free-text name of the well (used in reports)."""
    description: str = ""
    """Free-text description (used in reports)."""
    _n: int = field(init=False, repr=False, compare=False, default=0)

    def __post_init__(self) -> None:
        # normalise sequences to tuples of floats first (dataclass is frozen: use object.__setattr__)
        lengths = {}
        for fname in PER_LAYER_FIELDS:
            raw = getattr(self, fname)
            if isinstance(raw, str | bytes) or not hasattr(raw, "__len__"):
                raise WellParameterError(f"{fname} must be a sequence with one value per layer, got {raw!r}")
            vals = tuple(_finite(f"{fname}[{i + 1}]", v) for i, v in enumerate(raw))
            object.__setattr__(self, fname, vals)
            lengths[fname] = len(vals)
        n = lengths["k_MPa_per_m3h"]
        if n < 1:
            raise WellParameterError(f"a well needs at least 1 layer, got {n}")
        if n > MAX_LAYERS:
            raise WellParameterError(f"a well has at most {MAX_LAYERS} layers (MAX_LAYERS), got {n}")
        for fname, ln in lengths.items():
            if ln != n:
                raise WellParameterError(f"{fname} must have one value per layer ({n} layers), got {ln} values")
        object.__setattr__(self, "_n", n)
        for fname in (f.name for f in dataclasses.fields(self)):
            if fname in PER_LAYER_FIELDS or fname in ("name", "description", "_n"):
                continue
            object.__setattr__(self, fname, _finite(fname, getattr(self, fname)))

        for i in range(n):
            for fname, label in _LAYER_LABELS.items():
                _in_bounds(f"layer {i + 1}: {label}", fname, getattr(self, fname)[i])
        for fname in FIELD_BOUNDS:
            if fname not in PER_LAYER_FIELDS:
                _in_bounds("Pm_MPa (safety pressure)" if fname == "Pm_MPa" else fname, fname, getattr(self, fname))
        msg = ground_valve_violation("beta0_init (ground valve opening)", self.beta0_init)
        if msg:
            raise WellParameterError(msg)
        b_max = max(self.b_MPa)
        _check(
            "Pm_MPa (safety pressure)",
            self.Pm_MPa,
            self.Pm_MPa > b_max,
            f"above every layer opening pressure (max b = {b_max:g} MPa)",
            "MPa",
        )

    # ------------------------------------------------------------------------------------------------
    @property
    def n_layers(self) -> int:
        """Number of layers N."""
        return self._n

    @property
    def tau_e_s(self) -> float:
        """Wave travel time between neighbouring layers, tau_e = h_d / v (Eq. 14), s."""
        return self.layer_spacing_m / self.wave_speed_m_s

    @property
    def tau_w_s(self) -> float:
        """Wave lag time constant l_e / v of Eq. 13, s."""
        return self.unit_tube_length_m / self.wave_speed_m_s

    @property
    def shutoff_pressure_MPa(self) -> float:
        """Pump outlet pressure at zero flow, MPa."""
        return self.p_supply_MPa + self.rho_kg_m3 * self.g_m_s2 * self.pump_H0_m * 1e-6

    def replace(self, **changes: Any) -> WellParams:
        """A copy with some fields changed (validated again).

        Unknown field names are rejected with the list of valid ones.
        """
        valid = {f.name for f in dataclasses.fields(self) if f.init}
        unknown = sorted(set(changes) - valid)
        if unknown:
            raise WellParameterError(f"unknown well parameter(s) {unknown}; valid names: {sorted(valid)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (JSON-serialisable), the inverse of ``WellParams(**d)``."""
        return {
            f.name: (list(getattr(self, f.name)) if f.name in PER_LAYER_FIELDS else getattr(self, f.name))
            for f in dataclasses.fields(self)
            if f.init
        }


# ---------------------------------------------------------------------------------------------------
# TOML loader
# ---------------------------------------------------------------------------------------------------
# (section, key) -> field name; every key of a well file must appear here.
_SCALAR_KEYS: dict[tuple[str, str], str] = {
    ("fluid", "density_kg_m3"): "rho_kg_m3",
    ("fluid", "gravity_m_s2"): "g_m_s2",
    ("limits", "safety_pressure_MPa"): "Pm_MPa",
    ("nozzle", "discharge_coefficient"): "discharge_coeff",
    ("nozzle", "full_open_area_ratio"): "area_ratio_max",
    ("nozzle", "rangeability"): "rangeability",
    ("wave", "speed_m_s"): "wave_speed_m_s",
    ("wave", "layer_spacing_m"): "layer_spacing_m",
    ("wave", "unit_tube_length_m"): "unit_tube_length_m",
    ("ground_valve", "max_coefficient_m3h_per_sqrtMPa"): "C0_max",
    ("ground_valve", "opening"): "beta0_init",
    ("pump", "shutoff_head_m"): "pump_H0_m",
    ("pump", "curve_coefficient_m_per_m3h2"): "pump_a_m_per_m3h2",
    ("pump", "best_efficiency_flow_m3h"): "pump_Q_bep_m3h",
    ("pump", "max_efficiency"): "pump_eta_max",
    ("pump", "supply_pressure_MPa"): "p_supply_MPa",
}
# actuator keys: may be given in [actuator] (all layers) and overridden per [[layer]]
_ACTUATOR_KEYS = {
    "mass_s2": "act_m_s2",
    "friction_s": "act_mu_s",
    "stiffness": "act_eps",
    "dead_time_s": "tau_c_s",
}
_LAYER_KEYS = {"absorption_index_m3h_per_MPa", "opening_pressure_MPa", "opening", "nozzle_bore_mm"}
_TOP_KEYS = {"name", "description", "layer", "actuator"} | {s for s, _ in _SCALAR_KEYS}


def well_from_dict(data: Mapping[str, Any], source: str = "well") -> WellParams:
    """Build :class:`WellParams` from the nested mapping of a well TOML file.

    Parameters
    ----------
    data : mapping
        Parsed TOML (sections ``fluid``, ``limits``, ``nozzle``, ``actuator``, ``wave``, ``ground_valve``,
        ``pump`` and an array of ``layer`` tables).
    source : str
        Name used in error messages (usually the file path).

    Raises
    ------
    WellParameterError
        Unknown or missing keys (all listed), or values out of range (field, expected and received).
    """
    unknown_top = sorted(set(data) - _TOP_KEYS)
    if unknown_top:
        raise WellParameterError(f"{source}: unknown top-level key(s) {unknown_top}; expected {sorted(_TOP_KEYS)}")
    kwargs: dict[str, Any] = {}
    sections = {s for s, _ in _SCALAR_KEYS}
    for sec in sorted(sections):
        table = data.get(sec)
        if table is None:
            raise WellParameterError(f"{source}: missing section [{sec}]")
        if not isinstance(table, Mapping):
            raise WellParameterError(f"{source}: [{sec}] must be a table, got {table!r}")
        keys = {k for s, k in _SCALAR_KEYS if s == sec}
        unknown = sorted(set(table) - keys)
        if unknown:
            raise WellParameterError(f"{source}: unknown key(s) {unknown} in [{sec}]; expected {sorted(keys)}")
        missing = sorted(keys - set(table))
        if missing:
            raise WellParameterError(f"{source}: missing key(s) {missing} in [{sec}]")
        for key in keys:
            kwargs[_SCALAR_KEYS[(sec, key)]] = table[key]

    act_default = data.get("actuator", {})
    if not isinstance(act_default, Mapping):
        raise WellParameterError(f"{source}: [actuator] must be a table, got {act_default!r}")
    unknown = sorted(set(act_default) - set(_ACTUATOR_KEYS))
    if unknown:
        raise WellParameterError(f"{source}: unknown key(s) {unknown} in [actuator]; expected {sorted(_ACTUATOR_KEYS)}")

    layers = data.get("layer")
    if not isinstance(layers, list) or not layers:
        raise WellParameterError(f"{source}: at least one [[layer]] table is required, got {layers!r}")
    if len(layers) > MAX_LAYERS:
        raise WellParameterError(f"{source}: [[layer]]: a well has at most {MAX_LAYERS} layers, got {len(layers)}")
    per: dict[str, list[Any]] = {f: [] for f in PER_LAYER_FIELDS}
    for i, lay in enumerate(layers):
        where = f"{source}: layer {i + 1}"
        if not isinstance(lay, Mapping):
            raise WellParameterError(f"{where} must be a table, got {lay!r}")
        allowed = _LAYER_KEYS | set(_ACTUATOR_KEYS)
        unknown = sorted(set(lay) - allowed)
        if unknown:
            raise WellParameterError(f"{where}: unknown key(s) {unknown}; expected {sorted(allowed)}")
        missing = sorted(_LAYER_KEYS - set(lay))
        if missing:
            raise WellParameterError(f"{where}: missing key(s) {missing}")
        raw_index = lay["absorption_index_m3h_per_MPa"]
        index = _finite(f"{where}: absorption_index_m3h_per_MPa", raw_index)
        if index <= 0:
            raise WellParameterError(f"{where}: absorption_index_m3h_per_MPa must be > 0 m^3/h/MPa, got {raw_index!r}")
        per["k_MPa_per_m3h"].append(1.0 / index)  # Table 1 gives k^-1
        per["b_MPa"].append(lay["opening_pressure_MPa"])
        per["beta_init"].append(lay["opening"])
        per["nozzle_bore_m"].append(_finite(f"{where}: nozzle_bore_mm", lay["nozzle_bore_mm"]) * 1e-3)
        for key, fname in _ACTUATOR_KEYS.items():
            if key in lay:
                per[fname].append(lay[key])
            elif key in act_default:
                per[fname].append(act_default[key])
            else:
                raise WellParameterError(f"{where}: actuator '{key}' is set neither in [actuator] nor in the layer")
    kwargs.update(per)
    kwargs["name"] = str(data.get("name", Path(source).stem))
    kwargs["description"] = str(data.get("description", ""))
    try:
        return WellParams(**kwargs)
    except WellParameterError as exc:
        raise WellParameterError(f"{source}: {exc}") from None


def load_well(path: str | os.PathLike = DEFAULT_WELL_FILE) -> WellParams:
    """Read and validate a well TOML file, given by path or by the name of a shipped well (:func:`find_well`).

    Parameters
    ----------
    path : str or path
        A well file or a shipped well's name (default: the paper's 3-layer well).

    Raises
    ------
    WellParameterError
        The file is missing, is not valid TOML, or holds invalid values (the message names the field).
    """
    path = find_well(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_WELL_FILE_BYTES + 1)
    except OSError as exc:
        raise WellParameterError(f"cannot read well file {path}: {exc.strerror}") from None
    if len(raw) > MAX_WELL_FILE_BYTES:
        raise WellParameterError(
            f"{path}: a well file may hold at most {MAX_WELL_FILE_BYTES} bytes (MAX_WELL_FILE_BYTES, 1 MiB); "
            "this one is larger"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise WellParameterError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise WellParameterError(f"{path}: not valid TOML: {exc}") from None
    return well_from_dict(data, source=str(path))


def resize_well(params: WellParams, n_layers: int) -> WellParams:
    """A well with ``n_layers`` layers built from ``params``: layer j repeats layer ``(j - 1) mod N``.

    This is a template for building an FMU with another number of layers; every layer value stays an FMU
    parameter to be set to the real well's data.

    Parameters
    ----------
    params : WellParams
        The well whose N layers are repeated.
    n_layers : int
        Layers of the new well (>= 1).
    """
    if isinstance(n_layers, bool) or not isinstance(n_layers, int) or n_layers < 1:
        raise WellParameterError(f"n_layers must be an integer >= 1, got {n_layers!r}")
    if n_layers == params.n_layers:
        return params
    d = params.to_dict()
    for f in PER_LAYER_FIELDS:
        vals = d[f]
        d[f] = [vals[j % len(vals)] for j in range(n_layers)]
    d["name"] = f"{params.name}_{n_layers}layer"
    return WellParams(**d)


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(float(v))


def well_to_toml(params: WellParams) -> str:
    """The well as a TOML file that :func:`load_well` reads back to an equal :class:`WellParams`.

    Parameters
    ----------
    params : WellParams
        The well.
    """
    d = params.to_dict()
    lines = [
        f"# {params.name}: written by waterflood-cosim (fmu_plant.params.well_to_toml). Units are in the key names;",
        "# the shipped paper_3layer.toml documents the reason for every value.",
        "",
        f"name = {_toml_value(params.name)}",
        f"description = {_toml_value(params.description)}",
    ]
    sections: dict[str, list[tuple[str, str]]] = {}
    for (sec, key), fname in _SCALAR_KEYS.items():
        sections.setdefault(sec, []).append((key, fname))
    for sec in ("fluid", "limits", "nozzle", "wave", "ground_valve", "pump"):
        lines += ["", f"[{sec}]"]
        lines += [f"{key} = {_toml_value(d[fname])}" for key, fname in sections[sec]]
    for j in range(params.n_layers):
        lines += [
            "",
            f"[[layer]]                       # layer {j + 1}",
            f"absorption_index_m3h_per_MPa = {_toml_value(1.0 / params.k_MPa_per_m3h[j])}",
            f"opening_pressure_MPa = {_toml_value(params.b_MPa[j])}",
            f"opening = {_toml_value(params.beta_init[j])}",
            f"nozzle_bore_mm = {_toml_value(params.nozzle_bore_m[j] * 1e3)}",
        ]
        lines += [f"{key} = {_toml_value(d[fname][j])}" for key, fname in _ACTUATOR_KEYS.items()]
    return "\n".join(lines) + "\n"
