"""The hub process: a thin shell around :class:`hub.core.HubCore`.

Zenoh callbacks only decode and enqueue.  The main thread feeds the core:
``start()`` once every agent is alive and listening, then each
:class:`PlanReport` to ``on_report``; the commands it returns go out on
``hub/cmd/<id>``.  When the states of step k have arrived from the env (with
the regions revision they were measured under), ``begin_step(k, regions,
executed past)`` starts Algorithm 15's cycle for k; once the core is settled a
:class:`HubStatus` for k is published, which releases the agents (lockstep).
In realtime every step's states start a cycle, step 0's included (agents
shift those re-plans one step ahead, as the current step is already being
executed), and a cycle not settled when the next states arrive is abandoned
for the new one (and a step whose states were lost is skipped).  The process
ends after step H.

Membership (:mod:`hub.membership`): agents are known by their liveliness
tokens.  When one is lost or comes back, a core for the new team takes over
(:meth:`HubCore.resume`) -- at once if the current cycle may be waiting for
the lost agent, else at the next step -- and the decision goes out as
:class:`spec.health.HubEvent` s on ``hub/event``.  A restarted hub finds the
run going on by querying the agents' plans (``agent/*/plan``): it waits for a
complete step of states and takes over there from the recovered plans; agents
whose past it has not seen re-plan from the past they executed themselves.
"""
from __future__ import annotations

import logging
import os
import queue
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any, cast

import numpy as np

from hub.core import HubConfig, HubCore, HubOptions
from hub.membership import Membership, braking_path
from spec.admission import admit_token, receive
from spec.errors import MtlplanError, WireError
from spec.geometry import Polytope
from spec.health import HubEvent, log_drop
from spec.interrupts import Interrupts, at_safe_points
from spec.keys import Keys
from spec.messages import HubCommand, PlanReport
from spec.scenario import Scenario
from spec.stats_server import StatsServer
from spec.transport import DataCallback, Transport
from spec.wire import AgentState, HubStatus, RegionsUpdate, encode

log = logging.getLogger("mtlplan.hub")

#: share of dt an agent's re-plan may take in realtime (the rest is messaging and control)
REALTIME_PLAN_SHARE = 0.6
#: a restarted hub that sees no states for this long takes over the open-loop planning (step 0)
REJOIN_OPEN_LOOP_S = 2.0


class HubWork:
    """The hub's own time in its core (hub rounds; waiting for the agents excluded), for the record's counters."""

    def __init__(self) -> None:
        self.wall_s = self.cpu_s = self.longest_s = 0.0
        self.calls = self.rounds = 0
        self.marks: dict[str, int] = {}

    def mark(self, name: str, value: int | None = None) -> None:
        """Counter ``name``: ``value``, or (the start-up's milestones) ms since this process started."""
        self.marks.setdefault(name, process_age_ms() if value is None else value)

    def add(self, wall_s: float, cpu_s: float, sent: bool) -> None:
        self.wall_s += wall_s
        self.cpu_s += cpu_s
        self.longest_s = max(self.longest_s, wall_s)
        self.calls += 1
        self.rounds += int(sent)

    def counters(self) -> dict[str, int]:
        """``hub_rounds`` sent, ``hub_calls`` of the core, ``hub_work_ms`` (wall) and ``hub_cpu_ms`` (this
        thread's CPU) spent in them, ``hub_call_max_ms`` the longest call."""
        return {"hub_rounds": self.rounds, "hub_calls": self.calls, "hub_work_ms": round(self.wall_s * 1000),
                "hub_cpu_ms": round(self.cpu_s * 1000), "hub_call_max_ms": round(self.longest_s * 1000),
                **self.marks}


def process_age_ms() -> int:
    """Milliseconds since this process started (``/proc/self/stat``'s start time; imports included), -1
    where unknown."""
    try:
        with open("/proc/self/stat", encoding="ascii") as stat, open("/proc/uptime", encoding="ascii") as up:
            started = int(stat.read().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
            return round((float(up.read().split()[0]) - started) * 1000)
    except (OSError, ValueError, IndexError):
        return -1


class HubProcess:
    """Coordinates one run; :meth:`run` returns after the states of the last step."""

    def __init__(self, transport: Transport, run: str, scenario: Scenario, clock: str = "lockstep",
                 start_timeout_s: float = 120.0) -> None:
        self.transport = transport
        self.keys = Keys(run)
        self.scenario = scenario
        self.clock = clock
        self.start_timeout_s = start_timeout_s
        self.core = HubCore(HubConfig.from_scenario(scenario, run=run), HubOptions())
        self.membership = Membership(self.core.config)
        self.started = False
        self.last_reports: dict[str, PlanReport] = {}  # the newest plan of every agent, whichever core asked
        self.step_options = HubOptions(deadline_s=REALTIME_PLAN_SHARE * scenario.dt if clock == "realtime" else None)
        self.inbox: queue.Queue[tuple[str, object]] = queue.Queue()
        self.alive_agents: set[str] = set()
        self.regions: dict[int, Mapping[str, Polytope]] = {}
        self.states: dict[int, dict[str, AgentState]] = {}
        self.executed: dict[str, dict[int, np.ndarray]] = {a: {} for a in scenario.agent_ids}
        self.malformed = 0
        self._status_sent: set[int] = set()  # steps with a status out (lockstep: the next may begin)
        self._published: tuple[HubCore, int] | None = None  # the core and cycle of the last status
        self._rounds_at: dict[int, int] = {}  # per step: the rounds its statuses so far counted
        self._rounds_counted = 0  # of the rounds sent (self.work.rounds), those a status has counted
        self._last_status: bytes | None = None
        self.work = HubWork()
        self.interrupts = Interrupts()  # SIGINT / SIGTERM raised between messages, never inside a call

    # -- callbacks: decode and enqueue only

    def _enqueue(self, kind: str, cls: type) -> DataCallback:
        def callback(key: str, payload: bytes) -> None:
            try:
                message: object = receive(payload, cls, self.scenario, self.keys, key)
            except WireError as err:
                self.malformed += 1
                log_drop(log, "dropped message on %s: %s", key, err)
                return
            self.inbox.put((kind, message))
        return callback

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            parsed = self.keys.parse(key)
            admit_token(parsed, self.scenario)
        except WireError as err:
            self.malformed += 1
            log.warning("dropped liveliness %s: %s", key, err)
            return
        if parsed.role == "agent":
            self.inbox.put(("alive", (parsed.ident, alive)))

    # -- main loop

    @at_safe_points
    def run(self) -> None:
        t = self.transport
        t.subscribe(self.keys.all_plans, self._enqueue("report", PlanReport))
        t.subscribe(self.keys.all_states, self._enqueue("state", AgentState))
        t.subscribe(self.keys.regions, self._enqueue("regions", RegionsUpdate))
        t.subscribe_liveliness(self.keys.all_alive("agent"), self._on_alive, history=True)
        t.queryable(self.keys.hub_status, lambda _key: self._last_status)
        stats = StatsServer(t, self.keys, "hub", "hub", lambda: self.malformed, self.work.counters)
        t.declare_token(self.keys.alive("hub", "hub"))
        recovered = self._recover_plans()
        if recovered:  # the run is going: this hub was restarted
            deferred, next_step = [], self._rejoin(recovered) + 1
        else:
            self.work.mark("startup_hub_up_ms")  # imports, session and declarations done
            deferred, next_step = self._wait_for_agents(), 0
            self.work.mark("startup_agents_alive_ms")  # every agent's token seen and its commands matched
            self._core(self.core.start)
        self.started = True
        while next_step <= self.scenario.horizon:
            kind, item = deferred.pop(0) if deferred else self.interrupts.get(self.inbox)
            self._handle(kind, item)
            while True:
                if self.core.settled and self._published != (self.core, self.core.cycle):
                    self._publish_status()
                if self.clock == "realtime" and not self._complete(next_step):
                    later = [k for k in self.states if k > next_step and self._complete(k)]
                    next_step = min(later, default=next_step)  # a state was lost: the clock went on anyway
                if not self._step_ready(next_step):
                    break
                if next_step == self.scenario.horizon:
                    stats.publish_final()
                    return
                if next_step > 0 or self.clock == "realtime":
                    self._begin(next_step)
                next_step += 1
        stats.publish_final()  # restarted at the very end: nothing left to coordinate

    def _handle(self, kind: str, item: object) -> None:
        if kind == "report":
            report = cast(PlanReport, item)
            self.last_reports[report.agent] = report
            self._core(self.core.on_report, report)
        elif kind == "state":
            state = cast(AgentState, item)
            self.states.setdefault(state.step, {})[state.agent] = state
            self.executed.setdefault(state.agent, {})[state.step] = state.flat
        elif kind == "regions":
            update = cast(RegionsUpdate, item)
            self.regions[update.revision] = update.regions
        elif kind == "alive":
            ident, alive = cast(tuple[str, bool], item)
            (self.alive_agents.add if alive else self.alive_agents.discard)(ident)
            self.membership.update(ident, alive)
            if self.started and not self.core.settled and self.membership.changed:
                self._change_team(self.core.step)  # the cycle may wait for a lost agent: restart it now

    def _complete(self, step: int) -> bool:
        """All states of ``step`` and their regions revision are in."""
        states = self.states.get(step, {})
        if not set(self.scenario.agent_ids) <= set(states):
            return False
        return max(s.revision for s in states.values()) in self.regions

    def _step_ready(self, step: int) -> bool:
        """``step`` is complete; in lockstep also the previous step settled."""
        if not self._complete(step):
            return False
        return not (self.clock == "lockstep" and step > 0 and step - 1 not in self._status_sent)

    def _regions_at(self, step: int) -> dict[str, Polytope] | None:
        states = self.states.get(step)
        return dict(self.regions[max(s.revision for s in states.values())]) if states and self._complete(step) else None

    def _executed_until(self, step: int) -> dict[str, np.ndarray]:
        """``x_0..x_step`` of every agent whose states this hub has seen all of."""
        return {a: np.array([past[k] for k in range(step + 1)]) for a, past in self.executed.items()
                if all(k in past for k in range(step + 1))}

    def _parked(self, step: int) -> dict[str, np.ndarray]:
        """Where the robots of agents outside the team will brake to (obstacles for the team), from ``step``."""
        states = self.states.get(step, {})
        decel = float(np.min(np.abs(np.concatenate([self.scenario.dynamics.u_min, self.scenario.dynamics.u_max]))))
        return {a: braking_path(s, decel, self.scenario.dt, self.scenario.horizon) for a, s in states.items()
                if a not in self.core.agents}

    def _begin(self, step: int) -> None:
        if self.membership.changed:
            self._change_team(step)
            return
        self.core.options = self.step_options  # the open-loop plan had no deadline; executed steps do
        self.core.parked = self._parked(step)
        executed = {a: past for a, past in self._executed_until(step).items() if a in self.core.agents}
        unknown = [a for a in self.core.agents if a not in executed]  # a restarted hub missed some states
        self._core(self.core.begin_step, step, self._regions_at(step), executed, own_past=unknown)

    def _change_team(self, step: int) -> None:
        """Coordinate the agents alive now: a core for the new team takes over at ``step`` from the old one's plans."""
        team, events = self.membership.take(step)
        for agent in team.agents:  # a re-joined agent must hear its first command
            self.transport.wait_matching(self.keys.hub_cmd(agent), 1.0)
        old = self.core
        self.core = self.membership.core_for(team, self.step_options if step > 0 or self.clock == "realtime"
                                             else old.options)
        self.core.parked = self._parked(step)
        self._core(self.core.resume, step, self._regions_at(step) or old.regions, self._executed_until(step),
                   self.last_reports, old.round)
        self._announce(events)

    def _recover_plans(self) -> dict[str, PlanReport]:
        """The agents' current plans, asked from them (a restarted hub takes over from these)."""
        reports: dict[str, PlanReport] = {}
        for key, payload in self.transport.query(self.keys.all_plans, timeout_s=1.0):
            try:
                report = receive(payload, PlanReport, self.scenario, self.keys, key)
            except WireError as err:
                self.malformed += 1
                log.warning("dropped a recovered plan from %s: %s", key, err)
                continue
            reports[report.agent] = report
        return reports

    def _rejoin(self, recovered: Mapping[str, PlanReport]) -> int:
        """A restarted hub: wait for a complete step of states, then take over there; returns that step."""
        for key, payload in self.transport.query(self.keys.regions, timeout_s=1.0):
            self._enqueue("regions", RegionsUpdate)(key, payload)
        started = time.monotonic()
        while not any(self._complete(k) for k in self.states):
            waited = time.monotonic() - started
            if not self.states and waited > REJOIN_OPEN_LOOP_S:
                break  # the clock has not started: the open-loop plan is still being made
            if waited > self.start_timeout_s:
                raise MtlplanError(f"hub: restarted, but no complete step of states within "
                                   f"{self.start_timeout_s:.0f} s")
            try:
                self._handle(*self.interrupts.get(self.inbox, 0.2))
            except queue.Empty:
                continue
        self.last_reports.update(recovered)
        step = max((k for k in self.states if self._complete(k)), default=0)
        regions = self._regions_at(step) or (dict(self.regions[max(self.regions)]) if self.regions
                                              else dict(self.scenario.regions))
        team, events = self.membership.take(step)
        self.core = self.membership.core_for(team, self.step_options if step > 0 or self.clock == "realtime"
                                             else HubOptions())
        self.core.parked = self._parked(step)
        # the whole team again: the agents keep the coordination of the hub before (see HubCore.resume)
        self._core(self.core.resume, step, regions, self._executed_until(step), recovered,
                   max(r.round for r in recovered.values()),
                   keep_constraints=set(team.agents) == set(self.scenario.agent_ids))
        self._announce([HubEvent(step, "resumed", team.agents, f"restarted hub took over at step {step} from "
                                 f"the {len(recovered)} plans the agents reported"), *events])
        return step

    def _announce(self, events: list[HubEvent]) -> None:
        for event in events:
            log.warning("step %d: %s: %s", event.step, event.kind, event.detail)
            self.transport.publish(self.keys.hub_event, encode(event))

    def _publish_status(self) -> None:
        """The status of the cycle that settled: one per cycle, also a second one at a step (realtime's
        re-plan from the measured step 0 after the open-loop plan, a new team): its plans are the ones
        released to the robots. Its rounds are every round sent since the last status (a cycle cut off
        unsettled included) plus those earlier statuses of its step counted, so that the statuses' rounds
        (the recorder keeps the newest per step) add up to the rounds sent."""
        status: HubStatus = self.core.status()
        self._published = (self.core, self.core.cycle)
        rounds = self._rounds_at.get(status.step, 0) + self.work.rounds - self._rounds_counted
        self._rounds_counted = self.work.rounds
        self._rounds_at[status.step] = rounds
        status = replace(status, rounds=rounds)
        if status.step == 0:  # the open-loop plan is settled (a mark keeps its first value)
            self.work.mark("startup_settled_ms")
            self.work.mark("startup_rounds", self.core.total_rounds)
        self._status_sent.add(status.step)
        self._last_status = encode(status)
        self.transport.publish(self.keys.hub_status, self._last_status)

    def _core(self, call: Callable[..., list[HubCommand]], *args: Any, **kwargs: Any) -> None:
        """One call of the core, timed (:attr:`work`: the hub's own time per round), and its commands sent."""
        wall, cpu = time.perf_counter(), time.thread_time()
        seen = len(self.core.events)
        commands = call(*args, **kwargs)
        for event in self.core.events[seen:]:  # what the core decided (collision rules, backtracks): with -v
            log.info("round %d: %s", self.core.round, event)
        self.work.add(time.perf_counter() - wall, time.thread_time() - cpu, bool(commands))
        if self.core.total_rounds >= 2 or self.core.settled:  # every agent answered the first round
            self.work.mark("startup_first_round_ms")
        self._send(commands)

    def _send(self, commands: list[HubCommand]) -> None:
        for command in commands:
            self.transport.publish(self.keys.hub_cmd(command.agent), encode(command))

    def _wait_for_agents(self) -> list[tuple[str, object]]:
        """Block until every agent is alive and listens to its commands; returns what arrived meanwhile."""
        deadline = time.monotonic() + self.start_timeout_s
        wanted = set(self.scenario.agent_ids)
        deferred: list[tuple[str, object]] = []
        seen = 0
        while not wanted <= self.alive_agents:
            if len(self.alive_agents) > seen:  # the time-out counts from the last agent that came up
                seen, deadline = len(self.alive_agents), time.monotonic() + self.start_timeout_s
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                missing = [a for a in self.scenario.agent_ids if a not in self.alive_agents]
                raise MtlplanError(f"hub: gave up waiting for agents {', '.join(missing)}: none came up "
                                   f"for {self.start_timeout_s:.0f} s")
            try:
                kind, item = self.interrupts.get(self.inbox, min(remaining, 0.2))
            except queue.Empty:
                continue
            if kind == "alive":
                self._handle(kind, item)
            else:
                deferred.append((kind, item))
        for agent in wanted:
            if not self.transport.wait_matching(self.keys.hub_cmd(agent), max(0.0, deadline - time.monotonic())):
                raise MtlplanError(f"hub: agent {agent} is alive but does not listen to {self.keys.hub_cmd(agent)}")
        return deferred
