"""The PNG figures of a session: the paper's Figs. 6-10 in content, and Fig. 11 of the
measured margins, each on a matplotlib Figure of its own (no pyplot state: plotting from a
notebook neither switches the user's backend nor touches their figures)."""

from __future__ import annotations

import atexit
import io
import logging
import math
import os
import pickle
import queue
import subprocess
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .loop import Trace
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


def save_png(fig: Any, path: Path) -> None:
    """``fig`` as the PNG ``path``, written whole or not at all: a disk that fills mid-way
    leaves no 0-byte or half PNG."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fig.savefig(tmp, dpi=110, format="png")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def plots(result: TuningResult, folder: Path,
          units: Mapping[str, str] | None = None) -> list[Path]:
    """The PNGs of :func:`figures` in ``folder``; their paths."""
    out = []
    for name, fig in figures(result, units).items():
        save_png(fig, folder / name)
        out.append(folder / name)
    return out


def figures(result: TuningResult, units: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Figures that match the paper's Figs. 6-10 in content, and Fig. 11 of the measured
    margins, by file name, in the plant's ``units`` (those of ``PlantSetup.units``; m, V
    and N where not given): those the result holds the data of.

    Each is a Figure of its own drawn by Agg (:func:`figure`): pyplot's state, and with it
    a notebook's backend and figures, is never touched.
    """
    out = {}
    for name, _, build in FIGURES:
        fig = build(result, units)
        if fig is not None:
            out[name] = fig
    return out


def _finished(fig: Any, fontsize: int = 8, ncol: int = 1) -> Any:
    """The figure with a grid on every axes, the legend on the first, the layout tight."""
    fig.axes[0].legend(fontsize=fontsize, ncol=ncol)
    for ax in fig.axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    # The layout is done: without an engine left on the figure, savefig draws it once
    # (with tight_layout's placeholder it lays the figure out in a draw of its own first).
    fig.set_layout_engine(None)
    return fig


def fig6(result: TuningResult, units: Mapping[str, str] | None = None) -> Any:
    """Fig. 6: the PI step responses of step 1, the first and the penultimate Ti."""
    U, Y = units_of({"units": units})
    if result.ti_search and result.ti_search.runs:
        runs = result.ti_search.runs
        decaying = [r for r in runs if r.response.decays]
        picks = [runs[0]] + ([max(decaying, key=lambda r: 1 / r.experiment.controller.Ti)]
                             if decaying else [])
        fig = figure(figsize=(8, 4))
        ax = fig.subplots()
        for r in picks:
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8, label=_label(r))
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
        ax.set(xlabel=f"Kp [{U}/{Y}]", ylabel="M [%]", title="Fig. 7: overshoot M over Kp")
        return _finished(fig)
    return None


def _named(name: str, run: Any) -> str:
    """A controller's name in a legend, with the run's verdict where it did not stay
    stable (pilead_fmi.tuning.verdicts): such a run is no response to read metrics from."""
    v = run.response.verdict
    return f"{name} ({v}: unstable)" if v in UNSTABLE_RUNS else name


def fig8(result: TuningResult, units: Mapping[str, str] | None = None) -> Any:
    """Fig. 8: PI against PI-Lead at each comparison step."""
    U, Y = units_of({"units": units})
    steps = [(n, r) for n, r in result.evaluation
             if r.experiment.disturbance is None and n in ("PI", "PI-Lead")]
    if steps:
        fig = figure(figsize=(8, 4))
        ax = fig.subplots()
        for name, r in steps:
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8,
                    color="C0" if name == "PI" else "C1",
                    label=f"{_named(name, r)}, x_ref = {r.experiment.x_ref:g} {Y}")
            ax.plot(r.trace.t, r.trace.r, "k--", lw=0.5)
        ax.set(xlabel="t [s]", ylabel=f"x [{Y}]",
               title="Fig. 8: PI C(s) against PI-Lead C(s)L(s)")
        return _finished(fig, fontsize=7, ncol=2)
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
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8, label=_named(name, r))
        ax.plot(dist[0][1].trace.t, dist[0][1].trace.r, "k--", lw=0.5)
        axd.plot(dist[0][1].trace.t, dist[0][1].trace.d, "k", lw=0.8)
        ax.set(ylabel=f"x [{Y}]", title="Fig. 9: response to the external disturbance")
        axd.set(xlabel="t [s]", ylabel=f"F_d [{F}]")
        return _finished(fig)
    return None


def fig10(result: TuningResult, units: Mapping[str, str] | None = None) -> Any:
    """Fig. 10: PI-Lead against ZN-PID, x(t) and u(t)."""
    U, Y = units_of({"units": units})
    pid = [(n, r) for n, r in result.evaluation if n == "PID"]
    if pid:
        x = pid[0][1].experiment.x_ref
        pair = [(n, r) for n, r in result.evaluation if n == "PI-Lead" and
                r.experiment.disturbance is None and r.experiment.x_ref == x] + pid
        fig = figure(figsize=(8, 6))
        ax, axu = fig.subplots(2, 1, sharex=True)
        for name, r in pair:
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8, label=_named(name, r))
            axu.plot(r.trace.t, r.trace.u, lw=0.6, label=_named(name, r))
        ax.plot(pair[0][1].trace.t, pair[0][1].trace.r, "k--", lw=0.5)
        ax.set(ylabel=f"x [{Y}]", title="Fig. 10: PI-Lead against ZN-PID")
        axu.set(xlabel="t [s]", ylabel=f"u [{U}]")
        # The derivative kick is a single tick of hundreds of volts: show the dither beside it.
        u_all = np.concatenate([r.trace.u[np.isfinite(r.trace.u)] for _, r in pair])
        lo, hi = _percentiles_over_time([r.trace for _, r in pair], "u", (0.5, 99.5))
        pad = 0.2 * (hi - lo) + 0.5
        if u_all.max() > hi + pad or u_all.min() < lo - pad:
            axu.set_ylim(lo - pad, hi + pad)
            axu.text(0.99, 0.95, f"peak u = {u_all.max():.3g} {U}, min {u_all.min():.3g} "
                     f"{U} (clipped)", transform=axu.transAxes, ha="right", va="top", fontsize=8)
        return _finished(fig)
    return None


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


COLOURS = {"PI": "C0", "PI-Lead": "C1", "PID": "C2"}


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
    fig = figure(figsize=(12, 6.5))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.4, 1), left=0.06, right=0.98, bottom=0.08,
                            top=0.91, wspace=0.16, hspace=0.06)
    ax_mag = fig.add_subplot(grid[0, 0])
    ax_ph = fig.add_subplot(grid[1, 0], sharex=ax_mag)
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
        ax_ph.semilogx(fr.omega[used], phase, "o-", color=colour, ms=3, lw=1)
        if v.omega_c is not None:
            ax_ph.plot([v.omega_c] * 2, [-180, v.pm_deg - 180], color=colour, lw=2.5)
        if v.omega_180 is not None:
            ax_mag.plot([v.omega_180] * 2, [0, -v.gm_db], color=colour, lw=2.5)
        near = used & (np.abs(L) < 4)
        ax_nq.plot(L.real[near], L.imag[near], "o-", color=colour, ms=3, lw=1, label=name)
        ax_nq.plot(-1 + np.cos(t) / v.ms, np.sin(t) / v.ms, "--", color=colour, lw=0.8)
    ax_mag.axhline(0, color="k", lw=0.6)
    ax_ph.axhline(-180, color="k", lw=0.6)
    fig.suptitle("Fig. 11: the measured loop gain L = 1/S - 1 (bars: the phase margin at "
                 "omega_c, the gain margin at the -180 deg crossing; hollow: left out)")
    ax_mag.set(ylabel="|L| [dB]")
    ax_mag.tick_params(labelbottom=False)
    ax_ph.set(xlabel="omega [rad/s]", ylabel="arg L [deg]")
    ax_mag.set_ylim(max(ax_mag.get_ylim()[0], -60), None)
    ax_ph.set_ylim(max(ax_ph.get_ylim()[0], -400), None)
    ax_nq.plot([-1], [0], "k+", ms=10)
    ax_nq.set(xlim=(-3, 1), ylim=(-3, 1), aspect="equal", xlabel="Re L", ylabel="Im L",
              title="Nyquist, with the circles |1 + L| = 1/Ms")
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    # A 1-2-5 grid labelled in plain numbers (10, 100, 1000 rad/s): the default grid at
    # every digit and the mathtext labels (10^k, parsed at each draw) were a third of the
    # figure's time, and it is drawn while the session waits.
    for ax in (ax_mag, ax_ph):
        ax.xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    for ax in (ax_mag, ax_ph, ax_nq):
        ax.grid(alpha=0.3, which="both")
    ax_mag.legend(fontsize=7, loc="lower left")
    ax_nq.legend(fontsize=8)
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


def _draw_in_child(payload: tuple[bytes, Any, str, list[str]], beat: Any) -> list[str]:
    data, units, folder, names = payload
    result = pickle.loads(data)
    drawn = []
    for name, _, build in FIGURES:
        if name in names:
            with beat.doing(f"drawing {name}"):
                fig = build(result, units)
                if fig is not None:
                    save_png(fig, Path(folder) / name)
                    drawn.append(name)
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
                 units: Mapping[str, str] | None = None):
        self.result, self.folder, self.units = result, folder, units
        self._parts: queue.Queue[tuple[list[str], bytes] | None] = queue.Queue()
        self._thin: dict[int, tuple[Trace, Trace]] = {}
        self._done: dict[str, Path] = {}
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
            drawn = self._child.call("draw", (data, self.units, str(self.folder.absolute()), names),
                                     DRAW_STALL)
        except RemoteError as exc:
            raise exc.error or exc from None
        self._done.update((name, self.folder / name) for name in drawn)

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
        return [self._done[name] for name, _, _ in FIGURES if name in self._done]

    def cancel(self) -> None:
        """Stop drawing at once (the session failed or was interrupted): what is drawn
        stays."""
        self._child.kill()
        self._parts.put(None)
        self._thread.join()
