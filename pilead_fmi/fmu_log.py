"""The FMU's log messages (its FMI logger callback), bounded at the source.

A chatty FMU logs a message at every step: 10,000 a second of plant time. Through a Python
callback each one cost a call into the interpreter, its decoding and its escaping (2 us or
more a step, as much as the step itself), and zn on such an FMU ran 1.6 times as long. The
callback here is a few lines of C, compiled once into the cache like the exit guard
(:mod:`pilead_fmi.exit_guard`): it formats each message into a fixed slot, keeping the
first :data:`KEEP` and the last :data:`KEEP` of each experiment and a count of the rest,
and Python reads the kept ones (decoded and escaped there, :func:`pilead_fmi.text.
printable`) when the experiment ends or a call fails. Where no C compiler is at hand the
Python callback does the same work, slower.
"""

from __future__ import annotations

import ctypes
import logging
from pathlib import Path

from .errors import InputError

__all__ = ["KEEP", "NativeLog", "native_log"]

log = logging.getLogger(__name__)

KEEP = 64
"""The first and the last messages of an experiment kept, each; the rest are counted. The
error's line quotes the last few (:data:`pilead_fmi.plant.CONTEXT_MESSAGES`)."""

SOURCE = r"""
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#define KEEP KEEP_N
typedef struct { int status; char category[64]; char message[1024]; } Entry;
typedef struct { Entry head[KEEP]; Entry tail[KEEP]; unsigned long long count; } Log;
static Log shared;  /* FMI 3 through fmpy passes no instance environment */
void *pilead_log_new(void) { return calloc(1, sizeof(Log)); }
void pilead_log_free(void *log) { if (log && log != &shared) free(log); }
void *pilead_log_shared(void) { return &shared; }
static Entry *slot(Log *log, int status, const char *category) {
    unsigned long long i = log->count++;
    Entry *e = i < KEEP ? &log->head[i] : &log->tail[(i - KEEP) % KEEP];
    e->status = status;
    snprintf(e->category, sizeof e->category, "%s", category ? category : "");
    return e;
}
void pilead_log_fmi2(void *env, const char *name, int status, const char *category,
                     const char *message, ...) {
    Entry *e = slot(env ? (Log *)env : &shared, status, category);
    va_list args;
    (void)name;
    va_start(args, message);
    if (message) vsnprintf(e->message, sizeof e->message, message, args);
    else e->message[0] = 0;
    va_end(args);
}
void pilead_log_fmi3(void *env, int status, const char *category, const char *message) {
    Entry *e = slot(env ? (Log *)env : &shared, status, category);
    snprintf(e->message, sizeof e->message, "%s", message ? message : "");
}
unsigned long long pilead_log_count(void *log) { return ((Log *)log)->count; }
/* The k-th message kept, in the order logged: the first KEEP, then the last KEEP. */
int pilead_log_entry(void *p, unsigned long long k, const char **category,
                     const char **message) {
    Log *log = p;
    unsigned long long first = log->count < KEEP ? log->count : KEEP, i;
    Entry *e;
    if (k < first) e = &log->head[k];
    else {
        i = (log->count > 2 * KEEP ? log->count - KEEP : KEEP) + (k - first);
        if (i >= log->count) return -1;
        e = &log->tail[(i - KEEP) % KEEP];
    }
    *category = e->category;
    *message = e->message;
    return e->status;
}
void pilead_log_clear(void *log) { ((Log *)log)->count = 0; }
""".replace("KEEP_N", str(KEEP))

_LIB: list[ctypes.CDLL | None] = []


def _library() -> ctypes.CDLL | None:
    """The callback's shared library, compiled once per source into the cache (None where
    it cannot be: the Python callback is used)."""
    if _LIB:
        return _LIB[0]
    try:
        lib = ctypes.CDLL(str(_compiled()))
    except (InputError, OSError) as exc:
        log.debug("the FMU's log goes through Python (%s)", exc)
        lib = None
    if lib is not None:
        vp, ull = ctypes.c_void_p, ctypes.c_ulonglong
        for name, res, args in (("pilead_log_new", vp, []), ("pilead_log_free", None, [vp]),
                                ("pilead_log_shared", vp, []),
                                ("pilead_log_count", ull, [vp]),
                                ("pilead_log_entry", ctypes.c_int,
                                 [vp, ull, ctypes.POINTER(ctypes.c_char_p),
                                  ctypes.POINTER(ctypes.c_char_p)]),
                                ("pilead_log_clear", None, [vp])):
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = res, args
    _LIB.append(lib)
    return lib


def _compiled() -> Path:
    from .build import shared_library

    return shared_library("fmu-log", "fmu_log", SOURCE, "the FMU log callback")


class NativeLog:
    """One FMU instance's log in C: :attr:`env` goes to the FMU as its environment (FMI 2;
    FMI 3 through fmpy shares one per process), :attr:`fmi2` / :attr:`fmi3` are the
    callbacks' addresses, :meth:`take` reads and clears what was kept."""

    def __init__(self, lib: ctypes.CDLL, shared: bool):
        self._lib = lib
        self._shared = shared
        self.env: int = lib.pilead_log_shared() if shared else lib.pilead_log_new()
        if not self.env:
            raise MemoryError("the FMU log's buffer")
        self.fmi2 = ctypes.cast(lib.pilead_log_fmi2, ctypes.c_void_p).value
        self.fmi3 = ctypes.cast(lib.pilead_log_fmi3, ctypes.c_void_p).value
        lib.pilead_log_clear(self.env)

    def take(self) -> tuple[list[tuple[int, bytes, bytes]], int]:
        """The messages kept since the last take (status, category, message), in the order
        logged, and how many between them were not kept."""
        lib, env = self._lib, self.env
        count = lib.pilead_log_count(env)
        if not count:
            return [], 0
        out = []
        cat, msg = ctypes.c_char_p(), ctypes.c_char_p()
        for k in range(min(count, 2 * KEEP)):
            status = lib.pilead_log_entry(env, k, ctypes.byref(cat), ctypes.byref(msg))
            if status < 0:
                break
            out.append((status, cat.value or b"", msg.value or b""))
        lib.pilead_log_clear(env)
        return out, int(count) - len(out)

    def close(self) -> None:
        if self.env and not self._shared:
            self._lib.pilead_log_free(self.env)
        self.env = 0


def native_log(shared: bool = False) -> NativeLog | None:
    """A log in C for one FMU instance, or None where the library cannot be had."""
    lib = _library()
    return NativeLog(lib, shared) if lib is not None else None
