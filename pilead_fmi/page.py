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

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

# The sections and the plots live in their own modules; their names stay importable here.
from .page_plots import plotly_js, plots, trace_data
from .page_sections import (  # noqa: F401
    COLOURS,
    Raw,
    decisions_html,
    esc,
    figures_html,
    headline_html,
    html_table,
    num,
    paper_html,
    plant_html,
    tables_html,
    verdicts_html,
    wiring,
)
from .text import text_report

__all__ = ["REPORT_NAME", "batch_page", "plotly_js", "session_page", "write_session_page"]

REPORT_NAME = "report.html"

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
             f'{num(session.get("wall_time"), 3)} s, pilead-fmi '
             f'{esc(data.get("tool_version", "?"))}, {num(data.get("experiments"))} '
             f'experiments; <span class="{cls}">{esc(status)}</span></p>',
             verdicts_html(data), "<h2>Result</h2>", headline_html(data), paper_html(data),
             "<!--PLOTS-->", figures_html(folder), "<h2>Tables</h2>", tables_html(data),
             _terminal(data),
             decisions_html(data), plant_html(data, meta)]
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
            f"{esc(session.get('id', ''))}: {num(data.get('experiments'))} experiments, "
            f"{esc(status)}" + (f"; <code>{esc(folder / REPORT_NAME)}</code>"
                                if folder is not None and (folder / REPORT_NAME).is_file()
                                else "") + "</p>")
    parts = [head, verdicts_html(data), headline_html(data), paper_html(data), figures_html(folder)]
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
        sid = (Raw(f'<a href="{esc(page.as_posix())}">{esc(s["id"])}</a>')
               if (out / page).is_file() else s["id"])
        v = s.get("values") or {}
        verdicts = s.get("verdicts") or {}
        vtext = ", ".join(f"{k} {x}" for k, x in verdicts.items())
        status = s["status"] + (f" ({s['error_kind']})" if s.get("error_kind") else "")
        rows.append((sid, Raw(f'<span class="{"ok" if s["status"] == "pass" else "bad"}">'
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
