"""Group planning end to end in one process: real agent planners, the real hub, the wire codec between.

Every check of "satisfied" recomputes the spec semantics on the returned trajectories.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from agent.planner import plan_agent
from deploy.group import GroupOptions, plan_group, run_reactive
from hub.collisions import min_separation
from hub.core import HubOptions
from spec.scenario import load_scenario, parse_scenario
from spec.semantics import robustness

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def small(agents: str, group: str | None, regions: str, horizon: float = 5.0, events: str = "") -> str:
    """A small TOML scenario: dt 0.5, |a| <= 2, |v| <= 3, workspace [-6, 6] x [-4, 4]."""
    return f"""
name = "test"
dt = 0.5
horizon = {horizon}
rho = 0.05
safety_radius = 0.3
workspace = {{ x = [-6.0, 6.0], y = [-4.0, 4.0] }}
{regions}
[dynamics]
model = "flat_unicycle"
a_max = 2.0
v_max = 3.0
{agents}
{"" if group is None else f'[group]{chr(10)}spec = "{group}"'}
{events}
"""


def agent(ident: str, x: float, y: float, spec: str | None = None) -> str:
    line = "" if spec is None else f'spec = "{spec}"\n'
    return f'[[agents]]\nid = "{ident}"\nstart = [{x}, {y}, 0.0, 0.0]\n{line}'


def assert_satisfied(scenario, outputs) -> None:
    """Own specs, group spec and separation, straight from the spec semantics."""
    for a in scenario.agents:
        if a.formula is not None:
            assert robustness(a.formula, outputs[a.id], scenario.regions) >= 0, a.id
    if scenario.group_formula is not None:
        assert robustness(scenario.group_formula, outputs, scenario.regions) >= 0
    positions = np.stack([outputs[a] for a in scenario.agent_ids])
    gaps = np.linalg.norm(positions[:, None] - positions[None, :], axis=3)
    gaps[np.arange(len(positions)), np.arange(len(positions))] = math.inf
    assert gaps.min() >= scenario.safety_radius


@pytest.mark.parametrize("name", ["reach3", "reachavoid3", "sequence3", "team6", "team12"])
def test_reference_group_tasks_end_satisfied(name):
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    result = plan_group(scenario, GroupOptions(threads=2))
    assert result.status == "satisfied", result.explanation
    assert_satisfied(scenario, {a: r.outputs for a, r in result.reports.items()})
    assert result.satisfied
    if scenario.group_formula is not None and "@" not in scenario.group_spec:
        assert len(result.assignment) == 2 and result.assignments_tried >= 1


def test_type_two_moves_on_when_the_first_assignment_fails():
    # agent 1 is nearest to wp, so it is assigned first; its own spec forbids wp, so that fails
    regions = '[regions.wp]\nbox = { x = [2.0, 3.0], y = [-0.5, 0.5] }\n'
    text = small(agent("1", 1.0, 0.0, "G !wp") + agent("2", -1.0, 0.0), "F[0,3] G[0,0.5] wp", regions)
    scenario = parse_scenario(text, "<test>")
    result = plan_group(scenario)
    assert result.status == "satisfied", result.explanation
    kinds = [e["kind"] for e in result.events]
    assert kinds.index("assigned") < kinds.index("assignment_failed") < len(kinds) - kinds[::-1].index("assigned")
    assert result.events[0]["assignment"] == {"wp": "1"}
    assert result.assignment == {"wp": "2"} and result.assignments_tried == 2
    assert_satisfied(scenario, {a: r.outputs for a, r in result.reports.items()})


def test_crossing_plans_are_separated_by_the_collision_rule():
    # both pass the narrow gate at 2 s in opposite directions: alone, each takes its near edge (0.1 m apart);
    # the gate is tall enough for them to pass side by side
    regions = ('[regions.left]\nbox = { x = [-4.0, -3.0], y = [-0.5, 0.5] }\n'
               '[regions.right]\nbox = { x = [3.0, 4.0], y = [-0.5, 0.5] }\n'
               '[regions.gate]\nbox = { x = [-0.1, 0.1], y = [-0.6, 0.6] }\n')
    agents = (agent("1", -3.5, 0.0, "G[2,2] gate & G[4,5] right")
              + agent("2", 3.5, 0.05, "G[2,2] gate & G[4,5] left"))
    scenario = parse_scenario(small(agents, None, regions), "<test>")
    alone = {a: plan_agent(scenario, a).outputs for a in scenario.agent_ids}
    assert min_separation(alone, scenario.agent_ids) < scenario.safety_radius  # left alone they would collide
    result = plan_group(scenario)
    assert result.status == "satisfied", result.explanation
    assert any(e["kind"] == "collision_avoidance" for e in result.events)
    assert_satisfied(scenario, {a: r.outputs for a, r in result.reports.items()})


def test_infeasible_team_task_names_the_group_requirement():
    regions = '[regions.wp]\nbox = { x = [2.0, 3.0], y = [-0.5, 0.5] }\n'
    agents = agent("1", 1.0, 0.0, "G !wp") + agent("2", -1.0, 0.0)
    scenario = parse_scenario(small(agents, "F[0,3] (wp@1 & wp@2)", regions), "<test>")
    result = plan_group(scenario, GroupOptions(hub=HubOptions(max_backtracks=2)))
    assert result.status == "infeasible" and not result.satisfied
    assert "group spec 'F[0,3] (wp@1 & wp@2)' cannot be met" in result.explanation
    assert "be in wp" in result.explanation or "wp@1" in result.explanation
    assert "agent 1" in result.explanation


def test_type_two_with_no_working_assignment_says_how_many_were_tried():
    regions = '[regions.wp]\nbox = { x = [2.0, 3.0], y = [-0.5, 0.5] }\n'
    agents = agent("1", 1.0, 0.0, "G !wp") + agent("2", -1.0, 1.0, "G !wp")
    scenario = parse_scenario(small(agents, "F[0,3] wp", regions), "<test>")
    result = plan_group(scenario, GroupOptions(hub=HubOptions(max_backtracks=1)))
    assert result.status == "infeasible"
    assert "no assignment of agents worked (2 tried)" in result.explanation


def test_reactive_loop_follows_a_moved_waypoint():
    regions = ('[regions.wp]\nbox = { x = [2.0, 3.0], y = [-0.5, 0.5] }\n'
               '[regions.goal]\nbox = { x = [-1.0, 1.0], y = [-3.5, -2.5] }\n')
    agents = agent("1", -2.0, 0.0, "G[7,8] goal") + agent("2", -2.0, 2.0, "G[7,8] goal")
    events = '[[events]]\ntime = 1.0\nkind = "move"\nregion = "wp"\nto = [-2.5, -2.0]\n'
    scenario = parse_scenario(small(agents, "F[2,5] wp", regions, horizon=8.0, events=events), "<test>")
    result = run_reactive(scenario)
    assert result.status == "satisfied", result.explanation
    assert any(e["kind"] == "regions_changed" and e["step"] == 2 for e in result.events)
    outputs = {a: r.outputs for a, r in result.reports.items()}
    assert result.regions["wp"].contains(np.array([[-2.5, -2.0]]))[0]
    assert_satisfied(dataclasses.replace(scenario, regions=result.regions), outputs)
    assert len(result.step_s) == scenario.horizon
