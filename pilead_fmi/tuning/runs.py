"""One experiment of the procedure, lengthened to the oscillation it expects."""

from __future__ import annotations

import math

from ..control import Controller
from ..decided import Stop
from ..errors import CannotFinish
from ..loop import Experiment, Pulse
from ..session import Run, Session
from ..stops import ABORT_REASONS, NONFINITE
from .settings import TuningSettings


def duration_for(st: TuningSettings, omega: float | None, step_time: float = 0.05,
                 periods: float | None = None) -> float:
    """Long enough for ``periods`` (default ``st.periods``) periods of the expected
    oscillation."""
    if not omega or omega <= 0:
        return st.max_duration
    d = (periods or st.periods) * 2 * math.pi / omega + step_time
    return float(min(max(d, st.min_duration), st.max_duration))


QUIET_PERIODS = 1.0
"""An oscillation of too few cycles for a growth fit has died out when no turning point
came for this many periods of the expected oscillation (:class:`~pilead_fmi.decided.Stop`)."""

QUIET_DEFAULT = 0.5
"""The same, s, where no oscillation is expected yet (the first run of ``zn`` alone)."""

NEAR_TICKS = 5000.0
"""A run of the searches near growth 1 is decided once the cycles it is fitted on span this
many ticks (:class:`~pilead_fmi.decided.Stop`'s ``near_ticks``): its turning points, each
read to the tick, then give the frequency within 1 / 5000 = 0.02 %, a fifth of the 0.1 %
the ultimate points are read to. A loop that oscillates in 1250 ticks or more is decided
as soon as its growth is (four cycles fitted); one under 910 ticks still runs its twelve."""

LOOKS_PER_PERIOD = 4.0
"""A run of the searches is looked at this many times a period of the expected oscillation
(every 50 ms at most): a run ends at most a quarter period after its reading is decided."""


def oscillation_stop(omega: float | None) -> Stop:
    """When a run of the searches for an ultimate point is decided (:mod:`pilead_fmi.decided`):
    its growth per cycle known to the precision the search needs, or its oscillation died
    out, looked at ``LOOKS_PER_PERIOD`` times a period of the expected ``omega``."""
    period = 2 * math.pi / omega if omega and omega > 0 else None
    quiet = QUIET_PERIODS * period if period else QUIET_DEFAULT
    confirm = min(0.05, period / LOOKS_PER_PERIOD) if period else 0.05
    # At most one look a 0.1 ms: an oscillation near the Nyquist rate of a 10 kHz loop
    # (a period of 0.2 ms) rounded its look to 0 s, which the Stop refuses.
    return Stop("oscillation", min_time=quiet, confirm=max(round(confirm, 4), 1e-4),
                quiet=max(round(quiet, 4), 1e-4), near_ticks=NEAR_TICKS)


SETTLE = Stop("settle", band=0.05)
"""A step run of the searches (the loop gain k, step 2): settled in the 5 % band, held."""

SETTLE_REST = Stop("settle", band=0.05, rest=True)
"""A P step of the loop gain k's search: settled in the 5 % band, or at rest short of it
(friction stops a P loop there, and its overshoot is read past where it stopped)."""

SETTLE_2 = Stop("settle", band=0.02)
"""A step run of the comparison: settled in the 2 % band (its settling time is reported)."""

PRESS = Stop("press")
"""A run of the press of Fig. 9: recovered in the 2 % band after the release, held."""


def run_lengthened(session: Session, st: TuningSettings, controller: Controller, x_ref: float,
                   duration: float, step: str, disturbance: Pulse | None = None,
                   settle: bool = False, stop: Stop | None = None) -> Run:
    """One experiment, ended once its reading is decided where ``stop`` is given; a run that
    ends while still oscillating, whose turning points and spectrum disagree on the
    frequency (once), or (with ``settle``) that ends before its step response settles, is
    repeated twice as long, up to ``max_duration`` (a run whose reading was decided but for
    its two frequencies is repeated to its end)."""
    setup = session.setup
    lengthened_for_frequency = False
    while True:
        exp = Experiment(controller, x_ref, round(duration, 4), x0=setup.x0, u_ff=setup.u_ff,
                         disturbance=disturbance, step=step, stop=stop)
        run = session.run(exp)
        r = run.response
        why = None
        if r.needs_longer and not _far_from_one(r, session, stop):
            why = "ended while still oscillating"
        elif r.note and not lengthened_for_frequency and r.verdict != "aborted":
            why, lengthened_for_frequency = "read two frequencies", True
            if run.trace.decided:
                stop = None
        elif settle and r.decays and r.settling_time_5 is None and r.verdict != "hunting" \
                and not run.trace.decided:  # decided at rest short of the band: friction
            why = "ended before its step response settled"
        if why is None or duration >= st.max_duration:
            return run
        duration = min(2 * duration, st.max_duration)
        session.note(f"run {run.index} {why}: repeating it for {duration:g} s")


def _far_from_one(r, session: Session, stop: Stop | None) -> bool:
    """A run of the searches whose growth per cycle, fitted on ``min_fit_cycles`` cycles,
    lies outside the permanent band squared: which side of growth 1 it lies on, and
    roughly how far, is all the search takes from it (the runs near growth 1 are read on
    their own, longer runs); a run twice as long would tell no more."""
    if stop is None or stop.kind != "oscillation" or r.growth is None or r.growth <= 0:
        return False
    lo, hi = session.analysis.permanent_band
    return r.cycles >= session.analysis.min_fit_cycles and not lo ** 2 <= r.growth <= hi ** 2


def gain_unit(session: Session) -> str:
    """The unit of a P gain on this plant, input per output (V/m where it declares none)."""
    units = session.setup.units
    return f"{units.get('input', 'V')}/{units.get('output', 'm')}"


def run_once(session: Session, c: Controller, x_ref: float, duration: float, step: str,
             disturbance: Pulse | None = None, stop: Stop | None = None) -> Run:
    setup = session.setup
    return session.run(Experiment(c, x_ref, duration, x0=setup.x0, u_ff=setup.u_ff,
                                  disturbance=disturbance, step=step, stop=stop))


def not_a_number(label: str, name: str, value: float, unit: str, runs: list[Run]) -> None:
    """A plant whose output is NaN or infinite in every run is no loop gain too high: say so
    (the gain was halved run after run, and the output stayed not a number)."""
    nonfinite = ABORT_REASONS[NONFINITE]
    if runs and all((r.trace.aborted or "").startswith(nonfinite) for r in runs):
        first = runs[0].trace
        raise CannotFinish(f"{label}: {nonfinite} in every run, down to {name} = {value:.4g} "
                           f"{unit} (from t = {(first.n - 1) * first.dt:.4g} s of the first): "
                           "the plant's output is not a number, which no loop gain causes; "
                           "check the FMU and its start values")
