/* A C host for one native controller FMU, no Python in the process (bench_native_controllers.py and the tests).
 *
 *   native_controller_host MODE LIB TOKEN N_INPUTS N_STEPS INPUTS_FILE QP_ITER_VR REPEAT [CLOCK_VR] [print]
 *
 * MODE "fmi2": fmi2SetReal of the inputs (value references 0 .. N_INPUTS-1: y[i] then r[i]), fmi2DoStep(k te, te),
 * fmi2GetReal of u[i] (the next N_INPUTS / 2 value references) and of QP_ITER_VR (-1: none) per sample.
 * MODE "fmi3se": FMI 3.0 Scheduled Execution: fmi3SetFloat64 of the inputs, fmi3ActivateModelPartition(CLOCK_VR, k te),
 * fmi3GetFloat64 of the same outputs. te = 1 s. INPUTS_FILE: N_STEPS lines of N_INPUTS numbers.
 * Prints "out k u1 .. uN" per sample of the first pass (with "print", 17 significant digits), then
 * "python-in-process yes|no" and "mean p99 max iter_mean iter_max" (microseconds per sample over REPEAT passes). */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef void *C;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*alloc)(size_t, size_t);
    void (*release)(void *);
    void *step_finished;
    void *env;
} Callbacks;

static void logger2(void *e, const char *n, int s, const char *c, const char *m, ...) {
    (void)e; (void)n; (void)c;
    if (s >= 2) fprintf(stderr, "log %d: %s\n", s, m);
}
static void logger3(void *e, int s, const char *c, const char *m) {
    (void)e; (void)c;
    if (s >= 2) fprintf(stderr, "log %d: %s\n", s, m);
}
static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}
static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "missing %s\n", name); exit(3); }
    return p;
}

typedef C (*inst2_t)(const char *, int, const char *, const char *, const Callbacks *, int, int);
typedef int (*setup2_t)(C, int, double, double, int, double);
typedef int (*call_t)(C);
typedef int (*setr2_t)(C, const unsigned *, size_t, const double *);
typedef int (*getr2_t)(C, const unsigned *, size_t, double *);
typedef int (*step2_t)(C, double, double, int);
typedef void (*free_t)(C);
typedef C (*inst3se_t)(const char *, const char *, const char *, int, int, void *, void (*)(void *, int, const char *, const char *),
                       void *, void *, void *);
typedef int (*enter3_t)(C, int, double, double, int, double);
typedef int (*setf3_t)(C, const unsigned *, size_t, const double *, size_t);
typedef int (*getf3_t)(C, const unsigned *, size_t, double *, size_t);
typedef int (*activate3_t)(C, unsigned, double);

int main(int argc, char **argv) {
    if (argc < 9) {
        fprintf(stderr, "usage: fmi2|fmi3se LIB TOKEN N_INPUTS N_STEPS INPUTS QP_ITER_VR REPEAT [CLOCK_VR] [print]\n");
        return 2;
    }
    int se = strcmp(argv[1], "fmi3se") == 0;
    void *lib = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 3; }
    int nin = atoi(argv[4]), n = atoi(argv[5]), iter_vr = atoi(argv[7]), repeat = atoi(argv[8]);
    unsigned clock_vr = se && argc > 9 ? (unsigned)strtoul(argv[9], NULL, 10) : 0;
    int print = strcmp(argv[argc - 1], "print") == 0;
    if (nin < 2 || nin > 64 || n < 1 || repeat < 1) { fprintf(stderr, "bad sizes\n"); return 2; }
    double *in = malloc(sizeof(double) * (size_t)(nin * n)), *us = malloc(sizeof(double) * (size_t)(n * repeat));
    FILE *f = fopen(argv[6], "r");
    if (!f) { fprintf(stderr, "cannot open %s\n", argv[6]); return 4; }
    for (int k = 0; k < nin * n; k++)
        if (fscanf(f, "%lf", &in[k]) != 1) return 4;
    fclose(f);
    int nu = nin / 2, nout = nu + (iter_vr >= 0);
    unsigned vr[64], out_vr[40];
    for (int k = 0; k < nin; k++) vr[k] = (unsigned)k;
    for (int k = 0; k < nu; k++) out_vr[k] = (unsigned)(nin + k);
    if (iter_vr >= 0) out_vr[nu] = (unsigned)iter_vr;
    Callbacks cb = {logger2, calloc, free, NULL, NULL};
    double iters = 0, iter_max = 0, out[40];
    for (int rep = 0; rep < repeat; rep++) {
        C c;
        if (se) {
            c = ((inst3se_t)sym(lib, "fmi3InstantiateScheduledExecution"))("host", argv[3], "/tmp", 0, 0, NULL, logger3, NULL, NULL, NULL);
            if (!c) return 5;
            ((enter3_t)sym(lib, "fmi3EnterInitializationMode"))(c, 0, 0.0, 0.0, 0, 0.0);
            ((call_t)sym(lib, "fmi3ExitInitializationMode"))(c);
        } else {
            c = ((inst2_t)sym(lib, "fmi2Instantiate"))("host", 1, argv[3], "file:///tmp", &cb, 0, 0);
            if (!c) return 5;
            ((setup2_t)sym(lib, "fmi2SetupExperiment"))(c, 0, 0.0, 0.0, 0, 0.0);
            ((call_t)sym(lib, "fmi2EnterInitializationMode"))(c);
            ((call_t)sym(lib, "fmi2ExitInitializationMode"))(c);
        }
        setr2_t setr2 = se ? NULL : (setr2_t)sym(lib, "fmi2SetReal");
        getr2_t getr2 = se ? NULL : (getr2_t)sym(lib, "fmi2GetReal");
        step2_t step2 = se ? NULL : (step2_t)sym(lib, "fmi2DoStep");
        setf3_t setf3 = se ? (setf3_t)sym(lib, "fmi3SetFloat64") : NULL;
        getf3_t getf3 = se ? (getf3_t)sym(lib, "fmi3GetFloat64") : NULL;
        activate3_t act3 = se ? (activate3_t)sym(lib, "fmi3ActivateModelPartition") : NULL;
        for (int k = 0; k < n; k++) {
            struct timespec t0, t1;
            int st;
            clock_gettime(CLOCK_MONOTONIC, &t0);
            if (se) {
                setf3(c, vr, (size_t)nin, in + k * nin, (size_t)nin);
                st = act3(c, clock_vr, (double)k);
                getf3(c, out_vr, (size_t)nout, out, (size_t)nout);
            } else {
                setr2(c, vr, (size_t)nin, in + k * nin);
                st = step2(c, (double)k, 1.0, 1);
                getr2(c, out_vr, (size_t)nout, out);
            }
            clock_gettime(CLOCK_MONOTONIC, &t1);
            if (st != 0) { fprintf(stderr, "sample %d: status %d\n", k, st); return 6; }
            us[rep * n + k] = (double)(t1.tv_sec - t0.tv_sec) * 1e6 + (double)(t1.tv_nsec - t0.tv_nsec) * 1e-3;
            if (rep == 0) {
                if (iter_vr >= 0) {
                    iters += out[nu];
                    if (out[nu] > iter_max) iter_max = out[nu];
                }
                if (print) {
                    printf("out %d", k);
                    for (int i = 0; i < nu; i++) printf(" %.17g", out[i]);
                    printf("\n");
                }
            }
        }
        ((free_t)sym(lib, se ? "fmi3FreeInstance" : "fmi2FreeInstance"))(c);
    }
    int python = 0;
    FILE *maps = fopen("/proc/self/maps", "r");
    if (maps) {
        char line[4096];
        while (fgets(line, sizeof line, maps)) python |= strstr(line, "libpython") != NULL;
        fclose(maps);
    }
    printf("python-in-process %s\n", python ? "yes" : "no");
    double sum = 0;
    for (int k = 0; k < n * repeat; k++) sum += us[k];
    qsort(us, (size_t)(n * repeat), sizeof(double), cmp);
    printf("%.3f %.3f %.3f %.3f %.0f\n", sum / (n * repeat), us[(int)(0.99 * (n * repeat - 1))], us[n * repeat - 1],
           iters / n, iter_max);
    return 0;
}
