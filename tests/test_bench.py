"""`pilead-fmi bench` at small scale: every number is there, and the C loop, compiled
against the same FMU binary, reproduces the fast path's trace bit for bit. No timing
assertions: the machine running the tests may be busy."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pilead_fmi import bench, cli
from pilead_fmi.control import Controller
from pilead_fmi.loop import ABORT_REASONS, Envelope, Experiment, simulate
from pilead_fmi.runners import open_plant


@pytest.mark.slow
def test_bench_smoke(actuator, tmp_path, capsys):
    del actuator  # built into the session's cache, where the bench finds it
    out = tmp_path / "bench.json"
    code = cli.main(["bench", "--seconds", "0.2", "--repeat", "1", "--no-tune", "--json",
                     str(out)])
    assert code == 0
    data = json.loads(out.read_text())
    for key in bench.KEYS:
        assert key in data, key
        assert isinstance(data[key], int | float) and math.isfinite(data[key]), key
        # Speeds are positive; the overhead is a difference of two timings and can be
        # either sign on a noisy machine (no timing assertions in tests).
        assert key == "overhead_ns_per_tick" or data[key] > 0, key
    assert data["ticks"] == 2000
    assert data["reference_ticks"] == 2000
    assert data["c_loop_reproduces_fast"] is True
    assert data["c_loop_max_abs_diff"] == 0.0
    table = capsys.readouterr().out
    for row in ("fast path", "reference path", "fmpy.simulate_fmu", "C loop"):
        assert row in table
    assert "bit for bit" in table


def test_comparison_sees_a_one_ulp_difference(actuator):
    """The reproduction check is not vacuous: one ulp in one tick of u fails it."""
    del actuator
    runner, setup = open_plant()
    try:
        exp = bench.bench_experiment(setup, 0.1)
        _, trace = bench.time_simulate(runner, exp, "fast")
        with bench.CLoop(runner.plant, exp, runner.envelope, runner.wiring) as loop:
            c = loop.run(1)
            layout = loop.layout
    finally:
        runner.close()
    assert bench.compare(trace, c, layout, runner.wiring) == (True, 0.0)
    c.u[500] = np.nextafter(c.u[500], np.inf)
    identical, worst = bench.compare(trace, c, layout, runner.wiring)
    assert not identical
    assert 0.0 < worst < 1e-12


CASES = {
    "PI saturating, anti-windup": (Controller("PI", 300.0, 0.1, u_min=0.0, u_max=4.0), None),
    "PI-Lead": (Controller.pi_lead(500.0, 0.05, 0.02), None),
    "end-stop abort": (Controller.pi(3000.0, 0.01), None),
    "|u| abort": (Controller.pi(300.0, 0.1), Envelope(-0.0038, 0.0238, u_abs_max=3.0)),
    "travel abort": (Controller.pi(300.0, 0.1), Envelope(-0.0038, 0.005)),
}


@pytest.mark.parametrize("case", CASES)
def test_c_loop_follows_the_kernel(actuator, case):
    """Other controllers (anti-windup included) and every kind of abort: the C loop stops at
    the same tick for the same reason, with the same trace bits."""
    del actuator
    controller, envelope = CASES[case]
    runner, setup = open_plant()
    try:
        envelope = envelope or runner.envelope
        exp = Experiment(controller, 0.009, 0.5, x0=setup.x0, u_ff=setup.u_ff)
        trace = simulate(runner.plant, exp, envelope, runner.wiring)
        with bench.CLoop(runner.plant, exp, envelope, runner.wiring) as loop:
            c = loop.run(1)
            assert bench.compare(trace, c, loop.layout, runner.wiring) == (True, 0.0)
    finally:
        runner.close()
    assert (c.code == 0) == (trace.aborted is None)
    if c.code:
        assert ABORT_REASONS[c.code] == trace.aborted


@pytest.mark.parametrize("argv, message", [
    (["--seconds", "0.01"], "--seconds: must be more than 0.05"),
    (["--repeat", "0"], "--repeat: must be 1 to 1000"),
])
def test_bad_settings_exit_2(argv, message, capsys):
    assert cli.main(["bench", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err
