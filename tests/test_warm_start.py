"""The search's first LP starts from the coasting plan's basis (TrajectoryProgram.start_coasting)."""
from __future__ import annotations

import dataclasses

import pytest

from agent import AgentPlanner, PlannerOptions
from agent.requirements import add_reach
from agent.search_state import SearchState, new_program, spec_requirement
from deploy.bench_single import _scaled, phi1, phi2
from spec.scenario import Scenario
from spec.semantics import Leaf

SCENES = {"phi1 H=40": _scaled("phi1", phi1, 40)(), "phi2 H=24": _scaled("phi2", phi2, 24)()}


def problem_of(scenario: Scenario):
    a = scenario.agents[0]
    p = AgentPlanner(a.id, scenario.dynamics, a.start, a.formula, scenario.regions, scenario.horizon, scenario.rho,
                     a.cost_weights, PlannerOptions(), workspace=scenario.workspace)
    return p, p._problem


def first_lp(program, problem, steps: range) -> tuple[float, int]:
    """The LP optimum with the goal held at ``steps``, and HiGHS's simplex iterations for it."""
    for k in steps:
        add_reach(program, spec_requirement(problem, Leaf(k, "goal", False)))
    sol = program.model.solve(None)
    assert sol.status == "optimal"
    return sol.objective, program.model._h.getInfo().simplex_iteration_count


@pytest.mark.parametrize("name", list(SCENES))
def test_the_first_lp_from_the_coasting_basis_is_the_same_optimum_in_few_iterations(name: str) -> None:
    _, problem = problem_of(SCENES[name])
    steps = range(problem.horizon - 3, problem.horizon + 1)
    warm = SearchState(problem).program
    cold = new_program(problem)
    (warm_cost, warm_iterations), (cold_cost, cold_iterations) = first_lp(warm, problem, steps), first_lp(
        cold, problem, steps)
    assert warm_cost == pytest.approx(cold_cost, rel=1e-9, abs=1e-9)
    assert warm_iterations < cold_iterations / 4


def test_a_receding_problem_starts_from_the_coasting_basis_of_its_free_steps() -> None:
    planner, problem = problem_of(SCENES["phi1 H=40"])
    plan = planner.plan()
    step = 6
    frozen = dataclasses.replace(problem, frozen=(step, plan.states[: step + 1], plan.inputs[:step]))
    program = new_program(frozen)
    assert program.start_coasting()
    steps = range(problem.horizon - 3, problem.horizon + 1)
    warm_cost, _ = first_lp(program, frozen, steps)
    cold_cost, _ = first_lp(new_program(frozen), frozen, steps)
    assert warm_cost == pytest.approx(cold_cost, rel=1e-9, abs=1e-9)
    # the executed past stays as it was
    x = program.model.solve(None).x
    assert (abs(program.states(x)[: step + 1] - plan.states[: step + 1]) < 1e-9).all()
