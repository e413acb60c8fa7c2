"""The standard full MILP encoding of a whole formula (the comparison and the oracle).

Every step of every operator is encoded up front, with the margin rho on the
sets: a node that must hold ("hard") or holds when an indicator ``g`` is 1
("soft", ``g => node``) becomes

* ``p`` at k:   rows ``A y_k <= b - rho`` (hard) or big-M rows switched by g;
* ``!p`` at k:  face binaries ``w`` with ``a_i y_k >= b_i + rho`` when ``w_i = 1``
  and ``sum w >= 1`` (hard) / ``>= g`` (soft);
* ``&``, ``G``: every part with the same indicator;
* ``|``, ``F``: a binary ``z`` per branch, ``sum z >= 1`` (or ``>= g``), each branch soft in its z;
* ``a U[I] b`` at k: a binary ``z_j`` per ``j in k+I`` with ``sum z >= g``, ``b`` at j soft in ``z_j``,
  ``a`` at i soft in ``h_i = max_{j > i} z_j`` (``h_i >= z_j``, continuous in [0, 1]).

Continuous (DESIGN.md §7): the same with the windows of ``spec.semantics.engine``
-- ``G`` also holds its argument over the segments between its samples, the lhs
of ``U`` holds over the segments up to ``k'`` (the reach-avoid closing segment
free), and a leaf over a segment is one requirement on the step's control points
(one face binary per face for all of them).

So: a binary for every step and predicate under ``!`` and for every step of
every ``|``/``F``/``U``; reach rows need none in a hard context. The big-M
values are the same tight per-face, per-step bounds as the lazy planner's.
In receding horizon, leaves at executed steps are constants (held or not).
``strong`` (fast mode's hand-over, :func:`solve_routed`) is the same plans in a
tighter model: :mod:`agent.tightening`.
"""
from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from agent.backend import Rows, Solution
from agent.program import TrajectoryProgram
from agent.requirements import (
    AVOID,
    REACH,
    Requirement,
    add_avoid_binaries,
    add_reach,
    add_soft_reach,
    box_verdict,
    control_points,
)
from agent.search_state import Problem, guard_requirement, new_program, spec_requirement
from agent.tightening import add_reach_cost_cuts, decided_or_by_boxes
from spec.mtl.ast import (
    Always,
    And,
    Const,
    Eventually,
    Formula,
    Literal,
    Or,
    Prop,
    Temporal,
    Until,
    Visitor,
    children,
    literals,
)
from spec.semantics import Leaf, trajectory_leaves
from spec.semantics.engine import is_reach_avoid

Indicator = int | None  # None: the node must hold
#: a soft leaf needed at least this often gets its own indicator (:meth:`FullEncoder._shared_leaf`).
#: Measured on family layout seeds 100-109 (not bench instances), median CPU time against the plain
#: encoding: from 2 on, hold H = 14 x0.44, H = 16 x0.81, stones H = 12 (whose leaves are needed twice at
#: most) x1.04 (geometric mean x0.98, one instance x1.21); from 3 on, the same on hold and the stones
#: model unchanged. A continuous indicator in [0, 1] (the same LP relaxation) was slower: x0.68, x0.82
SHARED_LEAF_OCCURRENCES = 3


class FullEncoder(Visitor[None]):
    """Adds the rows and binaries of a PNF formula to a trajectory program: ``visit(node, k, g, seg)``."""

    def __init__(self, program: TrajectoryProgram, requirement, decided, continuous: bool = False,
                 avoid=add_avoid_binaries, census: LeafCensus | None = None, strong: bool = False) -> None:
        """``requirement(leaf) -> Requirement``; ``decided(leaf) -> bool | None`` (executed steps);
        ``continuous``: every leaf the spec needs at two consecutive steps holds over the segment
        between them (DESIGN.md §7, the windows of ``spec.semantics.engine``); ``avoid(program, req,
        indicator=g)`` encodes an avoid leaf (default: its face binaries); ``census``: share each leaf's
        rows among its occurrences (:meth:`visit_Literal`); ``strong``: a choice of choices takes their
        branches, at most one branch is chosen, ``U``'s lhs indicator is a sum, and the must-hold choices
        of reach leaves are collected for the cost cuts (``reach_groups``, :mod:`agent.tightening`)."""
        self.program = program
        self.census = census
        self.strong = strong
        #: strong: per choice that must hold, (indicator, reach leaf) of its branches that are one reach leaf
        self.reach_groups: list[list[tuple[int, Leaf]]] = []
        self._encoded: set[Leaf] = set()  # hard leaves already encoded (census only)
        self._indicators: dict[Leaf, int] = {}  # a repeated soft leaf's own indicator (census only)
        self._implied: list[tuple[int, int]] = []  # rows g <= y still to add (census only)
        self.continuous = continuous
        self.model = program.model
        self.requirement = requirement
        self.decided = decided
        self.avoid = avoid
        self.last = program.horizon

    def _binaries(self, n: int) -> np.ndarray:
        return self.model.add_columns(np.zeros(n), np.ones(n), np.zeros(n), integer=True)

    def _at_least(self, cols: np.ndarray, g: Indicator) -> None:
        """``sum cols >= 1`` (hard) or ``sum cols - g >= 0``; strong: also ``sum cols <= 1`` (one suffices)."""
        one = 1.0 if self.strong else math.inf
        if g is None:
            self.model.add_rows(Rows(np.array([1.0]), np.array([one]), np.array([0], np.int32),
                                     np.asarray(cols, np.int32), np.ones(len(cols))))
            return
        index, value = np.append(cols, g), np.append(np.ones(len(cols)), -1.0)
        self.model.add_rows(Rows(np.array([0.0]), np.array([math.inf]), np.array([0], np.int32),
                                 np.asarray(index, np.int32), np.asarray(value, float)))
        if self.strong:
            self.model.add_rows(Rows(np.array([-math.inf]), np.array([1.0]), np.array([0], np.int32),
                                     np.asarray(cols, np.int32), np.ones(len(cols))))

    def _reach_group(self, branches: list[tuple[Formula, int, bool]], z: np.ndarray) -> None:
        """Strong: the branches that are one reach leaf, with their indicators (:func:`add_reach_cost_cuts`)."""
        group = []
        for (child, j, part_seg), zj in zip(branches, z):
            if isinstance(child, Literal) and not child.negated:
                leaf = Leaf(j, child.prop.name, False, child.prop.agent, part_seg and j < self.last)
                if self.decided(leaf) is None:
                    group.append((int(zj), leaf))
        if group:
            self.reach_groups.append(group)

    def _fail(self, g: Indicator) -> None:
        """The node cannot hold: infeasible when hard, ``g = 0`` when soft."""
        if g is None:
            self.model.add_rows(Rows(np.array([1.0]), np.array([math.inf]), np.array([0], np.int32),
                                     np.zeros(0, np.int32), np.zeros(0)))
        else:
            self.model.set_col_bounds(np.array([g]), np.zeros(1), np.zeros(1))

    def _window(self, node: Temporal, k: int, lo_extra: int = 0, hi_extra: int = 0) -> range:
        return range(k + int(node.interval.lo) + lo_extra, int(min(k + node.interval.hi + hi_extra, self.last)) + 1)

    def _segments(self, node: Temporal, k: int, lo_extra: int = 0, hi_extra: int = 0) -> range:
        """Segments (by first step) of the window, cut at the last segment ``H - 1``."""
        return range(k + int(node.interval.lo) + lo_extra, int(min(k + node.interval.hi + hi_extra, self.last - 1)) + 1)

    def _always_parts(self, node: Always, k: int, seg: bool) -> list[tuple[Formula, int, bool]]:
        """What ``G`` requires at sample k (or over segment k): its samples and, continuous, its segments.

        A leaf's segment holds at both its ends (they are control points), so
        the samples a segment covers are not encoded again (no binaries twice).
        """
        arg = node.arg
        samples = self._window(node, k, 0, 1 if seg else 0)
        if not self.continuous:
            return [(arg, j, False) for j in samples]
        segments = self._segments(node, k, 0, 0 if seg else -1)
        parts = [(arg, j, True) for j in segments]
        covered = (set(segments) | {j + 1 for j in segments}) if isinstance(arg, Literal) else set()
        return parts + [(arg, j, False) for j in samples if j not in covered]

    def _until_options(self, node: Until, k: int, seg: bool) -> list[tuple[tuple[Formula, int, bool], list]]:
        """``a U b`` at k: each way to meet it, (rhs part, lhs parts), as in ``spec.semantics.engine``."""
        lhs = node.lhs
        if not self.continuous:
            return [((node.rhs, j, False), [(lhs, i, False) for i in range(k, j)]) for j in self._window(node, k)]
        if not seg:
            if is_reach_avoid(node):  # the closing segment is free (DESIGN.md §7)
                return [((node.rhs, j, False),
                         [(lhs, i, False) for i in range(k, j)] + [(lhs, i, True) for i in range(k, j - 1)])
                        for j in self._window(node, k)]
            return [((node.rhs, j, False), [(lhs, i, True) for i in range(k, j)]) for j in self._window(node, k)]
        out = [((node.rhs, j, False), [(lhs, i, True) for i in range(k, j)]) for j in self._window(node, k, 1)]
        out += [((node.rhs, j, True), [(lhs, i, True) for i in range(k, j + 1)]) for j in self._segments(node, k)]
        return out

    def _leaf(self, req: Requirement, g: Indicator) -> None:
        """A leaf's constraint, hard or switched by ``g``."""
        if req.kind == REACH:
            add_reach(self.program, req) if g is None else add_soft_reach(self.program, req, g)
        else:
            self.avoid(self.program, req, indicator=g)

    def encode(self, node: Formula, k: int, g: Indicator = None, seg: bool = False) -> None:
        """Make ``node`` hold at step k (over segment k if ``seg``) (``g`` None) or whenever ``g = 1``."""
        self.visit(node, k, g, seg)
        if self._implied:
            pairs = np.array(self._implied, np.int32).reshape(-1)
            n = len(self._implied)
            self.model.add_rows(Rows(np.full(n, -math.inf), np.zeros(n), np.arange(0, 2 * n, 2, dtype=np.int32),
                                     pairs, np.tile([1.0, -1.0], n)))
            self._implied = []

    def visit_Const(self, node: Const, k: int, g: Indicator, seg: bool) -> None:
        if not node.value:
            self._fail(g)

    def visit_Literal(self, node: Literal, k: int, g: Indicator, seg: bool) -> None:
        leaf = Leaf(k, node.prop.name, node.negated, node.prop.agent, seg and k < self.last)
        known = self.decided(leaf)
        if known is not None:
            if not known:
                self._fail(g)
            return
        if self.census is not None:
            self._shared_leaf(leaf, g, self.census)
            return
        self._leaf(self.requirement(leaf), g)

    def _shared_leaf(self, leaf: Leaf, g: Indicator, census: LeafCensus) -> None:
        """Each leaf's rows once: a hard leaf's once however often it is needed; a soft occurrence of a
        hard leaf none (it holds); a leaf needed softly at least :data:`SHARED_LEAF_OCCURRENCES` times
        is encoded under its own binary ``y``, and each occurrence adds ``g <= y``. The same plans and the
        same LP relaxation (``y`` at ``max g`` has the tightest row of the copies), fewer rows."""
        if g is None:
            if leaf not in self._encoded:
                self._encoded.add(leaf)
                self._leaf(self.requirement(leaf), None)
        elif census.holds(leaf):
            return
        elif census.soft[leaf] >= SHARED_LEAF_OCCURRENCES:
            y = self._indicators.get(leaf)
            if y is None:
                y = self._indicators[leaf] = int(self._binaries(1)[0])
                self._leaf(self.requirement(leaf), y)
            self._implied.append((g, y))
        else:
            self._leaf(self.requirement(leaf), g)

    def visit_And(self, node: And, k: int, g: Indicator, seg: bool) -> None:
        for a in node.args:
            self.visit(a, k, g, seg)

    def visit_Always(self, node: Always, k: int, g: Indicator, seg: bool) -> None:
        for child, j, part_seg in self._always_parts(node, k, seg):
            self.visit(child, j, g, part_seg)

    def visit_Or(self, node: Or, k: int, g: Indicator, seg: bool) -> None:
        self._choose([(a, k, seg) for a in node.args], g)

    def _eventually_branches(self, node: Eventually, k: int, seg: bool) -> list[tuple[Formula, int, bool]]:
        if seg and self.continuous:
            return ([(node.arg, j, False) for j in self._window(node, k, 1)]
                    + [(node.arg, j, True) for j in self._segments(node, k)])
        return [(node.arg, j, False) for j in self._window(node, k)]

    def visit_Eventually(self, node: Eventually, k: int, g: Indicator, seg: bool) -> None:
        self._choose(self._eventually_branches(node, k, seg), g)

    def _flat(self, branches: list[tuple[Formula, int, bool]]) -> list[tuple[Formula, int, bool]]:
        """Strong: a branch that is itself a choice (``|``, ``F``) replaced by its branches (the same union)."""
        out: list[tuple[Formula, int, bool]] = []
        for child, j, part_seg in branches:
            if isinstance(child, Or):
                out += self._flat([(a, j, part_seg) for a in child.args])
            elif isinstance(child, Eventually):
                out += self._flat(self._eventually_branches(child, j, part_seg))
            else:
                out.append((child, j, part_seg))
        return out

    def _choose(self, branches: list[tuple[Formula, int, bool]], g: Indicator) -> None:
        """At least one of ``branches`` holds (when ``g = 1``): a binary ``z`` per branch, each soft in it."""
        if self.strong:
            branches = self._flat(branches)
        if not branches:
            self._fail(g)
            return
        z = self._binaries(len(branches))
        self._at_least(z, g)
        if self.strong and g is None:
            self._reach_group(branches, z)
        for (child, j, part_seg), zj in zip(branches, z):
            self.visit(child, j, int(zj), part_seg)

    def visit_Until(self, node: Until, k: int, g: Indicator, seg: bool) -> None:
        options = self._until_options(node, k, seg)
        if not options:
            self._fail(g)
            return
        z = self._binaries(len(options))
        self._at_least(z, g)
        if self.strong and g is None:
            self._reach_group([rhs for rhs, _ in options], z)
        users: dict[tuple[int, bool], list[int]] = {}
        for ((rhs, j, rhs_seg), lhs_parts), zj in zip(options, z):
            self.visit(rhs, j, int(zj), rhs_seg)
            for _, i, part_seg in lhs_parts:
                users.setdefault((i, part_seg), []).append(int(zj))
        if users and not (isinstance(node.lhs, Const) and node.lhs.value):
            parts = sorted(users)
            h = self.model.add_columns(np.zeros(len(parts)), np.ones(len(parts)), np.zeros(len(parts)))
            if self.strong:  # h_i >= sum of the z needing the lhs there (so at most one of them is 1)
                blocks = [Rows(np.array([0.0]), np.array([math.inf]), np.array([0], np.int32),
                               np.array([hi, *users[part]], np.int32), np.array([1.0] + [-1.0] * len(users[part])))
                          for part, hi in zip(parts, h)]
            else:
                blocks = [Rows(np.array([0.0]), np.array([math.inf]), np.array([0], np.int32),
                               np.array([hi, zj], np.int32), np.array([1.0, -1.0]))
                          for part, hi in zip(parts, h) for zj in users[part]]
            self.model.add_rows(Rows.stack(blocks))
            for (i, part_seg), hi in zip(parts, h):  # h_i >= each (strong: the sum of) the z needing the lhs there
                self.visit(node.lhs, i, int(hi), part_seg)


def decided_leaves(problem: Problem, first: int) -> Callable[[Leaf], bool | None]:
    """Receding horizon: a leaf at an executed step (a segment with both ends executed) is a constant
    (held without margin)."""
    if problem.frozen is None:
        return lambda leaf: None
    states = problem.frozen[1]
    executed = states @ problem.dynamics.C.T
    hull = control_points(problem.dynamics, states, problem.quadratic) if len(states) > 1 else None
    _, base, _ = trajectory_leaves(executed, problem.regions, 0.0, hull)

    def decided(leaf: Leaf) -> bool | None:
        if leaf.step + int(leaf.segment) >= first:
            return None
        values, _ = base(Prop(leaf.prop, leaf.agent), leaf.negated, leaf.segment)
        return bool(values[leaf.step] >= 0)

    return decided


def _first_free(problem: Problem) -> int:
    return 0 if problem.frozen is None else problem.frozen[0] + 1


#: a cheaper plan must beat the known one by this (relative) to count
IMPROVE_REL_TOL = 1e-6


def add_cost_cut(program: TrajectoryProgram, known: np.ndarray) -> None:
    """``J(u) <= J(known) - eps``: only a plan cheaper than ``known`` (a solution of the same trajectory)."""
    cost = program.cost
    bound = float(cost @ known[: len(cost)])
    cols = np.flatnonzero(cost).astype(np.int32)
    program.model.add_rows(Rows(np.array([-math.inf]), np.array([bound - IMPROVE_REL_TOL * max(1.0, abs(bound))]),
                                np.array([0], np.int32), cols, cost[cols]))


def solve_full(problem: Problem, others: Sequence[Requirement], deadline: float | None,
               cheaper_than: np.ndarray | None = None, start: np.ndarray | None = None,
               census: LeafCensus | None = None, strong: bool = False) -> tuple[TrajectoryProgram, Solution]:
    """The full encoding of the spec, the constraints ``others`` (the hub's) and the guard at every free
    step, solved within the deadline (``cheaper_than``: with :func:`add_cost_cut` below that plan;
    ``start``: a plan of the same trajectory, the MIP start; ``census``: the spec's
    :func:`leaf_census`, to encode each leaf's rows once, :meth:`FullEncoder._shared_leaf`;
    ``strong``: the default's tighter model of the same plans, :mod:`agent.tightening`)."""
    p = problem
    program = new_program(p)
    first = _first_free(p)
    if strong:
        program.bound_states_by_boxes()
    if p.formula is not None:
        requirements: dict[Leaf, Requirement] = {}

        def requirement(leaf: Leaf) -> Requirement:
            req = requirements.get(leaf)
            if req is None:
                req = requirements[leaf] = spec_requirement(p, leaf)
            return req

        decided = decided_leaves(p, first)
        if strong:
            decided = decided_or_by_boxes(decided, program, requirement)
        encoder = FullEncoder(program, requirement, decided, p.continuous, census=census, strong=strong)
        encoder.encode(p.formula, 0)
        if strong:
            add_reach_cost_cuts(p, program, encoder.reach_groups, requirement, deadline)
    for req in others:
        (add_reach if req.kind != AVOID else add_avoid_binaries)(program, req)
    if p.guard is not None:
        for k in range(max(first, 1), p.horizon + 1):
            guard = guard_requirement(p, k)
            if not (strong and box_verdict(program, guard)):
                add_avoid_binaries(program, guard)
    if cheaper_than is not None:
        add_cost_cut(program, cheaper_than)
    if start is not None:
        program.model.start_from(start[: len(program.cost)], None if deadline is None else deadline - time.monotonic())
    return program, program.model.solve(None if deadline is None else deadline - time.monotonic())


def solve_routed(problem: Problem, others: Sequence[Requirement], deadline: float | None,
                 cheaper_than: np.ndarray | None = None,
                 start: np.ndarray | None = None) -> tuple[TrajectoryProgram, Solution]:
    """:func:`solve_full` as fast mode hands a problem to it (its routes, decisions and improvement MILP):
    with the full encoding's MILP options (``settings.highs_full_options``, not the lazy loop's), each
    leaf's rows once (:func:`leaf_census`) and the strong model (:mod:`agent.tightening`)."""
    routed = replace(problem, settings=replace(problem.settings, highs_mip_options=problem.settings.highs_full_options))
    return solve_full(routed, others, deadline, cheaper_than, start, census=leaf_census(routed), strong=True)


class _Enough(Exception):
    """The count passed its limit."""


class _CountingModel:
    """Stands in for a model: hands out column indices and counts the integer ones (up to a limit)."""

    def __init__(self, limit: float) -> None:
        self.num_cols = 0
        self.num_integer = 0
        self.limit = limit

    def count(self, n: int) -> None:
        self.num_integer += n
        if self.num_integer > self.limit:
            raise _Enough

    def add_columns(self, lower: np.ndarray, upper: np.ndarray, cost: np.ndarray, integer: bool = False) -> np.ndarray:
        cols = np.arange(self.num_cols, self.num_cols + len(lower))
        self.num_cols += len(lower)
        if integer:
            self.count(len(lower))
        return cols

    def add_rows(self, rows: Rows) -> None:
        pass

    def set_col_bounds(self, cols: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        pass


class _BinaryCounter(FullEncoder):
    """The full encoding's walk without a model: counts its binaries (one per face of an avoided set),
    and among them the hard avoid faces (of avoid leaves that must hold, not switched by a choice)."""

    def __init__(self, problem: Problem, limit: float) -> None:
        self.problem = problem
        self.counter = _CountingModel(limit)
        self.model = self.counter  # type: ignore[assignment]  # the walk only adds columns and rows
        self.continuous = problem.continuous
        self.requirement = lambda leaf: leaf
        self.decided = decided_leaves(problem, _first_free(problem))
        self.last = problem.horizon
        self.hard = 0
        self.census = None
        self.strong = False
        self.reach_groups = []
        self._implied = []

    def _leaf(self, req, g: Indicator) -> None:
        leaf: Leaf = req
        if leaf.negated:
            self._faces(leaf.prop, 1, g)

    def _faces(self, prop: str, leaves: int, g: Indicator) -> None:
        """The face binaries of ``leaves`` avoid leaves of ``prop`` (one for a set the scene lacks)."""
        region = self.problem.regions.get(prop)
        faces = leaves * (1 if region is None else len(region.b))
        self.counter.count(faces)
        if g is None:
            self.hard += faces

    # a window of literals is counted without a visit per step (the route's count is fast mode's overhead)
    def visit_Always(self, node: Always, k: int, g: Indicator, seg: bool) -> None:
        if self.problem.frozen is not None or not isinstance(node.arg, Literal):
            return super().visit_Always(node, k, g, seg)
        if node.arg.negated:
            self._faces(node.arg.prop.name, len(self._always_parts(node, k, seg)), g)

    def _choose(self, branches: list[tuple[Formula, int, bool]], g: Indicator) -> None:
        leaves = [b[0] for b in branches if isinstance(b[0], Literal)]
        if self.problem.frozen is not None or not branches or len(leaves) < len(branches):
            return super()._choose(branches, g)
        self.counter.count(len(branches))
        for leaf in leaves:
            if leaf.negated:
                self._faces(leaf.prop.name, 1, 0)


@dataclass
class LeafCensus:
    """How the full encoding needs each leaf: the leaves that must hold, and per leaf its soft occurrences."""

    hard: set[Leaf] = field(default_factory=set)
    soft: Counter[Leaf] = field(default_factory=Counter)
    hard_repeats: int = 0  # hard occurrences of a leaf already hard

    @property
    def changes(self) -> bool:
        """Whether sharing changes the encoding at all (else the plain walk builds the same model)."""
        return (self.hard_repeats > 0 or any(n >= SHARED_LEAF_OCCURRENCES for n in self.soft.values())
                or any(self.holds(leaf) for leaf in self.soft))

    def holds(self, leaf: Leaf) -> bool:
        """Whether ``leaf`` must hold: it is hard, or (a sample) an end of a hard segment (a control point)."""
        if leaf in self.hard:
            return True
        if leaf.segment:
            return False
        return any(leaf._replace(step=k, segment=True) in self.hard for k in (leaf.step - 1, leaf.step))


def full_binary_mix(problem: Problem, others: Sequence[Requirement] = (), limit: float = math.inf) -> tuple[int, int]:
    """(binaries, choice binaries) of the full encoding of :func:`solve_full`, without building it.

    Choice binaries are the ``|``/``F``/``U`` indicators and the faces of
    avoid leaves switched by them; the rest are the faces of avoid leaves
    that must hold (the spec's hard ones, the hub's, the guard's). The walk
    stops once the count passes ``limit``: then both are counts so far.
    """
    hard = sum(r.faces for r in others if r.kind == AVOID)
    if problem.guard is not None:
        hard += 2 * problem.dynamics.ny * (problem.horizon - max(_first_free(problem), 1) + 1)
    if problem.formula is None or hard > limit:
        return hard, 0
    counter = _BinaryCounter(problem, limit - hard)
    try:
        counter.encode(problem.formula, 0)
    except _Enough:
        pass
    total = hard + counter.counter.num_integer
    return total, total - hard - counter.hard


class _CensusWalk(_BinaryCounter):
    """The full encoding's walk, taking the :class:`LeafCensus` instead of counting (every leaf visited)."""

    visit_Always = FullEncoder.visit_Always
    _choose = FullEncoder._choose

    def __init__(self, problem: Problem) -> None:
        super().__init__(problem, math.inf)
        self.found = LeafCensus()

    def _leaf(self, req, g: Indicator) -> None:
        if g is None:
            self.found.hard_repeats += req in self.found.hard
            self.found.hard.add(req)
        else:
            self.found.soft[req] += 1


def may_repeat_leaves(formula: Formula) -> bool:
    """Whether the full encoding can need one leaf more than once: a literal occurs twice in the formula,
    or a temporal operator sits under another one (their windows overlap from step to step). Otherwise
    every leaf is needed once (one step, or one segment, per window)."""
    found = literals(formula)
    return len(set(found)) < len(found) or _nested_temporal(formula, False)


def _nested_temporal(node: Formula, under: bool) -> bool:
    temporal = isinstance(node, (Always, Eventually, Until))
    return (temporal and under) or any(_nested_temporal(c, under or temporal) for c in children(node))


def leaf_census(problem: Problem) -> LeafCensus | None:
    """The :class:`LeafCensus` of the full encoding of ``problem``'s spec (one walk, no model); None when
    sharing changes nothing (:func:`may_repeat_leaves` tells without the walk)."""
    if problem.formula is None or not may_repeat_leaves(problem.formula):
        return None
    walk = _CensusWalk(problem)
    walk.encode(problem.formula, 0)
    return walk.found if walk.found.changes else None


def full_binaries(problem: Problem, others: Sequence[Requirement] = (), limit: float = math.inf) -> int:
    """How many binaries the full encoding of :func:`solve_full` has, without building it (the walk
    stops once the count passes ``limit``: then some count above it)."""
    return full_binary_mix(problem, others, limit)[0]
