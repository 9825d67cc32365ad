"""A tuning session: experiments run one after another through a runner, each read by
the analysis, each trace, reading and decision handed to the recorder and the progress
display. The procedure (:mod:`pilead_fmi.tuning`) talks to a plant only through this;
what answers its experiments (an FMU, a log) is in :mod:`pilead_fmi.runners`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from typing import Any, Protocol

from .analysis import AnalysisSettings, Response, analyze
from .errors import PlantFailed
from .loop import Envelope, Experiment, Runner, Trace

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
        try:
            trace = self.runner.run(experiment, index, seed_for(self.seed, index))
        finally:
            self._fmu_output()
        response = analyze(trace, self.analysis, self.setup.u_range)
        run = Run(experiment, trace, response)
        self.runs.append(run)
        for r in self.recorders:
            r.experiment(run)
        if self.progress:
            self.progress.finished(run)
        if trace.fmu_failed:  # not the loop's instability: the plant itself failed
            raise PlantFailed(f"{self.setup.name}: {trace.aborted} (experiment {index})")
        return run

    def _fmu_output(self) -> None:
        """What the FMU printed during the experiment: into the session log (/log), not the
        decisions and not the terminal (OpenModelica prints a banner at every reset)."""
        drain = getattr(self.runner, "drain", None)
        for line in drain() if drain else ():
            for r in self.recorders:
                r.note(f"FMU output: {line}", logging.INFO)

    def note(self, message: str, level: int = logging.INFO) -> None:
        """A decision or a finding of the procedure, for the log and the display."""
        self.notes.append((level, message))
        log.log(level, "%s", message)
        for r in self.recorders:
            r.note(message, level)
        if self.progress:
            self.progress.note(message, level)
