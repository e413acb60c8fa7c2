"""The motion between samples, and the spec judged on it (DESIGN.md §7).

Over control step k, with ``s = t / dt`` in ``[0, 1]``:

* ``flat_unicycle`` (double integrator, input held over the step):
  ``p(t) = p_k + v_k t + a_k t^2 / 2`` with ``a_k = (v_{k+1} - v_k) / dt``, the
  quadratic Bezier curve with control points ``P0 = p_k``,
  ``P1 = p_k + (dt/2) v_k``, ``P2 = p_{k+1}``;
* ``linear`` (any discrete-time model): the straight segment
  ``(1 - s) p_k + s p_{k+1}``, control points ``P0 = p_k``, ``P1 = p_{k+1}``.

Both curves lie in the convex hull of their control points.  A dense
trajectory has ``per_step`` samples per step, sample ``j`` at time
``j * dt / per_step``; the spec is judged on it by compiling its intervals
with ``dt / per_step`` and applying the ordinary robust semantics.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from spec.mtl.ast import Formula
from spec.mtl.normal import compile_spec

#: samples per control step of every dense record (the issue's minimum)
DENSE_PER_STEP = 10

QUADRATIC_MODELS = ("flat_unicycle",)


def control_points(states: np.ndarray, dt: float, model: str) -> np.ndarray:
    """Control points ``(H, m, 2)`` of every step's curve from states ``(H+1, nx)``.

    ``m = 3`` for the flat unicycle (``[x, y, vx, vy]`` states), ``m = 2``
    (the segment) otherwise; the positions are the first two state entries.
    """
    states = np.asarray(states, float)
    p = states[:, :2]
    if model in QUADRATIC_MODELS:
        middle = p[:-1] + 0.5 * dt * states[:-1, 2:4]
        return np.stack([p[:-1], middle, p[1:]], axis=1)
    return np.stack([p[:-1], p[1:]], axis=1)


def dense_outputs(states: np.ndarray, dt: float, per_step: int = DENSE_PER_STEP,
                  model: str = "flat_unicycle") -> np.ndarray:
    """The continuous motion sampled ``per_step`` times per step: ``(H * per_step + 1, 2)``.

    ``states`` are ``(H+1, nx)``; for the linear model only the first two
    entries (the outputs) are used.
    """
    if per_step < 1:
        raise ValueError(f"per_step must be at least 1, got {per_step}")
    points = control_points(states, dt, model)
    s = (np.arange(per_step) / per_step)[None, :, None]
    if points.shape[1] == 3:
        p0, p1, p2 = points[:, 0:1], points[:, 1:2], points[:, 2:3]
        inner = (1 - s) ** 2 * p0 + 2 * s * (1 - s) * p1 + s ** 2 * p2
    else:
        p0, p1 = points[:, 0:1], points[:, 1:2]
        inner = (1 - s) * p0 + s * p1
    last = np.asarray(states, float)[-1:, :2]
    return np.vstack([inner.reshape(-1, 2), last])


def dense_formula(text: str, dt: float, per_step: int, regions: Iterable[str],
                  agents: Iterable[str] | None = None, source: str = "<formula>") -> Formula:
    """The spec compiled for a dense trajectory (intervals in steps of ``dt / per_step``)."""
    return compile_spec(text, dt / per_step, regions, agents, source)
