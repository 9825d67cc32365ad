"""The discrete controller a session's tuned controller becomes on a drive: its state space at
a sample rate, by Tustin exactly as the tool's own loop discretises it
(:meth:`pilead_fmi.control.Controller.discretize`), with output limits and a named
anti-windup; and the controller object that runs it, one sample at a time.

The difference equation, one sample k (the kernel's ``control_step``, in the same order of
operations, so that the loop the tool ran and this controller give the same bits)::

    u     = C x + D e + u_ff
    u_sat = min(max(u, u_min), u_max)
    x    <- A x + B e + Kaw (u_sat - u)          back-calculation (and none: Kaw = 0)
    x    <- x  while saturated and e drives u further beyond the limit   clamping

The tool runs its sessions without output limits (the drive clips u, as the paper's
amplifier does), so an exported controller with the drive's range as limits is the tool's
difference equation as long as u stays inside the range, and differs only while it is beyond
(where the anti-windup acts).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from typing import Any, Literal, get_args

import numpy as np

from ..control import Controller
from ..errors import InputError

__all__ = ["ANTI_WINDUPS", "AntiWindup", "DiscreteController", "DiscreteDesign", "design"]

AntiWindup = Literal["back-calculation", "clamping", "none"]
"""How the controller's states are kept from winding up while u is limited: back-calculation
(the limited output fed back to the states with a gain, Kaw = gain * B / D; gain 1 lets the
controller run on its own zeros while saturated, the tool's rule for limited controllers,
Astrom and Wittenmark), clamping (conditional integration: the states hold while u is beyond
a limit and the error drives it further), or none."""
ANTI_WINDUPS: tuple[AntiWindup, ...] = get_args(AntiWindup)

MAX_RATE_HZ = 1e7
"""The highest sample rate accepted, Hz (a 0.1 us tick: beyond any drive's loop)."""


@dataclasses.dataclass(frozen=True)
class DiscreteDesign:
    """A controller discretised for a drive: everything the JSON, the C code and the FMU
    are written from.

    Attributes
    ----------
    name : str
        The controller's name in the session (``PI``, ``PI-Lead``, ``PID``).
    controller : Controller
        The continuous controller in the paper's symbols (without limits).
    dt : float
        The sample time, s (``rate = 1 / dt``).
    prewarp_hz : float or None
        The frequency at which Tustin was prewarped, Hz (None: plain Tustin, the tool's).
    A, B, C, D : arrays, float
        The state space of C(z) (B a column, C a row, as 1-D arrays).
    u_ff : float
        The constant feed-forward added to u (the session's rest input).
    u_min, u_max : float
        Output limits (infinite: none).
    anti_windup : {"back-calculation", "clamping", "none"}
    aw_gain : float
        The back-calculation gain (Kaw = aw_gain * B / D); 0 for the others.

    Without limits, or without states (P), the anti-windup is "none".
    Kaw : array
        The back-calculation vector the states take ``u_sat - u`` with.
    """

    name: str
    controller: Controller
    dt: float
    prewarp_hz: float | None
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    u_ff: float
    u_min: float
    u_max: float
    anti_windup: AntiWindup
    aw_gain: float
    Kaw: np.ndarray

    @property
    def order(self) -> int:
        return int(self.A.shape[0])

    @property
    def rate(self) -> float:
        return 1.0 / self.dt

    @property
    def limited(self) -> bool:
        return math.isfinite(self.u_min) or math.isfinite(self.u_max)

    def sos(self) -> np.ndarray:
        """C(z) as second-order sections, rows ``[b0, b1, b2, 1, a1, a2]`` in z^-1 (scipy's
        layout; the gain in the first section): the linear part, without limits."""
        if self.order == 0:
            return np.array([[self.D, 0.0, 0.0, 1.0, 0.0, 0.0]])
        if self.order <= 2 and self.D != 0:
            # One section, without scipy.signal (seconds to import on a loaded machine):
            # den = det(zI - A), num = D det(zI - A + B C / D) (the determinant lemma).
            den = np.poly(self.A)
            num = self.D * np.poly(self.A - np.outer(self.B, self.C) / self.D)
            pad = [0.0] * (2 - self.order)
            return np.array([[*num, *pad, *den, *pad]]) / den[0]
        from scipy.signal import ss2tf, tf2sos

        num, den = ss2tf(self.A, self.B.reshape(-1, 1), self.C.reshape(1, -1), self.D)
        return tf2sos(num[0], den)

    def controller_object(self) -> DiscreteController:
        return DiscreteController(self)


def design(controller: Controller, dt: float, *, name: str | None = None,
           prewarp_hz: float | None = None, u_ff: float = 0.0,
           limits: tuple[float, float] | None = None,
           anti_windup: AntiWindup = "back-calculation", aw_gain: float = 1.0) -> DiscreteDesign:
    """The discrete controller of ``controller`` at sample time ``dt``.

    Parameters
    ----------
    controller : Controller
        The continuous controller (its own limits, if any, are replaced by ``limits``).
    dt : float
        Sample time, s.
    name : str, optional
        Its name in the session (default: its kind).
    prewarp_hz : float, optional
        Prewarp Tustin at this frequency, Hz, so that C(z) matches C(s) exactly there
        (below the Nyquist frequency). None: plain Tustin, the loop's own
        (:meth:`Controller.discretize`, bit for bit).
    u_ff : float
        Constant feed-forward added to u before the limits (the session's rest input).
    limits : (float, float), optional
        Output limits [u_min, u_max]; None: unlimited, as the tool ran its sessions.
    anti_windup : {"back-calculation", "clamping", "none"}
        What keeps the states from winding up while u is limited.
    aw_gain : float
        The back-calculation gain, > 0 (1: Kaw = B / D, the tool's rule).
    """
    lo, hi = _checked_call(dt, anti_windup, u_ff, limits)
    plain = dataclasses.replace(controller, u_min=None, u_max=None)
    if prewarp_hz is None:
        d = plain.discretize(dt)  # the loop's own state space, from the same cache
        A, B, C, D = d.A, d.B, d.C, d.D
    else:
        A, B, C, D = _prewarped(plain, dt, prewarp_hz)
    n = A.shape[0]
    limited = math.isfinite(lo) or math.isfinite(hi)
    Kaw = np.zeros(n)
    gain = 0.0
    if limited and anti_windup == "back-calculation" and n:
        Kaw, gain = _back_calculation(plain.kind, A, B, C, D, aw_gain)
    return DiscreteDesign(name or plain.kind, plain, float(dt), prewarp_hz,
                          np.ascontiguousarray(A, dtype=np.float64),
                          np.ascontiguousarray(B, dtype=np.float64),
                          np.ascontiguousarray(C, dtype=np.float64), float(D), float(u_ff), lo,
                          hi, anti_windup if limited and n else "none", gain,
                          np.ascontiguousarray(Kaw, dtype=np.float64))


def _checked_call(dt: float, anti_windup: str, u_ff: float,
                  limits: tuple[float, float] | None) -> tuple[float, float]:
    """The sample time, the anti-windup's name, u_ff and the limits checked; the limits
    (LO, HI), infinite where none are given."""
    if not (isinstance(dt, float | int) and math.isfinite(dt) and dt >= 1 / MAX_RATE_HZ):
        raise InputError(f"the sample time must be at least {1 / MAX_RATE_HZ:g} s (a rate "
                         f"of at most {MAX_RATE_HZ:g} Hz), got {dt!r}", "rate")
    if anti_windup not in ANTI_WINDUPS:
        raise InputError(f"unknown anti-windup {anti_windup!r}: use one of "
                         f"{', '.join(ANTI_WINDUPS)}", "anti_windup")
    if not (math.isfinite(u_ff)):
        raise InputError(f"u_ff must be finite, got {u_ff}", "u_ff")
    lo, hi = (-math.inf, math.inf) if limits is None else (float(limits[0]), float(limits[1]))
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise InputError(f"need LO < HI, got {lo:g}, {hi:g}", "limits")
    return lo, hi


def _back_calculation(kind: str, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: float,
                      aw_gain: float) -> tuple[np.ndarray, float]:
    """The back-calculation gain Kaw = aw_gain B / D and aw_gain, checked: a controller with
    direct feed-through whose saturated dynamics A - Kaw C are stable."""
    if not (math.isfinite(aw_gain) and aw_gain > 0):
        raise InputError(f"the back-calculation gain must be > 0, got {aw_gain}",
                         "aw_gain")
    if abs(D) < 1e-12:
        raise InputError(f"{kind}: back-calculation needs a controller with direct "
                         "feed-through; use --anti-windup clamping", "anti_windup")
    Kaw = B / D if aw_gain == 1.0 else aw_gain * B / D  # B / D: the tool's own Kaw
    zeros = np.linalg.eigvals(A - np.outer(Kaw, C))
    if np.any(np.abs(zeros) >= 1 - 1e-9):
        raise InputError(f"{kind}: with back-calculation gain {aw_gain:g} the "
                         "saturated controller is not stable (|eig(A - Kaw C)| >= 1); "
                         "take a smaller gain or clamping", "aw_gain")
    return Kaw, float(aw_gain)


def _prewarped(c: Controller, dt: float,
               prewarp_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Tustin prewarped at ``prewarp_hz`` (python-control's ``prewarp_frequency``); a PID's
    filter is designed at its prewarped cutoff as the loop designs it."""
    import control as ct

    if not (math.isfinite(prewarp_hz) and 0 < prewarp_hz < 0.5 / dt):
        raise InputError(f"the prewarp frequency must lie between 0 and the Nyquist frequency "
                         f"{0.5 / dt:g} Hz, got {prewarp_hz:g} Hz", "prewarp")
    cutoff = None
    if c.kind == "PID":
        wc = 2 * math.pi * c.filter_hz
        if wc * dt >= math.pi:
            raise InputError(f"the PID filter cutoff {c.filter_hz:g} Hz must lie below the "
                             f"Nyquist frequency {0.5 / dt:g} Hz", "rate")
        cutoff = 2.0 / dt * math.tan(wc * dt / 2.0)
    if c.kind == "P":
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(c.Kp)
    ss = ct.ss(ct.sample_system(c.transfer_function(cutoff), dt, method="tustin",
                                prewarp_frequency=2 * math.pi * prewarp_hz))
    A = np.atleast_2d(np.asarray(ss.A, dtype=np.float64))
    n = A.shape[0]
    return (A, np.asarray(ss.B, dtype=np.float64).reshape(n),
            np.asarray(ss.C, dtype=np.float64).reshape(n), float(np.asarray(ss.D).reshape(-1)[0]))


class DiscreteController:
    """The exported controller, one sample at a time, for a loop of your own in Python.

    ``step(e)`` is the difference equation of :mod:`pilead_fmi.export.discrete` (the same
    bits as the tool's loop and as the exported C code); ``step_ry(r, y)`` takes the
    reference and the measurement.

    Examples
    --------
    >>> from pilead_fmi import Controller
    >>> from pilead_fmi.export import design
    >>> ctl = design(Controller.pi(450, 0.31), 1e-4).controller_object()
    >>> u0 = ctl.step(0.001)          # Kp (1 + dt / (2 Ti)) e on the first sample
    >>> round(u0, 6)
    0.450073
    >>> ctl.reset(); ctl.step(0.001) == u0
    True
    """

    def __init__(self, d: DiscreteDesign):
        self.design = d
        self._A = [list(map(float, row)) for row in d.A]
        self._B, self._C, self._Kaw = (list(map(float, v)) for v in (d.B, d.C, d.Kaw))
        self._clamp = d.anti_windup == "clamping"
        self.x = [0.0] * d.order

    def reset(self) -> None:
        """Back to rest: every state zero."""
        self.x = [0.0] * self.design.order

    def step(self, e: float) -> float:
        """One sample: the output u for the error e = r - y, and the state for the next."""
        d, x = self.design, self.x
        n = len(x)
        u = d.D * e
        for i in range(n):
            u += self._C[i] * x[i]
        u += d.u_ff
        u_sat = min(max(u, d.u_min), d.u_max)
        if self._clamp and u_sat != u and (u - u_sat) * e > 0:
            return u_sat  # clamping: the states hold
        A, B, Kaw = self._A, self._B, self._Kaw
        xn = [0.0] * n
        for i in range(n):
            acc = B[i] * e + Kaw[i] * (u_sat - u)
            row = A[i]
            for j in range(n):
                acc += row[j] * x[j]
            xn[i] = acc
        self.x = xn
        return u_sat

    def step_ry(self, r: float, y: float) -> float:
        """One sample from the reference r and the measurement y (e = r - y)."""
        return self.step(r - y)

    def run(self, e: Iterable[float]) -> np.ndarray:
        """u for a sequence of errors, from the present state."""
        return np.array([self.step(float(v)) for v in e])


def design_json(d: DiscreteDesign) -> dict[str, Any]:
    """The discrete controller as the export JSON holds it (docs/export.md)."""
    from ..schema import clean

    sos = d.sos()
    return clean({
        "name": d.name, "kind": d.controller.kind, "rate": d.rate, "dt": d.dt,
        "discretization": {"method": "tustin", "prewarp_hz": d.prewarp_hz},
        "continuous": {"equation": d.controller.equation(), **d.controller.params()},
        "state_space": {"order": d.order, "A": d.A.tolist(), "B": d.B.tolist(),
                        "C": d.C.tolist(), "D": d.D},
        "sos": sos.tolist(),
        "u_ff": d.u_ff,
        "limits": {"u_min": d.u_min, "u_max": d.u_max},
        "anti_windup": {"method": d.anti_windup, "gain": d.aw_gain, "Kaw": d.Kaw.tolist()},
        "equations": [
            "u = C x + D e + u_ff,  e = r - y",
            "u_sat = min(max(u, u_min), u_max)",
            {"back-calculation": "x <- A x + B e + Kaw (u_sat - u)",
             "clamping": "x <- x while u_sat != u and (u - u_sat) e > 0, else A x + B e",
             "none": "x <- A x + B e"}[d.anti_windup],
        ],
    })
