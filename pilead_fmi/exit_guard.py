"""A plant run in this process (``--in-process``) that ends the process is no success.

An FMU that calls ``exit(0)`` in its doStep ended the tool with exit 0 and no line: a green
CI job for a session that never finished. While :func:`guarding` is in force, a C-level
exit handler (registered with the C library's ``atexit``, which ``exit()`` runs and the
tool's own end, by ``os._exit``, does not) says so on stderr and exits with
:data:`~pilead_fmi.errors.CANNOT_FINISH` instead. The handler is a few lines of C compiled
once into the cache: a Python callback cannot run there, since ``exit()`` also runs after a
normal interpreter's finalisation. An FMU that calls ``_exit`` or kills itself escapes any
handler: run such a one supervised (the default).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
from collections.abc import Iterator

from .errors import CANNOT_FINISH, InputError

__all__ = ["guarding"]

log = logging.getLogger(__name__)

SOURCE = r"""
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
static volatile int armed;
static char line[2048];
static size_t length;
static int registered;
static void guard(void) {
    if (armed) {
        ssize_t ignored = write(2, line, length);
        (void)ignored;
        _exit(EXIT_CODE);
    }
}
int pilead_guard_arm(const char *text) {
    length = strlen(text);
    if (length > sizeof line) length = sizeof line;
    memcpy(line, text, length);
    if (!registered) {
        if (atexit(guard) != 0) return -1;
        registered = 1;
    }
    armed = 1;
    return 0;
}
void pilead_guard_disarm(void) { armed = 0; }
""".replace("EXIT_CODE", str(CANNOT_FINISH))

_LIB: list[ctypes.CDLL] = []


def _library() -> ctypes.CDLL:
    """The guard's shared library, compiled once per source into the cache."""
    if _LIB:
        return _LIB[0]
    from .build import shared_library

    path = shared_library("guard", "exit_guard", SOURCE, "the exit guard", opt="-O1")
    lib = ctypes.CDLL(str(path))
    lib.pilead_guard_arm.argtypes = [ctypes.c_char_p]
    lib.pilead_guard_arm.restype = ctypes.c_int
    lib.pilead_guard_disarm.restype = None
    _LIB.append(lib)
    return lib


@contextlib.contextmanager
def guarding(line: str) -> Iterator[bool]:
    """Inside, a C ``exit()`` (the plant's: nothing of ours calls it) prints ``line`` and
    exits with 3 whatever code the plant gave; yields whether the guard is set (not where
    no C compiler is at hand: then a warning says so)."""
    try:
        lib = _library()
        ok = lib.pilead_guard_arm((line + "\n").encode(errors="replace")) == 0
    except (InputError, OSError) as exc:
        log.warning("an in-process FMU that ends the process cannot be told from a success "
                    "here (%s): run it supervised, without --in-process", exc)
        lib, ok = None, False
    try:
        yield ok
    finally:
        if lib is not None:
            lib.pilead_guard_disarm()
