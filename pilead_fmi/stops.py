"""Why a closed-loop run stopped: the codes the compiled loop returns, and their words.

Apart from the kernels (:mod:`pilead_fmi.kernel`), so that the command's own process, which
neither runs the loop nor reads the traces (the plant's process does both), does not import
numba for a few constants.
"""

from __future__ import annotations

__all__ = ["ABORT_REASONS", "CONTACT", "EVENTS", "FMU_STATUS", "MAX_EVENTS",
           "MAX_EVENT_ITERATIONS", "NONFINITE", "OK", "TRAVEL", "U_LIMIT"]

OK, NONFINITE, TRAVEL, CONTACT, U_LIMIT, FMU_STATUS, EVENTS = range(7)
"""Why a run stopped (0: it ran to the end)."""

MAX_EVENTS = 1000
"""Events one tick may take before the run stops (EVENTS): more means the FMU's events do
not settle (chattering, or a time event that never advances). A servo takes a few per
friction switch or stop contact, and at most one sample per sensor period."""

MAX_EVENT_ITERATIONS = 100
"""Discrete-state updates one event may ask for (discreteStatesNeedUpdate) before the run
stops with an error: FMI asks the importer to iterate until the FMU's switches settle."""

ABORT_REASONS = {
    NONFINITE: "the measured output is NaN or infinite",
    TRAVEL: "the position left the travel range",
    CONTACT: "the moving part hit an end stop",
    U_LIMIT: "|u| passed its safety limit",
    FMU_STATUS: "the FMU reported an error",
    EVENTS: f"the FMU's events did not settle (more than {MAX_EVENTS} in a tick)",
}
"""What each code but OK means, as a trace's ``aborted`` says it."""
