"""The compiled per-tick loop: numba calling the FMU's own C entry points.

The FMU's functions arrive as arguments (ctypes function objects), not as globals: a
ctypes global is baked into the compiled code as an address, which defeats numba's
on-disk cache, so every process would compile again. One kernel per FMI version, as
their doStep and getter signatures differ. The tick between the FMI calls is written out in
both: a call into a shared compiled function costs 110 ns a tick (measured by
``pilead-fmi bench``), about 40 % of the whole tick.
"""

from __future__ import annotations

import numpy as np
from numba import njit

OK, NONFINITE, TRAVEL, CONTACT, U_LIMIT, FMU_STATUS = range(6)
"""Why a run stopped (0: it ran to the end)."""

# Recorded outputs are laid out one row per channel (y[channel, tick]), so that every
# channel of the trace is a contiguous array without a copy.


@njit(nogil=True, cache=True)
def control_step(A, B, C, D, Kaw, u_min, u_max, u_ff, x, xn, e):
    """u = C x + D e + u_ff, limited to [u_min, u_max]; x <- A x + B e + Kaw (u_sat - u)."""
    n = x.shape[0]
    u = D * e
    for i in range(n):
        u += C[i] * x[i]
    u += u_ff
    u_sat = min(max(u, u_min), u_max)
    for i in range(n):
        acc = B[i] * e + Kaw[i] * (u_sat - u)
        for j in range(n):
            acc += A[i, j] * x[j]
        xn[i] = acc
    for i in range(n):
        x[i] = xn[i]
    return u_sat


@njit(nogil=True, cache=True)
def envelope_check(y, y_min, y_max, contact):
    """The reason to abort on this tick's measurement, or OK."""
    if not np.isfinite(y):
        return NONFINITE
    if y < y_min or y > y_max:
        return TRAVEL
    if contact != 0.0:
        return CONTACT
    return OK


@njit(nogil=True, cache=True)
def run_fmi2(do_step, set_real, get_real, get_bool, comp, vr_in, vr_out, vr_flag,
             A, B, C, D, Kaw, u_min, u_max, ff, r, d, dt, y_min, y_max, u_abs_max,
             contact_col, y, fl, u):
    """Run len(r) ticks through an FMI 2.0 binary; returns (ticks, reason, fmi status).
    ``ff`` is the feed-forward added to u at each tick."""
    n_out, n_flag, n_in = vr_out.shape[0], vr_flag.shape[0], vr_in.shape[0]
    x = np.zeros(A.shape[0])
    xn = np.zeros(A.shape[0])
    inp = np.zeros(n_in)
    bools = np.zeros(max(n_flag, 1), dtype=np.int32)  # fmi2Boolean is an int
    buf = np.zeros(n_out)
    for k in range(r.shape[0]):
        get_real(comp, vr_out.ctypes.data, n_out, buf.ctypes.data)
        if n_flag:
            get_bool(comp, vr_flag.ctypes.data, n_flag, bools.ctypes.data)
        for j in range(n_out):
            y[j, k] = buf[j]
        for j in range(n_flag):
            fl[j, k] = 1.0 if bools[j] != 0 else 0.0
        contact = fl[contact_col, k] if contact_col >= 0 else 0.0
        code = envelope_check(buf[0], y_min, y_max, contact)
        if code != OK:
            return k + 1, code, 0
        uk = control_step(A, B, C, D, Kaw, u_min, u_max, ff[k], x, xn, r[k] - buf[0])
        u[k] = uk
        if not abs(uk) <= u_abs_max:
            return k + 1, U_LIMIT, 0
        inp[0] = uk
        if inp.shape[0] > 1:
            inp[1] = d[k]
        set_real(comp, vr_in.ctypes.data, n_in, inp.ctypes.data)
        status = do_step(comp, k * dt, dt, 1)
        if status > 1:
            return k + 1, FMU_STATUS, status
    return r.shape[0], OK, 0


@njit(nogil=True, cache=True)
def run_fmi3(do_step, set_real, get_real, get_bool, comp, vr_in, vr_out, vr_flag,
             A, B, C, D, Kaw, u_min, u_max, ff, r, d, dt, y_min, y_max, u_abs_max,
             contact_col, y, fl, u):
    """Run len(r) ticks through an FMI 3.0 binary; returns (ticks, reason, fmi status)."""
    n_out, n_flag, n_in = vr_out.shape[0], vr_flag.shape[0], vr_in.shape[0]
    x = np.zeros(A.shape[0])
    xn = np.zeros(A.shape[0])
    inp = np.zeros(n_in)
    bools = np.zeros(max(n_flag, 1), dtype=np.uint8)  # fmi3Boolean is one byte
    events = np.zeros(3, dtype=np.uint8)  # eventHandlingNeeded, terminate, earlyReturn
    last = np.zeros(1)
    buf = np.zeros(n_out)
    for k in range(r.shape[0]):
        get_real(comp, vr_out.ctypes.data, n_out, buf.ctypes.data, n_out)
        if n_flag:
            get_bool(comp, vr_flag.ctypes.data, n_flag, bools.ctypes.data, n_flag)
        for j in range(n_out):
            y[j, k] = buf[j]
        for j in range(n_flag):
            fl[j, k] = 1.0 if bools[j] != 0 else 0.0
        contact = fl[contact_col, k] if contact_col >= 0 else 0.0
        code = envelope_check(buf[0], y_min, y_max, contact)
        if code != OK:
            return k + 1, code, 0
        uk = control_step(A, B, C, D, Kaw, u_min, u_max, ff[k], x, xn, r[k] - buf[0])
        u[k] = uk
        if not abs(uk) <= u_abs_max:
            return k + 1, U_LIMIT, 0
        inp[0] = uk
        if inp.shape[0] > 1:
            inp[1] = d[k]
        set_real(comp, vr_in.ctypes.data, n_in, inp.ctypes.data, n_in)
        status = do_step(comp, k * dt, dt, True, events.ctypes.data, events.ctypes.data + 1,
                         events.ctypes.data + 2, last.ctypes.data)
        if status > 1 or events[1] != 0:
            return k + 1, FMU_STATUS, max(status, 3)
    return r.shape[0], OK, 0
