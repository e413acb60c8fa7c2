"""Branch and bound over the committed faces: fast mode's optimality proof on conjunctive specs.

Fast mode holds every avoided set on one committed face, so its plan is the
optimum of one convex restriction ``LP(faces)``; another choice of faces (the
other side of an obstacle) can be cheaper. On a spec of the conjunctive
fragment (only ``&``, ``G`` and literals: Thm. 4.8's, where the
dissertation's lazy MILP is optimal) every requirement the search found must
hold in every plan, so the optimum over all face choices of the requirements
found, once it meets the whole spec, is the problem's optimum.

The bound: at a node some avoid entries hold an assigned face and the others
are *dropped* (their rows free), a relaxation, so ``LP(node)`` is a lower
bound of every plan below it. A node whose bound is not below the incumbent
is cut. Otherwise, if its plan is inside a dropped entry's set, the most
violated one is branched on, one child per usable face (the face the plan is
nearest to leaving by first); if it is outside every dropped set, its plan
meets the requirements found: checked against the spec (and the guard), it
is a new incumbent, or the critical leaf it violates is a new requirement (a
must in this fragment: a reach row for every node, an avoid entry dropped
until branched on) and the node is solved again. Depth first from the
search's plan as the incumbent; every step is an LP re-solved from the last
basis (a face assigned is one row changed, a face dropped one row's bounds).

The root (every avoid entry dropped) is the LP the search solved before its
first avoid constraint, when the other requirements are still those: its
optimum is taken from there (``TrajectoryProgram.relaxation``), not solved again.

Closing the tree proves the incumbent optimal within the LP tolerance (for
the problem with the hub's constraints as they are). The tree is cut off
after ``budget`` LPs: the best plan found stays, unproven.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from agent.backend import Solution
from agent.requirements import AVOID, REACH, Requirement, change_face, possible_faces
from agent.search_state import ROBUSTNESS_TOL, Entry, SearchState, spec_requirement
from spec.mtl.ast import Always, And, Const, Formula, Literal, Visitor, children

#: a node is cut when its bound is within this relative tolerance of the incumbent's cost
CUT_TOL = 1e-7
#: a dropped entry counts as violated when the plan is this far inside every face (the LP's feasibility scale)
INSIDE_TOL = 1e-6


class _Conjunctive(Visitor[bool]):
    """Only ``&``, ``G``, constants and literals below a node."""

    def visit_And(self, node: And | Always) -> bool:
        return all(self.visit(child) for child in children(node))

    visit_Always = visit_And

    def visit_Literal(self, node: Literal | Const) -> bool:
        return True

    visit_Const = visit_Literal

    def generic_visit(self, node: Formula) -> bool:
        return False  # |, F, U (and, outside PNF, !, ->, a bare proposition): a choice, or not this form


def conjunctive(formula: Formula | None) -> bool:
    """Whether the (PNF) formula has only ``&``, ``G``, constants and literals: no choice anywhere."""
    return formula is None or _Conjunctive().visit(formula)


@dataclass
class FaceBound:
    """The tree's end: the best plan (``x``, ``cost``), whether it is proven optimal, LPs spent."""

    x: np.ndarray
    cost: float
    proven: bool
    lps: int


class _OutOfBudget(Exception):
    """The LP budget or the deadline ran out."""


class _Tree:
    """The state of one branch and bound; the model is changed in place and put back at the end."""

    def __init__(self, state: SearchState, budget: int, deadline: float | None) -> None:
        sol = state.solution
        assert sol is not None and sol.x is not None, "the faces are bounded from a solved LP"
        self.state, self.budget, self.deadline = state, budget, deadline
        self.lps = 0
        self.start = sol
        self.best_x, self.best_cost = sol.x, sol.objective
        self.best_faces = {id(e): e.face for e in state.entries if e.face is not None}
        self.dropped: dict[int, Entry] = {}  # by id: entries compare by value
        #: the root's LP when the search solved it already (``program.relaxation``): used once, counted in the budget
        self.root: Solution | None = None

    # -------------------------------------------------------------- the model
    def drop(self, e: Entry) -> None:
        rows = np.arange(e.rows, e.rows + e.req.size, dtype=np.int32)
        self.state.program.model.set_row_bounds(rows, np.full(len(rows), -math.inf), np.full(len(rows), math.inf))
        self.dropped[id(e)] = e

    def assign(self, e: Entry, face: int) -> None:
        """Hold a dropped entry on ``face`` (its rows' coefficients and bounds)."""
        assert e.face is not None, "a dropped entry keeps the face its rows were built with"
        program = self.state.program
        change_face(program, e.req, e.rows, e.face, face)  # sets the new face's bounds too
        e.face = face
        del self.dropped[id(e)]

    def solve(self) -> Solution:
        if self.lps >= self.budget or (self.deadline is not None and time.monotonic() >= self.deadline):
            raise _OutOfBudget
        self.lps += 1
        if self.root is not None:
            sol, self.root = self.root, None
            return sol
        return self.state.solve(self.deadline)

    # -------------------------------------------------------------- the search
    def node(self) -> None:
        """Solve this node and its subtree (the dropped entries and assigned faces as they are now)."""
        state = self.state
        while True:
            sol = self.solve()
            if sol.status == "timeout":
                raise _OutOfBudget
            if sol.status != "optimal" or sol.objective >= self.best_cost - CUT_TOL * max(1.0, abs(self.best_cost)):
                return
            assert sol.x is not None, "an optimal solve has a solution"
            states = state.program.states(sol.x)
            dropped = list(self.dropped.values())
            depths = Requirement.margins_of([e.req for e in dropped], states)
            violated = [(float(m.min()), i) for i, m in enumerate(depths) if m.min() > INSIDE_TOL]
            if violated:
                _, i = max(violated, key=lambda v: v[0])
                e, margins = dropped[i], depths[i]
                for face in sorted(possible_faces(state.program, e.req), key=lambda f: margins[f]):
                    self.assign(e, face)
                    self.node()
                    self.drop(e)
                return
            if not self.requirement_found(sol.x):
                self.best_x, self.best_cost = sol.x, sol.objective
                self.best_faces = {id(e): e.req.best_face(states) if id(e) in self.dropped else e.face
                                   for e in state.entries if e.face is not None}
                return

    def requirement_found(self, x: np.ndarray) -> bool:
        """A plan meeting every requirement held: does it meet the spec and the guard? If not, enforce
        what it violates (True); a violation of a requirement already held is a numerical one (cut)."""
        state = self.state
        guards = state.guard_violations(x)
        if guards:
            new = guards[:1]
        else:
            ev = state.evaluate(x)
            if ev.value() >= -ROBUSTNESS_TOL:
                return False
            found = state.critical_leaf(ev)
            if found is None:
                raise _OutOfBudget  # every extension in NF: not this fragment's case, leave the proof
            new = [spec_requirement(state.problem, found[0])]
        if any(r.key in state.keys for r in new):
            raise _OutOfBudget  # the LP and the semantics disagree at this plan: no proof from here
        for req in new:
            if req.kind == REACH:
                state.add(req)
            else:
                state.add(req, 0)
                self.drop(state.entries[-1])
        return True


def solved_root(state: SearchState) -> Solution | None:
    """The tree's root LP (every avoid entry dropped) if the search solved it already: the relaxation
    its program keeps, when the other requirements held are still those (else None)."""
    known = state.program.relaxation
    if known is not None and known[0] == frozenset(e.req.key for e in state.entries if e.req.kind != AVOID):
        return known[1]  # the same LP: dynamics and these rows (the dropped ones are free)
    return None


def bound_faces(state: SearchState, budget: int, deadline: float | None) -> FaceBound:
    """Branch and bound over the faces of every committed avoid entry from the search's plan (see the
    module docstring); the state ends holding the best plan's faces and the best plan as its solution."""
    tree = _Tree(state, budget, deadline)
    for e in [e for e in state.entries if e.face is not None and e.req.kind == AVOID]:
        tree.drop(e)
    tree.root = solved_root(state)
    try:
        tree.node()
        proven = True
    except _OutOfBudget:
        proven = False
    for e in state.entries:  # the best plan's faces back on every entry
        if e.face is None:
            continue
        face = tree.best_faces.get(id(e))
        if face is None:  # added after the best plan was found: the face that plan is outside of
            face = e.req.best_face(state.program.states(tree.best_x))
        if id(e) in tree.dropped:
            tree.assign(e, face)
        elif e.face != face:
            change_face(state.program, e.req, e.rows, e.face, face)
            e.face = face
    state.settled = False
    improved = tree.best_x is not tree.start.x
    # the best plan is feasible for these faces and its cost a lower bound of their LP: it is that LP's optimum
    state.solution = Solution("optimal", tree.best_x, tree.best_cost, 0.0, False) if improved else tree.start
    return FaceBound(tree.best_x, tree.best_cost, proven, tree.lps)
