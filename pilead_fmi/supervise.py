"""Supervised child processes: where code that may crash or hang runs (an FMU's C calls).

A crash of C code ends its process, and a hung C call cannot be cancelled from inside it;
so whatever calls an FMU runs in a child process that a supervisor here watches. The two
speak in pickled frames over pipes: the supervisor sends ``(kind, payload)``, the child
answers ``("ok", result)`` or ``("raised", ...)``, and while it works it may send
``("beat", what, progress)`` frames from a heartbeat thread. The supervisor kills the child
when its work makes no progress for ``stall`` seconds (or it sends nothing), and reports
a child that died with the signal that killed it. Batch scenarios (:mod:`.batch.slots`) and
the FMU runner of every command (:class:`.runners.ChildRunner`) are both built on this.

The child never writes its frames to fd 1: the protocol uses private copies of the pipes,
and fd 1 and 2 go elsewhere, so an FMU that prints cannot corrupt them.
"""

from __future__ import annotations

import contextlib
import ctypes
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
from collections.abc import Callable, Mapping, MutableMapping
from typing import Any

STARTUP_TIMEOUT = 300.0
"""Seconds a new child process may take to import the package before its first request (a
cold numba cache on a loaded CI runner takes tens of seconds)."""

BEAT_INTERVAL = 0.5
"""Seconds between a busy child's heartbeats."""

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "NUMEXPR_NUM_THREADS", "NUMBA_NUM_THREADS")
"""Set to 1 unless already set, in the children and in the command line's own process
(:func:`one_thread_pools`): the tool spreads its work over the cores in processes of its
own, and a BLAS pool in each would spin against them. The loop itself is single-threaded."""


# -- frames ----------------------------------------------------------------------------------

_HEADER = struct.Struct("<Q")


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def send(fd: int, obj: Any) -> None:
    """Write one frame: the pickled object behind its length."""
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    _write_all(fd, _HEADER.pack(len(data)) + data)


class ChildDied(Exception):
    """The child process ended while the supervisor waited for it."""


class ChildTimeout(Exception):
    """The child answered nothing, or made no progress, in time."""


class RemoteError(Exception):
    """A request raised in the child: ``kind`` is the exception's class name."""

    def __init__(self, kind: str, message: str, trace: str = "", exit_code: int | None = None,
                 error: BaseException | None = None):
        super().__init__(f"{kind}: {message}" + (f"\n{trace}" if trace else ""))
        self.kind = kind
        self.message = message
        self.trace = trace
        self.exit_code = exit_code
        """The exit code of one of our errors (PileadError), else None (a bug)."""
        self.error = error
        """The exception as raised in the child, where it could be pickled."""


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ChildTimeout()
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                raise ChildTimeout()
        k = os.readv(fd, [view[got:]])
        if not k:
            raise ChildDied()
        got += k
    return bytes(buf)


def recv(fd: int, deadline: float | None = None) -> Any:
    """Read one frame; ChildTimeout at ``deadline`` (monotonic), ChildDied at end of file."""
    (size,) = _HEADER.unpack(_read_exact(fd, _HEADER.size, deadline))
    return pickle.loads(_read_exact(fd, size, deadline))


def death(returncode: int | None) -> str:
    """How a child ended, in words."""
    if returncode is not None and returncode < 0:
        sig = signal.Signals(-returncode)
        return f"its process died of {sig.name} ({signal.strsignal(sig)})"
    return f"its process exited with status {returncode}"


# -- the child's side -----------------------------------------------------------------------


class Heartbeat:
    """What the child is doing, for the supervisor: a label and a progress counter.

    The handler sets ``what`` (e.g. "doStep of experiment 12") and ``progress`` (a
    callable returning anything that changes while the work advances, e.g. the tick the
    loop has reached); a thread sends both every BEAT_INTERVAL while a request runs. The
    compiled loop and ctypes calls release the GIL, so the thread runs while they work.
    """

    def __init__(self, out: int, lock: threading.Lock):
        self._out = out
        self._lock = lock
        self.what = ""
        self.progress: Callable[[], Any] = lambda: None
        self.busy = False
        threading.Thread(target=self._run, daemon=True, name="heartbeat").start()

    def _run(self) -> None:
        while True:
            time.sleep(BEAT_INTERVAL)
            if not self.busy:
                continue
            try:
                progress = self.progress()
            except Exception:  # a progress probe must never end the child
                progress = None
            with self._lock:
                if self.busy:
                    _send_or_leave(self._out, ("beat", self.what, progress))

    @contextlib.contextmanager
    def doing(self, what: str, progress: Callable[[], Any] | None = None):
        """Label the work in hand while it runs."""
        before = self.what, self.progress
        self.what, self.progress = what, progress or (lambda: None)
        with self._lock:  # at once: a crash before the next beat still names the work
            _send_or_leave(self._out, ("beat", what, None))
        try:
            yield
        finally:
            self.what, self.progress = before


def _line_buffered() -> None:
    """Whatever code in the child prints reaches fd 1 and 2 line by line, while it runs.

    In a pipe, Python's sys.stdout and the C library's stdout are block-buffered: an FMU
    written in Python (pythonfmu) or one that calls printf without fflush (a solver's
    banner) would reach the session log only when the child exits, or never (os._exit
    leaves the C buffer unwritten)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, ValueError, OSError):
            stream.reconfigure(line_buffering=True)
    with contextlib.suppress(Exception):  # no C library to speak of: nothing to buffer
        libc = ctypes.CDLL(None)
        libc.setvbuf.argtypes = (ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                                 ctypes.c_size_t)
        for name in ("stdout", "__stdoutp"):  # glibc and musl; macOS
            with contextlib.suppress(ValueError):
                libc.setvbuf(ctypes.c_void_p.in_dll(libc, name), None, 1, 0)  # _IOLBF
                break


def _flush_c_stdio() -> None:
    with contextlib.suppress(Exception):
        ctypes.CDLL(None).fflush(None)


PARENT_POLL = 0.1
"""Seconds between a child's looks at whether its supervisor is gone (a getppid: free)."""


def _watch_parent() -> None:
    """End this child, and whatever its FMU forked, when its supervisor is gone (killed),
    even while a C call hangs: the child leads a process group of its own (see
    :meth:`Child.start`), which goes whole."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL)
            if os.getppid() != parent:
                _leave(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _send_or_leave(fd: int, message: Any) -> None:
    """Send to the supervisor; where it is gone (killed: the pipe is broken), leave at once
    and without a word, rather than print a BrokenPipeError's traceback to a terminal
    that is no longer the batch's."""
    try:
        send(fd, message)
    except OSError:
        _leave(1)


def _leave(code: int) -> None:
    """End this child now, with whatever its FMU forked: the child leads a process group
    of its own (:meth:`Child.start`), which goes whole (this process with it, by SIGKILL,
    once its output is flushed)."""
    if os.getpgrp() == os.getpid():
        with contextlib.suppress(OSError):
            os.killpg(os.getpid(), signal.SIGKILL)
    os._exit(code)


def _portable(exc: BaseException) -> BaseException | None:
    """The exception itself where it survives pickling (ours do, with their fields)."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return None
    return exc


def serve(handlers: Mapping[str, Callable[..., Any]], setup: Callable[[], Any] | None = None,
          output: int | None = None) -> None:
    """The child's main loop: answer requests until the supervisor closes the input.

    ``setup`` runs first (the imports every request needs); its failure is reported and
    ends the child. Each handler is called as ``handler(payload, beat)``. ``output`` is
    the file descriptor that fd 1 and 2 (C code's stdout and stderr, and faulthandler's
    report of a crash) are redirected to; None sends fd 1 to fd 2.
    """
    proto_in, proto_out = os.dup(0), os.dup(1)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    if output is not None:
        os.dup2(output, 1)
        os.dup2(output, 2)
    else:
        os.dup2(2, 1)
    _line_buffered()
    faulthandler.enable(all_threads=True)
    _watch_parent()
    lock = threading.Lock()
    try:
        ready = setup() if setup else None
    except BaseException:
        _send_or_leave(proto_out, ("failed", traceback.format_exc(limit=3)))
        return
    beat = Heartbeat(proto_out, lock)
    with lock:
        _send_or_leave(proto_out, ("ready", os.getpid(), ready))
    while True:
        try:
            kind, payload = recv(proto_in)
        except ChildDied:  # the supervisor closed: leave without the slow teardown
            sys.stdout.flush()
            sys.stderr.flush()
            _flush_c_stdio()
            _leave(0)
        beat.busy = True
        try:
            answer: tuple = ("ok", handlers[kind](payload, beat))
        except BaseException as exc:  # the supervisor reports it; the child lives on
            answer = ("raised", type(exc).__name__, str(exc), traceback.format_exc(limit=8),
                      getattr(exc, "exit_code", None), _portable(exc))
        with lock:
            beat.busy = False
            _send_or_leave(proto_out, answer)


# -- the supervisor's side ------------------------------------------------------------------


def one_thread_pools(env: MutableMapping[str, str]) -> MutableMapping[str, str]:
    """``env`` with each of :data:`THREAD_VARIABLES` set to 1 where it is not set.

    Applied to ``os.environ`` before numpy is imported, it holds for this process too: an
    OpenBLAS pool of two threads, its threads spinning while the figure process draws on
    the other core, made the detrending of a replay's 45 traces (two ``np.dot`` each) 16 times
    slower: 0.64 s against 0.04 s, measured with cProfile."""
    for name in THREAD_VARIABLES:
        env.setdefault(name, "1")
    return env


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    one_thread_pools(env)
    return env


class Child:
    """A supervised child process running ``entry`` (Python code that calls :func:`serve`).

    Started on first use and after it died. ``stderr`` is where the child's own stderr goes:
    None (this process's), ``subprocess.DEVNULL``, or a file descriptor handed over at the
    start (the caller then closes its copy, as the plant's output pump does). A child of a
    handed-over descriptor is started once: after its death that number may be another
    file's, so its death is reported instead.
    """

    def __init__(self, entry: str, stderr: int | None = None):
        self.entry = entry
        self.stderr = stderr
        self.proc: subprocess.Popen[bytes] | None = None
        self.ready = False
        self.ready_info: Any = None
        self.last_beat: tuple[str, Any] | None = None
        self._once = stderr is not None and stderr >= 0
        self._started = False

    def start(self) -> None:
        """Start the child; it imports in the background until the first request."""
        if self._once and self._started:
            raise ChildDied(death(self.returncode) if self.proc is not None
                            else "its process was closed")
        self._started = True
        # A session of its own: Ctrl-C in a terminal reaches the supervisor, which ends the
        # child, rather than the child in the middle of an FMU call.
        self.proc = subprocess.Popen([sys.executable, "-P", "-c", self.entry],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0,
                                     stderr=self.stderr, env=child_env(),
                                     start_new_session=True)
        self.ready = False

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait_ready(self) -> Any:
        """Wait for the child's imports; what its ``setup`` returned."""
        if not self.alive():
            self.start()
        if self.ready:
            return self.ready_info
        proc = self.proc
        assert proc is not None and proc.stdout is not None
        try:
            status, *rest = recv(proc.stdout.fileno(), time.monotonic() + STARTUP_TIMEOUT)
        except ChildTimeout:
            self.kill(dump=True)
            raise
        except (ChildDied, OSError):
            self.kill()
            raise ChildDied(death(proc.returncode)) from None
        if status != "ready":
            self.kill()
            raise ChildDied(f"the child process could not start: {rest[0]}")
        self.ready, self.ready_info = True, rest[1]
        return self.ready_info

    def call(self, kind: str, payload: Any, stall: float) -> Any:
        """Send a request and wait for its answer, killing the child after ``stall`` s
        without a frame or without progress in its heartbeats (startup not counted).

        Raises ChildTimeout (the child is killed), ChildDied (with the child's fate) or
        RemoteError (the request raised; the child lives on).
        """
        self.wait_ready()
        proc = self.proc
        assert proc is not None and proc.stdin is not None and proc.stdout is not None
        rfd, wfd = proc.stdout.fileno(), proc.stdin.fileno()
        self.last_beat = None
        try:
            send(wfd, (kind, payload))
            deadline = time.monotonic() + stall
            progress: Any = object()
            while True:
                frame = recv(rfd, deadline)
                if frame[0] != "beat":
                    break
                self.last_beat = (frame[1], frame[2])
                # Only progress extends the deadline: a beat without a probe (one FMU call)
                # says the child lives, not that the call will ever return.
                if frame[2] is not None and frame[2] != progress:
                    progress = frame[2]
                    deadline = time.monotonic() + stall
        except ChildTimeout:
            self.kill(dump=True)
            raise
        except (ChildDied, BrokenPipeError, OSError) as exc:
            self.kill()
            raise ChildDied(str(exc) or death(proc.returncode)) from None
        status, *rest = frame
        if status == "ok":
            return rest[0]
        raise RemoteError(*rest)

    def kill(self, dump: bool = False) -> None:
        """Kill the child; with ``dump``, first SIGABRT, on which faulthandler writes where
        every thread stands (it works inside a hung C call)."""
        if self.proc is None:
            return
        if dump and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGABRT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=2.0)
        self._kill_group()
        self.proc.wait()
        self._close_pipes()
        self.ready = False

    def _kill_group(self) -> None:
        """SIGKILL to the child's whole process group: it and whatever its FMU forked. The
        group's id is the child's pid, kept from reuse while the group has a member (and a
        pid is not reused within seconds: Linux allocates them in sequence)."""
        assert self.proc is not None
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        if self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()

    def _exited(self, timeout: float) -> bool:
        """Whether the child has ended within ``timeout`` s, left unreaped (a zombie keeps
        its process group's id from reuse) so that its group can still be killed."""
        assert self.proc is not None
        deadline = time.monotonic() + timeout
        while True:
            try:
                info = os.waitid(os.P_PID, self.proc.pid,
                                 os.WEXITED | os.WNOWAIT | os.WNOHANG)
            except ChildProcessError:  # reaped already
                return True
            if info is not None:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.returncode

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
        """End the child: it leaves on end of input; a hung one is killed."""
        if self.proc is None:
            return
        self.hang_up()
        self._exited(5.0)  # a hung one is killed: with its group either way
        self._kill_group()
        self.proc.wait()
        self._close_pipes()
        self.proc = None
