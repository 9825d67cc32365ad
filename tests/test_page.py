"""report.html: the session's page, written by every session and by ``pilead-fmi report``,
opened in a real headless Chromium (the distribution's package: .ci/run installs it)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from pilead_fmi import api, cli, figures, page, page_plots
from pilead_fmi.figures import FIGURES
from pilead_fmi.paper import REPORTED
from pilead_fmi.tuning import TuningSettings


@pytest.fixture(scope="module")
def session(tmp_path_factory, actuator):
    """A default tune of the built-in actuator with its figures and a full log (quick
    margins)."""
    folder = tmp_path_factory.mktemp("page")
    out = api.tune(settings=TuningSettings(robustness="quick"), log="full", log_dir=folder,
                   session_id="s", progress=False)
    return out


EMBEDDED = re.compile(r'<figure><img alt="[^"]*" src="data:image/png;base64,')
"""A figure embedded in the page (plotly.js holds data URIs of its own)."""


def chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if not found:
        pytest.skip("no chromium on this machine: .ci/run installs the distribution's "
                    "package (apt-get install chromium); it could not here")
    return found


def dom(path: Path, tmp_path: Path) -> str:
    """The page's DOM after its scripts ran, as a headless Chromium with a fresh profile
    and no network services left it."""
    done = subprocess.run(
        [chromium(), "--headless", "--no-sandbox", "--disable-gpu",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
         "--virtual-time-budget=20000", "--dump-dom", path.absolute().as_uri()],
        capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_every_session_writes_a_self_contained_report(session):
    path = session.folder / "report.html"
    assert path in session.files
    text = path.read_text()
    # nothing loaded from elsewhere: no external script, style sheet or image
    assert not re.search(r"<(script|img|link)[^>]+(src|href)=[\"']?(https?:)?//", text)
    assert not re.search(r"<link\b", text)
    pngs = sorted(p.name for p in session.folder.glob("*.png"))
    # every figure the session drew (fig12 only with --baselines)
    assert pngs and set(pngs) <= {name for name, _, _ in FIGURES} and len(pngs) >= 6
    assert len(EMBEDDED.findall(text)) == len(pngs)
    for name in pngs:
        assert f"<figcaption>{name}</figcaption>" in text
    # the paper's table, the decisions, the plant and its wiring
    for _, label, _, _ in REPORTED:
        assert page.esc(label) in text
    for note in session.result["decisions"]:
        assert page.esc(note) in text
    assert "<td>input</td><td>u</td>" in text and "<td>output</td><td>x_meas</td>" in text
    assert session.result["plant"]["sha256"] in text


def test_the_report_loads_in_chromium_with_its_plots_and_tables(session, tmp_path):
    got = dom(session.folder / "report.html", tmp_path)
    errors = re.search(r'<pre id="js-errors"[^>]*>(.*?)</pre>', got, re.S)
    assert errors is not None and errors.group(1).strip() == "", errors.group(1)
    plots = int(re.search(r'data-plots="(\d+)"', got).group(1))
    # the step responses, the disturbance, M(Kp) and the measured L and S, each drawn
    assert plots == 4
    assert got.count('class="main-svg"') >= plots
    assert len(re.findall(r'<div class="plot[^"]*" id="plot\d+"', got)) == plots
    assert "Table 1: step 1" in got and "Fig. 7: step 2" in got
    assert got.count("<table") >= 8
    # plotly drew the markers: those of M(Kp) and of the measured L at least
    points = len(session.result["kp_scan"]) + sum(
        len(m["points"]) for m in session.result["robustness"].values())
    assert got.count('class="point"') >= points
    # M(Kp) as Fig. 7: its high-gain branch, the band, the target, the crossing, the chosen Kp
    legend = set(re.findall(r'class="legendtext"[^>]*>([^<]*)<', got))
    st = session.result["settings"]
    lo, hi = st["overshoot_band"]
    for name in ("M(Kp), high-gain branch (chosen on)", f"M band [{lo:g}, {hi:g}] %",
                 f"target M = {st['overshoot_target']:g} %"):
        assert page.esc(name) in legend, (name, legend)
    for head in ("M crosses ", f"chosen Kp = {session.result['Kp']:.4g}: measured M = "):
        assert any(n.startswith(head) for n in legend), (head, legend)


def test_without_plotly_the_figures_are_the_page(session):
    text = page.session_page(session.result, session.folder, [], None, js=None)
    assert "<script src" not in text and "Plotly.newPlot" not in text
    assert "pilead-fmi[report]" in text
    assert len(EMBEDDED.findall(text)) == len(list(session.folder.glob("*.png")))


def test_verdicts_and_the_recommendation_are_shown_where_the_result_has_them(session):
    data = dict(session.result,
                verdicts={"PI": {"verdict": "ok", "why": "settled, pm 41 deg"},
                          "PI-Lead": {"verdict": "fragile", "why": "gm < 6 dB"}},
                recommended="PI", recommended_why="the PI-Lead's gain margin is small")
    text = page.session_page(data, None)
    assert "Recommended: <b>PI</b>" in text and "gain margin is small" in text
    assert '<span class="v-fragile">fragile</span>' in text
    none = page.session_page(dict(session.result, recommended=None, verdicts={}), None)
    assert "No controller is recommended" in none


def test_report_command_for_a_folder_a_result_and_a_log(session, tmp_path, capsys):
    folder = session.folder
    for source, target in ((folder, tmp_path / "a.html"),
                           (folder / "result.json", tmp_path / "b.html"),
                           (folder / "session.mcap", tmp_path / "c.html")):
        assert cli.main(["report", str(source), "-o", str(target)]) == 0
        assert capsys.readouterr().out.strip() == str(target)
        text = target.read_text()
        assert "Table 1: step 1" in text and "Plotly.newPlot" in text
    # the log gives the traces: the step plot of a folder holds each evaluation run
    specs = json.loads(re.search(r"var specs=(.*?);specs.forEach", (tmp_path / "a.html")
                                 .read_text(), re.S).group(1))
    steps = [s for s in specs[0]["data"]
             if s.get("legendgroup") and s.get("showlegend") is not False]
    assert len(steps) == sum(not e["disturbance"] for e in session.result["evaluation"])


def test_report_command_refuses_what_is_not_a_session(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not found" in err[0]
    (tmp_path / "result.json").write_text("[1, 2]")
    assert cli.main(["report", str(tmp_path)]) == 2
    assert "not a pilead-fmi result JSON" in capsys.readouterr().err


@pytest.fixture(scope="module")
def full_scan(tmp_path_factory, actuator):
    """Step 2 scanning down past M's minimum (both branches of M(Kp)), no margins, no log."""
    out = api.run_session(command="pilead", log="off", plots=False, progress=False,
                          html=False, log_dir=tmp_path_factory.mktemp("full"),
                          settings=TuningSettings(robustness="off", kp_scan="full",
                                                  kp_range=(0.5, 2.0)))
    return out


def _m_plot(data):
    (spec,) = [p for p in page_plots.plots(data, []) if "Fig. 7" in p["layout"]["title"]["text"]]
    return {s["name"]: s for s in spec["data"]}, spec["layout"]


def _xy(trace):
    return list(zip(trace["x"], trace["y"], strict=True))


def test_the_interactive_m_of_kp_is_fig7(full_scan):
    data, gain = full_scan.result, full_scan.tuning.gain
    traces, layout = _m_plot(data)
    ax = figures.fig7(full_scan.tuning, {"input": "V", "output": "m"}).axes[0]
    fig = {line.get_label(): line for line in ax.get_lines()}
    low, high = figures.m_branches(gain.points)
    # the same two branches as Fig. 7, each point hovering its Kp and M
    assert _xy(traces["M(Kp), low-gain branch"]) == low and len(low) >= 2
    assert _xy(traces["M(Kp), high-gain branch (chosen on)"]) == high and len(high) >= 2
    for name in ("M(Kp), low-gain branch", "M(Kp), high-gain branch (chosen on)"):
        assert "Kp %{x" in traces[name]["hovertemplate"]
        assert "M %{y" in traces[name]["hovertemplate"]
        assert all(t.startswith("experiment ") for t in traces[name]["text"])
    st = full_scan.tuning.settings
    band = traces[f"M band [{st.overshoot_band[0]:g}, {st.overshoot_band[1]:g}] %"]
    assert set(band["y"]) == set(st.overshoot_band) and band["fill"] == "toself"
    assert set(traces[f"target M = {st.overshoot_target:g} %"]["y"]) == {st.overshoot_target}
    # the crossing and the chosen Kp's measured M: where Fig. 7 marks them
    (cross,) = [n for n in traces if n.startswith("M crosses")]
    assert cross in fig
    assert traces[cross]["x"] == pytest.approx(list(fig[cross].get_xdata()))
    (chosen,) = [n for n in traces if n.startswith("chosen Kp")]
    assert chosen in fig and _xy(traces[chosen]) == [(gain.Kp, gain.M)]
    assert layout["xaxis"].get("type", "linear") == ax.get_xscale()
    assert "did not settle (left out)" not in traces  # every run of this scan settled


def test_m_of_kp_marks_the_runs_step_2_left_out(full_scan):
    data = full_scan.result
    scan = sorted(data["kp_scan"], key=lambda r: r["Kp"])
    out = scan[len(scan) // 2]
    # a run step 2 did not read (as a limit cycle within the 5 % band would be); and an older
    # result without `used`, whose run did not settle
    newer = [dict(r, used=r is not out) for r in scan]
    older = [{k: v for k, v in dict(r, settled=r is not out).items() if k != "used"}
             for r in scan]
    for rows in (newer, older):
        traces, _ = _m_plot(dict(data, kp_scan=rows))
        assert _xy(traces["did not settle (left out)"]) == [(out["Kp"], out["M"])]
        drawn = _xy(traces["M(Kp), high-gain branch (chosen on)"]) + _xy(
            traces.get("M(Kp), low-gain branch", {"x": [], "y": []}))
        assert (out["Kp"], out["M"]) not in drawn
        assert len(set(drawn)) == len(scan) - 1
