"""Controllers as data: the paper's P, PI, PI-Lead and PID, from their continuous transfer
functions (python-control), discretised once at the loop's sample time into the state
space that the loop executes.

Discretisation is Tustin (bilinear): it maps a stable controller to a stable one and keeps
the frequency response of a continuous design, which is what the paper's rules shape (its
warping is 0.01 % at the PI-Lead's highest corner of 322 rad/s). The ZN-PID's Butterworth
is designed at its prewarped cutoff (2/dt) tan(omega_c dt / 2), so that after Tustin it
sits at 1 kHz exactly at 10 kHz sampling; prewarping the whole PID there instead would
distort its integral and derivative terms by 3.4 %.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import InputError
from .vocabulary import KINDS, ControllerKind

if TYPE_CHECKING:
    import control as ct


def _ct():
    """python-control, imported where a controller is first designed (it takes a second to
    import with the scipy.signal it loads); a controller met before is read from the cache
    of discretised controllers instead (:func:`_discretize`)."""
    import control

    return control

__all__ = ["KINDS", "Controller", "Discrete"]


@dataclasses.dataclass(frozen=True)
class Discrete:
    """x[k+1] = A x[k] + B e[k] + Kaw (u_sat - u),  u[k] = C x[k] + D e[k] (+ d s[k]).

    ``relay`` is empty for a linear controller, else [d, h, s0]: a relay of amplitude d and
    hysteresis h beside the state space, its state s starting at s0 (see
    :func:`pilead_fmi.kernel.control_step`)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    Kaw: np.ndarray
    u_min: float
    u_max: float
    relay: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))


@dataclasses.dataclass(frozen=True)
class Controller:
    """A controller in the paper's symbols: data, discretised once by Tustin for the loop.

    Parameters
    ----------
    kind : {"P", "PI", "PI-Lead", "PID", "relay"}
        P, PI (eq. 3.1), PI-Lead (eqs. 3.1 and 3.6), the ZN-PID (eq. 4.3), or the relay of
        the relay experiment (:mod:`pilead_fmi.relay`).
    Kp : float
        Proportional gain, in the input's unit per output unit (V/m); 0 for a relay.
    Ti : float, optional
        Integrator time, s.
    Td : float, optional
        Derivative time of the PID, s.
    tau, alpha, K_L : float, optional
        The Lead L(s) = K_L (tau s + 1) / (alpha tau s + 1), eq. (3.6).
    filter_order, filter_hz : int, float, optional
        The PID's Butterworth low-pass F(s): its order and cutoff in Hz.
    u_min, u_max : float, optional
        Controller output limits with anti-windup (off by default, as in the paper's
        assumption iv).
    d, h : float, optional
        The relay's amplitude (input unit) around the rest input, and its hysteresis (output
        unit): u = u_ff + d where e > h, u_ff - d where e < -h, unchanged between.

    Examples
    --------
    >>> c = Controller.pi_lead(450, 0.31, 0.031)      # the paper's eq. (4.2)
    >>> c.equation()
    'C(s) = (139.5 s + 450) / (0.31 s),  L(s) = (0.031 s + 1) / (0.0031 s + 1)'
    >>> Controller.pid(774, 0.049, 0.012).params()["filter_hz"]
    1000.0
    """

    kind: ControllerKind
    Kp: float
    Ti: float | None = None
    Td: float | None = None
    tau: float | None = None
    alpha: float | None = None
    K_L: float | None = None
    filter_order: int | None = None
    filter_hz: float | None = None
    u_min: float | None = None
    u_max: float | None = None
    d: float | None = None
    h: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InputError(f"unknown controller {self.kind!r}: use one of {', '.join(KINDS)}")
        if self.kind == "relay":
            self._check_relay()
            return
        need = {"P": (), "PI": ("Ti",), "PI-Lead": ("Ti", "tau", "alpha", "K_L"),
                "PID": ("Ti", "Td", "filter_order", "filter_hz")}[self.kind]
        for name in ("Kp", *need):
            value = getattr(self, name)
            if value is None or not math.isfinite(value) or value <= 0:
                raise InputError(f"{self.kind} controller needs {name} > 0 (got {value})")
        if self.kind == "PI-Lead" and not 0 < self.alpha < 1:
            raise InputError(f"Lead alpha must lie in (0, 1) (got {self.alpha})")

    def _check_relay(self) -> None:
        for name, ok in (("d", lambda v: v > 0), ("h", lambda v: v >= 0)):
            value = getattr(self, name)
            if value is None or not math.isfinite(value) or not ok(value):
                raise InputError(f"relay needs {name} {'>' if name == 'd' else '>='} 0 "
                                 f"(got {value})")
        if self.Kp != 0 or self.u_min is not None or self.u_max is not None:
            raise InputError("a relay has no Kp and no output limits: give d and h only")

    # -- constructors in the paper's terms ---------------------------------------------------

    @classmethod
    def p(cls, Kp: float) -> Controller:
        """C(s) = Kp: the P control of Section 2 and of the Ziegler-Nichols search."""
        return cls("P", Kp)

    @classmethod
    def pi(cls, Kp: float, Ti: float) -> Controller:
        """C(s) = Kp (Ti s + 1) / (Ti s), eq. (3.1)."""
        return cls("PI", Kp, Ti)

    @classmethod
    def pi_lead(cls, Kp: float, Ti: float, tau: float, alpha: float = 0.1,
                K_L: float = 1.0) -> Controller:
        """C(s) L(s) with L(s) = K_L (tau s + 1) / (alpha tau s + 1), eqs. (3.1), (3.6)."""
        return cls("PI-Lead", Kp, Ti, tau=tau, alpha=alpha, K_L=K_L)

    @classmethod
    def pid(cls, Kp: float, Ti: float, Td: float, filter_order: int = 2,
            filter_hz: float = 1000.0) -> Controller:
        """Kp (1 + 1/(Ti s) + Td s) F(s) with a Butterworth F(s), eq. (4.3)."""
        return cls("PID", Kp, Ti, Td, filter_order=filter_order, filter_hz=filter_hz)

    @classmethod
    def relay(cls, d: float, h: float) -> Controller:
        """The relay of the relay experiment (Astrom and Hagglund 1984): u = u_ff + d where
        e > h, u_ff - d where e < -h, its last value between; u_ff until e first leaves the
        band. Nonlinear: it has no transfer function, and the loop runs it beside the state
        space (:func:`pilead_fmi.kernel.control_step`)."""
        return cls("relay", 0.0, d=d, h=h)

    # -- transfer functions ------------------------------------------------------------------

    def pi_part(self) -> ct.TransferFunction:
        if self.kind == "P":
            return _ct().tf([self.Kp], [1.0])
        return _ct().tf([self.Kp * self.Ti, self.Kp], [self.Ti, 0.0])

    def lead_part(self) -> ct.TransferFunction:
        return _ct().tf([self.K_L * self.tau, self.K_L], [self.alpha * self.tau, 1.0])

    def filter_part(self, cutoff: float | None = None) -> ct.TransferFunction:
        """The Butterworth F(s), at ``cutoff`` rad/s (default: the design's filter_hz)."""
        from scipy.signal import butter

        wc = 2 * math.pi * self.filter_hz if cutoff is None else cutoff
        num, den = butter(self.filter_order, wc, analog=True)
        return _ct().tf(num, den)

    def transfer_function(self, filter_cutoff: float | None = None) -> ct.TransferFunction:
        """The continuous C(s) of this controller."""
        if self.kind == "relay":
            raise InputError("a relay has no transfer function: it is nonlinear")
        if self.kind in ("P", "PI"):
            return self.pi_part()
        if self.kind == "PI-Lead":
            return self.pi_part() * self.lead_part()
        pid = _ct().tf([self.Kp * self.Ti * self.Td, self.Kp * self.Ti, self.Kp],
                       [self.Ti, 0.0])
        return pid * self.filter_part(filter_cutoff)

    def discretize(self, dt: float) -> Discrete:
        """State space of C(z) by Tustin (a PID's filter designed at its prewarped cutoff)."""
        return _discretize(self, dt)

    def _discretize(self, dt: float) -> Discrete:
        limits = (-math.inf if self.u_min is None else float(self.u_min),
                  math.inf if self.u_max is None else float(self.u_max))
        if self.kind in ("P", "relay"):
            empty = np.zeros(0)
            relay = np.array([self.d, self.h, 0.0]) if self.kind == "relay" else empty
            return Discrete(np.zeros((0, 0)), empty, empty, float(self.Kp), empty, *limits,
                            relay=relay)
        prewarped = None
        if self.kind == "PID":
            wc = 2 * math.pi * self.filter_hz
            if wc * dt >= math.pi:
                raise InputError(f"the PID filter cutoff {self.filter_hz:g} Hz must lie below "
                                 f"the Nyquist frequency {0.5 / dt:g} Hz")
            prewarped = 2.0 / dt * math.tan(wc * dt / 2.0)
        ct = _ct()
        ss = ct.ss(ct.sample_system(self.transfer_function(prewarped), dt, method="tustin"))
        A = np.ascontiguousarray(np.atleast_2d(ss.A), dtype=np.float64)
        n = A.shape[0]
        B = np.ascontiguousarray(np.asarray(ss.B, dtype=np.float64).reshape(n))
        C = np.ascontiguousarray(np.asarray(ss.C, dtype=np.float64).reshape(n))
        D = float(np.asarray(ss.D).reshape(-1)[0])
        limited = self.u_min is not None or self.u_max is not None
        Kaw = self._anti_windup(A, B, C, D) if limited else np.zeros(n)
        return Discrete(A, B, C, D, Kaw, *limits)

    def _anti_windup(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: float) -> np.ndarray:
        """Kaw = B / D: while saturated the controller runs on its own zeros, which must be
        stable (Astrom and Wittenmark's anti-windup for bi-proper controllers)."""
        if abs(D) < 1e-12:
            raise InputError(f"{self.kind}: output limits need a controller with direct "
                             "feed-through for anti-windup; remove the limits")
        Kaw = B / D
        zeros = np.linalg.eigvals(A - np.outer(Kaw, C)) if A.size else np.array([])
        if np.any(np.abs(zeros) >= 1 - 1e-9):
            raise InputError(f"{self.kind}: its zeros are not stable, so anti-windup cannot run "
                             "on them; remove the output limits")
        return Kaw

    # -- presentation ------------------------------------------------------------------------

    def params(self) -> dict[str, Any]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Controller:
        try:
            return cls(**params)
        except TypeError as exc:
            raise InputError(f"bad controller parameters {params}: {exc}") from None

    def equation(self) -> str:
        """The controller in the paper's notation (eqs. 3.1, 3.6, 4.1-4.3)."""
        g = _g
        if self.kind == "relay":
            return f"relay: u = u_ff +- {g(self.d)}, hysteresis {g(self.h)}"
        if self.kind == "P":
            return f"C(s) = {g(self.Kp)}"
        c = f"C(s) = ({g(self.Kp * self.Ti)} s + {g(self.Kp)}) / ({g(self.Ti)} s)"
        if self.kind == "PI":
            return c
        if self.kind == "PI-Lead":
            k = "" if self.K_L == 1 else f"{g(self.K_L)} "
            return (f"{c},  L(s) = {k}({g(self.tau)} s + 1) / ({g(self.alpha * self.tau)} s + 1)")
        return (f"C_PID(s) = {g(self.Kp)} (1 + 1 / ({g(self.Ti)} s) + {g(self.Td)} s) F(s),  "
                f"F: Butterworth order {self.filter_order}, {g(self.filter_hz)} Hz")


DISCRETE_CACHE_VERSION = 2
"""Raised when the discretisation changes: the cached controllers are then made anew."""


@functools.lru_cache(maxsize=256)
def _discretize(controller: Controller, dt: float) -> Discrete:
    """Computed once per controller and sample time: replays and repeated runs reuse it, in
    this process and, through a file cache keyed by the controller and dt, in the next one
    (the same procedure on the same plant designs the same controllers)."""
    if controller.kind in ("P", "relay"):
        return controller._discretize(dt)
    import json

    from .cache import cache_root, digest

    key = json.dumps([DISCRETE_CACHE_VERSION, controller.params(), repr(dt)], sort_keys=True)
    path = cache_root() / "discrete" / f"{digest((), key)[:32]}.npz"
    try:
        with np.load(path) as z:  # the fields by name; the scalars back to floats
            return Discrete(**{f.name: z[f.name] if z[f.name].ndim else float(z[f.name])
                               for f in dataclasses.fields(Discrete)})
    except (OSError, KeyError, ValueError):
        pass
    d = controller._discretize(dt)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.npz")
        np.savez(tmp, **dataclasses.asdict(d))
        os.replace(tmp, path)
    except OSError:  # a read-only cache costs only the next process's time
        pass
    return d


def _g(x: float) -> str:
    return f"{x:.4g}"
