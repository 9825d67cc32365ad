"""Open any FMI 2.0 or 3.0 FMU as a plant, Co-Simulation or Model Exchange: map its I/O by
name, set start values, reset between experiments, and hand the compiled loop the FMU's own
C entry points. What differs between FMI versions and interfaces is in :mod:`pilead_fmi.fmi`.

The plant owns the FMU for its whole life. It resets with the FMU's own ``Reset`` and
re-initialisation instead of freeing the instance, because fmpy's ``freeInstance()``
also unloads the shared library and every function pointer the compiled loop holds
would dangle. fmpy changes the working directory while it loads a library, so paths
are absolute and FMUs are opened from the main thread only.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .errors import CannotFinish, InputError, printable
from .fmi import (  # noqa: F401  (re-exported: the FMI vocabulary of the plant)
    ADAPTERS,
    FLOAT_TYPES,
    INT_TYPES,
    STATUS,
    Fmi,
    StepFailed,
    status_label,
)
from .fmu import FmuInfo, Variable, binary_path, extract, inspect_fmu  # noqa: F401 (re-exported)
from .wiring import DT

log = logging.getLogger(__name__)

CONTEXT_MESSAGES = 3
"""How many of the FMU's log messages before its error the error's line quotes."""

MAX_MESSAGES = 1000
"""The most FMU log messages kept between two flushes (one experiment); errors push out the
oldest, anything else beyond is counted."""


def _check_loadable(info: FmuInfo, folder: Path, adapter: type[Fmi]) -> None:
    binary = binary_path(info, folder, adapter.platform, adapter.interface)
    try:
        lib = ctypes.CDLL(str(binary))
    except OSError as exc:
        raise InputError(f"{info.path.name}: its binary cannot be loaded ({exc})") from None
    missing = [f for f in adapter.functions if not hasattr(lib, f)]
    if missing:
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise InputError(f"{info.path.name}'s binary lacks the FMI function {missing[0]}{more}: "
                         "the FMU is incomplete; ask its vendor for a full build")


INTERFACES = {"cs": "CoSimulation", "me": "ModelExchange"}
"""The interface choices of :class:`Plant` (besides ``auto``), by their short names."""

ME_SUBSTEPS = 4
"""RK4 sub-steps per 1e-4 s tick for a Model Exchange FMU, by default. At 25 us a sub-step,
RK4 is stable for time constants down to 9 us and within 0.03 % a sub-step down to 25 us:
servo drives' electrical time constants (0.1-5 ms) and their mechanics lie well above. Our
models would do with one (the linear servo is then 1.4e-13 m from its exact co-simulation,
the actuator 4e-9 m from 16 sub-steps); four leave room for a stiffer vendor drive, at
about twice the time of one (the tick's own FMU calls and the sensor's time event stay)."""

MAX_SUBSTEPS = 1000
"""More sub-steps a tick than this would slow the loop a thousandfold: refused."""


def _whole_multiple(dt: float, step: float) -> bool:
    """Whether ``dt`` is a whole multiple of ``step`` (to rounding)."""
    n = round(dt / step)
    return n >= 1 and math.isclose(n * step, dt, rel_tol=1e-9)


def choose_interface(info: FmuInfo, interface: str = "auto") -> str:
    """The interface to run: ``cs`` or ``me`` as asked, or with ``auto`` Co-Simulation where
    the FMU has it (the FMU integrates itself, as its exporter meant) and else Model Exchange."""
    name = info.path.name
    if interface not in ("auto", *INTERFACES):
        raise InputError(f"unknown interface {interface!r}: use auto, cs or me")
    runnable = [k for k in INTERFACES.values() if k in info.interfaces]
    if interface == "auto":
        if not runnable:
            raise InputError(f"{name} has only the {', '.join(info.interfaces) or 'no'} "
                             "interface, which pilead-fmi does not run: export it for "
                             "Co-Simulation or Model Exchange")
        return runnable[0]
    wanted = INTERFACES[interface]
    if wanted not in info.interfaces:
        other = [k for k, v in INTERFACES.items() if v in runnable]
        fix = f"use --interface {other[0]} or auto" if other else "export it for " + wanted
        raise InputError(f"{name} has no {wanted} interface (it has: "
                         f"{', '.join(info.interfaces) or 'none'}): {fix}")
    return wanted


class Plant:
    """An FMU with its control input, measured output and recorded channels.

    Parameters
    ----------
    path : the FMU file.
    input : name of the control input u (Float64, causality input).
    output : name of the measured output y (Float64, causality output).
    disturbance : optional name of a disturbance input (Float64, causality input).
    extras : further outputs to record each tick (Float64 or Boolean outputs).
    start_values : start values set by name before every initialisation.
    dt : the communication step, s.
    interface : ``auto`` (Co-Simulation where the FMU has it, else Model Exchange), ``cs``
        or ``me``.
    me_substeps : RK4 sub-steps per tick of a Model Exchange FMU (:data:`ME_SUBSTEPS`).
    """

    def __init__(self, path: str | os.PathLike, input: str, output: str,
                 disturbance: str | None = None, extras: Sequence[str] = (),
                 start_values: Mapping[str, float] | None = None, dt: float = DT,
                 interface: str = "auto", me_substeps: int = ME_SUBSTEPS):
        self.info = inspect_fmu(path)
        info = self.info
        if info.major not in (2, 3):
            raise InputError(f"{info.path.name} is FMI {info.fmi_version}; use FMI 2.0 or 3.0")
        self.interface = choose_interface(info, interface)
        if not (isinstance(me_substeps, int) and 1 <= me_substeps <= MAX_SUBSTEPS):
            raise InputError(f"--me-substeps {me_substeps!r} must be a whole number from 1 to "
                             f"{MAX_SUBSTEPS}")
        adapter = ADAPTERS[(info.major, self.interface)]
        clocks = [v.name for v in info.variables if v.type == "Clock"]
        if clocks:
            more = f" and {len(clocks) - 1} more" if len(clocks) > 1 else ""
            raise InputError(f"{info.path.name} has Clocks ({clocks[0]!r}{more}), which "
                             "pilead-fmi does not run: export it without clocked partitions")
        self.dt = dt
        self._check_step()
        self.input = self._port(input, "input", "input")
        self.output = self._port(output, "output", "output")
        self.disturbance = self._port(disturbance, "input", "disturbance input") \
            if disturbance else None
        self.extras = tuple(self._extra(n) for n in extras)
        self.start_values = dict(start_values or {})
        self._check_start_values(self.start_values)
        self.folder = extract(info)
        _check_loadable(info, self.folder, adapter)
        self._messages: list[tuple[int, str, str]] = []
        self._dropped = 0
        self._keep: list[tuple[int, str, str]] = []
        self._instantiated = False
        self._closed = False
        try:
            self.fmi = adapter(info, self.folder, info.identifiers[self.interface], self._logger,
                               me_substeps)
        except Exception as exc:
            raise InputError(f"{info.path.name}: its binary cannot be loaded ({exc})") from None
        self.reset()
        self._probe_step()

    # -- variables ---------------------------------------------------------------------------

    def _port(self, name: str, causality: str, role: str) -> Variable:
        v = self.info.variable(name, role, lambda v: v.causality == causality and v.is_float64)
        if v.causality != causality:
            raise InputError(f"{self.info.path.name}: {name!r} has causality {v.causality}, "
                             f"but the {role} must be an {causality}: pick another variable")
        self._scalar(v, f"the {role}")
        if not v.is_float64:
            raise InputError(f"{self.info.path.name}: {name!r} is {v.type}, but the {role} must "
                             "be Float64 (Real): pick another variable")
        return v

    def _extra(self, name: str) -> Variable:
        v = self.info.variable(name, "output")
        self._scalar(v, "a recorded output")
        if v.causality not in ("output", "local") or v.type not in ("Float64", "Boolean"):
            raise InputError(f"{self.info.path.name}: {name!r} ({v.causality} {v.type}) cannot be "
                             "recorded: pick a Float64 or Boolean output")
        return v

    def _scalar(self, v: Variable, role: str) -> None:
        if v.dimensions:
            dims = " x ".join(str(d) for d in v.dimensions)
            raise InputError(f"{self.info.path.name}: {v.name!r} is an array ({dims}), but "
                             f"{role} must be a scalar: pick a scalar variable")

    def _check_step(self) -> None:
        """Refuse a co-simulation FMU that says it needs another communication step, before
        anything of it runs: one that cannot vary its step and declares a default step (or,
        FMI 3, a fixed internal step) that the loop's step is no whole multiple of."""
        cs = self.info.description.coSimulation
        if self.interface != "CoSimulation" or cs is None:
            return
        declared = self.info.default_experiment.get("stepSize")
        fixed = getattr(cs, "fixedInternalStepSize", None)  # fmpy keeps the attribute's text
        for step, what in ((fixed, "a fixed internal step (fixedInternalStepSize)"),
                           (declared if not cs.canHandleVariableCommunicationStepSize else None,
                            "a communication step (defaultExperiment stepSize) it cannot vary")):
            try:
                step = float(step) if step is not None else 0.0
            except ValueError:
                continue
            if step > 0 and not _whole_multiple(self.dt, step):
                raise InputError(f"{self.info.path.name} declares {what} of {step:g} s, "
                                 f"but the loop steps it every {self.dt:g} s: run the loop at "
                                 f"that tick ({step:g} s), or export the model for Model "
                                 "Exchange", "dt")
        if declared and not math.isclose(declared, self.dt, rel_tol=1e-9):
            log.info("%s declares a step of %g s; the loop steps it every %g s",
                     self.info.path.name, declared, self.dt)

    def _check_start_values(self, values: Mapping[str, Any]) -> None:
        """Refuse, before the FMU sees them, values FMI does not let be set before
        initialisation, values of the wrong kind, and values outside the declared range
        (:meth:`Variable.start_problem`)."""
        for name, value in values.items():
            problem = self.info.variable(name, "parameter", lambda v: v.settable
                                         ).start_problem(value)
            if problem:
                raise InputError(f"{self.info.path.name}: {problem}", f"params.{name}")

    # -- life cycle --------------------------------------------------------------------------

    def _pull(self) -> None:
        """The messages the FMU logged in C since the last pull (:mod:`pilead_fmi.fmu_log`:
        the first and last of them, and a count of the rest), decoded and escaped here."""
        native = getattr(getattr(self, "fmi", None), "native_log", None)
        if native is None or not native.env:
            return
        kept, dropped = native.take()
        for status, category, message in kept:
            self._logger(status, category, message)
        self._dropped += dropped

    def _logger(self, status: int, category: bytes | None, message: bytes | None) -> None:
        # A chatty FMU (a message a step) must not fill the memory between two flushes.
        # The oldest goes: the last words before an error are what explains it.
        if len(self._messages) >= MAX_MESSAGES:
            self._dropped += 1
            self._messages.pop(0)
        self._messages.append((status, printable((category or b"").decode(errors="replace")),
                               printable((message or b"").decode(errors="replace"))))

    def _call(self, what: str, fn: Any, error: type = CannotFinish) -> Any:
        try:
            return fn()
        except Exception as exc:
            detail = self._last_message() or str(exc)
            raise error(f"{self.info.path.name}: {what} failed: {detail}") from None
        finally:
            self.flush_log()

    def _last_message(self, messages: list[tuple[int, str, str]] | None = None) -> str:
        """The FMU's last error message, with the last words it logged before it (any
        category, any status: a drive says why in a warning, then fails with a generic
        error), escaped: what the one line of a failure quotes."""
        if messages is None:
            self._pull()
            messages = self._messages
        at = next((i for i in range(len(messages) - 1, -1, -1) if messages[i][0] >= 3), None)
        if at is None:
            return ""
        before = [f"[{c}] {m}" for s, c, m in messages[max(0, at - CONTEXT_MESSAGES):at]
                  if s < 3 and m]
        said = messages[at][2]
        return f"{said} (its log before: {' | '.join(before)})" if before else said

    def reset(self, start_values: Mapping[str, float] | None = None) -> None:
        """Bring the FMU to its initial state, with the plant's and these start values applied."""
        self._check_open()
        values = {**self.start_values, **(start_values or {})}
        if start_values:
            self._check_start_values(start_values)
        fmi = self.fmi
        self._keep = []  # what explained the last experiment's failure does not explain the next
        if not self._instantiated:
            self._call("instantiate", fmi.instantiate)
            self._instantiated = True
        else:
            self._call("reset", fmi.reset)
        self._call("setupExperiment", fmi.setup_experiment)
        for name, value in values.items():
            v = self.info.variable(name)
            self._call(f"setting {name}={value}",
                       lambda v=v, value=value: fmi.set_value(v.vr, v.type, value), InputError)
        self._call("initialisation", fmi.enter_initialization)
        self._call("initialisation", fmi.exit_initialization)

    def _probe_step(self) -> None:
        """One step of ``dt`` right away, so that an FMU that cannot take it is named at once,
        with a step it takes; one that takes no step at all failed, whatever the tick."""
        try:
            self.do_step(0.0)
        except CannotFinish as exc:
            detail, name = str(exc).split(": ", 1)[-1], self.info.path.name
            declared = self.info.default_experiment.get("stepSize")
            taken = self._first_step_taken(declared)
            if taken is None:
                raise CannotFinish(f"{name} failed its first step ({detail}), at the loop's "
                                   f"tick of {self.dt:g} s and at coarser ones: check its "
                                   "parameters (--param) and its log (-v)") from None
            takes = (f"the step it declares, {taken:g} s (defaultExperiment stepSize)"
                     if taken == declared else f"one of {taken:g} s")
            raise InputError(f"{name} cannot take a communication step of {self.dt:g} s (the "
                             f"loop runs at {1 / self.dt:g} Hz): {detail}; it takes {takes}: "
                             "run the loop at a tick it takes", "dt") from None
        self.reset()

    def _first_step_taken(self, declared: float | None) -> float | None:
        """The first of the declared step and 10x, 100x the tick that the FMU takes from its
        initial state, else None (it fails whatever the step: its parameters, its model)."""
        tried = sorted({h for h in (declared, 10 * self.dt, 100 * self.dt) if h and h > self.dt},
                       key=lambda h: (h != declared, h))
        for h in tried:
            try:
                self.reset()
                self.fmi.step(0.0, h)
                return h
            except CannotFinish:
                continue
        return None

    def flush_log(self) -> None:
        """Pass the FMU's buffered log messages on to Python logging."""
        levels = (logging.DEBUG, logging.WARNING, logging.WARNING, logging.ERROR, logging.CRITICAL,
                  logging.INFO)
        self._pull()
        for status, category, message in self._messages:
            log.log(levels[min(max(status, 0), 5)], "%s [%s] %s", self.info.path.name, category,
                    message)
        if self._dropped:
            log.info("%s: %d more log messages not kept", self.info.path.name, self._dropped)
            self._dropped = 0
        if self._messages:  # the last ones explain an error found after the flush
            self._keep = self._messages[-5:]
        self._messages = []

    def close(self) -> None:
        """Free the instance and unload the library; the plant refuses to run afterwards."""
        if self._closed:
            return
        self._closed = True
        # Closing must not fail: the FMU may be in an error state after a failed step.
        with contextlib.suppress(Exception):
            if self._instantiated:
                self.fmi.terminate()
        with contextlib.suppress(Exception):
            self.fmi.free()
        self.flush_log()
        if getattr(self.fmi, "native_log", None) is not None:
            self.fmi.native_log.close()  # the instance, which held it, is gone

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _check_open(self) -> None:
        if getattr(self, "_closed", False):
            raise InputError("this plant is closed: open the FMU again")

    # -- reference path: fmpy's plain API ----------------------------------------------------

    def get(self, names: Sequence[str]) -> list[float]:
        """Current values of Float64 or Boolean variables, by name."""
        self._check_open()
        out = []
        for name in names:
            v = self.info.variable(name)
            if v.type == "Boolean":
                out.append(float(self.fmi.get_boolean([v.vr])[0]))
            elif v.is_float64:
                out.append(float(self.fmi.get_float64([v.vr])[0]))
            else:
                raise InputError(f"{self.info.path.name}: {name!r} is {v.type}; read Float64 or "
                                 "Boolean variables")
        return out

    def read(self, vr_out: Sequence[int], vr_flag: Sequence[int]) -> tuple[list[float],
                                                                          list[float]]:
        """The Float64 outputs and Boolean flags by value reference (0.0 or 1.0), as the
        compiled loop reads them at the start of each tick."""
        flags = [float(b) for b in self.fmi.get_boolean(vr_flag)] if len(vr_flag) else []
        return self.fmi.get_float64(vr_out), flags

    def set_inputs(self, u: float, d: float = 0.0) -> None:
        """Set the control input and, where the plant has one, the disturbance input."""
        vrs = [self.input.vr] + ([self.disturbance.vr] if self.disturbance else [])
        self.fmi.set_float64(vrs, [u] + ([d] if self.disturbance else []))

    def do_step(self, t: float) -> None:
        """One step of ``dt`` from ``t`` through fmpy (the reference path); a failure raises
        :class:`~pilead_fmi.fmi.StepFailed` naming the time and the FMU's status."""
        self._check_open()
        try:
            self.fmi.step(t, self.dt)
        except StepFailed as exc:
            raise StepFailed(self.failure(exc.status, t, self._last_message(),
                                          self.info.path.name), exc.status) from None
        finally:
            self.flush_log()

    def failure(self, status: int, t: float, detail: str = "", who: str = "the FMU") -> str:
        """What to say of a step from ``t`` that failed with ``status``: the status, the call
        and the FMU's last error message."""
        return (f"{who} returned {status_label(status)} in {self.fmi.step_call} at "
                f"t = {t:.4f} s{': ' + detail if detail else ''}")

    # -- fast path: the FMU's own entry points for the compiled loop -------------------------

    def kernel(self) -> tuple[Any, tuple]:
        """The compiled kernel for this FMU's version and interface, and its leading arguments
        (the FMU's entry points and instance): ``kernel(*head, *LoopCall.args(...))``."""
        self._check_open()
        return self.fmi.kernel()

    def status_detail(self) -> str:
        """The FMU's last error message, for an error the compiled loop saw."""
        detail = self._last_message() or self._last_message(self._keep)
        self.flush_log()
        return detail
