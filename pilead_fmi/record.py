"""The session log: every tick of every experiment, the experiments and the decisions, in MCAP.

One file per session (``logs/<session>/session.mcap``); docs/mcap-schema.md documents it:

- ``/ticks``: one ``ros1`` message per 1e-4 s tick (schema ``pilead_fmi/Tick``, flat fields:
  the experiment and tick indices as ``uint32``, every channel of the trace as ``float64``),
  so that Foxglove decodes it natively and float64 stays bit-exact, NaN and inf included.
- ``/experiments``: one JSON message per experiment, written after its ticks: its commit mark.
- ``/log``: the procedure's decisions as ``foxglove.Log`` JSON messages.
- a metadata record ``pilead-fmi`` (how the session was made), and ``result.json`` attached
  when the session ends.

Time base: ``log_time`` counts ns on a session timeline computed from integers only. Experiment
i starts at ``start_ns`` (a whole second, at least GAP_NS after whatever came before) and tick k
lies at ``start_ns + k * TICK_NS``; decisions lie between experiments, NOTE_SPACING_NS apart.

Why we write the tick chunks ourselves: mcap's Python ``Writer.add_message`` costs 4-5 us a
message, more than the loop's own tick. A tick's MCAP message record (opcode, length, channel,
sequence, log and publish time, then the ros1 payload) has a fixed size, so a whole chunk of
records is one structured numpy array, filled column by column and compressed in one piece.
Every other record is serialised by mcap's own record classes. The encoding runs in a
background thread, beside the next experiment's compiled loop (which does not hold the GIL).

Crash safety: after each experiment its tick chunks, then its experiment message, then a flush
to the operating system (no fsync: a flush survives kill -9; only a power cut or a kernel crash
needs fsync, and it costs milliseconds an experiment). A file without footer (a killed session)
is read by a linear scan that keeps every experiment whose experiment message it reached.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import io
import json
import keyword
import logging
import math
import queue
import re
import struct
import threading
import time
import warnings
import zlib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from . import __version__
from .errors import CannotFinish, InputError
from .loop import CHANNELS, Envelope, Experiment, Trace
from .plant import DT
from .session import PlantSetup, Run

log = logging.getLogger(__name__)

TICK_TOPIC = "/ticks"
EXPERIMENT_TOPIC = "/experiments"
LOG_TOPIC = "/log"
TICK_SCHEMA = "pilead_fmi/Tick"
EXPERIMENT_SCHEMA = "pilead_fmi.Experiment"
LOG_SCHEMA = "foxglove.Log"
METADATA_NAME = "pilead-fmi"
RESULT_ATTACHMENT = "result.json"
FORMAT_VERSION = 1
"""Version of our schema (docs/mcap-schema.md); in the metadata as ``format_version``."""

TICK_NS = 100_000
"""ns per tick on the timeline: the loop's 1e-4 s, as an integer so that no float t rounds."""
GAP_NS = 1_000_000_000
"""At least this much timeline between experiments, so that plots show them apart."""
NOTE_SPACING_NS = 1_000_000
"""Decisions made between two experiments lie this far apart on the timeline."""
CHUNK_BYTES = 4 << 20
"""Uncompressed size of a tick chunk: large enough that the per-chunk cost vanishes, small
enough that a viewer decompresses a chunk in a few ms."""
COMPRESSIONS = ("zstd", "lz4", "none")
ZSTD_LEVEL = 1
"""zstd level of the tick chunks. Measured on the default tune's 1.43 M ticks: level 1 makes a
94 MB file from 205 MB of records in 0.51 us a tick, level 3 an 89 MB one in 0.78 us."""

INDEX_FIELDS = ("experiment", "tick")
"""The integer fields of a tick: the experiment's index in the session, the tick's index."""
UNITS = {"t": "s", "r": "m", "y_measured": "m", "y_true": "m", "u": "V", "e": "m", "d": "N",
         "contact": "1"}
DESCRIPTIONS = {
    "t": "time since the experiment's start (tick x 1e-4 s)",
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
_MESSAGE_HEADER = [("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                   ("log_time", "<u8"), ("publish_time", "<u8")]
_MESSAGE_HEADER_SIZE = 31
_MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))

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
            "filter_order, filter_hz [Hz], u_min, u_max [V]}, x_ref, x0 [m], duration, "
            "step_time [s], u_ff [V], disturbance {start, hold, ramp [s], amplitude [N]} or "
            "null, step")},
        "seed": {"type": ["integer", "null"], "description": "noise seed of the run"},
        "dt": {"type": "number", "description": "tick, s"},
        "ticks": {"type": "integer", "description": "ticks the run recorded"},
        "start_ns": {"type": "integer", "description": "log_time of its tick 0, ns"},
        "aborted": {"type": ["string", "null"], "description": "why the envelope stopped it"},
        "verdict": {"type": "string", "description": "what the analysis read"},
        "metrics": {"type": "object", "description": "overshoot [%], times [s], errors [m], u"},
        "response": {"type": "object", "description": "the full reading (non-finite: null)"},
        "extras": {"type": "array", "items": {"type": "string"},
                   "description": "the plant's recorded extra outputs"},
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


def tick_schema_text(channels: Sequence[str]) -> str:
    """The ros1msg definition of a tick with these channels (comments carry the units)."""
    lines = ["# pilead-fmi: one 1e-4 s tick of the closed loop (SI units; docs/mcap-schema.md)",
             "uint32 experiment  # index of the experiment in the session",
             "uint32 tick  # index of the tick in the experiment"]
    for f, name in zip(field_names(channels), channels, strict=True):
        what = DESCRIPTIONS.get(name, f"FMU output {name!r}")
        unit = UNITS.get(name)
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


# -- a small MCAP writer -------------------------------------------------------------------------


class _McapFile:
    """Writes an MCAP file record by record; tick chunks arrive as ready-made record arrays.

    It keeps what the summary needs (chunk, attachment and metadata indexes, statistics) and
    writes the summary and footer on ``finish``.
    """

    def __init__(self, path: Path, compression: str):
        if compression not in COMPRESSIONS:
            raise InputError(f"unknown compression {compression!r}: use one of "
                             f"{', '.join(COMPRESSIONS)}")
        self.compression = compression
        self._compress = _compressor(compression)
        self._f: BinaryIO = open(path, "wb", buffering=1 << 20)  # noqa: SIM115 (closed in finish)
        self._pos = 0
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._message_count = 0
        self._start: int | None = None
        self._end = 0
        self._write(_MAGIC)
        self._record(Header(profile="", library=f"pilead-fmi/{__version__}"))

    def _write(self, data: Any) -> None:
        self._f.write(data)
        self._pos += memoryview(data).nbytes

    def _record(self, record: Any) -> int:
        """Write one record; returns its length in bytes."""
        b = RecordBuilder()
        record.write(b)
        data = b.end()
        self._write(data)
        return len(data)

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self.schemas) + 1
        self.schemas[sid] = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._record(self.schemas[sid])
        return sid

    def channel(self, topic: str, encoding: str, schema_id: int,
                metadata: Mapping[str, str] | None = None) -> int:
        cid = len(self.channels) + 1
        self.channels[cid] = Channel(id=cid, topic=topic, message_encoding=encoding,
                                     metadata=dict(metadata or {}), schema_id=schema_id)
        self._record(self.channels[cid])
        return cid

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        offset = self._pos
        length = self._record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        offset = self._pos
        create = time.time_ns()
        length = self._record(Attachment(create_time=create, log_time=log_time, name=name,
                                         media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=offset, length=length, log_time=log_time, create_time=create,
            data_size=len(data), name=name, media_type=media_type))

    def chunk(self, records: Any, start: int, end: int,
              indexes: Sequence[tuple[int, int, Any]]) -> None:
        """Write a chunk of message ``records`` (a buffer of whole Message records), then its
        message indexes: (channel id, message count, the index's (log_time, offset) pairs as a
        buffer of little-endian uint64)."""
        raw = memoryview(records).cast("B")
        data = self._compress(raw)
        name = b"" if self.compression == "none" else self.compression.encode()
        body = 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(data)
        chunk_start = self._pos
        self._write(struct.pack("<BQQQQI", Opcode.CHUNK, body, start, end, raw.nbytes,
                                zlib.crc32(raw)))
        self._write(struct.pack("<I", len(name)) + name + struct.pack("<Q", len(data)))
        self._write(data)
        chunk_length = self._pos - chunk_start
        offsets = {}
        index_start = self._pos
        for cid, count, pairs in indexes:
            pairs = memoryview(pairs).cast("B")
            offsets[cid] = self._pos
            self._write(struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + pairs.nbytes, cid,
                                    pairs.nbytes))
            self._write(pairs)
            self._counts[cid] = self._counts.get(cid, 0) + count
            self._message_count += count
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=self._pos - index_start,
            compression=self.compression if self.compression != "none" else "",
            compressed_size=len(data), uncompressed_size=raw.nbytes))
        self._start = start if self._start is None else min(self._start, start)
        self._end = max(self._end, end)

    def messages(self, messages: Sequence[tuple[int, int, bytes]]) -> None:
        """A chunk of a few messages (channel id, log time, data), e.g. JSON ones."""
        b = RecordBuilder()
        index: dict[int, list[tuple[int, int]]] = {}
        for cid, t, data in messages:
            index.setdefault(cid, []).append((t, b.count))
            seq = self._counts.get(cid, 0) + len(index[cid]) - 1
            Message(channel_id=cid, log_time=t, data=data, publish_time=t,
                    sequence=seq & 0xFFFFFFFF).write(b)
        records = b.end()
        pairs = [(cid, len(v), np.array(v, dtype="<u8").tobytes()) for cid, v in index.items()]
        times = [t for _, t, _ in messages]
        self.chunk(records, min(times), max(times), pairs)

    def flush(self) -> None:
        self._f.flush()

    def finish(self) -> None:
        """DataEnd, the summary (schemas, channels, statistics, indexes, offsets), footer."""
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        b = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: Sequence[Any]) -> None:
            start = b.count
            for r in records:
                r.write(b)
            if records:
                offsets.append(SummaryOffset(group_opcode=opcode,
                                             group_start=summary_start + start,
                                             group_length=b.count - start))

        group(Opcode.SCHEMA, list(self.schemas.values()))
        group(Opcode.CHANNEL, list(self.channels.values()))
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=len(self._attachment_indexes), channel_count=len(self.channels),
            channel_message_counts=dict(self._counts), chunk_count=len(self._chunk_indexes),
            message_count=self._message_count, message_end_time=self._end,
            message_start_time=self._start or 0, metadata_count=len(self._metadata_indexes),
            schema_count=len(self.schemas))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start),
                         crc)
        self._write(summary)
        self._record(Footer(summary_start=summary_start, summary_offset_start=offset_start,
                            summary_crc=crc))
        self._write(_MAGIC)
        self.close()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._f.close()


def _compressor(name: str) -> Any:
    if name == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    return bytes


def _metadata_strings(meta: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata holds strings: strings stay, anything else is JSON, and ``json_keys``
    names the JSON-encoded keys so that a reader decodes exactly those."""
    from .schema import clean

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


def _decode_metadata(data: Mapping[str, str]) -> dict[str, Any]:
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


# -- the recorder --------------------------------------------------------------------------------


class SessionRecorder:
    """Records a session to MCAP: ``experiment(run)`` after each run, ``note`` for decisions,
    ``close(result)`` at the end (the result JSON becomes an attachment).

    Parameters
    ----------
    path : the file to write (``logs/<session>/session.mcap``).
    level : ``full`` (every tick) or ``summary`` (experiment messages and decisions only).
    metadata : how the session was made (JSON-able; :func:`pilead_fmi.api.metadata`).
    compression : chunk compression, ``zstd`` (default), ``lz4`` or ``none``.
    background : encode and write in a background thread (default); False writes at once.
    """

    def __init__(self, path: str | Path, level: str = "full",
                 metadata: Mapping[str, Any] | None = None, *, compression: str = "zstd",
                 chunk_bytes: int = CHUNK_BYTES, background: bool = True):
        if level not in ("full", "summary"):
            raise InputError(f"unknown log level {level!r}: use full or summary")
        self.path = Path(path)
        self.level = level
        self.chunk_bytes = int(chunk_bytes)
        self._file = _McapFile(self.path, compression)
        self._closed = False
        self._error: BaseException | None = None
        meta = {"format_version": FORMAT_VERSION, "timeline": {
            "tick_ns": TICK_NS, "gap_ns": GAP_NS, "note_spacing_ns": NOTE_SPACING_NS},
            "log_level": level, **dict(metadata or {})}
        try:
            self._file.metadata(METADATA_NAME, _metadata_strings(meta))
            sid = self._file.schema(EXPERIMENT_SCHEMA, "jsonschema",
                                    json.dumps(EXPERIMENT_JSON_SCHEMA).encode())
            self._exp_channel = self._file.channel(EXPERIMENT_TOPIC, "json", sid)
            sid = self._file.schema(LOG_SCHEMA, "jsonschema", json.dumps(LOG_JSON_SCHEMA).encode())
            self._log_channel = self._file.channel(LOG_TOPIC, "json", sid)
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._tick_channel: int | None = None
        self._channels: tuple[str, ...] = ()
        self._record_type: np.dtype | None = None
        self._buffer: np.ndarray | None = None
        self._ticks_written = 0
        self._clock = 0  # the latest log_time used on the timeline
        self._note_time = 0  # where the next decision goes
        self.stats = {"encode_s": 0.0, "ticks": 0, "experiments": 0}
        self._queue: queue.SimpleQueue | None = None
        self._thread: threading.Thread | None = None
        if background:
            self._queue = queue.SimpleQueue()
            # A daemon thread, finished by close() or at exit: a forgotten close never hangs
            # the interpreter, and the file still gets its footer.
            self._thread = threading.Thread(target=self._work, name="pilead-fmi-recorder",
                                            daemon=True)
            self._thread.start()
        atexit.register(self._at_exit)

    # -- the Recorder protocol (called by the Session) ------------------------------------------

    def experiment(self, run: Run) -> None:
        """Record one experiment: its ticks (level full), then its experiment message."""
        self._submit(self._write_experiment, run)

    def note(self, message: str, level: int = logging.INFO) -> None:
        """Record a decision or finding of the procedure as a foxglove.Log message."""
        self._submit(self._write_note, message, level)

    def close(self, result: Mapping[str, Any] | None = None) -> None:
        """Attach the result JSON and finish the file (summary and footer). Idempotent."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self._at_exit)
        if self._queue is not None and self._thread is not None:
            self._queue.put((self._finish, (result,)))
            self._queue.put(None)
            try:
                self._thread.join()
            except BaseException:
                # Interrupted again while the log is being finished: let the writer end the
                # file before the interpreter exits (atexit runs before daemon threads stop).
                atexit.register(self._thread.join)
                raise
        else:
            self._run(self._finish, result)
        if self._error is not None:
            raise CannotFinish(f"writing the session log {self.path} failed: "
                               f"{_describe(self._error)}")

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _at_exit(self) -> None:
        try:
            self.close()
        except Exception as exc:  # at exit there is nobody left to raise to
            log.error("%s", exc)

    # -- the worker ------------------------------------------------------------------------------

    def _submit(self, fn: Any, *args: Any) -> None:
        if self._closed:
            raise InputError(f"the session log {self.path} is closed")
        if self._error is not None:
            raise CannotFinish(f"writing the session log {self.path} failed: "
                               f"{_describe(self._error)}")
        if self._queue is not None:
            self._queue.put((fn, args))
        else:
            self._run(fn, *args)

    def _run(self, fn: Any, *args: Any) -> None:
        if self._error is not None:
            return
        try:
            fn(*args)
        except BaseException as exc:  # kept, and raised in the caller's thread
            self._error = exc
            self._file.close()

    def _work(self) -> None:
        assert self._queue is not None
        while True:
            job = self._queue.get()
            if job is None:
                return
            fn, args = job
            self._run(fn, *args)

    def _write_experiment(self, run: Run) -> None:
        t0 = time.perf_counter()
        trace = run.trace
        start = _next_second(max(self._clock, self._note_time - NOTE_SPACING_NS) + GAP_NS)
        n = trace.n
        if self.level == "full" and n:
            self._write_ticks(trace, start)
        end = start + max(n - 1, 0) * TICK_NS
        msg = experiment_message(run, start)
        self._file.messages([(self._exp_channel, start,
                              json.dumps(msg, allow_nan=False).encode())])
        self._file.flush()  # the commit: this experiment survives a kill from here on
        self._clock = end
        self._note_time = end + NOTE_SPACING_NS
        self.stats["encode_s"] += time.perf_counter() - t0
        self.stats["ticks"] += n if self.level == "full" else 0
        self.stats["experiments"] += 1

    def _write_note(self, message: str, level: int) -> None:
        t = self._note_time
        self._note_time += NOTE_SPACING_NS
        self._clock = max(self._clock, t)
        sec, nsec = divmod(t, 1_000_000_000)
        data = {"timestamp": {"sec": sec, "nsec": nsec}, "level": LOG_LEVELS.get(level, 0),
                "message": message, "name": "pilead-fmi", "file": "", "line": 0}
        self._file.messages([(self._log_channel, t, json.dumps(data).encode())])
        self._file.flush()

    def _finish(self, result: Mapping[str, Any] | None) -> None:
        if result is not None:
            data = json.dumps(result, indent=2, allow_nan=False).encode() + b"\n"
            self._file.attachment(RESULT_ATTACHMENT, "application/json", data,
                                  max(self._clock, self._note_time))
        self._file.finish()

    def _tick_layout(self, trace: Trace) -> None:
        """The tick schema and channel, from the first recorded trace's channels."""
        self._channels = tuple(trace.channels)
        text = tick_schema_text(self._channels)
        payload = parse_ros1_schema(text)
        self._record_type = np.dtype(_MESSAGE_HEADER + [("payload", payload)])
        sid = self._file.schema(TICK_SCHEMA, "ros1msg", text.encode())
        fields = dict(zip(field_names(self._channels), self._channels, strict=True))
        self._tick_channel = self._file.channel(TICK_TOPIC, "ros1", sid, {
            "fields": json.dumps(fields), "units": json.dumps(UNITS)})
        self._fields = list(fields.items())

    def _write_ticks(self, trace: Trace, start: int) -> None:
        if self._tick_channel is None:
            self._tick_layout(trace)
        assert self._record_type is not None
        if set(trace.channels) - set(self._channels):
            extra = sorted(set(trace.channels) - set(self._channels))
            log.warning("experiment %d has channels %s that the first did not have; they are "
                        "not recorded", trace.index, ", ".join(extra))
        n = trace.n
        size = self._record_type.itemsize
        if self._buffer is None or len(self._buffer) < n:
            # One buffer for all experiments; the constant header fields are set once.
            self._buffer = np.empty(max(n, 1 << 16), self._record_type)
            self._buffer["op"] = Opcode.MESSAGE
            self._buffer["length"] = size - 9
            self._buffer["channel"] = self._tick_channel
        rec = self._buffer[:n]
        k = np.arange(n, dtype=np.uint64)
        times = k * np.uint64(TICK_NS) + np.uint64(start)
        rec["sequence"] = (k + np.uint64(self._ticks_written)) & np.uint64(0xFFFFFFFF)
        rec["log_time"] = times
        rec["publish_time"] = times
        p = rec["payload"]
        p["experiment"] = trace.index
        p["tick"] = k
        for f, name in self._fields:
            col = trace.channels.get(name)
            p[f] = col if col is not None else np.nan
        self._ticks_written += n
        per_chunk = max(self.chunk_bytes // size, 1)
        offsets = np.arange(per_chunk, dtype=np.uint64) * np.uint64(size)
        for i in range(0, n, per_chunk):
            j = min(i + per_chunk, n)
            pairs = np.empty((j - i, 2), dtype="<u8")
            pairs[:, 0] = times[i:j]
            pairs[:, 1] = offsets[:j - i]
            self._file.chunk(rec[i:j].view(np.uint8), int(times[i]), int(times[j - 1]),
                             [(self._tick_channel, j - i, pairs)])


def _next_second(ns: int) -> int:
    return -(-ns // 1_000_000_000) * 1_000_000_000


def _describe(exc: BaseException) -> str:
    if isinstance(exc, OSError):
        return f"{exc.strerror or exc}"
    return str(exc) or type(exc).__name__


def experiment_message(run: Run, start_ns: int) -> dict[str, Any]:
    """The JSON of an experiment's message on ``/experiments`` (non-finite numbers: null)."""
    from .schema import clean

    trace, response = run.trace, run.response
    return clean({
        "index": trace.index, "step": run.experiment.step,
        "experiment": run.experiment.to_json(), "seed": trace.seed, "dt": trace.dt,
        "ticks": trace.n, "start_ns": start_ns, "aborted": trace.aborted,
        "verdict": response.verdict, "metrics": response.metrics(),
        "response": response.to_json(), "extras": list(trace.extras),
    })


# -- the reader ----------------------------------------------------------------------------------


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
    env = dict(d.get("envelope") or {})
    inf = math.inf
    envelope = Envelope(
        y_min=-inf if env.get("y_min") is None else float(env["y_min"]),
        y_max=inf if env.get("y_max") is None else float(env["y_max"]),
        u_abs_max=inf if env.get("u_abs_max") is None else float(env["u_abs_max"]),
        stop_on_contact=bool(env.get("stop_on_contact", True)))
    u_range = d.get("u_range")
    return PlantSetup(name=d["name"], x0=d.get("x0", 0.0), u_ff=d.get("u_ff", 0.0),
                      u_range=tuple(u_range) if u_range is not None else None,
                      envelope=envelope, weight=d.get("weight"), kp0=d.get("kp0"),
                      info=dict(d.get("info") or {}))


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
            if f.read(8) != _MAGIC:
                raise _Truncated("the file ends inside its closing magic")
            return


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    if compression == "":
        return data
    raise InputError(f"unsupported chunk compression {compression!r}: use zstd, lz4 or none")


class _Scan:
    """What a linear pass over a session file collects."""

    def __init__(self, path: Path):
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, Any] = {}
        self.attachments: dict[str, bytes] = {}
        self.committed: list[dict[str, Any]] = []
        self.logs: list[dict[str, Any]] = []
        self.tick_parts: list[np.ndarray] = []  # payload rows, in file order
        self.traces: dict[int, dict[str, np.ndarray]] = {}
        self.tick_channel: int | None = None
        self.payload: np.dtype | None = None
        self.record_type: np.dtype | None = None

    def channel(self, ch: Channel) -> None:
        self.channels[ch.id] = ch
        schema = self.schemas.get(ch.schema_id)
        if ch.topic == TICK_TOPIC and schema is not None and schema.encoding == "ros1msg":
            self.tick_channel = ch.id
            self.payload = parse_ros1_schema(schema.data.decode())
            for f in INDEX_FIELDS:
                if f not in self.payload.names:
                    raise InputError(f"{self.path.name}: the {TICK_TOPIC} schema lacks the "
                                     f"field {f!r} (see docs/mcap-schema.md)")
            self.record_type = np.dtype(_MESSAGE_HEADER + [("payload", self.payload)])

    def message(self, cid: int, data: bytes) -> None:
        if cid == self.tick_channel:
            assert self.payload is not None
            if len(data) != self.payload.itemsize:
                raise InputError(f"{self.path.name}: a tick message has {len(data)} bytes, its "
                                 f"schema {self.payload.itemsize}")
            self.tick_parts.append(np.frombuffer(data, self.payload))
            return
        ch = self.channels.get(cid)
        if ch is None or ch.topic not in (EXPERIMENT_TOPIC, LOG_TOPIC):
            return
        try:
            msg = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise InputError(f"{self.path.name}: a {ch.topic} message is not JSON") from None
        if ch.topic == LOG_TOPIC:
            self.logs.append(msg)
            return
        if not isinstance(msg, dict) or not isinstance(msg.get("index"), int):
            raise InputError(f"{self.path.name}: an {EXPERIMENT_TOPIC} message has no integer "
                             "index (see docs/mcap-schema.md)")
        self._claim(msg["index"])
        self.committed.append(msg)

    def chunk(self, body: bytes) -> None:
        s = ReadDataStream(io.BytesIO(body))
        s.read8()  # message start time
        s.read8()  # message end time
        size = s.read8()
        s.read4()  # crc of the uncompressed records
        compression = s.read_prefixed_string()
        length = s.read8()
        data = _decompress(compression, s.read(length), size)
        rt = self.record_type
        if rt is not None and len(data) % rt.itemsize == 0 and data:
            rows = np.frombuffer(data, rt)
            if (rows["op"] == Opcode.MESSAGE).all() and \
                    (rows["length"] == rt.itemsize - 9).all() and \
                    (rows["channel"] == self.tick_channel).all():
                self.tick_parts.append(rows["payload"])  # the fast path: a chunk of ticks
                return
        self._records(data)

    def _records(self, data: bytes) -> None:
        """The records of a chunk one by one (a chunk that is not all ticks)."""
        s = ReadDataStream(io.BytesIO(data))
        while s.count < len(data):
            op = s.read1()
            length = s.read8()
            if op == Opcode.MESSAGE:
                m = Message.read(s, length)
                self.message(m.channel_id, m.data)
            elif op == Opcode.SCHEMA:
                sch = Schema.read(s)
                self.schemas[sch.id] = sch
            elif op == Opcode.CHANNEL:
                self.channel(Channel.read(s))
            else:
                s.read(length)

    def _claim(self, index: int) -> None:
        """Take the ticks of experiment ``index`` out of the pending ones (its commit)."""
        if not self.tick_parts:
            return
        rows = np.concatenate(self.tick_parts) if len(self.tick_parts) > 1 else \
            self.tick_parts[0]
        mine = rows["experiment"] == index
        if mine.all():
            self.tick_parts = []
        else:
            rest = rows[~mine]
            self.tick_parts = [rest] if len(rest) else []
            rows = rows[mine]
        if not len(rows):
            return
        ticks = rows["tick"]
        if len(ticks) > 1 and not (np.diff(ticks.astype(np.int64)) > 0).all():
            rows = rows[np.argsort(ticks, kind="stable")]
        self.traces[index] = {name: np.ascontiguousarray(rows[name])
                              for name in rows.dtype.names}


def read_session(path: str | Path, *, warn: bool = True) -> SessionLog:
    """Read a session log back: metadata, experiments with their traces (bit-identical to
    what was recorded), decisions and the result attachment.

    A file without footer (a session killed mid-way) is scanned as far as it goes; every
    experiment whose experiment message was reached is kept, and ``truncated`` and
    ``warning`` say so (``warn`` also issues a Python warning).
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"session log {p} not found: check the path")
    if p.is_dir():
        raise InputError(f"{p} is a folder: give its session.mcap")
    scan = _Scan(p)
    truncated = None
    with open(p, "rb") as f:
        if f.read(8) != _MAGIC:
            raise InputError(f"{p.name} is not an MCAP file (no MCAP magic at its start): give a "
                             "session.mcap written by `pilead-fmi tune`")
        try:
            for op, body in _records(f, p.stat().st_size):
                _dispatch(scan, op, body)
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


class TruncatedLogWarning(UserWarning):
    """A session log ends without its footer; the completed experiments were recovered."""


def _dispatch(scan: _Scan, op: int, body: bytes) -> None:
    s = ReadDataStream(io.BytesIO(body))
    if op == Opcode.SCHEMA:
        sch = Schema.read(s)
        scan.schemas[sch.id] = sch
    elif op == Opcode.CHANNEL:
        scan.channel(Channel.read(s))
    elif op == Opcode.CHUNK:
        scan.chunk(body)
    elif op == Opcode.MESSAGE:
        m = Message.read(s, len(body))
        scan.message(m.channel_id, m.data)
    elif op == Opcode.METADATA:
        md = Metadata.read(s)
        if md.name == METADATA_NAME:
            scan.metadata.update(_decode_metadata(md.metadata))
    elif op == Opcode.ATTACHMENT:
        a = Attachment.read(s)
        scan.attachments[a.name] = a.data


def _session_log(scan: _Scan, truncated: bool) -> SessionLog:
    fields: dict[str, str] = {}
    if scan.tick_channel is not None:
        try:
            fields = json.loads(scan.channels[scan.tick_channel].metadata.get("fields", "{}"))
        except json.JSONDecodeError:
            fields = {}
    payload_names = [n for n in (scan.payload.names if scan.payload is not None else ())
                     if n not in INDEX_FIELDS]
    channel_names = tuple(fields.get(n, n) for n in payload_names)
    experiments = []
    for msg in scan.committed:
        index = msg["index"]
        exp = None
        if isinstance(msg.get("experiment"), dict):
            try:
                exp = Experiment.from_json(msg["experiment"])
            except (InputError, KeyError, TypeError):
                exp = None
        trace = None
        cols = scan.traces.get(index)
        if cols is not None:
            dt = float(msg.get("dt") or DT)
            ch = {fields.get(n, n): cols[n] for n in payload_names}
            ch = _complete_channels(ch, cols["tick"], dt)
            trace = Trace(experiment=exp if exp is not None else _placeholder(ch), dt=dt,
                          channels=ch, aborted=msg.get("aborted"), index=index,
                          seed=msg.get("seed"), extras=tuple(msg.get("extras") or ()))
        ticks = msg.get("ticks")
        experiments.append(RecordedExperiment(
            index=index, experiment=exp, seed=msg.get("seed"), response=msg.get("response"),
            aborted=msg.get("aborted"), ticks=int(ticks) if isinstance(ticks, int) else
            (trace.n if trace is not None else 0), trace=trace, message=msg))
    levels = {v: k for k, v in LOG_LEVELS.items()}
    notes = [(levels.get(m.get("level"), logging.NOTSET), str(m.get("message", "")))
             for m in scan.logs if isinstance(m, dict)]
    result = None
    if RESULT_ATTACHMENT in scan.attachments:
        try:
            result = json.loads(scan.attachments[RESULT_ATTACHMENT])
        except json.JSONDecodeError:
            result = None
    return SessionLog(scan.path, scan.metadata, experiments, notes, result, truncated,
                      channel_names)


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
    from .control import Controller

    n = len(ch["t"])
    return Experiment(Controller.p(1.0), 0.0, max(n, 2) * DT, step_time=0.0)
