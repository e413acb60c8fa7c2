"""The lazy MILP loop of Algorithm 5, asking a strategy what to do at each step.

The loop: solve, evaluate the plan against the spec, and either return it
(after the strategy's improvement), or enforce what the strategy chooses for
the critical leaf, or handle an infeasible model (the strategy's repair, then
GetIIS/NF of :mod:`agent.lazy_exact`), or backtrack on an all-(-inf)
valuation. At a critical disjunction the strategy may offer alternative
batches: the loop then runs one search per branch (:meth:`LazySearch.weigh`)
and keeps the cheapest complete plan.

Strategies: :class:`agent.lazy_exact.ExactStrategy` (the dissertation as
written; complete, optimal for ``&``/``G`` specs) and
:class:`agent.lazy_fast.FastStrategy` (LP-first, committed faces; sound,
locally optimal, with the full encoding as its portfolio partner: small
and choice-heavy problems go to it, conflicts on the search's path ask it, see
:func:`route`). The state they act on is :class:`agent.search_state.SearchState`.
"""
from __future__ import annotations

import math
import time
from collections.abc import Generator

import numpy as np

from agent.backend import Solution
from agent.full import full_binary_mix
from agent.lazy_exact import ExactStrategy, backtrack, iis, learn_conflict
from agent.lazy_fast import FastStrategy
from agent.requirements import Requirement
from agent.search_state import (
    ROBUSTNESS_TOL,
    Counters,
    Outcome,
    Problem,
    SearchState,
    Strategy,
    guard_requirement,
    hub_requirement,
    spec_requirement,
)

__all__ = ["BRANCH_DEPTH", "ROBUSTNESS_TOL", "Counters", "LazySearch", "Outcome", "Problem", "choice_heavy",
           "guard_requirement", "hub_requirement", "make_strategy", "route", "spec_requirement"]

#: how many nested critical disjunctions are weighed by complete sub-plans
BRANCH_DEPTH = 1
#: fast mode: a problem whose full encoding has at most this many binaries is planned with it (it is
#: then about as fast as the lazy search's overhead, and optimal); chosen on the test scenes (phi1 at
#: H = 20 has 80 and stays lazy; the small infeasible scenes, 40-50, went 5-20x faster)
SMALL_FULL_BINARIES = 64
#: fast mode: a problem whose full encoding has at least this share of choice binaries (``|``/``F``/``U``
#: indicators and the avoid faces they switch) is "choice-heavy": the search's valuation picks choices
#: greedily there (+20-130 % on the hold/pairs/stones families); chosen on the shares, not on times: the
#: families have 0.73-1.0, phi1/phi2 0-0.06, hard1 0.20, the random scenes 0-0.45 (1.0: the small U ones)
CHOICE_HEAVY = 0.5
#: a choice-heavy problem with at most this many binaries is planned with the full encoding directly (about
#: as fast as the search before it); a larger one is searched first and its plan is the full encoding's MIP
#: start. Chosen on the families (so it is fitted to them): from the search's plan the full encoding was
#: 2-4x faster on stones H = 16 (512 binaries) and a wash, search included, on stones H = 12 (388)
WARM_START_BINARIES = 400
#: the walk that counts the binaries stops past this many (a problem that large is searched)
COUNT_LIMIT = 5000

STRATEGIES: dict[str, type] = {"fast": FastStrategy, "exact": ExactStrategy}


def make_strategy(mode: str, improve: bool = False, warm_full: bool = False) -> Strategy:
    """The strategy of a planner mode ("fast" or "exact"); ``improve``: fast mode's improvement MILP;
    ``warm_full``: fast mode follows its plan by the full encoding started from it (:func:`route`)."""
    return FastStrategy(improve, warm_full) if mode == "fast" else STRATEGIES[mode]()


def choice_heavy(problem: Problem) -> bool:
    """Whether at least :data:`CHOICE_HEAVY` of the full encoding's binaries are choices (and it has at
    most :data:`COUNT_LIMIT`)."""
    total, choices = full_binary_mix(problem, limit=COUNT_LIMIT)
    return 0 < total <= COUNT_LIMIT and choices >= CHOICE_HEAVY * total


def route(problem: Problem) -> str:
    """Fast mode's portfolio for a fresh problem: "full" (small, :data:`SMALL_FULL_BINARIES`: plan with the
    full encoding directly), "choices" (choice-heavy with at most :data:`WARM_START_BINARIES`: the same, or,
    under a re-planning budget, as "warm" so that there is a plan to fall back on), "warm" (choice-heavy and
    larger: search, then the full encoding from the search's plan) or "search". One count of the binaries."""
    total, choices = full_binary_mix(problem, limit=COUNT_LIMIT)
    if total <= SMALL_FULL_BINARIES:
        return "full"
    if total > COUNT_LIMIT or choices < CHOICE_HEAVY * total:
        return "search"
    return "choices" if total <= WARM_START_BINARIES else "warm"


class LazySearch:
    """One agent's lazy MILP search: a state, the strategy that grows it, and the best iterate so far."""

    def __init__(self, problem: Problem, strategy: Strategy, counters: Counters | None = None,
                 branch_depth: int = BRANCH_DEPTH, state: SearchState | None = None) -> None:
        self.problem = problem
        self.strategy = strategy
        self.state = state or SearchState(problem, counters)
        self.branch_depth = branch_depth
        self.best: Outcome | None = None
        self.best_value = -math.inf

    # ------------------------------------------------------------------ the loop
    def run(self, deadline: float | None) -> Outcome:
        """Algorithm 5 from the current constraint set until feasible, infeasible or the deadline."""
        t0 = time.monotonic()
        self.strategy.begin(t0)
        self.state.open_choice = False
        steps = self.steps(deadline)
        while True:
            try:
                next(steps)
            except StopIteration as done:
                return self.strategy.polish(self.state, done.value, deadline, time.monotonic() - t0)

    def steps(self, deadline: float | None) -> Generator[float, None, Outcome]:
        """:meth:`run` one iteration at a time: yields the LP optimum before each new constraint."""
        state, strategy = self.state, self.strategy
        sol = state.coast() if not state.entries else None
        if sol is None:
            sol = state.solve(deadline)
        while state.pending and sol.status == "optimal":  # hub constraints (fast: faces chosen by LP)
            assert sol.x is not None, "an optimal solve has a solution"
            sol = strategy.enforce(state, [state.pending.pop(0)], sol.x, deadline)
        if state.pending:  # one made the model infeasible: hold the rest as they come, the loop repairs
            for req in state.pending:
                state.add(req, strategy.hold(req))
            state.pending = []
            sol = state.solve(deadline)
        while True:
            if sol.status == "timeout" or (deadline is not None and time.monotonic() >= deadline):
                return self._timeout(sol)
            if sol.status == "infeasible":
                verdict = self._infeasible(deadline)
                if verdict is not None:
                    return verdict
                sol = state.solution
                assert sol is not None, "a repaired search has solved again"
                continue
            x = sol.x
            assert x is not None, "an optimal solve has a solution"
            state.counters.iterations += 1
            ev = state.evaluate(x)
            value = ev.value()
            self._remember(x, value)
            if value >= -ROBUSTNESS_TOL:
                guards = state.guard_violations(x)
                if not guards:
                    if strategy.improve(state, deadline):
                        sol = state.solution
                        assert sol is not None, "an improved search holds its solution"
                        continue
                    return Outcome("feasible", x)
                sol = strategy.enforce(state, guards, x, deadline)
                continue
            choice = strategy.choose(state, ev)
            if choice is None:  # valuation -inf: every extension is in NF (steps 11-20)
                verdict = backtrack(state) or strategy.decide(state, deadline)
                if verdict is not None:
                    return verdict
                sol = state.solve(deadline)
                continue
            if choice.alternatives and self.branch_depth > 0:
                outcome = self.weigh([choice.batch] + choice.alternatives, x, deadline)
                if outcome is not None:
                    return outcome
            yield sol.objective
            sol = strategy.enforce(state, choice.batch, x, deadline)

    def _remember(self, x: np.ndarray, value: float) -> None:
        """Keep the iterate closest to meeting the spec (latest among equals)."""
        if self.best is None or value >= self.best_value:
            self.best, self.best_value = Outcome("timeout", x), value

    def _timeout(self, sol: Solution) -> Outcome:
        if sol.x is not None:
            self._remember(sol.x, self.state.evaluate(sol.x).value())
        best = self.best
        return Outcome("timeout", None if best is None else best.x,
                       "the time budget ran out before the plan met its specification")

    def _infeasible(self, deadline: float | None) -> Outcome | None:
        """HandleInfeasibility (Alg. 7), after the strategy's repair; None when the model is feasible again."""
        state = self.state
        repaired, among = self.strategy.repair(state, deadline)
        if repaired:
            return None
        if deadline is not None and time.monotonic() >= deadline:
            assert state.solution is not None, "the search solved before its repair"
            return self._timeout(state.solution)
        own_path = self.branch_depth == BRANCH_DEPTH  # not a weighed branch's
        verdict = self.strategy.decide(state, deadline, stall=True) if own_path else None
        if verdict is not None:
            return verdict
        conflict = iis(state, deadline, among)
        if conflict is None:
            assert state.solution is not None, "the search solved before its repair"
            return self._timeout(state.solution)
        verdict = learn_conflict(state, conflict) or self.strategy.decide(state, deadline, conflict=own_path)
        if verdict is not None:
            return verdict
        state.solve(deadline)
        return None

    # ------------------------------------------------------------------ weighing disjunctions
    def fork(self) -> LazySearch:
        """A copy of this search (same constraints and NF) that weighs no further disjunctions."""
        return LazySearch(self.problem, self.strategy, branch_depth=self.branch_depth - 1, state=self.state.copy())

    def weigh(self, candidates: list[list[Requirement]], x: np.ndarray, deadline: float | None) -> Outcome | None:
        """Best-first over the branches of a critical disjunction; adopt the cheapest complete plan.

        The branch to advance is the one whose current LP optimum is the
        lowest. With committed faces that LP is a restriction of the branch (an
        upper bound on its best plan, not a lower bound), so it is a guide, not
        a bound: once the guide of every open branch reaches the best complete
        plan the search stops, a heuristic cut. The branches left open stay
        choices of the fast strategy's improvement MILP (:mod:`agent.improve`),
        which sees every branch of the spec and whose optimum is a true bound.
        """
        live: list[tuple[LazySearch, Generator[float, None, Outcome]]] = []
        guide: dict[int, float] = {}
        for batch in candidates:
            child = self.fork()
            sol = child.strategy.enforce(child.state, batch, x, deadline)
            live.append((child, child.steps(deadline)))
            guide[id(child)] = sol.objective if sol.status == "optimal" else -math.inf
        best: tuple[float, LazySearch, Outcome] | None = None
        while live:
            if deadline is not None and time.monotonic() >= deadline:
                break
            live.sort(key=lambda c: guide[id(c[0])])
            child, steps = live[0]
            if best is not None and guide[id(child)] >= best[0] - 1e-9:
                self.state.open_choice = True  # set on the winner's state below
                break  # no open branch looks cheaper than the best plan (a heuristic cut, see above)
            try:
                guide[id(child)] = next(steps)
            except StopIteration as done:
                live.pop(0)
                outcome = done.value
                self.state.nf.extend(g for g in child.state.nf if g not in self.state.nf)
                if outcome.status == "infeasible":  # the child's search is complete: so is the verdict
                    return outcome
                if outcome.method == "full":  # the full encoding of the whole problem answered: the optimum
                    self.state.adopt(child.state)
                    return outcome
                if outcome.status == "feasible":
                    assert child.state.solution is not None, "a feasible branch holds its solution"
                    cost = child.state.solution.objective
                    if best is None or cost < best[0]:
                        best = (cost, child, outcome)
        if best is None:
            return None
        _, winner, outcome = best
        cut = self.state.open_choice
        self.state.adopt(winner.state)
        self.state.open_choice = cut or winner.state.open_choice
        return outcome
