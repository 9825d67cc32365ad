"""``pilead-fmi replay LOG --against FMU``: a model checked against a session log.

The FMU is driven open loop with each recorded experiment's u(t) and d(t), through the
interface and at the tick the log's plant ran, and its output is compared with the recorded
y_measured: the way to check a model against a log taken on real hardware. Kept apart from
:mod:`pilead_fmi.replay` so that the plant's child process (:mod:`pilead_fmi.runners`) reaches
it without importing the procedure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, PlantFailed
from .loop import play
from .record import SessionLog
from .wiring import DEFAULT_UNITS, PlantSpec, check_wiring, units

__all__ = ["model_fit", "model_fit_contained", "model_fit_failed", "model_fit_text"]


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
        The model to check: an FMU's path or a built-in plant's name (``vcm_actuator``).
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
    from .build import fmu_or_builtin
    from .plant import Plant, inspect_fmu
    from .schema import clean

    fmu = fmu_or_builtin(str(fmu))  # a built-in plant by name, as inspect takes it
    _needs_ticks(log)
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
            fault = (f"the FMU returned {_status(status)} at t = {(done - 1) * plant.dt:.4f} "
                     f"s: {plant.status_detail()}" if status else None)
            bad = np.flatnonzero(~np.isfinite(y[:done]))
            if len(bad) and np.isfinite(tr.y_measured[bad[0]]):
                # An output that turns NaN was left out of the fit: a false green (rms 0).
                what = "NaN" if np.isnan(y[bad[0]]) else "infinite"
                fault = fault or (f"its output {out!r} is {what} from t = "
                                  f"{bad[0] * plant.dt:.4f} s")
                done = int(bad[0])
            err = y[:done] - tr.y_measured[:done]
            err = err[np.isfinite(err)]
            rows.append({
                "index": rec.index, "step": rec.experiment.step if rec.experiment else "",
                "controller": rec.experiment.controller.kind if rec.experiment else "",
                "ticks": int(tr.n), "compared": int(len(err)),
                "rms_error": float(np.sqrt(np.mean(err**2))) if len(err) else None,
                "peak_error": float(np.max(np.abs(err))) if len(err) else None,
                "fmu_error": fault,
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


def _status(code: int) -> str:
    """An FMI status by its name, as the standard spells it (3: error)."""
    from .fmi import STATUS

    return f"status {code} ({STATUS[code]})" if 0 <= code < len(STATUS) else f"status {code}"


def _needs_ticks(log: SessionLog) -> None:
    if not log.has_ticks:
        raise InputError(f"{log.path.name} holds no ticks (recorded with --log summary): "
                         "checking a model needs a log recorded with --log full")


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
    from .build import fmu_or_builtin
    from .plant_process import FMU_TIMEOUT, PlantProcess

    fmu = fmu_or_builtin(str(fmu))  # built here, not in the child: its name names the child
    _needs_ticks(log)  # a log that cannot be checked starts no process
    with PlantProcess(Path(fmu).name, fmu_timeout or FMU_TIMEOUT) as proc:
        return proc.model_fit(str(log.path), str(fmu), **kwargs)


def model_fit_failed(data: dict[str, Any]) -> PlantFailed | None:
    """The error of a fit whose FMU failed (an error status, or an output that turned NaN)
    in any experiment, naming the FMU, the first such experiment and its cause; None where
    every experiment ran to its end. ``replay --against`` writes the report first, then
    raises it (exit 3): a fit up to a failure is no fit of the model."""
    failed = [r for r in data["experiments"] if r.get("fmu_error")]
    if not failed:
        return None
    first = failed[0]
    return PlantFailed(f"{data['fmu']} failed in {len(failed)} of {len(data['experiments'])} "
                       f"experiment(s) driven open loop: experiment {first['index']}: "
                       f"{first['fmu_error']}; the report shows each experiment's fit up to "
                       "its failure")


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
