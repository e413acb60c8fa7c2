"""The msgpack wire codec: ``{"v": 1, "type": NAME, "body": {...}}`` for every message.

A message class has ``to_dict() -> dict`` and ``from_dict(d) -> cls`` (raising
:class:`WireError`); :func:`encode` / :func:`decode` wrap them in the envelope.
Decoding rejects, with a :class:`WireError` naming the problem, anything that is
not msgpack, another protocol version, an unknown or unexpected type, payloads
or containers over the size limits, and NaN or infinite numbers anywhere: a
value that may be infinite (a robustness) travels as the string ``"inf"`` or
``"-inf"`` (:func:`extended_out` / :func:`as_extended`).

Besides the hub<->agent messages of :mod:`spec.messages` (``HubCommand``,
``PlanReport``) this module defines the environment's messages
:class:`RegionsUpdate`, :class:`AgentState`, :class:`InjectCommand`, the
agent's :class:`Control`, the hub's per-step :class:`HubStatus` and the env's answer with the
run's scenario, :class:`ScenarioText` (what a recorder joining from elsewhere learns the run from).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar, cast

import msgpack
import numpy as np

from spec.dynamics import flat_state
from spec.errors import WireError
from spec.fields import (
    as_array,
    as_bool,
    as_extended,
    as_float,
    as_int,
    as_list,
    as_optional_float,
    as_polytope,
    as_regions,
    as_str,
    extended_out,
    get,
    polytope_out,
)
from spec.health import HubEvent, ProcessStats
from spec.kinds import CLOCKS, REGION_CHANGES, RegionChange
from spec.messages import HubCommand, InjectAnswer, PlanReport

PROTOCOL_VERSION = 1
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024
MAX_ITEMS = 200_000
MAX_DEPTH = 32


@dataclass(frozen=True)
class Limits:
    """What one payload may hold: its size in bytes, items per container, characters per string.

    :func:`decode` checks the size before unpacking and hands the other two to msgpack, which
    enforces them while unpacking; per-type limits derived from a scenario: :mod:`spec.caps`.
    """

    max_bytes: int = MAX_PAYLOAD_BYTES
    max_items: int = MAX_ITEMS
    max_string: int = MAX_PAYLOAD_BYTES


DEFAULT_LIMITS = Limits()


class WireMessage(Protocol):
    """What every message class has: ``to_dict()`` and ``from_dict(d)`` (raising :class:`WireError`)."""

    def to_dict(self) -> dict[str, Any]: ...

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Any: ...


M = TypeVar("M")


# ---------------------------------------------------------------------------
# environment and hub-status messages


@dataclass(frozen=True)
class RegionsUpdate:
    """The environment's current regions (original sets, no margin), sent whenever they change.

    ``revision`` grows by one per change; ``cause`` says why ("initial",
    "scripted move wp1", "inject add box").
    """

    step: int
    time: float
    revision: int
    regions: Mapping[str, Any]
    cause: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "time": self.time,
            "revision": self.revision,
            "regions": {name: polytope_out(p) for name, p in self.regions.items()},
            "cause": self.cause,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RegionsUpdate:
        w = "RegionsUpdate"
        step = as_int(get(d, "step", w), f"{w}.step", 0)  # the cheap fields first, the polytopes last
        time = as_float(get(d, "time", w), f"{w}.time")
        revision = as_int(get(d, "revision", w), f"{w}.revision", 0)
        cause = as_str(get(d, "cause", w), f"{w}.cause")
        return cls(step=step, time=time, revision=revision, regions=as_regions(get(d, "regions", w), f"{w}.regions"),
                   cause=cause)


@dataclass(frozen=True)
class AgentState:
    """Measured unicycle state of one robot at the start of ``step``.

    ``pose = (x, y, theta)``, ``speed`` = signed forward speed v; the flat state
    is ``(x, y, v cos theta, v sin theta)``.  ``revision`` is the regions
    revision in force at this step, ``touching`` the regions the body overlaps.
    ``path`` holds the positions after each physics sub-step of the step that
    ended here (the executed motion between samples; empty at step 0) and
    ``contacts`` the contacts that began during it, each
    ``(time, kind, other, x, y)`` with kind ``robot``/``wall``/``solid``.
    ``driven`` says what drove the robot over that step (:data:`DRIVEN`: its
    agent's control, the plan-ahead of its last control when the control was
    late, coasting, braking) and ``applied`` the flat input the onboard loop
    followed (None when it coasted or braked on wheel speeds).
    """

    agent: str
    step: int
    time: float
    pose: tuple[float, float, float]
    speed: float
    revision: int = 0
    touching: tuple[str, ...] = ()
    path: tuple[tuple[float, float], ...] = ()
    contacts: tuple[tuple[float, str, str, float, float], ...] = ()
    driven: str = "control"
    applied: tuple[float, float] | None = None

    @property
    def flat(self) -> np.ndarray:
        return flat_state(self.pose, self.speed)

    def to_dict(self) -> dict[str, Any]:
        return {"agent": self.agent, "step": self.step, "time": self.time,
                "pose": [float(p) for p in self.pose], "speed": float(self.speed),
                "revision": self.revision, "touching": list(self.touching),
                "path": [[float(x), float(y)] for x, y in self.path],
                "contacts": [[float(c[0]), c[1], c[2], float(c[3]), float(c[4])] for c in self.contacts],
                "driven": self.driven, "applied": None if self.applied is None else [float(a) for a in self.applied]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> AgentState:
        w = "AgentState"
        pose = as_array(get(d, "pose", w), f"{w}.pose", 1, (3,))
        return cls(
            agent=as_str(get(d, "agent", w), f"{w}.agent"),
            step=as_int(get(d, "step", w), f"{w}.step", 0),
            time=as_float(get(d, "time", w), f"{w}.time"),
            pose=(float(pose[0]), float(pose[1]), float(pose[2])),
            speed=as_float(get(d, "speed", w), f"{w}.speed"),
            revision=as_int(get(d, "revision", w), f"{w}.revision", 0),
            touching=tuple(as_str(t, f"{w}.touching") for t in as_list(get(d, "touching", w), f"{w}.touching")),
            path=_state_path(get(d, "path", w), f"{w}.path"),
            contacts=tuple(_contact(c, f"{w}.contacts") for c in _bounded(get(d, "contacts", w), f"{w}.contacts")),
            driven=_driven(get(d, "driven", w), f"{w}.driven"),
            applied=_pair(get(d, "applied", w), f"{w}.applied"),
        )


#: what drove a robot over a step: its control, the plan-ahead of an earlier control (this one was late),
#: nothing (it coasted at its speed), a brake (its agent is gone)
DRIVEN = ("control", "plan", "coast", "brake")


def _driven(value: Any, where: str) -> str:
    text = as_str(value, where)
    if text not in DRIVEN:
        raise WireError(f"{where}: {text!r} is not one of {', '.join(DRIVEN)}")
    return text


def _pair(value: Any, where: str) -> tuple[float, float] | None:
    if value is None:
        return None
    pair = as_array(value, where, 1, (2,))
    return (float(pair[0]), float(pair[1]))


#: sub-steps (path points) and contacts one state may carry
MAX_STATE_SUBSTEPS = 1000


def _bounded(value: Any, where: str) -> list:
    items = as_list(value, where)
    if len(items) > MAX_STATE_SUBSTEPS:
        raise WireError(f"{where}: {len(items)} entries, at most {MAX_STATE_SUBSTEPS}")
    return items


def _state_path(value: Any, where: str) -> tuple[tuple[float, float], ...]:
    points = as_array(_bounded(value, where), where, 2, (None, 2))
    return tuple((float(x), float(y)) for x, y in points)


def _contact(value: Any, where: str) -> tuple[float, str, str, float, float]:
    items = as_list(value, where)
    if len(items) != 5:
        raise WireError(f"{where}: a contact is [time, kind, other, x, y], got {len(items)} entries")
    return (as_float(items[0], where), as_str(items[1], where), as_str(items[2], where),
            as_float(items[3], where), as_float(items[4], where))


@dataclass(frozen=True)
class Control:
    """An agent's wheel commands for one control step.

    ``wheels`` holds one ``(v_right, v_left)`` pair per physics sub-step of
    ``dt / len(wheels)`` seconds; ``accel`` is the tracked flat acceleration
    ``u = v + K (x - x_nom)`` it came from; ``plan_step`` is the step whose plan
    was used (``< step`` when the re-plan missed its deadline); ``tube`` is
    ``psi(x, x_nom)``; ``replan_s`` the planner's wall time spent on this step,
    ``step_s`` the time from the state's arrival to this command (hub rounds
    included); ``late`` marks a command computed from a plan older than the
    clock allows (a missed re-planning deadline).  ``ahead_states`` /
    ``ahead_inputs`` are the tracked plan's nominal ``(X_nom_j, v_j)`` for the
    steps ``j = step+1, step+2, ...`` to its end: should the next control be
    late, the env tracks them with the tube's law itself (the robot keeps
    executing the plan its agent tracks instead of coasting).
    """

    agent: str
    step: int
    plan_step: int
    accel: tuple[float, float]
    wheels: tuple[tuple[float, float], ...]
    tube: float
    replan_s: float | None = None
    step_s: float | None = None
    late: bool = False
    status: str = "feasible"
    robustness: float | None = None
    ahead_states: tuple[tuple[float, ...], ...] = ()
    ahead_inputs: tuple[tuple[float, ...], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent, "step": self.step, "plan_step": self.plan_step,
            "accel": [float(a) for a in self.accel],
            "wheels": [[float(r), float(l)] for r, l in self.wheels],
            "tube": float(self.tube), "replan_s": self.replan_s, "step_s": self.step_s, "late": self.late,
            "status": self.status,
            "robustness": None if self.robustness is None else extended_out(self.robustness),
            "ahead_states": [[float(x) for x in row] for row in self.ahead_states],
            "ahead_inputs": [[float(u) for u in row] for row in self.ahead_inputs],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Control:
        w = "Control"
        wheels = as_array(get(d, "wheels", w), f"{w}.wheels", 2, (None, 2))
        if not 1 <= len(wheels) <= 1000:
            raise WireError(f"{w}.wheels: {len(wheels)} sub-steps, expected 1..1000")
        accel = as_array(get(d, "accel", w), f"{w}.accel", 1, (2,))
        return cls(
            agent=as_str(get(d, "agent", w), f"{w}.agent"),
            step=as_int(get(d, "step", w), f"{w}.step", 0),
            plan_step=as_int(get(d, "plan_step", w), f"{w}.plan_step", 0),
            accel=(float(accel[0]), float(accel[1])),
            wheels=tuple((float(r), float(l)) for r, l in wheels),
            tube=as_float(get(d, "tube", w), f"{w}.tube"),
            replan_s=as_optional_float(get(d, "replan_s", w), f"{w}.replan_s"),
            step_s=as_optional_float(get(d, "step_s", w), f"{w}.step_s"),
            late=as_bool(get(d, "late", w), f"{w}.late"),
            status=as_str(get(d, "status", w), f"{w}.status"),
            robustness=None if get(d, "robustness", w) is None else as_extended(d["robustness"], f"{w}.robustness"),
            **_plan_ahead(d, w),
        )


#: plan-ahead steps one control may carry, and the widest state or input
MAX_AHEAD_STEPS, MAX_AHEAD_WIDTH = 1000, 16


def _plan_ahead(d: Mapping[str, Any], w: str) -> dict[str, tuple[tuple[float, ...], ...]]:
    """``ahead_states`` (n, nx) and ``ahead_inputs`` (n, nu): finite, as many rows each, bounded."""
    rows = {}
    for name in ("ahead_states", "ahead_inputs"):
        value = get(d, name, w)
        if isinstance(value, list) and len(value) > MAX_AHEAD_STEPS:
            raise WireError(f"{w}.{name}: {len(value)} steps, at most {MAX_AHEAD_STEPS}")
        arr = as_array(value, f"{w}.{name}", 2, (None, None))
        if arr.shape[1] > MAX_AHEAD_WIDTH:
            raise WireError(f"{w}.{name}: rows of {arr.shape[1]} numbers, at most {MAX_AHEAD_WIDTH}")
        rows[name] = tuple(tuple(float(x) for x in row) for row in arr)
    if len(rows["ahead_states"]) != len(rows["ahead_inputs"]):
        raise WireError(f"{w}: {len(rows['ahead_states'])} plan-ahead states but {len(rows['ahead_inputs'])} inputs")
    return rows


INJECT_KINDS = REGION_CHANGES


@dataclass(frozen=True)
class InjectCommand:
    """A live region change for the environment: move/add carry the new set, remove none."""

    kind: RegionChange
    region: str
    polytope: Any | None
    source: str = "inject"

    def __post_init__(self) -> None:
        if self.kind not in INJECT_KINDS:
            raise WireError(f"InjectCommand.kind: {self.kind!r} is not one of {', '.join(INJECT_KINDS)}")
        if (self.polytope is None) != (self.kind == "remove"):
            raise WireError(f"InjectCommand: {self.kind} {'takes no' if self.kind == 'remove' else 'needs a'} polytope")

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "region": self.region, "source": self.source,
                "polytope": None if self.polytope is None else polytope_out(self.polytope)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> InjectCommand:
        w = "InjectCommand"
        poly = get(d, "polytope", w)
        return cls(
            kind=cast(RegionChange, as_str(get(d, "kind", w), f"{w}.kind")),  # checked in __post_init__
            region=as_str(get(d, "region", w), f"{w}.region"),
            polytope=None if poly is None else as_polytope(poly, f"{w}.polytope"),
            source=as_str(get(d, "source", w), f"{w}.source"),
        )


@dataclass(frozen=True)
class HubStatus:
    """The hub's verdict after coordinating ``step``: group robustness on past + plans
    (None without a group spec or while unknown), the Type II assignment, hub
    rounds spent on the step, ``released`` when the group plan is satisfied, and a
    note ("planning", "satisfied", "infeasible: <why>", ...).  Agents execute step
    ``step`` once its status has arrived."""

    step: int
    robustness: float | None
    assignment: Mapping[str, str] = field(default_factory=dict)
    rounds: int = 0
    released: bool = True
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"step": self.step, "robustness": self.robustness, "assignment": dict(self.assignment),
                "rounds": self.rounds, "released": self.released, "note": self.note}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> HubStatus:
        w = "HubStatus"
        assignment = get(d, "assignment", w)
        if not isinstance(assignment, Mapping):
            raise WireError(f"{w}.assignment: expected a map")
        released = as_bool(get(d, "released", w), f"{w}.released")
        return cls(
            step=as_int(get(d, "step", w), f"{w}.step", 0),
            robustness=as_optional_float(get(d, "robustness", w), f"{w}.robustness"),
            assignment={as_str(k, f"{w}.assignment key"): as_str(v, f"{w}.assignment[{k}]")
                        for k, v in assignment.items()},
            rounds=as_int(get(d, "rounds", w), f"{w}.rounds", 0),
            released=released,
            note=as_str(get(d, "note", w), f"{w}.note"),
        )


#: the longest scenario text the env answers with (a generated 100-agent scenario is about 30 KB)
MAX_SCENARIO_CHARS = 1_000_000


@dataclass(frozen=True)
class ScenarioText:
    """The run's scenario as the environment loaded it: the TOML ``text``, the file it was read from
    (``source``, a name on the env's host) and the env's ``clock``.  The env answers ``env/scenario``
    queries with it, so that a process that has no copy of the file (``mtlplan record`` on another
    host) learns the regions, agents, specs and dynamics from the run itself; the receiver parses the
    text with the scenario loader (:func:`spec.scenario.parse_scenario`), which checks all of it."""

    source: str
    text: str
    clock: str

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise WireError(f"ScenarioText.clock: {self.clock!r} is not one of {', '.join(CLOCKS)}")
        if len(self.text) > MAX_SCENARIO_CHARS:
            raise WireError(f"ScenarioText.text: {len(self.text)} characters, at most {MAX_SCENARIO_CHARS}")
        if len(self.source) > 4096:
            raise WireError(f"ScenarioText.source: {len(self.source)} characters, at most 4096")

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "text": self.text, "clock": self.clock}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ScenarioText:
        w = "ScenarioText"
        return cls(source=as_str(get(d, "source", w), f"{w}.source"), text=as_str(get(d, "text", w), f"{w}.text"),
                   clock=as_str(get(d, "clock", w), f"{w}.clock"))  # sizes and the clock checked in __post_init__


#: every message type of the protocol, by its envelope type name (the class name)
MESSAGE_TYPES: dict[str, type[WireMessage]] = {
    cls.__name__: cls for cls in (RegionsUpdate, AgentState, Control, InjectCommand, HubStatus, ScenarioText,  # here
                                  HubCommand, PlanReport, InjectAnswer,  # spec.messages
                                  ProcessStats, HubEvent)  # spec.health
}


def message_types() -> dict[str, type[WireMessage]]:
    """The registry :data:`MESSAGE_TYPES` (envelope type name -> class)."""
    return MESSAGE_TYPES


# ---------------------------------------------------------------------------
# envelope


def _check_numbers(value: Any, where: str, depth: int = 0) -> None:
    """Reject NaN/inf floats and over-deep nesting anywhere in a body to be encoded (decoding checks
    each field as it converts it)."""
    if depth > MAX_DEPTH:
        raise WireError(f"{where}: nested deeper than {MAX_DEPTH}")
    if isinstance(value, float):
        if not math.isfinite(value):
            raise WireError(f"{where}: number {value} is not finite")
    elif isinstance(value, Mapping):
        for k, v in value.items():
            _check_numbers(v, f"{where}.{k}", depth + 1)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_numbers(v, f"{where}[{i}]", depth + 1)


def encode(message: WireMessage) -> bytes:
    """Message -> msgpack envelope bytes; raises WireError for an unregistered type or NaN/inf."""
    name = type(message).__name__
    if message_types().get(name) is not type(message):
        raise WireError(f"cannot encode {name}: not a registered message type")
    body = message.to_dict()
    _check_numbers(body, name)
    data = msgpack.packb({"v": PROTOCOL_VERSION, "type": name, "body": body}, use_bin_type=True)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError(f"{name}: encoded size {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    return data


def decode(data: bytes, expected: type[M] | tuple[type, ...] | None = None, limits: Limits = DEFAULT_LIMITS,
           screen: Callable[[type, dict[str, Any]], None] | None = None) -> M:
    """Envelope bytes -> message (of ``expected`` type(s) if given); any defect -> WireError.

    ``limits`` are checked before any per-number work: the size first, the rest while unpacking.
    ``screen(cls, body)`` sees the unpacked body before it is converted (cheap checks of counts,
    names and steps that spare the conversion of a payload that cannot fit); the conversion then
    checks every field, each number's finiteness included (no separate walk over the numbers).
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"payload is {type(data).__name__}, not bytes")
    size = min(limits.max_bytes, MAX_PAYLOAD_BYTES)
    if len(data) > size:
        what = "" if expected is None or isinstance(expected, tuple) else f" for a {expected.__name__}"
        raise WireError(f"payload of {len(data)} bytes exceeds the {size}-byte cap{what}")
    items = min(limits.max_items, MAX_ITEMS)
    try:
        envelope = msgpack.unpackb(
            bytes(data), raw=False, strict_map_key=True, use_list=True,
            max_str_len=min(limits.max_string, size), max_bin_len=size,
            max_array_len=items, max_map_len=items, max_ext_len=0,
        )
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated exception types
        raise WireError(f"payload is not valid msgpack ({type(exc).__name__}: {exc})"[:300]) from None
    if not isinstance(envelope, dict) or set(envelope) != {"v", "type", "body"}:
        raise WireError("payload is not an mtlplan envelope {v, type, body}")
    version = envelope["v"]
    if version != PROTOCOL_VERSION or isinstance(version, bool):
        raise WireError(f"protocol version {version!r}, this is version {PROTOCOL_VERSION}")
    name = envelope["type"]
    cls = message_types().get(name) if isinstance(name, str) else None
    if cls is None:
        raise WireError(f"unknown message type {name!r}")
    if expected is not None:
        allowed = expected if isinstance(expected, tuple) else (expected,)
        if cls not in allowed:
            raise WireError(f"got a {name}, expected {' or '.join(c.__name__ for c in allowed)}")
    body = envelope["body"]
    if not isinstance(body, dict):
        raise WireError(f"{name}: body is not a map")
    try:
        if screen is not None:
            screen(cls, body)
        return cls.from_dict(body)
    except WireError:
        raise
    except Exception as exc:  # noqa: BLE001 - a from_dict that tripped over malformed data
        raise WireError(f"{name}: malformed body ({type(exc).__name__}: {exc})"[:300]) from None
