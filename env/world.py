"""The simulated world: one persistent pymunk space with the regions and one body per robot (DESIGN.md §8).

:class:`World` owns the space for the whole run.  Each robot is a dynamic
circle of the robot radius driven the way pymunk's top-down "tank" example
drives a body: a kinematic *control body* is joined to it by a
``PivotJoint`` (``max_bias = 0``, ``max_force`` bounded: linear drive and
the wheels' grip against sliding sideways) and a ``GearJoint`` (``max_bias = 0``,
bounded: angular drive, the same wheel force on the lever of half the axle).
Each physics step (``PHYSICS_STEPS`` per sub-step of ``dt / n``) sets the
control body's velocity ``v`` along the robot's heading and its angular
velocity ``w``, from one of two commands: a :class:`FlatDrive` (the flat
acceleration the agent's tracker chose for the step: the robot's onboard
loop follows the planning model's motion from the step's start state at the
physics rate, turning as a unicycle must) or wheel speeds
(``v = (v_r + v_l)/2``, ``w = (v_r - v_l)/(2 d)``, e.g. the brake of an
orphaned robot),
and ``space.step`` lets the joints pull the robot towards that motion while
contacts with the workspace walls (static segments), solid regions (static
polygons, ``solid = true``) and other robots push back.  Every contact that
begins is kept as a :class:`Contact` (time, place, with what).  Other regions
are sensor shapes: they never push a robot; each robot's state lists the
regions its body overlaps after the step.  Region changes (scripted events,
injects) add, replace or remove shapes in the same space.  Optional wheel slip
multiplies each wheel speed by ``1 + slip * N(0, 1)`` (seeded per step) in every physics step.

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
#: the drive's force bound per unit mass (m/s^2): far above what a plan asks (|a| <= a few m/s^2), far below
#: what a contact with a wall or another robot can resist.  Its torque bound is the same wheel force on the
#: lever of half the axle (the wheels pushing opposite ways), ``DRIVE_ACCEL * mass * d``: with the default body
#: (radius 0.1 m, d = 0.05 m) an angular acceleration of 500 rad/s^2
DRIVE_ACCEL = 50.0
#: physics steps per sub-step: the onboard tracking loop (:meth:`World._tracked_drive`) runs at this rate
PHYSICS_STEPS = 4
#: the onboard loop's correction rate (1/s): a position lag shrinks by ``1 - rate h`` per physics step of h
TRACKING_RATE = 25.0
#: below this aimed speed (m/s) the onboard loop keeps the heading (no direction to turn to)
STANDSTILL_AIM = 1e-6
#: the fraction of the angular drive bound a large turn plans to brake with (the rest absorbs the discrete steps)
TURN_BRAKING = 0.8
#: penetration pymunk tolerates before pushing apart (m); its default (0.1) is meant for pixels
COLLISION_SLOP = 1e-3
_ROBOT, _WALL, _SOLID, _SENSOR = 1, 2, 3, 4


@dataclass(frozen=True)
class FlatDrive:
    """One control step's command of a robot: the flat acceleration ``accel`` held over the step (the
    tracked input ``u_k`` of the planning model).  The robot's onboard loop follows the model's motion from
    the state the step started in (:meth:`World._tracked_drive`)."""

    accel: tuple[float, float]


#: what drives a robot over one step: a flat acceleration, or wheel speeds ``(v_r, v_l)`` spread over the step
Command = FlatDrive | Sequence[tuple[float, float]]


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
        #: the angular acceleration the drive's torque bound gives the body (rad/s^2)
        self._angular_accel = DRIVE_ACCEL * ROBOT_MASS * state.half_axle / pymunk.moment_for_circle(
            ROBOT_MASS, 0.0, state.radius)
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
        gear.max_force = DRIVE_ACCEL * ROBOT_MASS * self._state.half_axle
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

    def advance(self, commands: Mapping[str, Command]) -> WorldState:
        """Advance one control step of ``dt`` in :attr:`substeps` sub-steps of :data:`PHYSICS_STEPS` physics
        steps each; returns the new state.

        A robot's command is a :class:`FlatDrive` (its onboard loop tracks the flat motion of the step, see
        :meth:`_tracked_drive`) or a list of wheel speeds spread evenly over the step (entry ``g * len // N``
        drives physics step g of N); a robot without a command coasts straight at its speed.  pymunk moves a
        body in physics step g with the velocity solved in step g-1 (positions are integrated before the
        solver runs), so every drive is set one physics step ahead, and along the heading the body will have
        when that velocity moves it (so a body that does not slide has its velocity along its heading).
        """
        state = self._state
        n, m = self.substeps, PHYSICS_STEPS
        h = state.dt / (n * m)
        rng = np.random.default_rng([state.seed, state.step])
        speeds = {a: r.speed for a, r in state.robots.items()}
        paths: dict[str, list[tuple[float, float]]] = {a: [] for a in self._bodies}
        self._began = []
        for g in range(n * m):
            for agent_id, body in self._bodies.items():
                command = commands.get(agent_id)
                if isinstance(command, FlatDrive):
                    v, w = self._tracked_drive(body, state.robots[agent_id], command, g * h, h)
                elif command:
                    v_r, v_l = _wheels_ahead(command, g, n * m)
                    v, w = 0.5 * (v_r + v_l), (v_r - v_l) / (2.0 * state.half_axle)
                else:
                    v, w = speeds[agent_id], 0.0
                if state.slip > 0 and command:
                    v_r = (v + state.half_axle * w) * (1.0 + state.slip * rng.standard_normal())
                    v_l = (v - state.half_axle * w) * (1.0 + state.slip * rng.standard_normal())
                    v, w = 0.5 * (v_r + v_l), (v_r - v_l) / (2.0 * state.half_axle)
                ahead = body.angle + body.angular_velocity * h  # the angle after this step's integration
                control = self._controls[agent_id]
                control.position = body.position
                control.velocity = (v * math.cos(ahead), v * math.sin(ahead))
                control.angular_velocity = w
            self._now = state.time + (g + 1) * h
            self.space.step(h)
            if (g + 1) % m == 0:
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

    def _tracked_drive(self, body: pymunk.Body, start: RobotState, drive: FlatDrive, t: float,
                       h: float) -> tuple[float, float]:
        """The robot's onboard loop: ``(v, w)`` for the physics step after the one starting at ``t``.

        The reference is the flat model's step from the state the step started in, ``r(t) = p_0 + v_0 t +
        a t^2 / 2`` (``v_0 = speed (cos th_0, sin th_0)``, what the agent measured).  The velocity set now
        moves the body from ``p' = p + V h`` (where this step takes it) over ``[t + h, t + 2h]``; the aim
        is ``V* = (r(t + 2h) - r(t + h)) / h + TRACKING_RATE (r(t + h) - p')`` (exact for the quadratic
        reference, and a lag ``e`` shrinks to ``(1 - TRACKING_RATE h) e`` per physics step; catching up may
        ask more than the plan's ``a_max``, within the drive's ``DRIVE_ACCEL``).  In the last physics step
        of the control step it is the model's end velocity ``v_0 + a dt`` (no correction: the velocity the
        next step starts from, as the model's state has it).  A unicycle moves along its heading only:
        ``v`` is ``V*``'s component on the heading the body will have, and ``w`` turns the heading towards
        the next aim ``V* + a h`` (or its opposite, driving backwards, whichever is nearer): dead-beat for
        small angles, at most ``sqrt(2 f alpha |error|)`` for large ones (braking at the fraction
        ``f = TURN_BRAKING`` of the drive's angular acceleration ``alpha``, so that the turn stops on the aim).
        """
        x0, y0, th0 = start.pose
        vx0, vy0 = start.speed * math.cos(th0), start.speed * math.sin(th0)
        ax, ay = drive.accel
        dt = self._state.dt
        t_next = t + h  # plain floats: this runs for every robot in every physics step
        px = body.position.x + body.velocity.x * h
        py = body.position.y + body.velocity.y * h
        heading = body.angle + body.angular_velocity * h
        if t_next < dt - 0.5 * h:
            mid = t_next + 0.5 * h  # (r(t' + h) - r(t')) / h = v_0 + a (t' + h / 2)
            aim_x = vx0 + ax * mid + TRACKING_RATE * (x0 + vx0 * t_next + 0.5 * ax * t_next * t_next - px)
            aim_y = vy0 + ay * mid + TRACKING_RATE * (y0 + vy0 * t_next + 0.5 * ay * t_next * t_next - py)
        else:
            aim_x, aim_y = vx0 + ax * dt, vy0 + ay * dt
        v = aim_x * math.cos(heading) + aim_y * math.sin(heading)
        towards = (aim_x + ax * h, aim_y + ay * h)
        if math.hypot(towards[0], towards[1]) < STANDSTILL_AIM:
            return v, 0.0
        error = _wrap(math.atan2(towards[1], towards[0]) - heading)
        if abs(error) > math.pi / 2:
            error = _wrap(error + math.pi)
        rate = min(abs(error) / h, math.sqrt(2.0 * TURN_BRAKING * self._angular_accel * abs(error)))
        return v, math.copysign(rate, error)

    def _touching(self, agent_id: str) -> tuple[str, ...]:
        (circle,) = self._bodies[agent_id].shapes
        names = (self._names.get(hit.shape) for hit in self.space.shape_query(circle))
        return tuple(sorted(name for kind_name in names if kind_name is not None
                            for kind, name in [kind_name] if kind in (_SENSOR, _SOLID)))


def _wheels_ahead(commands: Sequence[tuple[float, float]], j: int, n: int) -> tuple[float, float]:
    """The wheel speeds the drive aims at in physics step j of n: those meant for step j+1, whose motion
    pymunk integrates with the velocity solved now.  Past the last one the speeds are extrapolated linearly (a held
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
