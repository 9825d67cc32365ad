"""The reports of a batch, for people and for CI: summary.json, summary.csv, summary.md
(also appended to ``$GITHUB_STEP_SUMMARY``), junit.xml (GitLab and GitHub test reports)
and report.html (a row per scenario, linked to its session's report.html).

All of them are written from the batch summary alone (:func:`batch_summary`), which holds
every scenario's summary in matrix order.
"""

from __future__ import annotations

import csv
import io
import json
import os
import socket
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from .. import __version__
from ..errors import CANNOT_FINISH, CRITERIA_FAILED, CannotFinish, printable
from ..outputs import write_whole
from .matrix import Matrix

SUMMARY_SCHEMA = 1
"""Version of summary.json's layout."""


def exit_code(summaries: Sequence[Mapping[str, Any]]) -> int:
    """3 when a scenario crashed, timed out or raised; else 1 when a criterion failed; else 0."""
    if any(s["status"] == "error" for s in summaries):
        return CANNOT_FINISH
    if any(s["status"] == "fail" for s in summaries):
        return CRITERIA_FAILED
    return 0


def batch_summary(matrix: Matrix, summaries: Sequence[dict[str, Any]], started: str,
                  wall_time: float, where: str, slots: int, timeout: float) -> dict[str, Any]:
    """summary.json: everything about the batch and every scenario, in matrix order."""
    ordered = sorted(summaries, key=lambda s: s["index"])
    counts = {"scenarios": len(ordered),
              **{k: sum(s["status"] == v for s in ordered)
                 for k, v in (("passed", "pass"), ("failed", "fail"), ("errors", "error"))}}
    return {"schema_version": SUMMARY_SCHEMA, "tool_version": __version__,
            "interrupted": next((s["reason"] for s in ordered
                                 if s["error_kind"] == "interrupted"), None) is not None,
            "matrix": str(matrix.path), "matrix_sha256": matrix.sha256,
            "out": str(Path(matrix.scenarios[0].out)) if matrix.scenarios else "",
            "started": started, "wall_time": wall_time, "executor": where, "slots": slots,
            "timeout": timeout, "counts": counts, "exit_code": exit_code(ordered),
            "scenarios": ordered}


VALUE_COLUMNS = ("Ti", "Kp", "M", "phi_m_deg", "tau", "Ku", "Tu", "experiments",
                 "pi_pm_deg", "pi_gm_db", "pi_ms", "lead_pm_deg", "lead_gm_db", "lead_ms",
                 "pid_pm_deg", "pid_gm_db", "pid_ms")
"""The summary's values in summary.csv: the tuned numbers and the measured margins."""

BENCH_COLUMNS = ("plant_seconds", "pm_deg", "ms", "overshoot", "verdict")
"""The columns of each bench method (``--baselines``) in summary.csv and summary.md."""


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def csv_text(report: Mapping[str, Any]) -> str:
    """One row per scenario; axis columns are ``axis.NAME``."""
    scen = report["scenarios"]
    axes = list(dict.fromkeys(k for s in scen for k in s["axes"]))
    methods = list(dict.fromkeys(m for s in scen for m in s.get("bench") or {}))
    bench = [(m, k) for m in methods for k in BENCH_COLUMNS]
    head = ["id", "status", "error_kind", "procedure", "plant", "seed",
            *(f"axis.{a}" for a in axes), *VALUE_COLUMNS, "verdicts", "recommended",
            *(f"bench.{m}.{k}" for m, k in bench), "criteria_passed",
            "criteria_total", "reason", "wall_time", "folder"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for s in scen:
        crit = s["criteria"]
        w.writerow([s["id"], s["status"], s["error_kind"] or "", s["procedure"], s["plant"],
                    s["seed"], *(_cell(s["axes"].get(a)) for a in axes),
                    *(_cell(s["values"].get(k)) for k in VALUE_COLUMNS),
                    _verdicts(s), _cell(s.get("recommended")),
                    *(_cell(((s.get("bench") or {}).get(m) or {}).get(k)) for m, k in bench),
                    sum(c["passed"] for c in crit), len(crit), printable(s["reason"] or ""),
                    f"{s['wall_time']:.3f}", s["folder"]])
    return buf.getvalue()


def _verdicts(s: Mapping[str, Any]) -> str:
    """A scenario's verdicts as ``PI ok; PI-Lead fragile`` (empty where none)."""
    return "; ".join(f"{k} {v}" for k, v in (s.get("verdicts") or {}).items())


STATUS_MARK = {"pass": "✅ pass", "fail": "❌ fail", "error": "💥 error"}


def _bench_markdown(scenarios: Sequence[Mapping[str, Any]], esc: Any) -> list[str]:
    """The bench's table where scenarios ran methods beside the paper's: per scenario and
    method, the plant seconds to tune, the measured pm and Ms, the median step overshoot,
    the verdict."""
    rows = [(s["id"], m, b) for s in scenarios for m, b in (s.get("bench") or {}).items()]
    if not rows:
        return []
    out = ["", "| scenario | method | plant s | pm [deg] | Ms | overshoot [%] | verdict |",
           "|---|---|---:|---:|---:|---:|---|"]
    out += [f"| {esc(i)} | {esc(m)} | {esc(_fmt(b.get('plant_seconds')))} | "
            f"{esc(_fmt(b.get('pm_deg')))} | {esc(_fmt(b.get('ms')))} | "
            f"{esc(_fmt(b.get('overshoot')))} | {esc(b.get('verdict') or '')} |"
            for i, m, b in rows]
    return out


def markdown(report: Mapping[str, Any]) -> str:
    """summary.md: the counts, a table of the scenarios, and what failed."""
    c = report["counts"]
    name = Path(report["matrix"]).name
    # The gains' unit in the header where the scenarios share one, else in each cell.
    units = {s.get("gain_unit") for s in report["scenarios"] if s.get("gain_unit")}
    head = f" [{units.pop()}]" if len(units) == 1 else ""

    def esc(text: Any) -> str:
        return printable(_cell(text).replace("|", "\\|").replace("\n", " "))

    lines = [f"### pilead-fmi batch: {name}", "",
             f"**{c['scenarios']} scenarios: {c['passed']} passed, {c['failed']} failed, "
             f"{c['errors']} errors** (exit {report['exit_code']}; {report['wall_time']:.1f} s "
             f"on {report['executor']}, {report['slots']} slots)", "",
             f"| scenario | status | Ti [s] | Kp{head} | M [%] | Ku{head} | pm PI / PI-Lead "
             "[deg] | Ms PI / PI-Lead | verdicts | criteria | note |",
             "|---|---|---:|---:|---:|---:|---:|---:|---|---|---|"]
    for s in report["scenarios"]:
        v, crit = s["values"], s["criteria"]
        status = STATUS_MARK[s["status"]] + (f" ({s['error_kind']})" if s["error_kind"] else "")
        ok = f"{sum(x['passed'] for x in crit)}/{len(crit)}" if crit else "-"
        unit = None if head else s.get("gain_unit")
        lines.append(f"| {esc(s['id'])} | {status} | {esc(_fmt(v.get('Ti')))} | "
                     f"{esc(_fmt(v.get('Kp'), unit))} | {esc(_fmt(v.get('M')))} | "
                     f"{esc(_fmt(v.get('Ku'), unit))} | "
                     f"{esc(_pair(v.get('pi_pm_deg'), v.get('lead_pm_deg'), '.3g'))} | "
                     f"{esc(_pair(v.get('pi_ms'), v.get('lead_ms'), '.3g'))} | "
                     f"{esc(_verdicts(s))} | {ok} | {esc(s['reason'] or '')} |")
    lines += _bench_markdown(report["scenarios"], esc)
    bad = [s for s in report["scenarios"] if s["status"] != "pass"]
    if bad:
        lines += ["", "<details><summary>failures and errors</summary>", ""]
        for s in bad:
            lines.append(f"- **{esc(s['id'])}**: {esc(s['reason'])}")
            lines += [f"  - ❌ {esc(x['message'])}" for x in s["criteria"] if not x["passed"]]
        lines += ["", "</details>"]
    return "\n".join(lines) + "\n"


def _pair(a: Any, b: Any, form: str) -> str:
    if a is None and b is None:
        return ""
    return " / ".join("-" if v is None else format(v, form) for v in (a, b))


def _fmt(v: Any, unit: str | None = None) -> str:
    text = f"{v:.4g}" if isinstance(v, float) else _cell(v)
    return f"{text} {unit}" if unit and v is not None else text


def _attachment(out: Path, rel: str) -> str:
    """A path GitLab can resolve: relative to the job's folder (the project root) when the
    file lies inside it, else absolute."""
    full = (out / rel).resolve()
    try:
        return str(full.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(full)


def junit(report: Mapping[str, Any]) -> ET.ElementTree:
    """junit.xml: one testsuite, one testcase per scenario; a failed criterion is a
    failure, a crash, timeout or exception an error; the log path in system-out."""
    c = report["counts"]
    out = Path(report["out"])
    stem = Path(report["matrix"]).stem
    total_time = f"{report['wall_time']:.3f}"
    root = ET.Element("testsuites", name="pilead-fmi batch", tests=str(c["scenarios"]),
                      failures=str(c["failed"]), errors=str(c["errors"]), time=total_time)
    suite = ET.SubElement(root, "testsuite", name=f"pilead-fmi batch {stem}",
                          tests=str(c["scenarios"]), failures=str(c["failed"]),
                          errors=str(c["errors"]), skipped="0", time=total_time,
                          timestamp=report["started"], hostname=socket.gethostname())
    for s in report["scenarios"]:
        case = ET.SubElement(suite, "testcase", name=s["id"], classname=f"pilead-fmi.{stem}",
                             time=f"{s['wall_time']:.3f}")
        checks = [("PASS " if x["passed"] else "FAIL ") + f"{x['criterion']}: {x['message']}"
                  for x in s["criteria"]]
        if s["status"] == "error":
            e = ET.SubElement(case, "error", message=s["reason"] or "error",
                              type=s["error_kind"] or "error")
            e.text = "\n".join([s["reason"] or "", *([s["stderr_tail"]] if s["stderr_tail"]
                                                     else [])])
        elif s["status"] == "fail":
            failed = [x["message"] for x in s["criteria"] if not x["passed"]]
            f = ET.SubElement(case, "failure", message="; ".join(failed), type="criterion")
            f.text = "\n".join(checks)
        text = checks + [f"{k} = {_cell(v)}" for k, v in s["values"].items()]
        # GitLab links the first attachment: for an error the stack, else the session log
        first = ("stderr_log", "log_file") if s["status"] == "error" else ("log_file",
                                                                         "stderr_log")
        log = s[first[0]] or s[first[1]] or s["result_json"]
        if log:
            text.append(f"[[ATTACHMENT|{_attachment(out, log)}]]")
        ET.SubElement(case, "system-out").text = "\n".join(text)
    for el in root.iter():  # what an FMU wrote may hold characters XML cannot carry
        el.text = printable(el.text, keep="\n\t") if el.text else el.text
        for k, v in el.attrib.items():
            el.set(k, printable(v))
    tree = ET.ElementTree(root)
    ET.indent(tree)
    return tree


REPORT_RESERVE = (64 << 10, 16 << 10)
"""Bytes held on --out's disk for the four reports while the scenarios' logs grow: a base
and a part per scenario (a scenario takes 2-4 kB across them)."""


def reserve_reports(out: Path, scenarios: int) -> Path | None:
    """Room for the reports held in ``out`` now (:func:`pilead_fmi.outputs.reserve`), given
    back to them by :func:`write_reports`."""
    from ..outputs import reserve

    out.mkdir(parents=True, exist_ok=True)
    base, each = REPORT_RESERVE
    return reserve(out / "reports", base + each * scenarios)


def write_reports(report: Mapping[str, Any], out: Path,
                  reserved: Path | None = None) -> list[Path]:
    """summary.json, summary.csv, summary.md (also appended to $GITHUB_STEP_SUMMARY) and
    junit.xml in ``out``, each whole or not at all; ``reserved``, the room held for them,
    is given back first. A report that cannot be written is named, with those that were,
    in one CannotFinish."""
    if reserved is not None:
        reserved.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    from ..page import batch_page  # light: neither numpy nor matplotlib

    files = [out / n for n in ("summary.json", "summary.csv", "summary.md", "junit.xml",
                               "report.html")]
    md = markdown(report)
    xml = io.BytesIO()
    junit(report).write(xml, encoding="UTF-8", xml_declaration=True)
    texts = [(json.dumps(report, indent=2, allow_nan=False) + "\n").encode(),
             csv_text(report).encode(), md.encode(), xml.getvalue(),
             batch_page(report, out).encode()]
    lost: list[tuple[Path, OSError]] = []
    for path, data in zip(files, texts, strict=True):
        try:
            write_whole(path, lambda tmp, data=data: tmp.write_bytes(data))
        except OSError as exc:
            lost.append((path, exc))
    step = os.environ.get("GITHUB_STEP_SUMMARY")
    if step:
        try:
            with open(step, "a", encoding="utf-8") as f:
                f.write(md + "\n")
        except OSError as exc:
            lost.append((Path(step), exc))
    if lost:
        written = [p.name for p in files if p not in {q for q, _ in lost}]
        why = lost[0][1].strerror or str(lost[0][1])
        raise CannotFinish(f"the batch reports could not all be written to {out} ({why}): "
                           f"lost {', '.join(str(p.name) for p, _ in lost)}; written "
                           f"{', '.join(written) or 'none'}; each scenario's result.json is "
                           "in its folder")
    return files
