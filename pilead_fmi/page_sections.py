"""The sections of report.html, each HTML from the result JSON: the verdicts, the headline,
the paper's table, the tables, the decisions, the plant and its wiring, the figures embedded;
and the small pieces they are made of (escaping, numbers, tables)."""

from __future__ import annotations

import base64
import html
import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .text import units_of

COLOURS = {"PI": "#1f77b4", "PI-Lead": "#ff7f0e", "PID": "#2ca02c"}
"""One colour per controller, those of matplotlib's C0-C2 that the figures use."""


def esc(v: Any) -> str:
    return html.escape(str(v), quote=True)


def num(v: Any, digits: int = 4) -> str:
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
        f"<td>{c if isinstance(c, Raw) else esc(num(c))}</td>" for c in r) + "</tr>"
        for r in rows)
    cap = f"<caption>{esc(caption)}</caption>" if caption else ""
    return f'<table class="{cls}">{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


class Raw(str):
    """HTML already escaped (a link in a table cell)."""


# -- the parts of a session's page ------------------------------------------------------------


def verdicts_html(data: Mapping[str, Any]) -> str:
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
            rows.append((c, Raw(f'<span class="v-{esc(word)}">{esc(word)}</span>'),
                         v.get("why", "")))
        out.append(html_table(("controller", "verdict", "why"), rows))
    return "\n".join(out)


def headline_html(data: Mapping[str, Any]) -> str:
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


def paper_html(data: Mapping[str, Any]) -> str:
    if (data.get("plant") or {}).get("name") != "vcm_actuator" or "Kp" not in data:
        return ""
    from .paper import comparison

    rows = comparison(dict(data))
    cells = [(label, paper, ours, Raw(
        f'<span class="{"ok" if "within" in diff or diff.startswith("inside") else "bad"}">'
        f"{esc(diff)}</span>")) for label, paper, ours, diff in rows]
    return ("<h2>The paper (Section 4) against this run</h2>"
            + html_table(("", "paper", "pilead-fmi", "difference"), cells))


def tables_html(data: Mapping[str, Any]) -> str:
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
            rows.append((Raw(f'<span style="color:{COLOURS.get(e["controller"], "#000")}">'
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


def decisions_html(data: Mapping[str, Any]) -> str:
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


def plant_html(data: Mapping[str, Any], meta: Mapping[str, Any] | None) -> str:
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


def figures_html(folder: Path | None) -> str:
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
