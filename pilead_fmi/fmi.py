"""The FMI seam: one adapter per FMI version and interface, chosen once when a plant opens.

FMPy has one class per FMI version and interface (``FMU2Slave``, ``FMU3Slave``, ...); each
adapter here wraps one of them and speaks its version's API for what the plant needs:
the life cycle (instantiate, reset, initialise), values by type, a step of the reference
path, and the FMU's own C entry points, typed for the compiled kernel of its version and
interface (:mod:`pilead_fmi.kernel`). Nothing outside this module asks which FMI version
an FMU speaks. The compiled parts are imported where they are used, so that reading an FMU
(``inspect``, batch's checks) does not load numba.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import fmpy
import fmpy.fmi2
import fmpy.fmi3
import numpy as np
from fmpy.fmi1 import FMICallException

from .errors import CannotFinish
from .fmu_log import NativeLog, native_log
from .stops import MAX_EVENT_ITERATIONS, MAX_EVENTS

STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
"""FMI status names by value (``pending`` is FMI 2's asynchronous doStep)."""

FMI2_COMMON = (
    "fmi2GetTypesPlatform fmi2GetVersion fmi2SetDebugLogging fmi2Instantiate fmi2FreeInstance "
    "fmi2SetupExperiment fmi2EnterInitializationMode fmi2ExitInitializationMode fmi2Terminate "
    "fmi2Reset fmi2GetReal fmi2GetInteger fmi2GetBoolean fmi2GetString fmi2SetReal "
    "fmi2SetInteger fmi2SetBoolean fmi2SetString fmi2GetFMUstate fmi2SetFMUstate "
    "fmi2FreeFMUstate fmi2SerializedFMUstateSize fmi2SerializeFMUstate fmi2DeSerializeFMUstate "
    "fmi2GetDirectionalDerivative"
).split()
FMI2_CS = FMI2_COMMON + (
    "fmi2SetRealInputDerivatives fmi2GetRealOutputDerivatives fmi2DoStep fmi2CancelStep "
    "fmi2GetStatus fmi2GetRealStatus fmi2GetIntegerStatus fmi2GetBooleanStatus "
    "fmi2GetStringStatus"
).split()
FMI2_ME = FMI2_COMMON + (
    "fmi2EnterEventMode fmi2NewDiscreteStates fmi2EnterContinuousTimeMode "
    "fmi2CompletedIntegratorStep fmi2SetTime fmi2SetContinuousStates fmi2GetDerivatives "
    "fmi2GetEventIndicators fmi2GetContinuousStates fmi2GetNominalsOfContinuousStates"
).split()
"""The FMI 2 functions fmpy looks up in a binary for each interface (FMI 2.0, 3.2 and 4.2)."""

FMI3_ALL = (
    "fmi3GetVersion fmi3SetDebugLogging fmi3InstantiateModelExchange "
    "fmi3InstantiateCoSimulation fmi3InstantiateScheduledExecution fmi3FreeInstance "
    "fmi3EnterInitializationMode fmi3ExitInitializationMode fmi3EnterEventMode fmi3Terminate "
    "fmi3Reset fmi3GetFloat32 fmi3GetFloat64 fmi3GetInt8 fmi3GetUInt8 fmi3GetInt16 "
    "fmi3GetUInt16 fmi3GetInt32 fmi3GetUInt32 fmi3GetInt64 fmi3GetUInt64 fmi3GetBoolean "
    "fmi3GetString fmi3GetBinary fmi3GetClock fmi3SetFloat32 fmi3SetFloat64 fmi3SetInt8 "
    "fmi3SetUInt8 fmi3SetInt16 fmi3SetUInt16 fmi3SetInt32 fmi3SetUInt32 fmi3SetInt64 "
    "fmi3SetUInt64 fmi3SetBoolean fmi3SetString fmi3SetBinary fmi3SetClock "
    "fmi3GetNumberOfVariableDependencies fmi3GetVariableDependencies fmi3GetFMUState "
    "fmi3SetFMUState fmi3FreeFMUState fmi3SerializedFMUStateSize fmi3SerializeFMUState "
    "fmi3DeserializeFMUState fmi3GetDirectionalDerivative fmi3GetAdjointDerivative "
    "fmi3EnterConfigurationMode fmi3ExitConfigurationMode fmi3GetIntervalDecimal "
    "fmi3GetIntervalFraction fmi3GetShiftDecimal fmi3GetShiftFraction fmi3SetIntervalDecimal "
    "fmi3SetIntervalFraction fmi3SetShiftDecimal fmi3SetShiftFraction "
    "fmi3EvaluateDiscreteStates fmi3UpdateDiscreteStates fmi3EnterContinuousTimeMode "
    "fmi3CompletedIntegratorStep fmi3SetTime fmi3SetContinuousStates "
    "fmi3GetContinuousStateDerivatives fmi3GetEventIndicators fmi3GetContinuousStates "
    "fmi3GetNominalsOfContinuousStates fmi3GetNumberOfEventIndicators "
    "fmi3GetNumberOfContinuousStates fmi3EnterStepMode fmi3GetOutputDerivatives fmi3DoStep "
    "fmi3ActivateModelPartition"
).split()
"""FMI 3 binaries export every function of the standard, whatever their interfaces
(fmpy looks up all 75)."""

FLOAT_TYPES = ("Real", "Float64")
INT_TYPES = ("Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
             "Int64", "UInt64")

Logger = Callable[[int, bytes | None, bytes | None], None]
"""Receives the FMU's log messages: (status, category, message)."""


def status_label(status: int) -> str:
    """The FMI name of a status value; an FMU may return anything, so any int has a label."""
    return STATUS[status] if 0 <= status < len(STATUS) else f"an illegal status {status}"


class StepFailed(CannotFinish):
    """A step of the plant failed: the FMU returned ``status`` (error, fatal or an illegal
    value) or asked to terminate (``status`` 3), or its events did not settle
    (``unsettled``: the loop's :data:`~pilead_fmi.stops.EVENTS`)."""

    def __init__(self, message: str, status: int, unsettled: bool = False):
        super().__init__(message)
        self.status = status
        self.unsettled = unsettled


def _address(dll: Any, name: str) -> int:
    return ctypes.cast(getattr(dll, name), ctypes.c_void_p).value


def _component(fmu: Any) -> int:
    c = fmu.component
    return int(c.value if isinstance(c, ctypes.c_void_p) else c)


_I32, _VP, _SZ, _F64 = ctypes.c_int32, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_double


class Fmi:
    """What a plant asks of an FMU, whatever its FMI version and interface.

    Subclasses wrap one fmpy class (``fmpy_class``) and fill in their version's calls.
    fmpy raises on any status above warning; the plant turns that into our errors.
    """

    major: ClassVar[int]
    interface: ClassVar[str]
    functions: ClassVar[Sequence[str]]
    """The entry points the binary must export for this version and interface."""
    fmpy_class: ClassVar[type]
    step_call: ClassVar[str]
    """How a failed step is named in messages."""
    platform: ClassVar[str]
    """The folder of this platform's binary under ``binaries/`` in this FMI version."""

    def __init__(self, info: Any, folder: Path, identifier: str, logger: Logger,
                 substeps: int = 1):
        self.info = info
        self.logger = logger
        self.substeps = substeps
        """Model Exchange: RK4 sub-steps per step (co-simulation FMUs integrate on their own)."""
        self.fmu = self.fmpy_class(guid=info.token, unzipDirectory=str(folder),
                                   modelIdentifier=identifier, instanceName="plant")
        self.native_log: NativeLog | None = None
        """The FMU's log bounded in C (:mod:`pilead_fmi.fmu_log`), None: through ``logger``."""

    # -- life cycle (the plant calls these in order: instantiate or reset, setup_experiment,
    #    values, enter_initialization, exit_initialization) ----------------------------------

    def instantiate(self) -> None:
        raise NotImplementedError

    def reset(self) -> None:
        self.fmu.reset()

    def debug_logging(self) -> None:
        """Every log category the FMU declares switched on: a drive that refuses a command
        says why in one of them (a warning), then fails with a generic error; the error's
        line quotes those last words (:meth:`pilead_fmi.plant.Plant._last_message`). By no
        category named (FMI: nCategories = 0 is all of them): pythonfmu's FMUs given their
        own list of names log nothing at all. An FMU that declares none logs what it does
        with logging on; one that refuses the call still runs."""
        if getattr(self.info.description, "logCategories", None):
            with contextlib.suppress(Exception):
                self.fmu.setDebugLogging(True, [])

    def setup_experiment(self) -> None:
        """FMI 2's setupExperiment (start time 0); FMI 3 passes it on entering initialisation."""

    def enter_initialization(self) -> None:
        raise NotImplementedError

    def exit_initialization(self) -> None:
        self.fmu.exitInitializationMode()

    def terminate(self) -> None:
        self.fmu.terminate()

    def free(self) -> None:
        """Free the instance and unload the library."""
        self.fmu.freeInstance()

    # -- values ------------------------------------------------------------------------------

    def set_value(self, vr: int, type_: str, value: float | bool) -> None:
        """Set one variable of FMI 3 type name ``type_`` (Real is Float64)."""
        raise NotImplementedError

    def get_float64(self, vrs: Sequence[int]) -> list[float]:
        raise NotImplementedError

    def set_float64(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        raise NotImplementedError

    def get_boolean(self, vrs: Sequence[int]) -> list[bool]:
        return list(self.fmu.getBoolean(list(vrs)))

    # -- stepping ----------------------------------------------------------------------------

    def step(self, t: float, h: float) -> None:
        """Advance the plant from ``t`` by ``h`` through fmpy (the reference path); raises
        :class:`StepFailed` with the status the FMU returned."""
        raise NotImplementedError

    def kernel(self) -> tuple[Callable[..., tuple[int, int, int]], tuple]:
        """The compiled kernel of this version and interface, and its leading arguments: the
        FMU's entry points as ctypes functions and the instance pointer."""
        raise NotImplementedError


# -- FMI 2 --------------------------------------------------------------------------------


class Fmi2(Fmi):
    """FMI 2.0: the callbacks struct, setupExperiment, Real/Integer/Boolean accessors."""

    major = 2
    platform = fmpy.platform

    def instantiate(self) -> None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        def logger(env, name, status, category, message):  # noqa: ARG001
            self.logger(status, category, message)

        cb = fmi2CallbackFunctions()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.native_log = native_log() if self.native_log is None else self.native_log
        if self.native_log is not None:  # bounded in C, read when the experiment ends
            cb.logger = ctypes.cast(self.native_log.fmi2, fmi2CallbackLoggerTYPE)
            cb.componentEnvironment = self.native_log.env
        else:
            cb.logger = fmi2CallbackLoggerTYPE(logger)
            try:
                from fmpy.logging import addLoggerProxy
                addLoggerProxy(ctypes.byref(cb))
            except Exception:  # the proxy only formats printf arguments
                pass
        # The FMU keeps a pointer to the struct (FMI 2.0, 2.1.5): it must outlive the instance.
        self._callbacks = cb
        # Logging on: with it off an FMU must not call the logger at all (FMI 2.0, 2.1.5),
        # and its own error text would never reach the user.
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.debug_logging()

    def setup_experiment(self) -> None:
        self.fmu.setupExperiment(startTime=0.0)

    def enter_initialization(self) -> None:
        self.fmu.enterInitializationMode()

    def set_value(self, vr: int, type_: str, value: float | bool) -> None:
        if type_ in FLOAT_TYPES:
            self.fmu.setReal([vr], [float(value)])
        elif type_ == "Boolean":
            self.fmu.setBoolean([vr], [bool(value)])
        else:
            self.fmu.setInteger([vr], [int(value)])

    def get_float64(self, vrs: Sequence[int]) -> list[float]:
        return list(self.fmu.getReal(list(vrs)))

    def set_float64(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        self.fmu.setReal(list(vrs), list(values))

    def _accessors(self) -> tuple[Any, Any, Any]:
        rw = ctypes.CFUNCTYPE(_I32, _VP, _VP, _SZ, _VP)
        dll = self.fmu.dll
        return (rw(_address(dll, "fmi2SetReal")), rw(_address(dll, "fmi2GetReal")),
                rw(_address(dll, "fmi2GetBoolean")))


class Fmi2CoSimulation(Fmi2):
    interface = "CoSimulation"
    functions = FMI2_CS
    fmpy_class = fmpy.fmi2.FMU2Slave
    step_call = "doStep"

    def step(self, t: float, h: float) -> None:
        try:
            self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except FMICallException as exc:
            raise StepFailed(str(exc), exc.status) from None

    def kernel(self) -> tuple[Callable[..., tuple[int, int, int]], tuple]:
        from . import kernel

        do_step = ctypes.CFUNCTYPE(_I32, _VP, _F64, _F64, _I32)(
            _address(self.fmu.dll, "fmi2DoStep"))
        return kernel.run_fmi2, (do_step, *self._accessors(), _component(self.fmu))


# -- FMI 3 --------------------------------------------------------------------------------


class Fmi3(Fmi):
    """FMI 3.0: the log message callback, typed accessors per type, start time on entering
    initialisation."""

    major = 3
    platform = fmpy.platform_tuple
    functions = FMI3_ALL

    def instantiate(self) -> None:
        def log_message(env, status, category, message):  # noqa: ARG001
            self.logger(status, category, message)

        # fmpy passes no instance environment: the process's one log in C
        self.native_log = native_log(shared=True) if self.native_log is None \
            else self.native_log
        self.fmu.instantiate(loggingOn=True, logMessage=log_message if self.native_log is None
                             else self.native_log.fmi3)
        self.debug_logging()

    def enter_initialization(self) -> None:
        self.fmu.enterInitializationMode(startTime=0.0)

    def set_value(self, vr: int, type_: str, value: float | bool) -> None:
        if type_ in FLOAT_TYPES:
            self.fmu.setFloat64([vr], [float(value)])
        elif type_ == "Float32":
            self.fmu.setFloat32([vr], [float(value)])
        elif type_ == "Boolean":
            self.fmu.setBoolean([vr], [bool(value)])
        else:
            getattr(self.fmu, "set" + type_)([vr], [int(value)])

    def get_float64(self, vrs: Sequence[int]) -> list[float]:
        return list(self.fmu.getFloat64(list(vrs)))

    def set_float64(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        self.fmu.setFloat64(list(vrs), list(values))

    def _accessors(self) -> tuple[Any, Any, Any]:
        rw = ctypes.CFUNCTYPE(_I32, _VP, _VP, _SZ, _VP, _SZ)
        dll = self.fmu.dll
        return (rw(_address(dll, "fmi3SetFloat64")), rw(_address(dll, "fmi3GetFloat64")),
                rw(_address(dll, "fmi3GetBoolean")))


class Fmi3CoSimulation(Fmi3):
    interface = "CoSimulation"
    fmpy_class = fmpy.fmi3.FMU3Slave
    step_call = "doStep"

    def step(self, t: float, h: float) -> None:
        try:
            _, terminate, _, _ = self.fmu.doStep(currentCommunicationPoint=t,
                                                 communicationStepSize=h)
        except FMICallException as exc:
            raise StepFailed(str(exc), exc.status) from None
        if terminate:  # as the kernel: an FMU that ends the simulation failed the run
            raise StepFailed("the FMU asked to terminate the simulation", 3)

    def kernel(self) -> tuple[Callable[..., tuple[int, int, int]], tuple]:
        from . import kernel

        do_step = ctypes.CFUNCTYPE(_I32, _VP, _F64, _F64, ctypes.c_bool, _VP, _VP, _VP, _VP)(
            _address(self.fmu.dll, "fmi3DoStep"))
        return kernel.run_fmi3, (do_step, *self._accessors(), _component(self.fmu))


# -- Model Exchange --------------------------------------------------------------------------


class ModelExchange(Fmi):
    """Model Exchange, either version: the FMU's equations integrated here by
    :func:`pilead_fmi.integrator.integrate`, ``substeps`` RK4 sub-steps a step, with the FMI
    event iteration at every event. The version-specific calls are the subclass's:
    ``_update_discrete_states`` (fmpy returns the same six values for FMI 2's
    newDiscreteStates and FMI 3's updateDiscreteStates) and the derivative getter."""

    interface = "ModelExchange"
    step_call = "Model Exchange integration"

    def exit_initialization(self) -> None:
        self.fmu.exitInitializationMode()
        # The FMU leaves initialisation in event mode: the first event iteration at t = 0.
        nx, nz = self._sizes()
        self.x, self.z = np.zeros(nx), np.zeros(nz)
        self._work, self._z1 = np.zeros((6, nx)), np.zeros(nz)
        self._flags = np.zeros(2, dtype=np.uint8)
        self.t = 0.0
        self._event_iteration()
        self.needs_completed = bool(self.info.description.modelExchange
                                    .needsCompletedIntegratorStep)

    def _sizes(self) -> tuple[int, int]:
        md = self.info.description
        return md.numberOfContinuousStates, md.numberOfEventIndicators

    def _event_iteration(self) -> None:
        """Update the discrete states until the FMU is settled, then back to continuous time
        with the states and indicators read afresh."""
        for _ in range(MAX_EVENT_ITERATIONS):
            need, terminate, _, _, defined, t_next = self._update_discrete_states()
            if terminate:
                raise StepFailed("the FMU asked to terminate the simulation", 3)
            if not need:
                break
        else:
            raise StepFailed(f"the FMU's discrete states did not settle in "
                             f"{MAX_EVENT_ITERATIONS} iterations", 3)
        self.t_event = t_next if defined else math.inf
        self.fmu.enterContinuousTimeMode()
        if len(self.x):
            self.fmu.getContinuousStates(_f64(self.x), len(self.x))
        if len(self.z):
            self.fmu.getEventIndicators(_f64(self.z), len(self.z))

    def _update_discrete_states(self) -> tuple:
        raise NotImplementedError

    def _get_derivatives(self, dx: Any, nx: int) -> int:
        raise NotImplementedError

    def _completed(self, comp: int, no_set_prior: bool, p_enter: int, p_terminate: int) -> int:
        del comp, no_set_prior, p_enter, p_terminate  # the integrator reads self._flags
        self._flags[0], self._flags[1] = self.fmu.completedIntegratorStep()
        return 0

    def step(self, t: float, h: float) -> None:
        """One tick on the grid [k h, (k + 1) h] through fmpy's Model Exchange API, with the
        integrator the compiled kernel runs (its source, interpreted)."""
        from . import integrator

        k = round(t / h)
        j = 0
        fmu = self.fmu
        try:
            for _ in range(MAX_EVENTS + 1):
                self.t, j, why, _ = integrator.integrate.py_func(
                    lambda comp, time: fmu.setTime(time),
                    lambda comp, p, n: fmu.setContinuousStates(_f64(p), n),
                    lambda comp, p, n: self._get_derivatives(_f64(p), n),
                    lambda comp, p, n: fmu.getEventIndicators(_f64(p), n),
                    self._completed, 0, self._flags, True, self.needs_completed, self.t,
                    k * h, (k + 1) * h, self.substeps, j, self.t_event, self.x, self.z,
                    self._work, self._z1)
                if why == integrator.REACHED:
                    return
                if why == integrator.TERMINATE:
                    raise StepFailed("the FMU asked to terminate the simulation", 3)
                fmu.enterEventMode()
                self._event_iteration()
        except FMICallException as exc:
            raise StepFailed(str(exc), exc.status) from None
        raise StepFailed(f"the FMU's events did not settle ({MAX_EVENTS} in one step)", 0,
                         unsettled=True)

    def _me_entry_points(self, prefix: str, derivatives: str, boolean: type) -> tuple:
        """The Model Exchange entry points both versions share in shape."""
        dll = self.fmu.dll
        array = ctypes.CFUNCTYPE(_I32, _VP, _VP, _SZ)
        one = ctypes.CFUNCTYPE(_I32, _VP)
        return (ctypes.CFUNCTYPE(_I32, _VP, _F64)(_address(dll, prefix + "SetTime")),
                array(_address(dll, prefix + "SetContinuousStates")),
                array(_address(dll, prefix + "GetContinuousStates")),
                array(_address(dll, prefix + derivatives)),
                array(_address(dll, prefix + "GetEventIndicators")),
                ctypes.CFUNCTYPE(_I32, _VP, boolean, _VP, _VP)(
                    _address(dll, prefix + "CompletedIntegratorStep")),
                one(_address(dll, prefix + "EnterEventMode")))

    def _me_tail(self, enter_ct: Any) -> tuple:
        return (enter_ct, _component(self.fmu), len(self.x), len(self.z), self.substeps,
                self.needs_completed, self.t_event)


def _f64(address: Any) -> Any:
    """A ctypes double pointer at an address (or to a numpy array), for fmpy's ME calls."""
    if isinstance(address, np.ndarray):
        address = address.ctypes.data
    return ctypes.cast(address, ctypes.POINTER(ctypes.c_double))


class Fmi2ModelExchange(ModelExchange, Fmi2):
    functions = FMI2_ME
    fmpy_class = fmpy.fmi2.FMU2Model

    def _update_discrete_states(self) -> tuple:
        return self.fmu.newDiscreteStates()

    def _get_derivatives(self, dx: Any, nx: int) -> int:
        return self.fmu.getDerivatives(dx, nx)

    def kernel(self) -> tuple[Callable[..., tuple[int, int, int]], tuple]:
        from . import kernel

        dll = self.fmu.dll
        (set_time, set_x, get_x, get_dx, get_z, completed,
         enter_event) = self._me_entry_points("fmi2", "GetDerivatives", _I32)
        new_discrete_states = ctypes.CFUNCTYPE(_I32, _VP, _VP)(
            _address(dll, "fmi2NewDiscreteStates"))
        enter_ct = ctypes.CFUNCTYPE(_I32, _VP)(_address(dll, "fmi2EnterContinuousTimeMode"))
        return kernel.run_fmi2_me, (*self._accessors(), set_time, set_x, get_x, get_dx, get_z,
                                    completed, enter_event, new_discrete_states,
                                    *self._me_tail(enter_ct))


class Fmi3ModelExchange(ModelExchange, Fmi3):
    fmpy_class = fmpy.fmi3.FMU3Model

    def _sizes(self) -> tuple[int, int]:
        # FMI 3 sizes may follow structural parameters: ask the instance.
        return self.fmu.getNumberOfContinuousStates(), self.fmu.getNumberOfEventIndicators()

    def _update_discrete_states(self) -> tuple:
        return self.fmu.updateDiscreteStates()

    def _get_derivatives(self, dx: Any, nx: int) -> int:
        return self.fmu.getContinuousStateDerivatives(dx, nx)

    def kernel(self) -> tuple[Callable[..., tuple[int, int, int]], tuple]:
        from . import kernel

        dll = self.fmu.dll
        (set_time, set_x, get_x, get_dx, get_z, completed,
         enter_event) = self._me_entry_points("fmi3", "GetContinuousStateDerivatives",
                                              ctypes.c_bool)
        update_discrete_states = ctypes.CFUNCTYPE(_I32, _VP, _VP, _VP, _VP, _VP, _VP, _VP)(
            _address(dll, "fmi3UpdateDiscreteStates"))
        enter_ct = ctypes.CFUNCTYPE(_I32, _VP)(_address(dll, "fmi3EnterContinuousTimeMode"))
        return kernel.run_fmi3_me, (*self._accessors(), set_time, set_x, get_x, get_dx, get_z,
                                    completed, enter_event, update_discrete_states,
                                    *self._me_tail(enter_ct))


ADAPTERS: dict[tuple[int, str], type[Fmi]] = {
    (cls.major, cls.interface): cls
    for cls in (Fmi2CoSimulation, Fmi3CoSimulation, Fmi2ModelExchange, Fmi3ModelExchange)
}
"""The adapter of each (FMI major version, interface)."""
