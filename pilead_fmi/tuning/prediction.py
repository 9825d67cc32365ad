"""The loop of one controller predicted from another's measured loop, model-free.

The robustness experiment measures the loop gain L = C G of a controller C at its tones
(:mod:`pilead_fmi.robustness`), without a model of the plant G. Another controller C' on
the same plant has the loop L' = C' G = L C' / C, and C' / C is known exactly at every
tone: both are discretised by Tustin (a substitution, so that the PI-Lead's C(z) L(z) is
the PI's C(z) times the Lead's L(z) exactly). Hence on the measured points

    L_PIL(e^{j w dt}) = L_PI(e^{j w dt}) Lead(e^{j w dt}),   L_PI'(w) = (Kp' / Kp) L_PI(w),

and the predicted margins are read as the measured ones are (:func:`robustness.margins`).
Where the measured loop is stable (its step responses settled), the predicted one is
stable when 1 + L' winds around the origin as often as 1 + L does along the unit circle
(the Nyquist criterion: both have the same open-loop poles, the Lead's and the PI's being
stable or at z = 1): the winding of (1 + L') / (1 + L), which at the grid's low end is
C' / C > 0 (|L| >> 1) and at its top end about 1 (|L| << 1), on the measured points
interpolated as the margins are (splines of log |L| and the unwrapped phase over log w).
What lies outside the grid (a resonance above a quarter of the sample rate) is not seen:
the prediction is checked by experiment before a controller is recommended.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from .. import robustness as rb
from ..control import Controller
from ..errors import CannotFinish
from ..spline import Spline

__all__ = ["Prediction", "controller_response", "predict"]

FINE = 16
"""Points of the interpolated curve per interval of the measured grid, for the winding."""


def controller_response(c: Controller, omega: np.ndarray, dt: float) -> np.ndarray:
    """C(e^{j w dt}) of the controller as the loop runs it (Tustin at dt).

    Parameters
    ----------
    c : the controller.
    omega : frequencies, rad/s.
    dt : the loop's tick, s.
    """
    d = c.discretize(dt)
    z = np.exp(1j * np.asarray(omega, dtype=np.float64) * dt)
    n = len(d.B)
    if not n:
        return np.full(len(z), complex(d.D))
    x = np.linalg.solve(z[:, None, None] * np.eye(n) - d.A,
                        np.broadcast_to(d.B.astype(complex)[:, None], (len(z), n, 1)))[:, :, 0]
    return x @ d.C + d.D


@dataclasses.dataclass(frozen=True)
class Prediction:
    """The loop of ``controller`` as predicted from a measured loop.

    values : its margins on the measured points (None where they cannot be read).
    stable : whether its closed loop is stable, by the winding against the measured loop.
    winding : the change in the closed loop's poles outside the unit circle against the
        measured loop's (0: as stable as it).
    """

    controller: Controller
    values: rb.MarginValues | None
    stable: bool
    winding: int

    def to_json(self) -> dict[str, Any]:
        v = self.values
        out: dict[str, Any] = {"stable": self.stable, "winding": self.winding}
        for key, attr in (("pm_deg", "pm_deg"), ("gm_db", "gm_db"), ("ms", "ms"),
                          ("delay_margin_s", "delay_margin"), ("omega_c", "omega_c")):
            out[key] = getattr(v, attr) if v is not None else None
        return out


def predict(measured: rb.Margins, base: Controller, new: Controller, dt: float) -> Prediction:
    """The loop of ``new`` on the plant whose loop under ``base`` was ``measured``.

    Parameters
    ----------
    measured : the robustness reading of the loop under ``base``.
    base : the controller the loop was measured with.
    new : the controller to predict.
    dt : the loop's tick, s.

    Returns
    -------
    The :class:`Prediction`.
    """
    r = measured.response
    w, L = r.omega[r.used], r.L[r.used]
    ratio = controller_response(new, w, dt) / controller_response(base, w, dt)
    Ln = L * ratio
    try:
        values = rb.margins(w, 1.0 / (1.0 + Ln))
    except CannotFinish:
        values = None
    n = winding(w, L, lambda ww: controller_response(new, ww, dt) /
                controller_response(base, ww, dt))
    return Prediction(new, values, n == 0, n)


def winding(w: np.ndarray, L: np.ndarray, ratio: Any) -> int:
    """How many more closed-loop poles lie outside the unit circle with the loop L ratio(w)
    than with the loop L (measured at w): the winding number of (1 + L ratio) / (1 + L)
    around the origin over the whole unit circle (twice that over 0 < w < pi / dt)."""
    if len(w) < 4:
        return 0
    x = np.log(w)
    spline = Spline(x, np.column_stack([np.log(np.abs(L)), np.unwrap(np.angle(L))]))
    fine = np.concatenate([np.linspace(x[i], x[i + 1], FINE, endpoint=False)
                           for i in range(len(x) - 1)] + [x[-1:]])
    v = spline(fine)
    Lf = np.exp(v[:, 0] + 1j * v[:, 1])
    q = (1.0 + Lf * ratio(np.exp(fine))) / (1.0 + Lf)
    turn = float(np.sum(np.angle(q[1:] / q[:-1])))
    return int(round(turn / math.pi))
