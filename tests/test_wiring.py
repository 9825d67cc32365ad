"""One PlantSpec and one rule set for the wiring: the same spec from Python, the command line,
a matrix and a session log; the same check when the plant opens and before a matrix runs;
errors that name their field, spelled by each front end its own way."""

from __future__ import annotations

import pickle

import pytest

from pilead_fmi.cli import main
from pilead_fmi.errors import InputError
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


def test_opening_the_plant_uses_the_same_rules(actuator):
    with pytest.raises(InputError) as err:
        open_plant(PlantSpec(fmu=str(actuator), input="u", output="contact"))
    assert err.value.field == "output" and "is Boolean, but the output" in err.value.message


def test_settings_name_their_field_without_command_line_spelling():
    with pytest.raises(InputError) as err:
        TuningSettings(kp_range=(2.0, 1.0))
    assert err.value.field == "kp_range" and "--" not in str(err.value)
    assert str(err.value).startswith("kp_range: 2 to 1 is empty or does not contain 1")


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
