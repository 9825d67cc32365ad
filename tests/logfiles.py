"""MCAP logs the tests make: a log rewritten with edits (valid CRCs), and a log of format 1
(every channel in /ticks, no ``derived`` in the experiments) for the readers' old path."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from pilead_fmi import api
from pilead_fmi.control import Controller
from pilead_fmi.loop import Experiment, Pulse
from pilead_fmi.record import SessionRecorder, parse_ros1_schema
from pilead_fmi.runners import open_plant
from pilead_fmi.session import Run, Session
from pilead_fmi.tuning import TuningSettings


def rewrite(src: Path, dst: Path, *, metadata: Callable[[dict], dict] | None = None,
            message: Callable[[dict], dict] | None = None,
            tick: Callable[[Any], None] | None = None) -> Path:
    """``src`` written again with its pilead-fmi metadata (decoded JSON values), its
    /experiments messages and its /ticks and /derived (a numpy record, edited in place)
    passed through the given edits; every chunk gets its valid CRC."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        summary = r.get_summary()
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start()
        sids = {i: w.register_schema(s.name, s.encoding, s.data)
                for i, s in summary.schemas.items()}
        cids = {i: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id],
                                      c.metadata) for i, c in summary.channels.items()}
        dtypes: dict[int, np.dtype] = {}  # a schema parsed once, not once a tick
        for schema, channel, msg in r.iter_messages(log_time_order=False):
            data = msg.data
            if channel.topic == "/experiments" and message:
                data = json.dumps(message(json.loads(data))).encode()
            if channel.topic in ("/ticks", "/derived") and tick:
                if schema.id not in dtypes:
                    dtypes[schema.id] = parse_ros1_schema(schema.data.decode())
                row = np.frombuffer(data, dtypes[schema.id]).copy()
                tick(row[0])
                data = row.tobytes()
            w.add_message(cids[channel.id], msg.log_time, data, msg.publish_time)
        for md in r.iter_metadata():
            values = dict(md.metadata)
            if metadata and md.name == "pilead-fmi":
                keys = set(json.loads(values.get("json_keys", "[]")))
                decoded = {k: json.loads(v) if k in keys else v for k, v in values.items()
                           if k != "json_keys"}
                decoded = metadata(decoded)
                values = {k: v if isinstance(v, str) else json.dumps(v)
                          for k, v in decoded.items()}
                values["json_keys"] = json.dumps([k for k, v in decoded.items()
                                                  if not isinstance(v, str)])
            w.add_metadata(md.name, values)
        for a in r.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.finish()
    return dst


def format1_session(path: Path, level: str = "full") -> list[Run]:
    """Two short runs on the built-in actuator, the second with a disturbance pulse, recorded
    at ``level``: the session of :func:`write_format1`'s log."""
    runner, setup = open_plant()
    meta = api.metadata(api.PlantSpec(), setup, TuningSettings(), "tune", level,
                        "2026-01-01T00:00:00+00:00")
    rec = SessionRecorder(path, level, meta)
    s = Session(runner, setup, recorders=[rec])
    x0, ff = setup.x0, setup.u_ff
    s.note("format 1")
    s.run(Experiment(Controller.pi(300, 0.05), 0.009, 0.06, x0=x0, u_ff=ff, step="a",
                     step_time=0.01))
    s.note("a warning", logging.WARNING)
    s.run(Experiment(Controller.pi(300, 0.05), 0.009, 0.06, x0=x0, u_ff=ff, step="b",
                     step_time=0.01, disturbance=Pulse(0.02, 0.01, 0.005, -1.0)))
    runner.close()
    rec.close({"completed": True})
    return s.runs


def write_format1(path: Path) -> Path:
    """:func:`format1_session` as format 1 wrote it (pilead-fmi before format 2, commit
    8dcbb02): the viewer level's ticks (every channel, as format 1 stored them) with the
    metadata's ``format_version`` 1 and level full, and no ``derived`` in the experiments."""
    viewer = path.with_name(path.stem + "-viewer.mcap")
    format1_session(viewer, "viewer")
    rewrite(viewer, path,
            metadata=lambda m: {**m, "format_version": 1, "log_level": "full"},
            message=lambda m: {k: v for k, v in m.items() if k != "derived"})
    viewer.unlink()
    return path
