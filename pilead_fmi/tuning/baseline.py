"""The Ziegler-Nichols ultimate-sensitivity PID (Section 4, eq. 4.3) and the comparison
of the controllers."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

from ..control import Controller
from ..loop import Experiment, Pulse
from ..session import Run, Session
from .results import Ultimate
from .runs import PRESS, SETTLE_2, gain_unit, run_once
from .seed import SEED_FRACTION, Seed
from .settings import WARNING, TuningSettings
from .ultimate import NO_LAG, SampledOnly, ultimate_search

PID_FILTER_NYQUIST = 0.4
"""The PID's Butterworth may sit at most at this fraction of the loop's Nyquist frequency
(the paper's 1 kHz at 10 kHz is 0.2 of it); beyond, it moves down to it."""


def ziegler_nichols(session: Session, st: TuningSettings, kp0: float,
                    omega: float | None, drive_limits: bool = False,
                    seed: Seed | None = None) -> tuple[Ultimate, Controller]:
    """The baseline (Section 4): raise a P gain to the ultimate Ku, read Tu; PID with
    Kp = 0.6 Ku, Ti = 0.5 Tu, Td = 0.125 Tu and a Butterworth F(s), eq. (4.3). No
    anti-windup, as in the paper: the derivative kick saturates the amplifier. ``seed``
    (the relay's, :mod:`.seed`) places the first gain near the relay's Ku where that lies
    above ``kp0``; the search still brackets and refines Ku itself."""
    start, backoff, blind = kp0, 2.0, None
    if seed is not None and seed.zn_start() > kp0:
        blind = (kp0, omega)
        start, omega, backoff = seed.zn_start(), seed.omega, SEED_FRACTION ** -2
    session.note(f"Ziegler-Nichols: P control from Kp = {start:.4g} up"
                 + (" (the relay's seed)" if start != kp0 else ""))
    unit = gain_unit(session)
    ult = ultimate_search(session, st, start, st.zn_factor, Controller.p, st.zn_step,
                          "Ziegler-Nichols", "Kp", unit, first_omega=omega,
                          drive_limits=drive_limits, sampled=_sampled_kp(unit),
                          backoff=backoff, blind=blind)
    Tu = 2 * math.pi / ult.omega
    filter_hz = st.pid_filter_hz
    dt = ult.runs[-1].trace.dt
    if filter_hz > PID_FILTER_NYQUIST * 0.5 / dt:  # a coarser loop (--dt) than the paper's
        filter_hz = PID_FILTER_NYQUIST * 0.5 / dt
        session.note(f"Ziegler-Nichols: the {st.pid_filter_hz:g} Hz filter lies too close to "
                     f"the Nyquist frequency of the {dt:g} s loop; F(s) at {filter_hz:g} Hz",
                     WARNING)
    pid = Controller.pid(0.6 * ult.value, 0.5 * Tu, 0.125 * Tu, st.pid_filter_order,
                         filter_hz)
    session.note(f"Ziegler-Nichols: Ku = {ult.value:.4g} {unit}, Tu = {Tu:.4g} s: "
                 f"{pid.equation()}")
    return ult, pid


SAMPLED_NYQUIST = 0.5
"""A P loop whose ultimate oscillation lies above this fraction of the Nyquist frequency
pi/dt oscillates by the tick's delay alone: a pure integrator K/s under P control with a
one-tick delay goes unstable at Kp = 2/(K dt), at the Nyquist frequency itself, while a
plant with a lag of its own (tau) oscillates near 1/sqrt(tau dt), far below it."""


def _sampled_kp(unit: str) -> SampledOnly:
    def why(kp: float, omega: float, dt: float) -> str | None:
        if omega < SAMPLED_NYQUIST * math.pi / dt:
            return None
        return (f"the P loop decays at every Kp up to {kp:.4g} {unit}, where only the "
                f"sampling makes it oscillate (at {omega:.4g} rad/s, "
                f"{omega * dt / math.pi:.2g} x the Nyquist frequency of the {dt:g} s "
                f"loop): {NO_LAG}")
    return why


def compare(session: Session, st: TuningSettings, pi: Controller, pi_lead: Controller | None,
            pid: Controller | None, done: Sequence[Run] = ()) -> list[tuple[str, Run]]:
    """Section 4: PI against PI-Lead at each step (Fig. 8) and under the disturbance (Fig. 9),
    PI-Lead against ZN-PID (Fig. 10); the PI alone where no PI-Lead is to be run (its guard
    found none that keeps the bounds). A step run already in ``done`` (the PI's step that
    its robustness was designed from: the same experiment) is taken, not run again."""
    out: list[tuple[str, Run]] = []
    pair = [(n, c) for n, c in (("PI", pi), ("PI-Lead", pi_lead)) if c is not None]
    session.note("comparison: PI against PI-Lead, then ZN-PID" if pi_lead is not None else
                 "comparison: the PI (no PI-Lead to run), then ZN-PID")
    for x in st.compare_steps:
        for name, c in pair:
            out.append((name, _step(session, st, c, x, done)))
    setup = session.setup
    force = st.disturbance_force
    if force is None and setup.weight is not None:
        force = -0.5 * setup.weight
    if force:
        start = press_time(session, st, out)
        press = Pulse(start, st.disturbance_hold, st.disturbance_ramp, force)
        recovery = st.disturbance_duration - (st.disturbance_start + 2 * st.disturbance_ramp
                                              + st.disturbance_hold)
        duration = round(press.end + recovery, 4)
        for name, c in pair:
            out.append((name, run_once(session, c, st.compare_x_ref, duration,
                                          "disturbance", press, stop=PRESS)))
    elif setup.disturbance is None:
        session.note(f"comparison: no disturbance run: {setup.name} has no disturbance input "
                     "(name it with --disturbance NAME; disturbance in a matrix)", WARNING)
    else:
        session.note(f"comparison: no disturbance run: {setup.name} does not say what the "
                     f"moving part weighs, and the press of Fig. 9 is half of it: give the "
                     f"force on {setup.disturbance!r} (--disturbance-force N; "
                     "settings.disturbance_force in a matrix)", WARNING)
    if pid is not None:
        if pi_lead is not None and st.compare_x_ref not in st.compare_steps:
            out.append(("PI-Lead", run_once(session, pi_lead, st.compare_x_ref,
                                            st.step_duration, "comparison", stop=SETTLE_2)))
        out.append(("PID", run_once(session, pid, st.compare_x_ref, st.step_duration,
                                    "comparison", stop=SETTLE_2)))
    return out


def _step(session: Session, st: TuningSettings, c: Controller, x_ref: float,
          done: Sequence[Run]) -> Run:
    """The comparison's step of ``c`` to ``x_ref``: a run of ``done`` that is that very
    experiment (but for its label), else a new run."""
    setup = session.setup
    want = Experiment(c, x_ref, st.step_duration, x0=setup.x0, u_ff=setup.u_ff,
                      step="comparison", stop=SETTLE_2)
    same = next((r for r in done if dataclasses.replace(r.experiment, step="comparison")
                 == want), None)
    if same is not None:
        session.note(f"comparison: the step of run {same.index} ({same.experiment.step}) is "
                     "this one: taken, not run again")
        return same
    return run_once(session, c, x_ref, st.step_duration, "comparison", stop=SETTLE_2)


PRESS_MARGIN = 0.2
"""The press comes at least this long (s) after both step responses have settled in the
2 % band, as the paper's engineer waits before pressing the cartridge down."""


def press_time(session: Session, st: TuningSettings, steps: list[tuple[str, Run]]) -> float:
    """When to press: ``disturbance_start``, or later where the responses at that reference
    settle later (both controllers are pressed at the same time, for a fair comparison)."""
    settled = [r.experiment.step_time + r.response.settling_time_2 for _, r in steps
               if r.experiment.x_ref == st.compare_x_ref
               and r.response.settling_time_2 is not None]
    unsettled = [n for n, r in steps if r.experiment.x_ref == st.compare_x_ref
                 and r.response.settling_time_2 is None]
    if unsettled:
        session.note(f"comparison: {', '.join(unsettled)} did not settle in the 2 % band at "
                     f"{st.compare_x_ref:g} {session.setup.units.get('output', 'm')}; the press "
                     f"comes at {st.disturbance_start:g} s",
                     WARNING)
        return st.disturbance_start
    start = max([st.disturbance_start] + [math.ceil(10 * (t + PRESS_MARGIN)) / 10
                                           for t in settled])
    if start > st.disturbance_start:
        session.note(f"comparison: the responses settle late; the press comes at {start:g} s")
    return start
