"""Figs. 6-10 of the paper in content, from a session's runs: step 1's PI steps, step 2's
overshoot over Kp, the comparison's steps, the press and the ZN-PID."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .canvas import COLOURS, figure, finished
from .loop import Trace
from .session import Run
from .text import units_of
from .tuning import TuningResult
from .tuning.verdicts import UNSTABLE_RUNS


def _label(run: Run) -> str:
    c = run.experiment.controller
    if c.kind == "P":
        return f"P, Kp = {c.Kp:.4g}"
    return f"{c.kind}, Kp = {c.Kp:.4g}, Ti = {c.Ti:.4g} s"


def _dynamics(runs: list[Run], spare: float = 2.5) -> float | None:
    """Where the dynamics of these step responses end: the step plus ``spare`` times the
    slowest 5 % settling time, at most the longest run's end (a run that ended once decided
    ends with its dynamics); None where one did not settle: the whole run then."""
    settle = [r.response.settling_time_5 for r in runs]
    if not runs or any(t is None for t in settle):
        return None
    step = max(r.experiment.step_time for r in runs)
    return min(step + spare * max(settle), max(r.trace.t[-1] for r in runs))


def _on_dynamics(ax: Any, runs: list[Run]) -> None:
    end = _dynamics(runs)
    if end is not None:
        ax.set_xlim(0, end)


def _drive_range(ax: Any, units: Mapping[str, Any] | None, U: str) -> None:
    """The drive's range as dotted lines on a u axis, where known."""
    u_range = (units or {}).get("u_range")
    if not u_range:
        return
    for i, v in enumerate(u_range):
        ax.axhline(v, color="r", ls=":", lw=0.8,
                   label=f"drive's range [{u_range[0]:g}, {u_range[1]:g}] {U}" if not i else None)
    ax.legend(fontsize=7, loc="best")


def fig6(result: TuningResult, units: Mapping[str, Any] | None = None) -> Any:
    """Fig. 6: the PI step responses of step 1, the first and the penultimate Ti."""
    U, Y = units_of({"units": units})
    if result.ti_search and result.ti_search.runs:
        runs = result.ti_search.runs
        decaying = [r for r in runs if r.response.decays]
        picks = [runs[0]] + ([max(decaying, key=lambda r: 1 / r.experiment.controller.Ti)]
                             if decaying else [])
        fig = figure(figsize=(8, 4))
        ax = fig.subplots()
        for r, colour in zip(picks, ("0.55", COLOURS["PI"]), strict=False):
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8, color=colour, label=_label(r))
        ax.plot(picks[0].trace.t, picks[0].trace.r, "k--", lw=0.8, label="x_ref")
        ax.set(xlabel="t [s]", ylabel=f"x [{Y}]",
               title="Fig. 6: PI step response, initial and penultimate Ti")
        return finished(fig)
    return None


def m_branches(points: list[tuple[float, Run]]
               ) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """Step 2's M(Kp) as its two branches, each sorted by Kp: the low-gain one (M falling as
    Kp rises, up to M's minimum) and the high-gain one (from the minimum on, where the gain is
    chosen, eq. 3.3a). Only the runs that settled, as step 2 reads them."""
    return split_branches([(kp, r.response.overshoot) for kp, r in points
                           if r.response.decays and r.response.settling_time_5 is not None])


def split_branches(pts: list[tuple[float, float]]
                   ) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """Settled (Kp, M) points as M(Kp)'s two branches, sorted by Kp and split at M's minimum,
    which both hold (:func:`m_branches`; report.html's M(Kp) reads them from the JSON)."""
    pts = sorted(pts)
    if not pts:
        return [], []
    i = min(range(len(pts)), key=lambda j: pts[j][1])
    return pts[:i + 1], pts[i:]


def fig7(result: TuningResult, units: Mapping[str, str] | None = None) -> Any:
    """Fig. 7: the overshoot M over Kp of step 2, both branches of M(Kp), the band and the
    target, and where M crosses the target on the high-gain branch (eq. 3.3a)."""
    U, Y = units_of({"units": units})
    if not result.gain:
        return None
    gain, st = result.gain, result.settings
    low, high = m_branches(gain.points)
    fig = figure(figsize=(7, 4.6))
    ax = fig.subplots()
    colour = COLOURS["PI"]
    if len(low) > 1:
        ax.plot(*zip(*low, strict=True), "o--", ms=4, color=colour, mfc="white",
                label="M(Kp), low-gain branch")
    if high:
        ax.plot(*zip(*high, strict=True), "o-", ms=4, color=colour,
                label="M(Kp), high-gain branch (chosen on)")
    unsettled = [(kp, r.response.overshoot) for kp, r in gain.points
                 if not (r.response.decays and r.response.settling_time_5 is not None)
                 and math.isfinite(r.response.overshoot)]
    if unsettled:
        ax.plot(*zip(*unsettled, strict=True), "x", color="0.5", ms=6,
                label="did not settle (left out)")
    ax.axhspan(*st.overshoot_band, color="g", alpha=0.15,
               label=f"M band [{st.overshoot_band[0]:g}, {st.overshoot_band[1]:g}] %")
    target = st.overshoot_target
    ax.axhline(target, color="g", lw=0.9, label=f"target M = {target:g} %")
    kp0 = gain.points[0][0]
    ax.axvline(kp0, color="gray", ls=":", label=f"Kp_bar = {kp0:.4g} (the scan's start)")
    cross = crossing([p[0] for p in high], [p[1] for p in high], target)
    if cross is not None:
        ax.plot([cross], [target], "kx", ms=10, mew=2,
                label=f"M crosses {target:g} % at Kp = {cross:.4g}")
    ax.plot([gain.Kp], [gain.confirmation.response.overshoot], "o", color="r", mfc="none",
            ms=11, mew=1.5, label=f"chosen Kp = {gain.Kp:.4g}: measured M = {gain.M:.1f} %")
    if len(low) == 1:
        # The scan down stopped before M's minimum: --kp-scan auto once the choice was
        # certain, or the end of kp_range.
        why = "the choice was certain; --kp-scan full scans it" if st.kp_scan == "auto" \
            else "the end of kp_range"
        ax.annotate(f"M's minimum and the low-gain branch lie below Kp = {low[0][0]:.4g}:\n"
                    f"not scanned ({why})", xy=(low[0][0], low[0][1]),
                    xytext=(0.02, 0.97), textcoords="axes fraction", va="top", fontsize=7,
                    color="0.3", arrowprops={"arrowstyle": "->", "color": "0.5", "lw": 0.7})
    kps = [kp for kp, _ in gain.points]
    if max(kps) > 4 * min(kps):
        from matplotlib.ticker import LogFormatter

        ax.set_xscale("log")  # a full scan spans a decade and more
        ax.xaxis.set_major_formatter(LogFormatter(labelOnlyBase=False))
        ax.xaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False, minor_thresholds=(2, 1)))
    ax.set(xlabel=f"Kp [{U}/{Y}]", ylabel="M [%]", title="Fig. 7: overshoot M over Kp")
    return finished(fig, fontsize=7, ncol=2, outside=True)


def _named(name: str, run: Any) -> str:
    """A controller's name in a legend, with the run's verdict where it did not stay
    stable (pilead_fmi.tuning.verdicts): such a run is no response to read metrics from."""
    v = run.response.verdict
    return f"{name} ({v}: unstable)" if v in UNSTABLE_RUNS else name


def crossing(x: list[float], y: list[float], level: float) -> float | None:
    """The first x at which the polyline (x, y) crosses ``level`` (linear between points)."""
    for (x0, y0), (x1, y1) in zip(zip(x, y, strict=True), zip(x[1:], y[1:], strict=True),
                                  strict=False):
        if (y0 - level) * (y1 - level) <= 0 and y0 != y1:
            return x0 + (level - y0) * (x1 - x0) / (y1 - y0)
    return None


def fig8(result: TuningResult, units: Mapping[str, Any] | None = None) -> Any:
    """Fig. 8: PI against PI-Lead at each comparison step, x(t) and the effort u(t) that
    is the Lead's price."""
    U, Y = units_of({"units": units})
    steps = [(n, r) for n, r in result.evaluation
             if r.experiment.disturbance is None and n in ("PI", "PI-Lead")]
    if steps:
        fig = figure(figsize=(8, 6))
        ax, axu = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
        named: set[str] = set()
        for name, r in steps:
            colour = COLOURS[name]
            # one entry per controller; a run that did not stay stable gets its own
            label = _named(name, r)
            label = label if label not in named else None
            named.add(label or "")
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8, color=colour, label=label)
            ax.plot(r.trace.t, r.trace.r, "k--", lw=0.5,
                    label="x_ref" if "x_ref" not in named else None)
            named.add("x_ref")
            axu.plot(r.trace.t, r.trace.u, lw=0.6, color=colour)
        _drive_range(axu, units, U)
        refs = sorted({r.experiment.x_ref for _, r in steps})
        ax.set(ylabel=f"x [{Y}]", title="Fig. 8: PI C(s) against PI-Lead C(s)L(s), x_ref = "
               + ", ".join(f"{x:g}" for x in refs) + f" {Y}")
        axu.set(xlabel="t [s]", ylabel=f"u [{U}]")
        _on_dynamics(ax, [r for _, r in steps])
        _clip_u(axu, [r.trace for _, r in steps], [n for n, _ in steps], units, U)
        return finished(fig)
    return None


def fig9(result: TuningResult, units: Mapping[str, str] | None = None) -> Any:
    """Fig. 9: both under the press of the cartridge."""
    U, Y = units_of({"units": units})
    F = (units or {}).get("disturbance") or "N"
    dist = [(n, r) for n, r in result.evaluation if r.experiment.disturbance is not None]
    if dist:
        fig = figure(figsize=(8, 5))
        ax, axd = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
        for name, r in dist:
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8, color=COLOURS.get(name),
                    label=_named(name, r))
        ax.plot(dist[0][1].trace.t, dist[0][1].trace.r, "k--", lw=0.5)
        axd.plot(dist[0][1].trace.t, dist[0][1].trace.d, "k", lw=0.8)
        ax.set(ylabel=f"x [{Y}]", title="Fig. 9: response to the external disturbance")
        axd.set(xlabel="t [s]", ylabel=f"F_d [{F}]")
        return finished(fig)
    return None


def fig10(result: TuningResult, units: Mapping[str, Any] | None = None) -> Any:
    """Fig. 10: PI-Lead against ZN-PID, x(t) and u(t) (the ZN-PID alone after ``zn``)."""
    U, Y = units_of({"units": units})
    pid = [(n, r) for n, r in result.evaluation if n == "PID"]
    if pid:
        x = pid[0][1].experiment.x_ref
        pair = [(n, r) for n, r in result.evaluation if n == "PI-Lead" and
                r.experiment.disturbance is None and r.experiment.x_ref == x] + pid
        fig = figure(figsize=(8, 6))
        ax, axu = fig.subplots(2, 1, sharex=True)
        for name, r in pair:
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8, color=COLOURS.get(name),
                    label=_named(name, r))
            axu.plot(r.trace.t, r.trace.u, lw=0.6, color=COLOURS.get(name))
        ax.plot(pair[0][1].trace.t, pair[0][1].trace.r, "k--", lw=0.5, label="x_ref")
        _drive_range(axu, units, U)
        title = ("Fig. 10: PI-Lead against ZN-PID" if len(pair) > 1 else
                 "Fig. 10: the ZN-PID's step response")
        ax.set(ylabel=f"x [{Y}]", title=title)
        axu.set(xlabel="t [s]", ylabel=f"u [{U}]")
        _on_dynamics(ax, [r for _, r in pair])
        _clip_u(axu, [r.trace for _, r in pair], [n for n, _ in pair], units, U)
        return finished(fig)
    return None


def _clip_u(axu: Any, traces: list[Trace], names: list[str],
            units: Mapping[str, Any] | None, U: str) -> None:
    """A u axis that shows the dither and the drive's range beside a derivative kick (a
    single tick of hundreds of volts), each peak off the axis named with its controller."""
    lo, hi = percentiles_over_time(traces, "u", (0.5, 99.5))
    u_range = (units or {}).get("u_range")
    if u_range:
        lo, hi = min(lo, u_range[0]), max(hi, u_range[1])
    pad = 0.1 * (hi - lo) + 0.5
    spans: dict[str, tuple[float, float]] = {}
    for name, tr in zip(names, traces, strict=True):
        u = tr.u[np.isfinite(tr.u)]
        if u.size:
            a, b = spans.get(name, (math.inf, -math.inf))
            spans[name] = (min(a, float(u.min())), max(b, float(u.max())))
    off = [f"{name} {a:.3g} to {b:.3g} {U}" for name, (a, b) in spans.items()
           if b > hi + pad or a < lo - pad]
    if off:
        axu.set_ylim(lo - pad, hi + pad)
        axu.text(0.99, 0.95, "u beyond this axis: " + ", ".join(off),
                 transform=axu.transAxes, ha="right", va="top", fontsize=7,
                 bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})


def percentiles_over_time(traces: list[Trace], channel: str,
                           q: tuple[float, ...]) -> np.ndarray:
    """Percentiles of a channel over the time it holds each value: from every tick, the
    percentiles; from a thinned trace (:func:`thin`), whose ticks are not evenly spaced,
    close to them (within a tenth of their range on the session's u: axis limits)."""
    values, weights = [], []
    for tr in traces:
        v, t = tr.channels[channel], tr.t
        ok = np.isfinite(v)
        values.append(v[ok])
        weights.append(np.diff(t, append=t[-1] + tr.dt)[ok])
    v, w = np.concatenate(values), np.concatenate(weights)
    order = np.argsort(v)
    share = np.cumsum(w[order])
    return np.interp(np.asarray(q) / 100.0 * share[-1], share, v[order])
