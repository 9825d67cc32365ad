"""The command line's grammar: every command's options, their value types and how an error
names the option it is about. :mod:`pilead_fmi.cli` runs the commands."""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from typing import Any

from . import __version__
from .errors import USAGE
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
    g.add_argument("--relay", choices=("on", "off"),
                   help="on (default, where the input's range is known): a short relay "
                        "experiment seeds the searches' first runs (see docs/relay-seed.md); "
                        "off: their fixed starts")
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
                       help="MCAP session log: every tick (full, default), the same with t "
                            "and e written out for Foxglove (viewer), experiments and "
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
                   help="check this plant FMU (or a built-in plant by name: "
                   "vcm_actuator, linear_servo) against the log")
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


TUNING_OPTIONS = ("kp0", "ti0", "ti_factor", "kp_factor", "kp_range", "kp_scan", "x_ref",
                  "zn_x_ref", "compare_steps", "compare_x_ref", "seed", "disturbance_force",
                  "robustness", "baselines", "overshoot_target", "overshoot_band", "alpha",
                  "lead_decades", "pid_filter_hz", "relay")
"""The TuningSettings fields that are options of tune and zn (dest = field)."""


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


def subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]
