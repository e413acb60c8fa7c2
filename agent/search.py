"""The lazy MILP loop of Algorithm 5 with Algorithms 6-8, in two modes.

``exact`` is the dissertation as written: every critical leaf becomes its
constraint (rows to reach, face binaries to avoid), every iteration solves
the MILP, an infeasible MILP yields an IIS of MTL constraints (elastic then
deletion filter; dynamics never relaxed), NF remembers it, the valuation with
memory steers away from it, and an all-(-inf) valuation backtracks (steps
11-20). Complete; optimal for specs with only ``&`` and ``G`` (Thm. 4.7, 4.8).

``fast`` keeps the same search over constraint sets but engineers each step:

* every avoid constraint is held by **one committed face** (one row), so each
  iteration is an LP re-solved from the last basis, not a branch-and-bound;
* the critical leaf brings along the violated leaves of the same proposition
  that its branch requires anyway (``agent.critical`` obligations): all such
  steps to reach; to avoid, the consecutive run of steps, held on one face
  chosen by LP among the faces that cross the set (so the straight segments
  between those samples stay out too);
* once the spec holds, a local search by LP moves the face switches along
  each run (a step takes its neighbour's face) while the cost drops;
* at a critical disjunction the best leaf of each branch (one per
  proposition) starts its own search; the branches advance best-first on
  their LP optimum (a lower bound) and the cheapest complete plan wins;
* when the held faces make the LP infeasible, the faces of the rows in the
  LP's IIS are freed (a small MILP), then those nearby, then all; only a set
  of constraints infeasible on every face goes to the exact IIS/NF machinery.
"""
from __future__ import annotations

import math
import time
from collections.abc import Generator, Hashable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from agent.backend import Solution, SolverSettings, new_model
from agent.evaluation import Evaluation
from agent.explain import explain_conflict, explain_exhausted, explain_unreachable
from agent.program import TrajectoryProgram
from agent.requirements import (
    AVOID, GUARD, HUB, REACH, SPEC, Point, Requirement, add_avoid_binaries, add_elastic_reach, add_face, add_reach,
    change_face, possible_faces, seconds, segment_points,
)
from spec.dynamics import Dynamics
from spec.errors import GeometryError, WireError
from spec.geometry import Polytope
from spec.messages import HubConstraint
from spec.mtl.ast import Formula
from spec.semantics import Leaf

#: robustness counts as reached within this (LP/MIP feasibility tolerances are 1e-7 / 1e-6)
ROBUSTNESS_TOL = 1e-5
#: an elastic variable above this is "stretched" (Alg. 8 step 16)
ELASTIC_TOL = 1e-6
#: how many nested critical disjunctions fast mode weighs by complete sub-plans
BRANCH_DEPTH = 1
#: fast repair: faces within this many steps of a conflict are freed together before all are
REPAIR_REACH = 3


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


@dataclass
class Counters:
    iterations: int = 0
    lp_solves: int = 0
    milp_solves: int = 0
    solver_s: float = 0.0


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


def _set_key(req: Requirement) -> tuple:
    """Which set a requirement keeps out of (or in): same rows, same set."""
    return (req.kind, req.normals.tobytes(), req.offsets.tobytes(), req.selector.tobytes(), req.size)


def _same_set(a: Requirement, b: Requirement) -> bool:
    return _set_key(a) == _set_key(b)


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
    key = ("hub", constraint.tag, index)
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
    return Requirement(("guard", step), AVOID, step, normals, np.full(2 * ny, d), selector, label, GUARD)


class LazySearch:
    """One agent's lazy MILP search state: the model, the enforced constraints, NF."""

    def __init__(self, problem: Problem, mode: str, counters: Counters | None = None,
                 branch_depth: int = BRANCH_DEPTH) -> None:
        self.problem = problem
        self.mode = mode
        self.counters = counters or Counters()
        self.branch_depth = branch_depth
        self.entries: list[Entry] = []
        #: constraints to enforce at the next run (the hub's), before the loop starts
        self.pending: list[Requirement] = []
        self.nf: list[frozenset[Hashable]] = []
        self.conflicts: list[tuple[Requirement, ...]] = []
        self.program = self._new_program()
        self.solution: Solution | None = None
        self.best: Outcome | None = None
        self.best_value = -math.inf
        self._settled = False  # fast: faces at a local optimum since the last change
        self._dead_end: Leaf | None = None  # the leaf of the last valuation (named if nothing else explains)
        self._margin_sets: tuple[Mapping[str, Polytope], dict[str, Polytope], dict[str, Polytope]] | None = None

    # ------------------------------------------------------------------ model
    def _new_program(self) -> TrajectoryProgram:
        p = self.problem
        program = TrajectoryProgram(new_model(p.settings), p.dynamics, p.start, p.horizon, p.cost_weights,
                                    p.workspace)
        if p.frozen is not None:
            program.freeze(*p.frozen)
        return program

    @property
    def anchor(self) -> int:
        """The step whose state is given: 0, or the current step in receding horizon."""
        return 0 if self.problem.frozen is None else self.problem.frozen[0]

    @property
    def first_free_step(self) -> int:
        """The first step the plan can still move (the anchor itself once receding)."""
        return 0 if self.problem.frozen is None else self.anchor + 1

    def _encode(self, program: TrajectoryProgram, req: Requirement, face: int | None) -> None:
        if req.kind == REACH:
            add_reach(program, req)
        elif face is not None:
            add_face(program, req, face)
        else:
            add_avoid_binaries(program, req)

    def add(self, req: Requirement, face: int | None = None) -> None:
        self._settled = False
        model = self.program.model
        self.entries.append(Entry(req, face, model.num_cols, model.num_rows))
        self._encode(self.program, req, face)

    def _rewind(self, index: int) -> list[Entry]:
        """Cut the model back to before entry ``index``; returns the entries cut off."""
        cut = self.entries[index:]
        if cut:
            self.program.model.truncate(cut[0].cols, cut[0].rows)
        del self.entries[index:]
        return cut

    def _replay(self, entries: Sequence[Entry]) -> None:
        for e in entries:
            self.add(e.req, e.face)

    def remove(self, key: Hashable) -> None:
        """Take one enforced constraint out (the later ones are re-added behind it)."""
        index = next((i for i, e in enumerate(self.entries) if e.req.key == key), None)
        if index is not None:
            self._replay(self._rewind(index)[1:])

    def set_faces(self, faces: Mapping[Hashable, int | None]) -> None:
        """Re-encode the avoid entries named in ``faces`` (None = binaries), keeping the order.

        A committed face turned to another is changed in place (one row);
        anything else re-adds the entries from the first one concerned.
        """
        self._settled = False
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
        for e in self._rewind(index):
            self.add(e.req, rest[e.req.key] if e.req.key in rest else e.face)

    def rebuild(self) -> None:
        """A fresh model with the same entries (after the problem changed)."""
        entries = self.entries
        self.entries = []
        self.program = self._new_program()
        self._replay(entries)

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
        c.solver_s += sol.seconds
        if sol.integer:
            c.milp_solves += 1
        else:
            c.lp_solves += 1
        self.solution = sol
        return sol

    def _coast(self) -> Solution | None:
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

    # ------------------------------------------------------------------ the loop
    def run(self, deadline: float | None) -> Outcome:
        """Algorithm 5 from the current constraint set until feasible, infeasible or the deadline."""
        steps = self.steps(deadline)
        while True:
            try:
                next(steps)
            except StopIteration as done:
                return done.value

    def steps(self, deadline: float | None) -> Generator[float, None, Outcome]:
        """:meth:`run` one iteration at a time: yields the LP optimum (a bound) before each new constraint."""
        sol = self._coast() if not self.entries else None
        if sol is None:
            sol = self.solve(deadline)
        while self.pending and sol.status == "optimal":  # hub constraints (fast: faces chosen by LP)
            sol = self._add_batch([self.pending.pop(0)], sol.x, deadline)
        if self.pending:  # one made the model infeasible: hold the rest as they come, the loop repairs
            for req in self.pending:
                self.add(req, None if self.mode == "exact" or req.kind == REACH else 0)
            self.pending = []
            sol = self.solve(deadline)
        while True:
            if sol.status == "timeout" or (deadline is not None and time.monotonic() >= deadline):
                return self._timeout(sol)
            if sol.status == "infeasible":
                verdict = self._infeasible(deadline)
                if verdict is not None:
                    return verdict
                sol = self.solution
                continue
            x = sol.x
            self.counters.iterations += 1
            ev = self.evaluate(x)
            value = ev.value()
            self._remember(x, value)
            if value >= -ROBUSTNESS_TOL:
                guards = self.guard_violations(x)
                if not guards:
                    if self.mode == "fast" and not self._settled and self._improve_faces(deadline):
                        sol = self.solution
                        continue
                    return Outcome("feasible", x)
                sol = self._add_batch(guards, x, deadline)
                continue
            step = self._critical(ev)
            if step is None:  # valuation -inf: every extension is in NF (steps 11-20)
                verdict = self._backtrack()
                if verdict is not None:
                    return verdict
                sol = self.solve(deadline)
                continue
            batch, alternatives = step
            if alternatives and self.branch_depth > 0:
                outcome = self._weigh([batch] + alternatives, x, deadline)
                if outcome is not None:
                    return outcome
            yield sol.objective
            sol = self._add_batch(batch, x, deadline)

    def _remember(self, x: np.ndarray, value: float) -> None:
        """Keep the iterate closest to meeting the spec (latest among equals)."""
        if self.best is None or value >= self.best_value:
            self.best, self.best_value = Outcome("timeout", x), value

    def _timeout(self, sol: Solution) -> Outcome:
        if sol.x is not None:
            self._remember(sol.x, self.evaluate(sol.x).value())
        best = self.best
        return Outcome("timeout", None if best is None else best.x,
                       "the time budget ran out before the plan met its specification")

    def _critical(self, ev: Evaluation) -> tuple[list[Requirement], list[list[Requirement]]] | None:
        """The constraint(s) to add next and (fast) the alternatives worth weighing; None if -inf.

        Exact: the critical leaf of the valuation with memory (Prop. 4.6), alone.
        Fast: with the violated obligations of its branch on the same proposition.
        """
        p = self.problem
        blocked = self.blocked()
        path = ev.valuation(blocked)
        self._dead_end = path.leaf
        if path.value == -math.inf or path.leaf is None:
            return None
        active = self.keys
        leaf = path.leaf
        if leaf in active:  # numerically "violated" by a held constraint: take the worst real violation
            worst = ev.path()
            if worst.leaf is None or worst.leaf in active:
                return None
            leaf = worst.leaf
        if self.mode == "exact":
            return [spec_requirement(p, leaf)], []

        def violated(o: Leaf) -> bool:
            return ev.leaf(o.prop, o.agent, o.negated, o.segment)[o.step] < 0

        same = {o.step for o in path.obligations
                if (o.prop, o.negated, o.agent, o.segment) == (leaf.prop, leaf.negated, leaf.agent, leaf.segment)
                and o not in active and o not in blocked and violated(o)}
        steps = {leaf.step}
        if leaf.negated:  # the consecutive run of violating steps around the critical one
            for direction in (-1, 1):
                k = leaf.step + direction
                while k in same:
                    steps.add(k)
                    k += direction
        else:
            steps |= same
        batch = [spec_requirement(p, Leaf(k, leaf.prop, leaf.negated, leaf.agent, leaf.segment)) for k in sorted(steps)]
        alternatives: list[list[Requirement]] = []
        seen = {(leaf.prop, leaf.negated)}
        for alt in sorted(path.alternatives, key=lambda a: -a.value):
            group = (alt.leaf.prop, alt.leaf.negated)
            if group in seen or alt.leaf in active or alt.leaf in blocked or alt.leaf.step < self.first_free_step:
                continue
            seen.add(group)
            alternatives.append([spec_requirement(p, alt.leaf)])
        return batch, alternatives

    # ------------------------------------------------------------------ adding constraints
    def _add_batch(self, batch: list[Requirement], x: np.ndarray, deadline: float | None) -> Solution:
        """Enforce ``batch`` (exact: as written; fast: rows, faces chosen by LP lookahead)."""
        if self.mode == "exact" or batch[0].kind == REACH:
            for r in batch:
                self.add(r)
            return self.solve(deadline)
        if batch[0].source == GUARD:  # keep going the way the plan goes
            states = self.program.states(x)
            for r in batch:
                self.add(r, r.best_face(states))
            return self.solve(deadline)
        return self._add_run(batch, x, deadline)

    def _add_run(self, run: list[Requirement], x: np.ndarray, deadline: float | None) -> Solution:
        """Fast: hold a run of consecutive avoid steps outside one polytope, on one face.

        The face is the cheapest by LP among the usable ones. When the path goes
        through the set (the free samples right before and after the run are
        outside opposite faces, normals more than 120 degrees apart), holding the
        whole run on one of those two means waiting or rushing, which only
        defers the crossing: they are tried only if no other face works. (A path
        that clips a corner leaves by an adjacent face, which stays a candidate.) :meth:`_improve_faces` later moves
        the run's ends to their neighbours' faces where that is cheaper.
        """
        states = self.program.states(x)
        held = {e.req.step for e in self.entries if _same_set(e.req, run[0])}
        sides = [run[0].best_face(states, k) for k in (run[0].step - 1, run[-1].step + 1)
                 if self.first_free_step <= k <= self.problem.horizon and k not in held]
        normals = run[0].normals
        through = run[0].source == SPEC and len(sides) == 2 and normals[sides[0]] @ normals[sides[1]] < -0.5
        deferring = set(sides) if through else set()
        usable = set.intersection(*(set(possible_faces(self.program, r)) for r in run))
        best: tuple[int, Solution] | None = None
        # the face needing the smallest push goes last: when it wins, its rows stay in unsolved again
        push = {f: sum(max(0.0, r.margins(states)[f]) for r in run) for f in usable}
        for faces in (sorted(usable - deferring, key=lambda f: -push[f]), sorted(usable & deferring, key=lambda f: -push[f])):
            for i, face in enumerate(faces):
                start = len(self.entries)
                for r in run:
                    self.add(r, face)
                trial = self.solve(deadline)
                if trial.status == "optimal" and (best is None or trial.objective < best[1].objective - 1e-9):
                    best = (face, trial)
                if i < len(faces) - 1 or best is None or best[0] != face:
                    self._rewind(start)  # the last trial stays in when it is the best
            if best is not None:
                break
        if best is None:  # no face works with the faces held so far: hold the nearest one, infeasible
            for r in run:
                self.add(r, max(usable, key=lambda f: -push[f]) if usable else 0)
            return self.solve(deadline)
        if self.entries and self.entries[-1].req is run[-1] and self.entries[-1].face == best[0]:
            self.solution = best[1]
            return best[1]
        for r in run:
            self.add(r, best[0])
        return self.solve(deadline)

    def _improve_faces(self, deadline: float | None) -> bool:
        """Local search on the committed faces by LP: move face switches along each chain.

        A chain is the steps held outside one set. Moves: a step next to a face
        switch takes its neighbour's face; a chain end takes the face its free
        neighbour sample is outside of. A move is kept when the LP optimum
        drops. Returns whether anything improved.
        """
        sol = self.solution
        improved = False
        work = self._face_moves(None)
        tried: set[tuple[Hashable, int]] = set()
        rescan = False  # something improved since the last scan of every chain
        while work or rescan:
            if deadline is not None and time.monotonic() >= deadline:
                break
            if not work:  # a later move can make an earlier one pay: scan all chains again
                work, rescan = self._face_moves(None), False
                continue
            key, face = work.pop()
            entry = next((e for e in self.entries if e.req.key == key), None)
            if entry is None or entry.face is None or entry.face == face or (key, face) in tried:
                continue
            tried.add((key, face))
            if face not in possible_faces(self.program, entry.req):
                continue
            old = entry.face
            self.set_faces({key: face})
            trial = self.solve(deadline)
            if trial.status == "optimal" and trial.objective < sol.objective - 1e-7 * max(1.0, abs(sol.objective)):
                sol, improved, rescan = trial, True, True
                tried = {(key, old)}
                work.extend(self._face_moves(entry.req))
            else:
                self.set_faces({key: old})
                self.solution = sol
        self._settled = True
        return improved

    def _face_moves(self, around: Requirement | None) -> list[tuple[Hashable, int]]:
        """Candidate (entry, face) moves, at every switch and chain end (or only next to ``around``)."""
        states = self.program.states(self.solution.x)
        duals = self.solution.duals
        chains: dict[tuple, dict[int, Entry]] = {}
        for e in self.entries:
            if e.face is not None and e.req.source != GUARD:
                chains.setdefault(_set_key(e.req), {})[e.req.step] = e
        moves = []
        for chain in chains.values():
            for k, e in chain.items():
                if around is not None and (not _same_set(e.req, around) or abs(k - around.step) > 1):
                    continue
                if duals is not None and np.abs(duals[e.rows:e.rows + e.req.size]).max() <= 1e-9:
                    continue  # a face that does not bind: trading it for another cannot lower the cost
                for j in (k - 1, k + 1):
                    if j in chain:
                        if chain[j].face != e.face:
                            moves.append((e.req.key, chain[j].face))
                    elif self.first_free_step <= j <= self.problem.horizon:
                        moves.append((e.req.key, e.req.best_face(states, j)))
        return moves

    def _commit_faces(self, x: np.ndarray, keys: set[Hashable] | None = None) -> None:
        """Hold each avoid entry (in ``keys``, or all) on the face the solution ``x`` uses."""
        states = self.program.states(x)
        faces = {e.req.key: e.req.best_face(states) for e in self.entries
                 if e.req.kind == AVOID and (keys is None or e.req.key in keys)}
        self.set_faces(faces)

    def _repair(self, deadline: float | None) -> tuple[bool, list[Requirement] | None]:
        """Fast mode, the LP on the held faces is infeasible: change faces before blaming the constraints.

        The rows of the LP's irreducible infeasible subsystem point at the
        suspects; their faces alone are freed (a small MILP, the others stay
        held) and re-committed from its solution. If that fails and the
        suspects cannot hold together on any faces, they are where the IIS is
        (returned); otherwise every face is freed. Returns (repaired, suspects).
        """
        rows = self.program.model.conflict_rows()
        suspects: list[Entry] = []
        if rows:
            hit = set(rows)
            ends = [e.rows for e in self.entries[1:]] + [self.program.model.num_rows]
            suspects = [e for e, end in zip(self.entries, ends) if any(r in hit for r in range(e.rows, end))]
        free = {e.req.key: None for e in suspects if e.face is not None}
        if free:
            self.set_faces(free)
            sol = self.solve(deadline)
            if sol.status == "optimal":
                self._commit_faces(sol.x, set(free))
                return self.solve(deadline).status == "optimal", None
            if sol.status == "infeasible" and self._elastic([e.req for e in suspects], [], deadline)[0].status == "infeasible":
                return False, [e.req for e in suspects]
            near = {e.req.step for e in suspects}
            wider = {e.req.key: None for e in self.entries
                     if e.face is not None and any(abs(e.req.step - k) <= REPAIR_REACH for k in near)}
            self.set_faces(wider)
            sol = self.solve(deadline)
            if sol.status == "optimal":
                self._commit_faces(sol.x, set(wider) | set(free))
                return self.solve(deadline).status == "optimal", None
        sol = self._release_faces(deadline)
        return sol is not None and sol.status == "optimal", None

    def _release_faces(self, deadline: float | None) -> Solution | None:
        """Fast mode, LP infeasible: free every committed face; re-commit if the MILP is feasible."""
        committed = {e.req.key: None for e in self.entries if e.face is not None}
        if not committed:
            return None
        self.set_faces(committed)
        sol = self.solve(deadline)
        if sol.status == "optimal":
            self._commit_faces(sol.x)
            return self.solve(deadline)
        return sol

    # ------------------------------------------------------------------ infeasibility
    def _infeasible(self, deadline: float | None) -> Outcome | None:
        """HandleInfeasibility (Alg. 7); None when the model is feasible again."""
        among = None
        if self.mode == "fast":
            repaired, among = self._repair(deadline)
            if repaired:
                return None
        if deadline is not None and time.monotonic() >= deadline:
            return self._timeout(self.solution)
        conflict = self.iis(deadline, among)
        if conflict is None:
            return self._timeout(self.solution)
        if not conflict:  # nothing to blame but the dynamics, the bounds and the start
            return self._verdict([], dynamics=True)
        self.nf.append(frozenset(r.key for r in conflict))
        self.conflicts.append(tuple(conflict))
        removable = [r for r in conflict if r.source == SPEC]
        if not removable:
            return self._verdict([conflict])
        self.remove(removable[-1].key)
        self.solve(deadline)
        return None

    def _backtrack(self) -> Outcome | None:
        """Steps 11-20: NF gets the current set, the last spec constraint goes; empty T: infeasible."""
        self.nf.append(frozenset(self.keys))
        spec_entries = [e for e in self.entries if e.req.source == SPEC]
        if not spec_entries:
            return self._verdict(self.conflicts)
        self.remove(spec_entries[-1].req.key)
        return None

    def _verdict(self, conflicts: Sequence[Sequence[Requirement]], dynamics: bool = False) -> Outcome:
        """The final "infeasible", explained by the conflicts found (or what is left to blame)."""
        p = self.problem
        start = p.start if p.frozen is None else p.frozen[1][-1]
        dt = p.dynamics.dt
        if dynamics:
            text = explain_unreachable(start, self.anchor, dt)
        elif len(conflicts) == 1:
            text = "infeasible: " + explain_conflict(conflicts[0], start, self.anchor, dt)
        elif conflicts:
            text = explain_exhausted(conflicts, start, self.anchor, dt)
        elif self._dead_end is not None and self._dead_end.prop not in p.regions:
            text = (f"infeasible: the specification needs region '{self._dead_end.prop}' "
                    f"('{spec_requirement(p, self._dead_end).label}'), which does not exist")
        else:
            text = "infeasible: the specification cannot hold on any trajectory (it is false by itself)"
        return Outcome("infeasible", None, text)

    def iis(self, deadline: float | None, among: Sequence[Requirement] | None = None) -> list[Requirement] | None:
        """GetIIS (Alg. 8) over the enforced constraints (or a subset known infeasible):
        elastic filter, then deletion filter."""
        reqs = [e.req for e in self.entries] if among is None else list(among)
        forced: list[Requirement] = []
        while True:
            relaxed = [r for r in reqs if r not in forced]
            sol, slacks = self._elastic(forced, relaxed, deadline)
            if sol.status == "infeasible":
                break
            if sol.status != "optimal":
                return None
            stretched = [r for r, s in zip(relaxed, slacks) if s > ELASTIC_TOL]
            if not stretched:
                return None  # everything holds together after all: a numerical hiccup
            forced.extend(stretched)
        forced.sort(key=reqs.index)
        members = list(forced)
        for r in list(members):
            rest = [m for m in members if m is not r]
            sol, _ = self._elastic(rest, [], deadline)
            if sol.status == "infeasible":
                members = rest
            elif sol.status != "optimal":
                return None
        return members

    def _elastic(self, forced: Sequence[Requirement], relaxed: Sequence[Requirement],
                 deadline: float | None) -> tuple[Solution, list[float]]:
        """min sum of elastic variables, ``forced`` held exactly, ``relaxed`` stretchable (eq. 4.5-4.6)."""
        program = self._new_program()
        model = program.model
        model.set_objective(np.zeros(model.num_cols))
        for r in forced:
            self._encode(program, r, None)
        elastic = model.add_columns(np.zeros(len(relaxed)), np.full(len(relaxed), math.inf), np.ones(len(relaxed)))
        for r, e in zip(relaxed, elastic):
            if r.kind == REACH:
                add_elastic_reach(program, r, int(e))
            else:
                add_avoid_binaries(program, r, elastic=int(e))
        limit = None if deadline is None else max(deadline - time.monotonic(), 1e-3)
        sol = model.solve(limit)
        self.counters.solver_s += sol.seconds
        self.counters.milp_solves += 1
        slacks = [] if sol.x is None else sol.x[elastic].tolist()
        return sol, slacks

    # ------------------------------------------------------------------ weighing disjunctions
    def fork(self) -> "LazySearch":
        """A copy of this search (same constraints and NF) that weighs no further disjunctions."""
        child = LazySearch(self.problem, self.mode, self.counters, self.branch_depth - 1)
        child.nf = list(self.nf)
        child.conflicts = list(self.conflicts)
        child._replay(self.entries)
        return child

    def _weigh(self, candidates: list[list[Requirement]], x: np.ndarray, deadline: float | None) -> Outcome | None:
        """Best-first over the branches of a critical disjunction; adopt the cheapest complete plan.

        Each candidate's search advances only while its LP optimum (a lower
        bound on its final cost: constraints only pile up) is the lowest of all;
        a branch whose bound reaches the cheapest complete plan is dropped.
        """
        live: list[tuple[LazySearch, Generator[float, None, Outcome]]] = []
        bound: dict[int, float] = {}
        for batch in candidates:
            child = self.fork()
            sol = child._add_batch(batch, x, deadline)
            live.append((child, child.steps(deadline)))
            bound[id(child)] = sol.objective if sol.status == "optimal" else -math.inf
        best: tuple[float, LazySearch, Outcome] | None = None
        while live:
            if deadline is not None and time.monotonic() >= deadline:
                break
            live.sort(key=lambda c: bound[id(c[0])])
            child, steps = live[0]
            if best is not None and bound[id(child)] >= best[0] - 1e-9:
                break  # every open branch costs at least as much as the best plan
            try:
                bound[id(child)] = next(steps)
            except StopIteration as done:
                live.pop(0)
                outcome = done.value
                self.nf.extend(g for g in child.nf if g not in self.nf)
                if outcome.status == "infeasible":  # the child's search is complete: so is the verdict
                    return outcome
                if outcome.status == "feasible":
                    cost = child.solution.objective
                    if best is None or cost < best[0]:
                        best = (cost, child, outcome)
        if best is None:
            return None
        _, winner, outcome = best
        self.program, self.entries, self.solution = winner.program, winner.entries, winner.solution
        self.conflicts = winner.conflicts
        return outcome
