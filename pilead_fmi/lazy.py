"""A package's public names imported from their modules on first use (PEP 562), so that
importing the package costs nothing until a name is used: ``import pilead_fmi.batch`` in a
Dask client loads neither numpy nor fmpy, and a batch slot's child loads its own modules
only."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["exports"]


def exports(package: str, names: Mapping[str, str], namespace: dict[str, Any]
            ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` (its ``namespace``, i.e.
    ``globals()``), where ``names`` maps each public name to the module it lives in."""

    def __getattr__(name: str) -> Any:
        module = names.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{module}", package), name)
        namespace[name] = value  # once imported, an attribute like any other
        return value

    def __dir__() -> list[str]:
        return sorted({*namespace, *names})

    return __getattr__, __dir__
