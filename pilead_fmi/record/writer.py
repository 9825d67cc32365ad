"""A small MCAP writer: tick chunks arrive as ready-made record arrays.

Why we write the tick chunks ourselves: mcap's Python ``Writer.add_message`` costs 4-5 us a
message, more than the loop's own tick. A tick's MCAP message record (opcode, length, channel,
sequence, log and publish time, then the ros1 payload) has a fixed size, so a whole chunk of
records is one structured numpy array, filled column by column and compressed in one piece.
Every other record is serialised by mcap's own record classes.
"""

from __future__ import annotations

import contextlib
import struct
import time
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import RecordBuilder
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

from .. import __version__
from ..errors import InputError
from .layout import MAGIC

CHUNK_BYTES = 4 << 20
"""Uncompressed size of a tick chunk: large enough that the per-chunk cost vanishes, small
enough that a viewer decompresses a chunk in a few ms."""
COMPRESSIONS = ("zstd", "lz4", "none")
ZSTD_LEVEL = 1
"""zstd level of the tick chunks. Measured on the default tune's 1.43 M ticks: level 1 makes a
94 MB file from 205 MB of records in 0.51 us a tick, level 3 an 89 MB one in 0.78 us."""


class McapFile:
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
        self._write(MAGIC)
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

    def messages(self, messages: Sequence[tuple[int, int, bytes] | tuple[int, int, bytes, int]]
                 ) -> None:
        """A chunk of a few messages (channel id, log time, data[, publish time: the log
        time where not given]), e.g. JSON ones."""
        b = RecordBuilder()
        index: dict[int, list[tuple[int, int]]] = {}
        for cid, t, data, *published in messages:
            index.setdefault(cid, []).append((t, b.count))
            seq = self._counts.get(cid, 0) + len(index[cid]) - 1
            Message(channel_id=cid, log_time=t, data=data,
                    publish_time=published[0] if published else t,
                    sequence=seq & 0xFFFFFFFF).write(b)
        records = b.end()
        pairs = [(cid, len(v), np.array(v, dtype="<u8").tobytes()) for cid, v in index.items()]
        times = [m[1] for m in messages]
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
        self._write(MAGIC)
        self.close()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._f.close()


def _compressor(name: str) -> Any:
    """The chunk compressor of a name; a codec is imported only when it is chosen."""
    if name == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    return bytes
