"""The lazy MILP planner (Algorithm 5, fast and exact mode) on the shipped one-robot scenes.

Every plan is checked with ``spec.semantics`` on the original regions and
against the dynamics, not with the planner's own bookkeeping.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from agent import AgentPlanner, PlannerOptions, PlanResult, plan_agent
from agent.lazy_fast import PROOF_FACTOR
from spec.errors import UnknownNameError, UsageError
from spec.geometry import Polytope
from spec.messages import HubConstraint
from spec.scenario import Scenario, default_scenario_path, load_scenario, parse_scenario
from spec.semantics import robustness

SCENARIOS = default_scenario_path().parent
PHI1 = load_scenario(SCENARIOS / "phi1.toml")
PHI2 = load_scenario(SCENARIOS / "phi2.toml")
MODES = ("fast", "exact")


def planner(scenario: Scenario, **options) -> AgentPlanner:
    a = scenario.agents[0]
    return AgentPlanner(a.id, scenario.dynamics, a.start, a.formula, scenario.regions, scenario.horizon,
                        scenario.rho, a.cost_weights, PlannerOptions(**options), workspace=scenario.workspace)


def variant(old: str, new: str, base: str = "phi1") -> Scenario:
    text = (SCENARIOS / f"{base}.toml").read_text()
    assert old in text
    return parse_scenario(text.replace(old, new), f"{base} variant")


def assert_dynamics(scenario: Scenario, r: PlanResult) -> None:
    """The plan is a trajectory of the model from the start, inside the input, state and workspace bounds."""
    d = scenario.dynamics
    assert np.allclose(r.states[0], scenario.agents[0].start)
    assert np.allclose(r.states[1:], r.states[:-1] @ d.A.T + r.inputs @ d.B.T, atol=1e-6)
    assert np.all(r.inputs >= d.u_min - 1e-6) and np.all(r.inputs <= d.u_max + 1e-6)
    assert np.all(r.states >= d.x_min - 1e-6) and np.all(r.states <= d.x_max + 1e-6)
    assert np.all(scenario.workspace.contains(r.outputs, tol=1e-6))
    assert r.cost == pytest.approx(float(np.sum(np.abs(r.inputs) * scenario.agents[0].cost_weights)))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("scenario", [PHI1, PHI2], ids=["phi1", "phi2"])
def test_phi1_and_phi2_plan_with_the_desired_robustness(scenario: Scenario, mode: str) -> None:
    r = planner(scenario, mode=mode).plan()
    assert r.status == "feasible"
    assert robustness(scenario.agents[0].formula, r.outputs, scenario.regions) >= scenario.rho - 1e-6
    assert r.robustness >= scenario.rho - 1e-6
    assert_dynamics(scenario, r)
    assert r.iterations >= 2 and r.binaries > 0 and r.constraints


@pytest.mark.parametrize("mode", MODES)
def test_phi1_lazy_cost_equals_the_full_encoding_optimum(mode: str) -> None:
    lazy = planner(PHI1, mode=mode).plan()
    full = planner(PHI1, encoding="full").plan()
    # continuous: G !unsafe holds over the H segments (4 face binaries each), which cover every sample
    assert full.status == "feasible" and full.binaries == 4 * PHI1.horizon
    assert lazy.cost == pytest.approx(full.cost, rel=1e-6)
    assert lazy.binaries < full.binaries


def test_phi2_fast_cost_is_within_two_percent_of_the_full_optimum() -> None:
    lazy = planner(PHI2).plan()
    full = planner(PHI2, encoding="full").plan()
    assert lazy.cost <= full.cost * 1.02 + 1e-9


@pytest.mark.parametrize("mode", MODES)
def test_goal_unreachable_in_time_is_infeasible_in_spec_terms(mode: str) -> None:
    r = planner(variant("G[8.5,10] goal", "G[1,2] goal"), mode=mode).plan()
    assert r.status == "infeasible"
    assert re.search(r"'be in goal at (1\.0|1\.5|2\.0) s'", r.explanation)  # fast: the first conflict it met
    assert "start state (x=-8, y=1.5, vx=0, vy=0)" in r.explanation
    assert "row" not in r.explanation


@pytest.mark.parametrize("mode", MODES)
def test_goal_inside_the_unsafe_set_names_both_requirements(mode: str) -> None:
    scenario = variant("box = { x = [6.0, 9.0], y = [-2.0, 1.0] }", "box = { x = [-2.5, 0.5], y = [-1.5, 1.5] }")
    r = planner(scenario, mode=mode).plan()
    assert r.status == "infeasible"
    # continuous: the unsafe constraint that meets the goal at t is a segment ending or starting there
    # (exact: t = 8.5 s, where G[8.5,10] starts; fast: the first conflict it met, which may be later)
    found = re.search(r"'be in goal at (\d+\.\d) s' and 'stay out of unsafe (at|from) ([\d.]+) s", r.explanation)
    assert found and 8.5 <= float(found[1]) <= 10.0 and abs(float(found[3]) - float(found[1])) <= 0.5


TRAP_SCENE = parse_scenario(
    (SCENARIOS / "phi1.toml").read_text()
    .replace("[regions.goal]", "[regions.trap]\nbox = { x = [-2.0, 0.0], y = [-1.0, 1.0] }\n\n[regions.goal]")
    .replace('spec = "G !unsafe & G[8.5,10] goal"', 'spec = "G !unsafe & F[8.5,10] (trap | goal)"'),
    "trap",
)


def test_exact_mode_backtracks_out_of_a_first_choice_that_cannot_work() -> None:
    # trap lies inside unsafe and is nearer than goal: the valuation picks it first, the MILP
    # turns infeasible, the IIS {be in trap, stay out of unsafe} goes to NF, and goal wins
    p = planner(TRAP_SCENE, mode="exact")
    r = p.plan()
    assert r.status == "feasible"
    conflicts = [{q.label for q in c} for c in p._search.state.conflicts]
    assert {"be in trap at 10.0 s", "stay out of unsafe at 10.0 s"} in conflicts
    assert robustness(TRAP_SCENE.agents[0].formula, r.outputs, TRAP_SCENE.regions) >= TRAP_SCENE.rho - 1e-6
    assert TRAP_SCENE.regions["goal"].contains(r.outputs[17:], tol=1e-6).any()


def test_fast_mode_weighs_both_sides_of_the_disjunction() -> None:
    r = planner(TRAP_SCENE).plan()
    assert r.status == "feasible"
    assert robustness(TRAP_SCENE.agents[0].formula, r.outputs, TRAP_SCENE.regions) >= TRAP_SCENE.rho - 1e-6
    full = planner(TRAP_SCENE, encoding="full").plan()
    assert r.cost <= full.cost * 1.1


def test_hub_constraints_are_enforced_with_the_margin_and_dropped_by_tag() -> None:
    p = planner(PHI1)
    base = p.plan()
    waypoint = Polytope.box([-1.0, -4.5], [1.0, -3.0])
    p.add_constraints([HubConstraint("reach", 10, waypoint, "group/a1", "be in wp1 at 5.0 s (group)")])
    r = p.plan()
    assert r.status == "feasible"
    assert waypoint.signed_distance(r.outputs[10]) >= PHI1.rho - 1e-6
    assert "be in wp1 at 5.0 s (group)" in r.constraints
    assert robustness(PHI1.agents[0].formula, r.outputs, PHI1.regions) >= PHI1.rho - 1e-6
    assert 10 in p.constrained_steps
    p.drop_constraints("group/")
    again = p.plan()
    assert "be in wp1 at 5.0 s (group)" not in again.constraints
    assert again.cost == pytest.approx(base.cost, rel=1e-6)


def test_an_impossible_hub_constraint_is_explained_by_its_label() -> None:
    p = planner(PHI1, mode="exact")
    far = Polytope.box([8.0, 3.0], [9.5, 4.5])
    p.add_constraints([HubConstraint("reach", 2, far, "group/a1", "be in wp2 with agents 1,2 at 1.0 s (group)")])
    r = p.plan()
    assert r.status == "infeasible"
    assert "'be in wp2 with agents 1,2 at 1.0 s (group)'" in r.explanation


def test_avoid_hub_constraint_keeps_the_agent_out() -> None:
    p = planner(PHI1)
    first = p.plan()
    square = Polytope.box(first.outputs[12] - 0.3, first.outputs[12] + 0.3)
    p.add_constraints([HubConstraint("avoid", 12, square, "collision/2", "keep clear of agent 2 at 6.0 s")])
    r = p.plan()
    assert r.status == "feasible"
    assert -square.signed_distance(r.outputs[12]) >= PHI1.rho - 1e-6


@pytest.mark.parametrize("mode", MODES)
def test_receding_horizon_keeps_the_executed_past_and_replans_the_rest(mode: str) -> None:
    p = planner(PHI1, mode=mode)
    first = p.plan()
    executed = first.states[:7].copy()
    executed[-1, :2] += [0.15, -0.1]  # the robot drifted a little
    p.recede(6, executed)
    r = p.plan(deadline_s=5.0)
    assert r.status == "feasible"
    assert np.allclose(r.states[:7], executed)
    d = PHI1.dynamics
    assert np.allclose(r.states[7:], r.states[6:-1] @ d.A.T + r.inputs[6:] @ d.B.T, atol=1e-6)
    assert robustness(PHI1.agents[0].formula, r.outputs, PHI1.regions) >= 0.0
    assert all(k >= 6 for k in p.constrained_steps)


def test_moved_regions_are_planned_around() -> None:
    p = planner(PHI1)
    p.plan()
    moved = dict(PHI1.regions)
    moved["unsafe"] = PHI1.regions["unsafe"].translate([1.5, -0.5])
    p.update_regions(moved)
    r = p.plan()
    assert r.status == "feasible"
    assert robustness(PHI1.agents[0].formula, r.outputs, moved) >= PHI1.rho - 1e-6


def test_the_same_regions_again_keep_the_search_warm() -> None:
    p = planner(PHI1)
    first = p.plan()
    p.update_regions({name: Polytope(r.A.copy(), r.b.copy()) for name, r in PHI1.regions.items()})
    again = p.plan()
    assert again.status == "feasible" and again.iterations == 1  # the constraints found before still hold it
    assert again.constraints == first.constraints


@pytest.mark.parametrize("mode", MODES)
def test_nonholonomic_guard_keeps_the_robot_moving(mode: str) -> None:
    r = planner(PHI1, mode=mode, nonholonomic_guard=0.2).plan()
    assert r.status == "feasible"
    speed = np.abs(r.states[1:, 2:]).max(axis=1)
    assert np.all(speed >= 0.2 - 1e-6)
    assert robustness(PHI1.agents[0].formula, r.outputs, PHI1.regions) >= PHI1.rho - 1e-6


def test_a_tiny_budget_returns_the_best_trajectory_so_far_marked_timeout() -> None:
    r = planner(load_scenario(SCENARIOS / "hard1.toml"), mode="exact").plan(deadline_s=0.02)
    assert r.status == "timeout"
    assert r.states.shape == (41, 4) and np.all(np.isfinite(r.states))


@pytest.mark.filterwarnings("ignore:PULP_CBC_CMD is deprecated:DeprecationWarning")
def test_pulp_cbc_gives_the_same_plan_as_highs() -> None:
    highs = planner(PHI1).plan()
    cbc = planner(PHI1, solver="PULP_CBC_CMD").plan()
    assert cbc.status == "feasible"
    assert cbc.cost == pytest.approx(highs.cost, rel=1e-4)


@pytest.mark.filterwarnings("ignore:PULP_CBC_CMD is deprecated:DeprecationWarning")
def test_pulp_cbc_runs_the_exact_mode_and_the_full_encoding() -> None:
    exact = planner(PHI1, mode="exact", solver="PULP_CBC_CMD").plan()
    full = planner(PHI1, encoding="full", solver="PULP_CBC_CMD").plan()
    assert exact.status == full.status == "feasible"
    assert exact.cost == pytest.approx(full.cost, rel=1e-4)


def test_plan_agent_uses_the_scenario() -> None:
    r = plan_agent(PHI1, "1")
    assert r.status == "feasible"
    with pytest.raises(UnknownNameError, match="agent '7'"):
        plan_agent(PHI1, "7")


@pytest.mark.parametrize("options, error, text", [
    ({"encoding": "fullest"}, UnknownNameError, "encoding 'fullest'"),
    ({"mode": "quick"}, UnknownNameError, "mode 'quick'"),
    ({"solver": "NO_SUCH"}, UnknownNameError, "solver 'NO_SUCH'"),
    ({"threads": 0}, UsageError, "threads"),
    ({"time_limit_s": -1.0}, UsageError, "time_limit_s"),
    ({"nonholonomic_guard": 0.0}, UsageError, "nonholonomic_guard"),
])
def test_bad_options_are_reported_by_name(options: dict, error: type, text: str) -> None:
    with pytest.raises(error, match=text):
        planner(PHI1, **options)


def test_bad_start_and_weights_are_reported() -> None:
    a = PHI1.agents[0]
    with pytest.raises(UsageError, match="start state"):
        AgentPlanner("1", PHI1.dynamics, np.zeros(3), a.formula, PHI1.regions, PHI1.horizon, PHI1.rho, a.cost_weights)
    with pytest.raises(UsageError, match="cost_weights"):
        AgentPlanner("1", PHI1.dynamics, a.start, a.formula, PHI1.regions, PHI1.horizon, PHI1.rho,
                     np.array([1.0, -1.0]))


def test_fast_mode_stays_with_lps_on_phi1() -> None:
    r = planner(PHI1).plan()
    # continuous: the face search also rescans every chain after an improvement (one more LP or two); phi1 is
    # conjunctive, so the branch and bound over the faces follows with at most PROOF_FACTOR times its LPs
    assert r.milp_solves == 0 and r.lp_solves <= 12 + math.ceil(PROOF_FACTOR * 12)


def test_fast_mode_takes_the_cheap_side_of_the_disjunction_in_hard1() -> None:
    # goalA is nearer (the valuation's first pick) but walled in; goalB is open
    hard = load_scenario(SCENARIOS / "hard1.toml")
    r = planner(hard).plan()
    assert r.status == "feasible"
    assert robustness(hard.agents[0].formula, r.outputs, hard.regions) >= hard.rho - 1e-6
    assert hard.regions["goalB"].contains(r.outputs, tol=1e-6).any()
    assert not hard.regions["goalA"].contains(r.outputs, tol=1e-6).any()
