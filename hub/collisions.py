"""Inter-agent collisions (dissertation §6.6), with the plans kept a tube-covering distance apart.

The plans keep ``separation = safety_radius + 2 delta`` between centres
(:func:`spec.tube.planned_separation`: each executed robot is within the tube
bound ``delta`` of its plan's motion, so the executed bodies keep the safety
radius). Agents ``l`` and ``j`` conflict at step ``k`` when
``||y^l_k - y^j_k|| < separation`` (sampled) or, in continuous time (DESIGN.md
§7), when the hull of their relative motion over step ``k`` -- a Bezier curve
or segment whose control points are the differences of theirs -- comes nearer
the origin than ``separation`` (:func:`segment_conflicts`; outside that, a line
separates the two motions by ``separation``).

:class:`Escalation` turns each conflicting pair's close steps into constraints,
cheapest first: separation faces ``n_k . (q_i - q_j) >= separation`` on every
control point, a direction per step (:mod:`hub.faces`: linear rows, no
binaries) for one agent, the other, then both about their midline; then the
squares (:func:`hub.faces.avoidance`, face binaries). :class:`CollisionRound` is the hub core's side of it: a pair's
new rule replaces its old one at the same steps, and a pair that cannot be kept
apart at a shared group waypoint makes the hub move that group leaf to another
step (a time shift). The loop repeats until no pair conflicts.
"""
from __future__ import annotations

import itertools
import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from hub.broadphase import close_pairs, least_distance, point_pairs
from hub.faces import avoidance, candidate_directions, face_directions, keep_face, room
from spec.errors import GeometryError
from spec.geometry import Polytope
from spec.messages import HubConstraint
from spec.semantics import Leaf
from spec.semantics.dense import curve_samples

if TYPE_CHECKING:
    from hub.core import HubConfig, HubOptions
    from spec.messages import PlanReport


@dataclass(frozen=True)
class Conflict:
    """Agents ``first`` and ``second`` (in agent order) come ``distance`` apart at ``step``, below the radius."""

    first: str
    second: str
    step: int
    distance: float
    segment: bool = False  # over the motion from ``step`` to ``step + 1``


def find_conflicts(outputs: Mapping[str, np.ndarray], agents: Sequence[str], radius: float,
                   first_step: int, last_step: int) -> list[Conflict]:
    """Every (pair, step) closer than ``radius`` with ``first_step <= step <= last_step``, in agent order
    (pairs from the broad phase, :func:`hub.broadphase.point_pairs`)."""
    if len(agents) < 2 or radius <= 0 or first_step > last_step:
        return []
    i, j, k, gaps = point_pairs(outputs, agents, radius, first_step, last_step)
    found = sorted(zip(i.tolist(), j.tolist(), k.tolist(), gaps.tolist()))
    return [Conflict(agents[a], agents[b], first_step + s, g) for a, b, s, g in found]


def hull_nearest(points: np.ndarray) -> np.ndarray:
    """The point nearest the origin of the convex hull of 2 or 3 points: ``points (..., m, n)`` -> ``(..., n)``.

    Candidates: every vertex, the clamped projection on every edge and, for a
    triangle, the projection on its plane when its barycentric coordinates are
    all >= 0; the nearest candidate is the answer (exact for m <= 3).
    """
    points = np.asarray(points, dtype=float)
    m = points.shape[-2]
    candidates = [points[..., i, :] for i in range(m)]
    for i, j in itertools.combinations(range(m), 2):
        a, edge = points[..., i, :], points[..., j, :] - points[..., i, :]
        length = np.maximum((edge * edge).sum(-1), 1e-18)
        t = np.clip(-(a * edge).sum(-1) / length, 0.0, 1.0)[..., None]
        candidates.append(a + t * edge)
    if m == 3:
        a, e1, e2 = points[..., 0, :], points[..., 1, :] - points[..., 0, :], points[..., 2, :] - points[..., 0, :]
        g11, g12, g22 = (e1 * e1).sum(-1), (e1 * e2).sum(-1), (e2 * e2).sum(-1)
        r1, r2 = -(a * e1).sum(-1), -(a * e2).sum(-1)
        det = g11 * g22 - g12 * g12
        ok = det > 1e-12 * np.maximum(g11 * g22, 1e-18)
        safe = np.where(ok, det, 1.0)
        u, v = (g22 * r1 - g12 * r2) / safe, (g11 * r2 - g12 * r1) / safe
        inside = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
        plane = a + u[..., None] * e1 + v[..., None] * e2
        candidates.append(np.where(inside[..., None], plane, points[..., 0, :]))
    stacked = np.stack(candidates)  # (c, ..., n)
    best = np.linalg.norm(stacked, axis=-1).argmin(axis=0)
    return np.take_along_axis(stacked, best[None, ..., None], axis=0)[0]


def segment_conflicts(hulls: Mapping[str, np.ndarray], agents: Sequence[str], radius: float,
                      first_step: int, last_step: int) -> list[Conflict]:
    """Every (pair, segment k) with ``first_step <= k <= last_step`` whose relative motion's hull comes
    nearer the origin than ``radius`` (so no line separates the two robots' motions by ``radius``);
    ``distance`` is the least centre distance over the segment's dense samples. ``hulls[a]`` are agent
    a's control points ``(H, m, n)``. Only the pairs whose control-point boxes come within ``radius``
    (:func:`hub.broadphase.close_pairs`) are tested exactly."""
    last_step = min(last_step, len(next(iter(hulls.values()))) - 1) if hulls else last_step
    if len(agents) < 2 or radius <= 0 or first_step > last_step:
        return []
    stacked = np.stack([np.asarray(hulls[a], dtype=float)[first_step:last_step + 1] for a in agents])
    first, second, step = close_pairs(stacked.min(axis=2), stacked.max(axis=2), radius)
    rel = stacked[first, step] - stacked[second, step]  # (candidates, m, n)
    clearance = np.linalg.norm(hull_nearest(rel), axis=-1) if len(rel) else np.zeros(0)
    close = sorted((int(first[p]), int(second[p]), int(step[p]), p) for p in np.flatnonzero(clearance < radius))
    return [Conflict(agents[a], agents[b], first_step + k, float(np.linalg.norm(curve_samples(rel[p][None], 10),
                                                                              axis=1).min()), segment=True)
            for a, b, k, p in close]


def straight_hull(path: np.ndarray, points: int) -> np.ndarray:
    """Control points ``(H, points, n)`` of straight motion along ``path`` (H+1, n): each step's
    segment ``[p_k, p_{k+1}]``, as ``points`` evenly spaced points (a Bezier curve with evenly spaced
    control points on a line moves along that line), so it mixes with the plans' hulls."""
    path = np.asarray(path, dtype=float)
    s = np.linspace(0.0, 1.0, points)[None, :, None]
    return (1 - s) * path[:-1, None, :] + s * path[1:, None, :]


def min_separation(outputs: Mapping[str, np.ndarray], agents: Sequence[str], first_step: int = 0) -> float:
    """The smallest pairwise distance over all steps from ``first_step`` (``inf`` for one agent)."""
    return least_distance(outputs, agents, first_step)


def yielder(conflict: Conflict, robustness: Mapping[str, float], order: Sequence[str]) -> tuple[str, str]:
    """``(who yields, who keeps its plan)``: lower local robustness yields; on a tie the later agent."""
    a, b = conflict.first, conflict.second
    ra, rb = robustness.get(a, math.inf), robustness.get(b, math.inf)
    if ra < rb or (ra == rb and order.index(a) > order.index(b)):
        return a, b
    return b, a


COLLISION_TAG = "collision/"
#: how far (m) a pair may come inside the planned separation and still count as apart (the final check's too)
SEPARATION_TOLERANCE = 1e-6


@dataclass
class Batch:
    """Constraints added together under one tag: a group leaf for its members, or one pair's collision rule."""

    tag: str
    constraints: dict[str, tuple[HubConstraint, ...]]
    leaf: Leaf | None = None
    pair: tuple[str, str] | None = None  # the colliding pair, in agent order
    retried: bool = False

    @property
    def is_group(self) -> bool:
        return self.leaf is not None

    @property
    def group_leaf(self) -> Leaf:
        """The leaf of a group batch."""
        assert self.leaf is not None, "a collision batch has no group leaf"
        return self.leaf


#: how often the agent that yields in a pair may change within one cycle (then it stays)
YIELDER_CHANGES = 2
#: collision escalation per pair: (who yields: 0 the lower priority, 1 the other, 2 both; how)
LEVELS = ((0, "face"), (1, "face"), (2, "face"), (0, "squares"), (1, "squares"))
#: the level at which both agents of a pair keep their side of a line
BOTH = 2


@dataclass(frozen=True)
class Rule:
    """One pair's collision rule for this round: the constraints each yielding agent gets."""

    pair: tuple[str, str]
    constraints: Mapping[str, tuple[HubConstraint, ...]]
    tag: str


class Escalation:
    """The hub's collision rules over one cycle (§6.6), pair by pair, cheapest first.

    The plans keep ``separation`` (``safety_radius + 2 delta``, :func:`spec.tube.planned_separation`)
    between centres. Per pair, level by level (:data:`LEVELS`), over each run of close steps:

    * a separation face per close step (DESIGN.md §7): the yielder (lower local robustness) keeps
      ``n_k . (q - c) >= separation`` from the other's control points ``c`` (held fixed); the directions
      ``n_k`` follow the relative motion over the run (:func:`hub.faces.face_directions`: least movement,
      turns charged) among those where every reach set the yielder holds at the step (a shared waypoint)
      and the workspace leave room on that side; then the other agent yields the same way;
    * both yield: each keeps ``separation / 2`` on its side of the line through the midpoints of their
      control points (both re-plan; the faces add up to ``n . (q_i - q_j) >= separation``);
    * each in turn avoids the square of half-width ``separation - rho`` (the planner bloats it by rho)
      around the other at every close step (face binaries).

    ``escalate`` moves a pair up after a failure. Who yields follows the robustness of the newest plans,
    but a pair's yielder changes at most :data:`YIELDER_CHANGES` times per cycle: each re-plan changes the
    robustness, and choosing afresh every round let two agents swap the rule back and forth for good (each
    round one took the face and the other dropped its own and re-planned back into the first's way: 200
    hub rounds at one step of ``generate --agents 12``).

    In one round an agent either moves (yields in some pair) or is held fixed (kept by a rule); a pair
    whose rule would hold fixed a plan that moves this round, or move one held fixed, waits for the next
    round (a face against a plan that is being re-planned meets a plan that no longer exists: at 24
    agents, agent 10 was told to keep right of agent 4's end point while 4 moved for agent 5).

    A pair that conflicts again in a later cycle while it holds a rule from an earlier one starts at
    :data:`BOTH`: every agent re-plans at every executed step, so a face against the other's plan of an
    earlier step breaks whenever that plan moves (an L1 cost has many optima), while two faces about one
    fixed line hold however both re-plan (at 48 agents one pair took 4 rounds at every step, swapping).
    """

    def __init__(self, separation: float, rho: float, dt: float, workspace: Polytope | None) -> None:
        self.separation = separation
        self.rho = rho
        self.dt = dt
        self.workspace = workspace
        self.levels: dict[tuple[str, str], int] = {}
        #: per pair: who yielded last in this cycle (and who kept its plan), and how often that changed
        self.yielders: dict[tuple[str, str], tuple[str, str]] = {}
        self.changes: dict[tuple[str, str], int] = {}
        #: pairs holding a rule from an earlier cycle: if they conflict again, both yield (see the class docstring)
        self.recurring: set[tuple[str, str]] = set()

    def reset(self, holding: Iterable[tuple[str, str]] = ()) -> None:
        """A new cycle (executed step); ``holding``: the pairs that hold a rule from an earlier one."""
        self.levels = {}
        self.yielders = {}
        self.changes = {}
        self.recurring = set(holding)

    def _yielder(self, pair: tuple[str, str], conflict: Conflict, priority: Mapping[str, float],
                 order: Sequence[str]) -> tuple[tuple[str, str], bool]:
        """``(who yields, who keeps its plan)`` for ``pair`` this round (see the class docstring), and whether
        that changes who yielded last (:meth:`_record` it once the rule is made)."""
        fresh = yielder(conflict, priority, order)
        last = self.yielders.get(pair)
        if last is None or fresh == last:
            return fresh, False
        if self.changes.get(pair, 0) >= YIELDER_CHANGES:
            return last, False
        return fresh, True

    def _record(self, pair: tuple[str, str], choice: tuple[str, str], changed: bool) -> None:
        self.yielders[pair] = choice
        if changed:
            self.changes[pair] = self.changes.get(pair, 0) + 1

    def escalate(self, pair: tuple[str, str]) -> None:
        self.levels[pair] = self.levels.get(pair, 0) + 1

    def rules(self, conflicts: Sequence[Conflict], outputs: Mapping[str, np.ndarray],
              hulls: Mapping[str, np.ndarray] | None, priority: Mapping[str, float], order: Sequence[str],
              standing: Sequence[str], held: Mapping[str, Mapping[int, Sequence[Polytope]]],
              new_tag: Callable[[], str]) -> tuple[list[Rule], list[tuple[tuple[str, str], list[int], str]]]:
        """A rule per conflicting pair, and ``(pair, close steps, sentence)`` for each pair where neither
        can yield any more (its levels are used up).

        ``held[a][k]``: the reach sets agent a holds from the hub at step k (its group leaves);
        ``standing``: robots nobody drives (the live agent of such a pair always yields alone)."""
        by_pair: dict[tuple[str, str], list[Conflict]] = {}
        for conflict in conflicts:
            by_pair.setdefault((conflict.first, conflict.second), []).append(conflict)
        out, stuck = [], []
        movers: set[str] = set()
        keepers: set[str] = set()
        # the reach sets held, and the faces this round's rules add: a later pair's face must leave room with them
        holding = {a: {k: list(sets) for k, sets in steps.items()} for a, steps in held.items()}
        for pair, close in by_pair.items():
            level = self.levels.get(pair, 0)
            fixed = any(a in standing for a in pair)
            if fixed and level < len(LEVELS) and LEVELS[level][0] == 2:  # a parked robot cannot move half way
                level = self.levels[pair] = level + 1
            elif pair in self.recurring and not fixed and level < BOTH:
                level = self.levels[pair] = BOTH
            if level >= len(LEVELS):
                times = ", ".join(f"{c.step * self.dt:.1f}" for c in close)
                stuck.append((pair, [c.step for c in close],
                              f"agents {pair[0]} and {pair[1]} cannot keep {self.separation:.3g} m apart at "
                              f"{times} s: neither can yield"))
                continue
            swap, how = LEVELS[level]
            choice, changed = self._yielder(pair, close[0], priority, order)
            who, other = choice
            if swap == 1:
                who, other = other, who
            if who in standing:  # a robot nobody drives cannot yield
                who, other = other, who
            moving, kept = ({who, other}, set()) if swap == 2 else ({who}, {other})
            if moving & keepers or kept & movers:  # a plan this rule holds fixed moves this round: next round
                continue
            movers |= moving
            keepers |= kept
            self._record(pair, choice, changed)
            tag = new_tag()
            if how == "squares" or self.workspace is None:
                constraints = {who: self._squares(who, other, close, outputs, hulls, tag)}
            else:
                constraints = self._faces(who, other, close, outputs, hulls, holding, tag, both=swap == 2)
            for agent, added in constraints.items():
                for c in added:
                    if c.kind == "reach":
                        holding.setdefault(agent, {}).setdefault(c.step, []).append(c.polytope)
            out.append(Rule(pair, constraints, tag))
        return out, stuck

    def _where(self, agent: str, conflict: Conflict, outputs: Mapping[str, np.ndarray],
               hulls: Mapping[str, np.ndarray] | None) -> np.ndarray:
        """``agent``'s position at the conflict's step, or its control points over the conflict's segment."""
        if conflict.segment:
            assert hulls is not None, "a segment conflict comes from the plans' hulls"
            return hulls[agent][conflict.step]
        return outputs[agent][conflict.step]

    def _squares(self, who: str, other: str, close: Sequence[Conflict], outputs: Mapping[str, np.ndarray],
                 hulls: Mapping[str, np.ndarray] | None, tag: str) -> tuple[HubConstraint, ...]:
        half = max(self.separation - self.rho, 1e-3)
        return tuple(avoidance(who, other, c.step, self._where(other, c, outputs, hulls), half, self.dt, tag,
                               keep=half + self.rho) for c in close)

    def _faces(self, who: str, other: str, close: Sequence[Conflict], outputs: Mapping[str, np.ndarray],
               hulls: Mapping[str, np.ndarray] | None, held: Mapping[str, Mapping[int, Sequence[Polytope]]],
               tag: str, both: bool) -> dict[str, tuple[HubConstraint, ...]]:
        """A separation face per close step, its direction chosen over each run of close steps by
        :func:`hub.faces.face_directions`, for ``who`` alone or, with ``both``, a face each about the midline;
        the squares at the steps where no direction leaves room (held reach sets and the workspace)."""
        workspace = self.workspace
        assert workspace is not None, "separation faces are bounded by the workspace (squares without one)"
        constraints: dict[str, list[HubConstraint]] = {who: []} if not both else {who: [], other: []}
        gap = self.separation / 2 if both else self.separation
        for run in runs(close):
            mine = [self._where(who, c, outputs, hulls) for c in run]
            line = [self._where(other, c, outputs, hulls) for c in run]
            if both:
                line = [0.5 * (a + b) for a, b in zip(mine, line)]
            directions = candidate_directions(np.atleast_2d(line[0]).shape[-1])
            walls = [workspace] if workspace.dim == 2 else []
            allowed = room([[*held.get(who, {}).get(c.step, ()), *walls] for c in run], line, gap, self.rho,
                           directions)
            if both:
                allowed &= room([[*held.get(other, {}).get(c.step, ()), *walls] for c in run], line, gap,
                                self.rho, -directions)
            relative = [np.atleast_2d(a - b) for a, b in zip(mine, (self._where(other, c, outputs, hulls)
                                                                  for c in run))]
            chosen = face_directions(relative, allowed, self.separation, directions)
            for c, at, d in zip(run, line, chosen):
                try:
                    if d is None:
                        raise GeometryError("no direction leaves room")
                    faces = {who: keep_face(who, other, c.step, at, directions[d], gap, self.rho, workspace,
                                            self.dt, tag, both)}
                    if both:
                        faces[other] = keep_face(other, who, c.step, at, -directions[d], gap, self.rho,
                                                 workspace, self.dt, tag, both)
                except GeometryError:  # no room on any side within the workspace: the square at this step
                    constraints[who].extend(self._squares(who, other, [c], outputs, hulls, tag))
                    continue
                for agent, face in faces.items():
                    constraints[agent].append(face)
        return {a: tuple(c) for a, c in constraints.items() if c}


def runs(close: Sequence[Conflict]) -> list[list[Conflict]]:
    """Close steps of one pair split into runs of consecutive steps."""
    ordered = sorted(close, key=lambda c: c.step)
    out = [[ordered[0]]]
    for conflict in ordered[1:]:
        if conflict.step == out[-1][-1].step + 1:
            out[-1].append(conflict)
        else:
            out.append([conflict])
    return out


class CollisionRound:
    """The collision part of a hub round, mixed into :class:`hub.core.HubCore` (its state: ``config``,
    ``options``, ``agents``, ``step``, ``parked``, ``events``, the batches and the group backtracking)."""

    # the hub core's state this part reads and changes (declared for the type checker; HubCore sets it)
    config: HubConfig
    options: HubOptions
    agents: tuple[str, ...]
    step: int
    parked: dict[str, np.ndarray]
    events: list[dict[str, Any]]
    _usable: dict[str, PlanReport]
    _batches: dict[str, Batch]
    _blocked: set[Leaf]
    _backtracks: int
    _escalation: Escalation
    _last_failure: str | None

    if TYPE_CHECKING:  # HubCore's methods (defined there; no stubs here at run time to shadow them)
        @property
        def backtrack_budget(self) -> int: ...

        def _tag(self, prefix: str) -> str: ...

        def _add(self, batch: Batch) -> None: ...

        def _undo(self, batch: Batch, agents: Sequence[str] | None = None) -> None: ...

    def _collision_step(self, outputs: Mapping[str, np.ndarray], hulls: Mapping[str, np.ndarray] | None,
                        busy: set[str]) -> str | None:
        """For each pair closer than the planned separation, constraints at its close steps for one agent
        (§6.6, :class:`hub.collisions.Escalation`); the explanation when a pair is left where neither can yield.

        Pairs with a ``busy`` agent (re-planning this round anyway, e.g. for a group leaf) wait: their plans
        are about to change. A robot in :attr:`parked` (its agent is gone) is an obstacle on its predicted
        path: the live agent of such a pair always yields.
        """
        separation = self.config.separation - SEPARATION_TOLERANCE  # plans meet the rule to LP tolerance
        last = self.config.horizon
        if self.options.collision_lookahead is not None:
            last = min(last, self.step + self.options.collision_lookahead)
        standing = {a: path for a, path in self.parked.items() if a not in self.agents}
        outputs = {**outputs, **standing}
        order = [a for a in (*self.agents, *standing) if a in outputs]
        if hulls is None:
            conflicts = find_conflicts(outputs, order, separation, self.step + 1, last)
        else:  # the motion over every step the plans can still change (from the next sample on)
            points = next(iter(hulls.values())).shape[1] if hulls else 2
            hulls = {**hulls, **{a: straight_hull(path, points) for a, path in standing.items()}}
            conflicts = segment_conflicts(hulls, order, separation, self.step + 1, last - 1)
        conflicts = [c for c in conflicts if c.first not in busy and c.second not in busy]
        priority = {a: r.robustness for a, r in self._usable.items()}
        rules, stuck = self._escalation.rules(conflicts, outputs, hulls, priority, order, tuple(standing),
                                              self._held_reach(), lambda: self._tag(COLLISION_TAG))
        for pair, steps, sentence in stuck:
            if not self._shift_group(pair, steps, sentence):
                return sentence
        for rule in rules:  # made on the current plans: at its steps it replaces what the pair held (one batch)
            merged = {a: list(cs) for a, cs in rule.constraints.items()}
            rule_steps = {c.step for cs in rule.constraints.values() for c in cs}
            for batch in [b for b in self._batches.values() if b.pair == rule.pair]:
                for agent, constraints in batch.constraints.items():
                    merged.setdefault(agent, []).extend(replace(c, tag=rule.tag) for c in constraints
                                                        if c.step not in rule_steps)
                self._undo(batch)
            self._add(Batch(rule.tag, {a: tuple(cs) for a, cs in merged.items() if cs}, pair=rule.pair))
        if rules:
            self.events.append({"step": self.step, "kind": "collision_avoidance",
                                "pairs": [[*r.pair, [c.step for c in conflicts if (c.first, c.second) == r.pair]]
                                          for r in rules]})
        return None

    def _shift_group(self, pair: tuple[str, str], steps: Sequence[int], why: str) -> bool:
        """A pair that cannot be kept apart near a group leaf one of them holds (a shared waypoint at one
        step): block those leaves, so the next round picks another step for them (a time shift), and start
        the pair's rules afresh. False when no such leaf is held."""
        window = set(steps) | {k + 1 for k in steps}
        leaves = [b for b in self._batches.values()
                  if b.is_group and b.group_leaf.step in window and any(a in b.constraints for a in pair)]
        if not leaves or self._backtracks >= self.backtrack_budget:
            return False
        for batch in leaves + [b for b in self._batches.values() if b.pair == pair]:
            if batch.is_group:
                self._blocked.add(batch.group_leaf)
                self._backtracks += 1
                self.events.append({"step": self.step, "kind": "group_backtrack", "agents": list(pair),
                                    "leaf": batch.group_leaf.prop, "at_step": batch.group_leaf.step})
            self._undo(batch)
        self._last_failure = why
        self._escalation.levels.pop(pair, None)
        self._escalation.yielders.pop(pair, None)
        self._escalation.changes.pop(pair, None)
        return True

    def _held_reach(self) -> dict[str, dict[int, list[Polytope]]]:
        """The reach sets of the group leaves each agent holds, by step."""
        held: dict[str, dict[int, list[Polytope]]] = defaultdict(lambda: defaultdict(list))
        for batch in self._batches.values():
            if batch.is_group:
                for agent, constraints in batch.constraints.items():
                    for c in constraints:
                        if c.kind == "reach":
                            held[agent][c.step].append(c.polytope)
        return held
