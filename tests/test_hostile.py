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
    assert "give the output as `pilead-fmi inspect` shows it" in line


INVALID = [  # (the edit of the model description, what the line says)
    (('name="d" valueReference="2"', 'name="d" valueReference="1"'),
     "input 'u' and input 'd' share the Float64 value reference 1"),
    (('name="y" valueReference="3"', 'name="y" valueReference="4"'),
     "parameter 'K' and output 'y' share the Float64 value reference 4"),
    (('name="d"', 'name="u"'), "two variables are named 'u' (value references 1 and 2)"),
    (('name="chatter"', 'name=""'), "a variable (value reference 10) has an empty name"),
]


@pytest.mark.parametrize("edit,needle", INVALID, ids=["inputs-aliased", "output-on-parameter",
                                                       "duplicate-name", "empty-name"])
def test_a_description_fmpy_would_refuse_is_one_line(faulty, tmp_path, capsys, edit, needle):
    bad = repack(faulty, tmp_path / "bad.fmu", xml=lambda x: x.replace(*edit))
    code, err = run_cli(["inspect", str(bad)], capsys)
    line = one_line(err)
    assert code == 2 and "bad.fmu is not a valid FMU" in line and needle in line, line
    code, err = run_cli(["tune", "--fmu", str(bad), "--input", "u", "--output", "y",
                         "--kp0", "300", "--log", "off", "--no-plots"], capsys, tmp_path)
    assert code == 2 and needle in one_line(err)
    assert not list(tmp_path.glob("logs/*/session.mcap")), "ran before refusing"


def test_an_empty_fmu_path_is_refused(capsys, tmp_path):
    code, err = run_cli(["tune", "--fmu", "", "--input", "u", "--output", "y", "--log", "off",
                         "--no-plots"], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and line.startswith("pilead-fmi tune: error: --fmu: is empty"), line


@pytest.mark.parametrize("edit,needle", [
    (('fmiVersion="2.0"', 'fmiVersion="1.0"'), "is FMI 1.0; use FMI 2.0 or 3.0"),
    (('fmiVersion="2.0" ', ''), "(its root element is 'fmiModelDescription', without fmiVersion)"),
    (('<fmiModelDescription', '<modelDescription'), "its root element is 'modelDescription'"),
], ids=["fmi1", "no-version", "wrong-root"])
def test_no_internals_in_the_line_of_an_odd_description(faulty, tmp_path, capsys, edit,
                                                        needle):
    bad = repack(faulty, tmp_path / "odd.fmu", xml=lambda x: x.replace(*edit, 1))
    code, err = run_cli(["inspect", str(bad)], capsys)
    line = one_line(err)
    assert code == 2 and needle in line and "NoneType" not in line, line


def test_a_dotdot_name_inside_the_fmu_is_no_escape(faulty, tmp_path, capsys):
    ok = repack(faulty, tmp_path / "dotdot.fmu", extra={"resources/..hidden/file.txt": b"x",
                                                        "..hidden/file.txt": b"x"})
    assert main(["inspect", str(ok)]) == 0
    capsys.readouterr()


def test_a_nan_output_says_nan(faulty, tmp_path, capsys):
    code, err = run_cli(["zn", "--fmu", str(faulty), "--input", "u", "--output", "y", "--kp0",
                         "300", "--param", "nan_time=0.01", "--robustness", "off", "--log",
                         "off", "--no-plots", "-q"], capsys, tmp_path)
    line = one_line(err)
    assert code == 3 and "NaN or infinite in every run" in line and "too high" not in line


def test_a_step_too_small_to_read_names_x_ref(capsys, tmp_path):
    code, err = run_cli(["tune", "--x-ref", "1e-12", "--log", "off", "--no-plots"], capsys,
                        tmp_path)
    line = one_line(err)
    assert code == 2 and line.startswith("pilead-fmi tune: error: --x-ref: the step"), line


def test_file_system_faults_name_the_path_and_exit_2(faulty, tmp_path, capsys, monkeypatch):
    long = tmp_path / ("a" * 300)
    code, err = run_cli(["zn", "--model", "linear_servo", "--log-dir", str(long)], capsys)
    assert code == 2 and "--log-dir" in one_line(err) and "File name too long" in one_line(err)
    code, err = run_cli(["zn", "--model", "linear_servo", "--log-dir", "/proc/nosuch/logs"],
                        capsys)
    assert code == 2 and "/proc/nosuch/logs cannot be made" in one_line(err)
    cache = tmp_path / "cache-file"
    cache.write_text("a file where the cache's folder goes")
    monkeypatch.setenv("PILEAD_FMI_CACHE", str(cache))
    code, err = run_cli(["zn", "--fmu", str(faulty), "--input", "u", "--output", "y", "--kp0",
                         "300", "--log", "off", "--no-plots", "--in-process"], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and f"the FMU cache cannot be written at {cache}" in line, line


def test_a_compiler_that_says_nothing_gets_a_reason(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "false")
    monkeypatch.setenv("PILEAD_FMI_CACHE", str(tmp_path / "cache"))
    code, err = run_cli(["build-fmu", "--model", "linear_servo", "--fmi", "2"], capsys)
    assert code == 2 and "false exited with status 1 and said nothing" in one_line(err)
