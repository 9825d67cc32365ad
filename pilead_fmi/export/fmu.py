"""The controller FMU (FMI 2.0 and 3.0 co-simulation), built from the exported C through the
project's own FMI glue (``models/common``, :func:`pilead_fmi.build.build_fmu`).

Inputs ``r`` (the reference) and ``y`` (the measurement); outputs ``u`` (first) and ``e``;
parameters the gains in the paper's symbols, the limits, the feed-forward and the
back-calculation gain. A doStep from t to t + dt runs one sample: it reads r and y as they
were set for t, and its u is that sample's output (held over the next step, as a drive
applies a computed u). With the gains as exported the FMU runs the exported coefficients
bit for bit; with other gains it designs C(z) anew at initialisation (Tustin, the same
prewarping, in the same controllable canonical form as the export), so that a user can
retune it in another tool.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path

from ..errors import InputError
from .c_code import c_number, c_prefix, c_sources
from .discrete import DiscreteDesign

__all__ = ["GAINS", "build_controller_fmu", "model_source"]

GAINS = {"P": ("Kp",), "PI": ("Kp", "Ti"), "PI-Lead": ("Kp", "Ti", "tau", "alpha", "K_L"),
         "PID": ("Kp", "Ti", "Td")}
"""The gains each controller kind has as FMU parameters (a PID's filter stays as exported)."""

_DESCRIPTIONS = {"Kp": "Proportional gain (eq. 3.1)", "Ti": "Integrator time (eq. 3.1)",
                 "tau": "Lead time constant (eq. 3.6)", "alpha": "Lead ratio, 0 < alpha < 1",
                 "K_L": "Lead gain (eq. 3.6)", "Td": "Derivative time (eq. 4.3)"}
_BOUNDS = {"alpha": ("1e-9", "0.999999999")}

MAX_ORDER = 12
"""The highest order the FMU designs anew (a PID with an order-11 filter)."""


def _polynomials(d: DiscreteDesign) -> str:
    """C statements that set num[] and den[] (highest power first, degree nd) from the gain
    parameters: the continuous C(s) of the kind."""
    c = d.controller
    if c.kind == "P":
        return "num[0] = V(Kp); den[0] = 1.0; nd = 0;"
    pi = ("double pn[2] = {V(Kp) * V(Ti), V(Kp)}, pd[2] = {V(Ti), 0.0};")
    if c.kind == "PI":
        return pi + " conv(pn, 1, NULL, 0, num); nd = conv(pd, 1, NULL, 0, den);"
    if c.kind == "PI-Lead":
        return (pi + " double ln[2] = {V(K_L) * V(tau), V(K_L)}, "
                "ld[2] = {V(alpha) * V(tau), 1.0}; "
                "conv(pn, 1, ln, 1, num); nd = conv(pd, 1, ld, 1, den);")
    import control as ct

    wc = 2 * math.pi * c.filter_hz
    f = c.filter_part(2.0 / d.dt * math.tan(wc * d.dt / 2.0))
    fn = [float(v) for v in ct.tfdata(f)[0][0][0]]
    fd = [float(v) for v in ct.tfdata(f)[1][0][0]]
    fn_c, fd_c = ", ".join(map(c_number, fn)), ", ".join(map(c_number, fd))
    return (f"double pn[3] = {{V(Kp) * V(Ti) * V(Td), V(Kp) * V(Ti), V(Kp)}}, "
            f"pd[2] = {{V(Ti), 0.0}}; static const double fn[{len(fn)}] = "
            f"{{{fn_c}}}, fd[{len(fd)}] = {{{fd_c}}}; "
            f"conv(pn, 2, fn, {len(fn) - 1}, num); nd = conv(pd, 1, fd, {len(fd) - 1}, den);")


def model_source(d: DiscreteDesign) -> str:
    """The model.c of the controller FMU (the contract of models/common/pilead_model.h)."""
    p = c_prefix(d)
    gains = GAINS[d.controller.kind]
    params = d.controller.params()
    rows = ["X(time, REAL, INDEPENDENT, CONTINUOUS, \"s\", 0.0, NAN, NAN, \"Simulation time\")",
            "X(r, REAL, INPUT, CONTINUOUS, \"\", 0.0, NAN, NAN, \"Reference\")",
            "X(y, REAL, INPUT, CONTINUOUS, \"\", 0.0, NAN, NAN, \"Measurement\")",
            "X(u, REAL, OUTPUT, DISCRETE, \"\", 0.0, NAN, NAN, "
            "\"Controller output, limited\")",
            "X(e, REAL, OUTPUT, DISCRETE, \"\", 0.0, NAN, NAN, \"Error r - y of the last "
            "sample\")"]
    for g in gains:
        lo, hi = _BOUNDS.get(g, ("1e-300", "1e300"))
        rows.append(f"X({g}, REAL, PARAMETER, FIXED, \"\", {c_number(params[g])}, {lo}, {hi}, "
                    f"\"{_DESCRIPTIONS[g]}\")")
    rows += [f"X(u_ff, REAL, PARAMETER, FIXED, \"\", {c_number(d.u_ff)}, NAN, NAN, "
             "\"Constant feed-forward added to u\")",
             f"X(u_min, REAL, PARAMETER, FIXED, \"\", {c_number(d.u_min)}, NAN, NAN, "
             "\"Lower output limit\")",
             f"X(u_max, REAL, PARAMETER, FIXED, \"\", {c_number(d.u_max)}, NAN, NAN, "
             "\"Upper output limit\")"]
    if d.anti_windup == "back-calculation":
        rows.append(f"X(aw_gain, REAL, PARAMETER, FIXED, \"1\", {c_number(d.aw_gain)}, 1e-9, 1e9, "
                    "\"Back-calculation gain: Kaw = aw_gain B / D\")")
    table = " \\\n    ".join(rows)
    same = " && ".join(f"V({g}) == {c_number(params[g])}" for g in gains)
    aw_same = f"V(aw_gain) == {c_number(d.aw_gain)}" if d.anti_windup == "back-calculation" \
        else "1"
    kawed = "V(aw_gain)" if d.anti_windup == "back-calculation" else "0.0"
    k = (f"{c_number(2 * math.pi * d.prewarp_hz)} / tan({c_number(2 * math.pi * d.prewarp_hz)} * "
         f"{c_number(d.dt)} / 2.0)") if d.prewarp_hz else f"2.0 / {c_number(d.dt)}"
    polys, order, num_degree = _polynomials(d), d.order, _num_degree(d)
    return f"""\
/* The {d.name} controller as an FMU: {p}.c through the shared FMI glue. Generated by
 * pilead-fmi export; see docs/export.md. */
#define MODEL_NAME "{p}"
#define MODEL_DESCRIPTION "{d.name} controller, {d.controller.equation()}, at {d.rate:g} Hz"
#define MODEL_STOP_TIME 2.0
#define MODEL_STEP_SIZE {c_number(d.dt)}
#define MODEL_FIXED_STEP 1

/* X(name, type, causality, variability, unit, start, min, max, description) */
#define MODEL_VARIABLES(X) \\
    {table}

#include <stdlib.h>
#include <string.h>

#include "pilead_model.h"
#include "{p}.h"

PILEAD_DEFINE_MODEL

#define MAXN {MAX_ORDER}

typedef struct {{
    {p}_coeffs c;
    {p}_state s;
}} State;

/* out = a * b (degrees na, nb, highest power first; b NULL: 1); returns the degree. */
static int conv(const double *a, int na, const double *b, int nb, double *out) {{
    static const double one[1] = {{1.0}};
    if (!b) {{ b = one; nb = 0; }}
    for (int i = 0; i <= na + nb; i++) out[i] = 0.0;
    for (int i = 0; i <= na; i++)
        for (int j = 0; j <= nb; j++) out[i + j] += a[i] * b[j];
    return na + nb;
}}

/* The Tustin image of p(s) (degree n, highest power first): the sum of p_i k^(n-i)
 * (z - 1)^(n-i) (z + 1)^i, highest power of z first. */
static void tustin(const double *p, int n, double k, double *out) {{
    for (int i = 0; i <= n; i++) out[i] = 0.0;
    for (int i = 0; i <= n; i++) {{
        double t[MAXN + 2] = {{1.0}}, coef = p[i]; /* t in ascending powers of z */
        int deg = 0;
        for (int j = 0; j < n - i; j++, deg++) {{ /* t *= (z - 1) */
            for (int m = deg + 1; m > 0; m--) t[m] = t[m - 1] - t[m];
            t[0] = -t[0];
            coef *= k;
        }}
        for (int j = 0; j < i; j++, deg++) /* t *= (z + 1) */
            for (int m = deg + 1; m > 0; m--) t[m] = t[m - 1] + t[m];
        for (int m = 0; m <= n; m++) out[n - m] += coef * t[m];
    }}
}}

/* C(z) anew from the gain parameters, in the export's controllable canonical form (scipy's
 * tf2ss): A's first row -a1..-an, ones below the diagonal, B = e1, C = b - b0 a, D = b0. */
static Status redesign(Instance *inst, {p}_coeffs *c) {{
    double num[MAXN + 1] = {{0.0}}, den[MAXN + 1] = {{0.0}}, padded[MAXN + 1] = {{0.0}};
    double zn[MAXN + 1], zd[MAXN + 1];
    int nd;
    {polys}
    if (nd != {order}) {{
        log_message(inst, ST_ERROR, "logStatusError", "the retuned controller has order %d, "
                    "the exported one {order}: export it anew", nd);
        return ST_ERROR;
    }}
    int shift = nd - {num_degree}; /* the numerator padded to the denominator's degree */
    for (int i = 0; i <= nd; i++) padded[i] = i < shift ? 0.0 : num[i - shift];
    double k = {k};
    tustin(padded, nd, k, zn);
    tustin(den, nd, k, zd);
    double a0 = zd[0];
    c->D = zn[0] / a0;
    for (int i = 0; i < nd; i++) {{
        for (int j = 0; j < nd; j++) c->A[i][j] = i == 0 ? -zd[j + 1] / a0 : (j == i - 1);
        c->B[i] = i == 0 ? 1.0 : 0.0;
        c->C[i] = zn[i + 1] / a0 - c->D * (zd[i + 1] / a0);
    }}
    return ST_OK;
}}

Status model_initialize(Instance *inst) {{
    State *s = calloc(1, sizeof *s);
    if (!s) return ST_FATAL;
    inst->model = s;
    s->c = {p}_design;
    if (!(V(u_min) < V(u_max))) {{
        log_message(inst, ST_ERROR, "logStatusError", "u_min (%g) must lie below u_max (%g)",
                    V(u_min), V(u_max));
        return ST_ERROR;
    }}
    int retuned = !({same});
    if (retuned && redesign(inst, &s->c) != ST_OK) return ST_ERROR;
    if (retuned || !({aw_same})) /* the back-calculation of the new design (or gain) */
        for (int i = 0; i < s->c.order; i++) s->c.Kaw[i] = {kawed} * s->c.B[i] / s->c.D;
    s->c.u_ff = V(u_ff);
    s->c.u_min = V(u_min);
    s->c.u_max = V(u_max);
    {p}_init(&s->s);
    double rest = V(u_ff); /* before the first sample: the rest input, within the limits */
    V(u) = V(u_min) > rest ? V(u_min) : V(u_max) < rest ? V(u_max) : rest;
    V(e) = 0.0;
    return ST_OK;
}}

/* One sample per step, at the export's rate: u from r and y as they were set for t. */
Status model_do_step(Instance *inst, double t, double h) {{
    State *s = inst->model;
    if (fabs(h - {c_number(d.dt)}) > 1e-9 * {c_number(d.dt)}) {{
        log_message(inst, ST_ERROR, "logStatusError",
                    "a step of %g s at t = %g s: this controller runs at %g Hz, step it by "
                    "%g s", h, t, {c_number(d.rate)}, {c_number(d.dt)});
        return ST_ERROR;
    }}
    double e = V(r) - V(y);
    V(e) = e;
    V(u) = {p}_step_with(&s->c, &s->s, e);
    return ST_OK;
}}

void model_free(Instance *inst) {{
    free(inst->model);
    inst->model = NULL;
}}
"""


def _num_degree(d: DiscreteDesign) -> int:
    """The degree of the continuous numerator of the kind."""
    c = d.controller
    return {"P": 0, "PI": 1, "PI-Lead": 2}.get(c.kind, 2)


def build_controller_fmu(d: DiscreteDesign, fmi_version: int, out: Path,
                         session: str | None = None) -> Path:
    """Build the FMI ``fmi_version`` controller FMU of ``d`` into ``out``; returns its path."""
    from ..build import build_fmu

    if d.order > MAX_ORDER:
        raise InputError(f"the {d.name} has order {d.order}: the FMU takes at most "
                         f"{MAX_ORDER}")
    p = c_prefix(d)
    header, source = c_sources(d, session)
    with tempfile.TemporaryDirectory(prefix="pilead-fmi-export-") as tmp:
        src = Path(tmp) / p  # the folder's name is the model identifier
        src.mkdir()
        (src / f"{p}.h").write_text(header)
        (src / f"{p}.c").write_text(source)
        (src / "model.c").write_text(model_source(d))
        built = build_fmu(src, fmi_version)
        out.mkdir(parents=True, exist_ok=True)
        target = out / f"{p}-fmi{fmi_version}.fmu"
        shutil.copyfile(built.path, target)
    return target
