"""The design-model cache of :mod:`cosim.design`: the same model as :func:`fmu_plant.linear.linearize`, bit for
bit, recomputed when anything it depends on changes or when its entry is not a valid one."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers import weights as wmod
from cosim import design
from cosim.scenario import load_scenario
from fmu_plant.linear import LinearModel, linearize
from tests.controller_replay import SCENARIO_DIR

ROOT = Path(__file__).resolve().parents[1]
_ARRAYS = ("A", "B", "C", "beta_bar", "q_bar", "gain")


@pytest.fixture(scope="module")
def scenario():
    sc = load_scenario(SCENARIO_DIR / "paper_flow_control.toml")
    linearize(*_args(sc))  # scipy.linalg imported here, not in the first test's time
    return sc


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """An empty cache folder of its own, the in-memory cache forgotten before and after."""
    monkeypatch.setenv(wmod.CACHE_DIR_ENV, str(tmp_path))
    monkeypatch.delenv(wmod.CACHE_ENV, raising=False)
    design.clear_design_cache()
    yield tmp_path / "weights"
    design.clear_design_cache()


def _args(sc):
    return sc.well, sc.well.beta_init, sc.ground_valve, sc.te_s


def _same_bits(a: LinearModel, b: LinearModel) -> None:
    assert a.te.hex() == b.te.hex()
    for name in _ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype == np.float64 and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name


def _entries(folder: Path) -> list[Path]:
    return sorted(folder.glob("design-*.json"))


def test_cached_model_is_linearize_bit_for_bit(scenario, folder):
    ref = linearize(*_args(scenario))
    first = design.design_model(scenario)  # computed, written
    (entry,) = _entries(folder)
    design.clear_design_cache()  # the next one comes from the file
    second = design.design_model(scenario)
    third = design.design_model(scenario)  # from memory
    for m in (first, second, third):
        _same_bits(m, ref)
    assert entry.name.startswith("design-") and len(_entries(folder)) == 1


def test_a_second_load_does_not_linearize(scenario, folder, monkeypatch):
    design.design_model(scenario)
    design.clear_design_cache()

    def forbidden(*args, **kwargs):
        raise AssertionError("linearize called although the design model is cached")

    monkeypatch.setattr(design, "linearize", forbidden)
    _same_bits(design.design_model(scenario), linearize(*_args(scenario)))


def test_the_caller_owns_its_arrays(scenario, folder):
    m = design.design_model(scenario)
    m.A[0, 0] += 1.0
    m.gain[:] = 0.0
    _same_bits(design.design_model(scenario), linearize(*_args(scenario)))


@pytest.mark.parametrize(
    "change",
    [
        lambda w: {"k_MPa_per_m3h": (w.k_MPa_per_m3h[0] * (1 + 2**-52), *w.k_MPa_per_m3h[1:])},  # one ulp
        lambda w: {"act_mu_s": tuple(x * 1.5 for x in w.act_mu_s)},
        lambda w: {"tau_c_s": (w.tau_c_s[0] + 0.5, *w.tau_c_s[1:])},
        lambda w: {"wave_speed_m_s": w.wave_speed_m_s * 0.9},
    ],
    ids=["k_one_ulp", "act_mu", "tau_c", "wave_speed"],
)
def test_a_changed_plant_parameter_recomputes(scenario, folder, change):
    design.design_model(scenario)
    well = dataclasses.replace(scenario.well, **change(scenario.well))
    changed = design.cached_linearize(well, well.beta_init, scenario.ground_valve, scenario.te_s)
    assert len(_entries(folder)) == 2  # a second entry: another key
    _same_bits(changed, linearize(well, well.beta_init, scenario.ground_valve, scenario.te_s))


@pytest.mark.parametrize("which", ["beta", "beta0", "te"])
def test_a_changed_operating_point_or_period_recomputes(scenario, folder, which):
    well, beta, beta0, te = _args(scenario)
    design.cached_linearize(well, beta, beta0, te)
    if which == "beta":
        beta = (beta[0] + 0.01, *beta[1:])
    elif which == "beta0":
        beta0 = beta0 - 0.01
    else:
        te = te / 2
    m = design.cached_linearize(well, beta, beta0, te)
    assert len(_entries(folder)) == 2
    _same_bits(m, linearize(well, beta, beta0, te))


def _edit(path: Path, edit) -> None:
    d = json.loads(path.read_text())
    edit(d)
    path.write_text(json.dumps(d))


def _flip_one_value(d):
    """A hand edit: the first nonzero entry of A changed, the file otherwise as written."""
    import base64
    import zlib

    a = np.frombuffer(zlib.decompress(base64.b64decode(d["A"]["f8"])), dtype="<f8").copy()
    a[np.flatnonzero(a)[0]] *= 2.0
    d["A"]["f8"] = base64.b64encode(zlib.compress(a.tobytes())).decode()


@pytest.mark.parametrize(
    "corrupt",
    [
        lambda p: _edit(p, _flip_one_value),
        lambda p: _edit(p, lambda d: d.update(te=(2.0).hex())),
        lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]),  # truncated
        lambda p: p.write_text("not json"),
        lambda p: p.write_bytes(b"\xff\xfe\x00"),
    ],
    ids=["value_edited", "te_edited", "truncated", "not_json", "not_utf8"],
)
def test_a_corrupt_entry_is_recomputed_and_rewritten(scenario, folder, corrupt):
    ref = linearize(*_args(scenario))
    design.design_model(scenario)
    (path,) = _entries(folder)
    good = path.read_bytes()
    corrupt(path)
    design.clear_design_cache()
    _same_bits(design.design_model(scenario), ref)
    assert path.read_bytes() == good  # rewritten whole


@pytest.mark.parametrize(
    "content",
    [
        lambda e: {**e, "format": "another format"},
        lambda e: {**e, "A": {**e["A"], "shape": [1, e["A"]["shape"][0] * e["A"]["shape"][1]]}},
        lambda e: {**e, "gain": e["beta_bar"]},  # a vector where a matrix belongs
        lambda e: {**e, "q_bar": design._pack(np.array([np.nan, 1.0, 2.0]))},
        lambda e: {**e, "B": {"shape": [2], "f8": "%%%"}},
        lambda e: {k: v for k, v in e.items() if k != "C"},
    ],
    ids=["format", "shape", "matrix_shape", "nan", "bad_base64", "missing"],
)
def test_an_entry_with_a_valid_checksum_but_invalid_content_is_refused(scenario, folder, content):
    """Written through the cache's own writer (so key and checksum match): the values are checked too."""
    ref = linearize(*_args(scenario))
    design.design_model(scenario)
    (path,) = _entries(folder)
    entry = {k: v for k, v in json.loads(path.read_text()).items() if k not in ("key", "checksum")}
    wmod.write_cache_entry(path, content(entry))
    design.clear_design_cache()
    _same_bits(design.design_model(scenario), ref)


def test_cache_off_and_memory_write_no_file(scenario, folder, monkeypatch):
    ref = linearize(*_args(scenario))
    for mode in ("0", "memory"):
        monkeypatch.setenv(wmod.CACHE_ENV, mode)
        design.clear_design_cache()
        _same_bits(design.design_model(scenario), ref)
        _same_bits(design.design_model(scenario), ref)
    assert not folder.exists() or not _entries(folder)


def test_bad_input_is_not_cached(scenario, folder):
    well, beta, beta0, _ = _args(scenario)
    for te in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="te must be"):
            design.cached_linearize(well, beta, beta0, te)
    assert not folder.exists() or not _entries(folder)


def test_clear_with_disk_deletes_the_entries(scenario, folder):
    design.design_model(scenario)
    assert _entries(folder)
    design.clear_design_cache(disk=True)
    assert not _entries(folder)


@pytest.mark.slow
def test_a_warm_process_does_not_import_scipy_linalg(scenario, folder):
    design.design_model(scenario)  # the entry a first run leaves
    code = (
        "import sys; from cosim.scenario import load_scenario; from cosim.design import design_model; "
        f"design_model(load_scenario({str(SCENARIO_DIR / 'paper_flow_control.toml')!r})); "
        "print('scipy.linalg' in sys.modules)"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.slow
def test_scipy_linalg_is_loaded_before_the_blas_limit():
    """linearize imports scipy.linalg (no longer imported with fmu_plant.linear) before it limits the BLAS
    threads: a library loaded inside the limit would keep its threads (a 4 x 4 expm: milliseconds)."""
    code = (
        "import sys, contextlib\n"
        "import fmu_plant.linear as L\n"
        "from fmu_plant.params import DEFAULT_WELL_FILE, load_well\n"
        "seen = []\n"
        "inner = L.single_blas_thread\n"
        "@contextlib.contextmanager\n"
        "def spy():\n"
        "    seen.append('scipy.linalg' in sys.modules)\n"
        "    with inner():\n"
        "        yield\n"
        "L.single_blas_thread = spy\n"
        "print('before', 'scipy.linalg' in sys.modules)\n"
        "L.linearize(load_well(DEFAULT_WELL_FILE))\n"
        "print('at the limit', seen)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.splitlines() == ["before False", "at the limit [True]"]


def test_the_memory_keeps_a_bounded_number_of_models(scenario, folder, monkeypatch):
    monkeypatch.setenv(wmod.CACHE_ENV, "memory")
    well, beta, beta0, te = _args(scenario)
    for i in range(design._DESIGN_MEMO_MAX + 5):
        design.cached_linearize(well, beta, beta0, te * (1 + i / 64))
    assert len(design._DESIGN_MEMO) == design._DESIGN_MEMO_MAX
    _same_bits(design.cached_linearize(well, beta, beta0, te), linearize(well, beta, beta0, te))  # recomputed
