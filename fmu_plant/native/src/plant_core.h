/* The layered injection well in plain C: one model core under the FMI 2.0 and FMI 3.0 wrappers.
 *
 * The core computes what fmu_plant/dynamics.py and fmu_plant/hydraulics.py compute (paper Sec. 2, Eq. 1-14):
 * delayed per-layer views of the nozzle stems (Eq. 10, 13, 14), exact zero-order-hold transitions on the
 * internal grid, the flow solve (Eq. 6-7), the pump curve, the ground valve, every output. The build
 * (fmu_plant/native/generate.py) writes plant_model.h / plant_model.c from the one variable table of
 * fmu_plant/variables.py: the number of layers, the variables with their value references, ranges, labels and
 * start values. Everything here is per-step arithmetic on those.
 *
 * Every entry point is total: arguments are checked (NULL, value references, array lengths, NaN/inf, ranges,
 * call order, state bytes) and answered with a status; a refused value is not applied and the instance stays
 * usable. The statuses have the numbers of fmi2Status and fmi3Status (OK 0, Warning 1, Discard 2, Error 3,
 * Fatal 4). */
#ifndef WF_PLANT_CORE_H
#define WF_PLANT_CORE_H

#include <stddef.h>
#include <stdint.h>

typedef enum { WF_OK = 0, WF_WARNING = 1, WF_DISCARD = 2, WF_ERROR = 3, WF_FATAL = 4 } wf_status;

enum { WF_INPUT = 0, WF_OUTPUT = 1, WF_PARAMETER = 2 };

/* What a variable holds (the `key` of fmu_plant.variables.VarSpec). */
enum wf_key {
    WK_BETA, WK_BETA0,
    WK_OUT_q, WK_OUT_Q, WK_OUT_P, WK_OUT_P0, WK_OUT_H, WK_OUT_eta, WK_OUT_C, WK_OUT_C0, WK_OUT_p_layer,
    WK_OUT_beta_act,
    WK_k, WK_b, WK_d, WK_m, WK_mu, WK_eps, WK_tau_c, WK_Cm, WK_area_ratio_max, WK_R, WK_rho, WK_g, WK_C0_max,
    WK_H0, WK_pump_a, WK_Q_bep, WK_eta_max, WK_p_supply, WK_Pm, WK_v, WK_h_d, WK_l_e,
    WK_BETA_ACT0, WK_MICRO_STEP,
    /* the offset inputs d_<parameter> of the tunable parameters: the effective parameter is P + d_P */
    WK_D_k, WK_D_b, WK_D_C0_max, WK_D_H0, WK_D_pump_a, WK_D_Q_bep, WK_D_eta_max, WK_D_p_supply,
    WK_COUNT
};

/* One FMI variable (generated from the variable table). */
typedef struct {
    const char *name;   /* FMI 2.0 name, e.g. "k[2]" */
    int kind;           /* WF_INPUT, WF_OUTPUT, WF_PARAMETER */
    int key;            /* enum wf_key */
    int index;          /* 0-based layer, or -1 */
    int tunable;        /* a parameter that may change while stepping */
    int has_bound;      /* lo/hi given (every input and parameter; bounded outputs) */
    double lo, hi;
    int lo_open, hi_open;
    const char *unit;   /* unit as written in messages ("" for none) */
    const char *label;  /* what a range message names while stepping, e.g. "k[1]: layer 1: flow resistance k" */
    const char *init_label; /* ... before initialisation ends, e.g. "k[1]: k_MPa_per_m3h" */
    double start;       /* start value (inputs and parameters) */
} wf_var;

typedef void (*wf_log_fn)(void *env, wf_status status, const char *category, const char *message);
typedef void *(*wf_alloc_fn)(void *env, size_t n, size_t size); /* zeroed memory, like calloc */
typedef void (*wf_free_fn)(void *env, void *p);

typedef struct wf_plant wf_plant;

/* A new instance at its start values; NULL if memory is short. `fmi` ("fmi2" or "fmi3") names the calls in
 * messages. */
wf_plant *wf_new(const char *fmi, wf_log_fn log, wf_alloc_fn alloc, wf_free_fn release, void *env);
void wf_free(wf_plant *p);
void wf_set_logging(wf_plant *p, int on);
/* Log a message in the instance's name (used by the wrappers for their own checks). */
void wf_log(wf_plant *p, wf_status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;
/* A refused call: logged at error level, and the next doStep is discarded with the message. */
wf_status wf_refuse(wf_plant *p, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;

wf_status wf_reset(wf_plant *p);
wf_status wf_setup(wf_plant *p, double start, int has_stop, double stop);
wf_status wf_enter_initialization(wf_plant *p);
wf_status wf_exit_initialization(wf_plant *p);
wf_status wf_terminate(wf_plant *p);
int wf_is_stepping(const wf_plant *p);

/* Real (Float64) variables by value reference; `call` names the FMI call in messages. */
wf_status wf_get_real(wf_plant *p, const char *call, const uint32_t *vr, size_t n, double *value);
wf_status wf_set_real(wf_plant *p, const char *call, const uint32_t *vr, size_t n, const double *value);
/* A get/set of a type this FMU has no variables of (every variable is a Real). */
wf_status wf_wrong_type(wf_plant *p, const char *call, const char *type, const uint32_t *vr, size_t n);

wf_status wf_do_step(wf_plant *p, double t, double h);
double wf_time(const wf_plant *p);

/* FMU states: opaque objects holding the serialised bytes (versioned, length- and SHA-256-checked). */
typedef struct wf_state wf_state;
wf_status wf_get_state(wf_plant *p, const char *call, wf_state **state);
wf_status wf_set_state(wf_plant *p, const char *call, const wf_state *state);
wf_status wf_free_state(wf_plant *p, const char *call, wf_state **state);
wf_status wf_state_size(wf_plant *p, const char *call, const wf_state *state, size_t *size);
wf_status wf_serialize(wf_plant *p, const char *call, const wf_state *state, unsigned char *out, size_t size);
wf_status wf_deserialize(wf_plant *p, const char *call, const unsigned char *bytes, size_t size, wf_state **state);

/* The SHA-256 of `n` bytes (the state checksum; exposed for tests). */
void wf_sha256(const unsigned char *data, size_t n, unsigned char digest[32]);

#endif
