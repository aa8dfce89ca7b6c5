/* The timing host of bench_native_controllers.py: one FMI 2.0 controller FMU, no Python in the process.
 *   native_controller_host LIB GUID N_INPUTS N_STEPS INPUTS_FILE QP_ITER_VR REPEAT
 * prints: mean p99 max (microseconds per sample: fmi2SetReal + fmi2DoStep + fmi2GetReal), QP iterations mean and max. */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
typedef void *C;
typedef struct { void (*logger)(void *, const char *, int, const char *, const char *, ...); void *(*alloc)(size_t, size_t);
                 void (*release)(void *); void *step_finished; void *env; } Callbacks;
static void logger(void *e, const char *n, int s, const char *c, const char *m, ...) { (void)e; (void)n; (void)c;
    if (s >= 2) fprintf(stderr, "log %d: %s\n", s, m); }
static int cmp(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }
int main(int argc, char **argv) {
    if (argc != 8) { fprintf(stderr, "usage: LIB GUID NIN NSTEPS INPUTS ITER_VR REPEAT\n"); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 3; }
    C (*inst)(const char *, int, const char *, const char *, const Callbacks *, int, int) = (C (*)(const char *, int, const char *, const char *, const Callbacks *, int, int))dlsym(lib, "fmi2Instantiate");
    int (*setup)(C, int, double, double, int, double) = (int (*)(C, int, double, double, int, double))dlsym(lib, "fmi2SetupExperiment");
    int (*enter)(C) = (int (*)(C))dlsym(lib, "fmi2EnterInitializationMode");
    int (*leave)(C) = (int (*)(C))dlsym(lib, "fmi2ExitInitializationMode");
    int (*setr)(C, const unsigned *, size_t, const double *) = (int (*)(C, const unsigned *, size_t, const double *))dlsym(lib, "fmi2SetReal");
    int (*getr)(C, const unsigned *, size_t, double *) = (int (*)(C, const unsigned *, size_t, double *))dlsym(lib, "fmi2GetReal");
    int (*step)(C, double, double, int) = (int (*)(C, double, double, int))dlsym(lib, "fmi2DoStep");
    void (*freei)(C) = (void (*)(C))dlsym(lib, "fmi2FreeInstance");
    int nin = atoi(argv[3]), n = atoi(argv[4]), iter_vr = atoi(argv[6]), repeat = atoi(argv[7]);
    double *in = malloc(sizeof(double) * (size_t)(nin * n)), *us = malloc(sizeof(double) * (size_t)(n * repeat));
    FILE *f = fopen(argv[5], "r");
    for (int k = 0; k < nin * n; k++) if (fscanf(f, "%lf", &in[k]) != 1) return 4;
    fclose(f);
    unsigned vr[64], out_vr[4] = {(unsigned)nin, (unsigned)(nin + 1), (unsigned)(nin + 2), (unsigned)iter_vr};
    for (int k = 0; k < nin; k++) vr[k] = (unsigned)k;
    Callbacks cb = {logger, calloc, free, NULL, NULL};
    double iters = 0, iter_max = 0, out[4];
    for (int rep = 0; rep < repeat; rep++) {
        C c = inst("bench", 1, argv[2], "file:///tmp", &cb, 0, 0);
        setup(c, 0, 0.0, 0.0, 0, 0.0); enter(c); leave(c);
        for (int k = 0; k < n; k++) {
            struct timespec t0, t1;
            clock_gettime(CLOCK_MONOTONIC, &t0);
            setr(c, vr, (size_t)nin, in + k * nin);
            int st = step(c, (double)k, 1.0, 1);
            getr(c, out_vr, iter_vr >= 0 ? 4 : 3, out);
            clock_gettime(CLOCK_MONOTONIC, &t1);
            if (st != 0) { fprintf(stderr, "doStep %d\n", st); return 5; }
            us[rep * n + k] = (double)(t1.tv_sec - t0.tv_sec) * 1e6 + (double)(t1.tv_nsec - t0.tv_nsec) * 1e-3;
            if (iter_vr >= 0 && rep == 0) { iters += out[3]; if (out[3] > iter_max) iter_max = out[3]; }
        }
        freei(c);
    }
    double sum = 0; for (int k = 0; k < n * repeat; k++) sum += us[k];
    qsort(us, (size_t)(n * repeat), sizeof(double), cmp);
    printf("%.3f %.3f %.3f %.3f %.0f\n", sum / (n * repeat), us[(int)(0.99 * (n * repeat - 1))], us[n * repeat - 1],
           iters / n, iter_max);
    return 0;
}
