"""The run record (JSON): what a plan or a run produced, as plain lists of numbers.

Base format (the planner issue)::

    {"name", "scenario", "dt", "rho", "safety_radius", "workspace": {"A", "b"},
     "regions": {name: {"A", "b"}},                      # the original sets, not shrunk
     "dynamics": {"A", "B", "C", "u_min", "u_max"},
     "agents": {id: {"spec", "outputs", "states", "inputs", "cost", "robustness",
                     "status", "iterations", "binaries", "solve_s", "explanation"}}}

Other parts add keys to this dict ("group", "regions_history", "events",
"processes", ...): :class:`Recorder` collects a run from the network and
builds its record.  While the run goes on it keeps in memory what the progress
lines and the events need (one state, input and latency per agent and step, the
hub's statuses, each agent's latest plan) and streams the bulky rest, the
sub-step paths and the tracked nominal states, to its :class:`deploy.journal.Journal`
(``journal.jsonl`` in the run folder), from which :meth:`Recorder.build` reads
them back at the end. Non-finite numbers (robustness without a spec, an
infeasible plan) are written as ``null``: JSON has no infinity.
"""
from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from deploy.executed import aligned, dense_path, tracking_entry
from deploy.guarantee import scenario_tube
from deploy.injecting import live_changes
from deploy.journal import Journal
from deploy.verdict import judge
from env.world import SUBSTEPS
from spec.admission import admit_token, admitted
from spec.dynamics import Dynamics
from spec.errors import WireError
from spec.geometry import Polytope
from spec.health import PEAK_RSS_COUNTER, HubEvent, ProcessStats, log_drop
from spec.keys import Keys
from spec.messages import PlanReport
from spec.scenario import Scenario
from spec.semantics import critical_over_time
from spec.transport import Transport
from spec.tube import design_tube, dynamics_tube, planned_separation
from spec.wire import AgentState, Control, HubStatus, RegionsUpdate

log = logging.getLogger("mtlplan.launcher")
#: the positions after each physics sub-step of one step (``AgentState.path``)
SubSteps = tuple[tuple[float, float], ...]


class PlanLike(Protocol):
    """What an agent entry reads: an ``agent.PlanResult`` or a ``spec.messages.PlanReport`` (read only)."""

    @property
    def status(self) -> str: ...

    @property
    def states(self) -> np.ndarray: ...

    @property
    def inputs(self) -> np.ndarray: ...

    @property
    def outputs(self) -> np.ndarray: ...

    @property
    def cost(self) -> float: ...

    @property
    def robustness(self) -> float: ...

    @property
    def iterations(self) -> int: ...

    @property
    def binaries(self) -> int: ...

    @property
    def solve_s(self) -> float: ...

    @property
    def explanation(self) -> str | None: ...


def json_number(value: float | None) -> float | None:
    """A finite float, or None for nothing / +-inf / NaN."""
    if value is None or not math.isfinite(float(value)):
        return None
    return float(value)


def regions_out(regions: Mapping[str, Polytope]) -> dict[str, dict[str, list]]:
    return {name: poly.to_dict() for name, poly in regions.items()}


def dynamics_out(dynamics: Dynamics) -> dict[str, list]:
    return {"A": dynamics.A.tolist(), "B": dynamics.B.tolist(), "C": dynamics.C.tolist(),
            "u_min": dynamics.u_min.tolist(), "u_max": dynamics.u_max.tolist()}


def agent_entry(spec_text: str | None, plan: PlanLike) -> dict[str, Any]:
    """One agent's plan as plain data."""
    return {
        "spec": spec_text,
        "outputs": np.asarray(plan.outputs, float).tolist(),
        "states": np.asarray(plan.states, float).tolist(),
        "inputs": np.asarray(plan.inputs, float).tolist(),
        "cost": json_number(plan.cost),
        "robustness": json_number(plan.robustness),
        "status": plan.status,
        "iterations": int(plan.iterations),
        "binaries": int(plan.binaries),
        "solve_s": float(plan.solve_s),
        "explanation": plan.explanation,
    }


def plan_record(scenario: Scenario, plans: Mapping[str, PlanLike],
                regions: Mapping[str, Polytope] | None = None) -> dict[str, Any]:
    """The base record of ``plans`` (agent id -> plan) on ``scenario`` (its regions unless given)."""
    specs = {a.id: a.spec_text for a in scenario.agents}
    return {
        "name": scenario.name,
        "scenario": scenario.source,
        "dt": scenario.dt,
        "rho": scenario.rho,
        "safety_radius": scenario.safety_radius,
        "planned_separation": planned_separation(scenario.safety_radius, dynamics_tube(scenario.dynamics)),
        "sampled": bool(scenario.sampled),
        "workspace": scenario.workspace.to_dict(),
        "regions": regions_out(scenario.regions if regions is None else regions),
        "dynamics": dynamics_out(scenario.dynamics),
        "agents": {agent: agent_entry(specs.get(agent), plan) for agent, plan in plans.items()},
    }


#: a token lost this shortly before the process's final counts arrive was a normal end, not a loss (unless
#: the process came back in between); generous, as a loaded machine (48 agents ending at once on 2 cores)
#: delivers the final counts seconds behind the token's loss
FAREWELL_S = 30.0


@dataclass(frozen=True)
class Executed:
    """What a robot actually did, in the shape the record's agent entries read (``record.PlanLike``);
    ``status`` etc. are those of the agent's last plan, ``robustness`` the local spec's on the executed
    outputs with the regions in force at each step."""

    status: str
    states: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray
    cost: float
    robustness: float
    iterations: int
    binaries: int
    solve_s: float
    explanation: str | None


@dataclass
class AgentLog:
    """What the recorder keeps per agent."""

    states: dict[int, np.ndarray] = field(default_factory=dict)
    inputs: dict[int, np.ndarray] = field(default_factory=dict)
    latencies: dict[int, float] = field(default_factory=dict)
    step_latencies: dict[int, float] = field(default_factory=dict)
    tube: dict[int, float] = field(default_factory=dict)
    plan: PlanReport | None = None
    #: from step s: the states of the latest feasible plan from s, while a control may still track it
    feasible_from: dict[int, np.ndarray] = field(default_factory=dict)
    in_fallback: bool = False
    replans: int = 0
    feasible: bool | None = None
    status_by_step: dict[int, str] = field(default_factory=dict)
    #: what drove the robot over step k when it was not its control in time (the env's word): plan, coast, brake
    not_by_control: dict[int, str] = field(default_factory=dict)


class Recorder:
    """Collects the run from the network (callbacks only take a lock and append); the sub-step paths and
    nominal states go to ``journal`` (a JSON-lines file; None: a temporary one)."""

    def __init__(self, keys: Keys, scenario: Scenario, journal: Path | None = None) -> None:
        self.keys = keys
        self.scenario = scenario
        self.journal = Journal(journal)
        self.lock = threading.Lock()
        self.agents: dict[str, AgentLog] = {a: AgentLog() for a in scenario.agent_ids}
        self.regions_history: list[tuple[int, dict[str, Polytope]]] = []
        self.hub: dict[int, HubStatus] = {}
        self.events: list[dict[str, Any]] = []
        self.malformed = 0
        self.stats: dict[tuple[str, str, int], ProcessStats] = {}  # by (role, id, pid): the latest counts
        self.finished: set[tuple[str, str | None]] = set()  # (role, id) that sent final counts: leaving, not lost
        self._losses: list[tuple[float, tuple[str, str | None], dict[str, Any]]] = []  # (when, who, event)
        self.step_done_at: dict[int, float] = {}
        self.progress: queue.Queue[int] = queue.Queue()
        self._assignment: dict[str, str] = {}
        d = scenario.dynamics
        self.tube = design_tube(d.A, d.B, d.C)
        self.bound = scenario_tube(scenario)
        self.contacts: dict[tuple, dict[str, Any]] = {}  # (time, agent, kind, other) -> contact entry
        self.ended = False  # the state of step H arrived: processes leaving now is the normal end

    def attach(self, transport: Transport) -> None:
        transport.subscribe(self.keys.everything, self._on_sample)
        transport.subscribe_liveliness(self.keys.all_alive(), self._on_alive, history=True)

    def _event(self, step: int, kind: str, **details: Any) -> None:
        self.events.append({"step": step, "kind": kind, **details})

    def note(self, step: int, kind: str, **details: Any) -> None:
        """Add an event seen by the launcher itself (a child that died)."""
        with self.lock:
            self._event(step, kind, **details)

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            parsed = self.keys.parse(key)
            admit_token(parsed, self.scenario)
        except WireError as err:
            with self.lock:
                self.malformed += 1
            log.warning("recorder dropped liveliness %s: %s", key, err)
            return
        step = self.latest_step()
        if parsed.role not in ("agent", "hub", "env") or not 0 <= step < self.scenario.horizon or self.ended:
            return  # processes come before the first state and go after the last: not news
        kinds = {"agent": ("agent_joined", "agent_lost"), "hub": ("hub_back", "hub_lost"),
                 "env": ("env_back", "env_lost")}[parsed.role]
        with self.lock:
            if alive:
                self.finished.discard((parsed.role, parsed.ident))
                self._losses = [loss for loss in self._losses if loss[1] != (parsed.role, parsed.ident)]  # it was lost
            elif (parsed.role, parsed.ident) in self.finished:
                return  # it said goodbye (final counts) first: a normal end
            who = {"agent": parsed.ident, "agents": [parsed.ident]} if parsed.role == "agent" else {}
            self._event(step, kinds[0] if alive else kinds[1], **who)
            if not alive:  # its final counts may still be on their way: then it was a normal end
                self._losses.append((time.monotonic(), (parsed.role, parsed.ident), self.events[-1]))

    def _on_sample(self, key: str, payload: bytes) -> None:
        handlers: dict[str, tuple[type, Callable[[Any], None]]] = {
            "state": (AgentState, self._state), "regions": (RegionsUpdate, self._regions),
            "control": (Control, self._control), "plan": (PlanReport, self._plan),
            "hub_status": (HubStatus, self._hub_status), "stats": (ProcessStats, self._stats),
            "hub_event": (HubEvent, self._hub_event)}
        try:
            parsed = self.keys.parse(key)
            if parsed.kind not in handlers:
                return  # commands to agents or the env: not part of the record
            cls, handle = handlers[parsed.kind]
            message: object = admitted(payload, cls, self.scenario, self.keys.run,  # cheap rejection first
                               None if parsed.kind == "stats" else parsed.ident)
            handle(message)
        except WireError as err:
            with self.lock:
                self.malformed += 1
            log_drop(log, "recorder dropped a message on %s: %s", key, err)

    def _state(self, state: AgentState) -> None:
        if state.agent not in self.agents:
            raise WireError(f"state of unknown agent {state.agent!r}")
        with self.lock:
            agent = self.agents[state.agent]
            agent.states[state.step] = state.flat
            if state.step > 0:
                self._driven(state.agent, agent, state.step - 1, state.driven, state.applied)
            if state.path:
                self.journal.append({"path": state.agent, "step": state.step, "points": [list(p) for p in state.path]})
            for when, kind, other, x, y in state.contacts:
                pair = tuple(sorted((state.agent, other))) if kind == "robot" else (state.agent, other)
                key = (round(when, 6), kind, *pair)
                if key not in self.contacts:
                    self.contacts[key] = {"time": when, "step": state.step - 1, "kind": kind,
                                          "agents": list(pair) if kind == "robot" else [state.agent],
                                          "other": pair[1] if kind == "robot" else other, "x": x, "y": y}
                    contact = self.contacts[key]
                    self._event(state.step - 1, "contact", time=when, contact=kind, agents=contact["agents"],
                                other=contact["other"], x=x, y=y)
            if state.step >= self.scenario.horizon:
                self.ended = True
            complete = all(state.step in log_.states for log_ in self.agents.values())
            if complete:
                self.step_done_at.setdefault(state.step, time.monotonic())
        if complete and state.step == self.scenario.horizon:
            self.progress.put(state.step)

    def _regions(self, update: RegionsUpdate) -> None:
        with self.lock:
            self.regions_history.append((update.step, dict(update.regions)))
            if update.revision > 0:
                self._event(update.step, "regions_changed", cause=update.cause, revision=update.revision,
                            regions=sorted(update.regions))
                for source, action, region in live_changes(update.cause):
                    self._event(update.step, "inject", source=source, action=action, region=region,
                                revision=update.revision)

    def _driven(self, agent_id: str, agent: AgentLog, step: int, driven: str,
                applied: tuple[float, float] | None) -> None:
        """The env's word on what drove the robot over ``step``: the input it applied is the record's (a
        control that came too late was not executed); a step without one (coasting, braking) has none."""
        if driven == "control":
            if applied is not None:
                agent.inputs.setdefault(step, np.array(applied))
            return
        if step in agent.not_by_control:
            return  # the same state again (the env asked again)
        agent.not_by_control[step] = driven
        if applied is not None:
            agent.inputs[step] = np.array(applied)
        else:
            agent.inputs.pop(step, None)
        self._event(step, {"plan": "plan_ahead", "coast": "coasted", "brake": "braked"}[driven], agent=agent_id,
                    detail={"plan": "its control was late: the env tracked the plan its last control carried",
                            "coast": "its control was late and no plan reached this step: the robot coasted",
                            "brake": "its agent is gone: the robot brakes"}[driven])

    def _control(self, control: Control) -> None:
        if control.agent not in self.agents:
            raise WireError(f"control of unknown agent {control.agent!r}")
        with self.lock:
            agent = self.agents[control.agent]
            if control.step not in agent.not_by_control:  # else it came after the env drove the step without it
                agent.inputs[control.step] = np.array(control.accel)
            agent.tube[control.step] = control.tube
            if control.replan_s is not None:
                agent.latencies[control.step] = control.replan_s
            if control.step_s is not None:
                agent.step_latencies[control.step] = control.step_s
            if control.late:
                self._event(control.step, "deadline_missed", agent=control.agent, plan_step=control.plan_step)
            tracked = agent.feasible_from.get(control.plan_step)  # the plan the control came from
            if tracked is not None and control.step + 1 < len(tracked):
                self.journal.append({"nominal": control.agent, "step": control.step,
                                     "states": tracked[control.step:control.step + 2].tolist()})
            for older in [s for s in agent.feasible_from if s < control.plan_step]:
                del agent.feasible_from[older]  # robots track released plans, never an older one than now
            fallback = control.status == "fallback"
            if fallback != agent.in_fallback:
                latest = agent.plan
                self._event(control.step, "fallback" if fallback else "fallback_over", agent=control.agent,
                            **({"plan_status": latest.status if latest else None,
                                "detail": "the latest plan is not executed (not feasible, or not released by the hub "
                                          "with the team's): the robot keeps to the plan the hub last released, "
                                          "else the last feasible one, or brakes to rest without one"}
                               if fallback else {}))
                agent.in_fallback = fallback

    def _plan(self, report: PlanReport) -> None:
        if report.agent not in self.agents:
            raise WireError(f"plan of unknown agent {report.agent!r}")
        with self.lock:
            agent = self.agents[report.agent]
            agent.plan = report
            if report.status == "feasible":
                agent.feasible_from[report.from_step] = np.asarray(report.states, float)
            agent.replans += 1
            agent.status_by_step[report.from_step] = report.status
            if agent.feasible is not None and agent.feasible != report.feasible:
                self._event(report.from_step, "feasible_again" if report.feasible else "not_feasible",
                            agent=report.agent, status=report.status, explanation=report.explanation)
            agent.feasible = report.feasible

    def _hub_status(self, status: HubStatus) -> None:
        with self.lock:
            self.hub[status.step] = status
            if status.assignment and status.assignment != self._assignment:
                if self._assignment:
                    new, old = status.assignment, self._assignment
                    moved = ({a for r, a in new.items() if old.get(r) != a}
                             | {a for r, a in old.items() if new.get(r) != a})
                    self._event(status.step, "reassigned", assignment=dict(new), previous=dict(old),
                                agents=sorted(moved))
                self._assignment = dict(status.assignment)
        self.progress.put(status.step)

    def _stats(self, stats: ProcessStats) -> None:
        with self.lock:
            reporter = (stats.role, stats.ident, stats.pid)
            known = self.stats.get(reporter)
            if known is None or stats.final or (not known.final and stats.dropped >= known.dropped):
                self.stats[reporter] = stats
            if stats.final:
                self.finished.add((stats.role, stats.ident))
                now = time.monotonic()
                for when, who, event in self._losses:
                    if who == (stats.role, stats.ident) and now - when < FAREWELL_S and event in self.events:
                        self.events.remove(event)

    def _hub_event(self, event: HubEvent) -> None:
        with self.lock:
            if self.ended:
                return  # after the last step the team leaves: no news (not a loss, no unsatisfiable task)
            self._event(event.step, event.kind, agents=list(event.agents), detail=event.detail, source="hub")

    # -- results

    def _recovered(self, step: int) -> int | None:
        """First step >= ``step`` whose final plans were all feasible and released by the hub."""
        for k in range(step, self.scenario.horizon):
            if _settled_ok(self, k):
                return k
        return None

    def latest_step(self) -> int:
        with self.lock:
            return min((max(a.states) if a.states else -1) for a in self.agents.values())

    def say_progress(self, say: Callable[[str], None], timeout_s: float = 0.1) -> None:
        """Wait up to ``timeout_s`` for the next completed step and ``say`` its :meth:`progress_line`."""
        try:
            step = self.progress.get(timeout=timeout_s)
        except queue.Empty:
            return
        say(self.progress_line(step))

    def progress_line(self, step: int) -> str:
        """``step k/H  t=..  robustness: own specs .. m  group .. m  replans ..  latency p50``.

        "own specs" is the least robustness (m) of the agents' current plans against their own specs (the
        worst agent's margin: >= 0 when every agent's own spec holds on its plan); "group" is the hub's group
        spec robustness (m) on all plans, with how the hub's cycle for the step ended.
        """
        with self.lock:
            plans = [a.plan for a in self.agents.values() if a.plan is not None]
            local = min((p.robustness for p in plans), default=math.nan)
            replans = sum(a.replans for a in self.agents.values())
            lat = [a.step_latencies[step - 1] for a in self.agents.values() if step - 1 in a.step_latencies]
            hub = self.hub.get(step)
            events = [e for e in self.events if e["step"] == step and e["kind"] == "regions_changed"]
        text = (f"step {step:3d}/{self.scenario.horizon}  t={step * self.scenario.dt:5.1f}s  "
                f"robustness: own specs {local:6.3f} m")
        if hub is not None and hub.robustness is not None:
            text += f"  group {hub.robustness:6.3f} m ({hub.note.split(':')[0]})"
        text += f"  replans {replans:4d}"
        if lat:
            text += f"  step latency p50 {1000 * float(np.median(lat)):6.1f} ms"
        for event in events:
            text += f"  [{event['cause']}]"
        return text

    def build(self, processes: Sequence[Mapping[str, Any]], runtime: Mapping[str, Any]) -> dict[str, Any]:
        """The run record: the planner issue's format plus regions_history, latencies, processes, events."""
        sc = self.scenario
        paths, nominal = self._journalled()
        with self.lock:
            history = list(self.regions_history) or [(0, dict(sc.regions))]
            executed = {a: np.array([log_.states[k] for k in sorted(log_.states)]) for a, log_ in self.agents.items()}
            complete = all(len(v) == sc.horizon + 1 for v in executed.values())
            outputs = {a: (s @ sc.dynamics.C.T if len(s) else s.reshape(0, sc.dynamics.C.shape[0]))
                       for a, s in executed.items()}
            runs: dict[str, Executed] = {}
            extra: dict[str, dict[str, Any]] = {}
            for cfg in sc.agents:
                log_ = self.agents[cfg.id]
                inputs = np.array([log_.inputs[k] for k in sorted(log_.inputs)]).reshape(-1, sc.dynamics.B.shape[1])
                rob = (critical_over_time(cfg.formula, outputs[cfg.id], history).value
                       if cfg.formula is not None and complete else None)
                plan = log_.plan
                runs[cfg.id] = Executed(
                    status=plan.status if plan else "no plan", states=executed[cfg.id], inputs=inputs,
                    outputs=outputs[cfg.id], cost=float(np.abs(inputs * cfg.cost_weights).sum()),
                    robustness=math.inf if rob is None else rob,
                    iterations=plan.iterations if plan else 0, binaries=plan.binaries if plan else 0,
                    solve_s=plan.solve_s if plan else 0.0, explanation=plan.explanation if plan else None)
                C = sc.dynamics.C
                extra[cfg.id] = {
                    "satisfied": None if rob is None else bool(rob >= 0),
                    "replans": log_.replans,
                    "tube": [log_.tube.get(k) for k in range(sc.horizon)],
                    "planned_outputs": plan.outputs.tolist() if plan else None,
                    "states": aligned(log_.states, sc.horizon + 1),
                    "outputs": aligned({k: C @ s for k, s in log_.states.items()}, sc.horizon + 1),
                    "inputs": aligned(log_.inputs, sc.horizon),
                    "driven_steps": sorted(log_.inputs),
                    "dense": {"per_step": SUBSTEPS,
                              "outputs": dense_path(log_.states, paths[cfg.id], sc.horizon, SUBSTEPS, C)},
                    "tracking": None if self.bound is None else tracking_entry(
                        paths[cfg.id], nominal[cfg.id], log_.states, log_.inputs, sc.dynamics, self.tube.P,
                        self.bound, sc.dt, SUBSTEPS),
                }
            group = None
            if sc.group_formula is not None:
                g_rob = critical_over_time(sc.group_formula, outputs, history).value if complete else None
                last = self.hub[max(self.hub)] if self.hub else None
                group = {
                    "spec": sc.group_spec,
                    "robustness": json_number(g_rob),
                    "satisfied": g_rob is not None and g_rob >= 0,
                    "assignment": dict(last.assignment) if last else {},
                    "rounds": sum(h.rounds for h in self.hub.values()),
                    "hub_notes": sorted({h.note for h in self.hub.values()}),
                }
            closest = _closest_approach(outputs) if complete else None
            dense_closest = _closest_approach({a: np.array(e["dense"]["outputs"], float) for a, e in extra.items()}
                                              ) if complete and all(
                None not in e["dense"]["outputs"] for e in extra.values()) else None
            events = sorted(self.events, key=lambda e: e["step"])
            for event in events:
                if event["kind"] == "regions_changed":
                    event["feasible_again_step"] = self._recovered(event["step"])
                    event["steps_to_feasible"] = (None if event["feasible_again_step"] is None
                                                  else event["feasible_again_step"] - event["step"])
            record = plan_record(sc, runs, history[0][1])
            for agent_id, more in extra.items():
                record["agents"][agent_id].update(more)
            record.update({
                "group": group,
                "min_separation": json_number(dense_closest if dense_closest is not None else closest),
                "contacts": sorted(self.contacts.values(), key=lambda c: (c["time"], c["agents"])),
                "guarantee": {"robot_radius": sc.robot.radius,
                              **({} if self.bound is None else {
                                  "tube_bound_m": self.bound.delta, "rho_needed": sc.robot.radius + self.bound.delta,
                                  "contraction": self.bound.contraction, "drift_bound": self.bound.drift})},
                "regions_history": [{"step": s, "regions": {n: p.to_dict() for n, p in r.items()}}
                                    for s, r in history],
                "latencies": {a: [log_.latencies.get(k) for k in range(sc.horizon)] for a, log_ in self.agents.items()},
                "step_latencies": {a: [log_.step_latencies.get(k) for k in range(sc.horizon)]
                                   for a, log_ in self.agents.items()},
                "hub": [{"step": k, "released": h.released, "robustness": json_number(h.robustness),
                         "rounds": h.rounds, "note": h.note} for k, h in sorted(self.hub.items())],
                "processes": self._with_counts(processes),
                "events": events,
                "runtime": {**runtime, "malformed_dropped": self.malformed, "complete": complete,
                            "dropped_messages": self._dropped_totals(),
                            "stepping_s": (self.step_done_at[sc.horizon] - self.step_done_at[0]) if complete
                            and 0 in self.step_done_at and sc.horizon in self.step_done_at else None},
            })
        record["verdict"] = judge(record).to_dict()
        for agent_id, entry in record["verdict"]["agents"].items():
            record["agents"][agent_id]["satisfied"] = entry["satisfied"]
        if record["group"] is not None:
            judged = record["verdict"]["group"]
            record["group"]["satisfied"] = bool(judged and judged["satisfied"])
        return record

    def _journalled(self) -> tuple[dict[str, dict[int, SubSteps]], dict[str, dict[int, np.ndarray]]]:
        """Per agent, from the journal: the sub-step path that led to each step, and the nominal states
        (plan states k, k+1) tracked at each step k; a later entry for the same step replaces an earlier one."""
        paths: dict[str, dict[int, SubSteps]] = {a: {} for a in self.agents}
        nominal: dict[str, dict[int, np.ndarray]] = {a: {} for a in self.agents}
        for entry in self.journal.entries():
            if "path" in entry:
                paths[entry["path"]][entry["step"]] = tuple((x, y) for x, y in entry["points"])
            else:
                nominal[entry["nominal"]][entry["step"]] = np.array(entry["states"], float)
        return paths, nominal

    def close(self) -> None:
        """Close the journal (after :meth:`build`; its file stays in the run folder)."""
        self.journal.close()

    def _with_counts(self, processes: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
        """Each process entry with its ``dropped_messages`` (None: it never reported), counters and
        ``max_rss_mb``: its own last report of its peak RSS, else the launcher's last reading (or None)."""
        out = []
        for entry in processes:
            stats = self.stats.get((entry.get("role", ""), entry.get("id", ""), entry.get("pid", -1)))
            counters = {} if stats is None else dict(stats.counters)
            reported = counters.pop(PEAK_RSS_COUNTER, None)
            peak = round(reported / 1024, 1) if reported is not None else entry.get("max_rss_mb")
            out.append({**entry, "dropped_messages": None if stats is None else stats.dropped,
                        "counters": counters, "max_rss_mb": peak})
        return out

    def _dropped_totals(self) -> dict[str, int]:
        """Dropped messages: the recorder's own, every process's that reported, and both together."""
        processes = sum(s.dropped for s in self.stats.values())
        return {"recorder": self.malformed, "processes": processes, "total": self.malformed + processes}


def _settled_ok(recorder: Recorder, step: int) -> bool:
    hub = recorder.hub.get(step)
    return hub is not None and hub.released and all(
        a.status_by_step.get(step) == "feasible" for a in recorder.agents.values())


def _closest_approach(outputs: Mapping[str, np.ndarray]) -> float | None:
    """The smallest distance between two agents' positions at the same sample (rows of ``outputs``)."""
    ids = list(outputs)
    best = None
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            d = float(np.min(np.linalg.norm(outputs[ids[i]][:, :2] - outputs[ids[j]][:, :2], axis=1)))
            best = d if best is None else min(best, d)
    return best
