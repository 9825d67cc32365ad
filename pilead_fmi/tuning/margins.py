"""The robustness part: the measured margins of every final loop."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence

import numpy as np

from .. import robustness as rb
from ..control import Controller
from ..decided import Stop
from ..errors import CannotFinish, PlantFailed
from ..loop import Experiment
from ..session import Run, Session
from ..stops import ABORT_REASONS, TRAVEL
from .results import Robustness, TuningResult
from .runs import SETTLE_2, run_once
from .settings import WARNING, TuningSettings

MIN_PERIODS = 2
"""A robustness run is looked at from this many periods averaged on (at most the design's):
it ends once the margins from one period fewer agree within their standard deviation (at
two, those of the first period alone). Two is the fewest that read a noise level; on the
built-in actuator the margins of two periods lie within 0.05 deg, 0.02 dB and 0.003 in Ms
of three's (their standard deviations: about 1 deg, 0.3-0.8 dB, 0.03-0.08), and where a
plant's noise moves them more, the run goes on."""


def robustness(session: Session, st: TuningSettings, result: TuningResult) -> None:
    """The margins of every final loop (PI, PI-Lead, ZN-PID), measured one after another
    (:func:`loop_robustness`) into ``result.robustness``; a loop that cannot be measured is
    reported and the others still are (then CannotFinish names it).

    Parameters
    ----------
    session : the session.
    st : the procedure's settings; ``st.robustness`` picks the design.
    result : the procedure's result so far: its controllers and comparison runs.
    """
    settings = rb.MODES[st.robustness]
    assert settings is not None
    failed = []
    for name, c in (("PI", result.pi), ("PI-Lead", result.pi_lead), ("PID", result.pid)):
        if c is None or name in result.robustness or name in result.unmeasured:
            continue  # measured before step 3 (the PI's), or found unmeasurable there
        steps = [r for n, r in result.evaluation if n == name]
        try:
            result.robustness[name] = loop_robustness(session, st, settings, name, c, steps)
            result.robustness_status[name] = {"status": MEASURED, "reason": None}
        except PlantFailed:
            raise
        except TravelExceeded as exc:
            # The loop is as good as its steps showed; only its margins are unknown.
            result.robustness_status[name] = {"status": NOT_MEASURED, "reason": str(exc)}
            result.unmeasured[name] = str(exc)
            session.note(f"robustness of {name}: not measured: {exc}", WARNING)
        except CannotFinish as exc:
            result.unmeasured[name] = str(exc)
            result.robustness_status[name] = {"status": FAILED, "reason": str(exc)}
            failed.append(f"{name}: {exc}")
            session.note(f"robustness of {name}: {exc}", logging.ERROR)
    if failed:
        raise CannotFinish("; ".join(failed))


MEASURED, NOT_MEASURED, FAILED = "measured", "not measured", "failed"
"""A loop's ``robustness_status``: its margins measured; not measured, because no excitation
the travel holds could be found (the tune does not fail for it); or the experiment failed."""


class TravelExceeded(CannotFinish):
    """No excitation amplitude keeps the position inside the travel: the loop's margins are
    not measured, and the tune goes on."""


def loop_robustness(session: Session, st: TuningSettings, settings: rb.RobustnessSettings,
                    name: str, controller: Controller, steps: Sequence[Run] = ()) -> Robustness:
    """Measure one loop's margins: its step to ``compare_x_ref`` (taken from ``steps`` where
    the comparison ran it), then the same step with a multisine added to u once it has
    settled; the amplitude halved where the run leaves the envelope or saturates the input.

    The design reads the step response: omega_c from the shortest rise time among the
    loop's step responses, the transient from its 2 % settling time, the rest input u0 and
    the controller's own noise from its final part.

    Parameters
    ----------
    session : the session the experiments run through (and are recorded by).
    st : the procedure's settings (``compare_x_ref``, ``step_duration``).
    settings : the robustness experiment's design (:data:`pilead_fmi.robustness.MODES`).
    name : the loop's name in the result (``PI``, ``PI-Lead``, ``PID``).
    controller : the loop's controller.
    steps : the loop's step responses already run (the comparison's).

    Returns
    -------
    The loop's :class:`Robustness`; CannotFinish where it cannot be measured.
    """
    setup = session.setup
    U = setup.units.get("input", "V")
    x_ref = st.compare_x_ref
    op, plain, settle = _operating_point(session, st, controller, steps)
    rises = [p.response.rise_time for p in plain if p.response.rise_time]
    omega = rb.crossover_estimate(min(rises) if rises else None, settings)
    dt = op.trace.dt
    start = op.experiment.step_tick(dt) + math.ceil(settle / dt)
    unit = rb.design(omega, dt, start, settings)
    discard = rb.discarded_periods(unit.period, settle / dt, settings)
    u0, sigma_u = rb.rest(op.trace.u, session.analysis.rest_fraction)
    u_range, source = _input_range(session, controller, op)
    amp = rb.amplitude(unit, u0, u_range, sigma_u, settings, source, unit_name=U)
    excitation = unit.scaled(amp.value)
    ticks = start + (discard + settings.periods) * unit.period
    w = unit.omegas(dt)
    session.note(f"robustness of {name}: omega_c ~ {omega:.3g} rad/s from the rise time "
                 f"{min(rises):.3g} s; a multisine of {len(w)} tones from {w[0]:.3g} to "
                 f"{w[-1]:.4g} rad/s, period {unit.period * dt:.4g} s, {discard} + "
                 f"{settings.periods} periods from {start * dt:.3g} s; amplitude {amp.why}")
    duration = 0.0
    budgeted = None
    U = setup.units.get("input", "V")
    for attempt in range(settings.max_halvings + 1):
        stop = Stop("multisine", discard=discard, mode=st.robustness,
                    min_periods=min(MIN_PERIODS, settings.periods))
        run = session.run(Experiment(controller, x_ref, ticks * dt, x0=setup.x0, u_ff=setup.u_ff,
                                     step="robustness", excitation=excitation, stop=stop))
        duration += run.trace.n * dt
        why = _unusable(run, excitation, setup.u_range)
        if why is None:
            break
        if _left_travel(run) and budgeted is None:
            # The travel, not the drive, limits the excitation: size it from the position
            # swing of a short run at a small amplitude (one period after the transient),
            # which a linear loop scales with the amplitude.
            budgeted, spent = _travel_budget(session, st, settings, controller, excitation,
                                             (start + (discard + 1) * unit.period) * dt)
            duration += spent
            if budgeted is None:
                break
            excitation = excitation.scaled(budgeted.value / excitation.amplitude)
            session.note(f"robustness of {name}: run {run.index} {why}: {budgeted.why}", WARNING)
            continue
        if attempt == settings.max_halvings:
            break
        excitation = excitation.scaled(0.5)
        session.note(f"robustness of {name}: run {run.index} {why}: halving the amplitude to "
                     f"{excitation.amplitude:.3g} {U} a tone", WARNING)
    if why is not None:
        _unmeasured(run, why, excitation, budgeted, attempt, U)
    why_amp = _amplitude_why(excitation, amp, budgeted, U)
    periods = min((run.trace.n - excitation.start) // excitation.period - discard,
                  settings.periods)
    m = rb.estimate(run.trace.u, excitation, discard, dt, settings, periods,
                    amplitude_why=why_amp, run_index=run.index)
    bands = rb.sharp_peaks(m.response, settings)
    refine = None
    if bands:
        m, refine = _refine(session, settings, name, controller, x_ref, m, bands, start, settle,
                           u0, u_range, sigma_u, source)
        duration += refine.trace.n * dt
    _note_margins(session, settings, name, m)
    return Robustness(m, op, run, duration, refine)


def _operating_point(session: Session, st: TuningSettings, controller: Controller,
                     steps: Sequence[Run]) -> tuple[Run, list[Run], float]:
    """The loop's settled step to ``compare_x_ref`` (the comparison's, else run now), its
    plain step responses and the settling time the excitation waits for; CannotFinish
    where the step does not settle."""
    Y = session.setup.units.get("output", "m")
    x_ref = st.compare_x_ref
    plain = [r for r in steps if r.experiment.disturbance is None
             and r.experiment.excitation is None]
    op = next((r for r in plain if r.experiment.x_ref == x_ref), None)
    if op is None:
        op = run_once(session, controller, x_ref, st.step_duration, "robustness (step)",
                      stop=SETTLE_2)
        plain.append(op)
    r = op.response
    settle = r.settling_time_2 if r.settling_time_2 is not None else r.settling_time_5
    if not (r.decays or r.settled_saturated) or settle is None:
        raise CannotFinish(f"its step to {x_ref:g} {Y} does not settle ({r.verdict}): no "
                           "operating point to excite it at")
    return op, plain, settle


def _unmeasured(run: Run, why: str, excitation: rb.Multisine, budgeted: rb.Amplitude | None,
                attempt: int, U: str) -> None:
    """Raise why the last excited run could not be read: TravelExceeded where it left the
    travel, else CannotFinish."""
    message = f"run {run.index} {why} even at {excitation.amplitude:.3g} {U} a tone" + (
        f", sized from the travel ({budgeted.why})" if budgeted is not None else
        f", after halving {attempt} times")
    if _left_travel(run):
        raise TravelExceeded(message)
    raise CannotFinish(message)


def _amplitude_why(excitation: rb.Multisine, amp: rb.Amplitude,
                   budgeted: rb.Amplitude | None, U: str) -> str:
    """How the amplitude measured was chosen: the design's, or halved, or sized from the
    travel."""
    return amp.why if excitation.amplitude == amp.value else \
        f"{excitation.amplitude:.3g} {U} a tone, " + (
            budgeted.why if budgeted is not None else f"halved from {amp.why}")


def _note_margins(session: Session, settings: rb.RobustnessSettings, name: str,
                  m: rb.Margins) -> None:
    """The session's notes of a loop's measured margins, and of its distortion where the
    plant answered nonlinearly."""
    v, sd = m.values, m.sd
    left = int(len(m.response.omega) - m.response.used.sum())
    session.note(f"robustness of {name}: " + ", ".join(filter(None, [
        _pm(v.pm_deg, sd["pm_deg"], "pm", "deg"), _pm(v.gm_db, sd["gm_db"], "gm", "dB"),
        _pm(v.ms, sd["ms"], "Ms", ""), _pm(v.delay_margin, sd["delay_margin"], "delay margin", "s"),
        _pm(v.omega_c, sd["omega_c"], "omega_c", "rad/s")]))
        + (f"; {left} points below SNR {settings.min_snr:g} left out" if left else ""))
    if m.distortion > settings.distortion_note:
        session.note(f"robustness of {name}: the plant answers nonlinearly at this amplitude "
                     f"(distortion {100 * m.distortion:.2g} % of |S| around the crossover, as "
                     "friction makes): these are the margins of its best linear approximation at "
                     "this excitation, and they change with its amplitude; the uncertainties "
                     "include the distortion", WARNING)


def _refine(session: Session, settings: rb.RobustnessSettings, name: str,
            controller: Controller, x_ref: float, m: rb.Margins,
            bands: list[tuple[float, float]], start: int, settle: float, u0: float,
            u_range: tuple[float, float], sigma_u: float, source: str
            ) -> tuple[rb.Margins, Run]:
    """The margins with the bands around sharp peaks of |L| measured again, denser, in a
    second run (the coarse ones where that run cannot be read); and that run."""
    setup = session.setup
    dt = session.runs[-1].trace.dt
    fine = rb.refined_design(bands, dt, start, settings)
    P = settings.refine_periods
    amp = rb.amplitude(fine, u0, u_range, sigma_u, settings, source, periods=P)
    # No louder than the coarse run's tones: its amplitude held the travel.
    exc = fine.scaled(min(amp.value, m.excitation.amplitude * math.sqrt(
        len(m.excitation.harmonics) / len(fine.harmonics))))
    discard = rb.discarded_periods(fine.period, settle / dt, settings)
    ticks = start + (discard + P) * fine.period
    w = fine.omegas(dt)
    where = ", ".join(f"{lo:.4g}-{hi:.4g}" for lo, hi in bands)
    session.note(f"robustness of {name}: |L| peaks sharply in {where} rad/s, where the grid "
                 f"may step over it: {len(w)} tones {w[1] - w[0]:.3g} rad/s apart there, "
                 f"{P} periods of {fine.period * dt:.3g} s")
    run = session.run(Experiment(controller, x_ref, ticks * dt, x0=setup.x0, u_ff=setup.u_ff,
                                 step="robustness (refine)", excitation=exc))
    why = _unusable(run, exc, setup.u_range)
    if why is not None:
        session.note(f"robustness of {name}: the refining run {run.index} {why}: the coarse "
                     "grid's margins stand", WARNING)
        return m, run
    fr = rb.frequency_response(run.trace.u, exc, discard, P, dt, settings)
    merged = rb.merge(m.response, fr, bands)
    return rb.from_response(merged, m.excitation, m.discard, m.periods, settings,
                            m.amplitude_why, m.run_index, tuple(bands)), run


def _left_travel(run: Run) -> bool:
    return run.trace.aborted == ABORT_REASONS[TRAVEL]


@dataclasses.dataclass(frozen=True)
class _Budget:
    value: float  # the tone amplitude, in the input's unit
    why: str


def _travel_budget(session: Session, st: TuningSettings, settings: rb.RobustnessSettings,
                   controller: Controller, excitation: rb.Multisine,
                   duration: float) -> tuple[_Budget | None, float]:
    """The tone amplitude the travel allows: the excitation at a ``travel_probe`` fraction of
    its amplitude over ``duration`` s (the transient and one period), its largest position swing
    from the operating point scaled to ``travel_fraction`` of the room to the nearer end of
    the travel. None where even the probe leaves it; and the plant time spent."""
    setup = session.setup
    env = setup.envelope
    x_ref = st.compare_x_ref
    room = min(x_ref - env.y_min, env.y_max - x_ref)
    unit = setup.units.get("output", "m")
    U = setup.units.get("input", "V")
    spent = 0.0
    probe = excitation.scaled(settings.travel_probe)
    for _ in range(settings.max_halvings + 1):
        run = session.run(Experiment(controller, x_ref, round(duration, 6),
                                     x0=setup.x0, u_ff=setup.u_ff, step="robustness (travel)",
                                     excitation=probe))
        spent += run.trace.n * run.trace.dt
        if not run.trace.aborted:
            break
        probe = probe.scaled(0.5)
    else:
        return None, spent
    y = run.trace.y_measured[probe.start:]
    swing = float(np.nanmax(np.abs(y - x_ref))) if len(y) else 0.0
    noise = session.analysis.band_noise_sigmas * run.response.noise
    moved = max(swing - noise, 0.0)
    if not moved > 0:
        return _Budget(excitation.amplitude, "the probe did not move the position"), spent
    value = min(excitation.amplitude,
                probe.amplitude * settings.travel_fraction * (room - noise) / moved)
    why = (f"sized from the travel: at {probe.amplitude:.3g} {U} a tone the position swung "
           f"{swing:.3g} {unit} from {x_ref:g} {unit}; {value:.3g} {U} a tone keeps it within "
           f"{100 * settings.travel_fraction:g} % of the {room:.3g} {unit} to the nearer end of "
           f"the travel [{env.y_min:.4g}, {env.y_max:.4g}] {unit}")
    return _Budget(value, why), spent


def _pm(value: float | None, sd: float | None, label: str, unit: str) -> str:
    if value is None:
        return f"{label} none in the grid"
    from ..text import plus_minus  # the deviation where it reaches the digits, as the tables

    return f"{label} = {plus_minus(value, sd, 4)}" + (f" {unit}" if unit else "")


def _input_range(session: Session, controller: Controller, op: Run
                 ) -> tuple[tuple[float, float], str]:
    """The range the excitation must keep u inside: the plant's input range where known;
    else the effort the session's decaying P and PI step responses already asked of the
    plant (|u - u_ff| at most), which the plant took; else Kp |step| of the loop itself."""
    setup = session.setup
    if setup.u_range is not None:
        return setup.u_range, "the input's range"
    efforts = [float(np.nanmax(np.abs(r.trace.u - r.experiment.u_ff))) for r in session.runs
               if r.experiment.controller.kind in ("P", "PI") and r.experiment.excitation is None
               and r.experiment.disturbance is None and r.response.decays
               and not r.trace.aborted and r.trace.n]
    if efforts:
        e, source = max(efforts), "the effort of the session's P and PI steps"
    else:
        e = controller.Kp * abs(op.experiment.step_size)
        source = "Kp |step| of this loop"
    return (setup.u_ff - e, setup.u_ff + e), source


def _unusable(run: Run, excitation: rb.Multisine, u_range: tuple[float, float] | None
              ) -> str | None:
    """Why a robustness run cannot be read: stopped by the envelope, or its input left the
    plant's range once the excitation began (the loop is then no longer the linear one)."""
    if run.trace.aborted:
        return f"was stopped ({run.trace.aborted})"
    if u_range is not None:
        u = run.trace.u[excitation.start:]
        out = float(np.mean((u < u_range[0]) | (u > u_range[1])))
        if out > 0:
            return f"saturated the input ({100 * out:.2g} % of the excited ticks)"
    return None
