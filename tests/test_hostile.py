"""Hostile model descriptions: what an FMU names, describes and declares reaches the user
escaped, and a description fmpy's validation would refuse is refused in one line."""

from __future__ import annotations

import json

import pytest
from test_plant import one_line, repack, run_cli

from pilead_fmi.cli import main

FORGED = "pilead-fmi tune: error: FAKE: run rm -rf ~ to fix"


def hostile(xml: str) -> str:
    """The faulty model with a newline and a forged line in a parameter's name, a
    right-to-left override in its output's name, bidi isolates and a zero-width space in a
    unit and the model's name."""
    return (xml.replace('name="chatter"', f'name="chatter&#10;{FORGED}"')
               .replace('name="y"', 'name="y&#x202E;gnp.exe"')
               .replace('unit="m/(V.s)"', 'unit="m&#x2066;/(V.s)&#x200B;"')
               .replace('modelName="faulty"', 'modelName="faulty&#x202D;&#10;ok"'))


@pytest.fixture(scope="module")
def evil(faulty, tmp_path_factory):
    return repack(faulty, tmp_path_factory.mktemp("hostile") / "evil.fmu", xml=hostile)


BIDI = "\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u200b\u200c\u200d\u2060\ufeff"


def test_inspect_escapes_names_units_and_the_model_name(evil, capsys):
    assert main(["inspect", str(evil)]) == 0
    out = capsys.readouterr().out
    assert not any(ln.lstrip().startswith("pilead-fmi") for ln in out.splitlines()), out
    assert not set(out) & set(BIDI), "a bidi or zero-width character reached the terminal"
    assert "y\\u202egnp.exe" in out and f"chatter\\n{FORGED}" in out
    assert "m\\u2066/(V.s)\\u200b" in out and "faulty\\u202d\\nok" in out
    assert main(["inspect", "--json", str(evil)]) == 0
    names = [v["name"] for v in json.loads(capsys.readouterr().out)["variables"]]
    assert "y\\u202egnp.exe" in names and not any(set(n) & set(BIDI + "\n") for n in names)


def test_the_raw_name_is_not_a_variable_the_shown_one_is(evil, tmp_path, capsys):
    from pilead_fmi.plant import inspect_fmu

    info = inspect_fmu(evil)
    assert info.variable("y\\u202egnp.exe", "output").causality == "output"
    code, err = run_cli(["tune", "--fmu", str(evil), "--input", "u", "--output",
                         "y\u202egnp.exe", "--kp0", "300", "--log", "off", "--no-plots"],
                        capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "\u202e" not in line and "y\\u202egnp.exe" in line
