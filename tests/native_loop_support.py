"""The closed loop of a native plant FMU and a native controller FMU in the C master tests/fmi_c_loop.c.

:func:`loop_schedule` writes what the C master reads (value references, the plant's start values, the scenario's
set-points and disturbances sampled at k te as our master applies them); :func:`run_loop` runs it and parses the
rows. Used by tests/test_native_loop.py and benchmarks/bench_native_controllers.py.
"""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

LOOP_C = Path(__file__).with_name("fmi_c_loop.c")


def build_loop_host(out: Path) -> Path:
    """Compile tests/fmi_c_loop.c with the system C compiler into ``out``."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("the C master needs a C compiler (cc or gcc)")
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2"]
    subprocess.run([cc, *flags, "-o", str(out), str(LOOP_C), "-ldl"], check=True)
    return out


@dataclass
class Unpacked:
    """An FMI 2.0 FMU unpacked: its linux64 library, GUID, resource URI and value references by name."""

    lib: Path
    guid: str
    resources: str
    vr: dict[str, int]


def unpack(fmu: Path, folder: Path) -> Unpacked:
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise ValueError(f"{fmu.name}: expected an FMI 2.0 co-simulation FMU, got FMI {md.fmiVersion}")
    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
    lib = folder / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    return Unpacked(
        lib, md.guid, (folder / "resources").as_uri(), {v.name: v.valueReference for v in md.modelVariables}
    )


def loop_schedule(scenario, plant: Unpacked, ctrl: Unpacked, record: list[str]) -> str:
    """The schedule file of tests/fmi_c_loop.c for ``scenario``: the plant's start values as our master sets them
    (:func:`cosim.plant.plant_parameters`, the initial openings and ground valve), the set-points and the ground
    valve wherever they change at a sample t_k = k te, and the disturbances' parameter changes as
    :class:`cosim.master.DisturbanceSchedule` makes them. ``record``: the plant outputs printed per sample."""
    from cosim.master import DisturbanceSchedule
    from cosim.plant import plant_parameters

    if scenario.anomalies.any:
        raise ValueError(f"{scenario.name}: the C master samples cleanly; the scenario has sampling anomalies")
    n, te = scenario.n_layers, scenario.te_s
    start = plant_parameters(scenario.plant, scenario.initial_openings, te / 10.0)
    start.update({f"beta[{i + 1}]": float(scenario.initial_openings[i]) for i in range(n)})
    start["beta0"] = scenario.ground_valve_at(0.0)

    def refs(fmu: Unpacked, fmt: str) -> str:
        return " ".join(str(fmu.vr[fmt.format(i + 1)]) for i in range(n))

    lines = [
        f"loops {n} te {te!r} steps {scenario.n_steps}",
        f"plant-beta {refs(plant, 'beta[{}]')}",
        f"plant-q {refs(plant, 'q[{}]')}",
        f"ctrl-y {refs(ctrl, 'y[{}]')}",
        f"ctrl-r {refs(ctrl, 'r[{}]')}",
        f"ctrl-u {refs(ctrl, 'u[{}]')}",
        f"record {len(record)} " + " ".join(str(plant.vr[name]) for name in record),
    ]
    lines += [f"start {plant.vr[name]} {value!r}" for name, value in start.items()]
    disturbed = sorted({d.parameter for d in scenario.disturbances})
    missing = [p for p in disturbed if p not in start]
    if missing:
        raise ValueError(f"{scenario.name}: no start value for the disturbed parameter(s) {missing}")
    dist = DisturbanceSchedule(scenario.disturbances, {p: start[p] for p in disturbed})
    r_last = None
    beta0 = start["beta0"]
    r_lines = []
    for k in range(scenario.n_steps):
        t = k * te
        lines += [f"set {k} {plant.vr[name]} {value!r}" for name, value in dist.changes_at(t)]
        g = scenario.ground_valve_at(t)
        if g != beta0:
            lines.append(f"set {k} {plant.vr['beta0']} {g!r}")
            beta0 = g
        r = [float(x) for x in scenario.setpoints_at(t)]
        if r != r_last:
            r_lines.append(f"r {k} " + " ".join(repr(x) for x in r))
            r_last = r
    return "\n".join(lines + r_lines + ["end", ""])


def run_loop(host: Path, plant: Unpacked, ctrl: Unpacked, schedule: Path, repeat: int = 1, rows: bool = True):
    """Run the C master; ``(rows, python_in_process, loop_seconds_mean, loop_seconds_min)``. ``rows``: one per
    sample, ``t u1..uN rec1..recM`` (an empty array when ``rows`` is False)."""
    args = [str(host), str(plant.lib), plant.guid, plant.resources, str(ctrl.lib), ctrl.guid, ctrl.resources]
    args += [str(schedule), str(repeat)] + (["print"] if rows else [])
    proc = subprocess.run(args, capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"})
    if proc.returncode != 0:
        raise RuntimeError(f"fmi_c_loop exited {proc.returncode}: {proc.stderr[-2000:]}")
    lines = proc.stdout.splitlines()
    table = np.array([[float(x) for x in ln.split()[2:]] for ln in lines if ln.startswith("row ")])
    python = [ln.split()[1] for ln in lines if ln.startswith("python-in-process ")]
    secs = [ln.split()[1:] for ln in lines if ln.startswith("loop-seconds ")]
    if (python != ["no"] and python != ["yes"]) or len(secs) != 1:
        raise RuntimeError(f"fmi_c_loop printed no summary: {lines[-3:]}")
    return table, python[0] == "yes", float(secs[0][0]), float(secs[0][1])
