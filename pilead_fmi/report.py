"""What a session leaves for people and machines: the result JSON, terminal tables, the
PNG plots of the paper's Figs. 6-10, and the progress display."""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from . import __version__
from .errors import InputError
from .loop import Experiment
from .schema import SCHEMA_VERSION, clean
from .session import PlantSetup, Run, Session
from .tuning import TuningResult

__all__ = ["NON_REPRODUCIBLE", "TerminalProgress", "figure", "figures", "lead_noise",
           "plant_json", "plots", "result_json", "table", "text_report", "write_json"]

NON_REPRODUCIBLE = ("session",)
"""Result fields that differ between a live session and its replay: the session block
(id, wall-clock start, wall time, the tool version that ran it)."""


def _run_json(run: Run) -> dict[str, Any]:
    r = run.response
    return {"index": run.index, "verdict": r.verdict, "reason": r.reason,
            "omega_osc": r.omega_osc, "growth": r.growth}


def result_json(result: TuningResult, session: Session, plant: dict[str, Any],
                extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The result JSON documented in README (SI units; M and overshoot in percent)."""
    out: dict[str, Any] = {"schema_version": SCHEMA_VERSION, "tool_version": __version__}
    out.update(extra or {})
    out["plant"] = plant
    out["settings"] = result.settings.to_json()
    if result.loop_gain:
        lg = result.loop_gain
        out["Kp_bar"] = lg.value
        out["kp_bar_source"] = lg.source
        out["k_search"] = [{"Kp": r.experiment.controller.Kp, "M": r.response.overshoot_final,
                            "verdict": r.response.verdict, "index": r.index} for r in lg.runs]
    if result.ti_search:
        u = result.ti_search
        out["ti_search"] = [
            {"omega_pi": 1.0 / r.experiment.controller.Ti, "Ti": r.experiment.controller.Ti,
             "omega_osc": r.response.omega_osc if r.response.verdict != "none" else 0.0,
             **{k: v for k, v in _run_json(r).items() if k != "omega_osc"}}
            for r in u.runs]
        out["omega_pi_bar"] = u.value
        out["omega_gc_bar"] = u.omega
        out["ti_backoffs"] = u.backed_off
        out["Ti"] = result.Ti
    if result.gain:
        g = result.gain
        out["kp_scan"] = [{"Kp": kp, "M": r.response.overshoot, "verdict": r.response.verdict,
                           "settled": r.response.settling_time_5 is not None, "index": r.index}
                          for kp, r in g.points]
        out.update({"Kp": g.Kp, "M": g.M, "zeta": g.zeta, "phi_m_deg": g.phi_m_deg,
                    "phi_m_note": "the paper's estimate from M by eqs. (3.4)-(3.5)",
                    "gain_note": g.note})
    if result.pi_lead:
        c = result.pi_lead
        out["lead"] = {"tau": c.tau, "alpha": c.alpha, "K_L": c.K_L}
    if result.zn:
        z, pid = result.zn, result.pid
        out["zn"] = {"Ku": z.value, "Tu": 2 * math.pi / z.omega, "Kp": pid.Kp, "Ti": pid.Ti,
                     "Td": pid.Td, "filter_order": pid.filter_order, "filter_hz": pid.filter_hz,
                     "search": [{"Kp": r.experiment.controller.Kp, **_run_json(r)}
                                for r in z.runs]}
    out["controllers"] = {name: {"equation": c.equation(), **c.params()}
                          for name, c in (("PI", result.pi), ("PI-Lead", result.pi_lead),
                                          ("PID", result.pid)) if c is not None}
    out["evaluation"] = [
        {"controller": name, "x_ref": run.experiment.x_ref,
         "disturbance": run.experiment.disturbance is not None, "index": run.index,
         "verdict": run.response.verdict, "metrics": run.response.metrics()}
        for name, run in result.evaluation]
    noise = lead_noise(result)
    if noise:
        out["lead_noise"] = noise
    out["runs"] = [
        {"index": r.index, "step": r.experiment.step,
         "controller": r.experiment.controller.params(), "x_ref": r.experiment.x_ref,
         "duration": r.experiment.duration,
         "disturbance": r.experiment.disturbance is not None, "verdict": r.response.verdict,
         "reason": r.response.reason, "omega_osc": r.response.omega_osc,
         "growth": r.response.growth, "overshoot": r.response.overshoot}
        for r in session.runs]
    out["completed_parts"] = dict(result.parts)
    out["experiments"] = len(session.runs)
    out["ticks"] = int(sum(r.trace.n for r in session.runs))
    out["decisions"] = [msg for _, msg in session.notes]
    return clean(out)


def lead_noise(result: TuningResult) -> dict[str, float] | None:
    """The noise the Lead adds to u at rest: its high-frequency gain is 1/alpha."""
    pairs: dict[str, list[float]] = {"PI": [], "PI-Lead": []}
    for name, run in result.evaluation:
        if name in pairs and run.experiment.disturbance is None:
            pairs[name].append(run.response.u_noise)
    if not pairs["PI"] or not pairs["PI-Lead"]:
        return None
    pi, lead = float(np.median(pairs["PI"])), float(np.median(pairs["PI-Lead"]))
    return {"u_noise_PI": pi, "u_noise_PI_Lead": lead, "ratio": lead / pi if pi else None}


def plant_json(setup: PlantSetup, start_values: dict[str, float]) -> dict[str, Any]:
    """The result JSON's ``plant``: the FMU's identity and the setup the session ran with."""
    info = setup.info
    return {"name": setup.name, "fmu": Path(info.get("path", "")).name,
            "sha256": info.get("sha256"), "fmi_version": info.get("fmi_version"),
            "token": info.get("token"), "start_values": start_values, **{
                k: v for k, v in setup.to_json().items() if k not in ("info", "name", "notes")}}


def _units(plant: dict[str, Any] | None) -> tuple[str, str]:
    """The input's and the output's unit of a result's plant (m and V where unknown)."""
    units = (plant or {}).get("units") or {}
    return units.get("input") or "V", units.get("output") or "m"


def check_writable(path: str | os.PathLike, field: str = "json") -> None:
    """Refuse, before any work, a result path that cannot be written: a folder, a file in
    a folder this user cannot write. ``-`` is stdout."""
    if str(path) == "-":
        return
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p} is a folder: give a file name for the result JSON", field)
    if p.exists():
        if not os.access(p, os.W_OK):
            raise InputError(f"{p} cannot be written (permissions)", field)
        return
    parent = next((a for a in p.absolute().parents if a.exists()), Path("/"))
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{p} cannot be written: {parent} is not a folder this user can "
                         "write to", field)


def write_json(data: dict[str, Any], path: str | os.PathLike) -> None:
    """The result JSON at ``path`` (``-``: stdout). A regular file (or a new one) is replaced
    at once, never left half-written; anything else at ``path`` (a symlink, a FIFO) is
    written through, as the user who named it expects."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    if str(path) == "-":
        sys.stdout.write(text)
        return
    p = Path(path)
    if p.is_symlink() or (p.exists() and not p.is_file()):
        with open(p, "w") as f:
            f.write(text)
        return
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)


# -- tables --------------------------------------------------------------------------------


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]], title: str = "") -> str:
    """A plain aligned text table."""
    def fmt(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            if not math.isfinite(v):
                return "-"
            return f"{v:.4g}"
        return str(v)

    cells = [[fmt(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    line = "  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))
    out = [title] if title else []
    out += [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    return "\n".join(out)


def text_report(data: dict[str, Any]) -> str:
    """Table 1, M(Kp), the controllers in the paper's notation and the metrics table, in
    the plant's units."""
    U, Y = _units(data.get("plant"))
    gain = f"{U}/{Y}"
    parts = []
    if data.get("k_search"):
        rows = [(r["Kp"], r["M"], r["verdict"]) for r in data["k_search"]]
        parts.append(table((f"k [{gain}]", "M [%]", "verdict"), rows,
                           "Section 2: the loop gain k, P control"))
    if "Kp_bar" in data:
        parts.append(f"loop gain k = Kp_bar = {data['Kp_bar']:.4g} {gain} "
                     f"({data['kp_bar_source']})")
    if "ti_search" in data:
        rows = [(r["omega_pi"], r["omega_osc"], r["verdict"], r["growth"])
                for r in data["ti_search"]]
        parts.append(table(("omega_pi [rad/s]", "omega_osc [rad/s]", "verdict", "growth/cycle"),
                           rows, "Table 1: step 1, integrator time (Kp = Kp_bar)"))
        parts.append(f"ultimate 1/Ti_bar = {data['omega_pi_bar']:.4g} rad/s, omega_gc_bar = "
                     f"{data['omega_gc_bar']:.4g} rad/s  ->  Ti = {data['Ti']:.4g} s (eq. 3.2)")
    if "kp_scan" in data:
        rows = [(r["Kp"], r["M"], r["verdict"], "yes" if r["settled"] else "no")
                for r in sorted(data["kp_scan"], key=lambda r: r["Kp"])]
        parts.append(table((f"Kp [{gain}]", "M [%]", "verdict", "settled"), rows,
                           "Fig. 7: step 2, overshoot M(Kp)"))
        parts.append(f"Kp = {data['Kp']:.4g} {gain} with M = {data['M']:.3g} %  ->  zeta = "
                     f"{data['zeta']:.3f}, phi_m = {data['phi_m_deg']:.1f} deg (paper's estimate, "
                     "eqs. 3.4-3.5)")
        if data.get("gain_note"):
            parts.append(f"note: {data['gain_note']}")
    if "zn" in data:
        z = data["zn"]
        parts.append(f"Ziegler-Nichols: Ku = {z['Ku']:.4g} {gain}, Tu = {z['Tu']:.4g} s")
    if data.get("controllers"):
        parts.append("\n".join(["Controllers:"] + [f"  {v['equation']}"
                                                   for v in data["controllers"].values()]))
    if data.get("evaluation"):
        step_rows, u_rows = [], []
        for e in data["evaluation"]:
            m = e["metrics"]
            d = m.get("disturbance") or {}
            key = (e["controller"], e["x_ref"], "yes" if e["disturbance"] else "")
            step_rows.append((*key, m["overshoot"], m["rise_time"], m["settling_time_2"],
                              m["settling_time_5"], m["steady_state_error"], m["iae"],
                              d.get("peak_pressed"), d.get("peak_released"),
                              d.get("recovery_time")))
            u_rows.append((*key, m["u_peak"], m["u_tv"], m["u_noise"], m["sat_fraction"]))
        head = ("controller", f"x_ref [{Y}]", "dist")
        parts.append(table((*head, "M [%]", "t_r [s]", "t_s2 [s]", "t_s5 [s]", f"e_ss [{Y}]",
                            f"IAE [{Y} s]", f"pressed [{Y}]", f"released [{Y}]",
                            "recovery [s]"),
                           step_rows, "Section 4: the response (t_s '-': not settled; "
                           "disturbance: peak deviation while pressed and after release)"))
        parts.append(table((*head, f"|u| max [{U}]", f"TV(u) [{U}]", f"u noise [{U}]",
                            "saturated"),
                           u_rows, "Section 4: the control effort (Fig. 10)"))
    if data.get("plant", {}).get("name") == "vcm_actuator" and "Kp" in data:
        from .paper import comparison

        parts.append(table(("", "paper", "pilead-fmi", "difference"), comparison(data),
                           "The paper (Section 4) against this run"))
    if data.get("lead_noise"):
        n = data["lead_noise"]
        parts.append(f"Lead noise: u noise at rest {n['u_noise_PI']:.3g} {U} (PI) -> "
                     f"{n['u_noise_PI_Lead']:.3g} {U} (PI-Lead), x{n['ratio']:.3g}")
    unfinished = [p for p, done in (data.get("completed_parts") or {}).items() if not done]
    if unfinished:
        parts.append(f"not finished: {', '.join(unfinished)} (see the error below)")
    return "\n\n".join(parts) + "\n"


# -- plots ---------------------------------------------------------------------------------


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
    """Figures that match the paper's Figs. 6-10 in content, by file name, in the plant's
    ``units`` (those of ``PlantSetup.units``; m, V and N where not given).

    Each is a Figure of its own drawn by Agg (:func:`figure`): pyplot's state, and with it
    a notebook's backend and figures, is never touched.
    """
    U, Y = _units({"units": units})
    F = (units or {}).get("disturbance") or "N"
    out: dict[str, Any] = {}

    def keep(fig: Any, name: str) -> None:
        fig.tight_layout()
        out[name] = fig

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
        keep(fig, "fig6_ti_search.png")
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
        keep(fig, "fig7_overshoot.png")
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
        keep(fig, "fig8_steps.png")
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
        keep(fig, "fig9_disturbance.png")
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
        keep(fig, "fig10_pid.png")
    return out


# -- progress ------------------------------------------------------------------------------


class TerminalProgress:
    """A session's progress on stderr, so that a slow plant never runs in silence.

    On a terminal one status line, rewritten as experiments run; elsewhere (CI, a pipe, ``|
    tee``) one line per experiment as it ends. Decisions are lines on either.

    Parameters
    ----------
    stream : text stream, optional
        Where to write (default stderr).
    enabled : bool, optional
        False is silent (``--quiet``); None or True show the progress.
    unit : str
        The output's unit, for the reference positions.
    """

    WIDTH = 110

    def __init__(self, stream: TextIO | None = None, enabled: bool | None = None,
                 unit: str = "m"):
        self.stream = stream or sys.stderr
        self.enabled = enabled is not False
        self.live = self.enabled and self.stream.isatty()
        self.unit = unit
        self.start = time.monotonic()
        self._line = ""

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()

    def _status(self, text: str) -> None:
        if self.live:
            self._write("\r" + text[:self.WIDTH].ljust(len(self._line[:self.WIDTH])))
        self._line = text

    def _clear(self) -> None:
        if self.live and self._line:
            self._write("\r" + " " * min(len(self._line), self.WIDTH) + "\r")
            self._line = ""

    def started(self, index: int, experiment: Experiment) -> None:
        c = experiment.controller
        what = f"{c.kind} Kp {c.Kp:.4g}" + (f" Ti {c.Ti:.4g} s" if c.Ti else "")
        self._status(f"[{time.monotonic() - self.start:5.1f} s] #{index} "
                     f"{experiment.step or 'run'}: {what}, x_ref {experiment.x_ref:g} "
                     f"{self.unit}, {experiment.duration:.3g} s ...")

    def finished(self, run: Run) -> None:
        r = run.response
        self._status(self._line.rstrip(". ") + f" -> {r.verdict}"
                     + (f" {r.omega_osc:.3g} rad/s" if r.omega_osc else "")
                     + f", M {r.overshoot:.3g} %")
        if self.enabled and not self.live:  # off a terminal: the finished line, once
            self._write(self._line + "\n")
            self._line = ""

    def note(self, message: str, level: int) -> None:
        if not self.enabled:
            return
        self._clear()
        mark = "!" if level >= logging.WARNING else "-"
        self._write(f"{mark} {message}\n")

    def close(self) -> None:
        self._clear()
