"""Where an export starts: a finished session, as its ``result.json``, its folder, its log
(``session.mcap``) or the Python result of :func:`pilead_fmi.tune`; and which of its
controllers to take."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

from ..control import Controller
from ..errors import InputError
from ..plant import DT
from ..vocabulary import KINDS

__all__ = ["SessionSource", "load_session"]

NAMES = ("PI", "PI-Lead", "PID")
"""The controllers a session's result names (``controllers`` in the result JSON)."""

FALLBACK_ORDER = ("PI-Lead", "PI", "PID")
"""The default controller where the result names no recommended one (a result written before
the verdicts): the paper's PI-Lead where the session tuned it, else its PI, else ZN's PID."""


@dataclasses.dataclass
class SessionSource:
    """A finished session as the export reads it.

    Attributes
    ----------
    result : dict
        The result JSON.
    label : str
        How messages name the session (its id, else its file).
    log : SessionLog or None
        The session log, where one was given or lies beside the result.
    folder : Path or None
        The session folder.
    """

    result: dict[str, Any]
    label: str
    log: Any = None
    folder: Path | None = None

    @property
    def session_id(self) -> str | None:
        return (self.result.get("session") or {}).get("id")

    def names(self) -> list[str]:
        return [n for n in NAMES if n in (self.result.get("controllers") or {})]

    def default_name(self) -> str:
        """The recommended controller; where the result has no recommendation (older
        results), the PI-Lead where the session tuned it, else the PI, else the PID."""
        if "recommended" in self.result:
            rec = self.result["recommended"]
            if isinstance(rec, dict):  # {"controller": name or None, "why": ...}
                rec = rec.get("controller")
            if not rec:
                raise InputError(f"{self.label} recommends no controller (see its verdicts): "
                                 f"name the one to export ({', '.join(self.names())})",
                                 "controller")
            return str(rec)
        for name in FALLBACK_ORDER:
            if name in self.names():
                return name
        raise InputError(f"{self.label} holds no tuned controller (it stopped before one was "
                         "designed): export needs a session that finished a controller",
                         "controller")

    def controller(self, name: str | None = None) -> tuple[str, Controller]:
        """The named controller of the session (default :meth:`default_name`)."""
        name = name or self.default_name()
        known = {k.lower(): k for k in NAMES}
        canon = known.get(name.lower().replace("_", "-"))
        if canon is None:
            raise InputError(f"unknown controller {name!r}: use one of {', '.join(NAMES)}")
        params = (self.result.get("controllers") or {}).get(canon)
        if params is None:
            have = ", ".join(self.names()) or "none"
            raise InputError(f"{self.label} has no {canon} controller (it has: {have}): name "
                             "one it has")
        fields = {k: v for k, v in params.items() if k != "equation"}
        if fields.get("kind") not in KINDS:
            raise InputError(f"{self.label}: its {canon} controller has no kind", "controller")
        return canon, Controller.from_params(fields)

    @property
    def dt(self) -> float:
        """The session's tick, s: the log's; where there is none, the default 1e-4 s."""
        return self.tick()[0]

    def tick(self) -> tuple[float, str]:
        """The session's tick and where it comes from."""
        if self.log is not None:
            for e in self.log.experiments:
                dt = e.message.get("dt")
                if isinstance(dt, int | float) and math.isfinite(dt) and dt > 0:
                    return float(dt), "the session log"
            plant = self.log.metadata.get("plant") or {}
            if isinstance(plant.get("dt"), int | float):
                return float(plant["dt"]), "the session log's plant"
        plant = self.result.get("plant") or {}
        if isinstance(plant.get("dt"), int | float):
            return float(plant["dt"]), "the result's plant"
        return DT, "the tool's default tick (the result JSON does not record it)"

    def u_ff(self) -> float:
        return float((self.result.get("plant") or {}).get("u_ff") or 0.0)

    def u_range(self) -> tuple[float, float] | None:
        r = (self.result.get("plant") or {}).get("u_range")
        return (float(r[0]), float(r[1])) if r else None

    def comparison_index(self, name: str) -> int | None:
        """The index of the session's comparison run of controller ``name`` (a step without
        disturbance, the first of them), where it ran."""
        for e in self.result.get("evaluation") or ():
            if e.get("controller") == name and not e.get("disturbance"):
                return int(e["index"])
        return None

    def recorded(self, index: int) -> Any:
        """The recorded experiment ``index`` (with its trace) from the session log."""
        if self.log is None:
            raise InputError(f"{self.label}: the check needs the session log (session.mcap, "
                             "recorded with --log full)")
        return self.log.experiment(index)


def load_session(session: Any) -> SessionSource:
    """A session from a ``result.json``, a session folder, a ``session.mcap``, a result
    dict or a :class:`~pilead_fmi.api.SessionOutput`."""
    if isinstance(session, dict):
        return _checked(SessionSource(session, _label(session, "the result")))
    if hasattr(session, "result") and hasattr(session, "folder"):  # a SessionOutput
        folder = Path(session.folder) if session.folder else None
        log = _log_beside(folder)
        return _checked(SessionSource(session.result, _label(session.result, "the session"),
                                      log, folder))
    if not isinstance(session, str | os.PathLike):
        raise InputError(f"a session is a result.json, a session folder or its session.mcap, "
                         f"got {type(session).__name__}", "session")
    p = Path(session)
    if not p.exists():
        raise InputError(f"{p} not found: give a result.json, a session folder or its "
                         "session.mcap")
    if p.is_dir():
        result_file = p / "result.json"
        log = _log_beside(p)
        if result_file.is_file():
            return _checked(SessionSource(_read_json(result_file), p.name, log, p))
        if log is not None and log.result:
            return _checked(SessionSource(log.result, p.name, log, p))
        raise InputError(f"{p} holds neither result.json nor a session.mcap with its result: "
                         "give a session folder", "session")
    if p.suffix == ".mcap":
        from ..record import read_session

        log = read_session(p, warn=False)
        result = log.result
        if result is None and (p.parent / "result.json").is_file():
            result = _read_json(p.parent / "result.json")
        if result is None:
            raise InputError(f"{p.name} holds no result (the session did not finish) and no "
                             "result.json lies beside it", "session")
        return _checked(SessionSource(result, p.parent.name or p.name, log, p.parent))
    result = _read_json(p)
    return _checked(SessionSource(result, p.parent.name or p.name, _log_beside(p.parent),
                                  p.parent))


def _log_beside(folder: Path | None) -> Any:
    if folder is None or not (folder / "session.mcap").is_file():
        return None
    from ..record import read_session

    return read_session(folder / "session.mcap", warn=False)


def _read_json(p: Path) -> dict[str, Any]:
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{p} is not a result JSON ({exc}): give the result.json of a "
                         "session", "session") from None
    if not isinstance(data, dict):
        raise InputError(f"{p} is not a result JSON (not a table)", "session")
    return data


def _label(result: dict[str, Any], fallback: str) -> str:
    return str((result.get("session") or {}).get("id") or fallback)


def _checked(s: SessionSource) -> SessionSource:
    if not isinstance(s.result.get("controllers"), dict):
        raise InputError(f"{s.label} is not a pilead-fmi result (it has no controllers)",
                         "session")
    return s
