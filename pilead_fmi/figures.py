"""The figures of a session and their drawing: which there are (:data:`FIGURES`: the paper's
Figs. 6-10 in content, Fig. 11 of the measured margins, Fig. 12 of the methods), and the
process that draws them beside the procedure (:class:`Renderer`). Each is drawn on a matplotlib
Figure of its own (no pyplot state: plotting from a notebook neither switches the user's
backend nor touches their figures): :mod:`~pilead_fmi.canvas`, the builders in
:mod:`~pilead_fmi.step_figures` and :mod:`~pilead_fmi.margin_figures`."""

from __future__ import annotations

import atexit
import io
import logging
import pickle
import queue
import subprocess
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

# The builders and the canvas live in their own modules; their names stay importable here.
from .canvas import COLOURS, DPI, FORMATS, check_formats, figure, file_name, save  # noqa: F401
from .loop import Trace
from .margin_figures import margins_figure, methods_figure
from .step_figures import fig6, fig7, fig8, fig9, fig10, m_branches  # noqa: F401
from .step_figures import percentiles_over_time as _percentiles_over_time  # noqa: F401
from .tuning import TuningResult

__all__ = ["FIGURES", "Renderer", "figure", "figures", "margins_figure", "methods_figure",
           "plots"]

log = logging.getLogger(__name__)


def plots(result: TuningResult, folder: Path, units: Mapping[str, Any] | None = None,
          formats: tuple[str, ...] = ("png",), dpi: float = DPI) -> list[Path]:
    """The files of :func:`figures` in ``folder``, in each of ``formats``; their paths."""
    out = []
    for name, fig in figures(result, units).items():
        out += save(fig, folder, name, formats, dpi)
    return out


def figures(result: TuningResult, units: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Figures that match the paper's Figs. 6-10 in content, and Fig. 11 of the measured
    margins, by file name, in the plant's ``units`` (those of ``PlantSetup.units``; m, V
    and N where not given; a ``u_range`` there is the drive's range, drawn on every u
    axis): those the result holds the data of.

    Each is a Figure of its own drawn by Agg (:func:`figure`): pyplot's state, and with it
    a notebook's backend and figures, is never touched.
    """
    out = {}
    for name, _, build in FIGURES:
        fig = build(result, units)
        if fig is not None:
            out[name] = fig
    return out


FIGURES: tuple[tuple[str, str, Any], ...] = (
    ("fig6_ti_search.png", "pilead", fig6),
    ("fig7_overshoot.png", "pilead", fig7),
    ("fig8_steps.png", "comparison", fig8),
    ("fig9_disturbance.png", "comparison", fig9),
    ("fig10_pid.png", "comparison", fig10),
    ("fig11_margins.png", "robustness", margins_figure),
    ("fig12_methods.png", "baselines", methods_figure),
)
"""Each figure's file, the part of the procedure that gives its data, and its builder."""


BUCKETS = 600
"""Columns a trace is thinned to for the figure process: one for about every pixel of the
widest axes (7 in at 110 dpi) and each keeps its extremes, so the curves look the same as
drawn from every tick."""

DRAWN = ("t", "r", "y_measured", "u", "d")
"""The channels the figures draw (the figure process gets only these)."""


def thin(trace: Trace, buckets: int = BUCKETS) -> Trace:
    """The trace at the ticks that draw it: its :data:`DRAWN` channels, in each of
    ``buckets`` columns at the first tick and at every channel's minimum and maximum (so
    peaks, kicks and limits stay where they are), all channels at the same ticks."""
    channels = {k: v for k, v in trace.channels.items() if k in DRAWN}
    n = trace.n
    size = -(-n // buckets)
    if size > 3:
        whole = (n // size) * size
        start = np.arange(0, whole, size)
        keep = [start, np.arange(whole, n), [n - 1]]
        for v in channels.values():
            block = v[:whole].reshape(-1, size)
            block = np.where(np.isfinite(block), block, 0.0)
            keep += [start + block.argmin(axis=1), start + block.argmax(axis=1)]
        ticks = np.unique(np.concatenate(keep).astype(np.int64))
        channels = {k: v[ticks] for k, v in channels.items()}
    return Trace(trace.experiment, trace.dt, channels, trace.aborted, trace.index,
                 trace.seed, trace.extras, trace.fmu_failed, trace.decided)


class _ThinPickler(pickle.Pickler):
    """Pickles a result with every trace thinned (:func:`thin`), each trace once: the
    thinned copies are kept in ``memo`` (by the trace's id, with the trace, which keeps the
    id from being reused) for the next part's pickle, which holds the same traces again."""

    def __init__(self, file: Any, memo: dict[int, tuple[Trace, Trace]]):
        super().__init__(file, pickle.HIGHEST_PROTOCOL)
        self._thin = memo

    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is Trace:
            if id(obj) not in self._thin:
                self._thin[id(obj)] = (obj, thin(obj))
            return self._thin[id(obj)][1].__reduce_ex__(pickle.HIGHEST_PROTOCOL)
        return NotImplemented


def thinned(result: TuningResult, memo: dict[int, tuple[Trace, Trace]] | None = None) -> bytes:
    """The result as the figure process reads it (its traces thinned, through ``memo``
    where given)."""
    out = io.BytesIO()
    _ThinPickler(out, {} if memo is None else memo).dump(result)
    return out.getvalue()


def _draw_in_child(payload: tuple[Any, ...], beat: Any) -> list[tuple[str, list[str]]]:
    data, units, folder, names, formats, dpi = payload
    result = pickle.loads(data)
    drawn = []
    for name, _, build in FIGURES:
        if name in names:
            with beat.doing(f"drawing {name}"):
                fig = build(result, units)
                if fig is not None:
                    files = save(fig, Path(folder), name, formats, dpi)
                    drawn.append((name, [str(f) for f in files]))
    return drawn


def _figure_child_setup() -> None:
    figure()  # matplotlib's import, before the first request


def serve_figures() -> None:
    """The figure process: draw the PNGs it is sent until closed."""
    from .supervise import serve

    serve({"draw": _draw_in_child}, setup=_figure_child_setup)


DRAW_STALL = 300.0
"""Seconds the figure process may take for one part's PNGs before it counts as hung (they
take well under a second each)."""

_SPARE: list[Any] = []
"""Figure processes that finished a session's PNGs, idle, for this process's next session:
a batch slot runs scenario after scenario, a notebook tune after tune, and each would pay
matplotlib's import (0.6 s of CPU) again. Closed when this process exits."""


def _figure_process() -> Any:
    """An idle figure process of this process's, or a new one, importing."""
    from .supervise import Child

    while _SPARE:
        child = _SPARE.pop()
        if child.alive():
            return child
        child.close()
    # Niced: the figures wait for the first part anyway, while the plant's process and
    # this one import on the same two cores.
    # Its stderr (matplotlib's warnings, a crash's stack) is not the user's business:
    # a death is reported in words by finish.
    child = Child("import os; os.nice(10); from pilead_fmi.figures import serve_figures; "
                  "serve_figures()", stderr=subprocess.DEVNULL)
    child.start()
    return child


@atexit.register
def _close_spares() -> None:
    while _SPARE:
        _SPARE.pop().close()


class Renderer:
    """The session's PNGs, drawn as the procedure goes in a process of their own: each as
    soon as the part that gives its data finished (:meth:`part_finished`), and the rest at
    :meth:`finish`.

    matplotlib is pure Python for the most part: in a thread here it would hold this
    process's GIL for a second and a half while the procedure reads its traces; in its own
    process it runs on the core the plant's process mostly leaves idle. It imports there at
    once, beside the plant's start-up, and is sent the result as each part finishes, its
    traces thinned to what draws them (:func:`thinned`). A figure process that dies or
    hangs costs the PNGs not yet drawn, with a warning, never the session. One that
    finished is kept idle for this process's next session (:data:`_SPARE`)."""

    def __init__(self, result: TuningResult, folder: Path,
                 units: Mapping[str, Any] | None = None, formats: tuple[str, ...] = ("png",),
                 dpi: float = DPI):
        self.result, self.folder, self.units = result, folder, units
        self.formats, self.dpi = tuple(formats), dpi
        self._parts: queue.Queue[tuple[list[str], bytes] | None] = queue.Queue()
        self._thin: dict[int, tuple[Trace, Trace]] = {}
        self._done: dict[str, list[Path]] = {}
        self._error: BaseException | None = None
        self._child = _figure_process()
        self._thread = threading.Thread(target=self._run, daemon=True, name="figures")
        self._thread.start()

    def part_finished(self, part: str) -> None:
        """Called by the session between two experiments (the result does not change while
        it is pickled here)."""
        names = [name for name, needs, _ in FIGURES if needs == part]
        if names:
            self._parts.put((names, thinned(self.result, self._thin)))

    def _draw(self, names: list[str], data: bytes) -> None:
        from .supervise import RemoteError

        try:
            drawn = self._child.call("draw", (data, self.units, str(self.folder.absolute()),
                                              names, self.formats, self.dpi), DRAW_STALL)
        except RemoteError as exc:
            raise exc.error or exc from None
        self._done.update((name, [self.folder / Path(f).name for f in files])
                          for name, files in drawn)

    def _run(self) -> None:
        try:
            while (job := self._parts.get()) is not None:
                names, data = job
                self._draw([n for n in names if n not in self._done], data)
        except BaseException as exc:  # raised again by finish
            self._error = exc

    def finish(self) -> list[Path]:
        """Wait for the drawing, draw what the parts did not announce; the PNGs' paths."""
        from .supervise import ChildDied, ChildTimeout

        idle = False  # only a figure process that answered every request is kept
        self._parts.put(None)
        try:
            self._thread.join()
            if self._error is not None:
                raise self._error
            rest = [name for name, _, _ in FIGURES if name not in self._done]
            if rest:
                self._draw(rest, thinned(self.result, self._thin))
            idle = True
        except (ChildDied, ChildTimeout) as exc:
            log.warning("the figures were not all drawn: %s; those drawn are kept, and the "
                        "result and the log are complete",
                        str(exc) or "its process stopped answering")
        finally:
            if idle and self._child.alive():
                _SPARE.append(self._child)  # for this process's next session
            else:  # dead, or cut short in a request (Ctrl-C): its answer would be the next's
                self._child.kill()
        return [f for name, _, _ in FIGURES for f in self._done.get(name, ())]

    def cancel(self) -> None:
        """Stop drawing at once (the session failed or was interrupted): what is drawn
        stays."""
        self._child.kill()
        self._parts.put(None)
        self._thread.join()
