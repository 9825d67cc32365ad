"""The bench: the tuning methods users would pick instead of the paper's, each run on the
plant as an engineer would, through the same session (recorded, replayed, contained like
any experiment), and each controller evaluated exactly as the paper's are.

=========  ===================================================================================
relay-zn   relay experiment (:mod:`pilead_fmi.relay`), Ziegler-Nichols PID from Ku, Tu
relay-tl   the same relay, Tyreus-Luyben PI
relay-pm   the same relay, a PI for ``relay_pm_deg`` on the IPD model through its point
simc       the same relay's IPD model, SIMC PI (tau_c = theta)
simc-sp    the IPD model of a closed-loop P step (set-point overshoot method), SIMC PI
amigo      the relay's IPD model, AMIGO PI
fr-pi      sines under a stabilising P loop (the loop gain k), PI for ``fr_pm_deg``
=========  ===================================================================================

The rules are the pure functions of :mod:`pilead_fmi.tuning.baselines`. A method that
cannot run on the plant (no input range for the relay, a P step that does not overshoot)
says why in one line, and the others go on; none of them decides the exit code.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable

import numpy as np

from .. import robustness as rb
from ..control import Controller
from ..errors import CannotFinish, PlantFailed
from ..loop import Pulse
from ..relay import RelayResult, relay_experiment
from ..session import Run, Session
from . import baselines as rules
from .baseline import PID_FILTER_NYQUIST, press_time
from .margins import loop_robustness
from .results import Baseline, TuningResult
from .runs import gain_unit, run_once
from .seed import relay_x_ref
from .settings import WARNING, TuningSettings
from .verdicts import judge

__all__ = ["RELAY_METHODS", "bench", "evaluate", "relay_x_ref"]

RELAY_METHODS = ("relay-zn", "relay-tl", "relay-pm", "simc", "amigo")
"""The methods the relay experiment feeds (it runs once for all of them)."""

QUICK = "quick"


def bench(session: Session, st: TuningSettings, result: TuningResult) -> None:
    """Run every method of ``st.methods`` but zn (the procedure's own part) into
    ``result.baselines``: the identification experiments once each, the designs, then each
    controller's evaluation. A method that cannot run is noted in one line, with its error
    in its entry; the others go on."""
    methods = [m for m in st.methods if m != "zn"]
    if not methods:
        return
    out = result.baselines
    if "zn" in st.methods and result.pid is not None:
        # The procedure's ZN-PID, with the runs of the bench's evaluation it lacks (the
        # paper's comparison gives it one step and no press).
        out["zn"] = paper_entries(result)["zn"]
    relay: RelayResult | None = None
    relay_error: str | None = None
    if result.relay is not None:  # the seeding relay of the session's start
        relay = result.relay
    elif result.relay_error is not None:  # ... which found no limit cycle: no second try
        relay_error = result.relay_error
    elif any(m in RELAY_METHODS for m in methods):
        try:
            relay = relay_experiment(session, relay_x_ref(session, st))
            result.relay = relay
        except PlantFailed:
            raise
        except CannotFinish as exc:
            relay_error = str(exc)
    for m in methods:
        if m in RELAY_METHODS:
            b = Baseline(m, "relay", runs=list(relay.runs) if relay else [])
            if relay is None:
                b.error = relay_error
            else:
                _designed(session, b, lambda b=b: _relay_design(session, st, b, relay))
        elif m == "simc-sp":
            b = Baseline(m, "P step")
            _designed(session, b, lambda b=b: _set_point_overshoot(session, st, result, b))
        else:  # fr-pi
            b = Baseline(m, "frequency response")
            _designed(session, b, lambda b=b: _frequency_response(session, st, result, b))
        out[m] = b
        if b.error:
            session.note(f"{m} did not run: {b.error}", WARNING)
    for m, b in out.items():
        if b.controller is None:
            continue
        unmeasured = None
        try:
            evaluate(session, st, b)
        except PlantFailed:
            raise
        except CannotFinish as exc:
            b.error = unmeasured = f"evaluation: {exc}"
            session.note(f"{m}: {b.error}", WARNING)
        if b.evaluation:
            b.verdict = judge([r for _, r in b.evaluation],
                              b.robustness.margins.values if b.robustness else None,
                              b.evaluation[0][1].trace.dt,
                              asked=rb.MODES[st.robustness] is not None, unmeasured=unmeasured,
                              units=session.setup.units)
            session.note(f"verdict on {m}: {b.verdict.verdict}: {b.verdict.why}")


def _designed(session: Session, b: Baseline, design: Callable[[], None]) -> None:
    try:
        design()
    except PlantFailed:
        raise
    except (CannotFinish, ValueError) as exc:
        b.error = str(exc)
        return
    assert b.controller is not None
    session.note(f"{b.method}: {b.controller.equation()}")


def _relay_design(session: Session, st: TuningSettings, b: Baseline,
                  relay: RelayResult) -> None:
    Ku, Tu = relay.Ku, relay.Tu
    b.model = {"Ku": Ku, "Tu": Tu}
    if b.method == "relay-zn":
        Kp, Ti, Td = rules.zn_pid(Ku, Tu)
        dt = relay.runs[-1].trace.dt
        b.controller = Controller.pid(Kp, Ti, Td, st.pid_filter_order,
                                      min(st.pid_filter_hz, PID_FILTER_NYQUIST * 0.5 / dt))
        return
    if b.method == "relay-tl":
        b.controller = Controller.pi(*rules.tyreus_luyben_pi(Ku, Tu))
        return
    kv, theta = rules.ipd_from_relay(Ku, relay.omega, relay.phi)
    b.model = {"Ku": Ku, "Tu": Tu, "kv": kv, "theta": theta}
    rule = {"relay-pm": lambda: rules.relay_pm_pi(kv, theta, st.relay_pm_deg),
            "simc": lambda: rules.simc_pi(kv, theta),
            "amigo": lambda: rules.amigo_pi(kv, theta)}[b.method]
    b.controller = Controller.pi(*rule())


SP_OVERSHOOT = (0.1, 0.6)
"""The set-point overshoot method reads a P step whose overshoot lies in this band
(Shamsuzzoha and Skogestad: 10 % to 60 %, best about 30 %)."""


def _set_point_overshoot(session: Session, st: TuningSettings, result: TuningResult,
                         b: Baseline) -> None:
    """SIMC on the IPD model of a closed-loop P step: the session's P steps at the loop
    gain k where they overshoot 10-60 % (Section 2's search ran them), else one run at k,
    doubled (at most four times) until it does."""
    lg = result.loop_gain
    steps = [r for r in (lg.runs if lg else [])
             if r.experiment.controller.kind == "P" and r.response.decays
             and SP_OVERSHOOT[0] <= r.response.overshoot / 100 <= SP_OVERSHOOT[1]
             and r.response.peak_time]
    if not steps:
        Kc = lg.value if lg else None
        if Kc is None:
            raise CannotFinish("no loop gain k to run the P step at")
        for _ in range(5):
            run = run_once(session, Controller.p(Kc), st.x_ref, st.step_duration,
                           "simc-sp (P step)")
            b.runs.append(run)
            r = run.response
            if not r.decays:
                raise CannotFinish(f"the P step at Kc = {Kc:.4g} {gain_unit(session)} does not "
                                   f"decay ({r.verdict})")
            if r.overshoot / 100 >= SP_OVERSHOOT[0] and r.peak_time:
                break
            Kc *= 2
        steps = [run]
    else:
        b.runs.extend(steps)
    run = max(steps, key=lambda r: r.response.overshoot)
    r = run.response
    D = r.overshoot / 100
    if not SP_OVERSHOOT[0] <= D <= SP_OVERSHOOT[1] or not r.peak_time:
        raise CannotFinish(f"the P step (run {run.index}) overshoots {r.overshoot:.3g} %, "
                           f"outside the method's {100 * SP_OVERSHOOT[0]:g} to "
                           f"{100 * SP_OVERSHOOT[1]:g} %")
    Kc0 = run.experiment.controller.Kp
    kv, theta = rules.ipd_from_p_step(Kc0, D, r.peak_time)
    b.model = {"Kc0": Kc0, "overshoot": r.overshoot, "tp": r.peak_time, "kv": kv,
               "theta": theta}
    b.controller = Controller.pi(*rules.simc_pi(kv, theta))


FR_TONES_PER_DECADE = 2.0
"""The frequency-response autotuner's sines: two a decade from a tenth of the target to ten
times it (MATLAB's closed-loop autotuner injects 1/10, 1/3, 1, 3 and 10 times the target
bandwidth)."""


def _frequency_response(session: Session, st: TuningSettings, result: TuningResult,
                        b: Baseline) -> None:
    """MATLAB-style closed-loop autotuning: under the stabilising P loop at the loop gain k,
    its step to ``compare_x_ref`` settles; then sines from a tenth to ten times the target
    bandwidth (the P loop's own crossover, from its rise time) are added to u, the plant's
    response G = L / k read at each, and a PI designed for ``fr_pm_deg`` on those points
    (:func:`~pilead_fmi.tuning.baselines.pi_at_phase_margin`)."""
    lg = result.loop_gain
    if lg is None:
        raise CannotFinish("no loop gain k for the stabilising P loop")
    k = lg.value
    p = Controller.p(k)
    step = run_once(session, p, st.compare_x_ref, st.step_duration, "fr-pi (P step)")
    b.runs.append(step)
    if not step.response.decays or not step.response.rise_time:
        raise CannotFinish(f"the P loop at k = {k:.4g} {gain_unit(session)} does not settle "
                           f"({step.response.verdict})")
    base = rb.MODES[st.robustness] or rb.MODES[QUICK]
    assert base is not None
    target = rb.crossover_estimate(step.response.rise_time, base)
    dt = step.trace.dt
    highest = min(0.5, 10 * target * dt / (2 * math.pi))
    settings = dataclasses.replace(base, tones_per_decade=FR_TONES_PER_DECADE, lowest=0.1,
                                   highest=highest)
    measured = loop_robustness(session, st, settings, b.method, p, [step])
    b.runs.append(measured.run)
    fr = measured.margins.response
    used = fr.used
    if used.sum() < 2:
        raise CannotFinish("fewer than two sines stood above the noise")
    G = fr.L[used] / k
    Kp, Ti, wc, pm = rules.pi_at_phase_margin(fr.omega[used], G, st.fr_pm_deg, target)
    b.model = {"k": k, "omega_target": target, "omega_c": wc, "pm_deg": pm,
               "omega": [float(w) for w in fr.omega[used]]}
    if pm < st.fr_pm_deg - 1e-6:
        session.note(f"fr-pi: {st.fr_pm_deg:g} deg of phase margin is out of a PI's reach on "
                     f"the measured points up to {target:.3g} rad/s: {pm:.3g} deg, the most it "
                     f"gets, at {wc:.3g} rad/s", WARNING)
    elif wc < 0.999 * target:
        session.note(f"fr-pi: {st.fr_pm_deg:g} deg of phase margin is out of a PI's reach at "
                     f"the target {target:.3g} rad/s: crossover at {wc:.3g} rad/s")
    b.controller = Controller.pi(Kp, Ti)


def evaluate(session: Session, st: TuningSettings, b: Baseline) -> None:
    """The comparison's evaluation of one method's controller: its step to each of
    ``compare_steps`` (and ``compare_x_ref``), the press of Fig. 9 where the plant has one,
    and the robustness measurement of every final loop (:func:`loop_robustness`)."""
    c = b.controller
    assert c is not None
    label = f"{b.method} (evaluation)"
    have = {r.experiment.x_ref: r for _, r in b.evaluation if r.experiment.disturbance is None
            and r.experiment.excitation is None}
    steps = [have.get(x) or run_once(session, c, x, st.step_duration, label)
             for x in dict.fromkeys((*st.compare_steps, st.compare_x_ref))]
    b.evaluation = [(b.method, r) for r in steps]
    setup = session.setup
    force = st.disturbance_force
    if force is None and setup.weight is not None:
        force = -0.5 * setup.weight
    if force and setup.disturbance is not None:
        start = press_time(session, st, b.evaluation)
        press = Pulse(start, st.disturbance_hold, st.disturbance_ramp, force)
        recovery = st.disturbance_duration - (st.disturbance_start + 2 * st.disturbance_ramp
                                              + st.disturbance_hold)
        b.evaluation.append((b.method, run_once(session, c, st.compare_x_ref,
                                                round(press.end + recovery, 4),
                                                f"{b.method} (disturbance)", press)))
    settings = rb.MODES[st.robustness]
    if settings is None or b.robustness is not None:
        return
    try:
        b.robustness = loop_robustness(session, st, settings, b.method, c, steps)
    except PlantFailed:
        raise
    except CannotFinish as exc:
        session.note(f"robustness of {b.method}: {exc}", logging.WARNING)
        raise CannotFinish(f"robustness: {exc}") from None


def summary(b: Baseline, reference: dict[str, float | str | None] | None = None
            ) -> dict[str, float | str | None]:
    """The bench table's numbers for one method: plant seconds, margins, the median step
    overshoot, the press's IAE and the median u noise at rest (each also against the
    paper's PI's, ``reference``, where given), and its verdict."""
    steps = [r for _, r in b.evaluation if r.experiment.disturbance is None]
    press = [r for _, r in b.evaluation if r.experiment.disturbance is not None]
    m = b.robustness.margins.values if b.robustness else None
    out: dict[str, float | str | None] = {
        "plant_seconds": b.plant_seconds,
        "pm_deg": m.pm_deg if m else None, "gm_db": m.gm_db if m else None,
        "ms": m.ms if m else None,
        "overshoot": float(np.median([r.response.overshoot for r in steps])) if steps else None,
        "load_iae": press[0].response.disturbance.get("iae") if press
        and press[0].response.disturbance else None,
        "u_noise": float(np.median([r.response.u_noise for r in steps])) if steps else None,
    }
    for key in ("load_iae", "u_noise"):
        ref = (reference or {}).get(key)
        assert not isinstance(ref, str)
        out[f"{key}_ratio"] = out[key] / ref if out[key] is not None and ref else None
    out["verdict"] = b.verdict.verdict if b.verdict is not None else None
    return out


def paper_entries(result: TuningResult) -> dict[str, Baseline]:
    """The paper's controllers and the ZN-PID of the procedure, as bench entries (their
    evaluation and margins as measured by the procedure), for the bench's table."""
    out: dict[str, Baseline] = {}
    tuning: list[Run] = []
    if result.loop_gain:
        tuning += result.loop_gain.runs
    if result.ti_search:
        tuning += result.ti_search.runs
    if result.gain:
        tuning += [r for _, r in result.gain.points] + [result.gain.confirmation]
    for name, c, runs in (("PI", result.pi, tuning), ("PI-Lead", result.pi_lead, tuning),
                          ("zn", result.pid, result.zn.runs if result.zn else [])):
        if c is None:
            continue
        key = "PID" if name == "zn" else name
        seen: set[int] = set()
        b = Baseline(name, "procedure", c, [r for r in runs
                                            if not (r.index in seen or seen.add(r.index))],
                     evaluation=[(n, r) for n, r in result.evaluation if n == key],
                     robustness=result.robustness.get(key), verdict=result.verdicts.get(key))
        if name == "zn" and result.zn:
            b.model = {"Ku": result.zn.value, "Tu": 2 * math.pi / result.zn.omega}
        out[name] = b
    return out


def _run_entry(run: Run) -> dict[str, object]:
    e = run.experiment
    return {"x_ref": e.x_ref, "disturbance": e.disturbance is not None, "index": run.index,
            "verdict": run.response.verdict, "metrics": run.response.metrics()}


def bench_json(result: TuningResult) -> dict[str, object]:
    """The result JSON's ``baselines``: ``{method: {controller, source, model,
    plant_seconds, experiments, metrics, robustness, verdict, error}}``, the ZN-PID of the
    procedure as ``zn`` where it ran, and the relay experiment as ``relay`` (Ku, Tu, a, d,
    h). ``metrics`` holds each evaluation run and the bench's ``summary`` (load IAE and u
    noise also against the paper's PI's); ``verdict`` is :func:`~.verdicts.judge`'s on the
    same measurements as the paper's controllers (null where it gave no controller)."""
    paper = paper_entries(result)
    ref = summary(paper["PI"]) if "PI" in paper else None
    entries = dict(result.baselines)
    out: dict[str, object] = {}
    if result.relay is not None:
        out["relay"] = result.relay.to_json()
    for name, b in entries.items():
        c = b.controller
        rob = None
        if b.robustness is not None:
            rob = {**b.robustness.margins.to_json(), "duration": b.robustness.duration,
                   "step_index": b.robustness.step.index}
        out[name] = {
            "controller": {"equation": c.equation(), **c.params()} if c else None,
            "source": b.source, "model": b.model, "plant_seconds": b.plant_seconds,
            "experiments": [r.index for r in b.runs],
            "metrics": {"runs": [_run_entry(r) for _, r in b.evaluation],
                        "summary": summary(b, ref)},
            "robustness": rob,
            "verdict": b.verdict.to_json() if b.verdict is not None else None,
            "error": b.error}
    return out


def bench_rows(result: TuningResult) -> dict[str, dict[str, float | str | None]]:
    """The result JSON's ``bench``: the bench table's numbers (:func:`summary`) of the
    paper's PI and PI-Lead and of every method that gave a controller, by name."""
    paper = paper_entries(result)
    ref = summary(paper["PI"]) if "PI" in paper else None
    rows = {n: paper[n] for n in ("PI", "PI-Lead") if n in paper}
    rows.update((n, b) for n, b in result.baselines.items() if b.controller is not None)
    return {n: summary(b, ref) for n, b in rows.items()}
