"""Drives users bring (issue 21): a drive that saturates on the tuning step, declared or
not, and a robustness experiment held inside the travel. Real FMUs of our own
(tests/models/clipping_drive), checked against the exact sampled loop of the linear core."""

from __future__ import annotations

import pytest
from groundtruth import margins as exact_margins
from groundtruth import ultimate

from pilead_fmi import robustness as rb
from pilead_fmi.control import Controller
from pilead_fmi.runners import open_plant
from pilead_fmi.session import Session
from pilead_fmi.tuning import TuningSettings, integrator_time, loop_gain, loop_robustness
from pilead_fmi.tuning.loop_gain import tuning_settings
from pilead_fmi.tuning.margins import TravelExceeded
from pilead_fmi.wiring import PlantSpec

CORE = (0.07, 0.016, 0.012)  # K, T, tau: the paper's linear core
WIRING = {"input": "command", "output": "position", "true_output": "position_true",
          "seed_param": "seed"}


def within(value, target, tol):
    return abs(value / target - 1) <= tol


@pytest.mark.slow
@pytest.mark.parametrize("clip,declared", [(1.0, None), (0.3, (-0.3, 0.3))])
def test_the_loop_gain_and_step_1_hold_on_a_drive_that_clips(clipping_drive, clip, declared):
    """A drive that clips inside its declared +-10 V (at 1 V), or at a declared +-0.3 V: the
    P step overshoots less than the linear loop, and the search raised k to 0.97 Ku (or to
    672 V/m, where step 1 read omega_gc_bar 66 % low). The step is halved until the P loop
    is linear, and k and step 1 land where the linear core's do."""
    spec = PlantSpec(fmu=str(clipping_drive), **WIRING, params={"clip": clip},
                     u_range=declared)
    runner, setup = open_plant(spec)
    with runner.plant:
        s = Session(runner, setup)
        st = TuningSettings(kp0="auto")
        lg = loop_gain(s, st)
        assert lg.source == "found" and lg.x_ref < st.x_ref  # the step was sized down
        ku, _ = ultimate(Controller.p, 10, 1e5, *CORE)
        # the linear core's P loop overshoots 10 % near 300 V/m (the paper's k)
        assert 250 < lg.value < 360 and lg.value < ku / 3
        # u of the sized step's P run stays inside the drive's clip
        assert lg.value * abs(lg.x_ref - setup.x0) < 1.5 * clip
        ult, _ = integrator_time(s, tuning_settings(st, lg), lg.value, drive_limits=True)
    w_pi, w_gc = ultimate(lambda w: Controller.pi(lg.value, 1 / w), 0.5, 2000, *CORE)
    # (before: omega_gc_bar 66 % low, then 4 % low: the clip trimmed the PI's growing
    # oscillation to a limit cycle that read growth 0.999; it is now read on half the step,
    # and the crossing still takes the frequency of the last run below it on the full one)
    assert within(ult.value, w_pi, 0.01) and within(ult.omega, w_gc, 0.02)


def test_the_zn_search_reads_a_clipped_limit_cycle_as_past_the_ultimate_gain(clipping_drive):
    """A drive that clips at 1 V inside its declared +-10 V: past the ultimate gain the P
    loop's limit cycle held its amplitude (growth 0.99998) and read as a linear
    'permanent' below the point, and Ku read 1457 V/m (exact 1312). The envelope that shrank
    into a level reads 'saturated'; the search goes on on half the step, and Ku and Tu are
    the linear core's."""
    from pilead_fmi.tuning import ziegler_nichols

    spec = PlantSpec(fmu=str(clipping_drive), **WIRING, params={"clip": 1.0})
    runner, setup = open_plant(spec)
    with runner.plant:
        s = Session(runner, setup)
        st = TuningSettings(kp0=307.5, x_ref=0.00225)
        ult, _ = ziegler_nichols(s, st, 307.5, None, drive_limits=True)
    assert any(r.response.verdict == "saturated" for r in s.runs)
    assert any("is saturated" in n and "half the step" in n for _, n in s.notes)
    ku, w180 = ultimate(Controller.p, 10, 1e5, *CORE)
    assert within(ult.value, ku, 0.01) and within(ult.omega, w180, 0.01)


@pytest.mark.slow
def test_a_sustained_oscillation_ends_the_loop_gain_search(clipping_drive):
    """A drive that clips at 0.2 V while it declares +-100 V, on the user's step (no
    halving): the clipped P step never overshoots 10 %, and the search raised k to the
    ultimate gain and bisected there. A run that oscillates permanently above a decaying
    one ends it, and k is taken a third of that gain, with the reason."""
    spec = PlantSpec(fmu=str(clipping_drive), **WIRING, params={"clip": 0.2},
                     u_range=(-100, 100))
    runner, setup = open_plant(spec)
    with runner.plant:
        s = Session(runner, setup)
        lg = loop_gain(s, TuningSettings(kp0="auto", k_step_halvings=0))
    assert lg.reason is not None and "oscillates permanently" in lg.reason
    last = lg.runs[-1]
    assert not last.response.decays
    assert lg.value == pytest.approx(last.experiment.controller.Kp / 3)
    ku, _ = ultimate(Controller.p, 10, 1e5, *CORE)
    assert lg.value < ku / 2  # a gain margin of more than 6 dB on the linear core


def test_the_robustness_experiment_holds_a_tight_travel():
    """A fast, high-gain servo (K 1.5, T 50 ms, tau 2 ms) in a travel of 20 mm: its PI's
    multisine left the travel even after halving three times, and the tune failed. The
    amplitude is now sized from the swing of a short low-amplitude run, and the margins
    read those of the exact sampled loop."""
    K, T, tau = 1.5, 0.05, 0.002
    spec = PlantSpec(model="linear_servo", params={"gain": K, "lag": T, "dead_time": tau},
                     u_range=(-10, 10), travel=(-0.004, 0.016))
    c = Controller.pi(17.4, 0.535)
    runner, setup = open_plant(spec)
    with runner.plant:
        s = Session(runner, setup)
        r = loop_robustness(s, TuningSettings(kp0=9.0), rb.MODES["quick"], "PI", c)
    assert any(run.experiment.step == "robustness (travel)" for run in s.runs)
    assert "sized from the travel" in r.margins.amplitude_why
    exact = exact_margins(c, K, T, tau)
    v = r.margins.values
    assert abs(v.pm_deg - exact["pm_deg"]) < 0.5 and abs(v.gm_db - exact["gm_db"]) < 0.2
    assert within(v.ms, exact["ms"], 0.01)


def test_a_loop_the_travel_cannot_hold_is_not_measured(monkeypatch):
    """Where no excitation keeps the position inside the travel (here 1.2 mm above the
    operating point, and no halving of the probe), the loop's robustness is "not
    measured", with the reason, and the robustness part does not fail for it."""
    import dataclasses

    from pilead_fmi.tuning.margins import robustness
    from pilead_fmi.tuning.results import TuningResult

    K, T, tau = 1.5, 0.05, 0.002
    spec = PlantSpec(model="linear_servo", params={"gain": K, "lag": T, "dead_time": tau},
                     u_range=(-10, 10), travel=(-0.0005, 0.012364))
    monkeypatch.setitem(rb.MODES, "quick", dataclasses.replace(rb.MODES["quick"],
                                                               max_halvings=0))
    st = TuningSettings(kp0=9.0, robustness="quick")
    result = TuningResult(st, pi=Controller.pi(17.4, 0.535))
    result.pi_lead = Controller.pi_lead(17.4, 0.535, 0.0535, 0.1)
    runner, setup = open_plant(spec)
    with runner.plant:
        s = Session(runner, setup)
        result.pi = None  # the PI's 35 % overshoot leaves this travel on its step alone
        robustness(s, st, result)
        with pytest.raises(TravelExceeded):
            loop_robustness(s, st, rb.MODES["quick"], "PI-Lead", result.pi_lead)
    status = result.robustness_status["PI-Lead"]
    assert status["status"] == "not measured" and "travel" in status["reason"]
    assert "PI-Lead" not in result.robustness


@pytest.mark.slow
@pytest.mark.parametrize("Kp", [800.0, 1000.0])
def test_a_sharp_resonance_is_measured_on_a_denser_grid(resonant_servo, Kp):
    """A stiff servo with a motor-side antiresonance / resonance at 300 / 450 rad/s (zeta
    0.03, a peak 6 % wide): the 12 %-spaced grid stepped over it and read the gain margin
    0.9 dB high (Kp 800) or 0.8 dB low (Kp 1000). A second run measures the band around
    the peak on every harmonic 1 % apart; the margins then read the exact sampled loop's
    (python-control's ZOH discretisation)."""
    from groundtruth import resonant_margins

    plant = {"gain": 0.07, "lag": 0.016, "dead_time": 0.002, "wp": 450.0, "zp": 0.03,
             "wz": 300.0, "zz": 0.03}
    c = Controller.pi(Kp, 0.15)
    runner, setup = open_plant(PlantSpec(fmu=str(resonant_servo), **WIRING, params=plant))
    with runner.plant:
        s = Session(runner, setup)
        r = loop_robustness(s, TuningSettings(), rb.MODES["full"], "PI", c)
    exact = resonant_margins(c, plant)
    v = r.margins.values
    assert r.margins.refined and r.margins.refined[0][0] < 450 < r.margins.refined[0][1]
    assert any(run.experiment.step == "robustness (refine)" for run in s.runs)
    assert abs(v.gm_db - exact["gm_db"]) < 0.1  # the bound is 1 dB
    assert within(v.ms, exact["ms"], 0.005)  # the bound is 3 %
    assert abs(v.pm_deg - exact["pm_deg"]) < 0.1


LEADSCREW = (7.2, 0.02, 0.001)
"""tests/vendor/leadscrew_axis.py's linear part: K mm/(V s), T s, tau s (its defaults)."""


def test_tune_on_a_slew_limited_vendor_axis(leadscrew_axis, tmp_path, capsys):
    """A vendor's DC-motor lead-screw axis (pythonfmu): +-24 V declared, a drive that slews
    at 1500 V/s, in mm, resting at 20 mm, a 9 mm step. The P step commands u far beyond the
    supply, and the slew limit holds limit cycles well below the linear ultimate gain.
    The loop gain keeps a wide margin below the linear Ku, step 1's readings near growth 1
    are checked on a smaller step (where the drive leaves the loop linear), and the
    controller recommended is stable with the bounds on the exact linear part."""
    import json

    from groundtruth import margins as exact_margins

    from pilead_fmi.cli import main

    out = tmp_path / "r.json"
    code = main(["tune", "--fmu", str(leadscrew_axis), "--input", "Drive.VoltageCommand",
                 "--output", "Axis.Position", "--true-output", "Axis.PositionTrue",
                 "--x-ref", "29", "--compare-steps", "25,29,33", "--compare-x-ref", "29",
                 "--robustness", "quick", "--log", "off", "--no-plots", "--quiet",
                 "--log-dir", str(tmp_path), "--json", str(out)])
    capsys.readouterr()
    r = json.loads(out.read_text())
    ku, _ = ultimate(Controller.p, 1, 1e4, *LEADSCREW)
    assert r["kp_bar_source"] == "found" and r["Kp_bar"] < ku / 3
    said = "\n".join(r["decisions"])
    assert "is saturated" in said and "half the step" in said
    name = r["recommended"]["controller"]
    assert name is not None and code == 0
    c = Controller.from_params({k: v for k, v in r["controllers"][name].items()
                                if k not in ("equation", "run", "predicted", "robustness")})
    e = exact_margins(c, *LEADSCREW)
    assert e["pm_deg"] >= 30 and e["gm_db"] >= 6 and e["ms"] <= 2.3, (name, e)
    # step 1 reads the linear part's ultimate point (its runs kept inside the slew)
    w_pi, w_gc = ultimate(lambda w: Controller.pi(r["Kp_bar"], 1 / w), 0.5, 2000, *LEADSCREW)
    assert within(r["omega_pi_bar"], w_pi, 0.02) and within(r["omega_gc_bar"], w_gc, 0.02)
