"""The tuning rules users would pick instead of the paper's, as pure functions of what an
experiment measured: the relay's ultimate point, an integrating-plus-delay model, a measured
frequency response. Each returns the controller's parameters in the textbook's symbols; the
experiments that measure their inputs and the evaluation of what they give are in
:mod:`pilead_fmi.tuning.methods`.

The integrating-plus-delay (IPD) model is G(s) = kv exp(-theta s) / s: kv the velocity
gain (output per input per second), theta the apparent dead time, which on a servo
K exp(-tau s) / (s (T s + 1)) takes in the lag T as well as the dead time tau.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["amigo_pi", "ipd_from_p_step", "ipd_from_relay", "p_step_overshoot",
           "pi_at_phase_margin", "relay_pm_pi", "simc_pi", "tyreus_luyben_pi", "zn_pid"]


def zn_pid(Ku: float, Tu: float) -> tuple[float, float, float]:
    """Ziegler-Nichols' ultimate-sensitivity PID: Kp = 0.6 Ku, Ti = 0.5 Tu, Td = 0.125 Tu.

    J. G. Ziegler and N. B. Nichols, "Optimum settings for automatic controllers", Trans.
    ASME 64, 759-768, 1942 (the paper's eq. 4.3); from the relay's Ku and Tu as in
    K. J. Astrom and T. Hagglund, Automatica 20(5), 645-651, 1984.
    """
    return 0.6 * Ku, 0.5 * Tu, 0.125 * Tu


def tyreus_luyben_pi(Ku: float, Tu: float) -> tuple[float, float]:
    """Tyreus-Luyben PI: Kp = Ku / 3.2, Ti = 2.2 Tu, a detuned Ziegler-Nichols for
    processes with integrators and lag.

    B. D. Tyreus and W. L. Luyben, "Tuning PI controllers for integrator/dead time
    processes", Ind. Eng. Chem. Res. 31(11), 2625-2628, 1992.
    """
    return Ku / 3.2, 2.2 * Tu


def ipd_from_relay(Ku: float, omega: float, phi: float = 0.0) -> tuple[float, float]:
    """The IPD model through the relay's point: G(j omega) = -exp(j phi) / Ku (the describing
    function's -1 / N(a), phi = arcsin(h / a)). |G| = kv / omega and arg G = -pi/2 -
    omega theta give kv = omega / Ku and theta = (pi/2 - phi) / omega (Astrom and Hagglund,
    "Advanced PID Control", ISA 2006, Section 6.3: a model from one point of the Nyquist
    curve and the known integrator)."""
    if not (Ku > 0 and omega > 0 and phi < math.pi / 2):
        raise ValueError("an IPD model needs Ku > 0, omega > 0 and phi < 90 deg")
    return omega / Ku, (math.pi / 2 - phi) / omega


def simc_pi(kv: float, theta: float, tau_c: float | None = None) -> tuple[float, float]:
    """SIMC PI for an integrating process kv exp(-theta s) / s: Kc = 1 / (kv (tau_c +
    theta)), tau_I = 4 (tau_c + theta), with the tight tuning tau_c = theta by default
    (about 46 deg of phase margin and Ms 1.7 on the model).

    S. Skogestad, "Simple analytic rules for model reduction and PID controller tuning",
    J. Process Control 13(4), 291-309, 2003, eqs. (27)-(28) with tau_1 -> infinity.
    """
    tc = theta if tau_c is None else tau_c
    return 1.0 / (kv * (tc + theta)), 4.0 * (tc + theta)


def amigo_pi(kv: float, theta: float) -> tuple[float, float]:
    """AMIGO PI for an integrating process kv exp(-theta s) / s: K = 0.35 / (kv theta),
    Ti = 13.4 theta (designed for Ms = 1.4 on the model).

    K. J. Astrom and T. Hagglund, "Revisiting the Ziegler-Nichols step response method for
    PID control", J. Process Control 14(6), 635-650, 2004; "Advanced PID Control", ISA
    2006, eq. (7.6).
    """
    return 0.35 / (kv * theta), 13.4 * theta


RELAY_PM_TI_WC = 4.0
"""relay-pm's integrator sits at omega_c / 4 (Ti omega_c = 4, SIMC's ratio at tau_c =
theta): it costs atan(1/4) = 14 deg of phase at the crossover."""


def relay_pm_pi(kv: float, theta: float, pm_deg: float,
                ti_wc: float = RELAY_PM_TI_WC) -> tuple[float, float]:
    """A PI for the phase margin ``pm_deg`` on the IPD model through the relay's point:
    Ti = ti_wc / omega_c and, from arg L(j omega_c) = -pi/2 - omega_c theta -
    atan(1 / ti_wc) = -pi + pm, omega_c = (pi/2 - pm - atan(1/ti_wc)) / theta; Kp gives
    |L(j omega_c)| = 1. The phase-margin specification of Astrom and Hagglund, Automatica
    20(5), 645-651, 1984, for a PI (whose phase lead is none: the crossover moves below the
    relay's frequency, along the model)."""
    room = math.pi / 2 - math.radians(pm_deg) - math.atan(1.0 / ti_wc)
    if not room > 0:
        raise ValueError(f"a PI cannot give {pm_deg:g} deg on an integrating process with "
                         f"Ti omega_c = {ti_wc:g}")
    wc = room / theta
    Kp = wc / (kv * math.hypot(1.0, 1.0 / ti_wc))
    return Kp, ti_wc / wc


PI_MIN_LAG_DEG = math.degrees(math.atan(1.0 / 5.0))
"""The least phase the PI's integrator may cost at the crossover, deg: Ti omega_c at most 5,
so that the integrator still acts within a few crossover periods (below it the PI is a P
whose integral removes a load over minutes)."""


def pi_at_phase_margin(omega: np.ndarray, G: np.ndarray, pm_deg: float,
                       omega_target: float) -> tuple[float, float, float, float]:
    """A PI for the phase margin ``pm_deg`` at the highest crossover up to ``omega_target``
    that a PI can give it, from the plant's measured frequency response G at ``omega``
    (interpolated log-linearly in magnitude and linearly in phase between the points).

    At omega_c the PI's own phase must be theta = -pi + pm - arg G(j omega_c), a lag between
    :data:`PI_MIN_LAG_DEG` and 90 deg: Ti = 1 / (omega_c tan(-theta)), Kp = 1 / (|G| |1 + 1 /
    (j omega_c Ti)|). Where the plant's phase at the target leaves the PI too little lag
    to spend, the crossover moves down to where it does not; where it does nowhere in the
    measured band up to the target (a plant whose friction lags it at low frequencies), the
    crossover goes where the plant's phase is highest and the PI spends its least lag there:
    the most phase margin a PI gets, below the target. The design of MATLAB's closed-loop
    PID autotuner (Control System Toolbox, "PID Autotuning", pidtune's phase margin target,
    default 60 deg), on measured points rather than a model.

    Returns (Kp, Ti, omega_c, the phase margin it gives on the points, deg).
    """
    order = np.argsort(omega)
    w = np.asarray(omega, dtype=np.float64)[order]
    g = np.asarray(G, dtype=np.complex128)[order]
    lw = np.log(w)
    mag = np.log(np.abs(g))
    ph = np.unwrap(np.angle(g))
    if ph[0] > 0:  # the branch of a type-one plant: its phase lies below -90 deg
        ph -= 2 * math.pi * math.ceil(ph[0] / (2 * math.pi))
    pm = math.radians(pm_deg)
    lag_min = math.radians(PI_MIN_LAG_DEG)

    def lag_left(x: float) -> float:  # the PI's lag the margin leaves at exp(x), minus the least
        return -(-math.pi + pm - float(np.interp(x, lw, ph))) - lag_min

    x = math.log(min(max(omega_target, w[0]), w[-1]))
    if lag_left(x) < 0:
        ok = [v for v in lw if v < x and lag_left(v) >= 0]
        if not ok:  # out of reach at every point up to the target: the highest phase
            below = lw[lw <= x]
            x = float(below[int(np.argmax(np.interp(below, lw, ph)))])
            pm = math.pi + float(np.interp(x, lw, ph)) - lag_min
        else:  # the edge between the highest point in reach and the next one up
            lo = ok[-1]
            hi = min(next(v for v in (*lw, x) if v > lo), x)
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if lag_left(mid) >= 0 else (lo, mid)
            x = lo
    wc = math.exp(x)
    theta = -math.pi + pm - float(np.interp(x, lw, ph))
    theta = max(theta, -math.radians(89.0))
    Ti = 1.0 / (wc * math.tan(-theta))
    Kp = 1.0 / (math.exp(float(np.interp(x, lw, mag))) * math.hypot(1.0, 1.0 / (wc * Ti)))
    return Kp, Ti, wc, math.degrees(pm)


# -- the closed-loop P step of an IPD plant (the set-point overshoot method) ----------------

@functools.lru_cache(maxsize=1)
def _p_step_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Overshoot D and peak time tp / theta of the unit P step on kv exp(-theta s) / s,
    against the loop's normalised gain k = Kc kv theta: the integrator's state z obeys
    dz/ds = k (1 - z(s - 1)) in s = t / theta, integrated on 1000 points per theta (Heun's
    method, the delayed term known one delay ahead) over 20 theta; the output is z one
    theta later, so its peak comes one theta after z's. Below k = 1/e the loop's dominant
    pole is real and the step does not overshoot; at k = pi/2 it oscillates permanently."""
    n, span = 1000, 20
    ks = np.linspace(0.38, 1.5, 225)
    y = np.zeros((n * span + 1, len(ks)))
    h = 1.0 / n
    for j in range(n * span):
        yd0 = y[j - n] if j >= n else 0.0
        yd1 = y[j + 1 - n] if j + 1 >= n else 0.0
        y[j + 1] = y[j] + 0.5 * h * ks * ((1 - yd0) + (1 - yd1))
    p = np.argmax(y, axis=0)
    return ks, y[p, np.arange(len(ks))] - 1.0, p * h + 1.0


def p_step_overshoot(k: float) -> tuple[float, float]:
    """(D, tp / theta) of the P step on the IPD model at normalised gain k = Kc kv theta
    (:func:`_p_step_table`, interpolated)."""
    ks, D, tp = _p_step_table()
    return float(np.interp(k, ks, D)), float(np.interp(k, ks, tp))


def ipd_from_p_step(Kc0: float, overshoot: float, tp: float) -> tuple[float, float]:
    """The IPD model (kv, theta) from a closed-loop P step: its overshoot D (a fraction:
    0.3 for 30 %) fixes the normalised gain k = Kc0 kv theta, whose peak time tp / theta
    then gives theta, and kv = k / (Kc0 theta). The set-point overshoot method of
    M. Shamsuzzoha and S. Skogestad, "The setpoint overshoot method: a simple and fast
    closed-loop approach for PID tuning", J. Process Control 20(10), 1220-1234, 2010, for
    an integrating process, with the exact relation of the IPD loop instead of their fit.
    """
    ks, D, tp_theta = _p_step_table()
    if not D[0] < overshoot < D[-1]:
        raise ValueError(f"the P step's overshoot {100 * overshoot:.3g} % lies outside "
                         f"{100 * D[0]:.2g} to {100 * D[-1]:.3g} %, where the IPD model reads it")
    k = float(np.interp(overshoot, D, ks))
    theta = tp / float(np.interp(k, ks, tp_theta))
    return k / (Kc0 * theta), theta
