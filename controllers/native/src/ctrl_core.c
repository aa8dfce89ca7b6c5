/* The native controller FMU (see ctrl_core.h): the sampled-data semantics of controllers/fmu_slave.py and the
 * per-sample laws of controllers/pid.py and controllers/mpc.py, with the same floating-point operations in the
 * same order where they are elementwise (the PID: bit for bit); matrix-vector products are summed in index order
 * (numpy's BLAS may differ by rounding, about 1e-16 relative).
 *
 * The MPC's QP (controllers/mpc.py, _build_qp: the moves and one slack per soft-limit row, the hard rate and
 * opening rows, the soft rows, s >= 0) is the same QP; where the unconstrained optimum (Eq. 16b) violates no
 * row it is the QP's solution and is applied as it is, otherwise the QP is solved by DAQP (dual active set: the
 * exact solution of the optimal active set, where the Python path polishes OSQP's ADMM iterate to the same). */
#include "ctrl_core.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ctrl_model.h"
#if WC_HAS_MPC
#include "api.h"
#endif

#define MSG 512
#define TIME_TOL 1e-9
#define MAX_SAMPLES_PER_STEP 10000
#define QP_INF 1e30
#define STATE_MAGIC 0x57434e4154495645ull /* "WCNATIVE" */

enum { INSTANTIATED = 0, INITIALIZATION = 1, STEPPING = 2, TERMINATED = 3 };
static const char *const PHASE_NAMES[] = {"instantiated", "initialization", "stepping", "terminated"};

#define N WC_N

typedef struct {
    /* coefficients (controllers/pid.py, PID.__init__) */
    double kp[N], ti[N], td[N], nf[N], b[N], tt[N], ki[N], kt[N], ad[N], bd[N], umin[N], umax[N];
    int mode;
    /* state */
    double i[N], d[N], y_prev[N];
    /* info of the last sample */
    double o_p[N], o_i[N], o_d[N], o_v[N], o_sat[N];
} pid_run;

#if WC_HAS_MPC
#if WC_NM < WC_P
#error "the model horizon must be at least the prediction horizon (controllers/mpc.py checks it)"
#endif
/* The prediction of loop i over the model horizon is a ring: element j (y~(k + j), j = 0 .. Nm - 1) is at
 * pred[i * Nm + (head + j) % Nm]. The shift of Eq. 19 moves `head` one place on instead of copying Nm values per
 * loop; the free response is kept for the first P elements only (the QP, the soft rows and the planned outputs
 * read no other), and the prediction update writes the rest in the same pass. */
typedef struct {
    double pred[N * WC_NM], free_[N * WC_P], planned[N * WC_P];
    long long head; /* 0 .. Nm - 1 (no padding in the state) */
    double u_applied[N], u_before[N], u_m[N];
    double o_err[N], o_du_cf[N];
    double status, iters, fallback, active;
} mpc_run;
#endif

/* What an FMU state holds (and what a restore replaces): plain data, saved and compared byte for byte. */
typedef struct {
    int phase, setup_done, built, started;
    double t_start, t_now;
    long long k_next, samples;
    double values[WC_NVARS];
#if WC_HAS_PID
    pid_run pid;
#endif
#if WC_HAS_MPC
    mpc_run mpc;
#endif
#if WC_COMPOSITE
    double u_m[N], r_c[N], u_c[N];
#if WC_DECOUPLER == 2
    double x_dec[WC_NXD]; /* the state-feedback decoupler's model state x[k] (deviations, Eq. 20) */
#endif
#endif
} persist;

struct wc_state {
    uint64_t magic, vars_hash, size, checksum;
    persist s;
};

#if WC_HAS_MPC
/* work space of one sample (not part of the FMU state): on the heap with the instance, not on the stack */
typedef struct {
    double he[N]; /* h e of this sample's correction (Eq. 18), from the solve to the prediction update */
    double dev[N * WC_P], du_cf[WC_NU], du[WC_NU], l[WC_NCON], u[WC_NCON], f[WC_NX], x[WC_NX];
    double H[WC_NX * WC_NX], A[(WC_NCON > WC_NX ? WC_NCON - WC_NX : 1) * WC_NX], bl[WC_NCON], bu[WC_NCON], lam[WC_NCON];
    int sense[WC_NCON];
} scratch;
#endif

struct wc_ctrl {
    const char *fmi;
    wc_log_fn log;
    wc_alloc_fn alloc;
    wc_free_fn release;
    void *env;
    int logging;
    persist s;
#if WC_HAS_MPC
    scratch w;
#endif
};

/* ------------------------------------------------------------------------------------------------ */
/* logging                                                                                          */
/* ------------------------------------------------------------------------------------------------ */
static const char *category(wc_status st) {
    switch (st) {
    case WC_WARNING: return "logStatusWarning";
    case WC_DISCARD: return "logStatusDiscard";
    case WC_ERROR: return "logStatusError";
    case WC_FATAL: return "logStatusFatal";
    default: return "logAll";
    }
}

static void emit(wc_ctrl *c, wc_status st, const char *msg) {
    if (c->log && (c->logging || st >= WC_WARNING)) c->log(c->env, st, category(st), msg);
}

void wc_log(wc_ctrl *c, wc_status status, const char *fmt, ...) {
    char msg[MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    emit(c, status, msg);
}

wc_status wc_refuse(wc_ctrl *c, const char *fmt, ...) {
    char msg[MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    emit(c, WC_ERROR, msg);
    return WC_ERROR;
}

/* the shortest text that reads back as x (Python's repr of a float) */
static const char *repr(double x, char *buf, size_t n) {
    if (isnan(x)) return "nan";
    if (isinf(x)) return x > 0 ? "inf" : "-inf";
    for (int prec = 1; prec <= 17; prec++) {
        snprintf(buf, n, "%.*g", prec, x);
        if (strtod(buf, NULL) == x) break;
    }
    if (!strpbrk(buf, ".en")) {
        size_t len = strlen(buf);
        if (len + 2 < n) memcpy(buf + len, ".0", 3);
    }
    return buf;
}

/* ------------------------------------------------------------------------------------------------ */
/* life cycle                                                                                       */
/* ------------------------------------------------------------------------------------------------ */
static void reset_outputs(wc_ctrl *c);

static void defaults(persist *s) {
    memset(s, 0, sizeof *s);
    for (int k = 0; k < WC_NVARS; k++) s->values[k] = wc_vars[k].start;
}

wc_ctrl *wc_new(const char *fmi, wc_log_fn log, wc_alloc_fn alloc, wc_free_fn release, void *env) {
    wc_ctrl *c = (wc_ctrl *)alloc(env, 1, sizeof(wc_ctrl));
    if (!c) return NULL;
    c->fmi = fmi;
    c->log = log;
    c->alloc = alloc;
    c->release = release;
    c->env = env;
    defaults(&c->s);
    reset_outputs(c);
    return c;
}

void wc_free(wc_ctrl *c) {
    if (c) c->release(c->env, c);
}

void wc_set_logging(wc_ctrl *c, int on) { c->logging = on; }

wc_status wc_reset(wc_ctrl *c) {
    defaults(&c->s);
    reset_outputs(c);
    return WC_OK;
}

wc_status wc_setup(wc_ctrl *c, double start) {
    char r1[32];
    if (c->s.phase != INSTANTIATED)
        return wc_refuse(c, "setupExperiment: not allowed in phase '%s' (only before %sEnterInitializationMode); ignored",
                         PHASE_NAMES[c->s.phase], c->fmi);
    if (!isfinite(start)) return wc_refuse(c, "setupExperiment: start time must be finite, got %s; ignored", repr(start, r1, sizeof r1));
    c->s.setup_done = 1;
    c->s.t_start = start;
    c->s.t_now = start;
    return WC_OK;
}

wc_status wc_enter_initialization(wc_ctrl *c) {
    if (c->s.phase != INSTANTIATED)
        return wc_refuse(c, "enterInitializationMode: not allowed in phase '%s'; ignored", PHASE_NAMES[c->s.phase]);
    c->s.phase = INITIALIZATION;
    return WC_OK;
}

wc_status wc_terminate(wc_ctrl *c) {
    if (c->s.phase != STEPPING)
        return wc_refuse(c, "terminate: not allowed in phase '%s' (only after exitInitializationMode); ignored",
                         PHASE_NAMES[c->s.phase]);
    c->s.phase = TERMINATED;
    return WC_OK;
}

double wc_time(const wc_ctrl *c) { return c->s.t_now; }
long long wc_samples(const wc_ctrl *c) { return c->s.samples; }

/* ------------------------------------------------------------------------------------------------ */
/* the controllers                                                                                  */
/* ------------------------------------------------------------------------------------------------ */
static double clip(double x, double lo, double hi) { return fmin(fmax(x, lo), hi); }

#if WC_HAS_PID
/* PID.__init__: the coefficients of the discrete laws from the parameters; 0 or an error message */
static const char *pid_build(persist *s, char *why, size_t n) {
    pid_run *p = &s->pid;
    const double *v = s->values;
    int n_zero = 0;
    for (int i = 0; i < N; i++) n_zero += v[VR_PID_TT + i] == 0.0;
    if (n_zero != 0 && n_zero != N) {
        snprintf(why, n, "pid.tracking_time_s: give every loop a value > 0 s, or 0 in every loop (the automatic rule)");
        return why;
    }
    for (int i = 0; i < N; i++) {
        if (!(v[VR_PID_UMIN + i] < v[VR_PID_UMAX + i])) {
            char a[32], b[32];
            snprintf(why, n, "u_min must be < u_max for every loop, got pid.u_min[%d] = %s, pid.u_max[%d] = %s", i + 1,
                     repr(v[VR_PID_UMIN + i], a, sizeof a), i + 1, repr(v[VR_PID_UMAX + i], b, sizeof b));
            return why;
        }
    }
    const double te = WC_TE;
    for (int i = 0; i < N; i++) {
        p->umin[i] = v[VR_PID_UMIN + i];
        p->umax[i] = v[VR_PID_UMAX + i];
        p->kp[i] = v[VR_PID_KP + i] / 100.0;
        p->ti[i] = v[VR_PID_TI + i];
        p->td[i] = v[VR_PID_TD + i];
        p->nf[i] = v[VR_PID_NF + i];
        p->b[i] = v[VR_PID_B + i];
        if (n_zero) { /* Astrom & Hagglund (2006): Tt = sqrt(Ti Td) with derivative action, else Ti; at least te */
            double tt = p->td[i] > 0 ? sqrt(p->ti[i] * p->td[i]) : p->ti[i];
            p->tt[i] = fmax(tt, te);
        } else {
            p->tt[i] = v[VR_PID_TT + i];
        }
        p->ki[i] = p->kp[i] * te / p->ti[i];
        p->kt[i] = isfinite(p->ti[i]) ? te / p->tt[i] : 0.0;
        p->ad[i] = p->td[i] / (p->td[i] + p->nf[i] * te);
        p->bd[i] = p->kp[i] * p->td[i] * p->nf[i] / (p->td[i] + p->nf[i] * te);
    }
    p->mode = (int)v[VR_PID_AW];
    return NULL;
}

static void pid_reset(pid_run *p, const double *u0, const double *y0) {
    for (int i = 0; i < N; i++) {
        double u = clip(u0[i], p->umin[i], p->umax[i]);
        p->i[i] = u - p->kp[i] * (p->b[i] - 1.0) * y0[i];
        p->d[i] = 0.0;
        p->y_prev[i] = y0[i];
    }
}

static void pid_sample(pid_run *p, const double *y, const double *r, double *u_out) {
    for (int k = 0; k < N; k++) {
        double e = r[k] - y[k];
        double pp = p->kp[k] * (p->b[k] * r[k] - y[k]);
        double d = p->ad[k] * p->d[k] - p->bd[k] * (y[k] - p->y_prev[k]);
        double i = p->i[k];
        double v = i + pp + d;
        double u = fmin(fmax(v, p->umin[k]), p->umax[k]);
        if (p->mode == 0) {
            p->i[k] = i + p->ki[k] * e + p->kt[k] * (u - v);
        } else if (p->mode == 1) {
            int ok = (v >= p->umin[k] && v <= p->umax[k]) || (v > p->umax[k] && e < 0) || (v < p->umin[k] && e > 0);
            p->i[k] = i + (ok ? p->ki[k] * e : 0.0);
        } else {
            p->i[k] = i + p->ki[k] * e;
        }
        p->d[k] = d;
        p->y_prev[k] = y[k];
        p->o_p[k] = pp;
        p->o_i[k] = i;
        p->o_d[k] = d;
        p->o_v[k] = v;
        p->o_sat[k] = u != v ? 1.0 : 0.0;
        u_out[k] = u;
    }
}
#endif

#if WC_HAS_MPC
static void mpc_reset(mpc_run *m, const double *u0, const double *y0) {
    for (int i = 0; i < N; i++) {
        m->u_applied[i] = clip(u0[i], wc_mpc_umin[i], wc_mpc_umax[i]);
        m->u_before[i] = m->u_applied[i];
        m->u_m[i] = m->u_applied[i];
        for (int j = 0; j < WC_NM; j++) m->pred[i * WC_NM + j] = y0[i];
        for (int p = 0; p < WC_P; p++) m->free_[i * WC_P + p] = m->planned[i * WC_P + p] = y0[i];
    }
    m->head = 0;
    m->status = m->iters = m->fallback = m->active = 0.0;
}

/* DAQP on the QP of this sample (f, l, u in w): 1 and w->x if solved, else 0 (exit flag in *flag) */
static int qp_solve(scratch *w, int *flag, int *iters) {
    enum { NG = WC_NCON - WC_NX };
    static const int offset_slack = WC_NCON - WC_NSLACK;
    /* DAQP: the simple bounds of x first (the moves' rows, then the slacks' rows), then the general rows */
    for (int k = 0; k < WC_NU; k++) w->bl[k] = w->l[k], w->bu[k] = w->u[k];
    for (int k = 0; k < WC_NSLACK; k++) w->bl[WC_NU + k] = w->l[offset_slack + k], w->bu[WC_NU + k] = w->u[offset_slack + k];
    for (int k = 0; k < NG; k++) w->bl[WC_NX + k] = w->l[WC_NU + k], w->bu[WC_NX + k] = w->u[WC_NU + k];
    memset(w->sense, 0, sizeof w->sense);
    memcpy(w->H, wc_H, sizeof w->H); /* DAQP factorises in place */
    if (NG > 0) memcpy(w->A, wc_Ag, sizeof(double) * NG * WC_NX);
    DAQPProblem qp;
    memset(&qp, 0, sizeof qp);
    qp.n = WC_NX;
    qp.m = WC_NCON;
    qp.ms = WC_NX;
    qp.H = w->H;
    qp.f = w->f;
    qp.A = w->A;
    qp.bupper = w->bu;
    qp.blower = w->bl;
    qp.sense = w->sense;
    DAQPSettings settings;
    daqp_default_settings(&settings);
    settings.iter_limit = WC_MAX_ITER;
    DAQPResult res;
    memset(&res, 0, sizeof res);
    res.x = w->x;
    res.lam = w->lam;
    daqp_quadprog(&res, &qp, &settings);
    *flag = res.exitflag;
    *iters = res.iter;
    if (res.exitflag < 0) return 0;
    for (int k = 0; k < WC_NX; k++)
        if (!isfinite(w->x[k])) return 0;
    return 1;
}

/* out[t] = (out[t] + he) + (a[t] d[0] + a[Nm + t] d[1] + ... + a[(N - 1) Nm + t] d[N - 1]) for t < len, the sum
 * left to right: the same operations element by element, two elements at a time where the compiler has vector
 * types (SSE2, NEON: IEEE arithmetic lane by lane, the same numbers), one at a time otherwise */
static void update_run(double *out, const double *a, int len, double he, const double *d) {
    int t = 0;
#if defined(__GNUC__)
    typedef double v2d __attribute__((vector_size(16)));
    const v2d hv = {he, he};
    v2d dv[N];
    for (int jj = 0; jj < N; jj++) dv[jj] = (v2d){d[jj], d[jj]};
    for (; t + 2 <= len; t += 2) {
        v2d x, s, av;
        memcpy(&av, a + t, sizeof av);
        s = av * dv[0];
        for (int jj = 1; jj < N; jj++) {
            memcpy(&av, a + jj * WC_NM + t, sizeof av);
            s += av * dv[jj];
        }
        memcpy(&x, out + t, sizeof x);
        x = (x + hv) + s;
        memcpy(out + t, &x, sizeof x);
    }
#endif
    for (; t < len; t++) {
        double s = a[t] * d[0];
        for (int jj = 1; jj < N; jj++) s += a[jj * WC_NM + t] * d[jj];
        out[t] = (out[t] + he) + s;
    }
}

/* Eq. 16-18 of one sample: the free response, the moves (closed form or QP), the MPC's opening u_M (u_out) and
 * the planned outputs; the prediction moves on with the input applied in mpc_commit */
static void mpc_solve(wc_ctrl *c, mpc_run *m, const double *y, const double *r, double *u_out) {
    enum { NP = N * WC_P };
    scratch *w = &c->w;
    double e[N], *dev = w->dev, *du_cf = w->du_cf, *du = w->du;
    /* 1-2. error feedback (Eq. 18) and shift (Eq. 19): the free response y~(k + 1 + p) + h e (the last element
     * repeated), for the first P elements; the rest is written with the prediction update below */
    const int head = (int)m->head;
    double *he = w->he;
    for (int i = 0; i < N; i++) {
        const double *pred = m->pred + i * WC_NM;
        double *fr = m->free_ + i * WC_P;
        e[i] = y[i] - pred[head];
        he[i] = WC_NM > 1 ? wc_h[i] * e[i] : e[i];
        for (int p = 0; p < WC_P; p++) {
            int j = p + 1 < WC_NM ? p + 1 : WC_NM - 1;
            int slot = head + j < WC_NM ? head + j : head + j - WC_NM;
            fr[p] = pred[slot] + he[i];
        }
        for (int p = 0; p < WC_P; p++) dev[i * WC_P + p] = r[i] - fr[p];
    }
    /* 3. the closed form (Eq. 16b) */
    for (int a = 0; a < WC_NU; a++) {
        double s = 0.0;
        for (int b = 0; b < NP; b++) s += wc_K[a * NP + b] * dev[b];
        du_cf[a] = s;
    }
    int status = 0, iters = 0, ok = 1, active = 0;
    if (WC_MPC_CLOSED) {
        memcpy(du, du_cf, sizeof w->du);
    } else {
        double *l = w->l, *u = w->u, lo_u[N], hi_u[N];
        for (int i = 0; i < N; i++) lo_u[i] = wc_mpc_umin[i] - m->u_applied[i], hi_u[i] = wc_mpc_umax[i] - m->u_applied[i];
        for (int a = 0; a < WC_NU; a++) {
            double lo = -wc_du_rep[a], hi = wc_du_rep[a];
            if (a % WC_M == 0) lo = fmax(lo, lo_u[a / WC_M]), hi = fmin(hi, hi_u[a / WC_M]);
            l[a] = fmin(lo, hi); /* an input applied outside its limits: move back as far as allowed */
            u[a] = hi;
        }
        for (int k = 0; k < WC_NLATER; k++) l[WC_NU + k] = lo_u[wc_later_loops[k]], u[WC_NU + k] = hi_u[wc_later_loops[k]];
        for (int k = 0; k < WC_NSOFT; k++) {
            int row = WC_NU + WC_NLATER + k, idx = wc_soft_index[k], kind = wc_soft_kind[k];
            double b;
            if (kind <= 1) {
                int i = idx / WC_P, p = idx % WC_P;
                b = (kind == 0 ? wc_ymin[i] : wc_ymax[i]) - m->free_[i * WC_P + p];
            } else {
                double sum = 0.0;
                for (int i = 0; i < N; i++) sum += m->free_[i * WC_P + idx];
                b = (kind == 2 ? WC_QMIN : WC_QMAX) - sum;
            }
            if (kind == 0 || kind == 2) l[row] = b, u[row] = QP_INF;
            else l[row] = -QP_INF, u[row] = b;
        }
        for (int k = WC_NCON - WC_NSLACK; k < WC_NCON; k++) l[k] = 0.0, u[k] = QP_INF;
        for (int k = 0; k < WC_NCON; k++) l[k] = fmax(l[k], -QP_INF), u[k] = fmin(u[k], QP_INF);
        for (int k = 0; k < WC_NCON && !active; k++) {
            double ax = 0.0;
            for (int a = 0; a < WC_NU; a++) ax += wc_Acon_du[k * WC_NU + a] * du_cf[a];
            active = ax < l[k] - 1e-12 || ax > u[k] + 1e-12;
        }
        if (!active) { /* the unconstrained optimum satisfies every row: it is the QP's solution */
            memcpy(du, du_cf, sizeof w->du);
            status = 1;
        } else {
            double *f = w->f, *x = w->x;
            for (int a = 0; a < WC_NX; a++) {
                double s = 0.0;
                if (a < WC_NU)
                    for (int b = 0; b < NP; b++) s += wc_AtQ[a * NP + b] * dev[b];
                f[a] = -2.0 * s;
            }
            int flag = 0;
            ok = qp_solve(w, &flag, &iters);
            status = ok ? 1 : flag;
            if (ok) {
                memcpy(du, x, sizeof w->du);
            } else { /* the safe move: the closed form clipped into the bounds of every move */
                for (int a = 0; a < WC_NU; a++) du[a] = clip(du_cf[a], l[a], u[a]);
                wc_log(c, WC_WARNING, "doStep: sample %lld: the QP was not solved (DAQP exit flag %d); the safe move was applied",
                       c->s.samples + 1, flag);
            }
        }
    }
    /* the first moves and the planned outputs */
    for (int i = 0; i < N; i++) {
        m->u_m[i] = clip(m->u_applied[i] + du[i * WC_M], wc_mpc_umin[i], wc_mpc_umax[i]);
        m->o_du_cf[i] = du_cf[i * WC_M];
        m->o_err[i] = e[i];
        u_out[i] = m->u_m[i];
    }
    for (int q = 0; q < NP; q++) {
        double s = 0.0;
        for (int a = 0; a < WC_NU; a++) s += wc_A[q * WC_NU + a] * du[a];
        m->planned[q] = m->free_[q] + s;
    }
    m->status = status;
    m->iters = iters;
    m->fallback = ok ? 0.0 : 1.0;
    m->active = active ? 1.0 : 0.0;
}

/* The prediction update of Eq. 19 with the input applied at this sample, u_app (MPC._commit: the MPC's own u_M,
 * or what the structure applied instead, MPC.observe_applied) */
static void mpc_commit(wc_ctrl *c, mpc_run *m, const double *u_app) {
    const int head = (int)m->head;
    const double *he = c->w.he;
    double dua[N];
    for (int i = 0; i < N; i++) dua[i] = u_app[i] - m->u_applied[i];
    /* the shift and the update in one pass over each ring: the new element j, (y~(k + 1 + j) + h e) + a_N,j du
     * (the same operations in the same order as free, then pred = free + a_N du), goes to the slot of the old
     * element j + 1; the new last element (the old last one, repeated) to the slot of the old first one */
    const int next = head + 1 < WC_NM ? head + 1 : 0;
    for (int i = 0; i < N; i++) {
        double *pred = m->pred + i * WC_NM;
        const double *a = wc_aN_cols + i * N * WC_NM;
        const double last = pred[head > 0 ? head - 1 : WC_NM - 1];
        /* the old elements 1 .. Nm - 1 sit in the slots next .. Nm - 1 and then 0 .. head - 1 */
        int lo[2] = {next, 0}, hi[2] = {next > 0 ? WC_NM : 0, head};
        int j0 = 0;
        for (int seg = 0; seg < 2; seg++) {
            update_run(pred + lo[seg], a + j0, hi[seg] - lo[seg], he[i], dua);
            j0 += hi[seg] - lo[seg];
        }
        pred[head] = last;
        update_run(pred + head, a + WC_NM - 1, 1, he[i], dua);
    }
    m->head = next;
    memcpy(m->u_before, m->u_applied, sizeof m->u_before);
    memcpy(m->u_applied, u_app, sizeof m->u_applied);
}

#if !WC_COMPOSITE || WC_STRUCTURE <= 1
static void mpc_sample(wc_ctrl *c, mpc_run *m, const double *y, const double *r, double *u_out) {
    mpc_solve(c, m, y, r, u_out);
    mpc_commit(c, m, m->u_m);
}
#endif
#endif

/* u = u_start clipped to the opening limits (once the controller is built), every other output 0 */
static void reset_outputs(wc_ctrl *c) {
    persist *s = &c->s;
    for (int k = 0; k < WC_NVARS; k++)
        if (wc_vars[k].causality == WC_OUTPUT) s->values[k] = 0.0;
    for (int i = 0; i < N; i++) {
        double u = s->values[VR_U_START + i];
#if WC_COMPOSITE
        if (s->built) u = clip(u, wc_umin[i], wc_umax[i]);
#elif WC_HAS_PID
        if (s->built) u = clip(u, s->pid.umin[i], s->pid.umax[i]);
#elif WC_HAS_MPC
        if (s->built) u = clip(u, wc_mpc_umin[i], wc_mpc_umax[i]);
#endif
        s->values[VR_U + i] = u;
    }
}

static void write_outputs(persist *s, const double *u) {
    double *v = s->values;
    for (int i = 0; i < N; i++) {
        v[VR_U + i] = u[i];
#if WC_COMPOSITE
        v[VR_O_UM + i] = WC_STRUCTURE == 2 ? 0.0 : s->u_m[i]; /* the planned-output cascade reports no u_m */
        v[VR_O_RC + i] = s->r_c[i];
        v[VR_O_UC + i] = s->u_c[i];
#endif
#if WC_HAS_PID
        v[VR_O_PID_P + i] = s->pid.o_p[i];
        v[VR_O_PID_I + i] = s->pid.o_i[i];
        v[VR_O_PID_D + i] = s->pid.o_d[i];
        v[VR_O_PID_V + i] = s->pid.o_v[i];
        v[VR_O_PID_SAT + i] = s->pid.o_sat[i];
#endif
#if WC_HAS_MPC
        v[VR_O_MPC_UM + i] = s->mpc.u_m[i];
        v[VR_O_MPC_ERR + i] = s->mpc.o_err[i];
        v[VR_O_MPC_YNEXT + i] = s->mpc.planned[i * WC_P];
        v[VR_O_MPC_YEND + i] = s->mpc.planned[i * WC_P + WC_P - 1];
        v[VR_O_MPC_DUCF + i] = s->mpc.o_du_cf[i];
#endif
    }
#if WC_HAS_MPC
    v[VR_O_MPC_STATUS] = s->mpc.status;
    v[VR_O_MPC_ITER] = s->mpc.iters;
    v[VR_O_MPC_FALLBACK] = s->mpc.fallback;
    v[VR_O_MPC_ACTIVE] = s->mpc.active;
#endif
    v[VR_SAMPLES] = (double)s->samples;
}

#if WC_COMPOSITE
/* out = a + M (x - b), M an N x N matrix (row major), summed in index order */
static void affine(double *out, const double *a, const double *M, const double *x, const double *b) {
    double d[N];
    for (int j = 0; j < N; j++) d[j] = x[j] - b[j];
    for (int i = 0; i < N; i++) {
        double sum = 0.0;
        for (int j = 0; j < N; j++) sum += M[i * N + j] * d[j];
        out[i] = a[i] + sum;
    }
}

/* the decoupler (Eq. 20): virtual openings v -> nozzle openings u_c = u_bar + D (v - u_bar) [- K x], not clipped */
static void decouple(const persist *s, const double *v, double *u_c) {
#if WC_DECOUPLER == 0
    (void)s;
    memcpy(u_c, v, N * sizeof *u_c);
#else
    affine(u_c, wc_beta_bar, wc_D, v, wc_beta_bar);
#if WC_DECOUPLER == 2
    for (int i = 0; i < N; i++) { /* StateFeedbackDecoupler.apply: (u_bar + M (v - u_bar)) - K x */
        double sum = 0.0;
        for (int j = 0; j < WC_NXD; j++) sum += wc_sf_K[i * WC_NXD + j] * s->x_dec[j];
        u_c[i] = u_c[i] - sum;
    }
#else
    (void)s;
#endif
#endif
}

/* StateFeedbackDecoupler.advance: the model state moves on with the openings applied, x = A x + B (u - u_bar) */
static void decoupler_advance(persist *s, const double *u) {
#if WC_DECOUPLER == 2
    double x[WC_NXD], du[N];
    for (int j = 0; j < N; j++) du[j] = u[j] - wc_beta_bar[j];
    for (int i = 0; i < WC_NXD; i++) {
        double ax = 0.0, bu = 0.0;
        for (int j = 0; j < WC_NXD; j++) ax += wc_sf_A[i * WC_NXD + j] * s->x_dec[j];
        for (int j = 0; j < N; j++) bu += wc_sf_B[i * N + j] * du[j];
        x[i] = ax + bu;
    }
    memcpy(s->x_dec, x, sizeof x);
#else
    (void)s;
    (void)u;
#endif
}

/* the PID bumplessly at the applied openings u0 (through the decoupler's inverse), and the state-feedback
 * decoupler's model state at the steady state of u0 (StateFeedbackDecoupler.reset: x = X (u0 - u_bar)) */
static void inner_reset(persist *s, const double *u0, const double *y0) {
    double v0[N];
    if (WC_DECOUPLER) {
        affine(v0, wc_beta_bar, wc_D_inv, u0, wc_beta_bar);
        for (int i = 0; i < N; i++) v0[i] = clip(v0[i], s->pid.umin[i], s->pid.umax[i]);
    } else {
        memcpy(v0, u0, sizeof v0);
    }
    pid_reset(&s->pid, v0, y0);
#if WC_DECOUPLER == 2
    for (int i = 0; i < WC_NXD; i++) {
        double sum = 0.0;
        for (int j = 0; j < N; j++) sum += wc_sf_X[i * N + j] * (u0[j] - wc_beta_bar[j]);
        s->x_dec[i] = sum;
    }
#endif
}

/* PaperCascade._start (structures "paper" and "literal"): the MPC at u_M0 = clip((1 - w) u0 + w m0) (m0 the
 * virtual opening of y0); PlannedOutputCascade.reset ("planned_output", "blend"): the MPC at u0 */
static void composite_reset(persist *s, const double *u0_in, const double *y0) {
    double u0[N], m0[N], um0[N];
    for (int i = 0; i < N; i++) u0[i] = clip(u0_in[i], wc_umin[i], wc_umax[i]);
    if (WC_STRUCTURE <= 1) {
        affine(m0, wc_beta_bar, wc_S_inv, y0, wc_q_bar);
        for (int i = 0; i < N; i++) {
            m0[i] = clip(m0[i], wc_umin[i], wc_umax[i]);
            um0[i] = clip((1.0 - wc_w[i]) * u0[i] + wc_w[i] * m0[i], wc_umin[i], wc_umax[i]);
        }
        mpc_reset(&s->mpc, um0, y0);
    } else {
        mpc_reset(&s->mpc, u0, y0);
    }
    inner_reset(s, u0, y0);
}

/* one sample of the cascade or the fusion, by structure:
 * paper (PaperCascade._branches, PaperFusion.step, Eq. 22): MPC -> u_M -> r_c -> PID -> decoupler -> blend;
 * literal (LiteralFusion.step, Eq. 23b as printed): the PID fed q_bar + w (y - q_bar), the direct branch
 *   u_M - S^-1 w (y - q_bar);
 * planned_output (PlannedOutputCascade.step): the plant MPC's planned flow y~(k + n | k) the inner set-point, the
 *   MPC's prediction moved on with the cascade's opening;
 * blend (BlendFusion.step): u = w u_c + (1 - w) u_M, the MPC's prediction moved on with the blend. */
static void composite_sample(wc_ctrl *c, persist *s, const double *y, const double *r, double *u) {
    double v[N];
#if WC_STRUCTURE <= 1
    double yp[N], dy[N];
    mpc_sample(c, &s->mpc, y, r, s->u_m);
    affine(s->r_c, wc_q_bar, wc_S, s->u_m, wc_beta_bar);
    for (int i = 0; i < N; i++) {
        dy[i] = y[i] - wc_q_bar[i];
        yp[i] = WC_STRUCTURE == 1 ? wc_q_bar[i] + wc_w[i] * dy[i] : y[i];
    }
    pid_sample(&s->pid, yp, s->r_c, v);
    decouple(s, v, s->u_c);
    for (int i = 0; i < N; i++) s->u_c[i] = clip(s->u_c[i], wc_umin[i], wc_umax[i]);
    for (int i = 0; i < N; i++) {
        double ud = s->u_m[i];
        if (WC_STRUCTURE == 1) {
            double sum = 0.0;
            for (int j = 0; j < N; j++) sum += wc_S_inv_w[i * N + j] * dy[j];
            ud = s->u_m[i] - sum;
        }
        u[i] = clip((1.0 - wc_w[i]) * ud + wc_w[i] * s->u_c[i], wc_umin[i], wc_umax[i]);
    }
    decoupler_advance(s, u);
#else
    mpc_solve(c, &s->mpc, y, r, s->u_m);
    for (int i = 0; i < N; i++) s->r_c[i] = s->mpc.planned[i * WC_P + WC_REF_INDEX];
    pid_sample(&s->pid, y, s->r_c, v);
    decouple(s, v, s->u_c);
    for (int i = 0; i < N; i++) s->u_c[i] = clip(s->u_c[i], wc_umin[i], wc_umax[i]);
    for (int i = 0; i < N; i++)
        u[i] = WC_STRUCTURE == 3 ? clip(wc_w[i] * s->u_c[i] + (1.0 - wc_w[i]) * s->u_m[i], wc_umin[i], wc_umax[i]) : s->u_c[i];
    mpc_commit(c, &s->mpc, u); /* MPC.observe_applied: the prediction corrected with the input applied */
    decoupler_advance(s, u);    /* nothing: these structures take the static or no decoupler only */
#endif
}
#endif

static void start_controller(wc_ctrl *c) {
    persist *s = &c->s;
    const double *u0 = s->values + VR_U_START, *y0 = s->values + VR_Y;
#if WC_COMPOSITE
    composite_reset(s, u0, y0);
#elif WC_HAS_PID
    pid_reset(&s->pid, u0, y0);
#elif WC_HAS_MPC
    mpc_reset(&s->mpc, u0, y0);
#endif
    s->started = 1;
    reset_outputs(c);
}

wc_status wc_exit_initialization(wc_ctrl *c) {
    persist *s = &c->s;
    if (s->phase != INITIALIZATION)
        return wc_refuse(c, "exitInitializationMode: not allowed in phase '%s'; ignored", PHASE_NAMES[s->phase]);
    s->t_now = s->t_start;
    s->k_next = 0;
    s->samples = 0;
    s->built = 0;
    s->started = 0;
#if WC_HAS_PID
    char why[MSG];
    if (pid_build(s, why, sizeof why)) {
        s->phase = STEPPING;
        reset_outputs(c);
        return wc_refuse(c, "exitInitializationMode: the %s controller cannot be built: %s", WC_KIND, why);
    }
#endif
    s->built = 1;
    s->phase = STEPPING;
    start_controller(c);
    return WC_OK;
}

static int close_to(double a, double b, double tol) {
    double d = fabs(a - b), m = fmax(fabs(a), fabs(b));
    return d <= fmax(1e-12 * m, tol);
}

wc_status wc_do_step(wc_ctrl *c, double t, double h) {
    persist *s = &c->s;
    char r1[32], r2[32];
    if (s->phase != STEPPING)
        return wc_refuse(c, "doStep: not allowed in phase '%s' (only after exitInitializationMode); ignored", PHASE_NAMES[s->phase]);
    const double te = WC_TE, tol = TIME_TOL * WC_TE;
    if (!(isfinite(h) && h > 0)) {
        wc_log(c, WC_DISCARD, "doStep rejected: step size must be a finite number > 0 s, got %s", repr(h, r1, sizeof r1));
        return WC_DISCARD;
    }
    if (!isfinite(t) || !close_to(t, s->t_now, tol)) {
        wc_log(c, WC_DISCARD, "doStep rejected: communication point t = %s s does not continue the previous step, which ended "
               "at %s s (restore a saved state to go back in time)", repr(t, r1, sizeof r1), repr(s->t_now, r2, sizeof r2));
        return WC_DISCARD;
    }
    if (!s->built) {
        wc_log(c, WC_DISCARD, "doStep rejected: the controller is not built (see the exitInitializationMode message)");
        return WC_DISCARD;
    }
    const double shift = s->values[VR_SAMPLE_TOL] * te, end = t + h - tol;
    long long k_end = s->k_next;
    while (s->t_start + (double)k_end * te + shift < end) {
        k_end++;
        if (k_end - s->k_next > MAX_SAMPLES_PER_STEP) {
            wc_log(c, WC_DISCARD, "doStep rejected: it would run more than %d control samples of te = %g s; split the step",
                   MAX_SAMPLES_PER_STEP, te);
            return WC_DISCARD;
        }
    }
    if (k_end == s->k_next) {
        s->t_now = t + h;
        return WC_OK;
    }
    if (!s->started) start_controller(c);
    double y[N], r[N], u[N];
    memcpy(y, s->values + VR_Y, sizeof y);
    memcpy(r, s->values + VR_R, sizeof r);
    for (long long k = s->k_next; k < k_end; k++) {
#if WC_COMPOSITE
        composite_sample(c, s, y, r, u);
#elif WC_HAS_PID
        pid_sample(&s->pid, y, r, u);
#elif WC_HAS_MPC
        mpc_sample(c, &s->mpc, y, r, u);
#endif
        s->samples++;
    }
    write_outputs(s, u);
    s->k_next = k_end;
    s->t_now = t + h;
    return WC_OK;
}

int wc_is_stepping(const wc_ctrl *c) { return c->s.phase == STEPPING; }

/* Scheduled Execution: one control sample at the clock tick t, with the inputs present now */
wc_status wc_activate(wc_ctrl *c, double t) {
    persist *s = &c->s;
    char r1[32], r2[32];
    if (s->phase != STEPPING)
        return wc_refuse(c, "activateModelPartition: not allowed in phase '%s' (only after exitInitializationMode)", PHASE_NAMES[s->phase]);
    if (!isfinite(t) || (s->samples > 0 && !(t > s->t_now - TIME_TOL * WC_TE)) || t < s->t_start - TIME_TOL * WC_TE)
        return wc_refuse(c, "activateModelPartition: activation time %s s does not follow the last one, %s s", repr(t, r1, sizeof r1),
                         repr(s->t_now, r2, sizeof r2));
    if (!s->built) return wc_refuse(c, "activateModelPartition: the controller is not built (see the exitInitializationMode message)");
    if (!s->started) start_controller(c);
    double y[N], r[N], u[N];
    memcpy(y, s->values + VR_Y, sizeof y);
    memcpy(r, s->values + VR_R, sizeof r);
#if WC_COMPOSITE
    composite_sample(c, s, y, r, u);
#elif WC_HAS_PID
    pid_sample(&s->pid, y, r, u);
#elif WC_HAS_MPC
    mpc_sample(c, &s->mpc, y, r, u);
#endif
    s->samples++;
    s->k_next++;
    s->t_now = t;
    write_outputs(s, u);
    return WC_OK;
}

/* ------------------------------------------------------------------------------------------------ */
/* variables                                                                                        */
/* ------------------------------------------------------------------------------------------------ */
static const char *check_vrs(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, int type, char *why, size_t nw) {
    (void)c;
    if (n > 0 && !vr) {
        snprintf(why, nw, "%s: NULL value references for %zu values", call, n);
        return why;
    }
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= WC_NVARS) {
            snprintf(why, nw, "%s: unknown value reference %u (this FMU has 0..%d)", call, (unsigned)vr[k], WC_NVARS - 1);
            return why;
        }
        if (wc_vars[vr[k]].type != type) {
            snprintf(why, nw, "%s: %s (value reference %u) is %s, not %s", call, wc_vars[vr[k]].name, (unsigned)vr[k],
                     wc_vars[vr[k]].type == WC_REAL ? "Real" : "Integer", type == WC_REAL ? "Real" : "Integer");
            return why;
        }
    }
    return NULL;
}

static wc_status get_values(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, int type, double *out) {
    char why[MSG];
    if (check_vrs(c, call, vr, n, type, why, sizeof why)) return wc_refuse(c, "%s", why);
    for (size_t k = 0; k < n; k++) out[k] = wc_vars[vr[k]].causality == WC_CALCULATED ? WC_TE : c->s.values[vr[k]];
    return WC_OK;
}

wc_status wc_get_real(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, double *value) {
    if (n > 0 && !value) return wc_refuse(c, "%s: NULL value array for %zu values", call, n);
    return get_values(c, call, vr, n, WC_REAL, value);
}

wc_status wc_get_int(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, int32_t *value) {
    if (n > 0 && !value) return wc_refuse(c, "%s: NULL value array for %zu values", call, n);
    char why[MSG];
    if (check_vrs(c, call, vr, n, WC_INTEGER, why, sizeof why)) return wc_refuse(c, "%s", why);
    for (size_t k = 0; k < n; k++) value[k] = (int32_t)c->s.values[vr[k]];
    return WC_OK;
}

/* 0 if `x` may be given to variable `k` now, else the reason (value not applied) */
static const char *refusal(wc_ctrl *c, uint32_t k, double x, char *why, size_t nw) {
    const wc_var *v = &wc_vars[k];
    const persist *s = &c->s;
    char a[32], b[32];
    if (v->causality == WC_OUTPUT || v->causality == WC_CALCULATED) {
        snprintf(why, nw, "%s: %s cannot be set; value not applied", v->name,
                 v->causality == WC_OUTPUT ? "an output" : "calculated from the design model,");
        return why;
    }
    if (s->phase == TERMINATED) {
        snprintf(why, nw, "%s: cannot be set after terminate; value not applied", v->name);
        return why;
    }
    int inf_ok = v->has_range && ((x == INFINITY && v->hi == INFINITY) || (x == -INFINITY && v->lo == -INFINITY));
    if (isnan(x) || (isinf(x) && !inf_ok)) {
        snprintf(why, nw, "%s: expected a finite value, got %s; value not applied", v->name, repr(x, a, sizeof a));
        return why;
    }
    if (v->has_range) {
        int ok_lo = v->lo_open ? x > v->lo : x >= v->lo;
        int ok_hi = v->hi_open ? x < v->hi : x <= v->hi;
        if (!(ok_lo && ok_hi)) {
            char lo[32], hi[32];
            snprintf(lo, sizeof lo, "%s", v->lo == -INFINITY ? "-INF" : (snprintf(a, sizeof a, "%g", v->lo), a));
            snprintf(hi, sizeof hi, "%s", v->hi == INFINITY ? "INF" : (snprintf(b, sizeof b, "%g", v->hi), b));
            int unit = v->unit[0] && strcmp(v->unit, "1") != 0;
            snprintf(why, nw, "%s: must be in %s%s, %s%s%s%s, got %s; value not applied", v->name, v->lo_open ? "(" : "[", lo,
                     hi, v->hi_open ? ")" : "]", unit ? " " : "", unit ? v->unit : "", repr(x, a, sizeof a));
            return why;
        }
    }
    if (v->causality == WC_PARAMETER) {
        if (s->phase == STEPPING && x != s->values[k]) {
            snprintf(why, nw, "%s: fixed parameter cannot change after initialisation (is %s, got %s); value not applied",
                     v->name, repr(s->values[k], a, sizeof a), repr(x, b, sizeof b));
            return why;
        }
        if (v->build_fixed && x != v->start) {
            snprintf(why, nw, "%s: fixed at build time of this native FMU (the design is computed by the build; rebuild "
                     "it with the new value): is %s, got %s; value not applied", v->name, repr(v->start, a, sizeof a),
                     repr(x, b, sizeof b));
            return why;
        }
    }
    return NULL;
}

static wc_status set_values(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, int type, const double *x) {
    char why[MSG];
    if (check_vrs(c, call, vr, n, type, why, sizeof why)) return wc_refuse(c, "%s", why);
    wc_status st = WC_OK;
    int params = 0;
    for (size_t k = 0; k < n; k++) {
        if (refusal(c, vr[k], x[k], why, sizeof why)) {
            wc_refuse(c, "%s", why);
            st = WC_ERROR;
            continue;
        }
        c->s.values[vr[k]] = x[k];
        params |= wc_vars[vr[k]].causality == WC_PARAMETER;
    }
    if (params && c->s.phase != STEPPING) reset_outputs(c);
    return st;
}

wc_status wc_set_real(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, const double *value) {
    if (n > 0 && !value) return wc_refuse(c, "%s: NULL value array for %zu values", call, n);
    return set_values(c, call, vr, n, WC_REAL, value);
}

wc_status wc_set_int(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, const int32_t *value) {
    if (n > 0 && !value) return wc_refuse(c, "%s: NULL value array for %zu values", call, n);
    char why[MSG];
    if (check_vrs(c, call, vr, n, WC_INTEGER, why, sizeof why)) return wc_refuse(c, "%s", why);
    wc_status st = WC_OK;
    for (size_t k = 0; k < n; k++) {
        double x = (double)value[k];
        wc_status one = set_values(c, call, vr + k, 1, WC_INTEGER, &x);
        if (one != WC_OK) st = one;
    }
    return st;
}

wc_status wc_wrong_type(wc_ctrl *c, const char *call, const char *type, const uint32_t *vr, size_t n) {
    if (n == 0) return WC_OK;
    if (!vr) return wc_refuse(c, "%s: NULL value references for %zu values", call, n);
    return wc_refuse(c, "%s: this FMU has no %s variables (value reference %u)", call, type, (unsigned)vr[0]);
}

/* ------------------------------------------------------------------------------------------------ */
/* FMU state: a copy of `persist`, checked by a checksum and by the variables' hash                 */
/* ------------------------------------------------------------------------------------------------ */
static uint64_t fnv1a(const unsigned char *p, size_t n) {
    uint64_t h = 0xcbf29ce484222325ull;
    for (size_t k = 0; k < n; k++) h = (h ^ p[k]) * 0x100000001b3ull;
    return h;
}

static void seal(wc_state *st) {
    st->magic = STATE_MAGIC;
    st->vars_hash = WC_VARS_HASH;
    st->size = sizeof(wc_state);
    st->checksum = fnv1a((const unsigned char *)&st->s, sizeof st->s);
}

static const char *invalid(const wc_state *st) {
    if (st->magic != STATE_MAGIC) return "not a state of a native controller FMU";
    if (st->vars_hash != WC_VARS_HASH) return "a state of another controller FMU (its variables differ)";
    if (st->size != sizeof(wc_state)) return "a state of another build of this FMU (its size differs)";
    if (st->checksum != fnv1a((const unsigned char *)&st->s, sizeof st->s)) return "the state is corrupted (checksum)";
    if (st->s.phase < INSTANTIATED || st->s.phase > TERMINATED) return "the state is corrupted (phase)";
    /* what the runtime indexes, counts or converts with: checked, so that a state that passes the checksum but
     * was altered cannot make the runtime read out of bounds, overflow a counter or convert NaN to an integer */
    const persist *s = &st->s;
    if ((s->setup_done | s->built | s->started) & ~1) return "the state is corrupted (flags)";
    if (!isfinite(s->t_start) || !isfinite(s->t_now)) return "the state is corrupted (time)";
    if (s->k_next < 0 || s->k_next > (1ll << 52) || s->samples < 0 || s->samples > (1ll << 52))
        return "the state is corrupted (sample count)";
    for (int k = 0; k < WC_NVARS; k++) {
        double x = s->values[k];
        if (isnan(x)) return "the state is corrupted (a value is NaN)";
        if (wc_vars[k].type == WC_INTEGER && !(x >= -2147483648.0 && x <= 2147483647.0 && x == floor(x)))
            return "the state is corrupted (an Integer value)";
    }
#if WC_HAS_MPC
    if (s->mpc.head < 0 || s->mpc.head >= WC_NM) return "the state is corrupted (prediction index)";
#endif
#if WC_COMPOSITE && WC_DECOUPLER == 2
    for (int k = 0; k < WC_NXD; k++)
        if (!isfinite(s->x_dec[k])) return "the state is corrupted (the decoupler's model state is not finite)";
#endif
    return NULL;
}

wc_status wc_get_state(wc_ctrl *c, const char *call, wc_state **state) {
    if (!state) return wc_refuse(c, "%s: NULL state pointer", call);
    wc_state *st = *state;
    if (st) {
        const char *why = invalid(st);
        if (why) return wc_refuse(c, "%s: the given state cannot be reused: %s", call, why);
    } else {
        st = (wc_state *)c->alloc(c->env, 1, sizeof(wc_state));
        if (!st) return wc_refuse(c, "%s: out of memory", call);
    }
    memcpy(&st->s, &c->s, sizeof st->s);
    seal(st);
    *state = st;
    return WC_OK;
}

wc_status wc_set_state(wc_ctrl *c, const char *call, const wc_state *state) {
    if (!state) return wc_refuse(c, "%s: NULL state", call);
    const char *why = invalid(state);
    if (why) return wc_refuse(c, "%s: %s; nothing changed", call, why);
    memcpy(&c->s, &state->s, sizeof c->s);
    return WC_OK;
}

wc_status wc_free_state(wc_ctrl *c, const char *call, wc_state **state) {
    if (!state) return wc_refuse(c, "%s: NULL state pointer", call);
    if (*state) c->release(c->env, *state);
    *state = NULL;
    return WC_OK;
}

wc_status wc_state_size(wc_ctrl *c, const char *call, const wc_state *state, size_t *size) {
    if (!state || !size) return wc_refuse(c, "%s: NULL %s", call, state ? "size pointer" : "state");
    *size = sizeof(wc_state);
    return WC_OK;
}

wc_status wc_serialize(wc_ctrl *c, const char *call, const wc_state *state, unsigned char *out, size_t size) {
    if (!state || !out) return wc_refuse(c, "%s: NULL %s", call, state ? "buffer" : "state");
    if (size != sizeof(wc_state)) return wc_refuse(c, "%s: the buffer must have %zu bytes, got %zu", call, sizeof(wc_state), size);
    const char *why = invalid(state);
    if (why) return wc_refuse(c, "%s: %s", call, why);
    memcpy(out, state, sizeof(wc_state));
    return WC_OK;
}

wc_status wc_deserialize(wc_ctrl *c, const char *call, const unsigned char *bytes, size_t size, wc_state **state) {
    if (!bytes || !state) return wc_refuse(c, "%s: NULL %s", call, bytes ? "state pointer" : "bytes");
    if (size != sizeof(wc_state))
        return wc_refuse(c, "%s: a state of this FMU has %zu bytes, got %zu", call, sizeof(wc_state), size);
    wc_state *st = (wc_state *)c->alloc(c->env, 1, sizeof(wc_state)); /* not on the stack: it may be large */
    if (!st) return wc_refuse(c, "%s: out of memory", call);
    memcpy(st, bytes, sizeof(wc_state));
    const char *why = invalid(st);
    if (why) {
        c->release(c->env, st);
        return wc_refuse(c, "%s: %s; nothing changed", call, why);
    }
    *state = st;
    return WC_OK;
}
