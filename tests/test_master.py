"""The co-simulation master: time base, anomaly injection, disturbances, mismatch, FMU errors, results."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cosim.exceptions import MasterError
from cosim.master import make_plant, run_controller, run_scenario
from cosim.plant import FmuPlant, InProcessPlant
from cosim.results import read_results, write_results
from cosim.scenario import Anomalies, Disturbance, Outage, load_scenario


@pytest.fixture(scope="module")
def base():
    """The paper's flow-control scenario, 60 s."""
    return load_scenario("paper_flow_control").replace(duration_s=60.0)


class SpyPlant(FmuPlant):
    """The FMU plant, recording every fmi2DoStep call."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.steps: list[tuple[float, float]] = []

    def do_step(self, t, h):
        self.steps.append((t, h))
        super().do_step(t, h)


def _run(sc, kind="pid", plant=None):
    plant = plant or InProcessPlant(sc.plant)
    try:
        return run_controller(sc, kind, plant).table
    finally:
        plant.close()


def test_time_is_t0_plus_k_te_never_accumulated(base):
    sc = base.replace(te_s=0.3, duration_s=30.0)
    df = _run(sc)
    assert np.array_equal(df["time"].to_numpy(), 0.0 + np.arange(100) * 0.3)
    accumulated = np.cumsum(np.r_[0.0, np.full(99, 0.3)])
    assert not np.array_equal(accumulated, df["time"].to_numpy())  # the difference is real


@pytest.mark.fmu
def test_jitter_changes_the_step_sizes_the_fmu_sees(base, built_fmu):
    sc = base.replace(anomalies=Anomalies(jitter_s=0.3))
    plant = SpyPlant(built_fmu)
    df = _run(sc, plant=plant)
    t, h = np.array(plant.steps).T
    assert h.std() > 0.1 and h.min() > 1.0 - 0.6 and h.max() < 1.0 + 0.6
    assert np.array_equal(t, df["time"].to_numpy())
    assert t[-1] + h[-1] == pytest.approx(60.0, abs=1e-12)  # the run ends on time
    off = df["time"].to_numpy() - np.arange(60)
    assert np.all(np.abs(off) <= 0.3) and np.count_nonzero(off) >= 50
    assert np.allclose(off, df["anom.jitter_s"].to_numpy(), atol=1e-12)


def test_lost_samples_hold_the_last_measurement(base):
    sc = base.replace(anomalies=Anomalies(drop_probability=0.3, outages=(Outage(20.0, 5.0),)))
    df = _run(sc)
    q = df[["q[1]", "q[2]", "q[3]"]].to_numpy()
    y = df[["y_meas[1]", "y_meas[2]", "y_meas[3]"]].to_numpy()
    held = df["anom.held"].to_numpy() == 1
    assert 10 <= held.sum() <= 35
    assert held[20:25].all()  # the outage
    k = np.nonzero(held)[0]
    assert np.array_equal(y[k], y[k - 1])  # a lost sample repeats what the controller last got
    assert not np.array_equal(y[k], q[k])  # ... which is not the current flow
    assert np.array_equal(y[~held], q[~held])  # no noise configured: received samples are exact


def test_measurement_delay(base):
    df = _run(base.replace(anomalies=Anomalies(delay_samples=3)))
    q = df[["q[1]", "q[2]", "q[3]"]].to_numpy()
    y = df[["y_meas[1]", "y_meas[2]", "y_meas[3]"]].to_numpy()
    assert np.array_equal(y[3:], q[:-3])


def test_noise_and_quantisation_are_seeded(base):
    an = Anomalies(noise_std=(0.05, 0.05, 0.05), quantization=0.01)
    a = _run(base.replace(anomalies=an))
    b = _run(base.replace(anomalies=an))
    c = _run(base.replace(anomalies=an, seed=99))
    ya = a[["y_meas[1]", "y_meas[2]", "y_meas[3]"]].to_numpy()
    assert np.array_equal(ya, b[["y_meas[1]", "y_meas[2]", "y_meas[3]"]].to_numpy())
    assert not np.array_equal(ya, c[["y_meas[1]", "y_meas[2]", "y_meas[3]"]].to_numpy())
    assert np.allclose(ya / 0.01, np.round(ya / 0.01), atol=1e-9)
    assert 0.03 < a["anom.noise[1]"].std() < 0.07


def test_every_controller_sees_the_same_anomalies(base):
    sc = base.replace(anomalies=Anomalies(jitter_s=0.2, drop_probability=0.2, noise_std=(0.01,) * 3))
    res = run_scenario(sc, ["pid", "mpc"])
    cols = [c for c in res[0].table.columns if c.startswith("anom.")]
    assert res[0].table[cols].equals(res[1].table[cols])


@pytest.mark.fmu
def test_disturbances_reach_the_fmu(base, built_fmu):
    sc = base.replace(
        disturbances=(
            Disturbance(t_s=20.0, parameter="pump_H0", scale=0.9, ramp_s=5.0),
            Disturbance(t_s=40.0, parameter="b[2]", value=2.2),
        )
    )
    plant = FmuPlant(built_fmu)
    try:
        df = run_controller(sc, "mpc", plant).table
        assert plant.get(["pump_H0", "b[2]"]).tolist() == pytest.approx([630.0, 2.2], abs=1e-12)
    finally:
        plant.close()
    h0 = df["par.pump_H0"].to_numpy()
    assert np.all(h0[:20] == 700.0) and h0[22] == pytest.approx(700 - 70 * 2 / 5) and np.all(h0[25:] == 630.0)
    assert np.all(df["par.b[2]"].to_numpy()[:40] == 2.07) and np.all(df["par.b[2]"].to_numpy()[40:] == 2.2)
    # the pump head drop is felt: the head falls by about 70 m within a few samples of the ramp's end
    assert df["H"].iloc[30] < df["H"].iloc[15] - 50


@pytest.mark.fmu
def test_mismatch_reaches_the_plant_not_the_design(built_fmu):
    sc = load_scenario("paper_model_mismatch").replace(duration_s=5.0)
    plant = FmuPlant(built_fmu)
    try:
        run_controller(sc, "pid", plant)
        tau = plant.get(["tau_c[1]", "tau_c[2]", "tau_c[3]"])
        k = plant.get(["k[1]", "k[3]"])
    finally:
        plant.close()
    assert np.allclose(tau, 3.0 * np.array(sc.well.tau_c_s), rtol=1e-12)
    assert np.allclose(k, [sc.well.k_MPa_per_m3h[0] / 1.3, sc.well.k_MPa_per_m3h[2] / 1.3], rtol=1e-12)


@pytest.mark.fmu
def test_fmu_and_in_process_plant_agree(base, built_fmu):
    a = _run(base, "cascade", FmuPlant(built_fmu))
    b = _run(base, "cascade")
    for col in ("q[1]", "q[3]", "P", "H", "u[2]", "beta_act[1]"):
        assert np.max(np.abs(a[col].to_numpy() - b[col].to_numpy())) <= 1e-12, col


@pytest.mark.fmu
def test_fmu_with_another_layer_count_is_refused(base, tmp_path):
    from fmu_plant.build import build_fmu

    fmu2 = build_fmu(tmp_path, n_layers=2)
    with pytest.raises(MasterError, match=r"has 2 layers but the well paper_3layer.toml has 3.*--layers 3"):
        make_plant(base, fmu2)


@pytest.mark.fmu
def test_fmu_refusal_is_reported_with_its_log(built_fmu, base):
    plant = FmuPlant(built_fmu)
    try:
        from cosim.plant import plant_parameters

        plant.start(0.0, plant_parameters(base.plant, base.initial_openings, 0.1), {})
        with pytest.raises(MasterError, match=r"fmi2DoStep\(t=0.0, h=-1.0\) returned status 2; FMU log: .*step size"):
            plant.do_step(0.0, -1.0)
        with pytest.raises(MasterError, match=r"rejected b\[2\] = -1.0.*opening pressure b must be >= 0"):
            plant.set_parameter("b[2]", -1.0)
    finally:
        plant.close()
    with pytest.raises(MasterError, match="not found"):
        FmuPlant(built_fmu.parent / "missing.fmu")


def test_controller_failure_names_time_and_controller(base, monkeypatch):
    from controllers.pid import PID

    calls = {"n": 0}
    original = PID.step

    def failing(self, t, y, r):
        calls["n"] += 1
        if calls["n"] > 10:
            raise ValueError("boom")
        return original(self, t, y, r)

    monkeypatch.setattr(PID, "step", failing)
    with pytest.raises(MasterError, match=r"pid controller failed at t = 10 s: boom"):
        _run(base)


def test_results_files_roundtrip(base, tmp_path):
    res = run_scenario(base, ["pid", "fusion"], weights=[0.3, 0.4, 0.5])
    written = write_results(tmp_path, base, res)
    assert [p.name for p in written] == ["results.csv", "results.parquet", "results.json"]
    for name in ("results.csv", "results.parquet"):
        df, meta = read_results(tmp_path / name)
        assert meta["scenario"] == "paper_flow_control" and meta["controllers"] == ["pid", "fusion"]
        assert meta["fusion_weights"] == [0.3, 0.4, 0.5]
        assert meta["versions"]["numpy"] == np.__version__ and "fmpy" in meta["versions"]
        assert meta["scenario_toml"]["te_s"] == 1.0
        assert set(df["controller"]) == {"pid", "fusion"} and len(df) == 120
        fus = df[df["controller"] == "fusion"]
        assert np.allclose(fus["q[2]"].to_numpy(), res[1].table["q[2]"].to_numpy(), rtol=1e-12)
        assert "ctrl.u_m[1]" in df.columns  # the controller's internals are recorded
        assert "ctrl.mpc.qp_solve_us" not in df.columns  # wall clock: in the sidecar, not in the data
    _, side = read_results(tmp_path / "results.csv")
    assert side["wall_clock"]["loop_s"].keys() == {"pid", "fusion"}
    qp = side["wall_clock"]["columns"]["ctrl.mpc.qp_solve_us"]["fusion"]
    assert qp["unit"] == "us" and 0 < qp["median"] <= qp["p95"] <= qp["max"] <= qp["total"]
    assert qp["total"] == pytest.approx(res[1].table["ctrl.mpc.qp_solve_us"].sum())
    assert not list(tmp_path.glob(".*"))


def test_writing_is_all_or_nothing(base, tmp_path, monkeypatch):
    res = run_scenario(base, ["pid"])
    (tmp_path / "results.parquet").write_bytes(b"previous run")
    import pyarrow.parquet as pq

    def broken(table, where, **kw):
        with open(where, "wb") as f:
            f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", broken)
    with pytest.raises(OSError, match="disk full"):
        write_results(tmp_path, base, res)
    assert (tmp_path / "results.parquet").read_bytes() == b"previous run"  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.parquet"]  # no new CSV, no temp left


def test_scenario_replace_is_a_dataclass_copy(base):
    assert dataclasses.replace(base, duration_s=10.0).n_steps == 10


def test_result_files_get_normal_permissions(base, tmp_path):
    import os
    import stat

    written = write_results(tmp_path, base, run_scenario(base.replace(duration_s=5.0), ["pid"]))
    mask = os.umask(0)
    os.umask(mask)
    for p in written:
        assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask
