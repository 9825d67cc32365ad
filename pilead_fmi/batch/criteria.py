"""The criteria of a scenario: bounds on numbers of its result JSON, e.g. ``M in [30, 40]``.

A criterion is ``PATH OP VALUE``; the path reads into the result (``zn.Ku``,
``evaluation[controller=PI-Lead,x_ref=0.01].metrics.overshoot``). Each criterion is parsed
and checked against the layout of the result (:mod:`pilead_fmi.schema`) when the matrix is
read, so that a misspelt key fails before anything runs; after a scenario it is evaluated on
the real result.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Mapping, Sequence
from typing import Any

from ..schema import ANY, PROCEDURE_CONTROLLERS, B, N, S, result_schema
from .validate import did_you_mean, is_number, kind_of, same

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
            node = _key_node(node, arg, seen, procedure)
            seen = f"{seen}.{arg}" if seen else arg
        else:
            if not isinstance(node, list):
                raise CriterionError(f"{seen} is not a list: it cannot take [...]")
            node = node[0]
            if kind == "select":
                _check_selection(node, arg, seen, procedure)
            seen += "[...]"
    _check_comparison(c, node, seen)


def _key_node(node: Any, key: str, seen: str, procedure: str) -> Any:
    """The schema under ``.key`` of the schema ``node`` (at the path ``seen``)."""
    if isinstance(node, list):
        raise CriterionError(f"{seen} is a list: select an element with [INDEX] or "
                             f"[KEY=VALUE] before .{key}")
    if not isinstance(node, dict) or key not in node:
        keys = sorted(node) if isinstance(node, dict) else []
        hint = did_you_mean(key, keys)
        where = f"{seen} has" if seen else "the result has"
        what = f"a {procedure} scenario's result has" if not seen else where
        raise CriterionError(
            f"{what} no {key!r}: {hint}" + (f"known are {', '.join(keys)}" if keys
                                            else f"{seen} is a {node}"))
    return node[key]


def _check_selection(element: dict[str, Any], pairs: Sequence[tuple[str, Any]], seen: str,
                     procedure: str) -> None:
    """``[KEY=VALUE,...]`` on the list at ``seen``, whose elements have the schema
    ``element``: each key a plain field of the element, each value of its type."""
    for key, value in pairs:
        if key not in element or isinstance(element[key], dict | list):
            keys = [k for k, v in element.items() if isinstance(v, str)]
            raise CriterionError(f"the elements of {seen} cannot be selected by "
                                 f"{key!r}: use {', '.join(keys)}")
        want = element[key]
        got = N if is_number(value) else B if isinstance(value, bool) else S
        if want != got:
            raise CriterionError(f"{seen}[{key}=...] takes a {want}, got "
                                 f"{value!r}")
        if seen == "evaluation" and key == "controller":
            names = PROCEDURE_CONTROLLERS[procedure]
            if value not in names:
                raise CriterionError(f"a {procedure} scenario evaluates "
                                     f"{', '.join(names)}, not {value!r}")


def _check_comparison(c: Criterion, node: Any, seen: str) -> None:
    """The value at the path (of the schema ``node``) can be compared by ``c.op``."""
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


def show(v: Any) -> str:
    """A value of a result as a message shows it (null, true, 6 digits)."""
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
    shown = ", ".join(show(v) for v in values)
    bound = f"[{show(c.bound[0])}, {show(c.bound[1])}]" if isinstance(c.bound, list) \
        else show(c.bound)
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
