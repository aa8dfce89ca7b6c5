"""The batched weight search and the cache of :func:`controllers.weights.optimal_weights`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from controllers import weights as wmod
from cosim.design import controller_config, design_model
from cosim.scenario import load_scenario
from tests.controller_replay import SCENARIO_DIR


@pytest.fixture(scope="module")
def case():
    sc = load_scenario(SCENARIO_DIR / "paper_flow_control.toml")
    return design_model(sc), controller_config(sc)


@pytest.fixture(scope="module")
def seeded(case, tmp_path_factory):
    """The optimal weights of the case and the cache file they were written to, computed once for the module."""
    model, cfg = case
    folder = tmp_path_factory.mktemp("seeded_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(wmod.CACHE_DIR_ENV, str(folder))
        wmod.clear_weight_cache()
        good = wmod.optimal_weights(model, cfg)
        wmod.clear_weight_cache()
    (path,) = (folder / "weights").glob("*.json")
    return good, path.name, path.read_bytes()


def _seed(tmp_path, seeded):
    """A cache folder holding the seeded file, as a first run leaves it; the path of that file."""
    _, name, content = seeded
    (tmp_path / "weights").mkdir()
    path = tmp_path / "weights" / name
    path.write_bytes(content)
    return path


def _same(a: wmod.WeightAnalysis, b: wmod.WeightAnalysis) -> None:
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(a.cascade_overshoot, b.cascade_overshoot)
    assert a.rule == b.rule and a.free_sets == b.free_sets and a.sweeps == b.sweeps


def test_stacked_closed_loops_equal_one_by_one(case):
    """The stacked simulation (candidates with different model horizons, padded) equals the one-by-one one."""
    model, cfg = case
    ev = wmod._Responses(model, cfg, 0.1, 150)
    cands = [np.array([g, 0.4, 0.9]) for g in (0.0, 0.05, 0.3, 0.55, 1.0)]
    ev.prefetch(0, cands)
    stacked = [ev.response(0, w) for w in cands]
    horizons = set()
    for w, y in zip(cands, stacked, strict=True):
        ev.ctrl.set_weights(w)
        horizons.add(ev.ctrl.mpc.Nm)
        np.testing.assert_allclose(y, ev._simulate_paper(0), rtol=1e-12, atol=1e-12)
    assert len(horizons) > 1  # the padding is exercised


@pytest.mark.slow
def test_cache_memory_and_disk(case, tmp_path, monkeypatch):
    model, cfg = case
    monkeypatch.setenv(wmod.CACHE_DIR_ENV, str(tmp_path))
    monkeypatch.setenv(wmod.CACHE_ENV, "0")
    wmod.clear_weight_cache()
    fresh = wmod.optimal_weights(model, cfg)
    assert not list(tmp_path.rglob("*")) and not wmod._MEMO  # off: nothing kept
    monkeypatch.delenv(wmod.CACHE_ENV)
    first = wmod.optimal_weights(model, cfg)
    files = list((tmp_path / "weights").glob("*.json"))
    assert len(files) == 1 and not list((tmp_path / "weights").glob(".tmp-*"))
    _same(first, fresh)
    first.weights[:] = -1.0  # the caller's copy: the cached result does not change
    _same(wmod.optimal_weights(model, cfg), fresh)  # from memory
    wmod.clear_weight_cache()
    from_disk = wmod.optimal_weights(model, cfg)
    _same(from_disk, fresh)
    assert json.loads(files[0].read_text())["weights"] == fresh.weights.tolist()
    # other settings: another entry
    wmod.optimal_weights(model, cfg, xtol=1e-3)
    assert len(list((tmp_path / "weights").glob("*.json"))) == 2


@pytest.mark.parametrize("content", ["{not json", '{"format": "waterflood-cosim optimal weights 1"}', "[]", ""])
def test_corrupt_cache_file_is_recomputed(case, seeded, tmp_path, monkeypatch, content):
    model, cfg = case
    good = seeded[0]
    path = _seed(tmp_path, seeded)
    monkeypatch.setenv(wmod.CACHE_DIR_ENV, str(tmp_path))
    wmod.clear_weight_cache()
    _same(wmod.optimal_weights(model, cfg), good)  # the seeded file is read back
    path.write_text(content)
    wmod.clear_weight_cache()
    _same(wmod.optimal_weights(model, cfg), good)
    assert json.loads(path.read_text())["weights"] == good.weights.tolist()  # rewritten whole


def test_tampered_weights_are_not_trusted(case, seeded, tmp_path, monkeypatch):
    model, cfg = case
    good = seeded[0]
    path = _seed(tmp_path, seeded)
    monkeypatch.setenv(wmod.CACHE_DIR_ENV, str(tmp_path))
    wmod.clear_weight_cache()
    data = json.loads(path.read_text())
    data["weights"] = [2.0, 0.5, 0.5]  # outside [0, 1]
    path.write_text(json.dumps(data))
    wmod.clear_weight_cache()
    _same(wmod.optimal_weights(model, cfg), good)


@pytest.mark.slow
def test_unwritable_cache_folder_only_means_no_disk_cache(case, tmp_path, monkeypatch):
    model, cfg = case
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(wmod.CACHE_DIR_ENV, str(blocker))  # a file, not a folder
    wmod.clear_weight_cache()
    monkeypatch.setenv(wmod.CACHE_ENV, "memory")
    a = wmod.optimal_weights(model, cfg)
    monkeypatch.delenv(wmod.CACHE_ENV)
    wmod.clear_weight_cache()
    _same(wmod.optimal_weights(model, cfg), a)


def test_key_changes_with_model_and_settings(case):
    model, cfg = case
    import dataclasses

    base = wmod._cache_key(model, cfg, {"xtol": 1e-4})
    assert wmod._cache_key(model, cfg, {"xtol": 1e-4}) == base
    assert wmod._cache_key(model, cfg, {"xtol": 2e-4}) != base
    other = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, r_weight=(5.7, 2.5, 7.1)))
    assert wmod._cache_key(model, other, {"xtol": 1e-4}) != base
    B = model.B.copy()
    B[0, 0] *= 1.0 + 1e-15
    assert wmod._cache_key(dataclasses.replace(model, B=B), cfg, {"xtol": 1e-4}) != base


def test_a_plausible_hand_edit_is_not_taken_as_optimal(seeded, tmp_path):
    """Weights edited to plausible values (inside [0, 1]) fail the checksum of key and content (issue 20)."""
    good = seeded[0]
    path = _seed(tmp_path, seeded)
    _same(wmod._read_cached(path, 3), good)  # the file as written is read back
    data = json.loads(path.read_text())
    data["weights"] = [0.5, 0.5, 0.5]
    path.write_text(json.dumps(data))
    assert wmod._read_cached(path, 3) is None


def test_an_entry_under_another_key_is_not_used(seeded, tmp_path):
    path = _seed(tmp_path, seeded)
    other = path.with_name("0" * 64 + ".json")  # copied under the name of another model's entry
    other.write_bytes(path.read_bytes())
    assert wmod._read_cached(other, 3) is None
    data = json.loads(path.read_text())
    data["key"] = "0" * 64  # and a key edited to match the name fails the checksum
    other.write_text(json.dumps(data))
    assert wmod._read_cached(other, 3) is None
