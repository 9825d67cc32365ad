"""The terminal's tables: Table 1, M(Kp), the controllers in the paper's notation, the
metrics of Section 4, the measured margins and the plant time, all read from the result
JSON alone (so that replay, batch and a user's own code print the same), in the plant's
units. Light: it imports neither numpy nor matplotlib, so that ``inspect`` starts at once.

Also the one escape of every string an FMU hands us (:func:`printable`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

__all__ = ["bench_text", "one_line", "plus_minus", "printable", "robustness_text", "table",
           "text_report", "units_of"]


def printable(text: str, keep: str = "") -> str:
    r"""``text`` with every character a terminal would not show as itself written as its
    escape: control characters (``\n``, ``\x1b``), bidi overrides and isolates (U+202A-U+202E,
    U+2066-U+2069), zero-width and other format characters (U+200B-U+200D, U+2060, U+FEFF),
    line separators. The one function every string from an FMU (its variable names,
    descriptions, units, messages, prints) goes through before a terminal, a report, JUnit or
    a log line: a name holding a newline would print a forged line of its own, one holding
    U+202E shows ``y\u202egnp.exe`` as ``yexe.png``, a colour code makes JUnit invalid XML.

    ``keep`` holds characters left as they are (``"\n\t"`` in a report's multi-line body).

    Examples
    --------
    >>> printable("y\u202egnp.exe")
    'y\\u202egnp.exe'
    >>> printable("ok\nFAKE: error")
    'ok\\nFAKE: error'
    >>> printable("a\nb", keep="\n")
    'a\nb'
    """
    if text.isprintable():  # the common case, at C speed
        return text
    return "".join(c if c.isprintable() or c in keep else repr(c)[1:-1] for c in text)


def one_line(text: str, width: int) -> str:
    """``text`` on one line of at most ``width`` characters (cut with "..." where longer)."""
    flat = " ".join(text.split())
    if len(flat) <= width:
        return flat
    return flat[:max(width - 3, 0)].rstrip() + "..."


def units_of(plant: dict[str, Any] | None) -> tuple[str, str]:
    """The input's and the output's unit of a result JSON's plant (V and m where unknown)."""
    units = (plant or {}).get("units") or {}
    return units.get("input") or "V", units.get("output") or "m"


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
    U, Y = units_of(data.get("plant"))
    parts = []
    for section in TEXT_SECTIONS:
        parts += section(data, U, Y)
    return "\n\n".join(parts) + "\n"


def _loop_gain_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """Section 2: the search for the loop gain k, and the k the steps use."""
    gain = f"{U}/{Y}"
    parts = []
    if data.get("k_search"):
        rows = [(r["Kp"], r["M"], r["verdict"]) for r in data["k_search"]]
        parts.append(table((f"k [{gain}]", "M [%]", "verdict"), rows,
                           "Section 2: the loop gain k, P control"))
    if "Kp_bar" in data:
        parts.append(f"loop gain k = Kp_bar = {data['Kp_bar']:.4g} {gain} "
                     f"({data['kp_bar_source']})")
    return parts


def _ti_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """Table 1: step 1, the integrator time (eq. 3.2)."""
    if "ti_search" not in data:
        return []
    # An aborted run (ended once decided) read no oscillation either: '-', not 0.
    rows = [(r["omega_pi"], r["omega_osc"] if r["verdict"] != "none" and r["omega_osc"] else None,
             r["verdict"], r["growth"]) for r in data["ti_search"]]
    return [table(("omega_pi [rad/s]", "omega_osc [rad/s]", "verdict", "growth/cycle"),
                  rows, "Table 1: step 1, integrator time (Kp = Kp_bar; '-': no "
                  "oscillation)"),
            f"ultimate 1/Ti_bar = {data['omega_pi_bar']:.4g} rad/s, omega_gc_bar = "
            f"{data['omega_gc_bar']:.4g} rad/s  ->  Ti = {data['Ti']:.4g} s (eq. 3.2)"]


def _gain_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """Fig. 7: step 2, the overshoot M over Kp, and the Kp chosen (eqs. 3.4-3.5)."""
    if "kp_scan" not in data:
        return []
    gain = f"{U}/{Y}"
    rows = [(r["Kp"], r["M"], r["verdict"], "yes" if r["settled"] else "no")
            for r in sorted(data["kp_scan"], key=lambda r: r["Kp"])]
    parts = [table((f"Kp [{gain}]", "M [%]", "verdict", "settled"), rows,
                   "Fig. 7: step 2, overshoot M(Kp)"),
             f"Kp = {data['Kp']:.4g} {gain} with M = {data['M']:.3g} %  ->  zeta = "
             f"{data['zeta']:.3f}, phi_m = {data['phi_m_deg']:.1f} deg (paper's estimate, "
             "eqs. 3.4-3.5)"]
    if data.get("gain_note"):
        parts.append(f"note: {data['gain_note']}")
    return parts


def _zn_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """The ultimate point of the Ziegler-Nichols baseline."""
    if "zn" not in data:
        return []
    z = data["zn"]
    return [f"Ziegler-Nichols: Ku = {z['Ku']:.4g} {U}/{Y}, Tu = {z['Tu']:.4g} s"]


def _controllers_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """The controllers in the paper's notation."""
    if not data.get("controllers"):
        return []
    named = data["controllers"]
    pad = max(len(n) for n in named) + 1
    return ["\n".join(["Controllers:"] + [f"  {n + ':':<{pad}} {v['equation']}"
                                          for n, v in named.items()])]


def _evaluation_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """Section 4: the response and the control effort of every comparison run."""
    if not data.get("evaluation"):
        return []
    step_rows, u_rows = [], []
    for e in data["evaluation"]:
        m = e["metrics"]
        d = m.get("disturbance") or {}
        key = (e["controller"], e["x_ref"], "yes" if e["disturbance"] else "")
        if e["verdict"] in NOT_STABLE:  # no metric of a run that did not stay stable
            step_rows.append((*key, e["verdict"], *[None] * 9))
        else:
            step_rows.append((*key, "", m["overshoot"], m["rise_time"], m["settling_time_2"],
                              m["settling_time_5"], m["steady_state_error"], m["iae"],
                              d.get("peak_pressed"), d.get("peak_released"),
                              d.get("recovery_time")))
        u_rows.append((*key, m["u_peak"], m["u_tv"], m["u_noise"], m["sat_fraction"]))
    head = ("controller", f"x_ref [{Y}]", "dist")
    return [table((*head, "run", "M [%]", "t_r [s]", "t_s2 [s]", "t_s5 [s]",
                   f"e_ss [{Y}]", f"IAE [{Y} s]", f"pressed [{Y}]", f"released [{Y}]",
                   "recovery [s]"),
                  step_rows, "Section 4: the response (t_s '-': not settled; run: a "
                  "run that did not stay stable, whose response has no metrics; "
                  "disturbance: peak deviation while pressed and after release)"),
            table((*head, f"|u| max [{U}]", f"TV(u) [{U}]", f"u noise [{U}]",
                   "saturated"),
                  u_rows, "Section 4: the control effort (Fig. 10)")]


def _paper_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """The paper's numbers beside this run's, on the paper's actuator."""
    if data.get("plant", {}).get("name") != "vcm_actuator" or "Kp" not in data:
        return []
    from .paper import comparison

    return [table(("", "paper", "pilead-fmi", "difference"), comparison(data),
                  "The paper (Section 4) against this run")]


def _robustness_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """The measured margins (:func:`robustness_text`)."""
    return [robustness_text(data)] if data.get("robustness") else []


def _lead_noise_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """What the Lead does to the noise in u at rest."""
    if not data.get("lead_noise"):
        return []
    n = data["lead_noise"]
    return [f"Lead noise: u noise at rest {n['u_noise_PI']:.3g} {U} (PI) -> "
            f"{n['u_noise_PI_Lead']:.3g} {U} (PI-Lead), x{n['ratio']:.3g}"]


def _verdicts_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """The verdicts and the recommendation (:func:`verdicts_text`)."""
    return [verdicts_text(data)] if data.get("verdicts") else []


def _bench_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """The tuning methods' bench (:func:`bench_text`)."""
    return [bench_text(data)] if data.get("bench") else []


def _plant_time_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """The plant time of every step."""
    if not data.get("plant_time"):
        return []
    rows = [(step, data["experiments_by_step"][step], sec)
            for step, sec in data["plant_time"].items()]
    rows.append(("all", data["experiments"], sum(data["plant_time"].values())))
    return [table(("step", "experiments", "plant time [s]"), rows,
                  "Plant time (what a slow FMU or a real axis pays for)")]


def _unfinished_text(data: dict[str, Any], U: str, Y: str) -> list[str]:
    """The parts of the procedure that did not finish."""
    unfinished = [p for p, done in (data.get("completed_parts") or {}).items() if not done]
    if not unfinished:
        return []
    where = "see the error below" if data.get("error") else \
        "the verdicts say which loop was not measured"
    return [f"not finished: {', '.join(unfinished)} ({where})"]


TEXT_SECTIONS = (_loop_gain_text, _ti_text, _gain_text, _zn_text, _controllers_text,
                 _evaluation_text, _paper_text, _robustness_text, _lead_noise_text,
                 _verdicts_text, _bench_text, _plant_time_text, _unfinished_text)
"""The sections of :func:`text_report`, in the order printed; each gives its parts (none
where the result holds no data of it), from the result JSON and the units of u and y."""


NOT_STABLE = ("aborted", "diverging", "permanent")
"""Run verdicts of a loop that did not stay stable (pilead_fmi.tuning.verdicts)."""


def verdicts_text(data: dict[str, Any]) -> str:
    """The verdict on every controller, the paper's Lead and PI beside the ones run where
    they were guarded, and the controller recommended."""
    rows = [(name, v["verdict"], v["why"]) for name, v in data["verdicts"].items()]
    out = [table(("controller", "verdict", "why"), rows,
                 "Verdicts (docs/verdicts.md; the ZN-PID is a baseline, never recommended)")]
    lp, guard = data.get("lead_paper"), data.get("lead_guard")
    if lp and guard and not lp.get("run"):
        out.append(f"the paper's Lead: {lp['equation'].split(',  ')[-1]}; {guard['why']}")
    room = data.get("room")
    if room:
        out.append(f"PI with room: {room['why']}")
    rec = data.get("recommended")
    if rec is not None:
        name = rec["controller"]
        out.append(f"recommended: {name}: {rec['why']}" if name else
                   f"recommended: none: {rec['why']}")
    return "\n".join(out)


def plus_minus(value: float | None, sd: float | None, digits: int = 3) -> str:
    """``value +- sd``, both to the decimal of the deviation's second digit (2.004 +- 0.048,
    41.4 +- 1.3); the value alone, to ``digits`` digits, where ``sd`` is below half its last
    digit (a deviation the shown digits do not reach says nothing)."""
    if value is None:
        return "-"
    text = f"{value:.{digits}g}"
    if sd is None or not math.isfinite(sd) or sd <= 0 or value == 0:
        return text
    last = 10 ** (math.floor(math.log10(abs(value))) - digits + 1)
    if sd < 0.5 * last:
        return text
    # value and deviation to the same decimal: two digits of the deviation
    places = max(0, 1 - math.floor(math.log10(sd)))
    return f"{value:.{places}f} +- {sd:.{places}f}"


def robustness_text(data: dict[str, Any]) -> str:
    """The measured margins beside the paper's estimate from the overshoot."""
    rob = data["robustness"]
    pm = plus_minus
    rows = [(name, pm(m["pm_deg"], m["pm_deg_sd"]), pm(m["gm_db"], m["gm_db_sd"]),
             pm(m["ms"], m["ms_sd"]), pm(m["delay_margin_s"], m["delay_margin_s_sd"]),
             pm(m["omega_c"], m["omega_c_sd"]), f"{m['phi_m_from_M_deg']:.3g}",
             f"{m['points_used']}/{len(m['points'])}", f"{100 * m['distortion']:.2g}")
            for name, m in rob.items()]
    out = [table(("loop", "pm [deg]", "gm [dB]", "Ms", "delay margin [s]", "omega_c [rad/s]",
                  "phi_m(M) [deg]", "points", "distortion [%]"), rows,
                 "Robustness, measured: a multisine w added to u at the operating point, "
                 "L = 1/S - 1 from S = U/W\n(+-: one standard deviation of the estimate "
                 "from the sensor noise and the plant's distortion at this\namplitude, "
                 "where it reaches the digits shown; not the spread over amplitudes or "
                 "operating points;\nphi_m(M): the paper's estimate from the overshoot, "
                 "eqs. 3.4-3.5)")]
    U, _ = units_of(data.get("plant"))
    out.append("excitation: " + ", ".join(f"{n} {m['amplitude']:.3g} {U} a tone" for n, m in
                                          rob.items())
               + f"; plant time {sum(m['duration'] for m in rob.values()):.3g} s")
    pi = rob.get("PI")
    if pi and pi["pm_deg"] is not None:
        out.append(f"the paper (Section 3.2): M = {pi['M']:.3g} % in [30, 40] % stands for a "
                   f"phase margin of {pi['phi_m_from_M_deg']:.3g} deg; measured on the PI loop: "
                   f"{plus_minus(pi['pm_deg'], pi['pm_deg_sd'])} deg")
    return "\n".join(out)


def bench_text(data: dict[str, Any]) -> str:
    """The bench (``--baselines``): every method's plant time to tune, measured margins, step
    overshoot, and the press's IAE and the u noise against the paper's PI's; then why a
    method gave no controller."""
    U, Y = units_of(data.get("plant"))
    rows = [(name, b["plant_seconds"], b["pm_deg"], b["gm_db"], b["ms"], b["overshoot"],
             b["load_iae_ratio"], b["u_noise_ratio"], b.get("verdict"))
            for name, b in data["bench"].items()]
    out = [table(("method", "plant s to tune", "pm [deg]", "gm [dB]", "Ms", "overshoot [%]",
                  "load IAE / PI", "u noise / PI", "verdict"), rows,
                 "The bench: each method tuned on this plant, evaluated as the paper's "
                 "controllers\n(margins measured; overshoot the median of the comparison's "
                 "steps; '-': not measured)")]
    relay = (data.get("baselines") or {}).get("relay")
    if relay:
        out.append(f"relay: d = {relay['d']:.3g} {U}, h = {relay['h']:.3g} {Y}, a = "
                   f"{relay['a']:.3g} {Y}: Ku = {relay['Ku']:.4g} {U}/{Y}, Tu = "
                   f"{relay['Tu']:.4g} s ({relay['plant_seconds']:.3g} s)")
    for name, b in (data.get("baselines") or {}).items():
        if name != "relay" and b.get("error"):
            out.append(f"{name}: {b['error']}")
    return "\n".join(out)
