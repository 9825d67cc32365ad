"""A figure of nobody's and its files: the matplotlib Figure every PNG is drawn on (no pyplot
state), the formats and resolution it is written in, its colours and its finish."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .outputs import write_whole


def figure(**kwargs: Any) -> Any:
    """A matplotlib Figure that belongs to nobody: drawn by the Agg canvas, not registered
    with pyplot, so that plotting from a notebook neither switches the user's backend nor
    touches their figures."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


FORMATS = ("png", "svg", "pdf")
"""The files a figure can be written as (``--figures``): PNG at ``--dpi``, or vector."""

DPI = 110
"""The PNGs' resolution by default: a figure of 8 in fills a screen's width."""


def file_name(name: str, fmt: str = "png") -> str:
    """A figure's file in a format: ``fig7_overshoot.png`` as ``fig7_overshoot.svg``."""
    return f"{Path(name).stem}.{fmt}"


def check_formats(formats: Any, dpi: Any = DPI) -> tuple[str, ...]:
    """The figure formats asked for (a name or several, comma-separated), each one of
    :data:`FORMATS`, and a dpi that is a positive number; InputError otherwise."""
    from .errors import InputError

    names = formats.split(",") if isinstance(formats, str) else list(formats)
    names = [n.strip().lower() for n in names if n.strip()]
    bad = [n for n in names if n not in FORMATS]
    if bad or not names:
        raise InputError(f"{','.join(bad) or repr(formats)}: use png, svg or pdf (several "
                         "comma-separated: png,svg)", "figures")
    if isinstance(dpi, bool) or not isinstance(dpi, int | float) or not 10 <= dpi <= 1200:
        raise InputError(f"{dpi!r}: give a resolution of 10 to 1200 dots per inch", "dpi")
    return tuple(dict.fromkeys(names))


def save(fig: Any, folder: Path, name: str, formats: tuple[str, ...] = ("png",),
         dpi: float = DPI) -> list[Path]:
    """A figure in each format (PNG at ``dpi``); the files written."""
    out = []
    for fmt in formats:
        path = folder / file_name(name, fmt)
        write_whole(path, lambda tmp, fmt=fmt: fig.savefig(
            tmp, dpi=dpi if fmt == "png" else "figure", format=fmt,
            **({"metadata": {"Date": None}} if fmt == "svg" else {})))
        out.append(path)
    return out


COLOURS = {"PI": "C0", "PI-Lead": "C1", "PID": "C2"}
"""One colour per controller, in every figure (and in report.html)."""


def finished(fig: Any, fontsize: int = 8, ncol: int = 1, outside: bool = False) -> Any:
    """The figure with a grid on every axes, the legend on the first (where matplotlib
    finds it covers the least data, or ``outside`` below the figure), the layout tight."""
    if outside:
        handles, labels = fig.axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, fontsize=fontsize, ncol=ncol, loc="lower center",
                   frameon=False)
        fig.tight_layout(rect=(0, 0.04 + 0.03 * math.ceil(len(labels) / ncol), 1, 1))
    else:
        fig.axes[0].legend(fontsize=fontsize, ncol=ncol, loc="best")
    for ax in fig.axes:
        ax.grid(alpha=0.3)
    if not outside:
        fig.tight_layout()
    # The layout is done: without an engine left on the figure, savefig draws it once
    # (with tight_layout's placeholder it lays the figure out in a draw of its own first).
    fig.set_layout_engine(None)
    return fig
