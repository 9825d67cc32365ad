"""A tuning session: experiments run one after another through a runner, each read by
the analysis, each trace, reading and decision handed to the recorder and the progress
display. The procedure (:mod:`pilead_fmi.tuning`) talks to a plant only through this;
what answers its experiments (an FMU, a log) is in :mod:`pilead_fmi.runners`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from .analysis import AnalysisSettings, Response, analyze
from .errors import PlantFailed
from .loop import Envelope, Experiment, Runner, Trace
from .wiring import SEEDS

__all__ = ["PlantSetup", "Progress", "Recorder", "Run", "Session", "seed_for"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class PlantSetup:
    """What the procedure knows of its plant before the first experiment.

    Parameters
    ----------
    name : str
        The plant's name in reports: the built-in model's, or the FMU file's.
    x0 : float
        The rest position, from which every step starts.
    u_ff : float
        Constant feed-forward u (the built-in actuator's gravity compensation).
    u_range : (float, float), optional
        The drive's range, where known: the saturated fraction counts u beyond it, and the
        loop gain k is found from it.
    envelope : Envelope
        The safety envelope of every run.
    travel : (float, float), optional
        The output's travel (the given one, the built-in plant's end stops, the declared
        min/max, else the default span around x0): every reference position lies inside it,
        the envelope a margin beyond it. None where unknown (a log older than the field).
    weight : float, optional
        Weight of the moving part, where known: the default press of Fig. 9 is half of it.
    kp0 : float, optional
        The plant's own initial loop gain k (Section 2), where known.
    units : dict
        The units of the ``input``, the ``output`` and (where wired) the ``disturbance``:
        as the FMU declares them, else m, V and N.
    disturbance : str, optional
        The disturbance input, where the plant has one: the press of Fig. 9 needs it.
    notes : tuple of str
        What opening the plant found that the user should know; each becomes a session
        note (so that a replay, from the recorded setup, notes the same).
    info : dict
        The FMU's identity and model description (``FmuInfo.to_json()``).
    """

    name: str
    x0: float = 0.0
    u_ff: float = 0.0
    u_range: tuple[float, float] | None = None
    envelope: Envelope = Envelope()
    travel: tuple[float, float] | None = None
    weight: float | None = None
    kp0: float | None = None
    units: dict[str, str] = dataclasses.field(
        default_factory=lambda: {"input": "V", "output": "m"})
    disturbance: str | None = None
    notes: tuple[str, ...] = ()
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
    lo, hi = SEEDS
    return (session_seed * 1_000_003 + index * 7919) % (hi - lo + 1) + lo


class Session:
    """Runs experiments, reads them and keeps them; records and reports as it goes.

    Parameters
    ----------
    runner : Runner
        What answers "run this experiment": an FMU, a log (see :mod:`pilead_fmi.runners`).
    setup : PlantSetup
        What the procedure knows of the plant.
    analysis : AnalysisSettings
        The thresholds that read each trace.
    seed : int
        The session seed; experiment i gets ``seed_for(seed, i)``.
    recorders, progress : optional
        Who hears of every run and decision: the session log, the progress display.

    Examples
    --------
    >>> from pilead_fmi import Controller, Experiment, Session, open_plant
    >>> runner, setup = open_plant()
    >>> s = Session(runner, setup, seed=1)
    >>> run = s.run(Experiment(Controller.pi(300, 0.1), 0.009, 1.0, u_ff=setup.u_ff))
    >>> run.response.verdict                       # Table 1: 1/Ti = 10 rad/s
    'none'
    >>> runner.close()
    """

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
        self.part_listeners: list[Callable[[str], None]] = []
        """Called with a part's name when it finished (the figures are drawn then)."""
        self._beyond_range = False

    def run(self, experiment: Experiment) -> Run:
        index = len(self.runs)
        if self.progress:
            self.progress.started(index, experiment)
        seed = seed_for(self.seed, index)
        # A runner in another process reads the trace there (ChildRunner.run_and_read).
        read_there = getattr(self.runner, "run_and_read", None)
        try:
            if read_there is not None:
                trace, response = read_there(experiment, index, seed, self.analysis,
                                             self.setup.u_range)
            else:
                trace, response = self.runner.run(experiment, index, seed), None
        finally:
            self._fmu_output()
        if response is None:
            response = analyze(trace, self.analysis, self.setup.u_range)
        run = Run(experiment, trace, response)
        self.runs.append(run)
        for r in self.recorders:
            r.experiment(run)
        if self.progress:
            self.progress.finished(run)
        if response.sat_fraction and not self._beyond_range:
            self._note_beyond_range(run)
        if trace.fmu_failed:  # not the loop's instability: the plant itself failed
            raise PlantFailed(f"{self.setup.name}: {trace.aborted} (experiment {index})")
        if trace.n and not math.isfinite(float(trace.y_measured[0])):
            # Before the controller has acted: no gain is to blame, the plant's start is.
            raise PlantFailed(f"{self.setup.name}: its output is {trace.y_measured[0]} at the "
                              f"start of experiment {index}, before the controller acted: the "
                              "FMU's initialisation is broken; check its parameters")
        return run

    def _note_beyond_range(self, run: Run) -> None:
        """Once a session: u went beyond the drive's range. The tool does not clip u (the
        drive does, as the paper's amplifier does), but the user should know."""
        self._beyond_range = True
        lo, hi = self.setup.u_range or (math.nan, math.nan)
        u = run.trace.u[np.isfinite(run.trace.u)]
        unit = self.setup.units.get("input", "V")
        self.note(f"experiment {run.index} commanded u from {u.min():.4g} to {u.max():.4g} "
                  f"{unit}, beyond the drive's range [{lo:g}, {hi:g}] {unit} for "
                  f"{100 * run.response.sat_fraction:.3g} % of its ticks: the tool does not "
                  "clip u, the drive does (said once; the effort table has each run's "
                  "saturated fraction)", logging.WARNING)

    def _fmu_output(self) -> None:
        """What the FMU printed during the experiment: into the session log (/log), not the
        decisions and not the terminal (OpenModelica prints a banner at every reset)."""
        drain = getattr(self.runner, "drain", None)
        for line in drain() if drain else ():
            for r in self.recorders:
                r.note(f"FMU output: {line}", logging.INFO)

    def part_finished(self, name: str) -> None:
        """A part of the procedure (:data:`pilead_fmi.tuning.PARTS`) has finished."""
        for listener in self.part_listeners:
            listener(name)

    def note(self, message: str, level: int = logging.INFO) -> None:
        """A decision or a finding of the procedure, for the log and the display."""
        self.notes.append((level, message))
        log.log(level, "%s", message)
        for r in self.recorders:
            r.note(message, level)
        if self.progress:
            self.progress.note(message, level)
