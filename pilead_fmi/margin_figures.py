"""Fig. 11, the measured margins of every final loop, and Fig. 12, the tuning methods' bench."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .canvas import COLOURS, figure, finished
from .text import plus_minus, units_of
from .tuning import TuningResult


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
    out = finished(fig, fontsize=7, ncol=2)
    return out
