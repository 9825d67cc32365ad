"""The Python API behind the commands: a whole tuning session in one call.

>>> from pilead_fmi import api
>>> out = api.tune()                      # the built-in voice-coil actuator, FMI 2.0
>>> out.result["Kp"], out.result["Ti"]    # the tuned PI, eqs. (3.2) and (3.3a)

Each call opens the plant, runs the procedure through a :class:`Session`, records it
to ``<log_dir>/<session>/session.mcap`` (``log="full" | "summary" | "off"``), and writes
``result.json`` and the PNG plots beside it.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import functools
import os
import secrets
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from . import __version__, report
from .analysis import AnalysisSettings
from .errors import InputError
from .report import TerminalProgress
from .session import FmuRunner, PlantSetup, Session, open_plant
from .tuning import TuningResult, TuningSettings, zn_only
from .tuning import tune as _tune

LOG_LEVELS = ("full", "summary", "off")
COMMANDS = ("tune", "pilead", "zn")
"""tune: steps 1-3, ZN and the comparison; pilead: the same without ZN; zn: ZN alone."""


@dataclasses.dataclass
class SessionOutput:
    """What a session produced: the result JSON, the procedure's objects, and its files."""

    result: dict[str, Any]
    tuning: TuningResult | None
    session: Session
    folder: Path | None
    files: list[Path]
    text: str


@dataclasses.dataclass(frozen=True)
class PlantSpec:
    """Which plant: a built-in model (``fmu=None``) or an FMU with its wiring."""

    fmu: str | None = None
    model: str = "vcm_actuator"
    fmi_version: int = 2
    input: str | None = None
    output: str | None = None
    disturbance: str | None = None
    extras: tuple[str, ...] = ()
    params: Mapping[str, float] = dataclasses.field(default_factory=dict)
    u_ff: float | None = None
    travel: tuple[float, float] | None = None
    x0: float | None = None
    contact: str | None = None
    interface: str = "auto"
    """``auto`` (Co-Simulation where the FMU has it), ``cs`` or ``me``."""
    me_substeps: int | None = None
    """RK4 sub-steps per tick of a Model Exchange FMU (None: the plant's default)."""

    def open(self, largest_step: float) -> tuple[FmuRunner, PlantSetup]:
        return open_plant(self.fmu, model=self.model, fmi_version=self.fmi_version,
                          input=self.input, output=self.output, disturbance=self.disturbance,
                          extras=self.extras, params=self.params, u_ff=self.u_ff,
                          travel=self.travel, x0=self.x0, largest_step=largest_step,
                          contact=self.contact, interface=self.interface,
                          me_substeps=self.me_substeps)


def new_session_id(kind: str = "tune") -> str:
    return f"{_dt.datetime.now():%Y%m%d-%H%M%S}-{kind}-{secrets.token_hex(2)}"


def metadata(plant: PlantSpec, setup: PlantSetup, settings: TuningSettings, command: str,
             log: str, started: str) -> dict[str, Any]:
    """What a session log records about how it was made (JSON-able)."""
    import fmpy
    import numba

    from .build import compiler_version

    try:
        cc = compiler_version()
    except InputError:
        cc = "none"
    return {
        "tool": "pilead-fmi", "tool_version": __version__, "command": command,
        "fmpy_version": fmpy.__version__, "numba_version": numba.__version__,
        "compiler": cc, "started": started, "log_level": log,
        "plant": dataclasses.asdict(plant) | {"params": dict(plant.params)},
        "setup": setup.to_json(), "settings": settings.to_json(),
        "fmu": {k: setup.info.get(k) for k in ("path", "sha256", "token", "fmi_version",
                                               "model_name")},
    }


def run_session(plant: PlantSpec = PlantSpec(), settings: TuningSettings = TuningSettings(),
                *, command: str = "tune", log: str = "full", log_dir: str | os.PathLike = "logs",
                session_id: str | None = None, plots: bool = True,
                progress: bool | None = None, json_path: str | os.PathLike | None = None,
                runner: Any = None, setup: PlantSetup | None = None,
                log_metadata: dict[str, Any] | None = None) -> SessionOutput:
    """Run ``command`` (``tune``, ``pilead`` or ``zn``) on a plant, or on ``runner`` and
    ``setup`` (replay).

    What already ran is kept when the procedure stops: the log is finished and the
    partial result written before the error propagates.
    """
    if log not in LOG_LEVELS:
        raise InputError(f"unknown --log {log!r}: use one of {', '.join(LOG_LEVELS)}")
    if command not in COMMANDS:
        raise InputError(f"unknown command {command!r}: use one of {', '.join(COMMANDS)}")
    started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    t0 = time.monotonic()
    largest = max([settings.x_ref, settings.zn_step, *settings.compare_steps], key=abs)
    own_runner = runner is None
    if own_runner:
        runner, setup = plant.open(largest)
    assert setup is not None
    sid = session_id or new_session_id(command)
    folder = Path(log_dir) / sid
    files: list[Path] = []
    recorders: list[Any] = []
    prog = TerminalProgress(enabled=progress)
    recorder = None
    result = TuningResult(settings)  # filled as the procedure goes
    session = Session(runner, setup, settings.analysis, settings.seed, recorders, prog)
    error: BaseException | None = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        meta = log_metadata or metadata(plant, setup, settings, command, log, started)
        if log != "off":
            from .record import SessionRecorder

            recorder = SessionRecorder(folder / "session.mcap", level=log, metadata=meta)
            # The session keeps its own copy of the list it was given: add to that one.
            session.recorders.append(recorder)
            files.append(folder / "session.mcap")
        procedures = {"tune": _tune, "pilead": functools.partial(_tune, zn=False),
                      "zn": zn_only}
        procedures[command](session, settings, result=result)
    except BaseException as exc:  # keep what ran, then let the error go on
        error = exc
    finally:
        prog.close()
        data = _result(result, session, setup, plant, sid, started, t0, error)
        try:
            write_target = folder / "result.json"
            report.write_json(data, write_target)
            files.append(write_target)
            if json_path is not None:
                report.write_json(data, json_path)
            if plots and error is None:
                files += report.plots(result, folder)
        finally:
            if recorder is not None:
                recorder.close(data)
            if own_runner:
                runner.close()
    if error is not None:
        raise error
    return SessionOutput(data, result, session, folder, files, report.text_report(data))


def _result(result: TuningResult, session: Session, setup: PlantSetup, plant: PlantSpec,
            sid: str, started: str, t0: float, error: BaseException | None) -> dict[str, Any]:
    if result.ti_search is None:  # stopped in step 1: its runs so far are Table 1
        _partial_ti_search(result, session)
    data = report.result_json(result, session, report.plant_json(setup, dict(plant.params)), {
        "session": {"id": sid, "started": started, "wall_time": time.monotonic() - t0,
                    "tool_version": __version__}})
    if error is not None:
        data["error"] = str(error) or type(error).__name__
        data["completed"] = False
    else:
        data["completed"] = True
    return data


def _partial_ti_search(result: TuningResult, session: Session) -> None:
    """Step 1 stopped before its ultimate point: keep its runs as Table 1, without one."""
    from .tuning import Ultimate

    ti_runs = [r for r in session.runs if r.experiment.step.startswith("step 1")]
    if ti_runs:
        nan = float("nan")
        result.ti_search = Ultimate(nan, nan, (nan, nan), ti_runs)


def tune(plant: PlantSpec = PlantSpec(), settings: TuningSettings = TuningSettings(),
         **kwargs: Any) -> SessionOutput:
    """Steps 1-3, the ZN baseline and the comparison on a plant: ``pilead-fmi tune``."""
    return run_session(plant, settings, command="tune", **kwargs)


def zn(plant: PlantSpec = PlantSpec(), settings: TuningSettings = TuningSettings(),
       **kwargs: Any) -> SessionOutput:
    """The Ziegler-Nichols baseline alone: ``pilead-fmi zn``."""
    return run_session(plant, settings, command="zn", **kwargs)


def settings_from(options: Mapping[str, Any], analysis: Mapping[str, Any] | None = None,
                  base: TuningSettings = TuningSettings()) -> TuningSettings:
    """TuningSettings from option names (unknown names are an error)."""
    fields = {f.name for f in dataclasses.fields(TuningSettings)}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise InputError(f"unknown setting {unknown[0]!r}: known are {', '.join(sorted(fields))}")
    an = base.analysis
    if analysis:
        afields = {f.name for f in dataclasses.fields(AnalysisSettings)}
        bad = sorted(set(analysis) - afields)
        if bad:
            raise InputError(f"unknown analysis setting {bad[0]!r}: known are "
                             f"{', '.join(sorted(afields))}")
        an = dataclasses.replace(an, **{k: tuple(v) if isinstance(v, list) else v
                                        for k, v in analysis.items()})
    opts = {k: tuple(v) if isinstance(v, list) else v for k, v in options.items()}
    return dataclasses.replace(base, analysis=an, **opts)


def sequence_of(values: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(v) for v in values)
