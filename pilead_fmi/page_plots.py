"""report.html's interactive plots: plotly.js figure dicts (``data`` and ``layout``) of the
comparison's steps, the press, M(Kp) and the measured loops, from the result JSON and the
traces thinned for the page; plotly.js itself from the ``plotly`` package where installed."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from .page_sections import COLOURS, num
from .text import units_of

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


DECAYING = ("none", "decaying", "hunting", "saturated")
"""The verdicts of a run step 2 reads M(Kp) from, where a result older than ``used`` has
only the verdict and ``settled`` (a saturated limit cycle then counts among them)."""


def _used(r: Mapping[str, Any]) -> bool:
    """Whether step 2 read this run of the scan (:func:`pilead_fmi.step_figures.m_branches`)."""
    if "used" in r:
        return bool(r["used"])
    return bool(r.get("settled")) and r.get("verdict") in DECAYING


def _overshoot_plot(data: Mapping[str, Any]) -> dict[str, Any] | None:
    """Fig. 7 to hover: M(Kp)'s two branches, the runs left out, the band, the target, where
    M crosses it on the high-gain branch (eq. 3.3a), and the chosen Kp's measured M."""
    from .step_figures import crossing, split_branches

    scan = data.get("kp_scan") or []
    if not scan:
        return None
    U, Y = units_of(data.get("plant"))
    st = data.get("settings") or {}
    lo, hi = st.get("overshoot_band") or (30.0, 40.0)
    target = st.get("overshoot_target", 35.0)
    about = {(r["Kp"], r["M"]): f"experiment {r['index']}: {r['verdict']}, settled "
                                 f"{num(r['settled'])}" for r in scan}
    hover = "Kp %{x:.4g}<br>M %{y:.3g} %<br>%{text}<extra>%{fullData.name}</extra>"
    colour = COLOURS.get("PI", "#1f77b4")

    def points(pts: Sequence[tuple[float, float]], name: str, **style: Any) -> dict[str, Any]:
        return {"x": [p[0] for p in pts], "y": [p[1] for p in pts], "name": name,
                "text": [about.get(p, "") for p in pts], "hovertemplate": hover,
                "type": "scatter", **style}

    low, high = split_branches([(r["Kp"], r["M"]) for r in scan
                                if _used(r) and r["M"] is not None])
    series = []
    if len(low) > 1:
        series.append(points(low, "M(Kp), low-gain branch", mode="lines+markers",
                             line={"color": colour, "dash": "dash"},
                             marker={"color": "white", "line": {"color": colour, "width": 1}}))
    if high:
        series.append(points(high, "M(Kp), high-gain branch (chosen on)", mode="lines+markers",
                             line={"color": colour}, marker={"color": colour}))
    left = [(r["Kp"], r["M"]) for r in scan if not _used(r) and r["M"] is not None]
    if left:
        series.append(points(left, "did not settle (left out)", mode="markers",
                             marker={"color": "gray", "symbol": "x", "size": 8}))
    kps = [r["Kp"] for r in scan]
    x0, x1 = min(kps) / 1.05, max(kps) * 1.05
    series.append({"x": [x0, x1, x1, x0, x0], "y": [lo, lo, hi, hi, lo], "type": "scatter",
                   "mode": "lines", "fill": "toself", "fillcolor": "rgba(0,128,0,0.15)",
                   "line": {"width": 0}, "hoverinfo": "skip",
                   "name": f"M band [{lo:g}, {hi:g}] %"})
    series.append({"x": [x0, x1], "y": [target, target], "type": "scatter", "mode": "lines",
                   "line": {"color": "green", "width": 1}, "hoverinfo": "skip",
                   "name": f"target M = {target:g} %"})
    cross = crossing([p[0] for p in high], [p[1] for p in high], target)
    if cross is not None:
        series.append({"x": [cross], "y": [target], "type": "scatter", "mode": "markers",
                       "marker": {"color": "black", "symbol": "x-thin", "size": 14,
                                  "line": {"width": 2}},
                       "name": f"M crosses {target:g} % at Kp = {cross:.4g}",
                       "hovertemplate": "M crosses the target at Kp %{x:.4g}<extra></extra>"})
    if data.get("Kp") is not None and data.get("M") is not None:
        series.append({"x": [data["Kp"]], "y": [data["M"]], "type": "scatter",
                       "mode": "markers", "marker": {"color": "rgba(0,0,0,0)", "size": 14,
                                                     "line": {"color": "red", "width": 1.5}},
                       "name": f"chosen Kp = {data['Kp']:.4g}: measured M = {data['M']:.1f} %",
                       "hovertemplate": "chosen Kp %{x:.4g}<br>measured M %{y:.3g} %"
                                        "<extra></extra>"})
    # the scan's start, Kp_bar (the runs in the order run)
    shapes = [{"type": "line", "yref": "paper", "y0": 0, "y1": 1, "x0": kps[0], "x1": kps[0],
               "line": {"color": "gray", "dash": "dot", "width": 1}}]
    xaxis: dict[str, Any] = {"title": {"text": f"Kp [{U}/{Y}]"}}
    if max(kps) > 4 * min(kps):
        xaxis["type"] = "log"  # a full scan spans a decade and more (as Fig. 7)
    return {"data": series, "layout": {
        "title": {"text": f"Overshoot M over Kp (Fig. 7; dotted: Kp_bar = {kps[0]:.4g}, the "
                          "scan's start)"}, "height": 460, "xaxis": xaxis,
        "yaxis": {"title": {"text": "M [%]"}}, "shapes": shapes,
        "legend": {"orientation": "h", "y": -0.28}}}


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
        text = [f"coherence {p.get('coherence', 0):.3g}, SNR {num(p.get('snr'), 3)}"
                + ("" if p.get("used") else " (left out)") for p in pts]
        sym = ["circle" if p.get("used") else "circle-open" for p in pts]
        common = {"x": w, "type": "scatter", "mode": "lines+markers", "legendgroup": name,
                  "text": text, "marker": {"color": c, "symbol": sym, "size": 5},
                  "line": {"color": c, "width": 1}}
        hov = "omega %{x:.4g} rad/s<br>%{y:.3g}<br>%{text}<extra>" + name + "</extra>"
        series.append({**common, "y": mag, "name": f"{name} |L|", "hovertemplate": hov})
        series.append({**common, "y": phase, "name": f"{name} arg L", "yaxis": "y2",
                       "showlegend": False, "hovertemplate": hov})
        series.append({**common, "y": S, "name": f"{name} |S| (Ms {num(m.get('ms'), 3)})",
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
