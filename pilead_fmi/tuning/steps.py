"""The paper's three steps (Section 3): integrator time Ti (3.1), gain Kp (3.2), Lead (3.3)."""

from __future__ import annotations

import math

from ..analysis import phase_margin_deg, zeta_from_overshoot
from ..control import Controller
from ..errors import CannotFinish
from ..session import Run, Session
from .results import GainScan, Ultimate
from .runs import SETTLE, run_lengthened
from .seed import STEP1_FRACTION, Seed
from .settings import WARNING, TuningSettings
from .ultimate import NO_LAG, SLOPE_LEAST, ultimate_search


def integrator_time(session: Session, st: TuningSettings, kp0: float,
                    too_high: str | None = None,
                    drive_limits: bool = False,
                    seed: Seed | None = None) -> tuple[Ultimate, float]:
    """Step 1 (Section 3.1, Table 1): lower Ti at Kp = Kp_bar until the output oscillates
    permanently; Ti = 10 / max(omega_gc_bar, omega_pi_bar), eq. (3.2). ``too_high`` is the
    remedy named where even the backed-off Ti does not decay; ``drive_limits`` as in
    :func:`~.ultimate.ultimate_search`. ``seed`` (the relay's, :mod:`.seed`) places the
    first Ti near the ultimate point it predicts, where that lies below ``ti0``; the search
    brackets and refines it as from ``ti0``."""
    start, omega, backoff = 1.0 / st.ti0, 1.0 / st.ti0, 2.0
    first = seed.step1_start() if seed is not None else None
    if first is not None and first > start:
        start, omega, backoff = first, seed.omega_pi, STEP1_FRACTION ** -2
    seeded = start != 1.0 / st.ti0
    session.note(f"step 1, integrator time: PI with Kp = {kp0:g}, Ti from {1 / start:.4g} s "
                 "down" + (" (the relay's seed)" if seeded else ""))
    ult = ultimate_search(
        session, st, start, st.ti_factor, lambda w: Controller.pi(kp0, 1.0 / w),
        st.x_ref, "step 1", "1/Ti", "rad/s", first_omega=omega, too_high=too_high,
        drive_limits=drive_limits, sampled=_sampled_ti, backoff=backoff,
        blind=(1.0 / st.ti0, 1.0 / st.ti0) if seeded else None,
        slope=SLOPE_LEAST if seeded else None)
    Ti = 10.0 / max(ult.omega, ult.value)
    session.note(f"step 1: Ti = 10 / max({ult.omega:.4g}, {ult.value:.4g}) = {Ti:.4g} s, eq. (3.2)")
    return ult, Ti


SAMPLED_TI_TICKS = 2.0
"""Step 1's ultimate Ti_bar is the loop's lag: with a PI on K / (s (tau s + 1)) the loop
oscillates at 1/Ti = 1/tau (Routh), and the sampling adds about half a tick. A Ti_bar under
two ticks leaves the plant less than 1.5 ticks of lag of its own: the oscillation is the
sampling's, and a plant without lag (a pure integrator: with the PI a type-two loop)
decays at every Ti the loop can run."""


def _sampled_ti(w: float, omega: float, dt: float) -> str | None:
    """Why step 1's ultimate 1/Ti = ``w`` is the sampling's (None where it is the plant's)."""
    if 1.0 / w >= SAMPLED_TI_TICKS * dt:
        return None
    return (f"the PI loop decays at every Ti down to Ti = {1.0 / w:.3g} s, {1.0 / (dt * w):.2g} "
            f"tick(s) of the {dt:g} s loop, where only the sampling makes it oscillate (at "
            f"{omega:.4g} rad/s): a type-two loop (the PI's integrator and the plant's) that "
            f"decays at any Ti it can run; {NO_LAG}")


class BandUnreachable(CannotFinish):
    """Step 2 found no gain in the overshoot band: the procedure lowers k and tries again."""


def gain(session: Session, st: TuningSettings, kp0: float, Ti: float,
         omega: float | None, slope: float | None = None) -> GainScan:
    """Step 2 (Section 3.2, Fig. 7): scan Kp up, then down, from Kp_bar; choose on the
    high-gain branch where the interpolated M(Kp) crosses the target (eq. 3.3a).

    ``slope``, dM / d ln k of the loop gain search's P steps (:class:`~.results.LoopGain`),
    places the first step up from Kp_bar's own run toward the target, as the scan's later
    steps are placed by the slope of its own last two runs (:func:`_toward_target`): with Ti
    a decade below the crossover the PI's M(Kp) rises about as the P loop's M(k) did, and the
    scan brackets the target a run sooner. Only where the runs go: the choice is still
    interpolated between measured runs and confirmed."""
    band_lo, band_hi = st.overshoot_band
    lo_lim, hi_lim = kp0 * st.kp_range[0], kp0 * st.kp_range[1]
    # A step of the tuned-for loop: it settles well within step_duration (a run that does
    # not is repeated longer), so the ultimate oscillation's periods do not set its length.
    duration = st.step_duration
    points: list[tuple[float, Run]] = []
    session.note(f"step 2, gain: PI with Ti = {Ti:.4g} s, Kp from {kp0:g} up, then down")

    def scan(direction: float) -> None:
        kp = kp0 if direction > 0 else kp0 / st.kp_factor
        previous = None
        while lo_lim * (1 - 1e-9) <= kp <= hi_lim * (1 + 1e-9):
            run = run_lengthened(session, st, Controller.pi(kp, Ti), st.x_ref, duration,
                                 "step 2", settle=True, stop=SETTLE)
            points.append((kp, run))
            r = run.response
            if not r.decays:
                session.note(f"step 2: Kp = {kp:.4g} does not decay ({r.verdict}); stop this way")
                return
            if r.overshoot > band_hi and previous is not None and r.overshoot > previous:
                return
            if direction > 0 and st.kp_scan == "auto" and previous is not None and \
                    previous < st.overshoot_target <= r.overshoot:
                return  # the target is bracketed on a rising M(Kp): interpolated below
            if direction < 0 and st.kp_scan == "auto" and _u_established(points, st):
                session.note(f"step 2: M(Kp) is known enough at Kp = {kp:.4g}; the scan stops "
                             "(--kp-scan full scans all of Fig. 7)")
                return
            step = kp * st.kp_factor if direction > 0 else kp / st.kp_factor
            if direction > 0 and st.kp_scan == "auto" and previous is not None:
                step = _toward_target(points[-2], points[-1], st) or step
            elif direction > 0 and st.kp_scan == "auto" and slope is not None and \
                    _candidate(run):
                step = _aimed(kp, r.overshoot, slope, st, FIRST_AIM) or step
            previous = r.overshoot
            kp = step

    scan(+1)
    if st.kp_scan == "auto" and _u_established(points, st):
        # Kp_bar's own step already lies below the band and the scan up bracketed the
        # target: the scan down would stop at its first run, which the choice never takes.
        session.note(f"step 2: M(Kp) is known enough at Kp = {kp0:.4g}; no scan down "
                     "(--kp-scan full scans all of Fig. 7)")
    else:
        scan(-1)
    chosen, note = _choose_gain(points, st)
    if chosen is None:
        table = ", ".join(f"{kp:.4g}: {r.response.overshoot:.1f} % {r.response.verdict}"
                          for kp, r in sorted(points, key=lambda p: p[0]))
        raise BandUnreachable(f"step 2: overshoot band [{band_lo:g}, {band_hi:g}] % unreachable "
                              f"on the high-gain branch at Kp_bar = {kp0:.4g} (Kp: M = {table})")
    if note:
        session.note(f"step 2: {note}", WARNING)
    Kp = chosen
    confirm = run_lengthened(session, st, Controller.pi(Kp, Ti), st.x_ref, duration,
                             "step 2 (chosen)", settle=True, stop=SETTLE)
    for _ in range(CONFIRM_RETRIES):
        # The confirmation reads M(Kp) where the interpolation put the target; where it is
        # off, it is one more point of the branch, and the interpolation is done again.
        again, _ = _choose_gain(points + [(Kp, confirm)], st)
        if again is None or abs(confirm.response.overshoot - st.overshoot_target) <= \
                CONFIRM_TOLERANCE or not _candidate(confirm):
            break
        points.append((Kp, confirm))
        Kp = again
        confirm = run_lengthened(session, st, Controller.pi(Kp, Ti), st.x_ref, duration,
                                 "step 2 (chosen)", settle=True, stop=SETTLE)
    M = confirm.response.overshoot
    if not band_lo <= M <= band_hi:
        session.note(f"step 2: at the interpolated Kp = {Kp:.4g} the measured M is {M:.1f} %, "
                     f"outside [{band_lo:g}, {band_hi:g}] %", WARNING)
        note = "; ".join(filter(None, [note, f"the measured M at the chosen Kp is {M:.1f} %, "
                                             f"outside [{band_lo:g}, {band_hi:g}] %"]))
    zeta = zeta_from_overshoot(M / 100.0)
    phi = phase_margin_deg(zeta)
    session.note(f"step 2: Kp = {Kp:.4g} with M = {M:.1f} %: zeta = {zeta:.3f}, phi_m = "
                 f"{phi:.1f} deg (the paper's estimate, eqs. 3.4-3.5)")
    return GainScan(Kp, M, zeta, phi, points, confirm, note)


CONFIRM_TOLERANCE = 0.5
"""The measured M at the chosen Kp counts as the target within this many percentage points;
beyond, the chosen run joins the scan and the gain is interpolated again."""

CONFIRM_RETRIES = 2
"""How many times the chosen gain is interpolated again from its own confirmation."""

TARGET_REACH = 3
"""The scan up steps at most this many ``kp_factor`` steps at once towards the target."""

FIRST_AIM = 0.5
"""The first step up, placed by the P steps' slope (not by the scan's own runs), aims this
far from the target to the band's top: the PI's slope near the target is 0.8 to 1.06 times
the P steps' on the linear family, and aiming halfway to 40 % still brackets 35 % from
24 % where the slope is a fifth too steep (a quarter: the scan's own secant)."""


def _toward_target(a: tuple[float, Run], b: tuple[float, Run],
                   st: TuningSettings) -> float | None:
    """The next gain of the scan up: where M, linear in log Kp through the last two runs,
    reaches a little past the target (so that one run brackets it), at least one and at
    most ``TARGET_REACH`` ``kp_factor`` steps on; None where M does not rise there."""
    (k1, r1), (k2, r2) = a, b
    m1, m2 = r1.response.overshoot, r2.response.overshoot
    if not (_candidate(r1) and _candidate(r2)) or m2 <= m1:
        return None
    return _aimed(k2, m2, (m2 - m1) / math.log(k2 / k1), st)


def _aimed(kp: float, m: float, slope: float, st: TuningSettings,
           past: float = 0.25) -> float | None:
    """The gain where M, rising by ``slope`` per unit of ln Kp from ``m`` at ``kp``, reaches
    ``past`` of the way from the target to the band's top (a little past the target, so
    that one run brackets it), at least one and at most ``TARGET_REACH`` ``kp_factor``
    steps on; None where M does not rise or is past it."""
    if not slope > 0 or m >= st.overshoot_target:
        return None
    aim = st.overshoot_target + past * (st.overshoot_band[1] - st.overshoot_target)
    step = math.exp((aim - m) / slope)
    return kp * min(max(step, st.kp_factor), st.kp_factor ** TARGET_REACH)


def _candidate(run: Run) -> bool:
    r = run.response
    return r.decays and r.settling_time_5 is not None


def _u_established(points: list[tuple[float, Run]], st: TuningSettings) -> bool:
    """Whether the scan down can stop: the target is bracketed on the rising branch and the
    scan has gone below the band, or M has passed its minimum and risen again (nothing
    lower can be chosen, and the band may lie out of reach on the high-gain branch)."""
    cands = sorted((kp, run.response.overshoot) for kp, run in points if _candidate(run))
    if len(cands) < 2:
        return False
    ms = [m for _, m in cands]
    i_min = min(range(len(ms)), key=ms.__getitem__)
    risen = i_min > 0 and ms[0] > ms[i_min] + 0.5 * (st.overshoot_band[1] -
                                                       st.overshoot_band[0])
    below = ms[0] < st.overshoot_band[0]
    bracketed = _bracket(cands[i_min:], st.overshoot_target) is not None
    return risen or (below and bracketed)


def _bracket(branch: list[tuple[float, float]], target: float) -> float | None:
    """The Kp where M, interpolated along a rising branch, reaches the target."""
    for (k1, m1), (k2, m2) in zip(branch, branch[1:], strict=False):
        if m1 <= target <= m2 and m2 > m1:
            return k1 + (target - m1) / (m2 - m1) * (k2 - k1)
    return None


def _choose_gain(points: list[tuple[float, Run]],
                 st: TuningSettings) -> tuple[float | None, str | None]:
    """The Kp on the high-gain branch of M(Kp) where the interpolated M is the target, and
    a note where the choice is marginal (None: none in the band)."""
    cands = sorted((kp, run.response.overshoot) for kp, run in points if _candidate(run))
    if not cands:
        return None, None
    scanned = sorted(kp for kp, _ in points)
    i_min = min(range(len(cands)), key=lambda i: cands[i][1])
    branch = cands[i_min:]
    target = st.overshoot_target
    chosen = _bracket(branch, target)
    note = None
    if chosen is None:
        inside = [(abs(m - target), k, m) for k, m in branch
                  if st.overshoot_band[0] <= m <= st.overshoot_band[1]]
        if not inside:
            return None, None
        _, chosen, m = min(inside)
        note = (f"M never crosses {target:g} % on the high-gain branch; Kp = {chosen:.4g} is the "
                f"scanned gain nearest to it (M = {m:.1f} %)")
    if chosen <= scanned[0] * (1 + 1e-9) or chosen >= scanned[-1] * (1 - 1e-9) or \
            i_min == 0 and chosen <= cands[1][0] and (
                note is not None or cands[0][1] >= st.overshoot_band[0]):
        # At the scan's highest gain on a branch that only rises, the band lies higher; at
        # its lowest, a lowest run inside the band may lie on the low-gain branch (a target
        # bracketed from a run below the band lies on the rising one, as _u_established says).
        edge = "highest" if chosen >= scanned[-1] * (1 - 1e-9) > scanned[0] else "lowest"
        note = "; ".join(filter(None, [note, f"the chosen Kp = {chosen:.4g} lies at the {edge} "
                                             "gain of the scan: the band may lie beyond it"]))
    return chosen, note


def lead(Kp: float, Ti: float, st: TuningSettings) -> Controller:
    """Step 3 (Section 3.3): alpha = 0.1, omega_max = 10**1.5 / Ti (eq. 3.7), K_L = 1.

    By eq. (3.7) tau = 1 / (sqrt(alpha) omega_max) = Ti / 10 for the defaults, hence
    L(s) = (Ti s / 10 + 1) / (Ti s / 100 + 1), as the paper's worked eq. (4.2). Its eq.
    (3.8) prints 10**1.5/Ti and 10**0.5/Ti as the coefficients of s, which has the wrong
    dimension (and the pole below the zero, a lag): a misprint.
    """
    omega_max = 10.0**st.lead_decades / Ti
    tau = 1.0 / (math.sqrt(st.alpha) * omega_max)
    return Controller.pi_lead(Kp, Ti, tau, st.alpha, st.K_L)
