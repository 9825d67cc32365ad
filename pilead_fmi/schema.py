"""The layout of the result JSON (what :func:`pilead_fmi.report.result_json` writes and
docs/result-json.md documents) as data: a dict is a table, ``[x]`` a list of x, a string the
type of a leaf. Batch criteria are checked against it before anything runs; the tests check a real
result against it."""

from __future__ import annotations

import math
from typing import Any

from .vocabulary import BASELINE_METHODS

__all__ = ["SCHEMA_VERSION", "clean", "result_schema"]

SCHEMA_VERSION = 1
"""Raised when a key changes meaning or goes away; new keys keep it."""



def clean(x: Any) -> Any:
    """JSON-safe: NaN and infinities become null, numpy scalars plain numbers (without
    importing numpy, so that the batch client stays light)."""
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [clean(v) for v in x]
    if type(x).__module__ == "numpy" and hasattr(x, "item"):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


N, S, B, ANY = "number", "string", "boolean", "any"
INT = "integer"
METHODS = tuple(dict.fromkeys(m for ms in BASELINE_METHODS.values() for m in ms))
"""The bench's methods (``--baselines``) by their names in the result JSON."""
STEPS = ("loop_gain", "step_1", "step_2", "zn", "comparison", "disturbance", "robustness",
         "relay", *(m for m in METHODS if m != "zn"))
"""The steps of the procedure as the result JSON's keys (see :func:`step_key`)."""


def step_key(step: str) -> str:
    """The result JSON's key of an experiment's ``step`` label: "step 1 (refine)" is
    ``step_1``, "Ziegler-Nichols" is ``zn``."""
    head = step.split(" (")[0].strip()
    return "zn" if head == "Ziegler-Nichols" else head.replace(" ", "_") or "run"
_RUN = {"index": N, "verdict": S, "reason": S, "omega_osc": N, "growth": N}
_METRICS = {**{k: N for k in ("overshoot", "rise_time", "settling_time_2", "settling_time_5",
                              "steady_state_error", "iae", "u_peak", "u_tv", "u_noise",
                              "sat_fraction")},
            "disturbance": {k: N for k in ("peak_pressed", "peak_released", "recovery_time",
                                           "iae")}}
_LIMITS = {"u_min": N, "u_max": N}
CONTROLLERS = {
    "PI": {"equation": S, "kind": S, "Kp": N, "Ti": N, **_LIMITS},
    "PI-Lead": {"equation": S, "kind": S, "Kp": N, "Ti": N, "tau": N, "alpha": N, "K_L": N,
                **_LIMITS},
    "PID": {"equation": S, "kind": S, "Kp": N, "Ti": N, "Td": N, "filter_order": N,
            "filter_hz": N, **_LIMITS},
}
COMMON_SCHEMA: dict[str, Any] = {
    "schema_version": N, "tool_version": S,
    "session": {"id": S, "started": S, "wall_time": N, "tool_version": S},
    "plant": {"name": S, "fmu": S, "sha256": S, "fmi_version": S, "token": S,
              "start_values": ANY, "x0": N, "u_ff": N, "u_range": [N],
              "envelope": {"y_min": N, "y_max": N, "u_abs_max": N, "stop_on_contact": B},
              "travel": [N],
              "weight": N, "kp0": N, "units": {"input": S, "output": S, "disturbance": S},
              "disturbance": S},
    "settings": ANY, "experiments": N,
    "Kp_bar": N, "kp_bar_source": S,
    "k_search": [{"Kp": N, "M": N, "verdict": S, "index": N}],
    "completed_parts": {"pilead": B, "zn": B, "comparison": B, "robustness": B},
    "plant_time": {k: N for k in STEPS}, "experiments_by_step": {k: N for k in STEPS},
    "runs": [{"index": N, "step": S, "controller": ANY, "x_ref": N, "duration": N,
              "ran": N, "decided": B, "disturbance": B, "verdict": S, "reason": S,
              "omega_osc": N, "growth": N, "overshoot": N}], "ticks": N, "decisions": [S],
    "completed": B,
    "error": S,
    "verdicts": {n: {"verdict": S, "why": S} for n in ("PI", "PI-Lead", "PID")},
    "recommended": {"controller": S, "why": S},
    "robustness_status": {n: {"status": S, "reason": S} for n in ("PI", "PI-Lead", "PID")},
    "relay": {**{k: N for k in ("Ku", "Tu", "omega", "a", "d", "h", "sigma", "phi_deg",
                               "plant_seconds")}, "experiments": [N], "role": S,
              "seeds": [{k: N for k in ("Ku", "omega", "inv_ti", "omega_pi", "step1_start",
                                        "zn_start")}]},
}
PREDICTED = {"stable": B, "winding": N, "pm_deg": N, "gm_db": N, "ms": N, "delay_margin_s": N,
             "omega_c": N}
"""A loop predicted from the PI's measured one (docs/verdicts.md)."""
PILEAD_SCHEMA: dict[str, Any] = {
    "ti_search": [{"omega_pi": N, "Ti": N, **_RUN}], "omega_pi_bar": N, "omega_gc_bar": N,
    "ti_backoffs": N, "Ti": N,
    "kp_scan": [{"Kp": N, "M": N, "verdict": S, "settled": B, "index": N, "used": B}],
    "Kp": N, "M": N, "zeta": N, "phi_m_deg": N, "phi_m_note": S, "gain_note": S,
    "lead": {"tau": N, "alpha": N, "K_L": N},
    "lead_noise": {"u_noise_PI": N, "u_noise_PI_Lead": N, "ratio": N},
    "lead_paper": {"equation": S, "kind": S, "Kp": N, "Ti": N, "tau": N, "alpha": N, "K_L": N,
                   "run": B, "predicted": PREDICTED},
    "lead_guard": {"adapted": S, "why": S, "run": B, "predicted": PREDICTED},
    "room": {"Kp_paper": N, "Kp": N, "M_branch": N, "why": S, "predicted": PREDICTED},
}
ZN_SCHEMA: dict[str, Any] = {
    "zn": {"Ku": N, "Tu": N, "Kp": N, "Ti": N, "Td": N, "filter_order": N, "filter_hz": N,
           "search": [{"Kp": N, **_RUN}]},
}
MARGINS: dict[str, Any] = {
    **{k: N for k in ("pm_deg", "pm_deg_sd", "gm_db", "gm_db_sd", "ms", "ms_sd",
                      "delay_margin_s", "delay_margin_s_sd", "omega_c", "omega_c_sd",
                      "omega_180", "omega_ms", "distortion", "amplitude", "period", "tones",
                      "periods", "discarded", "points_used", "index", "duration", "step_index",
                      "M", "phi_m_from_M_deg")},
    "amplitude_why": S,
    "crossovers": [{"omega": N, "pm_deg": N}],
    "points": [{"omega": N, "re": N, "im": N, "coherence": N, "snr": N, "distortion": N,
                "used": B}],
}
"""One loop's measured robustness (``robustness.<loop>``, docs/result-json.md)."""
EVALUATION_KEYS = {"controller": S, "x_ref": N, "disturbance": B, "index": N, "verdict": S,
                   "metrics": _METRICS}
BENCH_ROW = {**{k: N for k in ("plant_seconds", "pm_deg", "gm_db", "ms", "overshoot",
                               "load_iae", "u_noise", "load_iae_ratio", "u_noise_ratio")},
             "verdict": S}
"""One row of the bench table (``bench.<method>``)."""
BASELINE = {"controller": ANY, "source": S, "model": ANY, "plant_seconds": N,
            "experiments": [N], "verdict": {"verdict": S, "why": S}, "error": S,
            "metrics": {"runs": [{k: v for k, v in EVALUATION_KEYS.items()
                                  if k != "controller"}], "summary": BENCH_ROW},
            "robustness": MARGINS}
"""One method of the bench (``baselines.<method>``)."""
RELAY = {k: N for k in ("Ku", "Tu", "omega", "a", "d", "h", "sigma", "phi_deg",
                        "plant_seconds")} | {"experiments": [N]}
BENCH_SCHEMA: dict[str, Any] = {
    "baselines": {"relay": RELAY, **{m: BASELINE for m in METHODS}},
    "bench": {m: BENCH_ROW for m in ("PI", "PI-Lead", *METHODS)},
}
PROCEDURE_CONTROLLERS = {"pilead": ("PI", "PI-Lead"), "zn": ("PID",),
                         "both": ("PI", "PI-Lead", "PID")}


def result_schema(procedure: str) -> dict[str, Any]:
    """What the result JSON of a scenario with this procedure can hold."""
    schema = dict(COMMON_SCHEMA)
    if procedure in ("pilead", "both"):
        schema.update(PILEAD_SCHEMA)
        schema["pi_paper"] = {**CONTROLLERS["PI"], "robustness": MARGINS}
    if procedure in ("zn", "both"):
        schema.update(ZN_SCHEMA)
    names = PROCEDURE_CONTROLLERS[procedure]
    schema["controllers"] = {n: CONTROLLERS[n] for n in names}
    schema["evaluation"] = [EVALUATION_KEYS]
    schema["robustness"] = {n: MARGINS for n in names}
    schema.update(BENCH_SCHEMA)
    return schema


# -- checking what comes in: the same language, read the other way ---------------------------

def check(value: Any, schema: Any, path: str = "") -> list[str]:
    """What in ``value`` breaks ``schema`` (this module's language; ``integer`` too), as
    ``path: what is wrong`` lines; empty when it fits. A leaf may always be null (the
    writers store a non-finite number as null); keys the schema does not know are left for
    the reader to ignore."""
    where = path or "the value"
    if value is None or schema == ANY:
        return []
    if isinstance(schema, dict):
        if not isinstance(value, dict):
            return [f"{where}: {_kind(value)} where a table belongs"]
        out = []
        for key, sub in schema.items():
            if key in value:
                out += check(value[key], sub, f"{path}.{key}" if path else key)
        return out
    if isinstance(schema, list):
        if not isinstance(value, list):
            return [f"{where}: {_kind(value)} where a list belongs"]
        out = []
        for i, item in enumerate(value):
            out += check(item, schema[0], f"{path}[{i}]")
        return out
    if isinstance(schema, tuple):  # one of several
        problems = [check(value, alt, path) for alt in schema]
        return [] if any(not p for p in problems) else problems[0]
    ok = {N: isinstance(value, int | float) and not isinstance(value, bool),
          INT: isinstance(value, int) and not isinstance(value, bool),
          S: isinstance(value, str), B: isinstance(value, bool)}[schema]
    return [] if ok else [f"{where}: {_kind(value)} where a{'n' if schema == INT else ''} "
                          f"{schema} belongs"]


def _kind(value: Any) -> str:
    return {dict: "a table", list: "a list", str: f"the string {str(value)[:40]!r}",
            bool: f"the boolean {value}"}.get(type(value), f"the {type(value).__name__} "
                                                          f"{str(value)[:40]}")


def missing(value: Any, required: tuple[str, ...], path: str = "") -> list[str]:
    """The required keys ``value`` (a table) lacks or holds as null."""
    if not isinstance(value, dict):
        return []
    return [f"{path + '.' if path else ''}{k}: missing" for k in required
            if value.get(k) is None]


# What a session log holds (docs/mcap-schema.md), for the reader: the experiment messages
# on /experiments and the metadata record "pilead-fmi".
PULSE = {"start": N, "hold": N, "ramp": N, "amplitude": N}
EXPERIMENT_SPEC = {
    "controller": {"kind": S, "Kp": N, "Ti": N, "Td": N, "tau": N, "alpha": N, "K_L": N,
                   "filter_order": INT, "filter_hz": N, "u_min": N, "u_max": N,
                   "d": N, "h": N},
    "x_ref": N, "x0": N, "duration": N, "step_time": N, "u_ff": N, "disturbance": PULSE,
    "step": S,
    "excitation": {"kind": S, "start": INT, "period": INT, "harmonics": [INT], "amplitude": N,
                   "phases": [N]},
    "stop": {"kind": S, "min_time": N, "confirm": N, "growth_tolerance": N, "growth_floor": N,
             "omega_tolerance": N, "near": N, "near_cycles": N, "near_ticks": N,
             "band": N, "hold": N,
             "hold_ratio": N, "quiet": N,
             "discard": INT, "min_periods": INT, "mode": S},
}
EXPERIMENT_MESSAGE = {
    "index": INT, "step": S, "experiment": EXPERIMENT_SPEC, "seed": INT, "dt": N, "ticks": INT,
    "start_ns": INT, "aborted": S, "decided": B, "verdict": S, "metrics": ANY, "response": ANY,
    "extras": [S], "derived": [S],
}
EXPERIMENT_REQUIRED = ("index",)
SETUP = {"name": S, "x0": N, "u_ff": N, "u_range": [N], "weight": N, "kp0": N,
         "envelope": {"y_min": N, "y_max": N, "u_abs_max": N, "stop_on_contact": B},
         "travel": [N],
         "units": {"input": S, "output": S, "disturbance": S}, "disturbance": S,
         "notes": [S], "info": ANY}
LOG_METADATA = {"command": S, "tool_version": S, "started": S, "log_level": S,
                "settings": ANY, "setup": SETUP, "plant": ANY, "format_version": INT}


def schema_of(cls: type) -> dict[str, Any]:
    """The schema of a settings dataclass's ``to_json()``, from its fields' type hints
    (so that a log's recorded settings are checked against what the code declares)."""
    import collections.abc
    import dataclasses
    import types
    import typing

    hints = typing.get_type_hints(cls)

    def leaf(t: Any) -> Any:
        if dataclasses.is_dataclass(t):
            return schema_of(t)
        origin = typing.get_origin(t)
        if origin in (typing.Union, types.UnionType):
            alts = tuple(leaf(a) for a in typing.get_args(t) if a is not type(None))
            return alts[0] if len(alts) == 1 else alts
        if origin in (tuple, list):
            args = [a for a in typing.get_args(t) if a is not Ellipsis]
            return [leaf(args[0]) if args else ANY]
        if origin in (dict, collections.abc.Mapping):
            return {}  # a table of any keys
        if origin is typing.Literal:
            return S
        return {float: N, int: INT, str: S, bool: B}.get(t, ANY)

    return {f.name: leaf(hints[f.name]) for f in dataclasses.fields(cls)}


# -- the published JSON Schema (docs/result.schema.json) -------------------------------------

def json_schema(schema: Any = None) -> dict[str, Any]:
    """The result JSON's layout (:func:`result_schema` of every procedure) as a JSON Schema
    (draft 2020-12), generated from this module's one description of it: tables are
    objects (keys they do not name are allowed: new keys keep :data:`SCHEMA_VERSION`), a
    leaf may be null (a non-finite number is written as null)."""
    if schema is None:
        top = _to_json_schema(result_schema("both"))
        top.update({"$schema": "https://json-schema.org/draft/2020-12/schema",
                    "title": "pilead-fmi result.json",
                    "description": "The result of a pilead-fmi session (tune, pilead or zn), "
                                   f"schema_version {SCHEMA_VERSION}. Generated from "
                                   "pilead_fmi/schema.py: python -m pilead_fmi.schema",
                    "required": ["schema_version", "tool_version", "plant", "completed"]})
        return top
    return _to_json_schema(schema)


def _to_json_schema(schema: Any) -> dict[str, Any]:
    if schema == ANY:
        return {}
    if isinstance(schema, dict):
        if not schema:
            return {"type": ["object", "null"]}
        return {"type": ["object", "null"],
                "properties": {k: _to_json_schema(v) for k, v in schema.items()}}
    if isinstance(schema, list):
        return {"type": ["array", "null"], "items": _to_json_schema(schema[0])}
    if isinstance(schema, tuple):
        return {"anyOf": [_to_json_schema(s) for s in schema]}
    return {"type": [schema, "null"]}


if __name__ == "__main__":
    import json
    import sys

    sys.stdout.write(json.dumps(json_schema(), indent=2) + "\n")
