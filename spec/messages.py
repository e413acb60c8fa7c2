"""The hub <-> agent exchange as plain, immutable data.

Every message is a frozen dataclass with ``to_dict()`` -> plain msgpack-able
data (maps with str keys, lists, floats, ints, str, None) and
``from_dict(data)``, which checks every field's type, shape and finiteness and
raises :class:`spec.errors.WireError` naming the message and the field. The
codec and envelope are :mod:`spec.wire`'s (which rejects NaN/inf anywhere, so
infinite robustness travels as the strings ``"inf"`` / ``"-inf"``).

The in-process group run and the distributed runtime pass exactly these
messages; only the transport differs.

- hub -> agent: one :class:`HubCommand` per agent and round, carrying ordered
  actions (:class:`DropConstraints`, :class:`AddConstraints`,
  :class:`UpdateRegions`, :class:`Replan`). A command ending in ``Replan`` is
  answered by exactly one :class:`PlanReport` with the same ``round``.
- agent -> hub: :class:`PlanReport`.
- env -> a tool: :class:`InjectAnswer`, the reply to an ``InjectCommand`` query on ``env/inject``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Union

import numpy as np

from spec.errors import WireError
from spec.geometry import Polytope
from spec.wire import array_out, as_array, as_bool, as_int, as_polytope, as_regions, as_str, get, polytope_out

__all__ = [
    "HubConstraint", "AddConstraints", "DropConstraints", "UpdateRegions", "Replan", "HubCommand", "PlanReport",
    "InjectAnswer",
]

PLAN_STATUSES = ("feasible", "infeasible", "timeout")
CONSTRAINT_KINDS = ("reach", "avoid")
#: most constraints, steps or labels one message may carry
MAX_ENTRIES = 100_000


def _choice(value: Any, where: str, allowed: tuple[str, ...]) -> str:
    text = as_str(value, where)
    if text not in allowed:
        raise WireError(f"{where}: expected one of {', '.join(allowed)}, got {text[:60]!r}")
    return text


def _name(value: Any, where: str) -> str:
    text = as_str(value, where)
    if not text:
        raise WireError(f"{where}: must not be empty")
    return text


def _list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, (list, tuple)):
        raise WireError(f"{where}: expected a list, got {type(value).__name__}")
    if len(value) > MAX_ENTRIES:
        raise WireError(f"{where}: {len(value)} entries exceed the limit of {MAX_ENTRIES}")
    return list(value)


def _extended(value: Any, where: str) -> float:
    """A number that may be infinite: finite floats as is, infinities as the strings ``"inf"``/``"-inf"``."""
    if value in ("inf", "-inf"):
        return float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise WireError(f"{where}: expected a number or 'inf'/'-inf', got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise WireError(f"{where}: a non-finite number must be written 'inf' or '-inf', got {number}")
    return number


def _extended_out(value: float) -> float | str:
    return float(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")


def _frozen(value: Any, where: str, shape: tuple[int | None, ...]) -> np.ndarray:
    array = as_array(value, where, len(shape), shape).copy()
    array.setflags(write=False)
    return array


# --------------------------------------------------------------------------- hub -> agent

@dataclass(frozen=True, eq=False)
class HubConstraint:
    """One extra constraint the hub asks an agent to enforce (shape fixed by the contract).

    ``reach``: ``y_step`` inside ``polytope``; ``avoid``: outside. The polytope is
    in the agent's own output space, without margin: the planner shrinks (reach)
    or bloats (avoid) it by rho. ``tag`` groups constraints for dropping by prefix;
    ``label`` is the human text explanations quote.

    ``segment``: over the whole motion of step ``step`` (to ``step + 1``), i.e. at
    every control point of the agent's curve (DESIGN.md §7); ``shifts`` (points,
    faces), if given, is added to the polytope's offsets at each control point
    (a set that moves with another robot's control points: separation).
    """

    kind: str
    step: int
    polytope: Polytope
    tag: str
    label: str
    segment: bool = False
    shifts: np.ndarray | None = None

    def __post_init__(self) -> None:
        _choice(self.kind, "HubConstraint.kind", CONSTRAINT_KINDS)
        as_int(self.step, "HubConstraint.step", 0)
        _name(self.tag, "HubConstraint.tag")
        as_str(self.label, "HubConstraint.label")
        if not isinstance(self.polytope, Polytope):
            raise WireError(f"HubConstraint.polytope: expected a Polytope, got {type(self.polytope).__name__}")
        if not isinstance(self.segment, (bool, np.bool_)):
            raise WireError(f"HubConstraint.segment: expected true or false, got {type(self.segment).__name__}")
        if self.shifts is not None:
            if not self.segment:
                raise WireError("HubConstraint.shifts: only a segment constraint has per-point shifts")
            shifts = _frozen(self.shifts, "HubConstraint.shifts", (None, len(self.polytope.b)))
            if not 2 <= len(shifts) <= 3:
                raise WireError(f"HubConstraint.shifts: expected 2 or 3 control points, got {len(shifts)}")
            object.__setattr__(self, "shifts", shifts)

    def to_dict(self) -> dict[str, Any]:
        out = {"kind": self.kind, "step": self.step, "polytope": polytope_out(self.polytope),
               "tag": self.tag, "label": self.label, "segment": bool(self.segment)}
        if self.shifts is not None:
            out["shifts"] = array_out(self.shifts)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "HubConstraint") -> HubConstraint:
        segment = d.get("segment", False) if isinstance(d, Mapping) else False
        if not isinstance(segment, bool):
            raise WireError(f"{where}.segment: expected true or false, got {type(segment).__name__}")
        shifts = d.get("shifts") if isinstance(d, Mapping) else None
        kind = _choice(get(d, "kind", where), f"{where}.kind", CONSTRAINT_KINDS)
        step = as_int(get(d, "step", where), f"{where}.step", 0)
        tag = _name(get(d, "tag", where), f"{where}.tag")
        label = as_str(get(d, "label", where), f"{where}.label")
        shifted = None if shifts is None else as_array(shifts, f"{where}.shifts", 2)
        return cls(kind=kind, step=step, polytope=as_polytope(get(d, "polytope", where), f"{where}.polytope"),  # an LP: last
                   tag=tag, label=label, segment=segment, shifts=shifted)


@dataclass(frozen=True)
class AddConstraints:
    """Enforce these constraints from now on (until dropped by tag)."""

    constraints: tuple[HubConstraint, ...]

    TYPE: ClassVar[str] = "add_constraints"

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.TYPE, "constraints": [c.to_dict() for c in self.constraints]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "AddConstraints") -> AddConstraints:
        items = _list(get(d, "constraints", where), f"{where}.constraints")
        return cls(tuple(HubConstraint.from_dict(c, f"{where}.constraints[{i}]") for i, c in enumerate(items)))


@dataclass(frozen=True)
class DropConstraints:
    """Forget every hub constraint whose tag starts with ``tag_prefix``."""

    tag_prefix: str

    TYPE: ClassVar[str] = "drop_constraints"

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.TYPE, "tag_prefix": self.tag_prefix}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "DropConstraints") -> DropConstraints:
        return cls(_name(get(d, "tag_prefix", where), f"{where}.tag_prefix"))


@dataclass(frozen=True, eq=False)
class UpdateRegions:
    """The current propositions: every region, original sets (no margin)."""

    regions: Mapping[str, Polytope]

    TYPE: ClassVar[str] = "update_regions"

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.TYPE, "regions": {n: polytope_out(p) for n, p in self.regions.items()}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "UpdateRegions") -> UpdateRegions:
        return cls(as_regions(get(d, "regions", where), f"{where}.regions"))


@dataclass(frozen=True, eq=False)
class Replan:
    """Re-plan from ``from_step``; answered by a :class:`PlanReport`.

    ``from_step = 0`` plans the whole horizon from the start state. Otherwise the
    past ``x_0 .. x_{from_step}`` is frozen: ``executed_states`` (from_step+1, nx)
    when the sender knows them, else the agent uses what it executed itself.
    ``deadline_s`` bounds the planning time (None: no bound).
    """

    from_step: int = 0
    executed_states: np.ndarray | None = None
    deadline_s: float | None = None

    TYPE: ClassVar[str] = "replan"

    def __post_init__(self) -> None:
        as_int(self.from_step, "Replan.from_step", 0)
        if self.executed_states is not None:
            states = _frozen(self.executed_states, "Replan.executed_states", (self.from_step + 1, None))
            object.__setattr__(self, "executed_states", states)
        if self.deadline_s is not None:
            _positive(self.deadline_s, "Replan.deadline_s")

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": self.TYPE,
            "from_step": self.from_step,
            "executed_states": None if self.executed_states is None else array_out(self.executed_states),
            "deadline_s": self.deadline_s,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "Replan") -> Replan:
        from_step = as_int(get(d, "from_step", where), f"{where}.from_step", 0)
        states = get(d, "executed_states", where)
        deadline = get(d, "deadline_s", where)
        return cls(
            from_step=from_step,
            executed_states=None if states is None else _frozen(states, f"{where}.executed_states", (from_step + 1, None)),
            deadline_s=None if deadline is None else _positive(deadline, f"{where}.deadline_s"),
        )


def _positive(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise WireError(f"{where}: expected a positive finite number, got {value!r:.40}")
    return float(value)


Action = Union[DropConstraints, AddConstraints, UpdateRegions, Replan]
_ACTIONS: dict[str, type] = {a.TYPE: a for a in (DropConstraints, AddConstraints, UpdateRegions, Replan)}


@dataclass(frozen=True)
class HubCommand:
    """Everything the hub asks of one agent in one round, applied in order.

    At most one :class:`Replan`, and only as the last action; the report answering
    it carries the same ``round``.
    """

    run: str
    agent: str
    round: int
    actions: tuple[Action, ...]

    def __post_init__(self) -> None:
        _name(self.run, "HubCommand.run")
        _name(self.agent, "HubCommand.agent")
        as_int(self.round, "HubCommand.round", 0)
        if not isinstance(self.actions, tuple):
            raise WireError(f"HubCommand.actions: expected a tuple, got {type(self.actions).__name__}")
        for i, action in enumerate(self.actions):
            if not isinstance(action, tuple(_ACTIONS.values())):
                raise WireError(f"HubCommand.actions[{i}]: not an action: {type(action).__name__}")
            if isinstance(action, Replan) and i != len(self.actions) - 1:
                raise WireError(f"HubCommand.actions[{i}]: Replan must be the last action")

    @property
    def replan(self) -> Replan | None:
        """The re-plan request, if this command asks for a report."""
        last = self.actions[-1] if self.actions else None
        return last if isinstance(last, Replan) else None

    def to_dict(self) -> dict[str, Any]:
        return {"run": self.run, "agent": self.agent, "round": self.round,
                "actions": [a.to_dict() for a in self.actions]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "HubCommand") -> HubCommand:
        run = _name(get(d, "run", where), f"{where}.run")  # the cheap fields first, the actions last
        agent = _name(get(d, "agent", where), f"{where}.agent")
        round_id = as_int(get(d, "round", where), f"{where}.round", 0)
        items = _list(get(d, "actions", where), f"{where}.actions")
        kinds = [_choice(get(item, "type", f"{where}.actions[{i}]"), f"{where}.actions[{i}].type", tuple(_ACTIONS))
                 for i, item in enumerate(items)]
        actions = tuple(_ACTIONS[kind].from_dict(item, f"{where}.actions[{i}]")
                        for i, (kind, item) in enumerate(zip(kinds, items)))
        return cls(run=run, agent=agent, round=round_id, actions=actions)


# --------------------------------------------------------------------------- agent -> hub

@dataclass(frozen=True, eq=False)
class PlanReport:
    """An agent's answer to a :class:`Replan`: its whole trajectory ``0..H`` and how it got there.

    ``outputs`` (H+1, ny), ``states`` (H+1, nx), ``inputs`` (H, nu).
    ``robustness`` is the local spec's (``+inf`` without one; never NaN);
    ``constrained_steps`` feed the hub's valuation ``R(k)``; ``constraints``
    are the labels of the constraints the plan enforces.
    """

    run: str
    agent: str
    round: int
    from_step: int
    status: str
    outputs: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    robustness: float
    cost: float
    constrained_steps: tuple[int, ...]
    explanation: str | None = None
    iterations: int = 0
    binaries: int = 0
    solve_s: float = 0.0
    constraints: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        w = "PlanReport"
        _name(self.run, f"{w}.run")
        _name(self.agent, f"{w}.agent")
        for name in ("round", "from_step", "iterations", "binaries"):
            as_int(getattr(self, name), f"{w}.{name}", 0)
        _choice(self.status, f"{w}.status", PLAN_STATUSES)
        outputs = _frozen(self.outputs, f"{w}.outputs", (None, None))
        states = _frozen(self.states, f"{w}.states", (len(outputs), None))
        inputs = _frozen(self.inputs, f"{w}.inputs", (len(outputs) - 1, None))
        if len(outputs) <= self.from_step:
            raise WireError(f"{w}.outputs: {len(outputs)} samples do not reach from_step {self.from_step}")
        for name, value in (("outputs", outputs), ("states", states), ("inputs", inputs)):
            object.__setattr__(self, name, value)
        value = self.robustness
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or math.isnan(value):
            raise WireError(f"{w}.robustness: expected a number (infinite allowed, not NaN), got {value!r:.40}")
        object.__setattr__(self, "robustness", float(value))
        for name in ("cost", "solve_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not math.isfinite(value):
                raise WireError(f"{w}.{name}: expected a finite number, got {value!r:.40}")
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, "constrained_steps",
                           tuple(as_int(int(s) if isinstance(s, np.integer) else s, f"{w}.constrained_steps", 0)
                                 for s in self.constrained_steps))
        object.__setattr__(self, "constraints", tuple(as_str(c, f"{w}.constraints") for c in self.constraints))
        if self.explanation is not None:
            as_str(self.explanation, f"{w}.explanation")

    @property
    def feasible(self) -> bool:
        return self.status == "feasible"

    def to_dict(self) -> dict[str, Any]:
        return {
            "run": self.run, "agent": self.agent, "round": self.round, "from_step": self.from_step,
            "status": self.status,
            "outputs": array_out(self.outputs), "states": array_out(self.states), "inputs": array_out(self.inputs),
            "robustness": _extended_out(self.robustness), "cost": self.cost,
            "constrained_steps": list(self.constrained_steps), "explanation": self.explanation,
            "iterations": self.iterations, "binaries": self.binaries, "solve_s": self.solve_s,
            "constraints": list(self.constraints),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "PlanReport") -> PlanReport:
        def number(key: str) -> Any:
            value = get(d, key, where)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise WireError(f"{where}.{key}: expected a number, got {type(value).__name__}")
            if not math.isfinite(value):
                raise WireError(f"{where}.{key}: number {value} is not finite")
            return value

        explanation = get(d, "explanation", where)
        scalars = dict(  # the cheap fields first, the trajectories last
            run=_name(get(d, "run", where), f"{where}.run"),
            agent=_name(get(d, "agent", where), f"{where}.agent"),
            round=as_int(get(d, "round", where), f"{where}.round", 0),
            from_step=as_int(get(d, "from_step", where), f"{where}.from_step", 0),
            status=_choice(get(d, "status", where), f"{where}.status", PLAN_STATUSES),
            robustness=_extended(get(d, "robustness", where), f"{where}.robustness"),
            cost=number("cost"),
            explanation=None if explanation is None else as_str(explanation, f"{where}.explanation"),
            iterations=as_int(get(d, "iterations", where), f"{where}.iterations", 0),
            binaries=as_int(get(d, "binaries", where), f"{where}.binaries", 0),
            solve_s=number("solve_s"),
        )
        constrained_steps = tuple(as_int(s, f"{where}.constrained_steps[{i}]", 0)
                                  for i, s in enumerate(_list(get(d, "constrained_steps", where),
                                                              f"{where}.constrained_steps")))
        constraints = tuple(as_str(c, f"{where}.constraints[{i}]")
                            for i, c in enumerate(_list(get(d, "constraints", where), f"{where}.constraints")))
        return cls(
            **scalars,
            outputs=_frozen(get(d, "outputs", where), f"{where}.outputs", (None, None)),
            states=_frozen(get(d, "states", where), f"{where}.states", (None, None)),
            inputs=_frozen(get(d, "inputs", where), f"{where}.inputs", (None, None)),
            constrained_steps=constrained_steps,
            constraints=constraints,
        )


#: longest reason an InjectAnswer may carry
MAX_REASON_CHARS = 1000


@dataclass(frozen=True)
class InjectAnswer:
    """The environment's verdict on one injected region change (reply on ``env/inject``).

    ``applied``: the change is in the world from the regions ``revision`` on
    (0 when it was rejected); ``reason`` says why not, or what was done.
    """

    applied: bool
    reason: str
    revision: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"applied": self.applied, "reason": self.reason, "revision": self.revision}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> InjectAnswer:
        w = "InjectAnswer"
        applied = as_bool(get(d, "applied", w), f"{w}.applied")
        reason = as_str(get(d, "reason", w), f"{w}.reason")
        if len(reason) > MAX_REASON_CHARS:
            raise WireError(f"{w}.reason: {len(reason)} characters, at most {MAX_REASON_CHARS}")
        return cls(applied, reason, as_int(get(d, "revision", w), f"{w}.revision", 0))
