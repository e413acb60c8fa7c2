"""The hub's collision constraints (dissertation §6.6, DESIGN.md §7) and the choice of a face per step.

A separation face for agent ``l`` against agent ``j`` at step ``k`` is the
half-plane ``n_k . (q^l - c^j) >= s`` on every control point of the step
(:func:`keep_face`: linear rows, no binaries); a square is the unsafe box of
half-width ``r`` about ``j``'s position (:func:`avoidance`: face binaries).

Which ``n_k``: over a run of close steps ``k = k0..k1`` the relative motion
``r_k = q^l_k - q^j_k`` (its control points) turns as the robots pass each
other, so one face for the whole run asks the plan to move far at some steps
(a column neighbour told to get 0.7 m to its right within one step, from the
start). :func:`face_directions` picks one of ``D`` unit directions per step by
dynamic programming, minimising

    sum_k need_k(n_k) + sum_k s (1 - n_{k-1} . n_k),
    need_k(n) = max(0, s - min_points n . r_k)

(``need``: how far the relative motion must move along ``n`` for the face to
hold; the second term charges a turn of the face by the chord the relative
position must travel, so faces follow the pass instead of flipping sides),
over the directions that leave room (the reach sets the agent holds at the
step -- the hub's and the faces of this round's earlier rules -- and the
workspace, intersected and shrunk by rho, still reach ``s`` beyond the line).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from spec.errors import GeometryError
from spec.geometry import Polytope
from spec.messages import HubConstraint

#: face directions tried in the plane (every 15 degrees)
PLANE_DIRECTIONS = 24


def candidate_directions(dim: int) -> np.ndarray:
    """Unit directions ``(D, dim)``: ``PLANE_DIRECTIONS`` evenly spaced ones in 2-D, else the axes both ways."""
    if dim == 2:
        angles = np.arange(PLANE_DIRECTIONS) * (2 * math.pi / PLANE_DIRECTIONS)
        return np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return np.concatenate([np.eye(dim), -np.eye(dim)])


def support(poly: Polytope, directions: np.ndarray) -> np.ndarray:
    """``max n . y`` over a 2-D ``poly`` for each direction ``(D, 2)`` -> ``(D,)``."""
    return (poly.vertices() @ directions.T).max(axis=0)


def face_directions(relative: Sequence[np.ndarray], allowed: np.ndarray, separation: float,
                    directions: np.ndarray) -> list[int | None]:
    """Per step of a run, the index of its face direction (None where no direction is allowed).

    ``relative[k]`` ``(m, n)``: the relative control points at the run's k-th step; ``allowed (K, D)``:
    the directions that leave room at that step. Minimises the module docstring's cost (Viterbi);
    a step without any allowed direction splits the run.
    """
    scores = np.stack([(np.atleast_2d(r) @ directions.T).min(axis=0) for r in relative])  # (K, D)
    need = np.where(allowed, np.maximum(separation - scores, 0.0), math.inf)
    turn = separation * (1.0 - directions @ directions.T)  # (D, D)
    chosen: list[int | None] = [None] * len(relative)
    k = 0
    while k < len(relative):
        if not allowed[k].any():
            k += 1
            continue
        start, total, back = k, need[k].copy(), []
        while k + 1 < len(relative) and allowed[k + 1].any():
            k += 1
            via = total[:, None] + turn  # (from, to)
            best = via.argmin(axis=0)
            back.append(best)
            total = via[best, np.arange(len(directions))] + need[k]
        d = int(total.argmin())
        chosen[k] = d
        for step, best in zip(range(k, start, -1), reversed(back)):
            d = int(best[d])
            chosen[step - 1] = d
        k += 1
    return chosen


def room(held: Sequence[Sequence[Polytope]], lines: Sequence[np.ndarray], gap: float, rho: float,
         directions: np.ndarray) -> np.ndarray:
    """``(K, D)``: at each step, whether the 2-D reach sets in ``held[k]`` together (their intersection, shrunk
    by ``rho``: the robot holds them all at once) have a point ``gap`` beyond the line through ``lines[k]``
    (its points) along each direction."""
    out = np.ones((len(lines), len(directions)), dtype=bool)
    for k, (polys, line) in enumerate(zip(held, lines)):
        planar = [p for p in polys if p.dim == 2]
        if not planar:
            continue
        beyond = (np.atleast_2d(line) @ directions.T).max(axis=0) + gap
        try:
            together = planar[0] if len(planar) == 1 else Polytope(np.vstack([p.A for p in planar]),
                                                                   np.concatenate([p.b for p in planar]))
            out[k] = support(together.shrink(rho), directions) >= beyond
        except GeometryError:  # empty together, or shrunk away: no room at all
            out[k] = False
    return out


def moving(poly: Polytope, rows: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Offset shifts (points, faces) of the rows ``rows`` of ``poly`` that follow ``points - points[0]``."""
    shifts = np.zeros((len(points), len(poly.b)))
    shifts[:, rows] = (points - points[0]) @ poly.A[rows].T
    return shifts


def when(step: int, dt: float, segment: bool) -> str:
    return f"from {step * dt:.1f} s to {(step + 1) * dt:.1f} s" if segment else f"at {step * dt:.1f} s"


def avoidance(agent: str, other: str, step: int, other_position: np.ndarray, radius: float, dt: float,
              tag: str, keep: float | None = None) -> HubConstraint:
    """``agent`` stays out of the ``2 radius`` square around ``other``'s predicted position at ``step``
    (the planner bloats it by its rho: ``keep``, the distance the label names, is ``radius + rho``);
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
        label=f"keep {radius if keep is None else keep:.3g} m from agent {other} {when(step, dt, segment)} "
              "(collision)",
        segment=segment,
        shifts=moving(square, np.arange(len(square.b)), at) if segment else None,
    )


def keep_face(agent: str, other: str, step: int, other_position: np.ndarray, normal: np.ndarray,
              separation: float, rho: float, workspace: Polytope, dt: float, tag: str,
              midline: bool = False) -> HubConstraint:
    """``agent`` keeps ``n . (y - c) >= separation`` from ``other``'s position ``c`` at ``step``: a separation
    face (DESIGN.md §7), linear rows, no binaries; ``other_position`` (m, n): ``other``'s control points over
    the step (a segment constraint: the row follows them, so it holds on the difference of the curves).
    ``midline``: ``c`` are the midpoints between the two robots' points (both keep their half).

    A ``reach`` constraint for ``workspace ∩ {n . y >= n . c + separation - rho}``: the planner shrinks a
    reach set by its rho, so the face holds at ``separation`` and the robot stays rho inside the workspace
    (its body clear of the walls). Raises GeometryError when that side leaves no room in the workspace.
    """
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    at = np.asarray(other_position, dtype=float)
    segment = at.ndim == 2
    centre = at[0] if segment else at
    side = Polytope(np.vstack([workspace.A, -n]), np.append(workspace.b, -n @ centre - separation + rho))
    angle = math.degrees(math.atan2(n[1], n[0])) if len(n) == 2 else None
    towards = f" on its {angle:.0f} degree side" if angle is not None else ""
    return HubConstraint(
        kind="reach",
        step=step,
        polytope=side,
        tag=tag,
        label=(f"keep {separation:.3g} m from the midline to agent {other} {when(step, dt, segment)}{towards} "
               "(collision)" if midline else
               f"keep {separation:.3g} m from agent {other} {when(step, dt, segment)}{towards} (collision)"),
        segment=segment,
        shifts=moving(side, np.array([len(side.b) - 1]), at) if segment else None,
    )
