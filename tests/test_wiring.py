"""One PlantSpec and one rule set for the wiring: the same spec from Python, the command line,
a matrix and a session log; the same check when the plant opens and before a matrix runs;
errors that name their field, spelled by each front end its own way."""

from __future__ import annotations

import dataclasses
import json
import pickle
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_plant import repack

from pilead_fmi import api, figures
from pilead_fmi.cli import main
from pilead_fmi.control import Controller
from pilead_fmi.errors import InputError
from pilead_fmi.loop import Experiment
from pilead_fmi.plant import inspect_fmu
from pilead_fmi.runners import open_plant
from pilead_fmi.tuning import TuningSettings
from pilead_fmi.wiring import PlantSpec, check_wiring


def test_a_spec_is_one_value_from_python_toml_or_json():
    a = PlantSpec(fmu="drive.fmu", input="u", output="y", record=["v", "i"], travel=[0, 0.05],
                  params={"motor.J": 2e-5, "enabled": True})
    b = PlantSpec(fmu="drive.fmu", input="u", output="y", record=("v", "i"),
                  travel=(0.0, 0.05), params=[("motor.J", 2e-5), ("enabled", True)])
    assert a == b and a.travel == (0.0, 0.05) and a.record == ("v", "i")
    assert PlantSpec.from_json(a.to_json()) == a
    assert pickle.loads(pickle.dumps(a)) == a


def test_a_log_of_an_older_version_names_its_plant_as_it_did():
    old = {"fmu": None, "model": "linear_servo", "fmi_version": 3, "extras": ["x"],
           "params": {"gain": 0.1}, "contact": None}
    assert PlantSpec.from_json(old) == PlantSpec(model="linear_servo", fmi=3,
                                                 params={"gain": 0.1})
    drive = {"fmu": "d.fmu", "input": "u", "output": "y", "contact": "c", "extras": ["v", "c"]}
    assert PlantSpec.from_json(drive).record == ("v",)


@pytest.mark.parametrize("kwargs,field,message", [
    ({"input": "u"}, "input", "vcm_actuator is a built-in plant with its own wiring"),
    ({"fmu": "d.fmu", "input": "u"}, "output", "d.fmu needs its output named"),
    ({"travel": (0.05, 0.0)}, "travel", "must be two finite numbers LO < HI"),
    ({"u_range": (-24, float("inf"))}, "u_range", "must be two finite numbers LO < HI"),
    ({"model": "servo"}, "model", "unknown built-in plant 'servo'"),
    ({"fmi": 4}, "fmi", "unknown FMI version 4"),
    ({"params": {"m": "heavy"}}, "params.m", "must be a finite number"),
])
def test_a_spec_checks_what_it_can_alone(kwargs, field, message):
    with pytest.raises(InputError) as err:
        PlantSpec(**kwargs)
    assert err.value.field == field and message in err.value.message
    assert isinstance(err.value, ValueError)  # a library caller's except ValueError holds


def test_the_rules_against_the_model_description(actuator):
    info = inspect_fmu(actuator)
    ok = PlantSpec(fmu=str(actuator), input="u", output="x_meas", disturbance="F_d",
                   true_output="x", contact="contact", record=("v", "contact"),
                   seed_param="noise_seed", params={"m": 0.6})
    assert check_wiring(ok, info) == []
    bad = PlantSpec(fmu=str(actuator), input="x", output="contact", disturbance="F_dd",
                    true_output="contact", contact="x", record=("m",), seed_param="x",
                    params={"noise_sed": 1.0, "m": True})
    problems = {e.field: e.message for e in check_wiring(bad, info)}
    assert list(problems) == ["input", "output", "disturbance", "true_output", "contact",
                              "record", "seed_param", "params.noise_sed", "params.m"]
    assert "'x' has causality output, but the input must be an input" in problems["input"]
    assert "'contact' is Boolean, but the output must be Float64 (Real)" in problems["output"]
    assert "no disturbance input 'F_dd': did you mean F_d?" in problems["disturbance"]
    assert "'x' is Float64, but the contact flag must be Boolean" in problems["contact"]
    assert "'m' has causality parameter, but the recorded output" in problems["record"]
    assert "no numeric parameter 'x' for the noise seed" in problems["seed_param"]
    assert "no parameter 'noise_sed' to set: did you mean noise_seed" in problems[
        "params.noise_sed"]
    assert "'m' is Float64: give a number, not true" in problems["params.m"]
    # A suggestion is a variable that can play the part: 'noise' is a parameter, no input.
    (typo,) = check_wiring(dataclasses.replace(ok, input="nois"), info)
    assert typo.field == "input" and "noise" not in typo.message
    (typo,) = check_wiring(dataclasses.replace(ok, input="uu"), info)
    assert "has no input 'uu': did you mean u?" in typo.message
    narrow = dataclasses.replace(ok, seed_param="m")  # a numeric parameter of [0.001, 100] kg
    (problem,) = check_wiring(narrow, info)
    assert problem.field == "seed_param" and "'m' takes [0.001, 100] kg, but the noise seeds " \
        "are whole numbers from 1 to 2147483647" in problem.message


def test_an_fmu_files_spec_records_no_built_in_model():
    spec = PlantSpec(fmu="drive.fmu", input="u", output="y")
    assert "model" not in spec.to_json() and PlantSpec.from_json(spec.to_json()) == spec


def test_opening_the_plant_uses_the_same_rules(actuator):
    with pytest.raises(InputError) as err:
        open_plant(PlantSpec(fmu=str(actuator), input="u", output="contact"))
    assert err.value.field == "output" and "is Boolean, but the output" in err.value.message
    with pytest.raises(InputError) as err:  # a library caller learns which field is at fault
        open_plant(PlantSpec(fmu="nope.fmu", input="u", output="y"))
    assert err.value.field == "fmu" and "nope.fmu not found" in err.value.message


def test_settings_name_their_field_without_command_line_spelling():
    with pytest.raises(InputError) as err:
        TuningSettings(kp_range=(2.0, 1.0))
    assert err.value.field == "kp_range" and "--" not in str(err.value)
    assert str(err.value).startswith("kp_range: 2 to 1 is empty or does not contain 1")


@pytest.mark.slow
def test_the_command_line_spells_the_field_as_its_option(actuator, tmp_path, capsys):
    args = ["tune", "--fmu", str(actuator), "--input", "u", "--output", "x_meas",
            "--param", "mass=1", "--log", "off", "--no-plots", "--log-dir", str(tmp_path)]
    assert main(args) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("pilead-fmi tune: error: --param mass: vcm_actuator-fmi2.fmu has "
                           "no parameter 'mass' to set")
    assert main(["tune", "--model", "linear_servo", "--record", "rate", "--log", "off"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == ("pilead-fmi tune: error: --record: linear_servo is a built-in plant with "
                    "its own wiring; a variable name is for an FMU file")


# -- the wiring options of a vendor FMU ----------------------------------------------------


@pytest.fixture(scope="module")
def vendor(fmus, tmp_path_factory) -> Path:
    """The linear servo as a vendor would ship it: a current-commanded rotary axis whose
    description declares its units (A in, rad out) and the drive's range of +-5 A."""
    def declare(xml: str) -> str:
        xml = xml.replace('<Unit name="V" />',
                          '<Unit name="A" />\n    <Unit name="V" />\n    <Unit name="rad" />')
        xml = re.sub(r'(name="command"[^>]*>\s*)<Real unit="V"',
                     r'\1<Real unit="A" min="-5" max="5"', xml)
        for name in ("position", "position_true"):
            xml = re.sub(rf'(name="{name}"[^>]*>\s*)<Real unit="m"', r'\1<Real unit="rad"', xml)
        return xml

    return repack(fmus[("linear_servo", 2)], tmp_path_factory.mktemp("vendor") / "axis.fmu",
                  xml=declare)


AXIS = ["--input", "command", "--output", "position", "--disturbance", "load",
        "--true-output", "position_true", "--seed-param", "seed"]


@pytest.mark.slow
def test_a_vendor_fmu_tunes_in_its_own_units_range_and_press(vendor, tmp_path, capsys):
    code = main(["tune", "--fmu", str(vendor), *AXIS, "--disturbance-force", "0.5",
                 "--param", "noise_amplitude=2e-5", "--log", "off", "--no-plots",
                 "--log-dir", str(tmp_path), "--json", str(tmp_path / "r.json")])
    assert code == 0
    text = capsys.readouterr().out
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["plant"]["units"] == {"input": "A", "output": "rad", "disturbance": "V"}
    assert r["plant"]["u_range"] == [-5.0, 5.0]  # declared: the loop gain k is found from it
    assert r["kp_bar_source"] == "found"
    for head in ("Kp [A/rad]", "x_ref [rad]", "e_ss [rad]", "|u| max [A]", "u noise [A]"):
        assert head in text
    assert " m]" not in text and " V]" not in text
    pressed = [e for e in r["evaluation"] if e["disturbance"]]
    assert [e["controller"] for e in pressed] == ["PI", "PI-Lead"]  # Fig. 9 on a vendor FMU
    beyond = [d for d in r["decisions"] if "beyond the drive's range [-5, 5] A" in d]
    assert len(beyond) == 1 and "does not clip u" in beyond[0]  # said once
    assert not any("has no effect" in d for d in r["decisions"])  # the seed reached the FMU


def test_the_true_output_and_the_seed_reach_the_fmu(vendor):
    exp = Experiment(Controller.pi(300.0, 0.3), 0.01, 0.3)
    wired = PlantSpec(fmu=str(vendor), input="command", output="position",
                      true_output="position_true", seed_param="seed",
                      params={"noise_amplitude": 1e-4})
    runner, setup = open_plant(wired)
    with runner.plant:
        a, b, a2 = (runner.run(exp, 0, seed) for seed in (1, 2, 1))
    assert setup.notes == () and setup.u_range == (-5.0, 5.0)
    assert np.all(np.isfinite(a.y_true)) and not np.array_equal(a.y_true, a.y_measured)
    assert np.array_equal(a.y_measured, a2.y_measured)
    assert not np.array_equal(a.y_measured, b.y_measured)
    runner, setup = open_plant(dataclasses.replace(wired, seed_param=None, u_range=(-1, 1)))
    with runner.plant:
        a, b = (runner.run(exp, 0, seed) for seed in (1, 2))
    assert np.array_equal(a.y_measured, b.y_measured) and setup.u_range == (-1.0, 1.0)
    (note,) = setup.notes
    assert note.startswith("the seed (--seed) has no effect on axis.fmu")


@pytest.mark.slow
def test_the_press_needs_a_force_where_the_weight_is_unknown(tmp_path):
    short = TuningSettings(kp0=300.0, periods=6, min_duration=0.4, max_duration=3.0,
                           step_duration=0.6, compare_steps=(0.01,), refine=0.05,
                           disturbance_start=0.3, disturbance_hold=0.3,
                           disturbance_duration=1.0)
    servo = PlantSpec(model="linear_servo")  # a disturbance input, no weight
    out = api.tune(servo, short, log="off", log_dir=tmp_path, plots=False, progress=False)
    assert not any(e["disturbance"] for e in out.result["evaluation"])
    (skip,) = [d for d in out.result["decisions"] if "no disturbance run" in d]
    assert "give the force on 'load' (--disturbance-force N" in skip
    pressed = dataclasses.replace(short, disturbance_force=0.5)
    out = api.tune(servo, pressed, log="off", log_dir=tmp_path, plots=False, progress=False)
    assert [e["controller"] for e in out.result["evaluation"] if e["disturbance"]] == [
        "PI", "PI-Lead"]


@pytest.mark.slow
def test_figures_are_labelled_in_the_plants_units(vendor, tmp_path):
    short = TuningSettings(periods=6, min_duration=0.4, max_duration=3.0, step_duration=0.6,
                           compare_steps=(0.01,), refine=0.05, disturbance_start=0.3,
                           disturbance_hold=0.3, disturbance_duration=1.0,
                           disturbance_force=0.5)
    axis = PlantSpec(fmu=str(vendor), input="command", output="position", disturbance="load")
    out = api.tune(axis, short, log="off", log_dir=tmp_path, plots=False, progress=False)
    figs = figures.figures(out.tuning, out.session.setup.units)
    labels = {name: [(a.get_xlabel(), a.get_ylabel()) for a in f.axes]
              for name, f in figs.items()}
    assert labels["fig7_overshoot.png"] == [("Kp [A/rad]", "M [%]")]
    assert labels["fig9_disturbance.png"] == [("", "x [rad]"), ("t [s]", "F_d [V]")]
    assert labels["fig10_pid.png"] == [("", "x [rad]"), ("t [s]", "u [A]")]


@pytest.mark.parametrize("args,line", [
    (["--u-range", "2,1"], "--u-range: must be two finite numbers LO < HI (the drive's "
                           "range), got 2, 1"),
    (["--true-output", "angle"], "--true-output: axis.fmu has no true output 'angle'"),
    (["--seed-param", "sed"], "--seed-param: axis.fmu has no numeric parameter 'sed' for the "
                              "noise seed"),
    (["--disturbance-force", "nan"], "--disturbance-force: must be a finite number"),
    (["--param", "seed=true"], "--param seed: axis.fmu: 'seed' is Float64: give a number, not "
                               "true"),
    (["--x-ref", "0.06", "--travel=0,0.05"], "--x-ref: the reference position 0.06 rad lies "
                                             "outside the travel"),
])
@pytest.mark.slow
def test_bad_wiring_options_are_one_line_exit_2(vendor, tmp_path, capsys, args, line):
    wiring = ["--input", "command", "--output", "position"]
    code = main(["tune", "--fmu", str(vendor), *wiring, *args, "--log", "off", "--no-plots",
                 "--quiet", "--log-dir", str(tmp_path)])
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err.startswith(f"pilead-fmi tune: error: {line}"), err


@pytest.mark.slow
def test_the_press_on_a_plant_without_a_disturbance_input_is_refused(vendor, tmp_path, capsys):
    code = main(["tune", "--fmu", str(vendor), "--input", "command", "--output", "position",
                 "--disturbance-force", "0.5", "--log", "off", "--quiet", "--log-dir",
                 str(tmp_path)])
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == ("pilead-fmi tune: error: --disturbance-force: axis.fmu has "
                                 "no disturbance input for the press of Fig. 9: name it "
                                 "(disturbance), or leave the force out")


@pytest.mark.slow
@pytest.mark.parametrize("quiet", [["--quiet"], []], ids=["quiet", "progress"])
def test_no_range_and_no_gain_says_which_to_give(faulty, tmp_path, capsys, quiet):
    """One line, progress or not: the setting is checked before the session's notes (the
    seed's, here) reach stderr."""
    code = main(["zn", "--fmu", str(faulty), "--input", "u", "--output", "y", "--log", "off",
                 *quiet, "--log-dir", str(tmp_path)])
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err.startswith("pilead-fmi zn: error: --u-range: faulty-fmi2.fmu "
                                        "declares no range for its input")


@pytest.mark.slow
def test_progress_off_a_terminal_is_a_line_per_experiment(tmp_path, capsys):
    """As in CI: stderr is a pipe. A line per experiment as it ends, each decision once."""
    args = ["zn", "--model", "linear_servo", "--kp0", "300", "--log", "off", "--no-plots",
            "--log-dir", str(tmp_path)]
    done = subprocess.run([sys.executable, "-m", "pilead_fmi.cli", *args], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    err = done.stderr.splitlines()
    runs = [ln for ln in err if " #" in ln and " -> " in ln]
    result = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert len(runs) == result["experiments"] and "\r" not in done.stderr
    assert runs[0].split("] ", 1)[1].startswith("#0 Ziegler-Nichols: P Kp 300, x_ref 0.009 m")
    # zn never asked for the PI-Lead steps: no word of them not finishing; each decision once
    assert not [ln for ln in err if "the ZN-PID alone" in ln]
    marked = [ln for ln in err if ln.startswith(("! ", "- "))]
    assert len(marked) == len(set(marked))
    assert main([*args, "--quiet"]) == 0
    (quiet,) = capsys.readouterr().err.splitlines()
    assert quiet.startswith("session written to")


@pytest.mark.parametrize("kwargs,field,message", [
    ({"compare_steps": 0.01}, "compare_steps", "must be one or more finite numbers (got 0.01)"),
    ({"kp_range": (0.1,)}, "kp_range", "must be two finite numbers (got (0.1,))"),
    ({"kp0": "300"}, "kp0", "must be a positive number or auto (got '300')"),
    ({"overshoot_band": (40, 30)}, "overshoot_band", "must be LO < HI in (0, 100) %"),
])
def test_a_notebooks_settings_of_the_wrong_shape_are_input_errors(kwargs, field, message):
    """Not a TypeError from deep inside, nor a string shown as if it were a number."""
    with pytest.raises(InputError) as err:
        TuningSettings(**kwargs)
    assert err.value.field == field and message in err.value.message
