"""Fast mode's portfolio: small and choice-heavy problems and conflicts go to the full encoding, the relaxed full
encoding (agent.improve, --improve) bounds and improves, and every plan says which method produced it."""
from __future__ import annotations

from unittest.mock import patch

import pytest

from agent import AgentPlanner, PlannerOptions
from agent.full import FullEncoder, full_binaries, full_binary_mix, solve_routed
from agent.improve import relaxed_full
from agent.search import CHOICE_HEAVY, choice_heavy, route
from agent.search_state import new_program, spec_requirement
from deploy.bench_families import hold, random_scene, tight
from spec.mtl import compile_spec
from spec.scenario import Scenario, default_scenario_path, load_scenario, parse_scenario
from spec.semantics import robustness

SCENARIOS = default_scenario_path().parent
PHI1 = load_scenario(SCENARIOS / "phi1.toml")


def planner(scenario: Scenario, **options) -> AgentPlanner:
    a = scenario.agents[0]
    return AgentPlanner(a.id, scenario.dynamics, a.start, a.formula, scenario.regions, scenario.horizon,
                        scenario.rho, a.cost_weights, PlannerOptions(**options), workspace=scenario.workspace)


def test_plans_name_their_method_and_only_proofs_claim_optimality() -> None:
    fast = planner(PHI1).plan()
    full = planner(PHI1, encoding="full").plan()
    assert (fast.method, full.method) == ("fast", "full")
    assert full.optimal and not fast.optimal


def test_the_relaxed_full_encoding_is_a_true_bound_and_proves_the_optimum() -> None:
    p = planner(PHI1)
    lazy = p.plan()
    state = p._search.state
    relaxed = relaxed_full(state, None, None)  # faces free: a relaxation of the full problem
    assert relaxed.status == "optimal"
    full = planner(PHI1, encoding="full").plan()
    assert state.program.input_cost(relaxed.x) == pytest.approx(full.cost, rel=1e-4)
    assert full.cost <= lazy.cost + 1e-6
    # with the lazy plan as the cut, nothing cheaper exists: "no-better"
    cut = relaxed_full(state, None, state.solution.x)
    assert cut.status == "no-better" or state.program.input_cost(cut.x) < lazy.cost


def test_the_improvement_milp_takes_the_cheaper_disjunct() -> None:
    # trap is nearer but inside unsafe; far goal vs. a cheap alternative reachable around the obstacle
    text = ((SCENARIOS / "phi1.toml").read_text()
            .replace("[regions.goal]", "[regions.alt]\nbox = { x = [-6.0, -4.0], y = [-4.5, -2.5] }\n\n[regions.goal]")
            .replace('spec = "G !unsafe & G[8.5,10] goal"', 'spec = "G !unsafe & (F[8.5,10] goal | F[8.5,10] alt)"'))
    scenario = parse_scenario(text, "alt")
    r = planner(scenario, improve=True).plan()
    full = planner(scenario, encoding="full").plan()
    assert r.status == full.status == "feasible"
    assert robustness(scenario.agents[0].formula, r.outputs, scenario.regions) >= scenario.rho - 1e-6
    assert r.cost <= full.cost * 1.05 + 1e-9


def test_a_small_problem_goes_to_the_full_encoding_and_says_so() -> None:
    scene = tight(0, 5)  # the goal is out of reach in 5 s; the full encoding has 26 binaries
    p = planner(scene, time_limit_s=60.0)
    assert route(p._problem) == "full" and full_binaries(p._problem) == 26
    r = p.plan()
    # solved in the strong model (agent.tightening): the goal steps the reachable boxes rule out have no binary
    assert r.status == "infeasible" and r.method == "full" and 0 < r.binaries < 26
    assert planner(scene, mode="exact").plan().method == "exact"  # the portfolio is fast mode's


def test_a_conflict_on_the_search_path_is_decided_by_the_full_encoding() -> None:
    # goal inside unsafe: the first conflict learnt, the full encoding proves there is no plan at all
    text = (SCENARIOS / "phi1.toml").read_text().replace("[regions.goal]\nbox = { x = [6.0, 9.0], y = [-2.0, 1.0] }",
                                                         "[regions.goal]\nbox = { x = [-2.5, 0.5], y = [-1.5, 1.5] }")
    scene = parse_scenario(text, "goal in unsafe")
    p = planner(scene, time_limit_s=60.0)
    assert route(p._problem) == "search"
    r = p.plan()
    assert r.status == "infeasible" and r.method == "full"
    assert "'be in goal" in r.explanation and "unsafe" in r.explanation
    feasible = planner(PHI1, time_limit_s=60.0).plan()
    assert feasible.method == "fast"  # no conflict: no full encoding


def test_random_scenes_are_reproducible() -> None:
    a, b = random_scene(7), random_scene(7)
    assert a.agents[0].spec_text == b.agents[0].spec_text
    assert {n: r.b.tolist() for n, r in a.regions.items()} == {n: r.b.tolist() for n, r in b.regions.items()}
    compile_spec(a.agents[0].spec_text, a.dt, a.regions)


@pytest.mark.parametrize("seed", [122, 276])  # (!obs) U[0,6] goal: the lazy plans were 9.6 and 17.5 % above
def test_the_improvement_milp_proves_the_optimum_on_random_scenes(seed: int) -> None:
    scene = random_scene(seed)
    # search it (do not hand it to the full encoding); the MILP's cap off: a loaded machine must not time it out
    with patch("agent.planner.route", lambda problem: "search"), patch("agent.lazy_fast.POLISH_FACTOR", 1e6):
        r = planner(scene, improve=True, time_limit_s=60.0).plan()
        plain = planner(scene, time_limit_s=60.0).plan()
    full = planner(scene, encoding="full").plan()
    assert r.status == full.status == plain.status == "feasible"
    assert r.optimal and r.method in ("improvement-milp", "fast", "full")
    assert r.cost == pytest.approx(full.cost, rel=1e-4) and r.cost <= plain.cost + 1e-9
    assert robustness(scene.agents[0].formula, r.outputs, scene.regions) >= scene.rho - 1e-6


def test_a_choice_heavy_problem_goes_to_the_full_encoding_and_gets_its_optimum() -> None:
    scene = hold(1, 16)  # the search's valuation held the wrong target: +20.6 % above the optimum
    p = planner(scene, time_limit_s=60.0)
    total, choices = full_binary_mix(p._problem)
    assert choice_heavy(p._problem) and choices >= CHOICE_HEAVY * total > 64 and route(p._problem) == "choices"
    r = p.plan()
    full = planner(scene, encoding="full", time_limit_s=60.0).plan()
    assert r.status == full.status == "feasible" and r.method == "full" and r.optimal
    assert r.cost == pytest.approx(full.cost, rel=1e-4)
    assert not choice_heavy(planner(PHI1)._problem)  # avoid faces only: searched
    with patch("agent.lazy_fast.solve_routed", side_effect=solve_routed) as solves:  # a re-planning budget
        budgeted = planner(scene, time_limit_s=60.0).plan(deadline_s=60.0)
    assert budgeted.method == "full" and budgeted.cost == pytest.approx(full.cost, rel=1e-4)
    assert solves.call_args.kwargs["start"] is not None  # searched first: a plan to fall back on


def test_a_weighed_branch_the_full_encoding_settles_ends_the_search() -> None:
    # hold s0 H=14, searched: a stall in the first branch hands it to the full encoding, whose plan is the
    # optimum of the whole problem; the other branch must not be searched (and decided) again
    scene = hold(0, 14)
    with patch("agent.planner.route", lambda problem: "search"), \
            patch("agent.lazy_fast.solve_routed", side_effect=solve_routed) as solves:
        r = planner(scene, time_limit_s=60.0).plan()
    full = planner(scene, encoding="full", time_limit_s=60.0).plan()
    assert r.status == "feasible" and r.method == "full" and r.optimal
    assert r.cost == pytest.approx(full.cost, rel=1e-4)
    assert solves.call_count == 1


def test_a_disjunction_cut_with_branches_open_is_settled_by_the_full_encoding() -> None:
    # G !obs & G !obs2 & (F goal | F alt): the weighed branches were cut with 'alt' open; the search's plan
    # went to 'goal', 22 % above the optimum; the improvement MILP (default here) finds it
    scene = random_scene(230)
    p = planner(scene, time_limit_s=60.0)
    assert route(p._problem) == "search"
    with patch("agent.lazy_fast.POLISH_FACTOR", 1e6):  # a loaded machine must not time the MILP out
        r = p.plan()
    full = planner(scene, encoding="full").plan()
    assert p._search.state.open_choice
    assert r.status == full.status == "feasible" and r.optimal and r.method in ("improvement-milp", "fast")
    assert r.cost == pytest.approx(full.cost, rel=1e-4)
    assert robustness(scene.agents[0].formula, r.outputs, scene.regions) >= scene.rho - 1e-6
    phi1 = planner(PHI1)
    assert phi1.plan().method == "fast" and not phi1._search.state.open_choice  # no disjunction: no MILP


def test_a_larger_choice_heavy_problem_is_searched_then_solved_from_the_search_plan() -> None:
    scene = hold(1, 16)  # 268 binaries: "warm" once the size for the full encoding directly is below it
    with patch("agent.search.WARM_START_BINARIES", 100):
        p = planner(scene, time_limit_s=60.0)
        assert route(p._problem) == "warm"
        with patch("agent.lazy_fast.solve_routed", side_effect=solve_routed) as solves:
            r = p.plan()
    full = planner(scene, encoding="full", time_limit_s=60.0).plan()
    assert r.status == full.status == "feasible" and r.method == "full" and r.optimal
    assert r.cost == pytest.approx(full.cost, rel=1e-4)
    assert solves.call_count == 1 and solves.call_args.kwargs["start"] is not None  # from the search's plan


def test_the_full_encoding_takes_the_search_plan_as_its_mip_start() -> None:
    # stop at the first improving solution: with the start it is no worse than the start, without it
    # HiGHS's first solution here is far worse (9.3 against the search's 6.6)
    scene = hold(1, 16)
    p = planner(scene, time_limit_s=60.0)
    with patch("agent.planner.route", lambda problem: "search"), patch("agent.lazy_fast.IMPROVE_FULL_BINARIES", 0):
        lazy = p.plan()
    problem, x = p._problem, p._search.state.solution.x
    first = {}
    for started in (True, False):
        program = new_program(problem)
        FullEncoder(program, lambda leaf: spec_requirement(problem, leaf), lambda leaf: None,
                    problem.continuous).encode(problem.formula, 0)
        model = program.model
        assert not started or model.start_from(x[: len(program.cost)])
        model._h.setOptionValue("mip_max_improving_sols", 1)
        sol = model.solve(60.0)
        first[started] = program.input_cost(sol.x)
    assert first[True] <= lazy.cost + 1e-6 < first[False]
