"""The 10 kHz closed loop: fast and reference paths, FMI 2 and FMI 3, the safety envelope,
controllers as data."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import control as ct
import numpy as np
import pytest

from pilead_fmi.builtin import PROFILES
from pilead_fmi.control import Controller
from pilead_fmi.errors import InputError
from pilead_fmi.loop import Envelope, Experiment, Pulse, Wiring, simulate
from pilead_fmi.plant import Plant

P = PROFILES["vcm_actuator"]
WIRING = Wiring(P.true_output, P.contact, P.seed_parameter)
ENVELOPE = Envelope(-0.0038, 0.0238)


def actuator_plant(path, **params):
    return Plant(path, P.input, P.output, P.disturbance, P.extras, start_values=params)


def pi_step(plant, duration=1.0, controller=None, **kw):
    u_ff = plant.get(["u_ff"])[0]
    exp = Experiment(controller or Controller.pi(300, 0.05), 0.009, duration, u_ff=u_ff,
                     disturbance=Pulse(0.5, 0.2, 0.02, -2.0))
    return simulate(plant, exp, kw.pop("envelope", ENVELOPE), WIRING, seed=7, **kw)


def test_fmi2_and_fmi3_give_bit_identical_traces(fmus):
    traces = []
    for v in (2, 3):
        with actuator_plant(fmus[("vcm_actuator", v)]) as p:
            traces.append(pi_step(p))
    a, b = traces
    assert a.aborted is None and set(a.channels) == set(b.channels)
    for name in a.channels:
        assert np.array_equal(a.channels[name], b.channels[name], equal_nan=True), name
    assert np.ptp(a.y_true) > 0.005 and np.all(a.d[5100:5200] < 0)


@pytest.mark.parametrize("version", [2, 3])
def test_fast_and_reference_paths_agree(fmus, version):
    with actuator_plant(fmus[("vcm_actuator", version)]) as p:
        fast = pi_step(p, 0.3)
        ref = pi_step(p, 0.3, path="reference")
    for name in fast.channels:
        assert np.allclose(fast.channels[name], ref.channels[name], rtol=0, atol=1e-12,
                           equal_nan=True), name


@pytest.mark.slow
def test_compiled_kernel_cached_across_processes(actuator):
    """A new process loads the compiled kernel from numba's cache (the FMU's functions are
    arguments, not baked-in addresses) and computes the same trace."""
    code = ("import sys, json; sys.path.insert(0, 'tests'); import test_loop as t; "
            "from pilead_fmi.plant import Plant; "
            f"p = t.actuator_plant({str(actuator)!r}); tr = t.pi_step(p, 0.3); "
            "print(json.dumps(tr.y_measured.tolist()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    with actuator_plant(actuator) as p:
        here = pi_step(p, 0.3)
    assert np.array_equal(np.array(json.loads(out)), here.y_measured)


def test_envelope_stops_a_run_and_keeps_the_partial_trace(actuator):
    with actuator_plant(actuator) as p:
        tight = pi_step(p, envelope=Envelope(-0.001, 0.005))
        assert tight.aborted == "the position left the travel range"
        assert 0 < tight.n < 10000 and tight.y_measured[-1] > 0.005
        kicked = pi_step(p, envelope=Envelope(-1, 1, u_abs_max=3.0))
        assert kicked.aborted == "|u| passed its safety limit" and kicked.n == 501
        exp = Experiment(Controller.p(1500), 0.019, 1.0, u_ff=p.get(["u_ff"])[0])
        hit = simulate(p, exp, Envelope(-1, 1), WIRING, seed=7)
        assert hit.aborted == "the moving part hit an end stop" and hit.contact[-1] == 1
        assert hit.y_true[-1] == p.get(["stop_max"])[0]


def test_output_limits_with_anti_windup(actuator):
    with actuator_plant(actuator) as p:
        free = pi_step(p, 1.0, Controller.pi(300, 0.05))
        limited = pi_step(p, 1.0, Controller("PI", 300, 0.05, u_min=0.0, u_max=4.0))
    assert free.u.max() > 4.0 and limited.u.max() <= 4.0 and limited.u.min() >= 0.0
    assert limited.y_true.max() < free.y_true.max()  # no wind-up overshoot


def test_anti_windup_refused_for_a_controller_without_feedthrough():
    with pytest.raises(InputError, match="direct feed-through|zeros are not stable"):
        Controller("PID", 500, 0.05, 0.01, filter_order=2, filter_hz=1000.0,
                   u_max=10.0).discretize(1e-4)


@pytest.mark.parametrize("c", [Controller.pi(450, 0.31), Controller.pi_lead(450, 0.31, 0.031),
                               Controller.pid(774, 0.049, 0.012)])
def test_discretisation_keeps_the_frequency_response(c):
    """C(z) follows the continuous design within 0.5 % up to 300 rad/s, three times the
    highest crossover of the tuned loops."""
    d = c.discretize(1e-4)
    ss = ct.ss(d.A, d.B.reshape(-1, 1), d.C.reshape(1, -1), d.D, 1e-4)
    for w in (1.0, 30.0, 300.0):
        assert abs(ss(np.exp(1j * w * 1e-4)) / c.transfer_function()(1j * w) - 1) < 5e-3


def test_pid_filter_cutoff_exact_at_1_khz():
    c = Controller.pid(1.0, 1e9, 1e-12, filter_order=2, filter_hz=1000.0)
    d = c.discretize(1e-4)
    ss = ct.ss(d.A, d.B.reshape(-1, 1), d.C.reshape(1, -1), d.D, 1e-4)
    gain = abs(ss(np.exp(1j * 2 * math.pi * 1000 * 1e-4)))
    assert gain == pytest.approx(1 / math.sqrt(2), rel=1e-6)


def test_controllers_in_the_paper_notation():
    assert Controller.pi(450, 0.31).equation() == "C(s) = (139.5 s + 450) / (0.31 s)"
    lead = Controller.pi_lead(450, 0.31, 0.031).equation()
    assert lead.endswith("L(s) = (0.031 s + 1) / (0.0031 s + 1)")
    with pytest.raises(InputError, match="needs Ti > 0"):
        Controller.pi(450, -1.0)


def test_disturbance_pulse_profile():
    p = Pulse(start=1.0, hold=1.0, ramp=0.02, amplitude=-2.45)
    t = np.array([0.99, 1.01, 1.02, 2.0, 2.02, 2.03, 2.04, 3.0])
    assert np.allclose(p.profile(t), [0, -1.225, -2.45, -2.45, -2.45, -1.225, 0, 0])


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("path", ["fast", "reference"])
def test_any_fmu_status_is_named(fmus, version, path):
    """An FMU may return any int from a step: a value beyond fatal is reported as such, and
    the error and fatal it may also return keep their names."""
    exp = Experiment(Controller.p(1.0), 0.0, 0.05, step_time=0.0)
    for status, label in ((7, "an illegal status 7"), (4, "fatal"), (3, "error")):
        start = {"fail_time": 0.01, "fail_status": status}
        with Plant(fmus[("faulty", version)], "u", "y", "d", start_values=start) as p:
            tr = simulate(p, exp, path=path)
        assert tr.fmu_failed and tr.n == 101
        assert tr.aborted.startswith(f"the FMU returned {label} in doStep at t = 0.0100 s: "
                                     "simulated failure"), tr.aborted
