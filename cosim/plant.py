"""The plant as the master sees it: the built FMU through fmpy (a real FMI 2.0 step loop), or the same slave
class called in-process (for comparison and calibration). Both are driven through FMI variable names.

A controller FMU (:class:`FmuController`) is driven through fmpy the same way and offers the controllers'
interface (``reset``, ``step``, ``observe_applied``, ``info``), so the master's loop takes either.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from abc import ABC, abstractmethod
from collections.abc import Mapping
from ctypes import byref
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.fmu_variables import variable_table as controller_variable_table
from controllers.registry import KINDS
from fmu_plant.params import WellParams
from fmu_plant.variables import parameter_values, variable_table

from .exceptions import MasterError
from .unpack import unpack_fmu

if TYPE_CHECKING:
    from fmu_plant.slave import LayeredInjectionWell

__all__ = [
    "CONTROLLER_FMU_KINDS",
    "FmuController",
    "FmuPlant",
    "InProcessPlant",
    "PlantBackend",
    "controller_output_columns",
    "output_names",
    "plant_parameters",
]


def output_names(n_layers: int) -> list[str]:
    """FMI names of every plant output, in model order.

    Parameters
    ----------
    n_layers : int
        Layers of the plant.
    """
    return [s.name for s in variable_table(n_layers) if s.kind == "output"]


def plant_parameters(params: WellParams, initial_openings, micro_step_s: float) -> dict[str, float]:
    """FMI parameter values that make the FMU the plant ``params`` at rest at ``initial_openings``.

    Parameters
    ----------
    params : WellParams
        The plant.
    initial_openings : array_like
        The stems' positions at rest, fraction 0..1 per layer.
    micro_step_s : float
        The FMU's internal integration step, s.
    """
    return parameter_values(params, initial_openings, micro_step_s)


class PlantBackend(ABC):
    """Uniform access to the plant: names are FMI variable names."""

    n_layers: int
    vr: dict[str, int]
    """Value reference of every FMI variable, by name."""

    @abstractmethod
    def start(self, t0: float, parameters: Mapping[str, float], inputs: Mapping[str, float]) -> None:
        """Instantiate, set parameters and start inputs, initialise at ``t0``."""

    @abstractmethod
    def set_inputs(self, beta: np.ndarray, beta0: float) -> None:
        """Nozzle opening commands and ground valve opening from now on."""

    @abstractmethod
    def set_parameter(self, name: str, value: float) -> None:
        """Change a tunable parameter (takes effect in the next step)."""

    @abstractmethod
    def get_refs(self, refs: list[int]) -> np.ndarray:
        """Current values of the variables with value references ``refs``."""

    def value_references(self, names: list[str]) -> list[int]:
        """Value references of variables, by name (look them up once, outside a step loop)."""
        return [self.vr[n] for n in names]

    def get(self, names: list[str]) -> np.ndarray:
        """Current values of variables, by name."""
        return self.get_refs(self.value_references(names))

    @abstractmethod
    def do_step(self, t: float, h: float) -> None:
        """Advance from ``t`` by ``h``; :class:`MasterError` (with the FMU's log) if the FMU refuses."""

    @abstractmethod
    def close(self) -> None:
        """Terminate and free the instance."""

    def __enter__(self) -> PlantBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: instance name -> the log of the live instance of that name (fmpy's native logger proxy keeps one logger per
#: process, the last one registered, so every callback dispatches each message by its instance name)
_FMU_LOGS: dict[str, list[tuple[int, str]]] = {}


def _fmpy_callbacks(log: list[tuple[int, str]], instance_name: str):
    """fmpy callbacks under which every message of the instance ``instance_name`` is appended to ``log`` as
    (status, text); returns (callbacks, keep): ``keep`` must stay referenced as long as the instance lives (the
    ctypes callbacks). Live instances need distinct names (the master's plant is "well", its controller
    "controller")."""
    from fmpy import calloc, free
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    from fmpy.logging import addLoggerProxy

    _FMU_LOGS[instance_name] = log

    def logger(component, instance, status, category, message):  # noqa: ARG001 - the FMI logger's signature
        name = instance.decode("utf-8", "replace") if instance else ""
        target = _FMU_LOGS.get(name)
        if target is not None:
            target.append((int(status), message.decode("utf-8", "replace")))

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(cb))
    return cb, (cb, logger)


def _model_description(path: Path, what: str, hint: str):
    """The model description of the co-simulation FMU at ``path`` (``what`` it should be; ``hint``: how to get
    one), or a :class:`MasterError` saying why it cannot be used."""
    from fmpy import read_model_description

    if not path.is_file():
        raise MasterError(f"{what} {path} not found ({hint})")
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # fmpy raises plain exceptions for broken archives
        raise MasterError(f"{path} is not a readable FMU: {exc}") from None
    if md.coSimulation is None:
        raise MasterError(f"{path} has no co-simulation interface")
    return md


class FmuPlant(PlantBackend):
    """The plant FMU through fmpy's ``FMU2Slave`` (fmi2DoStep at every sample).

    Parameters
    ----------
    fmu_path : str or path
        An FMI 2.0 co-simulation ``LayeredInjectionWell`` FMU (the pythonfmu plant or the FMI 2.0 native one); it
        is unpacked under a plain path, removed again at :meth:`close` or by the next run after a kill.
    instance_name : str
        The FMU instance's name (in its log messages).
    """

    def __init__(self, fmu_path: str | Path, instance_name: str = "well") -> None:
        path = Path(fmu_path)
        self.md = _model_description(path, "plant FMU", "build it with: python build_fmu.py")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.n_layers = sum(1 for name in self.vr if name.startswith("q["))
        if self.n_layers < 1 or "beta0" not in self.vr:
            raise MasterError(f"{path} is not a LayeredInjectionWell FMU (no q[i] outputs / beta0 input)")
        self.path = path
        self.instance_name = instance_name
        self._unzip: str | None = unpack_fmu(path)  # a plain path, cleaned after a kill (cosim.unpack)
        self._fmu: Any = None  # fmpy's FMU2Slave (untyped) while an instance lives
        self.log: list[tuple[int, str]] = []

    def _callbacks(self):
        cb, self._keep = _fmpy_callbacks(self.log, self.instance_name)
        return cb

    def _last_messages(self, n: int = 3) -> str:
        msgs = [m for s, m in self.log[-n:] if s >= 2]
        return ("; FMU log: " + " | ".join(msgs)) if msgs else ""

    def start(self, t0, parameters, inputs) -> None:
        from fmpy.fmi2 import FMU2Slave

        unknown = sorted((set(parameters) | set(inputs)) - set(self.vr))
        if unknown:
            raise MasterError(f"the FMU {self.path.name} has no variable(s) {unknown}")
        self._fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self._unzip,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=self.instance_name,
        )
        self._fmu.instantiate(callbacks=self._callbacks(), loggingOn=True)
        self._initialise(t0, parameters, inputs)
        self._beta_vr = [self.vr[f"beta[{i + 1}]"] for i in range(self.n_layers)] + [self.vr["beta0"]]
        # the per-sample calls reuse their ctypes arrays: fmi2SetReal of the openings, fmi2GetReal of a list
        # of references (the same FMI calls as FMU2Slave.setReal / getReal, without building the arrays)
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        self._real_array = fmi2Real
        self._vr_array = fmi2ValueReference
        self._beta_refs = (fmi2ValueReference * len(self._beta_vr))(*self._beta_vr)
        self._beta_buf = (fmi2Real * len(self._beta_vr))()
        self._get_bufs: dict[tuple[int, ...], tuple[Any, Any]] = {}

    def _initialise(self, t0, parameters, inputs) -> None:
        """Set up the experiment at ``t0``, the start values, and leave initialisation mode (an instance that
        is instantiated or reset)."""
        from fmpy.fmi1 import FMICallException

        self._fmu.setupExperiment(startTime=t0)
        self._fmu.enterInitializationMode()
        values = {**parameters, **inputs}
        names = list(values)
        try:  # the pythonfmu plant logs a refused value; the native plant also answers fmi2Error
            self._fmu.setReal([self.vr[n] for n in names], [float(values[n]) for n in names])
        except FMICallException:
            pass
        errors = [m for s, m in self.log if s >= 3]
        if errors:
            raise MasterError(f"the FMU rejected start values: {' | '.join(errors)}")
        try:
            self._fmu.exitInitializationMode()
        except FMICallException as exc:  # the native plant checks the parameters together here
            raise MasterError(
                f"fmi2ExitInitializationMode returned status {exc.status}{self._last_messages()}"
            ) from None

    def set_inputs(self, beta, beta0) -> None:
        from fmpy.fmi1 import FMICallException

        values = [*map(float, beta), float(beta0)]
        if len(values) != len(self._beta_vr):
            raise MasterError(f"set_inputs: expected {self.n_layers} nozzle openings, got {len(values) - 1}")
        buf = self._beta_buf
        buf[:] = values
        fmu = self._fmu
        try:
            fmu.fmi2SetReal(fmu.component, self._beta_refs, len(values), buf)
        except FMICallException as exc:  # the native plant refuses a bad opening at once
            raise MasterError(
                f"fmi2SetReal of the openings returned status {exc.status}{self._last_messages()}"
            ) from None

    def set_parameter(self, name, value) -> None:
        if name not in self.vr:
            raise MasterError(f"the FMU has no parameter {name!r}")
        from fmpy.fmi1 import FMICallException

        n_err = sum(1 for s, _ in self.log if s >= 3)
        try:
            self._fmu.setReal([self.vr[name]], [float(value)])
        except FMICallException:  # the native plant answers fmi2Error (and logs why)
            pass
        if sum(1 for s, _ in self.log if s >= 3) > n_err:
            raise MasterError(f"the FMU rejected {name} = {value!r}{self._last_messages()}")

    def get_refs(self, refs: list[int]) -> np.ndarray:
        key = tuple(refs)
        arrays = self._get_bufs.get(key)
        if arrays is None:  # the first read of this list: its arrays, kept for the next ones
            if len(self._get_bufs) >= 32:  # a few lists are read again and again; any others are not kept long
                self._get_bufs.clear()
            arrays = self._get_bufs[key] = ((self._vr_array * len(key))(*key), (self._real_array * len(key))())
        vrs, buf = arrays
        fmu = self._fmu
        fmu.fmi2GetReal(fmu.component, vrs, len(key), buf)  # raises FMICallException on an error, as getReal
        return np.frombuffer(buf, dtype=np.float64).copy()

    def do_step(self, t, h) -> None:
        from fmpy.fmi1 import FMICallException

        try:
            fmu = self._fmu
            fmu.fmi2DoStep(fmu.component, t, h, 1)  # as FMU2Slave.doStep (noSetFMUStatePriorToCurrentPoint True)
        except FMICallException as exc:
            msg = f"fmi2DoStep(t={t!r}, h={h!r}) returned status {exc.status}{self._last_messages()}"
            raise MasterError(msg) from None

    def close(self) -> None:
        if self._fmu is not None:
            try:
                self._fmu.terminate()
            finally:
                self._fmu.freeInstance()
                self._fmu = None
        if self._unzip:
            shutil.rmtree(self._unzip, ignore_errors=True)
            self._unzip = None


class InProcessPlant(PlantBackend):
    """The same slave class as inside the FMU, called directly (no FMI boundary).

    Parameters
    ----------
    params : WellParams
        The well the slave simulates (written to its resources folder as the FMU's defaults).
    instance_name : str
        The slave instance's name (in its log messages).
    """

    def __init__(self, params: WellParams, instance_name: str = "well") -> None:
        from fmu_plant.slave import DEFAULTS_FILE, LayeredInjectionWell

        # the slave reads its default well from its resources folder, as inside the FMU
        self._resources = tempfile.mkdtemp(prefix="wf_inproc_")
        Path(self._resources, DEFAULTS_FILE).write_text(json.dumps({"params": params.to_dict(), "micro_step": 0.1}))
        slave = LayeredInjectionWell(instance_name=instance_name, resources=self._resources)
        self._slave: LayeredInjectionWell | None = slave
        self.n_layers = params.n_layers
        self.vr = {v.name: vr for vr, v in slave.vars.items()}
        self._beta_vr = [self.vr[f"beta[{i + 1}]"] for i in range(self.n_layers)] + [self.vr["beta0"]]

    def _live(self) -> LayeredInjectionWell:
        if self._slave is None:
            raise MasterError("the in-process plant is closed")
        return self._slave

    def _errors(self) -> list[str]:
        queue = self._live().log_queue
        msgs = [m.msg for m in queue if int(m.status) >= 2]
        queue.clear()
        return msgs

    def start(self, t0, parameters, inputs) -> None:
        s = self._live()
        s.setup_experiment(t0)
        s.enter_initialization_mode()
        values = {**parameters, **inputs}
        s.set_real([self.vr[n] for n in values], [float(v) for v in values.values()])
        errors = self._errors()
        if errors:
            raise MasterError(f"the plant rejected start values: {' | '.join(errors)}")
        s.exit_initialization_mode()

    def set_inputs(self, beta, beta0) -> None:
        self._live().set_real(self._beta_vr, [*map(float, beta), float(beta0)])

    def set_parameter(self, name, value) -> None:
        self._live().set_real([self.vr[name]], [float(value)])
        errors = self._errors()
        if errors:
            raise MasterError(f"the plant rejected {name} = {value!r}: {' | '.join(errors)}")

    def get_refs(self, refs: list[int]) -> np.ndarray:
        return np.array(self._live().get_real(refs))

    def do_step(self, t, h) -> None:
        if not self._live().do_step(t, h):
            raise MasterError(f"do_step(t={t!r}, h={h!r}) refused: {' | '.join(self._errors())}")

    def close(self) -> None:
        self._slave = None
        shutil.rmtree(self._resources, ignore_errors=True)


#: model identifier of each controller FMU -> the controller kind it implements (:data:`controllers.registry.KINDS`)
CONTROLLER_FMU_KINDS: dict[str, str] = {k.model_identifier: k.name for k in KINDS.values()}


def controller_output_columns(kind: str, n_loops: int, output_names: list[str]) -> list[tuple[str, str]]:
    """(FMU output, ``info`` key) of a controller FMU's internal outputs (every output but ``u[i]``).

    The key is the in-process controller's ``info`` key of the same quantity (the FMU's variable table,
    :func:`controllers.fmu_variables.variable_table`), so a run with the FMU records the internals in the same
    ``ctrl.*`` columns as a run with the in-process controller; an output the table does not know, or that has
    no in-process counterpart (``samples``), keeps its FMI name, and so does an output whose key is the name of
    another output (the nested FMUs' ``u_m[i]``, next to ``mpc.u_m[i]``).

    Parameters
    ----------
    kind : str
        The controller FMU's kind ("pid", "mpc", "cascade", "fusion").
    n_loops : int
        Its loops N.
    output_names : list of str
        The FMU's output variables, in model order.
    """
    keys = {s.name: s.key for s in controller_variable_table(kind, n_loops) if s.kind == "output"}
    names = set(output_names)
    out, seen = [], set()
    for name in output_names:
        if _is_indexed(name, "u"):
            continue
        key = keys.get(name) or name
        if key != name and key in names:  # another output is that quantity under its own name: keep ours
            key = name
        if key not in seen:
            seen.add(key)
            out.append((name, key))
    return out


class FmuController:
    """A controller FMU through fmpy's ``FMU2Slave``, with the controllers' interface.

    The FMU (FMI 2.0 co-simulation, :mod:`controllers.fmu_slave`) has inputs ``y[i]`` (measured layer flow,
    m^3/h) and ``r[i]`` (set-point, m^3/h), the output ``u[i]`` (opening command, 0..1) and its internals as
    further outputs; a ``fmi2DoStep`` of one sampling period from a sampling instant computes ``u`` from the
    inputs present at its start. :meth:`reset` instantiates it and initialises it with ``y[i]`` set to the
    measured flows and ``u_start[i]`` to the applied openings (the controller starts there, bumpless);
    :meth:`step` sets the inputs, steps the FMU over one period of its own nominal grid (``k te``, whatever the
    plant's jittered sampling instants: the control law does not depend on time) and reads ``u`` and every
    internal output (:attr:`info`, keys as the in-process controller's, :func:`controller_output_columns`).
    The FMU applies its own command; :meth:`observe_applied` has nothing to tell it.

    Parameters
    ----------
    fmu_path : path
        The controller FMU.
    instance_name : str
    """

    def __init__(self, fmu_path: str | os.PathLike, instance_name: str = "controller") -> None:
        path = Path(fmu_path)
        self.md = _model_description(path, "controller FMU", "build one with: waterflood build-fmu --controllers")
        ident = self.md.coSimulation.modelIdentifier
        if ident not in CONTROLLER_FMU_KINDS:
            raise MasterError(
                f"{path} is not a controller FMU of this project: model identifier {ident!r}, expected one of "
                f"{sorted(CONTROLLER_FMU_KINDS)}"
            )
        self.kind = CONTROLLER_FMU_KINDS[ident]
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.n_loops = sum(1 for v in self.md.modelVariables if v.causality == "output" and _is_indexed(v.name, "u"))
        n = self.n_loops
        missing = [
            name
            for i in range(1, n + 1)
            for name, causality in (
                (f"y[{i}]", "input"),
                (f"r[{i}]", "input"),
                (f"u[{i}]", "output"),
                (f"u_start[{i}]", "parameter"),
            )
            if name not in self.variables or self.variables[name].causality != causality
        ]
        if "te" not in self.variables:
            missing.append("te")
        if n < 1 or missing:
            raise MasterError(
                f"{path} lacks the controller interface (inputs y[i], r[i], output u[i], parameters u_start[i], "
                f"te for i = 1..{max(n, 1)}): missing {missing or ['u[1]']}"
            )
        self.te_s = _controller_period(self.md, path)
        self.path = path
        self.instance_name = instance_name
        self._u_refs = [self.vr[f"u[{i + 1}]"] for i in range(n)]
        self._in_refs = [self.vr[f"y[{i + 1}]"] for i in range(n)] + [self.vr[f"r[{i + 1}]"] for i in range(n)]
        self._u0_refs = [self.vr[f"u_start[{i + 1}]"] for i in range(n)]
        outputs = [v.name for v in self.md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.internal = controller_output_columns(self.kind, n, outputs)
        """(FMU output, ``info`` key) of every internal output."""
        self._int_refs = [self.vr[name] for name, _ in self.internal]
        self._int_keys = [key for _, key in self.internal]
        self._unzip: str | None = unpack_fmu(path)  # a plain path, cleaned after a kill (cosim.unpack)
        self._fmu: Any = None  # fmpy's FMU2Slave (untyped) while an instance lives
        self._k = 0
        self._info: dict[str, float] = {}
        self.log: list[tuple[int, str]] = []

    @property
    def parameters(self) -> dict[str, float | int]:
        """The start value of every parameter of the FMU (the settings it was built with), by FMI name."""
        out: dict[str, float | int] = {}
        for v in self.md.modelVariables:
            if v.causality == "parameter" and v.start is not None:
                out[v.name] = int(v.start) if v.type == "Integer" else float(v.start)
        return out

    @property
    def weights(self) -> np.ndarray | None:
        """The fusion weights (``fusion.weights[i]``), None for the other kinds."""
        p = self.parameters
        names = [f"fusion.weights[{i + 1}]" for i in range(self.n_loops)]
        return np.array([p[k] for k in names]) if all(k in p for k in names) else None

    @property
    def meta(self) -> dict:
        """What ran: the FMU's file, model identifier, GUID, te and the start value of every parameter."""
        return {
            "file": self.path.name,
            "model_identifier": self.md.coSimulation.modelIdentifier,
            "guid": self.md.guid,
            "kind": self.kind,
            "te_s": self.te_s,
            "parameters": self.parameters,
        }

    def check_against(self, n_layers: int, te_s: float) -> None:
        """The FMU must control ``n_layers`` loops at the sampling period ``te_s``."""
        build = "build one for this scenario: waterflood build-fmu --controllers --scenario FILE"
        if self.n_loops != n_layers:
            raise MasterError(
                f"the controller FMU {self.path.name} has {self.n_loops} loops but the scenario's well has "
                f"{n_layers} layers: {build}"
            )
        if not math.isclose(self.te_s, te_s, rel_tol=1e-12, abs_tol=0.0):
            raise MasterError(
                f"the controller FMU {self.path.name} samples every te = {self.te_s:g} s but the scenario's te_s "
                f"is {te_s:g} s: {build}"
            )

    def _last_messages(self, n: int = 3) -> str:
        msgs = [m for s, m in self.log[-n:] if s >= 2]
        return ("; FMU log: " + " | ".join(msgs)) if msgs else ""

    def reset(self, u0, y0) -> None:
        """Instantiate and initialise the FMU with ``y[i] = y0`` (the flows measured at the start) and
        ``u_start[i] = u0`` (the openings applied then): the controller starts there (bumpless)."""
        from fmpy.fmi2 import FMU2Slave

        self.close_instance()
        self._fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self._unzip,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=self.instance_name,
        )
        cb, self._keep = _fmpy_callbacks(self.log, self.instance_name)
        self._fmu.instantiate(callbacks=cb, loggingOn=True)
        self._fmu.setupExperiment(startTime=0.0)
        self._fmu.enterInitializationMode()
        n = self.n_loops
        self._fmu.setReal(self._in_refs[:n] + self._u0_refs, [*map(float, y0), *map(float, u0)])
        errors = [m for s, m in self.log if s >= 3]
        if errors:
            raise MasterError(f"the controller FMU rejected its start values: {' | '.join(errors)}")
        self._fmu.exitInitializationMode()
        errors = [m for s, m in self.log if s >= 3]
        if errors:
            raise MasterError(f"the controller FMU cannot start: {' | '.join(errors)}")
        te = self._fmu.getReal([self.vr["te"]])[0]
        if not math.isclose(te, self.te_s, rel_tol=1e-12, abs_tol=0.0):
            raise MasterError(
                f"the controller FMU {self.path.name} reports te = {te!r} s, its DefaultExperiment {self.te_s!r} s"
            )
        self._k = 0
        self._info = {}

    def step(self, t: float, y, r) -> np.ndarray:  # noqa: ARG002 - the controllers' interface; the FMU keeps its grid
        """One sample: inputs ``y``, ``r`` (m^3/h), one ``fmi2DoStep`` of te on the FMU's grid, the command ``u``."""
        from fmpy.fmi1 import FMICallException

        if self._fmu is None:
            raise MasterError("FmuController.step called before reset(u0, y0)")
        self._fmu.setReal(self._in_refs, [*map(float, y), *map(float, r)])
        t_fmu = self._k * self.te_s
        try:
            self._fmu.doStep(currentCommunicationPoint=t_fmu, communicationStepSize=self.te_s)
        except FMICallException as exc:
            msg = f"fmi2DoStep(t={t_fmu!r}, h={self.te_s!r}) returned status {exc.status}{self._last_messages()}"
            raise MasterError(msg) from None
        self._k += 1
        u = np.array(self._fmu.getReal(self._u_refs))
        values = self._fmu.getReal(self._int_refs) if self._int_refs else []
        self._info = dict(zip(self._int_keys, map(float, values), strict=True))
        return u

    def observe_applied(self, u) -> None:
        """Nothing to tell: the FMU takes its own command as applied (as in any FMI master)."""

    @property
    def info(self) -> dict[str, float]:
        """Every internal output after the last step, by the in-process ``info`` key."""
        return dict(self._info)

    def close_instance(self) -> None:
        """Terminate and free the FMU instance (the unpacked FMU stays for another :meth:`reset`)."""
        if self._fmu is not None:
            try:
                self._fmu.terminate()
            finally:
                self._fmu.freeInstance()
                self._fmu = None

    def close(self) -> None:
        """Terminate and free the instance and remove the unpacked FMU."""
        self.close_instance()
        if self._unzip:
            shutil.rmtree(self._unzip, ignore_errors=True)
            self._unzip = None


def _is_indexed(name: str, base: str) -> bool:
    """``name`` is ``base[i]`` with a whole number i >= 1."""
    head, sep, tail = name.partition("[")
    return head == base and sep == "[" and tail.endswith("]") and tail[:-1].isdigit() and int(tail[:-1]) >= 1


def _controller_period(md, path: Path) -> float:
    """The sampling period of a controller FMU: the step size of its DefaultExperiment (its ``te``), s."""
    de = md.defaultExperiment
    step: Any = None if de is None else de.stepSize
    try:
        te = float(step)
    except (TypeError, ValueError):
        raise MasterError(
            f"{path} states no sampling period (DefaultExperiment stepSize): not a controller FMU of this project"
        ) from None
    if not (math.isfinite(te) and te > 0):
        raise MasterError(f"{path}: the sampling period (DefaultExperiment stepSize) must be > 0 s, got {step!r}")
    return te
