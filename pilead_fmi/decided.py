"""When an experiment's reading is decided: the run may end there, before its planned length.

Plant time is what a slow vendor FMU and an engineer at a real axis pay for, and most runs
of the procedure say what they have to say long before their planned end: a step has
settled in its band, an oscillation has died out, the growth per cycle is known to the
precision the search needs, a divergence is clear. An experiment carries a :class:`Stop`
(data, recorded with it); the loop runs it in chunks (:func:`pilead_fmi.loop.simulate`) and
between them asks a :class:`Decider` whether the reading of the trace so far is decided.

The reading is the analysis itself (:func:`pilead_fmi.analysis.analyze`), so a run ends only
when what the analysis reads has stopped changing: the same verdict at two looks a
``confirm`` apart, after a ``min_time`` that keeps the reading honest, with

- ``"oscillation"`` (the searches for an ultimate point): the growth per cycle fitted on
  enough cycles, and known to within ``growth_tolerance`` (relative in log growth, never
  finer than ``growth_floor``: a run far from growth 1 need only say which side it lies on
  and roughly how far, one near it is read finely); or the oscillation died out (no new
  turning point in between);
- ``"settle"`` (step responses): the step settled in the ``band`` (the analysis's 2 % or
  5 % band) and stayed there ``hold`` s, at least ``hold_ratio`` of the settling time;
- ``"press"`` (the disturbance runs): recovered in the 2 % band after the release, held so;
- ``"multisine"`` (the robustness runs): looked at after whole periods of the excitation,
  from ``min_periods`` averaged on (at least 2: the spread across periods is the noise);
  decided when the margins from one period fewer (at two, of the first period alone)
  agree with them within their standard deviation (pm, gm, Ms, delay margin, omega_c).

A run whose reading is never decided runs to its planned length, as before. Everything
here is a pure function of the trace and settings: a replayed log is cut at the very same
tick (:class:`pilead_fmi.runners.LogRunner` asks the same Decider at the same looks).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .analysis import AnalysisSettings, Response, analyze
from .errors import InputError

__all__ = ["KINDS", "NEAR", "Decider", "Stop", "cut", "decider"]

KINDS = ("oscillation", "settle", "press", "multisine")
"""What a run is for, and so what decides its reading (see the module's text)."""


RISE_WAIT = 5.0
"""A run with no turning point is decided no sooner than this many of its rise times after
its step (a first peak comes within a few), where it does not settle in its band (friction
stops a P loop short of it)."""

REST_DRIFT = 0.001
"""A step stopped short of its band is at rest when its output moved less than this
fraction of the step between the two halves of its last hold (friction's stick)."""

QUIET_HALF_PERIODS = 2.0
"""An oscillation has died out only when no turning point came for at least this many of
its own half periods (one whole period), however short the quiet of the expected one."""

OVERSHOOT_AGREES = 0.01
"""Two looks at a settled step agree on its overshoot within this many percentage points."""


NEAR = 0.03
"""|ln g| of a run near growth 1 (growth within 3 % of it): the runs an ultimate point is
read from (:class:`Stop`'s ``near``; the searches' bracket, :mod:`pilead_fmi.tuning.ultimate`)."""


@dataclasses.dataclass(frozen=True)
class Stop:
    """When a run may end before its planned length (see :mod:`pilead_fmi.decided`).

    kind : one of :data:`KINDS`.
    min_time : s after the step before the first look: the shortest honest reading.
    confirm : s between two looks; a reading is decided when two looks agree.
    growth_tolerance, growth_floor : ``"oscillation"``: two looks agree on the growth per
        cycle g when their ln g differ by at most ``growth_tolerance`` x |ln g|, and at most
        ``growth_floor`` (in ln g) near g = 1; and on the frequency within
        ``growth_tolerance`` x |ln g| of it, at most ``omega_tolerance`` (relative) near
        g = 1, where omega_gc_bar and Tu are read.
    near, near_cycles : ``"oscillation"``: a run whose |ln g| is at most ``near`` (growth
        within 3 % of 1: the runs the ultimate point is read from) is decided after
        ``near_cycles`` cycles at the earliest, or once the cycles its growth and frequency
        are fitted on span ``near_ticks`` ticks (None: ``near_cycles`` always, as in logs
        recorded before it). The frequency is the mean period of the fitted turning
        points, each read to the tick: on a loop that oscillates in a few hundred ticks,
        fewer cycles miss by 0.1 % (Tu of a fast P loop), while on one whose period is
        thousands of ticks the first cycles the fit takes already read it within 0.02 %.
    band : ``"settle"``: the settling band that must be reached, 0.02 or 0.05 (the
        analysis's ``settle_bands``).
    hold, hold_ratio : ``"settle"`` and ``"press"``: the output stays in the band at least
        max(``hold``, ``hold_ratio`` x the settling or recovery time) s before the run ends.
    quiet : ``"oscillation"``: an oscillation of too few cycles for a fit has died out when
        no new turning point came for this long, s (a few of its expected periods), and
        for ``QUIET_HALF_PERIODS`` of its own half periods.
    rest : ``"settle"``: a step that stopped short of its band and no longer moves is
        decided too (:meth:`Decider._at_rest`; the loop gain's P steps on friction).
    discard, min_periods, mode : ``"multisine"``: the periods left out as the transient,
        the fewest averaged before the first look, and the robustness design's name
        (:data:`pilead_fmi.robustness.MODES`).
    """

    kind: str
    min_time: float = 0.2
    confirm: float = 0.05
    growth_tolerance: float = 0.1
    growth_floor: float = 0.001
    omega_tolerance: float = 0.0001
    near: float = NEAR
    near_cycles: float = 12.0
    near_ticks: float | None = None
    band: float = 0.02
    hold: float = 0.2
    hold_ratio: float = 0.5
    quiet: float = 0.5
    discard: int = 0
    min_periods: int = 3
    mode: str = "full"
    rest: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InputError(f"must be one of {', '.join(KINDS)} (got {self.kind!r})", "stop")
        for name in ("min_time", "confirm", "growth_tolerance", "growth_floor", "hold",
                     "hold_ratio", "band", "quiet", "discard", "min_periods", "omega_tolerance",
                     "near", "near_cycles"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InputError(f"must be a number of at least 0 (got {v!r})", name)
        v = self.near_ticks
        if v is not None and not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise InputError(f"must be a positive number or None (got {v!r})", "near_ticks")
        if self.confirm <= 0:
            raise InputError(f"must be positive (got {self.confirm!r})", "confirm")

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Stop:
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d})


class Decider:
    """Asks whether a run's reading is decided, look after look (``until`` of
    :func:`pilead_fmi.loop.simulate`). It keeps the previous look's reading: one Decider
    per run, asked at the ticks of :meth:`checks` in order."""

    def __init__(self, stop: Stop, step_time: float, analysis: AnalysisSettings,
                 u_range: tuple[float, float] | None):
        self.stop = stop
        self.step_time = step_time
        self.analysis = analysis
        self.u_range = u_range
        self.previous: Response | None = None
        self.excitation = None
        self.by_cycles: dict[float, Response] = {}  # the first reading at each cycle count
        self.changed = 0.0  # when the last new turning point was seen, s after the step

    def checks(self, n: int, dt: float) -> list[int]:
        """The ticks (before the run's last, ``n``) at which the reading is looked at."""
        if self.stop.kind == "multisine":
            return self._period_ends(n)
        first = int(round((self.step_time + self.stop.min_time) / dt))
        every = max(int(round(self.stop.confirm / dt)), 1)
        return list(range(max(first, 1), n, every))

    def __call__(self, trace: Any) -> bool:
        """Whether the reading of ``trace`` (the run so far) is decided."""
        if self.stop.kind == "multisine":
            return self._margins_agree(trace)
        r = analyze(trace, self.analysis, self.u_range)
        t_end = trace.n * trace.dt - self.step_time
        before, self.previous = self.previous, r
        if before is None or r.cycles != before.cycles:
            self.changed = t_end
            self.by_cycles[r.cycles] = r
        if r.verdict == "aborted":
            return True
        if before is None or r.needs_longer or before.verdict != r.verdict:
            return False
        if self.stop.kind == "oscillation" or not r.decays:
            return self._oscillation(r, t_end, trace.dt)
        if self.stop.kind == "settle":
            settled = r.settling_time_2 if self.stop.band <= self.analysis.settle_bands[0] \
                else r.settling_time_5
            # the overshoot as before (to a hundredth of a point: the low-pass of a longer
            # run moves it by 1e-11, which must not decide)
            agrees = r.cycles == before.cycles and \
                abs(r.overshoot - before.overshoot) <= OVERSHOOT_AGREES
            return agrees and (_held(settled, t_end, self.stop) or (
                settled is None and self.stop.rest and self._at_rest(trace, r, t_end)))
        # press: recovered after the release, and held there
        d = r.disturbance or {}
        p = trace.experiment.disturbance
        rec = d.get("recovery_time")
        return rec is not None and p is not None and \
            _held(rec, t_end + self.step_time - p.end, self.stop)

    def _oscillation(self, r: Response, t_end: float, dt: float) -> bool:
        """The growth per cycle, fitted on enough cycles, agrees with its fit a cycle before
        to the precision the search needs; or, fitted on too few, the oscillation has died
        out (no new turning point for ``quiet`` s; with none at all, the step settled in the
        5 % band and held as a step is, or rose ``RISE_WAIT`` rise times ago: the quiet of an
        oscillation expected at a resonance is no time for the step itself)."""
        s = self.analysis
        if r.cycles >= s.skip_cycles + s.min_fit_cycles and r.growth is not None:
            if _distance(r.growth) <= self.stop.near and r.cycles < self.stop.near_cycles \
                    and not self._fit_spans(r, dt):
                return False  # near growth 1 the frequency is read: more cycles than a fit's
            a = self.by_cycles.get(r.cycles - 1)
            return a is not None and a.verdict == r.verdict and \
                a.cycles >= s.skip_cycles + s.min_fit_cycles and \
                _same_growth(r.growth, a.growth, self.stop) and \
                abs(r.omega_osc - a.omega_osc) <= r.omega_osc * max(
                    self.stop.omega_tolerance, self.stop.growth_tolerance * _distance(r.growth))
        if r.verdict not in ("none", "decaying"):
            return False
        quiet = t_end - self.changed >= max(self.stop.quiet, QUIET_HALF_PERIODS *
                                            self._half_period(r))
        if r.cycles == 0:  # no turning point yet: the step settled, or rose long enough ago
            return _held(r.settling_time_5, t_end, self.stop) or quiet and \
                r.rise_time is not None and t_end >= RISE_WAIT * r.rise_time
        return quiet

    def _fit_spans(self, r: Response, dt: float) -> bool:
        """Whether the cycles the growth and frequency are fitted on (the later
        ``late_fraction`` of those after the ``skip_cycles``, ``min_fit_cycles`` at least:
        :func:`~pilead_fmi.analysis.oscillation`) span the stop's ``near_ticks``."""
        s = self.analysis
        if self.stop.near_ticks is None or not r.omega_osc > 0:
            return False
        fitted = max(s.min_fit_cycles, s.late_fraction * (r.cycles - s.skip_cycles))
        return fitted * 2 * math.pi / (r.omega_osc * dt) >= self.stop.near_ticks

    def _at_rest(self, trace: Any, r: Response, t_end: float) -> bool:
        """A step that stopped short of its band (friction holds a P loop there) and has not
        moved since: over the last max(hold, hold_ratio x t_end) s the means of the two
        halves of the output agree within ``REST_DRIFT`` of the step, no sooner than
        ``RISE_WAIT`` rise times after the step and with no oscillation."""
        if r.cycles or r.rise_time is None or t_end < RISE_WAIT * r.rise_time:
            return False
        window = max(self.stop.hold, self.stop.hold_ratio * t_end)
        if window >= t_end:
            return False
        n = int(round(window / trace.dt))
        y = np.asarray(trace.y_measured[trace.n - n:trace.n], dtype=float)
        step = abs(trace.experiment.x_ref - trace.experiment.x0)
        half = len(y) // 2
        return bool(step > 0 and half and abs(y[half:].mean() - y[:half].mean())
                    <= REST_DRIFT * step)

    def _half_period(self, r: Response) -> float:
        """The run's own half period so far, s: the mean time between its turning points,
        or, before the second, the time from the step to the first peak where the step
        overshoots past the hysteresis (a turning point the cycle count does not show yet);
        0 where there is none. A drive that saturates slews: its loop swings slower than
        the oscillation the search expects, and its quiet is counted in its own periods."""
        if r.cycles > 0 and r.omega_osc > 0:
            return math.pi / r.omega_osc
        if r.peak_time is not None and r.overshoot > 100 * self.analysis.hysteresis_fraction:
            return r.peak_time
        return 0.0

    def _period_ends(self, n: int) -> list[int]:
        ex = self.excitation
        if ex is None:
            return []
        first = ex.start + (self.stop.discard + max(self.stop.min_periods, 2)) * ex.period
        return list(range(first, n, ex.period))

    def _margins_agree(self, trace: Any) -> bool:
        from . import robustness as rb
        from .errors import CannotFinish

        ex, settings = trace.experiment.excitation, rb.MODES.get(self.stop.mode)
        if ex is None or settings is None:
            return False
        periods = (trace.n - ex.start) // ex.period - self.stop.discard
        try:
            now = rb.estimate(trace.u, ex, self.stop.discard, trace.dt, settings, periods)
            if periods - 1 >= 2:
                fewer = rb.estimate(trace.u, ex, self.stop.discard, trace.dt, settings,
                                    periods - 1).values
            else:
                # One period has no spread to read a noise level from: its margins at the
                # points the two periods' reading uses.
                used = now.response.used
                fewer = rb.margins(now.response.omega[used], rb.mean_sensitivity(
                    trace.u, ex, self.stop.discard, 1)[used])
        except CannotFinish:
            return False
        for key in ("pm_deg", "gm_db", "ms", "delay_margin", "omega_c"):
            a, b, sd = getattr(now.values, key), getattr(fewer, key), now.sd.get(key)
            if (a is None) != (b is None):
                return False
            if a is not None and (sd is None or abs(a - b) > sd):
                return False
        return True


def _distance(g: float) -> float:
    """How far a growth per cycle lies from 1, |ln g| (the frequency of a run far from the
    ultimate point is not read there)."""
    return abs(math.log(g)) if g > 0 else math.inf


def _same_growth(g: float | None, g0: float | None, stop: Stop) -> bool:
    if g is None or g0 is None:
        return g is None and g0 is None
    if g <= 0 or g0 <= 0:
        return g == g0
    lg, lg0 = math.log(g), math.log(g0)
    return abs(lg - lg0) <= max(stop.growth_floor, stop.growth_tolerance * abs(lg))


def _held(settled: float | None, t_end: float, stop: Stop) -> bool:
    """Settled at ``settled`` s (after the step or the release), and so since at least
    max(hold, hold_ratio x settled) s by ``t_end``."""
    return settled is not None and t_end - settled >= max(stop.hold, stop.hold_ratio * settled)


def decider(experiment: Any, analysis: AnalysisSettings,
            u_range: tuple[float, float] | None) -> Decider | None:
    """The Decider of an experiment's :class:`Stop` (None where it has none: it runs to its
    end)."""
    if experiment.stop is None:
        return None
    d = Decider(experiment.stop, experiment.step_time, analysis, u_range)
    d.excitation = experiment.excitation
    return d


def cut(trace: Any, experiment: Any, analysis: AnalysisSettings,
        u_range: tuple[float, float] | None, need: int) -> Any | None:
    """A recorded ``trace`` as a live run of ``experiment`` (``need`` ticks planned) would
    have ended: at the first look the Decider calls decided, else its first ``need`` ticks.
    None where the recording ends before either (it ran shorter, and was not stopped)."""
    d = decider(experiment, analysis, u_range)
    if d is not None:
        for k in d.checks(need, trace.dt):
            # the live run looked at tick k only if it ran past k - 1 without an abort
            if k > trace.n or (k == trace.n and trace.aborted):
                break
            if d(trace.truncated(k)):
                return dataclasses.replace(trace.truncated(k), decided=True)
    if trace.n >= need:
        return trace.truncated(need)
    return trace if trace.aborted else None
