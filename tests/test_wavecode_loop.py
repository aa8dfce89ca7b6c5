"""Wave codes through the built plant FMU (fmpy): a short upload frame decodes with the fusion and with the PID;
the shipped paper scenarios run and their results are asserted (slow)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from cosim.master import run_scenario
from cosim.scenario import find_scenario, load_scenario, scenario_from_dict
from cosim.wavecode.link import decode_run, link_table

pytestmark = pytest.mark.fmu

SHORT = """
name = "short"
well = "paper_3layer"
te_s = 1.0
duration_s = 560.0
seed = 11

[initial]
openings = "well"

[[setpoints]]
initial = 2.0
[[setpoints]]
initial = 1.5
[[setpoints]]
initial = 3.0

[[wavecode]]                 # 31 bits: Barker-7, length, one byte, CRC-8
layer = 3
t_s = 20.0
Ts_s = 16.0
message = "W"
preamble = "barker7"
crc = "crc8"
low = 3.0
high = 3.7
code = "nrz"

[wellhead]
te_s = 2.0
noise_std = { Q = 0.03, P0 = 0.005 }
quantization = { Q = 0.01, P0 = 0.001 }

[controllers.fusion]
weights = [0.11, 0.15, 0.04]
"""


def test_a_short_upload_through_the_fmu_decodes_with_fusion_and_pid(built_fmu):
    sc = scenario_from_dict(tomllib.loads(SHORT), "short.toml", find_scenario("paper_flow_control").parent)
    results = run_scenario(sc, ["fusion", "pid"], fmu=built_fmu)
    for r in results:
        df = r.table
        # the recorder sampled every other second, and the decoder saw only its samples
        assert np.isnan(df["wh.Q"].to_numpy()[1::2]).all() and np.isfinite(df["wh.Q"].to_numpy()[::2]).all()
        for lr in decode_run(sc, df, r.controller, signals=["Q", "P0"]):
            assert lr.ok, (r.controller, lr.signal, lr.result.detail)
            assert lr.result.text == "W" and lr.result.symbol_errors == 0
            # the frame took its 31 bits on the line and was read within a bit of its end
            assert lr.result.transmission_time_s == pytest.approx(31 * 16.0, abs=16.0)


# ---------------------------------------------------------------------------------------------------
# the shipped scenarios (Figs. 15-17), through the FMU
# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper(built_fmu):
    out = {}
    for name in ("paper_wavecode", "paper_wavecode_mismatch"):
        sc = load_scenario(name)
        res = run_scenario(sc, fmu=built_fmu)
        rows = [lr for r in res for lr in decode_run(sc, r.table, r.controller)]
        out[name] = (sc, res, link_table(rows).set_index(["controller", "frame"]))
    return out


@pytest.mark.slow
def test_paper_wavecode(paper):
    t = paper["paper_wavecode"][2]
    frames = ["ground valve at 180 s", "layers 1+3 at 400 s", "layers 1+3 at 900 s"]
    assert sorted(set(t.index.get_level_values(1))) == frames
    for kind in ("pid", "mpc", "cascade", "fusion"):
        # the download decodes whatever controller holds the layer flows
        assert t.loc[(kind, frames[0]), "decoded"] == "address 2, value 1500", kind
        # the same-direction window moves the whole-well flow by about the 1.7 m3/h of both swings, the
        # opposite-direction window by far less (the paper's "constant whole-well flow")
        same, opposite = t.loc[(kind, frames[1]), "Q_range"], t.loc[(kind, frames[2]), "Q_range"]
        assert 1.5 < same < 2.1 and opposite < 0.2 * same, (kind, same, opposite)
    # 10 s bits (the search's choice for this frame): the fusion and the MPC decode it, the PID and the cascade
    # do not; the opposite-direction frame is a demonstration, read by no one
    assert (t.xs(frames[2], level=1)["purpose"] == "demonstration").all()
    assert (t.xs(frames[1], level=1)["purpose"] == "message").all()
    for kind in ("mpc", "fusion"):
        assert t.loc[(kind, frames[1]), "decoded"] == "address 3, value 3000"
        assert t.loc[(kind, frames[1]), "symbol_errors"] == 0
    for kind in ("pid", "cascade"):
        assert not t.loc[(kind, frames[1]), "frame_ok"]
    # the fusion's layer codes are closer to the square wave than the PID's and the cascade's
    nrmse = t.xs(frames[1], level=1)["nrmse"]
    assert nrmse["fusion"] < min(nrmse["pid"], nrmse["cascade"])
    # the pump stays near its best efficiency through the codes (the paper: about 80 %)
    assert (t["eta_min"] > 0.74).all()


@pytest.mark.slow
def test_paper_wavecode_mismatch(paper):
    sc, _, t = paper["paper_wavecode_mismatch"]
    assert sc.mismatch.any
    frames = ["ground valve at 180 s", "layers 1+3 at 400 s", "layers 1+3 at 1170 s"]
    kinds = ("pid", "mpc", "cascade", "fusion")
    for kind in kinds:
        assert t.loc[(kind, frames[0]), "decoded"] == "address 2, value 1500", kind  # the download still works
        # at the 16 s bits of this plant's own search the same-direction frame decodes
        assert t.loc[(kind, frames[1]), "decoded"] == "address 3, value 3000", kind
        assert t.loc[(kind, frames[2]), "purpose"] == "demonstration", kind
    same = t.xs(frames[1], level=1)
    opposite = t.xs(frames[2], level=1)
    assert same["nrmse"]["fusion"] < min(same["nrmse"]["pid"], same["nrmse"]["cascade"])
    # the fusion overshoots least, and keeps the whole-well flow nearest to constant with the MPC
    assert same["overshoot_pct"].idxmin() == "fusion"
    assert opposite["Q_range"]["fusion"] < min(opposite["Q_range"]["pid"], opposite["Q_range"]["cascade"])
    # the cascade's pump efficiency falls lowest (by about 1.5 points, not to the paper's 50-60 %)
    lowest = t.groupby(level=0)["eta_min"].min()
    assert lowest.idxmin() == "cascade" and lowest.min() > 0.72
