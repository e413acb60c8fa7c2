"""The simulated world: a pymunk space with the regions and one unicycle body per agent.

:func:`step_world` is pure: a :class:`WorldState` and the agents' wheel commands
for one control step go in, the next :class:`WorldState` comes out.  Each robot
is a dynamic circle of the robot radius; during every physics sub-step of
``dt / n`` its body velocity is set from the wheel speeds,
``v = (v_r + v_l)/2`` along the heading and ``w = (v_r - v_l)/(2 d)``, and pymunk
integrates the motion and resolves contacts between robots and the workspace
walls (the source of physics drift the tracking tube absorbs).  Optional wheel
slip multiplies each wheel speed by ``1 + slip * N(0, 1)`` (seeded per step).
Regions are sensor shapes: they never push a robot; each robot's state lists
the regions its body overlaps after the step.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
import pymunk

from spec.geometry import Polytope
from spec.scenario import Event, Scenario, apply_event

ROBOT_MASS = 1.0
WALL_THICKNESS = 0.05


@dataclass(frozen=True)
class RobotState:
    """Pose ``(x, y, theta)``, signed forward speed ``v`` and the regions the body overlaps."""

    pose: tuple[float, float, float]
    speed: float
    touching: tuple[str, ...] = ()


@dataclass(frozen=True)
class WorldState:
    """Everything the environment knows at the start of control step ``step``."""

    step: int
    dt: float
    robots: Mapping[str, RobotState]
    regions: Mapping[str, Polytope]
    revision: int
    workspace: Polytope
    radius: float
    half_axle: float
    slip: float = 0.0
    seed: int = 0

    @property
    def time(self) -> float:
        return self.step * self.dt


def initial_world(scenario: Scenario, slip: float = 0.0, seed: int = 0) -> WorldState:
    """Robots at their start states (heading along the start velocity, else +x), regions at t = 0."""
    robots = {}
    for agent in scenario.agents:
        x, y, vx, vy = (float(c) for c in agent.start[:4])
        speed = math.hypot(vx, vy)
        robots[agent.id] = RobotState((x, y, math.atan2(vy, vx) if speed > 0 else 0.0), speed)
    return WorldState(step=0, dt=scenario.dt, robots=robots, regions=dict(scenario.regions), revision=0,
                      workspace=scenario.workspace, radius=scenario.robot.radius,
                      half_axle=scenario.robot.axle, slip=slip, seed=seed)


def apply_events(world: WorldState, events: Sequence[Event]) -> tuple[WorldState, list[Event]]:
    """Apply the scripted events due at ``world.step``; returns the new world and those applied."""
    due = [e for e in events if e.step == world.step]
    if not due:
        return world, []
    regions: Mapping[str, Polytope] = world.regions
    for event in due:
        regions = apply_event(regions, event)
    return replace(world, regions=regions, revision=world.revision + 1), due


def set_regions(world: WorldState, regions: Mapping[str, Polytope]) -> WorldState:
    """A world with a new region map and the next revision number."""
    return replace(world, regions=dict(regions), revision=world.revision + 1)


def _space(world: WorldState) -> tuple[pymunk.Space, dict[str, pymunk.Body], dict[str, pymunk.Shape]]:
    space = pymunk.Space()
    space.gravity = (0.0, 0.0)
    verts = world.workspace.vertices()
    for i in range(len(verts)):
        a, b = verts[i], verts[(i + 1) % len(verts)]
        wall = pymunk.Segment(space.static_body, (float(a[0]), float(a[1])), (float(b[0]), float(b[1])),
                              WALL_THICKNESS)
        wall.friction = 0.0
        space.add(wall)
    sensors = {}
    for name, poly in world.regions.items():
        if poly.dim != 2:
            continue
        shape = pymunk.Poly(space.static_body, [tuple(map(float, v)) for v in poly.vertices()])
        shape.sensor = True
        space.add(shape)
        sensors[name] = shape
    bodies = {}
    for agent_id, robot in world.robots.items():
        moment = pymunk.moment_for_circle(ROBOT_MASS, 0.0, world.radius)
        body = pymunk.Body(ROBOT_MASS, moment)
        body.position = robot.pose[:2]
        body.angle = robot.pose[2]
        shape = pymunk.Circle(body, world.radius)
        shape.friction = 0.0
        shape.elasticity = 0.0
        space.add(body, shape)
        bodies[agent_id] = body
    return space, bodies, sensors


def step_world(world: WorldState, wheels: Mapping[str, Sequence[tuple[float, float]]]) -> WorldState:
    """Advance one control step of ``dt``; robots without commands keep their current speed.

    Every robot's command list is split evenly over the step; lists of
    different lengths are each applied over their own sub-step grid.
    """
    space, bodies, sensors = _space(world)
    rng = np.random.default_rng([world.seed, world.step])
    substeps = max([len(w) for w in wheels.values()] + [1])
    h = world.dt / substeps
    speeds = {a: r.speed for a, r in world.robots.items()}
    for j in range(substeps):
        for agent_id, body in bodies.items():
            commands = wheels.get(agent_id)
            if commands:
                v_r, v_l = commands[min(len(commands) - 1, j * len(commands) // substeps)]
                if world.slip > 0:
                    v_r *= 1.0 + world.slip * rng.standard_normal()
                    v_l *= 1.0 + world.slip * rng.standard_normal()
                v, w = 0.5 * (v_r + v_l), (v_r - v_l) / (2.0 * world.half_axle)
            else:
                v, w = speeds[agent_id], 0.0
            speeds[agent_id] = v
            body.velocity = (v * math.cos(body.angle), v * math.sin(body.angle))
            body.angular_velocity = w
        space.step(h)
    by_shape = {id(shape): name for name, shape in sensors.items()}
    robots = {}
    for agent_id, body in bodies.items():
        (circle,) = body.shapes
        touching = sorted(by_shape[id(hit.shape)] for hit in space.shape_query(circle) if id(hit.shape) in by_shape)
        robots[agent_id] = RobotState((float(body.position.x), float(body.position.y), _wrap(body.angle)),
                                      speeds[agent_id], tuple(touching))
    return replace(world, step=world.step + 1, robots=robots)


def _wrap(angle: float) -> float:
    return math.pi - (math.pi - angle) % (2.0 * math.pi)
