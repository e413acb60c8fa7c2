"""What one agent's lazy search knows, shared by both strategies (fast and exact) and the loop.

* :class:`Problem`: everything fixed about the planning problem;
* the constructors of the MTL, hub and guard constraints (GetMTLconstraints);
* :class:`SearchState`: the enforced requirements in order (each with where
  its columns/rows start and, fast, its committed face), the MILP program
  they are encoded in, NF (the constraint sets known infeasible), the
  conflicts found, and the rewind that cuts the model back to an entry;
* :class:`Strategy`: the few questions the loop of :mod:`agent.search` asks a
  strategy (:mod:`agent.lazy_exact`, :mod:`agent.lazy_fast`).
"""
from __future__ import annotations

import math
import time
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from agent.backend import Solution, SolverSettings, new_model
from agent.critical import CriticalPath
from agent.evaluation import Evaluation
from agent.program import TrajectoryProgram
from agent.requirements import (
    AVOID,
    GUARD,
    HUB,
    REACH,
    SPEC,
    GuardKey,
    HubKey,
    Point,
    Requirement,
    RequirementKey,
    add_avoid_binaries,
    add_face,
    add_reach,
    change_face,
    seconds,
    segment_points,
)
from spec.dynamics import Dynamics
from spec.errors import GeometryError, WireError
from spec.geometry import Polytope
from spec.messages import HubConstraint
from spec.mtl.ast import Formula
from spec.semantics import Leaf

#: robustness counts as reached within this (LP/MIP feasibility tolerances are 1e-7 / 1e-6)
ROBUSTNESS_TOL = 1e-5


@dataclass
class Entry:
    """An enforced requirement, where its columns/rows start, and (fast) its committed face."""

    req: Requirement
    face: int | None
    cols: int
    rows: int


@dataclass
class Outcome:
    """What one run of the loop ended with."""

    status: str
    x: np.ndarray | None
    explanation: str | None = None
    #: which method produced it: "fast" or "exact" (the lazy search), "improvement-milp" (fast mode's
    #: polish, see agent.improve), "full" (the full encoding: a small or choice-heavy problem, from the
    #: search's plan, or fast mode's decision after a conflict or a stall)
    method: str = ""
    #: the cost is proven optimal (within the MIP gap), not just locally
    optimal: bool = False


@dataclass
class Counters:
    iterations: int = 0
    lp_solves: int = 0
    milp_solves: int = 0


@dataclass
class Problem:
    """Everything fixed about one agent's planning problem."""

    dynamics: Dynamics
    start: np.ndarray
    formula: Formula | None
    regions: Mapping[str, Polytope]
    horizon: int
    rho: float
    cost_weights: np.ndarray
    settings: SolverSettings
    workspace: Polytope | None = None
    guard: float | None = None
    frozen: tuple[int, np.ndarray, np.ndarray] | None = None  # (step, executed states, past inputs)
    continuous: bool = True  # constraints hold over each step's motion (DESIGN.md §7), not only at samples
    quadratic: bool = True  # that motion is the flat unicycle's Bezier curve (else the straight segment)


def set_key(req: Requirement) -> tuple:
    """Which set a requirement keeps out of (or in): same rows, same set."""
    return req.set_identity


def same_set(a: Requirement, b: Requirement) -> bool:
    return set_key(a) == set_key(b)


def _free(problem: Problem, points: tuple[Point, ...]) -> tuple[Point, ...]:
    """Receding horizon: the segment from the measured state keeps only its free point(s) (its start and
    first control point are the robot's; a drifted robot may have them inside a margin already)."""
    if problem.frozen is None:
        return points
    anchor = problem.frozen[0]
    return tuple(p for p in points if p.step > anchor) if points and points[0].step == anchor else points


def spec_requirement(problem: Problem, leaf: Leaf) -> Requirement:
    """The constraint of a critical leaf (GetMTLconstraints): shrunk set to reach, bloated to avoid."""
    dt = problem.dynamics.dt
    region = problem.regions.get(leaf.prop)
    kind = AVOID if leaf.negated else REACH
    verb = "stay out of" if leaf.negated else "be in"
    when = (f"from {seconds(leaf.step, dt)} to {seconds(leaf.step + 1, dt)}" if leaf.segment
            else f"at {seconds(leaf.step, dt)}")
    label = f"{verb} {leaf.prop} {when}"
    C = problem.dynamics.C
    points = _free(problem, segment_points(problem.dynamics, leaf.step, problem.quadratic)) if leaf.segment else ()
    if region is None:  # a region that does not exist: 0 <= -1 (reach, impossible), 0 >= -1 (avoid, always)
        normals = np.zeros((1, C.shape[0]))
        offsets = np.array([-1.0])
        return Requirement(leaf, kind, leaf.step, normals, offsets, C, label + f" ({leaf.prop} does not exist)",
                           SPEC, points)
    offsets = region.b + problem.rho if leaf.negated else region.b - problem.rho
    return Requirement(leaf, kind, leaf.step, region.A, offsets, C, label, SPEC, points)


def hub_requirement(problem: Problem, constraint: HubConstraint, index: int) -> Requirement:
    """A hub constraint with the margin applied here (shrunk to reach, bloated to avoid)."""
    poly = constraint.polytope
    avoid = constraint.kind == "avoid"
    offsets = poly.b + problem.rho if avoid else poly.b - problem.rho
    key = HubKey("hub", constraint.tag, index)
    points: tuple[Point, ...] = ()
    if constraint.segment:  # over the step's motion, the set following the other robot's control points
        shifts = constraint.shifts
        base = segment_points(problem.dynamics, int(constraint.step), problem.quadratic)
        if shifts is not None and len(shifts) != len(base):
            raise WireError(f"hub constraint {constraint.label!r}: {len(shifts)} shifted points for a motion "
                            f"with {len(base)} control points per step")
        points = _free(problem, tuple(Point(p.step, p.selector, None if shifts is None else shifts[m])
                                      for m, p in enumerate(base)))
    return Requirement(key, AVOID if avoid else REACH, int(constraint.step), poly.A, offsets,
                       problem.dynamics.C, constraint.label, HUB, points)


def guard_requirement(problem: Problem, step: int) -> Requirement:
    """``!(|vx| <= d & |vy| <= d)`` at ``step`` (DESIGN.md §4) on the velocity states."""
    d = problem.guard
    dyn = problem.dynamics
    ny = dyn.ny
    selector = np.hstack([np.zeros((ny, dyn.nx - ny)), np.eye(ny)])
    normals = np.vstack([np.eye(ny), -np.eye(ny)])
    label = f"keep moving at {seconds(step, dyn.dt)} (speed above {d:g} on some axis)"
    return Requirement(GuardKey("guard", step), AVOID, step, normals, np.full(2 * ny, d), selector, label, GUARD)


def new_program(problem: Problem) -> TrajectoryProgram:
    """``min J(u)`` under the dynamics from the start (and the executed past, receding), no constraint yet."""
    p = problem
    program = TrajectoryProgram(new_model(p.settings), p.dynamics, p.start, p.horizon, p.cost_weights, p.workspace)
    if p.frozen is not None:
        program.freeze(*p.frozen)
    return program


def _search_program(problem: Problem) -> TrajectoryProgram:
    """:func:`new_program` for a search, its first LP started from the coasting plan's basis."""
    program = new_program(problem)
    program.start_coasting()
    return program


def encode(program: TrajectoryProgram, req: Requirement, face: int | None) -> None:
    """Reach: its rows; avoid: the rows of one face, or (None) its face binaries."""
    if req.kind == REACH:
        add_reach(program, req)
    elif face is not None:
        add_face(program, req, face)
    else:
        add_avoid_binaries(program, req)


class SearchState:
    """The enforced constraints of one lazy search, the program they are encoded in, NF and its conflicts.

    Entries are kept in the order they were added; the model is rewound to an
    entry (its columns and rows cut off) and the later entries replayed to take
    one out or re-encode it.
    """

    def __init__(self, problem: Problem, counters: Counters | None = None) -> None:
        self.problem = problem
        self.counters = counters or Counters()
        self.entries: list[Entry] = []
        #: constraints to enforce at the next run (the hub's), before the loop starts
        self.pending: list[Requirement] = []
        self.nf: list[frozenset[Hashable]] = []
        self.conflicts: list[tuple[Requirement, ...]] = []
        self.program = _search_program(problem)
        self.solution: Solution | None = None
        #: the faces are at a local optimum since the last change (fast)
        self.settled = False
        #: a weighed disjunction was cut with branches still open: the plan's choice there is heuristic
        self.open_choice = False
        #: the leaf of the last valuation (named if nothing else explains an infeasible verdict)
        self.dead_end: Leaf | None = None
        self._margin_sets: tuple[Mapping[str, Polytope], dict[str, Polytope], dict[str, Polytope]] | None = None

    def copy(self) -> SearchState:
        """Another state with the same constraints (a fresh model), NF and conflicts, sharing the counters."""
        other = SearchState(self.problem, self.counters)
        other.nf = list(self.nf)
        other.conflicts = list(self.conflicts)
        other.replay(self.entries)
        return other

    def adopt(self, other: SearchState) -> None:
        """Take over ``other``'s model, entries, solution and conflicts (a branch that won)."""
        self.program, self.entries, self.solution = other.program, other.entries, other.solution
        self.conflicts = other.conflicts

    # ------------------------------------------------------------------ steps
    @property
    def anchor(self) -> int:
        """The step whose state is given: 0, or the current step in receding horizon."""
        return 0 if self.problem.frozen is None else self.problem.frozen[0]

    @property
    def first_free_step(self) -> int:
        """The first step the plan can still move (the anchor itself once receding)."""
        return 0 if self.problem.frozen is None else self.anchor + 1

    # ------------------------------------------------------------------ entries
    def add(self, req: Requirement, face: int | None = None) -> None:
        self.settled = False
        model = self.program.model
        self.entries.append(Entry(req, face, model.num_cols, model.num_rows))
        encode(self.program, req, face)

    def rewind(self, index: int) -> list[Entry]:
        """Cut the model back to before entry ``index``; returns the entries cut off."""
        cut = self.entries[index:]
        if cut:
            self.program.model.truncate(cut[0].cols, cut[0].rows)
        del self.entries[index:]
        return cut

    def replay(self, entries: Sequence[Entry]) -> None:
        for e in entries:
            self.add(e.req, e.face)

    def remove(self, key: Hashable) -> None:
        """Take one enforced constraint out (the later ones are re-added behind it)."""
        index = next((i for i, e in enumerate(self.entries) if e.req.key == key), None)
        if index is not None:
            self.replay(self.rewind(index)[1:])

    def set_faces(self, faces: Mapping[RequirementKey, int | None]) -> None:
        """Re-encode the avoid entries named in ``faces`` (None = binaries), keeping the order.

        A committed face turned to another is changed in place (one row);
        anything else re-adds the entries from the first one concerned.
        """
        self.settled = False
        rest = dict(faces)
        for e in self.entries:
            new = rest.get(e.req.key, -1)
            if new is not None and new != -1 and e.face is not None:
                if new != e.face:
                    change_face(self.program, e.req, e.rows, e.face, new)
                    e.face = new
                del rest[e.req.key]
        index = next((i for i, e in enumerate(self.entries) if e.req.key in rest), None)
        if index is None:
            return
        for e in self.rewind(index):
            self.add(e.req, rest.get(e.req.key, e.face))

    def rebuild(self) -> None:
        """A fresh model with the same entries (after the problem changed)."""
        entries = self.entries
        self.entries = []
        self.program = _search_program(self.problem)
        self.replay(entries)

    @property
    def keys(self) -> set[Hashable]:
        return {e.req.key for e in self.entries}

    @property
    def binaries(self) -> int:
        """Face binaries the lazy MILP holds for its avoid constraints (committed or not)."""
        return sum(e.req.faces for e in self.entries if e.req.kind == AVOID)

    @property
    def constrained_steps(self) -> list[int]:
        """T of Algorithm 5: step 0 (the start) and every step with an enforced constraint."""
        return sorted({self.anchor} | {e.req.step for e in self.entries})

    # ------------------------------------------------------------------ solving
    def solve(self, deadline: float | None) -> Solution:
        model = self.program.model
        limit = None if deadline is None else deadline - time.monotonic()
        sol = model.solve(limit)
        c = self.counters
        if sol.integer:
            c.milp_solves += 1
        else:
            c.lp_solves += 1
            if sol.status == "optimal" and all(e.req.kind != AVOID for e in self.entries):
                self.program.relaxation = (frozenset(e.req.key for e in self.entries), sol)
        self.solution = sol
        return sol

    def coast(self) -> Solution | None:
        """MILP(J, C_sys) without a solve: zero input costs nothing, so coasting is optimal if allowed."""
        program = self.program
        x = program.coast()
        if x is None:
            return None
        self.solution = Solution("optimal", x, program.input_cost(x), 0.0, False)
        return self.solution

    # ------------------------------------------------------------------ evaluation
    def margin_sets(self) -> tuple[dict[str, Polytope], dict[str, Polytope]]:
        """The regions shrunk by rho (to be in) and bloated by rho (to stay out of); a region too
        small to shrink is left out (nothing can be inside it with the margin)."""
        regions = self.problem.regions
        if self._margin_sets is None or self._margin_sets[0] is not regions:
            rho = self.problem.rho
            shrunk = {}
            for name, region in regions.items():
                try:
                    shrunk[name] = region.shrink(rho)
                except GeometryError:
                    continue
            self._margin_sets = (regions, shrunk, {name: r.bloat(rho) for name, r in regions.items()})
        return self._margin_sets[1], self._margin_sets[2]

    def evaluate(self, x: np.ndarray) -> Evaluation:
        """The trajectory of ``x`` against the local spec (signed distances computed once)."""
        return Evaluation(self, self.program.states(x))

    def blocked(self) -> set[Leaf]:
        """Leaves whose constraint would complete a set in NF (valued ±inf, Def. 4.5)."""
        active = self.keys
        out: set[Leaf] = set()
        for group in self.nf:
            missing = group - active
            if len(missing) == 1:
                (key,) = missing
                if isinstance(key, Leaf):
                    out.add(key)
        return out

    def guard_violations(self, x: np.ndarray) -> list[Requirement]:
        p = self.problem
        if p.guard is None:
            return []
        states = self.program.states(x)
        held = self.keys
        out = []
        for k in range(max(1, self.first_free_step), p.horizon + 1):
            req = guard_requirement(p, k)
            if req.margins(states).min() > 1e-6 and req.key not in held:
                out.append(req)
        return out

    def critical_leaf(self, ev: Evaluation) -> tuple[Leaf, CriticalPath, set[Leaf]] | None:
        """The critical leaf of the valuation with memory (Prop. 4.6), its path and the blocked leaves;
        None when the valuation is -inf (every extension is in NF)."""
        blocked = self.blocked()
        path = ev.valuation(blocked)
        self.dead_end = path.leaf
        if path.value == -math.inf or path.leaf is None:
            return None
        active = self.keys
        leaf = path.leaf
        if leaf in active:  # numerically "violated" by a held constraint: take the worst real violation
            worst = ev.path()
            if worst.leaf is None or worst.leaf in active:
                return None
            leaf = worst.leaf
        return leaf, path, blocked


@dataclass
class Choice:
    """What to enforce next: a batch of requirements, and other batches worth weighing against it."""

    batch: list[Requirement]
    alternatives: list[list[Requirement]]


class Strategy(Protocol):
    """How a lazy search turns critical points into constraints (the loop of :mod:`agent.search` asks)."""

    #: the name reported with a plan ("fast" or "exact")
    name: str
    #: after dropped hub constraints or changed regions, start the search afresh (else keep the constraints)
    restarts_on_change: bool

    def choose(self, state: SearchState, ev: Evaluation) -> Choice | None:
        """What to enforce for the critical leaf of ``ev``; None when the valuation is -inf."""

    def enforce(self, state: SearchState, batch: list[Requirement], x: np.ndarray, deadline: float | None) -> Solution:
        """Add ``batch`` to the state (``x``: the current plan) and solve."""

    def hold(self, req: Requirement) -> int | None:
        """The face to hold ``req`` on when it is enforced without a solve (None: binaries)."""

    def repair(self, state: SearchState, deadline: float | None) -> tuple[bool, list[Requirement] | None]:
        """The model is infeasible: make it feasible without dropping constraints, if this strategy can.
        Returns (repaired, the requirements an IIS lies in, if known)."""

    def improve(self, state: SearchState, deadline: float | None) -> bool:
        """The plan meets the spec: lower its cost within the same constraints; whether it changed."""

    def begin(self, started: float) -> None:
        """A planning call starts (``time.monotonic()`` then): what the strategy decides is per call."""

    def decide(self, state: SearchState, deadline: float | None, conflict: bool = False,
               stall: bool = False) -> Outcome | None:
        """NF grew (``conflict``: by a conflict learnt on the search's own path, not a weighed branch's), or
        (``stall``) the model is infeasible on every face, before its IIS is looked for: settle the answer
        another way if the search looks stalled; None: the search goes on."""

    def polish(self, state: SearchState, outcome: Outcome, deadline: float | None, spent_s: float,
               plan_lps: int) -> Outcome:
        """The search's final outcome (``spent_s`` seconds in; ``plan_lps``: the LPs to its first plan that
        met the spec): a better plan or a proof, if there is time."""
