"""Exact loop properties of the linear servo G(s) = K exp(-s tau) / (s (T s + 1)) under
the sampled loop that pilead-fmi runs: zero-order hold at dt, the plant's dead time of
whole samples, and no further delay of the loop's own (u[k] is computed from y[k] and
applied over [k dt, (k + 1) dt]), with the controller discretised as the loop does."""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq

from pilead_fmi.control import Controller

DT = 1e-4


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
    Ap, Bp = zoh_plant(K, T)
    d = c.discretize(DT)
    z = np.exp(1j * w * DT)
    I2 = np.eye(2)
    G = np.array([(np.array([1.0, 0.0]) @ np.linalg.solve(zk * I2 - Ap, Bp)) for zk in z])
    G *= z ** (-int(round(tau / DT)))
    n = len(d.B)
    if n:
        C = np.array([d.C @ np.linalg.solve(zk * np.eye(n) - d.A, d.B) + d.D for zk in z])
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
