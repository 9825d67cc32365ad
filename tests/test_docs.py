"""The documentation runs: the Python blocks of README and of the pages in docs/, the
`pilead-fmi` lines of their shell blocks, and the examples in the public API's docstrings,
each as written."""

from __future__ import annotations

import doctest
import importlib
import json
import re
import shlex
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").glob("*.md"))


def python_blocks(markdown: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", markdown, flags=re.S | re.M)


def command_lines(markdown: str) -> list[list[str]]:
    """The concrete `pilead-fmi` lines of a page's shell blocks (no `[OPTION]` or `<PLACE>`),
    as argv lists."""
    lines = [ln for block in re.findall(r"^```sh\n(.*?)^```", markdown, flags=re.S | re.M)
             for ln in block.replace("\\\n", " ").splitlines()]
    return [shlex.split(ln.split("pilead-fmi ", 1)[1].split("#")[0]) for ln in lines
            if "pilead-fmi " in ln and "[" not in ln and "<" not in ln]


@pytest.mark.slow
def test_readme_python_blocks_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the session folders land here
    blocks = python_blocks((ROOT / "README.md").read_text())
    assert len(blocks) >= 2
    for i, code in enumerate(blocks):
        exec(compile(code, f"README.md, python block {i + 1}", "exec"), {"__name__": "readme"})
    printed = capsys.readouterr().out
    assert "Table 1: step 1" in printed and "Controllers:" in printed
    assert len(list((tmp_path / "logs").glob("*/session.mcap"))) == 1


@pytest.mark.parametrize("module", ["errors", "checks", "wiring", "tuning", "control", "analysis",
                                    "session", "runners",
                                    pytest.param("api", marks=pytest.mark.slow)])  # sessions
def test_docstring_examples_run(module, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    found = doctest.testmod(importlib.import_module(f"pilead_fmi.{module}"),
                            optionflags=doctest.ELLIPSIS)
    assert found.attempted > 0 and found.failed == 0


def test_readme_command_lines_parse():
    """Each concrete `pilead-fmi` line of README's and docs/' shell blocks is one the parser
    takes as written: `--u-range -24,24` was an unknown option to Python 3.11's argparse."""
    from pilead_fmi.cli import build_parser

    readme = command_lines((ROOT / "README.md").read_text())
    commands = readme + [c for page in PAGES for c in command_lines(page.read_text())]
    assert any("-24,24" in c for c in readme) and len(commands) >= 4
    for argv in commands:
        build_parser().parse_args(argv)  # a usage error exits (SystemExit) and fails here


@pytest.fixture(scope="module")
def session_log(tmp_path_factory) -> Path:
    """A real session log for the pages that read one (`session.mcap` in their examples): two
    short steps on the built-in actuator, recorded in full."""
    from pilead_fmi import Controller, Experiment, PlantSpec, TuningSettings, api, open_plant
    from pilead_fmi.record import SessionRecorder
    from pilead_fmi.session import Session

    path = tmp_path_factory.mktemp("docs-session") / "session.mcap"
    runner, setup = open_plant()
    meta = api.metadata(PlantSpec(), setup, TuningSettings(), "test", "full",
                        "2026-01-01T00:00:00+00:00")
    recorder = SessionRecorder(path, "full", meta)
    session = Session(runner, setup, recorders=[recorder])
    for kp in (300, 450):
        session.run(Experiment(Controller.pi(kp, 0.3), 0.01, 0.3, x0=setup.x0,
                               u_ff=setup.u_ff, step="docs"))
    runner.close()
    recorder.close({"completed": True})
    return path


def _page(path: Path):
    """A page with Python blocks, marked slow where they run a whole session."""
    runs_a_session = re.search(r"\b(tune|zn|run_session)\(", path.read_text())
    return pytest.param(path, id=path.name,
                        marks=[pytest.mark.slow] if runs_a_session else [])


@pytest.mark.parametrize("page", [_page(p) for p in PAGES if python_blocks(p.read_text())])
def test_docs_python_blocks_run(page, session_log, tmp_path, monkeypatch, capsys):
    """A page's Python blocks run in order in one namespace, in a folder holding a session
    log as `session.mcap`, and print what they show."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "session.mcap").symlink_to(session_log)
    namespace = {"__name__": "docs"}
    for i, code in enumerate(python_blocks(page.read_text())):
        exec(compile(code, f"docs/{page.name}, python block {i + 1}", "exec"), namespace)
    assert capsys.readouterr().out.strip()


OWN_FMU = ROOT / "docs" / "own-fmu.md"
GUID = re.compile(r"[0-9a-f]{8}(-[0-9a-f]{4}){3}-[0-9a-f]{12}")
"""pythonfmu gives the FMU a new GUID at each export."""


def text_blocks(markdown: str) -> list[str]:
    return [b.strip() for b in re.findall(r"^```text\n(.*?)^```", markdown, flags=re.S | re.M)]


def test_own_fmu_walk_through_prints_what_the_page_shows(dc_servo, tmp_path, monkeypatch,
                                                         capsys):
    """docs/own-fmu.md's commands as written on the vendor's servo (exported as the page
    exports it): inspect's listing, the two refusals, Section 2's table and the comparison
    that follows the half-radian tuning step (read from `zn` with the same wiring: the same
    loop gain, no step 1 or 2; the whole tune's plant-time table is not rerun here)."""
    from pilead_fmi.cli import main

    monkeypatch.chdir(tmp_path)
    shutil.copy(dc_servo, tmp_path / "DCServo.fmu")
    page = OWN_FMU.read_text()
    listing, refused, follows, loop_gain, raised, _plant_time = text_blocks(page)
    tune = command_lines(page)[0]
    assert tune[:3] == ["tune", "--fmu", "DCServo.fmu"] and "motor.J=4.2e-5" in tune

    assert main(["inspect", "DCServo.fmu"]) == 0
    shown = {GUID.sub("GUID", ln.rstrip()) for ln in capsys.readouterr().out.splitlines()}
    for line in listing.splitlines():
        if line != "...":
            assert GUID.sub("GUID", line) in shown, line

    def error(argv: list[str]) -> str:
        code = main([*argv, "--log", "off", "--no-plots", "--no-report", "--quiet",
                     "--log-dir", str(tmp_path)])
        err = capsys.readouterr().err.splitlines()
        assert code in (2, 3)
        (line,) = [ln for ln in err if ln.startswith("pilead-fmi tune: error")]
        return line

    assert error([a.replace("motor.J=4.2e-5", "motor.J=1") for a in tune]) == refused
    assert error([*tune, "--param", "encoder.counts=1001"]) == raised

    code = main(["zn", *tune[1:], "--robustness", "off", "--log", "off", "--no-plots",
                 "--no-report", "--quiet", "--log-dir", str(tmp_path), "--json", "zn.json"])
    assert code == 0
    assert loop_gain in capsys.readouterr().out
    decisions = json.loads((tmp_path / "zn.json").read_text())["decisions"]
    assert follows.removeprefix("- ") in decisions
