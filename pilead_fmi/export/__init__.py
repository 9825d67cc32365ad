"""Take a tuned controller to the drive: its discrete coefficients at the drive's rate, C code,
a controller FMU and an SSP package of the closed loop (docs/export.md)::

    import pilead_fmi
    out = pilead_fmi.export("logs/<session>", "PI-Lead", rate=8000, formats=("json", "c"))
    ctl = out.controller()            # step(e) -> u, for a loop of your own in Python

By module: :mod:`.source` (the session and its controller), :mod:`.discrete` (Tustin at the
rate, limits, anti-windup, the controller object), :mod:`.c_code`, :mod:`.fmu` (through the
project's FMI glue) and :mod:`.ssp`. ``pilead_fmi.export`` is this package, and calling it
calls :func:`export`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import InputError
from .discrete import ANTI_WINDUPS, DiscreteController, DiscreteDesign, design, design_json
from .source import SessionSource, load_session

__all__ = ["ANTI_WINDUPS", "FORMATS", "DiscreteController", "DiscreteDesign", "Exported",
           "SessionSource", "design", "export", "load_session"]

FORMATS = ("json", "c", "fmu", "ssp")
"""What an export can write, each from the same discrete design."""


@dataclasses.dataclass
class Exported:
    """What an export wrote: the design and its files by format."""

    design: DiscreteDesign
    files: dict[str, list[Path]]
    source: SessionSource
    notes: list[str]

    def controller(self) -> DiscreteController:
        """The exported controller as an object with ``step(e) -> u``."""
        return DiscreteController(self.design)


def _formats(formats: str | Sequence[str]) -> tuple[str, ...]:
    items = [f.strip() for f in (formats.split(",") if isinstance(formats, str) else formats)]
    bad = [f for f in items if f not in FORMATS]
    if bad or not items:
        raise InputError(f"unknown format {bad[0] if bad else ''!r}: use some of "
                         f"{','.join(FORMATS)}", "formats")
    return tuple(dict.fromkeys(items))


def _rate_dt(rate: float | None, session_dt: float) -> float:
    if rate is None:
        return session_dt
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not math.isfinite(rate) \
            or rate <= 0:
        raise InputError(f"must be a sample rate in Hz > 0, got {rate!r}", "rate")
    if abs(rate * session_dt - 1.0) < 1e-12:
        return session_dt  # the session's own tick, bit for bit
    return 1.0 / float(rate)


def _limits(limits: Any, src: SessionSource) -> tuple[float, float] | None:
    if limits is None or limits == "none":
        return None
    if limits == "drive":
        return src.u_range()
    try:
        lo, hi = (float(v) for v in limits)
    except (TypeError, ValueError):
        raise InputError(f"must be drive, none or LO,HI, got {limits!r}", "limits") from None
    return lo, hi


def export(session: Any, controller: str | None = None, *, rate: float | None = None,
           formats: str | Sequence[str] = FORMATS, out: str | Path = "export",
           prewarp: float | None = None, limits: Any = "drive",
           anti_windup: str | None = None, aw_gain: float = 1.0,
           fmi_versions: Sequence[int] = (2, 3)) -> Exported:
    """Export a session's controller for a drive.

    Parameters
    ----------
    session : path, dict or SessionOutput
        A ``result.json``, a session folder, its ``session.mcap``, a result dict or what
        :func:`pilead_fmi.tune` returned.
    controller : {"PI", "PI-Lead", "PID"}, optional
        Which controller (default: the session's recommended one; a result without a
        recommendation: the PI-Lead where tuned, else the PI, else the PID).
    rate : float, optional
        The drive's sample rate, Hz (default: the session's tick).
    formats : str or sequence of str
        Some of ``json``, ``c``, ``fmu``, ``ssp`` (``"json,c"`` or a list).
    out : path
        The folder to write into.
    prewarp : float, optional
        Prewarp Tustin at this frequency, Hz (default: plain Tustin, as the tool's loop).
    limits : "drive", "none" or (float, float)
        Output limits: the session's drive range (default), none (as the tool ran its
        loops), or [u_min, u_max].
    anti_windup : {"back-calculation", "clamping", "none"}, optional
        What keeps the states from winding up while u is limited. Default: back-calculation
        where the controller's zeros are stable (the saturated controller runs on them),
        else clamping (a ZN PID's filter puts zeros on the unit circle), said in the notes.
    aw_gain : float
        The back-calculation gain (Kaw = aw_gain * B / D).
    fmi_versions : sequence of int
        The FMI versions of the controller FMU (2 and 3).

    Returns
    -------
    Exported
        The design, the files written by format, and what the export noted.
    """
    fmts = _formats(formats)
    src = load_session(session)
    name, ctl = src.controller(controller)
    session_dt, tick_source = src.tick()
    dt = _rate_dt(rate, session_dt)
    if anti_windup is not None and anti_windup not in ANTI_WINDUPS:
        raise InputError(f"unknown anti-windup {anti_windup!r}: use one of "
                         f"{', '.join(ANTI_WINDUPS)}", "anti_windup")
    if prewarp is not None and not (isinstance(prewarp, int | float) and prewarp > 0):
        raise InputError(f"must be a frequency in Hz > 0, got {prewarp!r}", "prewarp")
    notes = []
    kw = {"name": name, "prewarp_hz": prewarp, "u_ff": src.u_ff(),
          "limits": _limits(limits, src), "aw_gain": aw_gain}
    try:
        d = design(ctl, dt, anti_windup=anti_windup or "back-calculation", **kw)
    except InputError as exc:
        if anti_windup is not None or exc.field not in ("anti_windup", "aw_gain"):
            raise
        d = design(ctl, dt, anti_windup="clamping", **kw)
        notes.append(f"anti-windup: clamping, as back-calculation cannot run the {name} "
                     f"({exc.message})")
    folder = Path(out)
    from ..outputs import check_folder

    check_folder(folder, "out")
    if rate is None:
        notes.append(f"the rate is the session's tick, {1 / session_dt:g} Hz, from "
                     f"{tick_source}")
    files: dict[str, list[Path]] = {}
    from .c_code import c_prefix

    stem = c_prefix(d)
    if "fmu" in fmts or "ssp" in fmts:
        import tempfile

        from .fmu import build_controller_fmu

        with tempfile.TemporaryDirectory(prefix="pilead-fmi-export-") as tmp:
            # The FMUs go into the folder where asked for, else only into the SSP.
            where = folder if "fmu" in fmts else Path(tmp)
            fmus = [build_controller_fmu(d, v, where, src.session_id) for v in fmi_versions]
            if "fmu" in fmts:
                files["fmu"] = fmus
            if "ssp" in fmts:
                files["ssp"] = [_write_ssp(src, d, folder / f"{stem}.ssp", fmus, notes)]
    if "c" in fmts:
        from .c_code import write_c

        files["c"] = write_c(d, folder, src.session_id)
    if "json" in fmts:
        from ..outputs import write_json

        path = folder / f"{stem}.json"
        folder.mkdir(parents=True, exist_ok=True)
        write_json(_json(src, d, files, notes), path)
        files["json"] = [path]
    return Exported(d, files, src, notes)


def _json(src: SessionSource, d: DiscreteDesign, files: dict[str, list[Path]],
          notes: list[str]) -> dict[str, Any]:
    from .. import __version__

    plant = src.result.get("plant") or {}
    return {"tool": "pilead-fmi", "tool_version": __version__,
            "session": {"id": src.session_id, "label": src.label,
                        "plant": plant.get("name"), "fmu_sha256": plant.get("sha256"),
                        "comparison_index": src.comparison_index(d.name),
                        **({"recommended": src.result["recommended"]}
                           if "recommended" in src.result else {})},
            "controller": design_json(d),
            "files": {k: [p.name for p in v] for k, v in files.items()},
            "notes": notes}


def _write_ssp(src: SessionSource, d: DiscreteDesign, path: Path, fmus: list[Path],
               notes: list[str]) -> Path:
    from .ssp import plant_file, write_ssp

    index = src.comparison_index(d.name)
    plant = plant_file(src, index)
    if plant.note:
        notes.append(plant.note)
    fmu2 = next((f for f in fmus if f.name.endswith("-fmi2.fmu")), fmus[0])
    if plant.path.name.endswith("-fmi3.fmu"):
        fmu2 = next((f for f in fmus if f.name.endswith("-fmi3.fmu")), fmu2)
    x0 = float((src.result.get("plant") or {}).get("x0") or 0.0)
    x_ref = next((float(e["x_ref"]) for e in src.result.get("evaluation") or ()
                  if e.get("index") == index), x0)
    duration = next((float(r["duration"]) for r in src.result.get("runs") or ()
                     if r.get("index") == index), 2.0)
    return write_ssp(path, plant, fmu2, d.dt, {"r": x_ref, "y": x0}, duration)


class _CallableModule(types.ModuleType):
    """``pilead_fmi.export`` is this package and the function alike: calling the package
    calls :func:`export` (a subpackage import would otherwise replace the function)."""

    def __call__(self, *args: Any, **kwargs: Any) -> Exported:
        return export(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
