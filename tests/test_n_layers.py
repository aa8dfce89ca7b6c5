"""N layers end to end (1, 2, 5 and 12): settings, every controller, optimal weights, the FMU and the plots.

Each well is :func:`fmu_plant.scaling.well_for_layers` (the paper's 3 layers repeated, wellhead scaled so every
layer keeps its template layer's flow), written with :func:`well_to_toml` next to a scenario file in
``tmp_path``. Set-points repeat the paper's flow-control ones in the same way (Sec. 4.1: 2.0, 1.5, 3.0 m^3/h,
then 1.0, 2.5, 3.7 m^3/h), so every one is reachable. The runs start at the nozzles' minimum opening (the
paper's start-up), step the set-points at 120 s and end at 250 s (the calibrated stem is a 7 s lag).

Tracking is judged with the band of Table 3's settling time: a flow has reached its set-point when it is
within +-2 % of it. The 12-layer case is in the slow tier.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from controllers.exceptions import ControllerSettingsError
from controllers.factory import ControllerConfig
from controllers.paper import PAPER_MPC, PAPER_PID, PAPER_WEIGHTS
from controllers.weights import first_peak_overshoot, fusion_step_response, optimal_weights
from cosim import plots
from cosim.design import controller_config, design_model
from cosim.exceptions import ScenarioError
from cosim.master import make_plant, run_controller
from cosim.scenario import load_scenario
from fmu_plant.params import well_to_toml
from fmu_plant.scaling import well_for_layers

KINDS = ("pid", "mpc", "cascade", "fusion")
START = (2.0, 1.5, 3.0)  # m^3/h, the paper's set-points of its layers 1-3 (Fig. 10) ...
STEPPED = (1.0, 2.5, 3.7)  # ... and after its set-point steps
T_STEP_S = 120.0
DURATION_S = 250.0
BAND = 0.02  # Table 3's settling band: +-2 % of the set-point
FMU_KIND = {1: "pid", 2: "mpc", 5: "cascade", 12: "fusion"}  # one controller per N through the built FMU
N_LAYERS = [1, 2, pytest.param(5, marks=pytest.mark.slow), pytest.param(12, marks=pytest.mark.slow)]


def _analysis(n: int) -> dict:
    """Settings of the weight analysis: the defaults for small wells, a coarser search for large ones (each
    extra loop adds a closed-loop simulation per grid point; the result is still exactly overshoot-free)."""
    if n <= 2:
        return {}
    if n <= 5:
        return {"coarse": 5, "xtol": 8e-3, "max_sweeps": 1, "n_steps": 100}
    return {"coarse": 3, "xtol": 9.9e-3, "max_sweeps": 1, "n_steps": 50}


def _write_scenario(folder: Path, n: int, controllers: str = "") -> Path:
    """An n-layer well file and a scenario file using it; ``controllers`` is extra TOML for [controllers]."""
    (folder / "well.toml").write_text(well_to_toml(well_for_layers(n)), encoding="utf-8")
    lines = [
        f'name = "n{n}"',
        'well = "well.toml"',
        "te_s = 1.0",
        f"duration_s = {DURATION_S}",
        "[initial]",
        "openings = 0.0",
        "ground_valve = 1.0",
    ]
    for j in range(n):
        lines += [
            "[[setpoints]]",
            f"initial = {START[j % 3]}",
            f'changes = [{{ type = "step", t_s = {T_STEP_S}, value = {STEPPED[j % 3]} }}]',
        ]
    lines += ["[controllers]", 'run = ["pid", "mpc", "cascade", "fusion"]', "[controllers.fusion]"]
    lines += ['weights = "optimal"', controllers, "[outputs]", f'dir = "{(folder / "out").as_posix()}"']
    path = folder / f"n{n}.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _cycled(values, n):
    return tuple(values[j % 3] for j in range(n))


# ---------------------------------------------------------------------------------------------------
# settings for N loops
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 3, 5, 12])
def test_per_loop_defaults_repeat_the_papers_loops(n):
    cfg = ControllerConfig.from_dict({}, n_loops=n)
    expected = {
        "pid.kp_pct": _cycled(PAPER_PID["kp_pct"], n),
        "pid.ti_s": _cycled(PAPER_PID["ti_s"], n),
        "pid.td_s": _cycled(PAPER_PID["td_s"], n),
        "mpc.q_weight": _cycled(PAPER_MPC["q_weight"], n),
        "mpc.r_weight": _cycled(PAPER_MPC["r_weight"], n),
        "mpc.correction": _cycled(PAPER_MPC["correction"], n),
        "fusion.weights": _cycled(PAPER_WEIGHTS, n),
    }
    for key, value in expected.items():
        part, name = key.split(".")
        assert getattr(getattr(cfg, part), name) == value, key
    assert cfg.mpc.prediction_horizon == PAPER_MPC["prediction_horizon"]
    cfg.check_loops(n)


def test_three_loops_are_the_papers_defaults_unchanged():
    assert ControllerConfig.from_dict({}, n_loops=3) == ControllerConfig() == ControllerConfig.from_dict({})


def test_hand_written_defaults_for_five_loops():
    cfg = ControllerConfig.from_dict({"pid": {"ti_s": 2.0}}, n_loops=5)
    assert cfg.pid.kp_pct == (2.75, 3.00, 7.67, 2.75, 3.00)
    assert cfg.pid.ti_s == 2.0  # a given scalar stays a scalar (every loop)
    assert cfg.fusion.weights == (0.625, 0.57, 0.25, 0.625, 0.57)


@pytest.mark.parametrize(
    ("data", "n", "match"),
    [
        (
            {"pid": {"kp_pct": [1.0, 2.0, 3.0]}},
            5,
            r"^controllers\.pid: kp_pct must have 5 values \(one per loop\), got 3$",
        ),
        (
            {"mpc": {"r_weight": [1.0, 2.0]}},
            1,
            r"^controllers\.mpc: r_weight must have 1 values \(one per loop\), got 2$",
        ),
        ({"fusion": {"weights": [0.5] * 3}}, 12, r"^controllers\.fusion: weights must have 12 values"),
        ({}, 0, r"^n_loops must be an integer >= 1, got 0$"),
    ],
)
def test_given_per_loop_settings_must_have_n_values(data, n, match):
    with pytest.raises(ControllerSettingsError, match=match):
        ControllerConfig.from_dict(data, n_loops=n)


def test_a_scenario_with_three_gains_for_five_layers_names_the_file(tmp_path):
    path = _write_scenario(tmp_path, 5, "[controllers.pid]\nkp_pct = [2.75, 3.00, 7.67]")
    with pytest.raises(ScenarioError, match=r"n5\.toml: controllers\.pid: kp_pct must have 5 values .*got 3$"):
        load_scenario(path)


@pytest.mark.parametrize("n", [1, 2, 5, 12])
def test_scenario_of_n_layers_parses(tmp_path, n):
    sc = load_scenario(_write_scenario(tmp_path, n))
    assert sc.n_layers == n and sc.well == well_for_layers(n)
    assert sc.fusion_weights == "optimal"
    assert len(sc.controller_config.fusion.weights) == n
    assert sc.initial_openings == (0.0,) * n
    np.testing.assert_array_equal(sc.setpoints_at(0.0), _cycled(START, n))
    np.testing.assert_array_equal(sc.setpoints_at(T_STEP_S), _cycled(STEPPED, n))


# ---------------------------------------------------------------------------------------------------
# runs (in-process plant): every controller, fusion with fixed and with optimal weights
# ---------------------------------------------------------------------------------------------------
class Case:
    """One well size: its scenario, the optimal weights and every run (``"fusion*"`` = optimal weights)."""

    def __init__(self, folder: Path, n: int) -> None:
        self.folder = folder
        self.n = n
        self.scenario = load_scenario(_write_scenario(folder, n))
        self.model = design_model(self.scenario)
        self.analysis = optimal_weights(self.model, controller_config(self.scenario), **_analysis(n))
        # every run on the one design model (its step response is the costly part for many layers); fusion
        # with the configured (fixed) weights and, as "fusion*", with the optimal ones
        self.results = {k: self.run(k, _cycled(PAPER_WEIGHTS, n) if k == "fusion" else None) for k in KINDS}
        self.results["fusion*"] = self.run("fusion", self.analysis.weights)
        self.tables = {k: r.table for k, r in self.results.items()}

    def run(self, kind: str, weights=None, fmu=None):
        plant = make_plant(self.scenario, fmu)
        try:
            return run_controller(self.scenario, kind, plant, self.model, weights)
        finally:
            plant.close()


@pytest.fixture(scope="module", params=N_LAYERS, ids=lambda n: f"{n}layers")
def case(request, tmp_path_factory) -> Case:
    return Case(tmp_path_factory.mktemp(f"n{request.param}"), request.param)


def _relative_errors(df, n: int, t: float) -> np.ndarray:
    row = df[np.isclose(df["time"], t)].iloc[0]
    return np.array([abs(row[f"q[{i}]"] - row[f"r[{i}]"]) / row[f"r[{i}]"] for i in range(1, n + 1)])


@pytest.mark.parametrize("kind", [*KINDS, "fusion*"])
def test_every_controller_brings_every_layer_to_its_setpoint(case, kind):
    df = case.tables[kind]
    assert len(df) == round(DURATION_S) and np.isfinite(df[[f"q[{i + 1}]" for i in range(case.n)]]).all().all()
    for t in (T_STEP_S - 1.0, DURATION_S - 1.0):  # the last sample before the step and of the run
        err = _relative_errors(df, case.n, t)
        assert err.max() < BAND, (kind, t, f"worst layer {int(err.argmax()) + 1}: {100 * err.max():.3f} %")
    u = df[[f"u[{i + 1}]" for i in range(case.n)]].to_numpy()
    assert np.all((u >= 0.0) & (u <= 1.0))


def test_fusion_runs_with_the_weights_it_was_given(case):
    fixed, optimal = case.results["fusion"], case.results["fusion*"]
    np.testing.assert_array_equal(fixed.weights, _cycled(PAPER_WEIGHTS, case.n))
    np.testing.assert_array_equal(optimal.weights, case.analysis.weights)
    for i in range(case.n):
        assert case.tables["fusion*"][f"ctrl.w[{i + 1}]"].iloc[0] == case.analysis.weights[i]


def test_optimal_weights_have_n_values_in_0_1_and_meet_the_criterion(case):
    w = case.analysis.weights
    assert w.shape == (case.n,) and np.all((w >= 0.0) & (w <= 1.0)), w
    assert len(case.analysis.rule) == case.n
    # Eq. 34/39: at w* the first peak of each loop's set-point response does not overshoot (tol 1e-3 of the step)
    cfg = controller_config(case.scenario)
    n_steps = _analysis(case.n).get("n_steps", 150)
    for i in range(case.n):
        if "overshoot-free" in case.analysis.rule[i]:
            y = fusion_step_response(case.model, cfg, i, w, 0.1, n_steps)
            sigma = first_peak_overshoot((y[:, i] - y[0, i]) / 0.1)
            assert sigma <= 1e-3, (i, w[i], sigma)


# ---------------------------------------------------------------------------------------------------
# the built FMU
# ---------------------------------------------------------------------------------------------------
@pytest.mark.fmu
def test_the_built_fmu_runs_like_the_in_process_plant(case):
    from fmu_plant.build import build_fmu

    kind = FMU_KIND[case.n]
    fmu = build_fmu(case.folder / "fmu", n_layers=case.n)
    res = case.run(kind, case.analysis.weights if kind == "fusion" else None, fmu)
    ref = case.tables["fusion*" if kind == "fusion" else kind]
    cols = [f"q[{i + 1}]" for i in range(case.n)] + [f"u[{i + 1}]" for i in range(case.n)]
    diff = float(np.max(np.abs(res.table[cols].to_numpy() - ref[cols].to_numpy())))
    assert diff <= 1e-9, diff  # m^3/h and opening fraction: the same slave code on both sides of FMI
    assert _relative_errors(res.table, case.n, DURATION_S - 1.0).max() < BAND


# ---------------------------------------------------------------------------------------------------
# plots: written, and readable (no legend on a panel, panels apart and not too small)
# ---------------------------------------------------------------------------------------------------
def _check_layout(fig, min_panel_in=(2.5, 1.2)) -> None:
    fig.draw_without_rendering()  # the layout engine places everything
    panels = [ax.get_window_extent() for ax in fig.axes if ax.get_visible()]
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert legends
    for leg in legends:
        box = leg.get_window_extent()
        assert not any(box.overlaps(p) for p in panels), f"a legend covers a panel: {box} {panels}"
    for a, b in itertools.combinations(panels, 2):
        assert not a.overlaps(b), (a, b)
    for p in panels:
        assert p.width / fig.dpi >= min_panel_in[0] and p.height / fig.dpi >= min_panel_in[1], (p, fig.dpi)


def _ladder(case) -> dict:
    responses: dict[int, dict[float, tuple]] = {}
    cfg = controller_config(case.scenario)
    for i in range(case.n):
        responses[i] = {}
        for w in sorted({0.0, 1.0, float(case.analysis.weights[i])}):
            ws = case.analysis.weights.copy()
            ws[i] = w
            y = fusion_step_response(case.model, cfg, i, ws, 0.1, 30)
            responses[i][w] = (np.arange(y.shape[0]) * case.model.te, (y[:, i] - y[0, i]) / 0.1)
    return responses


@pytest.mark.slow
@pytest.mark.parametrize(
    "case",
    [1, 2, pytest.param(5, marks=pytest.mark.slow), pytest.param(12, marks=[pytest.mark.slow, pytest.mark.extended])],
    ids=lambda n: f"{n}layers",
    indirect=True,
)  # the 12-layer figures (about 14 s) in make test-extended
def test_plots_are_written_and_readable(case, tmp_path):
    well = case.scenario.well
    responses = _ladder(case)
    figures = {
        "flows.png": lambda: plots.layer_flows_figure(case.tables),
        "equipment.png": lambda: plots.equipment_figure(case.tables),
        "fig18.png": lambda: plots.weight_ladder_figure(responses, case.analysis.weights, 0.1),
        "fig4.png": lambda: plots.pressure_flow_figure(well),
        "fig5.png": lambda: plots.wave_amplitude_figure(well),
    }
    for name, make in figures.items():
        fig = make()
        _check_layout(fig)
        if name == "flows.png":
            assert sum(ax.get_visible() for ax in fig.axes) == case.n  # one panel per layer
        plots.save_figure(fig, tmp_path / name)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(figures)  # every figure, nothing else
    for name in names:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
