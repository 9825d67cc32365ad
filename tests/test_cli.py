"""The command line: help that explains, JSON for machines, tables for people."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pilead_fmi.cli import main

COMMANDS = ("tune", "zn", "replay", "inspect", "build-fmu", "bench", "batch")


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_explains_itself(command, capsys):
    with pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "exit codes: 0 success" in text and len(text.splitlines()) > 5


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "tune" in capsys.readouterr().out


def test_unknown_option_is_one_line_exit_2():
    done = subprocess.run([sys.executable, "-m", "pilead_fmi.cli", "tune", "--kp00", "3"],
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "pilead-fmi: error: unrecognized arguments: --kp00 3 (see --help)"]


@pytest.mark.slow
def test_the_quick_exit_still_cleans_up_and_flushes(tmp_path, actuator):
    """The console script ends with os._exit after its exit handlers: the plant's process
    started ahead and never taken (a wrong setting stops tune before it opens the plant) is
    closed and its shared folder removed, and stdout, a pipe here, comes out whole."""
    import glob
    import os
    import tempfile

    proc = subprocess.Popen([sys.executable, "-m", "pilead_fmi.cli", "tune", "--ti0", "-1",
                             "--log-dir", str(tmp_path)], stderr=subprocess.PIPE, text=True)
    _, err = proc.communicate()
    assert proc.returncode == 2 and "--ti0" in err
    for base in ("/dev/shm", tempfile.gettempdir()):
        assert not glob.glob(os.path.join(base, f"pilead-fmi-{proc.pid}-*"))
    done = subprocess.run([sys.executable, "-m", "pilead_fmi.cli", "inspect", "--json",
                           str(actuator)], capture_output=True, text=True)
    assert done.returncode == 0 and json.loads(done.stdout)["variables"]


@pytest.mark.parametrize("json_flag", [(), ("--json",)], ids=["text", "json"])
def test_a_reader_that_left_ends_the_command_quietly_with_141(actuator, json_flag):
    """``| head`` closes the pipe: no error line about a broken pipe, and the exit code a
    shell tool gives (128 + SIGPIPE). The text (4 kB) is lost in the flush at exit, the JSON
    (12 kB, more than stdout's buffer) while it is printed."""
    import os

    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first byte
    try:
        done = subprocess.run([sys.executable, "-m", "pilead_fmi.cli", "inspect", *json_flag,
                               str(actuator)], stdout=write, stderr=subprocess.PIPE, text=True)
    finally:
        os.close(write)
    assert (done.returncode, done.stderr) == (141, "")


def test_the_command_line_gives_blas_one_thread_unless_the_user_chose(actuator):
    """Set before numpy loads its BLAS: a pool of two threads spins against the figure
    process for the cores (a replay's detrending ran 16 times slower). A user's own setting
    stands."""
    import os

    code = ("import contextlib, io, os, sys\n"
            "from pilead_fmi import cli\n"
            "assert 'numpy' not in sys.modules\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    cli.main(['inspect', sys.argv[1]])\n"
            "print(os.environ['OPENBLAS_NUM_THREADS'], 'numpy' in sys.modules)")
    for given, want in ((None, "1"), ("2", "2")):
        env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
        if given:
            env["OPENBLAS_NUM_THREADS"] = given
        done = subprocess.run([sys.executable, "-c", code, str(actuator)], env=env,
                              capture_output=True, text=True, check=True)
        assert done.stdout.split() == [want, "True"]


@pytest.mark.slow
def test_zn_alone_with_json_on_stdout(tmp_path, capsys):
    assert main(["zn", "--log", "off", "--no-plots", "--json", "-", "--log-dir",
                 str(tmp_path)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["zn"]) >= {"Ku", "Tu", "Kp", "Ti", "Td"}
    assert [e["controller"] for e in data["evaluation"]] == ["PID"]
    assert "ti_search" not in data and data["completed"] is True


def test_an_output_folder_that_is_a_file_is_refused_before_anything_runs(tmp_path, capsys):
    """A typo that names a file as the output folder costs one line, not a whole session
    that then cannot be written (it was exit 3, 'Not a directory')."""
    taken = tmp_path / "result.json"
    taken.write_text("{}")
    matrix = Path(__file__).resolve().parents[1] / "examples" / "matrix.toml"
    for argv, option in ((["tune", "--log-dir", taken], "--log-dir"),
                         (["zn", "--log-dir", taken / "sub"], "--log-dir"),
                         (["batch", matrix, "--out", taken], "--out")):
        code = main([str(a) for a in argv])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1, err
        assert err[0].startswith(f"pilead-fmi {argv[0]}: error: {option}: {taken}"), err
    assert taken.read_text() == "{}" and not list(tmp_path.glob("*/"))



def test_a_missing_fmu_is_named_before_its_wiring(tmp_path, capsys):
    """An FMU path that is not there is the first thing wrong, whatever else is missing; a
    built-in plant's name given as a file points to --model."""
    cases = ((["--fmu", str(tmp_path / "drive.fmu")],
              f"--fmu: FMU {tmp_path / 'drive.fmu'} not found: check the path"),
             (["--fmu", "vcm_actuator"],
              "--fmu: no file 'vcm_actuator'; vcm_actuator is a built-in plant: give "
              "--model vcm_actuator (a path ending in .fmu for an FMU file)"))
    for argv, line in cases:
        code = main(["tune", *argv, "--log-dir", str(tmp_path / "logs")])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and err == [f"pilead-fmi tune: error: {line}"], err
    assert not (tmp_path / "logs").exists()

@pytest.mark.slow
def test_a_result_json_that_cannot_be_written_keeps_the_session(tmp_path, capsys):
    """The --json file passed the check before the session, and the disk is full when it is
    written: one line saying where the result is; the session's result and plots are kept."""
    code = main(["zn", "--log", "off", "--json", "/dev/full", "--log-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    (folder,) = tmp_path.iterdir()
    assert code == 3 and err[-1] == (
        "pilead-fmi zn: error: the result JSON could not be written to /dev/full (No space "
        f"left on device): it is in {folder / 'result.json'}")
    assert json.loads((folder / "result.json").read_text())["completed"] is True
    assert {p.name for p in folder.glob("*.png")} == {"fig10_pid.png", "fig11_margins.png"}


def test_zn_refuses_the_options_only_tune_reads(capsys):
    """zn runs no step 1-3 nor the PI / PI-Lead comparison: their options were accepted and
    silently had no effect."""
    for option in ("--ti0 0.5", "--kp-scan full", "--compare-steps 0.001,0.002"):
        with pytest.raises(SystemExit) as done:
            main(["zn", *option.split()])
        err = capsys.readouterr().err.strip()
        assert done.value.code == 2
        assert err == f"pilead-fmi: error: unrecognized arguments: {option} (see --help)"


def _python(code: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, **kwargs)


def test_a_sigterm_while_starting_gets_its_line():
    # As the command: from the package's import on, before the command line is parsed.
    early = _python("import sys; sys.argv[0] = '/x/pilead-fmi'; import pilead_fmi, os, "
                    "signal; os.kill(os.getpid(), signal.SIGTERM); import time; time.sleep(9)")
    assert early.returncode == 143 and "terminated while starting" in early.stderr
    later = _python("import os, signal, sys; sys.argv = ['pilead-fmi', 'zn']\n"
                    "from pilead_fmi import cli\n"
                    "cli.build_parser = lambda: os.kill(os.getpid(), signal.SIGTERM)\n"
                    "cli.run()")
    assert later.returncode == 143 and "Traceback" not in later.stderr, later.stderr
    assert later.stderr.strip() == "pilead-fmi: terminated while starting; nothing ran"
    imported = _python("import pilead_fmi, signal; "
                       "assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL")
    assert imported.returncode == 0, "a program that imports the package keeps its SIGTERM"


def test_stdout_closed_or_full_is_one_line(faulty):
    closed = subprocess.run(f"{sys.executable} -m pilead_fmi.cli inspect {faulty} >&-",
                            shell=True, capture_output=True, text=True, timeout=120)
    assert closed.returncode == 0 and "Traceback" not in closed.stderr, closed.stderr
    full = subprocess.run(f"{sys.executable} -m pilead_fmi.cli inspect {faulty} > /dev/full",
                          shell=True, capture_output=True, text=True, timeout=120)
    assert full.returncode == 3 and "Traceback" not in full.stderr, full.stderr
    line = full.stderr.strip().splitlines()[-1]
    assert "No space left on device" in line and "stdout could not be written" in line
