"""The session log: every tick of every experiment, the experiments and the decisions, in MCAP.

One file per session (``logs/<session>/session.mcap``); docs/mcap-schema.md documents it:

- ``/ticks``: one ``ros1`` message per 1e-4 s tick (schema ``pilead_fmi/Tick``, flat fields:
  the experiment and tick indices as ``uint32``, every channel of the trace that does not
  follow from the experiment as ``float64``), so that Foxglove decodes it natively and
  float64 stays bit-exact, NaN and inf included. t and e are rebuilt by the reader bit for
  bit (each experiment message's ``derived``); a ``viewer`` log stores them in /ticks too,
  and a run whose channels do not follow from its specification on ``/derived``.
- ``/experiments``: one JSON message per experiment, written after its ticks: its commit mark.
- ``/log``: the procedure's decisions as ``foxglove.Log`` JSON messages.
- a metadata record ``pilead-fmi`` (how the session was made), and ``result.json`` attached
  when the session ends.

Time base: ``publish_time`` counts ns on a session timeline computed from integers only.
Experiment i starts at ``start_ns`` (a whole second, at least GAP_NS after whatever came
before) and tick k lies at ``start_ns + k * TICK_NS``; decisions lie between experiments,
NOTE_SPACING_NS apart. ``log_time`` is the same instant on the session's wall clock: the
timeline plus ``epoch_ns``, the session's start (metadata ``timeline``), so that a viewer
shows the day the session ran.

By layer, as the mcap library splits itself: :mod:`.layout` (topics, schemas, the timeline: what
both sides agree on), :mod:`.writer` (the MCAP records, tick chunks as numpy arrays),
:mod:`.recorder` (a session into a file, in a background thread) and :mod:`.reader` (a file
back, complete or cut off by a kill). A log standing in for the plant is
:class:`pilead_fmi.runners.LogRunner`.
"""

from .layout import (
    DERIVED_TOPIC,
    EXPERIMENT_TOPIC,
    FORMAT_VERSION,
    GAP_NS,
    LEFT_OUT,
    LOG_TOPIC,
    METADATA_NAME,
    NOTE_SPACING_NS,
    RESULT_ATTACHMENT,
    TICK_NS,
    TICK_TOPIC,
    field_names,
    parse_ros1_schema,
    tick_schema_text,
)
from .reader import (
    RecordedExperiment,
    SessionLog,
    TruncatedLogWarning,
    read_session,
    setup_from_json,
)
from .recorder import SessionRecorder, experiment_message

__all__ = [
    "DERIVED_TOPIC",
    "EXPERIMENT_TOPIC",
    "FORMAT_VERSION",
    "GAP_NS",
    "LEFT_OUT",
    "LOG_TOPIC",
    "METADATA_NAME",
    "NOTE_SPACING_NS",
    "RESULT_ATTACHMENT",
    "TICK_NS",
    "TICK_TOPIC",
    "RecordedExperiment",
    "SessionLog",
    "SessionRecorder",
    "TruncatedLogWarning",
    "experiment_message",
    "field_names",
    "parse_ros1_schema",
    "read_session",
    "setup_from_json",
    "tick_schema_text",
]
