"""Section 2's loop gain k = Kp_bar: given, or found from P step responses."""

from __future__ import annotations

import dataclasses
import math

from ..control import Controller
from ..errors import CannotFinish, InputError
from ..session import PlantSetup, Run, Session
from .results import LoopGain
from .runs import SETTLE_REST, gain_unit, not_a_number, run_lengthened
from .settings import WARNING, TuningSettings


def loop_gain(session: Session, st: TuningSettings, ku: float | None = None) -> LoopGain:
    """Section 2's loop gain k = Kp_bar, from which steps 1 and 2 and the ZN search start.

    Given (``kp0``, or the plant's own where ``kp0`` is None), or found: P control from
    the gain at which the whole step error asks for ``k_start`` of the input's range, raised
    by ``k_factor`` a run (lowered where the first run already overshoots past the target
    or does not decay: a plant's gain can be anything) until the P step's overshoot
    reaches ``k_overshoot``, then interpolated there in log k, as step 2 does in Kp. The
    overshoot is read past the response's own final value: friction stops a P loop short
    of the reference, and its damping shows in how far it overshoots where it stops.

    A drive that saturates changes the rule's reading: a clipped or slewing P step
    overshoots less than the linear loop would, and the search would raise k up to the
    ultimate gain. So

    - the overshoot is read only on runs that stay in the drive's linear range: a run that
      commands u beyond the declared range for more than ``k_saturation`` of its ticks is
      repeated with half the step (``k_step_halvings`` times at most); and once k is found,
      the same P loop on half the step tells a drive that clips inside its declared range
      (or slews): a linear loop's rise time does not depend on the step, a limited drive's
      larger step rises slower (by more than ``k_linearity``), and the search is redone on
      the half step. The tuning step used is the result's ``x_ref``;
    - a sustained oscillation (a run that neither decays nor hunts) above a decaying run
      ends the search: k has reached the P loop's ultimate gain, whatever the overshoot
      said, and is taken ``k_ultimate_ratio`` below that run's gain (a gain margin of
      20 log10 3 = 9.5 dB at the default).

    ``ku``, the relay's ultimate gain where it seeded the session (:mod:`.seed`), bounds the
    search: it starts no higher than ``ku / k_ultimate_ratio`` (:func:`seeded_start`) and
    raises k no further than ``ku`` until a run there has decayed (the overshoot rule
    still decides k).
    """
    setup = session.setup
    given = _given_gain(setup, st)
    if given is not None:
        return LoopGain(float(given), "given", x_ref=st.x_ref)
    check_range(session, st)
    assert setup.u_range is not None
    span = setup.u_range[1] - setup.u_range[0]
    step = abs(st.x_ref - setup.x0)
    k = st.k_start * span / step
    if ku is not None:
        k0, k = k, seeded_start(ku, k, st)
        session.note(f"loop gain k: the relay's Ku = {ku:.4g} {gain_unit(session)} places the "
                     f"search: it starts at {k:.4g} {gain_unit(session)}, " + (
                         f"Ku / {st.k_ultimate_ratio:g}" if k0 >= k else
                         f"between Ku / {st.k_ultimate_ratio:g} = "
                         f"{ku / st.k_ultimate_ratio:.4g} and the unseeded start {k0:.4g} "
                         "(their geometric mean)"))
    session.note(f"loop gain k (Section 2): P control from k = {k:.4g}" + (
        "" if ku is not None else f" (the step error asks for {100 * st.k_start:g} % of the "
        "input's range)") + f" until the overshoot is {st.k_overshoot:g} %")
    runs: list[Run] = []
    x_ref = st.x_ref
    for _ in range(st.k_step_halvings + 1):
        found = _search(session, st, k, x_ref, runs, ku)
        if found.reason is not None:  # the ultimate gain ended it: no linearity to check
            return found
        why = _nonlinear(session, st, found, runs)
        if why is None:
            return found
        k, x_ref = found.value, halved(setup.x0, found.x_ref)
        if len([r for r in runs if r.experiment.step.startswith("loop gain")]) >= st.max_runs:
            break
        session.note(f"loop gain k: {why}: the drive limits this step; the search is redone on "
                     f"half the step, to {x_ref:.4g} {_unit(session)}", WARNING)
    raise CannotFinish(f"loop gain k: the drive still limits the P step to {x_ref:.4g} "
                       f"{_unit(session)} after halving it {st.k_step_halvings} times: give a "
                       f"smaller step (--x-ref nearer the rest position {setup.x0:g} "
                       f"{_unit(session)}) or the loop gain (--kp0 K)")


def seeded_start(ku: float, unseeded: float, st: TuningSettings) -> float:
    """The loop gain search's first gain where the relay measured the P loop's ultimate
    gain Ku: where the P step overshoots ``k_overshoot`` (10 %) lies at about
    Ku / ``k_ultimate_ratio`` on an integrator with dead time (a phase margin of 60 deg at
    a third of the ultimate frequency), and any distance below it where a lag dominates
    (an integrator with lag T and a small delay tau: k / Ku ~ 0.7 tau / T); one point of
    the Nyquist curve does not say which. Ku / ``k_ultimate_ratio`` where the unseeded start
    (the step error asks ``k_start`` of the input's range, the low end) lies above it; else
    their geometric mean, from which either end is half as many ``k_factor`` steps away (the
    DC servo of docs/own-fmu.md: k = Ku / 15, five steps below Ku / 3, one above the
    unseeded start, and one below the mean). Never lower than the unseeded start: a P step
    at a low gain on friction creeps before it comes to rest (the P steps are decided at
    rest, :data:`~.runs.SETTLE_REST`)."""
    top = ku / st.k_ultimate_ratio
    return top if unseeded >= top else math.sqrt(top * unseeded)


def _unit(session: Session) -> str:
    return session.setup.units.get("output", "m")


def halved(x0: float, x_ref: float) -> float:
    """The reference position half as far from the rest position."""
    return x0 + 0.5 * (x_ref - x0)


def _saturated(run: Run, st: TuningSettings) -> bool:
    """u beyond the declared range for more than ``k_saturation`` of the ticks."""
    sat = run.response.sat_fraction
    return sat is not None and sat > st.k_saturation


def _search(session: Session, st: TuningSettings, k: float, x_ref: float,
            runs: list[Run], ku: float | None = None) -> LoopGain:
    """The search for k on the step to ``x_ref`` (halved where the declared range saturates),
    from ``k``; ``runs`` collects every run."""
    setup = session.setup
    target = st.k_overshoot
    unit = gain_unit(session)
    points: list[tuple[float, Run]] = []
    halvings = 0

    def trial(k: float) -> Run:
        nonlocal x_ref, halvings
        while True:
            if len(runs) >= st.max_runs:
                raise CannotFinish(f"loop gain k: no P gain with an overshoot of {target:g} % "
                                   f"in {len(runs)} runs (last k = {k:.4g} {unit}); give "
                                   "--kp0 K")
            run = run_lengthened(session, st, Controller.p(k), x_ref, st.step_duration,
                                 "loop gain", settle=True, stop=SETTLE_REST)
            runs.append(run)
            _not_a_number_yet(st, runs, k, unit)
            if not _saturated(run, st) or halvings >= st.k_step_halvings:
                points.append((k, run))
                return run
            halvings += 1
            sat = run.response.sat_fraction or 0.0
            x_ref = halved(setup.x0, x_ref)
            points.clear()  # the runs on the larger step read another loop
            session.note(f"loop gain k: the P step at k = {k:.4g} {unit} commands u beyond the "
                         f"drive's range for {100 * sat:.3g} % of its ticks: its overshoot is "
                         f"the drive's, not the loop's; halving the step to {x_ref:.4g} "
                         f"{_unit(session)}", WARNING)

    def below(run: Run) -> bool:
        return run.response.decays and not _saturated(run, st) and \
            run.response.overshoot_final < target

    def sustained(run: Run) -> bool:
        return not run.response.decays

    while True:
        # A halving of the step (in trial) starts the bracket anew from the gain it came at.
        before = halvings
        run = trial(k)
        if below(run):
            while below(run) and halvings == before:
                # No run past the relay's Ku until one at it has decayed.
                k = k * st.k_factor if ku is None or k >= ku else min(k * st.k_factor, ku)
                run = trial(k)
        else:
            while not below(run) and halvings == before:
                k /= st.k_factor
                run = trial(k)
        if halvings == before and len(points) >= 2:
            break
    lo, hi = (points[-2], points[-1]) if points[-2][0] < points[-1][0] else \
        (points[-1], points[-2])
    if sustained(hi[1]):
        # Past the P loop's ultimate gain Ku (it lies between lo and hi): k keeps a gain
        # margin below it, whatever the overshoot of the runs below said.
        k = hi[0] / st.k_ultimate_ratio
        why = (f"the P loop oscillates permanently at k = {hi[0]:.4g} {unit} "
               f"({hi[1].response.verdict}) while it decays at {lo[0]:.4g} {unit} "
               f"(overshoot {lo[1].response.overshoot_final:.1f} %): its ultimate gain lies "
               f"between them, and k = {hi[0]:.4g} / {st.k_ultimate_ratio:g} = {k:.4g} {unit} "
               f"keeps a gain margin of at least {20 * math.log10(st.k_ultimate_ratio):.3g} dB")
        session.note(f"loop gain k: {why}", WARNING)
        return LoopGain(k, "found", list(runs), x_ref, why)
    if _saturated(hi[1], st):
        sat = hi[1].response.sat_fraction or 0.0
        raise CannotFinish(f"loop gain k: the P step to {x_ref:.4g} {_unit(session)} at k = "
                           f"{hi[0]:.4g} {unit} still commands u beyond the drive's range for "
                           f"{100 * sat:.3g} % of its ticks after halving the step "
                           f"{halvings} times: give a smaller step (--x-ref nearer the rest "
                           f"position {setup.x0:g} {_unit(session)}) or the loop gain (--kp0 K)")
    (k1, r1), (k2, r2) = lo, hi
    m1, m2 = r1.response.overshoot_final, r2.response.overshoot_final
    slope = None
    if m2 > m1:
        f = min(max((target - m1) / (m2 - m1), 0.0), 1.0)
        k = math.exp(math.log(k1) + f * (math.log(k2) - math.log(k1)))
        slope = _slope(r1, r2, st)
    else:
        k = k1
    session.note(f"loop gain k: P overshoot {m1:.1f} % at {k1:.4g}, {m2:.1f} % at {k2:.4g} "
                 f"{unit}: k = Kp_bar = {k:.4g} {unit}")
    return LoopGain(k, "found", list(runs), x_ref, slope=slope)


def _slope(r1: Run, r2: Run, st: TuningSettings) -> float | None:
    """dM / d ln k between the bracket's P steps, M the overshoot past the reference as step
    2 reads it (the PI's integral brings its step there); None where the lower step
    overshoots less than a quarter of ``k_overshoot``: M(k) rises from a floor of 0 (a
    damped loop does not overshoot), and a chord from near it says little of the slope
    above, nor does a pair of steps that friction stopped short (M does not rise)."""
    m1, m2 = r1.response.overshoot, r2.response.overshoot
    k1, k2 = r1.experiment.controller.Kp, r2.experiment.controller.Kp
    if m1 < 0.25 * st.k_overshoot or m2 <= m1 or k2 <= k1:
        return None
    return (m2 - m1) / math.log(k2 / k1)


def _not_a_number_yet(st: TuningSettings, runs: list[Run], k: float, unit: str) -> None:
    """Raise where every run of the search so far is NaN, past ``backoffs`` of them as the
    searches for an ultimate point do: the search would lower k to its last run and then
    blame the gain."""
    if len(runs) > st.backoffs:
        not_a_number("loop gain k", "k", k, unit, runs)


def _nonlinear(session: Session, st: TuningSettings, found: LoopGain,
               runs: list[Run]) -> str | None:
    """Why the P loop at the found k is not linear on its step (None where it is): the
    same loop on half the step rises faster by more than ``k_linearity``, as a drive that
    clips or slews makes it (friction does the opposite: a smaller step is slower)."""
    setup = session.setup
    # The P step of the search at the least gain from k up (the bracket's upper end): a
    # drive that clips or slews at k does so at a higher gain too, which commands more
    # input on the same step; so its half step tells as much as a new pair at k would.
    above = [r for r in runs if r.experiment.x_ref == found.x_ref and r.experiment.controller.Kp
             >= found.value and r.response.decays and not _saturated(r, st)]
    full = min(above, key=lambda r: r.experiment.controller.Kp, default=None)
    if full is None:
        full = run_lengthened(session, st, Controller.p(found.value), found.x_ref,
                              st.step_duration, "loop gain (linearity)", settle=True,
                              stop=SETTLE_REST)
        runs.append(full)
    kp = full.experiment.controller.Kp
    half = run_lengthened(session, st, Controller.p(kp), halved(setup.x0, found.x_ref),
                          st.step_duration, "loop gain (linearity)", settle=True, stop=SETTLE_REST)
    runs.append(half)
    t_full, t_half = full.response.rise_time, half.response.rise_time
    if not (t_full and t_half) or not half.response.decays:
        return None
    if t_full > (1 + st.k_linearity) * t_half:
        return (f"the P loop at k = {kp:.4g} {gain_unit(session)} rises in "
                f"{t_full:.3g} s on the step to {found.x_ref:.4g} {_unit(session)}, in "
                f"{t_half:.3g} s on half of it (a linear loop's rise time does not depend on "
                "the step)")
    return None


def _given_gain(setup: PlantSetup, st: TuningSettings) -> float | None:
    """The loop gain k as given (kp0, else the built-in plant's own), None where it is to
    be found ("auto", or a plant that has none)."""
    if st.kp0 == "auto":
        return None
    return st.kp0 if st.kp0 is not None else setup.kp0


def check_range(session: Session, st: TuningSettings) -> None:
    setup = session.setup
    if _given_gain(setup, st) is None and setup.u_range is None:
        raise InputError(f"{setup.name} declares no range for its input, which finding the "
                         "loop gain k needs: give the drive's limits LO, HI (or give kp0)",
                         "u_range")


def tuning_settings(st: TuningSettings, lg: LoopGain) -> TuningSettings:
    """The settings steps 1 and 2 and the ZN search run with: the tuning step the loop gain
    search sized (``lg.x_ref``) where it halved the user's."""
    if lg.x_ref is None or lg.x_ref == st.x_ref:
        return st
    return dataclasses.replace(st, x_ref=lg.x_ref)
