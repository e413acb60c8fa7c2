"""The default's strong model of the full encoding (agent.tightening): the same plans, a tighter model."""
from __future__ import annotations

import time

import numpy as np
import pytest

from agent import AgentPlanner, PlannerOptions
from agent.backend import Solution
from agent.full import FullEncoder, solve_full
from agent.program import TrajectoryProgram
from agent.requirements import box_verdict
from agent.search_state import Problem, new_program, spec_requirement
from agent.tightening import add_reach_cost_cuts
from deploy.bench_families import hold, keys, pairs, random_scene, tight
from spec.scenario import Scenario
from spec.semantics import Leaf, robustness


def problem(scenario: Scenario) -> Problem:
    a = scenario.agents[0]
    return AgentPlanner(a.id, scenario.dynamics, a.start, a.formula, scenario.regions, scenario.horizon,
                        scenario.rho, a.cost_weights, PlannerOptions(), workspace=scenario.workspace)._problem


def both(p: Problem) -> tuple[tuple[TrajectoryProgram, Solution], tuple[TrajectoryProgram, Solution]]:
    return solve_full(p, [], None), solve_full(p, [], None, strong=True)


def assert_same_plans(p: Problem, scenario: Scenario) -> None:
    (_, plain), (program, strong) = both(p)
    assert strong.status == plain.status
    if plain.status == "optimal":
        assert strong.objective == pytest.approx(plain.objective, rel=1e-6, abs=1e-7)
        assert strong.x is not None
        outputs = program.outputs(strong.x)
        assert robustness(scenario.agents[0].formula, outputs, scenario.regions) >= scenario.rho - 1e-6


def test_the_boxes_decide_a_leaf_out_of_reach_and_an_obstacle_out_of_reach() -> None:
    scene = tight(0, 8)  # the goal is at x >= 15.5 m, the robot starts at x = 1 m with |a| <= 1 m/s^2
    p = problem(scene)
    program = new_program(p)
    assert box_verdict(program, spec_requirement(p, Leaf(1, "goal", False, None, False))) is False
    assert box_verdict(program, spec_requirement(p, Leaf(8, "goal", False, None, False))) is None
    assert box_verdict(program, spec_requirement(p, Leaf(1, "obs", True, None, False))) is True  # obs at x >= 7
    assert box_verdict(program, spec_requirement(p, Leaf(6, "obs", True, None, False))) is None


def test_the_state_bounds_are_the_reachable_boxes_and_hold_every_plan() -> None:
    p = problem(tight(0, 9))
    (plain_program, plain), _ = both(p)
    assert plain.x is not None
    states = plain_program.states(plain.x)
    assert np.all(states >= plain_program.box_lo - 1e-7) and np.all(states <= plain_program.box_hi + 1e-7)
    program = new_program(p)
    program.bound_states_by_boxes()
    lp = program.model._h.getLp()  # type: ignore[attr-defined]
    cols = program.x_cols[1:].reshape(-1)
    assert np.allclose(np.array(lp.col_lower_)[cols], program.box_lo[1:].reshape(-1), atol=1e-6)
    assert np.allclose(np.array(lp.col_upper_)[cols], program.box_hi[1:].reshape(-1), atol=1e-6)


@pytest.mark.parametrize("scenario", [tight(0, 8), tight(0, 9), tight(2, 9), hold(0, 14), hold(2, 14),
                                      keys(1, 16), pairs(2, 12)],
                         ids=lambda s: s.name.replace(" ", "-"))
def test_the_strong_model_has_the_plain_encodings_optimum(scenario: Scenario) -> None:
    assert_same_plans(problem(scenario), scenario)


@pytest.mark.parametrize("seed", range(0, 42, 3))
def test_the_strong_model_has_the_plain_optimum_on_random_scenes(seed: int) -> None:
    scene = random_scene(seed)
    assert_same_plans(problem(scene), scene)


def test_with_the_cost_cuts_on_every_model_the_optimum_stays(monkeypatch: pytest.MonkeyPatch) -> None:
    """The cuts run on models of 100 binaries and more; on every model here they must cut no plan."""
    monkeypatch.setattr("agent.tightening.CUT_MIN_BINARIES", 0)
    for scene in (tight(0, 9), tight(1, 8), random_scene(4), random_scene(6), keys(1, 16)):
        assert_same_plans(problem(scene), scene)


def test_a_cost_cut_raises_the_relaxation_and_keeps_the_optimum(monkeypatch: pytest.MonkeyPatch) -> None:
    """pairs: the plain relaxation's bound is far below the optimum; the cuts (each pair's nearest
    target's cost) lift the root LP."""
    scene = pairs(2, 12)
    p = problem(scene)

    def relaxation(strong: bool, cuts: bool) -> float:
        monkeypatch.setattr("agent.tightening.CUT_MIN_BINARIES", 0 if cuts else 10**9)
        program = new_program(p)
        if strong:
            program.bound_states_by_boxes()
        encoder = FullEncoder(program, lambda leaf: spec_requirement(p, leaf), lambda leaf: None,
                              p.continuous, strong=strong)
        encoder.encode(p.formula, 0)
        if strong:
            add_reach_cost_cuts(p, program, encoder.reach_groups, lambda leaf: spec_requirement(p, leaf))
        h = program.model._h  # type: ignore[attr-defined]
        h.changeColsIntegrality(h.getNumCol(), np.arange(h.getNumCol(), dtype=np.int32),
                                np.zeros(h.getNumCol(), dtype=np.uint8))
        program.model._integer = []  # type: ignore[attr-defined]
        sol = program.model.solve()
        assert sol.status == "optimal"
        return sol.objective

    plain, uncut, cut = relaxation(False, False), relaxation(True, False), relaxation(True, True)
    assert uncut >= plain - 1e-7
    assert cut > 2 * max(plain, 1e-3)
    (_, optimum), _ = both(p)
    assert optimum.status == "optimal" and cut <= optimum.objective + 1e-6


def test_the_strong_model_keeps_the_optimum_in_receding_horizon() -> None:
    """After executed steps: the boxes restart from the current state and executed leaves are constants."""
    scene = keys(1, 20)
    a = scene.agents[0]
    planner = AgentPlanner(a.id, scene.dynamics, a.start, a.formula, scene.regions, scene.horizon, scene.rho,
                           a.cost_weights, PlannerOptions(encoding="full"), workspace=scene.workspace)
    first = planner.plan()
    assert first.status == "feasible"
    planner.recede(3, first.states[:4])
    assert_same_plans(planner._problem, scene)


def test_a_passed_deadline_builds_no_cut(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("agent.tightening.CUT_MIN_BINARIES", 0)
    p = problem(pairs(2, 12))
    program = new_program(p)
    encoder = FullEncoder(program, lambda leaf: spec_requirement(p, leaf), lambda leaf: None, p.continuous,
                          strong=True)
    encoder.encode(p.formula, 0)
    assert encoder.reach_groups
    rows = program.model.num_rows
    add_reach_cost_cuts(p, program, encoder.reach_groups, lambda leaf: spec_requirement(p, leaf),
                        deadline=time.monotonic() - 1.0)
    assert program.model.num_rows == rows
    add_reach_cost_cuts(p, program, encoder.reach_groups, lambda leaf: spec_requirement(p, leaf))
    assert program.model.num_rows == rows + len(encoder.reach_groups)
