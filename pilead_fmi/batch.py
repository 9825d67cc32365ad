"""``pilead-fmi batch``: a matrix of co-simulations on the cores of this machine or on a
Dask cluster, with CI reports.

How a scenario runs, wherever it runs::

    executor (LocalExecutor: N threads here | DaskExecutor: the workers' threads)
      -> execute(spec, fmu_bytes)         one picklable call: small spec in, small summary out
        -> a Slot of this process's SlotPool: a long-lived child process, started once
          -> run_scenario(spec)           pilead_fmi.api.run_session, criteria, summary

The child process is what makes a scenario cost only itself when its FMU segfaults, hangs
or raises: a hung C call cannot be cancelled, so the slot kills its child after
``--timeout`` and starts a fresh one for the next scenario; a crash ends only the child.
Children live as long as their slot, so FMUs stay extracted and numba's kernels stay loaded
from one scenario to the next. Both executors call the same :func:`execute`, so what passes
locally runs the same on a cluster (on a Dask worker the task holds the child, and the
worker itself never runs an FMU: a dying worker would take its queued tasks with it).
"""

from __future__ import annotations

import argparse
import atexit
import concurrent.futures
import contextlib
import csv
import dataclasses
import datetime as _dt
import difflib
import faulthandler
import hashlib
import io
import json
import math
import os
import pickle
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol
from xml.etree import ElementTree as ET

from . import __version__
from .cache import cache_root, sha256_file
from .errors import CANNOT_FINISH, CRITERIA_FAILED, CannotFinish, InputError
from .matrix import Matrix, ScenarioSpec, evaluate, is_number, kind_of, load
from .schema import clean

SUMMARY_SCHEMA = 1

VARYING_FIELDS = ("wall_time", "worker", "process")
"""Fields of a scenario summary that differ from run to run of the same matrix: how long it
took and which processes ran it. Everything else is a function of the matrix and the seeds."""

STARTUP_TIMEOUT = 300.0
"""Seconds a new child process may take to import the package (not counted in --timeout:
a cold numba cache on a loaded CI runner takes tens of seconds)."""

CHECK_TIMEOUT = 300.0
"""Seconds for checking the settings and FMU variables of every scenario."""

STDERR_LOG = "stderr.log"
"""What a scenario's process wrote to stderr and stdout (FMU messages, warnings, and on a
crash the faulthandler's traceback), in the scenario's folder; removed when empty."""

HEADLINE = (("Ti", ("Ti",)), ("Kp", ("Kp",)), ("M", ("M",)), ("phi_m_deg", ("phi_m_deg",)),
            ("tau", ("lead", "tau")), ("Ku", ("zn", "Ku")), ("Tu", ("zn", "Tu")),
            ("experiments", ("experiments",)), ("ticks", ("ticks",)))
"""The numbers of a result that every summary carries (name, path in the result JSON)."""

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

_CHILD = "from pilead_fmi.batch import slot_main; slot_main()"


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
        from . import api, kernel, session, tuning  # noqa: F401
    except BaseException:
        _send(proto_out, ("failed", traceback.format_exc(limit=3)))
        return
    with contextlib.suppress(Exception):  # the session log's writer; a scenario says if broken
        from . import record  # noqa: F401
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


@contextlib.contextmanager
def _output_to(path: Path) -> Iterator[None]:
    """Send this process's stderr and stdout (fds 2 and 1, so C code too) to a file."""
    sys.stderr.flush()
    sys.stdout.flush()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    saved = os.dup(2), os.dup(1)
    os.dup2(fd, 2)
    os.dup2(fd, 1)
    os.close(fd)
    try:
        yield
    finally:
        sys.stderr.flush()
        sys.stdout.flush()
        os.dup2(saved[0], 2)
        os.dup2(saved[1], 1)
        os.close(saved[0])
        os.close(saved[1])


def _dig(data: Mapping[str, Any], path: Sequence[str]) -> Any:
    node: Any = data
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def _relative(path: Path, out: Path) -> str:
    return os.path.relpath(path, out)


def base_summary(spec: ScenarioSpec) -> dict[str, Any]:
    """A scenario's summary before it has run (the fields every summary has)."""
    return {"id": spec.id, "index": spec.index, "status": "error", "error_kind": None,
            "reason": None, "procedure": spec.procedure, "plant": spec.plant_label,
            "seed": spec.seed, "log": spec.log, "axes": dict(spec.axes), "criteria": [],
            "values": {}, "completed": False, "folder": spec.id, "result_json": None,
            "log_file": None, "stderr_log": None, "stderr_tail": None, "wall_time": 0.0,
            "worker": f"{socket.gethostname()}:{os.getpid()}", "process": None}


def _command(spec: ScenarioSpec) -> str:
    """The session command of a procedure.

    ``pilead`` alone needs a session command without the ZN baseline; until
    :mod:`pilead_fmi.api` offers one (``api.COMMANDS`` holding "pilead") it runs ``tune``,
    whose result also holds the baseline. Criteria are checked against the procedure named.
    """
    from . import api

    if spec.procedure == "pilead" and "pilead" in getattr(api, "COMMANDS", ()):
        return "pilead"
    return spec.command


def run_scenario(spec: ScenarioSpec) -> dict[str, Any]:
    """Run one scenario in this (child) process: the session, its criteria, its summary.

    An error of the procedure or the FMU is the scenario's result, not this process's end.
    """
    from . import api
    from .errors import PileadError

    t0 = time.monotonic()
    out = Path(spec.out)
    folder = out / spec.id
    summary = base_summary(spec)
    summary["process"] = os.getpid()
    shutil.rmtree(folder, ignore_errors=True)  # nothing stale from an earlier run of --out
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        summary.update(error_kind="exception", reason=(
            f"cannot write {folder} on {socket.gethostname()}: {exc.strerror}: --out must be "
            "a folder that every worker can write (a shared file system on a cluster)"))
        return summary
    result: dict[str, Any] | None = None
    with _output_to(folder / STDERR_LOG):
        try:
            plant = api.PlantSpec(
                fmu=spec.fmu_path, model=spec.model, fmi_version=spec.fmi, input=spec.input,
                output=spec.output, disturbance=spec.disturbance,
                extras=spec.record + ((spec.contact,) if spec.contact else ()),
                params=dict(spec.params), u_ff=spec.u_ff, travel=spec.travel, x0=spec.x0,
                contact=spec.contact)
            settings = api.settings_from(dict(spec.settings) | {"seed": spec.seed},
                                         dict(spec.analysis) or None)
            session = api.run_session(plant, settings, command=_command(spec), log=spec.log,
                                      log_dir=out, session_id=spec.id, plots=spec.plots,
                                      progress=False)
            result = session.result
            checks = [evaluate(c, result) for c in spec.criteria]
            failed = [c for c in checks if not c["passed"]]
            summary.update(status="fail" if failed else "pass", criteria=checks,
                           reason="; ".join(c["message"] for c in failed) or None)
        except PileadError as exc:
            summary.update(status="error", error_kind="exception", reason=str(exc))
        except Exception as exc:
            traceback.print_exc()
            summary.update(status="error", error_kind="exception",
                           reason=f"{type(exc).__name__}: {exc}")
    result_path = folder / "result.json"
    if result is None and result_path.is_file():  # what a stopped procedure left
        with contextlib.suppress(OSError, ValueError):
            result = json.loads(result_path.read_text())
    if result is not None:
        summary["values"] = {name: _dig(result, path) for name, path in HEADLINE
                             if _dig(result, path) is not None}
        summary["completed"] = bool(result.get("completed"))
    summary.update(_files(folder, out))
    summary["wall_time"] = time.monotonic() - t0
    return clean(summary)


def _files(folder: Path, out: Path) -> dict[str, Any]:
    """The paths (relative to --out) of a scenario's files; an empty stderr log is removed."""
    files: dict[str, Any] = {}
    err = folder / STDERR_LOG
    if err.is_file() and err.stat().st_size == 0:
        err.unlink()
    for key, name in (("result_json", "result.json"), ("log_file", "session.mcap"),
                      ("stderr_log", STDERR_LOG)):
        if (folder / name).is_file():
            files[key] = _relative(folder / name, out)
    if err.is_file():
        files["stderr_tail"] = _tail(err)
    return files


def _tail(path: Path, lines: int = 15, limit: int = 20000) -> str:
    """The end of a stderr log; of a faulthandler dump, the crashed thread's stack."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        f.seek(max(0, f.tell() - limit))
        text = f.read().decode(errors="replace")
    fatal = text.rfind("Fatal Python error")
    if fatal >= 0:
        dump = text[fatal:].split("\n\nExtension modules", 1)[0]
        head = dump.splitlines()[0]
        current = dump.find("Current thread")
        stack = dump[current:].splitlines()[1:lines] if current >= 0 else []
        return "\n".join([head, *stack])
    return "\n".join(text.splitlines()[-lines:])


# -- checks where the scenarios run -----------------------------------------------------------


def _type_problem(value: Any, hint: Any) -> str | None:
    """Why a TOML value does not fit a settings field's type (None: it fits)."""
    import types
    import typing

    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is float:
        return None if is_number(value) else f"expected a number, got {kind_of(value)}"
    if hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        return None if ok else f"expected an integer, got {kind_of(value)}"
    if hint is bool:
        return None if isinstance(value, bool) else f"expected true or false, got {kind_of(value)}"
    if origin in (types.UnionType, typing.Union):
        problems = [_type_problem(value, a) for a in args if a is not type(None)]
        return None if None in problems else problems[0]
    if origin is tuple:
        if not isinstance(value, list):
            return f"expected an array, got {kind_of(value)}"
        if len(args) == 2 and args[1] is Ellipsis:
            items = [args[0]] * len(value)
        elif len(value) != len(args):
            return f"expected an array of {len(args)} values, got {len(value)}"
        else:
            items = list(args)
        return next((p for v, a in zip(value, items, strict=True)
                     if (p := _type_problem(v, a))), None)
    return None


Problem = tuple[str, str, bool]
"""(field path, message, whether it is about the key rather than its value)."""


def _settings_problems(spec: ScenarioSpec) -> list[Problem]:
    import re
    import typing

    from .analysis import AnalysisSettings
    from .api import settings_from
    from .tuning import TuningSettings

    out = []
    for prefix, cls, values in (("settings", TuningSettings, spec.settings),
                                ("settings.analysis", AnalysisSettings, spec.analysis)):
        hints = typing.get_type_hints(cls)
        hints.pop("analysis", None)
        hints.pop("seed", None)
        for name, value in values:
            if name not in hints:
                close = difflib.get_close_matches(name, list(hints), n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                out.append((f"{prefix}.{name}", f"unknown setting {name!r}: {hint}known are "
                            f"{', '.join(sorted(hints))}", True))
                continue
            problem = _type_problem(value, hints[name])
            if problem:
                out.append((f"{prefix}.{name}", problem, False))
    if out:
        return out
    try:
        settings_from(dict(spec.settings) | {"seed": spec.seed}, dict(spec.analysis) or None)
    except InputError as exc:
        # The settings name the command-line option (--kp-range); point at that key.
        m = re.search(r"--([a-z0-9-]+)", str(exc))
        name = m.group(1).replace("-", "_") if m else ""
        field = f"settings.{name}" if name in dict(spec.settings) else "settings"
        out.append((field, str(exc), False))
    return out


def _fmu_problems(spec: ScenarioSpec) -> list[Problem]:
    from .build import build_fmu
    from .plant import inspect_fmu

    try:
        path = spec.fmu_path or build_fmu(spec.model, spec.fmi).path
        info = inspect_fmu(path)
    except InputError as exc:
        return [("fmu", str(exc), False)]
    out: list[Problem] = []
    settable = [v.name for v in info.variables
                if v.causality == "parameter" and v.variability != "constant"]
    for name, _ in spec.params:
        if name not in settable:
            close = difflib.get_close_matches(name, settable, n=2, cutoff=0.5)
            hint = f"did you mean {' or '.join(close)}? " if close else ""
            out.append((f"params.{name}", f"{info.path.name} has no parameter {name!r} to set: "
                        f"{hint}its parameters are {', '.join(settable)}", True))
    roles = (("input", spec.input, ("input",)), ("output", spec.output, ("output",)),
             ("disturbance", spec.disturbance, ("input",)),
             ("contact", spec.contact, ("output", "local")))
    for field, name, causality in roles:
        if name is None:
            continue
        try:
            v = info.variable(name, field)
        except InputError as exc:
            out.append((field, str(exc), False))
            continue
        if v.causality not in causality:
            out.append((field, f"{info.path.name}: {name!r} has causality {v.causality}, but "
                        f"the {field} must be an {causality[0]}: pick another variable", False))
    for name in spec.record:
        try:
            info.variable(name, "output")
        except InputError as exc:
            out.append(("record", str(exc), False))
    if spec.fmu_path and "kp0" not in dict(spec.settings):
        out.append(("fmu", f"{info.path.name} is not a built-in plant: give settings.kp0, the "
                    "initial loop gain k in V/m at which the P loop responds without "
                    "oscillating (Section 2)", False))
    return out


Found = tuple[int, str, str, bool]
"""A problem of a scenario: (scenario index, field path, message, about the key)."""


def check_specs(specs: Sequence[ScenarioSpec]) -> list[Found]:
    """What is wrong with the scenarios' settings and FMU wiring, found where they run.
    Runs nothing; scenarios that share settings or an FMU are checked once."""
    out: list[Found] = []
    memo: dict[str, list[Problem]] = {}
    for spec in specs:
        for what, fn in (("s", _settings_problems), ("f", _fmu_problems)):
            key = repr((what, spec.settings, spec.analysis, spec.seed) if what == "s" else (
                what, spec.model, spec.fmi, spec.fmu_path, spec.input, spec.output,
                spec.disturbance, spec.contact, spec.record, [n for n, _ in spec.params],
                "kp0" in dict(spec.settings)))
            if key not in memo:
                memo[key] = fn(spec)
            out += [(spec.index, *p) for p in memo[key]]
    return out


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


# -- a vendor FMU travels by content ----------------------------------------------------------

_SHA_MEMO: dict[tuple[str, int, int], str] = {}


def _sha256_of(path: Path) -> str:
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    if key not in _SHA_MEMO:
        _SHA_MEMO[key] = sha256_file(path)
    return _SHA_MEMO[key]


def materialize(spec: ScenarioSpec, blob: bytes | None) -> ScenarioSpec:
    """The spec with an FMU path that exists here: the given path when it holds the same
    content (this machine, or a shared file system), else the content cache, filled from
    ``blob``. Keyed by sha256, so no shared path is needed and nothing is copied twice."""
    sha, name = spec.fmu_sha256, spec.fmu_name
    if sha is None or name is None:
        return spec
    if spec.fmu_path and Path(spec.fmu_path).is_file() and _sha256_of(Path(spec.fmu_path)) == sha:
        return spec

    target = cache_root() / "content" / sha[:24] / name
    if target.is_file():
        return dataclasses.replace(spec, fmu_path=str(target))
    if blob is None:
        raise CannotFinish(f"the FMU {name} (sha256 {sha[:12]}) is not on this machine and was "
                           "not sent with the scenario")
    if hashlib.sha256(blob).hexdigest() != sha:
        raise CannotFinish(f"the FMU {name} arrived damaged (sha256 mismatch)")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{name}.{uuid.uuid4().hex}")
    tmp.write_bytes(blob)
    os.replace(tmp, target)
    return dataclasses.replace(spec, fmu_path=str(target))


# -- one scenario, wherever it runs ------------------------------------------------------------


def error_summary(spec: ScenarioSpec, kind: str, reason: str) -> dict[str, Any]:
    """The summary of a scenario that did not come back from its process."""
    s = base_summary(spec)
    s.update(status="error", error_kind=kind, reason=reason)
    folder = Path(spec.out) / spec.id
    if folder.is_dir():
        s.update(_files(folder, Path(spec.out)))
    return s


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
    summary["worker"] = f"{socket.gethostname()}:{os.getpid()}"  # the slot's process
    return summary


def check_remote(specs: Sequence[ScenarioSpec],
                 blobs: Mapping[str, bytes] | None = None) -> list[Found]:
    """:func:`check_specs` in a slot of this process, after the FMUs have arrived."""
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
        POOL.prestart(jobs)

    def check(self, specs: Sequence[ScenarioSpec]) -> list[Found]:
        return check_remote(specs)

    def run(self, specs: Sequence[ScenarioSpec], started: Callable[[ScenarioSpec], None],
            done: Callable[[dict[str, Any]], None]) -> None:
        def one(spec: ScenarioSpec) -> None:
            started(spec)
            done(execute(spec))  # before this thread takes the next: the counts stay true

        pool = concurrent.futures.ThreadPoolExecutor(self.slots, "pilead-slot")
        futures = [pool.submit(one, s) for s in specs]
        try:
            for f in concurrent.futures.as_completed(futures):
                f.result()
        except BaseException:  # Ctrl-C: nothing new starts, the running children end now
            for f in futures:
                f.cancel()
            POOL.kill_all()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        POOL.close()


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
        try:
            self.client = distributed.Client(address, timeout=connect_timeout,
                                             set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"cannot reach the Dask scheduler at {address} ({exc}): start it "
                             "or check --scheduler") from None
        try:
            self.client.wait_for_workers(1, timeout=connect_timeout)
        except (TimeoutError, OSError):
            self.client.close()
            raise InputError(f"the Dask cluster at {address} has no workers: start one with "
                             f"`dask worker {address}`") from None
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
        try:
            for f in self._distributed.as_completed(list(futures), loop=self.client.loop):
                spec = futures[f]
                try:
                    summary = f.result()
                except Exception as exc:  # the worker itself was lost
                    summary = error_summary(spec, "crash", f"the Dask worker failed: "
                                            f"{type(exc).__name__}: {exc}")
                done(summary)
        except BaseException:  # Ctrl-C: drop what has not started
            self.client.cancel(list(futures))
            raise

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.run(close_slots)
        self.client.close()


# -- progress ---------------------------------------------------------------------------------


class BatchProgress:
    """One status line on a terminal: done, failed, running, and the time left. Silent
    when the stream is not a terminal (CI logs get the final line only)."""

    def __init__(self, total: int, slots: int, stream: Any = sys.stderr,
                 enabled: bool | None = None):
        self.total, self.slots, self.stream = total, slots, stream
        self.enabled = stream.isatty() if enabled is None else enabled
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
        self._show()

    def finished(self, summary: Mapping[str, Any]) -> None:
        with self._lock:
            self.done += 1
            self._running = max(0, self._running - 1)
            self.failed += summary["status"] == "fail"
            self.errors += summary["status"] == "error"
        self._show()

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


# -- reports ----------------------------------------------------------------------------------


def exit_code(summaries: Sequence[Mapping[str, Any]]) -> int:
    """3 when a scenario crashed, timed out or raised; else 1 when a criterion failed; else 0."""
    if any(s["status"] == "error" for s in summaries):
        return CANNOT_FINISH
    if any(s["status"] == "fail" for s in summaries):
        return CRITERIA_FAILED
    return 0


def batch_summary(matrix: Matrix, summaries: Sequence[dict[str, Any]], started: str,
                  wall_time: float, where: str, slots: int, timeout: float) -> dict[str, Any]:
    """summary.json: everything about the batch and every scenario, in matrix order."""
    ordered = sorted(summaries, key=lambda s: s["index"])
    counts = {"scenarios": len(ordered),
              **{k: sum(s["status"] == v for s in ordered)
                 for k, v in (("passed", "pass"), ("failed", "fail"), ("errors", "error"))}}
    return {"schema_version": SUMMARY_SCHEMA, "tool_version": __version__,
            "matrix": str(matrix.path), "matrix_sha256": matrix.sha256,
            "out": str(Path(matrix.scenarios[0].out)) if matrix.scenarios else "",
            "started": started, "wall_time": wall_time, "executor": where, "slots": slots,
            "timeout": timeout, "counts": counts, "exit_code": exit_code(ordered),
            "scenarios": ordered}


VALUE_COLUMNS = ("Ti", "Kp", "M", "phi_m_deg", "tau", "Ku", "Tu", "experiments")


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def write_csv(report: Mapping[str, Any], path: Path) -> None:
    """One row per scenario; axis columns are ``axis.NAME``."""
    scen = report["scenarios"]
    axes = list(dict.fromkeys(k for s in scen for k in s["axes"]))
    head = ["id", "status", "error_kind", "procedure", "plant", "seed",
            *(f"axis.{a}" for a in axes), *VALUE_COLUMNS, "criteria_passed",
            "criteria_total", "reason", "wall_time", "folder"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for s in scen:
        crit = s["criteria"]
        w.writerow([s["id"], s["status"], s["error_kind"] or "", s["procedure"], s["plant"],
                    s["seed"], *(_cell(s["axes"].get(a)) for a in axes),
                    *(_cell(s["values"].get(k)) for k in VALUE_COLUMNS),
                    sum(c["passed"] for c in crit), len(crit), s["reason"] or "",
                    f"{s['wall_time']:.3f}", s["folder"]])
    path.write_text(buf.getvalue())


STATUS_MARK = {"pass": "✅ pass", "fail": "❌ fail", "error": "💥 error"}


def markdown(report: Mapping[str, Any]) -> str:
    """summary.md: the counts, a table of the scenarios, and what failed."""
    c = report["counts"]
    name = Path(report["matrix"]).name

    def esc(text: Any) -> str:
        return _cell(text).replace("|", "\\|").replace("\n", " ")

    lines = [f"### pilead-fmi batch: {name}", "",
             f"**{c['scenarios']} scenarios: {c['passed']} passed, {c['failed']} failed, "
             f"{c['errors']} errors** (exit {report['exit_code']}; {report['wall_time']:.1f} s "
             f"on {report['executor']}, {report['slots']} slots)", "",
             "| scenario | status | Ti [s] | Kp [V/m] | M [%] | Ku [V/m] | criteria | note |",
             "|---|---|---:|---:|---:|---:|---|---|"]
    for s in report["scenarios"]:
        v, crit = s["values"], s["criteria"]
        status = STATUS_MARK[s["status"]] + (f" ({s['error_kind']})" if s["error_kind"] else "")
        ok = f"{sum(x['passed'] for x in crit)}/{len(crit)}" if crit else "-"
        lines.append(f"| {esc(s['id'])} | {status} | {esc(_fmt(v.get('Ti')))} | "
                     f"{esc(_fmt(v.get('Kp')))} | {esc(_fmt(v.get('M')))} | "
                     f"{esc(_fmt(v.get('Ku')))} | {ok} | {esc(s['reason'] or '')} |")
    bad = [s for s in report["scenarios"] if s["status"] != "pass"]
    if bad:
        lines += ["", "<details><summary>failures and errors</summary>", ""]
        for s in bad:
            lines.append(f"- **{s['id']}**: {s['reason']}")
            lines += [f"  - ❌ {x['message']}" for x in s["criteria"] if not x["passed"]]
        lines += ["", "</details>"]
    return "\n".join(lines) + "\n"


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else _cell(v)


def _attachment(out: Path, rel: str) -> str:
    """A path GitLab can resolve: relative to the job's folder (the project root) when the
    file lies inside it, else absolute."""
    full = (out / rel).resolve()
    try:
        return str(full.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(full)


def junit(report: Mapping[str, Any]) -> ET.ElementTree:
    """junit.xml: one testsuite, one testcase per scenario; a failed criterion is a
    failure, a crash, timeout or exception an error; the log path in system-out."""
    c = report["counts"]
    out = Path(report["out"])
    stem = Path(report["matrix"]).stem
    total_time = f"{report['wall_time']:.3f}"
    root = ET.Element("testsuites", name="pilead-fmi batch", tests=str(c["scenarios"]),
                      failures=str(c["failed"]), errors=str(c["errors"]), time=total_time)
    suite = ET.SubElement(root, "testsuite", name=f"pilead-fmi batch {stem}",
                          tests=str(c["scenarios"]), failures=str(c["failed"]),
                          errors=str(c["errors"]), skipped="0", time=total_time,
                          timestamp=report["started"], hostname=socket.gethostname())
    for s in report["scenarios"]:
        case = ET.SubElement(suite, "testcase", name=s["id"], classname=f"pilead-fmi.{stem}",
                             time=f"{s['wall_time']:.3f}")
        checks = [("PASS " if x["passed"] else "FAIL ") + f"{x['criterion']}: {x['message']}"
                  for x in s["criteria"]]
        if s["status"] == "error":
            e = ET.SubElement(case, "error", message=s["reason"] or "error",
                              type=s["error_kind"] or "error")
            e.text = "\n".join([s["reason"] or "", *([s["stderr_tail"]] if s["stderr_tail"]
                                                     else [])])
        elif s["status"] == "fail":
            failed = [x["message"] for x in s["criteria"] if not x["passed"]]
            f = ET.SubElement(case, "failure", message="; ".join(failed), type="criterion")
            f.text = "\n".join(checks)
        text = checks + [f"{k} = {_cell(v)}" for k, v in s["values"].items()]
        # GitLab links the first attachment: for an error the stack, else the session log
        first = ("stderr_log", "log_file") if s["status"] == "error" else ("log_file",
                                                                         "stderr_log")
        log = s[first[0]] or s[first[1]] or s["result_json"]
        if log:
            text.append(f"[[ATTACHMENT|{_attachment(out, log)}]]")
        ET.SubElement(case, "system-out").text = "\n".join(text)
    tree = ET.ElementTree(root)
    ET.indent(tree)
    return tree


def write_reports(report: Mapping[str, Any], out: Path) -> list[Path]:
    """summary.json, summary.csv, summary.md (also appended to $GITHUB_STEP_SUMMARY) and
    junit.xml in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / n for n in ("summary.json", "summary.csv", "summary.md", "junit.xml")]
    tmp = files[0].with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    os.replace(tmp, files[0])
    write_csv(report, files[1])
    md = markdown(report)
    files[2].write_text(md)
    junit(report).write(files[3], encoding="UTF-8", xml_declaration=True)
    step = os.environ.get("GITHUB_STEP_SUMMARY")
    if step:
        with open(step, "a", encoding="utf-8") as f:
            f.write(md + "\n")
    return files


# -- the command ------------------------------------------------------------------------------


def run_matrix(matrix: Matrix, executor: Executor, where: str,
               progress: BatchProgress | None = None) -> dict[str, Any]:
    """Check a loaded matrix where it will run, run every scenario once, and return the
    batch summary (reports not yet written). Matrix errors raise InputError before any
    scenario runs."""
    problems = executor.check(matrix.scenarios)
    if problems:
        errors = matrix.errors()
        for index, field, message, about_key in problems:
            path = matrix.place(index, field)
            if about_key and path and isinstance(path[-1], int):
                path = path[:-1]  # a bad key on an axis: name the axis, not its value
            errors.add(path, message)
        errors.raise_any()
    started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    t0 = time.monotonic()
    summaries: list[dict[str, Any]] = []
    progress = progress or BatchProgress(len(matrix.scenarios), executor.slots)
    lock = threading.Lock()

    def done(summary: dict[str, Any]) -> None:
        with lock:
            summaries.append(summary)
        progress.finished(summary)

    try:
        executor.run(matrix.scenarios, progress.started, done)
    finally:
        progress.close()
    timeout = matrix.scenarios[0].timeout if matrix.scenarios else 0.0
    return batch_summary(matrix, summaries, started, time.monotonic() - t0, where,
                         executor.slots, timeout)


def main(args: argparse.Namespace) -> int:
    """``pilead-fmi batch MATRIX.toml [--jobs N] [--scheduler ADDRESS] [--out DIR]
    [--timeout S] [--log LEVEL] [--json]``; returns the exit code."""
    if args.jobs < 1:
        raise InputError(f"--jobs {args.jobs}: give at least 1 slot")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise InputError(f"--timeout {args.timeout:g}: give a positive number of seconds")
    if args.scheduler and args.jobs != 1:
        raise InputError("--jobs counts slots on this machine; with --scheduler the cluster's "
                         "worker threads are the slots: drop --jobs")
    out = Path(args.out)
    matrix = load(args.matrix, out=out, timeout=args.timeout, log=getattr(args, "log", None))
    executor: Executor
    if args.scheduler:
        executor = DaskExecutor(args.scheduler, matrix.fmus)
        where = f"Dask {args.scheduler}"
    else:
        executor = LocalExecutor(min(args.jobs, len(matrix.scenarios)))
        where = "this machine"
    try:
        report = run_matrix(matrix, executor, where)
    finally:
        executor.close()
    files = write_reports(report, out)
    c = report["counts"]
    print(f"pilead-fmi batch: {c['scenarios']} scenarios, {c['passed']} passed, {c['failed']} "
          f"failed, {c['errors']} errors in {report['wall_time']:.1f} s; reports in "
          f"{files[0].parent}", file=sys.stderr)
    for s in report["scenarios"]:
        if s["status"] != "pass":
            print(f"  {s['status']}: {s['id']}: {s['reason']}", file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=2))
    return int(report["exit_code"])
