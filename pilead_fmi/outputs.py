"""Where a command's results go: the result JSON's file and the output folders, checked
before any work (a typo must not cost a whole session), and the JSON written so that it is
never left half-written. Light: the batch client checks its --out before numpy loads."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .errors import InputError

__all__ = ["RESULT_RESERVE", "check_folder", "check_writable", "reserve", "write_json",
           "write_whole"]

RESULT_RESERVE = 1 << 20
"""Bytes held on the disk for a session's result.json while its log grows (1 MiB: a full
default tune's result is 0.1 MB): the log filling the disk must not cost the result."""


def _named(check: Any) -> Any:
    """A check whose file-system error (a name too long, a loop of links) is the user's
    path at fault: one InputError naming it (exit 2), not an OSError at the end."""
    def checked(path: str | os.PathLike, field: str = "json") -> None:
        try:
            check(path, field)
        except OSError as exc:
            raise InputError(f"{path} cannot be used ({exc.strerror or exc}): give another "
                             "path", field) from None
    checked.__doc__, checked.__name__ = check.__doc__, check.__name__
    return checked


@_named
def check_writable(path: str | os.PathLike, field: str = "json") -> None:
    """Refuse, before any work, a result path that cannot be written: a folder, a file in
    a folder this user cannot write. ``-`` is stdout."""
    if str(path) == "-":
        return
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p} is a folder: give a file name for the result JSON", field)
    if p.exists():
        if not os.access(p, os.W_OK):
            raise InputError(f"{p} cannot be written (permissions)", field)
        return
    _creatable(p, field)


@_named
def check_folder(path: str | os.PathLike, field: str) -> None:
    """Refuse, before any work, an output folder that is a file or cannot be made."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{p} is a file, not a folder: give a folder to write into", field)
    if p.is_dir():
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError(f"{p} cannot be written (permissions)", field)
        return
    _creatable(p, field)
    _makeable(p, field)


def _makeable(p: Path, field: str) -> None:
    """Make the folder and take back what was made: what the system refuses (a name too
    long, /proc, a read-only mount) is refused here, naming the path, not at the end."""
    made = []
    for a in [*reversed(p.absolute().parents), p.absolute()]:
        if a.exists():
            continue
        try:
            a.mkdir()
        except OSError as exc:
            for m in reversed(made):
                with contextlib.suppress(OSError):
                    m.rmdir()
            raise InputError(f"{p} cannot be made ({exc.strerror or exc}): give a folder "
                             "that can", field) from None
        made.append(a)
    for m in reversed(made):
        with contextlib.suppress(OSError):
            m.rmdir()


def _creatable(p: Path, field: str) -> None:
    parent = next((a for a in p.absolute().parents if a.exists()), Path("/"))
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{p} cannot be written: {parent} is not a folder this user can "
                         "write to", field)


def reserve(path: Path, nbytes: int = RESULT_RESERVE) -> Path | None:
    """Room for ``path`` held on its disk: a hidden file of ``nbytes`` allocated beside it
    now, for :func:`write_json` to write the file into later (None where the disk has no
    room even now)."""
    spare = path.with_name(f".{path.name}.reserved")
    try:
        fd = os.open(spare, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            os.posix_fallocate(fd, 0, nbytes)
        finally:
            os.close(fd)
    except OSError:
        spare.unlink(missing_ok=True)
        return None
    return spare


def _into_reserved(text: str, spare: Path, p: Path) -> bool:
    """``text`` written over the room held in ``spare``, which then becomes ``p``; False
    where it does not fit (nothing changed at ``p``)."""
    data = text.encode()
    try:
        fd = os.open(spare, os.O_WRONLY)
    except OSError:
        return False
    try:
        if len(data) > os.fstat(fd).st_size:
            return False
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.ftruncate(fd, len(data))
    except OSError:
        return False
    finally:
        os.close(fd)
    os.replace(spare, p)
    return True


def write_json(data: dict[str, Any], path: str | os.PathLike,
               reserved: Path | None = None) -> None:
    """The result JSON at ``path`` (``-``: stdout). A regular file (or a new one) is replaced
    at once, never left half-written; anything else at ``path`` (a symlink, a FIFO) is
    written through, as the user who named it expects. ``reserved``: room held for it by
    :func:`reserve`, written into first (so that a disk the log filled still takes it)."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    if str(path) == "-":
        sys.stdout.write(text)
        return
    p = Path(path)
    if p.is_symlink() or (p.exists() and not p.is_file()):
        with open(p, "w") as f:
            f.write(text)
        return
    if reserved is not None and _into_reserved(text, reserved, p):
        return
    p.parent.mkdir(parents=True, exist_ok=True)
    write_whole(p, lambda tmp: tmp.write_text(text))


def write_whole(path: Path, write: Callable[[Path], Any]) -> None:
    """``path`` written whole or not at all by ``write`` (given a temporary path beside it):
    a disk that fills mid-way leaves no 0-byte or half file, and no temporary."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
