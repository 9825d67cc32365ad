"""The robustness experiment's excitation: a multisine around the loop's crossover, its
grid, phases and amplitude. The design; :mod:`pilead_fmi.robustness` reads the response."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import CannotFinish, InputError

__all__ = ["MODES", "Amplitude", "Multisine", "RobustnessSettings", "amplitude",
           "crossover_estimate", "design", "discarded_periods", "random_phases",
           "refined_design", "tone_grid"]


@dataclasses.dataclass(frozen=True)
class RobustnessSettings:
    """The design of the robustness experiment and its reading.

    tones_per_decade : density of the logarithmic grid where the harmonics allow it. 20 a
        decade (12 % apart) puts three tones in the peak of |S| of a loop with Ms = 2 and
        reads Ms to well under 1 % with the parabola of :func:`margins`.
    lowest : the period's fundamental, the lowest tone, as a fraction of the estimated
        crossover omega_c. A tenth lies where |L| is large and shows the low-frequency
        slope; it also sets the period T_w = 2 pi / (lowest omega_c), and with it the
        spacing 0.1 omega_c of the harmonics, which is what allows 20 tones a decade from
        0.8 omega_c up.
    highest : the highest tone as a fraction of the sample rate (a quarter: at four samples
        a period a tone is still a tone, and the -180 deg crossing of every loop tuned here
        lies far below it).
    periods : periods averaged after the transient; at least 2, so that the spread across
        them measures the noise.
    transient_settlings : the transient left out lasts at least one period, and at least this
        many 2 % settling times of the loop's own step response (after two, the start-up
        transient is down to 0.04 %).
    rise_product : omega_c t_r of a loop with a dominant pole pair: 1.0 at zeta = 0, 1.3 at
        zeta = 0.5, 1.4 at zeta = 0.7 (t_r the 10-90 % rise time). The estimate only places
        the grid; it is no result.
    s_max : the input is sized for |S| up to this (a loop with Ms above 2 is already poorly
        damped): S w has about the crest factor of w (both sums of many random-phase
        tones), so its peak is at most about s_max times the peak of w.
    range_fraction : S w and the controller's own noise stay within this fraction of the
        room between the rest input and the nearer limit of the input's range.
    noise_sigmas : the controller's own noise on u is budgeted at this many of its standard
        deviations at rest.
    min_snr : a point whose |L| is less than this many standard errors of L (from the noise)
        is left out: a standard error of a tenth of |L| moves its phase by 6 deg, more than
        one point should decide. High up, where |L| is far below 1, S is near 1 and L
        drowns in the noise of S: those points go.
    pool : the noise variance of S at a tone is pooled with this many neighbours on either
        side: the noise spectrum is smooth, and (periods - 1) degrees of freedom alone would
        make the threshold itself random.
    max_halvings : a run that leaves the envelope or saturates the input is repeated with
        half the amplitude, at most this many times.
    mc_draws, mc_seed : the uncertainties come from this many Monte-Carlo draws of the
        per-point noise, seeded (a replay gives the same numbers); 100 draws give each
        standard deviation to about 7 %.
    max_period : the longest period, s: a crossover estimate so low that the period would be
        longer means the loop's step response is no guide.
    phase_seed, phase_draws : the tones' random phases (:func:`random_phases`).
    travel_probe, travel_fraction : where a run leaves the travel, a short run (the transient
        and one period) at ``travel_probe`` of the amplitude measures the position swing, and
        the amplitude is scaled so that the swing fills ``travel_fraction`` of the room from
        the operating point to the nearer end of the travel (a linear loop's swing scales
        with the amplitude; half leaves room for the periods' crest factors and the step's
        own overshoot).
    refine_ratio, refine_spacing, refine_periods : a used point whose |L| exceeds
        both neighbours' and their mean by more than ``refine_ratio`` is a sharp peak (a
        resonance of damping 0.03 is 6 % wide, half the grid's 12 % spacing, and the grid
        steps over it: a gain margin 3.7 dB off); the band between its neighbours is measured
        again in a second run, every harmonic of a period whose harmonics lie
        ``refine_spacing`` of the peak apart, over ``refine_periods`` periods.
    refine_sigmas : the peak's excess over ``refine_ratio`` x its neighbours' mean must
        exceed this many standard deviations of that excess (the points' noise and
        distortion): at an SNR of 20 a point of a smooth |L| stands 10 % above its
        neighbours' mean one time in a few dozen, and the second run then finds no peak.
    refine_floor : a peak whose neighbours both have |L| at least this is left to the
        coarse grid: from neighbour to neighbour |S| <= 1 / (|L| - 1) = 0.5 there, below
        any Ms, and |L| crosses neither 1 (a gain crossover) nor the negative real axis
        inside the unit circle (a gain margin), so no margin lies in the band. Far below
        the crossover, where |L| is tens, a plant's distortion (a drive that slews,
        friction) makes such zig-zag peaks, and their second run, every harmonic 1 %
        apart, costs 30 s periods (the lead-screw axis's ZN-PID: 120 s of plant time for
        margins that did not move).
    distortion_note : a median nonlinear distortion above this fraction of |S| between half
        the crossover and twice the phase crossing is reported: the margins are then those of
        the plant's best linear approximation at this excitation, and change with its
        amplitude (friction does this).
    """

    tones_per_decade: float = 20.0
    lowest: float = 0.1
    highest: float = 0.25
    periods: int = 5
    transient_settlings: float = 2.0
    rise_product: float = 1.3
    s_max: float = 2.0
    range_fraction: float = 0.8
    noise_sigmas: float = 4.0
    min_snr: float = 10.0
    pool: int = 1
    max_halvings: int = 3
    mc_draws: int = 100
    mc_seed: int = 0
    max_period: float = 30.0
    phase_seed: int = 0
    phase_draws: int = 8
    distortion_note: float = 0.02
    travel_probe: float = 0.125
    travel_fraction: float = 0.5
    refine_ratio: float = 1.1
    refine_spacing: float = 0.01
    refine_periods: int = 3
    refine_sigmas: float = 2.0
    refine_floor: float = 3.0

    def __post_init__(self) -> None:
        if self.periods < 2:
            raise InputError(f"the robustness experiment needs at least 2 periods averaged "
                             f"(got {self.periods})")
        if not (0 < self.lowest < 1 and 0 < self.highest <= 0.5 and self.tones_per_decade > 0):
            raise InputError("robustness grid: lowest in (0, 1), highest in (0, 0.5], "
                             "tones_per_decade > 0")

    def to_json(self) -> dict[str, Any]:
        """The settings as a JSON object."""
        return dataclasses.asdict(self)


MODES: Mapping[str, RobustnessSettings | None] = {
    "full": RobustnessSettings(),
    "quick": RobustnessSettings(tones_per_decade=10.0, lowest=0.2, periods=3),
    "off": None,
}
"""``--robustness``: ``full`` (20 tones a decade from a tenth of the crossover, five periods
averaged), ``quick`` for batch (10 a decade from a fifth, hence half the period, and three
periods), ``off``."""


# -- the excitation ------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Multisine:
    """w[k] = amplitude * sum_i cos(2 pi h_i (k - start) / period + phi_i) from tick ``start``
    on (0 before): a periodic multisine whose tones lie on harmonics h_i of its period.

    start : the tick at which it begins.
    period : ticks per period N.
    harmonics : the harmonic index of each tone (tone i at h_i / (N dt) Hz).
    amplitude : the amplitude of every tone, V.
    phases : the phase of each tone, rad.
    """

    start: int
    period: int
    harmonics: tuple[int, ...]
    amplitude: float
    phases: tuple[float, ...]

    def __post_init__(self) -> None:
        h = self.harmonics
        if not (isinstance(self.start, int) and self.start >= 0 and isinstance(self.period, int)
                and self.period >= 8):
            raise InputError("a multisine needs integer start >= 0 and period >= 8 ticks")
        if len(h) == 0 or len(h) != len(self.phases) or min(h) < 1 or max(h) >= self.period // 2 \
                or list(h) != sorted(set(h)):
            raise InputError("multisine harmonics must be distinct, increasing, in "
                             "[1, period / 2), one phase each")
        if not (math.isfinite(self.amplitude) and self.amplitude > 0):
            raise InputError(f"multisine amplitude must be positive (got {self.amplitude})")

    def one_period(self) -> np.ndarray:
        """One period of w (N samples), exactly periodic."""
        X = np.zeros(self.period // 2 + 1, dtype=np.complex128)
        X[list(self.harmonics)] = 0.5 * self.period * self.amplitude * np.exp(
            1j * np.asarray(self.phases))
        return np.fft.irfft(X, self.period)

    def profile(self, n: int) -> np.ndarray:
        """w over ``n`` ticks: zero before ``start``, then whole periods repeated."""
        w = np.zeros(n)
        if n > self.start:
            reps = -(-(n - self.start) // self.period)
            w[self.start:] = np.tile(self.one_period(), reps)[:n - self.start]
        return w

    def omegas(self, dt: float) -> np.ndarray:
        """The tones' frequencies, rad/s."""
        return 2.0 * math.pi * np.asarray(self.harmonics, dtype=np.float64) / (self.period * dt)

    def scaled(self, factor: float) -> Multisine:
        """The same multisine with every tone's amplitude times ``factor``."""
        return dataclasses.replace(self, amplitude=self.amplitude * factor)

    def to_json(self) -> dict[str, Any]:
        """The multisine as a JSON object (``Experiment.to_json``'s ``excitation``)."""
        return {"kind": "multisine", "start": self.start, "period": self.period,
                "harmonics": list(self.harmonics), "amplitude": self.amplitude,
                "phases": list(self.phases)}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Multisine:
        """The multisine of :meth:`to_json`; InputError names what is wrong."""
        try:
            return cls(int(d["start"]), int(d["period"]), tuple(int(h) for h in d["harmonics"]),
                       float(d["amplitude"]), tuple(float(p) for p in d["phases"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"bad multisine excitation {dict(d)}: {exc}") from None


def crossover_estimate(rise_time: float, settings: RobustnessSettings) -> float:
    """A first estimate of the crossover omega_c (rad/s) from a step response's 10-90 % rise
    time t_r: omega_c ~ rise_product / t_r, as for a dominant pole pair.

    A step that saturates the input rises slower and gives a lower estimate: the grid then
    starts lower and is denser at the crossover, never coarser.

    Parameters
    ----------
    rise_time : the 10-90 % rise time t_r of the loop's step response, s.
    settings : ``rise_product`` is omega_c t_r.

    Returns
    -------
    The estimate of omega_c, rad/s; CannotFinish without a rise time.
    """
    if not (rise_time and math.isfinite(rise_time) and rise_time > 0):
        raise CannotFinish("robustness: the loop's step response has no rise time to place the "
                           "frequency grid by")
    return settings.rise_product / rise_time


def tone_grid(omega_c: float, dt: float, settings: RobustnessSettings) -> tuple[int, np.ndarray]:
    """The period N (ticks) and the harmonics of the tones.

    The fundamental is ``lowest`` x omega_c; the tones lie on a logarithmic grid of
    ``tones_per_decade`` from it up to ``highest`` of the sample rate, each rounded to the
    nearest harmonic, and every harmonic once where the grid is denser than the harmonics.

    Parameters
    ----------
    omega_c : the estimated crossover, rad/s.
    dt : the tick, s.
    settings : ``lowest``, ``highest``, ``tones_per_decade`` and ``max_period``.

    Returns
    -------
    N, the period in ticks, and the increasing harmonic indices of the tones.
    """
    period_s = 2.0 * math.pi / (settings.lowest * omega_c)
    if period_s > settings.max_period:
        raise CannotFinish(f"robustness: a crossover estimate of {omega_c:.3g} rad/s asks for a "
                           f"period of {period_s:.3g} s (at most {settings.max_period:g} s): the "
                           "loop's step response is too slow to place the grid by")
    N = int(round(period_s / dt))
    h_max = int(math.floor(settings.highest * N))
    if h_max < 2:
        raise CannotFinish(f"robustness: a crossover estimate of {omega_c:.3g} rad/s lies too "
                           "close to the sample rate for a frequency grid")
    n = int(math.floor(settings.tones_per_decade * math.log10(h_max))) + 1
    grid = np.round(10.0 ** (np.arange(n) / settings.tones_per_decade)).astype(np.int64)
    return N, np.unique(grid[(grid >= 1) & (grid <= h_max)])


def random_phases(harmonics: Sequence[int], period: int, settings: RobustnessSettings
                  ) -> np.ndarray:
    """Random phases, uniform in [0, 2 pi), seeded (``phase_seed``): of ``phase_draws``
    draws the one whose multisine has the lowest crest factor.

    Random phases make the multisine Gaussian-like, so that the plant's nonlinear distortion
    at the tones is as large as, and as random as, on the free harmonics between them: what
    :func:`frequency_response` reads it from (Pintelon and Schoukens' best linear
    approximation). Schroeder's phases sweep the tones like a chirp instead: on a plant with
    friction they give a different linear approximation than every random draw (measured
    on the built-in actuator: the PI's phase margin 1.5 standard deviations off the mean
    of eight random draws), and on a sparse logarithmic grid no lower crest factor (3.7
    against 3.5-3.8 for the best of eight random draws).

    Parameters
    ----------
    harmonics : the tones' harmonic indices.
    period : the period N, ticks.
    settings : ``phase_seed`` and ``phase_draws``.

    Returns
    -------
    The phases, rad, one per tone.
    """
    rng = np.random.default_rng(settings.phase_seed)
    best, best_crest = None, math.inf
    for _ in range(settings.phase_draws):
        phases = rng.uniform(0.0, 2.0 * math.pi, len(harmonics))
        w = Multisine(0, period, tuple(int(x) for x in harmonics), 1.0,
                      tuple(float(p) for p in phases)).one_period()
        crest = float(np.max(np.abs(w)) / np.sqrt(np.mean(w * w)))
        if crest < best_crest:
            best, best_crest = phases, crest
    assert best is not None
    return best


@dataclasses.dataclass(frozen=True)
class Amplitude:
    """The chosen tone amplitude (V) and why."""

    value: float
    peak: float  # the peak of w, V
    rms: float  # the rms of w, V
    why: str


def amplitude(unit: Multisine, u0: float, u_range: tuple[float, float], sigma_u: float,
              settings: RobustnessSettings, range_source: str = "the input's range",
              periods: int | None = None, unit_name: str = "V") -> Amplitude:
    """The tone amplitude: the largest for which the input stays inside its range.

    s_max x peak(w) + noise_sigmas x sigma_u <= range_fraction x room, where room is the
    distance from the rest input u0 to the nearer limit of ``u_range``: the excitation
    reaches u through S (|S| up to s_max), on top of the controller's own noise (sigma_u,
    the standard deviation of u at rest). The largest amplitude gives the best signal to
    noise; the predicted per-tone SNR at |S| = 1 (white noise of sigma_u, averaged over the
    periods) goes into the reason, with a warning where it falls short of ``min_snr``.

    Parameters
    ----------
    unit : the multisine with amplitude 1 V per tone.
    u0 : the input at rest at the operating point, V.
    u_range : the input's range, V (known, or the effort the procedure already used).
    sigma_u : standard deviation of u at rest, V.
    settings : the experiment's settings.
    range_source : what ``u_range`` is, for the reason.
    periods : periods averaged (default ``settings.periods``).
    unit_name : the input's unit, for the messages.
    """
    V = unit_name
    lo, hi = u_range
    room = min(u0 - lo, hi - u0)
    noise = settings.noise_sigmas * sigma_u
    w1 = unit.one_period()
    peak1, rms1 = float(np.max(np.abs(w1))), float(np.sqrt(np.mean(w1 * w1)))
    budget = settings.range_fraction * room - noise
    if not budget > 0:
        raise CannotFinish(
            f"robustness: no room for an excitation: {100 * settings.range_fraction:g} % of "
            f"the {room:.3g} {V} from the rest input u0 = {u0:.4g} {V} to the nearer limit of "
            f"{range_source} [{lo:.4g}, {hi:.4g}] {V}, less {settings.noise_sigmas:g} sigma of "
            f"the controller's own noise on u ({noise:.3g} {V}), leaves nothing")
    a = budget / (settings.s_max * peak1)
    P = periods or settings.periods
    se = 2.0 * sigma_u / math.sqrt(unit.period * P)  # of a tone's amplitude, white noise
    snr = a / se if se > 0 else math.inf
    why = (f"{a:.3g} {V} a tone ({len(unit.harmonics)} tones, rms {a * rms1:.3g} {V}, peak "
           f"{a * peak1:.3g} {V}): {settings.s_max:g} x the peak plus {settings.noise_sigmas:g} "
           f"sigma of u at rest ({sigma_u:.3g} {V}) fill {100 * settings.range_fraction:g} % of "
           f"the {room:.3g} {V} from u0 = {u0:.4g} {V} to the nearer limit of {range_source} "
           f"[{lo:.4g}, {hi:.4g}] {V}; predicted SNR at |S| = 1: "
           + (f"{snr:.3g}" if math.isfinite(snr) else "no noise"))
    if snr < settings.min_snr:
        why += f", below {settings.min_snr:g}: points will be left out"
    return Amplitude(a, a * peak1, a * rms1, why)


def design(omega_c: float, dt: float, start: int, settings: RobustnessSettings) -> Multisine:
    """The multisine for a loop whose crossover is about ``omega_c``, with 1 V a tone.

    Parameters
    ----------
    omega_c : the estimated crossover, rad/s (:func:`crossover_estimate`).
    dt : the tick, s.
    start : the tick at which the excitation begins (the step has settled).
    settings : the grid (:func:`tone_grid`) and the phases (:func:`random_phases`).

    Returns
    -------
    The multisine at 1 V a tone: scale it by :func:`amplitude`'s value.
    """
    N, h = tone_grid(omega_c, dt, settings)
    return Multisine(int(start), N, tuple(int(x) for x in h), 1.0,
                     tuple(float(p) for p in random_phases(h, N, settings)))


def refined_design(bands: Sequence[tuple[float, float]], dt: float, start: int,
                   settings: RobustnessSettings) -> Multisine:
    """The multisine of the second, denser run over ``bands`` (rad/s), 1 V a tone: every
    harmonic inside them of a period whose harmonics lie ``refine_spacing`` x the lowest
    band's top apart (at most ``max_period``).

    Parameters
    ----------
    bands : the (lo, hi) bands around sharp peaks (:func:`pilead_fmi.robustness.sharp_peaks`).
    dt : the tick, s.
    start : the tick at which the excitation begins.
    settings : ``refine_spacing``, ``max_period``, the phases.
    """
    step = settings.refine_spacing * min(hi for _, hi in bands)
    period_s = min(2.0 * math.pi / step, settings.max_period)
    N = int(round(period_s / dt))
    d = 2.0 * math.pi / (N * dt)
    h = sorted({k for lo, hi in bands for k in range(max(1, math.ceil(lo / d)),
                                                      min(math.floor(hi / d), N // 2 - 1) + 1)})
    if not h:
        raise CannotFinish("robustness: the bands to refine hold no harmonic")
    return Multisine(int(start), N, tuple(h), 1.0,
                     tuple(float(p) for p in random_phases(h, N, settings)))


def discarded_periods(period: int, settling_ticks: float, settings: RobustnessSettings) -> int:
    """Periods left out as the transient: one, or as many as ``transient_settlings`` settling
    times of the loop's step response need.

    Parameters
    ----------
    period : the multisine's period N, ticks.
    settling_ticks : the 2 % settling time of the loop's step response, ticks.
    settings : ``transient_settlings``.
    """
    return max(1, math.ceil(settings.transient_settlings * settling_ticks / period))
