"""Signal processing for the analysis: noise, the low-pass, turning points and the
spectral peak (compiled where it runs per sample)."""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

NOISE_BAND = 0.25
"""The noise is read on the spectrum above this fraction of the Nyquist frequency, where a
motion axis has long rolled off and only the sensor's noise is left."""

__all__ = ["NOISE_BAND", "detrend", "hann", "lowpass", "noise_sigma", "prewarm",
           "spectral_peak", "turning_points"]


def detrend(x: np.ndarray) -> np.ndarray:
    """``x`` less its least-squares line: the line ``np.polyfit(k, x, 1)`` fits, in closed
    form at a tenth of its cost (it came to half the time of a spectrum).

    The sums are numpy's own, not BLAS's dot product: a BLAS pool's threads spin against
    the other processes of a session for the cores (see
    :data:`pilead_fmi.supervise.THREAD_VARIABLES`), which a library caller may not have
    limited. sum k^2 over the centred ticks is n (n^2 - 1) / 12."""
    n = len(x)
    k = np.arange(n, dtype=np.float64) - 0.5 * (n - 1)
    centred = x - np.mean(x)
    return centred - (float(np.sum(k * centred)) / (n * (n * n - 1.0) / 12.0)) * k


def noise_sigma(x: np.ndarray) -> float:
    """Standard deviation of white noise on ``x``, from the floor of its spectrum.

    The median of the periodogram of the detrended, Hann-windowed signal over the upper
    three quarters of the band: for white noise of variance sigma^2 each bin is exponential
    with mean sigma^2 sum(w^2), so its median is ln 2 times that. The median ignores the
    few bins of an oscillation, even one at a quarter of the sample rate, which a
    difference-based estimate would take for noise; and unlike the MAD of differences it
    assumes no Gaussian shape (a uniform sensor noise reads right). Short signals (under 64
    samples) fall back to the first difference's standard deviation / sqrt 2.
    """
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if n < 3:
        return 0.0
    if n < 64:
        return float(np.std(np.diff(x)) / math.sqrt(2.0))
    w = hann(n)
    # Zero-padded to a power of two: a trace's length is often a product of large primes,
    # where the FFT is 20 times slower. Each bin of the padded periodogram of white noise
    # is still exponential with the same mean, so the median reads the same sigma.
    power = np.abs(np.fft.rfft(detrend(x) * w, _pow2_at_least(n))) ** 2
    floor = power[int(NOISE_BAND * len(power)):]
    return float(math.sqrt(np.median(floor) / math.log(2.0) / np.sum(w * w)))


def _pow2_at_least(n: int) -> int:
    """The FFT length of n samples zero-padded to a power of two."""
    return 1 << (n - 1).bit_length()


@functools.lru_cache(maxsize=32)
def hann(n: int) -> np.ndarray:
    """``np.hanning(n)``, made once for each length (the noise and the spectral peak of a
    trace use the same one); read-only."""
    w = np.hanning(n)
    w.flags.writeable = False
    return w


def lowpass(x: np.ndarray, cutoff_hz: float, dt: float) -> np.ndarray:
    """Zero-phase second-order Butterworth low-pass: what ``scipy.signal.sosfiltfilt`` makes
    of ``butter(2, cutoff_hz / nyq, output="sos")`` (odd extension of 9 samples, the
    start-up state of ``sosfilt_zi``, forwards then backwards), to rounding (tested).

    Written out because importing scipy.signal takes 0.7 s (scipy.stats, through its peak
    finder), as long as all the experiments of a tune spend in the loop; the section's
    coefficients follow from the bilinear transform with the cutoff prewarped.
    """
    nyq = 0.5 / dt
    if cutoff_hz >= 0.9 * nyq or len(x) < 16:
        return x.copy()
    k = math.tan(0.5 * math.pi * cutoff_hz / nyq)
    norm = 1.0 + math.sqrt(2.0) * k + k * k
    b0 = k * k / norm
    b = np.array([b0, 2.0 * b0, b0])
    a = np.array([1.0, 2.0 * (k * k - 1.0) / norm, (1.0 - math.sqrt(2.0) * k + k * k) / norm])
    # lfilter_zi: the state of a filter that has seen a constant 1 forever
    zi = np.linalg.solve([[1.0 + a[1], -1.0], [a[2], 1.0]],
                         [b[1] - a[1] * b[0], b[2] - a[2] * b[0]])
    x = np.asarray(x, dtype=np.float64)
    pad = 9  # scipy's 3 (2 sections + 1) for one section with no zero coefficient
    ext = np.concatenate([2.0 * x[0] - x[pad:0:-1], x, 2.0 * x[-1] - x[-2:-pad - 2:-1]])
    section = _kernels()[1]
    forwards = section(b, a, zi, ext)
    return section(b, a, zi, forwards[::-1])[::-1][pad:-pad]


def _section(b, a, zi, x):
    """One second-order section (direct form II transposed) over x, started in the steady
    state of its first sample."""
    y = np.empty(x.shape[0])
    z1 = zi[0] * x[0]
    z2 = zi[1] * x[0]
    for k in range(x.shape[0]):
        yk = b[0] * x[k] + z1
        z1 = b[1] * x[k] - a[1] * yk + z2
        z2 = b[2] * x[k] - a[2] * yk
        y[k] = yk
    return y


def prewarm() -> None:
    """Load the compiled turning points and filter now, and with them numba's registries
    (:func:`pilead_fmi.jit.ready`): the plant's process, where traces are read, does it
    while the command starts."""
    turning_points(np.zeros(4), 1.0)
    lowpass(np.zeros(32), 1.0, 1e-3)


@functools.cache
def _kernels() -> tuple[Any, Any]:
    """The turning points and the filter, compiled by numba on first use (from its on-disk
    cache)."""
    from numba import njit

    from . import jit

    jit.ready()
    return njit(cache=True)(_turning_points), njit(cache=True)(_section)


def turning_points(y: np.ndarray, h: float) -> np.ndarray:
    """Indices of alternating maxima and minima that stand out by more than h."""
    return _kernels()[0](y, h)


def _turning_points(y, h):
    n = y.shape[0]
    out = np.empty(n, dtype=np.int64)
    m = 0
    state = 0  # 0 undecided, 1 rising (seeking a max), -1 falling (seeking a min)
    i_hi = 0
    i_lo = 0
    for k in range(1, n):
        if state == 0:
            if y[k] > y[i_hi]:
                i_hi = k
            if y[k] < y[i_lo]:
                i_lo = k
            if y[k] - y[i_lo] > h:
                state = 1
                i_hi = k
            elif y[i_hi] - y[k] > h:
                state = -1
                i_lo = k
        elif state == 1:
            if y[k] > y[i_hi]:
                i_hi = k
            elif y[i_hi] - y[k] > h:
                out[m] = i_hi
                m += 1
                state = -1
                i_lo = k
        else:
            if y[k] < y[i_lo]:
                i_lo = k
            elif y[k] - y[i_lo] > h:
                out[m] = i_lo
                m += 1
                state = 1
                i_hi = k
    return out[:m]


def spectral_peak(y: np.ndarray, dt: float, f_max: float,
                  cycles: float = 2.0, interior: bool = False) -> tuple[float, float]:
    """The strongest sinusoid in ``y``: its frequency (rad/s) and amplitude.

    The peak of the periodogram of the detrended, Hann-windowed signal, zero-padded to
    twice its length and refined by a parabola through the log magnitudes of the three
    bins at the peak (about 0.1 % of the frequency for ten cycles in the window).
    Frequencies below ``cycles`` periods in the window and above ``f_max`` (Hz) are not
    looked at. (0, 0) for a window too short to hold one, and, with ``interior``, for a
    maximum at the lowest frequency looked at that the spectrum still rises below: the
    leakage of what lies below the band (a short window's share of the step's own rise),
    not a sinusoid.
    """
    n = len(y)
    if n < 16:
        return 0.0, 0.0
    x = detrend(y)
    w = hann(n)
    nfft = _pow2_at_least(2 * n)
    mag = np.abs(np.fft.rfft(x * w, nfft))
    df = 1.0 / (nfft * dt)
    lo = max(int(math.ceil(cycles / (n * dt) / df)), 1)
    hi = min(int(f_max / df), len(mag) - 2)
    if hi <= lo:
        return 0.0, 0.0
    i = lo + int(np.argmax(mag[lo:hi + 1]))
    if interior and i == lo and mag[lo - 1] >= mag[lo]:
        return 0.0, 0.0
    shift = 0.0
    if 0 < i < len(mag) - 1 and min(mag[i - 1:i + 2]) > 0:
        a, b, c = np.log(mag[i - 1:i + 2])
        if a - 2 * b + c < 0:
            shift = 0.5 * (a - c) / (a - 2 * b + c)
    return 2.0 * math.pi * (i + shift) * df, float(2.0 * mag[i] / np.sum(w))
