"""The runners: what answers "run this experiment" (``run(experiment, index, seed) -> Trace``).

The procedure reaches a plant only through :class:`pilead_fmi.loop.Runner`, so an FMU, a
recorded log and, later, hardware are interchangeable behind a :class:`~pilead_fmi.session.Session`.
Here are the FMU runner with :func:`open_plant`, which wires a built-in plant or any FMU and
derives its setup (envelope, feed-forward, rest position), and the log standing in for the plant
(:class:`LogRunner`, for ``pilead-fmi replay``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING

from . import builtin
from .build import build_fmu
from .errors import CannotFinish, InputError
from .loop import Envelope, Experiment, Trace, Wiring, simulate
from .plant import DT, Plant
from .session import PlantSetup

if TYPE_CHECKING:
    from .record import RecordedExperiment, SessionLog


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
               u_abs_max: float = 1e4, path: str = "fast",
               ) -> tuple[FmuRunner, PlantSetup]:
    """Open a built-in plant (``fmu=None``) or any co-simulation FMU, ready for a session.

    For a built-in plant the wiring and the setup come from its profile and parameters;
    for another FMU ``input`` and ``output`` are required, the feed-forward is ``u_ff``
    (default 0 V), and the envelope comes from the output's declared min/max, else from
    ``travel``, else x0 +- DEFAULT_TRAVEL_STEPS x ``largest_step``.
    """
    params = dict(params or {})
    travel = _parse_travel(travel, "--travel")
    if fmu is None:
        prof = builtin.profile(model)
        path_ = build_fmu(model, fmi_version).path
        plant = Plant(path_, prof.input, prof.output, prof.disturbance, prof.extras, params)
        return _builtin_setup(plant, prof, u_ff, travel, x0, u_abs_max, path)
    if not input or not output:
        raise InputError("a plant FMU needs --input NAME and --output NAME: see "
                         "`pilead-fmi inspect FMU` for its variables")
    plant = Plant(fmu, input, output, disturbance, extras, params)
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


class LogRunner:
    """A recorded log standing in for the plant: ``run(experiment, index, seed)`` answers with
    the recorded trace of the experiment of the same ``key()`` and at least its duration,
    cut to the requested duration.

    Among several recordings of one key it prefers the one with the requested seed, then the
    one at the requested index, then the shortest: so a replay with the session's own
    settings gets back exactly the traces the live procedure saw.
    """

    def __init__(self, session_log: SessionLog):
        self.log = session_log
        if not session_log.has_ticks:
            raise InputError(f"{session_log.path.name} holds no ticks (recorded with --log "
                             "summary): replay needs a log recorded with --log full")
        self._by_key: dict[str, list[RecordedExperiment]] = {}
        for rec in session_log.experiments:
            if rec.experiment is not None and rec.trace is not None:
                self._by_key.setdefault(rec.experiment.key(), []).append(rec)

    def run(self, experiment: Experiment, index: int, seed: int | None) -> Trace:
        dt = DT
        need = experiment.ticks(dt)
        same = self._by_key.get(experiment.key(), [])
        fits = [r for r in same if r.experiment is not None and r.trace is not None
                and r.experiment.ticks(r.trace.dt) >= need
                and (r.trace.n >= need or r.trace.aborted)]
        if not fits:
            c = experiment.controller
            what = ", ".join(f"{k} = {v:.6g}" for k, v in c.params().items()
                             if isinstance(v, float))
            longest = max((r.experiment.duration for r in same if r.experiment), default=None)
            why = (f"it holds that experiment only for {longest:g} s" if longest is not None
                   else "it holds no run of that specification")
            cut = (f"; the log is truncated after {len(self.log.experiments)} experiments"
                   if self.log.truncated else "")
            raise CannotFinish(
                f"{self.log.path.name} cannot answer experiment {index} ({experiment.step or 'run'}"
                f": {c.kind} {what}, x_ref = {experiment.x_ref:g} m, {experiment.duration:g} s): "
                f"{why}{cut}; the procedure with these settings needs a live run")
        best = min(fits, key=lambda r: (r.seed != seed, r.index != index,
                                        r.experiment.ticks(dt) if r.experiment else 0))
        assert best.trace is not None
        trace = best.trace.truncated(need)  # a longer recording: its first part
        return dataclasses.replace(trace, experiment=experiment, index=index)

    def close(self) -> None:
        """Nothing to free: the log is in memory."""
