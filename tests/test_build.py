"""The FMUs built from our C sources: valid, complete, loadable and steppable by fmpy."""

from __future__ import annotations

import json
import subprocess
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from pilead_fmi.cli import main
from pilead_fmi.fmi import FMI2_CS, FMI2_ME, FMI3_ALL

ALL = [(m, v) for m in ("vcm_actuator", "linear_servo", "faulty") for v in (2, 3)]
INPUTS = {"vcm_actuator": "u", "linear_servo": "command", "faulty": "u"}


@pytest.mark.parametrize("model,version", ALL)
def test_fmu_validates_clean(fmus, model, version):
    assert validate_fmu(str(fmus[(model, version)])) == []


@pytest.mark.parametrize("model,version", ALL)
def test_fmu_exports_every_fmi_function(fmus, model, version, tmp_path):
    platform = fmpy.platform if version == 2 else fmpy.platform_tuple
    with zipfile.ZipFile(fmus[(model, version)]) as z:
        names = z.namelist()
        lib = f"binaries/{platform}/{model}.so"
        assert lib in names
        z.extract(lib, tmp_path)
        if version == 3:
            assert "sources/buildDescription.xml" in names
        assert "sources/model.c" in names
    out = subprocess.run(["nm", "-D", "--defined-only", str(tmp_path / lib)],
                         capture_output=True, text=True, check=True).stdout
    exported = {line.split()[-1] for line in out.splitlines() if line.strip()}
    # Our models have both interfaces in one binary (the faulty test model only CS).
    required = set(FMI3_ALL) if version == 3 else set(FMI2_CS) | (
        set(FMI2_ME) if model != "faulty" else set())
    assert len(required) == {2: 44 if model != "faulty" else 34, 3: 75}[version]
    assert required <= exported
    # Nothing but the FMI API leaks out of the binary.
    assert {s for s in exported if not s.startswith(f"fmi{version}")} <= {"_init", "_fini"}


@pytest.mark.parametrize("model,version", ALL)
def test_fmu_steps_through_fmpy(fmus, model, version):
    name = INPUTS[model]
    signal = np.array([(0.0, 1.0), (1.0, 1.0)], dtype=[("time", float), (name, float)])
    res = fmpy.simulate_fmu(str(fmus[(model, version)]), stop_time=0.05, step_size=1e-4,
                            output_interval=1e-4, input=signal)
    assert len(res) == 501
    assert np.all(np.isfinite(res[res.dtype.names[1]]))


@pytest.mark.slow
@pytest.mark.parametrize("model,version", [(m, v) for m, v in ALL if m != "faulty"])
def test_model_exchange_through_fmpy_agrees_with_co_simulation(fmus, model, version):
    """Another importer (fmpy's own, with CVode and its event handling) runs our Model
    Exchange interface to the co-simulation's trajectory: the states, the sensor's time
    events and, on the actuator, the breakaway and the end stop it reaches at 5 V."""
    disturbance = {"linear_servo": "load", "vcm_actuator": "F_d"}[model]
    signal = np.array([(0.0, 5.0, 0.0), (1.0, 5.0, 0.0)],
                      dtype=[("time", float), (INPUTS[model], float), (disturbance, float)])
    true = {"linear_servo": "position_true", "vcm_actuator": "x"}[model]
    runs = {kind: fmpy.simulate_fmu(str(fmus[(model, version)]), fmi_type=kind, stop_time=0.2,
                                    step_size=1e-4, output_interval=1e-3, input=signal,
                                    relative_tolerance=1e-10, output=[true], **options)
            for kind, options in (("ModelExchange", {"record_events": False}),
                                  # the actuator's CS at a fine sub-step: its Euler error is
                                  # 1 um at the default 1e-5 s
                                  ("CoSimulation", {"start_values": {"substep": 1e-7}}
                                   if model == "vcm_actuator" else {}))}
    me, cs = runs["ModelExchange"][true], runs["CoSimulation"][true]
    # The difference follows CVode's tolerance (6e-10 m at 1e-10 on the exact servo) and, on
    # the actuator, the co-simulation's first-order error at its 1e-7 s sub-step (1e-8 m).
    assert np.max(np.abs(me - cs)) < (1e-8 if model == "linear_servo" else 1e-7)
    assert np.ptp(cs) > 0.01


def test_build_fmu_cli_prints_paths_and_json(fmus, capsys):
    assert main(["build-fmu"]) == 0
    paths = capsys.readouterr().out.split()
    assert sorted(p.rsplit("/", 1)[1] for p in paths) == sorted(
        f"{m}-fmi{v}.fmu" for m in ("vcm_actuator", "linear_servo") for v in (2, 3))
    assert main(["build-fmu", "--model", "linear_servo", "--fmi", "3", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    path = str(fmus[("linear_servo", 3)])
    assert data == [{"model": "linear_servo", "fmi_version": 3, "path": path, "built": False}]


def test_fmi2_and_fmi3_share_the_token(fmus):
    from pilead_fmi.plant import inspect_fmu

    for model in ("vcm_actuator", "linear_servo"):
        a, b = inspect_fmu(fmus[(model, 2)]), inspect_fmu(fmus[(model, 3)])
        assert a.token == b.token and a.fmi_version == "2.0" and b.fmi_version == "3.0"
        assert [v.name for v in a.variables] == [v.name for v in b.variables]


@pytest.mark.parametrize("model,version", [("vcm_actuator", 2), ("linear_servo", 3)])
def test_inspect_lists_variables(fmus, model, version, capsys):
    path = str(fmus[(model, version)])
    assert main(["inspect", path]) == 0
    text = capsys.readouterr().out
    assert INPUTS[model] in text and "parameters:" in text
    assert main(["inspect", path, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["fmi_version"] == f"{version}.0"
    assert data["interfaces"] == ["CoSimulation", "ModelExchange"]
    assert set(data) >= {"fmi_version", "token", "interfaces", "variables", "default_experiment"}
    v = {x["name"]: x for x in data["variables"]}
    assert v[INPUTS[model]]["causality"] == "input"
    assert set(v[INPUTS[model]]) == {"name", "vr", "type", "causality", "variability",
                                     "initial", "unit", "start", "min", "max", "dimensions",
                                     "description"}


def test_no_compiler_is_one_clear_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    monkeypatch.setenv("PILEAD_FMI_CACHE", str(tmp_path))
    assert main(["build-fmu", "--model", "linear_servo", "--fmi", "2"]) == 2
    assert capsys.readouterr().err.strip().endswith("no C compiler found: set CC or install gcc")


def test_a_model_that_does_not_compile_points_to_a_log_that_is_there(tmp_path, monkeypatch,
                                                                      capsys):
    """The full log was in the build's temporary folder, removed with the failure."""
    monkeypatch.setenv("PILEAD_FMI_CACHE", str(tmp_path / "cache"))
    model = tmp_path / "broken"
    model.mkdir()
    (model / "model.c").write_text("int x = ;\n")
    assert main(["build-fmu", "--model", str(model)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "model.c:1:9: error" in line and line.endswith(".log)")
    logfile = Path(line.rsplit("(full log: ", 1)[1][:-1])
    assert logfile.is_file() and "model.c:1:9: error" in logfile.read_text()


@pytest.mark.parametrize("model", ["vcm_actuator", "linear_servo"])
def test_every_parameter_declares_its_range(fmus, model):
    """Each parameter of the built-in models has a min and a max (the glue enforces them at
    initialisation, the plant before): the tool can say what a model accepts."""
    from pilead_fmi.plant import inspect_fmu

    params = [v for v in inspect_fmu(fmus[(model, 2)]).variables
              if v.causality == "parameter" and v.type == "Float64"]
    assert params and all(v.min is not None and v.max is not None and v.min <= v.start <= v.max
                          for v in params), [v.name for v in params if v.min is None or
                                             v.max is None]
