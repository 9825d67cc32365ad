"""The relay experiment (pilead_fmi.relay) on the linear servo, against the exact limit
cycle of its sampled loop and the describing function's prediction; the relay in the
compiled kernel against the reference path; a relay session replayed from its MCAP log."""

from __future__ import annotations

import dataclasses

import groundtruth as gt
import numpy as np
import pytest

from pilead_fmi.control import Controller
from pilead_fmi.errors import CannotFinish, InputError
from pilead_fmi.loop import Experiment, simulate
from pilead_fmi.relay import RelaySettings, read_relay, relay_experiment
from pilead_fmi.runners import LogRunner, open_plant
from pilead_fmi.session import Session
from pilead_fmi.wiring import PlantSpec

RANGE = (-10.0, 10.0)

# (K, T, tau, noise amplitude): the default servo with and without sensor noise, a
# lag-dominated one and a delay-dominated one.
PLANTS = [(0.07, 0.016, 0.012, 0.0), (0.07, 0.016, 0.012, 2e-6), (0.05, 0.05, 0.002, 0.0),
          (0.1, 0.002, 0.02, 0.0)]


def servo(K: float, T: float, tau: float, noise: float = 0.0, u_range=RANGE) -> PlantSpec:
    return PlantSpec(model="linear_servo", u_range=u_range,
                     params={"gain": K, "lag": T, "dead_time": tau, "noise_amplitude": noise})


def relay_on(spec: PlantSpec, x_ref: float = 0.005, recorders=(), **settings):
    runner, setup = open_plant(spec, references=[x_ref])
    with runner.plant:
        session = Session(runner, setup, seed=3, recorders=list(recorders))
        return relay_experiment(session, x_ref, RelaySettings(**settings)), session


@pytest.mark.parametrize("K,T,tau,noise", PLANTS)
def test_relay_reads_the_exact_limit_cycle(fmus, K, T, tau, noise):
    """Ku and Tu within 1 % of the sampled loop's exact limit cycle (every harmonic), and
    within the describing function's own first-harmonic error of its prediction (the DF
    takes a for the fundamental's amplitude: 7 % to 14 % high in Ku on these plants, whose
    limit cycle is a rounded triangle), the measurement nearer the exact cycle than the DF."""
    r, _ = relay_on(servo(K, T, tau, noise))
    Ku_x, Tu_x = gt.relay_limit_cycle(K, T, tau, r.d, r.h)
    Ku_df, Tu_df = gt.relay_describing_function(K, T, tau, r.d, r.h)
    assert r.Ku == pytest.approx(Ku_x, rel=0.01)
    assert r.Tu == pytest.approx(Tu_x, rel=0.01)
    assert r.Ku == pytest.approx(Ku_df, rel=0.16)
    assert r.Tu == pytest.approx(Tu_df, rel=0.1)
    assert abs(r.Ku - Ku_x) < abs(r.Ku - Ku_df)
    assert r.d == pytest.approx(0.25 * 10.0)
    # the hysteresis from the measured noise: zero without noise, 4 sigma of the uniform
    # noise (sigma = A / sqrt 3) with it
    assert r.h == pytest.approx(4 * noise / np.sqrt(3), rel=0.1, abs=1e-12)
    assert 0 < r.plant_seconds < 3


def test_the_relay_runs_alike_on_the_kernel_and_the_reference_path(fmus):
    """The relay's switching in the compiled kernel is the reference path's, tick for tick."""
    runner, setup = open_plant(servo(0.07, 0.016, 0.012, 2e-6), references=[0.005])
    with runner.plant:
        exp = Experiment(Controller.relay(1.0, 5e-6), 0.005, 0.15, u_ff=0.0)
        fast = simulate(runner.plant, exp, runner.envelope, runner.wiring, seed=5)
        ref = simulate(runner.plant, exp, runner.envelope, runner.wiring, seed=5,
                       path="reference")
    np.testing.assert_array_equal(fast.u, ref.u)
    assert set(np.unique(fast.u[exp.step_tick(fast.dt):])) == {-1.0, 1.0}
    assert np.all(fast.u[:exp.step_tick(fast.dt)] == 0.0)  # at rest until the step


def test_a_relay_session_replays_from_its_log(fmus, tmp_path):
    """Recorded with every tick, the relay experiment is answered by the log: the same
    Ku and Tu, bit for bit."""
    from pilead_fmi.record import SessionRecorder, read_session

    path = tmp_path / "relay.mcap"
    recorder = SessionRecorder(path, level="full", background=False)
    live, live_session = relay_on(servo(0.07, 0.016, 0.012, 2e-6), recorders=[recorder])
    recorder.close()
    log = read_session(path, warn=False)
    assert [e.experiment.controller.kind for e in log.experiments] == ["relay"] * len(live.runs)
    runner = LogRunner(log)
    session = Session(runner, live_session.setup, seed=3)
    again = relay_experiment(session, 0.005)
    assert (again.Ku, again.Tu, again.h) == (live.Ku, live.Tu, live.h)


def test_the_reading_waits_for_agreeing_periods(fmus):
    """A run too short for the periods is repeated longer, and the reading takes the last
    ones only once they agree (the lag-dominated servo's transient is long)."""
    r, session = relay_on(servo(0.05, 0.05, 0.002), first_duration=0.2)
    relay_runs = [run for run in r.runs if run.experiment.step == "relay"]
    assert len(relay_runs) >= 2
    assert relay_runs[-1].experiment.duration > relay_runs[0].experiment.duration
    first = read_relay(relay_runs[0].trace)
    assert not first.agreed and first.why
    last = read_relay(relay_runs[-1].trace)
    assert last.agreed and last.Tu == r.Tu
    assert any("repeating it" in m for _, m in session.notes)


def test_no_range_no_relay(fmus):
    with pytest.raises(CannotFinish, match="input's range"):
        relay_on(servo(0.07, 0.016, 0.012, u_range=None))


@pytest.mark.parametrize("bad", [dict(d=0.0, h=0.0), dict(d=1.0, h=-1.0),
                                 dict(d=float("nan"), h=0.0)])
def test_a_relay_needs_an_amplitude_and_a_hysteresis(bad):
    with pytest.raises(InputError, match="relay needs"):
        Controller("relay", 0.0, **bad)
    with pytest.raises(InputError):
        Controller.relay(1.0, 0.0).transfer_function()
    assert Controller.from_params(Controller.relay(2.0, 1e-5).params()) == \
        Controller.relay(2.0, 1e-5)


def test_relay_settings_are_checked():
    with pytest.raises(InputError, match="periods"):
        RelaySettings(periods=1)
    with pytest.raises(InputError, match="amplitude_fraction"):
        dataclasses.replace(RelaySettings(), amplitude_fraction=1.5)


def test_the_relay_seeds_tune_and_replay_reproduces_it(fmus, tmp_path):
    """The relay at the session's start seeds the first runs of step 1 and of the ZN search
    (it only seeds them: the searches bracket and refine as before); result.json records it;
    the session replays from its log to the same result. ``relay = off`` keeps the fixed
    starts and records no relay."""
    from pilead_fmi import api
    from pilead_fmi.record import read_session
    from pilead_fmi.replay import replay
    from pilead_fmi.report import NON_REPRODUCIBLE
    from pilead_fmi.tuning.settings import TuningSettings

    spec = servo(0.07, 0.016, 0.012, 2e-6)
    st = TuningSettings(kp0=300.0, robustness="off", disturbance_force=0.0)
    out = api.tune(spec, st, log="full", log_dir=tmp_path, session_id="seeded", plots=False,
                   progress=False)
    res = out.result
    relay = res["relay"]
    assert relay["role"] == "seed"
    assert relay["d"] > 0 and relay["h"] > 0 and relay["Ku"] > 0 and relay["Tu"] > 0
    assert relay["plant_seconds"] == pytest.approx(
        sum(r["ran"] for r in res["runs"] if r["index"] in relay["experiments"]))
    runs = res["runs"]
    assert [r["step"] for r in runs[:len(relay["experiments"])]] == \
        ["relay (noise)"] + ["relay"] * (len(relay["experiments"]) - 1)
    step1 = next(r for r in runs if r["step"].startswith("step 1"))
    zn = next(r for r in runs if r["step"].startswith("Ziegler-Nichols"))
    seed1, seed_zn = relay["seeds"]
    assert 1 / step1["controller"]["Ti"] == pytest.approx(seed1["step1_start"])
    assert zn["controller"]["Kp"] == pytest.approx(seed_zn["zn_start"])
    # The seed lies near, below, the ultimate points the searches then found themselves.
    assert 0.6 < seed1["step1_start"] / res["omega_pi_bar"] < 1.0
    assert 0.6 < seed_zn["zn_start"] / res["zn"]["Ku"] < 1.0

    again = replay(read_session(tmp_path / "seeded" / "session.mcap"), log_level="off",
                   plots=False, progress=False).result
    want = {k: v for k, v in res.items() if k not in NON_REPRODUCIBLE}
    assert {k: v for k, v in again.items() if k not in NON_REPRODUCIBLE} == want

    off = api.tune(spec, dataclasses.replace(st, relay="off"), log="off", plots=False,
                   progress=False).result
    assert "relay" not in off
    first = next(r for r in off["runs"] if r["step"].startswith("step 1"))
    assert first["controller"]["Ti"] == pytest.approx(st.ti0)
    # The seed moves the answers by no more than the searches' own precision.
    assert off["Ti"] == pytest.approx(res["Ti"], rel=0.01)
    assert off["zn"]["Ku"] == pytest.approx(res["zn"]["Ku"], rel=0.01)


# Plant 0 of examples/linear_family.py (seed 8): a lag-dominated servo, T / tau 2.5, at the
# loop gain k the procedure finds on it. The relay's IPD model puts step 1's ultimate 1/Ti
# a third too high there: the seeded first run diverges, and the search backs off.
LAG_DOMINATED = (0.0725, 0.0437, 0.0176, 145.25)


def test_a_seeded_step_1_keeps_the_run_it_backed_off_from(fmus):
    """Where the seeded first run of step 1 grows, the search backs off along its growth to
    just below the point and keeps that first run as the bracket's upper end: it refines
    between the two (three runs in all, none below the back-off) instead of walking up again
    from below, and reads the exact sampled loop's ultimate point within 0.1 %. Its runs
    near growth 1 oscillate in thousands of ticks and end once their growth is fitted, well
    before twelve cycles (``near_ticks``)."""
    from pilead_fmi.tuning import integrator_time
    from pilead_fmi.tuning.seed import seed_from_relay
    from pilead_fmi.tuning.settings import TuningSettings

    K, T, tau, k = LAG_DOMINATED
    st = TuningSettings(kp0=k, robustness="off")
    runner, setup = open_plant(servo(K, T, tau), references=[st.x_ref])
    with runner.plant:
        session = Session(runner, setup, seed=0)
        relay = relay_experiment(session, setup.x0 + 0.25 * (st.x_ref - setup.x0))
        seed = seed_from_relay(relay.Ku, relay.omega, relay.phi, k)
        ult, _ = integrator_time(session, st, k, seed=seed)
    w_true, osc_true = gt.ultimate(lambda w: Controller.pi(k, 1 / w), 1.0, 1e4, K, T, tau)
    assert ult.value == pytest.approx(w_true, rel=0.001)
    assert ult.omega == pytest.approx(osc_true, rel=0.001)
    values = [1 / r.experiment.controller.Ti for r in ult.runs]
    assert values[0] == pytest.approx(seed.step1_start()) and values[0] > w_true
    assert ult.runs[0].response.growth > 1  # the seeded first run grew
    assert values[1] < w_true  # backed off to below the point, not by a fixed factor
    assert values[1] > w_true / STEP1_BACKOFF
    assert min(values[1:]) == values[1] and len(ult.runs) <= 4
    near = [r for r in ult.runs if abs(np.log(r.response.growth)) <= 0.03]
    assert near and all(r.trace.decided and r.response.cycles < 12 for r in near)


STEP1_BACKOFF = 0.8 ** -2
"""The fixed back-off of a seeded step 1 before it backed off along the growth."""
