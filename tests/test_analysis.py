"""The reading of a response on synthetic traces with known answers: no FMU, milliseconds
each. Every trace is a step from 0 to X_REF at STEP_TIME, sampled at 1e-4 s."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pilead_fmi.analysis import (
    AnalysisSettings,
    analyze,
    detrend,
    lowpass,
    noise_sigma,
    phase_margin_deg,
    spectral_peak,
    zeta_from_overshoot,
)
from pilead_fmi.control import Controller
from pilead_fmi.loop import Experiment, Trace

DT = 1e-4
X_REF = 0.01
STEP_TIME = 0.05


def trace_of(y_after, u_after=None, duration=None, x_ref=X_REF, aborted=None):
    """A trace whose output is 0 before the step and ``y_after(t - STEP_TIME)`` after it."""
    duration = duration or 2.0
    n = int(round(duration / DT))
    t = np.arange(n) * DT
    after = t >= STEP_TIME
    y = np.zeros(n)
    y[after] = y_after(t[after] - STEP_TIME)
    u = np.zeros(n)
    if u_after is not None:
        u[after] = u_after(t[after] - STEP_TIME)
    r = np.where(after, x_ref, 0.0)
    exp = Experiment(Controller.p(100.0), x_ref, duration, step_time=STEP_TIME)
    ch = {"t": t, "r": r, "y_measured": y, "y_true": y, "u": u, "e": r - y,
          "d": np.zeros(n), "contact": np.zeros(n)}
    return Trace(exp, DT, ch, aborted=aborted)


def growing_sine(g, f, a=0.3 * X_REF):
    """The reference plus a cosine of ``f`` Hz whose amplitude changes by ``g`` a cycle."""
    return lambda t: X_REF + a * g ** (f * t) * np.cos(2 * math.pi * f * t)


@pytest.mark.parametrize("g,verdict", [(0.8, "decaying"), (1.0, "permanent"),
                                       (1.2, "diverging")])
def test_growth_per_cycle_and_verdict(g, verdict):
    f = 20.0
    r = analyze(trace_of(growing_sine(g, f), duration=1.0))
    assert r.verdict == verdict
    assert r.growth == pytest.approx(g, rel=0.01)
    assert r.omega_osc == pytest.approx(2 * math.pi * f, rel=0.005)
    if verdict != "decaying":  # only a sustained oscillation's spectrum is read
        assert r.omega_spectral == pytest.approx(2 * math.pi * f, rel=0.01)
    assert not r.limit_cycle  # no input range given


def triangle(f, a):
    """A saturated loop's limit cycle: u a square wave, the integrating plant's output a
    triangle of amplitude ``a`` around the reference."""
    def y(t):
        phase = (f * t) % 1.0
        return X_REF + a * (4 * np.abs(phase - 0.5) - 1)

    def u(t):
        return np.where((f * t) % 1.0 < 0.5, 30.0, -30.0)

    return y, u


@pytest.mark.parametrize("f", [100.0, 2.0])
def test_saturated_limit_cycle_at_any_frequency(f):
    # 0.3 mm at 100 Hz: a 50 Hz first filter would shrink it under the hysteresis.
    y, u = triangle(f, 0.03 * X_REF if f > 50 else 0.3 * X_REF)
    duration = max(0.5, 12 / f)
    r = analyze(trace_of(y, u, duration=duration), u_range=(-24.0, 24.0))
    assert r.verdict == "permanent"
    assert r.omega_osc == pytest.approx(2 * math.pi * f, rel=0.01)
    assert r.growth == pytest.approx(1.0, abs=0.01)
    assert r.limit_cycle
    assert r.sat_fraction > 0.8  # all but the 50 ms before the step


def test_frequency_up_to_a_quarter_of_the_sample_rate():
    f = 2400.0  # just under fs / 4
    r = analyze(trace_of(growing_sine(1.0, f), duration=0.2))
    assert r.omega_osc == pytest.approx(2 * math.pi * f, rel=0.01)


def test_spectral_peak_of_a_pure_sine():
    t = np.arange(20000) * DT
    w, amp = spectral_peak(0.002 * np.sin(2 * math.pi * 37.0 * t + 0.3) + 0.01 * t, DT, 2500)
    assert w == pytest.approx(2 * math.pi * 37.0, rel=0.002)
    assert amp == pytest.approx(0.002, rel=0.05)
    assert spectral_peak(np.zeros(8), DT, 2500) == (0.0, 0.0)


def test_an_interior_spectral_peak_is_a_sinusoid_not_the_leakage_of_a_rise():
    """A short window on a smooth rise peaks at the lowest frequency looked at, the leakage
    of what lies below: no sinusoid. A ringing in the same window is an interior peak."""
    t = np.arange(300) * DT
    rise = 1.0 - np.exp(-t / 0.01)
    assert spectral_peak(rise, DT, 2500)[1] > 0  # a peak is always found ...
    assert spectral_peak(rise, DT, 2500, interior=True) == (0.0, 0.0)  # ... but not a sinusoid
    ring = rise + 0.5 * np.exp(-t / 0.02) * np.sin(2 * math.pi * 111.0 * t)
    w, amp = spectral_peak(ring, DT, 2500, interior=True)
    assert w == pytest.approx(2 * math.pi * 111.0, rel=0.05) and amp > 0.1


def test_stick_slip_wave_is_hunting():
    # Friction's limit cycle: the part sticks most of the period, then slips across.
    f, a = 2.0, 0.05 * X_REF

    def y(t):
        phase = (f * t) % 1.0
        slip = np.clip((phase % 0.5) / 0.08, 0, 1)  # 80 % of each half period at rest
        side = np.where(phase < 0.5, 1.0, -1.0)
        return X_REF + a * side * (2 * slip - 1)

    r = analyze(trace_of(y, duration=6.0))
    assert r.verdict == "hunting"
    assert r.decays  # never an ultimate point
    assert r.omega_osc == pytest.approx(2 * math.pi * f, rel=0.02)


@pytest.mark.parametrize(("n", "cutoff_hz"), [(16, 50.0), (38_000, 50.0), (20_000, 4000.0),
                                              (500, 1.0)])
def test_the_lowpass_is_scipys_butterworth_filtered_forwards_and_backwards(n, cutoff_hz):
    from scipy.signal import butter, sosfiltfilt

    rng = np.random.default_rng(n)
    x = np.cumsum(rng.normal(size=n)) + rng.normal(size=n)
    want = sosfiltfilt(butter(2, cutoff_hz * 2 * DT, output="sos"), x)
    assert np.max(np.abs(lowpass(x, cutoff_hz, DT) - want)) < 1e-10 * np.max(np.abs(want))


@pytest.mark.parametrize("n", [2, 3, 64, 4097, 100_000])
def test_detrend_leaves_what_the_least_squares_line_does_not_explain(n):
    k = np.arange(n)
    x = np.random.default_rng(n).standard_normal(n) + 0.3 * k - 2.0
    fit = np.polyval(np.polyfit(k, x, 1), k)
    assert np.allclose(detrend(x), x - fit, rtol=0, atol=1e-9)


def test_white_noise_of_known_sigma():
    rng = np.random.default_rng(1)
    sigma = 2e-5
    noise = rng.normal(0, sigma, 20000)
    assert noise_sigma(noise) == pytest.approx(sigma, rel=0.05)
    # Settled at the reference, with only the noise on it: no oscillation.
    r = analyze(trace_of(lambda t: X_REF + noise[:len(t)]))
    assert r.verdict == "none"
    assert r.noise == pytest.approx(sigma, rel=0.05)


def second_order(zeta, wn):
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)

    def y(t):
        return X_REF * (1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi)
                        / math.sqrt(1 - zeta**2))

    return y


def test_analytic_second_order_step():
    zeta, wn = 0.3, 40.0
    y = second_order(zeta, wn)
    r = analyze(trace_of(y, duration=2.0))
    M = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))  # eq. (3.4): 37.2 %
    assert r.overshoot == pytest.approx(M, abs=0.05)
    assert r.peak_time == pytest.approx(math.pi / (wn * math.sqrt(1 - zeta**2)), abs=2e-4)
    # Rise (10-90 %) and settling times, from the same analytic response on a fine grid.
    t = np.linspace(0, 2, 2_000_001)
    yt = y(t)
    rise = t[np.argmax(yt >= 0.9 * X_REF)] - t[np.argmax(yt >= 0.1 * X_REF)]
    assert r.rise_time == pytest.approx(rise, abs=2.5e-4)
    for band, got in ((0.02, r.settling_time_2), (0.05, r.settling_time_5)):
        last = t[np.flatnonzero(np.abs(yt - X_REF) > band * X_REF)[-1]]
        assert got == pytest.approx(last, abs=2.5e-4)
    assert r.verdict == "decaying"
    assert zeta_from_overshoot(M / 100) == pytest.approx(zeta)
    assert 30 < phase_margin_deg(zeta) < 35  # eq. (3.5)


def test_a_run_stopped_on_a_nan_output_is_read_up_to_it():
    def y(t):
        out = growing_sine(1.3, 20.0)(t)
        out[t > 0.4] = np.nan
        return out

    r = analyze(trace_of(y, duration=1.0, aborted="the measured output is NaN or infinite"))
    assert r.verdict == "aborted"
    assert r.omega_osc == pytest.approx(2 * math.pi * 20.0, rel=0.03)


def test_cycles_as_small_as_the_hysteresis_are_not_merged():
    # A sustained 80 Hz oscillation whose swing beats around the 2 % hysteresis (1.1 % of
    # the step in amplitude, +-20 %): read with that hysteresis, the turning points would
    # merge the smaller cycles and read a fraction of its frequency.
    rng = np.random.default_rng(2)
    noise = rng.normal(0, 1e-6, 20000)

    def y(t):
        a = 0.011 * X_REF * (1 + 0.2 * np.sin(2 * math.pi * 3.0 * t))
        return X_REF + a * np.cos(2 * math.pi * 80.0 * t) + noise[:len(t)]

    r = analyze(trace_of(y, duration=1.0))
    assert r.verdict == "permanent"
    assert r.omega_osc == pytest.approx(2 * math.pi * 80.0, rel=0.01)
    assert r.note is None  # turning points and spectrum agree


def test_settings_are_checked():
    from pilead_fmi.errors import InputError

    with pytest.raises(InputError):
        AnalysisSettings(max_frequency_fraction=0.7)


def test_a_press_after_the_step_does_not_make_the_steps_overshoot():
    # The step creeps towards the reference without crossing it before the press; the
    # release then throws the part past it. M is the step's: none.
    from pilead_fmi.loop import Pulse

    press = Pulse(start=1.0, hold=0.5, ramp=0.02, amplitude=-1.0)
    tr = trace_of(lambda t: X_REF * (1 - np.exp(-t / 0.1)) * 0.99
                  + np.where(t > 1.6 - STEP_TIME, 0.5 * X_REF * np.exp(-(t - 1.55) / 0.05)
                             * np.sin(40 * (t - 1.55)), 0.0), duration=3.0)
    tr = Trace(Experiment(Controller.p(100.0), X_REF, 3.0, step_time=STEP_TIME,
                          disturbance=press), DT, tr.channels)
    r = analyze(tr)
    assert r.overshoot == 0.0 and r.peak_time is None
    assert r.disturbance["peak_released"] > 0.2 * X_REF
