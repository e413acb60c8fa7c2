"""Type II ranking in the semantics the hub coordinates in (continuous by default, or sampled); a lost
agent's role taken over under a step deadline (pure hub core, in-memory agents)."""
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from agent.core import AgentCore
from hub.core import HubConfig, HubCore, HubOptions
from hub.groupprops import group_view
from hub.membership import Membership, braking_path
from hub.reach import out_of_reach, reach_limits
from hub.typeii import assignment_cost, cost_matrix, instances, ranked_assignments
from spec.dynamics import flat_unicycle
from spec.geometry import Polytope
from spec.messages import AddConstraints, HubCommand, PlanReport
from spec.mtl import compile_spec
from spec.scenario import load_scenario
from spec.semantics import robustness
from spec.templates import classify_group
from spec.wire import AgentState, decode, encode

REGIONS = {"wp1": Polytope.box([0.0, 0.0], [1.0, 1.0])}
FAR = (9.0, 9.0)


def _hull(outputs: np.ndarray, bulge: dict[int, tuple[float, float]]) -> np.ndarray:
    """Control points ``(H, 3, 2)`` of each step's curve: straight (the middle point halfway) unless ``bulge``
    gives step k's middle control point."""
    middle = 0.5 * (outputs[:-1] + outputs[1:])
    for k, point in bulge.items():
        middle[k] = point
    return np.stack([outputs[:-1], middle, outputs[1:]], axis=1)


def test_type_ii_ranking_prices_the_motion_between_the_samples():
    """Agent 1 is deep in wp1 at the samples 2 and 3 but its curve between them leaves wp1 (through
    y = 2.5); agent 2 stays inside, shallower.  ``G[0,1] wp1`` in continuous time needs the whole step:
    only agent 2 holds it, so it is the cheaper one; on the samples alone agent 1 looks better."""
    template = classify_group(compile_spec("F[0,4] G[0,1] wp1", 1.0, REGIONS, None))
    deep = np.array([FAR, FAR, (0.5, 0.5), (0.5, 0.5), FAR, FAR])
    shallow = np.tile([0.8, 0.5], (6, 1))
    outputs = {"1": deep, "2": shallow}
    hulls = {"1": _hull(deep, {2: (0.5, 2.5)}), "2": _hull(shallow, {})}
    agents = ("1", "2")
    (instance,) = instances(template)
    sampled = cost_matrix(instance, agents, outputs, {}, REGIONS)
    continuous = cost_matrix(instance, agents, outputs, {}, REGIONS, hulls)
    assert sampled[0, 0] < sampled[0, 1] < 0  # samples only: agent 1 (depth 0.5) beats agent 2 (depth 0.2)
    assert continuous[0, 1] < 0 < continuous[0, 0]  # continuous: agent 1 leaves wp1 between its samples
    assert next(ranked_assignments(template, agents, outputs, {}, REGIONS))[1] == (("1",),)
    assert next(ranked_assignments(template, agents, outputs, {}, REGIONS, hulls))[1] == (("2",),)
    assert assignment_cost(template, (("2",),), agents, outputs, {}, REGIONS, hulls) == continuous[0, 1]


# ---------------------------------------------------------------- a lost role taken over under a step deadline
FAULTS6 = Path(__file__).resolve().parents[1] / "scenarios" / "faults6.toml"
BOXES = {"wp1": Polytope.box([0.0, 0.0], [1.0, 1.0]), "wp2": Polytope.box([4.0, 0.0], [5.0, 1.0])}
AGENTS = ("1", "2", "3")


def _plan(agent: str, round_: int, outputs: np.ndarray, feasible: bool = True) -> PlanReport:
    n = len(outputs)
    states = np.hstack([outputs, np.zeros((n, 2))])
    return PlanReport("r", agent, round_, 0, "feasible" if feasible else "infeasible", outputs, states,
                      np.zeros((n - 1, 2)), 0.0, 0.0, (), None if feasible else "infeasible: cannot hold")


def _adds(commands: list[HubCommand]) -> list[str]:
    return [c.agent for c in commands if any(isinstance(x, AddConstraints) for x in c.actions)]


def test_a_group_leaf_whose_answers_a_cut_short_cycle_never_read_is_not_counted_as_broken():
    """In realtime a step's states start a new cycle even while the hub waits for answers: the agents hold
    the leaf sent last, but the plans the hub has were made before it.  The hub used to read those as plans
    that break their own constraint: the leaf blocked, a backtrack counted, another leaf sent -- once per
    step, until the assignment was given up.  Now it waits for plans that hold the leaf, and blocks it when
    those fail."""
    formula = compile_spec("F[0,5] (wp1@1 & wp2@2)", 1.0, BOXES, AGENTS)
    hub = HubCore(HubConfig("r", AGENTS, 5, 1.0, 0.05, 0.3, BOXES, formula, continuous=False))
    far = {"1": np.tile([-3.0, 5.0], (6, 1)), "2": np.tile([8.0, 5.0], (6, 1)), "3": np.tile([2.5, -5.0], (6, 1))}
    far["1"][4], far["2"][4] = (0.5, 3.0), (4.5, 3.0)  # nearest at step 4: the critical leaf is there
    for command in hub.start():
        leaf_round = hub.on_report(_plan(command.agent, command.round, far[command.agent]))
    assert sorted(_adds(leaf_round)) == ["1", "2"]  # the group leaf goes out; its answers are never read
    executed = {a: np.hstack([far[a][:2], np.zeros((2, 2))]) for a in AGENTS}
    commands = hub.begin_step(1, executed=executed)
    assert _adds(commands) == [] and hub._backtracks == 0  # nothing learnt yet: no new leaf, nothing blocked
    assert {c.agent for c in commands} == set(AGENTS)  # every agent re-plans, 1 and 2 holding the leaf
    for command in commands:
        later = hub.on_report(_plan(command.agent, command.round, far[command.agent], command.agent == "3"))
    assert [e["kind"] for e in hub.events].count("group_backtrack") == 1  # their failure blocks it
    assert hub.outcome is None and sorted(_adds(later)) == ["1", "2"]  # and the next leaf is tried


def test_group_leaves_a_member_cannot_reach_in_time_are_blocked():
    """Agent 1 at rest 10 m left of wp1 (3 m/s, 2 m/s^2): 1.5 s to reach 3 m/s over 2.25 m, then 7.75 m at
    3 m/s, 4.08 s = 8.2 steps of 0.5 s: from step 2 the leaves of steps 3..10 are out of reach; moving at
    3 m/s already, 10 m take 3.33 s = 6.7 steps (3..8).  Without a double integrator: no bound."""
    regions = {"wp1": Polytope.box([10.0, 0.0], [11.0, 1.0]), "wp2": Polytope.box([0.0, 0.0], [1.0, 1.0])}
    limits = reach_limits(flat_unicycle(0.5, a_max=2.0, v_max=3.0))
    assert limits is not None
    view = group_view(compile_spec("F[0,10] (wp1@1 & wp2@2)", 0.5, regions, ("1", "2")))
    (joint,) = view.joints
    at_rest = {"1": np.array([0.0, 0.5, 0.0, 0.0]), "2": np.array([0.5, 0.5, 0.0, 0.0])}
    blocked = out_of_reach(view, at_rest, regions, 2, 30, 0.5, limits)
    assert {leaf.step for leaf in blocked} == set(range(3, 11))
    assert all(leaf.prop == joint and not leaf.negated for leaf in blocked)
    moving = dict(at_rest, **{"1": np.array([0.0, 0.5, 3.0, 0.0])})
    assert {leaf.step for leaf in out_of_reach(view, moving, regions, 2, 30, 0.5, limits)} == set(range(3, 9))
    assert out_of_reach(view, at_rest, regions, 2, 30, 0.5, None) == set()
    slow = flat_unicycle(0.5, a_max=2.0, v_max=3.0)
    assert reach_limits(replace(slow, A=0.9 * slow.A)) is None


def _one_round(core: HubCore, planners: dict[str, AgentCore], commands: list[HubCommand]) -> None:
    """One round's answers read; the agents apply the next round's commands, whose answers come too late."""
    replies = [planners[c.agent].handle(decode(encode(c), HubCommand)) for c in commands]
    for command in [c for r in replies if r is not None for c in core.on_report(decode(encode(r), PlanReport))]:
        planners[command.agent].handle(decode(encode(command), HubCommand))


def test_a_lost_role_is_taken_over_in_time_when_each_step_reads_one_round():
    """Regression (bench faults, realtime trial 17 on a loaded machine: agent 3, bound for wp3, killed at
    step 12; the hub ended 'no assignment worked (53 tried)').  Each step reads one round's answers; the
    robots execute the plans the hub last released.  Agent 2, at rest 11 m from wp3, can be there by 11.5 s
    at the earliest: the hub wasted the steps before on leaves it could not reach and on plans made before
    their leaf, and the deadline (14 s) passed.  Now the team meets the task."""
    scenario = load_scenario(FAULTS6)
    config = HubConfig.from_scenario(scenario, run="m")
    planners = {a: AgentCore.from_scenario("m", scenario, a) for a in scenario.agent_ids}
    core = HubCore(config)
    commands = core.start()
    while commands:
        replies = [planners[c.agent].handle(c) for c in commands]
        commands = [c for r in replies if r is not None for c in core.on_report(r)]
    assert core.assignment["wp3"] == "3"
    released, last = dict(core.reports), dict(core.reports)
    executed = {a: [released[a].states[0]] for a in scenario.agent_ids}
    members = Membership(config)
    for agent in scenario.agent_ids:
        members.update(agent, True)
    members.take(0)
    for step in range(1, scenario.horizon + 1):
        for agent in members.team.agents:
            executed[agent].append(released[agent].states[step])
        if step == scenario.horizon:
            break
        if step == 12:
            members.update("3", False)
        past = {a: np.array(executed[a]) for a in members.team.agents if a in members.alive}
        if members.changed:
            team, _ = members.take(step)
            old, core = core, members.core_for(team, HubOptions())
            x, y, vx, vy = executed["3"][-1]
            core.parked = {"3": braking_path(AgentState("3", step, step * scenario.dt, (x, y, math.atan2(vy, vx)),
                                                        math.hypot(vx, vy)), 2.0, scenario.dt, scenario.horizon)}
            commands = core.resume(step, scenario.regions, past, last, old.round)
        else:
            commands = core.begin_step(step, scenario.regions, past)
        _one_round(core, planners, commands)
        last.update(core.reports)
        if core.outcome is not None and core.outcome.status == "satisfied":
            released.update(core.reports)
    team = members.team.agents
    assert "3" not in team and core.outcome is not None and core.outcome.status == "satisfied", core.outcome
    outputs = {a: np.array(executed[a])[:, :2] for a in team}
    assert robustness(scenario.group_formula, outputs, scenario.regions) >= 0


def test_a_group_task_out_of_reach_is_given_up_at_once_saying_so():
    """Agent 1 is 20 m from wp1 (7.4 s at 3 m/s and 2 m/s^2), the task gives 3 s: the hub asks nobody and
    says why in the outcome (the record's hub notes and the console)."""
    formula = compile_spec("F[0,3] (wp1@1 & wp2@2)", 1.0, BOXES, AGENTS)
    limits = reach_limits(flat_unicycle(1.0, a_max=2.0, v_max=3.0))
    hub = HubCore(HubConfig("r", AGENTS, 5, 1.0, 0.05, 0.3, BOXES, formula, continuous=False, reach_limits=limits))
    where = {"1": np.tile([-20.0, 0.5], (6, 1)), "2": np.tile([4.5, 0.5], (6, 1)), "3": np.tile([2.5, -5.0], (6, 1))}
    for command in hub.start():
        later = hub.on_report(_plan(command.agent, command.round, where[command.agent]))
    assert later == [] and hub.outcome is not None and hub.outcome.status == "infeasible"
    assert ("every step left is blocked, steps 1 to 5 out of reach of agents 1, 2 together (from where they are, "
            "at full speed and acceleration)") in hub.outcome.explanation
