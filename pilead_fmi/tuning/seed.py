"""The relay's seed (issue 22, item 3): where the searches start, from the relay experiment
run at the start of the session (:mod:`pilead_fmi.relay`).

The relay only seeds the searches; the paper's procedure decides as before: step 1 still
lowers Ti until the output oscillates permanently and refines growth 1 itself, the ZN search
still brackets and refines Ku itself. The seed is a pure function of the relay's reading:
the integrating-plus-delay (IPD) model G(s) = kv exp(-theta s) / s through its point
(:func:`~pilead_fmi.tuning.baselines.ipd_from_relay`) predicts where the PI loop at
Kp = k oscillates, and the searches' first runs aim ``SEED_FRACTION`` of the way there.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

from ..errors import CannotFinish, PlantFailed
from ..relay import relay_experiment
from . import baselines as rules
from .settings import WARNING

if TYPE_CHECKING:
    from ..session import Session
    from .results import TuningResult
    from .settings import TuningSettings

__all__ = ["RELAY_STEP_FRACTION", "SEED_FRACTION", "STEP1_FRACTION", "Seed", "pi_ultimate",
           "relay_x_ref", "seed_from_relay", "seed_relay"]

RELAY_STEP_FRACTION = 0.25
"""The relay oscillates around x0 + this fraction of the step to ``x_ref``: near the rest
position, so that its transient is short (the axis need not travel far at the relay's
amplitude before the limit cycle starts), and far enough that the step switches it on.
The seeding relay and the bench's relay methods (:mod:`.methods`) share it."""

SEED_FRACTION = 0.8
"""The first run of the ZN search (in Kp) aims this fraction of the relay's Ku: the
describing function is a few per cent off the P loop's Ku (the relay's harmonics, friction),
so the first run still decays, and the search's secant from it and the next lands near
growth 1. Where it does not decay, the search backs off by this fraction squared."""

STEP1_FRACTION = 0.8
"""The first run of step 1 (in 1/Ti) aims this fraction of the ultimate 1/Ti the relay's
IPD model predicts. The model lumps a servo's lag into its dead time, linear in omega: at
the PI loop's lower frequency the lag's phase is larger than that, and the model
overestimates the ultimate 1/Ti, by 12 % on the built-in actuator and up to a third on a
lag-dominated servo (T / tau 2.5): there the first run does not decay, and step 1 backs off
by this fraction squared (not by half, as from a blind start; squared, so that a ``ti_factor``
step up from there does not repeat the first run)."""


@dataclasses.dataclass(frozen=True)
class Seed:
    """Where step 1 and the ZN search start, and what the relay read (for the result)."""

    Ku: float
    """The relay's ultimate gain 4 d / (pi a), input unit per output unit."""
    omega: float
    """The relay's limit-cycle frequency 2 pi / Tu, rad/s."""
    inv_ti: float | None = None
    """Step 1's predicted ultimate 1/Ti at Kp = k, rad/s (None where k is past the model's Ku)."""
    omega_pi: float | None = None
    """The PI loop's predicted oscillation frequency there, rad/s."""

    def zn_start(self) -> float:
        """The ZN search's first gain: ``SEED_FRACTION`` of the relay's Ku."""
        return SEED_FRACTION * self.Ku

    def step1_start(self) -> float | None:
        """Step 1's first 1/Ti: ``STEP1_FRACTION`` of the predicted ultimate 1/Ti."""
        return STEP1_FRACTION * self.inv_ti if self.inv_ti is not None else None


def pi_ultimate(k: float, kv: float, theta: float) -> tuple[float, float] | None:
    """The ultimate point of step 1 on the IPD model: the 1/Ti at which the PI
    k (1 + 1 / (Ti s)) makes the loop oscillate, and the frequency omega of it.

    L(j omega) = -1 with L = k kv exp(-theta s) (s + 1/Ti) / s^2 gives, with z = omega theta,
    z sin z = k kv theta (the magnitude) and 1/Ti = omega / tan z (the phase); z lies in
    (0, pi/2) where k lies below the model's Ku = pi / (2 kv theta). None where it does not.
    """
    c = k * kv * theta
    if not (c > 0 and c < math.pi / 2):
        return None
    lo, hi = 0.0, math.pi / 2
    for _ in range(60):  # z sin z rises on (0, pi/2): bisection to double precision
        z = 0.5 * (lo + hi)
        lo, hi = (z, hi) if z * math.sin(z) < c else (lo, z)
    z = 0.5 * (lo + hi)
    omega = z / theta
    return omega / math.tan(z), omega


def seed_from_relay(Ku: float, omega: float, phi: float, k: float | None) -> Seed:
    """The seed from the relay's Ku, omega and phase phi = arcsin(h / a), for step 1 at the
    loop gain ``k`` (None: the ZN search's seed only)."""
    kv, theta = rules.ipd_from_relay(Ku, omega, phi)
    point = pi_ultimate(k, kv, theta) if k is not None else None
    return Seed(Ku, omega, *(point if point is not None else (None, None)))


def relay_x_ref(session: Session, st: TuningSettings) -> float:
    """Where the relay oscillates: a quarter of the way from the rest position to x_ref."""
    x0 = session.setup.x0
    return x0 + RELAY_STEP_FRACTION * (st.x_ref - x0)


def seed_relay(session: Session, st: TuningSettings, result: TuningResult) -> None:
    """The relay experiment at the start of the session, where ``st.relay`` is on and the
    input's range is known (its amplitude comes from it), into ``result.relay`` (the bench's
    relay methods share it) and ``result.relay_seed``; a relay that finds no limit cycle is
    noted, and the searches start as with ``relay = off``."""
    if st.relay == "off" or session.setup.u_range is None:
        return
    try:
        relay = relay_experiment(session, relay_x_ref(session, st), label="relay")
    except PlantFailed:
        raise
    except CannotFinish as exc:
        result.relay_error = str(exc)
        session.note(f"relay (seed): {exc}: the searches start without it", WARNING)
        return
    result.relay = result.relay_seed = relay
    session.note(f"relay (seed): Ku = {relay.Ku:.4g}, omega = {relay.omega:.4g} rad/s seed the "
                 "first runs of step 1 and of the ZN search; the procedure decides as before")
