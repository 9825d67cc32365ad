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
from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import CannotFinish
from .excitation import (
    MODES,
    Amplitude,
    Multisine,
    RobustnessSettings,
    amplitude,
    crossover_estimate,
    design,
    discarded_periods,
    random_phases,
    refined_design,
    tone_grid,
)
from .spline import Spline

__all__ = ["MODES", "Amplitude", "FrequencyResponse", "MarginValues", "Margins", "Multisine",
           "RobustnessSettings", "amplitude", "crossover_estimate", "design",
           "discarded_periods", "estimate", "frequency_response", "from_response", "margins",
           "mean_sensitivity", "merge", "random_phases", "refined_design", "rest",
           "sharp_peaks", "tone_grid", "uncertainty", "wrap_deg"]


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
    h = np.asarray(excitation.harmonics)
    Uall, W = _period_spectra(u, excitation, discard, periods)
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


def mean_sensitivity(u: np.ndarray, excitation: Multisine, discard: int, periods: int
                     ) -> np.ndarray:
    """S = U / W at the tones, averaged over ``periods`` whole periods after ``discard``
    (one period will do: no spread across periods is read). What the early end of a
    robustness run compares its reading with after two periods (:mod:`pilead_fmi.decided`):
    the margins of the first period alone, where one period fewer cannot give a noise level.

    Parameters
    ----------
    u : the recorded plant input, one sample a tick from the run's start.
    excitation : the multisine the run added to u.
    discard, periods : periods left out as the transient, and periods averaged after them.

    Returns
    -------
    S at the tones; CannotFinish where u is too short or not finite there.
    """
    Uall, W = _period_spectra(u, excitation, discard, periods)
    return (Uall[:, excitation.harmonics] / W).mean(axis=0)


def _period_spectra(u: np.ndarray, excitation: Multisine, discard: int, periods: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The spectrum of u period by period after ``discard`` periods (one row a period, every
    bin), and the excitation's W at its tones; CannotFinish where u is too short or not
    finite there."""
    N, h = excitation.period, np.asarray(excitation.harmonics)
    a = excitation.start + discard * N
    b = a + periods * N
    u = np.asarray(u, dtype=np.float64)
    if len(u) < b or not np.all(np.isfinite(u[a:b])):
        raise CannotFinish(f"robustness: the run holds {len(u)} ticks, the reading needs "
                           f"{b} finite ones")
    W = np.fft.rfft(excitation.one_period())[h]
    return np.fft.rfft(u[a:b].reshape(periods, N), axis=1), W


@dataclasses.dataclass(frozen=True)
class MarginValues:
    """The margins of one frequency response of L (None where the grid does not show one).

    pm_deg : the phase margin, the smallest distance from -1 along the unit circle over the
        gain crossovers, deg (never negative: a measured loop is a stable one).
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

    - Gain crossovers: |L| = 1; each crossover's margin is 180 deg + arg L there, wrapped
      to (-180, 180] (``crossovers``): where L lies on the unit circle relative to -1. The
      phase margin is the smallest |margin|, the Nyquist curve's distance to -1 along the
      unit circle (a resonance's crossovers a turn below read -151 deg unwrapped, and lie
      151 deg from -1); its frequency is omega_c.
    - Phase crossings: arg L an odd multiple of 180 deg (L on the negative real axis); the
      gain margin is the smallest -20 log10 |L| there with |L| < 1 (None: no crossing
      in the grid).
    - Ms = max |S| = 1 / min |1 + L|: the point of the splined Nyquist curve nearest -1,
      between the neighbours of the measured point nearest it.
    - The delay margin: the smallest lag / omega over the crossovers, the extra delay
      exp(-j omega D) that turns L onto -1 (lag = the margin, or 360 deg less |margin|
      where the margin is negative; the loop's own sampling delay is in L).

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
    crossovers = [(math.exp(xc), wrap_deg(math.degrees(float(spline(xc)[1]) + shift) + 180.0))
                  for xc in found]
    pm_deg = omega_c = delay = None
    if crossovers:
        # The crossover that matters is the one where L passes nearest -1 along the unit
        # circle: on a resonance |L| crosses 1 again far from -1 (its unwrapped phase a
        # turn below), and that crossover's margin is its distance, not -151 deg.
        omega_c, pm = min(crossovers, key=lambda c: abs(c[1]))
        pm_deg = abs(pm)
        # The extra lag exp(-j omega D) turns L clockwise: to -1 by pm, or by 360 - |pm|
        # where L lies past it (a negative margin).
        delay = min(math.radians(p if p >= 0 else p + 360.0) / w for w, p in crossovers)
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


def wrap_deg(angle: float) -> float:
    """An angle in degrees wrapped to (-180, 180]."""
    a = math.fmod(angle, 360.0)
    if a > 180.0:
        a -= 360.0
    elif a <= -180.0:
        a += 360.0
    return a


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
    refined: tuple[tuple[float, float], ...] = ()
    """The bands (rad/s) around sharp peaks of |L| measured again on a denser grid, in a
    second run (:func:`sharp_peaks`); their points replace the coarse grid's there."""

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
            "refined": [list(b) for b in self.refined],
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


def sharp_peaks(response: FrequencyResponse, settings: RobustnessSettings
                ) -> list[tuple[float, float]]:
    """Bands around the sharp peaks of |L| that the grid may step over: a used point whose
    |L| exceeds both its used neighbours', and their mean by more than ``refine_ratio`` (a
    lightly damped resonance: a loop without one has |L| falling all the way up) and by
    more than ``refine_sigmas`` standard deviations of that excess (noise is no peak),
    spans from the neighbour below to the neighbour above; where both neighbours' |L| is
    at least ``refine_floor``, no margin lies in the band, and it is left out.

    Parameters
    ----------
    response : the coarse run's frequency response.
    settings : ``refine_ratio``, ``refine_sigmas``, ``refine_floor``.

    Returns
    -------
    The bands (lo, hi) in rad/s, merged where they overlap; empty where none.
    """
    u = np.flatnonzero(response.used)
    w = response.omega[u]
    bands: list[tuple[float, float]] = []
    mag = np.abs(response.L[u])
    # |dL| = |dS| / |S|^2: the standard deviation of |L| at each point
    sd = response.sd[u] / np.abs(response.S[u]) ** 2
    half = 0.5 * settings.refine_ratio
    for k in range(1, len(u) - 1):
        excess = mag[k] - half * (mag[k - 1] + mag[k + 1])
        spread = math.sqrt(sd[k] ** 2 + half ** 2 * (sd[k - 1] ** 2 + sd[k + 1] ** 2))
        if mag[k] > mag[k - 1] and mag[k] > mag[k + 1] and excess > 0 and \
                excess > settings.refine_sigmas * spread and \
                min(mag[k - 1], mag[k + 1]) < settings.refine_floor:
            bands.append((float(w[k - 1]), float(w[k + 1])))
    merged: list[tuple[float, float]] = []
    for lo, hi in sorted(bands):
        if merged and lo <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(hi, merged[-1][1]))
        else:
            merged.append((lo, hi))
    return merged


def merge(coarse: FrequencyResponse, fine: FrequencyResponse,
          bands: Sequence[tuple[float, float]]) -> FrequencyResponse:
    """The coarse response with its points inside ``bands`` replaced by the fine run's."""
    def inside(w: np.ndarray) -> np.ndarray:
        return np.any([(w >= lo) & (w <= hi) for lo, hi in bands], axis=0)

    keep, take = ~inside(coarse.omega), inside(fine.omega)
    fields = ("omega", "S", "se", "sd_nl", "coherence", "snr", "used")
    parts = {f: np.concatenate([getattr(coarse, f)[keep], getattr(fine, f)[take]])
             for f in fields}
    order = np.argsort(parts["omega"], kind="stable")
    return FrequencyResponse(**{f: v[order] for f, v in parts.items()})


def from_response(fr: FrequencyResponse, excitation: Multisine, discard: int, periods: int,
                  settings: RobustnessSettings, amplitude_why: str = "",
                  run_index: int | None = None,
                  refined: tuple[tuple[float, float], ...] = ()) -> Margins:
    """The :class:`Margins` of a (merged) frequency response."""
    if int(np.sum(fr.used)) < 4:
        raise CannotFinish(f"robustness: only {int(np.sum(fr.used))} of {len(fr.omega)} points "
                           f"reach an SNR of {settings.min_snr:g}: the excitation is too small "
                           "against the noise")
    values = margins(fr.omega[fr.used], fr.S[fr.used])
    return Margins(values, uncertainty(fr, settings), fr, excitation, discard, periods,
                   amplitude_why, run_index, refined)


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
