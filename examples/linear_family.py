"""The family measurement of issue 8: the procedure on linear type-one plants of our own
drawing, with the loop gain k found (no kp0), against the exact values of the sampled loop.

    .venv/bin/python examples/linear_family.py [--plants 24] [--seed 8] [--jobs 2]
        [--u-range LO,HI] [--json PATH]

Each plant is G(s) = K exp(-s tau) / (s (T s + 1)) on the built-in linear servo (model
``linear_servo``), drawn log-uniformly with K 0.01-5 m/(V s), T 2-100 ms and tau 0.5-30 ms
(whole samples of 1e-4 s), a quarter of them (seeded) with uniform sensor noise of
2-20 um. The drive's range is given as +-10 V (``u_range``, ``--u-range``): the loop gain k
is found from it, as on a vendor FMU that declares its range. The linear servo does not
clip at that range, though a drive would: where a search's oscillation commands u beyond
it, the procedure reads a saturated limit cycle (see the summary's note).
``pilead_fmi.api.tune`` runs the paper's procedure, the ZN baseline and the comparison on
each (robustness off: the margins here are the exact ones); ``tests/groundtruth.py`` gives
the exact ultimate points of the sampled loop (1/Ti_bar and omega_gc_bar at the k the
procedure ended with, Ku and Tu) and the exact phase margins of the tuned PI and PI-Lead
loops.

Prints a table a plant and a summary: how many complete, the worst error of each ultimate
quantity, the phase margins' range. Exit 0 always (a measurement, not a test).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import importlib.util
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DT = 1e-4
U_RANGE = (-10.0, 10.0)
"""The drive's range, V (default): only what the tool knows of it; the servo does not clip."""


def groundtruth() -> Any:
    """tests/groundtruth.py, imported by its path (the tests are no package)."""
    spec = importlib.util.spec_from_file_location("groundtruth", ROOT / "tests" / "groundtruth.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def draw(n: int, seed: int) -> list[dict[str, float]]:
    """The family: n plants, log-uniform in the ranges of issue 8, n // 4 of them noisy."""
    rng = np.random.default_rng(seed)

    def log_uniform(lo: float, hi: float) -> float:
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    noisy = set(rng.choice(n, size=n // 4, replace=False).tolist())
    plants = []
    for i in range(n):
        K, T = log_uniform(0.01, 5.0), log_uniform(2e-3, 0.1)
        tau = round(log_uniform(0.5e-3, 30e-3) / DT) * DT
        plants.append({"plant": i, "K": K, "T": T, "tau": tau,
                       "noise": log_uniform(2e-6, 2e-5) if i in noisy else 0.0})
    return plants


def measure(plant: dict[str, Any]) -> dict[str, Any]:
    """Tune one plant and compare with the exact sampled loop (in a worker process)."""
    import logging

    from pilead_fmi import PlantSpec, TuningSettings, api
    from pilead_fmi.control import Controller
    from pilead_fmi.errors import PileadError
    from pilead_fmi.tuning import lead

    logging.getLogger("pilead_fmi").setLevel(logging.ERROR)  # the table says what matters
    gt = groundtruth()
    K, T, tau = plant["K"], plant["T"], plant["tau"]
    spec = PlantSpec(model="linear_servo", u_range=plant["u_range"],
                     params={"gain": K, "lag": T, "dead_time": tau,
                             "noise_amplitude": plant["noise"]})
    st = TuningSettings(seed=int(plant["plant"]), robustness="off",
                        relay=plant.get("relay", "on"))
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as logs:
        try:
            r = api.tune(spec, st, log="off", log_dir=logs, plots=False, progress=False,
                         isolate=False).result
        except PileadError:  # what ran is kept: the session's result.json says what
            r = json.loads(next(Path(logs).glob("*/result.json")).read_text())
    out: dict[str, Any] = {**plant, "wall": time.monotonic() - t0,
                           "completed": bool(r.get("completed")),
                           "parts": r.get("completed_parts", {}), "error": r.get("error"),
                           "Kp_bar": r.get("Kp_bar"), "kp_bar_source": r.get("kp_bar_source"),
                           "gain_note": r.get("gain_note"), "Kp": r.get("Kp"), "M": r.get("M"),
                           "Ti": r.get("Ti"), "plant_time": r.get("plant_time")}
    errors: dict[str, float] = {}
    kbar = r.get("Kp_bar")
    if r.get("omega_pi_bar") and kbar:
        w, osc = gt.ultimate(lambda w: Controller.pi(kbar, 1.0 / w), 1e-2, 1e5, K, T, tau)
        errors["1/Ti_bar"] = r["omega_pi_bar"] / w - 1
        errors["omega_gc_bar"] = r["omega_gc_bar"] / osc - 1
    zn = r.get("zn") or {}
    if zn.get("Ku"):
        ku, wu = gt.ultimate(Controller.p, 1e-2, 1e8, K, T, tau)
        errors["Ku"] = zn["Ku"] / ku - 1
        errors["Tu"] = zn["Tu"] / (2 * math.pi / wu) - 1
    out["errors"] = errors
    if r.get("Kp") and r.get("Ti"):
        out["pm_pi"] = gt.phase_margin(Controller.pi(r["Kp"], r["Ti"]), K, T, tau)
        out["pm_pilead"] = gt.phase_margin(lead(r["Kp"], r["Ti"], st), K, T, tau)
    return out


QUANTITIES = ("1/Ti_bar", "omega_gc_bar", "Ku", "Tu")


def table(rows: list[dict[str, Any]]) -> str:
    head = ("#", "K [m/(V s)]", "T [ms]", "tau [ms]", "T/tau", "noise [um]", "k [V/m]",
            "done", *(f"{q} [%]" for q in QUANTITIES), "PM PI", "PM PI-Lead", "note")
    lines = []
    for r in rows:
        e = r["errors"]
        note = r["error"] or r["gain_note"] or ""
        lines.append((str(r["plant"]), f"{r['K']:.3g}", f"{1e3 * r['T']:.3g}",
                      f"{1e3 * r['tau']:.3g}", f"{r['T'] / r['tau']:.3g}",
                      f"{1e6 * r['noise']:.3g}" if r["noise"] else "-",
                      f"{r['Kp_bar']:.4g}" if r["Kp_bar"] else "-",
                      "yes" if r["completed"] else "NO",
                      *(f"{100 * e[q]:+.2f}" if q in e else "-" for q in QUANTITIES),
                      f"{r['pm_pi']:.1f}" if "pm_pi" in r else "-",
                      f"{r['pm_pilead']:.1f}" if "pm_pilead" in r else "-",
                      note[:70]))
    widths = [max(len(h), *(len(ln[i]) for ln in lines)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:>{w}}}" for w in widths[:-1]) + "  {}"
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths))]
                     + [fmt.format(*ln) for ln in lines])


def summary(rows: list[dict[str, Any]]) -> str:
    n = len(rows)
    done = [r for r in rows if r["completed"]]
    parts = {p: sum(bool(r["parts"].get(p)) for r in rows) for p in ("pilead", "zn",
                                                                     "comparison")}
    out = [f"{len(done)} of {n} complete (pilead {parts['pilead']}, zn {parts['zn']}, "
           f"comparison {parts['comparison']}); the loop gain k found on "
           f"{sum(r['kp_bar_source'] == 'found' for r in rows)}; "
           f"{sum(bool(r['noise']) for r in rows)} with sensor noise"]
    for q in QUANTITIES:
        errs = [(abs(r["errors"][q]), r["plant"], r["errors"][q]) for r in rows
                if q in r["errors"]]
        if errs:
            worst, i, signed = max(errs)
            mean = sum(e for e, _, _ in errs) / len(errs)
            out.append(f"  {q:<13} worst {100 * signed:+.3f} % (plant {i}), mean |error| "
                       f"{100 * mean:.3f} %, over {len(errs)} plants")
    for key, name in (("pm_pi", "PI"), ("pm_pilead", "PI-Lead")):
        pms = [r[key] for r in rows if key in r]
        if pms:
            out.append(f"  phase margin of the tuned {name:<8} {min(pms):.1f} to {max(pms):.1f} "
                       f"deg (median {float(np.median(pms)):.1f}) over {len(pms)} plants")
    lo, hi = rows[0]["u_range"]
    out.append(f"  the drive's range as given: [{lo:g}, {hi:g}] V (the servo does not clip: a "
               "run whose u leaves it is read as the drive's limit cycle only where a run "
               "further on does not grow)")
    notes = [r for r in rows if r["gain_note"]]
    if notes:
        out.append(f"  a marginal gain noted on {len(notes)}: plants "
                   f"{', '.join(str(r['plant']) for r in notes)}")
    for r in rows:
        if not r["completed"]:
            out.append(f"  plant {r['plant']} did not complete: {r['error']}")
    wall = sum(r["wall"] for r in rows)
    plant_time = sum(sum((r["plant_time"] or {}).values()) for r in rows)
    out.append(f"  {wall:.0f} s of wall time in the workers, {plant_time:.0f} s of plant time")
    return "\n".join(out)


def _pair(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"give LO,HI, not {text!r}") from None
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"needs LO < HI, got {text!r}")
    return lo, hi


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--plants", type=int, default=24, help="how many plants (default 24)")
    p.add_argument("--seed", type=int, default=8, help="the family's seed (default 8)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--u-range", type=_pair, default=U_RANGE, metavar="LO,HI",
                   help="the drive's range the tool is told, V (default -10,10)")
    p.add_argument("--relay", choices=("on", "off"), default="on",
                   help="the relay's seed of the searches (default on; docs/relay-seed.md)")
    p.add_argument("--json", metavar="PATH", help="also write every row as JSON")
    args = p.parse_args(argv)
    if args.plants < 1 or args.jobs < 1:
        p.error("--plants and --jobs must be at least 1")
    plants = [{**p, "u_range": args.u_range, "relay": args.relay}
              for p in draw(args.plants, args.seed)]
    t0 = time.monotonic()
    with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(measure, plants))
    print(table(rows))
    print()
    print(summary(rows))
    print(f"  {time.monotonic() - t0:.0f} s with {args.jobs} workers")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
