"""The data columns of a run's results table, in their order: the one list our master and the other FMI masters
(:mod:`cosim.engines.record`) record.

Per sample k: ``time`` (t_k, s), the set-points ``r[i]`` at t_k, every plant output at t_k
(:func:`cosim.plant.output_names`), the applied openings ``u[i]`` and the measurements ``y_meas[i]`` during the
step from t_k, each disturbed plant parameter ``par.<name>`` (sorted by name) during that step, and with an io
delay the commands ``u_cmd[i]`` computed at t_k. What follows these columns (the controller's internals
``ctrl.*``, the anomalies ``anom.*``, the wave-code link's ``beta0``, ``wh.*``, ``dh.*``) depends on the
controller and the scenario; every column is documented in :data:`cosim.results.COLUMNS`.
"""

from __future__ import annotations

from collections.abc import Iterable

from .plant import output_names

__all__ = ["data_columns"]


def data_columns(n_layers: int, disturbed: Iterable[str], commands: bool) -> list[str]:
    """The data columns of a run's results table (see the module docstring).

    Parameters
    ----------
    n_layers : int
        Layers (loops) of the well.
    disturbed : iterable of str
        The disturbed plant parameters, in the order of their columns (sorted by name).
    commands : bool
        Whether the commands ``u_cmd[i]`` have columns of their own (a run with an io delay).

    Returns
    -------
    list of str
    """
    n = n_layers
    return [
        "time",
        *(f"r[{i + 1}]" for i in range(n)),
        *output_names(n),
        *(f"u[{i + 1}]" for i in range(n)),
        *(f"y_meas[{i + 1}]" for i in range(n)),
        *(f"par.{p}" for p in disturbed),
        *((f"u_cmd[{i + 1}]" for i in range(n)) if commands else ()),
    ]
