"""The simulated world: one persistent pymunk space with the regions and one body per robot (DESIGN.md §8).

:class:`World` owns the space for the whole run.  Each robot is a dynamic
circle of the robot radius driven the way pymunk's top-down "tank" example
drives a body: a kinematic *control body* is joined to it by a
``PivotJoint`` (``max_bias = 0``, ``max_force`` bounded: linear drive and
the wheels' grip against sliding sideways) and a ``GearJoint`` (``max_bias = 0``,
bounded: angular drive).  During every physics sub-step of ``dt / n`` the
control body's velocity is set from the wheel speeds,
``v = (v_r + v_l)/2`` along the robot's heading and ``w = (v_r - v_l)/(2 d)``,
and ``space.step`` lets the joints pull the robot towards that motion while
contacts with the workspace walls (static segments), solid regions (static
polygons, ``solid = true``) and other robots push back.  Every contact that
begins is kept as a :class:`Contact` (time, place, with what).  Other regions
are sensor shapes: they never push a robot; each robot's state lists the
regions its body overlaps after the step.  Region changes (scripted events,
injects) add, replace or remove shapes in the same space.  Optional wheel slip
multiplies each wheel speed by ``1 + slip * N(0, 1)`` (seeded per step).

:class:`WorldState` is the world as data (what a restarted environment
rebuilds a :class:`World` from, see :mod:`env.resume`).
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pymunk

from spec.geometry import Polytope
from spec.scenario import Event, Scenario, apply_event

ROBOT_MASS = 1.0
WALL_THICKNESS = 0.05
#: physics sub-steps per control step (every one is a sample of the dense executed motion)
SUBSTEPS = 10
#: the drive's force and torque bounds per unit mass / inertia (m/s^2, rad/s^2): far above what a plan asks
#: (|a| <= a few m/s^2), far below what a contact with a wall or another robot can resist
DRIVE_ACCEL = 50.0
DRIVE_ANGULAR_ACCEL = 200.0
#: penetration pymunk tolerates before pushing apart (m); its default (0.1) is meant for pixels
COLLISION_SLOP = 1e-3
_ROBOT, _WALL, _SOLID, _SENSOR = 1, 2, 3, 4


@dataclass(frozen=True)
class Contact:
    """A contact that began at ``time`` at point ``(x, y)`` between robot ``agent`` and ``other``.

    ``kind`` is ``"robot"`` (``other`` = the other agent, ``agent < other``), ``"wall"`` (the
    workspace boundary, ``other = "wall"``) or ``"solid"`` (``other`` = region).
    """

    time: float
    agent: str
    kind: str
    other: str
    x: float
    y: float


@dataclass(frozen=True)
class RobotState:
    """Pose ``(x, y, theta)``, signed forward speed ``v``, the regions the body overlaps;
    ``path``: the positions after each physics sub-step of the step that ended here (the last is the pose);
    ``contacts``: the contacts of this robot that began during that step."""

    pose: tuple[float, float, float]
    speed: float
    touching: tuple[str, ...] = ()
    path: tuple[tuple[float, float], ...] = ()
    contacts: tuple[Contact, ...] = ()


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
    solid: frozenset[str] = field(default_factory=frozenset)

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
                      half_axle=scenario.robot.axle, slip=slip, seed=seed,
                      solid=scenario.solid)


def due_events(events: Sequence[Event], step: int) -> list[Event]:
    """The scripted events that happen at ``step``."""
    return [e for e in events if e.step == step]


class World:
    """One run's world: the pymunk space, the robots' bodies and the region shapes, advanced step by step."""

    def __init__(self, state: WorldState, substeps: int = SUBSTEPS) -> None:
        self._state = state
        self.substeps = substeps
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.collision_slop = COLLISION_SLOP
        self._names: dict[pymunk.Shape, tuple[int, str]] = {}  # shape -> (collision type, agent/region name)
        self._region_shapes: dict[str, pymunk.Shape] = {}
        self._bodies: dict[str, pymunk.Body] = {}
        self._controls: dict[str, pymunk.Body] = {}
        self._began: list[Contact] = []
        self._now = state.time
        self._add_walls(state.workspace)
        for name, poly in state.regions.items():
            self._add_region(name, poly)
        for agent_id, robot in state.robots.items():
            self._add_robot(agent_id, robot)
        for other in (_ROBOT, _WALL, _SOLID):
            self.space.on_collision(_ROBOT, other, begin=self._on_contact)

    # -- the world as data

    @property
    def state(self) -> WorldState:
        return self._state

    step = property(lambda self: self._state.step)
    dt = property(lambda self: self._state.dt)
    time = property(lambda self: self._state.time)
    robots = property(lambda self: self._state.robots)
    regions = property(lambda self: self._state.regions)
    revision = property(lambda self: self._state.revision)
    slip = property(lambda self: self._state.slip)
    seed = property(lambda self: self._state.seed)

    # -- building the space

    def _add_walls(self, workspace: Polytope) -> None:
        verts = workspace.vertices()
        for i in range(len(verts)):
            a, b = verts[i], verts[(i + 1) % len(verts)]
            wall = pymunk.Segment(self.space.static_body, (float(a[0]), float(a[1])), (float(b[0]), float(b[1])),
                                  WALL_THICKNESS)
            wall.friction = 0.0
            wall.collision_type = _WALL
            self.space.add(wall)
            self._names[wall] = (_WALL, "wall")

    def _add_region(self, name: str, poly: Polytope) -> None:
        if poly.dim != 2:
            return
        shape = pymunk.Poly(self.space.static_body, [(float(v[0]), float(v[1])) for v in poly.vertices()])
        solid = name in self._state.solid
        shape.sensor = not solid
        shape.friction = 0.0
        shape.collision_type = _SOLID if solid else _SENSOR
        self.space.add(shape)
        self._region_shapes[name] = shape
        self._names[shape] = (shape.collision_type, name)

    def _remove_region(self, name: str) -> None:
        shape = self._region_shapes.pop(name, None)
        if shape is not None:
            self.space.remove(shape)
            del self._names[shape]

    def _add_robot(self, agent_id: str, robot: RobotState) -> None:
        radius = self._state.radius
        moment = pymunk.moment_for_circle(ROBOT_MASS, 0.0, radius)
        body = pymunk.Body(ROBOT_MASS, moment)
        body.position = robot.pose[:2]
        body.angle = robot.pose[2]
        body.velocity = (robot.speed * math.cos(robot.pose[2]), robot.speed * math.sin(robot.pose[2]))
        shape = pymunk.Circle(body, radius)
        shape.friction = 0.0
        shape.elasticity = 0.0
        shape.collision_type = _ROBOT
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        control.position = body.position
        pivot = pymunk.PivotJoint(control, body, (0.0, 0.0), (0.0, 0.0))
        pivot.max_bias = 0.0
        pivot.max_force = DRIVE_ACCEL * ROBOT_MASS
        gear = pymunk.GearJoint(control, body, 0.0, 1.0)
        gear.max_bias = 0.0
        gear.max_force = DRIVE_ANGULAR_ACCEL * moment
        self.space.add(body, shape, control, pivot, gear)
        self._bodies[agent_id] = body
        self._controls[agent_id] = control
        self._names[shape] = (_ROBOT, agent_id)

    def _on_contact(self, arbiter: pymunk.Arbiter, _space: pymunk.Space, _data: object) -> None:
        robot, other = arbiter.shapes
        (_, agent), (kind, name) = self._names[robot], self._names[other]
        points = arbiter.contact_point_set.points
        x, y = points[0].point_a if points else (robot.body.position if robot.body is not None else (0.0, 0.0))
        label = {_ROBOT: "robot", _WALL: "wall", _SOLID: "solid"}[kind]
        if kind == _ROBOT:
            agent, name = sorted((agent, name))
        self._began.append(Contact(round(self._now, 9), agent, label, name, float(x), float(y)))

    # -- changes of the regions

    def apply_events(self, events: Sequence[Event]) -> list[Event]:
        """Apply the scripted events due at the current step; returns those applied."""
        due = due_events(events, self.step)
        if due:
            regions: Mapping[str, Polytope] = self._state.regions
            for event in due:
                regions = apply_event(regions, event)
            self.set_regions(regions)
        return due

    def set_regions(self, regions: Mapping[str, Polytope]) -> None:
        """New region map (next revision): shapes of changed regions are replaced, of gone ones removed."""
        old = self._state.regions
        for name in set(old) - set(regions):
            self._remove_region(name)
        for name, poly in regions.items():
            if name not in old or old[name] is not poly:
                self._remove_region(name)
                self._add_region(name, poly)
        self._state = replace(self._state, regions=dict(regions), revision=self._state.revision + 1)

    # -- motion

    def advance(self, wheels: Mapping[str, Sequence[tuple[float, float]]]) -> WorldState:
        """Advance one control step of ``dt`` in :attr:`substeps` physics sub-steps; returns the new state.

        Every robot's command list is spread evenly over the sub-steps (entry
        ``j * len // n`` is the motion of sub-step j); a robot without commands
        coasts straight at its speed.  pymunk moves a body in step j with the
        velocity solved in step j-1 (positions are integrated before the
        solver runs), so the drive is set one sub-step ahead (see :func:`_wheels_ahead`).
        """
        state = self._state
        n = self.substeps
        h = state.dt / n
        rng = np.random.default_rng([state.seed, state.step])
        speeds = {a: r.speed for a, r in state.robots.items()}
        paths: dict[str, list[tuple[float, float]]] = {a: [] for a in self._bodies}
        self._began = []
        for j in range(n):
            for agent_id, body in self._bodies.items():
                commands = wheels.get(agent_id)
                if commands:
                    v_r, v_l = _wheels_ahead(commands, j, n)
                    if state.slip > 0:
                        v_r *= 1.0 + state.slip * rng.standard_normal()
                        v_l *= 1.0 + state.slip * rng.standard_normal()
                    v, w = 0.5 * (v_r + v_l), (v_r - v_l) / (2.0 * state.half_axle)
                else:
                    v, w = speeds[agent_id], 0.0
                control = self._controls[agent_id]
                control.position = body.position
                control.velocity = (v * math.cos(body.angle), v * math.sin(body.angle))
                control.angular_velocity = w
            self._now = state.time + (j + 1) * h
            self.space.step(h)
            for agent_id, body in self._bodies.items():
                paths[agent_id].append((float(body.position.x), float(body.position.y)))
                heading = (math.cos(body.angle), math.sin(body.angle))
                speeds[agent_id] = float(body.velocity.x * heading[0] + body.velocity.y * heading[1])
        robots = {}
        for agent_id, body in self._bodies.items():
            robots[agent_id] = RobotState(
                (float(body.position.x), float(body.position.y), _wrap(body.angle)), speeds[agent_id],
                self._touching(agent_id), tuple(paths[agent_id]),
                tuple(c for c in self._began if c.agent == agent_id or (c.other == agent_id and c.kind == "robot")))
        self._state = replace(state, step=state.step + 1, robots=robots)
        return self._state

    def _touching(self, agent_id: str) -> tuple[str, ...]:
        (circle,) = self._bodies[agent_id].shapes
        names = (self._names.get(hit.shape) for hit in self.space.shape_query(circle))
        return tuple(sorted(name for kind_name in names if kind_name is not None
                            for kind, name in [kind_name] if kind in (_SENSOR, _SOLID)))


def _wheels_ahead(commands: Sequence[tuple[float, float]], j: int, n: int) -> tuple[float, float]:
    """The wheel speeds the drive aims at in sub-step j: those meant for sub-step j+1, whose motion pymunk
    integrates with the velocity solved now.  Past the last one the speeds are extrapolated linearly (a held
    acceleration changes them linearly); the next control step's commands are not known yet."""
    def at(i: int) -> tuple[float, float]:
        return commands[min(len(commands) - 1, i * len(commands) // n)]
    if j + 1 < n:
        return at(j + 1)
    if n < 2:
        return at(n - 1)
    (r1, l1), (r0, l0) = at(n - 1), at(n - 2)
    return 2.0 * r1 - r0, 2.0 * l1 - l0


def _wrap(angle: float) -> float:
    return math.pi - (math.pi - angle) % (2.0 * math.pi)
