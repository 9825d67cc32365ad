"""Opening FMUs: every bad input ends in one line that names the thing and the fix."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from pilead_fmi.builtin import PROFILES
from pilead_fmi.cli import build_parser, main
from pilead_fmi.control import Controller
from pilead_fmi.errors import InputError
from pilead_fmi.loop import Envelope, Experiment, Wiring, simulate
from pilead_fmi.plant import Plant, inspect_fmu

TUNE = ["tune", "--input", "u", "--output", "y", "--kp0", "100", "--travel=-1,1",
        "--log", "off", "--no-plots", "--quiet"]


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


@pytest.mark.slow
def test_no_binary_for_this_platform_names_the_file_and_the_ones_it_has(faulty, tmp_path,
                                                                       capsys):
    bad = repack(faulty, tmp_path / "x.fmu", drop=lambda n: n.startswith("binaries/"),
                 extra={"binaries/win64/faulty.dll": b"MZ"})
    code, err = run_cli([*TUNE, "--fmu", str(bad)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "has no binary binaries/linux64/faulty.so" in line
    assert "its binaries: binaries/win64/faulty.dll" in line
    # A folder for this platform whose binary is named otherwise than the modelIdentifier.
    bad = repack(faulty, tmp_path / "y.fmu", drop=lambda n: n.startswith("binaries/"),
                 extra={"binaries/linux64/Faulty.so": b"\x7fELF"})
    code, err = run_cli([*TUNE, "--fmu", str(bad)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "has no binary binaries/linux64/faulty.so" in line
    assert "its binaries: binaries/linux64/Faulty.so" in line


def me_only(xml: str) -> str:
    """A model description without its CoSimulation element: what ME-only exporters ship."""
    return re.sub(r"<CoSimulation[^>]*(/>|>.*?</CoSimulation>)", "", xml, flags=re.S)


@pytest.mark.slow
def test_an_interface_the_fmu_lacks_is_one_line(faulty, fmus, tmp_path, capsys):
    code, err = run_cli([*TUNE, "--fmu", str(faulty), "--interface", "me"], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "has no ModelExchange interface (it has: CoSimulation)" in line
    assert "use --interface cs or auto" in line
    bad = repack(fmus[("linear_servo", 3)], tmp_path / "x.fmu", xml=me_only)
    servo = [a for a in TUNE if a not in ("u", "y")]
    servo[servo.index("--input") + 1:servo.index("--input") + 1] = ["command"]
    servo[servo.index("--output") + 1:servo.index("--output") + 1] = ["position"]
    code, err = run_cli([*servo, "--fmu", str(bad), "--interface", "cs"], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "has no CoSimulation interface (it has: ModelExchange)" in line
    assert "use --interface me or auto" in line


@pytest.mark.slow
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


@pytest.mark.slow
def test_wrong_causality(faulty, tmp_path, capsys):
    args = ["tune", "--input", "y", "--output", "u", "--kp0", "100", "--log", "off"]
    code, err = run_cli([*args, "--fmu", str(faulty)], capsys, tmp_path)
    assert code == 2 and "causality" in one_line(err)


@pytest.mark.slow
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
    assert "minimum of 0.001 s" in line and "it takes one of 0.001 s" in line


@pytest.mark.slow
@pytest.mark.parametrize("extra,where", [([], "at an end of"), (["--u-ff", "20"], "outside")])
def test_a_rest_input_the_drive_cannot_hold_is_refused(faulty, tmp_path, capsys, extra, where):
    """A 0..10 V drive resting at u = 0 pushes one way only: every P run left the travel
    and the k search ended saying the gain was wrong."""
    code, err = run_cli([*TUNE, "--fmu", str(faulty), "--u-range", "0,10", *extra], capsys,
                        tmp_path)
    assert code == 2 and one_line(err).startswith(
        f"pilead-fmi tune: error: --u-ff: u = {extra[-1] if extra else 0} V at rest lies "
        f"{where} the drive's range [0, 10] V")


@pytest.mark.slow
def test_fmu_that_fails_its_first_step_at_any_tick_is_not_told_to_change_it(faulty, tmp_path,
                                                                           capsys):
    """An FMU whose parameters make every step fail: the tick is not the fault (it was a
    --dt usage error, whatever --dt)."""
    plotted = [a for a in TUNE if a != "--no-plots"]  # the figure process starts first
    code, err = run_cli([*plotted, "--fmu", str(faulty), "--param", "fail_time=0"], capsys,
                        tmp_path)
    line = one_line(err)
    assert code == 3 and "--dt" not in line, line
    assert "failed its first step" in line and "check its parameters (--param)" in line
    assert not list((tmp_path / "logs").glob("*"))  # no session ran: no empty folder of one


def test_unknown_parameter(faulty, tmp_path, capsys):
    code, err = run_cli([*TUNE, "--fmu", str(faulty), "--param", "gainn=2"], capsys, tmp_path)
    assert code == 2 and "no parameter 'gainn'" in one_line(err)


@pytest.mark.slow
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


# -- refusals: what pilead-fmi does not run, in one line, before it runs -------------------


def edited(fmus, tmp_path, version, edit, name="x.fmu"):
    """The faulty test FMU of ``version`` with its model description edited."""
    return repack(fmus[("faulty", version)], tmp_path / name, xml=edit)


def array_u(xml: str) -> str:
    """FMI 3: make the input u an array of three."""
    return re.sub(r'(<Float64 name="u"[^>]*?)\s*/>', r'\1><Dimension start="3"/></Float64>', xml,
                  count=1)


@pytest.mark.slow
def test_array_port_is_one_line(fmus, tmp_path, capsys):
    bad = edited(fmus, tmp_path, 3, array_u)
    code, err = run_cli([*TUNE, "--fmu", str(bad)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "'u' is an array (3), but the input must be a scalar" in line
    with pytest.raises(InputError, match=r"'u' is an array \(3\); only scalar start values"):
        Plant(bad, "d", "y", start_values={"u": 1.0})


@pytest.mark.slow
def test_clocks_are_one_line(fmus, tmp_path, capsys):
    clock = ('<Clock name="tick" valueReference="99" causality="input" variability="discrete" '
             'intervalVariability="constant" intervalDecimal="0.001"/>')
    bad = edited(fmus, tmp_path, 3, lambda x: x.replace("<ModelVariables>",
                                                        "<ModelVariables>" + clock))
    code, err = run_cli([*TUNE, "--fmu", str(bad)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "has Clocks ('tick'), which pilead-fmi does not run" in line
    assert "Model Exchange" not in line
    only = edited(fmus, tmp_path, 3, lambda x: re.sub(
        r"<CoSimulation[^>]*/>", '<ScheduledExecution modelIdentifier="faulty"/>', x), "s.fmu")
    code, err = run_cli([*TUNE, "--fmu", str(only)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "has only the ScheduledExecution interface" in line


def fixed_step(step: float, variable: bool = False):
    """FMI 2: declare a default step, and whether the step may vary."""
    def edit(xml: str) -> str:
        xml = re.sub(r'stepSize="[^"]*"', f'stepSize="{step}"', xml)
        return xml.replace('canHandleVariableCommunicationStepSize="true"',
                           f'canHandleVariableCommunicationStepSize="{str(variable).lower()}"')
    return edit


@pytest.mark.slow
def test_declared_step_the_loop_cannot_take_is_refused_before_anything_runs(fmus, tmp_path,
                                                                            capsys):
    bad = edited(fmus, tmp_path, 2, fixed_step(0.001))
    code, err = run_cli([*TUNE, "--fmu", str(bad)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "declares a communication step (defaultExperiment stepSize) it " \
        "cannot vary of 0.001 s, but the loop steps it every 0.0001 s" in line
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())
    fixed = edited(fmus, tmp_path, 3, lambda x: x.replace(
        "<CoSimulation ", '<CoSimulation fixedInternalStepSize="0.00025" '), "f.fmu")
    with pytest.raises(InputError, match="fixed internal step .* of 0.00025 s"):
        Plant(fixed, "u", "y")
    # A finer fixed step the loop's is a whole multiple of, or a declared step the FMU may
    # vary from (OpenModelica declares stopTime / 500), run.
    for edit in (fixed_step(2.5e-5), fixed_step(0.002, variable=True)):
        with Plant(edited(fmus, tmp_path, 2, edit, "ok.fmu"), "u", "y") as p:
            p.do_step(0.0)


def test_a_failed_probe_step_names_the_declared_step(fmus, tmp_path, capsys):
    bad = edited(fmus, tmp_path, 2, fixed_step(0.001, variable=True))
    code, err = run_cli([*TUNE, "--fmu", str(bad), "--param", "min_step=0.001"], capsys,
                        tmp_path)
    line = one_line(err)
    assert code == 2 and "cannot take a communication step of 0.0001 s" in line
    assert line.startswith("pilead-fmi tune: error: --dt: ")
    assert line.endswith("it takes the step it declares, 0.001 s (defaultExperiment "
                         "stepSize): run the loop at a tick it takes")


# -- parameters ----------------------------------------------------------------------------


def dotted(xml: str) -> str:
    """Modelica-style names, as OpenModelica and pythonfmu exports have them."""
    for old, new in (("u", "drive.u"), ("y", "axis.y"), ("K", "plant.K"), ("invert", "plant.sign")):
        xml = xml.replace(f'name="{old}"', f'name="{new}"')
    return xml


@pytest.mark.parametrize("version", [2, 3])
def test_dotted_names_work_everywhere(fmus, tmp_path, capsys, version):
    bad = edited(fmus, tmp_path, version, dotted)
    with Plant(bad, "drive.u", "axis.y", extras=["axis.y"],
               start_values={"plant.K": 0.2, "plant.sign": True}) as p:
        assert p.get(["plant.K", "plant.sign"]) == [0.2, 1.0]
        p.set_inputs(1.0)
        p.do_step(0.0)
        assert p.get(["axis.y"])[0] == pytest.approx(-0.2 * 1e-4)
    assert main(["inspect", str(bad)]) == 0
    assert "plant.K" in capsys.readouterr().out
    args = build_parser().parse_args(["tune", "--param", "plant.K=0.2", "--param",
                                      "plant.sign=true"])
    assert dict(args.params) == {"plant.K": 0.2, "plant.sign": True}


def test_booleans_take_true_and_false(faulty):
    for invert, sign in ((True, -1.0), (False, 1.0), (1, -1.0), (0, 1.0)):
        with Plant(faulty, "u", "y", start_values={"invert": invert}) as p:
            p.set_inputs(1.0)
            p.do_step(0.0)
            assert p.get(["y"])[0] == pytest.approx(sign * 0.07e-4)
    with pytest.raises(InputError, match="'invert' is Boolean: give true or false, not 0.5"):
        Plant(faulty, "u", "y", start_values={"invert": 0.5})
    with pytest.raises(InputError, match="'K' is Float64: give a number, not true"):
        Plant(faulty, "u", "y", start_values={"K": True})


def test_whole_numbers_for_integer_parameters(fmus, tmp_path):
    def integer(xml):
        start = xml.index('name="fail_status"')
        head, tail = xml[:start], xml[start:]
        return head + re.sub(r"<Real[^>]*/>", '<Integer start="3" min="0" max="100"/>', tail,
                             count=1)

    bad = edited(fmus, tmp_path, 2, integer)
    with pytest.raises(InputError, match="'fail_status' is Integer: give a whole number, not 2.5"):
        Plant(bad, "u", "y", start_values={"fail_status": 2.5})


@pytest.mark.slow
def test_settable_before_initialisation_as_fmpy_judges(fmus, tmp_path, capsys):
    """What FMI lets be set before initialisation (an input, or a non-constant with an exact
    or approximate start) is what pilead-fmi lets through, on every variable of our FMUs and
    on an output given initial="approx"; the FMU still has its say."""
    from fmpy.model_description import read_model_description
    from fmpy.simulation import settable_in_instantiated

    approx = edited(fmus, tmp_path, 2, lambda x: x.replace(
        '<ScalarVariable name="y" valueReference="3" causality="output" variability="continuous"',
        '<ScalarVariable name="y" valueReference="3" causality="output" '
        'variability="continuous" initial="approx"').replace(
        '<Real unit="m" />', '<Real unit="m" start="0.5" />', 1))
    for path in [*fmus.values(), approx]:
        md = read_model_description(str(path))
        ours = {v.name: v.settable for v in inspect_fmu(path).variables}
        assert ours == {mv.name: settable_in_instantiated(mv) for mv in md.modelVariables}
    with pytest.raises(InputError, match="setting y=0.5 failed: variable y cannot be set"):
        Plant(approx, "u", "y", start_values={"y": 0.5})  # allowed by FMI, refused by the FMU
    p = PROFILES["vcm_actuator"]
    code, err = run_cli(["tune", "--param", "u_ff=2", "--log", "off"], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "'u_ff' is a fixed calculatedParameter, initial calculated" in line
    assert p.u_ff_variable == "u_ff"


@pytest.mark.slow
@pytest.mark.parametrize("model,param,value,range_", [
    ("vcm_actuator", "sample_period", "0", "[1e-06, 1] s"),
    ("vcm_actuator", "substep", "1e-12", "[1e-07, 0.001] s"),
    ("vcm_actuator", "m", "-1", "[0.001, 100] kg"),
    ("linear_servo", "lag", "0", "[1e-06, 1000] s")])
def test_a_value_outside_the_declared_range_is_refused_naming_it(capsys, tmp_path, model, param,
                                                                 value, range_):
    """Issue 13: `--param sample_period=0` crashed the actuator, `--param substep=1e-12` hung
    it; now the tool refuses them before the FMU sees them."""
    code, err = run_cli(["tune", "--model", model, "--kp0", "300", "--param",
                         f"{param}={value}", "--log", "off"], capsys, tmp_path)
    line = one_line(err)
    assert code == 2
    assert f"{param}={float(value):g} is outside the declared range {range_} of '{param}': " \
        "give a value within it" in line


def test_inspect_shows_structural_parameters_and_dimensions_as_valid_json(fmus, tmp_path,
                                                                          capsys):
    structural = ('<UInt64 name="n" valueReference="98" causality="structuralParameter" '
                  'variability="fixed" start="4"/>'
                  '<Float64 name="table" valueReference="97" causality="parameter" '
                  'variability="fixed" start="0 1 2 3"><Dimension valueReference="98"/>'
                  '</Float64>')
    bad = edited(fmus, tmp_path, 3, lambda x: array_u(x).replace(
        "<ModelVariables>", "<ModelVariables>" + structural))
    assert main(["inspect", str(bad)]) == 0
    text = capsys.readouterr().out
    assert "structuralParameters:" in text and "dimensions" in text
    assert main(["inspect", str(bad), "--json"]) == 0
    out = capsys.readouterr().out

    def no_constants(c):
        raise AssertionError(f"{c} is not JSON")

    data = json.loads(out, parse_constant=no_constants)  # the faulty FMU starts at INF
    v = {x["name"]: x for x in data["variables"]}
    assert v["n"]["causality"] == "structuralParameter"
    assert v["table"]["dimensions"] == ["n"] and v["u"]["dimensions"] == [3]
    assert v["fail_time"]["start"] is None


# -- nothing runs or is written outside what the user named --------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("identifier", ["../../../tmp/evil", "/tmp/evil", "a b", ""])
def test_a_model_identifier_must_be_a_plain_file_name(faulty, tmp_path, capsys, identifier):
    bad = repack(faulty, tmp_path / "x.fmu",
                 xml=lambda x: x.replace('modelIdentifier="faulty"',
                                         f'modelIdentifier="{identifier}"'))
    for args in (["inspect", str(bad)], [*TUNE, "--fmu", str(bad)]):
        code, err = run_cli(args, capsys)
        line = one_line(err)
        assert code == 2 and "modelIdentifier" in line and "is not a plain file name" in line


def test_a_binary_that_links_out_of_the_folder_is_not_loaded(faulty, tmp_path):
    from pilead_fmi.fmu import extract

    info = inspect_fmu(faulty)
    folder = extract(info)
    binary = folder / "binaries" / "linux64" / "faulty.so"
    outside = tmp_path / "elsewhere.so"
    outside.write_bytes(binary.read_bytes())
    binary.unlink()
    binary.symlink_to(outside)  # as a tampered cache would have it
    try:
        with pytest.raises(InputError, match="resolves outside the FMU's folder"):
            Plant(faulty, "u", "y")
    finally:
        binary.unlink()
        binary.write_bytes(outside.read_bytes())


def test_a_link_in_the_archive_is_refused(faulty, tmp_path, capsys):
    bad = tmp_path / "x.fmu"
    repack(faulty, bad)
    with zipfile.ZipFile(bad, "a") as z:
        link = zipfile.ZipInfo("resources/passwd")
        link.external_attr = (0o120777) << 16  # a symbolic link
        z.writestr(link, "/etc/passwd")
    code, err = run_cli(["inspect", str(bad)], capsys)
    assert code == 2 and "'resources/passwd' is a symbolic link" in one_line(err)


@pytest.mark.slow
def test_a_zip_bomb_is_refused_before_extraction(faulty, tmp_path, capsys, monkeypatch):
    bomb = repack(faulty, tmp_path / "bomb.fmu")
    with zipfile.ZipFile(bomb, "a", zipfile.ZIP_DEFLATED) as z:
        z.writestr("resources/zeros", bytes(3 << 20))  # 3 MiB that compress to 3 KiB
    assert bomb.stat().st_size < 1 << 20
    monkeypatch.setenv("PILEAD_FMI_MAX_FMU_BYTES", str(2 << 20))
    code, err = run_cli([*TUNE, "--fmu", str(bomb)], capsys, tmp_path)
    line = one_line(err)
    assert code == 2 and "unpacks to 3 MiB, more than the 2 MiB an FMU may" in line
    assert "PILEAD_FMI_MAX_FMU_BYTES" in line
    from pilead_fmi.cache import cache_root
    sha = inspect_fmu(bomb, max_bytes=1 << 30).sha256[:24]
    assert not list((cache_root() / "extracted").glob(f"*{sha}*"))


def test_an_interrupted_extraction_leaves_nothing_and_a_killed_one_is_swept(faulty, tmp_path,
                                                                           monkeypatch):
    from pilead_fmi.cache import cache_root
    from pilead_fmi.fmu import extract

    fmu = repack(faulty, tmp_path / "fresh.fmu", extra={"resources/note": b"new content"})
    info = inspect_fmu(fmu)
    root, key = cache_root() / "extracted", info.sha256[:24]
    real = zipfile.ZipFile.extractall

    def interrupted(self, path=None, *args, **kwargs):
        real(self, path, *args, **kwargs)
        raise KeyboardInterrupt  # Ctrl-C half-way

    monkeypatch.setattr(zipfile.ZipFile, "extractall", interrupted)
    with pytest.raises(KeyboardInterrupt):
        extract(info)
    monkeypatch.setattr(zipfile.ZipFile, "extractall", real)
    assert not (root / key).exists() and not list(root.glob(".extract-*"))
    # What a kill -9 half-way leaves: a partial folder, ours and another FMU's. Never used,
    # and the next extraction removes both (nobody holds the other one's lock).
    (root / f".extract-{key}-dead" / "binaries").mkdir(parents=True)
    (root / ".extract-0123456789abcdef01234567-dead").mkdir()
    (root / ".0123456789abcdef01234567.lock").touch()
    folder = extract(info)
    assert (folder / "resources" / "note").read_bytes() == b"new content"
    assert not list(root.glob(".extract-*"))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["fifo", "directory", "device"])
def test_a_fifo_device_or_directory_is_refused_without_blocking(tmp_path, kind):
    path = {"directory": tmp_path, "device": Path("/dev/null"),
            "fifo": tmp_path / "plant.fmu"}[kind]
    if kind == "fifo":
        os.mkfifo(path)
    for args in (["inspect", str(path)], [*TUNE, "--fmu", str(path)]):
        done = subprocess.run([sys.executable, "-m", "pilead_fmi.cli", *args], timeout=60,
                              capture_output=True, text=True)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and "Traceback" not in done.stderr
        assert f"is a {'FIFO' if kind == 'fifo' else kind}, not an FMU file" in lines[0]


def test_a_killed_extraction_is_swept_though_every_fmu_is_unpacked(faulty, tmp_path,
                                                                      monkeypatch):
    from pilead_fmi import fmu as fmu_module

    monkeypatch.setenv("PILEAD_FMI_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(fmu_module, "_SWEPT", set())
    info = inspect_fmu(faulty)
    root = tmp_path / "cache" / "extracted"
    fmu_module.extract(info)  # unpacked: from here on every open is a hit
    stale = [root / ".extract-0123456789abcdef01234567-killed",  # its lock left, free
             root / ".extract-fedcba9876543210fedcba98-nolock"]
    for folder in stale:
        (folder / "binaries").mkdir(parents=True)
    (root / ".0123456789abcdef01234567.lock").touch()
    monkeypatch.setattr(fmu_module, "_SWEPT", set())  # the next process
    fmu_module.extract(info)
    assert not any(folder.exists() for folder in stale)
    assert (root / info.sha256[:24] / "modelDescription.xml").is_file()
