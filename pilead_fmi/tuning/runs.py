"""One experiment of the procedure, lengthened to the oscillation it expects."""

from __future__ import annotations

import math

from ..control import Controller
from ..loop import Experiment, Pulse
from ..session import Run, Session
from .settings import TuningSettings


def duration_for(st: TuningSettings, omega: float | None, step_time: float = 0.05,
                 periods: float | None = None) -> float:
    """Long enough for ``periods`` (default ``st.periods``) periods of the expected
    oscillation."""
    if not omega or omega <= 0:
        return st.max_duration
    d = (periods or st.periods) * 2 * math.pi / omega + step_time
    return float(min(max(d, st.min_duration), st.max_duration))


def run_lengthened(session: Session, st: TuningSettings, controller: Controller, x_ref: float,
                   duration: float, step: str, disturbance: Pulse | None = None,
                   settle: bool = False) -> Run:
    """One experiment; a run that ends while still oscillating, whose turning points and
    spectrum disagree on the frequency (once), or (with ``settle``) that ends before its
    step response settles, is repeated twice as long, up to ``max_duration``."""
    setup = session.setup
    lengthened_for_frequency = False
    while True:
        exp = Experiment(controller, x_ref, round(duration, 4), x0=setup.x0, u_ff=setup.u_ff,
                         disturbance=disturbance, step=step)
        run = session.run(exp)
        r = run.response
        why = None
        if r.needs_longer:
            why = "ended while still oscillating"
        elif r.note and not lengthened_for_frequency and r.verdict != "aborted":
            why, lengthened_for_frequency = "read two frequencies", True
        elif settle and r.decays and r.settling_time_5 is None and r.verdict != "hunting":
            why = "ended before its step response settled"
        if why is None or duration >= st.max_duration:
            return run
        duration = min(2 * duration, st.max_duration)
        session.note(f"run {run.index} {why}: repeating it for {duration:g} s")


def gain_unit(session: Session) -> str:
    """The unit of a P gain on this plant, input per output (V/m where it declares none)."""
    units = session.setup.units
    return f"{units.get('input', 'V')}/{units.get('output', 'm')}"


def run_once(session: Session, c: Controller, x_ref: float, duration: float, step: str,
             disturbance: Pulse | None = None) -> Run:
    setup = session.setup
    return session.run(Experiment(c, x_ref, duration, x0=setup.x0, u_ff=setup.u_ff,
                                  disturbance=disturbance, step=step))
