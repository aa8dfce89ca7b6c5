"""``waterflood export``: the closed loop of a scenario as a folder any FMI master opens.

The folder holds

==============================  =====================================================================
``LayeredInjectionWell.fmu``    the plant, built for the scenario's plant (mismatch included) at rest
                                at its initial openings
``<Kind>Controller.fmu``        the controller FMU (PID, MPC, cascade or fusion) with the scenario's settings
``WaterfloodSetpoints.fmu``     the set-points r[i], the ground valve opening beta0 and the
                                disturbances d_<parameter> (:mod:`cosim.engines.source_fmu`)
``WaterfloodChannel.fmu``       with sampling anomalies only: the sampling channel between the plant and the
                                controller (:mod:`cosim.engines.channel_fmu`)
``OspSystemStructure.xml``      the system for OSP tools (libcosim, ``cosim``, Vico)
``<scenario>_<kind>.ssp``       the same system as an SSP 1.0 archive (the FMUs inside)
``waterflood_system.json``      what was exported (scenario, kind, te, files), listing every file
==============================  =====================================================================

Why this split. Set-points are signals: a source FMU connected to the controller's ``r[i]`` reproduces them in
every master, fmpy's SSP master (which has no events) included. The ground valve's opening is a signal too, an
output of the same source FMU connected to the plant input ``beta0``: a wave-code download (the scenario's
``[ground_valve]`` schedule) travels in the system. The disturbances change tunable plant parameters, and FMI 2.0
connects outputs to inputs only (libcosim refuses a parameter as a connection target; SSP 1.0 has parameter
connections for initialisation only): the plant has an offset input ``d_<parameter>`` per tunable parameter
(the effective parameter is P + d, :mod:`fmu_plant.variables`) and the source FMU outputs the offsets of the
disturbed ones. So no master sets anything between steps: libcosim, Ecos, fmpy's SSP master and FMUContainer
run the system as it is.

``native=True`` (``waterflood export --native``) writes the same system with Python-free FMUs under the same
names: the native plant (:mod:`fmu_plant.native`, FMI 2.0, with the offset inputs), the native controller
(:mod:`controllers.native`, FMI 2.0; the cascade and the fusion with every structure and decoupler) and the native
set-point source (:mod:`cosim.engines.native_source`, the signals of
:func:`cosim.engines.source_fmu.source_signals`), each built for linux64 with the system C compiler. The channel
FMU has no native build yet: a scenario with sampling anomalies is refused with ``native=True``.

The sampling anomalies (``[anomalies]``: drops, outages, bursts, delay, noise, quantisation) travel as the
channel FMU between the plant's flows and the controller's inputs; the system then steps at te/2
(:mod:`cosim.engines.system`), and reproduces our master exactly. Sampling jitter moves our master's sampling
instants, and with them the instants its commands reach the plant, off any fixed grid: the channel then carries
the commands too and takes every instant at the communication point nearest to it, on a finer grid
(:func:`cosim.engines.channel_fmu.channel_comm_step`), and the source's signals (set-points, disturbances, the
ground valve) change at the points nearest the jittered instants with our master's values there; a faithful
form, not an exact one (docs/FMI.md says how close). A jitter too close to te/2 for any communication step is
refused by name. The folder is written whole or not at all.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from fmu_plant.build import FMU_NAME, UNITS, build_fmu

from ..exceptions import CosimError
from ..fileio import OutputStage
from ..plant import CONTROLLER_FMU_KINDS, FmuController
from ..scenario import Scenario
from .channel_fmu import CHANNEL_FMU_NAME, build_channel_fmu, channel_comm_step, channel_table
from .osp_writer import OSP_FILE, osp_document
from .source_fmu import SETPOINT_FMU_NAME, build_setpoint_fmu
from .ssp_writer import write_ssp
from .system import CHANNEL_SAMPLE_TOLERANCE, SystemSpec, system_spec

__all__ = ["MANIFEST", "ExportedSystem", "check_exportable", "controller_fmu_name", "export_system"]

MANIFEST = "waterflood_system.json"
_KIND_IDENT = {kind: ident for ident, kind in CONTROLLER_FMU_KINDS.items()}


def controller_fmu_name(kind: str) -> str:
    """File name of the controller FMU of ``kind`` (its model identifier).

    Parameters
    ----------
    kind : str
        Controller kind: "pid", "mpc", "cascade" or "fusion".

    Returns
    -------
    str
        ``<ModelIdentifier>.fmu`` (``PIDController.fmu``, ...).
    """
    return f"{_KIND_IDENT[kind]}.fmu"


@dataclass(frozen=True)
class ExportedSystem:
    """An exported folder: where it is and what it holds.

    Parameters
    ----------
    folder : Path
        The folder holding the FMUs, ``OspSystemStructure.xml``, the SSP archive and the manifest.
    spec : SystemSpec
        The closed loop the folder holds.
    """

    folder: Path
    spec: SystemSpec

    @property
    def osp(self) -> Path:
        return self.folder / OSP_FILE

    @property
    def ssp(self) -> Path:
        return self.folder / f"{self.spec.name}.ssp"

    def fmu(self, component: str) -> Path:
        return self.folder / self.spec.component(component).fmu


def check_exportable(scenario: Scenario, kind: str) -> None:
    """Refuse what the exported system cannot reproduce: a sampling jitter too close to te/2 (no communication
    step holds it), an unknown controller kind.

    Parameters
    ----------
    scenario : Scenario
        The checked scenario.
    kind : str
        Controller kind: "pid", "mpc", "cascade" or "fusion".

    Raises
    ------
    CosimError
        An unknown ``kind``, or sampling anomalies the channel FMU cannot reproduce (named).
    """
    if kind not in _KIND_IDENT:
        raise CosimError(f"controller kind must be one of {sorted(_KIND_IDENT)}, got {kind!r}")
    if scenario.anomalies.any:
        channel_table(scenario)  # refuses jitter by name


def _build_controller_fmu(scenario: Scenario, kind: str, out_dir: Path, weights=None) -> Path:
    """The controller FMU of ``kind`` for ``scenario`` (its settings; the fusion weights ``weights``, else the
    scenario's), built into ``out_dir``."""
    from ..controller_fmus import build_scenario_fmus

    # with a sampling channel the controller samples half a step late; its own start value says so too, for a
    # master that reads the FMUs' start values but not the system's parameter bindings (FMUContainer)
    tolerance = CHANNEL_SAMPLE_TOLERANCE if scenario.anomalies.any else None
    return Path(build_scenario_fmus(scenario, out_dir, [kind], weights, sample_tolerance=tolerance)[kind])


def _build_native(
    scenario: Scenario, kind: str, at_rest, plant: Path, ctrl: Path | None, setpoints: Path, weights
) -> None:
    """The native plant, controller (unless ``ctrl`` is None: a given FMU) and set-point source of the system."""
    from controllers.native import NATIVE_KINDS, NativeBuildError, build_native_controller_fmu
    from fmu_plant.native import build_native_fmu

    from ..controller_fmus import scenario_fmu_spec
    from .native_source import build_native_source_fmu, scenario_signals

    if ctrl is not None and kind not in NATIVE_KINDS:
        raise CosimError(f"a native controller FMU is one of {list(NATIVE_KINDS)}, got {kind!r}")
    try:
        if ctrl is not None:  # first: a structure without a native runtime is refused before anything is compiled
            spec = scenario_fmu_spec(scenario, [kind], weights if kind == "fusion" else None)
            build_native_controller_fmu(
                kind, spec.model, spec.config, ctrl.parent, u_start=spec.u_start, y_start=spec.y_start,
                r_start=spec.r_start, sample_tolerance=spec.sample_tolerance, source=spec.source,
                stop_time=spec.stop_time, name=ctrl.name,
            )  # fmt: skip
        build_native_fmu(plant.parent, at_rest, "2", micro_step_s=scenario.te_s / 10.0, name=plant.name)
        signals = scenario_signals(scenario)  # source_signals: r[i], beta0, d_<parameter>
        build_native_source_fmu(signals, scenario.te_s, setpoints, stop_time=scenario.duration_s)
    except (NativeBuildError, ValueError) as exc:
        raise CosimError(f"the native FMUs of {scenario.name} could not be built: {exc}") from None


def _units() -> dict[str, dict[str, float]]:
    return {name: base for name, base in UNITS.items() if base is not None}


def export_system(
    scenario: Scenario,
    kind: str,
    out: str | os.PathLike,
    controller_fmu: str | os.PathLike | None = None,
    weights=None,
    native: bool = False,
) -> ExportedSystem:
    """Write the closed loop of ``scenario`` with the ``kind`` controller into the folder ``out``.

    Parameters
    ----------
    scenario : Scenario
        Anything :func:`check_exportable` accepts.
    kind : str
        "pid", "mpc", "cascade" or "fusion".
    out : path
        The folder (created if needed); the files of an earlier export there are replaced together.
    controller_fmu : path, optional
        A controller FMU of ``kind`` to use (checked against the scenario's loops and te); default: one built
        for the scenario.
    weights : sequence of float, optional
        Fusion weights of the built controller FMU (default: the scenario's, optimal or configured).
    native : bool
        Python-free FMUs: the native plant, controller and set-point source (FMI 2.0, C; see the module
        docstring); a given ``controller_fmu`` is used as it is.
    """
    if controller_fmu is not None and weights is not None:
        raise CosimError("weights are for a built controller FMU; a given one has its own (fusion.weights[i])")
    check_exportable(scenario, kind)
    if native and scenario.anomalies.any:
        raise CosimError(
            f"{scenario.source}: --native: the scenario has sampling anomalies ([anomalies]), whose channel FMU has no "
            "native build yet; export it without --native (the pythonfmu FMUs)"
        )
    if controller_fmu is not None:
        probe = FmuController(controller_fmu)
        try:
            probe.check_against(scenario.n_layers, scenario.te_s)
            if probe.kind != kind:
                name = Path(controller_fmu).name
                raise CosimError(f"the controller FMU {name} is a {probe.kind} controller, not {kind}")
        finally:
            probe.close()
    if scenario.plant is None:  # derived when the scenario is checked
        raise CosimError(f"{scenario.source}: the scenario has no plant (scenario.plant is None)")
    with OutputStage(out, manifest=MANIFEST) as stage:
        plant = stage.path(FMU_NAME)
        folder = plant.parent  # the stage's folder
        # the plant FMU's own defaults are the scenario's plant at rest at its initial openings, so that it starts
        # right in a tool that ignores the system's start values; the system files set them all the same
        at_rest = scenario.plant.replace(
            beta_init=tuple(scenario.initial_openings), beta0_init=float(scenario.ground_valve)
        )
        ctrl = stage.path(controller_fmu_name(kind))
        setpoints = stage.path(SETPOINT_FMU_NAME)
        if native:
            _build_native(
                scenario, kind, at_rest, plant, None if controller_fmu is not None else ctrl, setpoints, weights
            )
        else:
            build_fmu(folder, at_rest, micro_step_s=scenario.te_s / 10.0)
            comm_step = None
            if scenario.anomalies.jitter_s:  # the source's signals change at the points nearest the jittered instants
                comm_step = channel_comm_step(scenario.te_s, scenario.anomalies.jitter_s)
            build_setpoint_fmu(scenario, folder, comm_step)
        if controller_fmu is not None:
            shutil.copyfile(controller_fmu, ctrl)
        elif not native:
            built = _build_controller_fmu(scenario, kind, folder, weights)
            if built != ctrl:
                os.replace(built, ctrl)
        channel = None
        if scenario.anomalies.any:
            channel = stage.path(CHANNEL_FMU_NAME)
            build_channel_fmu(scenario, folder)
        spec = system_spec(scenario, kind, plant, ctrl, setpoints, channel)
        stage.path(OSP_FILE).write_bytes(osp_document(spec))
        write_ssp(spec, folder, stage.path(f"{spec.name}.ssp"), _units())
        manifest = {
            "format": "waterflood-cosim system 1",
            "scenario": scenario.name,
            "scenario_file": Path(scenario.source).name,
            "controller": kind,
            "native": bool(native),
            "te_s": spec.te_s,
            "comm_step_s": spec.comm_step_s,
            "stop_s": spec.stop_s,
            "n_layers": spec.n_layers,
            "disturbed_parameters": sorted({d.parameter for d in scenario.disturbances}),
            "components": {c.name: c.fmu for c in spec.components},
            "files": [*stage.names, MANIFEST],
        }
        stage.path(MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
        stage.commit()
    return ExportedSystem(Path(out), spec)
