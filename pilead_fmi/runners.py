"""The runners: what answers "run this experiment" (``run(experiment, index, seed) -> Trace``).

The procedure reaches a plant only through :class:`pilead_fmi.loop.Runner`, so an FMU, a
recorded log and, later, hardware are interchangeable behind a :class:`~pilead_fmi.session.Session`.
Here are the FMU runner with :func:`open_plant`, which wires a built-in plant or any FMU and
derives its setup (envelope, feed-forward, rest position), and the log standing in for the plant
(:class:`LogRunner`, for ``pilead-fmi replay``).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import decided
from .analysis import AnalysisSettings, Response, analyze
from .build import build_fmu
from .decided import decider
from .errors import CannotFinish, InputError
from .loop import DERIVED, Envelope, Experiment, Trace, Wiring, derived, simulate
from .plant import DT, Plant, inspect_fmu
from .plant_process import FMU_TIMEOUT, PlantProcess
from .session import PlantSetup
from .supervise import serve
from .wiring import PlantSpec, Roles, check_wiring, input_range, units

if TYPE_CHECKING:
    from .record import RecordedExperiment, SessionLog

__all__ = ["DEFAULT_TRAVEL_STEPS", "TRAVEL_MARGIN", "ChildRunner", "FmuRunner", "LogRunner",
           "open_plant"]


class FmuRunner:
    """Runs experiments on an FMU plant with the compiled loop."""

    def __init__(self, plant: Plant, wiring: Wiring, envelope: Envelope, path: str = "fast"):
        self.plant = plant
        self.wiring = wiring
        self.envelope = envelope
        self.path = path

    def run(self, experiment: Experiment, index: int, seed: int | None) -> Trace:
        return simulate(self.plant, experiment, self.envelope, self.wiring, seed, index,
                        self.path)

    def run_and_read(self, experiment: Experiment, index: int, seed: int | None,
                     settings: AnalysisSettings, u_range: tuple[float, float] | None
                     ) -> tuple[Trace, Response]:
        """The experiment, ended once its reading is decided where it has a ``stop``
        (:mod:`pilead_fmi.decided`), and its reading."""
        trace = simulate(self.plant, experiment, self.envelope, self.wiring, seed, index,
                         self.path, until=decider(experiment, settings, u_range))
        return trace, analyze(trace, settings, u_range)

    def close(self) -> None:
        self.plant.close()


TRAVEL_MARGIN = 0.1
"""The envelope lies this fraction of the travel range beyond the travel on either side:
the measured output is noisy, and the procedure drives loops into large oscillations."""

DEFAULT_TRAVEL_STEPS = 3.0
"""Without a declared or given travel, the envelope is x0 +- this many times the largest
step of the session."""


def open_plant(spec: PlantSpec = PlantSpec(), *, references: Sequence[float] = (0.015,),
               u_abs_max: float = 1e4, path: str = "fast") -> tuple[FmuRunner, PlantSetup]:
    """Open a plant, wired as ``spec`` says, ready for a session.

    The wiring is checked against the FMU's model description first (:func:`check_wiring`,
    the rules a matrix is checked by). The setup comes from the spec where it gives a value,
    else from the plant: a built-in plant's profile and parameters, an FMU file's declared
    ranges and units (see :class:`~pilead_fmi.session.PlantSetup`).

    Parameters
    ----------
    spec : PlantSpec
        Which plant and how it is wired (default: the built-in actuator, FMI 2.0).
    references : sequence of float
        The reference positions the session will command, in the output's unit: where
        neither the spec nor the plant gives a travel, the envelope is x0 +-
        DEFAULT_TRAVEL_STEPS times the largest step to one of them.
    u_abs_max : float
        The envelope's limit on abs(u) (a safety stop, not the drive's range).
    path : {"fast", "reference"}
        The loop's path: the compiled kernel, or fmpy's plain API.

    Returns
    -------
    runner : FmuRunner
        Runs experiments on the plant; close it (or ``runner.plant``) when done.
    setup : PlantSetup
        What the procedure knows of the plant before its first experiment.

    Examples
    --------
    >>> runner, setup = open_plant(PlantSpec(model="linear_servo"), references=[0.06])
    >>> setup.envelope.y_max > 0.06
    True
    >>> runner.close()
    """
    file = spec.fmu or build_fmu(spec.model, spec.fmi).path
    try:
        info = inspect_fmu(file)
    except InputError as exc:  # a missing or broken FMU file is the fault of that field
        raise exc if exc.field or not spec.fmu else exc.within("fmu") from None
    problems = check_wiring(spec, info)
    if problems:
        raise problems[0]
    roles = spec.roles()
    plant = Plant(file, roles.input, roles.output, roles.disturbance, roles.extras, spec.params,
                  **spec.stepping())
    try:
        setup = _setup(plant, spec, references, u_abs_max)
    except BaseException:
        plant.close()
        raise
    wiring = Wiring(roles.true_output, roles.contact, roles.seed_param)
    return FmuRunner(plant, wiring, setup.envelope, path), setup


def _setup(plant: Plant, spec: PlantSpec, references: Sequence[float],
           u_abs_max: float) -> PlantSetup:
    """The spec's values where it gives them, else the built-in profile's, else what the
    FMU declares, else the defaults."""
    get: Callable[[str], float] = lambda name: plant.get([name])[0]  # noqa: E731
    prof, roles, unit = spec.profile, spec.roles(), units(spec, plant.info)
    travel = _declared_travel(plant, spec, get)
    if spec.x0 is not None and travel is not None and not travel[0] <= spec.x0 <= travel[1]:
        raise InputError(f"the rest position {spec.x0:g} {unit['output']} lies outside the "
                         f"travel [{travel[0]:.4g}, {travel[1]:.4g}] {unit['output']}: give "
                         "one inside it", "x0")
    rest = _rest(plant, spec, roles, get)
    u_ff = spec.u_ff if spec.u_ff is not None else \
        get(prof.u_ff_variable) if prof and prof.u_ff_variable else 0.0
    u_range = input_range(spec, plant.info)
    _check_u_ff(u_ff, u_range, unit)
    if travel is None:
        span = DEFAULT_TRAVEL_STEPS * max(abs(x - rest) for x in references)
        travel = (rest - span, rest + span)
    weight = get(prof.mass_parameter) * get(prof.gravity_parameter) \
        if prof and prof.mass_parameter and prof.gravity_parameter else None
    return PlantSetup(name=prof.model if prof else plant.info.path.name, x0=rest, u_ff=u_ff,
                      u_range=u_range, envelope=_envelope(travel, u_abs_max),
                      travel=travel,
                      weight=weight, kp0=prof.kp0 if prof else None,
                      units=unit, disturbance=roles.disturbance,
                      notes=_notes(plant, roles), info=plant.info.to_json())


def _declared_travel(plant: Plant, spec: PlantSpec,
                     get: Callable[[str], float]) -> tuple[float, float] | None:
    """The travel the spec gives, else the built-in profile's parameters, else the output's
    declared min and max; None where nothing declares it."""
    prof = spec.profile
    travel = spec.travel
    if travel is None and prof and prof.travel_parameters:
        travel = (get(prof.travel_parameters[0]), get(prof.travel_parameters[1]))
    out = plant.output
    if travel is None and out.min is not None and out.max is not None:
        travel = (out.min, out.max)
    return travel


def _rest(plant: Plant, spec: PlantSpec, roles: Roles, get: Callable[[str], float]) -> float:
    """The rest position every step starts from: the spec's (a built-in plant is started
    there), else where the plant rests."""
    prof = spec.profile
    if prof is not None and spec.x0 is not None:  # a built-in plant starts where it is told
        plant.start_values[prof.rest_parameter] = spec.x0
        plant.reset()
    if spec.x0 is not None and prof is None:
        return spec.x0
    return get(prof.rest_parameter if prof else roles.output)


def _check_u_ff(u_ff: float, u_range: tuple[float, float] | None,
                unit: Mapping[str, str]) -> None:
    """The input at rest inside the drive's range, else InputError."""
    if u_range is not None and not u_range[0] < u_ff < u_range[1]:
        # At an end of its range the drive pushes one way only: no loop can hold the axis.
        where = "at an end of" if u_ff in u_range else "outside"
        raise InputError(f"u = {u_ff:g} {unit['input']} at rest lies {where} the drive's "
                         f"range [{u_range[0]:g}, {u_range[1]:g}] {unit['input']}: give the "
                         "input that holds the axis at rest, inside the range", "u_ff")


def _notes(plant: Plant, roles: Roles) -> tuple[str, ...]:
    if roles.seed_param is None:
        return (f"the seed (--seed) has no effect on {plant.info.path.name}: name the FMU "
                "parameter it goes to with --seed-param NAME (seed_param in a matrix)",)
    return ()


def _envelope(travel: tuple[float, float], u_abs_max: float) -> Envelope:
    margin = TRAVEL_MARGIN * (travel[1] - travel[0])
    return Envelope(travel[0] - margin, travel[1] + margin, u_abs_max)


class LogRunner:
    """A recorded log standing in for the plant: ``run(experiment, index, seed)`` answers with
    the recorded trace of the experiment of the same ``key()`` and at least its duration,
    cut to the requested duration.

    Among several recordings of one key it prefers the one with the requested seed, then the
    one at the requested index, then the shortest: so a replay with the session's own
    settings gets back exactly the traces the live procedure saw.
    """

    def __init__(self, session_log: SessionLog, check: bool = True):
        self.log = session_log
        if not session_log.has_ticks:
            raise InputError(f"{session_log.path.name} holds no ticks (recorded with --log "
                             "summary): replay needs a log recorded with --log full")
        from .record.coherence import check_coherent

        if check:  # before anything is concluded from it (False: a log made up on purpose)
            check_coherent(session_log)
        self._by_key: dict[str, list[RecordedExperiment]] = {}
        for rec in session_log.experiments:
            if rec.experiment is not None and rec.trace is not None:
                self._by_key.setdefault(rec.experiment.key(), []).append(rec)

    def run(self, experiment: Experiment, index: int, seed: int | None) -> Trace:
        return self._answer(experiment, index, seed, None)

    def run_and_read(self, experiment: Experiment, index: int, seed: int | None,
                     settings: AnalysisSettings, u_range: tuple[float, float] | None
                     ) -> tuple[Trace, Response]:
        """The recorded run as it ended (where the live run's reading was decided), and its
        reading; a full-length run of an older log is cut where its reading is decided (the
        same looks of the same Decider: :func:`pilead_fmi.decided.cut`)."""
        trace = self._answer(experiment, index, seed, (settings, u_range))
        return trace, analyze(trace, settings, u_range)

    def _answer(self, experiment: Experiment, index: int, seed: int | None,
                reading: tuple[AnalysisSettings, tuple[float, float] | None] | None) -> Trace:
        same = self._by_key.get(experiment.key(), [])
        dt = same[0].trace.dt if same and same[0].trace is not None else DT  # the log's tick
        need = experiment.ticks(dt)
        answers = {}
        for r in same:
            got = _recorded_answer(r, experiment, reading, need)
            if got is not None:
                answers[id(r)] = got
        fits = [r for r in same if id(r) in answers]
        if not fits:
            raise CannotFinish(self._unanswered(experiment, index, same))
        best = min(fits, key=lambda r: (r.seed != seed, r.index != index,
                                        r.experiment.ticks(dt) if r.experiment else 0))
        return dataclasses.replace(answers[id(best)], experiment=experiment, index=index)

    def _unanswered(self, experiment: Experiment, index: int, same: list[Any]) -> str:
        """The one line of an experiment the log holds no run for."""
        c = experiment.controller
        what = ", ".join(f"{k} = {v:.6g}" for k, v in c.params().items()
                         if isinstance(v, float))
        longest = max((r.experiment.duration for r in same if r.experiment), default=None)
        why = (f"it holds that experiment only for {longest:g} s" if longest is not None
               else "it holds no run of that specification")
        cut = (f"; the log is truncated after {len(self.log.experiments)} experiments"
               if self.log.truncated else "")
        try:
            Y = self.log.setup().units.get("output", "m")
        except InputError:  # no setup recorded: the SI default
            Y = "m"
        return (f"{self.log.path.name} cannot answer experiment {index} ({experiment.step or 'run'}"
                f": {c.kind} {what}, x_ref = {experiment.x_ref:g} {Y}, {experiment.duration:g} s): "
                f"{why}{cut}; the procedure with these settings needs a live run")

    def close(self) -> None:
        """Nothing to free: the log is in memory."""


# -- the FMU in a supervised child process --------------------------------------------------


def _recorded_answer(r: Any, experiment: Experiment,
                     reading: tuple[AnalysisSettings, tuple[float, float] | None] | None,
                     need: int) -> Trace | None:
    """A recorded run's trace as the answer to ``experiment`` of ``need`` ticks, or None
    where it cannot stand for it."""
    if r.experiment is None or r.trace is None:
        return None
    if r.trace.decided and experiment.stop is not None:
        # Ended where its reading was decided: as it ran (with other analysis
        # settings too, which read the recorded runs, not longer ones).
        return r.trace if r.trace.n <= need else None
    if reading is not None and experiment.stop is not None and \
            r.experiment.stop is None:  # a log of full-length runs: cut as live
        return decided.cut(r.trace, experiment, *reading, need)
    if r.experiment.ticks(r.trace.dt) >= need and (r.trace.n >= need or r.trace.aborted):
        return r.trace.truncated(need)  # a longer recording: its first part
    return None


class ChildRunner(PlantProcess):
    """The runner of :func:`open_plant` (whose arguments it takes), in a
    :class:`PlantProcess`: every experiment runs in the child, and its trace comes back
    through shared memory."""

    def __init__(self, spec: PlantSpec = PlantSpec(), *, fmu_timeout: float = FMU_TIMEOUT,
                 **kwargs: Any):
        super().__init__(Path(spec.fmu).name if spec.fmu else spec.model, fmu_timeout)
        try:
            self.setup: PlantSetup
            self.setup, self.name = self.call("open", (spec, kwargs, str(self._folder)),
                                              "opening the FMU")
        except BaseException:
            self.close()
            raise

    def run(self, experiment: Experiment, index: int, seed: int | None) -> Trace:
        return self._run(experiment, index, seed, None)[0]

    def run_and_read(self, experiment: Experiment, index: int, seed: int | None,
                     settings: AnalysisSettings, u_range: tuple[float, float] | None
                     ) -> tuple[Trace, Response]:
        """The experiment and its reading (:func:`~pilead_fmi.analysis.analyze`), both in
        the child: numba is loaded there for the loop anyway, so that this process need not
        load it (0.8 s of a start-up's CPU) to read traces. Bit for bit the reading of the
        trace this process gets (tested)."""
        trace, response = self._run(experiment, index, seed, (settings, u_range))
        assert response is not None
        return trace, response

    def _run(self, experiment: Experiment, index: int, seed: int | None,
             reading: tuple[AnalysisSettings, tuple[float, float] | None] | None
             ) -> tuple[Trace, Response | None]:
        meta = self.call("run", (experiment, index, seed, reading), f"experiment {index}")
        return _unship(meta, experiment), meta.get("response")


def _ship(trace: Trace, folder: str) -> dict[str, Any]:
    """The trace written once into a file in the shared folder, without the channels that
    follow from the experiment (:data:`~pilead_fmi.loop.DERIVED`); what :func:`_unship`
    needs."""
    names = list(trace.channels)
    # An FMU output recorded under a derived channel's name is the FMU's: sent as it is.
    sent = [name for name in names if name not in DERIVED or name in trace.extras]
    n = trace.n
    path = os.path.join(folder, f"trace-{trace.index}-{os.getpid()}.f64")
    if n and sent:
        # Written, not filled through a mapping: half the time (no page fault per page).
        with open(path, "wb") as f:
            for name in sent:
                f.write(memoryview(np.ascontiguousarray(trace.channels[name], np.float64)))
    else:
        path = ""
    return {"path": path, "names": names, "sent": sent, "n": n, "dt": trace.dt,
            "aborted": trace.aborted, "index": trace.index, "seed": trace.seed,
            "extras": trace.extras, "fmu_failed": trace.fmu_failed, "decided": trace.decided}


def _unship(meta: Mapping[str, Any], experiment: Experiment) -> Trace:
    """The child's trace, mapped from its file (which is removed at once: the mapping keeps
    the memory until the trace is gone), its derived channels made again here."""
    sent, n = meta["sent"], meta["n"]
    if meta["path"]:
        mm = np.memmap(meta["path"], dtype=np.float64, mode="r", shape=(len(sent), n))
        os.unlink(meta["path"])
        got = {name: mm[i] for i, name in enumerate(sent)}
    else:
        got = {name: np.zeros(n) for name in sent}
    again = derived(experiment, meta["dt"], got["y_measured"])
    got.update((name, v) for name, v in again.items() if name not in got)
    channels = {name: got[name] for name in meta["names"]}
    return Trace(experiment, meta["dt"], channels, meta["aborted"], meta["index"],
                 meta["seed"], tuple(meta["extras"]), fmu_failed=meta["fmu_failed"],
                 decided=meta.get("decided", False))


# -- the child's side ------------------------------------------------------------------------

_STATE: dict[str, Any] = {}


def _open(payload: tuple[PlantSpec, dict[str, Any], str], beat: Any) -> tuple[PlantSetup, str]:
    spec, kwargs, folder = payload
    with beat.doing("opening the FMU"):
        runner, setup = open_plant(spec, **kwargs)
    _STATE.update(runner=runner, folder=folder)
    return setup, runner.plant.info.path.name


def _run(payload: tuple[Experiment, int, int | None, Any], beat: Any) -> dict[str, Any]:
    experiment, index, seed, reading = payload
    runner: FmuRunner = _STATE["runner"]
    until = decider(experiment, *reading) if reading is not None else None
    trace = simulate(runner.plant, experiment, runner.envelope, runner.wiring, seed, index,
                     runner.path, watch=beat.doing, until=until)
    shipped = _ship(trace, _STATE["folder"])
    if reading is not None:
        with beat.doing(f"reading experiment {index}"):
            shipped["response"] = analyze(trace, *reading)
    return shipped


def _model_fit(payload: tuple[str, str, dict[str, Any]], beat: Any) -> dict[str, Any]:
    from .model_check import model_fit
    from .record import read_session

    log_path, fmu, kwargs = payload
    with beat.doing("reading the log"):
        log = read_session(log_path, warn=False)
    return model_fit(log, fmu, watch=beat.doing, **kwargs)


def _child_setup() -> None:
    # numba, fmpy and the reading of traces loaded before the first request
    from . import analysis, kernel, loop, plant  # noqa: F401

    analysis.prewarm()

    # The FMU's log messages (its logger callback) join its prints on stderr, which the
    # supervisor reads line by line into the session log.
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("FMU log %(levelname)s: %(message)s"))
    plant_log = logging.getLogger("pilead_fmi.plant")
    plant_log.addHandler(handler)
    plant_log.setLevel(logging.DEBUG)
    plant_log.propagate = False


def serve_plant() -> None:
    """The plant's child process: open the FMU, then run experiments until closed."""
    serve({"open": _open, "run": _run, "model_fit": _model_fit}, setup=_child_setup)
