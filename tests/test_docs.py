"""The documentation runs: README's Python blocks, and the examples in the public API's
docstrings, each as written."""

from __future__ import annotations

import doctest
import importlib
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def python_blocks(markdown: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", markdown, flags=re.S | re.M)


def test_readme_python_blocks_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the session folders land here
    blocks = python_blocks((ROOT / "README.md").read_text())
    assert len(blocks) >= 2
    for i, code in enumerate(blocks):
        exec(compile(code, f"README.md, python block {i + 1}", "exec"), {"__name__": "readme"})
    printed = capsys.readouterr().out
    assert "Table 1: step 1" in printed and "Controllers:" in printed
    assert len(list((tmp_path / "logs").glob("*/session.mcap"))) == 1


@pytest.mark.parametrize("module", ["errors", "wiring", "tuning", "control", "analysis",
                                    "session", "runners", "api"])
def test_docstring_examples_run(module, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    found = doctest.testmod(importlib.import_module(f"pilead_fmi.{module}"),
                            optionflags=doctest.ELLIPSIS)
    assert found.attempted > 0 and found.failed == 0


def test_readme_command_lines_parse():
    """Each concrete `pilead-fmi` line of README's shell blocks is one the parser takes as
    written: `--u-range -24,24` was an unknown option to Python 3.11's argparse."""
    from pilead_fmi.cli import build_parser

    text = (ROOT / "README.md").read_text()
    lines = [ln for block in re.findall(r"^```sh\n(.*?)^```", text, flags=re.S | re.M)
             for ln in block.replace("\\\n", " ").splitlines()]
    commands = [shlex.split(ln.split("pilead-fmi ", 1)[1].split("#")[0]) for ln in lines
                if "pilead-fmi " in ln and "[" not in ln and "<" not in ln]
    assert any("-24,24" in c for c in commands) and len(commands) >= 4
    for argv in commands:
        build_parser().parse_args(argv)  # a usage error exits (SystemExit) and fails here
