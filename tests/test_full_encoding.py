"""The full MILP encoding: every operator, checked against the spec semantics and against the lazy planner."""
from __future__ import annotations

import time

import numpy as np
import pytest

from agent import AgentPlanner, PlannerOptions
from agent.full import FullEncoder, full_binary_mix, leaf_census, may_repeat_leaves, solve_full
from agent.search_state import new_program, spec_requirement
from deploy.bench_families import hold, keys, stones, tight
from spec.mtl import compile_spec
from spec.scenario import default_scenario_path, load_scenario
from spec.semantics import robustness

PHI1 = load_scenario(default_scenario_path().parent / "phi1.toml")
REGIONS = dict(PHI1.regions)


def plan(text: str, **options):
    formula = compile_spec(text, PHI1.dt, REGIONS)
    a = PHI1.agents[0]
    p = AgentPlanner(a.id, PHI1.dynamics, a.start, formula, REGIONS, PHI1.horizon, PHI1.rho, a.cost_weights,
                     PlannerOptions(**options), workspace=PHI1.workspace)
    return formula, p.plan()


@pytest.mark.parametrize("text", [
    "G !unsafe & G[8.5,10] goal",
    "G !unsafe & F[5.5,7.5] G[0,1.5] goal",
    "(!goal) U[0,10] (goal & !unsafe)",
    "G[0,4] !unsafe & (F[4,5] goal | G[9,10] unsafe)",
    "F[2,3] unsafe | F[9,10] goal",
    "G (!unsafe | goal) & F goal",
])
def test_full_plans_satisfy_the_spec_with_margin(text: str) -> None:
    formula, r = plan(text, encoding="full")
    assert r.status == "feasible"
    assert robustness(formula, r.outputs, REGIONS) >= PHI1.rho - 1e-6
    d = PHI1.dynamics
    assert np.allclose(r.states[1:], r.states[:-1] @ d.A.T + r.inputs @ d.B.T, atol=1e-6)


def test_binaries_per_step_and_predicate_and_per_disjunction() -> None:
    _, r = plan("G !unsafe & G[8.5,10] goal", encoding="full", sampled=True)
    assert r.binaries == 4 * 21  # four faces at each of the 21 samples; reach rows need none
    _, r = plan("G !unsafe & F[5.5,7.5] G[0,1.5] goal", encoding="full", sampled=True)
    assert r.binaries == 4 * 21 + 5  # plus one per instant of the F window
    # continuous: four faces per segment for all three control points; the segments cover the samples
    _, r = plan("G !unsafe & G[8.5,10] goal", encoding="full")
    assert r.binaries == 4 * 20
    _, r = plan("G !unsafe & F[5.5,7.5] G[0,1.5] goal", encoding="full")
    assert r.binaries == 4 * 20 + 5


@pytest.mark.parametrize("text", [
    "G !unsafe & G[8.5,10] goal",
    "G !unsafe & F[5.5,7.5] G[0,1.5] goal",
])
def test_full_optimum_bounds_the_lazy_cost(text: str) -> None:
    _, full = plan(text, encoding="full")
    for mode in ("fast", "exact"):
        _, lazy = plan(text, mode=mode)
        assert lazy.cost >= full.cost * (1 - 1e-3)  # the full encoding is the optimum (up to the MIP gap)
        assert lazy.cost <= full.cost * 1.02 + 1e-9


def test_full_reports_an_impossible_spec_as_infeasible() -> None:
    _, r = plan("G !unsafe & G[1,2] goal", encoding="full")
    assert r.status == "infeasible" and "infeasible" in r.explanation


def test_full_with_a_guard_and_a_receding_past() -> None:
    a = PHI1.agents[0]
    p = AgentPlanner(a.id, PHI1.dynamics, a.start, a.formula, REGIONS, PHI1.horizon, PHI1.rho, a.cost_weights,
                     PlannerOptions(encoding="full", nonholonomic_guard=0.2), workspace=PHI1.workspace)
    first = p.plan()
    assert first.status == "feasible"
    assert np.all(np.abs(first.states[1:, 2:]).max(axis=1) >= 0.2 - 1e-6)
    p.recede(4, first.states[:5])
    r = p.plan()
    assert r.status == "feasible" and np.allclose(r.states[:5], first.states[:5])
    assert r.cost == pytest.approx(first.cost, rel=1e-5)


def _problem(text: str):
    formula = compile_spec(text, PHI1.dt, REGIONS)
    a = PHI1.agents[0]
    planner = AgentPlanner(a.id, PHI1.dynamics, a.start, formula, REGIONS, PHI1.horizon, PHI1.rho, a.cost_weights,
                           PlannerOptions(encoding="full"), workspace=PHI1.workspace)
    return formula, planner._problem


@pytest.mark.parametrize("text, changes", [
    ("G !unsafe & F[5.5,7.5] G[0,1.5] goal", True),  # goal at a step is in the G window of several F branches
    ("G !unsafe & F[2,6] !unsafe & F[8.5,10] goal", True),  # !unsafe under F holds anyway (G !unsafe)
    ("F[4,7] (G[0,2] goal | G[0,2] unsafe) & G[9,10] goal", True),
    ("G !unsafe & G[1,2] goal", False),  # infeasible; nothing repeated: the plain model
])
def test_the_census_encoding_keeps_the_optimum_with_fewer_rows(text: str, changes: bool) -> None:
    formula, p = _problem(text)
    census = leaf_census(p)
    assert (census is not None) == changes
    (plain, plain_sol), (shared, shared_sol) = (solve_full(p, [], None, census=c) for c in (None, census))
    assert shared_sol.status == plain_sol.status
    assert (shared.model.num_rows < plain.model.num_rows) == changes
    if plain_sol.status == "optimal":
        assert shared.input_cost(shared_sol.x) == pytest.approx(plain.input_cost(plain_sol.x), rel=1e-4, abs=1e-6)
        outputs = shared.states(shared_sol.x) @ PHI1.dynamics.C.T
        assert robustness(formula, outputs, REGIONS) >= PHI1.rho - 1e-6


@pytest.mark.parametrize("text, shared", [
    ("G !unsafe & F[5.5,7.5] G[0,1.5] goal", True),
    ("F[4,7] G[0,1] goal & G[9,10] goal", False),  # each goal leaf is needed twice at most
])
def test_a_leaf_needed_three_times_or_more_gets_its_own_indicator(text: str, shared: bool) -> None:
    formula, p = _problem(text)
    program = new_program(p)
    encoder = FullEncoder(program, lambda leaf: spec_requirement(p, leaf), lambda leaf: None, p.continuous,
                          census=leaf_census(p))
    encoder.encode(formula, 0)
    assert bool(encoder._indicators) == shared


def test_fast_mode_routes_a_choice_heavy_task_to_the_shared_full_encoding() -> None:
    scene = hold(1, 14)
    a = scene.agents[0]
    results = [AgentPlanner(a.id, scene.dynamics, a.start, a.formula, scene.regions, scene.horizon, scene.rho,
                            a.cost_weights, PlannerOptions(encoding=e), workspace=scene.workspace).plan()
               for e in ("lazy", "full")]
    default, full = results
    assert default.method == full.method == "full" and default.status == full.status
    if full.status == "feasible":
        assert default.cost == pytest.approx(full.cost, rel=1e-3)


@pytest.mark.parametrize("text, repeats", [
    ("G !unsafe & F goal", False),  # one window each: every leaf once
    ("G !unsafe & (F[0,4] goal | G[8,10] goal)", True),  # goal twice in the formula
    ("F (G[0,1] goal) & G !unsafe", True),  # G's windows overlap from one F step to the next
])
def test_the_census_walk_runs_only_when_a_leaf_can_repeat(text: str, repeats: bool) -> None:
    formula, p = _problem(text)
    assert may_repeat_leaves(formula) == repeats
    if not repeats:
        assert leaf_census(p) is None


@pytest.mark.parametrize("scene", [hold(1, 14), tight(0, 8), stones(0, 12), keys(0, 20)], ids=lambda s: s.name)
@pytest.mark.parametrize("sampled", [False, True])
def test_the_count_of_binaries_is_the_built_models(scene, sampled: bool) -> None:
    a = scene.agents[0]
    p = AgentPlanner(a.id, scene.dynamics, a.start, a.formula, scene.regions, scene.horizon, scene.rho,
                     a.cost_weights, PlannerOptions(sampled=sampled), workspace=scene.workspace)._problem
    program, _ = solve_full(p, [], time.monotonic())  # built; the solve stops at once
    assert full_binary_mix(p)[0] == program.model.num_integer
