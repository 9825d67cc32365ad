"""What recording costs: ``tune`` with ``--log full`` and ``--log summary`` against ``--log off``.

    .venv/bin/python examples/log_cost.py [REPEATS]

Runs the built-in plant's default ``tune`` REPEATS times at each level (interleaved, median
wall time, no plots), then writes that session's experiments once more with the recorder in
the foreground, to show the encoding cost that the background thread hides. The wall time
is what a user waits; it needs an otherwise idle machine with two cores or more, since the
writer runs beside the loop.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

from pilead_fmi import api
from pilead_fmi.record import SessionRecorder, read_session


def main(repeats: int = 5) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="pilead-log-cost-"))
    api.tune(log="off", plots=False, progress=False, log_dir=tmp)  # load the compiled caches
    times: dict[str, list[float]] = {"off": [], "summary": [], "full": []}
    cpu: dict[str, list[float]] = {k: [] for k in times}
    for _ in range(repeats):
        for level in times:
            t0, c0 = time.perf_counter(), time.process_time()
            out = api.tune(log=level, plots=False, progress=False, log_dir=tmp)
            times[level].append(time.perf_counter() - t0)
            cpu[level].append(time.process_time() - c0)
            if level == "full":
                full = out
    ticks = full.result["ticks"]
    med = {k: statistics.median(v) for k, v in times.items()}
    size = (full.folder / "session.mcap").stat().st_size
    print(f"{full.result['experiments']} experiments, {ticks} ticks; median of {repeats}: "
          + ", ".join(f"{k} {v:.3f} s" for k, v in med.items()))
    cpu_med = {k: statistics.median(v) for k, v in cpu.items()}
    for level in ("full", "summary"):
        print(f"--log {level}: {(med[level] - med['off']) / ticks * 1e6:+.3f} us wall time per "
              f"recorded tick against --log off (CPU time of all threads: "
              f"{(cpu_med[level] - cpu_med['off']) / ticks * 1e6:+.3f} us)")
    print(f"session.mcap: {size / 1e6:.1f} MB ({size / ticks:.1f} bytes a tick)")

    path = tmp / "foreground.mcap"
    t0 = time.perf_counter()
    rec = SessionRecorder(path, "full", background=False)
    for run in full.session.runs:
        rec.experiment(run)
    rec.close()
    t1 = time.perf_counter()
    print(f"encoding and writing in the foreground: {(t1 - t0) / ticks * 1e6:.3f} us a tick")
    t0 = time.perf_counter()
    read_session(path)
    print(f"read_session: {(time.perf_counter() - t0) / ticks * 1e6:.3f} us a tick")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
