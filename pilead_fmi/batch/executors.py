"""Where scenarios run: N slots on this machine, or the worker threads of a Dask cluster.

How a scenario runs, wherever it runs::

    executor (LocalExecutor: N threads here | DaskExecutor: the workers' threads)
      -> execute(spec, fmu_bytes)         one picklable call: small spec in, small summary out
        -> a Slot of this process's SlotPool: a long-lived child process, started once
          -> run_scenario(spec)           pilead_fmi.api.run_session, criteria, summary

Both executors call the same :func:`execute`, so what passes locally runs the same on a
cluster (on a Dask worker the task holds the child, and the worker itself never runs an FMU:
a dying worker would take its queued tasks with it).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import re
import sys
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from ..errors import CannotFinish, InputError
from ..text import one_line
from .matrix import ScenarioSpec
from .scenario import error_summary, materialize, worker
from .slots import POOL, RemoteError, SlotDied, SlotTimeout, close_slots
from .validate import Found

CHECK_TIMEOUT = 300.0
"""Seconds for checking the settings and FMU variables of every scenario."""


# -- one scenario, wherever it runs ------------------------------------------------------------


def execute(spec: ScenarioSpec, blob: bytes | None = None) -> dict[str, Any]:
    """Run one scenario in a slot of this process and return its summary.

    This is the one call both executors make (here, or on a Dask worker). A crash or a
    timeout ends the slot's child, not this process, and becomes the scenario's error.
    """
    t0 = time.monotonic()
    try:
        local = materialize(spec, blob)
    except CannotFinish as exc:
        return error_summary(spec, "exception", str(exc))
    with POOL.slot() as slot:
        try:
            summary = slot.call("run", local, spec.timeout)
        except SlotTimeout:
            summary = error_summary(
                spec, "timeout", f"timed out after {spec.timeout:g} s: a hung FMU call cannot "
                "be cancelled, so its process was killed (raise --timeout if it is only slow)")
        except SlotDied as exc:
            summary = error_summary(spec, "crash", f"crashed: {exc}")
        except RemoteError as exc:
            summary = error_summary(spec, "exception", f"internal error: {exc}")
        if summary["error_kind"] in ("timeout", "crash") and summary["stderr_log"]:
            summary["reason"] += f"; its stack is in {summary['stderr_log']}"
        if summary.get("process") is None and slot.proc is not None:
            summary["process"] = slot.proc.pid  # the child that crashed or hung
    summary["wall_time"] = time.monotonic() - t0
    summary["worker"] = worker()  # the slot's process
    return summary


def interrupted_summary(spec: ScenarioSpec, since: float | None = None) -> dict[str, Any]:
    """A scenario the batch was stopped before it told its summary (Ctrl-C, SIGTERM): judged
    from its folder where its session finished there (since ``since``, the batch's start on
    the wall clock: an earlier batch's result in the same --out is not this one's)."""
    return error_summary(spec, "interrupted", "the batch was interrupted before this scenario "
                         "finished", since=since)


def stop_slots() -> int:
    """Stop this process's busy slots as an interrupted batch does (run on every Dask worker
    when a batch is stopped): each scenario keeps its log and a result.json."""
    n = len(POOL._all)
    POOL.kill_all()
    return n


def check_remote(specs: Sequence[ScenarioSpec],
                 blobs: Mapping[str, bytes] | None = None) -> list[Found]:
    """:func:`.validate.check_specs` in a slot of this process, after the FMUs have arrived."""
    problems: list[Found] = []
    local = []
    for spec in specs:
        try:
            local.append(materialize(spec, (blobs or {}).get(spec.fmu_sha256 or "")))
        except CannotFinish as exc:
            problems.append((spec.index, "fmu", str(exc), False))
    with POOL.slot() as slot:
        try:
            problems += slot.call("check", local, CHECK_TIMEOUT)
        except (SlotTimeout, SlotDied, RemoteError) as exc:
            raise CannotFinish(f"checking the scenarios failed: {exc or 'timed out'}") from None
    return problems


# -- executors ---------------------------------------------------------------------------------


class Executor(Protocol):
    """Where scenarios run: ``slots`` at a time, each through :func:`execute`."""

    slots: int

    def check(self, specs: Sequence[ScenarioSpec]) -> list[Found]: ...

    def run(self, specs: Sequence[ScenarioSpec], started: Callable[[ScenarioSpec], None],
            done: Callable[[dict[str, Any]], None]) -> None: ...

    def close(self) -> None: ...


class LocalExecutor:
    """``--jobs N``: N slots on this machine, each fed by a thread of this process."""

    def __init__(self, jobs: int):
        self.slots = jobs
        self._stopping = False
        POOL.prestart(jobs)

    def check(self, specs: Sequence[ScenarioSpec]) -> list[Found]:
        return check_remote(specs)

    def run(self, specs: Sequence[ScenarioSpec], started: Callable[[ScenarioSpec], None],
            done: Callable[[dict[str, Any]], None]) -> None:
        def one(spec: ScenarioSpec) -> None:
            started(spec)
            summary = execute(spec)
            if self._stopping:  # its child was killed because the batch was stopped
                summary = interrupted_summary(spec)
            done(summary)  # before this thread takes the next: the counts stay true

        pool = concurrent.futures.ThreadPoolExecutor(self.slots, "pilead-slot")
        futures = [pool.submit(one, s) for s in specs]
        try:
            for f in concurrent.futures.as_completed(futures):
                f.result()
        except BaseException:  # Ctrl-C or SIGTERM: nothing new starts, the children end now
            self._stopping = True
            for f in futures:
                f.cancel()
            POOL.kill_all()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        POOL.close()


_ADDRESS = re.compile(r"(?:(tcp|tls|ucx)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})")


def check_address(address: str) -> None:
    """A scheduler address as dask takes it: ``tcp://HOST:PORT`` (tls:// and ucx:// too, or
    HOST:PORT), checked before anything connects."""
    m = _ADDRESS.fullmatch(address)
    if not m or not 0 < int(m.group(3)) < 65536:
        raise InputError(f"{address!r} is no scheduler address: give tcp://HOST:PORT, e.g. "
                         "tcp://127.0.0.1:8786", "scheduler")


def _connect(distributed: Any, address: str, timeout: float) -> Any:
    """A client of the scheduler at ``address``, or CannotFinish after ``timeout`` s. The
    connection is made in a thread of its own: a server that accepts but never answers
    (an HTTP server on the port) holds dask's handshake past its own timeout."""
    box: dict[str, Any] = {}

    def connect() -> None:
        try:
            box["client"] = distributed.Client(address, timeout=timeout, set_as_default=False)
        except BaseException as exc:
            box["error"] = exc

    thread = threading.Thread(target=connect, daemon=True, name="dask-connect")
    thread.start()
    thread.join(timeout + 1.0)
    if "client" in box:
        return box["client"]
    why = f"({type(box['error']).__name__}: {box['error']})" if "error" in box else \
        f"(no answer in {timeout:g} s)"
    raise CannotFinish(f"cannot reach the Dask scheduler at {address} {why}: start it, or "
                       "check the address and --connect-timeout")


class DaskExecutor:
    """``--scheduler ADDRESS``: the scenarios as tasks of an existing dask.distributed cluster.

    Each task is :func:`execute` with retries=0 (a scenario runs once); a vendor FMU is
    scattered once and reaches the workers by content.
    """

    def __init__(self, address: str, fmus: Mapping[str, Path], connect_timeout: float = 30.0):
        try:
            import distributed
        except ImportError:
            raise InputError("--scheduler needs dask.distributed: pip install "
                             "'pilead-fmi[batch]'") from None
        self._distributed = distributed
        self.client = _connect(distributed, address, connect_timeout)
        try:
            self.client.wait_for_workers(1, timeout=connect_timeout)
        except (TimeoutError, OSError):
            self.client.close()
            raise CannotFinish(f"the Dask cluster at {address} has no workers after "
                               f"{connect_timeout:g} s: start one with `dask worker "
                               f"{address}`") from None
        self.slots = max(1, sum(self.client.nthreads().values()))
        self.blobs = {sha: self.client.scatter(p.read_bytes(), hash=True)
                      for sha, p in fmus.items()}

    def _submit(self, fn: Callable[..., Any], *args: Any, key: str) -> Any:
        return self.client.submit(fn, *args, key=f"{key}-{uuid.uuid4().hex[:8]}", pure=False,
                                  retries=0)

    def check(self, specs: Sequence[ScenarioSpec]) -> list[Found]:
        blobs = {sha: self.blobs[sha] for sha in {s.fmu_sha256 for s in specs} if sha}
        return self._submit(check_remote, list(specs), blobs, key="pilead-fmi-check").result()

    def run(self, specs: Sequence[ScenarioSpec], started: Callable[[ScenarioSpec], None],
            done: Callable[[dict[str, Any]], None]) -> None:
        del started  # the scheduler does not say when a task starts
        futures = {self._submit(execute, s, self.blobs.get(s.fmu_sha256 or ""),
                                key=f"pilead-fmi-{s.id}"): s for s in specs}
        told: set[Any] = set()
        try:
            for f in self._distributed.as_completed(list(futures), loop=self.client.loop):
                spec = futures[f]
                try:
                    summary = f.result()
                except Exception as exc:  # the worker, or the scheduler, was lost
                    lost = ("the connection to the Dask scheduler was lost"
                            if "scheduler-connection-lost" in str(exc)
                            else "the Dask worker failed")
                    detail = " ".join(str(exc).split())  # Dask's message spans lines
                    summary = error_summary(spec, "crash",
                                            f"{lost}: {type(exc).__name__}: {detail}")
                told.add(f)
                done(summary)
        except BaseException:  # Ctrl-C, SIGTERM: drop what has not started, stop the rest
            self._stop(futures, told, done)
            raise

    def _stop(self, futures: Mapping[Any, ScenarioSpec], told: set[Any],
              done: Callable[[dict[str, Any]], None]) -> None:
        """A stopped batch on the cluster: the tasks not started are cancelled; a running
        one would go on in its worker's slot and finish after the reports (which held 2
        finished scenarios where 4 folders held a completed result), so every worker's busy
        slots are stopped as a local batch's are (their scenarios keep a result.json with
        completed: false), and the summaries of tasks that finished meanwhile are taken.
        The rest are then judged from what their folders hold (:func:`interrupted_summary`)."""
        pending = [f for f in futures if f not in told]
        for f in pending:  # finished before the stop: their own summaries
            if f.status == "finished":
                with contextlib.suppress(Exception):
                    done(f.result(timeout=5))
        self.client.cancel(pending)  # a running task's scenario goes on in its slot: stop it
        with contextlib.suppress(Exception):
            self.client.run(stop_slots)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.run(close_slots)
        self.client.close()


# -- progress ---------------------------------------------------------------------------------


class BatchProgress:
    """One status line on a terminal: done, failed, running, and the time left. Off a
    terminal (a CI log, a pipe) a line per scenario as it starts and as it ends, with its
    status, verdicts and the reason it failed, so that a CI log never looks hung.
    ``enabled=False`` is silent."""

    def __init__(self, total: int, slots: int, stream: Any = sys.stderr,
                 enabled: bool | None = None):
        self.total, self.slots, self.stream = total, slots, stream
        tty = stream.isatty()
        self.lines = enabled is not False and not tty
        self.enabled = tty if enabled is None else (enabled and tty)
        self.start = time.monotonic()
        self.done = self.failed = self.errors = self._running = 0
        self._exact = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._width = 0
        if self.enabled:
            threading.Thread(target=self._tick, daemon=True, name="batch-progress").start()

    def started(self, spec: ScenarioSpec) -> None:
        with self._lock:
            self._exact = True
            self._running += 1
        self._say(f"started {spec.id}")
        self._show()

    def finished(self, summary: Mapping[str, Any]) -> None:
        with self._lock:
            self.done += 1
            self._running = max(0, self._running - 1)
            self.failed += summary["status"] == "fail"
            self.errors += summary["status"] == "error"
        verdicts = ", ".join(f"{k} {v}" for k, v in (summary.get("verdicts") or {}).items())
        why = summary.get("reason")
        self._say(f"{summary['status']} {summary.get('id', '?')}"
                  + (f" ({verdicts})" if verdicts else "")
                  + (f": {one_line(str(why), 160)}" if why else "")
                  + f" [{self.done}/{self.total} done]")
        self._show()

    def _say(self, text: str) -> None:
        """Off a terminal: one line, written at once."""
        if not self.lines:
            return
        with self._lock:
            self.stream.write(f"[{time.monotonic() - self.start:6.1f} s] batch: {text}\n")
            self.stream.flush()

    def line(self) -> str:
        elapsed = time.monotonic() - self.start
        running = self._running if self._exact else min(self.slots, self.total - self.done)
        left = self.total - self.done
        eta = f"~{elapsed / self.done * left:.0f} s left" if self.done and left else ""
        parts = [f"{self.done}/{self.total} done", f"{self.failed} failed",
                 f"{self.errors} errors", f"{running} running"]
        return f"[{elapsed:6.1f} s] batch: " + ", ".join(parts) + (f", {eta}" if eta else "")

    def _show(self) -> None:
        if not self.enabled:
            return
        text = self.line()
        with self._lock:
            self.stream.write("\r" + text.ljust(self._width))
            self.stream.flush()
            self._width = len(text)

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            self._show()

    def close(self) -> None:
        self._stop.set()
        if self.enabled and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
