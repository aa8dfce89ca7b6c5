/* A fixed-step FMI 2.0 co-simulation master in C for a plant FMU and a controller FMU: no Python in the process.
 *
 *   fmi_c_loop PLANT_LIB PLANT_GUID PLANT_RESOURCES CTRL_LIB CTRL_GUID CTRL_RESOURCES SCHEDULE REPEAT [print]
 *
 * The coupling is the one of a fixed-step (Jacobi) master with communication step te: at every t_k = k te (never
 * accumulated) it reads the plant's flows q[i] and the controller's openings u[i], applies the plant changes due
 * at sample k, sets the plant's beta[i] = u[i] and the controller's y[i] = q[i] and r[i] (the set-points in force),
 * then steps both from t_k by te. A controller output computed in the step from t_k therefore reaches the plant at
 * t_k+1: our master's io_delay_samples = 1.
 *
 * SCHEDULE is a text file of whitespace-separated fields:
 *   loops N te TE steps K
 *   plant-beta VR1 .. VRN      value references of the plant's beta[i]
 *   plant-q    VR1 .. VRN      of the plant's q[i]
 *   ctrl-y     VR1 .. VRN      of the controller's y[i]
 *   ctrl-r     VR1 .. VRN      of the controller's r[i]
 *   ctrl-u     VR1 .. VRN      of the controller's u[i]
 *   record M VR1 .. VRM        plant outputs printed per sample
 *   start VR VALUE             a plant start value, set in initialisation mode (any number of lines)
 *   set K VR VALUE             a plant value set at sample K, before the step from t_K (in sample order)
 *   r K V1 .. VN               the set-points from sample K on (in sample order; the first one at K = 0)
 *   end
 * Prints, with "print", per sample of the first pass "row k t u1 .. uN rec1 .. recM" (u: the openings applied over
 * [t_k, t_k+1), rec: the recorded plant outputs at t_k; 17 significant digits); then "python-in-process yes|no"
 * (from /proc/self/maps) and "loop-seconds MEAN MIN" (wall time of a whole run, instantiation to free, over REPEAT
 * passes). Exit status: 0, 2 for bad arguments or a bad schedule (the field named on stderr), 3 when a library or
 * symbol is missing, 5 when an FMU call does not answer fmi2OK (the call and the sample named on stderr). */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define MAX_LOOPS 32
#define MAX_RECORD 64

typedef void *Component;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocate)(size_t, size_t);
    void (*release)(void *);
    void *step_finished;
    void *environment;
} Callbacks;

typedef Component (*inst_t)(const char *, int, const char *, const char *, const Callbacks *, int, int);
typedef int (*setup_t)(Component, int, double, double, int, double);
typedef int (*call_t)(Component);
typedef int (*setr_t)(Component, const unsigned *, size_t, const double *);
typedef int (*getr_t)(Component, const unsigned *, size_t, double *);
typedef int (*step_t)(Component, double, double, int);
typedef void (*free_t)(Component);

typedef struct {
    inst_t instantiate;
    setup_t setup;
    call_t enter, exit_init, terminate;
    setr_t set;
    getr_t get;
    step_t step;
    free_t free_instance;
} Api;

typedef struct {
    int k;
    unsigned vr;
    double value;
} Change;

typedef struct {
    int n, steps, n_rec, n_start, n_set, n_r;
    double te;
    unsigned beta[MAX_LOOPS], q[MAX_LOOPS], y[MAX_LOOPS], r[MAX_LOOPS], u[MAX_LOOPS], rec[MAX_RECORD];
    Change *start, *set;
    int *r_k;
    double *r_v;
} Schedule;

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    (void)env; (void)category;
    if (status < 1) return;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "log %s %d: ", name, status);
    vfprintf(stderr, message, args);
    fprintf(stderr, "\n");
    va_end(args);
}

static void *symbol(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing %s\n", name);
        exit(3);
    }
    return f;
}

static Api load(const char *path) {
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "cannot load %s: %s\n", path, dlerror());
        exit(3);
    }
    Api a;
    a.instantiate = (inst_t)symbol(lib, "fmi2Instantiate");
    a.setup = (setup_t)symbol(lib, "fmi2SetupExperiment");
    a.enter = (call_t)symbol(lib, "fmi2EnterInitializationMode");
    a.exit_init = (call_t)symbol(lib, "fmi2ExitInitializationMode");
    a.terminate = (call_t)symbol(lib, "fmi2Terminate");
    a.set = (setr_t)symbol(lib, "fmi2SetReal");
    a.get = (getr_t)symbol(lib, "fmi2GetReal");
    a.step = (step_t)symbol(lib, "fmi2DoStep");
    a.free_instance = (free_t)symbol(lib, "fmi2FreeInstance");
    return a;
}

static void bad(const char *field, const char *expected) {
    fprintf(stderr, "schedule: %s: expected %s\n", field, expected);
    exit(2);
}

static void word(FILE *f, const char *expected) {
    char w[32];
    if (fscanf(f, "%31s", w) != 1 || strcmp(w, expected) != 0) bad(expected, "this keyword here");
}

static int integer(FILE *f, const char *field, int lo, int hi) {
    int v;
    if (fscanf(f, "%d", &v) != 1 || v < lo || v > hi) {
        char range[64];
        snprintf(range, sizeof range, "an integer in [%d, %d]", lo, hi);
        bad(field, range);
    }
    return v;
}

static double number(FILE *f, const char *field) {
    double v;
    if (fscanf(f, "%lf", &v) != 1) bad(field, "a number");
    return v;
}

static void vrs(FILE *f, const char *field, int n, unsigned *out) {
    word(f, field);
    for (int i = 0; i < n; i++) out[i] = (unsigned)integer(f, field, 0, 2147483647);
}

static void *grow(void *p, int count, size_t size) {
    void *q = realloc(p, size * (size_t)(count + 1));
    if (!q) {
        fprintf(stderr, "out of memory\n");
        exit(2);
    }
    return q;
}

static Schedule read_schedule(const char *path) {
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "cannot open %s\n", path);
        exit(2);
    }
    Schedule s;
    memset(&s, 0, sizeof s);
    word(f, "loops");
    s.n = integer(f, "loops", 1, MAX_LOOPS);
    word(f, "te");
    s.te = number(f, "te");
    if (!(s.te > 0.0)) bad("te", "a number > 0");
    word(f, "steps");
    s.steps = integer(f, "steps", 1, 100000000);
    vrs(f, "plant-beta", s.n, s.beta);
    vrs(f, "plant-q", s.n, s.q);
    vrs(f, "ctrl-y", s.n, s.y);
    vrs(f, "ctrl-r", s.n, s.r);
    vrs(f, "ctrl-u", s.n, s.u);
    word(f, "record");
    s.n_rec = integer(f, "record", 0, MAX_RECORD);
    for (int i = 0; i < s.n_rec; i++) s.rec[i] = (unsigned)integer(f, "record", 0, 2147483647);
    char w[32];
    while (fscanf(f, "%31s", w) == 1 && strcmp(w, "end") != 0) {
        if (strcmp(w, "start") == 0) {
            s.start = grow(s.start, s.n_start, sizeof(Change));
            s.start[s.n_start].k = 0;
            s.start[s.n_start].vr = (unsigned)integer(f, "start", 0, 2147483647);
            s.start[s.n_start++].value = number(f, "start");
        } else if (strcmp(w, "set") == 0) {
            int k = integer(f, "set", s.n_set ? s.set[s.n_set - 1].k : 0, s.steps - 1);
            s.set = grow(s.set, s.n_set, sizeof(Change));
            s.set[s.n_set].k = k;
            s.set[s.n_set].vr = (unsigned)integer(f, "set", 0, 2147483647);
            s.set[s.n_set++].value = number(f, "set");
        } else if (strcmp(w, "r") == 0) {
            int k = s.n_r ? integer(f, "r", s.r_k[s.n_r - 1] + 1, s.steps - 1) : integer(f, "r (the first)", 0, 0);
            s.r_k = grow(s.r_k, s.n_r, sizeof(int));
            s.r_v = realloc(s.r_v, sizeof(double) * (size_t)(s.n * (s.n_r + 1)));
            if (!s.r_v) bad("r", "memory");
            s.r_k[s.n_r] = k;
            for (int i = 0; i < s.n; i++) s.r_v[s.n_r * s.n + i] = number(f, "r");
            s.n_r++;
        } else {
            fprintf(stderr, "schedule: unknown keyword '%s': expected start, set, r or end\n", w);
            exit(2);
        }
    }
    if (strcmp(w, "end") != 0) bad("end", "the last keyword");
    if (s.n_r == 0) bad("r", "at least one line, at sample 0");
    fclose(f);
    return s;
}

static void check(int status, const char *call, int k) {
    if (status != 0) {
        fprintf(stderr, "%s at sample %d: status %d\n", call, k, status);
        exit(5);
    }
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

/* One closed-loop run from t = 0 to steps te; prints the rows when print_rows. */
static void run(const Schedule *s, const Api *p, const Api *c, char **argv, int print_rows) {
    Callbacks cb = {logger, calloc, free, NULL, NULL};
    Component plant = p->instantiate("plant", 1, argv[2], argv[3], &cb, 0, 0);
    Component ctrl = c->instantiate("controller", 1, argv[5], argv[6], &cb, 0, 0);
    if (!plant || !ctrl) {
        fprintf(stderr, "fmi2Instantiate of the %s returned NULL\n", plant ? "controller" : "plant");
        exit(5);
    }
    int n = s->n;
    check(p->setup(plant, 0, 0.0, 0.0, 0, 0.0), "plant fmi2SetupExperiment", 0);
    check(c->setup(ctrl, 0, 0.0, 0.0, 0, 0.0), "controller fmi2SetupExperiment", 0);
    check(p->enter(plant), "plant fmi2EnterInitializationMode", 0);
    check(c->enter(ctrl), "controller fmi2EnterInitializationMode", 0);
    for (int j = 0; j < s->n_start; j++)
        check(p->set(plant, &s->start[j].vr, 1, &s->start[j].value), "plant fmi2SetReal (start value)", 0);
    check(p->exit_init(plant), "plant fmi2ExitInitializationMode", 0);
    check(c->exit_init(ctrl), "controller fmi2ExitInitializationMode", 0);
    double q[MAX_LOOPS], u[MAX_LOOPS], rec[MAX_RECORD];
    const double *r = s->r_v;
    int next_set = 0, next_r = 1;
    for (int k = 0; k < s->steps; k++) {
        double t = (double)k * s->te;
        check(p->get(plant, s->q, (size_t)n, q), "plant fmi2GetReal (q)", k);
        check(c->get(ctrl, s->u, (size_t)n, u), "controller fmi2GetReal (u)", k);
        for (; next_set < s->n_set && s->set[next_set].k == k; next_set++)
            check(p->set(plant, &s->set[next_set].vr, 1, &s->set[next_set].value), "plant fmi2SetReal (set)", k);
        if (next_r < s->n_r && s->r_k[next_r] == k) r = s->r_v + n * next_r++;
        check(p->set(plant, s->beta, (size_t)n, u), "plant fmi2SetReal (beta)", k);
        check(c->set(ctrl, s->y, (size_t)n, q), "controller fmi2SetReal (y)", k);
        check(c->set(ctrl, s->r, (size_t)n, r), "controller fmi2SetReal (r)", k);
        if (print_rows) {
            check(p->get(plant, s->rec, (size_t)s->n_rec, rec), "plant fmi2GetReal (record)", k);
            printf("row %d %.17g", k, t);
            for (int i = 0; i < n; i++) printf(" %.17g", u[i]);
            for (int i = 0; i < s->n_rec; i++) printf(" %.17g", rec[i]);
            printf("\n");
        }
        check(c->step(ctrl, t, s->te, 1), "controller fmi2DoStep", k);
        check(p->step(plant, t, s->te, 1), "plant fmi2DoStep", k);
    }
    check(p->terminate(plant), "plant fmi2Terminate", s->steps);
    check(c->terminate(ctrl), "controller fmi2Terminate", s->steps);
    p->free_instance(plant);
    c->free_instance(ctrl);
}

int main(int argc, char **argv) {
    if (argc < 9) {
        fprintf(stderr, "usage: fmi_c_loop PLANT_LIB PLANT_GUID PLANT_RESOURCES CTRL_LIB CTRL_GUID CTRL_RESOURCES "
                        "SCHEDULE REPEAT [print]\n");
        return 2;
    }
    int repeat = atoi(argv[8]);
    if (repeat < 1) {
        fprintf(stderr, "REPEAT: expected an integer >= 1, got '%s'\n", argv[8]);
        return 2;
    }
    int print_rows = argc > 9 && strcmp(argv[9], "print") == 0;
    Schedule s = read_schedule(argv[7]);
    Api p = load(argv[1]), c = load(argv[4]);
    double sum = 0.0, best = 1e300;
    for (int pass = 0; pass < repeat; pass++) {
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        run(&s, &p, &c, argv, print_rows && pass == 0);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        double sec = (double)(t1.tv_sec - t0.tv_sec) + (double)(t1.tv_nsec - t0.tv_nsec) * 1e-9;
        sum += sec;
        if (sec < best) best = sec;
    }
    printf("python-in-process %s\n", python_in_process() ? "yes" : "no");
    printf("loop-seconds %.9f %.9f\n", sum / repeat, best);
    free(s.start);
    free(s.set);
    free(s.r_k);
    free(s.r_v);
    return 0;
}
