"""The link of a run: the sensors the decoders read, a download decoded from the downhole pressure, an upload
from the wellhead signals, and the quality figures wired to the run's columns (plant in-process)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from cosim.master import make_plant, run_controller
from cosim.plant import output_names
from cosim.scenario import Anomalies, find_scenario, scenario_from_dict
from cosim.wavecode import WavecodeError, command_frame
from cosim.wavecode.config import WellheadSensors
from cosim.wavecode.link import decode_run, link_table, transmissions
from cosim.wavecode.sensors import SensorRecorder

SCENARIO_DIR = find_scenario("paper_flow_control").parent

TINY = """
name = "tiny"
well = "paper_3layer"
te_s = 1.0
duration_s = 720.0
seed = 7

[initial]
openings = "well"

[[setpoints]]
initial = 2.0
[[setpoints]]
initial = 1.5
[[setpoints]]
initial = 3.0

[controllers]
run = ["pid", "fusion"]
[controllers.fusion]
weights = [0.11, 0.15, 0.04]
"""

DOWNLINK = {"changes": [{"type": "wavecode", "t_s": 20.0, "Ts_s": 4.0, "command": {"address": 2, "value": 1500},
                         "low": 0.8, "high": 1.0, "code": "manchester"}]}  # fmt: skip
UPLINK = {"layer": 3, "t_s": 20.0, "Ts_s": 16.0, "message": "A", "preamble": "barker7", "crc": "crc8",
          "low": 3.0, "high": 3.7, "code": "nrz"}  # fmt: skip


def _scenario(**tables):
    data = tomllib.loads(TINY) | tables
    return scenario_from_dict(data, "tiny.toml", base_dir=SCENARIO_DIR)


def _run(sc, kind):
    plant = make_plant(sc, None)
    try:
        return run_controller(sc, kind, plant).table
    finally:
        plant.close()


# ---------------------------------------------------------------------------------------------------
# the sensors (the recorder alone, on a known signal)
# ---------------------------------------------------------------------------------------------------
def _record(sc, n, y_of_k):
    names = output_names(3)
    rec = SensorRecorder(sc, n, names)
    rows = []
    for k in range(n):
        y = np.zeros(len(names))
        for name, v in y_of_k(k).items():
            y[names.index(name)] = v
        rows.append(rec.record(k, y))
    return {key: np.array([r[key] for r in rows]) for key in rows[0]}


def test_the_recorder_samples_every_m_th_instant_with_its_noise_and_resolution():
    sc = _scenario(wavecode=UPLINK, wellhead={"te_s": 3.0, "noise_std": {"Q": 0.05, "P0": 0.0},
                                              "quantization": {"P0": 0.01}})  # fmt: skip
    n = 6000
    cols = _record(sc, n, lambda k: {"Q": 6.5 + 1e-4 * k, "P0": 6.0 + 0.0007 * k, "P": 5.5})
    k = np.arange(n)
    sampled = k % 3 == 0
    assert np.isnan(cols["wh.Q"][~sampled]).all() and np.isfinite(cols["wh.Q"][sampled]).all()
    assert set(cols) == {"wh.Q", "wh.P0", "wh.held"}  # no download: no downhole gauge
    e = cols["wh.Q"][sampled] - (6.5 + 1e-4 * k[sampled])
    assert abs(e.mean()) < 4 * 0.05 / np.sqrt(e.size)
    assert e.std() == pytest.approx(0.05, rel=0.1)  # 2000 samples: the sample std is within 2 % (1 sigma)
    p0 = cols["wh.P0"][sampled]
    assert np.allclose(p0 / 0.01, np.round(p0 / 0.01), atol=1e-9)
    assert np.abs(p0 - (6.0 + 0.0007 * k[sampled])).max() <= 0.005 + 1e-12
    assert (cols["wh.held"][sampled] == 0).all()


def test_lost_samples_hold_the_last_value_with_their_own_draws():
    an = Anomalies(drop_probability=0.2)
    sc = _scenario(wavecode=UPLINK | {"t_s": 210.0}, ground_valve=DOWNLINK).replace(anomalies=an)
    n = 5000
    cols = _record(sc, n, lambda k: {"Q": float(k), "P0": 2.0 * k, "P": 3.0 * k})
    held = cols["wh.held"] == 1
    assert held.mean() == pytest.approx(0.2, abs=0.03)
    idx = np.nonzero(held)[0]
    assert not held[0]
    # a held sample repeats the last measured one
    last = np.maximum.accumulate(np.where(~held, np.arange(n), 0))
    assert np.array_equal(cols["wh.Q"], last.astype(float)) and np.array_equal(cols["wh.P0"], 2.0 * last)
    # the downhole gauge draws its own losses, and neither is the controller's
    dh = cols["dh.held"] == 1
    assert dh.mean() == pytest.approx(0.2, abs=0.03) and not np.array_equal(dh, held)
    from cosim.anomalies import AnomalyInjector

    ctrl = AnomalyInjector(an, 3, 1.0, n, sc.seed).dropped
    assert abs(np.corrcoef(ctrl, held)[0, 1]) < 0.1 and len(idx) > 0
    # without anomalies on the sensor: nothing lost
    quiet = sc.replace(wellhead=WellheadSensors(anomalies=False))
    assert (_record(quiet, 200, lambda k: {"Q": 1.0, "P0": 1.0, "P": 1.0})["wh.held"] == 0).all()


def test_the_recorder_is_seeded():
    sc = _scenario(wavecode=UPLINK, wellhead={"noise_std": {"Q": 0.05, "P0": 0.01}})
    a = _record(sc, 300, lambda k: {"Q": 6.5, "P0": 6.0, "P": 5.5})
    b = _record(sc, 300, lambda k: {"Q": 6.5, "P0": 6.0, "P": 5.5})
    c = _record(sc.replace(seed=8), 300, lambda k: {"Q": 6.5, "P0": 6.0, "P": 5.5})
    assert np.array_equal(a["wh.Q"], b["wh.Q"]) and not np.array_equal(a["wh.Q"], c["wh.Q"])


# ---------------------------------------------------------------------------------------------------
# a download and an upload through the closed loop (plant in-process)
# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def downlink_run():
    sc = _scenario(ground_valve=DOWNLINK, downhole={"noise_std": {"P": 0.005}, "quantization": {"P": 0.001}})
    sc = sc.replace(duration_s=240.0)
    return sc, _run(sc, "pid")


def test_a_download_decodes_from_the_downhole_pressure(downlink_run):
    sc, df = downlink_run
    [lr] = decode_run(sc, df, "pid")
    assert lr.signal == "P" and lr.transmission.link == "downlink"
    assert lr.ok and lr.result.payload == command_frame(2, 1500).payload and lr.result.symbol_errors == 0
    assert lr.result.polarity == 1  # found from the preamble: opening the ground valve raises P
    # the run applied the schedule and recorded it
    code = sc.ground_valve_changes[0]
    assert np.array_equal(df["beta0"].to_numpy(), code.ideal(df["time"].to_numpy(), 1.0))
    assert "wh.Q" not in df  # no upload: no wellhead recorder
    # the figures, by hand from the columns: the ground valve's travel per bit, the command time
    t, b0 = df["time"].to_numpy(), df["beta0"].to_numpy()
    inside = (t[1:] > code.t_s) & (t[1:] <= code.end_s)
    assert lr.valve_travel_per_bit == pytest.approx(np.abs(np.diff(b0))[inside].sum() / 45, rel=1e-12)
    delay = lr.result.t_last_bit_s - code.t_s - 45 * 4.0
    assert lr.command_time_s == pytest.approx(45 * 4.0 + max(delay, 0.0))
    assert 0.0 < lr.ground_valve_min < 0.8


def test_decoding_needs_the_sensor_columns(downlink_run):
    sc, df = downlink_run
    with pytest.raises(WavecodeError, match=r"the run has no column 'dh\.P'"):
        decode_run(sc, df.drop(columns=["dh.P"]), "pid")


@pytest.mark.parametrize("kind", ["pid", "fusion"])
def test_an_upload_decodes_from_the_wellhead_flow_and_pressure(kind):
    sc = _scenario(wavecode=UPLINK, wellhead={"noise_std": {"Q": 0.03, "P0": 0.005}}).replace(duration_s=560.0)
    df = _run(sc, kind)
    links = decode_run(sc, df, kind, signals=["Q", "P0"])
    assert [lr.signal for lr in links] == ["P0", "Q"]
    for lr in links:
        assert lr.ok and lr.result.text == "A" and lr.result.symbol_errors == 0, lr.result.detail
    assert [lr.result.polarity for lr in links] == [-1, 1]  # the pump curve: P0 falls as Q rises
    row = link_table(links).iloc[1]
    assert row["layers"] == "3" and row["bits"] == 31 and row["frame_ok"]
    u = df[["u[1]", "u[2]", "u[3]"]].to_numpy()
    t = df["time"].to_numpy()
    code = transmissions(sc)[0].code
    inside = (t[1:] > code.t_s) & (t[1:] <= code.end_s)
    assert row["valve_travel_per_bit"] == pytest.approx(np.abs(np.diff(u, axis=0))[inside].sum() / 31)
    assert 0 < row["nrmse"] < 1 and row["limit_dq"] > 0.7


def test_cancellation_decodes_two_codes_at_once_from_one_signal():
    """``separation = "cancellation"``: a slow code on layer 1 and a fast one on layer 3 at the same time, one
    whole-well flow (synthetic responses with short lags, where successive cancellation separates them; on the
    calibrated plant's 7 s stem it mostly does not, docs/REPRODUCTION.md)."""
    import pandas as pd

    from cosim.wavecode.synthetic import synthesize

    slow = {
        "layer": 1,
        "t_s": 100.0,
        "Ts_s": 60.0,
        "message": "L1",
        "preamble": "barker7",
        "crc": "crc8",
        "low": 1.0,
        "high": 2.0,
    }
    fast = {"layer": 3, "t_s": 150.0, "Ts_s": 10.0, "message": "layer3", "low": 3.0, "high": 3.7}
    data = tomllib.loads(TINY.replace("duration_s = 720.0", "duration_s = 2700.0"))
    data["setpoints"][0]["initial"] = 1.0
    sc = scenario_from_dict(
        data | {"wavecode": [slow, fast], "decoder": {"separation": "cancellation"}}, "two.toml", SCENARIO_DIR
    )
    c1, c3 = (s.code for s in sc.wave_codes)
    t = np.arange(0.0, 2700.0, 1.0)
    q1 = synthesize(c1, t, 1.0, tau_s=3.0, noise_std=0.01, rng=3)
    q3 = synthesize(c3, t, 3.0, tau_s=1.5, rng=4)
    Q = q1 + 1.5 + q3
    r = np.array([[s.value(x) for s in sc.setpoints] for x in t])
    table = pd.DataFrame({"time": t, "Q": Q, "eta": 0.8, "P": 5.5, "wh.Q": Q, "wh.P0": 6.0, "wh.held": 0.0})
    for i, q in enumerate((q1, np.full_like(t, 1.5), q3)):
        table[f"q[{i + 1}]"], table[f"r[{i + 1}]"], table[f"u[{i + 1}]"] = q, r[:, i], 0.5
    links = decode_run(sc, table, "synthetic")
    assert [(lr.transmission.layers, lr.result.text, lr.ok) for lr in links] == [
        ((1,), "L1", True),
        ((3,), "layer3", True),
    ]
    # without the cancellation the fast code is not trusted: the slow one is interference to it
    from cosim.wavecode import decode

    alone = decode(t, Q, c3.protocol, polarity=1, t_start=links[1].transmission.t_start, reference=c3.frame)
    assert not alone.ok


def test_uploads_are_read_from_the_wellhead_or_the_downhole_gauge_only():
    import pandas as pd

    sc = _scenario(wavecode=UPLINK)
    with pytest.raises(WavecodeError, match=r"signals must be 'Q', 'P0' or 'P', got \['X'\]"):
        decode_run(sc, pd.DataFrame({"time": [0.0, 1.0]}), "pid", signals=["Q", "X"])
    # a run without a downhole gauge has nothing to read an upload from there
    df = pd.DataFrame({"time": [0.0, 1.0], "wh.Q": [1.0, 1.0], "wh.held": [0.0, 0.0]})
    with pytest.raises(WavecodeError, match=r"the run has no column 'dh\.P'"):
        decode_run(sc, df, "pid", signals=["P"])
