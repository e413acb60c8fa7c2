"""Does a well-formed message fit the run?  The checks every subscriber makes after decoding.

:func:`spec.wire.decode` guarantees types, finiteness and size limits; this
module rejects, with a :class:`WireError` naming the field, what is
well-typed but cannot belong to this run of this scenario: an agent that is
not in the scenario, another run, a step outside ``0..H``, a trajectory or a
polytope of the wrong dimension or without interior, a constraint list far
larger than any hub would send, a pose outside the workspace, and speeds or
accelerations of absurd size (more than :data:`ABSURD_FACTOR` times the
model's bounds).  Nothing here touches process state: data in, verdict out.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import numpy as np

from spec.caps import face_cap, limits_for, region_cap
from spec.errors import GeometryError, WireError
from spec.geometry import Polytope
from spec.keys import Keys, ParsedKey
from spec.messages import AddConstraints, HubCommand, PlanReport, Replan, UpdateRegions
from spec.scenario import Scenario
from spec.wire import AgentState, Control, HubStatus, InjectCommand, RegionsUpdate, decode

T = TypeVar("T")

#: a speed or acceleration more than this many times the model's bound is absurd
ABSURD_FACTOR = 5.0
#: speed bound (m/s) used when the model's velocity states are unbounded
DEFAULT_SPEED_BOUND = 10.0
#: a robot may stand at most this far (m) outside the workspace (the walls keep it in)
POSE_SLACK = 1.0
MAX_DEADLINE_S = 3600.0
MAX_REVISION = 10**9


def receive(payload: bytes, cls: type[T], scenario: Scenario, keys: Keys, key: str | None = None) -> T:
    """Decode ``payload`` as ``cls`` within the caps of ``cls`` in this scenario (:mod:`spec.caps`: checked
    on the raw size and while unpacking, before any per-number work) and :func:`admit` it (checked
    against ``key``'s id when given).

    Raises :class:`WireError` naming what is wrong; every subscriber drops and counts on that.
    """
    return admitted(payload, cls, scenario, keys.run, None if key is None else keys.parse(key).ident)


def admitted(payload: bytes, cls: type[T], scenario: Scenario, run: str, key_ident: str | None = None) -> T:
    """:func:`receive` for a caller that knows the run and the key's agent id (or has none: ``None``).

    The order keeps a hostile payload cheap: the raw size, then msgpack's limits while unpacking, then
    :func:`screen` on the unpacked body (who, which run and step, how many regions, faces and
    constraints: no number converted yet), then the conversion and :func:`admit`.
    """
    message = decode(payload, cls, limits_for(cls.__name__, scenario),
                     lambda kind, body: screen(kind, body, scenario, run, key_ident))
    admit(message, scenario, run, key_ident)
    return message


def screen(cls: type, body: Mapping, scenario: Scenario, run: str, key_ident: str | None = None) -> None:
    """The checks of :func:`admit` that need no converted number, on an unpacked body of type ``cls``.

    Only what is well-typed is judged here (a wrong type is left to the conversion, which names it),
    and nothing here accepts: :func:`admit` still checks the converted message in full.
    """
    if cls not in _ADMITTED:
        return
    name = cls.__name__
    agent = body.get("agent")
    if isinstance(agent, str):
        known_agent(agent, scenario, name)
        if key_ident is not None and key_ident != agent:
            raise WireError(f"{name} of agent {agent!r} arrived on agent {key_ident!r}'s key")
    message_run = body.get("run")
    if isinstance(message_run, str) and message_run != run:
        raise WireError(f"{name} of run {message_run[:64]!r}, this is run {run!r}")
    for field in ("step", "from_step"):
        value = body.get(field)
        if type(value) is int:
            _step(value, scenario, f"{name}.{field}")
    if cls is RegionsUpdate:
        _raw_regions(body.get("regions"), scenario, "RegionsUpdate.regions")
    elif cls is InjectCommand:
        _raw_polytope(body.get("polytope"), scenario, "InjectCommand.polytope")
    elif cls is PlanReport:
        h = scenario.horizon
        for field, rows in (("outputs", h + 1), ("states", h + 1), ("inputs", h)):
            value = body.get(field)
            if isinstance(value, list) and len(value) != rows:
                raise WireError(f"PlanReport.{field}: {len(value)} rows, expected {rows}")
    elif cls is HubCommand:
        _raw_actions(body.get("actions"), scenario)


#: the message types :func:`admit` checks (the others are small and need nothing of the run)
_ADMITTED = (AgentState, Control, PlanReport, HubCommand, HubStatus, RegionsUpdate, InjectCommand)


def _raw_polytope(value: object, scenario: Scenario, where: str) -> None:
    """Faces and dimension of an unpacked ``{"A": rows, "b": [...]}``, before any LP or array."""
    rows = value.get("A") if isinstance(value, Mapping) else None
    if not isinstance(rows, list):
        return
    if len(rows) > face_cap(scenario):
        raise WireError(f"{where}: {len(rows)} faces, at most {face_cap(scenario)} in this run")
    ny = scenario.dynamics.C.shape[0]
    if any(isinstance(row, list) and len(row) != ny for row in rows):
        raise WireError(f"{where}: a polytope of another dimension in a {ny}-D output space")


def _raw_regions(value: object, scenario: Scenario, where: str) -> None:
    if not isinstance(value, Mapping):
        return
    if len(value) > region_cap(scenario):
        raise WireError(f"{where}: {len(value)} regions, this run holds at most {region_cap(scenario)}")
    for name, poly in value.items():
        if isinstance(name, str):
            _region_name(name, where)
            _raw_polytope(poly, scenario, f"{where}[{name}]")


def _raw_actions(value: object, scenario: Scenario) -> None:
    if not isinstance(value, list):
        return
    count = 0
    for i, action in enumerate(value):
        if not isinstance(action, Mapping):
            continue
        where = f"HubCommand.actions[{i}]"
        constraints = action.get("constraints")
        if isinstance(constraints, list):
            count += len(constraints)
            if count > _max_constraints(scenario):
                raise WireError(f"HubCommand: more than {_max_constraints(scenario)} constraints "
                                "in one command is absurd")
            for j, constraint in enumerate(constraints):
                if isinstance(constraint, Mapping):
                    step = constraint.get("step")
                    if type(step) is int:
                        _step(step, scenario, f"{where}.constraints[{j}]")
                    _raw_polytope(constraint.get("polytope"), scenario, f"{where}.constraints[{j}].polytope")
        _raw_regions(action.get("regions"), scenario, f"{where}.regions")
        step = action.get("from_step")
        if type(step) is int:
            _step(step, scenario, f"{where}.from_step")


def admit(message: object, scenario: Scenario, run: str, key_ident: str | None = None) -> None:
    """Raise :class:`WireError` unless ``message`` fits ``scenario`` in run ``run``.

    ``key_ident`` is the agent id chunk of the key the message arrived on
    (``env/state/<id>``, ``agent/<id>/plan``, ...): it must name the same agent.
    """
    checks: dict[type, Callable[[Any, Scenario], None]] = {
        AgentState: _state, Control: _control, PlanReport: _report, HubCommand: _command,
        HubStatus: _status, RegionsUpdate: _regions_update, InjectCommand: _inject}
    check = checks.get(type(message))
    if check is None:
        return
    agent = getattr(message, "agent", None)
    if agent is not None:
        known_agent(agent, scenario, type(message).__name__)
        if key_ident is not None and key_ident != agent:
            raise WireError(f"{type(message).__name__} of agent {agent!r} arrived on agent {key_ident!r}'s key")
    message_run = getattr(message, "run", None)
    if message_run is not None and message_run != run:
        raise WireError(f"{type(message).__name__} of run {message_run[:64]!r}, this is run {run!r}")
    check(message, scenario)


def admit_token(parsed: ParsedKey, scenario: Scenario) -> None:
    """A liveliness token must be an agent of the scenario, or the one hub or env (called ``hub``, ``env``)."""
    if parsed.role == "agent":
        known_agent(parsed.ident or "", scenario, "liveliness token")
    elif parsed.role in ("hub", "env") and parsed.ident != parsed.role:
        raise WireError(f"liveliness token of a {parsed.role} called {parsed.ident!r}: it is called {parsed.role!r}")


def known_agent(agent: str, scenario: Scenario, where: str) -> str:
    if agent not in scenario.agent_ids:
        raise WireError(f"{where}: agent {agent[:64]!r} is not in scenario {scenario.name!r}")
    return agent


def _step(value: int, scenario: Scenario, where: str, last: int | None = None) -> None:
    top = scenario.horizon if last is None else last
    if not 0 <= value <= top:
        raise WireError(f"{where}: step {value} outside 0..{top}")


def speed_bound(scenario: Scenario) -> float:
    """The largest finite bound on a non-output state (the velocities of the flat model), else the default."""
    d = scenario.dynamics
    ny = d.C.shape[0]
    bounds = [abs(float(v)) for v in (*d.x_min[ny:], *d.x_max[ny:]) if math.isfinite(v)]
    return max(bounds) if bounds else DEFAULT_SPEED_BOUND


def _accel_bound(scenario: Scenario) -> float:
    d = scenario.dynamics
    bounds = [abs(float(v)) for v in (*d.u_min, *d.u_max) if math.isfinite(v)]
    return max(bounds) if bounds else DEFAULT_SPEED_BOUND


def _polytope(poly: Polytope, scenario: Scenario, where: str) -> None:
    if poly.A.shape[0] > face_cap(scenario):
        raise WireError(f"{where}: {poly.A.shape[0]} faces, at most {face_cap(scenario)} in this run")
    ny = scenario.dynamics.C.shape[0]
    if poly.dim != ny:
        raise WireError(f"{where}: a {poly.dim}-D polytope in a {ny}-D output space")
    if ny == 2:
        try:
            poly.vertices()
        except GeometryError as err:
            raise WireError(f"{where}: {err}") from None


def _region_map(regions: Mapping[str, Polytope], scenario: Scenario, where: str) -> None:
    if len(regions) > region_cap(scenario):
        raise WireError(f"{where}: {len(regions)} regions, this run holds at most {region_cap(scenario)}")
    for name, poly in regions.items():
        _region_name(name, where)
        _polytope(poly, scenario, f"{where}[{name}]")


def check_region_name(name: str, where: str) -> None:
    """Raise :class:`WireError` unless ``name`` can name a region (letters, digits, ``_``; not a digit first)."""
    _region_name(name, where)


def _region_name(name: str, where: str) -> None:
    if not name or len(name) > 64 or not (name[0].isalpha() or name[0] == "_") or not all(
            c.isalnum() or c == "_" for c in name):
        raise WireError(f"{where}: {name[:64]!r} is not a region name")


def _state(state: AgentState, scenario: Scenario) -> None:
    _step(state.step, scenario, "AgentState")
    if state.revision > MAX_REVISION:
        raise WireError(f"AgentState.revision {state.revision} is absurd")
    outside = -float(np.asarray(scenario.workspace.signed_distance(np.array([state.pose[:2]])))[0])
    if outside > POSE_SLACK:
        raise WireError(f"AgentState.pose {state.pose[:2]} is {outside:.3g} m outside the workspace")
    if abs(state.speed) > ABSURD_FACTOR * speed_bound(scenario):
        raise WireError(f"AgentState.speed {state.speed:.3g} m/s is absurd")


def _control(control: Control, scenario: Scenario) -> None:
    _step(control.step, scenario, "Control", scenario.horizon - 1)
    _step(control.plan_step, scenario, "Control.plan_step", control.step)
    limit = ABSURD_FACTOR * speed_bound(scenario)
    if max(abs(w) for pair in control.wheels for w in pair) > limit:
        raise WireError(f"Control.wheels: a wheel speed above {limit:g} m/s is absurd")
    if max(abs(a) for a in control.accel) > ABSURD_FACTOR * _accel_bound(scenario):
        raise WireError("Control.accel: an acceleration of absurd size")
    d = scenario.dynamics
    rest = scenario.horizon - control.step - 1
    for name, width in (("ahead_states", d.A.shape[0]), ("ahead_inputs", d.B.shape[1])):
        rows = getattr(control, name)
        if len(rows) > rest or any(len(row) != width for row in rows):
            raise WireError(f"Control.{name}: expected at most {rest} rows of {width} numbers (the plan's "
                            f"remaining steps), got {len(rows)}")
    if any(abs(u) > ABSURD_FACTOR * _accel_bound(scenario) for row in control.ahead_inputs for u in row):
        raise WireError("Control.ahead_inputs: an acceleration of absurd size")


def _report(report: PlanReport, scenario: Scenario) -> None:
    d = scenario.dynamics
    h = scenario.horizon
    want = {"outputs": (h + 1, d.C.shape[0]), "states": (h + 1, d.A.shape[0]), "inputs": (h, d.B.shape[1])}
    for name, shape in want.items():
        if getattr(report, name).shape != shape:
            raise WireError(f"PlanReport.{name}: shape {getattr(report, name).shape}, expected {shape}")
    _step(report.from_step, scenario, "PlanReport.from_step")
    for k in report.constrained_steps:
        _step(k, scenario, "PlanReport.constrained_steps")
    if len(report.constraints) > _max_constraints(scenario):
        raise WireError(f"PlanReport.constraints: {len(report.constraints)} labels is absurd")


def _max_constraints(scenario: Scenario) -> int:
    """More hub constraints than one per step, agent and a few group leaves is no hub's doing."""
    return (scenario.horizon + 1) * (len(scenario.agents) + 8)


def _command(command: HubCommand, scenario: Scenario) -> None:
    count = 0
    for i, action in enumerate(command.actions):
        where = f"HubCommand.actions[{i}]"
        if isinstance(action, AddConstraints):
            count += len(action.constraints)
            for j, constraint in enumerate(action.constraints):
                _step(constraint.step, scenario, f"{where}.constraints[{j}]")
                _polytope(constraint.polytope, scenario, f"{where}.constraints[{j}].polytope")
        elif isinstance(action, UpdateRegions):
            _region_map(action.regions, scenario, f"{where}.regions")
        elif isinstance(action, Replan):
            _replan(action, scenario, where)
    if count > _max_constraints(scenario):
        raise WireError(f"HubCommand: {count} constraints in one command is absurd")


def _replan(replan: Replan, scenario: Scenario, where: str) -> None:
    _step(replan.from_step, scenario, f"{where}.from_step")
    nx = scenario.dynamics.A.shape[0]
    if replan.executed_states is not None and replan.executed_states.shape[1] != nx:
        raise WireError(f"{where}.executed_states: {replan.executed_states.shape[1]} columns, expected {nx}")
    if replan.deadline_s is not None and replan.deadline_s > MAX_DEADLINE_S:
        raise WireError(f"{where}.deadline_s: {replan.deadline_s:g} s is absurd")


def _status(status: HubStatus, scenario: Scenario) -> None:
    _step(status.step, scenario, "HubStatus")
    for region, agent in status.assignment.items():
        _region_name(region, "HubStatus.assignment")
        known_agent(agent, scenario, "HubStatus.assignment")


def _regions_update(update: RegionsUpdate, scenario: Scenario) -> None:
    _step(update.step, scenario, "RegionsUpdate")
    if update.revision > MAX_REVISION:
        raise WireError(f"RegionsUpdate.revision {update.revision} is absurd")
    _region_map(update.regions, scenario, "RegionsUpdate.regions")


def _inject(command: InjectCommand, scenario: Scenario) -> None:
    _region_name(command.region, "InjectCommand.region")
    if command.polytope is not None:
        _polytope(command.polytope, scenario, "InjectCommand.polytope")
        _overlaps_workspace(command.polytope, scenario, f"InjectCommand: region {command.region!r}")


def _overlaps_workspace(poly: Polytope, scenario: Scenario, where: str) -> None:
    """A live region must share its bounding box with the workspace's: one far away is a typo or an attack."""
    lo, hi = poly.vertices().min(axis=0), poly.vertices().max(axis=0)
    w = scenario.workspace.vertices()
    w_lo, w_hi = w.min(axis=0), w.max(axis=0)
    if np.any(hi < w_lo) or np.any(lo > w_hi):
        raise WireError(f"{where} lies outside the workspace "
                        f"(x {w_lo[0]:g}..{w_hi[0]:g}, y {w_lo[1]:g}..{w_hi[1]:g})")

