"""The settings of every controller kind in one object: the scenario file's ``[controllers]`` table."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .cascade import CascadeSettings
from .exceptions import ControllerSettingsError
from .fusion import FusionSettings
from .mpc import MPCSettings
from .pid import PIDSettings

__all__ = ["SETTINGS_PARTS", "WEIGHT_RULES", "ControllerConfig", "settings_tables"]

#: the words a scenario may give for ``[controllers.fusion] weights`` instead of numbers: the weights computed
#: on the design model before the run, "optimal" (the exact evaluation of Sec. 3.3's criterion,
#: :func:`controllers.weights.optimal_weights`) or "closed_form" (the paper's Eq. 35-38a,
#: :func:`controllers.weights_closed_form.closed_form_weights`)
WEIGHT_RULES = ("optimal", "closed_form")


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of every controller; each controller uses the parts it needs."""

    pid: PIDSettings = field(default_factory=PIDSettings)
    """PID loops (the PID controller, and the inner loops of the cascade and the fusion)."""
    mpc: MPCSettings = field(default_factory=MPCSettings)
    """MPC (the MPC controller, and the outer loop of the cascade and the fusion)."""
    cascade: CascadeSettings = field(default_factory=CascadeSettings)
    """How the cascade (and the fusion's cascade branch) connect MPC and PID."""
    fusion: FusionSettings = field(default_factory=FusionSettings)
    """Fusion weights and structure."""

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], where: str = "controllers", n_loops: int | None = None
    ) -> ControllerConfig:
        """From a scenario's ``[controllers]`` table with sub-tables ``pid``, ``mpc``, ``cascade``, ``fusion``.

        Parameters
        ----------
        data : mapping
            ``{"pid": {...}, "mpc": {...}, ...}``; unknown tables and settings are rejected and listed.
        where : str
            Name of the table, prefixed to error messages.
        n_loops : int, optional
            Number of loops N (layers). A per-loop setting the table does not give takes the paper's value
            of loop ``(j - 1) mod 3 + 1`` for loop j (the paper's 3 loops repeated in turn, as
            :func:`fmu_plant.scaling.well_for_layers` repeats the paper's 3 layers); a given one must be a
            scalar or have N values. None: the defaults as they are (the paper's 3 loops), lengths unchecked.
        """
        if not isinstance(data, Mapping):
            raise ControllerSettingsError(f"{where} must be a table, got {data!r}")
        parts = settings_tables()
        unknown = sorted(set(data) - set(parts))
        if unknown:
            raise ControllerSettingsError(f"{where}: unknown table(s) {unknown}; valid: {sorted(parts)}")
        if n_loops is not None and (isinstance(n_loops, bool) or not isinstance(n_loops, int) or n_loops < 1):
            raise ControllerSettingsError(f"n_loops must be an integer >= 1, got {n_loops!r}")
        settings: dict[str, Any] = {}  # {table: its settings object}
        for k, part in parts.items():
            given = data.get(k, {})
            if not isinstance(given, Mapping):
                raise ControllerSettingsError(f"{where}.{k} must be a table of settings, got {given!r}")
            given = dict(given)
            if n_loops is not None:
                given = _loop_defaults(part, given, n_loops) | given
            settings[k] = part.from_dict(given, f"{where}.{k}")
        cfg = cls(**settings)
        if n_loops is not None:
            cfg.check_loops(n_loops, where)
        return cfg

    def check_loops(self, n_loops: int, where: str = "controllers") -> None:
        """Check that every per-loop setting is a scalar or has ``n_loops`` values.

        Raises
        ------
        ControllerSettingsError
            Names the setting, e.g. ``"controllers.pid: kp_pct must have 5 values (one per loop), got 3"``.
        """
        for part in SETTINGS_PARTS:
            settings = getattr(self, part)
            for f in dataclasses.fields(settings):
                v = getattr(settings, f.name)
                if isinstance(v, tuple) and len(v) != n_loops:
                    raise ControllerSettingsError(
                        f"{where}.{part}: {f.name} must have {n_loops} values (one per loop), got {len(v)}"
                    )


def _loop_defaults(settings_cls: type, given: Mapping[str, Any], n_loops: int) -> dict[str, tuple[float, ...]]:
    """The per-loop defaults of ``settings_cls`` that ``given`` lacks, for ``n_loops`` loops: loop j takes the
    default of loop ``(j - 1) mod len(default) + 1`` (the paper's loops repeated in turn)."""
    out = {}
    for f in dataclasses.fields(settings_cls):
        d = f.default
        if f.name not in given and isinstance(d, tuple) and len(d) != n_loops:
            out[f.name] = tuple(d[j % len(d)] for j in range(n_loops))
    return out


def settings_tables() -> dict[str, type[PIDSettings | MPCSettings | CascadeSettings | FusionSettings]]:
    """``{table: settings class}`` of :class:`ControllerConfig`, in its order (``pid``, ``mpc``, ...)."""
    # typeshed types a field's default_factory as a factory or MISSING; each of these fields has its class
    return {f.name: f.default_factory for f in dataclasses.fields(ControllerConfig)}  # type: ignore[misc]


#: the settings tables of ``[controllers]`` (the fields of :class:`ControllerConfig`)
SETTINGS_PARTS: tuple[str, ...] = tuple(settings_tables())
