"""Scenario loading: the shipped files, the flat unicycle model, and the validation messages."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from spec.dynamics import flat_unicycle
from spec.errors import ScenarioError
from spec.geometry import Polytope
from spec.mtl import props
from spec.scenario import apply_event, default_scenario_path, load_scenario, parse_scenario
from spec.templates import describe_group

SCENARIOS = default_scenario_path().parent
SHIPPED = sorted(SCENARIOS.glob("*.toml"))
REACH3 = (SCENARIOS / "reach3.toml").read_text()


def test_every_required_scenario_is_shipped() -> None:
    names = {p.stem for p in SHIPPED}
    assert {"default", "phi1", "phi2", "m3pi", "reach3", "reachavoid3", "sequence3", "team6", "team12"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scenario_loads_and_its_specs_compile(path: Path) -> None:
    scenario = load_scenario(path)
    assert scenario.name == path.stem
    for agent in scenario.agents:
        assert (agent.formula is None) == (agent.spec_text is None)
        assert agent.start.shape == (scenario.dynamics.nx,)
    if scenario.group_spec is not None:
        assert describe_group(scenario.group_formula).startswith(("Type I ", "Type II "))
    positions = np.array([scenario.dynamics.C @ a.start for a in scenario.agents])
    # robots start in free space, at least two safety radii apart
    for region in scenario.regions.values():
        assert not region.contains(positions).any()
    gaps = np.linalg.norm(positions[:, None] - positions[None, :], axis=2) + np.eye(len(positions)) * 1e9
    assert gaps.min() >= 2 * scenario.safety_radius


def test_phi_scenarios_match_the_dissertation_setup() -> None:
    phi1, phi2 = load_scenario(SCENARIOS / "phi1.toml"), load_scenario(SCENARIOS / "phi2.toml")
    for scenario in (phi1, phi2):
        assert (scenario.dt, scenario.horizon, scenario.rho) == (0.5, 20, 0.5)
        np.testing.assert_array_equal(scenario.agents[0].start, [-8, 1.5, 0, 0])
        np.testing.assert_array_equal(scenario.dynamics.u_max, [2, 2])
        np.testing.assert_array_equal(scenario.dynamics.x_max[2:], [3, 3])
        assert scenario.regions["goal"].contains([7.5, -0.5]) and not scenario.regions["goal"].contains([5.9, 0])
    assert phi1.agents[0].spec_text == "G !unsafe & G[8.5,10] goal"
    assert phi2.agents[0].spec_text == "G !unsafe & F[5.5,7.5] G[0,1.5] goal"


def test_m3pi_new_obstacle_is_the_known_one_scaled_and_shifted() -> None:
    scenario = load_scenario(SCENARIOS / "m3pi.toml")
    (event,) = scenario.events
    assert (event.kind, event.region, event.step) == ("add", "new_obstacle", 10)
    expected = 0.5 * scenario.regions["obstacle"].vertices() + [-0.05, 0.25]
    got = event.polytope.vertices()
    assert all(np.min(np.linalg.norm(got - v, axis=1)) < 1e-9 for v in expected)


def test_default_scenario_scripts_a_move_and_a_new_block() -> None:
    scenario = load_scenario(default_scenario_path())
    move, add = scenario.events
    assert (move.kind, move.region, move.step) == ("move", "wp1", 12)
    np.testing.assert_allclose(move.polytope.center, [3.0, 3.5])
    assert (add.kind, add.region, add.step) == ("add", "block", 15)
    assert "block" not in scenario.regions
    assert all("block" in {p.name for p in props(a.formula)} for a in scenario.agents)
    after = apply_event(apply_event(scenario.regions, move), add)
    assert set(after) == set(scenario.regions) | {"block"}
    assert not after["block"].contains(after["goal"].vertices()).any()


@pytest.mark.parametrize("dt", [0.5, 0.1, 1.3])
def test_flat_unicycle_is_the_exact_zero_order_hold(dt: float) -> None:
    model = flat_unicycle(dt, a_max=2.0, v_max=3.0)
    continuous = np.zeros((6, 6))
    continuous[0:2, 2:4] = np.eye(2)  # p' = v
    continuous[2:4, 4:6] = np.eye(2)  # v' = a
    sampled = expm(continuous * dt)
    np.testing.assert_allclose(model.A, sampled[:4, :4], atol=1e-12)
    np.testing.assert_allclose(model.B, sampled[:4, 4:], atol=1e-12)
    np.testing.assert_array_equal(model.C, [[1, 0, 0, 0], [0, 1, 0, 0]])


def test_flat_unicycle_at_half_a_second_is_design_eq_4_30() -> None:
    model = flat_unicycle(0.5, 2.0, 3.0)
    np.testing.assert_array_equal(model.A, [[1, 0, .5, 0], [0, 1, 0, .5], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_array_equal(model.B, [[.125, 0], [0, .125], [.5, 0], [0, .5]])
    np.testing.assert_array_equal(model.x_min, [-np.inf, -np.inf, -3, -3])
    np.testing.assert_array_equal(model.u_min, [-2, -2])


def _reach3_with(old: str, new: str) -> str:
    assert old in REACH3, old
    return REACH3.replace(old, new, 1)


AGENT2 = 'id = "2"'
EVENT = "[[events]]\ntime = 3.0\n{body}\n\n[group]"
BAD = [
    ("dt = 0.5", "dt = 0.5\ndtt = 1", "dtt", "did you mean 'dt'"),
    (AGENT2, AGENT2 + "\nstrat = [0, 0, 0, 0]", "agents[1].strat", "did you mean 'start'"),
    ("rho = 0.31", 'rho = "big"', "rho", "must be a number, got a string"),
    ("dt = 0.5\n", "", "dt", "missing (required)"),
    ("horizon = 20.0", "horizon = 20.2", "horizon", "not a multiple of dt"),
    (AGENT2, 'id = "1"', "agents[1].id", "duplicate agent id '1'"),
    ("start = [-8.0, 0.0, 0.0, 0.0]", "start = [-8.0, 0.0]", "agents[1].start", "must have 4 entries, got 2"),
    ("start = [-8.0, 0.0, 0.0, 0.0]", "start = [-18.0, 0.0, 0.0, 0.0]", "agents[1].start", "outside the workspace"),
    ("start = [-8.0, 0.0, 0.0, 0.0]", "start = [-8.0, 0.0, 5.0, 0.0]", "agents[1].start[2]", "above x_max"),
    ("start = [-8.0, 0.0, 0.0, 0.0]", "start = [-8.0, 1.9, 0.0, 0.0]", "agents[1].start", "closer than safety_radius"),
    ("box = { x = [-1.5, 1.5], y = [-2.0, 2.0] }", "box = { x = [1.5, -1.5], y = [-2.0, 2.0] }",
     "regions.unsafe.box.x", "lo < hi"),
    ("box = { x = [-1.5, 1.5], y = [-2.0, 2.0] }", "polygon = [[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]]",
     "regions.unsafe.polygon", "not convex"),
    ("box = { x = [-1.5, 1.5], y = [-2.0, 2.0] }",
     "box = { x = [-1.5, 1.5], y = [-2.0, 2.0] }\npolygon = [[0, 0], [1, 0], [0, 1]]",
     "regions.unsafe", "exactly one of 'box' or 'polygon'"),
    ("[regions.wp1]", "[regions.G]", "regions.G", "cannot be a region name"),
    ('spec = "G !unsafe &', 'spec = "G !unsafe & &', "agents[0].spec", "line 1, column 13: expected a proposition"),
    ("(wp1 & wp2)", "(wp1 & wp3)", "group.spec", "unknown region 'wp3'; did you mean 'wp2'?"),
    ("F[0,19]", "F[0,19.2]", "group.spec", "19.2 s in"),
    ('"F[0,19] G[0,1] (wp1 & wp2)"', '"F[0,19] wp1@7"', "group.spec", "unknown agent '7'"),
    ('"F[0,19] G[0,1] (wp1 & wp2)"', '"G wp1 | F wp2@1"', "group.spec", "mixes propositions"),
    ("20] goal", "20] goal@1", "agents[0].spec", "names an agent"),
    ('model = "flat_unicycle"', 'model = "flat_unicycl"', "dynamics.model", "did you mean 'flat_unicycle'"),
    ("a_max = 2.0", "a_max = -2.0", "dynamics.a_max", "must be positive"),
    (AGENT2, AGENT2 + "\ncost = [1, -1]", "agents[1].cost", "must not be negative"),
    ("workspace = { x = [-10.0, 10.0], y = [-5.0, 5.0] }", "workspace = { x = [-10.0, 10.0] }",
     "workspace.y", "missing (required)"),
    ("dt = 0.5", "dt = = 0.5", "", "not valid TOML"),
    ("[group]", EVENT.format(body='kind = "move"\nregion = "wp9"\nto = [0, 0]'), "events[0].region",
     "no region 'wp9' exists at 3 s"),
    ("[group]", EVENT.format(body='kind = "shift"\nregion = "wp1"'), "events[0].kind", "must be one of move"),
    ("[group]", EVENT.format(body='kind = "remove"\nregion = "wp1"').replace("3.0", "3.2"),
     "events[0].time", "not a multiple of dt"),
    ("[group]", EVENT.format(body='kind = "remove"\nregion = "wp1"').replace("3.0", "25.0"),
     "events[0].time", "after the horizon"),
    ("[group]", EVENT.format(body='kind = "move"\nregion = "wp1"\nto = [0, 0]\nby = [1, 1]'), "events[0]",
     "exactly one of 'to'"),
    ("[group]", EVENT.format(body='kind = "add"\nregion = "wp1"\nbox = { x = [0, 1], y = [0, 1] }'),
     "events[0].region", "already exists at 3 s"),
]


@pytest.mark.parametrize(("old", "new", "key", "problem"), BAD,
                         ids=[f"{b[2] or 'toml'}-{i}" for i, b in enumerate(BAD)])
def test_bad_scenario_names_key_and_problem(old: str, new: str, key: str, problem: str) -> None:
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(_reach3_with(old, new), "bad.toml")
    assert caught.value.key == key
    assert problem in caught.value.problem
    assert str(caught.value).startswith("bad.toml: ")


def test_syntax_error_keeps_the_caret() -> None:
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(_reach3_with('spec = "G !unsafe &', 'spec = "G !unsafe & &'), "bad.toml")
    _, snippet, caret = str(caught.value).split("\n")
    assert snippet.strip().startswith("G !unsafe & & G[18.5,20] goal")
    assert caret.index("^") == snippet.index("& G")


def test_events_are_checked_in_time_order_against_the_regions_of_that_time() -> None:
    events = """
[[events]]
time = 4.0
kind = "move"
region = "extra"
by = [1.0, 0.0]

[[events]]
time = 2.0
kind = "add"
region = "extra"
polygon = [[0, -4], [2, -4], [1, -3]]

[[events]]
time = 5.0
kind = "remove"
region = "extra"

[group]"""
    scenario = parse_scenario(_reach3_with("[group]", events), "events.toml")
    assert [(e.kind, e.step) for e in scenario.events] == [("add", 4), ("move", 8), ("remove", 10)]
    np.testing.assert_allclose(scenario.events[1].polytope.center - scenario.events[0].polytope.center, [1, 0])
    assert scenario.events[2].polytope is None
    moved_after_removal = events.replace("time = 4.0", "time = 6.0")
    with pytest.raises(ScenarioError, match=r"events\[0\]\.region: no region 'extra' exists at 6 s"):
        parse_scenario(_reach3_with("[group]", moved_after_removal), "events.toml")


def test_specs_may_name_regions_that_an_event_adds_later() -> None:
    text = _reach3_with("G !unsafe &", "G !unsafe & G !later &")
    with pytest.raises(ScenarioError, match="unknown region 'later'"):
        parse_scenario(text, "later.toml")
    added = EVENT.format(body='kind = "add"\nregion = "later"\nbox = { x = [0, 1], y = [3, 4] }')
    text = text.replace("[group]", added)
    scenario = parse_scenario(text, "later.toml")
    assert "later" not in scenario.regions and scenario.events[0].region == "later"


LINEAR = """
[dynamics]
model = "linear"
A = [[1.0, 0.0], [0.0, 1.0]]
B = [[0.5, 0.0], [0.0, 0.5]]
C = [[1.0, 0.0], [0.0, 1.0]]
u_min = [-1.0, -1.0]
u_max = [1.0, 1.0]
"""


def _linear(dynamics: str) -> str:
    text = REACH3.replace('[dynamics]\nmodel = "flat_unicycle"\na_max = 2.0\nv_max = 3.0\n', dynamics)
    return text.replace(", 0.0, 0.0]", "]")  # starts become (x, y)


def test_linear_model_with_explicit_matrices() -> None:
    scenario = parse_scenario(_linear(LINEAR), "linear.toml")
    assert (scenario.dynamics.nx, scenario.dynamics.nu) == (2, 2)
    np.testing.assert_array_equal(scenario.dynamics.x_max, [np.inf, np.inf])
    np.testing.assert_array_equal(scenario.agents[0].cost_weights, [1, 1])
    with pytest.raises(ScenarioError, match="dynamics: B must have 2 rows"):
        parse_scenario(_linear(LINEAR.replace("B = [[0.5, 0.0], [0.0, 0.5]]", "B = [[0.5, 0.0]]")), "linear.toml")
    with pytest.raises(ScenarioError, match=r"dynamics\.a_max: unknown key.*allowed here: model, A, B, C"):
        parse_scenario(_linear(LINEAR + "a_max = 2.0\n"), "linear.toml")


def test_ids_defaults_and_robot_table() -> None:
    text = REACH3.replace('id = "1"', "id = 7").replace("[dynamics]", "[robot]\naxle = 0.04\n\n[dynamics]")
    scenario = parse_scenario(text, "ids.toml")
    assert scenario.agent_ids == ("7", "2", "3")
    assert (scenario.robot.radius, scenario.robot.axle) == (0.1, 0.04)
    assert scenario.horizon_s == 20.0


def test_missing_file_is_a_scenario_error(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "absent.toml")


def test_workspace_is_a_box() -> None:
    scenario = load_scenario(SCENARIOS / "reach3.toml")
    assert isinstance(scenario.workspace, Polytope)
    assert scenario.workspace.contains([9.9, -4.9]) and not scenario.workspace.contains([10.1, 0])


def test_readme_example_scenario_loads() -> None:
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    example = readme.split("```toml\n", 1)[1].split("```", 1)[0]
    scenario = parse_scenario(example, "README.md")
    assert scenario.agent_ids == ("1", "2")
    assert [(e.kind, e.region, e.step) for e in scenario.events] == [("move", "wp1", 12), ("add", "block", 15)]
    assert scenario.horizon == 40 and scenario.robot.axle == 0.05
