"""The three-step procedure and the ZN baseline: the paper's numbers on the built-in
plant, exact ground truth on the linear servo, robustness to noise, and bad settings."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from groundtruth import phase_margin, ultimate

from pilead_fmi import api, figures
from pilead_fmi.analysis import phase_margin_deg, zeta_from_overshoot
from pilead_fmi.cli import main
from pilead_fmi.control import Controller
from pilead_fmi.errors import CannotFinish
from pilead_fmi.paper import comparison
from pilead_fmi.runners import open_plant
from pilead_fmi.session import Session
from pilead_fmi.tuning import TuningSettings, gain, integrator_time, lead, ziegler_nichols
from pilead_fmi.tuning.loop_gain import loop_gain
from pilead_fmi.wiring import PlantSpec


@pytest.fixture(scope="module")
def paper_session(tmp_path_factory):
    """One blind run of ``tune`` with its defaults on the built-in plant."""
    folder = tmp_path_factory.mktemp("logs")
    return api.tune(log="off", log_dir=folder, plots=True, progress=False)


def within(value, target, tol):
    return abs(value / target - 1) <= tol


@pytest.mark.slow
def test_lands_where_the_paper_landed(paper_session):
    r = paper_session.result
    assert within(r["omega_pi_bar"], 32.26, 0.10)
    assert within(r["omega_gc_bar"], 20.73, 0.20)
    assert within(r["Ti"], 0.31, 0.10)
    assert within(r["Kp"], 450, 0.30) and 30 <= r["M"] <= 40
    assert within(r["zn"]["Ku"], 1290, 0.15)
    assert within(r["zn"]["Tu"], 0.098, 0.10)
    ev = {(e["controller"], e["x_ref"], e["disturbance"]): e["metrics"] for e in r["evaluation"]}
    m_lead = ev[("PI-Lead", 0.01, False)]["overshoot"]
    assert ev[("PID", 0.01, False)]["overshoot"] > 2 * m_lead
    for x in (0.005, 0.01, 0.015):
        assert ev[("PI-Lead", x, False)]["overshoot"] < ev[("PI", x, False)]["overshoot"]


@pytest.mark.slow
def test_result_json_has_the_documented_fields(paper_session):
    r = paper_session.result
    for key in ("schema_version", "tool_version", "ti_search", "omega_pi_bar", "omega_gc_bar",
                "Ti", "kp_scan", "Kp", "M", "zeta", "phi_m_deg", "lead", "zn", "evaluation",
                "plant"):
        assert key in r
    assert set(r["ti_search"][0]) >= {"omega_pi", "omega_osc", "verdict", "growth"}
    assert set(r["kp_scan"][0]) >= {"Kp", "M", "verdict"}
    assert set(r["zn"]) >= {"Ku", "Tu", "Kp", "Ti", "Td"}
    assert r["lead"]["alpha"] == 0.1 and r["lead"]["K_L"] == 1.0
    assert r["lead"]["tau"] == pytest.approx(r["Ti"] / 10)  # eq. (4.2), not the misprinted (3.8)
    assert r["zeta"] == pytest.approx(zeta_from_overshoot(r["M"] / 100))
    assert r["phi_m_deg"] == pytest.approx(phase_margin_deg(r["zeta"]))
    assert r["zn"]["Kp"] == pytest.approx(0.6 * r["zn"]["Ku"])
    assert r["zn"]["Ti"] == pytest.approx(0.5 * r["zn"]["Tu"])
    assert r["zn"]["Td"] == pytest.approx(0.125 * r["zn"]["Tu"])
    metrics = r["evaluation"][0]["metrics"]
    assert set(metrics) >= {"overshoot", "rise_time", "settling_time_2", "settling_time_5",
                            "steady_state_error", "iae", "u_peak", "u_tv", "u_noise",
                            "sat_fraction"}
    dist = [e for e in r["evaluation"] if e["disturbance"]]
    assert len(dist) == 2
    assert set(dist[0]["metrics"]["disturbance"]) == {"peak_pressed", "peak_released",
                                                      "recovery_time", "iae"}
    # The Lead raises the high-frequency gain tenfold, and with it the noise on u.
    assert 5 < r["lead_noise"]["ratio"] < 20
    # Table 1 goes down in Ti from where the relay's seed placed it (0.1 s without it).
    seeds = r["relay"]["seeds"]
    assert r["relay"]["role"] == "seed"
    assert r["ti_search"][0]["Ti"] == pytest.approx(1 / seeds[0]["step1_start"])
    assert r["ti_search"][0]["Ti"] < 0.1
    names = {p.name for p in paper_session.files}
    assert {"fig6_ti_search.png", "fig7_overshoot.png", "fig8_steps.png",
            "fig9_disturbance.png", "fig10_pid.png", "fig11_margins.png",
            "result.json"} <= names


@pytest.mark.slow
def test_robustness_of_the_tuned_loops(paper_session):
    r = paper_session.result
    assert list(r["robustness"]) == ["PI", "PI-Lead", "PID"]
    assert r["completed_parts"]["robustness"] is True
    for name, m in r["robustness"].items():
        for key in ("pm_deg", "gm_db", "ms", "delay_margin_s", "omega_c"):
            assert m[key] > 0 and m[f"{key}_sd"] > 0, (name, key)
        assert set(m["points"][0]) >= {"omega", "re", "im", "coherence"}
        assert m["points_used"] >= 20 and 0 < m["amplitude"] < 0.1
        run = r["runs"][m["index"]]
        assert run["step"] == "robustness" and run["controller"] == {
            k: v for k, v in r["controllers"][name].items() if k != "equation"}
        # The input stayed inside the amplifier's 0-10 V: the run was not repeated.
        assert "halved" not in m["amplitude_why"]
    pi, lead, pid = (r["robustness"][n] for n in ("PI", "PI-Lead", "PID"))
    assert pi["phi_m_from_M_deg"] == r["phi_m_deg"] and pi["M"] == r["M"]
    # The Lead adds phase at the crossover; the ZN-PID's 78 % overshoot is a small margin.
    assert lead["pm_deg"] > pi["pm_deg"] + 10 and pid["pm_deg"] < pi["pm_deg"]
    assert "Robustness, measured" in paper_session.text


@pytest.mark.slow
def test_plots_leave_the_users_matplotlib_alone(paper_session, tmp_path):
    """From a notebook: the figures are Figures of their own, drawn by Agg, never pyplot's,
    so the user's backend stays and their figures stay open."""
    import matplotlib
    import matplotlib.pyplot as plt

    backend = matplotlib.get_backend()
    matplotlib.use("svg")  # a backend of the user's that is not Agg
    try:
        mine = plt.figure()
        files = figures.plots(paper_session.tuning, tmp_path)
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == [mine.number]
        plt.close(mine)
    finally:
        matplotlib.use(backend)
    assert [f.name for f in files] == ["fig6_ti_search.png", "fig7_overshoot.png",
                                       "fig8_steps.png", "fig9_disturbance.png",
                                       "fig10_pid.png", "fig11_margins.png"]
    assert all(f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in files)


@pytest.mark.slow
def test_the_figure_process_draws_from_thinned_traces(paper_session):
    """The session's PNGs come from a process of their own, sent the result with its traces
    thinned: every drawn channel's extremes, the first and last tick kept, a tenth of the
    bytes, and fig10's axis limits (percentiles over time) within a tenth of the range they
    span as from every tick."""
    import pickle

    names = {f.name for f in paper_session.files if f.suffix == ".png"}
    assert names == {name for name, part, _ in figures.FIGURES if part != "baselines"}
    traces = [r.trace for _, r in paper_session.tuning.evaluation]
    for tr in traces:
        th = figures.thin(tr)
        # (the comparison's runs end once settled, 0.6-1.1 s: a third of the ticks or more)
        assert th.n < tr.n / 2 and th.t[0] == tr.t[0] and th.t[-1] == tr.t[-1]
        assert np.all(np.diff(th.t) > 0) and set(th.channels) == set(figures.DRAWN)
        for name in figures.DRAWN:
            v = tr.channels[name]
            if np.isfinite(v).any():
                assert np.nanmax(th.channels[name]) == np.nanmax(v)
                assert np.nanmin(th.channels[name]) == np.nanmin(v)
    full = np.percentile(np.concatenate([tr.u for tr in traces]), [0.5, 99.5])
    over_time = figures._percentiles_over_time([figures.thin(tr) for tr in traces], "u",
                                               (0.5, 99.5))
    spread = full[1] - full[0]
    assert np.all(np.abs(over_time - full) < 0.1 * spread)
    sent = figures.thinned(paper_session.tuning)
    assert len(sent) < len(pickle.dumps(paper_session.tuning, protocol=5)) / 10
    # Each part's pickle thins only the traces not thinned before: the same bytes.
    memo: dict = {}
    assert figures.thinned(paper_session.tuning, memo) == sent
    assert len(memo) == len(paper_session.session.runs)
    assert figures.thinned(paper_session.tuning, memo) == sent


LINEAR = [(0.07, 0.016, 0.012, 300.0), (0.04, 0.01, 0.02, 400.0)]


def test_step_2_scans_down_only_where_the_choice_is_open(paper_session):
    """On the actuator Kp_bar's own PI step lies below the band and the scan up brackets the
    target: the scan down would end at its first run, which no choice takes; it is not run."""
    r = paper_session.result
    st = paper_session.tuning.settings
    runs = [x for x in r["runs"] if x["step"] == "step 2"]
    first = next(x for x in runs if x["controller"]["Kp"] == pytest.approx(r["Kp_bar"]))
    assert first["overshoot"] < st.overshoot_band[0]
    assert min(x["controller"]["Kp"] for x in runs) == pytest.approx(r["Kp_bar"])
    assert any("no scan down" in d for d in r["decisions"])
    assert 30 <= r["M"] <= 40


def test_step_2_aims_its_first_step_from_the_loop_gain_search():
    """Where the loop gain k was found, the slope of the P steps' overshoot places step 2's
    first step up from Kp_bar: the scan brackets the target in fewer runs, to the same Kp
    (within the band's interpolation), with no marginal note."""
    spec = PlantSpec(model="linear_servo", u_range=(-10.0, 10.0),
                     params={"gain": 0.139, "lag": 0.00544, "dead_time": 0.0056})
    runner, setup = open_plant(spec)
    with runner.plant:
        s = Session(runner, setup)
        st = TuningSettings(kp0="auto", relay="off")
        lg = loop_gain(s, st)
        assert lg.source == "found" and lg.slope is not None and lg.slope > 0
        ti, Ti = integrator_time(s, st, lg.value)
        blind = gain(s, st, lg.value, Ti, ti.omega)
        aimed = gain(s, st, lg.value, Ti, ti.omega, lg.slope)
    assert within(aimed.Kp, blind.Kp, 0.01) and 30 <= aimed.M <= 40
    assert len(aimed.points) < len(blind.points)
    first_up = sorted(kp for kp, _ in aimed.points)[1]
    assert first_up > lg.value * st.kp_factor * (1 + 1e-9)
    assert aimed.note is None


@pytest.mark.slow
@pytest.mark.parametrize("K,T,tau,kp0", LINEAR)
def test_ground_truth_on_the_linear_servo(K, T, tau, kp0):
    runner, setup = open_plant(PlantSpec(model="linear_servo",
                                         params={"gain": K, "lag": T, "dead_time": tau}))
    with runner.plant:
        s = Session(runner, setup)
        st = TuningSettings(kp0=kp0)
        ti, Ti = integrator_time(s, st, kp0)
        w_true, osc_true = ultimate(lambda w: Controller.pi(kp0, 1 / w), 0.5, 2000, K, T, tau)
        # Unbiased: the crossing of growth 1 is interpolated, not the bracket's upper end.
        assert within(ti.value, w_true, 0.005) and within(ti.omega, osc_true, 0.005)
        zn, _ = ziegler_nichols(s, st, kp0, ti.omega)
        ku, wu = ultimate(Controller.p, 10, 1e5, K, T, tau)
        assert within(zn.value, ku, 0.005) and within(zn.omega, wu, 0.005)
        g = gain(s, st, kp0, Ti, ti.omega)
    pm_pi = phase_margin(Controller.pi(g.Kp, Ti), K, T, tau)
    pm_lead = phase_margin(lead(g.Kp, Ti, st), K, T, tau)
    assert 25 <= pm_pi <= 45
    assert pm_lead > pm_pi


@pytest.mark.slow
def test_robust_to_sensor_noise_over_seeds():
    values = {"omega_pi_bar": [], "Kp": []}
    for seed in range(5):
        runner, setup = open_plant()
        with runner.plant:
            s = Session(runner, setup, seed=seed)
            st = TuningSettings(seed=seed)
            ti, Ti = integrator_time(s, st, 300.0)
            values["omega_pi_bar"].append(ti.value)
            values["Kp"].append(gain(s, st, 300.0, Ti, ti.omega).Kp)

    def spread(v):
        return (max(v) - min(v)) / sorted(v)[len(v) // 2]

    assert spread(values["omega_pi_bar"]) <= 0.03
    assert spread(values["Kp"]) <= 0.10


def run(args, tmp_path, capsys):
    code = main([*args, "--log", "off", "--no-plots", "--log-dir", str(tmp_path)])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("pilead-fmi")]
    return code, err


@pytest.mark.parametrize("args,needle", [
    (["--ti0", "-0.1"], "--ti0: must be a positive number"),
    (["--kp-range", "2,1"], "--kp-range: 2 to 1 is empty"),
    (["--x-ref", "0.05"], "--x-ref: the reference position 0.05 m lies outside the travel"),
    # behind the end stop (0.0215 m), if inside the envelope's margin beyond it
    (["--x-ref", "0.023"], "--x-ref: the reference position 0.023 m lies outside the travel "
                           "[-0.0015, 0.0215] m"),
    (["--travel", "0,0.01", "--x-ref", "0.0105"], "outside the travel [0, 0.01] m"),
    (["--x0", "0.05"], "--x0: the rest position 0.05 m lies outside the travel [-0.0015, "
                       "0.0215] m"),  # was the FMU's refusal at initialisation, exit 3
    (["--ti-factor", "0.9"], "--ti-factor: must be greater than 1"),
    (["--permanent-band", "1.1,1.2"], "--permanent-band: must satisfy 0 < LO <= 1 <= HI"),
])
@pytest.mark.slow
def test_bad_settings_are_usage_errors(args, needle, tmp_path, capsys):
    code, err = run(["tune", *args], tmp_path, capsys)
    assert code == 2 and len(err) == 1 and needle in err[0]


@pytest.mark.slow
def test_a_built_in_plant_without_a_stroke_takes_any_reference(tmp_path, capsys):
    """The envelope of a built-in plant without end stops comes from the session's reference
    positions, as another FMU's does (it was x0 +- 3 x 0.015 m whatever they were)."""
    code, err = run(["zn", "--model", "linear_servo", "--kp0", "300", "--x-ref", "0.06"],
                    tmp_path, capsys)
    assert code == 0, err
    kept = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    # the comparison follows the tuning step (no --compare-x-ref): 10/9 of it, 0.0667 m
    assert {e["x_ref"] for e in kept["evaluation"]} == {0.0667}
    assert any("the comparison follows the tuning step" in d for d in kept["decisions"])
    assert 0.06 in {r["x_ref"] for r in kept["runs"]}  # the ZN search, at 0.06 m
    assert kept["plant"]["envelope"]["y_max"] > 0.06


@pytest.mark.slow
def test_plant_that_never_stops_decaying(tmp_path):
    # Without dead time and with 1 ms of lag, the PI loop at Kp_bar = 100 decays up to
    # 1/Ti = 950 rad/s: step 1's 1.05 steps (the secant steps at most twice as far as the
    # runs it comes from) do not reach it in 12 runs.
    st = TuningSettings(kp0=100, ti_factor=1.05, max_runs=12, robustness="off")
    spec = PlantSpec(model="linear_servo", params={"dead_time": 0, "lag": 0.001})
    with pytest.raises(CannotFinish) as exc:
        api.tune(spec, st, log="off", log_dir=tmp_path, plots=False, progress=False)
    assert "still decaying" in str(exc.value) and "after 12 runs" in str(exc.value)
    kept = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert kept["completed"] is False and len(kept["ti_search"]) == 12
    assert all(r["verdict"] in ("none", "decaying") for r in kept["ti_search"])


@pytest.mark.slow
def test_plant_that_diverges_even_after_backing_off(tmp_path, capsys):
    code, err = run(["tune", "--model", "linear_servo", "--kp0", "5000"], tmp_path, capsys)
    assert code == 3 and "does not decay even at" in err[-1] and "backing off 3" in err[-1]
    kept = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert len(kept["ti_search"]) == 4
    assert all(math.isclose(r["omega_pi"], 10 / 2**i) for i, r in enumerate(kept["ti_search"]))


@pytest.mark.slow
def test_band_unreachable_lowers_k_and_redoes_steps_1_and_2(tmp_path, capsys):
    # Lag-dominated (T / tau = 30), from a quarter of the ultimate P gain: at that k no Kp
    # reaches the band at the Ti of eq. (3.2); from half of it one does.
    code, err = run(["tune", "--model", "linear_servo", "--param", "gain=1.0", "--param",
                     "lag=0.06", "--param", "dead_time=0.002", "--kp0", "122.6"],
                    tmp_path, capsys)
    assert code == 0
    kept = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert kept["completed"] is True
    assert kept["completed_parts"] == {"pilead": True, "zn": True, "comparison": True,
                                       "robustness": True}
    assert kept["Kp_bar"] == pytest.approx(122.6 / 2) and kept["kp_bar_source"] == "given"
    assert any("lowering the loop gain k to 61.3" in d for d in kept["decisions"])
    assert 30 <= kept["M"] <= 40
    # Step 1 ran twice; Table 1 is the second search, at the lowered k.
    step1 = [r for r in kept["runs"] if r["step"].startswith("step 1")]
    assert len(step1) > len(kept["ti_search"])
    assert {r["controller"]["Kp"] for r in step1} == {122.6, kept["Kp_bar"]}
    assert kept["ti_search"][0]["index"] > step1[0]["index"]


@pytest.mark.slow
def test_parts_are_independent(tmp_path):
    # No gain in the band (a scan of +-1 %) and no second try: the PI-Lead steps fail,
    # the ZN baseline and its step response still run, and what finished is kept.
    st = TuningSettings(kp_range=(0.99, 1.01), k_retries=0)
    with pytest.raises(CannotFinish) as exc:
        api.tune(settings=st, log="off", log_dir=tmp_path, plots=False, progress=False)
    assert "pilead did not finish" in str(exc.value) and "give a lower --kp0" in str(exc.value)
    kept = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert kept["completed"] is False
    assert kept["completed_parts"] == {"pilead": False, "zn": True, "comparison": True,
                                       "robustness": True}
    assert within(kept["Ti"], 0.31, 0.10) and within(kept["zn"]["Ku"], 1290, 0.15)
    assert [e["controller"] for e in kept["evaluation"]] == ["PID"]
    assert list(kept["robustness"]) == ["PID"]
    assert "Kp" not in kept


@pytest.mark.slow
def test_loop_gain_found_on_the_actuator(tmp_path):
    out = api.tune(settings=TuningSettings(kp0="auto"), log="off", log_dir=tmp_path,
                   plots=False, progress=False)
    r = out.result
    assert r["kp_bar_source"] == "found" and within(r["Kp_bar"], 300, 0.20)
    # k is interpolated between P steps on either side of it (wherever the search started:
    # the relay's Ku / 3 on this plant, above k)
    kps = [row["Kp"] for row in r["k_search"]]
    assert len(kps) >= 2 and min(kps) < r["Kp_bar"] < max(kps)
    # The linearity check takes the search's own P step at the least gain above k and runs
    # only its half step (a drive that limits k's step limits that one's more).
    steps = [x for x in r["runs"] if x["step"].startswith("loop gain")]
    (half,) = [x for x in steps if x["step"] == "loop gain (linearity)"]
    full = [x for x in steps if x["step"] == "loop gain" and x["x_ref"] > half["x_ref"]]
    above = min(x["controller"]["Kp"] for x in full if x["controller"]["Kp"] > r["Kp_bar"])
    assert half["controller"]["Kp"] == above
    assert [row for row in comparison(r) if "outside" in row[3]] == []
