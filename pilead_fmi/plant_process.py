"""The FMU's own process: a supervised child (:mod:`pilead_fmi.supervise`) in which every
call of an FMU runs, so that its crash or hang is one error of the tool, never its end.

Light on purpose (the standard library only): the command line starts this process first,
so that it imports numpy, numba and fmpy on the other core while the command imports its
own (:func:`prestart`); :class:`pilead_fmi.runners.ChildRunner` then opens the plant in it.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import logging
import math
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from .errors import USAGE, CannotFinish, InputError, PlantFailed, printable
from .supervise import Child, ChildDied, ChildTimeout, RemoteError

__all__ = ["FMU_TIMEOUT", "PlantProcess", "prestart"]

fmu_log = logging.getLogger("pilead_fmi.fmu")
"""What FMUs print to stdout and stderr, line by line (shown with -v)."""


FMU_TIMEOUT = 60.0
"""Seconds one FMU call (or the loop, between two of its ticks) may go without progress
before the FMU counts as hung. No healthy model comes near it: a tick of the slowest FMU
tried (OpenModelica with CVODE inside) takes 0.15 ms and its initialisation well under a
second; the largest legitimate stall is a first initialisation that extracts or compiles."""

OUTPUT_LINES = 2000
"""The most lines of an FMU's own output kept between two experiments: the first half (its
banner, its initialisation) and the last (what led to an error); those between counted."""

_PLANT_CHILD = "from pilead_fmi.runners import serve_plant; serve_plant()"


def _shared_folder() -> Path:
    """A private folder in memory (/dev/shm where there is one) for the traces the child
    hands over: the child writes each trace there once and this process maps it, so a
    trace crosses the process boundary without being pickled or copied again."""
    base = Path("/dev/shm") if os.access("/dev/shm", os.W_OK) else Path(tempfile.gettempdir())
    for old in base.glob("pilead-fmi-*"):  # left behind by a process that was killed
        with contextlib.suppress(ValueError, OSError):
            pid = int(old.name.split("-")[2])
            if not _alive(pid):
                shutil.rmtree(old, ignore_errors=True)
    return Path(tempfile.mkdtemp(prefix=f"pilead-fmi-{os.getpid()}-", dir=base))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class _Output:
    """Collects what the child process writes to its stdout and stderr (the FMU's own
    prints, and faulthandler's report of a crash), in a thread, in blocks: a chatty FMU
    (100 bytes a step) writes a hundred thousand lines a second, which a line-by-line
    Python pump could not follow (the pipe filled and the loop waited on it: zn took 8x
    as long). A block is split at C speed; only the lines kept (the first and the last
    :data:`OUTPUT_LINES` // 2) are decoded and escaped, and then only when they are read."""

    BLOCK = 1 << 16
    """Bytes read at once: a pipe's capacity."""

    PIPE_BYTES = 1 << 20
    """The pipe's capacity asked for (Linux's default limit for a user): 0.1 s of a chatty
    FMU's 100 bytes a step at 100 kHz of loop, so that the pump may wait between reads."""

    COALESCE = 0.01
    """Seconds the pump waits after a read that found less than a block: an FMU whose
    stdout is line-buffered (so that its last words before a crash are in the pipe) writes
    each line by itself, and a pump woken for every one spent as much CPU as the loop
    (zn 1.5x as long at 100 bytes a step); waiting, it reads a block of them at a time."""

    def __init__(self) -> None:
        self.read_fd, self.write_fd = os.pipe()
        with contextlib.suppress(OSError, AttributeError):  # Linux only; else the default
            import fcntl

            fcntl.fcntl(self.read_fd, fcntl.F_SETPIPE_SZ, self.PIPE_BYTES)
        self._head: list[bytes] = []
        self._lines: collections.deque[bytes] = collections.deque(maxlen=OUTPUT_LINES // 2)
        self.dropped = 0
        self._tail: collections.deque[bytes] = collections.deque(maxlen=3)
        self._crashed = False
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._pump, daemon=True, name="fmu-output")
        self._thread.start()

    @property
    def tail(self) -> list[str]:
        """The FMU's own last lines (not the crash report), beside the error they explain."""
        with self._lock:
            return [_text(b) for b in self._tail]

    def _pump(self) -> None:
        pending = b""
        with open(self.read_fd, "rb", buffering=0, closefd=True) as f:
            while block := f.read(self.BLOCK):
                data = pending + block
                cut = data.rfind(b"\n") + 1
                pending = data[cut:]
                if len(pending) > self.BLOCK:  # a line without end: taken as it stands
                    data, cut, pending = data + b"\n", len(data) + 1, b""
                if cut:
                    self._take(data[:cut])
                if len(block) < self.BLOCK // 2:
                    time.sleep(self.COALESCE)
        if pending:
            self._take(pending + b"\n")

    def _take(self, data: bytes) -> None:
        """Whole lines (``data`` ends with a newline), at C speed but for those kept."""
        lines = data.split(b"\n")[:-1]
        if fmu_log.isEnabledFor(logging.INFO):  # -v: every line, as it comes
            for raw in lines:
                fmu_log.info("%s", _text(raw))
        crash = data.find(b"Fatal Python error")
        while crash > 0 and data[crash - 1:crash] != b"\n":  # only at a line's start
            crash = data.find(b"Fatal Python error", crash + 1)
        own = data if crash < 0 else data[:crash]
        with self._lock:
            room = OUTPUT_LINES // 2 - len(self._head)
            if room > 0:
                self._head.extend(lines[:room])
                lines = lines[room:]
            if lines:
                self.dropped += max(0, len(self._lines) + len(lines) - self._lines.maxlen)
                self._lines.extend(lines[-self._lines.maxlen:])
            # faulthandler's report of a crash ends what the FMU itself printed
            if not self._crashed:
                last = [ln for ln in own.rsplit(b"\n", 8)[-8:] if ln.strip()]
                self._tail.extend(last[-3:])
            self._crashed = self._crashed or crash >= 0

    def drain(self) -> list[str]:
        with self._lock:
            gap = [f"({self.dropped} more lines of FMU output not kept)"] if self.dropped else []
            head, rest = self._head, list(self._lines)
            self._head, self.dropped = [], 0
            self._lines = collections.deque(maxlen=OUTPUT_LINES // 2)
        return [_text(b) for b in head] + gap + [_text(b) for b in rest]

    def settle(self) -> None:
        """Give the pump a moment to take in what a dying child wrote last."""
        time.sleep(0.05 + self.COALESCE)


def _text(raw: bytes) -> str:
    """A line of the FMU's output as it is shown: decoded, escaped (:func:`printable`)."""
    return printable(raw.decode(errors="replace").rstrip("\r\n"))


_PRESTARTED: list[tuple[Child, _Output, Path]] = []


def _spawn() -> tuple[Child, _Output, Path]:
    """A plant process started (importing until its first request), the pump of what it
    prints, and the folder it hands its traces over in."""
    output = _Output()
    child = Child(_PLANT_CHILD, stderr=output.write_fd)
    child.start()
    os.close(output.write_fd)  # the child holds it: its end closes the pump
    return child, output, _shared_folder()


def prestart() -> None:
    """Start a plant process now, for the next :class:`PlantProcess` to take: it imports
    while this process does (two cores instead of one at start-up)."""
    if not _PRESTARTED:
        _PRESTARTED.append(_spawn())


@atexit.register
def _unused() -> None:  # a process started ahead and never taken
    while _PRESTARTED:
        child, _, folder = _PRESTARTED.pop()
        child.close()
        shutil.rmtree(folder, ignore_errors=True)


class PlantProcess:
    """A supervised child process for FMU calls (see :mod:`pilead_fmi.supervise`).

    A crash (any signal) or a hang of an FMU call ends the request with
    :class:`~pilead_fmi.errors.PlantFailed`, naming the FMU and the call, instead of this
    process. ``fmu_timeout`` bounds how long one FMU call, or the loop between two ticks,
    may go without progress. What the FMU prints goes to :meth:`drain` (and the
    ``pilead_fmi.fmu`` logger), never to our stdout.
    """

    def __init__(self, name: str, fmu_timeout: float = FMU_TIMEOUT):
        if not (isinstance(fmu_timeout, int | float) and math.isfinite(fmu_timeout)
                and fmu_timeout > 0):
            raise InputError(f"the FMU timeout must be a positive number of seconds (got "
                             f"{fmu_timeout})")
        self.fmu_timeout = float(fmu_timeout)
        self.name = name
        # one started ahead (see prestart) has been importing since
        self._child, self._output, self._folder = _PRESTARTED.pop() if _PRESTARTED else _spawn()

    def call(self, kind: str, payload: Any, doing: str) -> Any:
        """One request to the child; its failures as our errors."""
        try:
            return self._child.call(kind, payload, self.fmu_timeout)
        except ChildTimeout:
            what = self._child.last_beat[0] if self._child.last_beat else doing
            raise PlantFailed(f"{self.name} hung in {what}: no progress for "
                              f"{self.fmu_timeout:g} s, so its process was killed (a hung C "
                              "call cannot be cancelled; raise --fmu-timeout if it is only "
                              "slow)") from None
        except ChildDied as exc:
            what = self._child.last_beat[0] if self._child.last_beat else doing
            self._output.settle()
            tail = list(self._output.tail)
            last = f"; it printed last: {' | '.join(tail)}" if tail else ""
            raise PlantFailed(f"{self.name} crashed in {what}: {exc}{last}") from None
        except RemoteError as exc:
            if isinstance(exc.error, InputError | PlantFailed):
                raise exc.error from None
            if exc.kind == "StepFailed":
                raise PlantFailed(exc.message) from None
            if exc.exit_code == USAGE:
                raise InputError(exc.message) from None
            if exc.exit_code is not None:
                raise CannotFinish(exc.message) from None
            fmu_log.debug("%s", exc.trace)
            raise CannotFinish(f"{self.name}: internal error in the plant's process while "
                               f"{doing}: {exc.kind}: {exc.message} (run with -v for the "
                               "traceback)") from None

    def model_fit(self, log_path: str, fmu: str, **kwargs: Any) -> dict[str, Any]:
        """``replay --against`` here: the model driven open loop by the log's u(t)."""
        return self.call("model_fit", (log_path, fmu, kwargs), "driving the FMU open loop")

    def drain(self) -> list[str]:
        """What the FMU printed since the last call (control characters escaped)."""
        return self._output.drain()

    def close(self) -> None:
        self._child.close()
        shutil.rmtree(self._folder, ignore_errors=True)

    def __enter__(self) -> PlantProcess:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
