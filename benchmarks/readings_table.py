"""Table 3 of every reading of the paper's controller equations (decoupler x weight rule x structure), in-process, on
paper_flow_control: prints one line per run (docs/REPRODUCTION.md, "Every reading of the controller equations")."""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from controllers.paper import PAPER_WEIGHTS
from controllers.weights import optimal_weights
from controllers.weights_closed_form import closed_form_weights
from cosim.design import controller_config, design_model
from cosim.master import metrics_spec, run_scenario
from cosim.metrics import table3
from cosim.scenario import load_scenario

base = load_scenario("paper_flow_control")
model = design_model(base)
rows = {}


def cfg_of(dec, struct, tol=1e-3):
    c = base.controller_config
    c = dataclasses.replace(
        c,
        cascade=dataclasses.replace(c.cascade, decoupler=dec),
        fusion=dataclasses.replace(c.fusion, structure=struct, overshoot_tolerance=tol),
    )
    return c


out = {}
only = sys.argv[1:]
for dec in ("static", "state_feedback"):
    sc = base.replace(controller_config=cfg_of(dec, "paper"))
    t = time.time()
    if not only or "cascade" in only:
        r = run_scenario(sc, ["cascade"], fmu=None)[0]
        tab = table3({"c": r.table}, metrics_spec(sc)).iloc[0]
        out[f"cascade|{dec}"] = {
            k: float(tab[k])
            for k in ("sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "sum_Lu", "IAE", "t_s_settled")
        }
        print(f"cascade|{dec}", out[f"cascade|{dec}"], f"{time.time() - t:.1f}s", flush=True)
    for struct in ("paper", "literal"):
        for rule in ("optimal", "closed_form", "paper_w", "tol0.01", "tol0.02"):
            if only and rule not in only and struct not in only:
                continue
            if rule.startswith("tol") and (struct != "paper" or dec != "static"):
                continue
            tol = float(rule[3:]) if rule.startswith("tol") else 1e-3
            cfg = cfg_of(dec, struct, tol)
            sc = base.replace(controller_config=cfg)
            t = time.time()
            if rule in ("optimal",) or rule.startswith("tol"):
                w = optimal_weights(model, controller_config(sc)).weights
            elif rule == "closed_form":
                w = closed_form_weights(model, controller_config(sc)).weights
            else:
                w = np.array(PAPER_WEIGHTS)
            tw = time.time() - t
            r = run_scenario(sc, ["fusion"], fmu=None, weights=list(map(float, w)))[0]
            tab = table3({"f": r.table}, metrics_spec(sc)).iloc[0]
            key = f"fusion|{dec}|{struct}|{rule}"
            out[key] = {
                "w": [round(float(x), 3) for x in w],
                **{
                    k: float(tab[k])
                    for k in ("sigma_p_q", "sigma_p_H", "sigma_d_q", "sigma_d_H", "t_s", "sum_Lu", "IAE", "t_s_settled")
                },
            }
            print(key, out[key], f"weights {tw:.1f}s run {time.time() - t - tw:.1f}s", flush=True)
