"""The discrete controller as C99: a header and a source, no allocation, no libm (only the
INFINITY macro of math.h where a limit is absent), a state struct, ``init``, ``reset`` and
``step(e) -> u``.

The coefficients are written as the shortest decimals that read back to the same doubles,
and ``step`` does the kernel's operations in the kernel's order: compiled without
floating-point contraction (``-std=c99`` does so; or ``-ffp-contract=off``), it gives the
bits of the tool's own loop.
"""

from __future__ import annotations

import math
from pathlib import Path

from .. import __version__
from .discrete import DiscreteDesign

__all__ = ["c_number", "c_prefix", "c_sources", "write_c"]


def c_prefix(d: DiscreteDesign) -> str:
    """The C identifier prefix of a controller: ``pilead_pi_lead`` for the PI-Lead."""
    return "pilead_" + d.name.lower().replace("-", "_")


def c_number(x: float) -> str:
    if math.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    text = repr(float(x))
    return text if any(c in text for c in ".en") else text + ".0"


def _vector(v) -> str:
    return "{" + ", ".join(c_number(x) for x in v) + "}" if len(v) else "{0.0}"


def c_sources(d: DiscreteDesign, session: str | None = None) -> tuple[str, str]:
    """(header, source) text of the controller ``d``."""
    p = c_prefix(d)
    P = p.upper()
    n = d.order
    size = max(n, 1)  # C99 has no arrays of size zero (a P controller has no state)
    where = f" of session {session}" if session else ""
    warp = f", prewarped at {d.prewarp_hz:g} Hz" if d.prewarp_hz else ""
    aw = {"back-calculation": f"back-calculation, gain {d.aw_gain:g}: "
                              "x <- A x + B e + Kaw (u_sat - u)",
          "clamping": "clamping: x holds while u_sat != u and (u - u_sat) e > 0",
          "none": "none: x <- A x + B e"}[d.anti_windup]
    header = f"""\
/*
 * {d.name} controller{where}, exported by pilead-fmi {__version__}.
 * {d.controller.equation()}
 * Discretised by Tustin{warp} at {d.rate:g} Hz (dt = {d.dt!r} s), order {n}.
 *
 *   e = r - y
 *   u = C x + D e + u_ff,  u_sat = min(max(u, u_min), u_max)
 *   anti-windup {aw}
 *
 * Call {p}_step(&state, e) once per sample, at {d.rate:g} Hz; it returns u_sat. No
 * allocation, no libm. Compile without floating-point contraction (-std=c99 does, or
 * -ffp-contract=off) for the same bits as pilead-fmi's own loop.
 */
#ifndef {P}_H
#define {P}_H

#define {P}_ORDER {n}
#define {P}_RATE {c_number(d.rate)}
#define {P}_DT {c_number(d.dt)}

/* The coefficients: {p}_design holds the exported ones; a copy with other values (limits,
 * a retuned design) runs through {p}_step_with(). */
typedef struct {{
    int order;
    double A[{size}][{size}];
    double B[{size}];
    double C[{size}];
    double D;
    double Kaw[{size}];
    double u_ff;
    double u_min;
    double u_max;
    int clamping;
}} {p}_coeffs;

typedef struct {{
    double x[{size}];
}} {p}_state;

extern const {p}_coeffs {p}_design;

void {p}_init({p}_state *s);
void {p}_reset({p}_state *s);
double {p}_step({p}_state *s, double e);
double {p}_step_with(const {p}_coeffs *c, {p}_state *s, double e);

#endif
"""
    A = "{" + ", ".join(_vector(row) for row in d.A) + "}" if n else "{{0.0}}"
    infinite = any(math.isinf(v) for v in (d.u_min, d.u_max))
    source = f"""\
/* {d.name} controller{where}: see {p}.h. */
{"#include <math.h> /* INFINITY only: an absent limit */" + chr(10) if infinite else ""}\
#include "{p}.h"

const {p}_coeffs {p}_design = {{
    {n},
    {A},
    {_vector(d.B)},
    {_vector(d.C)},
    {c_number(d.D)},
    {_vector(d.Kaw)},
    {c_number(d.u_ff)},
    {c_number(d.u_min)},
    {c_number(d.u_max)},
    {1 if d.anti_windup == "clamping" else 0},
}};

void {p}_reset({p}_state *s) {{
    for (int i = 0; i < {size}; i++) s->x[i] = 0.0;
}}

void {p}_init({p}_state *s) {{ {p}_reset(s); }}

double {p}_step_with(const {p}_coeffs *c, {p}_state *s, double e) {{
    double xn[{size}];
    double u = c->D * e;
    for (int i = 0; i < c->order; i++) u += c->C[i] * s->x[i];
    u += c->u_ff;
    double above = c->u_min > u ? c->u_min : u; /* max(u, u_min) */
    double u_sat = c->u_max < above ? c->u_max : above; /* min(., u_max) */
    if (c->clamping && u_sat != u && (u - u_sat) * e > 0.0) return u_sat; /* states hold */
    for (int i = 0; i < c->order; i++) {{
        double acc = c->B[i] * e + c->Kaw[i] * (u_sat - u);
        for (int j = 0; j < c->order; j++) acc += c->A[i][j] * s->x[j];
        xn[i] = acc;
    }}
    for (int i = 0; i < c->order; i++) s->x[i] = xn[i];
    return u_sat;
}}

double {p}_step({p}_state *s, double e) {{ return {p}_step_with(&{p}_design, s, e); }}
"""
    return header, source


def write_c(d: DiscreteDesign, folder: Path, session: str | None = None) -> list[Path]:
    """Write ``<prefix>.h`` and ``<prefix>.c`` into ``folder``; returns their paths."""
    header, source = c_sources(d, session)
    p = c_prefix(d)
    folder.mkdir(parents=True, exist_ok=True)
    h, c = folder / f"{p}.h", folder / f"{p}.c"
    h.write_text(header)
    c.write_text(source)
    return [h, c]
