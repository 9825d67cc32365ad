"""Plant time on a family of nonlinear and awkward axes (issue 22): the whole ``tune``, with
its defaults (robustness full), on plants of kinds the linear family (linear_family.py)
never has, with and without the relay's seed, in one run.

    .venv/bin/python examples/nonlinear_family.py [--relay on,off] [--plants a,b,...]
        [--jobs 2] [--json PATH]

The plants are our C models (models/, tests/models/) and the pythonfmu vendor FMUs
(tests/vendor/), built as the tests build them (into a private cache; the vendor FMUs
need pythonfmu, ``pip install -e '.[test]'``):

- ``friction``: the built-in voice-coil actuator with four times its Coulomb and static
  friction (F_c 0.2 N, F_s 0.32 N: stick-slip at the P loop's small swings);
- ``two-mass``: tests/models/two_mass, a motor-side antiresonance at 400 rad/s below a
  resonance at 600 rad/s (damping 0.03), T 20 ms;
- ``clipping``: tests/models/clipping_drive, a drive that clips at 3 V inside its declared
  +-10 V (the tool knows only the declared range);
- ``dead-time``: tests/models/dead_time_lag, dead time 4x the lag (16 over 4 ms), in mm;
- ``dc-servo``: tests/vendor/dc_servo.py, a DC motor with an encoder, in rad;
- ``leadscrew``: tests/vendor/leadscrew_axis.py, a lead-screw axis in mm whose +-24 V
  drive slews at 1500 V/s.

Prints a row a plant and relay setting: plant seconds by step, experiments, whether the
tune completed, the recommended controller and its verdict. Exit 0 always (a measurement,
not a test).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
TESTS = ROOT / "tests"

PLANTS: dict[str, dict[str, Any]] = {
    "friction": {"model": "vcm_actuator", "params": {"F_c": 0.2, "F_s": 0.32}},
    "two-mass": {"c_model": "two_mass", "input": "u", "output": "y",
                 "params": {"gain": 0.15, "lag": 0.02, "w_anti": 400.0, "zeta_anti": 0.03,
                            "w_res": 600.0, "zeta_res": 0.03, "dead_time": 0.0005}},
    "clipping": {"c_model": "clipping_drive", "input": "command", "output": "position",
                 "true_output": "position_true", "params": {"clip": 3.0}},
    "dead-time": {"c_model": "dead_time_lag", "input": "u", "output": "y",
                  "params": {"lag": 0.004, "dead_time": 0.016},
                  "settings": {"x_ref": 9.0, "compare_steps": (5.0, 10.0, 15.0),
                               "compare_x_ref": 10.0}},
    "dc-servo": {"vendor": ("dc_servo", "DCServo"), "input": "drive.u_cmd",
                 "output": "encoder.angle", "true_output": "shaft.angle",
                 "seed_param": "sensor.seed",
                 "settings": {"x_ref": 0.5, "compare_steps": (0.25, 0.5, 0.75),
                              "compare_x_ref": 0.5}},
    "leadscrew": {"vendor": ("leadscrew_axis", "LeadscrewAxis"), "input": "Drive.VoltageCommand",
                  "output": "Axis.Position", "true_output": "Axis.PositionTrue",
                  "settings": {"x_ref": 29.0, "compare_steps": (25.0, 29.0, 33.0),
                               "compare_x_ref": 29.0}},
}
"""The family: how each plant is built, wired and set (what a user would give)."""

STEPS = ("relay", "loop_gain", "step_1", "step_2", "zn", "comparison", "disturbance",
         "robustness")


def build(name: str, cache: Path) -> str | None:
    """The plant's FMU file (None: a built-in model), built into ``cache``."""
    p = PLANTS[name]
    if "c_model" in p:
        from pilead_fmi.build import build_fmu

        return str(build_fmu(str(TESTS / "models" / p["c_model"]), 2).path)
    if "vendor" in p:
        module, cls = p["vendor"]
        out = cache / "vendor"
        fmu = out / f"{cls}.fmu"
        if not fmu.is_file():
            out.mkdir(parents=True, exist_ok=True)
            done = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f",
                                   str(TESTS / "vendor" / f"{module}.py"), "-d", str(out)],
                                  capture_output=True, text=True, timeout=300, cwd=out)
            if done.returncode != 0 or not fmu.is_file():
                raise SystemExit(f"pythonfmu could not export tests/vendor/{module}.py "
                                 f"(pip install -e '.[test]'):\n{done.stdout}{done.stderr}")
        return str(fmu)
    return None


def measure(job: dict[str, Any]) -> dict[str, Any]:
    """Tune one plant with the relay on or off (in a worker process)."""
    import logging

    from pilead_fmi import PlantSpec, TuningSettings, api
    from pilead_fmi.errors import PileadError

    logging.getLogger("pilead_fmi").setLevel(logging.ERROR)  # the table says what matters
    p = PLANTS[job["plant"]]
    wiring = {k: p[k] for k in ("input", "output", "true_output", "seed_param") if k in p}
    spec = PlantSpec(fmu=job["fmu"], **wiring, params=p.get("params", {})) if job["fmu"] \
        else PlantSpec(model=p["model"], params=p.get("params", {}))
    st = TuningSettings(relay=job["relay"], **p.get("settings", {}))
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as logs:
        try:
            r = api.tune(spec, st, log="off", log_dir=logs, plots=False,
                         progress=False).result
        except PileadError:  # what ran is kept: the session's result.json says what
            found = list(Path(logs).glob("*/result.json"))
            r = json.loads(found[0].read_text()) if found else {}
    rec = r.get("recommended") or {}
    name = rec.get("controller")
    verdict = (r.get("verdicts") or {}).get(name, {}).get("verdict") if name else None
    return {**job, "wall": time.monotonic() - t0, "completed": bool(r.get("completed")),
            "plant_time": r.get("plant_time") or {}, "experiments": r.get("experiments"),
            "recommended": name, "verdict": verdict, "error": r.get("error")}


def table(rows: list[dict[str, Any]]) -> str:
    """A row a plant and relay setting; plant seconds by step, their sum, experiments."""
    head = ("plant", "relay", *STEPS, "total [s]", "exp", "done", "recommended", "verdict")
    lines = []
    for r in rows:
        t = r["plant_time"]
        lines.append((r["plant"], r["relay"],
                      *(f"{t[s]:.2f}" if s in t else "-" for s in STEPS),
                      f"{sum(t.values()):.1f}", str(r["experiments"] or "-"),
                      "yes" if r["completed"] else "NO", r["recommended"] or "none",
                      r["verdict"] or "-"))
    widths = [max(len(h), *(len(ln[i]) for ln in lines)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:>{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths))]
                     + [fmt.format(*ln) for ln in lines])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--relay", default="off,on",
                   help="the relay settings to run, in order (default off,on)")
    p.add_argument("--plants", default=",".join(PLANTS),
                   help=f"which plants (default all: {','.join(PLANTS)})")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--json", metavar="PATH", help="also write every row as JSON")
    args = p.parse_args(argv)
    names = [n for n in args.plants.split(",") if n]
    relays = [r for r in args.relay.split(",") if r]
    bad = [n for n in names if n not in PLANTS] + [r for r in relays if r not in ("on", "off")]
    if bad or args.jobs < 1:
        p.error(f"unknown plant or relay setting: {', '.join(bad)}" if bad else
                "--jobs must be at least 1")
    if "PILEAD_FMI_CACHE" not in os.environ:  # the FMUs built here stay out of the user's
        os.environ["PILEAD_FMI_CACHE"] = tempfile.mkdtemp(prefix="pilead-fmi-family-")
    cache = Path(os.environ["PILEAD_FMI_CACHE"])
    fmus = {n: build(n, cache) for n in names}
    jobs = [{"plant": n, "relay": r, "fmu": fmus[n]} for n in names for r in relays]
    t0 = time.monotonic()
    with concurrent.futures.ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(measure, jobs))
    print(table(rows))
    for r in rows:
        if r["error"]:
            print(f"  {r['plant']} (relay {r['relay']}): {r['error'][:160]}")
    print(f"  {time.monotonic() - t0:.0f} s with {args.jobs} workers")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
