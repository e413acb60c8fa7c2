"""What the page is told: a snapshot of the run so far, then deltas (plain JSON-ready dicts).

Both the live feed and a replay fill the same shape::

    {"meta": {"mode": "live" | "replay", "run", "dt", "horizon", "workspace": [x0, x1, y0, y1],
              "radius", "safety_radius", "agents": [ids], "specs": {id: spec}, "group_spec"},
     "frames":  [[step, agent, x, y, theta, (path)], ...],  # executed poses (+ sub-step path into the step)
     "dense":   {agent: {"per_step": n, "points": [[x, y], ...]}},   # finer executed motion (replay)
     "regions": [{"step", "revision", "cause", "regions": {name: [[x, y], ...]}}],   # vertices, CCW
     "plans":   {agent: {"from_step", "outputs": [[x, y], ...] from from_step on, "status", "robustness"}},
     "agents":  {agent: {"status", "robustness", "replan_ms", "step_ms", "late", "step"}},
     "hub":     [{"step", "robustness", "assignment", "note"}],
     "latency": [[step, agent, replan_ms], ...],
     "events":  [{"step", "kind", ...}],
     "ended":   bool}

Robustness that is infinite (no spec) is sent as ``null``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from deploy.client import RunEvent
from spec.errors import GeometryError, MtlplanError
from spec.geometry import Polytope
from spec.messages import PlanReport
from spec.scenario import Scenario
from spec.wire import AgentState, Control, HubStatus, RegionsUpdate

LISTS = ("frames", "regions", "hub", "latency", "events")
MAPS = ("plans", "agents")


def finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(float(value)) else float(value)


def empty() -> dict[str, Any]:
    return {**{k: [] for k in LISTS}, **{k: {} for k in MAPS}}


def polygon_vertices(poly: Polytope) -> list[list[float]]:
    return [[round(float(x), 4), round(float(y), 4)] for x, y in poly.vertices()]


def bounds(poly: Polytope) -> list[float]:
    v = poly.vertices()
    return [float(v[:, 0].min()), float(v[:, 0].max()), float(v[:, 1].min()), float(v[:, 1].max())]


def meta_of(scenario: Scenario, run: str, mode: str) -> dict[str, Any]:
    return {"mode": mode, "run": run, "name": scenario.name, "dt": scenario.dt, "horizon": scenario.horizon,
            "workspace": bounds(scenario.workspace), "radius": scenario.robot.radius,
            "safety_radius": scenario.safety_radius, "agents": list(scenario.agent_ids),
            "specs": {a.id: a.spec_text for a in scenario.agents}, "group_spec": scenario.group_spec}


def frame_of(state: AgentState) -> list[Any]:
    """``[step, agent, x, y, theta]``, plus the sub-step path of the step that ended here when the env sends one."""
    x, y, theta = state.pose
    frame: list[Any] = [state.step, state.agent, round(x, 4), round(y, 4), round(theta, 4)]
    path = getattr(state, "path", ())
    if path:
        frame.append([[round(px, 4), round(py, 4)] for px, py in path])
    return frame


def regions_entry(update: RegionsUpdate) -> dict[str, Any]:
    return {"step": update.step, "revision": update.revision, "cause": update.cause,
            "regions": {name: polygon_vertices(p) for name, p in update.regions.items()}}


def plan_entry(report: PlanReport) -> dict[str, Any]:
    """The plan from its ``from_step`` on (``outputs[0]`` is the position planned for ``from_step``)."""
    return {"from_step": report.from_step, "outputs": np.round(report.outputs[report.from_step:, :2], 4).tolist(),
            "status": report.status, "robustness": finite(report.robustness)}


def agent_entry(control: Control) -> dict[str, Any]:
    def ms(seconds: float | None) -> float | None:
        return None if seconds is None else round(1000 * seconds, 1)

    return {"step": control.step, "status": control.status, "robustness": finite(control.robustness),
            "replan_ms": ms(control.replan_s), "step_ms": ms(control.step_s), "late": control.late}


def hub_entry(status: HubStatus) -> dict[str, Any]:
    return {"step": status.step, "robustness": finite(status.robustness), "assignment": dict(status.assignment),
            "note": status.note}


def event_entry(event: RunEvent) -> dict[str, Any]:
    return {"step": event.step, "kind": event.kind, **event.detail}


# ---------------------------------------------------------------------------
# replay


def replay_snapshot(record: Mapping[str, Any], source: str = "record.json") -> dict[str, Any]:
    """The page's snapshot of a finished run's record (tolerant of parts a record may lack or add).

    Poses come from the executed ``outputs``; the heading is the direction of travel (kept while
    standing).  ``agents[id].dense = {"per_step", "outputs"}``, when present, gives smooth motion.
    """
    try:
        dt = float(record["dt"])
        agents: Mapping[str, Any] = record["agents"]
        history = record.get("regions_history") or [{"step": 0, "regions": record["regions"]}]
        workspace = bounds(Polytope.from_dict(record["workspace"]))
    except (KeyError, TypeError, ValueError, GeometryError) as err:
        raise MtlplanError(f"{source}: not an mtlplan run record ({type(err).__name__}: {err})") from None
    steps = (record.get("runtime") or {}).get("steps")
    horizon = int(steps or max(len(a.get("outputs") or []) for a in agents.values()) - 1)
    out = empty()
    out["meta"] = {"mode": "replay", "run": (record.get("runtime") or {}).get("run", ""),
                   "name": record.get("name", ""), "dt": dt, "horizon": horizon, "workspace": workspace,
                   "radius": float(record.get("robot_radius", 0.1)), "safety_radius": record.get("safety_radius"),
                   "agents": list(agents), "specs": {a: d.get("spec") for a, d in agents.items()},
                   "group_spec": (record.get("group") or {}).get("spec")}
    out["dense"] = {}
    final_assignment = (record.get("group") or {}).get("assignment") or {}
    for agent, data in agents.items():
        points = np.asarray(data.get("outputs") or [], float).reshape(-1, 2)
        heading = 0.0
        for k, (x, y) in enumerate(points):
            if k + 1 < len(points):
                dx, dy = points[k + 1] - points[k]
                if math.hypot(dx, dy) > 1e-6:
                    heading = math.atan2(dy, dx)
            out["frames"].append([k, agent, round(float(x), 4), round(float(y), 4), round(heading, 4)])
        dense = data.get("dense")
        if isinstance(dense, Mapping) and dense.get("outputs") and int(dense.get("per_step") or 0) > 0 \
                and None not in dense["outputs"]:  # a gap (no path for some step): the samples alone
            out["dense"][agent] = {"per_step": int(dense["per_step"]),
                                   "points": np.round(np.asarray(dense["outputs"], float)[:, :2], 4).tolist()}
        if data.get("planned_outputs"):
            planned = np.round(np.asarray(data["planned_outputs"], float)[:, :2], 4).tolist()
            out["plans"][agent] = {"from_step": 0, "outputs": planned,
                                   "status": data.get("status"), "robustness": data.get("robustness")}
        out["agents"][agent] = {"step": horizon, "status": data.get("status"), "robustness": data.get("robustness"),
                                "satisfied": data.get("satisfied"), "replan_ms": None, "step_ms": None, "late": False}
        for k, seconds in enumerate((record.get("latencies") or {}).get(agent) or []):
            if seconds is not None:
                out["latency"].append([k, agent, round(1000 * float(seconds), 1)])
    revision = 0
    for entry in history:
        try:
            regions = {n: polygon_vertices(Polytope.from_dict(p)) for n, p in entry["regions"].items()}
        except (KeyError, TypeError, ValueError, GeometryError):
            continue  # a malformed entry: show the others
        out["regions"].append({"step": int(entry.get("step", 0)), "revision": revision, "cause": "",
                               "regions": regions})
        revision += 1
    causes = [e for e in record.get("events") or [] if isinstance(e, Mapping) and e.get("kind") == "regions_changed"]
    for entry in out["regions"][1:]:
        match = next((e for e in causes if e.get("step") == entry["step"]), None)
        entry["cause"] = match.get("cause", "") if match else ""
    assignment_at = _assignments(record.get("events") or [], final_assignment)
    for h in record.get("hub") or []:
        if isinstance(h, Mapping) and isinstance(h.get("step"), int):
            out["hub"].append({"step": h["step"], "robustness": h.get("robustness"), "note": h.get("note", ""),
                               "assignment": assignment_at(h["step"])})
    out["events"] = [dict(e) for e in record.get("events") or [] if isinstance(e, Mapping) and "step" in e]
    have_contacts = any(e.get("kind") == "contact" for e in out["events"])
    for contact in [] if have_contacts else record.get("contacts") or []:
        if isinstance(contact, Mapping) and "step" in contact:
            out["events"].append({"kind": "contact", **contact})
    out["events"].sort(key=lambda e: e.get("step") if isinstance(e.get("step"), (int, float)) else 0)
    out["ended"] = True
    return out


def _assignments(events: list[Any], final: Mapping[str, str]) -> Any:
    """step -> the Type II assignment in force then, rebuilt from the record's ``reassigned`` events."""
    changes = sorted((e["step"], e.get("assignment") or {}, e.get("previous") or {}) for e in events
                     if isinstance(e, Mapping) and e.get("kind") == "reassigned" and isinstance(e.get("step"), int))
    initial = dict(changes[0][2]) if changes else dict(final)

    def at(step: int) -> dict[str, str]:
        current = initial
        for when, new, _previous in changes:
            if when <= step:
                current = dict(new)
        return current

    return at
