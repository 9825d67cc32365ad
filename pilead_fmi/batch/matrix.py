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
names the key path and its line in the file (:mod:`.toml_lines`); the values by
:mod:`.validate`, the criteria by :mod:`.criteria`. Settings and FMU variable names are checked
where the scenarios run (:func:`.validate.check_specs`), with the same installed version; the
errors come back here to be placed on their lines (:meth:`Matrix.place`).
"""

from __future__ import annotations

import collections
import dataclasses
import difflib
import hashlib
import itertools
import math
import re
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..builtin import MODELS
from ..cache import sha256_file
from ..errors import InputError
from ..vocabulary import COMMAND_OF, LOG_LEVELS, Command, LogLevel, Procedure
from ..wiring import PlantSpec
from .criteria import Criterion, CriterionError, check_criterion, parse_criterion, show
from .toml_lines import MatrixErrors, TomlLines, TomlPath
from .validate import (
    PLANT_FIELDS,
    check_string,
    check_strings,
    field_check,
    kind_of,
    same,
    unknown_field,
)

DEFAULTS: dict[str, Any] = {"fmu": "vcm_actuator", "fmi": 2, "procedure": "both",
                            "log": "summary", "plots": False, "seed": 0}
"""Scenario fields a matrix need not give. ``log = "summary"`` keeps CI artifacts small
(experiments and decisions, not every tick); plots cost time on every scenario and are
switched on with ``plots = true``."""


# -- drafts and axes -------------------------------------------------------------------------


def _leaves(table: Mapping[str, Any], where: TomlPath, prefix: tuple[str, ...] = ()
            ) -> Iterator[tuple[str, Any, TomlPath]]:
    """(field path, value, TOML path) of every non-table value; quoted dotted keys split."""
    for key, value in table.items():
        parts = prefix + tuple(key.split("."))
        if isinstance(value, dict):
            yield from _leaves(value, where + (key,), parts)
        else:
            yield ".".join(parts), value, where + (key,)


@dataclasses.dataclass
class Draft:
    """A scenario while the matrix is expanded: field values and where each came from."""

    fields: dict[str, Any] = dataclasses.field(default_factory=dict)
    origin: dict[str, TomlPath] = dataclasses.field(default_factory=dict)
    criteria: list[tuple[str, TomlPath]] = dataclasses.field(default_factory=list)
    axes: dict[str, Any] = dataclasses.field(default_factory=dict)
    id: str | None = None
    where: TomlPath = ("scenario",)
    named: bool = False
    """The id is the user's (an include's id = "..."), not made from the axis values."""

    def copy(self) -> Draft:
        return Draft(dict(self.fields), dict(self.origin), list(self.criteria), dict(self.axes),
                     self.id, self.where, self.named)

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
            problem = check_strings(value)
            if problem:
                errors.add(path, problem)
            else:
                d.criteria += [(text, path + (i,)) for i, text in enumerate(value)]
            continue
        check = field_check(field)
        if check is None:
            errors.add(path, unknown_field(field, allow))
            continue
        problem = check(value)
        if problem:
            errors.add(path, problem)
            continue
        d.fields[field] = value
        d.origin[field] = path
    return d, extra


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


def id_part(value: Any, exact: bool = False) -> str:
    """An axis value as it appears in a scenario id: short, file-name safe; ``exact`` where
    the short one is another scenario's too (every digit of a float, a file's whole path)."""
    if isinstance(value, bool):
        text = str(value).lower()
    elif isinstance(value, float):
        text = repr(value) if exact else f"{value:.6g}"
    elif isinstance(value, list):
        text = "_".join(id_part(v, exact) for v in value)
    elif isinstance(value, str) and (value.endswith(".fmu") or "/" in value):
        text = str(Path(value).with_suffix("")) if exact else Path(value).stem
    else:
        text = str(value)
    text = re.sub(r"[^A-Za-z0-9._+-]", "_", text)
    # A part is a piece of a folder name: never a hidden name, never ".." on its own.
    return "_" + text[1:] if text.startswith(".") else text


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
            errors.add(path, unknown_field(field) + ", or an axis of named tables "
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
            axes.append(Axis(field, _label(field), tuple(values), path))
    labels = [a.label for a in axes]
    return [dataclasses.replace(a, label=a.name) if labels.count(a.label) > 1 else a
            for a in axes]


def _label(field: str) -> str:
    """An axis's name in scenario ids: the parameter's or setting's own name (``m``,
    ``motor.J``, ``zn_factor``), the field's otherwise."""
    head, _, rest = field.partition(".")
    if head == "settings" and rest.startswith("analysis."):
        return rest.partition(".")[2]
    return rest if head in ("params", "settings") and rest else field


def _group_axis(name: str, values: list[dict], path: TomlPath, errors: MatrixErrors) -> Axis:
    if "." in name:
        errors.add(path, f"a group axis needs a plain name, not {name!r}")
    names: list[Any] = []
    groups = []
    for i, table in enumerate(values):
        d, extra = _fields(table, path + (i,), errors, allow=("name",))
        value, where = extra.get("name", (None, path + (i,)))
        if check_string(value):
            errors.add(where, "each table of a group axis needs name = \"...\" (for the "
                       "scenario id)")
            value = f"{name}{i}"
        elif value in names:
            errors.add(where, f"the name {value!r} is repeated on this axis")
        names.append(value)
        groups.append(d)
    return Axis(name, name, tuple(names), path, tuple(groups))


# -- the scenarios ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """One scenario, as it travels to a worker: small, picklable, everything it needs.

    ``plant`` is the scenario's :class:`~pilead_fmi.wiring.PlantSpec`, as ``tune`` takes it:
    a built-in plant (``plant.fmu`` None), which each worker builds from its installed
    package, or a vendor FMU, known by ``fmu_sha256``, which travels by content.
    """

    id: str
    index: int
    procedure: Procedure
    plant: PlantSpec = PlantSpec()
    fmu_sha256: str | None = None
    fmu_name: str | None = None
    settings: tuple[tuple[str, Any], ...] = ()
    analysis: tuple[tuple[str, Any], ...] = ()
    seed: int = 0
    log: LogLevel = "summary"
    plots: bool = False
    criteria: tuple[Criterion, ...] = ()
    axes: tuple[tuple[str, Any], ...] = ()
    out: str = ""
    timeout: float = 600.0

    @property
    def command(self) -> Command:
        """The session command that runs the procedure."""
        return COMMAND_OF[self.procedure]

    @property
    def plant_label(self) -> str:
        return self.fmu_name or f"{self.plant.model} (FMI {self.plant.fmi})"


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


MAX_SCENARIOS = 10_000
"""The most scenarios a matrix may expand to unless told otherwise (``--max-scenarios``):
ten thousand is days of plant time; a matrix past it is almost surely a mistake, and its
expansion alone would fill the memory."""


MAX_ID_BYTES = 200
"""The longest scenario id, in bytes: it is its folder's name, which a file system takes up
to 255 bytes (NAME_MAX), with room left for the temporaries written beside it."""


def load(path: str | Path, out: str | Path = "batch-out", timeout: float = 600.0,
         log: str | None = None, max_scenarios: int = MAX_SCENARIOS) -> Matrix:
    """Read, expand and check a matrix file; InputError names the first problem and its line.

    ``log`` overrides every scenario's log level (``--log``). A matrix whose axes would
    expand to more than ``max_scenarios`` is refused before it is expanded.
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
    except RecursionError:  # arrays or tables nested thousands deep: no matrix is
        raise InputError(f"{path.name}: its arrays or tables are nested too deep to read "
                         "(a matrix needs two or three levels)") from None
    if not data:  # an empty file ran one default scenario and passed: a false green
        raise InputError(f"{path.name} is empty (no [scenario], no [matrix]): a matrix names "
                         "its scenarios; see examples/matrix.toml")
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
    count = math.prod(len(a.values) for a in axes) + len(data.get("include", []))
    if count > max_scenarios:
        errors.add(("matrix",), f"the axes expand to {count} scenarios, more than the "
                   f"{max_scenarios} a batch runs at most: narrow an axis (or raise "
                   "--max-scenarios)")
        errors.raise_any()
    drafts = _expand(base, axes, data, errors)
    errors.raise_any()
    if not drafts:
        errors.add(("matrix",) if "matrix" in data else (),
                   "the matrix has no scenarios left: check [[exclude]]")
        errors.raise_any()
    if log is not None and log not in LOG_LEVELS:
        raise InputError(f"unknown log level {log!r}: use one of {', '.join(LOG_LEVELS)}",
                         "log")
    specs, origins, wheres, fmus = [], [], [], {}
    out_dir = str(Path(out).resolve())
    for i, d in enumerate(drafts):
        if len(d.id.encode()) > MAX_ID_BYTES:
            errors.add(d.where, f"the scenario id {d.id[:40]!r}... is {len(d.id.encode())} "
                       f"bytes, more than a folder name may be ({MAX_ID_BYTES}): give it a "
                       'shorter id in an [[include]] (id = "...") or fewer, shorter axis values')
            continue
        if Path(out_dir, d.id).resolve().parent != Path(out_dir):
            errors.add(d.where, f"the scenario id {d.id!r} would put its folder outside "
                       f"{out}: give it an id of letters, digits and . _ + = , -")
            continue
        spec = _spec(i, d, path.parent, errors, fmus, out_dir, timeout, log)
        if spec is not None:
            specs.append(spec)
            origins.append(d.origin)
            wheres.append(d.where)
    errors.raise_any()
    return Matrix(path, text, hashlib.sha256(raw).hexdigest(), specs, origins, wheres,
                  {sha: p for sha, p in fmus.items()}, lines)


def _axes_id(axes: Mapping[str, Any], exact: bool = False) -> str:
    return ",".join(f"{id_part(k)}={id_part(v, exact)}" for k, v in axes.items())


def _distinct_ids(drafts: list[Draft], errors: MatrixErrors) -> None:
    """Each scenario's id is its folder: where two short ids are one (1.25 and 1.2500001,
    a/drive.fmu and b/drive.fmu), those scenarios are named by their exact values; an id
    still taken is an error at the later scenario."""
    counts = collections.Counter(d.id for d in drafts)  # up to MAX_SCENARIOS of them
    for d in drafts:
        if counts[d.id] > 1 and not d.named and d.axes:
            d.id = _axes_id(d.axes, exact=True)
    seen: set[str | None] = set()
    for d in drafts:
        if d.id in seen:
            errors.add((*d.where, "id") if d.named else d.where,
                       f"a scenario {d.id!r} already exists: give this "
                       + ("include another id" if d.named else "one an id of its own in an "
                          "[[include]]") + ' (id = "...")')
        seen.add(d.id)


def _expand(base: Draft, axes: list[Axis], data: Mapping[str, Any],
            errors: MatrixErrors) -> list[Draft]:
    names = {a.name: a for a in axes}
    combos: list[tuple[tuple[int, ...], Draft]] = []
    for choice in itertools.product(*(range(len(a.values)) for a in axes)):
        d = base.copy()
        for a, k in zip(axes, choice, strict=True):
            _apply(d, a, k)
        combos.append((choice, d))
    combos = _exclude(combos, data, axes, names, errors)

    drafts = [d for _, d in combos]
    for d in drafts:
        d.id = _axes_id(d.axes) or "scenario"
    for n, table in enumerate(data.get("include", [])):
        d = _include(n, table, base, combos, drafts, axes, names, errors)
        if d is not None:
            drafts.append(d)
    _distinct_ids(drafts, errors)
    return drafts


def _exclude(combos: list[tuple[tuple[int, ...], Draft]], data: Mapping[str, Any],
             axes: list[Axis], names: Mapping[str, Axis],
             errors: MatrixErrors) -> list[tuple[tuple[int, ...], Draft]]:
    """The combinations that no ``[[exclude]]`` matches (one that matches none is an error)."""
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
    return combos


def _include(n: int, table: Any, base: Draft, combos: list[tuple[tuple[int, ...], Draft]],
             drafts: list[Draft], axes: list[Axis], names: Mapping[str, Axis],
             errors: MatrixErrors) -> Draft | None:
    """The ``n``-th ``[[include]]``: it extends the scenarios whose axis values it matches
    (None), or is a scenario of its own (returned)."""
    where: TomlPath = ("include", n)
    leaves = list(_leaves(table, where))
    want = _axis_keys([x for x in leaves if x[0] in names], where, names, errors,
                      "include")
    extra, ident = _from_leaves([x for x in leaves if x[0] not in names], where, errors,
                                allow=("id",))
    if want is None:
        return None
    idv = ident.get("id")
    if idv and (check_string(idv[0]) or not _ID.fullmatch(idv[0])):
        errors.add(idv[1], check_string(idv[0]) or f"the id {idv[0]!r} names a folder: use "
                   "letters, digits and . _ + = , - (not starting with .)")
        return None
    hits = [d for c, d in combos if want and _matches(c, want, axes)]
    if hits and idv is None:  # extend the scenarios it matches
        for d in hits:
            d.merge(extra)
        return None
    d = base.copy()  # a scenario of its own
    d.where = where
    for name, (k, value, at) in want.items():
        _apply(d, names[name], k, value, origin=at)
    d.merge(extra)
    d.id = idv[0] if idv else _axes_id(d.axes) or f"include-{n + 1}"
    d.named = bool(idv)
    if idv and any(o.id == d.id for o in drafts):
        errors.add(idv[1], f"a scenario {d.id!r} already exists: give this include "
                   "another id = \"...\"")
        return None
    return d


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
                       f"{', '.join(show(v) for v in axis.values)}")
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
    wiring = {k: f[k] for k in PLANT_FIELDS if k in f}
    wiring["params"] = {k.split(".", 1)[1]: v for k, v in f.items() if k.startswith("params.")}
    sha = name = None
    if fmu in MODELS:
        wiring["model"] = fmu
    elif fmu.endswith(".fmu") or "/" in fmu:
        p = (root / fmu).resolve()
        if not p.is_file():
            errors.add(where("fmu"), f"FMU {fmu!r} not found (looked for {p}): paths are "
                       "relative to the matrix file")
        else:
            sha = sha256_file(p)
            fmus[sha] = p
            wiring["fmu"], name = str(p), p.name
    else:
        errors.add(where("fmu"), f"unknown plant {fmu!r}: use a built-in "
                   f"({', '.join(MODELS)}) or the path of a .fmu file")
    plant = None
    if len(errors.items) == start:
        try:
            plant = PlantSpec(**wiring)
        except InputError as exc:  # placed on the line of the field at fault
            field = exc.field if exc.field in d.origin else "fmu"
            errors.add(where(field), exc.message)
    procedure = f["procedure"]
    criteria = []
    for text, cpath in d.criteria:
        try:
            c = parse_criterion(text)
            check_criterion(c, procedure)
            criteria.append(c)
        except CriterionError as exc:
            errors.add(cpath, str(exc))
    if len(errors.items) > start or plant is None:
        return None
    settings = tuple((k.split(".", 1)[1], v) for k, v in f.items()
                     if k.startswith("settings.") and not k.startswith("settings.analysis."))
    analysis = tuple((k.split(".", 2)[2], v) for k, v in f.items()
                     if k.startswith("settings.analysis."))
    return ScenarioSpec(
        id=d.id or f"scenario-{i + 1}", index=i, procedure=procedure, plant=plant,
        fmu_sha256=sha, fmu_name=name, settings=settings, analysis=analysis, seed=f["seed"],
        log=log or f["log"], plots=f["plots"], criteria=tuple(criteria),
        axes=tuple(d.axes.items()), out=out, timeout=timeout)
