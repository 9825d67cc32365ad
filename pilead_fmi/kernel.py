"""The compiled per-tick loop: numba calling the FMU's own C entry points.

The FMU's functions arrive as arguments (ctypes function objects), not as globals: a
ctypes global is baked into the compiled code as an address, which defeats numba's
on-disk cache, so every process would compile again. One kernel per FMI version and
interface, as their doStep, getter and event signatures differ. The tick between the FMI
calls is written out in each: a call into a shared compiled function costs 110 ns a tick
(measured by ``pilead-fmi bench``), about 40 % of a co-simulation tick. A Model Exchange
tick is some twenty FMU calls per sub-step, so its kernels share the integrator
(:func:`pilead_fmi.integrator.integrate`) and write out only the tick and the event
iteration, which differ between FMI 2 and 3.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import jit
from .integrator import REACHED, TERMINATE, integrate
from .stops import (
    CONTACT,
    EVENTS,
    FMU_STATUS,
    MAX_EVENT_ITERATIONS,
    MAX_EVENTS,
    NONFINITE,
    OK,
    TRAVEL,
    U_LIMIT,
)

jit.ready()  # before the first of these kernels is loaded from numba's cache

# Recorded outputs are laid out one row per channel (y[channel, tick]), so that every
# channel of the trace is a contiguous array without a copy.


@njit(nogil=True, cache=True)
def control_step(A, B, C, D, Kaw, u_min, u_max, relay, u_ff, x, xn, e):
    """u = C x + D e + u_ff, limited to [u_min, u_max]; x <- A x + B e + Kaw (u_sat - u).

    A relay (``relay`` = [d, h, s], empty for a linear controller) adds d s to u, its state
    s switching to +1 where e > h and to -1 where e < -h (hysteresis h); s = 0 (u = u_ff)
    until e first leaves the band. The state is the run's own copy (see the kernels)."""
    n = x.shape[0]
    u = D * e
    for i in range(n):
        u += C[i] * x[i]
    if relay.shape[0]:
        if e > relay[1]:
            relay[2] = 1.0
        elif e < -relay[1]:
            relay[2] = -1.0
        u += relay[0] * relay[2]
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
def control_output(A, B, C, D, Kaw, u_min, u_max, relay, ff, e, u):
    """u[k] of the controller fed e[k], tick by tick as the loop computes it (a relay's
    state included): how replay checks that a log's u follows from its e through the
    recorded controller."""
    x = np.zeros(A.shape[0])
    xn = np.zeros(A.shape[0])
    rl = relay.copy()  # the relay's state is this run's own
    for k in range(e.shape[0]):
        u[k] = control_step(A, B, C, D, Kaw, u_min, u_max, rl, ff[k], x, xn, e[k])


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
             A, B, C, D, Kaw, u_min, u_max, relay, ff, r, d, dt, y_min, y_max, u_abs_max,
             contact_col, y, fl, u, k0, k1, xc, tev):
    """Run ticks k0 to k1 through an FMI 2.0 binary; returns (ticks, reason, fmi status).
    ``ff`` is the feed-forward added to u at each tick. ``xc`` (the controller's state),
    ``relay`` (the relay's: the run's own copy, :meth:`~pilead_fmi.loop.LoopCall.carry`) and
    ``tev`` (Model Exchange: the next time event) are what a call leaves for the next: a
    run may go in chunks, its reading looked at between them (:mod:`pilead_fmi.decided`)."""
    n_out, n_flag, n_in = vr_out.shape[0], vr_flag.shape[0], vr_in.shape[0]
    x = xc
    xn = np.zeros(A.shape[0])
    rl = relay  # the relay's state: the run's own copy, carried from chunk to chunk
    inp = np.zeros(n_in)
    bools = np.zeros(max(n_flag, 1), dtype=np.int32)  # fmi2Boolean is an int
    buf = np.zeros(n_out)
    for k in range(k0, k1):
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
        uk = control_step(A, B, C, D, Kaw, u_min, u_max, rl, ff[k], x, xn, r[k] - buf[0])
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
    return k1, OK, 0


@njit(nogil=True, cache=True)
def run_fmi3(do_step, set_real, get_real, get_bool, comp, vr_in, vr_out, vr_flag,
             A, B, C, D, Kaw, u_min, u_max, relay, ff, r, d, dt, y_min, y_max, u_abs_max,
             contact_col, y, fl, u, k0, k1, xc, tev):
    """Run ticks k0 to k1 through an FMI 3.0 binary, as :func:`run_fmi2`."""
    n_out, n_flag, n_in = vr_out.shape[0], vr_flag.shape[0], vr_in.shape[0]
    x = xc
    xn = np.zeros(A.shape[0])
    rl = relay  # the relay's state: the run's own copy, carried from chunk to chunk
    inp = np.zeros(n_in)
    bools = np.zeros(max(n_flag, 1), dtype=np.uint8)  # fmi3Boolean is one byte
    events = np.zeros(3, dtype=np.uint8)  # eventHandlingNeeded, terminate, earlyReturn
    last = np.zeros(1)
    buf = np.zeros(n_out)
    for k in range(k0, k1):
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
        uk = control_step(A, B, C, D, Kaw, u_min, u_max, rl, ff[k], x, xn, r[k] - buf[0])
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
    return k1, OK, 0


@njit(nogil=True, cache=True)
def run_fmi2_me(set_real, get_real, get_bool, set_time, set_x, get_x, get_dx, get_z, completed,
                enter_event, new_discrete_states, enter_ct, comp, nx, nz, n_sub,
                needs_completed, t_event, vr_in, vr_out, vr_flag, A, B, C, D, Kaw, u_min,
                u_max, relay, ff, r, d, dt, y_min, y_max, u_abs_max, contact_col, y, fl, u,
                k0, k1, xc, tev):
    """Run ticks k0 to k1 through an FMI 2.0 Model Exchange binary, each tick ``n_sub`` RK4
    sub-steps with its events; returns (ticks, reason, fmi status). The FMU stands in
    continuous-time mode at t = k0 dt, its next time event at ``t_event`` (inf: none) on
    the first call, at ``tev[0]`` on the calls that go on from one before."""
    n_out, n_flag, n_in = vr_out.shape[0], vr_flag.shape[0], vr_in.shape[0]
    xn = np.zeros(A.shape[0])
    rl = relay  # the relay's state: the run's own copy, carried from chunk to chunk
    inp = np.zeros(n_in)
    bools = np.zeros(max(n_flag, 1), dtype=np.int32)  # fmi2Boolean is an int
    buf = np.zeros(n_out)
    x, z = np.zeros(nx), np.zeros(nz)
    work, z1 = np.zeros((6, nx)), np.zeros(nz)
    flags = np.zeros(2, dtype=np.int32)  # completedIntegratorStep's enterEventMode, terminate
    info = np.zeros(4)  # fmi2EventInfo: five fmi2Booleans, then nextEventTime at byte 24
    info_b = info.view(np.int32)
    status = 0
    if nx:
        status = get_x(comp, x.ctypes.data, nx)
    if nz:
        status = max(status, get_z(comp, z.ctypes.data, nz))
    if status > 1:
        return 0, FMU_STATUS, status
    t = k0 * dt
    if k0 > 0:
        t_event = tev[0]
    for k in range(k0, k1):
        get_real(comp, vr_out.ctypes.data, n_out, buf.ctypes.data)
        if n_flag:
            get_bool(comp, vr_flag.ctypes.data, n_flag, bools.ctypes.data)
        for jj in range(n_out):
            y[jj, k] = buf[jj]
        for jj in range(n_flag):
            fl[jj, k] = 1.0 if bools[jj] != 0 else 0.0
        contact = fl[contact_col, k] if contact_col >= 0 else 0.0
        code = envelope_check(buf[0], y_min, y_max, contact)
        if code != OK:
            return k + 1, code, 0
        uk = control_step(A, B, C, D, Kaw, u_min, u_max, rl, ff[k], xc, xn, r[k] - buf[0])
        u[k] = uk
        if not abs(uk) <= u_abs_max:
            return k + 1, U_LIMIT, 0
        inp[0] = uk
        if inp.shape[0] > 1:
            inp[1] = d[k]
        set_real(comp, vr_in.ctypes.data, n_in, inp.ctypes.data)
        j = 0
        for _ in range(MAX_EVENTS + 1):
            t, j, why, status = integrate(set_time, set_x, get_dx, get_z, completed, comp,
                                          flags, np.int32(1), needs_completed, t, k * dt,
                                          (k + 1) * dt, n_sub, j, t_event, x, z, work, z1)
            if status > 1:
                return k + 1, FMU_STATUS, status
            if why == REACHED:
                break
            if why == TERMINATE:
                return k + 1, FMU_STATUS, 3
            status = enter_event(comp)
            for _ in range(MAX_EVENT_ITERATIONS):
                status = max(status, new_discrete_states(comp, info.ctypes.data))
                if status > 1 or info_b[0] == 0 or info_b[1] != 0:
                    break
            if status > 1 or info_b[0] != 0 or info_b[1] != 0:
                return k + 1, FMU_STATUS, max(status, 3)
            t_event = info[3] if info_b[4] != 0 else np.inf
            status = enter_ct(comp)
            if nx:
                status = max(status, get_x(comp, x.ctypes.data, nx))
            if nz:
                status = max(status, get_z(comp, z.ctypes.data, nz))
            if status > 1:
                return k + 1, FMU_STATUS, status
        else:
            return k + 1, EVENTS, 0
    tev[0] = t_event
    return k1, OK, 0


@njit(nogil=True, cache=True)
def run_fmi3_me(set_real, get_real, get_bool, set_time, set_x, get_x, get_dx, get_z, completed,
                enter_event, update_discrete_states, enter_ct, comp, nx, nz, n_sub,
                needs_completed, t_event, vr_in, vr_out, vr_flag, A, B, C, D, Kaw, u_min,
                u_max, relay, ff, r, d, dt, y_min, y_max, u_abs_max, contact_col, y, fl, u,
                k0, k1, xc, tev):
    """Run ticks k0 to k1 through an FMI 3.0 Model Exchange binary, as :func:`run_fmi2_me`."""
    n_out, n_flag, n_in = vr_out.shape[0], vr_flag.shape[0], vr_in.shape[0]
    xn = np.zeros(A.shape[0])
    rl = relay  # the relay's state: the run's own copy, carried from chunk to chunk
    inp = np.zeros(n_in)
    bools = np.zeros(max(n_flag, 1), dtype=np.uint8)  # fmi3Boolean is one byte
    buf = np.zeros(n_out)
    x, z = np.zeros(nx), np.zeros(nz)
    work, z1 = np.zeros((6, nx)), np.zeros(nz)
    flags = np.zeros(2, dtype=np.uint8)  # completedIntegratorStep's enterEventMode, terminate
    # updateDiscreteStates: discreteStatesNeedUpdate, terminateSimulation,
    # nominalsOfContinuousStatesChanged, valuesOfContinuousStatesChanged, nextEventTimeDefined
    upd = np.zeros(5, dtype=np.uint8)
    next_time = np.zeros(1)
    status = 0
    if nx:
        status = get_x(comp, x.ctypes.data, nx)
    if nz:
        status = max(status, get_z(comp, z.ctypes.data, nz))
    if status > 1:
        return 0, FMU_STATUS, status
    t = k0 * dt
    if k0 > 0:
        t_event = tev[0]
    for k in range(k0, k1):
        get_real(comp, vr_out.ctypes.data, n_out, buf.ctypes.data, n_out)
        if n_flag:
            get_bool(comp, vr_flag.ctypes.data, n_flag, bools.ctypes.data, n_flag)
        for jj in range(n_out):
            y[jj, k] = buf[jj]
        for jj in range(n_flag):
            fl[jj, k] = 1.0 if bools[jj] != 0 else 0.0
        contact = fl[contact_col, k] if contact_col >= 0 else 0.0
        code = envelope_check(buf[0], y_min, y_max, contact)
        if code != OK:
            return k + 1, code, 0
        uk = control_step(A, B, C, D, Kaw, u_min, u_max, rl, ff[k], xc, xn, r[k] - buf[0])
        u[k] = uk
        if not abs(uk) <= u_abs_max:
            return k + 1, U_LIMIT, 0
        inp[0] = uk
        if inp.shape[0] > 1:
            inp[1] = d[k]
        set_real(comp, vr_in.ctypes.data, n_in, inp.ctypes.data, n_in)
        j = 0
        for _ in range(MAX_EVENTS + 1):
            t, j, why, status = integrate(set_time, set_x, get_dx, get_z, completed, comp,
                                          flags, True, needs_completed, t, k * dt,
                                          (k + 1) * dt, n_sub, j, t_event, x, z, work, z1)
            if status > 1:
                return k + 1, FMU_STATUS, status
            if why == REACHED:
                break
            if why == TERMINATE:
                return k + 1, FMU_STATUS, 3
            status = enter_event(comp)
            p = upd.ctypes.data
            for _ in range(MAX_EVENT_ITERATIONS):
                status = max(status, update_discrete_states(comp, p, p + 1, p + 2, p + 3, p + 4,
                                                            next_time.ctypes.data))
                if status > 1 or upd[0] == 0 or upd[1] != 0:
                    break
            if status > 1 or upd[0] != 0 or upd[1] != 0:
                return k + 1, FMU_STATUS, max(status, 3)
            t_event = next_time[0] if upd[4] != 0 else np.inf
            status = enter_ct(comp)
            if nx:
                status = max(status, get_x(comp, x.ctypes.data, nx))
            if nz:
                status = max(status, get_z(comp, z.ctypes.data, nz))
            if status > 1:
                return k + 1, FMU_STATUS, status
        else:
            return k + 1, EVENTS, 0
    tev[0] = t_event
    return k1, OK, 0
