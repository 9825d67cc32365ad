"""The command line: thin commands over the library.

Exit codes (the same for every command): 0 success; 1 batch criteria failed; 2 usage or
input error; 3 the work could not finish (the procedure cannot conclude, the FMU failed);
4 tune finished but recommends no controller whose verdict is ok.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import dataclasses
import errno
import json
import logging
import math
import os
import re
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from . import __version__
from .errors import (
    CANNOT_FINISH,
    INTERRUPTED,
    NOT_OK,
    OUTPUT_CLOSED,
    TERMINATED,
    USAGE,
    InputError,
    PileadError,
    Terminated,
    printable,
    terminate_raises,
)
from .vocabulary import KP_SCANS, LOG_LEVELS

EPILOG = """exit codes: 0 success, 1 batch criteria failed, 2 usage or input error,
3 the work could not finish (procedure cannot conclude, FMU failed or crashed),
4 tune finished but no controller it recommends is ok (see its verdicts),
130/143 interrupted (Ctrl-C, SIGTERM), 141 stdout's reader left (| head); what ran is kept"""


def _numbers(text: str, form: str, count: int | None = None) -> tuple[float, ...]:
    """Finite numbers separated by commas (``count`` of them, where given)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if not values or (count is not None and len(values) != count):
        raise argparse.ArgumentTypeError(f"{text!r} is not {form}")
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite numbers")
    return values


def _pair(text: str) -> tuple[float, float]:
    lo, hi = _numbers(text, "two numbers LO,HI", 2)
    return lo, hi


def _positions(text: str) -> tuple[float, ...]:
    return _numbers(text, "numbers X1,X2,...")


def _words(text: str) -> tuple[str, ...]:
    words = tuple(w.strip() for w in text.split(",") if w.strip())
    if not words:
        raise argparse.ArgumentTypeError("expected names M1,M2,...")
    return words


def _gain(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither a number nor auto") from None


def _param(text: str) -> tuple[str, float | bool]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    if value.lower() in ("true", "false"):  # a Boolean parameter
        return name, value.lower() == "true"
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: the value must be a number, or true or "
                                         "false") from None


class Parser(argparse.ArgumentParser):
    """argparse that exits with our usage code 2 and one line, and reads a value that starts
    with a minus and a digit as a value: ``--u-range -24,24``, ``--x-ref -2.5e-3``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # Python 3.14's rule (no option of ours looks like a number); 3.11-3.13 took only
        # plain negative numbers for values, so "-24,24" was an unknown option.
        self._negative_number_matcher = re.compile(r"-\.?\d")

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(USAGE, f"{self.prog}: error: {message} (see --help)\n")


def _plant_options(p: argparse.ArgumentParser) -> None:
    """The fields of :class:`~pilead_fmi.wiring.PlantSpec`, one option each (dest = field);
    no defaults here: the spec has them."""
    g = p.add_argument_group("plant (default: the built-in voice-coil actuator)")
    g.add_argument("--fmi", type=int, choices=(2, 3),
                   help="FMI version of the built-in plant's FMU (default 2)")
    g.add_argument("--model",
                   help="built-in model: vcm_actuator (default) or linear_servo")
    g.add_argument("--fmu", help="an FMU (FMI 2.0 or 3.0, Co-Simulation or Model Exchange) "
                   "instead of the built-in")
    g.add_argument("--interface", choices=("auto", "cs", "me"),
                   help="the FMU's interface to run: cs (Co-Simulation), me (Model Exchange, "
                        "integrated here by RK4) or auto (default: Co-Simulation where the FMU "
                        "has it)")
    g.add_argument("--me-substeps", type=int, metavar="N",
                   help="RK4 sub-steps per tick of a Model Exchange FMU (default 4)")
    g.add_argument("--dt", type=float, metavar="SECONDS",
                   help="the loop's tick (default 1e-4 s, 10 kHz): a coarser one where an "
                        "FMU cannot take 1e-4 s, e.g. --dt 1e-3 for one that declares 1 ms")
    g.add_argument("--input", metavar="NAME", help="the FMU's control input u")
    g.add_argument("--output", metavar="NAME", help="the FMU's measured position y")
    g.add_argument("--disturbance", metavar="NAME",
                   help="the FMU's disturbance force input, which the press of Fig. 9 drives")
    g.add_argument("--record", action="append", metavar="NAME",
                   help="a further FMU output to record (repeatable)")
    g.add_argument("--contact", metavar="NAME",
                   help="a Boolean output that flags end-stop contact")
    g.add_argument("--param", dest="params", action="append", type=_param,
                   metavar="NAME=VALUE",
                   help="start value of an FMU parameter, dotted names as they are (motor.J); "
                        "true or false for a Boolean (repeatable)")
    g.add_argument("--u-ff", type=float, metavar="U",
                   help="constant feed-forward u (default: the built-in plant's gravity "
                        "compensation; 0 for another FMU)")
    g.add_argument("--travel", type=_pair, metavar="MIN,MAX",
                   help="travel range of the output, for the safety envelope (default: the "
                        "plant's stroke or its output's declared min/max)")
    g.add_argument("--x0", type=float, metavar="X",
                   help="the rest position, from which every step starts (default: the "
                        "built-in plant's; the output at the start for an FMU file)")
    g.add_argument("--u-range", type=_pair, metavar="LO,HI",
                   help="the drive's range of u (overrides the input's declared min/max): "
                        "the effort table's saturated fraction and the loop gain found by "
                        "--kp0 auto use it; u is not clipped (the drive does that)")
    g.add_argument("--true-output", metavar="NAME",
                   help="the FMU output that is the true position, recorded as y_true")
    g.add_argument("--seed-param", metavar="NAME",
                   help="the FMU parameter each experiment's noise seed goes to (--seed)")


def _process_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("the FMU's process")
    g.add_argument("--fmu-timeout", type=float, metavar="SECONDS", default=60.0,
                   help="an FMU call (or the loop between two ticks) that makes no progress "
                        "for this long counts as hung: its process is killed and the session "
                        "ends with what it finished (default 60)")
    g.add_argument("--in-process", action="store_true",
                   help="run the FMU in this process instead of a supervised child (a crash "
                        "of the FMU then ends the tool, and its prints reach stdout)")


def _tuning_options(p: argparse.ArgumentParser, steps: bool = True) -> None:
    """The procedure's options; without ``steps`` (zn) none of those only steps 1-3 and the
    PI / PI-Lead comparison read, so that zn refuses them rather than ignore them."""
    g = p.add_argument_group("procedure (SI units, the paper's symbols)")
    g.add_argument("--kp0", type=_gain, metavar="K|auto",
                   help="the loop gain k = Kp_bar of Section 2, in the input's unit per the "
                        "output's (V/m on the built-in actuator), from which steps 1, 2 "
                        "and the ZN search start; auto finds it from P step responses (the "
                        "gain with a 10 %% overshoot; needs the input's range). Default: 300 "
                        "on the built-in actuator (the paper's), auto on every other plant")
    if steps:
        g.add_argument("--ti0", type=float, help="first integrator time Ti0 in s (default 0.1)")
        g.add_argument("--ti-factor", type=float, help="Ti is divided by this per step-1 run "
                       "(default 1.25)")
        g.add_argument("--kp-factor", type=float, help="Kp step factor of step 2 (default 1.15)")
        g.add_argument("--kp-range", type=_pair, metavar="LO,HI",
                       help="step 2 scans Kp_bar x [LO, HI] (default 0.1,10)")
        g.add_argument("--kp-scan", choices=KP_SCANS,
                       help="step 2 stops scanning down once the choice is certain (auto, "
                            "default) or scans the whole of Fig. 7 (full)")
        g.add_argument("--overshoot-target", type=float, metavar="M",
                       help="the overshoot step 2 aims at, in %% (default 35, eq. 3.3a)")
        g.add_argument("--overshoot-band", type=_pair, metavar="LO,HI",
                       help="the overshoot band of step 2, in %% (default 30,40)")
        g.add_argument("--alpha", type=float,
                       help="the Lead's alpha of eq. (3.7): its zero over its pole "
                            "(default 0.1)")
        g.add_argument("--lead-decades", type=float, metavar="D",
                       help="where the Lead's zero goes: tau = Ti / 10^(D - 0.5), decades "
                            "above 1/Ti (default 1.5, tau = Ti/10)")
    g.add_argument("--x-ref", type=float, metavar="X",
                   help="the reference position x_ref of the tuning runs, absolute: each step "
                        "goes from the rest position x0 to it (default 0.009 m)")
    g.add_argument("--zn-x-ref", type=float, metavar="X",
                   help="the reference position of the ZN runs (default --x-ref)")
    if steps:
        g.add_argument("--compare-steps", type=_positions, metavar="X1,X2,...",
                       help="the reference positions of the PI / PI-Lead comparison, Fig. 8 "
                            "(default 0.005,0.01,0.015 m)")
    g.add_argument("--compare-x-ref", type=float, metavar="X",
                   help="the reference position of Figs. 9 and 10 and of the robustness runs "
                        "(default 0.01 m)")
    g.add_argument("--pid-filter-hz", type=float, metavar="HZ",
                   help="the ZN-PID's Butterworth filter of the derivative (default 1000 Hz)")
    g.add_argument("--seed", type=int, help="session seed of the sensor noise (default 0; on "
                   "an FMU file it goes to --seed-param)")
    g.add_argument("--disturbance-force", type=float, metavar="F",
                   help="the press of Fig. 9 on the disturbance input, in its unit (negative: "
                        "down; default half the weight on the built-in actuator, else none)")
    g.add_argument("--permanent-band", type=_pair, metavar="LO,HI",
                   help="growth per cycle read as a permanent oscillation (default 0.95,1.05)")
    g.add_argument("--baselines", type=_words, metavar="M1,M2,...",
                   help="the tuning methods run beside the paper's, each evaluated as its "
                        "controllers: zn (default), relay (ZN-PID, Tyreus-Luyben PI, a PI for "
                        "45 deg from the relay's point), simc, amigo, fr (a closed-loop "
                        "frequency-response PI for 60 deg), a method's own name (relay-tl), "
                        "or all; see docs/methods.md")
    g.add_argument("--robustness", choices=("full", "quick", "off"),
                   help="measure pm, gm, Ms and the delay margin of every final loop with a "
                        "multisine at the plant input: full (default, about 30 s of plant "
                        "time on the built-in actuator), quick (a coarser grid and fewer "
                        "periods, for batch) or off")


def _output_options(p: argparse.ArgumentParser, log: bool = True) -> None:
    g = p.add_argument_group("output")
    if log:
        g.add_argument("--config", metavar="FILE.toml",
                       help="the plant and settings from a file with the fields of a batch "
                            "matrix's [scenario] (its checks, its errors with the line); the "
                            "options given here override it")
        g.add_argument("--log", choices=LOG_LEVELS,
                       help="MCAP session log: every tick (full, default), experiments and "
                            "decisions only (summary), or none")
    g.add_argument("--log-dir", default="logs", help="folder of the session folders (logs)")
    g.add_argument("--json", metavar="PATH", help="also write the result JSON here ('-': stdout, "
                   "and no tables)")
    g.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    g.add_argument("--figures", default="png", metavar="FORMAT",
                   help="the figures' files: png (default), svg or pdf, or several "
                        "comma-separated (png,svg)")
    g.add_argument("--dpi", type=float, default=110.0,
                   help="the PNGs' resolution in dots per inch (default 110; 300 for print)")
    g.add_argument("--no-report", action="store_true",
                   help="skip report.html (the session's page for a browser)")
    _quiet(g)


def _quiet(g: Any) -> None:
    g.add_argument("-q", "--quiet", action="store_true",
                   help="no progress on stderr (default: a status line on a terminal, else a "
                        "line per experiment)")


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="pilead-fmi", epilog=EPILOG,
               description="Model-free PI-Lead tuning of a motion axis by the ultimate "
                           "sensitivity principle (Ruderman 2026), on an FMU plant at 10 kHz, "
                           "with the Ziegler-Nichols baseline, recorded to MCAP.")
    p.add_argument("--version", action="version", version=f"pilead-fmi {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    t = sub.add_parser("tune", epilog=EPILOG, help="the main job: steps 1-3, ZN and comparison",
                       description="Run the paper's three steps (integrator time, gain, Lead), "
                                   "the Ziegler-Nichols baseline and the Section 4 comparison; "
                                   "print Table 1, M(Kp), the controllers and the metrics; write "
                                   "logs/<session>/ with result.json, session.mcap and plots.")
    _plant_options(t)
    _process_options(t)
    _tuning_options(t)
    _output_options(t)

    z = sub.add_parser("zn", epilog=EPILOG, help="the Ziegler-Nichols baseline alone",
                       description="Find Ku and Tu with P control, build the ZN PID of eq. (4.3)"
                                   " and run its step response.")
    _plant_options(z)
    _process_options(z)
    _tuning_options(z, steps=False)
    _output_options(z)

    r = sub.add_parser("replay", epilog=EPILOG, help="re-run the procedure on a session log",
                       description="Run the same procedure on a recorded session (no FMU), or "
                                   "with --against drive an FMU open loop with the recorded u(t) "
                                   "and compare its output with the log.")
    r.add_argument("log_file", metavar="LOG.mcap")
    r.add_argument("--against", dest="fmu", metavar="FMU",
                   help="check this plant FMU against the log")
    r.add_argument("--input", help="input of the --against FMU (default: the log's)")
    r.add_argument("--output", help="output of the --against FMU (default: the log's)")
    r.add_argument("--disturbance", help="disturbance input of the --against FMU")
    r.add_argument("--param", dest="params", action="append", type=_param,
                   metavar="NAME=VALUE",
                   help="start value of an --against FMU parameter (repeatable)")
    r.add_argument("--fmu-timeout", type=float, metavar="SECONDS", default=60.0,
                   help="with --against: an FMU call that makes no progress for this long "
                        "counts as hung (default 60)")
    r.add_argument("--permanent-band", type=_pair, metavar="LO,HI",
                   help="re-analyse with another permanent-oscillation band")
    r.add_argument("--json", metavar="PATH", help="write the result JSON (with --against: the "
                   "fit per experiment) here ('-': stdout, and no tables)")
    r.add_argument("--log", choices=("summary", "off"), default="summary",
                   help="MCAP log of the replay itself: experiments and decisions (summary, "
                        "default) or none")
    r.add_argument("--log-dir", default="logs", help="where replay writes its session folder")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    _quiet(r)

    i = sub.add_parser("inspect", epilog=EPILOG, help="show an FMU's interface and variables",
                       description="FMI version, token or GUID, interfaces, inputs, outputs and "
                                   "parameters with units, start, min, max and description.")
    i.add_argument("fmu", metavar="FMU", help="an FMU file, or a built-in plant by name "
                   "(vcm_actuator, linear_servo)")
    i.add_argument("--json", action="store_true", help="print JSON")

    b = sub.add_parser("build-fmu", epilog=EPILOG, help="build the built-in FMUs from C source",
                       description="Compile the built-in models into FMI 2.0 and 3.0 "
                                   "co-simulation FMUs with $CC (else cc); print their paths.")
    b.add_argument("--model", action="append", help="model name (default: all built-in models)")
    b.add_argument("--fmi", type=int, choices=(2, 3), action="append",
                   help="FMI version (default: 2 and 3)")
    b.add_argument("--force", action="store_true", help="rebuild even if cached")
    b.add_argument("--json", action="store_true",
                   help="print [{model, fmi_version, path, built}]")

    n = sub.add_parser("bench", epilog=EPILOG, help="measure the loop's speed",
                       description="10 s of simulated time of a PI loop on the built-in "
                                   "actuator's FMI 2.0 FMU through each path, median of 5.")
    n.add_argument("--json", metavar="PATH", help="write the numbers as JSON ('-': stdout)")
    n.add_argument("--repeat", type=int, default=5, help="repetitions (median is reported)")
    n.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per path")
    n.add_argument("--no-tune", action="store_true",
                   help="leave out the whole `tune` from the command line (3 runs)")
    n.add_argument("--batch", action="store_true",
                   help="also time `batch --jobs 2` against `--jobs 1` on 4 default tunes")

    _export_parser(sub)

    h = sub.add_parser("report", epilog=EPILOG, help="write a session's report.html",
                       description="Write report.html for a session: its folder, its "
                                   "result.json or its session.mcap (the interactive step "
                                   "plots need a full log). One self-contained file: the "
                                   "tables, the figures, the decisions, the plant.")
    h.add_argument("session", metavar="SESSION")
    h.add_argument("-o", "--out", metavar="PATH",
                   help="where to write it (default: report.html in the session folder)")

    m = sub.add_parser("batch", epilog=EPILOG, help="run a TOML matrix of co-simulations",
                       description="Expand a scenario matrix and run every scenario in its own "
                                   "child process, locally or on a Dask cluster; write summary "
                                   "JSON, CSV, Markdown and JUnit XML.")
    m.add_argument("matrix", metavar="MATRIX.toml")
    m.add_argument("--jobs", type=int, default=1,
                   help="parallel slots on this machine, each a long-lived child process "
                        "(default 1)")
    m.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing dask.distributed cluster (tcp://HOST:PORT) "
                        "instead; --out must be a path the workers share")
    m.add_argument("--out", default="batch-out", help="output folder (default batch-out)")
    m.add_argument("--timeout", type=float, default=600.0,
                   help="seconds per scenario before its process is killed (default 600)")
    m.add_argument("--log", choices=LOG_LEVELS,
                   help="the session log of every scenario, overriding the matrix")
    m.add_argument("--max-scenarios", type=int, default=10_000, metavar="N",
                   help="refuse a matrix that expands to more scenarios (default 10000)")
    m.add_argument("--connect-timeout", type=float, default=30.0, metavar="SECONDS",
                   help="with --scheduler: how long the scheduler may take to answer and to "
                        "show a worker (default 30)")
    m.add_argument("--json", action="store_true", help="print the summary JSON on stdout")
    return p


def _limits(text: str) -> str | tuple[float, float]:
    return text if text in ("drive", "none") else _numbers(text, "drive, none or LO,HI", 2)


def _export_parser(sub: Any) -> None:
    e = sub.add_parser("export", epilog=EPILOG, help="a session's controller for the drive: "
                       "JSON, C, controller FMU, SSP",
                       description="Discretise a session's controller at the drive's rate "
                                   "(Tustin, as the tool's loop) with output limits and "
                                   "anti-windup, and write it as JSON, C99, a controller FMU "
                                   "(FMI 2.0 and 3.0) and an SSP package of the closed loop "
                                   "(docs/export.md).")
    e.add_argument("session", metavar="SESSION",
                   help="a result.json, a session folder or its session.mcap")
    e.add_argument("controller", metavar="CONTROLLER", nargs="?",
                   help="PI, PI-Lead or PID (default: the session's recommended one; a "
                        "result without one: PI-Lead, else PI, else PID)")
    e.add_argument("--formats", default="json,c,fmu,ssp", metavar="F1,F2,...",
                   help="some of json, c, fmu, ssp (default: all)")
    e.add_argument("--out", default="export", metavar="DIR",
                   help="the folder to write into (default export)")
    e.add_argument("--rate", type=float, metavar="HZ",
                   help="the drive's sample rate (default: the session's tick)")
    e.add_argument("--prewarp", type=float, metavar="HZ",
                   help="prewarp Tustin at this frequency (default: plain Tustin, as the loop)")
    e.add_argument("--limits", type=_limits, default="drive", metavar="drive|none|LO,HI",
                   help="output limits: the session's drive range (default), none (as the "
                        "tool ran its loops) or LO,HI")
    e.add_argument("--anti-windup", choices=("back-calculation", "clamping", "none"),
                   help="how the states stay bounded while u is limited (default "
                        "back-calculation where the controller's zeros are stable, else "
                        "clamping)")
    e.add_argument("--aw-gain", type=float, default=1.0, metavar="G",
                   help="back-calculation gain: Kaw = G B / D (default 1: the controller runs "
                        "on its own zeros while saturated)")
    e.add_argument("--fmi", dest="fmi_versions", type=int, choices=(2, 3), action="append",
                   help="FMI version of the controller FMU (default: 2 and 3)")
    e.add_argument("--json", action="store_true", help="print the export JSON on stdout")


def cmd_export(args: argparse.Namespace) -> int:
    from .export import export

    done = export(args.session, args.controller, rate=args.rate, formats=args.formats,
                  out=args.out, prewarp=args.prewarp, limits=args.limits,
                  anti_windup=args.anti_windup, aw_gain=args.aw_gain,
                  fmi_versions=tuple(args.fmi_versions or (2, 3)))
    if args.json:
        from .export.discrete import design_json

        print(json.dumps(design_json(done.design), indent=2))
    else:
        for paths in done.files.values():
            for path in paths:
                print(path)
    for note in done.notes:
        print(f"pilead-fmi export: note: {note}", file=sys.stderr)
    d = done.design
    print(f"{d.name} at {d.rate:g} Hz (order {d.order}, anti-windup {d.anti_windup}) written "
          f"to {args.out}", file=sys.stderr)
    return 0


TUNING_OPTIONS = ("kp0", "ti0", "ti_factor", "kp_factor", "kp_range", "kp_scan", "x_ref",
                  "zn_x_ref", "compare_steps", "compare_x_ref", "seed", "disturbance_force",
                  "robustness", "baselines", "overshoot_target", "overshoot_band", "alpha",
                  "lead_decades", "pid_filter_hz")
"""The TuningSettings fields that are options of tune and zn (dest = field)."""


def _given(args: argparse.Namespace, names: Sequence[str]) -> dict[str, Any]:
    return {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}


def _tuning_settings(args: argparse.Namespace, config: Any = None) -> Any:
    from .api import settings_from

    analysis = dict(config.analysis) if config else {}
    if args.permanent_band:
        analysis["permanent_band"] = args.permanent_band
    options = {**(config.settings if config else {}), **_given(args, TUNING_OPTIONS)}
    return settings_from(options, analysis or None)


def _plant_spec(args: argparse.Namespace, config: Any = None) -> Any:
    from .wiring import PlantSpec

    given = _given(args, [f.name for f in dataclasses.fields(PlantSpec)])
    plant = dict(config.plant) if config else {}
    if "fmu" in given or "model" in given:  # the command line's plant replaces the file's
        plant.pop("fmu", None)
        plant.pop("model", None)
    return PlantSpec(**{**plant, **given})


def _not_a_session_note(record: logging.LogRecord) -> bool:
    return record.name != "pilead_fmi.session"


@contextlib.contextmanager
def _notes_shown_by_progress(shown: bool) -> Iterator[None]:
    """Where the progress display shows the session's decisions (warnings marked !),
    logging leaves them to it, so that stderr says each once."""
    handlers = logging.getLogger().handlers if shown else []
    for handler in handlers:
        handler.addFilter(_not_a_session_note)
    try:
        yield
    finally:
        for handler in handlers:
            handler.removeFilter(_not_a_session_note)


def cmd_session(args: argparse.Namespace) -> int:
    if not args.in_process:  # the FMU's process imports on the other core while we do
        from .plant_process import prestart

        prestart()
    from . import api

    config = None
    if getattr(args, "config", None) is not None:
        from .config import load_config

        config = load_config(args.config)
    command = args.command
    if config is not None and command == "tune":
        command = config.command  # the file's procedure: both, pilead or zn
    log = args.log or (config.log if config else None) or "full"
    settings = _tuning_settings(args, config)
    given = {**(config.settings if config else {}), **_given(args, TUNING_OPTIONS)}
    # A tuning step of the user's own, and no comparison: the comparison follows it.
    follow = "x_ref" in given and not {"compare_steps", "compare_x_ref"} & set(given)
    plots = not args.no_plots and (config is None or config.plots is not False)
    with _notes_shown_by_progress(not args.quiet):
        out = api.run_session(_plant_spec(args, config), settings, follow=follow,
                              command=command, log=log, log_dir=args.log_dir,
                              plots=plots, json_path=args.json,
                              html=not args.no_report, figures=args.figures, dpi=args.dpi,
                              progress=False if args.quiet else None,
                              isolate=not args.in_process, fmu_timeout=args.fmu_timeout)
    if args.json != "-":
        sys.stdout.write(out.text)
    print(f"session written to {out.folder}", file=sys.stderr)
    return _exit_by_verdict(args.command, out.result)


def _exit_by_verdict(command: str, result: dict[str, Any]) -> int:
    """``tune`` exits 0 only where it recommends a controller whose verdict is ok; the
    ZN-PID (``zn``) is a baseline and never decides."""
    if command != "tune":
        return 0
    rec = result.get("recommended") or {}
    name = rec.get("controller")
    verdict = (result.get("verdicts") or {}).get(name or "", {}).get("verdict")
    if verdict == "ok":
        return 0
    what = f"the {name} it recommends is {verdict}" if name else "it recommends no controller"
    print(f"pilead-fmi {command}: {what}: {one_line(rec.get('why', 'no verdicts'))}",
          file=sys.stderr)
    return NOT_OK


def _declared(value: float | None) -> str | None:
    """A declared number as the model description has it (a table's 4 digits would show
    an encoder's 16384 counts as 1.638e+04, a start of 0.012345 as 0.01235)."""
    return None if value is None else f"{value:.12g}"


def cmd_inspect(args: argparse.Namespace) -> int:
    from .plant import inspect_fmu
    from .text import table

    info = inspect_fmu(_fmu_or_builtin(args.fmu))
    data = info.to_json()
    if args.json:
        print(json.dumps(data, indent=2, allow_nan=False))
        return 0
    print(f"{info.path.name}: FMI {info.fmi_version}, model {info.model_name}, "
          f"interfaces {', '.join(info.interfaces) or 'none'}")
    print(f"token/GUID {info.token}; binaries for {', '.join(info.platforms) or 'none'}")
    de = info.default_experiment
    print("default experiment: " + ", ".join(f"{k} {v:g}" for k, v in de.items() if v is not None))
    order = ("input", "output", "parameter", "structuralParameter", "calculatedParameter",
             "independent", "local")
    causalities = [c for c in order if any(v.causality == c for v in info.variables)]
    causalities += sorted({v.causality for v in info.variables} - set(order))
    arrays = any(v.dimensions for v in info.variables)
    for causality in causalities:
        vs = [v for v in info.variables if v.causality == causality]
        print()
        columns = ("name", "vr", "type", "variability", "unit", "start", "min", "max")
        rows = [(v.name, v.vr, v.type, v.variability, v.unit, *map(_declared, (v.start, v.min,
                                                                               v.max)))
                for v in vs]
        if arrays:  # the size of each dimension, or the structural parameter that sets it
            columns += ("dimensions",)
            rows = [(*r, " x ".join(str(d) for d in v.dimensions) or None)
                    for r, v in zip(rows, vs, strict=True)]
        if any(v.description for v in vs):  # what tells a user how to wire it
            columns += ("description",)
            rows = [(*r, v.description or "") for r, v in zip(rows, vs, strict=True)]
        print(table(columns, rows, f"{causality}s:"))
    return 0


def _fmu_or_builtin(name: str) -> str:
    """An FMU's path, or a built-in plant's name (its FMI 2.0 FMU, built where needed)."""
    from .builtin import MODELS

    if name in MODELS and not os.path.exists(name):
        from .build import build_fmu

        return str(build_fmu(name, 2).path)
    return name


def cmd_build(args: argparse.Namespace) -> int:
    from .build import FMI_VERSIONS, build_fmu
    from .builtin import MODELS

    built = [build_fmu(m, v, force=args.force)
             for m in (args.model or MODELS) for v in (args.fmi or FMI_VERSIONS)]
    if args.json:
        print(json.dumps([{"model": b.model, "fmi_version": b.fmi_version, "path": str(b.path),
                           "built": b.built} for b in built], indent=2))
    else:
        for b in built:
            print(b.path)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import main as bench_main

    return bench_main(json=args.json, repeat=args.repeat, seconds=args.seconds,
                      tune=not args.no_tune, batch=args.batch)


def cmd_replay(args: argparse.Namespace) -> int:
    from .replay import main as replay_main

    with _notes_shown_by_progress(not args.quiet):
        return replay_main(args.log_file, against=args.fmu, input=args.input,
                           output=args.output, disturbance=args.disturbance,
                           params=dict(args.params or ()), permanent_band=args.permanent_band,
                           json=args.json, log=args.log, log_dir=args.log_dir,
                           plots=not args.no_plots, progress=False if args.quiet else None,
                           fmu_timeout=args.fmu_timeout)


def cmd_report(args: argparse.Namespace) -> int:
    from .page import report_command

    print(report_command(args.session, args.out))
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from .batch import main as batch_main

    return batch_main(args.matrix, jobs=args.jobs, scheduler=args.scheduler, out=args.out,
                      timeout=args.timeout, log=args.log, json=args.json,
                      max_scenarios=args.max_scenarios, connect_timeout=args.connect_timeout)


def spelling(parser: argparse.ArgumentParser) -> Callable[[str], str]:
    """How this command's line names a field of an InputError: by the option whose dest it
    is (``kp_range`` -> ``--kp-range``, ``params.m`` -> ``--param m``), else as it is."""
    options = {a.dest: a.option_strings[-1] for a in parser._actions if a.option_strings}

    def spell(field: str) -> str:
        head, _, rest = field.partition(".")
        if head == "params" and rest and head in options:
            return f"{options[head]} {rest}"
        return options.get(field.rpartition(".")[2], field)

    return spell


COMMANDS = {"tune": cmd_session, "zn": cmd_session, "inspect": cmd_inspect,
            "build-fmu": cmd_build, "bench": cmd_bench, "replay": cmd_replay,
            "batch": cmd_batch, "export": cmd_export, "report": cmd_report}


def _subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def one_line(text: str) -> str:
    """An error on one line, control characters escaped: an FMU's message (a Python
    exception's repr, a solver's report) may span lines and carry colour codes."""
    return printable(" | ".join(ln.strip() for ln in text.splitlines() if ln.strip()))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    # What the FMU logs and prints belongs in the session log; on the terminal only with -v
    # (its last error is part of the one line that explains a failure anyway).
    for name in ("pilead_fmi.plant", "pilead_fmi.fmu"):
        logging.getLogger(name).setLevel(logging.INFO if args.verbose else logging.CRITICAL)
    if args.command is None:
        parser.print_help()
        return USAGE
    terminate_raises()  # SIGTERM (a CI cancel) keeps what ran, as Ctrl-C does
    from .supervise import one_thread_pools

    one_thread_pools(os.environ)  # before numpy loads its BLAS: see THREAD_VARIABLES
    try:
        return COMMANDS[args.command](args)
    except PileadError as exc:
        text = exc.spelled(spelling(_subparser(parser, args.command))) if isinstance(
            exc, InputError) else str(exc)
        print(f"pilead-fmi {args.command}: error: {one_line(text)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"pilead-fmi {args.command}: interrupted; what ran so far is kept",
              file=sys.stderr)
        return INTERRUPTED
    except Terminated:
        print(f"pilead-fmi {args.command}: terminated; what ran so far is kept",
              file=sys.stderr)
        return TERMINATED
    except BrokenPipeError:  # `| head` has what it wanted: no error to tell, none to print
        _stdout_to_nowhere()
        return OUTPUT_CLOSED
    except OSError as exc:
        where = f": {exc.filename}" if exc.filename else ""
        if not exc.filename and exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EIO,
                                              errno.EFBIG) and not _stdout_writable():
            where = ": stdout could not be written (the tables are lost; the files are kept)"
        print(f"pilead-fmi {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return CANNOT_FINISH


def _stdout_writable() -> bool:
    """Whether stdout takes a byte (not on a full disk, /dev/full): where a write that
    names no file failed. A newline on a stdout that works costs nothing."""
    try:
        sys.stdout.flush()
        os.write(1, b"\n")
    except (OSError, ValueError):
        _stdout_to_nowhere()
        return False
    return True


def _standard_streams() -> None:
    """Standard streams a caller closed (``zn >&-``) opened on the null device: Python's
    sys.stdout would be None (an AttributeError at the first table), and the next file
    opened would take descriptor 1 and receive the FMU's prints."""
    for fd, name in ((0, "stdin"), (1, "stdout"), (2, "stderr")):
        try:
            os.fstat(fd)
        except OSError:
            opened = os.open(os.devnull, os.O_RDONLY if fd == 0 else os.O_WRONLY)
            if opened != fd:
                os.dup2(opened, fd)
                os.close(opened)
            if getattr(sys, name) is None:  # kept open for the process's life
                setattr(sys, name, open(fd, "r" if fd == 0 else "w", closefd=False))  # noqa: SIM115


def _stdout_to_nowhere() -> None:
    """Point stdout at the null device, so that what is still buffered for a reader who left
    goes nowhere instead of failing once more at exit."""
    with contextlib.suppress(OSError, ValueError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def run() -> None:
    """The console script: :func:`main`, then a quick exit.

    Tearing the interpreter down frees numba's compiled code and a thousand modules one by
    one: 0.4 s after a tune, for memory the OS takes back at once. What an exit must do is
    still done: the exit handlers run (the plant's process and its shared folder are
    cleaned up by one), and the streams are flushed. Where a thread is still at work (a
    library's, in batch), the usual exit waits for it.
    """
    terminate_raises()  # from the first instant: a SIGTERM while importing gets its line
    _standard_streams()
    try:
        code = main()
    except (KeyboardInterrupt, Terminated) as exc:  # before the command began
        word = "interrupted" if isinstance(exc, KeyboardInterrupt) else "terminated"
        print(f"pilead-fmi: {word} while starting; nothing ran", file=sys.stderr)
        code = INTERRUPTED if isinstance(exc, KeyboardInterrupt) else TERMINATED
    try:  # what is still buffered, while a reader who left can be told from other errors
        sys.stdout.flush()
    except BrokenPipeError:
        _stdout_to_nowhere()
        code = code or OUTPUT_CLOSED
    except OSError as exc:  # a full disk under stdout (> /dev/full): not a success
        _stdout_to_nowhere()
        print(f"pilead-fmi: error: stdout could not be written ({exc.strerror or exc}): "
              "the tables are lost; the files are written", file=sys.stderr)
        code = code or CANNOT_FINISH
    except ValueError:
        pass
    if any(t.is_alive() and not t.daemon for t in threading.enumerate()
           if t is not threading.main_thread()):
        sys.exit(code)
    atexit._run_exitfuncs()  # what the interpreter's exit would call first
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(code)


if __name__ == "__main__":
    run()
