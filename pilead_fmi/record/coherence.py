"""Whether a session log holds together: every recorded experiment's channels follow from
one another as the loop made them, before replay concludes anything from them.

A log whose bytes pass their CRC may still have been rewritten: an experiment's u halved
(no longer C(r - y)), y scaled, e no longer r - y, t stretched. Replay would read such a log
with the same confidence as a real one; :func:`check_coherent` refuses it in one line that
names the experiment and the channel. Each channel is compared to the float precision the
log stores it in (bit for bit, give or take rounding, for our float64 ticks).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..loop import Experiment, derived
from .reader import RecordedExperiment, SessionLog

__all__ = ["check_coherent", "incoherence"]

ROUNDING = 8.0
"""How many units of the stored precision a recomputed sample may differ by per operation:
the loop and the check do the same float64 operations, so a real log differs by none; a
log stored as float32 by a few rounding steps."""


def _eps(a: np.ndarray) -> float:
    return float(np.finfo(a.dtype).eps) if a.dtype.kind == "f" else float(np.finfo(float).eps)


def _first_off(name: str, got: np.ndarray, want: np.ndarray, tol: np.ndarray | float,
               t: np.ndarray) -> str | None:
    """Where ``got`` departs from ``want`` by more than ``tol`` (NaN only where both are)."""
    both = np.isnan(got) & np.isnan(want)
    off = ~both & ~(np.abs(got - want) <= tol)
    if not off.any():
        return None
    k = int(np.argmax(off))
    return (f"{name} at tick {k} (t = {t[k]:.6g} s) is {got[k]:.9g} where the rest of the "
            f"log makes it {want[k]:.9g}")


def incoherence(rec: RecordedExperiment) -> str | None:
    """What in experiment ``rec`` does not follow from the rest (None: it holds together):
    the tick index counts 0, 1, 2, ...; t = k dt; r and d are the experiment's profiles;
    e = r - y; u = C(e) + u_ff (+ the multisine w) through the recorded controller."""
    trace = rec.trace
    if trace is None:
        return None
    ch = trace.channels
    n, dt = trace.n, trace.dt
    if not n:
        return None
    k = np.arange(n, dtype=np.float64)
    t = ch["t"]
    tol_t = ROUNDING * _eps(t) * np.maximum(np.abs(k * dt), dt)
    problem = _first_off("t", t.astype(np.float64), k * dt, tol_t, k * dt)
    if problem:
        return problem + f" (t = k dt, dt = {dt:g} s)"
    r, y, e = (ch[c].astype(np.float64) for c in ("r", "y_measured", "e"))
    exp = rec.experiment
    if exp is not None:  # r and d first: an e rebuilt from the profile names r, not e
        want = derived(exp, dt, y)
        for name in ("r", "d"):
            got = ch[name].astype(np.float64)
            tol = ROUNDING * _eps(ch[name]) * np.maximum(np.abs(want[name]), 1e-300)
            problem = _first_off(name, got, want[name], tol, t)
            if problem:
                return problem + " (the experiment's profile)"
    if not np.isnan(e).all():
        tol_e = ROUNDING * _eps(ch["e"]) * (np.abs(r) + np.abs(y))
        problem = _first_off("e", e, r - y, tol_e, t)
        if problem:
            return problem + " (e = r - y_measured)"
    if exp is None:  # a foreign log's experiment without its specification
        return None
    return _u_problem(exp, dt, e, ch["u"], t)


def _u_problem(exp: Experiment, dt: float, e: np.ndarray, u_rec: np.ndarray,
               t: np.ndarray) -> str | None:
    from .. import kernel

    u = u_rec.astype(np.float64)
    if np.isnan(u).all():  # a log that did not record u
        return None
    n = len(e)
    c = exp.controller.discretize(dt)
    ff = np.full(exp.ticks(dt), exp.u_ff)
    if exp.excitation is not None:
        ff += exp.excitation.profile(len(ff))
    ff = np.ascontiguousarray(ff[:n]) if len(ff) >= n else np.full(n, np.nan)
    want = np.full(n, np.nan)
    # The loop stops at a non-finite y before computing u: the last e may be NaN, its u too.
    # An envelope stop (travel, contact) reads y and stops before u: its last u is NaN.
    ok = np.isfinite(e)
    m = n if ok.all() else int(np.argmin(ok))
    if m and m == n and np.isnan(u[-1]):
        m -= 1
    kernel.control_output(c.A, c.B, c.C, c.D, c.Kaw, c.u_min, c.u_max, c.relay, ff[:m],
                          np.ascontiguousarray(e[:m]), want[:m])
    scale = np.nanmax(np.abs(want[:m])) if m else 0.0
    scale = scale if math.isfinite(scale) and scale > 0 else 1.0
    tol = ROUNDING * _eps(u_rec) * math.sqrt(max(m, 1)) * scale
    got = u.copy()
    got[m:] = np.nan
    problem = _first_off("u", got, want, tol, t)
    if problem:
        return problem + f" (u = C(e) + u_ff through the recorded {exp.controller.kind})"
    return None


def check_coherent(log: SessionLog) -> None:
    """Refuse (InputError, exit 2) a log one of whose experiments does not hold together,
    in one line naming the log, the experiment and the channel (:func:`incoherence`)."""
    for rec in log.experiments:
        problem = incoherence(rec)
        if problem:
            raise InputError(f"{log.path.name} does not hold together: experiment {rec.index}"
                             f"'s {problem}; the log was altered or is not a pilead-fmi "
                             "recording: refusing to replay it")
