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
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import __version__
from .errors import InputError
from .loop import play
from .record import SessionLog, read_session
from .vocabulary import COMMANDS, LogLevel
from .wiring import DEFAULT_UNITS, PlantSpec, check_wiring, units

if TYPE_CHECKING:
    from .api import SessionOutput

__all__ = ["main", "model_fit", "model_fit_text", "replay"]



def main(log_file: str | Path, *, against: str | Path | None = None,
         input: str | None = None, output: str | None = None,
         disturbance: str | None = None, params: Mapping[str, float | bool] | None = None,
         permanent_band: tuple[float, float] | None = None, json: str | Path | None = None,
         log: LogLevel = "summary", log_dir: str | Path = "logs", plots: bool = True,
         progress: bool | None = None, fmu_timeout: float | None = None) -> int:
    """The ``replay`` command: print the report, write the files; returns the exit code
    (errors raise PileadError).

    ``against`` checks that FMU against the log (with its ``input``, ``output``,
    ``disturbance`` and ``params``); else the procedure runs again on the log, optionally
    with another ``permanent_band``. ``json`` also writes the result JSON there ("-":
    stdout, and no tables). ``progress``: None shows a status line on a terminal only,
    False nothing.
    """
    if json is not None:
        from .outputs import check_writable

        check_writable(json)
    session_log = read_session(log_file, warn=False)
    if session_log.warning:
        print(f"pilead-fmi replay: warning: {session_log.warning}", file=sys.stderr)
    if against:
        if permanent_band:
            raise InputError("re-analyses the procedure: leave out the FMU to check against",
                             "permanent_band")
        data = model_fit_contained(session_log, against, input=input, output=output,
                                   disturbance=disturbance, params=dict(params or {}),
                                   fmu_timeout=fmu_timeout)
        if json:
            from .outputs import write_json

            write_json(data, json)
        if json != "-":
            sys.stdout.write(model_fit_text(data))
        return 0
    if progress is None:  # replay reads, it does not simulate: a status line on a terminal only
        progress = sys.stderr.isatty()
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
           json_path: str | Path | None = None, progress: bool | None = None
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


# -- a model against the log -----------------------------------------------------------------


def _against_spec(log: SessionLog, info: Any, input: str | None, output: str | None,
                  disturbance: str | None, params: Mapping[str, float | bool]) -> PlantSpec:
    """The FMU's wiring: the options, else the log's plant's names; the log's start values
    where the FMU has such parameters, then ``params``; the seed where the log's plant took
    it and the FMU has that parameter, so that the same FMU reproduces the recorded noise;
    the log's interface (Model Exchange and its RK4 sub-steps) where the FMU has it."""
    from .plant import INTERFACES

    meta = log.metadata.get("plant")
    recorded_spec = PlantSpec.from_json(meta) if isinstance(meta, dict) and meta else None
    roles = recorded_spec.roles() if recorded_spec else None
    inp = input or (roles.input if roles else None)
    out = output or (roles.output if roles else None)
    if not inp or not out:
        raise InputError(f"{log.path.name} does not name its plant's input and output: give "
                         "those of the FMU to check against", "input" if not inp else "output")
    have = {v.name for v in info.variables}
    dist = disturbance or (roles.disturbance if roles else None)
    if disturbance is None and dist not in have:
        dist = None  # the log's disturbance input: this model has none
    settable = {v.name for v in info.variables if v.causality == "parameter"
                and v.variability != "constant"}
    recorded = (meta.get("params") or {}) if isinstance(meta, dict) else {}
    start = {k: v for k, v in recorded.items() if k in settable} | dict(params)
    seed = roles.seed_param if roles and roles.seed_param in settable else None
    how: dict[str, Any] = {"dt": _tick(log)}
    if recorded_spec and INTERFACES.get(recorded_spec.interface) in info.interfaces:
        how |= {"interface": recorded_spec.interface, "me_substeps": recorded_spec.me_substeps}
    spec = PlantSpec(fmu=str(info.path), input=inp, output=out, disturbance=dist,
                     seed_param=seed, params=start, **how)
    problems = check_wiring(spec, info)
    if problems:
        raise problems[0]
    return spec


def model_fit(log: SessionLog, fmu: str | Path, *, input: str | None = None,
              output: str | None = None, disturbance: str | None = None,
              params: Mapping[str, float | bool] | None = None,
              watch: Any = None) -> dict[str, Any]:
    """Drive ``fmu`` open loop with each recorded experiment's u(t) and d(t), and compare its
    output with the recorded y_measured: the way to check a model against a log.

    Parameters
    ----------
    log : SessionLog
        A session log with ticks (``--log full``), from :func:`pilead_fmi.record.read_session`.
    fmu : str or Path
        The model to check.
    input, output, disturbance : str, optional
        Its variables (default: the names the log's plant had).
    params : mapping, optional
        Start values, after the log's own where the FMU has such parameters.

    Returns
    -------
    dict
        The report's JSON: per experiment ``rms_error`` and ``peak_error`` of (FMU output -
        recorded y_measured) in the output's unit, and both over all experiments.
    """
    from .plant import Plant, inspect_fmu
    from .schema import clean

    if not log.has_ticks:
        raise InputError(f"{log.path.name} holds no ticks (recorded with --log summary): "
                         "checking a model needs a log recorded with --log full")
    info = inspect_fmu(fmu)
    spec = _against_spec(log, info, input, output, disturbance, params or {})
    inp, out, dist, seed_param = spec.input, spec.output, spec.disturbance, spec.seed_param
    start = dict(spec.params)
    rows = []
    skipped_d = False
    with Plant(fmu, inp, out, dist, (), start, **spec.stepping()) as plant:
        for rec in log.experiments:
            tr = rec.trace
            if tr is None:
                continue
            seed = {seed_param: rec.seed} if seed_param and rec.seed is not None else {}
            plant.reset(seed)
            u = np.ascontiguousarray(tr.u, dtype=np.float64)
            d = np.ascontiguousarray(tr.d, dtype=np.float64)
            if plant.disturbance is None and np.any(d != 0):
                skipped_d = True
            y, done, status = play(plant, u, d, watch)
            plant.flush_log()
            err = y[:done] - tr.y_measured[:done]
            err = err[np.isfinite(err)]
            rows.append({
                "index": rec.index, "step": rec.experiment.step if rec.experiment else "",
                "controller": rec.experiment.controller.kind if rec.experiment else "",
                "ticks": int(tr.n), "compared": int(len(err)),
                "rms_error": float(np.sqrt(np.mean(err**2))) if len(err) else None,
                "peak_error": float(np.max(np.abs(err))) if len(err) else None,
                "fmu_error": (f"the FMU returned status {status} at t = "
                              f"{(done - 1) * plant.dt:.4f} s: {plant.status_detail()}"
                              if status else None),
            })
        fmu_name, sha = plant.info.path.name, plant.info.sha256
    rms = [r["rms_error"] for r in rows if r["rms_error"] is not None]
    n = [r["compared"] for r in rows if r["rms_error"] is not None]
    total = math.sqrt(sum(e * e * k for e, k in zip(rms, n, strict=True)) / sum(n)) if n else None
    return clean({
        "log": str(log.path), "fmu": fmu_name, "sha256": sha, "input": inp, "output": out,
        "unit": units(spec, info)["output"], "dt": spec.dt,
        "interface": plant.interface,
        "disturbance": dist, "start_values": start, "seed_parameter": seed_param,
        "truncated": log.truncated, "disturbance_ignored": skipped_d,
        "experiments": rows, "rms_error": total,
        "peak_error": max((r["peak_error"] for r in rows if r["peak_error"] is not None),
                          default=None),
    })


def _tick(log: SessionLog) -> float:
    """The tick the log's u(t) was applied at: the model is stepped at the same one."""
    ticks = {rec.trace.dt for rec in log.experiments if rec.trace is not None}
    if len(ticks) > 1:
        raise InputError(f"{log.path.name} holds experiments at different ticks "
                         f"({', '.join(f'{t:g}' for t in sorted(ticks))} s): check a model "
                         "against a log of one session")
    return ticks.pop()


def model_fit_contained(log: SessionLog, fmu: str | Path, *,
                        fmu_timeout: float | None = None, **kwargs: Any) -> dict[str, Any]:
    """:func:`model_fit` in a supervised child process: a crash or hang of the FMU is one
    error (PlantFailed), not the end of this process."""
    from .plant_process import FMU_TIMEOUT, PlantProcess

    with PlantProcess(Path(fmu).name, fmu_timeout or FMU_TIMEOUT) as proc:
        return proc.model_fit(str(log.path), str(fmu), **kwargs)


def model_fit_text(data: dict[str, Any]) -> str:
    """The --against report as a table."""
    from .text import table

    unit = data.get("unit") or DEFAULT_UNITS["output"]
    rows = [(r["index"], r["step"], r["controller"], r["ticks"], r["rms_error"],
             r["peak_error"], r["fmu_error"] or "") for r in data["experiments"]]
    parts = [table(("#", "step", "controller", "ticks", f"rms_error [{unit}]",
                    f"peak_error [{unit}]", "FMU error"), rows,
                   f"{data['fmu']} ({data.get('interface') or 'CoSimulation'}) driven open "
                   "loop with the recorded u(t)"
                   + (" and d(t)" if data["disturbance"] else "")
                   + f": output {data['output']!r} against the recorded y_measured")]
    parts.append(f"all experiments: rms_error = {_g(data['rms_error'])} {unit}, peak_error = "
                 f"{_g(data['peak_error'])} {unit}")
    if data["disturbance_ignored"]:
        parts.append("note: the log has a disturbance d(t), but the FMU has no disturbance "
                     "input (give --disturbance NAME)")
    return "\n\n".join(parts) + "\n"


def _g(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"
