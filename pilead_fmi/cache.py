"""The on-disk cache shared by the builder, the plant and batch workers: where it lives,
how files are known (by content), and the lock that lets processes fill it at once."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

__all__ = ["cache_root", "digest", "locked", "sha256_file"]


def cache_root() -> Path:
    """``$PILEAD_FMI_CACHE``, else ``$XDG_CACHE_HOME/pilead-fmi``, else ``~/.cache/pilead-fmi``."""
    if env := os.environ.get("PILEAD_FMI_CACHE"):
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "pilead-fmi"


def sha256_file(path: str | os.PathLike) -> str:
    """The sha256 of a file's content: what an FMU is known by, here and on every worker."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def digest(paths: Sequence[Path], *extra: str) -> str:
    """The sha256 of files' names and contents and of further strings: the cache key of
    what is built from them (any change to one of them builds anew)."""
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    for e in extra:
        h.update(e.encode() + b"\0")
    return h.hexdigest()


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (created), held across processes: test fixtures and
    batch workers build and extract the same FMUs at the same moment."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
