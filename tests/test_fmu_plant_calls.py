"""The master's per-sample FMI calls on the plant FMU (:class:`cosim.plant.FmuPlant`): its reused ctypes arrays
give what fmpy's ``FMU2Slave.getReal`` / ``setReal`` / ``doStep`` give, bit for bit, and refuse what they do."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.exceptions import MasterError
from cosim.master import output_names, plant_parameters
from cosim.plant import FmuPlant
from cosim.scenario import load_scenario

pytestmark = pytest.mark.fmu


def _started(path):
    sc = load_scenario("paper_flow_control")
    plant = FmuPlant(path)
    inputs = {f"beta[{i + 1}]": sc.initial_openings[i] for i in range(sc.n_layers)} | {"beta0": sc.ground_valve}
    plant.start(0.0, plant_parameters(sc.well, sc.initial_openings, 0.1), inputs)
    return plant, sc


def test_reused_arrays_give_fmpys_calls_bit_for_bit(built_fmu):
    ours, sc = _started(built_fmu)
    ref, _ = _started(built_fmu)
    refs = ours.value_references(output_names(sc.n_layers))
    try:
        for k in range(40):
            beta = [0.3 + 0.2 * math.sin(0.3 * k + i) for i in range(sc.n_layers)]
            ours.set_inputs(np.array(beta), sc.ground_valve)
            ref._fmu.setReal(ref._beta_vr, [*beta, sc.ground_valve])
            ours.do_step(float(k), 1.0)
            ref._fmu.doStep(currentCommunicationPoint=float(k), communicationStepSize=1.0)
            got, want = ours.get_refs(refs), np.array(ref._fmu.getReal(refs))
            assert got.dtype == np.float64 and got.tobytes() == want.tobytes(), k
            assert ours.get_refs(refs[::-1]).tobytes() == want[::-1].tobytes()  # another list, its own arrays
            got[:] = 0.0  # a copy: the next read is not changed
            assert ours.get_refs(refs).tobytes() == want.tobytes()
    finally:
        ours.close()
        ref.close()


def test_bad_calls_are_refused_with_the_reason(built_fmu):
    plant, sc = _started(built_fmu)
    try:
        with pytest.raises(MasterError, match="expected 3 nozzle openings, got 2"):
            plant.set_inputs([0.5, 0.5], sc.ground_valve)
        plant.set_inputs([0.5, 2.0, 0.5], sc.ground_valve)  # the plant logs and refuses a value out of range
        assert any("beta[2]: opening must be in [0, 1], got 2.0" in m for _, m in plant.log)
        with pytest.raises(MasterError, match=r"fmi2DoStep\(t=0.0, h=1.0\) returned status 2.*beta\[2\]"):
            plant.do_step(0.0, 1.0)  # discarded until the refused value is set again
        plant.set_inputs([0.5, 0.6, 0.5], sc.ground_valve)
        with pytest.raises(MasterError, match=r"fmi2DoStep\(t=5.0, h=1.0\) returned status"):
            plant.do_step(5.0, 1.0)  # not the current time
        plant.do_step(0.0, 1.0)
        assert np.isfinite(plant.get_refs(plant.value_references(output_names(sc.n_layers)))).all()
    finally:
        plant.close()
