"""The scenario: every section's values, checked together and frozen."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from controllers.config import ControllerConfig
from fmu_plant.params import WellParams

from ..wavecode.config import DecoderConfig, DownholeSensor, ThroughputSpec, WellheadSensors
from ._checks import (
    check_anomalies,
    check_controller_settings,
    check_controllers,
    check_disturbances,
    check_initial,
    check_io_delay,
    check_names,
    check_outputs,
    check_plant,
    check_setpoints,
    check_timing,
    check_well,
    warn_unreachable_setpoints,
)
from ._link_checks import (
    check_codes_end_before_next_change,
    check_decoder,
    check_ground_valve,
    check_limits,
    check_overlaps,
    check_sensors,
    check_throughput,
)
from ._schedules import Change, SetpointSchedule, WaveCodeSite, operating_point, wave_code_sites
from ._sections import Anomalies, Disturbance, Mismatch, Outputs
from ._values import integer, located

__all__ = ["Scenario"]


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the package docstring for the file format).

    ``__post_init__`` checks the scenario's own values and every relation between its parts (the number of
    layers, the sampling period, the run's length); the parts check their own values. So a :meth:`replace`
    is checked exactly like a parsed file, and every check is written once.
    """

    name: str
    """The scenario's name (default: the file's name without .toml); a plain file name."""
    source: str
    """Where the scenario comes from (the file), named in every error."""
    well_file: str
    """The well file the scenario names, resolved (a path)."""
    well: WellParams
    """The design well (what the controllers are designed on)."""
    te_s: float
    """Sampling period of the controllers, s (> 0)."""
    duration_s: float
    """Length of the run, s: a whole number (>= 1) of sampling periods."""
    seed: int
    """Seed of every random anomaly (integer >= 0)."""
    controllers: tuple[str, ...]
    """The controller kinds a run runs, in order (``[controllers] run``)."""
    initial_openings: tuple[float, ...]
    """Nozzle stem positions at t = 0, fraction in [0, 1], one per layer (a number: every layer)."""
    ground_valve: float
    """Ground valve opening, fraction in [0, 1]."""
    setpoints: tuple[SetpointSchedule, ...]
    """One set-point schedule per layer, in layer order."""
    disturbances: tuple[Disturbance, ...]
    """In time order (sorted here, stable)."""
    anomalies: Anomalies
    """The sampling anomalies (all zero: clean sampling)."""
    mismatch: Mismatch
    """How the plant differs from the design well (all ones: no mismatch)."""
    controller_config: ControllerConfig
    """The controller settings as configured (per-loop settings: one value per layer, or a number).
    :func:`cosim.design.controller_config` gives the settings a run uses."""
    fusion_weights: str
    """"fixed" (the configured weights), "optimal" or "closed_form" (computed on the design model before the run by
    the exact evaluation or the paper's closed form, :data:`controllers.config.WEIGHT_RULES`)."""
    outputs: Outputs
    """Which result files a run writes, and where."""
    description: str = ""
    """One line on what the scenario shows (``waterflood scenarios`` prints it)."""
    reference: str | None = None
    """Name of the paper's table the results are compared with (a key of
    :data:`controllers.paper.REFERENCE_TABLES`), or None."""
    total_flow_min_at: str | None = None
    """"Pm": the MPC's whole-well flow floor (``controllers.mpc.total_flow_min``) is the flow at the well's
    safety pressure Pm, worked out where the model is built (:func:`cosim.design.controller_config`); None:
    ``controller_config.mpc.total_flow_min`` as configured."""
    plant: WellParams | None = None
    """The plant's parameters: the design well with the mismatch applied (derived when None)."""
    ground_valve_changes: tuple[Change, ...] = ()
    """Changes of the ground valve opening from ``ground_valve`` (fractions in [0, 1], in time order; empty:
    held). A wave code here is a download."""
    wellhead: WellheadSensors | None = None
    """The wellhead recorder uploads are decoded from (ideal sensors when the scenario has uploads and no
    ``[wellhead]`` table; None without uploads or table: the master records no wellhead signals)."""
    downhole: DownholeSensor | None = None
    """The distributor's pressure gauge downloads are decoded from (ideal when needed and not given)."""
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    """How the codes of a run are decoded."""
    throughput: ThroughputSpec | None = None
    """What the throughput search sends (None: the scenario has no ``[throughput]`` table)."""
    io_delay_samples: int = 0
    """Samples from a controller's command to the plant (>= 0): 0 applies the opening computed at t_k over
    [t_k, t_k+1), 1 over [t_k+1, t_k+2) as a fixed-step FMI master does (see the package docstring)."""
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    """The parsed TOML, kept for the results' metadata."""

    def __post_init__(self) -> None:
        with located(self.source, ": "):
            plant = self._check_sections()
            self._check_link(plant)
        warn_unreachable_setpoints(self.setpoints, plant, self.source)  # a run that goes, but not as asked

    def _set(self, **values: Any) -> None:
        """Store checked (normalised) values on the frozen scenario."""
        for name, value in values.items():
            object.__setattr__(self, name, value)

    def _check_sections(self) -> WellParams:
        """The top level, the controllers, the initial state, the set-points, the anomalies, the mismatch and
        the plant, the disturbances and the outputs, in that order; the plant."""
        check_names(self.name, self.description, self.reference)
        n = check_well(self.well)
        te, duration = check_timing(self.te_s, self.duration_s)
        self._set(te_s=te, duration_s=duration)
        self._set(seed=integer("seed", self.seed), io_delay_samples=integer("io_delay_samples", self.io_delay_samples))
        self._set(controllers=check_controllers(self.controllers))
        check_controller_settings(self.controller_config, self.fusion_weights, self.total_flow_min_at, n)
        openings, ground_valve = check_initial(self.initial_openings, self.ground_valve, n)
        self._set(initial_openings=openings, ground_valve=ground_valve)
        self._set(setpoints=check_setpoints(self.setpoints, n))
        self._set(anomalies=check_anomalies(self.anomalies, te, n))
        mismatch, plant = check_plant(self.mismatch, self.well, self.plant)
        self._set(mismatch=mismatch, plant=plant)
        self._set(disturbances=check_disturbances(self.disturbances, plant))
        check_outputs(self.outputs)
        self._set(io_delay_samples=check_io_delay(self.io_delay_samples, round(duration / te)))
        return plant

    def _check_link(self, plant: WellParams) -> None:
        """The wave-code link with the rest of the scenario: the ground valve's schedule, the sensors, the
        decoder, codes at once, the limit amplitude and the throughput search (see the package docstring)."""
        valve = check_ground_valve(self.ground_valve, self.ground_valve_changes)
        self._set(ground_valve_changes=valve.changes)
        check_codes_end_before_next_change(self.setpoints, valve)
        sites = self.wave_codes
        self._set(**check_sensors(self.wellhead, self.downhole, sites, self.te_s))
        check_decoder(self.decoder)
        check_overlaps(sites, self.decoder.separation)
        check_limits(plant, self.setpoints, self.ground_valve_schedule, sites)
        check_throughput(self.throughput, plant, self.setpoints, self.ground_valve)

    @cached_property
    def ground_valve_schedule(self) -> SetpointSchedule:
        """The ground valve opening as a schedule: ``ground_valve`` with ``ground_valve_changes`` (fractions in
        [0, 1]). Derived from those two fields (so a pickled copy or a :meth:`replace` has its own), computed
        once."""
        return SetpointSchedule(self.ground_valve, self.ground_valve_changes)

    def operating_point(self, t: float, sites: Sequence[WaveCodeSite] = ()) -> tuple[np.ndarray, float]:
        """The operating point of codes starting at ``t``: the set-points under the codes ``sites`` (every other
        layer's at ``t``), m^3/h, and the ground valve opening (under a download among ``sites``)."""
        return operating_point(self.setpoints, self.ground_valve_schedule, t, sites)

    @property
    def wave_codes(self) -> tuple[WaveCodeSite, ...]:
        """Every wave code of the scenario, uploads and downloads, in time order (stable)."""
        return wave_code_sites(self.setpoints, self.ground_valve_changes)

    def ground_valve_at(self, t: float) -> float:
        """Ground valve opening at time ``t``, fraction 0..1."""
        return self.ground_valve_schedule.value(t)

    @property
    def n_layers(self) -> int:
        return self.well.n_layers

    @property
    def n_steps(self) -> int:
        """Number of control samples."""
        return round(self.duration_s / self.te_s)

    def setpoints_at(self, t: float) -> np.ndarray:
        """Set-points of every layer at time ``t``, m^3/h."""
        return np.array([s.value(t) for s in self.setpoints])

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (e.g. a shorter duration for a test), checked like a parsed file.
        A new well or mismatch without a new plant derives the plant again."""
        if ("well" in changes or "mismatch" in changes) and "plant" not in changes:
            changes["plant"] = None
        return dataclasses.replace(self, **changes)
