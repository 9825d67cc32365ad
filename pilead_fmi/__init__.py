"""pilead-fmi: model-free PI-Lead tuning by the ultimate sensitivity principle, on FMUs.

The public API, from the top: a whole session in one call, and the layers under it.

>>> from pilead_fmi import PlantSpec, TuningSettings, tune
>>> out = tune(PlantSpec(), TuningSettings(seed=1), log="off", plots=False)  # doctest: +SKIP

Each name is imported from its module on first use, so that ``import pilead_fmi.batch`` (a
batch client, a Dask client) loads neither numpy nor fmpy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .lazy import exports

__version__ = "0.1.0"

_EXPORTS = {
    # a whole session
    "tune": "api", "zn": "api", "run_session": "api", "SessionOutput": "api",
    "settings_from": "api",
    # a session's controller to the drive: JSON, C, controller FMU, SSP (docs/export.md)
    "export": "export",
    # what to run it on, and how
    "PlantSpec": "wiring", "check_wiring": "wiring",
    "TuningSettings": "tuning", "TuningResult": "tuning",
    "AnalysisSettings": "analysis", "Response": "analysis", "analyze": "analysis",
    # the layers
    "Controller": "control",
    "Experiment": "loop", "Pulse": "loop", "Envelope": "loop", "Trace": "loop",
    "Wiring": "loop", "simulate": "loop",
    "Session": "session", "PlantSetup": "session", "Run": "session",
    "open_plant": "runners", "FmuRunner": "runners", "LogRunner": "runners",
    "Plant": "plant", "inspect_fmu": "plant", "FmuInfo": "plant",
    "build_fmu": "build",
    "read_session": "record", "SessionLog": "record",
    "model_fit": "model_check",
    "PileadError": "errors", "InputError": "errors", "CannotFinish": "errors",
    "PlantFailed": "errors",
}
"""Every public name and the module it lives in."""

__all__ = ["__version__", *_EXPORTS]


__getattr__, __dir__ = exports(__name__, _EXPORTS, globals())


def _terminated_while_starting(signum: int, frame: object) -> None:
    import os

    os.write(2, b"pilead-fmi: terminated while starting; nothing ran\n")
    os._exit(143)


def _early_sigterm() -> None:
    """Run as the command (not imported by a program): a SIGTERM in its first instants,
    while the command line's imports run, gets its line too; ``cli.run`` then installs the
    handler that keeps what ran."""
    import os
    import signal
    import sys

    argv = getattr(sys, "argv", None) or [""]
    if os.path.basename(argv[0]) == "pilead-fmi":
        signal.signal(signal.SIGTERM, _terminated_while_starting)


_early_sigterm()


if TYPE_CHECKING:
    from .analysis import AnalysisSettings, Response, analyze
    from .api import SessionOutput, run_session, settings_from, tune, zn
    from .build import build_fmu
    from .control import Controller
    from .errors import CannotFinish, InputError, PileadError, PlantFailed
    from .export import export
    from .loop import Envelope, Experiment, Pulse, Trace, Wiring, simulate
    from .model_check import model_fit
    from .plant import FmuInfo, Plant, inspect_fmu
    from .record import SessionLog, read_session
    from .runners import FmuRunner, LogRunner, open_plant
    from .session import PlantSetup, Run, Session
    from .tuning import TuningResult, TuningSettings
    from .wiring import PlantSpec, check_wiring
