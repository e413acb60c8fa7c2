"""``mtlplan bench scale --agents 12,24,48,100``: how the runtime scales with the team size.

Per N one whole ``mtlplan run`` of ``mtlplan generate --agents N`` (seed 0; env,
hub and one OS process per agent over zenoh on loopback) and from its record:
start-up (launch until the states of step 0 are out: processes up, team seen,
first plans settled), wall time, step latency (state received -> wheel command
sent, hub rounds included) p50/p99/max over agents and steps, re-plan
(planner) p99, the peak RSS of every role (each process's own ``VmHWM``),
dropped messages, membership events, env restarts, and whether every spec held; and the hub's own
time per round (its core's work over the rounds it sent, the agents' planning excluded: the hub's
``hub_work_ms`` / ``hub_cpu_ms`` / ``hub_rounds`` counters), wall and CPU.

``--hosts 2`` (or ``--hosts 1,2`` for both, side by side) runs every second agent on a second "machine": a
network namespace joined by a veth pair, the router listening on this side's end (:mod:`deploy.hosts`;
root and ``ip`` needed), so that half of the team's traffic goes through a real link and the router.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from deploy.bench_runtime import summarize_quietly
from deploy.generate import generate_scenario
from deploy.hosts import SecondHost
from deploy.launcher import Launcher
from spec.errors import MtlplanError
from spec.scenario import parse_scenario

#: the hub's start-up milestones (its counters, ms since the hub process started), as printed
STARTUP_MARKS = (("hub up", "startup_hub_up_ms"), ("agents alive", "startup_agents_alive_ms"),
                 ("first round", "startup_first_round_ms"), ("settled", "startup_settled_ms"))
MEMBERSHIP_KINDS = ("agent_joined", "agent_lost", "hub_back", "hub_lost", "env_back", "env_lost")


def _host_counts(text: str) -> list[int]:
    try:
        counts = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--hosts takes 1, 2 or 1,2, got {text!r}") from None
    if not counts or not set(counts) <= {1, 2}:
        raise argparse.ArgumentTypeError(f"--hosts takes 1, 2 or 1,2 (one machine, or a second one in a network "
                                         f"namespace), got {text!r}")
    return counts


def _team_sizes(text: str) -> list[int]:
    try:
        sizes = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--agents takes whole numbers separated by commas, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"--agents needs team sizes >= 1, got {text!r}")
    return sizes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", type=_team_sizes, default=[12, 24, 48, 100], metavar="N,N,...",
                        help="team sizes to run (default 12,24,48,100)")
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="clock", action="store_const", const="lockstep", default="lockstep",
                       help="advance when every agent has sent its control (default)")
    clock.add_argument("--realtime", dest="clock", action="store_const", const="realtime",
                       help="advance every dt of wall time")
    parser.add_argument("--clock", dest="clock", choices=("lockstep", "realtime"), help=argparse.SUPPRESS)
    parser.add_argument("--hosts", type=_host_counts, default=[1], metavar="H[,H]",
                        help="1: every process on this machine (default); 2: every second agent in a network "
                             "namespace over a veth pair (needs root); 1,2: both, one after the other")
    parser.add_argument("--seed", type=int, default=0, help="seed of the generated scenarios (default 0)")
    parser.add_argument("--timeout", type=float, default=900.0, metavar="S", help="give up a run after S seconds")
    parser.add_argument("--keep", type=Path, default=None, metavar="DIR",
                        help="keep every run's folder (record.json, paths.png, logs) under DIR")


def row_of(record: dict[str, Any], n_agents: int, hosts: int = 1) -> dict[str, Any]:
    """The table's row for one run's record."""
    ms = lambda values: np.asarray(values, dtype=float) * 1000.0  # noqa: E731
    step = ms([v for vs in record["step_latencies"].values() for v in vs if v is not None])
    plan = ms([v for vs in record["latencies"].values() for v in vs if v is not None])
    peaks: dict[str, float] = {}
    for process in record["processes"]:
        if process.get("max_rss_mb") is not None:
            peaks[process["role"]] = max(peaks.get(process["role"], 0.0), float(process["max_rss_mb"]))
    runtime = record["runtime"]
    hub = next((p.get("counters") or {} for p in record["processes"] if p["role"] == "hub"), {})
    rounds = hub.get("hub_rounds") or 0
    per_round = lambda key: hub[key] / rounds if rounds and key in hub else None  # noqa: E731
    return {
        "agents": n_agents, "hosts": hosts, "startup_s": runtime.get("startup_s"), "wall_s": runtime["wall_s"],
        "step_ms": tuple(float(np.percentile(step, q)) if len(step) else float("nan") for q in (50, 99, 100)),
        "replan_p99_ms": float(np.percentile(plan, 99)) if len(plan) else float("nan"),
        "rss_mb": peaks, "launcher_mb": runtime.get("launcher_max_rss_mb"),
        "dropped": runtime["dropped_messages"]["total"],
        "membership": sum(e["kind"] in MEMBERSHIP_KINDS for e in record["events"]),
        "env_restarts": sum(c["role"] == "env" for c in runtime.get("crashed", [])),
        "satisfied": summarize_quietly(record), "failure": runtime.get("failure"),
        "hub_rounds": rounds, "hub_round_ms": per_round("hub_work_ms"), "hub_round_cpu_ms": per_round("hub_cpu_ms"),
        "startup_marks": {name: hub[key] / 1000 for name, key in STARTUP_MARKS if hub.get(key, -1) >= 0},
        "startup_rounds": hub.get("startup_rounds"),
    }


def measure(n_agents: int, clock: str, seed: int, timeout_s: float, out: Path, hosts: int = 1) -> dict[str, Any]:
    """One run of the generated team; with ``hosts`` 2 every second agent runs in a :class:`SecondHost`."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "scenario.toml"
    path.write_text(generate_scenario(n_agents, seed), encoding="utf-8")
    scenario = parse_scenario(path.read_text(encoding="utf-8"), str(path))
    with SecondHost() if hosts == 2 else contextlib.nullcontext() as second:
        launcher = Launcher(scenario, path, out, clock=clock, quiet=True, timeout_s=timeout_s,
                            second_host=second, remote_agents=scenario.agent_ids[1::2])
        try:
            record = launcher.run()
        except MtlplanError:  # the run failed, but its record was written: report what it shows
            if not (out / "record.json").exists():
                raise
            record = json.loads((out / "record.json").read_text(encoding="utf-8"))
    return row_of(record, n_agents, hosts)


def _mb(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}"


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def print_row(row: dict[str, Any]) -> None:
    p50, p99, top = row["step_ms"]
    rss = row["rss_mb"]
    startup = row["startup_s"]
    started = "-" if startup is None else f"{startup:.1f}"
    print(f"{row['agents']:4d} {row['hosts']:2d} {started:>8s} {row['wall_s']:7.1f} "
          f"{p50:7.0f}/{p99:<6.0f}/{top:<7.0f} {row['replan_p99_ms']:9.0f} "
          f"{_mb(rss.get('agent')):>6s} {_mb(rss.get('hub')):>5s} {_mb(rss.get('env')):>5s} "
          f"{_mb(row['launcher_mb']):>6s} {row['dropped']:7d} {row['membership']:6d} {row['env_restarts']:5d} "
          f"{'yes' if row['satisfied'] else 'NO':>4s} {row['hub_rounds']:6d} {_ms(row['hub_round_ms']):>8s} "
          f"{_ms(row['hub_round_cpu_ms']):>7s}",
          flush=True)
    if row["startup_marks"]:
        marks = ", ".join(f"{name} {seconds:.1f} s" for name, seconds in row["startup_marks"].items())
        print(f"     hub start-up: {marks}; open-loop plan in {row['startup_rounds']} rounds", flush=True)
    if row["failure"]:
        print(f"     failed: {row['failure']}", flush=True)


def run(args: argparse.Namespace) -> int:
    print(f"bench scale: generated scenarios (seed {args.seed}), {args.clock}")
    header = (f"{'N':>4s} {'H':>2s} {'start s':>8s} {'wall s':>7s} {'step p50/p99/max ms':>22s} {'replan99':>9s} "
              f"{'agent':>6s} {'hub':>5s} {'env':>5s} {'launch':>6s} {'dropped':>7s} {'member':>6s} {'envRS':>5s} "
              f"{'ok':>4s} {'rounds':>6s} {'hub ms/r':>8s} {'cpu ms':>7s}")
    print(header)
    print("-" * len(header))
    ok = True
    with tempfile.TemporaryDirectory(prefix="mtlplan-scale-") as tmp:
        base = args.keep or Path(tmp)
        for n in args.agents:
            for hosts in args.hosts:
                folder = base / (f"agents{n}" if hosts == 1 else f"agents{n}-hosts{hosts}")
                row = measure(n, args.clock, args.seed, args.timeout, folder, hosts)
                ok = ok and row["satisfied"]
                print_row(row)
    print("H: hosts (2: every second agent in a network namespace over a veth pair); "
          "start s: launch until the states of step 0 are out (processes up, team seen, first plans settled); "
          "step: state received -> wheel command sent, hub rounds included; replan99: the planners' p99 time per "
          "step (ms); agent/hub/env/launch: peak RSS in MB (the largest agent's); dropped: messages dropped as "
          "malformed; member: membership events (agents, hub or env lost or back); envRS: env restarts; "
          "rounds: hub rounds sent; hub ms/r, cpu ms: the hub's own work per round (wall, and its CPU time).")
    return 0 if ok else 1
