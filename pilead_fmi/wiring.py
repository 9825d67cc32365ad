"""Which plant, wired how: one description for the command line, the API, a matrix and
replay, and the one set of rules that says whether an FMU can be wired so.

:class:`PlantSpec` names the plant (a built-in model, or an FMU file and which of its
variables play which part in the loop) and what the user knows of it (travel, the drive's
range, rest position, feed-forward, start values). It checks what it can alone when it is
made. :func:`check_wiring` checks it against the FMU's model description: opening the plant
(:func:`pilead_fmi.runners.open_plant`) and a matrix's check before anything runs
(:mod:`pilead_fmi.batch.validate`) call the same function, so a matrix that passes its check
opens, and a wiring mistake is exit 2 before anything runs, wherever it is made.

Its own module, not a part of :mod:`pilead_fmi.runners`: it imports neither numpy nor fmpy,
so that a batch client builds the specs of all its scenarios and a Dask client ships them
without loading the loop. Every wiring option is one field here; the command line, the
matrix, the session log and replay take the fields by name.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from . import builtin
from .checks import Check, check_all
from .errors import InputError

if TYPE_CHECKING:
    from .plant import FmuInfo, Variable

__all__ = ["DEFAULT_UNITS", "PlantSpec", "Roles", "check_wiring", "fmu_exists", "input_range",
           "units"]

DT = 1e-4
"""The loop's tick unless a user asks for another (the paper's 10 kHz board)."""
MIN_DT, MAX_DT = 1e-6, 1e-2
"""The ticks the loop runs at: a tick is a whole number of microseconds on the session log's
timeline, and below 100 Hz a motion axis's loop is no longer what the method tunes."""

DEFAULT_UNITS = {"input": "V", "output": "m", "disturbance": "N"}
"""The units of a port whose FMU declares none: the paper's SI units (DESIGN: SI everywhere)."""


def _pair(value: Any, field: str, what: str) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"must be two numbers LO, HI ({what}), got {value!r}",
                         field) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise InputError(f"must be two finite numbers LO < HI ({what}), got {lo:g}, {hi:g}",
                         field)
    return lo, hi


def _finite(value: Any, field: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or \
            not math.isfinite(value):
        raise InputError(f"must be a finite number, got {value!r}", field)
    return float(value)


@dataclasses.dataclass(frozen=True)
class Roles:
    """The FMU variables that play a part in the loop (a built-in plant's from its profile)."""

    input: str
    output: str
    disturbance: str | None
    true_output: str | None
    contact: str | None
    seed_param: str | None
    record: tuple[str, ...]

    @property
    def extras(self) -> tuple[str, ...]:
        """Every output recorded beside the measured one, each once."""
        names = (*self.record, self.true_output, self.contact)
        return tuple(dict.fromkeys(n for n in names if n))


SEEDS = (1, 2**31 - 1)
"""The noise seeds an experiment sends to the seed parameter (:func:`pilead_fmi.session.seed_for`):
the parameter's declared range must take them all."""

WIRED = ("input", "output", "disturbance", "true_output", "contact", "seed_param", "record")
"""The fields that name FMU variables: a built-in plant brings its own."""


def fmu_exists(fmu: str | os.PathLike) -> None:
    """Refuse an FMU file that is not there, naming it before the wiring it would need (the
    command line checks it first); the name of a built-in plant given as a file points to
    ``--model``. A spec read back from a log may name an FMU that has moved: not checked."""
    if os.path.exists(fmu):
        return
    name = os.path.basename(os.fspath(fmu)).removesuffix(".fmu")
    if name in builtin.MODELS:
        raise InputError(f"no file {os.fspath(fmu)!r}; {name} is a built-in plant: give "
                         f"--model {name} (a path ending in .fmu for an FMU file)", "fmu")
    raise InputError(f"FMU {os.fspath(fmu)} not found: check the path", "fmu")

@dataclasses.dataclass(frozen=True)
class PlantSpec:
    """Which plant, and how it is wired into the loop.

    Parameters
    ----------
    fmu : str, optional
        A co-simulation FMU file (FMI 2.0 or 3.0). None: the built-in ``model``.
    model : str
        The built-in plant: ``vcm_actuator`` (the paper's voice-coil actuator, default) or
        ``linear_servo``. Only without ``fmu``.
    fmi : int
        FMI version of the built-in plant's FMU, 2 or 3 (an FMU file has its own).
    input : str
        The FMU's control input u (a Float64 input). Required with ``fmu``.
    output : str
        The FMU's measured position y (a Float64 output). Required with ``fmu``.
    disturbance : str, optional
        The FMU's disturbance force input, which the press of Fig. 9 drives.
    true_output : str, optional
        The FMU output that is the true position, recorded as the trace's ``y_true``.
    contact : str, optional
        A Boolean output that flags end-stop contact: it stops a run.
    record : tuple of str
        Further outputs recorded every tick (Float64 or Boolean).
    seed_param : str, optional
        The FMU parameter each experiment's noise seed goes to. Without it, the session
        seed has no effect on an FMU file's noise.
    params : mapping of str to float or bool
        Start values of FMU parameters by name (dotted Modelica names as they are,
        ``motor.J``); true/false for a Boolean parameter.
    u_ff : float, optional
        Constant feed-forward u (default: the built-in actuator's gravity compensation,
        else 0).
    u_range : (float, float), optional
        The drive's range [u_min, u_max] in the input's unit; overrides what the FMU
        declares. It sets the saturated fraction, and the loop gain k is found from it.
    travel : (float, float), optional
        The output's travel [x_min, x_max], for the safety envelope; overrides the plant's.
    x0 : float, optional
        The rest position, from which every step starts (default: the plant's).
    interface : {"auto", "cs", "me"}
        The FMU's interface to run: Co-Simulation, Model Exchange (integrated by
        :mod:`pilead_fmi.integrator`), or auto: Co-Simulation where the FMU has it.
    me_substeps : int, optional
        RK4 sub-steps per tick of a Model Exchange FMU (default: the plant's, 4).
    dt : float
        The loop's tick, s: 1e-4 (10 kHz, the paper's board) unless an FMU cannot take
        it; a whole multiple of a microsecond, at most 0.01 s (100 Hz). The controllers are
        discretised at it and every trace records it.

    Examples
    --------
    >>> PlantSpec().roles().output                    # the built-in actuator, FMI 2.0
    'x_meas'
    >>> drive = PlantSpec(fmu="drive.fmu", input="u_cmd", output="x_enc", true_output="x",
    ...                   disturbance="f_load", u_range=[-24, 24], params={"motor.J": 2e-5})
    >>> drive.u_range, drive.roles().extras
    ((-24.0, 24.0), ('x',))
    >>> PlantSpec(travel=(0.05, 0.0))
    Traceback (most recent call last):
    ...
    pilead_fmi.errors.InputError: travel: must be two finite numbers LO < HI (...), got 0.05, 0
    """

    fmu: str | None = None
    model: str = "vcm_actuator"
    fmi: int = 2
    input: str | None = None
    output: str | None = None
    disturbance: str | None = None
    true_output: str | None = None
    contact: str | None = None
    record: tuple[str, ...] = ()
    seed_param: str | None = None
    params: Mapping[str, float | bool] = dataclasses.field(default_factory=dict)
    u_ff: float | None = None
    u_range: tuple[float, float] | None = None
    travel: tuple[float, float] | None = None
    x0: float | None = None
    interface: str = "auto"
    me_substeps: int | None = None
    dt: float = DT

    def __post_init__(self) -> None:
        # Normalised once, so that a spec from the command line, TOML, JSON or Python is
        # the same value: tuples (not lists), a plain dict, floats.
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        if self.fmu is not None:
            put("fmu", os.fspath(self.fmu))
            if not self.fmu.strip():
                raise InputError("is empty: give the path of an FMU file, or leave it out for "
                                 "the built-in plant", "fmu")
        put("record", tuple(self.record or ()))
        put("params", dict(self.params or {}))
        put("u_range", _pair(self.u_range, "u_range", "the drive's range"))
        put("travel", _pair(self.travel, "travel", "the output's travel"))
        put("u_ff", _finite(self.u_ff, "u_ff"))
        put("x0", _finite(self.x0, "x0"))
        _finite(self.dt, "dt")
        check_all(self, _SPEC_CHECKS)
        put("dt", round(self.dt * 1e6) / 1e6)
        for name, value in self.params.items():
            if not (isinstance(name, str) and name.strip()):
                raise InputError(f"a start value needs a parameter name, got {name!r}",
                                 "params")
            if not isinstance(value, bool) and _finite(value, f"params.{name}") is None:
                raise InputError("needs a value", f"params.{name}")
        check_all(self, _BUILTIN_CHECKS)
        if self.fmu is None:
            given = next((n for n in WIRED if getattr(self, n)), None)
            if given:
                raise InputError(f"{self.model} is a built-in plant with its own wiring; a "
                                 "variable name is for an FMU file", given)
        else:
            for name in ("input", "output"):
                if getattr(self, name) is None:
                    raise InputError(f"{os.path.basename(self.fmu)} needs its {name} named "
                                     "(`pilead-fmi inspect FMU` lists its variables)", name)

    @property
    def profile(self) -> builtin.Profile | None:
        """The built-in plant's profile (None for an FMU file)."""
        return None if self.fmu else builtin.profile(self.model)

    def roles(self) -> Roles:
        """Which FMU variables play which part: the spec's, or the built-in profile's."""
        p = self.profile
        if p is not None:
            return Roles(p.input, p.output, p.disturbance, p.true_output, p.contact,
                         p.seed_parameter, p.extras)
        assert self.input and self.output
        return Roles(self.input, self.output, self.disturbance, self.true_output,
                     self.contact, self.seed_param, self.record)

    def stepping(self) -> dict[str, Any]:
        """How :class:`~pilead_fmi.plant.Plant` steps the FMU (its keywords): the interface,
        the tick and, where given, Model Exchange's RK4 sub-steps."""
        return {"interface": self.interface, "dt": self.dt} | (
            {"me_substeps": self.me_substeps} if self.me_substeps else {})

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if self.fmu:  # an FMU file's spec names no built-in model (the default is no fact)
            del d["model"]
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> PlantSpec:
        """The spec a session log recorded (the names of older logs too)."""
        d = dict(d)
        if "fmi_version" in d:  # before the one PlantSpec, fmi and record had other names
            d.setdefault("fmi", d.pop("fmi_version"))
        if "extras" in d:
            extras = d.pop("extras") or ()
            d.setdefault("record", [] if d.get("fmu") is None else
                         [n for n in extras if n != d.get("contact")])
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _tick(v: Any, _: Any) -> bool:
    """A tick of MIN_DT to MAX_DT s, a whole number of microseconds."""
    return v is not None and MIN_DT <= v <= MAX_DT and abs(v * 1e6 - round(v * 1e6)) <= 1e-6


def _named(v: Any, _: Any) -> bool:
    return isinstance(v, str) and bool(v.strip())


_SPEC_CHECKS = (
    Check("dt", _tick, f"must be a tick of {MIN_DT:g} to {MAX_DT:g} s, a whole number of "
          "microseconds, got {v!r}"),
    Check("interface", lambda v, _: v in ("auto", "cs", "me"),
          "must be auto, cs or me, got {v!r}"),
    # 1000 is plant.MAX_SUBSTEPS, not imported here: the plant would load fmpy and numpy
    # into batch's light client.
    Check("me_substeps", lambda v, _: v is None or (
        isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 1000),
        "must be a whole number from 1 to 1000, got {v!r}"),
    *(Check(name, lambda v, _: v is None or _named(v, _), "must name a variable, got {v!r}")
      for name in ("input", "output", "disturbance", "true_output", "contact", "seed_param")),
    Check("record", _named, "must name outputs, got {v!r}", each=True),
    Check("disturbance", lambda v, s: v is None or v != s.input,
          "{v!r} is the control input already: the disturbance needs an input of its own "
          "(or leave it out)"),
)
"""The checks of :class:`PlantSpec` that are one field's (or two's), in the order made; the
start values are checked after them, then what a built-in plant or an FMU file needs."""

_BUILTIN_CHECKS = (
    # A built-in plant by its name and FMI version (an FMU file has its own).
    Check("model", lambda v, s: s.fmu is not None or v in builtin.PROFILES,
          "unknown built-in plant {v!r}: use one of " + ", ".join(builtin.MODELS)
          + ", or an FMU file"),
    Check("fmi", lambda v, s: s.fmu is not None or v in (2, 3),
          "unknown FMI version {v!r}: use 2 or 3"),
)
"""What a built-in plant needs: checked after the start values."""


# -- the rules against the model description -----------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Port:
    role: str  # as messages name it
    causalities: tuple[str, ...]
    types: tuple[str, ...]


PORTS = {
    "input": _Port("input", ("input",), ("Float64",)),
    "output": _Port("output", ("output",), ("Float64",)),
    "disturbance": _Port("disturbance input", ("input",), ("Float64",)),
    "true_output": _Port("true output", ("output", "local"), ("Float64",)),
    "contact": _Port("contact flag", ("output", "local"), ("Boolean",)),
    "record": _Port("recorded output", ("output", "local"), ("Float64", "Boolean")),
}
"""What each wired variable must be. The loop reads and writes Float64 only; a contact flag
is a Boolean; what is recorded is either."""

NUMERIC = ("Float64", "Float32", "Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16",
           "Int32", "UInt32", "Int64", "UInt64")
"""Variable types a number can be set to (a Boolean takes true/false, or 0/1)."""


def _type_name(types: tuple[str, ...]) -> str:
    return " or ".join("Float64 (Real)" if t == "Float64" else t for t in types)


def _port_problem(info: FmuInfo, field: str, name: str) -> InputError | None:
    port = PORTS[field]
    try:
        v = info.variable(name, port.role, lambda v: v.causality in port.causalities
                          and v.type in port.types and not v.dimensions)
    except InputError as exc:
        return InputError(exc.message, field)
    file = info.path.name
    if v.causality not in port.causalities:
        return InputError(f"{file}: {name!r} has causality {v.causality}, but the {port.role} "
                          f"must be an {' or '.join(port.causalities)}: pick another variable",
                          field)
    if v.dimensions:
        return InputError(f"{file}: {name!r} is an array "
                          f"({' x '.join(str(d) for d in v.dimensions)}), but the {port.role} "
                          "must be a scalar: pick a scalar variable", field)
    if v.type not in port.types:
        return InputError(f"{file}: {name!r} is {v.type}, but the {port.role} must be "
                          f"{_type_name(port.types)}: pick another variable", field)
    return None


def _settable(info: FmuInfo) -> list[Variable]:
    """What FMI lets be set before initialisation (:attr:`Variable.settable`)."""
    return [v for v in info.variables if v.settable]


def _start_problem(info: FmuInfo, name: str, value: float | bool) -> InputError | None:
    field = f"params.{name}"
    file = info.path.name
    v = next((v for v in info.variables if v.name == name), None)
    if v is None:
        known = [v.name for v in _settable(info) if v.causality == "parameter"]
        close = difflib.get_close_matches(name, known, n=2, cutoff=0.5)
        hint = f"did you mean {' or '.join(close)}? " if close else ""
        return InputError(f"{file} has no parameter {name!r} to set: {hint}its parameters are "
                          f"{', '.join(known)}", field)
    problem = v.start_problem(value)  # the plant's own rules, where the FMU is not yet loaded
    return InputError(f"{file}: {problem}", field) if problem else None


def check_wiring(spec: PlantSpec, info: FmuInfo) -> list[InputError]:
    """What is wrong with wiring this FMU so, each problem with the field at fault.

    The one rule set: every variable named exists and can play its part (causality and
    type, :data:`PORTS`), the seed goes to a numeric parameter, and every start value names
    a settable variable of a type that takes it.

    Parameters
    ----------
    spec : PlantSpec
        The wiring; a built-in plant's comes from its profile.
    info : FmuInfo
        The FMU's model description, from :func:`pilead_fmi.plant.inspect_fmu`.

    Returns
    -------
    list of InputError
        Empty when the wiring holds; else one error per problem, in the order of the fields.

    Examples
    --------
    >>> from pilead_fmi.build import build_fmu
    >>> from pilead_fmi.plant import inspect_fmu
    >>> info = inspect_fmu(build_fmu("vcm_actuator", 2).path)
    >>> drive = PlantSpec(fmu=str(info.path), input="u", output="contact")
    >>> [(e.field, e.message.split(": ")[1]) for e in check_wiring(drive, info)]
    [('output', "'contact' is Boolean, but the output must be Float64 (Real)")]
    """
    roles = spec.roles()
    out: list[InputError] = []
    for field in ("input", "output", "disturbance", "true_output", "contact"):
        name = getattr(roles, field)
        if name is not None and (problem := _port_problem(info, field, name)):
            out.append(problem)
    for name in roles.record:
        if problem := _port_problem(info, "record", name):
            out.append(problem)
    if roles.seed_param is not None:
        v = next((v for v in _settable(info) if v.name == roles.seed_param), None)
        lo, hi = SEEDS
        if v is None or v.type not in NUMERIC:
            out.append(InputError(f"{info.path.name} has no numeric parameter "
                                  f"{roles.seed_param!r} for the noise seed: name one of its "
                                  "parameters (`pilead-fmi inspect FMU`)", "seed_param"))
        elif (v.min is not None and v.min > lo) or (v.max is not None and v.max < hi):
            out.append(InputError(f"{info.path.name}: {v.name!r} takes {v.range_text()}, but "
                                  f"the noise seeds are whole numbers from {lo} to {hi}: name "
                                  "the FMU's seed parameter (`pilead-fmi inspect FMU`)",
                                  "seed_param"))
    for name, value in spec.params.items():
        if problem := _start_problem(info, name, value):
            out.append(problem)
    return out


def input_range(spec: PlantSpec, info: FmuInfo) -> tuple[float, float] | None:
    """The drive's range [u_min, u_max]: given (``u_range``), else a built-in plant's
    amplifier limits, else the input's declared min and max (None where not declared)."""
    if spec.u_range is not None:
        return spec.u_range
    p = spec.profile
    if p is not None and p.u_range_parameters:
        def start(name: str) -> float:
            value = spec.params.get(name, info.variable(name).start)
            return float(value) if value is not None else math.nan

        lo, hi = (start(n) for n in p.u_range_parameters)
        return (lo, hi) if lo < hi else None
    v = info.variable(spec.roles().input)
    return (v.min, v.max) if v.min is not None and v.max is not None and v.min < v.max else None


def units(spec: PlantSpec, info: FmuInfo) -> dict[str, str]:
    """The units of the input, the output and (where wired) the disturbance: as the FMU
    declares them, else :data:`DEFAULT_UNITS`."""
    roles = spec.roles()
    ports = {"input": roles.input, "output": roles.output, "disturbance": roles.disturbance}
    return {k: info.variable(name).unit or DEFAULT_UNITS[k]
            for k, name in ports.items() if name is not None}
