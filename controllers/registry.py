"""The one registry of controller kinds: name, title, settings tables, design and FMU model identifier.

Everything that lists the controller kinds reads them from here: :func:`controllers.factory.build_controller`,
the controller FMUs (:mod:`controllers.fmu_variables`, :mod:`controllers.fmu_slave`, :mod:`controllers.fmu_build`),
the scenario parser (``[controllers] run``), the sweeps and the command line (``--controller``). A new kind is one
:class:`ControllerKind` entry in :data:`KINDS` plus its own module (and, for its FMU, a thin
:class:`controllers.fmu_slave.ControllerFmu` subclass named by its model identifier): docs/DEVELOPING.md.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from .base import Controller
from .cascade import PaperCascade, PlannedOutputCascade
from .config import SETTINGS_PARTS, ControllerConfig
from .decoupler import StateFeedbackDecoupler, StaticDecoupler
from .exceptions import ControllerSettingsError
from .fusion import BlendFusion, LiteralFusion, PaperFusion
from .model import DesignModel
from .mpc import MPC
from .pid import PID

__all__ = ["CONTROLLER_KINDS", "KINDS", "ControllerKind", "controller_kind"]


@dataclass(frozen=True)
class ControllerKind:
    """One controller kind of the paper's comparison."""

    name: str
    """Short name in scenario files, result tables, plots and on the command line (``"fusion"``)."""
    title: str
    """Name in tables and plot legends (``"Fusion"``)."""
    parts: tuple[str, ...]
    """The ``[controllers]`` settings tables it uses (the cascade's and the fusion's PID and MPC are branches)."""
    model_identifier: str
    """FMI model identifier of its controller FMU, the class name of its slave and the FMU's file stem."""
    build: Callable[[DesignModel, ControllerConfig], Controller]
    """Design the controller on a design model with the given settings."""
    description: str
    """One line for help texts and the FMU's description."""

    def __post_init__(self) -> None:
        unknown = [p for p in self.parts if p not in SETTINGS_PARTS]
        if unknown:
            raise ControllerSettingsError(f"controller kind {self.name!r}: unknown settings tables {unknown}")


def _decoupler(model: DesignModel, cfg: ControllerConfig) -> StaticDecoupler | StateFeedbackDecoupler | None:
    if cfg.cascade.decoupler == "state_feedback":
        return StateFeedbackDecoupler.from_linear_model(model)
    return StaticDecoupler.from_linear_model(model) if cfg.cascade.decoupler == "static" else None


def _pid(model: DesignModel, cfg: ControllerConfig) -> Controller:
    return PID(cfg.pid, model.n_layers, model.te)


def _mpc(model: DesignModel, cfg: ControllerConfig) -> Controller:
    return MPC.from_linear_model(model, cfg.mpc)


def _planned_output_cascade(model: DesignModel, cfg: ControllerConfig) -> PlannedOutputCascade:
    pid = PID(cfg.pid, model.n_layers, model.te)
    return PlannedOutputCascade(MPC.from_linear_model(model, cfg.mpc), pid, _decoupler(model, cfg), cfg.cascade)


def _cascade(model: DesignModel, cfg: ControllerConfig) -> Controller:
    """``cascade.structure``: "paper" (:class:`PaperCascade`) or "planned_output"."""
    if cfg.cascade.structure == "paper":
        dec = _decoupler(model, cfg)
        return PaperCascade(model, PID(cfg.pid, model.n_layers, model.te), dec, cfg.mpc, cfg.cascade)
    return _planned_output_cascade(model, cfg)


def _fusion(model: DesignModel, cfg: ControllerConfig) -> Controller:
    """``fusion.structure``: "paper" (:class:`PaperFusion`), "literal" (:class:`LiteralFusion`, Eq. 23b as
    printed) or "blend" (over the planned-output cascade)."""
    if cfg.fusion.structure in ("paper", "literal"):
        dec = _decoupler(model, cfg)
        pid = PID(cfg.pid, model.n_layers, model.te)
        cls = PaperFusion if cfg.fusion.structure == "paper" else LiteralFusion
        return cls(model, pid, dec, cfg.mpc, cfg.cascade, cfg.fusion)
    return BlendFusion(_planned_output_cascade(model, cfg), cfg.fusion)


#: the controller kinds, in the paper's order (its Table 3 rows)
KINDS: Mapping[str, ControllerKind] = MappingProxyType(
    {
        k.name: k
        for k in (
            ControllerKind("pid", "PID", ("pid",), "PIDController", _pid, "decoupled PID loops (Sec. 3.2)"),
            ControllerKind("mpc", "MPC", ("mpc",), "MPCController", _mpc, "multivariable DMC-MPC on OSQP (Sec. 3.1)"),
            ControllerKind(
                "cascade",
                "Cascade",
                ("pid", "mpc", "cascade"),
                "CascadeController",
                _cascade,
                "MPC-PID cascade (Sec. 3.3, Eq. 23-24)",
            ),
            ControllerKind(
                "fusion",
                "Fusion",
                ("pid", "mpc", "cascade", "fusion"),
                "FusionController",
                _fusion,
                "output-weighted MPC-PID fusion (Sec. 3.3, Eq. 22-28)",
            ),
        )
    }
)

#: the controller kinds' names, in the paper's order
CONTROLLER_KINDS: tuple[str, ...] = tuple(KINDS)


def controller_kind(name: str) -> ControllerKind:
    """The registered kind ``name``.

    Parameters
    ----------
    name : str
        "pid", "mpc", "cascade" or "fusion" (a key of :data:`KINDS`).

    Raises
    ------
    ControllerSettingsError
        ``name`` is not a registered kind (the message lists them).
    """
    kind = KINDS.get(name) if isinstance(name, str) else None
    if kind is None:
        raise ControllerSettingsError(f"controller must be one of {list(CONTROLLER_KINDS)}, got {name!r}")
    return kind
