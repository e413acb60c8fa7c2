"""The environment process: owns the simulated world and its clock.

Zenoh callbacks only decode and enqueue.  Once the team is alive and the hub
has settled the open-loop plan (its status for step 0), the main loop runs,
per control step k:
apply the scripted events and injected changes due now and publish the
regions if they changed; publish every robot's state; collect the agents'
:class:`Control` for step k -- in ``lockstep`` until every live agent has sent
one, in ``realtime`` until ``k+1`` steps of ``dt`` have passed since the start
(a robot without a command coasts straight at its speed; that is counted;
a robot whose agent's liveliness token is gone brakes to a stop,
:mod:`env.watchdog`); then advance the :class:`env.world.World` (one pymunk
space for the run).  Each state carries the robot's sub-step path and the
contacts of the step that led to it.  In
lockstep, while a control is missing, every state is sent again each
``RESEND_S`` (a put may be lost, a restarted hub needs a complete step;
receivers ignore repeats, an agent answers with its control again); it gives up
on the missing controls (those robots coast) after ``step_timeout_s`` without
a plan report going by (the step's hub rounds may go on for long) unless the
hub and every agent are alive (a slow re-plan is nobody missing).  After the
state of step H the process ends.  Liveliness tokens of agents not in the
scenario, and every malformed or foreign message, are dropped and counted.
A region change asked on ``env/inject`` (a query carrying an
:class:`InjectCommand`) is answered with an :class:`InjectAnswer`: rejected at
once with the reason when it does not fit the run, else once the step that
applies it has published its regions (applied, with that revision) or
rejected then (no such region, region exists, too many live regions).
The env also answers ``env/scenario`` queries with the scenario text it was started with and its clock
(:class:`ScenarioText`: how ``mtlplan record`` on another host learns the run).
A restarted env finds the run going on by asking the agents for their last
states (``env/state/*`` queries) and picks the world up from there
(:mod:`env.resume`).
"""
from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np

from env.resume import resumed_world
from env.watchdog import brake_wheels
from env.world import Command, FlatDrive, World, initial_world
from spec.admission import admit_token, receive
from spec.caps import MAX_LIVE_REGIONS
from spec.dynamics import flat_state
from spec.errors import MtlplanError, WireError
from spec.health import log_drop
from spec.interrupts import Interrupts, at_safe_points
from spec.keys import Keys
from spec.kinds import CLOCKS
from spec.messages import InjectAnswer
from spec.scenario import Scenario
from spec.stats_server import StatsServer
from spec.transport import Handle, Transport
from spec.tube import design_tube, tracked_input
from spec.wire import AgentState, Control, HubStatus, InjectCommand, RegionsUpdate, ScenarioText, encode

log = logging.getLogger("mtlplan.env")

#: lockstep: seconds without an agent's control before its state is published again (idempotent)
RESEND_S = 1.0
FLUSH_S = 0.3
#: at most this many asked-for changes wait for the next step; more are rejected at once
MAX_PENDING_INJECTS = 64

Reply = Callable[[bytes], None]


@dataclass
class EnvCounters:
    """What the environment counts while running (reported on exit)."""

    malformed: int = 0
    controls_missed: int = 0
    controls_from_plan: int = 0  # of the missed: robots that tracked the plan-ahead of their last control
    injects_applied: int = 0
    injects_rejected: int = 0


class EnvProcess:
    """Runs one scenario's world over a transport; :meth:`run` returns when step H is published."""

    def __init__(self, transport: Transport, run: str, scenario: Scenario, clock: str = "lockstep",
                 slip: float = 0.0, seed: int = 0, start_timeout_s: float = 120.0,
                 step_timeout_s: float = 120.0, scenario_text: str | None = None) -> None:
        if clock not in CLOCKS:
            raise MtlplanError(f"clock {clock!r} is not one of {', '.join(CLOCKS)}")
        self.transport = transport
        self.keys = Keys(run)
        self.scenario = scenario
        self.clock = clock
        self.start_timeout_s = start_timeout_s
        self.step_timeout_s = step_timeout_s
        self.world = World(initial_world(scenario, slip=slip, seed=seed))
        d = scenario.dynamics
        self.tube = design_tube(d.A, d.B, d.C)
        self.latest_controls: dict[str, Control] = {}  # each agent's newest control (its plan-ahead)
        self.driven: dict[str, tuple[str, tuple[float, float] | None]] = {}  # what drove each robot last step
        self.counters = EnvCounters()
        self.inbox: queue.Queue[tuple[str, object]] = queue.Queue()
        self.alive_agents: set[str] = set()
        self.hub_alive = False
        self.pending_injects: list[tuple[InjectCommand, Reply | None]] = []
        self.known_regions = set(scenario.regions) | {e.region for e in scenario.events if e.kind == "add"}
        self.live_added = 0  # regions added by injects that neither the scenario nor its events name
        self.first_plan_settled = False
        self._plans_seen: set[str] = set()  # agents whose plan report went by during start-up
        self._plan_reports = 0  # how many went by
        self._plan_watch: Handle | None = None  # the subscription counting them (lockstep: the whole run)
        self._last_regions: bytes = b""
        #: the answer on ``env/scenario`` (None: started without the scenario's text, nothing to answer)
        self._scenario_reply = (None if scenario_text is None
                                else encode(ScenarioText(scenario.source, scenario_text, clock)))
        self.interrupts = Interrupts()  # SIGINT / SIGTERM raised between messages, never inside a call

    # -- callbacks: decode and enqueue only

    def _on_control(self, key: str, payload: bytes) -> None:
        try:
            control = receive(payload, Control, self.scenario, self.keys, key)
        except WireError as err:
            self._drop(key, err)
            return
        self.inbox.put(("control", control))

    def _on_inject(self, key: str, payload: bytes) -> None:
        try:
            command = receive(payload, InjectCommand, self.scenario, self.keys)
        except WireError as err:
            self._drop(key, err)
            return
        self.inbox.put(("inject", (command, None)))

    def _on_inject_query(self, key: str, payload: bytes, reply: Reply) -> None:
        try:
            command = receive(payload, InjectCommand, self.scenario, self.keys)
        except WireError as err:
            self._drop(key, err)
            reply(encode(InjectAnswer(False, str(err)[:500])))
            return
        self.inbox.put(("inject", (command, reply)))

    def _on_hub_status(self, key: str, payload: bytes) -> None:
        try:
            status = receive(payload, HubStatus, self.scenario, self.keys)
        except WireError as err:
            self._drop(key, err)
            return
        if status.step == 0:
            self.inbox.put(("planned", status))

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            parsed = self.keys.parse(key)
            admit_token(parsed, self.scenario)
        except WireError as err:
            self._drop(key, err)
            return
        self.inbox.put(("alive", (parsed.role, parsed.ident, alive)))

    def _drop(self, key: str, err: Exception) -> None:
        self.counters.malformed += 1
        log_drop(log, "dropped message on %s: %s", key, err)

    def _regions_reply(self, _key: str) -> bytes | None:
        return self._last_regions or None

    # -- main loop

    @at_safe_points
    def run(self) -> EnvCounters:
        t = self.transport
        t.subscribe(self.keys.all_controls, self._on_control)
        t.subscribe(self.keys.env_cmd, self._on_inject)
        t.responder(self.keys.inject, self._on_inject_query)
        t.subscribe(self.keys.hub_status, self._on_hub_status)
        t.subscribe_liveliness(self.keys.all_alive(), self._on_alive, history=True)
        t.queryable(self.keys.regions, self._regions_reply)
        t.queryable(self.keys.scenario, lambda _key: self._scenario_reply)
        stats = StatsServer(t, self.keys, "env", "env",
                            lambda: self.counters.malformed + self.counters.injects_rejected,
                            lambda: vars(self.counters))
        t.declare_token(self.keys.alive("env", "env"))
        if self.clock == "lockstep":  # a step waits for its controls as long as the hub's rounds go on
            self._plan_watch = self._watch_plans()
        first = self._resume()
        if first is None:
            self._wait_for_team()
            self._publish_regions("initial")
            self._wait_for_first_plan()
            first = 0
        else:
            self._publish_regions(f"env restarted at step {first}: the world as the agents last saw it")
        t0 = time.monotonic() - first * self.scenario.dt
        for k in range(first, self.scenario.horizon + 1):
            if k > first or first == 0:  # a resumed world has the changes due at its step already
                self._apply_due_changes()
            self._publish_states()
            if k == self.scenario.horizon:
                self._refuse_pending("the run has ended")
                stats.publish_final()
                time.sleep(FLUSH_S)  # let the last states leave before the session (and token) goes
                break
            self.world.advance(self._collect_controls(k, t0))
        return self.counters

    def _resume(self) -> int | None:
        """Restarted while the run goes on: take the world from the agents' last states (:mod:`env.resume`).

        Returns the step to go on from, or None at a fresh start (no agent has seen a state).  Waits until
        the liveliness of the agents that answered has arrived (lockstep waits for their controls).
        """
        states: dict[str, AgentState] = {}
        for key, payload in self.transport.query(self.keys.all_states, timeout_s=RESEND_S):
            try:
                state = receive(payload, AgentState, self.scenario, self.keys, key)
            except WireError as err:
                self._drop(key, err)
                continue
            states[state.agent] = state
        if not states:
            return None
        self.world = World(resumed_world(self.scenario, states, self.world.slip, self.world.seed))
        deadline = time.monotonic() + self.start_timeout_s
        while not set(states) <= self.alive_agents and time.monotonic() < deadline:
            self._handle(timeout=0.1)
        log.warning("restarted at step %d from the agents' last states", self.world.step)
        return self.world.step

    def _wait_for_team(self) -> None:
        """Block until every scenario agent and the hub are alive and subscribed to their states.

        The time-out counts from the last process that came up (a large team starts slowly)."""
        wanted = set(self.scenario.agent_ids)
        deadline = time.monotonic() + self.start_timeout_s
        seen = 0
        while not (wanted <= self.alive_agents and self.hub_alive):
            if len(self.alive_agents) + self.hub_alive > seen:
                seen, deadline = len(self.alive_agents) + self.hub_alive, time.monotonic() + self.start_timeout_s
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                missing = [a for a in self.scenario.agent_ids if a not in self.alive_agents]
                missing += [] if self.hub_alive else ["hub"]
                raise MtlplanError(f"env: gave up waiting for {', '.join(missing)}: nobody new came up "
                                   f"for {self.start_timeout_s:.0f} s")
            self._handle(timeout=min(remaining, 0.2))
        for agent_id in wanted:
            if not self.transport.wait_matching(self.keys.state(agent_id), max(0.0, deadline - time.monotonic())):
                raise MtlplanError(f"env: agent {agent_id} is alive but not subscribed to its state")

    def _wait_for_first_plan(self) -> None:
        """The clock starts once the hub has settled the open-loop plan (robots start at rest).

        The hub's status may have gone out before this process subscribed, so
        the hub is also asked (its queryable keeps the latest status) every
        ``RESEND_S`` seconds.  The first round takes longer the larger the team
        on a loaded machine, so the time-out counts from the last sign of
        progress (a plan report from any agent, only its key is read), not
        from the start; giving up names the agents that have not planned (an agent that never comes
        up is named earlier, by :meth:`_wait_for_team`). Once every agent has planned and all and the
        hub are alive, nobody is missing: it waits on (one MILP took minutes at 100 agents).
        """
        planned: set[str] = set()
        reports, last_progress = self._plan_reports, time.monotonic()
        watch = self._watch_plans() if self._plan_watch is None else None
        next_ask = time.monotonic()
        try:
            while not self.first_plan_settled:
                now = time.monotonic()
                if now - last_progress >= self.start_timeout_s:
                    if not self._all_working(set(self._plans_seen)):
                        raise MtlplanError(self._no_first_plan(planned))
                    last_progress = now  # one slow plan (minutes of MILP at 100 agents) is nobody missing
                if now >= next_ask:
                    for key, payload in self.transport.query(self.keys.hub_status, timeout_s=RESEND_S):
                        self._on_hub_status(key, payload)
                    next_ask = now + RESEND_S
                self._handle(timeout=0.05)
                if self._plan_reports > reports:  # a round went on
                    reports, planned = self._plan_reports, set(self._plans_seen)
                    last_progress = time.monotonic()
        finally:
            if watch is not None:
                watch.undeclare()

    def _all_working(self, planned: set[str]) -> bool:
        """Lockstep goes on waiting: the hub and every agent are alive and every agent has planned (``planned``),
        so a hub round is waiting for a slow re-plan, not for someone who is gone."""
        everyone = set(self.scenario.agent_ids)
        return self.clock == "lockstep" and self.hub_alive and everyone <= self.alive_agents and everyone <= planned

    def _watch_plans(self) -> Handle:
        """Count the agents' plan reports going by (their keys only: a sign that a hub round goes on)."""

        def on_plan(key: str, _payload: bytes) -> None:
            try:
                self.inbox.put(("plan_seen", self.keys.parse(key).ident))
            except WireError as err:
                self._drop(key, err)

        return self.transport.subscribe(self.keys.all_plans, on_plan)

    def _no_first_plan(self, planned: set[str]) -> str:
        """Why the open-loop plan did not settle: who has not planned, whether the hub is there."""
        missing = [a for a in self.scenario.agent_ids if a not in planned]
        who = (f"no plan yet from agent{'s' if len(missing) > 1 else ''} {', '.join(missing)}" if missing
               else "every agent has planned, but the hub has not released step 0")
        return (f"env: no settled first plan from the hub: nothing new for {self.start_timeout_s:.0f} s; {who}"
                + ("" if self.hub_alive else "; the hub is not alive"))

    def _handle(self, timeout: float) -> Control | None:
        """Take one inbox item; liveliness and injects are booked here, a control is returned."""
        try:
            kind, item = self.interrupts.get(self.inbox, timeout)
        except queue.Empty:
            return None
        if kind == "alive":
            role, ident, alive = cast(tuple[str, str, bool], item)
            if role == "agent":
                (self.alive_agents.add if alive else self.alive_agents.discard)(ident)
            elif role == "hub":
                self.hub_alive = alive
        elif kind == "inject":
            command, reply = cast(tuple[InjectCommand, Callable[[bytes], None] | None], item)
            if len(self.pending_injects) >= MAX_PENDING_INJECTS:
                self.counters.injects_rejected += 1
                if reply is not None:
                    reply(encode(InjectAnswer(False, f"{MAX_PENDING_INJECTS} changes already wait for the next step")))
            else:
                self.pending_injects.append((command, reply))
        elif kind == "planned":
            self.first_plan_settled = True
        elif kind == "plan_seen":
            self._plans_seen.add(item)  # type: ignore[arg-type]
            self._plan_reports += 1
        elif kind == "control":
            control = cast(Control, item)
            newest = self.latest_controls.get(control.agent)
            if newest is None or control.step >= newest.step:
                self.latest_controls[control.agent] = control
            return control
        return None

    def _apply_due_changes(self) -> None:
        while not self.inbox.empty():
            self._handle(timeout=0)  # controls of a finished step are stale now
        due = self.world.apply_events(self.scenario.events)
        causes = [f"scripted {e.kind} {e.region}" for e in due]
        answers: list[tuple[Reply | None, bool, str]] = []
        for command, reply in self.pending_injects:
            cause, problem = self._inject(command)
            if cause:
                causes.append(cause)
            answers.append((reply, cause is not None,
                            f"applied at step {self.world.step}: {cause}" if cause else problem or ""))
        self.pending_injects.clear()
        if causes:
            self._publish_regions("; ".join(causes))
        for reply, applied, text in answers:  # after the regions went out: the revision is in force
            if reply is not None:
                reply(encode(InjectAnswer(applied, text, self.world.revision if applied else 0)))

    def _inject(self, command: InjectCommand) -> tuple[str | None, str | None]:
        """Apply one asked-for change; returns (its cause for the regions update, None) or (None, why not)."""
        regions = dict(self.world.regions)
        problem = None
        if command.kind in ("move", "remove") and command.region not in regions:
            problem = f"no region {command.region!r} (there are {', '.join(sorted(regions)) or 'none'})"
        elif command.kind == "add" and command.region in regions:
            problem = f"region {command.region!r} exists already; move it instead"
        elif command.kind == "add" and command.region not in self.known_regions and self.live_added >= MAX_LIVE_REGIONS:
            problem = f"this run already added {MAX_LIVE_REGIONS} regions live, the most it may"
        if problem:
            self.counters.injects_rejected += 1
            log.warning("inject %s %s rejected: %s", command.kind, command.region, problem)
            return None, problem
        if command.kind == "remove":
            del regions[command.region]
        else:
            regions[command.region] = command.polytope
            if command.region not in self.known_regions:
                self.known_regions.add(command.region)
                self.live_added += 1
        self.world.set_regions(regions)
        self.counters.injects_applied += 1
        return f"{command.source} {command.kind} {command.region}", None

    def _refuse_pending(self, why: str) -> None:
        for _command, reply in self.pending_injects:
            if reply is not None:
                reply(encode(InjectAnswer(False, why)))
        self.pending_injects.clear()

    def _publish_regions(self, cause: str) -> None:
        w = self.world
        self._last_regions = encode(RegionsUpdate(w.step, w.time, w.revision, w.regions, cause))
        self.transport.publish(self.keys.regions, self._last_regions)

    def _publish_states(self) -> None:
        w = self.world
        for agent_id, robot in w.robots.items():
            contacts = tuple((c.time, c.kind, c.agent if c.other == agent_id else c.other, c.x, c.y)
                             for c in robot.contacts)
            driven, applied = self.driven.get(agent_id, ("control", None))
            state = AgentState(agent_id, w.step, w.time, robot.pose, robot.speed, w.revision, robot.touching,
                               robot.path, contacts, driven, applied)
            self.transport.publish(self.keys.state(agent_id), encode(state))

    def _collect_controls(self, k: int, t0: float) -> dict[str, Command]:
        """The robots' commands for step k, per the clock: each control's tracked flat acceleration, which the
        robot's onboard loop follows (its wheel speeds are the agent's open-loop view of the same step);
        controls for other steps are ignored.  A robot whose control did not come in time tracks the
        plan-ahead of its agent's last control (:meth:`_from_plan`), else coasts; one whose agent is gone
        brakes.  What drove each robot goes out with the next state (``driven``, ``applied``)."""
        controls: dict[str, Command] = {}
        driven: dict[str, tuple[str, tuple[float, float] | None]] = {}
        if self.clock == "realtime":
            deadline = t0 + (k + 1) * self.scenario.dt
        else:  # lockstep: the time-out counts from the last plan report (the step's hub rounds go on)
            deadline = time.monotonic() + self.step_timeout_s
        resend = time.monotonic() + RESEND_S
        reports = self._plan_reports
        while not (self.clock == "lockstep" and self.alive_agents <= set(controls)):
            now = time.monotonic()
            if self.clock == "lockstep" and (self._plan_reports > reports or (now >= deadline
                                             and self._all_working(set(self.alive_agents)))):
                reports, deadline = self._plan_reports, now + self.step_timeout_s
            if now >= deadline:
                break
            if self.clock == "lockstep" and now >= resend:  # a put may be lost, a restarted hub needs them all
                self._publish_states()
                resend = now + RESEND_S
            control = self._handle(timeout=min(deadline - now, 0.2))
            if control is not None and control.step == k:
                controls[control.agent] = FlatDrive(control.accel)
                driven[control.agent] = ("control", control.accel)
        missing = sorted(set(self.world.robots) - set(controls))
        if missing:
            self.counters.controls_missed += len(missing)
        decel = float(np.min(np.abs(np.concatenate([self.scenario.dynamics.u_min, self.scenario.dynamics.u_max]))))
        coasting = []
        for agent_id in missing:
            if agent_id not in self.alive_agents:  # its agent is gone: brake instead of coasting on
                controls[agent_id] = brake_wheels(self.world.robots[agent_id].speed, self.scenario.dt, decel)
                driven[agent_id] = ("brake", None)
            elif (accel := self._from_plan(agent_id, k)) is not None:
                controls[agent_id] = FlatDrive(accel)
                driven[agent_id] = ("plan", accel)
                self.counters.controls_from_plan += 1
            else:
                coasting.append(agent_id)
                driven[agent_id] = ("coast", None)
        if missing:
            log.info("step %d: no control from %s%s", k, ", ".join(missing),
                     f"; {', '.join(coasting)} coast" if coasting else "; they track their plan-ahead")
        self.driven = driven
        return controls

    def _from_plan(self, agent_id: str, k: int) -> tuple[float, float] | None:
        """Step k's input from the plan-ahead of the agent's newest control: the tube's law
        ``u = v_k + K (X - X_nom_k)`` on the robot's measured flat state; None if that plan does not reach k."""
        control = self.latest_controls.get(agent_id)
        if control is None or not 0 <= k - control.step - 1 < len(control.ahead_inputs):
            return None
        j = k - control.step - 1
        robot = self.world.robots[agent_id]
        flat = flat_state(robot.pose, robot.speed)
        if len(control.ahead_states[j]) != len(flat):
            return None
        d = self.scenario.dynamics
        u = tracked_input(self.tube, flat, np.array(control.ahead_states[j]), np.array(control.ahead_inputs[j]),
                          d.u_min, d.u_max)
        return (float(u[0]), float(u[1]))
