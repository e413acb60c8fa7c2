"""The hub's separation rules at team scale: faces that follow a pass, rounds that hold still what they rely on,
and a generated team whose first collision round is separation-feasible."""
from __future__ import annotations

import math

import numpy as np

from deploy.generate import generate_scenario
from deploy.group import GroupRun
from hub.collisions import COLLISION_TAG, Conflict, Escalation
from hub.core import HubConfig, HubCore
from hub.faces import candidate_directions, face_directions, room
from spec.geometry import Polytope
from spec.messages import AddConstraints, HubCommand, PlanReport
from spec.scenario import parse_scenario

SEPARATION = 0.716


def test_faces_follow_a_pass_instead_of_one_side_for_the_whole_run():
    # the other robot passes agent l on its right: the relative position turns from 90 to -90 degrees
    angles = np.radians(np.linspace(90.0, -90.0, 9))
    relative = [0.5 * np.array([[math.cos(a), math.sin(a)]]) for a in angles]
    directions = candidate_directions(2)
    allowed = np.ones((len(relative), len(directions)), dtype=bool)
    chosen = face_directions(relative, allowed, SEPARATION, directions)
    picked = np.degrees(np.arctan2(directions[chosen, 1], directions[chosen, 0]))
    assert all(abs(p - math.degrees(a)) <= 45.0 for p, a in zip(picked, angles))  # each near where it is
    turns = np.abs((np.diff(picked) + 180.0) % 360.0 - 180.0)
    assert turns.max() <= 30.0 + 1e-9  # never flips sides from one step to the next


def test_a_step_without_room_gets_no_face_and_splits_the_run():
    relative = [np.array([[0.3, 0.0]])] * 3
    directions = candidate_directions(2)
    allowed = np.ones((3, len(directions)), dtype=bool)
    allowed[1] = False
    chosen = face_directions(relative, allowed, SEPARATION, directions)
    assert chosen[1] is None and chosen[0] == chosen[2] == 0  # 0 degrees: where the relative position is


def test_room_is_judged_on_the_sets_held_together_not_one_by_one():
    # a corridor |y| <= 1, and a face from this round keeping the robot at x >= 2: each alone leaves room 0.5 m
    # beyond the line through the origin up and to the left (135 degrees), together they do not
    corridor = Polytope.box([-5.0, -1.0], [5.0, 1.0])
    right = Polytope.box([2.0, -5.0], [5.0, 5.0])
    directions = candidate_directions(2)
    angles = np.degrees(np.arctan2(directions[:, 1], directions[:, 0]))
    up_left, east = int(np.argmin(np.abs(angles - 135.0))), int(np.argmin(np.abs(angles)))
    line = [np.array([[0.0, 0.0]])]
    alone = [bool(room([[held]], line, 0.5, 0.05, directions)[0, up_left]) for held in (corridor, right)]
    together = room([[corridor, right]], line, 0.5, 0.05, directions)[0]
    assert alone == [True, True] and not together[up_left]
    assert together[east]  # to the right there is room in both at once
    assert not room([[corridor, Polytope.box([-5.0, 2.0], [5.0, 3.0])]], line, 0.1, 0.05, directions).any()


def test_a_round_never_moves_a_plan_that_another_rule_holds_fixed():
    # agents 1, 2, 3 in a row 0.5 m apart: 2 yields to 1, and 3 would yield to 2 (whose plan is about to change)
    outputs = {a: np.tile([float(i) * 0.5, 0.0], (5, 1)) for i, a in enumerate(("1", "2", "3"))}
    conflicts = [Conflict("1", "2", 2, 0.5), Conflict("2", "3", 2, 0.5)]
    escalation = Escalation(SEPARATION, 0.05, 0.5, Polytope.box([-10.0, -10.0], [10.0, 10.0]))
    tags = iter(range(100))
    rules, stuck = escalation.rules(conflicts, outputs, None, {"1": 3.0, "2": 2.0, "3": 1.0}, ("1", "2", "3"),
                                    (), {}, lambda: f"{COLLISION_TAG}{next(tags)}/")
    assert not stuck
    moving = {a for r in rules for a in r.constraints}
    kept = {a for r in rules for a in r.pair} - moving
    assert moving == {"2"} and kept == {"1"}  # the pair (2, 3) waits for 2's new plan
    # the next round, on 2's new plan, the pair (2, 3) gets its rule: 3 yields, 2 is held fixed
    rules, _ = escalation.rules(conflicts[1:], outputs, None, {"1": 3.0, "2": 2.0, "3": 1.0}, ("1", "2", "3"),
                                (), {}, lambda: f"{COLLISION_TAG}{next(tags)}/")
    assert [set(r.constraints) for r in rules] == [{"3"}]


def _report(agent: str, round_: int, outputs: np.ndarray, robustness: float, from_step: int = 0) -> PlanReport:
    n = len(outputs)
    return PlanReport("r", agent, round_, from_step, "feasible", outputs, np.hstack([outputs, np.zeros((n, 2))]),
                      np.zeros((n - 1, 2)), robustness, 0.0, ())


def _answer(hub: HubCore, commands: list[HubCommand], plans: dict[str, np.ndarray]) -> list[HubCommand]:
    later: list[HubCommand] = []
    for command in commands:
        later = hub.on_report(_report(command.agent, command.round, plans[command.agent],
                                      {"1": 0.2, "2": 0.5}[command.agent], hub.step))
    return later


def test_a_pair_that_meets_again_at_a_later_step_keeps_one_line_both_sides():
    """Regression (generate --agents 48, every agent re-planning every step): the keeper of a pair re-planned
    into the yielder's way at the next step, the yielder got a face against that plan, and the pair took
    4 rounds at every step swapping sides; a pair that meets again while it holds a rule now gets faces
    for both agents about one line, which hold however both re-plan."""
    config = HubConfig("r", ("1", "2"), 5, 1.0, 0.05, 0.3, {}, None, continuous=False,
                       workspace=Polytope.box([-10.0, -10.0], [10.0, 10.0]))
    hub = HubCore(config)
    line = lambda *xs: np.array([[x, 0.0] for x in xs])  # noqa: E731
    meet = {"1": line(0, 1, 2, 2, 2, 2), "2": line(4, 3, 2.1, 2.1, 2.1, 2.1)}
    asked = _answer(hub, hub.start(), meet)
    assert _collision_agents(asked) == {"1"}  # the lower robustness yields alone, the other's plan held fixed
    apart = {"1": line(0, 1, 1.2, 1.2, 1.2, 1.2), "2": meet["2"]}
    assert not _answer(hub, asked, apart) and hub.outcome is not None and hub.outcome.status == "satisfied"
    again = {"1": apart["1"], "2": line(4, 3, 1.3, 1.3, 1.3, 1.3)}  # at step 1 agent 2's new plan meets 1's
    asked = _answer(hub, hub.begin_step(1, executed={a: np.hstack([p[:2], np.zeros((2, 2))])
                                                     for a, p in apart.items()}), again)
    assert _collision_agents(asked) == {"1", "2"}
    labels = [x.label for c in asked for a in c.actions if isinstance(a, AddConstraints) for x in a.constraints
              if x.tag.startswith(COLLISION_TAG)]
    assert labels and all("midline" in label for label in labels)


def _collision_agents(commands: list[HubCommand]) -> set[str]:
    return {c.agent for c in commands for action in c.actions if isinstance(action, AddConstraints)
            and any(x.tag.startswith(COLLISION_TAG) for x in action.constraints)}


def test_a_generated_team_of_24_meets_its_first_separation_rules_and_settles_satisfied():
    """Regression (generate --agents 48, live): separation faces were infeasible from the first round for
    robots starting in one column (one face for a whole run of close steps; 3 robots that could not stand
    0.716 m apart in a 2 x 2 waypoint; faces against a neighbour that re-planned in the same round): 8 of
    the 13 agents given first rules failed them. A few still may (two faces a step apart against an obstacle
    and a waypoint: no room test of one step sees that); the hub's next round repairs them."""
    scenario = parse_scenario(generate_scenario(24, seed=0), "<generated 24>")
    first_rules: set[str] | None = None
    failed_first: list[str] = []
    with GroupRun(scenario) as run:
        commands = run.hub.start()
        while commands:
            reports = [r for r in map(run._deliver, commands) if r is not None]
            if first_rules is None and _collision_agents(commands):
                first_rules = _collision_agents(commands)
                failed_first = [r.agent for r in reports if r.agent in first_rules and not r.feasible]
            commands = [c for r in reports for c in run.hub.on_report(r)]
        result = run.result(0.0, scenario.regions)
    assert first_rules, "the generated team has robots that come too close and get separation rules"
    assert len(failed_first) <= len(first_rules) // 5, f"agents {failed_first} could not meet their first rules"
    assert result.status == "satisfied" and result.satisfied
    assert result.min_separation >= run.hub.config.separation - 1e-5


def test_generated_teams_are_well_posed_for_the_planned_separation():
    """Generated robots start well over the planned separation apart, and every group's waypoint, shrunk by
    rho, holds its 3 robots that far apart even in a column (a 2 x 2 one, 1.38 m after shrinking, did not)."""
    for n_agents in (12, 48, 100):
        scenario = parse_scenario(generate_scenario(n_agents, seed=1), f"<generated {n_agents}>")
        separation = HubConfig.from_scenario(scenario).separation
        ys = sorted(a.start[1] for a in scenario.agents)
        assert min(np.diff(ys)) >= 2 * separation - 0.01
        for name, region in scenario.regions.items():
            if name.startswith("wp"):
                corners = region.shrink(scenario.rho).vertices()
                assert min(np.ptp(corners, axis=0)) >= 2 * separation, name
