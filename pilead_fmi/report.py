"""The result JSON of a session (docs/result-json.md documents it; :mod:`pilead_fmi.schema`
holds its layout): what a session leaves for machines, and what the tables
(:mod:`pilead_fmi.text`) and the figures (:mod:`pilead_fmi.figures`) are made from."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .analysis import phase_margin_deg, zeta_from_overshoot
from .schema import SCHEMA_VERSION, clean, step_key
from .session import PlantSetup, Run, Session
from .tuning import Robustness, TuningResult

__all__ = ["NON_REPRODUCIBLE", "lead_noise", "plant_json", "plant_time", "result_json",
           "robustness_json"]

NON_REPRODUCIBLE = ("session",)
"""Result fields that differ between a live session and its replay: the session block
(id, wall-clock start, wall time, the tool version that ran it)."""


def _run_json(run: Run) -> dict[str, Any]:
    r = run.response
    return {"index": run.index, "verdict": r.verdict, "reason": r.reason,
            "omega_osc": r.omega_osc, "growth": r.growth}


def result_json(result: TuningResult, session: Session, plant: dict[str, Any],
                extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The result JSON documented in docs/result-json.md (SI units; M and overshoot in percent)."""
    out: dict[str, Any] = {"schema_version": SCHEMA_VERSION, "tool_version": __version__}
    out.update(extra or {})
    out["plant"] = plant
    out["settings"] = result.settings.to_json()
    for part in RESULT_PARTS:
        out.update(part(result))
    out.update(_session_runs_json(result, session))
    return clean(out)


def _loop_gain_json(result: TuningResult) -> dict[str, Any]:
    """Section 2: the loop gain k (``Kp_bar``), where it came from, and its search."""
    if not result.loop_gain:
        return {}
    lg = result.loop_gain
    out: dict[str, Any] = {"Kp_bar": lg.value, "kp_bar_source": lg.source}
    if lg.x_ref is not None and lg.x_ref != result.settings.x_ref:
        out["tuning_x_ref"] = lg.x_ref  # the step the drive's linear range allowed
    if lg.reason:
        out["kp_bar_reason"] = lg.reason
    out["k_search"] = [{"Kp": r.experiment.controller.Kp, "M": r.response.overshoot_final,
                        "verdict": r.response.verdict, "index": r.index} for r in lg.runs]
    return out


def _ti_json(result: TuningResult) -> dict[str, Any]:
    """Step 1: Table 1, the ultimate point and Ti (eq. 3.2)."""
    if not result.ti_search:
        return {}
    u = result.ti_search
    return {"ti_search": [
        {"omega_pi": 1.0 / r.experiment.controller.Ti, "Ti": r.experiment.controller.Ti,
         "omega_osc": r.response.omega_osc if r.response.verdict != "none" else 0.0,
         **{k: v for k, v in _run_json(r).items() if k != "omega_osc"}}
        for r in u.runs],
        "omega_pi_bar": u.value, "omega_gc_bar": u.omega, "ti_backoffs": u.backed_off,
        "Ti": result.Ti}


def _gain_json(result: TuningResult) -> dict[str, Any]:
    """Step 2: M(Kp) and the Kp chosen, with the paper's estimate (eqs. 3.4-3.5)."""
    if not result.gain:
        return {}
    g = result.gain
    return {"kp_scan": [{"Kp": kp, "M": r.response.overshoot, "verdict": r.response.verdict,
                         "settled": r.response.settling_time_5 is not None, "index": r.index,
                         # what step 2 reads M(Kp) from (Fig. 7's branches; the rest: x)
                         "used": r.response.decays and r.response.settling_time_5 is not None}
                        for kp, r in g.points],
            "Kp": g.Kp, "M": g.M, "zeta": g.zeta, "phi_m_deg": g.phi_m_deg,
            "phi_m_note": "the paper's estimate from M by eqs. (3.4)-(3.5)",
            "gain_note": g.note}


def _lead_json(result: TuningResult) -> dict[str, Any]:
    """Step 3: the Lead run (the paper's, where none was run)."""
    lead_run = result.pi_lead or result.lead_paper
    if not lead_run:
        return {}
    return {"lead": {"tau": lead_run.tau, "alpha": lead_run.alpha, "K_L": lead_run.K_L}}


def _zn_json(result: TuningResult) -> dict[str, Any]:
    """The Ziegler-Nichols baseline: Ku, Tu, its PID (eq. 4.3) and its search."""
    if not result.zn:
        return {}
    z, pid = result.zn, result.pid
    return {"zn": {"Ku": z.value, "Tu": 2 * math.pi / z.omega, "Kp": pid.Kp, "Ti": pid.Ti,
                   "Td": pid.Td, "filter_order": pid.filter_order, "filter_hz": pid.filter_hz,
                   "search": [{"Kp": r.experiment.controller.Kp, **_run_json(r)}
                              for r in z.runs]}}


def _comparison_json(result: TuningResult) -> dict[str, Any]:
    """Section 4: the controllers, every comparison run's metrics, the Lead's noise and
    the measured margins of every final loop."""
    out: dict[str, Any] = {
        "controllers": {name: {"equation": c.equation(), **c.params()}
                        for name, c in (("PI", result.pi), ("PI-Lead", result.pi_lead),
                                        ("PID", result.pid)) if c is not None},
        "evaluation": [
            {"controller": name, "x_ref": run.experiment.x_ref,
             "disturbance": run.experiment.disturbance is not None, "index": run.index,
             "verdict": run.response.verdict, "metrics": run.response.metrics()}
            for name, run in result.evaluation]}
    noise = lead_noise(result)
    if noise:
        out["lead_noise"] = noise
    if result.robustness:
        out["robustness"] = {name: robustness_json(result, name, r)
                             for name, r in result.robustness.items()}
    return out


def _verdicts_json(result: TuningResult) -> dict[str, Any]:
    """The verdict on every controller, the one recommended, and how each loop's
    measurement went."""
    out: dict[str, Any] = {"verdicts": {n: v.to_json() for n, v in result.verdicts.items()}}
    if result.recommended is not None:
        out["recommended"] = result.recommended.to_json()
    if result.robustness_status:
        # Per loop: measured, not measured (no excitation the travel holds), or failed.
        out["robustness_status"] = dict(result.robustness_status)
    return out


def _relay_json(result: TuningResult) -> dict[str, Any]:
    """The relay that seeded the searches (docs/relay-seed.md), where it did."""
    return {"relay": relay_json(result)} if result.relay_seed is not None else {}


def relay_json(result: TuningResult) -> dict[str, Any]:
    """The relay that seeded the searches (docs/relay-seed.md): its amplitude d, hysteresis
    h, Ku, Tu and plant seconds, and where each search started from it; ``role`` "seed"
    says it only seeded them (the procedure decided as before)."""
    relay = result.relay_seed
    out = {"role": "seed", **relay.to_json()}
    out["seeds"] = [{"Ku": s.Ku, "omega": s.omega, "inv_ti": s.inv_ti, "omega_pi": s.omega_pi,
                     "step1_start": s.step1_start(), "zn_start": s.zn_start()}
                    for s in result.seeds]
    return out


def _bench_json(result: TuningResult) -> dict[str, Any]:
    """The tuning methods' bench (``--baselines``), where it ran (the seeding relay alone
    is no bench)."""
    if not result.baselines:
        return {}
    from .tuning.methods import bench_json, bench_rows

    return {"baselines": bench_json(result), "bench": bench_rows(result)}


def _session_runs_json(result: TuningResult, session: Session) -> dict[str, Any]:
    """Every experiment of the session, the parts that finished, and the plant time."""
    seconds, by_step = plant_time(session.runs)
    return {"runs": [
        {"index": r.index, "step": r.experiment.step,
         "controller": r.experiment.controller.params(), "x_ref": r.experiment.x_ref,
         "duration": r.experiment.duration, "ran": r.trace.n * r.trace.dt,
         "decided": r.trace.decided, "disturbance": r.experiment.disturbance is not None,
         "verdict": r.response.verdict,
         "reason": r.response.reason, "omega_osc": r.response.omega_osc,
         "growth": r.response.growth, "overshoot": r.response.overshoot}
        for r in session.runs],
        "completed_parts": dict(result.parts),
        "experiments": len(session.runs),
        "ticks": int(sum(r.trace.n for r in session.runs)),
        "plant_time": seconds, "experiments_by_step": by_step,
        "decisions": [msg for _, msg in session.notes]}


def guards_json(result: TuningResult) -> dict[str, Any]:
    """The paper's PI and Lead beside the ones run (docs/verdicts.md): ``lead_paper`` (the
    paper's Lead, with its loop predicted from the PI's measured one and whether it ran),
    ``lead_guard`` (the Lead run and why), ``pi_paper`` and ``room`` where the PI of step 2
    was given room."""
    out: dict[str, Any] = {}
    if result.lead_paper is not None:
        g = result.lead_guard
        c = result.lead_paper
        out["lead_paper"] = {"equation": c.equation(), **c.params(),
                             "run": result.pi_lead == c,
                             "predicted": g.paper_predicted.to_json() if g else None}
        if g is not None:
            out["lead_guard"] = {"adapted": g.adapted, "why": g.why, "run": g.chosen is not None,
                                 "predicted": g.predicted.to_json() if g.predicted else None}
    room = result.room
    if room is not None:
        out["room"] = {"Kp_paper": room.paper.Kp, "Kp": room.Kp, "M_branch": room.M_branch,
                       "why": room.why,
                       "predicted": room.predicted.to_json() if room.predicted else None}
    if result.pi_paper is not None:
        c = result.pi_paper
        out["pi_paper"] = {"equation": c.equation(), **c.params()}
        if result.pi_paper_robustness is not None:
            out["pi_paper"]["robustness"] = result.pi_paper_robustness.margins.to_json()
    return out


RESULT_PARTS = (_loop_gain_json, _ti_json, _gain_json, _lead_json, guards_json, _zn_json,
                _comparison_json, _verdicts_json, _relay_json, _bench_json)
"""The parts of :func:`result_json` from the result, in the order the JSON holds them."""


def plant_time(runs: Sequence[Run]) -> tuple[dict[str, float], dict[str, int]]:
    """The plant's seconds and the experiments of each step of the procedure, in the order
    the steps ran: what a slow FMU, or an engineer at a real axis, pays for."""
    seconds: dict[str, float] = {}
    count: dict[str, int] = {}
    for r in runs:
        step = step_key(r.experiment.step)
        seconds[step] = seconds.get(step, 0.0) + r.trace.n * r.trace.dt
        count[step] = count.get(step, 0) + 1
    return seconds, count


def robustness_json(result: TuningResult, name: str, r: Robustness) -> dict[str, Any]:
    """One loop's measured margins (docs/result-json.md: ``robustness``), with the
    paper's estimate from the overshoot beside them: for the PI the result's M and phi_m_deg
    (step 2, eqs. 3.4-3.5), for the others eqs. (3.4)-(3.5) on their step's overshoot."""
    d = r.margins.to_json()
    if name == "PI" and result.gain is not None:
        M, phi = result.gain.M, result.gain.phi_m_deg
    else:
        M = r.step.response.overshoot
        phi = phase_margin_deg(zeta_from_overshoot(M / 100.0))
    d.update({"duration": r.duration, "step_index": r.step.index, "M": M,
              "phi_m_from_M_deg": phi})
    return d


def lead_noise(result: TuningResult) -> dict[str, float] | None:
    """The noise the Lead adds to u at rest: its high-frequency gain is 1/alpha."""
    pairs: dict[str, list[float]] = {"PI": [], "PI-Lead": []}
    for name, run in result.evaluation:
        if name in pairs and run.experiment.disturbance is None:
            pairs[name].append(run.response.u_noise)
    if not pairs["PI"] or not pairs["PI-Lead"]:
        return None
    pi, lead = float(np.median(pairs["PI"])), float(np.median(pairs["PI-Lead"]))
    return {"u_noise_PI": pi, "u_noise_PI_Lead": lead, "ratio": lead / pi if pi else None}


def plant_json(setup: PlantSetup, start_values: dict[str, float]) -> dict[str, Any]:
    """The result JSON's ``plant``: the FMU's identity and the setup the session ran with."""
    info = setup.info
    return {"name": setup.name, "fmu": Path(info.get("path", "")).name,
            "sha256": info.get("sha256"), "fmi_version": info.get("fmi_version"),
            "token": info.get("token"), "start_values": start_values, **{
                k: v for k, v in setup.to_json().items() if k not in ("info", "name", "notes")}}


