"""Fast mode's branch and bound over the committed faces (agent.face_bound) on conjunctive specs."""
from __future__ import annotations

import math
from unittest.mock import patch

import pytest

from agent import AgentPlanner, PlannerOptions
from agent.backend import Solution
from agent.face_bound import bound_faces, conjunctive, solved_root
from agent.lazy_fast import TREE_ROOT_GAP, _worth_a_tree
from agent.requirements import AVOID
from deploy.bench_families import random_scene
from spec.mtl import compile_spec
from spec.scenario import Scenario, default_scenario_path, load_scenario
from spec.semantics import robustness

SCENARIOS = default_scenario_path().parent
PHI1 = load_scenario(SCENARIOS / "phi1.toml")
#: a random scene where the committed faces pass below ``obs`` and the optimum passes above (+1.29 % without the tree)
WRONG_SIDE = random_scene(50)


def planner(scenario: Scenario, **options) -> AgentPlanner:
    a = scenario.agents[0]
    return AgentPlanner(a.id, scenario.dynamics, a.start, a.formula, scenario.regions, scenario.horizon,
                        scenario.rho, a.cost_weights, PlannerOptions(**options), workspace=scenario.workspace)


def searched(scenario: Scenario) -> AgentPlanner:
    """A planner that has planned with the search alone (the tree not run)."""
    p = planner(scenario)
    with patch("agent.lazy_fast.conjunctive", return_value=False):
        assert p.plan().method == "fast"
    return p


@pytest.mark.parametrize(("text", "expected"), [
    ("G !unsafe & G[8.5,10] goal", True),
    ("G (!unsafe & !goal)", True),
    ("G !unsafe & F[8.5,10] goal", False),
    ("G (!unsafe | goal)", False),
    ("!goal U unsafe", False),
])
def test_the_conjunctive_fragment_is_and_always_and_literals(text: str, expected: bool) -> None:
    formula = compile_spec(text, PHI1.dt, PHI1.regions)
    assert conjunctive(formula) is expected


def test_the_default_plans_the_wrong_side_scene_at_the_optimum() -> None:
    assert conjunctive(WRONG_SIDE.agents[0].formula)
    lazy = planner(WRONG_SIDE).plan()
    full = planner(WRONG_SIDE, encoding="full").plan()
    assert lazy.method == "fast" and full.status == "feasible"
    assert lazy.cost == pytest.approx(full.cost, rel=1e-6)
    assert robustness(WRONG_SIDE.agents[0].formula, lazy.outputs, WRONG_SIDE.regions) >= WRONG_SIDE.rho - 1e-6


@pytest.mark.parametrize("scenario", [WRONG_SIDE, PHI1], ids=["wrong-side", "phi1"])
def test_a_closed_tree_proves_the_full_encodings_optimum(scenario: Scenario) -> None:
    state = searched(scenario)._search.state
    start = state.solution.objective
    bound = bound_faces(state, 10_000, None)
    full = planner(scenario, encoding="full").plan()
    assert bound.proven
    assert bound.cost == pytest.approx(full.cost, rel=1e-6) and bound.cost <= start + 1e-9
    assert state.solution.objective == pytest.approx(bound.cost, rel=1e-9)
    assert state.evaluate(bound.x).value() >= -1e-6


def test_a_tree_cut_off_keeps_its_best_plan_and_a_consistent_state() -> None:
    costs = []
    for budget in (1, 2, 3, 5, 8, 13):
        state = searched(WRONG_SIDE)._search.state
        faces = sum(e.face is not None for e in state.entries)
        bound = bound_faces(state, budget, None)
        assert bound.lps <= budget
        assert state.evaluate(bound.x).value() >= -1e-6
        # every avoid entry is held on one face again, and its LP is the plan's
        assert sum(e.face is not None for e in state.entries) >= faces
        assert all(e.face is not None for e in state.entries if e.req.kind == AVOID)
        again = state.solve(None)
        assert again.status == "optimal" and again.objective == pytest.approx(bound.cost, rel=1e-9)
        costs.append(bound.cost)
    assert costs == sorted(costs, reverse=True)  # depth first in a fixed order: more LPs, never worse
    assert costs[-1] < costs[0] - 1e-6  # and the other side of obs is found within the budgets tried


def test_the_tree_finds_the_requirements_the_search_had_not_held() -> None:
    p = searched(WRONG_SIDE)
    state = p._search.state
    plan = state.solution
    avoid = [e for e in state.entries if e.req.kind == AVOID]
    for e in avoid[1:]:  # only one avoided step left held: the tree must find the others itself
        state.remove(e.req.key)
    state.solve(None)
    state.solution = Solution("optimal", plan.x, plan.objective, 0.0, False)
    before = len(state.entries)
    bound = bound_faces(state, 10_000, None)
    full = planner(WRONG_SIDE, encoding="full").plan()
    assert bound.proven and len(state.entries) > before
    assert bound.cost == pytest.approx(full.cost, rel=1e-6)
    assert state.evaluate(bound.x).value() >= -1e-6


def test_a_deadline_cuts_the_tree_off_unproven() -> None:
    state = searched(PHI1)._search.state
    bound = bound_faces(state, 10_000, deadline=-math.inf)
    assert not bound.proven and bound.lps == 0
    assert bound.cost == pytest.approx(state.solution.objective)


@pytest.mark.parametrize("budget", [1, 3, 8])
def test_the_root_is_the_searchs_relaxation_not_solved_again(budget: int) -> None:
    """The tree's root (every avoid entry dropped) is the LP the search solved before its first avoid
    constraint: the same tree with and without it, one LP fewer solved."""
    results = []
    for reuse in (True, False):
        state = searched(PHI1)._search.state
        assert state.program.relaxation is not None
        if not reuse:
            state.program.relaxation = None
        before = state.counters.lp_solves
        bound = bound_faces(state, budget, None)
        results.append((bound, state.counters.lp_solves - before))
    (reused, solved_reused), (fresh, solved_fresh) = results
    assert reused.lps == fresh.lps == min(budget, fresh.lps) and not fresh.proven
    assert reused.cost == pytest.approx(fresh.cost, rel=1e-9)
    assert solved_reused == solved_fresh - 1


def test_a_frozen_past_forgets_the_relaxation() -> None:
    p = searched(PHI1)
    program = p._search.state.program
    states, inputs = program.states(p._search.state.solution.x), program.inputs(p._search.state.solution.x)
    program.freeze(2, states[:3], inputs[:2])
    assert program.relaxation is None


@pytest.mark.parametrize(("scenario", "tree"), [(WRONG_SIDE, True), (PHI1, False)], ids=["wrong-side", "phi1"])
def test_the_tree_runs_only_when_its_root_bound_is_near_the_plan(scenario: Scenario, tree: bool) -> None:
    """phi1's root (the path through the obstacle) is about 55 % below its plan: no tree; the wrong-side
    scene's is 30 % below, and its tree finds the other side of obs."""
    state = searched(scenario)._search.state
    root = solved_root(state)
    assert root is not None
    gap = (state.solution.objective - root.objective) / state.solution.objective
    assert (gap <= TREE_ROOT_GAP) is tree and _worth_a_tree(state) is tree
    calls = []
    with patch("agent.lazy_fast.bound_faces", side_effect=lambda *a: calls.append(a) or bound_faces(*a)):
        plan = planner(scenario).plan()
    assert plan.status == "feasible" and bool(calls) is tree


def test_without_the_searchs_root_the_tree_runs() -> None:
    state = searched(PHI1)._search.state
    state.program.relaxation = None
    assert solved_root(state) is None and _worth_a_tree(state)
