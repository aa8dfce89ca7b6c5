"""A user's message through the shipped paper_wavecode scenario's upload, and what the throughput search promises
for it: random texts round-trip for the fusion and the MPC, a long one spans frames and comes back whole, and the
search's reliability claim at the shipped bit period holds for payloads it never saw."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.design import fusion_weights
from cosim.master import run_scenario
from cosim.scenario import load_scenario
from cosim.wavecode.link import MESSAGE_CHUNK_BYTES, decode_run, read_message, send_message, transmissions
from cosim.wavecode.throughput import configurations, run_trial

pytestmark = pytest.mark.slow

_ALPHABET = np.array(list("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 .,;:!?-+=/()"))


@pytest.fixture(scope="module")
def shipped():
    sc = load_scenario("paper_wavecode")
    return sc, fusion_weights(sc)


def _random_text(seed: int, n: int) -> str:
    rng = np.random.default_rng(seed)
    return "".join(rng.choice(_ALPHABET, n))


def _deliver(sc, fw, text: str, kinds):
    plan = send_message(sc, text)
    runs = run_scenario(plan.scenario, kinds, fmu=None, weights=fw)
    return plan, {r.controller: read_message(plan, decode_run(plan.scenario, r.table, r.controller)) for r in runs}


def test_a_random_text_round_trips_through_the_upload_for_the_fusion_and_the_mpc(shipped):
    sc, fw = shipped
    text = _random_text(20261221, 3)  # one frame
    plan, got = _deliver(sc, fw, text, ["mpc", "fusion"])
    [first] = [tr for tr in transmissions(plan.scenario) if tr.code.t_s == plan.starts[0]]
    assert first.link == "uplink" and first.layers == (1, 3) and first.code.Ts_s == 10.0  # the shipped upload
    for kind, m in got.items():
        assert m.ok and m.text == text and m.symbol_errors == 0, (kind, text, m)


def test_a_long_text_spans_frames_and_comes_back_whole(shipped):
    sc, fw = shipped
    text = _random_text(7, 10)  # 10 bytes: 4 frames, the last one padded
    plan, got = _deliver(sc, fw, text, ["fusion"])
    assert len(plan.starts) == 4 == -(-len(text) // MESSAGE_CHUNK_BYTES)
    assert list(plan.starts) == sorted(plan.starts)
    m = got["fusion"]
    assert m.frames == 4 and m.ok and m.text == text, m
    # delivered in order, one frame after another: 4 frames of 45 bits of 10 s, 3 guards of 30 s, and the lag
    assert 3 * (450 + 30) + 450 <= m.delivery_s <= 3 * (450 + 30) + 450 + 30


def test_the_search_s_claim_at_the_shipped_bit_period_holds_for_fresh_payloads(shipped):
    """The search vouches for the shipped frame at 10 s for the fusion and the MPC (every one of its 16 frames
    decoded there and at every longer rung, docs/REPRODUCTION.md); payloads and noise it never drew decode
    too."""
    sc, fw = shipped
    [cfg] = [c for c in configurations(sc) if c.name.startswith("layers")]
    assert cfg.name == "layers 1+3 at 400 s" and cfg.frame_Ts_s == 10.0
    for kind in ("mpc", "fusion"):
        for seed in (9001, 9002, 9003):  # the search draws from seed 21 on
            t = run_trial(sc, kind, 10.0, seed, None, fw.weights if kind == "fusion" else None, config=cfg)
            assert t.ok and t.symbol_errors == 0, (kind, seed, t.verdict)
