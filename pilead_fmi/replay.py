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

import argparse
import dataclasses
import datetime as _dt
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import InputError
from .loop import play
from .record import SessionLog, read_session

COMMANDS = ("tune", "zn")


def main(args: argparse.Namespace) -> int:
    """The ``replay`` command; returns the exit code (errors raise PileadError)."""
    log = read_session(args.log_file, warn=False)
    if log.warning:
        print(f"pilead-fmi replay: warning: {log.warning}", file=sys.stderr)
    if args.against:
        if args.permanent_band:
            raise InputError("--permanent-band re-analyses the procedure: leave out --against")
        data = against(log, args.against, input=args.input, output=args.output,
                       disturbance=args.disturbance, params=dict(args.param or []))
        if args.json:
            from .report import write_json

            write_json(data, args.json)
        if args.json != "-":
            sys.stdout.write(against_text(data))
        return 0
    if args.input or args.output or args.disturbance or args.param:
        raise InputError("--input/--output/--disturbance/--param need --against FMU")
    out = replay(log, permanent_band=args.permanent_band, log_level=getattr(args, "log", "summary"),
                 log_dir=args.log_dir, plots=not args.no_plots, json_path=args.json)
    if args.json != "-":
        sys.stdout.write(out.text)
    print(f"replay written to {out.folder}", file=sys.stderr)
    return 0


# -- the procedure on the log ----------------------------------------------------------------


def replay(log: SessionLog, *, permanent_band: tuple[float, float] | None = None,
           analysis: dict[str, Any] | None = None, log_level: str = "summary",
           log_dir: str | Path = "logs", plots: bool = True,
           json_path: str | Path | None = None, progress: bool | None = None) -> Any:
    """Run the log's procedure again on the log (no FMU): an ``api.SessionOutput``.

    ``permanent_band`` and ``analysis`` (AnalysisSettings fields) override the recorded
    analysis settings; the procedure then stops with CannotFinish where it needs an
    experiment the log does not hold.
    """
    from . import api
    from .runners import LogRunner

    meta = log.metadata
    command = meta.get("command")
    if command not in COMMANDS:
        raise InputError(f"{log.path.name} has no pilead-fmi command metadata (tune or zn): it "
                         "was not written by `pilead-fmi tune`; check a model against it with "
                         "`pilead-fmi replay LOG --against FMU`")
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
    plant = plant_spec(meta.get("plant") or {})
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


def plant_spec(d: dict[str, Any]) -> Any:
    """The api.PlantSpec recorded in the metadata ``plant`` (lists back to tuples)."""
    from .api import PlantSpec

    fields = {f.name for f in dataclasses.fields(PlantSpec)}
    kw = {k: v for k, v in d.items() if k in fields}
    for k in ("extras", "travel"):
        if kw.get(k) is not None:
            kw[k] = tuple(kw[k])
    kw["params"] = dict(kw.get("params") or {})
    return PlantSpec(**kw)


# -- a model against the log -----------------------------------------------------------------


def _names(log: SessionLog, input: str | None, output: str | None,
           disturbance: str | None) -> tuple[str, str, str | None, str | None]:
    """The --against FMU's wiring: the options, else the log's plant, else its built-in
    profile; and the noise-seed parameter of a built-in plant."""
    from . import builtin

    p = log.metadata.get("plant") if isinstance(log.metadata.get("plant"), dict) else {}
    prof = None
    if p and p.get("fmu") is None and p.get("model") in builtin.PROFILES:
        prof = builtin.profile(p["model"])
    inp = input or p.get("input") or (prof.input if prof else None)
    out = output or p.get("output") or (prof.output if prof else None)
    dist = disturbance or p.get("disturbance") or (prof.disturbance if prof else None)
    if not inp or not out:
        raise InputError(f"{log.path.name} does not name its plant's input and output: give "
                         "--input NAME and --output NAME of the --against FMU")
    return inp, out, dist, prof.seed_parameter if prof else None


def against(log: SessionLog, fmu: str | Path, *, input: str | None = None,
            output: str | None = None, disturbance: str | None = None,
            params: dict[str, float] | None = None) -> dict[str, Any]:
    """Drive ``fmu`` open loop with each recorded experiment's u(t) and d(t); per experiment
    the rms and peak of (FMU output - recorded y_measured), m. Returns the report's JSON.

    Start values: the log's plant start values where the FMU has such parameters, then
    ``params``. A built-in plant's log also sets each run's noise seed, so that the same FMU
    reproduces the recorded measurement.
    """
    from .plant import Plant, inspect_fmu
    from .schema import clean

    if not log.has_ticks:
        raise InputError(f"{log.path.name} holds no ticks (recorded with --log summary): "
                         "--against needs a log recorded with --log full")
    inp, out, dist, seed_param = _names(log, input, output, disturbance)
    info = inspect_fmu(fmu)
    have = {v.name for v in info.variables}
    if disturbance is None and dist and dist not in have:
        dist = None  # the log's disturbance input: this model has none
    recorded = (log.metadata.get("plant") or {}).get("params") or {}
    settable = {v.name for v in info.variables if v.causality == "parameter"
                and v.variability != "constant"}
    start = {k: v for k, v in recorded.items() if k in settable}
    start.update(params or {})
    seed_param = seed_param if seed_param in settable else None
    rows = []
    skipped_d = False
    with Plant(fmu, inp, out, dist, (), start) as plant:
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
            y, done, status = play(plant, u, d)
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
        "disturbance": dist, "start_values": start, "seed_parameter": seed_param,
        "truncated": log.truncated, "disturbance_ignored": skipped_d,
        "experiments": rows, "rms_error": total,
        "peak_error": max((r["peak_error"] for r in rows if r["peak_error"] is not None),
                          default=None),
    })


def against_text(data: dict[str, Any]) -> str:
    """The --against report as a table."""
    from .report import table

    rows = [(r["index"], r["step"], r["controller"], r["ticks"], r["rms_error"],
             r["peak_error"], r["fmu_error"] or "") for r in data["experiments"]]
    parts = [table(("#", "step", "controller", "ticks", "rms_error [m]", "peak_error [m]",
                    "FMU error"), rows,
                   f"{data['fmu']} driven open loop with the recorded u(t)"
                   + (" and d(t)" if data["disturbance"] else "")
                   + f": output {data['output']!r} against the recorded y_measured")]
    parts.append(f"all experiments: rms_error = {_g(data['rms_error'])} m, peak_error = "
                 f"{_g(data['peak_error'])} m")
    if data["disturbance_ignored"]:
        parts.append("note: the log has a disturbance d(t), but the FMU has no disturbance "
                     "input (give --disturbance NAME)")
    return "\n\n".join(parts) + "\n"


def _g(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"
