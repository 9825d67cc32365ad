"""The robustness experiment: the excitation, the estimation of S and L on synthetic data
with known answers, and the margins measured on the linear servo FMU against the exact
margins of its sampled loop."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from groundtruth import DT, loop_response, ultimate
from groundtruth import margins as exact_margins

from pilead_fmi import robustness as rb
from pilead_fmi.cli import main
from pilead_fmi.control import Controller
from pilead_fmi.errors import CannotFinish, InputError
from pilead_fmi.loop import Experiment
from pilead_fmi.runners import open_plant
from pilead_fmi.session import Session
from pilead_fmi.tuning import (
    TuningSettings,
    gain,
    integrator_time,
    lead,
    loop_robustness,
    ziegler_nichols,
)
from pilead_fmi.wiring import PlantSpec

FULL = rb.MODES["full"]
QUICK = rb.MODES["quick"]
CORE = (0.07, 0.016, 0.012)  # the paper's linear core: K, T, tau
PI = Controller.pi(434.0, 0.339)  # the core tuned by pilead-fmi (issue 9)


def excitation(omega_c: float = 40.0, settings: rb.RobustnessSettings = FULL, start: int = 500,
               amplitude: float = 0.05) -> rb.Multisine:
    return rb.design(omega_c, DT, start, settings).scaled(amplitude)


def synthetic_u(S: np.ndarray, exc: rb.Multisine, discard: int, periods: int,
                noise: float = 0.0, seed: int = 0, cubic: float = 0.0) -> np.ndarray:
    """The input of a loop whose input sensitivity at the tones is S, in periodic steady
    state from the excitation's start (rest value 2 V), with white noise and optionally a
    cubic distortion of the loop's answer."""
    N = exc.period
    W = np.fft.rfft(exc.one_period())
    U = np.zeros_like(W)
    U[list(exc.harmonics)] = S * W[list(exc.harmonics)]
    one = np.fft.irfft(U, N)
    one = one + cubic * one**3
    n = exc.start + (discard + periods) * N
    u = np.full(n, 2.0)
    u[exc.start:] += np.tile(one, discard + periods)
    if noise:
        u += np.random.default_rng(seed).normal(0.0, noise, n)
    return u


def sensitivity(c: Controller, omega: np.ndarray, core=CORE) -> np.ndarray:
    return 1.0 / (1.0 + loop_response(c, *core, omega))


# -- the excitation --------------------------------------------------------------------------


def test_multisine_is_periodic_and_lies_on_its_harmonics():
    exc = excitation()
    w = exc.profile(exc.start + 3 * exc.period + 17)
    assert np.all(w[:exc.start] == 0)
    one = w[exc.start:exc.start + exc.period]
    assert np.array_equal(one, w[exc.start + exc.period:exc.start + 2 * exc.period])
    spectrum = np.abs(np.fft.rfft(one)) * 2 / exc.period
    on = np.zeros(len(spectrum), dtype=bool)
    on[list(exc.harmonics)] = True
    assert np.allclose(spectrum[on], exc.amplitude, rtol=1e-9)
    assert np.max(spectrum[~on]) < 1e-12 * exc.amplitude  # no leakage
    back = rb.Multisine.from_json(exc.to_json())
    assert back == exc and np.array_equal(back.one_period(), exc.one_period())


@pytest.mark.parametrize("n", [4, 5, 12, 61])
def test_the_margins_spline_is_scipys_cubic_spline(n):
    from scipy.interpolate import CubicSpline

    from pilead_fmi.spline import Spline

    rng = np.random.default_rng(n)
    x = np.cumsum(rng.uniform(0.05, 0.3, n))  # uneven steps, as a log-omega grid with gaps
    y = np.column_stack([np.sin(3 * x), np.cumsum(rng.normal(size=n)), rng.normal(size=n)])
    want, got = CubicSpline(x, y), Spline(x, y)
    assert np.max(np.abs(got.c - want.c)) < 1e-12 * np.max(np.abs(want.c))
    at = np.concatenate([x, rng.uniform(x[0] - 0.1, x[-1] + 0.1, 200)])  # ends: extrapolated
    assert np.max(np.abs(got(at) - want(at))) < 1e-12 * np.max(np.abs(want(at)))
    assert got(float(x[2])).shape == want(float(x[2])).shape == (3,)
    assert Spline(x, y[:, 0])(at).shape == CubicSpline(x, y[:, 0])(at).shape == at.shape
    with pytest.raises(ValueError):
        Spline(x[:3], y[:3])


def test_grid_spans_a_tenth_of_the_crossover_to_a_quarter_of_the_sample_rate():
    omega_c = 40.0
    N, h = rb.tone_grid(omega_c, DT, FULL)
    w = 2 * math.pi * h / (N * DT)
    assert w[0] == pytest.approx(0.1 * omega_c, rel=1e-3)  # the fundamental
    assert w[-1] <= 0.25 * 2 * math.pi / DT and w[-1] > 0.2 * 2 * math.pi / DT
    ratio = w[1:] / w[:-1]
    above = w[:-1] >= 0.8 * omega_c
    # 20 a decade (12 % apart) from 0.8 omega_c on, within the rounding to harmonics
    assert np.all(ratio[above] < 10 ** (1 / 20) * 1.06)
    assert np.all(np.diff(h[w <= 0.8 * omega_c]) == 1)  # below it every harmonic
    Nq, hq = rb.tone_grid(omega_c, DT, QUICK)
    assert Nq == pytest.approx(N / 2, abs=1) and len(hq) < 0.6 * len(h)


def test_random_phases_are_seeded_and_bad_designs_are_refused():
    N, h = rb.tone_grid(40.0, DT, FULL)
    assert np.array_equal(rb.random_phases(h, N, FULL), rb.random_phases(h, N, FULL))
    other = dataclasses.replace(FULL, phase_seed=1)
    assert not np.array_equal(rb.random_phases(h, N, FULL), rb.random_phases(h, N, other))
    with pytest.raises(CannotFinish, match="too slow"):
        rb.tone_grid(0.01, DT, FULL)
    with pytest.raises(InputError):
        rb.Multisine(0, 100, (3, 2), 1.0, (0.0, 0.0))
    with pytest.raises(InputError):
        rb.RobustnessSettings(periods=1)


def test_amplitude_fills_the_room_to_the_nearer_limit():
    unit = rb.design(40.0, DT, 0, FULL)
    peak = float(np.max(np.abs(unit.one_period())))
    a = rb.amplitude(unit, 2.0, (0.0, 10.0), 0.01, FULL)
    # s_max x peak(w) + noise_sigmas x sigma_u = range_fraction x (u0 - u_min)
    assert FULL.s_max * a.value * peak + FULL.noise_sigmas * 0.01 == pytest.approx(0.8 * 2.0)
    assert "predicted SNR" in a.why
    assert rb.amplitude(unit, 8.0, (0.0, 10.0), 0.01, FULL).value == pytest.approx(a.value)
    with pytest.raises(CannotFinish, match="no room"):
        rb.amplitude(unit, 0.02, (0.0, 10.0), 0.01, FULL)


# -- the estimation on synthetic data ---------------------------------------------------------


def test_estimate_of_a_known_loop_without_noise():
    exc = excitation()
    S = sensitivity(PI, exc.omegas(DT))
    u = synthetic_u(S, exc, 1, FULL.periods)
    m = rb.estimate(u, exc, 1, DT, FULL)
    exact = exact_margins(PI, *CORE)
    v = m.values
    assert np.allclose(m.response.S, S, rtol=1e-9) and m.response.used.all()
    assert v.pm_deg == pytest.approx(exact["pm_deg"], abs=0.01)
    assert v.gm_db == pytest.approx(exact["gm_db"], abs=0.005)
    assert v.ms == pytest.approx(exact["ms"], rel=1e-3)
    assert v.delay_margin == pytest.approx(exact["delay_margin_s"], rel=1e-3)
    assert v.omega_c == pytest.approx(exact["omega_c"], rel=1e-3)
    assert max(m.sd.values()) < 1e-6  # no noise, no distortion: no spread
    assert m.distortion < 1e-9


def test_estimate_with_noise_lies_within_its_uncertainty():
    exc = excitation()
    S = sensitivity(PI, exc.omegas(DT))
    on_grid = rb.margins(exc.omegas(DT), S)
    for seed in (3, 4, 5):
        u = synthetic_u(S, exc, 1, FULL.periods, noise=0.01, seed=seed)
        m = rb.estimate(u, exc, 1, DT, FULL)
        for k in rb.SD_KEYS:
            assert abs(getattr(m.values, k) - getattr(on_grid, k)) <= 4 * m.sd[k], k
            assert m.sd[k] > 0
        point = m.to_json()["points"][10]
        assert set(point) == {"omega", "re", "im", "coherence", "snr", "distortion", "used"}
        assert 0 < point["coherence"] <= 1
    # The same noise twice as large: twice the standard error at every tone, and twice
    # the uncertainty of the margins read from the same points.
    double = rb.frequency_response(synthetic_u(S, exc, 1, FULL.periods, noise=0.02, seed=5),
                                   exc, 1, FULL.periods, DT, FULL)
    assert np.allclose(double.se, 2 * m.response.se, rtol=1e-6)
    wider = rb.uncertainty(dataclasses.replace(m.response, se=2 * m.response.se,
                                               sd_nl=2 * m.response.sd_nl), FULL)
    for k in rb.SD_KEYS:
        assert wider[k] / m.sd[k] == pytest.approx(2.0, rel=0.1), k


def test_monte_carlo_is_reproducible():
    exc = excitation()
    u = synthetic_u(sensitivity(PI, exc.omegas(DT)), exc, 1, FULL.periods, noise=3e-4)
    a = rb.estimate(u, exc, 1, DT, FULL)
    b = rb.estimate(u.copy(), exc, 1, DT, FULL)
    assert a.to_json() == b.to_json()
    c = rb.estimate(u, exc, 1, DT, dataclasses.replace(FULL, mc_seed=7))
    assert c.values == a.values and c.sd != a.sd
    assert c.sd["pm_deg"] == pytest.approx(a.sd["pm_deg"], rel=0.3)


def test_points_below_the_snr_threshold_are_left_out():
    exc = excitation()
    S = sensitivity(PI, exc.omegas(DT))
    u = synthetic_u(S, exc, 1, FULL.periods)
    # A disturbance at the three lowest tones, of another phase in every period.
    rng = np.random.default_rng(1)
    N = exc.period
    k = np.arange(N)
    for p in range(1 + FULL.periods):
        seg = slice(exc.start + p * N, exc.start + (p + 1) * N)
        for h in exc.harmonics[:3]:
            u[seg] += 0.2 * np.cos(2 * math.pi * h * k / N + rng.uniform(0, 2 * math.pi))
    m = rb.estimate(u, exc, 1, DT, FULL)
    assert not m.response.used[:3].any() and m.response.used[5:].all()
    points = m.to_json()["points"]
    assert [p["used"] for p in points[:3]] == [False, False, False]
    assert points[0]["snr"] < FULL.min_snr <= points[5]["snr"]
    exact = exact_margins(PI, *CORE)
    assert m.values.pm_deg == pytest.approx(exact["pm_deg"], abs=0.05)


def test_a_low_frequency_phase_near_minus_180_deg_keeps_its_branch():
    # A type-one loop with integral action starts near -180 deg (friction takes the
    # actuator's PI loop there): arg L at the lowest point may read -179 or +179 deg.
    exc = excitation()
    w = exc.omegas(DT)
    S = sensitivity(PI, w)
    ref = rb.margins(w, S)
    for deg in (-179.0, -181.0):
        L = 1 / S - 1
        L[0] = abs(L[0]) * np.exp(1j * math.radians(deg))
        v = rb.margins(w, 1 / (1 + L))
        assert v.pm_deg == pytest.approx(ref.pm_deg, abs=0.5) and v.gm_db == pytest.approx(
            ref.gm_db, abs=0.05)


def test_gain_margin_is_null_where_the_phase_never_crosses():
    # L = K / (s (T s + 1)): the phase tends to -180 deg and never crosses it.
    K, T = 50.0, 0.01
    N, h = rb.tone_grid(40.0, DT, FULL)
    w = 2 * math.pi * h / (N * DT)
    L = K / (1j * w * (1j * w * T + 1))
    v = rb.margins(w, 1 / (1 + L))
    wc = math.sqrt((-1 + math.sqrt(1 + 4 * K**2 * T**2)) / (2 * T**2))
    pm = 90.0 - math.degrees(math.atan(wc * T))
    assert v.gm_db is None and v.omega_180 is None
    assert v.omega_c == pytest.approx(wc, rel=1e-4)
    assert v.pm_deg == pytest.approx(pm, abs=0.01)
    assert v.delay_margin == pytest.approx(math.radians(pm) / wc, rel=1e-4)
    assert rb.Margins(v, dict.fromkeys(rb.SD_KEYS), rb.FrequencyResponse(
        w, 1 / (1 + L), *(np.zeros(len(w)),) * 4, np.ones(len(w), bool)),
        rb.Multisine(0, N, tuple(int(x) for x in h), 1.0, (0.0,) * len(h)), 1, 5
    ).to_json()["gm_db"] is None


def test_the_worst_of_several_crossovers():
    # An integrator with an anti-resonance and a resonance above it (a collocated flexible
    # axis): |L| crosses 1 three times.
    def L(w):
        s = 1j * w
        return (60 / s * np.exp(-0.002 * s) * (s * s + 24 * s + 120**2) / 120**2
                * 200**2 / (s * s + 40 * s + 200**2))

    dense = np.logspace(0, 4, 400_000)
    lm = np.log(np.abs(L(dense)))
    ph = np.unwrap(np.angle(L(dense)))
    i = np.flatnonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))
    truth = [(dense[j], rb.wrap_deg(180 + math.degrees(ph[j]))) for j in i]
    assert len(truth) == 3
    N, h = rb.tone_grid(40.0, DT, FULL)
    w = 2 * math.pi * h / (N * DT)
    v = rb.margins(w, 1 / (1 + L(w)))
    assert len(v.crossovers) == 3
    for (w1, p1), (w2, p2) in zip(v.crossovers, truth, strict=True):
        assert w1 == pytest.approx(w2, rel=2e-3) and p1 == pytest.approx(p2, abs=1.0)
    worst = min(truth, key=lambda c: abs(c[1]))
    assert v.pm_deg == pytest.approx(abs(worst[1]), abs=0.2) and v.omega_c == pytest.approx(
        worst[0], rel=1e-3)
    assert v.delay_margin == pytest.approx(min(math.radians(p % 360) / w for w, p in truth),
                                           rel=3e-3)


def test_a_resonance_a_turn_below_does_not_make_the_phase_margin_negative():
    # A PI loop on an axis with a lightly damped load-side resonance at 600 rad/s: |L|
    # crosses 1 near 100 rad/s (the crossover that matters, 43 deg) and twice more on the
    # resonance's peak, where L lies far from -1 but its unwrapped phase 90 deg below
    # -360 (reported as a margin of -269 deg).
    def L(w):
        s = 1j * w
        return (100 / s * (1 + 30 / s) * np.exp(-0.005 * s)
                * 600**2 / (s * s + 2 * 0.01 * 600 * s + 600**2))

    dense = np.logspace(0, 4, 400_000)
    Ld = L(dense)
    ph = np.unwrap(np.angle(Ld))
    i = np.flatnonzero(np.diff(np.sign(np.log(np.abs(Ld)))) != 0)
    unwrapped = [180 + math.degrees(ph[j]) for j in i]
    assert len(i) == 3 and min(unwrapped) < -180  # what was reported as the margin
    assert np.min(np.abs(1 + Ld)) > 0.5  # the Nyquist curve keeps well away from -1
    distance = [abs(rb.wrap_deg(p)) for p in unwrapped]
    N, h = rb.tone_grid(60.0, DT, FULL)
    w = 2 * math.pi * h / (N * DT)
    v = rb.margins(w, 1 / (1 + L(w)))
    assert v.pm_deg >= 0
    assert v.pm_deg == pytest.approx(min(distance), abs=0.3)
    assert v.omega_c == pytest.approx(dense[i[int(np.argmin(distance))]], rel=2e-3)
    assert all(-180 < p <= 180 for _, p in v.crossovers)


def test_distortion_is_read_between_the_tones():
    exc = excitation()
    S = sensitivity(PI, exc.omegas(DT))
    linear = rb.estimate(synthetic_u(S, exc, 1, FULL.periods, noise=1e-3), exc, 1, DT, FULL)
    bent = rb.estimate(synthetic_u(S, exc, 1, FULL.periods, noise=1e-3, cubic=0.3), exc, 1,
                       DT, FULL)
    # The noise alone leaves the free harmonics at the noise level; a cubic answer (2 % of
    # S here) puts its products there, and S carries the distortion in its uncertainty.
    assert linear.distortion < 0.001 < 0.01 < bent.distortion < 0.03
    assert bent.sd["pm_deg"] > 20 * linear.sd["pm_deg"]


# -- the experiment on the linear servo FMU ----------------------------------------------------


def test_an_experiment_carries_its_excitation_to_the_plant_input():
    exc = excitation(start=300)
    exp = Experiment(Controller.p(200.0), 0.005, 0.3, u_ff=0.5, excitation=exc, step="x")
    assert Experiment.from_json(json.loads(json.dumps(exp.to_json()))) == exp
    assert exp.key() != dataclasses.replace(exp, excitation=None).key()
    assert exp.key() != dataclasses.replace(exp, excitation=exc.scaled(0.5)).key()
    runner, setup = open_plant(PlantSpec(model="linear_servo"))
    with runner.plant:
        tr = runner.run(exp, 0, None)
    # u = Kp e + u_ff + w: the recorded u is what the plant got, the excitation included.
    w = tr.u - 200.0 * tr.e - 0.5
    assert np.allclose(w, exc.profile(tr.n), atol=1e-12)


def _procedure_controllers(K, T, tau, kp0):
    runner, setup = open_plant(PlantSpec(model="linear_servo", params={
        "gain": K, "lag": T, "dead_time": tau}))
    with runner.plant:
        s = Session(runner, setup)
        st = TuningSettings(kp0=kp0)
        ti, Ti = integrator_time(s, st, kp0)
        g = gain(s, st, kp0, Ti, ti.omega)
        _, pid = ziegler_nichols(s, st, kp0, ti.omega)
    return {"PI": Controller.pi(g.Kp, Ti), "PI-Lead": lead(g.Kp, Ti, st), "PID": pid}


def _fixed_controllers(K, T, tau):
    ku, wu = ultimate(Controller.p, 10, 1e5, K, T, tau)
    tu = 2 * math.pi / wu
    return {"PI": PI, "PI-Lead": lead(PI.Kp, PI.Ti, TuningSettings()),
            "PID": Controller.pid(0.6 * ku, 0.5 * tu, 0.125 * tu)}


SERVOS = {"core": (*CORE, None), "slow": (0.04, 0.01, 0.02, 400.0)}


@pytest.fixture(scope="module")
def servo_controllers():
    """The paper's core with the PI of issue 9 and the exact ZN-PID; a second plant with
    the controllers the procedure tunes on it."""
    return {"core": _fixed_controllers(*CORE),
            "slow": _procedure_controllers(*SERVOS["slow"])}


def _measure(servo, controllers, noise, settings=FULL, names=("PI", "PI-Lead", "PID")):
    K, T, tau, _ = SERVOS[servo]
    runner, setup = open_plant(PlantSpec(model="linear_servo", params={
        "gain": K, "lag": T, "dead_time": tau, "noise_amplitude": noise}))
    with runner.plant:
        s = Session(runner, setup)
        out = {n: loop_robustness(s, TuningSettings(), settings, n, controllers[n])
               for n in names}
    return out, s


TOLERANCE = {"pm_deg": 2.0, "gm_db": 0.5}  # absolute, deg and dB
RELATIVE = {"ms": 0.03, "delay_margin": 0.05}


@pytest.mark.slow
@pytest.mark.parametrize("noise", [0.0, 1e-5], ids=["noise-free", "noisy"])
@pytest.mark.parametrize("servo", list(SERVOS))
def test_margins_on_the_linear_servo(servo, noise, servo_controllers):
    K, T, tau, _ = SERVOS[servo]
    controllers = servo_controllers[servo]
    measured, s = _measure(servo, controllers, noise)
    for name, r in measured.items():
        v, exact = r.margins.values, exact_margins(controllers[name], K, T, tau)
        assert abs(v.pm_deg - exact["pm_deg"]) <= TOLERANCE["pm_deg"], name
        assert abs(v.gm_db - exact["gm_db"]) <= TOLERANCE["gm_db"], name
        assert abs(v.ms / exact["ms"] - 1) <= RELATIVE["ms"], name
        assert abs(v.delay_margin / exact["delay_margin_s"] - 1) <= RELATIVE["delay_margin"], name
        assert abs(v.omega_c / exact["omega_c"] - 1) <= 0.02, name
        fr = r.margins.response  # every point where the margins are read is good
        assert fr.used[fr.omega <= 3 * v.omega_180].all()
        assert r.run.experiment.excitation == r.margins.excitation
        assert r.margins.distortion < 0.005  # a linear plant
    # Every experiment went through the session: a step and a robustness run per loop.
    assert [run.experiment.step for run in s.runs] == ["robustness (step)", "robustness"] * 3


@pytest.mark.slow
def test_uncertainty_covers_the_error_at_ten_times_the_noise(servo_controllers):
    K, T, tau, _ = SERVOS["core"]
    controllers = servo_controllers["core"]
    measured, _ = _measure("core", controllers, 1e-4, names=("PI", "PI-Lead"))
    for name, r in measured.items():
        m, exact = r.margins, exact_margins(controllers[name], K, T, tau)
        fr = m.response
        # What a noise-free reading on the same grid gives: the interpolation's own error.
        grid = rb.margins(fr.omega[fr.used], sensitivity(controllers[name], fr.omega[fr.used]))
        for key, ex in (("pm_deg", "pm_deg"), ("gm_db", "gm_db"), ("ms", "ms"),
                        ("delay_margin", "delay_margin_s"), ("omega_c", "omega_c")):
            bias = abs(getattr(grid, key) - exact[ex])
            assert abs(getattr(m.values, key) - exact[ex]) <= 4 * m.sd[key] + bias, (name, key)
        assert abs(m.values.pm_deg - exact["pm_deg"]) <= TOLERANCE["pm_deg"]


@pytest.mark.slow
def test_quick_margins_on_the_linear_servo(servo_controllers):
    K, T, tau, _ = SERVOS["core"]
    controllers = servo_controllers["core"]
    quick, _ = _measure("core", controllers, 1e-5, settings=QUICK)
    for name, r in quick.items():
        v, exact = r.margins.values, exact_margins(controllers[name], K, T, tau)
        assert abs(v.pm_deg - exact["pm_deg"]) <= TOLERANCE["pm_deg"], name
        assert abs(v.gm_db - exact["gm_db"]) <= TOLERANCE["gm_db"], name
        assert abs(v.ms / exact["ms"] - 1) <= RELATIVE["ms"], name
        assert abs(v.delay_margin / exact["delay_margin_s"] - 1) <= RELATIVE["delay_margin"], name
        assert len(r.margins.excitation.harmonics) <= 32


# -- the robustness part of the procedure -----------------------------------------------------


@pytest.mark.slow
def test_tune_measures_every_loop_on_the_linear_servo(tmp_path, capsys):
    K, T, tau, _ = SERVOS["core"]
    code = main(["tune", "--model", "linear_servo", "--kp0", "300", "--robustness", "quick",
                 "--log", "off", "--no-plots", "--log-dir", str(tmp_path), "--json",
                 str(tmp_path / "r.json")])
    out = capsys.readouterr().out
    assert code == 0 and "Robustness, measured" in out
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["settings"]["robustness"] == "quick"
    c = {n: Controller.from_params({k: v for k, v in p.items() if k != "equation"})
         for n, p in r["controllers"].items()}
    for name, m in r["robustness"].items():
        exact = exact_margins(c[name], K, T, tau)
        assert abs(m["pm_deg"] - exact["pm_deg"]) <= TOLERANCE["pm_deg"], name
        assert abs(m["gm_db"] - exact["gm_db"]) <= TOLERANCE["gm_db"], name
        assert abs(m["ms"] / exact["ms"] - 1) <= RELATIVE["ms"], name
        assert abs(m["delay_margin_s"] / exact["delay_margin_s"] - 1) <= RELATIVE["delay_margin"]
        # No known range: the amplitude is bounded by the effort the P and PI steps used.
        assert "the effort of the session's P and PI steps" in m["amplitude_why"]
        assert m["step_index"] < m["index"] and m["duration"] > 0
    steps = [run["step"] for run in r["runs"]]
    # The PI's loop is measured before step 3 (the Lead is predicted from it), at a step of
    # its own; the others at their comparison steps.
    assert steps.count("robustness") == 3 and steps.count("robustness (step)") == 1
    assert steps.index("robustness (step)") < steps.index("comparison")


@pytest.mark.slow
def test_robustness_off_and_bad_values(tmp_path, capsys):
    code = main(["zn", "--model", "linear_servo", "--kp0", "300", "--robustness", "off",
                 "--log", "off", "--no-plots", "--log-dir", str(tmp_path), "--json",
                 str(tmp_path / "r.json")])
    r = json.loads((tmp_path / "r.json").read_text())
    assert code == 0 and "robustness" not in r and "robustness" not in r["completed_parts"]
    assert all(run["step"] != "robustness" for run in r["runs"])
    capsys.readouterr()
    with pytest.raises(SystemExit) as done:
        main(["tune", "--robustness", "sometimes", "--log", "off"])
    err = capsys.readouterr().err.strip().splitlines()
    assert done.value.code == 2 and len(err) == 1 and "--robustness" in err[0]
    with pytest.raises(InputError, match="robustness: must be one of full, quick, off"):
        TuningSettings(robustness="slow")


# -- the robustness run ends when its margins are decided ------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("noise", [1e-5, 1e-4], ids=["quiet", "noisy"])
def test_a_robustness_run_cut_where_it_was_decided_reads_as_the_whole_run(noise):
    """The PI's robustness run on the linear core, recorded at its planned length and cut
    where its Stop decides: the margins of the cut run lie within their standard deviations
    of the whole run's and within the tolerances of the exact ones. A quiet loop is decided
    at the first look, two periods after the transient (one less than before: the margins of
    the first period alone agree); a noisier one may need more, never fewer."""
    from pilead_fmi import decided
    from pilead_fmi.session import seed_for

    K, T, tau = CORE
    runner, setup = open_plant(PlantSpec(model="linear_servo", params={
        "gain": K, "lag": T, "dead_time": tau, "noise_amplitude": noise}))
    with runner.plant:
        s = Session(runner, setup)
        r = loop_robustness(s, TuningSettings(), FULL, "PI", PI)
        exp, live = r.run.experiment, r.run.trace
        # the same noise draw as the live run, at its planned length
        whole = runner.run(dataclasses.replace(exp, stop=None), r.run.index,
                           seed_for(s.seed, r.run.index))
    N, discard = exp.excitation.period, exp.stop.discard
    assert exp.stop.kind == "multisine" and exp.stop.min_periods == 2
    assert not whole.decided and whole.n == exp.ticks()
    cut = decided.cut(whole, exp, s.analysis, s.setup.u_range, exp.ticks())
    assert cut.n == live.n  # a replay cuts where the live run stopped
    periods = (cut.n - exp.excitation.start) // N - discard
    assert 2 <= periods <= FULL.periods
    if noise == 1e-5:
        assert cut.decided and periods == 2
        assert cut.n == exp.excitation.start + (discard + 2) * N  # plant seconds from the count
    a = rb.estimate(whole.u, exp.excitation, discard, DT, FULL)
    b = rb.estimate(cut.u, exp.excitation, discard, DT, FULL, periods)
    exact = exact_margins(PI, K, T, tau)
    for key in ("pm_deg", "gm_db", "ms", "delay_margin"):
        va, vb = getattr(a.values, key), getattr(b.values, key)
        assert abs(va - vb) <= a.sd[key] + b.sd[key], key
    assert abs(b.values.pm_deg - exact["pm_deg"]) <= TOLERANCE["pm_deg"]
    assert abs(b.values.gm_db - exact["gm_db"]) <= TOLERANCE["gm_db"]
    assert abs(b.values.ms / exact["ms"] - 1) <= RELATIVE["ms"]


@pytest.mark.parametrize("level,refined", [(10.0, False), (0.5, True)])
def test_a_peak_where_l_is_large_all_around_is_left_to_the_coarse_grid(level, refined):
    """A sharp peak of |L| (half again above its neighbours, well above the noise) gets a
    second, denser run where it can move a margin; where |L| is at least refine_floor at
    both neighbours (tens, far below the crossover, where a slewing drive's distortion
    zig-zags) |S| stays under 0.5 there and no crossing lies in the band: no second run."""
    omega = np.geomspace(1.0, 100.0, 41)
    n = len(omega)
    L = np.full(n, level * np.exp(-2j))  # flat at -115 deg, with a peak at point 20
    L[20] *= 1.5
    S = 1.0 / (1.0 + L)
    fr = rb.FrequencyResponse(omega, S, 1e-4 * np.abs(S), np.zeros(n), np.ones(n),
                              np.full(n, 1e3), np.ones(n, dtype=bool))
    bands = rb.sharp_peaks(fr, FULL)
    assert bool(bands) is refined
    if refined:
        assert bands == [(float(omega[19]), float(omega[21]))]
