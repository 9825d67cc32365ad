"""The one validator of batch: what a scenario may hold, checked before anything runs.

Two moments, one module. While the matrix file is read, each value is checked against its
field (:data:`FIELDS`): those problems are found without the package's heavy parts. The
settings and the FMU variable names are checked where the scenarios run
(:func:`check_specs`, in a slot's child process, a Dask worker's on a cluster), against the
installed settings classes and the FMU itself; the problems come back to be placed on the
lines of the matrix file.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from ..errors import InputError
from ..vocabulary import LOG_LEVELS, PROCEDURES
from ..wiring import PlantSpec, check_wiring, input_range

if TYPE_CHECKING:
    from .matrix import ScenarioSpec


# -- TOML values ------------------------------------------------------------------------------


def kind_of(v: Any) -> str:
    """What a TOML value is, for messages."""
    if isinstance(v, bool):
        return f"a boolean ({str(v).lower()})"
    if isinstance(v, int):
        return f"an integer ({v})"
    if isinstance(v, float):
        return f"a number ({v:g})" if math.isfinite(v) else f"no finite number ({v:g})"
    if isinstance(v, str):
        return f"a string ({v!r})"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return f"a {type(v).__name__}"


def is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def same(a: Any, b: Any) -> bool:
    """Equality of TOML values, numbers within rounding."""
    if is_number(a) and is_number(b):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-15)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def did_you_mean(name: str, known: Sequence[str]) -> str:
    """``did you mean 'x'? `` for the known name nearest to ``name``, else nothing."""
    close = difflib.get_close_matches(name, known, n=1)
    return f"did you mean {close[0]!r}? " if close else ""


# -- the fields of a scenario -----------------------------------------------------------------


Check = Callable[[Any], str | None]


def check_string(v: Any) -> str | None:
    if isinstance(v, str) and v.strip():
        return None
    return f"expected a non-empty string, got {kind_of(v)}"


def _seed(v: Any) -> str | None:
    if isinstance(v, int) and not isinstance(v, bool) and v >= 0:
        return None
    return f"expected a non-negative integer, got {kind_of(v)}"


def _boolean(v: Any) -> str | None:
    return None if isinstance(v, bool) else f"expected true or false, got {kind_of(v)}"


def _choice(*options: Any) -> Check:
    def check(v: Any) -> str | None:
        if isinstance(v, bool) or v not in options:
            return f"expected one of {', '.join(map(repr, options))}, got {kind_of(v)}"
        return None
    return check


def check_strings(v: Any) -> str | None:
    if not isinstance(v, list):
        return f"expected an array of strings, got {kind_of(v)}"
    bad = next((x for x in v if check_string(x)), None)
    return None if bad is None else f"expected an array of strings, it holds {kind_of(bad)}"


def _param(v: Any) -> str | None:
    return None if is_number(v) or isinstance(v, bool) else \
        f"expected a number or a boolean start value, got {kind_of(v)}"


def _setting(v: Any) -> str | None:
    if is_number(v) or isinstance(v, bool):
        return None
    if isinstance(v, list) and all(is_number(x) for x in v):
        return None
    return f"expected a number or an array of numbers, got {kind_of(v)}"


PLANT_FIELDS = tuple(f.name for f in dataclasses.fields(PlantSpec)
                     if f.name not in ("fmu", "model", "params"))
"""The fields of :class:`~pilead_fmi.wiring.PlantSpec` a scenario has under their own names
(``fmu`` names a built-in plant or a file, ``params.NAME`` the start values)."""


def _typed(hint: Any) -> Check:
    return lambda v: _type_problem(v, hint)


FIELDS: dict[str, Check] = {
    "fmu": check_string,
    **{name: _typed(typing.get_type_hints(PlantSpec)[name]) for name in PLANT_FIELDS},
    "procedure": _choice(*PROCEDURES), "seed": _seed, "log": _choice(*LOG_LEVELS),
    "plots": _boolean,
}
"""The plain fields of a scenario and their type checks (a PlantSpec field's from its type;
what the value means PlantSpec checks itself); ``params``, ``settings`` (with
``settings.analysis``) and ``criteria`` are handled apart."""

ALL_FIELDS = (*FIELDS, "params", "settings", "criteria")

WORD_SETTINGS = ("kp_scan", "robustness")
"""Settings whose value is a word (``robustness = "quick"``); the words themselves are
checked with the settings (:func:`_settings_problems`)."""


LIST_SETTINGS = ("baselines",)
"""Settings whose value is an array of words (``baselines = ["relay", "fr"]``), checked as
words with the settings."""


def field_check(field: str) -> Check | None:
    """The check of a field path (``seed``, ``params.m``, ``settings.x_ref``), else None."""
    parts = field.split(".")
    if len(parts) == 1:
        return FIELDS.get(field)
    if parts[0] == "params":  # the rest is the parameter's name, dots and all (motor.J)
        return _param
    if parts[0] == "settings" and len(parts) == 2 and parts[1] in WORD_SETTINGS:
        return check_string
    if parts[0] == "settings" and len(parts) == 2 and parts[1] in LIST_SETTINGS:
        return check_strings
    if parts[0] == "settings" and (len(parts) == 2 and parts[1] != "analysis"
                                   or len(parts) == 3 and parts[1] == "analysis"):
        return _setting
    return None


def unknown_field(field: str, allow: Sequence[str] = ()) -> str:
    """Why a scenario cannot have the key ``field``, with the nearest known one."""
    head = field.split(".")[0]
    known = [*ALL_FIELDS, *allow]
    if head in ("params", "settings"):
        return (f"unknown key {field!r}: params take NAME = VALUE, settings NAME = VALUE "
                "(and settings.analysis.NAME = VALUE)")
    return f"unknown key {head!r}: {did_you_mean(head, known)}a scenario has {', '.join(known)}"


# -- checks where the scenarios run -----------------------------------------------------------
# They import the settings classes and the plant inside: they run in a scenario's process,
# and the batch command itself stays light (no numpy, no fmpy).


def _type_problem(value: Any, hint: Any) -> str | None:
    """Why a TOML value does not fit a settings field's type (None: it fits)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is str:
        return check_string(value)
    if origin is typing.Literal:
        return _choice(*args)(value)
    if hint is float:
        return None if is_number(value) else f"expected a number, got {kind_of(value)}"
    if hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        return None if ok else f"expected an integer, got {kind_of(value)}"
    if hint is bool:
        return _boolean(value)
    if origin in (types.UnionType, typing.Union):
        problems = [_type_problem(value, a) for a in args if a is not type(None)]
        return None if None in problems else problems[0]
    if origin is tuple:
        if not isinstance(value, list):
            return f"expected an array, got {kind_of(value)}"
        if len(args) == 2 and args[1] is Ellipsis:
            items = [args[0]] * len(value)
        elif len(value) != len(args):
            return f"expected an array of {len(args)} values, got {len(value)}"
        else:
            items = list(args)
        return next((p for v, a in zip(value, items, strict=True)
                     if (p := _type_problem(v, a))), None)
    return None


Problem = tuple[str, str, bool]
"""(field path, message, whether it is about the key rather than its value)."""


def _settings_problems(spec: ScenarioSpec) -> list[Problem]:
    from ..analysis import AnalysisSettings
    from ..api import settings_from
    from ..tuning import TuningSettings

    out = []
    for prefix, cls, values in (("settings", TuningSettings, spec.settings),
                                ("settings.analysis", AnalysisSettings, spec.analysis)):
        hints = typing.get_type_hints(cls)
        hints.pop("analysis", None)
        hints.pop("seed", None)
        for name, value in values:
            if name not in hints:
                out.append((f"{prefix}.{name}", f"unknown setting {name!r}: "
                            f"{did_you_mean(name, list(hints))}known are "
                            f"{', '.join(sorted(hints))}", True))
                continue
            problem = _type_problem(value, hints[name])
            if problem:
                out.append((f"{prefix}.{name}", problem, False))
    if out:
        return out
    try:
        settings_from(dict(spec.settings) | {"seed": spec.seed}, dict(spec.analysis) or None)
    except InputError as exc:
        given = dict(spec.settings) | {f"analysis.{k}": v for k, v in spec.analysis}
        field = f"settings.{exc.field}" if exc.field in given else "settings"
        out.append((field, exc.message, False))
    return out


def _fmu_problems(spec: ScenarioSpec) -> list[Problem]:
    from ..build import build_fmu
    from ..plant import inspect_fmu

    plant = spec.plant
    try:
        info = inspect_fmu(plant.fmu or build_fmu(plant.model, plant.fmi).path)
    except InputError as exc:
        return [("fmu", exc.message, False)]
    names = {v.name for v in info.variables}
    # A start value of a parameter the FMU does not have is about the key, not its value.
    out: list[Problem] = [(e.field or "fmu", e.message, bool(
        e.field and e.field.startswith("params.") and e.field[7:] not in names))
        for e in check_wiring(plant, info)]
    kp0 = dict(spec.settings).get("kp0")
    known = plant.profile is not None and plant.profile.kp0 is not None
    if not out and kp0 in (None, "auto") and not known and input_range(plant, info) is None:
        out.append(("fmu", f"{info.path.name} declares no range for its input "
                    f"{plant.roles().input!r}, from which the loop gain k is found: give "
                    "u_range = [LO, HI] (the drive's limits) or settings.kp0, the loop gain k "
                    "at which the P loop responds without oscillating (Section 2)", False))
    return out


Found = tuple[int, str, str, bool]
"""A problem of a scenario: (scenario index, field path, message, about the key)."""


def check_specs(specs: Sequence[ScenarioSpec]) -> list[Found]:
    """What is wrong with the scenarios' settings and FMU wiring, found where they run.
    Runs nothing; scenarios that share settings or an FMU are checked once."""
    out: list[Found] = []
    memo: dict[str, list[Problem]] = {}
    for spec in specs:
        for what, fn in (("s", _settings_problems), ("f", _fmu_problems)):
            key = repr((what, spec.settings, spec.analysis, spec.seed) if what == "s" else
                       (what, spec.plant, dict(spec.settings).get("kp0")))
            if key not in memo:
                memo[key] = fn(spec)
            out += [(spec.index, *p) for p in memo[key]]
    return out
