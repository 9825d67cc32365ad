"""The orchestration of ``tune``: the parts in order, each independent, and the checks
before a run."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from typing import Any

from .. import robustness as rb
from ..control import Controller
from ..errors import CannotFinish, InputError, PlantFailed
from ..session import Session
from .baseline import compare, ziegler_nichols
from .guards import guard_lead, pi_room
from .loop_gain import check_range, loop_gain, tuning_settings
from .margins import loop_robustness, robustness
from .methods import bench
from .results import PARTS, TuningResult
from .runs import SETTLE, SETTLE_2, gain_unit, run_lengthened, run_once
from .seed import Seed, seed_from_relay, seed_relay
from .settings import WARNING, TuningSettings
from .steps import BandUnreachable, gain, integrator_time, lead
from .verdicts import judge, recommend


def pilead(session: Session, st: TuningSettings, result: TuningResult, kp0: float) -> None:
    """Steps 1-3; where step 2 finds the band unreachable, k is lowered and steps 1 and 2
    are redone (``k_retries`` times at most), as an engineer would. Where the robustness
    part is asked for, the PI's loop is measured before step 3: the PI gets room where it
    needs it, and the paper's Lead is checked on the PI-Lead loop predicted from it
    (:mod:`.guards`) before it is run on the axis."""
    k = kp0
    found = result.loop_gain is not None and result.loop_gain.source == "found"
    for attempt in range(st.k_retries + 1):
        result.ti_search, result.Ti = integrator_time(
            session, st, k, _too_high(session, k, found), drive_limits(result),
            _seed(session, result, k))
        try:
            result.gain = gain(session, st, k, result.Ti, result.ti_search.omega,
                               result.loop_gain.slope if result.loop_gain else None)
            break
        except BandUnreachable as exc:
            if attempt == st.k_retries:
                raise BandUnreachable(f"{exc}; still so after lowering k {attempt} times to "
                                      f"{k:.4g} {gain_unit(session)}: give a lower --kp0 or "
                                      "a wider --kp-range") from None
            k /= st.k_backoff
            session.note(f"{exc}: lowering the loop gain k to {k:.4g} {gain_unit(session)} and "
                         "redoing steps 1 and 2 (a loop with more phase margin at k reaches the "
                         "band)", WARNING)
    if result.loop_gain is not None and k != result.loop_gain.value:
        result.loop_gain = dataclasses.replace(result.loop_gain, value=k)
    result.pi = Controller.pi(result.gain.Kp, result.Ti)
    if _measure(session, st, result, "PI"):
        _room(session, st, result)
    result.lead_paper = lead(result.pi.Kp, result.Ti, st)
    session.note(f"step 3, Lead: {result.lead_paper.equation()}")
    measured = result.robustness.get("PI")
    if measured is None:
        result.pi_lead = result.lead_paper
        session.note("step 3: the Lead is not checked against the PI's loop (its margins were "
                     "not measured)", WARNING if rb.MODES[st.robustness] is not None
                     else logging.INFO)
        return
    g = guard_lead(measured.margins, result.pi, result.lead_paper, _dt(session), st)
    result.lead_guard, result.pi_lead = g, g.chosen
    p = g.paper_predicted.to_json()
    session.note(f"step 3: the paper's PI-Lead predicted on the PI's measured loop: "
                 f"{_predicted_text(p)}")
    if g.chosen is None:
        session.note(f"step 3: {g.why}: the PI-Lead is not run on the axis", WARNING)
    elif g.adapted:
        session.note(f"step 3: {g.why}: {g.chosen.equation()}", WARNING)


def drive_limits(result: TuningResult) -> bool:
    """Whether the loop gain search found the drive limiting the user's P step (and sized
    the tuning step down for it): the searches then check a reading near growth 1 on a
    smaller step (:func:`~.ultimate.ultimate_search`)."""
    lg = result.loop_gain
    return lg is not None and lg.x_ref is not None and lg.x_ref != result.settings.x_ref


def _seed(session: Session, result: TuningResult, k: float | None) -> Seed | None:
    """The relay's seed for step 1 at the loop gain ``k`` and for the ZN search (None where
    the relay did not run); noted where it is made."""
    relay = result.relay_seed
    if relay is None:
        return None
    seed = seed_from_relay(relay.Ku, relay.omega, relay.phi, k)
    result.seeds.append(seed)
    return seed


def _relay_ku(result: TuningResult) -> float | None:
    return result.relay_seed.Ku if result.relay_seed is not None else None


def _dt(session: Session) -> float:
    return session.runs[-1].trace.dt


def _predicted_text(p: dict[str, Any]) -> str:
    def f(key: str, unit: str) -> str:
        return f"{p[key]:.3g}{unit}" if p.get(key) is not None else "none"

    return (("stable" if p["stable"] else "NOT stable") + f", PM {f('pm_deg', ' deg')}, "
            f"GM {f('gm_db', ' dB')}, Ms {f('ms', '')}")


def _measure(session: Session, st: TuningSettings, result: TuningResult, name: str) -> bool:
    """The robustness of one loop, measured into ``result.robustness`` where the part is
    asked for; where it cannot be, the reason goes to ``result.unmeasured``."""
    settings = rb.MODES[st.robustness]
    if settings is None:
        return False
    c = result.pi if name == "PI" else result.pi_lead
    try:
        result.robustness[name] = loop_robustness(session, st, settings, name, c)
    except PlantFailed:
        raise
    except CannotFinish as exc:
        result.unmeasured[name] = str(exc)
        session.note(f"robustness of {name}: {exc}", WARNING)
        return False
    return True


def _room(session: Session, st: TuningSettings, result: TuningResult) -> None:
    """Item 3 of issue 21: a PI whose measured GM or Ms breaks the bounds gets a lower Kp
    along the measured M(Kp) branch; the paper's PI and its margins are kept beside it."""
    branch = sorted((kp, r.response.overshoot) for kp, r in result.gain.points
                    if r.response.decays and r.response.settling_time_5 is not None)
    measured = result.robustness["PI"]
    room = pi_room(measured.margins, result.pi, branch, _dt(session), st, gain_unit(session))
    if room is None:
        return
    result.room = room
    if room.Kp is None:
        session.note(f"step 2, room: {room.why}", WARNING)
        return
    session.note(f"step 2, room: {room.why}", WARNING)
    result.pi_paper, result.pi_paper_robustness = result.pi, measured
    result.pi = Controller.pi(room.Kp, result.Ti)
    del result.robustness["PI"]
    run_lengthened(session, st, result.pi, st.x_ref, st.step_duration, "step 2 (room)",
                   settle=True, stop=SETTLE)
    _measure(session, st, result, "PI")


def _too_high(session: Session, k: float, found: bool) -> str:
    """What to do where step 1 diverges even after backing off, for this k: a found k was
    taken from P steps that may have saturated the drive; a given one is the user's."""
    unit = gain_unit(session)
    if found:
        return (f"the loop gain k = {k:.4g} {unit} found from the P steps is too high for a PI "
                f"on this plant: give --kp0 {k / 3:.3g} (a third of it), or a smaller step "
                "(--x-ref nearer the rest position) where the drive saturates on it")
    return (f"the loop gain k = {k:.4g} {unit} is too high for this plant: give a lower --kp0 "
            "(or --kp0 auto to find it)")


def _part(session: Session, result: TuningResult, name: str, fn: Callable[[], Any]) -> bool:
    """Run one part; a part that cannot conclude is recorded, and the others go on. A plant
    that failed (the FMU, not the method) stops them all."""
    result.parts[name] = False
    try:
        fn()
    except PlantFailed:
        raise
    except CannotFinish as exc:
        result.errors[name] = str(exc)
        # INFO: the error that ends the procedure names it; the log keeps it in its place.
        session.note(f"{name} did not finish: {exc}", logging.INFO)
        return False
    result.parts[name] = True
    session.part_finished(name)
    return True


def tune(session: Session, st: TuningSettings, zn: bool = True,
         result: TuningResult | None = None) -> TuningResult:
    """The whole procedure: the loop gain k, steps 1-3, the ZN baseline and the
    comparison. ``result`` is filled step by step, so that a procedure that stops leaves
    what it found. The PI-Lead steps and the ZN baseline are independent: where one cannot
    conclude, the other still runs, and the comparison takes what they gave; the procedure
    then ends with CannotFinish naming the parts that did not finish."""
    check(session, st)
    result = result if result is not None else TuningResult(st)
    seed_relay(session, st, result)
    result.loop_gain = loop_gain(session, st, _relay_ku(result))
    kp0 = result.loop_gain.value
    # The tuning step the loop gain search sized (where the drive limited the user's).
    st = tuning_settings(st, result.loop_gain)
    _part(session, result, "pilead", lambda: pilead(session, st, result, kp0))
    if zn and "zn" in st.methods:
        omega = result.ti_search.omega if result.ti_search else None
        if omega is not None and not omega > 0:
            omega = None

        def zn_part() -> None:
            result.zn, result.pid = ziegler_nichols(session, st, kp0, omega,
                                                    drive_limits(result),
                                                    _seed(session, result, None))

        _part(session, result, "zn", zn_part)
    if result.pi is not None or result.pid is not None:
        _part(session, result, "comparison", lambda: _compare_what_is_there(session, st, result))
    else:
        result.parts["comparison"] = False
    _robustness_part(session, st, result)
    _judge(session, st, result, recommend_one=True)
    _bench(session, st, result)
    # A loop whose margins could not be measured is judged 'not measured', and the exit
    # code follows the verdicts: that is no reason to say the work could not finish.
    _finish(result, but=("robustness",))
    return result


def _judge(session: Session, st: TuningSettings, result: TuningResult,
           recommend_one: bool) -> None:
    """A verdict on every controller there is, and (``tune``) the one recommended."""
    if not session.runs:
        return
    dt, asked = _dt(session), rb.MODES[st.robustness] is not None
    guard = result.lead_guard
    for name, c in (("PI", result.pi), ("PI-Lead", result.pi_lead or result.lead_paper),
                    ("PID", result.pid)):
        if c is None:
            continue
        runs = [r for n, r in result.evaluation if n == name]
        rob = result.robustness.get(name)
        predicted = guard.paper_predicted if name == "PI-Lead" and guard is not None \
            and guard.chosen is None else None
        why = result.unmeasured.get(name) or result.errors.get("comparison")
        result.verdicts[name] = judge(runs, rob.margins.values if rob else None, dt,
                                      asked=asked, unmeasured=why, predicted=predicted,
                                      units=session.setup.units)
        v = result.verdicts[name]
        session.note(f"verdict on the {name}: {v.verdict}: {v.why}",
                     logging.INFO if v.verdict == "ok" else WARNING)
    if recommend_one:
        result.recommended = recommend({n: v for n, v in result.verdicts.items()
                                        if n != "PID"},
                                       guard.adapted if guard is not None else None)
        session.note(f"recommended: {result.recommended.controller or 'none'}: "
                     f"{result.recommended.why}")


def _bench(session: Session, st: TuningSettings, result: TuningResult) -> None:
    """The other methods of ``--baselines`` (:func:`~pilead_fmi.tuning.methods.bench`): each
    that cannot run says why and the others go on; none decides the exit code."""
    if any(m != "zn" for m in st.methods):
        bench(session, st, result)
        session.part_finished("baselines")


def _compare_what_is_there(session: Session, st: TuningSettings, result: TuningResult) -> None:
    if result.pi is not None:
        done = [r.step for r in result.robustness.values()]  # the PI's, measured before
        result.evaluation = compare(session, st, result.pi, result.pi_lead, result.pid, done)
        return
    if "pilead" in result.parts:  # it ran (tune) and did not finish
        session.note("comparison: the ZN-PID alone (the PI-Lead steps did not finish)", WARNING)
    result.evaluation = [("PID", run_once(session, result.pid, st.compare_x_ref,
                                          st.step_duration, "comparison", stop=SETTLE_2))]


def _finish(result: TuningResult, but: tuple[str, ...] = ()) -> None:
    failed = [p for p in PARTS if p in result.parts and not result.parts[p] and p not in but]
    if failed:
        why = "; ".join(result.errors.get(p, f"{p}: not run") for p in failed)
        raise CannotFinish(f"{', '.join(failed)} did not finish: {why}")


def zn_only(session: Session, st: TuningSettings,
            result: TuningResult | None = None) -> TuningResult:
    """The baseline alone (``pilead-fmi zn``), with its step response."""
    check(session, st, press=False)
    result = result if result is not None else TuningResult(st)
    seed_relay(session, st, result)
    result.loop_gain = loop_gain(session, st, _relay_ku(result))
    st = tuning_settings(st, result.loop_gain)

    def zn_part() -> None:
        result.zn, result.pid = ziegler_nichols(session, st, result.loop_gain.value, None,
                                                drive_limits(result),
                                                _seed(session, result, None))

    if _part(session, result, "zn", zn_part):
        _part(session, result, "comparison", lambda: _compare_what_is_there(session, st, result))
    else:
        result.parts["comparison"] = False
    _robustness_part(session, st, result)
    _judge(session, st, result, recommend_one=False)
    _bench(session, st, result)
    _finish(result)
    return result


def check(session: Session, st: TuningSettings, press: bool = True) -> None:
    """What the settings ask of this plant, before its first experiment: every reference
    position inside the travel, the press of Fig. 9 where there is an input for it
    (``press``), the drive's range where the loop gain k is to be found."""
    _check_steps(session, st)
    if press:
        _check_press(session, st)
    check_range(session, st)


def _check_press(session: Session, st: TuningSettings) -> None:
    if st.disturbance_force is not None and session.setup.disturbance is None:
        raise InputError(f"{session.setup.name} has no disturbance input for the press of "
                         "Fig. 9: name it (disturbance), or leave the force out",
                         "disturbance_force")


MIN_STEP_FRACTION = 1e-4
"""The smallest step from the rest position, as a fraction of the travel: below it a step
drowns in a sensor's resolution and noise (an encoder counts 1e-5 to 1e-6 of its
travel), and every experiment ends 'too coarse or noisy to read' without naming why."""


def _check_steps(session: Session, st: TuningSettings) -> None:
    setup, x0 = session.setup, session.setup.x0
    lo, hi = setup.travel or (setup.envelope.y_min, setup.envelope.y_max)
    unit = setup.units.get("output", "m")
    for name, x in (("x_ref", st.x_ref), ("zn_x_ref", st.zn_step),
                    *(("compare_steps", x) for x in st.compare_steps),
                    ("compare_x_ref", st.compare_x_ref)):
        if not lo < x < hi or x == x0:
            raise InputError(f"the reference position {x:g} {unit} lies outside the travel "
                             f"[{lo:.4g}, {hi:.4g}] {unit} or at the rest position {x0:g} "
                             f"{unit}: choose a position inside it (--travel MIN,MAX sets it)",
                             name)
        span = hi - lo
        if math.isfinite(span) and abs(x - x0) < MIN_STEP_FRACTION * span:
            raise InputError(f"the step from the rest position {x0:g} {unit} to {x:g} {unit} "
                             f"is {abs(x - x0):.3g} {unit}, {abs(x - x0) / span:.2g} of the "
                             f"travel: too small to read above a sensor's resolution; give a "
                             f"step of at least {MIN_STEP_FRACTION * span:.3g} {unit}", name)


def _robustness_part(session: Session, st: TuningSettings, result: TuningResult) -> None:
    if rb.MODES[st.robustness] is None:
        return
    if result.pi is None and result.pid is None:
        result.parts["robustness"] = False
        return
    _part(session, result, "robustness", lambda: robustness(session, st, result))
