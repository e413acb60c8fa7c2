"""``mtlplan bench faults``: reliability while agents and the hub are killed, and under hostile load.

Each of ``--runs`` runs per clock (``--clock lockstep|realtime|both``, default
both) executes the scenario (default ``scenarios/faults6.toml``: six robots, a
Type II task) with ``mtlplan run``'s launcher.  A seeded :class:`FaultDrill`
kills ``--faults`` targets with SIGKILL, each at a random step of the first
half of the run: an agent (restarted by the drill, same id and flags, after a
random outage, or left dead with ``--no-restart``) or, a share ``--hub-share``
of the time, the hub (restarted by the launcher itself).  In realtime runs it
also throws, from step 1 on and from an attacker process of its own (holding
the run's user credential, ``connection.json``: :func:`deploy.fuzz.attack`), ``--garbage`` bad payloads
at every subscribed key (the router refuses that credential's puts on every key but
``env/cmd``: only those reach a process, see :mod:`deploy.rundir`) and ``--oversized`` 4 MB ``RegionsUpdate`` messages
(lists of 199,999 zeros), drawn before the run.  Run ``i`` of a clock draws its faults from seed
``1000 seed + i``; ``--first I`` starts at run ``I``, so a long sweep can go in slices with the same trials.

Per fault it prints the time from the kill to: the loss being *noticed* (the
victim's liveliness token gone), the *reassignment* (the hub's
``team_changed`` without the agent, or the restarted hub's ``resumed``), and
the other agents being *on time* again (the first of their controls after the
last late one since the kill and before the next; without a late one, the
first control of a later step: in lockstep, the step went on).  Per run:
whether it ended satisfied (complete, the specs of every agent still driven at
the end, the group spec), the deadlines missed, messages dropped, membership
events, orphan processes, and whether its record passes the independent check
of :mod:`deploy.record_check` (alignment, dynamics, separation, specs).  Exit
status 1 if any run is unsatisfied, fails that check or leaves orphans; a run whose group task no team
left after a kill could still meet in time (:func:`reach_verdict`) is not satisfied, but says so and is
not the runtime's failure.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from deploy.fuzz import garbage, subscribers, write_payloads
from deploy.launcher import Child, Launcher, Recorder
from deploy.lifeline import child_environment, survivors
from deploy.record_check import check_run
from deploy.rundir import user_may_put
from hub.assignment import earliest_arrival, soonest_joint_arrival
from spec.admission import admit_token
from spec.caps import limits_for
from spec.errors import MtlplanError, WireError
from spec.health import HubEvent
from spec.keys import Keys
from spec.scenario import Scenario, load_scenario
from spec.templates import Reachability, ReachAvoid, classify_group
from spec.transport import ZenohTransport
from spec.wire import Control, decode

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "faults6.toml"
#: the first fault comes after this step (the hostile burst starts at step 1)
FIRST_FAULT_STEP = 4
#: a killed agent is restarted after an outage drawn uniformly from this range (seconds)
OUTAGE_S = (0.5, 3.0)
MEMBERSHIP_EVENTS = ("process_died", "agent_lost", "agent_joined", "hub_lost", "hub_back", "team_changed",
                     "reassigned", "resumed", "task_unsatisfiable", "task_restored")


@dataclass
class Fault:
    """Kill ``target`` ("hub" or an agent id) once the run reaches ``step``; an agent is restarted
    ``outage_s`` later (None: never), the hub by the launcher."""

    target: str
    step: int
    outage_s: float | None
    killed_at: float | None = None
    killed_step: int | None = None
    victim: Child | None = None
    restarted: bool = False
    done: bool = False
    times: dict[str, float | None] = field(default_factory=dict)
    verdict: str | None = None  # could the agents left still make the Type II task (:func:`reach_verdict`)


def plan_faults(rng: random.Random, scenario: Scenario, count: int, hub_share: float,
                restart: bool) -> list[Fault]:
    """``count`` faults at increasing random steps in ``FIRST_FAULT_STEP .. H / 2`` (while a lost role can
    still be taken over in time); the hub (share ``hub_share``) or an agent at random."""
    last = max(FIRST_FAULT_STEP, scenario.horizon // 2)
    steps = sorted(rng.randint(FIRST_FAULT_STEP, last) for _ in range(count))
    faults = []
    for step in steps:
        hub = rng.random() < hub_share
        faults.append(Fault("hub" if hub else rng.choice(scenario.agent_ids), step,
                            None if hub or not restart else rng.uniform(*OUTAGE_S)))
    return faults


class Timeline:
    """What a session of the drill's own sees, with arrival times: tokens, hub events, controls."""

    def __init__(self, transport: ZenohTransport, keys: Keys, scenario: Scenario, controls: bool = True) -> None:
        self.keys, self.scenario = keys, scenario
        self.lock = threading.Lock()
        self.tokens: list[tuple[float, str, bool]] = []  # (t, "agent/3" | "hub/hub", alive)
        self.events: list[tuple[float, HubEvent]] = []
        self.controls: list[tuple[float, str, int, bool]] = []  # (t, agent, step, late)
        transport.subscribe_liveliness(keys.all_alive(), self._alive, history=False)
        transport.subscribe(keys.hub_event, self._event)
        if controls:  # only kills need them (on time again); without, the drill decodes no hostile controls
            transport.subscribe(keys.all_controls, self._control)

    def _alive(self, key: str, up: bool) -> None:
        try:
            parsed = self.keys.parse(key)
            admit_token(parsed, self.scenario)
        except WireError:
            return
        with self.lock:
            self.tokens.append((time.monotonic(), f"{parsed.role}/{parsed.ident}", up))

    def _event(self, _key: str, payload: bytes) -> None:
        try:
            event = decode(payload, HubEvent, limits_for("HubEvent", self.scenario))
        except WireError:
            return
        with self.lock:
            self.events.append((time.monotonic(), event))

    def _control(self, _key: str, payload: bytes) -> None:
        try:
            control = decode(payload, Control, limits_for("Control", self.scenario))
        except WireError:
            return
        with self.lock:
            self.controls.append((time.monotonic(), control.agent, control.step, control.late))

    def measure(self, fault: Fault, until: float) -> dict[str, float | None]:
        """Seconds from the kill to noticed / reassigned / on time (None: not seen before ``until``)."""
        k = fault.killed_at
        assert k is not None, "measured only once killed"
        who = "hub/hub" if fault.target == "hub" else f"agent/{fault.target}"
        with self.lock:
            noticed = next((t for t, w, up in self.tokens if w == who and not up and t >= k), None)
            if fault.target == "hub":
                moved = next((t for t, e in self.events if e.kind == "resumed" and t >= k), None)
            else:
                moved = next((t for t, e in self.events if e.kind == "team_changed" and t >= k
                              and fault.target not in e.agents), None)
            window = [(t, step, late) for t, agent, step, late in self.controls  # the survivors' controls
                      if k <= t < until and agent != fault.target]
        late = [t for t, _step, is_late in window if is_late]
        if late:
            on_time = next((t for t, _step, is_late in window if t > late[-1] and not is_late), None)
        else:
            on_time = next((t for t, step, _late in window if step > (fault.killed_step or 0)), None)
        return {name: None if t is None else t - k for name, t in
                (("noticed", noticed), ("reassigned", moved), ("on_time", on_time))}


@dataclass
class FaultDrill:
    """The launcher's tick hook: the hostile burst from step 1 (realtime), then the faults one after another."""

    faults: list[Fault]
    garbage_per_key: int
    oversized: int
    seed: int
    sent: int = 0
    expected_drops: int = 0
    log: list[str] = field(default_factory=list)
    timeline: Timeline | None = None
    _session: ZenohTransport | None = None
    _burst: threading.Thread | None = None
    _attacker: subprocess.Popen | None = None
    _payloads: Path | None = None
    _deliveries: list[int] = field(default_factory=list)  # per stored payload: the processes that decode it
    _refused: list[bool] = field(default_factory=list)  # per stored payload: the router refuses it the attacker

    def __call__(self, launcher: Launcher, recorder: Recorder) -> None:
        if self._session is None:
            self._session = ZenohTransport(launcher.client_config())
            self.timeline = Timeline(self._session, launcher.keys, launcher.scenario, controls=bool(self.faults))
            if self._payloads is not None:  # the attacker joins now (the run folder holds the credential)
                self._attacker = subprocess.Popen(
                    [sys.executable, "-m", "deploy.fuzz", str(launcher.out_dir), str(self._payloads)],
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=child_environment())
        step = recorder.latest_step()
        if self._burst is None and step >= 1 and self._attacker is not None:
            self._burst = threading.Thread(target=self._hostile, args=(recorder,), name="hostile", daemon=True)
            self._burst.start()
        fault = next((f for f in self.faults if not f.done), None)
        if fault is None:
            return
        now = time.monotonic()
        if fault.killed_at is None and step >= fault.step:
            victim = next((c for c in reversed(launcher.children) if (c.role, c.ident) == _who(fault.target)
                           and c.poll() is None), None)
            if victim is None:  # already gone (the run is ending)
                fault.done = True
                return
            os.kill(victim.proc.pid, signal.SIGKILL)
            fault.killed_at, fault.killed_step, fault.victim = now, step, victim
            self.log.append(f"step {step}: killed {fault.target} (pid {victim.proc.pid})")
        elif fault.killed_at is not None and fault.outage_s is not None and now >= fault.killed_at + fault.outage_s:
            fault.done = fault.restarted = True
            if step < launcher.scenario.horizon and fault.victim is not None:
                child = launcher.respawn(fault.victim)
                self.log.append(f"step {step}: restarted {fault.target} (pid {child.proc.pid}) "
                                f"after {fault.outage_s:.1f} s")
        elif fault.killed_at is not None and fault.outage_s is None and now >= fault.killed_at + OUTAGE_S[1]:
            fault.done = True  # the hub's restart is the launcher's; an agent left dead stays dead

    def _hostile(self, recorder: Recorder) -> None:
        """Tell the attacker process to send, once it is ready; count what it sent."""
        attacker = self._attacker
        assert attacker is not None and attacker.stdin is not None and attacker.stdout is not None
        if attacker.stdout.readline().strip() != "ready":
            self.log.append("hostile burst: the attacker process did not join the run")
            return
        step = recorder.latest_step()
        attacker.stdin.write("go\n")
        attacker.stdin.flush()
        report = attacker.stdout.read().strip().splitlines()
        sent = re.fullmatch(r"sent (\d+) payloads in .*", report[-1]) if report else None
        self.sent = int(sent.group(1)) if sent else 0
        self.expected_drops = sum(self._deliveries[:self.sent])
        refused = sum(self._refused[:self.sent])
        self.log.append(f"step {step}: hostile burst (an attacker process): {'; '.join(report)}"
                        + (f"; the router refused {refused} of them (the attacker holds the user credential)"
                           if refused else ""))

    def prepare(self, launcher: Launcher) -> None:
        """Draw the bad payloads for ``launcher``'s run (before it starts: drawing them costs far more CPU
        than sending them, and an attacker would not pay that during the run) and store them for the
        attacker process (:func:`deploy.fuzz.attack`), the issue's oversized ones last."""
        if not (self.garbage_per_key or self.oversized):
            return
        drawn = list(garbage(launcher.keys, launcher.scenario, self.garbage_per_key, self.seed))
        drawn += [(launcher.keys.regions, issue_attack())] * self.oversized
        who = subscribers(launcher.keys, launcher.scenario)
        self._refused = [launcher.secure and not user_may_put(launcher.keys, key) for key, _ in drawn]
        self._deliveries = [0 if refused else len(who[key]) for (key, _), refused in zip(drawn, self._refused)]
        launcher.out_dir.mkdir(parents=True, exist_ok=True)
        self._payloads = launcher.out_dir / "hostile-payloads.msgpack"  # the attacker removes it once read
        write_payloads(self._payloads, drawn)

    def close(self) -> None:
        if self._attacker is not None:
            try:
                self._attacker.wait(timeout=30)
            except subprocess.TimeoutExpired:  # stuck on a router that is gone
                self._attacker.kill()
                self._attacker.wait()
        if self._burst is not None:
            self._burst.join(timeout=10)
        if self._payloads is not None:
            self._payloads.unlink(missing_ok=True)
        if self._session is not None:
            self._session.close()

    @property
    def injected(self) -> int:
        return sum(f.killed_at is not None for f in self.faults)


def issue_attack() -> bytes:
    """The issue's hostile payload: a 4 MB RegionsUpdate of 20 lists of 199,999 zeros."""
    body = {"step": 1, "time": 0.5, "revision": 1, "cause": "hostile",
            "regions": {f"r{i}": {"A": [0] * 199_999, "b": [0]} for i in range(20)}}
    return msgpack.packb({"v": 1, "type": "RegionsUpdate", "body": body})


def _who(target: str) -> tuple[str, str]:
    return ("hub", "hub") if target == "hub" else ("agent", target)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=2, metavar="N", help="runs per clock (default 2)")
    parser.add_argument("--faults", type=int, default=2, metavar="K", help="kills per run (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fault schedule (default 0)")
    parser.add_argument("--first", type=int, default=0, metavar="I",
                        help="index of the first run (default 0): runs I .. I+N-1 of a longer sweep, same seeds")
    parser.add_argument("--hub-share", type=float, default=0.3, metavar="P",
                        help="share of the kills that hit the hub (default 0.3; 0 for agent kills only)")
    parser.add_argument("--no-restart", action="store_true", help="leave killed agents dead")
    parser.add_argument("--garbage", type=int, default=20, metavar="G",
                        help="realtime runs: bad payloads per subscribed key (default 20)")
    parser.add_argument("--oversized", type=int, default=8, metavar="M",
                        help="realtime runs: 4 MB hostile RegionsUpdates (default 8)")
    parser.add_argument("--baseline", action="store_true",
                        help="after each realtime run, the same run without faults or hostile payloads (its "
                             "baseline: the machine's load is alike), to compare deadlines missed")
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO, help="scenario (default faults6)")
    parser.add_argument("--clock", choices=("lockstep", "realtime", "both"), default="both",
                        help="which clocks to run (default both)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="keep the runs' records here (default runs/bench-faults-<time>)")


def _verdict(record: dict[str, Any] | None, failure: str | None, dead: set[str], killed: list[Fault]) -> str:
    """``satisfied``: complete, every agent still driven at the end meets its spec, and the group spec holds;
    ``out of reach``: the same but the group spec, which no team left after a kill could still meet
    (:func:`reach_verdict`): not the runtime's failure, but not satisfied either; else ``unsatisfied``."""
    if record is None or failure is not None or not record["runtime"]["complete"]:
        return "unsatisfied"
    if not all(a["satisfied"] is not False for name, a in record["agents"].items() if name not in dead):
        return "unsatisfied"
    if record["group"] is None or record["group"]["satisfied"]:
        return "satisfied"
    lost = any(f.verdict is not None and f.verdict.startswith("impossible") for f in killed)
    return "out of reach" if lost else "unsatisfied"


def one_run(scenario: Scenario, path: Path, out: Path, drill: FaultDrill, clock: str) -> dict[str, Any]:
    """Run with the drill; the row of the table."""
    launcher = Launcher(scenario, path.resolve(), out, clock=clock, quiet=True, timeout_s=600, on_tick=drill)
    drill.prepare(launcher)
    failure = None
    record: dict[str, Any] | None = None
    with contextlib.redirect_stderr(io.StringIO()):  # the launcher's per-crash reports: the drill caused them
        try:
            record = launcher.run()
        except MtlplanError as err:
            failure = str(err).splitlines()[0]
        ended = time.monotonic()
        drill.close()
    if record is None and (out / "record.json").is_file():
        record = json.loads((out / "record.json").read_text(encoding="utf-8"))
    time.sleep(1.0)  # lifelines poll every 0.5 s: give stragglers the time they are allowed
    orphans = survivors(c.proc.pid for c in launcher.children)
    killed = [f for f in drill.faults if f.killed_at is not None]
    for i, fault in enumerate(killed):
        next_kill = killed[i + 1].killed_at if i + 1 < len(killed) else None
        until = ended if next_kill is None else next_kill
        fault.times = drill.timeline.measure(fault, until) if drill.timeline else {}
        fault.verdict = None if record is None else reach_verdict(record, scenario, fault)
    dead = {f.target for f in killed if f.target != "hub" and not f.restarted}
    events = {} if record is None else {k: sum(e["kind"] == k for e in record["events"]) for k in MEMBERSHIP_EVENTS}
    missed = None if record is None else sum(e["kind"] == "deadline_missed" for e in record["events"])
    verdict = _verdict(record, failure, dead, killed)
    return {"faults": drill.injected, "satisfied": verdict == "satisfied", "verdict": verdict, "failure": failure,
            "check": check_run(out) if record is not None else ["no record"],
            "dropped": None if record is None else record["runtime"]["dropped_messages"]["total"],
            "expected": drill.expected_drops, "sent": drill.sent, "orphans": len(orphans), "events": events,
            "missed": missed, "log": drill.log, "killed": killed}


def reach_verdict(record: dict[str, Any], scenario: Scenario, fault: Fault) -> str | None:
    """Could the agents left after an agent's kill still make the Type II reachability task at all?

    From the recorded states at the kill, a lower bound on when each survivor can be in each region
    (shrunk by rho; :func:`hub.assignment.earliest_arrival`, obstacles ignored) and the soonest all
    regions can hold distinct survivors (:func:`hub.assignment.soonest_joint_arrival`), against the
    task's deadline.  None when there is no such task, no kill of an agent, or no flat model to bound.
    """
    template = None if scenario.group_formula is None else classify_group(scenario.group_formula)
    d = scenario.dynamics
    ny = d.C.shape[0]
    if (not isinstance(template, (Reachability, ReachAvoid)) or fault.target == "hub" or fault.killed_step is None
            or d.A.shape[0] != 2 * ny):
        return None
    step, dt = fault.killed_step, scenario.dt
    here = {a: np.asarray(agent["states"][step], dtype=float) for a, agent in record["agents"].items()
            if a != fault.target and step < len(agent["states"]) and agent["states"][step] is not None}
    survivors = sorted(here, key=scenario.agent_ids.index)
    boxes = [scenario.regions[name].shrink(scenario.rho).vertices() for name in template.props]
    times = np.array([[step * dt + earliest_arrival(here[a][:ny], here[a][ny:], box.min(axis=0), box.max(axis=0),
                                                    d.x_max[ny:], d.u_max) for a in survivors] for box in boxes])
    deadline = template.reach.hi * dt
    soonest = soonest_joint_arrival(times)
    regions = ", ".join(template.props)
    if soonest is None or soonest[0] > deadline:
        return (f"impossible after the kill at {step * dt:g} s: no {len(template.props)} of the agents left can be "
                f"in {regions} by {deadline:g} s (a lower bound that ignores obstacles)")
    who = ", ".join(f"{name} {survivors[col]}" for name, col in zip(template.props, soonest[1], strict=True))
    return (f"not ruled out by the kill at {step * dt:g} s: the agents left can be in {regions} by {soonest[0]:.1f} s "
            f"at the earliest ({who}; a lower bound that ignores obstacles), the deadline is {deadline:g} s")


def _seconds(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f} s"


def _print_row(title: str, row: dict[str, Any]) -> None:
    events = ", ".join(f"{k} {v}" for k, v in row["events"].items() if v)
    judged = {"satisfied": "satisfied", "unsatisfied": "NOT satisfied",
              "out of reach": "NOT satisfied: the group task was out of reach after the loss (not a runtime failure)"}
    print(f"{title}: faults {row['faults']}, {judged[row['verdict']]}, "
          f"deadlines missed {row['missed']}, dropped {row['dropped']} (expected {row['expected']} from "
          f"{row['sent']} sent), orphans {row['orphans']}, record check "
          + ("passed" if not row["check"] else "FAILED: " + "; ".join(row["check"][:3]))
          + (f", failure: {row['failure']}" if row["failure"] else ""))
    for line in row["log"]:
        print(f"    {line}")
    for fault in row["killed"]:
        t = fault.times
        print(f"    kill {fault.target} at step {fault.killed_step}: noticed {_seconds(t.get('noticed'))}, "
              f"reassigned {_seconds(t.get('reassigned'))}, on time {_seconds(t.get('on_time'))}")
        if fault.verdict and not row["satisfied"]:
            print(f"      the group task was {fault.verdict}")
    print(f"    events: {events or '-'}")


def run(args: argparse.Namespace) -> int:
    if args.runs < 1 or args.first < 0:
        raise MtlplanError(f"bench faults: --runs must be at least 1 and --first at least 0, got --runs "
                           f"{args.runs} --first {args.first}")
    scenario = load_scenario(args.scenario)
    out = args.out or Path("runs") / f"bench-faults-{time.strftime('%Y%m%d-%H%M%S')}"
    clocks = ("lockstep", "realtime") if args.clock == "both" else (args.clock,)
    print(f"bench faults: {args.runs} run(s) per clock ({', '.join(clocks)}) of {scenario.name} "
          f"({len(scenario.agents)} agents), {args.faults} kills each (hub share {args.hub_share:g}), seed "
          f"{args.seed}; realtime runs also get {args.garbage} bad payloads per key and {args.oversized} "
          f"4 MB payloads; records in {out}")
    rows = []
    pairs: list[tuple[dict[str, Any], dict[str, Any]]] = []  # (realtime run, its baseline)
    for clock in clocks:
        for i in range(args.first, args.first + args.runs):
            seed = args.seed * 1000 + i
            hostile = clock == "realtime"
            faults = plan_faults(random.Random(seed), scenario, args.faults, args.hub_share, not args.no_restart)
            drill = FaultDrill(faults, args.garbage if hostile else 0, args.oversized if hostile else 0, seed=seed)
            rows.append(one_run(scenario, args.scenario, out / f"{clock}-{i}", drill, clock))
            _print_row(f"{clock} run {i}", rows[-1])
            if hostile and args.baseline:  # the same run untouched, right after: the load of the machine is alike
                pairs.append((rows[-1], one_run(scenario, args.scenario, out / f"realtime-baseline-{i}",
                                                FaultDrill([], 0, 0, seed), "realtime")))
                rows.append(pairs[-1][1])
                _print_row(f"realtime baseline {i} (no faults, no hostile payloads)", rows[-1])
    total = {k: sum(r[k] or 0 for r in rows) for k in ("faults", "dropped", "expected", "sent", "orphans")}
    kills = [f for r in rows for f in r["killed"]]
    beyond = sum(r["verdict"] == "out of reach" for r in rows)
    print(f"\nruns {len(rows)}  faults injected {total['faults']}  runs satisfied "
          f"{sum(r['satisfied'] for r in rows)}/{len(rows)}"
          + (f" (and {beyond} whose group task no team left could meet in time)" if beyond else "")
          + f"  messages dropped {total['dropped']} "
          f"(of {total['expected']} deliveries of {total['sent']} bad payloads)  orphan processes {total['orphans']}  "
          f"records passing the independent check {sum(not r['check'] for r in rows)}/{len(rows)}")
    for name in ("noticed", "reassigned", "on_time"):
        seen = [f.times[name] for f in kills if f.times.get(name) is not None]
        if seen:
            print(f"  {name.replace('_', ' '):<10} median {statistics.median(seen):.2f} s, max {max(seen):.2f} s "
                  f"({len(seen)} of {len(kills)} kills)")
    if pairs:
        hostile, calm = ([r["missed"] or 0 for r in side] for side in zip(*pairs))
        print(f"  deadlines missed under the hostile burst {sum(hostile)} ({', '.join(map(str, hostile))}), "
              f"in the paired baselines {sum(calm)} ({', '.join(map(str, calm))})")
    ok = total["orphans"] == 0 and all(r["verdict"] != "unsatisfied" and not r["check"] for r in rows)
    return 0 if ok else 1
