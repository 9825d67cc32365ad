"""How robust a tuned loop is, measured on the plant: the phase margin pm, the gain margin
gm, the peak sensitivity Ms, the delay margin and the crossover frequency omega_c of the
loop gain L = C G, without a model of G.

The experiment (run by :mod:`pilead_fmi.tuning` through the session like any other) holds
the closed loop at its operating point, a step to the reference that has settled, and adds
an excitation w to the plant input: u = C (r - y) + u_ff + w. From w to u the loop answers
with the input sensitivity

    S = U / W = 1 / (1 + L),   so   L = 1 / S - 1,

which needs neither the plant's output nor its noise model, only what the plant got (the
recorded u) and what was added (w). Everything here is a pure function of arrays and
settings, so a replayed log gives the same numbers bit for bit.

The excitation is a periodic multisine, every tone on a harmonic of its period: over whole
periods the discrete Fourier transform reads each tone without leakage, and one experiment
measures the whole frequency grid at once (stepped sines would pay a transient per
frequency: plant time is what a slow FMU and a bench engineer pay for). Averaging over
periods lowers the noise, and the spread across periods measures it per frequency.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import CannotFinish, InputError
from .spline import Spline

__all__ = ["MODES", "Amplitude", "FrequencyResponse", "MarginValues", "Margins", "Multisine",
           "RobustnessSettings", "amplitude", "crossover_estimate", "design",
           "discarded_periods", "estimate", "frequency_response", "margins", "random_phases",
           "rest", "tone_grid", "uncertainty"]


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
              periods: int | None = None) -> Amplitude:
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
    """
    lo, hi = u_range
    room = min(u0 - lo, hi - u0)
    noise = settings.noise_sigmas * sigma_u
    w1 = unit.one_period()
    peak1, rms1 = float(np.max(np.abs(w1))), float(np.sqrt(np.mean(w1 * w1)))
    budget = settings.range_fraction * room - noise
    if not budget > 0:
        raise CannotFinish(
            f"robustness: no room for an excitation: {100 * settings.range_fraction:g} % of "
            f"the {room:.3g} V from the rest input u0 = {u0:.4g} V to the nearer limit of "
            f"{range_source} [{lo:.4g}, {hi:.4g}] V, less {settings.noise_sigmas:g} sigma of "
            f"the controller's own noise on u ({noise:.3g} V), leaves nothing")
    a = budget / (settings.s_max * peak1)
    P = periods or settings.periods
    se = 2.0 * sigma_u / math.sqrt(unit.period * P)  # of a tone's amplitude, white noise
    snr = a / se if se > 0 else math.inf
    why = (f"{a:.3g} V a tone ({len(unit.harmonics)} tones, rms {a * rms1:.3g} V, peak "
           f"{a * peak1:.3g} V): {settings.s_max:g} x the peak plus {settings.noise_sigmas:g} "
           f"sigma of u at rest ({sigma_u:.3g} V) fill {100 * settings.range_fraction:g} % of "
           f"the {room:.3g} V from u0 = {u0:.4g} V to the nearer limit of {range_source} "
           f"[{lo:.4g}, {hi:.4g}] V; predicted SNR at |S| = 1: "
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


# -- the reading ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FrequencyResponse:
    """The input sensitivity S measured at the tones, with its noise and distortion.

    omega : the tones, rad/s.
    S : U / W averaged over the periods.
    se : the standard error of S from the noise (the spread across periods, pooled across
        neighbouring tones).
    sd_nl : the standard deviation of S from the plant's nonlinear distortion, read on the
        harmonics between the tones (see :func:`frequency_response`).
    coherence : |mean U|^2 / mean |U|^2 over the periods, per tone (1: no noise).
    snr : the signal-to-noise ratio of L: |L| / (se / |S|^2).
    used : the points at or above the SNR threshold.
    """

    omega: np.ndarray
    S: np.ndarray
    se: np.ndarray
    sd_nl: np.ndarray
    coherence: np.ndarray
    snr: np.ndarray
    used: np.ndarray

    @property
    def L(self) -> np.ndarray:
        """The loop gain L = 1 / S - 1."""
        return 1.0 / self.S - 1.0

    @property
    def sd(self) -> np.ndarray:
        """The standard deviation of S from noise and distortion together."""
        return np.hypot(self.se, self.sd_nl)

    @property
    def distortion(self) -> np.ndarray:
        """The nonlinear distortion relative to |S|."""
        return self.sd_nl / np.abs(self.S)


def frequency_response(u: np.ndarray, excitation: Multisine, discard: int, periods: int,
                       dt: float, settings: RobustnessSettings) -> FrequencyResponse:
    """S = U / W from the recorded input u (what the plant got) over ``periods`` whole periods
    after ``discard`` left out as the transient.

    The spectra are taken period by period at the harmonics of the period (no window:
    every tone lies on a bin), S_p = U_p / W at each tone, and averaged. The spread of S_p
    across the periods is the noise: its variance, pooled over ``pool`` neighbours on
    either side and divided by the number of periods, is the variance of the mean.

    A nonlinear plant (friction, a varying motor constant) also answers at harmonics it was
    not excited at, and as much at the tones themselves, where it shifts S the same in every
    period, invisible to the spread. Its level at a tone is read on the harmonics between the
    tone's neighbours that carry no tone (their mean |U|^2 less the noise's share), as for
    the best linear approximation of a nonlinear system (Pintelon and Schoukens); a tone
    with no free harmonic beside it (at the low end every harmonic carries one) takes the
    level of the nearest tone that has one, relative to |S| (the distortion is a disturbance
    at the plant input, and reaches u through S).

    Parameters
    ----------
    u : the recorded plant input, V, one sample a tick from the run's start.
    excitation : the multisine the run added to u.
    discard, periods : periods left out as the transient, and periods read after them.
    dt : the tick, s.
    settings : ``pool`` and ``min_snr``.

    Returns
    -------
    The :class:`FrequencyResponse` at the tones; CannotFinish where u is too short.
    """
    N, h = excitation.period, np.asarray(excitation.harmonics)
    a = excitation.start + discard * N
    b = a + periods * N
    u = np.asarray(u, dtype=np.float64)
    if len(u) < b or not np.all(np.isfinite(u[a:b])):
        raise CannotFinish(f"robustness: the run holds {len(u)} ticks, the reading needs "
                           f"{b} finite ones")
    W = np.fft.rfft(excitation.one_period())[h]
    Uall = np.fft.rfft(u[a:b].reshape(periods, N), axis=1)
    U = Uall[:, h]
    Sp = U / W
    S = Sp.mean(axis=0)
    var = np.sum(np.abs(Sp - S) ** 2, axis=0) / (periods - 1)
    r = settings.pool
    pooled = np.array([var[max(0, k - r):k + r + 1].mean() for k in range(len(var))])
    se = np.sqrt(pooled / periods)
    # The distortion on the free harmonics between neighbouring tones.
    mean_all = Uall.mean(axis=0)
    noise_all = np.sum(np.abs(Uall - mean_all) ** 2, axis=0) / (periods - 1) / periods
    d2 = np.maximum(np.abs(mean_all) ** 2 - noise_all, 0.0)
    free = np.ones(len(mean_all), dtype=bool)
    free[0] = False
    free[h] = False
    edges = np.concatenate([[0], h, [min(2 * h[-1] - h[-2] if len(h) > 1 else h[-1] + 1,
                                         len(mean_all) - 1)]])
    nl = np.full(len(h), np.nan)
    for k in range(len(h)):
        j = np.flatnonzero(free[edges[k] + 1:edges[k + 2]]) + edges[k] + 1
        if len(j):
            nl[k] = float(np.mean(d2[j]))
    sd_nl = np.sqrt(nl) / np.abs(W)
    known = np.flatnonzero(np.isfinite(sd_nl))
    if len(known):
        # The distortion reaches u through S like any input disturbance: carried to a tone
        # without free neighbours relative to |S|.
        nearest = known[np.argmin(np.abs(np.arange(len(h))[:, None] - known[None, :]), axis=1)]
        sd_nl = np.abs(S) * sd_nl[nearest] / np.abs(S[nearest])
    else:
        sd_nl = np.zeros(len(h))
    power = np.mean(np.abs(U) ** 2, axis=0)
    coherence = np.where(power > 0, np.abs(U.mean(axis=0)) ** 2 / np.where(power > 0, power, 1),
                         0.0)
    # The SNR of L = 1/S - 1: its standard error is se / |S|^2, and where |L| is small (high
    # up, S near 1) L drowns in the noise of S long before S does.
    L = 1.0 / S - 1.0
    se_L = se / np.abs(S) ** 2
    tiny = 1e-12 * np.abs(L)
    snr = np.abs(L) / np.maximum(se_L, np.where(tiny > 0, tiny, 1e-300))
    used = snr >= settings.min_snr
    return FrequencyResponse(excitation.omegas(dt), S, se, sd_nl, coherence, snr, used)


@dataclasses.dataclass(frozen=True)
class MarginValues:
    """The margins of one frequency response of L (None where the grid does not show one).

    pm_deg : the phase margin, the worst over the gain crossovers, deg.
    gm_db : the gain margin, the smallest over the crossings of the negative real axis
        with |L| < 1, dB.
    ms : max |S|.
    delay_margin : the smallest pm / omega over the gain crossovers, s.
    omega_c : the gain crossover of the worst phase margin, rad/s.
    omega_180 : the crossing of the worst gain margin, rad/s.
    omega_ms : where |S| peaks, rad/s.
    crossovers : (omega, pm_deg) of every gain crossover.
    """

    pm_deg: float | None
    gm_db: float | None
    ms: float
    delay_margin: float | None
    omega_c: float | None
    omega_180: float | None
    omega_ms: float
    crossovers: tuple[tuple[float, float], ...]


def margins(omega: np.ndarray, S: np.ndarray,
            phase_reference: np.ndarray | None = None) -> MarginValues:
    """The margins of L = 1 / S - 1 on a grid of increasing frequencies (rad/s).

    log |L| and the unwrapped phase of L (for the crossings), Re L and Im L (for Ms) are
    interpolated over log omega by cubic splines through the points (not-a-knot): where the
    loop's response is smooth over a few points, as a loop's is, this reads the margins of
    a 10-a-decade grid to within 0.01 deg and 0.2 % (a linear interpolation misses them by
    0.3 deg and 1.7 %). The phase is unwrapped from the lowest point in steps under 180 deg
    (which holds up to omega = pi / (0.12 tau) for a dead time tau on a 20-a-decade grid),
    on the branch where arg L lies in (-360, 0] deg at the first gain crossover (the
    convention of a phase margin in (-180, 180] deg there).

    - Gain crossovers: |L| = 1; pm = 180 deg + arg L there, with arg L unwrapped: the extra
      phase lag that would bring L onto -1 (a crossover on a resonance, above the -180 deg
      line, has more than 180 deg); the worst is the phase margin, its frequency omega_c.
    - Phase crossings: arg L an odd multiple of 180 deg (L on the negative real axis); the
      gain margin is the smallest -20 log10 |L| there with |L| < 1 (None: no crossing
      in the grid).
    - Ms = max |S| = 1 / min |1 + L|: the point of the splined Nyquist curve nearest -1,
      between the neighbours of the measured point nearest it.
    - The delay margin: the smallest pm / omega over the crossovers, the extra delay
      exp(-j omega D) that closes the phase margin (the loop's own sampling delay is in L).

    ``phase_reference`` (an unwrapped phase of L at the same points, rad) fixes the branch:
    the phase is then the reference plus the angle of L against it, so that a perturbed L
    (the Monte-Carlo draws of :func:`uncertainty`) keeps the branch of the measured one.

    Parameters
    ----------
    omega : increasing frequencies, rad/s (at least 4).
    S : the input sensitivity there.
    phase_reference : optional unwrapped phase of L at the same points, rad.

    Returns
    -------
    The :class:`MarginValues`.
    """
    omega = np.asarray(omega, dtype=np.float64)
    S = np.asarray(S, dtype=np.complex128)
    if len(omega) < 4:
        raise CannotFinish(f"robustness: {len(omega)} usable points; the margins need at least 4")
    L = 1.0 / S - 1.0
    x = np.log(omega)
    lm0 = np.log(np.abs(L))
    ph0 = np.unwrap(np.angle(L)) if phase_reference is None else \
        phase_reference + np.angle(L * np.exp(-1j * phase_reference))
    # One spline of the four curves: log |L|, the unwrapped phase, Re L, Im L.
    spline = Spline(x, np.column_stack([lm0, ph0, L.real, L.imag]))

    def root(i: int, j: int, level: float, y: np.ndarray) -> float:
        """Where curve j (through the points y) takes ``level`` in [x_i, x_i+1]: the root
        of its cubic piece there (the point values bracket the level)."""
        c = spline.c[:, i, j].copy()
        c[3] -= level
        width = x[i + 1] - x[i]
        t = [float(r.real) for r in np.roots(c) if abs(r.imag) <= 1e-9
             and -1e-9 * width <= r.real <= width * (1 + 1e-9)]
        if not t:  # rounding at an end of the piece: the chord
            t = [width * (level - y[i]) / (y[i + 1] - y[i])]
        return float(x[i] + min(max(min(t), 0.0), width))

    found = [root(i, 0, 0.0, lm0) for i in np.flatnonzero((lm0[:-1] >= 0) != (lm0[1:] >= 0))]
    # The branch: arg L in (-360, 0] deg at the first gain crossover (else at the lowest
    # point). A type-one loop with integral action starts near -180 deg, where arg alone
    # would flip between -180 and +180 deg from one noise draw to the next.
    first = float(spline(found[0])[1]) if found else ph0[0]
    shift = -2.0 * math.pi * math.ceil(first / (2.0 * math.pi))
    crossovers = [(math.exp(xc), math.degrees(float(spline(xc)[1]) + shift) + 180.0)
                  for xc in found]
    pm_deg = omega_c = delay = None
    if crossovers:
        omega_c, pm_deg = min(crossovers, key=lambda c: c[1])
        delay = min(math.radians(max(p, 0.0)) / w for w, p in crossovers)
    gm_db = omega_180 = None
    band = np.floor((ph0 - math.pi) / (2 * math.pi))  # the odd multiple of pi below
    cross = np.flatnonzero(band[:-1] != band[1:])
    # The smallest gain margin lies at the crossing of largest |L|: refine the three largest
    # (a dead time makes dozens of crossings up to a quarter of the sample rate).
    mag = np.maximum(np.abs(L[cross]), np.abs(L[cross + 1]))
    for i in cross[np.argsort(-mag, kind="stable")[:3]]:
        xp = root(i, 1, math.pi + 2 * math.pi * max(band[i], band[i + 1]), ph0)
        g = -20.0 / math.log(10.0) * float(spline(xp)[0])
        if g > 0 and (gm_db is None or g < gm_db):
            gm_db, omega_180 = g, math.exp(xp)
    # Ms: the point of the Nyquist curve nearest -1, on the splines of Re L and Im L
    # (smoother through a peak than log |S| is: a tenth of the error on a 10-a-decade grid),
    # between the neighbours of the measured point nearest it, on a fine grid (its step of
    # a thousandth of the interval leaves an error far below a millionth).
    k = int(np.argmin(np.abs(1.0 + L)))
    fine = np.linspace(x[max(k - 1, 0)], x[min(k + 1, len(x) - 1)], 2001)
    v = spline(fine)
    d2 = (1.0 + v[:, 2]) ** 2 + v[:, 3] ** 2
    m = int(np.argmin(d2))
    ms, omega_ms = 1.0 / math.sqrt(float(d2[m])), math.exp(float(fine[m]))
    return MarginValues(pm_deg, gm_db, ms, delay, omega_c, omega_180, omega_ms,
                        tuple(crossovers))


@dataclasses.dataclass(frozen=True)
class Margins:
    """The robustness of one loop as measured: the margins of the mean S, their standard
    deviations from the per-point noise, the frequency response and the excitation."""

    values: MarginValues
    sd: dict[str, float | None]
    response: FrequencyResponse
    excitation: Multisine
    discard: int
    periods: int
    amplitude_why: str = ""
    run_index: int | None = None

    @property
    def distortion(self) -> float:
        """The median nonlinear distortion relative to |S| at the used points between half
        the crossover and twice the phase crossing (where the margins are read), or at all
        used points where the grid shows neither."""
        r, v = self.response, self.values
        lo = 0.5 * v.omega_c if v.omega_c else -math.inf
        hi = 2.0 * v.omega_180 if v.omega_180 else math.inf
        near = r.used & (r.omega >= lo) & (r.omega <= hi)
        pick = near if near.any() else r.used
        return float(np.median(r.distortion[pick])) if pick.any() else math.nan

    def to_json(self) -> dict[str, Any]:
        v, r = self.values, self.response
        L = r.L
        return {
            "pm_deg": v.pm_deg, "pm_deg_sd": self.sd["pm_deg"],
            "gm_db": v.gm_db, "gm_db_sd": self.sd["gm_db"],
            "ms": v.ms, "ms_sd": self.sd["ms"],
            "delay_margin_s": v.delay_margin, "delay_margin_s_sd": self.sd["delay_margin"],
            "omega_c": v.omega_c, "omega_c_sd": self.sd["omega_c"],
            "omega_180": v.omega_180, "omega_ms": v.omega_ms, "distortion": self.distortion,
            "crossovers": [{"omega": w, "pm_deg": p} for w, p in v.crossovers],
            "amplitude": self.excitation.amplitude,
            "amplitude_why": self.amplitude_why,
            "period": self.excitation.period, "tones": len(self.excitation.harmonics),
            "periods": self.periods, "discarded": self.discard,
            "points_used": int(np.sum(r.used)), "index": self.run_index,
            "points": [{"omega": float(r.omega[i]), "re": float(L[i].real),
                        "im": float(L[i].imag), "coherence": float(r.coherence[i]),
                        "snr": float(r.snr[i]), "distortion": float(r.distortion[i]),
                        "used": bool(r.used[i])}
                       for i in range(len(r.omega))],
        }


SD_KEYS = ("pm_deg", "gm_db", "ms", "delay_margin", "omega_c")


def uncertainty(response: FrequencyResponse,
                settings: RobustnessSettings) -> dict[str, float | None]:
    """Standard deviations of the margins from the per-point noise and distortion:
    ``mc_draws`` draws of S + sd (xi_1 + j xi_2) / sqrt 2 at the used points (sd of noise and
    distortion together, xi standard normal, seeded by ``mc_seed``), the margins of each,
    their spread. None where fewer than two draws show the margin.

    Parameters
    ----------
    response : the measured frequency response.
    settings : ``mc_draws`` and ``mc_seed``.

    Returns
    -------
    {``pm_deg``, ``gm_db``, ``ms``, ``delay_margin``, ``omega_c``: standard deviation or None}.
    """
    rng = np.random.default_rng(settings.mc_seed)
    u = response.used
    S, se, omega = response.S[u], response.sd[u], response.omega[u]
    reference = np.unwrap(np.angle(1.0 / S - 1.0))
    xi = rng.standard_normal((settings.mc_draws, len(S), 2))
    draws: dict[str, list[float]] = {k: [] for k in SD_KEYS}
    for d in range(settings.mc_draws):
        try:
            m = margins(omega, S + se * (xi[d, :, 0] + 1j * xi[d, :, 1]) / math.sqrt(2.0),
                        reference)
        except CannotFinish:
            continue
        for k in SD_KEYS:
            v = getattr(m, k)
            if v is not None:
                draws[k].append(v)
    return {k: float(np.std(v, ddof=1)) if len(v) >= 2 else None for k, v in draws.items()}


def estimate(u: np.ndarray, excitation: Multisine, discard: int, dt: float,
             settings: RobustnessSettings, periods: int | None = None,
             amplitude_why: str = "", run_index: int | None = None) -> Margins:
    """The margins of the loop from the recorded u of a robustness run.

    Parameters
    ----------
    u : the recorded plant input, V, one sample a tick.
    excitation : the multisine the run added to u.
    discard : periods left out as the transient (:func:`discarded_periods`).
    dt : the tick, s.
    settings : the experiment's settings.
    periods : periods averaged (default ``settings.periods``).
    amplitude_why, run_index : carried into the result.

    Returns
    -------
    The :class:`Margins`; CannotFinish where fewer than 4 points pass the SNR threshold.
    """
    P = periods or settings.periods
    fr = frequency_response(u, excitation, discard, P, dt, settings)
    if int(np.sum(fr.used)) < 4:
        raise CannotFinish(f"robustness: only {int(np.sum(fr.used))} of {len(fr.omega)} points "
                           f"reach an SNR of {settings.min_snr:g}: the excitation is too small "
                           "against the noise")
    values = margins(fr.omega[fr.used], fr.S[fr.used])
    return Margins(values, uncertainty(fr, settings), fr, excitation, discard, P,
                   amplitude_why, run_index)


def rest(u: np.ndarray, fraction: float) -> tuple[float, float]:
    """The input of a loop at rest: the rest value u0 and the controller's own noise.

    Parameters
    ----------
    u : the input of a settled step response, V.
    fraction : the final fraction of it taken as at rest.

    Returns
    -------
    The mean and the standard deviation of u there, V.
    """
    u = np.asarray(u, dtype=np.float64)
    tail = u[-max(int(fraction * len(u)), 2):]
    tail = tail[np.isfinite(tail)]
    return float(np.mean(tail)), float(np.std(tail))
