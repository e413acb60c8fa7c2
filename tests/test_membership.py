"""Liveliness-driven membership as pure logic: which team, which task, which events; a core taking over."""
from __future__ import annotations

from agent.core import AgentCore
from hub.core import HubConfig, HubCore, HubOptions
from hub.membership import Membership, team_for
from spec.messages import HubCommand, PlanReport
from spec.scenario import parse_scenario
from spec.semantics import robustness
from spec.wire import decode, encode
from faults_live import SCENARIOS

REACH3 = (SCENARIOS / "reach3.toml").read_text()
TYPE_I = REACH3.replace('spec = "F[0,19] G[0,1] (wp1 & wp2)"', 'spec = "F[0,19] G[0,1] (wp1@1 & wp2@2)"')


def config(text: str) -> HubConfig:
    return HubConfig.from_scenario(parse_scenario(text, "test"), run="m")


def test_type_ii_keeps_its_task_while_enough_agents_are_alive():
    cfg = config(REACH3)
    assert team_for(cfg, {"3", "1"}).agents == ("1", "3")  # scenario (priority) order
    assert team_for(cfg, {"1", "3"}).group_formula is cfg.group_formula
    alone = team_for(cfg, {"2"})
    assert alone.group_formula is None and alone.unsatisfiable == "the group task needs 2 distinct agents, 1 are alive"


def test_type_i_naming_a_lost_agent_is_no_longer_satisfiable():
    cfg = config(TYPE_I)
    assert team_for(cfg, {"1", "2"}).group_formula is cfg.group_formula  # agent 3 is not named
    team = team_for(cfg, {"1", "3"})
    assert team.agents == ("1", "3") and team.group_formula is None
    assert team.unsatisfiable == "the group task names agent 2, which is gone"


def test_events_of_losing_and_regaining_an_agent():
    members = Membership(config(TYPE_I))
    for agent in ("1", "2", "3"):
        members.update(agent, True)
    assert not members.changed and members.take(0)[1] == []
    members.update("2", False)
    assert members.changed
    team, found = members.take(7)
    assert [(e.step, e.kind, e.agents) for e in found] == [(7, "team_changed", ("1", "3")),
                                                           (7, "task_unsatisfiable", ("2",))]
    assert "lost 2" in found[0].detail and "other agents keep their own specs" in found[1].detail
    members.update("2", True)
    team, found = members.take(9)
    assert team.group_formula is not None
    assert [(e.kind, e.agents) for e in found] == [("team_changed", ("1", "2", "3")), ("task_restored", ("2",))]


def settle(core: HubCore, agents: dict[str, AgentCore], commands: list[HubCommand]) -> list[str]:
    """Run hub rounds to the end (every message through the wire codec); the agents that were asked."""
    asked = []
    while commands:
        replies = []
        for command in commands:
            asked.append(command.agent)
            report = agents[command.agent].handle(decode(encode(command), HubCommand))
            replies.append(decode(encode(report), PlanReport))
        commands = [c for r in replies for c in core.on_report(r)]
    assert core.settled
    return asked


def test_a_core_for_the_live_team_takes_over():
    scenario = parse_scenario(TYPE_I, "test")
    cfg = HubConfig.from_scenario(scenario, run="m")
    agents = {a: AgentCore.from_scenario("m", scenario, a) for a in scenario.agent_ids}
    first = HubCore(cfg)
    settle(first, agents, first.start())
    assert first.outcome.status == "satisfied"
    members = Membership(cfg)
    for agent in ("1", "3"):  # agent 2 is gone
        members.update(agent, True)
    team, _ = members.take(0)
    core = members.core_for(team, HubOptions())
    asked = settle(core, agents, core.resume(0, scenario.regions, {}, first.reports, first.round))
    assert core.round > first.round and set(asked) == {"1", "3"}
    assert core.outcome.status == "satisfied" and core.config.group_formula is None
    for agent in ("1", "3"):  # the others keep their own specs
        config = next(a for a in scenario.agents if a.id == agent)
        assert robustness(config.formula, core.reports[agent].outputs, scenario.regions) >= 0


def test_a_lost_agents_braking_robot_is_an_obstacle_the_others_avoid():
    import numpy as np

    from hub.membership import braking_path
    from spec.wire import AgentState

    path = braking_path(AgentState("2", 4, 2.0, (1.0, 2.0, 0.0), 3.0), decel=2.0, dt=0.5, horizon=20)
    assert np.allclose(path[:5], [1.0, 2.0])  # before its state: where it was
    assert np.allclose(path[-1], [1.0 + 3.0 ** 2 / (2 * 2.0), 2.0])  # stopped after v^2 / 2a
    assert np.all(np.diff(path[:, 0]) >= 0)

    scenario = parse_scenario(REACH3, "test")
    cfg = HubConfig.from_scenario(scenario, run="m")
    agents = {a: AgentCore.from_scenario("m", scenario, a) for a in scenario.agent_ids}
    first = HubCore(cfg)
    settle(first, agents, first.start())
    members = Membership(cfg)
    for agent in ("1", "3"):  # agent 2 is gone
        members.update(agent, True)
    team, _ = members.take(0)

    def resumed(parked: dict[str, np.ndarray]) -> HubCore:
        planners = {a: AgentCore.from_scenario("m", scenario, a) for a in scenario.agent_ids}
        settle(first, planners, first.start())
        core = members.core_for(team, HubOptions())
        core.parked = parked
        settle(core, planners, core.resume(0, scenario.regions, {}, first.reports, first.round))
        return core

    alone = resumed({})  # where agent 1 means to pass once the team is 1 and 3: agent 2's robot stands there
    standing = alone.reports["1"].outputs[scenario.horizon // 2]
    core = resumed({"2": np.tile(standing, (scenario.horizon + 1, 1))})
    assert core.outcome.status == "satisfied"
    gap = np.linalg.norm(core.reports["1"].outputs[1:] - standing, axis=1).min()
    assert gap >= scenario.safety_radius - 1e-6
    assert any(e["kind"] == "collision_avoidance" and any("2" in pair[:2] for pair in e["pairs"])
               for e in core.events)


def test_a_restarted_hub_of_the_whole_team_keeps_the_coordination_the_agents_hold():
    """(Dropping it made every agent re-plan alone and the hub find the group and collision constraints
    again under the realtime budget: agents late for several steps after a hub restart.)"""
    from spec.messages import DropConstraints, UpdateRegions

    scenario = parse_scenario(REACH3, "test")
    cfg = HubConfig.from_scenario(scenario, run="m")
    agents = {a: AgentCore.from_scenario("m", scenario, a) for a in scenario.agent_ids}
    first = HubCore(cfg)
    settle(first, agents, first.start())
    held = {a: [c.tag for c, _ in agents[a].planner._hub] for a in scenario.agent_ids}
    assert any(held.values())  # the group task put constraints on some agents
    restarted = HubCore(cfg, HubOptions())
    commands = restarted.resume(0, scenario.regions, {}, first.reports, first.round, keep_constraints=True)
    assert all(not isinstance(x, DropConstraints) for c in commands for x in c.actions)
    asked = settle(restarted, agents, commands)
    assert sorted(asked) == sorted(scenario.agent_ids)  # one round: the plans met everything already
    assert restarted.outcome.status == "satisfied" and restarted.round == first.round + 1
    assert {a: [c.tag for c, _ in agents[a].planner._hub] for a in scenario.agent_ids} == held
    # new regions: the inherited constraints go (this core cannot tell which of them still fit)
    moved = dict(scenario.regions, wp1=scenario.regions["wp1"].translate((0.0, -0.5)))
    commands = restarted.begin_step(1, moved, {a: agents[a].last.states[:2] for a in scenario.agent_ids})
    dropped = {(c.agent, x.tag_prefix) for c in commands for x in c.actions if isinstance(x, DropConstraints)}
    assert dropped == {(a, p) for a in scenario.agent_ids for p in ("group/", "collision/")}
    assert all(any(isinstance(x, UpdateRegions) for x in c.actions) for c in commands)
