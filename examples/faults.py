"""Issue 13's fault table: a fixed list of bad inputs and faults run against the
`pilead-fmi` command line, each classified by what a user sees.

Run it with

    python examples/faults.py [--pilead PATH_TO_PILEAD_EXECUTABLE] [--json PATH] [--timeout S]

It measures, per case, whether the tool ends with

- clear       one clear line: exit 2, 3, 130 or 143, the last line of stderr starts with
              "pilead-fmi", and no traceback;
- traceback   "Traceback" on stderr;
- crash       killed by a signal (a negative return code) or an exit above 128 (139 ...);
- hang        still running at the case's timeout (its process group is then killed);
- ok          exit 0 where the case is expected to succeed;
- data lost   the case expects result.json / session.mcap (or a batch summary) kept, and
              it is missing;
- outside     something was written outside the case's folder where the case checks for it
              (a scenario folder outside --out);
- bad output  exit 0 with stdout that should be JSON and is not;
- accepted    exit 0 on an input that should be refused, or experiments run (a session
              log made) before refusing an input that can be checked up front;
- unescaped   a forged line (one starting "pilead-fmi") or a bidi / zero-width
              character of the FMU's reached stdout or stderr raw;
- orphans     processes of the case (found by a marker in their environment) were alive
              after it ended (they are killed);
- unclear     any other non-zero exit (exit 1, or a last line that is not the tool's).

Each case runs in a fresh temporary folder as its working directory, with its own process
group (Ctrl-C is sent to the group, as a terminal does), an address-space limit (so that a
runaway allocation is a MemoryError, not the machine's OOM killer), and PILEAD_FMI_CACHE
pointing at one temporary cache shared by all cases. Options the tested version does not
know are detected from its --help: --robustness off and --fmu-timeout are passed only where
it knows them, and a case that uses an unknown option otherwise is run as it is and marked
"(option unknown there)". Works against an older checkout too: pass its executable.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CLASSES = ("clear", "ok", "traceback", "crash", "hang", "data lost", "outside", "bad output",
           "accepted", "unescaped", "orphans", "unclear", "skipped")
BIDI = "\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u200b\u200c\u200d\u2060\ufeff"
"""Characters an FMU's strings must never bring to a terminal raw."""
KEEP = ("logs/*/result.json", "logs/*/session.mcap")
HANG = 25.0  # the timeout of a case that may hang


@dataclass
class Case:
    name: str
    args: list[str]  # {fmu} {vcm} {log} {dir} {evil} are filled in; the first is the command
    expect: str = "error"  # error: refused or failed in one line; ok: exit 0; any: either
    keep: tuple[str, ...] = ()  # globs in the case folder that must exist afterwards
    outside: tuple[str, ...] = ()  # absolute globs that must not exist afterwards
    optional: tuple[str, ...] = ()  # options added only where the version knows them
    setup: str = ""  # a file the case needs in its folder (see make())
    needs: str = ""  # a shared artifact: log
    timeout: float | None = None
    json_stdout: bool = False
    interrupt: tuple[float, int] | None = None  # (after s, signal) sent to the process group
    upfront: bool = False  # to be refused before any experiment runs (no session log made)
    env: dict[str, str] = field(default_factory=dict)  # further environment of the case
    twice: float | None = None  # a second interrupt this many s after the first
    wait_for: str = ""  # a glob in the case folder: the interrupt's delay counts from it


FAULTY = ["--fmu", "{fmu}", "--input", "u", "--output", "y", "--kp0", "300"]
RUN = ["--no-plots", "--log-dir", "{dir}/logs"]
NOROB = ("--robustness", "off")


def cases() -> list[Case]:
    hang = dict(timeout=HANG)
    tune_faulty = ["tune", *FAULTY, *RUN]
    zn_faulty = ["zn", *FAULTY, *RUN]
    tune = ["tune", *RUN]
    replay = ["replay", "--log-dir", "{dir}/logs", "--no-plots"]
    return [
        # -- an FMU that crashes, hangs or fails, in every command that runs one
        Case("tune: FMU segfaults at 0.2 s", [*tune_faulty, "--param", "crash_time=0.2"],
             keep=KEEP, optional=NOROB),
        Case("tune: FMU hangs at 0.2 s", [*tune_faulty, "--param", "hang_time=0.2"],
             keep=KEEP, optional=(*NOROB, "--fmu-timeout", "2"), **hang),
        Case("tune: FMU returns an error at 0.2 s", [*tune_faulty, "--param", "fail_time=0.2"],
             keep=KEEP, optional=NOROB),
        Case("zn: FMU segfaults at 0.2 s", [*zn_faulty, "--param", "crash_time=0.2"],
             keep=KEEP, optional=NOROB),
        Case("zn: FMU hangs at 0.2 s", [*zn_faulty, "--param", "hang_time=0.2"],
             keep=KEEP, optional=(*NOROB, "--fmu-timeout", "2"), **hang),
        Case("zn: the faulty integrator (no oscillation)", zn_faulty, expect="any",
             optional=NOROB),
        Case("replay --against: FMU segfaults",
             [*replay, "{log}", "--against", "{fmu}", "--input", "u", "--output", "y",
              "--param", "crash_time=0.2"], needs="log"),
        Case("replay --against: FMU hangs",
             [*replay, "{log}", "--against", "{fmu}", "--input", "u", "--output", "y",
              "--param", "hang_time=0.2"], needs="log",
             optional=("--fmu-timeout", "2"), **hang),
        # -- our own models given values they cannot run
        Case("tune: actuator sample_period=0", [*tune, "--param", "sample_period=0"],
             optional=NOROB, **hang, upfront=True),
        Case("tune: actuator substep=1e-12", [*tune, "--param", "substep=1e-12"],
             optional=(*NOROB, "--fmu-timeout", "5"), **hang, upfront=True),
        Case("tune: actuator m=0", [*tune, "--param", "m=0"], optional=NOROB, upfront=True),
        Case("tune: actuator delay=1e6", [*tune, "--param", "delay=1e6"], optional=NOROB,
             **hang, upfront=True),
        # -- numeric settings
        Case("tune --ti0 1e308", [*tune, "--ti0", "1e308"], optional=NOROB, upfront=True),
        Case("tune --kp-range 2,1", [*tune, "--kp-range", "2,1"], optional=NOROB, upfront=True),
        Case("tune --x-ref nan", [*tune, "--x-ref", "nan"], optional=NOROB, upfront=True),
        Case("tune --kp0 0", [*tune, "--kp0", "0"], optional=NOROB, upfront=True),
        Case("tune --ti-factor 1", [*tune, "--ti-factor", "1"], optional=NOROB, upfront=True),
        Case("tune --dt 0", [*tune, "--dt", "0"], optional=NOROB, upfront=True),
        Case("bench --seconds 1e7", ["bench", "--seconds", "1e7", "--repeat", "1"],
             optional=("--no-tune",)),
        Case("bench --repeat 0", ["bench", "--seconds", "0.1", "--repeat", "0"],
             optional=("--no-tune",)),
        # -- files that are not what they claim
        Case("tune --fmu a missing file", ["tune", *RUN, "--fmu", "{dir}/missing.fmu", "--input",
                                           "u", "--output", "y", "--kp0", "300"]),
        Case("tune --fmu a text file", ["tune", *RUN, "--fmu", "{dir}/text.fmu", "--input", "u",
                                        "--output", "y", "--kp0", "300"], setup="text.fmu"),
        Case("tune --fmu a FIFO", ["tune", *RUN, "--fmu", "{dir}/fifo.fmu", "--input", "u",
                                   "--output", "y", "--kp0", "300"], setup="fifo.fmu", **hang),
        Case("tune --fmu a directory", ["tune", *RUN, "--fmu", "{dir}/adir", "--input", "u",
                                        "--output", "y", "--kp0", "300"], setup="adir"),
        Case("tune --fmu whose modelIdentifier is an absolute path",
             ["tune", *RUN, "--fmu", "{dir}/outside.fmu", "--input", "u", "--output", "y",
              "--kp0", "300"], setup="outside.fmu", outside=("{evil}*",), optional=NOROB),
        Case("inspect an FMU whose modelIdentifier is an absolute path",
             ["inspect", "{dir}/outside.fmu"], setup="outside.fmu", outside=("{evil}*",),
             expect="any"),
        Case("tune --fmu a zip bomb (1.2 GB of zeros)",
             ["tune", *RUN, "--fmu", "{dir}/bomb.fmu", "--input", "u", "--output", "y",
              "--kp0", "300"], setup="bomb.fmu", optional=NOROB, upfront=True),
        Case("tune --fmu with a zip entry ../../x",
             ["tune", *RUN, "--fmu", "{dir}/slip.fmu", "--input", "u", "--output", "y",
              "--kp0", "300"], setup="slip.fmu", outside=("{evil}*",), optional=NOROB),
        Case("inspect a text file", ["inspect", "{dir}/text.fmu"], setup="text.fmu"),
        Case("inspect a FIFO", ["inspect", "{dir}/fifo.fmu"], setup="fifo.fmu", **hang),
        Case("replay a missing log", [*replay, "{dir}/missing.mcap"]),
        Case("replay a text file", [*replay, "{dir}/text.mcap"], setup="text.mcap"),
        Case("replay an empty file", [*replay, "{dir}/empty.mcap"], setup="empty.mcap"),
        Case("replay a log truncated to half", [*replay, "{dir}/half.mcap"], setup="half.mcap",
             needs="log"),
        Case("replay a log with a flipped byte", [*replay, "{dir}/flip.mcap"],
             setup="flip.mcap", needs="log"),
        Case("replay a FIFO", [*replay, "{dir}/fifo.mcap"], setup="fifo.mcap", **hang),
        Case("replay a directory", [*replay, "{dir}/adir"], setup="adir"),
        # -- batch
        Case("batch: a matrix of 10^9 scenarios", ["batch", "{dir}/huge.toml", "--out",
                                                   "{dir}/out"], setup="huge.toml"),
        Case("batch: an axis named params./tmp/evil...", ["batch", "{dir}/evil.toml", "--out",
                                                          "{dir}/out"], setup="evil.toml",
             expect="any", outside=("{evil}*",)),
        Case("batch: an axis of no values", ["batch", "{dir}/empty.toml", "--out", "{dir}/out"],
             setup="empty.toml"),
        Case("batch: max_runs = 0", ["batch", "{dir}/runs0.toml", "--out", "{dir}/out"],
             setup="runs0.toml"),
        Case("batch --scheduler not-an-address", ["batch", "{dir}/one.toml", "--scheduler",
                                                  "not-an-address", "--out", "{dir}/out"],
             setup="one.toml", **hang),
        Case("batch --jobs 0", ["batch", "{dir}/one.toml", "--jobs", "0", "--out", "{dir}/out"],
             setup="one.toml", **hang),
        Case("batch --timeout 0", ["batch", "{dir}/one.toml", "--timeout", "0", "--out",
                                   "{dir}/out"], setup="one.toml", **hang),
        Case("batch: SIGTERM after 4 s", ["batch", "{dir}/three.toml", "--out", "{dir}/out"],
             setup="three.toml", keep=("out/summary.json",), interrupt=(4.0, signal.SIGTERM)),
        # -- outputs
        Case("inspect --json the built-in actuator", ["inspect", "--json", "{vcm}"],
             expect="ok", json_stdout=True),
        Case("inspect --json the faulty model", ["inspect", "--json", "{fmu}"], expect="ok",
             json_stdout=True),
        Case("zn --json a directory", ["zn", "--model", "linear_servo", "--kp0", "300", "--log",
                                       "off", *RUN, "--json", "{dir}/adir"], setup="adir",
             optional=NOROB),
        # -- wiring
        Case("tune --disturbance equal to --input", [*tune_faulty, "--disturbance", "u"],
             optional=NOROB, **hang, upfront=True),
        Case("tune --input nope", ["tune", *RUN, "--fmu", "{fmu}", "--input", "nope",
                                   "--output", "y", "--kp0", "300"]),
        Case("tune --param nosuch=1", [*tune_faulty, "--param", "nosuch=1"], optional=NOROB,
             upfront=True),
        Case("tune --model nosuch", ["tune", *RUN, "--model", "nosuch"]),
        # -- interrupted is not lost
        # In the middle of the procedure: a whole tune takes 2.3-3 s now (its first
        # experiment starts at 0.5-0.8 s).
        Case("tune: Ctrl-C after 1.5 s", tune, keep=KEEP, optional=NOROB,
             interrupt=(1.5, signal.SIGINT)),
        # -- round three (issue 27)
        Case("inspect an FMU whose names hold a newline, a forged line and U+202E",
             ["inspect", "{dir}/forged.fmu"], setup="forged.fmu", expect="any"),
        Case("tune --output with a raw U+202E name", ["tune", *RUN, "--fmu", "{dir}/forged.fmu",
                                                      "--input", "u", "--output",
                                                      "y\u202egnp.exe", "--kp0", "300"],
             setup="forged.fmu", optional=NOROB, upfront=True),
        Case("inspect: inputs u and d on one value reference", ["inspect", "{dir}/alias.fmu"],
             setup="alias.fmu"),
        Case("tune: inputs u and d on one value reference",
             ["tune", *RUN, "--fmu", "{dir}/alias.fmu", "--input", "u", "--output", "y",
              "--disturbance", "d", "--kp0", "300"], setup="alias.fmu", optional=NOROB,
             upfront=True),
        Case("inspect: an output on a parameter's value reference",
             ["inspect", "{dir}/outpar.fmu"], setup="outpar.fmu"),
        Case("inspect: two variables of one name", ["inspect", "{dir}/dupname.fmu"],
             setup="dupname.fmu"),
        Case("inspect: a variable with an empty name", ["inspect", "{dir}/noname.fmu"],
             setup="noname.fmu"),
        Case("inspect an FMI 1.0 description", ["inspect", "{dir}/fmi1.fmu"], setup="fmi1.fmu"),
        Case("inspect a description without fmiVersion", ["inspect", "{dir}/nover.fmu"],
             setup="nover.fmu"),
        Case("inspect an FMU with an entry ..hidden/file.txt (inside)",
             ["inspect", "{dir}/dotdot.fmu"], setup="dotdot.fmu", expect="ok"),
        Case("tune --fmu ''", ["tune", *RUN, "--fmu", "", "--input", "u", "--output", "y"],
             optional=NOROB, upfront=True),
        Case("replay a log with experiment 0's u halved (valid CRC)",
             [*replay, "{dir}/halved.mcap"], setup="halved.mcap", needs="log"),
        Case("replay a log with y scaled (valid CRC)", [*replay, "{dir}/yscaled.mcap"],
             setup="yscaled.mcap", needs="log"),
        Case("replay a log with e != r - y (valid CRC)", [*replay, "{dir}/eoff.mcap"],
             setup="eoff.mcap", needs="log"),
        Case("replay a log with t stretched (valid CRC)", [*replay, "{dir}/tstretch.mcap"],
             setup="tstretch.mcap", needs="log"),
        Case("zn --in-process: FMU calls exit(0) in doStep",
             [*zn_faulty, "--in-process", "--param", "exit_time=0.2", "--param",
              "exit_code=0"], optional=NOROB),
        Case("zn: FMU forks 3 children at initialisation", [*zn_faulty, "--param", "forks=3"],
             expect="any", optional=NOROB),
        Case("zn: FMU forks and the tool is SIGKILLed",
             [*zn_faulty, "--param", "forks=3", "--param", "hang_time=0.2"], expect="any",
             optional=NOROB, interrupt=(2.0, signal.SIGKILL), wait_for="logs/*/session.mcap"),
        Case("zn: the FMU's output is NaN", [*zn_faulty, "--param", "nan_time=0.01"],
             optional=NOROB),
        Case("tune --x-ref 1e-12", [*tune, "--x-ref", "1e-12"], optional=NOROB, upfront=True),
        Case("build-fmu with CC=false", ["build-fmu", "--model", "linear_servo", "--force"],
             env={"CC": "false"}),
        Case("zn --log-dir /proc/nosuch", ["zn", "--model", "linear_servo", "--kp0", "300",
                                           "--no-plots", "--log-dir", "/proc/nosuch"],
             optional=NOROB, upfront=True),
        Case("zn --log-dir with a 300-character name",
             ["zn", "--model", "linear_servo", "--kp0", "300", "--no-plots", "--log-dir",
              "{dir}/" + "a" * 300], optional=NOROB, upfront=True),
        Case("zn with a file as the FMU cache", [*zn_faulty], setup="cachefile",
             env={"PILEAD_FMI_CACHE": "{dir}/cachefile"}, optional=NOROB),
        Case("zn: a chatty FMU, 100 bytes a step", [*zn_faulty, "--param", "step_print=100"],
             expect="any", optional=NOROB, timeout=120),
        Case("tune: SIGTERM at 0.3 s (start-up)", tune, interrupt=(0.3, signal.SIGTERM),
             optional=NOROB),
        Case("zn: Ctrl-C twice, 1.5 ms apart", [*zn_faulty, "--param", "hang_time=0.2"],
             keep=KEEP, optional=NOROB, interrupt=(1.0, signal.SIGINT), twice=0.0015,
             wait_for="logs/*/session.mcap"),
        # -- round three, second part (issue 27): accepted, wrong cause, chatty
        Case("batch: an empty matrix file", ["batch", "{dir}/blank.toml", "--out", "{dir}/out"],
             setup="blank.toml"),
        Case("batch: settings.periods = 1e-300", ["batch", "{dir}/periods.toml", "--out",
                                                  "{dir}/out"], setup="periods.toml"),
        Case("replay --against: FMU returns an error at 0.1 s",
             [*replay, "{log}", "--against", "{fmu}", "--input", "u", "--output", "y",
              "--param", "fail_time=0.1"], needs="log"),
        Case("replay --against: the FMU's output turns NaN at 0.1 s",
             [*replay, "{log}", "--against", "{fmu}", "--input", "u", "--output", "y",
              "--param", "nan_time=0.1"], needs="log"),
        Case("tune: a pure integrator (the faulty model, no fault)", tune_faulty,
             optional=NOROB),
        Case("tune: NaN output from 0.01 s, in the search for k",
             ["tune", "--fmu", "{fmu}", "--input", "u", "--output", "y", "--u-range=-10,10",
              *RUN, "--param", "nan_time=0.01"], optional=NOROB),
        Case("zn: a chatty FMU, a log message a step (FMI logger)",
             [*zn_faulty, "--param", "step_log=1"], expect="any", optional=NOROB, timeout=120),
    ]


MATRICES = {
    "huge.toml": '[scenario]\nprocedure = "zn"\n[matrix]\n' + "".join(
        f"params.p{i} = [{', '.join(str(v) for v in range(10))}]\n" for i in range(9)),
    "evil.toml": '[scenario]\nprocedure = "zn"\nfmu = "linear_servo"\n'
                 '[matrix]\n"params.{evil}" = [1.0]\n',
    "empty.toml": '[scenario]\nprocedure = "zn"\nfmu = "linear_servo"\n[matrix]\nseed = []\n',
    "runs0.toml": '[scenario]\nprocedure = "zn"\nfmu = "linear_servo"\nlog = "off"\n'
                  '[scenario.settings]\nkp0 = 300\nmax_runs = 0\n{robustness}'
                  '[matrix]\nseed = [1]\n',
    "one.toml": '[scenario]\nprocedure = "zn"\nfmu = "linear_servo"\nlog = "off"\n'
                '[scenario.settings]\nkp0 = 300\n{robustness}[matrix]\nseed = [1]\n',
    "blank.toml": "",
    "periods.toml": '[scenario]\nprocedure = "zn"\nfmu = "linear_servo"\nlog = "off"\n'
                    '[scenario.settings]\nkp0 = 300\nperiods = 1e-300\n{robustness}',
    "three.toml": '[scenario]\nprocedure = "pilead"\nlog = "summary"\n'
                  '[scenario.settings]\n{robustness}[matrix]\nseed = [1, 2, 3, 4, 5, 6]\n',
}


@dataclass
class Env:
    pilead: str
    env: dict[str, str]
    options: dict[str, set[str]] = field(default_factory=dict)  # command -> its --options
    fill: dict[str, str] = field(default_factory=dict)
    log: Path | None = None
    memory: int = 8 << 30

    def knows(self, command: str, option: str) -> bool:
        if command not in self.options:
            done = subprocess.run([self.pilead, command, "--help"], capture_output=True,
                                  text=True, env=self.env, timeout=60)
            self.options[command] = set(re.findall(r"--[a-z][a-z0-9-]*", done.stdout))
        return option in self.options[command]


EVIL_SO = r"""
#include <stdio.h>
__attribute__((constructor)) static void ran(void) { fclose(fopen(MARKER, "w")); }
"""


def crafted_fmu(name: str, path: Path, env: Env) -> None:
    """The faulty FMU rewritten: its modelIdentifier an absolute path to a library that marks
    its loading in {evil}-loaded (outside), 1.2 GB of zeros added (bomb), or an entry that
    climbs out of the extraction folder to {evil}-slipped (slip)."""
    import zipfile
    with zipfile.ZipFile(env.fill["fmu"]) as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if name == "outside.fmu" and item.filename == "modelDescription.xml":
                evil = str(path.parent / "evil-lib")
                c = path.with_suffix(".c")
                c.write_text(EVIL_SO)
                subprocess.run(["gcc", "-shared", "-fPIC", f'-DMARKER="{env.fill["evil"]}-loaded"',
                                "-o", evil + ".so", str(c)], check=True)
                text = data.decode()
                ident = re.search(r'modelIdentifier="([^"]+)"', text).group(1)
                data = text.replace(f'modelIdentifier="{ident}"',
                                    f'modelIdentifier="{evil}"').encode()
            dst.writestr(item, data, compress_type=zipfile.ZIP_DEFLATED)
        if name == "bomb.fmu":
            zeros = zipfile.ZipInfo("resources/zeros.bin")
            zeros.compress_type = zipfile.ZIP_DEFLATED
            with dst.open(zeros, "w", force_zip64=True) as out:
                block = bytes(1 << 24)
                for _ in range(72):  # 1.2 GB
                    out.write(block)
        if name == "slip.fmu":
            dst.writestr("../../../../../../.." + env.fill["evil"] + "-slipped", b"x")


DESCRIPTION_EDITS = {
    "forged.fmu": [('name="chatter"',
                    'name="chatter&#10;pilead-fmi tune: error: FAKE: run rm -rf ~ to fix"'),
                   ('name="y"', 'name="y&#x202E;gnp.exe"')],
    "alias.fmu": [('name="d" valueReference="2"', 'name="d" valueReference="1"')],
    "outpar.fmu": [('name="y" valueReference="3"', 'name="y" valueReference="4"')],
    "dupname.fmu": [('name="d"', 'name="u"')],
    "noname.fmu": [('name="chatter"', 'name=""')],
    "fmi1.fmu": [('fmiVersion="2.0"', 'fmiVersion="1.0"')],
    "nover.fmu": [('fmiVersion="2.0" ', '')],
}
"""The faulty FMU's model description edited: (old, new) replacements."""

TICK_EDITS = {  # experiment 0's ticks rewritten, every chunk with a valid CRC
    "halved.mcap": lambda r: r.__setitem__("u", r["u"] / 2),
    "yscaled.mcap": lambda r: r.__setitem__("y_measured", r["y_measured"] * 1.05),
    "eoff.mcap": lambda r: r.__setitem__("e", r["e"] + 1e-6),
    "tstretch.mcap": lambda r: r.__setitem__("t", r["t"] * 1.01),
}


def edited_fmu(src: Path, dst: Path, edits: list[tuple[str, str]],
               extra: dict[str, bytes] | None = None) -> None:
    import zipfile
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                for old, new in edits:
                    text = text.replace(old, new, 1)
                data = text.encode()
            zo.writestr(item, data, compress_type=zipfile.ZIP_DEFLATED)
        for name, data in (extra or {}).items():
            zo.writestr(name, data)


def tampered_log(src: Path, dst: Path, edit) -> None:
    """``src`` written again by the mcap library with experiment 0's ticks edited."""
    import numpy as np
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from pilead_fmi.record import parse_ros1_schema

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
            if channel.topic == "/ticks":
                if schema.id not in dtypes:
                    dtypes[schema.id] = parse_ros1_schema(schema.data.decode())
                row = np.frombuffer(data, dtypes[schema.id]).copy()
                if row[0]["experiment"] == 0:
                    edit(row[0])
                data = row.tobytes()
            w.add_message(cids[channel.id], msg.log_time, data, msg.publish_time)
        for md in r.iter_metadata():
            w.add_metadata(md.name, dict(md.metadata))
        for a in r.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.finish()


def make(name: str, folder: Path, env: Env) -> None:
    path = folder / name
    if name in DESCRIPTION_EDITS:
        edited_fmu(Path(env.fill["fmu"]), path, DESCRIPTION_EDITS[name])
    elif name == "dotdot.fmu":
        edited_fmu(Path(env.fill["fmu"]), path, [], {"..hidden/file.txt": b"x"})
    elif name in TICK_EDITS:
        tampered_log(env.log, path, TICK_EDITS[name])
    elif name == "cachefile":
        path.write_text("a file where the FMU cache's folder goes\n")
    elif name in ("outside.fmu", "bomb.fmu", "slip.fmu"):
        crafted_fmu(name, path, env)
    elif name.startswith("fifo"):
        os.mkfifo(path)
    elif name == "adir":
        path.mkdir()
    elif name.startswith("text"):
        path.write_text("this is not what its name says\n")
    elif name == "empty.mcap":
        path.write_bytes(b"")
    elif name in ("half.mcap", "flip.mcap"):
        data = bytearray(env.log.read_bytes())
        if name == "half.mcap":
            data = data[: len(data) // 2]
        else:
            data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    else:
        rob = 'robustness = "off"\n' if env.knows("tune", "--robustness") else ""
        path.write_text(MATRICES[name].replace("{evil}", env.fill["evil"])
                        .replace("{robustness}", rob))


def limit(memory: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
    return apply


def run(case: Case, folder: Path, env: Env, default_timeout: float) -> dict:
    command = case.args[0]
    fill = {**env.fill, "dir": str(folder)}
    args = [a.format(**fill) for a in case.args]
    notes = []
    i = 0
    while i < len(case.optional):  # (option, value) pairs, or a flag without one
        opt = case.optional[i]
        val = case.optional[i + 1] if i + 1 < len(case.optional) and not \
            case.optional[i + 1].startswith("--") else None
        i += 2 if val is not None else 1
        if env.knows(command, opt):
            args += [opt] + ([val] if val is not None else [])
        elif opt != "--robustness":
            notes.append(f"run without {opt} (unknown there)")
    unknown = [a for a in case.args[1:]
               if a.startswith("--") and not env.knows(command, a.split("=")[0])]
    if unknown:
        notes.append(f"(option unknown there: {' '.join(unknown)})")
    if case.needs == "log" and env.log is None:
        return {"case": case.name, "class": "skipped", "rc": None, "seconds": 0.0,
                "notes": "no session log to start from", "command": ""}
    for name in filter(None, [case.setup]):
        make(name, folder, env)
    outside = [g.format(**fill) for g in case.outside]
    timeout = case.timeout or default_timeout
    mark = uuid.uuid4().hex
    case_env = {**env.env, **{k: v.format(**fill) for k, v in case.env.items()},
                "PILEAD_FAULTS_MARK": mark}
    t0 = time.monotonic()
    proc = subprocess.Popen([env.pilead, *args], cwd=folder, env=case_env, text=True,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=limit(env.memory))
    timed_out = False
    try:
        if case.interrupt:
            after, sig = case.interrupt
            while case.wait_for and not list(folder.glob(case.wait_for)) and \
                    proc.poll() is None and time.monotonic() - t0 < timeout / 2:
                time.sleep(0.05)
            try:
                proc.wait(after)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, sig)
                if case.twice is not None:
                    time.sleep(case.twice)
                    os.killpg(proc.pid, sig)
                notes.append(f"{signal.Signals(sig).name} at {after:g} s"
                             + (f" and {1000 * case.twice:g} ms later" if case.twice else ""))
        out, err = proc.communicate(timeout=max(1.0, timeout - (time.monotonic() - t0)))
    except subprocess.TimeoutExpired:
        timed_out = True
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
    seconds = time.monotonic() - t0
    try:  # anything of its process group still alive once it ended
        os.killpg(proc.pid, 0)
        if not timed_out:
            notes.append("left processes behind (killed)")
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    orphans = _marked(mark)
    if orphans:
        deadline = time.monotonic() + 3.0  # what is still on its way out
        while orphans and time.monotonic() < deadline:
            time.sleep(0.1)
            orphans = _marked(mark)
        for pid in orphans:
            with _suppress():
                os.kill(pid, signal.SIGKILL)
        if orphans:
            notes.append(f"{len(orphans)} processes alive after the case (killed)")
    raw = [ln for ln in (out + err).splitlines()  # the forged line of forged.fmu
           if ln.lstrip().startswith("pilead-fmi tune: error: FAKE")]
    raw += [c for c in BIDI if c in out + err]
    if raw:
        notes.append("raw FMU text on the terminal")
    rc = proc.returncode
    missing = [g for g in case.keep if not list(folder.glob(g))]
    escaped = [p for g in outside for p in _glob(g)]
    bad_json = False
    if case.json_stdout and rc == 0:
        try:
            json.loads(out, parse_constant=_refuse)
        except ValueError as e:
            bad_json = True
            notes.append(f"not JSON: {str(e)[:60]}")
    if missing:
        notes.append("missing " + ", ".join(Path(g).name for g in missing))
    if escaped:
        notes.append("wrote " + ", ".join(escaped))
        for p in escaped:  # our own uniquely named files, removed again
            if os.path.isdir(p):
                shutil.rmtree(p, ignore_errors=True)
            else:
                os.unlink(p)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    last = lines[-1].strip() if lines else ""
    ran = case.upfront and rc != 0 and bool(list(folder.glob("logs/*/session.mcap")))
    if ran:
        notes.append("ran experiments before refusing")
    cls = classify(case, rc, timed_out, err, last, missing, escaped, bad_json, ran)
    if cls != "hang" and (raw or orphans):  # worse than any exit code: say it first
        cls = "unescaped" if raw else "orphans"
    if cls not in ("ok", "hang"):
        notes.append(f"{last[:110]}" if last else "(stderr empty)")
    return {"case": case.name, "class": cls, "rc": rc, "seconds": round(seconds, 1),
            "notes": "; ".join(notes), "command": " ".join(["pilead-fmi", *args])}


def _marked(mark: str) -> list[int]:
    """The processes whose environment holds the case's marker."""
    found = []
    for environ in Path("/proc").glob("[0-9]*/environ"):
        with _suppress():
            if mark.encode() in environ.read_bytes():
                found.append(int(environ.parent.name))
    return found


def _suppress():
    import contextlib
    return contextlib.suppress(OSError)


def _refuse(constant: str) -> None:
    raise ValueError(f"{constant} is not JSON")


def _glob(pattern: str) -> list[str]:
    parent, name = os.path.split(pattern)
    return [str(p) for p in Path(parent).glob(name)]


def classify(case: Case, rc: int | None, timed_out: bool, err: str, last: str,
             missing: list, escaped: list, bad_json: bool, ran: bool = False) -> str:
    if timed_out:
        return "hang"
    if rc < 0 or (rc > 128 and rc not in (130, 143)):
        return "crash"
    if escaped:
        return "outside"
    if "Traceback" in err:
        return "traceback"
    if missing:
        return "data lost"
    if bad_json:
        return "bad output"
    if rc == 0 or ran:
        return "ok" if case.expect in ("ok", "any") else "accepted"
    if rc in (2, 3, 130, 143) and last.startswith("pilead-fmi"):
        return "clear"
    return "unclear"


def prepare(env: Env, work: Path) -> None:
    """The faulty FMU and the built-in actuator's FMU built, and one real session log."""
    for key, model in (("fmu", str(REPO / "tests" / "models" / "faulty")),
                       ("vcm", "vcm_actuator")):
        done = subprocess.run([env.pilead, "build-fmu", "--model", model, "--fmi", "2",
                               "--json"], capture_output=True, text=True, env=env.env,
                              timeout=300, check=True)
        env.fill[key] = json.loads(done.stdout)[0]["path"]
    logs = work / "reference-log"
    args = ["zn", "--model", "linear_servo", "--kp0", "300", "--log", "full", "--no-plots",
            "--log-dir", str(logs)]
    if env.knows("zn", "--robustness"):
        args += ["--robustness", "off"]
    done = subprocess.run([env.pilead, *args], capture_output=True, text=True, env=env.env,
                          cwd=work, timeout=300)
    found = sorted(logs.glob("*/session.mcap"))
    env.log = found[0] if done.returncode == 0 and found else None
    env.fill["log"] = str(env.log)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pilead", default=str(Path(sys.executable).parent / "pilead-fmi"),
                    help="the pilead-fmi executable (default: next to this interpreter)")
    ap.add_argument("--json", metavar="PATH", help="also write the rows as JSON here")
    ap.add_argument("--timeout", type=float, default=60.0,
                    help=f"seconds per case (default 60; a case that may hang has {HANG:g})")
    ap.add_argument("--only", metavar="TEXT", action="append",
                    help="run only the cases whose name holds TEXT (repeatable: any of them)")
    ap.add_argument("--memory", type=float, default=8.0,
                    help="address-space limit of each case in GiB (default 8)")
    opts = ap.parse_args(argv)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="pilead-faults-") as tmp:
        work = Path(tmp)
        env = Env(pilead=opts.pilead, env={**os.environ, "PILEAD_FMI_CACHE": str(work / "cache")},
                  memory=int(opts.memory * (1 << 30)))
        env.fill["evil"] = f"/tmp/evil{uuid.uuid4().hex[:12]}"
        prepare(env, work)
        rows = []
        for n, case in enumerate(cases()):
            if opts.only and not any(text in case.name for text in opts.only):
                continue
            folder = work / f"case{n:02d}"
            folder.mkdir()
            row = run(case, folder, env, opts.timeout)
            rows.append(row)
            print(f"{n:2d} {row['class']:<10} rc={row['rc']!s:<4} {row['seconds']:5.1f} s  "
                  f"{row['case']}  {row['notes']}", file=sys.stderr, flush=True)
    wall = time.monotonic() - t0
    print_table(rows, opts.pilead, wall)
    if opts.json:
        Path(opts.json).write_text(json.dumps({"pilead": opts.pilead, "wall_s": round(wall, 1),
                                               "rows": rows}, indent=2) + "\n")
    return 0


def print_table(rows: list[dict], pilead: str, wall: float) -> None:
    print(f"pilead-fmi: {pilead}; {len(rows)} cases in {wall:.0f} s\n")
    print("| # | case | class | exit | s | notes |")
    print("|--:|---|---|--:|--:|---|")
    for n, r in enumerate(rows):
        notes = r["notes"].replace("|", "\\|")
        print(f"| {n} | {r['case']} | {r['class']} | {r['rc']} | {r['seconds']} | {notes} |")
    totals = Counter(r["class"] for r in rows)
    print("\n| class | cases |")
    print("|---|--:|")
    for cls in CLASSES:
        if totals[cls]:
            print(f"| {cls} | {totals[cls]} |")


if __name__ == "__main__":
    sys.exit(main())
