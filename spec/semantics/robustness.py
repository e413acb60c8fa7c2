"""Discrete-time robust semantics of MTL, with the critical pair (DESIGN.md §1).

For a trajectory ``y_0 .. y_{N-1}`` and a PNF formula with intervals in steps::

    [[p]](k)       = Dist(y_k, O(p))            (depth inside, minus distance outside)
    [[!p]](k)      = -[[p]](k)
    [[a & b]](k)   = min([[a]](k), [[b]](k))    [[a | b]](k) = max(...)
    [[G_I a]](k)   = min_{k' in k+I} [[a]](k')   [[F_I a]](k) = max_{k' in k+I} [[a]](k')
    [[a U_I b]](k) = max_{k' in k+I} min([[b]](k'), min_{k <= k'' < k'} [[a]](k''))

Windows are cut at the end of the trajectory; an empty window gives the
operator's identity (``+inf`` for G, ``-inf`` for F and U). A region that does
not exist (yet) is the empty set: ``[[p]] = -inf``.

Every value carries its witness: the leaf (step, proposition, agent) whose
value the min/max chain passed up. At ``k = 0`` that is the critical pair of
Prop. 4.3. Ties go to the earliest step, then the leftmost sub-formula.

Continuous time (DESIGN.md §7): given ``hull``, the control points of every
step's curve (``spec.semantics.dense.control_points``), every leaf also gets a
segment value -- reach: ``min`` over the control points of ``Dist``; avoid:
``max`` over the faces of ``min`` over the control points of ``a_i P - b_i`` --
and :mod:`spec.semantics.engine` combines both into a lower bound of the
robustness of the whole motion. The critical leaf may then be a segment leaf.

Leaf values are pluggable (:class:`LeafValues`), so the same recursion gives
robustness (single agent or group) and the valuation with memory.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from spec.errors import UnknownNameError
from spec.geometry import Polytope
from spec.mtl.ast import Formula, Prop
from spec.semantics.engine import Leaf, Semantics, critical_leaf

Trajectory = np.ndarray | Mapping[str, np.ndarray]
#: leaf values for (proposition, negated[, segment]): values (N,) (segments: (N-1,)) and the agent index
#: that attains them (-1: none)
LeafValues = Callable[..., tuple[np.ndarray, np.ndarray]]
#: control points of every step's curve: (N-1, m, n), or one such array per agent
Hull = np.ndarray | Mapping[str, np.ndarray]


@dataclass(frozen=True)
class Critical:
    """The root value and the leaf that attains it (``leaf`` is None when a constant decides)."""

    value: float
    leaf: Leaf | None

    @property
    def step(self) -> int | None:
        return None if self.leaf is None else self.leaf.step

    @property
    def prop(self) -> str | None:
        return None if self.leaf is None else self.leaf.prop

    @property
    def negated(self) -> bool | None:
        return None if self.leaf is None else self.leaf.negated

    @property
    def agent(self) -> str | None:
        return None if self.leaf is None else self.leaf.agent


def _region_distance(regions: Mapping[str, Polytope], name: str, points: np.ndarray) -> np.ndarray:
    region = regions.get(name)
    if region is None:
        return np.full(len(points), -math.inf)
    return np.asarray(region.signed_distance(points))


def _hull_values(regions: Mapping[str, Polytope], name: str, hull: np.ndarray, negated: bool) -> np.ndarray:
    """Per segment, a lower bound of ``Dist`` (reach) or ``-Dist`` (avoid) over the hull of its control points."""
    region = regions.get(name)
    segments, m = hull.shape[0], hull.shape[1]
    if region is None:
        return np.full(segments, math.inf if negated else -math.inf)
    if not negated:  # Dist is concave on a convex set: its minimum over the hull is at a control point
        if segments == 0:
            return np.zeros(0)
        return np.asarray(region.signed_distance(hull.reshape(segments * m, -1))).reshape(segments, m).min(axis=1)
    faces = hull @ region.A.T - region.b  # (segments, m, f): -Dist >= max_i (a_i y - b_i) on the whole hull
    return faces.min(axis=1).max(axis=1)


def trajectory_leaves(
    traj: Trajectory, regions: Mapping[str, Polytope], margin: float | np.ndarray = 0.0, hull: Hull | None = None
) -> tuple[int, LeafValues, list[str]]:
    """Leaf values ``±Dist - margin`` for one trajectory (N, n) or a group {agent: (N, n)}.

    In a group, ``p@a`` reads agent ``a``; a bare ``p`` is ``max_a Dist(y^a, O(p))``
    ("some agent is in p") and its witness is the arg-max agent.
    ``leaf_values(prop, negated, segment=True)`` gives the segment values of
    ``hull`` (required then) minus ``margin``. ``margin`` may be one number per sample.
    Returns the number of steps, the leaf function and the agent order.
    """
    cache: dict[tuple[str, str | None, bool, bool], tuple[np.ndarray, np.ndarray]] = {}
    margin = np.asarray(margin, dtype=float)
    if isinstance(traj, Mapping):
        agents = list(traj)
        arrays = {a: np.atleast_2d(np.asarray(traj[a], dtype=float)) for a in agents}
        lengths = {len(v) for v in arrays.values()}
        if len(lengths) != 1:
            raise ValueError(f"group trajectories differ in length: {sorted(lengths)}")
        n = lengths.pop()

        def one(agent: str, name: str, negated: bool, segment: bool) -> np.ndarray:
            if segment:
                assert isinstance(hull, Mapping), "a group's hull is one per agent"
                return _hull_values(regions, name, np.asarray(hull[agent], dtype=float), negated)
            dist = _region_distance(regions, name, arrays[agent])
            return -dist if negated else dist

        def value(prop: Prop, negated: bool, segment: bool) -> tuple[np.ndarray, np.ndarray]:
            if prop.agent is not None:
                if prop.agent not in arrays:
                    raise UnknownNameError("agent", prop.agent, agents, "group trajectories")
                values = one(prop.agent, prop.name, negated, segment)
                return values, np.full(len(values), agents.index(prop.agent))
            every = np.stack([one(a, prop.name, negated, segment) for a in agents])
            who = (np.argmin if negated else np.argmax)(every, axis=0)
            return every[who, np.arange(every.shape[1])], who
    else:
        agents = []
        points = np.atleast_2d(np.asarray(traj, dtype=float))
        n = len(points)

        def value(prop: Prop, negated: bool, segment: bool) -> tuple[np.ndarray, np.ndarray]:
            if segment:
                values = _hull_values(regions, prop.name, np.asarray(hull, dtype=float), negated)
            else:
                dist = _region_distance(regions, prop.name, points)
                values = -dist if negated else dist
            return values, np.full(len(values), -1)

    def leaf_values(prop: Prop, negated: bool, segment: bool = False) -> tuple[np.ndarray, np.ndarray]:
        key = (prop.name, prop.agent, negated, segment)
        if key not in cache:
            if segment and hull is None:
                raise ValueError("segment values need the control points (hull)")
            values, who = value(prop, negated, segment)
            cut = margin if margin.ndim == 0 else margin[: len(values)]
            cache[key] = (values - cut, who)
        return cache[key]

    return n, leaf_values, agents


def evaluate(formula: Formula, n: int, leaf_values: LeafValues, agents: Sequence[str] = (),
             continuous: bool = False, grid: int = 1) -> Critical:
    """The root value at k = 0 and its critical leaf, for any leaf values (robustness, valuation, ...).

    ``continuous``: ``leaf_values(prop, negated, True)`` gives segment values too
    (DESIGN.md §7); ``grid``: samples per control step of a dense trajectory
    (the reach-avoid closing rule of :mod:`spec.semantics.engine`).
    """
    def leaves(prop: Prop, negated: bool):
        v = leaf_values(prop, negated)[0]
        return (v, leaf_values(prop, negated, True)[0]) if continuous else v

    value, leaf = critical_leaf(formula, n, leaves, continuous, grid)
    if leaf is None:
        return Critical(value, None)
    if leaf.agent is None and agents:
        who = leaf_values(Prop(leaf.prop, None), leaf.negated, leaf.segment)[1]
        if who[leaf.step] >= 0:
            leaf = Leaf(leaf.step, leaf.prop, leaf.negated, agents[who[leaf.step]], leaf.segment)
    return Critical(value, leaf)


def robustness_signal(formula: Formula, traj: Trajectory, regions: Mapping[str, Polytope], margin: float = 0.0,
                      hull: Hull | None = None) -> np.ndarray:
    """``[[formula]](k) - margin`` for every step k (with ``hull``: the continuous lower bound)."""
    n, base, _ = trajectory_leaves(traj, regions, margin, hull)
    continuous = hull is not None
    leaves = ((lambda p, neg: (base(p, neg)[0], base(p, neg, True)[0])) if continuous
              else (lambda p, neg: base(p, neg)[0]))
    return Semantics(n, leaves, continuous)(formula)[0]


def critical(formula: Formula, traj: Trajectory, regions: Mapping[str, Polytope], margin: float | np.ndarray = 0.0,
             hull: Hull | None = None, grid: int = 1) -> Critical:
    """Robustness at k = 0 (minus ``margin``) and the critical pair that attains it.

    ``hull``: the control points of every step's curve (continuous semantics);
    ``grid``: ``traj`` is a dense trajectory with that many samples per control step.
    """
    n, leaves, agents = trajectory_leaves(traj, regions, margin, hull)
    return evaluate(formula, n, leaves, agents, hull is not None, grid)


def robustness(formula: Formula, traj: Trajectory, regions: Mapping[str, Polytope], margin: float | np.ndarray = 0.0,
               hull: Hull | None = None, grid: int = 1) -> float:
    """``[[formula]](0) - margin``; the trajectory satisfies the formula iff ``robustness >= 0``
    (the value of :func:`critical`, without looking for the leaf)."""
    n, base, _ = trajectory_leaves(traj, regions, margin, hull)
    continuous = hull is not None
    leaves = ((lambda p, neg: (base(p, neg)[0], base(p, neg, True)[0])) if continuous
              else (lambda p, neg: base(p, neg)[0]))
    return float(Semantics(n, leaves, continuous, grid)(formula)[0][0])


RegionHistory = Sequence[tuple[int, Mapping[str, Polytope]]]


def critical_over_time(
    formula: Formula, traj: Trajectory, history: RegionHistory, margin: float = 0.0
) -> Critical:
    """Like :func:`critical`, with propositions that change while the robots move.

    ``history`` lists ``(first step, regions)`` in step order; leaf ``(k, p)`` reads
    ``Dist(y_k, O_k(p))`` with ``O_k`` the regions of the last entry at or before k
    (a region that does not exist at k is the empty set).
    """
    if not history:
        raise ValueError("a region history needs at least one entry")
    n, _, agents = trajectory_leaves(traj, history[0][1], margin)
    segments = []
    for j, (start, regions) in enumerate(history):
        end = history[j + 1][0] if j + 1 < len(history) else n
        if start < n and end > start:
            segments.append((start, min(end, n), trajectory_leaves(traj, regions, margin)[1]))

    def leaf_values(prop: Prop, negated: bool, segment: bool = False) -> tuple[np.ndarray, np.ndarray]:
        values, who = np.full(n, -math.inf if not negated else math.inf), np.full(n, -1)
        for start, end, leaves in segments:
            v, w = leaves(prop, negated)
            values[start:end], who[start:end] = v[start:end], w[start:end]
        return values, who

    return evaluate(formula, n, leaf_values, agents)


def step_gaps(n_steps: int, constrained_steps: Collection[int], epsilon: float = 1e-3) -> np.ndarray:
    """``R(k) = k+ - k-`` (Def. 4.5): gap between the constrained steps around k.

    ``k+`` is the first constrained step >= k and ``k-`` the last <= k, each k
    itself when there is none; a zero gap becomes ``epsilon``.
    """
    ks = np.arange(n_steps)
    marks = np.array(sorted({int(s) for s in constrained_steps}), dtype=int)
    if marks.size == 0:
        return np.full(n_steps, epsilon)
    after = np.searchsorted(marks, ks, side="left")
    before = np.searchsorted(marks, ks, side="right") - 1
    k_plus = np.where(after < marks.size, marks[np.minimum(after, marks.size - 1)], ks)
    k_minus = np.where(before >= 0, marks[np.maximum(before, 0)], ks)
    gaps = (k_plus - k_minus).astype(float)
    gaps[gaps == 0] = epsilon
    return gaps


def valuation(
    formula: Formula,
    traj: Trajectory,
    regions: Mapping[str, Polytope],
    constrained_steps: Collection[int] = (),
    blocked: Collection[Leaf] = frozenset(),
    margin: float | np.ndarray = 0.0,
    hull: Hull | None = None,
) -> Critical:
    """Valuation with memory (Def. 4.5, eq. 4.7) and its critical leaf.

    Same recursion as robustness, but leaf ``(k, p)`` is worth
    ``(±Dist(y_k, O(p)) - margin) / R(k)``, or ``±inf`` (its sign) when the leaf is
    ``blocked``: adding its constraint would complete a forbidden set (NF).
    A segment leaf (with ``hull``) is scaled by the gap of its first step.
    """
    n, base, agents = trajectory_leaves(traj, regions, margin, hull)
    gaps = step_gaps(n, constrained_steps)
    blocked_by_leaf: dict[tuple[str, bool, bool], list[tuple[int, str | None]]] = {}
    for leaf in blocked:
        blocked_by_leaf.setdefault((leaf.prop, leaf.negated, leaf.segment), []).append((leaf.step, leaf.agent))

    def leaf_values(prop: Prop, negated: bool, segment: bool = False) -> tuple[np.ndarray, np.ndarray]:
        values, who = base(prop, negated, segment)
        scaled = values / gaps[: len(values)]
        for step, agent in blocked_by_leaf.get((prop.name, negated, segment), ()):
            if 0 <= step < len(values) and (agent is None or agent == prop.agent
                                            or (who[step] >= 0 and agents[who[step]] == agent)):
                scaled[step] = math.inf if values[step] > 0 else -math.inf
        return scaled, who

    return evaluate(formula, n, leaf_values, agents, hull is not None)
