"""numba, made ready once a process for this package's kernels: the compiled loop and the
reading of traces.

numba loads its typing and lowering registries on a process's first compiled call, and on
the way imports scipy.linalg to probe for a BLAS (``numba.np.arraymath``, for the inner
product of ``np.correlate`` and ``np.convolve``): 0.2-0.35 s of the 0.45 s the registries
take, on the critical path of every plant process, batch slot and replay. None of the
kernels does linear algebra, so :func:`ready` loads the registries with scipy.linalg out
of sight: those two then run numba's own loop, and scipy.linalg imports as usual
afterwards for whoever needs it (python-control; numba's ``np.linalg`` and ``np.dot``,
which import it when they are compiled). Where it is already imported, nothing changes.
"""

from __future__ import annotations

import functools
import sys
import threading
from typing import Any

__all__ = ["ready"]


class _Unseen:
    """A finder that makes the import of scipy.linalg fail in this thread (another thread
    importing it meanwhile, python-control for one, gets it)."""

    def __init__(self) -> None:
        self.thread = threading.get_ident()

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> None:
        if (name == "scipy.linalg" or name.startswith("scipy.linalg.")) \
                and threading.get_ident() == self.thread:
            raise ImportError(f"{name} is not looked at while numba loads")


@functools.cache
def ready() -> None:
    """Load numba's registries now, without scipy.linalg (see the module's docstring)."""
    from numba.core.registry import cpu_target

    unseen = _Unseen()
    sys.meta_path.insert(0, unseen)
    try:
        cpu_target.typing_context.refresh()
        cpu_target.target_context.refresh()
    finally:
        sys.meta_path.remove(unseen)
