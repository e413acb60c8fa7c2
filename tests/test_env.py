import math
from dataclasses import replace

import numpy as np

from env.world import RobotState, apply_events, initial_world, set_regions, step_world
from spec.geometry import Polytope
from spec.scenario import default_scenario_path, load_scenario

SCENARIO = load_scenario(default_scenario_path())


def test_initial_world_places_robots_at_their_starts():
    world = initial_world(SCENARIO)
    for agent in SCENARIO.agents:
        assert world.robots[agent.id].pose[:2] == tuple(agent.start[:2])
    assert world.step == 0 and world.revision == 0


def test_step_is_pure_and_deterministic():
    world = initial_world(SCENARIO)
    wheels = {"1": ((1.0, 1.2),) * 5}
    a, b = step_world(world, wheels), step_world(world, wheels)
    assert a == b and world.step == 0 and a.step == 1
    assert world.robots["1"].pose == (-8.0, 2.0, 0.0)  # the input is untouched


def test_wheel_speeds_move_and_turn_a_unicycle():
    world = initial_world(SCENARIO)
    d = SCENARIO.robot.axle
    v, w = 1.0, 0.4
    after = step_world(world, {"1": ((v + d * w, v - d * w),) * 10})
    x, y, th = after.robots["1"].pose
    assert abs(th - w * SCENARIO.dt) < 1e-6
    # arc of radius v/w
    assert abs(x - (-8.0 + v / w * math.sin(w * SCENARIO.dt))) < 0.01
    assert abs(y - (2.0 + v / w * (1 - math.cos(w * SCENARIO.dt)))) < 0.01
    assert after.robots["2"].pose == world.robots["2"].pose  # no command, at rest: stays


def test_robots_collide_instead_of_passing_through_each_other():
    world = initial_world(SCENARIO)
    robots = dict(world.robots)
    robots["1"] = RobotState((0.0, 4.0, 0.0), 0.0)
    robots["2"] = RobotState((0.5, 4.0, math.pi), 0.0)
    world = replace(world, robots=robots)
    for _ in range(4):
        world = step_world(world, {"1": ((1.0, 1.0),) * 10, "2": ((1.0, 1.0),) * 10})
    p1, p2 = np.array(world.robots["1"].pose[:2]), np.array(world.robots["2"].pose[:2])
    assert np.linalg.norm(p1 - p2) >= 2 * SCENARIO.robot.radius - 0.02


def test_scripted_events_change_regions_at_their_step():
    world = initial_world(SCENARIO)
    moves = {e.step: e for e in SCENARIO.events}
    for _ in range(max(moves) + 1):
        world, applied = apply_events(world, SCENARIO.events)
        assert [e.step for e in applied] == ([world.step] if world.step in moves else [])
        world = step_world(world, {})
    assert "block" in world.regions
    assert not np.allclose(world.regions["wp1"].b, SCENARIO.regions["wp1"].b)
    assert world.revision == len(SCENARIO.events)


def test_regions_are_sensors_that_report_touching():
    world = initial_world(SCENARIO)
    world = set_regions(world, {**world.regions, "pad": Polytope.box([-8.5, 1.5], [-7.5, 2.5])})
    after = step_world(world, {})
    assert after.robots["1"].touching == ("pad",)
    assert after.robots["2"].touching == ()


def test_slip_perturbs_reproducibly():
    world = initial_world(SCENARIO, slip=0.2, seed=3)
    wheels = {"1": ((1.0, 1.0),) * 10}
    a, b = step_world(world, wheels), step_world(world, wheels)
    clean = step_world(initial_world(SCENARIO), wheels)
    assert a == b and a.robots["1"].pose != clean.robots["1"].pose
