"""Per-sample cost of the native (C) controller FMUs against the in-process Python controllers.

    python benchmarks/bench_native_controllers.py [--scenario paper_flow_control] [--kinds pid,mpc,cascade,fusion]
                                                  [--repeat 5]
                                                  [--pythonfmu] [--limits]

The inputs are the measured flows and set-points of an in-process closed-loop run of the scenario (our master, 1200
samples for paper_flow_control). Each native FMU is built for linux64 and driven by a small C timing host
(benchmarks/native_controller_host.c, compiled here with the system cc, no Python in its process): one fmi2SetReal
of the inputs, one fmi2DoStep of te and one fmi2GetReal of the outputs per sample, timed with clock_gettime. The
in-process controller is timed on the same inputs (``step`` + ``observe_applied``), and with ``--pythonfmu`` the
pythonfmu controller FMU through fmpy. Printed per controller: mean, p99 and max microseconds per sample (over
``--repeat`` passes) and the QP iterations per sample (MPC: DAQP's in the C FMU, OSQP's in Python; the C FMU solves
only where a limit is active).

Then the whole closed loop (``--no-loop`` skips it): the native plant FMU and each native controller FMU in the
fixed-step C master tests/fmi_c_loop.c (no Python in its process; io delay of one sample, the FMI coupling), the
whole run from instantiation to free, best and mean of ``--repeat`` passes, against our in-process master at
``io_delay_samples = 1`` (``run_controller`` with the in-process plant and controller: the loop's wall time and
the whole call with the plant's start), and the largest difference of the openings, flows and pump head of the two
(relative to max(1, |value|)).

And the same closed loop in libcosim (``--no-libcosim`` skips it; needs libcosimpy): the system ``waterflood export
--native`` writes (native plant, the native controller FMU of the C master's run, the native set-point source;
FMI 2.0, no Python in any FMU) run by libcosim's fixed-step master through libcosimpy, observing the columns of our
results table: the stepping loop's wall time (best of ``--repeat``) and the whole run (the execution created from
OspSystemStructure.xml, the FMUs loaded and instantiated, the samples read back), against our master's loop and the
C master, and the largest difference of the same columns from our master's run.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

HOST_C = Path(__file__).with_name("native_controller_host.c")


def _stats(us: np.ndarray) -> tuple[float, float, float]:
    return float(us.mean()), float(np.percentile(us, 99)), float(us.max())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper_flow_control")
    ap.add_argument("--kinds", default="pid,mpc,cascade,fusion")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--pythonfmu", action="store_true", help="also time the pythonfmu controller FMU through fmpy")
    ap.add_argument(
        "--limits",
        action="store_true",
        help="MPC with a rate bound of 0.02 per sample and soft upper flow limits 2.1, 2.6, 3.8 m3/h (the QP path: a "
        "limit is active in about 40 %% of the samples)",
    )
    ap.add_argument("--no-loop", action="store_true", help="skip the closed loops (the C master and libcosim)")
    ap.add_argument("--no-libcosim", action="store_true", help="skip the closed loop in libcosim")
    args = ap.parse_args(argv)

    from controllers.factory import build_controller
    from controllers.native import NATIVE_KINDS, build_native_controller_fmu
    from cosim.controller_fmus import scenario_fmu_spec
    from cosim.master import make_plant, run_controller
    from cosim.scenario import load_scenario

    kinds = [k.strip() for k in args.kinds.split(",")]
    bad = [k for k in kinds if k not in NATIVE_KINDS]
    if bad:
        ap.error(f"--kinds must be among {list(NATIVE_KINDS)}, got {bad}")
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        ap.error("needs a C compiler (cc or gcc)")
    sc = load_scenario(args.scenario)
    spec = scenario_fmu_spec(sc, kinds)
    n = sc.n_layers
    config = spec.config
    if args.limits:
        import dataclasses

        mpc = dataclasses.replace(config.mpc, du_max=0.02, y_max=(2.1, 2.6, 3.8)[:n] + (3.8,) * max(0, n - 3))
        config = dataclasses.replace(config, mpc=mpc)
    print(
        f"scenario {sc.name}: {n} loops, te = {sc.te_s:g} s; {args.repeat} passes per controller"
        + ("; MPC with rate and soft flow limits" if args.limits else "")
    )
    print(f"{'controller':<22} {'mean us':>9} {'p99 us':>9} {'max us':>9} {'QP iter mean':>13} {'max':>5}")
    with tempfile.TemporaryDirectory(prefix="bench_native_ctrl_") as tmp:
        host = Path(tmp) / "host"
        subprocess.run([cc, "-std=c99", "-O2", "-o", str(host), str(HOST_C), "-ldl"], check=True)
        for kind in kinds:
            plant = make_plant(sc, None)
            try:
                tab = run_controller(sc, kind, plant, spec.model, spec.weights).table
            finally:
                plant.close()
            y = tab[[f"y_meas[{i + 1}]" for i in range(n)]].to_numpy()
            r = tab[[f"r[{i + 1}]" for i in range(n)]].to_numpy()
            steps = len(tab)
            # in-process Python
            us = []
            iters = []
            for _ in range(args.repeat):
                ctrl = build_controller(kind, spec.model, config)
                ctrl.reset(spec.u_start, spec.y_start)
                for k in range(steps):
                    t0 = time.perf_counter()
                    u = ctrl.step(float(k), y[k], r[k])
                    ctrl.observe_applied(u)
                    us.append((time.perf_counter() - t0) * 1e6)
                    if kind != "pid" and len(iters) < steps:
                        iters.append(ctrl.info["qp_iter" if kind == "mpc" else "mpc.qp_iter"])
            m, p99, mx = _stats(np.array(us))
            it = f"{np.mean(iters):>13.1f} {max(iters):>5.0f}" if iters else f"{'':>13} {'':>5}"
            print(f"{kind + ' in-process':<22} {m:>9.2f} {p99:>9.2f} {mx:>9.2f} {it}")
            # native FMU in the C host
            fmu = build_native_controller_fmu(
                kind, spec.model, config, tmp, u_start=spec.u_start, y_start=spec.y_start, r_start=spec.r_start
            )
            unz = Path(tmp) / f"unz-{kind}"
            with zipfile.ZipFile(fmu) as z:
                z.extractall(unz)
            from fmpy import read_model_description

            md = read_model_description(str(fmu))
            vr = {v.name: v.valueReference for v in md.modelVariables}
            if [vr[f"u[{i + 1}]"] for i in range(n)] != list(range(2 * n, 3 * n)):  # the host reads u after y, r
                raise RuntimeError("unexpected value references of u[i]")
            inputs = Path(tmp) / f"in-{kind}.txt"
            np.savetxt(inputs, np.column_stack([y, r]), fmt="%.17g")
            lib = unz / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
            iter_vr = vr.get("mpc.qp_iter", -1)  # the MPC, the cascade's and the fusion's MPC
            out = (
                subprocess.run(
                    [
                        str(host),
                        "fmi2",
                        str(lib),
                        md.guid,
                        str(2 * n),
                        str(steps),
                        str(inputs),
                        str(iter_vr),
                        str(args.repeat),
                    ],
                    capture_output=True,
                    text=True,
                    check=True,
                )
                .stdout.splitlines()[-1]
                .split()
            )
            m, p99, mx, itm, itx = (float(x) for x in out)
            it = f"{itm:>13.1f} {itx:>5.0f}" if kind != "pid" else f"{'':>13} {'':>5}"
            print(f"{kind + ' native C host':<22} {m:>9.2f} {p99:>9.2f} {mx:>9.2f} {it}")
            if args.pythonfmu and not args.limits:
                from cosim.controller_fmus import build_scenario_fmus
                from cosim.plant import FmuController

                path = build_scenario_fmus(sc, tmp, [kind])[kind]
                us = []
                for _ in range(args.repeat):
                    fc = FmuController(path)
                    fc.reset(spec.u_start, spec.y_start)
                    for k in range(steps):
                        t0 = time.perf_counter()
                        fc.step(float(k), y[k], r[k])
                        us.append((time.perf_counter() - t0) * 1e6)
                    fc.close()
                m, p99, mx = _stats(np.array(us))
                print(f"{kind + ' pythonfmu (fmpy)':<22} {m:>9.2f} {p99:>9.2f} {mx:>9.2f}")
        if not args.no_loop:
            _closed_loop(sc, kinds, spec, config, Path(tmp), args.repeat, not args.no_libcosim)
    return 0


def _closed_loop(sc, kinds, spec, config, tmp: Path, repeat: int, libcosim: bool) -> None:
    """The closed loop of the native plant and each native controller in the C master against our master."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from native_loop_support import build_loop_host, loop_schedule, run_loop, unpack

    from controllers.factory import build_controller
    from controllers.native import build_native_controller_fmu
    from cosim.master import make_plant, run_controller
    from fmu_plant.native import build_native_fmu

    n = sc.n_layers
    record = [f"q[{i + 1}]" for i in range(n)] + ["H"]
    cols = ["time"] + [f"u[{i + 1}]" for i in range(n)] + record
    host = build_loop_host(tmp / "fmi_c_loop")
    plant = unpack(build_native_fmu(tmp / "plant-fmu", sc.well, "2", ("linux64",)), tmp / "plant")
    print(
        f"\nclosed loop, {sc.duration_s:g} s ({sc.n_steps} samples), io delay 1 sample; C master: native plant + "
        f"native controller, no Python in the process; {repeat} passes"
    )
    print(
        f"{'controller':<12} {'C best ms':>10} {'C mean ms':>10} {'master loop ms':>15} {'master call ms':>15} "
        f"{'x (loop)':>9} {'x (call)':>9} {'max diff':>9}"
    )
    in_libcosim = []
    for kind in kinds:
        fmu = build_native_controller_fmu(
            kind,
            spec.model,
            config,
            tmp / f"loop-{kind}",
            u_start=spec.u_start,
            y_start=spec.y_start,
            r_start=spec.r_start,
        )
        ctrl = unpack(fmu, tmp / f"loop-{kind}" / "unz")
        schedule = tmp / f"loop-{kind}.txt"
        schedule.write_text(loop_schedule(sc, plant, ctrl, record), encoding="utf-8")
        rows, python, _, _ = run_loop(host, plant, ctrl, schedule)
        if python:
            raise RuntimeError("libpython is mapped into the C master")
        _, _, c_mean, c_best = run_loop(host, plant, ctrl, schedule, repeat=repeat, rows=False)
        loops, calls = [], []
        ref = None
        for _ in range(repeat):
            p = make_plant(sc, None)
            try:
                t0 = time.perf_counter()
                res = run_controller(
                    sc, kind, p, io_delay_samples=1, controller=build_controller(kind, spec.model, config)
                )
                calls.append(time.perf_counter() - t0)
            finally:
                p.close()
            loops.append(res.wall_s)
            ref = res.table[cols].to_numpy()
        assert ref is not None
        diff = float((np.abs(rows[:, 1:] - ref[:, 1:]) / np.maximum(1.0, np.abs(ref[:, 1:]))).max())
        ml, mc = min(loops), min(calls)
        print(
            f"{kind:<12} {c_best * 1e3:>10.2f} {c_mean * 1e3:>10.2f} {ml * 1e3:>15.1f} {mc * 1e3:>15.1f} "
            f"{ml / c_best:>9.1f} {mc / c_best:>9.1f} {diff:>9.1e}"
        )
        in_libcosim.append((kind, fmu, ml, c_best, res.table))
    if libcosim:
        _libcosim_loop(sc, in_libcosim, tmp, repeat)


def _libcosim_loop(sc, runs, tmp: Path, repeat: int) -> None:
    """The native system of each kind (its native controller FMU given) in libcosim against our master."""
    from importlib.util import find_spec

    if find_spec("libcosimpy") is None:
        print("\nlibcosim: not installed (pip install 'waterflood-cosim[libcosim]'); skipped")
        return
    from cosim.engines import export_system, run_exported
    from cosim.results import describe_column

    print(
        f"\nclosed loop in libcosim (libcosimpy), {sc.duration_s:g} s: the native system of waterflood export --native "
        f"(plant, controller, set-point source: C, FMI 2.0); {repeat} passes"
    )
    print(
        f"{'controller':<12} {'libcosim loop ms':>17} {'libcosim run ms':>16} {'master loop ms':>15} "
        f"{'C master ms':>12} {'x master':>9} {'/ C master':>11} {'max diff':>9}"
    )
    for kind, fmu, master_loop, c_best, ref in runs:
        system = export_system(sc, kind, tmp / f"libcosim-{kind}", fmu, native=True)
        loops, calls = [], []
        table = None
        for _ in range(repeat):
            t0 = time.perf_counter()
            res = run_exported(sc, "libcosim", system)
            calls.append(time.perf_counter() - t0)
            loops.append(res.wall_s)
            table = res.table
        assert table is not None
        common = [c for c in ref.columns if c in table.columns and not describe_column(c).wall_clock]
        diff = max(
            float(np.nanmax(np.abs(table[c] - ref[c]) / np.maximum(1.0, np.abs(ref[c].to_numpy())))) for c in common
        )
        lb, cb = min(loops), min(calls)
        print(
            f"{kind:<12} {lb * 1e3:>17.2f} {cb * 1e3:>16.1f} {master_loop * 1e3:>15.1f} {c_best * 1e3:>12.2f} "
            f"{master_loop / lb:>9.1f} {lb / c_best:>11.1f} {diff:>9.1e}"
        )


if __name__ == "__main__":
    sys.exit(main())
