"""Where the wall time of a `pilead-fmi tune` goes: one default tune in this process, the
calls to its plant's process and to its figure process timed from the outside.

Run it with

    python examples/timeline.py [TUNE OPTIONS ...]

It prints, in seconds from the start of this script:

- when the first experiment was sent to the plant's process (the start-up before it);
- the time spent inside the plant's process's calls (the loop, the reading of the traces,
  the hand-over) and between them in this process (the robustness' Monte-Carlo, the
  designs, the pickles for the figures);
- the tail after the last experiment, and the figure process's calls (the last one is
  Fig. 11, which the session waits for).

Only :meth:`pilead_fmi.supervise.Child.call` is wrapped; nothing of the tool is changed.
"""

from __future__ import annotations

import contextlib
import io
import sys
import time

T0 = time.perf_counter()

from pilead_fmi.plant_process import prestart  # noqa: E402

prestart()  # as the command line does, before its own imports

from pilead_fmi import cli, supervise  # noqa: E402

calls: list[tuple[str, float, float]] = []
_call = supervise.Child.call


def _timed(self, kind, payload, *args, **kwargs):
    t = time.perf_counter() - T0
    try:
        return _call(self, kind, payload, *args, **kwargs)
    finally:
        calls.append((kind, t, time.perf_counter() - T0))


supervise.Child.call = _timed


def main() -> int:
    with contextlib.redirect_stdout(io.StringIO()):  # the report's tables: not the point
        code = cli.main(["tune", "--quiet", *sys.argv[1:]])
    end = time.perf_counter() - T0
    runs = [c for c in calls if c[0] == "run"]
    draws = [c for c in calls if c[0] == "draw"]
    if not runs:
        print("no experiment ran", file=sys.stderr)
        return code or 1
    inside = sum(e - s for _, s, e in runs)
    between = sum(b[1] - a[2] for a, b in zip(runs, runs[1:], strict=False))
    print(f"first experiment sent at      {runs[0][1]:6.3f} s")
    print(f"{len(runs)} experiments: in the plant's process {inside:6.3f} s, "
          f"in this one between them {between:6.3f} s")
    print(f"last experiment back at       {runs[-1][2]:6.3f} s")
    for _, s, e in draws:
        print(f"figure process: drawing from  {s:6.3f} to {e:6.3f} s ({e - s:.3f} s)")
    print(f"session done at               {end:6.3f} s (tail {end - runs[-1][2]:.3f} s)")
    return code


if __name__ == "__main__":
    sys.exit(main())
