"""The session's page: ``report.html``, one self-contained file to open in a browser or to
attach to a review (docs/report.md). Everything it shows is read from the result JSON
(so that an old session, a replay and a batch scenario give the same page), the figures
the session drew, and where given the traces (for the interactive plots) and the log's
metadata (for the wiring).

The interactive plots use plotly.js, inlined from the ``plotly`` package (the ``report``
extra) so that the page needs no network; without it the page shows the figures as
embedded images only. Light: numpy only where traces are thinned.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from .text import text_report, units_of

__all__ = ["REPORT_NAME", "batch_page", "plotly_js", "session_page", "write_session_page"]

REPORT_NAME = "report.html"

COLOURS = {"PI": "#1f77b4", "PI-Lead": "#ff7f0e", "PID": "#2ca02c"}
"""One colour per controller, those of matplotlib's C0-C2 that the figures use."""

TRACE_BUCKETS = 1500
"""Columns a trace is thinned to for the interactive plots: enough to zoom into a step's
rise; each keeps its extremes (:func:`pilead_fmi.figures.thin`)."""


def plotly_js() -> str | None:
    """plotly.js from the installed ``plotly`` package, or None where it is not installed."""
    try:
        from plotly.offline import get_plotlyjs
    except ImportError:
        return None
    return get_plotlyjs()


def esc(v: Any) -> str:
    return html.escape(str(v), quote=True)


def _num(v: Any, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else f"{v:.{digits}g}"
    return str(v)


def html_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], caption: str = "",
               cls: str = "") -> str:
    """An HTML table; numbers to 4 digits, None as '-' (as the terminal's tables)."""
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(
        f"<td>{c if isinstance(c, _Raw) else esc(_num(c))}</td>" for c in r) + "</tr>"
        for r in rows)
    cap = f"<caption>{esc(caption)}</caption>" if caption else ""
    return f'<table class="{cls}">{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


class _Raw(str):
    """HTML already escaped (a link in a table cell)."""


# -- the parts of a session's page ------------------------------------------------------------


def _verdicts(data: Mapping[str, Any]) -> str:
    """The verdict on each controller and the one recommended, where the result has them."""
    verdicts, rec = data.get("verdicts"), data.get("recommended")
    if not verdicts and "recommended" not in data:
        return ""
    out = ["<h2>Verdicts</h2>"]
    if isinstance(rec, Mapping):
        name, why = rec.get("controller") or rec.get("name"), rec.get("why") or rec.get("reason")
    else:
        name, why = rec, data.get("recommended_why") or data.get("recommendation")
    if name:
        out.append(f'<p class="rec">Recommended: <b>{esc(name)}</b>'
                   + (f" &mdash; {esc(why)}" if why else "") + "</p>")
    elif "recommended" in data:
        out.append('<p class="rec bad">No controller is recommended'
                   + (f": {esc(why)}" if why else "") + "</p>")
    if isinstance(verdicts, Mapping):
        rows = []
        for c, v in verdicts.items():
            v = v if isinstance(v, Mapping) else {"verdict": v}
            word = str(v.get("verdict", ""))
            rows.append((c, _Raw(f'<span class="v-{esc(word)}">{esc(word)}</span>'),
                         v.get("why", "")))
        out.append(html_table(("controller", "verdict", "why"), rows))
    return "\n".join(out)


def _headline(data: Mapping[str, Any]) -> str:
    U, Y = units_of(data.get("plant"))
    rows = []
    if "Ti" in data:
        rows.append(("Ti (eq. 3.2)", data.get("Ti"), "s"))
    if "Kp" in data:
        rows.append(("Kp (eq. 3.3a)", data.get("Kp"), f"{U}/{Y}"))
        rows.append(("M at Kp", data.get("M"), "%"))
    if data.get("lead"):
        rows += [("Lead tau (eq. 3.7)", data["lead"].get("tau"), "s"),
                 ("Lead alpha", data["lead"].get("alpha"), "")]
    if data.get("zn"):
        z = data["zn"]
        rows += [("ZN Ku", z.get("Ku"), f"{U}/{Y}"), ("ZN Tu", z.get("Tu"), "s")]
    return html_table(("", "value", "unit"), rows) if rows else ""


def _paper(data: Mapping[str, Any]) -> str:
    if (data.get("plant") or {}).get("name") != "vcm_actuator" or "Kp" not in data:
        return ""
    from .paper import comparison

    rows = comparison(dict(data))
    cells = [(label, paper, ours, _Raw(
        f'<span class="{"ok" if "within" in diff or diff.startswith("inside") else "bad"}">'
        f"{esc(diff)}</span>")) for label, paper, ours, diff in rows]
    return ("<h2>The paper (Section 4) against this run</h2>"
            + html_table(("", "paper", "pilead-fmi", "difference"), cells))


def _tables(data: Mapping[str, Any]) -> str:
    """The terminal's tables as HTML: Table 1, M(Kp), the controllers, Section 4, the
    margins and the plant time."""
    U, Y = units_of(data.get("plant"))
    gain = f"{U}/{Y}"
    out = []
    if data.get("ti_search"):
        rows = [(r["omega_pi"], r["omega_osc"] if r["verdict"] != "none" else None,
                 r["verdict"], r.get("growth"), r["index"]) for r in data["ti_search"]]
        out.append(html_table(("omega_pi [rad/s]", "omega_osc [rad/s]", "verdict",
                               "growth/cycle", "experiment"), rows,
                              "Table 1: step 1, integrator time (Kp = Kp_bar; '-': no "
                              "oscillation)"))
    if data.get("kp_scan"):
        rows = [(r["Kp"], r["M"], r["verdict"], r["settled"], r["index"])
                for r in sorted(data["kp_scan"], key=lambda r: r["Kp"])]
        out.append(html_table((f"Kp [{gain}]", "M [%]", "verdict", "settled", "experiment"),
                              rows, "Fig. 7: step 2, overshoot M(Kp)"))
    if data.get("controllers"):
        rows = [(n, c.get("equation")) for n, c in data["controllers"].items()]
        out.append(html_table(("controller", "transfer function"), rows, "Controllers",
                              "eq"))
    if data.get("evaluation"):
        rows = []
        for e in data["evaluation"]:
            m, d = e["metrics"], e["metrics"].get("disturbance") or {}
            rows.append((_Raw(f'<span style="color:{COLOURS.get(e["controller"], "#000")}">'
                              f'{esc(e["controller"])}</span>'), e["x_ref"],
                         "yes" if e["disturbance"] else "", m.get("overshoot"),
                         m.get("rise_time"), m.get("settling_time_2"),
                         m.get("settling_time_5"), m.get("steady_state_error"), m.get("iae"),
                         d.get("peak_pressed"), d.get("recovery_time"), m.get("u_peak"),
                         m.get("u_tv"), m.get("u_noise"), m.get("sat_fraction")))
        out.append(html_table(
            ("controller", f"x_ref [{Y}]", "dist", "M [%]", "t_r [s]", "t_s2 [s]",
             "t_s5 [s]", f"e_ss [{Y}]", f"IAE [{Y} s]", f"pressed [{Y}]", "recovery [s]",
             f"|u| max [{U}]", f"TV(u) [{U}]", f"u noise [{U}]", "saturated"), rows,
            "Section 4: the response and the control effort ('-': not settled)"))
    if data.get("robustness"):
        rows = [(n, m.get("pm_deg"), m.get("pm_deg_sd"), m.get("gm_db"), m.get("gm_db_sd"),
                 m.get("ms"), m.get("ms_sd"), m.get("delay_margin_s"), m.get("omega_c"),
                 m.get("phi_m_from_M_deg"))
                for n, m in data["robustness"].items()]
        out.append(html_table(("loop", "pm [deg]", "sd", "gm [dB]", "sd", "Ms", "sd",
                               "delay margin [s]", "omega_c [rad/s]", "phi_m(M) [deg]"), rows,
                              "Robustness, measured (sd: one standard deviation from noise "
                              "and distortion; phi_m(M): the paper's estimate from M)"))
    if data.get("plant_time"):
        rows = [(s, (data.get("experiments_by_step") or {}).get(s), sec)
                for s, sec in data["plant_time"].items()]
        out.append(html_table(("step", "experiments", "plant time [s]"), rows, "Plant time"))
    return "\n".join(out)


def _decisions(data: Mapping[str, Any]) -> str:
    notes = data.get("decisions") or []
    if not notes:
        return ""
    items = "".join(f"<li>{esc(n)}</li>" for n in notes)
    return f"<h2>Decisions</h2><ol class=notes>{items}</ol>"


ROLES = ("input", "output", "disturbance", "true_output", "contact")


def wiring(meta: Mapping[str, Any] | None) -> dict[str, str]:
    """Which FMU variable plays which role: the plant spec of the log's metadata, with a
    built-in model's own wiring where the spec leaves a role to it."""
    spec = (meta or {}).get("plant") or {}
    out: dict[str, str] = {}
    prof = None
    if not spec.get("fmu") and spec.get("model"):
        from .builtin import PROFILES

        prof = PROFILES.get(spec["model"])
    for role in ROLES:
        name = spec.get(role) or (getattr(prof, role, None) if prof else None)
        if name:
            out[role] = name
    return out


def _plant(data: Mapping[str, Any], meta: Mapping[str, Any] | None) -> str:
    p = dict(data.get("plant") or {})
    rows = [(k, json.dumps(v) if isinstance(v, dict | list) else v) for k, v in p.items()
            if k not in ("units",)]
    rows += [(f"unit of the {k}", v) for k, v in (p.get("units") or {}).items()]
    out = ["<h2>The plant and its wiring</h2>", html_table(("", ""), rows, cls="kv")]
    roles = wiring(meta)
    if roles:
        out.append(html_table(("role", "FMU variable"), list(roles.items()), "Wiring"))
    variables = (((meta or {}).get("setup") or {}).get("info") or {}).get("variables") or []
    if variables:
        wired = {v: r for r, v in roles.items()}
        rows = [(v.get("name"), wired.get(v.get("name"), ""), v.get("causality"),
                 v.get("unit"), v.get("start"), v.get("min"), v.get("max"),
                 v.get("description") or "") for v in variables]
        out.append(html_table(("variable", "role", "causality", "unit", "start", "min", "max",
                               "description"), rows, "The FMU's variables"))
    return "\n".join(out)


# -- figures ---------------------------------------------------------------------------------

MIME = {".png": "image/png", ".svg": "image/svg+xml"}
FIGURE_STEM = re.compile(r"fig(\d+)_[a-z0-9_]+")
"""A figure's file name without its suffix (pilead_fmi.figures.FIGURES)."""


def _figures(folder: Path | None) -> str:
    """Every figure of the session folder, embedded (PNG, else SVG); a PDF is linked."""
    if folder is None or not folder.is_dir():
        return ""
    # By the figures' own numbering (fig6_..., fig11_...), without importing them (numpy).
    found = {m.group(0): int(m.group(1)) for f in folder.iterdir()
             if (m := FIGURE_STEM.fullmatch(f.stem))}
    out = []
    for stem in sorted(found, key=found.__getitem__):
        for ext, mime in MIME.items():
            f = folder / (stem + ext)
            if f.is_file():
                b64 = base64.b64encode(f.read_bytes()).decode()
                out.append(f'<figure><img alt="{esc(stem)}" src="data:{mime};base64,{b64}">'
                           f"<figcaption>{esc(f.name)}</figcaption></figure>")
                break
        else:
            pdf = folder / (stem + ".pdf")
            if pdf.is_file():
                out.append(f'<p><a href="{esc(pdf.name)}">{esc(pdf.name)}</a></p>')
    return ("<h2>Figures</h2>" + "\n".join(out)) if out else ""


# -- interactive plots (plotly.js) -----------------------------------------------------------


def _trace_points(trace: Any) -> dict[str, list[float]]:
    """A trace's t, r, y, u, d at the ticks that draw it, rounded to 6 digits for size."""
    from .figures import thin

    tr = thin(trace, TRACE_BUCKETS)
    out = {}
    for key, ch in (("t", "t"), ("r", "r"), ("y", "y_measured"), ("u", "u"), ("d", "d")):
        if ch in tr.channels:
            out[key] = [float(f"{v:.6g}") if math.isfinite(v) else None
                        for v in tr.channels[ch].tolist()]
    return out


def trace_data(data: Mapping[str, Any],
               lookup: Callable[[int], Any]) -> list[dict[str, Any]]:
    """The evaluation runs' traces for the interactive plots: ``lookup(index)`` gives the
    Trace of an experiment (a live session's, a log's) or None."""
    out = []
    for e in data.get("evaluation") or []:
        tr = lookup(e["index"])
        if tr is None:
            continue
        out.append({"controller": e["controller"], "x_ref": e["x_ref"],
                    "disturbance": e["disturbance"], **_trace_points(tr)})
    return out


def _steps_plot(data: Mapping[str, Any], traces: list[dict[str, Any]]) -> dict[str, Any] | None:
    steps = [t for t in traces if not t["disturbance"]]
    if not steps:
        return None
    U, Y = units_of(data.get("plant"))
    series = []
    for s in steps:
        c = COLOURS.get(s["controller"], "#000")
        name = f"{s['controller']}, x_ref {s['x_ref']:g} {Y}"
        group = s["controller"]
        series.append({"x": s["t"], "y": s["y"], "name": name, "legendgroup": group,
                       "line": {"color": c, "width": 1}, "type": "scatter", "mode": "lines"})
        series.append({"x": s["t"], "y": s["u"], "name": name, "legendgroup": group,
                       "showlegend": False, "xaxis": "x", "yaxis": "y2",
                       "line": {"color": c, "width": 1}, "type": "scatter", "mode": "lines"})
        series.append({"x": s["t"], "y": s["r"], "showlegend": False, "hoverinfo": "skip",
                       "line": {"color": "#000", "width": 0.6, "dash": "dash"},
                       "type": "scatter", "mode": "lines"})
    u_range = (data.get("plant") or {}).get("u_range")
    shapes = _range_shapes(u_range, "y2")
    xaxis: dict[str, Any] = {"title": {"text": "t [s]"}, "anchor": "y2"}
    window = _dynamics(data, steps)
    if window:
        xaxis["range"] = window
    yaxis2: dict[str, Any] = {"title": {"text": f"u [{U}]"}, "domain": [0, 0.36]}
    u = sorted(v for s in steps for v in s["u"] if v is not None)
    if u:  # a derivative kick of one tick would flatten the rest: the drive's range shows
        lo, hi = u[len(u) // 200], u[-1 - len(u) // 200]
        if u_range:
            lo, hi = min(lo, u_range[0]), max(hi, u_range[1])
        pad = 0.1 * (hi - lo) + 1e-9
        if u[0] < lo - pad or u[-1] > hi + pad:
            yaxis2["range"] = [lo - pad, hi + pad]
    return {"data": series, "layout": {
        "title": {"text": "Step responses (zoom: drag; whole run: double-click; red dots: "
                          "the drive's range)"},
        "height": 560, "xaxis": xaxis,
        "yaxis": {"title": {"text": f"x [{Y}]"}, "domain": [0.42, 1]},
        "yaxis2": yaxis2, "shapes": shapes, "legend": {"orientation": "h", "y": -0.12}}}


def _dynamics(data: Mapping[str, Any], steps: list[dict[str, Any]]) -> list[float] | None:
    """The time window of the step and its settling: from the start to three times the
    slowest 2 % settling time after the step (None where a run did not settle)."""
    settle = [e["metrics"].get("settling_time_2") for e in data.get("evaluation") or []
              if not e["disturbance"]]
    if not settle or any(v is None for v in settle) or not steps[0]["t"]:
        return None
    t, r = steps[0]["t"], steps[0]["r"]
    start = next((ti for ti, ri in zip(t, r, strict=True) if ri != r[0]), t[0])
    end = min(start + 3 * max(settle), t[-1])
    return [t[0], end]


def _range_shapes(u_range: Sequence[float] | None, axis: str) -> list[dict[str, Any]]:
    """The drive's range as dashed lines across the u axes."""
    if not u_range:
        return []
    return [{"type": "line", "xref": "paper", "x0": 0, "x1": 1, "yref": axis, "y0": v,
             "y1": v, "line": {"color": "#c00", "dash": "dot", "width": 1}}
            for v in u_range if v is not None]


def _disturbance_plot(data: Mapping[str, Any],
                      traces: list[dict[str, Any]]) -> dict[str, Any] | None:
    dist = [t for t in traces if t["disturbance"]]
    if not dist:
        return None
    U, Y = units_of(data.get("plant"))
    F = ((data.get("plant") or {}).get("units") or {}).get("disturbance") or "N"
    series = []
    for s in dist:
        c = COLOURS.get(s["controller"], "#000")
        series.append({"x": s["t"], "y": s["y"], "name": s["controller"], "type": "scatter",
                       "mode": "lines", "line": {"color": c, "width": 1}})
    series.append({"x": dist[0]["t"], "y": dist[0].get("d"), "name": f"F_d [{F}]",
                   "yaxis": "y2", "type": "scatter", "mode": "lines",
                   "line": {"color": "#000", "width": 1}})
    return {"data": series, "layout": {
        "title": {"text": "Under the disturbance (Fig. 9)"}, "height": 460,
        "xaxis": {"title": {"text": "t [s]"}, "anchor": "y2"},
        "yaxis": {"title": {"text": f"x [{Y}]"}, "domain": [0.35, 1]},
        "yaxis2": {"title": {"text": f"F_d [{F}]"}, "domain": [0, 0.28]},
        "legend": {"orientation": "h", "y": -0.18}}}


def _overshoot_plot(data: Mapping[str, Any]) -> dict[str, Any] | None:
    scan = sorted(data.get("kp_scan") or [], key=lambda r: r["Kp"])
    if not scan:
        return None
    U, Y = units_of(data.get("plant"))
    lo, hi = (data.get("settings") or {}).get("overshoot_band") or (30.0, 40.0)
    text = [f"experiment {r['index']}: {r['verdict']}, settled {_num(r['settled'])}"
            for r in scan]
    series = [{"x": [r["Kp"] for r in scan], "y": [r["M"] for r in scan], "text": text,
               "type": "scatter", "mode": "lines+markers", "name": "M(Kp)",
               "hovertemplate": "Kp %{x:.4g}<br>M %{y:.3g} %<br>%{text}<extra></extra>"}]
    shapes = [{"type": "rect", "xref": "paper", "yref": "y", "x0": 0, "x1": 1, "y0": lo,
               "y1": hi, "fillcolor": "rgba(0,128,0,0.15)", "line": {"width": 0},
               "layer": "below"}]
    if data.get("Kp") is not None:
        shapes.append({"type": "line", "yref": "paper", "y0": 0, "y1": 1, "x0": data["Kp"],
                       "x1": data["Kp"], "line": {"color": "red", "dash": "dash"}})
    return {"data": series, "layout": {
        "title": {"text": f"Overshoot M over Kp (Fig. 7; band {lo:g}-{hi:g} %, red: the chosen "
                          "Kp)"}, "height": 420,
        "xaxis": {"title": {"text": f"Kp [{U}/{Y}]"}}, "yaxis": {"title": {"text": "M [%]"}}}}


def _bode_plot(data: Mapping[str, Any]) -> dict[str, Any] | None:
    rob = data.get("robustness") or {}
    if not rob:
        return None
    series = []
    for name, m in rob.items():
        pts = [p for p in m.get("points") or [] if p.get("re") is not None]
        if not pts:
            continue
        c = COLOURS.get(name, "#000")
        w = [p["omega"] for p in pts]
        L = [complex(p["re"], p["im"]) for p in pts]
        mag = [20 * math.log10(abs(v)) if v else None for v in L]
        S = [20 * math.log10(1 / abs(1 + v)) if v != -1 else None for v in L]
        phase = _unwrap([math.degrees(math.atan2(v.imag, v.real)) for v in L])
        text = [f"coherence {p.get('coherence', 0):.3g}, SNR {_num(p.get('snr'), 3)}"
                + ("" if p.get("used") else " (left out)") for p in pts]
        sym = ["circle" if p.get("used") else "circle-open" for p in pts]
        common = {"x": w, "type": "scatter", "mode": "lines+markers", "legendgroup": name,
                  "text": text, "marker": {"color": c, "symbol": sym, "size": 5},
                  "line": {"color": c, "width": 1}}
        hov = "omega %{x:.4g} rad/s<br>%{y:.3g}<br>%{text}<extra>" + name + "</extra>"
        series.append({**common, "y": mag, "name": f"{name} |L|", "hovertemplate": hov})
        series.append({**common, "y": phase, "name": f"{name} arg L", "yaxis": "y2",
                       "showlegend": False, "hovertemplate": hov})
        series.append({**common, "y": S, "name": f"{name} |S| (Ms {_num(m.get('ms'), 3)})",
                       "yaxis": "y3", "hovertemplate": hov})
    if not series:
        return None
    log = {"type": "log", "title": {"text": "omega [rad/s]"}, "anchor": "y3"}
    return {"data": series, "layout": {
        "title": {"text": "Measured loop gain L and sensitivity S (Fig. 11; hollow: left "
                          "out)"}, "height": 720, "xaxis": log,
        "yaxis": {"title": {"text": "|L| [dB]"}, "domain": [0.7, 1]},
        "yaxis2": {"title": {"text": "arg L [deg]"}, "domain": [0.37, 0.65]},
        "yaxis3": {"title": {"text": "|S| [dB]"}, "domain": [0, 0.32]},
        "legend": {"orientation": "h", "y": -0.1}}}


def _unwrap(deg: list[float]) -> list[float]:
    out: list[float] = []
    shift = 0.0
    for i, v in enumerate(deg):
        if i:
            jump = v + shift - out[-1]
            shift -= 360.0 * round(jump / 360.0)
        out.append(v + shift)
    return out


def plots(data: Mapping[str, Any], traces: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The interactive plots' figure dicts (plotly.js's ``data`` and ``layout``)."""
    made = (_steps_plot(data, traces), _disturbance_plot(data, traces), _overshoot_plot(data),
            _bode_plot(data))
    return [p for p in made if p is not None]


# -- the page --------------------------------------------------------------------------------

STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1200px;padding:0 1em;
color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ccc;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0 1.2em;font-size:.88em}
caption{text-align:left;font-weight:600;padding:.3em 0}
th,td{border:1px solid #ddd;padding:.2em .5em;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}
table.kv td,table.eq td{text-align:left}
.ok,.v-ok{color:#080}.bad,.v-unstable,.v-unsettled{color:#b00;font-weight:600}
.v-fragile{color:#b60;font-weight:600}.rec{font-size:1.05em}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.8em;color:#666}
pre{background:#f7f7f7;padding:.8em;overflow-x:auto;font-size:.8em}
ol.notes li{margin:.2em 0;font-size:.9em}.plot{width:100%;margin:1em 0}
.meta{color:#555;font-size:.9em}
"""

ERRORS_SCRIPT = """<script>window.__pileadErrors=[];window.addEventListener('error',
function(e){window.__pileadErrors.push(String(e.message));var p=document.getElementById(
'js-errors');if(p){p.textContent=window.__pileadErrors.join('\\n');}});</script>"""
"""First in the page: a script error is written into the page (a browser test reads it)."""


def _page(title: str, body: str, plot_specs: list[dict[str, Any]], js: str | None) -> str:
    scripts = ""
    if plot_specs and js:
        divs = "".join(f'<div class="plot" id="plot{i}"></div>' for i in range(len(plot_specs)))
        specs = json.dumps(plot_specs, allow_nan=False).replace("</", "<\\/")
        body = body.replace("<!--PLOTS-->", "<h2>Interactive plots</h2>" + divs)
        scripts = (f"<script>{js}</script><script>var specs={specs};specs.forEach("
                   "function(s,i){Plotly.newPlot('plot'+i,s.data,s.layout,{responsive:true,"
                   "displaylogo:false});});document.body.dataset.plots=specs.length;</script>")
    elif plot_specs:
        body = body.replace("<!--PLOTS-->", '<p class="meta">Interactive plots need the '
                            "<code>report</code> extra (pip install 'pilead-fmi[report]'); "
                            "the figures below are the session's.</p>")
    return ("<!DOCTYPE html><html lang=en><head><meta charset=utf-8>"
            f"<meta name=viewport content='width=device-width'><title>{esc(title)}</title>"
            f"{ERRORS_SCRIPT}<style>{STYLE}</style></head><body>{body}"
            f'<pre id="js-errors" hidden></pre>{scripts}</body></html>\n')


def _terminal(data: Mapping[str, Any]) -> str:
    """The tables as the terminal printed them (none for a session stopped before its
    numbers were complete: the HTML tables show what it has)."""
    try:
        text = text_report(dict(data))
    except (TypeError, KeyError, ValueError):
        return ""
    return f"<details><summary>The terminal's text</summary><pre>{esc(text)}</pre></details>"


def session_page(data: Mapping[str, Any], folder: Path | None = None,
                 traces: list[dict[str, Any]] | None = None,
                 meta: Mapping[str, Any] | None = None, js: str | None = None) -> str:
    """The HTML of a session's report.

    Parameters
    ----------
    data : dict
        The result JSON.
    folder : Path, optional
        The session folder, whose figures are embedded.
    traces : list, optional
        :func:`trace_data` of the session, for the interactive step plots.
    meta : dict, optional
        The session log's metadata (the wiring and the FMU's variables).
    js : str, optional
        plotly.js (:func:`plotly_js`); without it no interactive plot.
    """
    session = data.get("session") or {}
    plant = data.get("plant") or {}
    title = f"pilead-fmi: {plant.get('name', 'session')} {session.get('id', '')}".strip()
    status = ("completed" if data.get("completed") else
              f"not completed: {data.get('error', 'stopped')}")
    cls = "ok" if data.get("completed") else "bad"
    parts = [f"<h1>{esc(title)}</h1>",
             f'<p class="meta">started {esc(session.get("started", "?"))}, wall time '
             f'{_num(session.get("wall_time"), 3)} s, pilead-fmi '
             f'{esc(data.get("tool_version", "?"))}, {_num(data.get("experiments"))} '
             f'experiments; <span class="{cls}">{esc(status)}</span></p>',
             _verdicts(data), "<h2>Result</h2>", _headline(data), _paper(data),
             "<!--PLOTS-->", _figures(folder), "<h2>Tables</h2>", _tables(data),
             _terminal(data),
             _decisions(data), _plant(data, meta)]
    return _page(title, "\n".join(p for p in parts if p), plots(data, traces or []), js)


NOTEBOOK_STYLE = """<style>.pilead table{border-collapse:collapse;font-size:.85em;margin:.4em 0}
.pilead th,.pilead td{border:1px solid #ddd;padding:.15em .45em;text-align:right}
.pilead td:first-child{text-align:left}.pilead .ok{color:#080}.pilead .bad{color:#b00}
.pilead img{max-width:100%}.pilead figure{margin:.5em 0}</style>"""


def notebook_html(data: Mapping[str, Any], folder: Path | None) -> str:
    """A session in a notebook cell: the headline, the verdicts, the paper's table, and
    the figures of its folder inline (no script: a notebook shows it as it is)."""
    session = data.get("session") or {}
    status = ("completed" if data.get("completed") else
              f"not completed: {data.get('error', 'stopped')}")
    head = (f"<p><b>pilead-fmi {esc((data.get('plant') or {}).get('name', ''))}</b> "
            f"{esc(session.get('id', ''))}: {_num(data.get('experiments'))} experiments, "
            f"{esc(status)}" + (f"; <code>{esc(folder / REPORT_NAME)}</code>"
                                if folder is not None and (folder / REPORT_NAME).is_file()
                                else "") + "</p>")
    parts = [head, _verdicts(data), _headline(data), _paper(data), _figures(folder)]
    return NOTEBOOK_STYLE + '<div class="pilead">' + "\n".join(p for p in parts if p) + "</div>"


def write_session_page(folder: Path, data: Mapping[str, Any],
                       lookup: Callable[[int], Any] | None = None,
                       meta: Mapping[str, Any] | None = None) -> Path:
    """``folder/report.html`` of a session (:func:`session_page`); its path."""
    traces = trace_data(data, lookup) if lookup is not None else []
    path = folder / REPORT_NAME
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(session_page(data, folder, traces, meta, plotly_js()), encoding="utf-8")
    tmp.replace(path)
    return path


def report_source(path: str | Path) -> tuple[Path, dict[str, Any], Any]:
    """What ``pilead-fmi report`` reads for a result.json, a session folder or a log:
    (the folder to write into, the result JSON, the log or None)."""
    from .errors import InputError

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p} not found: give a session folder, its result.json or its "
                         "session.mcap")
    folder = p if p.is_dir() else p.parent
    log = None
    mcap = p if p.suffix == ".mcap" else folder / "session.mcap"
    if mcap.is_file():
        from .record import read_session

        log = read_session(mcap, warn=False)
    result = p if p.suffix == ".json" else folder / "result.json"
    if result.is_file():
        try:
            data = json.loads(result.read_text())
        except ValueError as exc:
            raise InputError(f"{result} is not JSON ({exc}): give a result.json written by "
                             "pilead-fmi") from None
    elif log is not None and log.result is not None:
        data = log.result
    else:
        raise InputError(f"{p} holds neither a result.json nor a session log with its "
                         "result: give a session folder")
    if not isinstance(data, dict) or "schema_version" not in data:
        raise InputError(f"{result} is not a pilead-fmi result JSON (no schema_version)")
    return folder, data, log


def report_command(path: str | Path, out: str | Path | None = None) -> Path:
    """``pilead-fmi report SESSION``: the session's report.html (beside its result, or at
    ``out``); its path."""
    if out is not None:
        from .outputs import check_writable

        check_writable(out, "out")
    folder, data, log = report_source(path)
    lookup = None
    meta = None
    if log is not None:
        meta = log.metadata

        def lookup(index: int) -> Any:
            try:
                return log.experiment(index).trace
            except Exception:
                return None

    page = session_page(data, folder, trace_data(data, lookup) if lookup else [], meta,
                        plotly_js())
    target = Path(out) if out else folder / REPORT_NAME
    target.write_text(page, encoding="utf-8")
    return target


# -- batch -----------------------------------------------------------------------------------


def batch_page(report: Mapping[str, Any], out: Path) -> str:
    """The batch's report.html: one row per scenario, with its status, verdicts and
    measured margins, linked to its session's report."""
    c = report["counts"]
    units = {s.get("gain_unit") for s in report["scenarios"] if s.get("gain_unit")}
    gain = f" [{units.pop()}]" if len(units) == 1 else ""  # one plant's unit in the header
    rows = []
    for s in report["scenarios"]:
        page = Path(s["folder"]) / REPORT_NAME
        sid = (_Raw(f'<a href="{esc(page.as_posix())}">{esc(s["id"])}</a>')
               if (out / page).is_file() else s["id"])
        v = s.get("values") or {}
        verdicts = s.get("verdicts") or {}
        vtext = ", ".join(f"{k} {x}" for k, x in verdicts.items())
        status = s["status"] + (f" ({s['error_kind']})" if s.get("error_kind") else "")
        rows.append((sid, _Raw(f'<span class="{"ok" if s["status"] == "pass" else "bad"}">'
                               f"{esc(status)}</span>"), v.get("Ti"), v.get("Kp"), v.get("M"),
                     v.get("pi_pm_deg"), v.get("pi_ms"), v.get("lead_pm_deg"),
                     v.get("lead_gm_db"), v.get("lead_ms"), v.get("Ku"),
                     vtext or None, s.get("recommended"),
                     f"{sum(x['passed'] for x in s['criteria'])}/{len(s['criteria'])}"
                     if s["criteria"] else None, s.get("reason") or ""))
    body = (f"<h1>pilead-fmi batch: {esc(Path(report['matrix']).name)}</h1>"
            f'<p class="meta">{c["scenarios"]} scenarios: {c["passed"]} passed, {c["failed"]} '
            f'failed, {c["errors"]} errors (exit {report["exit_code"]}; '
            f'{report["wall_time"]:.1f} s on {esc(report["executor"])}, started '
            f'{esc(report["started"])})</p>'
            + html_table(("scenario", "status", "Ti [s]", f"Kp{gain}", "M [%]", "PI pm [deg]",
                          "PI Ms", "PI-Lead pm [deg]", "PI-Lead gm [dB]", "PI-Lead Ms",
                          f"Ku{gain}",
                          "verdicts", "recommended", "criteria", "why"), rows,
                         "Margins measured on each loop (robustness); verdicts where judged"))
    return _page(f"pilead-fmi batch {Path(report['matrix']).name}", body, [], None)

