"""The layout of a session log, as data: topics, schema names, the timeline, the tick schema
and how metadata is stored.

The recorder writes by it and the reader reads by it, so that the two cannot disagree;
docs/mcap-schema.md documents it for everyone else. Nothing here opens a file.
"""

from __future__ import annotations

import json
import keyword
import logging
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import InputError
from ..schema import clean

TICK_TOPIC = "/ticks"
LEFT_OUT = ("t", "e")
"""The channels a log's ticks leave out (format 2): they follow from the experiment and
y_measured (t = k dt, e = r - y), and the reader rebuilds them bit for bit. Of the four that
follow (:data:`pilead_fmi.loop.DERIVED`) they are the two that weigh: on the default tune's
log, compressed, t 7.2 and e 3.3 B a tick, r and d (constant, or piecewise linear) 0.1 B
together, so r and d stay, for viewers to plot (Foxglove)."""
DERIVED_TOPIC = "/derived"
"""The :data:`LEFT_OUT` channels of a run whose channels do not follow from its specification
(no run of the tool's own), in a log whose /ticks leave them out."""
EXPERIMENT_TOPIC = "/experiments"
LOG_TOPIC = "/log"
TICK_SCHEMA = "pilead_fmi/Tick"
DERIVED_SCHEMA = "pilead_fmi/Derived"
EXPERIMENT_SCHEMA = "pilead_fmi.Experiment"
LOG_SCHEMA = "foxglove.Log"
METADATA_NAME = "pilead-fmi"
RESULT_ATTACHMENT = "result.json"
FORMAT_VERSION = 2
"""Version of our schema (docs/mcap-schema.md); in the metadata as ``format_version``.
Version 1 stored t and e in every tick; version 2 stores them only where they do not follow
from the experiment (:data:`LEFT_OUT`, :data:`DERIVED_TOPIC`), and says per experiment which
the reader rebuilds (its message's ``derived``)."""

TICK_NS = 100_000
"""ns per tick on the timeline at the loop's default 1e-4 s, as an integer so that no float
t rounds (an experiment at another tick, ``--dt``, has its own: :func:`tick_ns`)."""
GAP_NS = 1_000_000_000
"""At least this much timeline between experiments, so that plots show them apart."""
NOTE_SPACING_NS = 1_000_000
"""Decisions made between two experiments lie this far apart on the timeline."""


def tick_ns(dt: float) -> int:
    """A tick of ``dt`` s on the timeline, in whole ns (ticks are whole microseconds)."""
    return int(round(dt * 1e9))


INDEX_FIELDS = ("experiment", "tick")
"""The integer fields of a tick: the experiment's index in the session, the tick's index."""
UNITS = {"t": "s", "r": "m", "y_measured": "m", "y_true": "m", "u": "V", "e": "m", "d": "N",
         "contact": "1"}
DESCRIPTIONS = {
    "t": "time since the experiment's start (tick x dt, 1e-4 s by default)",
    "r": "reference position",
    "y_measured": "measured position, read before the tick's controller step",
    "y_true": "true position where the plant reports it, else NaN",
    "u": "controller output applied during the tick, NaN on the tick that aborted",
    "e": "control error r - y_measured",
    "d": "disturbance force",
    "contact": "end-stop contact flag: 1 while touching an end stop, else 0",
}
LOG_LEVELS = {logging.DEBUG: 1, logging.INFO: 2, logging.WARNING: 3, logging.ERROR: 4,
              logging.CRITICAL: 5}
"""Python logging levels -> foxglove.LogLevel (UNKNOWN 0 for anything else)."""

# The message record header in front of each payload: opcode, record length, channel id,
# sequence, log time, publish time (the MCAP spec's Message record, little-endian, packed).
MESSAGE_HEADER = [("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                  ("log_time", "<u8"), ("publish_time", "<u8")]
MESSAGE_HEADER_SIZE = 31
MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
"""The MCAP magic, at the start and at the end of a file."""

ROS1_TYPES = {"bool": "u1", "byte": "i1", "char": "u1", "int8": "i1", "uint8": "u1",
              "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4", "int64": "<i8",
              "uint64": "<u8", "float32": "<f4", "float64": "<f8"}
"""The fixed-size ros1 primitives a tick schema may use, as numpy types."""

LOG_JSON_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "$comment": "Foxglove's published schema (foxglove-sdk schemas/jsonschema/Log.json)",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
            "description": "Timestamp of log message"},
        "level": {"title": "foxglove.LogLevel", "description": "Log level", "oneOf": [
            {"title": t, "const": i} for i, t in
            enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

EXPERIMENT_JSON_SCHEMA: dict[str, Any] = {
    "title": EXPERIMENT_SCHEMA,
    "description": "One experiment of a pilead-fmi session, written after its ticks (SI units)",
    "type": "object",
    "properties": {
        "index": {"type": "integer", "description": "index of the experiment in the session"},
        "step": {"type": "string", "description": "the procedure step it belongs to"},
        "experiment": {"type": "object", "description": (
            "the specification: controller {kind, Kp [V/m], Ti, Td, tau [s], alpha, K_L, "
            "filter_order, filter_hz [Hz], u_min, u_max [V], relay d [V], h [m]}, x_ref, "
            "x0 [m], duration, step_time [s], u_ff [V], disturbance {start, hold, ramp [s], "
            "amplitude [N]} or null, step; stop {kind, min_time, confirm, ...}: when it may "
            "end before its planned duration (absent: it runs to the end)")},
        "seed": {"type": ["integer", "null"], "description": "noise seed of the run"},
        "dt": {"type": "number", "description": "tick, s"},
        "ticks": {"type": "integer", "description": "ticks the run recorded"},
        "start_ns": {"type": "integer", "description": "publish_time of its tick 0 on the "
                     "experiment timeline, ns (its log_time: timeline.epoch_ns + start_ns)"},
        "aborted": {"type": ["string", "null"], "description": "why the envelope stopped it"},
        "decided": {"type": "boolean", "description": (
            "it ended before its planned duration, its reading decided (its experiment's "
            "stop); ticks x dt is how long it ran")},
        "verdict": {"type": "string", "description": "what the analysis read"},
        "metrics": {"type": "object", "description": "overshoot [%], times [s], errors [m], u"},
        "response": {"type": "object", "description": "the full reading (non-finite: null)"},
        "extras": {"type": "array", "items": {"type": "string"},
                   "description": "the plant's recorded extra outputs"},
        "derived": {"type": "array", "items": {"type": "string"}, "description": (
            "the channels of its ticks not stored, to rebuild bit for bit from the "
            "experiment: t = tick dt, e = r - y_measured with r its profile ([]: stored, "
            "in /ticks or on /derived)")},
    },
    "required": ["index"],
}


# -- the tick schema ---------------------------------------------------------------------------


def field_names(channels: Sequence[str]) -> list[str]:
    """ros1 field names for trace channels: the base channels keep theirs; an FMU output
    whose name is no identifier (``der(x)``, ``body.x``) gets one, unique and no keyword."""
    taken = set(INDEX_FIELDS)
    out = []
    for name in channels:
        f = re.sub(r"\W", "_", name, flags=re.ASCII)
        if not f or not f[0].isalpha():
            f = "x_" + f
        while f in taken or keyword.iskeyword(f):
            f += "_"
        taken.add(f)
        out.append(f)
    return out


PORT_OF = {"r": "output", "y_measured": "output", "y_true": "output", "e": "output",
           "u": "input", "d": "disturbance"}
"""Which port's unit each base channel is in."""


def channel_units(ports: Mapping[str, str] | None = None) -> dict[str, str]:
    """The base channels' units in the plant's (``setup.units``: the output's, the input's,
    the disturbance's), :data:`UNITS` where it gives none."""
    ports = ports or {}
    return {k: ports.get(PORT_OF.get(k, "")) or v for k, v in UNITS.items()}


TICK_TITLE = "# pilead-fmi: one tick of the closed loop (SI units; docs/mcap-schema.md)"
DERIVED_TITLE = ("# pilead-fmi: the channels of a tick that follow from its experiment "
                 "(docs/mcap-schema.md)")


def tick_schema_text(channels: Sequence[str], units: Mapping[str, str] = UNITS,
                     title: str = TICK_TITLE) -> str:
    """The ros1msg definition of a tick with these channels (comments carry the units)."""
    lines = [title,
             "uint32 experiment  # index of the experiment in the session",
             "uint32 tick  # index of the tick in the experiment"]
    for f, name in zip(field_names(channels), channels, strict=True):
        what = DESCRIPTIONS.get(name, f"FMU output {name!r}")
        unit = units.get(name)
        lines.append(f"float64 {f}  # {what}" + (f", {unit}" if unit and unit != "1" else ""))
    return "\n".join(lines) + "\n"


def parse_ros1_schema(text: str) -> np.dtype:
    """The packed numpy type of a ros1 message of fixed-size fields (how a tick is laid out)."""
    names, formats = [], []
    for raw in text.splitlines():
        if raw.startswith("==="):
            break  # the definitions of nested types follow; a tick has none
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in line:
            continue  # a constant, not a field
        typ, name = parts[0], parts[1]
        m = re.fullmatch(r"(\w+)(?:\[(\d*)\])?", typ)
        if not m or m.group(1) not in ROS1_TYPES or m.group(2) == "":
            raise InputError(f"tick field {name!r} has type {typ!r}: a tick may hold only "
                             "fixed-size numbers (see docs/mcap-schema.md)")
        fmt = ROS1_TYPES[m.group(1)]
        names.append(name)
        formats.append((fmt, int(m.group(2))) if m.group(2) else fmt)
    return np.dtype({"names": names, "formats": formats})


def record_type(payload: np.dtype) -> np.dtype:
    """The numpy type of a whole tick message record: the fixed header, then the payload."""
    return np.dtype(MESSAGE_HEADER + [("payload", payload)])


# -- metadata ------------------------------------------------------------------------------------


def metadata_strings(meta: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata holds strings: strings stay, anything else is JSON, and ``json_keys``
    names the JSON-encoded keys so that a reader decodes exactly those."""
    out: dict[str, str] = {}
    encoded = []
    for k, v in meta.items():
        if isinstance(v, str):
            out[str(k)] = v
        else:
            out[str(k)] = json.dumps(clean(v), sort_keys=False, allow_nan=False)
            encoded.append(str(k))
    out["json_keys"] = json.dumps(encoded)
    return out


def decode_metadata(data: Mapping[str, str]) -> dict[str, Any]:
    """The metadata as written: the keys ``json_keys`` names decoded, the rest strings."""
    try:
        keys = set(json.loads(data.get("json_keys", "[]")))
    except json.JSONDecodeError:
        keys = set()
    out: dict[str, Any] = {}
    for k, v in data.items():
        if k == "json_keys":
            continue
        try:
            out[k] = json.loads(v) if k in keys else v
        except json.JSONDecodeError:
            out[k] = v
    return out
