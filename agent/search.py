"""The lazy MILP loop of Algorithm 5 with Algorithms 6-8, in two modes.

``exact`` is the dissertation as written: every critical leaf becomes its
constraint (rows to reach, face binaries to avoid), every iteration solves
the MILP, an infeasible MILP yields an IIS of MTL constraints (elastic then
deletion filter; dynamics never relaxed), NF remembers it, the valuation with
memory steers away from it, and an all-(-inf) valuation backtracks (steps
11-20). Complete; optimal for specs with only ``&`` and ``G`` (Thm. 4.7, 4.8).

``fast`` keeps the same search but engineers each step:

* every avoid constraint is held by **one committed face** (one row), chosen
  by solving the LP with each usable face and keeping the cheapest, so each
  iteration is an LP warm-started from the last basis, not a branch-and-bound;
* the critical leaf brings along every violated leaf of the same proposition
  that its branch requires anyway (``agent.critical`` obligations): all such
  steps to reach, the consecutive run of steps to avoid, with one face for the
  run (so the straight segments between those samples stay out too);
* at a critical disjunction, the best leaf of each branch (per proposition) is
  followed to a complete plan and the cheapest plan wins;
* when the committed faces make the LP infeasible, the faces of the new run and
  then all faces are released to binaries (MILP) and re-committed from its
  solution; only if that MILP is infeasible does the exact IIS/NF machinery run.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from agent.backend import LinearModel, Solution, SolverSettings, new_model
from agent.critical import critical_path
from agent.explain import explain_conflict, explain_exhausted
from agent.program import TrajectoryProgram
from agent.requirements import (
    AVOID, GUARD, HUB, REACH, SPEC, Requirement, add_avoid_binaries, add_elastic_reach, add_face, add_reach,
    possible_faces, seconds,
)
from spec.dynamics import Dynamics
from spec.geometry import Polytope
from spec.mtl.ast import Formula, Prop
from spec.semantics import Leaf, critical, robustness, step_gaps, trajectory_leaves

#: robustness counts as reached within this (LP/MIP feasibility tolerances are 1e-7 / 1e-6)
ROBUSTNESS_TOL = 1e-5
#: an elastic variable above this is "stretched" (Alg. 8 step 16)
ELASTIC_TOL = 1e-6
#: how many nested critical disjunctions fast mode weighs by complete sub-plans
BRANCH_DEPTH = 1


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
    robustness: float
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


def spec_requirement(problem: Problem, leaf: Leaf) -> Requirement:
    """The constraint of a critical leaf (GetMTLconstraints): shrunk set to reach, bloated to avoid."""
    dt = problem.dynamics.dt
    region = problem.regions.get(leaf.prop)
    kind = AVOID if leaf.negated else REACH
    verb = "stay out of" if leaf.negated else "be in"
    label = f"{verb} {leaf.prop} at {seconds(leaf.step, dt)}"
    C = problem.dynamics.C
    if region is None:  # a region that does not exist: 0 <= -1 (reach, impossible), 0 >= -1 (avoid, always)
        normals = np.zeros((1, C.shape[0]))
        offsets = np.array([-1.0])
        return Requirement(leaf, kind, leaf.step, normals, offsets, C, label + f" ({leaf.prop} does not exist)", SPEC)
    offsets = region.b + problem.rho if leaf.negated else region.b - problem.rho
    return Requirement(leaf, kind, leaf.step, region.A, offsets, C, label, SPEC)


def hub_requirement(problem: Problem, constraint, index: int) -> Requirement:
    """A hub constraint (duck-typed HubConstraint) with the margin applied here."""
    poly = constraint.polytope
    avoid = constraint.kind == "avoid"
    offsets = poly.b + problem.rho if avoid else poly.b - problem.rho
    key = ("hub", constraint.tag, index)
    return Requirement(key, AVOID if avoid else REACH, int(constraint.step), poly.A, offsets,
                       problem.dynamics.C, constraint.label, HUB)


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
        self.nf: list[frozenset[Hashable]] = []
        self.conflicts: list[tuple[Requirement, ...]] = []
        self.program = self._new_program()
        self.solution: Solution | None = None
        self.best: Outcome | None = None
        self.best_value = -math.inf

    # ------------------------------------------------------------------ model
    def _new_program(self, model: LinearModel | None = None) -> TrajectoryProgram:
        p = self.problem
        program = TrajectoryProgram(model or new_model(p.settings), p.dynamics, p.start, p.horizon,
                                    p.cost_weights, p.workspace)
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
        index = next(i for i, e in enumerate(self.entries) if e.req.key == key)
        self._replay(self._rewind(index)[1:])

    def set_faces(self, faces: Mapping[Hashable, int | None]) -> None:
        """Re-encode the avoid entries named in ``faces`` (None = binaries), keeping the order."""
        index = next((i for i, e in enumerate(self.entries) if e.req.key in faces), None)
        if index is None:
            return
        cut = self._rewind(index)
        for e in cut:
            self.add(e.req, faces.get(e.req.key, e.face) if e.req.key in faces else e.face)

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

    def _try(self, reqs: Sequence[Requirement], face: int, deadline: float | None) -> Solution:
        """Solve with ``reqs`` held on ``face``, then take them back."""
        model = self.program.model
        cols, rows = model.num_cols, model.num_rows
        for r in reqs:
            add_face(self.program, r, face)
        sol = self.solve(deadline)
        model.truncate(cols, rows)
        return sol

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, x: np.ndarray) -> float:
        """``[[phi]](0) - rho`` on the original sets (``>= 0``: done).

        In receding horizon the executed steps are decided: a leaf there counts
        ``+inf`` if it held (without margin) and ``-inf`` if not.
        """
        p = self.problem
        if p.formula is None:
            return math.inf
        outputs = self.program.outputs(x)
        if p.frozen is None:
            return robustness(p.formula, outputs, p.regions) - p.rho
        n, leaves = self._leaves(outputs, scaled=False)
        return critical_path(p.formula, n, leaves).value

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

    def _leaves(self, outputs: np.ndarray, scaled: bool,
                blocked: set[Leaf] = frozenset()) -> tuple[int, Callable[[Prop, bool], np.ndarray]]:
        """Leaf values ``±Dist - rho`` (``/ R(k)`` when ``scaled``), ``±inf`` on blocked leaves
        (by their sign) and on executed steps (by the sign without margin)."""
        p = self.problem
        n, base, _ = trajectory_leaves(outputs, p.regions, p.rho)
        gaps = step_gaps(n, self.constrained_steps) if scaled else np.ones(n)
        by_leaf: dict[tuple[str, bool], list[int]] = {}
        for leaf in blocked:
            by_leaf.setdefault((leaf.prop, leaf.negated), []).append(leaf.step)
        decided = self.first_free_step

        def leaves(prop: Prop, negated: bool) -> np.ndarray:
            values, _ = base(prop, negated)
            out = values / gaps
            for k in by_leaf.get((prop.name, negated), ()):
                if 0 <= k < n:
                    out[k] = math.inf if values[k] > 0 else -math.inf
            out[:decided] = np.where(values[:decided] + p.rho >= 0, math.inf, -math.inf)
            return out

        return n, leaves

    def guard_violations(self, x: np.ndarray) -> list[Requirement]:
        p = self.problem
        if p.guard is None:
            return []
        states = self.program.states(x)
        out = []
        for k in range(max(1, self.first_free_step), p.horizon + 1):
            req = guard_requirement(p, k)
            if req.margins(states).min() > 1e-6 and req.key not in self.keys:
                out.append(req)
        return out

    # ------------------------------------------------------------------ the loop
    def run(self, deadline: float | None) -> Outcome:
        """Algorithm 5 from the current constraint set until feasible, infeasible or the deadline."""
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
            value = self.evaluate(x)
            self._remember(x, value)
            if value >= -ROBUSTNESS_TOL:
                guards = self.guard_violations(x)
                if not guards:
                    return Outcome("feasible", x, value + self.problem.rho)
                sol = self._add_batch(guards, x, deadline)
                continue
            step = self._critical(x)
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
            sol = self._add_batch(batch, x, deadline)

    def _remember(self, x: np.ndarray, value: float) -> None:
        """Keep the iterate closest to meeting the spec (latest among equals)."""
        if self.best is None or value >= self.best_value:
            self.best, self.best_value = Outcome("timeout", x, value + self.problem.rho), value

    def _timeout(self, sol: Solution) -> Outcome:
        if sol.x is not None:
            self._remember(sol.x, self.evaluate(sol.x))
        best = self.best
        return Outcome("timeout", None if best is None else best.x, -math.inf if best is None else best.robustness,
                       "the time budget ran out before the plan met its specification")

    def _critical(self, x: np.ndarray) -> tuple[list[Requirement], list[list[Requirement]]] | None:
        """The constraint(s) to add next and (fast) the alternatives worth weighing; None if -inf.

        Exact: the critical leaf of the valuation with memory (Prop. 4.6), alone.
        Fast: with the violated obligations of its branch on the same proposition.
        """
        p = self.problem
        outputs = self.program.outputs(x)
        blocked = self.blocked()
        n, leaves = self._leaves(outputs, scaled=True, blocked=blocked)
        path = critical_path(p.formula, n, leaves)
        if path.value == -math.inf or path.leaf is None:
            return None
        active = self.keys
        leaf = path.leaf
        if leaf in active:  # numerically "violated" by a held constraint: take the worst real violation
            worst = critical(p.formula, outputs, p.regions, margin=p.rho)
            if worst.leaf is None or worst.leaf in active:
                return None
            leaf = worst.leaf
        if self.mode == "exact":
            return [spec_requirement(p, leaf)], []
        _, plain = self._leaves(outputs, scaled=False)
        raw: dict[tuple[str, bool], np.ndarray] = {}

        def violated(o: Leaf) -> bool:
            key = (o.prop, o.negated)
            if key not in raw:
                raw[key] = plain(Prop(o.prop, o.agent), o.negated)
            return raw[key][o.step] < 0

        same = {o.step for o in path.obligations
                if (o.prop, o.negated, o.agent) == (leaf.prop, leaf.negated, leaf.agent)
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
        batch = [spec_requirement(p, Leaf(k, leaf.prop, leaf.negated, leaf.agent)) for k in sorted(steps)]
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
        usable = set.intersection(*(set(possible_faces(self.program, r)) for r in batch))
        best: tuple[float, int] | None = None
        for face in sorted(usable):
            trial = self._try(batch, face, deadline)
            if trial.status == "optimal" and (best is None or trial.objective < best[0] - 1e-9):
                best = (trial.objective, face)
        if best is not None:
            for r in batch:
                self.add(r, best[1])
            return self.solve(deadline)
        for r in batch:  # no single face works for the run: free its faces only
            self.add(r)
        sol = self.solve(deadline)
        if sol.status == "optimal":
            self._commit_faces(sol.x, {r.key for r in batch})
            return self.solve(deadline)
        return sol

    def _commit_faces(self, x: np.ndarray, keys: set[Hashable] | None = None) -> None:
        """Hold each avoid entry (in ``keys``, or all) on the face the solution ``x`` uses."""
        states = self.program.states(x)
        faces = {e.req.key: e.req.best_face(states) for e in self.entries
                 if e.req.kind == AVOID and (keys is None or e.req.key in keys)}
        self.set_faces(faces)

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
        if self.mode == "fast":
            sol = self._release_faces(deadline)
            if sol is not None and sol.status != "infeasible":
                return None
        if deadline is not None and time.monotonic() >= deadline:
            return self._timeout(self.solution)
        conflict = self.iis(deadline)
        if conflict is None:
            return self._timeout(self.solution)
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

    def _verdict(self, conflicts: Sequence[Sequence[Requirement]]) -> Outcome:
        p = self.problem
        first = self.first_free_step
        start_step = max(first - 1, 0)
        start = p.start if p.frozen is None else p.frozen[1][-1]
        if len(conflicts) == 1:
            text = "infeasible: " + explain_conflict(conflicts[0], start, start_step, p.dynamics.dt)
        else:
            text = explain_exhausted(conflicts, start, start_step, p.dynamics.dt)
        return Outcome("infeasible", None, -math.inf, text)

    def iis(self, deadline: float | None) -> list[Requirement] | None:
        """GetIIS (Alg. 8) over the enforced constraints: elastic filter, then deletion filter."""
        reqs = [e.req for e in self.entries]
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
        """Follow each candidate to a complete plan; adopt the cheapest feasible one."""
        results: list[tuple[float, LazySearch, Outcome]] = []
        for batch in candidates:
            child = self.fork()
            child._add_batch(batch, x, deadline)
            outcome = child.run(deadline)
            self.nf.extend(g for g in child.nf if g not in self.nf)
            if outcome.status == "infeasible":  # the child's search is complete: so is the verdict
                return outcome
            if outcome.status == "feasible":
                results.append((child.program.input_cost(outcome.x), child, outcome))
            if deadline is not None and time.monotonic() >= deadline:
                break
        if not results:
            return None
        _, winner, outcome = min(results, key=lambda r: r[0])
        self.program, self.entries, self.solution = winner.program, winner.entries, winner.solution
        self.conflicts = winner.conflicts
        return outcome
