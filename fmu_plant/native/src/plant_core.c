/* The layered injection well in plain C (see plant_core.h). The algorithm is fmu_plant/dynamics.py's:
 *
 * - each nozzle i has the augmented transition E_i(s) = expm([[A_i, B_i], [0, 0]] s) of its stem (Eq. 10) and
 *   wave-lag state (Eq. 13); channel (i, j) is what layer j sees of nozzle i: the stem itself for i == j, else
 *   the lag state, switched by a command only after tau_c_i + |i - j| tau_e (Eq. 14);
 * - the state lives on a grid of micro-steps h; a step to grid point n_end is E(h)^M (binary powers), plus the
 *   exact response of every delayed switch inside it (superposition), plus E(f h) for a final part f of a
 *   micro-step (never committed); instants within 1e-9 micro-steps of a grid point are snapped to it;
 * - the outputs are the flow solve of hydraulics.solve_view_flows (Newton with bisection on the whole-well
 *   flow, Eq. 6-7) once per distinct view, with the same floating-point operations, and Eq. 1, the pump curve.
 *
 * Where the arithmetic differs from the Python plant (rounding only, about 1e-15 relative): the matrix
 * exponentials are the same Taylor polynomials of degree 12 with scaling and squaring (in long double where
 * squarings are needed and the platform has it) and fractions of a micro-step are composed from the same table
 * of E(a h / B), but each nozzle is scaled by its own norm (dynamics.py scales every nozzle by the largest);
 * the switch responses are composed per channel (dynamics.py groups the switches of one command); matrix
 * products are summed in index order (numpy may use FMA in BLAS). The
 * hydraulics, the grid positions and the end-of-step times use the same operations in the same order, and the
 * whole-well flow is the correctly rounded sum (math.fsum). */
#include "plant_core.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "plant_model.h"

#if WF_N < 1 || WF_N > 64
#error "the native plant has 1 to 64 layers"
#endif

#define NN (WF_N * WF_N)
#define SNAP 1e-9
#define TAYLOR_DEGREE 12
#define CACHE_SETS 512
#define CACHE_WAYS 4
#define CACHE_SIZE (CACHE_SETS * CACHE_WAYS)
#define MAX_SQUARES 40
#define MAX_QUEUE 65536
#define MSG 512
#define MAX_PENDING 16
#define MAX_CALLS 8
#define X_MAX 1e6
#define NEWTON_MAX_ITER 100

enum { INSTANTIATED = 0, INITIALIZATION = 1, STEPPING = 2, TERMINATED = 3 };
static const char *const PHASE_NAMES[] = {"instantiated", "initialization", "stepping", "terminated"};

typedef struct {
    double base; /* grid position of the command, micro-steps from t_start (snapped) */
    double v;    /* the new opening */
} wf_cmd;

typedef struct {
    int used, i;
    unsigned fills; /* in the first entry of a set: misses filled in the set (the next way to replace) */
    double s;
    double T[12]; /* rows 0..2 of the augmented 4 x 4 transition (row 3 is [0 0 0 1]) */
} cache_entry;

typedef struct {
    double k[WF_N], b[WF_N], H0, a, Q_bep, eta_max, p_supply, C0_max;
} tunables;

typedef struct {
    double q[WF_N], Q, P, P0, H, eta, C[WF_N], C0, p_layer[WF_N], beta_act[WF_N];
} outputs;

typedef struct {
    int vr; /* -1: the FMU state */
    char msg[MSG];
} pending_msg;

/* What an FMU state holds (and what a restore replaces). */
typedef struct {
    int phase, setup_done, model_ok, changed;
    double t_start;
    double values[WF_NVARS];
    int n_pending;
    pending_msg pending[MAX_PENDING];
    /* the model (valid when model_ok) */
    tunables hp;
    double t_now;
    int64_t n;
    double x[WF_N][WF_N][3];
    double U[WF_N][WF_N];
    double cmd[WF_N];
    double beta0;
    wf_cmd *queue[WF_N];
    int qlen[WF_N], qcap[WF_N];
    int head[WF_N][WF_N];
} persist;

struct wf_plant {
    const char *fmi;
    wf_log_fn log;
    wf_alloc_fn alloc;
    wf_free_fn release;
    void *env;
    int logging;
    int vr_of[WK_COUNT][WF_N];
    persist s;
    int n_calls;
    char calls[MAX_CALLS][MSG];
    /* derived from the fixed parameters when the model is built */
    double h, tau_w, tau_e, A[WF_N][12], dsteps[WF_N][WF_N], scale[WF_N], horizon;
    double buckets[WF_N]; /* B = 2^min(s, 8) of nozzle i, s the squarings of E(h) */
    int out_idx[WF_N][WF_N];
    double a_P, Ps, b_min;
    outputs out;
    /* transitions: a table by duration (a function of its key alone) and the binary squares of E(h) */
    cache_entry cache[CACHE_SIZE];
    int n_squares[WF_N];
    double squares[WF_N][MAX_SQUARES][12];
    /* per channel, the response to a unit switch of the last (theta, m) it saw: E(h)^m E((1 - theta) h)[:, 3]
     * (a function of its key alone, like the table: recomputed when the key differs) */
    double memo_theta[WF_N][WF_N];
    int64_t memo_m[WF_N][WF_N];
    double memo_r[WF_N][WF_N][3];
    /* scratch of a step */
    double xs[WF_N][WF_N][3], Us[WF_N][WF_N], xo[WF_N][WF_N][3];
    int hs[WF_N][WF_N];
};

struct wf_state {
    uint32_t magic;
    size_t size;
    unsigned char bytes[1];
};
#define STATE_OBJECT_MAGIC 0x57465354u

/* ------------------------------------------------------------------------------------------------------ */
/* messages                                                                                               */
/* ------------------------------------------------------------------------------------------------------ */
/* Python's repr of a float: the shortest string that reads back, "1e+300", "5000.0", "nan", "inf". */
static const char *repr(double x, char *buf, size_t n) {
    if (isnan(x)) { snprintf(buf, n, "nan"); return buf; }
    if (isinf(x)) { snprintf(buf, n, x > 0 ? "inf" : "-inf"); return buf; }
    int prec = 1;
    for (; prec < 17; prec++) {
        snprintf(buf, n, "%.*e", prec - 1, x);
        if (strtod(buf, NULL) == x) break;
    }
    int exp10 = (x == 0.0) ? 0 : (int)floor(log10(fabs(x)));
    snprintf(buf, n, "%.*e", prec - 1, x);
    const char *e = strchr(buf, 'e');
    if (e) exp10 = atoi(e + 1);
    if (exp10 < -4 || exp10 >= 16) {
        /* scientific: mantissa without trailing zeros, exponent with at least two digits */
        char mant[40];
        size_t m = (size_t)(e - buf);
        if (m >= sizeof mant) m = sizeof mant - 1;
        memcpy(mant, buf, m);
        mant[m] = 0;
        if (strchr(mant, '.')) {
            size_t L = strlen(mant);
            while (L > 0 && mant[L - 1] == '0') mant[--L] = 0;
            if (L > 0 && mant[L - 1] == '.') mant[--L] = 0;
        }
        snprintf(buf, n, "%se%c%02d", mant, exp10 < 0 ? '-' : '+', exp10 < 0 ? -exp10 : exp10);
    } else {
        int dec = prec - 1 - exp10;
        if (dec < 1) dec = 1;
        snprintf(buf, n, "%.*f", dec, x);
        /* trailing zeros beyond the shortest digits (keep one after the point) */
        char *dot = strchr(buf, '.');
        if (dot) {
            size_t L = strlen(buf);
            while (L > (size_t)(dot - buf) + 2 && buf[L - 1] == '0') buf[--L] = 0;
        }
    }
    return buf;
}

static void emit(wf_plant *p, wf_status status, const char *msg) {
    static const char *const categories[] = {"logAll", "logStatusWarning", "logStatusDiscard", "logStatusError",
                                             "logStatusFatal"};
    if (!p->log) return;
    if (status == WF_OK && !p->logging) return;
    p->log(p->env, status, categories[status], msg);
}

void wf_log(wf_plant *p, wf_status status, const char *fmt, ...) {
    char msg[2 * MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    emit(p, status, msg);
}

wf_status wf_refuse(wf_plant *p, const char *fmt, ...) {
    char msg[MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (p->n_calls < MAX_CALLS) {
        memcpy(p->calls[p->n_calls++], msg, MSG);
    } else {
        memcpy(p->calls[MAX_CALLS - 1], msg, MSG);
    }
    emit(p, WF_ERROR, msg);
    return WF_ERROR;
}

/* A refused value or state: logged, and every doStep is discarded until a valid one is set. */
static wf_status reject(wf_plant *p, int vr, const char *msg) {
    persist *s = &p->s;
    int k = 0;
    for (; k < s->n_pending; k++)
        if (s->pending[k].vr == vr) break;
    if (k == s->n_pending) {
        if (s->n_pending < MAX_PENDING) s->n_pending++;
        else k = MAX_PENDING - 1;
    }
    s->pending[k].vr = vr;
    snprintf(s->pending[k].msg, MSG, "%s", msg);
    emit(p, WF_ERROR, msg);
    return WF_ERROR;
}

static void clear_pending(persist *s, int vr) {
    for (int k = 0; k < s->n_pending; k++) {
        if (s->pending[k].vr == vr) {
            memmove(&s->pending[k], &s->pending[k + 1], (size_t)(s->n_pending - k - 1) * sizeof(pending_msg));
            s->n_pending--;
            return;
        }
    }
}

/* fmu_plant.params.Bound.violation: "" inside the range, else the message naming `label` and the range. */
static int violation(const wf_var *v, const char *label, double x, char *out, size_t n) {
    if (!v->has_bound) return 0;
    int above = v->lo_open ? x > v->lo : x >= v->lo;
    int below = v->hi_open ? x < v->hi : x <= v->hi;
    if (above && below) return 0;
    char interval[96], u[64], r[40];
    snprintf(interval, sizeof interval, "%c%g, %g%c", v->lo_open ? '(' : '[', v->lo, v->hi, v->hi_open ? ')' : ']');
    snprintf(u, sizeof u, "%s%s", v->unit[0] ? " " : "", v->unit);
    int low = v->lo_open ? x <= v->lo : x < v->lo;
    if (low)
        snprintf(out, n, "%s must be %s %g%s, got %s (range %s%s)", label, v->lo_open ? ">" : ">=", v->lo, u,
                 repr(x, r, sizeof r), interval, u);
    else
        snprintf(out, n, "%s must be in %s%s, got %s", label, interval, u, repr(x, r, sizeof r));
    return 1;
}

/* ------------------------------------------------------------------------------------------------------ */
/* small numerics                                                                                         */
/* ------------------------------------------------------------------------------------------------------ */
/* dynamics._grid_position: (grid index, fraction in [0, 1)) of a time in micro-steps, snapped near the grid. */
static void grid_position(double rel, int64_t *K, double *frac) {
    double r = nearbyint(rel); /* round half to even, as Python's round */
    double tol = SNAP * (fabs(rel) * 1e-6 > 1.0 ? fabs(rel) * 1e-6 : 1.0);
    if (fabs(rel - r) <= tol) {
        *K = (int64_t)r;
        *frac = 0.0;
        return;
    }
    double f = floor(rel);
    *K = (int64_t)f;
    *frac = rel - f;
}

/* math.fsum: the correctly rounded sum (Shewchuk's partials, as CPython's math_fsum). */
static double fsum(const double *a, int n) {
    double part[WF_N + 1];
    int np = 0;
    for (int k = 0; k < n; k++) {
        double x = a[k];
        int i = 0;
        for (int j = 0; j < np; j++) {
            double y = part[j];
            if (fabs(x) < fabs(y)) { double t = x; x = y; y = t; }
            double hi = x + y;
            double lo = y - (hi - x);
            if (lo != 0.0) part[i++] = lo;
            x = hi;
        }
        np = i;
        part[np++] = x;
    }
    double hi = 0.0;
    if (np > 0) {
        int k = np - 1;
        double lo = 0.0;
        hi = part[k];
        while (k > 0) {
            double x = hi, y = part[--k];
            hi = x + y;
            double yr = hi - x;
            lo = y - yr;
            if (lo != 0.0) break;
        }
        if (k > 0 && ((lo < 0.0 && part[k - 1] < 0.0) || (lo > 0.0 && part[k - 1] > 0.0))) {
            double y = lo * 2.0, x = hi + y, yr = x - hi;
            if (y == yr) hi = x;
        }
    }
    return hi;
}

/* C = A B for augmented 3 x 4 blocks (row 3 of both is [0 0 0 1]). */
static void aug_mul(const double *A, const double *B, double *C) {
    double R[12];
    for (int r = 0; r < 3; r++) {
        for (int c = 0; c < 4; c++) {
            double acc = A[r * 4 + 0] * B[0 * 4 + c] + A[r * 4 + 1] * B[1 * 4 + c] + A[r * 4 + 2] * B[2 * 4 + c];
            if (c == 3) acc += A[r * 4 + 3];
            R[r * 4 + c] = acc;
        }
    }
    memcpy(C, R, sizeof R);
}

typedef long double ext;

static void ext_mul(const ext *A, const ext *B, ext *C) {
    ext R[12];
    for (int r = 0; r < 3; r++) {
        for (int c = 0; c < 4; c++) {
            ext acc = A[r * 4 + 0] * B[0 * 4 + c] + A[r * 4 + 1] * B[1 * 4 + c] + A[r * 4 + 2] * B[2 * 4 + c];
            if (c == 3) acc += A[r * 4 + 3];
            R[r * 4 + c] = acc;
        }
    }
    memcpy(C, R, sizeof R);
}

/* expm(A t) of an augmented block A (3 x 4: rows 0..2 of [[A, B], [0, 0]]): Taylor polynomial of degree 12 in
 * Horner form for |A t| / 2^s <= 1/4 (truncation below 2.4e-18), then s squarings, in extended precision. */
static void taylor_double(const double *A, double t, double *out) {
    double X[12], T[12];
    for (int k = 0; k < 12; k++) X[k] = A[k] * t;
    for (int k = 0; k < 12; k++) T[k] = X[k] / TAYLOR_DEGREE;
    T[0] += 1.0; T[5] += 1.0; T[10] += 1.0;
    for (int k = TAYLOR_DEGREE - 1; k >= 1; k--) {
        double XT[12];
        for (int r = 0; r < 3; r++) {
            for (int c = 0; c < 4; c++) {
                double acc = X[r * 4 + 0] * T[0 * 4 + c] + X[r * 4 + 1] * T[1 * 4 + c] + X[r * 4 + 2] * T[2 * 4 + c];
                if (c == 3) acc += X[r * 4 + 3];
                XT[r * 4 + c] = acc / k;
            }
        }
        memcpy(T, XT, sizeof T);
        T[0] += 1.0; T[5] += 1.0; T[10] += 1.0;
    }
    memcpy(out, T, sizeof T);
}

static double aug_norm(const double *A, double t) {
    double norm = 0.0;
    for (int c = 0; c < 4; c++) {
        double col = 0.0;
        for (int r = 0; r < 3; r++) col += fabs(A[r * 4 + c] * t);
        if (col > norm) norm = col;
    }
    return norm;
}

static int squarings_for(double norm) {
    /* the model refuses parameters whose rates reach 1e250 (cross_check), so at most ~830 squarings here; the
     * bound only keeps the arithmetic defined for any input */
    if (!(norm <= 1e300)) return 1000;
    return norm > 0.25 ? (int)ceil(log2(norm / 0.25)) : 0;
}

static void expm_aug(const double *A, double t, double *out) {
    ext X[12], T[12];
    int sq = squarings_for(aug_norm(A, t));
    if (sq == 0) { /* no squaring to amplify the rounding: double precision is enough (as dynamics.py) */
        taylor_double(A, t, out);
        return;
    }
    for (int k = 0; k < 12; k++) X[k] = ldexpl((ext)A[k] * (ext)t, -sq);
    /* T = I + X / 12, then T = I + X T / k */
    for (int k = 0; k < 12; k++) T[k] = X[k] / TAYLOR_DEGREE;
    T[0] += 1.0L; T[5] += 1.0L; T[10] += 1.0L;
    for (int k = TAYLOR_DEGREE - 1; k >= 1; k--) {
        ext XT[12];
        for (int r = 0; r < 3; r++) {
            for (int c = 0; c < 4; c++) {
                ext acc = X[r * 4 + 0] * T[0 * 4 + c] + X[r * 4 + 1] * T[1 * 4 + c] + X[r * 4 + 2] * T[2 * 4 + c];
                if (c == 3) acc += X[r * 4 + 3]; /* T's row 3 is [0 0 0 1] */
                XT[r * 4 + c] = acc / k;
            }
        }
        for (int q = 0; q < 12; q++) T[q] = XT[q];
        T[0] += 1.0L; T[5] += 1.0L; T[10] += 1.0L;
    }
    for (int k = 0; k < sq; k++) ext_mul(T, T, T);
    for (int k = 0; k < 12; k++) out[k] = (double)T[k];
}

static const double IDENTITY[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};

/* E_i(h)^m by binary powers of the micro-step transition (a fixed order of products). Returns 0 if m is
 * beyond the table of squares (not reachable: a step is at most MAX_STEP micro-steps). */
static int power(wf_plant *p, int i, int64_t m, double *out) {
    if (m == 0) { memcpy(out, IDENTITY, sizeof IDENTITY); return 1; }
    if (p->n_squares[i] == 0) {
        expm_aug(p->A[i], p->h, p->squares[i][0]);
        p->n_squares[i] = 1;
    }
    double E[12];
    int have = 0;
    int k = 0;
    int64_t rest = m;
    while (rest) {
        if (k >= MAX_SQUARES) return 0;
        if (k == p->n_squares[i]) {
            aug_mul(p->squares[i][k - 1], p->squares[i][k - 1], p->squares[i][k]);
            p->n_squares[i]++;
        }
        if (rest & 1) {
            if (have) aug_mul(p->squares[i][k], E, E);
            else memcpy(E, p->squares[i][k], sizeof E);
            have = 1;
        }
        rest >>= 1;
        k++;
    }
    memcpy(out, E, sizeof E);
    return 1;
}

/* E_i(s h) for s >= 0 micro-steps (whole numbers by binary powers, fractions from the table of E(a h / B) and a
 * Taylor polynomial), cached by (i, s); a key s < 0 is the table's entry a = -s - 1. */
static int transition(wf_plant *p, int i, double s, double *out) {
    uint64_t bits;
    memcpy(&bits, &s, sizeof bits);
    uint64_t hash = (bits ^ (bits >> 29) ^ ((uint64_t)(i + 1) * 0xC2B2AE3D27D4EB4Full)) * 0x9E3779B97F4A7C15ull;
    cache_entry *set = &p->cache[((hash >> 32) % CACHE_SETS) * CACHE_WAYS];
    for (int w = 0; w < CACHE_WAYS; w++) {
        if (set[w].used && set[w].i == i && set[w].s == s) {
            memcpy(out, set[w].T, sizeof set[w].T);
            return 1;
        }
    }
    /* a miss: the way after the one filled last in this set (the set's first entry counts the fills) */
    cache_entry *e = &set[set[0].fills++ % CACHE_WAYS];
    double T[12];
    double m = floor(s);
    if (s < 0.0) { /* the bucket E(a h / B), a = -s - 1 (see below) */
        expm_aug(p->A[i], (-s - 1.0) * (p->h / p->buckets[i]), T);
    } else if (s == m) {
        if (!power(p, i, (int64_t)m, T)) return 0;
    } else if (m == 0.0) {
        /* E(f h) = E(a h / B) E(r h / B) with f B = a + r (dynamics._fraction): the first factor cached by the
         * whole number a (jittered instants hit it), the second a Taylor polynomial without squarings when
         * B = 2^s */
        double B = p->buckets[i];
        double fB = s * B;
        double a = floor(fB);
        if (a > B) a = B;
        double r = fB - a, Ea[12], Tr[12];
        if (a > 0.0) {
            if (!transition(p, i, -(a + 1.0), Ea)) return 0;
        } else {
            memcpy(Ea, IDENTITY, sizeof Ea);
        }
        expm_aug(p->A[i], r * (p->h / B), Tr);
        aug_mul(Ea, Tr, T);
    } else {
        double P[12], F[12];
        if (!power(p, i, (int64_t)m, P)) return 0;
        expm_aug(p->A[i], ((s - m) * p->h), F);
        aug_mul(P, F, T);
    }
    e->used = 1;
    e->i = i;
    e->s = s;
    memcpy(e->T, T, sizeof T);
    memcpy(out, T, sizeof T);
    return 1;
}

/* ------------------------------------------------------------------------------------------------------ */
/* parameters and the model                                                                               */
/* ------------------------------------------------------------------------------------------------------ */
static double val(const wf_plant *p, const double *values, int key, int i) {
    return values[p->vr_of[key][i < 0 ? 0 : i]];
}

/* The parameter an offset input d_<parameter> shifts (its key), or -1 for any other key. */
static int offset_target(int key) {
    switch (key) {
    case WK_D_k: return WK_k;
    case WK_D_b: return WK_b;
    case WK_D_C0_max: return WK_C0_max;
    case WK_D_H0: return WK_H0;
    case WK_D_pump_a: return WK_pump_a;
    case WK_D_Q_bep: return WK_Q_bep;
    case WK_D_eta_max: return WK_eta_max;
    case WK_D_p_supply: return WK_p_supply;
    default: return -1;
    }
}

/* A tunable parameter as the plant uses it: P, or with `offsets` P + d_P (one rounding, as the Python plant:
 * exact when d_P = v - P and v / P lies in [1/2, 2], Sterbenz). */
static double eff(const wf_plant *p, const double *values, int key, int dkey, int i, int offsets) {
    double x = val(p, values, key, i);
    return offsets ? x + val(p, values, dkey, i) : x;
}

static void tunables_from(const wf_plant *p, const double *values, int offsets, tunables *t) {
    for (int i = 0; i < WF_N; i++) {
        t->k[i] = eff(p, values, WK_k, WK_D_k, i, offsets);
        t->b[i] = eff(p, values, WK_b, WK_D_b, i, offsets);
    }
    t->H0 = eff(p, values, WK_H0, WK_D_H0, -1, offsets);
    t->a = eff(p, values, WK_pump_a, WK_D_pump_a, -1, offsets);
    t->Q_bep = eff(p, values, WK_Q_bep, WK_D_Q_bep, -1, offsets);
    t->eta_max = eff(p, values, WK_eta_max, WK_D_eta_max, -1, offsets);
    t->p_supply = eff(p, values, WK_p_supply, WK_D_p_supply, -1, offsets);
    t->C0_max = eff(p, values, WK_C0_max, WK_D_C0_max, -1, offsets);
}

/* Whether an offset input is not 0 (its parameter then differs from the model built at rest). */
static int any_offset(const double *values) {
    for (int vr = 0; vr < WF_NVARS; vr++)
        if (offset_target(WF_VARS[vr].key) >= 0 && values[vr] != 0.0) return 1;
    return 0;
}

/* The parameter checks across variables (WellParams): the safety pressure above every opening pressure (with
 * `offsets`, the effective b + d_b). Returns 0 and the message (naming Pm_MPa as WellParams does) if violated. */
static int cross_check(const wf_plant *p, const double *values, int offsets, char *msg, size_t n) {
    double b_max = -INFINITY;
    for (int i = 0; i < WF_N; i++) {
        double b = eff(p, values, WK_b, WK_D_b, i, offsets);
        if (b > b_max) b_max = b;
    }
    /* the wave lag of Eq. 13 must have a rate 1 / tau_w = v / l_e the integration can represent (l_e = 0: no
     * lag); the Python plant would need ~1000 squarings per transition there and lose the lag state to overflow */
    double l_e = val(p, values, WK_l_e, -1), speed = val(p, values, WK_v, -1);
    double h = val(p, values, WK_MICRO_STEP, -1);
    double tau_w = l_e / speed;
    if (tau_w > 0 && !(h / tau_w <= 1e250)) {
        char r[40];
        snprintf(msg, n, "unit_tube_length_m (l_e) = %s m makes the wave lag time constant l_e / v too short to "
                 "integrate; use 0 (no lag) or at least 1e-240 m", repr(l_e, r, sizeof r));
        return 0;
    }
    double Pm = val(p, values, WK_Pm, -1);
    if (!(Pm > b_max)) {
        char r[40];
        snprintf(msg, n, "Pm_MPa (safety pressure) must be above every layer opening pressure (max b = %g MPa) MPa, "
                 "got %s", b_max, repr(Pm, r, sizeof r));
        return 0;
    }
    return 1;
}

static void hydraulic_constants(wf_plant *p) {
    const double *v = p->s.values;
    const tunables *t = &p->s.hp;
    double rho = val(p, v, WK_rho, -1), g = val(p, v, WK_g, -1);
    p->a_P = rho * g * t->a * 1e-6;
    p->Ps = t->p_supply + rho * g * t->H0 * 1e-6;
    double b_min = t->b[0];
    for (int i = 1; i < WF_N; i++)
        if (t->b[i] < b_min) b_min = t->b[i];
    p->b_min = b_min;
}

static void derived(wf_plant *p) {
    const double *v = p->s.values;
    double h = val(p, v, WK_MICRO_STEP, -1);
    double speed = val(p, v, WK_v, -1);
    p->h = h;
    p->tau_w = val(p, v, WK_l_e, -1) / speed;
    p->tau_e = val(p, v, WK_h_d, -1) / speed;
    double rho = val(p, v, WK_rho, -1), Cm = val(p, v, WK_Cm, -1);
    double longest = 0.0;
    for (int i = 0; i < WF_N; i++) {
        double m = val(p, v, WK_m, i), mu = val(p, v, WK_mu, i), eps = val(p, v, WK_eps, i);
        double *A = p->A[i];
        memset(A, 0, 12 * sizeof(double));
        /* Eq. 10: m x'' + mu x' + eps x = eps u (states x, x'); Eq. 13's wave lag z' = (x - z) / tau_w */
        A[0 * 4 + 1] = 1.0;
        A[1 * 4 + 0] = -eps / m;
        A[1 * 4 + 1] = -mu / m;
        A[1 * 4 + 3] = eps / m;
        if (p->tau_w > 0) {
            A[2 * 4 + 0] = 1.0 / p->tau_w;
            A[2 * 4 + 2] = -1.0 / p->tau_w;
        } else {
            A[2 * 4 + 2] = -1.0;
        }
        double tau_c = val(p, v, WK_tau_c, i);
        for (int j = 0; j < WF_N; j++) {
            int dist = i > j ? i - j : j - i;
            double D = tau_c + dist * p->tau_e; /* Eq. 14 plus the dead time */
            p->dsteps[i][j] = D / h;
            p->out_idx[i][j] = (dist == 0 || p->tau_w <= 0) ? 0 : 2;
            if (D > longest) longest = D;
        }
        p->buckets[i] = ldexp(1.0, squarings_for(aug_norm(A, h)) < 8 ? squarings_for(aug_norm(A, h)) : 8);
        double d = val(p, v, WK_d, i);
        double area = 3.14159265358979323846 * (d * d) / 4.0;
        p->scale[i] = Cm * area * sqrt(2.0 / rho) * (3600.0 * 1e3); /* hydraulics._nozzle_scale */
        p->n_squares[i] = 0;
    }
    p->horizon = ceil(longest / h) + 2.0;
    for (int i = 0; i < WF_N; i++)
        for (int j = 0; j < WF_N; j++) p->memo_theta[i][j] = -1.0; /* no key yet (theta is in [0, 1)) */
    for (int k = 0; k < CACHE_SIZE; k++) p->cache[k].used = 0, p->cache[k].fills = 0;
}

/* hydraulics._newton_total_flow; rows per layer: b, (C k)^2, C k, 2 C, C^2 k, C^2. */
static int newton_total_flow(const double rows[][6], double Ps, double c, double Q, double hi, double *root) {
    double lo = 0.0;
    for (int it = 0; it < NEWTON_MAX_ITER; it++) {
        double P = Ps - c * Q * Q;
        double qs = 0.0, ss = 0.0;
        for (int j = 0; j < WF_N; j++) {
            double dp = P - rows[j][0];
            if (dp > 0.0) {
                double den = sqrt(rows[j][1] + 4.0 * dp) + rows[j][2];
                if (den > 0.0) {
                    double qj = rows[j][3] * dp / den;
                    qs += qj;
                    double d2 = 2.0 * qj + rows[j][4];
                    if (d2 > 0.0) ss += rows[j][5] / d2;
                }
            }
        }
        double hq = qs - Q;
        if (hq == 0.0) { *root = Q; return 1; }
        if (hq > 0.0) lo = Q;
        else hi = Q;
        double Qn = Q - hq / (-2.0 * c * Q * ss - 1.0);
        if (Qn <= lo || Qn >= hi) Qn = 0.5 * (lo + hi);
        double step = fabs(Qn - Q);
        Q = Qn;
        if (step <= 4e-16 * (Q > 1.0 ? Q : 1.0) || hi - lo <= 4e-16 * (hi > 1.0 ? hi : 1.0)) {
            *root = Q;
            return 1;
        }
    }
    return 0;
}

static double layer_flow(const double *row, double P) {
    double dp = P - row[0];
    if (dp > 0.0) {
        double den = sqrt(row[1] + 4.0 * dp) + row[2];
        return den > 0.0 ? row[3] * dp / den : 0.0;
    }
    return 0.0;
}

/* The outputs for channel states x (dynamics._evaluate). Returns 0 if the flow solve did not converge. */
static int evaluate(wf_plant *p, const double x[WF_N][WF_N][3], double beta0, outputs *o) {
    const double *v = p->s.values;
    const tunables *t = &p->s.hp;
    double ratio_max = val(p, v, WK_area_ratio_max, -1), R = val(p, v, WK_R, -1);
    double Cview[WF_N][WF_N];
    for (int j = 0; j < WF_N; j++) {
        for (int i = 0; i < WF_N; i++) {
            double pos = x[i][j][p->out_idx[i][j]];
            pos = pos < 0.0 ? 0.0 : pos;
            pos = pos > 1.0 ? 1.0 : pos;
            double ratio = ratio_max * pow(R, pos - 1.0);
            Cview[j][i] = p->scale[i] * ratio / sqrt(1.0 - ratio * ratio); /* Eq. 9 */
        }
    }
    for (int i = 0; i < WF_N; i++) {
        double pos = x[i][i][0];
        pos = pos < 0.0 ? 0.0 : pos;
        pos = pos > 1.0 ? 1.0 : pos;
        double ratio = ratio_max * pow(R, pos - 1.0);
        o->C[i] = p->scale[i] * ratio / sqrt(1.0 - ratio * ratio);
        o->beta_act[i] = pos;
    }
    double C0 = t->C0_max * beta0; /* ground valve, linear characteristic */
    double c = C0 > 0 ? p->a_P + 1.0 / (C0 * C0) : INFINITY;
    /* hydraulics.solve_view_flows */
    double hi = 0.0;
    if (!isinf(c)) {
        double bmin = t->b[0];
        for (int j = 1; j < WF_N; j++) bmin = t->b[j] < bmin ? t->b[j] : bmin;
        double P_lo = p->Ps < bmin ? p->Ps : bmin;
        double d = p->Ps - P_lo;
        hi = sqrt((d > 0.0 ? d : 0.0) / c);
    }
    if (isinf(c) || hi <= 0.0) {
        for (int j = 0; j < WF_N; j++) o->q[j] = 0.0;
    } else {
        double Q = hi;
        double roots[WF_N];
        for (int j = 0; j < WF_N; j++) {
            double rows[WF_N][6];
            for (int i = 0; i < WF_N; i++) {
                double Cj = Cview[j][i];
                double ck = Cj * t->k[i];
                rows[i][0] = t->b[i];
                rows[i][1] = ck * ck;
                rows[i][2] = ck;
                rows[i][3] = 2.0 * Cj;
                rows[i][4] = ck * Cj;
                rows[i][5] = Cj * Cj;
            }
            int same = -1; /* a view seen before: its root */
            for (int jj = 0; jj < j && same < 0; jj++)
                if (memcmp(Cview[jj], Cview[j], sizeof Cview[j]) == 0) same = jj;
            double root;
            if (same >= 0) {
                root = roots[same];
            } else {
                if (!newton_total_flow((const double(*)[6])rows, p->Ps, c, Q, hi, &root)) return 0;
                Q = (0.0 < root && root < hi) ? root : hi;
            }
            roots[j] = root;
            o->q[j] = layer_flow(rows[j], p->Ps - c * root * root);
        }
    }
    double Q = fsum(o->q, WF_N);
    double rho = val(p, v, WK_rho, -1), g = val(p, v, WK_g, -1);
    double H = t->H0 - t->a * Q * Q; /* pump curve */
    double P0 = t->p_supply + rho * g * H * 1e-6;
    double P = C0 > 0 ? P0 - Q * Q / (C0 * C0) : p->b_min; /* Eq. 6 */
    double xq = Q / t->Q_bep;
    double eta = t->eta_max * xq * (2.0 - xq);
    eta = eta > 0.0 ? eta : 0.0;
    o->eta = eta < 1.0 ? eta : 1.0;
    o->Q = Q;
    o->P = P;
    o->P0 = P0;
    o->H = H;
    o->C0 = C0;
    for (int j = 0; j < WF_N; j++) o->p_layer[j] = t->k[j] * o->q[j] + t->b[j]; /* Eq. 1 */
    return 1;
}

static void free_queues(wf_plant *p, persist *s) {
    for (int i = 0; i < WF_N; i++) {
        if (s->queue[i]) p->release(p->env, s->queue[i]);
        s->queue[i] = NULL;
        s->qlen[i] = s->qcap[i] = 0;
    }
}

/* Build the model from the current values: at rest at beta_act0 at t_start (WellDynamics.reset). */
static int build_model(wf_plant *p, char *why, size_t n) {
    persist *s = &p->s;
    s->model_ok = 0;
    if (!cross_check(p, s->values, 0, why, n)) return 0;
    derived(p);
    tunables_from(p, s->values, 0, &s->hp); /* at rest on the parameters: an offset acts in doStep only */
    hydraulic_constants(p);
    for (int i = 0; i < WF_N; i++) {
        double b0 = val(p, s->values, WK_BETA_ACT0, i);
        for (int j = 0; j < WF_N; j++) {
            s->x[i][j][0] = b0;
            s->x[i][j][1] = 0.0;
            s->x[i][j][2] = b0;
            s->U[i][j] = b0;
            s->head[i][j] = 0;
        }
        s->cmd[i] = b0;
        s->qlen[i] = 0;
    }
    s->beta0 = val(p, s->values, WK_BETA0, -1);
    s->t_now = s->t_start;
    s->n = 0;
    s->changed = any_offset(s->values); /* the offsets that are not 0 are pending */
    if (!evaluate(p, (const double(*)[WF_N][3])s->x, s->beta0, &p->out)) {
        snprintf(why, n, "operating point: Newton did not converge in %d iterations", NEWTON_MAX_ITER);
        return 0;
    }
    s->model_ok = 1;
    return 1;
}

/* The effective tunables P + d_P: each within its parameter's range, and the checks across parameters.
 * Returns 0 and the message (naming the offset input) if violated. */
static int effective_check(const wf_plant *p, const double *values, char *msg, size_t n) {
    char why[MSG / 2], label[200];
    for (int vr = 0; vr < WF_NVARS; vr++) {
        const wf_var *v = &WF_VARS[vr];
        int target = offset_target(v->key);
        if (target < 0) continue;
        int pvr = p->vr_of[target][v->index < 0 ? 0 : v->index];
        const wf_var *par = &WF_VARS[pvr];
        snprintf(label, sizeof label, "%s: effective %s + %s", v->name, par->name, v->name);
        if (violation(par, label, values[pvr] + values[vr], why, sizeof why)) {
            snprintf(msg, n, "%s", why);
            return 0;
        }
    }
    if (!cross_check(p, values, 1, why, sizeof why)) {
        snprintf(msg, n, "%s", why);
        return 0;
    }
    return 1;
}

/* ------------------------------------------------------------------------------------------------------ */
/* life cycle                                                                                             */
/* ------------------------------------------------------------------------------------------------------ */
static void start_values(wf_plant *p) {
    persist *s = &p->s;
    for (int k = 0; k < WF_NVARS; k++) s->values[k] = WF_VARS[k].kind == WF_OUTPUT ? 0.0 : WF_VARS[k].start;
    s->phase = INSTANTIATED;
    s->setup_done = 0;
    s->t_start = 0.0;
    s->n_pending = 0;
    s->model_ok = 0;
    s->changed = 0;
    p->n_calls = 0;
    for (int i = 0; i < WF_N; i++) s->qlen[i] = 0;
}

wf_plant *wf_new(const char *fmi, wf_log_fn log, wf_alloc_fn alloc, wf_free_fn release, void *env) {
    wf_plant *p = (wf_plant *)alloc(env, 1, sizeof(wf_plant));
    if (!p) return NULL;
    p->fmi = fmi;
    p->log = log;
    p->alloc = alloc;
    p->release = release;
    p->env = env;
    for (int k = 0; k < WK_COUNT; k++)
        for (int i = 0; i < WF_N; i++) p->vr_of[k][i] = -1;
    for (int vr = 0; vr < WF_NVARS; vr++) {
        const wf_var *v = &WF_VARS[vr];
        p->vr_of[v->key][v->index < 0 ? 0 : v->index] = vr;
    }
    for (int k = 0; k < WK_COUNT; k++) {
        int per_layer = k == WK_BETA || k == WK_OUT_q || k == WK_OUT_C || k == WK_OUT_p_layer ||
                        k == WK_OUT_beta_act || (k >= WK_k && k <= WK_tau_c) || k == WK_BETA_ACT0 ||
                        k == WK_D_k || k == WK_D_b;
        for (int i = 0; i < (per_layer ? WF_N : 1); i++) {
            if (p->vr_of[k][i] < 0) { /* the generated table misses a variable the model needs */
                release(env, p);
                return NULL;
            }
        }
    }
    start_values(p);
    return p;
}

void wf_free(wf_plant *p) {
    if (!p) return;
    free_queues(p, &p->s);
    p->release(p->env, p);
}

void wf_set_logging(wf_plant *p, int on) { p->logging = on; }

int wf_is_stepping(const wf_plant *p) { return p->s.phase == STEPPING; }

double wf_time(const wf_plant *p) { return p->s.model_ok ? p->s.t_now : p->s.t_start; }

wf_status wf_reset(wf_plant *p) {
    start_values(p);
    return WF_OK;
}

wf_status wf_setup(wf_plant *p, double start, int has_stop, double stop) {
    persist *s = &p->s;
    char r1[40], r2[40];
    if (s->phase != INSTANTIATED)
        return wf_refuse(p, "setupExperiment: not allowed in phase '%s' (only before %sEnterInitializationMode); "
                         "ignored", PHASE_NAMES[s->phase], p->fmi);
    if (!isfinite(start))
        return wf_refuse(p, "setupExperiment: start time must be finite, got %s; ignored", repr(start, r1, sizeof r1));
    if (has_stop && !(isfinite(stop) && stop >= start))
        return wf_refuse(p, "setupExperiment: stop time must be finite and >= the start time %s s, got %s; ignored",
                         repr(start, r1, sizeof r1), repr(stop, r2, sizeof r2));
    wf_status st = WF_OK;
    if (s->setup_done) {
        wf_log(p, WF_WARNING, "setupExperiment called again: the start time is now %s s", repr(start, r1, sizeof r1));
        st = WF_WARNING;
    }
    s->setup_done = 1;
    s->t_start = start;
    s->model_ok = 0;
    return st;
}

wf_status wf_enter_initialization(wf_plant *p) {
    if (p->s.phase != INSTANTIATED)
        return wf_refuse(p, "enterInitializationMode: not allowed in phase '%s'; ignored", PHASE_NAMES[p->s.phase]);
    p->s.phase = INITIALIZATION;
    return WF_OK;
}

wf_status wf_exit_initialization(wf_plant *p) {
    if (p->s.phase != INITIALIZATION)
        return wf_refuse(p, "exitInitializationMode: not allowed in phase '%s' (only after %sEnterInitializationMode); "
                         "ignored", PHASE_NAMES[p->s.phase], p->fmi);
    p->s.phase = STEPPING;
    char why[MSG];
    if (!build_model(p, why, sizeof why)) { /* the cross-parameter checks: every doStep is discarded until fixed */
        wf_log(p, WF_ERROR, "exitInitializationMode: the plant cannot be built: %s", why);
        return WF_ERROR;
    }
    if (!effective_check(p, p->s.values, why, sizeof why)) { /* the first doStep discards it with the reason */
        wf_log(p, WF_ERROR, "exitInitializationMode: the parameters shifted by the offset inputs: %s", why);
        return WF_ERROR;
    }
    return WF_OK;
}

wf_status wf_terminate(wf_plant *p) {
    if (p->s.phase == TERMINATED) {
        wf_log(p, WF_WARNING, "terminate: already terminated; nothing to do");
        return WF_WARNING;
    }
    wf_status st = WF_OK;
    if (p->s.phase == INSTANTIATED) {
        wf_log(p, WF_WARNING, "terminate: called before initialisation");
        st = WF_WARNING;
    }
    p->s.phase = TERMINATED;
    return st;
}

/* ------------------------------------------------------------------------------------------------------ */
/* variables                                                                                              */
/* ------------------------------------------------------------------------------------------------------ */
static double output_value(const wf_plant *p, const wf_var *v) {
    const outputs *o = &p->out;
    int i = v->index < 0 ? 0 : v->index;
    switch (v->key) {
    case WK_OUT_q: return o->q[i];
    case WK_OUT_Q: return o->Q;
    case WK_OUT_P: return o->P;
    case WK_OUT_P0: return o->P0;
    case WK_OUT_H: return o->H;
    case WK_OUT_eta: return o->eta;
    case WK_OUT_C: return o->C[i];
    case WK_OUT_C0: return o->C0;
    case WK_OUT_p_layer: return o->p_layer[i];
    case WK_OUT_beta_act: return o->beta_act[i];
    default: return NAN;
    }
}

wf_status wf_get_real(wf_plant *p, const char *call, const uint32_t *vr, size_t n, double *value) {
    if (n == 0) return WF_OK;
    if (!vr || !value) return wf_refuse(p, "%s: NULL %s array for %zu variables", call, vr ? "value" : "value reference", n);
    wf_status st = WF_OK;
    int tried = 0;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= WF_NVARS) {
            st = wf_refuse(p, "%s: no variable has value reference %u (this FMU has 0..%d)", call, (unsigned)vr[k],
                           WF_NVARS - 1);
            value[k] = NAN;
            continue;
        }
        const wf_var *v = &WF_VARS[vr[k]];
        if (v->kind != WF_OUTPUT) {
            value[k] = p->s.values[vr[k]];
            continue;
        }
        if (!p->s.model_ok && !tried) { /* not built yet (before the first step): at rest at t_start */
            char why[MSG];
            tried = 1;
            build_model(p, why, sizeof why);
        }
        value[k] = p->s.model_ok ? output_value(p, v) : NAN;
    }
    return st;
}

static wf_status set_value(wf_plant *p, int vr, double x) {
    persist *s = &p->s;
    const wf_var *v = &WF_VARS[vr];
    char msg[MSG], why[MSG / 2], label[200], r1[40], r2[40];
    if (!isfinite(x)) {
        snprintf(msg, sizeof msg, "%s: expected a finite value, got %s; value not applied", v->name, repr(x, r1, sizeof r1));
        return reject(p, vr, msg);
    }
    if (v->kind == WF_PARAMETER && s->phase == STEPPING && !v->tunable && x != s->values[vr]) {
        snprintf(msg, sizeof msg, "%s: fixed parameter cannot change after initialisation (is %s, got %s); value not "
                 "applied", v->name, repr(s->values[vr], r1, sizeof r1), repr(x, r2, sizeof r2));
        return reject(p, vr, msg);
    }
    /* before initialisation ends a parameter's own range only (its label names the field); while stepping the
     * message is WellParams' (the checks across parameters follow below) */
    snprintf(label, sizeof label, "%s", s->phase == STEPPING ? v->label : v->init_label);
    if (violation(v, label, x, why, sizeof why)) {
        snprintf(msg, sizeof msg, "%s; value not applied", why);
        return reject(p, vr, msg);
    }
    if (v->key == WK_BETA0 && x > 0.0 && x < WF_BETA0_MIN) { /* fmu_plant.params.ground_valve_violation */
        snprintf(msg, sizeof msg, "%s must be 0 (closed) or >= %g (the smallest opening the plant computes exactly), "
                 "got %s; value not applied", label, WF_BETA0_MIN, repr(x, r1, sizeof r1));
        return reject(p, vr, msg);
    }
    int target = offset_target(v->key);
    if (target >= 0) { /* an offset input: the effective value P + d (WellParams' range of P) */
        int pvr = p->vr_of[target][v->index < 0 ? 0 : v->index];
        snprintf(label, sizeof label, "%s: effective %s + %s", v->name, WF_VARS[pvr].name, v->name);
        if (violation(&WF_VARS[pvr], label, s->values[pvr] + x, why, sizeof why)) {
            snprintf(msg, sizeof msg, "%s; value not applied", why);
            return reject(p, vr, msg);
        }
    }
    if (s->phase == STEPPING && ((v->kind == WF_PARAMETER && v->tunable) || target >= 0)) {
        /* no exitInitializationMode to come: the checks across parameters, on the effective values */
        double saved = s->values[vr];
        s->values[vr] = x;
        int ok = effective_check(p, s->values, why, sizeof why);
        s->values[vr] = saved;
        if (!ok) {
            snprintf(msg, sizeof msg, "%s: %s; value not applied", v->name, why);
            return reject(p, vr, msg);
        }
    }
    int changed = x != s->values[vr];
    s->values[vr] = x;
    clear_pending(s, vr);
    if (target >= 0) {
        if (changed) s->changed = 1; /* an offset acts from the next doStep on, also before the first one */
    } else if (v->kind == WF_PARAMETER && s->phase != STEPPING) {
        s->model_ok = 0; /* rebuilt when next needed */
    } else if (v->tunable && changed) {
        s->changed = 1; /* handed to the model at the next doStep */
    }
    return WF_OK;
}

wf_status wf_set_real(wf_plant *p, const char *call, const uint32_t *vr, size_t n, const double *value) {
    if (n == 0) return WF_OK;
    if (!vr || !value) return wf_refuse(p, "%s: NULL %s array for %zu variables", call, vr ? "value" : "value reference", n);
    wf_status st = WF_OK;
    for (size_t k = 0; k < n; k++) {
        wf_status sk = WF_OK;
        if (vr[k] >= WF_NVARS) {
            sk = wf_refuse(p, "%s: no variable has value reference %u (this FMU has 0..%d)", call, (unsigned)vr[k],
                           WF_NVARS - 1);
        } else if (WF_VARS[vr[k]].kind == WF_OUTPUT) {
            const char *name = WF_VARS[vr[k]].name;
            sk = wf_refuse(p, "%s(%s): %s is an output and cannot be set; value not applied", call, name, name);
        } else if (p->s.phase == TERMINATED) {
            wf_log(p, WF_ERROR, "%s(%s): not allowed after %sTerminate (call %sReset to start again); value not applied",
                   call, WF_VARS[vr[k]].name, p->fmi, p->fmi);
            sk = WF_ERROR;
        } else {
            sk = set_value(p, (int)vr[k], value[k]);
        }
        if (sk > st) st = sk;
    }
    return st;
}

wf_status wf_wrong_type(wf_plant *p, const char *call, const char *type, const uint32_t *vr, size_t n) {
    if (n == 0) return WF_OK;
    if (!vr) return wf_refuse(p, "%s: NULL value reference array for %zu variables", call, n);
    for (size_t k = 0; k < n; k++) {
        if (vr[k] < WF_NVARS)
            wf_refuse(p, "%s: this FMU has no %s variables; %s (value reference %u) is a %s variable", call, type,
                      WF_VARS[vr[k]].name, (unsigned)vr[k], p->fmi[3] == '3' ? "Float64" : "Real");
        else
            wf_refuse(p, "%s: this FMU has no %s variables; no variable has value reference %u", call, type,
                      (unsigned)vr[k]);
    }
    return WF_ERROR;
}

/* ------------------------------------------------------------------------------------------------------ */
/* stepping                                                                                               */
/* ------------------------------------------------------------------------------------------------------ */
static int push_command(wf_plant *p, int i, double base, double v) {
    persist *s = &p->s;
    if (s->qlen[i] == s->qcap[i]) {
        if (s->qcap[i] >= MAX_QUEUE) return 0;
        int cap = s->qcap[i] ? 2 * s->qcap[i] : 16;
        wf_cmd *q = (wf_cmd *)p->alloc(p->env, (size_t)cap, sizeof(wf_cmd));
        if (!q) return 0;
        if (s->qlen[i]) memcpy(q, s->queue[i], (size_t)s->qlen[i] * sizeof(wf_cmd));
        if (s->queue[i]) p->release(p->env, s->queue[i]);
        s->queue[i] = q;
        s->qcap[i] = cap;
    }
    s->queue[i][s->qlen[i]].base = base;
    s->queue[i][s->qlen[i]].v = v;
    s->qlen[i]++;
    return 1;
}

/* dynamics._advance_one: from grid point n to n_end, then frac_end of a micro-step (into p->xo). With commit the
 * grid state moves to n_end (p->xs, p->Us, p->hs hold the new state for the caller to keep). */
static int advance(wf_plant *p, int64_t n_end, double frac_end) {
    persist *s = &p->s;
    int64_t M = n_end - s->n;
    for (int i = 0; i < WF_N; i++) {
        double TM[12], Tf[12];
        if (M > 0 && !transition(p, i, (double)M, TM)) return 0;
        if (frac_end > 0.0 && !transition(p, i, frac_end, Tf)) return 0;
        for (int j = 0; j < WF_N; j++) {
            double x[3] = {s->x[i][j][0], s->x[i][j][1], s->x[i][j][2]};
            double U = s->U[i][j];
            if (M > 0) {
                double y[3];
                for (int r = 0; r < 3; r++) y[r] = TM[r * 4] * x[0] + TM[r * 4 + 1] * x[1] + TM[r * 4 + 2] * x[2] + TM[r * 4 + 3] * U;
                memcpy(x, y, sizeof x);
            }
            int k = s->head[i][j];
            for (; k < s->qlen[i]; k++) { /* delayed switches inside the whole micro-steps of this step */
                int64_t K;
                double theta;
                grid_position(s->queue[i][k].base + p->dsteps[i][j], &K, &theta);
                if (K >= n_end) break;
                double dv = s->queue[i][k].v - U;
                int64_t m = n_end - 1 - K;
                double *resp = p->memo_r[i][j];
                if (!(p->memo_theta[i][j] == theta && p->memo_m[i][j] == m)) {
                    double G[12], P[12];
                    if (!transition(p, i, 1.0 - theta, G)) return 0; /* E((1 - theta) h)[:, 3] */
                    if (!transition(p, i, (double)m, P)) return 0;
                    for (int r = 0; r < 3; r++)
                        resp[r] = P[r * 4] * G[3] + P[r * 4 + 1] * G[7] + P[r * 4 + 2] * G[11] + P[r * 4 + 3];
                    p->memo_theta[i][j] = theta;
                    p->memo_m[i][j] = m;
                }
                for (int r = 0; r < 3; r++) x[r] += resp[r] * dv;
                U = s->queue[i][k].v;
            }
            memcpy(p->xs[i][j], x, sizeof x);
            p->Us[i][j] = U;
            p->hs[i][j] = k;
            if (frac_end > 0.0) { /* the partial micro-step, and the switches inside it */
                double y[3];
                for (int r = 0; r < 3; r++) y[r] = Tf[r * 4] * x[0] + Tf[r * 4 + 1] * x[1] + Tf[r * 4 + 2] * x[2] + Tf[r * 4 + 3] * U;
                for (; k < s->qlen[i]; k++) {
                    int64_t K;
                    double theta;
                    grid_position(s->queue[i][k].base + p->dsteps[i][j], &K, &theta);
                    if (!(K == n_end && theta < frac_end)) break;
                    double G[12];
                    if (!transition(p, i, frac_end - theta, G)) return 0;
                    double dv = s->queue[i][k].v - U;
                    for (int r = 0; r < 3; r++) y[r] += G[r * 4 + 3] * dv;
                    U = s->queue[i][k].v;
                }
                memcpy(p->xo[i][j], y, sizeof y);
            } else {
                memcpy(p->xo[i][j], x, sizeof x);
            }
        }
    }
    return 1;
}

static void drop_consumed(persist *s) {
    for (int i = 0; i < WF_N; i++) {
        int low = s->qlen[i];
        for (int j = 0; j < WF_N; j++) low = s->head[i][j] < low ? s->head[i][j] : low;
        if (low > 0) {
            memmove(s->queue[i], s->queue[i] + low, (size_t)(s->qlen[i] - low) * sizeof(wf_cmd));
            s->qlen[i] -= low;
            for (int j = 0; j < WF_N; j++) s->head[i][j] -= low;
        }
    }
}

static int isclose(double a, double b, double rel, double abs_tol) {
    if (a == b) return 1;
    double d = fabs(a - b);
    double m = fabs(a) > fabs(b) ? fabs(a) : fabs(b);
    return d <= rel * m || d <= abs_tol;
}

/* The model step (WellDynamics.advance + the slave's checks); 0 and a message if it cannot be done. */
static int model_step(wf_plant *p, double t, double dt, char *why, size_t nwhy) {
    persist *s = &p->s;
    char r1[40], r2[40];
    if (!(isfinite(dt) && dt > 0)) {
        snprintf(why, nwhy, "step size must be a finite number > 0 s, got %s", repr(dt, r1, sizeof r1));
        return 0;
    }
    if (!isfinite(t) || !isclose(t, s->t_now, 1e-12, SNAP * p->h)) {
        snprintf(why, nwhy, "communication point t = %s s does not continue the previous step, which ended at %s s "
                 "(restore a saved state to go back in time)", repr(t, r1, sizeof r1), repr(s->t_now, r2, sizeof r2));
        return 0;
    }
    double t_end = t + dt;
    double rel = (t_end - s->t_start) / p->h;
    int64_t n_end = 0;
    double frac_end = 0.0;
    if (isfinite(rel) && fabs(rel) < 4e15) grid_position(rel, &n_end, &frac_end);
    if (!isfinite(t_end) || !(isfinite(rel) && fabs(rel) < 4e15) || n_end < s->n) {
        snprintf(why, nwhy, "step from t = %s s by %s s does not move forward on the time grid", repr(t, r1, sizeof r1),
                 repr(dt, r2, sizeof r2));
        return 0;
    }
    /* the commands of this step (Eq. 14's path delays from the communication point t) */
    int pushed[WF_N] = {0};
    int any = 0;
    double beta[WF_N];
    for (int i = 0; i < WF_N; i++) {
        beta[i] = val(p, s->values, WK_BETA, i);
        if (beta[i] != s->cmd[i]) any = 1;
    }
    if (any) {
        int64_t m;
        double theta_c;
        grid_position((t - s->t_start) / p->h, &m, &theta_c);
        double base = (double)m + theta_c;
        for (int i = 0; i < WF_N; i++) {
            if (beta[i] == s->cmd[i]) continue;
            if (!push_command(p, i, base, beta[i])) {
                for (int k = 0; k < WF_N; k++) s->qlen[k] -= pushed[k];
                snprintf(why, nwhy, "more than %d command changes of nozzle %d are waiting for their dead time "
                         "(or memory is short); step in larger steps", MAX_QUEUE, i + 1);
                return 0;
            }
            pushed[i] = 1;
        }
    }
    outputs o;
    if (!advance(p, n_end, frac_end) ||
        !evaluate(p, (const double(*)[WF_N][3])p->xo, val(p, s->values, WK_BETA0, -1), &o)) {
        for (int k = 0; k < WF_N; k++) s->qlen[k] -= pushed[k];
        snprintf(why, nwhy, "operating point: Newton did not converge in %d iterations", NEWTON_MAX_ITER);
        return 0;
    }
    /* commit */
    memcpy(s->x, p->xs, sizeof s->x);
    memcpy(s->U, p->Us, sizeof s->U);
    memcpy(s->head, p->hs, sizeof s->head);
    for (int i = 0; i < WF_N; i++)
        if (beta[i] != s->cmd[i]) s->cmd[i] = beta[i];
    s->beta0 = val(p, s->values, WK_BETA0, -1);
    s->n = n_end;
    s->t_now = frac_end == 0.0 ? s->t_start + (double)n_end * p->h : t_end; /* dynamics._end_time */
    p->out = o;
    drop_consumed(s);
    return 1;
}

wf_status wf_do_step(wf_plant *p, double t, double h) {
    persist *s = &p->s;
    char call[128], r1[40], r2[40], why[MSG];
    call[0] = 0; /* "doStep(t=..., h=...)", formatted only when a message needs it */
#define CALL (call[0] ? call : (snprintf(call, sizeof call, "doStep(t=%s, h=%s)", repr(t, r1, sizeof r1), \
                                         repr(h, r2, sizeof r2)), call))
    if (s->phase != STEPPING) {
        const char *when = s->phase == TERMINATED ? "after %sTerminate (call %sReset to start again)"
                                                  : "before %sExitInitializationMode";
        char w[160];
        snprintf(w, sizeof w, when, p->fmi, p->fmi);
        wf_log(p, WF_ERROR, "%s: not allowed %s; the instance is in phase '%s'", CALL, w, PHASE_NAMES[s->phase]);
        return WF_ERROR;
    }
    if (p->n_calls) {
        for (int k = 0; k < p->n_calls; k++)
            wf_log(p, WF_DISCARD, "%s discarded: an earlier call was refused: %s", CALL, p->calls[k]);
        p->n_calls = 0;
        return WF_DISCARD;
    }
    if (s->n_pending) {
        for (int k = 0; k < s->n_pending; k++) wf_log(p, WF_DISCARD, "doStep rejected: %s", s->pending[k].msg);
        return WF_DISCARD;
    }
    double micro = val(p, s->values, WK_MICRO_STEP, -1);
    double h_max = WF_MAX_STEP_MICRO_STEPS * micro;
    if (isfinite(h) && h > h_max) {
        wf_log(p, WF_DISCARD, "%s rejected: the largest communication step is %g s (%d micro-steps of %g s); split the "
               "step", CALL, h_max, WF_MAX_STEP_MICRO_STEPS, micro);
        return WF_DISCARD;
    }
    if (!s->model_ok && !build_model(p, why, sizeof why)) {
        wf_log(p, WF_DISCARD, "%s rejected: %s", CALL, why);
        return WF_DISCARD;
    }
    if (s->changed) { /* tunable parameters or offsets set since the last step (disturbances) */
        if (!effective_check(p, s->values, why, sizeof why)) {
            wf_log(p, WF_DISCARD, "%s rejected: %s", CALL, why);
            return WF_DISCARD;
        }
        tunables_from(p, s->values, 1, &s->hp);
        hydraulic_constants(p);
        s->changed = 0;
    }
    if (!model_step(p, t, h, why, sizeof why)) {
        wf_log(p, WF_DISCARD, "%s rejected: %s", CALL, why);
        return WF_DISCARD;
    }
    return WF_OK;
#undef CALL
}

/* ------------------------------------------------------------------------------------------------------ */
/* SHA-256 (FIPS 180-4)                                                                                   */
/* ------------------------------------------------------------------------------------------------------ */
static const uint32_t SHA_K[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5, 0xd807aa98,
    0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786,
    0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8,
    0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13,
    0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819,
    0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a,
    0x5b9cca4f, 0x682e6ff3, 0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
    0xc67178f2};

#define ROR(x, n) (((x) >> (n)) | ((x) << (32 - (n))))

static void sha_block(uint32_t H[8], const unsigned char *b) {
    uint32_t w[64];
    for (int t = 0; t < 16; t++)
        w[t] = (uint32_t)b[4 * t] << 24 | (uint32_t)b[4 * t + 1] << 16 | (uint32_t)b[4 * t + 2] << 8 | b[4 * t + 3];
    for (int t = 16; t < 64; t++) {
        uint32_t s0 = ROR(w[t - 15], 7) ^ ROR(w[t - 15], 18) ^ (w[t - 15] >> 3);
        uint32_t s1 = ROR(w[t - 2], 17) ^ ROR(w[t - 2], 19) ^ (w[t - 2] >> 10);
        w[t] = w[t - 16] + s0 + w[t - 7] + s1;
    }
    uint32_t a = H[0], bb = H[1], c = H[2], d = H[3], e = H[4], f = H[5], g = H[6], h = H[7];
    for (int t = 0; t < 64; t++) {
        uint32_t S1 = ROR(e, 6) ^ ROR(e, 11) ^ ROR(e, 25);
        uint32_t ch = (e & f) ^ (~e & g);
        uint32_t t1 = h + S1 + ch + SHA_K[t] + w[t];
        uint32_t S0 = ROR(a, 2) ^ ROR(a, 13) ^ ROR(a, 22);
        uint32_t mj = (a & bb) ^ (a & c) ^ (bb & c);
        uint32_t t2 = S0 + mj;
        h = g; g = f; f = e; e = d + t1; d = c; c = bb; bb = a; a = t1 + t2;
    }
    H[0] += a; H[1] += bb; H[2] += c; H[3] += d; H[4] += e; H[5] += f; H[6] += g; H[7] += h;
}

void wf_sha256(const unsigned char *data, size_t n, unsigned char digest[32]) {
    uint32_t H[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
    size_t k = 0;
    for (; k + 64 <= n; k += 64) sha_block(H, data + k);
    unsigned char last[128];
    size_t rest = n - k;
    memset(last, 0, sizeof last);
    if (rest) memcpy(last, data + k, rest);
    last[rest] = 0x80;
    size_t total = rest + 1 + 8 <= 64 ? 64 : 128;
    uint64_t bits = (uint64_t)n * 8;
    for (int q = 0; q < 8; q++) last[total - 1 - q] = (unsigned char)(bits >> (8 * q));
    sha_block(H, last);
    if (total == 128) sha_block(H, last + 64);
    for (int q = 0; q < 8; q++) {
        digest[4 * q] = (unsigned char)(H[q] >> 24);
        digest[4 * q + 1] = (unsigned char)(H[q] >> 16);
        digest[4 * q + 2] = (unsigned char)(H[q] >> 8);
        digest[4 * q + 3] = (unsigned char)H[q];
    }
}

/* ------------------------------------------------------------------------------------------------------ */
/* FMU state: header (magic, format version, payload length, SHA-256 of the payload), binary payload       */
/* ------------------------------------------------------------------------------------------------------ */
static const unsigned char STATE_MAGIC[8] = {'W', 'F', 'P', 'L', 'N', 'A', 'T', 0};
#define STATE_VERSION 1
#define HEADER 46

typedef struct {
    unsigned char *buf; /* NULL: only count */
    size_t len, cap;
} writer;

static void put(writer *w, const void *src, size_t n) {
    if (w->buf && w->len + n <= w->cap) memcpy(w->buf + w->len, src, n);
    w->len += n;
}
static void put_u8(writer *w, unsigned v) { unsigned char b = (unsigned char)v; put(w, &b, 1); }
static void put_u16(writer *w, unsigned v) { unsigned char b[2] = {(unsigned char)v, (unsigned char)(v >> 8)}; put(w, b, 2); }
static void put_u32(writer *w, uint32_t v) {
    unsigned char b[4];
    for (int q = 0; q < 4; q++) b[q] = (unsigned char)(v >> (8 * q));
    put(w, b, 4);
}
static void put_u64(writer *w, uint64_t v) {
    unsigned char b[8];
    for (int q = 0; q < 8; q++) b[q] = (unsigned char)(v >> (8 * q));
    put(w, b, 8);
}
static void put_f64(writer *w, double x) {
    uint64_t u;
    memcpy(&u, &x, 8);
    put_u64(w, u);
}

static void write_payload(const wf_plant *p, writer *w) {
    const persist *s = &p->s;
    put_u32(w, WF_N);
    put_u32(w, WF_NVARS);
    put_u64(w, WF_VARS_HASH);
    put_u8(w, (unsigned)s->phase);
    put_u8(w, (unsigned)s->setup_done);
    put_u8(w, (unsigned)s->model_ok);
    put_u8(w, (unsigned)s->changed);
    put_f64(w, s->t_start);
    for (int k = 0; k < WF_NVARS; k++) put_f64(w, s->values[k]);
    put_u32(w, (uint32_t)s->n_pending);
    for (int k = 0; k < s->n_pending; k++) {
        size_t L = strlen(s->pending[k].msg);
        put_u32(w, (uint32_t)(int32_t)s->pending[k].vr);
        put_u16(w, (unsigned)L);
        put(w, s->pending[k].msg, L);
    }
    if (!s->model_ok) return;
    for (int i = 0; i < WF_N; i++) put_f64(w, s->hp.k[i]);
    for (int i = 0; i < WF_N; i++) put_f64(w, s->hp.b[i]);
    put_f64(w, s->hp.H0);
    put_f64(w, s->hp.a);
    put_f64(w, s->hp.Q_bep);
    put_f64(w, s->hp.eta_max);
    put_f64(w, s->hp.p_supply);
    put_f64(w, s->hp.C0_max);
    put_f64(w, s->t_now);
    put_u64(w, (uint64_t)s->n);
    for (int i = 0; i < WF_N; i++)
        for (int j = 0; j < WF_N; j++)
            for (int r = 0; r < 3; r++) put_f64(w, s->x[i][j][r]);
    for (int i = 0; i < WF_N; i++)
        for (int j = 0; j < WF_N; j++) put_f64(w, s->U[i][j]);
    for (int i = 0; i < WF_N; i++) put_f64(w, s->cmd[i]);
    put_f64(w, s->beta0);
    for (int i = 0; i < WF_N; i++) {
        put_u32(w, (uint32_t)s->qlen[i]);
        for (int k = 0; k < s->qlen[i]; k++) {
            put_f64(w, s->queue[i][k].base);
            put_f64(w, s->queue[i][k].v);
        }
    }
    for (int i = 0; i < WF_N; i++)
        for (int j = 0; j < WF_N; j++) put_u32(w, (uint32_t)s->head[i][j]);
}

typedef struct {
    const unsigned char *b;
    size_t len, pos;
    int short_read;
} reader;

static int get(reader *r, void *dst, size_t n) {
    if (r->pos + n > r->len) { r->short_read = 1; memset(dst, 0, n); return 0; }
    memcpy(dst, r->b + r->pos, n);
    r->pos += n;
    return 1;
}
static unsigned get_u8(reader *r) { unsigned char b = 0; get(r, &b, 1); return b; }
static unsigned get_u16(reader *r) { unsigned char b[2]; get(r, b, 2); return (unsigned)b[0] | (unsigned)b[1] << 8; }
static uint32_t get_u32(reader *r) {
    unsigned char b[4];
    get(r, b, 4);
    return (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
}
static uint64_t get_u64(reader *r) {
    unsigned char b[8];
    get(r, b, 8);
    uint64_t v = 0;
    for (int q = 7; q >= 0; q--) v = v << 8 | b[q];
    return v;
}
static double get_f64(reader *r) {
    uint64_t u = get_u64(r);
    double x;
    memcpy(&x, &u, 8);
    return x;
}

/* Header checks in the order of fmu_plant.fmi.state.StateCodec.decode. */
static int check_header(const unsigned char *b, size_t n, char *why, size_t nwhy) {
    if (n < HEADER) {
        snprintf(why, nwhy, "%zu bytes is shorter than the %d-byte header of a state", n, HEADER);
        return 0;
    }
    if (memcmp(b, STATE_MAGIC, 8) != 0) {
        snprintf(why, nwhy, "the bytes do not start with b'WFPLNAT\\x00': not a state of this FMU");
        return 0;
    }
    unsigned version = (unsigned)b[8] | (unsigned)b[9] << 8;
    if (version != STATE_VERSION) {
        snprintf(why, nwhy, "unsupported state format version %u, this FMU reads %d", version, STATE_VERSION);
        return 0;
    }
    uint32_t length = (uint32_t)b[10] | (uint32_t)b[11] << 8 | (uint32_t)b[12] << 16 | (uint32_t)b[13] << 24;
    if (n - HEADER != length) {
        snprintf(why, nwhy, "truncated or padded: the header announces %u payload bytes, got %zu", (unsigned)length,
                 n - HEADER);
        return 0;
    }
    unsigned char digest[32];
    wf_sha256(b + HEADER, n - HEADER, digest);
    if (memcmp(digest, b + 14, 32) != 0) {
        snprintf(why, nwhy, "checksum mismatch: the state bytes are corrupted");
        return 0;
    }
    return 1;
}

static int fail(char *why, size_t n, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;
static int fail(char *why, size_t n, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(why, n, fmt, ap);
    va_end(ap);
    return 0;
}

static int finite_in(double x, double lo, double hi) { return isfinite(x) && x >= lo && x <= hi; }

/* Read and validate a whole payload into `d` (queues allocated there); nothing of the instance changes.
 * Uses the instance only for the variable table, the allocator and scratch for the derived step data. */
static int read_payload(wf_plant *p, const unsigned char *b, size_t n, persist *d, char *why, size_t nw) {
    reader r = {b, n, 0, 0};
    char msg[MSG];
    if (get_u32(&r) != WF_N || get_u32(&r) != WF_NVARS || get_u64(&r) != WF_VARS_HASH || r.short_read)
        return fail(why, nw, "the state belongs to another FMU (other layers or variables)");
    d->phase = (int)get_u8(&r);
    d->setup_done = (int)get_u8(&r);
    d->model_ok = (int)get_u8(&r);
    d->changed = (int)get_u8(&r);
    if (d->phase > TERMINATED) return fail(why, nw, "unknown phase %d", d->phase);
    if (d->setup_done > 1 || d->model_ok > 1 || d->changed > 1) return fail(why, nw, "flags must be 0 or 1");
    d->t_start = get_f64(&r);
    if (!isfinite(d->t_start)) return fail(why, nw, "t_start is not a finite number");
    for (int k = 0; k < WF_NVARS; k++) {
        double x = get_f64(&r);
        const wf_var *v = &WF_VARS[k];
        if (v->kind == WF_OUTPUT) { d->values[k] = 0.0; continue; }
        if (!isfinite(x)) return fail(why, nw, "values: %s is not a finite number", v->name);
        if (violation(v, v->name, x, msg, sizeof msg)) return fail(why, nw, "values: %s", msg);
        if (v->key == WK_BETA0 && x > 0.0 && x < WF_BETA0_MIN)
            return fail(why, nw, "values: beta0 must be 0 (closed) or >= %g, got %s", WF_BETA0_MIN, repr(x, msg, sizeof msg));
        d->values[k] = x;
    }
    uint32_t np = get_u32(&r);
    if (np > MAX_PENDING) return fail(why, nw, "pending: %u messages, at most %d", (unsigned)np, MAX_PENDING);
    d->n_pending = (int)np;
    for (uint32_t k = 0; k < np; k++) {
        int32_t vr = (int32_t)get_u32(&r);
        unsigned L = get_u16(&r);
        if (vr < -1 || vr >= WF_NVARS || L >= MSG) return fail(why, nw, "pending[%u] is not a message of this FMU", (unsigned)k);
        d->pending[k].vr = vr;
        get(&r, d->pending[k].msg, L);
        d->pending[k].msg[L] = 0;
    }
    if (r.short_read) return fail(why, nw, "the payload ends early");
    if (d->model_ok) {
        if (!cross_check(p, d->values, 0, msg, sizeof msg)) return fail(why, nw, "values: %s", msg);
        for (int i = 0; i < WF_N; i++) d->hp.k[i] = get_f64(&r);
        for (int i = 0; i < WF_N; i++) d->hp.b[i] = get_f64(&r);
        d->hp.H0 = get_f64(&r);
        d->hp.a = get_f64(&r);
        d->hp.Q_bep = get_f64(&r);
        d->hp.eta_max = get_f64(&r);
        d->hp.p_supply = get_f64(&r);
        d->hp.C0_max = get_f64(&r);
        { /* the model's tunables: each within its variable's range, and Pm above every b */
            double tv[WF_NVARS];
            memcpy(tv, d->values, sizeof tv);
            for (int i = 0; i < WF_N; i++) {
                tv[p->vr_of[WK_k][i]] = d->hp.k[i];
                tv[p->vr_of[WK_b][i]] = d->hp.b[i];
            }
            tv[p->vr_of[WK_H0][0]] = d->hp.H0;
            tv[p->vr_of[WK_pump_a][0]] = d->hp.a;
            tv[p->vr_of[WK_Q_bep][0]] = d->hp.Q_bep;
            tv[p->vr_of[WK_eta_max][0]] = d->hp.eta_max;
            tv[p->vr_of[WK_p_supply][0]] = d->hp.p_supply;
            tv[p->vr_of[WK_C0_max][0]] = d->hp.C0_max;
            for (int k = 0; k < WF_NVARS; k++) {
                const wf_var *v = &WF_VARS[k];
                if (v->kind == WF_PARAMETER && v->tunable &&
                    (!isfinite(tv[k]) || violation(v, v->name, tv[k], msg, sizeof msg)))
                    return fail(why, nw, "model: %s is not a valid value", v->name);
            }
            if (!cross_check(p, tv, 0, msg, sizeof msg)) return fail(why, nw, "model: %s", msg);
        }
        d->t_now = get_f64(&r);
        uint64_t nu = get_u64(&r);
        if (!isfinite(d->t_now)) return fail(why, nw, "t_now is not a finite number");
        if (nu > (uint64_t)4e15) return fail(why, nw, "n = %llu is out of range", (unsigned long long)nu);
        d->n = (int64_t)nu;
        double h = d->values[p->vr_of[WK_MICRO_STEP][0]];
        int64_t grid;
        double frac;
        double rel = (d->t_now - d->t_start) / h;
        if (!(isfinite(rel) && fabs(rel) < 4e15)) return fail(why, nw, "t_now is too far from t_start");
        grid_position(rel, &grid, &frac);
        if (grid != d->n)
            return fail(why, nw, "n = %lld does not match t_now (grid index %lld from t_start and h)", (long long)d->n,
                        (long long)grid);
        for (int i = 0; i < WF_N; i++)
            for (int j = 0; j < WF_N; j++)
                for (int q = 0; q < 3; q++) {
                    d->x[i][j][q] = get_f64(&r);
                    if (!finite_in(d->x[i][j][q], -X_MAX, X_MAX))
                        return fail(why, nw, "x[%d][%d][%d] is %s", i, j, q,
                                    repr(d->x[i][j][q], msg, sizeof msg));
                }
        for (int i = 0; i < WF_N; i++)
            for (int j = 0; j < WF_N; j++) {
                d->U[i][j] = get_f64(&r);
                if (!finite_in(d->U[i][j], 0.0, 1.0)) return fail(why, nw, "U[%d][%d] is outside [0, 1]", i, j);
            }
        for (int i = 0; i < WF_N; i++) {
            d->cmd[i] = get_f64(&r);
            if (!finite_in(d->cmd[i], 0.0, 1.0)) return fail(why, nw, "cmd[%d] is outside [0, 1]", i);
        }
        d->beta0 = get_f64(&r);
        if (!finite_in(d->beta0, 0.0, 1.0)) return fail(why, nw, "beta0 is outside [0, 1]");
        if (d->beta0 > 0.0 && d->beta0 < WF_BETA0_MIN)
            return fail(why, nw, "beta0 must be 0 (closed) or >= %g", WF_BETA0_MIN);
        /* every actuator state within what the actuator reaches from rest with openings in [0, 1]
         * (dynamics.reachable_stem_range: the lobes of Eq. 10's impulse response) */
        for (int i = 0; i < WF_N; i++) {
            double m = d->values[p->vr_of[WK_m][i]], mu = d->values[p->vr_of[WK_mu][i]];
            double eps = d->values[p->vr_of[WK_eps][i]];
            double wn = sqrt(eps / m), zeta = mu / (2.0 * sqrt(eps * m));
            double M = zeta < 1.0 ? exp(-3.14159265358979323846 * zeta / sqrt(1.0 - zeta * zeta)) : 0.0;
            double lo = M < 1.0 ? -M / (1.0 - M) : -INFINITY, hi = M < 1.0 ? 1.0 / (1.0 - M) : INFINITY;
            double v_max = M < 1.0 ? 2.0 * wn / (1.0 - M) : INFINITY;
            double tol = 1e-9 * (hi - lo > 1.0 ? hi - lo : 1.0);
            for (int j = 0; j < WF_N; j++) {
                for (int c = 0; c < 3; c += 2)
                    if (!(d->x[i][j][c] >= lo - tol && d->x[i][j][c] <= hi + tol))
                        return fail(why, nw, "x[%d][%d][%d] (%s of nozzle %d) = %s is outside [%.6g, %.6g], the range its "
                                    "actuator reaches with openings in [0, 1] (Eq. 10)", i, j, c,
                                    c ? "wave-lag state" : "stem position", i + 1,
                                    repr(d->x[i][j][c], msg, sizeof msg), lo, hi);
                if (!(fabs(d->x[i][j][1]) <= v_max * (1 + 1e-9) + 1e-12))
                    return fail(why, nw, "x[%d][%d][1] (stem speed of nozzle %d) = %s /s is beyond +-%.6g /s, the fastest "
                                "its actuator moves with openings in [0, 1] (Eq. 10)", i, j, i + 1,
                                repr(d->x[i][j][1], msg, sizeof msg), v_max);
            }
        }
        if (r.short_read) return fail(why, nw, "the payload ends early");
        /* the delay table of this state's parameters (the fixed ones are the instance's values) */
        double speed = d->values[p->vr_of[WK_v][0]];
        double tau_e = d->values[p->vr_of[WK_h_d][0]] / speed;
        double longest = 0.0;
        for (int i = 0; i < WF_N; i++) {
            double tc = d->values[p->vr_of[WK_tau_c][i]] + (WF_N - 1) * tau_e;
            longest = tc > longest ? tc : longest;
        }
        double horizon = (double)d->n + ceil(longest / h) + 2.0;
        for (int i = 0; i < WF_N; i++) {
            uint32_t L = get_u32(&r);
            if (r.short_read) return fail(why, nw, "the payload ends early");
            if (L > MAX_QUEUE || (size_t)L * 16 > r.len - r.pos)
                return fail(why, nw, "queue[%d]: %u commands do not fit the payload", i, (unsigned)L);
            d->qlen[i] = (int)L;
            d->qcap[i] = (int)L;
            d->queue[i] = NULL;
            if (L) {
                d->queue[i] = (wf_cmd *)p->alloc(p->env, L, sizeof(wf_cmd));
                if (!d->queue[i]) return fail(why, nw, "out of memory");
            }
            double last = -INFINITY;
            for (uint32_t k = 0; k < L; k++) {
                double base = get_f64(&r), v = get_f64(&r);
                if (!isfinite(base) || base < 0.0 || base > horizon || base < last)
                    return fail(why, nw, "queue[%d][%u]: command time %s is not in order within [0, %g]", i,
                                (unsigned)k, repr(base, msg, sizeof msg), horizon);
                if (!finite_in(v, 0.0, 1.0)) return fail(why, nw, "queue[%d][%u]: command outside [0, 1]", i, (unsigned)k);
                d->queue[i][k].base = base;
                d->queue[i][k].v = v;
                last = base;
            }
        }
        for (int i = 0; i < WF_N; i++)
            for (int j = 0; j < WF_N; j++) {
                uint32_t hd = get_u32(&r);
                if (hd > (uint32_t)d->qlen[i]) return fail(why, nw, "head[%d][%d] is beyond the queue", i, j);
                d->head[i][j] = (int)hd;
                /* the first pending switch must not lie before the grid point (a consistent state) */
                if ((int)hd < d->qlen[i]) {
                    int64_t K;
                    double th;
                    double relk = d->queue[i][hd].base + (d->values[p->vr_of[WK_tau_c][i]] +
                                                          (i > j ? i - j : j - i) * tau_e) / h;
                    grid_position(relk, &K, &th);
                    if (K < d->n) return fail(why, nw, "queue[%d]: a pending switch of channel %d lies before t_now", i, j);
                }
            }
    }
    if (r.short_read) return fail(why, nw, "the payload ends early");
    if (r.pos != r.len) return fail(why, nw, "%zu bytes after the end of the payload", r.len - r.pos);
    return 1;
}

static void free_persist_queues(wf_plant *p, persist *d) {
    for (int i = 0; i < WF_N; i++) {
        if (d->queue[i]) p->release(p->env, d->queue[i]);
        d->queue[i] = NULL;
    }
}

static wf_state *new_state(wf_plant *p, size_t size) {
    wf_state *st = (wf_state *)p->alloc(p->env, 1, sizeof(wf_state) + size);
    if (!st) return NULL;
    st->magic = STATE_OBJECT_MAGIC;
    st->size = size;
    return st;
}

wf_status wf_get_state(wf_plant *p, const char *call, wf_state **state) {
    if (!state) return wf_refuse(p, "%s: NULL state pointer", call);
    writer w = {NULL, 0, 0};
    write_payload(p, &w);
    size_t size = HEADER + w.len;
    wf_state *st = new_state(p, size);
    if (!st) {
        wf_log(p, WF_ERROR, "%s: out of memory", call);
        return WF_ERROR;
    }
    w.buf = st->bytes + HEADER;
    w.cap = w.len;
    w.len = 0;
    write_payload(p, &w);
    memcpy(st->bytes, STATE_MAGIC, 8);
    st->bytes[8] = STATE_VERSION & 0xff;
    st->bytes[9] = 0;
    uint32_t L = (uint32_t)w.len;
    for (int q = 0; q < 4; q++) st->bytes[10 + q] = (unsigned char)(L >> (8 * q));
    wf_sha256(st->bytes + HEADER, w.len, st->bytes + 14);
    if (*state && (*state)->magic == STATE_OBJECT_MAGIC) { /* a state handed out before: overwritten */
        (*state)->magic = 0;
        p->release(p->env, *state);
    }
    *state = st;
    return WF_OK;
}

static int valid_object(const wf_state *st) { return st && st->magic == STATE_OBJECT_MAGIC; }

wf_status wf_set_state(wf_plant *p, const char *call, const wf_state *state) {
    char why[MSG], msg[MSG + 96];
    persist *d = NULL;
    if (!valid_object(state)) {
        snprintf(msg, sizeof msg, "%s: state refused, the instance keeps its state: %s", call,
                 state ? "not a state of this FMU" : "NULL state (deserialisation failed?)");
        return reject(p, -1, msg);
    }
    if (!check_header(state->bytes, state->size, why, sizeof why)) goto refused;
    d = (persist *)p->alloc(p->env, 1, sizeof(persist));
    if (!d) { snprintf(why, sizeof why, "out of memory"); goto refused; }
    if (!read_payload(p, state->bytes + HEADER, state->size - HEADER, d, why, sizeof why)) goto refused;
    if (p->s.phase == STEPPING) { /* this instance's fixed parameters are set: a state of another plant is refused */
        for (int k = 0; k < WF_NVARS; k++) {
            const wf_var *v = &WF_VARS[k];
            if (v->kind == WF_PARAMETER && !v->tunable && d->values[k] != p->s.values[k]) {
                char r1[40], r2[40];
                snprintf(why, sizeof why, "the state was made with %s = %s, this plant has %s (a fixed parameter): a "
                         "state of another plant", v->name, repr(d->values[k], r1, sizeof r1),
                         repr(p->s.values[k], r2, sizeof r2));
                goto refused;
            }
        }
    }
    {
        /* apply: the state's variables and model; the derived data and caches from its parameters */
        persist *old = (persist *)p->alloc(p->env, 1, sizeof(persist));
        if (!old) { snprintf(why, sizeof why, "out of memory"); goto refused; }
        *old = p->s;
        p->s = *d;
        if (p->s.model_ok) {
            outputs o;
            int64_t grid;
            double frac;
            derived(p);
            hydraulic_constants(p);
            grid_position((p->s.t_now - p->s.t_start) / p->h, &grid, &frac);
            if (!advance(p, p->s.n, frac) || !evaluate(p, (const double(*)[WF_N][3])p->xo, p->s.beta0, &o)) {
                p->s = *old;
                if (p->s.model_ok) { derived(p); hydraulic_constants(p); }
                p->release(p->env, old);
                snprintf(why, sizeof why, "its outputs cannot be evaluated");
                goto refused;
            }
            p->out = o;
        }
        free_persist_queues(p, old);
        p->release(p->env, old);
        p->release(p->env, d);
        p->n_calls = 0;
        return WF_OK;
    }
refused:
    if (d) {
        free_persist_queues(p, d);
        p->release(p->env, d);
    }
    snprintf(msg, sizeof msg, "%s: state refused, the instance keeps its state: %s", call, why);
    return reject(p, -1, msg);
}

wf_status wf_free_state(wf_plant *p, const char *call, wf_state **state) {
    if (!state) return wf_refuse(p, "%s: NULL state pointer", call);
    if (!*state) return WF_OK;
    if (!valid_object(*state)) return wf_refuse(p, "%s: not a state of this FMU", call);
    (*state)->magic = 0;
    p->release(p->env, *state);
    *state = NULL;
    return WF_OK;
}

wf_status wf_state_size(wf_plant *p, const char *call, const wf_state *state, size_t *size) {
    if (!size) return wf_refuse(p, "%s: NULL size pointer", call);
    if (!valid_object(state)) return wf_refuse(p, "%s: not a state of this FMU", call);
    *size = state->size;
    return WF_OK;
}

wf_status wf_serialize(wf_plant *p, const char *call, const wf_state *state, unsigned char *out, size_t size) {
    if (!valid_object(state)) return wf_refuse(p, "%s: not a state of this FMU", call);
    if (!out) return wf_refuse(p, "%s: NULL buffer", call);
    if (size != state->size)
        return wf_refuse(p, "%s: the buffer has %zu bytes, the state needs %zu (see SerializedFMUstateSize)", call, size,
                         state->size);
    memcpy(out, state->bytes, size);
    return WF_OK;
}

wf_status wf_deserialize(wf_plant *p, const char *call, const unsigned char *bytes, size_t size, wf_state **state) {
    char why[MSG];
    if (!state) return wf_refuse(p, "%s: NULL state pointer", call);
    *state = NULL;
    if (!bytes && size) return wf_refuse(p, "%s: NULL bytes for a %zu-byte state", call, size);
    if (!check_header(bytes ? bytes : (const unsigned char *)"", size, why, sizeof why)) {
        wf_log(p, WF_ERROR, "%s: not a state of this FMU: %s", call, why);
        return WF_ERROR;
    }
    persist *d = (persist *)p->alloc(p->env, 1, sizeof(persist));
    if (!d) {
        wf_log(p, WF_ERROR, "%s: out of memory", call);
        return WF_ERROR;
    }
    int ok = read_payload(p, bytes + HEADER, size - HEADER, d, why, sizeof why);
    free_persist_queues(p, d);
    p->release(p->env, d);
    if (!ok) {
        wf_log(p, WF_ERROR, "%s: not a state of this FMU: %s", call, why);
        return WF_ERROR;
    }
    wf_state *st = new_state(p, size);
    if (!st) {
        wf_log(p, WF_ERROR, "%s: out of memory", call);
        return WF_ERROR;
    }
    memcpy(st->bytes, bytes, size);
    *state = st;
    return WF_OK;
}
