"""Inter-agent collisions (dissertation §6.6).

Agents ``l`` and ``j`` collide at step ``k`` when ``||y^l_k - y^j_k|| < r_s``.
For every such pair the agent with the lower priority (lower local robustness)
yields at each close step ``k``: it must leave the square of side ``2 r_s``
centred on the other agent's predicted position at ``k`` (outside that square
``||.||_inf >= r_s``, so ``||.||_2 >= r_s``). The hub first commits the yielder
to one face of the square for the pair's whole run of close steps
(:func:`keep_side`: linear rows, the side it is nearest to leaving through),
and only if that fails sends the square itself (:func:`avoidance`: face
binaries). The loop repeats until no pair is closer than ``r_s``.

Continuous time (DESIGN.md §7): the relative motion of two robots over a step
is again a Bezier curve (or segment) whose control points are the differences
of theirs; the pair is apart over the step when those all lie on the outer side
of one face of the square, so a conflict is a *segment* k without such a face
(:func:`segment_conflicts`), and the yielder's constraint holds at every control
point of its own curve, the square following the other's control points.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from spec.geometry import Polytope
from spec.messages import HubConstraint
from spec.semantics.dense import curve_samples


@dataclass(frozen=True)
class Conflict:
    """Agents ``first`` and ``second`` (in agent order) come ``distance`` apart at ``step``, below the radius."""

    first: str
    second: str
    step: int
    distance: float
    segment: bool = False  # over the motion from ``step`` to ``step + 1``


def pairwise_distances(outputs: Mapping[str, np.ndarray], agents: Sequence[str]) -> np.ndarray:
    """``D[l, j, k] = ||y^l_k - y^j_k||`` for the given agent order (``+inf`` on the diagonal)."""
    stacked = np.stack([np.asarray(outputs[a], dtype=float) for a in agents])  # (L, N, ny)
    gaps = np.linalg.norm(stacked[:, None, :, :] - stacked[None, :, :, :], axis=3)
    idx = np.arange(len(agents))
    gaps[idx, idx, :] = np.inf
    return gaps


def find_conflicts(outputs: Mapping[str, np.ndarray], agents: Sequence[str], radius: float,
                   first_step: int, last_step: int) -> list[Conflict]:
    """Every (pair, step) closer than ``radius`` with ``first_step <= step <= last_step``, pair by pair."""
    if len(agents) < 2 or radius <= 0 or first_step > last_step:
        return []
    gaps = pairwise_distances(outputs, agents)[:, :, first_step:last_step + 1]
    upper = np.triu(np.ones((len(agents), len(agents)), dtype=bool), 1)[:, :, None]
    close = np.argwhere((gaps < radius) & upper)
    return [Conflict(agents[l], agents[j], first_step + int(k), float(gaps[l, j, k])) for l, j, k in close]


def segment_conflicts(hulls: Mapping[str, np.ndarray], agents: Sequence[str], radius: float,
                      first_step: int, last_step: int) -> list[Conflict]:
    """Every (pair, segment k) with ``first_step <= k <= last_step`` whose relative control points are not
    all on the outer side of one face of the square ``[-r, r]^n``; ``distance`` is the least centre
    distance over the segment's dense samples. ``hulls[a]`` are agent a's control points ``(H, m, n)``."""
    last_step = min(last_step, len(next(iter(hulls.values()))) - 1) if hulls else last_step
    if len(agents) < 2 or radius <= 0 or first_step > last_step:
        return []
    stacked = np.stack([np.asarray(hulls[a], dtype=float)[first_step:last_step + 1] for a in agents])
    rel = stacked[:, None] - stacked[None, :]  # (L, L, K, m, n)
    clearance = np.maximum(rel.min(axis=3), (-rel).min(axis=3)).max(axis=3)  # best face, all points
    upper = np.triu(np.ones((len(agents), len(agents)), dtype=bool), 1)[:, :, None]
    out = []
    for l, j, k in np.argwhere((clearance < radius) & upper):
        dense = curve_samples(rel[l, j, k][None], 10)
        out.append(Conflict(agents[l], agents[j], first_step + int(k), float(np.linalg.norm(dense, axis=1).min()),
                            segment=True))
    return out


def straight_hull(path: np.ndarray, points: int) -> np.ndarray:
    """Control points ``(H, points, n)`` of straight motion along ``path`` (H+1, n): each step's
    segment ``[p_k, p_{k+1}]``, as ``points`` evenly spaced points (a Bezier curve with evenly spaced
    control points on a line moves along that line), so it mixes with the plans' hulls."""
    path = np.asarray(path, dtype=float)
    s = np.linspace(0.0, 1.0, points)[None, :, None]
    return (1 - s) * path[:-1, None, :] + s * path[1:, None, :]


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


def _moving(poly: Polytope, rows: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Offset shifts (points, faces) of the rows ``rows`` of ``poly`` that follow ``points - points[0]``."""
    shifts = np.zeros((len(points), len(poly.b)))
    shifts[:, rows] = (points - points[0]) @ poly.A[rows].T
    return shifts


def _when(step: int, dt: float, segment: bool) -> str:
    return f"from {step * dt:.1f} s to {(step + 1) * dt:.1f} s" if segment else f"at {step * dt:.1f} s"


def avoidance(agent: str, other: str, step: int, other_position: np.ndarray, radius: float, dt: float,
              tag: str) -> HubConstraint:
    """``agent`` stays out of the ``2 r_s`` square around ``other``'s predicted position at ``step``;
    ``other_position`` (m, n): ``other``'s control points over the step (a segment constraint)."""
    at = np.asarray(other_position, dtype=float)
    segment = at.ndim == 2
    centre = at[0] if segment else at
    square = Polytope.box(centre - radius, centre + radius)
    return HubConstraint(
        kind="avoid",
        step=step,
        polytope=square,
        tag=tag,
        label=f"keep {radius:g} m from agent {other} {_when(step, dt, segment)} (collision)",
        segment=segment,
        shifts=_moving(square, np.arange(len(square.b)), at) if segment else None,
    )


_SIDES = {(0, 1.0): "right of", (0, -1.0): "left of", (1, 1.0): "above", (1, -1.0): "below"}


def side_faces(own: np.ndarray, other: np.ndarray) -> list[tuple[int, float]]:
    """The square's faces ``(axis, sign)`` from the nearest exit for ``own`` to the farthest.

    Face ``(i, s)`` keeps ``s (y_i - c_i) >= r_s``; its margin ``s (own_i - c_i)`` is largest for
    the face ``own`` is closest to leaving through.
    """
    d = np.asarray(own, dtype=float) - np.asarray(other, dtype=float)
    faces = [(axis, sign) for axis in range(len(d)) for sign in (1.0, -1.0)]
    return sorted(faces, key=lambda f: (-f[1] * d[f[0]], f))


def keep_side(agent: str, other: str, step: int, other_position: np.ndarray, face: tuple[int, float],
              radius: float, workspace: Polytope, dt: float, tag: str) -> HubConstraint:
    """``agent`` is on one side of ``other``'s square at ``step``: one face of the square, committed.

    A ``reach`` constraint for ``workspace ∩ {s (y_i - c_i) >= r_s}``: linear rows, no
    binaries -- the square's disjunction decided in advance. Raises GeometryError when
    that side leaves no room in the workspace. ``other_position`` (m, n): ``other``'s
    control points over the step (a segment constraint; the side row follows them).
    """
    axis, sign = face
    at = np.asarray(other_position, dtype=float)
    segment = at.ndim == 2
    centre = at[0] if segment else at
    row = np.zeros(workspace.dim)
    row[axis] = -sign
    side = Polytope(np.vstack([workspace.A, row]), np.append(workspace.b, -sign * centre[axis] - radius))
    return HubConstraint(
        kind="reach",
        step=step,
        polytope=side,
        tag=tag,
        label=(f"keep {radius:g} m from agent {other} {_when(step, dt, segment)}, "
               f"{_SIDES.get(face, 'beside')} it (collision)"),
        segment=segment,
        shifts=_moving(side, np.array([len(side.b) - 1]), at) if segment else None,
    )
