"""The boundary of the settling band, pinned (cosim.metrics.settling_time): a sample exactly on the band's edge is
inside (``|y - y_target| <= half-width``), one a floating-point step beyond it is outside, and the half-width is
``max(band * |step|, band_min)``. Values are binary fractions, so every comparison below is exact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim import metrics as m

T = np.arange(6.0)  # s


def _ts(y, band=0.25, band_min=0.0, y_start=0.0, y_target=1.0):
    return m.settling_time(T, np.asarray(y, float), 0.0, math.inf, y_start, y_target, band=band, band_min=band_min)


@pytest.mark.parametrize("edge", [0.75, 1.25], ids=["below", "above"])
def test_a_sample_on_the_edge_is_inside(edge):
    # half-width 0.25 * |1 - 0| = 0.25: the sample at t = 2 s lies exactly on the edge, so the response is settled
    # from t = 2 s; the sample at 1 s (0.5) is outside
    assert _ts([0.0, 0.5, edge, 1.0, 1.0, 1.0]) == 2.0


@pytest.mark.parametrize("edge,beyond", [(0.75, 0.0), (1.25, 2.0)], ids=["below", "above"])
def test_a_sample_one_ulp_beyond_the_edge_is_outside(edge, beyond):
    y = [0.0, 0.5, float(np.nextafter(edge, beyond)), 1.0, 1.0, 1.0]
    assert _ts(y) == 3.0


def test_the_last_sample_on_the_edge_is_settled_and_beyond_it_is_not():
    assert _ts([0.0, 0.5, 1.0, 1.0, 1.0, 0.75]) == 2.0
    assert math.isnan(_ts([0.0, 0.5, 1.0, 1.0, 1.0, float(np.nextafter(0.75, 0.0))]))


def test_the_half_width_is_the_larger_of_the_relative_band_and_the_floor():
    y = [0.0, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert _ts(y, band=0.125) == 3.0  # 0.125: 0.75 is outside
    assert _ts(y, band=0.125, band_min=0.25) == 2.0  # the floor 0.25 m3/h widens it to the edge
    assert _ts(y, band=0.25, band_min=0.125) == 2.0  # the relative band is the wider: it decides


def test_the_band_scales_with_the_step_not_the_level():
    # a step 4 -> 6 (2 m3/h): half-width 0.25 * 2 = 0.5, the edge at 5.5 and 6.5
    assert _ts([4.0, 5.0, 5.5, 6.0, 6.0, 6.0], y_start=4.0, y_target=6.0) == 2.0
    assert _ts([4.0, 5.0, float(np.nextafter(5.5, 0.0)), 6.0, 6.0, 6.0], y_start=4.0, y_target=6.0) == 3.0
