"""A vendor FMU from another exporter, as a user brings it (issue 10; issue 8's servo).

The DC servo of tests/vendor/dc_servo.py, exported by pythonfmu: structured names, declared
units and ranges, a +-24 V drive that clips inside, a quantised and delayed encoder, and a
banner on stdout at every initialisation. Everything here goes through the command line or
the public API as a user would; the experiments are kept short (pythonfmu calls Python at
every FMI call: about 160 k ticks/s on a quiet 2-core machine, against millions for our
own C models).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader
from scipy.linalg import expm

from pilead_fmi import api
from pilead_fmi.analysis import analyze
from pilead_fmi.cli import main
from pilead_fmi.control import Controller
from pilead_fmi.loop import Experiment
from pilead_fmi.record import read_session
from pilead_fmi.runners import ChildRunner
from pilead_fmi.tuning import TuningSettings
from pilead_fmi.wiring import PlantSpec

PORTS = {"input": "drive.u_cmd", "output": "encoder.angle", "disturbance": "load.tau",
         "true_output": "shaft.angle", "seed_param": "sensor.seed"}
WIRING = [f"--{k.replace('_', '-')}={v}" for k, v in PORTS.items()]
X_REF = 0.5
"""rad: a rotary axis is tuned on a half-radian move (the paper's 0.009 m is a linear one's)."""
UNITS = {"input": "V", "output": "rad", "disturbance": "N.m"}
MOTOR = {"J": 3.8e-5, "R": 1.2, "L": 6e-4, "k": 0.08, "b": 2e-5}
"""The FMU's declared start values (tests/vendor/dc_servo.py)."""

SHORT = TuningSettings(x_ref=X_REF, compare_steps=(0.25, X_REF), compare_x_ref=X_REF,
                       min_duration=0.3, max_duration=1.5, step_duration=0.6,
                       disturbance_force=-0.02, disturbance_start=0.3, disturbance_hold=0.2,
                       disturbance_duration=0.8)
"""Runs of at most 1.5 s (and steps of 0.6 s: the servo settles within 0.2 s)."""


def one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def exact_crossover(J: float = MOTOR["J"], dt: float = 1e-4) -> tuple[float, float]:
    """The phase crossover (rad/s) and the ultimate P gain (V/rad) of the sampled loop around
    the servo's motor: zero-order hold, the encoder one step late; no quantisation."""
    m = {**MOTOR, "J": J}
    A = np.array([[-m["R"] / m["L"], -m["k"] / m["L"], 0], [m["k"] / J, -m["b"] / J, 0],
                  [0, 1, 0]])
    B = np.array([[1 / m["L"]], [0], [0]])
    M = expm(np.block([[A, B], [np.zeros((1, 4))]]) * dt)
    Ad, Bd = M[:3, :3], M[:3, 3]

    def loop(w: float) -> complex:
        z = np.exp(1j * w * dt)
        return complex(np.linalg.solve(z * np.eye(3) - Ad, Bd)[2] / z)

    w = np.linspace(50, 3000, 5000)
    phase = np.unwrap([np.angle(loop(x)) for x in w])
    i = int(np.flatnonzero(phase < -math.pi)[0])
    w180 = float(np.interp(-math.pi, phase[i:i - 2:-1], w[i:i - 2:-1]))
    return w180, 1 / abs(loop(w180))


def user_env() -> dict[str, str]:
    """A user's environment: Python's stdout block-buffered in a pipe, as it is by default
    (this machine's PYTHONUNBUFFERED would hide an FMU's prints stuck in a buffer)."""
    return {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}


# -- inspect and wiring ------------------------------------------------------------------


def test_inspect_shows_the_vendors_names_units_and_ranges(dc_servo, capsys):
    assert main(["inspect", str(dc_servo)]) == 0
    text = capsys.readouterr().out
    rows = {ln.split()[0]: ln.split() for ln in text.splitlines() if ln.strip()}
    assert rows["drive.u_cmd"][4:8] == ["V", "0", "-24", "24"]
    assert rows["motor.J"][4:8] == ["kg.m2", "3.8e-05", "1e-07", "0.01"]
    description = " ".join(rows["drive.u_cmd"][8:])  # what tells a user how to wire it
    assert rows["encoder.angle"][4] == "rad" and rows["load.tau"][4] == "N.m"
    assert rows["encoder.counts"][2:6] == ["Integer", "fixed", "-", "16384"]  # not 1.638e+04
    assert "stepSize 0.0001" in text and "FMI 2.0" in text
    assert main(["inspect", str(dc_servo), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    by_name = {v["name"]: v for v in data["variables"]}
    u = by_name["drive.u_cmd"]
    assert (u["causality"], u["unit"], u["min"], u["max"]) == ("input", "V", -24.0, 24.0)
    assert description and description == u["description"]  # the vendor's, as declared
    assert (by_name["motor.k"]["unit"], by_name["motor.k"]["max"]) == ("N.m/A", 5.0)
    assert by_name["sensor.seed"]["type"] == "Integer"
    assert data["default_experiment"]["stepSize"] == 1e-4


@pytest.fixture(scope="module")
def servo(dc_servo):
    """The servo wired by its dotted names, in a supervised child as every command runs it."""
    runner = ChildRunner(PlantSpec(fmu=str(dc_servo), **PORTS, record=("drive.u",)),
                         references=(X_REF,))
    yield runner
    runner.close()


def step(runner: ChildRunner, kp: float, duration: float, seed: int = 1):
    setup = runner.setup
    exp = Experiment(Controller.p(kp), X_REF, duration, x0=setup.x0, u_ff=setup.u_ff)
    return runner.run(exp, 0, seed)


@pytest.mark.slow
def test_dotted_names_wire_the_loop_and_the_seed_reaches_the_fmu(servo):
    setup = servo.setup
    assert setup.u_range == (-24.0, 24.0) and setup.units == UNITS and setup.notes == ()
    a, b, a2 = (step(servo, 10.0, 0.3, seed) for seed in (1, 2, 1))
    assert np.all(np.isfinite(a.y_true)) and np.all(np.isfinite(a.y_measured))
    q = 2 * math.pi / 16384  # the encoder's count
    assert np.allclose(a.y_measured / q, np.round(a.y_measured / q))  # read in counts
    assert np.array_equal(a.y_measured, a2.y_measured)  # the same seed, the same noise
    assert not np.array_equal(a.y_measured, b.y_measured)
    # shaft.angle is the true angle: the encoder reads it in counts, noisy and a step late
    assert 0 < np.max(np.abs(a.y_measured - a.y_true)) < 0.005
    assert abs(a.y_measured[-1] - X_REF) < 0.01  # a P loop on a type-one plant settles
    # The FMU's banner at each initialisation comes back beside the run, not on our stdout.
    printed = servo.drain()
    assert sum("Acme Drives DCS-24 runtime" in m for m in printed) >= 3
    assert any(m.endswith("seed 2") for m in printed)  # sensor.seed as the run was given


@pytest.mark.slow
def test_a_dotted_parameter_changes_the_plant(dc_servo, servo):
    heavy = ChildRunner(PlantSpec(fmu=str(dc_servo), **PORTS, params={"motor.J": 2 * MOTOR["J"]}),
                        references=(X_REF,))
    try:
        light_run, heavy_run = step(servo, 10.0, 0.3), step(heavy, 10.0, 0.3)
        printed = heavy.drain()
    finally:
        heavy.close()
    # twice the inertia: a slower and less damped P loop (zeta and omega_n / sqrt 2)
    start = int(round(light_run.experiment.step_time / light_run.dt))
    peak = [int(np.argmax(r.y_true)) - start for r in (light_run, heavy_run)]
    overshoot = [r.y_true.max() - X_REF for r in (light_run, heavy_run)]
    assert peak[1] > 1.2 * peak[0] and overshoot[1] > 1.5 * overshoot[0], (peak, overshoot)
    assert any("J = 7.6e-05 kg.m2" in m for m in printed)  # what the FMU itself says it got


@pytest.mark.slow
def test_a_value_outside_the_declared_range_is_refused(dc_servo, tmp_path, capsys):
    """Refused before anything runs, naming the range (else the FMU refuses it itself at
    initialisation, exit 3, or, with a vendor's looser check, runs as a nonsense plant)."""
    code = main(["zn", "--fmu", str(dc_servo), *WIRING, "--param", "motor.J=-1", "--log",
                 "off", "--quiet", "--no-plots", "--log-dir", str(tmp_path)])
    line = one_line(capsys.readouterr().err)
    assert code == 2 and "motor.J" in line and "1e-07, 0.01" in line, line


@pytest.mark.slow
def test_the_fmus_own_refusal_reaches_the_user_in_one_line(dc_servo, tmp_path, capsys):
    """A value inside every declared range that the FMU refuses at initialisation: its own
    words (through its FMI logger, which must be on) are the explanation, on one line."""
    code = main(["zn", "--fmu", str(dc_servo), *WIRING, "--param", "encoder.counts=1001",
                 "--log", "off", "--quiet", "--no-plots", "--log-dir", str(tmp_path)])
    line = one_line(capsys.readouterr().err)
    assert code in (2, 3) and line.startswith("pilead-fmi zn: error: DCServo.fmu")
    assert "encoder.counts = 1001 is not a positive multiple of 4" in line


# -- issue 8's case: the saturated servo's fast limit cycle --------------------------------


@pytest.fixture(scope="module")
def limit_cycle(servo):
    """The P loop well past its ultimate gain, saturating the drive: its limit cycle's
    frequency (rad/s) from the upward zero crossings of the last 2 of 3 s, and the trace."""
    run = step(servo, 160.0, 3.0)
    y = run.y_measured[10000:]
    x = y - y.mean()
    i = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    times = (i + x[i] / (x[i] - x[i + 1])) * run.dt  # interpolated between the ticks
    return 2 * math.pi / np.mean(np.diff(times)), run


@pytest.mark.slow
def test_the_servo_has_the_fast_saturated_limit_cycle(limit_cycle):
    omega, run = limit_cycle
    assert np.mean(np.abs(run.u) > 24) > 0.2  # the command leaves the drive's range ...
    assert np.max(np.abs(run.channels["drive.u"])) == 24.0  # ... and the drive clips it
    late = run.y_measured[-5000:]
    assert late.max() - late.min() > 0.1  # the oscillation persists: 0.1 rad and more
    w180, _ = exact_crossover()
    assert 440 < omega < 470 and abs(omega / w180 - 1) < 0.05, (omega, w180)  # ~74 Hz


@pytest.fixture(scope="module")
def zn_cli(dc_servo, tmp_path_factory):
    """`pilead-fmi zn` on the servo as a user runs it: no --kp0, the result on stdout."""
    logs = tmp_path_factory.mktemp("zn-logs")
    done = subprocess.run([sys.executable, "-m", "pilead_fmi.cli", "zn", "--fmu", str(dc_servo),
                           *WIRING, "--x-ref", str(X_REF), "--json", "-", "--log", "summary",
                           "--no-plots", "--log-dir", str(logs)],
                          capture_output=True, text=True, timeout=300, env=user_env())
    return done, next(logs.glob("*/session.mcap"))


@pytest.mark.slow
def test_zn_sees_the_limit_cycle_and_reads_tu_from_it(zn_cli, limit_cycle):
    done, _ = zn_cli
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    data = json.loads(done.stdout)
    assert data["completed_parts"]["zn"] and data["kp_bar_source"] == "found"
    search = data["zn"]["search"]
    # Past the ultimate gain the P loop's oscillation is permanent at hundreds of rad/s,
    # never "none": the turning points' filter follows the data.
    past = [r for r in search if r["Kp"] > data["zn"]["Ku"] * 1.001]
    assert past and all(r["verdict"] == "permanent" and 400 < r["omega_osc"] < 500
                        for r in past), search
    Tu = data["zn"]["Tu"]
    omega, _ = limit_cycle
    assert math.isfinite(Tu) and abs(Tu * omega / (2 * math.pi) - 1) < 0.03, (Tu, omega)
    w180, ku = exact_crossover()  # and unbiased against the sampled loop's exact values
    assert abs(Tu * w180 / (2 * math.pi) - 1) < 0.01 and abs(data["zn"]["Ku"] / ku - 1) < 0.02


@pytest.mark.slow
def test_the_fmus_prints_go_to_the_session_log_not_stdout(zn_cli):
    done, log_path = zn_cli
    data = json.loads(done.stdout)  # valid JSON: the banner is not in it
    assert "Acme Drives" not in done.stdout and "Acme Drives" not in done.stderr
    notes = [m for _, m in read_session(log_path).notes]
    banners = [m for m in notes if m.startswith("FMU output: Acme Drives DCS-24 runtime")]
    # every experiment re-initialises the FMU, which prints its banner: one at least each,
    # each in the log while the session runs (not in a buffer flushed when the FMU exits)
    assert len(banners) >= data["experiments"]
    assert any("FMU output: " in m and "DCS-24 initialised" in m for m in notes)  # its log


# -- the procedure in the plant's units and range ----------------------------------------


@pytest.mark.slow
def test_tune_finds_the_loop_gain_from_the_declared_range_in_declared_units(dc_servo,
                                                                           tmp_path):
    out = api.tune(PlantSpec(fmu=str(dc_servo), **PORTS), SHORT, log="full", log_dir=tmp_path,
                   plots=False, progress=False)
    r = out.result
    assert r["completed"] and r["kp_bar_source"] == "found", r.get("error")
    assert r["plant"]["u_range"] == [-24.0, 24.0] and r["plant"]["units"] == UNITS
    # the relay's amplitude is its fraction of the declared +-24 V, and k starts between a
    # third of the relay's Ku and where the whole step error asks for 5 % of it (with
    # --relay off: there), at their geometric mean ...
    from pilead_fmi.relay import RelaySettings

    assert r["relay"]["d"] == pytest.approx(RelaySettings().amplitude_fraction * 24)
    unseeded = SHORT.k_start * 48.0 / X_REF
    assert r["k_search"][0]["Kp"] == pytest.approx(math.sqrt(r["relay"]["Ku"] / 3 * unseeded))
    # ... and stands where the P step overshoots by 10 %, between two runs that straddle it
    ms = sorted((p["Kp"], p["M"]) for p in r["k_search"])
    assert any(m1 < 10 < m2 and k1 < r["Kp_bar"] < k2
               for (k1, m1), (k2, m2) in zip(ms, ms[1:], strict=False))
    assert 30 <= r["M"] <= 40
    text = out.text
    for head in ("k [V/rad]", "Kp [V/rad]", "x_ref [rad]", "e_ss [rad]", "|u| max [V]",
                 "pressed [rad]"):
        assert head in text, head
    assert " m]" not in text and "[m " not in text and "V/m" not in text
    assert not [d for d in r["decisions"] if "V/m" in d or " m," in d]
    assert any("V/rad" in d for d in r["decisions"])
    # ... and so do the log's ticks, for Foxglove and other readers
    with open(out.folder / "session.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    (ticks,) = [c for c in summary.channels.values() if c.topic == "/ticks"]
    units = json.loads(ticks.metadata["units"])
    assert (units["y_measured"], units["e"], units["u"], units["d"]) == ("rad", "rad", "V", "N.m")
    (schema,) = [s for s in summary.schemas.values() if s.id == ticks.schema_id]
    assert "measured position, read before the tick's controller step, rad" in \
        schema.data.decode()
    # The effort table's saturated fraction is read against the drive's +-24 V, not the
    # safety envelope's 10 kV: the ZN-PID's derivative kick saturates the drive.
    (pid,) = [e for e in r["evaluation"] if e["controller"] == "PID"]
    u = next(e for e in read_session(out.folder / "session.mcap").experiments
             if e.index == pid["index"]).trace.u
    beyond = float(np.mean(np.abs(u) > 24))
    assert pid["metrics"]["sat_fraction"] == pytest.approx(beyond) and beyond > 0
    assert pid["metrics"]["u_peak"] > 24 and "saturated" in text


@pytest.mark.slow
def test_a_matrix_over_a_dotted_parameter(dc_servo, tmp_path, capsys):
    """CI over the vendor's inertia: ``params."motor.J"`` reaches the FMU in every scenario,
    as the Tu of each (the sampled loop's exact 2 pi / omega_180, within 2.5 %) shows."""
    tu = {J: 2 * math.pi / exact_crossover(J)[0] for J in (3e-5, 6e-5)}
    matrix = tmp_path / "matrix.toml"
    matrix.write_text(f"""
[scenario]
fmu = {json.dumps(str(dc_servo))}
input = "drive.u_cmd"
output = "encoder.angle"
seed_param = "sensor.seed"
procedure = "zn"
criteria = ["completed == true", 'kp_bar_source == "found"']

[scenario.settings]
x_ref = {X_REF}
compare_x_ref = {X_REF}
compare_steps = [{X_REF}]
min_duration = 0.3
max_duration = 1.0
step_duration = 0.5

[matrix]
params."motor.J" = [3e-5, 6e-5]

[[include]]
params."motor.J" = 3e-5
criteria = ["zn.Tu in [{0.975 * tu[3e-5]:.6g}, {1.025 * tu[3e-5]:.6g}]"]

[[include]]
params."motor.J" = 6e-5
criteria = ["zn.Tu in [{0.975 * tu[6e-5]:.6g}, {1.025 * tu[6e-5]:.6g}]"]
""")
    code = main(["batch", str(matrix), "--jobs", "2", "--out", str(tmp_path / "out"),
                 "--log", "off", "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0, summary
    assert sorted(s["id"] for s in summary["scenarios"]) == ["motor.J=3e-05", "motor.J=6e-05"]
    # The summary's gains are in the servo's units, not the built-in actuator's V/m.
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "| Kp [V/rad] |" in md and "| Ku [V/rad] |" in md and "V/m" not in md
    assert {s["gain_unit"] for s in summary["scenarios"]} == {"V/rad"}


# -- a fast, lightly damped P loop whose short ringing a slow-axis low-pass would hide ------


@pytest.mark.slow
def test_a_short_fast_ringing_reads_the_same_with_sensor_noise(ringing_axis):
    """The bare axis of tests/vendor/ringing_axis.py at Kp = 111: its P step rings near
    111 Hz with about 90 % overshoot and is gone within 0.2 s of the 2 s run. The spectrum of
    the whole run cannot see so short a ringing (diluted over the run, and where the Hann
    taper is nil), so the low-pass stayed at its 50 Hz floor; with sensor noise of 1 % of
    the step the hysteresis (6 sigma) then stood above what the filter left of the ringing,
    and the run read "none", M 6 %. The spectra of the response's first parts see it."""
    x_ref, kp = 0.009, 111.1
    readings = {}
    for sigma in (0.0, 1e-4):
        runner = ChildRunner(PlantSpec(fmu=str(ringing_axis), input="u", output="y_mm",
                                       seed_param="seed", params={"noise": sigma}),
                             references=(x_ref,))
        try:
            run = runner.run(Experiment(Controller.p(kp), x_ref, 2.0), 0, 1)
        finally:
            runner.close()
        readings[sigma] = analyze(run, u_range=(-10.0, 10.0))
    clean, noisy = readings[0.0], readings[1e-4]
    assert clean.verdict == "decaying" and 85 < clean.overshoot < 95, clean
    assert abs(clean.omega_osc / (2 * math.pi * 111) - 1) < 0.05, clean.omega_osc
    assert noisy.noise > 5e-5  # the noise is there, and read
    assert noisy.verdict == "decaying", noisy
    assert abs(noisy.overshoot - clean.overshoot) < 2.0, (noisy.overshoot, clean.overshoot)
    assert noisy.overshoot_final > 80  # the loop-gain search sees a P loop far past 10 %


@pytest.mark.slow
def test_the_relays_start_of_the_loop_gain_search_costs_no_more_runs(servo):
    """k lies at Ku / 15 on this servo (its lag dominates): a search from Ku / 3 stepped
    down five times. From the geometric mean of Ku / 3 and the unseeded start it takes no
    more P runs than the unseeded search, and finds the same k within 2 %."""
    from pilead_fmi.session import Session
    from pilead_fmi.tuning.loop_gain import loop_gain, seeded_start
    from pilead_fmi.tuning.results import TuningResult
    from pilead_fmi.tuning.seed import seed_relay

    st = dataclasses.replace(SHORT, kp0="auto", relay="on")
    found = {}
    for relay in ("on", "off"):
        s = Session(servo, servo.setup)
        result = TuningResult(st)
        if relay == "on":
            seed_relay(s, st, result)
            assert result.relay_seed is not None
        ku = result.relay_seed.Ku if result.relay_seed is not None else None
        lg = loop_gain(s, st, ku)
        found[relay] = (lg.value, sum(r.experiment.step == "loop gain" for r in s.runs), ku)
    (k_on, n_on, ku), (k_off, n_off, _) = found["on"], found["off"]
    assert k_on < ku / 3 / 1.5 ** 3  # far below Ku / 3: where the old start paid
    assert n_on <= n_off and k_on == pytest.approx(k_off, rel=0.02)
    unseeded = SHORT.k_start * 48.0 / X_REF
    assert seeded_start(ku, unseeded, st) == pytest.approx(math.sqrt(ku / 3 * unseeded))
    assert seeded_start(ku, ku, st) == ku / 3  # never above Ku / 3
