"""The closed loop: one experiment of controller and plant at dt = 1e-4 s.

Each tick reads the measured output, computes the controller, writes the input and
steps the FMU; every tick is recorded into arrays allocated before the loop. A safety
envelope aborts the experiment (not the process) and returns the partial trace with
its reason: the tuner drives loops to the edge of stability on purpose.

Two paths run the same tick: the compiled fast path (:mod:`pilead_fmi.kernel`, numba
calling the FMU's own C entry points) and a reference path through fmpy's plain API. Both
run Co-Simulation and Model Exchange FMUs alike (a Model Exchange FMU is integrated by
:mod:`pilead_fmi.integrator`); what comes out is the same Trace.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager
from typing import Any, Protocol

import numpy as np

from .control import Controller
from .decided import Stop
from .errors import InputError
from .plant import DT, Plant, StepFailed
from .robustness import Multisine
from .stops import ABORT_REASONS, EVENTS, FMU_STATUS, U_LIMIT


@dataclasses.dataclass(frozen=True)
class Pulse:
    """A disturbance pulse: ramps to ``amplitude`` over ``ramp`` s from ``start``, holds for
    ``hold`` s (ramp included in neither), then ramps back to zero (the paper's press and
    release, Section 4)."""

    start: float
    hold: float
    ramp: float
    amplitude: float

    @property
    def release(self) -> float:
        """Time at which the release ramp begins, s."""
        return self.start + self.ramp + self.hold

    @property
    def end(self) -> float:
        return self.release + self.ramp

    def profile(self, t: np.ndarray) -> np.ndarray:
        up = np.clip((t - self.start) / self.ramp, 0.0, 1.0) if self.ramp > 0 else \
            (t >= self.start).astype(float)
        down = np.clip((self.end - t) / self.ramp, 0.0, 1.0) if self.ramp > 0 else \
            (t < self.release).astype(float)
        return self.amplitude * np.minimum(up, down)


MAX_EXPERIMENT_SECONDS = 600.0
"""The longest experiment, s: its ticks (a row of every channel, about 1 MB a second at
10 kHz) are allocated before it runs; ten minutes is 0.6 GB."""


@dataclasses.dataclass(frozen=True)
class Experiment:
    """What to run: a controller, a step from ``x0`` to ``x_ref`` at ``step_time``, an
    optional disturbance pulse, for ``duration`` s. ``u_ff`` is the constant feed-forward
    added to u (gravity compensation); ``excitation`` an optional multisine w added to u as
    well (the robustness experiment). ``step`` names the procedure step it belongs to."""

    controller: Controller
    x_ref: float
    duration: float
    x0: float = 0.0
    step_time: float = 0.05
    u_ff: float = 0.0
    disturbance: Pulse | None = None
    step: str = ""
    excitation: Multisine | None = None
    stop: Stop | None = None
    """When the run may end before ``duration``: once its reading is decided
    (:mod:`pilead_fmi.decided`); None runs it to the end."""

    def __post_init__(self) -> None:
        for name in ("x_ref", "duration", "x0", "step_time", "u_ff"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"experiment {name} must be finite")
        if self.duration <= 0 or self.step_time < 0 or self.step_time >= self.duration:
            raise InputError("an experiment needs duration > step_time >= 0")
        if self.duration > MAX_EXPERIMENT_SECONDS:
            raise InputError(f"an experiment lasts at most {MAX_EXPERIMENT_SECONDS:g} s (got "
                             f"{self.duration:g}): its ticks are allocated before it runs")

    @property
    def step_size(self) -> float:
        return self.x_ref - self.x0

    def ticks(self, dt: float = DT) -> int:
        return int(round(self.duration / dt))

    def step_tick(self, dt: float = DT) -> int:
        return int(round(self.step_time / dt))

    def to_json(self) -> dict[str, Any]:
        d = {"controller": self.controller.params(), "x_ref": self.x_ref, "x0": self.x0,
             "duration": self.duration, "step_time": self.step_time, "u_ff": self.u_ff,
             "disturbance": dataclasses.asdict(self.disturbance) if self.disturbance else None,
             "step": self.step}
        if self.excitation is not None:
            d["excitation"] = self.excitation.to_json()
        if self.stop is not None:
            d["stop"] = self.stop.to_json()
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Experiment:
        dist = d.get("disturbance")
        return cls(controller=Controller.from_params(dict(d["controller"])),
                   x_ref=d["x_ref"], duration=d["duration"], x0=d.get("x0", 0.0),
                   step_time=d.get("step_time", 0.05), u_ff=d.get("u_ff", 0.0),
                   disturbance=Pulse(**dist) if dist else None, step=d.get("step", ""),
                   excitation=Multisine.from_json(d["excitation"]) if d.get("excitation")
                   else None, stop=Stop.from_json(d["stop"]) if d.get("stop") else None)

    def key(self) -> str:
        """What identifies the experiment physically (all but its duration, its step label
        and when it may stop): a recorded run of the same key and at least this duration, or
        decided as early, answers it in replay."""
        d = self.to_json()
        del d["duration"], d["step"]
        d.pop("stop", None)
        return json.dumps(d, sort_keys=True)


@dataclasses.dataclass(frozen=True)
class Envelope:
    """The safety envelope: the travel range of the measured output, a limit on |u|, and
    whether an end-stop contact stops the run."""

    y_min: float = -math.inf
    y_max: float = math.inf
    u_abs_max: float = 1e4
    stop_on_contact: bool = True


CHANNELS = ("t", "r", "y_measured", "y_true", "u", "e", "d", "contact")
"""The channels every trace has, one sample per tick (y_true and contact NaN or 0 where
the plant does not report them)."""


@dataclasses.dataclass
class Trace:
    """One experiment's record: arrays of one row per 1e-4 s tick, and why it stopped."""

    experiment: Experiment
    dt: float
    channels: dict[str, np.ndarray]
    aborted: str | None = None
    index: int = 0
    seed: int | None = None
    extras: tuple[str, ...] = ()
    fmu_failed: bool = False
    """The FMU itself returned error or fatal (as opposed to the envelope stopping the run)."""
    decided: bool = False
    """The run ended before its planned length, its reading decided (:mod:`pilead_fmi.decided`)."""

    def __getattr__(self, name: str) -> np.ndarray:
        channels = self.__dict__.get("channels", {})
        if name in channels:
            return channels[name]
        raise AttributeError(name)

    @property
    def n(self) -> int:
        return len(self.channels["t"])

    def truncated(self, n: int) -> Trace:
        """The first ``n`` ticks of this trace (replay answers shorter requests so); a run
        cut before it was stopped ran to that time."""
        if n >= self.n:
            return self
        return dataclasses.replace(self, channels={k: v[:n] for k, v in self.channels.items()},
                                   aborted=None, fmu_failed=False, decided=False)


class Runner(Protocol):
    """Anything that runs an experiment and gives its trace: an FMU, a log, hardware.

    A runner whose traces are made in another process may also read them there:
    ``run_and_read(experiment, index, seed, analysis, u_range) -> (Trace, Response)``, the
    trace and its :func:`~pilead_fmi.analysis.analyze` (the session uses it where it is
    offered; :class:`~pilead_fmi.runners.ChildRunner` does).
    """

    def run(self, experiment: Experiment, index: int, seed: int | None) -> Trace: ...


@dataclasses.dataclass(frozen=True)
class Wiring:
    """Which of the plant's recorded outputs are the true position and the contact flag,
    and which parameter takes the noise seed."""

    true_output: str | None = None
    contact: str | None = None
    seed_parameter: str | None = None


def _profiles(exp: Experiment, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = exp.ticks(dt)
    t = np.arange(n, dtype=np.float64) * dt
    r = np.where(np.arange(n) >= exp.step_tick(dt), exp.x_ref, exp.x0).astype(np.float64)
    d = exp.disturbance.profile(t) if exp.disturbance else np.zeros(n)
    return t, r, np.ascontiguousarray(d, dtype=np.float64)


DERIVED = ("t", "r", "d", "e")
"""The channels that follow from the experiment and y_measured alone (the hand-over of a
trace from the plant's process leaves them out: :func:`derived` gives them back)."""


def derived(exp: Experiment, dt: float, y_measured: np.ndarray) -> dict[str, np.ndarray]:
    """The :data:`DERIVED` channels of a run of ``exp`` that recorded ``y_measured``, as
    the loop made them (bit for bit: :meth:`LoopCall.trace` makes them here too)."""
    return _derived(*_profiles(exp, dt), y_measured)


def _derived(t: np.ndarray, r: np.ndarray, d: np.ndarray,
             y_measured: np.ndarray) -> dict[str, np.ndarray]:
    n = len(y_measured)
    return {"t": t[:n], "r": r[:n], "d": d[:n], "e": r[:n] - y_measured}


@dataclasses.dataclass
class LoopCall:
    """One experiment laid out for the loop: the discretised controller, the profiles, the
    value references and the envelope, ready to allocate and run (see :func:`simulate`)."""

    plant: Plant
    experiment: Experiment
    envelope: Envelope
    wiring: Wiring

    def __post_init__(self) -> None:
        plant, exp = self.plant, self.experiment
        self.controller = exp.controller.discretize(plant.dt)
        self.t, self.r, self.d = _profiles(exp, plant.dt)
        self.ff = np.full(len(self.t), exp.u_ff)
        if exp.excitation is not None:
            self.ff += exp.excitation.profile(len(self.t))
        self.real_extras = [v for v in plant.extras if v.is_float64]
        self.flags = [v for v in plant.extras if not v.is_float64]
        self.vr_out = np.array([plant.output.vr] + [v.vr for v in self.real_extras],
                               dtype=np.uint32)
        self.vr_flag = np.array([v.vr for v in self.flags], dtype=np.uint32)
        self.vr_in = np.array([plant.input.vr]
                              + ([plant.disturbance.vr] if plant.disturbance else []),
                              dtype=np.uint32)
        contact = self.wiring.contact
        self.contact_col = next((j for j, v in enumerate(self.flags) if v.name == contact), -1)
        if self.contact_col < 0 and contact and any(v.name == contact for v in self.real_extras):
            raise InputError(f"contact flag {contact!r} must be a Boolean output")
        if not self.envelope.stop_on_contact:
            self.contact_col = -1

    def allocate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The recorded outputs (a row per channel), flags and u, before the loop."""
        n = len(self.t)
        return (np.full((len(self.vr_out), n), np.nan), np.zeros((len(self.vr_flag), n)),
                np.full(n, np.nan))

    def args(self, y: np.ndarray, fl: np.ndarray, u: np.ndarray, k0: int = 0,
             k1: int | None = None,
             carry: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> tuple:
        """The kernel's arguments after the FMU's entry points: ticks ``k0`` to ``k1`` (all
        by default), going on from the state ``carry`` (:meth:`carry`) of a call before."""
        c, env = self.controller, self.envelope
        xc, tev, rl = carry if carry is not None else self.carry()
        return (self.vr_in, self.vr_out, self.vr_flag, c.A, c.B, c.C, c.D, c.Kaw, c.u_min,
                c.u_max, rl, self.ff, self.r, self.d, self.plant.dt, env.y_min, env.y_max,
                env.u_abs_max, self.contact_col, y, fl, u, k0,
                len(self.t) if k1 is None else k1, xc, tev)

    def carry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What one kernel call leaves for the next, at the start: the controller's state,
        the Model Exchange kernels' next time event and the relay's state (the run's own
        copy of the controller's)."""
        return np.zeros(self.controller.A.shape[0]), np.zeros(1), self.controller.relay.copy()

    def run(self, path: str = "fast") -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int,
                                               int]:
        """Run the loop on the plant as it stands; (y, flags, u, ticks, reason, status)."""
        y, fl, u = self.allocate()
        return (y, fl, u, *run_kernel(self.plant, self.args(y, fl, u), path))

    def trace(self, y, fl, u, done: int, code: int, status: int, index: int,
              seed: int | None) -> Trace:
        """The run's record, cut at the tick where it stopped, with its reason."""
        plant = self.plant
        aborted = None
        if code:
            aborted = ABORT_REASONS[code]
            if code == FMU_STATUS:
                aborted = plant.failure(status, (done - 1) * plant.dt, plant.status_detail())
        cut = slice(0, done)
        named = {v.name: y[j + 1, cut] for j, v in enumerate(self.real_extras)}
        named.update({v.name: fl[j, cut] for j, v in enumerate(self.flags)})
        w = self.wiring
        y_meas = y[0, cut]
        dv = _derived(self.t, self.r, self.d, y_meas)
        ch = {"t": dv["t"], "r": dv["r"], "y_measured": y_meas,
              "y_true": named.get(w.true_output, np.full(done, np.nan)),
              "u": u[cut], "e": dv["e"], "d": dv["d"],
              "contact": named.get(w.contact, np.zeros(done))}
        ch.update({k: v for k, v in named.items() if k not in (w.true_output, w.contact)})
        return Trace(self.experiment, plant.dt, ch, aborted, index, seed,
                     tuple(v.name for v in plant.extras),
                     fmu_failed=code in (FMU_STATUS, EVENTS))


def run_kernel(plant: Plant, args: tuple, path: str = "fast") -> tuple[int, int, int]:
    """The loop on the fast (compiled) or reference (fmpy) path; (ticks, reason, status)."""
    if path == "fast":
        kern, head = plant.kernel()
        return kern(*head, *args)
    if path == "reference":
        return _reference(plant, *args)
    raise InputError(f"unknown loop path {path!r}: use fast or reference")


def play(plant: Plant, u: np.ndarray, d: np.ndarray,
         watch: Watch | None = None) -> tuple[np.ndarray, int, int]:
    """Drive the plant open loop from its current state: the output read at each tick, then
    u[k] and d[k] applied, as the closed loop orders a tick. It is the closed-loop kernel
    with no controller and u as its feed-forward; it stops at the first non-finite u.
    Returns the output, the ticks read and the FMU's status where a step failed (else 0)."""
    n = len(u)
    empty = np.zeros(0)
    vr_in = np.array([plant.input.vr] + ([plant.disturbance.vr] if plant.disturbance else []),
                     dtype=np.uint32)
    y, fl, applied = np.full((1, n), np.nan), np.zeros((0, n)), np.full(n, np.nan)
    args = (vr_in, np.array([plant.output.vr], dtype=np.uint32), np.zeros(0, np.uint32),
            np.zeros((0, 0)), empty, empty, 0.0, empty, -math.inf, math.inf, empty,
            np.ascontiguousarray(u, dtype=np.float64), np.zeros(n),
            np.ascontiguousarray(d, dtype=np.float64), plant.dt, -math.inf, math.inf,
            math.inf, -1, y, fl, applied, 0, n, np.zeros(0), np.zeros(1))
    with (watch or _unwatched)(f"{plant.fmi.step_call}, open loop", lambda: ticks_done(applied)):
        done, code, status = run_kernel(plant, args)
    return y[0], done, status if code == FMU_STATUS else 0


Watch = Callable[[str, "Callable[[], int] | None"], AbstractContextManager]
"""Labels a stage of an experiment while it runs, with a probe of its progress (the ticks
done): how a supervisor (:mod:`pilead_fmi.supervise`) tells a slow FMU from a hung one."""


def _unwatched(what: str, progress: Callable[[], int] | None) -> AbstractContextManager:
    return contextlib.nullcontext()


def ticks_done(u: np.ndarray) -> int:
    """How many ticks the loop has written into ``u`` (NaN before it, and it stops at the
    first non-finite u): a binary search, cheap enough for a heartbeat while the loop runs."""
    lo, hi = 0, len(u)
    while lo < hi:
        mid = (lo + hi) // 2
        if u[mid] == u[mid]:
            lo = mid + 1
        else:
            hi = mid
    return lo


class Until(Protocol):
    """When a run may end early (:class:`pilead_fmi.decided.Decider`): the ticks at which
    to look, and whether the run so far (a Trace) is decided."""

    def checks(self, n: int, dt: float) -> list[int]: ...
    def __call__(self, trace: Trace) -> bool: ...


def simulate(plant: Plant, exp: Experiment, envelope: Envelope = Envelope(),
             wiring: Wiring = Wiring(), seed: int | None = None, index: int = 0,
             path: str = "fast", watch: Watch = _unwatched, until: Until | None = None
             ) -> Trace:
    """Run one experiment on a plant from its rest state, on the fast or reference path.

    With ``until``, the loop runs in chunks between the ticks ``until.checks`` gives and
    asks ``until`` between them whether the run so far is decided; it ends there if so (the
    trace's ``decided``). The compiled loop runs each chunk: no Python per tick."""
    call = LoopCall(plant, exp, envelope, wiring)
    with watch(f"the reset and initialisation before experiment {index}", None):
        plant.reset({wiring.seed_parameter: seed} if wiring.seed_parameter and seed is not None
                    else {})
    y, fl, u = call.allocate()
    n = len(call.t)
    bounds = [*until.checks(n, plant.dt), n] if until is not None else [n]
    carry, k0, decided = call.carry(), 0, False
    with watch(f"{plant.fmi.step_call} in experiment {index}", lambda: ticks_done(u)):
        for k1 in bounds:
            done, code, status = run_kernel(plant, call.args(y, fl, u, k0, k1, carry), path)
            if code or k1 >= n:
                break
            if until is not None and until(call.trace(y, fl, u, k1, 0, 0, index, seed)):
                decided = True
                break
            k0 = k1
    plant.flush_log()
    trace = call.trace(y, fl, u, done, code, status, index, seed)
    trace.decided = decided
    return trace


def _reference(plant: Plant, vr_in, vr_out, vr_flag, A, B, C, D, Kaw, u_min, u_max, relay, ff,
               r, d, dt, y_min, y_max, u_abs_max, contact_col, y, fl, u, k0, k1, xc, tev):
    """The same tick as the kernel, through the plant's fmpy calls (about 20 us a tick)."""
    from . import kernel

    del vr_in, tev  # plant.set_inputs knows its inputs; plant.do_step its events
    outs = [int(v) for v in vr_out]
    flag_vrs = [int(v) for v in vr_flag]
    x = xc
    xn = np.zeros(A.shape[0])
    rl = relay  # the relay's state: the run's own copy, carried from chunk to chunk
    for k in range(k0, k1):
        y[:, k], fl[:, k] = plant.read(outs, flag_vrs)
        contact = fl[contact_col, k] if contact_col >= 0 else 0.0
        code = kernel.envelope_check(y[0, k], y_min, y_max, contact)
        if code:
            return k + 1, code, 0
        uk = kernel.control_step(A, B, C, D, Kaw, u_min, u_max, rl, ff[k], x, xn,
                                  r[k] - y[0, k])
        u[k] = uk
        if not abs(uk) <= u_abs_max:
            return k + 1, U_LIMIT, 0
        plant.set_inputs(uk, d[k])
        try:
            plant.do_step(k * dt)
        except StepFailed as exc:
            return k + 1, EVENTS if exc.unsettled else FMU_STATUS, exc.status
    return k1, 0, 0
