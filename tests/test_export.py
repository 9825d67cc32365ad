"""export: a session's controller as the same difference equation the tool's loop ran, in
Python, in C (compiled with -Wall -Wextra -Werror), as a controller FMU (FMI 2.0 and 3.0,
checked by fmpy's validation) and an SSP package that libcosim, an engine we did not write,
runs closed loop against the session's plant. One short session of the built-in actuator,
recorded in full, is the source throughout."""

from __future__ import annotations

import dataclasses
import doctest
import json
import math
import shutil
import subprocess
import zipfile
from pathlib import Path
from types import SimpleNamespace
from xml.etree import ElementTree as ET

import numpy as np
import pytest

import pilead_fmi
from pilead_fmi import api, cli
from pilead_fmi.control import Controller
from pilead_fmi.errors import InputError
from pilead_fmi.export import design, load_session
from pilead_fmi.export.c_code import c_prefix, write_c
from pilead_fmi.kernel import control_step
from pilead_fmi.tuning import TuningSettings

NAMES = ("PI", "PI-Lead", "PID")


@pytest.fixture(scope="module")
def session(tmp_path_factory, actuator):
    """A short tune (one comparison step, no robustness runs), recorded in full."""
    folder = tmp_path_factory.mktemp("export-session")
    out = api.tune(settings=TuningSettings(robustness="off", compare_steps=(0.01,)), log="full",
                   log_dir=folder, session_id="s", plots=False, progress=False)
    src = load_session(folder / "s")
    runs = {name: src.recorded(src.comparison_index(name)) for name in NAMES}
    return SimpleNamespace(out=out, folder=folder / "s", src=src, runs=runs)


def recorded_design(session, name, **kwargs):
    name, ctl = session.src.controller(name)
    return design(ctl, session.src.dt, name=name, u_ff=session.src.u_ff(), **kwargs)


# -- the difference equation ----------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_the_exported_controller_is_the_loops_difference_equation(session, name):
    """step(e) on the recorded error gives the recorded u bit for bit: the loop the tool ran
    and the exported controller are one difference equation at the session's rate."""
    trace = session.runs[name].trace
    ctl = recorded_design(session, name, limits=None).controller_object()
    u = ctl.run(trace.e)
    assert np.array_equal(u, trace.u), float(np.max(np.abs(u - trace.u)))


@pytest.mark.slow
def test_the_drives_limits_change_u_only_where_it_left_the_range(session):
    """With the drive's range [0, 10] V as limits (the default): the PI, whose run stayed
    inside, is unchanged; the PI-Lead, whose run went beyond, is limited and differs."""
    lo, hi = session.src.u_range()
    for name in ("PI", "PI-Lead"):
        trace = session.runs[name].trace
        inside = bool(np.all((trace.u >= lo) & (trace.u <= hi)))
        u = recorded_design(session, name, limits=(lo, hi)).controller_object().run(trace.e)
        assert np.all((u >= lo) & (u <= hi))
        assert np.array_equal(u, trace.u) == inside, name
    assert not np.all(session.runs["PI-Lead"].trace.u <= hi)  # the case is really there


def saturating_errors(n=4000):
    t = np.arange(n) * 1e-4
    return 0.02 * np.sin(2 * np.pi * 7 * t) + 0.004 * np.sign(np.sin(2 * np.pi * 31 * t))


def test_back_calculation_with_gain_1_is_the_tools_anti_windup():
    """The tool's limited controllers (Controller(u_min, u_max): Kaw = B / D) through the
    kernel's own control_step and the exported back-calculation of gain 1 agree bit for bit
    on a run that saturates both ways."""
    c = Controller.pi_lead(450, 0.31, 0.031)
    e = saturating_errors()
    ref = dataclasses.replace(c, u_min=-5.0, u_max=5.0).discretize(1e-4)
    x, xn = np.zeros(2), np.zeros(2)
    kernel = np.array([control_step(ref.A, ref.B, ref.C, ref.D, ref.Kaw, ref.u_min, ref.u_max,
                                    ref.relay, 0.5, x, xn, v) for v in e])
    ours = design(c, 1e-4, u_ff=0.5, limits=(-5, 5)).controller_object().run(e)
    assert np.array_equal(ours, kernel)
    assert np.mean(np.abs(kernel) == 5.0) > 0.2  # it saturated


def test_clamping_holds_the_states_while_the_error_pushes_beyond():
    d = design(Controller.pi(450, 0.31), 1e-4, limits=(-1, 1), anti_windup="clamping")
    ctl = d.controller_object()
    ctl.step(0.01)  # u = 4.5 V: beyond +1 V, and e > 0 pushes further
    assert ctl.x == [0.0]
    assert ctl.step(0.01) == 1.0 and ctl.x == [0.0]
    ctl.step(-0.001)  # u = -0.45 V, inside the limits: the state moves
    assert ctl.x != [0.0]
    unclamped = design(Controller.pi(450, 0.31), 1e-4, anti_windup="none", limits=(-1, 1))
    free = unclamped.controller_object()
    free.step(0.01)
    assert free.x != [0.0]


@pytest.mark.slow
def test_another_rate_and_prewarping(session):
    """At 8 kHz the coefficients are Tustin's at 1/8000 s; prewarped at 50 Hz, C(z) equals
    C(s) there to rounding, where plain Tustin is off by its warping."""
    from scipy.signal import freqz_zpk, ss2zpk

    name, c = session.src.controller("PI-Lead")
    plain = design(c, 1 / 8000)
    assert plain.dt == 1 / 8000 and plain.order == 2
    warped = design(c, 1 / 8000, prewarp_hz=50.0)
    w = 2 * np.pi * 50.0
    target = complex(c.transfer_function()(1j * w))
    for d, ok in ((warped, True), (plain, False)):
        z, p, k = ss2zpk(d.A, d.B.reshape(-1, 1), d.C.reshape(1, -1), d.D)
        _, h = freqz_zpk(z, p, k, worN=[w * d.dt])
        assert (abs(h[0] / target - 1) < 1e-9) == ok


@pytest.mark.parametrize("controller", [Controller.pi(450, 0.31),
                                        Controller.pi_lead(450, 0.31, 0.031),
                                        Controller.pid(774, 0.049, 0.012)])
def test_the_sections_are_the_state_space(controller):
    """The JSON's second-order sections have the state space's frequency response."""
    from scipy.signal import freqz_zpk, sosfreqz, ss2zpk

    d = design(controller, 1e-4)
    w = np.geomspace(1e-4, 3.0, 40)  # rad/sample
    _, h_sos = sosfreqz(d.sos(), worN=w)
    _, h_ss = freqz_zpk(*ss2zpk(d.A, d.B.reshape(-1, 1), d.C.reshape(1, -1), d.D), worN=w)
    assert np.max(np.abs(h_sos / h_ss - 1)) < 1e-7
    assert d.sos().shape == ((d.order + 1) // 2, 6)


def test_bad_rates_and_settings_are_refused():
    c = Controller.pi(450, 0.31)
    for dt in (0.0, -1e-4, math.nan, 1e-9):
        with pytest.raises(InputError):
            design(c, dt)
    with pytest.raises(InputError, match="Nyquist"):
        design(c, 1e-4, prewarp_hz=6000.0)
    with pytest.raises(InputError, match="LO < HI"):
        design(c, 1e-4, limits=(5, 1))
    with pytest.raises(InputError, match="not stable"):
        design(Controller.pi_lead(450, 0.31, 0.031), 1e-4, limits=(0, 10), aw_gain=1e6)


def test_the_controller_objects_examples_run():
    from pilead_fmi.export import discrete

    found = doctest.testmod(discrete, optionflags=doctest.ELLIPSIS)
    assert found.attempted > 0 and found.failed == 0


# -- C ----------------------------------------------------------------------------------------

HARNESS = r"""
#include <stdio.h>
#include "PREFIX.h"

/* Reads doubles e from argv[1], writes u to argv[2]: one step per sample. */
int main(int argc, char **argv) {
    if (argc != 3) return 2;
    FILE *in = fopen(argv[1], "rb"), *out = fopen(argv[2], "wb");
    if (!in || !out) return 2;
    PREFIX_state s;
    PREFIX_init(&s);
    double e;
    while (fread(&e, sizeof e, 1, in) == 1) {
        double u = PREFIX_step(&s, e);
        fwrite(&u, sizeof u, 1, out);
    }
    PREFIX_reset(&s);
    fclose(in);
    fclose(out);
    return 0;
}
"""

CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def compile_harness(folder: Path, prefix: str) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    (folder / "harness.c").write_text(HARNESS.replace("PREFIX", prefix))
    exe = folder / "harness"
    done = subprocess.run([cc, *CFLAGS, "-I", str(folder), str(folder / "harness.c"),
                           str(folder / f"{prefix}.c"), "-o", str(exe)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return exe


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_the_c_code_reproduces_the_recorded_u(session, name, tmp_path):
    """The exported C, compiled with -Wall -Wextra -Werror -pedantic and run over the
    recorded error sequence, gives the recorded u to 1e-12 (in fact bit for bit)."""
    trace = session.runs[name].trace
    done = pilead_fmi.export(session.folder, name, formats="c", out=tmp_path, limits="none")
    header, source = done.files["c"]
    assert "malloc" not in source.read_text() and "#include <math.h>" in source.read_text()
    exe = compile_harness(tmp_path, c_prefix(done.design))
    np.ascontiguousarray(trace.e, dtype=np.float64).tofile(tmp_path / "e.bin")
    subprocess.run([str(exe), str(tmp_path / "e.bin"), str(tmp_path / "u.bin")], check=True)
    u = np.fromfile(tmp_path / "u.bin", dtype=np.float64)
    assert len(u) == trace.n
    assert np.max(np.abs(u - trace.u)) <= 1e-12
    assert np.array_equal(u, trace.u)


def test_a_p_controller_and_limits_compile_and_run(tmp_path):
    """A controller without states (P) and one with finite limits and clamping: the C
    compiles warning-free and matches the Python object."""
    e = saturating_errors(500)
    for d in (design(Controller.p(300.0), 1e-4, limits=(-2, 2), name="P"),
              design(Controller.pi(450, 0.31), 1 / 8000, limits=(-2, 2), u_ff=0.25,
                     anti_windup="clamping")):
        folder = tmp_path / d.name
        write_c(d, folder)
        exe = compile_harness(folder, c_prefix(d))
        e.tofile(folder / "e.bin")
        subprocess.run([str(exe), str(folder / "e.bin"), str(folder / "u.bin")], check=True)
        u = np.fromfile(folder / "u.bin", dtype=np.float64)
        assert np.array_equal(u, d.controller_object().run(e))
        assert np.max(np.abs(u)) == 2.0


# -- the controller FMU ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def exported(session, tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    done = pilead_fmi.export(session.folder, "PI-Lead", formats="fmu,ssp,json", out=out,
                             limits="none")
    return SimpleNamespace(done=done, out=out)


def step_fmu(path: Path, r, y, start: dict | None = None) -> np.ndarray:
    """The FMU stepped by fmpy: r and y set for t, a step of dt, u read after it."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(path)
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    dt = float(md.defaultExperiment.stepSize)
    cls = FMU2Slave if md.fmiVersion == "2.0" else FMU3Slave
    fmu = cls(guid=md.guid if md.fmiVersion == "2.0" else md.instantiationToken,
              unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    get, put = (fmu.getReal, fmu.setReal) if md.fmiVersion == "2.0" else \
        (fmu.getFloat64, fmu.setFloat64)
    if md.fmiVersion == "2.0":
        fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    for k, v in (start or {}).items():
        put([vrs[k]], [v])
    fmu.exitInitializationMode()
    u = np.empty(len(r))
    for k in range(len(r)):
        put([vrs["r"], vrs["y"]], [r[k], y[k]])
        fmu.doStep(k * dt, dt)
        u[k] = get([vrs["u"]])[0]
    fmu.terminate()
    fmu.freeInstance()
    return u


@pytest.mark.slow
def test_the_fmus_pass_fmpys_validation(exported):
    from fmpy.validation import validate_fmu

    paths = exported.done.files["fmu"]
    assert sorted(p.name for p in paths) == ["pilead_pi_lead-fmi2.fmu", "pilead_pi_lead-fmi3.fmu"]
    for path in paths:
        assert validate_fmu(str(path)) == []
        from fmpy import read_model_description

        md = read_model_description(path)
        outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        params = {v.name for v in md.modelVariables if v.causality == "parameter"}
        inputs = {v.name for v in md.modelVariables if v.causality == "input"}
        assert outputs[0] == "u" and inputs == {"r", "y"}
        assert {"Kp", "Ti", "tau", "alpha", "K_L", "u_min", "u_max", "u_ff"} <= params
        assert float(md.defaultExperiment.stepSize) == exported.done.design.dt


@pytest.mark.slow
def test_the_fmus_step_the_recorded_run(session, exported):
    """FMI 2 and 3 alike, the FMU stepped on the recorded r and y gives the recorded u."""
    trace = session.runs["PI-Lead"].trace
    n = 3000
    for path in exported.done.files["fmu"]:
        u = step_fmu(path, trace.r[:n], trace.y_measured[:n])
        assert np.max(np.abs(u - trace.u[:n])) <= 1e-12, path.name


@pytest.mark.slow
def test_a_gain_retuned_in_the_fmu_is_designed_anew(session, exported):
    """Kp and tau set as parameters: the FMU designs C(z) again (its own Tustin in C) and
    agrees with the Python design of the retuned controller to rounding."""
    trace = session.runs["PI-Lead"].trace
    name, c = session.src.controller("PI-Lead")
    retuned = dataclasses.replace(c, Kp=0.8 * c.Kp, tau=1.2 * c.tau)
    want = design(retuned, session.src.dt, u_ff=session.src.u_ff()).controller_object() \
        .run(trace.e[:2000])
    for path in exported.done.files["fmu"]:
        u = step_fmu(path, trace.r[:2000], trace.y_measured[:2000],
                     {"Kp": retuned.Kp, "tau": retuned.tau})
        assert np.max(np.abs(u - want)) <= 1e-9 * np.max(np.abs(want)), path.name
        assert np.max(np.abs(u - trace.u[:2000])) > 1e-3  # the retune took


@pytest.mark.slow
@pytest.mark.parametrize("controller, anti_windup", [
    (Controller.p(300.0), "none"), (Controller.pi(450, 0.31), "back-calculation"),
    (Controller.pid(774, 0.049, 0.012), "clamping")])
def test_every_kind_builds_an_fmu_that_steps_and_retunes(controller, anti_windup, tmp_path):
    """P, PI and PID (with limits) as FMUs, FMI 2 and 3: validated, stepped on a noisy error
    they match the Python controller bit for bit, and with Kp retuned its redesign."""
    from fmpy.validation import validate_fmu

    from pilead_fmi.export.fmu import build_controller_fmu

    rng = np.random.default_rng(1)
    y = 0.03 * np.sin(2 * np.pi * 5e-4 * np.arange(2000)) + 1e-5 * rng.standard_normal(2000)
    r = np.zeros(2000)
    d = design(controller, 1e-4, limits=(0, 10), u_ff=2.0, anti_windup=anti_windup)
    retuned = design(dataclasses.replace(controller, Kp=0.7 * controller.Kp), 1e-4,
                     limits=(0, 10), u_ff=2.0, anti_windup=anti_windup)
    want, want_retuned = (x.controller_object().run(r - y) for x in (d, retuned))
    assert np.any(want == 10.0) and np.any((want > 0) & (want < 10.0))  # limited, not always
    for v in (2, 3):
        path = build_controller_fmu(d, v, tmp_path)
        assert validate_fmu(str(path)) == []
        assert np.array_equal(step_fmu(path, r, y), want)
        u = step_fmu(path, r, y, {"Kp": 0.7 * controller.Kp})
        assert np.max(np.abs(u - want_retuned)) <= 1e-9 * np.max(np.abs(want_retuned))


@pytest.mark.slow
def test_a_pid_with_limits_takes_clamping_by_default(session, tmp_path):
    """The ZN PID's Butterworth filter puts two zeros on the unit circle: back-calculation
    cannot run on them, so the default anti-windup is clamping, and the export says so."""
    done = pilead_fmi.export(session.folder, "PID", formats="json", out=tmp_path)
    assert done.design.anti_windup == "clamping"
    assert any("clamping" in n for n in done.notes)
    with pytest.raises(InputError, match="not stable"):
        pilead_fmi.export(session.folder, "PID", formats="json", out=tmp_path,
                          anti_windup="back-calculation")


# -- SSP and an engine we did not write -------------------------------------------------------


@pytest.mark.slow
def test_the_ssp_wires_the_sessions_plant_and_the_controller(session, exported):
    ssp = exported.done.files["ssp"][0]
    index = session.src.comparison_index("PI-Lead")
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    assert "resources/pilead_pi_lead-fmi2.fmu" in names
    assert any(n.startswith("resources/vcm_actuator") for n in names)
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    links = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
              c.get("endConnector")) for c in root.iterfind(".//ssd:Connection", ns)}
    assert links == {("plant", "x_meas", "controller", "y"), ("controller", "u", "plant", "u")}
    plant = root.find(".//ssd:Component[@name='plant']", ns)
    seed = plant.find(".//ssv:Parameter[@name='noise_seed']/ssv:Real", ns)
    assert float(seed.get("value")) == session.runs["PI-Lead"].seed
    assert session.src.recorded(index).seed == session.runs["PI-Lead"].seed
    saved = json.loads((exported.out / "pilead_pi_lead.json").read_text())
    assert saved["session"]["comparison_index"] == index
    assert saved["controller"]["state_space"]["D"] == exported.done.design.D


@pytest.mark.slow
def test_an_ssp_alone_leaves_no_fmu_beside_it(session, tmp_path):
    done = pilead_fmi.export(session.folder, "PI", formats="ssp", out=tmp_path, fmi_versions=(2,))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pilead_pi.ssp"]
    with zipfile.ZipFile(done.files["ssp"][0]) as z:
        assert "resources/pilead_pi-fmi2.fmu" in z.namelist()


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_libcosim_runs_the_loop_as_the_session_ran_it(session, name, tmp_path):
    """libcosim (libcosimpy) loads the SSP and runs plant and controller FMU closed loop;
    with the session's reference it reproduces the recorded comparison run: measured
    position and u within 1e-9. libcosim's fixed-step algorithm is Jacobi (every FMU steps
    on the inputs of the previous communication point), so the controller's u reaches the
    plant one step later than in the tool's loop, which applies u in the tick it is
    computed; the engine's run has the plant's sensor delay one sample shorter to keep the
    loop's total delay (docs/export.md, "Checked by libcosim")."""
    pytest.importorskip("libcosimpy", reason="libcosimpy does not install on this platform "
                        "(it ships wheels for Linux and Windows x86-64): pip install libcosimpy")
    done = pilead_fmi.export(session.folder, name, formats="ssp", out=tmp_path, limits="none",
                             fmi_versions=(2,))
    rec = session.runs[name]
    got = run_in_libcosim(done.files["ssp"][0], rec, delay_parameter="delay")
    trace = rec.trace
    assert np.max(np.abs(got["y"] - trace.y_measured)) <= 1e-9
    assert np.max(np.abs(got["u"] - trace.u)) <= 1e-9
    # the true position lags by the one step the engine's order adds
    assert np.max(np.abs(got["x"][1:] - trace.y_true[:-1])) <= 1e-9
    print(f"{name}: max |y - y_rec| {np.max(np.abs(got['y'] - trace.y_measured)):.3g} m, "
          f"max |u - u_rec| {np.max(np.abs(got['u'] - trace.u)):.3g} V over {trace.n} ticks")
    if name == "PI-Lead":  # as the SSP stands, the engine's loop has that one sample more
        as_is = run_in_libcosim(done.files["ssp"][0], rec, delay_parameter="delay",
                                shorten=False)
        assert np.max(np.abs(as_is["u"] - trace.u)) > 1e-3


def run_in_libcosim(ssp: Path, rec, delay_parameter: str,
                    shorten: bool = True) -> dict[str, np.ndarray]:
    """The SSP run by libcosim as the session ran its experiment ``rec``: the reference x0
    until the step, x_ref from it (libcosim's override manipulator), the plant's dead time
    one sample shorter (``shorten``). Returns y, u (at the tool's ticks) and the true
    position x."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    trace, exp = rec.trace, rec.experiment
    execution = CosimExecution.from_ssp_file(str(ssp))
    index = {i.name.decode(): i.index for i in execution.slave_infos()}
    refs = {name: {v.name.decode(): v.reference for v in execution.slave_variables(i)}
            for name, i in index.items()}
    plant, ctl = index["plant"], index["controller"]
    from fmpy import read_model_description

    with zipfile.ZipFile(ssp) as z:
        plant_fmu = next(n for n in z.namelist() if n.startswith("resources/vcm"))
        delay = next(float(v.start) for v in read_model_description(
            z.open(plant_fmu)).modelVariables if v.name == delay_parameter)
    if shorten:
        execution.real_initial_value(plant, refs["plant"][delay_parameter], delay - trace.dt)
    execution.real_initial_value(ctl, refs["controller"]["r"], exp.x0)
    n = trace.n
    observer = CosimObserver.create_time_series(buffer_size=n + 8)
    execution.add_observer(observer)
    override = CosimManipulator.create_override()
    execution.add_manipulator(override)
    watched = {"y": (plant, refs["plant"]["x_meas"]), "x": (plant, refs["plant"]["x"]),
               "u": (ctl, refs["controller"]["u"])}
    for slave, vr in watched.values():
        observer.start_time_series(slave, vr, CosimVariableType.REAL)
    k0 = exp.step_tick(trace.dt)
    execution.step(k0)
    override.slave_real_values(ctl, [refs["controller"]["r"]], [exp.x_ref])
    execution.step(n + 1 - k0)
    got = {}
    for name, (slave, vr) in watched.items():
        # one more than wanted: libcosimpy 0.0.6 trims a list by the count of its step
        # numbers that are 0, and the first sample's is
        _, steps, values = observer.time_series_real_samples(slave, vr, 0, n + 2)
        assert list(steps[:2]) == [0, 1]
        got[name] = np.array(values)
        assert len(values) >= n + 1
    # sample k: the plant at t_k; the controller's u computed at t_k shows at sample k + 1
    return {"y": got["y"][:n], "x": got["x"][:n], "u": got["u"][1:n + 1]}


# -- the command and the API ----------------------------------------------------------------


def run_cli(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_the_command_writes_each_format(session, tmp_path, capsys):
    code, out, err = run_cli(capsys, "export", session.folder / "session.mcap", "PI",
                             "--formats", "json,c", "--out", tmp_path, "--rate", "8000")
    assert code == 0, err
    written = sorted(Path(p).name for p in out.split())
    assert written == ["pilead_pi.c", "pilead_pi.h", "pilead_pi.json"]
    data = json.loads((tmp_path / "pilead_pi.json").read_text())
    c = data["controller"]
    assert c["rate"] == 8000 and c["limits"] == {"u_min": 0.0, "u_max": 10.0}
    assert c["anti_windup"]["method"] == "back-calculation" and c["continuous"]["Ti"] > 0
    assert data["session"]["id"] == "s" and len(c["sos"][0]) == 6


@pytest.mark.parametrize("argv, says", [
    (["PIX"], "unknown controller 'PIX'"),
    (["PI", "--rate", "-8000"], "--rate: must be a sample rate"),
    (["PI", "--rate", "nan"], "--rate: must be a sample rate"),
    (["PID", "--rate", "1000"], "Nyquist"),
    (["PI", "--formats", "json,pdf"], "unknown format 'pdf'"),
    (["PI", "--limits", "3,1"], "--limits"),
])
@pytest.mark.slow
def test_bad_input_is_one_line_and_exit_2(session, tmp_path, capsys, argv, says):
    extra = [] if "--formats" in argv else ["--formats", "json"]
    code, out, err = run_cli(capsys, "export", session.folder, *argv, *extra, "--out", tmp_path)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], err


@pytest.mark.slow
def test_a_session_without_the_controller_is_refused(session, tmp_path, capsys):
    result = json.loads((session.folder / "result.json").read_text())
    del result["controllers"]["PI-Lead"]
    zn_only = tmp_path / "result.json"
    zn_only.write_text(json.dumps(result))
    code, _, err = run_cli(capsys, "export", zn_only, "PI-Lead", "--out", tmp_path / "x")
    assert code == 2 and "has no PI-Lead controller (it has: PI, PID)" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_the_api_takes_the_tunes_own_output_and_the_recommendation(session, tmp_path):
    done = pilead_fmi.export(session.out, formats=["json"], out=tmp_path)
    assert done.design.name == session.out.result["recommended"]["controller"]
    result = dict(session.out.result, recommended={"controller": "PI", "why": "chosen"})
    assert pilead_fmi.export(result, formats="json", out=tmp_path).design.name == "PI"
    older = {k: v for k, v in result.items() if k != "recommended"}
    assert pilead_fmi.export(older, formats="json", out=tmp_path).design.name == "PI-Lead"
    with pytest.raises(InputError, match="recommends no controller"):
        pilead_fmi.export(dict(result, recommended={"controller": None, "why": "none ok"}),
                          formats="json", out=tmp_path)
    ctl = done.controller()
    trace = session.runs["PI-Lead"].trace
    assert ctl.step(trace.e[0]) != 0.0
    import pilead_fmi.export as package

    assert callable(package) and package.design is design
