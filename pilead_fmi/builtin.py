"""The built-in plants: which variables of our own FMUs play which role in the loop."""

from __future__ import annotations

import dataclasses

from .errors import InputError

__all__ = ["MODELS", "PROFILES", "Profile", "profile"]


@dataclasses.dataclass(frozen=True)
class Profile:
    """The wiring of a built-in model's FMU, and its defaults for the procedure."""

    model: str
    input: str
    output: str
    disturbance: str
    extras: tuple[str, ...]
    true_output: str
    contact: str | None
    seed_parameter: str
    rest_parameter: str
    u_ff_variable: str | None
    travel_parameters: tuple[str, str] | None
    u_range_parameters: tuple[str, str] | None
    mass_parameter: str | None
    gravity_parameter: str | None
    kp0: float | None


PROFILES = {
    "vcm_actuator": Profile(
        model="vcm_actuator", input="u", output="x_meas", disturbance="F_d",
        extras=("x", "v", "i", "u_applied", "contact"), true_output="x", contact="contact",
        seed_parameter="noise_seed", rest_parameter="x0", u_ff_variable="u_ff",
        travel_parameters=("stop_min", "stop_max"), u_range_parameters=("u_min", "u_max"),
        mass_parameter="m", gravity_parameter="g", kp0=300.0,
    ),
    "linear_servo": Profile(
        model="linear_servo", input="command", output="position", disturbance="load",
        extras=("position_true", "rate"), true_output="position_true", contact=None,
        seed_parameter="seed", rest_parameter="p0", u_ff_variable=None,
        travel_parameters=None, u_range_parameters=None, mass_parameter=None,
        gravity_parameter=None, kp0=None,
    ),
}


MODELS = tuple(PROFILES)
"""The built-in plants: the folders of ``models/`` that have a profile here."""


def profile(model: str) -> Profile:
    try:
        return PROFILES[model]
    except KeyError:
        raise InputError(f"unknown built-in plant {model!r}: use one of "
                         f"{', '.join(MODELS)}") from None

