"""The closed vocabularies of the protocol, the scenario format and the planner, as types.

Each is a ``Literal`` of the exact strings that travel on the wire or stand in
a file (so nothing changes there), with the tuple of its values for checks and
messages (``", ".join(PLAN_STATUSES)``).
"""
from __future__ import annotations

from typing import Literal, get_args

#: how a plan came out (``PlanReport.status``, ``PlanResult.status``)
PlanStatus = Literal["feasible", "infeasible", "timeout"]
#: a hub constraint: be inside (reach) or outside (avoid) the polytope
ConstraintKind = Literal["reach", "avoid"]
#: a change of a region: a scenario event or a live inject
RegionChange = Literal["move", "add", "remove"]
#: the hub's membership decisions (``HubEvent.kind``)
HubEventKind = Literal["team_changed", "task_unsatisfiable", "task_restored", "resumed"]
#: the lazy search's mode and the planner's encoding
PlannerMode = Literal["fast", "exact"]
Encoding = Literal["lazy", "full"]
#: how a run's steps are paced
Clock = Literal["lockstep", "realtime"]

PLAN_STATUSES: tuple[PlanStatus, ...] = get_args(PlanStatus)
CONSTRAINT_KINDS: tuple[ConstraintKind, ...] = get_args(ConstraintKind)
REGION_CHANGES: tuple[RegionChange, ...] = get_args(RegionChange)
HUB_EVENT_KINDS: tuple[HubEventKind, ...] = get_args(HubEventKind)
MODES: tuple[PlannerMode, ...] = get_args(PlannerMode)
ENCODINGS: tuple[Encoding, ...] = get_args(Encoding)
CLOCKS: tuple[Clock, ...] = get_args(Clock)
