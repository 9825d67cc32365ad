"""``pilead-fmi replay``: work from a session log alone.

Two jobs:

- ``replay LOG.mcap`` runs the same procedure (``tune`` or ``zn``, with the recorded settings,
  optionally other analysis settings) on the log instead of a plant: each experiment the
  procedure asks for is answered with the recorded trace of exactly that specification
  (:class:`pilead_fmi.runners.LogRunner`). With the recorded settings the result JSON equals
  the live one except the fields in :data:`pilead_fmi.report.NON_REPRODUCIBLE`.
- ``replay LOG.mcap --against FMU`` drives a plant FMU open loop with each experiment's
  recorded u(t) and d(t) and reports how its output fits the recorded y_measured: the way to
  check a model against a log taken on real hardware.
"""

from __future__ import annotations

import datetime as _dt
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import __version__
from .errors import InputError
from .record import SessionLog, read_session
from .vocabulary import COMMANDS, LogLevel
from .wiring import PlantSpec

if TYPE_CHECKING:
    from .api import SessionOutput

__all__ = ["main", "replay"]



def main(log_file: str | Path, *, against: str | Path | None = None,
         input: str | None = None, output: str | None = None,
         disturbance: str | None = None, params: Mapping[str, float | bool] | None = None,
         permanent_band: tuple[float, float] | None = None, json: str | Path | None = None,
         log: LogLevel = "summary", log_dir: str | Path = "logs", plots: bool = True,
         progress: bool | str | None = None, fmu_timeout: float | None = None) -> int:
    """The ``replay`` command: print the report, write the files; returns the exit code
    (errors raise PileadError).

    ``against`` checks that FMU against the log (with its ``input``, ``output``,
    ``disturbance`` and ``params``); else the procedure runs again on the log, optionally
    with another ``permanent_band``. ``json`` also writes the result JSON there ("-":
    stdout, and no tables). ``progress``: None shows a status line on a terminal
    (elsewhere the warnings only), False nothing.
    """
    if json is not None:
        from .outputs import check_writable

        check_writable(json)
    session_log = read_session(log_file, warn=False)
    if session_log.warning:
        print(f"pilead-fmi replay: warning: {session_log.warning}", file=sys.stderr)
    if against:
        from .model_check import model_fit_contained, model_fit_failed, model_fit_text
        from .record.coherence import check_coherent

        if permanent_band:
            raise InputError("re-analyses the procedure: leave out the FMU to check against",
                             "permanent_band")
        data = model_fit_contained(session_log, against, input=input, output=output,
                                   disturbance=disturbance, params=dict(params or {}),
                                   fmu_timeout=fmu_timeout)
        check_coherent(session_log)  # before the fit is told: the FMU's own faults first
        if json:
            from .outputs import write_json

            write_json(data, json)
        if json != "-":
            sys.stdout.write(model_fit_text(data))
        failed = model_fit_failed(data)
        if failed:
            raise failed
        return 0
    if progress is None:  # replay reads, it does not simulate: a status line on a terminal,
        progress = "warnings"  # elsewhere its warnings only, as tune writes them
    wired = next((n for n, v in (("input", input), ("output", output),
                                 ("disturbance", disturbance), ("params", params)) if v), None)
    if wired:
        raise InputError("is for the model checked against the log: give that FMU too",
                         wired)
    out = replay(session_log, permanent_band=permanent_band, log_level=log, log_dir=log_dir,
                 plots=plots, json_path=json, progress=progress)
    if json != "-":
        sys.stdout.write(out.text)
    print(f"replay written to {out.folder}", file=sys.stderr)
    return 0


# -- the procedure on the log ----------------------------------------------------------------


def replay(log: SessionLog, *, permanent_band: tuple[float, float] | None = None,
           analysis: dict[str, Any] | None = None, log_level: LogLevel = "summary",
           log_dir: str | Path = "logs", plots: bool = True,
           json_path: str | Path | None = None, progress: bool | str | None = None
           ) -> SessionOutput:
    """Run the log's procedure again on the log, no FMU: the log answers each experiment
    with the recorded trace of exactly that specification (:class:`~pilead_fmi.runners.
    LogRunner`), and the same analysis reads it.

    Parameters
    ----------
    log : SessionLog
        A session log of ``tune``, ``pilead`` or ``zn`` with ticks
        (:func:`pilead_fmi.record.read_session`).
    permanent_band : (float, float), optional
        Another band of growth per cycle read as a permanent oscillation.
    analysis : dict, optional
        Other AnalysisSettings fields by name.
    log_level, log_dir, plots, json_path, progress
        As :func:`pilead_fmi.api.run_session` takes them, for the replay's own session.

    Returns
    -------
    SessionOutput
        With the recorded settings, its result equals the live one except the fields of
        :data:`pilead_fmi.report.NON_REPRODUCIBLE`.

    Raises
    ------
    CannotFinish
        Other settings need an experiment the log does not hold: which, and why.
    """
    from . import api
    from .runners import LogRunner

    meta = log.metadata
    command = meta.get("command")
    if command not in COMMANDS:
        raise InputError(f"{log.path.name} has no pilead-fmi command metadata (tune, pilead or "
                         "zn): it was not written by `pilead-fmi tune`; check a model against it "
                         "with `pilead-fmi replay LOG --against FMU`")
    recorded = meta.get("settings")
    if not isinstance(recorded, dict):
        raise InputError(f"{log.path.name} has no recorded settings: it cannot be replayed")
    overrides = dict(analysis or {})
    if permanent_band is not None:
        overrides["permanent_band"] = tuple(permanent_band)
    options = {k: v for k, v in recorded.items() if k != "analysis"}
    options.setdefault("robustness", "off")  # a log from before the robustness experiment
    options.setdefault("relay", "off")  # ... and from before the relay's seed
    an = {**dict(recorded.get("analysis") or {}), **overrides}
    settings = api.settings_from(options, an)
    setup = log.setup()
    plant = PlantSpec.from_json(meta.get("plant") or {})
    runner = LogRunner(log)
    started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    replay_meta = {**meta, "started": started, "log_level": log_level,
                   "settings": settings.to_json(), "tool_version": __version__,
                   "replay_of": {"file": str(log.path), "started": meta.get("started"),
                                 "tool_version": meta.get("tool_version"),
                                 "truncated": log.truncated}}
    for k in ("json_keys", "format_version", "timeline"):
        replay_meta.pop(k, None)
    return api.run_session(plant, settings, command=command, log=log_level, log_dir=log_dir,
                           session_id=api.new_session_id("replay"), plots=plots,
                           progress=progress, json_path=json_path, runner=runner, setup=setup,
                           log_metadata=replay_meta)
