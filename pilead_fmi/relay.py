"""The relay experiment (Astrom and Hagglund 1984): a relay with hysteresis closes the loop,
the axis settles into a limit cycle near the phase crossover, and its amplitude a and
period Tu give the ultimate gain Ku = 4 d / (pi a) of the describing function.

References
----------
K. J. Astrom and T. Hagglund, "Automatic tuning of simple regulators with specifications on
phase and amplitude margins", Automatica 20(5), 645-651, 1984.
K. J. Astrom and T. Hagglund, "Advanced PID Control", ISA, 2006, Section 6.3.

The relay runs in the compiled loop (a controller of kind ``relay``,
:func:`pilead_fmi.kernel.control_step`), through the session like any experiment: it is
recorded, and a log answers it in replay. The experiment is

1. a rest run at u = u_ff (the relay at its rest state, its band wider than any noise): the
   sensor noise sigma, read on the spectrum's floor (:func:`pilead_fmi.signals.noise_sigma`),
   sets the hysteresis h = ``hysteresis_sigmas`` sigma;
2. the relay run, amplitude d = ``amplitude_fraction`` of the input's headroom around the
   rest input (the smaller side of its range), switched on by a step of the reference; it is
   read once ``periods`` periods after the first ``skip_periods`` agree within
   ``agreement``, and repeated longer where they do not yet (with d halved where the
   oscillation leaves the travel).

The reading (:func:`read_relay`) is a pure function of the trace.
"""

from __future__ import annotations

import cmath
import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .control import Controller
from .errors import CannotFinish, InputError
from .loop import Experiment, Trace
from .signals import noise_sigma

if TYPE_CHECKING:
    from .session import Run, Session

__all__ = ["RelayReading", "RelayResult", "RelaySettings", "read_relay", "relay_experiment"]


@dataclasses.dataclass(frozen=True)
class RelaySettings:
    """The relay experiment's settings, each with its reason.

    Parameters
    ----------
    amplitude_fraction : float
        d is this fraction of the input's headroom around the rest input (the smaller of
        u_max - u_ff and u_ff - u_min): a quarter keeps the limit cycle small and leaves the
        drive three quarters of its range (the relay never saturates it).
    hysteresis_sigmas : float
        h is this many sigmas of the measured sensor noise: a uniform noise of amplitude A
        (sigma A / sqrt 3) peaks at 1.7 sigma, a Gaussian one at about 4 sigma in a second of
        ticks; at 4 sigma the noise alone does not switch the relay.
    periods : int
        The reading is the mean of this many periods (and their amplitudes), which must agree.
    agreement : float
        ... within this fraction of their mean (period and half peak-to-peak amplitude each).
    skip_periods : int
        The first periods after the relay starts are its transient (from the rest position
        to the limit cycle), not read.
    rest_duration : float
        The rest run that reads the noise, s.
    first_duration : float
        The first relay run, s; a run too short for the periods is repeated longer.
    max_duration : float
        The longest relay run, s.
    max_halvings : int
        Where the limit cycle leaves the travel, d is halved at most this many times.
    """

    amplitude_fraction: float = 0.25
    hysteresis_sigmas: float = 4.0
    periods: int = 3
    agreement: float = 0.02
    skip_periods: int = 1
    rest_duration: float = 0.1
    first_duration: float = 0.5
    max_duration: float = 8.0
    max_halvings: int = 3

    def __post_init__(self) -> None:
        for name in ("amplitude_fraction", "agreement", "rest_duration", "first_duration",
                     "max_duration"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"relay setting {name} must be a number > 0 (got {v!r})", name)
        if not self.amplitude_fraction < 1:
            raise InputError("relay amplitude_fraction must lie below 1 (a relay at the range's "
                             "end saturates the drive)", "amplitude_fraction")
        if not (math.isfinite(self.hysteresis_sigmas) and self.hysteresis_sigmas >= 0):
            raise InputError("relay hysteresis_sigmas must be >= 0", "hysteresis_sigmas")
        for name, lo in (("periods", 2), ("skip_periods", 0), ("max_halvings", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or v < lo:
                raise InputError(f"relay setting {name} must be an integer >= {lo} (got {v!r})",
                                 name)


@dataclasses.dataclass(frozen=True)
class RelayReading:
    """What one relay run shows: the periods and half peak-to-peak amplitudes of its limit
    cycle (one per period between upward switches), and whether the last ones agree."""

    periods: tuple[float, ...]
    amplitudes: tuple[float, ...]
    Tu: float | None
    a: float | None
    agreed: bool
    why: str | None = None
    """Why the run gives no reading yet (None where ``agreed``)."""


def read_relay(trace: Trace, settings: RelaySettings = RelaySettings()) -> RelayReading:
    """The limit cycle of a relay run: the periods between its upward switches (u crossing
    u_ff upwards) and, over each, the half peak-to-peak amplitude of the measured output.
    Tu and a are the means of the last ``periods`` of them after ``skip_periods``; they are
    read (``agreed``) where each of those lies within ``agreement`` of its mean."""
    u, y, dt = trace.u, trace.y_measured, trace.dt
    u_ff = trace.experiment.u_ff
    s = np.sign(u - u_ff)
    up = np.flatnonzero((s[1:] > 0) & (s[:-1] <= 0)) + 1
    periods = tuple(float(p) for p in np.diff(up) * dt)
    amplitudes = tuple(float(0.5 * (np.max(y[a:b]) - np.min(y[a:b])))
                       for a, b in zip(up[:-1], up[1:], strict=True))
    need = settings.skip_periods + settings.periods
    if len(periods) < need:
        return RelayReading(periods, amplitudes, None, None, False,
                            f"{len(periods)} periods, {need} needed")
    last_p = np.array(periods[-settings.periods:])
    last_a = np.array(amplitudes[-settings.periods:])
    Tu, a = float(np.mean(last_p)), float(np.mean(last_a))
    spread = max(float(np.max(np.abs(last_p - Tu))) / Tu,
                 float(np.max(np.abs(last_a - a))) / a if a > 0 else math.inf)
    if spread > settings.agreement:
        return RelayReading(periods, amplitudes, Tu, a, False,
                            f"its last {settings.periods} periods differ by {100 * spread:.2g} %")
    return RelayReading(periods, amplitudes, Tu, a, True)


@dataclasses.dataclass
class RelayResult:
    """The relay experiment's outcome: the limit cycle and the ultimate point it gives.

    Ku = 4 d / (pi a) and Tu are the describing function's ultimate gain and period; with
    the hysteresis the limit cycle sits where G(j omega) = -1 / N(a), N(a) = 4 d / (pi a)
    exp(-j arcsin(h / a)): :meth:`point` is that point of the plant's frequency response.
    """

    Ku: float
    Tu: float
    a: float
    d: float
    h: float
    sigma: float
    runs: list[Run]
    plant_seconds: float

    @property
    def omega(self) -> float:
        """The limit cycle's frequency 2 pi / Tu, rad/s."""
        return 2 * math.pi / self.Tu

    @property
    def phi(self) -> float:
        """arcsin(h / a), rad: the limit cycle's phase above -180 deg."""
        return math.asin(min(self.h / self.a, 1.0))

    def point(self) -> complex:
        """G(j omega) at the limit cycle, from the describing function: -1 / N(a)."""
        return -1.0 / (self.Ku * cmath.exp(-1j * self.phi))

    def to_json(self) -> dict[str, Any]:
        return {"Ku": self.Ku, "Tu": self.Tu, "omega": self.omega, "a": self.a, "d": self.d,
                "h": self.h, "sigma": self.sigma, "phi_deg": math.degrees(self.phi),
                "plant_seconds": self.plant_seconds,
                "experiments": [r.index for r in self.runs]}


def relay_amplitude(u_ff: float, u_range: tuple[float, float] | None,
                    settings: RelaySettings) -> float:
    """d: ``amplitude_fraction`` of the headroom around the rest input u_ff."""
    if u_range is None:
        raise CannotFinish("the relay needs the input's range to choose its amplitude from: "
                           "give it (--u-range MIN,MAX; u_range in a matrix)")
    room = min(u_range[1] - u_ff, u_ff - u_range[0])
    if not room > 0:
        raise CannotFinish(f"the rest input {u_ff:g} lies at or outside the input's range "
                           f"[{u_range[0]:g}, {u_range[1]:g}]: the relay has no room")
    return settings.amplitude_fraction * room


def relay_experiment(session: Session, x_ref: float,
                     settings: RelaySettings = RelaySettings(),
                     label: str = "relay") -> RelayResult:
    """Run the relay experiment around ``x_ref`` (module docstring) and read its ultimate
    point; CannotFinish where the plant gives none (no input range, no limit cycle)."""
    setup = session.setup
    d = relay_amplitude(setup.u_ff, setup.u_range, settings)
    step = x_ref - setup.x0
    if step == 0:
        raise InputError(f"the relay's reference {x_ref:g} is the rest position: give another",
                         "x_ref")
    runs: list[Run] = []
    # At rest: the relay's band is the whole step, so it stays at u_ff unless the axis drifts.
    rest = session.run(Experiment(Controller.relay(d, abs(step)), setup.x0,
                                  settings.rest_duration, x0=setup.x0, u_ff=setup.u_ff,
                                  step=f"{label} (noise)"))
    runs.append(rest)
    sigma = noise_sigma(rest.trace.y_measured) if rest.trace.n else 0.0
    if rest.trace.aborted or not math.isfinite(sigma):  # a NaN output: no h to set
        raise CannotFinish(f"{label}: the run at rest, {rest.index}, reads no sensor noise "
                           f"({rest.trace.aborted or 'its output is not finite'})")
    h = settings.hysteresis_sigmas * sigma
    unit = setup.units.get("output", "m")
    session.note(f"{label}: sensor noise sigma = {sigma:.3g} {unit}: hysteresis h = {h:.3g} "
                 f"{unit}; relay amplitude d = {d:.4g} {setup.units.get('input', 'V')}")
    duration, halvings = settings.first_duration, 0
    while True:
        run = session.run(Experiment(Controller.relay(d, h), x_ref, round(duration, 4),
                                     x0=setup.x0, u_ff=setup.u_ff, step=label))
        runs.append(run)
        if run.trace.aborted:
            if halvings >= settings.max_halvings:
                raise CannotFinish(f"{label}: run {run.index} was stopped ({run.trace.aborted}) "
                                   f"even at d = {d:.4g}, after halving it {halvings} times")
            halvings += 1
            d /= 2
            session.note(f"{label}: run {run.index} was stopped ({run.trace.aborted}): halving "
                         f"d to {d:.4g}")
            continue
        reading = read_relay(run.trace, settings)
        if reading.agreed:
            break
        if duration >= settings.max_duration:
            raise CannotFinish(f"{label}: no steady limit cycle in {duration:g} s "
                               f"({reading.why}): the relay finds no ultimate point here")
        longer = 2 * duration
        if reading.Tu is None and len(reading.periods) >= 1:
            # Long enough for the periods still missing, at the period seen.
            missing = settings.skip_periods + settings.periods - len(reading.periods) + 1
            longer = max(longer, duration + missing * max(reading.periods))
        duration = min(longer, settings.max_duration)
        session.note(f"{label}: run {run.index}: {reading.why}; repeating it for {duration:g} s")
    assert reading.Tu is not None and reading.a is not None
    Ku = 4 * d / (math.pi * reading.a)
    seconds = sum(r.trace.n * r.trace.dt for r in runs)
    gain = f"{setup.units.get('input', 'V')}/{unit}"
    session.note(f"{label}: limit cycle a = {reading.a:.4g} {unit}, Tu = {reading.Tu:.4g} s: "
                 f"Ku = 4 d / (pi a) = {Ku:.4g} {gain} ({seconds:.3g} s of plant time)")
    return RelayResult(Ku, reading.Tu, reading.a, d, h, sigma, runs, seconds)
