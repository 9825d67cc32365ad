"""The progress display: a session's experiments and decisions on stderr as they happen."""

from __future__ import annotations

import logging
import sys
import time
from typing import TextIO

from .loop import Experiment
from .session import Run

__all__ = ["TerminalProgress"]


class TerminalProgress:
    """A session's progress on stderr, so that a slow plant never runs in silence.

    On a terminal one status line, rewritten as experiments run; elsewhere (CI, a pipe, ``|
    tee``) one line per experiment as it ends. Decisions are lines on either.

    Parameters
    ----------
    stream : text stream, optional
        Where to write (default stderr).
    enabled : bool, optional
        False is silent (``--quiet``); None or True show the progress.
    unit : str
        The output's unit, for the reference positions.
    """

    WIDTH = 110

    def __init__(self, stream: TextIO | None = None, enabled: bool | None = None,
                 unit: str = "m"):
        self.stream = stream or sys.stderr
        self.enabled = enabled is not False
        self.live = self.enabled and self.stream.isatty()
        self.unit = unit
        self.start = time.monotonic()
        self._line = ""

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()

    def _status(self, text: str) -> None:
        if self.live:
            self._write("\r" + text[:self.WIDTH].ljust(len(self._line[:self.WIDTH])))
        self._line = text

    def _clear(self) -> None:
        if self.live and self._line:
            self._write("\r" + " " * min(len(self._line), self.WIDTH) + "\r")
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
        if self.enabled and not self.live:  # off a terminal: the finished line, once
            self._write(self._line + "\n")
            self._line = ""

    def note(self, message: str, level: int) -> None:
        if not self.enabled:
            return
        self._clear()
        mark = "!" if level >= logging.WARNING else "-"
        self._write(f"{mark} {message}\n")

    def close(self) -> None:
        self._clear()
