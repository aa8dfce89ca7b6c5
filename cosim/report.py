"""Text reports of results: the tables the CLI prints (no I/O; every function returns a string)."""

from __future__ import annotations

from collections.abc import Mapping

from controllers.paper import PAPER_TABLE3

__all__ = ["format_calibration", "format_table3"]

_T3_HEADER = (
    f"{'controller':<10} {'sigma_p q':>10} {'sigma_p H':>10} {'sigma_d q':>10} {'sigma_d H':>10} "
    f"{'t_s':>7} {'sum L_u':>8} {'IAE':>8}"
)
_T3_UNITS = f"{'':<10} {'%':>10} {'%':>10} {'%':>10} {'%':>10} {'s':>7} {'':>8} {'m3/h.s':>8}"


def _t3_line(name: str, row) -> str:
    def f(x, w, d):
        return f"{x:>{w}.{d}f}" if x == x else f"{'-':>{w}}"

    return (
        f"{name:<10} {f(row['sigma_p_q'], 10, 2)} {f(row['sigma_p_H'], 10, 2)} {f(row['sigma_d_q'], 10, 2)} "
        f"{f(row['sigma_d_H'], 10, 2)} {f(row['t_s'], 7, 1)} {f(row['sum_Lu'], 8, 3)} "
        f"{f(row.get('IAE', float('nan')), 8, 1)}"
    )


def format_table3(t3, paper: Mapping | None = None) -> str:
    """Table 3 as text; with ``paper`` the paper's rows are printed below for comparison."""
    lines = [_T3_HEADER, _T3_UNITS]
    lines += [_t3_line(name, t3.loc[name]) for name in t3.index]
    if paper:
        lines += ["", "paper, Table 3:"]
        lines += [_t3_line(name, {**row, "IAE": float("nan")}) for name, row in paper.items() if name in t3.index]
    return "\n".join(lines)


def format_calibration(res) -> str:
    """The result of :func:`cosim.calibration.calibrate` next to the paper's rows it was fitted to."""
    lines = [f"fitted in {res.evaluations} evaluations, cost {res.cost:.4g}:"]
    lines += [f"  {k:<12} {v:.4g}" for k, v in res.theta.items()]
    wn, zeta = res.theta["wn"], res.theta["zeta"]
    lines.append(f"  => well file [actuator]: mass_s2 = {1 / wn**2:.4g}, friction_s = {2 * zeta / wn:.4g}")
    for kind, m in res.metrics.items():
        lines.append(f"  {kind}: " + ", ".join(f"{k} {m[k]:.3g} (paper {PAPER_TABLE3[kind][k]:g})" for k in m))
    return "\n".join(lines)
