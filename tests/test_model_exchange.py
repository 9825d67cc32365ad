"""Model Exchange: our models' ME interface, integrated by the fixed-step RK4 of the compiled
loop and of the reference path, against the same models' co-simulation."""

from __future__ import annotations

import numpy as np
import pytest
from test_plant import me_only, repack

from pilead_fmi import api
from pilead_fmi.builtin import PROFILES
from pilead_fmi.cli import _plant_spec, build_parser
from pilead_fmi.control import Controller
from pilead_fmi.errors import CannotFinish, InputError
from pilead_fmi.loop import Envelope, Experiment, Pulse, Wiring, simulate
from pilead_fmi.plant import Plant
from pilead_fmi.tuning import TuningSettings

SERVO, ACTUATOR = PROFILES["linear_servo"], PROFILES["vcm_actuator"]
WIDE = Envelope(-1.0, 1.0)


def plant(path, start=None, *, profile=SERVO, **kw) -> Plant:
    return Plant(path, profile.input, profile.output, profile.disturbance, profile.extras,
                 start, **kw)


def wiring(profile) -> Wiring:
    return Wiring(profile.true_output, profile.contact, profile.seed_parameter)


def servo_step(p: Plant, duration=0.5, path="fast"):
    """A closed-loop PI step of the linear servo."""
    return simulate(p, Experiment(Controller.pi(500, 0.05), 0.009, duration), WIDE,
                    wiring(SERVO), seed=3, path=path)


def actuator_step(p: Plant, duration=0.6, path="fast"):
    """A PI step of the actuator with a press: breakaway, stick-slip, time events."""
    exp = Experiment(Controller.pi(300, 0.05), 0.009, duration, u_ff=p.get(["u_ff"])[0],
                     disturbance=Pulse(duration / 2, 0.1, 0.02, -2.0))
    return simulate(p, exp, WIDE, wiring(ACTUATOR), seed=3, path=path)


def same(a, b) -> list[str]:
    """The channels in which two traces differ (bit for bit)."""
    assert a.n == b.n and a.aborted == b.aborted
    return [k for k in a.channels if not np.array_equal(a.channels[k], b.channels[k],
                                                        equal_nan=True)]


def test_auto_runs_co_simulation_where_there_is_one_else_model_exchange(fmus, tmp_path):
    both = fmus[("linear_servo", 2)]
    with plant(both) as p:
        assert p.interface == "CoSimulation"
    only = repack(both, tmp_path / "me.fmu", xml=me_only)
    with plant(only) as p, plant(both, interface="me") as q:
        assert p.interface == q.interface == "ModelExchange"
        assert p.info.interfaces == ("ModelExchange",)
        assert same(servo_step(p, 0.2), servo_step(q, 0.2)) == []
    with pytest.raises(InputError, match="unknown interface 'xy': use auto, cs or me"):
        plant(both, interface="xy")
    with pytest.raises(InputError, match="--me-substeps 0 must be a whole number from 1"):
        plant(both, interface="me", me_substeps=0)


def test_cli_interface_and_substeps_reach_the_plant_spec():
    args = build_parser().parse_args(["tune", "--model", "linear_servo", "--interface", "me",
                                      "--me-substeps", "2"])
    spec = _plant_spec(args)
    assert (spec.interface, spec.me_substeps) == ("me", 2)
    spec = _plant_spec(build_parser().parse_args(["tune"]))
    assert (spec.interface, spec.me_substeps) == ("auto", None)


@pytest.mark.parametrize("version", [2, 3])
def test_linear_servo_me_agrees_with_its_exact_co_simulation(fmus, version):
    """The servo's co-simulation integrates exactly; its ME run differs only by RK4's error,
    1.4e-13 m at one sub-step and at the rounding floor (a few 1e-15 m) from two on."""
    path = fmus[("linear_servo", version)]
    with plant(path, interface="cs") as p:
        exact = servo_step(p)
    err = {}
    for n in (1, 2):
        with plant(path, interface="me", me_substeps=n) as p:
            tr = servo_step(p)
        assert tr.aborted is None
        err[n] = max(np.max(np.abs(tr.y_measured - exact.y_measured)),
                     np.max(np.abs(tr.y_true - exact.y_true)))
    assert err[1] < 1e-12 and err[2] < err[1] / 8
    assert np.ptp(exact.y_true) > 0.009  # a real step, not a plant at rest


def test_rk4_error_falls_as_h4(fmus):
    """On a stiffer lag (0.5 ms) the ME error stays above the rounding floor: halving the
    sub-step divides it by 16, as RK4's global error O(h^4) says."""
    path = fmus[("linear_servo", 2)]
    lag = {"lag": 5e-4}
    with plant(path, lag, interface="cs") as p:
        exact = servo_step(p).y_measured
    err = []
    for n in (1, 2, 4, 8):
        with plant(path, lag, interface="me", me_substeps=n) as p:
            err.append(np.max(np.abs(servo_step(p).y_measured - exact)))
    ratios = [a / b for a, b in zip(err, err[1:], strict=False)]
    assert all(14 < r < 19 for r in ratios), (err, ratios)


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_fast_and_reference_me_paths_agree_bit_for_bit(fmus, version):
    """The reference path runs the integrator's source through fmpy's FMU2Model/FMU3Model
    calls; it takes the same steps and finds the same events as the compiled kernel."""
    with plant(fmus[("vcm_actuator", version)], profile=ACTUATOR, interface="me") as p:
        assert same(actuator_step(p, 0.3), actuator_step(p, 0.3, path="reference")) == []
    with plant(fmus[("linear_servo", version)], interface="me", me_substeps=3) as p:
        assert same(servo_step(p, 0.1), servo_step(p, 0.1, path="reference")) == []


def test_fmi2_and_fmi3_me_give_bit_identical_traces(fmus):
    traces = []
    for v in (2, 3):
        with plant(fmus[("vcm_actuator", v)], profile=ACTUATOR, interface="me") as p:
            traces.append(actuator_step(p))
    assert same(*traces) == []
    assert np.ptp(traces[0].y_true) > 0.005 and traces[0].aborted is None


@pytest.mark.parametrize("version", [2, 3])
def test_actuator_me_converges_where_its_co_simulation_is_first_order(fmus, version):
    """The actuator's co-simulation takes Euler sub-steps of 1e-5 s and switches friction at
    their ends; its ME run is RK4 with located events. ME at 4 and 16 sub-steps agree to
    1e-12 m; the co-simulation comes to within its own first-order error (3 um at 1e-5 s,
    a hundredth of it at 1e-7 s)."""
    path = fmus[("vcm_actuator", version)]
    run = {}
    for name, kw in (("cs", {"interface": "cs"}),
                     ("cs_fine", {"interface": "cs", "start": {"substep": 1e-7}}),
                     ("me4", {"interface": "me"}),
                     ("me16", {"interface": "me", "me_substeps": 16})):
        with plant(path, kw.pop("start", None), profile=ACTUATOR, **kw) as p:
            run[name] = actuator_step(p, 0.3).y_true
    gap = {k: np.max(np.abs(run[k] - run["me16"])) for k in ("cs", "cs_fine", "me4")}
    assert gap["me4"] < 1e-11
    assert 1e-7 < gap["cs"] < 1e-5 and gap["cs_fine"] < gap["cs"] / 30


@pytest.mark.parametrize("version", [2, 3])
def test_friction_stick_is_a_located_state_event(fmus, version):
    """A block under Coulomb friction alone (no gravity, Stribeck rise, viscosity, and a motor
    too weak to matter) pushed by the disturbance force and let go: it decelerates at F_c / m
    and must stop at x_r + v_r^2 m / (2 F_c), at t_r + v_r m / F_c, which falls inside a
    sub-step. RK4 is exact on this parabola, so the located stick lands on the analytic rest
    position to rounding; the co-simulation's sub-step of 1e-5 s misses it by 1e-12 m."""
    start = dict(g=0.0, b=0.0, F_s=0.05, F_c=0.05, k_m=1e-6, noise=0.0, quantum=0.0, x0=0.005,
                 m=0.4321)
    push = Pulse(0.01, 0.02, 0.0, 0.17347)
    exp = Experiment(Controller.p(1e-9), 0.005, 0.15, x0=0.005, step_time=0.0, disturbance=push)
    miss = {}
    path = fmus[("vcm_actuator", version)]
    for interface in ("me", "cs"):
        with plant(path, start, profile=ACTUATOR, interface=interface) as p:
            tr = simulate(p, exp, WIDE, Wiring("x", "contact", None))
            m, F_c = p.get(["m", "F_c"])
        k_r = int(round(push.release / tr.dt))
        x_r, v_r = tr.y_true[k_r], tr.v[k_r]
        t_stick = push.release + v_r * m / F_c
        k_s = k_r + int(np.argmax(tr.v[k_r:] == 0.0))
        assert tr.t[k_s - 1] < t_stick <= tr.t[k_s]  # stuck from the first tick after it
        assert np.all(tr.v[k_s:] == 0.0) and np.all(tr.y_true[k_s:] == tr.y_true[k_s])
        miss[interface] = abs(tr.y_true[-1] - (x_r + v_r**2 * m / (2 * F_c)))
    assert 0.5 < (t_stick * 1e4) % 1 < 0.95  # the stick falls inside a tick: it is located
    assert miss["me"] < 1e-16 < 1e-13 < miss["cs"]


@pytest.mark.parametrize("version", [2, 3])
def test_end_stop_contact_stops_the_loop_as_in_co_simulation(fmus, version):
    """A stiff P loop drives the part into the upper stop: the contact is a state event, the
    part stays at the stop, and the envelope stops the run on the tick co-simulation does."""
    runs = []
    for interface in ("cs", "me"):
        with plant(fmus[("vcm_actuator", version)], profile=ACTUATOR, interface=interface) as p:
            exp = Experiment(Controller.p(1500), 0.019, 1.0, u_ff=p.get(["u_ff"])[0])
            runs.append(simulate(p, exp, WIDE, wiring(ACTUATOR), seed=7))
            stop_max = p.get(["stop_max"])[0]
    cs, me = runs
    assert me.aborted == cs.aborted == "the moving part hit an end stop"
    assert me.n == cs.n and me.contact[-1] == 1.0 and me.y_true[-1] == stop_max


@pytest.mark.parametrize("period", [3.7e-5, 2.3e-4])
def test_sensor_samples_off_the_tick_grid_are_time_events(fmus, period):
    """The sensor samples every `period`, not on the 1e-4 s ticks: each sample is a time
    event, and a sub-step that would pass it ends there. The held samples then match the
    exact co-simulation's to 1e-14 m, while the true position moves microns between a sample
    and the tick that reads it: a sample taken at the wrong instant would show."""
    start = {"sample_period": period, "dead_time": 0.0}
    path = fmus[("linear_servo", 3)]
    with plant(path, start, interface="cs") as p:
        exact = servo_step(p, 0.3)
    with plant(path, start, interface="me", me_substeps=1) as p:
        tr = servo_step(p, 0.3)
    assert np.max(np.abs(tr.y_measured - exact.y_measured)) < 1e-13
    assert np.max(np.abs(tr.y_measured - tr.y_true)) > 1e-6


@pytest.mark.parametrize("version", [2, 3])
def test_integration_that_diverges_is_an_fmu_error_naming_the_state(fmus, version):
    """A coil time constant of 3 us is too fast for one RK4 sub-step of 1e-4 s: the current
    blows up, and completedIntegratorStep, which the FMU asks for, says so."""
    with plant(fmus[("vcm_actuator", version)], {"L": 2e-5}, profile=ACTUATOR, interface="me",
               me_substeps=1) as p:
        exp = Experiment(Controller.pi(300, 0.05), 0.009, 0.05, u_ff=p.get(["u_ff"])[0],
                         step_time=0.0)
        for path in ("fast", "reference"):
            tr = simulate(p, exp, WIDE, wiring(ACTUATOR), path=path)
            assert tr.fmu_failed and "in Model Exchange integration at t = " in tr.aborted
            assert "state i is" in tr.aborted and "take more sub-steps" in tr.aborted


def test_zero_inductance_needs_co_simulation(fmus):
    path = fmus[("vcm_actuator", 2)]
    with pytest.raises(CannotFinish, match="needs L > 0; use Co-Simulation for L = 0"):
        plant(path, {"L": 0.0}, profile=ACTUATOR, interface="me")
    with plant(path, {"L": 0.0}, profile=ACTUATOR, interface="cs") as p:
        assert actuator_step(p, 0.1).aborted is None


@pytest.mark.slow
def test_the_tuner_cannot_tell_me_from_cs(fmus, tmp_path):
    """The whole procedure on the linear servo, once through each interface: the same
    experiments, verdicts and results (ME's traces differ from the exact ones by 1e-13 m)."""
    settings = TuningSettings(kp0=300, max_duration=3.0, step_duration=1.0,
                              compare_steps=(0.01,), disturbance_duration=1.5,
                              disturbance_start=0.5, disturbance_hold=0.3)
    out = {i: api.tune(api.PlantSpec(model="linear_servo", interface=i), settings, log="off",
                       log_dir=tmp_path, plots=False, progress=False).result
           for i in ("cs", "me")}
    cs, me = out["cs"], out["me"]
    assert cs["completed"] and me["completed"]
    assert me["experiments"] == cs["experiments"] and me["ticks"] == cs["ticks"]
    assert [r["verdict"] for r in me["runs"]] == [r["verdict"] for r in cs["runs"]]
    for key in ("Ti", "Kp", "M", "omega_pi_bar"):
        assert me[key] == pytest.approx(cs[key], rel=1e-9), key
    assert me["zn"]["Ku"] == pytest.approx(cs["zn"]["Ku"], rel=1e-9)


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_derivatives_read_right_in_either_interface(fmus, interface):
    """der(...) are Model Exchange's, but a co-simulation reads them right too: computed
    from the state when asked, not stale from the last time."""
    with plant(fmus[("linear_servo", 2)], interface=interface) as p:
        for k in range(300):
            p.set_inputs(2.0 if k < 200 else -1.0)
            p.do_step(k * p.dt)
        rate, der_p, der_w, K, T = p.get(["rate", "der(position_true)", "der(rate)", "gain",
                                          "lag"])
        assert der_p == rate and der_w == pytest.approx((K * -1.0 - rate) / T, rel=1e-12)
        p.set_inputs(3.0)  # an input set since the step changes the derivative at once
        assert p.get(["der(rate)"])[0] == pytest.approx((K * 3.0 - rate) / T, rel=1e-12)
