"""The figures, drawn from real sessions on the built-in actuator (no pyplot state)."""

from __future__ import annotations

import math

import pytest

from pilead_fmi import api, figures
from pilead_fmi.tuning import TuningSettings


def _step2(tmp_path_factory, **settings):
    folder = tmp_path_factory.mktemp("fig7")
    out = api.run_session(command="pilead", settings=TuningSettings(robustness="off", **settings),
                          log="off", log_dir=folder, plots=False, progress=False, html=False)
    return out.tuning


@pytest.fixture(scope="module")
def auto(tmp_path_factory):
    """Step 2 as `tune` runs it: the scan down stops once the choice is certain."""
    return _step2(tmp_path_factory)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """Step 2 scanning down as far as Kp_bar / 2: past M's minimum, into the low-gain branch."""
    return _step2(tmp_path_factory, kp_scan="full", kp_range=(0.5, 2.0))


def _lines(fig):
    ax = fig.axes[0]
    return {line.get_label(): line for line in ax.get_lines()}


def test_m_branches_split_at_the_minimum(full, auto):
    low, high = figures.m_branches(full.gain.points)
    assert len(low) >= 2 and len(high) >= 2 and low[-1] == high[0]
    ms = [m for _, m in low + high[1:]]
    assert min(ms) == high[0][1]
    assert all(a[0] < b[0] for a, b in zip(low + high[1:], (low + high[1:])[1:], strict=False))
    assert low[0][1] > low[-1][1]  # M rises again towards low gains
    low, high = figures.m_branches(auto.gain.points)
    assert len(low) == 1 and low[0] == high[0]  # the scan down stopped before the minimum


def test_fig7_draws_both_branches_and_where_m_crosses_the_target(full):
    st, gain = full.settings, full.gain
    lines = _lines(figures.fig7(full, {"input": "V", "output": "m"}))
    low = lines["M(Kp), low-gain branch"]
    high = lines["M(Kp), high-gain branch (chosen on)"]
    assert len(low.get_xdata()) >= 2 and len(high.get_xdata()) >= 2
    target = f"target M = {st.overshoot_target:g} %"
    assert set(lines[target].get_ydata()) == {st.overshoot_target}
    (cross,) = [line for name, line in lines.items() if name.startswith("M crosses")]
    kp, m = cross.get_xdata()[0], cross.get_ydata()[0]
    assert m == st.overshoot_target
    # on the high-gain branch, between the two runs that bracket the target
    xs, ys = list(high.get_xdata()), list(high.get_ydata())
    i = next(j for j in range(len(xs) - 1) if ys[j] <= m <= ys[j + 1])
    assert xs[i] <= kp <= xs[i + 1]
    assert math.isclose(kp, gain.Kp, rel_tol=0.05)


def test_fig7_of_tune_says_where_the_low_gain_branch_was_not_scanned(auto):
    fig = figures.fig7(auto, {"input": "V", "output": "m"})
    lines = _lines(fig)
    assert "M(Kp), low-gain branch" not in lines
    assert any(name.startswith("M crosses") for name in lines)
    (note,) = [t.get_text() for t in fig.axes[0].texts]
    assert "low-gain branch" in note and "--kp-scan full" in note
