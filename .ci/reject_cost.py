"""Per-payload rejection cost of the hostile payloads of `bench faults` (receive = decode + admit)."""
import sys, time, statistics, random
sys.path.insert(0, sys.argv[1] if len(sys.argv) > 1 else "/work/wt-faults2")
from pathlib import Path
from spec.admission import receive
from spec.errors import WireError
from spec.keys import Keys
from spec.scenario import load_scenario
from spec.messages import HubCommand, PlanReport
from spec.wire import AgentState, Control, HubStatus, InjectCommand, RegionsUpdate
from deploy.fuzz import garbage, bad_payloads, samples, key_kinds, MUTATIONS
from deploy.bench_faults import issue_attack

sc = load_scenario(Path(sys.argv[1] if len(sys.argv) > 1 else "/work/wt-faults2") / "scenarios/faults6.toml")
keys = Keys("bench")
CLS = {"state": AgentState, "control": Control, "plan": PlanReport, "hub_cmd": HubCommand,
       "hub_status": HubStatus, "regions": RegionsUpdate, "env_cmd": InjectCommand}
kind_of = {k: kind for kind, ks in key_kinds(keys, sc).items() for k in ks}
PER_KEY = int(sys.argv[2]) if len(sys.argv) > 2 else 200
items = list(garbage(keys, sc, PER_KEY, seed=0))
# label each with its mutation: regenerate with names
rng = random.Random(0)
named = []
streams = []
for kind, concrete in key_kinds(keys, sc).items():
    for key in concrete:
        ident = keys.parse(key).ident or sc.agent_ids[0]
        streams.append((key, bad_payloads(rng, samples(sc, keys.run, ident)[kind], sc)))
for _ in range(PER_KEY):
    for key, stream in streams:
        named.append((key, *next(stream)))
attack = issue_attack()
for _ in range(20):
    named.append((keys.regions, "issue_attack", attack))
times, by = [], {}
accepted = 0
for _ in range(2):  # warm-up pass then measured pass
    times.clear(); by.clear()
    for key, name, payload in named:
        cls = CLS[kind_of[key]]
        best = None
        for _rep in range(3):
            t = time.thread_time()
            try:
                receive(payload, cls, sc, keys, key)
                accepted += 1
            except WireError:
                pass
            d = time.thread_time() - t
            best = d if best is None else min(best, d)
        dt = best
        times.append(dt); by.setdefault(name, []).append(dt)
def q(v, p): v = sorted(v); return v[min(len(v) - 1, int(p * len(v)))]
print(f"{len(named)} payloads, accepted {accepted // 6}; all: median {1e3*statistics.median(times):.3f} ms "
      f"p99 {1e3*q(times, .99):.3f} ms max {1e3*max(times):.3f} ms total {sum(times):.2f} s")
for name, v in sorted(by.items(), key=lambda kv: -statistics.median(kv[1])):
    print(f"  {name:<14} n={len(v):5d} median {1e3*statistics.median(v):.3f} ms p99 {1e3*q(v, .99):.3f} ms max {1e3*max(v):.3f} ms")
bykind = {}
for (key, name, payload), dt in zip(named, times):
    bykind.setdefault(kind_of[key], []).append((dt, name, len(payload)))
for kind, v in bykind.items():
    d = [x[0] for x in v]
    worst = sorted(v, reverse=True)[:3]
    print(f"  {kind:<10} n={len(v):5d} median {1e3*statistics.median(d):.3f} ms p99 {1e3*q(d, .99):.3f} ms worst {[(round(1e3*a,2), b, c) for a,b,c in worst]}")
