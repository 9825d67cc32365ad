"""``pilead-fmi batch``: a matrix of co-simulations on the cores of this machine or on a
Dask cluster, with CI reports.

One module per concept, in the order a batch goes through them:

- :mod:`.matrix`: the TOML file, expanded into scenarios (:class:`ScenarioSpec`);
  :mod:`.toml_lines` places each problem on its line, :mod:`.validate` checks the values
  (and, where the scenarios run, the settings and FMU variables), :mod:`.criteria` reads
  the bounds on a result.
- :mod:`.executors`: where scenarios run, each through one :func:`.executors.execute` call
  into a slot (:mod:`.slots`: a long-lived child process) that runs :mod:`.scenario`.
- :mod:`.reports`: summary.json, CSV, Markdown and JUnit; :mod:`.command` ties them together.

Importing this package stays light (no numpy, fmpy or scipy): the batch command and a Dask
client only read files and move small specs; the scenarios' processes import the rest.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import exports

_EXPORTS = {"main": "command", "run_matrix": "command", "DaskExecutor": "executors",
            "LocalExecutor": "executors", "Matrix": "matrix", "ScenarioSpec": "matrix",
            "load": "matrix", "write_reports": "reports"}
"""Every public name and the module it lives in, imported on first use: a slot's child
imports :mod:`.slots` and :mod:`.scenario` alone, not the command's reports and executors
(up to 0.03 s before every batch's first scenario)."""

__all__ = [
    "DaskExecutor",
    "LocalExecutor",
    "Matrix",
    "ScenarioSpec",
    "load",
    "main",
    "run_matrix",
    "write_reports",
]


__getattr__, __dir__ = exports(__name__, _EXPORTS, globals())

if TYPE_CHECKING:
    from .command import main, run_matrix
    from .executors import DaskExecutor, LocalExecutor
    from .matrix import Matrix, ScenarioSpec, load
    from .reports import write_reports
