"""The plant FMU stepped in m communication steps per te against whole steps: the largest flow difference.

The exported system with the sampling channel steps the plant at te/2 (te/16 with the shipped jitter) while our
master steps it at te; the inputs change only at the instants k te here, so the two must agree to rounding::

    python benchmarks/plant_substeps.py                 # m = 2 and 16, paper_poor_sampling's plant, 1200 s
    python benchmarks/plant_substeps.py --steps 2,4,8 --duration 300
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", default="2,16", help="communication steps per te to compare with 1")
    ap.add_argument("--duration", type=float, default=1200.0, help="s")
    args = ap.parse_args()

    from cosim.plant import FmuPlant, plant_parameters
    from cosim.scenario import load_scenario
    from fmu_plant.build import build_fmu

    sc = load_scenario("paper_poor_sampling")
    te, n = sc.te_s, round(args.duration / sc.te_s)
    ms = [1, *(int(x) for x in args.steps.split(","))]
    u = np.random.default_rng(1).uniform(0.1, 0.9, (n, sc.n_layers))  # a new opening every te
    params = plant_parameters(sc.plant, sc.initial_openings, te / 10.0)
    inputs = {f"beta[{i + 1}]": sc.initial_openings[i] for i in range(sc.n_layers)} | {"beta0": sc.ground_valve}
    with tempfile.TemporaryDirectory() as tmp:
        fmu = build_fmu(tmp, sc.plant)
        plants = [FmuPlant(fmu, f"well{m}") for m in ms]
        for p in plants:
            p.start(0.0, params, inputs)
        refs = plants[0].value_references([f"q[{i + 1}]" for i in range(sc.n_layers)])
        worst = dict.fromkeys(ms[1:], 0.0)
        for k in range(n):
            q = []
            for p, m in zip(plants, ms, strict=True):
                p.set_inputs(u[k], sc.ground_valve)
                for j in range(m):
                    p.do_step(k * te + j * te / m, te / m)
                q.append(p.get_refs(refs))
            for m, qm in zip(ms[1:], q[1:], strict=True):
                worst[m] = max(worst[m], float(np.max(np.abs(qm - q[0]))))
        for p in plants:
            p.close()
    for m, w in worst.items():
        print(f"te/{m}: largest |q - q(whole steps)| over {n} samples = {w:.3g} m3/h")


if __name__ == "__main__":
    main()
