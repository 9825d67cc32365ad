"""The search for an ultimate point (a permanent oscillation), shared by step 1 (in 1/Ti)
and the Ziegler-Nichols baseline (in Kp)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

from ..analysis import AnalysisSettings
from ..control import Controller
from ..decided import NEAR
from ..errors import CannotFinish
from ..session import Run, Session
from .loop_gain import halved
from .results import Ultimate
from .runs import duration_for, not_a_number, oscillation_stop, run_lengthened
from .settings import WARNING, TuningSettings

SampledOnly = Callable[[float, float, float], "str | None"]
"""(value, omega, dt) -> why the ultimate point is the loop's sampling's, not the plant's."""

NO_LAG = ("the plant has no lag or dead time of its own (it acts as a pure integrator), so "
          "its loop has no ultimate point for the method to read; check that the FMU's "
          "output is the axis position behind its drive and sensor (their lag), or tune "
          "such a plant by its bandwidth: P control, Kp = the crossover you want divided by "
          "the plant's gain")
"""The cause and the fix where an ultimate point is the sampling's only."""


def unstable(run: Run, analysis: AnalysisSettings,
             runs: Sequence[tuple[float, Run]] = (), value: float | None = None,
             limited: bool = False) -> bool:
    """Past the ultimate point: growing (a fitted growth per cycle of 1 or more, or a run
    the envelope stopped), or the saturated loop's limit cycle, whose amplitude the input's
    range holds at growth 1 (within the limit-cycle tolerance) whatever the gain, or one
    the analysis read as ``saturated`` (its envelope stopped at the drive's level).

    ``runs`` (the search's other runs, by ``value``) tell a limit cycle from a linear loop
    whose u merely passes a range the plant does not enforce: where a run at a higher value
    grows clearly (past the tolerance), the loop is still linear at these amplitudes, and
    this run's growth must reach 1 itself (a growth read on an envelope the drive stopped
    is no such evidence). ``limited``: the search has met the drive's limit cycle (a run
    read ``saturated``), so a growth within the tolerance of 1 is that limit cycle too,
    where u shows nothing of it (a drive that clips inside its declared range).
    """
    r = run.response
    # A windup swing (no limit cycle) whose oscillation dies out is not past the point,
    # though a run ended once its growth was known has not yet settled.
    dying = r.verdict == "saturated" and not r.limit_cycle and r.growth is not None and \
        r.growth < analysis.permanent_band[0]
    if r.verdict in ("diverging", "aborted") or (r.verdict == "saturated"
                                                 and not r.settled_saturated and not dying):
        # saturated: where the search could not make the reading linear on a smaller step
        # (ultimate_search), the drive's limit cycle is taken as past the point; a windup
        # swing the step settled from (or dies out) is not.
        return True
    if r.verdict != "permanent" or r.growth is None:
        return False
    tol = analysis.limit_cycle_tolerance
    held = (r.limit_cycle or limited) and (value is None or not any(
        v > value and o.response.growth is not None and o.response.growth > 1.0 + tol
        and not o.response.limit_cycle
        and o.response.verdict in ("permanent", "diverging", "aborted") for v, o in runs))
    return r.growth >= (1.0 - tol if held else 1.0)


def _same(a, b, st: TuningSettings) -> bool:
    """Two readings of one loop on a step and its half agree, as a linear loop's do: the
    same overshoot (within a percent of the step) and growth (within the limit-cycle
    tolerance)."""
    tol = st.analysis.limit_cycle_tolerance
    if a.growth is None or b.growth is None:
        return False
    return abs(a.overshoot - b.overshoot) <= 1.0 and abs(a.growth / b.growth - 1.0) <= tol


def _drive_limited(r) -> bool:
    """A reading the drive shaped: ``saturated``, or a limit cycle during which u leaves
    the drive's range. Its amplitude is the drive's, and a drive that slews or clips can
    hold one well below the linear loop's ultimate point."""
    return r.verdict == "saturated" or (r.verdict == "permanent" and r.limit_cycle)


def _crossing(runs: list[tuple[float, Run]], lo: float, hi: float,
              analysis: AnalysisSettings, limited: bool = False) -> tuple[float, float]:
    """Where the fitted growth per cycle crosses 1, and the oscillation frequency there.

    Log growth is interpolated linearly in log value between the nearest run below the
    ultimate point and the nearest past it that both read a growth (extrapolated from the
    two nearest below it when no run past it did, e.g. where the envelope stopped them),
    and kept inside the final bracket [lo, hi]. A limit cycle past the point reads growth
    1 too: its crossing is the bracket's upper end, where the limit cycle began.
    """
    tol = analysis.limit_cycle_tolerance

    def usable(r: Run) -> bool:
        g = r.response.growth
        # A saturated run's growth is the drive's, not the linear loop's; so is a growth
        # within the tolerance of 1 where the search met the drive's limit cycle.
        held = limited and r.response.verdict == "permanent" and g is not None and \
            abs(g - 1.0) <= tol
        return _usable(r) and not held

    below = sorted(((v, r) for v, r in runs if v <= lo and usable(r)
                    and not unstable(r, analysis, runs, v, limited)), key=lambda p: p[0])
    above = sorted(((v, r) for v, r in runs if v >= hi and usable(r)
                    and unstable(r, analysis, runs, v, limited)), key=lambda p: p[0])
    pair = None
    if below and above:
        pair = below[-1], above[0]
    elif len(below) >= 2:
        pair = below[-2], below[-1]
    if pair is None:
        ref = next((r for v, r in runs if v == hi), None) or next(r for v, r in runs if v == lo)
        return hi, ref.response.omega_osc
    (a, ra), (b, rb) = pair
    ga, gb = math.log(ra.response.growth), math.log(rb.response.growth)
    if gb <= ga:
        return (hi, rb.response.omega_osc) if above else (hi, ra.response.omega_osc)
    f = -ga / (gb - ga)
    value = math.exp(math.log(a) + f * (math.log(b) - math.log(a)))
    value = min(max(value, lo), hi)
    f = (math.log(value) - math.log(a)) / (math.log(b) - math.log(a))
    wa, wb = ra.response.omega_osc, rb.response.omega_osc
    omega = math.exp(math.log(wa) + f * (math.log(wb) - math.log(wa)))
    return value, omega


SECANT_MARGIN = 0.5
"""Before growth 1 is bracketed, the next run aims this fraction of ``refine`` past the
crossing the secant predicts, so that a good prediction brackets it at once."""

SECANT_REACH = 3
"""The secant's step from the highest decaying run, before a bracket: at most this many
``factor`` steps at once (a curved log growth overshoots from far), and at most twice the
spacing of the two runs it comes from (at least one ``factor`` step)."""

NEAR_FRACTION = 2.0
"""A search ends where a run lies within ``refine`` / this of the crossing its neighbours'
secant predicts (the crossing is then interpolated from there). That run reads growth
within a per cent or so of 1, finely (:class:`~pilead_fmi.decided.Stop`'s ``near``), and
the interpolation from it to the bracket's other end weighs that end by a few per cent:
on the linear family the ultimate points read within 0.02 % of the exact loop's at a
half per cent as at a quarter, one run fewer where the regula falsi lands just outside
a quarter (plant 5: step 1 in three runs, not four)."""

SECANT_SPAN = 50.0
"""The secant is used at most this many times the spacing of its two runs away from them."""

SAFEGUARD = 0.1
"""Inside a bracket the secant's value keeps this fraction of its width (in log value) from
either end; beyond, the bracket is bisected."""


SLOPE_LEAST = 1.2
"""d ln g / d ln(1/Ti) past step 1's ultimate point, below any seen: the growth per cycle
g rises with 1/Ti with slopes of 1.4 to 2.3 in log-log on the linear family's plants (T /
tau 0.3 to 12), the least far past the point. A seeded first run that grows backs off
along it (``slope`` of :func:`ultimate_search`), to below the point and near it (a smaller
slope backs off further), where a back-off by a fixed factor lands far below it (a third
on plant 0) or, from a run far past it, past it again and leaves the seed (plant 6)."""


def _usable(run: Run) -> bool:
    """A run whose growth per cycle and frequency the secant may use (a limit cycle past
    the point, held at growth 1 by the input's range, is no use: the bracket's regula falsi
    asks growth past 1 of its upper end)."""
    r = run.response
    return r.growth is not None and r.growth > 0 and r.omega_osc > 0 and \
        r.verdict not in ("hunting", "saturated")


def _secant(a: tuple[float, Run], b: tuple[float, Run]) -> float | None:
    """Where log growth, linear in log value through the runs a and b, crosses 0."""
    (va, ra), (vb, rb) = a, b
    ga, gb = math.log(ra.response.growth), math.log(rb.response.growth)
    if va == vb or (gb - ga) / (math.log(vb) - math.log(va)) <= 0:
        return None
    f = -ga / (gb - ga)
    if not -SECANT_SPAN <= f <= SECANT_SPAN:  # two runs of nearly one growth say nothing
        return None
    return math.exp(math.log(va) + f * (math.log(vb) - math.log(va)))


def _next_value(runs: list[tuple[float, Run]], lo: tuple[float, Run],
                hi: tuple[float, Run] | None, st: TuningSettings, factor: float,
                analysis: AnalysisSettings, limited: bool = False) -> tuple[float, bool]:
    """The next value to run, and whether the crossing of growth 1 is known to the search's
    precision already (``refine``: the bracket that narrow, or a run within a quarter of it
    of the crossing its neighbours' secant predicts, ``NEAR_FRACTION``).

    Growth per cycle is a smooth function of the parameter: its log is interpolated
    (regula falsi between the bracket's ends where both read a growth, else the secant of
    the two highest decaying runs), safeguarded by the bracket; bisection where the secant
    says nothing; ``factor`` steps while fewer than two runs read a growth (two at once
    after a run with no turning point at all).
    """
    below = sorted(((v, r) for v, r in runs if v <= lo[0] and _usable(r)
                    and not unstable(r, analysis, runs, v, limited)), key=lambda p: p[0])
    near = st.refine / NEAR_FRACTION
    if hi is None:
        guess = _secant(below[-2], below[-1]) if len(below) >= 2 else None
        if guess is not None and guess <= lo[0] and below[-1][0] < lo[0]:
            # The secant of runs below lo puts the crossing where lo's run decayed (whose
            # own growth it could not use: a windup swing): it says nothing; a factor step.
            return lo[0] * factor, False
        if guess is None:
            # A run with no turning point at all says the point lies far: two steps at once.
            quiet = lo[1].response.cycles == 0 and lo[1].response.verdict == "none"
            return lo[0] * factor ** (2 if quiet else 1), False
        if below[-1][0] == lo[0] and abs(math.log(guess / lo[0])) <= near:
            return lo[0], True
        aim = guess * (1 + SECANT_MARGIN * st.refine)
        # Noisy growths of two close runs extrapolate far: at most twice their own spacing.
        reach = min(factor ** SECANT_REACH, (below[-1][0] / below[-2][0]) ** 2)
        return min(max(aim, lo[0] * (1 + st.refine)), lo[0] * max(reach, factor)), False
    if hi[0] / lo[0] - 1 <= st.refine:
        return hi[0], True
    guess = None
    if _usable(lo[1]) and _usable(hi[1]) and lo[1].response.growth < 1 < hi[1].response.growth:
        guess = _secant(lo, hi)
    elif len(below) >= 2:
        guess = _secant(below[-2], below[-1])
    ends = [p for p in (lo, hi) if _usable(p[1])]
    if guess is not None and any(abs(math.log(guess / v)) <= near for v, _ in ends):
        return guess, True
    width = math.log(hi[0] / lo[0])
    if guess is None or not 0 < math.log(guess / lo[0]) < width:
        return math.sqrt(lo[0] * hi[0]), False
    x = math.log(guess / lo[0])
    if not SAFEGUARD * width <= x <= (1 - SAFEGUARD) * width and \
            not _near_one(lo if x < 0.5 * width else hi):
        return math.sqrt(lo[0] * hi[0]), False
    return guess, False


NEAR_ONE = NEAR
"""|ln g| of a run near growth 1 (:data:`pilead_fmi.decided.NEAR`, the Stop's ``near``): a
bracket's regula falsi that lands next to such an end is run as it is, not bisected."""


def _near_one(end: tuple[float, Run]) -> bool:
    """A bracket's end whose run reads a growth within ``NEAR_ONE`` of 1 in ln g. The
    safeguard bisects where the regula falsi lands next to an end, since from an end far
    from growth 1 a curved log growth keeps it landing there, on that side; from an end
    this near the crossing, within a per cent or two of it, the interpolation is all but
    exact (plant 2 of the linear family: 64.9 rad/s at growth 0.985 and a divergence at 101
    put the crossing at 65.6, the true 65.5; the bisection ran 81 rad/s)."""
    r = end[1].response
    return _usable(end[1]) and abs(math.log(r.growth)) <= NEAR_ONE


def ultimate_search(session: Session, st: TuningSettings, start: float, factor: float,
                    make: Callable[[float], Controller], x_ref: float, label: str,
                    name: str, unit: str, first_omega: float | None,
                    too_high: str | None = None, drive_limits: bool = False,
                    sampled: SampledOnly | None = None, backoff: float = 2.0,
                    blind: tuple[float, float | None] | None = None,
                    slope: float | None = None) -> Ultimate:
    """Raise a parameter by ``factor`` from ``start`` until the run stops decaying, then
    refine to ``st.refine`` where the fitted growth per cycle crosses 1.

    ``make`` builds the controller for a value; larger values are less stable.
    ``too_high`` is the remedy named where the first runs do not decay even after backing
    off (default: a lower --kp0). ``backoff`` divides the value where a first run does not
    decay (a seeded start, near the point, backs off less than a blind one). ``blind``, with
    a seeded ``start``: the search's own start and the frequency it expects there. Where the
    seeded start backed off once still does not decay, the seed was not near the point (a
    relay that oscillated at a resonance the loop does not reach): the search goes on from
    ``blind``, backing off by half from there ``st.backoffs`` times as from any start.

    A reading the drive shaped (``saturated`` by its envelope; where ``drive_limits``, also a
    limit cycle beyond the drive's range or a windup swing) is not the ultimate point: it is
    read again on half the step (``k_step_halvings`` times at most in a search), where the
    drive leaves the loop linear; a reading that comes out the same there was the linear
    loop's after all. ``drive_limits``: the loop gain search found the drive limiting its P
    step, so a growth within the limit-cycle tolerance of 1 (a limit cycle that shows in
    neither u nor the envelope) is read again on half the step too.

    ``sampled`` tells an ultimate point that only the loop's sampling makes (a plant with no
    lag of its own): given the value, the frequency of the oscillation and the tick, the
    reason why, raised in place of the reading however the runs read.

    ``slope`` (step 1 seeded by the relay, :data:`SLOPE_LEAST`): a seeded run that grows
    backs off along this d ln g / d ln value from its growth (by ``backoff`` at most), and
    a seeded run that backed off and still grows, but less, backs off again so (the point
    lies just below it, not far: no blind start). Past the back-off, the seeded runs that
    did not decay keep the bracket's upper end, and a seeded run that oscillates
    permanently while decaying (growth under 1) is its lower end. These only place runs;
    the search brackets and refines as ever.
    """
    runs: list[tuple[float, Run]] = []
    omega = first_omega
    halvings = 0
    x0 = session.setup.x0
    Y = session.setup.units.get("output", "m")
    linear = False  # a saturated-looking reading read the same on half the step

    def trial(value: float, tag: str, periods: float | None = None) -> Run:
        nonlocal omega, x_ref, halvings, linear
        before, probing = None, False
        tol = session.analysis.limit_cycle_tolerance
        while True:
            run = run_lengthened(session, st, make(value), x_ref,
                                 duration_for(st, omega, periods=periods), tag,
                                 stop=oscillation_stop(omega))
            r = run.response
            if before is not None and (r.verdict == "saturated" or probing) and \
                    _same(before.response, r, st):
                # A linear loop reads the same on any step: the envelope's change was a
                # second mode of the loop (a resonance), not the drive.
                linear = True
                x_ref = before.experiment.x_ref
                halvings -= 1
                session.note(f"{label}: run {run.index} reads as run {before.index} did on "
                             "twice the step: the loop is linear there, and its reading "
                             "stands", WARNING)
            if linear and r.verdict == "saturated":
                run.response = dataclasses.replace(r, verdict="permanent", reason=None,
                                                   limit_cycle=False)
                r = run.response
            probing = drive_limits and not linear and r.verdict == "permanent" and \
                not r.limit_cycle and r.growth is not None and abs(r.growth - 1.0) <= tol
            # The envelope's own evidence always asks for the half step; a windup swing
            # and a growth near 1 do where the drive limited the P step (on the paper's
            # actuator they are the drive's range, read as the paper reads it). A limit
            # cycle beyond the declared range keeps its reading (unstable's ``held``): on
            # ever smaller steps a slewing drive's runs end undecided.
            again = (r.verdict == "saturated" and r.limit_cycle) or (
                drive_limits and (r.verdict == "saturated" or probing))
            if not again or halvings >= st.k_step_halvings:
                break
            before = run
            # A saturated oscillation is not the ultimate point: the drive set its
            # amplitude, and its growth is not the loop's. A linear loop's growth does not
            # depend on the step, so the search goes on on a smaller one (as the loop
            # gain's does), where the drive leaves the loop linear.
            halvings += 1
            x_ref = halved(x0, x_ref)
            why = r.reason or ("a growth within the tolerance of 1, on a drive that "
                               "limited the P step" if probing else
                               "a limit cycle during which u leaves the drive's range")
            session.note(f"{label}: run {run.index} at {name} = {value:.4g} {unit} is "
                         f"saturated ({why}): not the ultimate point; the search goes "
                         f"on on half the step, to {x_ref:.4g} {Y}", WARNING)
        if _drive_limited(r) and not linear and halvings:
            session.note(f"{label}: run {run.index} at {name} = {value:.4g} {unit} is still "
                         f"saturated on the step to {x_ref:.4g} {Y} after halving it "
                         f"{halvings} times: taken as past the ultimate point, so the value "
                         "read is a bound the drive sets, not the linear loop's (a drive "
                         "that slews holds a limit cycle below it); a step nearer the rest "
                         f"position {x0:g} {Y} reads it linearly", WARNING)
        runs.append((value, run))
        if r.omega_osc > 0 and r.verdict not in ("hunting", "saturated"):
            omega = max(r.omega_osc, omega or 0.0)
        return run

    def limited() -> bool:
        # The search met the drive's limit cycle, unless a reading on half the step showed
        # the loop linear there: then a growth near 1 is the linear loop's own.
        return bool(halvings) and not linear

    value = start
    backed_off = 0
    allowed = st.backoffs  # the back-offs still allowed, counted from the blind start
    run = trial(value, f"{label}", st.coarse_periods)

    def backs_off(run: Run) -> bool:
        # A seeded run that oscillates permanently but still decays (growth under 1, read
        # on the loop's own cycles) lies below the point, next to it: the bracket's lower
        # end, not a reason to back off further (or to leave the seed for the blind start).
        r = run.response
        below = blind is not None and r.verdict == "permanent" and not r.limit_cycle and \
            r.growth is not None and not unstable(run, session.analysis, runs, value,
                                                  limited())
        return not r.decays and not below

    def approaching() -> bool:
        # The seeded runs' growth falls toward 1 as the search backs off: the point lies
        # just below, not far (a relay that met a resonance the loop does not reach).
        if slope is None or len(runs) < 2 or not (_usable(runs[-1][1]) and
                                                  _usable(runs[-2][1])):
            return False
        g, before = runs[-1][1].response.growth, runs[-2][1].response.growth
        return runs[-1][0] < runs[-2][0] and 1 < g < before

    while backs_off(run):
        if blind is not None and backed_off >= 1 and blind[0] < value and \
                (not approaching() or backed_off >= allowed):
            session.note(f"{label}: the relay's seed lies past the ultimate point (the run at "
                         f"{name} = {value:.4g} {unit} does not decay either): the search "
                         f"starts from {blind[0]:.4g} {unit}, as without it", WARNING)
            (value, omega), backoff, blind = blind, 2.0, None
            backed_off += 1
            allowed = backed_off + st.backoffs
            run = trial(value, f"{label}", st.coarse_periods)
            continue
        if backed_off >= allowed:
            not_a_number(label, name, value, unit, [r for _, r in runs])
            hint = too_high or ("the loop gain is too high for this plant; give a lower "
                                "--kp0 (or --kp0 auto)")
            raise CannotFinish(f"{label}: the loop does not decay even at {name} = {value:.4g} "
                               f"{unit} after backing off {backed_off} times: {hint}")
        backed_off += 1
        by = backoff
        r = run.response
        if slope is not None and blind is not None and _usable(run) and r.growth > 1:
            # The growth says how far past the point the run lies: back off along the least
            # slope (to below the point), by the search's precision at least.
            by = min(max(math.exp(math.log(r.growth) / slope), 1 + st.refine), backoff)
        value /= by
        session.note(f"{label}: the run at {name} = {by * value:.4g} {unit} does "
                     "not decay "
                     f"({run.response.verdict}); backing off to {value:.4g} {unit}", WARNING)
        run = trial(value, f"{label}", st.coarse_periods)
    lo: tuple[float, Run] = (value, run)
    hi: tuple[float, Run] | None = None
    analysis = session.analysis
    if blind is not None and backed_off:
        # The seeded runs the search backed off from lie past the point: the lowest of
        # them is the bracket's upper end already, and the regula falsi from it and lo
        # lands near the crossing (rather than walking up again from below by factors).
        past = [(v, r) for v, r in runs if v > value and unstable(r, analysis, runs, v,
                                                                   limited())]
        if past:
            hi = min(past, key=lambda p: p[0])
            session.note(f"{label}: the seeded run at {name} = {hi[0]:.4g} {unit} did not "
                         f"decay ({hi[1].response.verdict}): refining between {lo[0]:.4g} "
                         f"and {hi[0]:.4g}")
    while True:
        aim, done = _next_value(runs, lo, hi, st, factor, analysis, limited())
        if done:
            break
        if len(runs) >= st.max_runs:
            if hi is None:
                raise CannotFinish(f"{label}: still decaying at {name} = {lo[0]:.4g} {unit} "
                                   f"after {len(runs)} runs: this loop shows no ultimate point "
                                   "(a plant without dead time or lag to speak of); the method "
                                   "needs one")
            raise CannotFinish(f"{label}: refinement took more than {st.max_runs} runs")
        run = trial(aim, label if hi is None else f"{label} (refine)",
                    st.coarse_periods if hi is None else None)
        if not unstable(run, analysis, runs, aim, limited()):
            if run.response.verdict == "permanent" and hi is None:
                session.note(f"{label}: {name} = {aim:.4g} {unit} oscillates permanently but "
                             f"still decays slowly (growth {run.response.growth:.3f}); one step "
                             "more brackets growth 1")
            if aim > lo[0]:
                lo = (aim, run)
            continue
        first = hi is None
        if hi is None or aim < hi[0]:
            hi = (aim, run)
        r = run.response
        tol = analysis.limit_cycle_tolerance
        if first and r.verdict == "permanent" and r.limit_cycle and r.growth is not None \
                and r.growth <= 1.0 + tol:
            # Held at growth 1 by the input's range, or a linear loop near its ultimate
            # point whose u passes a range the plant does not enforce? One step further
            # tells: a limit cycle stays at 1, a linear loop grows clearly; and the
            # refinement then reads every run between by the same light.
            further = trial(aim * factor, label, st.coarse_periods)
            if not unstable(run, analysis, runs, aim, limited()):
                lo, hi = (aim, run), (aim * factor, further)
        if first:
            session.note(f"{label}: first non-decaying run at {name} = {hi[0]:.4g} {unit} "
                         f"({hi[1].response.verdict}); refining between {lo[0]:.4g} and "
                         f"{hi[0]:.4g}")
    return _concluded(session, st, runs, lo, hi, limited(), sampled, backed_off, label, name,
                      unit)


def _concluded(session: Session, st: TuningSettings, runs: list[tuple[float, Run]],
               lo: tuple[float, Run], hi: tuple[float, Run] | None, limited: bool,
               sampled: SampledOnly | None, backed_off: int, label: str, name: str,
               unit: str) -> Ultimate:
    """The ultimate point read from the bracket [lo, hi] of a finished search, or why there
    is none to read."""
    analysis = session.analysis
    if hi is None:
        session.note(f"{label}: growth 1 lies within {100 * st.refine / NEAR_FRACTION:.2g} % of "
                     f"the run at "
                     f"{name} = {lo[0]:.4g} {unit}, by the growth of the runs below it")
    top = hi[0] if hi is not None else lo[0] * (1 + st.refine)
    value, omega_bar = _crossing(runs, lo[0], top, analysis, limited)
    if sampled is not None:
        # The fastest oscillation at or past the point: where only the sampling makes the
        # loop oscillate, it is near the Nyquist rate, beyond what the analysis reads.
        fastest = max((r.response.omega_osc for v, r in runs if v >= lo[0]), default=0.0)
        why = sampled(value, max(omega_bar, fastest), runs[-1][1].trace.dt)
        if why:
            raise CannotFinish(f"{label}: {why}")
    if not omega_bar > 0:
        raise CannotFinish(f"{label}: the runs at the ultimate {name} = {value:.4g} {unit} show "
                           "no oscillation frequency; the output may be too coarse or noisy "
                           "to read: see the runs in the log")
    session.note(f"{label}: ultimate {name} = {value:.4g} {unit}, oscillating at "
                 f"{omega_bar:.4g} rad/s")
    return Ultimate(value, omega_bar, (lo[0], top), [r for _, r in runs], backed_off)
