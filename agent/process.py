"""The agent process: a thin shell around :class:`agent.core.AgentCore` and a :class:`Tracker`.

Zenoh callbacks only decode and enqueue.  The main thread:

- hub command -> ``core.handle`` (the planning happens here, outside every
  callback) -> the :class:`PlanReport` goes out on ``agent/<id>/plan`` and
  becomes the plan the robot tracks;
- measured state of step k -> ``core.observe``; the wheel commands for step k
  (:class:`Control`) are computed from the plan by the tube feedback
  ``u = v_k + K (x - x_nom_k)`` and flatness.  In ``lockstep`` they are sent
  once the hub's :class:`HubStatus` for k has arrived (the step's
  coordination is over) or at once while the hub's liveliness token is gone
  (the robot keeps executing its last plan); in ``realtime`` at once, from the
  newest plan (re-plans are shifted one step ahead, see
  :meth:`_delay_compensated`; a plan that does not start at k while the hub is
  there is a missed deadline);
- the robot tracks the plan the hub last released (:class:`HubStatus` with
  ``released``: checked with the team's for the group spec and separation on
  the joint motion); a newer plan the hub has not released -- a round cut short
  by a dead hub, re-plans out of time, a restarted hub catching up -- or one
  whose status is not ``feasible`` (timed out, or failed the planner's final
  check) is reported but not tracked; before any release, and after a change
  of the regions until the next, the latest feasible plan is tracked, and
  without one the robot brakes to rest where it is; such
  controls carry status ``fallback``; every control also carries the tracked
  plan's remaining nominal states and inputs, which the env tracks itself
  when a later control is late (a re-plan keeps this loop busy);
- the same state again (the env asks again) -> the same control again;
- after the state of step H the process ends.

An agent that joins a run going on (a restart, same id) asks the hub for the
step released last and holds its position (:meth:`_hold`) until the hub has
planned for it.  The latest report also answers queries on
``agent/<id>/plan`` (a restarted hub recovers the plans from these), the
latest state queries on ``env/state/<id>`` (a restarted env resumes from these).
"""
from __future__ import annotations

import logging
import queue
import time

import numpy as np

from agent.core import AgentCore
from agent.tracking import Tracker
from spec.admission import admit_token, receive, speed_bound
from spec.errors import MtlplanError, WireError
from spec.geometry import same_regions
from spec.health import log_drop
from spec.interrupts import Interrupts, at_safe_points
from spec.keys import Keys
from spec.messages import HubCommand, PlanReport, Replan, UpdateRegions
from spec.scenario import Scenario
from spec.stats_server import StatsServer
from spec.transport import DataCallback, Transport
from spec.tube import design_tube
from spec.wire import AgentState, Control, HubStatus, encode

log = logging.getLogger("mtlplan.agent")

#: the open-loop wheel view is clipped at this many times the model's speed bound (the env refuses a control with a
#: wheel speed above spec.admission.ABSURD_FACTOR times it; the robot follows the flat input anyway)
WHEEL_LIMIT_FACTOR = 2.0

SUBSTEPS = 10


class AgentProcess:
    """One agent over a transport; :meth:`run` returns after the last step's state."""

    def __init__(self, transport: Transport, run: str, scenario: Scenario, agent_id: str,
                 core: AgentCore, clock: str = "lockstep") -> None:
        self.transport = transport
        self.keys = Keys(run)
        self.scenario = scenario
        self.agent_id = agent_id
        self.core = core
        self.clock = clock
        d = scenario.dynamics
        self.tracker = Tracker(design_tube(d.A, d.B, d.C), scenario.dt, d.u_min, d.u_max,
                               scenario.robot.axle, SUBSTEPS, wheel_limit=WHEEL_LIMIT_FACTOR * speed_bound(scenario))
        self.inbox: queue.Queue[tuple[str, object]] = queue.Queue()
        self.malformed = 0
        self.plan: PlanReport | None = None  # the latest report (what the hub knows)
        self.verified: PlanReport | None = None  # the latest feasible one
        self.released: PlanReport | None = None  # the one the hub last released with the team's: what the robot tracks
        self._plan_payload: bytes | None = None
        self.state: AgentState | None = None
        self.state_arrived = 0.0
        self.settled_steps: set[int] = set()
        self.sent_steps: set[int] = set()
        self.replan_s: dict[int, float] = {}
        self.applied: dict[int, np.ndarray] = {}
        self.hub_alive = False
        self._last_control: bytes | None = None
        self.interrupts = Interrupts()  # SIGINT / SIGTERM raised between messages, never inside a call

    # -- callbacks: decode and enqueue only

    def _on(self, kind: str, cls: type) -> DataCallback:
        def callback(key: str, payload: bytes) -> None:
            try:
                message: object = receive(payload, cls, self.scenario, self.keys, key)
                self._check_addressed(message)
            except WireError as err:
                self.malformed += 1
                log_drop(log, "dropped message on %s: %s", key, err)
                return
            self.inbox.put((kind, message))
        return callback

    def _check_addressed(self, message: object) -> None:
        if isinstance(message, HubCommand) and (message.run != self.keys.run or message.agent != self.agent_id):
            raise WireError(f"command for agent {message.agent!r} of run {message.run!r}")
        if isinstance(message, AgentState) and message.agent != self.agent_id:
            raise WireError(f"state of agent {message.agent!r}")

    def _on_hub_alive(self, key: str, alive: bool) -> None:
        try:
            admit_token(self.keys.parse(key), self.scenario)
        except WireError as err:
            self.malformed += 1
            log.warning("dropped liveliness %s: %s", key, err)
            return
        self.inbox.put(("hub", alive))

    def _plan_reply(self, _key: str) -> bytes | None:
        return self._plan_payload

    # -- main loop

    @at_safe_points
    def run(self) -> None:
        t = self.transport
        t.subscribe(self.keys.hub_cmd(self.agent_id), self._on("command", HubCommand))
        t.subscribe(self.keys.state(self.agent_id), self._on("state", AgentState))
        t.subscribe(self.keys.hub_status, self._on("status", HubStatus))
        t.subscribe_liveliness(self.keys.all_alive("hub"), self._on_hub_alive, history=True)
        t.queryable(self.keys.plan(self.agent_id), self._plan_reply)
        t.queryable(self.keys.state(self.agent_id), lambda _key: None if self.state is None else encode(self.state))
        stats = StatsServer(t, self.keys, "agent", self.agent_id, lambda: self.malformed)
        t.declare_token(self.keys.alive("agent", self.agent_id))
        for key, payload in t.query(self.keys.hub_status):  # joining a run that goes on: the step released last
            self._on("status", HubStatus)(key, payload)
        deferred: list[HubCommand] = []
        while True:
            kind, item = self.interrupts.get(self.inbox)
            if kind == "command":
                command: HubCommand = item  # type: ignore[assignment]
                if self._ahead_of_state(command):
                    deferred.append(command)
                else:
                    self._command(command)
            elif kind == "status":
                self.settled_steps.add(item.step)  # type: ignore[attr-defined]
                if item.released:  # type: ignore[attr-defined]
                    self.released = self.verified
            elif kind == "hub":
                self.hub_alive = bool(item)
            elif (kind == "state" and self._last_control is not None and self.state is not None
                  and item.step == self.state.step and item.step in self.sent_steps):  # type: ignore[attr-defined]
                self.transport.publish(self.keys.control(self.agent_id), self._last_control)  # the env asks again
            elif kind == "state" and (self.state is None or item.step > self.state.step):  # type: ignore[attr-defined]
                state: AgentState = item  # type: ignore[assignment]
                self.state, self.state_arrived = state, time.monotonic()
                self.core.observe(state.step, state.flat)
                if state.step >= self.scenario.horizon:
                    stats.publish_final()
                    return
                self._maybe_control()
                while deferred and not self._ahead_of_state(deferred[0]):
                    self._command(deferred.pop(0))
            self._maybe_control()

    def _ahead_of_state(self, command: HubCommand) -> bool:
        """Realtime, clock running: a re-plan from a step whose state has not arrived waits for it.

        (It must follow that step's control.  Before the first state the clock
        has not started: the open-loop rounds go through.)
        """
        replan = command.replan
        return (self.clock == "realtime" and replan is not None and self.state is not None
                and replan.from_step > self.state.step)

    def _delay_compensated(self, command: HubCommand) -> HubCommand:
        """In realtime, a re-plan from step k whose control already went out plans from k+1 instead.

        The input of step k is being executed, so the plan starts at the
        predicted ``x_{k+1} = A x_k + B u_k`` (``u_k`` the tracked input sent);
        the tube then only has to absorb the physics' drift over one step.
        """
        replan = command.replan
        if (self.clock != "realtime" or replan is None
                or replan.from_step not in self.applied or replan.from_step >= self.scenario.horizon):
            return command
        d = self.scenario.dynamics
        # a restarted hub does not know the whole past: then the agent's own is the one to extend
        past = replan.executed_states
        if past is None:
            past = self.core.executed_past(replan.from_step)
        predicted = d.A @ past[-1] + d.B @ self.applied[replan.from_step]
        shifted = Replan(replan.from_step + 1, np.vstack([past, predicted]), replan.deadline_s)
        return HubCommand(command.run, command.agent, command.round, command.actions[:-1] + (shifted,))

    def _command(self, command: HubCommand) -> None:
        started = time.monotonic()
        command = self._delay_compensated(command)
        if any(isinstance(action, UpdateRegions) and not same_regions(action.regions, self.core.planner.regions)
               for action in command.actions):
            self.released = None  # it was checked in the old world: the newest feasible plan knows the new one
        try:
            report = self.core.handle(command)
        except MtlplanError as err:  # a well-formed command that makes no sense here: drop it, keep going
            self.malformed += 1
            log.warning("rejected hub command of round %d: %s", command.round, err)
            return
        step = command.replan.from_step if command.replan is not None else 0
        self.replan_s[step] = self.replan_s.get(step, 0.0) + time.monotonic() - started
        if report is not None:
            self.plan = report
            if report.status == "feasible":
                self.verified = report
            self._plan_payload = encode(report)
            self.transport.publish(self.keys.plan(self.agent_id), self._plan_payload)

    def _maybe_control(self) -> None:
        """The control for the current state's step, once it may go: in lockstep when the hub released the
        step or is gone (then the robot keeps executing its last plan).  Without any plan yet (an agent that
        joined a run going on) the robot holds its position until the hub plans for it."""
        state = self.state
        if state is None or state.step in self.sent_steps:
            return
        k = state.step
        if self.clock == "lockstep" and k not in self.settled_steps and self.hub_alive:
            return
        plan = self._tracked() or self._hold(state)
        fallback = self.plan is not None and self.plan is not plan
        command = self.tracker.command(k, state.flat, state.pose[2], plan.states, plan.inputs)
        self.applied[k] = command.accel
        control = Control(
            agent=self.agent_id, step=k, plan_step=plan.from_step,
            accel=(float(command.accel[0]), float(command.accel[1])),
            wheels=command.wheels, tube=command.tube, replan_s=self.replan_s.get(k),
            step_s=time.monotonic() - self.state_arrived,
            late=(plan.from_step < k and self.hub_alive) or (self.plan is not None and self.plan.status == "timeout"),
            status="fallback" if fallback else plan.status, robustness=plan.robustness,
            ahead_states=tuple(tuple(row) for row in plan.states[k + 1:len(plan.inputs)].tolist()),
            ahead_inputs=tuple(tuple(row) for row in plan.inputs[k + 1:].tolist()),
        )
        self._last_control = encode(control)
        self.transport.publish(self.keys.control(self.agent_id), self._last_control)
        self.sent_steps.add(k)

    def _tracked(self) -> PlanReport | None:
        """The plan the robot executes: the one the hub last released together with the team's (checked for
        the group spec and separation on the joint motion), so that a round the hub did not finish -- the hub
        died, re-planning ran out of time, a restarted hub is still catching up -- never puts an unchecked
        plan on the road.  Before any release (the first plans, or a hub that never releases) the latest
        feasible plan, and so after a change of the regions until the hub releases again (a plan checked
        in the old world may run into a new obstacle; the newest feasible one was planned in the new one)."""
        return self.released or self.verified

    def _hold(self, state: AgentState) -> PlanReport:
        """A plan that stays at the current position at rest from ``state.step`` on (tracking it brakes;
        the states after the outputs are the velocities, as in the flat model)."""
        d = self.scenario.dynamics
        h = self.scenario.horizon
        rest = state.flat.copy()
        rest[d.C.shape[0]:] = 0.0
        states = np.tile(rest, (h + 1, 1))
        return PlanReport(self.keys.run, self.agent_id, 0, state.step, "infeasible", states @ d.C.T, states,
                          np.zeros((h, d.B.shape[1])), float("-inf"), 0.0, (), "holding: no plan from the hub yet")
