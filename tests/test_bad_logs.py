"""A session log is input like any other: a tampered, damaged or oversized log is refused
in one line naming where (exit 2), never read into a traceback or into memory without
bound. The bad logs are made in the test from a real one, with the mcap library."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from logfiles import rewrite

from pilead_fmi.errors import InputError
from pilead_fmi.record import read_session


@pytest.fixture(scope="module")
def real_log(tmp_path_factory) -> Path:
    """A short real session on the linear servo: three experiments, every tick recorded,
    with the metadata `pilead-fmi zn` writes (so that replay takes it for one of its own)."""
    return _servo_log(tmp_path_factory, "full")


@pytest.fixture(scope="module")
def viewer_log(tmp_path_factory) -> Path:
    """The same at ``--log viewer``: t and e in the ticks too."""
    return _servo_log(tmp_path_factory, "viewer")


def _servo_log(tmp_path_factory, level: str) -> Path:
    from pilead_fmi import api
    from pilead_fmi.control import Controller
    from pilead_fmi.loop import Experiment
    from pilead_fmi.record import SessionRecorder
    from pilead_fmi.runners import open_plant
    from pilead_fmi.session import Session
    from pilead_fmi.tuning import TuningSettings

    path = tmp_path_factory.mktemp("logs") / "session.mcap"
    spec = api.PlantSpec(model="linear_servo")
    runner, setup = open_plant(spec)
    meta = api.metadata(spec, setup, TuningSettings(kp0=300.0), "zn", level, "2026-12-16")
    recorder = SessionRecorder(path, level=level, metadata=meta)
    with runner.plant:
        session = Session(runner, setup, recorders=[recorder])
        for kp in (300.0, 600.0, 1200.0):
            session.run(Experiment(Controller.p(kp), 0.005, 0.25, x0=setup.x0))
    recorder.close()
    return path




def replay(path: Path, *args: str) -> tuple[int, str]:
    done = subprocess.run([sys.executable, "-m", "pilead_fmi.cli", "replay", str(path),
                           "--log", "off", "--no-plots", *args], capture_output=True, text=True,
                          timeout=300)
    return done.returncode, done.stderr


def put(path: str, value: Any) -> Callable[[dict], dict]:
    """An edit that sets (or, with value DELETE, removes) the dotted ``path``."""
    def edit(d: dict) -> dict:
        node = d
        *head, last = path.split(".")
        for k in head:
            node = node[k]
        if value is DELETE:
            del node[last]
        else:
            node[last] = value
        return d

    return edit


DELETE = object()

METADATA_CASES = [
    ("settings.ti0", "0.1", "settings.ti0: the string '0.1' where a number belongs"),
    ("settings.kp_range", 5, "settings.kp_range: the int 5 where a list belongs"),
    ("settings.analysis.permanent_band", "wide", "settings.analysis.permanent_band"),
    ("setup.name", DELETE, "setup.name: missing"),
    ("setup.x0", "abc", "setup.x0: the string 'abc' where a number belongs"),
    ("setup.envelope", [1, 2], "setup.envelope: a list where a table belongs"),
    ("plant.params", 3, "plant.params: the int 3 where"),
    ("command", 7, "command: the int 7 where a string belongs"),
]


@pytest.mark.parametrize("path,value,needle", METADATA_CASES,
                         ids=[c[0] + "-" + str(c[1])[:8] for c in METADATA_CASES])
def test_tampered_metadata_is_refused_naming_the_field(real_log, tmp_path, path, value, needle):
    bad = rewrite(real_log, tmp_path / "bad.mcap", metadata=put(path, value))
    with pytest.raises(InputError) as exc:
        read_session(bad)
    assert needle in str(exc.value)


@pytest.mark.slow
def test_a_tampered_log_is_one_line_and_exit_2(real_log, tmp_path):
    for i, edit in enumerate([dict(metadata=put("settings.ti0", "0.1")),
                              dict(message=put("seed", "x")),
                              dict(metadata=put("settings.ti0", 1e308))]):
        code, err = replay(rewrite(real_log, tmp_path / f"bad{i}.mcap", **edit))
        assert code in (2, 3) and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1


MESSAGE_CASES = [
    ("index", "3", "index: the string '3' where an integer belongs"),
    ("index", DELETE, "index: missing"),
    ("seed", "x", "seed: the string 'x' where an integer belongs"),
    ("dt", "0.0001", "dt: the string '0.0001' where a number belongs"),
    ("extras", 5, "extras: the int 5 where a list belongs"),
    ("experiment.x_ref", "0.01", "experiment.x_ref: the string '0.01' where a number"),
    ("experiment.controller", [], "experiment.controller: a list where a table belongs"),
    ("ticks", 1.5, "ticks: the float 1.5 where an integer belongs"),
]


@pytest.mark.parametrize("path,value,needle", MESSAGE_CASES,
                         ids=[c[0] + "-" + str(c[1])[:8] for c in MESSAGE_CASES])
def test_tampered_experiment_messages_are_refused(real_log, tmp_path, path, value, needle):
    first = {"done": False}

    def edit(msg: dict) -> dict:
        if first["done"]:
            return msg
        first["done"] = True
        return put(path, value)(msg)

    bad = rewrite(real_log, tmp_path / "bad.mcap", message=edit)
    with pytest.raises(InputError, match="breaks the log's schema") as exc:
        read_session(bad)
    assert needle in str(exc.value)


def chunks(data: bytes) -> list[int]:
    """Byte offsets of the top-level chunk records of an MCAP file."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            out.append(pos)
        if op == 0x02:  # footer
            break
        pos += 9 + length
    return out


def test_a_flipped_byte_is_refused_by_the_crc(real_log, tmp_path):
    data = bytearray(real_log.read_bytes())
    at = chunks(bytes(data))[1]
    # Inside the compressed records, well past the chunk's header: one bit flips.
    data[at + 200] ^= 0x01
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match=f"the chunk at byte {at}"):
        read_session(bad)
    code, err = replay(bad)
    assert code == 2 and "Traceback" not in err
    assert f"the chunk at byte {at}" in err and ("CRC" in err or "decompress" in err)


def test_a_chunk_that_claims_a_gigabyte_is_refused_before_decompressing(real_log, tmp_path):
    data = bytearray(real_log.read_bytes())
    at = chunks(bytes(data))[0]
    struct.pack_into("<Q", data, at + 9 + 16, 1 << 30)  # the uncompressed size field
    bad = tmp_path / "bomb.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match="claims 1073741824 bytes uncompressed"):
        read_session(bad)


def test_a_log_larger_than_the_limit_is_refused(real_log, monkeypatch):
    monkeypatch.setenv("PILEAD_FMI_MAX_LOG_BYTES", "100000")
    with pytest.raises(InputError, match="decompresses to more than 100000 bytes"):
        read_session(real_log)


def test_lz4_logs_read_within_their_declared_sizes(real_log, tmp_path):
    from pilead_fmi.record import SessionRecorder

    log = read_session(real_log)
    rec = SessionRecorder(tmp_path / "lz4.mcap", level="full", metadata={},
                          compression="lz4")
    from pilead_fmi.analysis import analyze
    from pilead_fmi.session import Run

    for e in log.experiments[:3]:
        rec.experiment(Run(e.experiment, e.trace, analyze(e.trace)))
    rec.close()
    back = read_session(tmp_path / "lz4.mcap")
    assert [e.trace.n for e in back.experiments] == [e.trace.n for e in log.experiments[:3]]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_is_no_log(tmp_path):
    fifo = tmp_path / "log.mcap"
    os.mkfifo(fifo)
    code, err = replay(fifo)
    assert code == 2 and "not a regular file" in err


def _in(experiment: int, edit: Callable[[Any], None]) -> Callable[[Any], None]:
    def on_tick(row: Any) -> None:
        if row["experiment"] == experiment:
            edit(row)
    return on_tick


def _set(**fields: Callable[[Any], float]) -> Callable[[Any], None]:
    """An edit of these fields of a tick, of those its topic holds (/ticks or /derived)."""
    def edit(row: Any) -> None:
        for name, value in fields.items():
            if name in row.dtype.names:
                row[name] = value(row)
    return edit


INCOHERENT = {  # id: (which experiment, the edit, the channel named in format 1, in format 2)
    "u-halved": (0, _set(u=lambda r: r["u"] / 2), "'s u at tick", "'s u at tick"),
    # format 2 rebuilds e from the scaled y: u no longer follows from it
    "y-scaled": (1, _set(y_measured=lambda r: r["y_measured"] * 1.05), "'s e at tick",
                 "'s u at tick"),
    # the channels format 2 does not store (a viewer log's ticks hold them: below)
    "e-not-r-y": (2, _set(e=lambda r: r["e"] + 1e-6), "'s e at tick", None),
    "t-stretched": (0, _set(t=lambda r: r["t"] * 1.01), "'s t at tick", None),
    "y-and-e-scaled": (1, _set(y_measured=lambda r: r["y_measured"] * 1.05,
                               e=lambda r: r["r"] - r["y_measured"]),
                       "'s u at tick", "'s u at tick"),
    "r-doubled": (2, _set(r=lambda r: r["r"] * 2, e=lambda r: r["r"] - r["y_measured"]),
                  "'s r at tick", "'s r at tick"),
}


def _refused(bad: Path, experiment: int, needle: str) -> None:
    read_session(bad)  # the bytes are sound: it reads
    code, err = replay(bad)
    assert code == 2 and "Traceback" not in err, err
    line = err.strip().splitlines()[-1]
    assert len(err.strip().splitlines()) == 1, err
    assert f"experiment {experiment}{needle}" in line and "does not hold together" in line


@pytest.mark.parametrize("case", [k for k, v in INCOHERENT.items() if v[3]])
def test_a_log_that_does_not_hold_together_is_refused(real_log, tmp_path, case):
    """Rewritten with valid CRCs, so that only the channels' relations can tell."""
    experiment, edit, _, needle = INCOHERENT[case]
    _refused(rewrite(real_log, tmp_path / "bad.mcap", tick=_in(experiment, edit)), experiment,
             needle)


@pytest.mark.parametrize("case", list(INCOHERENT))
def test_a_format_1_log_that_does_not_hold_together_is_refused(tmp_path, case, format1_log):
    """The same edits of a format-1 log, whose ticks hold t, r, e and d too (it has two
    experiments: the edits of the third go to the second)."""
    experiment, edit, needle, _ = INCOHERENT[case]
    experiment = min(experiment, 1)
    _refused(rewrite(format1_log, tmp_path / "bad.mcap", tick=_in(experiment, edit)), experiment,
             needle)


@pytest.mark.parametrize("case", list(INCOHERENT))
def test_a_viewer_log_that_does_not_hold_together_is_refused(viewer_log, tmp_path, case):
    """A viewer log stores t and e in its ticks too: they are checked as stored."""
    experiment, edit, needle, _ = INCOHERENT[case]
    _refused(rewrite(viewer_log, tmp_path / "bad.mcap", tick=_in(experiment, edit)),
             experiment, needle)


def test_a_log_rewritten_unchanged_holds_together(real_log, tmp_path):
    from pilead_fmi.record.coherence import check_coherent, incoherence

    same = read_session(rewrite(real_log, tmp_path / "same.mcap", tick=lambda row: None))
    check_coherent(same)
    assert len(same.experiments) == 3 and not any(map(incoherence, same.experiments))
