"""Well description: loading, derived values and the bad-input table."""

from __future__ import annotations

import math
import re
import tomllib

import numpy as np
import pytest

from fmu_plant.params import (
    _LAYER_LABELS,
    DEFAULT_WELL_FILE,
    FIELD_BOUNDS,
    PER_LAYER_FIELDS,
    Bound,
    WellParameterError,
    WellParams,
    load_well,
    resize_well,
    well_from_dict,
)


def _raw():
    return tomllib.loads(DEFAULT_WELL_FILE.read_text())


def test_table1_values_loaded(well):
    # Table 1: k^-1 = 2.23 and 1.12 m^3/h/MPa, b = 1.35 and 2.07 MPa, openings 35 % and 50 %
    assert well.n_layers == 3
    assert well.k_MPa_per_m3h[0] == pytest.approx(1 / 2.23)
    assert well.k_MPa_per_m3h[1] == pytest.approx(1 / 1.12)
    assert well.b_MPa[:2] == (1.35, 2.07)
    assert well.beta_init[:2] == (0.35, 0.50)


def test_derived_times(well):
    assert well.tau_e_s == pytest.approx(30.0 / 1200.0)  # Eq. 14: h_d / v
    assert well.tau_w_s == pytest.approx(12.0 / 1200.0)  # Eq. 13: l_e / v
    assert well.shutoff_pressure_MPa == pytest.approx(1000 * 9.81 * 700 * 1e-6)


def test_roundtrip_dict(well):
    assert WellParams(**well.to_dict()) == well


def test_resize_repeats_layers(well):
    w5 = resize_well(well, 5)
    assert w5.n_layers == 5
    assert w5.b_MPa == (1.35, 2.07, 1.70, 1.35, 2.07)
    assert resize_well(well, 3) is well
    with pytest.raises(WellParameterError, match="n_layers must be an integer >= 1, got 0"):
        resize_well(well, 0)


def _mutate(path, value):
    data = _raw()
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        (
            ("layer", 0, "absorption_index_m3h_per_MPa"),
            -2.23,
            r"layer 1: absorption_index_m3h_per_MPa must be > 0",
        ),
        (
            ("layer", 1, "opening_pressure_MPa"),
            -1.2,
            r"layer 2: opening pressure b must be >= 0 MPa, got -1.2",
        ),
        (("layer", 2, "opening"), 1.5, r"layer 3: initial opening beta_init must be in \[0, 1\], got 1.5"),
        (("layer", 0, "opening"), math.nan, r"beta_init\[1\] must be a finite number, got nan"),
        (("layer", 0, "nozzle_bore_mm"), "wide", r"layer 1: nozzle_bore_mm must be a number, got 'wide'"),
        (
            ("limits", "safety_pressure_MPa"),
            2.0,
            r"Pm_MPa \(safety pressure\) must be above every layer opening pressure \(max b = 2.07 MPa\)",
        ),
        (("nozzle", "rangeability"), 1.0, r"rangeability must be > 1, got 1.0"),
        (("nozzle", "full_open_area_ratio"), 1.0, r"area_ratio_max must be in \(0, 1\)"),
        (
            ("actuator", "mass_s2"),
            0.0,
            r"layer 1: actuator inertia m must be >= 0.0001 s\^2, got 0.0 \(range \[0.0001, 10000\] s\^2\)",
        ),
        (("actuator", "mass_s2"), 2e4, r"layer 1: actuator inertia m must be in \[0.0001, 10000\] s\^2, got 20000.0"),
        (
            ("layer", 1, "absorption_index_m3h_per_MPa"),
            1e-300,
            r"layer 2: flow resistance k must be in \[0.001, 1000\]",
        ),
        (("pump", "shutoff_head_m"), 1e300, r"pump_H0_m must be in \[1, 6000\] m, got 1e\+300"),
        (("pump", "curve_coefficient_m_per_m3h2"), 1e300, r"pump_a_m_per_m3h2 must be in \[0, 10000\] m/\(m\^3/h\)\^2"),
        (("ground_valve", "max_coefficient_m3h_per_sqrtMPa"), 1e300, r"C0_max must be in \[0.01, 10000\]"),
        (("wave", "speed_m_s"), 5000.0, r"wave_speed_m_s must be in \[100, 1600\] m/s, got 5000.0"),
        (("limits", "safety_pressure_MPa"), 500.0, r"Pm_MPa \(safety pressure\) must be in \(0, 100\] MPa, got 500.0"),
        (("actuator", "dead_time_s"), -1.0, r"valve dead time tau_c must be >= 0 s, got -1.0"),
        (("pump", "max_efficiency"), 1.2, r"pump_eta_max must be in \(0, 1\], got 1.2"),
        (("ground_valve", "opening"), -0.1, r"beta0_init must be >= 0, got -0.1 \(range \[0, 1\]\)"),
        (("pump", "shutoff_head_m"), math.inf, r"pump_H0_m must be a finite number, got inf"),
        (("pump", "colour"), "red", r"unknown key\(s\) \['colour'\] in \[pump\]"),
        (("pump", "shutoff_head_m"), KeyError, r"missing key\(s\) \['shutoff_head_m'\] in \[pump\]"),
        (("wave",), KeyError, r"missing section \[wave\]"),
        (("layer", 0, "porosity"), 0.2, r"layer 1: unknown key\(s\) \['porosity'\]"),
        (("extra",), 1, r"unknown top-level key\(s\) \['extra'\]"),
        (("layer",), [], r"at least one \[\[layer\]\] table is required"),
    ],
)
def test_bad_well_values(path, value, match):
    with pytest.raises(WellParameterError, match=match):
        well_from_dict(_mutate(path, value), source="w.toml")


def test_wrong_lengths_rejected(well):
    d = well.to_dict()
    d["b_MPa"] = [1.0, 2.0]
    with pytest.raises(WellParameterError, match=r"b_MPa must have one value per layer \(3 layers\), got 2 values"):
        WellParams(**d)


def test_replace_validates_and_rejects_unknown(well):
    with pytest.raises(WellParameterError, match=r"unknown well parameter\(s\) \['kk'\]"):
        well.replace(kk=1)
    with pytest.raises(WellParameterError, match="Pm_MPa"):
        well.replace(Pm_MPa=1.0)
    assert well.replace(pump_H0_m=650.0).pump_H0_m == 650.0


def test_load_errors(tmp_path):
    with pytest.raises(WellParameterError, match="cannot read well file"):
        load_well(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[fluid\n")
    with pytest.raises(WellParameterError, match="not valid TOML"):
        load_well(bad)


@pytest.mark.parametrize("n", [1, 2, 5, 12])
def test_well_for_layers_keeps_every_layer_at_its_template_flow(well, n):
    """The scaled wellhead leaves P unchanged, so layer j takes exactly the flow of template layer (j-1) mod 3."""
    from fmu_plant.hydraulics import operating_point
    from fmu_plant.scaling import well_for_layers

    base = operating_point(well)
    w = well_for_layers(n, well)
    op = operating_point(w)
    assert w.n_layers == n
    assert op.P == pytest.approx(base.P, rel=1e-12)
    assert op.eta == pytest.approx(base.eta, rel=1e-12)
    np.testing.assert_allclose(op.q, [base.q[j % 3] for j in range(n)], rtol=1e-10)
    s = float(np.sum(op.q) / np.sum(base.q))
    assert w.C0_max == pytest.approx(well.C0_max * s) and w.pump_Q_bep_m3h == pytest.approx(well.pump_Q_bep_m3h * s)


@pytest.mark.parametrize("n", [1, 3, 12])
def test_well_to_toml_round_trip(well, n):
    from fmu_plant.params import well_to_toml
    from fmu_plant.scaling import well_for_layers

    w = well_for_layers(n, well)
    assert well_from_dict(tomllib.loads(well_to_toml(w))) == w


def _with(well, field, value):
    changes = {field: (value,) * well.n_layers if field in PER_LAYER_FIELDS else value}
    if field == "b_MPa":
        changes["Pm_MPa"] = 100.0  # Pm must stay above every b
    return well.replace(**changes)


def _labels(field):
    return f"layer 1: {_LAYER_LABELS[field]}" if field in _LAYER_LABELS else field


@pytest.mark.parametrize("field", sorted(FIELD_BOUNDS))
def test_every_field_range(well, field):
    """Each bound: the closed ends are accepted, the open ends and values beyond either end are refused."""
    b = FIELD_BOUNDS[field]
    for end, is_open in ((b.lo, b.lo_open), (b.hi, b.hi_open)):
        if is_open:
            with pytest.raises(WellParameterError, match=re.escape(b.interval)):
                _with(well, field, end)
        elif not (field == "Pm_MPa" and end <= max(well.b_MPa)):
            assert getattr(_with(well, field, end), field) in (end, (end,) * well.n_layers)
    for outside in (b.lo - 1.0 - abs(b.lo), b.hi + 1.0 + abs(b.hi), 1e300, -1e300):
        with pytest.raises(WellParameterError) as info:
            _with(well, field, outside)
        msg = str(info.value)
        label = "Pm_MPa (safety pressure)" if field == "Pm_MPa" else _labels(field)
        assert msg.startswith(f"{label} must be ") and b.interval in msg and repr(outside) in msg, msg


def test_bound_messages():
    b = Bound(0.001, 1000.0, "MPa", "why", hi_open=True)
    assert b.interval == "[0.001, 1000)"
    assert b.violation("k", 0.5) == ""
    assert b.violation("k", 0.0) == "k must be >= 0.001 MPa, got 0.0 (range [0.001, 1000) MPa)"
    assert b.violation("k", 1000.0) == "k must be in [0.001, 1000) MPa, got 1000.0"
    assert Bound(0.0, 1.0, "", "why", lo_open=True).violation("x", 0.0) == "x must be > 0, got 0.0 (range (0, 1])"


def test_shipped_well_and_scaled_wells_are_inside_every_bound(well):
    from fmu_plant.scaling import well_for_layers

    for n in (1, 3, 12, 64):  # well_for_layers scales the wellhead with the number of layers
        w = well_for_layers(n, well)
        assert WellParams(**w.to_dict()) == w
