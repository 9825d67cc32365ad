"""The paper's three-step model-free PI-Lead tuning (Section 3), the Ziegler-Nichols
ultimate-sensitivity baseline, and the comparison of Section 4.

Every decision is made from the measured output alone, through
:class:`~pilead_fmi.session.Session`: "run this experiment, give me its reading".
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from . import robustness as rb
from .analysis import AnalysisSettings, phase_margin_deg, zeta_from_overshoot
from .control import Controller
from .errors import CannotFinish, InputError, PlantFailed
from .loop import MAX_EXPERIMENT_SECONDS, Experiment, Pulse
from .session import PlantSetup, Run, Session
from .vocabulary import KP_SCANS, ROBUSTNESS_MODES, KpScan, RobustnessMode

__all__ = ["PARTS", "GainScan", "LoopGain", "Robustness", "TuningResult", "TuningSettings",
           "Ultimate", "compare", "gain", "integrator_time", "lead", "loop_gain",
           "loop_robustness", "pilead", "robustness", "tune", "ultimate_search",
           "ziegler_nichols", "zn_only"]

WARNING = logging.WARNING


MAX_TI = 1000.0
"""The largest first integrator time, s: a PI whose integrator acts over hours is a P."""


@dataclasses.dataclass(frozen=True)
class TuningSettings:
    """The procedure's settings, in the paper's symbols and SI units (the output's and the
    input's own units where the plant declares others).

    Parameters
    ----------
    kp0 : float or "auto" or None
        The initial loop gain k = Kp_bar of Section 2: a number, ``"auto"`` to find it from
        the plant (see :func:`loop_gain`), or None for the plant's own (the built-in
        actuator's is the paper's 300 V/m; every other plant finds it).
    k_overshoot : float
        The P step's overshoot, %, at which the found k stands. 10 %: the paper's k = 300
        gives 9 % on our actuator, a P loop with about 58 deg of phase margin.
    k_start : float
        The found k starts where the whole step error asks for this fraction of the input's
        range: small enough that no plant's first run saturates the drive or leaves the
        travel, and the target is then a few runs of ``k_factor`` away.
    k_factor : float
        The search for k raises (or lowers) the P gain by this factor a run.
    k_retries, k_backoff : int, float
        Where step 2 finds the band unreachable, k is divided by ``k_backoff`` and steps 1
        and 2 redone, at most ``k_retries`` times: a lag-dominated plant reaches the band
        only from a k with more phase margin.
    ti0 : float
        The first integrator time Ti0 of step 1, s (the paper's 0.1).
    ti_factor : float
        Step 1 divides Ti by this factor from run to run. 1.25 reaches the paper's ultimate
        point from 0.1 s in six runs and leaves a 25 % bracket for the refinement.
    kp_factor : float
        Step 2 multiplies (then divides) Kp by this factor from run to run.
    kp_range : (float, float)
        The gain scan stays within Kp_bar x [lo, hi] (delta_Kp of eq. 3.3).
    kp_scan : {"auto", "full"}
        ``"auto"`` stops the scan down once the choice is certain (the target is bracketed
        on the rising branch with the band behind it, or M has passed its minimum and risen
        again); ``"full"`` scans the whole of Fig. 7.
    x_ref : float
        The reference position of the tuning experiments, absolute: each step goes from the
        rest position x0 to it (0.009 m in the paper, from x0 = 0).
    zn_x_ref : float, optional
        The reference position of the Ziegler-Nichols experiments (default ``x_ref``).
    zn_factor : float
        The ZN search multiplies the P gain by this factor from run to run.
    refine : float
        The ultimate points are refined until known to this fraction.
    overshoot_band, overshoot_target : (float, float), float
        Eq. (3.3a): the gain is chosen where the interpolated M(Kp) on the high-gain branch
        crosses the target, in percent.
    alpha, lead_decades, K_L : float
        The Lead of Section 3.3: omega_max = 10**lead_decades / Ti (eq. 3.7).
    periods : float
        A refining run of the searches for an ultimate point lasts this many periods of the
        expected oscillation: the growth per cycle is fitted on its later half.
    coarse_periods : float
        A run of the searches before the ultimate point is bracketed lasts this many: it
        need only tell a decaying response from one that is not (one that still oscillates
        at its end is repeated longer). Six instead of ten take 30 % of the plant time off
        a default tune, with the same Ti, Kp, Ku and Tu.
    min_duration, max_duration : float
        Bounds of a run's duration, s.
    step_duration : float
        Duration of the gain scan's and the comparison's step runs, s.
    backoffs : int
        Times step 1 doubles Ti0 when the first run already oscillates.
    max_runs : int
        The most runs a search may take before it gives up.
    compare_steps : tuple of float
        The reference positions of Fig. 8.
    compare_x_ref : float
        The reference position of Figs. 9 and 10.
    disturbance_force : float, optional
        The press of Fig. 9, in the disturbance input's unit (N; negative: down). Default
        half the weight where the plant's is known (the built-in actuator's), else no press.
    disturbance_start, disturbance_hold, disturbance_ramp : float
        When the press comes at the earliest (later when the step responses settle later),
        how long it is held, how fast it is applied and released, s.
    disturbance_duration : float
        Duration of the disturbance runs with the earliest press, s (a later press extends
        them by as much).
    pid_filter_order, pid_filter_hz : int, float
        The Butterworth F(s) of eq. (4.3).
    robustness : {"full", "quick", "off"}
        The robustness experiment on every final loop (:mod:`pilead_fmi.robustness`):
        ``full``, ``quick`` (a coarser grid and fewer periods, for batch) or ``off``.
    seed : int
        The session seed of the sensor noise.
    analysis : AnalysisSettings
        The thresholds that read a response.

    Raises
    ------
    InputError
        A setting out of its range, with ``field`` naming it.

    Examples
    --------
    >>> st = TuningSettings(kp0="auto", x_ref=0.01, seed=3)
    >>> st.zn_step, st.kp_range
    (0.01, (0.1, 10.0))
    >>> TuningSettings(ti_factor=0.9)
    Traceback (most recent call last):
    ...
    pilead_fmi.errors.InputError: ti_factor: must be greater than 1 and at most 100 (got 0.9)
    """

    kp0: float | str | None = None
    k_overshoot: float = 10.0
    k_start: float = 0.05
    k_factor: float = 1.5
    k_retries: int = 3
    k_backoff: float = 2.0
    ti0: float = 0.1
    ti_factor: float = 1.25
    kp_factor: float = 1.15
    kp_range: tuple[float, float] = (0.1, 10.0)
    kp_scan: KpScan = "auto"
    x_ref: float = 0.009
    zn_x_ref: float | None = None
    zn_factor: float = 1.25
    refine: float = 0.01
    overshoot_band: tuple[float, float] = (30.0, 40.0)
    overshoot_target: float = 35.0
    alpha: float = 0.1
    lead_decades: float = 1.5
    K_L: float = 1.0
    periods: float = 10.0
    coarse_periods: float = 6.0
    min_duration: float = 1.0
    max_duration: float = 12.0
    step_duration: float = 2.0
    backoffs: int = 3
    max_runs: int = 40
    compare_steps: tuple[float, ...] = (0.005, 0.010, 0.015)
    compare_x_ref: float = 0.010
    disturbance_force: float | None = None
    disturbance_start: float = 1.5
    disturbance_hold: float = 1.0
    disturbance_ramp: float = 0.02
    disturbance_duration: float = 4.0
    pid_filter_order: int = 2
    pid_filter_hz: float = 1000.0
    robustness: RobustnessMode = "full"
    seed: int = 0
    analysis: AnalysisSettings = AnalysisSettings()

    def __post_init__(self) -> None:
        # Each problem names its field; the command line and a matrix spell it their way.
        for name, size in (("kp_range", 2), ("overshoot_band", 2), ("compare_steps", None)):
            v = getattr(self, name)
            if not (isinstance(v, tuple | list) and (len(v) == size if size else v)
                    and all(isinstance(x, int | float) and not isinstance(x, bool)
                            and math.isfinite(x) for x in v)):
                raise InputError(f"must be {'two' if size else 'one or more'} finite numbers "
                                 f"(got {v!r})", name)
        for name in ("ti0", "refine", "periods", "coarse_periods", "min_duration",
                     "max_duration",
                     "step_duration", "pid_filter_hz", "disturbance_hold",
                     "disturbance_duration"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InputError(f"must be a positive number (got {v!r})", name)
        # Bounds to what the loop can run: a run's ticks are allocated before it starts.
        for name, top, why in (("ti0", MAX_TI, "s"), ("max_duration", MAX_EXPERIMENT_SECONDS, "s"),
                               ("step_duration", MAX_EXPERIMENT_SECONDS, "s"),
                               ("disturbance_duration", MAX_EXPERIMENT_SECONDS, "s"),
                               ("periods", 1000.0, "periods"), ("refine", 0.5, "")):
            if getattr(self, name) > top:
                unit = f" {why}" if why else ""
                raise InputError(f"must be at most {top:g}{unit} (got {getattr(self, name):g})",
                                 name)
        for name in ("max_runs", "backoffs", "k_retries", "pid_filter_order", "seed"):
            v = getattr(self, name)
            low = 1 if name in ("max_runs", "pid_filter_order") else 0
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise InputError(f"must be a whole number of at least {low} (got {v!r})", name)
        for name, v in (("x_ref", self.x_ref), ("zn_x_ref", self.zn_x_ref),
                        ("compare_x_ref", self.compare_x_ref),
                        *(("compare_steps", x) for x in self.compare_steps)):
            if v is not None and not (isinstance(v, int | float) and math.isfinite(v)):
                raise InputError(f"must be a reference position, a finite number (got {v!r})",
                                 name)
        if self.kp0 is not None and self.kp0 != "auto" and not (
                isinstance(self.kp0, int | float) and math.isfinite(self.kp0) and self.kp0 > 0):
            raise InputError(f"must be a positive number or auto (got {self.kp0!r})", "kp0")
        if not 0 < self.k_overshoot < 100:
            raise InputError(f"must lie in (0, 100) % (got {self.k_overshoot})", "k_overshoot")
        if not 0 < self.k_start <= 1:
            raise InputError(f"must lie in (0, 1] (got {self.k_start})", "k_start")
        if self.kp_scan not in KP_SCANS:
            raise InputError(f"must be auto or full (got {self.kp_scan!r})", "kp_scan")
        if self.robustness not in ROBUSTNESS_MODES:
            raise InputError(f"must be one of {', '.join(ROBUSTNESS_MODES)} "
                             f"(got {self.robustness!r})", "robustness")
        for name in ("ti_factor", "kp_factor", "zn_factor", "k_factor", "k_backoff"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 1 < v <= 100):
                raise InputError(f"must be greater than 1 and at most 100 (got {v!r})", name)
        lo, hi = self.kp_range
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= 1 <= hi and lo < hi):
            raise InputError(f"{lo:g} to {hi:g} is empty or does not contain 1: step 2 scans "
                             "Kp_bar times LO to HI, with 0 < LO <= 1 <= HI, e.g. 0.1 to 10",
                             "kp_range")
        blo, bhi = self.overshoot_band
        if not 0 < blo < bhi < 100:
            raise InputError(f"must be LO < HI in (0, 100) % (got {blo:g}, {bhi:g})",
                             "overshoot_band")
        if not blo <= self.overshoot_target <= bhi:
            raise InputError(f"must lie inside the overshoot band {blo:g} to {bhi:g} %",
                             "overshoot_target")
        if not 0 < self.alpha < 1:
            raise InputError(f"must lie in (0, 1) (got {self.alpha})", "alpha")
        if self.min_duration > self.max_duration:
            raise InputError(f"must not exceed max_duration ({self.max_duration:g} s)",
                             "min_duration")
        if self.disturbance_force is not None and not math.isfinite(self.disturbance_force):
            raise InputError(f"must be a finite number (got {self.disturbance_force})",
                             "disturbance_force")
        if self.disturbance_start + 2 * self.disturbance_ramp + self.disturbance_hold >= \
                self.disturbance_duration:
            raise InputError("must leave room for the press: disturbance_start + 2 "
                             "disturbance_ramp + disturbance_hold is not less",
                             "disturbance_duration")

    @property
    def zn_step(self) -> float:
        return self.zn_x_ref if self.zn_x_ref is not None else self.x_ref

    @property
    def references(self) -> tuple[float, ...]:
        """Every reference position the procedure commands (each must lie in the travel)."""
        return (self.x_ref, self.zn_step, *self.compare_steps, self.compare_x_ref)

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["analysis"] = self.analysis.to_json()
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


# -- results ------------------------------------------------------------------------------


@dataclasses.dataclass
class Ultimate:
    """Where a gain-like parameter makes the loop oscillate permanently."""

    value: float  # the ultimate parameter: 1/Ti (rad/s) or Kp (V/m)
    omega: float  # the oscillation frequency there, rad/s
    bracket: tuple[float, float]
    runs: list[Run]
    backed_off: int = 0


@dataclasses.dataclass
class LoopGain:
    """Section 2's loop gain k = Kp_bar: given, or found from P step responses."""

    value: float
    source: str  # "given" or "found"
    runs: list[Run] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class GainScan:
    Kp: float
    M: float
    zeta: float
    phi_m_deg: float
    points: list[tuple[float, Run]]
    confirmation: Run
    note: str | None = None
    """Why the choice is marginal (on an edge of the scan, M never crossing the target)."""


PARTS = ("pilead", "zn", "comparison", "robustness")
"""The independent parts of ``tune``: the paper's steps 1-3, the Ziegler-Nichols baseline,
the comparison of Section 4 (which runs with whatever controllers the others gave), and
the robustness experiment on each of those controllers."""


@dataclasses.dataclass
class Robustness:
    """The measured robustness of one final loop: its margins, the step response at the
    operating point the experiment was designed from, and the robustness run itself."""

    margins: rb.Margins
    step: Run
    run: Run
    duration: float
    """Plant time of the robustness runs of this loop (repeats included), s."""


@dataclasses.dataclass
class TuningResult:
    """Everything the procedure found; :mod:`pilead_fmi.report` turns it into JSON."""

    settings: TuningSettings
    loop_gain: LoopGain | None = None
    ti_search: Ultimate | None = None
    Ti: float | None = None
    gain: GainScan | None = None
    pi: Controller | None = None
    pi_lead: Controller | None = None
    zn: Ultimate | None = None
    pid: Controller | None = None
    evaluation: list[tuple[str, Run]] = dataclasses.field(default_factory=list)
    robustness: dict[str, Robustness] = dataclasses.field(default_factory=dict)
    parts: dict[str, bool] = dataclasses.field(default_factory=dict)
    """Which of :data:`PARTS` this command ran and whether each finished."""
    errors: dict[str, str] = dataclasses.field(default_factory=dict)
    """Why a part did not finish."""


# -- running one experiment ---------------------------------------------------------------


def _duration(st: TuningSettings, omega: float | None, step_time: float = 0.05,
              periods: float | None = None) -> float:
    """Long enough for ``periods`` (default ``st.periods``) periods of the expected
    oscillation."""
    if not omega or omega <= 0:
        return st.max_duration
    d = (periods or st.periods) * 2 * math.pi / omega + step_time
    return float(min(max(d, st.min_duration), st.max_duration))


def _run(session: Session, st: TuningSettings, controller: Controller, x_ref: float,
         duration: float, step: str, disturbance: Pulse | None = None,
         settle: bool = False) -> Run:
    """One experiment; a run that ends while still oscillating, whose turning points and
    spectrum disagree on the frequency (once), or (with ``settle``) that ends before its
    step response settles, is repeated twice as long, up to ``max_duration``."""
    setup = session.setup
    lengthened_for_frequency = False
    while True:
        exp = Experiment(controller, x_ref, round(duration, 4), x0=setup.x0, u_ff=setup.u_ff,
                         disturbance=disturbance, step=step)
        run = session.run(exp)
        r = run.response
        why = None
        if r.needs_longer:
            why = "ended while still oscillating"
        elif r.note and not lengthened_for_frequency and r.verdict != "aborted":
            why, lengthened_for_frequency = "read two frequencies", True
        elif settle and r.decays and r.settling_time_5 is None and r.verdict != "hunting":
            why = "ended before its step response settled"
        if why is None or duration >= st.max_duration:
            return run
        duration = min(2 * duration, st.max_duration)
        session.note(f"run {run.index} {why}: repeating it for {duration:g} s")


# -- the ultimate point: shared by step 1 and the Ziegler-Nichols baseline ------------------


def unstable(run: Run, analysis: AnalysisSettings,
             runs: Sequence[tuple[float, Run]] = (), value: float | None = None) -> bool:
    """Past the ultimate point: growing (a fitted growth per cycle of 1 or more, or a run
    the envelope stopped), or the saturated loop's limit cycle, whose amplitude the input's
    range holds at growth 1 (within the limit-cycle tolerance) whatever the gain.

    ``runs`` (the search's other runs, by ``value``) tell a limit cycle from a linear loop
    whose u merely passes a range the plant does not enforce: where a run at a higher value
    grows clearly (past the tolerance), the loop is still linear at these amplitudes, and
    this run's growth must reach 1 itself.
    """
    r = run.response
    if r.verdict in ("diverging", "aborted"):
        return True
    if r.verdict != "permanent" or r.growth is None:
        return False
    tol = analysis.limit_cycle_tolerance
    held = r.limit_cycle and (value is None or not any(
        v > value and o.response.growth is not None and o.response.growth > 1.0 + tol
        and o.response.verdict in ("permanent", "diverging", "aborted") for v, o in runs))
    return r.growth >= (1.0 - tol if held else 1.0)


def _crossing(runs: list[tuple[float, Run]], lo: float, hi: float,
              analysis: AnalysisSettings) -> tuple[float, float]:
    """Where the fitted growth per cycle crosses 1, and the oscillation frequency there.

    Log growth is interpolated linearly in log value between the nearest run below the
    ultimate point and the nearest past it that both read a growth (extrapolated from the
    two nearest below it when no run past it did, e.g. where the envelope stopped them),
    and kept inside the final bracket [lo, hi]. A limit cycle past the point reads growth
    1 too: its crossing is the bracket's upper end, where the limit cycle began.
    """
    def usable(r: Run) -> bool:
        g = r.response.growth
        return g is not None and g > 0 and r.response.omega_osc > 0 and \
            r.response.verdict != "hunting"

    below = sorted((v, r) for v, r in runs if v <= lo and not unstable(r, analysis, runs, v)
                   and usable(r))
    above = sorted((v, r) for v, r in runs if v >= hi and unstable(r, analysis, runs, v)
                   and usable(r))
    pair = None
    if below and above:
        pair = below[-1], above[0]
    elif len(below) >= 2:
        pair = below[-2], below[-1]
    if pair is None:
        ref = next((r for v, r in runs if v == hi), None) or next(r for v, r in runs if v == lo)
        return hi, ref.response.omega_osc
    (a, ra), (b, rb) = pair
    ga, gb = math.log(ra.response.growth), math.log(rb.response.growth)
    if gb <= ga:
        return (hi, rb.response.omega_osc) if above else (hi, ra.response.omega_osc)
    f = -ga / (gb - ga)
    value = math.exp(math.log(a) + f * (math.log(b) - math.log(a)))
    value = min(max(value, lo), hi)
    f = (math.log(value) - math.log(a)) / (math.log(b) - math.log(a))
    wa, wb = ra.response.omega_osc, rb.response.omega_osc
    omega = math.exp(math.log(wa) + f * (math.log(wb) - math.log(wa)))
    return value, omega


def ultimate_search(session: Session, st: TuningSettings, start: float, factor: float,
                    make: Callable[[float], Controller], x_ref: float, label: str,
                    name: str, unit: str, first_omega: float | None) -> Ultimate:
    """Raise a parameter by ``factor`` from ``start`` until the run stops decaying, then
    refine to ``st.refine`` where the fitted growth per cycle crosses 1.

    ``make`` builds the controller for a value; larger values are less stable.
    """
    runs: list[tuple[float, Run]] = []
    omega = first_omega

    def trial(value: float, tag: str, periods: float | None = None) -> Run:
        nonlocal omega
        run = _run(session, st, make(value), x_ref, _duration(st, omega, periods=periods), tag)
        runs.append((value, run))
        if run.response.omega_osc > 0 and run.response.verdict != "hunting":
            omega = max(run.response.omega_osc, omega or 0.0)
        return run

    value = start
    backed_off = 0
    run = trial(value, f"{label}", st.coarse_periods)
    while not run.response.decays:
        if backed_off >= st.backoffs:
            raise CannotFinish(f"{label}: the loop does not decay even at {name} = {value:.4g} "
                               f"{unit} after backing off {backed_off} times: the loop gain is "
                               "too high for this plant; give a lower --kp0 (or --kp0 auto)")
        backed_off += 1
        value /= 2.0
        session.note(f"{label}: the first run at {name} = {2 * value:.4g} {unit} does not decay "
                     f"({run.response.verdict}); backing off to {value:.4g} {unit}", WARNING)
        run = trial(value, f"{label}", st.coarse_periods)
    lo = (value, run)
    hi = None
    while hi is None:
        if len(runs) >= st.max_runs:
            raise CannotFinish(f"{label}: still decaying at {name} = {value:.4g} {unit} after "
                               f"{len(runs)} runs: this loop shows no ultimate point (a plant "
                               "without dead time or lag to speak of); the method needs one")
        value *= factor
        run = trial(value, label, st.coarse_periods)
        if unstable(run, session.analysis):
            hi = (value, run)
            r = run.response
            tol = session.analysis.limit_cycle_tolerance
            if r.limit_cycle and r.growth is not None and r.growth <= 1.0 + tol:
                # Held at growth 1 by the input's range, or a linear loop near its ultimate
                # point whose u passes a range the plant does not enforce? One step further
                # tells: a limit cycle stays at 1, a linear loop grows clearly; and the
                # refinement then reads every run between by the same light.
                further = trial(value * factor, label, st.coarse_periods)
                if not unstable(run, session.analysis, runs, value):
                    lo, hi = (value, run), (value * factor, further)
        else:
            if run.response.verdict == "permanent":
                session.note(f"{label}: {name} = {value:.4g} {unit} oscillates permanently but "
                             f"still decays slowly (growth {run.response.growth:.3f}); one step "
                             "more brackets growth 1")
            lo = (value, run)
    session.note(f"{label}: first non-decaying run at {name} = {hi[0]:.4g} {unit} "
                 f"({hi[1].response.verdict}); refining between {lo[0]:.4g} and {hi[0]:.4g}")
    while hi[0] / lo[0] - 1 > st.refine:
        if len(runs) >= st.max_runs:
            raise CannotFinish(f"{label}: refinement took more than {st.max_runs} runs")
        mid = math.sqrt(lo[0] * hi[0])
        run = trial(mid, f"{label} (refine)")
        if unstable(run, session.analysis, runs, mid):
            hi = (mid, run)
        else:
            lo = (mid, run)
    value, omega_bar = _crossing(runs, lo[0], hi[0], session.analysis)
    if not omega_bar > 0:
        raise CannotFinish(f"{label}: the runs at the ultimate {name} = {value:.4g} {unit} show "
                           "no oscillation frequency; the output may be too coarse or noisy "
                           "to read: see the runs in the log")
    session.note(f"{label}: ultimate {name} = {value:.4g} {unit}, oscillating at "
                 f"{omega_bar:.4g} rad/s")
    return Ultimate(value, omega_bar, (lo[0], hi[0]), [r for _, r in runs], backed_off)


# -- the three steps ----------------------------------------------------------------------


def integrator_time(session: Session, st: TuningSettings, kp0: float) -> tuple[Ultimate, float]:
    """Step 1 (Section 3.1, Table 1): lower Ti at Kp = Kp_bar until the output oscillates
    permanently; Ti = 10 / max(omega_gc_bar, omega_pi_bar), eq. (3.2)."""
    session.note(f"step 1, integrator time: PI with Kp = {kp0:g}, Ti from {st.ti0:g} s down")
    ult = ultimate_search(
        session, st, 1.0 / st.ti0, st.ti_factor, lambda w: Controller.pi(kp0, 1.0 / w),
        st.x_ref, "step 1", "1/Ti", "rad/s", first_omega=1.0 / st.ti0)
    Ti = 10.0 / max(ult.omega, ult.value)
    session.note(f"step 1: Ti = 10 / max({ult.omega:.4g}, {ult.value:.4g}) = {Ti:.4g} s, eq. (3.2)")
    return ult, Ti


class BandUnreachable(CannotFinish):
    """Step 2 found no gain in the overshoot band: the procedure lowers k and tries again."""


def gain(session: Session, st: TuningSettings, kp0: float, Ti: float,
         omega: float | None) -> GainScan:
    """Step 2 (Section 3.2, Fig. 7): scan Kp up, then down, from Kp_bar; choose on the
    high-gain branch where the interpolated M(Kp) crosses the target (eq. 3.3a)."""
    band_lo, band_hi = st.overshoot_band
    lo_lim, hi_lim = kp0 * st.kp_range[0], kp0 * st.kp_range[1]
    # A step of the tuned-for loop: it settles well within step_duration (a run that does
    # not is repeated longer), so the ultimate oscillation's periods do not set its length.
    duration = st.step_duration
    points: list[tuple[float, Run]] = []
    session.note(f"step 2, gain: PI with Ti = {Ti:.4g} s, Kp from {kp0:g} up, then down")

    def scan(direction: float) -> None:
        kp = kp0 if direction > 0 else kp0 / st.kp_factor
        previous = None
        while lo_lim * (1 - 1e-9) <= kp <= hi_lim * (1 + 1e-9):
            run = _run(session, st, Controller.pi(kp, Ti), st.x_ref, duration, "step 2",
                       settle=True)
            points.append((kp, run))
            r = run.response
            if not r.decays:
                session.note(f"step 2: Kp = {kp:.4g} does not decay ({r.verdict}); stop this way")
                return
            if r.overshoot > band_hi and previous is not None and r.overshoot > previous:
                return
            if direction < 0 and st.kp_scan == "auto" and _u_established(points, st):
                session.note(f"step 2: M(Kp) is known enough at Kp = {kp:.4g}; the scan stops "
                             "(--kp-scan full scans all of Fig. 7)")
                return
            previous = r.overshoot
            kp = kp * st.kp_factor if direction > 0 else kp / st.kp_factor

    scan(+1)
    scan(-1)
    chosen, note = _choose_gain(points, st)
    if chosen is None:
        table = ", ".join(f"{kp:.4g}: {r.response.overshoot:.1f} % {r.response.verdict}"
                          for kp, r in sorted(points, key=lambda p: p[0]))
        raise BandUnreachable(f"step 2: overshoot band [{band_lo:g}, {band_hi:g}] % unreachable "
                              f"on the high-gain branch at Kp_bar = {kp0:.4g} (Kp: M = {table})")
    if note:
        session.note(f"step 2: {note}", WARNING)
    Kp = chosen
    confirm = _run(session, st, Controller.pi(Kp, Ti), st.x_ref, duration, "step 2 (chosen)",
                   settle=True)
    M = confirm.response.overshoot
    if not band_lo <= M <= band_hi:
        session.note(f"step 2: at the interpolated Kp = {Kp:.4g} the measured M is {M:.1f} %, "
                     f"outside [{band_lo:g}, {band_hi:g}] %", WARNING)
        note = "; ".join(filter(None, [note, f"the measured M at the chosen Kp is {M:.1f} %, "
                                             f"outside [{band_lo:g}, {band_hi:g}] %"]))
    zeta = zeta_from_overshoot(M / 100.0)
    phi = phase_margin_deg(zeta)
    session.note(f"step 2: Kp = {Kp:.4g} with M = {M:.1f} %: zeta = {zeta:.3f}, phi_m = "
                 f"{phi:.1f} deg (the paper's estimate, eqs. 3.4-3.5)")
    return GainScan(Kp, M, zeta, phi, points, confirm, note)


def _candidate(run: Run) -> bool:
    r = run.response
    return r.decays and r.settling_time_5 is not None


def _u_established(points: list[tuple[float, Run]], st: TuningSettings) -> bool:
    """Whether the scan down can stop: the target is bracketed on the rising branch and the
    scan has gone below the band, or M has passed its minimum and risen again (nothing
    lower can be chosen, and the band may lie out of reach on the high-gain branch)."""
    cands = sorted((kp, run.response.overshoot) for kp, run in points if _candidate(run))
    if len(cands) < 2:
        return False
    ms = [m for _, m in cands]
    i_min = min(range(len(ms)), key=ms.__getitem__)
    risen = i_min > 0 and ms[0] > ms[i_min] + 0.5 * (st.overshoot_band[1] -
                                                       st.overshoot_band[0])
    below = ms[0] < st.overshoot_band[0]
    bracketed = _bracket(cands[i_min:], st.overshoot_target) is not None
    return risen or (below and bracketed)


def _bracket(branch: list[tuple[float, float]], target: float) -> float | None:
    """The Kp where M, interpolated along a rising branch, reaches the target."""
    for (k1, m1), (k2, m2) in zip(branch, branch[1:], strict=False):
        if m1 <= target <= m2 and m2 > m1:
            return k1 + (target - m1) / (m2 - m1) * (k2 - k1)
    return None


def _choose_gain(points: list[tuple[float, Run]],
                 st: TuningSettings) -> tuple[float | None, str | None]:
    """The Kp on the high-gain branch of M(Kp) where the interpolated M is the target, and
    a note where the choice is marginal (None: none in the band)."""
    cands = sorted((kp, run.response.overshoot) for kp, run in points if _candidate(run))
    if not cands:
        return None, None
    scanned = sorted(kp for kp, _ in points)
    i_min = min(range(len(cands)), key=lambda i: cands[i][1])
    branch = cands[i_min:]
    target = st.overshoot_target
    chosen = _bracket(branch, target)
    note = None
    if chosen is None:
        inside = [(abs(m - target), k, m) for k, m in branch
                  if st.overshoot_band[0] <= m <= st.overshoot_band[1]]
        if not inside:
            return None, None
        _, chosen, m = min(inside)
        note = (f"M never crosses {target:g} % on the high-gain branch; Kp = {chosen:.4g} is the "
                f"scanned gain nearest to it (M = {m:.1f} %)")
    if chosen <= scanned[0] * (1 + 1e-9) or chosen >= scanned[-1] * (1 - 1e-9) or \
            i_min == 0 and chosen <= cands[1][0]:
        edge = "lowest" if chosen <= scanned[0] * (1 + 1e-9) or i_min == 0 else "highest"
        note = "; ".join(filter(None, [note, f"the chosen Kp = {chosen:.4g} lies at the {edge} "
                                             "gain of the scan: the band may lie beyond it"]))
    return chosen, note


def _gain_unit(session: Session) -> str:
    """The unit of a P gain on this plant, input per output (V/m where it declares none)."""
    units = session.setup.units
    return f"{units.get('input', 'V')}/{units.get('output', 'm')}"


def lead(Kp: float, Ti: float, st: TuningSettings) -> Controller:
    """Step 3 (Section 3.3): alpha = 0.1, omega_max = 10**1.5 / Ti (eq. 3.7), K_L = 1.

    By eq. (3.7) tau = 1 / (sqrt(alpha) omega_max) = Ti / 10 for the defaults, hence
    L(s) = (Ti s / 10 + 1) / (Ti s / 100 + 1), as the paper's worked eq. (4.2). Its eq.
    (3.8) prints 10**1.5/Ti and 10**0.5/Ti as the coefficients of s, which has the wrong
    dimension (and the pole below the zero, a lag): a misprint.
    """
    omega_max = 10.0**st.lead_decades / Ti
    tau = 1.0 / (math.sqrt(st.alpha) * omega_max)
    return Controller.pi_lead(Kp, Ti, tau, st.alpha, st.K_L)


PID_FILTER_NYQUIST = 0.4
"""The PID's Butterworth may sit at most at this fraction of the loop's Nyquist frequency
(the paper's 1 kHz at 10 kHz is 0.2 of it); beyond, it moves down to it."""


def ziegler_nichols(session: Session, st: TuningSettings, kp0: float,
                    omega: float | None) -> tuple[Ultimate, Controller]:
    """The baseline (Section 4): raise a P gain to the ultimate Ku, read Tu; PID with
    Kp = 0.6 Ku, Ti = 0.5 Tu, Td = 0.125 Tu and a Butterworth F(s), eq. (4.3). No
    anti-windup, as in the paper: the derivative kick saturates the amplifier."""
    session.note(f"Ziegler-Nichols: P control from Kp = {kp0:g} up")
    unit = _gain_unit(session)
    ult = ultimate_search(session, st, kp0, st.zn_factor, Controller.p, st.zn_step,
                          "Ziegler-Nichols", "Kp", unit, first_omega=omega)
    Tu = 2 * math.pi / ult.omega
    filter_hz = st.pid_filter_hz
    dt = ult.runs[-1].trace.dt
    if filter_hz > PID_FILTER_NYQUIST * 0.5 / dt:  # a coarser loop (--dt) than the paper's
        filter_hz = PID_FILTER_NYQUIST * 0.5 / dt
        session.note(f"Ziegler-Nichols: the {st.pid_filter_hz:g} Hz filter lies too close to "
                     f"the Nyquist frequency of the {dt:g} s loop; F(s) at {filter_hz:g} Hz",
                     WARNING)
    pid = Controller.pid(0.6 * ult.value, 0.5 * Tu, 0.125 * Tu, st.pid_filter_order,
                         filter_hz)
    session.note(f"Ziegler-Nichols: Ku = {ult.value:.4g} {unit}, Tu = {Tu:.4g} s: "
                 f"{pid.equation()}")
    return ult, pid


def compare(session: Session, st: TuningSettings, pi: Controller, pi_lead: Controller,
            pid: Controller | None) -> list[tuple[str, Run]]:
    """Section 4: PI against PI-Lead at each step (Fig. 8) and under the disturbance (Fig. 9),
    PI-Lead against ZN-PID (Fig. 10)."""
    out: list[tuple[str, Run]] = []
    session.note("comparison: PI against PI-Lead, then ZN-PID")
    for x in st.compare_steps:
        for name, c in (("PI", pi), ("PI-Lead", pi_lead)):
            out.append((name, _once(session, c, x, st.step_duration, "comparison")))
    setup = session.setup
    force = st.disturbance_force
    if force is None and setup.weight is not None:
        force = -0.5 * setup.weight
    if force:
        start = _press_time(session, st, out)
        press = Pulse(start, st.disturbance_hold, st.disturbance_ramp, force)
        recovery = st.disturbance_duration - (st.disturbance_start + 2 * st.disturbance_ramp
                                              + st.disturbance_hold)
        duration = round(press.end + recovery, 4)
        for name, c in (("PI", pi), ("PI-Lead", pi_lead)):
            out.append((name, _once(session, c, st.compare_x_ref, duration, "disturbance",
                                    press)))
    elif setup.disturbance is None:
        session.note(f"comparison: no disturbance run: {setup.name} has no disturbance input "
                     "(name it with --disturbance NAME; disturbance in a matrix)", WARNING)
    else:
        session.note(f"comparison: no disturbance run: {setup.name} does not say what the "
                     f"moving part weighs, and the press of Fig. 9 is half of it: give the "
                     f"force on {setup.disturbance!r} (--disturbance-force N; "
                     "settings.disturbance_force in a matrix)", WARNING)
    if pid is not None:
        if st.compare_x_ref not in st.compare_steps:
            out.append(("PI-Lead", _once(session, pi_lead, st.compare_x_ref, st.step_duration,
                                         "comparison")))
        out.append(("PID", _once(session, pid, st.compare_x_ref, st.step_duration, "comparison")))
    return out


PRESS_MARGIN = 0.2
"""The press comes at least this long (s) after both step responses have settled in the
2 % band, as the paper's engineer waits before pressing the cartridge down."""


def _press_time(session: Session, st: TuningSettings, steps: list[tuple[str, Run]]) -> float:
    """When to press: ``disturbance_start``, or later where the responses at that reference
    settle later (both controllers are pressed at the same time, for a fair comparison)."""
    settled = [r.experiment.step_time + r.response.settling_time_2 for _, r in steps
               if r.experiment.x_ref == st.compare_x_ref
               and r.response.settling_time_2 is not None]
    unsettled = [n for n, r in steps if r.experiment.x_ref == st.compare_x_ref
                 and r.response.settling_time_2 is None]
    if unsettled:
        session.note(f"comparison: {', '.join(unsettled)} did not settle in the 2 % band at "
                     f"{st.compare_x_ref:g} {session.setup.units.get('output', 'm')}; the press "
                     f"comes at {st.disturbance_start:g} s",
                     WARNING)
        return st.disturbance_start
    start = max([st.disturbance_start] + [math.ceil(10 * (t + PRESS_MARGIN)) / 10
                                           for t in settled])
    if start > st.disturbance_start:
        session.note(f"comparison: the responses settle late; the press comes at {start:g} s")
    return start


def _once(session: Session, c: Controller, x_ref: float, duration: float, step: str,
          disturbance: Pulse | None = None) -> Run:
    setup = session.setup
    return session.run(Experiment(c, x_ref, duration, x0=setup.x0, u_ff=setup.u_ff,
                                  disturbance=disturbance, step=step))


def loop_gain(session: Session, st: TuningSettings) -> LoopGain:
    """Section 2's loop gain k = Kp_bar, from which steps 1 and 2 and the ZN search start.

    Given (``kp0``, or the plant's own where ``kp0`` is None), or found: P control from
    the gain at which the whole step error asks for ``k_start`` of the input's range, raised
    by ``k_factor`` a run (lowered where the first run already overshoots past the target
    or does not decay: a plant's gain can be anything) until the P step's overshoot
    reaches ``k_overshoot``, then interpolated there in log k, as step 2 does in Kp. The
    overshoot is read past the response's own final value: friction stops a P loop short
    of the reference, and its damping shows in how far it overshoots where it stops.
    """
    setup = session.setup
    given = _given_gain(setup, st)
    if given is not None:
        return LoopGain(float(given), "given")
    _check_range(session, st)
    assert setup.u_range is not None
    span = setup.u_range[1] - setup.u_range[0]
    step = abs(st.x_ref - setup.x0)
    k = st.k_start * span / step
    target = st.k_overshoot
    session.note(f"loop gain k (Section 2): P control from k = {k:.4g} (the step error asks for "
                 f"{100 * st.k_start:g} % of the input's range) until the overshoot is "
                 f"{target:g} %")
    points: list[tuple[float, Run]] = []

    def trial(k: float) -> Run:
        if len(points) >= st.max_runs:
            raise CannotFinish(f"loop gain k: no P gain with an overshoot of {target:g} % in "
                               f"{len(points)} runs (last k = {k:.4g}); give --kp0 K")
        run = _run(session, st, Controller.p(k), st.x_ref, st.step_duration, "loop gain",
                   settle=True)
        points.append((k, run))
        return run

    def below(run: Run) -> bool:
        return run.response.decays and run.response.overshoot_final < target

    run = trial(k)
    if below(run):
        while below(run):
            k *= st.k_factor
            run = trial(k)
        lo, hi = points[-2], points[-1]
    else:
        while not below(run):
            k /= st.k_factor
            run = trial(k)
        lo, hi = points[-1], points[-2]
    # A run past the target that does not decay gives no M to interpolate towards: halve
    # the bracket (in log k) until its upper end decays.
    while not hi[1].response.decays and hi[0] / lo[0] > 1 + st.refine:
        mid = math.sqrt(lo[0] * hi[0])
        run = trial(mid)
        if below(run):
            lo = (mid, run)
        else:
            hi = (mid, run)
    (k1, r1), (k2, r2) = lo, hi
    m1, m2 = r1.response.overshoot_final, r2.response.overshoot_final
    if r2.response.decays and m2 > m1:
        f = (target - m1) / (m2 - m1)
        k = math.exp(math.log(k1) + f * (math.log(k2) - math.log(k1)))
    else:
        k = k1
    unit = _gain_unit(session)
    session.note(f"loop gain k: P overshoot {m1:.1f} % at {k1:.4g}, {m2:.1f} % at {k2:.4g} "
                 f"{unit}: k = Kp_bar = {k:.4g} {unit}")
    return LoopGain(k, "found", [r for _, r in points])


def pilead(session: Session, st: TuningSettings, result: TuningResult, kp0: float) -> None:
    """Steps 1-3; where step 2 finds the band unreachable, k is lowered and steps 1 and 2
    are redone (``k_retries`` times at most), as an engineer would."""
    k = kp0
    for attempt in range(st.k_retries + 1):
        result.ti_search, result.Ti = integrator_time(session, st, k)
        try:
            result.gain = gain(session, st, k, result.Ti, result.ti_search.omega)
            break
        except BandUnreachable as exc:
            if attempt == st.k_retries:
                raise BandUnreachable(f"{exc}; still so after lowering k {attempt} times to "
                                      f"{k:.4g} {_gain_unit(session)}: give a lower --kp0 or "
                                      "a wider --kp-range") from None
            k /= st.k_backoff
            session.note(f"{exc}: lowering the loop gain k to {k:.4g} {_gain_unit(session)} and "
                         "redoing steps 1 and 2 (a loop with more phase margin at k reaches the "
                         "band)", WARNING)
    if result.loop_gain is not None and k != result.loop_gain.value:
        result.loop_gain = dataclasses.replace(result.loop_gain, value=k)
    result.pi = Controller.pi(result.gain.Kp, result.Ti)
    result.pi_lead = lead(result.gain.Kp, result.Ti, st)
    session.note(f"step 3, Lead: {result.pi_lead.equation()}")


def _part(session: Session, result: TuningResult, name: str, fn: Callable[[], Any]) -> bool:
    """Run one part; a part that cannot conclude is recorded, and the others go on. A plant
    that failed (the FMU, not the method) stops them all."""
    result.parts[name] = False
    try:
        fn()
    except PlantFailed:
        raise
    except CannotFinish as exc:
        result.errors[name] = str(exc)
        # INFO: the error that ends the procedure names it; the log keeps it in its place.
        session.note(f"{name} did not finish: {exc}", logging.INFO)
        return False
    result.parts[name] = True
    session.part_finished(name)
    return True


def tune(session: Session, st: TuningSettings, zn: bool = True,
         result: TuningResult | None = None) -> TuningResult:
    """The whole procedure: the loop gain k, steps 1-3, the ZN baseline and the
    comparison. ``result`` is filled step by step, so that a procedure that stops leaves
    what it found. The PI-Lead steps and the ZN baseline are independent: where one cannot
    conclude, the other still runs, and the comparison takes what they gave; the procedure
    then ends with CannotFinish naming the parts that did not finish."""
    check(session, st)
    result = result if result is not None else TuningResult(st)
    result.loop_gain = loop_gain(session, st)
    kp0 = result.loop_gain.value
    _part(session, result, "pilead", lambda: pilead(session, st, result, kp0))
    if zn:
        omega = result.ti_search.omega if result.ti_search else None
        if omega is not None and not omega > 0:
            omega = None

        def zn_part() -> None:
            result.zn, result.pid = ziegler_nichols(session, st, kp0, omega)

        _part(session, result, "zn", zn_part)
    if result.pi_lead is not None or result.pid is not None:
        _part(session, result, "comparison", lambda: _compare_what_is_there(session, st, result))
    else:
        result.parts["comparison"] = False
    _robustness_part(session, st, result)
    _finish(result)
    return result


def _compare_what_is_there(session: Session, st: TuningSettings, result: TuningResult) -> None:
    if result.pi_lead is not None:
        result.evaluation = compare(session, st, result.pi, result.pi_lead, result.pid)
        return
    if "pilead" in result.parts:  # it ran (tune) and did not finish
        session.note("comparison: the ZN-PID alone (the PI-Lead steps did not finish)", WARNING)
    result.evaluation = [("PID", _once(session, result.pid, st.compare_x_ref,
                                       st.step_duration, "comparison"))]


def _finish(result: TuningResult) -> None:
    failed = [p for p in PARTS if p in result.parts and not result.parts[p]]
    if failed:
        why = "; ".join(result.errors.get(p, f"{p}: not run") for p in failed)
        raise CannotFinish(f"{', '.join(failed)} did not finish: {why}")


def zn_only(session: Session, st: TuningSettings,
            result: TuningResult | None = None) -> TuningResult:
    """The baseline alone (``pilead-fmi zn``), with its step response."""
    check(session, st, press=False)
    result = result if result is not None else TuningResult(st)
    result.loop_gain = loop_gain(session, st)

    def zn_part() -> None:
        result.zn, result.pid = ziegler_nichols(session, st, result.loop_gain.value, None)

    if _part(session, result, "zn", zn_part):
        _part(session, result, "comparison", lambda: _compare_what_is_there(session, st, result))
    else:
        result.parts["comparison"] = False
    _robustness_part(session, st, result)
    _finish(result)
    return result


def check(session: Session, st: TuningSettings, press: bool = True) -> None:
    """What the settings ask of this plant, before its first experiment: every reference
    position inside the travel, the press of Fig. 9 where there is an input for it
    (``press``), the drive's range where the loop gain k is to be found."""
    _check_steps(session, st)
    if press:
        _check_press(session, st)
    _check_range(session, st)


def _given_gain(setup: PlantSetup, st: TuningSettings) -> float | None:
    """The loop gain k as given (kp0, else the built-in plant's own), None where it is to
    be found ("auto", or a plant that has none)."""
    if st.kp0 == "auto":
        return None
    return st.kp0 if st.kp0 is not None else setup.kp0


def _check_range(session: Session, st: TuningSettings) -> None:
    setup = session.setup
    if _given_gain(setup, st) is None and setup.u_range is None:
        raise InputError(f"{setup.name} declares no range for its input, which finding the "
                         "loop gain k needs: give the drive's limits LO, HI (or give kp0)",
                         "u_range")


def _check_press(session: Session, st: TuningSettings) -> None:
    if st.disturbance_force is not None and session.setup.disturbance is None:
        raise InputError(f"{session.setup.name} has no disturbance input for the press of "
                         "Fig. 9: name it (disturbance), or leave the force out",
                         "disturbance_force")


def _check_steps(session: Session, st: TuningSettings) -> None:
    setup, x0 = session.setup, session.setup.x0
    lo, hi = setup.travel or (setup.envelope.y_min, setup.envelope.y_max)
    unit = setup.units.get("output", "m")
    for name, x in (("x_ref", st.x_ref), ("zn_x_ref", st.zn_step),
                    *(("compare_steps", x) for x in st.compare_steps),
                    ("compare_x_ref", st.compare_x_ref)):
        if not lo < x < hi or x == x0:
            raise InputError(f"the reference position {x:g} {unit} lies outside the travel "
                             f"[{lo:.4g}, {hi:.4g}] {unit} or at the rest position {x0:g} "
                             f"{unit}: choose a position inside it (--travel MIN,MAX sets it)",
                             name)


# -- the robustness of the final loops ------------------------------------------------------


def _robustness_part(session: Session, st: TuningSettings, result: TuningResult) -> None:
    if rb.MODES[st.robustness] is None:
        return
    if result.pi is None and result.pid is None:
        result.parts["robustness"] = False
        return
    _part(session, result, "robustness", lambda: robustness(session, st, result))


def robustness(session: Session, st: TuningSettings, result: TuningResult) -> None:
    """The margins of every final loop (PI, PI-Lead, ZN-PID), measured one after another
    (:func:`loop_robustness`) into ``result.robustness``; a loop that cannot be measured is
    reported and the others still are (then CannotFinish names it).

    Parameters
    ----------
    session : the session.
    st : the procedure's settings; ``st.robustness`` picks the design.
    result : the procedure's result so far: its controllers and comparison runs.
    """
    settings = rb.MODES[st.robustness]
    assert settings is not None
    failed = []
    for name, c in (("PI", result.pi), ("PI-Lead", result.pi_lead), ("PID", result.pid)):
        if c is None:
            continue
        steps = [r for n, r in result.evaluation if n == name]
        try:
            result.robustness[name] = loop_robustness(session, st, settings, name, c, steps)
        except PlantFailed:
            raise
        except CannotFinish as exc:
            failed.append(f"{name}: {exc}")
            session.note(f"robustness of {name}: {exc}", logging.ERROR)
    if failed:
        raise CannotFinish("; ".join(failed))


def loop_robustness(session: Session, st: TuningSettings, settings: rb.RobustnessSettings,
                    name: str, controller: Controller, steps: Sequence[Run] = ()) -> Robustness:
    """Measure one loop's margins: its step to ``compare_x_ref`` (taken from ``steps`` where
    the comparison ran it), then the same step with a multisine added to u once it has
    settled; the amplitude halved where the run leaves the envelope or saturates the input.

    The design reads the step response: omega_c from the shortest rise time among the
    loop's step responses, the transient from its 2 % settling time, the rest input u0 and
    the controller's own noise from its final part.

    Parameters
    ----------
    session : the session the experiments run through (and are recorded by).
    st : the procedure's settings (``compare_x_ref``, ``step_duration``).
    settings : the robustness experiment's design (:data:`pilead_fmi.robustness.MODES`).
    name : the loop's name in the result (``PI``, ``PI-Lead``, ``PID``).
    controller : the loop's controller.
    steps : the loop's step responses already run (the comparison's).

    Returns
    -------
    The loop's :class:`Robustness`; CannotFinish where it cannot be measured.
    """
    setup = session.setup
    x_ref = st.compare_x_ref
    plain = [r for r in steps if r.experiment.disturbance is None
             and r.experiment.excitation is None]
    op = next((r for r in plain if r.experiment.x_ref == x_ref), None)
    if op is None:
        op = _once(session, controller, x_ref, st.step_duration, "robustness (step)")
        plain.append(op)
    r = op.response
    settle = r.settling_time_2 if r.settling_time_2 is not None else r.settling_time_5
    if not r.decays or settle is None:
        raise CannotFinish(f"its step to {x_ref:g} m does not settle ({r.verdict}): no "
                           "operating point to excite it at")
    rises = [p.response.rise_time for p in plain if p.response.rise_time]
    omega = rb.crossover_estimate(min(rises) if rises else None, settings)
    dt = op.trace.dt
    start = op.experiment.step_tick(dt) + math.ceil(settle / dt)
    unit = rb.design(omega, dt, start, settings)
    discard = rb.discarded_periods(unit.period, settle / dt, settings)
    u0, sigma_u = rb.rest(op.trace.u, session.analysis.rest_fraction)
    u_range, source = _input_range(session, controller, op)
    amp = rb.amplitude(unit, u0, u_range, sigma_u, settings, source)
    excitation = unit.scaled(amp.value)
    ticks = start + (discard + settings.periods) * unit.period
    w = unit.omegas(dt)
    session.note(f"robustness of {name}: omega_c ~ {omega:.3g} rad/s from the rise time "
                 f"{min(rises):.3g} s; a multisine of {len(w)} tones from {w[0]:.3g} to "
                 f"{w[-1]:.4g} rad/s, period {unit.period * dt:.4g} s, {discard} + "
                 f"{settings.periods} periods from {start * dt:.3g} s; amplitude {amp.why}")
    duration = 0.0
    for attempt in range(settings.max_halvings + 1):
        run = session.run(Experiment(controller, x_ref, ticks * dt, x0=setup.x0, u_ff=setup.u_ff,
                                     step="robustness", excitation=excitation))
        duration += run.trace.n * dt
        why = _unusable(run, excitation, setup.u_range)
        if why is None:
            break
        if attempt == settings.max_halvings:
            raise CannotFinish(f"run {run.index} {why} even at {excitation.amplitude:.3g} V a "
                               f"tone, after halving {attempt} times")
        excitation = excitation.scaled(0.5)
        session.note(f"robustness of {name}: run {run.index} {why}: halving the amplitude to "
                     f"{excitation.amplitude:.3g} V a tone", WARNING)
    why_amp = amp.why if excitation.amplitude == amp.value else \
        f"{excitation.amplitude:.3g} V a tone, halved from {amp.why}"
    m = rb.estimate(run.trace.u, excitation, discard, dt, settings, amplitude_why=why_amp,
                    run_index=run.index)
    v, sd = m.values, m.sd
    left = int(len(m.response.omega) - m.response.used.sum())
    session.note(f"robustness of {name}: " + ", ".join(filter(None, [
        _pm(v.pm_deg, sd["pm_deg"], "pm", "deg"), _pm(v.gm_db, sd["gm_db"], "gm", "dB"),
        _pm(v.ms, sd["ms"], "Ms", ""), _pm(v.delay_margin, sd["delay_margin"], "delay margin", "s"),
        _pm(v.omega_c, sd["omega_c"], "omega_c", "rad/s")]))
        + (f"; {left} points below SNR {settings.min_snr:g} left out" if left else ""))
    if m.distortion > settings.distortion_note:
        session.note(f"robustness of {name}: the plant answers nonlinearly at this amplitude "
                     f"(distortion {100 * m.distortion:.2g} % of |S| around the crossover, as "
                     "friction makes): these are the margins of its best linear approximation at "
                     "this excitation, and they change with its amplitude; the uncertainties "
                     "include the distortion", WARNING)
    return Robustness(m, op, run, duration)


def _pm(value: float | None, sd: float | None, label: str, unit: str) -> str:
    if value is None:
        return f"{label} none in the grid"
    return f"{label} = {value:.4g}" + (f" +- {sd:.2g}" if sd is not None else "") + \
        (f" {unit}" if unit else "")


def _input_range(session: Session, controller: Controller, op: Run
                 ) -> tuple[tuple[float, float], str]:
    """The range the excitation must keep u inside: the plant's input range where known;
    else the effort the session's decaying P and PI step responses already asked of the
    plant (|u - u_ff| at most), which the plant took; else Kp |step| of the loop itself."""
    setup = session.setup
    if setup.u_range is not None:
        return setup.u_range, "the input's range"
    efforts = [float(np.nanmax(np.abs(r.trace.u - r.experiment.u_ff))) for r in session.runs
               if r.experiment.controller.kind in ("P", "PI") and r.experiment.excitation is None
               and r.experiment.disturbance is None and r.response.decays
               and not r.trace.aborted and r.trace.n]
    if efforts:
        e, source = max(efforts), "the effort of the session's P and PI steps"
    else:
        e = controller.Kp * abs(op.experiment.step_size)
        source = "Kp |step| of this loop"
    return (setup.u_ff - e, setup.u_ff + e), source


def _unusable(run: Run, excitation: rb.Multisine, u_range: tuple[float, float] | None
              ) -> str | None:
    """Why a robustness run cannot be read: stopped by the envelope, or its input left the
    plant's range once the excitation began (the loop is then no longer the linear one)."""
    if run.trace.aborted:
        return f"was stopped ({run.trace.aborted})"
    if u_range is not None:
        u = run.trace.u[excitation.start:]
        out = float(np.mean((u < u_range[0]) | (u > u_range[1])))
        if out > 0:
            return f"saturated the input ({100 * out:.2g} % of the excited ticks)"
    return None
