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
from spec.mtl.ast import Always, And, Const, Eventually, Formula, Not, Or, Prop, Until

Trajectory = np.ndarray | Mapping[str, np.ndarray]
#: leaf values for (proposition, negated): values (N,) and the agent index (N,) that attains them (-1: none)
LeafValues = Callable[[Prop, bool], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Leaf:
    """A proposition at a time step: where a planner constraint can go."""

    step: int
    prop: str
    negated: bool
    agent: str | None = None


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


@dataclass
class _Signal:
    """Values over steps with their witnesses (step, leaf id, agent index; -1 = none)."""

    value: np.ndarray
    step: np.ndarray
    leaf: np.ndarray
    agent: np.ndarray

    def take(self, rows: np.ndarray, cols: np.ndarray | None = None) -> "_Signal":
        pick = (lambda a: a[rows]) if cols is None else (lambda a: a[rows, cols])
        return _Signal(pick(self.value), pick(self.step), pick(self.leaf), pick(self.agent))


def _stack(signals: Sequence[_Signal]) -> _Signal:
    return _Signal(*(np.stack([getattr(s, f) for s in signals]) for f in ("value", "step", "leaf", "agent")))


class _Evaluator:
    def __init__(self, n_steps: int, leaf_values: LeafValues) -> None:
        self.n = n_steps
        self.leaf_values = leaf_values
        self.leaves: list[tuple[str, bool]] = []

    def constant(self, value: float) -> _Signal:
        none = np.full(self.n, -1)
        return _Signal(np.full(self.n, value), none, none.copy(), none.copy())

    def visit(self, node: Formula) -> _Signal:
        if isinstance(node, Const):
            return self.constant(math.inf if node.value else -math.inf)
        if isinstance(node, (Prop, Not)):
            negated = isinstance(node, Not)
            prop = node.arg if negated else node
            if not isinstance(prop, Prop):
                raise ValueError("formula is not in positive normal form; call spec.mtl.pnf first")
            values, agents = self.leaf_values(prop, negated)
            self.leaves.append((prop.name, negated))
            leaf_id = np.full(self.n, len(self.leaves) - 1)
            return _Signal(np.asarray(values, dtype=float), np.arange(self.n), leaf_id, agents)
        if isinstance(node, (And, Or)):
            stacked = _stack([self.visit(a) for a in node.args])
            pick = np.argmin if isinstance(node, And) else np.argmax
            return stacked.take(pick(stacked.value, axis=0), np.arange(self.n))
        if isinstance(node, (Always, Eventually)):
            return self.window(self.visit(node.arg), node.interval.lo, node.interval.hi, isinstance(node, Always))
        if isinstance(node, Until):
            return self.until(self.visit(node.lhs), self.visit(node.rhs), node.interval.lo, node.interval.hi)
        raise TypeError(f"not an MTL node: {node!r}")

    def window(self, sig: _Signal, lo: float, hi: float, minimum: bool) -> _Signal:
        """min (G) or max (F) of ``sig`` over ``[k+lo, k+hi]`` cut at the end."""
        n = self.n
        lo = int(lo)
        width = int(min(hi, n - 1)) - lo + 1
        if width <= 0:
            return self.constant(math.inf if minimum else -math.inf)
        cols = np.arange(n)[:, None] + lo + np.arange(width)[None, :]
        valid = cols <= n - 1
        cols = np.minimum(cols, n - 1)
        identity = math.inf if minimum else -math.inf
        values = np.where(valid, sig.value[cols], identity)
        best = (np.argmin if minimum else np.argmax)(values, axis=1)
        picked_cols = cols[np.arange(n), best]
        out = sig.take(picked_cols)
        empty = ~valid[np.arange(n), best]
        if empty.any():
            out.value[empty] = identity
            out.step[empty] = out.leaf[empty] = out.agent[empty] = -1
        return out

    def until(self, lhs: _Signal, rhs: _Signal, lo: float, hi: float) -> _Signal:
        """max over k' in [k+lo, k+hi] of min(rhs(k'), min of lhs over [k, k'))."""
        n = self.n
        rows = np.arange(n)
        prefix = self.constant(math.inf)  # min of lhs over [k, k+j) for the current j
        best = self.constant(-math.inf)
        last = min(hi, n - 1)
        for j in range(0, int(last) + 1):
            target = rows + j
            inside = target <= n - 1
            if j >= lo:
                at = np.minimum(target, n - 1)
                cand = rhs.take(at)
                lhs_smaller = prefix.value < cand.value
                cand = _merge(lhs_smaller, prefix, cand)
                cand.value[~inside] = -math.inf
                better = cand.value > best.value
                best = _merge(better, cand, best)
            prev = np.minimum(target, n - 1)
            step_in = lhs.take(prev)
            smaller = (step_in.value < prefix.value) & inside
            prefix = _merge(smaller, step_in, prefix)
        return best


def _merge(mask: np.ndarray, a: _Signal, b: _Signal) -> _Signal:
    """Element-wise ``a if mask else b``."""
    return _Signal(*(np.where(mask, getattr(a, f), getattr(b, f)) for f in ("value", "step", "leaf", "agent")))


def _region_distance(regions: Mapping[str, Polytope], name: str, points: np.ndarray) -> np.ndarray:
    region = regions.get(name)
    if region is None:
        return np.full(len(points), -math.inf)
    return region.signed_distance(points)


def trajectory_leaves(
    traj: Trajectory, regions: Mapping[str, Polytope], margin: float = 0.0
) -> tuple[int, LeafValues, list[str]]:
    """Leaf values ``±Dist - margin`` for one trajectory (N, n) or a group {agent: (N, n)}.

    In a group, ``p@a`` reads agent ``a``; a bare ``p`` is ``max_a Dist(y^a, O(p))``
    ("some agent is in p") and its witness is the arg-max agent.
    Returns the number of steps, the leaf function and the agent order.
    """
    cache: dict[tuple[str, str | None], tuple[np.ndarray, np.ndarray]] = {}
    if isinstance(traj, Mapping):
        agents = list(traj)
        arrays = {a: np.atleast_2d(np.asarray(traj[a], dtype=float)) for a in agents}
        lengths = {len(v) for v in arrays.values()}
        if len(lengths) != 1:
            raise ValueError(f"group trajectories differ in length: {sorted(lengths)}")
        n = lengths.pop()

        def distance(prop: Prop) -> tuple[np.ndarray, np.ndarray]:
            if prop.agent is not None:
                if prop.agent not in arrays:
                    raise UnknownNameError("agent", prop.agent, agents, "group trajectories")
                return _region_distance(regions, prop.name, arrays[prop.agent]), np.full(n, agents.index(prop.agent))
            every = np.stack([_region_distance(regions, prop.name, arrays[a]) for a in agents])
            who = np.argmax(every, axis=0)
            return every[who, np.arange(n)], who
    else:
        agents = []
        points = np.atleast_2d(np.asarray(traj, dtype=float))
        n = len(points)

        def distance(prop: Prop) -> tuple[np.ndarray, np.ndarray]:
            return _region_distance(regions, prop.name, points), np.full(n, -1)

    def leaf_values(prop: Prop, negated: bool) -> tuple[np.ndarray, np.ndarray]:
        key = (prop.name, prop.agent)
        if key not in cache:
            cache[key] = distance(prop)
        dist, who = cache[key]
        return (-dist if negated else dist) - margin, who

    return n, leaf_values, agents


def evaluate(formula: Formula, n: int, leaf_values: LeafValues, agents: Sequence[str] = ()) -> Critical:
    """The root value at k = 0 and its critical leaf, for any leaf values (robustness, valuation, ...)."""
    evaluator = _Evaluator(n, leaf_values)
    sig = evaluator.visit(formula)
    if sig.step[0] < 0:
        return Critical(float(sig.value[0]), None)
    name, negated = evaluator.leaves[sig.leaf[0]]
    agent = agents[sig.agent[0]] if sig.agent[0] >= 0 else None
    return Critical(float(sig.value[0]), Leaf(int(sig.step[0]), name, negated, agent))


def robustness_signal(formula: Formula, traj: Trajectory, regions: Mapping[str, Polytope], margin: float = 0.0) -> np.ndarray:
    """``[[formula]](k) - margin`` for every step k."""
    n, leaves, agents = trajectory_leaves(traj, regions, margin)
    return _Evaluator(n, leaves).visit(formula).value


def critical(formula: Formula, traj: Trajectory, regions: Mapping[str, Polytope], margin: float = 0.0) -> Critical:
    """Robustness at k = 0 (minus ``margin``) and the critical pair that attains it."""
    n, leaves, agents = trajectory_leaves(traj, regions, margin)
    return evaluate(formula, n, leaves, agents)


def robustness(formula: Formula, traj: Trajectory, regions: Mapping[str, Polytope], margin: float = 0.0) -> float:
    """``[[formula]](0) - margin``; the trajectory satisfies the formula iff ``robustness >= 0``."""
    return critical(formula, traj, regions, margin).value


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

    def leaf_values(prop: Prop, negated: bool) -> tuple[np.ndarray, np.ndarray]:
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
    marks = np.array(sorted(set(int(s) for s in constrained_steps)), dtype=int)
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
    margin: float = 0.0,
) -> Critical:
    """Valuation with memory (Def. 4.5, eq. 4.7) and its critical leaf.

    Same recursion as robustness, but leaf ``(k, p)`` is worth
    ``(±Dist(y_k, O(p)) - margin) / R(k)``, or ``±inf`` (its sign) when the leaf is
    ``blocked``: adding its constraint would complete a forbidden set (NF).
    """
    n, base, agents = trajectory_leaves(traj, regions, margin)
    gaps = step_gaps(n, constrained_steps)
    blocked_by_leaf: dict[tuple[str, bool], list[tuple[int, str | None]]] = {}
    for leaf in blocked:
        blocked_by_leaf.setdefault((leaf.prop, leaf.negated), []).append((leaf.step, leaf.agent))

    def leaf_values(prop: Prop, negated: bool) -> tuple[np.ndarray, np.ndarray]:
        values, who = base(prop, negated)
        scaled = values / gaps
        for step, agent in blocked_by_leaf.get((prop.name, negated), ()):
            if 0 <= step < n and (agent is None or agent == prop.agent or (who[step] >= 0 and agents[who[step]] == agent)):
                scaled[step] = math.inf if values[step] > 0 else -math.inf
        return scaled, who

    return evaluate(formula, n, leaf_values, agents)
