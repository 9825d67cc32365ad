"""Inputs that used to be accepted and are refused in one line, exit 2, before anything runs
(issue 27, round three): an empty matrix file, settings past their physical bounds.

The command line runs for real, in a subprocess; nothing is mocked.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pilead_fmi.batch import matrix, validate
from pilead_fmi.errors import InputError
from pilead_fmi.tuning import TuningSettings


def pilead(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pilead_fmi.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


@pytest.mark.parametrize("text", ["", "\n\n", "# a matrix, to be written\n"],
                         ids=["empty", "blank-lines", "a-comment"])
def test_an_empty_matrix_is_refused_in_one_line(tmp_path, text):
    """It ran one default scenario and passed: a CI job green on nothing it meant."""
    path = tmp_path / "m.toml"
    path.write_text(text)
    out = tmp_path / "out"
    done = pilead("batch", str(path), "--out", str(out), cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.splitlines()
    assert line.startswith("pilead-fmi batch: error: m.toml is empty")
    assert not out.exists()


def test_a_matrix_of_one_default_scenario_still_runs_when_it_says_so(tmp_path):
    """A [scenario] table, even an empty one, is a matrix of one: only nothing at all is."""
    path = tmp_path / "m.toml"
    path.write_text("[scenario]\n")
    assert len(matrix.load(path, out=tmp_path / "out").scenarios) == 1


ABSURD = [
    ("periods", 1e-300, "must be at least 2 periods: the growth per cycle is fitted"),
    ("coarse_periods", 0.5, "must be at least 2 periods"),
    ("coarse_periods", 1e9, "must be at most 1000 periods"),
    ("ti0", 1e-300, "must be at least 1e-05 s"),
    ("refine", 1e-300, "must be at least 0.0001"),
    ("min_duration", 1e-300, "must be at least 0.01 s"),
    ("step_duration", 1e-9, "must be at least 0.01 s: a step run shorter than 10 ms"),
    ("disturbance_hold", 1e-300, "must be at least 0.001 s"),
    ("pid_filter_hz", 1e-300, "must be at least 1 Hz"),
    ("pid_filter_hz", 1e12, "must be at most 500000 Hz, the Nyquist frequency"),
    ("disturbance_ramp", -1.0, "must be a time from 0 to 600 s"),
    ("disturbance_start", 1e300, "must be a time from 0 to 600 s"),
    ("disturbance_force", -1e308, "must be at most 1e+12 in magnitude, in the disturbance"),
]


@pytest.mark.parametrize("name,value,needle", ABSURD, ids=[f"{n}={v:g}" for n, v, _ in ABSURD])
def test_absurd_settings_name_their_bound_and_its_reason(name, value, needle):
    with pytest.raises(InputError) as exc:
        TuningSettings(**{name: value})
    assert exc.value.field == name and needle in exc.value.message


def test_the_settings_the_tests_and_the_paper_use_pass_their_bounds():
    TuningSettings()
    TuningSettings(periods=6, min_duration=0.3, max_duration=1.5, step_duration=0.5,
                   refine=0.05, disturbance_start=0.3, disturbance_hold=0.2,
                   disturbance_duration=0.8, disturbance_ramp=0.0)


def test_periods_1e300_in_a_matrix_is_refused_at_the_check_with_its_line(tmp_path):
    """settings.periods = 1e-300 passed the check and ran."""
    path = tmp_path / "m.toml"
    path.write_text('[scenario]\nprocedure = "zn"\nfmu = "linear_servo"\nlog = "off"\n'
                    '[scenario.settings]\nkp0 = 300\nperiods = 1e-300\n')
    found = validate.check_specs(matrix.load(path, out=tmp_path / "out").scenarios)
    assert [(f, "must be at least 2 periods" in t) for _, f, t, _ in found] == \
        [("settings.periods", True)]
    out = tmp_path / "out"
    done = pilead("batch", str(path), "--out", str(out), cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.splitlines()
    assert line.startswith("pilead-fmi batch: error: m.toml:7: scenario.settings.periods: "
                           "must be at least 2 periods")
    assert not out.exists()


# -- replay --against an FMU that fails ---------------------------------------------------------


@pytest.fixture(scope="module")
def faulty_log(faulty, tmp_path_factory) -> Path:
    """Two short P experiments of the faulty integrator, recorded with every tick."""
    from pilead_fmi.control import Controller
    from pilead_fmi.loop import Experiment
    from pilead_fmi.record import SessionRecorder
    from pilead_fmi.runners import open_plant
    from pilead_fmi.session import Session
    from pilead_fmi.wiring import PlantSpec

    path = tmp_path_factory.mktemp("against") / "session.mcap"
    runner, setup = open_plant(PlantSpec(fmu=str(faulty), input="u", output="y"))
    recorder = SessionRecorder(path, level="full", metadata={
        "plant": {"fmu": str(faulty), "input": "u", "output": "y"}})
    with runner.plant:
        session = Session(runner, setup, recorders=[recorder])
        for kp in (100.0, 200.0):
            session.run(Experiment(Controller.p(kp), 0.005, 0.3))
    recorder.close()
    return path


@pytest.mark.parametrize("param,cause", [
    ("fail_time=0.1", "experiment 0: the FMU returned status 3 (error) at t = 0.1000 s: "
                      "simulated failure at t = 0.1 s"),
    ("nan_time=0.1", "experiment 0: its output 'y' is NaN from t = 0.1001 s"),
], ids=["error-status", "nan-output"])
def test_replay_against_an_fmu_that_fails_exits_3_naming_it(faulty, faulty_log, tmp_path,
                                                            param, cause):
    """It exited 0 with the failure in a table column (and a NaN output left out of the fit
    read rms_error 0): a model check green on a model that cannot run the log."""
    report = tmp_path / "against.json"
    done = pilead("replay", str(faulty_log), "--against", str(faulty), "--param", param,
                  "--json", str(report), cwd=tmp_path)
    assert done.returncode == 3, done.stderr
    (line,) = done.stderr.splitlines()
    assert line.startswith(f"pilead-fmi replay: error: {faulty.name} failed in 2 of 2 "
                           "experiment(s) driven open loop: ")
    assert cause in line
    rows = json.loads(report.read_text())["experiments"]  # the report is kept
    assert [r["compared"] for r in rows] == [1001, 1001] and all(r["fmu_error"] for r in rows)
    assert "rms_error" in done.stdout  # and the table printed before the line


def test_replay_against_an_fmu_that_runs_the_log_exits_0(faulty, faulty_log, tmp_path):
    done = pilead("replay", str(faulty_log), "--against", str(faulty), "--json", "-",
                  cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert data["rms_error"] == 0.0 and not any(r["fmu_error"] for r in data["experiments"])


# -- the real cause: a plant with no lag of its own, a NaN at the start -------------------------


def integrator(faulty: Path, *extra: str) -> list[str]:
    """The faulty model with no fault switched on: y' = K u, a pure integrator."""
    return ["--fmu", str(faulty), "--input", "u", "--output", "y", "--no-plots",
            "--robustness", "off", "--log", "off", *extra]


@pytest.mark.slow
def test_a_pure_integrator_is_named_as_such_in_zn(faulty, tmp_path):
    """It read "the output may be too coarse or noisy" (or "confirm: must be positive"):
    the P loop on K/s oscillates only at the Nyquist rate, by the tick's delay."""
    done = pilead("zn", *integrator(faulty, "--kp0", "300", "--log-dir", str(tmp_path)),
                  cwd=tmp_path)
    assert done.returncode == 3, done.stderr
    line = done.stderr.splitlines()[-1]
    assert "Traceback" not in done.stderr and "too coarse" not in line
    assert "Ziegler-Nichols: the P loop decays at every Kp up to " in line
    assert "only the sampling makes it oscillate" in line and "Nyquist" in line
    assert "no lag or dead time of its own (it acts as a pure integrator)" in line


@pytest.mark.slow
def test_a_pure_integrator_is_named_as_such_in_step_1(faulty, tmp_path):
    """Step 1 read an ultimate Ti of half a tick and went on to step 2's "band unreachable
    ... give a lower --kp0" three times over: a type-two loop decays at any Ti."""
    done = pilead("tune", *integrator(faulty, "--kp0", "300", "--log-dir", str(tmp_path)),
                  cwd=tmp_path)
    assert done.returncode == 3, done.stderr
    line = done.stderr.splitlines()[-1]
    assert "step 1: the PI loop decays at every Ti down to Ti = " in line
    assert "a type-two loop" in line and "pure integrator" in line
    assert "give a lower --kp0" not in line and "step 2" not in line


@pytest.mark.slow
def test_a_nan_in_the_loop_gain_search_says_nan(faulty, tmp_path):
    """The search for k (the start of a tune without --kp0) lowered k run after run on a
    NaN output and ended "no P gain with an overshoot of 10 % in 40 runs; give --kp0 K"."""
    done = pilead("tune", *integrator(faulty, "--u-range=-10,10", "--param", "nan_time=0.01",
                                      "--log-dir", str(tmp_path)), cwd=tmp_path)
    assert done.returncode == 3, done.stderr
    (line,) = [ln for ln in done.stderr.splitlines() if ln.startswith("pilead-fmi")]
    assert line.startswith("pilead-fmi tune: error: loop gain k: the measured output is NaN "
                           "or infinite in every run")
    assert "from t = 0.0101 s of the first" in line and "--kp0" not in line
