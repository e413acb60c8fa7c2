"""``mtlplan bench faults``: reliability while agents and the hub are killed and restarted at random moments.

Each of ``--runs`` runs executes the scenario (default ``scenarios/faults6.toml``:
six robots, a Type II task) with ``mtlplan run``'s launcher, in realtime so
that an outage spans steps.  A seeded :class:`FaultDrill` kills ``--faults``
targets (an agent or the hub, drawn at random) with SIGKILL, each at a random
step of the first half of the run, and restarts it (same id, same flags) after a random outage; once, early
on, it throws ``--garbage`` bad payloads at every subscribed key.  Per run and
in total it prints: faults injected, whether the run ended satisfied (every
agent's spec and the group spec on the executed record), messages dropped as
malformed (and how many the drill sent), the membership events the record
holds, and the orphan processes left behind (must be 0).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.fuzz import garbage, subscribers
from deploy.launcher import Child, Launcher, Recorder
from deploy.lifeline import survivors
from spec.errors import MtlplanError
from spec.scenario import Scenario, load_scenario
from spec.transport import ZenohTransport, build_config

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "faults6.toml"
#: the first fault comes after this step (the garbage burst goes out at step 1 and is counted first)
FIRST_FAULT_STEP = 4
#: a kill is followed by a restart after an outage drawn uniformly from this range (seconds)
OUTAGE_S = (0.5, 3.0)
#: the share of faults that kill the hub (the others kill an agent drawn at random)
HUB_SHARE = 0.3
MEMBERSHIP_EVENTS = ("process_died", "agent_lost", "agent_joined", "hub_lost", "hub_back", "team_changed",
                     "reassigned", "resumed", "task_unsatisfiable", "task_restored")


@dataclass
class Fault:
    """Kill ``target`` ("hub" or an agent id) once the run reaches ``step``; restart it ``outage_s`` later."""

    target: str
    step: int
    outage_s: float
    killed_at: float | None = None
    victim: Child | None = None
    restarted: bool = False


def plan_faults(rng: random.Random, scenario: Scenario, count: int) -> list[Fault]:
    """``count`` faults at increasing random steps in ``FIRST_FAULT_STEP .. H / 2`` (while a lost role can
    still be taken over in time); the hub (share :data:`HUB_SHARE`) or an agent at random."""
    last = max(FIRST_FAULT_STEP, scenario.horizon // 2)
    steps = sorted(rng.randint(FIRST_FAULT_STEP, last) for _ in range(count))
    return [Fault("hub" if rng.random() < HUB_SHARE else rng.choice(scenario.agent_ids), step,
                  rng.uniform(*OUTAGE_S)) for step in steps]


@dataclass
class FaultDrill:
    """The launcher's tick hook: one garbage burst at step 1, then the faults one after another."""

    faults: list[Fault]
    garbage_per_key: int
    seed: int
    sent: int = 0
    expected_drops: int = 0
    log: list[str] = field(default_factory=list)
    _burst_done: bool = False

    def __call__(self, launcher: Launcher, recorder: Recorder) -> None:
        step = recorder.latest_step()
        if not self._burst_done and step >= 1:
            self._burst(launcher)
        fault = next((f for f in self.faults if not f.restarted), None)
        if fault is None:
            return
        now = time.monotonic()
        if fault.killed_at is None and step >= fault.step:
            victim = next((c for c in reversed(launcher.children) if (c.role, c.ident) == _who(fault.target)
                           and c.proc.poll() is None), None)
            if victim is None:  # already gone (the run is ending)
                fault.restarted = True
                return
            os.kill(victim.proc.pid, signal.SIGKILL)
            fault.killed_at, fault.victim = now, victim
            self.log.append(f"step {step}: killed {fault.target} (pid {victim.proc.pid})")
        elif fault.killed_at is not None and now >= fault.killed_at + fault.outage_s:
            fault.restarted = True
            if step < launcher.scenario.horizon:
                child = launcher.respawn(fault.victim)
                self.log.append(f"step {step}: restarted {fault.target} (pid {child.proc.pid}) "
                                f"after {fault.outage_s:.1f} s")

    def _burst(self, launcher: Launcher) -> None:
        """Every subscribed key gets ``garbage_per_key`` bad payloads, from a session of our own."""
        self._burst_done = True
        if self.garbage_per_key <= 0:
            return
        who = subscribers(launcher.keys, launcher.scenario)
        config = build_config(connect=[launcher.endpoint], mode="client", multicast_scouting=False)
        with ZenohTransport(config) as transport:
            for key, payload in garbage(launcher.keys, launcher.scenario, self.garbage_per_key, self.seed):
                transport.publish(key, payload)
                self.sent += 1
                self.expected_drops += len(who[key])

    @property
    def injected(self) -> int:
        return sum(f.killed_at is not None for f in self.faults)


def _who(target: str) -> tuple[str, str]:
    return ("hub", "hub") if target == "hub" else ("agent", target)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=3, metavar="N", help="number of runs (default 3)")
    parser.add_argument("--faults", type=int, default=3, metavar="K", help="kills per run (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fault schedule (default 0)")
    parser.add_argument("--garbage", type=int, default=20, metavar="G",
                        help="bad payloads per subscribed key, once per run (default 20)")
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO, help="scenario (default faults6)")
    parser.add_argument("--lockstep", dest="clock", action="store_const", const="lockstep", default="realtime",
                        help="lockstep clock instead of realtime (outages then span few steps)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="keep the runs' records here (default runs/bench-faults-<time>)")


def one_run(scenario: Scenario, path: Path, out: Path, drill: FaultDrill, clock: str) -> dict[str, Any]:
    """Run with the drill; the row of the table."""
    launcher = Launcher(scenario, path.resolve(), out, clock=clock, quiet=True, timeout_s=600, on_tick=drill)
    failure = None
    record: dict[str, Any] | None = None
    with contextlib.redirect_stderr(io.StringIO()):  # the launcher's per-crash reports: the drill caused them
        try:
            record = launcher.run()
        except MtlplanError as err:
            failure = str(err).splitlines()[0]
    if record is None and (out / "record.json").is_file():
        record = json.loads((out / "record.json").read_text(encoding="utf-8"))
    time.sleep(1.0)  # lifelines poll every 0.5 s: give stragglers the time they are allowed
    orphans = survivors(c.proc.pid for c in launcher.children)
    satisfied = record is not None and failure is None and bool(record["runtime"]["complete"]) and all(
        a["satisfied"] is not False for a in record["agents"].values()) and (
        record["group"] is None or bool(record["group"]["satisfied"]))
    events = {} if record is None else {k: sum(e["kind"] == k for e in record["events"]) for k in MEMBERSHIP_EVENTS}
    return {"faults": drill.injected, "satisfied": satisfied, "failure": failure,
            "dropped": None if record is None else record["runtime"]["dropped_messages"]["total"],
            "expected": drill.expected_drops, "sent": drill.sent, "orphans": len(orphans), "events": events,
            "log": drill.log}


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    out = args.out or Path("runs") / f"bench-faults-{time.strftime('%Y%m%d-%H%M%S')}"
    rows = []
    print(f"bench faults: {args.runs} runs of {scenario.name} ({len(scenario.agents)} agents, {args.clock}), "
          f"{args.faults} kills each, seed {args.seed}; records in {out}")
    for i in range(args.runs):
        rng = random.Random(args.seed * 1000 + i)
        drill = FaultDrill(plan_faults(rng, scenario, args.faults), args.garbage, seed=args.seed * 1000 + i)
        row = one_run(scenario, args.scenario, out / f"run-{i}", drill, args.clock)
        rows.append(row)
        events = ", ".join(f"{k} {v}" for k, v in row["events"].items() if v)
        print(f"run {i}: faults {row['faults']}, {'satisfied' if row['satisfied'] else 'NOT satisfied'}, "
              f"dropped {row['dropped']} (expected {row['expected']} from {row['sent']} sent), "
              f"orphans {row['orphans']}" + (f", failure: {row['failure']}" if row["failure"] else ""))
        for line in row["log"]:
            print(f"    {line}")
        print(f"    events: {events or '-'}")
    total = {k: sum(r[k] or 0 for r in rows) for k in ("faults", "dropped", "expected", "sent", "orphans")}
    print(f"\nruns {len(rows)}  faults injected {total['faults']}  runs satisfied "
          f"{sum(r['satisfied'] for r in rows)}/{len(rows)}  messages dropped as malformed {total['dropped']} "
          f"(of {total['expected']} deliveries of {total['sent']} bad payloads)  orphan processes {total['orphans']}")
    return 0 if total["orphans"] == 0 else 1
