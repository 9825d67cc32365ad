"""Runs that end when their reading is decided: the chunked loop is the loop, a run cut
where its reading was decided reads as the whole run, and a replay cuts where the live run
stopped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pilead_fmi import decided
from pilead_fmi.analysis import AnalysisSettings, analyze
from pilead_fmi.builtin import PROFILES
from pilead_fmi.control import Controller
from pilead_fmi.loop import Envelope, Experiment, Pulse, Wiring, simulate
from pilead_fmi.plant import Plant
from pilead_fmi.runners import open_plant
from pilead_fmi.session import seed_for
from pilead_fmi.tuning.runs import PRESS, SETTLE, SETTLE_2, oscillation_stop
from pilead_fmi.wiring import PlantSpec

A = PROFILES["vcm_actuator"]


class Never:
    """Looks every 0.0123 s and never decides: the run goes in chunks to its end."""

    def checks(self, n, dt):
        return list(range(123, n, 123))

    def __call__(self, trace):
        return False


@pytest.mark.parametrize("version,interface", [(2, "cs"), (3, "cs"), (2, "me")])
def test_a_run_in_chunks_is_the_run_in_one(fmus, version, interface):
    """The kernels carry the controller's state (and Model Exchange's events) from one
    chunk to the next: a run looked at between chunks is the very run, bit for bit."""
    traces = []
    for until in (None, Never()):
        with Plant(fmus[("vcm_actuator", version)], A.input, A.output, A.disturbance,
                   A.extras, interface=interface) as p:
            exp = Experiment(Controller.pi_lead(450, 0.31, 0.031), 0.009, 0.6,
                             u_ff=p.get(["u_ff"])[0], disturbance=Pulse(0.3, 0.1, 0.02, -2.0))
            traces.append(simulate(p, exp, Envelope(-0.01, 0.03),
                                   Wiring(A.true_output, A.contact, A.seed_parameter),
                                   seed=4, until=until))
    a, b = traces
    assert a.n == b.n == 6000 and not b.decided
    for name in a.channels:
        assert np.array_equal(a.channels[name], b.channels[name], equal_nan=True), name


# A linear servo with dead time (tests/test_tuning.py's first): its ultimate PI point at
# Kp_bar = 300 lies near 1/Ti = 30 rad/s, oscillating near 31 rad/s.
SERVO = {"gain": 0.07, "lag": 0.016, "dead_time": 0.012}


def _full_runs():
    """Full-length runs of every kind the procedure stops early, with their stop."""
    runner, setup = open_plant(PlantSpec(model="linear_servo", params=SERVO))
    out = []
    with runner.plant:
        for w in (10.0, 20.0, 27.0, 29.5, 31.0, 34.0):  # step 1: decaying .. diverging
            exp = Experiment(Controller.pi(300, 1 / w), 0.009, 4.0, stop=oscillation_stop(31.0))
            out.append(exp)
        for kp in (150.0, 300.0, 600.0):  # the loop gain k's P steps, step 2's PI steps
            out.append(Experiment(Controller.p(kp), 0.009, 2.0, stop=SETTLE))
            out.append(Experiment(Controller.pi(kp, 0.3), 0.009, 2.0, stop=SETTLE_2))
        out.append(Experiment(Controller.pi(300, 0.3), 0.009, 4.0, stop=PRESS,
                              disturbance=Pulse(1.5, 1.0, 0.02, -0.5)))
        runs = [(exp, runner.run(exp, i, None)) for i, exp in enumerate(out)]
    return runs, setup


def test_a_run_cut_where_it_was_decided_reads_as_the_whole_run():
    """Recorded full-length runs, cut at the first look their Decider calls decided: the
    analysis of the cut run gives the verdict of the whole run, its growth per cycle within
    the precision the stop asks (near growth 1 finely), its overshoot and settling times;
    a divergence is read as diverging before the envelope would have stopped the run."""
    analysis = AnalysisSettings()
    runs, setup = _full_runs()
    saved = 0.0
    for exp, full in runs:
        assert not full.decided
        cut = decided.cut(full, exp, analysis, setup.u_range, exp.ticks())
        a, b = analyze(full, analysis, setup.u_range), analyze(cut, analysis, setup.u_range)
        what = (exp.controller.params(), exp.stop.kind, cut.n)
        # A divergence is clear before the envelope stops it: the same for the search.
        assert b.verdict == a.verdict or (a.verdict, b.verdict) == ("aborted", "diverging"), what
        if exp.stop.kind == "oscillation" and a.growth is not None and a.cycles >= 5:
            la, lb = math.log(a.growth), math.log(b.growth)
            assert abs(la - lb) <= max(0.004, 0.15 * abs(la)), what
            assert b.omega_osc == pytest.approx(a.omega_osc, rel=0.01), what
        if exp.stop.kind != "oscillation":
            assert cut.decided, what  # every step settles well within its planned length
            # the low-pass of a shorter run: the same to within a hundredth of a percent
            assert b.overshoot == pytest.approx(a.overshoot, abs=0.01), what
            assert b.settling_time_5 == pytest.approx(a.settling_time_5, abs=2e-3), what
            assert b.settling_time_2 == pytest.approx(a.settling_time_2, abs=2e-3), what
        saved += (full.n - cut.n) * full.dt
    assert saved > 0.3 * sum(full.n * full.dt for _, full in runs)


def test_a_replay_cuts_where_the_live_run_stopped():
    """The live run (its reading decided in the loop, between chunks) and the same
    experiment answered from its full-length recording end on the same tick, bit for
    bit."""
    analysis = AnalysisSettings()
    runner, setup = open_plant(PlantSpec(model="linear_servo", params=SERVO))
    with runner.plant:
        for exp in (Experiment(Controller.pi(300, 1 / 27.0), 0.009, 4.0,
                               stop=oscillation_stop(31.0)),
                    Experiment(Controller.pi(300, 0.3), 0.009, 2.0, stop=SETTLE_2)):
            live, _ = runner.run_and_read(exp, 1, None, analysis, setup.u_range)
            whole = runner.run(exp, 1, None)
            assert live.decided and live.n < whole.n
            again = decided.cut(whole, exp, analysis, setup.u_range, exp.ticks())
            assert again.n == live.n and again.decided
            for name in live.channels:
                assert np.array_equal(live.channels[name], again.channels[name],
                                      equal_nan=True), name


def test_a_saturating_loop_that_swings_slower_than_expected_is_not_read_as_died_out():
    """The batch example's lightest axis (m = 0.35 kg, sensor noise): P control near Ku on
    a 9 mm step saturates the drive, which slews, and the loop swings at half the frequency
    the relay expected. One expected period without a turning point after the first peak is
    no proof the oscillation died out: the cut run reads as the whole run does (it was read
    'none' at 0.22 s, and the ZN search then raised Kp a thousandfold)."""
    analysis = AnalysisSettings()
    runner, setup = open_plant(PlantSpec(params={"m": 0.35}))
    with runner.plant:
        for kp in (1100.0, 1320.0):
            exp = Experiment(Controller.p(kp), 0.009, 0.563, x0=setup.x0, u_ff=setup.u_ff,
                             stop=oscillation_stop(73.46))
            full = runner.run(exp, 19, seed_for(2, 19))
            cut = decided.cut(full, exp, analysis, setup.u_range, exp.ticks())
            a, b = analyze(full, analysis, setup.u_range), analyze(cut, analysis, setup.u_range)
            assert a.verdict == "decaying" and a.cycles >= 3, (kp, a)
            assert (b.verdict, b.cycles) == (a.verdict, a.cycles), (kp, b)
