/*
 * A test plant that misbehaves on request: an integrator y' = K (u + d) that returns an
 * error (or any status it is given), crashes (a real segmentation fault), hangs, or refuses short communication
 * steps, at the times its parameters name. Built by the same builder and glue as the
 * real models; used by the tests of bad input and of batch isolation.
 */
#define MODEL_NAME "faulty"
#define MODEL_DESCRIPTION "Integrator that fails on request (tests only)"
#define MODEL_STOP_TIME 1.0

#define MODEL_VARIABLES(X)                                                                     \
    X(time, REAL, INDEPENDENT, CONTINUOUS, "s", 0.0, NAN, NAN, "Simulation time")              \
    X(u, REAL, INPUT, CONTINUOUS, "V", 0.0, NAN, NAN, "Input")                                 \
    X(d, REAL, INPUT, CONTINUOUS, "V", 0.0, NAN, NAN, "Disturbance input")                     \
    X(y, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "Output")                               \
    X(K, REAL, PARAMETER, FIXED, "m/(V.s)", 0.07, -1e3, 1e3, "Integrator gain")                 \
    X(fail_time, REAL, PARAMETER, FIXED, "s", INFINITY, 0.0, INFINITY, "Fail from here")     \
    X(fail_status, REAL, PARAMETER, FIXED, "1", 3.0, 0.0, 100.0,                                \
      "The status a failing step returns (3: error; any value, to test the importer)")        \
    X(crash_time, REAL, PARAMETER, FIXED, "s", INFINITY, 0.0, INFINITY, "Segfault from here")   \
    X(hang_time, REAL, PARAMETER, FIXED, "s", INFINITY, 0.0, INFINITY, "Loop forever from here") \
    X(min_step, REAL, PARAMETER, FIXED, "s", 0.0, 0.0, 1.0,                                   \
      "Refuse communication steps shorter than this")                                         \
    X(chatter, REAL, PARAMETER, FIXED, "1", 0.0, 0.0, 1.0,                                    \
      "Print a banner to stdout and stderr at every initialisation, as some exporters do")    \
    X(invert, BOOLEAN, PARAMETER, FIXED, "", 0.0, NAN, NAN,                                   \
      "Integrate -K (u + d) instead (a Boolean parameter, for the tests)")                    \
    X(exit_time, REAL, PARAMETER, FIXED, "s", INFINITY, 0.0, INFINITY,                         \
      "End the whole process by exit(exit_code) from here, as a careless FMU does")           \
    X(exit_code, REAL, PARAMETER, FIXED, "1", 0.0, 0.0, 255.0, "The code exit_time exits with") \
    X(forks, REAL, PARAMETER, FIXED, "1", 0.0, 0.0, 64.0,                                     \
      "Fork this many children at initialisation, which sleep until killed")                 \
    X(step_print, REAL, PARAMETER, FIXED, "1", 0.0, 0.0, 1e7,                                 \
      "Print this many bytes to stdout at every step (a chatty FMU)")                        \
    X(step_log, REAL, PARAMETER, FIXED, "1", 0.0, 0.0, 1.0,                                   \
      "Log the commanded u at every step in category logDebug (OK status: seen with "         \
      "debug logging on), as a drive explains a refusal before it fails")                    \
    X(nan_time, REAL, PARAMETER, FIXED, "s", INFINITY, 0.0, INFINITY,                          \
      "The output is NaN from here (a model whose solver broke down)")

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "pilead_model.h"

PILEAD_DEFINE_MODEL

Status model_initialize(Instance *inst) {
    V(y) = 0.0;
    for (int i = 0; i < (int)V(forks); i++) {
        if (fork() == 0) {
            for (;;) pause(); /* a helper process the FMU never ends */
        }
    }
    if (V(chatter) != 0.0) {
        /* An exporter's banner, with the colour codes some of them use. */
        printf("\033[1;32mfaulty solver\033[0m: initialised\n");
        printf("faulty solver: tolerance 1e-6\n");
        fflush(stdout);
        fprintf(stderr, "faulty solver: a word on stderr\n");
    }
    return ST_OK;
}

Status model_do_step(Instance *inst, double t, double h) {
    if (V(step_log) != 0.0)
        log_message(inst, ST_OK, "logDebug", "commanded u = %.4g V at t = %.4g s", V(u), t);
    if (V(step_print) > 0.0) {
        static char line[4096];
        size_t n = (size_t)V(step_print);
        while (n > 0) {
            size_t k = n < sizeof line ? n : sizeof line;
            memset(line, 'x', k);
            line[k - 1] = '\n';
            fwrite(line, 1, k, stdout);
            n -= k;
        }
    }
    if (t >= V(exit_time)) exit((int)V(exit_code));
    if (h < V(min_step)) {
        log_message(inst, ST_ERROR, "logStatusError",
                    "communication step %g s is below this FMU's minimum of %g s", h, V(min_step));
        return ST_ERROR;
    }
    if (t >= V(fail_time)) {
        log_message(inst, ST_ERROR, "logStatusError", "simulated failure at t = %g s", t);
        return (Status)V(fail_status);
    }
    if (t >= V(crash_time)) {
        volatile int *null = (volatile int *)0;
        *null = 1; /* a real segmentation fault */
    }
    if (t >= V(hang_time)) {
        for (volatile unsigned long k = 0;; k++) {
        }
    }
    V(y) += (V(invert) != 0.0 ? -h : h) * V(K) * (V(u) + V(d));
    if (t >= V(nan_time)) V(y) = NAN;
    return ST_OK;
}

void model_free(Instance *inst) { (void)inst; }
