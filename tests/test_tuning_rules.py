"""The procedure's decision rules on hand-made runs: exact answers, no plant, milliseconds.

The whole tunes of test_tuning.py check that the rules lead to the paper's numbers; these
check each rule on its own, where a wrong comparison or a swapped index shows at once. A run
is a real :class:`~pilead_fmi.session.Run` around a real
:class:`~pilead_fmi.analysis.Response`; the rules read the response alone, so the experiment
and the trace are left out.
"""

from __future__ import annotations

import math

import pytest

from pilead_fmi.analysis import AnalysisSettings, Response
from pilead_fmi.session import Run
from pilead_fmi.tuning import TuningSettings
from pilead_fmi.tuning.steps import _aimed, _bracket, _choose_gain, _u_established
from pilead_fmi.tuning.ultimate import _crossing, unstable

ANALYSIS = AnalysisSettings()
SETTINGS = TuningSettings()  # the band [30, 40] %, target 35 %


def run(verdict: str = "decaying", *, growth: float | None = None, omega: float = 20.0,
        overshoot: float = 0.0, settled: bool = True, limit_cycle: bool = False) -> Run:
    """A run read as ``verdict``, with the few numbers the rules look at."""
    response = Response(
        verdict=verdict, reason=None, omega_osc=omega, growth=growth, cycles=6.0,
        needs_longer=False, noise=1e-6, overshoot=overshoot, peak_time=0.1, rise_time=0.03,
        settling_time_2=0.5 if settled else None, settling_time_5=0.3 if settled else None,
        steady_state_error=0.0, iae=1e-3, u_peak=5.0, u_tv=50.0, u_noise=1e-3,
        sat_fraction=0.0, limit_cycle=limit_cycle)
    return Run(experiment=None, trace=None, response=response)


def scan(*points: tuple[float, float], unsettled: tuple[float, ...] = ()) -> list:
    """Step 2's gain scan: (Kp, M) pairs, decaying, settled unless listed."""
    return [(kp, run(overshoot=m, settled=kp not in unsettled)) for kp, m in points]


# -- step 2: the gain where M(Kp) reaches the target (eq. 3.3a) ------------------------------


def test_bracket_interpolates_on_the_rising_segment_that_holds_the_target():
    assert _bracket([(1.0, 20.0), (2.0, 40.0)], 30.0) == 1.5
    assert _bracket([(1.0, 10.0), (2.0, 20.0), (4.0, 40.0)], 30.0) == 3.0
    assert _bracket([(1.0, 20.0), (2.0, 40.0)], 20.0) == 1.0  # at a point: that gain


def test_bracket_finds_nothing_outside_or_on_a_falling_branch():
    assert _bracket([(1.0, 20.0), (2.0, 40.0)], 45.0) is None
    assert _bracket([(1.0, 40.0), (2.0, 20.0)], 30.0) is None  # falling: the low-gain branch
    assert _bracket([(1.0, 30.0), (2.0, 30.0)], 30.0) is None  # flat: no single gain
    assert _bracket([(1.0, 20.0)], 20.0) is None


def test_choose_gain_on_three_runs_interpolates_the_target():
    assert _choose_gain(scan((300, 20.0), (400, 30.0), (500, 40.0)), SETTINGS) == (450.0, None)


def test_choose_gain_takes_the_high_gain_branch_of_a_u_shaped_m():
    # M(Kp) falls through the PI zero, then rises through the plant's phase: the target is
    # met twice, and only the high-gain branch counts.
    kp, note = _choose_gain(scan((200, 45.0), (300, 25.0), (400, 45.0)), SETTINGS)
    assert (kp, note) == (350.0, None)


def test_choose_gain_leaves_out_a_run_that_did_not_settle():
    # Without its 500 (unsettled), M never crosses 35 %: the nearest inside the band is kept
    # with a note, and the note says it lies at the low edge of the branch.
    kp, note = _choose_gain(scan((300, 20.0), (400, 31.0), (500, 40.0), unsettled=(500,)),
                            SETTINGS)
    assert kp == 400
    assert "M never crosses 35 %" in note and "M = 31.0 %" in note and "lowest" in note


def test_choose_gain_warns_where_the_choice_is_the_scans_highest_gain():
    kp, note = _choose_gain(scan((300, 20.0), (400, 30.0), (500, 35.0)), SETTINGS)
    assert kp == 500.0 and "highest gain of the scan" in note


def test_choose_gain_bracketed_from_below_the_band_is_no_edge():
    # Kp_bar's run below the band and one aimed past the target: the crossing lies on the
    # rising branch between them, not at an edge of the scan.
    assert _choose_gain(scan((300, 24.0), (450, 36.0)), SETTINGS) == (437.5, None)
    # From a lowest run inside the band, the branch it lies on is unknown: noted.
    kp, note = _choose_gain(scan((300, 32.0), (400, 36.0)), SETTINGS)
    assert kp == 375.0 and "lowest gain of the scan" in note


def test_the_first_step_up_aims_past_the_target_by_the_slope():
    f = SETTINGS.kp_factor
    # M 24 % rising 40 points per unit of ln Kp reaches 37.5 % (halfway from 35 to 40) at
    # exp(13.5 / 40) = 1.40 times the gain.
    assert _aimed(100.0, 24.0, 40.0, SETTINGS, 0.5) == pytest.approx(100 * math.exp(13.5 / 40))
    assert _aimed(100.0, 24.0, 10.0, SETTINGS, 0.5) == pytest.approx(100 * f ** 3)  # reach
    assert _aimed(100.0, 34.0, 400.0, SETTINGS, 0.5) == pytest.approx(100 * f)  # one step
    assert _aimed(100.0, 36.0, 40.0, SETTINGS) is None  # past the target already
    assert _aimed(100.0, 24.0, 0.0, SETTINGS) is None


def test_choose_gain_finds_nothing_without_a_run_in_the_band():
    assert _choose_gain(scan((300, 10.0), (400, 20.0), (500, 25.0)), SETTINGS) == (None, None)
    assert _choose_gain(scan((300, 35.0), unsettled=(300,)), SETTINGS) == (None, None)


def test_the_scan_down_stops_once_the_choice_is_certain():
    # The target bracketed on the rising branch, and the scan below the band: stop.
    assert _u_established(scan((260, 25.0), (400, 30.0), (500, 40.0)), SETTINGS)
    # Bracketed, but nothing below the band yet: go on down.
    assert not _u_established(scan((400, 31.0), (500, 40.0)), SETTINGS)
    # M past its minimum and risen again by half the band's width: nothing lower to choose.
    assert _u_established(scan((200, 36.0), (300, 30.0), (400, 32.0)), SETTINGS)
    assert not _u_established(scan((400, 31.0)), SETTINGS)


# -- the ultimate point: past it or not, and where the growth crosses 1 ---------------------


@pytest.mark.parametrize("verdict, growth, past", [
    ("diverging", 1.3, True), ("aborted", None, True), ("none", None, False),
    ("decaying", 0.5, False), ("hunting", 1.0, False), ("permanent", 1.01, True),
    ("permanent", 1.0, True), ("permanent", 0.995, False), ("permanent", None, False)])
def test_unstable_by_verdict_and_growth(verdict, growth, past):
    assert unstable(run(verdict, growth=growth), ANALYSIS) is past


def test_a_limit_cycle_is_past_the_point_within_its_tolerance():
    held = run("permanent", growth=0.995, limit_cycle=True)
    assert unstable(held, ANALYSIS)
    assert not unstable(run("permanent", growth=0.985, limit_cycle=True), ANALYSIS)


def test_a_limit_cycle_is_a_linear_loop_where_a_run_further_on_grows():
    held = run("permanent", growth=0.995, limit_cycle=True)
    grows = run("diverging", growth=1.2)
    assert not unstable(held, ANALYSIS, [(30.0, held), (40.0, grows)], 30.0)
    # A run further on that only holds (growth within the tolerance) leaves it a limit cycle,
    # and so does one that grows at a lower value.
    assert unstable(held, ANALYSIS, [(30.0, held), (40.0, run("permanent", growth=1.005))],
                    30.0)
    assert unstable(held, ANALYSIS, [(20.0, grows), (30.0, held)], 30.0)


def test_crossing_interpolates_log_growth_in_log_value():
    # Growth e^-1 at 30, e^+1 at 40: log growth crosses 0 halfway in log value, at
    # sqrt(30 * 40); the frequency is interpolated there the same way.
    runs = [(30.0, run("decaying", growth=math.exp(-1), omega=20.0)),
            (40.0, run("diverging", growth=math.exp(1), omega=30.0))]
    value, omega = _crossing(runs, 30.0, 40.0, ANALYSIS)
    assert value == pytest.approx(math.sqrt(1200.0), rel=1e-12)
    assert omega == pytest.approx(math.sqrt(600.0), rel=1e-12)


def test_crossing_uses_the_nearest_runs_on_either_side():
    runs = [(20.0, run("decaying", growth=0.1, omega=10.0)),
            (30.0, run("decaying", growth=math.exp(-1), omega=20.0)),
            (40.0, run("diverging", growth=math.exp(1), omega=30.0)),
            (50.0, run("diverging", growth=9.0, omega=50.0))]
    assert _crossing(runs, 30.0, 40.0, ANALYSIS)[0] == pytest.approx(math.sqrt(1200.0))


def test_crossing_extrapolates_from_below_and_stays_in_the_bracket():
    # The run past the point was stopped by the envelope (no growth): extrapolated from the
    # two below, growth e^-2 at 20 and e^-1 at 30, it would cross at 45; kept at hi = 40.
    runs = [(20.0, run("decaying", growth=math.exp(-2), omega=20.0)),
            (30.0, run("decaying", growth=math.exp(-1), omega=20.0)),
            (40.0, run("aborted", omega=0.0))]
    value, omega = _crossing(runs, 30.0, 40.0, ANALYSIS)
    assert value == 40.0 and omega == pytest.approx(20.0)


def test_crossing_without_a_pair_is_the_brackets_upper_end():
    # A hunting run (friction) is never read for the growth: nothing to interpolate.
    runs = [(30.0, run("hunting", growth=0.99, omega=5.0)),
            (40.0, run("diverging", growth=2.0, omega=30.0))]
    assert _crossing(runs, 30.0, 40.0, ANALYSIS) == (40.0, 30.0)


def test_crossing_of_a_limit_cycle_is_where_it_began():
    # Past the point the saturated loop holds growth 1: no rise to interpolate towards, the
    # crossing is the bracket's upper end, at that run's frequency.
    runs = [(30.0, run("decaying", growth=1.0 - 1e-9, omega=20.0)),
            (40.0, run("permanent", growth=0.995, omega=22.0, limit_cycle=True))]
    assert _crossing(runs, 30.0, 40.0, ANALYSIS) == (40.0, 22.0)
