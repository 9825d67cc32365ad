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
