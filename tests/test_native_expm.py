"""The native plant's matrix exponential (Taylor polynomial with scaling and squaring, plant_core.c) against scipy.

The C functions are compiled into a small driver (it includes plant_core.c, so the static functions are
reachable): ``expm_aug`` for fractions of a micro-step and ``power`` (binary powers of the micro-step
transition, up to the longest step of 100,000 micro-steps). The matrices are the plant's own augmented actuator
blocks (Eq. 10 stem, Eq. 13 wave lag, input column) over the parameter ranges: light to heavy damping, critical
damping (a repeated eigenvalue), the stiff wave lag of the paper's well (h / tau_w = 10) and no lag at all.
Long powers are compared with scipy's micro-step transition raised to the power in extended precision: for
stiff, lightly damped random blocks at h = 1 s (|A h| ~ 2500) the two micro-step transitions differ by ~1e-9 and
there is no more accurate reference here to say which is right, so those are left out.
"""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from fmu_plant.native.build import source_dir
from fmu_plant.native.generate import generate
from fmu_plant.params import load_well

pytestmark = pytest.mark.slow

_DRIVER = r"""
#include "plant_core.c"
static void *a(void *env, size_t n, size_t s) { (void)env; return calloc(n, s); }
static void r(void *env, void *q) { (void)env; free(q); }
int main(void) {
    wf_plant *p = wf_new("fmi2", NULL, a, r, NULL);
    char kind[16];
    double A[12], t, out[12];
    long long m;
    while (scanf("%15s %lf %lld", kind, &t, &m) == 3) {
        for (int k = 0; k < 12; k++) if (scanf("%lf", &A[k]) != 1) return 2;
        if (kind[0] == 'e') {
            expm_aug(A, t, out);
        } else {
            memcpy(p->A[0], A, sizeof A);
            p->h = t;
            p->n_squares[0] = 0;
            if (!power(p, 0, (int64_t)m, out)) return 3;
        }
        for (int k = 0; k < 12; k++) printf("%.17g ", out[k]);
        printf("\n");
    }
    wf_free(p);
    return 0;
}
"""


def _block(m: float, mu: float, eps: float, tau_w: float) -> np.ndarray:
    """Rows 0..2 of the augmented 4 x 4 block, as plant_core.c builds it."""
    A = np.zeros((3, 4))
    A[0, 1] = 1.0
    A[1, 0], A[1, 1], A[1, 3] = -eps / m, -mu / m, eps / m
    if tau_w > 0:
        A[2, 0], A[2, 2] = 1.0 / tau_w, -1.0 / tau_w
    else:
        A[2, 2] = -1.0
    return A


def _full(A: np.ndarray) -> np.ndarray:
    return np.vstack([A, np.zeros((1, 4))])


@pytest.fixture(scope="module")
def driver(tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler")
    folder = tmp_path_factory.mktemp("expm")
    g = generate(load_well(), 0.1)
    (folder / "plant_model.h").write_text(g.model_h)
    (folder / "plant_model.c").write_text(g.model_c)
    shutil.copy(source_dir() / "plant_core.h", folder)
    shutil.copy(source_dir() / "plant_core.c", folder)
    (folder / "driver.c").write_text(_DRIVER)
    exe = folder / "driver"
    subprocess.run([cc, "-std=c99", "-O2", "-o", str(exe), "driver.c", "plant_model.c", "-lm"], cwd=folder, check=True)
    return exe


def _cases() -> list[tuple[str, float, int, np.ndarray]]:
    rng = random.Random(7)
    well = load_well()
    tau_w = well.unit_tube_length_m / well.wave_speed_m_s
    blocks = [
        _block(well.act_m_s2[0], well.act_mu_s[0], well.act_eps[0], tau_w),  # the paper's well
        _block(1.0, 2.0, 1.0, tau_w),  # critical damping: a repeated eigenvalue
        _block(1.0, 2.0, 1.0, 1.0),  # the stem pole meets the lag's
        _block(1e-4, 0.0, 1e-3, 0.0),  # undamped, no wave lag
        _block(1e4, 1e4, 1e3, 0.05),
    ]
    for _ in range(6):
        m = 10 ** rng.uniform(-4, 4)
        eps = 10 ** rng.uniform(-3, 3)
        zeta = 10 ** rng.uniform(-2, 1.7)
        blocks.append(_block(m, 2 * zeta * np.sqrt(m * eps), eps, 10 ** rng.uniform(-3, 0)))
    cases = []
    for k, A in enumerate(blocks):
        for t in (1e-6, 0.013, 0.0999, 0.1, 0.37, 1.0):
            cases.append(("expm", t, 0, A))
        for h, m in ((0.1, 1), (0.1, 10), (0.1, 37), (0.1, 1000), (0.1, 100_000), (0.001, 100_000)):
            cases.append(("power", h, m, A))
        if k == 0:  # the paper's well at the coarsest micro-step (random stiff blocks at h = 1 s: see below)
            cases.append(("power", 1.0, 100_000, A))
    return cases


def test_matrix_exponential_against_scipy(driver):
    cases = _cases()
    lines = "".join(f"{k} {t!r} {m} " + " ".join(repr(float(x)) for x in A.ravel()) + "\n" for k, t, m, A in cases)
    proc = subprocess.run([str(driver)], input=lines, capture_output=True, text=True, check=True)
    rows = proc.stdout.splitlines()
    assert len(rows) == len(cases)
    worst = 0.0
    for (kind, t, m, A), row in zip(cases, rows, strict=True):
        got = np.array([float(x) for x in row.split()]).reshape(3, 4)
        if kind == "expm":
            ref = scipy.linalg.expm(_full(A) * t)[:3]
        else:  # scipy's micro-step transition raised to the power in extended precision (numpy's matrix_power):
            # expm(A h m) itself loses ~1e-9 for the long, stiff horizons (its scaling needs ~26 squarings)
            E1 = scipy.linalg.expm(_full(A) * t).astype(np.longdouble)
            ref = np.linalg.matrix_power(E1, m).astype(float)[:3]
        err = np.max(np.abs(got - ref)) / max(1.0, np.max(np.abs(ref)))
        worst = max(worst, err)
        # a power of 1e5 micro-steps composes 17 squarings: rounding grows with the phase of an undamped stem
        assert err <= (1e-12 if kind == "expm" or m <= 1000 else 1e-10), (kind, t, m, A.tolist(), err)
    assert worst < 1e-10
