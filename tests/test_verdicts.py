"""The verdicts, the Lead guarded and the PI with room (issue 21), on plants the paper's
rules can break, each checked against the exact sampled loop (tests/groundtruth.py):
an unstable controller is never ok, and the recommended one is stable with PM >= 30 deg,
GM >= 6 dB and Ms <= 2.3."""

from __future__ import annotations

import json
import re

import pytest
from groundtruth import SampledPlant, lag_ss, two_mass_ss

from pilead_fmi.cli import _exit_by_verdict, main
from pilead_fmi.control import Controller
from pilead_fmi.errors import NOT_OK
from pilead_fmi.robustness import MarginValues
from pilead_fmi.tuning.verdicts import faults

WIRING = ["--input", "u", "--output", "y", "--log", "off", "--no-plots", "--quiet"]


def tune(fmu, params, args, tmp_path, capsys):
    out = tmp_path / "r.json"
    code = main(["tune", "--fmu", str(fmu), *WIRING, *[a for k, v in params.items()
                                                        for a in ("--param", f"{k}={v}")],
                 *args, "--log-dir", str(tmp_path), "--json", str(out)])
    text = capsys.readouterr()
    return code, json.loads(out.read_text()), text.out, text.err


def controller(params):
    return Controller.from_params({k: v for k, v in params.items()
                                   if k not in ("equation", "run", "predicted", "robustness")})


def check_against_exact(r, plant: SampledPlant):
    """No controller the exact loop calls unstable is ok; the recommended one keeps the
    bounds on the exact loop; a Lead not run was rightly not run."""
    run = {n: controller(p) for n, p in r["controllers"].items()}
    exact = {n: plant.margins(c) for n, c in run.items()}
    for name, v in r["verdicts"].items():
        if name in exact and not exact[name]["stable"]:
            assert v["verdict"] != "ok", (name, v)
    lp = r.get("lead_paper")
    if lp and not lp["run"] and lp["predicted"] and not lp["predicted"]["stable"]:
        assert not plant.margins(controller(lp))["stable"]
    name = r["recommended"]["controller"]
    if name is not None:
        e = exact[name]
        assert e["stable"] and e["pm_deg"] >= 30 and e["ms"] <= 2.3, (name, e)
        assert e["gm_db"] is None or e["gm_db"] >= 6, (name, e)
    return exact


DEAD_TIME = [({"lag": 0.005, "dead_time": 0.015}), ({"lag": 0.004, "dead_time": 0.02})]


@pytest.mark.slow
@pytest.mark.parametrize("params", DEAD_TIME, ids=["T5ms-tau15ms", "T4ms-tau20ms"])
def test_dead_time_over_lag_adapts_the_lead_and_speaks_mm(dead_time_lag, params, tmp_path,
                                                          capsys):
    """The paper's Lead leaves a gain margin near 2 dB on dead time over lag: predicted
    from the PI's loop, it is adapted within eq. (3.6) before it runs, and the adapted one
    keeps the bounds on the exact loop. The axis measures in mm: so does every message."""
    code, r, out, err = tune(dead_time_lag, params,
                             ["--robustness", "quick", "--x-ref", "9", "--compare-steps",
                              "5,10,15", "--compare-x-ref", "10"], tmp_path, capsys)
    plant = SampledPlant(*lag_ss(70.0, params["lag"]), params["dead_time"])
    exact = check_against_exact(r, plant)
    paper = plant.margins(controller(r["lead_paper"]))
    assert paper["gm_db"] < 6  # the case: the paper's Lead leaves too little
    predicted = r["lead_paper"]["predicted"]
    assert abs(predicted["gm_db"] - paper["gm_db"]) < 0.5 and not r["lead_paper"]["run"]
    assert r["lead_guard"]["adapted"] and r["lead_guard"]["run"]
    assert r["recommended"]["controller"] == "PI-Lead" and code == 0, err
    assert r["verdicts"]["PI-Lead"]["verdict"] == "ok"
    assert exact["PI-Lead"]["gm_db"] >= 6
    # The crossover stays no lower than the PI's: the Lead adds phase, not slowness.
    assert r["robustness"]["PI-Lead"]["omega_c"] >= 0.97 * r["robustness"]["PI"]["omega_c"]
    assert "adapted" in out and "Verdicts" in out
    said = "\n".join([out, err, *r["decisions"]])
    assert not re.search(r"\d m\b|\[m\]| m/|V/m\b", said), re.findall(r".{40}\d m\b.{20}", said)
    assert "mm" in said


ABOVE = {"dead_time": 0.002, "w_anti": 450.0, "w_res": 675.0}
"""A resonance about 10x above the PI's crossover (zeta 0.03): the paper's Lead raises it
tenfold and destabilises the loop; the PI keeps the bounds."""
NEAR = {"dead_time": 0.002, "w_anti": 140.0, "w_res": 210.0, "zeta_anti": 0.08,
        "zeta_res": 0.08}
"""A resonance about 3x above the PI's crossover (zeta 0.08): the PI of step 2 has no room."""


def two_mass_plant(params):
    p = {"gain": 0.15, "lag": 0.01, "w_anti": 300.0, "zeta_anti": 0.03, "w_res": 450.0,
         "zeta_res": 0.03, "dead_time": 0.0005, **params}
    return SampledPlant(*two_mass_ss(p["gain"], p["lag"], p["w_anti"], p["zeta_anti"],
                                     p["w_res"], p["zeta_res"]), p["dead_time"])


@pytest.mark.slow
def test_a_lead_that_destabilises_a_resonance_is_not_run(two_mass, tmp_path, capsys):
    code, r, out, err = tune(two_mass, ABOVE, [], tmp_path, capsys)
    plant = two_mass_plant(ABOVE)
    check_against_exact(r, plant)
    assert not plant.margins(controller(r["lead_paper"]))["stable"]
    assert r["lead_paper"]["predicted"]["stable"] is False and not r["lead_paper"]["run"]
    assert "PI-Lead" not in r["controllers"]
    assert all(e["controller"] != "PI-Lead" for e in r["evaluation"])
    assert r["verdicts"]["PI-Lead"]["verdict"] == "unstable"
    assert r["recommended"]["controller"] == "PI" and code == 0, err
    assert "not run on the axis" in out


@pytest.mark.slow
def test_without_robustness_the_unstable_lead_is_named_and_its_runs_show_no_metric(
        two_mass, tmp_path, capsys):
    """--robustness off: the Lead is not guarded, runs, and every run of it shows the
    loop unstable: its verdict says so, and the table gives those runs no M."""
    code, r, out, err = tune(two_mass, ABOVE, ["--robustness", "off"], tmp_path, capsys)
    plant = two_mass_plant(ABOVE)
    check_against_exact(r, plant)
    assert not plant.margins(controller(r["controllers"]["PI-Lead"]))["stable"]
    assert r["verdicts"]["PI-Lead"]["verdict"] == "unstable"
    assert "destabilises this plant" in r["verdicts"]["PI-Lead"]["why"]
    assert r["recommended"]["controller"] == "PI" and code == 0, err
    rows = [ln for ln in out.splitlines() if ln.strip().startswith("PI-Lead")]
    unstable = [e for e in r["evaluation"] if e["controller"] == "PI-Lead"
                and e["verdict"] in ("aborted", "diverging", "permanent")]
    assert unstable
    for e in unstable:
        row = next(ln for ln in rows if f" {e['x_ref']:.4g} " in ln and e["verdict"] in ln)
        assert f"{e['metrics']['overshoot']:.4g}" not in row


@pytest.mark.slow
def test_a_pi_without_room_gets_a_lower_gain(two_mass, tmp_path, capsys):
    code, r, out, err = tune(two_mass, NEAR, [], tmp_path, capsys)
    plant = two_mass_plant(NEAR)
    paper = plant.margins(controller(r["pi_paper"]))
    assert paper["ms"] > 2.3 or paper["gm_db"] < 6  # the PI of step 2, exactly
    assert r["room"]["Kp"] < r["room"]["Kp_paper"] == r["pi_paper"]["Kp"]
    assert r["controllers"]["PI"]["Kp"] == r["room"]["Kp"]
    assert "robustness" in r["pi_paper"] and "PI with room" in out
    check_against_exact(r, plant)
    assert code == (0 if r["verdicts"][r["recommended"]["controller"]]["verdict"] == "ok"
                    else NOT_OK)


def test_the_exit_code_follows_the_recommended_verdict():
    ok = {"verdicts": {"PI": {"verdict": "ok", "why": ""},
                       "PID": {"verdict": "unstable", "why": ""}},
          "recommended": {"controller": "PI", "why": "the PI is ok"}}
    assert _exit_by_verdict("tune", ok) == 0
    fragile = {**ok, "verdicts": {"PI": {"verdict": "fragile", "why": ""}}}
    assert _exit_by_verdict("tune", fragile) == NOT_OK
    assert _exit_by_verdict("tune", {**ok, "recommended": {"controller": None, "why": ""}}) \
        == NOT_OK
    assert _exit_by_verdict("zn", {"verdicts": {"PID": {"verdict": "unstable"}}}) == 0


def test_faults_name_each_bound():
    v = MarginValues(pm_deg=25.0, gm_db=4.0, ms=2.5, delay_margin=5e-5, omega_c=80.0,
                     omega_180=300.0, omega_ms=120.0, crossovers=((80.0, 25.0),))
    said = faults(v, 1e-4)
    assert [s.split()[0] for s in said] == ["phase", "gain", "Ms", "delay"]
    assert faults(MarginValues(45.0, 9.0, 1.6, 0.01, 30.0, 200.0, 40.0, ()), 1e-4) == []



@pytest.mark.slow
def test_a_press_past_the_drive_is_named_as_the_press(tmp_path, capsys):
    """A press that pushes the axis into its end stop says so, not that the controller
    destabilises the plant: its steps stayed stable, and the force may be past what the
    drive holds (the built-in actuator, 1e5 N)."""
    out = tmp_path / "r.json"
    code = main(["tune", "--disturbance-force", "-1e5", "--log", "off", "--no-plots",
                 "--quiet", "--robustness", "off", "--log-dir", str(tmp_path), "--json",
                 str(out)])
    r = json.loads(out.read_text())
    capsys.readouterr()
    for name in ("PI", "PI-Lead"):
        v = r["verdicts"][name]
        assert v["verdict"] == "unstable", v
        assert v["why"].startswith("it does not hold the press: 1 of its runs did not stay")
        assert "hit an end stop" in v["why"] and "under the press of -1e+05 N" in v["why"]
        runs = [e for e in r["evaluation"] if e["controller"] == name]
        assert [e["verdict"] for e in runs if e["disturbance"]] == ["aborted"]
        assert all(e["verdict"] != "aborted" for e in runs if not e["disturbance"])
    assert r["recommended"]["controller"] != "PI-Lead" and code == (
        0 if r["recommended"]["controller"] else NOT_OK)
