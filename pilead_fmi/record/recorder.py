"""The recorder: a session's experiments, decisions and result into one MCAP file.

The encoding runs in a background thread, beside the next experiment's compiled loop (which
does not hold the GIL); an error there is kept and raised in the caller's thread at the next
call. Crash safety: after each experiment its tick chunks, then its experiment message, then
a flush to the operating system (no fsync: a flush survives kill -9; only a power cut or a
kernel crash needs fsync, and it costs milliseconds an experiment). The reader keeps every
experiment whose experiment message it reaches.
"""

from __future__ import annotations

import atexit
import dataclasses
import json
import logging
import queue
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from mcap.opcode import Opcode

from ..errors import CannotFinish, InputError
from ..loop import CHANNELS, Experiment, Trace, derived
from ..schema import clean
from ..session import Run
from .layout import (
    DERIVED_SCHEMA,
    DERIVED_TITLE,
    DERIVED_TOPIC,
    EXPERIMENT_JSON_SCHEMA,
    EXPERIMENT_SCHEMA,
    EXPERIMENT_TOPIC,
    FORMAT_VERSION,
    GAP_NS,
    LEFT_OUT,
    LOG_JSON_SCHEMA,
    LOG_LEVELS,
    LOG_SCHEMA,
    LOG_TOPIC,
    METADATA_NAME,
    NOTE_SPACING_NS,
    RESULT_ATTACHMENT,
    TICK_NS,
    TICK_SCHEMA,
    TICK_TITLE,
    TICK_TOPIC,
    channel_units,
    field_names,
    metadata_strings,
    parse_ros1_schema,
    record_type,
    tick_ns,
    tick_schema_text,
)
from .writer import CHUNK_BYTES, McapFile

log = logging.getLogger(__name__)

LEVELS = ("full", "viewer", "summary")
"""What a recorder writes: every tick, less the channels that follow from the experiment
(full), every tick with every channel (viewer, for Foxglove), no ticks (summary)."""
DERIVED_CHANNELS = tuple(c for c in CHANNELS if c in LEFT_OUT)
"""The fields of a /derived tick, in the trace's order (t, e)."""


@dataclasses.dataclass
class _Layout:
    """One tick topic as written: its channel, its record type, its (field, channel) pairs,
    and the buffer its records are laid out in."""

    channel: int
    record_type: np.dtype
    fields: list[tuple[str, str]]
    buffer: np.ndarray | None = None
    written: int = 0  # ticks written, for the messages' sequence numbers


class SessionRecorder:
    """Records a session to MCAP: ``experiment(run)`` after each run, ``note`` for decisions,
    ``close(result)`` at the end (the result JSON becomes an attachment).

    Parameters
    ----------
    path : the file to write (``logs/<session>/session.mcap``).
    level : ``full`` (every tick, less t and e, which follow from the experiment),
        ``viewer`` (every tick with t and e too, for a viewer such as Foxglove) or
        ``summary`` (experiment messages and decisions only).
    metadata : how the session was made (JSON-able; :func:`pilead_fmi.api.metadata`).
    compression : chunk compression, ``zstd`` (default), ``lz4`` or ``none``.
    background : encode and write in a background thread (default); False writes at once.
    """

    def __init__(self, path: str | Path, level: str = "full",
                 metadata: Mapping[str, Any] | None = None, *, compression: str = "zstd",
                 chunk_bytes: int = CHUNK_BYTES, background: bool = True):
        if level not in LEVELS:
            raise InputError(f"unknown log level {level!r}: use {', '.join(LEVELS)}")
        self.path = Path(path)
        self.level = level
        self.chunk_bytes = int(chunk_bytes)
        self._file = McapFile(self.path, compression)
        self._closed = False
        self._error: BaseException | None = None
        given = dict(metadata or {})
        # The ticks' units and spacing are the session's plant's (a rad axis, --dt 1e-3).
        setup, plant = given.get("setup"), given.get("plant")
        self._units = channel_units(setup.get("units") if isinstance(setup, dict) else None)
        dt = plant.get("dt") if isinstance(plant, dict) else None
        # log_time on the session's wall clock (a viewer shows the day the session ran);
        # publish_time keeps the experiment timeline the tool computes from integers.
        self._epoch = epoch_ns(given.get("started"))
        meta = {"format_version": FORMAT_VERSION, "timeline": {
            "tick_ns": tick_ns(dt) if isinstance(dt, int | float) and dt > 0 else TICK_NS,
            "gap_ns": GAP_NS, "note_spacing_ns": NOTE_SPACING_NS, "epoch_ns": self._epoch},
            "log_level": level, **given}
        try:
            self._file.metadata(METADATA_NAME, metadata_strings(meta))
            sid = self._file.schema(EXPERIMENT_SCHEMA, "jsonschema",
                                    json.dumps(EXPERIMENT_JSON_SCHEMA).encode())
            self._exp_channel = self._file.channel(EXPERIMENT_TOPIC, "json", sid)
            sid = self._file.schema(LOG_SCHEMA, "jsonschema", json.dumps(LOG_JSON_SCHEMA).encode())
            self._log_channel = self._file.channel(LOG_TOPIC, "json", sid)
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._ticks: _Layout | None = None
        self._derived: _Layout | None = None
        self._channels: tuple[str, ...] = ()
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
            raise self._failure()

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
            raise self._failure()
        if self._queue is not None:
            self._queue.put((fn, args))
        else:
            self._run(fn, *args)

    def _failure(self) -> CannotFinish:
        """What the caller sees of the error the writer kept."""
        exc = self._error
        if isinstance(exc, OSError):
            what = f"{exc.strerror or exc}"
        else:
            what = str(exc) or type(exc).__name__
        return CannotFinish(f"writing the session log {self.path} failed: {what}")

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
        msg = experiment_message(run, start)
        if self.level != "summary" and n:
            # t and e are left out where they follow from the experiment: the reader rebuilds
            # them bit for bit, as checked here on the message it will read.
            rebuilt = self.level == "full" and follows(msg, trace)
            self._write_ticks(trace, start, rebuilt)
            msg["derived"] = list(LEFT_OUT) if rebuilt else []
        end = start + max(n - 1, 0) * tick_ns(trace.dt)
        self._file.messages([(self._exp_channel, self._epoch + start,
                              json.dumps(msg, allow_nan=False).encode(), start)])
        self._file.flush()  # the commit: this experiment survives a kill from here on
        self._clock = end
        self._note_time = end + NOTE_SPACING_NS
        self.stats["encode_s"] += time.perf_counter() - t0
        self.stats["ticks"] += n if self.level != "summary" else 0
        self.stats["experiments"] += 1

    def _write_note(self, message: str, level: int) -> None:
        t = self._note_time
        self._note_time += NOTE_SPACING_NS
        self._clock = max(self._clock, t)
        sec, nsec = divmod(self._epoch + t, 1_000_000_000)
        data = {"timestamp": {"sec": sec, "nsec": nsec}, "level": LOG_LEVELS.get(level, 0),
                "message": message, "name": "pilead-fmi", "file": "", "line": 0}
        self._file.messages([(self._log_channel, self._epoch + t, json.dumps(data).encode(),
                              t)])
        self._file.flush()

    def _finish(self, result: Mapping[str, Any] | None) -> None:
        if result is not None:
            data = json.dumps(result, indent=2, allow_nan=False).encode() + b"\n"
            self._file.attachment(RESULT_ATTACHMENT, "application/json", data,
                                  self._epoch + max(self._clock, self._note_time))
        self._file.finish()

    def _layout(self, topic: str, schema: str, channels: tuple[str, ...],
                title: str) -> _Layout:
        """A tick topic's schema and channel, for these trace channels."""
        text = tick_schema_text(channels, self._units, title)
        rt = record_type(parse_ros1_schema(text))
        sid = self._file.schema(schema, "ros1msg", text.encode())
        fields = dict(zip(field_names(channels), channels, strict=True))
        cid = self._file.channel(topic, "ros1", sid, {
            "fields": json.dumps(fields), "units": json.dumps(self._units)})
        return _Layout(cid, rt, list(fields.items()))

    def _write_ticks(self, trace: Trace, start: int, rebuilt: bool) -> None:
        if self._ticks is None:
            # The session's fields are the first recorded trace's, less what follows from
            # the experiment (a viewer log keeps them: one message a tick for Foxglove).
            self._channels = tuple(c for c in trace.channels
                                   if self.level == "viewer" or c not in LEFT_OUT)
            self._ticks = self._layout(TICK_TOPIC, TICK_SCHEMA, self._channels, TICK_TITLE)
        if set(trace.channels) - set(self._channels) - set(LEFT_OUT):
            extra = sorted(set(trace.channels) - set(self._channels) - set(LEFT_OUT))
            log.warning("experiment %d has channels %s that the first did not have; they are "
                        "not recorded", trace.index, ", ".join(extra))
        n = trace.n
        k = np.arange(n, dtype=np.uint64)
        times = k * np.uint64(tick_ns(trace.dt)) + np.uint64(start)
        logged = times + np.uint64(self._epoch)
        self._write_layout(self._ticks, trace, k, times, logged)
        if not rebuilt and not set(LEFT_OUT) <= set(self._channels):
            if self._derived is None:
                self._derived = self._layout(DERIVED_TOPIC, DERIVED_SCHEMA, DERIVED_CHANNELS,
                                             DERIVED_TITLE)
            self._write_layout(self._derived, trace, k, times, logged)

    def _write_layout(self, layout: _Layout, trace: Trace, k: np.ndarray, times: np.ndarray,
                      logged: np.ndarray) -> None:
        """A trace's ticks on one topic, in chunks of about ``chunk_bytes``."""
        n = trace.n
        size = layout.record_type.itemsize
        if layout.buffer is None or len(layout.buffer) < n:
            # One buffer for all experiments; the constant header fields are set once.
            layout.buffer = np.empty(max(n, 1 << 16), layout.record_type)
            layout.buffer["op"] = Opcode.MESSAGE
            layout.buffer["length"] = size - 9
            layout.buffer["channel"] = layout.channel
        rec = layout.buffer[:n]
        rec["sequence"] = (k + np.uint64(layout.written)) & np.uint64(0xFFFFFFFF)
        rec["log_time"] = logged
        rec["publish_time"] = times
        p = rec["payload"]
        p["experiment"] = trace.index
        p["tick"] = k
        for f, name in layout.fields:
            col = trace.channels.get(name)
            p[f] = col if col is not None else np.nan
        layout.written += n
        per_chunk = max(self.chunk_bytes // size, 1)
        offsets = np.arange(per_chunk, dtype=np.uint64) * np.uint64(size)
        for i in range(0, n, per_chunk):
            j = min(i + per_chunk, n)
            pairs = np.empty((j - i, 2), dtype="<u8")
            pairs[:, 0] = logged[i:j]
            pairs[:, 1] = offsets[:j - i]
            self._file.chunk(rec[i:j].view(np.uint8), int(logged[i]), int(logged[j - 1]),
                             [(layout.channel, j - i, pairs)])


def follows(message: Mapping[str, Any], trace: Trace) -> bool:
    """Whether the trace's t and e (:data:`LEFT_OUT`) are, bit for bit, what the reader
    rebuilds from its experiment message (:func:`pilead_fmi.loop.derived` of the
    specification as the message holds it, after JSON, and of its y_measured): true for
    every run the loop made."""
    try:
        spec = json.loads(json.dumps(message["experiment"], allow_nan=False))
        exp = Experiment.from_json(spec)
        with np.errstate(invalid="ignore"):  # a NaN or inf y makes a NaN e, as in the loop
            want = derived(exp, float(message["dt"]), trace.channels["y_measured"])
    except (InputError, KeyError, TypeError, ValueError):
        return False
    for name in LEFT_OUT:
        got = trace.channels.get(name)
        if got is None or got.dtype != np.float64 or len(got) != len(want[name]) or \
                got.tobytes() != np.ascontiguousarray(want[name]).tobytes():
            return False
    return True


def epoch_ns(started: Any) -> int:
    """The session's wall-clock start in ns since 1970 (UTC), from the metadata's ISO 8601
    ``started``; now, where it has none."""
    import datetime as _dt

    if isinstance(started, str):
        try:
            when = _dt.datetime.fromisoformat(started)
        except ValueError:
            when = None
        if when is not None:
            if when.tzinfo is None:
                when = when.replace(tzinfo=_dt.UTC)
            return int(when.timestamp()) * 1_000_000_000
    return time.time_ns() // 1_000_000_000 * 1_000_000_000


def _next_second(ns: int) -> int:
    return -(-ns // 1_000_000_000) * 1_000_000_000


def experiment_message(run: Run, start_ns: int) -> dict[str, Any]:
    """The JSON of an experiment's message on ``/experiments`` (non-finite numbers: null)."""
    trace, response = run.trace, run.response
    return clean({
        "index": trace.index, "step": run.experiment.step,
        "experiment": run.experiment.to_json(), "seed": trace.seed, "dt": trace.dt,
        "ticks": trace.n, "start_ns": start_ns, "aborted": trace.aborted,
        "decided": trace.decided,
        "verdict": response.verdict, "metrics": response.metrics(),
        "response": response.to_json(), "extras": list(trace.extras),
    })
