"""Continuous time (DESIGN.md §7): the plans hold between the samples, checked independently.

The check never uses the planner's control points or hull values: it samples
the planning model's motion densely (``spec.semantics.dense.dense_outputs``),
judges every spec there with ``spec.semantics`` at margin rho (intervals ten
times finer) and measures the centre distance of every pair at every dense
sample. Scenes are derandomised (numpy generators with fixed seeds).
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from agent import AgentPlanner, PlannerOptions
from deploy.group import plan_group
from spec.dynamics import Dynamics, flat_unicycle
from spec.geometry import Polytope
from spec.mtl import compile_spec
from spec.mtl.ast import Prop
from spec.scenario import default_scenario_path, load_scenario, parse_scenario
from spec.semantics import Leaf, robustness, trajectory_leaves
from spec.semantics.dense import DENSE_PER_STEP, control_points, dense_outputs, motion_model, scaled_formula
from spec.semantics.engine import Semantics, critical_leaf

SCENARIOS = default_scenario_path().parent
TOL = 1e-5


def dense_margin(formula, states: np.ndarray, dt: float, regions, rho: float, model: str) -> float:
    """Robustness minus rho of ``formula`` on the dense motion of ``states``."""
    dense = dense_outputs(states, dt, DENSE_PER_STEP, model)
    return robustness(scaled_formula(formula, DENSE_PER_STEP), dense, regions, rho, grid=DENSE_PER_STEP)


def dense_group_margin(formula, states: dict[str, np.ndarray], dt: float, regions, rho: float, model: str) -> float:
    dense = {a: dense_outputs(s, dt, DENSE_PER_STEP, model) for a, s in states.items()}
    return robustness(scaled_formula(formula, DENSE_PER_STEP), dense, regions, rho, grid=DENSE_PER_STEP)


def dense_separation(states: dict[str, np.ndarray], dt: float, model: str) -> float:
    dense = [dense_outputs(s, dt, DENSE_PER_STEP, model) for s in states.values()]
    gaps = [np.linalg.norm(a - b, axis=1).min() for a, b in itertools.combinations(dense, 2)]
    return min(gaps, default=math.inf)


# ----------------------------------------------------------------------------- the engine is sound

def test_continuous_value_is_a_lower_bound_of_the_dense_robustness() -> None:
    """On random curves and formulas the engine's continuous value never exceeds the dense robustness."""
    rng = np.random.default_rng(7)
    regions = {"p": Polytope.box([0.0, 0.0], [2.0, 2.0]), "q": Polytope.box([3.0, -1.0], [5.0, 1.0])}
    texts = ["G !p", "G[1,3] q", "F[0,4] p & G !q", "(!p) U[0,5] p", "(!q) U[1,4] p", "G (p | q)",
             "F[1,3] G[0,2] q", "G[0,4] F[0,2] p", "(p | q) U[0,6] !p", "!p U q"]
    dt = 0.5
    for trial in range(60):
        text = texts[trial % len(texts)]
        formula = compile_spec(text, 1.0, regions)
        states = np.zeros((9, 4))
        states[0, :2] = rng.uniform(-1, 6, 2)
        states[0, 2:] = rng.uniform(-2, 2, 2)
        for k in range(8):
            a = rng.uniform(-6, 6, 2)
            states[k + 1, :2] = states[k, :2] + dt * states[k, 2:] + dt * dt / 2 * a
            states[k + 1, 2:] = states[k, 2:] + dt * a
        hull = control_points(states, dt, "flat_unicycle")
        value = robustness(formula, states[:, :2], regions, hull=hull)
        dense = dense_outputs(states, dt, 20, "flat_unicycle")
        truth = robustness(scaled_formula(formula, 20), dense, regions, grid=20)
        assert value <= truth + 1e-9, (text, value, truth)


def test_the_critical_leaf_attains_the_root_value_in_continuous_mode() -> None:
    rng = np.random.default_rng(3)
    regions = {"p": Polytope.box([0.0, 0.0], [2.0, 2.0]), "q": Polytope.box([3.0, -1.0], [5.0, 1.0])}
    for text in ("G !p & F[2,5] q", "(!q) U[0,6] q", "G[0,3] (p | !q)", "F G[0,2] !p"):
        formula = compile_spec(text, 1.0, regions)
        traj = rng.uniform(-1, 6, (9, 2))
        hull = np.stack([traj[:-1], (traj[:-1] + traj[1:]) / 2 + rng.normal(0, 0.3, (8, 2)), traj[1:]], axis=1)
        n, base, _ = trajectory_leaves(traj, regions, 0.1, hull)

        def leaves(prop, negated, base=base):
            return base(prop, negated)[0], base(prop, negated, True)[0]

        value, leaf = critical_leaf(formula, n, leaves, continuous=True)
        assert isinstance(leaf, Leaf)
        attained = base(Prop(leaf.prop), leaf.negated, leaf.segment)[0]
        assert attained[leaf.step] == pytest.approx(value)
        assert Semantics(n, leaves, True)(formula)[0][0] == value


# ----------------------------------------------------------------------------- sampled plans cut, continuous do not

WALL = Polytope.box([4.4, -5.0], [5.6, 5.0])  # 1.2 m thick, across the whole workspace height


def single_integrator(dt: float, v_max: float) -> Dynamics:
    """``model = "linear"``: x_{k+1} = x_k + dt u, |u| <= v_max; the motion between samples is the segment."""
    return Dynamics(A=np.eye(2), B=dt * np.eye(2), C=np.eye(2), u_min=np.full(2, -v_max), u_max=np.full(2, v_max),
                    x_min=np.full(2, -20.0), x_max=np.full(2, 20.0), dt=dt)


def test_a_linear_plan_jumps_a_thin_wall_only_when_sampled() -> None:
    dyn = single_integrator(1.0, 2.0)
    regions = {"wall": WALL, "goal": Polytope.box([8.0, -0.5], [9.0, 0.5])}
    formula = compile_spec("G !wall & F[0,6] goal", 1.0, regions)
    workspace = Polytope.box([-10.0, -1.0], [10.0, 1.0])  # too narrow to go round: the wall must be crossed
    plans = {}
    for sampled in (True, False):
        p = AgentPlanner("1", dyn, np.array([0.0, 0.0]), formula, regions, 6, 0.05, np.ones(2),
                         PlannerOptions(sampled=sampled), workspace=workspace)
        plans[sampled] = p.plan()
    jumped = plans[True]
    assert jumped.status == "feasible"  # every sample is outside the wall ...
    dense = dense_outputs(jumped.states, 1.0, DENSE_PER_STEP, "linear")
    assert WALL.contains(dense).any()  # ... but the straight motion between two of them goes through it
    assert plans[False].status == "infeasible"  # no motion gets past a wall that spans the workspace


def test_a_flat_unicycle_plan_cuts_the_corner_of_a_box_only_when_sampled() -> None:
    scenario = load_scenario(SCENARIOS / "phi1.toml")
    agent = scenario.agents[0]
    results = {}
    for sampled in (True, False):
        p = AgentPlanner(agent.id, scenario.dynamics, agent.start, agent.formula, scenario.regions, scenario.horizon,
                         scenario.rho, agent.cost_weights, PlannerOptions(sampled=sampled),
                         workspace=scenario.workspace)
        results[sampled] = p.plan()
    for r in results.values():
        assert r.status == "feasible"
        assert robustness(agent.formula, r.outputs, scenario.regions) >= scenario.rho - TOL  # the samples hold
    cut = dense_margin(agent.formula, results[True].states, scenario.dt, scenario.regions, scenario.rho,
                       "flat_unicycle")
    kept = dense_margin(agent.formula, results[False].states, scenario.dt, scenario.regions, scenario.rho,
                        "flat_unicycle")
    assert cut < -0.05  # between two samples the sampled plan comes closer to unsafe than rho
    assert kept >= -TOL


# ----------------------------------------------------------------------------- shipped scenarios

SINGLE = ["phi1", "phi2", "hard1", "m3pi"]
GROUP = ["default", "reach3", "team6", "team12", "sequence3", "faults6", "reachavoid3"]


@pytest.mark.parametrize("name", SINGLE)
def test_shipped_single_agent_plans_hold_on_their_dense_motion(name: str) -> None:
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    model = motion_model(scenario.dynamics)
    for agent in scenario.agents:
        p = AgentPlanner(agent.id, scenario.dynamics, agent.start, agent.formula, scenario.regions, scenario.horizon,
                         scenario.rho, agent.cost_weights, workspace=scenario.workspace)
        r = p.plan()
        assert r.status == "feasible", r.explanation
        if agent.formula is not None:
            assert dense_margin(agent.formula, r.states, scenario.dt, scenario.regions, scenario.rho, model) >= -TOL


@pytest.mark.parametrize("name", GROUP)
def test_shipped_team_plans_hold_on_their_dense_motion_and_keep_apart(name: str) -> None:
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    model = motion_model(scenario.dynamics)
    result = plan_group(scenario)
    assert result.status == "satisfied", result.explanation
    states = {a: r.states for a, r in result.reports.items()}
    for agent in scenario.agents:
        if agent.formula is not None:
            assert dense_margin(agent.formula, states[agent.id], scenario.dt, scenario.regions, scenario.rho,
                                model) >= -TOL, agent.id
    if scenario.group_formula is not None:
        assert dense_group_margin(scenario.group_formula, states, scenario.dt, scenario.regions, scenario.rho,
                                  model) >= -TOL
    assert dense_separation(states, scenario.dt, model) >= scenario.safety_radius - 1e-6


# ----------------------------------------------------------------------------- random scenes

DT, RHO = 0.5, 0.2
DYNAMICS = flat_unicycle(DT, a_max=2.0, v_max=3.0)
WORKSPACE = Polytope.box([-10.0, -5.0], [10.0, 5.0])
TEMPLATES = (
    "G !obs & G[2.5,3] goal",
    "G !obs & F[1.5,3] goal",
    "(!obs) U[0,3] goal",
    "G !obs & F (goal | alt)",
    "G[0,1.5] !obs & F[2,3] G[0,0.5] goal",
    "G (!obs & !alt) & F[2,3] goal",
    "(!goal) U[0,3] (goal & !obs)",
)


def box_at(centre: np.ndarray, half: np.ndarray) -> Polytope:
    return Polytope.box(centre - half, centre + half)


def random_scene(seed: int) -> tuple[np.ndarray, dict[str, Polytope], str]:
    """A start on the left, a goal 2.5-4 m to its right, an obstacle near the straight line between
    them (often across it), another region elsewhere; the template cycles with the seed."""
    rng = np.random.default_rng(seed)
    start = np.array([rng.uniform(-9, -7), rng.uniform(-3, 3), 0.0, 0.0])
    goal = start[:2] + np.array([rng.uniform(2.5, 4.0), rng.uniform(-1.5, 1.5)])
    middle = (start[:2] + goal) / 2 + np.array([0.0, rng.uniform(-1.2, 1.2)])
    regions = {
        "goal": box_at(goal, rng.uniform(0.6, 1.2, 2)),
        "obs": box_at(middle, np.array([rng.uniform(0.2, 0.6), rng.uniform(0.3, 1.0)])),
        "alt": box_at(start[:2] + np.array([rng.uniform(1.5, 3.0), rng.choice([-2.5, 2.5])]), rng.uniform(0.5, 1.0, 2)),
    }
    return start, regions, TEMPLATES[seed % len(TEMPLATES)]


def test_random_single_agent_scenes_hold_on_their_dense_motion() -> None:
    """300 scenes (H = 6): every feasible plan holds at margin rho on its dense motion; infeasible only
    where the continuous full encoding agrees (checked on every twentieth scene, it is the slow one)."""
    feasible = 0
    for seed in range(300):
        start, regions, text = random_scene(seed)
        if any(r.bloat(RHO).contains(start[:2]) for r in regions.values()):
            continue
        formula = compile_spec(text, DT, regions)
        p = AgentPlanner("1", DYNAMICS, start, formula, regions, 6, RHO, np.ones(2), PlannerOptions(time_limit_s=20.0),
                         workspace=WORKSPACE)
        r = p.plan()
        assert r.status in ("feasible", "infeasible"), (seed, r.explanation)
        if r.status == "feasible":
            feasible += 1
            assert dense_margin(formula, r.states, DT, regions, RHO, "flat_unicycle") >= -TOL, (seed, text)
        if seed % 20 == 0:
            full = AgentPlanner("1", DYNAMICS, start, formula, regions, 6, RHO, np.ones(2),
                                PlannerOptions(encoding="full", time_limit_s=20.0), workspace=WORKSPACE).plan()
            assert (full.status == "feasible") == (r.status == "feasible"), (seed, text)
    assert feasible >= 200  # the scenes are mostly solvable: the check above is not vacuous


def random_team(seed: int):
    """A small team scene: 2-3 robots crossing paths, a group waypoint, separation."""
    rng = np.random.default_rng(1000 + seed)
    count = 2 + seed % 2
    lines = ["dt = 0.5", "horizon = 4", "rho = 0.1", "safety_radius = 0.4",
             "workspace = { x = [-6.0, 6.0], y = [-4.0, 4.0] }", "[dynamics]", 'model = "flat_unicycle"',
             "a_max = 2.0", "v_max = 3.0", "[regions]"]
    wx, wy = rng.uniform(-1.0, 1.0, 2)
    lines.append(f"wp = {{ box = {{ x = [{wx - 1.0:.2f}, {wx + 1.0:.2f}], y = [{wy - 1.0:.2f}, {wy + 1.0:.2f}] }} }}")
    ox, oy = rng.uniform(-1.0, 1.0), rng.choice([-2.8, 2.8])
    lines.append(f"obs = {{ box = {{ x = [{ox - 0.6:.2f}, {ox + 0.6:.2f}], y = [{oy - 0.5:.2f}, {oy + 0.5:.2f}] }} }}")
    for i in range(count):
        x0 = -3.0 if i % 2 == 0 else 3.0
        y0 = -1.5 + 1.5 * i
        spec = "G !obs & F[1.5,2] G[0,0] wp" if i == 0 else "G !obs"
        lines += ["[[agents]]", f'id = "{i + 1}"', f"start = [{x0}, {y0:.2f}, 0.0, 0.0]", f'spec = "{spec}"']
    lines += ["[group]", f'spec = "F[0,2] wp@{count}"']
    return parse_scenario("\n".join(lines), f"<team {seed}>")


def test_random_team_scenes_hold_on_their_dense_motion_and_keep_apart() -> None:
    satisfied = 0
    for seed in range(12):
        scenario = random_team(seed)
        result = plan_group(scenario)
        if result.status != "satisfied":
            continue
        satisfied += 1
        states = {a: r.states for a, r in result.reports.items()}
        for agent in scenario.agents:
            assert dense_margin(agent.formula, states[agent.id], scenario.dt, scenario.regions, scenario.rho,
                                "flat_unicycle") >= -TOL, (seed, agent.id)
        assert dense_group_margin(scenario.group_formula, states, scenario.dt, scenario.regions, scenario.rho,
                                  "flat_unicycle") >= -TOL, seed
        assert dense_separation(states, scenario.dt, "flat_unicycle") >= separation(scenario) - 1e-6, seed
    assert satisfied >= 8


def separation(scenario) -> float:
    """What the plans must keep: the safety radius plus two tube bounds (each executed robot is within one)."""
    from spec.tube import dynamics_tube

    delta = dynamics_tube(scenario.dynamics).delta
    assert 0.1 < delta < 0.5  # the shipped robot's tube: the check below is not the bare safety radius
    return scenario.safety_radius + 2 * delta


def test_a_shared_waypoint_keeps_the_planned_separation_on_the_dense_motion() -> None:
    """Two robots must be in one waypoint together; the hub keeps them safety + 2 delta apart throughout."""
    text = "\n".join([
        "dt = 0.5", "horizon = 4", "rho = 0.31", "safety_radius = 0.3",
        "workspace = { x = [-6.0, 6.0], y = [-4.0, 4.0] }", "[dynamics]", 'model = "flat_unicycle"',
        "a_max = 2.0", "v_max = 3.0", "[regions]", "wp = { box = { x = [-1.0, 1.0], y = [-1.0, 1.0] } }",
        "[[agents]]", 'id = "1"', "start = [-3.0, 0.2, 0.0, 0.0]",
        "[[agents]]", 'id = "2"', "start = [3.0, -0.2, 0.0, 0.0]",
        "[group]", 'spec = "F[1,3] (wp@1 & wp@2)"'])
    scenario = parse_scenario(text, "<shared waypoint>")
    needed = separation(scenario)
    result = plan_group(scenario)
    assert result.status == "satisfied", result.explanation
    states = {a: r.states for a, r in result.reports.items()}
    assert dense_separation(states, scenario.dt, "flat_unicycle") >= needed - 1e-6
    assert any(e["kind"] == "collision_avoidance" for e in result.events)  # they met in wp: the hub separated
    assert dense_group_margin(scenario.group_formula, states, scenario.dt, scenario.regions, scenario.rho,
                              "flat_unicycle") >= -TOL


# ----------------------------------------------------------------------------- the switch and the wire

def test_the_sampled_scenario_key_and_the_option_give_the_sample_only_plan() -> None:
    from agent import plan_agent
    from spec.errors import ScenarioError

    text = (SCENARIOS / "phi1.toml").read_text()
    keyed = parse_scenario("sampled = true\n" + text, "<phi1 sampled>")
    assert keyed.sampled and not load_scenario(SCENARIOS / "phi1.toml").sampled
    by_key = plan_agent(keyed, "1")
    by_option = plan_agent(load_scenario(SCENARIOS / "phi1.toml"), "1", PlannerOptions(sampled=True))
    continuous = plan_agent(load_scenario(SCENARIOS / "phi1.toml"), "1")
    assert by_key.cost == pytest.approx(by_option.cost) and by_key.cost < continuous.cost - 0.5
    with pytest.raises(ScenarioError, match="sampled"):
        parse_scenario("sampled = 1\n" + text, "<bad>")


def test_a_segment_hub_constraint_survives_the_wire_and_holds_at_every_control_point() -> None:
    import msgpack

    from spec.messages import HubConstraint

    scenario = load_scenario(SCENARIOS / "phi1.toml")
    agent = scenario.agents[0]
    square = Polytope.box([-1.0, 0.5], [1.0, 2.5])
    shifts = np.array([[0.0] * 4, [0.2, 0.1, -0.2, -0.1], [0.4, 0.2, -0.4, -0.2]])
    sent = HubConstraint("avoid", 8, square, "collision/1/", "keep clear", segment=True, shifts=shifts)
    got = HubConstraint.from_dict(msgpack.unpackb(msgpack.packb(sent.to_dict())))
    assert got.segment and np.array_equal(got.shifts, shifts)
    with pytest.raises(Exception, match="shifts"):
        HubConstraint("avoid", 8, square, "collision/1/", "keep clear", shifts=shifts)
    p = AgentPlanner(agent.id, scenario.dynamics, agent.start, agent.formula, scenario.regions, scenario.horizon,
                     scenario.rho, agent.cost_weights, workspace=scenario.workspace)
    p.add_constraints([got])
    r = p.plan()
    assert r.status == "feasible"
    points = control_points(r.states, scenario.dt, "flat_unicycle")[8]  # (3, 2): the curve over step 8
    margins = points @ square.A.T - (square.b + scenario.rho + shifts)  # per point and face
    assert (margins >= -1e-6).all(axis=0).any()  # one face keeps all three points out (the moving square)


def test_the_hub_final_check_names_a_collision_between_the_samples() -> None:
    """Two robots swap places side by side: apart at every sample, through each other in between."""
    from types import SimpleNamespace

    from hub.core import HubConfig
    from hub.verdict import final_check

    scenario = load_scenario(SCENARIOS / "reach3.toml")
    config = HubConfig.from_scenario(scenario)
    dt = scenario.dt
    # agent 1 goes right, agent 2 left, 1 m apart at the samples, both at x = 0 at t = dt / 2
    one = np.array([[-0.5, 0.0, 2.0, 0.0], [0.5, 0.0, 2.0, 0.0], [1.5, 0.0, 2.0, 0.0]])
    two = np.array([[0.5, 0.0, -2.0, 0.0], [-0.5, 0.0, -2.0, 0.0], [-1.5, 0.0, -2.0, 0.0]])
    reports = {a: SimpleNamespace(states=s, outputs=s[:, :2], from_step=0) for a, s in (("1", one), ("2", two))}
    two_agents = HubConfig(config.run, ("1", "2"), 2, dt, config.rho, 0.3, config.regions, None)
    message = final_check(two_agents, config.regions, reports, 0)
    assert message and "agents 1 and 2 come 0.000 m apart" in message and f"{dt / 2:.2f} s" in message
    sampled = HubConfig(config.run, ("1", "2"), 2, dt, config.rho, 0.3, config.regions, None, continuous=False)
    assert final_check(sampled, config.regions, reports, 0) is None  # the samples alone see nothing
