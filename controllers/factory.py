"""Build any of the four controllers from one settings object and the plant's linear design model."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .base import Controller
from .cascade import CascadeSettings, PaperCascade, PlannedOutputCascade
from .decoupler import StaticDecoupler
from .exceptions import ControllerSettingsError
from .fusion import BlendFusion, FusionSettings, PaperFusion
from .mpc import MPC, MPCSettings
from .pid import PID, PIDSettings

__all__ = ["CONTROLLER_KINDS", "ControllerConfig", "build_controller"]

#: the controllers of the paper's comparison, in its order
CONTROLLER_KINDS = ("pid", "mpc", "cascade", "fusion")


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
            :func:`fmu_plant.params.well_for_layers` repeats the paper's 3 layers); a given one must be a
            scalar or have N values. None: the defaults as they are (the paper's 3 loops), lengths unchecked.
        """
        if not isinstance(data, Mapping):
            raise ControllerSettingsError(f"{where} must be a table, got {data!r}")
        parts = {"pid": PIDSettings, "mpc": MPCSettings, "cascade": CascadeSettings, "fusion": FusionSettings}
        unknown = sorted(set(data) - set(parts))
        if unknown:
            raise ControllerSettingsError(f"{where}: unknown table(s) {unknown}; valid: {sorted(parts)}")
        if n_loops is not None and (isinstance(n_loops, bool) or not isinstance(n_loops, int) or n_loops < 1):
            raise ControllerSettingsError(f"n_loops must be an integer >= 1, got {n_loops!r}")
        settings = {}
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
        for part in ("pid", "mpc", "cascade", "fusion"):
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


def build_controller(kind: str, model: Any, config: ControllerConfig | None = None) -> Controller:
    """A controller of ``kind`` ("pid", "mpc", "cascade" or "fusion") designed on ``model``.

    The cascade's structure is ``config.cascade.structure`` ("paper": :class:`PaperCascade`, "planned_output":
    :class:`PlannedOutputCascade`), the fusion's ``config.fusion.structure`` ("paper": :class:`PaperFusion`,
    "blend": :class:`BlendFusion`, whose cascade branch is always the planned-output cascade).

    Parameters
    ----------
    kind : str
    model : fmu_plant.linear.LinearModel
        The linear design model (operating point, static gain, step response, te).
    config : ControllerConfig, optional
    """
    cfg = config or ControllerConfig()
    n, te = model.n_layers, model.te
    if kind == "pid":
        return PID(cfg.pid, n, te)
    if kind not in CONTROLLER_KINDS:
        raise ControllerSettingsError(f"controller must be one of {list(CONTROLLER_KINDS)}, got {kind!r}")
    if kind == "mpc":
        return MPC.from_linear_model(model, cfg.mpc)
    dec = StaticDecoupler.from_linear_model(model) if cfg.cascade.decoupler == "static" else None
    pid = PID(cfg.pid, n, te)
    if kind == "cascade" and cfg.cascade.structure == "paper":
        return PaperCascade(model, pid, dec, cfg.mpc, cfg.cascade)
    if kind == "fusion" and cfg.fusion.structure == "paper":
        return PaperFusion(model, pid, dec, cfg.mpc, cfg.cascade, cfg.fusion)
    cascade = PlannedOutputCascade(MPC.from_linear_model(model, cfg.mpc), pid, dec, cfg.cascade)
    if kind == "cascade":
        return cascade
    return BlendFusion(cascade, cfg.fusion)
