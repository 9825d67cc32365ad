"""``pilead-fmi bench``: how fast the 10 kHz closed loop runs, and what it costs over C.

One PI loop (Kp = 300 V/m, Ti = 0.1 s, the plant's gravity feed-forward, a step to
0.009 m) on the built-in actuator's FMI 2.0 FMU, timed four ways:

fast
    :func:`pilead_fmi.loop.simulate` on the compiled path (numba calling the FMU's
    entry points), timed around the whole call, as a tuning session pays it. The
    kernel call alone is timed beside it, to split what the fast path costs over C into
    a per-tick and a per-experiment part.
reference
    the same call on the reference path (fmpy's plain API in a Python loop). It is about
    a hundred times slower, so it runs at most :data:`REFERENCE_SECONDS` of simulated time.
simulate_fmu
    ``fmpy.simulate_fmu`` open loop on the same extracted FMU (u held at the
    feed-forward, step and output interval 1e-4 s, the same channels recorded).
C loop
    ``models/bench/closed_loop.c``: the kernel's tick written in C against the same
    binary, compiled on the fly with the FMU's own flags and cached; it times its tick
    loop alone with ``clock_gettime``. It is the floor the fast path is measured against
    (``fast_over_c``, target at most 1.5), and since it runs the same binary, controller
    and arithmetic, its trace must be the fast path's bit for bit: the bench checks that.

Every path runs once untimed first (numba's JIT or cache load, the FMU's first
instantiation, cold caches); the median of ``repeat`` timed runs is reported. The fast
path, its kernel and the C loop run in interleaved rounds, so that a change in the
machine's load during the bench shifts all three alike and leaves ``fast_over_c`` be.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import fmpy
import numpy as np

from . import outputs
from .build import CFLAGS, compiler, compiler_version, models_root
from .cache import cache_root, digest, locked
from .control import Controller
from .errors import CannotFinish, InputError
from .loop import MAX_EXPERIMENT_SECONDS, Envelope, Experiment, LoopCall, Trace, Wiring, simulate
from .plant import Plant
from .runners import FmuRunner, open_plant
from .session import PlantSetup
from .wiring import PlantSpec

__all__ = ["BenchResult", "main", "run", "text"]

log = logging.getLogger(__name__)

KP = 300.0
"""Proportional gain of the bench loop, V/m (the built-in plant's initial loop gain)."""
TI = 0.1
"""Integrator time of the bench loop, s: well inside the stable range, so that no run
aborts and every path runs all its ticks."""
X_REF = 0.009
"""The step, m (the tuning runs' default)."""
STEP_TIME = 0.05
"""When the step comes, s (the experiments' default)."""
REFERENCE_SECONDS = 1.0
"""The reference path runs at most this much simulated time (it is about 100x slower)."""
WARMUP_SECONDS = 0.1
"""Simulated time of the untimed first run of the Python paths."""
FAST_OVER_C_TARGET = 1.5
"""Issue 2's target for the fast path's time over the C loop's."""

KEYS = ("ticks", "fast_ticks_per_s", "reference_ticks_per_s", "simulate_fmu_ticks_per_s",
        "c_loop_ticks_per_s", "fast_over_c", "overhead_ns_per_tick")
"""The JSON keys of issue 2; :class:`BenchResult` adds a few more after them."""

C_SOURCE = Path("bench") / "closed_loop.c"
"""The C loop's source, relative to :func:`pilead_fmi.build.models_root`."""

C_INPUT_MAGIC = b"PLBENCH1"
"""First bytes of the C loop's input file (its format is described in closed_loop.c)."""
START_KINDS = {"Float64": 0, "Boolean": 1}
"""How the C loop sets a start value: fmi2SetReal, fmi2SetBoolean, else fmi2SetInteger (2)."""


@dataclasses.dataclass(frozen=True)
class BenchResult:
    """Ticks per second of each path, and how the fast path compares with C.

    ``overhead_ns_per_tick`` is (t_fast - t_c) / ticks: what the fast path, its
    per-experiment set-up included, costs over the same loop in C, per tick. The
    ``kernel_*`` figures time the compiled kernel call alone and so show what it adds per
    tick. ``c_loop_reproduces_fast`` says whether the C loop's trace equals the fast
    path's bit for bit; ``c_loop_max_abs_diff`` is the largest difference of any recorded
    channel (None where one side has a NaN the other has not, or the runs stopped at
    different ticks).
    """

    ticks: int
    fast_ticks_per_s: float
    reference_ticks_per_s: float
    simulate_fmu_ticks_per_s: float
    c_loop_ticks_per_s: float
    fast_over_c: float
    overhead_ns_per_tick: float
    kernel_ticks_per_s: float
    kernel_over_c: float
    kernel_overhead_ns_per_tick: float
    reference_ticks: int
    repeat: int
    c_loop_reproduces_fast: bool
    c_loop_max_abs_diff: float | None
    fmu: str

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# -- the experiment and the Python paths ---------------------------------------------------


def bench_experiment(setup: PlantSetup, seconds: float) -> Experiment:
    """The bench's PI step experiment of ``seconds`` s on a plant of this set-up."""
    return Experiment(Controller.pi(KP, TI), x_ref=X_REF, duration=seconds, x0=setup.x0,
                      step_time=STEP_TIME, u_ff=setup.u_ff, step="bench")


def _check(trace: Trace, what: str) -> None:
    if trace.aborted:
        raise CannotFinish(f"the bench loop aborted on the {what} path at t = "
                           f"{trace.n * trace.dt:.4f} s: {trace.aborted}")


def _timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    """Wall time of one call of ``fn``, and its result."""
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def time_simulate(runner: FmuRunner, exp: Experiment, path: str) -> tuple[float, Trace]:
    """Seconds of one :func:`simulate` call on ``path``, and its (complete) trace."""
    elapsed, trace = _timed(lambda: simulate(runner.plant, exp, runner.envelope, runner.wiring,
                                             path=path))
    _check(trace, path)
    return elapsed, trace


class KernelCall:
    """The compiled kernel call alone, with its arguments laid out by
    :class:`~pilead_fmi.loop.LoopCall` outside the clock: what the kernel costs per tick,
    without the per-experiment set-up (discretising, allocating, cutting the channels)."""

    def __init__(self, plant: Plant, exp: Experiment, envelope: Envelope, wiring: Wiring):
        if plant.info.major != 2:
            raise InputError("the bench times the FMI 2.0 kernel: bench an FMI 2.0 FMU")
        self.plant = plant
        self.call = LoopCall(plant, exp, envelope, wiring)
        self.kernel, self.head = plant.kernel()

    def __call__(self) -> float:
        """Reset the plant, allocate, and time one kernel run; seconds."""
        self.plant.reset()
        args = self.call.args(*self.call.allocate())
        elapsed, (done, code, _) = _timed(lambda: self.kernel(*self.head, *args))
        self.plant.flush_log()
        if code:
            raise CannotFinish(f"the bench loop aborted in the kernel at tick {done} "
                               f"(reason {code})")
        return elapsed


def time_simulate_fmu(plant: Plant, setup: PlantSetup, seconds: float) -> tuple[float, int]:
    """Seconds of one ``fmpy.simulate_fmu`` run open loop, and the steps it took.

    It runs on the plant's extracted folder with the model description already read and
    without validation, so that unzipping and XML checks (per call, not per tick) stay out
    of a per-tick figure; u is held at the feed-forward and the disturbance at zero.
    """
    names = [plant.output.name, *(v.name for v in plant.extras)]
    inputs = ["time", plant.input.name] + ([plant.disturbance.name] if plant.disturbance else [])
    # Every input gets a column: fmpy warns, on stdout, about any that has none.
    held = (setup.u_ff, 0.0) if plant.disturbance else (setup.u_ff,)
    inp = np.array([(0.0, *held), (seconds, *held)], dtype=[(n, np.float64) for n in inputs])
    elapsed, result = _timed(lambda: fmpy.simulate_fmu(
        str(plant.folder), validate=False, start_time=0.0, stop_time=seconds,
        step_size=plant.dt, output_interval=plant.dt, fmi_type="CoSimulation",
        start_values=dict(plant.start_values), input=inp, output=names,
        model_description=plant.info.description))
    return elapsed, len(result) - 1  # the first row is the initial state


# -- the C loop ----------------------------------------------------------------------------


def c_loop_program() -> Path:
    """The compiled C loop, built on first use and cached like the FMUs.

    The cache key covers the source, the FMI 2 headers it includes, the compiler's version
    and the flags; the build happens in a temporary folder and moves into place under a
    file lock, since test sessions and benches may build at the same moment.
    """
    src = models_root() / C_SOURCE
    if not src.is_file():
        raise InputError(f"the C bench loop {src} is missing: reinstall pilead-fmi")
    cc = compiler()
    include = Path(fmpy.__file__).parent / "c-code"
    headers = sorted(include.glob("fmi2*.h"))
    key = digest([src, *headers], compiler_version(), " ".join(CFLAGS))
    out = cache_root() / "bench" / f"closed_loop-{key[:16]}"
    exe = out / "closed_loop"
    if exe.is_file():
        return exe
    with locked(out / ".build.lock"):
        if exe.is_file():  # another process built it while we waited
            return exe
        with tempfile.TemporaryDirectory(dir=out, prefix=".build-") as tmp:
            staged = Path(tmp) / "closed_loop"
            # The FMU's own flags (no FMA contraction, no fast math): the bit-identical
            # comparison with the fast path depends on them. -ldl for glibc before 2.34.
            done = subprocess.run([*cc, *CFLAGS, "-I", str(include), str(src), "-o",
                                   str(staged), "-ldl", "-lm"], capture_output=True, text=True)
            if done.returncode != 0:
                first = next((ln for ln in done.stderr.splitlines() if "error" in ln),
                             done.stderr.strip())
                raise InputError(f"compiling the C bench loop failed: {first[:300]}")
            os.replace(staged, exe)
    log.info("built %s", exe)
    return exe


@dataclasses.dataclass
class CLoopRun:
    """What one run of the C program reports: the seconds of each timed repetition, how
    far the last one ran (ticks, reason, FMI status) and its trace."""

    elapsed: list[float]
    done: int
    code: int
    status: int
    y: np.ndarray
    fl: np.ndarray
    u: np.ndarray
    e: np.ndarray


class CLoop:
    """The C loop set up for one experiment: its input file written once, run on demand.

    Use as a context manager; the temporary folder with the input and trace goes with it.
    """

    def __init__(self, plant: Plant, exp: Experiment, envelope: Envelope, wiring: Wiring):
        if plant.info.major != 2:
            raise InputError("the C bench loop speaks FMI 2.0: bench an FMI 2.0 FMU")
        self.exe = c_loop_program()
        self.binary = (plant.folder / "binaries" / fmpy.platform
                       / f"{plant.info.model_identifier}{fmpy.sharedLibraryExtension}")
        self.plant = plant
        self.n = exp.ticks(plant.dt)
        self.layout = LoopCall(plant, exp, envelope, wiring)
        self._tmp = tempfile.TemporaryDirectory(prefix="pilead-fmi-bench-")
        self.input = Path(self._tmp.name) / "input.bin"
        self.trace = Path(self._tmp.name) / "trace.bin"
        self.input.write_bytes(self._input_bytes(exp, envelope))

    def __enter__(self) -> CLoop:
        return self

    def __exit__(self, *exc: Any) -> None:
        self._tmp.cleanup()

    def _input_bytes(self, exp: Experiment, envelope: Envelope) -> bytes:
        """The input file's content, in the order closed_loop.c reads it."""
        plant, lay = self.plant, self.layout
        ctrl, r, d = lay.controller, lay.r, lay.d
        starts = []
        for name, value in plant.start_values.items():
            v = plant.info.variable(name)
            starts.append((v.vr, START_KINDS.get(v.type, 2), float(value)))

        def i64(*xs: int) -> bytes:
            return np.asarray(xs, dtype=np.int64).tobytes()

        def f64(*xs: float) -> bytes:
            return np.asarray(xs, dtype=np.float64).tobytes()

        parts = [
            C_INPUT_MAGIC,
            i64(len(r), ctrl.A.shape[0], len(lay.vr_out), len(lay.vr_flag), len(lay.vr_in),
                len(starts), lay.contact_col),
            f64(plant.dt, ctrl.D, ctrl.u_min, ctrl.u_max, exp.u_ff, envelope.y_min,
                envelope.y_max, envelope.u_abs_max),
            i64(*lay.vr_out), i64(*lay.vr_flag), i64(*lay.vr_in),
        ]
        for vr, kind, value in starts:
            parts += [i64(vr, kind), f64(value)]
        for arr in (ctrl.A, ctrl.B, ctrl.C, ctrl.Kaw, r, d):
            parts.append(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
        return b"".join(parts)

    def run(self, repeat: int = 1) -> CLoopRun:
        """Run the program: one untimed repetition, then ``repeat`` timed ones."""
        plant = self.plant
        cmd = [str(self.exe), str(self.binary), plant.info.token,
               (plant.folder / "resources").as_uri(), str(self.input), str(self.trace),
               str(repeat + 1)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            detail = done.stderr.strip().splitlines()[-1:] or [f"exit {done.returncode}"]
            raise CannotFinish(f"the C bench loop failed: {detail[0]}")
        elapsed, last = [], None
        for line in done.stdout.splitlines():
            word, *rest = line.split()
            if word == "elapsed":
                elapsed.append(float(rest[0]))
            elif word == "done":
                last = [int(x) for x in rest]
        if last is None or len(elapsed) != repeat + 1:
            raise CannotFinish(f"the C bench loop gave no result: {done.stdout!r}")
        n, n_out, n_flag = self.n, len(self.layout.vr_out), len(self.layout.vr_flag)
        raw = np.fromfile(self.trace, dtype=np.float64)
        if raw.size != n * (n_out + n_flag + 2):
            raise CannotFinish(f"the C bench loop wrote {raw.size} values, expected "
                               f"{n * (n_out + n_flag + 2)}")
        a, b = n * n_out, n * (n_out + n_flag)
        return CLoopRun(elapsed[1:], last[0], last[1], last[2], raw[:a].reshape(n, n_out),
                        raw[a:b].reshape(n, n_flag), raw[b:b + n], raw[b + n:])


def compare(trace: Trace, c: CLoopRun, layout: LoopCall,
            wiring: Wiring) -> tuple[bool, float | None]:
    """Whether the C loop's trace is the fast path's bit for bit, and the largest difference
    of any recorded channel (None where NaNs differ or the runs stopped apart)."""
    if c.done != trace.n or (c.code == 0) != (trace.aborted is None):
        return False, None
    cut = slice(0, c.done)
    pairs = [(trace.channels["y_measured"], c.y[cut, 0]), (trace.channels["u"], c.u[cut]),
             (trace.channels["e"], c.e[cut])]
    for j, v in enumerate(layout.real_extras):
        key = "y_true" if v.name == wiring.true_output else v.name
        pairs.append((trace.channels[key], c.y[cut, j + 1]))
    for j, v in enumerate(layout.flags):
        key = "contact" if v.name == wiring.contact else v.name
        pairs.append((trace.channels[key], c.fl[cut, j]))
    pairs = [(np.ascontiguousarray(p), np.ascontiguousarray(q)) for p, q in pairs]
    # Bits, not values: -0.0 against 0.0 or two different NaNs would count as a difference.
    identical = all(np.array_equal(p.view(np.int64), q.view(np.int64)) for p, q in pairs)
    worst = 0.0
    for p, q in pairs:
        if not np.array_equal(np.isnan(p), np.isnan(q)):
            return identical, None
        finite = ~np.isnan(p)
        if finite.any():
            worst = max(worst, float(np.max(np.abs(p[finite] - q[finite]))))
    return identical, worst


# -- the bench -----------------------------------------------------------------------------


def run(seconds: float = 10.0, repeat: int = 5,
        json: str | os.PathLike | None = None) -> BenchResult:
    """Run the bench: ``seconds`` s of simulated time per path, the median of ``repeat``."""
    if not (math.isfinite(seconds) and STEP_TIME < seconds <= MAX_EXPERIMENT_SECONDS):
        raise InputError(f"must be more than {STEP_TIME:g} (the step comes at {STEP_TIME:g} s) "
                         f"and at most {MAX_EXPERIMENT_SECONDS:g} (the longest experiment); "
                         f"got {seconds:g}", "seconds")
    if not 1 <= repeat <= 1000:
        raise InputError(f"must be 1 to 1000; got {repeat}", "repeat")
    if json is not None:
        outputs.check_writable(json)
    runner, setup = open_plant(PlantSpec(model="vcm_actuator", fmi=2))
    try:
        plant = runner.plant
        exp = bench_experiment(setup, seconds)
        ticks = exp.ticks(plant.dt)
        warm = bench_experiment(setup, min(WARMUP_SECONDS, seconds))
        ref_exp = bench_experiment(setup, min(seconds, REFERENCE_SECONDS))
        ref_ticks = ref_exp.ticks(plant.dt)

        log.info("bench: fast path, its kernel and the C loop, %d ticks x %d", ticks, repeat)
        kernel_call = KernelCall(plant, exp, runner.envelope, runner.wiring)
        t_fast, t_kernel, t_c = [], [], []
        with CLoop(plant, exp, runner.envelope, runner.wiring) as c_loop:
            time_simulate(runner, warm, "fast")
            kernel_call()
            for _ in range(repeat):
                elapsed, trace = time_simulate(runner, exp, "fast")
                t_fast.append(elapsed)
                t_kernel.append(kernel_call())
                c = c_loop.run(1)
                t_c.extend(c.elapsed)
            identical, worst = compare(trace, c, c_loop.layout, runner.wiring)

        log.info("bench: reference path, %d ticks x %d", ref_ticks, repeat)
        time_simulate(runner, warm, "reference")
        t_ref = [time_simulate(runner, ref_exp, "reference")[0] for _ in range(repeat)]

        log.info("bench: fmpy.simulate_fmu, %d ticks x %d", ticks, repeat)
        time_simulate_fmu(plant, setup, warm.duration)
        sims = [time_simulate_fmu(plant, setup, seconds) for _ in range(repeat)]
        fmu = str(plant.info.path)
    finally:
        runner.close()
    fast, kern, cl = (statistics.median(t) for t in (t_fast, t_kernel, t_c))
    sim = statistics.median(t for t, _ in sims)
    return BenchResult(
        ticks=ticks, fast_ticks_per_s=ticks / fast,
        reference_ticks_per_s=ref_ticks / statistics.median(t_ref),
        simulate_fmu_ticks_per_s=sims[-1][1] / sim, c_loop_ticks_per_s=ticks / cl,
        fast_over_c=fast / cl, overhead_ns_per_tick=(fast - cl) / ticks * 1e9,
        kernel_ticks_per_s=ticks / kern, kernel_over_c=kern / cl,
        kernel_overhead_ns_per_tick=(kern - cl) / ticks * 1e9,
        reference_ticks=ref_ticks, repeat=repeat, c_loop_reproduces_fast=identical,
        c_loop_max_abs_diff=worst, fmu=fmu)


# -- what users feel: a whole command, a batch -----------------------------------------------


TUNE_REPEAT = 3
"""The whole tune's wall time is the median of this many runs."""

BATCH_MATRIX = """[scenario]
procedure = "both"
log = "summary"
plots = false

[matrix]
seed = [1, 2, 3, 4]
"""
"""The 4-scenario matrix of the batch speed-up: the default tune of the built-in plant."""


def _cli(*args: str, cwd: Path) -> float:
    """Wall seconds of ``pilead-fmi ARGS`` in a fresh process, as a user runs it."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pilead_fmi.cli", *args], cwd=cwd,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode not in (0, 1):
        detail = (done.stderr.strip().splitlines() or [f"exit {done.returncode}"])[-1]
        raise CannotFinish(f"the bench's `pilead-fmi {args[0]}` failed: {detail}")
    return wall


def tune_cost(fast_ticks_per_s: float, repeat: int = TUNE_REPEAT) -> dict[str, float | int]:
    """A whole default ``tune`` from the command line (full log, plots), median of
    ``repeat``, against the time its ticks take at the fast path's rate (``tune_loop_s``):
    what the command costs beyond its own simulation. Its own experiments, read back from
    its log, are also run again through :func:`~pilead_fmi.loop.simulate` on the fast path
    and timed (``tune_simulate_s``): an oscillating, stick-slipping actuator costs more a
    tick than the bench loop's settling one, so this is what its loop really takes."""
    with tempfile.TemporaryDirectory(prefix="pilead-bench-") as tmp:
        walls = [_cli("tune", "--quiet", "--log-dir", tmp, cwd=Path(tmp))
                 for _ in range(repeat)]
        folder = next(Path(tmp).glob("*/result.json")).parent
        result = json.loads((folder / "result.json").read_text())
        simulated = _simulate_again(folder / "session.mcap")
    loop = result["ticks"] / fast_ticks_per_s
    wall = statistics.median(walls)
    return {"tune_wall_s": wall, "tune_loop_s": loop, "tune_overhead_ratio": wall / loop,
            "tune_simulate_s": simulated, "tune_wall_over_simulate": wall / simulated,
            "plant_seconds": sum(result["plant_time"].values()),
            "experiments": result["experiments"], "tune_repeat": repeat}


def _simulate_again(log_path: Path) -> float:
    """Seconds the experiments of a default tune's log take through ``simulate`` (fast
    path) in this process, the plant opened and every path warm first."""
    from .record import read_session
    from .tuning import TuningSettings

    recorded = [r for r in read_session(log_path, warn=False).experiments
                if r.experiment is not None]
    runner, _ = open_plant(PlantSpec(), references=TuningSettings().references)
    with runner.plant:
        runner.run(recorded[0].experiment, 0, 1)  # numba's cache load, the FMU's first reset
        t0 = time.perf_counter()
        for r in recorded:
            runner.run(r.experiment, r.index, r.seed)
        return time.perf_counter() - t0


def batch_speedup(jobs: int = 2) -> dict[str, float]:
    """``batch --jobs N`` against ``--jobs 1`` on :data:`BATCH_MATRIX`, one run each."""
    with tempfile.TemporaryDirectory(prefix="pilead-bench-") as tmp:
        matrix = Path(tmp) / "matrix.toml"
        matrix.write_text(BATCH_MATRIX)
        one = _cli("batch", str(matrix), "--jobs", "1", "--out", str(Path(tmp) / "one"),
                   cwd=Path(tmp))
        many = _cli("batch", str(matrix), "--jobs", str(jobs), "--out",
                    str(Path(tmp) / "many"), cwd=Path(tmp))
    return {"batch_jobs1_s": one, f"batch_jobs{jobs}_s": many, "batch_speedup": one / many,
            "batch_jobs": jobs}


def text(res: BenchResult, extra: dict[str, Any] | None = None) -> str:
    """The aligned table that ``pilead-fmi bench`` prints, and its verdicts."""
    c = res.c_loop_ticks_per_s
    rows = [
        ("fast path (loop.simulate, numba)", res.ticks, res.fast_ticks_per_s),
        ("  its kernel call alone", res.ticks, res.kernel_ticks_per_s),
        ("reference path (fmpy API in Python)", res.reference_ticks, res.reference_ticks_per_s),
        ("fmpy.simulate_fmu, open loop", res.ticks, res.simulate_fmu_ticks_per_s),
        ("C loop, same binary", res.ticks, c),
    ]
    headers = ("path", "ticks", "ticks/s", "ns/tick", "time / C")
    cells = [(name, str(n), f"{rate:,.0f}", f"{1e9 / rate:,.1f}", f"{c / rate:.3g}")
             for name, n, rate in rows]
    widths = [max(len(h), *(len(row[i]) for row in cells)) for i, h in enumerate(headers)]

    def line(row: tuple[str, ...]) -> str:  # names flush left, numbers flush right
        return "  ".join([row[0].ljust(widths[0])]
                         + [x.rjust(w) for x, w in zip(row[1:], widths[1:], strict=True)])

    out = [f"PI loop (Kp = {KP:g} V/m, Ti = {TI:g} s, step to {X_REF:g} m) on "
           f"{Path(res.fmu).name}, dt = 1e-4 s, median of {res.repeat}",
           line(headers), line(tuple("-" * w for w in widths)), *map(line, cells), ""]
    verdict = "met" if res.fast_over_c <= FAST_OVER_C_TARGET else "NOT met"
    out.append(f"fast / C = {res.fast_over_c:.3f} (target <= {FAST_OVER_C_TARGET:g}: {verdict})")
    out.append(f"overhead (fast - C) / ticks = {res.overhead_ns_per_tick:.1f} ns per tick: the "
               f"kernel call {res.kernel_overhead_ns_per_tick:.1f} ns, simulate()'s "
               "per-experiment set-up the rest")
    if res.c_loop_reproduces_fast:
        out.append(f"the C loop reproduces the fast path bit for bit over {res.ticks} ticks")
    else:
        worst = "NaNs or run lengths differ" if res.c_loop_max_abs_diff is None else \
            f"largest difference {res.c_loop_max_abs_diff:.3g}"
        out.append(f"WARNING: the C loop does NOT reproduce the fast path ({worst})")
    e = extra or {}
    if "tune_wall_s" in e:
        out.append(f"a whole `pilead-fmi tune` (full log, plots; median of {e['tune_repeat']}): "
                   f"{e['tune_wall_s']:.2f} s wall; its {e['experiments']} experiments "
                   f"({e['plant_seconds']:.1f} s of plant time) take {e['tune_loop_s']:.2f} s "
                   f"in the fast path at the bench loop's rate: x{e['tune_overhead_ratio']:.2f}; "
                   f"run again through simulate() they take {e['tune_simulate_s']:.2f} s: "
                   f"x{e['tune_wall_over_simulate']:.2f}")
    if "batch_speedup" in e:
        n = e["batch_jobs"]
        out.append(f"batch of 4 default tunes: --jobs 1 {e['batch_jobs1_s']:.2f} s, --jobs {n} "
                   f"{e[f'batch_jobs{n}_s']:.2f} s: x{e['batch_speedup']:.2f}")
    return "\n".join(out) + "\n"


def main(*, json: str | os.PathLike | None = None, repeat: int = 5,
         seconds: float = 10.0, tune: bool = True, batch: bool = False) -> int:
    """``pilead-fmi bench``: run, print the table (unless ``json`` is "-", stdout) and write
    the JSON to ``json``; returns the exit code. ``tune`` adds a whole default tune from the
    command line, ``batch`` the speed-up of ``batch --jobs 2``."""
    res = run(seconds=seconds, repeat=repeat, json=json)
    extra: dict[str, Any] = {}
    if tune:
        extra.update(tune_cost(res.fast_ticks_per_s))
    if batch:
        extra.update(batch_speedup())
    if json is not None:
        outputs.write_json(res.to_json() | extra, json)
    if json != "-":
        sys.stdout.write(text(res, extra))
    if not res.c_loop_reproduces_fast:
        # A warning, not a failure: the numbers stand, but they no longer compare like work.
        print("pilead-fmi bench: warning: the C loop's trace differs from the fast path's, so "
              "their timings do not compare the same work", file=sys.stderr)
    return 0
