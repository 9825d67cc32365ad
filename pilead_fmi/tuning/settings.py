"""The procedure's settings (TuningSettings) and their checks."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from typing import Any

from ..analysis import AnalysisSettings
from ..checks import Check, check_all, number
from ..loop import MAX_EXPERIMENT_SECONDS
from ..vocabulary import BASELINE_METHODS, KP_SCANS, ROBUSTNESS_MODES, KpScan, RobustnessMode

WARNING = logging.WARNING


MAX_TI = 1000.0
"""The largest first integrator time, s: a PI whose integrator acts over hours is a P."""

MAX_FORCE = 1e12
"""The largest press, in the disturbance input's unit: a MN even in uN."""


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
    k_saturation : float
        A P run of the search for k that commands u beyond the drive's declared range for
        more than this fraction of its ticks overshoots as the drive lets it, not as the
        loop would: it is repeated on half the step. 2 %: the few ticks of a step's first
        kick do not count.
    k_step_halvings : int
        The search for k halves the tuning step at most this many times (a sixteenth of it).
    k_linearity : float
        Once k is found, the same P loop on half the step: where the full step's rise time
        exceeds the half step's by more than this fraction, the drive limits the step
        (clipping inside its declared range, or slewing) and the search is redone on the
        half step. 10 %: a linear loop's rise time does not depend on the step, noise moves
        it by a few percent, friction makes the smaller step the slower one.
    k_ultimate_ratio : float
        A sustained oscillation above a decaying run ends the search for k (the P loop's
        ultimate gain lies between them); k is then that gain divided by this. 3: a gain
        margin of 9.5 dB, about where the paper's k = 300 lies on its actuator (Ku 1290).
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
    baselines : tuple of str
        The tuning methods run beside the paper's (:mod:`pilead_fmi.tuning.methods`): any of
        ``zn``, ``relay``, ``simc``, ``amigo``, ``fr``, a method's own name (``relay-tl``),
        or ``all``. Default ``zn``, the paper's baseline.
    relay : {"on", "off"}
        ``on`` (default): where the input's range is known, a short relay experiment at the
        start of the session seeds the searches (:mod:`pilead_fmi.tuning.seed`): the first
        1/Ti of step 1 and the first gain of the ZN search near their ultimate points; the
        procedure decides as before. ``off`` keeps the searches' fixed starts.
    relay_pm_deg, fr_pm_deg : float
        The phase margin the relay's PI and the frequency-response autotuner's PI are
        designed for, deg (45: Astrom and Hagglund's usual specification; 60: MATLAB's
        default).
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
    k_saturation: float = 0.02
    k_step_halvings: int = 4
    k_linearity: float = 0.1
    k_ultimate_ratio: float = 3.0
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
    baselines: tuple[str, ...] = ("zn",)
    relay: str = "on"
    relay_pm_deg: float = 45.0
    fr_pm_deg: float = 60.0
    seed: int = 0
    analysis: AnalysisSettings = AnalysisSettings()

    def __post_init__(self) -> None:
        # Each problem names its field; the command line and a matrix spell it their way.
        check_all(self, _CHECKS)

    @property
    def methods(self) -> tuple[str, ...]:
        """The methods ``baselines`` names, in the bench's order, each once."""
        chosen = set()
        for b in self.baselines:
            if b == "all":
                chosen.update(m for ms in BASELINE_METHODS.values() for m in ms)
            else:
                chosen.update(BASELINE_METHODS.get(b, (b,)))  # type: ignore[call-overload]
        return tuple(m for ms in BASELINE_METHODS.values() for m in ms if m in chosen)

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


def _numbers(size: int | None) -> Callable[[Any, Any], bool]:
    """Two finite numbers (``size`` 2), or one or more (None)."""
    return lambda v, _: (isinstance(v, tuple | list) and (len(v) == size if size else bool(v))
                         and all(number(x) and not isinstance(x, bool) for x in v))


def _positive(v: Any, _: Any) -> bool:
    return number(v) and v > 0


def _at_most(top: float) -> Callable[[Any, Any], bool]:
    return lambda v, _: v <= top


def _at_least(low: float) -> Callable[[Any, Any], bool]:
    return lambda v, _: v >= low


def _between(low: float, high: float) -> Callable[[Any, Any], bool]:
    return lambda v, _: number(v) and low <= v <= high


def _whole(low: int) -> Callable[[Any, Any], bool]:
    return lambda v, _: not isinstance(v, bool) and isinstance(v, int) and v >= low


def _reference(v: Any, _: Any) -> bool:
    return v is None or number(v)


def _inside(low: float, high: float, closed_high: bool = False) -> Callable[[Any, Any], bool]:
    """In (low, high), or (low, high] with ``closed_high``."""
    return lambda v, _: number(v) and low < v and (v <= high if closed_high else v < high)


def _among(words: tuple[str, ...]) -> Callable[[Any, Any], bool]:
    return lambda v, _: v in words


def _factor(v: Any, _: Any) -> bool:
    return number(v) and 1 < v <= 100


def _kp_range(v: tuple[float, float], _: Any) -> bool:
    lo, hi = v
    return 0 < lo <= 1 <= hi and lo < hi


def _press_fits(v: float, s: TuningSettings) -> bool:
    return s.disturbance_start + 2 * s.disturbance_ramp + s.disturbance_hold < v


_BASELINE_NAMES = tuple(dict.fromkeys(("all", *BASELINE_METHODS,
                                       *(m for ms in BASELINE_METHODS.values() for m in ms))))
"""What ``baselines`` may name: all, a family of methods, or one method."""

_POSITIVE = "must be a positive number (got {v!r})"
_WHOLE = "must be a whole number of at least {low} (got {{v!r}})"
_AT_MOST = "must be at most {top:g}{unit} (got {{v:g}})"
_AT_LEAST = "must be at least {low:g}{unit}: {why} (got {{v:g}})"
_SECONDS = "must be a time from 0 to 600 s (got {v!r})"
_FACTOR = "must be greater than 1 and at most 100 (got {v!r})"
_REFERENCE = "must be a reference position, a finite number (got {v!r})"

MAX_FILTER_HZ = 5e5
"""The highest cutoff of F(s) (eq. 4.3), Hz: the Nyquist frequency of the shortest tick."""

_FLOORS: tuple[tuple[str, float, str, str], ...] = (
    ("ti0", 1e-5, " s", "an integrator time under ten of the shortest ticks (1e-06 s) is no "
     "integrator the loop can run; the paper starts from 0.1 s"),
    ("refine", 1e-4, "", "no run reads its growth per cycle finer through the noise; a finer "
     "refinement only spends max_runs (default 0.01)"),
    ("periods", 2.0, " periods", "the growth per cycle is fitted on the later half of a run, "
     "which needs two periods at least (default 10)"),
    ("coarse_periods", 2.0, " periods", "a run must show a cycle after the step's first "
     "swing to tell decaying from not (default 6)"),
    ("min_duration", 0.01, " s", "a run shorter than 10 ms holds no step response of a motion "
     "axis (the paper's rises in about 20 ms)"),
    ("max_duration", 0.01, " s", "a run shorter than 10 ms holds no step response of a motion "
     "axis (the paper's rises in about 20 ms)"),
    ("step_duration", 0.01, " s", "a step run shorter than 10 ms cannot settle"),
    ("disturbance_hold", 0.001, " s", "a press held under 1 ms is a knock, not the press of "
     "Fig. 9"),
    ("disturbance_duration", 0.01, " s", "a run shorter than 10 ms holds no press"),
    ("pid_filter_hz", 1.0, " Hz", "F(s) of eq. (4.3) filters the noise above the loop's "
     "bandwidth; below 1 Hz it filters the loop itself"),
)
"""(field, lowest, unit, why): the physical floor of each positive setting, checked after it
is known to be a positive number."""

_CHECKS: tuple[Check, ...] = (
    # The shapes first: the rules below read the elements.
    Check("relay", lambda v, s: v in ("on", "off"), "must be on or off (got {v!r})"),
    Check("kp_range", _numbers(2), "must be two finite numbers (got {v!r})"),
    Check("overshoot_band", _numbers(2), "must be two finite numbers (got {v!r})"),
    Check("compare_steps", _numbers(None), "must be one or more finite numbers (got {v!r})"),
    *(Check(name, _positive, _POSITIVE)
      for name in ("ti0", "refine", "periods", "coarse_periods", "min_duration", "max_duration",
                   "step_duration", "pid_filter_hz", "disturbance_hold",
                   "disturbance_duration")),
    # Bounds to what the loop can run: a run's ticks are allocated before it starts.
    *(Check(name, _at_most(top), _AT_MOST.format(top=top, unit=unit))
      for name, top, unit in (("ti0", MAX_TI, " s"),
                              ("max_duration", MAX_EXPERIMENT_SECONDS, " s"),
                              ("step_duration", MAX_EXPERIMENT_SECONDS, " s"),
                              ("disturbance_duration", MAX_EXPERIMENT_SECONDS, " s"),
                              ("periods", 1000.0, " periods"), ("refine", 0.5, ""))),
    # The physical floor of each: a positive 1e-300 is as absurd as a negative.
    *(Check(name, _at_least(low), _AT_LEAST.format(low=low, unit=unit, why=why))
      for name, low, unit, why in _FLOORS),
    *(Check(name, _between(0.0, MAX_EXPERIMENT_SECONDS), _SECONDS)
      for name in ("disturbance_start", "disturbance_ramp")),
    Check("coarse_periods", _at_most(1000.0), _AT_MOST.format(top=1000.0, unit=" periods")),
    Check("pid_filter_hz", _at_most(MAX_FILTER_HZ), "must be at most 500000 Hz, the Nyquist "
          "frequency of the shortest tick (1e-06 s): a cutoff above it filters nothing "
          "(got {v:g})"),
    *(Check(name, _whole(low), _WHOLE.format(low=low))
      for name, low in (("max_runs", 1), ("backoffs", 0), ("k_retries", 0),
                        ("k_step_halvings", 0), ("pid_filter_order", 1), ("seed", 0))),
    Check("k_saturation", _inside(0, 1, closed_high=True), "must lie in (0, 1] (got {v})"),
    Check("k_linearity", _inside(0, 10, closed_high=True), "must lie in (0, 10] (got {v})"),
    Check("k_ultimate_ratio", _inside(1, 100, closed_high=True),
          "must lie in (1, 100] (got {v})"),
    *(Check(name, _reference, _REFERENCE) for name in ("x_ref", "zn_x_ref", "compare_x_ref")),
    Check("compare_steps", _reference, _REFERENCE, each=True),
    Check("kp0", lambda v, _: v is None or v == "auto" or _positive(v, _),
          "must be a positive number or auto (got {v!r})"),
    Check("k_overshoot", _inside(0, 100), "must lie in (0, 100) % (got {v})"),
    Check("k_start", _inside(0, 1, closed_high=True), "must lie in (0, 1] (got {v})"),
    Check("kp_scan", _among(KP_SCANS), "must be auto or full (got {v!r})"),
    Check("robustness", _among(ROBUSTNESS_MODES),
          "must be one of " + ", ".join(ROBUSTNESS_MODES) + " (got {v!r})"),
    *(Check(name, _factor, _FACTOR)
      for name in ("ti_factor", "kp_factor", "zn_factor", "k_factor", "k_backoff")),
    Check("kp_range", _kp_range,
          "{v[0]:g} to {v[1]:g} is empty or does not contain 1: step 2 scans Kp_bar times LO "
          "to HI, with 0 < LO <= 1 <= HI, e.g. 0.1 to 10"),
    Check("overshoot_band", lambda v, _: 0 < v[0] < v[1] < 100,
          "must be LO < HI in (0, 100) % (got {v[0]:g}, {v[1]:g})"),
    Check("overshoot_target",
          lambda v, s: number(v) and s.overshoot_band[0] <= v <= s.overshoot_band[1],
          "must lie inside the overshoot band {s.overshoot_band[0]:g} to "
          "{s.overshoot_band[1]:g} %"),
    Check("alpha", _inside(0, 1), "must lie in (0, 1) (got {v})"),
    # The Lead's zero at 1/Ti x 10^(D - 0.5): above the integrator's, below the loop's rate.
    Check("lead_decades", _inside(0, 4, closed_high=True),
          "must lie in (0, 4] decades above 1/Ti (got {v})"),
    Check("min_duration", lambda v, s: v <= s.max_duration,
          "must not exceed max_duration ({s.max_duration:g} s)"),
    Check("disturbance_force", lambda v, _: v is None or number(v),
          "must be a finite number (got {v})"),
    # A force of 1e308 overflows the plant's arithmetic; past MAX_FORCE it is no press an
    # axis meets, and a whole tune ran before its press said so.
    Check("disturbance_force", lambda v, _: v is None or abs(v) <= MAX_FORCE,
          f"must be at most {MAX_FORCE:g} in magnitude, in the disturbance input's unit "
          "(got {v:g})"),
    Check("disturbance_duration", _press_fits,
          "must leave room for the press: disturbance_start + 2 disturbance_ramp + "
          "disturbance_hold is not less"),
    Check("baselines", lambda v, _: isinstance(v, tuple | list)
          and all(isinstance(b, str) for b in v), "must be a list of method names (got {v!r})"),
    Check("baselines", lambda v, _: v in _BASELINE_NAMES,
          "unknown method {v!r}: use all or any of " + ", ".join(_BASELINE_NAMES[1:]),
          each=True),
    *(Check(name, _inside(0, 76), "must lie in (0, 76) deg, what a PI can give an "
            "integrating plant (got {v!r})") for name in ("relay_pm_deg", "fr_pm_deg")),
)
"""Every check of :class:`TuningSettings`, in the order they are made: the first that fails
names its field. Error messages are part of the interface (the command line prints them)."""


PAPER_COMPARISON = ((5.0, 10.0, 15.0), 10.0, 9.0)
"""The paper's comparison against its tuning step (Section 4): steps of 5, 10 and 15 mm and
Figs. 9-10 at 10 mm, beside a tuning step of 9 mm (as multiples of 1/9 of it)."""


def follow_axis(st: TuningSettings, x0: float) -> TuningSettings:
    """The comparison at the paper's proportions of this tuning step ``x_ref - x0``: where
    a user tunes a rad or mm axis at its own step, the comparison is not run at the paper's
    metres (13 encoder counts of a rotary axis are quantisation noise). Each position is
    rounded to three digits of the step, so that the paper's 9 mm step gives its 5, 10 and
    15 mm exactly."""
    steps, at, of = PAPER_COMPARISON
    s = st.x_ref - x0
    if s == 0 or not math.isfinite(s):
        return st
    digits = 2 - math.floor(math.log10(abs(s)))

    def place(k: float) -> float:
        return round(x0 + s * k / of, digits)

    return dataclasses.replace(st, compare_steps=tuple(place(k) for k in steps),
                               compare_x_ref=place(at))
