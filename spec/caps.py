"""How large each message of one run can honestly be: per-type caps derived from the scenario.

:func:`spec.wire.decode` refuses a payload over its :class:`spec.wire.Limits`
before it unpacks anything (the raw size) and while unpacking (msgpack's own
container and string limits, in C), so a hostile payload costs microseconds,
never per-number Python work.  The caps follow from the scenario
(``H`` steps, ``n`` agents, state/input/output sizes ``nx, nu, ny``):

- regions: at most the scenario's regions, those its events add, and
  :data:`MAX_LIVE_REGIONS` added live; each at most :func:`face_cap` faces;
- a ``RegionsUpdate``: that many regions, each a polytope of that many faces;
- a ``PlanReport``: ``H+1`` states, outputs and ``H`` inputs, at most one
  constraint label per step and agent plus a few group leaves
  (:func:`constraint_cap`), an explanation;
- a ``HubCommand``: that many constraints (each a polytope of at most
  :func:`face_cap` faces), one regions update, an executed past of ``H+1``
  states;
- a ``Control``: at most :data:`MAX_WHEEL_SUBSTEPS` wheel pairs and a plan-ahead of ``H`` steps; an
  ``AgentState`` as many sub-step path points and contacts; the small
  messages (statuses, stats, events, inject answers) a few KiB.

Each byte cap adds generous slack over the msgpack size of the largest honest
message (a float costs 9 bytes).
"""
from __future__ import annotations

from weakref import WeakKeyDictionary

from spec.scenario import Scenario
from spec.wire import Limits

#: regions an env accepts beyond those the scenario names (``mtlplan inject add``)
MAX_LIVE_REGIONS = 32
#: faces of a region added live; scenario regions may have more (then their count is the cap)
MAX_LIVE_FACES = 64
MAX_WHEEL_SUBSTEPS = 1000
FLOAT_BYTES = 9
NAME_BYTES = 66  # a 64-character name and its header
LABEL_BYTES = 256  # a constraint's label ("keep 0.3 m from agent 2 at 3.5 s (collision)")
TEXT_BYTES = 16 * 1024  # an explanation, a note, a cause
SMALL_BYTES = 4096

# per scenario (a frozen object, hashed by identity), computed on first use
_LIMITS: WeakKeyDictionary[Scenario, dict[str, Limits]] = WeakKeyDictionary()
_REGION_CAP: WeakKeyDictionary[Scenario, int] = WeakKeyDictionary()
_FACE_CAP: WeakKeyDictionary[Scenario, int] = WeakKeyDictionary()


def region_cap(scenario: Scenario) -> int:
    """The most regions a run can hold at once: the scenario's, its events' additions, the live ones."""
    cap = _REGION_CAP.get(scenario)
    if cap is None:
        named = set(scenario.regions) | {e.region for e in scenario.events if e.kind == "add"}
        cap = _REGION_CAP[scenario] = len(named) + MAX_LIVE_REGIONS
    return cap


def face_cap(scenario: Scenario) -> int:
    """The most faces one region may have: a live one's, or the scenario's largest."""
    cap = _FACE_CAP.get(scenario)
    if cap is None:
        polys = [*scenario.regions.values(), *(e.polytope for e in scenario.events if e.polytope is not None)]
        cap = _FACE_CAP[scenario] = max([MAX_LIVE_FACES, *(p.A.shape[0] for p in polys)])
    return cap


def constraint_cap(scenario: Scenario) -> int:
    """More hub constraints than one per step and agent plus a few group leaves is no hub's doing."""
    return (scenario.horizon + 1) * (len(scenario.agents) + 8)


def _polytope_bytes(faces: int, dim: int = 2) -> int:
    return faces * ((dim + 1) * FLOAT_BYTES + 2) + 32


def limits_for(name: str, scenario: Scenario) -> Limits:
    """The :class:`Limits` of message type ``name`` (a class name) in a run of ``scenario`` (computed once
    per scenario: every received payload asks)."""
    known = _LIMITS.setdefault(scenario, {})
    if name not in known:
        known[name] = _limits(name, scenario)
    return known[name]


def _limits(name: str, scenario: Scenario) -> Limits:
    d = scenario.dynamics
    h = scenario.horizon
    nx, nu, ny = d.A.shape[0], d.B.shape[1], d.C.shape[0]
    regions, faces, constraints = region_cap(scenario), face_cap(scenario), constraint_cap(scenario)
    region_map = regions * (NAME_BYTES + _polytope_bytes(faces, ny))
    trajectory = (h + 1) * (nx + ny + nu) * FLOAT_BYTES + 6 * (h + 1)
    n = len(scenario.agents)
    caps = {  # name: (bytes, largest container)
        "RegionsUpdate": (region_map + TEXT_BYTES, max(regions, faces)),
        # the pose, the regions touched, the sub-step path and the contacts (each at most MAX_WHEEL_SUBSTEPS)
        "AgentState": (SMALL_BYTES + regions * NAME_BYTES + MAX_WHEEL_SUBSTEPS * (2 * FLOAT_BYTES + 2)
                       + MAX_WHEEL_SUBSTEPS * (3 * FLOAT_BYTES + 2 * NAME_BYTES + 1),
                       max(regions, 3, MAX_WHEEL_SUBSTEPS)),
        # the wheel pairs and the plan-ahead: a nominal state and input per remaining step
        "Control": (SMALL_BYTES + MAX_WHEEL_SUBSTEPS * (2 * FLOAT_BYTES + 1) + h * ((nx + nu) * FLOAT_BYTES + 2),
                    max(MAX_WHEEL_SUBSTEPS, h)),
        "InjectCommand": (SMALL_BYTES + _polytope_bytes(faces, ny), faces),
        "HubStatus": (TEXT_BYTES + regions * 2 * NAME_BYTES, regions),
        "PlanReport": (trajectory + (h + 1) * FLOAT_BYTES + constraints * LABEL_BYTES + 2 * TEXT_BYTES,
                       max(constraints, h + 1)),
        # per constraint: its polytope, per-point offsets of a segment constraint (<= 3 x faces), label, tag
        "HubCommand": (constraints * (_polytope_bytes(faces, ny) + 3 * faces * FLOAT_BYTES + LABEL_BYTES + NAME_BYTES)
                       + region_map
                       + (h + 1) * nx * FLOAT_BYTES + TEXT_BYTES, max(constraints, regions, faces, h + 1)),
        "ProcessStats": (SMALL_BYTES, 64),
        "HubEvent": (TEXT_BYTES + n * NAME_BYTES, max(n, 8)),
        "InjectAnswer": (SMALL_BYTES, 8),
    }
    size, items = caps.get(name, (SMALL_BYTES, 64))
    return Limits(max_bytes=size, max_items=items, max_string=min(size, TEXT_BYTES))
