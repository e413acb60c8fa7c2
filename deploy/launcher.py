"""``mtlplan run``'s machinery: start env, hub and one OS process per agent, watch, record.

The launcher opens a zenoh session in router mode on a free loopback port,
secured by a per-run credential unless ``secure=False`` (:mod:`deploy.rundir`
writes it and ``connection.json`` into the run folder); every child joins it
as a client with ``--run-dir FOLDER``.  The
:class:`Recorder` subscribes to the whole run and keeps what the record needs:
executed states, applied inputs, plan reports, per-step re-planning
latencies, the regions history, the hub's verdicts and an event log.
"""
from __future__ import annotations

import json
import logging
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import zenoh

from deploy.lifeline import child_environment
from deploy.plot import plot_record
from deploy.record import json_number, plan_record
from deploy.rundir import RunInfo, prepare_run
from spec.admission import admit, admit_token
from spec.caps import limits_for
from spec.errors import MtlplanError, WireError
from spec.geometry import Polytope
from spec.health import HubEvent, ProcessStats
from spec.keys import Keys
from spec.messages import PlanReport
from spec.scenario import Scenario
from spec.semantics import critical_over_time
from spec.transport import Transport, ZenohTransport
from spec.wire import AgentState, Control, HubStatus, RegionsUpdate, decode

log = logging.getLogger("mtlplan.launcher")

#: seconds between two queries of every process's dropped-message counts
STATS_POLL_S = 1.0
#: a crashed env is restarted this many times (it resumes from the agents' last states), then the run fails
ENV_RESTARTS = 2
#: a crashed hub is restarted this many times (it recovers the agents' plans); then the agents go on alone
HUB_RESTARTS = 2
#: a token lost this shortly before the process's final counts arrive was a normal end, not a loss
FAREWELL_S = 2.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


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
    replans: int = 0
    feasible: bool | None = None
    status_by_step: dict[int, str] = field(default_factory=dict)


class Recorder:
    """Collects the run from the network (callbacks only take a lock and append)."""

    def __init__(self, keys: Keys, scenario: Scenario) -> None:
        self.keys = keys
        self.scenario = scenario
        self.lock = threading.Lock()
        self.agents: dict[str, AgentLog] = {a: AgentLog() for a in scenario.agent_ids}
        self.regions_history: list[tuple[int, dict[str, Polytope]]] = []
        self.hub: dict[int, HubStatus] = {}
        self.events: list[dict[str, Any]] = []
        self.malformed = 0
        self.stats: dict[int, ProcessStats] = {}  # by pid: the latest dropped-message counts
        self.finished: set[tuple[str, str]] = set()  # (role, id) that sent final counts: leaving, not lost
        self._losses: list[tuple[float, tuple[str, str], dict[str, Any]]] = []  # (when, who, event)
        self.step_done_at: dict[int, float] = {}
        self.progress: queue.Queue[int] = queue.Queue()
        self._assignment: dict[str, str] = {}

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
        if parsed.role not in ("agent", "hub", "env") or not 0 <= step < self.scenario.horizon:
            return  # processes come before the first state and go after the last: not news
        kinds = {"agent": ("agent_joined", "agent_lost"), "hub": ("hub_back", "hub_lost"),
                 "env": ("env_back", "env_lost")}[parsed.role]
        with self.lock:
            if alive:
                self.finished.discard((parsed.role, parsed.ident))
            elif (parsed.role, parsed.ident) in self.finished:
                return  # it said goodbye (final counts) first: a normal end
            who = {"agent": parsed.ident, "agents": [parsed.ident]} if parsed.role == "agent" else {}
            self._event(step, kinds[0] if alive else kinds[1], **who)
            if not alive:  # its final counts may still be on their way: then it was a normal end
                self._losses.append((time.monotonic(), (parsed.role, parsed.ident), self.events[-1]))

    def _on_sample(self, key: str, payload: bytes) -> None:
        handlers = {"state": (AgentState, self._state), "regions": (RegionsUpdate, self._regions),
                    "control": (Control, self._control), "plan": (PlanReport, self._plan),
                    "hub_status": (HubStatus, self._hub_status), "stats": (ProcessStats, self._stats),
                    "hub_event": (HubEvent, self._hub_event)}
        try:
            parsed = self.keys.parse(key)
            if parsed.kind not in handlers:
                return  # commands to agents or the env: not part of the record
            cls, handle = handlers[parsed.kind]
            message = decode(payload, cls, limits_for(cls.__name__, self.scenario))  # cheap rejection first
            admit(message, self.scenario, self.keys.run, None if parsed.kind == "stats" else parsed.ident)
            handle(message)
        except WireError as err:
            with self.lock:
                self.malformed += 1
            log.warning("recorder dropped a message on %s: %s", key, err)

    def _state(self, state: AgentState) -> None:
        if state.agent not in self.agents:
            raise WireError(f"state of unknown agent {state.agent!r}")
        with self.lock:
            self.agents[state.agent].states[state.step] = state.flat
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

    def _control(self, control: Control) -> None:
        if control.agent not in self.agents:
            raise WireError(f"control of unknown agent {control.agent!r}")
        with self.lock:
            agent = self.agents[control.agent]
            agent.inputs[control.step] = np.array(control.accel)
            agent.tube[control.step] = control.tube
            if control.replan_s is not None:
                agent.latencies[control.step] = control.replan_s
            if control.step_s is not None:
                agent.step_latencies[control.step] = control.step_s
            if control.late:
                self._event(control.step, "deadline_missed", agent=control.agent, plan_step=control.plan_step)

    def _plan(self, report: PlanReport) -> None:
        if report.agent not in self.agents:
            raise WireError(f"plan of unknown agent {report.agent!r}")
        with self.lock:
            agent = self.agents[report.agent]
            agent.plan = report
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
                    moved = {a for r, a in new.items() if old.get(r) != a} | {a for r, a in old.items() if new.get(r) != a}
                    self._event(status.step, "reassigned", assignment=dict(new), previous=dict(old),
                                agents=sorted(moved))
                self._assignment = dict(status.assignment)
        self.progress.put(status.step)

    def _stats(self, stats: ProcessStats) -> None:
        with self.lock:
            known = self.stats.get(stats.pid)
            if known is None or stats.final or (not known.final and stats.dropped >= known.dropped):
                self.stats[stats.pid] = stats
            if stats.final:
                self.finished.add((stats.role, stats.ident))
                now = time.monotonic()
                for when, who, event in self._losses:
                    if who == (stats.role, stats.ident) and now - when < FAREWELL_S and event in self.events:
                        self.events.remove(event)

    def _hub_event(self, event: HubEvent) -> None:
        with self.lock:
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

    def progress_line(self, step: int) -> str:
        """``step k/H  t=..  local robustness ..  group ..  replans ..  latency p50``."""
        with self.lock:
            plans = [a.plan for a in self.agents.values() if a.plan is not None]
            local = min((p.robustness for p in plans), default=math.nan)
            replans = sum(a.replans for a in self.agents.values())
            lat = [a.step_latencies[step - 1] for a in self.agents.values() if step - 1 in a.step_latencies]
            hub = self.hub.get(step)
            events = [e for e in self.events if e["step"] == step and e["kind"] == "regions_changed"]
        text = f"step {step:3d}/{self.scenario.horizon}  t={step * self.scenario.dt:5.1f}s  local rob {local:7.3f}"
        if hub is not None and hub.robustness is not None:
            text += f"  group {hub.robustness:7.3f} ({hub.note.split(':')[0]})"
        text += f"  replans {replans:4d}"
        if lat:
            text += f"  step latency p50 {1000 * float(np.median(lat)):6.1f} ms"
        for event in events:
            text += f"  [{event['cause']}]"
        return text

    def build(self, processes: Sequence[Mapping[str, Any]], runtime: Mapping[str, Any]) -> dict[str, Any]:
        """The run record: the planner issue's format plus regions_history, latencies, processes, events."""
        sc = self.scenario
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
                extra[cfg.id] = {
                    "satisfied": None if rob is None else bool(rob >= 0),
                    "replans": log_.replans,
                    "tube": [log_.tube[k] for k in sorted(log_.tube)],
                    "planned_outputs": plan.outputs.tolist() if plan else None,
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
                "min_separation": json_number(closest),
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
        return record

    def _with_counts(self, processes: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
        """Each process entry with its ``dropped_messages`` (None: it never reported) and counters."""
        out = []
        for entry in processes:
            stats = self.stats.get(entry.get("pid", -1))
            out.append({**entry, "dropped_messages": None if stats is None else stats.dropped,
                        "counters": {} if stats is None else dict(stats.counters)})
        return out

    def _dropped_totals(self) -> dict[str, int]:
        """Dropped messages: the recorder's own, every process's that reported, and both together."""
        processes = sum(s.dropped for s in self.stats.values())
        return {"recorder": self.malformed, "processes": processes, "total": self.malformed + processes}


def _settled_ok(recorder: "Recorder", step: int) -> bool:
    hub = recorder.hub.get(step)
    return hub is not None and hub.released and all(
        a.status_by_step.get(step) == "feasible" for a in recorder.agents.values())


def _closest_approach(outputs: Mapping[str, np.ndarray]) -> float | None:
    ids = list(outputs)
    best = None
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            d = float(np.min(np.linalg.norm(outputs[ids[i]][:, :2] - outputs[ids[j]][:, :2], axis=1)))
            best = d if best is None else min(best, d)
    return best


@dataclass
class Child:
    """One spawned process and where its output goes."""

    role: str
    ident: str
    proc: subprocess.Popen
    log_path: Path
    log_file: TextIO
    argv: list[str] = field(default_factory=list)

    def describe(self) -> dict[str, Any]:
        return {"role": self.role, "id": self.ident, "pid": self.proc.pid, "host": socket.gethostname(),
                "returncode": self.proc.poll(), "log": str(self.log_path)}

    def tail(self, lines: int = 5) -> str:
        self.log_file.flush()
        text = self.log_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        return "\n    ".join(text[-lines:]) or "(no output)"


class Launcher:
    """Runs one scenario end to end on this machine and writes the record."""

    def __init__(self, scenario: Scenario, scenario_path: Path, out_dir: Path, clock: str = "lockstep",
                 run_name: str | None = None, timeout_s: float = 900.0, quiet: bool = False,
                 extra_agent_args: Sequence[str] = (),
                 on_tick: Callable[[Launcher, Recorder], None] | None = None, secure: bool = True) -> None:
        self.scenario = scenario
        self.scenario_path = scenario_path
        self.out_dir = out_dir
        self.clock = clock
        self.keys = Keys(run_name or f"run-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}")
        self.timeout_s = timeout_s
        self.quiet = quiet
        self.extra_agent_args = list(extra_agent_args)
        self.on_tick = on_tick  # called from the watch loop every tick (fault injection)
        self.children: list[Child] = []
        self.crashed: list[dict[str, Any]] = []
        self.endpoint = ""
        self.secure = secure
        self.info: RunInfo | None = None  # connection.json: written before the first child starts

    def say(self, text: str) -> None:
        if not self.quiet:
            print(text, flush=True)

    def client_config(self) -> zenoh.Config:
        """A fresh zenoh config for one more session on this run's router (credential included)."""
        if self.info is None:
            raise MtlplanError("the run has not started: no router to join yet")
        return self.info.zenoh_config()

    def _spawn(self, role: str, ident: str, argv: list[str]) -> Child:
        log_dir = self.out_dir / "logs"
        log_dir.mkdir(parents=True, exist_ok=True)
        earlier = sum(1 for c in self.children if (c.role, c.ident) == (role, ident))
        log_path = log_dir / (f"{role}-{ident}.log" if not earlier else f"{role}-{ident}.{earlier}.log")
        log_file = open(log_path, "w", encoding="utf-8")
        cmd = [sys.executable, "-m", "deploy.cli", role, str(self.scenario_path), "--run", self.keys.run,
               f"--{self.clock}", *argv, "--run-dir", str(self.out_dir.resolve())]
        proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=child_environment())
        child = Child(role, ident, proc, log_path, log_file, list(argv))
        self.children.append(child)
        return child

    def respawn(self, child: Child) -> Child:
        """Start ``child``'s command again (same role, id and flags; a restart after a crash or a kill)."""
        return self._spawn(child.role, child.ident, child.argv)

    def run(self) -> dict[str, Any]:
        """Start everything, print progress, wait for the end; returns the record (also written)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        port = free_port()
        endpoint = self.endpoint = f"tcp/127.0.0.1:{port}"
        self.info, config = prepare_run(self.out_dir, self.keys.run, endpoint, self.secure)
        recorder = Recorder(self.keys, self.scenario)
        started = time.monotonic()
        with ZenohTransport(config) as transport:
            recorder.attach(transport)
            self.say(f"run {self.keys.run}: {len(self.scenario.agents)} agents, H={self.scenario.horizon}, "
                     f"dt={self.scenario.dt:g}s, {self.clock}, zenoh router on {endpoint}")
            if self.secure:
                self.say(f"  join it with the credential in {self.out_dir / 'connection.json'}")
            else:
                print("mtlplan run: WARNING: --open: every local process can read, publish and steer this run",
                      file=sys.stderr, flush=True)
            interrupted: BaseException | None = None
            try:
                self._spawn("hub", "hub", [])
                for agent in self.scenario.agents:
                    self._spawn("agent", agent.id, ["--id", agent.id, *self.extra_agent_args])
                env = self._spawn("env", "env", [])
                failure = self._watch(recorder, env, started, transport)
                self._finish(grace_s=10.0 if failure is None else 0.0)  # after a failure nobody will finish
            except (KeyboardInterrupt, SystemExit) as stop:  # Ctrl-C / SIGTERM: stop, but keep the record
                interrupted = stop
                held = _hold_signals()  # a second Ctrl-C must not cut the clean-up short
                failure = f"interrupted by {_signal_name(stop)} at step {recorder.latest_step()}"
            finally:
                self._poll_stats(transport, recorder)  # the last counts of whoever still runs
                self._stop_all()
            time.sleep(0.1)
        wall = time.monotonic() - started
        record = recorder.build(
            [c.describe() for c in self.children],
            {"clock": self.clock, "run": self.keys.run, "wall_s": wall, "steps": self.scenario.horizon,
             "agents": len(self.scenario.agents), "failure": failure,
             "interrupted": None if interrupted is None else _signal_name(interrupted), "crashed": self.crashed},
        )
        (self.out_dir / "record.json").write_text(json.dumps(record, indent=1), encoding="utf-8")
        plot_record(record, self.out_dir / "paths.png")
        if interrupted is not None:
            _release_signals(held)
            raise interrupted
        if failure:
            raise MtlplanError(failure)
        return record

    def _watch(self, recorder: Recorder, env: Child, started: float, transport: Transport) -> str | None:
        """Print progress until the env ends; an env that keeps crashing or the timeout ends the run early.

        A crashed agent is reported (which and why, also as a ``process_died`` event) and the run goes
        on: the hub re-assigns its roles.  A crashed hub is restarted (at most :data:`HUB_RESTARTS` times;
        the agents execute their plans meanwhile) and takes over from the agents' plans.  A crashed env is
        restarted (at most :data:`ENV_RESTARTS` times) and picks the world up from the agents' last states.  Every :data:`STATS_POLL_S` the processes' dropped-message counts are queried.
        """
        next_poll = time.monotonic() + STATS_POLL_S
        while True:
            try:
                step = recorder.progress.get(timeout=0.1)
                self.say(recorder.progress_line(step))
            except queue.Empty:
                pass
            reported = {c["pid"] for c in self.crashed}
            for child in list(self.children):
                rc = child.proc.poll()
                if rc not in (None, 0) and child.proc.pid not in reported:
                    bound = {"env": ENV_RESTARTS, "hub": HUB_RESTARTS}.get(child.role, 0)
                    restart = sum(c["role"] == child.role for c in self.crashed) < bound
                    report = self._crashed(child, rc, recorder, "restarting it" if restart
                                           else "the run goes on without it" if child.role != "env" else "")
                    if child.role == "env" and not restart:
                        return report
                    if restart:
                        again = self.respawn(child)  # it resumes from what the others know
                        env = again if child.role == "env" else env
            if time.monotonic() >= next_poll:
                self._poll_stats(transport, recorder)
                next_poll = time.monotonic() + STATS_POLL_S
            if self.on_tick is not None:
                self.on_tick(self, recorder)
            if env.proc.poll() == 0:
                while not recorder.progress.empty():
                    self.say(recorder.progress_line(recorder.progress.get()))
                return None
            if time.monotonic() - started > self.timeout_s:
                return f"run did not finish within {self.timeout_s:.0f} s (last complete step {recorder.latest_step()})"

    def _crashed(self, child: Child, returncode: int, recorder: Recorder, next_step: str) -> str:
        """Report a child that ended badly: which, why (signal or exit code), its last log lines, what now."""
        why = (f"was killed by {signal.Signals(-returncode).name}" if returncode < 0
               else f"exited with code {returncode}")
        step = recorder.latest_step()
        self.crashed.append({"role": child.role, "id": child.ident, "pid": child.proc.pid, "step": step,
                             "returncode": returncode, "why": why})
        recorder.note(step, "process_died", role=child.role, id=child.ident, pid=child.proc.pid, why=why,
                      **({"agents": [child.ident]} if child.role == "agent" else {}))
        report = f"{child.role} {child.ident} (pid {child.proc.pid}) {why}:\n    {child.tail()}"
        if next_step:
            print(f"mtlplan run: {report}\n  {next_step}", file=sys.stderr, flush=True)
        return report

    def _poll_stats(self, transport: Transport, recorder: Recorder) -> None:
        for key, payload in transport.query(self.keys.all_stats, timeout_s=0.5):
            recorder._on_sample(key, payload)

    def _finish(self, grace_s: float) -> None:
        deadline = time.monotonic() + grace_s
        for child in self.children:
            try:
                child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass

    def _stop_all(self) -> None:
        """Terminate what still runs (SIGTERM, then SIGKILL after 3 s) and close the logs."""
        for child in self.children:
            if child.proc.poll() is None:
                child.proc.terminate()
        deadline = time.monotonic() + 3.0
        for child in self.children:
            try:
                child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
            child.log_file.close()


def _signal_name(stop: BaseException) -> str:
    """The signal behind an interruption: Ctrl-C is SIGINT, ``SystemExit(128 + n)`` signal n."""
    if isinstance(stop, SystemExit) and isinstance(stop.code, int) and stop.code > 128:
        return signal.Signals(stop.code - 128).name
    return "SIGINT"


def _hold_signals() -> dict[int, Any]:
    """Ignore SIGINT and SIGTERM (main thread only); returns the handlers to put back."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}


def _release_signals(held: Mapping[int, Any]) -> None:
    for sig, handler in held.items():
        signal.signal(sig, handler)
