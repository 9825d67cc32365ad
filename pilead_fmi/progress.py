"""The progress display: a session's experiments and decisions on stderr as they happen."""

from __future__ import annotations

import logging
import shutil
import sys
import time
from typing import TextIO

from .loop import Experiment
from .session import Run
from .text import one_line

__all__ = ["TerminalProgress", "terminal_width"]


def terminal_width(fallback: int = 80) -> int:
    """The terminal's columns now (it may have been resized since the last line)."""
    return shutil.get_terminal_size((fallback, 24)).columns


class TerminalProgress:
    """A session's progress on stderr, so that a slow plant never runs in silence.

    On a terminal one status line, rewritten as experiments run and cut to the terminal's
    width (a wrapped line cannot be rewritten), and each decision on one line of that width
    (the whole of it is in the result's ``decisions`` and the session log); elsewhere (CI, a
    pipe, ``| tee``) one line per experiment as it ends, and every decision in full.

    Parameters
    ----------
    stream : text stream, optional
        Where to write (default stderr).
    enabled : bool or "warnings", optional
        False is silent (``--quiet``); None or True show the progress; "warnings" (replay,
        which reads rather than simulates) shows it on a terminal, and elsewhere only the
        warnings, as ``! message`` lines as tune writes them.
    unit : str
        The output's unit, for the reference positions.
    """

    def __init__(self, stream: TextIO | None = None, enabled: bool | str | None = None,
                 unit: str = "m"):
        self.stream = stream or sys.stderr
        self.enabled = enabled is not False
        self.live = self.enabled and self.stream.isatty()
        self.warnings_only = enabled == "warnings" and not self.live
        self.unit = unit
        self.start = time.monotonic()
        self._line = ""
        self._shown = 0  # the columns the status line holds on the terminal
        self.shortened = 0

    def width(self) -> int:
        """The columns a line may take: one less than the terminal's, so that the cursor
        never wraps."""
        return max(terminal_width() - 1, 20)

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()

    def _status(self, text: str) -> None:
        if self.live:
            shown = one_line(text, self.width())
            self._write("\r" + shown.ljust(self._shown))
            self._shown = len(shown)
        self._line = text

    def _clear(self) -> None:
        if self.live and self._shown:
            self._write("\r" + " " * self._shown + "\r")
        self._shown = 0
        self._line = ""

    def started(self, index: int, experiment: Experiment) -> None:
        c = experiment.controller
        what = f"{c.kind} Kp {c.Kp:.4g}" + (f" Ti {c.Ti:.4g} s" if c.Ti else "") \
            if c.kind != "relay" else f"relay d {c.d:.3g} h {c.h:.3g}"
        self._status(f"[{time.monotonic() - self.start:5.1f} s] #{index} "
                     f"{experiment.step or 'run'}: {what}, x_ref {experiment.x_ref:g} "
                     f"{self.unit}, {experiment.duration:.3g} s ...")

    def finished(self, run: Run) -> None:
        r = run.response
        self._status(self._line.rstrip(". ") + f" -> {r.verdict}"
                     + (f" {r.omega_osc:.3g} rad/s" if r.omega_osc else "")
                     + f", M {r.overshoot:.3g} %")
        if self.enabled and not self.live and not self.warnings_only:  # the line, once
            self._write(self._line + "\n")
            self._line = ""

    def note(self, message: str, level: int) -> None:
        if not self.enabled or (self.warnings_only and level < logging.WARNING):
            return
        line = self._line
        self._clear()
        mark = "!" if level >= logging.WARNING else "-"
        text = f"{mark} {message}"
        if self.live:
            short = one_line(text, self.width())
            self.shortened += short != text
            text = short
        self._write(text + "\n")
        if line and self.live:  # the status line comes back below the note
            self._status(line)

    def close(self) -> None:
        self._clear()
        if self.live and self.shortened:
            self._write(one_line(f"({self.shortened} note(s) shortened to the terminal's "
                                 "width: each in full in result.json's decisions and the "
                                 "session log)", self.width()) + "\n")
            self.shortened = 0
