"""Scenario files: one TOML file holds a whole planning problem.

Loading validates everything and raises :class:`ScenarioError` naming the file,
the dotted key (``agents[1].start``, ``regions.goal.box.x``) and the problem.
Times in the file are seconds; the loaded :class:`Scenario` holds steps of
``dt`` where the planner needs them (``horizon`` = H, trajectories have H+1
samples ``y_0..y_H``; ``Event.step``).
"""
from __future__ import annotations

import difflib
import math
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NoReturn, overload

import numpy as np

import spec
from spec.dynamics import Dynamics, flat_unicycle
from spec.errors import MtlplanError, ScenarioError
from spec.geometry import Polytope
from spec.kinds import REGION_CHANGES, RegionChange
from spec.mtl import Formula, Prop, compile_spec, parse
from spec.templates import describe_group

EVENT_KINDS = REGION_CHANGES
DYNAMICS_MODELS = ("flat_unicycle", "linear")


@dataclass(frozen=True)
class Robot:
    """The physical robot the environment simulates: body ``radius``, wheel half-distance ``axle`` (m)."""

    radius: float = 0.1
    axle: float = 0.05


@dataclass(frozen=True, eq=False)
class AgentConfig:
    """One agent: id, start state, own spec (text and discretized PNF) and L1 cost weights per input."""

    id: str
    start: np.ndarray
    spec_text: str | None
    formula: Formula | None
    cost_weights: np.ndarray


@dataclass(frozen=True, eq=False)
class Event:
    """A scripted change of the environment at ``time`` seconds = ``step`` steps.

    ``polytope`` is the region's new set for ``move`` and ``add``, None for ``remove``.
    """

    time: float
    step: int
    kind: RegionChange
    region: str
    polytope: Polytope | None


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated planning problem; ``horizon`` is H in steps of ``dt``."""

    name: str
    source: str
    dt: float
    horizon: int
    rho: float
    safety_radius: float
    workspace: Polytope
    regions: dict[str, Polytope]
    dynamics: Dynamics
    robot: Robot
    agents: tuple[AgentConfig, ...]
    group_spec: str | None
    group_formula: Formula | None
    events: tuple[Event, ...]
    #: regions that are physical obstacles (``solid = true``: static bodies in the environment)
    solid: frozenset[str] = frozenset()
    #: plan with constraints at the samples only (``sampled = true``), not over the motion between them
    sampled: bool = False

    @property
    def horizon_s(self) -> float:
        """The horizon in seconds, ``H * dt``."""
        return self.horizon * self.dt

    @property
    def agent_ids(self) -> tuple[str, ...]:
        return tuple(agent.id for agent in self.agents)


def apply_event(regions: Mapping[str, Polytope], event: Event) -> dict[str, Polytope]:
    """The region map after ``event`` (a new dict; ``regions`` is left alone)."""
    updated = dict(regions)
    if event.kind == "remove":
        del updated[event.region]
    else:
        assert event.polytope is not None
        updated[event.region] = event.polytope
    return updated


def default_scenario_path() -> Path:
    """The built-in scenario used when none is given: ``scenarios/default.toml`` in the repo."""
    return Path(spec.__file__).resolve().parents[1] / "scenarios" / "default.toml"


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(source, "", "no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(source, "", f"cannot read the file ({err})") from None
    return parse_scenario(text, source)


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML ``text``; ``source`` names it in messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(source, "", f"not valid TOML: {err}") from None
    return _Loader(source).scenario(data)


_TOP_KEYS = (
    "name", "dt", "horizon", "rho", "safety_radius", "workspace", "regions", "dynamics", "robot",
    "agents", "group", "events", "sampled",
)
_SHAPE_KEYS = ("box", "polygon")
_BOX_KEYS = ("x", "y")
_MODEL_KEYS = {
    "flat_unicycle": ("model", "a_max", "v_max"),
    "linear": ("model", "A", "B", "C", "u_min", "u_max", "x_min", "x_max"),
}
_AGENT_KEYS = ("id", "start", "spec", "cost")
_GROUP_KEYS = ("spec",)
_EVENT_KEYS = {
    "move": ("time", "kind", "region", "to", "by"),
    "add": ("time", "kind", "region", "box", "polygon"),
    "remove": ("time", "kind", "region"),
}
_MISSING = object()


def _kind_of(value: Any) -> str:
    """TOML's name for the type of a parsed value, for messages."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


def _steps(seconds: float, dt: float) -> int | None:
    """``seconds / dt`` if it is a whole number (to 1e-9 relative), else None."""
    steps = seconds / dt
    whole = round(steps)
    return int(whole) if abs(steps - whole) <= 1e-9 * max(1.0, abs(steps)) else None


def _key(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


class _Loader:
    """Validating reader of the parsed TOML; every failure names ``source`` and a dotted key."""

    def __init__(self, source: str) -> None:
        self.source = source
        #: compiled formulas by (text, names, dt): a generated team repeats one spec text N times, and every
        #: process of a run parses the whole scenario (0.6 s of its start-up at 100 agents without this)
        self._compiled: dict[tuple[Any, ...], Formula] = {}

    def fail(self, key: str, problem: str) -> NoReturn:
        raise ScenarioError(self.source, key, problem)

    # ---- generic readers -------------------------------------------------------------
    def keys(self, table: Mapping[str, Any], allowed: Sequence[str], path: str) -> None:
        """Reject keys not in ``allowed``, suggesting the closest one."""
        for key in table:
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.5)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                self.fail(_key(path, key), f"unknown key{hint} (allowed here: {', '.join(allowed)})")

    def get(self, table: Mapping[str, Any], key: str, path: str, required: bool) -> Any:
        value = table.get(key, _MISSING)
        if value is _MISSING and required:
            self.fail(_key(path, key), "missing (required)")
        return value

    # A required value comes back or the reader fails; only an optional one can be None (the overloads say so).
    @overload
    def table(self, table: Mapping[str, Any], key: str, path: str, required: Literal[True] = True) -> dict: ...
    @overload
    def table(self, table: Mapping[str, Any], key: str, path: str, required: bool) -> dict | None: ...
    def table(self, table: Mapping[str, Any], key: str, path: str, required: bool = True) -> dict | None:
        value = self.get(table, key, path, required)
        if value is _MISSING:
            return None
        if not isinstance(value, dict):
            self.fail(_key(path, key), f"must be a table, got {_kind_of(value)}")
        return value

    @overload
    def array(self, table: Mapping[str, Any], key: str, path: str, required: Literal[True] = True) -> list: ...
    @overload
    def array(self, table: Mapping[str, Any], key: str, path: str, required: bool) -> list | None: ...
    def array(self, table: Mapping[str, Any], key: str, path: str, required: bool = True) -> list | None:
        value = self.get(table, key, path, required)
        if value is _MISSING:
            return None
        if not isinstance(value, list):
            hint = f"; write one [[{key}]] table per entry" if isinstance(value, dict) else ""
            self.fail(_key(path, key), f"must be an array, got {_kind_of(value)}{hint}")
        return value

    @overload
    def string(self, table: Mapping[str, Any], key: str, path: str, required: Literal[True] = True) -> str: ...
    @overload
    def string(self, table: Mapping[str, Any], key: str, path: str, required: bool) -> str | None: ...
    def string(self, table: Mapping[str, Any], key: str, path: str, required: bool = True) -> str | None:
        value = self.get(table, key, path, required)
        if value is _MISSING:
            return None
        if not isinstance(value, str):
            self.fail(_key(path, key), f"must be a string, got {_kind_of(value)}")
        return value

    @overload
    def number(self, table: Mapping[str, Any], key: str, path: str, required: Literal[True] = True,
               positive: bool = False, nonnegative: bool = False) -> float: ...
    @overload
    def number(self, table: Mapping[str, Any], key: str, path: str, required: bool,
               positive: bool = False, nonnegative: bool = False) -> float | None: ...
    def number(
        self, table: Mapping[str, Any], key: str, path: str, required: bool = True,
        positive: bool = False, nonnegative: bool = False,
    ) -> float | None:
        value = self.get(table, key, path, required)
        if value is _MISSING:
            return None
        where = _key(path, key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(where, f"must be a number, got {_kind_of(value)}")
        if not math.isfinite(value):
            self.fail(where, f"must be finite, got {value}")
        if positive and value <= 0:
            self.fail(where, f"must be positive, got {value:g}")
        if nonnegative and value < 0:
            self.fail(where, f"must not be negative, got {value:g}")
        return float(value)

    def vector(self, value: Any, where: str, length: int | None = None, allow_inf: bool = False) -> np.ndarray:
        if not isinstance(value, list):
            self.fail(where, f"must be an array of numbers, got {_kind_of(value)}")
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                self.fail(f"{where}[{i}]", f"must be a number, got {_kind_of(item)}")
            if math.isnan(item) or (math.isinf(item) and not allow_inf):
                self.fail(f"{where}[{i}]", f"must be finite, got {item}")
        if length is not None and len(value) != length:
            self.fail(where, f"must have {length} entries, got {len(value)}")
        return np.array(value, dtype=float)

    def matrix(self, value: Any, where: str) -> np.ndarray:
        if not isinstance(value, list) or not value:
            self.fail(where, f"must be a non-empty array of rows, got {_kind_of(value)}")
        rows = [self.vector(row, f"{where}[{i}]") for i, row in enumerate(value)]
        if len({len(row) for row in rows}) != 1:
            self.fail(where, f"rows must all have the same length, got {[len(row) for row in rows]}")
        return np.array(rows, dtype=float)

    def interval(self, value: Any, where: str) -> tuple[float, float]:
        lo, hi = self.vector(value, where, length=2)
        if not lo < hi:
            self.fail(where, f"must be [lo, hi] with lo < hi, got [{lo:g}, {hi:g}]")
        return float(lo), float(hi)

    def box(self, value: Any, where: str) -> Polytope:
        """``{x = [lo, hi], y = [lo, hi]}`` -> the axis-aligned box."""
        if not isinstance(value, dict):
            self.fail(where, f"must be a table {{x = [lo, hi], y = [lo, hi]}}, got {_kind_of(value)}")
        self.keys(value, _BOX_KEYS, where)
        bounds = [self.interval(self.get(value, axis, where, True), _key(where, axis)) for axis in _BOX_KEYS]
        return self.geometry(where, lambda: Polytope.box([b[0] for b in bounds], [b[1] for b in bounds]))

    def polygon(self, value: Any, where: str) -> Polytope:
        """``[[x, y], ...]`` -> the convex polygon with those vertices."""
        if not isinstance(value, list):
            self.fail(where, f"must be an array of [x, y] vertices, got {_kind_of(value)}")
        vertices = [self.vector(v, f"{where}[{i}]", length=2) for i, v in enumerate(value)]
        if len(vertices) < 3:
            self.fail(where, f"a polygon needs at least 3 vertices, got {len(vertices)}")
        return self.geometry(where, lambda: Polytope.polygon(np.array(vertices)))

    def shape(self, table: Mapping[str, Any], path: str) -> Polytope:
        """Exactly one of ``box`` / ``polygon`` in ``table``."""
        present = [key for key in _SHAPE_KEYS if key in table]
        if len(present) != 1:
            found = " and ".join(present) if present else "neither"
            self.fail(path, f"needs exactly one of 'box' or 'polygon', found {found}")
        key = present[0]
        reader = self.box if key == "box" else self.polygon
        return reader(table[key], _key(path, key))

    def geometry(self, where: str, build: Callable[[], Polytope]) -> Polytope:
        try:
            return build()
        except MtlplanError as err:
            self.fail(where, str(err))

    def formula(self, text: str, where: str, regions: Sequence[str], agents: Sequence[str] | None,
                dt: float) -> Formula:
        """Compile ``text``; syntax and name errors keep the caret and column, prefixed by the key."""
        memo = (text, tuple(regions), None if agents is None else tuple(agents), dt)
        if memo in self._compiled:
            return self._compiled[memo]
        try:
            formula = self._compiled[memo] = compile_spec(text, dt, regions, agents, source=where)
        except MtlplanError as err:
            message = str(err)
            if message.startswith(where):
                message = message[len(where):].lstrip(": ")
            message = re.sub(r"^(\d+):(\d+): ", r"line \1, column \2: ", message)
            self.fail(where, message)
        return formula

    # ---- the scenario ------------------------------------------------------------------
    def scenario(self, data: dict[str, Any]) -> Scenario:
        self.keys(data, _TOP_KEYS, "")
        name = self.string(data, "name", "", required=False)
        if name is None:
            name = Path(self.source).stem
        dt = self.number(data, "dt", "", positive=True)
        horizon_s = self.number(data, "horizon", "", positive=True)
        horizon = _steps(horizon_s, dt)
        if horizon is None:
            self.fail("horizon", f"{horizon_s:g} s is not a multiple of dt = {dt:g} s")
        rho = self.number(data, "rho", "", nonnegative=True)
        safety_radius = self.number(data, "safety_radius", "", nonnegative=True)
        workspace = self.box(self.table(data, "workspace", ""), "workspace")
        regions, solid = self.regions(data)
        dynamics = self.dynamics(data, dt)
        robot = self.robot(data)
        events = self.events(data, dt, horizon, regions)
        names = sorted(set(regions) | {e.region for e in events if e.kind == "add"})
        agents = self.agents(data, dynamics, workspace, safety_radius, names, dt)
        group_spec, group_formula = self.group(data, names, [a.id for a in agents], dt)
        self.solid_starts(solid, regions, agents, dynamics, robot)
        sampled = self.get(data, "sampled", "", required=False)
        if sampled is _MISSING:
            sampled = False
        elif not isinstance(sampled, bool):
            self.fail("sampled", f"must be true or false, got {_kind_of(sampled)}")
        return Scenario(
            name=name, source=self.source, dt=dt, horizon=horizon, rho=rho, safety_radius=safety_radius,
            workspace=workspace, regions=regions, dynamics=dynamics, robot=robot, agents=agents,
            group_spec=group_spec, group_formula=group_formula, events=events, solid=solid, sampled=sampled,
        )

    def region_name(self, name: str, where: str) -> None:
        """A region name must be usable as a proposition in a formula."""
        try:
            tree = parse(name)
        except MtlplanError:
            tree = None
        if not (isinstance(tree, Prop) and tree.name == name and tree.agent is None):
            self.fail(where, f"{name!r} cannot be a region name: use letters, digits and '_', "
                             "not starting with a digit, and not a keyword (G, F, U, true, ...)")

    def regions(self, data: Mapping[str, Any]) -> tuple[dict[str, Polytope], frozenset[str]]:
        """The regions and the names of the solid ones (``solid = true``)."""
        table = self.table(data, "regions", "", required=False) or {}
        regions: dict[str, Polytope] = {}
        solid: set[str] = set()
        for name, body in table.items():
            where = _key("regions", name)
            self.region_name(name, where)
            if not isinstance(body, dict):
                self.fail(where, f"must be a table with 'box' or 'polygon', got {_kind_of(body)}")
            self.keys(body, (*_SHAPE_KEYS, "solid"), where)
            regions[name] = self.shape({k: v for k, v in body.items() if k != "solid"}, where)
            flag = body.get("solid", False)
            if not isinstance(flag, bool):
                self.fail(_key(where, "solid"), f"must be true or false, got {_kind_of(flag)}")
            if flag:
                solid.add(name)
        return regions, frozenset(solid)

    def solid_starts(self, solid: frozenset[str], regions: Mapping[str, Polytope],
                     agents: Sequence[AgentConfig], dynamics: Dynamics, robot: Robot) -> None:
        """No robot body may start inside or touching a solid region (the physics would throw it out)."""
        for name in sorted(solid):
            for index, agent in enumerate(agents):
                position = dynamics.C @ agent.start
                gap = -float(regions[name].signed_distance(position))
                if gap < robot.radius:
                    self.fail(_key(_key("regions", name), "solid"),
                              f"robot {agent.id!r} (agents[{index}]) starts {'inside' if gap < 0 else 'touching'} "
                              f"this solid region (its body of radius {robot.radius:g} m is {gap:.3g} m from it)")

    def dynamics(self, data: Mapping[str, Any], dt: float) -> Dynamics:
        table = self.table(data, "dynamics", "")
        model = self.string(table, "model", "dynamics", required=False) or "flat_unicycle"
        if model not in DYNAMICS_MODELS:
            close = difflib.get_close_matches(model, DYNAMICS_MODELS, n=1, cutoff=0.0)
            self.fail("dynamics.model", f"unknown model {model!r}; did you mean {close[0]!r}? "
                                        f"(known: {', '.join(DYNAMICS_MODELS)})")
        self.keys(table, _MODEL_KEYS[model], "dynamics")
        if model == "flat_unicycle":
            a_max = self.number(table, "a_max", "dynamics", positive=True)
            v_max = self.number(table, "v_max", "dynamics", positive=True)
            return flat_unicycle(dt, a_max, v_max)
        A, B, C = (self.matrix(self.get(table, k, "dynamics", True), f"dynamics.{k}") for k in "ABC")
        nx, nu = A.shape[0], B.shape[1]
        if C.shape[0] != 2:
            self.fail("dynamics.C", f"must have 2 rows (outputs x, y: regions and workspace are planar), "
                                    f"got {C.shape[0]}")
        bounds = {}
        for key, size, fill in (("u_min", nu, None), ("u_max", nu, None), ("x_min", nx, -np.inf),
                                ("x_max", nx, np.inf)):
            value = self.get(table, key, "dynamics", fill is None)
            bounds[key] = (np.full(size, fill) if value is _MISSING
                           else self.vector(value, f"dynamics.{key}", length=size, allow_inf=True))
        try:
            return Dynamics(A=A, B=B, C=C, dt=dt, **bounds)
        except MtlplanError as err:
            self.fail("dynamics", str(err))

    def robot(self, data: Mapping[str, Any]) -> Robot:
        table = self.table(data, "robot", "", required=False)
        if table is None:
            return Robot()
        self.keys(table, ("radius", "axle"), "robot")
        radius = self.number(table, "radius", "robot", required=False, positive=True)
        axle = self.number(table, "axle", "robot", required=False, positive=True)
        default = Robot()
        return Robot(radius=default.radius if radius is None else radius,
                     axle=default.axle if axle is None else axle)

    def events(self, data: Mapping[str, Any], dt: float, horizon: int,
               regions: Mapping[str, Polytope]) -> tuple[Event, ...]:
        items = self.array(data, "events", "", required=False) or []
        parsed: list[tuple[int, Event, dict, str]] = []
        for index, item in enumerate(items):
            where = _key("events", index)
            if not isinstance(item, dict):
                self.fail(where, f"must be a table, got {_kind_of(item)}")
            kind = self.string(item, "kind", where)
            if kind not in EVENT_KINDS:
                self.fail(_key(where, "kind"), f"must be one of {', '.join(EVENT_KINDS)}, got {kind!r}")
            self.keys(item, _EVENT_KEYS[kind], where)
            time = self.number(item, "time", where, nonnegative=True)
            step = _steps(time, dt)
            if step is None:
                self.fail(_key(where, "time"), f"{time:g} s is not a multiple of dt = {dt:g} s")
            if step > horizon:
                self.fail(_key(where, "time"), f"{time:g} s is after the horizon ({horizon * dt:g} s)")
            region = self.string(item, "region", where)
            self.region_name(region, _key(where, "region"))
            parsed.append((step, Event(time, step, kind, region, None), item, where))
        parsed.sort(key=lambda entry: entry[0])  # stable: same-time events keep file order
        current = dict(regions)
        events = []
        for _, event, item, where in parsed:
            event = self.event_set(event, item, where, current)
            current = apply_event(current, event)
            events.append(event)
        return tuple(events)

    def event_set(self, event: Event, item: Mapping[str, Any], where: str,
                  current: Mapping[str, Polytope]) -> Event:
        """Check the event against the regions existing at its time and compute its new set."""
        exists = event.region in current
        at = f"at {event.time:g} s"
        if event.kind == "add":
            if exists:
                self.fail(_key(where, "region"), f"region {event.region!r} already exists {at}; use kind = 'move'")
            return Event(event.time, event.step, event.kind, event.region, self.shape(item, where))
        if not exists:
            known = ", ".join(sorted(current)) or "-"
            close = difflib.get_close_matches(event.region, list(current), n=1, cutoff=0.0)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            self.fail(_key(where, "region"),
                      f"no region {event.region!r} exists {at}{hint} (existing then: {known})")
        if event.kind == "remove":
            return event
        present = [key for key in ("to", "by") if key in item]
        if len(present) != 1:
            self.fail(where, "a move needs exactly one of 'to' (new centre [x, y]) or 'by' (offset [dx, dy])")
        target = self.vector(item[present[0]], _key(where, present[0]), length=2)
        polytope = current[event.region]
        offset = target - np.asarray(polytope.center) if present[0] == "to" else target
        return Event(event.time, event.step, event.kind, event.region, polytope.translate(offset))

    def agents(self, data: Mapping[str, Any], dynamics: Dynamics, workspace: Polytope, safety_radius: float,
               regions: Sequence[str], dt: float) -> tuple[AgentConfig, ...]:
        items = self.array(data, "agents", "")
        if not items:
            self.fail("agents", "needs at least one [[agents]] entry")
        agents: list[AgentConfig] = []
        first_index: dict[str, int] = {}
        for index, item in enumerate(items):
            where = _key("agents", index)
            if not isinstance(item, dict):
                self.fail(where, f"must be a table, got {_kind_of(item)}")
            self.keys(item, _AGENT_KEYS, where)
            agent_id = self.agent_id(self.get(item, "id", where, True), _key(where, "id"))
            if agent_id in first_index:
                self.fail(_key(where, "id"), f"duplicate agent id {agent_id!r} (also agents[{first_index[agent_id]}])")
            first_index[agent_id] = index
            start = self.vector(self.get(item, "start", where, True), _key(where, "start"), length=dynamics.nx)
            self.start_state(start, dynamics, workspace, _key(where, "start"))
            spec_text = self.string(item, "spec", where, required=False)
            formula = (None if spec_text is None
                       else self.formula(spec_text, _key(where, "spec"), regions, None, dt))
            cost = self.get(item, "cost", where, False)
            weights = (np.ones(dynamics.nu) if cost is _MISSING
                       else self.vector(cost, _key(where, "cost"), length=dynamics.nu))
            if np.any(weights < 0):
                self.fail(_key(where, "cost"), "weights must not be negative")
            agents.append(AgentConfig(agent_id, start, spec_text, formula, weights))
        self.start_separation(agents, dynamics, safety_radius)
        return tuple(agents)

    def agent_id(self, value: Any, where: str) -> str:
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            self.fail(where, f"must be a string or a whole number, got {_kind_of(value)}")
        agent_id = str(value)
        try:
            tree = parse(f"p@{agent_id}")
        except MtlplanError:
            tree = None
        if not (isinstance(tree, Prop) and tree.agent == agent_id):
            self.fail(where, f"{agent_id!r} cannot be an agent id: use a whole number or a name "
                             "(letters, digits, '_'), so that 'p@id' can name it in a group spec")
        return agent_id

    def start_state(self, start: np.ndarray, dynamics: Dynamics, workspace: Polytope, where: str) -> None:
        low, high = start < dynamics.x_min, start > dynamics.x_max
        for i in np.flatnonzero(low | high):
            bound = dynamics.x_min[i] if low[i] else dynamics.x_max[i]
            side = "below x_min" if low[i] else "above x_max"
            self.fail(f"{where}[{i}]", f"{start[i]:g} is {side} = {bound:g} of the dynamics")
        position = dynamics.C @ start
        if not workspace.contains(position):
            self.fail(where, f"position ({position[0]:g}, {position[1]:g}) is outside the workspace")

    def start_separation(self, agents: Sequence[AgentConfig], dynamics: Dynamics, safety_radius: float) -> None:
        """Agents must not start closer than the safety radius (a collision at step 0)."""
        if len(agents) < 2:
            return
        positions = np.array([dynamics.C @ a.start for a in agents])
        gaps = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=2)
        gaps[np.diag_indices(len(agents))] = np.inf
        i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
        if gaps[i, j] < safety_radius:
            first, second = sorted((int(i), int(j)))
            self.fail(f"agents[{second}].start", f"starts {gaps[i, j]:g} m from agents[{first}] "
                                                 f"({agents[first].id!r}), closer than safety_radius = "
                                                 f"{safety_radius:g} m")

    def group(self, data: Mapping[str, Any], regions: Sequence[str], agent_ids: Sequence[str],
              dt: float) -> tuple[str | None, Formula | None]:
        table = self.table(data, "group", "", required=False)
        if table is None:
            return None, None
        self.keys(table, _GROUP_KEYS, "group")
        text = self.string(table, "spec", "group")
        formula = self.formula(text, "group.spec", regions, agent_ids, dt)
        try:
            describe_group(formula)
        except MtlplanError as err:
            self.fail("group.spec", str(err))
        return text, formula
