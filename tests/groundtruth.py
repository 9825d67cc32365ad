"""Exact loop properties of the linear servo G(s) = K exp(-s tau) / (s (T s + 1)) under
the sampled loop that pilead-fmi runs: zero-order hold at dt, the plant's dead time of
whole samples, and no further delay of the loop's own (u[k] is computed from y[k] and
applied over [k dt, (k + 1) dt]), with the controller discretised as the loop does."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq

from pilead_fmi.control import Controller

DT = 1e-4


@functools.lru_cache(maxsize=64)
def zoh_plant(K: float, T: float, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of the lag and integrator (states: position, velocity)."""
    A = np.array([[0.0, 1.0], [0.0, -1.0 / T]])
    B = np.array([[0.0], [K / T]])
    M = expm(np.block([[A, B], [np.zeros((1, 3))]]) * dt)
    return M[:2, :2], M[:2, 2]


def dominant_pole(c: Controller, K: float, T: float, tau: float) -> tuple[float, float]:
    """|z| and frequency (rad/s) of the closed loop's largest pole."""
    Ap, Bp = zoh_plant(K, T)
    D = int(round(tau / DT))
    d = c.discretize(DT)
    nc = len(d.B)
    n = 2 + D + nc
    y = np.zeros(n)
    y[2 + D - 1 if D else 0] = 1.0  # the measured output: the end of the delay line
    u = np.zeros(n)
    u[2 + D:] = d.C
    u -= d.D * y
    A = np.zeros((n, n))
    A[:2, :] = np.outer(Bp, u)
    A[:2, :2] += Ap
    if D:
        A[2, 0] = 1.0
        for i in range(1, D):
            A[2 + i, 1 + i] = 1.0
    A[2 + D:, 2 + D:] = d.A
    A[2 + D:, :] -= np.outer(d.B, y)
    ev = np.linalg.eigvals(A)
    i = int(np.argmax(np.abs(ev)))
    return float(abs(ev[i])), float(abs(np.angle(ev[i])) / DT)


def ultimate(make, lo: float, hi: float, K: float, T: float, tau: float) -> tuple[float, float]:
    """The parameter value in [lo, hi] where the loop is marginally stable, and the
    oscillation frequency there."""
    v = brentq(lambda p: dominant_pole(make(p), K, T, tau)[0] - 1.0, lo, hi, xtol=1e-10)
    return v, dominant_pole(make(v), K, T, tau)[1]


def loop_response(c: Controller, K: float, T: float, tau: float, w: np.ndarray) -> np.ndarray:
    """L(exp(j w dt)) = C(z) G(z) of the sampled loop at the frequencies ``w`` (rad/s)."""
    Ap, Bp = zoh_plant(K, T)
    d = c.discretize(DT)
    z = np.exp(1j * np.asarray(w, dtype=np.float64) * DT)
    G = np.linalg.solve(z[:, None, None] * np.eye(2) - Ap, np.broadcast_to(
        Bp.astype(complex)[:, None], (len(z), 2, 1)))[:, 0, 0]
    G *= z ** (-int(round(tau / DT)))
    n = len(d.B)
    if n:
        x = np.linalg.solve(z[:, None, None] * np.eye(n) - d.A, np.broadcast_to(
            d.B.astype(complex)[:, None], (len(z), n, 1)))[:, :, 0]
        C = x @ d.C + d.D
    else:
        C = np.full(len(z), d.D)
    return C * G


def phase_margin(c: Controller, K: float, T: float, tau: float) -> float:
    """The phase margin (deg) of the sampled loop at its gain crossover."""
    w = np.logspace(-1, 4, 4000)
    L = loop_response(c, K, T, tau, w)
    mag = np.abs(L)
    i = int(np.flatnonzero(mag < 1.0)[0])
    f = lambda lw: abs(loop_response(c, K, T, tau, np.array([math.exp(lw)]))[0]) - 1.0  # noqa
    wc = math.exp(brentq(f, math.log(w[i - 1]), math.log(w[i])))
    phase = np.unwrap(np.angle(loop_response(c, K, T, tau, np.linspace(w[0], wc, 20000))))
    return float(180.0 + math.degrees(phase[-1]))


NYQUIST = math.pi / DT


def _dense(c: Controller, K: float, T: float, tau: float, n: int = 20000
           ) -> tuple[np.ndarray, np.ndarray]:
    """L on a logarithmic grid from 0.1 rad/s to just below the Nyquist frequency, fine
    enough that the unwrapped phase of the dead time steps by well under 180 deg."""
    w = np.logspace(-1, math.log10(0.999 * NYQUIST), n)
    return w, loop_response(c, K, T, tau, w)


def _at(c: Controller, K: float, T: float, tau: float, w: float) -> complex:
    return complex(loop_response(c, K, T, tau, np.array([w]))[0])


def gain_crossover(c: Controller, K: float, T: float, tau: float) -> tuple[float, float]:
    """The (first) gain crossover omega_c (rad/s) and the phase margin there (deg)."""
    w, L = _dense(c, K, T, tau)
    i = int(np.flatnonzero(np.abs(L) < 1.0)[0])
    wc = math.exp(brentq(lambda lw: abs(_at(c, K, T, tau, math.exp(lw))) - 1.0,
                         math.log(w[i - 1]), math.log(w[i]), xtol=1e-14))
    phase = np.unwrap(np.angle(np.append(L[:i], _at(c, K, T, tau, wc))))
    return wc, float(180.0 + math.degrees(phase[-1]))


def gain_margin_db(c: Controller, K: float, T: float, tau: float) -> float | None:
    """The gain margin (dB): the smallest -20 log10 |L| where L crosses the negative real
    axis with |L| < 1, up to the Nyquist frequency; None where it never does."""
    w, L = _dense(c, K, T, tau)
    ph = np.unwrap(np.angle(L))
    band = np.floor((ph - math.pi) / (2 * math.pi))  # which odd multiple of pi lies below
    cross = np.flatnonzero(band[:-1] != band[1:])
    # Refine the three crossings of largest |L| (the dead time makes dozens up to Nyquist).
    cross = cross[np.argsort(-np.abs(L[cross]))[:3]]
    best = None
    for i in cross:
        level = math.pi + 2 * math.pi * max(band[i], band[i + 1])
        shift = ph[i] - np.angle(L[i])  # the unwrapping offset at point i

        def f(lw, level=level, shift=shift):
            p = np.angle(_at(c, K, T, tau, math.exp(lw))) + shift
            return math.remainder(p - level, 2 * math.pi)

        w180 = math.exp(brentq(f, math.log(w[i]), math.log(w[i + 1]), xtol=1e-14))
        g = -20.0 * math.log10(abs(_at(c, K, T, tau, w180)))
        if g > 0 and (best is None or g < best):
            best = g
    return best


def peak_sensitivity(c: Controller, K: float, T: float, tau: float) -> float:
    """Ms = max |1 / (1 + L)| up to the Nyquist frequency."""
    from scipy.optimize import minimize_scalar

    w, L = _dense(c, K, T, tau)
    s = np.abs(1.0 / (1.0 + L))
    k = int(np.argmax(s))
    lo, hi = math.log(w[max(k - 1, 0)]), math.log(w[min(k + 1, len(w) - 1)])
    res = minimize_scalar(lambda lw: -abs(1.0 / (1.0 + _at(c, K, T, tau, math.exp(lw)))),
                          bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
    return float(max(-res.fun, s[k]))


def delay_margin(c: Controller, K: float, T: float, tau: float) -> float:
    """The extra delay (s) that closes the phase margin at the crossover: pm / omega_c."""
    wc, pm = gain_crossover(c, K, T, tau)
    return math.radians(pm) / wc


def margins(c: Controller, K: float, T: float, tau: float) -> dict[str, float | None]:
    """The exact pm (deg), gm (dB), Ms, delay margin (s) and omega_c (rad/s) of the loop."""
    wc, pm = gain_crossover(c, K, T, tau)
    return {"pm_deg": pm, "gm_db": gain_margin_db(c, K, T, tau),
            "ms": peak_sensitivity(c, K, T, tau), "delay_margin_s": math.radians(pm) / wc,
            "omega_c": wc}


# -- any linear plant in state space: the two-mass servo, dead time over lag ----------------


def two_mass_ss(K: float, T: float, w_anti: float, zeta_anti: float, w_res: float,
                zeta_res: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """tests/models/two_mass as (A, B, C): states q, q' of D(s) q = u, velocity, position."""
    wz, wp = w_anti, w_res
    # u2 = N(s) q = (wp/wz)^2 (u - q - 2 zeta_res q'/wp) + 2 zeta_anti q'/wz + q
    r = (wp / wz) ** 2
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-wp**2, -2 * zeta_res * wp, 0.0, 0.0],
                  [K / T * (1 - r), K / T * (2 * zeta_anti / wz - r * 2 * zeta_res / wp),
                   -1.0 / T, 0.0],
                  [0.0, 0.0, 1.0, 0.0]])
    B = np.array([0.0, wp**2, K / T * r, 0.0])
    C = np.array([0.0, 0.0, 0.0, 1.0])
    return A, B, C


def lag_ss(K: float, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K / (s (T s + 1)) as (A, B, C): position, velocity."""
    return (np.array([[0.0, 1.0], [0.0, -1.0 / T]]), np.array([0.0, K / T]),
            np.array([1.0, 0.0]))


@dataclasses.dataclass(frozen=True)
class SampledPlant:
    """A continuous plant (A, B, C) under the zero-order hold at DT, with a dead time of
    whole samples, as the FMUs of tests/models and models/ run under the loop."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    tau: float = 0.0

    @functools.cached_property
    def discrete(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.B)
        M = expm(np.block([[self.A, self.B[:, None]], [np.zeros((1, n + 1))]]) * DT)
        return M[:n, :n], M[:n, n]

    @property
    def delay(self) -> int:
        return int(round(self.tau / DT))

    def G(self, w: np.ndarray) -> np.ndarray:
        Ad, Bd = self.discrete
        z = np.exp(1j * np.asarray(w, dtype=np.float64) * DT)
        n = len(Bd)
        x = np.linalg.solve(z[:, None, None] * np.eye(n) - Ad, np.broadcast_to(
            Bd.astype(complex)[:, None], (len(z), n, 1)))[:, :, 0]
        return (x @ self.C) * z ** (-self.delay)

    def L(self, c: Controller, w: np.ndarray) -> np.ndarray:
        """C(z) G(z) of the sampled loop at ``w`` (rad/s)."""
        d = c.discretize(DT)
        z = np.exp(1j * np.asarray(w, dtype=np.float64) * DT)
        n = len(d.B)
        if n:
            x = np.linalg.solve(z[:, None, None] * np.eye(n) - d.A, np.broadcast_to(
                d.B.astype(complex)[:, None], (len(z), n, 1)))[:, :, 0]
            Cz = x @ d.C + d.D
        else:
            Cz = np.full(len(z), d.D)
        return Cz * self.G(w)

    def pole_radius(self, c: Controller) -> float:
        """The largest |z| of the closed loop's poles (>= 1: not stable)."""
        Ad, Bd = self.discrete
        np_, D = len(Bd), self.delay
        d = c.discretize(DT)
        nc = len(d.B)
        n = np_ + D + nc
        y = np.zeros(n)  # the measured output: the plant's, or the end of the delay line
        if D:
            y[np_ + D - 1] = 1.0
        else:
            y[:np_] = self.C
        u = np.zeros(n)
        u[np_ + D:] = d.C
        u -= d.D * y
        A = np.zeros((n, n))
        A[:np_, :] = np.outer(Bd, u)
        A[:np_, :np_] += Ad
        if D:
            A[np_, :np_] = self.C
            for i in range(1, D):
                A[np_ + i, np_ + i - 1] = 1.0
        A[np_ + D:, np_ + D:] = d.A
        A[np_ + D:, :] -= np.outer(d.B, y)
        return float(np.max(np.abs(np.linalg.eigvals(A))))

    def margins(self, c: Controller) -> dict[str, float | bool | None]:
        """The exact margins of the sampled loop on a dense grid up to the Nyquist frequency:
        stable, pm_deg (the worst over the gain crossovers, each the distance of L to -1
        along the unit circle there), gm_db
        (the smallest over the crossings of the negative real axis with |L| < 1), ms."""
        w = np.logspace(-1, math.log10(0.999 * NYQUIST), 200_000)
        L = self.L(c, w)
        mag = np.abs(L)
        cross = np.flatnonzero((mag[:-1] >= 1) != (mag[1:] >= 1))
        # each crossover's distance to -1 along the unit circle (a crossover on a resonance,
        # far from -1, has nearly 180 deg)
        pms = [180.0 - abs(math.degrees(float(np.angle(L[i])))) for i in cross]
        neg = np.flatnonzero((np.sign(L.imag[:-1]) != np.sign(L.imag[1:])) & (L.real[:-1] < 0))
        gms = [-20 * math.log10(mag[i]) for i in neg if mag[i] < 1]
        return {"stable": self.pole_radius(c) < 1.0, "pm_deg": min(pms) if pms else None,
                "gm_db": min(gms) if gms else None, "ms": float(np.max(1 / np.abs(1 + L)))}
# -- the resonant servo (tests/models/resonant_servo), through python-control ---------------


def resonant_plant(K: float, T: float, wp: float, zp: float, wz: float, zz: float):
    """The continuous plant of tests/models/resonant_servo without its dead time, as a
    python-control state-space system (the model's own realisation)."""
    import control

    a0, a1 = wp * wp, 2 * zp * wp
    if wz > 0:
        g = wp * wp / (wz * wz)
        d, b1, b0 = g, g * (2 * zz * wz - a1), a0 * (1 - g)
    else:
        d, b1, b0 = 0.0, 0.0, a0
    A = np.array([[0, 1, 0, 0], [-a0, -a1, 0, 0], [K * b0 / T, K * b1 / T, -1 / T, 0],
                  [0, 0, 1, 0]], dtype=float)
    B = np.array([[0], [1], [K * d / T], [0]], dtype=float)
    return control.ss(A, B, np.array([[0, 0, 0, 1.0]]), 0)


def resonant_loop(c: Controller, plant: dict, w: np.ndarray) -> np.ndarray:
    """L(exp(j w dt)) of the sampled loop around the resonant servo: the plant's ZOH
    discretisation by python-control, its dead time in whole samples, the controller as
    the loop discretises it."""
    import control

    Gd = control.c2d(resonant_plant(plant["gain"], plant["lag"], plant["wp"], plant["zp"],
                                    plant["wz"], plant["zz"]), DT, "zoh")
    z = np.exp(1j * np.asarray(w, dtype=np.float64) * DT)
    Ad, Bd, Cd = (np.asarray(m, dtype=float) for m in (Gd.A, Gd.B, Gd.C))
    x = np.linalg.solve(z[:, None, None] * np.eye(len(Ad)) - Ad, np.broadcast_to(
        Bd.astype(complex), (len(z), *Bd.shape)))[:, :, 0]
    G = (x @ Cd[0]) * z ** (-int(round(plant["dead_time"] / DT)))
    d = c.discretize(DT)
    n = len(d.B)
    if n:
        x = np.linalg.solve(z[:, None, None] * np.eye(n) - d.A, np.broadcast_to(
            d.B.astype(complex)[:, None], (len(z), n, 1)))[:, :, 0]
        C = x @ d.C + d.D
    else:
        C = np.full(len(z), d.D)
    return C * G


def resonant_margins(c: Controller, plant: dict) -> dict[str, float | None]:
    """The exact gain margin (dB), Ms and phase margin (deg, at the crossover nearest -1)
    of the sampled loop around the resonant servo, on a grid dense enough (300 000 points
    up to the Nyquist frequency, 0.004 % apart) that they are known to well under 0.01 dB
    and 0.01 %."""
    w = np.logspace(-1, math.log10(0.999 * NYQUIST), 300_000)
    L = resonant_loop(c, plant, w)
    ph = np.unwrap(np.angle(L))
    band = np.floor((ph - math.pi) / (2 * math.pi))
    cross = np.flatnonzero(band[:-1] != band[1:])
    g = -20 * np.log10(np.abs(L[cross]))
    g = g[g > 0]
    lm = np.log(np.abs(L))
    xc = np.flatnonzero((lm[:-1] >= 0) != (lm[1:] >= 0))
    pm = [abs(math.remainder(180 + math.degrees(ph[i]), 360)) for i in xc]
    return {"gm_db": float(g.min()) if len(g) else None,
            "ms": float(np.max(np.abs(1 / (1 + L)))), "pm_deg": min(pm) if pm else None}


def _plant_at(K: float, T: float, tau: float, w: float) -> complex:
    """G(exp(j w dt)) of the sampled loop: the ZOH plant and its dead time, no controller."""
    return complex(loop_response(Controller.p(1.0), K, T, tau, np.array([w]))[0])


def relay_describing_function(K: float, T: float, tau: float, d: float,
                              h: float) -> tuple[float, float]:
    """The relay's (Ku, Tu) that the describing function predicts on the sampled loop:
    G(exp(j w dt)) = -1 / N(a), N(a) = 4 d / (pi a) exp(-j arcsin(h / a)), solved for w and a
    by fixed-point iteration on phi = arcsin(h / a); Ku = 4 d / (pi a)."""
    D = int(round(tau / DT))

    def phase(w: float) -> float:
        # Unwrapped: the integrator's -90 deg and the dead time's phase taken out and added
        # back exactly; what is left (the lag and the hold) lies in (-180, 0) deg.
        rest = _plant_at(K, T, tau, w) * np.exp(1j * (w * D * DT + math.pi / 2))
        return float(np.angle(rest) - math.pi / 2 - w * D * DT)

    phi = 0.0
    for _ in range(50):
        w = brentq(lambda x, phi=phi: phase(x) + math.pi - phi, 1e-2, 0.99 * NYQUIST,
                   xtol=1e-12)
        a = 4 * d / math.pi * abs(_plant_at(K, T, tau, w))
        phi = math.asin(min(h / a, 1.0))
    return 4 * d / (math.pi * a), 2 * math.pi / w


def relay_limit_cycle(K: float, T: float, tau: float, d: float, h: float,
                      harmonics: int = 4001) -> tuple[float, float]:
    """The relay's exact symmetric limit cycle on G(s) = K exp(-s tau') / (s (T s + 1)),
    tau' = tau + dt / 2 (the sampled relay switches half a tick late on average), as
    (4 d / (pi a), Tu) with a its exact peak amplitude: the Fourier series of the square
    wave's response (every odd harmonic, Tsypkin's method), the period where it switches
    at y = r - h. The describing function keeps the first harmonic only."""
    n = np.arange(1, 2 * harmonics, 2, dtype=np.float64)
    tau_e = tau + DT / 2

    def series(w: float, t: np.ndarray) -> np.ndarray:
        s = 1j * n * w
        G = K * np.exp(-s * tau_e) / (s * (T * s + 1))
        c = 4 * d / (n * math.pi) * G  # y - r = sum Im(c exp(j n w t)), u switching to +d at 0
        return np.imag(np.exp(1j * np.outer(t, n * w)) @ c)

    def at_switch(w: float) -> float:
        return float(series(w, np.zeros(1))[0]) + h

    w_df = 2 * math.pi / relay_describing_function(K, T, tau, d, h)[1]
    w = brentq(at_switch, 0.7 * w_df, 1.3 * w_df, xtol=1e-12)
    Tu = 2 * math.pi / w
    a = float(np.max(np.abs(series(w, np.linspace(0.0, Tu, 4001)))))
    return 4 * d / (math.pi * a), Tu
