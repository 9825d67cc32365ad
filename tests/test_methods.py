"""The bench of tuning methods beside the paper's (pilead_fmi.tuning.methods, .baselines):
the rules against their closed forms and published properties, the identified models on
linear servos, and every baseline's measured margins against the exact sampled loop."""

from __future__ import annotations

import cmath
import json
import math

import groundtruth as gt
import numpy as np
import pytest
from scipy.optimize import brentq

from pilead_fmi import api
from pilead_fmi.control import Controller
from pilead_fmi.errors import InputError
from pilead_fmi.tuning import TuningSettings
from pilead_fmi.tuning import baselines as rules

TOLERANCE = {"pm_deg": 2.0, "gm_db": 0.5}  # the robustness tests' (test_robustness.py)
RELATIVE = {"ms": 0.03}


def ipd_margins(Kp: float, Ti: float, kv: float, theta: float) -> tuple[float, float, float]:
    """PM (deg), GM (abs) and Ms of the PI on kv exp(-theta s) / s, continuous and exact."""
    def L(w: float) -> complex:
        s = 1j * w
        return Kp * (1 + 1 / (Ti * s)) * kv * cmath.exp(-theta * s) / s

    def phase(w: float) -> float:  # unwrapped: -90 (integrator) - atan(1/(w Ti)) - w theta
        return -math.pi / 2 - math.atan(1 / (w * Ti)) - w * theta

    wc = brentq(lambda w: abs(L(w)) - 1, 1e-3 / theta, 10 / theta)
    pm = 180 + math.degrees(phase(wc))
    w180 = brentq(lambda w: phase(w) + math.pi, 1e-3 / theta, 10 / theta)
    w = np.logspace(math.log10(0.01 / theta), math.log10(10 / theta), 20000)
    ms = max(abs(1 / (1 + L(x))) for x in w)
    return pm, 1 / abs(L(w180)), ms


def test_simc_and_amigo_on_their_model():
    """SIMC with tau_c = theta on kv exp(-theta s) / s: Kc = 1 / (2 kv theta), tau_I = 8
    theta, PM 46.9 deg, GM 2.96, Ms 1.70 (Skogestad 2003, Table 4); AMIGO: K = 0.35 / (kv
    theta), Ti = 13.4 theta, designed for Ms 1.4 (Astrom and Hagglund 2004)."""
    kv, theta = 0.8, 0.02
    Kp, Ti = rules.simc_pi(kv, theta)
    assert (Kp, Ti) == pytest.approx((1 / (2 * kv * theta), 8 * theta))
    pm, gm, ms = ipd_margins(Kp, Ti, kv, theta)
    assert pm == pytest.approx(46.9, abs=0.2)
    assert gm == pytest.approx(2.96, abs=0.02)
    assert ms == pytest.approx(1.70, abs=0.01)
    Kp, Ti = rules.amigo_pi(kv, theta)
    assert (Kp, Ti) == pytest.approx((0.35 / (kv * theta), 13.4 * theta))
    assert ipd_margins(Kp, Ti, kv, theta)[2] == pytest.approx(1.4, abs=0.06)


@pytest.mark.parametrize("pm_deg", [30.0, 45.0, 60.0])
def test_relay_pm_gives_its_margin_on_the_model(pm_deg):
    kv, theta = 3.0, 0.015
    Kp, Ti = rules.relay_pm_pi(kv, theta, pm_deg)
    assert ipd_margins(Kp, Ti, kv, theta)[0] == pytest.approx(pm_deg, abs=1e-6)
    with pytest.raises(ValueError, match="cannot give"):
        rules.relay_pm_pi(kv, theta, 80.0)


def test_the_relay_point_is_on_the_ipd_model():
    """The model through the relay's point passes through it: kv exp(-j w theta) / (j w)
    = -exp(j phi) / Ku."""
    Ku, w, phi = 1200.0, 62.0, math.radians(3.0)
    kv, theta = rules.ipd_from_relay(Ku, w, phi)
    G = kv * cmath.exp(-1j * w * theta) / (1j * w)
    assert pytest.approx(-cmath.exp(1j * phi) / Ku, rel=1e-12) == G
    zn, tl = rules.zn_pid(Ku, 0.1), rules.tyreus_luyben_pi(Ku, 0.1)
    assert zn == pytest.approx((720.0, 0.05, 0.0125)) and tl == pytest.approx((375.0, 0.22))


@pytest.mark.parametrize("K,T,tau", [(0.07, 0.016, 0.012), (0.1, 0.002, 0.02)])
@pytest.mark.parametrize("target", [8.0, 60.0])
def test_pi_at_phase_margin_on_the_exact_response(K, T, tau, target):
    """On the sampled servo's exact response at MATLAB's five sines, the PI has the target
    60 deg at its crossover (up to the interpolation between the sines), at the target
    bandwidth where a PI can reach it, lower where it cannot."""
    w = target * np.array([0.1, 1 / 3, 1.0, 3.0, 10.0])
    G = gt.loop_response(Controller.p(1.0), K, T, tau, w)
    Kp, Ti, wc, pm_given = rules.pi_at_phase_margin(w, G, 60.0, target)
    assert pm_given == pytest.approx(60.0)
    c = Controller.pi(Kp, Ti)
    wc_exact, pm = gt.gain_crossover(c, K, T, tau)
    assert pm == pytest.approx(60.0, abs=3.0)
    assert wc_exact == pytest.approx(wc, rel=0.1)
    assert wc <= target * (1 + 1e-9)
    assert Ti * wc <= 5.0 + 1e-9


def test_pi_at_phase_margin_out_of_reach():
    """A plant lagging 118 deg at the lowest sine (friction): no point gives 60 deg, and the
    PI takes the most it can, at the point of the highest phase with its least lag."""
    w = np.array([2.0, 6.5, 21.7, 69.0])
    G = np.array([0.025, 0.009, 0.0027, 0.00065]) * np.exp(1j * np.radians(
        [-117.8, -111.2, -125.8, -185.0]))
    Kp, Ti, wc, pm = rules.pi_at_phase_margin(w, G, 60.0, 21.7)
    assert wc == pytest.approx(6.5) and Ti * wc == pytest.approx(5.0)
    assert pm == pytest.approx(180 - 111.2 - rules.PI_MIN_LAG_DEG)
    L = Controller.pi(Kp, Ti).transfer_function()(1j * wc) * G[1]
    assert abs(L) == pytest.approx(1.0)


def test_the_p_step_reads_the_ipd_model(fmus):
    """The set-point overshoot identification on a servo that is all integrator and dead
    time (lag 1e-6 s): the P step's overshoot and peak time give kv and theta back."""
    from pilead_fmi.loop import Experiment
    from pilead_fmi.runners import open_plant
    from pilead_fmi.session import Session

    K, tau = 0.07, 0.01
    runner, setup = open_plant(api.PlantSpec(model="linear_servo", params={
        "gain": K, "lag": 1e-6, "dead_time": tau}), references=[0.005])
    Kc0 = 0.8 / (K * tau)  # k = 0.8: 40 % overshoot
    with runner.plant:
        run = Session(runner, setup).run(Experiment(Controller.p(Kc0), 0.005, 0.5))
    D, tp = run.response.overshoot / 100, run.response.peak_time
    assert pytest.approx(rules.p_step_overshoot(0.8)[0], rel=0.02) == D
    kv, theta = rules.ipd_from_p_step(Kc0, D, tp)
    assert kv == pytest.approx(K, rel=0.03)
    assert theta == pytest.approx(tau + 0.5e-4, rel=0.03)  # the loop's half tick too
    with pytest.raises(ValueError, match="outside"):
        rules.ipd_from_p_step(Kc0, 0.0, tp)


SERVO = (0.07, 0.016, 0.012)


@pytest.fixture(scope="module")
def bench_all(fmus, tmp_path_factory):
    K, T, tau = SERVO
    spec = api.PlantSpec(model="linear_servo", u_range=(-10.0, 10.0), params={
        "gain": K, "lag": T, "dead_time": tau, "noise_amplitude": 2e-6})
    st = TuningSettings(kp0="auto", baselines=("all",), robustness="quick",
                        disturbance_force=0.5, disturbance_duration=2.5, step_duration=1.0,
                        disturbance_start=0.8)
    return api.run_session(spec, st, log="off", plots=False, progress=False,
                           log_dir=tmp_path_factory.mktemp("bench"))


def test_every_baseline_is_evaluated_and_measured(bench_all):
    """Each method's controller got the comparison's steps and the press, and its measured
    margins are the exact sampled loop's within the robustness tolerances."""
    b = bench_all.result["baselines"]
    assert set(b) == {"relay", "zn", "relay-zn", "relay-tl", "relay-pm", "simc", "simc-sp",
                      "amigo", "fr-pi"}
    assert b["relay"]["Ku"] > 0 and b["relay"]["Tu"] > 0 and b["relay"]["plant_seconds"] < 1
    K, T, tau = SERVO
    for name, e in b.items():
        if name == "relay":
            continue
        assert e["error"] is None, name
        c = Controller.from_params({k: v for k, v in e["controller"].items()
                                    if k != "equation"})
        runs = e["metrics"]["runs"]
        assert sum(r["disturbance"] for r in runs) == 1, name
        assert sorted({r["x_ref"] for r in runs if not r["disturbance"]}) == [0.005, 0.01, 0.015]
        m, exact = e["robustness"], gt.margins(c, K, T, tau)
        assert abs(m["pm_deg"] - exact["pm_deg"]) <= TOLERANCE["pm_deg"], name
        assert abs(m["gm_db"] - exact["gm_db"]) <= TOLERANCE["gm_db"], name
        assert abs(m["ms"] / exact["ms"] - 1) <= RELATIVE["ms"], name
        s = e["metrics"]["summary"]
        assert s["pm_deg"] == m["pm_deg"] and s["load_iae"] > 0 and s["load_iae_ratio"] > 0
        assert e["plant_seconds"] > 0 and e["experiments"]
        # judged as the paper's controllers are: all stable here; fr-pi's crossover of 9
        # rad/s leaves its steps unsettled in the test's 1 s
        want = ("unsettled",) if name == "fr-pi" else ("ok", "fragile")
        assert e["verdict"]["verdict"] in want and e["verdict"]["why"], name
        assert s["verdict"] == e["verdict"]["verdict"]
    relay_runs = b["relay"]["experiments"]
    for name in ("relay-zn", "relay-tl", "relay-pm", "simc", "amigo"):
        assert b[name]["experiments"] == relay_runs and b[name]["model"]["Ku"] == b["relay"]["Ku"]
    # the rules' closed forms on the identified model
    kv, theta = b["simc"]["model"]["kv"], b["simc"]["model"]["theta"]
    assert b["simc"]["controller"]["Kp"] == pytest.approx(1 / (2 * kv * theta))
    assert b["simc"]["controller"]["Ti"] == pytest.approx(8 * theta)
    assert b["amigo"]["controller"]["Kp"] == pytest.approx(0.35 / (kv * theta))
    assert b["amigo"]["controller"]["Ti"] == pytest.approx(13.4 * theta)
    Ku, Tu = b["relay"]["Ku"], b["relay"]["Tu"]
    assert b["relay-tl"]["controller"]["Kp"] == pytest.approx(Ku / 3.2)
    assert b["relay-zn"]["controller"]["Td"] == pytest.approx(0.125 * Tu)
    # fr-pi reaches its 60 deg on the plant (the PI's crossover is where it was designed)
    assert abs(b["fr-pi"]["robustness"]["pm_deg"] - 60.0) <= 4.0


def test_a_method_that_cannot_run_says_why_and_the_others_go_on(fmus, tmp_path):
    """Without an input range the relay cannot choose its amplitude: its five methods say so
    in one line each; the P-step and frequency-response methods still run."""
    st = TuningSettings(kp0=300.0, baselines=("relay", "fr", "simc"), robustness="off",
                        step_duration=1.0)
    out = api.run_session(api.PlantSpec(model="linear_servo"), st, log="off", plots=False,
                          progress=False, log_dir=tmp_path)
    b = out.result["baselines"]
    assert "relay" not in b
    for name in ("relay-zn", "relay-tl", "relay-pm", "simc"):
        assert "input's range" in b[name]["error"] and "\n" not in b[name]["error"]
        assert b[name]["controller"] is None
    for name in ("fr-pi", "simc-sp"):
        assert b[name]["error"] is None and b[name]["controller"]["kind"] == "PI"
    assert out.result["completed"] is True
    assert any("relay-tl did not run" in d for d in out.result["decisions"])


def test_baselines_are_checked():
    assert TuningSettings().methods == ("zn",)
    assert TuningSettings(baselines=("fr", "relay-tl")).methods == ("relay-tl", "fr-pi")
    assert len(TuningSettings(baselines=("all",)).methods) == 8
    with pytest.raises(InputError, match="unknown method 'pid'") as err:
        TuningSettings(baselines=("pid",))
    assert err.value.field == "baselines"
    with pytest.raises(InputError, match="relay_pm_deg"):
        TuningSettings(relay_pm_deg=90.0)


def test_the_result_schema_knows_the_bench(bench_all):
    """Every leaf of the result's baselines and bench is a path a batch criterion may read."""
    from pilead_fmi.batch import criteria

    def leaves(node, path):
        if isinstance(node, dict):
            for k, v in node.items():
                if k in ("model", "controller"):
                    continue
                yield from leaves(v, f"{path}.{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                yield from leaves(v, f"{path}[{i}]")
        elif node is not None:
            yield path, node

    seen = 0
    for key in ("baselines", "bench"):
        for path, value in leaves(bench_all.result[key], key):
            bound = json.dumps(value) if isinstance(value, str | bool) else "0"
            op = "==" if isinstance(value, str | bool) else ">="
            criteria.check_criterion(criteria.parse_criterion(f"{path} {op} {bound}"), "both")
            seen += 1
    assert seen > 100


def test_a_matrix_takes_baselines(tmp_path):
    from pilead_fmi.batch import matrix, validate

    text = """
[scenario]
procedure = "both"
fmu = "linear_servo"
u_range = [-10.0, 10.0]
[scenario.settings]
kp0 = 300.0
[matrix]
"settings.baselines" = [["relay", "fr"], ["all"], ["nope"]]
"""
    path = tmp_path / "m.toml"
    path.write_text(text)
    m = matrix.load(path)
    found = validate.check_specs(m.scenarios)
    assert [(i, field) for i, field, _, _ in found] == [(2, "settings.baselines")]
    assert "unknown method 'nope'" in found[0][2]
    path.write_text(text.replace('"settings.baselines" = [["relay", "fr"], ["all"], ["nope"]]',
                                 '"settings.baselines" = ["relay"]'))
    with pytest.raises(InputError, match="expected an array of strings, got a string"):
        matrix.load(path)


def test_the_bench_replays_from_its_log(fmus, tmp_path):
    """Recorded with every tick, a session with the bench replays to the same baselines:
    the relay, the P step and the frequency response are experiments like any other."""
    from pilead_fmi.cli import main

    live, again = tmp_path / "live.json", tmp_path / "replay.json"
    assert main(["tune", "--model", "linear_servo", "--u-range=-10,10", "--kp0", "300",
                 "--baselines", "relay-tl,simc-sp,fr", "--robustness", "off", "--no-plots",
                 "--log-dir", str(tmp_path / "logs"), "--json", str(live)]) == 0
    log = next((tmp_path / "logs").glob("*/session.mcap"))
    assert main(["replay", str(log), "--no-plots", "--log-dir", str(tmp_path / "replays"),
                 "--json", str(again)]) == 0
    a, b = json.loads(live.read_text()), json.loads(again.read_text())
    assert set(a["baselines"]) == {"relay", "relay-tl", "simc-sp", "fr-pi"}
    assert a["baselines"] == b["baselines"] and a["bench"] == b["bench"]


def test_fig12_draws_every_method(bench_all, tmp_path):
    from pilead_fmi import figures

    fig = figures.methods_figure(bench_all.tuning)
    assert fig is not None
    ax_pm = fig.axes[2]
    assert [t.get_text() for t in ax_pm.get_xticklabels()] == \
        ["PI", "PI-Lead", "zn", "relay-zn", "relay-tl", "relay-pm", "simc", "simc-sp", "amigo",
         "fr-pi"]
    fig.savefig(tmp_path / "fig12.png")
    assert (tmp_path / "fig12.png").read_bytes()[:4] == b"\x89PNG"


def test_batch_reports_the_bench(fmus, tmp_path):
    """A scenario with settings.baselines: its summary carries the bench, summary.csv has a
    column of each method's numbers, summary.md a table of them."""
    import csv

    from pilead_fmi.cli import main

    m = tmp_path / "m.toml"
    m.write_text("""
[scenario]
procedure = "pilead"
fmu = "linear_servo"
u_range = [-10.0, 10.0]
log = "off"
plots = false
criteria = ["bench.amigo.overshoot < 40", "baselines.relay.Ku > 0"]
[scenario.settings]
kp0 = 300.0
robustness = "off"
step_duration = 1.0
baselines = ["relay-tl", "amigo"]
""")
    out = tmp_path / "out"
    assert main(["batch", str(m), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())["scenarios"][0]
    assert set(s["bench"]) == {"PI", "PI-Lead", "relay-tl", "amigo"}
    assert s["bench"]["amigo"]["plant_seconds"] < 1
    row = next(csv.DictReader((out / "summary.csv").open()))
    assert float(row["bench.relay-tl.overshoot"]) == pytest.approx(
        s["bench"]["relay-tl"]["overshoot"], rel=1e-5)
    assert "| method | plant s |" in (out / "summary.md").read_text()
