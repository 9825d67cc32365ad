"""Every option of every command, given a wrong type or a value out of range: one line of
error, a usage or could-not-finish exit, never a traceback. The options are read from the
parser itself, so a new option is walked without a change here."""

from __future__ import annotations

import argparse
import sys

import pytest

from pilead_fmi import cli
from pilead_fmi.errors import NOT_OK

BAD = ("abc", "nan", "inf", "-inf", "1e999", "-1e308", "")
"""Values no numeric option takes (a name option takes "abc" as an unknown name)."""

SKIP = {"--log-dir", "--out", "--json", "--help", "--version"}
"""Where the output goes (walked elsewhere: a folder given as --json is tested apart)."""


def _commands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _valued_options(p: argparse.ArgumentParser) -> list[str]:
    out = []
    for a in p._actions:
        if not a.option_strings or a.nargs == 0 or isinstance(a, argparse._HelpAction):
            continue
        opt = max(a.option_strings, key=len)
        if opt not in SKIP:
            out.append(opt)
    return out


@pytest.fixture(scope="module")
def positionals(tmp_path_factory, actuator) -> dict[str, list[str]]:
    """What each command needs before its options: a real log, FMU and matrix."""
    folder = tmp_path_factory.mktemp("walk")
    matrix = folder / "m.toml"
    matrix.write_text('[scenario]\nprocedure = "zn"\nlog = "off"\n')
    log = folder / "session.mcap"
    from pilead_fmi.record import SessionRecorder

    SessionRecorder(log, level="full", metadata={}).close()
    return {"replay": [str(log)], "inspect": [str(actuator)], "batch": [str(matrix)]}


@pytest.mark.slow
def test_every_option_refuses_bad_values_without_a_traceback(positionals, tmp_path, capsys,
                                                             monkeypatch):
    monkeypatch.chdir(tmp_path)
    parser = cli.build_parser()
    walked = 0
    for name, sub in _commands(parser).items():
        for opt in _valued_options(sub):
            for value in BAD:
                argv = [name, *positionals.get(name, []), opt, value]
                if name in ("tune", "zn", "replay"):
                    argv += ["--log-dir", str(tmp_path), "--no-plots"]
                try:
                    code = cli.main(argv)
                except SystemExit as exc:  # argparse's own refusal
                    code = exc.code
                err = capsys.readouterr().err
                assert "Traceback" not in err, (argv, err)
                assert code in (0, 1, 2, 3, NOT_OK), (argv, code, err)
                lines = [ln for ln in err.splitlines()
                         if ln.startswith(("pilead-fmi", "usage:"))]
                if code == 2 and lines:
                    assert len([ln for ln in lines if "error" in ln]) == 1, (argv, err)
                walked += 1
    assert walked > 300
    sys.stdout.flush()


def test_values_that_start_with_a_minus_are_values():
    """A drive's range is negative at one end; an offset in scientific notation too."""
    a = cli.build_parser().parse_args(["tune", "--u-range", "-24,24", "--travel", "-1e-3,0.02",
                                       "--disturbance-force", "-2.5e-3", "--x0", "-.5"])
    assert (a.u_range, a.travel, a.disturbance_force, a.x0) == ((-24, 24), (-1e-3, 0.02),
                                                                -2.5e-3, -0.5)
    with pytest.raises(SystemExit):  # an unknown option is still one
        cli.build_parser().parse_args(["tune", "--u-range", "--x-ref", "0.01"])
