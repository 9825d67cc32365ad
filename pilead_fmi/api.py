"""The Python API behind the commands: a whole tuning session in one call::

    from pilead_fmi import tune
    out = tune()                          # the built-in voice-coil actuator, FMI 2.0
    out.result["Kp"], out.result["Ti"]    # the tuned PI, eqs. (3.2) and (3.3a)

Each call opens the plant, runs the procedure through a :class:`Session`, records it
to ``<log_dir>/<session>/session.mcap`` (``log="full" | "summary" | "off"``), and writes
``result.json`` and the PNG plots beside it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import functools
import logging
import os
import secrets
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from . import __version__, outputs, report
from .analysis import AnalysisSettings
from .errors import CannotFinish, InputError, InterruptShield, Terminated
from .plant_process import FMU_TIMEOUT
from .progress import TerminalProgress
from .runners import ChildRunner, open_plant
from .session import PlantSetup, Session
from .text import text_report
from .tuning import TuningResult, TuningSettings, check, zn_only
from .tuning import tune as _tune
from .vocabulary import COMMANDS, LOG_LEVELS, Command, LogLevel
from .wiring import PlantSpec

__all__ = ["PlantSpec", "SessionOutput", "run_session", "settings_from", "tune", "zn"]


@dataclasses.dataclass
class SessionOutput:
    """What a session produced: the result JSON, the procedure's objects, and its files.

    Attributes
    ----------
    result : dict
        The result JSON (docs/result-json.md; :mod:`pilead_fmi.schema`).
    tuning : TuningResult or None
        The procedure's objects: the runs behind Table 1, M(Kp), the controllers.
    session : Session
        Every experiment as the procedure saw it (``session.runs``) and its decisions.
    folder : Path or None
        The session folder ``<log_dir>/<session id>``.
    files : list of Path
        What the session wrote there: result.json, session.mcap, the plots.
    text : str
        The tables ``pilead-fmi tune`` prints.
    """

    result: dict[str, Any]
    tuning: TuningResult | None
    session: Session
    folder: Path | None
    files: list[Path]
    text: str

    def __repr__(self) -> str:
        """One line: a session's objects hold every tick of it (a 200,000-character dump)."""
        r = self.result
        what = ", ".join(f"{k} {r[k]:.4g}" for k in ("Ti", "Kp", "M") if isinstance(
            r.get(k), float))
        state = "completed" if r.get("completed") else "not completed"
        return (f"<SessionOutput {self.folder or 'no folder'}: {r.get('experiments', 0)} "
                f"experiments, {state}{'; ' + what if what else ''}>")

    def _repr_html_(self) -> str:
        """In a notebook: the headline, the verdicts, the paper's table and the figures."""
        from .page import notebook_html

        return notebook_html(self.result, self.folder)


def new_session_id(kind: str = "tune") -> str:
    """A session folder's name: the wall-clock start, the command, 4 random hex digits."""
    return f"{_dt.datetime.now():%Y%m%d-%H%M%S}-{kind}-{secrets.token_hex(2)}"


def metadata(plant: PlantSpec, setup: PlantSetup, settings: TuningSettings, command: str,
             log: str, started: str) -> dict[str, Any]:
    """What a session log records about how it was made (JSON-able)."""
    from importlib.metadata import version  # not numba's import (half a second) for it

    from .build import compiler_version

    try:
        cc = compiler_version()
    except InputError:
        cc = "none"
    return {
        "tool": "pilead-fmi", "tool_version": __version__, "command": command,
        "fmpy_version": version("fmpy"), "numba_version": version("numba"),
        "compiler": cc, "started": started, "log_level": log,
        "plant": plant.to_json(),
        "setup": setup.to_json(), "settings": settings.to_json(),
        "fmu": {k: setup.info.get(k) for k in ("path", "sha256", "token", "fmi_version",
                                               "model_name")},
    }


def run_session(plant: PlantSpec = PlantSpec(), settings: TuningSettings = TuningSettings(),
                *, command: Command = "tune", log: LogLevel = "full",
                log_dir: str | os.PathLike = "logs",
                session_id: str | None = None, plots: bool = True,
                progress: bool | str | None = None,
                json_path: str | os.PathLike | None = None,
                html: bool = True, follow: bool = False,
                figures: str | tuple[str, ...] = "png",
                dpi: float = 110, runner: Any = None, setup: PlantSetup | None = None,
                log_metadata: dict[str, Any] | None = None, isolate: bool = True,
                fmu_timeout: float = FMU_TIMEOUT) -> SessionOutput:
    """Run a session: open the plant, run the procedure, record and report it.

    What already ran is kept when the procedure stops: the log is finished and the partial
    result written (``"completed": false``) before the error propagates.

    Parameters
    ----------
    plant : PlantSpec
        Which plant and its wiring (default: the built-in actuator, FMI 2.0).
    settings : TuningSettings
        The procedure's settings.
    command : {"tune", "pilead", "zn"}
        Steps 1-3, ZN and the comparison; the same without ZN; the ZN baseline alone.
    log : {"full", "viewer", "summary", "off"}
        The session log: every tick, the same with t and e written out for a viewer
        (Foxglove), experiments and decisions only, or none.
    log_dir : str or PathLike
        Where the session folder goes.
    session_id : str, optional
        The session folder's name (default: :func:`new_session_id`).
    plots : bool
        Write the PNGs of Figs. 6-10 and Fig. 11 (matplotlib figures of their own: no pyplot
        state), drawn in a process of their own that is kept for the next session.
    progress : bool, optional
        The progress display on stderr: None (default) shows a status line on a terminal
        and a line per experiment elsewhere; False is silent.
    json_path : str or PathLike, optional
        Also write the result JSON here ("-": stdout).
    follow : bool
        The comparison follows the tuning step (:func:`~pilead_fmi.tuning.settings.
        follow_axis`): its positions at the paper's proportions of ``x_ref - x0`` instead of
        ``settings.compare_steps`` and ``compare_x_ref`` (the command line's choice where
        neither is given but ``--x-ref`` is).
    figures : str or tuple of str
        The figures' formats: png, svg, pdf, or several ("png,svg").
    dpi : float
        The PNGs' resolution.
    html : bool
        Write ``report.html`` in the session folder (:mod:`pilead_fmi.page`): the tables,
        the figures, the decisions and the plant in one self-contained file.
    runner, setup : optional
        Run on this runner with this setup instead of opening ``plant`` (replay).
    log_metadata : dict, optional
        The session log's metadata instead of :func:`metadata`'s (replay).
    isolate : bool
        Run the FMU in a supervised child process (default), so that a crash or a hang of
        it ends the session with :class:`~pilead_fmi.errors.PlantFailed` and keeps what
        ran; False runs it in this process (batch scenarios, already in a child of their own).
    fmu_timeout : float
        Seconds an FMU call, or the loop between two ticks, may go without progress before
        the FMU counts as hung (with ``isolate``).

    Returns
    -------
    SessionOutput

    Raises
    ------
    InputError
        Bad input (exit 2 on the command line), with ``field`` naming it.
    CannotFinish
        The procedure could not conclude or the plant failed (exit 3).
    """
    if runner is None and not isolate:  # the FMU in this process: its exit() is no success
        from .exit_guard import guarding

        with guarding(f"pilead-fmi {command}: error: the FMU ended the process (it called "
                      "exit) while it ran in this process (--in-process): the session did not "
                      "finish; its log keeps the experiments committed before; run it without "
                      "--in-process, where its process is supervised"):
            return _run_session(plant, settings, command, log, log_dir, session_id, plots,
                                progress, json_path, runner, setup, log_metadata, isolate,
                                fmu_timeout, html, follow, figures, dpi)
    return _run_session(plant, settings, command, log, log_dir, session_id, plots, progress,
                        json_path, runner, setup, log_metadata, isolate, fmu_timeout, html,
                        follow, figures, dpi)


def _run_session(plant: PlantSpec, settings: TuningSettings, command: Command, log: LogLevel,
                 log_dir: str | os.PathLike, session_id: str | None, plots: bool,
                 progress: bool | None, json_path: str | os.PathLike | None, runner: Any,
                 setup: PlantSetup | None, log_metadata: dict[str, Any] | None, isolate: bool,
                 fmu_timeout: float, html: bool, follow: bool, figures: str | tuple[str, ...],
                 dpi: float) -> SessionOutput:
    _check_call(log, command, json_path, log_dir)
    from .figures import check_formats

    formats = check_formats(figures, dpi)  # a bad option is refused though plots are off
    started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    t0 = time.monotonic()
    sid = session_id or new_session_id(command)
    out = _Outcome(Path(log_dir) / sid)
    result = TuningResult(settings)  # filled as the procedure goes
    own_runner = runner is None
    renderer, runner, setup = _start(plant, _references(settings, plant, follow), result,
                                     out.folder, formats, dpi, runner, setup, isolate,
                                     fmu_timeout)
    followed = None
    if follow:
        from .tuning.settings import follow_axis

        followed = settings = follow_axis(settings, setup.x0)
        result.settings = settings
    recorders: list[Any] = []
    prog = TerminalProgress(enabled=progress, unit=setup.units.get("output", "m"))
    shown = _NotesShown(prog)
    session = Session(runner, setup, settings.analysis, settings.seed, recorders, prog)
    if renderer is not None:
        renderer.units = {**setup.units, "u_range": setup.u_range}  # u axes draw the range
        session.part_listeners.append(renderer.part_finished)
    with InterruptShield() as shield:
        try:
            shown.__enter__()
            _begin(out, session, settings, command, log, plant, setup, started, log_metadata,
                   followed)
            procedures = {"tune": _tune, "pilead": functools.partial(_tune, zn=False),
                          "zn": zn_only}
            procedures[command](session, settings, result=result)
        except BaseException as exc:  # keep what ran, then let the error go on
            out.error = exc
        finally:
            _close_shield(shield, out)
            prog.close()
            shown.__exit__(None, None, None)
            data = _result(result, session, setup, plant, sid, started, t0, out.error)
            _write_and_close(out, data, json_path, runner if own_runner else None)
            _draw_and_page(out, renderer, html, data, session)
    if out.error is not None:
        raise out.error
    if out.unwritten is not None:
        raise out.unwritten
    return SessionOutput(data, result, session, out.folder, out.files, text_report(data))


@dataclasses.dataclass
class _Outcome:
    """What a session holds and has written while it runs, and how it ended: its files,
    its log, the room held for result.json, the error that stopped it and the output that
    could not be written."""

    folder: Path
    files: list[Path] = dataclasses.field(default_factory=list)
    recorder: Any = None
    spare: Path | None = None
    meta: dict[str, Any] | None = None
    error: BaseException | None = None
    unwritten: CannotFinish | None = None


def _check_call(log: LogLevel, command: Command, json_path: str | os.PathLike | None,
                log_dir: str | os.PathLike) -> None:
    """The call's words and paths, before anything opens."""
    if log not in LOG_LEVELS:
        raise InputError(f"unknown log level {log!r}: use one of {', '.join(LOG_LEVELS)}",
                         "log")
    if command not in COMMANDS:
        raise InputError(f"unknown command {command!r}: use one of {', '.join(COMMANDS)}")
    if json_path is not None:
        outputs.check_writable(json_path)
    outputs.check_folder(log_dir, "log_dir")


def _references(settings: TuningSettings, plant: PlantSpec,
                follow: bool) -> tuple[float, ...]:
    """The positions the session will take, for sizing the travel."""
    if follow:  # the travel is sized for the positions the comparison will take
        from .tuning.settings import follow_axis

        guess = follow_axis(settings, plant.x0 or 0.0)
        return (*settings.references, *guess.references)
    return settings.references


def _start(plant: PlantSpec, references: tuple[float, ...], result: TuningResult,
           folder: Path, formats: tuple[str, ...] | None, dpi: float, runner: Any,
           setup: PlantSetup | None, isolate: bool,
           fmu_timeout: float) -> tuple[Any, Any, PlantSetup]:
    """The figure process (where ``formats`` are given) and the plant, opened: (the
    renderer or None, the runner, its setup)."""
    renderer = None
    try:
        if formats is not None:  # drawn in a process of their own as the parts finish
            from .figures import Renderer

            folder.mkdir(parents=True, exist_ok=True)
            renderer = Renderer(result, folder, formats=formats, dpi=dpi)
        if runner is None:
            if isolate:
                runner = ChildRunner(plant, references=references, fmu_timeout=fmu_timeout)
                setup = runner.setup
            else:
                runner, setup = open_plant(plant, references=references)
    except BaseException:  # the plant did not open: no session, and no folder of one
        if renderer is not None:
            renderer.cancel()
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
    assert setup is not None
    return renderer, runner, setup


def _begin(out: _Outcome, session: Session, settings: TuningSettings, command: Command,
           log: LogLevel, plant: PlantSpec, setup: PlantSetup, started: str,
           log_metadata: dict[str, Any] | None, followed: TuningSettings | None) -> None:
    """The session's folder, the room for its result, the checks, its log and its first
    notes."""
    out.folder.mkdir(parents=True, exist_ok=True)
    # Room for result.json, held before the log can fill the disk.
    out.spare = outputs.reserve(out.folder / "result.json")
    # A setting this plant cannot run is the session's one line, before its notes,
    # and before its log is begun.
    check(session, settings, press=command != "zn")
    out.meta = log_metadata or metadata(plant, setup, settings, command, log, started)
    if log != "off":
        from .record import SessionRecorder

        out.recorder = SessionRecorder(out.folder / "session.mcap", level=log,
                                       metadata=out.meta)
        # The session keeps its own copy of the list it was given: add to that one.
        session.recorders.append(out.recorder)
        out.files.append(out.folder / "session.mcap")
    for message in setup.notes:  # what opening the plant found
        session.note(message)
    if followed is not None:
        session.note(_follow_note(followed, setup))


def _follow_note(followed: TuningSettings, setup: PlantSetup) -> str:
    """The note of a comparison that follows the user's own tuning step."""
    Y = setup.units.get("output", "m")
    return (f"the comparison follows the tuning step of "
            f"{followed.x_ref - setup.x0:g} {Y}: steps to "
            f"{', '.join(f'{x:g}' for x in followed.compare_steps)} {Y}, "
            f"Figs. 9-10 and the margins at {followed.compare_x_ref:g} {Y} "
            "(the paper's proportions; --compare-steps and --compare-x-ref "
            "set them)")


def _close_shield(shield: InterruptShield, out: _Outcome) -> None:
    """From here on a Ctrl-C or SIGTERM waits for the files."""
    for _ in range(2):  # a first signal in the instant before: the second pass holds
        try:
            shield.closing()  # any Ctrl-C or SIGTERM from here on waits for the files
            break
        except BaseException as exc:
            out.error = out.error or exc


def _write_and_close(out: _Outcome, data: dict[str, Any],
                     json_path: str | os.PathLike | None, runner: Any) -> None:
    """result.json (into the room held for it) and the user's JSON; then the log closed
    with the result, and the runner where the session opened it."""
    write_target = out.folder / "result.json"
    kept = None
    try:
        outputs.write_json(data, write_target, reserved=out.spare)
        out.files.append(write_target)
        kept = write_target
        if json_path is not None:
            try:
                outputs.write_json(data, json_path)
            except OSError as exc:  # checked before the session; a disk fills up
                out.unwritten = CannotFinish(
                    f"the result JSON could not be written to {json_path} "
                    f"({exc.strerror or exc}): it is in {write_target}")
    except OSError as exc:
        out.unwritten = CannotFinish(f"{write_target} could not be written "
                                     f"({exc.strerror or exc})")
    finally:
        if out.spare is not None:
            out.spare.unlink(missing_ok=True)
        if out.recorder is not None:
            try:
                out.recorder.close(data)
            except CannotFinish as exc:  # the disk filled: say where, and what is kept
                if not isinstance(out.error, KeyboardInterrupt | Terminated):
                    out.error = CannotFinish(_log_lost(exc, out.recorder, kept))
        if runner is not None:
            runner.close()


def _draw_and_page(out: _Outcome, renderer: Any, html: bool, data: dict[str, Any],
                   session: Session) -> None:
    """The figures not drawn yet (none after an error) and report.html."""
    if renderer is not None:
        if out.error is None:
            out.files += renderer.finish()
        else:
            renderer.cancel()
    if html:
        page = _page(out.folder, data, session, out.meta)
        if page is not None:
            out.files.append(page)


def _log_lost(exc: CannotFinish, recorder: Any, kept: Path | None) -> str:
    """The one line of a session whose log could not be written (a full disk): the path,
    and what is kept."""
    n = recorder.stats["experiments"]
    where = (f"{kept} holds the result so far (completed: false)" if kept is not None else
             "result.json could not be written either")
    return f"{exc}: the log keeps its first {n} experiment(s); {where}"


class _NotesShown(logging.Filter):
    """While the progress display shows the session's notes (a notebook's stderr, a
    terminal), the session's logger does not pass them on as well: said once."""

    def __init__(self, prog: TerminalProgress):
        super().__init__()
        self.prog = prog
        self.logger = logging.getLogger("pilead_fmi.session")

    def filter(self, record: logging.LogRecord) -> bool:
        if self.prog.warnings_only:
            return record.levelno < logging.WARNING
        return False

    def __enter__(self) -> None:
        if self.prog.enabled:
            self.logger.addFilter(self)

    def __exit__(self, *exc: Any) -> None:
        self.logger.removeFilter(self)


def _page(folder: Path, data: dict[str, Any], session: Session,
          meta: dict[str, Any] | None) -> Path | None:
    """report.html of the session; a failure to write it is a warning, never the
    session's (its result and log are already written)."""
    from .page import write_session_page

    runs = {r.index: r.trace for r in session.runs}
    try:
        return write_session_page(folder, data, runs.get, meta)
    except Exception as exc:  # the page must never cost the session its own error
        logging.getLogger(__name__).warning("report.html was not written: %s", exc)
        return None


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
    """The paper's procedure on a plant, as ``pilead-fmi tune``: the loop gain k, step 1
    (the ultimate integrator time, eq. 3.2), step 2 (the gain with M = 35 %, eq. 3.3a),
    step 3 (the Lead, eq. 3.7), the Ziegler-Nichols PID (eq. 4.3), and the comparison of
    Section 4.

    Parameters
    ----------
    plant : PlantSpec
        The plant, e.g. ``PlantSpec(fmu="drive.fmu", input="u", output="x")``.
    settings : TuningSettings
        ``kp0``, ``ti0``, ``x_ref`` and the rest, in the paper's symbols;
        ``baselines=("relay", "simc", "amigo", "fr")`` (or ``("all",)``) runs the bench of
        other tuning methods beside the paper's (docs/methods.md).
    **kwargs
        As :func:`run_session` takes them: ``log``, ``log_dir``, ``plots``, ``progress``,
        ``json_path``, ``session_id``.

    Returns
    -------
    SessionOutput
        ``result["Ti"]``, ``result["Kp"]``, ``result["lead"]["tau"]``, ``result["zn"]``:
        the tuned controllers; ``result["evaluation"]``: the metrics of Section 4;
        ``result["baselines"]`` and ``result["bench"]``: the other methods, where chosen.

    Examples
    --------
    >>> from pilead_fmi import PlantSpec, TuningSettings, tune
    >>> out = tune(PlantSpec(), TuningSettings(seed=1), log="off", plots=False)
    >>> 30 <= out.result["M"] <= 40
    True
    """
    return run_session(plant, settings, command="tune", **kwargs)


def zn(plant: PlantSpec = PlantSpec(), settings: TuningSettings = TuningSettings(),
       **kwargs: Any) -> SessionOutput:
    """The Ziegler-Nichols baseline alone, as ``pilead-fmi zn``: P control raised to the
    ultimate gain Ku with its period Tu, the PID of eq. (4.3), and its step response.

    Parameters
    ----------
    plant : PlantSpec
        Which plant and its wiring.
    settings : TuningSettings
        The procedure's settings (``kp0``, ``zn_x_ref``, ``zn_factor``, ...).
    **kwargs
        As :func:`run_session` takes them.

    Returns
    -------
    SessionOutput
        ``result["zn"]``: ``Ku``, ``Tu`` and the PID's ``Kp``, ``Ti``, ``Td``.

    Examples
    --------
    >>> from pilead_fmi import zn
    >>> out = zn(log="off", plots=False)
    >>> out.result["zn"]["Kp"] == 0.6 * out.result["zn"]["Ku"]
    True
    """
    return run_session(plant, settings, command="zn", **kwargs)


def settings_from(options: Mapping[str, Any], analysis: Mapping[str, Any] | None = None,
                  base: TuningSettings = TuningSettings()) -> TuningSettings:
    """TuningSettings from their field names, as a matrix, a log or the command line give
    them (lists become tuples; an unknown name is an error).

    Parameters
    ----------
    options : mapping
        TuningSettings fields by name.
    analysis : mapping, optional
        AnalysisSettings fields by name; an error about one has ``field`` ``analysis.NAME``.
    base : TuningSettings
        The settings the given ones replace.

    Returns
    -------
    TuningSettings

    Examples
    --------
    >>> settings_from({"kp_range": [0.5, 2]}, {"permanent_band": [0.9, 1.1]}).kp_range
    (0.5, 2)
    """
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
        try:
            an = dataclasses.replace(an, **{k: tuple(v) if isinstance(v, list) else v
                                            for k, v in analysis.items()})
        except InputError as exc:
            raise exc.within("analysis") from None
    opts = {k: tuple(v) if isinstance(v, list) else v for k, v in options.items()}
    return dataclasses.replace(base, analysis=an, **opts)
