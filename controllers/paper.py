"""The paper's reference data, in one place (Yue et al., Sec. 4.1): the controller parameters of its Tables 2
and 3, its optimal fusion weights, and its performance table ("Table 3, dynamic performance index").

The controller defaults (:class:`controllers.pid.PIDSettings`, :class:`controllers.mpc.MPCSettings`,
:class:`controllers.fusion.FusionSettings`) are taken from here, and the CLI and the calibration compare with
:data:`REFERENCE_TABLES`. Units are ours where the paper gives none (each is stated below).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

__all__ = [
    "PAPER_MPC",
    "PAPER_PID",
    "PAPER_TABLE3",
    "PAPER_WEIGHTS",
    "REFERENCE_TABLES",
    "TABLE3_COLUMNS",
]

#: Table 2, "Basic MIMO-MPC design parameters": horizons in samples, Q per (m^3/h)^2, R per (unit opening)^2.
PAPER_MPC: MappingProxyType[str, Any] = MappingProxyType(  # horizons int, the per-loop values tuples
    {
        "prediction_horizon": 25,
        "control_horizon": 1,
        "q_weight": (0.2, 0.15, 0.5),
        "r_weight": (5.7, 2.5, 7.0),
        "correction": (0.35, 0.25, 0.15),
    }
)

#: Table 3 (the first one), "PID controller common parameters": Kp read in % of full opening per m^3/h (the
#: paper gives no unit; read per unit opening, every loop is unstable), Ti and Td in s.
PAPER_PID = MappingProxyType(
    {
        "kp_pct": (2.75, 3.00, 7.67),
        "ti_s": (1.00, 0.77, 2.00),
        "td_s": (0.67, 0.37, 1.33),
    }
)

#: The paper's optimal fusion weights w (cascade share) for its 3-layer well (Sec. 4.1).
PAPER_WEIGHTS: tuple[float, ...] = (0.625, 0.57, 0.25)

#: Columns of the paper's performance table: overshoots in %, t_s in s, sum L_u (no unit given).
TABLE3_COLUMNS = ("sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "sum_Lu")

#: Table 3 (the second one), "Dynamic performance index evaluation", per controller.
PAPER_TABLE3 = MappingProxyType(
    {
        kind: MappingProxyType(dict(zip(TABLE3_COLUMNS, row, strict=True)))
        for kind, row in {
            "pid": (13.65, 21.49, 6.45, 9.23, 62.0, 5.826),
            "mpc": (0.0, 0.0, 2.46, 6.36, 99.0, 3.826),
            "cascade": (8.15, 14.29, 2.54, 6.80, 63.0, 4.128),
            "fusion": (0.0, 0.0, 2.42, 5.81, 55.0, 2.907),
        }.items()
    }
)

#: The paper's tables a scenario can name as its ``reference`` (printed next to our results).
REFERENCE_TABLES = MappingProxyType({"table3": PAPER_TABLE3})
