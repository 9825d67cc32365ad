"""The PNG figures of a session: the paper's Figs. 6-10 in content, and Fig. 11 of the
measured margins, each on a matplotlib Figure of its own (no pyplot state: plotting from a
notebook neither switches the user's backend nor touches their figures)."""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .session import Run
from .text import plus_minus, units_of
from .tuning import TuningResult

__all__ = ["FIGURES", "Renderer", "figure", "figures", "margins_figure", "plots"]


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


def plots(result: TuningResult, folder: Path,
          units: Mapping[str, str] | None = None) -> list[Path]:
    """The PNGs of :func:`figures` in ``folder``; their paths."""
    out = []
    for name, fig in figures(result, units).items():
        fig.savefig(folder / name, dpi=110)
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
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        return fig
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
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        return fig
    return None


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
                    label=f"{name}, x_ref = {r.experiment.x_ref:g} {Y}")
            ax.plot(r.trace.t, r.trace.r, "k--", lw=0.5)
        ax.set(xlabel="t [s]", ylabel=f"x [{Y}]",
               title="Fig. 8: PI C(s) against PI-Lead C(s)L(s)")
        ax.legend(fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        return fig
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
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8, label=name)
        ax.plot(dist[0][1].trace.t, dist[0][1].trace.r, "k--", lw=0.5)
        axd.plot(dist[0][1].trace.t, dist[0][1].trace.d, "k", lw=0.8)
        ax.set(ylabel=f"x [{Y}]", title="Fig. 9: response to the external disturbance")
        axd.set(xlabel="t [s]", ylabel=f"F_d [{F}]")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        axd.grid(alpha=0.3)
        fig.tight_layout()
        return fig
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
            ax.plot(r.trace.t, r.trace.y_measured, lw=0.8, label=name)
            axu.plot(r.trace.t, r.trace.u, lw=0.6, label=name)
        ax.plot(pair[0][1].trace.t, pair[0][1].trace.r, "k--", lw=0.5)
        ax.set(ylabel=f"x [{Y}]", title="Fig. 10: PI-Lead against ZN-PID")
        axu.set(xlabel="t [s]", ylabel=f"u [{U}]")
        # The derivative kick is a single tick of hundreds of volts: show the dither beside it.
        u_all = np.concatenate([r.trace.u[np.isfinite(r.trace.u)] for _, r in pair])
        lo, hi = np.percentile(u_all, [0.5, 99.5])
        pad = 0.2 * (hi - lo) + 0.5
        if u_all.max() > hi + pad or u_all.min() < lo - pad:
            axu.set_ylim(lo - pad, hi + pad)
            axu.text(0.99, 0.95, f"peak u = {u_all.max():.3g} {U}, min {u_all.min():.3g} "
                     f"{U} (clipped)", transform=axu.transAxes, ha="right", va="top", fontsize=8)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        axu.grid(alpha=0.3)
        fig.tight_layout()
        return fig
    return None


COLOURS = {"PI": "C0", "PI-Lead": "C1", "PID": "C2"}


def margins_figure(result: TuningResult, units: Mapping[str, str] | None = None) -> Any:
    """Fig. 11: the measured L of every loop, as a Bode plot with the crossovers and the
    phase crossing marked, and as a Nyquist plot with each loop's Ms circle (the points of
    the Nyquist curve within 1 / Ms of -1). Points left out (below the SNR threshold) are
    hollow. A ``matplotlib.figure.Figure`` (no pyplot state); None without measurements."""
    if not result.robustness:
        return None
    fig = figure(figsize=(12, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=(1.4, 1))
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
    ax_ph.set(xlabel="omega [rad/s]", ylabel="arg L [deg]")
    ax_mag.set_ylim(max(ax_mag.get_ylim()[0], -60), None)
    ax_ph.set_ylim(max(ax_ph.get_ylim()[0], -400), None)
    ax_nq.plot([-1], [0], "k+", ms=10)
    ax_nq.set(xlim=(-3, 1), ylim=(-3, 1), aspect="equal", xlabel="Re L", ylabel="Im L",
              title="Nyquist, with the circles |1 + L| = 1/Ms")
    for ax in (ax_mag, ax_ph, ax_nq):
        ax.grid(alpha=0.3, which="both")
    ax_mag.legend(fontsize=7, loc="lower left")
    ax_nq.legend(fontsize=8)
    return fig


FIGURES: tuple[tuple[str, str, Any], ...] = (
    ("fig6_ti_search.png", "pilead", fig6),
    ("fig7_overshoot.png", "pilead", fig7),
    ("fig8_steps.png", "comparison", fig8),
    ("fig9_disturbance.png", "comparison", fig9),
    ("fig10_pid.png", "comparison", fig10),
    ("fig11_margins.png", "robustness", margins_figure),
)
"""Each figure's file, the part of the procedure that gives its data, and its builder."""


class Renderer:
    """The session's PNGs, drawn in a thread of their own as the procedure goes: each as
    soon as the part that gives its data finished (:meth:`part_finished`), while this
    process waits for the plant's (the loop runs there), and the rest at :meth:`finish`.
    matplotlib is imported in the thread at once, beside the plant's start-up."""

    def __init__(self, result: TuningResult, folder: Path,
                 units: Mapping[str, str] | None = None):
        self.result, self.folder, self.units = result, folder, units
        self._parts: queue.Queue[str | None] = queue.Queue()
        self._done: dict[str, Path] = {}
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True, name="figures")
        self._thread.start()

    def part_finished(self, part: str) -> None:
        self._parts.put(part)

    def _draw(self, name: str, build: Any) -> None:
        fig = build(self.result, self.units)
        if fig is not None:
            fig.savefig(self.folder / name, dpi=110)
            self._done[name] = self.folder / name

    def _run(self) -> None:
        try:
            figure()  # matplotlib's import, while the plant starts
            while (part := self._parts.get()) is not None:
                for name, needs, build in FIGURES:
                    if needs == part and name not in self._done:
                        self._draw(name, build)
        except BaseException as exc:  # raised again by finish
            self._error = exc

    def finish(self) -> list[Path]:
        """Wait for the thread, draw what the parts did not announce; the PNGs' paths."""
        self._parts.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error
        for name, _, build in FIGURES:
            if name not in self._done:
                self._draw(name, build)
        return [self._done[name] for name, _, _ in FIGURES if name in self._done]

    def cancel(self) -> None:
        """Stop drawing (the session failed): what is drawn stays."""
        self._parts.put(None)
        self._thread.join()
