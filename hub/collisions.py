"""Inter-agent collisions (dissertation §6.6).

Agents ``l`` and ``j`` collide at step ``k`` when ``||y^l_k - y^j_k|| < r_s``.
The hub resolves one pair at a time, at the pair's closest step: the agent
with the lower priority (lower local robustness) yields and gets an ``avoid``
constraint at ``k`` for the square of side ``2 r_s`` centred on the other
agent's predicted position (outside that square, ``||.||_inf >= r_s`` and so
``||.||_2 >= r_s``). The loop repeats until no pair is closer than ``r_s``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from spec.geometry import Polytope
from spec.messages import HubConstraint


@dataclass(frozen=True)
class Conflict:
    """Agents ``first`` and ``second`` (in agent order) come ``distance`` apart at ``step``, below the radius."""

    first: str
    second: str
    step: int
    distance: float


def pairwise_distances(outputs: Mapping[str, np.ndarray], agents: Sequence[str]) -> np.ndarray:
    """``D[l, j, k] = ||y^l_k - y^j_k||`` for the given agent order (``+inf`` on the diagonal)."""
    stacked = np.stack([np.asarray(outputs[a], dtype=float) for a in agents])  # (L, N, ny)
    gaps = np.linalg.norm(stacked[:, None, :, :] - stacked[None, :, :, :], axis=3)
    idx = np.arange(len(agents))
    gaps[idx, idx, :] = np.inf
    return gaps


def find_conflicts(outputs: Mapping[str, np.ndarray], agents: Sequence[str], radius: float,
                   first_step: int, last_step: int) -> list[Conflict]:
    """Every pair closer than ``radius`` at some step in ``[first_step, last_step]``, at its closest step."""
    if len(agents) < 2 or radius <= 0 or first_step > last_step:
        return []
    gaps = pairwise_distances(outputs, agents)[:, :, first_step:last_step + 1]
    closest = gaps.argmin(axis=2)
    conflicts = []
    for l in range(len(agents)):
        for j in range(l + 1, len(agents)):
            k = int(closest[l, j])
            if gaps[l, j, k] < radius:
                conflicts.append(Conflict(agents[l], agents[j], first_step + k, float(gaps[l, j, k])))
    return conflicts


def min_separation(outputs: Mapping[str, np.ndarray], agents: Sequence[str], first_step: int = 0) -> float:
    """The smallest pairwise distance over all steps from ``first_step`` (``inf`` for one agent)."""
    if len(agents) < 2:
        return math.inf
    return float(pairwise_distances(outputs, agents)[:, :, first_step:].min())


def yielder(conflict: Conflict, robustness: Mapping[str, float], order: Sequence[str]) -> tuple[str, str]:
    """``(who yields, who keeps its plan)``: lower local robustness yields; on a tie the later agent."""
    a, b = conflict.first, conflict.second
    ra, rb = robustness.get(a, math.inf), robustness.get(b, math.inf)
    if ra < rb or (ra == rb and order.index(a) > order.index(b)):
        return a, b
    return b, a


def avoidance(agent: str, other: str, step: int, other_position: np.ndarray, radius: float, dt: float,
              tag: str) -> HubConstraint:
    """``agent`` stays out of the ``2 r_s`` square around ``other``'s predicted position at ``step``."""
    centre = np.asarray(other_position, dtype=float)
    square = Polytope.box(centre - radius, centre + radius)
    return HubConstraint(
        kind="avoid",
        step=step,
        polytope=square,
        tag=tag,
        label=f"keep {radius:g} m from agent {other} at {step * dt:.1f} s (collision)",
    )
