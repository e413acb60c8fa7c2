"""The dissertation's lazy MILP as written (Algorithms 5-8): the exact strategy and its infeasibility machinery.

**ExactStrategy** (Algorithm 6, GetMTLconstraints): every critical leaf of the
valuation with memory becomes its constraint alone -- rows to reach, face
binaries to avoid -- and every iteration solves the MILP over all of them, so
each avoid face is re-chosen by every solve.

**Infeasibility** (Algorithms 7-8), used by both strategies: an infeasible
MILP yields an IIS of MTL constraints (:func:`iis`: elastic filter, then
deletion filter; the dynamics are never relaxed), NF remembers it, its last
spec constraint goes and the valuation with memory steers away from it; an
all-(-inf) valuation backtracks (:func:`backtrack`, steps 11-20).

Guarantees (exact strategy): complete -- "infeasible" only when no
trajectory meets the spec (every extension of the constraint set is in NF);
optimal for specs with only ``&`` and ``G`` (Thm. 4.7, 4.8: the MILP over the
critical constraints relaxes the full problem, so when its optimum meets the
spec it is the optimum). Each iteration is a MILP: slow on long horizons.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from agent.backend import Solution
from agent.evaluation import Evaluation
from agent.explain import explain_conflict, explain_exhausted, explain_unreachable
from agent.requirements import REACH, SPEC, Requirement, add_avoid_binaries, add_elastic_reach
from agent.search_state import Choice, Outcome, SearchState, encode, new_program, spec_requirement

#: an elastic variable above this is "stretched" (Alg. 8 step 16)
ELASTIC_TOL = 1e-6


class ExactStrategy:
    """Algorithms 5-8 as written: one critical leaf at a time, every avoid face a binary, a MILP per iteration."""

    name = "exact"
    restarts_on_change = False  # the MILP re-chooses every face: the constraints found stay a warm start

    def choose(self, state: SearchState, ev: Evaluation) -> Choice | None:
        """The critical leaf of the valuation with memory (Prop. 4.6), alone."""
        found = state.critical_leaf(ev)
        if found is None:
            return None
        return Choice([spec_requirement(state.problem, found[0])], [])

    def enforce(self, state: SearchState, batch: list[Requirement], x: np.ndarray, deadline: float | None) -> Solution:
        for r in batch:
            state.add(r)
        return state.solve(deadline)

    def hold(self, req: Requirement) -> int | None:
        return None

    def repair(self, state: SearchState, deadline: float | None) -> tuple[bool, list[Requirement] | None]:
        return False, None  # the MILP already tried every face: the constraints themselves conflict

    def improve(self, state: SearchState, deadline: float | None) -> bool:
        return False  # the MILP optimum over the constraints found is the plan

    def begin(self, started: float) -> None:
        pass

    def decide(self, state: SearchState, deadline: float | None, conflict: bool = False,
               stall: bool = False) -> Outcome | None:
        return None  # NF and backtracking run to the end, as in the dissertation

    def polish(self, state: SearchState, outcome: Outcome, deadline: float | None, spent_s: float,
               plan_lps: int) -> Outcome:
        outcome.method = self.name
        return outcome


def backtrack(state: SearchState) -> Outcome | None:
    """Steps 11-20: NF gets the current set, the last spec constraint goes; empty T: infeasible."""
    state.nf.append(frozenset(state.keys))
    spec_entries = [e for e in state.entries if e.req.source == SPEC]
    if not spec_entries:
        return verdict(state, state.conflicts)
    state.remove(spec_entries[-1].req.key)
    return None


def learn_conflict(state: SearchState, conflict: list[Requirement]) -> Outcome | None:
    """Alg. 7 after GetIIS: NF gets the IIS, its last spec constraint goes; none to drop: infeasible."""
    if not conflict:  # nothing to blame but the dynamics, the bounds and the start
        return verdict(state, [], dynamics=True)
    state.nf.append(frozenset(r.key for r in conflict))
    state.conflicts.append(tuple(conflict))
    removable = [r for r in conflict if r.source == SPEC]
    if not removable:
        return verdict(state, [conflict])
    state.remove(removable[-1].key)
    return None


def verdict(state: SearchState, conflicts: Sequence[Sequence[Requirement]], dynamics: bool = False) -> Outcome:
    """The final "infeasible", explained by the conflicts found (or what is left to blame)."""
    p = state.problem
    start = p.start if p.frozen is None else p.frozen[1][-1]
    dt = p.dynamics.dt
    dead_end = state.dead_end
    if dynamics:
        text = explain_unreachable(start, state.anchor, dt)
    elif len(conflicts) == 1:
        text = "infeasible: " + explain_conflict(conflicts[0], start, state.anchor, dt)
    elif conflicts:
        text = explain_exhausted(conflicts, start, state.anchor, dt)
    elif dead_end is not None and dead_end.prop not in p.regions:
        text = (f"infeasible: the specification needs region '{dead_end.prop}' "
                f"('{spec_requirement(p, dead_end).label}'), which does not exist")
    else:
        text = "infeasible: the specification cannot hold on any trajectory (it is false by itself)"
    return Outcome("infeasible", None, text)


def iis(state: SearchState, deadline: float | None,
        among: Sequence[Requirement] | None = None) -> list[Requirement] | None:
    """GetIIS (Alg. 8) over the enforced constraints (or a subset known infeasible):
    elastic filter, then deletion filter. None: the time ran out or the set holds after all."""
    reqs = [e.req for e in state.entries] if among is None else list(among)
    forced: list[Requirement] = []
    while True:
        relaxed = [r for r in reqs if r not in forced]
        sol, slacks = elastic(state, forced, relaxed, deadline)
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
        sol, _ = elastic(state, rest, [], deadline)
        if sol.status == "infeasible":
            members = rest
        elif sol.status != "optimal":
            return None
    return members


def elastic(state: SearchState, forced: Sequence[Requirement], relaxed: Sequence[Requirement],
            deadline: float | None) -> tuple[Solution, list[float]]:
    """min sum of elastic variables, ``forced`` held exactly, ``relaxed`` stretchable (eq. 4.5-4.6)."""
    program = new_program(state.problem)
    model = program.model
    model.set_objective(np.zeros(model.num_cols))
    for r in forced:
        encode(program, r, None)
    columns = model.add_columns(np.zeros(len(relaxed)), np.full(len(relaxed), math.inf), np.ones(len(relaxed)))
    for r, e in zip(relaxed, columns):
        if r.kind == REACH:
            add_elastic_reach(program, r, int(e))
        else:
            add_avoid_binaries(program, r, elastic=int(e))
    limit = None if deadline is None else max(deadline - time.monotonic(), 1e-3)
    sol = model.solve(limit)
    state.counters.milp_solves += 1
    slacks = [] if sol.x is None else sol.x[columns].tolist()
    return sol, slacks
