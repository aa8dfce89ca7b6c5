/* A minimal FMI 2.0 co-simulation host in C, for tests: no Python in the host, so pythonfmu starts its own
 * interpreter. Usage: fmi_c_host LIBRARY RESOURCE_URI GUID free|leak
 * Runs setup, initialisation, three steps, a deserialisation of bytes that are not a state, fmi2SetFMUstate
 * with the result, one more step; prints "<call> <status>" per call; then frees the instance or not and exits. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *Component;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocate)(size_t, size_t);
    void (*release)(void *);
    void *step_finished;
    void *environment;
} Callbacks;

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    va_list args;
    va_start(args, message);
    printf("log %d: ", status);
    vprintf(message, args);
    printf("\n");
    va_end(args);
}

static void *symbol(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        printf("missing %s\n", name);
        exit(3);
    }
    return f;
}

int main(int argc, char **argv) {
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
        symbol(lib, "fmi2Instantiate");
    int (*setup)(Component, int, double, double, int, double) = symbol(lib, "fmi2SetupExperiment");
    int (*enter)(Component) = symbol(lib, "fmi2EnterInitializationMode");
    int (*leave)(Component) = symbol(lib, "fmi2ExitInitializationMode");
    int (*step)(Component, double, double, int) = symbol(lib, "fmi2DoStep");
    int (*deserialize)(Component, const char *, size_t, void **) = symbol(lib, "fmi2DeSerializeFMUstate");
    int (*set_state)(Component, void *) = symbol(lib, "fmi2SetFMUstate");
    int (*terminate)(Component) = symbol(lib, "fmi2Terminate");
    void (*free_instance)(Component) = symbol(lib, "fmi2FreeInstance");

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
