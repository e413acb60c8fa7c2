"""Pure hub logic: joint propositions (Alg. 14), Type II rewrites and their cost matrices."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from hub.collisions import YIELDER_CHANGES
from hub.core import HubConfig, HubCore
from hub.groupprops import group_view
from hub.typeii import cost_matrix, instances, ranked_assignments, rewrite
from spec.errors import FormulaError
from spec.geometry import Polytope
from spec.messages import PlanReport
from spec.mtl import compile_spec, to_text
from spec.semantics import critical, robustness, valuation
from spec.templates import classify_group

REGIONS = {
    "wp1": Polytope.box([0.0, 0.0], [1.0, 1.0]),
    "wp2": Polytope.box([4.0, 0.0], [5.0, 1.0]),
}
AGENTS = ("1", "2", "3")


def spec(text: str, agents=AGENTS):
    return compile_spec(text, 1.0, REGIONS, agents)


def still(x: float, y: float, n: int = 6) -> np.ndarray:
    return np.tile([x, y], (n, 1))


def test_joint_proposition_is_the_product_of_its_members_blocks():
    view = group_view(spec("F[0,3] (wp1@1 & wp2@3) & G !wp2@2"))
    joints = {j.name: j.members for j in view.joints.values()}
    assert joints == {"wp1@1 & wp2@3": (("1", "wp1"), ("3", "wp2")), "wp2@2": (("2", "wp2"),)}
    outputs = {"1": still(0.5, 0.5), "2": still(9.0, 9.0), "3": still(6.0, 0.5)}
    traj = view.trajectories(outputs)
    assert traj["wp1@1 & wp2@3"].shape == (6, 4)
    joint = view.regions(REGIONS)["wp1@1 & wp2@3"]
    # agent 1 inside wp1 (depth 0.5), agent 3 one metre right of wp2: the joint distance is -1
    assert joint.signed_distance(traj["wp1@1 & wp2@3"][:1])[0] == pytest.approx(-1.0)
    crit = critical(view.formula, traj, view.regions(REGIONS))
    assert crit.value == pytest.approx(-1.0) and crit.prop == "wp1@1 & wp2@3"
    constraints = view.constraints(crit.leaf, REGIONS, 0.5, "group/1/")
    assert set(constraints) == {"1", "3"}
    assert constraints["3"].kind == "reach" and constraints["3"].polytope is REGIONS["wp2"]
    assert "with agents 1, 3" in constraints["1"].label


def test_joint_robustness_agrees_in_sign_with_the_original():
    formula = spec("F[0,5] (wp1@1 & wp2@2)")
    view = group_view(formula)
    rng = np.random.default_rng(3)
    for _ in range(40):
        outputs = {a: rng.uniform(-1, 6, size=(6, 2)) for a in AGENTS}
        original = robustness(formula, outputs, REGIONS)
        joint = robustness(view.formula, view.trajectories(outputs), view.regions(REGIONS))
        assert (original >= 0) == (joint >= 0)


@pytest.mark.parametrize("text", [
    "F[0,4] G[0,1] (wp1 & wp2)",
    "(!wp1 & !wp2) U[0,4] G[0,1] (wp1 & wp2)",
    "F[0,3] (wp1 & F[1,2] wp2)",
    "F[0,4] wp1 & F[0,4] wp2",
    "F[0,4] G[0,1] wp1 | F[0,3] (wp1 & F[1,1] wp2)",
])
def test_rewrite_names_distinct_agents_and_implies_the_original(text):
    formula = spec(text, agents=None if "@" not in text else AGENTS)
    template = classify_group(formula)
    rng = np.random.default_rng(7)
    for _, assignment in list(ranked_assignments(template, AGENTS, {a: still(2, 2) for a in AGENTS},
                                                 {}, REGIONS))[:4]:
        typed = rewrite(template, assignment, AGENTS)
        assert all(len(set(a)) == len(a) for a in assignment)
        view = group_view(typed)
        for _ in range(30):
            outputs = {a: rng.uniform(-1, 6, size=(6, 2)) for a in AGENTS}
            if robustness(view.formula, view.trajectories(outputs), view.regions(REGIONS)) > 0:
                assert robustness(formula, outputs, REGIONS) >= 0, to_text(typed)


def test_reach_avoid_keeps_every_agent_out_before_the_meeting():
    template = classify_group(spec("(!wp1 & !wp2) U[0,4] G[0,1] (wp1 & wp2)", agents=None))
    typed = to_text(rewrite(template, (("1", "2"),), AGENTS))
    assert typed.count("!wp1@") == 3 and typed.count("!wp2@") == 3
    assert "G[0,1] (wp1@1 & wp2@2)" in typed


def test_cost_matrix_prefers_the_agent_already_there():
    template = classify_group(spec("F[0,4] G[0,1] (wp1 & wp2)", agents=None))
    outputs = {"1": still(4.5, 0.5), "2": still(0.5, 0.5), "3": still(9.0, 9.0)}
    cost = cost_matrix(instances(template)[0], AGENTS, outputs, {}, REGIONS)
    assert cost.shape == (2, 3)
    assert cost[0, 1] < cost[0, 0] < cost[0, 2] and cost[1, 0] < cost[1, 1] < cost[1, 2]
    best = next(ranked_assignments(template, AGENTS, outputs, {}, REGIONS))
    assert best[1] == (("2", "1"),)


def test_sequencing_prices_each_proposition_in_its_accumulated_window():
    template = classify_group(spec("F[0,1] (wp1 & F[2,3] wp2)", agents=None))
    seq = instances(template)[0]
    late = np.vstack([still(9, 9, 4), still(4.5, 0.5, 2)])  # in wp2 only at steps 4, 5: inside [2, 4]
    early = np.vstack([still(4.5, 0.5, 2), still(9, 9, 4)])  # in wp2 at steps 0, 1: outside [2, 4]
    cost = cost_matrix(seq, ("1", "2"), {"1": late, "2": early}, {}, REGIONS)
    assert cost[1, 0] < 0 < cost[1, 1]


def test_group_spec_outside_every_template_is_refused_naming_them():
    config = HubConfig("r", AGENTS, 6, 1.0, 0.05, 0.3, REGIONS, spec("G F wp1", agents=None))
    with pytest.raises(FormulaError, match=r"reachability.*reach-avoid.*sequencing"):
        HubCore(config)


def _segments(outputs: np.ndarray) -> np.ndarray:
    """Control points of straight motion between the samples, (H, 2, 2)."""
    return np.stack([outputs[:-1], outputs[1:]], axis=1)


def test_joint_view_of_reach_avoid_leaves_the_closing_segment_free_like_the_original():
    """Regression (reachavoid3 at rho 0.31): joint names hid the pattern, so the hub's valuation asked
    agent 1 to stay out of wp1 on the very segment that ends inside wp1 -- a leaf no plan can meet."""
    formula = spec("(!wp1 & !wp2) U[0,4] G[0,1] (wp1 & wp2)", agents=None)
    view = group_view(rewrite(classify_group(formula), (("1", "2"),), AGENTS))
    enter = lambda xs: np.array([[x, 0.5] for x in xs])  # noqa: E731
    outputs = {"1": enter([-3, -2, -1, 0.5, 0.5, 0.5]), "2": enter([8, 7, 6, 4.5, 4.5, 4.5]), "3": still(2.5, 5.0)}
    hulls = {a: _segments(y) for a, y in outputs.items()}
    assert robustness(formula, outputs, REGIONS, hull=hulls) > 0
    crit = valuation(view.formula, view.trajectories(outputs), view.regions(REGIONS), hull=view.trajectories(hulls))
    assert crit.value >= 0, crit.leaf


def _report(agent: str, round_: int, outputs: np.ndarray, feasible: bool = True) -> PlanReport:
    n = len(outputs)
    states = np.hstack([outputs, np.zeros((n, 2))])
    return PlanReport("r", agent, round_, 0, "feasible" if feasible else "infeasible", outputs, states,
                      np.zeros((n - 1, 2)), 0.0, 0.0, (), None if feasible else "infeasible: cannot hold")


def test_partners_failing_on_one_group_leaf_block_it_and_the_hub_moves_on():
    """Regression: the first failed partner's undo left the second with nothing new, so the hub ended with
    'agent 2 cannot meet its own spec' though only the shared group leaf had failed."""
    formula = spec("F[0,5] (wp1@1 & wp2@2)")
    config = HubConfig("r", AGENTS, 5, 1.0, 0.05, 0.3, REGIONS, formula, continuous=False)
    hub = HubCore(config)
    far = {"1": still(-3.0, 5.0), "2": still(8.0, 5.0), "3": still(2.5, -5.0)}
    commands = hub.start()
    for command in commands:
        commands_next = hub.on_report(_report(command.agent, command.round, far[command.agent]))
    leaf_round = {c.agent for c in commands_next}
    assert leaf_round == {"1", "2"}
    for command in commands_next:
        later = hub.on_report(_report(command.agent, command.round, far[command.agent], feasible=False))
    assert hub.outcome is None, hub.outcome.explanation  # not given up: another step is tried
    assert {c.agent for c in later} == {"1", "2"}
    assert [e["kind"] for e in hub.events].count("group_backtrack") == 1


def test_the_agent_that_yields_stops_changing_sides_when_the_robustness_keeps_swapping():
    """Regression (generate --agents 12, 200 hub rounds at one step): the yielder was chosen afresh every round
    by the robustness of the newest plans, so the rule swapped sides for good and both agents re-planned
    back and forth; now the yielder of a pair changes at most YIELDER_CHANGES times per cycle."""
    config = HubConfig("r", AGENTS, 5, 1.0, 0.05, 0.3, REGIONS, None, continuous=False,
                       workspace=Polytope.box([-10.0, -10.0], [10.0, 10.0]))
    hub = HubCore(config)
    meet = {"1": np.array([[0.0, 0.0], [1, 0], [2, 0], [2, 0], [2, 0], [2, 0]]),
            "2": np.array([[4.0, 0.0], [3, 0], [2.1, 0], [2.1, 0], [2.1, 0], [2.1, 0]]), "3": still(-5.0, 5.0)}

    def report(agent, round_, value):
        r = _report(agent, round_, meet[agent])
        return PlanReport(r.run, r.agent, r.round, 0, "feasible", r.outputs, r.states, r.inputs, value, 0.0, ())

    values = {"1": 0.2, "2": 0.5, "3": 1.0}
    for command in hub.start():
        asked = hub.on_report(report(command.agent, command.round, values[command.agent]))
    yielders = []
    for _ in range(8):  # the plans still meet; whoever re-plans comes back with the higher robustness
        added = [c.agent for c in asked if any(type(a).__name__ == "AddConstraints" for a in c.actions)]
        yielders.append(added)
        values = {a: values[a] + (1.0 if a in added else 0.0) for a in values}
        for command in asked:
            later = hub.on_report(report(command.agent, command.round, values[command.agent]))
        asked = later
    assert yielders[0] == ["1"]  # the lower robustness yields first
    changes = sum(a != b for a, b in itertools.pairwise(yielders))
    assert changes == YIELDER_CHANGES and yielders[-1] == yielders[-2] == yielders[-3]


def test_every_group_conjunct_has_its_own_backtrack_budget_and_a_failed_cycle_does_not_end_coordination():
    """Regression (generate --agents 48): 16 independent groups shared 6 backtracks, the open-loop cycle gave
    up after 5 rounds ('every choice of critical step is blocked'), and every later step gave up at once with
    0 rounds, so the hub never coordinated again (35 contacts)."""
    one = HubCore(HubConfig("r", AGENTS, 5, 1.0, 0.05, 0.3, REGIONS, spec("F[0,5] (wp1@1 & wp2@2)"),
                            continuous=False))
    two = HubCore(HubConfig("r", AGENTS, 5, 1.0, 0.05, 0.3, REGIONS,
                            spec("F[0,5] (wp1@1 & wp2@2) & F[0,5] wp2@3"), continuous=False))
    assert (one.backtrack_budget, two.backtrack_budget) == (6, 12)
    far = {"1": still(-3.0, 5.0), "2": still(8.0, 5.0), "3": still(2.5, -5.0)}
    for command in two.start():
        two.on_report(_report(command.agent, command.round, far[command.agent]))
    two._backtracks = two.backtrack_budget + 1  # used up: the cycle gives up
    two._finish("infeasible", "used up")
    commands = two.begin_step(1, executed={a: np.hstack([far[a][:2], np.zeros((2, 2))]) for a in AGENTS})
    assert two._backtracks == 0 and commands, "the next step searches afresh"


def test_constraint_changes_a_cycle_ended_before_sending_go_out_with_the_next_round():
    """Regression (generate --agents 48): a cycle that ended infeasible threw away the drops and adds it had
    already booked in its batches, so agents held constraints the hub had forgotten (and then failed with
    'cannot meet its own spec' on a collision constraint the hub did not know it had sent)."""
    from spec.messages import DropConstraints

    hub = HubCore(HubConfig("r", AGENTS, 5, 1.0, 0.05, 0.3, REGIONS, None, continuous=False))
    far = {"1": still(-3.0, 5.0), "2": still(8.0, 5.0), "3": still(2.5, -5.0)}
    for command in hub.start():
        hub.on_report(_report(command.agent, command.round, far[command.agent]))
    assert hub.settled
    hub._pending["2"].append(DropConstraints("collision/7/"))  # booked in the batches, not sent yet
    hub._finish("infeasible", "agents 1 and 2 cannot keep apart")
    commands = hub.begin_step(1)
    (to_2,) = [c for c in commands if c.agent == "2"]
    assert DropConstraints("collision/7/") in to_2.actions
