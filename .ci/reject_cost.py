#!/usr/bin/env python3
"""CPU cost of rejecting one hostile payload: ``.ci/reject_cost.py [REPO] [PER_KEY]``.

Draws ``PER_KEY`` (default 100) of ``mtlplan bench faults``' bad payloads for every
subscribed key of a faults6 run (deploy.fuzz: random, mutated, foreign, oversized) plus 20 of
the issue's 4 MB ``RegionsUpdate``, and times ``spec.admission.receive`` (decode + admit, what
every subscriber does) on each: thread CPU time, the least of 3 tries (a loaded machine
preempts; CPU time does not count that). Prints median, p99 and max overall, per mutation and per
key kind. ``REPO`` (default: this checkout) selects the code measured, so two checkouts can be
compared side by side.
"""
from __future__ import annotations

import random
import statistics
import sys
import time
from pathlib import Path

REPO = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[1]).resolve()
PER_KEY = int(sys.argv[2]) if len(sys.argv) > 2 else 100
sys.path.insert(0, str(REPO))

from deploy.bench_faults import issue_attack  # noqa: E402
from deploy.fuzz import bad_payloads, key_kinds, samples  # noqa: E402
from spec.admission import receive  # noqa: E402
from spec.errors import WireError  # noqa: E402
from spec.keys import Keys  # noqa: E402
from spec.messages import HubCommand, PlanReport  # noqa: E402
from spec.scenario import load_scenario  # noqa: E402
from spec.wire import AgentState, Control, HubStatus, InjectCommand, RegionsUpdate  # noqa: E402

CLASSES = {"state": AgentState, "control": Control, "plan": PlanReport, "hub_cmd": HubCommand,
           "hub_status": HubStatus, "regions": RegionsUpdate, "env_cmd": InjectCommand}


def payloads(scenario, keys: Keys) -> list[tuple[str, str, str, bytes]]:
    """``(key kind, key, mutation, payload)``, interleaved over the keys as the bench sends them."""
    rng = random.Random(0)
    streams = []
    for kind, concrete in key_kinds(keys, scenario).items():
        for key in concrete:
            ident = keys.parse(key).ident or scenario.agent_ids[0]
            streams.append((kind, key, bad_payloads(rng, samples(scenario, keys.run, ident)[kind], scenario)))
    out = [(kind, key, *next(stream)) for _ in range(PER_KEY) for kind, key, stream in streams]
    attack = issue_attack()
    return out + [("regions", keys.regions, "issue_attack", attack)] * 20


def cost(payload: bytes, cls: type, scenario, keys: Keys, key: str) -> float:
    best = float("inf")
    for _ in range(3):
        start = time.thread_time()
        try:
            receive(payload, cls, scenario, keys, key)
            raise SystemExit(f"a bad payload on {key} was accepted")
        except WireError:
            pass
        best = min(best, time.thread_time() - start)
    return best


def quantile(values: list[float], p: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(p * len(ordered)))]


def line(title: str, values: list[float]) -> str:
    return (f"{title:<16} n={len(values):5d}  median {1e3 * statistics.median(values):.3f} ms  "
            f"p99 {1e3 * quantile(values, 0.99):.3f} ms  max {1e3 * max(values):.3f} ms")


def main() -> None:
    scenario = load_scenario(REPO / "scenarios" / "faults6.toml")
    keys = Keys("bench")
    drawn = payloads(scenario, keys)
    for kind, key, _, payload in drawn:  # warm-up: imports, caches
        cost(payload, CLASSES[kind], scenario, keys, key)
    measured = [(kind, name, cost(payload, CLASSES[kind], scenario, keys, key)) for kind, key, name, payload in drawn]
    print(f"{REPO}: {len(measured)} bad payloads, all rejected; CPU {sum(c for *_, c in measured):.2f} s in all")
    print(line("all", [c for *_, c in measured]))
    for label, index in (("per mutation", 1), ("per key kind", 0)):
        print(label)
        groups: dict[str, list[float]] = {}
        for row in measured:
            groups.setdefault(row[index], []).append(row[2])
        for name, values in sorted(groups.items(), key=lambda kv: -quantile(kv[1], 0.99)):
            print("  " + line(name, values))


if __name__ == "__main__":
    main()
