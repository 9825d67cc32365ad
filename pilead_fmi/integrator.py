"""The fixed-step integrator of Model Exchange FMUs: classical Runge-Kutta (RK4) on a fixed
grid of sub-steps per loop tick, stopping at the FMU's events.

Fixed step, because the loop samples the plant at a fixed rate and must cost the same every
tick (a variable-step solver would spend its effort at the stiff corners of a tuning run,
where the loop must not slow down); RK4, because it is the cheapest explicit method whose
error (h^4) stays far below a servo's sensor noise at a few sub-steps per 1e-4 s tick.

Events, as FMI defines them:

- a **state event** is an event indicator changing sign (``z > 0`` on one side, ``z <= 0``
  on the other). Indicators are read after every sub-step and once before it (an input set
  between ticks may flip one). A sub-step across a sign change is cut by bisection on its
  length, re-integrated from its start each time, to within :data:`LOCATE_TOLERANCE` of a
  sub-step, and ends just past the change. Bisection rather than a root of an interpolant:
  every point it tries is a genuine RK4 solution of the FMU (an interpolant is not, and its
  cubic error exceeds the method's own), it needs only the indicator's sign, and it takes the
  same steps in the compiled and the interpreted run. It costs about 30 RK4 steps an event,
  small beside the ticks between a servo's friction and end-stop events.
- a **time event**: a sub-step that would pass the FMU's ``nextEventTime`` ends there.
- a **step event**: ``completedIntegratorStep``, called after every accepted sub-step where
  the FMU needs it, asks for event mode.

This module only integrates and finds events; the event iteration (``enterEventMode``, the
discrete-state update, ``enterContinuousTimeMode``) is the caller's, in its FMI version's
API. The same source runs compiled, with the FMU's ctypes entry points (:mod:`kernel`),
and interpreted as ``integrate.py_func`` with fmpy's methods (the reference path), so that
both take the same steps and find the same events, bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

REACHED, STATE_EVENT, TIME_EVENT, STEP_EVENT, TERMINATE = range(5)
"""Why :func:`integrate` returned: the end of the tick, or an event to handle first."""

LOCATE_TOLERANCE = 1e-9
"""A state event is located to this fraction of a sub-step (2.5e-14 s at four sub-steps of
a 1e-4 s tick): some 30 bisections, far below anything a servo's output can show."""

TIME_TOLERANCE = 1e-9
"""A time event this close to a grid point (as a fraction of a sub-step) is taken at the
event time itself rather than after a sliver of a sub-step: sample instants k T computed by
the FMU and tick ends (k + 1) dt computed here may differ in the last bits."""


@njit(nogil=True, cache=True)
def crossed(z: np.ndarray, z1: np.ndarray) -> bool:
    """Whether an event indicator changed sign from ``z`` to ``z1`` (FMI: z > 0 vs z <= 0)."""
    for i in range(z.shape[0]):  # noqa: SIM110  (numba compiles loops, not generators)
        if (z[i] > 0.0) != (z1[i] > 0.0):
            return True
    return False


@njit(nogil=True, cache=True)
def rk4_combine(x: np.ndarray, k1: np.ndarray, k2: np.ndarray, k3: np.ndarray, k4: np.ndarray,
                h: float, out: np.ndarray) -> None:
    """out = x + h (k1 + 2 k2 + 2 k3 + k4) / 6."""
    for i in range(x.shape[0]):
        out[i] = x[i] + h * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) / 6.0


@njit(nogil=True, cache=True)
def stage(x: np.ndarray, k: np.ndarray, h: float, out: np.ndarray) -> None:
    """out = x + h k: the state at which the next RK4 slope is taken."""
    for i in range(x.shape[0]):
        out[i] = x[i] + h * k[i]


@njit(nogil=True, cache=True)
def integrate(set_time, set_x, get_dx, get_z, completed, comp, flags, no_set_prior,
              needs_completed, t, t0, t1, n, j, t_event, x, z, work, z1):
    """Integrate the FMU from ``t`` towards ``t1`` on the grid ``t0 + i (t1 - t0) / n``,
    having reached grid point ``j``; stop at the first event.

    The FMU stands at time ``t`` with states ``x`` and event indicators ``z``, in
    continuous-time mode. ``flags`` is the FMU's two-Boolean buffer for
    ``completedIntegratorStep`` (its Boolean type, ``no_set_prior`` its true value),
    ``work`` six rows of scratch the size of ``x``, ``z1`` scratch the size of ``z``.

    Returns
    -------
    (t, j, why, status) : the time and grid point reached, why it stopped (:data:`REACHED`
    or an event), and the FMU's status where a call failed (else 0). ``x`` and ``z`` hold
    the state reached; the FMU stands there.
    """
    nx, nz = x.shape[0], z.shape[0]
    k1, k2, k3, k4, xs, x1 = work[0], work[1], work[2], work[3], work[4], work[5]
    h = (t1 - t0) / n
    tol = LOCATE_TOLERANCE * h
    eps = TIME_TOLERANCE * h
    if nz:  # an input set since the last call may have flipped an indicator
        status = get_z(comp, z1.ctypes.data, nz)
        if status > 1:
            return t, j, REACHED, status
        flipped = crossed(z, z1)
        z[:] = z1
        if flipped:
            return t, j, STATE_EVENT, 0
    while j < n:
        target = t1 if j == n - 1 else t0 + (j + 1) * h
        if target - t <= eps:  # an event was taken at (or just past) this grid point
            j += 1
            continue
        if t_event <= t + eps:
            return t, j, TIME_EVENT, 0
        end = target
        if t_event <= target + eps:
            end = t_event
        if nx:
            status = get_dx(comp, k1.ctypes.data, nx)
            if status > 1:
                return t, j, REACHED, status
        # One RK4 step to `te`; on a sign change, halve [lo, hi] until it brackets the change
        # within tol, ending on `hi`, the first point past it.
        te = end
        lo, hi = t, end
        found = False
        while True:
            hh = te - t
            if nx:
                th = t + 0.5 * hh
                stage(x, k1, 0.5 * hh, xs)
                status = max(set_time(comp, th), set_x(comp, xs.ctypes.data, nx),
                             get_dx(comp, k2.ctypes.data, nx))
                stage(x, k2, 0.5 * hh, xs)
                status = max(status, set_x(comp, xs.ctypes.data, nx),
                             get_dx(comp, k3.ctypes.data, nx))
                stage(x, k3, hh, xs)
                status = max(status, set_time(comp, te), set_x(comp, xs.ctypes.data, nx),
                             get_dx(comp, k4.ctypes.data, nx))
                rk4_combine(x, k1, k2, k3, k4, hh, x1)
                status = max(status, set_x(comp, x1.ctypes.data, nx))
            else:
                status = set_time(comp, te)
            if nz:
                status = max(status, get_z(comp, z1.ctypes.data, nz))
            if status > 1:
                return t, j, REACHED, status
            if nz and crossed(z, z1):
                found = True
                hi = te
            elif not found:
                break
            else:
                lo = te
            if found and hi - lo <= tol and te == hi:
                break
            te = hi if hi - lo <= tol else lo + 0.5 * (hi - lo)
        t = te
        x[:] = x1
        z[:] = z1
        if target - t <= eps:
            j += 1
        if needs_completed:
            status = completed(comp, no_set_prior, flags.ctypes.data,
                               flags.ctypes.data + flags.itemsize)
            if status > 1:
                return t, j, REACHED, status
            if flags[1] != 0:
                return t, j, TERMINATE, 0
            if flags[0] != 0 and not found:
                return t, j, STEP_EVENT, 0
        if found:
            return t, j, STATE_EVENT, 0
        if end == t_event:
            return t, j, TIME_EVENT, 0
    return t, j, REACHED, 0
