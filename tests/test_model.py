"""The voice-coil actuator's physics: each term is covered by a test that fails without it."""

from __future__ import annotations

import numpy as np
import pytest

from pilead_fmi.builtin import PROFILES
from pilead_fmi.control import Controller
from pilead_fmi.loop import Envelope, Experiment, Wiring, simulate
from pilead_fmi.plant import Plant

P = PROFILES["vcm_actuator"]
CHANNELS = ["x_meas", "x", "v", "i", "u_applied", "contact"]


def open_plant(path, **params) -> Plant:
    return Plant(path, P.input, P.output, P.disturbance, P.extras, start_values=params)


def open_loop(plant: Plant, u, d=0.0, seconds=0.3) -> dict[str, np.ndarray]:
    """Hold u and d for a while, recording every tick (through fmpy's plain API)."""
    plant.reset()
    n = int(round(seconds / plant.dt))
    rows = []
    for k in range(n):
        rows.append(plant.get(CHANNELS))
        plant.set_inputs(u(k) if callable(u) else u, d)
        plant.do_step(k * plant.dt)
    rows.append(plant.get(CHANNELS))
    return {name: np.array(col) for name, col in zip(CHANNELS, zip(*rows, strict=True),
                                                       strict=True)}


@pytest.fixture()
def plant(actuator):
    with open_plant(actuator) as p:
        yield p


def test_rest_state_holds_with_the_feed_forward(plant):
    x0, u_ff, m, g, R = plant.get(["x0", "u_ff", "m", "g", "R"])
    rec = open_loop(plant, u_ff)
    assert np.all(rec["x"] == x0) and np.all(rec["v"] == 0.0)
    assert rec["i"][0] == pytest.approx(u_ff / R)
    # u_ff = R m g / k(x0): 2.06 V at the default rest position, as documented.
    assert u_ff == pytest.approx(2.0556, abs=1e-3)


def test_stick_slip_exactly_still_below_breakaway(plant):
    u_ff, R, k_m, F_s = plant.get(["u_ff", "R", "k_m", "F_s"])
    dv_break = F_s * R / k_m  # the voltage step whose steady force equals breakaway
    still = open_loop(plant, u_ff + 0.6 * dv_break)
    assert np.all(still["x"] == still["x"][0]), "a smooth friction model would creep"
    assert np.all(still["v"] == 0.0)
    moving = open_loop(plant, u_ff + 1.5 * dv_break)
    assert moving["x"][-1] > moving["x"][0] + 1e-5


def test_friction_sticks_again_when_the_force_drops(plant):
    u_ff, R, k_m, F_s = plant.get(["u_ff", "R", "k_m", "F_s"])
    kick = u_ff + 3 * F_s * R / k_m
    rec = open_loop(plant, lambda k: kick if k < 300 else u_ff, seconds=0.5)
    tail = rec["x"][-1000:]
    assert tail[0] > rec["x"][0] and np.all(tail == tail[0])


def test_end_stops_hold_and_report_contact(plant):
    stop_min, stop_max, u_max, u_min = plant.get(["stop_min", "stop_max", "u_max", "u_min"])
    up = open_loop(plant, u_max, seconds=0.5)
    assert up["x"].max() == stop_max and up["contact"][-1] == 1.0
    assert up["contact"][0] == 0.0
    down = open_loop(plant, u_min, seconds=0.5)
    assert down["x"].min() == stop_min and down["contact"][-1] == 1.0


def test_amplifier_saturates(plant):
    u_max, u_min = plant.get(["u_max", "u_min"])
    a = open_loop(plant, u_max, seconds=0.1)
    b = open_loop(plant, 5 * u_max, seconds=0.1)
    assert np.array_equal(a["x"], b["x"]) and b["u_applied"][-1] == u_max
    c = open_loop(plant, u_min, seconds=0.1)
    d = open_loop(plant, u_min - 7.0, seconds=0.1)
    assert np.array_equal(c["x"], d["x"]) and d["u_applied"][-1] == u_min


def test_disturbance_force_moves_the_part(plant):
    u_ff, weight = plant.get(["u_ff", "m"])[0], plant.get(["m"])[0] * 9.81
    rest = open_loop(plant, u_ff, 0.0)
    pressed = open_loop(plant, u_ff, -0.5 * weight)
    assert np.all(rest["x"] == rest["x"][0])
    assert pressed["x"][-1] < rest["x"][-1] - 1e-4


def test_noise_is_seeded_bounded_and_zero_mean(actuator):
    runs = {}
    for seed in (1, 1, 2):
        with open_plant(actuator, noise_seed=seed, quantum=0.0) as p:
            runs.setdefault(seed, []).append(open_loop(p, p.get(["u_ff"])[0]))
    a, b = runs[1]
    assert np.array_equal(a["x_meas"], b["x_meas"])
    assert not np.array_equal(a["x_meas"], runs[2][0]["x_meas"])
    err = a["x_meas"] - a["x"]
    assert np.max(np.abs(err)) <= 1e-5 and abs(err.mean()) < 1e-6 and err.std() > 4e-6


def test_sensor_delay_and_quantisation(actuator):
    with open_plant(actuator, noise=0.0, quantum=0.0) as p:
        delay, period, u_max = p.get(["delay", "sample_period", "u_max"])
        rec = open_loop(p, u_max, seconds=0.1)
    n = int(round(delay / period))
    assert n == 125
    assert np.array_equal(rec["x_meas"][n:], rec["x"][:-n])
    assert np.all(rec["x_meas"][:n] == rec["x"][0])
    with open_plant(actuator, noise=0.0, quantum=1e-4) as p:
        q = open_loop(p, p.get(["u_max"])[0], seconds=0.1)["x_meas"]
    assert np.allclose(q / 1e-4, np.round(q / 1e-4), atol=1e-9, rtol=0)


SUBSTEP_TOLERANCE = 2.5e-6
"""Halving the integration sub-step moves the true position of a closed PI loop by less
than 2.5 um over 1 s: a quarter of the sensor noise amplitude, 0.03 % of the 9 mm step."""


def test_halving_the_substep_changes_the_trace_little(actuator):
    traces = []
    for h in (1e-5, 5e-6):
        with open_plant(actuator, substep=h) as p:
            u_ff = p.get(["u_ff"])[0]
            exp = Experiment(Controller.pi(300, 0.05), 0.009, 1.0, u_ff=u_ff)
            traces.append(simulate(p, exp, Envelope(-0.01, 0.03), Wiring("x", "contact",
                                                                          "noise_seed"), seed=3))
    diff = np.max(np.abs(traces[0].y_true - traces[1].y_true))
    assert 0 < diff < SUBSTEP_TOLERANCE


# -- our models refuse what they cannot run (issue 13) -------------------------------------


def fmu_instance(path, version):
    """Our FMU through fmpy alone, no pilead-fmi checks in between, with its log collected."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    md = fmpy.read_model_description(str(path))
    folder = fmpy.extract(str(path))
    cls = FMU2Slave if version == 2 else FMU3Slave
    fmu = cls(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="x")
    messages: list[str] = []
    if version == 2:
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda e, n, s, c, m: messages.append(m.decode()))
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        fmu.instantiate(callbacks=cb)
        fmu._keep = cb
        fmu.setupExperiment(startTime=0.0)
    else:
        fmu.instantiate(logMessage=lambda e, s, c, m: messages.append(m.decode()))
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    return fmu, vrs, messages


def initialise(fmu, version):
    if version == 2:
        fmu.enterInitializationMode()
    else:
        fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("model,param,value", [
    ("vcm_actuator", "sample_period", 0.0),   # was a segmentation fault
    ("vcm_actuator", "substep", 1e-12),       # was 1e8 sub-steps a tick: a hang
    ("vcm_actuator", "delay", float("nan")),
    ("vcm_actuator", "x0", 0.5),               # in range, but beyond the stops
    ("linear_servo", "lag", 0.0),
    ("linear_servo", "sample_period", -1.0)])
def test_the_fmu_itself_refuses_what_it_cannot_run(fmus, version, model, param, value):
    """Past the tool's checks (another importer, or a value set around them), the FMU checks
    its parameters at initialisation: an FMI error with a log message that names the value,
    never a crash or a hang."""
    from fmpy.fmi1 import FMICallException

    fmu, vrs, messages = fmu_instance(fmus[(model, version)], version)
    (fmu.setReal if version == 2 else fmu.setFloat64)([vrs[param]], [value])
    with pytest.raises(FMICallException) as failed:
        initialise(fmu, version)
    assert failed.value.status == 3
    assert any(param in m and ("outside its range" in m or "between the stops" in m)
               for m in messages), messages
    fmu.freeInstance()


@pytest.mark.parametrize("version", [2, 3])
def test_a_step_that_would_take_hours_is_an_error(fmus, version):
    from fmpy.fmi1 import FMICallException

    fmu, vrs, messages = fmu_instance(fmus[("vcm_actuator", version)], version)
    (fmu.setReal if version == 2 else fmu.setFloat64)([vrs["substep"]], [1e-7])
    initialise(fmu, version)
    with pytest.raises(FMICallException):
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e4)  # 1e11 sub-steps
    assert any("take shorter steps" in m for m in messages), messages
    fmu.freeInstance()


def test_a_value_set_around_the_tool_is_the_fmus_error(actuator):
    """A start value the plant did not check (the session sets the rest position so) still
    reaches the FMU's own check: one clear error, the plant unharmed."""
    from pilead_fmi.errors import CannotFinish

    with open_plant(actuator) as p:
        p.start_values["substep"] = 1e-12
        with pytest.raises(CannotFinish, match="parameter substep = 1e-12 is outside its range "
                                               r"\[1e-07, 0.001\]"):
            p.reset()
        del p.start_values["substep"]
        p.reset()
        assert p.get(["substep"]) == [1e-5]
