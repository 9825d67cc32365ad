"""What the paper reports for its voice-coil actuator (Ruderman 2026, Section 4), and how
close a result lands to it. The tolerances are those this project holds itself to."""

from __future__ import annotations

from typing import Any

__all__ = ["OVERSHOOT_BAND", "REPORTED", "comparison"]

# (result JSON path, label, the paper's value, relative tolerance)
REPORTED: tuple[tuple[str, str, float, float], ...] = (
    ("omega_pi_bar", "ultimate 1/Ti_bar [rad/s] (Table 1)", 32.26, 0.10),
    ("omega_gc_bar", "oscillation there omega_gc_bar [rad/s]", 20.73, 0.20),
    ("Ti", "Ti [s] (eq. 3.2)", 0.31, 0.10),
    ("Kp", "Kp [V/m] (Fig. 7, eq. 4.1)", 450.0, 0.30),
    ("lead.tau", "Lead tau [s] (eq. 4.2)", 0.031, 0.10),
    ("zn.Ku", "Ku [V/m]", 1290.0, 0.15),
    ("zn.Tu", "Tu [s]", 0.098, 0.10),
    ("zn.Kp", "ZN Kp = 0.6 Ku [V/m] (eq. 4.3)", 774.0, 0.15),
    ("zn.Ti", "ZN Ti = 0.5 Tu [s]", 0.049, 0.10),
    ("zn.Td", "ZN Td = 0.125 Tu [s]", 0.012, 0.10),
)
OVERSHOOT_BAND = (30.0, 40.0)  # eq. (3.3a), percent


def _get(data: dict[str, Any], path: str) -> Any:
    for key in path.split("."):
        if not isinstance(data, dict) or key not in data:
            return None
        data = data[key]
    return data


def comparison(result: dict[str, Any]) -> list[tuple[str, float, float | None, str]]:
    """Rows (label, paper, ours, verdict) for a result of the built-in plant."""
    rows = []
    for path, label, paper, tol in REPORTED:
        ours = _get(result, path)
        if ours is None:
            continue
        ok = abs(ours / paper - 1) <= tol
        rows.append((label, paper, ours, f"{100 * (ours / paper - 1):+.1f} % "
                     f"({'within' if ok else 'outside'} +-{100 * tol:g} %)"))
    m = result.get("M")
    if m is not None:
        lo, hi = OVERSHOOT_BAND
        rows.append(("M at the chosen Kp [%]", 35.0, m,
                     "inside [30, 40] %" if lo <= m <= hi else "outside [30, 40] %"))
    return rows
