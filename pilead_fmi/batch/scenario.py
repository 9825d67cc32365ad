"""One scenario: what runs in its child process, and the summary it comes back as.

:func:`run_scenario` runs the session through :mod:`pilead_fmi.api` (imported there, in the
child), checks the criteria on its result, and sends its stderr and stdout, C code's too, to
the scenario's folder. Whatever happens to it, a scenario comes back as one small summary
(:func:`base_summary` holds the fields every summary has), so that the reports need no other
source. A vendor FMU reaches the process by content (:func:`materialize`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
import socket
import sys
import time
import traceback
import uuid
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..cache import cache_root, sha256_file
from ..errors import CannotFinish, PileadError
from ..schema import clean
from ..text import units_of
from .criteria import evaluate
from .matrix import ScenarioSpec

VARYING_FIELDS = ("wall_time", "worker", "process")
"""Fields of a scenario summary that differ from run to run of the same matrix: how long it
took and which processes ran it. Everything else is a function of the matrix and the seeds."""

STDERR_LOG = "stderr.log"
"""What a scenario's process wrote to stderr and stdout (FMU messages, warnings, and on a
crash the faulthandler's traceback), in the scenario's folder; removed when empty."""

HEADLINE = (("Ti", ("Ti",)), ("Kp", ("Kp",)), ("M", ("M",)), ("phi_m_deg", ("phi_m_deg",)),
            ("tau", ("lead", "tau")), ("Ku", ("zn", "Ku")), ("Tu", ("zn", "Tu")),
            ("experiments", ("experiments",)), ("ticks", ("ticks",)),
            *((f"{key}_{field}", ("robustness", loop, field))
              for key, loop in (("pi", "PI"), ("lead", "PI-Lead"), ("pid", "PID"))
              for field in ("pm_deg", "gm_db", "ms")))
"""The numbers of a result that every summary carries (name, path in the result JSON):
the tuned values, and the measured margins of each loop (``pi_pm_deg``, ``lead_ms``, ...)."""

BENCH_VALUES = ("plant_seconds", "pm_deg", "gm_db", "ms", "overshoot", "load_iae_ratio",
                "u_noise_ratio", "verdict")
"""The numbers of each bench method (the result's ``bench``) a summary carries."""


# -- the summary ------------------------------------------------------------------------------


def worker() -> str:
    """This process, as a summary names it (host:pid)."""
    return f"{socket.gethostname()}:{os.getpid()}"


def base_summary(spec: ScenarioSpec) -> dict[str, Any]:
    """A scenario's summary before it has run (the fields every summary has)."""
    return {"id": spec.id, "index": spec.index, "status": "error", "error_kind": None,
            "reason": None, "procedure": spec.procedure, "plant": spec.plant_label,
            "seed": spec.seed, "log": spec.log, "axes": dict(spec.axes), "criteria": [],
            "values": {}, "verdicts": {}, "recommended": None, "completed": False,
            "folder": spec.id, "result_json": None,
            "gain_unit": None, "log_file": None, "stderr_log": None, "stderr_tail": None,
            "wall_time": 0.0,
            "worker": worker(), "process": None}


def error_summary(spec: ScenarioSpec, kind: str, reason: str,
                  since: float | None = None) -> dict[str, Any]:
    """The summary of a scenario that did not come back from its process. One whose
    session finished (its result.json complete: the summary, not the work, was lost with a
    Dask scheduler or a process that died after it) is judged from that result; with
    ``since`` (a time.time()), only a folder written since then is read."""
    s = base_summary(spec)
    s.update(status="error", error_kind=kind, reason=reason)
    folder = Path(spec.out) / spec.id
    if folder.is_dir() and (since is None or _written_since(folder, since)):
        result = _read_result(folder)
        if result is not None:
            _add_result(s, result)
            if result.get("completed"):
                _judge(s, spec, result)
                s["reason"] = "; ".join(filter(None, [s["reason"], (
                    f"its session finished, but its summary was lost ({reason}): judged "
                    "from its result.json")]))
        s.update(_files(folder, Path(spec.out)))
    return s


def _written_since(folder: Path, since: float) -> bool:
    """The scenario's folder was made (or its result written) at or after ``since``."""
    try:
        return max(p.stat().st_mtime for p in (folder, *folder.glob("result.json"))) >= since
    except OSError:
        return False


def _read_result(folder: Path) -> dict[str, Any] | None:
    with contextlib.suppress(OSError, ValueError):
        data = json.loads((folder / "result.json").read_text())
        return data if isinstance(data, dict) else None
    return None


def _judge(summary: dict[str, Any], spec: ScenarioSpec, result: Mapping[str, Any]) -> None:
    """pass or fail by the scenario's criteria, and why it failed."""
    checks = [evaluate(c, result) for c in spec.criteria]
    failed = [c for c in checks if not c["passed"]]
    summary.update(status="fail" if failed else "pass", error_kind=None, criteria=checks,
                   reason="; ".join(c["message"] for c in failed) or None)


def _add_result(summary: dict[str, Any], result: Mapping[str, Any]) -> None:
    """The headline numbers of a result, whether its session finished or stopped."""
    summary["values"] = {name: _dig(result, path) for name, path in HEADLINE
                         if _dig(result, path) is not None}
    summary["completed"] = bool(result.get("completed"))
    verdicts = result.get("verdicts")
    if isinstance(verdicts, Mapping):  # the verdict on each controller, where judged
        summary["verdicts"] = {k: v.get("verdict") if isinstance(v, Mapping) else v
                               for k, v in verdicts.items()}
    rec = result.get("recommended")
    if rec is not None:
        summary["recommended"] = rec.get("controller") if isinstance(rec, Mapping) else rec
    summary["gain_unit"] = "/".join(units_of(result.get("plant")))
    if result.get("bench"):  # the methods of --baselines: their table's numbers
        summary["bench"] = {name: {k: row.get(k) for k in BENCH_VALUES}
                            for name, row in result["bench"].items()}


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


def _dig(data: Mapping[str, Any], path: Sequence[str]) -> Any:
    node: Any = data
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def _relative(path: Path, out: Path) -> str:
    return os.path.relpath(path, out)


# -- in the child process --------------------------------------------------------------------


def run_scenario(spec: ScenarioSpec) -> dict[str, Any]:
    """Run one scenario in this (child) process: the session, its criteria, its summary.

    An error of the procedure or the FMU is the scenario's result, not this process's end.
    """
    from .. import api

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
            settings = api.settings_from(dict(spec.settings) | {"seed": spec.seed},
                                         dict(spec.analysis) or None)
            # The scenario's own process is the supervised one (the slot's child): the FMU
            # runs in it, and a crash or hang costs this scenario alone.
            session = api.run_session(spec.plant, settings, command=spec.command, log=spec.log,
                                      log_dir=out, session_id=spec.id, plots=spec.plots,
                                      progress=False, isolate=False)
            result = session.result
            _judge(summary, spec, result)
        except PileadError as exc:
            summary.update(status="error", error_kind="exception", reason=str(exc))
        except Exception as exc:
            traceback.print_exc()
            summary.update(status="error", error_kind="exception",
                           reason=f"{type(exc).__name__}: {exc}")
    if result is None:  # what a stopped procedure left
        result = _read_result(folder)
    if result is not None:
        _add_result(summary, result)
    summary.update(_files(folder, out))
    summary["wall_time"] = time.monotonic() - t0
    return clean(summary)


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
    here = spec.plant.fmu
    if here and Path(here).is_file() and _sha256_of(Path(here)) == sha:
        return spec

    target = cache_root() / "content" / sha[:24] / name
    if target.is_file():
        return _at(spec, target)
    if blob is None:
        raise CannotFinish(f"the FMU {name} (sha256 {sha[:12]}) is not on this machine and was "
                           "not sent with the scenario")
    if hashlib.sha256(blob).hexdigest() != sha:
        raise CannotFinish(f"the FMU {name} arrived damaged (sha256 mismatch)")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{name}.{uuid.uuid4().hex}")
    tmp.write_bytes(blob)
    os.replace(tmp, target)
    return _at(spec, target)


def _at(spec: ScenarioSpec, fmu: Path) -> ScenarioSpec:
    return dataclasses.replace(spec, plant=dataclasses.replace(spec.plant, fmu=str(fmu)))
