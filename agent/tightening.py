"""What fast mode's hand-over to the full encoding adds to it: the same plans, a tighter model.

:func:`agent.full.solve_routed` builds the full encoding with ``strong=True``:

* the state columns of the free steps are bounded by their reachable boxes
  (:meth:`agent.program.TrajectoryProgram.bound_states_by_boxes`; implied by
  the dynamics, but presolve cannot derive them);
* a leaf the reachable boxes decide is a constant (:func:`decided_or_by_boxes`):
  no rows when every reachable state meets it, the indicator 0 (or the problem
  infeasible) when none can;
* a choice whose branch is itself a choice (``F a | F b``) takes the union of
  their branches, and at most one branch of a choice is chosen (``g <= sum z <= 1``:
  one suffices); ``a U b``'s lhs indicator is the sum of the rhs indicators
  after it, not their maximum (:class:`agent.full.FullEncoder` ``strong``);
* a choice that must hold gets a cost cut per branch that is one reach leaf
  (:func:`add_reach_cost_cuts`).

Every change keeps the set of plans (and so the optimum) of the full encoding;
the LP relaxation only gets tighter. ``mtlplan plan --encoding full`` (the
comparison) is the plain encoding.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from agent.backend import Rows
from agent.program import TrajectoryProgram
from agent.requirements import Requirement, add_reach, box_verdict
from agent.search_state import Problem, new_program
from spec.semantics import Leaf

#: the cost cuts need one LP per reach leaf (about 0.1 ms each): on models with fewer binaries than this
#: they cost more than they save. Measured on family layout seeds 100-105 (not bench instances), CPU time
#: with against without: tight (30-35 binaries) x1.1; keys H = 20 (255) x0.47, pairs H = 16 (222) x0.40,
#: stones H = 12 (388) x1.06
CUT_MIN_BINARIES = 100


def decided_or_by_boxes(decided: Callable[[Leaf], bool | None], program: TrajectoryProgram,
                        requirement: Callable[[Leaf], Requirement]) -> Callable[[Leaf], bool | None]:
    """``decided``, and where it knows nothing what the reachable boxes decide (:func:`box_verdict`)."""
    def either(leaf: Leaf) -> bool | None:
        known = decided(leaf)
        return box_verdict(program, requirement(leaf)) if known is None else known

    return either


def add_reach_cost_cuts(problem: Problem, program: TrajectoryProgram, groups: list[list[tuple[int, Leaf]]],
                        requirement: Callable[[Leaf], Requirement], deadline: float | None = None) -> None:
    """Per choice that must hold, over its branches that are one reach leaf (indicator ``z_j``, at most
    one of them 1): ``J >= sum_j c_j z_j``, ``c_j`` the cost of the cheapest plan of the dynamics alone that
    meets leaf j (an LP). Valid: ``z_j = 1`` enforces leaf j, so then ``J >= c_j``. A leaf no plan meets
    fixes its ``z_j = 0``. Only on models with at least :data:`CUT_MIN_BINARIES` binaries; the groups
    whose LPs the deadline leaves no time for get no cut (the cuts are optional)."""
    if not groups or program.model.num_integer < CUT_MIN_BINARIES:
        return
    lp = new_program(problem)
    cols, rows = lp.model.num_cols, lp.model.num_rows
    costs: dict[Leaf, float] = {}
    done = []
    for group in groups:
        if deadline is not None and time.monotonic() >= deadline:
            break
        for _, leaf in group:
            if leaf not in costs:
                add_reach(lp, requirement(leaf))
                sol = lp.model.solve()
                costs[leaf] = sol.objective if sol.status == "optimal" else math.inf
                lp.model.truncate(cols, rows)
        done.append(group)
    groups = done
    never = [z for group in groups for z, leaf in group if costs[leaf] == math.inf]
    if never:
        program.model.set_col_bounds(np.array(never), np.zeros(len(never)), np.zeros(len(never)))
    cost_cols = np.flatnonzero(program.cost).astype(np.int32)
    blocks = []
    for group in groups:
        paying = [(z, costs[leaf]) for z, leaf in group if 1e-9 < costs[leaf] < math.inf]
        if paying:
            z, c = zip(*paying)
            blocks.append(Rows(np.array([0.0]), np.array([math.inf]), np.array([0], np.int32),
                               np.concatenate([cost_cols, np.array(z, np.int32)]),
                               np.concatenate([program.cost[cost_cols], -np.array(c)])))
    if blocks:
        program.model.add_rows(Rows.stack(blocks))
