"""Wells of N layers made from a base well's layers, consistent with the base well's hydraulics.

Above :mod:`fmu_plant.hydraulics` (it solves the base well's operating point) and :mod:`fmu_plant.params` (the
well description it builds); the plain resizing without the wellhead scaling is
:func:`fmu_plant.params.resize_well`.
"""

from __future__ import annotations

from .exceptions import WellParameterError
from .hydraulics import operating_point
from .params import WellParams, load_well, resize_well

__all__ = ["well_for_layers"]


def well_for_layers(n_layers: int, base: WellParams | None = None) -> WellParams:
    """A consistent ``n_layers`` well built from ``base`` (default: the paper's 3-layer well).

    Documented assumptions:

    * layer j repeats layer ``(j - 1) mod N_base`` of ``base`` (absorption index, opening pressure, opening,
      nozzle bore, actuator), :func:`resize_well`; layers stay ``layer_spacing_m`` apart, so the wave delays
      of Eq. 14 grow with the depth of the well;
    * the wellhead grows with the well: with ``s = Q_N / Q_base`` the ratio of the whole-well flows at the
      initial openings (each layer taking the flow its template layer takes in ``base``), the pump curve
      coefficient becomes ``a / s^2``, the best-efficiency flow ``s Q_bep`` and the ground valve coefficient
      ``s C0_max``. The pump head, the wellhead pressure P0, the valve drop and hence the downhole pressure P
      are then exactly those of ``base``, so every layer takes exactly its template layer's flow (the initial
      set-points stay reachable) and the pump runs at the same efficiency. Everything else is unchanged.

    Parameters
    ----------
    n_layers : int
        Layers of the new well (>= 1).
    base : WellParams, optional
        The template well (default: the paper's 3-layer well, :data:`fmu_plant.params.DEFAULT_WELL_FILE`).
    """
    base = load_well() if base is None else base
    if isinstance(n_layers, bool) or not isinstance(n_layers, int) or not 1 <= n_layers <= 64:
        raise WellParameterError(f"n_layers must be an integer in 1..64, got {n_layers!r}")
    if n_layers == base.n_layers:
        return base
    q = operating_point(base).q
    nb = base.n_layers
    s = sum(float(q[j % nb]) for j in range(n_layers)) / float(sum(q))
    w = resize_well(base, n_layers)
    return w.replace(
        pump_a_m_per_m3h2=base.pump_a_m_per_m3h2 / (s * s),
        pump_Q_bep_m3h=base.pump_Q_bep_m3h * s,
        C0_max=base.C0_max * s,
        name=f"{base.name}_{n_layers}layer",
        description=(
            f"{n_layers} layers repeating the {nb} layers of {base.name}; pump curve, best-efficiency flow and "
            f"ground valve scaled by the whole-well flow ratio {s:.6g} (fmu_plant.scaling.well_for_layers)"
        ),
    )
