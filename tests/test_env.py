import math
from dataclasses import replace

import numpy as np
import pytest

from env.world import PHYSICS_STEPS, SUBSTEPS, RobotState, World, initial_world
from spec.geometry import Polytope
from spec.scenario import default_scenario_path, load_scenario, parse_scenario

SCENARIO = load_scenario(default_scenario_path())


def world_with(**robots: RobotState) -> World:
    """The default scenario's world with some robots moved (the others stay at their starts)."""
    state = initial_world(SCENARIO)
    return World(replace(state, robots={**state.robots, **robots}))


def test_initial_world_places_robots_at_their_starts():
    world = initial_world(SCENARIO)
    for agent in SCENARIO.agents:
        assert world.robots[agent.id].pose[:2] == tuple(agent.start[:2])
    assert world.step == 0 and world.revision == 0


def test_step_is_deterministic_and_keeps_the_start_state():
    start = initial_world(SCENARIO)
    wheels = {"1": ((1.0, 1.2),) * 5}
    a, b = World(start).advance(wheels), World(start).advance(wheels)
    assert a == b and start.step == 0 and a.step == 1
    assert start.robots["1"].pose == (-8.0, 2.0, 0.0)  # the input is untouched
    assert len(a.robots["1"].path) == SUBSTEPS and a.robots["1"].path[-1] == a.robots["1"].pose[:2]


def test_wheel_speeds_move_and_turn_a_unicycle():
    d = SCENARIO.robot.axle
    v, w = 1.0, 0.4
    world = world_with(**{"1": RobotState((-8.0, 2.0, 0.0), v)})  # already driving at v
    before = world.state
    after = world.advance({"1": ((v + d * w, v - d * w),) * 10})
    x, y, th = after.robots["1"].pose
    h = SCENARIO.dt / (SUBSTEPS * PHYSICS_STEPS)
    # the body has inertia: the first physics step still goes straight, then it turns at w (an arc of radius v/w)
    assert abs(th - w * (SCENARIO.dt - h)) < 1e-6
    x0, y0 = -8.0 + v * h, 2.0
    assert abs(x - (x0 + v / w * math.sin(th))) < 0.02  # sub-steps of 0.05 s: Euler's error
    assert abs(y - (y0 + v / w * (1 - math.cos(th)))) < 0.02
    assert after.robots["1"].speed == pytest.approx(v, abs=1e-3)
    assert after.robots["2"].pose == before.robots["2"].pose  # no command, at rest: stays


def test_robots_head_on_push_back_instead_of_passing_through_each_other():
    world = world_with(**{"1": RobotState((0.0, 4.0, 0.0), 0.0), "2": RobotState((1.0, 4.0, math.pi), 0.0)})
    closest, contacts = math.inf, []
    for _ in range(6):
        state = world.advance({"1": ((1.0, 1.0),) * 10, "2": ((1.0, 1.0),) * 10})
        for p1, p2 in zip(state.robots["1"].path, state.robots["2"].path):
            closest = min(closest, math.dist(p1, p2))
        contacts += state.robots["1"].contacts
    # pymunk finds a contact once the bodies overlap: at most one physics step of their closing speed (2 m/s)
    assert closest >= 2 * SCENARIO.robot.radius - 2.0 * SCENARIO.dt / (SUBSTEPS * PHYSICS_STEPS) - 1e-9
    assert state.robots["1"].pose[0] < state.robots["2"].pose[0]  # still in their order: nobody passed
    assert [(c.kind, c.agent, c.other) for c in contacts] == [("robot", "1", "2")]
    assert 0.0 < contacts[0].time <= 3.0 and abs(contacts[0].x - 0.5) < 0.05 and abs(contacts[0].y - 4.0) < 1e-6


def test_a_robot_driven_into_a_wall_stops_there_and_the_contact_is_kept():
    world = world_with(**{"1": RobotState((8.0, 0.0, 0.0), 0.0)})
    contacts = []
    for _ in range(8):  # 2 m/s for 4 s would take it to x = 16 without the wall at x = 10
        state = world.advance({"1": ((2.0, 2.0),) * 10})
        contacts += state.robots["1"].contacts
        assert max(x for x, _ in state.robots["1"].path) <= 10.0 - SCENARIO.robot.radius + 0.01
    assert state.robots["1"].pose[0] > 9.8
    assert [(c.kind, c.other) for c in contacts] == [("wall", "wall")]
    # the body (radius 0.1) meets the wall (half thickness 0.05) at x = 9.85: 1.85 m at 2 m/s, from rest
    assert 0.92 <= contacts[0].time <= 1.0 and abs(contacts[0].x - 10.0) < 0.06
    assert 0.5 <= contacts[0].time <= 1.0


def test_a_solid_region_stops_a_robot_a_sensor_does_not():
    text = default_scenario_path().read_text().replace(
        "[regions.unsafe]\nbox = { x = [-1.5, 1.5], y = [-2.0, 2.0] }",
        "[regions.unsafe]\nbox = { x = [-1.5, 1.5], y = [-2.0, 2.0] }\nsolid = true")
    scenario = parse_scenario(text)
    assert scenario.solid == {"unsafe"}
    state = initial_world(scenario)
    start = {"1": RobotState((-3.0, 0.0, 0.0), 0.0), "2": RobotState((-3.0, 3.0, 0.0), 0.0)}
    world = World(replace(state, robots={**state.robots, **start}))
    for _ in range(6):
        after = world.advance({"1": ((2.0, 2.0),) * 10, "2": ((2.0, 2.0),) * 10})
    assert after.robots["1"].pose[0] == pytest.approx(-1.5 - scenario.robot.radius, abs=0.01)
    assert after.robots["2"].pose[0] > 1.5  # far from the block: drove on
    assert "unsafe" in after.robots["1"].touching
    sensor = World(replace(initial_world(SCENARIO), robots={**state.robots, **start}))
    for _ in range(6):
        passed = sensor.advance({"1": ((2.0, 2.0),) * 10})
    assert passed.robots["1"].pose[0] > 1.5  # the same region as a sensor is driven through


def test_scripted_events_change_regions_at_their_step_in_the_same_space():
    world = World(initial_world(SCENARIO))
    space = world.space
    moves = {e.step: e for e in SCENARIO.events}
    for _ in range(max(moves) + 1):
        applied = world.apply_events(SCENARIO.events)
        assert [e.step for e in applied] == ([world.step] if world.step in moves else [])
        world.advance({})
    assert world.space is space and len(space.bodies) == 2 * len(SCENARIO.agents)
    assert "block" in world.regions
    assert not np.allclose(world.regions["wp1"].b, SCENARIO.regions["wp1"].b)
    assert world.revision == len(SCENARIO.events)


def test_regions_are_sensors_that_report_touching():
    world = World(initial_world(SCENARIO))
    shapes = len(world.space.shapes)
    world.set_regions({**world.regions, "pad": Polytope.box([-8.5, 1.5], [-7.5, 2.5])})
    after = world.advance({})
    assert after.robots["1"].touching == ("pad",)
    assert after.robots["2"].touching == ()
    assert len(world.space.shapes) == shapes + 1 and after.robots["1"].contacts == ()
    world.set_regions({n: p for n, p in world.regions.items() if n != "pad"})
    assert len(world.space.shapes) == shapes and world.advance({}).robots["1"].touching == ()


def test_slip_perturbs_reproducibly():
    world = initial_world(SCENARIO, slip=0.2, seed=3)
    wheels = {"1": ((1.0, 1.0),) * 10}
    a, b = World(world).advance(wheels), World(world).advance(wheels)
    clean = World(initial_world(SCENARIO)).advance(wheels)
    assert a == b and a.robots["1"].pose != clean.robots["1"].pose


def test_a_robot_whose_control_is_late_tracks_the_plan_its_last_control_carried_and_the_record_says_so():
    """Realtime, step 1's controls missed the deadline: agent 1's step-0 control carried its plan's nominal
    (X_nom_j, v_j) for j >= 1, so the env drives robot 1 with the tube's law on it; robot 2 had no plan-ahead
    and coasts; robot 3's agent is gone and it brakes.  The next states say so, the record takes the applied
    input, ignores the late control and has one event each."""
    import time

    from test_faults_fuzz import CaptureTransport

    from deploy.record import Recorder
    from env.process import EnvProcess
    from env.world import FlatDrive
    from spec.keys import Keys
    from spec.tube import design_tube
    from spec.wire import AgentState, Control, decode

    d = SCENARIO.dynamics
    env = EnvProcess(CaptureTransport(), "late", SCENARIO, clock="realtime")
    env.alive_agents = {"1", "2"}
    x0 = np.array([*SCENARIO.agents[0].start[:2], 0.0, 0.0])
    nominal = [x0 + [0.05 * j, 0.0, 0.1, 0.0] for j in range(1, 4)]
    inputs = [np.array([0.2 * j, -0.1]) for j in range(1, 4)]
    ahead = Control("1", 0, 0, (0.0, 0.0), ((0.0, 0.0),), 0.0, ahead_states=tuple(tuple(x) for x in nominal),
                    ahead_inputs=tuple(tuple(u) for u in inputs))
    env.inbox.put(("control", ahead))
    env._handle(timeout=0)
    env.world.advance({"1": FlatDrive((0.0, 0.0)), "2": FlatDrive((0.0, 0.0)), "3": FlatDrive((0.0, 0.0))})  # step 0
    controls = env._collect_controls(1, t0=time.monotonic() - 10.0)  # the deadline of step 1 is long past
    robot = env.world.robots["1"]
    flat = np.array([*robot.pose[:2], robot.speed * math.cos(robot.pose[2]), robot.speed * math.sin(robot.pose[2])])
    want = np.clip(inputs[0] + design_tube(d.A, d.B, d.C).K @ (flat - nominal[0]), d.u_min, d.u_max)
    assert isinstance(controls["1"], FlatDrive) and np.allclose(controls["1"].accel, want)
    assert "2" not in controls  # coasts
    assert not isinstance(controls["3"], FlatDrive)  # wheel speeds that brake
    assert env.driven["1"] == ("plan", tuple(controls["1"].accel)) and env.driven["2"] == ("coast", None)
    assert env.counters.controls_missed == 3 and env.counters.controls_from_plan == 1

    env.world.advance(controls)
    env.transport.published.clear()
    env._publish_states()  # the states of step 2, telling what drove step 1
    recorder = Recorder(Keys("late"), SCENARIO)
    late = Control("2", 1, 1, (0.3, 0.3), ((0.0, 0.0),), 0.0)
    for key, payload in env.transport.published:
        if "/state/" in key:
            state = decode(payload, AgentState)
            assert state.driven == env.driven[state.agent][0]
            recorder._state(state)
    recorder._control(late)  # arrived after the env had driven step 1 without it
    log = recorder.agents
    assert np.allclose(log["1"].inputs[1], controls["1"].accel)
    assert 1 not in log["2"].inputs and 1 not in log["3"].inputs
    kinds = sorted((e["kind"], e["agent"]) for e in recorder.events if e["step"] == 1)
    assert kinds == [("braked", "3"), ("coasted", "2"), ("plan_ahead", "1")]
    recorder.close()
