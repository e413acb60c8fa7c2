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

from spec.mtl.ast import Always, Eventually, Formula, Interval, PnfTransformer, Until
from spec.mtl.normal import compile_spec

#: samples per control step of every dense record (the issue's minimum)
DENSE_PER_STEP = 10

QUADRATIC_MODELS = ("flat_unicycle",)


def control_points(states: np.ndarray, dt: float, model: str, ny: int = 2) -> np.ndarray:
    """Control points ``(H, m, ny)`` of every step's curve from states ``(H+1, nx)``.

    ``m = 3`` for the flat unicycle (``[position, velocity]`` states), ``m = 2``
    (the segment) otherwise; the positions are the first ``ny`` state entries.
    """
    states = np.asarray(states, float)
    p = states[:, :ny]
    if model in QUADRATIC_MODELS:
        middle = p[:-1] + 0.5 * dt * states[:-1, ny:2 * ny]
        return np.stack([p[:-1], middle, p[1:]], axis=1)
    return np.stack([p[:-1], p[1:]], axis=1)


def motion_model(dynamics) -> str:
    """``"flat_unicycle"`` when the model is a double integrator ``[p, v]`` with the input held over
    the step (its motion is the Bezier curve), else ``"linear"`` (the straight segment)."""
    ny, nx, dt = dynamics.ny, dynamics.nx, dynamics.dt
    if nx != 2 * ny:
        return "linear"
    eye, zero = np.eye(ny), np.zeros((ny, ny))
    A = np.block([[eye, dt * eye], [zero, eye]])
    B = np.vstack([0.5 * dt * dt * eye, dt * eye])
    C = np.hstack([eye, zero])
    same = (dynamics.B.shape == B.shape and np.allclose(dynamics.A, A) and np.allclose(dynamics.B, B)
            and np.allclose(dynamics.C, C))
    return "flat_unicycle" if same else "linear"


def dense_outputs(states: np.ndarray, dt: float, per_step: int = DENSE_PER_STEP,
                  model: str = "flat_unicycle") -> np.ndarray:
    """The continuous motion sampled ``per_step`` times per step: ``(H * per_step + 1, 2)``.

    ``states`` are ``(H+1, nx)``; for the linear model only the first two
    entries (the outputs) are used.
    """
    if per_step < 1:
        raise ValueError(f"per_step must be at least 1, got {per_step}")
    return curve_samples(control_points(states, dt, model), per_step)


def curve_samples(points: np.ndarray, per_step: int = DENSE_PER_STEP) -> np.ndarray:
    """Samples ``(H * per_step + 1, n)`` of the Bezier curves (3 control points) or segments (2)
    with control points ``(H, m, n)``; the last sample is the last curve's end."""
    points = np.asarray(points, float)
    s = (np.arange(per_step) / per_step)[None, :, None]
    if points.shape[1] == 3:
        p0, p1, p2 = points[:, 0:1], points[:, 1:2], points[:, 2:3]
        inner = (1 - s) ** 2 * p0 + 2 * s * (1 - s) * p1 + s ** 2 * p2
    else:
        p0, p1 = points[:, 0:1], points[:, 1:2]
        inner = (1 - s) * p0 + s * p1
    return np.vstack([inner.reshape(-1, points.shape[2]), points[-1:, -1]])


def scaled_formula(formula: Formula, factor: int) -> Formula:
    """A PNF formula with intervals in steps, re-expressed in steps ``factor`` times finer (for a dense
    trajectory with ``factor`` samples per step)."""
    return _Scaled(factor).visit(formula)


class _Scaled(PnfTransformer):
    """Every interval ``[lo, hi]`` becomes ``[factor lo, factor hi]``."""

    def __init__(self, factor: int) -> None:
        self.factor = factor

    def interval(self, node: Always | Eventually | Until) -> Interval:
        return Interval(node.interval.lo * self.factor, node.interval.hi * self.factor)


def dense_formula(text: str, dt: float, per_step: int, regions: Iterable[str],
                  agents: Iterable[str] | None = None, source: str = "<formula>") -> Formula:
    """The spec compiled for a dense trajectory (intervals in steps of ``dt / per_step``)."""
    return compile_spec(text, dt / per_step, regions, agents, source)
