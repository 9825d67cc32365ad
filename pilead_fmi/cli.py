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
import os
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import Any

# The grammar lives in arguments; its names stay importable from here (tests, users).
from .arguments import (  # noqa: F401
    EPILOG,
    TUNING_OPTIONS,
    Parser,
    build_parser,
    spelling,
    subparser,
)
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
    from .wiring import PlantSpec, fmu_exists

    given = _given(args, [f.name for f in dataclasses.fields(PlantSpec)])
    plant = dict(config.plant) if config else {}
    if "fmu" in given or "model" in given:  # the command line's plant replaces the file's
        plant.pop("fmu", None)
        plant.pop("model", None)
    plant = {**plant, **given}
    if plant.get("fmu"):
        fmu_exists(plant["fmu"])
    return PlantSpec(**plant)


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
        print()
        print(_variables_table([v for v in info.variables if v.causality == causality],
                               f"{causality}s:", arrays))
    return 0


def _variables_table(vs: Sequence[Any], title: str, arrays: bool) -> str:
    """The variables of one causality as inspect prints them: with their dimensions where
    the FMU has arrays, and their descriptions where any has one (what tells a user how to
    wire it)."""
    from .text import table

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
    return table(columns, rows, title)


def _fmu_or_builtin(name: str) -> str:
    """An FMU's path, or a built-in plant's name (its FMI 2.0 FMU, built where needed)."""
    from .build import fmu_or_builtin

    return fmu_or_builtin(name)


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


COMMANDS = {"tune": cmd_session, "zn": cmd_session, "inspect": cmd_inspect,
            "build-fmu": cmd_build, "bench": cmd_bench, "replay": cmd_replay,
            "batch": cmd_batch, "export": cmd_export, "report": cmd_report}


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
        text = exc.spelled(spelling(subparser(parser, args.command))) if isinstance(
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
