"""The reader: a session log back as experiments, traces, decisions and the result.

It reads a file in one linear pass, record by record, up to the footer: the same pass reads
a complete file and one without footer (a killed session), which keeps every experiment
whose experiment message it reached. Ticks come back bit-identical; a chunk that holds
only ticks becomes one numpy array without a loop over its messages. The channels a log
leaves out because they follow from the experiment (format 2: its message's ``derived``)
are rebuilt bit for bit by the loop's own function; a format-1 log stored them all.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import math
import os
import struct
import warnings
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Message, Metadata, Schema

from .. import schema
from ..errors import InputError
from ..loop import CHANNELS, Envelope, Experiment, Trace, derived
from ..plant import DT
from ..session import PlantSetup
from .layout import (
    DERIVED_TOPIC,
    EXPERIMENT_TOPIC,
    INDEX_FIELDS,
    LOG_LEVELS,
    LOG_TOPIC,
    MAGIC,
    METADATA_NAME,
    RESULT_ATTACHMENT,
    TICK_TOPIC,
    decode_metadata,
    parse_ros1_schema,
    record_type,
)


@dataclasses.dataclass
class RecordedExperiment:
    """One committed experiment of a log: its specification, reading and trace.

    ``experiment`` is None where the message holds no readable specification (a foreign log);
    ``trace`` is None in a summary log (no ticks).
    """

    index: int
    experiment: Experiment | None
    seed: int | None
    response: dict[str, Any] | None
    aborted: str | None
    ticks: int
    trace: Trace | None
    message: dict[str, Any]


@dataclasses.dataclass
class SessionLog:
    """A session read back from MCAP."""

    path: Path
    metadata: dict[str, Any]
    experiments: list[RecordedExperiment]
    notes: list[tuple[int, str]]
    result: dict[str, Any] | None
    truncated: bool
    channels: tuple[str, ...]
    warning: str | None = None

    @property
    def has_ticks(self) -> bool:
        return any(e.trace is not None for e in self.experiments)

    def experiment(self, index: int) -> RecordedExperiment:
        for e in self.experiments:
            if e.index == index:
                return e
        raise InputError(f"{self.path.name} holds no experiment {index}")

    def setup(self) -> PlantSetup:
        """The PlantSetup the session ran with (metadata ``setup``)."""
        d = self.metadata.get("setup")
        if not isinstance(d, dict):
            raise InputError(f"{self.path.name} has no pilead-fmi setup metadata: it was not "
                             "written by `pilead-fmi tune`; check a model against it with "
                             "`pilead-fmi replay LOG --against FMU`")
        return setup_from_json(d)


def setup_from_json(d: Mapping[str, Any]) -> PlantSetup:
    """A PlantSetup from its ``to_json()`` (null envelope bounds are infinite)."""
    problems = schema.missing(d, ("name",), "setup") + schema.check(d, schema.SETUP, "setup")
    if problems:
        raise InputError(f"the recorded plant setup is unusable: {problems[0]}")
    env = dict(d.get("envelope") or {})
    inf = math.inf
    envelope = Envelope(
        y_min=-inf if env.get("y_min") is None else float(env["y_min"]),
        y_max=inf if env.get("y_max") is None else float(env["y_max"]),
        u_abs_max=inf if env.get("u_abs_max") is None else float(env["u_abs_max"]),
        stop_on_contact=bool(env.get("stop_on_contact", True)))
    u_range, travel = d.get("u_range"), d.get("travel")
    return PlantSetup(name=d["name"], x0=d.get("x0") or 0.0, u_ff=d.get("u_ff") or 0.0,
                      u_range=tuple(u_range) if u_range is not None else None,
                      envelope=envelope, travel=tuple(travel) if travel is not None else None,
                      weight=d.get("weight"), kp0=d.get("kp0"),
                      units=dict(d.get("units") or {"input": "V", "output": "m"}),
                      disturbance=d.get("disturbance"), notes=tuple(d.get("notes") or ()),
                      info=dict(d.get("info") or {}))


MAX_CHUNK_BYTES = 256 << 20
"""The largest uncompressed chunk a log may declare: our writer's are 4 MiB, other writers'
a few MiB; a chunk that claims more is refused before anything is decompressed."""

MAX_LOG_BYTES = 8 << 30
"""What a log may decompress to in all, by default (``$PILEAD_FMI_MAX_LOG_BYTES`` sets it):
a full default session is about 0.1 GiB; a small file that claims much more is a bomb."""


def max_log_bytes() -> int:
    value = os.environ.get("PILEAD_FMI_MAX_LOG_BYTES")
    if value is None:
        return MAX_LOG_BYTES
    try:
        return max(int(value), 0)
    except ValueError:
        raise InputError(f"PILEAD_FMI_MAX_LOG_BYTES={value!r} is not a number of bytes") from None


def read_session(path: str | Path, *, warn: bool = True,
                 max_bytes: int | None = None) -> SessionLog:
    """Read a session log back: metadata, experiments with their traces (bit-identical to
    what was recorded), decisions and the result attachment.

    A file without footer (a session killed mid-way) is scanned as far as it goes; every
    experiment whose experiment message was reached is kept, and ``truncated`` and
    ``warning`` say so (``warn`` also issues a Python warning). A damaged file is refused in
    one line naming where: a chunk whose CRC fails, a chunk that claims more than
    MAX_CHUNK_BYTES or decompresses to another size than it claims, more than ``max_bytes``
    in all, or metadata and messages that break the log's schema (:mod:`pilead_fmi.schema`).
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"session log {p} not found: check the path")
    if p.is_dir():
        raise InputError(f"{p} is a folder: give its session.mcap")
    if not p.is_file():
        raise InputError(f"{p} is not a regular file (a FIFO or a device): give a session.mcap")
    scan = _Scan(p, max_bytes if max_bytes is not None else max_log_bytes())
    truncated = None
    with open(p, "rb") as f:
        if f.read(8) != MAGIC:
            raise InputError(f"{p.name} is not an MCAP file (no MCAP magic at its start): give a "
                             "session.mcap written by `pilead-fmi tune`")
        try:
            for op, body in _records(f, p.stat().st_size):
                scan.position = f.tell() - len(body) - 9
                scan.record(op, ReadDataStream(io.BytesIO(body)), len(body))
        except _Truncated as exc:
            truncated = str(exc)
        except InputError:
            raise
        except Exception as exc:  # a record that does not parse: the file is damaged
            raise InputError(f"{p.name} is damaged near byte {f.tell()}: {exc}") from None
    if not any(c.topic == EXPERIMENT_TOPIC for c in scan.channels.values()):
        if truncated:
            raise InputError(f"{p.name} is cut off before its first experiment: "
                             "nothing to read")
        raise InputError(f"{p.name} has no {EXPERIMENT_TOPIC} topic: it is not a pilead-fmi "
                         "session log (see docs/mcap-schema.md)")
    problems = schema.check(scan.metadata, _metadata_schema()) + \
        schema.missing(scan.metadata.get("setup"), ("name",), "setup")
    if problems:
        raise InputError(f"{p.name}: its {METADATA_NAME} metadata breaks the log's schema: "
                         f"{problems[0]} (see docs/mcap-schema.md)")
    sl = _session_log(scan, truncated is not None)
    if truncated:
        sl.warning = (f"{p.name} is truncated ({truncated}; the session was killed or is still "
                      f"running): {len(sl.experiments)} completed experiment(s) recovered")
        if not sl.experiments:
            raise InputError(f"{p.name} is truncated before its first experiment was "
                             "completed: nothing to read")
        if warn:
            warnings.warn(sl.warning, TruncatedLogWarning, stacklevel=2)
    return sl


def _metadata_schema() -> dict[str, Any]:
    """The metadata's schema, with the settings and the plant as the code declares them."""
    from ..tuning import TuningSettings
    from ..wiring import PlantSpec

    return {**schema.LOG_METADATA, "settings": schema.schema_of(TuningSettings),
            "plant": schema.schema_of(PlantSpec)}


class TruncatedLogWarning(UserWarning):
    """A session log ends without its footer; the completed experiments were recovered."""


# -- the linear pass ----------------------------------------------------------------------------


class _Truncated(Exception):
    """The file ends inside a record or without its footer."""


def _records(f: BinaryIO, size: int) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of each top-level record after the magic, up to the footer; raises
    _Truncated where the file ends early. Message index bodies are skipped unread (the
    linear scan does not need them, and parsing them costs a microsecond a tick)."""
    while True:
        head = f.read(9)
        if len(head) < 9:
            raise _Truncated("the file ends without its footer")
        op, length = struct.unpack("<BQ", head)
        if f.tell() + length > size:
            raise _Truncated("the file ends inside a record")
        if op == Opcode.MESSAGE_INDEX:
            f.seek(length, io.SEEK_CUR)
            continue
        body = f.read(length)
        yield op, body
        if op == Opcode.FOOTER:
            if f.read(8) != MAGIC:
                raise _Truncated("the file ends inside its closing magic")
            return


_IN_CHUNK = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)
"""The records the MCAP spec lets a chunk hold; anything else inside one is passed over."""


class _Scan:
    """What a linear pass over a session file collects."""

    def __init__(self, path: Path, max_bytes: int = MAX_LOG_BYTES):
        self.path = path
        self.position = 0  # of the record being read, for the errors
        self.max_bytes = max_bytes
        self.decompressed = 0
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, Any] = {}
        self.attachments: dict[str, bytes] = {}
        self.committed: list[dict[str, Any]] = []
        self.logs: list[dict[str, Any]] = []
        # The tick topics (/ticks and /derived): their payload types and record types, and
        # their payload rows not yet claimed by an experiment message, in file order.
        self.payloads: dict[int, np.dtype] = {}
        self.record_types: dict[int, np.dtype] = {}
        self.tick_parts: dict[int, list[np.ndarray]] = {}
        self.traces: dict[int, dict[str, np.ndarray]] = {}
        self.tick_channel: int | None = None

    def channel(self, ch: Channel) -> None:
        self.channels[ch.id] = ch
        schema = self.schemas.get(ch.schema_id)
        if ch.topic in (TICK_TOPIC, DERIVED_TOPIC) and schema is not None and \
                schema.encoding == "ros1msg":
            if ch.topic == TICK_TOPIC:
                self.tick_channel = ch.id
            payload = parse_ros1_schema(schema.data.decode())
            for f in INDEX_FIELDS:
                if f not in payload.names:
                    raise InputError(f"{self.path.name}: the {ch.topic} schema lacks the "
                                     f"field {f!r} (see docs/mcap-schema.md)")
            self.payloads[ch.id] = payload
            self.record_types[ch.id] = record_type(payload)
            self.tick_parts.setdefault(ch.id, [])

    def message(self, cid: int, data: bytes) -> None:
        payload = self.payloads.get(cid)
        if payload is not None:
            if len(data) != payload.itemsize:
                raise InputError(f"{self.path.name}: a tick message has {len(data)} bytes, its "
                                 f"schema {payload.itemsize}")
            self.tick_parts[cid].append(np.frombuffer(data, payload))
            return
        ch = self.channels.get(cid)
        if ch is None or ch.topic not in (EXPERIMENT_TOPIC, LOG_TOPIC):
            return
        try:
            msg = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise InputError(f"{self.path.name}: a {ch.topic} message is not JSON") from None
        if ch.topic == LOG_TOPIC:
            if isinstance(msg, dict):  # a note of another shape is passed over
                self.logs.append(msg)
            return
        problems = schema.missing(msg, schema.EXPERIMENT_REQUIRED) + \
            schema.check(msg, schema.EXPERIMENT_MESSAGE)
        if problems:
            raise InputError(f"{self.path.name}: an {EXPERIMENT_TOPIC} message breaks the "
                             f"log's schema at byte {self.position}: {problems[0]} (see "
                             "docs/mcap-schema.md)")
        self._claim(msg["index"])
        self.committed.append(msg)

    def record(self, op: int, s: ReadDataStream, length: int) -> None:
        """Take in one record of ``length`` bytes from ``s``: the reader's one dispatch, for
        the records of the file and for those inside its chunks."""
        if op == Opcode.SCHEMA:
            sch = Schema.read(s)
            self.schemas[sch.id] = sch
        elif op == Opcode.CHANNEL:
            self.channel(Channel.read(s))
        elif op == Opcode.MESSAGE:
            m = Message.read(s, length)
            self.message(m.channel_id, m.data)
        elif op == Opcode.CHUNK:
            self.chunk(s)
        elif op == Opcode.METADATA:
            md = Metadata.read(s)
            if md.name == METADATA_NAME:
                self.metadata.update(decode_metadata(md.metadata))
        elif op == Opcode.ATTACHMENT:
            a = Attachment.read(s)
            self.attachments[a.name] = a.data
        else:
            s.read(length)

    def chunk(self, s: ReadDataStream) -> None:
        """A chunk record: a chunk of ticks in one piece, any other its records one by one."""
        s.read8()  # message start time
        s.read8()  # message end time
        size = s.read8()
        crc = s.read4()  # of the uncompressed records; 0: not computed
        compression = s.read_prefixed_string()
        length = s.read8()
        where = f"{self.path.name} is damaged: the chunk at byte {self.position}"
        if size > MAX_CHUNK_BYTES:
            raise InputError(f"{where} claims {size} bytes uncompressed, more than the "
                             f"{MAX_CHUNK_BYTES >> 20} MiB a chunk may hold: refusing it")
        self.decompressed += size
        if self.decompressed > self.max_bytes:
            raise InputError(f"{self.path.name} decompresses to more than {self.max_bytes} "
                             "bytes: refusing it (set PILEAD_FMI_MAX_LOG_BYTES to read a "
                             "larger log)")
        try:
            data = _decompress(compression, s.read(length), size)
        except InputError:
            raise
        except Exception as exc:  # the codec's own error: the compressed bytes are broken
            raise InputError(f"{where} does not decompress ({exc})") from None
        if len(data) != size:
            raise InputError(f"{where} decompresses to {len(data)} bytes, not the {size} it "
                             "claims")
        if crc and zlib.crc32(data) != crc:
            raise InputError(f"{where} fails its CRC check: the file was altered or "
                             "corrupted; refusing it")
        # The fast path: a chunk of the ticks of one topic, named by its first record's channel.
        cid = struct.unpack_from("<H", data, 9)[0] if len(data) >= 11 else None
        rt = self.record_types.get(cid) if cid is not None else None
        if rt is not None and len(data) % rt.itemsize == 0:
            rows = np.frombuffer(data, rt)
            if (rows["op"] == Opcode.MESSAGE).all() and \
                    (rows["length"] == rt.itemsize - 9).all() and \
                    (rows["channel"] == cid).all():
                self.tick_parts[cid].append(rows["payload"])
                return
        # A chunk that is not all ticks: its records one by one, those a chunk may hold.
        s = ReadDataStream(io.BytesIO(data))
        while s.count < len(data):
            op = s.read1()
            length = s.read8()
            if op in _IN_CHUNK:
                self.record(op, s, length)
            else:
                s.read(length)

    def _claim(self, index: int) -> None:
        """Take the ticks of experiment ``index`` out of the pending ones of each tick topic
        (its commit): its /ticks columns, and its /derived ones where the log holds them."""
        cols: dict[str, np.ndarray] = {}
        for cid in sorted(self.tick_parts, key=lambda c: c != self.tick_channel):
            rows = self._take(cid, index)
            if rows is None:
                continue
            if cols and len(rows) != len(cols["tick"]):
                raise InputError(f"{self.path.name} is damaged: experiment {index} has "
                                 f"{len(cols['tick'])} ticks on {TICK_TOPIC} but {len(rows)} on "
                                 f"{self.channels[cid].topic}")
            for name in rows.dtype.names:
                cols.setdefault(name, np.ascontiguousarray(rows[name]))
        if cols:
            self.traces[index] = cols

    def _take(self, cid: int, index: int) -> np.ndarray | None:
        """The rows of experiment ``index`` on tick channel ``cid``, in tick order."""
        parts = self.tick_parts[cid]
        if not parts:
            return None
        rows = np.concatenate(parts) if len(parts) > 1 else parts[0]
        mine = rows["experiment"] == index
        if mine.all():
            self.tick_parts[cid] = []
        else:
            rest = rows[~mine]
            self.tick_parts[cid] = [rest] if len(rest) else []
            rows = rows[mine]
        if not len(rows):
            return None
        ticks = rows["tick"]
        if len(ticks) > 1 and not (np.diff(ticks.astype(np.int64)) > 0).all():
            rows = rows[np.argsort(ticks, kind="stable")]
        return rows


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """Decompress into at most ``size`` bytes: a chunk never allocates more than it claims."""
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size)
    if compression == "":
        return data
    raise InputError(f"unsupported chunk compression {compression!r}: use zstd, lz4 or none")


def _session_log(scan: _Scan, truncated: bool) -> SessionLog:
    fields, payload_names = _payload_fields(scan)
    stored = [fields.get(n, n) for n in payload_names]
    if any(isinstance(m.get("derived"), list) and m["derived"] for m in scan.committed):
        stored += [c for c in CHANNELS if c not in stored]  # rebuilt from the experiment
    experiments = [_recorded(scan, msg, fields, payload_names) for msg in scan.committed]
    levels = {v: k for k, v in LOG_LEVELS.items()}
    notes = [(levels.get(m.get("level"), logging.NOTSET), str(m.get("message", "")))
             for m in scan.logs if isinstance(m, dict)]
    return SessionLog(scan.path, scan.metadata, experiments, notes, _attached_result(scan),
                      truncated, _ordered(stored))


def _payload_fields(scan: _Scan) -> tuple[dict[str, str], list[str]]:
    """The payload's column names (the tick channel's first) and the trace channel each
    stands for, from the channels' ``fields`` metadata."""
    fields: dict[str, str] = {}
    payload_names: list[str] = []
    for cid in sorted(scan.payloads, key=lambda c: c != scan.tick_channel):
        try:
            mapping = json.loads(scan.channels[cid].metadata.get("fields", "{}"))
        except json.JSONDecodeError:
            mapping = {}
        for n in scan.payloads[cid].names:
            if n not in INDEX_FIELDS and n not in payload_names:
                payload_names.append(n)
                fields.setdefault(n, mapping.get(n, n) if isinstance(mapping, dict) else n)
    return fields, payload_names


def _recorded(scan: _Scan, msg: dict[str, Any], fields: dict[str, str],
              payload_names: list[str]) -> RecordedExperiment:
    """One committed experiment: its specification, and its trace where ticks were stored."""
    index = msg["index"]
    exp = None
    if isinstance(msg.get("experiment"), dict):
        try:
            exp = Experiment.from_json(msg["experiment"])
        except (InputError, KeyError, TypeError):
            exp = None
    cols = scan.traces.get(index)
    trace = None if cols is None else _trace(msg, exp, cols, fields, payload_names)
    ticks = msg.get("ticks")
    return RecordedExperiment(
        index=index, experiment=exp, seed=msg.get("seed"), response=msg.get("response"),
        aborted=msg.get("aborted"), ticks=int(ticks) if isinstance(ticks, int) else
        (trace.n if trace is not None else 0), trace=trace, message=msg)


def _trace(msg: dict[str, Any], exp: Experiment | None, cols: dict[str, np.ndarray],
           fields: dict[str, str], payload_names: list[str]) -> Trace:
    dt = float(msg.get("dt") or DT)
    ch = {fields.get(n, n): cols[n] for n in payload_names if n in cols}
    rebuilt = msg.get("derived")
    if isinstance(rebuilt, list) and rebuilt and exp is not None and "y_measured" in ch:
        # What the recorder left out because it follows from the experiment: the loop's own
        # function makes it again, bit for bit (checked when written).
        with np.errstate(invalid="ignore"):  # a NaN or inf y makes a NaN e, as live
            want = derived(exp, dt, ch["y_measured"])
        ch.update({c: want[c] for c in rebuilt if c in want and len(want[c]) ==
                   len(cols["tick"])})
    ch = {c: ch[c] for c in _ordered(list(ch))}
    ch = _complete_channels(ch, cols["tick"], dt)
    return Trace(experiment=exp if exp is not None else _placeholder(ch), dt=dt, channels=ch,
                 aborted=msg.get("aborted"), index=msg["index"], seed=msg.get("seed"),
                 extras=tuple(msg.get("extras") or ()), decided=bool(msg.get("decided")))


def _attached_result(scan: _Scan) -> dict[str, Any] | None:
    if RESULT_ATTACHMENT not in scan.attachments:
        return None
    try:
        return json.loads(scan.attachments[RESULT_ATTACHMENT])
    except json.JSONDecodeError:
        return None


def _ordered(names: list[str]) -> tuple[str, ...]:
    """Trace channels in the loop's order: :data:`CHANNELS`, then the extras as stored."""
    return tuple([c for c in CHANNELS if c in names] + [c for c in names if c not in CHANNELS])


def _complete_channels(ch: dict[str, np.ndarray], tick: np.ndarray,
                       dt: float) -> dict[str, np.ndarray]:
    """A foreign log may leave out channels the loop always records: fill them as the loop
    would (t from the tick index, e = r - y, no disturbance, no contact, y_true unknown)."""
    n = len(tick)
    if all(c in ch for c in CHANNELS):
        return ch
    out = dict(ch)
    out.setdefault("t", tick.astype(np.float64) * dt)
    out.setdefault("r", np.full(n, np.nan))
    out.setdefault("y_measured", np.full(n, np.nan))
    out.setdefault("u", np.full(n, np.nan))
    out.setdefault("y_true", np.full(n, np.nan))
    out.setdefault("e", out["r"] - out["y_measured"])
    out.setdefault("d", np.zeros(n))
    out.setdefault("contact", np.zeros(n))
    order = [c for c in CHANNELS] + [c for c in out if c not in CHANNELS]
    return {c: out[c] for c in order}


def _placeholder(ch: Mapping[str, np.ndarray]) -> Experiment:
    """An experiment for a trace whose message holds no specification (a foreign log)."""
    from ..control import Controller

    n = len(ch["t"])
    return Experiment(Controller.p(1.0), 0.0, max(n, 2) * DT, step_time=0.0)
