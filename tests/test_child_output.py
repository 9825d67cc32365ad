"""What code in a supervised child prints reaches the supervisor line by line while the
child runs: Python's print (an FMU written in Python, as pythonfmu exports them) and the C
library's printf without fflush (a solver's banner), in a user's environment where both
are block-buffered in a pipe."""

from __future__ import annotations

import os
import threading
import time

from pilead_fmi.supervise import Child

ENTRY = """
import ctypes
from pilead_fmi.supervise import serve

def say(payload, beat):
    ctypes.CDLL(None).printf(b"from C printf\\n")  # no fflush, as many FMUs do
    print("from Python print")
    return 1

serve({"say": say})
"""


def test_prints_in_the_child_arrive_while_it_runs(monkeypatch):
    monkeypatch.delenv("PYTHONUNBUFFERED", raising=False)  # the child inherits our env
    read, write = os.pipe()
    lines: list[bytes] = []

    def pump() -> None:
        with open(read, "rb") as f:
            lines.extend(f)

    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    child = Child(ENTRY, stderr=write)
    child.start()
    os.close(write)
    try:
        assert child.call("say", None, 30.0) == 1
        deadline = time.monotonic() + 10
        while len(lines) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert sorted(lines) == [b"from C printf\n", b"from Python print\n"]  # before it ends
    finally:
        child.close()
    thread.join(5)


def test_a_chatty_fmus_first_and_last_lines_are_kept():
    """Of an FMU that prints a line a step, the log keeps the beginning (its banner, its
    initialisation) and the end (what led to an error), and counts what lies between."""
    from pilead_fmi.plant_process import OUTPUT_LINES, _Output

    out = _Output()
    n = 3 * OUTPUT_LINES
    with os.fdopen(out.write_fd, "w") as w:
        w.write("".join(f"line {k}\n" for k in range(n)))
    out._thread.join(timeout=10)
    lines = out.drain()
    half = OUTPUT_LINES // 2
    assert lines[0] == "line 0" and lines[half - 1] == f"line {half - 1}"
    assert lines[half] == f"({n - OUTPUT_LINES} more lines of FMU output not kept)"
    assert lines[-1] == f"line {n - 1}" and len(lines) == OUTPUT_LINES + 1


def test_the_last_words_stop_at_a_crash_report_and_come_escaped():
    """The pump reads blocks: the FMU's last lines before faulthandler's report are its
    tail, whatever block they came in, and they come escaped."""
    from pilead_fmi.plant_process import _Output

    out = _Output()
    with os.fdopen(out.write_fd, "wb") as w:
        w.write(b"".join(b"x" * 99 + b"\n" for _ in range(5000)))
        w.write(b"\x1b[31msolver: singular matrix\x1b[0m\nlast \xe2\x80\xae word\n")
        w.write(b"Fatal Python error: Segmentation fault\n\nCurrent thread:\n")
    out._thread.join(timeout=10)
    assert out.tail == ["x" * 99, "\\x1b[31msolver: singular matrix\\x1b[0m",
                        "last \\u202e word"]
    lines = out.drain()
    assert lines[-1] == "Current thread:" and "\u202e" not in "".join(lines)


def test_a_child_whose_supervisor_is_gone_leaves_without_a_traceback(tmp_path):
    """Its answer meets a broken pipe (the supervisor was killed, or closed its end): the
    child leaves at once, saying nothing on the terminal that is no longer the batch's."""
    import subprocess

    err = tmp_path / "stderr"
    with open(err, "wb") as f:
        child = Child("import time\nfrom pilead_fmi.supervise import serve\n"
                      "serve({'nap': lambda p, beat: time.sleep(0.5) or 1})",
                      stderr=f.fileno())
        child.start()
    child.wait_ready()
    assert child.proc is not None and child.proc.stdin is not None
    from pilead_fmi.supervise import send

    send(child.proc.stdin.fileno(), ("nap", None))
    child.proc.stdout.close()  # what a dead supervisor leaves: nobody reads the answer
    try:
        child.proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        child.kill()
        raise
    assert "Traceback" not in err.read_text() and "BrokenPipe" not in err.read_text()


def test_a_chatty_fmus_log_is_bounded_at_the_source(faulty, caplog):
    """An FMU that logs a message at every step (through its FMI logger callback) keeps the
    first and last KEEP of an experiment and a count of the rest: bounded in C, where the
    callback is (pilead_fmi.fmu_log), before any decoding or escaping."""
    import logging

    import numpy as np

    from pilead_fmi import fmu_log
    from pilead_fmi.loop import play
    from pilead_fmi.plant import Plant

    n = 3000
    with Plant(faulty, "u", "y", start_values={"step_log": 1.0}) as plant:
        assert plant.fmi.native_log is not None  # the C callback, not Python's
        plant.reset()
        plant.flush_log()
        caplog.clear()
        with caplog.at_level(logging.DEBUG, logger="pilead_fmi.plant"):
            play(plant, np.full(n, 0.5), np.zeros(n))
            plant.flush_log()
    said = [r.getMessage() for r in caplog.records if r.name == "pilead_fmi.plant"]
    steps = [m for m in said if "[logDebug] commanded u = 0.5 V at t = " in m]
    assert len(steps) == 2 * fmu_log.KEEP
    assert steps[0].endswith("at t = 0 s") and steps[-1].endswith(f"at t = {(n - 1) * 1e-4:.4g} s")
    assert any(f"{n - 2 * fmu_log.KEEP} more log messages not kept" in m for m in said)
