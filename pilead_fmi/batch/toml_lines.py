"""Where a key is in a TOML text: the positions :mod:`tomllib` does not keep.

Every problem of a matrix file is one message that names the key path and its line, so that
a CI log points at the line to fix. :class:`TomlLines` finds the lines in the text, and
:class:`MatrixErrors` collects the problems and raises the first as one InputError.
"""

from __future__ import annotations

import bisect
import contextlib
import re
import tomllib
from pathlib import Path

from ..errors import InputError

TomlPath = tuple[str | int, ...]
"""A key path in a TOML document: table keys and array indices (``("include", 1, "seed")``)."""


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
