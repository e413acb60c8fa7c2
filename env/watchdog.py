"""A robot whose agent is gone stops: the wheel commands of a controlled brake.

When an agent's liveliness token vanishes (its process crashed or was
killed) nobody steers its robot any more.  Instead of coasting on at its
speed, the robot brakes straight ahead at the model's acceleration bound
``a``: over the sub-steps ``j = 1..n`` of a control step of ``dt`` both wheels
turn at ``v_j = sign(v) max(0, |v| - a j dt / n)``, so it is at rest after
``|v| / a`` seconds and never turns.
"""
from __future__ import annotations

import math

BRAKE_SUBSTEPS = 10


def brake_wheels(speed: float, dt: float, decel: float,
                 substeps: int = BRAKE_SUBSTEPS) -> tuple[tuple[float, float], ...]:
    """``(v_r, v_l)`` per sub-step of ``dt / substeps`` that brake ``speed`` towards 0 at ``decel``."""
    h = dt / substeps
    wheels = []
    for j in range(1, substeps + 1):
        v = math.copysign(max(0.0, abs(speed) - decel * j * h), speed)
        wheels.append((v, v))
    return tuple(wheels)
