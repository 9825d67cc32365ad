"""The cubic spline through measured points that the margins are read on: what
``scipy.interpolate.CubicSpline(x, y)`` makes (not-a-knot ends), in numpy.

Written out because importing scipy.interpolate costs 0.4-0.5 s of a process's CPU (scipy
parses thousands of docstrings on the way, through scipy.optimize), which every tune, batch
slot and replay paid for the margins of three loops. The points are a few dozen
frequencies, so the slopes' tridiagonal system is solved densely. Tested against scipy's to
1e-12.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Spline"]


class Spline:
    """The not-a-knot cubic spline through ``(x[i], y[i])``, for each column of ``y``.

    ``c[k, i, j]`` is the coefficient of ``(x - x[i]) ** (3 - k)`` on ``[x[i], x[i+1]]`` of
    column j, as scipy's ``PPoly.c``; calling it evaluates every column at the given points
    (beyond the ends, the end pieces go on).

    Parameters
    ----------
    x : increasing abscissae (at least 4).
    y : the ordinates, one row per abscissa (a column per curve), or one curve.
    """

    def __init__(self, x: np.ndarray, y: np.ndarray):
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        y2 = y.reshape(len(x), -1)
        n = len(x)
        if n < 4 or not np.all(np.diff(x) > 0):
            raise ValueError("a spline needs at least 4 increasing abscissae")
        dx = np.diff(x)[:, None]
        slope = np.diff(y2, axis=0) / dx
        # The slopes s at the points: C2 continuity inside; at each end the third derivative
        # continuous across the first (last) inner point (not-a-knot).
        A = np.zeros((n, n))
        b = np.empty_like(y2)
        i = np.arange(1, n - 1)
        A[i, i - 1] = dx[1:, 0]
        A[i, i] = 2.0 * (dx[:-1, 0] + dx[1:, 0])
        A[i, i + 1] = dx[:-1, 0]
        b[1:-1] = 3.0 * (dx[1:] * slope[:-1] + dx[:-1] * slope[1:])
        d = x[2] - x[0]
        A[0, 0], A[0, 1] = dx[1, 0], d
        b[0] = ((dx[0] + 2.0 * d) * dx[1] * slope[0] + dx[0] ** 2 * slope[1]) / d
        d = x[-1] - x[-3]
        A[-1, -1], A[-1, -2] = dx[-2, 0], d
        b[-1] = (dx[-1] ** 2 * slope[-2] + (2.0 * d + dx[-1]) * dx[-2] * slope[-1]) / d
        s = np.linalg.solve(A, b)
        # Each piece as the cubic Hermite polynomial of its end values and slopes.
        t = (s[:-1] + s[1:] - 2.0 * slope) / dx
        self.x = x
        self.c = np.stack([t / dx, (slope - s[:-1]) / dx - t, s[:-1], y2[:-1]])
        self._shape = y.shape[1:]

    def __call__(self, at: float | np.ndarray) -> np.ndarray:
        v = np.asarray(at, dtype=np.float64)
        flat = v.reshape(-1)
        i = np.clip(np.searchsorted(self.x, flat, side="right") - 1, 0, len(self.x) - 2)
        h = (flat - self.x[i])[:, None]
        c = self.c[:, i]
        out = ((c[0] * h + c[1]) * h + c[2]) * h + c[3]
        return out.reshape(v.shape + self._shape)
