"""``tune --config FILE.toml``: a session's plant and settings from a file with the schema
of a matrix scenario (docs/report.md, "Settings from a file"). The file is read by the
matrix's own reader (:func:`pilead_fmi.batch.matrix.load`), so that it takes the same
fields, makes the same checks and names a mistake with its line, as a batch does; the
command line's options override what the file gives."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from .errors import InputError

__all__ = ["Config", "load_config"]


@dataclasses.dataclass(frozen=True)
class Config:
    """What a config file gives, field by field (what it leaves out is not here)."""

    path: Path
    command: str
    plant: dict[str, Any]
    settings: dict[str, Any]
    analysis: dict[str, Any]
    log: str | None = None
    plots: bool | None = None


def load_config(path: str | Path) -> Config:
    """A config file's fields; InputError (with the file's line) for a mistake in it."""
    from .batch.matrix import load
    from .wiring import PlantSpec

    if not str(path).strip():
        raise InputError("empty: give the path of a TOML file with a [scenario]",
                         "config")
    p = Path(path)
    m = load(p, out=p.parent.absolute())
    if len(m.scenarios) != 1:
        raise InputError(f"{p.name} expands to {len(m.scenarios)} scenarios: a tune config "
                         "is one [scenario]; run a matrix with `pilead-fmi batch`", "config")
    spec, origin = m.scenarios[0], m.origins[0]
    from .batch.validate import check_specs

    problems = check_specs([spec])  # the settings and the wiring, as a batch checks them
    if problems:
        errors = m.errors()
        for index, field, message, about_key in problems:
            where = m.place(index, field)
            if about_key and where and isinstance(where[-1], int):
                where = where[:-1]
            errors.add(where, message)
        errors.raise_any()
    if spec.criteria:
        line = m.lines.line_of(m.place(0, "criteria"))
        raise InputError(f"{p.name}{f', line {line}' if line else ''}: criteria are checked "
                         "by `pilead-fmi batch`: leave them out of a tune config", "config")
    given = set(origin)
    plant: dict[str, Any] = {}
    for f in dataclasses.fields(PlantSpec):
        if f.name in given or (f.name == "params" and any(k.startswith("params.")
                                                          for k in given)):
            plant[f.name] = getattr(spec.plant, f.name)
    if "fmu" in given:  # a built-in's name or a file: the plant the file names
        plant.update(fmu=spec.plant.fmu, model=spec.plant.model)
    settings = dict(spec.settings)
    if "seed" in given:
        settings["seed"] = spec.seed
    return Config(p, spec.command, plant, settings, dict(spec.analysis),
                  spec.log if "log" in given else None,
                  spec.plots if "plots" in given else None)
