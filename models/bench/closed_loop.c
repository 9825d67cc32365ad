/*
 * The closed loop of pilead_fmi.kernel.run_fmi2, written in C, for `pilead-fmi bench`.
 *
 * It loads the very FMI 2.0 binary that the Python fast path calls, instantiates it,
 * sets the same start values, and runs the same tick: read the recorded outputs and
 * flags, check the safety envelope, compute the state-space controller, write u (and the
 * disturbance), doStep. The arithmetic follows kernel.control_step term by term and in
 * the same order, and it is compiled with the FMU's own flags (no FMA contraction, no
 * fast math), so that its trace is bit for bit the fast path's: the bench compares them.
 * Only the tick loop is timed (clock_gettime, CLOCK_MONOTONIC); loading, instantiation,
 * reading the input and writing the trace are outside the clock.
 *
 * usage: closed_loop BINARY GUID RESOURCE_URI INPUT OUTPUT REPEAT
 *
 * INPUT (written by pilead_fmi.bench, native byte order, read field by field):
 *   char[8]  "PLBENCH1"
 *   int64    n_ticks, n_state, n_out, n_flag, n_in, n_start, contact_col
 *   double   dt, D, u_min, u_max, u_ff, y_min, y_max, u_abs_max
 *   int64    vr_out[n_out], vr_flag[n_flag], vr_in[n_in]
 *   n_start x { int64 vr, int64 kind (0 Real, 1 Boolean, 2 Integer), double value }
 *   double   A[n_state * n_state] (row major), B[n_state], C[n_state], Kaw[n_state]
 *   double   r[n_ticks], d[n_ticks]
 *
 * OUTPUT (the trace of the last repetition, all n_ticks rows; past an abort y, u and e
 * stay NaN and fl 0, as the Python side preallocates them):
 *   double   y[n_ticks * n_out] (row major), fl[n_ticks * n_flag], u[n_ticks], e[n_ticks]
 *
 * stdout: one line "elapsed SECONDS" per repetition, then "done TICKS CODE STATUS" of the
 * last one (CODE as in pilead_fmi.kernel: 0 ran to the end, 1 non-finite output,
 * 2 travel, 3 contact, 4 |u| limit, 5 FMU status). Exit 0, or 2 with a message on stderr
 * when the binary, the input or the FMU's set-up fails.
 */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2FunctionTypes.h"

enum { OK, NONFINITE, TRAVEL, CONTACT, U_LIMIT, FMU_STATUS };

typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2SetBooleanTYPE *set_bool;
    fmi2GetBooleanTYPE *get_bool;
    fmi2SetIntegerTYPE *set_int;
    fmi2DoStepTYPE *do_step;
} Api;

typedef struct {
    int64_t n, ns, n_out, n_flag, n_in, n_start, contact_col;
    double dt, D, u_min, u_max, u_ff, y_min, y_max, u_abs_max;
    fmi2ValueReference *vr_out, *vr_flag, *vr_in;
    int64_t *start_vr, *start_kind;
    double *start_value;
    double *A, *B, *C, *Kaw, *r, *d;
} Setup;

static void die(const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    fputs("closed_loop: ", stderr);
    vfprintf(stderr, fmt, args);
    fputc('\n', stderr);
    va_end(args);
    exit(2);
}

/* The FMU's warnings and errors go to stderr; the bench shows them if the run fails. */
static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    if (status == fmi2OK) return;
    fprintf(stderr, "closed_loop: FMU %s [%s] %s\n", name ? name : "", category ? category : "",
            message ? message : "");
}

static void *xmalloc(size_t count, size_t size) {
    void *p = malloc(count ? count * size : 1);
    if (!p) die("out of memory");
    return p;
}

static void read_exact(FILE *f, void *dst, size_t size, size_t count) {
    if (count && fread(dst, size, count, f) != count) die("the input file is truncated");
}

static int64_t read_i64(FILE *f) {
    int64_t v;
    read_exact(f, &v, sizeof v, 1);
    return v;
}

static double read_f64(FILE *f) {
    double v;
    read_exact(f, &v, sizeof v, 1);
    return v;
}

static double *read_doubles(FILE *f, int64_t count) {
    double *p = xmalloc((size_t)count, sizeof *p);
    read_exact(f, p, sizeof *p, (size_t)count);
    return p;
}

static fmi2ValueReference *read_vrs(FILE *f, int64_t count) {
    fmi2ValueReference *p = xmalloc((size_t)count, sizeof *p);
    for (int64_t j = 0; j < count; j++) p[j] = (fmi2ValueReference)read_i64(f);
    return p;
}

static void read_setup(const char *path, Setup *s) {
    FILE *f = fopen(path, "rb");
    if (!f) die("cannot open the input file %s", path);
    char magic[8];
    read_exact(f, magic, 1, 8);
    if (memcmp(magic, "PLBENCH1", 8) != 0) die("%s is not a bench input file", path);
    s->n = read_i64(f);
    s->ns = read_i64(f);
    s->n_out = read_i64(f);
    s->n_flag = read_i64(f);
    s->n_in = read_i64(f);
    s->n_start = read_i64(f);
    s->contact_col = read_i64(f);
    if (s->n < 1 || s->ns < 0 || s->n_out < 1 || s->n_flag < 0 || s->n_in < 1 || s->n_in > 2 ||
        s->n_start < 0)
        die("the input file has bad sizes");
    s->dt = read_f64(f);
    s->D = read_f64(f);
    s->u_min = read_f64(f);
    s->u_max = read_f64(f);
    s->u_ff = read_f64(f);
    s->y_min = read_f64(f);
    s->y_max = read_f64(f);
    s->u_abs_max = read_f64(f);
    s->vr_out = read_vrs(f, s->n_out);
    s->vr_flag = read_vrs(f, s->n_flag);
    s->vr_in = read_vrs(f, s->n_in);
    s->start_vr = xmalloc((size_t)s->n_start, sizeof(int64_t));
    s->start_kind = xmalloc((size_t)s->n_start, sizeof(int64_t));
    s->start_value = xmalloc((size_t)s->n_start, sizeof(double));
    for (int64_t j = 0; j < s->n_start; j++) {
        s->start_vr[j] = read_i64(f);
        s->start_kind[j] = read_i64(f);
        s->start_value[j] = read_f64(f);
    }
    s->A = read_doubles(f, s->ns * s->ns);
    s->B = read_doubles(f, s->ns);
    s->C = read_doubles(f, s->ns);
    s->Kaw = read_doubles(f, s->ns);
    s->r = read_doubles(f, s->n);
    s->d = read_doubles(f, s->n);
    fclose(f);
}

static void *symbol(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) die("the FMU binary lacks %s", name);
    return p;
}

static void load(const char *binary, Api *api) {
    void *lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    if (!lib) die("cannot load %s: %s", binary, dlerror());
    /* POSIX guarantees that a data pointer from dlsym converts to a function pointer. */
    api->instantiate = (fmi2InstantiateTYPE *)symbol(lib, "fmi2Instantiate");
    api->free_instance = (fmi2FreeInstanceTYPE *)symbol(lib, "fmi2FreeInstance");
    api->setup_experiment = (fmi2SetupExperimentTYPE *)symbol(lib, "fmi2SetupExperiment");
    api->enter_init = (fmi2EnterInitializationModeTYPE *)symbol(lib, "fmi2EnterInitializationMode");
    api->exit_init = (fmi2ExitInitializationModeTYPE *)symbol(lib, "fmi2ExitInitializationMode");
    api->terminate = (fmi2TerminateTYPE *)symbol(lib, "fmi2Terminate");
    api->set_real = (fmi2SetRealTYPE *)symbol(lib, "fmi2SetReal");
    api->get_real = (fmi2GetRealTYPE *)symbol(lib, "fmi2GetReal");
    api->set_bool = (fmi2SetBooleanTYPE *)symbol(lib, "fmi2SetBoolean");
    api->get_bool = (fmi2GetBooleanTYPE *)symbol(lib, "fmi2GetBoolean");
    api->set_int = (fmi2SetIntegerTYPE *)symbol(lib, "fmi2SetInteger");
    api->do_step = (fmi2DoStepTYPE *)symbol(lib, "fmi2DoStep");
}

/* What pilead_fmi.plant.Plant.reset does on a fresh instance: setupExperiment at t = 0,
 * the start values, then initialisation. */
static fmi2Component start(const Api *api, const Setup *s, const char *guid, const char *uri,
                           const fmi2CallbackFunctions *cb) {
    fmi2Component c = api->instantiate("plant", fmi2CoSimulation, guid, uri, cb, fmi2False,
                                       fmi2False);
    if (!c) die("fmi2Instantiate failed");
    if (api->setup_experiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning)
        die("fmi2SetupExperiment failed");
    for (int64_t j = 0; j < s->n_start; j++) {
        fmi2ValueReference vr = (fmi2ValueReference)s->start_vr[j];
        fmi2Status st;
        if (s->start_kind[j] == 1) {
            fmi2Boolean b = s->start_value[j] != 0.0;
            st = api->set_bool(c, &vr, 1, &b);
        } else if (s->start_kind[j] == 2) {
            fmi2Integer i = (fmi2Integer)s->start_value[j];
            st = api->set_int(c, &vr, 1, &i);
        } else {
            st = api->set_real(c, &vr, 1, &s->start_value[j]);
        }
        if (st > fmi2Warning) die("setting the start value of value reference %u failed", vr);
    }
    if (api->enter_init(c) > fmi2Warning) die("fmi2EnterInitializationMode failed");
    if (api->exit_init(c) > fmi2Warning) die("fmi2ExitInitializationMode failed");
    return c;
}

/* kernel.envelope_check */
static int envelope_check(double y, double y_min, double y_max, const double *flags,
                          int64_t contact_col) {
    if (!isfinite(y)) return NONFINITE;
    if (y < y_min || y > y_max) return TRAVEL;
    if (contact_col >= 0 && flags[contact_col] != 0.0) return CONTACT;
    return OK;
}

/* kernel.control_step, the same operations in the same order. */
static double control_step(const Setup *s, double *x, double *xn, double e) {
    const int64_t n = s->ns;
    double u = s->D * e;
    for (int64_t i = 0; i < n; i++) u += s->C[i] * x[i];
    u += s->u_ff;
    /* min(max(u, u_min), u_max) as Python and numba evaluate it: the second argument
     * only when it compares strictly better (fmin/fmax differ for NaN). */
    double u_hi = s->u_min > u ? s->u_min : u;
    double u_sat = s->u_max < u_hi ? s->u_max : u_hi;
    for (int64_t i = 0; i < n; i++) {
        double acc = s->B[i] * e + s->Kaw[i] * (u_sat - u);
        for (int64_t j = 0; j < n; j++) acc += s->A[i * n + j] * x[j];
        xn[i] = acc;
    }
    for (int64_t i = 0; i < n; i++) x[i] = xn[i];
    return u_sat;
}

typedef struct {
    int64_t done;
    int code;
    int status;
} Outcome;

/* kernel.run_fmi2, plus e recorded per tick. */
static Outcome run(const Api *api, fmi2Component c, const Setup *s, double *y, double *fl,
                   double *u, double *e, double *x, double *xn, fmi2Boolean *bools) {
    const size_t n_out = (size_t)s->n_out, n_flag = (size_t)s->n_flag, n_in = (size_t)s->n_in;
    double inp[2] = {0.0, 0.0};
    for (int64_t k = 0; k < s->n; k++) {
        double *yk = y + k * s->n_out;
        double *flk = fl + k * s->n_flag;
        api->get_real(c, s->vr_out, n_out, yk);
        if (n_flag) {
            api->get_bool(c, s->vr_flag, n_flag, bools);
            for (size_t j = 0; j < n_flag; j++) flk[j] = bools[j] != 0 ? 1.0 : 0.0;
        }
        /* e is recorded before the check, so that the tick that aborts has it too, as
         * the Python side's e = r - y_measured over every tick read. */
        double ek = s->r[k] - yk[0];
        e[k] = ek;
        int code = envelope_check(yk[0], s->y_min, s->y_max, flk, s->contact_col);
        if (code != OK) return (Outcome){k + 1, code, 0};
        double uk = control_step(s, x, xn, ek);
        u[k] = uk;
        if (!(fabs(uk) <= s->u_abs_max)) return (Outcome){k + 1, U_LIMIT, 0};
        inp[0] = uk;
        if (n_in > 1) inp[1] = s->d[k];
        api->set_real(c, s->vr_in, n_in, inp);
        fmi2Status status = api->do_step(c, (double)k * s->dt, s->dt, fmi2True);
        if (status > fmi2Warning) return (Outcome){k + 1, FMU_STATUS, (int)status};
    }
    return (Outcome){s->n, OK, 0};
}

static void fill(double *p, size_t count, double value) {
    for (size_t j = 0; j < count; j++) p[j] = value;
}

static double seconds_between(const struct timespec *a, const struct timespec *b) {
    return (double)(b->tv_sec - a->tv_sec) + 1e-9 * (double)(b->tv_nsec - a->tv_nsec);
}

int main(int argc, char **argv) {
    if (argc != 7) die("usage: closed_loop BINARY GUID RESOURCE_URI INPUT OUTPUT REPEAT");
    const char *binary = argv[1], *guid = argv[2], *uri = argv[3], *out_path = argv[5];
    long repeat = strtol(argv[6], NULL, 10);
    if (repeat < 1) die("REPEAT must be at least 1");
    Setup s;
    read_setup(argv[4], &s);
    Api api;
    load(binary, &api);
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};

    /* Every array is allocated and written once before the clock starts, as the Python
     * side's np.full does, so that page faults fall outside the timed loop. */
    const size_t n = (size_t)s.n;
    double *y = xmalloc(n * (size_t)s.n_out, sizeof(double));
    double *fl = xmalloc(n * (size_t)s.n_flag, sizeof(double));
    double *u = xmalloc(n, sizeof(double));
    double *e = xmalloc(n, sizeof(double));
    double *x = xmalloc((size_t)s.ns, sizeof(double));
    double *xn = xmalloc((size_t)s.ns, sizeof(double));
    fmi2Boolean *bools = xmalloc((size_t)(s.n_flag > 0 ? s.n_flag : 1), sizeof(fmi2Boolean));
    Outcome last = {0, OK, 0};
    for (long rep = 0; rep < repeat; rep++) {
        fill(y, n * (size_t)s.n_out, NAN);
        fill(fl, n * (size_t)s.n_flag, 0.0);
        fill(u, n, NAN);
        fill(e, n, NAN);
        fill(x, (size_t)s.ns, 0.0);
        fill(xn, (size_t)s.ns, 0.0);
        fmi2Component c = start(&api, &s, guid, uri, &cb);
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        last = run(&api, c, &s, y, fl, u, e, x, xn, bools);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        printf("elapsed %.9f\n", seconds_between(&t0, &t1));
        api.terminate(c);
        api.free_instance(c);
    }
    printf("done %lld %d %d\n", (long long)last.done, last.code, last.status);

    FILE *f = fopen(out_path, "wb");
    if (!f) die("cannot write %s", out_path);
    int ok = fwrite(y, sizeof(double), n * (size_t)s.n_out, f) == n * (size_t)s.n_out;
    ok = ok && fwrite(fl, sizeof(double), n * (size_t)s.n_flag, f) == n * (size_t)s.n_flag;
    ok = ok && fwrite(u, sizeof(double), n, f) == n;
    ok = ok && fwrite(e, sizeof(double), n, f) == n;
    if (fclose(f) != 0 || !ok) die("cannot write %s", out_path);
    return 0;
}
