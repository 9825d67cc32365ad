"""Section 2's loop gain k = Kp_bar: given, or found from P step responses."""

from __future__ import annotations

import math

from ..control import Controller
from ..errors import CannotFinish, InputError
from ..session import PlantSetup, Run, Session
from .results import LoopGain
from .runs import gain_unit, run_lengthened
from .settings import TuningSettings


def loop_gain(session: Session, st: TuningSettings) -> LoopGain:
    """Section 2's loop gain k = Kp_bar, from which steps 1 and 2 and the ZN search start.

    Given (``kp0``, or the plant's own where ``kp0`` is None), or found: P control from
    the gain at which the whole step error asks for ``k_start`` of the input's range, raised
    by ``k_factor`` a run (lowered where the first run already overshoots past the target
    or does not decay: a plant's gain can be anything) until the P step's overshoot
    reaches ``k_overshoot``, then interpolated there in log k, as step 2 does in Kp. The
    overshoot is read past the response's own final value: friction stops a P loop short
    of the reference, and its damping shows in how far it overshoots where it stops.
    """
    setup = session.setup
    given = _given_gain(setup, st)
    if given is not None:
        return LoopGain(float(given), "given")
    check_range(session, st)
    assert setup.u_range is not None
    span = setup.u_range[1] - setup.u_range[0]
    step = abs(st.x_ref - setup.x0)
    k = st.k_start * span / step
    target = st.k_overshoot
    session.note(f"loop gain k (Section 2): P control from k = {k:.4g} (the step error asks for "
                 f"{100 * st.k_start:g} % of the input's range) until the overshoot is "
                 f"{target:g} %")
    points: list[tuple[float, Run]] = []

    def trial(k: float) -> Run:
        if len(points) >= st.max_runs:
            raise CannotFinish(f"loop gain k: no P gain with an overshoot of {target:g} % in "
                               f"{len(points)} runs (last k = {k:.4g}); give --kp0 K")
        run = run_lengthened(session, st, Controller.p(k), st.x_ref, st.step_duration,
                             "loop gain", settle=True)
        points.append((k, run))
        return run

    def below(run: Run) -> bool:
        return run.response.decays and run.response.overshoot_final < target

    run = trial(k)
    if below(run):
        while below(run):
            k *= st.k_factor
            run = trial(k)
        lo, hi = points[-2], points[-1]
    else:
        while not below(run):
            k /= st.k_factor
            run = trial(k)
        lo, hi = points[-1], points[-2]
    # A run past the target that does not decay gives no M to interpolate towards: halve
    # the bracket (in log k) until its upper end decays.
    while not hi[1].response.decays and hi[0] / lo[0] > 1 + st.refine:
        mid = math.sqrt(lo[0] * hi[0])
        run = trial(mid)
        if below(run):
            lo = (mid, run)
        else:
            hi = (mid, run)
    (k1, r1), (k2, r2) = lo, hi
    m1, m2 = r1.response.overshoot_final, r2.response.overshoot_final
    if r2.response.decays and m2 > m1:
        f = (target - m1) / (m2 - m1)
        k = math.exp(math.log(k1) + f * (math.log(k2) - math.log(k1)))
    else:
        k = k1
    unit = gain_unit(session)
    session.note(f"loop gain k: P overshoot {m1:.1f} % at {k1:.4g}, {m2:.1f} % at {k2:.4g} "
                 f"{unit}: k = Kp_bar = {k:.4g} {unit}")
    return LoopGain(k, "found", [r for _, r in points])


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
