"""An FMU file, before anything of it runs: its model description read and its archive
checked (:func:`inspect_fmu`), then unpacked once per content into the cache
(:func:`extract`), with the path of the binary that is to be loaded checked to lie inside
(:func:`binary_path`). ``pilead-fmi inspect`` stops after the first; a plant does all three
before it loads a binary, whose constructors would run at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import errno
import fcntl
import logging
import math
import os
import re
import shutil
import stat
import tempfile
import zipfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import fmpy
from fmpy.model_description import read_model_description

from .cache import cache_root, locked, sha256_file
from .errors import InputError
from .text import printable

log = logging.getLogger(__name__)

MAX_FMU_BYTES = 1 << 30
"""The most an FMU may unpack to, by default (1 GiB): ten times the largest vendor FMUs met
(binaries for several platforms and resource tables, 100 MB unpacked), while a zip bomb
meant to fill the disk runs to hundreds of GB. ``PILEAD_FMI_MAX_FMU_BYTES`` sets another."""

MAX_FMU_ENTRIES = 100_000
"""The most files an FMU may hold (an FMU has tens to a few thousand): more is an archive
meant to exhaust the file system, however small each file."""

NUMERIC = ("Float64", "Float32", "Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16",
           "Int32", "UInt32", "Int64", "UInt64")
"""Variable types a number can be set to (a Boolean takes true/false, or 0/1)."""

IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
"""FMI: a modelIdentifier is a C identifier (and the file name of the binary)."""


def _number(s: Any) -> float | None:
    if s is None:
        return None
    try:
        return float(s)
    except (TypeError, ValueError):
        return None


@dataclasses.dataclass(frozen=True)
class Variable:
    """One variable of a model description, with FMI 3 type names (Real is Float64).

    ``dimensions`` is empty for a scalar; for an FMI 3 array it holds each dimension's size,
    or the name of the structural parameter that sets it.
    """

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    unit: str | None = None
    start: float | None = None
    min: float | None = None
    max: float | None = None
    description: str | None = None
    initial: str | None = None
    dimensions: tuple[int | str, ...] = ()

    @property
    def is_float64(self) -> bool:
        return self.type == "Float64"

    @property
    def settable(self) -> bool:
        """Whether FMI lets it be set before initialisation, as fmpy judges it: an input,
        or a variable that is not a constant with an exact or approximate start value."""
        return self.causality == "input" or (self.variability != "constant"
                                             and self.initial in ("exact", "approx"))

    def start_problem(self, value: Any) -> str | None:
        """What is wrong with ``value`` as this variable's start value (None: nothing): FMI's
        rule of what may be set before initialisation, the kind of value, the declared
        range. The one rule set: the plant and :func:`pilead_fmi.wiring.check_wiring` use it."""
        n = repr(self.name)
        if self.dimensions:
            return (f"{n} is an array ({' x '.join(str(d) for d in self.dimensions)}); only "
                    "scalar start values can be set")
        if self.type not in NUMERIC and self.type != "Boolean":
            return f"{n} is {self.type}; only numeric and Boolean start values can be set"
        if not self.settable:
            initial = f", initial {self.initial}" if self.initial else ""
            return (f"{n} is a {self.variability} {self.causality}{initial}, which FMI does not "
                    "let be set before initialisation: pick a parameter")
        if self.type == "Boolean":
            if isinstance(value, bool) or (isinstance(value, int | float) and value in (0, 1)):
                return None
            return f"{n} is Boolean: give true or false, not {value!r}"
        if isinstance(value, bool):
            return f"{n} is {self.type}: give a number, not {str(value).lower()}"
        if not isinstance(value, int | float) or not math.isfinite(value):
            return f"{n} is {self.type}: give a finite number, not {value!r}"
        if self.type not in ("Float64", "Float32") and value != int(value):
            return f"{n} is {self.type}: give a whole number, not {value!r}"
        if (self.min is not None and value < self.min) or (self.max is not None
                                                           and value > self.max):
            return (f"{self.name}={value:g} is outside the declared range {self.range_text()} "
                    f"of {n}: give a value within it")
        return None

    def range_text(self) -> str:
        lo = "-inf" if self.min is None else f"{self.min:g}"
        hi = "inf" if self.max is None else f"{self.max:g}"
        return f"[{lo}, {hi}]" + (f" {self.unit}" if self.unit else "")


@dataclasses.dataclass(frozen=True)
class FmuInfo:
    """What ``pilead-fmi inspect`` shows: the model description and the file's identity."""

    path: Path
    sha256: str
    fmi_version: str
    token: str
    model_name: str
    model_identifier: str | None
    """The co-simulation interface's (else Model Exchange's) identifier: its binary's name."""
    interfaces: tuple[str, ...]
    platforms: tuple[str, ...]
    variables: tuple[Variable, ...]
    default_experiment: dict[str, float | None]
    description: Any = dataclasses.field(repr=False, compare=False, default=None)
    identifiers: Mapping[str, str] = dataclasses.field(default_factory=dict)
    """The modelIdentifier of each interface."""
    binaries: tuple[str, ...] = ()
    """The archive's files under ``binaries/``."""

    @property
    def major(self) -> int:
        return int(self.fmi_version.split(".")[0])

    def variable(self, name: str, role: str = "variable",
                 fits: Callable[[Variable], bool] | None = None) -> Variable:
        """The variable called ``name``; an unknown name lists the close matches among the
        variables that ``fits`` the role it was to play (a parameter is no input)."""
        for v in self.variables:
            if v.name == name:
                return v
        shown = printable(name)
        if shown != name and any(v.name == shown for v in self.variables):
            raise InputError(f"{self.path.name}'s names are kept with their control, bidi and "
                             f"zero-width characters escaped: give the {role} as `pilead-fmi "
                             f"inspect` shows it, {shown}")
        close = difflib.get_close_matches(
            name, [v.name for v in self.variables if fits is None or fits(v)], n=3)
        hint = f"did you mean {', '.join(close)}?" if close else "see `pilead-fmi inspect FMU`"
        raise InputError(f"{self.path.name} has no {role} {name!r}: {hint}")

    def to_json(self) -> dict[str, Any]:
        """JSON-able (no NaN or infinities: a start of INF, as FMI spells an open bound,
        becomes null)."""
        from .schema import clean

        return clean({
            "path": str(self.path),
            "sha256": self.sha256,
            "fmi_version": self.fmi_version,
            "token": self.token,
            "model_name": self.model_name,
            "interfaces": list(self.interfaces),
            "platforms": list(self.platforms),
            "variables": [
                {k: getattr(v, k) for k in ("name", "vr", "type", "causality", "variability",
                                            "initial", "unit", "start", "min", "max",
                                            "description")}
                | {"dimensions": list(v.dimensions)}
                for v in self.variables
            ],
            "default_experiment": self.default_experiment,
        })


def _text(value: Any) -> str | None:
    """A string of the model description as we keep it: escaped (:func:`printable`), so
    that no name, unit or description of an FMU reaches a terminal, a report or a log raw,
    wherever it is shown; a name is then matched in the form the user is shown."""
    return None if value is None else printable(str(value))


def _variables(md: Any) -> tuple[Variable, ...]:
    by_vr = {mv.valueReference: mv for mv in md.modelVariables}
    out = []
    for mv in md.modelVariables:
        vtype = "Float64" if mv.type == "Real" else mv.type
        start = mv.start
        if vtype == "Boolean" and isinstance(start, str):
            start = {"true": 1.0, "false": 0.0}.get(start.lower(), _number(start))
        dims = tuple(d.start if d.start is not None else
                     _text(getattr(by_vr.get(d.valueReference), "name", d.valueReference))
                     for d in mv.dimensions)
        out.append(Variable(
            name=_text(mv.name), vr=int(mv.valueReference), type=vtype,
            causality=mv.causality, variability=mv.variability,
            unit=_text(getattr(mv, "unit", None) or None),
            start=None if dims else _number(start), min=_number(getattr(mv, "min", None)),
            max=_number(getattr(mv, "max", None)), description=_text(mv.description),
            initial=mv.initial, dimensions=dims,
        ))
    return tuple(out)


WRITTEN = ("input", "parameter", "structuralParameter")
"""Causalities whose value the importer sets: one that shares its value reference with a
variable of another role would be written through it (fmpy's validation refuses it too)."""


def description_problem(name: str, variables: tuple[Variable, ...]) -> str | None:
    """What makes a model description unusable, as fmpy's validation would judge it (None:
    nothing): an empty or a duplicate variable name, or a value reference that an input
    shares with any other variable, or a parameter with an output (writing one would
    overwrite the other: inputs u and d on one reference end in 'no ultimate point')."""
    seen: dict[str, Variable] = {}
    for v in variables:
        if not v.name or not v.name.strip():
            return (f"{name} is not a valid FMU: a variable (value reference {v.vr}) has an "
                    "empty name")
        if v.name in seen:
            return (f"{name} is not a valid FMU: two variables are named {v.name!r} (value "
                    f"references {seen[v.name].vr} and {v.vr}); names must be unique")
        seen[v.name] = v
    shared: dict[tuple[str, int], list[Variable]] = {}
    for v in variables:
        shared.setdefault((v.type, v.vr), []).append(v)
    for (vtype, vr), group in shared.items():
        if len(group) < 2:
            continue
        roles = {v.causality for v in group}
        inputs = [v for v in group if v.causality == "input"]
        if inputs or (roles & set(WRITTEN) and "output" in roles):
            a, b = sorted(group, key=lambda v: (v.causality != "input",
                                                v.causality not in WRITTEN))[:2]
            return (f"{name} is not a valid FMU: {a.causality} {a.name!r} and {b.causality} "
                    f"{b.name!r} share the {vtype} value reference {vr}, so that setting "
                    "one writes the other; the exporter must give each its own reference")
    return None


def max_fmu_bytes() -> int:
    """:data:`MAX_FMU_BYTES`, or ``$PILEAD_FMI_MAX_FMU_BYTES``."""
    text = os.environ.get("PILEAD_FMI_MAX_FMU_BYTES")
    if not text:
        return MAX_FMU_BYTES
    try:
        value = int(float(text))
    except ValueError:
        value = 0
    if value <= 0:
        raise InputError(f"PILEAD_FMI_MAX_FMU_BYTES={text!r} must be a positive number of bytes")
    return value


def _regular_file(path: Path) -> None:
    """Refuse what is not a regular file before opening it: a FIFO would block the open."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise InputError(f"FMU {path} not found: check the path") from None
    except OSError as exc:
        raise InputError(f"FMU {path} cannot be read ({exc.strerror}): check the path") from None
    if not stat.S_ISREG(mode):
        kind = ("a directory" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode)
                else "a socket" if stat.S_ISSOCK(mode) else "a device")
        raise InputError(f"{path} is {kind}, not an FMU file: give a .fmu file")


def _check_archive(path: Path, entries: list[zipfile.ZipInfo], limit: int) -> None:
    """Refuse entries that would land outside the folder, links, and archives that unpack to
    more than ``limit`` bytes, before any of it is written."""
    if len(entries) > MAX_FMU_ENTRIES:
        raise InputError(f"{path.name} holds {len(entries)} files, more than an FMU does "
                         f"({MAX_FMU_ENTRIES} at most): refusing to extract it")
    for e in entries:
        target = os.path.normpath(e.filename)
        # "..hidden/file.txt" stays inside; only a ".." component climbs out.
        if os.path.isabs(e.filename) or target == os.pardir or \
                target.startswith(os.pardir + os.sep):
            raise InputError(f"{path.name} is unsafe: its zip entry {e.filename!r} points "
                             "outside its folder; refusing to extract it")
        if stat.S_ISLNK(e.external_attr >> 16):
            raise InputError(f"{path.name} is unsafe: its zip entry {e.filename!r} is a "
                             "symbolic link; refusing to extract it")
    total = sum(e.file_size for e in entries)
    if total > limit:
        raise InputError(f"{path.name} unpacks to {total / 2**20:,.0f} MiB, more than the "
                         f"{limit / 2**20:,.0f} MiB an FMU may (a zip bomb?): refusing to "
                         "extract it; set PILEAD_FMI_MAX_FMU_BYTES if it is genuine")


def _check_root(path: Path) -> None:
    """The model description's root element and FMI version, read before fmpy's reader,
    which fails on another root or an FMI 1.0 file with Python's own words ('NoneType')."""
    from xml.etree import ElementTree as ET

    try:
        with zipfile.ZipFile(path) as z, z.open("modelDescription.xml") as f:
            _, root = next(ET.iterparse(f, events=("start",)))
    except (ET.ParseError, StopIteration, OSError, zipfile.BadZipFile, KeyError) as exc:
        raise InputError(f"{path.name} has an unreadable modelDescription.xml: {exc}") from None
    version = root.get("fmiVersion")
    if root.tag != "fmiModelDescription" or not version:
        raise InputError(f"{path.name}'s modelDescription.xml is no FMI model description "
                         f"(its root element is {printable(root.tag)!r}"
                         f"{'' if version else ', without fmiVersion'}): it is not an FMU")
    if version.split(".")[0] not in ("2", "3"):
        raise InputError(f"{path.name} is FMI {printable(version)}; use FMI 2.0 or 3.0")


def inspect_fmu(path: str | os.PathLike, max_bytes: int | None = None) -> FmuInfo:
    """Read an FMU's model description and check that it is safe to unpack and load, without
    unpacking or loading anything.

    Parameters
    ----------
    path : the FMU file (a regular file: FIFOs, devices and folders are refused).
    max_bytes : the most its archive may unpack to (:func:`max_fmu_bytes` by default).
    """
    path = Path(path).expanduser()
    _regular_file(path)
    path = path.resolve()
    try:
        z = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError):
        raise InputError(f"{path.name} is not an FMU (not a zip file): give a .fmu file") \
            from None
    with z:
        entries = z.infolist()
    _check_archive(path, entries, max_bytes or max_fmu_bytes())
    names = [e.filename for e in entries]
    if "modelDescription.xml" not in names:
        raise InputError(f"{path.name} has no modelDescription.xml: it is not an FMU")
    _check_root(path)
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain exceptions for malformed XML
        raise InputError(f"{path.name} has an unreadable modelDescription.xml: {exc}") from None
    identifiers = {k: getattr(md, attr).modelIdentifier
                   for k, attr in (("CoSimulation", "coSimulation"),
                                   ("ModelExchange", "modelExchange"),
                                   ("ScheduledExecution", "scheduledExecution"))
                   if getattr(md, attr, None) is not None}
    for interface, identifier in identifiers.items():
        if not isinstance(identifier, str) or not IDENTIFIER.fullmatch(identifier):
            raise InputError(f"{path.name} is unsafe: its {interface} modelIdentifier "
                             f"{identifier!r} is not a plain file name (FMI: a C identifier); "
                             "refusing to load it")
    binaries = tuple(sorted(n for n in names if n.startswith("binaries/")
                            and not n.endswith("/") and n.count("/") >= 2))
    platforms = tuple(sorted({n.split("/")[1] for n in binaries}))
    variables = _variables(md)
    problem = description_problem(path.name, variables)
    if problem:
        raise InputError(problem)
    de = md.defaultExperiment
    default = {k: _number(getattr(de, k, None)) if de else None
               for k in ("startTime", "stopTime", "tolerance", "stepSize")}
    return FmuInfo(
        path=path, sha256=sha256_file(path), fmi_version=md.fmiVersion,
        token=_text(md.guid if md.fmiVersion.startswith("2") else md.instantiationToken),
        model_name=_text(md.modelName),
        model_identifier=identifiers.get("CoSimulation", identifiers.get("ModelExchange")),
        interfaces=tuple(identifiers), platforms=platforms, variables=variables,
        default_experiment=default, description=md, identifiers=identifiers,
        binaries=binaries,
    )


# -- unpacking ----------------------------------------------------------------------------

_PARTIAL = ".extract-"
"""Prefix of a folder being unpacked: ``.extract-<key>-<random>``. Only a complete folder is
renamed to its key, so a partial one left by a killed process is never used; the next
extraction removes it."""


@contextlib.contextmanager
def _try_lock(path: Path) -> Iterator[bool]:
    """Whether the lock at ``path`` is free (then held for the block)."""
    with open(path, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _sweep(root: Path, own: str) -> None:
    """Remove partial extractions left by killed processes: ours (we hold our lock), and
    others' whose lock nobody holds (or that have none: an extraction holds its lock from
    before its folder exists until it is renamed)."""
    for leftover in root.glob(_PARTIAL + "*"):
        key = leftover.name[len(_PARTIAL):].split("-", 1)[0]
        if key == own:
            shutil.rmtree(leftover, ignore_errors=True)
            continue
        lock = root / f".{key}.lock"
        if not lock.exists():
            shutil.rmtree(leftover, ignore_errors=True)
            continue
        with _try_lock(lock) as free:
            if free:
                shutil.rmtree(leftover, ignore_errors=True)


_SWEPT: set[Path] = set()
"""The caches this process swept already (once each: a batch slot opens FMU after FMU)."""


def _sweep_once(root: Path) -> None:
    """Sweep a cache the first time this process uses it, also where every FMU it opens is
    unpacked already: a partial extraction killed long ago must not stay for good."""
    if root in _SWEPT or not root.is_dir():
        return
    _SWEPT.add(root)
    with contextlib.suppress(OSError):
        _sweep(root, "")


def extract(info: FmuInfo) -> Path:
    """Unpack the FMU once per content (keyed by its sha256) into the cache; the folder.

    It unpacks into a partial folder and renames it into place when complete, under a lock
    that other processes unpacking the same FMU wait for; an interrupted extraction removes
    its partial folder, and one that was killed leaves a folder the next one removes.
    """
    root = cache_root() / "extracted"
    try:
        return _extract(info, root)
    except OSError as exc:  # a read-only or full cache, a file where its folder goes
        where = exc.filename or root
        raise InputError(f"the FMU cache cannot be written at {where} ({exc.strerror or exc}):"
                         " free space there, or set PILEAD_FMI_CACHE to a writable folder") \
            from None


def _extract(info: FmuInfo, root: Path) -> Path:
    key = info.sha256[:24]
    target = root / key
    _sweep_once(root)
    if (target / "modelDescription.xml").is_file():
        return target
    with locked(root / f".{key}.lock"):
        if (target / "modelDescription.xml").is_file():
            return target
        _sweep(root, key)
        if target.exists():  # incomplete, from a tool before this one: never used as is
            shutil.rmtree(target, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(dir=root, prefix=f"{_PARTIAL}{key}-"))
        try:
            with zipfile.ZipFile(info.path) as z:
                z.extractall(tmp)
            os.replace(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return target


def binary_path(info: FmuInfo, folder: Path, platform: str, interface: str) -> Path:
    """The binary of ``interface`` for ``platform`` in the unpacked ``folder``, checked to be
    a file that resolves inside the folder (no link out of it)."""
    name = info.identifiers[interface] + fmpy.sharedLibraryExtension
    binary = folder / "binaries" / platform / name
    if not binary.is_file():
        have = f"its binaries: {', '.join(info.binaries)}" if info.binaries else "it has none"
        raise InputError(f"{info.path.name} has no binary binaries/{platform}/{name} for this "
                         f"platform ({have}): get a build for {platform} from its vendor")
    if not binary.resolve().is_relative_to(folder.resolve()):
        raise InputError(f"{info.path.name} is unsafe: its binary {binary.relative_to(folder)} "
                         "resolves outside the FMU's folder; refusing to load it")
    return binary
