"""The FMI variables of the plant FMU: names, causality, units, descriptions (no pythonfmu import).

This table is the one description of the FMU's interface. The slave (:mod:`fmu_plant.slave`) registers it
with pythonfmu, the builder (:mod:`fmu_plant.build`) writes units and ModelStructure from it, and the scenario
parser and the master look names up in it, without importing pythonfmu. It ships inside the FMU with the
physics.
"""

from __future__ import annotations

from dataclasses import dataclass

from .dynamics import TUNABLE_FIELDS
from .params import FIELD_BOUNDS, OPENING, PER_LAYER_FIELDS, Bound, WellParams

__all__ = [
    "MAX_STEP_MICRO_STEPS",
    "MICRO_STEP",
    "OFFSET_PREFIX",
    "VarSpec",
    "initial_dependencies",
    "input_start_values",
    "markdown_table",
    "max_step_s",
    "offset_field",
    "offset_name",
    "parameter_values",
    "variable_table",
]

#: Range of the internal integration step ``micro_step``, s (independent of the host's communication step).
MICRO_STEP = Bound(
    1e-3,
    1.0,
    "s",
    "a finer grid is no more accurate (exact ZOH between the delayed command switches, which act on this grid); "
    "above 1 s instants are snapped within more than 1 ns (1e-9 micro-steps) and te = 1 s falls between grid points",
)

#: The largest communication step ``fmi2DoStep`` accepts, in micro-steps (see :func:`max_step_s`). A step without
#: command switches is one exact transition whatever its length (a 100,000 micro-step doStep takes about 30 ms for
#: 3 layers); the limit bounds the transition's matrix powers and keeps the contract of earlier versions; a longer
#: step is answered with fmi2Discard and a message giving the limit.
MAX_STEP_MICRO_STEPS = 100_000


def max_step_s(micro_step_s: float) -> float:
    """The largest communication step, s, that the FMU accepts at the internal step ``micro_step_s``.

    Parameters
    ----------
    micro_step_s : float
        The internal integration step, s.
    """
    return MAX_STEP_MICRO_STEPS * float(micro_step_s)


@dataclass(frozen=True)
class VarSpec:
    """One FMI variable: name, where its value lives, unit, description and range."""

    name: str
    """The FMI name (``"q[2]"``, ``"beta0"``, ``"pump_H0"``)."""
    kind: str
    """"input", "output" or "parameter"."""
    key: str
    """Where its value lives: the params field, output key, input key or setting."""
    index: int | None
    """0-based layer index of a per-layer variable (None: a whole-well one)."""
    unit: str
    """FMI unit name."""
    description: str
    """The modelDescription's description."""
    tunable: bool = False
    """A parameter the host may change during the run (FMI ``causality="parameter" variability="tunable"``)."""
    bound: Bound | None = None
    """Range enforced on set values (inputs, parameters) or guaranteed for an output; ``None``: unbounded output."""


_PARAM_DOC = {
    # field: (FMI base name, unit, description)
    "k_MPa_per_m3h": ("k", "MPa.h/m3", "layer flow resistance k of Eq. 1 (inverse water absorption index)"),
    "b_MPa": ("b", "MPa", "layer opening pressure b of Eq. 1"),
    "nozzle_bore_m": ("d", "m", "nozzle channel bore d of Eq. 9"),
    "act_m_s2": ("m", "s2", "actuator inertia coefficient m of Eq. 10"),
    "act_mu_s": ("mu", "s", "actuator friction coefficient mu of Eq. 10"),
    "act_eps": ("eps", "1", "actuator stiffness coefficient eps of Eq. 10"),
    "tau_c_s": ("tau_c", "s", "valve dead time tau_c of Eq. 10"),
    "discharge_coeff": ("Cm", "1", "nozzle flow parameter C_m of Eq. 9"),
    "area_ratio_max": ("area_ratio_max", "1", "nozzle flow-area ratio at full opening (beta-bar of Eq. 9)"),
    "rangeability": ("R", "1", "rangeability R of the equal-percentage characteristic, Eq. 11"),
    "rho_kg_m3": ("rho", "kg/m3", "water density"),
    "g_m_s2": ("g", "m/s2", "gravitational acceleration"),
    "C0_max": ("C0_max", "m3/h/MPa0.5", "ground valve coefficient at full opening"),
    "pump_H0_m": ("pump_H0", "m", "pump shut-off head H0 in H = H0 - a Q^2"),
    "pump_a_m_per_m3h2": ("pump_a", "m.h2/m6", "pump curve coefficient a in H = H0 - a Q^2"),
    "pump_Q_bep_m3h": ("pump_Q_bep", "m3/h", "pump best-efficiency flow"),
    "pump_eta_max": ("pump_eta_max", "1", "pump efficiency at the best-efficiency flow"),
    "p_supply_MPa": ("p_supply", "MPa", "pressure at the pump suction"),
    "Pm_MPa": ("Pm", "MPa", "safety pressure P_m (Eq. 3, Eq. 8)"),
    "wave_speed_m_s": ("v", "m/s", "pressure wave speed v of Eq. 13-14"),
    "layer_spacing_m": ("h_d", "m", "depth difference h_d between neighbouring layers, Eq. 14"),
    "unit_tube_length_m": ("l_e", "m", "unit tube length l_e of Eq. 13 (wave lag l_e / v)"),
}

_OUTPUT_DOC = {
    # key: (FMI name, per layer, unit, description)
    "q": ("q", True, "m3/h", "layer flow"),
    "Q": ("Q", False, "m3/h", "whole-well flow (sum of the layer flows)"),
    "P": ("P", False, "MPa", "post-valve downhole pressure in front of the nozzles"),
    "P0": ("P0", False, "MPa", "wellhead pressure after the pump"),
    "H": ("H", False, "m", "pump head"),
    "eta": ("eta", False, "1", "pump efficiency"),
    "C": ("C", True, "m3/h/MPa0.5", "effective nozzle throttling coefficient (Eq. 9) at the stem position"),
    "C0": ("C0", False, "m3/h/MPa0.5", "effective ground valve throttling coefficient"),
    "p_layer": ("p_layer", True, "MPa", "layer pressure (Eq. 1)"),
    "beta_act": ("beta_act", True, "1", "nozzle stem position (actuator output), fraction of full opening"),
}


#: Outputs whose range is guaranteed by construction (stem positions are clipped at the end stops, Eq. 10;
#: the efficiency parabola is clipped to [0, 1]).
_BOUNDED_OUTPUTS = {"beta_act": OPENING, "eta": Bound(0.0, 1.0, "", "an efficiency, clipped to [0, 1]")}


#: The offset inputs: one per tunable parameter, named ``d_<parameter>`` (``d_pump_H0``, ``d_k[1]``), key
#: ``d_<field>``. The plant's effective parameter is ``P + d_P``. Why inputs: FMI connects outputs to inputs only
#: (a tunable parameter cannot be a connection target in libcosim, and SSP 1.0 connects parameters for
#: initialisation only), so a disturbance that a schedule FMU drives must reach the plant as an input. Why an
#: offset and not the value itself: every master that starts a connected input at 0 (fmpy's SSP master) or that
#: leaves it unconnected leaves the plant as its parameters say. Why these names: ``d_`` + the parameter's FMI
#: name is an identifier with the parameter's own array subscript, valid in the ``structured`` naming
#: convention of FMI 2.0 and FMI 3.0 alike (the FMI 3.0 plant groups ``d_k[i]`` into the array ``d_k``); no
#: other variable of the plant starts with ``d_`` (the nozzle bore is ``d[i]``).
OFFSET_PREFIX = "d_"


def offset_name(parameter: str) -> str:
    """The name of the offset input of a tunable plant parameter (``pump_H0`` -> ``d_pump_H0``).

    Parameters
    ----------
    parameter : str
        A tunable plant parameter's FMI name.
    """
    return f"{OFFSET_PREFIX}{parameter}"


def offset_field(key: str) -> str | None:
    """The well field an offset input's key shifts (``d_pump_H0_m`` -> ``pump_H0_m``), or None for any other key.

    Parameters
    ----------
    key : str
        A variable's key.
    """
    field = key[len(OFFSET_PREFIX) :] if key.startswith(OFFSET_PREFIX) else ""
    return field if field in TUNABLE_FIELDS else None


def _offset_bound(field: str) -> Bound:
    """The range of the offset input of ``field``: any step between two values of the parameter's range."""
    b = FIELD_BOUNDS[field]
    return Bound(
        b.lo - b.hi,
        b.hi - b.lo,
        b.unit,
        f"any step within the parameter's range; the effective value P + d must lie in {b.interval}",
    )


def variable_table(n_layers: int) -> list[VarSpec]:
    """All FMI variables of an ``n_layers`` well, in value-reference order.

    Parameters
    ----------
    n_layers : int
        Layers of the well.
    """
    specs: list[VarSpec] = []
    for i in range(n_layers):
        specs.append(
            VarSpec(
                f"beta[{i + 1}]",
                "input",
                "beta",
                i,
                "1",
                f"nozzle opening command of layer {i + 1}, fraction 0..1",
                bound=OPENING,
            )
        )
    specs.append(VarSpec("beta0", "input", "beta0", None, "1", "ground valve opening, fraction 0..1", bound=OPENING))
    for key, (name, per_layer, unit, desc) in _OUTPUT_DOC.items():
        bound = _BOUNDED_OUTPUTS.get(key)
        if per_layer:
            specs.extend(
                VarSpec(f"{name}[{i + 1}]", "output", key, i, unit, f"{desc}, layer {i + 1}", bound=bound)
                for i in range(n_layers)
            )
        else:
            specs.append(VarSpec(name, "output", key, None, unit, desc, bound=bound))
    for fld, (name, unit, desc) in _PARAM_DOC.items():
        tunable = fld in TUNABLE_FIELDS
        bound = FIELD_BOUNDS[fld]
        if fld in PER_LAYER_FIELDS:
            specs.extend(
                VarSpec(f"{name}[{i + 1}]", "parameter", fld, i, unit, f"{desc}, layer {i + 1}", tunable, bound)
                for i in range(n_layers)
            )
        else:
            specs.append(VarSpec(name, "parameter", fld, None, unit, desc, tunable, bound))
    specs.extend(
        VarSpec(
            f"beta_act0[{i + 1}]",
            "parameter",
            "beta_act0",
            i,
            "1",
            f"initial stem position of layer {i + 1} (at rest), fraction 0..1",
            bound=OPENING,
        )
        for i in range(n_layers)
    )
    specs.append(
        VarSpec(
            "micro_step",
            "parameter",
            "micro_step",
            None,
            "s",
            "internal integration step (exact ZOH propagation on this grid)",
            bound=MICRO_STEP,
        )
    )
    # the offset inputs last, so that every other variable keeps its value reference
    for fld, (name, unit, desc) in _PARAM_DOC.items():
        if fld not in TUNABLE_FIELDS:
            continue
        bound = _offset_bound(fld)
        what = "offset added to the tunable parameter"  # the plant uses P + d_P
        if fld in PER_LAYER_FIELDS:
            specs.extend(
                VarSpec(
                    f"{offset_name(name)}[{i + 1}]",
                    "input",
                    offset_name(fld),
                    i,
                    unit,
                    f"{what} {name} ({desc}), layer {i + 1}",
                    bound=bound,
                )
                for i in range(n_layers)
            )
        else:
            specs.append(
                VarSpec(
                    offset_name(name), "input", offset_name(fld), None, unit, f"{what} {name} ({desc})", bound=bound
                )
            )
    return specs


#: The fields of the well that the plant at rest depends on (Eq. 1-9, 11: the static network). The actuator
#: (Eq. 10: m, mu, eps, tau_c), the wave lag (Eq. 13-14: v, h_d, l_e), the safety pressure P_m (a check, not a
#: term of the network) and ``micro_step`` act only in ``fmi2DoStep``.
_STATIC_FIELDS = (
    "k_MPa_per_m3h",
    "b_MPa",
    "nozzle_bore_m",
    "discharge_coeff",
    "area_ratio_max",
    "rangeability",
    "rho_kg_m3",
    "g_m_s2",
    "C0_max",
    "pump_H0_m",
    "pump_a_m_per_m3h2",
    "p_supply_MPa",
)
#: The nozzle coefficient of Eq. 9 at a stem position: the layer's bore and the nozzle's shape
_NOZZLE_FIELDS = ("nozzle_bore_m", "discharge_coeff", "area_ratio_max", "rangeability", "rho_kg_m3")


def initial_dependencies(n_layers: int) -> dict[str, tuple[str, ...]]:
    """Each output -> the knowns (inputs, parameters) its value at the end of initialisation depends on.

    The plant starts at rest with its stems at ``beta_act0[i]`` and the ground valve at the input ``beta0``: the
    nozzle commands ``beta[i]`` act only in ``fmi2DoStep``, so no output depends on them at initialisation (the
    ``dependencies`` of the ``InitialUnknowns``: no algebraic loop with a controller through ``u -> beta``).
    The offset inputs ``d_<parameter>`` likewise act from the first doStep on (the plant at rest is built on the
    parameters alone), so no output depends on them either; in stepping no output depends on any input directly
    (the ``Outputs`` dependencies are empty: every input acts through a step).
    ``tests/test_model_structure.py`` checks the table against the plant by perturbing every known.

    Parameters
    ----------
    n_layers : int
        Layers of the well.
    """
    specs = variable_table(n_layers)

    def names(fields: tuple[str, ...], layer: int | None = None) -> list[str]:
        return [
            s.name
            for s in specs
            if s.kind == "parameter" and s.key in fields and (layer is None or s.index is None or s.index == layer)
        ]

    stems = [s.name for s in specs if s.key == "beta_act0"]
    network = ("beta0", *names(_STATIC_FIELDS), *stems)
    out: dict[str, tuple[str, ...]] = {}
    for s in specs:
        if s.kind != "output":
            continue
        layer = 0 if s.index is None else s.index
        if s.key == "beta_act":
            out[s.name] = (f"beta_act0[{layer + 1}]",)
        elif s.key == "C":
            out[s.name] = (*names(_NOZZLE_FIELDS, layer), f"beta_act0[{layer + 1}]")
        elif s.key == "C0":
            out[s.name] = ("beta0", *names(("C0_max",)))
        elif s.key == "eta":
            out[s.name] = (*network, *names(("pump_Q_bep_m3h", "pump_eta_max")))
        else:
            out[s.name] = network
    return out


def parameter_values(params: WellParams, beta_act0, micro_step_s: float) -> dict[str, float]:
    """FMI parameter values, by name, that make the FMU the well ``params`` at rest at ``beta_act0``.

    Parameters
    ----------
    params : WellParams
        The well.
    beta_act0 : array_like
        Stem positions at rest, fraction 0..1 per layer.
    micro_step_s : float
        The internal integration step, s.
    """
    d = params.to_dict()
    out: dict[str, float] = {}
    for s in variable_table(params.n_layers):
        if s.kind != "parameter":
            continue
        if s.key == "beta_act0":
            out[s.name] = float(beta_act0[s.index])
        elif s.key == "micro_step":
            out[s.name] = float(micro_step_s)
        else:
            v = d[s.key]
            out[s.name] = float(v if s.index is None else v[s.index])
    return out


def input_start_values(params: WellParams) -> dict[str, float]:
    """The inputs' start values, by name: the openings of ``params`` (``beta_init``, ``beta0_init``) and every
    offset input 0 (the plant as its parameters say).

    Parameters
    ----------
    params : WellParams
        The well.
    """
    out = {f"beta[{i + 1}]": float(b) for i, b in enumerate(params.beta_init)}
    out["beta0"] = float(params.beta0_init)
    out.update({s.name: 0.0 for s in variable_table(params.n_layers) if offset_field(s.key) is not None})
    return out


def _layer_generic(spec: VarSpec, index: int) -> tuple[str, str]:
    """Name and description of a per-layer variable with the layer index written as ``i``."""
    base = spec.name.split("[")[0]
    desc = spec.description.replace(f", layer {index + 1}", "").replace(f" layer {index + 1}", " layer i")
    return f"{base}[i]", desc


def markdown_table() -> str:
    """The FMU's variable table in Markdown (name, causality, unit, min, max, meaning and reason for the range).

    Per-layer variables are listed once, as ``name[i]``. This is the table in the README's section on the plant
    FMU (a test keeps the two equal); ``python -m fmu_plant.variables`` prints it.
    """
    rows = [
        "| name | causality | unit | min | max | meaning (and why the range) |",
        "|---|---|---|---|---|---|",
    ]
    seen: set[str] = set()
    for s in variable_table(1):
        name, desc = _layer_generic(s, s.index) if s.index is not None else (s.name, s.description)
        if name in seen:
            continue
        seen.add(name)
        causality = s.kind if s.kind != "parameter" else f"parameter, {'tunable' if s.tunable else 'fixed'}"
        lo = hi = ""
        if s.bound is not None:
            lo = f"> {s.bound.lo:g}" if s.bound.lo_open else f"{s.bound.lo:g}"
            hi = f"< {s.bound.hi:g}" if s.bound.hi_open else f"{s.bound.hi:g}"
            if s.kind != "output":
                desc = f"{desc}; range: {s.bound.reason}"
        rows.append(f"| `{name}` | {causality} | {s.unit} | {lo} | {hi} | {desc} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":  # pragma: no cover - documentation helper
    print(markdown_table(), end="")
