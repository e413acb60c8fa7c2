import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.tracking import Tracker, flat_to_unicycle, wheel_speeds
from deploy.executed import max_drift
from env.world import FlatDrive, RobotState, World, initial_world
from spec.dynamics import flat_unicycle
from spec.scenario import default_scenario_path, load_scenario
from spec.tube import PRINTED_K, design_tube, drift_bound
from spec.wire import AgentState

DYN = flat_unicycle(0.5, 2.0, 3.0)


def test_tube_uses_printed_gain_and_is_a_valid_metric():
    tube = design_tube(DYN.A, DYN.B, DYN.C)
    assert np.allclose(tube.K, PRINTED_K)
    # A_cl^T P A_cl <= P  and  P >= C^T C
    assert np.linalg.eigvalsh(tube.P - tube.A_cl.T @ tube.P @ tube.A_cl).min() >= -1e-9
    assert np.linalg.eigvalsh(tube.P - DYN.C.T @ DYN.C).min() >= -1e-9


def test_printed_recipe_satisfies_the_same_inequalities():
    printed = np.array([[5.34, 0, -2.78, 0], [0, 5.34, 0, -2.78], [-2.78, 0, 4.66, 0], [0, -2.78, 0, 4.66]])
    P = 5.34 * np.linalg.inv(printed)
    A_cl = DYN.A + DYN.B @ PRINTED_K
    assert np.linalg.eigvalsh(P - A_cl.T @ P @ A_cl).min() >= -1e-9
    assert np.linalg.eigvalsh(P - DYN.C.T @ DYN.C).min() >= -1e-9


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=4, max_size=4))
def test_psi_never_grows_on_the_closed_loop_and_bounds_the_output_error(e):
    tube = design_tube(DYN.A, DYN.B, DYN.C)
    e = np.array(e)
    assert tube.psi(tube.A_cl @ e) <= tube.psi(e) + 1e-9
    assert np.linalg.norm(DYN.C @ e) <= tube.psi(e) + 1e-9


def test_lqr_fallback_for_a_model_the_printed_gain_does_not_fit():
    dyn = flat_unicycle(2.0, 2.0, 3.0)
    tube = design_tube(dyn.A, dyn.B, dyn.C)
    assert max(abs(np.linalg.eigvals(tube.A_cl))) < 1
    assert np.linalg.eigvalsh(tube.P - tube.A_cl.T @ tube.P @ tube.A_cl).min() >= -1e-9


def test_flatness_matches_q_inverse_when_moving():
    th, v = 0.3, 1.2
    velocity = v * np.array([math.cos(th), math.sin(th)])
    accel = np.array([0.4, -0.7])
    speed, w = flat_to_unicycle(velocity, accel, th)
    Q = np.array([[math.cos(th), -v * math.sin(th)], [math.sin(th), v * math.cos(th)]])
    _u_v, w_expected = np.linalg.solve(Q, accel)
    assert speed == pytest.approx(v)
    assert w == pytest.approx(w_expected)


def test_standstill_turns_towards_the_coming_motion_without_dividing_by_zero():
    speed, w = flat_to_unicycle(np.zeros(2), np.array([0.0, 1.0]), 0.0)
    assert speed == 0.0 and w > 0  # turn left towards +y
    speed, w = flat_to_unicycle(np.zeros(2), np.array([-1.0, 1e-9]), 0.0)
    assert w == pytest.approx(0.0, abs=1e-6)  # straight behind: reverse, no turn
    assert flat_to_unicycle(np.zeros(2), np.zeros(2), 1.0) == (0.0, 0.0)


def test_reversing_keeps_the_heading_and_drives_backwards():
    speed, w = flat_to_unicycle(np.array([-1.0, 0.0]), np.zeros(2), 0.0)
    assert speed == pytest.approx(-1.0) and w == pytest.approx(0.0)


def test_wheel_speeds_invert():
    v_r, v_l = wheel_speeds(1.0, 2.0, 0.05)
    assert (0.5 * (v_r + v_l), (v_r - v_l) / (2 * 0.05)) == pytest.approx((1.0, 2.0))  # v = mean, w = difference / 2d


def test_tracking_in_the_pymunk_world_stays_inside_a_small_tube():
    scenario = load_scenario(default_scenario_path())
    world = World(initial_world(scenario))
    d = scenario.dynamics
    tube = design_tube(d.A, d.B, d.C)
    inputs = np.array([[1.0, 0.5]] * 4 + [[0.0, -0.8]] * 4 + [[-1.0, 0.3]] * 4)
    states = [np.array(scenario.agents[0].start, dtype=float)]
    for u in inputs:
        states.append(d.A @ states[-1] + d.B @ u)
    states = np.array(states)
    tracker = Tracker(tube, scenario.dt, d.u_min, d.u_max, scenario.robot.axle)
    for k in range(len(inputs)):
        robot = world.robots["1"]
        state = AgentState("1", k, world.time, robot.pose, robot.speed)
        command = tracker.command(k, state.flat, robot.pose[2], states, inputs)
        assert command.tube < 0.15
        world.advance({"1": FlatDrive(tuple(command.accel))})
    final = world.robots["1"]
    assert np.linalg.norm(np.array(final.pose[:2]) - states[-1, :2]) < 0.1


@pytest.mark.parametrize("heading", [0.0, math.pi / 2, math.pi, 2.5])
def test_a_tracked_robot_drifts_less_per_step_than_the_tube_assumes(heading: float) -> None:
    """The tube bound assumes ``psi(x_{k+1} - A x_k - B u_k) <= W`` (:func:`spec.tube.drift_bound`) for the
    input ``u_k`` the robot was sent and its measured states: check it, with the run record's measure, on a
    manoeuvre a unicycle finds hard (from rest across its heading, a turn at speed, a stop, backwards at 45
    degrees, through rest sideways), from several start headings."""
    scenario = load_scenario(default_scenario_path())
    d = scenario.dynamics
    tube = design_tube(d.A, d.B, d.C)
    inputs = np.array([[0.0, 2.0]] * 2 + [[2.0, -1.0]] * 2 + [[-2.0, -2.0]] * 2 + [[0.0, 0.0], [-2.0, 2.0]]
                      + [[1.6, 0.4]] * 2 + [[2.0, -2.0]] * 2)
    states = [np.array([-4.0, 0.0, 0.0, 0.0])]
    for u in inputs:
        states.append(d.A @ states[-1] + d.B @ u)
    states = np.array(states)
    start = initial_world(scenario)
    world = World(replace(start, robots={**start.robots, "1": RobotState((-4.0, 0.0, heading), 0.0)}))
    tracker = Tracker(tube, scenario.dt, d.u_min, d.u_max, scenario.robot.axle)
    measured, sent = {}, {}
    for k in range(len(inputs) + 1):
        robot = world.robots["1"]
        measured[k] = AgentState("1", k, world.time, robot.pose, robot.speed).flat
        if k < len(inputs):
            sent[k] = tracker.command(k, measured[k], robot.pose[2], states, inputs).accel
            world.advance({"1": FlatDrive((float(sent[k][0]), float(sent[k][1])))})
    bound = drift_bound(d.u_min, d.u_max, d.dt)
    drifts = [max_drift({k: measured[k], k + 1: measured[k + 1]}, {k: sent[k]}, d, tube.P) for k in sent]
    assert max(drifts) <= bound, f"drift per step {np.round(drifts, 3)} above the assumed {bound:.3f}"
    assert np.linalg.norm(measured[len(inputs)] - states[-1]) < 0.05  # and it went where the plan went


def test_numpy_riccati_lyapunov_and_root_match_scipy() -> None:
    """The agent's numpy-only tube maths (no scipy import in an agent) agree with scipy.linalg."""
    import scipy.linalg

    from spec.tube import _solve_dare, _solve_discrete_lyapunov, _symmetric_sqrt

    rng = np.random.default_rng(7)
    for _ in range(10):
        A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
        np.testing.assert_allclose(_solve_dare(A, B), scipy.linalg.solve_discrete_are(A, B, np.eye(4), np.eye(2)),
                                   rtol=1e-7, atol=1e-8)
        a = rng.normal(size=(4, 4))
        a /= 1.1 * max(abs(np.linalg.eigvals(a)))
        X = _solve_discrete_lyapunov(a, np.eye(4))
        np.testing.assert_allclose(X, scipy.linalg.solve_discrete_lyapunov(a, np.eye(4)), atol=1e-9)
        np.testing.assert_allclose(_symmetric_sqrt(X), scipy.linalg.sqrtm(X).real, atol=1e-9)


def test_the_open_loop_wheel_view_stays_within_the_wheel_limit():
    """The wheel speeds of the open-loop view are clipped at ``wheel_limit`` (the env refuses a control with an
    absurd wheel speed as a whole, though the robot follows the flat input)."""
    from agent.tracking import Tracker
    from spec.tube import design_tube

    d = DYN
    x = np.array([0.0, 0.0, 1.0, 0.0])  # moving along x, heading along x, asked to turn hard
    plan_states, plan_inputs = np.array([x, x]), np.array([[0.0, 2.0]])
    free = Tracker(design_tube(d.A, d.B, d.C), 0.5, d.u_min, d.u_max, 0.05)
    fastest = max(abs(w) for pair in free.command(0, x, 0.0, plan_states, plan_inputs).wheels for w in pair)
    limited = Tracker(design_tube(d.A, d.B, d.C), 0.5, d.u_min, d.u_max, 0.05, wheel_limit=0.5 * fastest)
    command = limited.command(0, x, 0.0, plan_states, plan_inputs)
    assert max(abs(w) for pair in command.wheels for w in pair) == pytest.approx(0.5 * fastest)
    assert np.allclose(command.accel, free.command(0, x, 0.0, plan_states, plan_inputs).accel)
