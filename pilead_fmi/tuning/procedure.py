"""The orchestration of ``tune``: the parts in order, each independent, and the checks
before a run."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from typing import Any

from .. import robustness as rb
from ..control import Controller
from ..errors import CannotFinish, InputError, PlantFailed
from ..session import Session
from .baseline import compare, ziegler_nichols
from .loop_gain import check_range, loop_gain
from .margins import robustness
from .results import PARTS, TuningResult
from .runs import gain_unit, run_once
from .settings import WARNING, TuningSettings
from .steps import BandUnreachable, gain, integrator_time, lead


def pilead(session: Session, st: TuningSettings, result: TuningResult, kp0: float) -> None:
    """Steps 1-3; where step 2 finds the band unreachable, k is lowered and steps 1 and 2
    are redone (``k_retries`` times at most), as an engineer would."""
    k = kp0
    for attempt in range(st.k_retries + 1):
        result.ti_search, result.Ti = integrator_time(session, st, k)
        try:
            result.gain = gain(session, st, k, result.Ti, result.ti_search.omega)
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
    result.pi_lead = lead(result.gain.Kp, result.Ti, st)
    session.note(f"step 3, Lead: {result.pi_lead.equation()}")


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
    result.loop_gain = loop_gain(session, st)
    kp0 = result.loop_gain.value
    _part(session, result, "pilead", lambda: pilead(session, st, result, kp0))
    if zn:
        omega = result.ti_search.omega if result.ti_search else None
        if omega is not None and not omega > 0:
            omega = None

        def zn_part() -> None:
            result.zn, result.pid = ziegler_nichols(session, st, kp0, omega)

        _part(session, result, "zn", zn_part)
    if result.pi_lead is not None or result.pid is not None:
        _part(session, result, "comparison", lambda: _compare_what_is_there(session, st, result))
    else:
        result.parts["comparison"] = False
    _robustness_part(session, st, result)
    _finish(result)
    return result


def _compare_what_is_there(session: Session, st: TuningSettings, result: TuningResult) -> None:
    if result.pi_lead is not None:
        result.evaluation = compare(session, st, result.pi, result.pi_lead, result.pid)
        return
    if "pilead" in result.parts:  # it ran (tune) and did not finish
        session.note("comparison: the ZN-PID alone (the PI-Lead steps did not finish)", WARNING)
    result.evaluation = [("PID", run_once(session, result.pid, st.compare_x_ref,
                                          st.step_duration, "comparison"))]


def _finish(result: TuningResult) -> None:
    failed = [p for p in PARTS if p in result.parts and not result.parts[p]]
    if failed:
        why = "; ".join(result.errors.get(p, f"{p}: not run") for p in failed)
        raise CannotFinish(f"{', '.join(failed)} did not finish: {why}")


def zn_only(session: Session, st: TuningSettings,
            result: TuningResult | None = None) -> TuningResult:
    """The baseline alone (``pilead-fmi zn``), with its step response."""
    check(session, st, press=False)
    result = result if result is not None else TuningResult(st)
    result.loop_gain = loop_gain(session, st)

    def zn_part() -> None:
        result.zn, result.pid = ziegler_nichols(session, st, result.loop_gain.value, None)

    if _part(session, result, "zn", zn_part):
        _part(session, result, "comparison", lambda: _compare_what_is_there(session, st, result))
    else:
        result.parts["comparison"] = False
    _robustness_part(session, st, result)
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


def _robustness_part(session: Session, st: TuningSettings, result: TuningResult) -> None:
    if rb.MODES[st.robustness] is None:
        return
    if result.pi is None and result.pid is None:
        result.parts["robustness"] = False
        return
    _part(session, result, "robustness", lambda: robustness(session, st, result))
