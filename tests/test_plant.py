"""Opening FMUs: every bad input ends in one line that names the thing and the fix."""

from __future__ import annotations

import json
import re
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from pilead_fmi.builtin import PROFILES
from pilead_fmi.cli import main
from pilead_fmi.control import Controller
from pilead_fmi.errors import InputError
from pilead_fmi.loop import Envelope, Experiment, Wiring, simulate
from pilead_fmi.plant import Plant

TUNE = ["tune", "--input", "u", "--output", "y", "--kp0", "100", "--travel=-1,1",
        "--log", "off", "--no-plots"]


def repack(src: Path, dst: Path, drop=lambda name: False, xml=None, extra=None) -> Path:
    """A copy of an FMU with entries dropped, the model description edited, entries added."""
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            if drop(item.filename):
                continue
            data = zi.read(item.filename)
            if item.filename == "modelDescription.xml" and xml:
                data = xml(data.decode()).encode()
            zo.writestr(item.filename, data)
        for name, data in (extra or {}).items():
            zo.writestr(name, data)
    return dst


def run_cli(args, capsys, tmp_path=None):
    if tmp_path is not None:
        args = [*args, "--log-dir", str(tmp_path / "logs")]
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def one_line(err):
    lines = [ln for ln in err if not ln.startswith(("WARNING", "INFO", "DEBUG"))]
    assert len(lines) == 1, err
    assert "Traceback" not in lines[0]
    return lines[0]


def test_missing_path(capsys):
    code, err = run_cli(["inspect", "/no/such/plant.fmu"], capsys)
    assert code == 2 and "not found" in one_line(err) and "check the path" in one_line(err)


def test_not_a_zip(tmp_path, capsys):
    bad = tmp_path / "plant.fmu"
    bad.write_text("not a zip")
    code, err = run_cli(["inspect", str(bad)], capsys)
    assert code == 2 and "not a zip" in one_line(err)


def test_no_model_description(faulty, tmp_path, capsys):
    bad = repack(faulty, tmp_path / "x.fmu", drop=lambda n: n == "modelDescription.xml")
    code, err = run_cli(["inspect", str(bad)], capsys)
    assert code == 2 and "no modelDescription.xml" in one_line(err)


def test_zip_entry_outside_its_folder(faulty, tmp_path, capsys):
    bad = repack(faulty, tmp_path / "x.fmu", extra={"../evil.sh": b"rm -rf /"})
    code, err = run_cli(["inspect", str(bad)], capsys)
    assert code == 2 and "points outside its folder" in one_line(err)
    assert not (tmp_path / "evil.sh").exists()


def test_no_binary_for_this_platform_names_the_ones_it_has(faulty, tmp_path, capsys):
    bad = repack(faulty, tmp_path / "x.fmu", drop=lambda n: n.startswith("binaries/"),
                 extra={"binaries/win64/faulty.dll": b"MZ"})
    code, err = run_cli([*TUNE, "--fmu", str(bad)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "no binary for linux64" in line and "win64" in line


def me_only(xml: str) -> str:
    """A model description without its CoSimulation element: what ME-only exporters ship."""
    return re.sub(r"<CoSimulation[^>]*(/>|>.*?</CoSimulation>)", "", xml, flags=re.S)


def test_an_interface_the_fmu_lacks_is_one_line(faulty, fmus, tmp_path, capsys):
    code, err = run_cli([*TUNE, "--fmu", str(faulty), "--interface", "me"], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "has no ModelExchange interface (it has: CoSimulation)" in line
    assert "use --interface cs or auto" in line
    bad = repack(fmus[("linear_servo", 3)], tmp_path / "x.fmu", xml=me_only)
    code, err = run_cli([*TUNE, "--fmu", str(bad), "--interface", "cs"], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "has no CoSimulation interface (it has: ModelExchange)" in line
    assert "use --interface me or auto" in line


def test_missing_fmi_function(faulty, tmp_path, capsys):
    stub = tmp_path / "stub.c"
    stub.write_text('const char* fmi2GetVersion(void) { return "2.0"; }\n'
                    'const char* fmi2GetTypesPlatform(void) { return "default"; }\n')
    lib = tmp_path / "faulty.so"
    subprocess.run(["cc", "-shared", "-fPIC", str(stub), "-o", str(lib)], check=True)
    bad = repack(faulty, tmp_path / "x.fmu", drop=lambda n: n.startswith("binaries/"),
                 extra={"binaries/linux64/faulty.so": lib.read_bytes()})
    code, err = run_cli([*TUNE, "--fmu", str(bad)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "lacks the FMI function fmi2SetDebugLogging and 31 more" in line


def test_unknown_variable_lists_close_matches(faulty, tmp_path, capsys):
    code, err = run_cli([*TUNE, "--fmu", str(faulty), "--output", "yy"], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "no output 'yy'" in line and "did you mean y" in line


def test_wrong_causality(faulty, tmp_path, capsys):
    args = ["tune", "--input", "y", "--output", "u", "--kp0", "100", "--log", "off"]
    code, err = run_cli([*args, "--fmu", str(faulty)], capsys, tmp_path)
    assert code == 2 and "causality" in one_line(err)


@pytest.mark.parametrize("version,old,new", [(2, '<Real unit="m" />', "<Integer />"),
                                             (3, '<Float64 name="y"', '<Float32 name="y"')])
def test_wrong_output_type(fmus, tmp_path, capsys, version, old, new):
    src = fmus[("faulty", version)]
    with zipfile.ZipFile(src) as z:
        xml = z.read("modelDescription.xml").decode()
    if version == 2:  # the output y's type element
        start = xml.index('name="y"')
        head, tail = xml[:start], xml[start:]
        tail = re.sub(r"<Real[^>]*/>", new, tail, count=1)
        edit = lambda _x: head + tail  # noqa: E731
    else:
        assert old in xml
        edit = lambda x: x.replace(old, new)  # noqa: E731
    bad = repack(src, tmp_path / "x.fmu", xml=edit)
    code, err = run_cli([*TUNE, "--fmu", str(bad)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and ("Integer" if version == 2 else "Float32") in line
    assert "must be Float64" in line


def test_fmu_that_cannot_take_the_loop_step(faulty, tmp_path, capsys):
    code, err = run_cli([*TUNE, "--fmu", str(faulty), "--param", "min_step=0.001"], capsys,
                        tmp_path)
    line = one_line(err)
    assert code == 2 and "cannot take a communication step of 0.0001 s" in line
    assert "minimum of 0.001 s" in line


def test_unknown_parameter(faulty, tmp_path, capsys):
    code, err = run_cli([*TUNE, "--fmu", str(faulty), "--param", "gainn=2"], capsys, tmp_path)
    assert code == 2 and "no parameter 'gainn'" in one_line(err)


def test_fmu_error_during_a_step_names_time_and_status(faulty, tmp_path, capsys):
    code, err = run_cli([*TUNE, "--fmu", str(faulty), "--param", "fail_time=0.25"], capsys,
                        tmp_path)
    line = one_line(err)
    assert code == 3 and "returned error in doStep at t = 0.2500 s" in line
    assert "simulated failure" in line
    # What ran is kept: the result file records the failed run.
    result = json.loads(next((tmp_path / "logs").glob("*/result.json")).read_text())
    assert result["completed"] is False and result["experiments"] == 1


def test_plant_refuses_to_run_once_closed(faulty):
    plant = Plant(faulty, "u", "y", "d")
    plant.close()
    with pytest.raises(InputError, match="closed"):
        plant.reset()


def test_reset_keeps_the_library_loaded(actuator):
    """Many experiments on one plant: the compiled loop's function pointers stay valid."""
    p = PROFILES["vcm_actuator"]
    with Plant(actuator, p.input, p.output, p.disturbance, p.extras) as plant:
        u_ff = plant.get(["u_ff"])[0]
        exp = Experiment(Controller.pi(300, 0.1), 0.009, 0.2, u_ff=u_ff)
        wiring = Wiring("x", "contact", "noise_seed")
        first = simulate(plant, exp, Envelope(-0.01, 0.03), wiring, seed=5)
        for _ in range(20):
            again = simulate(plant, exp, Envelope(-0.01, 0.03), wiring, seed=5)
        assert np.array_equal(first.y_measured, again.y_measured)
