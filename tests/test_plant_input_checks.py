"""The model's check of the nozzle openings (:meth:`WellDynamics.advance`): every opening in [0, 1] passes,
anything else is refused with the opening named, whatever its place."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_plant.dynamics import WellDynamics
from fmu_plant.exceptions import PlantInputError
from fmu_plant.params import DEFAULT_WELL_FILE, load_well


@pytest.fixture(scope="module")
def model():
    return WellDynamics(load_well(DEFAULT_WELL_FILE), micro_step_s=0.1)


@pytest.mark.parametrize("beta", [[0.0, 1.0, 0.5], [-0.0, 0.0, 0.0], [1.0, 1.0, 1.0], np.array([0.2, 0.3, 0.4])])
def test_openings_in_range_pass(model, beta):
    b = model._check_beta("beta", beta)
    assert b.dtype == np.float64 and b.tolist() == [float(x) for x in beta]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, -1e-300, 1.0 + 2**-52, 2.0])
@pytest.mark.parametrize("place", [0, 1, 2])
def test_an_opening_out_of_range_is_named(model, bad, place):
    beta = [0.5, 0.5, 0.5]
    beta[place] = bad
    with pytest.raises(PlantInputError, match=rf"beta\[{place + 1}\] must be a finite opening in \[0, 1\]"):
        model._check_beta("beta", beta)


def test_nan_next_to_valid_openings_is_refused_in_every_order(model):
    for beta in ([math.nan, 0.0, 1.0], [0.0, 1.0, math.nan], [1.0, math.nan, 0.0]):
        with pytest.raises(PlantInputError, match="got nan"):
            model._check_beta("beta", beta)
