"""A verdict on every controller, and the one recommended: pure functions of what was
measured on the plant, never of a model.

Each controller is judged on its comparison runs (every one settled, or one aborted,
diverged or oscillated) and, where the robustness part measured its loop, on its margins
against the usual bounds of the literature:

- phase margin at least ``PM_MIN_DEG`` = 30 deg and gain margin at least ``GM_MIN_DB`` =
  6 dB (a factor of 2): the bounds of Skogestad and Postlethwaite, *Multivariable Feedback
  Control* (2nd ed. 2005, Section 2.4.3: "typically we require GM > 2 and PM > 30 deg") and
  of Franklin, Powell and Emami-Naeini, *Feedback Control of Dynamic Systems*;
- peak sensitivity Ms at most ``MS_MAX`` = 2.3. Astrom and Hagglund, *Advanced PID
  Control* (ISA 2006, Section 4.2) give 1.2-2.0 as the reasonable range of Ms, and Ms <= 2
  guarantees GM >= 6 dB and PM >= 29 deg (Skogestad and Postlethwaite, eqs. 2.40-2.41).
  GM and PM are measured and bounded here directly, so Ms serves as the bound on the
  Nyquist curve's nearest approach to -1 between them, with the allowance the paper's own
  PI needs: its design point M = 30-40 % (phi_m 30-40 deg, eqs. 3.3-3.5) lies at Ms ~ 2
  (2.0 on the built-in actuator); 2.3 (a distance of 0.43 from -1) is the bound of issue 21,
  and a loop between ``MS_USUAL`` = 2.0 and it is ``ok`` with the caution said;
- a delay margin of at least ``DELAY_MARGIN_TICKS`` = 1 tick: a loop that one more sample of
  delay (a controller's computation) destabilises is not one to hand over.

A verdict is one of ``ok``, ``fragile`` (stable, but a bound is broken), ``unstable`` (a run
aborted, diverged or oscillated permanently; or, for a PI-Lead the tool did not run, its
loop predicted from the PI's is), ``unsettled`` (stable, but a step did not settle) and
``not measured`` (no run, or its margins could not be measured). The recommended controller
is the PI-Lead where it is ``ok``, else the PI where it is; else the better of the two
that is ``fragile`` or ``not measured``, or none. The ZN-PID is a baseline: it is judged,
and never recommended.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, Literal

from ..robustness import MarginValues
from ..session import Run

__all__ = ["DELAY_MARGIN_TICKS", "GM_MIN_DB", "MS_MAX", "MS_USUAL", "PM_MIN_DEG",
           "Recommendation", "Verdict", "faults", "judge", "recommend"]

PM_MIN_DEG = 30.0
"""The smallest phase margin, deg (Skogestad and Postlethwaite 2005, Section 2.4.3)."""
GM_MIN_DB = 6.0
"""The smallest gain margin, dB: a factor of 2 (Skogestad and Postlethwaite 2005)."""
MS_USUAL = 2.0
"""The top of Astrom and Hagglund's (2006) range of Ms: above it a loop is said lively."""
MS_MAX = 2.3
"""The largest peak sensitivity Ms of a loop judged ok (see the module's docstring)."""
DELAY_MARGIN_TICKS = 1.0
"""The smallest delay margin, in ticks of the loop."""

VerdictName = Literal["ok", "fragile", "unstable", "unsettled", "not measured"]
UNSTABLE_RUNS = ("aborted", "diverging", "permanent")
"""Run verdicts that show a loop that is not stable (a permanent oscillation of a linear
loop is its stability limit; a friction limit cycle reads 'hunting', not this)."""


@dataclasses.dataclass(frozen=True)
class Verdict:
    """What the measurements say of one controller, and why, in words a user acts on."""

    verdict: VerdictName
    why: str

    def to_json(self) -> dict[str, Any]:
        return {"verdict": self.verdict, "why": self.why}


@dataclasses.dataclass(frozen=True)
class Recommendation:
    """The controller the tool tells the user to put on the axis (None: none), and why."""

    controller: str | None
    why: str

    @property
    def ok(self) -> bool:
        """Whether a controller is recommended (the caller checks its verdict)."""
        return self.controller is not None

    def to_json(self) -> dict[str, Any]:
        return {"controller": self.controller, "why": self.why}


def faults(v: MarginValues, dt: float, slack: Mapping[str, float] | None = None) -> list[str]:
    """The bounds the margins ``v`` break, each in words (empty: none); ``slack`` (by
    ``pm_deg``, ``gm_db``, ``ms``) widens them, for a prediction within a measurement's
    own uncertainty of a bound."""
    sl = {"pm_deg": 0.0, "gm_db": 0.0, "ms": 0.0, **(slack or {})}
    out = []
    if v.pm_deg is not None and v.pm_deg < PM_MIN_DEG - sl["pm_deg"]:
        at = f" at {v.omega_c:.3g} rad/s" if v.omega_c else ""
        out.append(f"phase margin {v.pm_deg:.3g} deg{at} < {PM_MIN_DEG:g} deg")
    if v.gm_db is not None and v.gm_db < GM_MIN_DB - sl["gm_db"]:
        at = f" at {v.omega_180:.3g} rad/s" if v.omega_180 else ""
        out.append(f"gain margin {v.gm_db:.3g} dB{at} < {GM_MIN_DB:g} dB")
    if v.ms > MS_MAX + sl["ms"]:
        out.append(f"Ms {v.ms:.3g} at {v.omega_ms:.3g} rad/s > {MS_MAX:g}")
    if v.delay_margin is not None and v.delay_margin < DELAY_MARGIN_TICKS * dt:
        out.append(f"delay margin {v.delay_margin:.3g} s < {DELAY_MARGIN_TICKS:g} tick")
    return out


def _margins_text(v: MarginValues) -> str:
    parts = [f"PM {v.pm_deg:.3g} deg" if v.pm_deg is not None else "no gain crossover",
             f"GM {v.gm_db:.3g} dB" if v.gm_db is not None else "no phase crossing",
             f"Ms {v.ms:.3g}"]
    return ", ".join(parts)


def _unstable_why(bad: Sequence[Run], units: Mapping[str, str]) -> str:
    U = units.get("input", "V")
    r = bad[0]
    resp = r.response
    what = {"aborted": f"was stopped ({resp.reason})" if resp.reason else "was stopped",
            "diverging": "diverged", "permanent": "kept oscillating",
            "saturated": "kept oscillating in a limit cycle the drive's saturation sets"
            }[resp.verdict]
    at = f", oscillating at ~{resp.omega_osc:.3g} rad/s" if resp.omega_osc else ""
    return (f"{len(bad)} of its runs did not stay stable: run {r.index} {what}{at}, "
            f"|u| up to {resp.u_peak:.3g} {U}")


def _under_press(r: Run, units: Mapping[str, str]) -> str:
    """Where only the press stopped a controller's runs: the force may be the drive's limit,
    not the loop's (a press past what the drive holds stops any controller)."""
    F = units.get("disturbance", "N")
    return (f"under the press of {r.experiment.disturbance.amplitude:.4g} {F} (its steps "
            "stayed stable; a press past what the drive can hold stops any controller: a "
            "smaller --disturbance-force tests the loop)")


def judge(runs: Sequence[Run], margins: MarginValues | None, dt: float, *,
          asked: bool, unmeasured: str | None = None, predicted: Any = None,
          units: Mapping[str, str] | None = None) -> Verdict:
    """The verdict on one controller from what was measured of it.

    Parameters
    ----------
    runs : its comparison runs (step responses, the press).
    margins : its measured margins (None: not measured).
    dt : the loop's tick, s.
    asked : whether the robustness part was asked for (``--robustness`` not ``off``).
    unmeasured : why its margins could not be measured, where they were asked for.
    predicted : for a controller that was not run, its predicted loop
        (:class:`~pilead_fmi.tuning.prediction.Prediction`), whose verdict it then takes.
    units : the plant's units (``input``, ``output``).

    Returns
    -------
    The :class:`Verdict`.
    """
    units = units or {}
    if not runs:
        return _not_run(predicted, dt)
    # A saturated run that settled was a windup swing the loop recovered from; one that
    # did not is a limit cycle on the axis.
    bad = [r for r in runs if r.response.verdict in UNSTABLE_RUNS or (
        r.response.verdict == "saturated" and not r.response.settled_saturated)]
    if bad and all(r.experiment.disturbance is not None and r.response.verdict == "aborted"
                   for r in bad):
        return Verdict("unstable", f"it does not hold the press: {_unstable_why(bad, units)}, "
                       f"{_under_press(bad[0], units)}")
    if bad:
        return Verdict("unstable", f"it destabilises this plant: {_unstable_why(bad, units)}")
    unsettled = [r for r in runs if r.response.settling_time_2 is None
                 and r.response.settling_time_5 is None]
    if unsettled:
        Y = units.get("output", "m")
        r = unsettled[0]
        return Verdict("unsettled", f"{len(unsettled)} of its {len(runs)} runs did not settle "
                       f"(run {r.index}, the step to {r.experiment.x_ref:g} {Y}: "
                       f"{r.response.verdict})")
    return _settled(f"settled in all {len(runs)} of its runs", margins, dt, asked, unmeasured)


def _not_run(predicted: Any, dt: float) -> Verdict:
    """The verdict on a controller that was not run: its predicted loop's, where it is
    unstable or breaks the bounds; else not measured."""
    if predicted is not None:
        v = predicted.values
        if not predicted.stable:
            return Verdict("unstable", "its loop, predicted from the PI's measured loop, "
                           "is not stable: not run on the axis")
        bad = faults(v, dt) if v is not None else []
        if bad:
            return Verdict("fragile", "its loop, predicted from the PI's measured loop, "
                           f"breaks the bounds ({'; '.join(bad)}): not run on the axis")
    return Verdict("not measured", "not run")


def _settled(settled: str, margins: MarginValues | None, dt: float, asked: bool,
             unmeasured: str | None) -> Verdict:
    """The verdict on a controller whose runs all settled: by its measured margins."""
    if margins is None:
        if asked:
            return Verdict("not measured", f"{settled}, but its margins could not be measured: "
                           f"{unmeasured or 'not run'}")
        return Verdict("ok", f"{settled}; margins not measured (--robustness off)")
    bad_margins = faults(margins, dt)
    if bad_margins:
        return Verdict("fragile", f"{settled}, but {'; '.join(bad_margins)}")
    caution = (f"; Ms above the usual {MS_USUAL:g}: a lively loop"
               if margins.ms > MS_USUAL else "")
    return Verdict("ok", f"{settled}; {_margins_text(margins)}{caution}")


RANK = {"ok": 0, "fragile": 1, "not measured": 2}
"""The verdicts a controller may be recommended with, best first (unstable and unsettled
never are)."""


def recommend(verdicts: Mapping[str, Verdict], adapted: str | None = None) -> Recommendation:
    """The controller to put on the axis: the PI-Lead where it is ok, else the PI where it
    is; else the better of the two (the PI first at the same rank: the simpler, without the
    Lead's high-frequency gain), where one is fragile or not measured; else none.

    Parameters
    ----------
    verdicts : the verdicts by controller name.
    adapted : how the PI-Lead was adapted from the paper's, where it was (said in the why).
    """
    lead, pi = verdicts.get("PI-Lead"), verdicts.get("PI")
    lead_name = "the adapted PI-Lead" if adapted else "the paper's PI-Lead"
    if lead is not None and lead.verdict == "ok":
        return Recommendation("PI-Lead", f"{lead_name} is ok: {lead.why}"
                              + (f" ({adapted})" if adapted else ""))
    against = f"{lead_name} is {lead.verdict}: {lead.why}" if lead is not None else \
        "no PI-Lead"
    if pi is not None and pi.verdict == "ok":
        return Recommendation("PI", f"{against}; use the PI, which is ok: {pi.why}")
    ranked = sorted((RANK[v.verdict], i, n) for i, (n, v) in
                    enumerate((n, verdicts[n]) for n in ("PI", "PI-Lead") if n in verdicts)
                    if v.verdict in RANK)
    if ranked:
        n = ranked[0][2]
        return Recommendation(n, f"no controller is ok; the {n} is the best there is, "
                              f"{verdicts[n].verdict}: {verdicts[n].why}")
    pi_why = f"; the PI is {pi.verdict}: {pi.why}" if pi is not None else ""
    return Recommendation(None, f"{against}{pi_why}: none to recommend")
