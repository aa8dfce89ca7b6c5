"""The set-point source's signals (:func:`cosim.engines.source_fmu.source_signals`) and its table check, in
process: every shipped scenario's set-points, ground valve and disturbances as our master applies them."""

from __future__ import annotations

import copy

import pytest

from cosim.engines.setpoint_slave import check_table
from cosim.engines.source_fmu import SourceSignal, setpoint_table, source_signals
from cosim.master import DisturbanceSchedule
from cosim.plant import plant_parameters
from cosim.scenario import load_scenario, shipped_files


def _value(sig: SourceSignal, k: int) -> float:
    """The signal at sample k: the value from the last change sample at or before k."""
    j = max(i for i, c in enumerate(sig.change_samples) if c <= k)
    return sig.values[j]


@pytest.mark.parametrize("name", shipped_files("scenarios"))
def test_signals_are_what_our_master_applies_at_every_sample(name):
    sc = load_scenario(name).replace(duration_s=min(load_scenario(name).duration_s, 700.0))
    signals = {s.name: s for s in source_signals(sc)}
    disturbed = sorted({d.parameter for d in sc.disturbances})
    assert list(signals) == [f"r[{i + 1}]" for i in range(sc.n_layers)] + ["beta0"] + [f"d_{p}" for p in disturbed]
    for s in signals.values():
        assert s.change_samples[0] == 0 and list(s.change_samples) == sorted(set(s.change_samples))
        assert len(s.values) == len(s.change_samples) and s.change_samples[-1] < sc.n_steps
        assert all(a != b for a, b in zip(s.values, s.values[1:], strict=False))  # a change sample changes it
    system = plant_parameters(sc.plant, sc.initial_openings, sc.te_s / 10.0)
    schedule = DisturbanceSchedule(sc.disturbances, {p: system[p] for p in disturbed})
    for k in range(sc.n_steps):
        t = k * sc.te_s
        assert [_value(signals[f"r[{i + 1}]"], k) for i in range(sc.n_layers)] == list(sc.setpoints_at(t))
        assert _value(signals["beta0"], k) == sc.ground_valve_at(t)
        schedule.changes_at(t)
        for p in disturbed:  # the plant's P + d is the master's value exactly (Sterbenz, v / P in [1/2, 2])
            assert system[p] + _value(signals[f"d_{p}"], k) == schedule.values[p], (name, p, k)
    if disturbed:
        assert all(0.5 <= v / system[p] <= 2.0 for p in disturbed for v in [schedule.values[p]])


def test_an_undisturbed_scenario_has_no_offsets():
    assert [s.name for s in source_signals(load_scenario("paper_wavecode"))] == ["r[1]", "r[2]", "r[3]", "beta0"]


def _table():
    return setpoint_table(load_scenario("paper_flow_control").replace(duration_s=600.0))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.update(format="waterflood setpoints 2"), "not a source table of format"),
        (lambda t: t.update(te_s=0.0), "te_s 0.0"),
        (lambda t: t.update(signals=[]), "signals must be a non-empty list"),
        (lambda t: t["signals"][0].update(change_samples=[1, 5]), r"r\[1\]: change_samples must start at 0"),
        (lambda t: t["signals"][0].update(change_samples=[0, 600]), r"rise below 600"),
        (lambda t: t["signals"][4].update(values=[0.0]), r"d_b\[2\]: one value per change sample"),
        (lambda t: t["signals"][3].update(values=[1.5]), r"beta0: every value must be finite and in \[0, 1\]"),
        (lambda t: t["signals"][1]["values"].__setitem__(0, -1.0), r"r\[2\]: every value must be finite"),
        (lambda t: t["signals"][5]["values"].__setitem__(1, float("nan")), "d_pump_H0: every value must be finite"),
        (lambda t: t["signals"][5]["values"].__setitem__(1, True), "d_pump_H0: every value must be finite"),
        (lambda t: t["signals"][4].update(name="d_pump_H0"), "signal names must be unique"),
        (lambda t: t["signals"][2].update(name=""), r"signals\[2\] has no name"),
    ],
)
def test_a_bad_table_is_refused_by_the_signal_s_name(edit, message):
    table = copy.deepcopy(_table())
    check_table(table)
    edit(table)
    with pytest.raises(ValueError, match=message):
        check_table(table)
