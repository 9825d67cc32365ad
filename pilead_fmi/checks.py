"""The checks of a settings dataclass as one table: each rule names its field, a test of the
value (and of the whole object, for the rules that relate two fields) and the message that
names the fix. The first rule that fails raises :class:`~pilead_fmi.errors.InputError`.

>>> import dataclasses
>>> @dataclasses.dataclass(frozen=True)
... class Box:
...     side: float = 1.0
...     def __post_init__(self):
...         check_all(self, (Check("side", lambda v, _: v > 0, "must be positive, got {v!r}"),))
>>> Box(-2.0)
Traceback (most recent call last):
...
pilead_fmi.errors.InputError: side: must be positive, got -2.0
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

from .errors import InputError

__all__ = ["Check", "check_all", "number"]


class Check(NamedTuple):
    """One rule: ``ok(value, obj)``, else ``message`` formatted with the value ``v`` and the
    object ``s`` (``"{v!r}"``, ``"{s.max_duration:g}"``)."""

    name: str
    ok: Callable[[Any, Any], bool]
    message: str
    each: bool = False
    """The rule holds for every element of a tuple-valued field (``v`` is the element)."""


def check_all(obj: Any, checks: Iterable[Check]) -> None:
    """Raise the first failed rule of ``checks`` on ``obj`` as an InputError of its field."""
    for check in checks:
        value = getattr(obj, check.name)
        for v in value if check.each else (value,):
            if not check.ok(v, obj):
                raise InputError(check.message.format(v=v, s=obj), check.name)


def number(v: Any) -> bool:
    """A finite int or float (a bool is an int here, as Python has it)."""
    return isinstance(v, int | float) and math.isfinite(v)
