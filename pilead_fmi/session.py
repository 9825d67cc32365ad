"""A tuning session: experiments run one after another through a runner, each read by
the analysis, each trace, reading and decision handed to the recorder and the progress
display. The procedure (:mod:`pilead_fmi.tuning`) talks to a plant only through this.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

from . import builtin
from .analysis import AnalysisSettings, Response, analyze
from .build import build_fmu
from .errors import CannotFinish, InputError
from .loop import Envelope, Experiment, Runner, Trace, Wiring, simulate
from .plant import Plant

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class PlantSetup:
    """What the procedure knows of its plant before the first experiment.

    x0 : rest position, m (the reference before the step).
    u_ff : constant feed-forward voltage, V (gravity compensation).
    u_range : the amplifier's voltage range, V, where known (for the saturated fraction).
    envelope : the safety envelope of every run.
    weight : weight of the moving part, N, where known (the default disturbance is half of it).
    kp0 : the plant's default initial loop gain k (Section 2), V/m, where known.
    """

    name: str
    x0: float = 0.0
    u_ff: float = 0.0
    u_range: tuple[float, float] | None = None
    envelope: Envelope = Envelope()
    weight: float | None = None
    kp0: float | None = None
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["envelope"] = {k: (None if isinstance(v, float) and math.isinf(v) else v)
                         for k, v in d["envelope"].items()}
        return d


@dataclasses.dataclass
class Run:
    """One experiment as the procedure saw it."""

    experiment: Experiment
    trace: Trace
    response: Response

    @property
    def index(self) -> int:
        return self.trace.index


class Recorder(Protocol):
    def experiment(self, run: Run) -> None: ...
    def note(self, message: str, level: int) -> None: ...


class Progress(Protocol):
    def started(self, index: int, experiment: Experiment) -> None: ...
    def finished(self, run: Run) -> None: ...
    def note(self, message: str, level: int) -> None: ...


def seed_for(session_seed: int, index: int) -> int:
    """The noise seed of experiment ``index``: the runs of a session see different noise,
    and the same session seed gives the same noise again."""
    return (session_seed * 1_000_003 + index * 7919) % (2**31 - 1) + 1


class Session:
    """Runs experiments, reads them and keeps them; records and reports as it goes."""

    def __init__(self, runner: Runner, setup: PlantSetup,
                 analysis: AnalysisSettings = AnalysisSettings(), seed: int = 0,
                 recorders: Sequence[Recorder] = (), progress: Progress | None = None):
        self.runner = runner
        self.setup = setup
        self.analysis = analysis
        self.seed = seed
        self.recorders = list(recorders)
        self.progress = progress
        self.runs: list[Run] = []
        self.notes: list[tuple[int, str]] = []

    def run(self, experiment: Experiment) -> Run:
        index = len(self.runs)
        if self.progress:
            self.progress.started(index, experiment)
        trace = self.runner.run(experiment, index, seed_for(self.seed, index))
        response = analyze(trace, self.analysis, self.setup.u_range)
        run = Run(experiment, trace, response)
        self.runs.append(run)
        for r in self.recorders:
            r.experiment(run)
        if self.progress:
            self.progress.finished(run)
        if trace.fmu_failed:  # not the loop's instability: the plant itself failed
            raise CannotFinish(f"{self.setup.name}: {trace.aborted} (experiment {index})")
        return run

    def note(self, message: str, level: int = logging.INFO) -> None:
        """A decision or a finding of the procedure, for the log and the display."""
        self.notes.append((level, message))
        log.log(level, "%s", message)
        for r in self.recorders:
            r.note(message, level)
        if self.progress:
            self.progress.note(message, level)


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

    def close(self) -> None:
        self.plant.close()


def _parse_travel(travel: tuple[float, float] | None, what: str) -> tuple[float, float] | None:
    if travel is None:
        return None
    lo, hi = travel
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise InputError(f"{what} must be two finite numbers MIN,MAX with MIN < MAX")
    return lo, hi


TRAVEL_MARGIN = 0.1
"""The envelope lies this fraction of the travel range beyond the travel on either side:
the measured output is noisy, and the procedure drives loops into large oscillations."""

DEFAULT_TRAVEL_STEPS = 3.0
"""Without a declared or given travel, the envelope is x0 +- this many times the largest
step of the session."""


def open_plant(fmu: str | os.PathLike | None = None, *, model: str = "vcm_actuator",
               fmi_version: int = 2, input: str | None = None, output: str | None = None,
               disturbance: str | None = None, extras: Sequence[str] = (),
               params: Mapping[str, float] | None = None, u_ff: float | None = None,
               travel: tuple[float, float] | None = None, x0: float | None = None,
               largest_step: float = 0.015, contact: str | None = None,
               u_abs_max: float = 1e4, path: str = "fast", interface: str = "auto",
               me_substeps: int | None = None,
               ) -> tuple[FmuRunner, PlantSetup]:
    """Open a built-in plant (``fmu=None``) or any FMU, ready for a session (``interface``
    and ``me_substeps`` as :class:`~pilead_fmi.plant.Plant` takes them).

    For a built-in plant the wiring and the setup come from its profile and parameters;
    for another FMU ``input`` and ``output`` are required, the feed-forward is ``u_ff``
    (default 0 V), and the envelope comes from the output's declared min/max, else from
    ``travel``, else x0 +- DEFAULT_TRAVEL_STEPS x ``largest_step``.
    """
    params = dict(params or {})
    travel = _parse_travel(travel, "--travel")
    how = {"interface": interface} | ({"me_substeps": me_substeps} if me_substeps else {})
    if fmu is None:
        prof = builtin.profile(model)
        path_ = build_fmu(model, fmi_version).path
        plant = Plant(path_, prof.input, prof.output, prof.disturbance, prof.extras, params,
                      **how)
        return _builtin_setup(plant, prof, u_ff, travel, x0, u_abs_max, path)
    if not input or not output:
        raise InputError("a plant FMU needs --input NAME and --output NAME: see "
                         "`pilead-fmi inspect FMU` for its variables")
    plant = Plant(fmu, input, output, disturbance, extras, params, **how)
    try:
        rest = x0 if x0 is not None else plant.get([output])[0]
        declared = (plant.output.min, plant.output.max)
        if travel is None and None not in declared:
            travel = declared
        if travel is None:
            span = DEFAULT_TRAVEL_STEPS * largest_step
            travel = (rest - span, rest + span)
        setup = PlantSetup(name=plant.info.path.name, x0=rest, u_ff=u_ff or 0.0,
                           envelope=_envelope(travel, u_abs_max), info=plant.info.to_json())
    except BaseException:
        plant.close()
        raise
    wiring = Wiring(contact=contact)
    return FmuRunner(plant, wiring, setup.envelope, path), setup


def _envelope(travel: tuple[float, float], u_abs_max: float) -> Envelope:
    margin = TRAVEL_MARGIN * (travel[1] - travel[0])
    return Envelope(travel[0] - margin, travel[1] + margin, u_abs_max)


def _builtin_setup(plant: Plant, prof: builtin.Profile, u_ff: float | None,
                   travel: tuple[float, float] | None, x0: float | None, u_abs_max: float,
                   path: str) -> tuple[FmuRunner, PlantSetup]:
    get: Callable[[str], float] = lambda name: plant.get([name])[0]  # noqa: E731
    try:
        if x0 is not None:
            plant.start_values[prof.rest_parameter] = x0
            plant.reset()
        rest = get(prof.rest_parameter)
        ff = u_ff if u_ff is not None else (get(prof.u_ff_variable) if prof.u_ff_variable else 0.0)
        if travel is None and prof.travel_parameters:
            travel = (get(prof.travel_parameters[0]), get(prof.travel_parameters[1]))
        if travel is None:
            out = plant.output
            travel = (out.min, out.max) if None not in (out.min, out.max) else \
                (rest - DEFAULT_TRAVEL_STEPS * 0.015, rest + DEFAULT_TRAVEL_STEPS * 0.015)
        u_range = (get(prof.u_range_parameters[0]), get(prof.u_range_parameters[1])) \
            if prof.u_range_parameters else None
        weight = get(prof.mass_parameter) * get(prof.gravity_parameter) \
            if prof.mass_parameter else None
    except BaseException:
        plant.close()
        raise
    setup = PlantSetup(name=prof.model, x0=rest, u_ff=ff, u_range=u_range,
                       envelope=_envelope(travel, u_abs_max), weight=weight, kp0=prof.kp0,
                       info=plant.info.to_json())
    wiring = Wiring(prof.true_output, prof.contact, prof.seed_parameter)
    return FmuRunner(plant, wiring, setup.envelope, path), setup
