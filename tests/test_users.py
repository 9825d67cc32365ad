"""What users see besides the report: the figures' files and faults, the terminal's lines,
the notebook's display, tune's config file and flags, inspect, the published schema."""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import pytest

from pilead_fmi import api, cli, figures, schema
from pilead_fmi.batch import executors, matrix
from pilead_fmi.errors import InputError
from pilead_fmi.progress import TerminalProgress
from pilead_fmi.text import plus_minus, text_report
from pilead_fmi.tuning import TuningSettings
from pilead_fmi.tuning.settings import follow_axis

DOCS = Path(__file__).resolve().parent.parent / "docs"


@pytest.fixture(scope="module")
def zn_session(tmp_path_factory, actuator):
    """`zn` alone on the built-in actuator, with its figures and quick margins."""
    folder = tmp_path_factory.mktemp("zn")
    return api.zn(settings=TuningSettings(robustness="quick"), log="off", log_dir=folder,
                  session_id="z", progress=False, figures="png,svg,pdf", dpi=60)


# -- figures ---------------------------------------------------------------------------------


def test_figures_in_every_format_asked_for(zn_session):
    files = {f.name for f in zn_session.files}
    for stem in ("fig10_pid", "fig11_margins"):
        assert {f"{stem}.png", f"{stem}.svg", f"{stem}.pdf"} <= files
    folder = zn_session.folder
    assert (folder / "fig10_pid.svg").read_text().lstrip().startswith("<?xml")
    assert (folder / "fig10_pid.pdf").read_bytes()[:5] == b"%PDF-"
    png = (folder / "fig10_pid.png").read_bytes()
    width = int.from_bytes(png[16:20], "big")
    assert width == 8 * 60  # 8 in at --dpi 60


@pytest.mark.parametrize("formats,dpi,field", [("gif", 110, "figures"), ("", 110, "figures"),
                                               ("png", 0, "dpi"), ("svg", True, "dpi")])
def test_figure_options_are_checked(formats, dpi, field):
    with pytest.raises(InputError) as e:
        figures.check_formats(formats, dpi)
    assert e.value.field == field


@pytest.mark.parametrize("argv,field", [(["--figures", "abc"], "--figures"),
                                        (["--dpi", "nan"], "--dpi"),
                                        (["--config", ""], "--config")])
def test_a_bad_output_option_is_refused_though_plots_are_off(argv, field, tmp_path, capsys):
    """Refused before any experiment: a typo in --figures is a typo with --no-plots too."""
    code = cli.main(["tune", *argv, "--no-plots", "--log-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and f"error: {field}:" in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())  # no session was started


def test_zn_alone_draws_the_pid_alone_with_the_drives_range(zn_session):
    setup = zn_session.session.setup
    figs = figures.figures(zn_session.tuning, {**setup.units, "u_range": setup.u_range})
    ax, axu = figs["fig10_pid.png"].axes
    assert ax.get_title() == "Fig. 10: the ZN-PID's step response"
    assert [line.get_label() for line in ax.get_lines()] == ["PID", "x_ref"]
    drawn = [line.get_ydata()[0] for line in axu.get_lines() if line.get_linestyle() == ":"]
    assert sorted(drawn) == list(setup.u_range)
    lo, hi = axu.get_ylim()
    assert lo < setup.u_range[0] and hi > setup.u_range[1]  # the range shows whole
    # the time axis ends with the dynamics, not with the run
    run = zn_session.tuning.evaluation[0][1]
    assert ax.get_xlim()[1] <= run.trace.t[-1]  # a decided run ends with them
    # Fig. 11 has |S| under the Bode plot, its legend outside the axes
    margins = figs["fig11_margins.png"]
    assert any(a.get_ylabel().startswith("|S| [dB]") for a in margins.axes)
    assert margins.legends and not any(a.get_legend() for a in margins.axes)


# -- the terminal ----------------------------------------------------------------------------


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_live_line_and_the_notes_fit_the_terminal(zn_session, monkeypatch):
    monkeypatch.setenv("COLUMNS", "60")
    out = Tty()
    prog = TerminalProgress(out)
    runs = zn_session.session.runs
    for run in runs[:3]:
        prog.started(run.index, run.experiment)
        prog.finished(run)
    long = max(zn_session.result["decisions"], key=len)
    assert len(long) > 60
    prog.note(long, logging.WARNING)
    prog.close()
    pieces = [p for line in out.getvalue().split("\n") for p in line.split("\r")]
    assert pieces and max(len(p) for p in pieces) <= 59
    assert "note(s) shortened" in out.getvalue()
    # off a terminal every note is whole
    plain = io.StringIO()
    TerminalProgress(plain).note(long, logging.WARNING)
    assert plain.getvalue() == f"! {long}\n"


def test_batch_says_each_scenario_off_a_terminal():
    out = io.StringIO()
    p = executors.BatchProgress(2, 1, stream=out)
    p.started(matrix.ScenarioSpec(id="m=0.35", index=0, procedure="zn"))
    p.finished({"id": "m=0.35", "status": "fail", "reason": "Kp < 450: Kp = 470",
                "verdicts": {"PI": "ok"}})
    p.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and "started m=0.35" in lines[0]
    assert "fail m=0.35 (PI ok): Kp < 450: Kp = 470 [1/2 done]" in lines[1]


def test_uncertainties_say_what_they_reach():
    assert plus_minus(38.8, 0.0014) == "38.8"  # below the shown digit: noise only
    assert plus_minus(2.004, 0.048) == "2.004 +- 0.048"  # one decimal for both
    assert plus_minus(41.37, 1.28) == "41.4 +- 1.3"
    assert plus_minus(None, 1.0) == "-"


def test_table_1_shows_no_oscillation_as_a_dash_and_controllers_are_named(zn_session):
    data = dict(zn_session.result)
    data["ti_search"] = [{"omega_pi": 10.0, "omega_osc": 0.0, "verdict": "none",
                          "growth": None},
                         {"omega_pi": 40.0, "omega_osc": 21.0, "verdict": "permanent",
                          "growth": 1.0}]
    data.update(omega_pi_bar=40.0, omega_gc_bar=21.0, Ti=0.31)
    text = text_report(data)
    rows = text.split("Table 1")[1].splitlines()[3:5]
    assert rows[0].split()[:3] == ["10", "-", "none"]
    assert rows[1].split()[:3] == ["40", "21", "permanent"]
    assert "  PID: C_PID(s) = " in text


def test_a_notebook_says_each_note_once(tmp_path, capsys, actuator):
    out = api.zn(settings=TuningSettings(robustness="off"), log="off", log_dir=tmp_path,
                 plots=False, html=False)
    err = capsys.readouterr().err
    notes = [m for level, m in out.session.notes if level >= logging.WARNING]
    for m in out.session.notes:
        assert err.count(m[1]) == 1, m
    assert all(f"! {m}" in err for m in notes)


# -- the notebook ----------------------------------------------------------------------------


def test_a_session_displays_in_a_notebook(zn_session):
    short = repr(zn_session)
    assert len(short) < 200 and "SessionOutput" in short and "experiments" in short
    assert len(repr(zn_session.tuning)) < 200 and "Ku " in repr(zn_session.tuning)
    page = zn_session._repr_html_()
    assert "Ku" in page and page.count('<figure><img alt="') == 2
    assert "<script" not in page


# -- settings --------------------------------------------------------------------------------


def test_tune_takes_the_settings_users_reach_for():
    args = cli.build_parser().parse_args(
        ["tune", "--alpha", "0.2", "--overshoot-band", "25,45", "--overshoot-target", "33",
         "--lead-decades", "1.2", "--pid-filter-hz", "500"])
    st = cli._tuning_settings(args)
    assert (st.alpha, st.overshoot_band, st.overshoot_target, st.lead_decades,
            st.pid_filter_hz) == (0.2, (25.0, 45.0), 33.0, 1.2, 500.0)


def test_a_config_file_is_a_matrix_scenario(tmp_path, capsys, actuator):
    cfg = tmp_path / "axis.toml"
    cfg.write_text('[scenario]\nfmu = "vcm_actuator"\nparams.m = 0.6\nseed = 3\n\n'
                   '[scenario.settings]\nrobustness = "off"\nalpha = 0.2\n')
    code = cli.main(["zn", "--config", str(cfg), "--log", "off", "--no-plots", "-q",
                     "--no-report", "--log-dir", str(tmp_path), "--json", "-",
                     "--pid-filter-hz", "800"])
    out = capsys.readouterr().out
    assert code == 0
    data = json.loads(out)
    assert data["plant"]["start_values"] == {"m": 0.6}
    assert data["settings"]["seed"] == 3 and data["settings"]["alpha"] == 0.2
    assert data["settings"]["pid_filter_hz"] == 800.0  # the command line overrides


def test_a_mistake_in_a_config_file_is_named_with_its_line(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[scenario]\nfmu = "vcm_actuator"\n\n[scenario.settings]\nalpah = 0.2\n')
    assert cli.main(["tune", "--config", str(cfg)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "bad.toml:5:" in line and "did you mean 'alpha'" in line
    cfg.write_text('[scenario]\nfmu = "vcm_actuator"\n\n[matrix]\nseed = [1, 2]\n')
    assert cli.main(["tune", "--config", str(cfg)]) == 2
    assert "expands to 2 scenarios" in capsys.readouterr().err


def test_the_comparison_follows_the_tuning_step():
    paper = follow_axis(TuningSettings(), 0.0)
    assert paper.compare_steps == TuningSettings().compare_steps == (0.005, 0.01, 0.015)
    assert paper.compare_x_ref == TuningSettings().compare_x_ref
    rad = follow_axis(TuningSettings(x_ref=1.5), 1.0)  # a 0.5 rad step from 1 rad
    assert rad.compare_steps == (1.278, 1.556, 1.833)  # three digits of the step
    assert rad.compare_x_ref == 1.556


# -- inspect and the schema ------------------------------------------------------------------


def test_inspect_a_built_in_plant_by_name_with_descriptions(capsys, actuator):
    assert cli.main(["inspect", "vcm_actuator"]) == 0
    out = capsys.readouterr().out
    assert "description" in out and "Commanded coil voltage" in out
    assert cli.main(["inspect", "vcm_actuator", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    u = next(v for v in data["variables"] if v["name"] == "u")
    assert u["description"] == "Commanded coil voltage"


def test_the_published_schema_is_the_codes(zn_session):
    jsonschema = pytest.importorskip("jsonschema")
    published = json.loads((DOCS / "result.schema.json").read_text())
    assert published == schema.json_schema(), "regenerate: python -m pilead_fmi.schema"
    v = jsonschema.Draft202012Validator(published)
    assert not list(v.iter_errors(zn_session.result))
    broken = dict(zn_session.result, zn=dict(zn_session.result["zn"], Ku="high"))
    assert [list(e.path) for e in v.iter_errors(broken)] == [["zn", "Ku"]]
