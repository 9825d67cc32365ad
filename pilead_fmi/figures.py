"""The PNG figures of a session: the paper's Figs. 6-10 in content, and Fig. 11 of the
measured margins, each on a matplotlib Figure of its own (no pyplot state: plotting from a
notebook neither switches the user's backend nor touches their figures)."""

from __future__ import annotations

import atexit
import io
import logging
import math
import pickle
import queue
import subprocess
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .loop import Trace
from .outputs import write_whole
from .session import Run
from .text import plus_minus, units_of
from .tuning import TuningResult
from .tuning.verdicts import UNSTABLE_RUNS

__all__ = ["FIGURES", "Renderer", "figure", "figures", "margins_figure", "methods_figure",
           "plots"]

log = logging.getLogger(__name__)


def figure(**kwargs: Any) -> Any:
    """A matplotlib Figure that belongs to nobody: drawn by the Agg canvas, not registered
    with pyplot, so that plotting from a notebook neither switches the user's backend nor
    touches their figures."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _label(run: Run) -> str:
    c = run.experiment.controller
    if c.kind == "P":
        return f"P, Kp = {c.Kp:.4g}"
    return f"{c.kind}, Kp = {c.Kp:.4g}, Ti = {c.Ti:.4g} s"


FORMATS = ("png", "svg", "pdf")
"""The files a figure can be written as (``--figures``): PNG at ``--dpi``, or vector."""

DPI = 110
"""The PNGs' resolution by default: a figure of 8 in fills a screen's width."""


def file_name(name: str, fmt: str = "png") -> str:
    """A figure's file in a format: ``fig7_overshoot.png`` as ``fig7_overshoot.svg``."""
    return f"{Path(name).stem}.{fmt}"


def check_formats(formats: Any, dpi: Any = DPI) -> tuple[str, ...]:
    """The figure formats asked for (a name or several, comma-separated), each one of
    :data:`FORMATS`, and a dpi that is a positive number; InputError otherwise."""
    from .errors import InputError

    names = formats.split(",") if isinstance(formats, str) else list(formats)
    names = [n.strip().lower() for n in names if n.strip()]
    bad = [n for n in names if n not in FORMATS]
    if bad or not names:
        raise InputError(f"{','.join(bad) or repr(formats)}: use png, svg or pdf (several "
                         "comma-separated: png,svg)", "figures")
    if isinstance(dpi, bool) or not isinstance(dpi, int | float) or not 10 <= dpi <= 1200:
        raise InputError(f"{dpi!r}: give a resolution of 10 to 1200 dots per inch", "dpi")
    return tuple(dict.fromkeys(names))


def save(fig: Any, folder: Path, name: str, formats: tuple[str, ...] = ("png",),
         dpi: float = DPI) -> list[Path]:
    """A figure in each format (PNG at ``dpi``); the files written."""
    out = []
    for fmt in formats:
        path = folder / file_name(name, fmt)
        write_whole(path, lambda tmp, fmt=fmt: fig.savefig(
            tmp, dpi=dpi if fmt == "png" else "figure", format=fmt,
            **({"metadata": {"Date": None}} if fmt == "svg" else {})))
        out.append(path)
    return out


def plots(result: TuningResult, folder: Path, units: Mapping[str, Any] | None = None,
          formats: tuple[str, ...] = ("png",), dpi: float = DPI) -> list[Path]:
    """The files of :func:`figures` in ``folder``, in each of ``formats``; their paths."""
    out = []
    for name, fig in figures(result, units).items():
        out += save(fig, folder, name, formats, dpi)
    return out


def figures(result: TuningResult, units: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Figures that match the paper's Figs. 6-10 in content, and Fig. 11 of the measured
    margins, by file name, in the plant's ``units`` (those of ``PlantSetup.units``; m, V
    and N where not given; a ``u_range`` there is the drive's range, drawn on every u
    axis): those the result holds the data of.

    Each is a Figure of its own drawn by Agg (:func:`figure`): pyplot's state, and with it
    a notebook's backend and figures, is never touched.
    """
    out = {}
    for name, _, build in FIGURES:
        fig = build(result, units)
        if fig is not None:
            out[name] = fig
    return out


COLOURS = {"PI": "C0", "PI-Lead": "C1", "PID": "C2"}
"""One colour per controller, in every figure (and in report.html)."""


def _finished(fig: Any, fontsize: int = 8, ncol: int = 1, outside: bool = False) -> Any:
    """The figure with a grid on every axes, the legend on the first (where matplotlib
    finds it covers the least data, or ``outside`` below the figure), the layout tight."""
    if outside:
        handles, labels = fig.axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, fontsize=fontsize, ncol=ncol, loc="lower center",
                   frameon=False)
        fig.tight_layout(rect=(0, 0.04 + 0.03 * math.ceil(len(labels) / ncol), 1, 1))
    else:
        fig.axes[0].legend(fontsize=fontsize, ncol=ncol, loc="best")
    for ax in fig.axes:
        ax.grid(alpha=0.3)
    if not outside:
        fig.tight_layout()
    # The layout is done: without an engine left on the figure, savefig draws it once
    # (with tight_layout's placeholder it lays the figure out in a draw of its own first).
    fig.set_layout_engine(None)
    return fig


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
        return _finished(fig)
    return None


def fig7(result: TuningResult, units: Mapping[str, str] | None = None) -> Any:
    """Fig. 7: the overshoot M over Kp of step 2."""
    U, Y = units_of({"units": units})
    if result.gain:
        pts = sorted((kp, r.response.overshoot) for kp, r in result.gain.points)
        fig = figure(figsize=(6, 4))
        ax = fig.subplots()
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=4)
        ax.axhspan(*result.settings.overshoot_band, color="g", alpha=0.15, label="M band")
        kp0 = result.gain.points[0][0]
        ax.axvline(kp0, color="gray", ls=":", label=f"Kp_bar = {kp0:.4g}")
        ax.axvline(result.gain.Kp, color="r", ls="--", label=f"Kp = {result.gain.Kp:.4g}")
        target = result.settings.overshoot_target
        ax.axhline(target, color="g", lw=0.6)
        cross = _crossing([p[0] for p in pts], [p[1] for p in pts], target)
        if cross is not None:
            ax.plot([cross], [target], "kx", ms=8, mew=1.5,
                    label=f"M(Kp) = {target:g} % at Kp = {cross:.4g}")
        ax.set(xlabel=f"Kp [{U}/{Y}]", ylabel="M [%]", title="Fig. 7: overshoot M over Kp")
        return _finished(fig)
    return None


def _named(name: str, run: Any) -> str:
    """A controller's name in a legend, with the run's verdict where it did not stay
    stable (pilead_fmi.tuning.verdicts): such a run is no response to read metrics from."""
    v = run.response.verdict
    return f"{name} ({v}: unstable)" if v in UNSTABLE_RUNS else name


def _crossing(x: list[float], y: list[float], level: float) -> float | None:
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
        return _finished(fig)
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
        return _finished(fig)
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
        return _finished(fig)
    return None


def _clip_u(axu: Any, traces: list[Trace], names: list[str],
            units: Mapping[str, Any] | None, U: str) -> None:
    """A u axis that shows the dither and the drive's range beside a derivative kick (a
    single tick of hundreds of volts), each peak off the axis named with its controller."""
    lo, hi = _percentiles_over_time(traces, "u", (0.5, 99.5))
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


def _percentiles_over_time(traces: list[Trace], channel: str,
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


def margins_figure(result: TuningResult, units: Mapping[str, str] | None = None) -> Any:
    """Fig. 11: the measured L of every loop, as a Bode plot with the crossovers and the
    phase crossing marked, and as a Nyquist plot with each loop's Ms circle (the points of
    the Nyquist curve within 1 / Ms of -1). Points left out (below the SNR threshold) are
    hollow. A ``matplotlib.figure.Figure`` (no pyplot state); None without measurements."""
    if not result.robustness:
        return None
    # Margins fixed, not "constrained": that layout measures every tick label of the log
    # axes twice a draw, and this figure is drawn last, while the session waits: fixed, it
    # is saved in half the time.
    fig = figure(figsize=(12, 8.5))
    n_loops = len(result.robustness)
    grid = fig.add_gridspec(3, 2, width_ratios=(1.4, 1), left=0.06, right=0.98,
                            bottom=0.07 + 0.025 * n_loops, top=0.93, wspace=0.16, hspace=0.08)
    ax_mag = fig.add_subplot(grid[0, 0])
    ax_ph = fig.add_subplot(grid[1, 0], sharex=ax_mag)
    ax_s = fig.add_subplot(grid[2, 0], sharex=ax_mag)
    ax_nq = fig.add_subplot(grid[:, 1])
    t = np.linspace(0, 2 * np.pi, 200)
    for name, r in result.robustness.items():
        fr, v = r.margins.response, r.margins.values
        colour = COLOURS.get(name, "k")
        L = fr.L
        mag = 20 * np.log10(np.abs(L))
        used = fr.used
        phase = np.degrees(np.unwrap(np.angle(L[used])))
        if v.omega_c is not None:  # the branch of the margins: arg L = pm - 180 at omega_c
            at = np.interp(math.log(v.omega_c), np.log(fr.omega[used]), phase)
            phase += 360.0 * round((v.pm_deg - 180.0 - at) / 360.0)
        sd = r.margins.sd
        label = (f"{name}: pm {plus_minus(v.pm_deg, sd['pm_deg'])} deg, gm "
                 f"{plus_minus(v.gm_db, sd['gm_db'])} dB, Ms {plus_minus(v.ms, sd['ms'])}")
        ax_mag.semilogx(fr.omega[used], mag[used], "o-", color=colour, ms=3, lw=1, label=label)
        ax_mag.semilogx(fr.omega[~used], mag[~used], "o", color=colour, ms=4, mfc="none")
        s_db = -20 * np.log10(np.abs(1 + L))
        ax_s.semilogx(fr.omega[used], s_db[used], "o-", color=colour, ms=3, lw=1)
        ax_s.semilogx(fr.omega[~used], s_db[~used], "o", color=colour, ms=4, mfc="none")
        if v.ms is not None and np.isfinite(v.ms):
            ax_s.axhline(20 * math.log10(v.ms), color=colour, ls="--", lw=0.8)
        ax_ph.semilogx(fr.omega[used], phase, "o-", color=colour, ms=3, lw=1)
        if v.omega_c is not None:
            ax_ph.plot([v.omega_c] * 2, [-180, v.pm_deg - 180], color=colour, lw=2.5)
        if v.omega_180 is not None:
            ax_mag.plot([v.omega_180] * 2, [0, -v.gm_db], color=colour, lw=2.5)
        near = used & (np.abs(L) < 4)
        ax_nq.plot(L.real[near], L.imag[near], "o-", color=colour, ms=3, lw=1)
        ax_nq.plot(-1 + np.cos(t) / v.ms, np.sin(t) / v.ms, "--", color=colour, lw=0.8)
    ax_mag.axhline(0, color="k", lw=0.6)
    ax_ph.axhline(-180, color="k", lw=0.6)
    fig.suptitle("Fig. 11: the measured loop gain L = 1/S - 1 (bars: the phase margin at "
                 "omega_c, the gain margin at the -180 deg crossing; hollow: left out)")
    ax_mag.set(ylabel="|L| [dB]")
    ax_mag.tick_params(labelbottom=False)
    ax_ph.tick_params(labelbottom=False)
    ax_ph.set(ylabel="arg L [deg]")
    ax_s.axhline(0, color="k", lw=0.6)
    ax_s.set(xlabel="omega [rad/s]", ylabel="|S| [dB] (dashed: Ms)")
    ax_s.set_ylim(max(ax_s.get_ylim()[0], -40), None)
    ax_mag.set_ylim(max(ax_mag.get_ylim()[0], -60), None)
    ax_ph.set_ylim(max(ax_ph.get_ylim()[0], -400), None)
    ax_nq.plot([-1], [0], "k+", ms=10)
    ax_nq.set(xlim=(-3, 1), ylim=(-3, 1), aspect="equal", xlabel="Re L", ylabel="Im L",
              title="Nyquist, with the circles |1 + L| = 1/Ms")
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    # A 1-2-5 grid labelled in plain numbers (10, 100, 1000 rad/s): the default grid at
    # every digit and the mathtext labels (10^k, parsed at each draw) were a third of the
    # figure's time, and it is drawn while the session waits.
    for ax in (ax_mag, ax_ph, ax_s):
        ax.xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    for ax in (ax_mag, ax_ph, ax_s, ax_nq):
        ax.grid(alpha=0.3, which="both")
    # Below the axes, where no point is: the margins of each loop.
    handles, labels = ax_mag.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower left", bbox_to_anchor=(0.05, 0.0),
               frameon=False)
    return fig


def methods_figure(result: TuningResult, units: Mapping[str, str] | None = None) -> Any:
    """Fig. 12: the bench (``--baselines``): every method's step to ``compare_x_ref`` and its
    response to the press beside the paper's PI and PI-Lead, and the measured phase margin
    and Ms of each. None where no method of the bench gave a controller."""
    from .tuning.methods import paper_entries

    bench = {n: b for n, b in result.baselines.items() if b.controller is not None}
    if not bench:
        return None
    entries = {**{n: b for n, b in paper_entries(result).items() if n != "zn"}, **bench}
    U, Y = units_of({"units": units})
    x_ref = result.settings.compare_x_ref
    fig = figure(figsize=(12, 7))
    (ax_s, ax_d), (ax_pm, ax_ms) = fig.subplots(2, 2)
    for i, (name, b) in enumerate(entries.items()):
        colour = f"C{i % 10}"
        step = next((r for _, r in b.evaluation if r.experiment.disturbance is None
                     and r.experiment.x_ref == x_ref), None)
        press = next((r for _, r in b.evaluation if r.experiment.disturbance is not None), None)
        if step is not None:
            ax_s.plot(step.trace.t, step.trace.y_measured, lw=0.8, color=colour, label=name)
        if press is not None:  # from just before the press, in the time since it began
            p = press.experiment.disturbance
            assert p is not None
            after = press.trace.t >= p.start - 0.1
            ax_d.plot(press.trace.t[after] - p.start,
                      press.trace.y_measured[after] - press.experiment.x_ref, lw=0.8,
                      color=colour, label=name)
        m = b.robustness.margins.values if b.robustness else None
        if m is not None:
            ax_pm.bar(i, m.pm_deg or 0.0, color=colour)
            ax_ms.bar(i, m.ms, color=colour)
    ax_s.set(xlabel="t [s]", ylabel=f"x [{Y}]", title=f"step to {x_ref:g} {Y}")
    ax_d.set(xlabel="t - t_press [s]", ylabel=f"x - x_ref [{Y}]", title="the press")
    for ax, what in ((ax_pm, "measured pm [deg]"), (ax_ms, "measured Ms")):
        ax.set_xticks(range(len(entries)), list(entries), rotation=30, fontsize=7)
        ax.set(ylabel=what)
    ax_ms.axhline(2.0, color="k", lw=0.6, ls="--")
    fig.suptitle("Fig. 12: the tuning methods on this plant, evaluated alike")
    out = _finished(fig, fontsize=7, ncol=2)
    return out


FIGURES: tuple[tuple[str, str, Any], ...] = (
    ("fig6_ti_search.png", "pilead", fig6),
    ("fig7_overshoot.png", "pilead", fig7),
    ("fig8_steps.png", "comparison", fig8),
    ("fig9_disturbance.png", "comparison", fig9),
    ("fig10_pid.png", "comparison", fig10),
    ("fig11_margins.png", "robustness", margins_figure),
    ("fig12_methods.png", "baselines", methods_figure),
)
"""Each figure's file, the part of the procedure that gives its data, and its builder."""


BUCKETS = 600
"""Columns a trace is thinned to for the figure process: one for about every pixel of the
widest axes (7 in at 110 dpi) and each keeps its extremes, so the curves look the same as
drawn from every tick."""

DRAWN = ("t", "r", "y_measured", "u", "d")
"""The channels the figures draw (the figure process gets only these)."""


def thin(trace: Trace, buckets: int = BUCKETS) -> Trace:
    """The trace at the ticks that draw it: its :data:`DRAWN` channels, in each of
    ``buckets`` columns at the first tick and at every channel's minimum and maximum (so
    peaks, kicks and limits stay where they are), all channels at the same ticks."""
    channels = {k: v for k, v in trace.channels.items() if k in DRAWN}
    n = trace.n
    size = -(-n // buckets)
    if size > 3:
        whole = (n // size) * size
        start = np.arange(0, whole, size)
        keep = [start, np.arange(whole, n), [n - 1]]
        for v in channels.values():
            block = v[:whole].reshape(-1, size)
            block = np.where(np.isfinite(block), block, 0.0)
            keep += [start + block.argmin(axis=1), start + block.argmax(axis=1)]
        ticks = np.unique(np.concatenate(keep).astype(np.int64))
        channels = {k: v[ticks] for k, v in channels.items()}
    return Trace(trace.experiment, trace.dt, channels, trace.aborted, trace.index,
                 trace.seed, trace.extras, trace.fmu_failed, trace.decided)


class _ThinPickler(pickle.Pickler):
    """Pickles a result with every trace thinned (:func:`thin`), each trace once: the
    thinned copies are kept in ``memo`` (by the trace's id, with the trace, which keeps the
    id from being reused) for the next part's pickle, which holds the same traces again."""

    def __init__(self, file: Any, memo: dict[int, tuple[Trace, Trace]]):
        super().__init__(file, pickle.HIGHEST_PROTOCOL)
        self._thin = memo

    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is Trace:
            if id(obj) not in self._thin:
                self._thin[id(obj)] = (obj, thin(obj))
            return self._thin[id(obj)][1].__reduce_ex__(pickle.HIGHEST_PROTOCOL)
        return NotImplemented


def thinned(result: TuningResult, memo: dict[int, tuple[Trace, Trace]] | None = None) -> bytes:
    """The result as the figure process reads it (its traces thinned, through ``memo``
    where given)."""
    out = io.BytesIO()
    _ThinPickler(out, {} if memo is None else memo).dump(result)
    return out.getvalue()


def _draw_in_child(payload: tuple[Any, ...], beat: Any) -> list[tuple[str, list[str]]]:
    data, units, folder, names, formats, dpi = payload
    result = pickle.loads(data)
    drawn = []
    for name, _, build in FIGURES:
        if name in names:
            with beat.doing(f"drawing {name}"):
                fig = build(result, units)
                if fig is not None:
                    files = save(fig, Path(folder), name, formats, dpi)
                    drawn.append((name, [str(f) for f in files]))
    return drawn


def _figure_child_setup() -> None:
    figure()  # matplotlib's import, before the first request


def serve_figures() -> None:
    """The figure process: draw the PNGs it is sent until closed."""
    from .supervise import serve

    serve({"draw": _draw_in_child}, setup=_figure_child_setup)


DRAW_STALL = 300.0
"""Seconds the figure process may take for one part's PNGs before it counts as hung (they
take well under a second each)."""

_SPARE: list[Any] = []
"""Figure processes that finished a session's PNGs, idle, for this process's next session:
a batch slot runs scenario after scenario, a notebook tune after tune, and each would pay
matplotlib's import (0.6 s of CPU) again. Closed when this process exits."""


def _figure_process() -> Any:
    """An idle figure process of this process's, or a new one, importing."""
    from .supervise import Child

    while _SPARE:
        child = _SPARE.pop()
        if child.alive():
            return child
        child.close()
    # Niced: the figures wait for the first part anyway, while the plant's process and
    # this one import on the same two cores.
    # Its stderr (matplotlib's warnings, a crash's stack) is not the user's business:
    # a death is reported in words by finish.
    child = Child("import os; os.nice(10); from pilead_fmi.figures import serve_figures; "
                  "serve_figures()", stderr=subprocess.DEVNULL)
    child.start()
    return child


@atexit.register
def _close_spares() -> None:
    while _SPARE:
        _SPARE.pop().close()


class Renderer:
    """The session's PNGs, drawn as the procedure goes in a process of their own: each as
    soon as the part that gives its data finished (:meth:`part_finished`), and the rest at
    :meth:`finish`.

    matplotlib is pure Python for the most part: in a thread here it would hold this
    process's GIL for a second and a half while the procedure reads its traces; in its own
    process it runs on the core the plant's process mostly leaves idle. It imports there at
    once, beside the plant's start-up, and is sent the result as each part finishes, its
    traces thinned to what draws them (:func:`thinned`). A figure process that dies or
    hangs costs the PNGs not yet drawn, with a warning, never the session. One that
    finished is kept idle for this process's next session (:data:`_SPARE`)."""

    def __init__(self, result: TuningResult, folder: Path,
                 units: Mapping[str, Any] | None = None, formats: tuple[str, ...] = ("png",),
                 dpi: float = DPI):
        self.result, self.folder, self.units = result, folder, units
        self.formats, self.dpi = tuple(formats), dpi
        self._parts: queue.Queue[tuple[list[str], bytes] | None] = queue.Queue()
        self._thin: dict[int, tuple[Trace, Trace]] = {}
        self._done: dict[str, list[Path]] = {}
        self._error: BaseException | None = None
        self._child = _figure_process()
        self._thread = threading.Thread(target=self._run, daemon=True, name="figures")
        self._thread.start()

    def part_finished(self, part: str) -> None:
        """Called by the session between two experiments (the result does not change while
        it is pickled here)."""
        names = [name for name, needs, _ in FIGURES if needs == part]
        if names:
            self._parts.put((names, thinned(self.result, self._thin)))

    def _draw(self, names: list[str], data: bytes) -> None:
        from .supervise import RemoteError

        try:
            drawn = self._child.call("draw", (data, self.units, str(self.folder.absolute()),
                                              names, self.formats, self.dpi), DRAW_STALL)
        except RemoteError as exc:
            raise exc.error or exc from None
        self._done.update((name, [self.folder / Path(f).name for f in files])
                          for name, files in drawn)

    def _run(self) -> None:
        try:
            while (job := self._parts.get()) is not None:
                names, data = job
                self._draw([n for n in names if n not in self._done], data)
        except BaseException as exc:  # raised again by finish
            self._error = exc

    def finish(self) -> list[Path]:
        """Wait for the drawing, draw what the parts did not announce; the PNGs' paths."""
        from .supervise import ChildDied, ChildTimeout

        idle = False  # only a figure process that answered every request is kept
        self._parts.put(None)
        try:
            self._thread.join()
            if self._error is not None:
                raise self._error
            rest = [name for name, _, _ in FIGURES if name not in self._done]
            if rest:
                self._draw(rest, thinned(self.result, self._thin))
            idle = True
        except (ChildDied, ChildTimeout) as exc:
            log.warning("the figures were not all drawn: %s; those drawn are kept, and the "
                        "result and the log are complete",
                        str(exc) or "its process stopped answering")
        finally:
            if idle and self._child.alive():
                _SPARE.append(self._child)  # for this process's next session
            else:  # dead, or cut short in a request (Ctrl-C): its answer would be the next's
                self._child.kill()
        return [f for name, _, _ in FIGURES for f in self._done.get(name, ())]

    def cancel(self) -> None:
        """Stop drawing at once (the session failed or was interrupted): what is drawn
        stays."""
        self._child.kill()
        self._parts.put(None)
        self._thread.join()
