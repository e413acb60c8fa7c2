"""The relaxed full encoding: fast mode's improvement MILP (``--improve``), a proof of optimality or a cheaper plan.

``R(S)``, for a set ``S`` of avoid leaves, is the full encoding of the spec
(:mod:`agent.full`: every ``|``, ``F``, ``U`` a choice, every reach leaf at
every step of its window) in which the avoid leaves outside ``S`` are taken
as true. In positive normal form a formula is monotone in its leaves, so
``R(S)`` is a **relaxation** of the full problem: its optimum is a lower bound
on the optimal cost and an infeasible ``R(S)`` proves the spec infeasible.
Counter-example guided, from ``S`` = the avoid leaves the lazy search held:

1. solve ``R(S)`` (with the cut ``J(u) <= J(lazy plan) - eps`` when a plan is known);
2. infeasible: no plan is cheaper than the lazy one (or, without a cut, none exists);
3. its optimum meets the spec: it is optimal (a relaxation's optimum that is feasible);
4. else add the avoid leaves it violates to ``S`` and go to 1.

Each round adds leaves, so it ends at the full encoding at worst. Avoid
leaves are what make the full encoding large (a binary per face, step and
obstacle); the search already found the few that bind, so ``R(S)`` is mostly
the choice structure of the spec.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from agent.evaluation import Evaluation
from agent.full import FullEncoder, add_cost_cut, decided_leaves
from agent.requirements import AVOID, GUARD, REACH, add_avoid_binaries, add_reach
from agent.search_state import ROBUSTNESS_TOL, Problem, SearchState, new_program, spec_requirement
from spec.mtl.ast import Formula, literals
from spec.semantics import Leaf

#: rounds of adding violated avoid leaves before giving up
MAX_ROUNDS = 12
#: HiGHS options of its MILPs on top of the planner's
TIGHT = (("mip_feasibility_tolerance", 1e-9),)


@dataclass
class Relaxed:
    """What the relaxed full encoding ended with."""

    status: str  # "optimal" (x proven optimal), "no-better" (the given plan is optimal), "infeasible", "timeout"
    x: np.ndarray | None = None
    rounds: int = 0
    milp_solves: int = 0


def _negated_props(formula: Formula) -> set[tuple[str, str | None]]:
    """The (region, agent) of every ``!p`` in a PNF formula."""
    return {(leaf.prop.name, leaf.prop.agent) for leaf in literals(formula) if leaf.negated}


def _violated_avoid_leaves(ev: Evaluation, problem: Problem, avoid: set[tuple[str, str | None]],
                           first: int) -> set[Leaf]:
    """The avoid leaves the plan of ``ev`` breaks (at free steps)."""
    out: set[Leaf] = set()
    for name, agent in avoid:
        for segment in ((False, True) if problem.continuous else (False,)):
            values = ev.leaf(name, agent, True, segment)
            for k in np.flatnonzero(values < -ROBUSTNESS_TOL):
                if int(k) + int(segment) >= first:
                    out.add(Leaf(int(k), name, True, agent, segment))
    return out


def relaxed_full(state: SearchState, deadline: float | None, known: np.ndarray | None) -> Relaxed:
    """The counter-example guided relaxed full encoding from the state's avoid leaves (module docstring).

    ``known``: a plan that meets the spec (the lazy one); only a cheaper plan is
    looked for. The hub's and the guard's constraints the state holds are kept
    as they are (rows, face binaries); other guard violations end the rounds.
    """
    p = state.problem
    if p.formula is None:
        return Relaxed("timeout")
    first = state.first_free_step
    past = decided_leaves(p, first)
    chosen: set[Leaf] = {e.req.key for e in state.entries
                         if isinstance(e.req.key, Leaf) and e.req.kind == AVOID}
    avoid = _negated_props(p.formula)
    others = [e.req for e in state.entries if not isinstance(e.req.key, Leaf)]
    # integrality within 1e-9, so a binary's big-M rows hold to the planner's tolerance (1e-6 lets them slip by M 1e-6)
    tight = replace(p, settings=replace(p.settings, highs_mip_options=(*p.settings.highs_mip_options, *TIGHT)))
    out = Relaxed("timeout")
    while out.rounds < MAX_ROUNDS:
        if deadline is not None and time.monotonic() >= deadline:
            return out
        out.rounds += 1
        program = new_program(tight)

        def decided(leaf: Leaf, chosen: set[Leaf] = chosen) -> bool | None:  # this round's leaves
            known_value = past(leaf)
            if known_value is not None:
                return known_value
            return True if leaf.negated and leaf not in chosen else None

        FullEncoder(program, lambda leaf: spec_requirement(p, leaf), decided, p.continuous).encode(p.formula, 0)
        for req in others:
            (add_reach if req.kind == REACH else add_avoid_binaries)(program, req)
        if known is not None:
            add_cost_cut(program, known)
        sol = program.model.solve(None if deadline is None else max(deadline - time.monotonic(), 1e-3))
        state.counters.milp_solves += 1
        out.milp_solves += 1
        if sol.status == "infeasible":
            out.status = "no-better" if known is not None else "infeasible"
            return out
        if sol.status != "optimal":
            return out
        assert sol.x is not None, "an optimal solve has a solution"
        states = program.states(sol.x)
        ev = Evaluation(state, states)
        if ev.value() >= -ROBUSTNESS_TOL:
            if p.guard is not None and any(r.source == GUARD for r in state.guard_violations(sol.x)):
                return out  # the guard is the lazy search's business: keep its plan
            out.status, out.x = "optimal", sol.x
            return out
        new = _violated_avoid_leaves(ev, p, avoid, first) - chosen
        if not new:
            return out  # nothing left to add: numerically stuck, keep what is known
        chosen |= new
    return out
