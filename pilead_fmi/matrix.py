"""The scenario matrix of ``pilead-fmi batch``: a TOML file, its scenarios and their criteria.

A matrix file has four parts (see ``examples/matrix.toml``)::

    [scenario]            # the fields every scenario starts from
    fmu = "vcm_actuator"  # a built-in plant, or a path to an FMU (relative to this file)
    procedure = "both"    # pilead, zn or both
    criteria = ["M in [30, 40]"]          # checked on every scenario's result JSON
    [scenario.settings]   # the settings of `pilead-fmi tune`, by their Python names
    x_ref = 0.009

    [matrix]              # axes: every combination becomes a scenario
    params.m = [0.35, 0.49]
    seed = [1, 2]

    [[exclude]]           # drop the combinations that match
    params.m = 0.35
    seed = 2

    [[include]]           # add fields or criteria to the matching scenarios, or add one
    params.m = 0.49
    criteria = ["Kp > 400"]

Everything here is checked before anything runs, and each problem is one message that
names the key path and its line in the file. :mod:`tomllib` keeps no positions, so
:class:`TomlLines` finds them in the text. Settings and FMU variable names are checked
where the scenarios run (:func:`pilead_fmi.batch.check_specs`), with the same installed
version; the errors come back here to be placed on their lines.
"""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import difflib
import hashlib
import itertools
import math
import re
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from .builtin import PROFILES
from .cache import sha256_file
from .errors import InputError
from .schema import ANY, PROCEDURE_CONTROLLERS, B, N, S, result_schema

TomlPath = tuple[str | int, ...]

BUILTIN_MODELS = tuple(PROFILES)
"""The built-in plants (taken from their profiles, which keep the batch command light: it
imports neither fmpy nor numpy, the scenarios' processes do)."""

PROCEDURES = ("pilead", "zn", "both")
"""pilead: the paper's steps 1-3 and the comparison; zn: the Ziegler-Nichols baseline
alone; both: the two with the PI-Lead against ZN-PID comparison (``pilead-fmi tune``)."""

LOG_LEVELS = ("full", "summary", "off")

DEFAULTS: dict[str, Any] = {"fmu": "vcm_actuator", "fmi": 2, "procedure": "both",
                            "log": "summary", "plots": False, "seed": 0}
"""Scenario fields a matrix need not give. ``log = "summary"`` keeps CI artifacts small
(experiments and decisions, not every tick); plots cost time on every scenario and are
switched on with ``plots = true``."""


# -- where a key is in the text ---------------------------------------------------------------


class TomlLines:
    """The line of every table, key and array element of a (valid) TOML text.

    A small scanner, not a parser: :mod:`tomllib` has already accepted the text, so this only
    walks it and notes where each key path starts.
    """

    _BARE = re.compile(r"[A-Za-z0-9_-]+")

    def __init__(self, text: str):
        self.text = text
        self._starts = [0] + [m.end() for m in re.finditer("\n", text)]
        self.lines: dict[TomlPath, int] = {}
        self._aot: dict[TomlPath, int] = {}
        self.i = 0
        # a construct the scanner does not know only costs the lines after it
        with contextlib.suppress(IndexError, ValueError):
            self._document()

    def line_of(self, path: TomlPath) -> int | None:
        """The line of ``path``, else of its longest known prefix (None: not found)."""
        for n in range(len(path), 0, -1):
            line = self.lines.get(tuple(path[:n]))
            if line is not None:
                return line
        return None

    # the scanner --------------------------------------------------------------------------

    def _line(self, pos: int) -> int:
        return bisect.bisect_right(self._starts, pos)

    def _peek(self, k: int = 1) -> str:
        return self.text[self.i:self.i + k]

    def _skip(self, newlines: bool) -> None:
        t = self.text
        while self.i < len(t):
            c = t[self.i]
            if c in " \t\r" or (newlines and c == "\n"):
                self.i += 1
            elif c == "#":
                j = t.find("\n", self.i)
                self.i = len(t) if j < 0 else j
            else:
                return

    def _key(self) -> list[str]:
        parts = []
        while True:
            self._skip(False)
            c = self._peek()
            if c in ('"', "'"):
                start = self.i
                self._string()
                parts.append(tomllib.loads(f"k = {self.text[start:self.i]}")["k"])
            else:
                m = self._BARE.match(self.text, self.i)
                if not m:
                    raise ValueError("not a key")
                parts.append(m.group())
                self.i = m.end()
            self._skip(False)
            if self._peek() != ".":
                return parts
            self.i += 1

    def _string(self) -> None:
        t = self.text
        for quote in ('"""', "'''", '"', "'"):
            if t.startswith(quote, self.i):
                break
        self.i += len(quote)
        while True:
            if quote[0] == '"' and t[self.i] == "\\":
                self.i += 2
                continue
            if t.startswith(quote, self.i):
                self.i += len(quote)
                while len(quote) == 3 and t.startswith(quote[0], self.i):  # """a"""" ends later
                    self.i += 1
                return
            self.i += 1

    def _value(self, path: TomlPath) -> None:
        c = self._peek()
        if c in ('"', "'"):
            self._string()
        elif c == "[":
            self.i += 1
            k = 0
            while True:
                self._skip(True)
                if self._peek() == "]":
                    self.i += 1
                    return
                self.lines.setdefault(path + (k,), self._line(self.i))
                self._value(path + (k,))
                self._skip(True)
                if self._peek() == ",":
                    self.i += 1
                k += 1
        elif c == "{":
            self.i += 1
            while True:
                self._skip(False)
                if self._peek() == "}":
                    self.i += 1
                    return
                line = self._line(self.i)
                key = tuple(self._key())
                self.lines.setdefault(path + key, line)
                self.i += 1  # '='
                self._skip(False)
                self._value(path + key)
                self._skip(False)
                if self._peek() == ",":
                    self.i += 1
        else:
            m = re.compile(r"[^,\]}\n#]*").match(self.text, self.i)
            self.i = m.end()

    def _document(self) -> None:
        table: TomlPath = ()
        t = self.text
        while True:
            self._skip(True)
            if self.i >= len(t):
                return
            line = self._line(self.i)
            if t.startswith("[[", self.i):
                self.i += 2
                key = tuple(self._key())
                self.i += 2
                n = self._aot.get(key, 0)
                self._aot[key] = n + 1
                table = key + (n,)
                self.lines.setdefault(key, line)
                self.lines.setdefault(table, line)
            elif t.startswith("[", self.i):
                self.i += 1
                key = tuple(self._key())
                self.i += 1
                table = self._resolve(key)
                self.lines.setdefault(table, line)
            else:
                key = tuple(self._key())
                self.lines.setdefault(table + key, line)
                self.i += 1  # '='
                self._skip(False)
                self._value(table + key)

    def _resolve(self, key: TomlPath) -> TomlPath:
        """``[include.settings]`` after ``[[include]]`` lies in the last include."""
        out: TomlPath = ()
        for part in key:
            out += (part,)
            if out in self._aot:
                out += (self._aot[out] - 1,)
        return out


def dotted(path: TomlPath) -> str:
    """``include[1].params.m``: a key path as people write it."""
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            name = p if re.fullmatch(r"[A-Za-z0-9_-]+", p) else f'"{p}"'
            out += ("." if out else "") + name
    return out


class MatrixErrors:
    """Problems found in a matrix file, each with its key path; raised as one InputError."""

    def __init__(self, file: Path, lines: TomlLines):
        self.file = file
        self.lines = lines
        self.items: list[tuple[int, str]] = []
        self._seen: set[tuple[int | None, str]] = set()

    def add(self, path: TomlPath, message: str) -> None:
        line = self.lines.line_of(path)
        where = f"{self.file.name}:{line}" if line else self.file.name
        text = f"{where}: {dotted(path)}: {message}" if path else f"{where}: {message}"
        # One problem once: a base field shared by many scenarios, or the values of one axis
        # that all share a bad key, are one message.
        key = (line, message)
        if key not in self._seen:
            self._seen.add(key)
            self.items.append((line or 0, text))

    def raise_any(self) -> None:
        if not self.items:
            return
        self.items.sort(key=lambda x: x[0])
        first = self.items[0][1]
        more = len(self.items) - 1
        raise InputError(first + (f" (and {more} more problem{'s' * (more > 1)} after it)"
                                  if more else ""))


# -- value checks ---------------------------------------------------------------------------


def kind_of(v: Any) -> str:
    """What a TOML value is, for messages."""
    if isinstance(v, bool):
        return f"a boolean ({str(v).lower()})"
    if isinstance(v, int):
        return f"an integer ({v})"
    if isinstance(v, float):
        return f"a number ({v:g})"
    if isinstance(v, str):
        return f"a string ({v!r})"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return f"a {type(v).__name__}"


def is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


Check = Callable[[Any], str | None]


def _string(v: Any) -> str | None:
    if isinstance(v, str) and v.strip():
        return None
    return f"expected a non-empty string, got {kind_of(v)}"


def _number(v: Any) -> str | None:
    return None if is_number(v) else f"expected a finite number, got {kind_of(v)}"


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


def _strings(v: Any) -> str | None:
    if not isinstance(v, list):
        return f"expected an array of strings, got {kind_of(v)}"
    bad = next((x for x in v if _string(x)), None)
    return None if bad is None else f"expected an array of strings, it holds {kind_of(bad)}"


def _travel(v: Any) -> str | None:
    if not (isinstance(v, list) and len(v) == 2 and all(is_number(x) for x in v) and v[0] < v[1]):
        return "expected [MIN, MAX] in m with MIN < MAX"
    return None


def _param(v: Any) -> str | None:
    return None if is_number(v) or isinstance(v, bool) else \
        f"expected a number or a boolean start value, got {kind_of(v)}"


def _setting(v: Any) -> str | None:
    if is_number(v) or isinstance(v, bool):
        return None
    if isinstance(v, list) and all(is_number(x) for x in v):
        return None
    return f"expected a number or an array of numbers, got {kind_of(v)}"


FIELDS: dict[str, Check] = {
    "fmu": _string, "fmi": _choice(2, 3), "input": _string, "output": _string,
    "disturbance": _string, "contact": _string, "record": _strings, "u_ff": _number,
    "x0": _number, "travel": _travel, "procedure": _choice(*PROCEDURES), "seed": _seed,
    "log": _choice(*LOG_LEVELS), "plots": _boolean,
}
"""The plain fields of a scenario and their checks; ``params``, ``settings`` (with
``settings.analysis``) and ``criteria`` are handled apart."""

ALL_FIELDS = (*FIELDS, "params", "settings", "criteria")


def field_check(field: str) -> Check | None:
    """The check of a field path (``seed``, ``params.m``, ``settings.x_ref``), else None."""
    parts = field.split(".")
    if len(parts) == 1:
        return FIELDS.get(field)
    if parts[0] == "params" and len(parts) == 2:
        return _param
    if parts[0] == "settings" and (len(parts) == 2 and parts[1] != "analysis"
                                   or len(parts) == 3 and parts[1] == "analysis"):
        return _setting
    return None


def _leaves(table: Mapping[str, Any], where: TomlPath, prefix: tuple[str, ...] = ()
            ) -> Iterator[tuple[str, Any, TomlPath]]:
    """(field path, value, TOML path) of every non-table value; quoted dotted keys split."""
    for key, value in table.items():
        parts = prefix + tuple(key.split("."))
        if isinstance(value, dict):
            yield from _leaves(value, where + (key,), parts)
        else:
            yield ".".join(parts), value, where + (key,)


# -- scenarios ------------------------------------------------------------------------------


@dataclasses.dataclass
class Draft:
    """A scenario while the matrix is expanded: field values and where each came from."""

    fields: dict[str, Any] = dataclasses.field(default_factory=dict)
    origin: dict[str, TomlPath] = dataclasses.field(default_factory=dict)
    criteria: list[tuple[str, TomlPath]] = dataclasses.field(default_factory=list)
    axes: dict[str, Any] = dataclasses.field(default_factory=dict)
    id: str | None = None
    where: TomlPath = ("scenario",)

    def copy(self) -> Draft:
        return Draft(dict(self.fields), dict(self.origin), list(self.criteria), dict(self.axes),
                     self.id, self.where)

    def merge(self, other: Draft) -> None:
        self.fields.update(other.fields)
        self.origin.update(other.origin)
        self.criteria += other.criteria


def _fields(table: Mapping[str, Any], where: TomlPath, errors: MatrixErrors,
            allow: Sequence[str] = ()) -> tuple[Draft, dict[str, tuple[Any, TomlPath]]]:
    """The scenario fields of a table, checked; keys in ``allow`` are handed back apart."""
    return _from_leaves(list(_leaves(table, where)), where, errors, allow)


def _from_leaves(leaves: Sequence[tuple[str, Any, TomlPath]], where: TomlPath,
                 errors: MatrixErrors, allow: Sequence[str] = ()
                 ) -> tuple[Draft, dict[str, tuple[Any, TomlPath]]]:
    d = Draft(where=where)
    extra: dict[str, tuple[Any, TomlPath]] = {}
    for field, value, path in leaves:
        if field in allow:
            extra[field] = (value, path)
            continue
        if field == "criteria":
            problem = _strings(value)
            if problem:
                errors.add(path, problem)
            else:
                d.criteria += [(text, path + (i,)) for i, text in enumerate(value)]
            continue
        check = field_check(field)
        if check is None:
            errors.add(path, _unknown(field, allow))
            continue
        problem = check(value)
        if problem:
            errors.add(path, problem)
            continue
        d.fields[field] = value
        d.origin[field] = path
    return d, extra


def _unknown(field: str, allow: Sequence[str] = ()) -> str:
    head = field.split(".")[0]
    known = [*ALL_FIELDS, *allow]
    if head in ("params", "settings"):
        return (f"unknown key {field!r}: params take NAME = VALUE, settings NAME = VALUE "
                "(and settings.analysis.NAME = VALUE)")
    close = difflib.get_close_matches(head, known, n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return f"unknown key {head!r}: {hint}a scenario has {', '.join(known)}"


@dataclasses.dataclass(frozen=True)
class Axis:
    """One ``[matrix]`` axis: a field with values, or a named group of field tables."""

    name: str
    label: str
    values: tuple[Any, ...]
    path: TomlPath
    groups: tuple[Draft, ...] = ()  # for a group axis, one draft per value

    @property
    def is_group(self) -> bool:
        return bool(self.groups)

    def matches(self, index: int, value: Any) -> bool:
        return same(self.values[index], value)


def same(a: Any, b: Any) -> bool:
    """Equality of TOML values, numbers within rounding."""
    if is_number(a) and is_number(b):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-15)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def id_part(value: Any) -> str:
    """An axis value as it appears in a scenario id: short, file-name safe."""
    if isinstance(value, bool):
        text = str(value).lower()
    elif isinstance(value, float):
        text = f"{value:.6g}"
    elif isinstance(value, list):
        text = "_".join(id_part(v) for v in value)
    elif isinstance(value, str) and (value.endswith(".fmu") or "/" in value):
        text = Path(value).stem
    else:
        text = str(value)
    return re.sub(r"[^A-Za-z0-9._+-]", "_", text)


def _axes(table: Mapping[str, Any], errors: MatrixErrors) -> list[Axis]:
    axes: list[Axis] = []
    for field, values, path in _leaves(table, ("matrix",)):
        if not isinstance(values, list):
            errors.add(path, f"an axis is an array of values, got {kind_of(values)}")
            continue
        if not values:
            errors.add(path, "this axis expands to nothing: give it at least one value")
            continue
        if field in ("criteria", "id"):
            errors.add(path, f"{field} cannot be an axis: add it with [[include]]")
            continue
        check = field_check(field)
        if check is None and all(isinstance(v, dict) for v in values):
            axes.append(_group_axis(field, values, path, errors))
            continue
        if check is None:
            errors.add(path, _unknown(field) + ", or an axis of named tables "
                       "(NAME = [{name = ..., fmu = ...}, ...])")
            continue
        ok = True
        for i, v in enumerate(values):
            problem = check(v)
            if problem:
                errors.add(path + (i,), problem)
                ok = False
        for i, v in enumerate(values):
            if any(same(v, w) for w in values[:i]):
                errors.add(path + (i,), f"the value {v!r} is repeated on this axis")
                ok = False
        if ok:
            axes.append(Axis(field, field.split(".")[-1], tuple(values), path))
    labels = [a.label for a in axes]
    return [dataclasses.replace(a, label=a.name) if labels.count(a.label) > 1 else a
            for a in axes]


def _group_axis(name: str, values: list[dict], path: TomlPath, errors: MatrixErrors) -> Axis:
    if "." in name:
        errors.add(path, f"a group axis needs a plain name, not {name!r}")
    names: list[Any] = []
    groups = []
    for i, table in enumerate(values):
        d, extra = _fields(table, path + (i,), errors, allow=("name",))
        value, where = extra.get("name", (None, path + (i,)))
        if _string(value):
            errors.add(where, "each table of a group axis needs name = \"...\" (for the "
                       "scenario id)")
            value = f"{name}{i}"
        elif value in names:
            errors.add(where, f"the name {value!r} is repeated on this axis")
        names.append(value)
        groups.append(d)
    return Axis(name, name, tuple(names), path, tuple(groups))


# -- criteria -------------------------------------------------------------------------------

OPS = ("<=", ">=", "==", "!=", "<", ">", "not in", "in")

Segment = tuple[str, Any]
"""("key", name), ("index", i) or ("select", ((key, value), ...))."""


@dataclasses.dataclass(frozen=True)
class Criterion:
    """A bound on a number of the result JSON, e.g. ``M in [30, 40]``."""

    text: str
    path_text: str
    path: tuple[Segment, ...]
    op: str
    bound: Any


class CriterionError(ValueError):
    """A criterion that cannot be read, or reads a path the result cannot have."""


_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")


def _split(text: str) -> tuple[str, str, str]:
    depth = 0
    quote = ""
    for i, c in enumerate(text):
        if quote:
            quote = "" if c == quote else quote
            continue
        if c in "\"'":
            quote = c
        elif c == "[":
            depth += 1
        elif c == "]":
            depth -= 1
        elif depth == 0:
            m = re.compile(r"\s+(not\s+in|in)\s").match(text, i)
            if m:
                return text[:i], "not in" if m.group(1) != "in" else "in", text[m.end():]
            for op in OPS[:6]:
                if text.startswith(op, i):
                    return text[:i], op, text[i + len(op):]
    raise CriterionError(f"no comparison in {text!r}: write PATH OP VALUE with OP one of "
                         f"{', '.join(OPS)}, e.g. 'M in [30, 40]'")


def _scalar(text: str) -> Any:
    t = text.strip()
    if len(t) >= 2 and t[0] == t[-1] and t[0] in "\"'":
        return t[1:-1]
    if t in ("true", "false"):
        return t == "true"
    try:
        return float(t)
    except ValueError:
        return t


def parse_path(text: str) -> tuple[Segment, ...]:
    """``evaluation[controller=PI-Lead,x_ref=0.01].metrics.overshoot`` as segments."""
    segs: list[Segment] = []
    i = 0
    t = text.strip()
    if not t:
        raise CriterionError("the criterion has no path before its comparison")
    while True:
        m = _NAME.match(t, i)
        if not m:
            raise CriterionError(f"expected a key at {t[i:]!r} in {t!r}")
        segs.append(("key", m.group()))
        i = m.end()
        while i < len(t) and t[i] == "[":
            j = t.find("]", i)
            if j < 0:
                raise CriterionError(f"unclosed '[' in {t!r}")
            inner = t[i + 1:j].strip()
            if re.fullmatch(r"-?\d+", inner):
                segs.append(("index", int(inner)))
            else:
                pairs = []
                for part in inner.split(","):
                    key, eq, value = part.partition("=")
                    if not eq or not _NAME.fullmatch(key.strip()):
                        raise CriterionError(f"select list elements with [KEY=VALUE,...] or "
                                             f"[INDEX], not [{inner}]")
                    pairs.append((key.strip(), _scalar(value)))
                segs.append(("select", tuple(pairs)))
            i = j + 1
        if i == len(t):
            return tuple(segs)
        if t[i] != ".":
            raise CriterionError(f"expected '.' or '[' at {t[i:]!r} in {t!r}")
        i += 1


def parse_criterion(text: str) -> Criterion:
    """Read ``PATH OP VALUE``; OP is < <= > >= == != or in / not in [LO, HI]."""
    path_text, op, rest = _split(text)
    path = parse_path(path_text)
    try:
        bound = tomllib.loads(f"v = {rest.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        raise CriterionError(f"{rest.strip()!r} is not a value: give a number, true/false, "
                             "a quoted string or [LO, HI]") from None
    if op in ("in", "not in"):
        if not (isinstance(bound, list) and len(bound) == 2 and all(map(is_number, bound))
                and bound[0] <= bound[1]):
            raise CriterionError(f"'{op}' needs [LO, HI] with LO <= HI, got {rest.strip()!r}")
    elif op in ("<", "<=", ">", ">=") and not is_number(bound):
        raise CriterionError(f"'{op}' needs a number, got {kind_of(bound)}")
    elif op in ("==", "!=") and not (is_number(bound) or isinstance(bound, str | bool)):
        raise CriterionError(f"'{op}' needs a number, a boolean or a string")
    return Criterion(text.strip(), path_text.strip(), path, op, bound)


def check_criterion(c: Criterion, procedure: str) -> None:
    """Raise CriterionError when the result of ``procedure`` cannot have the path, or its
    value cannot be compared so."""
    node: Any = result_schema(procedure)
    seen = ""
    for kind, arg in c.path:
        if node == ANY:
            break
        if kind == "key":
            if isinstance(node, list):
                raise CriterionError(f"{seen} is a list: select an element with [INDEX] or "
                                     f"[KEY=VALUE] before .{arg}")
            if not isinstance(node, dict) or arg not in node:
                keys = sorted(node) if isinstance(node, dict) else []
                close = difflib.get_close_matches(arg, keys, n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                where = f"{seen} has" if seen else "the result has"
                what = f"a {procedure} scenario's result has" if not seen else where
                raise CriterionError(
                    f"{what} no {arg!r}: {hint}" + (f"known are {', '.join(keys)}" if keys
                                                     else f"{seen} is a {node}"))
            node = node[arg]
            seen = f"{seen}.{arg}" if seen else arg
        else:
            if not isinstance(node, list):
                raise CriterionError(f"{seen} is not a list: it cannot take [...]")
            node = node[0]
            if kind == "select":
                for key, value in arg:
                    if key not in node or isinstance(node[key], dict | list):
                        keys = [k for k, v in node.items() if isinstance(v, str)]
                        raise CriterionError(f"the elements of {seen} cannot be selected by "
                                             f"{key!r}: use {', '.join(keys)}")
                    want = node[key]
                    got = N if is_number(value) else B if isinstance(value, bool) else S
                    if want != got:
                        raise CriterionError(f"{seen}[{key}=...] takes a {want}, got "
                                             f"{value!r}")
                    if seen == "evaluation" and key == "controller":
                        names = PROCEDURE_CONTROLLERS[procedure]
                        if value not in names:
                            raise CriterionError(f"a {procedure} scenario evaluates "
                                                 f"{', '.join(names)}, not {value!r}")
            seen += "[...]"
    if isinstance(node, dict | list):
        raise CriterionError(f"{seen} is a {'table' if isinstance(node, dict) else 'list'}, not "
                             "a value: name a key inside it")
    if node not in (ANY, N) and c.op not in ("==", "!="):
        raise CriterionError(f"{seen} is a {node}: compare it with == or !=")
    if node in (S, B) and not isinstance(c.bound, str if node == S else bool):
        raise CriterionError(f"{seen} is a {node}, not {kind_of(c.bound)}")


def resolve(path: Sequence[Segment], data: Any) -> list[Any]:
    """The values a path selects in a result (a selection may give several, or none)."""
    nodes = [data]
    for kind, arg in path:
        nxt = []
        for node in nodes:
            if kind == "key":
                if isinstance(node, dict) and arg in node:
                    nxt.append(node[arg])
            elif isinstance(node, list):
                if kind == "index":
                    if -len(node) <= arg < len(node):
                        nxt.append(node[arg])
                else:
                    nxt += [e for e in node if isinstance(e, dict) and
                            all(k in e and same(e[k], v) for k, v in arg)]
        nodes = nxt
    return nodes


def _show(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def evaluate(c: Criterion, result: Mapping[str, Any]) -> dict[str, Any]:
    """Check a criterion on a result JSON: {criterion, passed, value, message}.

    A selection that picks several elements must hold for each; ``value`` is then the list.
    A missing or null value fails (a settling time is null when the run did not settle).
    """
    values = resolve(c.path, result)
    path = c.path_text
    if not values:
        return {"criterion": c.text, "passed": False, "value": None,
                "message": f"{path}: not in the result"}
    oks = [_holds(c.op, v, c.bound) for v in values]
    value = values[0] if len(values) == 1 else values
    passed = all(oks)
    shown = ", ".join(_show(v) for v in values)
    bound = f"[{_show(c.bound[0])}, {_show(c.bound[1])}]" if isinstance(c.bound, list) \
        else _show(c.bound)
    verb = c.op if passed else {"<": ">=", "<=": ">", ">": "<=", ">=": "<", "==": "!=",
                                "!=": "==", "in": "not in", "not in": "in"}[c.op]
    if not passed and any(v is None for v in values):
        verb = "is null, wanted " + c.op
    return {"criterion": c.text, "passed": passed, "value": value,
            "message": f"{path} = {shown} {verb} {bound}"}


def _holds(op: str, v: Any, bound: Any) -> bool:
    if op in ("==", "!="):
        eq = v is not None and same(v, bound)
        return eq if op == "==" else not eq
    if not is_number(v):
        return False
    if op == "in":
        return bound[0] <= v <= bound[1]
    if op == "not in":
        return not bound[0] <= v <= bound[1]
    return {"<": v < bound, "<=": v <= bound, ">": v > bound, ">=": v >= bound}[op]


# -- the scenarios ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """One scenario, as it travels to a worker: small, picklable, everything it needs.

    ``fmu_path`` is None for a built-in plant (``model``), which each worker builds from its
    installed package; a vendor FMU is known by ``fmu_sha256`` and travels by content.
    """

    id: str
    index: int
    procedure: str
    model: str = "vcm_actuator"
    fmi: int = 2
    fmu_path: str | None = None
    fmu_sha256: str | None = None
    fmu_name: str | None = None
    input: str | None = None
    output: str | None = None
    disturbance: str | None = None
    record: tuple[str, ...] = ()
    contact: str | None = None
    params: tuple[tuple[str, float], ...] = ()
    u_ff: float | None = None
    x0: float | None = None
    travel: tuple[float, float] | None = None
    settings: tuple[tuple[str, Any], ...] = ()
    analysis: tuple[tuple[str, Any], ...] = ()
    seed: int = 0
    log: str = "summary"
    plots: bool = False
    criteria: tuple[Criterion, ...] = ()
    axes: tuple[tuple[str, Any], ...] = ()
    out: str = ""
    timeout: float = 600.0

    @property
    def command(self) -> str:
        """The session command: ``zn`` alone, else ``tune`` (see pilead_fmi.batch)."""
        return "zn" if self.procedure == "zn" else "tune"

    @property
    def plant_label(self) -> str:
        return self.fmu_name or f"{self.model} (FMI {self.fmi})"


@dataclasses.dataclass
class Matrix:
    """A read and checked matrix file: its scenarios and where each field came from."""

    path: Path
    text: str
    sha256: str
    scenarios: list[ScenarioSpec]
    origins: list[dict[str, TomlPath]]
    wheres: list[TomlPath]
    fmus: dict[str, Path]  # sha256 -> file, of the vendor FMUs
    lines: TomlLines

    def errors(self) -> MatrixErrors:
        return MatrixErrors(self.path, self.lines)

    def place(self, index: int, field: str) -> TomlPath:
        """The TOML path a scenario's field came from (else the scenario's own table)."""
        origin = self.origins[index]
        while field:
            if field in origin:
                return origin[field]
            field = field.rpartition(".")[0]
        return self.wheres[index]


TOP_LEVEL = ("scenario", "matrix", "include", "exclude")


def load(path: str | Path, out: str | Path = "batch-out", timeout: float = 600.0,
         log: str | None = None) -> Matrix:
    """Read, expand and check a matrix file; InputError names the first problem and its line.

    ``log`` overrides every scenario's log level (``--log``).
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read the matrix {path}: {exc.strerror}: check the path") \
            from None
    try:
        text = raw.decode("utf-8")
        data = tomllib.loads(text)
    except UnicodeDecodeError:
        raise InputError(f"{path.name} is not UTF-8 text: save the matrix as UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path.name}: not valid TOML: {exc}") from None
    lines = TomlLines(text)
    errors = MatrixErrors(path, lines)
    for key, value in data.items():
        if key not in TOP_LEVEL:
            close = difflib.get_close_matches(key, TOP_LEVEL, n=1)
            hint = f"did you mean [{close[0]}]? " if close else ""
            errors.add((key,), f"unknown key {key!r}: {hint}a matrix has [scenario], [matrix], "
                       "[[include]] and [[exclude]]")
        elif key in ("scenario", "matrix") and not isinstance(value, dict):
            errors.add((key,), f"expected a table [{key}], got {kind_of(value)}")
        elif key in ("include", "exclude") and not (
                isinstance(value, list) and all(isinstance(v, dict) for v in value)):
            errors.add((key,), f"expected [[{key}]] tables, got {kind_of(value)}")
    errors.raise_any()

    base, _ = _fields(data.get("scenario", {}), ("scenario",), errors)
    axes = _axes(data.get("matrix", {}), errors)
    errors.raise_any()
    drafts = _expand(base, axes, data, errors)
    errors.raise_any()
    if not drafts:
        errors.add(("matrix",) if "matrix" in data else (),
                   "the matrix has no scenarios left: check [[exclude]]")
        errors.raise_any()
    if log is not None and log not in LOG_LEVELS:
        raise InputError(f"unknown --log {log!r}: use one of {', '.join(LOG_LEVELS)}")
    specs, origins, wheres, fmus = [], [], [], {}
    out_dir = str(Path(out).resolve())
    for i, d in enumerate(drafts):
        spec = _spec(i, d, path.parent, errors, fmus, out_dir, timeout, log)
        if spec is not None:
            specs.append(spec)
            origins.append(d.origin)
            wheres.append(d.where)
    errors.raise_any()
    return Matrix(path, text, hashlib.sha256(raw).hexdigest(), specs, origins, wheres,
                  {sha: p for sha, p in fmus.items()}, lines)


def _expand(base: Draft, axes: list[Axis], data: Mapping[str, Any],
            errors: MatrixErrors) -> list[Draft]:
    names = {a.name: a for a in axes}
    combos: list[tuple[tuple[int, ...], Draft]] = []
    for choice in itertools.product(*(range(len(a.values)) for a in axes)):
        d = base.copy()
        for a, k in zip(axes, choice, strict=True):
            _apply(d, a, k)
        combos.append((choice, d))

    for n, table in enumerate(data.get("exclude", [])):
        where: TomlPath = ("exclude", n)
        want = _axis_keys(list(_leaves(table, where)), where, names, errors, "exclude")
        if want is None:
            continue
        before = len(combos)
        combos = [(c, d) for c, d in combos if not _matches(c, want, axes)]
        if len(combos) == before:
            errors.add(where, "this exclude matches no scenario: check its values against "
                       "the [matrix] axes")

    drafts = [d for _, d in combos]
    for d in drafts:
        d.id = ",".join(f"{k}={id_part(v)}" for k, v in d.axes.items()) or "scenario"
    for n, table in enumerate(data.get("include", [])):
        where = ("include", n)
        leaves = list(_leaves(table, where))
        want = _axis_keys([x for x in leaves if x[0] in names], where, names, errors,
                          "include")
        extra, ident = _from_leaves([x for x in leaves if x[0] not in names], where, errors,
                                    allow=("id",))
        if want is None:
            continue
        idv = ident.get("id")
        if idv and (_string(idv[0]) or not _ID.fullmatch(idv[0])):
            errors.add(idv[1], _string(idv[0]) or f"the id {idv[0]!r} names a folder: use "
                       "letters, digits and . _ + = , - (not starting with .)")
            continue
        hits = [d for c, d in combos if want and _matches(c, want, axes)]
        if hits and idv is None:  # extend the scenarios it matches
            for d in hits:
                d.merge(extra)
            continue
        d = base.copy()  # a scenario of its own
        d.where = where
        for name, (k, value, at) in want.items():
            _apply(d, names[name], k, value, origin=at)
        d.merge(extra)
        d.id = idv[0] if idv else (",".join(f"{names[k].label}={id_part(v)}"
                                            for k, (_, v, _) in want.items())
                                   or f"include-{n + 1}")
        if any(o.id == d.id for o in drafts):
            errors.add(idv[1] if idv else where, f"a scenario {d.id!r} already exists: give "
                       "this include another id = \"...\"")
            continue
        drafts.append(d)
    return drafts


_ID = re.compile(r"[A-Za-z0-9_+=,-][A-Za-z0-9._+=,-]*")


def _axis_keys(leaves: Sequence[tuple[str, Any, TomlPath]], where: TomlPath,
               names: Mapping[str, Axis], errors: MatrixErrors, what: str
               ) -> dict[str, tuple[int, Any, TomlPath]] | None:
    """{axis name: (value index or -1 for a new value, value, TOML path)} of an include or
    exclude entry; None after an error."""
    want: dict[str, tuple[int, Any, TomlPath]] = {}
    ok = True
    if what == "exclude" and not leaves:
        errors.add(where, "an empty exclude: name the axis values to drop")
        return None
    for field, value, path in leaves:
        axis = names.get(field)
        if axis is None:
            errors.add(path, f"{field!r} is not a [matrix] axis: an exclude names axis "
                       f"values ({', '.join(names) or 'there are no axes'})")
            ok = False
            continue
        k = next((i for i in range(len(axis.values)) if axis.matches(i, value)), None)
        if k is None and (axis.is_group or what == "exclude"):
            errors.add(path, f"{value!r} is not a value of the axis {field}: it has "
                       f"{', '.join(_show(v) for v in axis.values)}")
            ok = False
            continue
        if k is None:
            check = field_check(field)
            problem = check(value) if check else None
            if problem:
                errors.add(path, problem)
                ok = False
                continue
        want[field] = (-1 if k is None else k, value, path)
    return want if ok else None


def _matches(choice: tuple[int, ...], want: Mapping[str, tuple[int, Any, TomlPath]],
             axes: list[Axis]) -> bool:
    index = {a.name: i for i, a in enumerate(axes)}
    return all(k >= 0 and choice[index[name]] == k for name, (k, _, _) in want.items())


def _apply(d: Draft, axis: Axis, k: int, value: Any = None,
           origin: TomlPath | None = None) -> None:
    """Set an axis on a draft: its value k, or (k = -1) a new value an include brings."""
    if axis.is_group:
        d.merge(axis.groups[k])
        d.axes[axis.label] = axis.values[k]
        return
    value = axis.values[k] if k >= 0 else value
    d.fields[axis.name] = value
    d.origin[axis.name] = origin or axis.path + (k,)
    d.axes[axis.label] = value



def _spec(i: int, d: Draft, root: Path, errors: MatrixErrors, fmus: dict[str, Path],
          out: str, timeout: float, log: str | None) -> ScenarioSpec | None:
    f = {**DEFAULTS, **d.fields}
    start = len(errors.items)

    def where(field: str) -> TomlPath:
        return d.origin.get(field, d.where)

    if "settings.seed" in f:
        errors.add(where("settings.seed"), "the noise seed is the scenario field seed: write "
                   "seed = N (it can be a [matrix] axis)")
    fmu = f["fmu"]
    model, fmu_path, sha, name = "vcm_actuator", None, None, None
    if fmu in BUILTIN_MODELS:
        model = fmu
        for key in ("input", "output", "disturbance"):
            if key in f:
                errors.add(where(key), f"{fmu} is a built-in plant with its own wiring: "
                           f"{key} is for an FMU file (fmu = \"path/to/drive.fmu\")")
    elif fmu.endswith(".fmu") or "/" in fmu:
        p = (root / fmu).resolve()
        if not p.is_file():
            errors.add(where("fmu"), f"FMU {fmu!r} not found (looked for {p}): paths are "
                       "relative to the matrix file")
        else:
            sha = sha256_file(p)
            fmus[sha] = p
            fmu_path, name = str(p), p.name
        for key in ("input", "output"):
            if key not in f:
                errors.add(where("fmu"), f"the FMU {fmu!r} needs {key} = \"NAME\": see "
                           "`pilead-fmi inspect FMU` for its variables")
    else:
        errors.add(where("fmu"), f"unknown plant {fmu!r}: use a built-in "
                   f"({', '.join(BUILTIN_MODELS)}) or the path of a .fmu file")
    procedure = f["procedure"]
    criteria = []
    for text, cpath in d.criteria:
        try:
            c = parse_criterion(text)
            check_criterion(c, procedure)
            criteria.append(c)
        except CriterionError as exc:
            errors.add(cpath, str(exc))
    if len(errors.items) > start:
        return None
    params = tuple((k.split(".", 1)[1], v) for k, v in f.items() if k.startswith("params."))
    settings = tuple((k.split(".", 1)[1], v) for k, v in f.items()
                     if k.startswith("settings.") and not k.startswith("settings.analysis."))
    analysis = tuple((k.split(".", 2)[2], v) for k, v in f.items()
                     if k.startswith("settings.analysis."))
    return ScenarioSpec(
        id=d.id or f"scenario-{i + 1}", index=i, procedure=procedure, model=model,
        fmi=f["fmi"], fmu_path=fmu_path, fmu_sha256=sha, fmu_name=name,
        input=f.get("input"), output=f.get("output"), disturbance=f.get("disturbance"),
        record=tuple(f.get("record", ())), contact=f.get("contact"), params=params,
        u_ff=f.get("u_ff"), x0=f.get("x0"),
        travel=tuple(f["travel"]) if "travel" in f else None,  # type: ignore[arg-type]
        settings=settings, analysis=analysis, seed=f["seed"], log=log or f["log"],
        plots=f["plots"], criteria=tuple(criteria), axes=tuple(d.axes.items()), out=out,
        timeout=timeout)
