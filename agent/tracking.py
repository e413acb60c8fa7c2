"""Executing a flat-output plan on a unicycle (DESIGN.md §4): flatness and a tracking tube.

The planner's model is the double integrator of the flat outputs ``(x, y)``:
state ``X = [x, y, vx, vy]``, input ``a = [ax, ay]``.  The robot is a unicycle
``x' = v cos th, y' = v sin th, th' = w, v' = u_v`` with wheel speeds
``v_r = v + d w``, ``v_l = v - d w`` (``d`` = half the axle).

Flatness: ``th = atan2(vy, vx)``, ``v = |(vx, vy)|`` and
``(u_v, w) = Q^-1 (ax, ay)``, ``Q = [[cos th, -v sin th], [sin th, v cos th]]``,
i.e. ``u_v = ax cos th + ay sin th``, ``w = (ay cos th - ax sin th) / v``.
``Q`` is singular at ``v = 0``; there the heading of the coming motion is
``atan2(ay, ax)`` and the robot turns towards it (forwards or backwards,
whichever is nearer) instead of dividing by ``v``.

Tube: the gain ``K`` and metric ``P`` of :mod:`spec.tube` (shared with the hub and the
margin check); the tracker applies ``u_k = v_k + K (X_k - X_nom_k)`` and reports
``psi(X - X_nom)`` per step.  The simulated robot follows ``u_k`` itself with its
onboard loop (:class:`env.world.FlatDrive`, closed at the physics rate); the wheel
speeds computed here are the open-loop profile of the same step (flatness along
the predicted heading), which the control carries for a robot driven by wheels.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spec.tube import Tube, tracked_input

# Below this speed (m/s) the heading is taken from the commanded acceleration, not the velocity.
STANDSTILL_SPEED = 1e-3
# Heading error (rad) -> turn rate (rad/s): how fast the robot aligns with the flat heading.
HEADING_GAIN = 8.0


def wrap_angle(a: float) -> float:
    """Angle in ``(-pi, pi]``."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def flat_to_unicycle(velocity: np.ndarray, accel: np.ndarray, theta: float) -> tuple[float, float]:
    """Flat ``(vx, vy), (ax, ay)`` -> unicycle ``(v, w)`` for a robot whose heading is ``theta``.

    The target heading is ``atan2(vy, vx)`` or its opposite (driving backwards),
    whichever is nearer ``theta``; at standstill (``|vel| < STANDSTILL_SPEED``,
    where ``Q`` is singular) it is the heading of the coming motion,
    ``atan2(ay, ax)`` up to ``pi``.  ``v`` is the projection of the flat velocity
    on the heading, ``w = (Q^-1 a)_2 = (ay cos th - ax sin th) / v`` (omitted at
    standstill) plus ``HEADING_GAIN * (target - theta)``.
    """
    vx, vy = float(velocity[0]), float(velocity[1])
    ax, ay = float(accel[0]), float(accel[1])
    speed = math.hypot(vx, vy)
    v = vx * math.cos(theta) + vy * math.sin(theta)
    if speed < STANDSTILL_SPEED:
        if math.hypot(ax, ay) < STANDSTILL_SPEED:
            return v, 0.0
        target, _ = _nearest_heading(math.atan2(ay, ax), theta)
        return v, HEADING_GAIN * wrap_angle(target - theta)
    target, sign = _nearest_heading(math.atan2(vy, vx), theta)
    w_ff = (ay * math.cos(target) - ax * math.sin(target)) / (sign * speed)
    return v, w_ff + HEADING_GAIN * wrap_angle(target - theta)


def _nearest_heading(direction: float, theta: float) -> tuple[float, float]:
    """``direction`` or ``direction + pi``, whichever is nearer ``theta``; sign +1 forwards, -1 backwards."""
    if abs(wrap_angle(direction - theta)) <= math.pi / 2:
        return direction, 1.0
    return wrap_angle(direction + math.pi), -1.0


def wheel_speeds(v: float, w: float, half_axle: float) -> tuple[float, float]:
    """``(v_r, v_l) = (v + d w, v - d w)``."""
    return v + half_axle * w, v - half_axle * w


@dataclass(frozen=True)
class StepCommand:
    """What the robot does during one control step: the tracked flat input and wheel speeds."""

    accel: np.ndarray
    wheels: tuple[tuple[float, float], ...]
    tube: float


class Tracker:
    """Turns a nominal flat plan into wheel commands, step by step, with the tube feedback.

    ``states`` (H+1, 4) and ``inputs`` (H, 2) are the plan; ``first_step`` the
    absolute step of ``states[0]``.  Past the plan's end the robot brakes.
    """

    def __init__(self, tube: Tube, dt: float, u_min: np.ndarray, u_max: np.ndarray,
                 half_axle: float, substeps: int = 10, wheel_limit: float = math.inf) -> None:
        self.wheel_limit = wheel_limit  # |wheel speed| of the open-loop view (near standstill w = a / v is unbounded)
        self.tube = tube
        self.dt = dt
        self.u_min = np.asarray(u_min, dtype=float)
        self.u_max = np.asarray(u_max, dtype=float)
        self.half_axle = half_axle
        self.substeps = substeps

    def command(self, step: int, X: np.ndarray, theta: float,
                plan_states: np.ndarray, plan_inputs: np.ndarray) -> StepCommand:
        """``u = v_k + K (X - X_nom_k)`` clipped to the input box, then flatness per sub-step.

        ``X`` is the measured flat state ``[x, y, v cos th, v sin th]``, ``theta`` the heading.
        Within the step the flat model moves as ``vel(t) = vel_k + u t``; each
        sub-step's ``(v, w)`` comes from :func:`flat_to_unicycle` at its midpoint
        along the unicycle's own predicted heading.
        """
        X = np.asarray(X, dtype=float)
        if step < len(plan_inputs):
            u = tracked_input(self.tube, X, plan_states[step], plan_inputs[step], self.u_min, self.u_max)
            psi = self.tube.psi(X - plan_states[step])
        else:
            u = np.clip(-X[2:] / self.dt, self.u_min, self.u_max)
            psi = self.tube.psi(X - plan_states[-1]) if len(plan_states) else 0.0
        h = self.dt / self.substeps
        wheels = []
        for j in range(self.substeps):
            velocity = X[2:] + u * (j + 0.5) * h
            v, w = flat_to_unicycle(velocity, u, theta)
            right, left = wheel_speeds(v, w, self.half_axle)
            wheels.append((min(max(right, -self.wheel_limit), self.wheel_limit),
                           min(max(left, -self.wheel_limit), self.wheel_limit)))
            theta = wrap_angle(theta + w * h)
        return StepCommand(accel=u, wheels=tuple(wheels), tube=psi)
