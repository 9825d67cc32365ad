"""The guards on the paper's PI and Lead, from the PI's measured loop (model-free, see
:mod:`.prediction`), before either is handed over:

- a PI with room (:func:`pi_room`): where the PI of step 2 measures a gain margin under
  ``GM_MIN_DB`` or an Ms over ``MS_MAX`` (a resonance near the crossover does that), Kp is
  lowered along the measured M(Kp) branch, by step 2's factor, until its loop, predicted as
  (Kp' / Kp) L_PI, keeps both;
- the Lead guarded (:func:`guard_lead`): the paper's Lead (Section 3.3, eq. 3.7) is kept
  where the predicted PI-Lead loop L_PI Lead is stable, keeps the bounds of
  :mod:`.verdicts` and has an Ms no larger than the PI's; else the Lead is adapted within
  the paper's structure, L(s) = K_L (tau s + 1) / (alpha tau s + 1) (eq. 3.6), to the
  candidate of best predicted phase margin that keeps them and a crossover no lower than
  the PI's (a Lead is there to add phase "without significantly changing" the tuned loop,
  Section 3.3; one that buys its margin by slowing the loop below the PI is no Lead);
  else there is none, and the PI is the controller.

Both are checked by experiment as any controller is (the comparison, the robustness part).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from .. import robustness as rb
from ..control import Controller
from .prediction import Prediction, controller_response, predict
from .settings import TuningSettings
from .verdicts import GM_MIN_DB, MS_MAX, faults

__all__ = ["LeadGuard", "Room", "guard_lead", "lead_candidates", "pi_room", "resonance"]

ALPHAS = (0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.7)
"""The Lead's alpha the adaptation tries (the paper's 0.1 first: phase lead 55 deg down to
10 deg, and a high-frequency gain of 10 down to 1.4)."""
OMEGA_MAX_FACTORS = (1.0, 0.7, 0.5, 1.4, 2.0)
"""Where its maximum phase lead goes, relative to the paper's omega_max = 10**1.5 / Ti."""
K_LS = (1.0, 0.85, 0.7, 0.6, 0.5)
"""Its gain K_L (the paper's 1: a lower one lowers the loop's gain at every frequency)."""
PEAK_RATIO = 1.2
"""A measured point of |L| above the crossover this much above both its neighbours is a
resonance peak. The grid (12 % apart, 26 % in quick) can read such a peak several dB low
(a zeta 0.03 peak is 6 % wide), so an adapted Lead must not raise the loop's gain there:
its prediction cannot be trusted to show how close the peak comes to -1."""


def resonance(measured: rb.Margins) -> float | None:
    """The frequency (rad/s) of the highest resonance peak of the measured |L| above the
    crossover (see PEAK_RATIO), or None."""
    r = measured.response
    w, mag = r.omega[r.used], np.abs(r.L[r.used])
    above = measured.values.omega_c or 0.0
    peaks = [i for i in range(1, len(w) - 1) if w[i] > above
             and mag[i] > PEAK_RATIO * max(mag[i - 1], mag[i + 1])]
    return float(w[max(peaks, key=lambda i: mag[i])]) if peaks else None


@dataclasses.dataclass(frozen=True)
class LeadGuard:
    """The paper's Lead, its predicted loop, and the Lead to run (None: none keeps the
    bounds) with its own, and what was adapted."""

    paper: Controller
    paper_predicted: Prediction
    chosen: Controller | None
    predicted: Prediction | None
    adapted: str | None
    why: str


SLACK_SDS = 2.0
"""The paper's Lead is kept where its predicted loop misses a bound by less than this many
standard deviations of the PI's measured margin (noise and distortion: 0.6 dB of GM on
the built-in actuator, whose friction the linear prediction does not see); the experiment
then judges it. An adapted Lead must keep the bounds themselves."""


def _slack(measured: rb.Margins) -> dict[str, float]:
    return {k: SLACK_SDS * (measured.sd.get(k) or 0.0) for k in ("pm_deg", "gm_db", "ms")}


def _lead_faults(p: Prediction, pi_ms: float, dt: float,
                 slack: dict[str, float] | None = None) -> list[str]:
    if not p.stable:
        return ["its loop is not stable"]
    if p.values is None:
        return ["its margins cannot be read on the measured points"]
    out = faults(p.values, dt, slack)
    if p.values.ms > pi_ms + (slack or {}).get("ms", 0.0):
        out.append(f"Ms {p.values.ms:.3g} above the PI's {pi_ms:.3g}")
    return out


def lead_candidates(paper: Controller, st: TuningSettings) -> list[Controller]:
    """The Leads within the paper's structure the adaptation tries, the paper's first."""
    omega_max = 1.0 / (math.sqrt(paper.alpha) * paper.tau)
    out = []
    for alpha in ALPHAS:
        for f in OMEGA_MAX_FACTORS:
            for K_L in K_LS:
                tau = 1.0 / (math.sqrt(alpha) * f * omega_max)
                out.append(Controller.pi_lead(paper.Kp, paper.Ti, tau, alpha, K_L * paper.K_L))
    return out


def _what_changed(paper: Controller, c: Controller) -> str:
    parts = []
    for name in ("alpha", "tau", "K_L"):
        a, b = getattr(paper, name), getattr(c, name)
        if not math.isclose(a, b, rel_tol=1e-9):
            parts.append(f"{name} {a:.4g} -> {b:.4g}")
    return ", ".join(parts)


def guard_lead(measured: rb.Margins, pi: Controller, paper: Controller, dt: float,
               st: TuningSettings) -> LeadGuard:
    """Step 3 guarded: the paper's Lead where its predicted loop keeps the bounds, else the
    candidate of :func:`lead_candidates` with the best predicted phase margin that does.

    Parameters
    ----------
    measured : the PI's measured loop (its robustness reading).
    pi : the PI it was measured with.
    paper : the paper's PI-Lead (:func:`~pilead_fmi.tuning.steps.lead`).
    dt : the loop's tick, s.
    st : the procedure's settings.
    """
    pi_ms = measured.values.ms
    first = predict(measured, pi, paper, dt)
    bad = _lead_faults(first, pi_ms, dt, _slack(measured))
    if not bad:
        return LeadGuard(paper, first, paper, first, None,
                         "the paper's Lead keeps the bounds on the PI's measured loop")
    best: tuple[float, Controller, Prediction] | None = None
    floor = measured.values.omega_c or 0.0
    peak = resonance(measured)
    for c in lead_candidates(paper, st)[1:]:
        if peak is not None and abs(controller_response(c, np.array([peak]), dt)[0] /
                                    controller_response(pi, np.array([peak]), dt)[0]) > 1.0:
            continue  # it would raise a resonance the grid may read low
        p = predict(measured, pi, c, dt)
        if _lead_faults(p, pi_ms, dt) or p.values is None or p.values.pm_deg is None \
                or (p.values.omega_c or 0.0) < floor:
            continue
        if best is None or p.values.pm_deg > best[0] + 1e-9:
            best = (p.values.pm_deg, c, p)
    why = f"the paper's Lead, predicted on the PI's measured loop: {'; '.join(bad)}"
    if peak is not None:
        why += (f" (the PI's loop shows a resonance at ~{peak:.3g} rad/s, which no adapted "
                "Lead may raise)")
    if best is None:
        return LeadGuard(paper, first, None, None, None,
                         f"{why}; no Lead of the paper's structure keeps the bounds with a "
                         "crossover no lower than the PI's: use the PI")
    _, c, p = best
    changed = _what_changed(paper, c)
    return LeadGuard(paper, first, c, p, changed,
                     f"{why}; adapted ({changed}) to a predicted PM of {p.values.pm_deg:.3g} deg")


@dataclasses.dataclass(frozen=True)
class Room:
    """The PI of step 2 and the PI with room made for it (Kp None: none found)."""

    paper: Controller
    Kp: float | None
    predicted: Prediction | None
    M_branch: float | None
    """The overshoot at the new Kp, interpolated on the measured M(Kp) branch, %."""
    why: str


def pi_faults(v: rb.MarginValues) -> list[str]:
    """What calls for room: a gain margin under GM_MIN_DB or an Ms over MS_MAX."""
    out = []
    if v.gm_db is not None and v.gm_db < GM_MIN_DB:
        out.append(f"gain margin {v.gm_db:.3g} dB < {GM_MIN_DB:g} dB")
    if v.ms > MS_MAX:
        out.append(f"Ms {v.ms:.3g} > {MS_MAX:g}")
    return out


def _branch_M(points: Sequence[tuple[float, float]], kp: float) -> float | None:
    """M at kp interpolated on the measured (Kp, M) points (increasing Kp)."""
    for (k1, m1), (k2, m2) in zip(points, points[1:], strict=False):
        if k1 <= kp <= k2:
            return m1 + (kp - k1) / (k2 - k1) * (m2 - m1)
    return None


def pi_room(measured: rb.Margins, pi: Controller, branch: Sequence[tuple[float, float]],
            dt: float, st: TuningSettings, unit: str = "V/m") -> Room | None:
    """Room for the PI of step 2: None where its measured loop keeps GM_MIN_DB and MS_MAX;
    else the largest Kp / kp_factor**n on the way down the measured M(Kp) branch (no lower
    than the scan went) whose predicted loop keeps both, or a Room without one.

    Parameters
    ----------
    measured : the PI's measured loop.
    pi : that PI.
    branch : the measured (Kp, M) points of step 2 that settled, in increasing Kp.
    dt : the loop's tick, s.
    st : the procedure's settings (``kp_factor``).
    unit : the unit of a gain on this plant, for the why.
    """
    bad = pi_faults(measured.values)
    if not bad:
        return None
    lowest = min((k for k, _ in branch), default=pi.Kp / st.kp_factor ** 8)
    kp = pi.Kp / st.kp_factor
    why = f"the PI of step 2 measures {' and '.join(bad)}"
    while kp >= lowest * (1 - 1e-9):
        c = Controller.pi(kp, pi.Ti)
        p = predict(measured, pi, c, dt)
        if p.stable and p.values is not None and not pi_faults(p.values):
            return Room(pi, kp, p, _branch_M(branch, kp),
                        f"{why}: Kp lowered from {pi.Kp:.4g} to {kp:.4g} {unit} along the measured "
                        f"M(Kp) branch, predicted GM "
                        + (f"{p.values.gm_db:.3g} dB" if p.values.gm_db is not None else "none")
                        + f", Ms {p.values.ms:.3g}")
        kp /= st.kp_factor
    return Room(pi, None, None, None,
                f"{why}, and no Kp down to {lowest:.4g} {unit} on the measured branch keeps "
                "them")
