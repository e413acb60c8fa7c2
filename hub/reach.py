"""Group leaves no plan can meet in time: a member cannot be in its region by the leaf's step.

For a planar double integrator (state ``[p, v]``, exact zero-order hold, per-axis
``|v_i| <= v_max_i``, ``|a_i| <= a_max_i``) :func:`hub.assignment.earliest_arrival`
bounds from below the time ``T_l`` agent ``l`` needs from its state at the current
step ``s`` to enter the bounding box of its region (entering the region enters that
box; obstacles only add time).  A positive leaf of a joint proposition at step ``k``
asks every member to be in its region at ``k dt``, so it cannot hold when
``(k - s) dt < max_l T_l``; a segment leaf from ``k`` needs step ``k`` too.  The hub
blocks those leaves before choosing a critical one, so no agent spends a round (and,
in realtime, a step) to find it out, and an assignment none of whose steps is in
reach fails without asking anyone.
"""
from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from hub.assignment import earliest_arrival
from hub.groupprops import GroupView
from spec.dynamics import Dynamics, double_integrator
from spec.geometry import Polytope
from spec.semantics import Leaf

#: slack on the bound (s): round-off must never block a leaf a plan can meet
SLACK_S = 1e-6


def reach_limits(dynamics: Dynamics) -> tuple[np.ndarray, np.ndarray] | None:
    """``(v_max, a_max)`` per axis when ``dynamics`` is the double integrator this bound holds for, else None."""
    ny = dynamics.C.shape[0]
    if dynamics.A.shape != (2 * ny, 2 * ny) or dynamics.B.shape != (2 * ny, ny):
        return None
    A, B = double_integrator(dynamics.dt, ny)
    if not (np.allclose(dynamics.A, A) and np.allclose(dynamics.B, B) and np.allclose(dynamics.C[:, :ny], np.eye(ny))
            and not dynamics.C[:, ny:].any()):
        return None
    v_max = np.minimum(-dynamics.x_min[ny:], dynamics.x_max[ny:])
    a_max = np.minimum(-dynamics.u_min, dynamics.u_max)
    return (v_max, a_max) if np.all(v_max > 0) and np.all(a_max > 0) else None


def first_reachable_step(state: np.ndarray, region: Polytope, step: int, dt: float,
                         limits: tuple[np.ndarray, np.ndarray]) -> int:
    """The first step ``k > step`` at which an agent in ``state`` at ``step`` may be in ``region``
    (``ceil(T / dt)`` steps on, ``T`` the arrival bound; at least one: the current step is decided)."""
    ny = len(limits[0])
    if ny != 2 or region.dim != 2:  # bounding boxes of planar regions only
        return step + 1
    corners = region.vertices()
    bound = earliest_arrival(state[:ny], state[ny:], corners.min(axis=0), corners.max(axis=0), *limits)
    return step + max(1, math.ceil(bound / dt - SLACK_S / dt))


def out_of_reach(view: GroupView, states: Mapping[str, np.ndarray], regions: Mapping[str, Polytope], step: int,
                 horizon: int, dt: float, limits: tuple[np.ndarray, np.ndarray] | None) -> set[Leaf]:
    """The positive leaves of ``view`` (samples and segments) at steps ``step+1 ..`` before every member of
    their joint proposition can be in its region, from the members' ``states`` at ``step``; none without
    ``limits`` (:func:`reach_limits`) or a member's state."""
    if limits is None:
        return set()
    found: set[Leaf] = set()
    for name, joint in view.joints.items():
        if any(agent not in states or region not in regions for agent, region in joint.members):
            continue
        first = max(first_reachable_step(states[agent], regions[region], step, dt, limits)
                    for agent, region in joint.members)
        for k in range(step + 1, min(first, horizon + 1)):
            found.update((Leaf(k, name, False, name), Leaf(k, name, False, name, True)))
    return found


def out_of_reach_text(view: GroupView, leaves: set[Leaf], agents: tuple[str, ...]) -> str:
    """``"steps 13 to 22 out of reach of agents 1, 6, 2 together (...)"`` for the record and console."""
    steps = sorted({leaf.step for leaf in leaves})
    who = sorted({a for leaf in leaves for a in view.joints[leaf.prop].agents}, key=agents.index)
    span = f"step {steps[0]}" if len(steps) == 1 else f"steps {steps[0]} to {steps[-1]}"
    return (f"{span} out of reach of " + (f"agents {', '.join(who)} together" if len(who) > 1 else f"agent {who[0]}")
            + " (from where they are, at full speed and acceleration)")
