/* A minimal FMI co-simulation host in C, for tests: no Python in the host.
 *
 * 1. FMI 2.0, as before (a pythonfmu FMU then starts its own interpreter):
 *      fmi_c_host LIBRARY RESOURCE_URI GUID free|leak [steps-only]
 *    Runs setup, initialisation, three steps, a deserialisation of bytes that are not a state, fmi2SetFMUstate
 *    with the result, one more step; prints "<call> <status>" per call; then frees the instance or not and exits.
 *
 * 2. A run of recorded openings (FMI 2.0 or 3.0):
 *      fmi_c_host --run 2|3 LIBRARY TOKEN INPUT_VRS OUTPUT_VRS N_OUTPUT_VALUES OPENINGS_FILE [REPEAT]
 *    INPUT_VRS and OUTPUT_VRS are comma-separated value references (FMI 3.0: array variables, whose values follow
 *    each other); OPENINGS_FILE has one line per step: "t h v1 v2 ..." (the input values). Prints the outputs
 *    after every step ("out t v1 v2 ..." with 17 digits), then "python-in-process yes|no" from /proc/self/maps,
 *    then "ns-per-step X" (the mean wall time of doStep with its setReal and getReal, over REPEAT passes).
 *
 * 4. FMU states (FMI 2.0 or 3.0): fmi_c_host --save-state 2|3 LIBRARY TOKEN INPUT_VR FILE writes a state;
 *    fmi_c_host --load-states 2|3 LIBRARY TOKEN INPUT_VR FILE restores each state of FILE (FMI 3.0: the value
 *    reference of `time` in the environment variable WF_TIME_VR); see states() below.
 *
 * 3. Abuse of every entry point (FMI 2.0 or 3.0): NULL pointers, unknown value references, wrong array lengths,
 *    NaN and infinity, calls out of order, bad state bytes:
 *      fmi_c_host --abuse 2|3 LIBRARY TOKEN INPUT_VR OUTPUT_VR
 *    Prints "<case> <status>" per call and "alive <status>" after the instance stepped again; exits 0 unless the
 *    FMU crashed the process. */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef void *Component;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocate)(size_t, size_t);
    void (*release)(void *);
    void *step_finished;
    void *environment;
} Callbacks;

static int quiet = 0;

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    (void)env; (void)name; (void)category;
    if (quiet) return;
    va_list args;
    va_start(args, message);
    printf("log %d: ", status);
    vprintf(message, args);
    printf("\n");
    va_end(args);
}

static void logger3(void *env, int status, const char *category, const char *message) {
    (void)env; (void)category;
    if (quiet) return;
    printf("log %d: %s\n", status, message);
}

static void *symbol(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        printf("missing %s\n", name);
        exit(3);
    }
    return f;
}

static int python_in_process(void) {
    FILE *f = fopen("/proc/self/maps", "r");
    char line[4096];
    int found = 0;
    if (!f) return -1;
    while (fgets(line, sizeof line, f))
        if (strstr(line, "libpython")) found = 1;
    fclose(f);
    return found;
}

static int parse_list(const char *s, unsigned *out, int max) {
    int n = 0;
    while (*s && n < max) {
        char *end;
        out[n++] = (unsigned)strtoul(s, &end, 10);
        s = *end == ',' ? end + 1 : end;
        if (end == s && *s) break;
    }
    return n;
}

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

/* --- the FMI calls a host needs, for either version ------------------------------------------------------ */
typedef struct {
    int v;
    Component c;
    /* FMI 2.0 */
    int (*set2)(Component, const unsigned *, size_t, const double *);
    int (*get2)(Component, const unsigned *, size_t, double *);
    int (*step2)(Component, double, double, int);
    /* FMI 3.0 */
    int (*set3)(Component, const unsigned *, size_t, const double *, size_t);
    int (*get3)(Component, const unsigned *, size_t, double *, size_t);
    int (*step3)(Component, double, double, int, int *, int *, int *, double *);
} Host;

static int host_set(Host *h, const unsigned *vr, size_t n, const double *v, size_t nv) {
    return h->v == 2 ? h->set2(h->c, vr, n, v) : h->set3(h->c, vr, n, v, nv);
}
static int host_get(Host *h, const unsigned *vr, size_t n, double *v, size_t nv) {
    return h->v == 2 ? h->get2(h->c, vr, n, v) : h->get3(h->c, vr, n, v, nv);
}
static int host_step(Host *h, double t, double dt) {
    if (h->v == 2) return h->step2(h->c, t, dt, 1);
    int ev = 0, term = 0, early = 0;
    double last = 0;
    return h->step3(h->c, t, dt, 1, &ev, &term, &early, &last);
}

static Host open_host(int v, void *lib, const char *token, const char *name) {
    Host h;
    memset(&h, 0, sizeof h);
    h.v = v;
    if (v == 2) {
        static Callbacks callbacks = {logger, calloc, free, NULL, NULL};
        Component (*instantiate)(const char *, int, const char *, const char *, const Callbacks *, int, int) =
            (Component(*)(const char *, int, const char *, const char *, const Callbacks *, int, int))symbol(lib, "fmi2Instantiate");
        int (*setup)(Component, int, double, double, int, double) = (int (*)(Component, int, double, double, int, double))symbol(lib, "fmi2SetupExperiment");
        int (*enter)(Component) = (int (*)(Component))symbol(lib, "fmi2EnterInitializationMode");
        int (*leave)(Component) = (int (*)(Component))symbol(lib, "fmi2ExitInitializationMode");
        h.set2 = (int (*)(Component, const unsigned *, size_t, const double *))symbol(lib, "fmi2SetReal");
        h.get2 = (int (*)(Component, const unsigned *, size_t, double *))symbol(lib, "fmi2GetReal");
        h.step2 = (int (*)(Component, double, double, int))symbol(lib, "fmi2DoStep");
        h.c = instantiate(name, 1, token, "file:///nonexistent", &callbacks, 0, 1);
        if (!h.c) { printf("instantiate failed\n"); exit(4); }
        printf("setupExperiment %d\n", setup(h.c, 0, 0.0, 0.0, 0, 0.0));
        printf("enterInitializationMode %d\n", enter(h.c));
        printf("exitInitializationMode %d\n", leave(h.c));
    } else {
        Component (*instantiate)(const char *, const char *, const char *, int, int, int, int, const unsigned *, size_t, void *,
                                 void (*)(void *, int, const char *, const char *), void *) =
            (Component(*)(const char *, const char *, const char *, int, int, int, int, const unsigned *, size_t, void *,
                          void (*)(void *, int, const char *, const char *), void *))symbol(lib, "fmi3InstantiateCoSimulation");
        int (*enter)(Component, int, double, double, int, double) = (int (*)(Component, int, double, double, int, double))symbol(lib, "fmi3EnterInitializationMode");
        int (*leave)(Component) = (int (*)(Component))symbol(lib, "fmi3ExitInitializationMode");
        h.set3 = (int (*)(Component, const unsigned *, size_t, const double *, size_t))symbol(lib, "fmi3SetFloat64");
        h.get3 = (int (*)(Component, const unsigned *, size_t, double *, size_t))symbol(lib, "fmi3GetFloat64");
        h.step3 = (int (*)(Component, double, double, int, int *, int *, int *, double *))symbol(lib, "fmi3DoStep");
        h.c = instantiate(name, token, "/nonexistent", 0, 1, 0, 0, NULL, 0, NULL, logger3, NULL);
        if (!h.c) { printf("instantiate failed\n"); exit(4); }
        printf("enterInitializationMode %d\n", enter(h.c, 0, 0.0, 0.0, 0, 0.0));
        printf("exitInitializationMode %d\n", leave(h.c));
    }
    return h;
}

static void close_host(Host *h, void *lib) {
    if (h->v == 2) {
        int (*terminate)(Component) = (int (*)(Component))symbol(lib, "fmi2Terminate");
        void (*free_instance)(Component) = (void (*)(Component))symbol(lib, "fmi2FreeInstance");
        printf("terminate %d\n", terminate(h->c));
        free_instance(h->c);
    } else {
        int (*terminate)(Component) = (int (*)(Component))symbol(lib, "fmi3Terminate");
        void (*free_instance)(Component) = (void (*)(Component))symbol(lib, "fmi3FreeInstance");
        printf("terminate %d\n", terminate(h->c));
        free_instance(h->c);
    }
}

/* The instance's current time: fmi2GetRealStatus(fmi2LastSuccessfulTime), or fmi3's `time` variable. */
static double wf_time_of(Host *h, int v, void *lib) {
    double t = 0.0;
    if (v == 2) {
        int (*status)(Component, int, double *) = (int (*)(Component, int, double *))symbol(lib, "fmi2GetRealStatus");
        status(h->c, 2, &t);
    } else {
        static unsigned time_vr = 0;
        if (!time_vr) {
            const char *s = getenv("WF_TIME_VR");
            time_vr = s ? (unsigned)strtoul(s, NULL, 10) : 0;
        }
        h->get3(h->c, &time_vr, 1, &t, 1);
    }
    return t;
}

/* --- mode 2: a run of recorded openings ------------------------------------------------------------------ */
static int run_openings(int v, void *lib, char **argv, int argc) {
    unsigned in_vr[256], out_vr[1024];
    int n_in = parse_list(argv[4], in_vr, 256), n_out = parse_list(argv[5], out_vr, 1024);
    size_t n_values = (size_t)strtoul(argv[6], NULL, 10);
    int repeat = argc > 8 ? atoi(argv[8]) : 1;
    FILE *f = fopen(argv[7], "r");
    if (!f) { printf("cannot open %s\n", argv[7]); return 5; }
    int rows = 0, cap = 1024, width = 0;
    double *data = (double *)malloc(sizeof(double) * (size_t)cap * 64);
    char line[65536];
    while (fgets(line, sizeof line, f)) {
        double vals[64];
        int k = 0;
        char *s = line, *end;
        while (k < 64) {
            double x = strtod(s, &end);
            if (end == s) break;
            vals[k++] = x;
            s = end;
        }
        if (k == 0) continue;
        if (width == 0) width = k;
        if (k != width || k - 2 > 62) { printf("bad line %d\n", rows + 1); return 5; }
        if (rows == cap) { cap *= 2; data = (double *)realloc(data, sizeof(double) * (size_t)cap * 64); }
        memcpy(data + (size_t)rows * 64, vals, sizeof(double) * (size_t)k);
        rows++;
    }
    fclose(f);
    size_t n_inputs = (size_t)(width - 2);
    double *out = (double *)malloc(sizeof(double) * (n_values ? n_values : 1) * (size_t)(rows ? rows : 1));
    double total_ns = 0.0;
    int bad = 0;
    for (int r = 0; r < repeat; r++) {
        Host h = open_host(v, lib, argv[3], "c_host");
        quiet = r > 0;
        double t0 = now_ns();
        for (int k = 0; k < rows; k++) {
            const double *row = data + (size_t)k * 64;
            int s1 = host_set(&h, in_vr, (size_t)n_in, row + 2, n_inputs);
            int s2 = host_step(&h, row[0], row[1]);
            int s3 = host_get(&h, out_vr, (size_t)n_out, out + (size_t)k * n_values, n_values);
            if (s1 || s2 || s3) { bad++; if (r == 0) printf("status %d %d %d at step %d\n", s1, s2, s3, k); }
        }
        total_ns += now_ns() - t0;
        quiet = 0;
        close_host(&h, lib);
        if (r == 0) { /* printed outside the timed loop */
            for (int k = 0; k < rows; k++) {
                printf("out %.17g", data[(size_t)k * 64] + data[(size_t)k * 64 + 1]);
                for (size_t q = 0; q < n_values; q++) printf(" %.17g", out[(size_t)k * n_values + q]);
                printf("\n");
            }
        }
    }
    printf("python-in-process %s\n", python_in_process() ? "yes" : "no");
    printf("ns-per-step %.1f\n", total_ns / ((double)rows * repeat));
    printf("bad-steps %d\n", bad);
    free(out);
    free(data);
    return 0;
}

/* --- mode 3: abuse ------------------------------------------------------------------------------------------ */
static int abuse(int v, void *lib, char **argv) {
    unsigned in_vr = (unsigned)strtoul(argv[4], NULL, 10), out_vr = (unsigned)strtoul(argv[5], NULL, 10);
    Host h = open_host(v, lib, argv[3], "abuse");
    const char *p = v == 2 ? "fmi2" : "fmi3";
    char name[64];
#define SYM(x) (snprintf(name, sizeof name, "%s%s", p, x), symbol(lib, name))
    int (*get_state)(Component, void **) = (int (*)(Component, void **))SYM(v == 2 ? "GetFMUstate" : "GetFMUState");
    int (*set_state)(Component, void *) = (int (*)(Component, void *))SYM(v == 2 ? "SetFMUstate" : "SetFMUState");
    int (*free_state)(Component, void **) = (int (*)(Component, void **))SYM(v == 2 ? "FreeFMUstate" : "FreeFMUState");
    int (*size_state)(Component, void *, size_t *) = (int (*)(Component, void *, size_t *))SYM(v == 2 ? "SerializedFMUstateSize" : "SerializedFMUStateSize");
    int (*ser)(Component, void *, char *, size_t) = (int (*)(Component, void *, char *, size_t))SYM(v == 2 ? "SerializeFMUstate" : "SerializeFMUState");
    int (*deser)(Component, const char *, size_t, void **) = (int (*)(Component, const char *, size_t, void **))SYM(v == 2 ? "DeSerializeFMUstate" : "DeserializeFMUState");
    int (*terminate)(Component) = (int (*)(Component))SYM("Terminate");
    int (*reset)(Component) = (int (*)(Component))SYM("Reset");
    int (*leave)(Component) = (int (*)(Component))SYM("ExitInitializationMode");
    int (*setlog)(Component, int, size_t, const char **) = (int (*)(Component, int, size_t, const char **))SYM("SetDebugLogging");
    double x = 0.5, y[8];
    unsigned bad_vr = 4000000000u, vrs2[2] = {in_vr, bad_vr};
    double nan = NAN, inf = INFINITY;
    printf("null-component-get %d\n", host_get(&(Host){.v = v, .get2 = h.get2, .get3 = h.get3}, &out_vr, 1, y, 1));
    printf("null-component-step %d\n", host_step(&(Host){.v = v, .step2 = h.step2, .step3 = h.step3}, 0.0, 1.0));
    printf("null-vr-array %d\n", host_set(&h, NULL, 1, &x, 1));
    printf("null-value-array %d\n", host_get(&h, &out_vr, 1, NULL, 1));
    printf("zero-values %d\n", host_get(&h, NULL, 0, NULL, 0));
    printf("unknown-vr %d\n", host_set(&h, &bad_vr, 1, &x, 1));
    printf("unknown-vr-in-list %d\n", host_get(&h, vrs2, 2, y, 2));
    printf("nan %d\n", host_set(&h, &in_vr, 1, &nan, 1));
    printf("inf %d\n", host_set(&h, &in_vr, 1, &inf, 1));
    printf("range %d\n", host_set(&h, &in_vr, 1, &(double){1.5}, 1));
    printf("set-output %d\n", host_set(&h, &out_vr, 1, &x, 1));
    if (v == 3) {
        printf("wrong-nvalues %d\n", h.get3(h.c, &out_vr, 1, y, 7));
        printf("wrong-nvalues-set %d\n", h.set3(h.c, &in_vr, 1, &x, 0));
    }
    printf("step-discarded %d\n", host_step(&h, 0.0, 1.0));  /* the refused values are reported */
    printf("fix-input %d\n", host_set(&h, &in_vr, 1, &x, 1));
    printf("step-nan %d\n", host_step(&h, 0.0, nan));
    printf("step-negative %d\n", host_step(&h, 0.0, -1.0));
    printf("step-gap %d\n", host_step(&h, 5.0, 1.0));
    printf("step-huge %d\n", host_step(&h, 0.0, 1e300));
    printf("step-ok %d\n", host_step(&h, 0.0, 1.0));
    printf("exit-again %d\n", leave(h.c));
    printf("step-after-refused-call %d\n", host_step(&h, 1.0, 1.0));
    printf("unknown-log-category %d\n", setlog(h.c, 1, 1, (const char *[]){"noSuchCategory"}));
    printf("null-log-categories %d\n", setlog(h.c, 1, 2, NULL));
    printf("get-state-null %d\n", get_state(h.c, NULL));
    void *st = NULL;
    printf("get-state %d\n", get_state(h.c, &st));
    size_t size = 0;
    printf("state-size %d\n", size_state(h.c, st, &size));
    printf("state-size-null %d\n", size_state(h.c, st, NULL));
    char *buf = (char *)malloc(size + 16);
    printf("serialize-short %d\n", ser(h.c, st, buf, size - 1));
    printf("serialize-null %d\n", ser(h.c, st, NULL, size));
    printf("serialize %d\n", ser(h.c, st, buf, size));
    void *bad = NULL;
    printf("deserialize-null %d\n", deser(h.c, NULL, 10, &bad));
    printf("deserialize-empty %d\n", deser(h.c, buf, 0, &bad));
    printf("deserialize-short %d\n", deser(h.c, buf, size - 1, &bad));
    buf[size / 2] ^= 0x5a;
    printf("deserialize-flipped %d\n", deser(h.c, buf, size, &bad));
    buf[size / 2] ^= 0x5a;
    memset(buf + size, 0, 16);
    printf("deserialize-padded %d\n", deser(h.c, buf, size + 16, &bad));
    printf("deserialize-no-out %d\n", deser(h.c, buf, size, NULL));
    printf("set-state-null %d\n", set_state(h.c, NULL));
    printf("step-after-refused-state %d\n", host_step(&h, 1.0, 1.0));
    void *good = NULL;
    printf("deserialize %d\n", deser(h.c, buf, size, &good));
    printf("set-state %d\n", set_state(h.c, good));
    printf("step-after-state %d\n", host_step(&h, 1.0, 1.0));
    printf("free-state %d\n", free_state(h.c, &good));
    printf("free-state-again %d\n", free_state(h.c, &good));
    printf("free-state-null %d\n", free_state(h.c, NULL));
    printf("free-state-first %d\n", free_state(h.c, &st));
    printf("terminate %d\n", terminate(h.c));
    printf("step-after-terminate %d\n", host_step(&h, 2.0, 1.0));
    printf("set-after-terminate %d\n", host_set(&h, &in_vr, 1, &x, 1));
    printf("terminate-again %d\n", terminate(h.c));
    printf("reset %d\n", reset(h.c));
    free(buf);
    if (v == 2) {
        int (*setup)(Component, int, double, double, int, double) = (int (*)(Component, int, double, double, int, double))SYM("SetupExperiment");
        int (*enter)(Component) = (int (*)(Component))SYM("EnterInitializationMode");
        setup(h.c, 0, 0.0, 0.0, 0, 0.0);
        enter(h.c);
    } else {
        int (*enter)(Component, int, double, double, int, double) = (int (*)(Component, int, double, double, int, double))SYM("EnterInitializationMode");
        enter(h.c, 0, 0.0, 0.0, 0, 0.0);
    }
    leave(h.c);
    printf("alive %d\n", host_step(&h, 0.0, 1.0));
    close_host(&h, lib);
    printf("exit\n");
    return 0;
}

/* --- mode 4: FMU states from a file -------------------------------------------------------------------- */
typedef struct {
    int (*get)(Component, void **);
    int (*set)(Component, void *);
    int (*release)(Component, void **);
    int (*size)(Component, void *, size_t *);
    int (*ser)(Component, void *, char *, size_t);
    int (*deser)(Component, const char *, size_t, void **);
} StateCalls;

static StateCalls state_calls(int v, void *lib) {
    StateCalls s;
    s.get = (int (*)(Component, void **))symbol(lib, v == 2 ? "fmi2GetFMUstate" : "fmi3GetFMUState");
    s.set = (int (*)(Component, void *))symbol(lib, v == 2 ? "fmi2SetFMUstate" : "fmi3SetFMUState");
    s.release = (int (*)(Component, void **))symbol(lib, v == 2 ? "fmi2FreeFMUstate" : "fmi3FreeFMUState");
    s.size = (int (*)(Component, void *, size_t *))symbol(lib, v == 2 ? "fmi2SerializedFMUstateSize" : "fmi3SerializedFMUStateSize");
    s.ser = (int (*)(Component, void *, char *, size_t))symbol(lib, v == 2 ? "fmi2SerializeFMUstate" : "fmi3SerializeFMUState");
    s.deser = (int (*)(Component, const char *, size_t, void **))symbol(lib, v == 2 ? "fmi2DeSerializeFMUstate" : "fmi3DeserializeFMUState");
    return s;
}

/* --save-state: a few steps with changing openings (commands waiting in their dead time), then the serialised
 * state into FILE. --load-states: for each state in FILE (4-byte little-endian length, then the bytes):
 * deserialise, and if accepted set it and step; prints "state K deserialize S set S step S", then "alive S"
 * after stepping on. */
static int states(int v, void *lib, char **argv, int save) {
    unsigned in_vr = (unsigned)strtoul(argv[4], NULL, 10);
    Host h = open_host(v, lib, argv[3], "states");
    StateCalls sc = state_calls(v, lib);
    quiet = 1;
    double t = 0.0;
    for (int k = 0; k < 5; k++, t += 0.7) {
        double x = 0.2 + 0.15 * k;
        host_set(&h, &in_vr, 1, &x, 1);
        host_step(&h, t, 0.7);
    }
    if (save) {
        void *st = NULL;
        size_t size = 0;
        if (sc.get(h.c, &st) || sc.size(h.c, st, &size)) return 6;
        char *buf = (char *)malloc(size);
        if (sc.ser(h.c, st, buf, size)) return 6;
        FILE *f = fopen(argv[5], "wb");
        if (!f || fwrite(buf, 1, size, f) != size) return 6;
        fclose(f);
        free(buf);
        sc.release(h.c, &st);
        printf("saved %zu\n", size);
    } else {
        FILE *f = fopen(argv[5], "rb");
        if (!f) return 6;
        unsigned char len[4];
        int k = 0;
        while (fread(len, 1, 4, f) == 4) {
            size_t n = (size_t)len[0] | (size_t)len[1] << 8 | (size_t)len[2] << 16 | (size_t)len[3] << 24;
            char *buf = (char *)malloc(n ? n : 1);
            if (fread(buf, 1, n, f) != n) return 6;
            void *st = NULL;
            int sd = sc.deser(h.c, buf, n, &st), ss = -1, sp = -1;
            free(buf); /* the FMU keeps its own copy */
            if (sd == 0) {
                ss = sc.set(h.c, st);
                sp = host_step(&h, wf_time_of(&h, v, lib), 0.5);
                sc.release(h.c, &st);
            }
            printf("state %d deserialize %d set %d step %d\n", k++, sd, ss, sp);
        }
        fclose(f);
    }
    printf("alive %d\n", host_step(&h, wf_time_of(&h, v, lib), 0.5));
    quiet = 0;
    close_host(&h, lib);
    return 0;
}

int main(int argc, char **argv) {
    if (argc == 7 && (strcmp(argv[1], "--save-state") == 0 || strcmp(argv[1], "--load-states") == 0)) {
        void *lib = dlopen(argv[3], RTLD_NOW | RTLD_LOCAL);
        if (!lib) { printf("dlopen: %s\n", dlerror()); return 3; }
        return states(atoi(argv[2]), lib, argv + 1, strcmp(argv[1], "--save-state") == 0);
    }
    if (argc >= 2 && (strcmp(argv[1], "--run") == 0 || strcmp(argv[1], "--abuse") == 0)) {
        int run = strcmp(argv[1], "--run") == 0;
        if ((run && argc < 9) || (!run && argc != 7)) {
            printf("usage: %s --run 2|3 LIBRARY TOKEN INPUT_VRS OUTPUT_VRS N_OUTPUT_VALUES OPENINGS [REPEAT]\n"
                   "       %s --abuse 2|3 LIBRARY TOKEN INPUT_VR OUTPUT_VR\n", argv[0], argv[0]);
            return 2;
        }
        int v = atoi(argv[2]);
        void *lib = dlopen(argv[3], RTLD_NOW | RTLD_LOCAL);
        if (!lib) { printf("dlopen: %s\n", dlerror()); return 3; }
        char **args = argv + 1; /* args[2] = LIBRARY, args[3] = TOKEN, ... */
        return run ? run_openings(v, lib, args, argc - 1) : abuse(v, lib, args);
    }
    if (argc != 5 && argc != 6) {
        printf("usage: %s LIBRARY RESOURCE_URI GUID free|leak [steps-only]\n", argv[0]);
        return 2;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        printf("dlopen: %s\n", dlerror());
        return 3;
    }
    Component (*instantiate)(const char *, int, const char *, const char *, const Callbacks *, int, int) =
        (Component(*)(const char *, int, const char *, const char *, const Callbacks *, int, int))symbol(lib, "fmi2Instantiate");
    int (*setup)(Component, int, double, double, int, double) = (int (*)(Component, int, double, double, int, double))symbol(lib, "fmi2SetupExperiment");
    int (*enter)(Component) = (int (*)(Component))symbol(lib, "fmi2EnterInitializationMode");
    int (*leave)(Component) = (int (*)(Component))symbol(lib, "fmi2ExitInitializationMode");
    int (*step)(Component, double, double, int) = (int (*)(Component, double, double, int))symbol(lib, "fmi2DoStep");
    int (*deserialize)(Component, const char *, size_t, void **) = (int (*)(Component, const char *, size_t, void **))symbol(lib, "fmi2DeSerializeFMUstate");
    int (*set_state)(Component, void *) = (int (*)(Component, void *))symbol(lib, "fmi2SetFMUstate");
    int (*terminate)(Component) = (int (*)(Component))symbol(lib, "fmi2Terminate");
    void (*free_instance)(Component) = (void (*)(Component))symbol(lib, "fmi2FreeInstance");

    Callbacks callbacks = {logger, calloc, free, NULL, NULL};
    Component c = instantiate("c_host", 1, argv[3], argv[2], &callbacks, 0, 1);
    if (!c) {
        printf("instantiate failed\n");
        return 4;
    }
    printf("setupExperiment %d\n", setup(c, 0, 0.0, 0.0, 0, 0.0));
    printf("enterInitializationMode %d\n", enter(c));
    printf("exitInitializationMode %d\n", leave(c));
    for (int k = 0; k < 3; k++) printf("doStep %d\n", step(c, (double)k, 1.0, 1));
    if (argc == 5) {
        void *state = NULL;
        printf("deSerializeFMUstate %d\n", deserialize(c, "not a state", 11, &state));
        printf("setFMUstate %d\n", set_state(c, state));
        printf("doStep %d\n", step(c, 3.0, 1.0, 1));
    }
    if (strcmp(argv[4], "free") == 0) {
        printf("terminate %d\n", terminate(c));
        free_instance(c);
    }
    printf("exit\n");
    fflush(stdout);
    return 0;
}
