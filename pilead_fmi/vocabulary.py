"""The closed sets of words the tool speaks in, each defined once.

A verdict, a controller kind, a procedure or a log level is a plain string wherever it
travels (the result JSON, the session log, a matrix file, the command line), so each set is
a :data:`typing.Literal` for type checkers and a tuple of its words for checks and messages.
None of them carries behaviour of its own that would ask for an Enum: what a verdict means
to the searches is :attr:`pilead_fmi.analysis.Response.decays`, next to the reading.
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = [
    "BASELINES",
    "BASELINE_METHODS",
    "COMMANDS",
    "COMMAND_OF",
    "KINDS",
    "KP_SCANS",
    "LOG_LEVELS",
    "PROCEDURES",
    "ROBUSTNESS_MODES",
    "VERDICTS",
    "Baseline",
    "Command",
    "ControllerKind",
    "KpScan",
    "LogLevel",
    "Procedure",
    "RobustnessMode",
    "Verdict",
]

Verdict = Literal["none", "decaying", "permanent", "diverging", "hunting", "saturated",
                  "aborted"]
"""What a response shows: no oscillation, one that dies out, one that persists (growth per
cycle inside the permanent band), one that grows, a friction limit cycle (hunting), a
response the drive's saturation shapes (saturated: a limit cycle whose envelope stopped at
the amplitude the drive sets, or a windup swing of about twice the step while u sat beyond
the drive's range; the linear loop's growth cannot be read from it), or a run the safety
envelope stopped (counts as diverging)."""
VERDICTS: tuple[Verdict, ...] = get_args(Verdict)

ControllerKind = Literal["P", "PI", "PI-Lead", "PID", "relay"]
"""The paper's controllers: P, PI (eq. 3.1), PI-Lead (eqs. 3.1 and 3.6), ZN-PID (eq. 4.3);
and the relay of the relay experiment (:mod:`pilead_fmi.relay`)."""
KINDS: tuple[ControllerKind, ...] = get_args(ControllerKind)

Procedure = Literal["pilead", "zn", "both"]
"""What a batch scenario runs: the paper's steps 1-3 and the comparison (pilead), the
Ziegler-Nichols baseline alone (zn), or the two with PI-Lead against ZN-PID (both)."""
PROCEDURES: tuple[Procedure, ...] = get_args(Procedure)

Command = Literal["tune", "pilead", "zn"]
"""A session's command: steps 1-3, ZN and the comparison (tune), the same without ZN
(pilead), ZN alone (zn)."""
COMMANDS: tuple[Command, ...] = get_args(Command)

COMMAND_OF: dict[Procedure, Command] = {"pilead": "pilead", "zn": "zn", "both": "tune"}
"""The session command that runs a procedure."""

LogLevel = Literal["full", "viewer", "summary", "off"]
"""The session log: every tick (full: less t and e, which follow from the experiment; viewer:
with t and e too, for Foxglove), experiments and decisions only (summary), or none."""
LOG_LEVELS: tuple[LogLevel, ...] = get_args(LogLevel)

KpScan = Literal["auto", "full"]
"""Step 2's scan down: stop once the choice is certain (auto) or scan all of Fig. 7 (full)."""
KP_SCANS: tuple[KpScan, ...] = get_args(KpScan)

RobustnessMode = Literal["full", "quick", "off"]
"""The robustness experiment on every final loop: the full grid, a quick one for batch, or
none (:data:`pilead_fmi.robustness.MODES`)."""
ROBUSTNESS_MODES: tuple[RobustnessMode, ...] = get_args(RobustnessMode)

Baseline = Literal["zn", "relay", "simc", "amigo", "fr"]
"""The tuning methods run beside the paper's (``--baselines``): Ziegler-Nichols' ultimate
gain search, the relay autotuner, SIMC and AMIGO on an integrating-plus-delay model, the
closed-loop frequency-response autotuner (:mod:`pilead_fmi.tuning.methods`)."""
BASELINES: tuple[Baseline, ...] = get_args(Baseline)

BASELINE_METHODS: dict[Baseline, tuple[str, ...]] = {
    "zn": ("zn",), "relay": ("relay-zn", "relay-tl", "relay-pm"), "simc": ("simc", "simc-sp"),
    "amigo": ("amigo",), "fr": ("fr-pi",)}
"""The controllers each of :data:`BASELINES` gives, by their names in the result: zn the
paper's ZN-PID; the relay's ZN-PID, Tyreus-Luyben PI and phase-margin PI; SIMC from the
relay's model and from a closed-loop P step (set-point overshoot); AMIGO; the
frequency-response PI."""
