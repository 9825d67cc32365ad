"""The session log: MCAP round trip, truncation, the mcap library's own reader, replay and
--against, bad input. Real FMUs and real MCAP files throughout."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import struct
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from logfiles import format1_session
from mcap.data_stream import ReadDataStream
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer
from mcap_ros1.decoder import DecoderFactory

from pilead_fmi import api, cli
from pilead_fmi.cache import sha256_file
from pilead_fmi.control import Controller
from pilead_fmi.errors import CannotFinish, InputError
from pilead_fmi.loop import DERIVED, Experiment, Pulse, Trace
from pilead_fmi.record import (
    DERIVED_TOPIC,
    EXPERIMENT_TOPIC,
    LEFT_OUT,
    LOG_TOPIC,
    TICK_NS,
    TICK_TOPIC,
    SessionRecorder,
    TruncatedLogWarning,
    field_names,
    parse_ros1_schema,
    read_session,
    setup_from_json,
)
from pilead_fmi.report import NON_REPRODUCIBLE
from pilead_fmi.runners import LogRunner, open_plant
from pilead_fmi.session import Run, Session
from pilead_fmi.tuning import TuningSettings

SPECIAL = np.array([0x7FF8000000000000, 0x7FF8000000000001, 0xFFF8000000000000,
                    0x7FF0000000000001, 0x7FF0000000000000, 0xFFF0000000000000,
                    0x8000000000000000, 0x0000000000000001, 0x7FEFFFFFFFFFFFFF],
                   dtype=np.uint64).view(np.float64)
"""NaN (quiet, with payload, negative, signalling), +inf, -inf, -0.0, the smallest subnormal,
the largest float: what a float64 log must carry bit for bit."""


def bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def same_trace(a: Trace, b: Trace) -> None:
    assert list(a.channels) == list(b.channels)
    for k in a.channels:
        assert bits(a.channels[k]) == bits(b.channels[k]), k
    assert (a.aborted, a.index, a.seed, a.extras, a.dt) == (b.aborted, b.index, b.seed,
                                                            b.extras, b.dt)


@pytest.fixture(scope="module")
def small(tmp_path_factory, actuator):
    """A short session on the built-in actuator, recorded in full: a step, a run that hits
    the end stop, a disturbance run, and a synthetic run full of NaN and infinities."""
    folder = tmp_path_factory.mktemp("small")
    runner, setup = open_plant()
    path = folder / "session.mcap"
    meta = api.metadata(api.PlantSpec(), setup, TuningSettings(), "test", "full",
                        "2026-01-01T00:00:00+00:00")
    meta.update({"numbers": [1, 2.5], "nested": {"a": None, "b": "text"}, "plain": "a string"})
    rec = SessionRecorder(path, "full", meta)
    # The same session without the synthetic run, which no loop made: one that holds
    # together, for replay --against (pilead_fmi.record.coherence).
    coherent = SessionRecorder(folder / "coherent.mcap", "full", meta)
    session = Session(runner, setup, recorders=[rec, coherent])
    session.note("before the first experiment")
    x0, ff = setup.x0, setup.u_ff
    session.run(Experiment(Controller.pi(300, 0.05), 0.009, 0.3, x0=x0, u_ff=ff, step="a"))
    session.note("a warning", logging.WARNING)
    session.run(Experiment(Controller.pi(3000, 0.002), 0.009, 0.3, x0=x0, u_ff=ff, step="b"))
    session.run(Experiment(Controller.pi(300, 0.05), 0.009, 0.5, x0=x0, u_ff=ff, step="c",
                           disturbance=Pulse(0.1, 0.1, 0.02, -1.0)))
    runner.close()
    base = session.runs[0]
    n = base.trace.n
    special = {k: v.copy() for k, v in base.trace.channels.items()}
    for name in ("y_measured", "u", "y_true", "i"):
        special[name][: len(SPECIAL)] = SPECIAL
        special[name][-len(SPECIAL):] = SPECIAL[::-1]
    special["e"][n // 2: n // 2 + len(SPECIAL)] = SPECIAL
    trace = dataclasses.replace(base.trace, channels=special, index=3, seed=None,
                                aborted="synthetic")
    synthetic = Run(dataclasses.replace(base.experiment, step="synthetic"), trace, base.response)
    rec.experiment(synthetic)
    session.note("after the last experiment", logging.ERROR)
    result = {"completed": True, "value": 1.5}
    rec.close(result)
    coherent.close(result)
    runs = session.runs + [synthetic]
    assert session.runs[1].trace.aborted  # the end stop stopped it
    return SimpleNamespace(path=path, runs=runs, notes=session.notes, meta=meta, setup=setup,
                           result=result, folder=folder, coherent=folder / "coherent.mcap")


@pytest.fixture(scope="module")
def live(tmp_path_factory, actuator):
    """The built-in plant's full default `tune`, recorded in full (about 1.4 M ticks)."""
    folder = tmp_path_factory.mktemp("live")
    out = api.tune(log="full", log_dir=folder, session_id="live", plots=False, progress=False,
                   json_path=folder / "live.json")
    return SimpleNamespace(out=out, path=folder / "live" / "session.mcap", folder=folder)


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


# -- round trip ------------------------------------------------------------------------------


def test_round_trip_is_bit_identical(small):
    log = read_session(small.path)
    assert not log.truncated and log.warning is None
    assert [e.index for e in log.experiments] == [0, 1, 2, 3]
    for run, rec in zip(small.runs, log.experiments, strict=True):
        same_trace(run.trace, rec.trace)
        assert rec.experiment == run.experiment
        assert rec.experiment.key() == run.experiment.key()
        assert rec.seed == run.trace.seed and rec.ticks == run.trace.n
        assert rec.response["verdict"] == run.response.verdict
    special = log.experiments[3].trace
    assert bits(special.y_measured[: len(SPECIAL)]) == bits(SPECIAL)
    assert np.isinf(special.u).sum() == 4 and np.isnan(special.u).sum() == 8
    assert log.notes == small.notes
    assert log.result == small.result
    for k, v in small.meta.items():
        assert log.metadata[k] == json.loads(json.dumps(v))
    assert log.metadata["log_level"] == "full"
    assert log.channels == tuple(small.runs[0].trace.channels)
    assert setup_from_json(log.metadata["setup"]) == small.setup
    assert log.setup() == small.setup


def test_mcap_library_reads_and_decodes_the_file(small):
    """The mcap library's own reader, the standard ros1 decoder for the ticks, JSON for the
    rest; and the time base: integers, experiments apart on whole seconds."""
    traces = {r.trace.index: r.trace for r in small.runs}
    with open(small.path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        summary = reader.get_summary()
        stats = summary.statistics
        topics = {c.id: c.topic for c in summary.channels.values()}
        counts = {topics[c]: n for c, n in stats.channel_message_counts.items()}
        ticks = sum(t.n for t in traces.values())
        # t and e only where they do not follow from the experiment: the synthetic run
        assert counts == {TICK_TOPIC: ticks, DERIVED_TOPIC: traces[3].n, EXPERIMENT_TOPIC: 4,
                          LOG_TOPIC: len(small.notes)}
        assert summary.schemas[next(c.schema_id for c in summary.channels.values()
                                    if c.topic == TICK_TOPIC)].encoding == "ros1msg"
        seen = {TICK_TOPIC: 0, DERIVED_TOPIC: 0}
        starts: dict[int, int] = {}
        for _, channel, message, tick in reader.iter_decoded_messages(
                topics=[TICK_TOPIC, DERIVED_TOPIC]):
            tr = traces[tick.experiment]
            k = tick.tick
            starts.setdefault(tick.experiment, message.publish_time - k * TICK_NS)
            assert message.publish_time == starts[tick.experiment] + k * TICK_NS
            # log_time on the session's wall clock: its start (2026-01-01) plus the timeline
            assert message.log_time == EPOCH_2026 + message.publish_time
            names = LEFT_OUT if channel.topic == DERIVED_TOPIC else \
                [c for c in tr.channels if c not in LEFT_OUT]
            assert not any(hasattr(tick, c) for c in tr.channels if c not in names)
            for name in names:
                assert struct.pack("<d", getattr(tick, name)) == tr.channels[name][k].tobytes()
            seen[channel.topic] += 1
        assert seen == {TICK_TOPIC: ticks, DERIVED_TOPIC: traces[3].n}
        exps = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=[EXPERIMENT_TOPIC])]
        logs = [(m.log_time, json.loads(m.data))
                for _, _, m in reader.iter_messages(topics=[LOG_TOPIC])]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    assert [e["index"] for e in exps] == [0, 1, 2, 3]
    for e in exps:
        assert Experiment.from_json(e["experiment"]) == small.runs[e["index"]].experiment
        assert e["start_ns"] == starts[e["index"]] and e["start_ns"] % 1_000_000_000 == 0
        assert e["ticks"] == traces[e["index"]].n
        assert e["derived"] == ([] if e["index"] == 3 else list(LEFT_OUT))
    ends = [starts[i] + (traces[i].n - 1) * TICK_NS for i in range(4)]
    assert all(starts[i + 1] - ends[i] >= 1_000_000_000 for i in range(3))
    for t, m in logs:
        assert m["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9}
        assert set(m) >= {"level", "message", "name", "file", "line"}
    foxglove = {logging.INFO: 2, logging.WARNING: 3, logging.ERROR: 4}  # foxglove.Log levels
    assert [m["level"] for _, m in logs] == [foxglove[level] for level, _ in small.notes]
    assert [m["message"] for _, m in logs] == [msg for _, msg in small.notes]
    assert json.loads(meta["pilead-fmi"]["setup"]) == json.loads(json.dumps(small.setup.to_json()))
    assert meta["pilead-fmi"]["plain"] == "a string"
    assert json.loads(attachments["result.json"]) == small.result
    with open(small.path, "rb") as f:  # the linear reader, in file order, sees it all too
        n = sum(1 for _ in NonSeekingReader(f, validate_crcs=True)
                .iter_messages(log_time_order=False))
    assert n == stats.message_count


def test_odd_output_names_get_fields_and_keep_their_names(tmp_path, small):
    assert field_names(["t", "der(x)", "1a", "class", "experiment", "a.b", "a_b"]) == \
        ["t", "der_x_", "x_1a", "class_", "experiment_", "a_b", "a_b_"]
    base = small.runs[0]
    ch = dict(base.trace.channels)
    ch["der(x)"] = ch.pop("v")
    ch["class"] = ch.pop("i")
    run = Run(base.experiment, dataclasses.replace(base.trace, channels=ch), base.response)
    with SessionRecorder(tmp_path / "odd.mcap") as rec:
        rec.experiment(run)
    log = read_session(tmp_path / "odd.mcap")
    same_trace(run.trace, log.experiments[0].trace)
    with open(tmp_path / "odd.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        first = next(iter(reader.iter_decoded_messages(topics=[TICK_TOPIC])))[3]
    assert first.der_x_ == ch["der(x)"][0] and first.class_ == ch["class"][0]
    with pytest.raises(InputError, match="fixed-size"):
        parse_ros1_schema("uint32 experiment\nstring name\n")


@pytest.mark.slow
def test_summary_log_has_experiments_and_no_ticks(tmp_path, small, capsys):
    path = tmp_path / "summary.mcap"
    with SessionRecorder(path, "summary", {"command": "tune"}) as rec:
        for run in small.runs[:2]:
            rec.experiment(run)
        rec.note("a decision")
    log = read_session(path)
    assert [e.index for e in log.experiments] == [0, 1]
    assert all(e.trace is None for e in log.experiments) and not log.has_ticks
    assert log.experiments[1].aborted == small.runs[1].trace.aborted
    assert log.experiments[1].ticks == small.runs[1].trace.n
    assert log.notes == [(logging.INFO, "a decision")]
    with pytest.raises(InputError, match="--log summary"):
        LogRunner(log)
    code, _, err = run_cli(capsys, "replay", path, "--against", small.path)
    assert code == 2 and "summary" in one_line(err)


# -- crashes -----------------------------------------------------------------------------------


def commit_ends(path: Path) -> dict[int, int]:
    """File offset at which each experiment's message chunk ends (its commit), from the
    mcap library's chunk indexes."""
    out = {}
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        exp = next(c.id for c in summary.channels.values() if c.topic == EXPERIMENT_TOPIC)
        for ci in summary.chunk_indexes:
            if exp not in ci.message_index_offsets:
                continue  # a chunk of ticks
            f.seek(ci.chunk_start_offset + 9)
            for rec in breakup_chunk(Chunk.read(ReadDataStream(f))):
                if getattr(rec, "channel_id", None) == exp:
                    out[json.loads(rec.data)["index"]] = ci.chunk_start_offset + ci.chunk_length
    return out


def library_commits(path: Path) -> list[int]:
    """The experiment messages mcap's NonSeekingReader reads in file order before the cut."""
    seen = []
    with open(path, "rb") as f:
        try:
            for _, _, m in NonSeekingReader(f).iter_messages(topics=[EXPERIMENT_TOPIC],
                                                             log_time_order=False):
                seen.append(json.loads(m.data)["index"])
        except Exception:  # the truncation: whatever the record parser trips over
            pass
    return seen


@pytest.mark.slow
def test_truncated_file_keeps_every_committed_experiment(small, tmp_path):
    full = read_session(small.path)
    data = small.path.read_bytes()
    ends = commit_ends(small.path)
    assert sorted(ends) == [0, 1, 2, 3]
    cuts = {len(data) - 1, len(data) - 30, ends[3] + 5}
    for k, end in ends.items():
        cuts |= {end, end - 1, end + 1}
        previous = ends.get(k - 1, 200)
        cuts |= {(previous + end) // 2, previous + 40}
    for cut in sorted(cuts):
        part = tmp_path / f"cut-{cut}.mcap"
        part.write_bytes(data[:cut])
        expected = [k for k, end in sorted(ends.items()) if end <= cut]
        if not expected:
            with pytest.raises(InputError, match="before its first experiment|cut off before"):
                read_session(part)
            continue
        with pytest.warns(TruncatedLogWarning, match="truncated"):
            log = read_session(part)
        assert log.truncated
        assert [e.index for e in log.experiments] == expected, cut
        assert library_commits(part) == expected, cut
        for rec in log.experiments:
            same_trace(full.experiments[rec.index].trace, rec.trace)


@pytest.mark.slow
def test_killed_session_replays_against_with_a_warning(small, tmp_path, capsys, actuator):
    ends = commit_ends(small.path)
    part = tmp_path / "killed.mcap"
    part.write_bytes(small.path.read_bytes()[: (ends[1] + ends[2]) // 2])
    code, out, err = run_cli(capsys, "replay", part, "--against", actuator)
    assert code == 0, err
    assert "warning" in one_line(err) and "2 completed experiment(s) recovered" in err
    assert "rms_error" in out


class Interrupting:
    """A runner that is interrupted (as by Ctrl-C) when the procedure asks for run ``at``."""

    def __init__(self, inner, at: int):
        self.inner, self.at = inner, at

    def run(self, experiment, index, seed):
        if index == self.at:
            raise KeyboardInterrupt
        return self.inner.run(experiment, index, seed)


@pytest.mark.slow
def test_ctrl_c_finishes_the_file(tmp_path, actuator):
    runner, setup = open_plant()
    try:
        with pytest.raises(KeyboardInterrupt):
            api.tune(runner=Interrupting(runner, 3), setup=setup, log_dir=tmp_path,
                     session_id="interrupted", plots=False, progress=False)
    finally:
        runner.close()
    path = tmp_path / "interrupted" / "session.mcap"
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None  # summary and footer written
    log = read_session(path)
    assert not log.truncated
    assert [e.index for e in log.experiments] == [0, 1, 2]
    assert log.result["completed"] is False and log.result["error"] == "KeyboardInterrupt"
    # the notes up to the interruption: the seeding relay's first, then step 1's start
    said = [n for _, n in log.notes]
    assert said and said[0].startswith("relay") and any(n.startswith("step 1") for n in said)


# -- replay --------------------------------------------------------------------------------------


@pytest.mark.slow
def test_replay_reproduces_the_live_result(live, tmp_path, capsys):
    code, out, err = run_cli(capsys, "replay", live.path, "--json", tmp_path / "replay.json",
                             "--log-dir", tmp_path, "--no-plots")
    assert code == 0, err
    assert out == live.out.text
    want = json.loads((live.folder / "live.json").read_text())
    got = json.loads((tmp_path / "replay.json").read_text())
    assert want["completed"] is True and want["experiments"] == len(live.out.session.runs)
    for k in NON_REPRODUCIBLE:
        want.pop(k, None)
        got.pop(k, None)
    assert got == want
    # the replay's own summary log says what it replayed
    own = read_session(next(tmp_path.glob("*-replay-*/session.mcap")))
    assert own.metadata["replay_of"]["file"] == str(live.path)
    assert own.metadata["command"] == "tune" and not own.has_ticks
    assert len(own.experiments) == want["experiments"]


@pytest.mark.slow
def test_replay_with_another_band(live, tmp_path, capsys):
    """Another permanent band reads the same experiments differently; where it would need an
    experiment that never ran, replay says which and stops (exit 3)."""
    want = json.loads((live.folder / "live.json").read_text())
    # A band whose upper end lies below the growth of step 1's permanent run past growth 1
    # reads that run as diverging: past the point either way, so no other run is asked for.
    past = [r["growth"] for r in want["ti_search"] if r["verdict"] == "permanent"
            and r["growth"] > 1.0]
    assert past, want["ti_search"]
    hi = 0.5 * (1.0 + min(past))
    code, _, err = run_cli(capsys, "replay", live.path, "--permanent-band", f"0.95,{hi!r}",
                           "--json", tmp_path / "narrow.json", "--log-dir", tmp_path,
                           "--no-plots", "--log", "off")
    assert code == 0, err
    narrow = json.loads((tmp_path / "narrow.json").read_text())
    assert [r["verdict"] for r in narrow["ti_search"]] != \
        [r["verdict"] for r in want["ti_search"]]
    assert narrow["settings"]["analysis"]["permanent_band"] == [0.95, hi]
    code, _, err = run_cli(capsys, "replay", live.path, "--permanent-band", "1,1",
                           "--log-dir", tmp_path, "--no-plots", "--log", "off")
    assert code == 3
    *notes, line = err.strip().splitlines()  # the replayed warnings, as tune wrote them
    assert all(n.startswith("! ") for n in notes), notes
    assert "cannot answer experiment" in line and "needs a live run" in line


@pytest.mark.slow
def test_replay_into_a_file_as_its_folder_is_refused_before_it_runs(live, tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("")
    code, out, err = run_cli(capsys, "replay", live.path, "--log-dir", taken)
    assert code == 2 and f"--log-dir: {taken} is a file, not a folder" in one_line(err)
    assert out == "" and taken.read_text() == ""


@pytest.mark.slow
def test_replay_of_a_truncated_live_log_stops_where_the_log_ends(live, tmp_path, capsys):
    ends = commit_ends(live.path)
    part = tmp_path / "half.mcap"
    with open(live.path, "rb") as f:
        part.write_bytes(f.read(ends[20] + 10))
    code, _, err = run_cli(capsys, "replay", part, "--log-dir", tmp_path, "--no-plots",
                           "--log", "off")
    assert code == 3
    warning, *notes, error = err.strip().splitlines()  # notes: the replayed warnings
    assert all(n.startswith("! ") for n in notes), notes
    assert "21 completed experiment(s) recovered" in warning
    assert "experiment 21" in error and "truncated after 21 experiments" in error


def test_log_runner_answers_by_specification(small):
    log = read_session(small.path)
    lr = LogRunner(log, check=False)  # its synthetic run, made up, holds no loop together
    exp = small.runs[0].experiment
    seed = small.runs[0].trace.seed  # the synthetic run 3 has the same key, but no seed
    short = lr.run(dataclasses.replace(exp, duration=0.1, step="other"), 7, seed)
    assert short.n == 1000 and short.index == 7 and short.aborted is None
    assert short.experiment.step == "other"
    assert bits(short.y_measured) == bits(small.runs[0].trace.y_measured[:1000])
    aborted = small.runs[1]
    again = lr.run(aborted.experiment, 1, aborted.trace.seed)
    same_trace(aborted.trace, again)
    with pytest.raises(CannotFinish, match="only for 0.3 s"):
        lr.run(dataclasses.replace(exp, duration=0.6), 0, None)
    with pytest.raises(CannotFinish, match="no run of that specification"):
        lr.run(dataclasses.replace(exp, x_ref=0.008), 0, None)


# -- a model against the log ------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_against_the_builtin_fmu_reproduces_its_log(small, fmus, tmp_path, capsys, version):
    out_json = tmp_path / "against.json"
    code, out, err = run_cli(capsys, "replay", small.coherent, "--against",
                             fmus[("vcm_actuator", version)], "--json", out_json)
    assert code == 0, err
    data = json.loads(out_json.read_text())
    rows = data["experiments"]
    assert [r["index"] for r in rows] == [0, 1, 2]
    for r in rows:  # the real runs, the aborted one included
        assert r["ticks"] == small.runs[r["index"]].trace.n == r["compared"]
        assert r["rms_error"] <= 1e-12 and r["peak_error"] <= 1e-12
    assert data["seed_parameter"] == "noise_seed" and data["disturbance"] == "F_d"
    assert "rms_error" in out and "peak_error" in out


def test_against_a_builtin_plant_by_name(small, actuator, tmp_path, capsys, monkeypatch):
    """``--against vcm_actuator`` takes the built-in plant by name, as ``inspect`` does: its
    FMI 2.0 FMU, which reproduces the log it recorded."""
    monkeypatch.chdir(tmp_path)  # no file of that name here: the name is the built-in's
    code, out, err = run_cli(capsys, "replay", small.coherent, "--against", "vcm_actuator",
                             "--json", "against.json")
    assert code == 0, err
    data = json.loads((tmp_path / "against.json").read_text())
    assert data["sha256"] == sha256_file(actuator) and data["fmu"] == actuator.name
    assert [r["index"] for r in data["experiments"]] == [0, 1, 2]
    assert data["rms_error"] <= 1e-12 and "rms_error" in out
    code, _, err = run_cli(capsys, "replay", small.coherent, "--against", "vcm_actuatr")
    assert code == 2 and "vcm_actuatr not found" in one_line(err)


@pytest.mark.slow
@pytest.mark.parametrize("how,interface", [({"dt": 1e-3}, "CoSimulation"),
                                           ({"interface": "me"}, "ModelExchange")])
def test_against_runs_the_model_as_the_log_ran_it(tmp_path, capsys, actuator, how, interface):
    """u(t) of a log recorded with --dt 1e-3 is one value a millisecond: the model checked
    against it must be stepped at that tick, not at the default 1e-4 s; a log of the Model
    Exchange interface is reproduced by the same FMU's Model Exchange, not its CS."""
    spec = api.PlantSpec(**how)
    runner, setup = open_plant(spec)
    path = tmp_path / "coarse.mcap"
    meta = api.metadata(spec, setup, TuningSettings(), "test", "full", "2026-01-01T00:00:00Z")
    with SessionRecorder(path, "full", meta) as rec:
        session = Session(runner, setup, recorders=[rec])
        session.run(Experiment(Controller.pi(300, 0.05), 0.009, 0.3, x0=setup.x0,
                               u_ff=setup.u_ff, step="a"))
        runner.close()
    code, out, err = run_cli(capsys, "replay", path, "--against", actuator, "--json", "-")
    assert code == 0, err
    data = json.loads(out)
    assert data["dt"] == spec.dt and data["unit"] == "m" and data["interface"] == interface
    assert data["experiments"][0]["compared"] == round(0.3 / spec.dt)
    assert data["peak_error"] <= 1e-12


@pytest.mark.slow
def test_against_a_log_written_by_another_program(small, tmp_path, capsys, actuator):
    """A bench program's log in our documented schema: its own field order, only some fields,
    the mcap library's own writer, no metadata; experiment messages with just their index."""
    path = tmp_path / "bench.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("bench/Sample", "ros1msg",
                                b"float64 u\nuint32 tick\nfloat64 y_measured\n"
                                b"uint32 experiment  # which run\nfloat64 d\n")
        ticks = w.register_channel(TICK_TOPIC, "ros1", sid)
        eid = w.register_schema("bench/Run", "jsonschema", b"{}")
        runs = w.register_channel(EXPERIMENT_TOPIC, "json", eid)
        t = 0
        for i, run in enumerate(small.runs[:3:2]):
            tr = run.trace
            for k in range(tr.n):
                w.add_message(ticks, t, struct.pack("<dIdId", tr.u[k], k, tr.y_measured[k], i,
                                                    tr.d[k]), t)
                t += TICK_NS
            w.add_message(runs, t, json.dumps({"index": i}).encode(), t)
        w.finish()
    log = read_session(path)
    assert [e.index for e in log.experiments] == [0, 1]
    for rec, run in zip(log.experiments, small.runs[:3:2], strict=True):
        assert rec.experiment is None
        assert bits(rec.trace.u) == bits(run.trace.u)
        assert bits(rec.trace.y_measured) == bits(run.trace.y_measured)
        assert bits(rec.trace.t) == bits(run.trace.t)
    code, out, err = run_cli(capsys, "replay", path, "--against", actuator, "--input", "u",
                             "--output", "x_meas", "--disturbance", "F_d", "--json", "-")
    assert code == 0, err
    data = json.loads(out)
    rows = data["experiments"]
    # Without seeds in the log only the sensor noise differs (run 0 happens to have the FMU's
    # default seed): errors of the order of the 1e-5 m noise.
    assert all(r["rms_error"] < 3e-5 and r["peak_error"] < 1e-4 for r in rows)
    assert rows[0]["rms_error"] == 0 < rows[1]["rms_error"]
    code, _, err = run_cli(capsys, "replay", path, "--log-dir", tmp_path)
    assert code == 2 and "command metadata" in one_line(err)


# -- bad input ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_bad_inputs_give_one_line_and_exit_2(tmp_path, capsys, small, actuator):
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap file\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        ch = w.register_channel("/something_else", "json", sid)
        w.add_message(ch, 0, b"{}", 0)
        w.finish()
    head = tmp_path / "head.mcap"
    head.write_bytes(small.path.read_bytes()[:300])
    cases = [
        (tmp_path / "missing.mcap", "not found"),
        (tmp_path, "is a folder"),
        (text, "not an MCAP file"),
        (empty, "not an MCAP file"),
        (actuator, "not an MCAP file"),
        (other, "has no /experiments topic"),
        (head, "before its first experiment"),
    ]
    for path, message in cases:
        for extra in ([], ["--against", str(actuator)]):
            code, out, err = run_cli(capsys, "replay", path, *extra)
            assert code == 2, (path, err)
            assert message in one_line(err), (path, err)
            assert out == ""
    code, _, err = run_cli(capsys, "replay", small.path, "--against", tmp_path / "no.fmu")
    assert code == 2 and "not found" in one_line(err)
    code, _, err = run_cli(capsys, "replay", small.path, "--input", "u")
    assert code == 2 and "--input: is for the model checked against" in one_line(err)
    code, _, err = run_cli(capsys, "replay", small.path, "--against", actuator,
                           "--permanent-band", "0.9,1.1")
    assert code == 2 and "--permanent-band" in one_line(err)


def test_recorder_refuses_after_close(tmp_path, small):
    rec = SessionRecorder(tmp_path / "closed.mcap", background=False)
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(InputError, match="closed"):
        rec.experiment(small.runs[0])
    with pytest.raises(InputError, match="log level"):
        SessionRecorder(tmp_path / "x.mcap", level="everything")


EPOCH_2026 = 1_767_225_600 * 10**9
"""2026-01-01T00:00:00+00:00, the ``small`` session's start, in ns since 1970."""


def test_time_base_is_integer_ns(small):
    """log_time comes from integers: tick k of an experiment at start + k * 100 000 ns, exactly,
    however long the session (no float t is ever rounded into a time)."""
    log = read_session(small.path)
    starts = [e.message["start_ns"] for e in log.experiments]
    assert all(isinstance(s, int) and s % 10**9 == 0 for s in starts)
    assert starts == sorted(starts) and starts[0] >= 10**9
    assert log.metadata["timeline"]["epoch_ns"] == EPOCH_2026
    assert math.isclose(TICK_NS * 1e-9, 1e-4)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_failing_disk_surfaces_as_cannot_finish(tmp_path, small):
    rec = SessionRecorder(tmp_path / "full-disk.mcap")
    rec._file._f.close()
    rec._file._f = open("/dev/full", "wb", buffering=0)  # noqa: SIM115 (the disk fills up)
    rec.experiment(small.runs[0])
    with pytest.raises(CannotFinish, match="No space left on device"):
        rec.close()


# -- what is stored: format 2 leaves out what follows from the experiment ---------------------




def _tick_topics(path: Path) -> dict[str, tuple[int, set[str]]]:
    """topic -> (messages, fields of its schema) of a log's tick topics."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out = {}
    for c in summary.channels.values():
        if c.topic in (TICK_TOPIC, DERIVED_TOPIC):
            fields = parse_ros1_schema(summary.schemas[c.schema_id].data.decode()).names
            out[c.topic] = (summary.statistics.channel_message_counts.get(c.id, 0),
                            set(fields))
    return out


def test_a_format_1_log_reads_as_the_same_runs_do_now(tmp_path, fmus, capsys, format1_log):
    """A log of the previous format (every channel in every tick) still reads, bit for bit
    the traces the same runs give today, holds together and replays --against its FMU."""
    from pilead_fmi.record.coherence import check_coherent

    old = read_session(format1_log)
    assert old.metadata["format_version"] == 1
    assert _tick_topics(format1_log)[TICK_TOPIC][1] >= set(DERIVED)
    runs = format1_session(tmp_path / "now.mcap")
    now = read_session(tmp_path / "now.mcap")
    assert now.metadata["format_version"] == 2
    assert old.channels == now.channels == tuple(runs[0].trace.channels)
    for run, a, b in zip(runs, old.experiments, now.experiments, strict=True):
        same_trace(a.trace, run.trace)
        same_trace(b.trace, run.trace)
        assert "derived" not in a.message and b.message["derived"] == list(LEFT_OUT)
    check_coherent(old)
    code, _, err = run_cli(capsys, "replay", format1_log, "--against", fmus[("vcm_actuator", 2)],
                           "--json", tmp_path / "against.json")
    assert code == 0, err
    rows = json.loads((tmp_path / "against.json").read_text())["experiments"]
    assert [r["rms_error"] for r in rows] == [0.0, 0.0]


def test_only_what_cannot_be_derived_is_stored(tmp_path, small):
    """A full log's ticks hold no t and e (the reader rebuilds them; r and d, which weigh
    nothing compressed, stay for Foxglove); a viewer log's hold them too; the traces read
    back are the same."""
    full, viewer = tmp_path / "full.mcap", tmp_path / "viewer.mcap"
    runs = format1_session(full)
    format1_session(viewer, "viewer")
    n = sum(r.trace.n for r in runs)
    topics = _tick_topics(full)
    assert set(topics) == {TICK_TOPIC} and topics[TICK_TOPIC][0] == n
    assert not topics[TICK_TOPIC][1] & set(LEFT_OUT) and {"r", "d"} <= topics[TICK_TOPIC][1]
    topics = _tick_topics(viewer)
    assert set(topics) == {TICK_TOPIC} and topics[TICK_TOPIC][0] == n
    assert topics[TICK_TOPIC][1] >= set(DERIVED)
    a, b = read_session(full), read_session(viewer)
    assert [e.message["derived"] for e in b.experiments] == [[], []]
    for x, y in zip(a.experiments, b.experiments, strict=True):
        same_trace(x.trace, y.trace)
    assert full.stat().st_size < viewer.stat().st_size
    # The synthetic run of `small`, whose e is not r - y: its t and e stored as they were
    assert read_session(small.path).experiments[3].message["derived"] == []
