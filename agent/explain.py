"""Infeasibility in the task's own terms: requirements by label, the start state by value."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agent.requirements import Requirement

FLAT_STATE_NAMES = ("x", "y", "vx", "vy")


def describe_state(state: np.ndarray) -> str:
    """``"x=-8, y=1.5, vx=0, vy=0"`` for the flat unicycle state, ``"x0=(...)"`` otherwise."""
    values = [f"{v:g}" for v in np.asarray(state, float)]
    if len(values) == len(FLAT_STATE_NAMES):
        return ", ".join(f"{n}={v}" for n, v in zip(FLAT_STATE_NAMES, values))
    return f"({', '.join(values)})"


def _origin(start_step: int, dt: float) -> str:
    return "the start state" if start_step == 0 else f"the state reached at {start_step * dt:g} s"


def describe_conflict(conflict: Sequence[Requirement]) -> str:
    """``"'be in goal at 3.0 s' and 'stay out of unsafe at 2.5 s'"``."""
    labels = [f"'{r.label}'" for r in conflict]
    return labels[0] if len(labels) == 1 else ", ".join(labels[:-1]) + " and " + labels[-1]


def explain_conflict(conflict: Sequence[Requirement], start: np.ndarray, start_step: int, dt: float) -> str:
    """One irreducible conflict: what cannot hold together, from where."""
    origin = _origin(start_step, dt)
    what = "cannot hold" if len(conflict) == 1 else "cannot all hold"
    return (f"{describe_conflict(conflict)} {what} from {origin} ({describe_state(start)}) "
            "within the robot's input and speed limits")


def explain_unreachable(start: np.ndarray, start_step: int, dt: float) -> str:
    """Not even the dynamics hold: the robot cannot stay within its limits and the workspace."""
    return (f"infeasible: no trajectory from {_origin(start_step, dt)} ({describe_state(start)}) "
            "stays within the robot's limits and the workspace")


def explain_exhausted(conflicts: Sequence[Sequence[Requirement]], start: np.ndarray, start_step: int, dt: float,
                      shown: int = 4) -> str:
    """The search tried every way to meet the spec; list the (smallest) conflicts it met (at least two)."""
    ordered = sorted({tuple(c) for c in conflicts}, key=lambda c: (len(c), [r.step for r in c]))
    lines = [explain_conflict(c, start, start_step, dt) for c in ordered[:shown]]
    more = len(ordered) - shown
    tail = f"\n  (and {more} more like these)" if more > 0 else ""
    if len(lines) == 1:
        return "infeasible: " + lines[0] + tail
    return ("infeasible: every way to satisfy the specification runs into one of these conflicts:\n  - "
            + "\n  - ".join(lines) + tail)
