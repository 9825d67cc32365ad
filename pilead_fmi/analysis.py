"""Reading a step response as an expert does: pure functions of a trace and settings.

Replaying a log calls the very same functions, so a replayed session gives the same
numbers as the live one. Every threshold that decides something is a field of
:class:`AnalysisSettings`, with its reason.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from .checks import Check, check_all
from .signals import (
    NOISE_BAND,
    detrend,
    hann,
    lowpass,
    noise_sigma,
    prewarm,
    spectral_peak,
    turning_points,
)
from .vocabulary import VERDICTS, Verdict

# The signal processing lives in pilead_fmi.signals; its names stay importable from here.
__all__ = ["NOISE_BAND", "VERDICTS", "AnalysisSettings", "Response", "analyze", "detrend", "hann",
           "lowpass", "noise_sigma", "oscillation", "phase_margin_deg", "prewarm",
           "spectral_peak", "turning_points", "zeta_from_overshoot"]


@dataclasses.dataclass(frozen=True)
class AnalysisSettings:
    """The thresholds that decide what a response shows.

    permanent_band : growth per cycle of the oscillation amplitude that counts as a
        permanent oscillation; above it the run diverges, below it decays. An engineer
        watching a scope calls +-5 % per cycle "permanent".
    hysteresis_sigmas, hysteresis_fraction : a turning point must stand out by
        max(hysteresis_sigmas x noise sigma, hysteresis_fraction x |step|): noise never
        makes a peak, and ripples under 2 % of the step are no oscillation.
    limit_cycle_tolerance : a permanent oscillation whose fitted growth lies within this of 1
        is sustained, past the ultimate point: a saturated loop's limit cycle measures
        0.999-1.001, and a linear loop that decays by less than 1 % a cycle is within a
        fraction of a percent of its ultimate gain.
    skip_cycles : cycles after the first peak left out of the growth fit; the first swings
        carry the step's transient, not the loop's own oscillation.
    min_fit_cycles : cycles the growth fit needs to call an oscillation permanent or diverging.
    late_fraction : the growth is fitted over this later fraction of the cycles after the
        skipped ones (at least min_fit_cycles): a saturated loop enters its limit cycle from
        the large swings of the step, so only the late cycles tell a limit cycle (growth 1)
        from an oscillation that dies out.
    lowpass_factor, lowpass_hz : the zero-phase low-pass on which peaks and the overshoot are
        read has its cutoff at max(lowpass_hz, lowpass_factor x the oscillation frequency).
    settle_bands : the settling bands, as fractions of |step|.
    band_noise_sigmas : a settling band is at least this many noise sigmas wide.
    hunting_plateau_fraction : a steady oscillation that spends at least this fraction of its
        time nearly at rest (stick plateaus) is a friction limit cycle ("hunting").
    plateau_speed_fraction : "nearly at rest" means slower than this fraction of the mean
        speed over the oscillation.
    plateau_lowpass_factor : the speed for the plateau test is read through a low-pass at
        this multiple of the oscillation frequency.
    rest_fraction : the final fraction of a run taken as "at rest" for the steady-state
        error and the noise of u.
    frequency_tolerance : the turning points' frequency and the spectral peak of the same
        cycles agree within this fraction; a larger disagreement means the turning points
        merge cycles (an oscillation about as small as the hysteresis) or the window holds
        two oscillations, and the spectrum is taken.
    max_frequency_fraction : the highest frequency looked for, as a fraction of the sample
        rate (a quarter: four samples a period still show a peak and a trough).
    windup_overshoot, windup_saturation : a step response of a controller with integral
        action that overshoots by at least
        windup_overshoot percent (a swing to nearly twice the step) while u lies beyond the
        drive's range for at least windup_saturation of the ticks up to its peak is a windup
        swing: the drive's, not the linear loop's (verdict ``saturated``). A linear loop
        that overshoots 80 % has a damping of 0.07 and rings for many cycles; it does not
        read so.
    """

    permanent_band: tuple[float, float] = (0.95, 1.05)
    limit_cycle_tolerance: float = 0.01
    hysteresis_sigmas: float = 6.0
    hysteresis_fraction: float = 0.02
    skip_cycles: int = 1
    min_fit_cycles: int = 4
    late_fraction: float = 0.5
    lowpass_factor: float = 5.0
    lowpass_hz: float = 50.0
    settle_bands: tuple[float, float] = (0.02, 0.05)
    band_noise_sigmas: float = 3.0
    hunting_plateau_fraction: float = 0.3
    plateau_speed_fraction: float = 0.2
    plateau_lowpass_factor: float = 20.0
    rest_fraction: float = 0.2
    frequency_tolerance: float = 0.1
    max_frequency_fraction: float = 0.25
    windup_overshoot: float = 80.0
    windup_saturation: float = 0.2

    def __post_init__(self) -> None:
        check_all(self, _CHECKS)

    def to_json(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}


_SETTING_RANGES = {
    "permanent_band": (0.0, math.inf, "a positive number"),
    "limit_cycle_tolerance": (0.0, 0.5, "in (0, 0.5]"),
    "hysteresis_sigmas": (0.0, math.inf, "a positive number"),
    "hysteresis_fraction": (0.0, 0.5, "in (0, 0.5] of the step"),
    "skip_cycles": (-1.0, math.inf, "0 or more"),
    "min_fit_cycles": (1.0, math.inf, "2 or more"),
    "late_fraction": (0.0, 1.0, "in (0, 1]"),
    "lowpass_factor": (0.0, math.inf, "a positive number"),
    "lowpass_hz": (0.0, math.inf, "a positive frequency in Hz"),
    "settle_bands": (0.0, 1.0, "fractions of the step in (0, 1]"),
    "band_noise_sigmas": (0.0, math.inf, "a positive number"),
    "hunting_plateau_fraction": (0.0, 1.0, "in (0, 1]"),
    "plateau_speed_fraction": (0.0, 1.0, "in (0, 1]"),
    "plateau_lowpass_factor": (0.0, math.inf, "a positive number"),
    "rest_fraction": (0.0, 1.0, "in (0, 1]"),
    "frequency_tolerance": (0.0, math.inf, "a positive number"),
    "max_frequency_fraction": (0.0, 0.5, "in (0, 0.5]"),
    "windup_overshoot": (0.0, math.inf, "a positive overshoot in percent"),
    "windup_saturation": (0.0, 1.0, "in (0, 1]"),
}
"""(low, high, what): every analysis setting is a finite number in (low, high]."""


def _pair(v: Any, _: Any) -> bool:
    return isinstance(v, tuple | list) and len(v) == 2


def _in_range(low: float, high: float) -> Any:
    """A finite number in (low, high], not a bool."""
    return lambda v, _: (not isinstance(v, bool) and isinstance(v, int | float)
                         and math.isfinite(v) and low < v <= high)


_CHECKS = (
    *(Check(name, _pair, "must be two numbers LO, HI (got {v!r})")
      for name in ("permanent_band", "settle_bands")),
    *(Check(name, _in_range(low, high), f"must be {what} (got {{v!r}})",
            each=name in ("permanent_band", "settle_bands"))
      for name, (low, high, what) in _SETTING_RANGES.items()),
    *(Check(name, lambda v, _: isinstance(v, int), "must be a whole number (got {v!r})")
      for name in ("skip_cycles", "min_fit_cycles")),
    Check("permanent_band", lambda v, _: 0 < v[0] <= 1 <= v[1],
          "must satisfy 0 < LO <= 1 <= HI (got {v[0]:g}, {v[1]:g})"),
)
"""AnalysisSettings' rules (pilead_fmi.checks), in the order they are checked: the pairs'
shape, every setting's range (each element of a pair), the whole numbers, the permanent
band about 1."""


@dataclasses.dataclass(frozen=True)
class Oscillation:
    """What the turning points of a response say about its oscillation."""

    verdict: Verdict
    omega: float  # rad/s, 0 where none
    growth: float | None  # amplitude ratio per cycle
    cycles: float  # cycles seen after the first peak
    needs_longer: bool  # still oscillating at the end, too few cycles for a verdict
    plateau_fraction: float | None
    fit: tuple[int, int] = (0, 0)  # the samples of the cycles the growth was fitted on
    early_growth: float | None = None
    """The growth of the first cycle after the first peak (None: the late fit includes it):
    a linear loop's is its late growth, a saturated loop's is not."""


@dataclasses.dataclass(frozen=True)
class Response:
    """The reading of one experiment (SI units; overshoot in percent)."""

    verdict: Verdict
    reason: str | None
    omega_osc: float
    growth: float | None
    cycles: float
    needs_longer: bool
    noise: float
    overshoot: float
    peak_time: float | None
    rise_time: float | None
    settling_time_2: float | None
    settling_time_5: float | None
    steady_state_error: float
    iae: float
    u_peak: float
    u_tv: float
    u_noise: float
    sat_fraction: float | None
    disturbance: dict[str, float | None] | None = None
    omega_spectral: float = 0.0
    """The spectral peak of the cycles the oscillation was read on, rad/s (0: none)."""
    limit_cycle: bool = False
    """A permanent oscillation during which u leaves the input's range, or whose envelope
    stopped at a level (:func:`_level_limited`): the saturated loop's limit cycle, whose
    growth reads 1 whatever the gain past the ultimate point."""
    note: str | None = None
    """Why the reading is less certain than usual (e.g. the two frequencies disagree)."""
    overshoot_final: float = 0.0
    """The overshoot past the response's own final value, percent (see :func:`analyze`)."""

    @property
    def decays(self) -> bool:
        """Counts as a decaying run for the searches: no oscillation that persists (a
        windup swing the step settled from included)."""
        return self.verdict in ("none", "decaying", "hunting") or self.settled_saturated

    @property
    def settled_saturated(self) -> bool:
        """A windup swing the step settled from, not a limit cycle that persists (whose
        amplitude may lie inside a settling band)."""
        return self.verdict == "saturated" and not self.limit_cycle and (
            self.settling_time_2 is not None or self.settling_time_5 is not None)

    def metrics(self) -> dict[str, Any]:
        keys = ("overshoot", "rise_time", "settling_time_2", "settling_time_5",
                "steady_state_error", "iae", "u_peak", "u_tv", "u_noise", "sat_fraction")
        m = {k: getattr(self, k) for k in keys}
        if self.disturbance is not None:
            m["disturbance"] = self.disturbance
        return m

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def oscillation(ys: np.ndarray, t: np.ndarray, h: float, s: AnalysisSettings) -> Oscillation:
    """Verdict, frequency and growth per cycle from the turning points of ``ys``."""
    tp = turning_points(ys, h)
    if len(tp) < 3:
        return Oscillation("none", 0.0, None, max(0.0, (len(tp) - 1) / 2), False, None)
    swings = np.abs(np.diff(ys[tp]))
    times = t[tp]
    period = 2.0 * float(np.mean(np.diff(times)))
    cycles = len(swings) / 2.0
    # The growth is read on the later half of the oscillation: a saturated loop's limit
    # cycle is entered from the large swings of the step, and only its late cycles show
    # whether it persists (growth 1) or dies out.
    fit = swings[2 * s.skip_cycles:]
    late = max(2 * s.min_fit_cycles, int(s.late_fraction * len(fit)))
    start = 2 * s.skip_cycles + max(len(fit) - late, 0)
    if len(swings) - start < 2:
        start = 0
    fit = swings[start:]
    fit_times = times[start:]
    ongoing = (t[-1] - times[-1]) < period
    enough = len(fit) >= 2 * s.min_fit_cycles
    period = 2.0 * float(np.mean(np.diff(fit_times)))
    slope = np.polyfit(np.arange(len(fit)), np.log(fit), 1)[0]
    growth = float(math.exp(2.0 * slope))
    omega = 2.0 * math.pi / period
    window = (int(tp[start]), int(tp[-1]) + 1)
    lo, hi = s.permanent_band
    by_growth = "diverging" if growth > hi else "decaying" if growth < lo else "permanent"
    if not enough:
        # Too few cycles for the fit: it died out (decaying), or the run ended too soon.
        if ongoing:
            return Oscillation(by_growth, omega, growth, cycles, True, None, window)
        return Oscillation("decaying", omega, growth, cycles, False, None, window)
    if by_growth != "permanent":
        return Oscillation(by_growth, omega, growth, cycles, False, None, window)
    plateau = _plateau_fraction(ys, t, tp[start:], omega, s)
    verdict = "hunting" if plateau >= s.hunting_plateau_fraction else "permanent"
    return Oscillation(verdict, omega, growth, cycles, False, plateau, window,
                       _early_growth(swings, start))


def _early_growth(swings: np.ndarray, start: int) -> float | None:
    """The growth of the first cycle after the first peak (its three swings), where the
    late fit starts after it: a saturated loop meets its limit cycle within a cycle or two
    of the step, and the late fit only sees the level it stopped at."""
    if start < 2:
        return None
    return float(swings[2] / swings[0])


def _plateau_fraction(ys, t, tp, omega, s: AnalysisSettings) -> float:
    """Share of the oscillation's time spent nearly at rest (stick plateaus): slower than
    plateau_speed_fraction x the mean speed. A sine spends 8 % of its time there at 0.2;
    a stick-slip cycle most of it. The speed is read through a low-pass at
    plateau_lowpass_factor x the oscillation frequency: sharp enough for the slips, smooth
    enough that noise does not hide the plateaus."""
    a, b = tp[0], tp[-1]
    if b - a < 3:
        return 0.0
    dt = t[1] - t[0]
    smooth = lowpass(ys, s.plateau_lowpass_factor * omega / (2 * math.pi), dt)
    speed = np.abs(np.gradient(smooth[a:b + 1], dt))
    return float(np.mean(speed < s.plateau_speed_fraction * np.mean(speed)))


def _first_crossing(y: np.ndarray, level: float, sign: float) -> int | None:
    idx = np.flatnonzero(sign * (y - level) >= 0)
    return int(idx[0]) if len(idx) else None


def _settling(ys: np.ndarray, t: np.ndarray, x_ref: float, band: float) -> float | None:
    outside = np.flatnonzero(np.abs(ys - x_ref) > band)
    if len(outside) == 0:
        return 0.0
    last = outside[-1]
    if last >= len(ys) - 1:
        return None  # still outside at the end: not settled
    return float(t[last + 1] - t[0])


def analyze(trace: Any, settings: AnalysisSettings = AnalysisSettings(),
            u_range: tuple[float, float] | None = None) -> Response:
    """Read one experiment's trace as an engineer reads a scope: the verdict, the
    oscillation, the overshoot M (eq. 3.3) and the metrics of Section 4.

    Parameters
    ----------
    trace : Trace
        One experiment's record (:func:`pilead_fmi.loop.simulate`, a runner, a log).
    settings : AnalysisSettings
        The thresholds that decide what the response shows.
    u_range : (float, float), optional
        The drive's range: the saturated fraction counts u beyond it, and a permanent
        oscillation during which u leaves it is the saturated loop's limit cycle.

    Returns
    -------
    Response
        ``verdict`` (none, decaying, permanent, diverging, hunting or aborted),
        ``omega_osc`` in rad/s, ``growth`` per cycle, ``overshoot`` M in percent, rise and
        settling times, IAE, and the control effort.

    Examples
    --------
    >>> from pilead_fmi import Controller, Experiment, open_plant
    >>> runner, setup = open_plant()
    >>> run = Experiment(Controller.pi_lead(450, 0.31, 0.031), 0.01, 2.0, u_ff=setup.u_ff)
    >>> r = analyze(runner.run(run, index=0, seed=1), u_range=setup.u_range)
    >>> r.verdict, 5 < r.overshoot < 15         # the PI-Lead of eq. (4.2), Fig. 8
    ('none', True)
    >>> runner.close()
    """
    s = settings
    exp = trace.experiment
    dt = trace.dt
    k0, t, y, u = _window(trace)
    step = exp.step_size
    sign = 1.0 if step >= 0 else -1.0
    sigma = noise_sigma(trace.y_measured[np.isfinite(trace.y_measured)])
    if len(y) < 8:
        return _empty(trace, sigma)
    # The step's own oscillation is read before any disturbance arrives.
    n_step = len(y) if not exp.disturbance else max(int(np.sum(t < exp.disturbance.start)), 8)
    reading = _read_oscillation(y[:n_step], t[:n_step], dt, sigma, abs(step), s)
    osc, ys, h = reading.osc, reading.ys, reading.h
    if n_step < len(y):
        ys = np.concatenate([ys, lowpass(y, reading.cutoff, dt)[n_step:]])
    # A multisine keeps the output moving by design: its envelope says nothing of the drive.
    excited = exp.excitation is not None
    verdict, growth, why, limit_cycle = _oscillation_verdict(osc, u, u_range, excited, s)
    overshoot, peak_time = _overshoot(ys, t, n_step, exp, sign, h)
    overshoot_final = _overshoot_from(ys, exp.x0, float(np.mean(ys[-max(
        int(s.rest_fraction * len(ys)), 2):])), h)
    rise = _rise_time(ys, t, exp, sign)
    floor = s.band_noise_sigmas * sigma
    settle = [_settling(ys, t, exp.x_ref, max(b * abs(step), floor)) for b in s.settle_bands]

    n_rest = max(int(s.rest_fraction * len(y)), 2)
    e = trace.e[k0:k0 + len(y)]
    finite_u = trace.u[np.isfinite(trace.u)]
    sat = None
    if u_range is not None and len(finite_u):
        sat = float(np.mean((finite_u < u_range[0]) | (finite_u > u_range[1])))
        # Windup needs an integrator: a P loop's clipped step is read as it is.
        if why is None and _may_wind_up(verdict, peak_time, exp, excited):
            verdict, why = _windup(u, t, peak_time, overshoot, u_range, s, verdict)
    verdict = "aborted" if trace.aborted else verdict
    return Response(
        verdict=verdict, reason=trace.aborted or why, omega_osc=reading.omega, growth=growth,
        cycles=osc.cycles, needs_longer=osc.needs_longer and not trace.aborted, noise=sigma,
        overshoot=float(overshoot), peak_time=peak_time, rise_time=rise,
        settling_time_2=settle[0], settling_time_5=settle[1],
        steady_state_error=float(np.mean(exp.x_ref - y[-n_rest:])),
        iae=float(np.sum(np.abs(e)) * dt),
        u_peak=float(np.max(np.abs(finite_u))) if len(finite_u) else math.nan,
        u_tv=float(np.sum(np.abs(np.diff(finite_u)))),
        u_noise=noise_sigma(u[-n_rest:][np.isfinite(u[-n_rest:])]),
        sat_fraction=sat,
        disturbance=_disturbance(exp, t, ys, sigma, s) if exp.disturbance else None,
        omega_spectral=reading.omega_spectral, limit_cycle=limit_cycle, note=reading.note,
        overshoot_final=overshoot_final,
    )


def _window(trace: Any) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """The tick of the step and t, y, u from it on, up to a non-finite output (a run
    stopped on one is read up to it)."""
    exp = trace.experiment
    k0 = min(exp.step_tick(trace.dt), max(trace.n - 1, 0))
    t = trace.t[k0:]
    y = trace.y_measured[k0:]
    u = trace.u[k0:]
    finite = np.flatnonzero(~np.isfinite(y))
    if len(finite):  # a run stopped on a non-finite output is read up to it
        t, y, u = t[:finite[0]], y[:finite[0]], u[:finite[0]]
    return k0, t, y, u


def _oscillation_verdict(osc: Oscillation, u: np.ndarray, u_range: tuple[float, float] | None,
                         excited: bool, s: AnalysisSettings
                         ) -> tuple[Verdict, float | None, str | None, bool]:
    """The oscillation's verdict, growth, why (where the drive limits it) and whether it is
    the saturated loop's limit cycle: u beyond the drive's range during a permanent
    oscillation, or an envelope that stops at a level (:func:`_level_limited`)."""
    fa, fb = osc.fit
    limit_cycle = bool(u_range is not None and fb > fa and osc.verdict == "permanent" and np.any(
        (u[fa:fb] < u_range[0]) | (u[fa:fb] > u_range[1])))
    verdict, growth, why = osc.verdict, osc.growth, None
    if not limit_cycle and not excited:
        verdict, growth, why = _level_limited(osc, s)
        limit_cycle = why is not None
    return verdict, growth, why, limit_cycle


def _overshoot(ys: np.ndarray, t: np.ndarray, n_step: int, exp: Any, sign: float,
               h: float) -> tuple[float, float | None]:
    """Overshoot M, eq. (3.3), and the time of its peak: the first peak after the first
    crossing of the reference, in the step's own part of the run (a press's release must
    not count as the step's peak)."""
    k_cross = _first_crossing(ys[:n_step], exp.x_ref, sign)
    step = exp.step_size
    if k_cross is None or step == 0:
        return 0.0, None
    tp = turning_points(ys[:n_step], h)
    after = tp[tp >= k_cross]
    k_peak = int(after[0]) if len(after) else \
        k_cross + int(np.argmax(sign * ys[k_cross:n_step]))
    return 100.0 * (ys[k_peak] - exp.x_ref) / step, float(t[k_peak] - t[0])


def _rise_time(ys: np.ndarray, t: np.ndarray, exp: Any, sign: float) -> float | None:
    """From 10 % to 90 % of the step; None where it does not reach both."""
    k10 = _first_crossing(ys, exp.x0 + 0.1 * exp.step_size, sign)
    k90 = _first_crossing(ys, exp.x0 + 0.9 * exp.step_size, sign)
    return float(t[k90] - t[k10]) if k10 is not None and k90 is not None else None


def _may_wind_up(verdict: Verdict, peak_time: float | None, exp: Any, excited: bool) -> bool:
    """Whether a step response could be a windup swing: it settles or decays, it peaked,
    its controller has an integrator (a P loop's clipped step is read as it is), and no
    multisine drives it."""
    return (verdict in ("none", "decaying") and peak_time is not None
            and exp.controller.kind != "P" and not excited)


def _level_limited(osc: Oscillation, s: AnalysisSettings) -> tuple[Verdict, float | None,
                                                                    str | None]:
    """A saturated loop's limit cycle read from the envelope alone: the late cycles hold
    their amplitude (growth within ``limit_cycle_tolerance`` of 1) while the earlier ones
    grew or decayed outside the permanent band. A linear loop's envelope changes by the
    same factor every cycle; one that stops at a level has met an amplitude the drive sets
    (a clip or a slew limit inside the declared range, where u itself shows nothing).

    Entered from below (the early cycles grew), the loop's small-signal growth is the early
    one, past the ultimate point: ``diverging`` at that growth. Entered from above (from
    the step's clipped transient), the linear loop's growth cannot be read: ``saturated``.
    Returns (verdict, growth, why); why is None where the envelope is a linear one."""
    g, early = osc.growth, osc.early_growth
    if osc.verdict != "permanent" or g is None or early is None or \
            abs(g - 1.0) > s.limit_cycle_tolerance:
        return osc.verdict, g, None
    lo, hi = s.permanent_band
    if early > hi:
        return "diverging", early, (f"the envelope grew by {early:.3g} a cycle, then held its "
                                    "amplitude: the drive limits it")
    if early < lo:
        return "saturated", g, (f"the envelope shrank by {early:.3g} a cycle, then held its "
                                "amplitude: a limit cycle the drive's saturation sets")
    return osc.verdict, g, None


def _windup(u: np.ndarray, t: np.ndarray, peak_time: float, overshoot: float,
            u_range: tuple[float, float], s: AnalysisSettings,
            verdict: Verdict) -> tuple[Verdict, str | None]:
    """A windup swing: the step overshoots by ``windup_overshoot`` % or more while u lies
    beyond the drive's range for ``windup_saturation`` of the ticks up to its peak."""
    if overshoot < s.windup_overshoot:
        return verdict, None
    upto = u[:int(np.searchsorted(t - t[0], peak_time)) + 1]
    upto = upto[np.isfinite(upto)]
    if not len(upto):
        return verdict, None
    beyond = float(np.mean((upto < u_range[0]) | (upto > u_range[1])))
    if beyond < s.windup_saturation:
        return verdict, None
    return "saturated", (f"a windup swing: the step overshoots {overshoot:.3g} % while u lies "
                         f"beyond the drive's range for {100 * beyond:.3g} % of the ticks up "
                         "to its peak")


def _overshoot_from(ys: np.ndarray, x0: float, final: float, h: float) -> float:
    """The overshoot past the final value, in percent of the move to it: the first peak
    after the first crossing of the final value. A P loop stopped short of the reference by
    friction overshoots its own final value as a linear loop overshoots the reference."""
    move = final - x0
    if abs(move) <= h:
        return 0.0
    sign = 1.0 if move > 0 else -1.0
    k = _first_crossing(ys, final, sign)
    if k is None:
        return 0.0
    tp = turning_points(ys[k:], h)
    k_peak = k + (int(tp[0]) if len(tp) else int(np.argmax(sign * ys[k:])))
    return float(max(100.0 * (ys[k_peak] - final) / move, 0.0))


@dataclasses.dataclass(frozen=True)
class _Reading:
    osc: Oscillation
    ys: np.ndarray  # the output through the low-pass the oscillation was read on
    cutoff: float  # Hz
    h: float  # the turning points' hysteresis
    omega: float  # the oscillation frequency reported, rad/s
    omega_spectral: float  # the spectral peak of the fitted cycles, rad/s (0: none)
    note: str | None


MIN_EARLY_SAMPLES = 64
"""The shortest first part of a response whose spectrum is looked at for the step's own
ringing (:func:`_read_oscillation`)."""


def _read_oscillation(y: np.ndarray, t: np.ndarray, dt: float, sigma: float, step: float,
                      s: AnalysisSettings) -> _Reading:
    """The oscillation of a step response, at whatever frequency it comes.

    The spectrum of the response picks the low-pass first: a cutoff of lowpass_factor x
    the strongest oscillation that the turning points could see (a swing above the
    hysteresis), over the whole response, over its later half (where a limit cycle
    stands alone once the step's transient has gone) and over its first half, quarter, ...
    (where a short ringing of the step stands out before it dies away), never below
    lowpass_hz. A sustained
    oscillation smaller than 2 % of the step but well above the noise lowers the hysteresis
    to its own amplitude, so that its cycles are not merged. The turning points' frequency
    is then checked against the spectral peak of the very cycles they fitted, where the
    oscillation is sustained.
    """
    f_max = s.max_frequency_fraction / dt
    h_noise = s.hysteresis_sigmas * sigma
    h = max(h_noise, s.hysteresis_fraction * step)
    half = len(y) // 2
    peaks = [spectral_peak(y, dt, f_max), spectral_peak(y[half:], dt, f_max)]
    # The step's own ringing sits at the start of the window, where the Hann taper is nil,
    # and a short one is diluted by the whole run: it is looked for in the first half,
    # quarter, ... of the response too, down to MIN_EARLY_SAMPLES. A ringing keeps its
    # frequency from one of these windows to the next; what a short window makes of the
    # step's own shape moves with the window's length, and is no oscillation.
    early = []
    n = half
    while n >= MIN_EARLY_SAMPLES:
        early.append(spectral_peak(y[:n], dt, f_max, interior=True))
        n //= 2
    for longer, shorter in zip(early, early[1:], strict=False):
        if longer[0] > 0 and abs(shorter[0] / longer[0] - 1) <= s.frequency_tolerance:
            peaks += [longer, shorter]
    seen = [w for w, amp in peaks if 2 * amp > h]
    cutoff = max([s.lowpass_hz] + [s.lowpass_factor * w / (2 * math.pi) for w in seen])
    w_late, amp_late = peaks[1]
    if amp_late > h_noise and 2 * amp_late > h:
        h = max(h_noise, min(h, amp_late))
    ys = lowpass(y, cutoff, dt)
    osc = oscillation(ys, t, h, s)
    if s.lowpass_factor * osc.omega / (2 * math.pi) > cutoff:
        cutoff = s.lowpass_factor * osc.omega / (2 * math.pi)
        ys = lowpass(y, cutoff, dt)
        osc = oscillation(ys, t, h, s)
    a, b = osc.fit
    # Only a sustained oscillation's frequency counts (omega_gc_bar, Tu); a decaying one
    # holds too few cycles for the spectrum to be sharper than the turning points.
    if osc.verdict not in ("permanent", "diverging", "hunting") or b - a < 16:
        return _Reading(osc, ys, cutoff, h, osc.omega, 0.0, None)
    cycles = max(osc.cycles, 1.0)
    w_spec, _ = spectral_peak(y[a:b], dt, f_max, cycles=min(2.0, 0.5 * cycles))
    if w_spec <= 0 or abs(w_spec / osc.omega - 1) <= s.frequency_tolerance:
        return _Reading(osc, ys, cutoff, h, osc.omega, w_spec, None)
    note = (f"the turning points read {osc.omega:.4g} rad/s, the spectrum of the same "
            f"cycles {w_spec:.4g} rad/s: taking the spectrum's")
    return _Reading(osc, ys, cutoff, h, w_spec, w_spec, note)


def _disturbance(exp: Any, t: np.ndarray, ys: np.ndarray, sigma: float,
                 s: AnalysisSettings) -> dict[str, float | None]:
    """Peak deviation while pressed and after release, recovery to the 2 % band, IAE."""
    p = exp.disturbance
    dev = ys - exp.x_ref
    pressed = (t >= p.start) & (t < p.end)
    released = t >= p.end
    band = max(s.settle_bands[0] * abs(exp.step_size), s.band_noise_sigmas * sigma)
    recovery = None
    if released.any():
        r = _settling(ys[released], t[released], exp.x_ref, band)
        recovery = r
    dt = t[1] - t[0] if len(t) > 1 else 0.0
    during = pressed | released
    return {
        "peak_pressed": float(np.max(np.abs(dev[pressed]))) if pressed.any() else None,
        "peak_released": float(np.max(np.abs(dev[released]))) if released.any() else None,
        "recovery_time": recovery,
        "iae": float(np.sum(np.abs(dev[during])) * dt),
    }


def _empty(trace: Any, sigma: float) -> Response:
    """The reading of a run too short to read (stopped within its first ticks)."""
    return Response(
        verdict="aborted" if trace.aborted else "none", reason=trace.aborted, omega_osc=0.0,
        growth=None, cycles=0.0, needs_longer=False, noise=sigma, overshoot=0.0,
        peak_time=None, rise_time=None, settling_time_2=None, settling_time_5=None,
        steady_state_error=math.nan, iae=0.0, u_peak=math.nan, u_tv=0.0, u_noise=math.nan,
        sat_fraction=None)


def zeta_from_overshoot(M: float) -> float:
    """Damping ratio of the dominant pole pair from the overshoot M (a fraction), by
    inverting eq. (3.4), M = exp(-pi zeta / sqrt(1 - zeta^2))."""
    if M <= 0:
        return 1.0
    L = math.log(M)
    return -L / math.sqrt(math.pi**2 + L * L)


def phase_margin_deg(zeta: float) -> float:
    """The phase margin of a pole pair of damping zeta, eq. (3.5), in degrees."""
    return math.degrees(math.atan(2 * zeta / math.sqrt(math.sqrt(1 + 4 * zeta**4) - 2 * zeta**2)))
