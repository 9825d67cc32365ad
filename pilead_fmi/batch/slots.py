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
import signal
import threading
import time
from collections.abc import Iterator
from typing import Any

from ..supervise import STARTUP_TIMEOUT, Child, ChildDied, ChildTimeout, RemoteError, serve

SlotDied, SlotTimeout = ChildDied, ChildTimeout
"""A slot's child died, or did not answer within the scenario's timeout."""

__all__ = ["POOL", "STARTUP_TIMEOUT", "RemoteError", "Slot", "SlotDied", "SlotPool",
           "SlotTimeout", "close_slots", "slot_main"]

_CHILD = "from pilead_fmi.batch.slots import slot_main; slot_main()"

STOP_GRACE = 10.0
"""Seconds a busy slot child is given to finish its scenario's files once a batch is
stopped (a session writes its result and the log's footer in well under a second)."""


def _setup() -> None:
    # What every scenario needs, imported before the first one.
    from .. import api, kernel, session, tuning  # noqa: F401
    from ..errors import terminate_raises

    # A stopped batch sends SIGTERM to its busy children first (SlotPool.kill_all): the
    # scenario's session then unwinds as a tune's does, its log finished and its
    # result.json written with completed: false.
    terminate_raises()

    with contextlib.suppress(Exception):  # the session log's writer; a scenario says if broken
        from .. import record  # noqa: F401


def slot_main() -> None:
    """The child process of a slot: import once, then answer ``run`` and ``check``."""
    from .scenario import run_scenario
    from .validate import check_specs

    serve({"run": lambda spec, beat: run_scenario(spec),
           "check": lambda specs, beat: check_specs(specs)}, setup=_setup)


class Slot(Child):
    """One executor slot: a scenario child process, started on first use and after it
    died; a request that takes longer than its timeout kills it."""

    def __init__(self) -> None:
        super().__init__(_CHILD)

    def call(self, kind: str, payload: Any, timeout: float) -> Any:  # type: ignore[override]
        return super().call(kind, payload, stall=timeout)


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
        """End every child (an interrupted batch): a busy one is first asked to stop
        (SIGTERM: its scenario keeps its log and a result.json with completed: false, as
        an interrupted tune does) and given :data:`STOP_GRACE` s to answer; then all are
        killed, busy or not (a hung FMU call never answers)."""
        with self._lock:
            slots = list(self._all)
            busy = [s for s in slots if s not in self._idle and s.alive()]
        for s in busy:
            assert s.proc is not None
            with contextlib.suppress(ProcessLookupError):
                s.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE
        while busy and time.monotonic() < deadline:
            time.sleep(0.05)
            with self._lock:
                busy = [s for s in busy if s not in self._idle and s.alive()]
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
