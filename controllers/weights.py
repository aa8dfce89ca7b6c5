"""Optimal fusion weights (paper Sec. 3.3, Eq. 34-39), computed numerically on the nominal linear model, for
the fusion structure the settings choose (``FusionSettings.structure``: "paper" or "blend").

The paper's criterion: per loop, the optimal weight puts the closed-loop set-point response at the critical
point where its *first peak just disappears* (Eq. 34: the first peak equals the steady-state value). The
overshoot-free weights form the set W* (Eq. 39, ``(0, w_sigma*] U [w_sigma-bar*, 1)``), and Eq. 38a-39 take

* its **largest** weight ``w_sigma*`` when the cascade alone (w = 1) overshoots - as much PID as the overshoot
  allows;
* the **lower end** ``w_sigma-bar*`` of its part that reaches w = 1 when the cascade does not overshoot.

Eq. 29-33 obtain the closed loop as an internal-model transfer matrix K(z) and Eq. 36-38 reduce its order
(Tustin, an order-r approximation, a closed-form condition). Here the same criterion is evaluated on the exact
closed loop instead: the fusion controller, its MPC in closed form (no active constraint, which holds for the
small steps of the analysis), runs against the nominal linear plant model, and the first-peak overshoot
``sigma(w)`` of loop i's response to a set-point step in loop i is located on a coarse grid and every boundary
of W* is refined by bisection to ``xtol``. For the paper structure every weight vector has its own MPC,
designed on the generalized system for those weights (:func:`controllers.structures.generalized_model`).

Two cases the paper's rule leaves open are resolved as follows and reported in :attr:`WeightAnalysis.rule`:
no weight overshoots -> the weight with the highest first peak (closest to the critical point);
every weight overshoots -> the weight with the smallest overshoot.

The loops interact, so loop i is analysed with the other loops at their current weights, starting from the
cascade (all 1) and sweeping the loops in turn until no weight moves by more than 0.001 (Gauss-Seidel).
The configured weights are not used (only their structure), so the analysis works for any number of loops.

**Speed.** The paper structure's closed loop is linear, so the candidates of the coarse grid are simulated
together (one stacked closed loop, :meth:`_Responses.prefetch`). Every candidate needs its own MPC, designed on
its generalized system's step response (2,000 samples for the settling check). For a large model (a sparse
plant, e.g. 12 layers) the candidates of one loop, the other weights fixed, differ in one scalar feedback
around the same closed loop, so their step responses follow by superposition from one simulation of that loop
with an extra input (:func:`controllers.structures._weight_basis`) and one series inverse and two FFT
convolutions each (:func:`controllers.structures._steps_for_weights`), equal to the simulated ones to
rounding (1e-15 relative); the MPC is then designed from them as :meth:`PaperFusion.set_weights` designs it.
A candidate whose response does not pass the settling check, or a basis whose loop does not settle, is
designed the usual way. For a small model each design's outputs are computed alone, by blocks
(:func:`controllers.structures._step_outputs`), and the bisection simulates a midpoint together with both
midpoints that can follow it (the same points as one by one; three stacked closed loops cost about one there).
The closed loops carry only the prediction elements that can still reach a move (:func:`_needed_lengths`).
The designs of a run (:class:`PaperFusion` itself) are computed as before; the search's weights are those of
the one-design-per-simulation search (tests hold them to it).

**Cache.** :func:`optimal_weights` keeps its result per design model and settings: in memory for the process,
and on disk as one JSON file per result, under ``$WATERFLOOD_CACHE_DIR/weights`` (default: the user cache
folder, ``$XDG_CACHE_HOME/waterflood-cosim`` or ``~/.cache/waterflood-cosim``). The key is a SHA-256 hash of
the design model's coefficients (A, B, C, te, operating point, static gain), the controller settings, the
analysis settings (step, samples, tolerances, grid) and the software version. A file is written whole
(a temporary file renamed into place); one that cannot be read or does not hold a valid result is ignored
and recomputed; a folder that cannot be written only means no disk cache. The environment variable
``WATERFLOOD_WEIGHT_CACHE`` switches it: ``0`` (or ``off``, ``no``, ``false``) no cache at all, ``memory``
the in-memory one only; anything else (or unset) both. The closed-form weights
(:mod:`controllers.weights_closed_form`) and the design models of :func:`cosim.design.design_model`
(``design-<key>.json``) are cached in the same folder, through the same entry format and switch.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fmu_plant._version import __version__

from .exceptions import ControllerSettingsError
from .factory import ControllerConfig, build_controller
from .fusion import BlendFusion, PaperFusion
from .mpc import MPC
from .structures import (
    _SPARSE_FROM,
    _csr_product,
    _step_outputs_many,
    _steps_for_weights,
    _weight_basis,
    generalized_model,
)

_SETTLING = 2000  #: samples of the design's settling check (StructureModel.check_settling)


def _needed_lengths(Nm: int, P: int, n_steps: int) -> list[int]:
    """How many leading elements of the prediction (model horizon Nm) matter at each of ``n_steps`` samples.

    The shift of Eq. 19 moves every element one place forward per sample and a move reads the first P
    (Eq. 16b), so at sample k only the first ``min(Nm, P + n_steps - k)`` can still reach them: the rest is
    left out (the result is the same; the last element is repeated only while the prediction is whole)."""
    need = [0] * (n_steps + 1)
    need[n_steps] = min(Nm, P)
    for k in range(n_steps - 1, -1, -1):
        need[k] = min(Nm, need[k + 1] + 1)
    return need


def _grows(a: np.ndarray) -> bool:
    """The settling test of :meth:`StructureModel.check_settling` on responses along the last axis (a test
    holds the two equal): the largest change per sample of the last quarter above that of the quarter before
    (plus 1e-12 of the largest value). Only the last half is differenced."""
    K = a.shape[-1]
    q = max(K // 4, 1)
    d = np.diff(a[..., -(2 * q + 1) :], axis=-1) if K > 1 else np.zeros((*a.shape[:-1], 0))
    np.abs(d, out=d)  # in place: no second temporary of the half response
    early = float(d[..., -2 * q : -q].max(initial=0.0))
    late = float(d[..., -q:].max(initial=0.0))
    scale = max(float(a.max(initial=-np.inf)), -float(a.min(initial=np.inf)))
    return late > early + 1e-12 * max(scale, 1e-300)


__all__ = [
    "CACHE_DIR_ENV",
    "CACHE_ENV",
    "RULE_ALWAYS",
    "RULE_LARGEST",
    "RULE_NEVER",
    "RULE_SMALLEST",
    "WeightAnalysis",
    "cache_dir",
    "clear_weight_cache",
    "first_peak_overshoot",
    "fusion_step_response",
    "optimal_weights",
    "overshoot_curve",
    "tolerance_curve",
    "weight_ladder",
]

RULE_LARGEST = "cascade overshoots: largest overshoot-free weight"
RULE_SMALLEST = "cascade does not overshoot: smallest overshoot-free weight"
RULE_NEVER = "no weight overshoots: weight with the highest first peak"
RULE_ALWAYS = "every weight overshoots: weight with the smallest overshoot"


def first_peak_overshoot(z: np.ndarray) -> float:
    """First-peak overshoot of a normalised step response ``z`` (0 before, 1 at the set-point).

    The first local maximum after the response has passed half-way is the first peak; its overshoot is
    ``z_peak - 1`` (negative: the first peak stays below the set-point). A response without a peak (monotone)
    gives ``max(z) - 1``.

    Parameters
    ----------
    z : ndarray
        The normalised step response.
    """
    z = np.asarray(z, dtype=float)
    above = np.nonzero(z >= 0.5)[0]
    if above.size == 0:
        return float(z.max() - 1.0)
    k0 = int(above[0])
    seg = z[k0:]
    for k in range(1, seg.size - 1):
        if seg[k] >= seg[k - 1] and seg[k] > seg[k + 1]:
            return float(seg[k] - 1.0)
    return float(seg.max() - 1.0)


def _analysis_config(config: ControllerConfig | None, n: int) -> ControllerConfig:
    """The settings with the MPC in closed form and neutral weights of the right length (the configured ones
    are replaced at every evaluation)."""
    cfg = config or ControllerConfig()
    return dataclasses.replace(
        cfg,
        mpc=dataclasses.replace(cfg.mpc, solver="closed-form"),
        fusion=dataclasses.replace(cfg.fusion, weights=(1.0,) * n),
    )


class _Responses:
    """Set-point step responses of one fusion controller on the nominal linear plant, for many weights."""

    def __init__(self, model: Any, config: ControllerConfig | None, step: float, n_steps: int) -> None:
        if not (step > 0 and isinstance(n_steps, int | np.integer) and n_steps >= 10):
            raise ControllerSettingsError(
                f"step responses need step > 0 m^3/h and n_steps >= 10, got step={step!r}, n_steps={n_steps!r}"
            )
        self.model, self.step, self.n_steps = model, float(step), int(n_steps)
        self.n = model.n_layers
        cfg = _analysis_config(config, self.n)
        self.structure = cfg.fusion.structure
        # the fast linear loop of the paper structure has the static decoupler's law; the literal structure and
        # a state-feedback decoupler run the controller itself (as the blend does)
        self._linear = self.structure == "paper" and cfg.cascade.decoupler != "state_feedback"
        ctrl = build_controller("fusion", model, cfg)
        if not isinstance(ctrl, PaperFusion | BlendFusion):
            raise ControllerSettingsError(f"the fusion kind must build a fusion controller, got {type(ctrl).__name__}")
        self.ctrl = ctrl
        A, B, C = (np.asarray(M, dtype=float) for M in (model.A, model.B, model.C))
        if A.shape[0] >= 120:
            import scipy.sparse as sp  # only for large models (start-up imports stay light)

            self._A = sp.csr_matrix(A)
            self._A_mul = _csr_product(self._A)  # the same product without the operator's dispatch
            self._B_mul = _csr_product(sp.csr_matrix(B))  # sparse too: the plant model feeds each state from one input
        else:
            self._A = A
            self._A_mul = A.__matmul__
            self._B_mul = B.__matmul__
        self._B, self._C = B, C
        self._memo: dict[tuple, np.ndarray] = {}
        self._bases: dict[tuple, Any] = {}  # (loop, the other weights) -> the superposition basis, or None
        if self._linear:
            pA, pB, pC, pD = (np.asarray(M, dtype=float) for M in self.ctrl.pid.state_matrices())
            n = self.n
            self._pid = (pA, pB[:, :n], pB[:, n:], pC, pD[:, :n], pD[:, n:])
            dec = self.ctrl.decoupler
            self._Dd = np.eye(n) if dec is None else np.asarray(dec.D, dtype=float)

    def response(self, loop: int, weights: Any) -> np.ndarray:
        """Layer flows (m^3/h) from the sample of a set-point step of ``step`` in ``loop`` on, shape (n_steps+1, N)."""
        if isinstance(loop, bool) or not isinstance(loop, int | np.integer) or not 0 <= loop < self.n:
            raise ControllerSettingsError(f"loop must be an integer in [0, {self.n - 1}], got {loop!r}")
        w = np.array(weights, dtype=float).reshape(-1)
        key = (int(loop), w.tobytes())
        y_all = self._memo.get(key)
        if y_all is None:
            if self._linear and self._superposed(int(loop), w, build=False):
                mpc, wv = self._designs(int(loop), [w])[0]
                y_all = self._simulate_paper(int(loop), mpc, wv)
            else:
                self.ctrl.set_weights(w)
                y_all = self._simulate(int(loop))
            self._memo[key] = y_all
        return y_all.copy()

    def prefetch(self, loop: int, candidates: list[np.ndarray]) -> None:
        """Simulate, all at once, the responses of ``loop`` for the weight vectors not simulated yet (paper
        structure: one stacked linear closed loop; blend: one after the other)."""
        todo, seen = [], set()
        for w in candidates:
            w = np.array(w, dtype=float).reshape(-1)
            key = (int(loop), w.tobytes())
            if key not in self._memo and key not in seen:
                seen.add(key)
                todo.append(w)
        if not todo:
            return
        if not self._linear or len(todo) == 1:
            for w in todo:
                self.response(loop, w)
            return
        for w, y in zip(todo, self._simulate_paper_many(int(loop), todo), strict=True):
            self._memo[(int(loop), w.tobytes())] = y

    def known(self, loop: int, weights: Any) -> bool:
        """Whether the response of ``loop`` for ``weights`` is simulated already."""
        return (int(loop), np.array(weights, dtype=float).reshape(-1).tobytes()) in self._memo

    @property
    def speculates(self) -> bool:
        """Whether the bisection should simulate a midpoint together with both possible next ones: for a small
        model of the paper structure, where three stacked closed loops cost about one (the overhead of the
        per-sample calls dominates; for a large one the products do, and the designs cost more than a step)."""
        return self._linear and self._B.shape[0] < _SPARSE_FROM

    def sigma(self, loop: int, weights: Any) -> float:
        y = self.response(loop, weights)
        return first_peak_overshoot((y[:, loop] - y[0, loop]) / self.step)

    def _simulate(self, loop: int) -> np.ndarray:
        return self._simulate_paper(loop) if self._linear else self._simulate_controller(loop)

    def _paper_fusion(self) -> PaperFusion:
        """The controller of the paper structure (its linear closed loop is simulated directly)."""
        if not isinstance(self.ctrl, PaperFusion):
            raise ControllerSettingsError(
                f"the paper structure's closed loop needs a PaperFusion, got {type(self.ctrl).__name__}"
            )
        return self.ctrl

    def _superposed(self, loop: int, w: np.ndarray, build: bool = True) -> bool:
        """Whether the designs for weights like ``w`` come from :meth:`_designs` (the paper structure's
        "closed-loop" form, an MPC that needs at most the 2,000 samples the settling check simulates anyway):
        for a small model always, for a large one (sparse plant) from one superposition basis of the loop
        (:func:`controllers.structures._weight_basis`, any w[loop], the others as in ``w``). ``build``: make
        the basis if there is none yet (worth it for several weights of the loop; a single one is simulated)."""
        ctrl = self._paper_fusion()
        if ctrl._model_form() != "closed-loop" or (ctrl.mpc_settings.model_horizon or _SETTLING) > _SETTLING:
            return False
        if self._B.shape[0] < _SPARSE_FROM:
            return True  # small: every design's outputs alone (_step_outputs), no basis
        if not build and self._basis_key(loop, w) not in self._bases:
            return False
        return self._basis(loop, w) is not None

    @staticmethod
    def _basis_key(loop: int, w: np.ndarray) -> tuple:
        others = np.array(w, dtype=float)
        others[loop] = np.nan
        return (loop, others.tobytes())

    def _basis(self, loop: int, w: np.ndarray):
        """The superposition basis of ``loop`` with the other weights of ``w`` (built on first use, with
        w[loop] of that first use as the base); None if the base loop's responses grow (then every design is
        simulated)."""
        key = self._basis_key(loop, w)
        if key not in self._bases:
            ctrl = self._paper_fusion()
            base = generalized_model(ctrl.model, ctrl.pid, ctrl.decoupler, w, ctrl.settings.setpoint_map, "closed-loop")
            basis = _weight_basis(base._parts, loop, _SETTLING)
            ok = all(np.all(np.isfinite(b)) and not _grows(b) for b in basis)
            self._bases[key] = (basis, float(base.weights[loop])) if ok else None
        return self._bases[key]

    def _designs(self, loop: int, candidates: list[np.ndarray]) -> list[tuple[MPC, np.ndarray]]:
        """The MPC of each weight vector and its checked weights, designed as :meth:`PaperFusion.set_weights`
        does (the generalized system, the settling check, the MPC on its step response), the step responses
        from the loop's superposition basis (large models; a candidate whose other weights differ from the
        first's is designed the usual way) or by output-only blocks (small ones), to rounding the simulated
        ones. A candidate whose response does not pass is designed the usual way (which raises what it
        raises)."""
        ctrl = self._paper_fusion()
        models = [
            generalized_model(ctrl.model, ctrl.pid, ctrl.decoupler, w, ctrl.settings.setpoint_map, "closed-loop")
            for w in candidates
        ]
        steps: list[np.ndarray | None]
        if self._B.shape[0] < _SPARSE_FROM:  # small: the closed loop's outputs by blocks, one design at a time
            steps = list(_step_outputs_many([m._parts.closed(m.weights) for m in models], _SETTLING))
        else:
            key = self._basis_key(loop, np.array(candidates[0], dtype=float))
            basis, w0 = self._basis(loop, np.array(candidates[0], dtype=float))
            same = [self._basis_key(loop, m.weights) == key for m in models]  # the basis is for these others
            d = np.array([float(m.weights[loop]) - w0 for m, ok in zip(models, same, strict=True) if ok])
            fast = iter(_steps_for_weights(basis, d)) if d.size else iter(())
            steps = [next(fast) if ok else None for ok in same]
        out = []
        for m, a in zip(models, steps, strict=True):
            try:
                if a is None:
                    raise ControllerSettingsError("not from this basis")
                if _grows(a):  # StructureModel.check_settling's test, on the last half only: the usual design
                    raise ControllerSettingsError("grows")  # decides (and raises what it raises)
                # MPC.from_linear_model(m, settings) without the copy of the step response (the MPC raises on a
                # response that is not finite, which check_settling lets pass)
                s = ctrl.mpc_settings
                out.append((MPC(a[:, :, : s.model_horizon or _SETTLING], m.te, s), m.weights))
            except ControllerSettingsError:
                ctrl.set_weights(m.weights)
                out.append((ctrl.mpc, ctrl.w.copy()))
        return out

    def _simulate_paper(self, loop: int, mpc: MPC | None = None, w: np.ndarray | None = None) -> np.ndarray:
        """The paper fusion's linear closed loop (Eq. 18-19, 22, 27b with feedback; the closed loop of Eq. 29-32),
        sample by sample in deviations from the operating point, from the designed MPC's closed-form move, the
        PID's state space, the decoupler and the plant model: the same law as :meth:`PaperFusion.step` without
        its (here inactive) limits and bookkeeping, several times faster (tests compare the two). ``mpc`` and
        ``w``: a design of :meth:`_designs` (default: the controller's own)."""
        ctrl, n = self._paper_fusion(), self.n
        if mpc is None or w is None:
            mpc, w = ctrl.mpc, ctrl.w
        P, Nm, h = mpc.P, mpc.Nm, mpc.h
        a3 = np.ascontiguousarray(mpc.a.transpose(0, 2, 1))  # Eq. 19's a_N, (output, sample, input)
        need = _needed_lengths(Nm, P, self.n_steps)
        Ap, Bpr, Bpy, Cp, Dpr, Dpy = self._pid
        S, Dd = ctrl.S, self._Dd
        A_mul, B, B_mul, C = self._A_mul, self._B, self._B_mul, self._C
        dr = np.zeros(n)
        dr[loop] = self.step
        pred = np.zeros((n, Nm))  # prediction of the flow deviations
        u_m = np.zeros(n)
        s = np.zeros(Ap.shape[0])
        x = np.zeros(B.shape[0])
        dy = np.zeros(n)
        out = np.empty((self.n_steps + 1, n))
        out[0] = 0.0
        for k in range(self.n_steps):
            L, Lf = need[k], need[k + 1]
            e = dy - pred[:, 0]  # Eq. 18
            cor = pred[:, :L] + h[:, None] * e[:, None]
            cor[:, 0] = pred[:, 0] + e
            # Eq. 19's shift (the last element repeated while the prediction is whole)
            free = np.concatenate([cor[:, 1:], cor[:, -1:]], axis=1) if Lf == L else cor[:, 1:]
            du = mpc.closed_form_move(free[:, :P].reshape(-1), dr)  # Eq. 16b
            u_m = u_m + du
            pred = free + np.matmul(a3[:, :Lf, :], du)
            r_c = S @ u_m
            v = Cp @ s + Dpr @ r_c + Dpy @ dy
            s = Ap @ s + Bpr @ r_c + Bpy @ dy
            u = (1.0 - w) * u_m + w * (Dd @ v)  # Eq. 22
            x = A_mul(x) + B_mul(u)
            dy = C @ x
            out[k + 1] = dy
        return out + np.asarray(self.model.q_bar, dtype=float)

    def _simulate_paper_many(self, loop: int, candidates: list[np.ndarray]) -> list[np.ndarray]:
        """:meth:`_simulate_paper` for many weight vectors at once: each candidate's MPC is designed (its own
        generalized system), then all closed loops are stepped together, candidates along the first axis.

        The candidates' model horizons differ; the shorter step responses are padded with their final value,
        which leaves Eq. 19 unchanged (the shift repeats the last element, so every padded element of the
        prediction stays equal to the last real one)."""
        ctrl, n = self._paper_fusion(), self.n
        K1s, a_all, Nms, ws = [], [], [], []
        if self._superposed(loop, np.array(candidates[0], dtype=float)):
            designs = self._designs(loop, candidates)
        else:
            designs = []
            for w in candidates:
                ctrl.set_weights(w)
                designs.append((ctrl.mpc, ctrl.w.copy()))
        for mpc, wv in designs:
            K1s.append(mpc._K[:: mpc.M])  # Eq. 16b's first move of every input
            a_all.append(mpc.a)
            Nms.append(mpc.Nm)
            ws.append(wv)
        P, h = mpc.P, mpc.h
        c, Nmax = len(candidates), max(Nms)
        # Eq. 19's a_N per candidate, a4[c, i, t, j]: output i, t + 1 samples after a step of input j (written in
        # this layout directly: one copy of each response instead of a padded stack and its transposed copy)
        a4 = np.empty((c, n, Nmax, n))
        for k, a in enumerate(a_all):
            a4[k, :, : a.shape[2], :] = a.transpose(0, 2, 1)
            a4[k, :, a.shape[2] :, :] = a[:, None, :, -1]
        K1 = np.array(K1s)  # (c, n, n P)
        need = _needed_lengths(Nmax, P, self.n_steps)
        w = np.array(ws)  # (c, n)
        Ap, Bpr, Bpy, Cp, Dpr, Dpy = self._pid
        S, Dd = ctrl.S, self._Dd
        A_mul, B, B_mul, C = self._A_mul, self._B, self._B_mul, self._C
        # the PID's law on the rows [s, u_M, y] at once (r_c = S u_M folded in), transposed for row vectors
        pid = np.block([[Cp.T, Ap.T], [S.T @ Dpr.T, S.T @ Bpr.T], [Dpy.T, Bpy.T]])
        one_minus_w, DdT = 1.0 - w, np.ascontiguousarray(Dd.T)
        AB = None if self._B.shape[0] >= _SPARSE_FROM else np.hstack([np.asarray(self._A), B])  # small: one product
        Rw = np.zeros(n * P)
        Rw[loop * P : (loop + 1) * P] = self.step
        pred = np.zeros((c, n, Nmax))
        u_m = np.zeros((c, n))
        st = np.zeros((c, Ap.shape[0]))
        x = np.zeros((B.shape[0], c))  # the plants' states, one column per candidate
        dy = np.zeros((c, n))
        out = np.empty((self.n_steps + 1, c, n))
        out[0] = 0.0
        hc = h[None, :, None]
        for k in range(self.n_steps):
            L, Lf = need[k], need[k + 1]
            e = dy - pred[:, :, 0]  # Eq. 18
            cor = pred[:, :, :L] + hc * e[:, :, None]
            if L == 1:  # the corrected first element (h_t = 1) is dropped by the shift unless it is the only one
                cor[:, :, 0] = pred[:, :, 0] + e
            # Eq. 19's shift (the last element repeated while the prediction is whole)
            free = np.concatenate([cor[:, :, 1:], cor[:, :, -1:]], axis=2) if Lf == L else cor[:, :, 1:]
            dev = Rw - free[:, :, :P].reshape(c, n * P)
            du = np.matmul(K1, dev[:, :, None])[:, :, 0]  # Eq. 16b
            u_m = u_m + du
            pred = free + np.matmul(a4[:, :, :Lf, :], du[:, None, :, None])[..., 0]
            vs = np.concatenate([st, u_m, dy], axis=1) @ pid  # the PID (r_c = S u_m): [v, next state]
            v, st = vs[:, :n], vs[:, n:]
            u = one_minus_w * u_m + w * (v @ DdT)  # Eq. 22
            x = A_mul(x) + B_mul(u.T) if AB is None else AB @ np.concatenate([x, u.T])
            dy = (C @ x).T
            out[k + 1] = dy
        q_bar = np.asarray(self.model.q_bar, dtype=float)
        return [out[:, k, :] + q_bar for k in range(c)]

    def _simulate_controller(self, loop: int) -> np.ndarray:
        m, ctrl = self.model, self.ctrl
        x = np.zeros(self._B.shape[0])
        u_bar, y_bar = np.asarray(m.beta_bar, dtype=float), np.asarray(m.q_bar, dtype=float)
        r = y_bar.copy()
        r[loop] += self.step
        y = y_bar.copy()
        ctrl.reset(u_bar, y)
        out = np.empty((self.n_steps + 1, self.n))
        out[0] = y
        for k in range(self.n_steps):
            u = ctrl.step(k * m.te, y, r)
            x = self._A @ x + self._B @ (u - u_bar)
            y = y_bar + self._C @ x
            out[k + 1] = y
        return out


def fusion_step_response(
    model: Any, config: ControllerConfig | None, loop: int, weights, step: float = 0.1, n_steps: int = 300
) -> np.ndarray:
    """Closed-loop response of the fusion controller on the linear model to a set-point step in ``loop``.

    Parameters
    ----------
    model : fmu_plant.linear.LinearModel
        Nominal plant (the design model).
    config : ControllerConfig
        Controller settings (the fusion's structure is used, the MPC in closed form, the weights replaced).
    loop : int
        0-based loop index of the set-point step.
    weights : array_like
        Fusion weights of every loop.
    step : float
        Set-point step, m^3/h (small: the analysis is linear).
    n_steps : int
        Samples to simulate.

    Returns
    -------
    ndarray, shape (n_steps + 1, N)
        Layer flows from the sample of the step on, m^3/h.
    """
    return _Responses(model, config, step, n_steps).response(loop, weights)


def overshoot_curve(
    model: Any, config: ControllerConfig | None, loop: int, grid, weights, step: float = 0.1, n_steps: int = 300
) -> np.ndarray:
    """``sigma(w)`` of ``loop`` for each w in ``grid`` (the other loops at ``weights``), fraction of the step.

    Parameters
    ----------
    model : DesignModel
        The nominal plant.
    config : ControllerConfig or None
        The settings (None: the defaults).
    loop : int
        The loop whose weight varies, 0-based.
    grid : array_like
        Its weights, each in [0, 1].
    weights : array_like
        The other loops' weights.
    step : float
        Set-point step, m^3/h.
    n_steps : int
        Samples per response.
    """
    ev = _Responses(model, config, step, n_steps)
    return _curve(ev, loop, np.asarray(grid, dtype=float), weights)


def _curve(ev: _Responses, loop: int, grid: np.ndarray, weights) -> np.ndarray:
    w = np.array(weights, dtype=float)
    cands = []
    for g in grid:
        w[loop] = g
        cands.append(w.copy())
    ev.prefetch(loop, cands)
    out = []
    for g in grid:
        w[loop] = g
        out.append(ev.sigma(loop, w))
    return np.array(out)


@dataclass(frozen=True)
class WeightAnalysis:
    """Result of :func:`optimal_weights`."""

    weights: np.ndarray
    """Optimal cascade weight w* of each loop."""
    rule: tuple[str, ...]
    """Which case of Eq. 39 decided each loop's weight."""
    free_sets: tuple[tuple[tuple[float, float], ...], ...]
    """W* of each loop (Eq. 39): the overshoot-free weights as closed intervals ``(lo, hi)``, boundaries refined
    to ``xtol`` (on the overshoot-free side), the other loops at their w*; empty if every weight overshoots."""
    cascade_overshoot: np.ndarray
    """First-peak overshoot of each loop with w = 1 (the cascade), fraction of the step."""
    grid: np.ndarray
    """The coarse weight grid."""
    sigma: np.ndarray
    """First-peak overshoot on the grid, shape (N, len(grid)), from the last sweep, fraction of the step."""
    sweeps: int
    """Gauss-Seidel sweeps done."""
    structure: str
    """Fusion structure analysed ("paper" or "blend")."""
    step: float
    """Set-point step of the analysis, m^3/h."""
    tol: float
    """Overshoot counted as none, fraction of the step."""
    responses: int = 0
    """Distinct closed-loop responses simulated (the analysis' cost)."""


def _with(w: np.ndarray, loop: int, x: float) -> np.ndarray:
    """``w`` with ``w[loop] = x`` (a copy)."""
    v = w.copy()
    v[loop] = x
    return v


def _one_loop(ev: _Responses, loop: int, weights, grid: np.ndarray, tol: float, xtol: float):
    """(w*, rule, sigma on the grid, W* intervals) of one loop, the others at ``weights``."""
    sig = _curve(ev, loop, grid, weights)
    free = sig <= tol
    w = np.array(weights, dtype=float)

    def is_free(x: float) -> bool:
        w[loop] = x
        return ev.sigma(loop, w) <= tol

    def boundary(a: float, b: float) -> float:
        """The overshoot-free end (within xtol) of the boundary between a (free) and b (overshooting)."""
        while abs(b - a) > xtol:
            m = 0.5 * (a + b)
            if ev.speculates and abs(b - a) * 0.5 > xtol and not ev.known(loop, _with(w, loop, m)):
                # the next midpoint is one of two: simulate the three together (the same points as one by one)
                ev.prefetch(loop, [_with(w, loop, x) for x in (m, 0.5 * (m + b), 0.5 * (a + m))])
            if is_free(m):
                a = m
            else:
                b = m
        return a

    intervals = []
    j = 0
    while j < grid.size:
        if not free[j]:
            j += 1
            continue
        k = j
        while k + 1 < grid.size and free[k + 1]:
            k += 1
        lo = float(grid[j]) if j == 0 else boundary(float(grid[j]), float(grid[j - 1]))
        hi = float(grid[k]) if k == grid.size - 1 else boundary(float(grid[k]), float(grid[k + 1]))
        intervals.append((lo, hi))
        j = k + 1
    if free.all():
        return float(grid[int(np.argmax(sig))]), RULE_NEVER, sig, tuple(intervals)
    if not free.any():
        return float(grid[int(np.argmin(sig))]), RULE_ALWAYS, sig, ()
    if not free[-1]:  # the cascade overshoots: the largest overshoot-free weight (Eq. 39, w_sigma*)
        return intervals[-1][1], RULE_LARGEST, sig, tuple(intervals)
    # the cascade does not overshoot: the lower end of the part of W* that reaches w = 1 (w_sigma-bar*)
    return intervals[-1][0], RULE_SMALLEST, sig, tuple(intervals)


# ---------------------------------------------------------------------------------------------------
# the cache of optimal_weights
# ---------------------------------------------------------------------------------------------------
CACHE_ENV = "WATERFLOOD_WEIGHT_CACHE"
"""Environment variable switching the cache: ``0``/``off``/``no``/``false`` none, ``memory`` in memory only."""
CACHE_DIR_ENV = "WATERFLOOD_CACHE_DIR"
"""Environment variable naming the cache folder (the weights go into its ``weights`` subfolder)."""
_CACHE_FORMAT = "waterflood-cosim optimal weights 2"  # 2: the key and a checksum in every file
_MEMO: dict[str, WeightAnalysis] = {}


def _cache_mode() -> str:
    """ "off", "memory" or "disk" (from :data:`CACHE_ENV`)."""
    v = os.environ.get(CACHE_ENV, "").strip().lower()
    if v in ("0", "off", "no", "false"):
        return "off"
    return "memory" if v == "memory" else "disk"


def cache_dir() -> Path:
    """The folder of the on-disk weight cache."""
    root = os.environ.get(CACHE_DIR_ENV)
    if not root:
        root = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache"), "waterflood-cosim")
    return Path(root) / "weights"


def _cache_key(model: Any, config: ControllerConfig | None, settings: dict[str, Any]) -> str:
    """SHA-256 of the design model's coefficients, the controller and analysis settings and the version."""
    h = hashlib.sha256()
    h.update(f"{_CACHE_FORMAT}\n{__version__}\n{settings!r}\n{config or ControllerConfig()!r}\n".encode())
    h.update(f"te={float(model.te)!r}\n".encode())
    for name in ("A", "B", "C", "beta_bar", "q_bar", "gain"):
        a = np.ascontiguousarray(np.asarray(getattr(model, name), dtype=float))
        h.update(f"{name}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _to_json(wa: WeightAnalysis) -> dict[str, Any]:
    return {
        "format": _CACHE_FORMAT,
        "weights": wa.weights.tolist(),
        "rule": list(wa.rule),
        "free_sets": [[list(iv) for iv in sets] for sets in wa.free_sets],
        "cascade_overshoot": wa.cascade_overshoot.tolist(),
        "grid": wa.grid.tolist(),
        "sigma": wa.sigma.tolist(),
        "sweeps": wa.sweeps,
        "structure": wa.structure,
        "step": wa.step,
        "tol": wa.tol,
        "responses": wa.responses,
    }


def _from_json(d: Any, n: int) -> WeightAnalysis | None:
    """The analysis of a cache file, or None if it is not a valid one for n loops."""
    try:
        if d["format"] != _CACHE_FORMAT:
            return None
        wa = WeightAnalysis(
            weights=np.array(d["weights"], dtype=float),
            rule=tuple(str(r) for r in d["rule"]),
            free_sets=tuple(tuple((float(lo), float(hi)) for lo, hi in sets) for sets in d["free_sets"]),
            cascade_overshoot=np.array(d["cascade_overshoot"], dtype=float),
            grid=np.array(d["grid"], dtype=float),
            sigma=np.array(d["sigma"], dtype=float),
            sweeps=int(d["sweeps"]),
            structure=str(d["structure"]),
            step=float(d["step"]),
            tol=float(d["tol"]),
            responses=int(d["responses"]),
        )
    except (KeyError, TypeError, ValueError, IndexError):
        return None
    shapes_ok = (
        wa.weights.shape == (n,)
        and len(wa.rule) == n
        and len(wa.free_sets) == n
        and wa.cascade_overshoot.shape == (n,)
        and wa.sigma.shape == (n, wa.grid.size)
    )
    finite = all(np.all(np.isfinite(a)) for a in (wa.weights, wa.grid, wa.sigma))
    in_range = bool(np.all((wa.weights >= 0.0) & (wa.weights <= 1.0)))
    return wa if shapes_ok and finite and in_range else None


def _copy(wa: WeightAnalysis) -> WeightAnalysis:
    """A copy whose arrays the caller may change without changing the cached result."""
    return dataclasses.replace(
        wa,
        weights=wa.weights.copy(),
        cascade_overshoot=wa.cascade_overshoot.copy(),
        grid=wa.grid.copy(),
        sigma=wa.sigma.copy(),
    )


def _checksum(key: str, content: dict[str, Any]) -> str:
    """SHA-256 of the cache key and the entry's content (canonical JSON, without the checksum itself)."""
    body = json.dumps({k: v for k, v in content.items() if k != "checksum"}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(f"{key}\n{body}".encode()).hexdigest()


def read_cache_entry(path: Path) -> dict[str, Any] | None:
    """The content of the cache entry ``path`` (named by its key), or None: unreadable, another key (a file
    renamed or copied), or a content that does not match its checksum (a hand-edited file is never taken as a
    result); such an entry is recomputed and rewritten. The caller checks the format and the values."""
    try:
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
    except (OSError, ValueError, UnicodeDecodeError):
        return None  # unreadable or corrupt: recomputed (and rewritten)
    if not isinstance(d, dict) or d.get("key") != path.stem or d.get("checksum") != _checksum(path.stem, d):
        return None
    return d


def write_cache_entry(path: Path, content: dict[str, Any]) -> None:
    """Write the cache entry whole or not at all (a temporary file in the same folder, renamed into place), with
    its key (the file's name) and the checksum of key and content; a folder that cannot be written only means
    no disk cache."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=path.parent)
        try:
            entry = {**content, "key": path.stem}
            entry["checksum"] = _checksum(path.stem, entry)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(entry, f)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        pass  # a folder that cannot be written: no disk cache


def _read_cached(path: Path, n: int) -> WeightAnalysis | None:
    """The cached analysis of the entry ``path``, or None (:func:`read_cache_entry`, then the values)."""
    d = read_cache_entry(path)
    return None if d is None else _from_json(d, n)


def _write_cached(path: Path, wa: WeightAnalysis) -> None:
    write_cache_entry(path, _to_json(wa))


def clear_weight_cache(disk: bool = False) -> None:
    """Forget the in-memory results (and, with ``disk``, delete the cache files of :func:`cache_dir`).

    Parameters
    ----------
    disk : bool
        Delete the cache files too.
    """
    _MEMO.clear()
    if disk:
        for f in cache_dir().glob("*.json"):
            f.unlink(missing_ok=True)


def optimal_weights(
    model: Any,
    config: ControllerConfig | None = None,
    step: float = 0.1,
    n_steps: int = 150,
    tol: float | None = None,
    coarse: int = 21,
    xtol: float = 1e-4,
    max_sweeps: int = 4,
) -> WeightAnalysis:
    """Optimal fusion weights of every loop (Eq. 34-39), numerically on the nominal linear model.

    Parameters
    ----------
    model : fmu_plant.linear.LinearModel
        Nominal plant (design model), N layers.
    config : ControllerConfig
        Controller settings (MPC, PID, cascade, and the fusion's structure; its weights are not used).
    step : float
        Set-point step of the analysis, m^3/h.
    n_steps : int
        Samples per response (long enough to settle).
    tol : float, optional
        Overshoot up to ``tol`` (fraction of the step; ``sigma <= tol``) counts as none. None (default): the
        settings' ``fusion.overshoot_tolerance`` (1e-3 unless configured).
    coarse : int
        Points of the coarse grid on [0, 1].
    xtol : float
        Bisection tolerance on w.
    max_sweeps : int
        Gauss-Seidel sweeps over the loops at most.

    Notes
    -----
    The result is cached (module docstring): a second call with the same model and settings returns a copy of
    the first result, from memory or from the on-disk cache.
    """
    if tol is None:
        tol = (config or ControllerConfig()).fusion.overshoot_tolerance
    if not (
        isinstance(tol, int | float)
        and step > 0
        and isinstance(n_steps, int | np.integer)
        and n_steps >= 10
        and isinstance(coarse, int | np.integer)
        and coarse >= 3
        and 0 < xtol < 0.01
        and tol >= 0
        and isinstance(max_sweeps, int | np.integer)
        and max_sweeps >= 1
    ):
        raise ControllerSettingsError(
            f"weight analysis needs step > 0, n_steps >= 10, coarse >= 3, 0 < xtol < 0.01, tol >= 0, "
            f"max_sweeps >= 1; got step={step!r}, n_steps={n_steps!r}, coarse={coarse!r}, xtol={xtol!r}, "
            f"tol={tol!r}, max_sweeps={max_sweeps!r}"
        )
    mode = _cache_mode()
    if mode == "off":
        return _optimal_weights(model, config, step, int(n_steps), tol, int(coarse), xtol, int(max_sweeps))
    settings = {
        "step": float(step),
        "n_steps": int(n_steps),
        "tol": float(tol),
        "coarse": int(coarse),
        "xtol": float(xtol),
        "max_sweeps": int(max_sweeps),
    }
    key = _cache_key(model, config, settings)
    wa = _MEMO.get(key)
    path = cache_dir() / f"{key}.json"
    if wa is None and mode == "disk":
        wa = _read_cached(path, model.n_layers)
    if wa is None:
        wa = _optimal_weights(model, config, step, int(n_steps), tol, int(coarse), xtol, int(max_sweeps))
        if mode == "disk":
            _write_cached(path, wa)
    _MEMO[key] = wa
    return _copy(wa)


def _optimal_weights(
    model: Any,
    config: ControllerConfig | None,
    step: float,
    n_steps: int,
    tol: float,
    coarse: int,
    xtol: float,
    max_sweeps: int,
) -> WeightAnalysis:
    """The analysis of :func:`optimal_weights` (settings checked), without the cache."""
    n = model.n_layers
    ev = _Responses(model, config, step, int(n_steps))
    grid = np.linspace(0.0, 1.0, int(coarse))
    w = np.ones(n)
    rules = [""] * n
    sets: list[tuple] = [()] * n
    sigmas = np.zeros((n, grid.size))
    sweeps = 0
    for sweeps in range(1, max_sweeps + 1):  # noqa: B007 - reported
        old = w.copy()
        for i in range(n):
            w[i], rules[i], sigmas[i], sets[i] = _one_loop(ev, i, w, grid, tol, xtol)
        if np.max(np.abs(w - old)) <= 1e-3:
            break
    casc = np.array([ev.sigma(i, np.where(np.arange(n) == i, 1.0, w)) for i in range(n)])
    return WeightAnalysis(
        weights=w,
        rule=tuple(rules),
        free_sets=tuple(sets),
        cascade_overshoot=casc,
        grid=grid,
        sigma=sigmas,
        sweeps=sweeps,
        structure=ev.structure,
        step=float(step),
        tol=float(tol),
        responses=len(ev._memo),
    )


def weight_ladder(
    model: Any,
    config: ControllerConfig | None,
    weights,
    levels: int = 11,
    step: float = 0.1,
    n_steps: int = 200,
) -> dict[int, dict[float, tuple[np.ndarray, np.ndarray]]]:
    """Data of a Fig. 18 plot: each loop's normalised set-point response for weights in uniform steps.

    Parameters
    ----------
    model : fmu_plant.linear.LinearModel
    config : ControllerConfig
        As for :func:`optimal_weights` (its fusion structure is used).
    weights : array_like
        Weights of every loop (e.g. w*); loop i's ladder varies w_i with the others here, and includes w_i.
    levels : int
        Uniform weights ``0, 1/(levels-1), ..., 1`` per loop (>= 2).
    step : float
        Set-point step, m^3/h.
    n_steps : int
        Samples per response.

    Returns
    -------
    dict
        ``ladder[loop][w] = (t, z)``: time after the step (s) and loop ``loop``'s flow change divided by the
        step (1 = the set-point).
    """
    if isinstance(levels, bool) or not isinstance(levels, int | np.integer) or levels < 2:
        raise ControllerSettingsError(f"levels must be an integer >= 2, got {levels!r}")
    ev = _Responses(model, config, step, int(n_steps))
    base = np.array(weights, dtype=float).reshape(-1)
    if base.size != ev.n:
        raise ControllerSettingsError(f"weights must have {ev.n} values (one per loop), got {base.size}")
    t = np.arange(int(n_steps) + 1) * float(model.te)
    ladder: dict[int, dict[float, tuple[np.ndarray, np.ndarray]]] = {}
    for i in range(ev.n):
        ladder[i] = {}
        for g in sorted({*(k / (int(levels) - 1) for k in range(int(levels))), float(base[i])}):
            w = base.copy()
            w[i] = g
            y = ev.response(i, w)
            ladder[i][float(g)] = (t, (y[:, i] - y[0, i]) / float(step))
    return ladder


def tolerance_curve(
    model: Any, config: ControllerConfig | None, tolerances, step: float = 0.1, n_steps: int = 150, **kwargs: Any
) -> tuple[np.ndarray, np.ndarray]:
    """w*(tolerance): the optimal weights of :func:`optimal_weights` for each overshoot tolerance.

    Parameters
    ----------
    model : DesignModel
        The nominal plant.
    config : ControllerConfig or None
        The settings (None: the defaults).
    tolerances : array_like
        Overshoot tolerances, fractions of the step, each >= 0.
    step : float
        Set-point step of the analysis, m^3/h.
    n_steps : int
        Samples per response.
    kwargs
        Further arguments of :func:`optimal_weights` (``coarse``, ``xtol``, ``max_sweeps``).

    Returns
    -------
    (tolerances, weights)
        The tolerances as given (sorted ascending) and ``weights[k, i]``: w* of loop i at tolerance k.
    """
    tols = np.sort(np.asarray(tolerances, dtype=float).reshape(-1))
    if tols.size == 0 or not np.all(np.isfinite(tols)) or np.any(tols < 0):
        raise ControllerSettingsError(f"tolerances must be finite numbers >= 0, got {tols.tolist()}")
    rows = [optimal_weights(model, config, step, n_steps, float(t), **kwargs).weights for t in tols]
    return tols, np.array(rows)
