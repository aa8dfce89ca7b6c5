"""Scenario files: what to simulate, validated and frozen.

A scenario is a TOML file (see the shipped ``cosim/scenarios/paper_flow_control.toml``; shipped scenarios can be
named instead of a path, :func:`find_scenario`). The well fixes the number of layers N (1 or more); every
per-layer value below is one number (for every layer) or a list of N numbers::

    name = "paper_flow_control"              # default: the file's name without .toml; a plain file name
                                             # (no / \\ : * ? " < > |, not starting with ".")
    description = "..."                      # optional
    well = "paper_3layer"                    # a shipped well by name, or a path relative to the scenario file
    reference = "table3"                     # optional: the paper's table to print next to ours
    te_s = 1.0                               # sampling period of the controllers, s (> 0)
    duration_s = 1200.0                      # a whole number of te_s
    seed = 1                                 # of every random anomaly (integer >= 0, default 0)
    io_delay_samples = 0                     # samples between the controller's command and the plant (default 0)

    [initial]                                # plant state at t = 0
    openings = [0.0, 0.0, 0.0]               # stem positions in [0, 1], per layer (default "well": the well's own)
    ground_valve = 1.0                       # in [0, 1] (default: the well's)

    [[setpoints]]                            # N tables, one per layer, in layer order; flows in m^3/h (>= 0)
    initial = 2.0
    changes = [{ type = "step", t_s = 150.0, value = 1.0 }]   # in time order
    # type "ramp": {t_s, duration_s, value};
    # type "square": {t_s, end_s, period_s, low, high, duty = 0.5, first = "high"} (a plain square wave);
    # type "wavecode": a frame sent by this layer (an upload), cosim.wavecode.schedule:
    #   {t_s, Ts_s, message = "..." or command = {address, value}, low and high or amplitude,
    #    code = "manchester" | "nrz", crc, preamble, invert}

    [[wavecode]]                             # or a frame as a table of its own (one or several); each is put
    layer = 3                                # into that layer's changes in time order
    t_s = 400.0
    Ts_s = 10.0
    command = { address = 3, value = 3000 }
    low = 3.0
    high = 3.7
    code = "nrz"

    [ground_valve]                           # the ground valve opening as a schedule (default: held at
    changes = [                              # initial.ground_valve); a wave code here is a download; also
        { type = "wavecode", t_s = 100.0, Ts_s = 4.0, command = { address = 3, value = 3100 }, low = 0.8, high = 1.0 },
    ]                                        # "step", "ramp", "square"; every level in [0, 1]

    [wellhead]                               # the sensors the decoders read (cosim.wavecode.config):
    te_s = 1.0                               # the wellhead recorder of Q and P0, its sampling period, its
    noise_std = { Q = 0.03, P0 = 0.005 }     # noise and resolution (m^3/h, MPa) and whether the scenario's
    quantization = { Q = 0.01, P0 = 0.001 }  # [anomalies] lose its samples too (its own draws)
    anomalies = true
    [downhole]                               # the distributor's gauge of P (downloads): te_s, noise_std = {P},
    noise_std = { P = 0.005 }                # quantization = {P}, anomalies

    [decoder]
    method = "threshold"                     # or "matched"
    uplink_signal = "Q"                      # or "P0"
    separation = "slots"                     # or "cancellation" (codes of several layers at once)

    [throughput]                             # the throughput search: layer, low, high, Ts_s ladder, frames (K),
    layer = 3                                # t_s, code, preamble, payload_bytes, crc, amplitude_Ts_s, swings,
                                             # worst_case, scenario_frames (cosim.wavecode.config)
    low = 3.0
    high = 3.7
    Ts_s = [30.0, 20.0, 12.0, 8.0]

    [[disturbances]]                         # tunable FMU parameters changed during the run (inside it)
    t_s = 450.0
    parameter = "pump_H0"                    # k[i], b[i], C0_max, pump_H0, pump_a, pump_Q_bep, pump_eta_max, p_supply
    scale = 0.9                              # or value = ... (exactly one of the two)
    ramp_s = 10.0                            # optional: reach it linearly over 10 s (default: at once)

    [anomalies]                              # sampling anomalies, all seeded
    jitter_s = 0.3                           # sampling instants t0 + k te + U(-jitter, +jitter), below te_s / 2
    drop_probability = 0.05                  # a sample is lost: the controller holds the last measurement
    outages = [{ t_s = 600.0, duration_s = 20.0 }]   # bursts of lost samples
    burst_probability = 0.0                  # a random outage starts at a sample ...
    burst_length = 5                         # ... and lasts this many samples
    delay_samples = 0                        # measurements reach the controller this many samples late
    noise_std = 0.0                          # m^3/h, per layer
    quantization = 0.0                       # m^3/h, 0 = none

    [mismatch]                               # plant = design model x factor (> 0), per layer (default 1)
    gain = [1.0, 1.0, 1.0]                   # nozzle throttling coefficient C (bore area)
    injectivity = [1.0, 1.0, 1.0]            # water absorption index (k / factor)
    delay = [1.0, 1.0, 1.0]                  # valve dead time tau_c
    dynamics = [1.0, 1.0, 1.0]               # actuator time scale (slower by the factor)

    [controllers]
    run = ["pid", "mpc", "cascade", "fusion"]  # which controllers `waterflood run --controller all` runs
    [controllers.pid]   /  [controllers.mpc]  /  [controllers.cascade]  /  [controllers.fusion]
    # settings of controllers.pid.PIDSettings etc. A per-loop setting is one number or N numbers; left out,
    # loop j takes the paper's value of loop (j - 1) mod 3 + 1 (the paper's 3 loops repeated, as
    # fmu_plant.scaling.well_for_layers repeats its 3 layers; controllers.config.ControllerConfig.from_dict).
    # fusion.weights may be "optimal" (Sec. 3.3, computed on the design model before the run);
    # mpc.total_flow_min may be "Pm": the whole-well flow at the well's safety pressure (cosim.design).

    [outputs]
    dir = "results/paper_flow_control"       # relative to the current directory (default results/<name>);
                                             # the one key that says where results go (any path)
    csv = true
    parquet = true
    plots = true

Wave codes (Sec. 2.1, Fig. 5; :mod:`cosim.wavecode`): a code must end inside the run and before the next change of
its schedule; codes of several layers that overlap must, with ``separation = "slots"``, send the same frame from
the same instant (same direction, or opposite with ``invert``), with ``"cancellation"`` differ in their protocol;
an upload and a download never overlap (the link is half duplex). A code may not ask for more than the wave-code
limit amplitude at its operating point (:mod:`cosim.wavecode.limits`, on the plant): the swing of a layer code
against the Fig. 5 amplitude of that nozzle's whole stroke, and both of its levels must be reachable with the
other layers at their set-points; a ground-valve code may not close the valve below the opening at which the
set-points are still reachable. When a scenario has wave codes and no ``[wellhead]`` / ``[downhole]`` table, the
sensors are ideal (no noise, sampled every ``te_s``, losing samples with the ``[anomalies]``).

``io_delay_samples`` says when a command reaches the plant. 0 (the default, the master's own coupling): the
opening computed from the flows at t_k is applied over [t_k, t_k+1). 1: it is applied one sample later, over
[t_k+1, t_k+2) (the scenario's initial openings over the first sample), which is how a fixed-step FMI master
couples a controller FMU and a plant FMU (libcosim, fmpy's SSP master and Ecos, checked in the tests; OMSimulator's
default master and most tools, by their documentation): both step from t_k with the values exchanged at t_k, so a
command computed in the step from t_k reaches the plant at t_k+1. Larger values model a longer transport delay
of the command. Either way the controller is told its own command (what it will see applied), as a controller FMU
in such a master is.

Every table rejects unknown keys (listing them); every value is checked and errors name the file and the field.
The parser (:func:`scenario_from_dict`) reads each section and computes nothing; each dataclass checks its own
values and :class:`Scenario` the relations between sections, so a :meth:`Scenario.replace` is checked like a
file. Everything a run derives from a scenario (the design model, ``"Pm"`` as a flow) is in :mod:`cosim.design`.

The package, by job: ``_values`` (the checks of single values), ``_schedules`` (set-point schedules and where
their wave codes sit), ``_sections`` (disturbances, anomalies, mismatch, outputs), ``_checks`` and
``_link_checks`` (the relations between sections, and those of the wave-code link), ``_scenario``
(:class:`Scenario`), ``_parse`` (:func:`scenario_from_dict`) and ``_files`` (reading files, the shipped ones).
"""

from ._files import find_scenario, find_shipped, load_scenario, read_toml, shipped_files, shipped_scenarios
from ._parse import scenario_from_dict
from ._scenario import Scenario
from ._schedules import Ramp, SetpointSchedule, Square, Step, WaveCodeSite
from ._sections import Anomalies, Disturbance, Mismatch, Outage, Outputs, tunable_parameter_names

__all__ = [
    "Anomalies",
    "Disturbance",
    "Mismatch",
    "Outage",
    "Outputs",
    "Ramp",
    "Scenario",
    "SetpointSchedule",
    "Square",
    "Step",
    "WaveCodeSite",
    "find_scenario",
    "find_shipped",
    "load_scenario",
    "read_toml",
    "scenario_from_dict",
    "shipped_files",
    "shipped_scenarios",
    "tunable_parameter_names",
]
