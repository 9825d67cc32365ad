"""``pilead-fmi batch``: load a matrix, check it where it will run, run every scenario once,
write the reports.

Nothing runs until every scenario has passed both checks (the matrix file's, and the
settings and FMU variables' in a slot): a problem is exit 2 before anything runs. Then the
exit code says the worst that happened (:func:`.reports.exit_code`): 3 a scenario crashed,
timed out or raised, 1 a criterion failed, 0 all passed.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json as _json
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from ..errors import (
    INTERRUPTED,
    TERMINATED,
    InputError,
    InterruptShield,
    Terminated,
    uninterrupted,
)
from ..outputs import check_folder
from ..vocabulary import LogLevel
from .executors import (
    BatchProgress,
    DaskExecutor,
    Executor,
    LocalExecutor,
    check_address,
    interrupted_summary,
)
from .matrix import MAX_SCENARIOS, Matrix, load
from .reports import batch_summary, reserve_reports, write_reports

MAX_JOBS = 256
"""The most local slots: each is a process with its own FMU and numba runtime (~150 MB);
more than the cores only queue."""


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
    t0, wall0 = time.monotonic(), time.time() - 1.0  # a file system's coarse mtimes
    summaries: list[dict[str, Any]] = []
    progress = progress or BatchProgress(len(matrix.scenarios), executor.slots)
    lock = threading.Lock()

    def done(summary: dict[str, Any]) -> None:
        with lock:
            summaries.append(summary)
        progress.finished(summary)

    stopped = None
    try:
        executor.run(matrix.scenarios, progress.started, done)
    except KeyboardInterrupt:
        stopped = INTERRUPTED
    except Terminated:
        stopped = TERMINATED
    finally:
        progress.close()
    if stopped:  # the reports tell what finished; the rest are interrupted
        finished = {s["index"] for s in summaries}
        summaries += [interrupted_summary(s, since=wall0) for s in matrix.scenarios
                      if s.index not in finished]
    timeout = matrix.scenarios[0].timeout if matrix.scenarios else 0.0
    report = batch_summary(matrix, summaries, started, time.monotonic() - t0, where,
                           executor.slots, timeout)
    if stopped:
        report["exit_code"] = stopped
    return report


def main(matrix: str | Path, *, jobs: int = 1, scheduler: str | None = None,
         out: str | Path = "batch-out", timeout: float = 600.0, log: LogLevel | None = None,
         json: bool = False, max_scenarios: int = MAX_SCENARIOS,
         connect_timeout: float = 30.0) -> int:
    """``pilead-fmi batch``: run the matrix file on ``jobs`` local slots or the Dask cluster
    at ``scheduler``, write the reports to ``out``, print the summary JSON with ``json``;
    returns the exit code. ``log`` overrides every scenario's session log."""
    if not isinstance(jobs, int) or not 1 <= jobs <= MAX_JOBS:
        raise InputError(f"{jobs}: give 1 to {MAX_JOBS} slots (this machine has "
                         f"{os.cpu_count()} cores)", "jobs")
    if not isinstance(max_scenarios, int) or max_scenarios < 1:
        raise InputError(f"{max_scenarios}: give a positive number", "max_scenarios")
    if not (math.isfinite(connect_timeout) and connect_timeout > 0):
        raise InputError(f"{connect_timeout:g}: give a positive number of seconds",
                         "connect_timeout")
    if scheduler is not None:
        check_address(scheduler)
    if not (math.isfinite(timeout) and timeout > 0):
        raise InputError(f"{timeout:g}: give a positive number of seconds", "timeout")
    if scheduler and jobs != 1:
        raise InputError("counts slots on this machine; with a scheduler the cluster's worker "
                         "threads are the slots: leave it out", "jobs")
    out = Path(out)
    check_folder(out, "out")
    loaded = load(matrix, out=out, timeout=timeout, log=log, max_scenarios=max_scenarios)
    fresh = not Path(out).exists()
    spare = reserve_reports(out, len(loaded.scenarios))  # before the logs can fill the disk
    executor: Executor
    # A second Ctrl-C, however soon after the first, must not cost the reports.
    with InterruptShield() as shield:
        try:
            if scheduler:
                executor = DaskExecutor(scheduler, loaded.fmus, connect_timeout)
                where = f"Dask {scheduler}"
            else:
                executor = LocalExecutor(min(jobs, len(loaded.scenarios)))
                where = "this machine"
            try:
                report = run_matrix(loaded, executor, where)
            finally:
                shield.closing()
                with uninterrupted():
                    executor.close()
            with uninterrupted():
                files = write_reports(report, out, reserved=spare)
        finally:
            if spare is not None:
                spare.unlink(missing_ok=True)
            if fresh:  # a matrix refused before any scenario ran leaves no folder behind
                with contextlib.suppress(OSError):
                    Path(out).rmdir()
    c = report["counts"]
    print(f"pilead-fmi batch: {c['scenarios']} scenarios, {c['passed']} passed, {c['failed']} "
          f"failed, {c['errors']} errors in {report['wall_time']:.1f} s; reports in "
          f"{files[0].parent}", file=sys.stderr)
    cut = [s for s in report["scenarios"] if s["error_kind"] == "interrupted"]
    for s in report["scenarios"]:
        if s["status"] != "pass" and s not in cut:
            print(f"  {s['status']}: {s['id']}: {s['reason']}", file=sys.stderr)
    if report["exit_code"] in (INTERRUPTED, TERMINATED):
        signal = "Ctrl-C" if report["exit_code"] == INTERRUPTED else "SIGTERM"
        print(f"pilead-fmi batch: interrupted by {signal}: the reports hold the "
              f"{c['scenarios'] - len(cut)} scenarios that finished, the other {len(cut)} "
              "are marked interrupted", file=sys.stderr)
    if json:
        print(_json.dumps(report, indent=2))
    return int(report["exit_code"])
