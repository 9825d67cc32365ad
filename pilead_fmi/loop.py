"""The closed loop: one experiment of controller and plant at dt = 1e-4 s.

Each tick reads the measured output, computes the controller, writes the input and
steps the FMU; every tick is recorded into arrays allocated before the loop. A safety
envelope aborts the experiment (not the process) and returns the partial trace with
its reason: the tuner drives loops to the edge of stability on purpose.

Two paths run the same tick: the compiled fast path (:mod:`pilead_fmi.kernel`, numba
calling the FMU's own C entry points) and a reference path through fmpy's plain API.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from . import kernel
from .control import Controller
from .errors import CannotFinish, InputError
from .plant import DT, Plant

ABORT_REASONS = {
    kernel.NONFINITE: "the measured output is NaN or infinite",
    kernel.TRAVEL: "the position left the travel range",
    kernel.CONTACT: "the moving part hit an end stop",
    kernel.U_LIMIT: "|u| passed its safety limit",
    kernel.FMU_STATUS: "the FMU reported an error",
}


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


@dataclasses.dataclass(frozen=True)
class Experiment:
    """What to run: a controller, a step from ``x0`` to ``x_ref`` at ``step_time``, an
    optional disturbance pulse, for ``duration`` s. ``u_ff`` is the constant feed-forward
    added to u (gravity compensation). ``step`` names the procedure step it belongs to."""

    controller: Controller
    x_ref: float
    duration: float
    x0: float = 0.0
    step_time: float = 0.05
    u_ff: float = 0.0
    disturbance: Pulse | None = None
    step: str = ""

    def __post_init__(self) -> None:
        for name in ("x_ref", "duration", "x0", "step_time", "u_ff"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"experiment {name} must be finite")
        if self.duration <= 0 or self.step_time < 0 or self.step_time >= self.duration:
            raise InputError("an experiment needs duration > step_time >= 0")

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
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Experiment:
        dist = d.get("disturbance")
        return cls(controller=Controller.from_params(dict(d["controller"])),
                   x_ref=d["x_ref"], duration=d["duration"], x0=d.get("x0", 0.0),
                   step_time=d.get("step_time", 0.05), u_ff=d.get("u_ff", 0.0),
                   disturbance=Pulse(**dist) if dist else None, step=d.get("step", ""))

    def key(self) -> str:
        """What identifies the experiment physically (all but its duration and step label):
        a recorded run of the same key and at least this duration answers it in replay."""
        d = self.to_json()
        del d["duration"], d["step"]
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

    def __getattr__(self, name: str) -> np.ndarray:
        channels = self.__dict__.get("channels", {})
        if name in channels:
            return channels[name]
        raise AttributeError(name)

    @property
    def n(self) -> int:
        return len(self.channels["t"])

    def truncated(self, duration: float) -> Trace:
        """The first ``duration`` s of this trace (replay answers shorter requests so)."""
        n = int(round(duration / self.dt))
        return dataclasses.replace(self, channels={k: v[:n] for k, v in self.channels.items()})


class Runner(Protocol):
    """Anything that runs an experiment and gives its trace: an FMU, a log, hardware."""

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


def simulate(plant: Plant, exp: Experiment, envelope: Envelope = Envelope(),
             wiring: Wiring = Wiring(), seed: int | None = None, index: int = 0,
             path: str = "fast") -> Trace:
    """Run one experiment on a plant from its rest state, on the fast or reference path."""
    start = {wiring.seed_parameter: seed} if wiring.seed_parameter and seed is not None else {}
    plant.reset(start)
    ctrl = exp.controller.discretize(plant.dt)
    t, r, d = _profiles(exp, plant.dt)
    n = len(t)
    real_extras = [v for v in plant.extras if v.is_float64]
    flags = [v for v in plant.extras if not v.is_float64]
    vr_out = np.array([plant.output.vr] + [v.vr for v in real_extras], dtype=np.uint32)
    vr_flag = np.array([v.vr for v in flags], dtype=np.uint32)
    vr_in = np.array([plant.input.vr] + ([plant.disturbance.vr] if plant.disturbance else []),
                     dtype=np.uint32)
    y = np.full((n, len(vr_out)), np.nan)
    fl = np.zeros((n, len(vr_flag)))
    u = np.full(n, np.nan)
    contact_col = next((j for j, v in enumerate(flags) if v.name == wiring.contact), -1)
    if contact_col < 0 and wiring.contact and any(v.name == wiring.contact for v in real_extras):
        raise InputError(f"contact flag {wiring.contact!r} must be a Boolean output")
    args = (ctrl.A, ctrl.B, ctrl.C, ctrl.D, ctrl.Kaw, ctrl.u_min, ctrl.u_max, exp.u_ff, r, d,
            plant.dt, envelope.y_min, envelope.y_max, envelope.u_abs_max,
            contact_col if envelope.stop_on_contact else -1, y, fl, u)
    if path == "fast":
        ep = plant.entry_points()
        run = kernel.run_fmi2 if plant.info.major == 2 else kernel.run_fmi3
        done, code, status = run(ep["do_step"], ep["set_real"], ep["get_real"], ep["get_bool"],
                                 ep["component"], vr_in, vr_out, vr_flag, *args)
    elif path == "reference":
        done, code, status = _reference(plant, vr_flag, *args)
    else:
        raise InputError(f"unknown loop path {path!r}: use fast or reference")
    plant.flush_log()
    aborted = None
    if code:
        aborted = ABORT_REASONS[code]
        if code == kernel.FMU_STATUS:
            detail = plant.status_detail()
            aborted = (f"the FMU returned {('ok', 'warning', 'discard', 'error', 'fatal')[status]}"
                       f" in doStep at t = {(done - 1) * plant.dt:.4f} s"
                       + (f": {detail}" if detail else ""))
    channels = _channels(plant, wiring, t, r, y, fl, u, d, done, real_extras, flags)
    extras = tuple(v.name for v in plant.extras)
    return Trace(exp, plant.dt, channels, aborted, index, seed, extras,
                 fmu_failed=code == kernel.FMU_STATUS)


def _channels(plant: Plant, wiring: Wiring, t, r, y, fl, u, d, done, real_extras, flags):
    cut = slice(0, done)
    named = {v.name: y[cut, j + 1] for j, v in enumerate(real_extras)}
    named.update({v.name: fl[cut, j] for j, v in enumerate(flags)})
    y_meas = y[cut, 0]
    ch = {"t": t[cut], "r": r[cut], "y_measured": y_meas,
          "y_true": named.get(wiring.true_output, np.full(done, np.nan)),
          "u": u[cut], "e": r[cut] - y_meas, "d": d[cut],
          "contact": named.get(wiring.contact, np.zeros(done))}
    for name, arr in named.items():
        if name not in (wiring.true_output, wiring.contact):
            ch[name] = arr
    return {k: np.ascontiguousarray(v) for k, v in ch.items()}


def _reference(plant: Plant, vr_flag, A, B, C, D, Kaw, u_min, u_max, u_ff, r, d, dt, y_min,
               y_max, u_abs_max, contact_col, y, fl, u):
    """The same tick as the kernel, through fmpy's plain API (about 5 us a tick)."""
    fmu = plant._fmu
    two = plant.info.major == 2
    get = fmu.getReal if two else fmu.getFloat64
    vr_out = [plant.output.vr] + [v.vr for v in plant.extras if v.is_float64]
    flag_vrs = [int(v) for v in vr_flag]
    x = np.zeros(A.shape[0])
    xn = np.zeros(A.shape[0])
    for k in range(len(r)):
        y[k, :] = get(vr_out)
        if flag_vrs:
            fl[k, :] = [float(b) for b in fmu.getBoolean(flag_vrs)]
        code = kernel.envelope_check(y[k, 0], y_min, y_max, fl[k], contact_col)
        if code:
            return k + 1, code, 0
        uk = kernel.control_step(A, B, C, D, Kaw, u_min, u_max, u_ff, x, xn, r[k] - y[k, 0])
        u[k] = uk
        if not abs(uk) <= u_abs_max:
            return k + 1, kernel.U_LIMIT, 0
        plant.set_inputs(uk, d[k])
        try:
            plant.do_step(k * dt)
        except CannotFinish:
            return k + 1, kernel.FMU_STATUS, 3
    return len(r), 0, 0
