/* The native controller FMUs: the per-sample work of the PID and the MPC (controllers/pid.py, controllers/mpc.py)
 * in plain C. The design (PID coefficients from the parameters, the MPC's dynamic matrix, Hessian, gain and
 * constraint rows) comes from the generated ctrl_model.c (controllers/native/generate.py); the MPC's QP is solved
 * by the DAQP dual active-set solver (daqp*.c, MIT licence, shipped with the sources). */
#ifndef WC_CTRL_CORE_H
#define WC_CTRL_CORE_H

#include <stddef.h>
#include <stdint.h>

typedef enum { WC_OK = 0, WC_WARNING = 1, WC_DISCARD = 2, WC_ERROR = 3, WC_FATAL = 4 } wc_status;

enum { WC_INPUT = 0, WC_OUTPUT = 1, WC_PARAMETER = 2, WC_CALCULATED = 3 };
enum { WC_REAL = 0, WC_INTEGER = 1 };

/* One FMI variable (a row of the generated table, value reference = row). */
typedef struct {
    const char *name;
    int causality; /* WC_INPUT, ... */
    int type;      /* WC_REAL or WC_INTEGER */
    int has_range;
    double lo, hi;
    int lo_open, hi_open;
    const char *unit;
    double start;
    int build_fixed; /* 1: the value is part of the design made at build time and cannot change */
} wc_var;

typedef void (*wc_log_fn)(void *env, wc_status status, const char *category, const char *message);
typedef void *(*wc_alloc_fn)(void *env, size_t n, size_t size); /* zeroed memory, like calloc */
typedef void (*wc_free_fn)(void *env, void *p);

typedef struct wc_ctrl wc_ctrl;
typedef struct wc_state wc_state;

wc_ctrl *wc_new(const char *fmi, wc_log_fn log, wc_alloc_fn alloc, wc_free_fn release, void *env);
void wc_free(wc_ctrl *c);
void wc_set_logging(wc_ctrl *c, int on);
void wc_log(wc_ctrl *c, wc_status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;
wc_status wc_refuse(wc_ctrl *c, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;

wc_status wc_reset(wc_ctrl *c);
wc_status wc_setup(wc_ctrl *c, double start);
wc_status wc_enter_initialization(wc_ctrl *c);
wc_status wc_exit_initialization(wc_ctrl *c);
wc_status wc_terminate(wc_ctrl *c);

wc_status wc_get_real(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, double *value);
wc_status wc_set_real(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, const double *value);
wc_status wc_get_int(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, int32_t *value);
wc_status wc_set_int(wc_ctrl *c, const char *call, const uint32_t *vr, size_t n, const int32_t *value);
wc_status wc_wrong_type(wc_ctrl *c, const char *call, const char *type, const uint32_t *vr, size_t n);

wc_status wc_do_step(wc_ctrl *c, double t, double h);
double wc_time(const wc_ctrl *c);
int wc_is_stepping(const wc_ctrl *c);
/* Scheduled Execution: one control sample at the activation time t */
wc_status wc_activate(wc_ctrl *c, double t);
/* the control samples taken so far and the QP iterations of the last one (the C host's benchmark) */
long long wc_samples(const wc_ctrl *c);

wc_status wc_get_state(wc_ctrl *c, const char *call, wc_state **state);
wc_status wc_set_state(wc_ctrl *c, const char *call, const wc_state *state);
wc_status wc_free_state(wc_ctrl *c, const char *call, wc_state **state);
wc_status wc_state_size(wc_ctrl *c, const char *call, const wc_state *state, size_t *size);
wc_status wc_serialize(wc_ctrl *c, const char *call, const wc_state *state, unsigned char *out, size_t size);
wc_status wc_deserialize(wc_ctrl *c, const char *call, const unsigned char *bytes, size_t size, wc_state **state);

#endif
