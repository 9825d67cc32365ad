"""Slots: long-lived child processes, each running one scenario at a time.

The child process is what makes a scenario cost only itself when its FMU segfaults, hangs
or raises: a hung C call cannot be cancelled, so the slot kills its child after
``--timeout`` and starts a fresh one for the next scenario; a crash ends only the child.
Children live as long as their slot, so FMUs stay extracted and numba's kernels stay loaded
from one scenario to the next. A slot and its child speak in pickled frames over a pipe;
the child answers ``run`` (:func:`.scenario.run_scenario`) and ``check``
(:func:`.validate.check_specs`).
"""

from __future__ import annotations

import atexit
import contextlib
import faulthandler
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from typing import Any

from .scenario import run_scenario
from .validate import check_specs

STARTUP_TIMEOUT = 300.0
"""Seconds a new child process may take to import the package (not counted in --timeout:
a cold numba cache on a loaded CI runner takes tens of seconds)."""

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "NUMEXPR_NUM_THREADS", "NUMBA_NUM_THREADS")
"""Set to 1 in the children unless already set: N slots each with a BLAS thread pool of N
threads would oversubscribe the cores; the loop itself is single-threaded."""


# -- the frames between a slot and its child ------------------------------------------------

_HEADER = struct.Struct("<Q")


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _send(fd: int, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    _write_all(fd, _HEADER.pack(len(data)) + data)


class SlotDied(Exception):
    """The child process ended while the slot waited for it."""


class SlotTimeout(Exception):
    """The child did not answer in time."""


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SlotTimeout()
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                raise SlotTimeout()
        chunk = os.read(fd, n - len(buf))
        if not chunk:
            raise SlotDied()
        buf += chunk
    return bytes(buf)


def _recv(fd: int, deadline: float | None = None) -> Any:
    (size,) = _HEADER.unpack(_read_exact(fd, _HEADER.size, deadline))
    return pickle.loads(_read_exact(fd, size, deadline))


# -- the child process ------------------------------------------------------------------------

_CHILD = "from pilead_fmi.batch.slots import slot_main; slot_main()"


def _watch_parent() -> None:
    """End this child when its slot's process is gone, even while a C call hangs (ctypes and
    the numba kernel release the GIL, so this thread still runs)."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def slot_main() -> None:
    """The child process of a slot: import once, then answer requests until stdin closes."""
    # The frames use private copies of stdin/stdout; fd 1 then points at stderr, so that an
    # FMU that prints (C printf) cannot corrupt them.
    proto_in, proto_out = os.dup(0), os.dup(1)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    os.dup2(2, 1)
    faulthandler.enable(all_threads=True)
    _watch_parent()
    try:
        # What every scenario needs, imported before the first one.
        from .. import api, kernel, session, tuning  # noqa: F401
    except BaseException:
        _send(proto_out, ("failed", traceback.format_exc(limit=3)))
        return
    with contextlib.suppress(Exception):  # the session log's writer; a scenario says if broken
        from .. import record  # noqa: F401
    _send(proto_out, ("ready", os.getpid()))
    handlers: dict[str, Callable[[Any], Any]] = {"run": run_scenario, "check": check_specs}
    while True:
        try:
            kind, payload = _recv(proto_in)
        except SlotDied:  # the slot closed: leave without the interpreter's slow teardown
            sys.stderr.flush()
            os._exit(0)
        try:
            _send(proto_out, ("ok", handlers[kind](payload)))
        except BaseException as exc:  # the slot reports it; the child lives on
            _send(proto_out, ("raised", f"{type(exc).__name__}: {exc}",
                              traceback.format_exc(limit=5)))


# -- slots: the long-lived child processes ----------------------------------------------------


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    for name in THREAD_VARIABLES:
        env.setdefault(name, "1")
    return env


def _death(returncode: int | None) -> str:
    if returncode is not None and returncode < 0:
        sig = signal.Signals(-returncode)
        return f"its process died of {sig.name} ({signal.strsignal(sig)})"
    return f"its process exited with status {returncode}"


class RemoteError(Exception):
    """A request raised in the child (a bug, not a scenario's failure)."""


class Slot:
    """One executor slot: a child process, started on first use and after it died."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen[bytes] | None = None
        self.ready = False

    def start(self) -> None:
        """Start the child; it imports in the background until the first request."""
        # A session of its own: Ctrl-C in a terminal reaches this process, which ends the
        # children, rather than every child at once in the middle of writing its files.
        self.proc = subprocess.Popen([sys.executable, "-P", "-c", _CHILD],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0,
                                     env=_child_env(), start_new_session=True)
        self.ready = False

    def _alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def call(self, kind: str, payload: Any, timeout: float) -> Any:
        """Send a request and wait up to ``timeout`` s for its answer (startup not counted).

        Raises SlotTimeout (the child is killed) or SlotDied (with the child's fate).
        """
        if not self._alive():
            self.start()
        proc = self.proc
        assert proc is not None and proc.stdin is not None and proc.stdout is not None
        rfd, wfd = proc.stdout.fileno(), proc.stdin.fileno()
        try:
            if not self.ready:
                status, *rest = _recv(rfd, time.monotonic() + STARTUP_TIMEOUT)
                if status != "ready":
                    raise SlotDied(f"the scenario process could not start: {rest[0]}")
                self.ready = True
            _send(wfd, (kind, payload))
            status, *rest = _recv(rfd, time.monotonic() + timeout)
        except SlotTimeout:
            self.kill(dump=True)
            raise
        except (SlotDied, BrokenPipeError, OSError) as exc:
            self.kill()
            detail = str(exc) if isinstance(exc, SlotDied) and str(exc) else ""
            raise SlotDied(detail or _death(proc.returncode)) from None
        if status == "ok":
            return rest[0]
        raise RemoteError(f"{rest[0]}\n{rest[1]}")

    def kill(self, dump: bool = False) -> None:
        """Kill the child; with ``dump``, first SIGABRT, on which faulthandler writes where
        every thread stands to the scenario's stderr log (it works inside a hung C call)."""
        if self.proc is None:
            return
        if dump and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGABRT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=2.0)
        with contextlib.suppress(ProcessLookupError):
            self.proc.kill()
        self.proc.wait()
        self._close_pipes()
        self.ready = False

    def _close_pipes(self) -> None:
        assert self.proc is not None
        for f in (self.proc.stdin, self.proc.stdout):
            if f is not None:
                with contextlib.suppress(OSError):
                    f.close()

    def hang_up(self) -> None:
        """Close the child's input: an idle child leaves at once."""
        if self.proc is not None and self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()

    def close(self) -> None:
        """End the child: it leaves on end-of-input; a hung one is killed."""
        if self.proc is None:
            return
        self.hang_up()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._close_pipes()
        self.proc = None


class SlotPool:
    """The slots of this process: one per concurrent caller, reused from call to call."""

    def __init__(self) -> None:
        self._idle: list[Slot] = []
        self._all: list[Slot] = []
        self._lock = threading.Lock()

    def prestart(self, n: int) -> None:
        """Start ``n`` children now, so that they import while the matrix is checked."""
        with self._lock:
            while len(self._all) < n:
                slot = Slot()
                slot.start()
                self._all.append(slot)
                self._idle.append(slot)

    @contextlib.contextmanager
    def slot(self) -> Iterator[Slot]:
        with self._lock:
            if self._idle:
                s = self._idle.pop(0)
            else:
                s = Slot()
                self._all.append(s)
        try:
            yield s
        finally:
            with self._lock:
                self._idle.append(s)

    def kill_all(self) -> None:
        """Kill every child now, busy or not (an interrupted batch)."""
        with self._lock:
            slots = list(self._all)
        for s in slots:
            s.kill()

    def close(self) -> None:
        with self._lock:
            slots, self._all, self._idle = self._all, [], []
        for s in slots:  # all children leave at once, then each is waited for
            s.hang_up()
        for s in slots:
            s.close()


POOL = SlotPool()
"""This process's slots: the batch command's own, or a Dask worker's."""
atexit.register(POOL.close)


def close_slots() -> int:
    """End this process's children (run on every Dask worker when a batch ends)."""
    n = len(POOL._all)
    POOL.close()
    return n
